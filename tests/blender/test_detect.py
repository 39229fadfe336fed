"""detect_legs: the right chains on generated armatures, by geometry; the pure function and the operator."""

import math

import bpy
import numpy as np
import pytest

from procedural_legs.blender import creatures, detect, problems
from procedural_legs.blender.creatures import BoneSpec


def _chains(detection):
    return sorted(leg.bones for leg in detection.legs)


def _expected(legs):
    return sorted(tuple(leg.bones) for leg in legs)


def _tuples(bones):
    return [(b.name, b.parent, b.head, b.tail) for b in bones]


# -- the pure function, on bone tuples (no armature) ------------------------------------------------

@pytest.mark.parametrize("pairs,bones_per_leg", [(3, 3), (4, 4), (2, 2), (3, 5), (10, 2)])
def test_pure_insects_find_every_leg_with_its_whole_chain(pairs, bones_per_leg):
    bones, legs = creatures.insect_bones(pairs=pairs, bones_per_leg=bones_per_leg)
    found = detect.find_legs(_tuples(bones))
    assert _chains(found) == _expected(legs)
    assert found.skipped == []
    # Pairs numbered front to back, left first; every leg with its mirror partner.
    assert [leg.group for leg in found.legs] == [g for g in range(1, pairs + 1) for _ in (0, 1)]
    assert [leg.side for leg in found.legs] == ["LEFT", "RIGHT"] * pairs
    assert found.legs[0].tip_bone == f"leg1_{bones_per_leg}.L"


def test_pure_balance_is_how_far_the_rigs_weight_stands_inside_its_feet():
    """Rule 9: an insect's and a quadruped's weight stand inside their feet; two fins hanging under the front of a
    long body that trails behind them leave its weight far outside the line between their tips."""
    bones, _ = creatures.insect_bones(pairs=3, bones_per_leg=3)
    assert not detect.find_legs(_tuples(bones)).off_balance
    bones, _ = creatures.quadruped_bones()
    found = detect.find_legs(_tuples(bones))
    assert 0.0 < found.balance and not found.off_balance
    fish = [("body", None, (0, 1.0, 0.5), (0, -2.0, 0.5))] + [
        (f"fin{i}.{side}", "body" if i == 1 else f"fin1.{side}", head, tail)
        for side, x in (("L", 1.0), ("R", -1.0))
        for i, head, tail in ((1, (0.2 * x, 0.8, 0.5), (0.4 * x, 0.8, 0.25)),
                              (2, (0.4 * x, 0.8, 0.25), (0.6 * x, 0.8, 0.0)))]
    found = detect.find_legs([(n, p, np.array(h, float), np.array(t, float)) for n, p, h, t in fish])
    assert [leg.tip_bone for leg in found.legs] == ["fin2.L", "fin2.R"]
    # the weight: the body's midpoint (y -0.5, length 3) against the fins' (y 0.8): 1.2 m behind the tips' line,
    # each fin 0.64 m long
    reach = 2 * float(np.hypot(0.2, 0.25))
    weight_y = (3.0 * -0.5 + 4 * float(np.hypot(0.2, 0.25)) * 0.8) / (3.0 + 4 * float(np.hypot(0.2, 0.25)))
    assert found.balance == pytest.approx(-(0.8 - weight_y) / reach)
    assert found.off_balance


def test_pure_quadruped_keeps_toes_with_the_foot_and_skips_tail_and_head():
    bones, legs = creatures.quadruped_bones()
    found = detect.find_legs(_tuples(bones))
    assert _chains(found) == _expected(legs)
    by_tip = {leg.tip_bone: leg for leg in found.legs}
    assert by_tip["foot_front.L"].below_foot == ("toe_front.L",)
    assert {s.bone for s in found.skipped} == {"head", "tail2"}
    assert [leg.group for leg in found.legs] == [1, 1, 2, 2]  # front pair first


@pytest.mark.parametrize("style", ["DOT", "LOWER", "WORD", "NONE"])
def test_pure_pairs_by_name_style_or_by_mirrored_position(style):
    bones, legs = creatures.insect_bones(pairs=3, side_style=style)
    found = detect.find_legs(_tuples(bones))
    assert _chains(found) == _expected(legs)
    expected_side = {tuple(spec.bones): spec.side for spec in legs}
    assert all(leg.side[0] == expected_side[leg.bones] for leg in found.legs)
    groups = {}
    for leg in found.legs:
        groups.setdefault(leg.group, []).append(leg.side)
    assert sorted(groups) == [1, 2, 3] and all(sorted(v) == ["LEFT", "RIGHT"] for v in groups.values())


