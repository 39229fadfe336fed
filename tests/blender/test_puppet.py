"""Puppet mode headless: the body moved (its location set), then ``puppet.update`` called with a given dt as
the timer calls it: feet stay planted until a step is needed, legs step, every leg steps when the body goes
far; switching off poses the walk again and the preview's restore still gives back the user's channels; file
load and unregister stop it; the deterministic walk is not changed by it; nothing NaN."""

import bpy
import numpy as np
import pytest
from pose_probe import pose_snapshot
from test_preview import END, START, chain_world, hexapod, plane, scene, tip_world, visit

import procedural_legs
from procedural_legs.blender import handlers, preview, puppet, snapshots

DT = 1.0 / 30.0


def _rig():
    plane()
    s = scene()
    obj, legs = hexapod(walk=False)
    obj.procedural_legs.live_preview = True
    s.frame_set(5)
    obj.procedural_legs.puppet = True
    return s, obj, legs


def _feet(obj):
    return np.array(preview.shown(obj)[1].feet)


def _updates(s, n, dt=DT):
    for _ in range(n):
        bpy.context.view_layer.update()
        puppet.update(dt, s)


def _move(s, obj, delta, seconds, dt=DT):
    """Move the body bone by ``delta`` (armature space) evenly over ``seconds``, one update per ``dt``."""
    body = obj.pose.bones["body"]
    n = max(1, round(seconds / dt))
    for _ in range(n):
        body.location = tuple(np.array(body.location) + np.asarray(delta) / n)
        _updates(s, 1, dt)


def test_feet_stay_planted_until_a_step_is_needed_then_every_leg_steps():
    s, obj, legs = _rig()
    _updates(s, 1)
    start = _feet(obj)
    steps0 = np.array(preview.shown(obj)[1].steps)
    # A small shift (a few cm, well within each foot's reach): no foot lifts, the tips stay where they were.
    _move(s, obj, (0.0, 0.04, 0.0), 0.3)
    state = preview.shown(obj)[1]
    assert np.array_equal(state.steps, steps0)
    np.testing.assert_allclose(_feet(obj), start, atol=1e-9)
    np.testing.assert_allclose(tip_world(obj, legs), start, atol=2e-4)
    # The body was not written: it is where the user put it.
    assert obj.pose.bones["body"].location.y == pytest.approx(0.04, abs=1e-6)
    # Far (2 m at 0.5 m/s): the legs step as it goes, every one of them, and the feet end up near the body.
    _move(s, obj, (0.0, 2.0, 0.0), 4.0)
    _updates(s, 40)  # the last steps land and the rig settles
    state = preview.shown(obj)[1]
    assert (state.steps - steps0 >= 2).all(), state.steps
    assert (state.progress >= 1.0).all()
    assert np.isfinite(state.joints).all() and np.isfinite(state.feet).all()
    assert np.all(np.abs(state.feet[:, 1] - start[:, 1] - 2.04) < 0.35)  # came along with the body
    np.testing.assert_allclose(tip_world(obj, legs), state.feet, atol=2e-4)
    np.testing.assert_allclose(state.feet[:, 2], 0.0, atol=1e-6)  # on the ground
    chains = chain_world(obj, legs)
    assert np.isfinite(chains).all()
    # Asleep: no motion, every foot down for QUIET_SECONDS: nothing stepped any more.
    _updates(s, round(puppet.QUIET_SECONDS / DT) + 2)
    steps = puppet._stats["steps"]
    _updates(s, 5)
    assert puppet._stats["steps"] == steps and not puppet.awake()
    obj.pose.bones["body"].location.y += 0.01  # moved again: awake
    _updates(s, 1)
    assert puppet._stats["steps"] == steps + 1


def _leg_channels(obj, legs):
    return [tuple(obj.pose.bones[name].rotation_quaternion) for leg in legs for name in leg.bones]


