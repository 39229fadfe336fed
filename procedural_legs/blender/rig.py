"""Reading leg chains from an armature (writing solved joints back as bone rotations is ``pose``).

Functions take an armature object and bone names, never hold bpy references between calls: undo and
file reload invalidate them.
"""

from dataclasses import dataclass

import numpy as np

# Bones shorter than this (in armature space) cannot carry a direction.
MIN_BONE_LENGTH = 1e-6
# Constraints that set a bone's rotation whatever its channels say (Copy Rotation and Copy Transforms when they
# replace it): the rotations Bone Rotations output writes into such a bone never show.
_OVERRIDING = frozenset({"IK", "COPY_ROTATION", "COPY_TRANSFORMS", "DAMPED_TRACK", "TRACK_TO", "LOCKED_TRACK"})


def active_constraints(owner):
    """The constraints of an object or pose bone that act (not muted, some influence)."""
    return [c for c in owner.constraints if not c.mute and c.influence > 0.0]


def overriding_constraint(armature, names):
    """``(bone, constraint)`` of the first acting constraint of ``armature`` that sets the rotation of one of the
    bones ``names`` (an IK constraint on one of them or on a bone below within its chain count, or one of
    ``_OVERRIDING`` on one of them replacing its rotation), or None."""
    names = set(names)
    for pose_bone in armature.pose.bones:
        for constraint in active_constraints(pose_bone):
            if constraint.type == "IK":
                covered, bone = [], pose_bone
                while bone is not None and (constraint.chain_count == 0 or len(covered) < constraint.chain_count):
                    covered.append(bone.name)
                    bone = bone.parent
                hit = next((n for n in covered if n in names), None)
                if hit is not None and (constraint.target is not None or constraint.pole_target is not None):
                    return hit, constraint
            elif (pose_bone.name in names and constraint.type in _OVERRIDING
                  and getattr(constraint, "mix_mode", "REPLACE") == "REPLACE"):
                return pose_bone.name, constraint
    return None


def world_scale(obj):
    """The armature object's world scale as one number: the cube root of its world matrix's |determinant|, to 6
    significant digits (the matrix is float32 and, on a rotating body, its determinant wobbles by ~1e-7 from frame
    to frame: what is built from it must not depend on the frame). The core walks in world units: the legs' rest
    space times this."""
    world = np.array(obj.matrix_world, dtype=np.float64)
    return float(f"{abs(np.linalg.det(world[:3, :3])) ** (1.0 / 3.0):.6g}") or 1.0


class RigError(ValueError):
    """A leg setup that cannot work; the message is shown to the user as is."""


@dataclass(frozen=True)
class Chain:
    """A leg chain in armature rest space: bones root to tip and the joints FABRIK moves."""

    bones: tuple  # bone names, root first
    joints: np.ndarray  # (len(bones) + 1, 3): each bone's head, then the tip bone's tail

    @property
    def lengths(self):
        return np.linalg.norm(np.diff(self.joints, axis=0), axis=1)


def chain_bone_names(armature, tip_bone, chain_length):
    """Bone names of the chain ending at ``tip_bone``, root first; raises RigError with the reason."""
    bones = armature.data.bones
    bone = bones.get(tip_bone) if tip_bone else None
    if bone is None:
        raise RigError(f"Bone '{tip_bone}' is not in armature '{armature.name}'" if tip_bone else "No foot bone set")
    names = []
    while bone is not None and len(names) < chain_length:
        names.append(bone.name)
        bone = bone.parent
    if len(names) < chain_length:
        raise RigError(
            f"Chain of {chain_length} bones from '{tip_bone}' is longer than its hierarchy ({len(names)} bones)"
        )
    return tuple(reversed(names))