def test_pure_tail_and_arms_are_skipped_by_geometry_whatever_their_names():
    bones, legs = creatures.insect_bones(pairs=2)
    # A "tail" named like a leg and "arms" named like legs: none of them comes down to the ground.
    bones += [
        BoneSpec("leg9_1.L", (0.0, -0.4, 0.3), (0.0, -0.6, 0.25), "body"),
        BoneSpec("leg9_2.L", (0.0, -0.6, 0.25), (0.0, -0.8, 0.1), "leg9_1.L", True),
        BoneSpec("arm.L", (0.1, 0.4, 0.3), (0.3, 0.5, 0.2), "body"),
        BoneSpec("forearm.L", (0.3, 0.5, 0.2), (0.35, 0.7, 0.12), "arm.L", True),
        BoneSpec("arm.R", (-0.1, 0.4, 0.3), (-0.3, 0.5, 0.2), "body"),
        BoneSpec("forearm.R", (-0.3, 0.5, 0.2), (-0.35, 0.7, 0.12), "arm.R", True),
    ]
    found = detect.find_legs(_tuples(bones))
    assert _chains(found) == _expected(legs)
    assert {s.bone for s in found.skipped} == {"leg9_2.L", "forearm.L", "forearm.R"}


def test_pure_paw_fingers_and_a_ground_root_bone():
    # A root bone lying on the ground (game rigs) carries the body; each foot has three toes fanning out.
    bones = [BoneSpec("root", (0, 0, 0), (0, 0.3, 0)), BoneSpec("pelvis", (0, 0, 0.5), (0, 0.2, 0.5), "root")]
    for side, sx in (("L", 1), ("R", -1)):
        bones += [
            BoneSpec(f"thigh.{side}", (sx * 0.1, 0, 0.5), (sx * 0.1, 0.02, 0.25), "pelvis"),
            BoneSpec(f"shin.{side}", (sx * 0.1, 0.02, 0.25), (sx * 0.1, 0, 0.03), f"thigh.{side}", True),
            BoneSpec(f"foot.{side}", (sx * 0.1, 0, 0.03), (sx * 0.1, 0.06, 0.0), f"shin.{side}", True),
        ]
        for i, dx in enumerate((-0.02, 0.0, 0.02)):
            bones.append(BoneSpec(f"toe{i}.{side}", (sx * 0.1 + dx, 0.06, 0.0), (sx * 0.1 + dx * 2, 0.1, 0.0),
                                  f"foot.{side}"))
    found = detect.find_legs(_tuples(bones))
    assert _chains(found) == [("thigh.L", "shin.L", "foot.L"), ("thigh.R", "shin.R", "foot.R")]
    assert found.legs[0].below_foot == ("toe0.L", "toe1.L", "toe2.L")
    assert found.legs[0].group == found.legs[1].group


def test_pure_unmirrored_odd_legs():
    # A three-legged robot, legs not mirrored: three groups; the one on the middle line is CENTER.
    bones = [BoneSpec("hub", (0, 0, 0.4), (0, 0, 0.5))]
    for i, angle in enumerate((0.0, 1.6, 4.0)):  # not mirror images of each other
        d = np.array([math.sin(angle), math.cos(angle), 0.0])
        hip, knee, tip = d * 0.1 + (0, 0, 0.4), d * 0.3 + (0, 0, 0.45), d * 0.45
        bones += [BoneSpec(f"upper{i}", tuple(hip), tuple(knee), "hub"),
                  BoneSpec(f"lower{i}", tuple(knee), tuple(tip), f"upper{i}", True)]
    found = detect.find_legs(_tuples(bones))
    assert _chains(found) == [(f"upper{i}", f"lower{i}") for i in range(3)]
    assert len({leg.group for leg in found.legs}) == 3
    assert found.legs[0].side == "CENTER"


def test_upright_frame_snaps_to_the_armature_axis_nearest_world_up():
    assert np.allclose(detect.upright_frame(None), np.eye(3))
    tilt = np.eye(4)
    tilt[:3, :3] = [[1, 0, 0], [0, math.cos(0.2), -math.sin(0.2)], [0, math.sin(0.2), math.cos(0.2)]]
    assert np.allclose(detect.upright_frame(tilt), np.eye(3))  # a rig on a slope keeps its own up
    fbx = np.eye(4)
    fbx[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]  # +90 degrees about X: armature +Y is world up
    frame = detect.upright_frame(fbx * 0.01 + np.diag([0, 0, 0, 0.99]))
    assert np.allclose(frame @ (0, 1, 0), (0, 0, 1)) and np.allclose(frame @ (0, 0, -1), (0, 1, 0))


@pytest.mark.parametrize("name,side,key", [
    ("leg1_3.L", "LEFT", "leg1_3.*"), ("foot_r", "RIGHT", "foot_*"), ("L_foot", "LEFT", "*_foot"),
    ("LeftFoot", "LEFT", "<side>Foot"), ("mixamorig:RightUpLeg", "RIGHT", "mixamorig:<side>UpLeg"),
    ("thigh.R.001", "RIGHT", "thigh.*.001"), ("leg3_2", None, "leg3_2"), ("Leg-l", "LEFT", "Leg-*"),
])
def test_name_side(name, side, key):
    assert detect.name_side(name) == (side, key)


