"""The foot below a leg's ankle (pure numpy, batched over legs): its sole, laid on a foothold, and its roll.

A foot is up to ``MAX_BONES`` bones below the ankle, given by points: the ankle and each foot bone's tail
(the bones form a line, each starting where the one before ends), and its *sole*: the points that touch
the ground at rest. Legs of one batch are padded to the same number of bones and sole points by repeating
their last point (a zero-length bone, a duplicate sole point), which changes nothing.

- ``build`` takes the rest pose and expresses every point in the *foot frame*: origin on the rest ground
  under the sole's centre, axes forward, side and up (the rest ground's normal). The sole's offset from
  the ankle is ``model.ankle`` (the ankle in that frame).
- ``lay`` puts the foot on footholds: the frame's origin on the surface point, its up along the surface
  normal, its forward the given heading projected onto the surface; the rest shape is moved rigidly, so
  every length is kept and the lowest sole point lies on the surface. A ``pitch`` rolls the foot about its
  toe line first (the front sole points), heel up, at most ``model.max_pitch``: the largest roll that
  brings no point in front of the toe line (a raised toe tip, a hoof's front) more than ``TOE_TOLERANCE``
  below its rest height, nor under the ground.
- ``hang`` is the same rigid foot hung from a given ankle (the solved chain's end) in a given frame (``frames``
  from a normal and a heading, ``blend`` between lift-off and landing): its tails, sole and the rotation
  from the rest foot, which the glue gives the foot bones; ``ankle_offset`` is the ankle's offset from the
  foot frame's origin, which the walker adds to a foothold to get its chain's target.
- ``roll_pitch`` is that pitch over a step's swing progress: the heel rises first while the toes stay on
  the ground (toe-off, up to ``TOE_OFF`` of the swing), then the foot flattens again and lands flat;
  ``swing_phase`` gives it with the swing path's own progress, which waits for the toe-off.

Every input may be degenerate: a zero or non-finite normal falls back to the rest up, a heading along the
normal (or zero) to the foot's rest forward, non-finite points and angles to zero; nothing returned is NaN.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .transforms import cross, normalize

MAX_BONES = 3
TOE_OFF = 0.25  # share of the swing during which the heel rises about the planted toes
FLAT = 0.8  # share of the swing by which the foot is flat again, ready to land
ROLL_ANGLE = np.radians(30.0)  # the heel's largest rise about the toes
TOE_TOLERANCE = 0.003  # m: the roll takes no point in front of the toe line lower than this under its rest height
TOUCH = 0.004  # m: a sole point within this of its rest height may still touch the ground (3 mm, and 1 mm to spare)
SLIP = 0.001  # m: the most a roll moves a sole point along the ground while it touches (see ``unslipped``)
_SLIP_STEP = 1e-3  # rad: the grid ``_slip_windows`` samples the roll on


@dataclass(frozen=True)
class FootModel:
    """The rest feet of a batch of legs in their foot frames (see the module docstring)."""

    points: np.ndarray  # (L, B+1, 3): the ankle then each foot bone's tail, in the foot frame
    sole: np.ndarray  # (L, S, 3): the sole points in the foot frame (up coordinate >= 0, the lowest 0)
    toe: np.ndarray  # (L, 3): a point on the toe line (the front-most sole point) in the foot frame
    rest_frame: np.ndarray  # (L, 3, 3): columns forward, side, up of the rest foot frame
    rest_origin: np.ndarray  # (L, 3): the foot frame's origin at rest
    max_pitch: np.ndarray  # (L,): the largest heel-up roll about the toe line (see the module docstring)
    slip: np.ndarray  # (L, J, 2): the rolls (lo, hi) that would slide a touching sole point (see ``unslipped``)

    @property
    def ankle(self):
        """(L, 3): the ankle's offset from the sole's centre, in the foot frame."""
        return self.points[:, 0]

    @property
    def lengths(self):
        """(L, B): each foot bone's length."""
        return np.linalg.norm(np.diff(self.points, axis=1), axis=-1)


def _finite(a, fallback=0.0):
    a = np.asarray(a, dtype=np.float64)
    return np.where(np.isfinite(a), a, fallback)


