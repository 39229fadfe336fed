"""An animator's session around the tool: the user's own keys on the rest of the rig through a bake and back."""

import bpy
import numpy as np
import pytest
from test_bake_helpers import make_rig, record_feet

from procedural_legs.blender import action_api, bake_keys, rig_config

FRAMES = list(range(1, 61))


def _curves(target):
    return {(fc.data_path, fc.array_index): fc for fc in action_api.fcurves(target)}


def _keys(fcurve):
    """Everything the F-curve holds that plays: its keys as stored (co, handles, interpolation, easing...) and
    its extrapolation."""
    data = bake_keys.read_keys(fcurve)
    return fcurve.extrapolation, {prop: values.tolist() for prop, values in data.items()}


def _users_keys_on_the_rest_of_the_rig(obj):
    """A tail wag (Bezier, a peak between two STEP keys), a head held on constant keys from an odd frame, and
    a custom property of the body bone keyed past the bake's end."""
    tail, head = obj.pose.bones["tail1"], obj.pose.bones["head"]
    for frame, angle in ((1, 0.0), (12, 0.3), (31, -0.25), (45, 0.1)):
        tail.rotation_quaternion = (1.0, 0.0, 0.0, angle)
        tail.keyframe_insert("rotation_quaternion", frame=frame)
    for frame, angle in ((1, 0.0), (17, 0.2), (33, -0.1)):
        head.rotation_quaternion = (1.0, angle, 0.0, 0.0)
        head.keyframe_insert("rotation_quaternion", frame=frame)
    body = obj.pose.bones["root"]
    for frame, value in ((1, 0.0), (29, 2.0), (90, 5.0)):
        body["ears"] = value
        body.keyframe_insert('["ears"]', frame=frame)
    user = action_api.assigned(obj)
    for (path, _), fcurve in _curves(user).items():
        if path.startswith('pose.bones["head"]'):
            for point in fcurve.keyframe_points:
                point.interpolation = "CONSTANT"
    tail.rotation_quaternion = head.rotation_quaternion = (1.0, 0.0, 0.0, 0.0)
    return user


@pytest.mark.parametrize("mode", ["EVERY", "STEP", "REDUCE", "SPARSE"])
def test_the_bake_keys_the_walk_and_carries_the_users_other_keys_bit_for_bit(mode):
    obj = make_rig("QUADRUPED", walk="ACTION")
    user = _users_keys_on_the_rest_of_the_rig(obj)
    walk_paths = {bake_keys.Channel.of_bone(*c).data_path if c[0] else bake_keys.Channel.of_object(c[1]).data_path
                  for c in rig_config.walk_channels(obj)}
    before = {key: _keys(fc) for key, fc in _curves(user).items()}
    preview = record_feet(obj, FRAMES, preview=True)
    assert bpy.ops.procedural_legs.bake(key_mode=mode, step=4) == {"FINISHED"}

    baked = action_api.assigned(obj)
    assert baked.action != user.action
    curves = _curves(baked)
    # every channel the user animates and the walk does not write plays exactly the user's curve
    others = {key for key in before if key[0] not in walk_paths}
    assert {key[0] for key in others} >= {'pose.bones["tail1"].rotation_quaternion',
                                          'pose.bones["head"].rotation_quaternion', 'pose.bones["root"]["ears"]'}
    for key in others:
        assert _keys(curves[key]) == before[key], key
    # the user's keys reach past the bake (frame 90): the action's range, the exporters' clip, is the bake's
    assert tuple(baked.action.frame_range) == (1.0, 60.0)
    # the rest of the bake is the walk's channels
    assert {key[0] for key in curves} - {key[0] for key in others} <= walk_paths
    for frame in (12, 17, 30, 75):
        bpy.context.scene.frame_set(frame)
        assert obj.pose.bones["root"]["ears"] == pytest.approx(_curves(user)[('pose.bones["root"]["ears"]', 0)]
                                                              .evaluate(frame), abs=0.0)
    if mode != "STEP":  # every N frames keys the walk at those frames only
        tolerance = bake_keys.EXACT_TOLERANCE if mode == "EVERY" else bake_keys.DEFAULT_TOLERANCE * 1.001
        assert np.abs(record_feet(obj, FRAMES, preview=False) - preview).max() < tolerance

    assert bpy.ops.procedural_legs.restore_action() == {"FINISHED"}
    assert action_api.assigned(obj).action == user.action
    assert {key: _keys(fc) for key, fc in _curves(user).items()} == before


def test_clear_range_and_a_range_bake_leave_the_users_keys_in_the_bake_as_they_are():
    obj = make_rig("QUADRUPED", walk="ACTION")
    user = _users_keys_on_the_rest_of_the_rig(obj)
    carried = {key for key in _curves(user) if key[0].startswith(('pose.bones["tail1"]', 'pose.bones["head"]'))}
    assert bpy.ops.procedural_legs.bake() == {"FINISHED"}
    baked = action_api.assigned(obj)
    before = {key: _keys(fc) for key, fc in _curves(baked).items()}

    assert bpy.ops.procedural_legs.clear_baked_range(frame_start=10, frame_end=40) == {"FINISHED"}
    after = {key: _keys(fc) for key, fc in _curves(baked).items()}
    assert all(after[key] == before[key] for key in carried)  # the tail's keys at 12 and 31, the head's at 17, 33
    walk_paths = {bake_keys.Channel.of_bone(*c).data_path if c[0] else bake_keys.Channel.of_object(c[1]).data_path
                  for c in rig_config.walk_channels(obj)}
    for key, (_, data) in after.items():
        if key[0] in walk_paths:  # the walk's keys there are gone
            assert not any(10 <= x <= 40 for x, _ in data["co"]), key

    assert bpy.ops.procedural_legs.bake(frame_start=10, frame_end=40, into_bake=True) == {"FINISHED"}
    again = {key: _keys(fc) for key, fc in _curves(baked).items()}
    assert all(again[key] == before[key] for key in carried)
