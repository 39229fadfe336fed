"""Leg operators and rig helpers: errors reported (not raised), capture, copy, reset, save/reload, undo."""

import math
from types import SimpleNamespace

import bpy
import numpy as np
import pytest
from blender_process import run_blender

from procedural_legs.blender import creatures, ops, props, rig
from procedural_legs.blender.creatures import BoneSpec


def _activate(*objs):
    for obj in bpy.context.view_layer.objects:
        obj.select_set(False)
    for obj in objs:
        obj.select_set(True)
    bpy.context.view_layer.objects.active = objs[-1]


def _execute(operator_class, **properties):
    """Run an operator's execute() directly: its return value and its reports, as [(type, message)]."""
    reports = []
    stand_in = SimpleNamespace(report=lambda kind, message: reports.append(("".join(sorted(kind)), message)),
                               **properties)
    return operator_class.execute(stand_in, bpy.context), reports


@pytest.fixture
def hexapod():
    obj, legs = creatures.build_creature("HEXAPOD")
    _activate(obj)
    return obj, legs


# -- add_leg: every refusal is a CANCELLED with an ERROR report --------------------------------------

def _zero_length_rig():
    # 'b' starts where its (unconnected) parent 'a' starts: the first segment of a chain a-b has no length.
    return creatures.build_armature("Zero", [
        BoneSpec("a", (0, 0, 1), (0, 0, 0.5)), BoneSpec("b", (0, 0, 1), (0, 0.3, 0.0), "a")])


@pytest.mark.parametrize("case,tip,length,message", [
    ("missing", "nope.L", 3, "Bone 'nope.L' is not in armature"),
    ("too long", "leg1_3.L", 5, "longer than its hierarchy (4 bones)"),
    ("duplicate", "leg1_3.L", 3, "already uses foot bone 'leg1_3.L'"),
    ("shared", "leg1_2.L", 2, "Bone 'leg1_1.L' already belongs to leg"),
])
def test_add_leg_refusals_are_reported_not_raised(hexapod, case, tip, length, message):
    obj, _ = hexapod
    assert bpy.ops.procedural_legs.add_leg(tip_bone="leg1_3.L", chain_length=3) == {"FINISHED"}
    if case in ("missing", "too long"):
        obj.procedural_legs.legs.clear()
    before = len(obj.procedural_legs.legs)
    result, reports = _execute(ops.PROCEDURAL_LEGS_OT_add_leg, tip_bone=tip, chain_length=length, foot_bones=0)
    assert result == {"CANCELLED"}
    assert len(reports) == 1 and reports[0][0] == "ERROR" and message in reports[0][1]
    # Through bpy.ops, Blender turns the ERROR report into a RuntimeError for the Python caller.
    with pytest.raises(RuntimeError, match=message.replace("(", r"\(").replace(")", r"\)")):
        bpy.ops.procedural_legs.add_leg(tip_bone=tip, chain_length=length)
    assert len(obj.procedural_legs.legs) == before


def test_add_leg_refuses_a_zero_length_segment():
    _activate(_zero_length_rig())
    result, reports = _execute(ops.PROCEDURAL_LEGS_OT_add_leg, tip_bone="b", chain_length=2, foot_bones=0)
    assert result == {"CANCELLED"} and reports[0][0] == "ERROR" and "zero length" in reports[0][1]


def test_add_leg_from_selected_pose_bones(hexapod):
    obj, _ = hexapod
    bpy.ops.object.mode_set(mode="POSE")
    for pose_bone in obj.pose.bones:
        # Blender 5.0 keeps selection on the pose bone, 4.2 on the bone.
        holder = pose_bone if hasattr(pose_bone, "select") else pose_bone.bone
        holder.select = pose_bone.name in {"leg2_1.R", "leg2_2.R", "leg2_3.R"}
    obj.data.bones.active = obj.data.bones["leg2_3.R"]
    assert bpy.ops.procedural_legs.add_leg() == {"FINISHED"}
    leg = obj.procedural_legs.legs[0]
    assert (leg.tip_bone, leg.chain_length, leg.side) == ("leg2_3.R", 3, "RIGHT")
    assert np.allclose(leg.rest_position, obj.data.bones["leg2_3.R"].tail_local)


