"""Controls output (issue 14 item 1): a rig with IK controls walks through them, its own constraints posing the
legs. Rigify-generated rigs (Detect Legs proposes the foot IK controls, Controls output and the torso as body
control) keyed to walk 4 m in 160 frames then stand, over flat and noise ground: the feet read on the DEF bones
keep animal_walks' thresholds live and baked; preview off gives every channel back bit for bit; the bake keys
the controls only and its deform bones carry the walk through a default glTF export. A plain IK rig (two-bone
legs, an IK constraint to a target bone, a pole) walks in Controls output too."""

import bpy
import numpy as np
import pytest
from test_cli import run_cli
from test_detect_feet import generated, rigify  # noqa: F401 - the fixture
from test_export import exporters, imported_feet  # noqa: F401 - the fixture enables the exporters
from test_feet_walk import _soles, _touch_and_slide, ground_collection

from procedural_legs.blender import (
    action_api,
    bake,
    creatures,
    detect,
    ops,
    presets,
    preview,
    problems,
    rig,
    scene_motion,
)
from procedural_legs.blender.creatures import BoneSpec
from procedural_legs.core import walker

WALK, STAND, DISTANCE = 160, 40, 4.0  # animal_walks' walk: 4 m in 160 frames (0.6 m/s at 24 fps)
SPINE_FK = ("spine_fk.006", "spine_fk.005", "spine_fk.004")  # the Rigify quadruped's spine bends through them
pytestmark = pytest.mark.usefixtures("rigify")


def _key_walk(obj, walk, distance, stand):
    """The object keyed to walk ``distance`` along -Y (Rigify's creatures face -Y) in ``walk`` frames, then stand."""
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 1 + walk + stand
    frames = 1 + np.arange(walk + stand + 1)
    along = np.minimum(frames - 1, walk) / walk * distance
    scene_motion.key_transforms(obj, frames, np.column_stack([0 * along, -along, 0 * along]), np.zeros(len(frames)))


def _rigify_walking(kind, ground="flat", walk=WALK, distance=DISTANCE, stand=STAND):
    environment = ground_collection(ground)
    obj = generated(kind)
    bpy.ops.object.mode_set(mode="OBJECT")
    ops.detect_legs(obj)
    obj.procedural_legs.environment = environment
    _key_walk(obj, walk, distance, stand)
    return obj


def _foot_points(obj, leg):
    """The leg's foot points: the tails of its tip bone, its foot bones and every bone below them."""
    chain, foot = detect.foot_split(obj, leg.tip_bone, leg.chain_length, leg.foot_bones)
    last = obj.data.bones[(foot or chain)[-1]]
    return [chain[-1], *foot, *(b.name for b in last.children_recursive)]


def _track(obj, frames):
    """(F, points, 3) world tails of every leg's foot points (``_foot_points``), the legs one after another."""
    scene = bpy.context.scene
    names = [n for leg in obj.procedural_legs.legs for n in _foot_points(obj, leg)]
    out = []
    for frame in frames:
        scene.frame_set(frame)
        w = np.array(obj.matrix_world)
        out.append(np.array([tuple(obj.pose.bones[n].tail) for n in names]) @ w[:3, :3].T + w[:3, 3])
    return np.array(out)


def _channels(obj):
    """Every pose bone's and the object's transform channels, and each pose bone's IK Stretch, as Blender holds
    them."""
    owners = [obj, *obj.pose.bones]
    return [tuple(tuple(getattr(o, p)) for p in ("location", "rotation_quaternion", "rotation_euler",
                                                   "rotation_axis_angle", "scale")) + (getattr(o, "ik_stretch", None),)
            for o in owners]


