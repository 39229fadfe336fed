"""Solved joints back into the armature: bone rotations, the body offset, and an exact restore.

Legs: every chain bone gets the local rotation that puts the next joint (the next bone's head, or the
tip bone's tail) on the direction its solved joint lies in, as the smallest rotation from where the
bone points with no rotation of its own under its (already posed) parent: twist follows the rest
orientation carried by the parent. Bones are done root to tip, all legs of a rig level by level in one
numpy pass, so each head sits on the joint its parent's rotation brought it to and lengths never
change (only rotations are written). Values go into each bone's own ``rotation_mode`` (quaternion,
axis-angle or any Euler order); location and scale channels of leg bones are left to the user.

Body: the core's offset (world, ``final = offset @ animated``) goes on top of the user's own value of
the body bone's (or the object's) channels: their animation at this frame when animated, else their
static pose from the snapshot. Nothing replaces their animation and no keyframe is ever inserted.

Restore: before the first write, ``snapshots.Snapshot`` records every channel the preview will touch (by
bone name, never a bpy reference); its ``restore`` writes back the recorded values (rotation mode included)
and, for animated channels, the animation's value at the current frame. The rotation math is in
``pose_math``, the user's own channel values in ``user_channels``.

Assumed of leg bones (the Blender defaults): Inherit Rotation on, inherit scale Full, Local Location.
"""

import itertools
import math
from typing import NamedTuple

import numpy as np
from mathutils import Matrix, Quaternion, Vector

from .pose_math import (
    affine_inverse,
    decompose_bases,
    frame_rows,
    inverse,
    inverse3,
    matrix_quaternions,
    quat_axis_angle,
    quat_between,
    quat_matrix,
    solve3,
    to_matrix,
    to_numpy,
)
from .rig import RigError, active_constraints
from .user_channels import animated_channels, bone_path, frame_bases, owner_of, rotation_path, user_basis, user_channels

_SIZES = {"location": 3, "rotation_quaternion": 4, "rotation_axis_angle": 4, "rotation_euler": 3, "scale": 3}
# ``rotation_mode`` as ``foreach_get`` reads it: the DNA value of QUATERNION (ROT_MODE_QUAT).
_QUATERNION_MODE = 0
_UNIT_SCALE = (1.0, 1.0, 1.0)
_NO_LOCATION = (0.0, 0.0, 0.0)


# --------------------------------------------------------------------------------------------------
# Leg chains
# --------------------------------------------------------------------------------------------------


