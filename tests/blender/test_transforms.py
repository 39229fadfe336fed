"""Armatures whose object transform is not the identity, as other pipelines deliver them: an FBX import (a Y-up
armature in centimetres under a 90 degree turn and a scale of 0.01), a rig scaled by 100, a mirrored one, one turned
about Z, one carried by a moving Empty, one whose object is keyed in location and rotation. Each walks as its
untransformed twin would (the same setup in world units, knees bending up), with its planted feet on the ground and
its bones' lengths kept; play and jumps give the same pose and the bake reproduces the preview. A non-uniform scale,
which no rigid walk can pose, is refused with one clear message."""

import math

import bpy
import numpy as np
import pytest
from mathutils import Euler, Matrix, Vector
from pose_probe import pose_snapshot

from procedural_legs.blender import bake as bake_mod
from procedural_legs.blender import creatures, ops, preview, problems, rig_config, scenery
from procedural_legs.core import terrain

START, END = 1, 60
# What the pipelines deliver: the object's transform (the armature data built so the rig looks the same in the world)
TRANSFORMS = {
    "fbx": (Euler((math.pi / 2, 0.0, 0.0)).to_matrix().to_4x4() @ Matrix.Diagonal((0.01, 0.01, 0.01, 1.0))),
    "scale100": Matrix.Diagonal((100.0, 100.0, 100.0, 1.0)),
    "fbx_scale100": Euler((math.pi / 2, 0.0, 0.0)).to_matrix().to_4x4() @ Matrix.Diagonal((100.0, 100.0, 100.0, 1.0)),
    "mirrored": Matrix.Diagonal((-1.0, 1.0, 1.0, 1.0)),
    "turned": Matrix.Translation((1.0, -2.0, 0.0)) @ Euler((0.0, 0.0, 0.7)).to_matrix().to_4x4(),
}


def plane(size=40.0):
    h = size / 2
    return scenery.mesh_from_arrays("Ground", np.array([(-h, -h, 0), (h, -h, 0), (h, h, 0), (-h, h, 0)]),
                                    [(0, 1, 2, 3)])


def scene():
    s = bpy.context.scene
    s.frame_start, s.frame_end = START, END
    return s


def rig(kind="HEXAPOD", transform=None, name="Rig"):
    """A generated creature with its legs found by the Detect Legs operator; under ``transform`` (a key of
    TRANSFORMS) its armature data carries the inverse, so the rig stands where its untransformed twin does."""
    obj, legs = creatures.build_creature(kind, name)
    if transform is not None:
        matrix = TRANSFORMS[transform]
        obj.data.transform(matrix.inverted())
        obj.matrix_world = matrix
    bpy.context.view_layer.update()
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.procedural_legs.detect_legs() == {"FINISHED"}
    assert len(obj.procedural_legs.legs) == len(legs)
    return obj, legs


def key_object_walk(obj, offset, turn=0.0, eased=False):
    """The object keyed from where it stands to ``offset`` (world, m) and ``turn`` (radians about Z) further over
    START..END, linearly (``eased``: Blender's default Bezier keys, easing in and out)."""
    location, rotation = obj.location.copy(), obj.rotation_euler.copy()
    obj.keyframe_insert("location", frame=START)
    obj.keyframe_insert("rotation_euler", frame=START)
    obj.location = location + Vector(offset)
    obj.rotation_euler.z = rotation.z + turn
    obj.keyframe_insert("location", frame=END)
    obj.keyframe_insert("rotation_euler", frame=END)
    obj.location, obj.rotation_euler = location, rotation
    if not eased:
        linear(obj)


def linear(obj):
    from procedural_legs.blender import user_channels

    for fcurve in user_channels.action_fcurves(obj):
        for key in fcurve.keyframe_points:
            key.interpolation = "LINEAR"


def world_bones(obj):
    """(B,2,3) every bone's head and tail in the world."""
    bpy.context.view_layer.update()
    w = np.array(obj.matrix_world)
    points = np.array([tuple(pb.head) + tuple(pb.tail) for pb in obj.pose.bones]).reshape(-1, 2, 3)
    return points @ w[:3, :3].T + w[:3, 3]


def ground_height(x, y):
    hit = bpy.context.scene.ray_cast(bpy.context.evaluated_depsgraph_get(), (x, y, 10.0), (0.0, 0.0, -1.0))
    assert hit[0]
    return hit[1].z


