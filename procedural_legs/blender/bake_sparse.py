"""The sparse key mode of the bake: every channel fitted by ``core.keyfit`` (Bezier keys at a step's lift,
apex and landing, two keys per hold) and written into its F-curves with the fitted handles (FREE, or
ALIGNED where a component's two handles are collinear).

A channel's tolerance comes from the foot tolerance the user sets: how far a value error can move a foot
(``channel_tolerances``); the bake then measures the feet of the installed action on every frame and
keys the failing frames on the channels that move a failing foot (``refit``)."""

import numpy as np

from ..core import keyfit
from . import action_api, pose_math, user_channels

# Each channel's first tolerance as a share of the foot tolerance (the feet are then measured and the failing
# frames keyed). Measured on bench_bake's terrain walk (one hexapod, 1000 frames, 1 mm), keys per F-curve per
# step (passes): 0.5 -> 4.93 (2), 0.6 -> 4.87 (2), 0.7 -> 4.97 (3), 1.0 -> 6.54 (3).
SHARE = 0.6


def location_scale(channel, scale, object_scale):
    """How far a foot moves for an error of 1 in a location or scale ``channel``: a bone's by the armature object's
    world ``scale``, the object's own location by its parent's (``object_scale``: 1 without a parent; an FBX import's
    object, scaled 0.01, moves its feet a metre for a metre of its location)."""
    return object_scale if not channel.bone and channel.prop == "location" else scale


def channel_tolerances(channels, foot_tolerance, span, scale, levers=None, object_scale=1.0):
    """{data_path: norm tolerance} for ``channels`` (bake Channels): a rotation turns a foot up to its
    bone's lever away (``levers``: {bone: metres}, a leg bone's chain length from it to its foot; else
    ``span``, the whole rig's reach) (quaternion: a norm error d turns it by at most 2 asin(d); Euler and
    axis-angle: by at most sqrt(3) d and 2 d), a location or scale moves it by the error times the object's
    ``scale`` (``location_scale``); other properties (custom ones the user animates) keep 1e-6."""
    out = {}
    for channel in channels:
        prop = channel.prop
        lever = (levers or {}).get(channel.bone, span)
        if prop == "rotation_quaternion":
            tol = keyfit.rotation_tolerance(foot_tolerance / lever)
        elif prop == "rotation_euler":
            tol = keyfit.rotation_tolerance(foot_tolerance / lever, "XYZ")
        elif prop == "rotation_axis_angle":
            tol = 0.5 * foot_tolerance / lever
        elif prop in {"location", "scale"}:
            tol = foot_tolerance / location_scale(channel, scale, object_scale)
        else:
            tol = 1e-6
        out[channel.data_path] = tol
    return out


def fit(frames, values, tolerances, breaks=None, legs=()):
    """{data_path: KeyCurve} for ``values`` ({Channel: (F, size)}), one batched fit over every channel; ``legs``
    (``LegFit``): channels fitted together against their foot's points."""
    channels = list(values)
    number = {c.data_path: i for i, c in enumerate(channels)}
    quaternions = {c.data_path for c in channels if c.prop == "rotation_quaternion"}
    groups = [keyfit.Points(tuple(number[p] for p in leg.own), {number[p]: j for p, j in leg.jacobians.items()},
                            leg.tolerance, SHARED_KEYS, tuple(number[p] for p in leg.own if p in quaternions))
              for leg in legs]
    curves = keyfit.fit_many(frames, [values[c] for c in channels], [tolerances[c.data_path] for c in channels],
                             breaks=None if breaks is None else [breaks.get(c.data_path, ()) for c in channels],
                             groups=groups)
    return {c.data_path: curve for c, curve in zip(channels, curves, strict=True)}


def refit(frames, values, tolerances, curves, failing, legs=()):
    """After a measuring pass: the channels with frames in ``failing`` ({data_path: frame indices}) fitted
    again with their keys and those frames as keys (so only the segments holding a failing frame change); a leg
    fitted together is refitted whole, with the channels it hangs from (the same keys where nothing failed: the
    fit is deterministic). Returns the refitted channels' curves."""
    paths = {c.data_path for c in values if len(failing.get(c.data_path, ()))}
    legs = [leg for leg in legs if paths & set(leg.jacobians)]
    paths |= {p for leg in legs for p in leg.jacobians}
    redo = {c: v for c, v in values.items() if c.data_path in paths}
    if not redo:
        return {}
    frames = np.asarray(frames, dtype=np.float64)
    breaks = {c.data_path: np.union1d(np.searchsorted(frames, curves[c.data_path].frames), failing[c.data_path])
              for c in redo if len(failing.get(c.data_path, ()))}
    return fit(frames, redo, tolerances, breaks, legs)


# -- legs fitted together against their feet ---------------------------------------------------------------------

