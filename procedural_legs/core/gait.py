"""Step planner: which feet lift this frame and where they aim (pure numpy).

Everything here works in the world horizontal plane (world +Z is up): displacements are measured with
their Z component removed, so a foot on a higher stair tread does not count as "displaced".

Two families of gaits share one planner (``plan``):

ADAPTIVE (the write-up's trend rule, extended)
    ``d_i = (rest_i - foot_i) / reach_i`` (horizontal; for a foot in the air its swing target is used).
    Two trends, either may trigger a lift when it exceeds ``trend_threshold`` (1 in the write-up):

    - the write-up's ``T = sum_i d_i``; candidate ability ``|d_i| max(0, cos(d_i, T))``;
    - the lag along each leg's own motion, ``lag_i = d_i . unit(u_i)`` where ``u_i = v + w x r_i`` is
      the velocity of leg i's rest point (r_i from the body origin), trend ``sum_i lag_i``, ability
      ``lag_i``. For a straight walk it equals the first; turning in place makes ``T`` cancel while the
      lags add up, so legs step instead of twisting.

    Among planted legs not already ahead of their rest point's motion (``d_i . u_i < 0``) the most able
    lifts, aimed at ``rest_i + u_i * step_duration_i`` (where the rest point will be when the foot lands)
    ``+ unit(u_i) * reach_i * ahead``. Its displacement is replaced by the new target's and the rule
    repeats (several legs may lift in one frame on long rigs).

Phase gaits TRIPOD, RIPPLE, WAVE, CUSTOM
    One global phase in [0, 1) plus an integer cycle count. It advances with distance, not time:
    ``dphase = speed * dt / stride`` with ``speed = max_i |u_i|`` and ``stride = clip(speed * T_nominal,
    stride_min, stride_max)`` (stride scales with speed up to ``stride_max``, then the cadence rises), so a
    standing creature has a frozen phase and rhythm cannot drift: every lift is tied to the one phase.
    ``phase_offsets[i]`` is the phase at which leg i lifts; its swing window is ``1 - duty`` of the cycle.
    A leg lifts once per cycle, in the first half of its window (so a lift delayed a frame by a rule below
    still happens), aimed at where its rest point will be in mid-stance: ``rest_i + u_i * t_mid``.

Rules for every gait
    - never lift a leg whose neighbour (``neighbours`` table, -1 padded) is in the air or lifting;
    - never more than ``max_airborne`` legs in the air (the walker also keeps it below the leg count);
    - rigs of at most ``PAIR_RULE_LEGS`` (4) legs with ``partners`` (the walker gives them to animals: rigs
      whose legs have feet): never both legs of a left/right pair in the air, and at least half the feet
      down (two of four, one of two), whatever the step (critical ones too: a planted foot then stays out of
      reach for a few frames rather than the creature falling);
    - ADAPTIVE, settle and over-reach lifts keep the body origin's ground projection inside the support
      polygon of the remaining planted feet, now and where the origin will be when the foot lands (at
      the current velocity), unless it is already outside (``keep_support``);
    - a planted leg displaced more than its reach (``|d_i| > 1``) and not ahead of the motion steps
      regardless of trend or phase (a foot landed ahead comes back within reach by itself);
    - over-stretch prediction (when the walker passes ``hips`` and ``hip_velocity``): see below;
    - standing (all ``|u_i| < standing_speed``): no trend or phase steps; legs displaced by more than
      ``settle_threshold`` reaches step back to rest one after another, then nothing moves at all.

Over-stretch prediction (planted feet never farther from their hip than the chain can reach)
    For each planted leg, with the hip moving at ``hip_velocity`` (the body's current linear and angular
    velocity; the foot stays put), ``t_soft`` / ``t_hard`` are the times until the hip-to-foot distance
    passes ``R_soft = stretch_limit x length`` / ``R_hard = hard_stretch x length`` (0 when already past;
    both are raised to clear the rest pose's own hip-to-foot distance, so a rig that stands straight-legged
    does not step forever). Then, in every gait, moving or standing, for legs displaced from their rest
    point by more than ``settle_threshold`` reaches (so a step can help):

    - DUE: ``t_soft <= horizon`` (the longest step duration among the leg and its neighbours, plus a
      frame: a neighbour lifting now would block it that long). Due legs are lifted before any other
      candidate, the soonest first, even when neither trend nor phase asks for it, under the normal
      neighbour / max-airborne / support rules. While a due leg waits, no leg that is not due itself may
      lift if that would block it: a neighbour of a waiting due leg stays planted, and the free
      ``max_airborne`` slots are kept for the waiting due legs.
    - CRITICAL: ``t_hard <= dt`` (the foot passes the hard limit by the next frame, or already has: a
      teleport, a body faster than its legs; of two already past, the one farther past first: else a leg
      whose steps keep landing past its limit could keep its partner waiting). A critical leg lifts first of
      all and overrides the neighbour rule, ``max_airborne`` and the support polygon, the alternative being a
      planted foot its chain cannot reach; it never makes all legs airborne. (If the walker then finds no
      foothold for it, the foot stays planted and out of reach, which its IK status shows: see walker.)
    - A foot that lands this frame (``landed``, the walker's) is never due on it, and critical only when it is
      already past its whole chain (``chain_length``, at least R_hard): its stance starts now, where the foothold
      search judged it in reach with the body come down for it, which the body does from this frame on. Judged
      as any planted foot, a trotting dog's feet, landing where the hip leaves them within a step, were due on
      landing a frame before their diagonal's window opened and stepped again out of turn (6 of 16 lifts in
      diagonal pairs), and landings past R_hard that the body was coming down for were lifted again at once.
      Only on rigs with feet (the walker sets ``chain_length`` for them; None: off): a climbing spider whose
      rear feet waited on a box's top when they landed there stayed up with them, 0.75 m over the floor.
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass, replace

import numpy as np

from .transforms import UP, cross, horizontal, memo, normalize

GAITS = ("ADAPTIVE", "TRIPOD", "RIPPLE", "WAVE", "CUSTOM", "WALK", "TROT", "PACE", "GALLOP", "BIPED_WALK")
ADAPTIVE, TRIPOD, RIPPLE, WAVE, CUSTOM, WALK, TROT, PACE, GALLOP, BIPED_WALK = GAITS
ANIMAL_GAITS = (WALK, TROT, PACE, GALLOP, BIPED_WALK)  # the textbook gaits of four and two legs


def check_gait(mode: str) -> str:
    m = str(mode).upper()
    if m not in GAITS:
        raise ValueError(f"unknown gait {mode!r}; expected one of {GAITS}")
    return m


# -- layout: sides, ranks, neighbours, default phase offsets -------------------------------------------

@dataclass(frozen=True)
class Layout:
    side: np.ndarray  # (L,) 0 = left, 1 = right (of the forward axis)
    rank: np.ndarray  # (L,) 0 = front-most leg of its side
    count: np.ndarray  # (L,) number of legs on the leg's side


def layout(rest: np.ndarray, forward=(0.0, 1.0, 0.0), up=UP) -> Layout:
    """Sides and front-to-back ranks of legs from their body-space rest positions."""
    rest = np.asarray(rest, dtype=float)
    f = np.asarray(forward, dtype=float)
    right = np.cross(f, np.asarray(up, dtype=float))
    lat = rest @ right
    fwd = rest @ f
    side = (lat > 0.0).astype(np.int64)
    rank = np.zeros(len(rest), dtype=np.int64)
    count = np.zeros(len(rest), dtype=np.int64)
    for s in (0, 1):
        idx = np.flatnonzero(side == s)
        order = idx[np.argsort(-fwd[idx], kind="stable")]
        rank[order] = np.arange(len(order))
        count[idx] = len(idx)
    return Layout(side, rank, count)


def default_neighbours(rest: np.ndarray, forward=(0.0, 1.0, 0.0), up=UP) -> np.ndarray:
    """(L,3) neighbour table, -1 padded: the legs in front and behind on the same side and the leg on
    the other side nearest along the forward axis."""
    rest = np.asarray(rest, dtype=float)
    n = len(rest)
    lay = layout(rest, forward, up)
    fwd = rest @ np.asarray(forward, dtype=float)
    table = np.full((n, 3), -1, dtype=np.int64)
    for i in range(n):
        same = np.flatnonzero(lay.side == lay.side[i])
        for col, r in ((0, lay.rank[i] - 1), (1, lay.rank[i] + 1)):
            j = same[lay.rank[same] == r]
            if len(j):
                table[i, col] = j[0]
        other = np.flatnonzero(lay.side != lay.side[i])
        if len(other):
            table[i, 2] = other[np.argmin(np.abs(fwd[other] - fwd[i]) + 1e-9 * lay.rank[other])]
    return table


PAIR_RULE_LEGS = 4  # rigs of at most this many legs never lift both legs of a pair and keep half down


def default_partners(rest: np.ndarray, forward=(0.0, 1.0, 0.0), up=UP) -> np.ndarray:
    """(L,) the other leg of each left/right pair: legs that are each other's nearest leg on the other side
    along the forward axis (``default_neighbours``' last column); -1 for a leg without one."""
    table = default_neighbours(rest, forward, up)
    across = table[:, 2] if len(table) else np.zeros(0, np.int64)
    mutual = np.array([j >= 0 and across[j] == i for i, j in enumerate(across.tolist())], dtype=bool)
    return np.where(mutual, across, -1).astype(np.int64)


# The animal gaits' phases and duty factors, from the textbook gait diagrams: M. Hildebrand, "Symmetrical gaits
# of horses", Science 150 (1965) 701-708, and "Analysis of asymmetrical gaits", J. Mammalogy 58 (1977) 131-156
# (lift phases here; a foot lands ``1 - duty`` of a cycle after it lifts, so footfalls keep the same order):
# - WALK, the lateral-sequence walk: footfalls left hind, left fore, right hind, right fore a quarter cycle apart
#   (Hildebrand's walk with lateral phase 25 %), duty 0.75 (a slow walk: three feet down at all times);
# - TROT: diagonal pairs together (left fore with right hind), half a cycle apart, duty 0.5;
# - PACE: lateral pairs together (left fore with left hind), half a cycle apart, duty 0.5;
# - GALLOP, the rotary gallop of dogs and cheetahs: footfalls left hind, right hind, right fore, left fore; the
#   hind pair 0.1 cycle apart, the fore pair half a cycle after it, also 0.1 apart. Duty 0.6: the slowest
#   gallops (Hildebrand's asymmetrical gaits span duty 0.2-0.6); faster ones have a flight phase, which the rule
#   that half the feet stay down (plan_floats) does not allow;
# - BIPED_WALK: the two feet half a cycle apart, duty 0.6 (human walking: stance 60 % of the stride, two short
#   double-support phases; J. Perry, "Gait Analysis", 1992).
# Fore and hind legs are the front and back half of each side's legs (``fore``), left and right by the rig's
# forward (``layout``).
ANIMAL_DUTY = {WALK: 0.75, TROT: 0.5, PACE: 0.5, GALLOP: 0.6, BIPED_WALK: 0.6}
GALLOP_LAG = 0.1  # the rotary gallop's lag between the two legs of the hind pair and of the fore pair (cycles)


def fore(lay: Layout) -> np.ndarray:
    """(L,) bool: the front half of each side's legs (the fore legs of a quadruped, both legs of a biped)."""
    return 2 * lay.rank < lay.count


def default_duty(mode: str, rest: np.ndarray, forward=(0.0, 1.0, 0.0), up=UP) -> float:
    mode = check_gait(mode)
    n = len(rest)
    if mode in ANIMAL_DUTY:
        return ANIMAL_DUTY[mode]
    if mode == TRIPOD:
        return 0.5
    if mode == RIPPLE:
        per_side = int(layout(rest, forward, up).count.max()) if n else 1
        return 1.0 - 1.0 / max(per_side, 2)
    if mode == WAVE:
        return 1.0 - 1.0 / max(n, 2)
    return 0.75


def default_phase_offsets(mode: str, rest: np.ndarray, forward=(0.0, 1.0, 0.0), up=UP) -> np.ndarray:
    """(L,) lift phases in [0,1) for a phase gait from the legs' layout.

    TRIPOD: alternate legs along each side, opposite on the other side (a trot for four legs).
    RIPPLE: a back-to-front wave on each side, the two sides half a cycle apart.
    WAVE: one leg at a time, left side back to front, then right side back to front.
    WALK, TROT, PACE, GALLOP, BIPED_WALK: the textbook gaits (see ``ANIMAL_DUTY``) on the fore/hind and
    left/right legs (``fore``; a rig with more legs per side moves its front half as fore legs).
    ADAPTIVE / CUSTOM: zeros (CUSTOM expects offsets from the user).
    """
    mode = check_gait(mode)
    rest = np.asarray(rest, dtype=float)
    n = len(rest)
    if n == 0 or mode in (ADAPTIVE, CUSTOM):
        return np.zeros(n)
    lay = layout(rest, forward, up)
    back = lay.count - 1 - lay.rank  # 0 = back-most
    front = fore(lay)
    if mode == WALK:  # left hind 0, left fore 1/4, right hind 1/2, right fore 3/4
        return 0.5 * lay.side + 0.25 * front
    if mode == TROT:  # left fore and right hind together, right fore and left hind half a cycle later
        return 0.5 * ((front + lay.side) % 2)
    if mode in (PACE, BIPED_WALK):  # the left legs, then the right legs half a cycle later
        return 0.5 * lay.side.astype(float)
    if mode == GALLOP:  # left hind 0, right hind 0.1, right fore 0.5, left fore 0.6
        return np.where(front, 0.5 + GALLOP_LAG * (1 - lay.side), GALLOP_LAG * lay.side)
    if mode == TRIPOD:
        return 0.5 * ((lay.rank + lay.side) % 2)
    if mode == RIPPLE:
        return np.mod(back / np.maximum(lay.count, 1) + 0.5 * lay.side, 1.0)
    n_left = int((lay.side == 0).sum())
    order = np.where(lay.side == 0, back, n_left + back)
    return order / float(n)


def together(offsets: np.ndarray, duty: float) -> list[frozenset]:
    """Per leg, the other legs a phase gait swings with it by design: their lift phases closer (round the cycle)
    than the swing window ``1 - duty`` (a trot's diagonal pair, a pace's lateral pair, a gallop's hind pair).
    Neither the neighbour rule nor the pair rule keeps them apart."""
    off = np.mod(np.asarray(offsets, dtype=float), 1.0)
    gap = np.abs(off[:, None] - off[None, :])
    gap = np.minimum(gap, 1.0 - gap)
    close = gap < (1.0 - duty) - 1e-9
    return [frozenset(np.flatnonzero(row).tolist()) - {i} for i, row in enumerate(close)]


# -- the walk-to-trot change-over (Froude number) -------------------------------------------------------
#
# Animals of all sizes change gait at about the same Froude number Fr = v^2 / (g h), h the hip height: walk to
# trot (or run) near Fr ~ 0.5 (R. McN. Alexander, "Optimization and gaits in the locomotion of vertebrates",
# Physiol. Rev. 69 (1989) 1199-1227; Alexander & Jayes, J. Zool. 201 (1983) 135-152). So the change-over speed
# grows with the square root of the leg: a cat (h 0.25 m) trots from 1.1 m/s, a horse (h 1.5 m) from 2.7 m/s.

GRAVITY = 9.81  # m/s^2
WALK_TROT_FROUDE = 0.5
# A trotting animal walks again only once it is this much slower than the change-over speed (the hysteresis that
# keeps a body moving about that speed from flickering between the gaits; animals show it too: the trot-to-walk
# change is at a lower speed than the walk-to-trot one, A. E. Minetti et al., J. exp. Biol. 186 (1994) 153-164).
TROT_WALK_SHARE = 0.8


def froude_speed(leg_length: float, froude: float = WALK_TROT_FROUDE, g: float = GRAVITY) -> float:
    """The speed (m/s) at Froude number ``froude`` for legs ``leg_length`` (m) long: sqrt(Fr g h)."""
    return math.sqrt(max(froude, 0.0) * g * max(float(leg_length), 0.0))


# Dynamic similarity (Alexander & Jayes 1983): animals of one shape moving at one Froude number move alike, their
# times in proportion to sqrt(h / g). A foot's swing takes STEP_TIME sqrt(h / g): 0.25 s on legs 0.67 m high (the
# Rigify quadruped and wolf, whose walks were tuned at 0.25 s), 0.14 s on a cat's 0.22 m, 0.30 s on a human's 1 m.
STEP_TIME = 0.95


def similar_step_duration(leg_length: float, g: float = GRAVITY) -> float:
    """The step duration (s) of legs ``leg_length`` (m, ``leg_length``'s h) high by dynamic similarity."""
    return STEP_TIME * math.sqrt(max(float(leg_length), 0.0) / g)


def leg_length(rest: np.ndarray, hips: np.ndarray, up=UP) -> float:
    """The Froude number's h: the legs' mean hip height above their rest footholds (body space, m)."""
    rest = np.asarray(rest, dtype=float).reshape(-1, 3)
    if not len(rest):
        return 0.0
    return float(np.mean((np.asarray(hips, dtype=float).reshape(-1, 3) - rest) @ np.asarray(up, dtype=float)))


def top_speed(reach: np.ndarray, step_duration: np.ndarray, duty: float) -> float:
    """The fastest (m/s) a gait of duty factor ``duty`` goes on legs of ``reach`` and ``step_duration`` with its feet
    within 0.9 reach of rest (``stride_params``' bound): a foot's stance sweeps ``duty`` of the stride, at most 1.8
    reach, and its swing, ``1 - duty`` of the cycle, takes at least the step duration, so
    v = stride / cycle <= 1.8 reach (1 - duty) / (duty step_duration) (shortest reach, longest step)."""
    if not len(reach):
        return 0.0
    return 1.8 * float(np.min(reach)) * (1.0 - duty) / (duty * max(float(np.max(step_duration)), 1e-9))


def with_changeover(params: GaitParams, rest: np.ndarray, hips: np.ndarray, forward=(0.0, 1.0, 0.0),
                    up=UP) -> GaitParams:
    """``params`` with the walk-to-trot change-over: an ADAPTIVE quadruped with the pair rule (``partners``: an
    animal) trots (``fast``, a TROT of the same legs) from ``changeover_speed`` of its fastest rest point on:
    ``froude_speed(leg_length)``, or lower where its walk (duty ``ANIMAL_DUTY[WALK]``) cannot go that fast on its
    legs (``top_speed``: a walk faster than that over-stretches them), and walks by the adaptive rule again below
    ``TROT_WALK_SHARE`` of it (``changeback_speed``). Other rigs and gaits: ``params``."""
    n = len(params.reach)
    if params.mode != ADAPTIVE or params.partners is None or n != PAIR_RULE_LEGS:
        return params
    duty = ANIMAL_DUTY[TROT]
    smin, smax, t_nom = stride_params(params.reach, params.step_duration, duty)
    trot = replace(params, mode=TROT, phase_offsets=default_phase_offsets(TROT, rest, forward, up), duty=duty,
                   stride_min=smin, stride_max=smax, cycle_time=t_nom)
    speed = min(froude_speed(leg_length(rest, hips, up)), top_speed(params.reach, params.step_duration,
                                                                    ANIMAL_DUTY[WALK]))
    return replace(params, changeover_speed=speed, changeback_speed=TROT_WALK_SHARE * speed, fast=trot)


# -- support polygon ---------------------------------------------------------------------------------

def centre_inside(points_xy: np.ndarray, centre_xy: np.ndarray, eps: float = 1e-9) -> bool:
    """Whether ``centre_xy`` lies strictly inside the convex hull of ``points_xy`` (angular-gap test)."""
    p = np.asarray(points_xy, dtype=float) - centre_xy
    if len(p) < 3:
        return False
    ang = np.sort(np.arctan2(p[:, 1], p[:, 0]))
    gaps = np.diff(np.concatenate([ang, ang[:1] + 2.0 * np.pi]))
    return bool(gaps.max() < np.pi - eps)


# -- the planner -------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Plan:
    lift: np.ndarray  # (L,) bool: legs that lift this frame
    target: np.ndarray  # (L,3) aimed footholds (world), meaningful where ``lift``
    duration: np.ndarray  # (L,) swing durations (s) for lifting legs
    phase: float  # new global phase in [0,1)
    cycle: int  # new global cycle count
    lift_cycle: np.ndarray  # (L,) int64: cycle in which each leg last lifted (phase gaits)
    standing: bool
    trend: float  # largest trend before any lift (diagnostic)
    fast: bool = False  # planned as ``params.fast`` (the walk-to-trot change-over): pass it on to the next frame


@dataclass(frozen=True)
class GaitParams:
    """Per-rig constants the planner needs (the walker builds this once from its config)."""

    mode: str
    reach: np.ndarray  # (L,)
    step_duration: np.ndarray  # (L,)
    neighbours: np.ndarray  # (L,K) int64, -1 padded
    phase_offsets: np.ndarray  # (L,) in [0,1)
    duty: float
    max_airborne: int
    keep_support: bool = True
    trend_threshold: float = 1.0
    settle_threshold: float = 0.1
    standing_speed: float = 1e-3
    ahead: float = 1.0
    stride_min: float = 0.0
    stride_max: float = 0.0
    cycle_time: float = 0.0  # nominal cycle time T_nominal (s)
    # over-stretch prediction (used when ``plan`` gets ``hips`` and ``hip_velocity``); radii in metres
    stretch_soft: np.ndarray | None = None  # (L,) R_soft per leg
    stretch_hard: np.ndarray | None = None  # (L,) R_hard per leg
    horizon: np.ndarray | None = None  # (L,) s: longest step duration of the leg and its neighbours
    chain_length: np.ndarray | None = None  # (L,) m: each chain's whole length (``landed`` in ``plan``; None: off)
    partners: np.ndarray | None = None  # (L,) int64: the other leg of each left/right pair (-1: none)
    # the walk-to-trot change-over (``with_changeover``): at or above this speed (m/s) plan as ``fast``, and on as
    # ``fast`` down to ``changeback_speed`` once ``fast`` (the planner's ``fast`` flag)
    changeover_speed: float = math.inf
    changeback_speed: float = math.inf
    fast: GaitParams | None = None


def stretch_radii(total_length: np.ndarray, rest_distance: np.ndarray, stretch_limit: float,
                  hard_stretch: float, max_reach: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(R_soft, R_hard) per leg (m): ``stretch_limit`` / ``hard_stretch`` x chain length, raised where the rest
    pose itself stands farther out (R_hard to 2 % past the rest distance, R_soft halfway from the rest
    distance to R_hard), so standing at rest is never over-stretched; R_hard no farther than ``max_reach`` (L,)
    where given (``WalkerConfig.max_reach``, at least the rest distance)."""
    total = np.asarray(total_length, dtype=float)
    rest_d = np.asarray(rest_distance, dtype=float)
    hard = np.maximum(hard_stretch * total, 1.02 * rest_d)
    if max_reach is not None:
        hard = np.minimum(hard, max_reach)
    soft = np.minimum(np.maximum(stretch_limit * total, rest_d + 0.5 * (hard - rest_d)), hard)
    return soft, hard


def step_horizon(step_duration: np.ndarray, neighbours: np.ndarray) -> np.ndarray:
    """(L,) longest step duration among each leg and its neighbours (-1 entries ignored)."""
    dur = np.asarray(step_duration, dtype=float)
    if not len(dur) or not np.size(neighbours):
        return dur.copy()
    nb = np.asarray(neighbours)
    ext = np.concatenate([dur, [0.0]])
    return np.maximum(dur, ext[np.where(nb >= 0, nb, len(dur))].max(axis=1))


def _dot_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot products of (L,3) arrays, summed as (x + z) + y: the order numpy's einsum takes for
    C-ordered rows on x86-64, written out so the result does not depend on the memory layout or the platform
    and ``time_to_leave_f`` rounds alike."""
    return (a[:, 0] * b[:, 0] + a[:, 2] * b[:, 2]) + a[:, 1] * b[:, 1]


def time_to_leave(offset: np.ndarray, velocity: np.ndarray, *radii: np.ndarray) -> np.ndarray | tuple:
    """(L,) smallest t >= 0 with |offset + velocity t| >= radius (0 when already there, inf when never), for
    each of the given (L,) ``radii`` (one array, or a tuple of them for several radii)."""
    a = np.asarray(offset, dtype=float)
    u = np.asarray(velocity, dtype=float)
    aa = _dot_rows(a, a)
    au = _dot_rows(a, u)
    uu = _dot_rows(u, u)
    moving = uu > 1e-18
    safe_uu = np.where(moving, uu, 1.0)
    out = []
    for radius in radii:
        r2 = np.asarray(radius, dtype=float) ** 2
        t = (-au + np.sqrt(np.maximum(au * au + uu * (r2 - aa), 0.0))) / safe_uu
        out.append(np.where(aa < r2, np.where(moving, np.maximum(t, 0.0), np.inf), 0.0))
    return out[0] if len(out) == 1 else tuple(out)


def time_to_leave_f(ax: float, ay: float, az: float, ux: float, uy: float, uz: float, radius: float) -> float:
    """``time_to_leave`` for one leg and one radius in Python floats (same operations, same order)."""
    aa = (ax * ax + az * az) + ay * ay
    r2 = radius * radius
    if not aa < r2:
        return 0.0
    uu = (ux * ux + uz * uz) + uy * uy
    if not uu > 1e-18:
        return math.inf
    au = (ax * ux + az * uz) + ay * uy
    t = (-au + math.sqrt(max(au * au + uu * (r2 - aa), 0.0))) / uu
    return max(t, 0.0)


def leaves_within(ax: float, ay: float, az: float, ux: float, uy: float, uz: float, radius: float,
                  horizon: float) -> bool:
    """``time_to_leave_f(...) <= horizon``, mostly without solving for the time: the squared distance from the
    start grows convexly in time, so (starting inside) the radius is left by ``horizon`` exactly when
    |a + u horizon| >= radius. Cases within 1e-9 of the radius (far above rounding) take the exact time."""
    aa = (ax * ax + az * az) + ay * ay
    r2 = radius * radius
    if not aa < r2:
        return 0.0 <= horizon
    if horizon >= 0.0:
        bx, by, bz = ax + ux * horizon, ay + uy * horizon, az + uz * horizon
        q = bx * bx + by * by + bz * bz
        if q < r2 * (1.0 - 1e-9):
            return False  # (a foot that does not move stays inside too: no need to ask first)
    uu = (ux * ux + uz * uz) + uy * uy
    if not uu > 1e-18:
        return math.inf <= horizon
    if horizon >= 0.0 and q > r2 * (1.0 + 1e-9):
        return True
    return time_to_leave_f(ax, ay, az, ux, uy, uz, radius) <= horizon


def stride_params(reach: np.ndarray, step_duration: np.ndarray, duty: float) -> tuple[float, float, float]:
    """(stride_min, stride_max, nominal cycle time) for phase gaits: strides up to 1.8 x the shortest reach
    (the foot then travels at most 0.9 reach either side of rest), down to 0.25 reach at crawling speed."""
    r = float(np.min(reach)) if len(reach) else 1.0
    swing_frac = max(1.0 - duty, 1e-3)
    t_nom = float(np.max(step_duration)) / (0.9 * swing_frac) if len(step_duration) else 1.0
    return 0.25 * r, 1.8 * r, t_nom



def displacements(rest_world, feet, reach):
    """Each foot's horizontal offset from its rest point, in reaches: the terms of the trend."""
    return horizontal(np.asarray(rest_world) - np.asarray(feet)) / np.asarray(reach)[:, None]


def trend(rest_world, feet, reach):
    """The write-up's trend: the sum of the feet's displacements from rest, in reaches (> 1 asks for a step)."""
    return displacements(rest_world, feet, reach).sum(axis=0)

def plan(params: GaitParams, *, rest_world: np.ndarray, feet: np.ndarray, airborne: np.ndarray,
         body_origin: np.ndarray, velocity: np.ndarray, angular_velocity: np.ndarray, dt: float,
         phase: float, cycle: int, lift_cycle: np.ndarray, hips: np.ndarray | None = None,
         hip_velocity: np.ndarray | None = None, fast: bool = False, landed: np.ndarray | None = None) -> Plan:
    """Decide this frame's lifts: ``plan_floats`` (the planner) on arrays, with the diagnostics of a ``Plan``.

    rest_world: (L,3) rest points under the animated body; feet: (L,3) planted feet, or swing targets for
    legs in the air; airborne: (L,) legs mid-swing; body_origin (3,), velocity (3,) m/s, angular_velocity
    (3,) rad/s (world); phase/cycle/lift_cycle: the gait clock from the previous frame. hips (L,3) and
    hip_velocity (L,3) (world, m and m/s): the chain roots and their velocity, for the over-stretch
    prediction (needs ``params.stretch_soft`` / ``stretch_hard`` / ``horizon``; off when any is None). fast: the
    previous frame's ``Plan.fast`` (the change-over's hysteresis). landed: (L,) legs whose foot landed this frame
    (the walker's; see the over-stretch prediction above).
    """
    rest = np.asarray(rest_world, dtype=float).reshape(-1, 3)
    feet = np.asarray(feet, dtype=float).reshape(-1, 3)
    origin = np.asarray(body_origin, dtype=float)
    v = np.asarray(velocity, dtype=float)
    w = np.asarray(angular_velocity, dtype=float)
    lift, target, duration, new_phase, new_cycle, new_lift_cycle, new_fast = plan_floats(
        params, rest.tolist(), feet.tolist(), np.asarray(airborne, dtype=bool).tolist(), origin.tolist(), v.tolist(),
        w.tolist(), float(dt), float(phase), int(cycle), np.asarray(lift_cycle, dtype=np.int64).tolist(),
        None if hips is None else np.asarray(hips, dtype=float).tolist(),
        None if hip_velocity is None else np.asarray(hip_velocity, dtype=float).tolist(), bool(fast),
        None if landed is None else np.asarray(landed, dtype=bool).tolist())
    n = len(rest)
    u = horizontal(v + cross(w, rest - origin))
    standing = (float(np.linalg.norm(u, axis=1).max()) if n else 0.0) < params.standing_speed
    trend_size = 0.0  # the largest trend before any lift: the vector sum of displacements or the summed lag
    if n and not standing and params.mode == ADAPTIVE:
        d = displacements(rest, feet, params.reach)
        trend_size = max(float(np.linalg.norm(d.sum(axis=0))), float(np.einsum("ij,ij->", d, normalize(u))))
    return Plan(np.array(lift, dtype=bool), np.array(target, dtype=float).reshape(n, 3), np.array(duration),
                new_phase, new_cycle, np.array(new_lift_cycle, dtype=np.int64), standing, trend_size, new_fast)


# -- the planner in Python floats (a few legs) ------------------------------------------------------------
#
# The planner, once: for a rig of a few legs numpy's per-call cost would be most of its time, so it runs on lists
# (``plan`` wraps it for arrays). It began as a float twin of a numpy planner, with each value computed by that
# planner's operations in its order; three values numpy rounds its own way (BLAS dot products, a SIMD arctan2)
# are still decided with a margin far above those few ulps and, inside the margin, with those numpy expressions
# (the trend's length, each leg's alignment with the trend and the support polygon's angles), so the walks
# pinned by tests/core/test_walker_reference.py keep their bits.

_TIE = 1e-12  # relative margin of the float decisions above


class _PlanFloats:
    """``GaitParams``' per-leg arrays as Python lists (built once per params object)."""

    def __init__(self, p: GaitParams):
        n = len(p.reach)
        self.reach = np.asarray(p.reach, dtype=float).tolist()
        self.step_duration = np.asarray(p.step_duration, dtype=float).tolist()
        self.offsets = np.asarray(p.phase_offsets, dtype=float).tolist()
        self.neighbours = [frozenset(j for j in row if j >= 0)
                           for row in np.asarray(p.neighbours).reshape(n, -1).tolist()]
        # the pair rule (``PAIR_RULE_LEGS``): each leg's partner, or None when the rule does not apply
        self.partners = (np.asarray(p.partners).tolist() if p.partners is not None and 1 < n <= PAIR_RULE_LEGS
                         else None)
        if p.mode != ADAPTIVE and n:  # legs a phase gait swings together do not keep each other down
            with_ = together(p.phase_offsets, p.duty)
            self.neighbours = [nb - w for nb, w in zip(self.neighbours, with_, strict=True)]
            if self.partners is not None:
                self.partners = [-1 if j in w else j for j, w in zip(self.partners, with_, strict=True)]
        self._free = {}
        self.predict = p.stretch_soft is not None and p.stretch_hard is not None and p.horizon is not None
        if self.predict:
            self.soft = np.asarray(p.stretch_soft, dtype=float).tolist()
            self.hard = np.asarray(p.stretch_hard, dtype=float).tolist()
            # a foot landing this frame is lifted again at once only past its whole chain (at least R_hard); without
            # ``chain_length`` (insects, robots) it is judged as any planted foot
            self.landing = p.chain_length is not None
            self.full = (self.hard if p.chain_length is None
                         else np.maximum(p.chain_length, p.stretch_hard).astype(float).tolist())
            self.horizon = np.asarray(p.horizon, dtype=float).tolist()
            self.horizon_floor = np.maximum(p.horizon, 1e-9).tolist()
            # legs whose soft radius lies clearly inside the hard one (or on it): a foot that does not leave the
            # soft radius within horizon + dt cannot leave the hard one within dt, whatever the rounding
            self.nested = [(s == h or s <= h * (1.0 - 1e-9)) and t >= 0.0
                           for s, h, t in zip(self.soft, self.hard, self.horizon, strict=True)]
            self.stretch = list(zip(self.soft, self.hard, self.full, self.horizon, self.nested, strict=True))


    def free(self, air: list) -> tuple[list, list, list]:
        """(per leg whether a neighbour is in the air, the planted legs without one, the planted legs) for the legs in
        the ``air`` (bools), kept for the rig's first ``_FREE_STATES`` air states."""
        key = tuple(air)
        hit = self._free.get(key)
        if hit is None:
            up = {i for i, a in enumerate(air) if a}
            nb_air = [not up.isdisjoint(nb) for nb in self.neighbours]
            hit = (nb_air, [i for i, (a, b) in enumerate(zip(air, nb_air, strict=True)) if not a and not b],
                   [i for i, a in enumerate(air) if not a])
            if len(self._free) < _FREE_STATES:
                self._free[key] = hit
        return hit


_FREE_STATES = 4096  # air states a rig's ``_PlanFloats.free`` keeps (all of them up to 12 legs)


def _plan_floats_params(p: GaitParams) -> _PlanFloats:
    return memo(p, "_floats", lambda: _PlanFloats(p))


def _angles_f(points: list, cx: float, cy: float) -> list:
    """The angles of rows [x, y, ...] round the centre (cx, cy) (``_centre_inside_f``'s)."""
    atan2 = math.atan2
    return [atan2(q[1] - cy, q[0] - cx) for q in points]


def _centre_inside_f(points: list, cx: float, cy: float, eps: float = 1e-9, angles: list | None = None) -> bool:
    """``centre_inside`` for rows [x, y, ...] and the centre (cx, cy) (``angles``: their ``_angles_f``, when known);
    numpy's arctan2 where the widest angular gap is within rounding of the limit."""
    if len(points) < 3:
        return False
    ang = sorted(_angles_f(points, cx, cy) if angles is None else angles)
    gap = max((ang[0] + 2.0 * math.pi) - ang[-1], *map(operator.sub, ang[1:], ang))  # the widest gap
    limit = math.pi - eps
    if abs(gap - limit) <= _TIE:
        return centre_inside(np.array([q[:2] for q in points]), np.array([cx, cy]), eps)
    return gap < limit


def _trend_f(dx, dy, dirx, diry) -> tuple[float, float, list, float]:
    """The trend's sums for displacements dx, dy and directions of motion dirx, diry (per leg): (T's x, T's y, each
    leg's lag d_i . unit(u_i), the summed lag), summed in leg order."""
    lag = []
    tx = ty = lag_sum = 0.0  # (lag_sum's zero only ever compared: its sign does not matter)
    for x, y, a, b in zip(dx, dy, dirx, diry, strict=True):
        tx += x
        ty += y
        x = x * a + y * b
        lag.append(x)
        lag_sum += x
    return tx, ty, lag, lag_sum


def _trend_exact(dx: list, dy: list) -> tuple[float, list]:
    """``plan``'s numpy trend length and per-leg ``along`` (|d_i| max(0, cos(d_i, T))) for displacements dx, dy."""
    d = np.array([dx, dy, [0.0] * len(dx)]).T.copy()
    t_lin = d.sum(axis=0)
    along = np.linalg.norm(d, axis=1) * np.maximum(0.0, normalize(d) @ normalize(t_lin))
    return float(np.linalg.norm(t_lin)), along.tolist()


def plan_floats(params: GaitParams, rest_world: list, feet: list, airborne: list, body_origin, velocity,
                angular_velocity, dt: float, phase: float, cycle: int, lift_cycle: list, hips: list | None = None,
                hip_velocity: list | None = None, fast: bool = False, landed: list | None = None) -> tuple:
    """The planner (see ``plan`` for the arguments, here lists ([x, y, z] rows, bools, ints) and floats): returns
    (lift (L,) bools, target (L,) rows, duration (L,), phase, cycle, lift_cycle (L,) ints, fast), ``plan``'s
    ``Plan`` without its diagnostics."""
    p = params
    c = p.__dict__.get("_floats") or _plan_floats_params(p)
    sqrt, inf = math.sqrt, math.inf
    n = len(rest_world)
    ox, oy, oz = body_origin
    vx, vy = velocity[0], velocity[1]
    wx, wy, wz = angular_velocity
    reach = c.reach
    # per leg: the rest point's horizontal velocity u and its direction, the displacement d from rest in reaches and
    # its size
    ux, uy, dirx, diry, dx, dy, d_len = [], [], [], [], [], [], []
    speed = -inf if n else 0.0
    for (rx, ry, rz), f, a in zip(rest_world, feet, reach, strict=True):
        bz = rz - oz
        x = vx + (wy * bz - wz * (ry - oy))
        y = vy + (wz * (rx - ox) - wx * bz)
        s = sqrt(x * x + y * y)
        ux.append(x)
        uy.append(y)
        if s > 1e-12:
            dirx.append(x / s)
            diry.append(y / s)
        else:
            dirx.append(0.0)
            diry.append(0.0)
        if s > speed or s != s:
            speed = s
        x = (rx - f[0]) / a
        y = (ry - f[1]) / a
        dx.append(x)
        dy.append(y)
        d_len.append(sqrt(x * x + y * y))
    standing = speed < p.standing_speed
    adaptive = p.mode == ADAPTIVE
    fast = adaptive and (speed >= p.changeover_speed or (fast and speed >= p.changeback_speed))
    if fast:  # the walk-to-trot change-over (``with_changeover``), with its hysteresis
        p = p.fast
        c = p.__dict__.get("_floats") or _plan_floats_params(p)
        adaptive = False

    # gait clock
    period = inf
    dphase = 0.0
    if not standing and not adaptive:
        stride = min(max(speed * p.cycle_time, p.stride_min), p.stride_max)
        period = stride / speed
        dphase = min(dt / period, 0.999)
    new_phase = phase + dphase
    wrap = math.floor(new_phase)
    new_phase -= wrap
    new_cycle = cycle + wrap
    lift_cycle = list(lift_cycle)

    air = list(airborne)
    lift = [False] * n
    target = list(feet)
    duration = list(c.step_duration)

    scheduled = [False] * n
    local = [0.0] * n
    leg_cycle = [0] * n
    window = 1.0 - p.duty
    if not adaptive:
        half = 0.5 * window
        for i, off in enumerate(c.offsets):
            x = new_phase - off
            local[i] = x % 1.0
            leg_cycle[i] = new_cycle + math.floor(x)
            if not standing:
                scheduled[i] = not air[i] and local[i] < half and leg_cycle[i] > lift_cycle[i]

    # over-stretch prediction: the exact times only for the due and critical legs (their scores)
    due = critical = None
    t_soft = t_hard = None
    predict = hips is not None and hip_velocity is not None and c.predict and n > 0
    crit_score_scale = max(dt, 1e-9)
    crit, due_legs = [], []  # the critical and the due legs
    if predict:
        due, critical, t_soft, t_hard = [False] * n, [False] * n, [0.0] * n, [0.0] * n
        settle = p.settle_threshold
        landing = landed is not None and c.landing
        for i, (a, dn, (hx, hy, hz), (fx, fy, fz), (hvx, hvy, hvz), (soft, hard, full, horizon, nested)) in enumerate(
                zip(air, d_len, hips, feet, hip_velocity, c.stretch, strict=True)):
            if a or not dn > settle:
                continue  # a step would not move the foot
            ax, ay, az = hx - fx, hy - fy, hz - fz
            if landing and landed[i]:
                soft_by = False
                hard_by = leaves_within(ax, ay, az, hvx, hvy, hvz, full, 0.0)
            else:
                soft_by = leaves_within(ax, ay, az, hvx, hvy, hvz, soft, horizon + dt)
                if not soft_by and nested:
                    continue  # not due, and then not critical either (the hard radius is farther, dt sooner)
                hard_by = leaves_within(ax, ay, az, hvx, hvy, hvz, hard, dt)
            if hard_by:
                critical[i] = True
                crit.append(i)
                t = time_to_leave_f(ax, ay, az, hvx, hvy, hvz, hard)
                if t == 0.0:  # already past: the farther past, the sooner (a negative time, in hard radii)
                    t = -(sqrt(ax * ax + ay * ay + az * az) - hard) / hard * crit_score_scale
                t_hard[i] = t
            elif soft_by:
                due[i] = True
                due_legs.append(i)
                t_soft[i] = time_to_leave_f(ax, ay, az, hvx, hvy, hvz, soft)
        predict = bool(crit or due_legs)
    partners = c.partners
    if partners is None:
        max_air_hard = max(n - 1, 1) if n > 1 else n
    else:  # a quadruped keeps two feet down, a biped one, even for a critical step
        max_air_hard = n // 2
    threshold = p.trend_threshold
    settle = p.settle_threshold
    moving = adaptive and not standing
    trend = None  # moving: the trend's sums and each leg's lag (``_trend_f``), until a leg lifts
    blocked = [False] * n
    neighbours = c.neighbours
    # Until a leg lifts, a round differs from the one before only by the leg that got blocked, which changes no
    # other leg's score: the rounds reuse the legs that can be ok (but that one), their scores and the support
    # polygon's angles.
    scored_by_exact = {}
    n_air = sum(air)
    legs = None  # the legs that can be ok this round (a superset of plan's ``ok``): only they need scores
    polygon = None
    fresh = True  # nothing lifted or blocked yet: the due legs are all planted, and all waiting
    for _ in range(n):
        if legs is None:  # the first round, or a leg lifted
            if n_air >= max_air_hard:
                break
            full = n_air >= p.max_airborne
            if full:
                legs = [i for i in crit if not air[i]]
            else:
                nb_air, legs, planted = c.free(air)
                if crit or True in blocked:
                    legs = [i for i in range(n)
                            if not air[i] and ((not blocked[i] and not nb_air[i]) or (predict and critical[i]))]
            if partners is not None:  # never both legs of a pair, not even for a critical step
                legs = [i for i in legs if partners[i] < 0 or not air[partners[i]]]
        if not legs:
            break
        reserved = slots = None
        if due_legs and not full:
            waiting = due_legs if fresh else [i for i in due_legs if not air[i] and not blocked[i]]
            if waiting:
                # reserve for them: their planted neighbours stay down, and the free slots stay free
                reserved = set()
                slots = p.max_airborne - n_air
                for i in waiting:
                    reserved.update(neighbours[i])
                    slots -= nb_air[i]
        k, best = -1, -inf
        for exact in (False, True):
            scored = scored_by_exact.get(exact)
            if scored is None:  # not scored yet, or too close to call for the legs then (maybe not for these)
                # the legs' (score, support needed, rough: the score is the float trend's alignment), lists by leg; None
                # where the float trend is too close to a threshold to call (then ``exact``: numpy's trend)
                big_t = big_l = close = False
                along = lag = None
                if moving:
                    if trend is None:
                        trend = _trend_f(dx, dy, dirx, diry)
                    tx, ty, lag, lag_sum = trend
                    t_len = sqrt(tx * tx + ty * ty)  # normalize's length of T (plan's own t_mag is a dot: an ulp off)
                    if exact:
                        t_mag, along = _trend_exact(dx, dy)
                        lag_sum = float(np.array(lag).sum())
                    else:
                        t_mag = t_len
                        close = (abs(t_len - threshold) <= _TIE * (1.0 + t_len)
                                 or abs(lag_sum - threshold) <= _TIE * (1.0 + sum(map(abs, lag))))
                    big_t = t_mag > threshold
                    big_l = lag_sum > threshold
                    if big_t and along is None:
                        ntx, nty = (tx / t_len, ty / t_len) if t_len > 1e-12 else (0.0, 0.0)
                if not close:
                    score_of, support_of, rough_of = [-inf] * n, [False] * n, [False] * n
                    for i in legs:
                        x, y, dn = dx[i], dy[i], d_len[i]
                        behind = x * ux[i] + y * uy[i] >= 0.0
                        score, support, rough = -inf, False, False
                        if dn > 1.0 and behind:  # emergency
                            score, support = 10.0 + dn, True
                        if standing:
                            if dn > settle:
                                if score == -inf:
                                    score = dn
                                support = True
                        elif adaptive:
                            if behind and (big_t or big_l):
                                along_i = 0.0  # exactly 0 where d_i is (numerically) zero: normalize gives 0
                                if not big_t:
                                    pass
                                elif along is not None:
                                    along_i = along[i]
                                elif dn > 1e-12:
                                    cos = x / dn * ntx + y / dn * nty
                                    if abs(cos) <= _TIE:
                                        close = True
                                        break
                                    along_i = dn * max(0.0, cos)
                                cand_t = big_t and along_i > 0.0
                                cand_l = big_l and lag[i] > 0.0
                                if cand_t or cand_l:
                                    if score == -inf:
                                        score = max(along_i if cand_t else -inf, lag[i] if cand_l else -inf)
                                        rough = cand_t and along is None
                                    support = True
                        elif scheduled[i] and not lift[i] and score == -inf:
                            score = 5.0 + local[i]
                        if predict:
                            if critical[i]:
                                score, rough = 40.0 - t_hard[i] / crit_score_scale, False
                            elif due[i] and not blocked[i]:
                                score, rough, support = 20.0 + 1.0 / (1.0 + t_soft[i] / c.horizon_floor[i]), False, True
                        score_of[i], support_of[i], rough_of[i] = score, support, rough
                scored = scored_by_exact[exact] = None if close else (score_of, support_of, rough_of)
                if scored is None:
                    continue
            score_of, support_of, rough_of = scored
            ok = []  # the legs that may lift, by the first best score
            any_rough = False
            for i in legs:
                score = score_of[i]
                if (predict and critical[i]) or (  # critical legs override the neighbour rule
                        -inf < score < inf and not full and (reserved is None or due[i] or (
                        i not in reserved and slots > 0))):
                    ok.append(i)
                    if k < 0 or score > best:
                        k, best = i, score
                    if rough_of[i]:
                        any_rough = True
            if k < 0:
                break
            if not exact and any_rough:
                tol = _TIE * (1.0 + abs(best))
                rough_k = rough_of[k]
                if any(i != k and abs(score_of[i] - best) <= tol and (rough_of[i] or rough_k) for i in ok):
                    k = -1
                    continue  # a tie within the float trend's rounding: numpy's trend decides
            break
        if k < 0:
            break
        if (p.keep_support and support_of[k] and not (not adaptive and scheduled[k])
                and not (predict and critical[k])):
            # the centre must stay inside now and where it will be when the foot lands (the planted feet's angles
            # round the centre now and then, once per air state)
            if polygon is None:
                points = [feet[j] for j in planted]
                angles = _angles_f(points, ox, oy)
                polygon = points, angles, _centre_inside_f(points, ox, oy, angles=angles), {}
            points, angles, planted_inside, later = polygon
            if planted_inside:
                j = planted.index(k)
                rest = points[:j] + points[j + 1:]
                inside = _centre_inside_f(rest, ox, oy, angles=angles[:j] + angles[j + 1:])
                if inside:
                    sd = c.step_duration[k]
                    cx, cy = ox + vx * sd, oy + vy * sd
                    angles_then = later.get(sd)
                    if angles_then is None:
                        angles_then = later[sd] = _angles_f(points, cx, cy)
                    inside = _centre_inside_f(rest, cx, cy, angles=angles_then[:j] + angles_then[j + 1:])
                if not inside:
                    if not exact and len(ok) == 1 and not (due_legs and due[k]):
                        break  # the next round's would be this one's but k (the same float scores, reservations): none
                    blocked[k] = True
                    fresh = False
                    j = legs.index(k)
                    legs = legs[:j] + legs[j + 1:]
                    continue
        # lift leg k
        scored_by_exact.clear()
        legs = polygon = trend = None
        fresh = False
        n_air += 1
        air[k] = True
        lift[k] = True
        rx, ry, rz = rest_world[k]
        if standing:
            aim = [rx, ry, rz]
        elif adaptive or not scheduled[k]:
            sd, r, ahead = c.step_duration[k], reach[k], p.ahead
            aim = [(rx + ux[k] * sd) + (dirx[k] * r) * ahead, (ry + uy[k] * sd) + (diry[k] * r) * ahead,
                   (rz + 0.0 * sd) + (0.0 * r) * ahead]
        else:
            t_mid = (1.0 - 0.5 * p.duty - local[k]) * period
            duration[k] = max(min(c.step_duration[k], 0.9 * (window - local[k]) * period), min(dt, 1e-3))
            aim = [rx + ux[k] * t_mid, ry + uy[k] * t_mid, rz + 0.0 * t_mid]
        if not adaptive and local[k] < window:
            lift_cycle[k] = max(lift_cycle[k], leg_cycle[k])
        target[k] = aim
        dx[k] = (rx - aim[0]) / reach[k]
        dy[k] = (ry - aim[1]) / reach[k]
        d_len[k] = sqrt(dx[k] * dx[k] + dy[k] * dy[k])
    return lift, target, duration, float(new_phase), int(new_cycle), lift_cycle, fast


def initial_lift_cycle(params: GaitParams, phase: float = 0.0, cycle: int = 0) -> np.ndarray:
    """Per-leg lift cycle at start: one before the current, so legs inside their window may lift at once."""
    leg_cycle = cycle + np.floor(phase - params.phase_offsets).astype(np.int64)
    return leg_cycle - 1