def _frames(up, forward, fallback_up, fallback_forward):
    """(L, 3, 3) right-handed frames, columns forward, side (= up x forward), up, from possibly degenerate
    ``up`` and ``forward`` (L, 3): each degenerate axis is replaced by its fallback, then by any
    perpendicular, so the result is always a rotation."""
    u = normalize(_finite(up))
    u = np.where(np.linalg.norm(u, axis=-1, keepdims=True) > 0.5, u, normalize(_finite(fallback_up)))
    u = np.where(np.linalg.norm(u, axis=-1, keepdims=True) > 0.5, u, np.array([0.0, 0.0, 1.0]))
    f = np.zeros_like(u)
    for candidate in (forward, fallback_forward, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])):
        c = np.broadcast_to(_finite(candidate), u.shape)
        c = normalize(c - np.sum(c * u, axis=-1, keepdims=True) * u)  # zero when along u or degenerate
        f = np.where(np.linalg.norm(f, axis=-1, keepdims=True) > 0.5, f, c)
    s = cross(u, f)
    return np.stack([f, s, u], axis=-1)


def build(points, sole, up=(0.0, 0.0, 1.0), forward=(0.0, 1.0, 0.0)):
    """The ``FootModel`` of feet at rest. ``points`` (L, B+1, 3): the ankle and each foot bone's tail;
    ``sole`` (L, S, 3): the points touching the ground at rest; ``up`` (3,) or (L, 3): the rest ground's
    normal; ``forward`` (3,) or (L, 3): the creature's forward (projected onto the ground)."""
    points = _finite(points)
    sole = _finite(sole)
    if points.ndim != 3 or points.shape[1] > MAX_BONES + 1 or sole.ndim != 3 or sole.shape[1] < 1:
        raise ValueError(f"points must be (L, 1..{MAX_BONES + 1}, 3) and sole (L, S>=1, 3)")
    legs = points.shape[0]
    up = np.broadcast_to(_finite(up), (legs, 3))
    forward = np.broadcast_to(_finite(forward), (legs, 3))
    # The foot's own heading (ankle to its last point) when the given forward is along the normal.
    own = points[:, -1] - points[:, 0]
    frame = _frames(up, forward, np.array([0.0, 0.0, 1.0]), own)
    centre = sole.mean(axis=1)
    u = frame[..., 2]
    lowest = np.min(np.einsum("lsk,lk->ls", sole, u), axis=1)
    origin = centre + (lowest - np.sum(centre * u, axis=-1))[:, None] * u  # on the rest ground
    local_points = np.einsum("lkc,lpk->lpc", frame, points - origin[:, None])
    local_sole = np.einsum("lkc,lpk->lpc", frame, sole - origin[:, None])
    # The toe line: the front-most sole point (a human's toe tip may be a little above its heel).
    toe = local_sole[np.arange(legs), np.argmax(local_sole[..., 0], axis=1)]
    top = _max_pitch(local_points, local_sole, toe)
    return FootModel(local_points, local_sole, toe, frame, origin, top, _slip_windows(local_sole, toe, top))


def _max_pitch(local_points, local_sole, toe):
    """(L,) the largest roll about ``toe`` that keeps every point in front of it (forward > 0) at or above
    both the ground and its rest height less ``TOE_TOLERANCE``. A point at (forward a, up b) from the toe
    is at b cos t - a sin t = r cos(t + alpha) from it after a roll t, r = hypot(a, b), alpha = atan2(a, b):
    it stays above c while t <= acos(c / r) - alpha."""
    every = np.concatenate([local_points, local_sole], axis=1)
    d = every - toe[:, None]
    ahead = d[..., 0] > 1e-9
    floor = np.maximum(-toe[:, None, 2], d[..., 2] - TOE_TOLERANCE)  # the lowest it may go, from the toe
    r = np.hypot(d[..., 0], d[..., 2])
    limit = np.arccos(np.clip(floor / np.maximum(r, 1e-12), -1.0, 1.0)) - np.arctan2(d[..., 0], d[..., 2])
    return np.min(np.where(ahead, np.maximum(limit, 0.0), np.pi / 2), axis=1, initial=np.pi / 2)


