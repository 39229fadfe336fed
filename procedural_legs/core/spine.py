"""A spine that bends: leg groups hung from different bones of a chain below the body, each carried by its own legs.

An animal's fore legs hang from its chest, its hind legs from its pelvis; the bones between them bend. The walk's
body (``body.settle``: one rigid height and tilt from every planted foot) is then a compromise between the
groups: over a step, while the fore feet stand on it and the hind feet below, the fore hips ride low and the hind
hips high. ``Spine`` describes the groups (in body space): group 0 hangs from the body itself (or the bone next to
it); every further group ``g`` hangs beyond the joints ``joints[g]`` (the heads of the chain's bones between the
previous group's bone and its own), which turn about the body's across axis, its bend angle shared equally among
them, so the transform of a point of group ``g`` is the product of the bends of groups 1..g (``transforms``).

Each frame (``settle``), after the body offset:

- each group's height target is the body's rule on its own planted feet (``height_weight`` x the mean of foot z -
  rest z), smoothed like the body (``body.smooth``, its time constant); a group with no foot down keeps its value;
  a group whose hips are held below its target (by its feet's reach or its bound) takes their height instead, so
  the target never winds up past them (a foot lifting off, its reach no longer holding them, would let them jump);
- group 0's hips are brought to their target by a lift of the whole body along world +Z (``lift``), never higher
  than its planted feet can reach (``body.reach_cap``, the hard radii);
- every further group, in order, gets the bend that brings its hips' mean height to its target, or lower, to where
  its planted feet reach (the lift may have taken them past it) but, as ``body.keep_in_reach``, never below its
  animated height on level ground, within +-``max_bend``.

On level ground at ride height every target and every current height is 0: no lift, no bend. A rig whose legs share
one parent has no spine (``WalkerConfig.spine`` None) and walks as before, bit for bit. Python floats, like
``body``: a rig's spine is a handful of numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .body import reach_cap, smooth

MAX_BEND = math.radians(30.0)
_ITERATIONS = 8  # secant steps of a group's bend (its rise is nearly linear in the angle)
_EXACT = 1e-9  # m: a rise this small is none (flat ground at ride height bends nothing)
_WINDUP = 1e-6  # m: a group's hips held this far below its height target take their height as the target
HOLD = 1e-5  # rad: a bend this close to last frame's keeps last frame's (``settle``)
# m per rad: a group's hips that rise less than this with its bend sit on its joints' axis (a centipede's segment
# carrying its legs at its head): no bend raises them, so it bends nothing (the secant would divide noise by noise)
_LEVER = 1e-3


@dataclass(frozen=True, eq=False)
class Spine:
    """Leg groups along a spine, body space.

    group: (L,) int64, each leg's group (0: carried by the body). joints: per group a tuple of (3,) points, the
    heads of the bones that bend for it (group 0: none). axis: (3,) unit, the axis every bend turns about (the
    body's across). max_bend: radians, each group's bound."""

    group: np.ndarray
    joints: tuple
    axis: tuple
    max_bend: float = MAX_BEND

    @property
    def groups(self) -> int:
        return len(self.joints)

    @classmethod
    def build(cls, group, joints, axis, max_bend: float = MAX_BEND) -> Spine:
        g = np.asarray(group, dtype=np.int64).reshape(-1)
        pts = tuple(tuple(tuple(float(x) for x in p) for p in np.asarray(j, dtype=float).reshape(-1, 3))
                    for j in joints)
        a = np.asarray(axis, dtype=float).reshape(3)
        a = a / np.linalg.norm(a)
        if len(pts) < 2 or any(not j for j in pts[1:]) or g.min(initial=0) < 0 or g.max(initial=0) >= len(pts):
            raise ValueError("a spine needs two groups or more, each past the first with bones to bend")
        g.setflags(write=False)
        return cls(g, pts, tuple(float(x) for x in a), float(max_bend))


def _rotation(axis, theta: float):
    """Rows of the rotation by ``theta`` about the unit ``axis`` (three floats)."""
    x, y, z = axis
    s, c = math.sin(theta), math.cos(theta)
    t = 1.0 - c
    return ((c + t * x * x, t * x * y - s * z, t * x * z + s * y),
            (t * x * y + s * z, c + t * y * y, t * y * z - s * x),
            (t * x * z - s * y, t * y * z + s * x, c + t * z * z))


def _turn_about(m, r, p):
    """The 3x4 rows ``m`` (a rigid transform) after the rotation ``r`` about the point ``p``: ``m @ [r | p - r p]``."""
    px, py, pz = p
    tr = [p[i] - (r[i][0] * px + r[i][1] * py + r[i][2] * pz) for i in range(3)]
    out = []
    for row in m:
        a, b, c, d = row
        out.append((a * r[0][0] + b * r[1][0] + c * r[2][0], a * r[0][1] + b * r[1][1] + c * r[2][1],
                    a * r[0][2] + b * r[1][2] + c * r[2][2], a * tr[0] + b * tr[1] + c * tr[2] + d))
    return out


_IDENTITY = ((1.0, 0.0, 0.0, 0.0), (0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 1.0, 0.0))


def _bent(base, joints, axis, theta: float):
    """``base`` (3x4 rows, body space) with the bend ``theta`` shared among ``joints`` (each turns ``theta / n``
    about ``axis`` through itself, the first nearest the body)."""
    if theta == 0.0:
        return base
    r = _rotation(axis, theta / len(joints))
    out = base
    for p in joints:
        out = _turn_about(out, r, p)
    return out


def transforms(spine: Spine, bend) -> list:
    """Per group, the body-space 3x4 rows that carry its points: the product of the bends of groups 1..g."""
    out = [_IDENTITY]
    for g in range(1, spine.groups):
        out.append(_bent(out[-1], spine.joints[g], spine.axis, float(bend[g])))
    return out


def bent_points(spine: Spine, bend, points: np.ndarray) -> np.ndarray:
    """Body-space ``points`` (L, ..., 3), leg ``l``'s carried by its group's bend (``transforms``); ``points``
    itself when nothing bends."""
    if not any(float(b) != 0.0 for b in bend):
        return points
    mats = np.array(transforms(spine, bend))[spine.group]  # (L,3,4)
    pts = np.asarray(points, dtype=float)
    shape = pts.shape
    flat = pts.reshape(shape[0], -1, 3)
    out = np.einsum("lij,lkj->lki", mats[:, :, :3], flat) + mats[:, None, :, 3]
    return out.reshape(shape)


def bent_vectors(spine: Spine, bend, vectors: np.ndarray) -> np.ndarray:
    """``bent_points`` for directions (L, ..., 3): turned only."""
    if not any(float(b) != 0.0 for b in bend):
        return vectors
    mats = np.array(transforms(spine, bend))[spine.group]
    v = np.asarray(vectors, dtype=float)
    shape = v.shape
    return np.einsum("lij,lkj->lki", mats[:, :, :3], v.reshape(shape[0], -1, 3)).reshape(shape)


def _apply(m, p):
    x, y, z = p
    return [m[i][0] * x + m[i][1] * y + m[i][2] * z + m[i][3] for i in range(3)]


def _mean_z(final, base, hips) -> float:
    """Mean world height of body-space ``hips`` carried by ``base`` (3x4) under ``final`` (4x4 rows)."""
    s = 0.0
    for p in hips:
        q = _apply(base, p)
        s += final[2][0] * q[0] + final[2][1] * q[1] + final[2][2] * q[2] + final[2][3]
    return s / len(hips)


def _bend_for(final, base, joints, axis, hips, rise: float, bound: float) -> float:
    """The bend of one group (radians, within +-``bound``) raising the mean height of its ``hips`` by ``rise``
    from where ``base`` carries them (secant steps on the nearly linear rise)."""
    z0 = _mean_z(final, base, hips)

    def f(theta):
        return _mean_z(final, _bent(base, joints, axis, theta), hips) - z0 - rise

    a, fa = 0.0, -rise
    b = math.copysign(1e-3, rise)  # a small angle shows which way is up
    fb = f(b)
    if abs(fb - fa) < _LEVER * abs(b):
        return 0.0
    for _ in range(_ITERATIONS):
        if fb == fa:
            break
        a, b, fa = b, b - fb * (b - a) / (fb - fa), fb
        b = max(-bound, min(bound, b))
        fb = f(b)
        if abs(fb) < 1e-13:
            break
    return b


def settle(spine: Spine, heights, feet: list, rest: list, planted: list, hips_animated: list, final: np.ndarray,
           hips: list, radii: list, height_weight: float, dt: float, time_constant: float, previous=None):
    """One frame of the spine: ``(heights, lift, bend)``, the groups' smoothed height targets (a list per group),
    the lift of the body (m, along world +Z) and each group's bend (a list, group 0's 0).

    ``heights``: last frame's; ``feet``, ``rest`` (rows [x, y, z], world: the rest points under the animated body),
    ``planted`` (bools), ``hips_animated`` (the hips under the animated body, world), every leg's; ``final``: the
    offset body (4,4); ``hips``: body space; ``radii``: the hard radius each planted foot is kept within;
    ``previous``: last frame's bend (None: none), kept where the new one is within ``HOLD`` of it (the body's
    smoothing comes to rest in steps of a few 1e-7 rad that the bend would pass on to the legs of a standing
    creature)."""
    groups = spine.groups
    group = spine.group.tolist()
    sums, counts = [0.0] * groups, [0] * groups
    for g, f, r, p in zip(group, feet, rest, planted, strict=True):
        if p:
            sums[g] += f[2] - r[2]
            counts[g] += 1
    new = [smooth(float(h), height_weight * s / n, dt, time_constant) if n else float(h)
           for h, s, n in zip(heights, sums, counts, strict=True)]
    fm = np.asarray(final, dtype=float).tolist()
    members = [[i for i, g in enumerate(group) if g == k] for k in range(groups)]
    animated = [sum(hips_animated[i][2] for i in legs) / len(legs) if legs else 0.0 for legs in members]

    def room(body, base, legs):  # the most these legs' hips may rise before a planted foot leaves its radius
        down = [i for i in legs if planted[i]]
        if not down:
            return math.inf
        return reach_cap([feet[i] for i in down], [_world(body, base, hips[i]) for i in down],
                         [radii[i] for i in down])

    lift = 0.0
    if members[0]:
        lift = new[0] - (_mean_z(fm, _IDENTITY, [hips[i] for i in members[0]]) - animated[0])
        if abs(lift) < _EXACT:
            lift = 0.0
        lift = min(lift, max(room(fm, _IDENTITY, members[0]), 0.0))
    bend, short = _bends(spine, fm, lift, new, members, animated, feet, rest, planted, hips, height_weight, room)
    for _ in range(_ITERATIONS):  # a group's bound bend cannot bring its hips down to its feet: a lower lift
        if not (short > 1e-6 and lift > 0.0):
            break
        lift = max(0.0, lift - short)
        bend, short = _bends(spine, fm, lift, new, members, animated, feet, rest, planted, hips, height_weight, room)
    if previous is not None:
        bend = [float(b) if abs(a - b) < HOLD else a for a, b in zip(bend, previous, strict=True)]
    lifted = [list(row) for row in fm]
    lifted[2][3] += lift
    for g, (base, legs) in enumerate(zip(transforms(spine, bend), members, strict=True)):
        if legs:  # a group held below its target (its feet's reach) aims from where it is, not from the target
            reached = _mean_z(lifted, base, [hips[i] for i in legs]) - animated[g]
            if reached < new[g] - _WINDUP:
                new[g] = reached
    return new, lift, bend


def _bends(spine, fm, lift, heights, members, animated, feet, rest, planted, hips, height_weight, room):
    """``settle``'s bends under the body ``fm`` (4x4 rows; lifted by ``lift`` in place) and how far the planted feet
    of the group the farthest out of reach are beyond it after them (0: none)."""
    lifted = [list(row) for row in fm]
    lifted[2][3] += lift
    bend = [0.0] * spine.groups
    short = 0.0
    base = _IDENTITY
    for g in range(1, spine.groups):
        legs = members[g]
        if legs:
            now = _mean_z(lifted, base, [hips[i] for i in legs]) - animated[g]
            rise = heights[g] - now
            down = [i for i in legs if planted[i]]
            if down:  # down to where its planted feet reach (a lift they cannot follow), as body.keep_in_reach: never
                # below its animated height on level ground (nor its lowest planted foot's drop)
                floor = min(0.0, height_weight * min(feet[i][2] - rest[i][2] for i in down)) - now
                rise = max(min(rise, room(lifted, base, legs)), min(rise, floor))
            for _ in range(_ITERATIONS):  # the bend moves the hips along as well as up: down by what that takes
                if abs(rise) < _EXACT:
                    break
                bend[g] = _bend_for(lifted, base, spine.joints[g], spine.axis, [hips[i] for i in legs], rise,
                                    spine.max_bend)
                over = -room(lifted, _bent(base, spine.joints[g], spine.axis, bend[g]), legs)
                if not (over > 1e-7 and rise > 0.0):
                    break
                rise -= over
        base = _bent(base, spine.joints[g], spine.axis, bend[g])
        if legs and bend[g] != 0.0:
            short = max(short, -room(lifted, base, legs))
    return bend, short


def _world(fm, base, p):
    q = _apply(base, p)
    return [fm[i][0] * q[0] + fm[i][1] * q[1] + fm[i][2] * q[2] + fm[i][3] for i in range(3)]