class ChainWriter:
    """Precomputed rest data of a rig's leg chains, to write solved joints as bone rotations.

    ``chains``: one tuple of bone names (root first) per leg, as in ``rig.chain_bone_names``. The joints
    of leg ``l`` are each bone's head then the tip bone's tail (``rig.read_chain``'s layout); for bones
    whose child starts away from their tail (unconnected), the bone is turned so that the child's head
    lands on the next joint. A bone that does not inherit its parent's rotation (Inherit Rotation off) starts
    from its rest orientation (scaled by its parent's pose scale) at the head its parent's pose carries, as
    Blender poses it.
    """

    def __init__(self, obj, chains, foot_bones=None):
        bones = obj.data.bones
        self.chains = tuple(tuple(c) for c in chains)
        # Per leg, its foot bones (the chain's last ``foot_bones[leg]``) and their rest orientations: they are
        # given their foot's turn (``foot_bone_orientations``) instead of being aimed at a joint.
        counts = [0] * len(self.chains) if foot_bones is None else [int(n) for n in foot_bones]
        self.feet = tuple(c[len(c) - n:] if n else () for c, n in zip(self.chains, counts, strict=True))
        self.foot_rest = {name: bones[name].matrix_local.to_3x3().normalized() for f in self.feet for name in f}
        self.bone_names = tuple(name for chain in self.chains for name in chain)
        index = {b.name: i for i, b in enumerate(obj.pose.bones)}
        self.levels = []  # per chain depth: dict of arrays over the legs that reach that depth
        depth = max((len(c) for c in self.chains), default=0)
        for k in range(depth):
            legs = [leg for leg, c in enumerate(self.chains) if len(c) > k]
            offsets, local_next, names = [], [], []
            for leg in legs:
                chain = self.chains[leg]
                bone = bones[chain[k]]
                rest = to_numpy(bone.matrix_local)
                parent = bone.parent
                offsets.append(inverse(to_numpy(parent.matrix_local)) @ rest if parent is not None else rest)
                if k + 1 < len(chain):
                    next_head = np.append(to_numpy(bones[chain[k + 1]].head_local), 1.0)
                else:
                    next_head = np.append(to_numpy(bone.tail_local), 1.0)
                local_next.append((inverse(rest) @ next_head)[:3])
                names.append(chain[k])
            self.levels.append({
                "legs": np.array(legs, dtype=np.int64),
                "offset": np.array(offsets),
                "next": np.array(local_next),
                "names": names,
                "pose_index": np.array([index[n] for n in names], dtype=np.int64),
                "connected": np.array([bones[n].use_connect for n in names]),
                # Inherit Rotation off: the rest orientation of each such bone (NaN for the others)
                "hinge": np.array([to_numpy(bones[n].matrix_local)[:3, :3] if not bones[n].use_inherit_rotation
                                   else np.full((3, 3), np.nan) for n in names]),
            })
        self.root_parents = tuple(bones[c[0]].parent.name if bones[c[0]].parent else None for c in self.chains)
        # The same rest data per leg as mathutils values, for the scalar path.
        self.scalar = []
        for chain in self.chains:
            rows = []
            for k, name in enumerate(chain):
                level = self.levels[k]
                i = int(np.flatnonzero(level["legs"] == self.chains.index(chain))[0])
                hinge = level["hinge"][i]
                rows.append((name, Matrix(level["offset"][i].tolist()), Vector(level["next"][i]),
                             bool(level["connected"][i]), None if np.isnan(hinge[0, 0]) else Matrix(hinge.tolist())))
            self.scalar.append(rows)
        self.bone_count = len(obj.pose.bones)
        self.pose_index = {name: index[name] for name in self.bone_names}
        self.bone_set = frozenset(self.bone_names)
        self._joints_needed = max((len(c) for c in self.chains), default=0) + 1  # one past the longest chain
        self._static_channels = None  # (snapshot, locations, scales) of ``user_channels`` without animation
        self._rows_memo = None  # (locations, scales, rows) of ``_scalar_rows``
        # The F-curve paths ``user_channels`` reads: with none of them animated, it gives what it gives unanimated.
        self._channel_paths = frozenset(bone_path(name, prop) for name in self.bone_names
                                        for prop in ("location", "scale"))
        # Indices in obj.pose.bones of the chain bones, in ``bone_names`` order (one foreach_set writes them).
        self.bone_indices = np.array([index[name] for name in self.bone_names], dtype=np.int64)
        self._quat_starts = tuple(4 * index[name] for name in self.bone_names)  # where each one's quaternion starts
        # ``write``'s arrays for every pose bone's rotation mode and quaternion (values: (B,4) over flat's memory).
        flat = np.empty(self.bone_count * 4, dtype=np.float32)
        self._buffers = (np.empty(self.bone_count, dtype=np.int32), flat.reshape(-1, 4), flat)

    def user_channels(self, obj, snapshot, frame, animated):
        """``user_channels`` of the chain bones. With none of their locations and scales animated (the body's keys
        are not theirs) they come from the snapshot's entries of the chain bones, which never change once
        recorded (only written channels are synced: the body's), so they are read once per snapshot."""
        if (animated and not self._channel_paths.isdisjoint(animated)) or self.bone_set & snapshot.written.keys():
            return user_channels(obj, snapshot, self.bone_names, frame, animated)
        if self._static_channels is None or self._static_channels[0] is not snapshot:
            self._static_channels = (snapshot, *user_channels(obj, snapshot, self.bone_names, frame, animated))
        return self._static_channels[1:]

    def rotations(self, joints_armature, root_parent_matrices, locations, scales, orientations=None, tips=True):
        """Same as ``rotations_batched`` with mathutils, one bone at a time: for the handful of bones of a
        rig, a few mathutils calls per bone cost far less than numpy's fixed cost per call.
        ``root_parent_matrices``: numpy matrices or mathutils Matrices.

        ``orientations``: {bone name: 3x3 Matrix} armature-space orientations to give those bones instead of
        aiming them at the next joint (foot alignment). ``tips`` False: the tip bones' pose matrices are left out
        of the matrices returned (no bone of the chain is posed under them; ``apply`` needs the rotations only)."""
        quats = {}
        matrices = {}
        joints_all = np.asarray(joints_armature, dtype=np.float64).tolist()  # Vector() of a list is cheap
        turned = orientations or ()
        for leg, rows in enumerate(self._scalar_rows(locations, scales)):
            parent = to_matrix(root_parent_matrices[leg])
            joints = joints_all[leg]
            last = len(rows) - 1
            for k, (name, offset, have, location, diagonal, hinge) in enumerate(rows):
                base = parent @ offset
                if location is not None:
                    base.translation = base @ location  # the head, moved in the parent's axes
                if hinge is not None:  # its rest orientation, its head where the parent's pose carries it
                    head = base.translation
                    base = (Matrix.Diagonal(parent.to_3x3().to_scale()) @ hinge).to_4x4()
                    base.translation = head
                if name in turned:
                    q = (base.to_3x3().normalized().inverted_safe() @ orientations[name]).to_quaternion()
                else:
                    want = base.inverted_safe() @ Vector(joints[k + 1])  # the joint in the bone's own space
                    q = have.rotation_difference(want)
                quats[name] = q[:]  # a tuple
                if k == last and not tips:
                    break
                local = q.to_matrix()
                if diagonal is not None:
                    local = local @ diagonal  # columns times the bone's own scale
                pose_matrix = base @ local.to_4x4()
                matrices[name] = pose_matrix
                parent = pose_matrix
        return quats, matrices

    def _scalar_rows(self, locations, scales):
        """``scalar``'s rows with the user's channels folded in, per bone (name, offset, the next joint in the
        bone's scaled space, the unconnected bone's moved head or None, the scale's diagonal matrix or None):
        made once while ``user_channels`` gives the same (static) dicts, which hold what they held (kept here, so
        they cannot be another's)."""
        memo = self._rows_memo
        if memo is not None and memo[0] is locations and memo[1] is scales:
            return memo[2]
        rows = []
        for chain_rows in self.scalar:
            out = []
            for name, offset, local_next, connected, hinge in chain_rows:
                scale = tuple(scales[name])
                unit = scale == _UNIT_SCALE  # the usual case: no scaling
                location = None if connected else tuple(locations[name])
                have = local_next if unit else Vector((local_next.x * scale[0], local_next.y * scale[1],
                                                       local_next.z * scale[2]))
                out.append((name, offset, have, None if location in (None, _NO_LOCATION) else Vector(location),
                            None if unit else Matrix.Diagonal(scale), hinge))
            rows.append(out)
        self._rows_memo = (locations, scales, rows)
        return rows

    def rotations_batched(self, joints_armature, root_parent_matrices, locations, scales, orientations=None):
        """``rotations`` for many poses at once, in numpy (the bake: every frame of a rig in one pass).

        ``joints_armature`` (..., L, J, 3) in armature space; ``root_parent_matrices`` (..., L, 4, 4) or
        (L, 4, 4): the posed armature-space matrix of each chain root's parent (identity for none);
        ``locations``/``scales``: {bone name: (..., 3) or (3,)} of the user's location and scale channels (leg
        bones keep them); ``orientations``: {bone name: (..., 3, 3)} armature-space orientations to give those
        bones instead of aiming them at the next joint (foot alignment; a NaN matrix: aim that pose as usual).
        Returns {bone: (..., 4)} local rotation quaternions (w >= 0) and {bone: (..., 4, 4)} pose matrices; the
        leading axes ``...`` are the joints' (none for one pose)."""
        joints = np.asarray(joints_armature, dtype=np.float64)
        lead = joints.shape[:-3]
        joints = joints.reshape(-1, *joints.shape[-3:])
        count, legs_count = len(joints), len(self.chains)
        parent = np.broadcast_to(np.asarray(root_parent_matrices, dtype=np.float64), (*lead, legs_count, 4, 4))
        parent = parent.reshape(count, legs_count, 4, 4).copy()

        def per_pose(values, names, shape):  # (count, bones, *shape), or (bones, *shape): the same for every pose
            rows = [np.asarray(values[n], dtype=np.float64) for n in names]
            if all(row.shape == shape for row in rows):
                return np.array(rows)
            return np.stack([np.broadcast_to(row, (*lead, *shape)).reshape(count, *shape) for row in rows], axis=1)

        quats = {}
        matrices = {}
        for k, level in enumerate(self.levels):
            legs = level["legs"]
            names = level["names"]
            every_leg = len(legs) == legs_count  # legs is then 0..L-1: no gather, no scatter
            loc = per_pose(locations, names, (3,))
            loc[..., level["connected"], :] = 0.0  # connected bones ignore their location
            scale = per_pose(scales, names, (3,))
            unit = bool((scale == 1.0).all())  # the usual case: no scaling (then the products by 1 are left out)
            base = (parent if every_leg else parent[:, legs]) @ level["offset"]  # the bone with basis = identity
            if loc.any():
                base[..., :3, 3] += (base[..., :3, :3] @ loc[..., None])[..., 0]
            hinged = ~np.isnan(level["hinge"][:, 0, 0])
            if hinged.any():  # Inherit Rotation off: the rest orientation times the parent's pose scale (the head
                # and its location stay in the parent's pose axes, as Blender's loc_mat)
                parents = (parent if every_leg else parent[:, legs])[:, hinged, :3, :3]
                base[:, hinged, :3, :3] = np.linalg.norm(parents, axis=-2)[..., :, None] * level["hinge"][hinged]
            rotation = base[..., :3, :3]
            # Both directions in the bone's own (unrotated) space.
            ahead = joints[:, :, k + 1] if every_leg else joints[:, legs, k + 1]  # the joint each bone aims at
            want = solve3(rotation.reshape(-1, 3, 3), (ahead - base[..., :3, 3]).reshape(-1, 3))
            have = np.broadcast_to(level["next"] if unit else level["next"] * scale, (count, len(legs), 3))
            q = quat_between(have.reshape(-1, 3), want).reshape(count, len(legs), 4)
            for i, name in enumerate(names):
                if orientations is not None and name in orientations:
                    target = np.broadcast_to(np.asarray(orientations[name], dtype=np.float64), (*lead, 3, 3))
                    target = target.reshape(count, 3, 3)
                    given = ~np.isnan(target[:, 0, 0])
                    if given.any():  # as rotations: (column-normalised rotation)^-1 @ orientation
                        own = rotation[given, i] / np.linalg.norm(rotation[given, i], axis=1, keepdims=True)
                        q[given, i] = matrix_quaternions(inverse3(own) @ target[given])
            pose = base  # turned in place (the product is made before it is written)
            pose[..., :3, :3] = rotation @ quat_matrix(q.reshape(-1, 4)).reshape(*q.shape[:2], 3, 3)
            if not unit:
                pose[..., :3, :3] *= scale[..., None, :]  # columns times the bone's own scale
            if every_leg:
                parent = pose  # (never written into: the next level's base is a new array)
            else:
                parent = parent.copy()  # it may be an earlier level's poses
                parent[:, legs] = pose
            for i, name in enumerate(names):
                quats[name] = q[:, i].reshape(*lead, 4)
                matrices[name] = pose[:, i].reshape(*lead, 4, 4)
        return quats, matrices

    def padded(self, joints):
        """``joints`` (..., L, J, 3) with the last joint repeated up to one past the longest chain: the foot
        bones of a chain have no joint to aim at (they are given orientations)."""
        joints = np.asarray(joints, dtype=np.float64)
        need = self._joints_needed
        if joints.shape[-2] >= need:
            return joints
        pad = np.repeat(joints[..., -1:, :], need - joints.shape[-2], axis=-2)
        return np.concatenate([joints, pad], axis=-2)

    def tip_tails(self, matrices):
        """(..., L, 3) armature-space tails of the tip bones (the feet) from the pose matrices
        ``rotations_batched`` gives."""
        tails = []
        for leg, chain in enumerate(self.chains):
            level = self.levels[len(chain) - 1]
            local = level["next"][int(np.flatnonzero(level["legs"] == leg)[0])]
            pose = matrices[chain[-1]]
            tails.append(pose[..., :3, :3] @ local + pose[..., :3, 3])
        return np.stack(tails, axis=-2)

    def write(self, obj, quats):
        """Write quaternions into each bone's own rotation mode; no keyframes. With every chain bone in
        ``quats`` (what ``rotations`` gives), the quaternion bones go in one ``foreach_set``."""
        bones = obj.pose.bones
        if len(bones) == self.bone_count and quats.keys() == self.bone_set:
            modes, values, flat = self._buffers  # every element is overwritten by foreach_get before use
            bones.foreach_get("rotation_mode", modes)
            modes = modes[self.bone_indices]
            bones.foreach_get("rotation_quaternion", flat)
            if not np.count_nonzero(modes):  # every chain bone in quaternion mode (the default)
                _check_quaternions(obj, quats)
                # The bones' values as Python floats, the chain's spliced in: for a rig's few dozen values a
                # list costs a third of numpy's conversions and fancy indexing (float32 values either way).
                listed = flat.tolist()
                for start, name in zip(self._quat_starts, self.bone_names, strict=True):
                    listed[start: start + 4] = quats[name]
                bones.foreach_set("rotation_quaternion", listed)
            else:
                _check_quaternions(obj, quats)
                quaternion = modes == _QUATERNION_MODE
                if quaternion.any():
                    values[self.bone_indices[quaternion]] = [quats[name] for name, is_quaternion
                                                             in zip(self.bone_names, quaternion, strict=True)
                                                             if is_quaternion]
                    bones.foreach_set("rotation_quaternion", flat)
                self._write_each(obj, {name: quats[name] for name, is_quaternion
                                       in zip(self.bone_names, quaternion, strict=True) if not is_quaternion})
        else:
            _check_quaternions(obj, quats)
            self._write_each(obj, quats)
        # foreach_set runs no update: tag the pose for evaluation, as Blender's own pose-bone updates do (an
        # untyped tag would also tag the transform and the rest, at twice the cost inside a frame handler).
        obj.update_tag(refresh={"DATA"})

    def _write_each(self, obj, quats):
        bones = obj.pose.bones
        quaternion_bones = []
        for name, q in quats.items():
            pose_bone = bones[name]
            mode = pose_bone.rotation_mode
            if mode == "QUATERNION":
                quaternion_bones.append((name, q))
            elif mode == "AXIS_ANGLE":
                pose_bone.rotation_axis_angle = tuple(quat_axis_angle(np.array([q], dtype=np.float64))[0])
            else:
                pose_bone.rotation_euler = Quaternion(q).to_euler(mode)
        if quaternion_bones:
            if len(quaternion_bones) * 4 > self.bone_count and len(bones) == self.bone_count:
                values = np.empty(self.bone_count * 4, dtype=np.float32)
                bones.foreach_get("rotation_quaternion", values)
                values = values.reshape(-1, 4)
                for name, q in quaternion_bones:
                    values[self.pose_index[name]] = q
                bones.foreach_set("rotation_quaternion", values.ravel())
            else:
                for name, q in quaternion_bones:
                    bones[name].rotation_quaternion = q