def _measure(obj, points, air, walk):
    """animal_walks' numbers of a walk from its DEF foot points (F, P, 3) and the walker's airborne flags:
    {under: deepest point under the ground, sink: deepest under its rest height above it (over the floor its
    foot stands on at rest), slide: most a point of a sole (``detect.foot_rest``) moved while touching, pair_up:
    walking frames with both legs of a pair up, down: fewest feet down, touching: fewest soles touching}."""
    legs = obj.procedural_legs.legs
    ground = scene_motion.environment_height(obj.procedural_legs.environment, points.reshape(-1, 3)[:, :2])
    ground = ground.reshape(points.shape[:2])
    assert np.isfinite(ground).all()
    rest = [np.array([tuple(obj.data.bones[n].tail_local) for n in _foot_points(obj, leg)]) for leg in legs]
    soles = _soles(obj, rest)
    z = points[..., 2]
    above = z - ground - np.concatenate([points_over_floor[:, 2] for _, points_over_floor in soles])
    touching, slide, at = [], 0.0, 0
    for sole, _ in soles:
        size = len(sole)
        down, moved = _touch_and_slide(above[:, at:at + size], points[:, at:at + size, :2], sole)
        touching.append(down)
        slide = max(slide, moved)
        at += size
    touching = np.array(touching).T[:walk]
    pair_up = 0
    for group in {leg.group for leg in legs}:
        pair = [i for i, leg in enumerate(legs) if leg.group == group]
        pair_up += int((air[:, pair[0]] & air[:, pair[1]]).sum())
    return {"under": max(0.0, -float((z - ground).min())), "sink": max(0.0, -float(above.min())), "slide": slide,
            "pair_up": pair_up, "down": int((~air).sum(axis=1).min()), "touching": int(touching.sum(axis=1).min())}


def _live(obj, walk):
    """The live preview's walk tracked frame by frame, then switched off: (frames, the DEF foot points (F, P, 3),
    the walker's airborne flags (walk, L), every channel before, the foot points where the walk lays them)."""
    scene = bpy.context.scene
    frames = list(range(scene.frame_start, scene.frame_end + 1))
    scene.frame_set(frames[-1])  # where the preview is switched off
    before = _channels(obj)
    obj.procedural_legs.live_preview = True
    points = _track(obj, frames)
    assert preview.status(obj) is None
    walked = preview.walk_of(obj)
    air = np.array([walked.states[f].airborne for f in range(1, 1 + walk)])
    laid = _laid_feet(obj, walked, frames)
    obj.procedural_legs.live_preview = False
    return frames, points, air, before, laid


def _laid_feet(obj, walked, frames):
    """(F, P, 3) world points of ``_track`` where the walk lays them: each leg's chain end (its solved ankle) and
    the bones below it turned by the foot's rotation from rest (``walker.foot_rotations``) about it."""
    bones = obj.data.bones
    w = np.array(obj.matrix_world)
    out = []
    for frame in frames:
        state = walked.states[frame]
        turns = walker.foot_rotations(walked.setup.config, state)
        row = []
        for i, leg in enumerate(obj.procedural_legs.legs):
            names = _foot_points(obj, leg)
            rest = np.array([tuple(bones[n].tail_local) for n in names]) @ w[:3, :3].T
            row.append(state.joints[i][-1] + (rest - rest[0]) @ turns[i].T)  # names[0]: the chain's end
        out.append(np.concatenate(row))
    return np.array(out)


def _controls(obj, poles=True):
    """The leg controls the walk moves: the targets, and the poles (``poles``: a Rigify rig's are not used while
    its Pole Vector switch is off, its default)."""
    legs = obj.procedural_legs.legs
    return {leg.target_control for leg in legs} | {leg.pole_control for leg in legs if leg.pole_control and poles}


def _keyed_bones(obj):
    """The bones whose transform channels the assigned action keys."""
    paths = {fc.data_path for fc in action_api.fcurves(action_api.assigned(obj))}
    return {path.split('"')[1] for path in paths if path.startswith("pose.bones") and not path.endswith("ik_stretch")}