def test_add_leg_without_selection_is_an_error_report(hexapod):
    result, reports = _execute(ops.PROCEDURAL_LEGS_OT_add_leg, tip_bone="", chain_length=0, foot_bones=0)
    assert result == {"CANCELLED"} and "Select the leg's bones" in reports[0][1]


# -- remove, move, reset ----------------------------------------------------------------------------

def test_remove_and_move(hexapod):
    obj, _ = hexapod
    bpy.ops.procedural_legs.detect_legs()
    legs = obj.procedural_legs.legs
    names = [leg.name for leg in legs]
    obj.procedural_legs.active_leg_index = 1
    assert bpy.ops.procedural_legs.move_leg(direction="UP") == {"FINISHED"}
    assert [leg.name for leg in legs][:2] == [names[1], names[0]] and obj.procedural_legs.active_leg_index == 0
    assert bpy.ops.procedural_legs.move_leg(direction="UP") == {"CANCELLED"}  # already first: a warning
    assert bpy.ops.procedural_legs.remove_leg() == {"FINISHED"}
    assert [leg.name for leg in legs] == [names[0]] + names[2:]
    assert bpy.ops.procedural_legs.remove_leg(index=4) == {"FINISHED"}
    assert len(legs) == 4 and obj.procedural_legs.active_leg_index == 0
    legs.clear()
    with pytest.raises(RuntimeError, match="No leg to remove"):
        bpy.ops.procedural_legs.remove_leg()


def test_reset_clears_legs_and_settings_but_keeps_bake_bookkeeping(hexapod):
    obj, _ = hexapod
    settings = obj.procedural_legs
    bpy.ops.procedural_legs.detect_legs()
    settings.gait, settings.max_ray_distance, settings.body_bone = "WAVE", 12.0, "body"
    if hasattr(settings, "bake_nla_track"):
        settings.bake_nla_track = "Walk"
    assert bpy.ops.procedural_legs.reset() == {"FINISHED"}  # EXEC_DEFAULT: no confirmation popup
    assert len(settings.legs) == 0
    assert (settings.gait, settings.max_ray_distance, settings.body_bone) == ("ADAPTIVE", 5.0, "")
    if hasattr(settings, "bake_nla_track"):
        assert settings.bake_nla_track == "Walk"


# -- body bone, capture_rest ------------------------------------------------------------------------

def test_body_bone_name():
    hexapod, _ = creatures.build_creature("HEXAPOD")
    assert rig.body_bone_name(hexapod) is None  # no legs yet: the object
    ops.detect_legs(hexapod)
    assert rig.body_bone_name(hexapod) == "body"
    quadruped, _ = creatures.build_creature("QUADRUPED")
    ops.detect_legs(quadruped)
    assert rig.body_bone_name(quadruped) == "root"  # front legs hang from the chest, hind legs from the root
    quadruped.procedural_legs.body_bone = "chest"
    assert rig.body_bone_name(quadruped) == "chest"
    quadruped.procedural_legs.body_bone = "gone"
    assert rig.body_bone_name(quadruped) is None
    # A leg whose chain starts at a root bone: the object carries it.
    hexapod.procedural_legs.legs[0].chain_length = 4
    assert rig.body_bone_name(hexapod) is None


def test_body_bone_is_never_a_connected_bone():
    # Legs hanging from a hip bone connected to the spine (a Rigify spine): the hip bone ignores its location,
    # so the body is the spine's unconnected root, which can carry the legs up and down.
    specs = [BoneSpec("spine", (0, 0.3, 0.8), (0, 0.1, 0.8)),
             BoneSpec("hips", (0, 0.1, 0.8), (0, -0.1, 0.8), "spine", True)]
    for side, x in (("L", 0.1), ("R", -0.1)):
        specs += [BoneSpec(f"thigh.{side}", (x, 0, 0.8), (x, 0.02, 0.4), "hips"),
                  BoneSpec(f"shin.{side}", (x, 0.02, 0.4), (x, 0, 0.0), f"thigh.{side}", True)]
    obj = creatures.build_armature("Hips", specs)
    for side in "LR":
        ops.add_leg(obj, f"shin.{side}", 2)
    assert rig.body_bone_name(obj) == "spine"
    obj.procedural_legs.body_bone = "hips"  # the user's choice stays theirs
    assert rig.body_bone_name(obj) == "hips"