# --------------------------------------------------------------------------------------------------
# Many frames at once (the bake): ``pose_frames`` is ``apply`` over an array of frames, computing the
# channel values instead of writing them. Rotation conversions follow mathutils' own conventions, so the
# values are those the per-frame path writes through mathutils.
# --------------------------------------------------------------------------------------------------

class FramesPose(NamedTuple):
    """What ``apply`` would write on each of F frames, and where it puts the rig (``pose_frames``)."""

    body: dict | None  # {prop: (F,k)} location / rotation (the owner's mode) / scale of the body owner; None:
    # the body is left as the user has it
    quats: dict  # {chain bone: (F,4)} local rotation quaternions
    matrices: dict  # {chain bone: (F,4,4)} armature-space pose matrices
    object_world: np.ndarray  # (F,4,4) the armature object's world matrix once posed


def pose_frames(obj, evaluated, writer, snapshot, joints_world, body_world, body_bone, frames, *, body_frame,
                animated, foot_normals=None, owner_world=None, foot_rotations=None, spine=None):
    """``apply`` on every frame of ``frames`` at once, writing nothing: ``joints_world`` (F,L,J,3),
    ``body_world`` (F,4,4) or None, ``foot_normals`` (F,L,3) or None, ``foot_rotations`` (F,L,3,3) or None,
    as ``apply`` takes them per frame.
    ``snapshot`` must cover the chain bones. Parents are as evaluated now, so nothing above the body and the
    chain roots may move over the frames, except what ``owner_world`` (F,4,4) gives: the body owner's world
    with the user's channels on each frame (a body track), when the object itself is carried by something
    that moves. ``spine``: (``SpineWriter``, bends (F,G)) of a rig whose spine bends (their rotations come back in
    the quaternions too). Returns a ``FramesPose``."""
    frames = np.asarray(frames, dtype=np.float64)
    count = len(frames)
    user = user_body(obj, evaluated, snapshot, body_bone, frames, animated)

    def one_or_frames(m):  # a matrix the same on every frame stays one (4,4) matrix: inverted once, and so on
        m = np.asarray(m, dtype=np.float64)
        return m[0] if m.ndim == 3 and (m == m[:1]).all() else m

    world, base, basis, object_world = (one_or_frames(m) for m in (user.world, user.base, user.basis,
                                                                   user.object_world))
    if owner_world is not None:  # the parents that moved the owner: from its sampled world on each frame
        carried = np.asarray(owner_world, dtype=np.float64) @ affine_inverse(world)
        world, base, object_world = carried @ world, carried @ base, carried @ object_world
    overrides = {}
    body = None
    if body_world is not None:
        owner_frame = rigid_frames(world @ np.asarray(body_frame, dtype=np.float64))
        new_basis = body_basis(np.broadcast_to(basis, (count, 4, 4)), np.asarray(body_world, dtype=np.float64)
                               @ affine_inverse(owner_frame), base)
        mode = owner_of(obj, body_bone).rotation_mode
        location, rotation, scale = decompose_bases(new_basis, mode)
        body = {"location": location, rotation_path(mode): rotation, "scale": scale}
        if body_bone is None:
            object_world = base @ new_basis
        else:
            overrides[body_bone] = np.asarray(user.base_armature, dtype=np.float64) @ new_basis
    spine_quats = {}
    if spine is not None:
        spine_bases = spine[0].bases(obj, snapshot, spine[1], frames, animated)
        spine[0].override(obj, evaluated, spine_bases, overrides)
        spine_quats = {name: matrix_quaternions(b[:, :3, :3]) for name, b in spine_bases.items()}
    cache = {}
    parents = [np.asarray(posed_matrix(obj, evaluated, p, overrides, cache), dtype=np.float64)
               for p in writer.root_parents]
    parents = (np.array(parents) if all(p.ndim == 2 for p in parents) else
               np.stack([np.broadcast_to(p, (count, 4, 4)) for p in parents], axis=1))
    to_armature = affine_inverse(object_world)
    joints = writer.padded(joints_world)
    rotation = to_armature[..., :3, :3]
    if rotation.ndim == 2:
        joints_arm = joints @ rotation.T + to_armature[:3, 3]
    else:
        joints_arm = (joints.reshape(count, -1, 3) @ rotation.transpose(0, 2, 1)).reshape(joints.shape) + \
            to_armature[:, None, None, :3, 3]
    object_world = np.broadcast_to(object_world, (count, 4, 4))
    locations, scales = user_channels(obj, snapshot, writer.bone_names, frames, animated)

    def rows(values):  # (3,) when not animated, else (F,3) (``rotations_batched`` takes both)
        if all(not isinstance(v, np.ndarray) for v in values):
            return np.array(values, dtype=np.float64)
        return frame_rows(values, count)

    locations = {name: rows(v) for name, v in locations.items()}
    scales = {name: rows(v) for name, v in scales.items()}
    orientations = None
    if foot_normals is not None and body_world is not None:
        orientations = {chain[-1]: np.full((count, 3, 3), np.nan) for chain in writer.chains}
        for f in range(count):
            for name, matrix in foot_orientations(obj, writer, object_world[f], body_world[f],
                                                  foot_normals[f]).items():
                orientations[name][f] = matrix
    if foot_rotations is not None and any(writer.feet):
        orientations = dict(orientations or {})
        for name in writer.foot_rest:
            orientations[name] = np.full((count, 3, 3), np.nan)
        for f in range(count):
            for name, matrix in foot_bone_orientations(writer, object_world[f], foot_rotations[f]).items():
                orientations[name][f] = matrix
    quats, matrices = writer.rotations_batched(joints_arm, parents, locations, scales, orientations)
    return FramesPose(body, {**quats, **spine_quats}, matrices, object_world)


