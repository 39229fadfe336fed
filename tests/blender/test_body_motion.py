"""Bodies moved by something other than their own keyframes: a Follow Path constraint, a driver, an animated
parent. The preview walks them from a sampled body track (``body_motion.ensure_body_track``): feet move
with the body, planted feet stay put, poses are identical whatever the frame order, and the track is
re-sampled when what moves the body changes."""

import dataclasses

import bpy
import numpy as np
import pytest
from pose_probe import pose_snapshot
from test_bake_direct import object_bodied_rig
from walk_checks import cached_once, same_state

from procedural_legs.blender import (
    body_motion,
    creatures,
    ground,
    ops,
    preview,
    range_walk,
    rig,
    scene_motion,
    scenery,
    snapshots,
    walk_setup,
)

START, END = 1, 60


def plane(name="Ground", size=40.0):
    h = size / 2
    return scenery.mesh_from_arrays(name, np.array([(-h, -h, 0), (h, -h, 0), (h, h, 0), (-h, h, 0)]), [(0, 1, 2, 3)])


def scene(end=END):
    s = bpy.context.scene
    s.frame_start, s.frame_end = START, end
    s.frame_set(START)
    return s


def hexapod(name="Hex", detect=False):
    obj, legs = creatures.build_creature("HEXAPOD", name)
    if detect:
        bpy.context.view_layer.objects.active = obj
        obj.select_set(True)
        assert bpy.ops.procedural_legs.detect_legs() == {"FINISHED"}
        assert len(obj.procedural_legs.legs) == 6
    else:
        for leg in legs:
            ops.add_leg(obj, leg.bones[-1], len(leg.bones))
    obj.procedural_legs.preview_walk = False
    return obj, legs


def curve_path(points=((0.0, 0.0), (0.0, 0.8), (0.3, 1.6), (0.9, 2.2))):
    return scene_motion.path_curve("Path", scene_motion.smooth_path(points, spacing=0.05))


def following_hexapod(detect=False, end=END):
    plane()
    s = scene(end)
    obj, legs = hexapod(detect=detect)
    curve = curve_path()
    scene_motion.follow_path(obj, curve, START, end)
    return s, obj, legs, curve


def tips_world(obj, legs):
    bpy.context.view_layer.update()
    w = np.array(obj.matrix_world)
    tips = np.array([tuple(obj.pose.bones[leg.bones[-1]].tail) for leg in legs])
    return tips @ w[:3, :3].T + w[:3, 3]


def body_world(obj):
    bpy.context.view_layer.update()
    body = obj.pose.bones.get("body")  # a rig without one: the object is the body
    world = np.array(obj.matrix_world)
    return world if body is None else world @ np.array(body.matrix)




def play(s, obj, legs, frames):
    """Per frame: tips (world), body (world), state; and the largest slide of a planted tip."""
    tips, bodies, slide, planted_at = [], [], 0.0, {}
    for f in frames:
        s.frame_set(f)
        state = preview.walk_of(obj).states[f]
        t = tips_world(obj, legs)
        tips.append(t)
        bodies.append(body_world(obj))
        for leg in range(len(legs)):
            if state.progress[leg] < 1.0:
                planted_at.pop(leg, None)
            elif leg in planted_at:
                slide = max(slide, float(np.linalg.norm(t[leg] - planted_at[leg])))
            else:
                planted_at[leg] = t[leg].copy()
    return np.array(tips), np.array(bodies), slide


@pytest.fixture(autouse=True)
def reset():
    ground.clear()
    body_motion.clear_tracks()
    preview.AUTO_SAMPLE = None
    yield
    preview.AUTO_SAMPLE = None
    preview._pending.clear()


