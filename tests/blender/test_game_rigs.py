"""Hand-made game rigs (edit bones placed by hand, as indie developers build them): leg bones not connected (small
gaps between them), bones rolled 90 and 180 degrees, a bone that does not inherit its parent's rotation, Euler and
axis-angle rotation modes, a rig with its own IK (foot and pole targets, a root and a hips bone), legs of one and of
six bones, a centipede of 20 legs. Each is set up by Detect Legs and walked as a user would: the feet stand on the
ground, every bone keeps its length, playing and jumping give the same pose, the bake replays the preview in each
bone's own rotation mode and leaves the user's action as it was."""

import math

import bpy
import numpy as np
import pytest
from test_bake import user_action_snapshot

from procedural_legs.blender import action_api, bake_keys, detect, preview, problems, scene_motion
from procedural_legs.blender.creatures import BoneSpec, build_armature

MODES = {"thigh": "XYZ", "shin": "ZXY", "foot": "AXIS_ANGLE"}


def _ground():
    mesh = bpy.data.meshes.new("Ground")
    mesh.from_pydata([(-50, -50, 0), (50, -50, 0), (50, 50, 0), (-50, 50, 0)], [], [(0, 1, 2, 3)])
    bpy.context.scene.collection.objects.link(bpy.data.objects.new("Ground", mesh))


def _key_walk(obj, frames, distance, stand=15):
    """The object keyed to walk ``distance`` along +Y in ``frames - stand`` frames, then stand."""
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, frames
    f = np.arange(1, frames + 1)
    along = np.minimum(f - 1, frames - stand) / (frames - stand) * distance
    scene_motion.key_transforms(obj, f, np.column_stack([0 * along, along, 0 * along]), np.zeros(len(f)))


def _detect(obj):
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    assert bpy.ops.procedural_legs.detect_legs() == {"FINISHED"}


def _quadruped(gap):
    """A dog-sized quadruped, root and hips, each leg thigh, shin and foot, every bone unconnected: the shin starts
    ``gap`` below the thigh's tail, the foot ``gap`` below the shin's; thighs rolled 90 degrees, shins 180."""
    specs = [BoneSpec("root", (0, 0, 0), (0, 0.3, 0)), BoneSpec("hips", (0, -0.3, 0.6), (0, 0.3, 0.6), "root")]
    for side, x in (("L", 0.15), ("R", -0.15)):
        for end, y in (("front", 0.3), ("back", -0.3)):
            specs += [
                BoneSpec(f"{end}_thigh.{side}", (x, y, 0.6), (x, y + 0.02, 0.33), "hips", False, math.pi / 2),
                BoneSpec(f"{end}_shin.{side}", (x, y + 0.02, 0.33 - gap), (x, y - 0.02, 0.08), f"{end}_thigh.{side}",
                         False, math.pi),
                BoneSpec(f"{end}_foot.{side}", (x, y - 0.02, 0.08 - gap), (x, y + 0.03, 0.0), f"{end}_shin.{side}"),
            ]
    obj = build_armature("Quad", specs)
    for bone in obj.pose.bones:
        bone.rotation_mode = MODES.get(bone.name.split("_")[-1].split(".")[0], "QUATERNION")
    return obj


def _spider(gap):
    """Eight four-bone legs without feet, every bone unconnected (each starts ``gap`` below its parent's tail),
    the second and third bones of each leg rolled 90 and 180 degrees, in XYZ, ZXY, axis-angle and quaternion."""
    specs = [BoneSpec("root", (0, 0, 0), (0, 0.2, 0)), BoneSpec("body", (0, -0.15, 0.3), (0, 0.15, 0.3), "root")]
    for i, y in enumerate((0.15, 0.05, -0.05, -0.15)):
        for side, sx in (("L", 1), ("R", -1)):
            hip = np.array((0.08 * sx, y, 0.3))
            points = [hip + (0.15 * sx, 0.02, 0.1), hip + (0.3 * sx, 0.03, 0.05), hip + (0.38 * sx, 0.03, -0.15),
                      hip + (0.42 * sx, 0.03, -0.3)]
            head, parent = hip, "body"
            for k, tail in enumerate(points):
                name = f"leg{i}_{k}.{side}"
                specs.append(BoneSpec(name, tuple(head), tuple(tail), parent, False, (0, math.pi / 2, math.pi, 0)[k]))
                head, parent = tail - (0, 0, gap), name
    obj = build_armature("Spider", specs)
    for bone in obj.pose.bones:
        if bone.name.startswith("leg"):
            bone.rotation_mode = ("XYZ", "ZXY", "AXIS_ANGLE", "QUATERNION")[int(bone.name.split("_")[1][0])]
    return obj