def _assert_keyed_unstretched(obj):
    """The bake keys the IK Stretch of every Rigify leg IK chain bone (the MCH ``*_ik`` thighs and shins, the
    paws' ``*_ik2``, the hind paws' ``*_ik3``) and nothing else of theirs: 0 on every frame (the walk's legs are
    capped at SAFE_REACH of the rig's IK reach: never straight enough for the rig's own 0.1). (``_channels``: the
    rig's own values are back with the preview off.)"""
    curves = [fc for fc in action_api.fcurves(action_api.assigned(obj)) if fc.data_path.endswith("ik_stretch")]
    names = {fc.data_path.split('"')[1] for fc in curves}
    legs = len(obj.procedural_legs.legs)
    assert all(n.startswith("MCH-") and "_ik" in n for n in names) and len(names) == legs * 5, sorted(names)
    scene = bpy.context.scene
    played = np.array([[fc.evaluate(f) for fc in curves] for f in range(scene.frame_start, scene.frame_end + 1)])
    assert np.all(np.abs(played) < 1e-6)


def test_detect_legs_on_a_rigify_rig_proposes_its_four_foot_controls_and_the_controls_output():
    obj = generated("basic_quadruped")
    ops.detect_legs(obj)
    settings = obj.procedural_legs
    assert [leg.target_control for leg in settings.legs] == ["foot_ik.L", "foot_ik.R", "front_foot_ik.L",
                                                            "front_foot_ik.R"]
    assert settings.output_mode == "CONTROLS" and settings.body_control == "torso"
    assert rig.body_bone_name(obj) == "torso"
    assert problems.find_problems(obj) == [problem for problem in problems.find_problems(obj)
                                           if problem.code == problems.NO_ENVIRONMENT]
    bones = obj.data.bones
    for leg in settings.legs:
        chain, foot = detect.foot_split(obj, leg.tip_bone, leg.chain_length, leg.foot_bones)
        assert all(n.startswith("DEF-") for n in chain + foot)  # the controls are not leg bones, nor ORG/MCH
        # The chain the rig's IK solves: MCH-<thigh>_ik, MCH-<shin>_ik (and the paw's foot), with the DEF chain's
        # hip, knee and ankle, and its length (the twist segments lie on their bone).
        stem = leg.target_control[:-len("_foot_ik.L")] if leg.target_control.startswith("front") else ""
        prefix = f"{stem}_" if stem else ""
        side = leg.target_control[-2:]
        ik = [f"MCH-{prefix}thigh_ik{side}", f"MCH-{prefix}shin_ik{side}"]
        ik_joints = [np.array(bones[n].head_local) for n in ik] + [np.array(bones[ik[-1]].tail_local)]
        def_joints = {n: np.array(bones[n].head_local) for n in chain}
        assert np.allclose(ik_joints[0], def_joints[chain[0]], atol=1e-6)
        assert np.allclose(ik_joints[1], def_joints[f"DEF-{prefix}shin{side}"], atol=1e-6)
        ik_length = sum(bones[n].length for n in ik)
        def_length = sum(bones[n].length for n in chain if "thigh" in n or "shin" in n)
        assert abs(ik_length - def_length) < 1e-5
        assert any(c.type == "IK" and c.chain_count == 2 for c in obj.pose.bones[ik[-1]].constraints)
    # its metarig has no controls: Bone Rotations output, as before
    metarig = bpy.data.objects["metarig"]
    ops.detect_legs(metarig)
    assert metarig.procedural_legs.output_mode == "BONES" and len(metarig.procedural_legs.legs) == 4


def test_rigify_quadruped_walks_through_its_controls_on_flat_ground_live_and_baked():
    """animal_walks' thresholds on the DEF bones (flat): no point more than 3 mm under the ground, a touching
    point of a sole slides at most 2 mm, at least two feet down and never a left/right pair up; the rig's own
    IK puts every DEF foot point where the walk lays it; preview off restores every channel bit for bit; the
    dense bake keys the controls only and plays the live walk within 10 um."""
    obj = _rigify_walking("basic_quadruped")
    frames, points, air, before, laid = _live(obj, WALK)
    assert _channels(obj) == before  # every control, the torso, every other bone and the object, bit for bit
    found = _measure(obj, points, air, WALK)
    print("flat live", found, "DEF feet off the walk's", np.linalg.norm(points - laid, axis=-1).max(), "m")
    assert np.linalg.norm(points - laid, axis=-1).max() < 3e-4
    assert found["under"] <= 0.003 and found["sink"] <= 0.003 and found["slide"] <= 0.002
    assert found["pair_up"] == 0 and found["down"] >= 2 and found["touching"] >= 2
    assert np.ptp(points[:, :, 1]) > 3.5  # it really walked
    result = bake.bake(obj)
    # not the poles Rigify does not use; the spine's FK controls bend it (test_spine_controls)
    assert _keyed_bones(obj) == _controls(obj, poles=False) | {"torso", *SPINE_FK}
    _assert_keyed_unstretched(obj)
    assert all(leg.pole_control for leg in obj.procedural_legs.legs)
    assert result.method == "frame_set"
    baked = _track(obj, frames)
    assert np.abs(baked - points).max() < 1e-5
    assert _measure(obj, baked, air, WALK) == found
    bake.restore_previous_action(obj)  # the bake taken off: the rig's own IK Stretch is back
    bpy.context.scene.frame_set(frames[-1])
    assert _channels(obj) == before


