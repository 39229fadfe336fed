"""Operators: ``bpy.ops.procedural_legs.*``. Each reports what it did, or why not, and supports undo."""

import math

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, IntProperty, StringProperty

from ..core import gait
from . import detect, presets, rig
from .rig import RigError


def _armature(context):
    obj = context.object
    return obj if obj is not None and obj.type == "ARMATURE" else None


class _ArmatureOperator:
    bl_options = {"REGISTER", "UNDO"}
    reads_bones = False  # Edit Mode keeps bone changes away from the armature until it is left

    @classmethod
    def poll(cls, context):
        obj = _armature(context)
        if obj is None:
            cls.poll_message_set("Select an armature")
            return False
        if cls.reads_bones and obj.mode == "EDIT":
            cls.poll_message_set("Leave Edit Mode first")
            return False
        return True


def leg_defaults(armature, chain, solved=None):
    """Rest position, reach, step height and side for a new leg from its chain's rest pose (the rest position in
    the armature's space, the lengths in world units, as the walk reads them: ``rig.world_scale``), and a pole for a
    leg that hangs down with its knee bent (``_rest_pole``; ``solved``: how many of the chain's bones the solver
    bends, the ones above its foot, default all)."""
    tip = chain.joints[-1]
    leg_length = float(chain.lengths.sum()) * rig.world_scale(armature)
    side = "LEFT" if tip[0] > 1e-4 else "RIGHT" if tip[0] < -1e-4 else "CENTER"
    defaults = {
        "rest_position": tuple(tip),
        "reach": max(0.001, 0.35 * leg_length),
        "step_height": 0.25 * leg_length,
        "side": side,
    }
    pole = _rest_pole(chain.joints[: (len(chain.bones) if solved is None else solved) + 1],
                      detect.rig_upright(armature)[2])
    if pole is not None:
        defaults.update(use_pole=True, pole_position=tuple(pole))
    return defaults


# A leg whose hip-to-ankle line is within this angle of straight down hangs (an animal's, a biped's, a game rig's):
# the solver's upward bias lifts its knee along the leg, which picks no side, so its knee bends toward a pole.
_HANGING = math.radians(45.0)
_BENT = 0.02  # a knee this far off the hip-to-ankle line at rest, per metre of leg, says which way it bends


def _rest_pole(joints, up):
    """Armature-space pole of a chain (hip to ankle) that hangs down (against the armature's ``up``, its Up Axis)
    with its interior joints bent to one side at rest: a leg's length off their mean on that side, so the knees bend
    as they do at rest (without it a nearly straight knee flips to bend backwards as the foot passes under the hip);
    None for any other chain."""
    joints = np.asarray(joints, dtype=np.float64)
    if len(joints) < 3:
        return None
    axis = joints[-1] - joints[0]
    span = float(np.linalg.norm(axis))
    length = float(np.linalg.norm(np.diff(joints, axis=0), axis=1).sum())
    if span < 1e-9 or -float(axis @ up) / span < math.cos(_HANGING):
        return None
    axis /= span
    offsets = joints[1:-1] - joints[0]
    offsets -= np.outer(offsets @ axis, axis)
    bend = offsets.mean(axis=0)
    if np.linalg.norm(bend) < _BENT * length:
        return None
    return joints[1:-1].mean(axis=0) + bend / np.linalg.norm(bend) * length