def _points(obj):
    """(B, 2, 3) every pose bone's head and tail, world space."""
    w = np.array(obj.matrix_world)
    ends = np.array([[tuple(b.head), tuple(b.tail)] for b in obj.pose.bones], dtype=np.float64)
    return ends @ w[:3, :3].T + w[:3, 3]


def _tips(obj):
    """(L,) index in obj.pose.bones of each leg's last bone (its foot's last bone when it has one)."""
    index = {b.name: i for i, b in enumerate(obj.pose.bones)}
    tips = []
    for leg in obj.procedural_legs.legs:
        chain, foot = detect.foot_split(obj, leg.tip_bone, leg.chain_length, leg.foot_bones)
        tips.append(index[(foot or chain)[-1]])
    return tips


def _play(obj, frames):
    """(F, B, 2, 3) every bone's ends over ``frames`` with the preview on, played in order."""
    scene = bpy.context.scene
    out = []
    for frame in frames:
        scene.frame_set(frame)
        out.append(_points(obj))
    return np.array(out)


def _check_walk(obj, frames, *, planted=0.4, rest_points=None):
    """Play the preview: the pose at rest on frame 1 is the rest pose (where the (B, 2) mask ``rest_points`` is
    true: the bones' heads and tails, default all), the feet stand on the ground (never under it,
    each planted on at least ``planted`` of the frames) and walk, every bone keeps its length, and jumping about
    gives the frames played. Returns the played bone ends."""
    settings = obj.procedural_legs
    scene = bpy.context.scene
    settings.live_preview = True
    played = _play(obj, frames)
    assert preview.status(obj) is None
    assert np.isfinite(played).all()
    bones = obj.data.bones
    rest = np.array([[tuple(b.head_local), tuple(b.tail_local)] for b in bones], dtype=np.float64)
    at = slice(None) if rest_points is None else rest_points
    assert np.abs(played[0][at] - rest[at]).max() < 1e-4  # standing at rest: the rest pose (0.04 mm: the rest reach)
    lengths = np.linalg.norm(played[:, :, 1] - played[:, :, 0], axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to([b.length for b in bones], lengths.shape), atol=1e-6)
    feet = played[:, _tips(obj), 1]  # (F, L, 3) each leg's last tail
    assert feet[..., 2].min() > -1e-3
    assert ((feet[..., 2] < 1e-3).mean(axis=0) >= planted).all()
    assert (np.ptp(feet[..., 1], axis=0) > 0.3).all()  # every foot walks along
    for frame in (frames[-1], frames[len(frames) // 2], frames[5], frames[-8]):  # jump, back and forth
        scene.frame_set(frame)
        assert np.abs(_points(obj) - played[frames.index(frame)]).max() < 1e-6
    return played


def _check_bake(obj, frames, played, modes):
    """Bake every frame: the keys replay the preview; each leg bone keyed in its own rotation mode only; the
    user's action untouched."""
    user = action_api.assigned(obj)
    before = user_action_snapshot(user.action)
    assert bpy.ops.procedural_legs.bake() == {"FINISHED"}
    assert not obj.procedural_legs.live_preview
    baked = _play(obj, frames)
    assert np.abs(baked - played).max() < bake_keys.EXACT_TOLERANCE
    paths = {fc.data_path for fc in action_api.fcurves(action_api.assigned(obj))}
    for name, mode in modes.items():
        prop = {"QUATERNION": "rotation_quaternion", "AXIS_ANGLE": "rotation_axis_angle"}.get(mode, "rotation_euler")
        own = {f'pose.bones["{name}"].{p}' for p in ("rotation_quaternion", "rotation_axis_angle", "rotation_euler")}
        assert paths & own == {f'pose.bones["{name}"].{prop}'}
    assert user_action_snapshot(user.action) == before


@pytest.mark.parametrize("hinge", [None, "front_foot.L", "back_shin.R"])
def test_quadruped_with_unconnected_rolled_bones_stands_on_its_feet(hinge):
    """A foot bone that starts 1 cm below its shin's tail: the chain ends at the foot's head (before: at the shin's
    tail, so the whole leg stood 1 cm low, every foot 9.8 mm under the ground); a foot or shin that does not inherit
    its parent's rotation is posed as Blender poses it (before: that foot dipped 10 mm under the ground)."""
    _ground()
    obj = _quadruped(0.01)
    if hinge:
        obj.data.bones[hinge].use_inherit_rotation = False
    _key_walk(obj, 60, 0.8)
    _detect(obj)
    legs = obj.procedural_legs.legs
    assert [(leg.tip_bone, leg.chain_length, leg.foot_bones) for leg in legs] == [
        (f"{end}_foot.{side}", 3, 1) for end in ("front", "back") for side in "LR"]
    frames = list(range(1, 61))
    played = _check_walk(obj, frames)
    modes = {b.name: b.rotation_mode for b in obj.pose.bones if "_" in b.name}
    _check_bake(obj, frames, played, modes)


def test_spider_with_gaps_rolls_and_a_bone_not_inheriting_rotation_walks_on_its_feet():
    """The spider's third bone of one leg does not inherit its parent's rotation: its foot touches the ground like
    the others (before: it never came closer than 3.4 mm), and the batched kinematics (the bake's) poses it as the
    preview's does, with a location of the user's on it too."""
    _ground()
    obj = _spider(0.01)
    obj.data.bones["leg1_2.L"].use_inherit_rotation = False
    _key_walk(obj, 60, 0.9)
    _detect(obj)
    assert len(obj.procedural_legs.legs) == 8
    assert {leg.chain_length for leg in obj.procedural_legs.legs} == {4}
    frames = list(range(1, 61))
    # at rest every hip and foot tip where it stands (FABRIK moves the front legs' middle joints of these not quite
    # planar chains by up to 6.7 mm)
    hips_and_tips = [(b.name[-3:-2] == "0", b.name[-3:-2] == "3") for b in obj.pose.bones]
    played = _check_walk(obj, frames, rest_points=np.array(hips_and_tips))
    # the numpy kinematics gives the mathutils one's rotations (the walk's joints of a frame, both ways)
    walk = preview.walk_of(obj)
    writer = walk.writer
    bpy.context.scene.frame_set(30)
    joints = np.array(walk.states[30].joints) @ np.linalg.inv(np.array(obj.matrix_world))[:3, :3].T
    joints += np.linalg.inv(np.array(obj.matrix_world))[:3, 3]
    locations = {name: (0.0, 0.0, 0.0) for name in writer.bone_names}
    locations["leg1_2.L"] = (0.004, 0.002, -0.003)  # a user's location (in the parent's pose axes) on that bone
    scales = {name: (1.0, 1.0, 1.0) for name in writer.bone_names}
    parents = [np.array(obj.pose.bones[p].matrix) for p in writer.root_parents]
    quats, _ = writer.rotations(joints, parents, locations, scales)
    batched, _ = writer.rotations_batched(joints, parents, locations, scales)
    for name, q in quats.items():
        q = np.array(q) * (1 if q[0] >= 0 else -1)
        np.testing.assert_allclose(batched[name], q, atol=1e-6)
    _check_bake(obj, frames, played, {b.name: b.rotation_mode for b in obj.pose.bones if b.name.startswith("leg")})


def _knee_sides(obj, frames):
    """(L,) per leg, over ``frames`` of the preview's walk, the least of each interior joint's offset from its
    hip-to-ankle line along its offset at rest (in units of that rest offset): negative when a knee bends backwards."""
    scene = bpy.context.scene
    walk = []
    for frame in frames:
        scene.frame_set(frame)
        walk.append(np.array(preview.walk_of(obj).states[frame].joints))
    joints = np.array(walk)  # (F, L, J, 3)
    axis = joints[..., -1, :] - joints[..., 0, :]
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    inner = joints[..., 1:-1, :] - joints[..., :1, :]
    offsets = inner - np.sum(inner * axis[..., None, :], axis=-1, keepdims=True) * axis[..., None, :]
    rest = offsets[0]
    return (np.sum(offsets * rest, axis=-1) / np.sum(rest * rest, axis=-1)).min(axis=(0, 2))


def _game_rig():
    """A quadruped game rig: root, hips, legs of thigh (rolled 90 degrees), shin and foot, an IK constraint (chain
    2) on each shin aimed at a foot control (a copy of the foot bone, under the root) with a pole control in front
    of the knee, the foot copying the control's rotation; the pole angle that keeps the rest pose."""
    specs = [BoneSpec("root", (0, 0, 0), (0, 0.3, 0)), BoneSpec("hips", (0, -0.3, 0.6), (0, 0.3, 0.6), "root")]
    legs = []
    for side, x in (("L", 0.15), ("R", -0.15)):
        for end, y in (("front", 0.3), ("back", -0.3)):
            n = f"{end}_"
            specs += [
                BoneSpec(f"{n}thigh.{side}", (x, y, 0.6), (x, y + 0.03, 0.33), "hips", False, math.pi / 2),
                BoneSpec(f"{n}shin.{side}", (x, y + 0.03, 0.33), (x, y - 0.02, 0.08), f"{n}thigh.{side}", True),
                BoneSpec(f"{n}foot.{side}", (x, y - 0.02, 0.08), (x, y + 0.05, 0.0), f"{n}shin.{side}", True),
                BoneSpec(f"{n}foot_ik.{side}", (x, y - 0.02, 0.08), (x, y + 0.05, 0.0), "root"),
                BoneSpec(f"{n}pole.{side}", (x, y + 0.5, 0.33), (x, y + 0.55, 0.33), "root"),
            ]
            legs.append(side and f"{n}%s.{side}")
    obj = build_armature("GameRig", specs)
    for leg in legs:
        ik = obj.pose.bones[leg % "shin"].constraints.new("IK")
        ik.target, ik.subtarget, ik.chain_count = obj, leg % "foot_ik", 2
        ik.pole_target, ik.pole_subtarget, ik.pole_angle = obj, leg % "pole", math.pi
        copy = obj.pose.bones[leg % "foot"].constraints.new("COPY_ROTATION")
        copy.target, copy.subtarget = obj, leg % "foot_ik"
    bpy.context.view_layer.update()
    for leg in legs:  # the rest pose kept by the pole angle
        for bone in ("thigh", "shin"):
            assert np.abs(np.array(obj.pose.bones[leg % bone].tail) - np.array(obj.data.bones[leg % bone].tail_local)
                          ).max() < 1e-5
    return obj


def test_game_rig_with_its_own_ik_walks_through_its_controls_and_refuses_bone_rotations_clearly():
    """Detect Legs on a game rig's IK: Controls output, each leg's foot and pole controls; the walk's knees bend to
    the front as at rest (the hanging legs get a pole: before, a knee flipped to bend backwards, 1.8x its rest offset,
    and its pole control jumped a metre behind the knee between frames); the feet stand on the ground, the bake keys
    the controls and replays the preview. Bone Rotations output on it: the rig's IK would override every rotation
    written, so it is a problem, the bake an ERROR and the preview one report (before: a silent walk whose feet slid
    along with the body)."""
    _ground()
    obj = _game_rig()
    _key_walk(obj, 60, 0.8)
    _detect(obj)
    settings = obj.procedural_legs
    assert settings.output_mode == "CONTROLS"
    assert [(leg.tip_bone, leg.chain_length, leg.target_control, leg.pole_control, leg.use_pole)
            for leg in settings.legs] == [(f"{end}_shin.{side}", 2, f"{end}_foot_ik.{side}", f"{end}_pole.{side}", True)
                                          for end in ("front", "back") for side in "LR"]
    frames = list(range(1, 61))
    # at rest the feet where they stand (the body crouches 35 mm: the legs stand at the reach cap of the rig's IK)
    feet = [(False, b.name.split("_")[-1][:4] == "foot") for b in obj.pose.bones]
    played = _check_walk(obj, frames, rest_points=np.array(feet))
    assert (_knee_sides(obj, frames) > 0.2).all()
    index = {b.name: i for i, b in enumerate(obj.pose.bones)}
    for leg in settings.legs:  # each pole control stays in front of its knee (was up to 0.5 m behind it)
        knee = played[:, index[leg.tip_bone.replace("shin", "thigh")], 1]
        assert (played[:, index[leg.pole_control], 0, 1] - knee[:, 1] > 0.1).all()
    controls = {b.name: "QUATERNION" for b in obj.pose.bones if "foot_ik" in b.name}
    _check_bake(obj, frames, played, controls)
    keyed = {fc.data_path.split('"')[1] for fc in action_api.fcurves(action_api.assigned(obj))
             if fc.data_path.startswith("pose.bones")}
    assert keyed == {b.name for b in obj.pose.bones if "_ik" in b.name or "pole" in b.name} | {"hips"}

    assert bpy.ops.procedural_legs.restore_action() == {"FINISHED"}
    settings.output_mode = "BONES"
    found = problems.find_problems(obj)
    assert [(p.leg_index, p.code) for p in found] == [(i, problems.OVERRIDDEN) for i in range(4)]
    assert "the rig's IK constraint 'IK' sets the rotation of bone 'front_shin.L'" in found[0].message
    assert "Rig Controls output" in found[0].message
    action = obj.animation_data.action
    with pytest.raises(RuntimeError, match="IK constraint 'IK' sets the rotation"):  # ERROR, CANCELLED
        bpy.ops.procedural_legs.bake()
    assert obj.animation_data.action == action
    settings.live_preview = True
    bpy.context.scene.frame_set(5)
    assert "IK constraint 'IK' sets the rotation" in (preview.status(obj) or "")
    assert not settings.live_preview  # switched off with that one report


def test_hanging_legs_get_a_rest_pole_and_their_knees_never_flip():
    """Bone Rotations output on the quadruped of nearly straight legs (knees 2 cm in front of the hip-ankle line):
    Detect Legs gives each hanging leg a pole in front of its knee, and no knee bends backwards as the feet pass
    under the hips (before: down to -4.4 times the rest offset)."""
    _ground()
    obj = _quadruped(0.0)
    _key_walk(obj, 60, 0.8)
    _detect(obj)
    for leg in obj.procedural_legs.legs:
        knee = np.array(obj.data.bones[leg.tip_bone.replace("foot", "shin")].head_local)
        assert leg.use_pole and leg.pole_position[1] - knee[1] > 0.5  # a leg's length in front of the knee
    obj.procedural_legs.live_preview = True
    assert (_knee_sides(obj, list(range(1, 61))) > -1e-6).all()  # at most straight (measured 0 to 0.91)


def test_centipede_of_twenty_legs_hung_at_its_segments_heads_stands_on_its_feet():
    """A centipede built by hand: ten segments in a chain (each rolled), a pair of two-bone legs at each segment's
    head. Its spine groups' hips sit on their own bend joints: no bend raises them, so nothing bends on flat ground
    (before: the secant's noise bent segments by the 30 degree bound on some frames of the stand, its tail 30 cm
    under the ground, its last feet 66 mm)."""
    _ground()
    specs = [BoneSpec("root", (0, 0, 0), (0, 0.2, 0)), BoneSpec("body", (0, -0.6, 0.12), (0, 0.6, 0.12), "root")]
    parent = "body"
    for i in range(10):
        y = 0.55 - i * 0.12
        specs.append(BoneSpec(f"seg{i}", (0, y, 0.12), (0, y - 0.1, 0.12), parent, False, 0.3 * i))
        parent = f"seg{i}"
        for side, sx in (("L", 1), ("R", -1)):
            specs += [BoneSpec(f"c{i}_thigh.{side}", (0.04 * sx, y, 0.12), (0.14 * sx, y + 0.01, 0.15), parent, False,
                               math.pi / 2 * (i % 3)),
                      BoneSpec(f"c{i}_shin.{side}", (0.145 * sx, y + 0.01, 0.145), (0.2 * sx, y, 0.0),
                               f"c{i}_thigh.{side}", False, math.pi)]
    obj = build_armature("Centipede", specs)
    _key_walk(obj, 70, 0.9, stand=20)
    _detect(obj)
    assert len(obj.procedural_legs.legs) == 20
    frames = list(range(1, 71))
    played = _check_walk(obj, frames, planted=0.5, rest_points=np.array(
        [(False, "_shin" in b.name) for b in obj.pose.bones]))  # the feet at rest where they stand
    walk = preview.walk_of(obj)
    assert max(np.abs(np.asarray(walk.states[f].spine_bend, dtype=float)).max() for f in frames) < 1e-3
    segments = [i for i, b in enumerate(obj.pose.bones) if b.name.startswith("seg")]
    assert np.abs(played[:, segments, :, 2] - 0.12).max() < 0.01  # the segments ride at their height
    _check_bake(obj, frames, played, {})


def test_legs_of_six_bones_walk_and_a_leg_of_one_bone_is_refused_clearly():
    """Six-bone legs: Detect Legs takes their last five (its longest chain), Add Leg all six, and both walk; a leg of
    one bone is refused with a clear ERROR (before: Add Leg's chain length 1 became 2, the body bone taken into every
    leg, and the walk refused the rig for a bone shared by its legs)."""
    _ground()
    specs = [BoneSpec("root", (0, 0, 0), (0, 0.2, 0)), BoneSpec("body", (0, -0.3, 0.5), (0, 0.3, 0.5), "root")]
    points = [(0.08, 0.5), (0.18, 0.58), (0.3, 0.6), (0.4, 0.5), (0.47, 0.35), (0.52, 0.18), (0.55, 0.0)]
    for i, y in enumerate((0.25, 0.0, -0.25)):
        for side, sx in (("L", 1), ("R", -1)):
            parent = "body"
            for k in range(6):
                name = f"leg{i}_{k}.{side}"
                specs.append(BoneSpec(name, (points[k][0] * sx, y, points[k][1]),
                                      (points[k + 1][0] * sx, y, points[k + 1][1]), parent, k % 2 == 0 and k > 0))
                parent = name
    specs.append(BoneSpec("stub", (0, 0.3, 0.5), (0, 0.4, 0.0), "body"))  # a one-bone leg
    obj = build_armature("Six", specs)
    _key_walk(obj, 60, 0.9)
    _detect(obj)
    assert {leg.chain_length for leg in obj.procedural_legs.legs} == {5}
    obj.procedural_legs.legs.clear()
    bpy.context.view_layer.objects.active = obj
    for leg in (f"leg{i}_5.{side}" for i in range(3) for side in "LR"):
        assert bpy.ops.procedural_legs.add_leg(tip_bone=leg, chain_length=6) == {"FINISHED"}
    with pytest.raises(RuntimeError, match="A leg needs at least 2 bones, not 1"):
        bpy.ops.procedural_legs.add_leg(tip_bone="stub", chain_length=1)
    assert [leg.chain_length for leg in obj.procedural_legs.legs] == [6] * 6
    frames = list(range(1, 61))
    # at rest every hip and foot tip where it stands (FABRIK moves the middle joints by up to 7.3 mm)
    played = _check_walk(obj, frames, rest_points=np.array([(b.name.endswith(("_0.L", "_0.R")), b.name.endswith(
        ("_5.L", "_5.R"))) for b in obj.pose.bones]))
    _check_bake(obj, frames, played, {b.name: b.rotation_mode for b in obj.pose.bones if b.name.startswith("leg")})


def test_switching_inherit_rotation_off_during_the_preview_rebuilds_its_walk():
    """The rig's Walk is rebuilt when a leg bone's Inherit Rotation changes (rig_config.setup_key): the frames after
    pose as a preview started with it off does (before: the old writer's pose, a foot 44 mm off)."""
    _ground()
    obj = _spider(0.01)
    _key_walk(obj, 40, 0.6)
    _detect(obj)
    obj.procedural_legs.live_preview = True
    scene = bpy.context.scene
    scene.frame_set(5)
    obj.data.bones["leg1_2.L"].use_inherit_rotation = False
    for frame in range(6, 30):
        scene.frame_set(frame)
    toggled = _points(obj)
    preview.invalidate(obj)
    scene.frame_set(29)
    assert np.abs(_points(obj) - toggled).max() < 1e-6
