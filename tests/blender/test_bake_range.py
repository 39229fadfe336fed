"""Bake a range into the rig's own bake, clear a range of it: every key outside the range bit for bit as it was,
the keys inside a full bake's; never the user's own action (an ERROR report, CANCELLED, nothing changed); undo."""

from types import SimpleNamespace

import bpy
import numpy as np
import pytest
from test_bake_helpers import action_fcurves, make_rig

from procedural_legs.blender import bake, bake_keys, bake_ops

A, B = 40, 60


def _keys(obj):
    """{(data_path, index): read_keys of the curve} of the action the rig plays."""
    return {(fc.data_path, fc.array_index): bake_keys.read_keys(fc) for fc in action_fcurves(obj)}


USERS = ('["tag"]', 0)  # the user's own curve (make_rig's): the bake carries it as it is, not keyed a frame


def _walk(keys):
    return {curve: data for curve, data in keys.items() if curve != USERS}


def _split(keys, inside):
    """The keys of each curve outside A..B (inside=False) or inside it."""
    result = {}
    for curve, data in keys.items():
        x = data["co"][:, 0]
        mask = (x >= A) & (x <= B) if inside else (x < A) | (x > B)
        result[curve] = {prop: values[mask] for prop, values in data.items()}
    return result


def _assert_bit_identical(before, after):
    assert before.keys() == after.keys()
    for curve, data in before.items():
        for prop, values in data.items():
            assert values.tobytes() == after[curve][prop].tobytes(), (curve, prop)


def _keys_equal(first, second):
    return first.keys() == second.keys() and all(first[p].tobytes() == second[p].tobytes() for p in first)


def _baked_rig():
    obj = make_rig(frames=(1, 120))
    assert bpy.ops.procedural_legs.bake() == {"FINISHED"}
    return obj


def _execute(operator_class, **properties):
    """An operator's execute() run directly: its return value and its reports [(type, message)]."""
    reports = []
    stand_in = SimpleNamespace(report=lambda kind, message: reports.append(("".join(sorted(kind)), message)),
                               properties=SimpleNamespace(is_property_set=lambda name: True), **properties)
    stand_in._frames = lambda context: operator_class._frames(stand_in, context)
    stand_in._make_job = lambda context: operator_class._make_job(stand_in, context)
    return operator_class.execute(stand_in, bpy.context), reports


def test_a_range_baked_into_the_bake_gives_a_full_bakes_keys_and_keeps_the_others_bit_for_bit():
    obj = _baked_rig()
    full = _keys(obj)  # the full bake's keys, every frame 1..120
    # spoil the keys inside the range (and add a subframe key) so the range bake has something to redo
    for fcurve in action_fcurves(obj):
        for point in fcurve.keyframe_points:
            if A <= point.co.x <= B:
                point.co.y += 0.25
                point.handle_left.y += 0.25
                point.handle_right.y += 0.25
        fcurve.keyframe_points.insert(50.5, 3.0)
    before = _keys(obj)
    baked = obj.animation_data.action

    assert bpy.ops.procedural_legs.bake(frame_start=A, frame_end=B, into_bake=True) == {"FINISHED"}

    assert obj.animation_data.action == baked == obj.procedural_legs.bake_action  # no new action, same bake
    assert not any(a.name.endswith("HexapodWalk.001") for a in bpy.data.actions)
    after = _keys(obj)
    _assert_bit_identical(_split(before, inside=False), _split(after, inside=False))
    inside, expected = _split(after, inside=True), _split(full, inside=True)
    assert _keys_equal(inside[USERS], expected[USERS])  # the user's keys inside as they are (the spoiling undone)
    for curve, data in _walk(inside).items():
        assert np.array_equal(data["co"][:, 0], np.arange(A, B + 1)), curve  # one key a frame, A and B new
        assert np.abs(data["co"][:, 1] - expected[curve]["co"][:, 1]).max() <= 1e-6, curve
    # the rig plays the same walk as the full bake on every frame of the range
    walked = [fc for fc in action_fcurves(obj) if (fc.data_path, fc.array_index) != USERS]
    assert np.abs(np.array([fc.evaluate(55.0) for fc in walked]) -
                  np.array([full[(fc.data_path, fc.array_index)]["co"][54, 1] for fc in walked])).max() <= 1e-6


def test_a_sparse_range_keeps_the_keys_outside_and_replaces_those_inside():
    obj = _baked_rig()
    before = _keys(obj)
    result = bake.bake_range(obj, A, B, mode="SPARSE")
    after = _keys(obj)
    _assert_bit_identical(_split(before, inside=False), _split(after, inside=False))
    inside = _split(after, inside=True)
    assert 0 < result.keys == sum(len(d["co"]) for d in inside.values()) < sum(
        len(d["co"]) for d in _split(before, inside=True).values())
    assert all(d["co"][0, 0] == A and d["co"][-1, 0] == B for d in _walk(inside).values())  # keys at A and B


