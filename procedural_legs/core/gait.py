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
      teleport, a body faster than its legs). A critical leg lifts first of all and overrides the neighbour
      rule, ``max_airborne`` and the support polygon, the alternative being a planted foot its chain cannot
      reach; it never makes all legs airborne. (If the walker then finds no foothold for it, the foot stays
      planted and out of reach, which its IK status shows: see walker.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .transforms import UP, cross, horizontal, normalize

GAITS = ("ADAPTIVE", "TRIPOD", "RIPPLE", "WAVE", "CUSTOM")
ADAPTIVE, TRIPOD, RIPPLE, WAVE, CUSTOM = GAITS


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


def default_duty(mode: str, rest: np.ndarray, forward=(0.0, 1.0, 0.0), up=UP) -> float:
    mode = check_gait(mode)
    n = len(rest)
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
    ADAPTIVE / CUSTOM: zeros (CUSTOM expects offsets from the user).
    """
    mode = check_gait(mode)
    rest = np.asarray(rest, dtype=float)
    n = len(rest)
    if n == 0 or mode in (ADAPTIVE, CUSTOM):
        return np.zeros(n)
    lay = layout(rest, forward, up)
    back = lay.count - 1 - lay.rank  # 0 = back-most
    if mode == TRIPOD:
        return 0.5 * ((lay.rank + lay.side) % 2)
    if mode == RIPPLE:
        return np.mod(back / np.maximum(lay.count, 1) + 0.5 * lay.side, 1.0)
    n_left = int((lay.side == 0).sum())
    order = np.where(lay.side == 0, back, n_left + back)
    return order / float(n)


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


def stretch_radii(total_length: np.ndarray, rest_distance: np.ndarray, stretch_limit: float,
                  hard_stretch: float) -> tuple[np.ndarray, np.ndarray]:
    """(R_soft, R_hard) per leg (m): ``stretch_limit`` / ``hard_stretch`` x chain length, raised where the rest
    pose itself stands farther out (R_hard to 2 % past the rest distance, R_soft halfway from the rest
    distance to R_hard), so standing at rest is never over-stretched."""
    total = np.asarray(total_length, dtype=float)
    rest_d = np.asarray(rest_distance, dtype=float)
    hard = np.maximum(hard_stretch * total, 1.02 * rest_d)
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


def time_to_leave(offset: np.ndarray, velocity: np.ndarray, *radii: np.ndarray) -> np.ndarray | tuple:
    """(L,) smallest t >= 0 with |offset + velocity t| >= radius (0 when already there, inf when never), for
    each of the given (L,) ``radii`` (one array, or a tuple of them for several radii)."""
    a = np.asarray(offset, dtype=float)
    u = np.asarray(velocity, dtype=float)
    aa = np.einsum("ij,ij->i", a, a)
    au = np.einsum("ij,ij->i", a, u)
    uu = np.einsum("ij,ij->i", u, u)
    moving = uu > 1e-18
    safe_uu = np.where(moving, uu, 1.0)
    out = []
    for radius in radii:
        r2 = np.asarray(radius, dtype=float) ** 2
        t = (-au + np.sqrt(np.maximum(au * au + uu * (r2 - aa), 0.0))) / safe_uu
        out.append(np.where(aa < r2, np.where(moving, np.maximum(t, 0.0), np.inf), 0.0))
    return out[0] if len(out) == 1 else tuple(out)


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
         hip_velocity: np.ndarray | None = None) -> Plan:
    """Decide this frame's lifts.

    rest_world: (L,3) rest points under the animated body; feet: (L,3) planted feet, or swing targets for
    legs in the air; airborne: (L,) legs mid-swing; body_origin (3,), velocity (3,) m/s, angular_velocity
    (3,) rad/s (world); phase/cycle/lift_cycle: the gait clock from the previous frame. hips (L,3) and
    hip_velocity (L,3) (world, m and m/s): the chain roots and their velocity, for the over-stretch
    prediction (needs ``params.stretch_soft`` / ``stretch_hard`` / ``horizon``; off when any is None).
    """
    p = params
    n = len(rest_world)
    reach = p.reach
    u = horizontal(velocity + cross(angular_velocity, rest_world - body_origin))
    speed_i = np.linalg.norm(u, axis=1)
    speed = float(speed_i.max()) if n else 0.0
    standing = speed < p.standing_speed
    direction = normalize(u)

    # gait clock: advances with distance, frozen while standing
    period = np.inf
    dphase = 0.0
    if not standing and p.mode != ADAPTIVE:
        stride = min(max(speed * p.cycle_time, p.stride_min), p.stride_max)
        period = stride / speed
        dphase = min(dt / period, 0.999)
    new_phase = phase + dphase
    wrap = int(np.floor(new_phase))
    new_phase -= wrap
    new_cycle = cycle + wrap
    lift_cycle = np.array(lift_cycle, dtype=np.int64, copy=True)

    d = displacements(rest_world, feet, reach)
    air = np.array(airborne, dtype=bool, copy=True)
    lift = np.zeros(n, dtype=bool)
    target = np.array(feet, dtype=float, copy=True)
    duration = np.array(p.step_duration, dtype=float, copy=True)

    scheduled = np.zeros(n, dtype=bool)
    local = np.zeros(n)
    leg_cycle = np.zeros(n, dtype=np.int64)
    window = 1.0 - p.duty
    if p.mode != ADAPTIVE:
        local = np.mod(new_phase - p.phase_offsets, 1.0)
        leg_cycle = new_cycle + np.floor(new_phase - p.phase_offsets).astype(np.int64)
        if not standing:
            scheduled = ~air & (local < 0.5 * window) & (leg_cycle > lift_cycle)

    # over-stretch prediction: seconds until each planted foot passes the soft / hard radius from its hip
    due = np.zeros(n, dtype=bool)
    critical = np.zeros(n, dtype=bool)
    t_soft = np.full(n, np.inf)
    t_hard = np.full(n, np.inf)
    predict = (hips is not None and hip_velocity is not None and p.stretch_soft is not None
               and p.stretch_hard is not None and p.horizon is not None and n > 0)
    if predict:
        offset = np.asarray(hips, dtype=float) - np.asarray(feet, dtype=float)
        hv = np.asarray(hip_velocity, dtype=float)
        t_soft, t_hard = time_to_leave(offset, hv, p.stretch_soft, p.stretch_hard)
        helps = ~air & (np.linalg.norm(d, axis=1) > p.settle_threshold)  # a step would move the foot
        critical = helps & (t_hard <= dt)
        due = helps & ~critical & (t_soft <= p.horizon + dt)
        predict = bool(due.any() or critical.any())
    max_air_hard = max(n - 1, 1) if n > 1 else n  # never all legs up, whatever overrides

    centre = np.asarray(body_origin, dtype=float)[:2]
    blocked = np.zeros(n, dtype=bool)
    air_ext = np.zeros(n + 1, dtype=bool)
    first_trend = None
    for _ in range(n):
        dn = np.linalg.norm(d, axis=1)
        behind = np.einsum("ij,ij->i", d, u) >= 0.0  # not ahead of the rest point's motion
        emergency = ~air & (dn > 1.0) & behind
        score = np.where(emergency, 10.0 + dn, -np.inf)
        support_needed = emergency.copy()
        if standing:
            settle = ~air & (dn > p.settle_threshold)
            score = np.where(settle & ~emergency, dn, score)
            support_needed |= settle
        elif p.mode == ADAPTIVE:
            # the write-up's trend: vector sum of displacements, lift the leg most displaced along it
            t_lin = d.sum(axis=0)
            t_mag = float(np.linalg.norm(t_lin))
            along = dn * np.maximum(0.0, normalize(d) @ normalize(t_lin))
            # extension: lag of each leg along its own rest point's motion (v + w x r); the sum grows
            # when turning in place, where the vector sum cancels
            lag = np.einsum("ij,ij->i", d, direction)
            lag_sum = float(lag.sum())
            if first_trend is None:
                first_trend = max(t_mag, lag_sum)
            cand_t = ~air & behind & (along > 0.0) if t_mag > p.trend_threshold else np.zeros(n, bool)
            cand_l = ~air & behind & (lag > 0.0) if lag_sum > p.trend_threshold else np.zeros(n, bool)
            ability = np.maximum(np.where(cand_t, along, -np.inf), np.where(cand_l, lag, -np.inf))
            trend_cand = cand_t | cand_l
            score = np.where(trend_cand & ~emergency, ability, score)
            support_needed |= trend_cand
        else:
            # phase gaits: scheduled legs first, the most overdue (largest local phase) first
            score = np.where(scheduled & ~lift & ~emergency, 5.0 + local, score)
        if predict:
            # due legs first (the soonest to over-stretch first), critical ones before everything
            due_now = due & ~air & ~blocked
            crit_now = critical & ~air
            score = np.where(due_now, 20.0 + 1.0 / (1.0 + t_soft / np.maximum(p.horizon, 1e-9)), score)
            score = np.where(crit_now, 40.0 - t_hard / max(dt, 1e-9), score)
            support_needed |= due_now
        air_ext[:n] = air
        nb_air = air_ext[params.neighbours].any(axis=1) if params.neighbours.size else np.zeros(n, bool)
        ok = np.isfinite(score) & ~air & ~blocked & ~nb_air
        if predict:
            waiting = due & ~air & ~blocked  # due legs that have not lifted (yet)
            if waiting.any():
                # reserve for them: their planted neighbours stay down, and the free slots stay free
                reserved = np.zeros(n + 1, dtype=bool)
                nbw = params.neighbours[waiting]
                reserved[nbw[nbw >= 0]] = True
                slots = p.max_airborne - int(air.sum()) - int((waiting & nb_air).sum())
                ok &= due | critical | (~reserved[:n] & (slots > 0))
            crit_ok = critical & ~air
            ok |= crit_ok  # critical legs override the neighbour rule
        n_air = int(air.sum())
        if not ok.any() or n_air >= max_air_hard:
            break
        if n_air >= p.max_airborne:
            ok &= critical  # only critical legs may pass max_airborne
            if not ok.any():
                break
        k = int(np.argmax(np.where(ok, score, -np.inf)))
        if p.keep_support and support_needed[k] and not (p.mode != ADAPTIVE and scheduled[k]) and not critical[k]:
            # the centre must stay inside now and where it will be when the foot lands
            planted = ~air
            later = centre + np.asarray(velocity, dtype=float)[:2] * p.step_duration[k]
            inside_before = centre_inside(feet[planted, :2], centre)
            planted[k] = False
            if inside_before and not (centre_inside(feet[planted, :2], centre)
                                      and centre_inside(feet[planted, :2], later)):
                blocked[k] = True
                continue
        # lift leg k
        air[k] = True
        lift[k] = True
        if standing:
            aim = rest_world[k]
        elif p.mode == ADAPTIVE or not scheduled[k]:
            aim = rest_world[k] + u[k] * p.step_duration[k] + direction[k] * reach[k] * p.ahead
        else:
            t_mid = (1.0 - 0.5 * p.duty - local[k]) * period
            duration[k] = max(min(p.step_duration[k], 0.9 * (window - local[k]) * period), min(dt, 1e-3))
            aim = rest_world[k] + u[k] * t_mid
        if p.mode != ADAPTIVE and local[k] < window:
            lift_cycle[k] = max(lift_cycle[k], leg_cycle[k])
        target[k] = aim
        d[k] = horizontal(rest_world[k] - aim) / reach[k]
    if first_trend is None:
        first_trend = 0.0
    return Plan(lift, target, duration, float(new_phase), int(new_cycle), lift_cycle, bool(standing),
                first_trend)


def initial_lift_cycle(params: GaitParams, phase: float = 0.0, cycle: int = 0) -> np.ndarray:
    """Per-leg lift cycle at start: one before the current, so legs inside their window may lift at once."""
    leg_cycle = cycle + np.floor(phase - params.phase_offsets).astype(np.int64)
    return leg_cycle - 1