# --------------------------------------------------------------------------------------------------
# Spine
# --------------------------------------------------------------------------------------------------


class SpineWriter:
    """The spine bones a rig's leg groups bend (``RigSetup.spine_bones``, ``core.spine``): each bone of a group turns
    by the group's bend shared equally among them, about the body's across axis (``axis``, armature space) as the
    bone's rest sees it, on top of the user's own basis. ``gains``: per group, each bone's turn per radian of the
    group's bend (None: 1, the bones themselves bend; Controls output: a control that turns its group by half its own
    turn gets 2, ``spine_controls``)."""

    def __init__(self, obj, spine_bones, axis, gains=None):
        bones = obj.data.bones
        a = np.asarray(axis, dtype=np.float64)
        a = a / np.linalg.norm(a)
        self.names = tuple(name for names in spine_bones for name in names)
        self.groups = tuple(g for g, names in enumerate(spine_bones) for _ in names)
        gains = gains or tuple((1.0,) * len(names) for names in spine_bones)
        self.shares = tuple(gain / len(names) for names, row in zip(spine_bones, gains, strict=True)
                            for gain in row)
        self.axes = tuple(to_numpy(bones[name].matrix_local)[:3, :3].T @ a for name in self.names)
        self.offsets = tuple(rest_offset(obj, name) for name in self.names)
        self.parents = tuple(bones[name].parent.name for name in self.names)

    def bases(self, obj, snapshot, bend, frame, animated):
        """{bone: its new basis}, numpy (4,4) for one frame's ``bend`` (G,), (F,4,4) for frames' (F,G)."""
        bend = np.asarray(bend, dtype=np.float64)
        out = {}
        for name, group, share, axis in zip(self.names, self.groups, self.shares, self.axes, strict=True):
            half = 0.5 * share * np.atleast_1d(bend[..., group])
            turn = np.broadcast_to(np.eye(4), (len(half), 4, 4)).copy()
            turn[:, :3, :3] = quat_matrix(np.column_stack([np.cos(half), np.sin(half)[:, None] * axis]))
            basis = np.asarray(user_basis(obj, snapshot, name, frame, animated), dtype=np.float64) @ turn
            out[name] = basis if bend.ndim == 2 else basis[0]
        return out

    def override(self, obj, evaluated, bases, overrides):
        """Put the spine bones' armature-space pose matrices with ``bases`` into ``overrides`` (body side first, under
        the overrides already there: the body's): mathutils for one frame, numpy (F,4,4) stacks for frames."""
        for name, parent, offset in zip(self.names, self.parents, self.offsets, strict=True):
            above = posed_matrix(obj, evaluated, parent, overrides, {})
            basis = bases[name]
            if basis.ndim == 3:
                overrides[name] = np.asarray(above, dtype=np.float64) @ offset @ basis
            else:
                overrides[name] = to_matrix(above) @ to_matrix(offset) @ to_matrix(basis)

    def write(self, obj, snapshot, bases):
        """Write one frame's ``bases`` (location and rotation) into the spine bones, recorded for the restore."""
        bones = obj.pose.bones
        for name in self.names:
            snapshot.record(obj, name)
            snapshot.wrote(obj, name, _write_channels(bones[name], bases[name], scale=False))