def test_clear_range_removes_the_keys_inside_and_keeps_the_others_bit_for_bit():
    obj = _baked_rig()
    before = _keys(obj)
    assert bpy.ops.procedural_legs.clear_baked_range(frame_start=A, frame_end=B) == {"FINISHED"}
    after = _keys(obj)
    assert all(len(d["co"]) == 0 for d in _split(after, inside=True).values())
    _assert_bit_identical(_split(before, inside=False), _split(after, inside=False))
    assert all(len(d["co"]) == 120 - (B - A + 1) for d in _walk(after).values())


def test_range_bake_and_clear_refuse_the_users_own_action_and_change_nothing():
    obj = _baked_rig()
    assert bpy.ops.procedural_legs.restore_action() == {"FINISHED"}
    user_action = obj.animation_data.action
    assert user_action.name == "HexapodUserAction"
    user_before = _keys(obj)
    baked_before = {(fc.data_path, fc.array_index): bake_keys.read_keys(fc)
                    for fc in action_fcurves(obj, obj.procedural_legs.bake_action)}
    actions = sorted(a.name for a in bpy.data.actions)
    for operator_class, properties in (
            (bake_ops.PROCEDURAL_LEGS_OT_bake, {"into_bake": True, "key_mode": "EVERY", "step": 1, "tolerance": 1e-3,
                                                "use_nla": False, "interpolation": "LINEAR"}),
            (bake_ops.PROCEDURAL_LEGS_OT_clear_baked_range, {})):
        result, reports = _execute(operator_class, frame_start=A, frame_end=B, **properties)
        assert result == {"CANCELLED"}
        assert len(reports) == 1 and reports[0][0] == "ERROR" and "never the user's action" in reports[0][1]
    with pytest.raises(RuntimeError, match="plays 'HexapodUserAction', not its bake"):
        bpy.ops.procedural_legs.bake(frame_start=A, frame_end=B, into_bake=True)
    assert obj.animation_data.action == user_action
    _assert_bit_identical(user_before, _keys(obj))
    _assert_bit_identical(baked_before, {(fc.data_path, fc.array_index): bake_keys.read_keys(fc)
                                         for fc in action_fcurves(obj, obj.procedural_legs.bake_action)})
    assert sorted(a.name for a in bpy.data.actions) == actions


def test_a_rig_without_a_bake_is_refused():
    obj = make_rig()
    with pytest.raises(RuntimeError, match="has no baked action"):
        bpy.ops.procedural_legs.bake(frame_start=A, frame_end=B, into_bake=True)
    with pytest.raises(bake.BakeError, match="has no baked action"):
        bake.clear_range(obj, A, B)
    with pytest.raises(bake.BakeError, match="Empty frame range"):
        bake.clear_range(obj, B, A)


@pytest.mark.parametrize("operation", ["bake", "clear"])
def test_undo_restores_the_keys_before_the_range(operation):
    assert {"REGISTER", "UNDO"} <= bake_ops.PROCEDURAL_LEGS_OT_clear_baked_range.bl_options
    assert {"REGISTER", "UNDO"} <= bake_ops.PROCEDURAL_LEGS_OT_bake.bl_options
    obj = _baked_rig()
    for fcurve in action_fcurves(obj):  # inside keys a range bake changes
        for point in fcurve.keyframe_points:
            if A <= point.co.x <= B:
                point.co.y += 0.25
    bpy.ops.ed.undo_push(message="before the range")
    before = _keys(obj)
    if operation == "bake":
        assert bpy.ops.procedural_legs.bake("EXEC_DEFAULT", True, frame_start=A, frame_end=B,
                                            into_bake=True) == {"FINISHED"}
    else:
        assert bpy.ops.procedural_legs.clear_baked_range("EXEC_DEFAULT", True, frame_start=A,
                                                         frame_end=B) == {"FINISHED"}
    changed = _keys(bpy.data.objects["Hexapod"])
    assert any(changed[c]["co"].tobytes() != before[c]["co"].tobytes() for c in before)
    bpy.ops.ed.undo()
    _assert_bit_identical(before, _keys(bpy.data.objects["Hexapod"]))


def test_a_bake_on_an_nla_track_takes_a_range_too():
    obj = make_rig(frames=(1, 120))
    assert bpy.ops.procedural_legs.bake(use_nla=True) == {"FINISHED"}
    baked = obj.procedural_legs.bake_action
    assert obj.animation_data.action is None and baked is not None

    def keys():
        return {(fc.data_path, fc.array_index): bake_keys.read_keys(fc) for fc in action_fcurves(obj, baked)}

    before = keys()
    assert bpy.ops.procedural_legs.clear_baked_range(frame_start=A, frame_end=B) == {"FINISHED"}
    assert all(len(d["co"]) == 0 for d in _split(keys(), inside=True).values())
    assert bpy.ops.procedural_legs.bake(frame_start=A, frame_end=B, into_bake=True) == {"FINISHED"}
    after = keys()
    _assert_bit_identical(_split(before, inside=False), _split(after, inside=False))
    for curve, data in _walk(_split(after, inside=True)).items():
        assert np.abs(data["co"][:, 1] - _split(before, inside=True)[curve]["co"][:, 1]).max() <= 1e-6, curve
    assert obj.animation_data.action is None and len(obj.animation_data.nla_tracks) == 1
    assert obj.procedural_legs.bake_action == baked and obj.procedural_legs.bake_nla_track