def test_switching_off_poses_the_walk_again_and_the_preview_still_restores_the_users_channels():
    plane()
    s = scene()
    obj, legs = hexapod(walk=False)
    before = _leg_channels(obj, legs)
    obj.procedural_legs.live_preview = True
    s.frame_set(5)
    obj.procedural_legs.puppet = True
    _move(s, obj, (0.3, 0.6, 0.0), 1.2)
    puppeteered = pose_snapshot(obj)
    assert snapshots.SNAPSHOT_PROPERTY in obj.keys()
    obj.procedural_legs.puppet = False
    shown = pose_snapshot(obj)
    assert not np.allclose(shown, puppeteered, atol=1e-4)
    # The walk of this frame with the body where the user left it, as a fresh walk poses it.
    preview.invalidate(obj)
    s.frame_set(6)
    s.frame_set(5)
    np.testing.assert_allclose(pose_snapshot(obj), shown, atol=1e-6)
    assert tuple(obj.pose.bones["body"].location)[:2] == pytest.approx((0.3, 0.6), abs=1e-6)
    obj.procedural_legs.live_preview = False
    assert _leg_channels(obj, legs) == before
    assert tuple(obj.pose.bones["body"].location)[:2] == pytest.approx((0.3, 0.6), abs=1e-6)


def _keyed_body_rig():
    """A hexapod whose body bone is keyed to walk 1.2 m from START to END (the user's own motion)."""
    plane()
    s = scene()
    obj, _ = hexapod(walk=False)
    body = obj.pose.bones["body"]
    body.keyframe_insert("location", frame=START)
    body.location = (0.0, 1.2, 0.0)
    body.keyframe_insert("location", frame=END)
    return s, obj, body


def test_puppet_never_changes_playback_or_scrubbing():
    s, obj, body = _keyed_body_rig()
    obj.procedural_legs.live_preview = True
    played = visit(s, obj, range(START, 25))
    s.frame_set(12)
    obj.procedural_legs.puppet = True
    where = tuple(body.location)
    _move(s, obj, (0.2, 0.5, 0.0), 1.0)  # a keyed body dragged: the legs follow it
    _updates(s, 10)
    assert tuple(body.location) != where
    assert (preview.shown(obj)[1].steps > played_steps(s, obj, 12)).any()
    for frames in (range(START, 25), [20, 3, 17]):
        for f, values in visit(s, obj, frames).items():
            np.testing.assert_allclose(values, played[f], atol=1e-6, err_msg=f"frame {f}")
    # After a frame change the puppet starts again from the pose the walk shows there, and leaves it as it is
    # until the body moves (a leg the walk shows in the air stays there).
    _updates(s, 10)
    np.testing.assert_allclose(pose_snapshot(obj), played[17], atol=1e-6)
    assert not puppet.awake()


def played_steps(s, obj, frame):
    return preview.walk_of(obj).states[frame].steps


def test_the_timer_is_woken_by_a_depsgraph_update_and_calls_update():
    s, obj, legs = _rig()
    bpy.context.view_layer.update()
    puppet.stop()
    bpy.context.view_layer.update()
    assert not puppet.timer_running()  # nothing changed
    obj.pose.bones["body"].location.y += 0.3
    bpy.context.view_layer.update()
    assert puppet.timer_running()
    updates = puppet._stats["updates"]
    assert puppet.tick() == puppet.INTERVAL  # the timer's call: update with the wall-clock dt
    assert puppet._stats["updates"] == updates + 1 and puppet.awake() == {obj.session_uid}
    obj.procedural_legs.puppet = False
    assert puppet.tick() is None  # no rig puppeteered: the timer ends