def _slip_windows(local_sole, toe, top):
    """(L, J, 2) the open intervals (lo, hi) of rolls in [0, ``top``] at which some sole point still touches (within
    ``TOUCH`` of its rest height) yet has moved more than ``SLIP`` along the ground, sampled every ``_SLIP_STEP``:
    lo and hi are samples where no point does; (inf, inf) pads. A point at (forward -a, up b) from the toe rises
    about a t and moves about b t when rolled by t: a compact paw whose knuckles stand 6 mm over its toe tips, 9 mm
    behind them, moves them 2.4 mm while they rise their first 3 mm; a sole lying flat (b ~ 0) has no window."""
    t = np.arange(0.0, np.pi / 2 + _SLIP_STEP, _SLIP_STEP)
    rolled = _roll(np.repeat(local_sole, len(t), axis=0).reshape(-1, local_sole.shape[1], 3),
                   np.repeat(toe, len(t), axis=0), np.tile(t, len(toe))).reshape(len(toe), len(t), -1, 3)
    d = rolled - local_sole[:, None]
    bad = np.any((d[..., 2] <= TOUCH) & (np.abs(d[..., 0]) > SLIP), axis=-1) & (t <= top[:, None])  # (L, T)
    windows = []
    for row in bad:
        edge = np.flatnonzero(np.diff(row.astype(np.int8)))  # a run of bad samples starts after / ends at an edge
        starts = edge[~row[edge]]
        ends = edge[row[edge]] + 1
        if row[-1]:
            ends = np.append(ends, len(t) - 1)
        windows.append([(t[a], t[b]) for a, b in zip(starts, ends, strict=True)])
    out = np.full((len(toe), max(1, max(len(w) for w in windows)), 2), np.inf)
    for i, w in enumerate(windows):
        if w:
            out[i, :len(w)] = w
    return out


def unslipped(model, pitch):
    """(L,) ``pitch`` (L,) (a heel-up roll about the toe line, at most ``max_pitch``) moved out of the rolls that
    would slide a touching sole point (``model.slip``): up to where every such point has risen clear of the ground
    (the foot rolls through them within one frame), or down to where none has moved yet when that is past
    ``max_pitch``. A planted foot rolls onto its toes gradually as the body leaves it behind, and a toe-off's first
    frames roll it a little: a cat's hind paw rolled 0.34 rad had its knuckles 2.8 mm up and 2.5 mm along."""
    t = _finite(pitch).copy()
    for lo, hi in np.transpose(model.slip, (1, 2, 0)):
        inside = (t > lo) & (t < hi)
        t = np.where(inside, np.where(hi <= model.max_pitch, hi, lo), t)
    return t


def frames(model, normal, forward):
    """(L, 3, 3) foot frames, columns forward, side, up: up along ``normal`` (L, 3), forward ``forward`` (L, 3)
    projected onto the surface; degenerate ones fall back to the rest frame's axes."""
    legs = model.points.shape[0]
    return _frames(np.broadcast_to(_finite(normal), (legs, 3)), np.broadcast_to(_finite(forward), (legs, 3)),
                   model.rest_frame[..., 2], model.rest_frame[..., 0])


def blend(a, b, t):
    """(L, 3, 3) frames between ``a`` (t = 0) and ``b`` (t = 1), ``t`` (L,): forward and up interpolated and
    made a rotation again (up first), so a foot in the air turns from its lift-off to its landing frame."""
    t = np.clip(_finite(t), 0.0, 1.0)[:, None]
    return _frames((1.0 - t) * a[..., 2] + t * b[..., 2], (1.0 - t) * a[..., 0] + t * b[..., 0],
                   b[..., 2], b[..., 0])


def _rolled(model, pitch):
    """The foot-frame points and sole rolled by ``pitch`` (capped at ``model.max_pitch``; None: flat) and
    the roll's cosine and sine (L,)."""
    if pitch is None:
        legs = model.points.shape[0]
        return model.points, model.sole, np.ones(legs), np.zeros(legs)
    pitch = np.minimum(_finite(pitch), model.max_pitch)
    return _roll(model.points, model.toe, pitch), _roll(model.sole, model.toe, pitch), np.cos(pitch), np.sin(pitch)


def ankle_offset(model, frame, pitch=None):
    """(L, 3) world offset of the ankle from the foot frame's origin (the sole's centre on the surface) for
    feet in ``frame`` (L, 3, 3) rolled by ``pitch`` (L,) (None: flat)."""
    local_points = _rolled(model, pitch)[0]
    return np.einsum("lck,lk->lc", frame, local_points[:, 0])


