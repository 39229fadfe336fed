"""Detect Legs splits each leg into chain and foot (Rigify metarigs, the samples), finds the deform chains
and IK controls of Rigify-generated rigs, one leg per IK constraint on plain rigs (the walk with feet:
test_feet_walk)."""

import os
from types import SimpleNamespace

import addon_utils
import bpy
import pytest

from procedural_legs.blender import creatures, detect, ops, problems
from procedural_legs.blender.creatures import BoneSpec

SAMPLES = os.path.join(os.path.dirname(__file__), os.pardir, os.pardir, "sample_scenes")


@pytest.fixture(scope="module")
def rigify():
    addon_utils.enable("rigify", default_set=True)
    yield
    addon_utils.disable("rigify", default_set=True)


def metarig(kind):
    getattr(bpy.ops.object, f"armature_{kind}_metarig_add")()
    return bpy.context.object


def generated(kind):
    metarig(kind)
    assert bpy.ops.pose.rigify_generate() == {"FINISHED"}
    return bpy.context.object


def _detect_operator(obj):
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.procedural_legs.detect_legs() == {"FINISHED"}
    return obj.procedural_legs.legs


# The left legs, front first: (chain, foot) as foot_split names them from the stored setting.
METARIG_LEGS = {
    "basic_quadruped": [(["front_thigh.L", "front_shin.L", "front_foot.L"], ["front_toe.L"]),
                        (["thigh.L", "shin.L", "foot.L"], ["toe.L"])],  # digitigrade: the toe is the foot
    "wolf": [(["front_thigh.L", "front_shin.L", "front_foot.L"], ["front_toe.L"]),
             (["thigh.L", "shin.L", "foot.L"], ["toe.L"])],
    "horse": [(["upper_arm.L", "forearm.L", "forefoot.L"], ["f_toe.L", "f_hoof.L"]),  # unguligrade
              (["thigh.L", "lower_leg.L", "hind_foot.L"], ["r_toe.L", "r_hoof.L"])],
    "cat": [(["upper_arm.L", "forearm.L"], ["hand.L", "f_toe.L"]),
            (["thigh.L", "shin.L", "foot.L"], ["r_toe.L"])],
    "human": [(["thigh.L", "shin.L"], ["foot.L", "toe.L"])],  # plantigrade: foot and toe, not the heel
}


@pytest.mark.parametrize("kind", sorted(METARIG_LEGS))
def test_metarig_legs_are_split_into_chain_and_foot(rigify, kind):
    obj = metarig(kind)
    legs = list(_detect_operator(obj))
    expected = METARIG_LEGS[kind]
    assert len(legs) == 2 * len(expected)
    assert [leg.side for leg in legs] == ["LEFT", "RIGHT"] * len(expected)
    # Rigify's creatures face -Y: Detect Legs numbers pairs from +Y, so their hind legs come first.
    by_root = {detect.foot_split(obj, left.tip_bone, left.chain_length, 0)[0][0]: (left, right)
               for left, right in zip(legs[0::2], legs[1::2], strict=True)}
    assert sorted(by_root) == sorted(chain[0] for chain, _ in expected)
    for chain, foot in expected:
        left, right = by_root[chain[0]]
        assert detect.foot_split(obj, left.tip_bone, left.chain_length, left.foot_bones) == (chain, foot)
        mirrored = [[n[:-1] + "R" for n in part] for part in (chain, foot)]
        assert detect.foot_split(obj, right.tip_bone, right.chain_length, right.foot_bones) == tuple(mirrored)
        assert left.foot_bones == right.foot_bones == len(foot)
        assert left.target_control == "" and left.pole_control == ""
    assert not [p for p in problems.find_problems(obj) if p.leg_index is not None]


@pytest.mark.parametrize("kind", ["shark", "bird", "basic_human", "horse"])
def test_detect_warns_when_the_rigs_weight_is_far_outside_its_feet(rigify, kind):
    """Rigify's shark metarig has no legs: its side fins come down lowest, so they are found, and the operator
    warns that the shark's weight lies far outside them; the creatures with legs get no warning."""
    obj = metarig(kind)
    bpy.ops.object.mode_set(mode="OBJECT")
    reports = []
    stand_in = SimpleNamespace(replace=True, report=lambda level, message: reports.append((level, message)))
    assert ops.PROCEDURAL_LEGS_OT_detect_legs.execute(stand_in, bpy.context) == {"FINISHED"}
    ((level, message),) = reports
    if kind == "shark":
        assert level == {"WARNING"} and message.startswith("Check the Legs list: the rig's weight lies 35% ")
        assert "Found 2 legs (1 mirrored pairs): side_fin.L.001, side_fin.R.001" in message
    else:
        assert level == {"INFO"} and message.startswith("Found ")
    assert len(obj.procedural_legs.legs) == (4 if kind == "horse" else 2)


