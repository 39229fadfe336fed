"""Generated armatures: hexapods, spiders, quadrupeds, centipedes and plain rigs.

Used by the sample scenes, the demo, the tests and the benchmarks, so every rig feature the add-on must
handle (unconnected bones, roll, Euler rotation modes, parent chains, legs of 2 to 5 bones) can be made
on demand. Feet rest on z = 0 in the armature's space; +Y is forward, +X is the creature's left.
"""

import math
from dataclasses import dataclass

import bpy
import numpy as np


@dataclass(frozen=True)
class BoneSpec:
    name: str
    head: tuple
    tail: tuple
    parent: str = ""
    connected: bool = False
    roll: float = 0.0


@dataclass(frozen=True)
class LegSpec:
    """A generated leg: its bones root first (the last one is the foot tip) and where it attaches."""

    bones: tuple
    side: str


def _leg_bones(prefix, suffix, hip, outward, segments, parent, connected, roll):
    """Bones of one leg from ``hip``; ``segments`` are (outward, up) offsets in metres, the last ending on z=0."""
    bones, head, previous = [], np.array(hip, dtype=np.float64), parent
    for index, (out, up) in enumerate(segments):
        tail = head + outward * out + np.array([0.0, 0.0, up])
        if index == len(segments) - 1:
            tail[2] = 0.0  # the foot tip stands on the ground at rest
        name = f"{prefix}{index + 1}{suffix}"
        bones.append(BoneSpec(name, tuple(head), tuple(tail), previous, connected and index > 0, roll))
        head, previous = tail, name
    return bones


# How insect_bones names the bones of a leg: (prefix, suffix) from (name_prefix, pair, side, leg index).
SIDE_STYLES = {
    "DOT": lambda p, pair, side, i: (f"{p}{pair}_", f".{side}"),  # leg1_2.L
    "LOWER": lambda p, pair, side, i: (f"{p}{pair}_", f"_{side.lower()}"),  # leg1_2_l
    "WORD": lambda p, pair, side, i: (f"{'Left' if side == 'L' else 'Right'}{p.title()}{pair}_", ""),  # LeftLeg1_2
    "NONE": lambda p, pair, side, i: (f"{p}{i + 1}_", ""),  # leg3_2: numbered, no side in the name
}


def insect_bones(pairs=3, bones_per_leg=3, *, body_length=0.8, body_width=0.3, body_height=0.3,
                 leg_span=0.45, connected=True, roll=0.0, splay=0.5236, name_prefix="leg", side_style="DOT"):
    """Bones of an insect-like rig: one body bone, ``pairs`` mirrored legs of ``bones_per_leg`` bones.

    ``splay`` (radians) fans the legs forward at the front and back at the rear. ``side_style`` (a key
    of ``SIDE_STYLES``) chooses how bone names carry the side."""
    if not 2 <= bones_per_leg <= 5:
        raise ValueError("bones_per_leg must be 2 to 5")
    bones = [BoneSpec("body", (0.0, -body_length / 2, body_height), (0.0, body_length / 2, body_height))]
    # (outward, up) proportions for each segment count; the last segment reaches down to the ground.
    shapes = {
        2: [(0.55, 0.15), (0.45, -1.0)],
        3: [(0.2, 0.0), (0.45, 0.2), (0.35, -1.0)],
        4: [(0.15, 0.0), (0.4, 0.25), (0.3, -0.2), (0.15, -1.0)],
        5: [(0.1, 0.0), (0.1, 0.05), (0.4, 0.25), (0.25, -0.2), (0.15, -1.0)],
    }[bones_per_leg]
    segments = [(out * leg_span, up * leg_span if up > -1.0 else -1.0) for out, up in shapes]
    legs = []
    for pair in range(pairs):
        y = body_length / 2 - body_length * (pair + 0.5) / pairs
        angle = splay * (1.0 - 2.0 * (pair + 0.5) / pairs) if pairs > 1 else 0.0
        for side, sx in (("L", 1.0), ("R", -1.0)):
            outward = np.array([sx * math.cos(angle), math.sin(angle), 0.0])
            hip = (sx * body_width / 2, y, body_height)
            prefix, suffix = SIDE_STYLES[side_style](name_prefix, pair + 1, side, len(legs))
            leg = _leg_bones(prefix, suffix, hip, outward, segments, "body", connected, roll)
            bones += leg
            legs.append(LegSpec(tuple(b.name for b in leg), side))
    return bones, legs


