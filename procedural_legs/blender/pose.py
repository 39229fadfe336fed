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

Restore: before the first write, ``Snapshot`` records every channel the preview will touch (by bone
name, never a bpy reference); ``Snapshot.restore`` writes back the recorded values (rotation mode
included) and, for animated channels, the animation's value at the current frame.

Assumed of leg bones (the Blender defaults): Inherit Rotation on, inherit scale Full, Local Location.
"""

import math

import numpy as np
from mathutils import Matrix, Quaternion, Vector

ROTATION_PATHS = ("rotation_quaternion", "rotation_axis_angle", "rotation_euler")
CHANNELS = ("location", *ROTATION_PATHS, "scale")
_SIZES = {"location": 3, "rotation_quaternion": 4, "rotation_axis_angle": 4, "rotation_euler": 3, "scale": 3}


# --------------------------------------------------------------------------------------------------
# Small numpy helpers
# --------------------------------------------------------------------------------------------------


def _np(matrix):
    return np.array(matrix, dtype=np.float64)


def inverse(matrix):
    """Inverse of one 4x4 numpy matrix (mathutils: numpy's linalg costs tens of microseconds per call)."""
    return np.array(Matrix(np.asarray(matrix, dtype=np.float64).tolist()).inverted(), dtype=np.float64)


def _cross(a, b):
    """Row-wise cross product of (N,3) arrays (np.cross costs several times more on small arrays)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _solve3(a, b):
    """Batched a^-1 b for (N,3,3) matrices and (N,3) vectors, by the adjugate (no LAPACK call)."""
    c0, c1, c2 = a[:, :, 0], a[:, :, 1], a[:, :, 2]
    r = np.empty((len(a), 3, 3))
    r[:, 0] = _cross(c1, c2)
    r[:, 1] = _cross(c2, c0)
    r[:, 2] = _cross(c0, c1)
    det = np.einsum("ij,ij->i", c0, r[:, 0])
    return np.einsum("nij,nj->ni", r, b) / det[:, None]


def _quat_between(a, b):
    """(N,4) unit quaternions (w, x, y, z): the smallest rotations taking directions a onto b (N,3)."""
    a = a / np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-300)
    b = b / np.maximum(np.linalg.norm(b, axis=1, keepdims=True), 1e-300)
    d = np.einsum("ij,ij->i", a, b)
    q = np.empty((len(a), 4))
    q[:, 0] = 1.0 + d
    q[:, 1:] = _cross(a, b)
    opposite = d < -1.0 + 1e-12
    if opposite.any():
        # Half a turn about any axis across a.
        ao = a[opposite]
        helper = np.where((np.abs(ao[:, 0]) < 0.9)[:, None], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
        axis = _cross(ao, helper)
        q[opposite] = np.column_stack([np.zeros(len(ao)), axis])
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _quat_matrix(q):
    """(N,3,3) rotation matrices of (N,4) unit quaternions."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    m = np.empty((len(q), 3, 3))
    m[:, 0, 0] = 1 - 2 * (y * y + z * z)
    m[:, 0, 1] = 2 * (x * y - z * w)
    m[:, 0, 2] = 2 * (x * z + y * w)
    m[:, 1, 0] = 2 * (x * y + z * w)
    m[:, 1, 1] = 1 - 2 * (x * x + z * z)
    m[:, 1, 2] = 2 * (y * z - x * w)
    m[:, 2, 0] = 2 * (x * z - y * w)
    m[:, 2, 1] = 2 * (y * z + x * w)
    m[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return m


def _quat_axis_angle(q):
    """(N,4) axis-angle values (angle, x, y, z) of (N,4) unit quaternions."""
    q = np.where(q[:, :1] < 0.0, -q, q)
    s = np.linalg.norm(q[:, 1:], axis=1)
    angle = 2.0 * np.arctan2(s, q[:, 0])
    axis = np.where((s > 1e-12)[:, None], q[:, 1:] / np.maximum(s, 1e-300)[:, None], [0.0, 1.0, 0.0])
    return np.column_stack([angle, axis])


def _channels_matrix(location, quaternion, scale):
    """4x4 numpy matrix T(location) R(quaternion) S(scale)."""
    return np.array(Matrix.LocRotScale(Vector(location), Quaternion(quaternion), Vector(scale)), dtype=np.float64)


def _rotation_quaternion_of(mode, values):
    """Quaternion (w, x, y, z) of a rotation given in ``mode`` with the values of that mode's channel."""
    if mode == "QUATERNION":
        q = Quaternion(values)
        return q.normalized() if q.magnitude > 0.0 else Quaternion()
    if mode == "AXIS_ANGLE":
        return Quaternion(values[1:], values[0])
    from mathutils import Euler

    return Euler(values, mode).to_quaternion()


def rotation_path(mode):
    return {"QUATERNION": "rotation_quaternion", "AXIS_ANGLE": "rotation_axis_angle"}.get(mode, "rotation_euler")


# --------------------------------------------------------------------------------------------------
# Animated channels
# --------------------------------------------------------------------------------------------------


def action_fcurves(obj):
    """F-curves of the action ``obj`` plays: legacy ``action.fcurves`` (4.2/4.3) or, on layered actions
    (4.4+), those of the assigned slot's channelbags."""
    anim = obj.animation_data
    action = anim.action if anim is not None else None
    if action is None:
        return []
    if "slots" in action.bl_rna.properties:
        slot = anim.action_slot
        if slot is None:
            return []
        result = []
        for layer in action.layers:
            for strip in layer.strips:
                if strip.type == "KEYFRAME":
                    bag = strip.channelbag(slot)
                    if bag is not None:
                        result.extend(bag.fcurves)
        return result
    return list(action.fcurves)


def animated_channels(obj):
    """{data_path: {index: fcurve}} of ``obj``'s assigned action (F-curves only; drivers are not read)."""
    result = {}
    for fcurve in action_fcurves(obj):
        if not fcurve.mute:
            result.setdefault(fcurve.data_path, {})[fcurve.array_index] = fcurve
    return result


def bone_path(bone_name, prop):
    return f'pose.bones["{bone_name}"].{prop}'


def _owner(obj, bone_name):
    return obj if bone_name is None else obj.pose.bones[bone_name]


def _full_path(bone_name, prop):
    return prop if bone_name is None else bone_path(bone_name, prop)


# --------------------------------------------------------------------------------------------------
# Snapshot and restore
# --------------------------------------------------------------------------------------------------


class Snapshot:
    """Every channel the preview touches on one rig, as the user had it, keyed by bone name (None: the
    object itself); restores them exactly."""

    def __init__(self):
        self.values = {}  # (bone or None) -> {"rotation_mode": str, prop: tuple}
        self.written = {}  # (bone or None) -> {prop: tuple} last written by the preview
        self.dirty = False  # changed since last saved on the object

    def covers(self, bone_name):
        return bone_name in self.values

    def sync(self, obj, animated):
        """Take over user edits made while the preview runs: a static channel whose value is no longer
        what the preview last wrote was changed by the user, and that is their value from now on."""
        bones = obj.pose.bones
        for bone_name, written in self.written.items():
            if bone_name is not None and bones.get(bone_name) is None:
                continue
            owner = _owner(obj, bone_name)
            entry = self.values[bone_name]
            for prop, value in written.items():
                if animated.get(_full_path(bone_name, prop)):
                    continue
                current = tuple(getattr(owner, prop))
                if current != value:
                    entry[prop] = current
                    written[prop] = current
                    self.dirty = True

    def wrote(self, obj, bone_name, props):
        owner = _owner(obj, bone_name)
        entry = self.written.setdefault(bone_name, {})
        for prop in props:
            entry[prop] = tuple(getattr(owner, prop))

    def to_json(self):
        import json

        return json.dumps([[name, entry] for name, entry in self.values.items()])

    @classmethod
    def from_json(cls, text):
        import json

        snapshot = cls()
        for name, entry in json.loads(text):
            snapshot.values[name] = {k: (tuple(v) if isinstance(v, list) else v) for k, v in entry.items()}
        return snapshot

    def record(self, obj, bone_name):
        if bone_name in self.values:
            return
        owner = _owner(obj, bone_name)
        entry = {"rotation_mode": owner.rotation_mode}
        for prop in CHANNELS:
            entry[prop] = tuple(getattr(owner, prop))
        self.values[bone_name] = entry
        self.dirty = True

    def base(self, obj, bone_name, prop, frame, animated):
        """The user's value of a channel at ``frame``: the animation's where animated, else the snapshot's."""
        values = list(self.values[bone_name][prop])
        curves = animated.get(_full_path(bone_name, prop))
        if curves:
            for index, fcurve in curves.items():
                if index < len(values):
                    values[index] = fcurve.evaluate(frame)
        return tuple(values)

    def restore(self, obj, frame=None):
        """Write every recorded channel back (animated ones from their F-curves at ``frame``)."""
        animated = animated_channels(obj) if frame is not None else {}
        bones = obj.pose.bones if obj.pose is not None else None
        for bone_name, entry in self.values.items():
            if bone_name is not None and (bones is None or bones.get(bone_name) is None):
                continue
            owner = _owner(obj, bone_name)
            owner.rotation_mode = entry["rotation_mode"]
            for prop in CHANNELS:
                values = self.base(obj, bone_name, prop, frame, animated) if frame is not None else entry[prop]
                setattr(owner, prop, values)
        obj.update_tag()


# --------------------------------------------------------------------------------------------------
# Leg chains
# --------------------------------------------------------------------------------------------------


class ChainWriter:
    """Precomputed rest data of a rig's leg chains, to write solved joints as bone rotations.

    ``chains``: one tuple of bone names (root first) per leg, as in ``rig.chain_bone_names``. The joints
    of leg ``l`` are each bone's head then the tip bone's tail (``rig.read_chain``'s layout); for bones
    whose child starts away from their tail (unconnected), the bone is turned so that the child's head
    lands on the next joint.
    """

    def __init__(self, obj, chains):
        bones = obj.data.bones
        self.chains = tuple(tuple(c) for c in chains)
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
                rest = _np(bone.matrix_local)
                parent = bone.parent
                offsets.append(inverse(_np(parent.matrix_local)) @ rest if parent is not None else rest)
                if k + 1 < len(chain):
                    next_head = np.append(_np(bones[chain[k + 1]].head_local), 1.0)
                else:
                    next_head = np.append(_np(bone.tail_local), 1.0)
                local_next.append((inverse(rest) @ next_head)[:3])
                names.append(chain[k])
            self.levels.append({
                "legs": np.array(legs, dtype=np.int64),
                "offset": np.array(offsets),
                "next": np.array(local_next),
                "names": names,
                "pose_index": np.array([index[n] for n in names], dtype=np.int64),
                "connected": np.array([bones[n].use_connect for n in names]),
            })
        self.root_parents = tuple(bones[c[0]].parent.name if bones[c[0]].parent else None for c in self.chains)
        # The same rest data per leg as mathutils values, for the scalar path.
        self.scalar = []
        for chain in self.chains:
            rows = []
            for k, name in enumerate(chain):
                level = self.levels[k]
                i = int(np.flatnonzero(level["legs"] == self.chains.index(chain))[0])
                rows.append((name, Matrix(level["offset"][i].tolist()), Vector(level["next"][i]),
                             bool(level["connected"][i])))
            self.scalar.append(rows)
        self.bone_count = len(obj.pose.bones)
        self.pose_index = {name: index[name] for name in self.bone_names}

    def rotations(self, joints_armature, root_parent_matrices, locations, scales, orientations=None):
        """Same as ``rotations_batched`` with mathutils, one bone at a time: for the handful of bones of a
        rig, a few mathutils calls per bone cost far less than numpy's fixed cost per call.

        ``orientations``: {bone name: 3x3 Matrix} armature-space orientations to give those bones instead of
        aiming them at the next joint (foot alignment)."""
        quats = {}
        matrices = {}
        for leg, rows in enumerate(self.scalar):
            parent = Matrix(np.asarray(root_parent_matrices[leg], dtype=np.float64).tolist())
            joints = joints_armature[leg]
            for k, (name, offset, local_next, connected) in enumerate(rows):
                base = parent @ offset
                scale = Vector(scales[name])
                rotation = base.to_3x3()
                if not connected:
                    base.translation = base.translation + rotation @ Vector(locations[name])
                head = base.translation
                if orientations is not None and name in orientations:
                    q = (rotation.normalized().inverted_safe() @ orientations[name]).to_quaternion()
                else:
                    want = rotation.inverted_safe() @ (Vector(joints[k + 1]) - head)
                    have = Vector((local_next.x * scale.x, local_next.y * scale.y, local_next.z * scale.z))
                    q = have.rotation_difference(want)
                local = q.to_matrix()
                local[0][0] *= scale.x
                local[1][0] *= scale.x
                local[2][0] *= scale.x
                local[0][1] *= scale.y
                local[1][1] *= scale.y
                local[2][1] *= scale.y
                local[0][2] *= scale.z
                local[1][2] *= scale.z
                local[2][2] *= scale.z
                pose_matrix = base @ local.to_4x4()
                quats[name] = tuple(q)
                matrices[name] = pose_matrix
                parent = pose_matrix
        return quats, matrices

    def rotations_batched(self, joints_armature, root_parent_matrices, locations, scales):
        """Local rotation quaternions (one per chain bone, in ``bone_names`` order) and each bone's pose
        matrix. ``joints_armature`` (L,J,3) in armature space; ``root_parent_matrices`` (L,4,4): the posed
        armature-space matrix of each chain root's parent (identity for none); ``locations``/``scales``:
        {bone name: (3,)} of the user's location and scale channels (leg bones keep them)."""
        L = len(self.chains)
        parent = np.array(root_parent_matrices, dtype=np.float64).reshape(L, 4, 4).copy()
        quats = {}
        matrices = {}
        for k, level in enumerate(self.levels):
            legs = level["legs"]
            names = level["names"]
            loc = np.array([locations[n] for n in names], dtype=np.float64)
            loc[level["connected"]] = 0.0  # connected bones ignore their location
            scale = np.array([scales[n] for n in names], dtype=np.float64)
            base = parent[legs] @ level["offset"]  # posed parent @ rest offset: the bone with basis = identity
            base[:, :3, 3] += np.einsum("nij,nj->ni", base[:, :3, :3], loc)
            head = base[:, :3, 3]
            target = joints_armature[legs, k + 1]
            # Both directions in the bone's own (unrotated) space.
            want = _solve3(base[:, :3, :3], target - head)
            have = level["next"] * scale
            q = _quat_between(have, want)
            pose = base.copy()
            pose[:, :3, :3] = base[:, :3, :3] @ _quat_matrix(q) * scale[:, None, :]
            parent[legs] = pose
            for i, name in enumerate(names):
                quats[name] = q[i]
                matrices[name] = pose[i]
        return quats, matrices

    def write(self, obj, quats):
        """Write quaternions into each bone's own rotation mode; no keyframes."""
        bones = obj.pose.bones
        quaternion_bones = []
        for name, q in quats.items():
            pose_bone = bones[name]
            mode = pose_bone.rotation_mode
            if mode == "QUATERNION":
                quaternion_bones.append((name, q))
            elif mode == "AXIS_ANGLE":
                pose_bone.rotation_axis_angle = tuple(_quat_axis_angle(np.array([q], dtype=np.float64))[0])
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
        obj.update_tag()


def user_channels(obj, snapshot, bone_names, frame, animated):
    """{bone: location}, {bone: scale} of the user's own values (animation at ``frame`` or the snapshot)."""
    locations, scales = {}, {}
    for name in bone_names:
        locations[name] = snapshot.base(obj, name, "location", frame, animated)
        scales[name] = snapshot.base(obj, name, "scale", frame, animated)
    return locations, scales


def user_rotation(obj, snapshot, bone_name, frame, animated):
    mode = snapshot.values[bone_name]["rotation_mode"]
    return _rotation_quaternion_of(mode, snapshot.base(obj, bone_name, rotation_path(mode), frame, animated))


def user_basis(obj, snapshot, bone_name, frame, animated):
    """4x4 numpy matrix of the user's own location/rotation/scale channels of a bone (or the object)."""
    q = user_rotation(obj, snapshot, bone_name, frame, animated)
    loc = snapshot.base(obj, bone_name, "location", frame, animated)
    scale = snapshot.base(obj, bone_name, "scale", frame, animated)
    return _channels_matrix(loc, tuple(q), scale)


# --------------------------------------------------------------------------------------------------
# Body
# --------------------------------------------------------------------------------------------------


def _write_channels(owner, basis):
    """Write a 4x4 numpy basis into an owner's location/rotation/scale in its own rotation mode."""
    loc, rot, scale = Matrix(basis.tolist()).decompose()
    owner.location = loc
    owner.scale = scale
    mode = owner.rotation_mode
    if mode == "QUATERNION":
        owner.rotation_quaternion = rot
    elif mode == "AXIS_ANGLE":
        axis, angle = rot.to_axis_angle()
        owner.rotation_axis_angle = (angle, *axis)
    else:
        owner.rotation_euler = rot.to_euler(mode)


def body_basis(user_basis_matrix, offset_world, base_world):
    """New basis so that the owner's world matrix becomes ``offset_world @ (its world with the user's basis)``.

    ``base_world``: the owner's world matrix with an identity basis (for a bone: armature object @
    posed parent @ rest offset; for an object: parent @ parent inverse)."""
    if np.array_equal(offset_world, np.eye(4)):
        return np.array(user_basis_matrix, dtype=np.float64)
    return inverse(base_world) @ offset_world @ base_world @ user_basis_matrix


def write_body(obj, bone_name, basis):
    owner = _owner(obj, bone_name)
    _write_channels(owner, basis)
    obj.update_tag()


# --------------------------------------------------------------------------------------------------
# Forward kinematics of the bones we do not write
# --------------------------------------------------------------------------------------------------


def rest_offset(obj, bone_name):
    bone = obj.data.bones[bone_name]
    rest = _np(bone.matrix_local)
    return inverse(_np(bone.parent.matrix_local)) @ rest if bone.parent is not None else rest


def posed_matrix(obj, evaluated, bone_name, overrides, cache):
    """Armature-space pose matrix of ``bone_name``: ``overrides`` for bones we pose, else the evaluated
    pose when no ancestor is overridden, else forward kinematics from its parent with its own basis."""
    if bone_name is None:
        return np.eye(4)
    if bone_name in overrides:
        return overrides[bone_name]
    if bone_name in cache:
        return cache[bone_name]
    bone = obj.data.bones[bone_name]
    ancestors = [p.name for p in bone.parent_recursive]
    if not any(a in overrides for a in ancestors):
        result = _np(evaluated.pose.bones[bone_name].matrix)
    else:
        parent = posed_matrix(obj, evaluated, bone.parent.name, overrides, cache)
        result = parent @ rest_offset(obj, bone_name) @ _np(obj.pose.bones[bone_name].matrix_basis)
    cache[bone_name] = result
    return result


def angle_between(a, b):
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    return math.atan2(np.linalg.norm(np.cross(a, b)), float(a @ b))


# --------------------------------------------------------------------------------------------------
# One rig, one frame
# --------------------------------------------------------------------------------------------------


def current_basis(obj, bone_name, frame, animated):
    """The user's basis of a channel owner we do not write: its values now, animated ones at ``frame``."""
    owner = _owner(obj, bone_name)
    values = {}
    for prop in ("location", rotation_path(owner.rotation_mode), "scale"):
        v = list(getattr(owner, prop))
        for index, fcurve in animated.get(_full_path(bone_name, prop), {}).items():
            if index < len(v):
                v[index] = fcurve.evaluate(frame)
        values[prop] = v
    q = _rotation_quaternion_of(owner.rotation_mode, values[rotation_path(owner.rotation_mode)])
    return _channels_matrix(values["location"], tuple(q), values["scale"])


def object_base_world(evaluated):
    """World matrix of an object with an identity basis (parent @ parent inverse), from its evaluation."""
    return _np(evaluated.matrix_world) @ inverse(_np(evaluated.matrix_basis))


def user_body_world(obj, evaluated, snapshot, body_bone, frame, animated):
    """(world matrix of the body owner with the user's own channels, base world, user basis, parent pose):
    for the object (body_bone None) or a bone, at ``frame``, without anything the preview added."""
    def basis_of(bone_name):
        if snapshot is not None and snapshot.covers(bone_name):
            return user_basis(obj, snapshot, bone_name, frame, animated)
        return current_basis(obj, bone_name, frame, animated)

    object_basis = basis_of(None)
    object_world = object_base_world(evaluated) @ object_basis
    if body_bone is None:
        return object_world, object_base_world(evaluated), object_basis, None
    parent = obj.data.bones[body_bone].parent
    parent_pose = posed_matrix(obj, evaluated, parent.name, {}, {}) if parent is not None else np.eye(4)
    base_arm = parent_pose @ rest_offset(obj, body_bone)
    basis = basis_of(body_bone)
    return object_world @ base_arm @ basis, object_world @ base_arm, basis, (object_world, base_arm)


def foot_orientations(obj, writer, object_world, body_world, normals_world):
    """{tip bone: armature-space 3x3 Matrix}: each tip bone keeps its rest orientation carried by the body,
    tilted by the smallest rotation from the body's up to the surface normal under its foot."""
    to_armature = Matrix(inverse(object_world).tolist()).to_3x3().normalized()
    body = to_armature @ Matrix(np.asarray(body_world, dtype=np.float64).tolist()).to_3x3().normalized()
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


def apply(obj, depsgraph, writer, snapshot, joints_world, body_world, body_bone, frame, *, body_frame=None,
          animated=None, foot_normals=None):
    """Pose ``obj`` for one frame. ``joints_world`` (L,J,3) solved joints; ``body_world`` the core's final
    body matrix (world, rigid) or None to leave the body as the user has it; ``body_frame`` maps the
    owner's frame to the core's body frame (``core body = owner world @ body_frame``); ``foot_normals``
    (L,3) world surface normals to align each tip bone to (``foot_orientations``), or None."""
    body_frame = np.eye(4) if body_frame is None else np.asarray(body_frame, dtype=np.float64)
    if animated is None:
        animated = animated_channels(obj)
        snapshot.sync(obj, animated)
    evaluated = obj.evaluated_get(depsgraph) if depsgraph is not None else obj
    for name in writer.bone_names:
        snapshot.record(obj, name)
    overrides = {}
    user_world, base_world, basis, bone_parts = user_body_world(obj, evaluated, snapshot, body_bone, frame, animated)
    object_world = user_world if bone_parts is None else bone_parts[0]
    if body_world is not None:
        snapshot.record(obj, body_bone)
        offset = np.asarray(body_world, dtype=np.float64) @ inverse(user_world @ body_frame)
        new_basis = body_basis(basis, offset, base_world)
        write_body(obj, body_bone, new_basis)
        snapshot.wrote(obj, body_bone, ("location", rotation_path(_owner(obj, body_bone).rotation_mode), "scale"))
        if body_bone is None:
            object_world = base_world @ new_basis
        else:
            overrides[body_bone] = bone_parts[1] @ new_basis
    cache = {}
    parents = np.array([posed_matrix(obj, evaluated, p, overrides, cache) for p in writer.root_parents])
    to_armature = inverse(object_world)
    joints = np.asarray(joints_world, dtype=np.float64)
    joints_arm = joints @ to_armature[:3, :3].T + to_armature[:3, 3]
    locations, scales = user_channels(obj, snapshot, writer.bone_names, frame, animated)
    orientations = None
    if foot_normals is not None and body_world is not None:
        orientations = foot_orientations(obj, writer, object_world, body_world, foot_normals)
    quats, _ = writer.rotations(joints_arm, parents, locations, scales, orientations)
    writer.write(obj, quats)
    return quats


def walk_channels(obj):
    """Every channel the preview writes on ``obj``, as (bone name, property) with "" for the object: each
    leg bone's rotation (in its rotation mode), and the body bone's (or the object's) location, rotation
    and scale. The bake keys exactly these."""
    from . import walk_setup

    setup = walk_setup.RigSetup.build(obj)
    body = setup.body_bone
    owner = obj if body is None else obj.pose.bones[body]
    channels = [(body or "", prop) for prop in ("location", rotation_path(owner.rotation_mode), "scale")]
    for chain in setup.chains:
        for name in chain:
            channels.append((name, rotation_path(obj.pose.bones[name].rotation_mode)))
    return channels