# --------------------------------------------------------------------------------------------------
# Body
# --------------------------------------------------------------------------------------------------


def _write_channels(owner, basis, scale=True):
    """Write a 4x4 basis (mathutils or numpy) into an owner's location/rotation/scale in its own rotation mode
    (``scale`` False: location and rotation only, the owner's scale left as it is). Returns {prop: values} of the
    channels written as Blender now holds them (mathutils values are float32, as the channels are: no read-back
    needed)."""
    loc, rot, size = to_matrix(basis).decompose()
    owner.location = loc
    written = {"location": loc[:]}
    if scale:
        owner.scale = size
        written["scale"] = size[:]
    mode = owner.rotation_mode
    if mode == "QUATERNION":
        owner.rotation_quaternion = rot
        written["rotation_quaternion"] = rot[:]
    elif mode == "AXIS_ANGLE":  # not rot.to_axis_angle(): its float acos loses up to 1e-3 rad near angle 0
        owner.rotation_axis_angle = tuple(quat_axis_angle(np.array([rot], dtype=np.float64))[0])
        written["rotation_axis_angle"] = owner.rotation_axis_angle[:]
    else:
        euler = rot.to_euler(mode)
        owner.rotation_euler = euler
        written["rotation_euler"] = euler[:]
    return written


def body_basis(user_basis_matrix, offset_world, base_world):
    """New basis (mathutils) so that the owner's world matrix becomes ``offset_world @ (its world with the
    user's basis)``.

    ``base_world``: the owner's world matrix with an identity basis (for a bone: armature object @
    posed parent @ rest offset; for an object: parent @ parent inverse). Numpy (F,4,4) stacks give a stack."""
    if isinstance(user_basis_matrix, np.ndarray) and user_basis_matrix.ndim == 3:  # many frames (the bake)
        return affine_inverse(base_world) @ offset_world @ base_world @ user_basis_matrix
    user_basis_matrix, offset_world = to_matrix(user_basis_matrix), to_matrix(offset_world)
    if offset_world == _IDENTITY:
        return user_basis_matrix.copy()
    base_world = to_matrix(base_world)
    return base_world.inverted() @ offset_world @ base_world @ user_basis_matrix