def add_leg(armature, tip_bone, chain_length, foot_bones=0):
    """Add a leg to ``armature``'s settings; returns it, or raises RigError with the reason.
    ``foot_bones``: how many of its last bones are its foot (``detect.foot_split``)."""
    settings = armature.procedural_legs
    if chain_length < detect.MIN_CHAIN:  # (the setting's minimum would take the bone above into the leg)
        raise RigError(f"A leg needs at least {detect.MIN_CHAIN} bones, not {chain_length}: one bone cannot bend to "
                       "put its foot on the ground")
    chain = rig.read_chain(armature, tip_bone, chain_length)
    if not 0 <= foot_bones <= 3:
        raise RigError(f"Foot bones must be 0 to 3, not {foot_bones}")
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
    if not settings.legs:  # the rig's first leg: it stands on the axis that is up where it stands now
        settings.up_axis = detect.nearest_up_axis(armature.matrix_world)
    leg = settings.legs.add()
    leg.name = tip_bone
    leg.tip_bone = tip_bone
    leg.chain_length = chain_length
    leg.foot_bones = foot_bones
    solved = len(detect.foot_split(armature, tip_bone, chain_length, foot_bones)[0]) if foot_bones else None
    for key, value in leg_defaults(armature, chain, solved).items():
        setattr(leg, key, value)
    settings.active_leg_index = len(settings.legs) - 1
    return leg


def _similar_step_durations(armature, legs):
    """The legs with feet (an animal's) step in the time of their size (``gait.similar_step_duration`` of their mean
    hip height over their rest footholds): a cat's steps are quicker than a horse's. Legs without feet (insects,
    spiders, robots) keep the default."""
    feet = [leg for leg in legs if leg.foot_bones]
    if not feet:
        return
    hips = [rig.read_chain(armature, leg.tip_bone, leg.chain_length).joints[0] for leg in feet]
    up = detect.rig_upright(armature)[2]
    height = gait.leg_length([tuple(leg.rest_position) for leg in feet], hips, up) * rig.world_scale(armature)
    duration = gait.similar_step_duration(height)
    for leg in feet:
        leg.step_duration = max(duration, 0.01)


def detect_legs(armature, replace=True):
    """Find the legs of ``armature`` (``detect.detect``) and add them; returns (detection, added names,
    [(DetectedLeg, reason)] refused). With ``replace`` the old legs go first, only when legs were found."""
    detection = detect.detect(armature)
    settings = armature.procedural_legs
    added, refused = [], []
    if not detection.legs:
        return detection, added, refused
    if replace:
        settings.legs.clear()
    for found in detection.legs:
        try:
            leg = add_leg(armature, found.tip_bone, found.chain_length, found.foot_bones)
        except RigError as error:
            refused.append((found, str(error)))
            continue
        leg.side = found.side
        leg.group = found.group
        leg.target_control = found.target_control
        leg.pole_control = found.pole_control
        if found.target_control:
            leg.name = found.target_control  # the name the animator knows the foot by
        added.append(leg.name)
    settings.active_leg_index = 0
    _similar_step_durations(armature, [leg for leg in settings.legs if leg.name in added])
    # Legs found by their IK controls (a Rigify-generated rig, plain IK constraints) walk through those controls:
    # the rig's constraints override any rotation written into the leg bones (Rigify's torso carries the body).
    if added and all(leg.target_control for leg in settings.legs):
        settings.output_mode = "CONTROLS"
        settings.body_control = detection.body_control
    return detection, added, refused


def capture_rest(armature, indices=None):
    """Set the rest position of the legs ``indices`` (all when None) to where their feet are in the
    current pose (in body space); returns (captured names, [(name, reason)] not captured)."""
    settings = armature.procedural_legs
    captured, failed = [], []
    for index, leg in enumerate(settings.legs):
        if indices is not None and index not in indices:
            continue
        try:
            rig.chain_bone_names(armature, leg.tip_bone, leg.chain_length)
            leg.rest_position = tuple(rig.tip_from_pose(armature, leg.tip_bone))
        except RigError as error:
            failed.append((leg.name, str(error)))
            continue
        captured.append(leg.name)
    return captured, failed


