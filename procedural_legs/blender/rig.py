"""Reading leg chains from an armature (and, later, writing solved joints back as bone rotations).

Functions take an armature object and bone names, never hold bpy references between calls: undo and
file reload invalidate them.
"""

from dataclasses import dataclass

import numpy as np

# Bones shorter than this (in armature space) cannot carry a direction.
MIN_BONE_LENGTH = 1e-6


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