def lay(model, foothold, normal, forward, pitch=None):
    """World positions of feet laid on footholds: ``foothold`` (L, 3) surface points, ``normal`` (L, 3)
    surface normals, ``forward`` (L, 3) headings; ``pitch`` (L,) radians of heel-up roll about the toe
    line (None: flat). Returns ``(ankle (L, 3), heads (L, B, 3), tails (L, B, 3), sole (L, S, 3))``."""
    legs = model.points.shape[0]
    frame = frames(model, normal, forward)
    local_points, local_sole, _, _ = _rolled(model, pitch)
    origin = np.broadcast_to(_finite(foothold), (legs, 3))
    world = origin[:, None] + np.einsum("lck,lpk->lpc", frame, local_points)
    sole = origin[:, None] + np.einsum("lck,lpk->lpc", frame, local_sole)
    return world[:, 0], world[:, :-1], world[:, 1:], sole


def hang(model, ankle, frame, pitch=None):
    """Feet hung from their ankles: ``ankle`` (L, 3) world, ``frame`` (L, 3, 3) world foot frames, ``pitch``
    (L,) as in ``lay``. Returns ``(rotation (L, 3, 3), tails (L, B, 3), sole (L, S, 3))``: ``rotation`` turns
    the rest foot (the space ``build`` was given) into this one, so a foot bone's orientation is
    ``rotation @`` its rest orientation."""
    local_points, local_sole, c, s = _rolled(model, pitch)
    frame = np.asarray(frame, dtype=np.float64)
    origin = _finite(ankle) - np.einsum("lck,lk->lc", frame, local_points[:, 0])
    tails = origin[:, None] + np.einsum("lck,lpk->lpc", frame, local_points[:, 1:])
    sole = origin[:, None] + np.einsum("lck,lpk->lpc", frame, local_sole)
    return _turn(model, frame, c, s), tails, sole


def _turn(model, frame, c, s):
    """(L, 3, 3) the rotation from the rest foot to feet in ``frame`` rolled by the angle of cosine ``c`` and
    sine ``s`` (L,) about their toe lines (``_roll``'s turn, in the foot frame)."""
    zero, one = np.zeros_like(c), np.ones_like(c)
    roll = np.stack([np.stack([c, zero, s], -1), np.stack([zero, one, zero], -1), np.stack([-s, zero, c], -1)], -2)
    return frame @ roll @ np.swapaxes(model.rest_frame, -1, -2)


def _roll(local, toe, pitch):
    """``local`` (L, P, 3) foot-frame points turned by ``pitch`` (L,) about the side axis through ``toe``:
    a positive pitch lifts what lies behind the toe (the heel)."""
    angle = _finite(pitch)
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    d = local - toe[:, None]
    x = c * d[..., 0] + s * d[..., 2]
    z = c * d[..., 2] - s * d[..., 0]  # behind the toe (forward < 0) rises
    return toe[:, None] + np.stack([x, d[..., 1], z], axis=-1)


def roll_pitch(progress, angle=ROLL_ANGLE, toe_off=TOE_OFF, flat=FLAT):
    """(L,) heel-up pitch over swing ``progress`` (L,) in [0, 1]: 0 at lift-off, rising smoothly to
    ``angle`` at ``toe_off`` (the toes still planted), back to 0 by ``flat`` and 0 up to the landing."""
    p = np.clip(_finite(progress), 0.0, 1.0)
    angle = _finite(angle)
    toe_off = max(float(toe_off), 1e-6)
    flat = max(float(flat), toe_off + 1e-6)
    rise = np.clip(p / toe_off, 0.0, 1.0)
    fall = np.clip((p - toe_off) / (flat - toe_off), 0.0, 1.0)
    smooth = lambda t: t * t * (3.0 - 2.0 * t)  # noqa: E731 - the same smoothstep both ways
    return angle * np.where(p <= toe_off, smooth(rise), 1.0 - smooth(fall))


def swing_phase(progress, toe_off=TOE_OFF):
    """``(travel, pitch)`` (L,) of feet at swing ``progress`` (L,): ``travel`` is the progress of the swing
    path itself, 0 while the heel rolls up about the planted toes (up to ``toe_off``), then 0 -> 1 over the
    rest of the step; ``pitch`` is ``roll_pitch``."""
    p = np.clip(_finite(progress), 0.0, 1.0)
    toe_off = min(max(float(toe_off), 0.0), 1.0 - 1e-6)
    return np.clip((p - toe_off) / (1.0 - toe_off), 0.0, 1.0), roll_pitch(p, toe_off=max(toe_off, 1e-6))