def copy_setup(source, target, rest_from_target=True):
    """Copy every leg setting of ``source`` to ``target``; raises RigError when ``target`` lacks a bone.

    ``rest_from_target``: rest positions come from the target's own rest pose (right for a rig of other
    proportions with the same bone names); otherwise they are copied."""
    data = presets.settings_to_dict(source.procedural_legs)
    missing = [name for name in presets.bone_names(source) if name not in target.data.bones]
    if missing:
        raise RigError(f"'{target.name}' has no bone '{missing[0]}'" + (
            f" (and {len(missing) - 1} more missing)" if len(missing) > 1 else ""))
    settings = target.procedural_legs
    settings.live_preview = False
    presets.apply_dict(settings, data)
    settings.environment = source.procedural_legs.environment
    if rest_from_target:
        for leg in settings.legs:
            chain = rig.read_chain(target, leg.tip_bone, leg.chain_length)
            leg.rest_position = tuple(chain.joints[-1])
    return len(settings.legs)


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
    reads_bones = True

    tip_bone: StringProperty(name="Foot Bone", description="Last bone of the leg; empty: the active pose bone")
    chain_length: IntProperty(
        name="Chain Length", default=0, min=0, max=8,
        description="Bones in the leg counted up from the foot; 0: the selected bones (at least 2)",
    )
    foot_bones: IntProperty(
        name="Foot Bones", default=0, min=0, max=3,
        description="How many of the leg's last bones form its foot below the ankle (see the leg's Foot Bones)",
    )

    def execute(self, context):
        armature = _armature(context)
        try:
            if self.tip_bone:
                tip, length = self.tip_bone, self.chain_length or 3
            else:
                tip, selected_length = _chain_from_selection(context)
                length = self.chain_length or max(2, selected_length)
            leg = add_leg(armature, tip, length, self.foot_bones)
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
        active = settings.active_leg_index
        if index < active:
            active -= 1
        settings.active_leg_index = max(0, min(active, len(settings.legs) - 1))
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
    """Remove every leg and return all walk settings to their defaults (a bake's bookkeeping is kept)"""

    bl_idname = "procedural_legs.reset"
    bl_label = "Reset Legs"

    def invoke(self, context, event):
        return context.window_manager.invoke_confirm(self, event)

    def execute(self, context):
        settings = _armature(context).procedural_legs
        count = len(settings.legs)
        settings.live_preview = False
        for key in list(settings.bl_rna.properties.keys()):
            if key not in {"rna_type", "name"} and not key.startswith(presets.BOOKKEEPING_PREFIXES):
                settings.property_unset(key)
        settings.legs.clear()
        self.report({"INFO"}, f"Removed {count} legs and reset the settings")
        return {"FINISHED"}


class PROCEDURAL_LEGS_OT_detect_legs(_ArmatureOperator, bpy.types.Operator):
    """Find the legs of the armature from its rest pose: chains that come down to the ground, paired by
    their mirrored names or positions; tails, heads and arms that stay above the ground are skipped"""

    bl_idname = "procedural_legs.detect_legs"
    bl_label = "Detect Legs"
    reads_bones = True

    replace: BoolProperty(
        name="Replace", default=True,
        description="Remove the current legs first (only when legs were found); otherwise only add new ones",
    )

    def execute(self, context):
        armature = _armature(context)
        detection, added, refused = detect_legs(armature, self.replace)
        skipped = ", ".join(f"{s.bone} ({s.reason})" for s in detection.skipped[:6])
        if len(detection.skipped) > 6:
            skipped += f" and {len(detection.skipped) - 6} more"
        if not detection.legs:
            self.report({"WARNING"}, "No bone chain comes down to the ground" + (
                f"; skipped: {skipped}" if skipped else ""))
            return {"CANCELLED"}
        if not added:
            self.report({"WARNING"}, f"Found {len(detection.legs)} legs, all already set up: "
                        + "; ".join(reason for _, reason in refused[:3]))
            return {"CANCELLED"}
        pairs = len({leg.group for leg in detection.legs if sum(
            other.group == leg.group for other in detection.legs) == 2})
        message = f"Found {len(added)} legs ({pairs} mirrored pairs): {', '.join(added)}"
        if refused:
            message += f"; not added: {', '.join(found.tip_bone for found, _ in refused)}"
        if skipped:
            message += f"; skipped: {skipped}"
        if detection.off_balance:
            self.report({"WARNING"}, f"Check the Legs list: the rig's weight lies {-detection.balance:.0%} of a leg's "
                        f"length outside its feet, so these chains may not be legs (fins?). {message}")
        else:
            self.report({"INFO"}, message)
        return {"FINISHED"}