def test_a_hexapod_following_a_curve_walks_along_it():
    s, obj, legs, _curve = following_hexapod(detect=True)
    obj.procedural_legs.live_preview = True  # outside any handler: the track is sampled at once
    walk = preview.walk_of(obj)
    assert walk.needs_track and "constraints on the object" in walk.notice
    track = body_motion.valid_track(obj, s)
    assert track is not None and len(track) == END - START + 1
    serial = track.serial
    tips, bodies, slide = play(s, obj, legs, range(START, END + 1))
    assert body_motion.valid_track(obj, s).serial == serial  # stable: no re-sampling while playing
    travelled = np.linalg.norm(bodies[-1][:3, 3] - bodies[0][:3, 3])
    assert travelled > 1.5
    feet_moved = np.linalg.norm(tips[-1] - tips[0], axis=1)
    assert np.all(feet_moved > 0.6 * travelled)  # every foot came along
    # The feet follow the path sideways too (it bends to +x): the walk is not a straight line.
    assert tips[-1][:, 0].mean() - tips[0][:, 0].mean() > 0.5
    assert int(walk.states[END].steps.sum()) >= 12
    assert slide < 1e-3  # planted feet never slide
    # The body is where the constraint puts it (plus only the core's small height/tilt offset).
    for f in (START, 30, END):
        s.frame_set(f)
        assert np.linalg.norm(body_world(obj)[:3, 3] - track.matrix(f)[:3, 3]) < 0.05
    assert preview.status(obj) is None and preview.track_status(obj, s).startswith("Body motion sampled")


def test_pose_is_identical_played_jumped_or_scrubbed_backward_along_a_curve():
    s, obj, legs, _curve = following_hexapod()
    obj.procedural_legs.live_preview = True
    played = {}
    for f in range(START, END + 1):
        s.frame_set(f)
        played[f] = pose_snapshot(obj)
    for frames in ([END, 33, 12, 47], list(range(END, START - 1, -1))):
        preview.invalidate(obj)
        for f in frames:
            s.frame_set(f)
            np.testing.assert_allclose(pose_snapshot(obj), played[f], atol=1e-6, err_msg=f"frame {f}")
    # A fresh sample gives the same track, hence the same walk.
    body_motion.ensure_body_track(obj, s, force=True)
    s.frame_set(40)
    np.testing.assert_allclose(pose_snapshot(obj), played[40], atol=1e-6)