# --------------------------------------------------------------------------------------------------
# Forward kinematics of the bones we do not write
# --------------------------------------------------------------------------------------------------

_IDENTITY = Matrix.Identity(4)


def rest_offset(obj, bone_name):
    """A bone's rest matrix relative to its parent's rest matrix (numpy)."""
    bone = obj.data.bones[bone_name]
    rest = to_numpy(bone.matrix_local)
    return inverse(to_numpy(bone.parent.matrix_local)) @ rest if bone.parent is not None else rest


def posed_matrix(obj, evaluated, bone_name, overrides, cache):
    """Armature-space pose matrix (mathutils) of ``bone_name``: ``overrides`` for bones we pose, else the
    evaluated pose when no ancestor is overridden, else forward kinematics from its parent with its own basis."""
    if bone_name is None:
        return _IDENTITY.copy()
    if bone_name in overrides:
        return overrides[bone_name]
    if bone_name in cache:
        return cache[bone_name]
    bone = obj.data.bones[bone_name]
    if not overrides or not any(p.name in overrides for p in bone.parent_recursive):
        result = evaluated.pose.bones[bone_name].matrix.copy()
    else:
        parent = posed_matrix(obj, evaluated, bone.parent.name, overrides, cache)
        result = parent @ to_matrix(rest_offset(obj, bone_name)) @ obj.pose.bones[bone_name].matrix_basis
    cache[bone_name] = result
    return result


# --------------------------------------------------------------------------------------------------
# One rig, one frame
# --------------------------------------------------------------------------------------------------


def object_base_world(evaluated):
    """World matrix (numpy) of an object with an identity basis (parent @ parent inverse), from its evaluation.
    Exactly the identity for an object with no parent and no constraint: world @ basis^-1 would carry the
    float32 rounding of the channels the preview wrote on the previous frame into this frame's walk."""
    if evaluated.parent is None and not active_constraints(evaluated):
        return np.eye(4)
    return to_numpy(evaluated.matrix_world) @ to_numpy(evaluated.matrix_basis.inverted())


class UserBody(NamedTuple):
    """The body owner (the object, or the body bone) as the user has it at one frame, without anything the
    preview added; numpy 4x4 matrices, world space unless said. Products are taken in float64 from Blender's
    float32 values: the walk starts from ``world``, and a walk can turn on the last bit of its input."""

    world: np.ndarray  # the owner with the user's own channels
    base: np.ndarray  # the owner with an identity basis
    basis: np.ndarray  # the user's basis of the owner
    object_world: np.ndarray  # the armature object with the user's own channels
    base_armature: np.ndarray | None  # body bone only: its armature-space matrix with an identity basis


def user_bodies(obj, evaluated, snapshot, body_bone, frames, animated):
    """The ``user_body`` of each integer frame of ``frames``, the very values it gives frame by frame, in one pass:
    (the ``UserBody`` of (F,4,4) stacks, one ``UserBody`` a frame of views into them). The bases are the per-frame
    ones (``frame_bases``), and numpy's product of stacks is the product of each pair of matrices."""
    stacked = user_body(obj, evaluated, snapshot, body_bone, np.asarray(frames), animated,
                        bases=frame_bases)
    columns = (list(m) if m is not None and m.ndim == 3 else itertools.repeat(m, len(frames)) for m in stacked)
    return stacked, list(itertools.starmap(UserBody, zip(*columns, strict=True)))


def user_body_matrices(user):
    """The ``UserBody`` ``user`` of one frame with mathutils Matrices (``apply`` takes either kind)."""
    return UserBody(*(None if m is None else to_matrix(m) for m in user))


class BodyCarrier(NamedTuple):
    """What ``user_body`` puts under the body owner's own basis (numpy 4x4, world space unless said): the object with
    the user's channels, and for a body bone its base. The same on every frame while the object's own channels are
    not animated and nothing is evaluated anew (one frame change): ``Walk`` then reuses one."""

    object_basis: np.ndarray  # the user's basis of the armature object
    object_base: np.ndarray  # the object with an identity basis
    object_world: np.ndarray  # the object with the user's own channels
    base_armature: np.ndarray | None  # body bone only: its armature-space matrix with an identity basis
    base: np.ndarray | None  # body bone only: its world matrix with an identity basis