def toe_planted(progress, toe_off=TOE_OFF):
    """(L,) True while the toes stay where they are (the roll turns about them): swing ``progress`` up to
    ``toe_off``; the walker keeps the toe line on the foothold then and lifts the foot only after."""
    return np.clip(_finite(progress), 0.0, 1.0) <= toe_off


# -- a rig's feet, for the walker ------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Feet:
    """The feet of a rig's legs that have foot bones (``rig_feet``); legs without any walk as before.

    The walker's foot point of such a leg is its ankle (the chain's end): a foothold on the ground becomes
    the ankle above it (``landing``), the swing carries the ankle, and the foot is laid around it."""

    model: FootModel  # the feet of the legs ``legs``, in body space
    legs: np.ndarray  # (F,) int64: the legs that have a foot
    bones: np.ndarray  # (L,) int64: foot bones per leg (0: none)
    row: np.ndarray  # (L,) int64: each leg's row in ``model`` (-1: none)
    height: np.ndarray  # (L,) m: the ankle's height above its sole at rest (0: none)

    def rows(self, legs):
        """The model's rows of ``legs`` (leg indices, every one with a foot)."""
        r = self.row[np.asarray(legs, dtype=np.int64)]
        m = self.model
        return FootModel(m.points[r], m.sole[r], m.toe[r], m.rest_frame[r], m.rest_origin[r], m.max_pitch[r],
                         m.slip[r])


def rig_feet(feet, up=(0.0, 0.0, 1.0)):
    """``Feet`` from per-leg ``(points (B+1, 3), sole (S, 3))`` (body space, as ``build`` takes them) or None
    for a leg without foot bones; None when no leg has one. Each foot heads along its own rest direction
    (ankle to its last point, on the ground), whichever way the creature faces."""
    legs = [i for i, f in enumerate(feet) if f is not None]
    if not legs:
        return None
    points = [np.asarray(feet[i][0], dtype=np.float64).reshape(-1, 3) for i in legs]
    sole = [np.asarray(feet[i][1], dtype=np.float64).reshape(-1, 3) for i in legs]
    b, s = max(len(p) for p in points), max(len(q) for q in sole)
    padded = np.array([np.concatenate([p, np.repeat(p[-1:], b - len(p), axis=0)]) for p in points])
    soles = np.array([np.concatenate([q, np.repeat(q[-1:], s - len(q), axis=0)]) for q in sole])
    model = build(padded, soles, up=up, forward=padded[:, -1] - padded[:, 0])
    count = len(feet)
    bones = np.zeros(count, dtype=np.int64)
    bones[legs] = [len(p) - 1 for p in points]
    row = np.full(count, -1, dtype=np.int64)
    row[legs] = np.arange(len(legs))
    height = np.zeros(count)
    height[legs] = model.ankle[:, 2]
    for a in (bones, row, height):
        a.setflags(write=False)
    return Feet(model, np.asarray(legs, dtype=np.int64), bones, row, height)


def headings(feet, legs, body_rotation):
    """(k, 3) world headings of the feet of ``legs`` carried by the body (``body_rotation`` (3, 3), or (k, 3, 3):
    one per leg)."""
    rotation = np.asarray(body_rotation, dtype=np.float64)
    return np.einsum("ij,kj->ki" if rotation.ndim == 2 else "kij,kj->ki", rotation, feet.rows(legs).rest_frame[..., 0])


def landing(feet, legs, footholds, normals, body_rotation):
    """``(ankles (k, 3), frames (k, 3, 3))`` of the feet of ``legs`` laid flat on ``footholds`` (k, 3) with
    ``normals`` (k, 3), heading with the body (``body_rotation`` as ``headings`` takes it): where their chains'
    ends go, and the foot frames."""
    model = feet.rows(legs)
    frame = frames(model, normals, headings(feet, legs, body_rotation))
    return np.asarray(footholds, dtype=np.float64) + ankle_offset(model, frame), frame