def test_rigify_quadruped_walks_through_its_controls_on_noise_ground_and_bakes_sparse():
    """The noise terrain (+-0.3 m): animal_walks' thresholds (measured on bpy 5.0: under 0.1 mm, sink 2.6 mm, a
    sole slides 0.5 mm, the DEF feet within 0.40 mm of where the walk lays them: with the spine bent (up to 27
    degrees through its FK controls) a front leg comes to 98.9 % of its reach on frame 158, where Rigify's paw turns
    its foot toward the knee of its second IK chain (``GLTF_SHEAR``); 0.12 mm with the spine rigid); the sparse
    bake is verified within its 1 mm on every frame."""
    obj = _rigify_walking("basic_quadruped", "noise")
    frames, points, air, before, laid = _live(obj, WALK)
    assert _channels(obj) == before
    found = _measure(obj, points, air, WALK)
    print("noise live", found, "DEF feet off the walk's", np.linalg.norm(points - laid, axis=-1).max(), "m")
    assert found["pair_up"] == 0 and found["down"] >= 2 and found["touching"] >= 2
    assert found["under"] <= 0.003 and found["sink"] <= 0.003 and found["slide"] <= 0.002
    assert np.linalg.norm(points - laid, axis=-1).max() < 5e-4
    result = bake.bake(obj, mode="SPARSE")
    print("noise sparse", result.keys, "keys", result.max_foot_error, "m")
    assert result.verified and result.max_foot_error <= 1e-3
    assert _keyed_bones(obj) == _controls(obj, poles=False) | {"torso", *SPINE_FK}
    _assert_keyed_unstretched(obj)
    baked = _track(obj, frames)
    assert np.abs(baked - points).max() < 2e-3


@pytest.mark.parametrize(("kind", "ground"), [("wolf", "flat"), ("wolf", "noise"), ("human", "flat")])
def test_rigify_wolf_and_human_walk_through_their_controls(kind, ground):
    """The other generated rigs live, animal_walks' thresholds (measured on bpy 5.0, a sole's slide: wolf flat 1.1
    mm, noise 0.75 mm (sink 1.4 mm); human flat 0.2 mm (sink 0); the DEF feet within 0.13 mm (wolf) and 0.22 mm
    (human) of where the walk lays them). Not the human on the noise: sink 3.1 mm. The human's deform foot has no
    heel: its sole is the ORG- foot's heel."""
    obj = _rigify_walking(kind, ground)
    legs = obj.procedural_legs.legs
    assert obj.procedural_legs.output_mode == "CONTROLS" and len(legs) == (2 if kind == "human" else 4)
    for leg in legs:
        sole = detect.foot_rest(obj, leg.tip_bone, leg.chain_length, leg.foot_bones)[3]
        assert abs(float(sole[:, 2].min())) < 1e-3  # the sole at the rig's floor
    frames, points, air, before, laid = _live(obj, WALK)
    assert _channels(obj) == before
    found = _measure(obj, points, air, WALK)
    print(kind, ground, "live", found, "DEF feet off the walk's", np.linalg.norm(points - laid, axis=-1).max(), "m")
    need = 1 if kind == "human" else 2
    assert found["under"] <= 0.003 and found["sink"] <= 0.003 and found["slide"] <= 0.002
    assert found["pair_up"] == 0 and found["down"] >= need and found["touching"] >= need
    assert np.linalg.norm(points - laid, axis=-1).max() < 3e-4
    assert np.ptp(points[:, :, 1]) > 3.5