def test_capture_rest_from_the_current_pose_in_body_space(hexapod):
    obj, _ = hexapod
    settings = obj.procedural_legs
    bpy.ops.procedural_legs.detect_legs()
    original = [tuple(leg.rest_position) for leg in settings.legs]
    obj.pose.bones["leg1_1.L"].rotation_quaternion = (math.cos(0.2), 0.0, 0.0, math.sin(0.2))  # swing forward
    # The body moves too: rest positions are body space, so only the swung leg changes.
    obj.pose.bones["body"].location = (0.0, 0.05, 0.02)
    bpy.context.view_layer.update()
    assert bpy.ops.procedural_legs.capture_rest() == {"FINISHED"}
    captured = [tuple(leg.rest_position) for leg in settings.legs]
    assert np.allclose(captured[1:], original[1:], atol=1e-6)
    assert not np.allclose(captured[0], original[0], atol=1e-3)
    body = obj.pose.bones["body"]
    offset = np.array(body.matrix) @ np.linalg.inv(np.array(obj.data.bones["body"].matrix_local))
    world_tip = offset @ np.append(captured[0], 1.0)
    assert np.allclose(world_tip[:3], obj.pose.bones["leg1_3.L"].tail, atol=1e-6)


def test_capture_rest_reports_missing_bones(hexapod):
    obj, _ = hexapod
    bpy.ops.procedural_legs.detect_legs()
    obj.procedural_legs.legs[0].tip_bone = "renamed"
    result, reports = _execute(ops.PROCEDURAL_LEGS_OT_capture_rest, all_legs=True)
    assert result == {"FINISHED"} and reports[0][0] == "WARNING" and "renamed" in reports[0][1]
    obj.procedural_legs.active_leg_index = 0
    result, reports = _execute(ops.PROCEDURAL_LEGS_OT_capture_rest, all_legs=False)
    assert result == {"CANCELLED"} and reports[0][0] == "ERROR"


# -- copy_setup -------------------------------------------------------------------------------------

def test_copy_setup_to_selected_armatures_with_the_same_bones():
    source, _ = creatures.build_creature("HEXAPOD", "Source")
    twin, _ = creatures.build_creature("HEXAPOD", "Twin", leg_span=0.6)  # same names, longer legs
    spider, _ = creatures.build_creature("QUADRUPED", "Spider")  # other bone names
    _activate(source)
    bpy.ops.procedural_legs.detect_legs()
    source.procedural_legs.gait = "TRIPOD"
    source.procedural_legs.legs[2].reach = 0.123
    _activate(twin, spider, source)
    result, reports = _execute(ops.PROCEDURAL_LEGS_OT_copy_setup, rest_from_target=True)
    assert result == {"FINISHED"} and reports[0][0] == "WARNING" and "'Spider' has no bone" in reports[0][1]
    assert len(spider.procedural_legs.legs) == 0
    copied = twin.procedural_legs
    assert [leg.tip_bone for leg in copied.legs] == [leg.tip_bone for leg in source.procedural_legs.legs]
    assert copied.gait == "TRIPOD" and copied.legs[2].reach == pytest.approx(0.123)
    assert np.allclose(copied.legs[0].rest_position, twin.data.bones["leg1_3.L"].tail_local)
    _activate(spider, source)
    with pytest.raises(RuntimeError, match="Nothing copied"):
        bpy.ops.procedural_legs.copy_setup()


# -- settings survive save and reload, and undo -----------------------------------------------------

def _configure(obj):
    settings = obj.procedural_legs
    settings.gait, settings.duty_factor, settings.body_bone = "RIPPLE", 0.8, "body"
    settings.preview_velocity = (0.1, 0.7, 0.0)
    leg = settings.legs[3]
    leg.reach, leg.step_height, leg.limit_mode, leg.limit_max_angle = 0.21, 0.07, "HINGE", 1.2
    leg.rest_position = (0.5, 0.25, -0.01)


