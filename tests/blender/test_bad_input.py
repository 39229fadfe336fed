"""Bad input never reaches the user's data (issue 16): non-finite or absurd settings, degenerate matrices,
bones renamed or re-moded during the preview, the body's keyed scale, bookkeeping in presets, hostile preset
files, a full preview cache and repeated bakes."""

import math

import bpy
import pytest
from mathutils import Euler, Quaternion
from test_bake_helpers import action_fcurves, make_rig
from test_preview import START, hexapod, plane, scene

from procedural_legs.blender import bake, preview, problems, snapshots, user_channels

NAN, INF = float("nan"), float("inf")


def channels(obj):
    """Every transform channel of the object and its pose bones, as Blender stores them."""
    out = [(None, obj.rotation_mode, tuple(obj.location), tuple(obj.rotation_euler), tuple(obj.scale))]
    for pb in obj.pose.bones:
        out.append((pb.name, pb.rotation_mode, tuple(pb.location), tuple(pb.rotation_quaternion),
                    tuple(pb.rotation_axis_angle), tuple(pb.rotation_euler), tuple(pb.scale)))
    return out


def all_finite(obj):
    return all(math.isfinite(v) for row in channels(obj) for part in row[2:] for v in part)


def posed_rig(**options):
    """A walking hexapod on a plane with a user's own rotation on a tip bone and a static body offset."""
    plane()
    s = scene()
    obj, legs = hexapod(**options)
    obj.pose.bones[legs[0].bones[-1]].rotation_quaternion = Quaternion((1.0, 0.2, 0.0, 0.1)).normalized()
    obj.pose.bones["body"].location = (0.0, 0.0, 0.02)
    return s, obj, legs


# -- 1. non-finite and absurd settings -----------------------------------------------------------------