def play(s, obj, legs):
    """Plays START..END with the live preview: {frame: world bones}, {frame: pose snapshot} and the checks a user
    makes: planted feet's gap to the ground (m), bone length change (m), steps per leg."""
    rest = world_bones(obj)
    rest_lengths = np.linalg.norm(rest[:, 1] - rest[:, 0], axis=1)
    names = [pb.name for pb in obj.pose.bones]
    tips = [names.index(leg.bones[-1]) for leg in legs]
    obj.procedural_legs.live_preview = True
    bones, shown, gap, stretch = {}, {}, 0.0, 0.0
    for f in range(START, END + 1):
        s.frame_set(f)
        bones[f] = world_bones(obj)
        shown[f] = pose_snapshot(obj)
        assert np.isfinite(shown[f]).all()
        stretch = max(stretch, float(np.abs(np.linalg.norm(bones[f][:, 1] - bones[f][:, 0], axis=1)
                                            - rest_lengths).max()))
        state = preview.walk_of(obj).states[f]
        for leg, tip in enumerate(tips):
            if state.progress[leg] >= 1.0:
                x, y, z = bones[f][tip, 1]
                gap = max(gap, abs(z - ground_height(x, y)))
    assert obj.procedural_legs.live_preview and preview.status(obj) is None
    return bones, shown, gap, stretch, preview.walk_of(obj).states[END].steps