def body_carrier(obj, evaluated, snapshot, body_bone, frame, animated, bases=user_basis):
    """The ``BodyCarrier`` of ``obj``'s body owner at ``frame`` (an array of frames: (F,4,4) stacks, the bases made
    by ``bases``: ``user_basis`` or ``frame_bases``)."""
    object_basis = bases(obj, snapshot, None, frame, animated)
    object_base = object_base_world(evaluated)
    if isinstance(frame, np.ndarray):
        object_base = np.array(object_base)
    object_world = object_base @ object_basis
    if body_bone is None:
        return BodyCarrier(object_basis, object_base, object_world, None, None)
    parent = obj.data.bones[body_bone].parent
    parent_pose = to_numpy(evaluated.pose.bones[parent.name].matrix) if parent is not None else np.eye(4)
    base_armature = parent_pose @ rest_offset(obj, body_bone)
    return BodyCarrier(object_basis, object_base, object_world, base_armature, object_world @ base_armature)


def user_body(obj, evaluated, snapshot, body_bone, frame, animated, carrier=None, bases=user_basis):
    """The ``UserBody`` of ``obj``'s body owner (the object for ``body_bone`` None, else that bone) at
    ``frame``: the user's own channels (``user_channel_values``), parents as evaluated now. ``carrier``: the
    ``body_carrier`` of this ``frame`` when the caller has it already. An array of frames: (F,4,4) stacks where
    the matrices change from frame to frame, their bases made by ``bases`` (``body_carrier``)."""
    if carrier is None:
        carrier = body_carrier(obj, evaluated, snapshot, body_bone, frame, animated, bases)
    object_world = carrier.object_world
    if body_bone is None:
        return UserBody(object_world, carrier.object_base, carrier.object_basis, object_world, None)
    basis = bases(obj, snapshot, body_bone, frame, animated)
    return UserBody(carrier.base @ basis, carrier.base, basis, object_world, carrier.base_armature)


def foot_orientations(obj, writer, object_world, body_world, normals_world):
    """{tip bone: armature-space 3x3 Matrix}: each tip bone keeps its rest orientation carried by the body,
    tilted by the smallest rotation from the body's up to the surface normal under its foot."""
    to_armature = to_matrix(object_world).inverted().to_3x3().normalized()
    body = to_armature @ to_matrix(body_world).to_3x3().normalized()
    up = body @ Vector((0.0, 0.0, 1.0))
    result = {}
    bones = obj.data.bones
    for chain, normal in zip(writer.chains, np.asarray(normals_world, dtype=np.float64), strict=True):
        n = to_armature @ Vector(normal)
        if n.length < 1e-9:
            continue
        tilt = up.rotation_difference(n.normalized()).to_matrix()
        result[chain[-1]] = tilt @ body @ bones[chain[-1]].matrix_local.to_3x3().normalized()
    return result


def foot_bone_orientations(writer, object_world, foot_rotations):
    """{foot bone: armature-space 3x3 Matrix}: each foot bone's rest orientation turned by its foot's world
    rotation from rest (``foot_rotations`` (L,3,3), ``walker.foot_rotations``); legs without foot bones
    get none."""
    to_armature = to_matrix(object_world).inverted().to_3x3().normalized()
    result = {}
    for names, rotation in zip(writer.feet, np.asarray(foot_rotations, dtype=np.float64), strict=True):
        if names:
            turn = to_armature @ Matrix(rotation.tolist())
            for name in names:
                result[name] = turn @ writer.foot_rest[name]
    return result


def apply(obj, depsgraph, writer, snapshot, joints_world, body_world, body_bone, frame, *, body_frame=None,
          animated=None, foot_normals=None, user=None, foot_rotations=None, controls=None, spine=None):
    """Pose ``obj`` for one frame. ``joints_world`` (L,J,3) solved joints; ``body_world`` the core's final
    body matrix (world, rigid) or None to leave the body as the user has it; ``body_frame`` maps the
    owner's frame to the core's body frame (``core body = owner world @ body_frame``); ``foot_normals``
    (L,3) world surface normals to align each tip bone to (``foot_orientations``), or None; ``user``: the
    body's ``user_body`` at ``frame`` when the caller has it already; ``foot_rotations`` (L,3,3) the world
    rotation of each leg's foot from rest (``walker.foot_rotations``), given to its foot bones, or None;
    ``controls``: a ``controls.ControlWriter`` (Controls output): the leg controls are posed instead of the leg
    bones (``_apply_controls``); ``spine``: (``SpineWriter``, the state's ``spine_bend``) of a rig whose spine bends,
    or None."""
    if animated is None:
        animated = animated_channels(obj)
        snapshot.sync(obj, animated)
    evaluated = obj.evaluated_get(depsgraph) if depsgraph is not None else obj
    if controls is None and not writer.bone_set <= snapshot.values.keys():
        for name in writer.bone_names:
            snapshot.record(obj, name)
    if user is None:
        user = user_body(obj, evaluated, snapshot, body_bone, frame, animated)
    object_world = to_matrix(user.object_world)
    overrides = {}
    new_basis = None
    if body_world is not None:
        snapshot.record(obj, body_bone)
        body_world = to_matrix(body_world)
        owner_frame = to_matrix(user.world) if body_frame is None else to_matrix(user.world) @ to_matrix(body_frame)
        try:
            to_owner = _rigid(owner_frame).inverted()
        except ValueError as error:  # a scale of 0 keyed on the body or a parent bone
            raise RigError(f"The body of '{obj.name}' has a zero scale at frame {frame:g}: nothing was written") \
                from error
        new_basis = body_basis(user.basis, body_world @ to_owner, user.base)
        check_writable(obj, new_basis, "body")
        if body_bone is None:
            object_world = to_matrix(user.base) @ new_basis
        else:
            overrides[body_bone] = to_matrix(user.base_armature) @ new_basis
    spine_bases = None
    if spine is not None:
        spine_bases = spine[0].bases(obj, snapshot, spine[1], frame, animated)
        check_writable(obj, [row for b in spine_bases.values() for row in b.tolist()], "spine pose")
        spine[0].override(obj, evaluated, spine_bases, overrides)
    if controls is not None:
        _apply_controls(obj, evaluated, controls, snapshot, joints_world, body_world, object_world,
                        to_matrix(user.world) if body_frame is None else to_matrix(user.world) @ to_matrix(body_frame),
                        overrides, foot_rotations)
        if new_basis is not None:
            snapshot.wrote(obj, body_bone, _write_channels(owner_of(obj, body_bone), new_basis))
        if spine_bases is not None:  # the spine's controls (``spine_controls``)
            spine[0].write(obj, snapshot, spine_bases)
        return None
    cache = {}
    parents = [posed_matrix(obj, evaluated, p, overrides, cache) for p in writer.root_parents]
    to_armature = np.array(object_world.inverted(), dtype=np.float64)
    joints = writer.padded(joints_world)
    joints_arm = joints @ to_armature[:3, :3].T + to_armature[:3, 3]
    locations, scales = writer.user_channels(obj, snapshot, frame, animated)
    orientations = None
    if foot_normals is not None and body_world is not None:
        orientations = foot_orientations(obj, writer, object_world, body_world, foot_normals)
    if foot_rotations is not None:
        orientations = {**(orientations or {}), **foot_bone_orientations(writer, object_world, foot_rotations)}
    quats, _ = writer.rotations(joints_arm, parents, locations, scales, orientations, tips=False)
    # The legs first: ``write`` checks their values before writing any, and the body's were checked above, so
    # a non-finite pose leaves the rig as it was (the legs were computed from ``overrides``, not the channels).
    writer.write(obj, quats)  # tags the object for update
    if new_basis is not None:
        snapshot.wrote(obj, body_bone, _write_channels(owner_of(obj, body_bone), new_basis))
    if spine_bases is not None:
        spine[0].write(obj, snapshot, spine_bases)
    return quats


