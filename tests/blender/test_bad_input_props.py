"""Property test (issue 16): whatever float the rig-wide settings hold (NaN, infinities, huge, negative, or
ordinary), the live preview writes only finite values, and switching it off gives back the user's channels
exactly."""

import bpy
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_bad_input import all_finite, channels, posed_rig

from procedural_legs.blender import preview, problems, snapshots

# (setting, component or None): every float setting of the rig as a whole.
FLOAT_SETTINGS = [("body_height_weight", None), ("body_tilt_weight", None), ("body_smoothing", None),
                  ("max_ray_distance", None), ("slope_limit", None), ("duty_factor", None), ("stride", None),
                  ("preview_turn_rate", None), ("preview_velocity", 0), ("preview_velocity", 1),
                  ("preview_velocity", 2)]
ANY_FLOAT = st.one_of(st.floats(), st.sampled_from([float("nan"), float("inf"), -float("inf"), 3.4e38, -1e30,
                                                     1e6, 1.5e6, -2.0, 0.0, 1e-30, 0.3]))


def assign(walk, values):
    """Set each ((setting, component or None), value) of ``values`` on the rig's settings ``walk``."""
    for (name, index), value in values:
        if index is None:
            setattr(walk, name, value)
        else:
            vector = list(getattr(walk, name))
            vector[index] = value
            setattr(walk, name, vector)


def play_with_floats(obj, values, during, frames, at, finite):
    """The preview played over ``frames`` with ``values`` assigned before it starts or (``during``) on frame
    ``at``: ``finite(obj)`` on every frame; a refused value switched it off with its message; then switched off."""
    walk = obj.procedural_legs
    if not during:
        assign(walk, values)
    walk.live_preview = True
    for frame in frames:
        if during and frame == at:
            assign(walk, values)
        bpy.context.scene.frame_set(frame)
        assert finite(obj)
    refused = problems.value_problems(obj)
    if refused:
        assert not walk.live_preview and preview.status(obj) == refused[0].message
    walk.live_preview = False


def test_every_float_setting_is_one_the_property_test_varies():
    group = bpy.types.Object.bl_rna.properties["procedural_legs"].fixed_type
    floats = {p.identifier for p in group.properties if p.type == "FLOAT"}
    assert floats == {name for name, _ in FLOAT_SETTINGS}


@settings(max_examples=40, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(values=st.lists(st.tuples(st.sampled_from(FLOAT_SETTINGS), ANY_FLOAT), min_size=1, max_size=3),
       during=st.booleans())
def test_any_rig_wide_floats_leave_the_pose_finite_and_restore_the_users_channels(values, during):
    bpy.ops.wm.read_homefile(use_empty=True)
    _scene, obj, _legs = posed_rig()
    before = channels(obj)
    play_with_floats(obj, values, during, range(1, 7), 3, all_finite)
    assert channels(obj) == before
    assert snapshots.SNAPSHOT_PROPERTY not in obj.keys()
