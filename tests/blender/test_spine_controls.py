"""The spine bend in Controls output (issue 13 item 3 with issue 14 item 1): a Rigify-generated quadruped's fore legs
hang from its ``chest`` control, its hind legs from the torso (through the hips' spine); the walk bends the spine
through ``chest`` (``spine_controls``), so over test_spine_bend's 12 degree slope and 12 cm step each group's hips
(read on its DEF thighs) go where the core's bend puts them, as the metarig's do in Bone Rotations output; the feet
on the DEF bones keep test_controls' thresholds; the preview gives every channel back; every bake mode keys
``chest``. A rig whose spine no control bends walks rigid and says why."""

import bpy
import numpy as np
import pytest
from test_controls import SPINE_FK as FK
from test_controls import _channels, _keyed_bones, _measure, _track
from test_detect_feet import generated, rigify  # noqa: F401 - the fixture
from test_spine_bend import WALK, _ride
from test_spine_bend import _walking as spine_bend_walking

from procedural_legs.blender import action_api, bake, controls, creatures, ops, preview, rig, rig_config
from procedural_legs.blender.creatures import BoneSpec

pytestmark = pytest.mark.usefixtures("rigify")


def _walking(ground, kind="generated", spine=True):
    """test_spine_bend's walk of the basic quadruped: its generated rig (Controls output), or its metarig."""
    return spine_bend_walking("basic_quadruped", ground, spine,
                              (lambda: generated("basic_quadruped")) if kind == "generated" else None)


def _hips_off(obj):
    """The live walk: per Detect Legs' group (a left/right pair), the largest distance on any frame between its hips
    as the rig poses them (the heads of its legs' first chain bones: DEF thighs) and where the walk's core has them
    (its joints), m; the rig's DEF foot points (F, P, 3) and the walk's airborne flags (F, L). The preview stays on."""
    scene = bpy.context.scene
    legs = obj.procedural_legs.legs
    hips = [rig.chain_bone_names(obj, leg.tip_bone, leg.chain_length)[0] for leg in legs]
    obj.procedural_legs.live_preview = True
    off = {}
    for frame in range(scene.frame_start, scene.frame_end + 1):
        scene.frame_set(frame)
        state = preview.walk_of(obj).states[frame]
        w = np.array(obj.matrix_world)
        posed = np.array([tuple(obj.pose.bones[n].head) for n in hips]) @ w[:3, :3].T + w[:3, 3]
        core = np.array([joints[0] for joints in state.joints])
        for i, leg in enumerate(legs):
            off[leg.group] = max(off.get(leg.group, 0.0), float(np.linalg.norm(posed[i] - core[i])))
    assert preview.status(obj) is None
    return off


def test_a_rigify_rig_bends_its_spine_through_its_fk_controls():
    """The torso carries the fore legs; the hind legs bend through the spine's FK controls between them (the
    chest would turn the fore legs about a pivot 0.16 m from their hips, half its turn: ``spine_controls``)."""
    obj = generated("basic_quadruped")
    bpy.ops.object.mode_set(mode="OBJECT")
    ops.detect_legs(obj)
    assert obj.procedural_legs.output_mode == "CONTROLS"
    setup = rig_config.RigSetup.build(obj)
    assert setup.body_bone == "torso" and setup.spine_bones == ((), FK) and setup.spine_note is None
    assert setup.spine_gains == ((), (1.0, 1.0, 1.0))
    fore = [i for i, chain in enumerate(setup.chains) if "front" in chain[0]]
    assert setup.config.spine.group.tolist() == [0 if i in fore else 1 for i in range(len(setup.chains))]
    assert {(name, "rotation_quaternion") for name in FK} <= set(rig_config.walk_channels(obj))
    obj.procedural_legs.spine_bend = False
    assert rig_config.RigSetup.build(obj).config.spine is None


def test_a_rig_whose_legs_stand_at_their_reach_cap_walks_crouched():
    """The generated rig's fore legs stand at their reach cap (98 % of their IK reach) at rest: the body rides lower
    by the least that puts every leg's rest stance within ``controls.CROUCH`` of its cap, its rest points and feet
    raised that much in body space; Bone Rotations output (no cap) keeps them."""
    obj = generated("basic_quadruped")
    bpy.ops.object.mode_set(mode="OBJECT")
    ops.detect_legs(obj)
    setup = rig_config.RigSetup.build(obj)
    config = setup.config
    share = config.rest_distance / config.max_reach
    assert 0.03 < setup.crouch < 0.05
    assert abs(share.max() - controls.CROUCH) < 1e-9
    obj.procedural_legs.output_mode = "BONES"
    with pytest.raises(rig.RigError, match="Copy Transforms constraint .* sets the rotation of bone 'DEF-"):
        rig_config.RigSetup.build(obj)  # the DEF bones copy the rig's: bone rotations would never show
    for pose_bone in obj.pose.bones:  # the same legs with the rig's constraints muted
        for constraint in pose_bone.constraints:
            constraint.mute = True
    bones = rig_config.RigSetup.build(obj)
    assert bones.crouch == 0.0 and bones.config.max_reach is None
    assert np.allclose(config.rest - bones.config.rest, [0.0, 0.0, setup.crouch], atol=1e-12)
    assert np.allclose(config.feet.model.rest_origin - bones.config.feet.model.rest_origin, [0.0, 0.0, setup.crouch],
                       atol=1e-12)
    assert np.array_equal(config.feet.model.points, bones.config.feet.model.points)