def read_chain(armature, tip_bone, chain_length):
    """The leg chain ending at ``tip_bone`` in rest space, validated; raises RigError."""
    names = chain_bone_names(armature, tip_bone, chain_length)
    bones = armature.data.bones
    heads = [tuple(bones[name].head_local) for name in names]
    joints = np.array(heads + [tuple(bones[names[-1]].tail_local)], dtype=np.float64)
    lengths = np.linalg.norm(np.diff(joints, axis=0), axis=1)
    short = [names[i] for i in np.flatnonzero(lengths < MIN_BONE_LENGTH)]
    if short:
        raise RigError(f"Bone '{short[0]}' has zero length (or starts where its child starts)")
    return Chain(bones=names, joints=joints)


def common_ancestor(armature, bone_names):
    """Deepest bone that is an ancestor of (or equal to) every named bone; None when they share none."""
    bones = armature.data.bones
    paths = []
    for name in bone_names:
        bone, path = bones.get(name), []
        while bone is not None:
            path.append(bone.name)
            bone = bone.parent
        paths.append(path[::-1])
    if not paths:
        return None
    common = None
    for level in zip(*paths, strict=False):
        if len(set(level)) != 1:
            break
        common = level[0]
    return common


def leg_root_parent(armature, tip_bone, chain_length):
    """Name of the bone the leg's chain hangs from (None: the chain starts at a root bone)."""
    names = chain_bone_names(armature, tip_bone, chain_length)
    parent = armature.data.bones[names[0]].parent
    return parent.name if parent is not None else None


def body_setting(obj):
    """``(label, bone name)`` of the setting that names the body in the rig's output mode: the Body Control in
    Controls mode when set, else the Body Bone; the name is '' when neither is set."""
    settings = obj.procedural_legs
    if settings.output_mode == "CONTROLS" and settings.body_control:
        return "Body control", settings.body_control
    return "Body bone", settings.body_bone


def body_bone_name(obj):
    """The bone that carries the legs of armature ``obj``, or None for the object itself.

    In Controls output mode ``settings.body_control`` when set, else ``settings.body_bone`` when set (None when
    that bone does not exist: the problems box says so);
    otherwise the common ancestor of the bones the leg chains hang from, or None when a chain starts at a
    root bone or the chains share no ancestor. Legs whose bones are missing are left out. A connected
    ancestor (a Rigify spine's hips) ignores its location, so the body cannot be raised by it: then its
    nearest unconnected ancestor is the body."""
    settings = obj.procedural_legs
    bones = obj.data.bones
    named = body_setting(obj)[1]
    if named:
        return named if named in bones else None
    parents = []
    for leg in settings.legs:
        try:
            parent = leg_root_parent(obj, leg.tip_bone, leg.chain_length)
        except RigError:
            continue
        if parent is None:
            return None
        parents.append(parent)
    body = common_ancestor(obj, parents) if parents else None
    while body is not None and bones[body].use_connect and bones[body].parent is not None:
        body = bones[body].parent.name
    return body


def body_rest_matrix(obj):
    """4x4 armature-space rest matrix of the body (identity when the object is the body)."""
    name = body_bone_name(obj)
    if name is None:
        return np.eye(4)
    return np.array(obj.data.bones[name].matrix_local, dtype=np.float64)


def body_pose_matrix(obj):
    """4x4 armature-space matrix of the body in the current pose (identity when the object is the body)."""
    name = body_bone_name(obj)
    if name is None:
        return np.eye(4)
    return np.array(obj.pose.bones[name].matrix, dtype=np.float64)


def body_offset_matrix(obj):
    """Body pose relative to its rest: maps body-space points (``rest_position``) to armature space now."""
    return body_pose_matrix(obj) @ np.linalg.inv(body_rest_matrix(obj))


def tip_from_pose(obj, tip_bone):
    """Body-space position of ``tip_bone``'s tail in the current pose: what ``capture_rest`` stores.

    Body space is the armature's rest space carried by the body: a point here moves with the body bone
    (or the object) as it moves away from its rest pose."""
    pose_bone = obj.pose.bones.get(tip_bone)
    if pose_bone is None:
        raise RigError(f"Bone '{tip_bone}' is not in armature '{obj.name}'")
    tail = np.append(np.array(pose_bone.tail, dtype=np.float64), 1.0)
    return (np.linalg.inv(body_offset_matrix(obj)) @ tail)[:3]