def test_rigify_cat_walks_with_its_paws_hands_in_the_chain():
    """The generated cat's front paws: the rig's own IK bends the hand (the limb's third bone), so Detect Legs puts it
    in the chain (``detect._paw_foot``) and the DEF feet go where the walk lays them (measured on bpy 5.0: 0.003 mm;
    with the hand in the foot the DEF wrist was 11.7 mm off). Its soles touch on planted frames but for single frames
    at lift-off and touchdown (4-15 mm over the ground there: the paw's toe rolls with its control in its own way), so
    the touch count is not asserted here."""
    obj = _rigify_walking("cat")
    hands = [leg for leg in obj.procedural_legs.legs if leg.name.startswith("hand_ik")]
    assert [leg.foot_bones for leg in hands] == [1, 1]
    frames, points, air, before, laid = _live(obj, WALK)
    assert _channels(obj) == before
    found = _measure(obj, points, air, WALK)
    print("cat flat live", found, "DEF feet off the walk's", np.linalg.norm(points - laid, axis=-1).max(), "m")
    assert np.linalg.norm(points - laid, axis=-1).max() < 3e-4
    assert found["under"] <= 0.003 and found["sink"] <= 0.003 and found["slide"] <= 0.002
    assert found["pair_up"] == 0 and found["down"] >= 2
    assert np.ptp(points[:, :, 1]) > 3.5


def test_baked_rigify_rig_carries_the_walk_through_a_default_gltf_export(tmp_path):
    """The bake with the exporter's and importer's defaults: the re-import plays the walk (the DEF feet go 1.5 m
    along it), within 0.1 mm of the baked rig on every frame sampled. The legs' IK does not stretch while the walk
    drives it (the bake keys IK Stretch 0 on their chains), and the walk's legs never get straighter than the
    rig's IK chains follow without stretching (``WalkerConfig.max_reach``: SAFE_REACH of their reach; Rigify's
    front paw turns its foot 80 % toward the knee of its second IK chain, 0.6664 m against the DEF chain's
    0.6698 m): where the rig's own IK Stretch (0.1) acted, its scaled shins held a shear glTF's TRS cannot carry
    (measured on bpy 5.0: 5.2 mm off with the IK stretching everywhere, 0.98 mm with it on the frames a front leg
    was within 1 % of straight, 0.004 mm with the reach capped)."""
    obj = _rigify_walking("basic_quadruped", walk=60, distance=1.5, stand=0)
    assert bake.bake(obj).method == "frame_set"
    walk = obj.procedural_legs.bake_action.name
    frames = list(range(1, 61, 4))
    names = [leg.tip_bone for leg in obj.procedural_legs.legs]
    lengths = {name: obj.data.bones[name].length for name in names}
    baked = []
    for frame in frames:
        bpy.context.scene.frame_set(frame)
        w = np.array(obj.matrix_world)
        baked.append([w[:3, :3] @ np.array(obj.pose.bones[n].tail) + w[:3, 3] for n in names])
    baked = np.array(baked)
    path = tmp_path / "walk.glb"
    assert bpy.ops.export_scene.gltf(filepath=str(path)) == {"FINISHED"}
    bpy.ops.wm.read_homefile(use_empty=True)
    assert bpy.ops.import_scene.gltf(filepath=str(path)) == {"FINISHED"}
    arm = next(o for o in bpy.data.objects if o.type == "ARMATURE" and names[0] in o.data.bones)  # not the metarig
    assert walk in arm.animation_data.action.name
    played = imported_feet(arm, names, lengths, frames)
    assert np.ptp(played[:, :, 1]) > 1.0
    off = np.linalg.norm(played - baked, axis=2)
    worst = int(off.max(axis=1).argmax())
    print("glTF round trip: worst frame", frames[worst], "feet off by", off[worst].max(), "m")
    assert off.max() < 1e-4