def _walked(ground):
    """``_walking``'s generated rig walked live: (each group's hips off the core's, m; the largest bend, degrees; the
    DEF feet's numbers (test_controls' ``_measure``); each group's ride (test_spine_bend's ``_ride``))."""
    obj = _walking(ground)
    frames = list(range(bpy.context.scene.frame_start, bpy.context.scene.frame_end + 1))
    off = _hips_off(obj)
    points = _track(obj, frames)
    walked = preview.walk_of(obj)
    air = np.array([walked.states[f].airborne for f in range(1, 1 + WALK)])
    bend = max(float(np.degrees(np.abs(walked.states[f].spine_bend).max())) for f in frames)
    obj.procedural_legs.live_preview = False
    found = _measure(obj, points, air, WALK)
    ride, _, _ = _ride(obj, ground)
    print(f"{ground}, Controls output (generated rig): hips off the core's "
          + ", ".join(f"group {g} {1000 * v:.2f} mm" for g, v in off.items()) + f"; largest bend {bend:.1f} deg; "
          + "each group's hips over its planted feet "
          + ", ".join(f"group {g} {1000 * v.min():+.0f}/{1000 * v.max():+.0f} mm" for g, v in ride.items())
          + f"; DEF feet {found}; crouch {1000 * walked.setup.crouch:.1f} mm")
    return off, bend, found, ride


@pytest.mark.parametrize("ground", ["slope", "step"])
def test_each_groups_hips_go_where_the_core_bends_them(ground):
    """Each group's hips (its DEF thighs' heads) within 1 mm of where the core's bend puts them on every frame, as
    the metarig's are in Bone Rotations output (both printed)."""
    metarig = _walking(ground, "metarig")
    bone_off = _hips_off(metarig)
    metarig.procedural_legs.live_preview = False
    print(f"{ground}, Bone Rotations (metarig): hips off the core's "
          + ", ".join(f"group {g} {1000 * v:.2f} mm" for g, v in bone_off.items()))
    bpy.ops.wm.read_homefile(use_empty=True)
    off, bend, _, _ = _walked(ground)
    assert bend > 5.0  # it does bend
    assert max(off.values()) < 1e-3


@pytest.mark.parametrize("ground", ["slope", "step"])
def test_each_group_rides_at_its_feet_height_and_the_feet_hold(ground):
    """Each group rides within 20 mm of its feet's height (test_spine_bend's bound for the metarig); the DEF feet keep
    test_controls' thresholds."""
    _, _, found, ride = _walked(ground)
    assert max(float(np.abs(v).max()) for v in ride.values()) < 0.02
    assert found["under"] <= 0.003 and found["sink"] <= 0.003 and found["slide"] <= 0.002
    assert found["pair_up"] == 0 and found["down"] >= 2 and found["touching"] >= 2


def test_preview_off_restores_every_control_and_every_bake_mode_keys_the_spine():
    obj = _walking("step")
    scene = bpy.context.scene
    scene.frame_set(scene.frame_end)
    before = _channels(obj)
    _, bend, turns = _ride(obj, "step")  # the preview on, every frame, then off
    assert bend > 2.0
    scene.frame_set(scene.frame_end)
    assert _channels(obj) == before  # the spine's controls too, bit for bit
    bones = obj.pose.bones

    def played(frame):
        scene.frame_set(frame)
        return np.array([tuple(bones[name].rotation_quaternion) for name in FK])

    for mode in ("EVERY", "SPARSE"):
        result = bake.bake(obj, mode=mode)
        assert result.keys > 0 and set(FK) <= _keyed_bones(obj), mode
        paths = {fc.data_path for fc in action_api.fcurves(action_api.assigned(obj))}
        assert {f'pose.bones["{name}"].rotation_quaternion' for name in FK} <= paths
        for frame in range(scene.frame_start, scene.frame_end + 1, 6):
            np.testing.assert_allclose(played(frame), turns[frame - scene.frame_start],
                                       atol=2e-3 if mode == "EVERY" else 5e-3)
        if mode == "EVERY":
            bake.restore_previous_action(obj)
    curve = next(fc for fc in action_api.fcurves(action_api.assigned(obj))
                 if fc.data_path == f'pose.bones["{FK[0]}"].rotation_quaternion' and fc.array_index == 1)
    for key in curve.keyframe_points:  # spoil 40..60: the range bake puts the walk back there
        if 40 <= key.co[0] <= 60:
            key.co[1] += 0.3
    assert bake.bake_range(obj, 40, 60).keys > 0
    for frame in (40, 50, 60):
        np.testing.assert_allclose(played(frame), turns[frame - scene.frame_start], atol=5e-3)