@pytest.mark.parametrize("name", ["hexapod_robot", "spider", "centipede"])
def test_sample_scenes_have_no_foot(name):
    bpy.ops.wm.open_mainfile(filepath=os.path.join(SAMPLES, f"{name}.blend"))
    obj = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    found = detect.detect(obj)
    assert found.legs and [leg.foot_bones for leg in found.legs] == [0] * len(found.legs)
    legs = _detect_operator(obj)
    assert [leg.foot_bones for leg in legs] == [0] * len(legs)


def test_insects_with_a_low_tarsus_have_no_foot_and_a_plantigrade_rig_has_one():
    bones, _ = creatures.insect_bones(pairs=3, bones_per_leg=4)
    assert {leg.foot_bones for leg in detect.find_legs([(b.name, b.parent, b.head, b.tail) for b in bones]).legs} \
        == {0}
    bones, _ = creatures.quadruped_bones()  # foot bones 6 cm high under a 54 cm hip, a toe on the ground
    found = detect.find_legs([(b.name, b.parent, b.head, b.tail) for b in bones])
    assert [(leg.foot_bones, leg.foot_line) for leg in found.legs][:1] == [(2, ("toe_front.L",))]


def test_add_leg_takes_the_foot_bone_count_and_refuses_a_bad_one():
    obj, legs = creatures.build_creature("QUADRUPED")
    leg = ops.add_leg(obj, "foot_front.L", 3, foot_bones=2)
    assert leg.foot_bones == 2
    assert detect.foot_split(obj, "foot_front.L", 3, 2) == (["upper_front.L", "lower_front.L"],
                                                            ["foot_front.L", "toe_front.L"])
    with pytest.raises(ops.RigError, match="0 to 3"):
        ops.add_leg(obj, "foot_hind.L", 3, foot_bones=4)
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.procedural_legs.add_leg(tip_bone="foot_hind.L", chain_length=3, foot_bones=1) == {"FINISHED"}
    assert [leg.foot_bones for leg in obj.procedural_legs.legs] == [2, 1]


# -- Rigify-generated rigs ----------------------------------------------------------------------

GENERATED = {  # hind legs first: Rigify's creatures face -Y (see above)
    "basic_quadruped": ["foot_ik.L", "foot_ik.R", "front_foot_ik.L", "front_foot_ik.R"],
    "human": ["foot_ik.L", "foot_ik.R"],
    "horse": ["hind_foot_ik.L", "hind_foot_ik.R", "forefoot_ik.L", "forefoot_ik.R"],
    "cat": ["foot_ik.L", "foot_ik.R", "hand_ik.L", "hand_ik.R"],
}


@pytest.mark.parametrize("kind", sorted(GENERATED))
def test_generated_rigify_rig_walks_on_its_deform_chains_with_its_ik_controls(rigify, kind):
    obj = generated(kind)
    legs = _detect_operator(obj)
    assert [leg.target_control for leg in legs] == GENERATED[kind]
    assert [leg.name for leg in legs] == GENERATED[kind]
    for leg in legs:
        chain, foot = detect.foot_split(obj, leg.tip_bone, leg.chain_length, leg.foot_bones)
        # Only deform bones: never ORG-/MCH- bones nor the controls; the chain from the hip down.
        assert all(n.startswith("DEF-") for n in chain + foot)
        assert chain[0].startswith(("DEF-thigh", "DEF-front_thigh", "DEF-upper_arm"))
        assert obj.data.bones[leg.target_control].parent is not None
        assert leg.pole_control in obj.data.bones and leg.pole_control.endswith("_ik_target" + leg.name[-2:])
    human_feet = {leg.name: detect.foot_split(obj, leg.tip_bone, leg.chain_length, leg.foot_bones)[1]
                  for leg in legs}
    if kind == "human":
        assert human_feet == {"foot_ik.L": ["DEF-foot.L", "DEF-toe.L"], "foot_ik.R": ["DEF-foot.R", "DEF-toe.R"]}
    if kind == "basic_quadruped":
        assert human_feet["foot_ik.L"] == ["DEF-toe.L"]
    if kind == "cat":  # the front paw's hand (its wrist low, a foot bone by rule 6) is bent by the rig's own IK
        assert human_feet == {"foot_ik.L": ["DEF-r_toe.L"], "foot_ik.R": ["DEF-r_toe.R"],
                              "hand_ik.L": ["DEF-f_toe.L"], "hand_ik.R": ["DEF-f_toe.R"]}
        by_geometry = detect.find_legs(detect.bones_of(obj), matrix=[list(r) for r in obj.matrix_world])
        assert by_geometry.legs[2].foot_bones == 3  # without the rig's IK chains: rule 6 alone