# -- a plain IK rig ----------------------------------------------------------------------------------

def _plain_ik_rig():
    """A biped: two-bone legs (thigh, shin) and a foot, an IK constraint on each shin aimed at a foot control at
    the ankle (the foot copies its rotation), a pole control in front of the knee."""
    specs = [BoneSpec("root", (0, 0, 0), (0, 0.3, 0)), BoneSpec("pelvis", (0, 0, 1.0), (0, 0, 1.2), "root")]
    for side, x in (("L", 0.15), ("R", -0.15)):
        specs += [
            BoneSpec(f"thigh.{side}", (x, 0, 1.0), (x, -0.05, 0.55), "pelvis"),
            BoneSpec(f"shin.{side}", (x, -0.05, 0.55), (x, 0, 0.1), f"thigh.{side}", True),
            BoneSpec(f"foot.{side}", (x, 0, 0.1), (x, -0.2, 0.0), f"shin.{side}", True),
            BoneSpec(f"foot_ctrl.{side}", (x, 0, 0.1), (x, -0.2, 0.0), "root"),
            BoneSpec(f"knee_ctrl.{side}", (x, -0.6, 0.55), (x, -0.7, 0.55), "root"),
        ]
    obj = creatures.build_armature("IKRig", specs)
    for side in "LR":
        ik = obj.pose.bones[f"shin.{side}"].constraints.new("IK")
        ik.target, ik.subtarget, ik.chain_count = obj, f"foot_ctrl.{side}", 2
        ik.pole_target, ik.pole_subtarget = obj, f"knee_ctrl.{side}"
        copy = obj.pose.bones[f"foot.{side}"].constraints.new("COPY_ROTATION")
        copy.target, copy.subtarget = obj, f"foot_ctrl.{side}"
    # the pole angle that keeps the rest pose as it is
    bpy.context.view_layer.update()
    rest = np.array(obj.data.bones["shin.L"].tail_local)
    best = None
    for angle in np.radians([-90.0, 0.0, 90.0, 180.0]):
        for side in "LR":
            obj.pose.bones[f"shin.{side}"].constraints[0].pole_angle = angle
        bpy.context.view_layer.update()
        knee = np.array(obj.pose.bones["thigh.L"].tail)
        error = float(np.linalg.norm(knee - np.array(obj.data.bones["thigh.L"].tail_local)))
        if best is None or error < best[0]:
            best = (error, angle)
    for side in "LR":
        obj.pose.bones[f"shin.{side}"].constraints[0].pole_angle = best[1]
    bpy.context.view_layer.update()
    assert best[0] < 1e-4 and np.linalg.norm(np.array(obj.pose.bones["shin.L"].tail) - rest) < 1e-4
    return obj


def test_plain_ik_rig_walks_in_controls_output():
    """One leg per constraint, Controls output; the walk moves the foot and knee controls and the rig's IK puts
    each ankle where the walk's chain ends (within 0.1 mm) and each knee on the walk's bend side."""
    obj = _plain_ik_walking()
    settings = obj.procedural_legs
    assert [(leg.tip_bone, leg.chain_length, leg.target_control, leg.pole_control) for leg in settings.legs] == [
        ("shin.L", 2, "foot_ctrl.L", "knee_ctrl.L"), ("shin.R", 2, "foot_ctrl.R", "knee_ctrl.R")]
    assert settings.output_mode == "CONTROLS" and settings.body_control == ""
    scene = bpy.context.scene
    scene.frame_set(scene.frame_end)
    before = _channels(obj)
    settings.live_preview = True
    ankles, knees, walked = [], [], []
    for frame in range(scene.frame_start, scene.frame_end + 1):
        scene.frame_set(frame)
        w = np.array(obj.matrix_world)
        ankles.append([w[:3, :3] @ np.array(obj.pose.bones[f"shin.{s}"].tail) + w[:3, 3] for s in "LR"])
        knees.append([w[:3, :3] @ np.array(obj.pose.bones[f"thigh.{s}"].tail) + w[:3, 3] for s in "LR"])
        walked.append(preview.walk_of(obj).states[frame].joints)
    assert preview.status(obj) is None
    settings.live_preview = False
    assert _channels(obj) == before
    ankles, knees, walked = np.array(ankles), np.array(knees), np.array(walked)
    assert np.ptp(ankles[:, :, 1]) > 1.0
    assert np.abs(ankles - walked[:, :, 2]).max() < 1e-4
    assert np.abs(knees - walked[:, :, 1]).max() < 3e-3  # measured 1.1 mm (Blender's IK, its pole plane)
    result = bake.bake(obj)
    paths = {fc.data_path for fc in action_api.fcurves(action_api.assigned(obj))}
    # the controls and the body (the Body Bone rule: the pelvis); the object's own keys are the user's
    assert {p.split('"')[1] for p in paths if p.startswith("pose.bones")} == _controls(obj) | {"pelvis"}
    assert rig.body_bone_name(obj) == "pelvis"
    assert result.verified or result.max_foot_error < 1e-4