HALF_DEGREE = float(np.radians(0.5))
# A leg fitted together keys its rotations at the same frames (what animators prefer: a pose per key). False: each
# rotation then drops the keys it does not need (keyfit.Points.shared). Measured on bench_bake's terrain walk (1000
# frames, 1 mm, bpy 5.0): 13,065 keys shared, 13,005 per rotation (0.5% fewer; the leg joints 4.28 -> 4.26 keys per
# F-curve per own step, at most 4.87 either way): the joints of a leg move together.
SHARED_KEYS = True
_DELTA = 1e-5  # a channel component's step for the jacobians (central differences)
_MATCH = 0.02  # of the tolerance: how close the numpy pose must put the feet to where Blender put them


def plan(obj, legs, values, feet, tolerance, span, scale, levers, object_scale=1.0):
    """(tolerances, leg fits) of a sparse bake of ``values`` ({Channel: (F, size)}) sampled with the feet at ``feet``
    (F, L, 3): every channel takes ``SHARE`` of the foot tolerance (``channel_tolerances``) but those of the legs
    ``leg_fits`` accepts, fitted together against their feet (which takes what the channels they hang from, the
    body and the object, leave on each frame; their fit makes up for the body's error where it can), each of their
    rotations within half a degree. Measured on bench_bake's terrain walk (1000 frames, 1 mm): the body's share
    0.2 -> 15,326 keys, 0.45 -> 15,050, 0.6 -> 14,861 (the legs' keys 5.01 -> 4.97 per F-curve per own step);
    0.8 -> 14,701 but the feet 1.27 mm off (where the body alone misses, the legs may only not make it worse)."""
    fits = leg_fits(obj, legs, values, feet, tolerance)
    tolerances = channel_tolerances(values, SHARE * tolerance, span, scale, levers, object_scale)
    if fits:
        grouped = {path for leg in fits for path in leg.own}
        tolerances.update(channel_tolerances([c for c in values if c.data_path in grouped], HALF_DEGREE, 1.0, 1.0))
    return tolerances, fits


class LegFit:
    """A leg whose channels ``own`` (data paths) are fitted together: ``jacobians`` {data_path: (F, P, 3, D)} how
    its points (its ankle and foot bones' tails, or its tip) move with each channel moving them, ``tolerance``."""

    def __init__(self, own, jacobians, tolerance):
        self.own, self.jacobians, self.tolerance = own, jacobians, tolerance


def leg_fits(obj, legs, values, feet, tolerance):
    """The ``LegFit`` of every leg of ``legs`` (bake_keys.LegBones) whose bones' rotations are channels of
    ``values`` ({Channel: (F, size)}) and whose feet the rig's forward kinematics in numpy (rest offsets, each bone's
    basis from its channels or its current pose, the object's basis) puts within a fiftieth of ``tolerance`` of
    ``feet`` (F, L, 3), Blender's, on every frame (a constraint, a driver or a parent that moves: not). The
    jacobians are central differences of that kinematics. Returns [] where no leg qualifies."""
    pose = _Kinematics(obj, values)
    out = []
    for number, leg in enumerate(legs):
        own = [c.data_path for c in values if c.bone in leg.bones and c.prop.startswith("rotation")]
        if len(own) != len(leg.bones) or not leg.points:
            continue
        try:
            points = pose.points(leg.points)
        except KeyError:
            continue
        miss = float(np.linalg.norm(points[:, -1] - feet[:, number], axis=1).max()) if leg.points[-1] == leg.tip \
            else np.inf
        if not miss <= _MATCH * tolerance:
            continue
        jacobians = pose.jacobians(leg.points)
        out.append(LegFit(own, jacobians, tolerance - 2.0 * miss - 0.005 * tolerance))
    return out