def _apply_controls(obj, evaluated, controls, snapshot, joints_world, body_world, object_world, owner_frame,
                    overrides, foot_rotations):
    """Controls output of ``apply``: each control's basis (location and rotation; its scale is left to the user)
    that puts it where ``controls.matrices`` says, under its parent as posed now (``posed_matrix``: the body's
    new basis in ``overrides``). Every value is checked before any is written."""
    to_armature = to_numpy(object_world.inverted())
    joints = np.asarray(joints_world, dtype=np.float64) @ to_armature[:3, :3].T + to_armature[:3, 3]
    unscale = to_armature[:3, :3] / np.linalg.norm(to_armature[:3, :3], axis=1, keepdims=True)
    body = to_numpy(_rigid(to_matrix(body_world) if body_world is not None else owner_frame))[:3, :3]
    turns = np.array([unscale @ (foot_rotations[leg] if foot and foot_rotations is not None else body)
                      for leg, foot in enumerate(controls.feet)])
    cache = {}
    bases = {}
    for name, matrix in controls.matrices(joints, turns).items():
        base = posed_matrix(obj, evaluated, controls.parents[name], overrides, cache) @ to_matrix(
            rest_offset(obj, name))
        bases[name] = base.inverted_safe() @ to_matrix(matrix)
        check_writable(obj, bases[name], "control pose")
    bones = obj.pose.bones
    for name, basis in bases.items():
        snapshot.record(obj, name)
        snapshot.wrote(obj, name, _write_channels(bones[name], basis, scale=False))
    for leg, names in enumerate(controls.stretch_bones):  # no IK stretch while the walk drives it (``controls``)
        reach = float(np.linalg.norm(joints[leg, controls.ankle_index[leg]] - joints[leg, 0]))
        bent = reach <= controls.straight[leg]  # (the walk's legs are capped at SAFE_REACH of it: always)
        for name in names:
            snapshot.record(obj, name)
            value = 0.0 if bent else snapshot.values[name].get("ik_stretch", bones[name].ik_stretch)
            if bones[name].ik_stretch != value:
                bones[name].ik_stretch = value
    obj.update_tag(refresh={"DATA"})


def check_writable(obj, rows, what):
    """Raise RigError unless every number of ``rows`` (a mathutils Matrix, or sequences of unit quaternions) is
    finite: nothing the walk computes from bad input may reach the user's rig. Their float64 sum is finite exactly
    when each is (float32 values cannot overflow it), and summing costs a fraction of building an array."""
    if not math.isfinite(sum(itertools.chain.from_iterable(rows))):
        _not_writable(obj, what)


def _check_quaternions(obj, quats):
    check_writable(obj, quats.values(), "leg rotation")


def _not_writable(obj, what):
    raise RigError(f"The walk of '{obj.name}' gave a non-finite {what}: nothing was written (look for NaN, "
                   "infinite or huge settings, or a zero scale, in the Problems box)")


def _rigid(matrix):
    """``matrix`` (mathutils 4x4) with unit columns when they are not already (within float32 rounding): the
    core's body is rigid (``Walk.core_body``), so the offset onto the owner is taken against the owner's rigid
    frame, and the user's own scale of the body (keyed or not) stays theirs."""
    columns = [matrix.col[i].xyz.length for i in range(3)]
    if all(abs(length - 1.0) < 1e-5 for length in columns) or not all(length > 0.0 for length in columns):
        return matrix
    return Matrix(rigid_frames(np.array(matrix, dtype=np.float64)).tolist())


def rigid_frames(matrices):
    """``_rigid`` of a numpy (4,4) or (F,4,4): unit columns where they are not (within float32 rounding)."""
    m = np.array(matrices, dtype=np.float64)
    lengths = np.linalg.norm(m[..., :3, :3], axis=-2, keepdims=True)
    scaled = (np.abs(lengths - 1.0) >= 1e-5).any(axis=-1, keepdims=True) & (lengths > 0.0).all(axis=-1,
                                                                                             keepdims=True)
    m[..., :3, :3] = np.where(scaled, m[..., :3, :3] / np.where(lengths > 0.0, lengths, 1.0), m[..., :3, :3])
    return m