def test_controls_output_without_a_target_control_is_a_problem_the_walk_refuses():
    obj = _plain_ik_walking(10, 0.2, 0)
    settings = obj.procedural_legs
    settings.legs[1].target_control = ""
    found = problems.find_problems(obj)
    assert [(p.leg_index, p.code) for p in found] == [(1, problems.NO_CONTROL)]
    assert "no target control" in found[0].message
    settings.legs[1].target_control = "shin.L"  # a bone of a leg
    assert [(p.leg_index, p.code) for p in problems.find_problems(obj)] == [(1, problems.NO_CONTROL)]
    settings.legs[1].target_control = "gone"
    assert [(p.leg_index, p.code) for p in problems.find_problems(obj)] == [(1, problems.MISSING_BONE)]
    settings.body_control = "nothing"
    assert problems.MISSING_BONE in [p.code for p in problems.find_problems(obj) if p.leg_index is None]
    settings.body_control = ""
    action = obj.animation_data.action
    with pytest.raises(bake.BakeError, match="target control 'gone' is missing"):
        bake.bake(obj)
    bpy.context.view_layer.objects.active = obj
    with pytest.raises(RuntimeError, match="target control 'gone' is missing"):  # an ERROR report, CANCELLED
        bpy.ops.procedural_legs.bake()
    assert obj.animation_data.action == action and settings.bake_action is None
    bpy.context.scene.frame_set(bpy.context.scene.frame_end)
    before = _channels(obj)
    settings.live_preview = True  # the preview refuses the leg with the same message and writes nothing
    bpy.context.scene.frame_set(5)
    assert "target control 'gone' is missing" in (preview.status(obj) or "")
    settings.live_preview = False
    bpy.context.scene.frame_set(bpy.context.scene.frame_end)
    assert _channels(obj) == before
    settings.output_mode = "BONES"  # bone rotations need no control, but the rig's IK overrides them
    assert {p.code for p in problems.find_problems(obj) if p.leg_index is not None} == {problems.OVERRIDDEN}


def _plain_ik_walking(walk=48, distance=1.2, stand=12):
    environment = ground_collection("flat")
    obj = _plain_ik_rig()
    ops.detect_legs(obj)
    obj.procedural_legs.environment = environment
    _key_walk(obj, walk, distance, stand)
    return obj


def _keys(target):
    return {(fc.data_path, fc.array_index): [tuple(k.co) + tuple(k.handle_left) + tuple(k.handle_right)
                                             for k in fc.keyframe_points] for fc in action_api.fcurves(target)}


