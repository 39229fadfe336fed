"""One small layer over Blender's two Action APIs, so the bake writes the same keys everywhere.

* Legacy actions (Blender 4.2 / 4.3): F-curves live on the action itself,
  ``action.fcurves.new(path, index=, action_group=)``.
* Layered, slotted actions (4.4+, the only kind in 5.0, which removed ``Action.fcurves``): an action
  holds slots (one per animated ID), layers and strips; the F-curves of one slot live in that strip's
  channelbag: ``layer.strips[0].channelbag(slot, ensure=True).fcurves.new(path, index=, group_name=)``,
  and the ID must be told which slot it plays (``animation_data.action_slot``).

Callers get a ``Target`` (an action plus, on 4.4+, the slot of one ID) and never branch on the
version. Nothing here holds bpy references beyond the call that returns them.
"""

from dataclasses import dataclass

import bpy
import numpy as np

#: True on Blender 4.4+: actions are layered and slotted.
LAYERED = "slots" in bpy.types.Action.bl_rna.properties
# ActionChannelbagFCurves.new takes the group's name from 5.0 on
_NEW_TAKES_GROUP = LAYERED and "group_name" in bpy.types.ActionChannelbagFCurves.bl_rna.functions["new"].parameters

INTERPOLATION = {"CONSTANT": 0, "LINEAR": 1, "BEZIER": 2}
# The buffer type of a key's enum fields (interpolation, handle types, easing, keyframe type) in ``foreach_get`` and
# ``foreach_set``: Blender stores them as unsigned chars, and a buffer of that type is copied as one block; any other
# integer type goes key by key (12-15x slower on 4.2-5.3: 1.2-1.5 ms against 0.1 ms a write of 20k keys).
KEY_ENUM = np.uint8


def handle_type(name):
    """The integer ``foreach_set`` takes for a key's handle type ``name`` ("FREE", "ALIGNED", "AUTO_CLAMPED"...)."""
    return bpy.types.Keyframe.bl_rna.properties["handle_left_type"].enum_items[name].value


@dataclass
class Target:
    """Where keys go: an action and, for layered actions, the slot of the ID it animates (else None)."""

    action: object
    slot: object = None

    @property
    def slot_identifier(self):
        return self.slot.identifier if self.slot is not None else ""


def api_name():
    return "layered" if LAYERED else "legacy"


def new_action(name, id_type="OBJECT", id_name=None):
    """A new, empty action named ``name`` (Blender adds a suffix if the name is taken), ready for keys."""
    action = bpy.data.actions.new(name)
    slot = None
    if LAYERED:
        slot = action.slots.new(id_type=id_type, name=id_name or name)
        layer = action.layers.new("Layer")
        layer.strips.new(type="KEYFRAME")
    return Target(action, slot)


def _channelbag(target, ensure=False):
    if target.slot is None:
        return None
    for layer in target.action.layers:
        for strip in layer.strips:
            if strip.type != "KEYFRAME":
                continue
            bag = strip.channelbag(target.slot, ensure=ensure)
            if bag is not None:
                return bag
    return None


def new_fcurve(target, data_path, index=0, group=""):
    """A new F-curve in ``target`` for ``data_path[index]``, in the channel group ``group``."""
    if LAYERED:
        bag = _channelbag(target, ensure=True)
        if group and _NEW_TAKES_GROUP:
            return bag.fcurves.new(data_path, index=index, group_name=group)
        fcurve = bag.fcurves.new(data_path, index=index)
        if group:  # 4.4/4.5: no group_name argument yet; the channel bag's groups work the same
            fcurve.group = bag.groups.get(group) or bag.groups.new(group)
        return fcurve
    if group:
        return target.action.fcurves.new(data_path, index=index, action_group=group)
    return target.action.fcurves.new(data_path, index=index)


def fcurves(target):
    """The F-curves of ``target`` (for a layered action: those of its slot); an empty list if none."""
    if target is None or target.action is None:
        return []
    if LAYERED:
        bag = _channelbag(target)
        return list(bag.fcurves) if bag is not None else []
    return list(target.action.fcurves)


def assigned(obj):
    """The action (and slot) ``obj`` plays now, as a Target, or None."""
    anim = obj.animation_data
    if anim is None or anim.action is None:
        return None
    slot = anim.action_slot if LAYERED else None
    return Target(anim.action, slot)


def find_slot(action, identifier):
    """The slot of ``action`` with this identifier (e.g. ``'OBRig'``), or None (always None on 4.2/4.3)."""
    if not LAYERED or action is None or not identifier:
        return None
    for slot in action.slots:
        if slot.identifier == identifier:
            return slot
    return None


def assign(obj, target):
    """Make ``obj`` play ``target`` (None: no action). On 4.4+ the slot is assigned too."""
    if target is None or target.action is None:
        if obj.animation_data is not None:
            obj.animation_data.action = None
        return
    anim = obj.animation_data or obj.animation_data_create()
    anim.action = target.action
    if LAYERED:
        slot = target.slot
        if slot is None:
            # An action made elsewhere: Blender may have picked a suitable slot on assignment.
            slot = anim.action_slot or (target.action.slots[0] if len(target.action.slots) else None)
        if slot is not None and anim.action_slot != slot:
            anim.action_slot = slot


def push_to_nla(obj, target, track_name, start):
    """Put ``target`` on a new NLA track of ``obj`` as one strip starting at ``start``; returns the track."""
    anim = obj.animation_data or obj.animation_data_create()
    track = anim.nla_tracks.new()
    track.name = track_name
    strip = track.strips.new(target.action.name, int(start), target.action)
    if LAYERED and target.slot is not None and strip.action_slot != target.slot:
        strip.action_slot = target.slot
    return track


def remove_action(target):
    """Delete an action this module created (used to undo a bake that failed half-way)."""
    if target is None or target.action is None:
        return
    try:
        action = target.action
        if action.name in bpy.data.actions and bpy.data.actions[action.name] == action:
            bpy.data.actions.remove(action)
    except ReferenceError:  # already removed
        pass
    target.action = target.slot = None
