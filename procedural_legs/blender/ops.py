"""Operators: ``bpy.ops.procedural_legs.*``. Each reports what it did, or why not, and supports undo."""

import bpy
from bpy.props import EnumProperty, IntProperty, StringProperty

from . import rig
from .rig import RigError


def _armature(context):
    obj = context.object
    return obj if obj is not None and obj.type == "ARMATURE" else None


class _ArmatureOperator:
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        if _armature(context) is None:
            cls.poll_message_set("Select an armature")
            return False
        return True


def leg_defaults(armature, chain):
    """Rest position, reach, step height and side for a new leg from its chain's rest pose."""
    tip = chain.joints[-1]
    leg_length = float(chain.lengths.sum())
    side = "LEFT" if tip[0] > 1e-4 else "RIGHT" if tip[0] < -1e-4 else "CENTER"
    return {
        "rest_position": tuple(tip),
        "reach": max(0.001, 0.35 * leg_length),
        "step_height": 0.25 * leg_length,
        "side": side,
    }


def add_leg(armature, tip_bone, chain_length):
    """Add a leg to ``armature``'s settings; returns it, or raises RigError with the reason."""
    settings = armature.procedural_legs
    chain = rig.read_chain(armature, tip_bone, chain_length)
    for leg in settings.legs:
        if leg.tip_bone == tip_bone:
            raise RigError(f"Leg '{leg.name}' already uses foot bone '{tip_bone}'")
        try:
            other = set(rig.chain_bone_names(armature, leg.tip_bone, leg.chain_length))
        except RigError:
            continue
        shared = other.intersection(chain.bones)
        if shared:
            raise RigError(f"Bone '{sorted(shared)[0]}' already belongs to leg '{leg.name}'")
    leg = settings.legs.add()
    leg.name = tip_bone
    leg.tip_bone = tip_bone
    leg.chain_length = chain_length
    for key, value in leg_defaults(armature, chain).items():
        setattr(leg, key, value)
    settings.active_leg_index = len(settings.legs) - 1
    return leg



def _chain_from_selection(context):
    """(tip bone, chain length) from the selected pose bones: the active bone is the foot tip."""
    active = context.active_pose_bone
    if active is None:
        raise RigError("Select the leg's bones in Pose Mode, the foot bone last (active)")
    selected = {pb.name for pb in (context.selected_pose_bones or ())}
    length, bone = 1, active.bone.parent
    while bone is not None and bone.name in selected:
        length += 1
        bone = bone.parent
    return active.name, length


class PROCEDURAL_LEGS_OT_add_leg(_ArmatureOperator, bpy.types.Operator):
    """Add a leg: the selected bones (the active one is the foot) or the given foot bone and chain length"""

    bl_idname = "procedural_legs.add_leg"
    bl_label = "Add Leg"

    tip_bone: StringProperty(name="Foot Bone", description="Last bone of the leg; empty: the active pose bone")
    chain_length: IntProperty(
        name="Chain Length", default=0, min=0, max=8,
        description="Bones in the leg counted up from the foot; 0: the selected bones (at least 2)",
    )

    def execute(self, context):
        armature = _armature(context)
        try:
            if self.tip_bone:
                tip, length = self.tip_bone, self.chain_length or 3
            else:
                tip, selected_length = _chain_from_selection(context)
                length = self.chain_length or max(2, selected_length)
            leg = add_leg(armature, tip, length)
        except RigError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        self.report({"INFO"}, f"Added leg '{leg.name}' ({leg.chain_length} bones)")
        return {"FINISHED"}


class PROCEDURAL_LEGS_OT_remove_leg(_ArmatureOperator, bpy.types.Operator):
    """Remove the active leg from the setup (the bones are not touched)"""

    bl_idname = "procedural_legs.remove_leg"
    bl_label = "Remove Leg"

    index: IntProperty(name="Index", default=-1, min=-1, description="Leg to remove; -1: the active leg")

    def execute(self, context):
        settings = _armature(context).procedural_legs
        index = settings.active_leg_index if self.index < 0 else self.index
        if not 0 <= index < len(settings.legs):
            self.report({"ERROR"}, "No leg to remove")
            return {"CANCELLED"}
        name = settings.legs[index].name
        settings.legs.remove(index)
        settings.active_leg_index = max(0, min(index, len(settings.legs) - 1))
        self.report({"INFO"}, f"Removed leg '{name}'")
        return {"FINISHED"}


class PROCEDURAL_LEGS_OT_move_leg(_ArmatureOperator, bpy.types.Operator):
    """Move the active leg up or down the list"""

    bl_idname = "procedural_legs.move_leg"
    bl_label = "Move Leg"

    direction: EnumProperty(items=(("UP", "Up", "Earlier in the list"), ("DOWN", "Down", "Later in the list")))

    def execute(self, context):
        settings = _armature(context).procedural_legs
        index = settings.active_leg_index
        target = index - 1 if self.direction == "UP" else index + 1
        if not (0 <= index < len(settings.legs) and 0 <= target < len(settings.legs)):
            self.report({"WARNING"}, "The leg is already at that end of the list")
            return {"CANCELLED"}
        settings.legs.move(index, target)
        settings.active_leg_index = target
        return {"FINISHED"}


class PROCEDURAL_LEGS_OT_reset(_ArmatureOperator, bpy.types.Operator):
    """Remove every leg and return all walk settings to their defaults"""

    bl_idname = "procedural_legs.reset"
    bl_label = "Reset Legs"

    def invoke(self, context, event):
        return context.window_manager.invoke_confirm(self, event)

    def execute(self, context):
        settings = _armature(context).procedural_legs
        count = len(settings.legs)
        settings.live_preview = False
        for key in list(settings.bl_rna.properties.keys()):
            if key not in {"rna_type", "name"}:
                settings.property_unset(key)
        settings.legs.clear()
        self.report({"INFO"}, f"Removed {count} legs and reset the settings")
        return {"FINISHED"}


CLASSES = (
    PROCEDURAL_LEGS_OT_add_leg,
    PROCEDURAL_LEGS_OT_remove_leg,
    PROCEDURAL_LEGS_OT_move_leg,
    PROCEDURAL_LEGS_OT_reset,
)