def _ik_rig():
    """A biped with IK on its shins aimed at ground-level foot controls, and an IK arm that hangs."""
    specs = [
        BoneSpec("root", (0, 0, 0), (0, 0.3, 0)),
        BoneSpec("pelvis", (0, 0, 1.0), (0, 0, 1.2), "root"),
        BoneSpec("chest", (0, 0, 1.2), (0, 0, 1.5), "pelvis", True),
        BoneSpec("arm.L", (0.2, 0, 1.45), (0.2, 0, 1.15), "chest"),
        BoneSpec("forearm.L", (0.2, 0, 1.15), (0.2, 0, 0.85), "arm.L", True),
        BoneSpec("hand_ctrl.L", (0.2, 0, 0.85), (0.2, 0.1, 0.85), "root"),
    ]
    for side, x in (("L", 0.1), ("R", -0.1)):
        specs += [
            BoneSpec(f"thigh.{side}", (x, 0, 1.0), (x, 0.02, 0.55), "pelvis"),
            BoneSpec(f"shin.{side}", (x, 0.02, 0.55), (x, 0, 0.1), f"thigh.{side}", True),
            BoneSpec(f"foot.{side}", (x, 0, 0.1), (x, -0.15, 0.0), f"shin.{side}", True),
            BoneSpec(f"foot_ctrl.{side}", (x, 0, 0.0), (x, -0.15, 0.0), "root"),
            BoneSpec(f"knee_ctrl.{side}", (x, -0.5, 0.55), (x, -0.6, 0.55), "root"),
        ]
    obj = creatures.build_armature("IKRig", specs)
    for owner, target, pole in (("shin.L", "foot_ctrl.L", "knee_ctrl.L"), ("shin.R", "foot_ctrl.R", "knee_ctrl.R"),
                                ("forearm.L", "hand_ctrl.L", "")):
        constraint = obj.pose.bones[owner].constraints.new("IK")
        constraint.target, constraint.subtarget, constraint.chain_count = obj, target, 2
        if pole:
            constraint.pole_target, constraint.pole_subtarget = obj, pole
    return obj


def test_plain_rig_gets_one_leg_per_ik_constraint_that_reaches_the_ground():
    obj = _ik_rig()
    assert sorted(detect.ik_chains_of(obj)) == [("forearm.L", 2, "hand_ctrl.L", ""),
                                               ("shin.L", 2, "foot_ctrl.L", "knee_ctrl.L"),
                                               ("shin.R", 2, "foot_ctrl.R", "knee_ctrl.R")]
    legs = _detect_operator(obj)
    assert [(leg.tip_bone, leg.chain_length, leg.target_control, leg.pole_control, leg.side) for leg in legs] == [
        ("shin.L", 2, "foot_ctrl.L", "knee_ctrl.L", "LEFT"), ("shin.R", 2, "foot_ctrl.R", "knee_ctrl.R", "RIGHT")]
    assert [leg.foot_bones for leg in legs] == [1, 1]
    assert detect.foot_split(obj, "shin.L", 2, 1) == (["thigh.L", "shin.L"], ["foot.L"])
    # Without the constraints the same rig is detected by geometry, as before.
    for name in ("shin.L", "shin.R", "forearm.L"):
        constraints = obj.pose.bones[name].constraints
        constraints.remove(constraints[0])
    assert {leg.tip_bone for leg in detect.detect(obj).legs} == {"foot.L", "foot.R"}