def in_air(feet, legs, progress, lift, land):
    """``(travel (k,), frame (k, 3, 3), pitch (k,))`` of the feet of ``legs`` at swing ``progress`` (k,; >= 1:
    planted), from their lift-off frames ``lift`` to their landing frames ``land`` (k, 3, 3): the swing path's
    own progress (the ankle's path point is ``swing.point`` at it), the foot frame there (the lift-off frame
    through the toe-off, then turning to the landing frame; the landing frame once planted) and the roll
    (``roll_pitch``; 0 once flat again and while planted)."""
    progress = np.asarray(progress, dtype=np.float64)
    travel, pitch = swing_phase(progress)
    lift, land = np.asarray(lift, dtype=np.float64), np.asarray(land, dtype=np.float64)
    planted = progress >= 1.0
    frame = np.where(planted[:, None, None], land, lift)
    moving = (travel > 0.0) & ~planted
    if moving.any():  # (only these turn: the blend is most of the cost)
        frame[moving] = blend(lift[moving], land[moving], travel[moving])
    return travel, frame, np.where(planted, 0.0, pitch)


def stretch_pitch(feet, legs, frame, ankle, hips, reach):
    """(k,) the least heel-up roll about the toe line that brings the ankle of each foot of ``legs`` (flat in
    ``frame`` (k, 3, 3) with its ankle at ``ankle`` (k, 3)) within ``reach`` (k,) of its hip ``hips`` (k, 3): how
    far a planted foot rolls onto its toes when the body has moved on farther than its leg reaches (0 when the
    ankle is within reach; ``max_pitch`` at most; the roll that brings it nearest when none is enough).

    The ankle turns about the toe on a circle (axis: the foot's side): with u = toe - hip, a = ankle - toe and
    s the axis, |hip - ankle(t)|^2 = K + A cos t + B sin t, so the first t where it falls to reach^2 is closed
    form."""
    model = feet.rows(legs)
    frame = np.asarray(frame, dtype=np.float64)
    ankle = _finite(ankle)
    toe = ankle + np.einsum("lck,lk->lc", frame, model.toe - model.ankle)
    u, a, axis = toe - _finite(hips), ankle - toe, frame[..., 1]
    ua, us, sa = np.sum(u * a, -1), np.sum(u * axis, -1), np.sum(axis * a, -1)
    k = np.sum(u * u, -1) + np.sum(a * a, -1) + 2.0 * us * sa
    big_a, big_b = 2.0 * (ua - us * sa), 2.0 * np.sum(u * cross(axis, a), -1)
    d = _finite(reach) ** 2 - k
    m = np.hypot(big_a, big_b)
    phi = np.arctan2(big_b, big_a)
    enough = np.arccos(np.clip(d / np.maximum(m, 1e-300), -1.0, 1.0))
    first = np.mod(phi + enough, 2.0 * np.pi)  # where the distance first falls to the reach going up from 0
    nearest = np.mod(phi + np.pi, 2.0 * np.pi)
    t = np.where(d < -m, nearest, first)
    t = np.where(t > np.pi, 0.0, t)  # (past half a turn: rolling the other way; stay flat)
    return np.where(big_a <= d, 0.0, np.minimum(t, model.max_pitch))


def roll_offset(feet, legs, frame, pitch):
    """(k, 3) what rolling the feet of ``legs`` (in ``frame``) by ``pitch`` (k,) about their toes adds to their
    ankles: the chain's target is the flat ankle plus this."""
    model = feet.rows(legs)
    return ankle_offset(model, frame, pitch) - ankle_offset(model, frame)


def rotations(feet, progress, lift, land, pitch):
    """(L, 3, 3) world rotation of each leg's foot from its rest (identity for legs without foot bones), in its
    frame now (``in_air``: the landing frame once planted) rolled by its ``pitch`` (L,) about the toes."""
    count = len(feet.bones)
    out = np.broadcast_to(np.eye(3), (count, 3, 3)).copy()
    legs = feet.legs
    model = feet.rows(legs)
    lift, land = np.asarray(lift, dtype=np.float64)[legs], np.asarray(land, dtype=np.float64)[legs]
    _, frame, _ = in_air(feet, legs, np.asarray(progress, dtype=np.float64)[legs], lift, land)
    turn = np.minimum(_finite(np.asarray(pitch, dtype=np.float64)[legs]), model.max_pitch)
    out[legs] = _turn(model, frame, np.cos(turn), np.sin(turn))
    return out