def test_the_track_is_resampled_when_the_curve_is_edited():
    s, obj, legs, curve = following_hexapod()
    obj.procedural_legs.live_preview = True
    for f in range(START, 41):
        s.frame_set(f)
    before = pose_snapshot(obj)
    old = body_motion.valid_track(obj, s)
    # Edit the curve: bend its far end further to the side.
    points = curve.data.splines[0].points
    co = np.empty(len(points) * 4, dtype=np.float32)
    points.foreach_get("co", co)
    co = co.reshape(-1, 4)
    co[len(co) // 2:, 0] += np.linspace(0.0, 0.6, len(co) - len(co) // 2)
    points.foreach_set("co", co.ravel())
    curve.data.update_tag()
    s.frame_set(40)
    assert body_motion.valid_track(obj, s) is None  # stale
    assert obj.session_uid in preview.pending_samples()
    assert "not sampled" in preview.track_status(obj, s)
    assert preview.status(obj) is None and obj.procedural_legs.live_preview  # standing, not failed
    preview.sample_pending()  # what the one-shot timer runs in an interactive session
    new = body_motion.valid_track(obj, s)
    assert new is not None and new.serial != old.serial
    assert not np.allclose(new.matrices[-1], old.matrices[-1])
    s.frame_set(40)
    after = pose_snapshot(obj)
    assert np.abs(after - before).max() > 1e-3
    assert set(preview.walk_of(obj).states) <= set(range(START, 40 + walk_setup.Walk.AHEAD_FIRST))
    # And the other triggers: the path's timing (its eval_time keys), a constraint setting, the range.
    for change in ("timing", "constraint", "range"):
        s.frame_set(40)
        serial = body_motion.valid_track(obj, s).serial
        if change == "timing":
            fcurve = curve.data.animation_data.action and next(iter(
                body_motion._action_fcurves(curve.data.animation_data.action)))
            fcurve.keyframe_points[-1].co.x = END - 10
            fcurve.update()
        elif change == "constraint":
            obj.constraints[0].forward_axis = "FORWARD_X"
        else:
            s.frame_end = END + 5
        s.frame_set(41)
        assert body_motion.valid_track(obj, s) is None, change
        body_motion.ensure_body_track(obj, s)
        assert body_motion.valid_track(obj, s).serial != serial, change


def test_without_a_track_the_rig_stands_and_the_handler_never_samples():
    s, obj, legs, _curve = following_hexapod()
    obj.procedural_legs.live_preview = True
    s.frame_set(30)
    walked = pose_snapshot(obj)
    body_motion.clear_tracks()
    samplings = body_motion.stats["samplings"]
    s.frame_set(29)
    s.frame_set(30)
    assert body_motion.stats["samplings"] == samplings  # the handler only asks
    assert obj.session_uid in preview.pending_samples()
    state = preview._last[obj.session_uid][1]
    assert np.all(state.progress >= 1.0) and state.steps.sum() == 0  # standing on its rest footholds
    assert np.abs(tips_world(obj, legs)[:, 2]).max() < 1e-3  # feet on the ground
    assert preview.status(obj) is None and obj.procedural_legs.live_preview
    assert 30 not in preview.walk_of(obj).states  # nothing cached from the stand-in
    # Asking from inside the handler is refused.
    with body_motion.handler_scope(), pytest.raises(RuntimeError, match="handler"):
        body_motion.sample_body_track(obj, s)
    # An interactive session schedules the one-shot timer (background sessions have no event loop).
    assert not bpy.app.timers.is_registered(preview.sample_pending)
    preview.AUTO_SAMPLE = True
    s.frame_set(30)
    try:
        assert bpy.app.timers.is_registered(preview.sample_pending)
    finally:
        bpy.app.timers.unregister(preview.sample_pending)
    preview.sample_pending()
    np.testing.assert_allclose(pose_snapshot(obj), walked, atol=1e-6)
    assert not preview.pending_samples()


def test_sampling_suppresses_the_handler_and_goes_back_to_the_frame():
    s, obj, legs, _curve = following_hexapod()
    obj.procedural_legs.live_preview = True
    s.frame_set(17, subframe=0.25)
    frames = preview._stats["frames"]
    suppressed = preview._stats["suppressed"]
    track = body_motion.ensure_body_track(obj, s, force=True)
    assert preview._stats["suppressed"] - suppressed == len(track) == END - START + 1
    assert preview._stats["frames"] - frames <= 2  # only going back to frame 17 walks
    assert s.frame_current == 17 and s.frame_subframe == pytest.approx(0.25)


def test_sample_motion_operator_and_panel_line():
    s, obj, legs, _curve = following_hexapod()
    bpy.context.view_layer.objects.active = obj
    obj.procedural_legs.live_preview = True
    body_motion.clear_tracks()
    s.frame_set(5)
    assert body_motion.valid_track(obj, s) is None
    assert bpy.ops.procedural_legs.sample_motion() == {"FINISHED"}
    assert body_motion.valid_track(obj, s) is not None
    assert preview.walk_of(obj).states  # walked again at the current frame


def test_a_driver_driven_body_walks():
    plane()
    s = scene()
    obj, legs = hexapod()
    fcurve = obj.pose.bones["body"].driver_add("location", 1)
    fcurve.driver.type = "SCRIPTED"
    fcurve.driver.expression = "0.025 * max(frame - 1, 0)"
    obj.procedural_legs.live_preview = True
    walk = preview.walk_of(obj)
    assert walk.needs_track and "drivers on the body" in walk.notice
    assert not walk.setup.writes_body  # the driver owns the body's channels: no offset written there
    tips, bodies, slide = play(s, obj, legs, range(START, END + 1))
    travelled = bodies[-1][1, 3] - bodies[0][1, 3]
    assert travelled == pytest.approx(0.025 * (END - START), abs=1e-4)
    assert obj.pose.bones["body"].location.y == pytest.approx(0.025 * (END - START), abs=1e-5)
    assert np.all(tips[-1][:, 1] - tips[0][:, 1] > 0.6 * travelled)
    assert slide < 1e-3
    # The driver's expression is part of the track key.
    fcurve.driver.expression = "0.02 * max(frame - 1, 0)"
    s.frame_set(END - 1)
    assert body_motion.valid_track(obj, s) is None


def test_a_body_parented_to_an_animated_empty_walks():
    plane()
    s = scene()
    empty = bpy.data.objects.new("Carrier", None)
    s.collection.objects.link(empty)
    empty.keyframe_insert("location", index=1, frame=START)
    empty.location.y = 1.5
    empty.rotation_euler.z = -0.3
    empty.keyframe_insert("location", index=1, frame=END)
    empty.keyframe_insert("rotation_euler", index=2, frame=END)
    empty.location.y = 0.0
    empty.rotation_euler.z = 0.0
    empty.keyframe_insert("rotation_euler", index=2, frame=START)
    obj, legs = hexapod()
    obj.parent = empty
    obj.procedural_legs.live_preview = True
    walk = preview.walk_of(obj)
    assert walk.needs_track and "an animated parent" in walk.notice and walk.setup.writes_body
    tips, bodies, slide = play(s, obj, legs, range(START, END + 1))
    assert bodies[-1][1, 3] - bodies[0][1, 3] > 1.3
    assert np.all(tips[-1][:, 1] - tips[0][:, 1] > 0.9)
    assert slide < 1e-3
    # Editing the parent's keys invalidates the track.
    fcurve = next(f for f in body_motion._action_fcurves(empty.animation_data.action) if f.data_path == "location")
    fcurve.keyframe_points[-1].co.y = 2.0
    fcurve.update()
    s.frame_set(END)
    assert body_motion.valid_track(obj, s) is None


def test_an_armature_without_a_body_bone_on_a_follow_path_walks():
    # The object is the body: the preview writes its body offset into the object's own channels (under the
    # constraint) on every frame, so the track's key must read the user's values there, not the offset.
    end = 40
    obj = object_bodied_rig(frames=(START, end))
    _bones, legs = creatures.insect_bones(pairs=2)  # the legs object_bodied_rig added, in that order
    s = scene(end)
    scene_motion.follow_path(obj, curve_path(((0.0, 0.0), (0.2, 0.6), (0.6, 1.2))), START, end)
    obj.procedural_legs.live_preview = True
    walk = preview.walk_of(obj)
    assert walk.needs_track and walk.setup.body_bone is None and walk.setup.writes_body
    serial = body_motion.valid_track(obj, s, snapshots.snapshot_of(obj)).serial
    standing = preview._stats["standing"]
    tips, bodies, slide = play(s, obj, legs, range(START, end + 1))
    assert preview._stats["standing"] == standing and not preview.pending_samples()  # never stood
    assert preview.walk_of(obj) is walk and body_motion.valid_track(obj, s).serial == serial
    assert walk.simulated_steps == end - START  # one step per frame played
    assert int(walk.states[end].steps.sum()) >= 4
    assert np.linalg.norm(bodies[-1][:3, 3] - bodies[0][:3, 3]) > 1.0
    assert np.all(tips[-1][:, 1] - tips[0][:, 1] > 0.5)  # every foot came along
    assert slide < 1e-3
    played = {f: pose_snapshot(obj) for f in range(START, end + 1) if s.frame_set(f) is None}
    preview.invalidate(obj)
    for f in (end, 27, 9, 33):
        s.frame_set(f)
        np.testing.assert_allclose(pose_snapshot(obj), played[f], atol=1e-6, err_msg=f"frame {f}")
    # The user moving the object off the path (its own channels, under the constraint) makes the track stale.
    obj.location.x += 0.3
    s.frame_set(34)
    assert body_motion.valid_track(obj, s, snapshots.snapshot_of(obj)) is None
    preview.sample_pending()
    assert body_motion.valid_track(obj, s, snapshots.snapshot_of(obj)).serial != serial
    shown = body_world(obj)[:3, 3]
    assert np.linalg.norm(shown - bodies[34 - START][:3, 3]) == pytest.approx(0.3, abs=0.02)
    core_body = preview.walk_of(obj).states[34].body_matrix  # its origin: the hips' centre, above the object's
    assert np.linalg.norm(core_body[:2, 3] - shown[:2]) < 0.02  # walked from there


def rooted_hexapod():
    """A hexapod whose body bone hangs from a ``root`` bone, and its legs."""
    bones, legs = creatures.insect_bones(pairs=3, bones_per_leg=3)
    root = creatures.BoneSpec("root", (0.0, -0.6, 0.3), (0.0, -0.4, 0.3))
    bones = [root] + [dataclasses.replace(b, parent="root") if b.name == "body" else b for b in bones]
    obj = creatures.build_armature("Hex", bones)
    for leg in legs:
        ops.add_leg(obj, leg.bones[-1], len(leg.bones))
    obj.procedural_legs.preview_walk = False
    return obj, legs


def test_a_body_under_a_keyed_parent_bone_walks_one_step_per_frame():
    # The body's parent bone moves by its own keys: the body walks on its track, so going to the next frame
    # costs one step (the walk is not started anew every frame), and editing those keys starts it anew.
    plane()
    s = scene()
    obj, legs = rooted_hexapod()
    root = obj.pose.bones["root"]
    root.keyframe_insert("location", index=1, frame=START)
    root.location.y = 1.5
    root.keyframe_insert("location", index=1, frame=END)
    root.location.y = 0.0
    s.frame_set(START)
    obj.procedural_legs.live_preview = True
    walk = preview.walk_of(obj)
    assert walk.needs_track and "keyframes on parent bone 'root'" in walk.notice and walk.setup.writes_body
    frames = 20
    tips, bodies, slide = play(s, obj, legs, range(START, START + frames))
    assert preview.walk_of(obj) is walk and cached_once(walk, START) >= START + frames - 1
    last = START + frames - 1
    fcurve = next(f for f in body_motion._action_fcurves(obj.animation_data.action)
                  if f.data_path == 'pose.bones["root"].location')
    carried = fcurve.evaluate(last) - fcurve.evaluate(START)
    assert carried > 0.3 and bodies[-1][1, 3] - bodies[0][1, 3] == pytest.approx(carried, abs=0.02)  # by the root
    assert int(walk.states[last].steps.sum()) >= 3 and slide < 1e-3
    shown = pose_snapshot(obj)
    preview.invalidate(obj)
    s.frame_set(last)  # jumped to: the same pose
    np.testing.assert_allclose(pose_snapshot(obj), shown, atol=1e-6)
    # Editing one of the root's keys makes the track stale: the rig stands until it is sampled again.
    old = preview.walk_of(obj).states[last]
    fcurve.keyframe_points[-1].co.y = 3.0
    fcurve.update()
    s.frame_set(last)
    assert body_motion.valid_track(obj, s) is None and obj.session_uid in preview.pending_samples()
    preview.sample_pending()
    walk = preview.walk_of(obj)
    assert walk.states[last].body_matrix[1, 3] > old.body_matrix[1, 3] + 0.2  # the new keys move it further
    steps, cached = walk.simulated_steps, max(walk.states)
    s.frame_set(last + 1)
    assert walk.simulated_steps - steps == max(walk.states) - cached  # on from the cached frames, not the start


def test_keyframed_bodies_keep_the_analytic_path():
    plane()
    s = scene()
    obj, legs = hexapod()
    body = obj.pose.bones["body"]
    body.keyframe_insert("location", index=1, frame=START)
    body.location.y = 1.0
    body.keyframe_insert("location", index=1, frame=END)
    obj.procedural_legs.live_preview = True
    samplings = body_motion.stats["samplings"]
    s.frame_set(20)
    assert not preview.walk_of(obj).needs_track and preview.walk_of(obj).notice is None
    assert body_motion.ensure_body_track(obj, s) is None
    assert body_motion.stats["samplings"] == samplings
    assert preview.track_status(obj, s) is None


def test_simulate_range_samples_the_track_itself():
    s, obj, legs, _curve = following_hexapod()
    frames = range_walk.simulate_range(obj, s, bpy.context.evaluated_depsgraph_get(), START, 30)
    assert body_motion.valid_track(obj, s) is not None
    obj.procedural_legs.live_preview = True
    s.frame_set(30)
    walk = preview.walk_of(obj)
    for f, state in frames[::7]:
        assert same_state(state, walk.states[f])


def test_track_memory_is_bounded():
    budget = body_motion.TRACK_BUDGET
    try:
        s, obj, legs, _curve = following_hexapod()
        other, _ = hexapod("Other")
        scene_motion.follow_path(other, curve_path(), START, END)
        body_motion.TRACK_BUDGET = 128 * (END - START + 1) + 64  # room for one track
        body_motion.ensure_body_track(obj, s)
        body_motion.ensure_body_track(other, s)
        assert body_motion.tracks_bytes() <= body_motion.TRACK_BUDGET
        assert body_motion.valid_track(other, s) is not None and body_motion.stored_track(obj, s) is None
        s.frame_end = END + 100
        with pytest.raises(rig.RigError, match="too long"):
            body_motion.ensure_body_track(obj, s)
    finally:
        body_motion.TRACK_BUDGET = budget