def quadruped_bones(*, connected=False, roll=0.35):
    """A dog-like rig: spine chain, shoulders and hips, 3-bone legs with a toe under each foot, a tail
    and a neck/head that do not reach the ground. Unconnected bones and roll by default."""
    height = 0.6
    bones = [
        BoneSpec("root", (0.0, -0.45, height), (0.0, -0.2, height)),
        BoneSpec("spine", (0.0, -0.2, height + 0.02), (0.0, 0.2, height + 0.03), "root"),
        BoneSpec("chest", (0.0, 0.2, height + 0.03), (0.0, 0.45, height + 0.05), "spine", True),
        BoneSpec("neck", (0.0, 0.45, height + 0.08), (0.0, 0.6, height + 0.3), "chest"),
        BoneSpec("head", (0.0, 0.6, height + 0.3), (0.0, 0.85, height + 0.3), "neck", True),
        BoneSpec("tail1", (0.0, -0.47, height), (0.0, -0.7, height + 0.05), "root"),
        BoneSpec("tail2", (0.0, -0.7, height + 0.05), (0.0, -0.95, height + 0.02), "tail1", True),
    ]
    legs = []
    for end, y, parent in (("front", 0.38, "chest"), ("hind", -0.4, "root")):
        for side, sx in (("L", 1.0), ("R", -1.0)):
            x = sx * 0.14
            s = f"_{end}.{side}"
            joint = (x, y - 0.04, 0.3) if end == "front" else (x, y + 0.06, 0.32)
            leg = [
                BoneSpec(f"shoulder{s}" if end == "front" else f"hip{s}", (x * 0.5, y, height), (x, y, height - 0.05),
                         parent, False, roll),
                BoneSpec(f"upper{s}", (x, y, height - 0.06), joint, "", False, roll),
                BoneSpec(f"lower{s}", joint, (x, y, 0.06), "", connected, roll),
                BoneSpec(f"foot{s}", (x, y, 0.06), (x, y + 0.08, 0.0), "", connected, roll),
                BoneSpec(f"toe{s}", (x, y + 0.08, 0.0), (x, y + 0.12, 0.0), "", connected, roll),
            ]
            # Parent each bone to the previous one (the shoulder/hip to the spine).
            leg = [leg[0]] + [
                BoneSpec(b.name, b.head, b.tail, leg[i].name, b.connected, b.roll) for i, b in enumerate(leg[1:])
            ]
            bones += leg
            legs.append(LegSpec(tuple(b.name for b in leg[1:4]), side))
    return bones, legs


def build_armature(name, bones, *, collection=None, rotation_mode="QUATERNION", location=(0.0, 0.0, 0.0)):
    """Create an armature object from BoneSpecs; returns the object (left in Object Mode, active)."""
    data = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, data)
    (collection or bpy.context.scene.collection).objects.link(obj)
    obj.location = location
    view_layer = bpy.context.view_layer
    previous_active = view_layer.objects.active
    view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        for spec in bones:
            edit_bone = data.edit_bones.new(spec.name)
            edit_bone.head, edit_bone.tail, edit_bone.roll = spec.head, spec.tail, spec.roll
        for spec in bones:
            if spec.parent:
                edit_bone = data.edit_bones[spec.name]
                edit_bone.parent = data.edit_bones[spec.parent]
                edit_bone.use_connect = spec.connected
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
    for pose_bone in obj.pose.bones:
        pose_bone.rotation_mode = rotation_mode
    if previous_active is not None and previous_active.name in view_layer.objects:
        view_layer.objects.active = obj
    return obj


def build_creature(kind="HEXAPOD", name=None, *, collection=None, rotation_mode="QUATERNION", **options):
    """Build a creature armature; returns (object, [LegSpec]). ``kind``: HEXAPOD, SPIDER, CENTIPEDE,
    QUADRUPED or INSECT (pass ``pairs`` and ``bones_per_leg``); ``options`` go to the bone builder."""
    if kind == "HEXAPOD":
        bones, legs = insect_bones(pairs=3, bones_per_leg=3, **options)
    elif kind == "SPIDER":
        bones, legs = insect_bones(**{"pairs": 4, "bones_per_leg": 4, "body_length": 0.6, "leg_span": 0.6,
                                      **options})
    elif kind == "CENTIPEDE":
        pairs = options.pop("pairs", 20)
        bones, legs = insect_bones(**{"pairs": pairs, "bones_per_leg": 2, "body_length": 0.12 * pairs,
                                      "body_height": 0.12, "leg_span": 0.2, "splay": 0.0, **options})
    elif kind == "QUADRUPED":
        bones, legs = quadruped_bones(**options)
    elif kind == "INSECT":
        bones, legs = insect_bones(**options)
    else:
        raise ValueError(f"unknown creature kind {kind!r}")
    obj = build_armature(name or kind.title(), bones, collection=collection, rotation_mode=rotation_mode)
    return obj, legs