@pytest.mark.parametrize("setting, value, shown", [
    ("body_smoothing", NAN, "Smoothing"),
    ("body_smoothing", INF, "Smoothing"),  # clamped to 3.4e38 by Blender
    ("preview_turn_rate", NAN, "Turn Rate"),
    ("preview_velocity", (INF, 0.0, 0.0), "Velocity"),
    ("preview_velocity", (1e30, 0.0, 0.0), "Velocity"),
    ("max_ray_distance", 1e30, "Ray Distance"),
])
@pytest.mark.parametrize("when", ["before", "during"])
def test_a_non_finite_or_absurd_setting_is_listed_and_the_preview_never_writes_it(setting, value, shown, when,
                                                                                  capsys, tmp_path):
    s, obj, _legs = posed_rig()
    settings = obj.procedural_legs
    before = channels(obj)
    if when == "during":
        settings.live_preview = True
        for f in range(START, START + 4):
            s.frame_set(f)
        assert settings.live_preview and channels(obj) != before
    capsys.readouterr()
    setattr(settings, setting, value)
    found = [p for p in problems.find_problems(obj) if p.code == problems.NOT_FINITE]
    assert len(found) == 1 and found[0].leg_index is None and shown in found[0].message
    if when == "before":
        settings.live_preview = True
    for f in range(START + 4, START + 10):
        s.frame_set(f)
        assert all_finite(obj)
    assert not settings.live_preview
    assert preview.status(obj) == found[0].message
    printed = capsys.readouterr().out
    assert printed.count("switched off") == 1 and "Traceback" not in printed
    assert channels(obj) == before  # the user's channels, bit for bit
    assert snapshots.SNAPSHOT_PROPERTY not in obj.keys()
    path = str(tmp_path / "bad.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    obj = bpy.data.objects["Hex"]
    assert channels(obj) == before and snapshots.SNAPSHOT_PROPERTY not in obj.keys()
    s = bpy.context.scene
    s.frame_set(3)
    assert channels(obj) == before


def test_a_non_finite_pose_is_never_written_even_when_the_checks_miss_it(monkeypatch, capsys):
    s, obj, _legs = posed_rig()
    before = channels(obj)
    monkeypatch.setattr(problems, "value_problems", lambda obj: [], raising=False)
    obj.procedural_legs.preview_velocity = (NAN, 0.0, 0.0)  # the walk itself now computes NaN
    obj.procedural_legs.live_preview = True
    for f in range(START, START + 4):
        s.frame_set(f)
        assert all_finite(obj)
    assert not obj.procedural_legs.live_preview
    assert "non-finite" in preview.status(obj) and "Hex" in preview.status(obj)
    assert capsys.readouterr().out.count("switched off") == 1
    assert channels(obj) == before


def test_the_snapshot_never_takes_a_nan_for_a_users_edit():
    s, obj, _legs = posed_rig()
    obj.procedural_legs.live_preview = True
    s.frame_set(3)
    body = obj.pose.bones["body"]
    snapshot = snapshots.snapshot_of(obj)
    user = snapshot.values["body"]["location"]
    snapshot.written["body"]["location"] = (NAN, NAN, NAN)
    body.location = (NAN, NAN, NAN)  # as if the preview had written NaN
    snapshot.sync(obj, user_channels.animated_channels(obj))
    assert snapshot.values["body"]["location"] == user


# -- 2. degenerate matrices --------------------------------------------------------------------------


@pytest.mark.parametrize("where", ["object", "body bone", "parent"])
def test_a_zero_scale_is_a_setup_problem_the_preview_and_the_bake_refuse(where, capsys):
    s, obj, _legs = posed_rig()
    if where == "object":
        obj.scale = (0.0, 0.0, 0.0)
        name = "Object 'Hex'"
    elif where == "body bone":
        obj.pose.bones["body"].scale = (1.0, 0.0, 1.0)
        name = "Bone 'body'"
    else:
        parent = bpy.data.objects.new("Holder", None)
        s.collection.objects.link(parent)
        obj.parent = parent
        parent.scale = (0.0, 1.0, 1.0)
        bpy.context.view_layer.update()
        name = "Object 'Hex'"
    found = [p for p in problems.find_problems(obj) if p.code == getattr(problems, "DEGENERATE", "DEGENERATE")]
    assert len(found) == 1 and found[0].message.startswith(name) and "scale" in found[0].message
    before = channels(obj)
    capsys.readouterr()
    obj.procedural_legs.live_preview = True
    s.frame_set(2)
    assert not obj.procedural_legs.live_preview and preview.status(obj) == found[0].message
    printed = capsys.readouterr().out
    assert "Traceback" not in printed and "invert" not in printed
    assert channels(obj) == before
    bpy.context.view_layer.objects.active = obj
    actions = set(bpy.data.actions)
    with pytest.raises(RuntimeError, match="zero or broken scale"):
        bpy.ops.procedural_legs.bake()
    assert set(bpy.data.actions) == actions and channels(obj) == before


def test_a_bake_never_writes_a_non_finite_key(monkeypatch):
    obj = make_rig(frames=(1, 20))
    user_action = obj.animation_data.action
    before = channels(obj)
    monkeypatch.setattr(problems, "value_problems", lambda obj: [], raising=False)
    obj.procedural_legs.preview_velocity = (NAN, 0.0, 0.0)
    actions = set(bpy.data.actions)
    with pytest.raises(bake.BakeError, match="non-finite"):
        bake.bake(obj)
    assert set(bpy.data.actions) == actions
    assert obj.animation_data.action == user_action and channels(obj) == before


# -- 3. bones renamed or re-moded during the preview -----------------------------------------------


def test_a_leg_bone_renamed_during_the_preview_gets_the_users_rotation_back():
    s, obj, legs = posed_rig()
    tip = legs[0].bones[-1]
    before = channels(obj)
    user = tuple(obj.pose.bones[tip].rotation_quaternion)
    obj.procedural_legs.live_preview = True
    for f in range(START, START + 8):
        s.frame_set(f)
    assert tuple(obj.pose.bones[tip].rotation_quaternion) != user
    obj.data.bones[tip].name = "renamed_tip"
    for f in range(START + 8, START + 12):
        s.frame_set(f)
    obj.procedural_legs.live_preview = False
    assert tuple(obj.pose.bones["renamed_tip"].rotation_quaternion) == user
    after = channels(obj)
    assert [row[1:] for row in after] == [row[1:] for row in before]  # every channel, the names aside


@pytest.mark.parametrize("mode", ["XYZ", "AXIS_ANGLE", "ZXY"])
def test_a_rotation_mode_changed_during_the_preview_is_kept_with_the_users_rotation(mode):
    s, obj, legs = posed_rig()
    knee = obj.pose.bones[legs[1].bones[1]]
    knee.rotation_quaternion = Quaternion((0.9, 0.1, 0.3, 0.0)).normalized()
    user = Quaternion(knee.rotation_quaternion)
    obj.procedural_legs.live_preview = True
    for f in range(START, START + 6):
        s.frame_set(f)
    knee.rotation_mode = mode
    for f in range(START + 6, START + 9):
        s.frame_set(f)
    obj.procedural_legs.live_preview = False
    assert knee.rotation_mode == mode
    assert tuple(knee.rotation_quaternion) == tuple(user)
    if mode == "AXIS_ANGLE":
        angle, *axis = knee.rotation_axis_angle
        restored = Quaternion(axis, angle)
    else:
        restored = Euler(knee.rotation_euler, mode).to_quaternion()
    assert abs(restored.dot(user)) == pytest.approx(1.0, abs=1e-6)


# -- 4. the body's keyed scale -----------------------------------------------------------------------


def _key_body_scale(obj):
    body = obj.pose.bones["body"]
    for frame, value in ((1, 1.0), (30, 1.3), (60, 1.0)):
        body.scale = (value, value, value)
        body.keyframe_insert("scale", frame=frame)
    body.scale = (1.0, 1.0, 1.0)


def test_keys_on_the_body_bones_scale_pass_through_the_preview():
    obj = make_rig(frames=(1, 60))
    _key_body_scale(obj)
    s = bpy.context.scene
    obj.procedural_legs.live_preview = True
    for frame in range(1, 31):
        s.frame_set(frame)
    assert tuple(obj.pose.bones["body"].scale) == pytest.approx((1.3, 1.3, 1.3), abs=1e-5)
    s.frame_set(45)
    curves = user_channels.animated_channels(obj)
    expected = obj.animation_data.action and curves['pose.bones["body"].scale'][0].evaluate(45)
    assert obj.pose.bones["body"].scale[0] == pytest.approx(expected, abs=1e-5)


@pytest.mark.parametrize("direct", [True, False])
def test_keys_on_the_body_bones_scale_pass_through_the_bake(direct):
    obj = make_rig(frames=(1, 60))
    _key_body_scale(obj)
    result = bake.bake(obj, direct=direct)
    assert result.method == ("direct" if direct else "frame_set")
    curves = {(fc.data_path, fc.array_index): fc for fc in action_fcurves(obj)}
    scale = [curves[('pose.bones["body"].scale', i)] for i in range(3)]
    for frame, value in ((1, 1.0), (30, 1.3), (45, 1.15), (60, 1.0)):
        assert [fc.evaluate(frame) for fc in scale] == pytest.approx([value] * 3, abs=1e-4)


# -- 9. baking twice ----------------------------------------------------------------------------------


def test_two_bakes_both_survive_save_and_reload(tmp_path):
    obj = make_rig(frames=(1, 20))
    user_action = obj.animation_data.action.name
    bake.bake(obj)
    first = obj.animation_data.action.name
    bake.bake(obj)
    second = obj.animation_data.action.name
    assert first != second
    assert bpy.data.actions[first].use_fake_user  # kept: nothing else uses it any more
    path = str(tmp_path / "twice.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    assert {first, second, user_action} <= set(bpy.data.actions.keys())
    obj = bpy.data.objects["Hexapod"]
    assert obj.animation_data.action.name == second
    assert len(action_fcurves(obj, bpy.data.actions[first])) == len(action_fcurves(obj))
    assert bake.restore_previous_action(obj) == user_action


def test_a_tiny_uniform_scale_is_no_problem():
    _s, obj, _legs = posed_rig()
    obj.scale = (1e-4, 1e-4, 1e-4)  # a rig modelled in other units
    bpy.context.view_layer.update()
    assert not [p for p in problems.find_problems(obj) if p.code == getattr(problems, "DEGENERATE", "DEGENERATE")]


def test_a_body_scale_keyed_to_zero_stops_the_preview_with_a_message(capsys):
    s, obj, _legs = posed_rig()
    body = obj.pose.bones["body"]
    for frame, value in ((START, 1.0), (START + 4, 0.0)):
        body.scale = (value, value, value)
        body.keyframe_insert("scale", frame=frame)
    s.frame_set(START + 2)
    before = channels(obj)
    capsys.readouterr()
    obj.procedural_legs.live_preview = True
    for f in range(START, START + 6):
        s.frame_set(f)
        assert all_finite(obj)
    assert not obj.procedural_legs.live_preview
    assert "zero scale" in preview.status(obj) and "'Hex'" in preview.status(obj)
    printed = capsys.readouterr().out
    assert printed.count("switched off") == 1 and "Traceback" not in printed
    s.frame_set(START + 2)
    assert channels(obj) == before
    actions = set(bpy.data.actions)
    for direct in (True, False):
        with pytest.raises(bake.BakeError, match="'Hex'"):
            bake.bake(obj, direct=direct)
        assert set(bpy.data.actions) == actions and channels(obj) == before