class _Kinematics:
    """The rig posed in numpy on every frame from the sampled channels: world matrices of its bones."""

    def __init__(self, obj, values):
        self.count = len(next(iter(values.values())))
        self.obj = obj
        by_owner = {}
        for channel, column in values.items():
            if channel.prop in {"location", "scale"} or channel.prop.startswith("rotation"):
                by_owner.setdefault(channel.bone, {})[channel.prop] = (channel.data_path, column)
        self.by_owner = by_owner
        basis = np.array(obj.matrix_basis, dtype=np.float64)
        self.parent_world = np.array(obj.matrix_world, dtype=np.float64) @ pose_math.affine_inverse(basis)
        self.object_basis = self._basis(obj, by_owner.get("", {}))
        self.world = self.parent_world @ self.object_basis
        self.matrices = {}  # armature-space pose matrices (F, 4, 4)
        self.before = {}  # (F, 4, 4): world @ parent's pose @ rest offset, what the bone's basis goes on
        self.bases = {}

    def _basis(self, owner, channels):
        mode = owner.rotation_mode
        prop = user_channels.rotation_path(mode)
        parts = []
        for name in ("location", prop, "scale"):
            given = channels.get(name)
            parts.append(given[1] if given is not None else tuple(getattr(owner, name)))
        return pose_math.basis_matrices(self.count, mode, *parts)

    def matrix(self, name):
        if name not in self.matrices:
            bone = self.obj.data.bones[name]
            rest = np.array(bone.matrix_local, dtype=np.float64)
            if bone.parent is None:
                above = rest
            else:
                above = self.matrix(bone.parent.name) @ (pose_math.affine_inverse(
                    np.array(bone.parent.matrix_local, dtype=np.float64)) @ rest)
            self.bases[name] = self._basis(self.obj.pose.bones[name], self.by_owner.get(name, {}))
            self.before[name] = self.world @ above
            self.matrices[name] = above @ self.bases[name]
        return self.matrices[name]

    def points(self, names):
        """(F, P, 3) world positions of the tails of bones ``names``."""
        out = []
        for name in names:
            tail = self.matrix(name) @ np.array([0.0, self.obj.data.bones[name].length, 0.0, 1.0])
            out.append(np.einsum("fij,fj->fi", self.world, tail)[:, :3])
        return np.stack(out, axis=1)

    def jacobians(self, names):
        """{data_path: (F, P, 3, D)} of the channels that move the tails of ``names``."""
        tails = np.stack([self.matrix(n) @ np.array([0.0, self.obj.data.bones[n].length, 0.0, 1.0])
                          for n in names], axis=1)  # (F, P, 4) armature space
        owners = []
        for name in names:
            bone = self.obj.data.bones[name]
            while bone is not None:
                owners.append(bone.name)
                bone = bone.parent
        out = {}
        for owner in [*dict.fromkeys(owners), ""]:
            if owner:
                local = np.einsum("fij,fpj->fpi", pose_math.affine_inverse(self.matrices[owner]), tails)
                before, source = self.before[owner], self.obj.pose.bones[owner]
            else:
                local, before, source = tails, self.parent_world, self.obj
            # the tails below a bone that is not their ancestor do not move with it
            below = np.array([owner == "" or owner in _ancestors(self.obj, n) for n in names])
            for prop, (path, column) in self.by_owner.get(owner, {}).items():
                jac = np.zeros((self.count, len(names), 3, column.shape[1]))
                for k in range(column.shape[1]):
                    moved = []
                    for sign in (1.0, -1.0):
                        shifted = dict(self.by_owner[owner])
                        value = column.copy()
                        value[:, k] += sign * _DELTA
                        shifted[prop] = (path, value)
                        m = before @ self._basis(source, shifted)
                        moved.append(np.einsum("fij,fpj->fpi", m, local)[..., :3])
                    jac[..., k] = (moved[0] - moved[1]) / (2.0 * _DELTA)
                out[path] = jac * below[None, :, None, None]
        return out


def _ancestors(obj, name):
    bone, names = obj.data.bones[name], set()
    while bone is not None:
        names.add(bone.name)
        bone = bone.parent
    return names


def worst_failing(errors, bound):
    """(N, 2) rows (frame index, leg) of the worst frame of each run of frames where a foot's error (``errors``
    (F, L)) exceeds ``bound``: what ``refit`` keys. A key on every failing frame would key a whole run, where one
    key at its worst frame brings its neighbours back within the bound too (measured again afterwards)."""
    rows = [(frame, leg) for leg in range(errors.shape[1]) for frame in keyfit.worst_of_runs(errors[:, leg], bound)]
    return np.array(rows, dtype=np.int64).reshape(-1, 2)


def write_curve(fcurve, curve, index):
    """Fill an empty F-curve with component ``index`` of ``curve`` (a keyfit.KeyCurve): Bezier keys, both
    handles set (x and y) as fitted; no handle recalculation, which would move them."""
    count = curve.keys
    points = fcurve.keyframe_points
    points.add(count)
    for prop, xs, ys in (("co", curve.frames, curve.values), ("handle_left", curve.left_x, curve.left),
                         ("handle_right", curve.right_x, curve.right)):
        pairs = np.empty(2 * count, dtype=np.float32)
        pairs[0::2], pairs[1::2] = xs, ys[:, index]
        points.foreach_set(prop, pairs)
    points.foreach_set("interpolation", np.full(count, action_api.INTERPOLATION["BEZIER"], action_api.KEY_ENUM))
    types = np.where(curve.aligned[:, index], action_api.handle_type("ALIGNED"),
                     action_api.handle_type("FREE")).astype(action_api.KEY_ENUM)
    points.foreach_set("handle_left_type", types)
    points.foreach_set("handle_right_type", types)