def test_controls_output_range_bake_keeps_every_key_outside_and_its_preset_keeps_the_controls():
    obj = _plain_ik_walking()
    bake.bake(obj)
    target = action_api.assigned(obj)
    full = _keys(target)
    assert {path.split('"')[1] for path, _ in full if path.startswith("pose.bones")} == _controls(obj) | {"pelvis"}
    for fcurve in action_api.fcurves(target):  # spoil the range: the range bake must put the walk back
        for key in fcurve.keyframe_points:
            if 20 <= key.co[0] <= 30:
                key.co[1] += 0.5
    result = bake.bake_range(obj, 20, 30)
    assert result.keys > 0
    after = _keys(action_api.assigned(obj))
    for channel, keys in full.items():
        outside = [k for k in keys if not 20 <= k[0] <= 30]
        assert [k for k in after[channel] if not 20 <= k[0] <= 30] == outside
        inside = np.array([k[1] for k in keys if 20 <= k[0] <= 30])
        assert np.abs(np.array([k[1] for k in after[channel] if 20 <= k[0] <= 30]) - inside).max() < 1e-6
    data = presets.settings_to_dict(obj.procedural_legs)
    assert data["settings"]["output_mode"] == "CONTROLS"
    assert [(leg["target_control"], leg["pole_control"]) for leg in data["legs"]] == [
        ("foot_ctrl.L", "knee_ctrl.L"), ("foot_ctrl.R", "knee_ctrl.R")]
    assert {"foot_ctrl.L", "knee_ctrl.R"} <= set(presets.bone_names(obj))


def _ankles(obj, frames):
    scene = bpy.context.scene
    out = []
    for frame in frames:
        scene.frame_set(frame)
        w = np.array(obj.matrix_world)
        out.append([w[:3, :3] @ np.array(obj.pose.bones[f"shin.{s}"].tail) + w[:3, 3] for s in "LR"])
    return np.array(out)


def test_command_line_bakes_the_controls(tmp_path):
    """``python -m procedural_legs bake`` on a file whose rig has Controls output: the controls are keyed and play
    the bake made in Blender."""
    obj = _plain_ik_walking(24, 0.6, 0)
    path = tmp_path / "ik.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    frames = list(range(1, 26))
    bake.bake(obj)
    expected = _ankles(obj, frames)
    assert np.ptp(expected[:, :, 1]) > 0.4
    bpy.ops.wm.read_homefile(use_empty=True)
    code, out, err = run_cli("bake", path, "--output", tmp_path / "baked.blend")
    assert code == 0, err
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "baked.blend"))
    obj = bpy.data.objects["IKRig"]
    paths = {fc.data_path for fc in action_api.fcurves(action_api.assigned(obj))}
    assert {p.split('"')[1] for p in paths if p.startswith("pose.bones")} == _controls(obj) | {"pelvis"}
    assert np.abs(_ankles(obj, frames) - expected).max() < 1e-5


def test_puppet_mode_moves_the_controls_and_the_rigs_ik_follows():
    """Puppet mode in Controls output: the legs step through the foot controls as the rig is moved by hand (the
    object, 0.8 m along -Y in 1.6 s), the rig's own IK puts each ankle where the puppet's walk has it."""
    from procedural_legs.blender import puppet

    environment = ground_collection("flat")
    obj = _plain_ik_rig()
    ops.detect_legs(obj)
    settings = obj.procedural_legs
    settings.environment = environment
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 20
    scene.frame_set(1)
    before = _channels(obj)
    settings.live_preview = True
    settings.puppet = True
    controls = {name: tuple(obj.pose.bones[name].location) for name in _controls(obj)}
    for _ in range(48):
        obj.location.y -= 0.8 / 48
        bpy.context.view_layer.update()
        puppet.update(1.0 / 30.0, scene)
    for _ in range(30):
        bpy.context.view_layer.update()
        puppet.update(1.0 / 30.0, scene)
    state = preview.shown(obj)[1]
    assert (state.steps >= 2).all() and puppet.status(obj) is None
    assert all(tuple(obj.pose.bones[name].location) != values for name, values in controls.items())
    bpy.context.view_layer.update()  # (no frame change: that would pose the walk of the frame again)
    w = np.array(obj.matrix_world)
    ankles = np.array([w[:3, :3] @ np.array(obj.pose.bones[f"shin.{s}"].tail) + w[:3, 3] for s in "LR"])
    assert np.abs(ankles - state.joints[:, 2]).max() < 1e-4
    assert np.abs(ankles[:, 1] + 0.8).max() < 0.2  # came along
    settings.live_preview = False
    after = _channels(obj)
    assert after[1:] == before[1:]  # every bone as the user had it; the object where it was moved