# -- on armature objects ----------------------------------------------------------------------------

@pytest.mark.parametrize("kind,options", [
    ("HEXAPOD", {}), ("SPIDER", {}), ("QUADRUPED", {}), ("CENTIPEDE", {"pairs": 12}),
    ("HEXAPOD", {"connected": False, "roll": 0.7}), ("INSECT", {"pairs": 2, "bones_per_leg": 5}),
])
def test_detect_on_generated_armatures(kind, options):
    obj, legs = creatures.build_creature(kind, **options)
    assert _chains(detect.detect(obj)) == _expected(legs)


def test_detect_on_euler_rig_scaled_and_rotated_object():
    obj, legs = creatures.build_creature("SPIDER", rotation_mode="XYZ")
    obj.rotation_euler = (0.15, -0.1, 2.3)  # yawed and standing on a slope
    obj.scale = (2.5, 2.5, 2.5)
    obj.location = (3.0, -2.0, 1.0)
    bpy.context.view_layer.update()
    found = detect.detect(obj)
    assert _chains(found) == _expected(legs)
    assert [leg.side for leg in found.legs] == ["LEFT", "RIGHT"] * 4  # sides in the rig's own frame


def test_detect_on_a_y_up_rig_rotated_upright():
    # As an FBX import arrives: bones built with +Y up and -Z forward, object turned +90 degrees about X.
    bones, legs = creatures.quadruped_bones()
    turned = [BoneSpec(b.name, (b.head[0], b.head[2], -b.head[1]), (b.tail[0], b.tail[2], -b.tail[1]), b.parent,
                       b.connected, b.roll) for b in bones]
    obj = creatures.build_armature("FBX", turned)
    obj.rotation_euler = (math.pi / 2, 0.0, 0.0)
    obj.scale = (0.01, 0.01, 0.01)
    bpy.context.view_layer.update()
    found = detect.detect(obj)
    assert _chains(found) == _expected(legs)
    assert [leg.tip_bone for leg in found.legs] == ["foot_front.L", "foot_front.R", "foot_hind.L", "foot_hind.R"]


def _operator_detect(obj, **kw):
    bpy.context.view_layer.objects.active = obj
    return bpy.ops.procedural_legs.detect_legs(**kw)


def test_operator_adds_the_detected_legs_with_sides_and_pairs():
    obj, legs = creatures.build_creature("QUADRUPED", rotation_mode="XYZ")
    assert _operator_detect(obj) == {"FINISHED"}
    settings = obj.procedural_legs
    assert [leg.tip_bone for leg in settings.legs] == ["foot_front.L", "foot_front.R", "foot_hind.L", "foot_hind.R"]
    assert [leg.chain_length for leg in settings.legs] == [3, 3, 3, 3]
    assert [leg.side for leg in settings.legs] == ["LEFT", "RIGHT"] * 2
    assert [leg.group for leg in settings.legs] == [1, 1, 2, 2]
    assert not [p for p in problems.find_problems(obj) if p.leg_index is not None]
    # Replace (default) keeps one copy of each leg; without it nothing new is found.
    assert _operator_detect(obj) == {"FINISHED"} and len(settings.legs) == 4
    assert _operator_detect(obj, replace=False) == {"CANCELLED"} and len(settings.legs) == 4


def test_operator_on_a_rig_without_legs_cancels_and_keeps_the_setup():
    obj = creatures.build_armature("Snake", [BoneSpec("a", (0, 0, 0.1), (0, 1, 0.1)),
                                             BoneSpec("b", (0, 1, 0.1), (0, 2, 0.1), "a", True)])
    obj.procedural_legs.legs.add().tip_bone = "b"
    assert _operator_detect(obj) == {"CANCELLED"}
    assert len(obj.procedural_legs.legs) == 1


def test_operator_reports_what_it_found_and_skipped():
    from types import SimpleNamespace

    from procedural_legs.blender import ops

    obj, _ = creatures.build_creature("QUADRUPED")
    bpy.context.view_layer.objects.active = obj
    reports = []
    stand_in = SimpleNamespace(replace=True, report=lambda kind, message: reports.append((kind, message)))
    assert ops.PROCEDURAL_LEGS_OT_detect_legs.execute(stand_in, bpy.context) == {"FINISHED"}
    ((kind, message),) = reports
    assert kind == {"INFO"}
    assert message.startswith("Found 4 legs (2 mirrored pairs): foot_front.L, foot_front.R, foot_hind.L")
    assert "skipped: head (ends 0.9 m above the ground), tail2 (ends 0.62 m above the ground)" in message