def assert_jumps_agree(s, obj, shown):
    for f in [END, 20, START + 4, END // 2, *np.random.default_rng(0).permutation(np.arange(START, END + 1))[:12]]:
        s.frame_set(int(f))
        np.testing.assert_allclose(pose_snapshot(obj), shown[int(f)], rtol=0, atol=1e-6)


def assert_bake_reproduces(s, obj, bones):
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.procedural_legs.bake(frame_start=START, frame_end=END) == {"FINISHED"}
    assert not obj.procedural_legs.live_preview
    worst = 0.0
    for f in range(START, END + 1):
        s.frame_set(f)
        worst = max(worst, float(np.abs(world_bones(obj) - bones[f]).max()))
    assert worst < 1e-5


# -- the setup: the same walk in world units whatever the object's transform -----------------------


@pytest.mark.parametrize("transform", ["fbx", "scale100", "fbx_scale100"])
@pytest.mark.parametrize("kind", ["HEXAPOD", "QUADRUPED"])
def test_a_transformed_rig_is_set_up_as_its_untransformed_twin(kind, transform):
    # Detect Legs' reach, step height and (legs with feet) step duration are world units, as the walk reads them,
    # and the walk's body space is upright: on an FBX import they were 100 times too long (the legs never stepped)
    # and its knees bent toward its back (43-49 mm off at rest on the hexapod).
    twin, _ = rig(kind, name="Twin")
    obj, _ = rig(kind, transform)
    for mine, theirs in zip(obj.procedural_legs.legs, twin.procedural_legs.legs, strict=True):
        for name in ("reach", "step_height", "step_duration", "upward_bias"):
            assert getattr(mine, name) == pytest.approx(getattr(theirs, name), rel=1e-5), name
    ours, its = rig_config.RigSetup.build(obj).config, rig_config.RigSetup.build(twin).config
    for name in ("rest", "hips", "chain_rest", "lengths", "reach", "step_height", "step_duration", "pole",
                 "phase_offsets", "foot_bones", "ankle_height", "crouch", "search_radius", "rest_distance"):
        np.testing.assert_allclose(getattr(ours, name), getattr(its, name), rtol=0, atol=1e-5, err_msg=name)
    assert np.array_equal(ours.neighbours, its.neighbours)
    if kind == "QUADRUPED":  # legs with feet and a bending spine: the feet's rest shape and the spine, upright too
        assert (ours.foot_bones > 0).all() and ours.feet is not None
        for name in ("points", "sole", "toe", "rest_frame", "rest_origin", "max_pitch"):
            np.testing.assert_allclose(getattr(ours.feet.model, name), getattr(its.feet.model, name), rtol=0,
                                       atol=1e-5, err_msg=name)
        assert np.array_equal(ours.spine.group, its.spine.group)
        np.testing.assert_allclose(ours.spine.axis, its.spine.axis, rtol=0, atol=1e-6)
        for a, b in zip(ours.spine.joints, its.spine.joints, strict=True):
            np.testing.assert_allclose(np.reshape(a, (-1, 3)), np.reshape(b, (-1, 3)), rtol=0, atol=1e-5)


def test_the_rig_keeps_the_up_axis_it_stood_on_when_its_first_leg_was_added():
    # The walk's upright frame is the rig's stored Up Axis, not where the object happens to stand when the walk is
    # set up: a rig keyed to roll over (or a file reopened on a frame where it lies on its back) walks the same.
    obj, _ = rig("HEXAPOD", "fbx")
    twin, _ = rig(name="Twin")
    assert obj.procedural_legs.up_axis == "Y" and twin.procedural_legs.up_axis == "Z"
    before = rig_config.RigSetup.build(obj)
    obj.rotation_euler.x += math.pi  # on its back: the armature's -Y is up now
    bpy.context.view_layer.update()
    after = rig_config.RigSetup.build(obj)
    for name in ("rest", "hips", "chain_rest", "pole"):
        np.testing.assert_array_equal(getattr(after.config, name), getattr(before.config, name), err_msg=name)
    np.testing.assert_array_equal(after.body_frame, before.body_frame)
    first = obj.procedural_legs.legs[0]  # a leg added to the rig's others keeps their axis
    tip, length, feet = first.tip_bone, first.chain_length, first.foot_bones
    obj.procedural_legs.legs.remove(0)
    ops.add_leg(obj, tip, length, feet)
    assert obj.procedural_legs.up_axis == "Y"
    # Detect Legs starts the rig afresh: it stands on -Y now
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.procedural_legs.detect_legs() == {"FINISHED"}
    assert obj.procedural_legs.up_axis == "-Y"


def test_the_up_axis_is_a_setting_the_preview_follows():
    s = scene()
    plane()
    obj, _ = rig("HEXAPOD", "fbx")
    obj.procedural_legs.live_preview = True
    s.frame_set(START)
    s.frame_set(START + 1)
    upright = world_bones(obj)
    obj.procedural_legs.up_axis = "Z"  # wrong for this rig: its legs stand out sideways in the walk's body space
    s.frame_set(START + 1)
    assert np.abs(world_bones(obj) - upright).max() > 1e-3
    obj.procedural_legs.up_axis = "Y"
    s.frame_set(START + 1)
    np.testing.assert_allclose(world_bones(obj), upright, rtol=0, atol=1e-9)


# -- walking ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("ground", ["plane", "terrain"])
@pytest.mark.parametrize("transform", ["fbx", "scale100", "mirrored", "turned"])
def test_a_transformed_rig_walks_with_its_feet_on_the_ground(transform, ground):
    s = scene()
    if ground == "plane":
        plane()
    else:
        field = terrain.noise(0.05, 1.5, seed=2)
        scenery.terrain("Terrain", field.height_at, size=(4.0, 5.0), resolution=0.04, center=(0.0, 1.0))
    obj, legs = rig("HEXAPOD", transform)
    key_object_walk(obj, (0.0, 1.2, 0.0))
    bones, shown, gap, stretch, steps = play(s, obj, legs)
    assert gap < 1e-4 and stretch < 1e-5
    assert (steps >= 1).all()  # an FBX import's legs never stepped: their reach was 100 times too long
    assert_jumps_agree(s, obj, shown)
    assert_bake_reproduces(s, obj, bones)


def test_an_fbx_rig_stands_as_its_twin_with_its_knees_up():
    s = scene()
    plane()
    twin, _ = rig(name="Twin")
    obj, _ = rig("HEXAPOD", "fbx")
    for r in (twin, obj):
        r.procedural_legs.live_preview = True
    s.frame_set(START)
    s.frame_set(START + 1)
    np.testing.assert_allclose(world_bones(obj), world_bones(twin), rtol=0, atol=1e-5)


def test_the_preview_walk_of_an_fbx_rig_turns_about_the_worlds_up():
    # The preview walk's velocity and turn are in the body's (upright) space: the FBX rig walks and turns on the
    # ground as its twin does, not up into the air about its back-to-front axis.
    s = scene()
    plane()
    rigs = [rig(name="Twin")[0], rig("HEXAPOD", "fbx")[0]]
    for r in rigs:
        r.procedural_legs.preview_walk = True
        r.procedural_legs.preview_turn_rate = 0.4
        r.procedural_legs.live_preview = True
    body = [pb.name for pb in rigs[0].pose.bones].index("body")
    s.frame_set(START)
    start = world_bones(rigs[0])[body]
    for f in range(START, 25):
        s.frame_set(f)
    twin, fbx = (world_bones(r)[body] for r in rigs)
    np.testing.assert_allclose(fbx, twin, rtol=0, atol=1e-5)
    assert np.abs(twin[:, 2] - 0.3).max() < 0.05  # on its legs
    assert np.linalg.norm(twin[0, :2] - start[0, :2]) > 0.3  # it walked
    assert abs(np.arctan2(*(twin[1, :2] - twin[0, :2])[::-1]) - np.arctan2(*(start[1, :2] - start[0, :2])[::-1])) > 0.3


@pytest.mark.parametrize("how", ["parent", "keyed"])
def test_a_rig_moved_by_a_parent_or_its_own_turning_keys_walks(how):
    s = scene()
    plane()
    obj, legs = rig("HEXAPOD", "fbx")
    if how == "parent":  # the walk comes from a moving Empty's keys
        carrier = bpy.data.objects.new("Carrier", None)
        s.collection.objects.link(carrier)
        obj.parent = carrier
        key_object_walk(carrier, (0.4, 1.2, 0.0), turn=0.5)
    else:  # the armature object itself keyed in location and rotation
        key_object_walk(obj, (0.4, 1.2, 0.0), turn=0.5)
    obj.procedural_legs.live_preview = True
    s.frame_set(START)
    bones, shown, gap, stretch, steps = play(s, obj, legs)
    assert gap < 1e-4 and stretch < 1e-5 and (steps >= 1).all()
    assert_jumps_agree(s, obj, shown)
    assert_bake_reproduces(s, obj, bones)


# -- what cannot walk ---------------------------------------------------------------------------------


@pytest.mark.parametrize("where", ["object", "parent"])
def test_a_non_uniform_scale_is_refused_with_one_clear_message(where, capsys):
    s = scene()
    plane()
    obj, _ = rig()
    if where == "object":
        obj.scale = (1.0, 2.0, 1.0)
    else:  # a parent's, under a turn: a shear
        parent = bpy.data.objects.new("Holder", None)
        s.collection.objects.link(parent)
        parent.scale = (1.0, 2.0, 1.0)
        obj.parent = parent
        obj.rotation_euler.z = 0.5
    bpy.context.view_layer.update()
    found = [p for p in problems.find_problems(obj) if p.code == problems.NON_UNIFORM]
    assert len(found) == 1 and found[0].message.startswith("Object 'Rig' has a non-uniform scale")
    capsys.readouterr()
    obj.procedural_legs.preview_walk = True
    obj.procedural_legs.live_preview = True
    for f in range(START, START + 4):
        s.frame_set(f)
    assert not obj.procedural_legs.live_preview and preview.status(obj) == found[0].message
    printed = capsys.readouterr().out
    assert printed.count("switched off") == 1 and "Traceback" not in printed
    bpy.context.view_layer.objects.active = obj
    actions = set(bpy.data.actions)
    with pytest.raises(RuntimeError, match="non-uniform scale"):
        bpy.ops.procedural_legs.bake(frame_start=START, frame_end=START + 10)
    assert set(bpy.data.actions) == actions


def test_a_scale_uneven_by_float_rounding_only_is_no_problem():
    obj, _ = rig()
    obj.scale = (1.0, 1.00001, 0.99999)
    obj.rotation_euler = (0.3, -0.2, 1.1)
    bpy.context.view_layer.update()
    assert not [p for p in problems.find_problems(obj) if p.code == problems.NON_UNIFORM]


@pytest.mark.parametrize("mode", ["REDUCE", "SPARSE"])
@pytest.mark.parametrize("transform", ["fbx", "scale100"])
def test_a_fitted_bake_of_a_rig_keyed_by_its_scaled_object_keeps_few_keys(transform, mode):
    # The object's own location moves its feet by its parent's scale (1 here), not its own: an FBX import's
    # object scaled 0.01 took a first tolerance 100 times too loose for its eased keys, failed the check and keyed
    # every frame in Reduced; scaled 100 it took one 100 times too tight.
    s = scene()
    plane()
    obj, legs = rig("HEXAPOD", transform)
    key_object_walk(obj, (0.0, 1.2, 0.0), eased=True)
    bones, *_ = play(s, obj, legs)
    result = bake_mod.bake(obj, START, END, mode=mode, tolerance=1e-3)
    assert result.verified and result.max_foot_error <= 1e-3
    assert len(result.attempts) <= 3
    assert result.keys < 0.8 * result.fcurves * result.frames
    names = [pb.name for pb in obj.pose.bones]
    tips = [names.index(leg.bones[-1]) for leg in legs]
    for f in range(START, END + 1):
        s.frame_set(f)
        assert np.linalg.norm(world_bones(obj)[tips, 1] - bones[f][tips, 1], axis=1).max() <= 1e-3