class PROCEDURAL_LEGS_OT_capture_rest(_ArmatureOperator, bpy.types.Operator):
    """Use where the feet are in the current pose as their rest positions"""

    bl_idname = "procedural_legs.capture_rest"
    bl_label = "Capture Rest Positions"
    reads_bones = True

    all_legs: BoolProperty(name="All Legs", default=True, description="Every leg; off: only the active leg")

    def execute(self, context):
        armature = _armature(context)
        settings = armature.procedural_legs
        if not settings.legs:
            self.report({"ERROR"}, "No legs to capture: add or detect legs first")
            return {"CANCELLED"}
        context.view_layer.update()
        indices = None if self.all_legs else {settings.active_leg_index}
        captured, failed = capture_rest(armature, indices)
        if not captured:
            self.report({"ERROR"}, "; ".join(f"{name}: {reason}" for name, reason in failed) or "No leg captured")
            return {"CANCELLED"}
        if failed:
            self.report({"WARNING"}, f"Captured {len(captured)} legs; not: "
                        + "; ".join(f"{name}: {reason}" for name, reason in failed))
        else:
            self.report({"INFO"}, f"Captured the rest positions of {len(captured)} legs from the current pose")
        return {"FINISHED"}


class PROCEDURAL_LEGS_OT_copy_setup(_ArmatureOperator, bpy.types.Operator):
    """Copy the active armature's legs and walk settings to the other selected armatures with the same
    bone names"""

    bl_idname = "procedural_legs.copy_setup"
    bl_label = "Copy to Selected"
    reads_bones = True

    rest_from_target: BoolProperty(
        name="Rest From Target", default=True,
        description="Take each target's rest positions from its own rest pose instead of copying them",
    )

    def execute(self, context):
        source = _armature(context)
        if not source.procedural_legs.legs:
            self.report({"ERROR"}, f"'{source.name}' has no legs to copy")
            return {"CANCELLED"}
        targets = [o for o in context.selected_objects if o.type == "ARMATURE" and o != source]
        if not targets:
            self.report({"ERROR"}, "Select the armatures to copy to, and the one to copy from last (active)")
            return {"CANCELLED"}
        copied, refused = [], []
        for target in targets:
            if target.mode == "EDIT":
                refused.append(f"{target.name}: in Edit Mode")
                continue
            try:
                copy_setup(source, target, self.rest_from_target)
            except RigError as error:
                refused.append(str(error))
                continue
            copied.append(target.name)
        if not copied:
            self.report({"ERROR"}, "Nothing copied: " + "; ".join(refused))
            return {"CANCELLED"}
        message = f"Copied {len(source.procedural_legs.legs)} legs to {', '.join(copied)}"
        if refused:
            self.report({"WARNING"}, message + "; not to: " + "; ".join(refused))
        else:
            self.report({"INFO"}, message)
        return {"FINISHED"}


CLASSES = (
    PROCEDURAL_LEGS_OT_add_leg,
    PROCEDURAL_LEGS_OT_detect_legs,
    PROCEDURAL_LEGS_OT_capture_rest,
    PROCEDURAL_LEGS_OT_copy_setup,
    PROCEDURAL_LEGS_OT_remove_leg,
    PROCEDURAL_LEGS_OT_move_leg,
    PROCEDURAL_LEGS_OT_reset,
)