def test_file_load_and_unregister_stop_it(tmp_path):
    s, obj, legs = _rig()
    _move(s, obj, (0.0, 0.5, 0.0), 1.0)
    bpy.context.view_layer.update()
    assert puppet.timer_running() and puppet._puppets
    path = str(tmp_path / "puppet.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    obj = bpy.data.objects["Hex"]
    assert not obj.procedural_legs.puppet and obj.procedural_legs.live_preview
    assert not puppet.timer_running() and not puppet._puppets
    shown = pose_snapshot(obj)  # the walk of the frame, posed again
    preview.invalidate(obj)
    s = bpy.context.scene
    s.frame_set(6)
    s.frame_set(5)
    np.testing.assert_allclose(pose_snapshot(obj), shown, atol=1e-6)

    obj.procedural_legs.puppet = True
    obj.pose.bones["body"].location.y += 0.1
    bpy.context.view_layer.update()
    assert puppet.timer_running()
    try:
        procedural_legs.unregister()
        assert not puppet.timer_running() and not puppet._puppets
        assert "depsgraph_update_post" not in handlers.count()
    finally:
        procedural_legs.register()


def test_a_failure_is_reported_once_and_switches_only_that_rigs_puppet_off(capsys, monkeypatch):
    plane()
    s = scene()
    bad, bad_legs = hexapod("Bad", walk=False)
    good, good_legs = hexapod("Good", walk=False)
    good.location.x = 3.0
    for obj in (bad, good):
        obj.procedural_legs.live_preview = True
        obj.procedural_legs.puppet = True
    s.frame_set(5)
    real = puppet._current_body

    def fault(obj, *args):
        if obj.name == "Bad":
            raise ZeroDivisionError("injected")
        return real(obj, *args)

    monkeypatch.setattr(puppet, "_current_body", fault)
    capsys.readouterr()
    for obj in (bad, good):
        obj.pose.bones["body"].location.y += 0.5
    _updates(s, 5)
    printed = capsys.readouterr().out
    assert printed.count("switched off") == 1 and "injected" in printed
    assert not bad.procedural_legs.puppet and "injected" in puppet.status(bad)
    assert bad.procedural_legs.live_preview  # the preview walks on
    assert good.procedural_legs.puppet and puppet.status(good) is None
    bad.procedural_legs.puppet = True
    assert puppet.status(bad) is None


def test_a_body_that_is_not_finite_writes_nothing_that_is_not(capsys):
    s, obj, legs = _rig()
    _move(s, obj, (0.0, 0.3, 0.0), 0.5)
    capsys.readouterr()
    obj.pose.bones["body"].location.y = float("nan")
    _updates(s, 3)  # never raises
    assert capsys.readouterr().out.count("puppet mode of 'Hex' switched off") == 1
    assert not obj.procedural_legs.puppet and "not finite" in puppet.status(obj)
    # The walk of the frame posed again, from the body's last finite values (a NaN is never the user's edit).
    assert np.isfinite(pose_snapshot(obj)).all()
    assert np.isfinite(np.array(_leg_channels(obj, legs))).all()


def test_undo_starts_the_puppet_again_from_the_rig_as_it_is():
    s, obj, legs = _rig()
    _move(s, obj, (0.0, 0.8, 0.0), 1.5)
    assert puppet._puppets
    preview.on_undo_redo(s)
    puppet.on_undo_redo_puppet(s)
    assert not puppet._puppets and obj.procedural_legs.puppet
    _updates(s, 1)  # standing under the body where it is now (the walk's states went with the undo)
    state = preview.shown(obj)[1]
    np.testing.assert_allclose(tip_world(obj, legs), state.feet, atol=2e-4)
    assert (state.steps == 0).all() and np.isfinite(state.joints).all()


def test_a_bake_after_puppeteering_is_the_bake_without():
    from procedural_legs.blender import action_api, bake

    s, obj, body = _keyed_body_rig()

    def baked():
        curves = action_api.fcurves(action_api.assigned(obj))
        return {(fc.data_path, fc.array_index): [tuple(k.co) for k in fc.keyframe_points] for fc in curves}

    bake.bake(obj, START, END)
    first = baked()
    bake.restore_previous_action(obj)
    obj.procedural_legs.live_preview = True
    s.frame_set(12)
    obj.procedural_legs.puppet = True
    _move(s, obj, (0.3, 0.5, 0.0), 1.0)
    assert preview.shown(obj)[1].steps.sum() > 0
    bake.bake(obj, START, END)
    second = baked()
    assert second.keys() == first.keys()
    for key, values in first.items():
        np.testing.assert_allclose(second[key], values, atol=1e-6, err_msg=str(key))