def test_a_spine_no_control_bends_stays_rigid_and_says_why():
    """The generated rig with its spine's controls hidden (their bone collections): no control the animator sees
    turns a group, so the spine stays rigid in Controls output, the note under the preview's status (the Legs panel)
    says so, and the walk goes on."""
    obj = _walking("step")
    for collection in obj.data.collections_all:
        if collection.name.startswith("Spine"):
            collection.is_visible = False
    setup = rig_config.RigSetup.build(obj)
    assert setup.config.spine is None and setup.spine_bones == ()
    assert "spine stays rigid in Controls output" in setup.spine_note
    obj.procedural_legs.live_preview = True
    bpy.context.scene.frame_set(30)
    assert preview.status(obj) is None
    assert "spine stays rigid" in preview.walk_of(obj).notice
    obj.procedural_legs.live_preview = False


# -- a plain IK quadruped ----------------------------------------------------------------------------


def _ik_quadruped(driven):
    """A quadruped with plain IK legs (thigh, shin, foot; an IK constraint on each shin aimed at a foot control under
    the root, the foot copying its rotation) facing -Y: the hind legs on the pelvis (the body), the fore legs on the
    chest at the end of a free spine (spine1, spine2, chest). ``driven``: the chest copies a control (``chest_ctrl``,
    under the pelvis, where the chest is) in World space."""
    specs = [BoneSpec("root", (0, 0, 0), (0, 0.3, 0)), BoneSpec("pelvis", (0, 0.4, 0.6), (0, 0.2, 0.6), "root"),
             BoneSpec("spine1", (0, 0.2, 0.6), (0, 0.0, 0.6), "pelvis", True),
             BoneSpec("spine2", (0, 0.0, 0.6), (0, -0.2, 0.6), "spine1", True),
             BoneSpec("chest", (0, -0.2, 0.6), (0, -0.4, 0.6), "spine2", True)]
    if driven:
        specs.append(BoneSpec("chest_ctrl", (0, -0.2, 0.6), (0, -0.4, 0.6), "pelvis"))
    for end, y, parent in (("hind", 0.4, "pelvis"), ("fore", -0.35, "chest")):
        for side, x in (("L", 0.12), ("R", -0.12)):
            name = f"{end}.{side}"
            specs += [BoneSpec(f"thigh_{name}", (x, y, 0.55), (x, y + 0.05, 0.3), parent),
                      BoneSpec(f"shin_{name}", (x, y + 0.05, 0.3), (x, y, 0.05), f"thigh_{name}", True),
                      BoneSpec(f"foot_{name}", (x, y, 0.05), (x, y - 0.1, 0.0), f"shin_{name}", True),
                      BoneSpec(f"ctrl_{name}", (x, y, 0.05), (x, y - 0.1, 0.0), "root")]
    obj = creatures.build_armature("IKQuadruped", specs)
    for pose_bone in obj.pose.bones:
        if pose_bone.name.startswith("shin_"):
            ik = pose_bone.constraints.new("IK")
            ik.target, ik.subtarget, ik.chain_count = obj, "ctrl_" + pose_bone.name[5:], 2
        elif pose_bone.name.startswith("foot_"):
            copy = pose_bone.constraints.new("COPY_ROTATION")
            copy.target, copy.subtarget = obj, "ctrl_" + pose_bone.name[5:]
    if driven:
        copy = obj.pose.bones["chest"].constraints.new("COPY_TRANSFORMS")
        copy.target, copy.subtarget = obj, "chest_ctrl"
    bpy.context.view_layer.objects.active = obj
    return obj


@pytest.mark.parametrize("driven", [False, True])
def test_a_plain_ik_quadruped_bends_its_free_spine_or_the_control_it_follows(driven):
    """Controls output on a plain IK rig: a free spine bends its own bones, as in Bone Rotations output; a chest that
    copies a control bends through that control. Up test_spine_bend's slope each group's hips stay where the core's
    bend puts them (the fore legs' thighs hang from the chest), within 1 mm."""
    obj = spine_bend_walking("ik", "slope", make=lambda: _ik_quadruped(driven))
    settings = obj.procedural_legs
    assert settings.output_mode == "CONTROLS" and len(settings.legs) == 4
    setup = rig_config.RigSetup.build(obj)
    assert setup.body_bone == "pelvis" and setup.spine_note is None
    assert setup.spine_bones == ((), ("chest_ctrl",) if driven else ("spine1", "spine2", "chest"))
    off = _hips_off(obj)
    bend = max(float(np.degrees(np.abs(state.spine_bend).max())) for state in preview.walk_of(obj).states.values())
    settings.live_preview = False
    print("plain IK quadruped, chest", "driven" if driven else "free", f"largest bend {bend:.1f} deg, hips off the "
          "core's", ", ".join(f"group {g} {1000 * v:.2f} mm" for g, v in off.items()))
    assert bend > 0.5 and max(off.values()) < 1e-3
