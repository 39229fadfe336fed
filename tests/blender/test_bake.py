"""The bake operator: a new action that replays the preview, the user's action kept and restorable,
key modes, NLA, undo, refusals, and nothing left behind by an error or a cancel."""

import math
from pathlib import Path

import bpy
import numpy as np
import pytest
from test_bake_helpers import action_fcurves, make_rig, record_feet

from procedural_legs.blender import action_api, bake, bake_keys, bake_samplers

FRAMES = list(range(1, 61))


def user_action_snapshot(action):
    return sorted((fc.data_path, fc.array_index, tuple(tuple(p.co) for p in fc.keyframe_points))
                  for fc in _curves_of(action))


def _curves_of(action):
    slot = action.slots[0] if action_api.LAYERED and len(action.slots) else None
    return action_api.fcurves(action_api.Target(action, slot))


def run_bake(**options):
    return bpy.ops.procedural_legs.bake(**options)


def test_every_frame_bake_replays_the_preview_within_a_tenth_of_a_millimetre():
    obj = make_rig()
    user_action = obj.animation_data.action
    before = user_action_snapshot(user_action)
    preview = record_feet(obj, FRAMES, preview=True)

    assert run_bake() == {"FINISHED"}

    action = obj.animation_data.action
    # named to come before the user's action: exporters write both in name order, importers play the first
    assert action is not user_action and action.name == "_HexapodWalk"
    assert not obj.procedural_legs.live_preview  # preview off so the keys play
    played = record_feet(obj, FRAMES, preview=False)
    assert np.abs(played - preview).max() < bake_keys.EXACT_TOLERANCE
    # the user's action: untouched, alive (a user through the settings), restorable
    assert user_action_snapshot(user_action) == before
    assert user_action.users >= 1
    assert obj.procedural_legs.bake_previous_action == user_action
    assert obj.procedural_legs.bake_action == action
    # every leg bone and the body carry keys on every frame, in the bones' rotation mode
    curves = {(fc.data_path, fc.array_index): fc for fc in action_fcurves(obj)}
    assert ('pose.bones["leg1_1.L"].rotation_quaternion', 3) in curves
    assert ('pose.bones["body"].location', 2) in curves
    assert ('["tag"]', 0) in curves  # the user's own animation goes on playing, as the user keyed it
    assert [tuple(p.co) for p in curves[('["tag"]', 0)].keyframe_points] == [(1.0, 0.0), (60.0, 1.0)]
    assert all(len(fc.keyframe_points) == len(FRAMES) for key, fc in curves.items() if key != ('["tag"]', 0))
    assert curves[('pose.bones["body"].location', 2)].group.name == "body"


def test_the_users_action_moving_the_object_is_baked_with_the_walk():
    obj = make_rig(walk="ACTION", frames=(1, 20))
    frames = list(range(1, 21))
    preview = record_feet(obj, frames, preview=True)
    run_bake()
    curves = {(fc.data_path, fc.array_index) for fc in action_fcurves(obj)}
    assert ("location", 1) in curves  # the body's own motion goes on playing
    played = record_feet(obj, frames, preview=False)
    assert np.abs(played - preview).max() < bake_keys.EXACT_TOLERANCE
    assert np.ptp(played[:, :, 1]) > 0.2


def test_a_walk_failing_during_the_bake_fails_it_and_changes_nothing(monkeypatch):
    from procedural_legs.blender import preview

    obj = make_rig()
    before = _state(obj)
    calls = []

    def fault(rig):
        calls.append(1)
        if len(calls) == 12:
            raise ValueError("injected")

    monkeypatch.setattr(preview, "fault_hook", fault)
    with pytest.raises(RuntimeError, match="injected"):
        run_bake()
    monkeypatch.setattr(preview, "fault_hook", None)
    after = _state(obj)
    assert after == before
    assert preview.status(obj) is not None or not obj.procedural_legs.live_preview


def test_api_path_matches_the_blender_version():
    obj = make_rig()
    run_bake()
    action = obj.animation_data.action
    if bpy.app.version >= (4, 4, 0):
        assert action_api.LAYERED
        assert obj.animation_data.action_slot is not None
        assert obj.animation_data.action_slot.identifier == "OBHexapod"
        assert not hasattr(action, "fcurves") or bpy.app.version < (5, 0, 0)
    else:
        assert not action_api.LAYERED
        assert len(action.fcurves) > 0


