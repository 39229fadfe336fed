"""Property test (issue 16) on the writes that animal and production rigs add: the spine bend's rotations (a
Rigify quadruped metarig in Bone Rotations output, Bend Spine on) and, in Controls output, the foot and body
controls and the IK Stretch the walk sets to 0 on the rig's MCH bones (a Rigify-generated quadruped). Whatever
float the rig-wide settings hold, the preview writes only finite values and switching it off gives back every
channel and every IK Stretch exactly."""

import math

import bpy
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_bad_input import all_finite, channels
from test_bad_input_props import ANY_FLOAT, FLOAT_SETTINGS, play_with_floats
from test_controls import _rigify_walking
from test_detect_feet import rigify  # noqa: F401 - the fixture
from test_feet_walk import _walking

from procedural_legs.blender import bake, preview, problems, snapshots

pytestmark = pytest.mark.usefixtures("rigify")


def _stretches(obj):
    return [(pb.name, pb.ik_stretch) for pb in obj.pose.bones]


def _finite(obj):
    """Every channel (``all_finite``) and every IK Stretch of the rig finite."""
    return all_finite(obj) and all(math.isfinite(s) for _, s in _stretches(obj))


def _at(obj, last):
    """The rig's channels and IK Stretch as its own animation has them on frame ``last`` (where the preview
    will be switched off), then back to frame 1."""
    bpy.context.scene.frame_set(last)
    state = channels(obj), _stretches(obj)
    bpy.context.scene.frame_set(1)
    return state


def _spine_rig():
    obj = _walking("basic_quadruped", "noise", walk=48, distance=1.2, stand=8)
    assert obj.procedural_legs.spine_bend and obj.procedural_legs.output_mode == "BONES"
    return obj


def _controls_rig():
    obj = _rigify_walking("basic_quadruped", walk=48, distance=1.2, stand=8)
    assert obj.procedural_legs.output_mode == "CONTROLS"
    return obj


@pytest.mark.parametrize("build", [_spine_rig, _controls_rig], ids=["spine_bend", "controls"])
def test_the_rig_writes_what_this_test_guards(build):
    """The walk really bends the spine / zeroes the IK Stretch within these frames, so the property test below
    checks those writes (and the restore) and not a rig that writes nothing."""
    bpy.ops.wm.read_homefile(use_empty=True)
    obj = build()
    before_channels, before_stretch = _at(obj, 24)
    obj.procedural_legs.live_preview = True
    moved, stretched = set(), set()
    for frame in range(1, 25):
        bpy.context.scene.frame_set(frame)
        moved |= {a[0] for a, b in zip(channels(obj)[1:], before_channels[1:], strict=True) if a != b}
        stretched |= {a[0] for a, b in zip(_stretches(obj), before_stretch, strict=True) if a != b}
    obj.procedural_legs.live_preview = False
    if build is _controls_rig:
        assert {"foot_ik.L", "torso"} <= moved and stretched
    else:
        assert any(name.startswith("spine") for name in moved), moved
    assert channels(obj) == before_channels and _stretches(obj) == before_stretch


@pytest.mark.parametrize("build", [_spine_rig, _controls_rig], ids=["spine_bend", "controls"])
@settings(max_examples=12, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(values=st.lists(st.tuples(st.sampled_from(FLOAT_SETTINGS), ANY_FLOAT), min_size=1, max_size=3),
       during=st.booleans())
def test_any_rig_wide_floats_leave_animal_and_control_rigs_finite_and_restored(build, values, during):
    bpy.ops.wm.read_homefile(use_empty=True)
    obj = build()
    before_channels, before_stretch = _at(obj, 8)
    play_with_floats(obj, values, during, range(1, 9), 4, _finite)
    assert channels(obj) == before_channels
    assert _stretches(obj) == before_stretch
    assert snapshots.SNAPSHOT_PROPERTY not in obj.keys()


@pytest.mark.parametrize("build", [_spine_rig, _controls_rig], ids=["spine_bend", "controls"])
def test_a_non_finite_walk_is_never_written_into_the_spine_controls_or_ik_stretch(build, monkeypatch, capsys):
    """With the setting checks bypassed, a NaN smoothing makes the walk itself non-finite (body, spine bend,
    control matrices): the last guard still refuses the frame, switches the preview off once, and the bake
    writes no action."""
    bpy.ops.wm.read_homefile(use_empty=True)
    obj = build()
    before_channels, before_stretch = _at(obj, 6)
    user_action = obj.animation_data.action
    monkeypatch.setattr(problems, "value_problems", lambda obj: [], raising=False)
    obj.procedural_legs.body_smoothing = float("nan")
    capsys.readouterr()
    obj.procedural_legs.live_preview = True
    for frame in range(1, 7):
        bpy.context.scene.frame_set(frame)
        assert _finite(obj)
    assert not obj.procedural_legs.live_preview and "non-finite" in preview.status(obj)
    assert capsys.readouterr().out.count("switched off") == 1
    assert channels(obj) == before_channels and _stretches(obj) == before_stretch
    actions = set(bpy.data.actions)
    with pytest.raises(bake.BakeError, match="non-finite"):
        bake.bake(obj)
    assert set(bpy.data.actions) == actions and obj.animation_data.action == user_action