def test_settings_survive_save_and_reload(hexapod, tmp_path):
    obj, _ = hexapod
    bpy.ops.procedural_legs.detect_legs()
    _configure(obj)
    ground = bpy.data.collections.new("Ground")
    bpy.context.scene.collection.children.link(ground)
    obj.procedural_legs.environment = ground
    path = str(tmp_path / "legs.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=path)
    settings = bpy.data.objects["Hexapod"].procedural_legs
    assert len(settings.legs) == 6 and settings.gait == "RIPPLE" and settings.body_bone == "body"
    assert settings.duty_factor == pytest.approx(0.8) and tuple(settings.preview_velocity) == pytest.approx(
        (0.1, 0.7, 0.0))
    assert settings.environment.name == "Ground"
    leg = settings.legs[3]
    assert (leg.reach, leg.step_height, leg.limit_max_angle) == pytest.approx((0.21, 0.07, 1.2))
    assert leg.limit_mode == "HINGE" and tuple(leg.rest_position) == pytest.approx((0.5, 0.25, -0.01))
    assert [leg.group for leg in settings.legs] == [1, 1, 2, 2, 3, 3]


UNDO = """
from procedural_legs.blender import creatures
obj, _ = creatures.build_creature("HEXAPOD")
bpy.context.view_layer.objects.active = obj
obj.select_set(True)
legs = lambda: bpy.data.objects["Hexapod"].procedural_legs.legs  # undo replaces every bpy object
states = []
bpy.ops.ed.undo_push(message="start")
# bpy.ops.X(context, True, ...) pushes an undo step after the operator, as the UI does.
bpy.ops.procedural_legs.detect_legs("EXEC_DEFAULT", True)
states.append(len(legs()))
legs()[0].reach = 0.77  # a property edit in the UI pushes its own step
bpy.ops.ed.undo_push(message="reach")
bpy.ops.procedural_legs.remove_leg("EXEC_DEFAULT", True, index=5)
states.append(len(legs()))
bpy.ops.procedural_legs.reset("EXEC_DEFAULT", True)
states.append(len(legs()))
for _ in range(4):
    bpy.ops.ed.undo()
    states.append([len(legs()), round(legs()[0].reach, 4) if len(legs()) else None])
for _ in range(3):
    bpy.ops.ed.redo()
    states.append([len(legs()), round(legs()[0].reach, 4) if len(legs()) else None])
emit({"states": states, "default_reach": round(legs()[0].reach, 4)})
"""


def test_settings_survive_undo_and_redo():
    result = run_blender(UNDO)
    states = result["states"]
    assert states[:3] == [6, 5, 0]
    reach = states[3 + 2][1]  # the detected default, before the 0.77 edit
    assert states[3:7] == [[5, 0.77], [6, 0.77], [6, reach], [0, None]]
    assert states[7:] == [[6, reach], [6, 0.77], [5, 0.77]]
    assert reach != 0.77


# -- every setting documents its units, limits and purpose -------------------------------------------

UNITLESS_SUBTYPES = {"FACTOR", "ANGLE", "PERCENTAGE", "TIME", "TIME_ABSOLUTE", "DISTANCE", "VELOCITY",
                     "TRANSLATION"}


@pytest.mark.parametrize("group", [props.PROCEDURAL_LEGS_PG_leg, props.PROCEDURAL_LEGS_PG_settings])
def test_every_setting_has_a_tooltip_units_and_limits(group):
    for prop in group.bl_rna.properties:
        if prop.identifier == "rna_type" or prop.is_readonly:
            continue
        assert prop.description, f"{prop.identifier}: no tooltip"
        if prop.type == "FLOAT":
            assert prop.unit != "NONE" or prop.subtype in UNITLESS_SUBTYPES, f"{prop.identifier}: no unit"
            if not prop.is_array:
                assert prop.soft_max < 1e30 and prop.soft_min > -1e30, f"{prop.identifier}: no limits"
        if prop.type == "INT":
            assert prop.hard_min >= 0, prop.identifier