@pytest.mark.parametrize("mode", ["XYZ", "ZXY", "AXIS_ANGLE"])
def test_each_rotation_mode_bakes_its_own_channel(mode):
    obj = make_rig(rotation_mode=mode)
    preview = record_feet(obj, FRAMES, preview=True)
    run_bake()
    played = record_feet(obj, FRAMES, preview=False)
    assert np.abs(played - preview).max() < bake_keys.EXACT_TOLERANCE
    prop = "rotation_axis_angle" if mode == "AXIS_ANGLE" else "rotation_euler"
    paths = {fc.data_path for fc in action_fcurves(obj)}
    assert f'pose.bones["leg2_3.R"].{prop}' in paths
    assert 'pose.bones["leg2_3.R"].rotation_quaternion' not in paths


def test_keys_every_n_frames():
    obj = make_rig()
    run_bake(key_mode="STEP", step=5)
    for fcurve in action_fcurves(obj):
        if fcurve.data_path == '["tag"]':  # the user's own keys (1 and 60), carried as they are
            continue
        frames = [p.co[0] for p in fcurve.keyframe_points]
        assert frames == [*range(1, 60, 5), 60]


@pytest.mark.parametrize("interpolation", ["LINEAR", "BEZIER"])
def test_reduced_keys_keep_the_feet_within_a_millimetre(interpolation):
    obj = make_rig(frames=(1, 120))
    frames = list(range(1, 121))
    preview = record_feet(obj, frames, preview=True)
    run_bake(key_mode="REDUCE", tolerance=0.001, interpolation=interpolation)
    played = record_feet(obj, frames, preview=False)
    assert np.abs(np.linalg.norm(played - preview, axis=2)).max() <= 0.001
    keys = sum(len(fc.keyframe_points) for fc in action_fcurves(obj))
    every = len(action_fcurves(obj)) * len(frames)
    # fewer keys; how many fewer depends on how smooth the walk is (its leg rotations jump at lift-off)
    assert keys < every


def test_reduced_keys_of_a_standing_rig_are_two_per_curve():
    obj = make_rig(walk=None)
    frames = list(range(1, 61))
    preview = record_feet(obj, frames, preview=True)
    run_bake(key_mode="REDUCE", tolerance=0.001)
    played = record_feet(obj, frames, preview=False)
    assert np.linalg.norm(played - preview, axis=2).max() <= 0.001
    counts = {len(fc.keyframe_points) for fc in action_fcurves(obj)}
    assert max(counts) <= 4, counts


def test_bake_on_an_nla_track():
    obj = make_rig()
    user_action = obj.animation_data.action
    preview = record_feet(obj, FRAMES, preview=True)
    run_bake(use_nla=True)
    anim = obj.animation_data
    assert anim.action is None
    track = anim.nla_tracks[obj.procedural_legs.bake_nla_track]
    assert track.strips[0].action.name == "_HexapodWalk" and track.strips[0].frame_start == 1
    assert obj.procedural_legs.bake_previous_action == user_action
    played = record_feet(obj, FRAMES, preview=False)
    assert np.abs(played - preview).max() < bake_keys.EXACT_TOLERANCE
    assert bpy.ops.procedural_legs.restore_action() == {"FINISHED"}
    assert anim.action == user_action and track.mute


def test_restore_and_save_reload_keep_the_users_action(tmp_path):
    obj = make_rig()
    user_name = obj.animation_data.action.name
    run_bake()
    path = str(Path(tmp_path) / "baked.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    obj = bpy.data.objects["Hexapod"]
    assert user_name in bpy.data.actions  # not orphaned: it survived save and reload
    assert obj.animation_data.action.name == "_HexapodWalk"
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.procedural_legs.restore_action() == {"FINISHED"}
    assert obj.animation_data.action.name == user_name
    if action_api.LAYERED:
        assert obj.animation_data.action_slot is not None
    bpy.context.scene.frame_set(31)
    assert obj["tag"] == pytest.approx(30 / 59, abs=1e-6)  # the user's animation plays again
    # and the channels only the bake animated are back to the user's pose (here: the rest pose)
    for pose_bone in obj.pose.bones:
        assert tuple(pose_bone.rotation_quaternion) == (1.0, 0.0, 0.0, 0.0), pose_bone.name
        assert tuple(pose_bone.location) == (0.0, 0.0, 0.0), pose_bone.name
    assert "_HexapodWalk" in bpy.data.actions  # the bake is kept too


def test_rebake_samples_the_users_action_not_the_previous_bake():
    obj = make_rig()
    user_action = obj.animation_data.action
    preview = record_feet(obj, FRAMES, preview=True)
    run_bake()
    first = obj.animation_data.action
    run_bake()
    second = obj.animation_data.action
    # each bake named to come first of the user's action and the earlier bake (kept in the file)
    assert second is not first and (first.name, second.name) == ("_HexapodWalk", "__HexapodWalk")
    assert obj.procedural_legs.bake_previous_action == user_action
    played = record_feet(obj, FRAMES, preview=False)
    assert np.abs(played - preview).max() < bake_keys.EXACT_TOLERANCE


def test_rig_without_an_action():
    obj = make_rig(walk=False)
    preview = record_feet(obj, FRAMES, preview=True)
    run_bake()
    assert obj.procedural_legs.bake_previous_action is None
    assert np.abs(record_feet(obj, FRAMES, preview=False) - preview).max() < bake_keys.EXACT_TOLERANCE
    bpy.ops.procedural_legs.restore_action()
    assert obj.animation_data.action is None


def test_frame_range_argument_and_current_frame_kept():
    obj = make_rig()
    bpy.context.scene.frame_set(7)
    run_bake(frame_start=10, frame_end=20)
    assert bpy.context.scene.frame_current == 7
    frames = sorted({p.co[0] for fc in action_fcurves(obj) for p in fc.keyframe_points if fc.data_path != '["tag"]'})
    assert frames == list(range(10, 21))  # the walk's keys; the user's own (1 and 60) go on as they are


def _state(obj):
    anim = obj.animation_data
    return {
        "actions": sorted(a.name for a in bpy.data.actions),
        "action": anim.action.name if anim and anim.action else None,
        "tracks": len(anim.nla_tracks) if anim else 0,
        "preview": obj.procedural_legs.live_preview,
        "previous": obj.procedural_legs.bake_previous_action,
        "frame": bpy.context.scene.frame_current,
    }


def test_refusals_report_an_error_and_change_nothing():
    obj = make_rig()
    before = _state(obj)
    with pytest.raises(RuntimeError, match="Empty frame range"):
        run_bake(frame_start=30, frame_end=10)
    rest = tuple(obj.procedural_legs.legs[1].rest_position)
    obj.procedural_legs.legs[1].rest_position = (9.0, 0.0, 0.0)
    with pytest.raises(RuntimeError, match="farther than the leg"):  # a problem the panel lists
        run_bake()
    obj.procedural_legs.legs[1].rest_position = rest
    obj.procedural_legs.legs[2].tip_bone = "no such bone"
    with pytest.raises(RuntimeError, match="no such bone"):
        run_bake()
    obj.procedural_legs.legs.clear()
    with pytest.raises(RuntimeError, match="no legs"):
        run_bake()
    assert _state(obj) == before


def test_linked_armature_is_refused(tmp_path):
    make_rig()
    library = str(Path(tmp_path) / "library.blend")
    bpy.ops.wm.save_as_mainfile(filepath=library)
    bpy.ops.wm.read_homefile(use_empty=True)
    with bpy.data.libraries.load(library, link=True) as (source, target):
        target.objects = ["Hexapod"]
    obj = target.objects[0]
    bpy.context.scene.collection.objects.link(obj)
    assert obj.library is not None
    actions = sorted(a.name for a in bpy.data.actions)
    with bpy.context.temp_override(object=obj, active_object=obj):
        with pytest.raises(RuntimeError, match="linked"):
            run_bake()
    assert sorted(a.name for a in bpy.data.actions) == actions


def test_an_error_half_way_leaves_nothing_behind(monkeypatch):
    obj = make_rig()
    obj.procedural_legs.live_preview = True
    bpy.context.scene.frame_set(5)
    before = _state(obj)
    real = bake_samplers.FrameSetDriver.pose

    def failing(self, frame):
        if frame == 30:
            raise ValueError("walk exploded")
        real(self, frame)

    monkeypatch.setattr(bake_samplers.FrameSetDriver, "pose", failing)
    with pytest.raises(RuntimeError, match="walk exploded"):
        run_bake()
    assert _state(obj) == before


def test_an_error_after_install_is_rolled_back_too(monkeypatch):
    obj = make_rig()
    before = _state(obj)
    real = bake._RigBake._refine

    def failing(*args):
        raise ValueError("refine failed")

    monkeypatch.setattr(bake._RigBake, "_refine", failing)
    monkeypatch.setattr(bake, "reduce_keys", lambda values, tolerance: np.array([0, len(values) - 1]))
    with pytest.raises(RuntimeError, match="refine failed"):
        run_bake(key_mode="REDUCE")
    assert _state(obj) == before
    assert real is not None


def test_cancel_part_way_leaves_nothing_behind():
    obj = make_rig()
    before = _state(obj)
    job = bake.BakeJob(bpy.context.scene, obj, 1, 60)
    steps = job.steps()
    fractions = [next(steps) for _ in range(3)]
    assert fractions == sorted(fractions) and 0 < fractions[-1] < 1
    job.cancel()
    assert _state(obj) == before


def test_progress_runs_from_start_to_one():
    obj = make_rig()
    fractions = list(bake.BakeJob(bpy.context.scene, obj, 1, 60, mode="REDUCE").steps())
    assert fractions == sorted(fractions) and fractions[-1] == 1.0 and len(fractions) > 5


def test_undo_returns_to_before_the_bake():
    obj = make_rig()
    bpy.ops.ed.undo_push(message="before bake")
    before = _state(obj)
    assert bpy.ops.procedural_legs.bake("EXEC_DEFAULT", True) == {"FINISHED"}
    assert _state(bpy.data.objects["Hexapod"]) != before
    bpy.ops.ed.undo()
    obj = bpy.data.objects["Hexapod"]
    assert _state(obj) == before
    assert not any(a.name.endswith("HexapodWalk") for a in bpy.data.actions)


def test_keys_go_in_without_keyframe_insert():
    source = "".join(Path(m.__file__).read_text() for m in (bake, bake_keys, bake_samplers, action_api))
    assert "keyframe_insert" not in source.replace("never ``keyframe_insert``", "").replace(
        "(no keyframe_insert)", "").replace("never per-key keyframe_insert", "")
    assert "foreach_set(\"co\"" in source


def test_bake_channels_writes_given_values_into_a_new_action():
    obj = make_rig(walk=False)
    frames = np.arange(1, 11)
    angle = np.linspace(0.0, 1.0, 10)
    quaternions = np.stack([np.cos(angle / 2), np.sin(angle / 2), 0 * angle, 0 * angle], axis=1)
    target = bake_keys.bake_channels(obj, frames, {
        bake_keys.bone_path("leg1_2.L", "rotation_quaternion"): quaternions,
        "location": np.stack([angle, 0 * angle, 0 * angle], axis=1),
    }, name="Given")
    assert obj.animation_data is None  # not assigned by bake_channels
    action_api.assign(obj, target)
    bpy.context.scene.frame_set(10)
    assert obj.location.x == pytest.approx(1.0)
    assert obj.pose.bones["leg1_2.L"].rotation_quaternion.angle == pytest.approx(1.0, abs=1e-5)
    assert math.isclose(len(action_api.fcurves(target)), 7)


def test_invoke_in_background_bakes_at_once():
    obj = make_rig(frames=(1, 240))
    assert bpy.ops.procedural_legs.bake("INVOKE_DEFAULT") == {"FINISHED"}
    assert obj.animation_data.action.name == "_HexapodWalk"


def test_reduction_that_cannot_converge_falls_back_to_every_frame(monkeypatch):
    monkeypatch.setattr(bake._RigBake, "_refine", lambda self, keys, *args: keys)
    monkeypatch.setattr(bake, "reduce_keys", lambda values, tolerance: np.array([0, len(values) - 1]))
    obj = make_rig(frames=(1, 30))
    result = bake.bake(obj, mode="REDUCE")
    assert len(result.attempts) == 9 and result.attempts[0] > 0.001
    assert result.verified and result.max_foot_error < bake_keys.EXACT_TOLERANCE
    assert result.keys == (result.fcurves - 1) * 30 + 2  # the user's curve: their 2 keys


def test_many_rigs_bake_in_one_pass_all_or_nothing():
    first = make_rig(name="First")
    second = make_rig(name="Second")
    second.location.x = 3.0
    preview = {o.name: record_feet(o, FRAMES, preview=True) for o in (first, second)}
    for obj in (first, second):
        obj.procedural_legs.live_preview = False
    results = bake.bake_many([first, second])
    assert [r.action_name for r in results] == ["_FirstWalk", "_SecondWalk"]
    for obj in (first, second):
        assert np.abs(record_feet(obj, FRAMES, preview=False) - preview[obj.name]).max() < bake_keys.EXACT_TOLERANCE
    # one rig that cannot be baked: nothing changes on the other either
    third = make_rig(name="Third")
    third.procedural_legs.legs.clear()
    actions = sorted(a.name for a in bpy.data.actions)
    with pytest.raises(bake_keys.BakeError, match="no legs"):
        bake.bake_many([first, third])
    assert sorted(a.name for a in bpy.data.actions) == actions


def test_restore_never_orphans_an_action_the_rig_plays():
    obj = make_rig()
    user = obj.animation_data.action
    run_bake()
    assert bake.restore_previous_action(obj) == user.name
    with pytest.raises(bake_keys.BakeError, match="not playing its bake"):
        bake.restore_previous_action(obj)  # a second restore would take the user's action off again
    assert obj.animation_data.action == user and user.users >= 1
    assert not bpy.ops.procedural_legs.restore_action.poll()

    run_bake()
    other = bpy.data.actions.new("Other")
    obj.animation_data.action = other  # assigned by hand after the bake
    with pytest.raises(bake_keys.BakeError, match="plays 'Other'"):
        bake.restore_previous_action(obj)
    assert obj.animation_data.action == other and other.users == 1
