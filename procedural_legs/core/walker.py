"""The walk simulation: ``new_state = step(config, state, inputs, dt, ground)`` (pure numpy).

One frame does, in order:

1. advance the feet in the air (``progress += dt / duration``); a swing reaching 1 lands exactly on its
   foothold;
2. plan lifts (``gait.plan``: trend rule or phase gait, neighbours, max airborne, support polygon), with
   the over-stretch prediction: the walker passes the hips (under this frame's body and last frame's
   offset) and their velocity, so a planted foot about to leave ``stretch_limit`` x its chain length within
   about a step duration lifts first, and one about to pass ``reach_limit`` x its chain length is forced
   up past the neighbour / max-airborne / support rules (never all legs; see gait.py);
3. find footholds for the lifting legs (``_footholds_gen``, casting only what it needs): a down-cast from
   ``ray_height`` above the aimed foothold, a horizontal cast from the hip (where it will be at landing)
   toward it, and down-casts along the swing. It is accepted on a surface no steeper than ``slope_limit``,
   within ``reach_limit`` x the chain length of the hip at landing, with no wall (a surface steeper than the
   slope limit) between hip and foothold, and with nothing on the way the swing apex cannot clear up to
   ``max_apex``. Otherwise the search tries, in order: in front of the wall that was hit, the shortened
   step toward the rest point, the rest point at landing, inward toward the body (a ledge) and a little
   outward (cast only where the aim fails, and only as far as the first good one). A leg with no acceptable
   foothold stays planted. The swing apex is raised to clear the ground sampled along the way (stairs,
   boxes); ``normals`` keeps each foothold's surface normal;
4. move the feet in the air along their arcs (``swing.point``); planted feet are copied bit-for-bit;
5. body height/tilt offset from the planted feet (``body.settle``), on top of the animated body, lowered
   again if the added height would pull a planted foot out of reach;
6. FABRIK (``fabrik.solve``) for every chain from its rest pose under the final body, biased along the
   body's up, so the result depends only on this frame's body and feet: no jitter, no drift. A planted
   chain left MAX_ITERATIONS / STALLED (a foot near full extension converges slowly) gets
   ``ik_retry_iterations`` more from where it stopped. With joint limits and ``limit_frame = "LEG"`` each
   leg's rest chain and limit axes are first turned about the body's up by the hip's yaw toward the foot
   (a robot leg's hip yaw joint turning its knee axes), and hinged legs get no upward bias.

A planted foot genuinely beyond its chain's reach (a teleport, a body faster than its legs, no foothold
anywhere for the forced step) is not dragged: it stays on its foothold, its chain points straight at it
and ``ik_status`` says UNREACHABLE until the foot lifts (``metrics`` counts such frames).

World +Z is up (rays go straight down). ``ground(origins (N,3), directions (N,3), max_distance) -> (hit
(N,), points (N,3), normals (N,3))`` is the only way the simulation sees the world. Nothing is global,
nothing random; the input state is never modified (its arrays are read-only) and the same inputs give a
bit-identical state.
"""

from __future__ import annotations

import dataclasses
import math
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from . import body as body_mod
from . import fabrik, gait, swing
from .transforms import UP, apply, apply_vectors, body_velocities, cross, horizontal, memo, normalize

Ground = Callable[[np.ndarray, np.ndarray, float], tuple[np.ndarray, np.ndarray, np.ndarray]]

_DOWN = np.array([0.0, 0.0, -1.0])
LIMIT_FRAMES = ("BODY", "LEG")
_RETRY_FRACTIONS = np.array([0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0])  # aim -> rest point


def _frozen(a, dtype=float) -> np.ndarray:
    out = np.array(a, dtype=dtype, copy=True)
    out.setflags(write=False)
    return out


# -- configuration -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class LegSpec:
    """One leg, in body space (metres). Only ``joints`` is required.

    joints: (n,3) rest joint positions, hip first, foot last (n >= 2: n-1 bones).
    rest: body-space foot rest position (default: the foot joint).
    reach: how far (m) the foot may stray from rest before it wants to step (default 0.25 x leg length).
    step_height: swing apex (m) (default 0.12 x leg length); step_duration: seconds in the air.
    swing_curve: 'LINEAR' | 'SMOOTH' | 'SHARP'. up_bias: FABRIK upward bias (m) (default 0.1 x length).
    pole: body-space point the knee bends toward (None: no pole). phase_offset: lift phase for CUSTOM.
    """

    joints: Sequence
    rest: Sequence | None = None
    reach: float | None = None
    step_height: float | None = None
    step_duration: float = 0.25
    swing_curve: str = "SMOOTH"
    up_bias: float | None = None
    pole: Sequence | None = None
    phase_offset: float | None = None
    name: str = ""


@dataclass(frozen=True, eq=False)
class WalkerConfig:
    """Immutable per-rig constants; arrays are per leg (L legs, J = max joint count), body space.

    Build it with ``WalkerConfig.from_legs``; fields may be replaced with ``dataclasses.replace`` (the
    derived gait parameters are recomputed)."""

    names: tuple[str, ...]
    rest: np.ndarray  # (L,3) foot rest positions
    reach: np.ndarray  # (L,)
    step_height: np.ndarray  # (L,)
    step_duration: np.ndarray  # (L,)
    swing_curve: np.ndarray  # (L,) int8 codes (swing.CURVES)
    hips: np.ndarray  # (L,3) chain roots
    chain_rest: np.ndarray  # (L,J,3) rest joint positions; padded joints repeat the foot
    joint_counts: np.ndarray  # (L,) int64
    lengths: np.ndarray  # (L,J-1) segment lengths, padded with 0
    up_bias: np.ndarray  # (L,) metres
    pole: np.ndarray  # (L,3) body-space pole points, NaN rows = none
    neighbours: np.ndarray  # (L,K) int64, -1 padded
    phase_offsets: np.ndarray  # (L,) lift phases in [0,1)
    limits: fabrik.JointLimits | None = None  # body-space axes (rotated with the body every frame)
    limit_frame: str = "BODY"  # hinge/cone axes fixed in the body, or "LEG": turned with each leg's hip yaw
    gait: str = gait.ADAPTIVE
    duty_factor: float = 0.5
    max_airborne: int = 3
    height_weight: float = 1.0
    tilt_weight: float = 1.0
    smoothing: float = 0.1  # body time constant (s)
    max_ray_distance: float = 1.0  # how far below the ray origin a foothold may be (m)
    ray_height: float = 1.0  # rays start this far above the aimed foothold (m)
    slope_limit: float = np.radians(50.0)  # steepest surface a foot may land on (radians)
    reach_limit: float = 0.98  # footholds within this fraction of the chain length from the hip; also the
    #                            hard limit of a planted foot (gait: CRITICAL, a forced step)
    stretch_limit: float = 0.9  # planted feet predicted past this fraction of the chain length get priority
    ik_retry_iterations: int = 64  # planted chains left unsolved get this many more iterations (0 = off)
    ledge_search: bool = True  # wall / ledge search when the planned foothold is unusable
    wall_margin: float = 0.02  # m kept between a foothold and a wall in front of it
    keep_support: bool = True
    trend_threshold: float = 1.0
    settle_threshold: float = 0.1  # in reaches: standing feet displaced more than this step back
    standing_speed: float = 1e-3  # m/s: slower rest points count as standing
    ahead: float = 1.0  # adaptive steps land ahead * reach beyond the predicted rest point
    clearance_samples: int = 8
    clearance_margin: float = 0.02  # m above sampled ground along a swing
    max_apex: np.ndarray | None = None  # (L,) cap on the raised apex (default 0.6 x leg length)
    forward: tuple[float, float, float] = (0.0, 1.0, 0.0)
    ik_tolerance: float = 1e-4
    ik_iterations: int = 16
    gait_params: gait.GaitParams = field(init=False, repr=False)
    total_length: np.ndarray = field(init=False, repr=False)
    rest_distance: np.ndarray = field(init=False, repr=False)  # (L,) |rest - hip|, body space

    def __post_init__(self):
        mode = gait.check_gait(self.gait)
        object.__setattr__(self, "gait", mode)
        frame = str(self.limit_frame).upper()
        if frame not in LIMIT_FRAMES:
            raise ValueError(f"limit_frame must be one of {LIMIT_FRAMES}, got {self.limit_frame!r}")
        object.__setattr__(self, "limit_frame", frame)
        n = len(self.rest)
        total = _frozen(self.lengths.sum(axis=1)) if n else _frozen(np.zeros(0))
        object.__setattr__(self, "total_length", total)
        if self.max_apex is None:
            object.__setattr__(self, "max_apex", _frozen(0.6 * total))
        if not 0.0 < self.duty_factor < 1.0:
            raise ValueError("duty_factor must be in (0, 1)")
        max_air = int(self.max_airborne)
        if n > 1:
            max_air = min(max_air, n - 1)  # never all legs up
        max_air = max(max_air, 1 if n else 0)
        smin, smax, t_nom = gait.stride_params(self.reach, self.step_duration, self.duty_factor)
        rest_d = _frozen(np.linalg.norm(np.asarray(self.rest) - np.asarray(self.hips), axis=1)) if n else total
        object.__setattr__(self, "rest_distance", rest_d)
        soft, hard = gait.stretch_radii(total, rest_d, float(self.stretch_limit), float(self.reach_limit))
        gp = gait.GaitParams(
            mode=mode, reach=self.reach, step_duration=self.step_duration, neighbours=self.neighbours,
            phase_offsets=np.mod(self.phase_offsets, 1.0), duty=float(self.duty_factor),
            max_airborne=max_air, keep_support=bool(self.keep_support),
            trend_threshold=float(self.trend_threshold), settle_threshold=float(self.settle_threshold),
            standing_speed=float(self.standing_speed), ahead=float(self.ahead),
            stride_min=smin, stride_max=smax, cycle_time=t_nom, stretch_soft=_frozen(soft),
            stretch_hard=_frozen(hard), horizon=_frozen(gait.step_horizon(self.step_duration, self.neighbours)))
        object.__setattr__(self, "gait_params", gp)

    @property
    def legs(self) -> int:
        return len(self.rest)

    @property
    def body_params(self) -> body_mod.BodyParams:
        return body_mod.BodyParams(self.height_weight, self.tilt_weight, self.smoothing)

    @classmethod
    def from_legs(cls, legs: Sequence[LegSpec], *, gait: str = "ADAPTIVE", duty_factor: float | None = None,
                  max_airborne: int | None = None, neighbours=None, phase_offsets=None,
                  limits: fabrik.JointLimits | None = None, forward=(0.0, 1.0, 0.0), **options) -> WalkerConfig:
        """Config from per-leg specs. ``neighbours``: (L,K) table (-1 padded) or None for the default from
        the layout (front/back on the same side + nearest on the other side). ``phase_offsets``: (L,)
        lift phases (default from the gait and the layout; LegSpec.phase_offset overrides per leg).
        ``duty_factor`` defaults per gait (TRIPOD 0.5, RIPPLE 1 - 1/legs per side, WAVE 1 - 1/legs,
        ADAPTIVE/CUSTOM 0.75); ``max_airborne`` defaults to half the legs (at least 1, below all legs).
        ``options``: any other WalkerConfig field (height_weight, smoothing, slope_limit, ...);
        ``ray_height`` and ``max_ray_distance`` default to the longest leg's length."""
        from . import gait as gait_mod

        mode = gait_mod.check_gait(gait)
        n = len(legs)
        chains = [np.asarray(leg.joints, dtype=float).reshape(-1, 3) for leg in legs]
        if any(len(c) < 2 for c in chains):
            raise ValueError("every leg needs at least 2 joints (1 bone)")
        counts = np.array([len(c) for c in chains], dtype=np.int64)
        J = int(counts.max()) if n else 2
        chain_rest = np.zeros((n, J, 3))
        lengths = np.zeros((n, J - 1))
        for i, c in enumerate(chains):
            chain_rest[i, : len(c)] = c
            chain_rest[i, len(c):] = c[-1]
            lengths[i, : len(c) - 1] = np.linalg.norm(np.diff(c, axis=0), axis=1)
        if np.any(lengths[np.arange(J - 1)[None, :] < (counts[:, None] - 1)] <= 0.0):
            raise ValueError("zero-length bone in a leg chain")
        total = lengths.sum(axis=1)
        rest = np.array([leg.rest if leg.rest is not None else c[-1] for leg, c in zip(legs, chains, strict=True)],
                        dtype=float).reshape(n, 3)

        def per_leg(attr, default_factor):
            return np.array([getattr(leg, attr) if getattr(leg, attr) is not None else default_factor * t
                             for leg, t in zip(legs, total, strict=True)], dtype=float)

        reach = per_leg("reach", 0.25)
        step_height = per_leg("step_height", 0.12)
        up_bias = per_leg("up_bias", 0.1)
        step_duration = np.array([leg.step_duration for leg in legs], dtype=float)
        curves = np.array([swing.curve_code(leg.swing_curve) for leg in legs], dtype=np.int8)
        pole = np.array([leg.pole if leg.pole is not None else (np.nan,) * 3 for leg in legs],
                        dtype=float).reshape(n, 3)
        if neighbours is None:
            neighbours = gait_mod.default_neighbours(rest, forward) if n else np.zeros((0, 3), np.int64)
        neighbours = np.asarray(neighbours, dtype=np.int64).reshape(n, -1)
        if phase_offsets is None:
            phase_offsets = gait_mod.default_phase_offsets(mode, rest, forward)
        phase_offsets = np.array(phase_offsets, dtype=float).reshape(n)
        for i, leg in enumerate(legs):
            if leg.phase_offset is not None:
                phase_offsets[i] = leg.phase_offset
        if duty_factor is None:
            duty_factor = gait_mod.default_duty(mode, rest, forward)
        if max_airborne is None:
            max_airborne = max(1, n // 2)
        longest = float(total.max()) if n else 1.0
        options.setdefault("ray_height", longest)
        options.setdefault("max_ray_distance", longest)
        names = tuple(leg.name or f"leg{i}" for i, leg in enumerate(legs))
        return cls(
            names=names, rest=_frozen(rest), reach=_frozen(reach), step_height=_frozen(step_height),
            step_duration=_frozen(step_duration), swing_curve=_frozen(curves, np.int8),
            hips=_frozen(chain_rest[:, 0]), chain_rest=_frozen(chain_rest),
            joint_counts=_frozen(counts, np.int64), lengths=_frozen(lengths), up_bias=_frozen(up_bias),
            pole=_frozen(pole), neighbours=_frozen(neighbours, np.int64),
            phase_offsets=_frozen(np.mod(phase_offsets, 1.0)), limits=limits, gait=mode,
            duty_factor=float(duty_factor), max_airborne=int(max_airborne),
            forward=tuple(float(x) for x in forward), **options)


# -- inputs and state --------------------------------------------------------------------------------

@dataclass(frozen=True)
class BodyInput:
    """The animated body this frame: world matrix (4,4), linear velocity of its origin (3,) m/s and
    angular velocity (3,) rad/s, both world."""

    matrix: np.ndarray
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    angular_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))


@dataclass(frozen=True, eq=False)
class WalkerState:
    """Everything that carries from one frame to the next. All arrays are small and read-only (so states
    can share them safely); world space, metres, seconds.

    Per leg: feet (L,3) current foot positions (planted: the foothold, bit-identical while planted);
    swing_start / swing_target (L,3); progress (L,) in [0,1], 1 = planted; swing_duration (L,) s;
    swing_apex (L,) m; normals (L,3) surface normal under each foothold; lift_cycle (L,) int64 (phase
    gaits); steps (L,) int64 lifts so far; joints (L,J,3) solved chain; ik_status (L,) int8
    (fabrik.Status); both None when stepped with ``solve=False`` (see ``solve_joints``). Per creature:
    time, phase in [0,1), cycle, body_height, body_tilt (3,) rotation vector (smoothed body offset),
    body_matrix (4,4) final body (offset @ animated). Unchanged arrays may be shared with the previous state.

    For a 3-bone leg (J = 4) that is 8*(3+3+3+1+1+1+3+1+1+12) + 1 = 233 bytes per leg, plus 192 bytes of
    per-creature data (``nbytes``, ``bytes_per_leg``).
    """

    time: float
    feet: np.ndarray
    swing_start: np.ndarray
    swing_target: np.ndarray
    progress: np.ndarray
    swing_duration: np.ndarray
    swing_apex: np.ndarray
    normals: np.ndarray
    phase: float
    cycle: int
    lift_cycle: np.ndarray
    body_height: float
    body_tilt: np.ndarray
    joints: np.ndarray | None
    steps: np.ndarray
    ik_status: np.ndarray | None
    body_matrix: np.ndarray

    @property
    def planted(self) -> np.ndarray:
        return self.progress >= 1.0

    @property
    def airborne(self) -> np.ndarray:
        return self.progress < 1.0

    def _arrays(self):
        return [getattr(self, f.name) for f in dataclasses.fields(self) if isinstance(getattr(self, f.name),
                                                                                     np.ndarray)]

    @property
    def nbytes(self) -> int:
        """Bytes held by this state's arrays plus its scalars (8 bytes each)."""
        return sum(a.nbytes for a in self._arrays()) + 8 * 5

    @property
    def bytes_per_leg(self) -> float:
        legs = len(self.feet)
        per_creature = self.body_tilt.nbytes + self.body_matrix.nbytes + 8 * 5
        return (self.nbytes - per_creature) / max(legs, 1)

    def copy(self) -> WalkerState:
        """Deep copy (a few kilobytes at most). States never mutate their arrays, so sharing is also safe."""
        return dataclasses.replace(self, **{f.name: _frozen(getattr(self, f.name), getattr(self, f.name).dtype)
                                            for f in dataclasses.fields(self)
                                            if isinstance(getattr(self, f.name), np.ndarray)})

    def equals(self, other: WalkerState) -> bool:
        """Bit-identical comparison of every field (NaN-aware; unsolved joints equal only unsolved joints)."""
        for f in dataclasses.fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
                if not (isinstance(a, np.ndarray) and isinstance(b, np.ndarray)):
                    return False
                if a.shape != b.shape or a.dtype != b.dtype or a.tobytes() != b.tobytes():
                    return False
            elif a != b:
                return False
        return True


# -- helpers ------------------------------------------------------------------------------------------

def _new_state(**fields) -> WalkerState:
    """``WalkerState(**fields)`` (every field given) without the frozen dataclass's per-field
    ``object.__setattr__``, a few microseconds of every step."""
    state = object.__new__(WalkerState)
    state.__dict__.update(fields)
    return state


def _world_limits(limits: fabrik.JointLimits | None, m: np.ndarray) -> fabrik.JointLimits | None:
    if limits is None:
        return None
    return dataclasses.replace(limits, axis=apply_vectors(m, limits.axis))


def _leg_yaw(config: WalkerConfig, m: np.ndarray, feet: np.ndarray):
    """Per leg (L,3,3): the rotation about the body's up axis turning the rest chain's hip -> tip direction
    toward hip -> foot (both projected across the body's up; identity where either is too short)."""
    up = m[:3, 2] / np.linalg.norm(m[:3, 2])
    hips = apply(m, config.hips)
    tips = apply(m, config.chain_rest[np.arange(config.legs), config.joint_counts - 1])

    def across(v):
        return v - np.outer(v @ up, up)

    a = across(tips - hips)
    b = across(np.asarray(feet, dtype=float) - hips)
    na = np.linalg.norm(a, axis=1)
    nb = np.linalg.norm(b, axis=1)
    use = (na > 1e-6 * config.total_length) & (nb > 1e-6 * config.total_length)
    sin = np.where(use, np.cross(a, b) @ up, 0.0)
    cos = np.where(use, np.einsum("ij,ij->i", a, b), 1.0)
    theta = np.arctan2(sin, cos)
    k = np.array([[0.0, -up[2], up[1]], [up[2], 0.0, -up[0]], [-up[1], up[0], 0.0]])
    s, c = np.sin(theta)[:, None, None], np.cos(theta)[:, None, None]
    return np.eye(3)[None] + s * k[None] + (1.0 - c) * (k @ k)[None]


def limits_in_world(config: WalkerConfig, body_matrix: np.ndarray, feet: np.ndarray) -> fabrik.JointLimits | None:
    """The joint limits with the world axes the walker solves with for this body and these feet (for
    checking a state's joints: ``fabrik.limit_violation(state.joints, limits_in_world(config,
    state.body_matrix, state.feet), config.joint_counts)``). None without limits."""
    m = np.asarray(body_matrix, dtype=float)
    limits = _world_limits(config.limits, m)
    if limits is None or config.limit_frame != "LEG":
        return limits
    r = _leg_yaw(config, m, feet)
    return dataclasses.replace(limits, axis=np.einsum("lij,lkj->lki", r, limits.axis))


_RETRY_STATUS = (int(fabrik.Status.MAX_ITERATIONS), int(fabrik.Status.STALLED))


def _take_limits(limits: fabrik.JointLimits | None, rows: np.ndarray) -> fabrik.JointLimits | None:
    if limits is None:
        return None
    return fabrik.JointLimits(kind=limits.kind[rows], axis=limits.axis[rows], min_angle=limits.min_angle[rows],
                              max_angle=limits.max_angle[rows], cone_angle=limits.cone_angle[rows])


def _solve(config: WalkerConfig, m: np.ndarray, feet: np.ndarray, planted: np.ndarray | None = None):
    """FABRIK for every chain from its rest pose under body ``m`` (with ``limit_frame`` LEG the rest chain
    and its limit axes first turned about the body's up with the hip's yaw toward the foot, and no upward
    bias on hinged legs). Planted
    chains that end MAX_ITERATIONS or STALLED (a foot near full extension converges slowly) are solved
    again from that result with ``ik_retry_iterations`` more iterations and no bias; the better of the two
    is kept."""
    seed, roots, up, pole, limits, bias = _solve_inputs(config, m, feet)
    # np.broadcast_to(up, roots.shape): the same read-only view of the one row, without its checks
    ups = np.ndarray(roots.shape, float, up, 0, (0, up.strides[0]))
    ups.setflags(write=False)
    return _solve_with(config, seed, config.lengths, config.joint_counts, roots, feet, ups, pole, limits, bias,
                       planted)


def _has_pole(config: WalkerConfig) -> bool:
    return memo(config, "_has_pole", lambda: bool(np.isfinite(config.pole).all(axis=1).any()))


def _solve_inputs(config: WalkerConfig, m: np.ndarray, feet: np.ndarray):
    """(seed, roots, up (3,), pole or None, limits or None, bias (L,)) of ``_solve`` for body ``m``."""
    seed = apply(m, config.chain_rest)
    roots = seed[:, 0]
    z = m[:3, 2].ravel(order="K")  # np.linalg.norm's own steps (a contiguous copy, its dot), without its overhead
    up = m[:3, 2] / math.sqrt(z.dot(z))
    pole = apply(m, config.pole) if _has_pole(config) else None
    limits = _world_limits(config.limits, m)
    bias = config.up_bias
    if limits is not None and config.limit_frame == "LEG":
        # a hip yaw turns the leg's plane (and its knee axes) toward the foot: seed and axes alike. The
        # turned rest pose already bends its hinges the right way, so hinged legs get no upward bias (a
        # bias across a hinge's range can pin the leg straight: fabrik's caveat)
        r = _leg_yaw(config, m, feet)
        seed = roots[:, None, :] + np.einsum("lij,lkj->lki", r, seed - roots[:, None, :])
        limits = dataclasses.replace(limits, axis=np.einsum("lij,lkj->lki", r, limits.axis))
        bias = np.where((limits.kind == fabrik.LIMIT_HINGE).any(axis=1), 0.0, bias)
    return seed, roots, up, pole, limits, bias


def _solve_with(config: WalkerConfig, seed, lengths, counts, roots, feet, up, pole, limits, bias, planted):
    res = fabrik.solve(seed, lengths, roots, feet, joint_counts=counts, up=up,
                       bias=bias, pole=pole, limits=limits,
                       tolerance=config.ik_tolerance, max_iterations=config.ik_iterations)
    if planted is None or config.ik_retry_iterations <= 0:
        return res
    if len(res.status) <= 16:
        codes = res.status.tolist()
        if _RETRY_STATUS[0] not in codes and _RETRY_STATUS[1] not in codes:
            return res
    rows = np.flatnonzero(planted & ((res.status == _RETRY_STATUS[0]) | (res.status == _RETRY_STATUS[1])))
    if not len(rows):
        return res
    again = fabrik.solve(res.positions[rows], lengths[rows], roots[rows], feet[rows],
                         joint_counts=counts[rows], up=up[rows], bias=0.0,
                         pole=pole[rows] if pole is not None else None, limits=_take_limits(limits, rows),
                         tolerance=config.ik_tolerance, max_iterations=int(config.ik_retry_iterations))
    better = again.distance < res.distance[rows]
    if not better.any():
        return res
    use = rows[better]
    positions = np.array(res.positions, copy=True)
    iterations = np.array(res.iterations, copy=True)
    distance = np.array(res.distance, copy=True)
    status = np.array(res.status, copy=True)
    positions[use] = again.positions[better]
    iterations[use] += again.iterations[better]
    distance[use] = again.distance[better]
    status[use] = again.status[better]
    return fabrik.FabrikResult(positions, iterations, distance, status)


def _solve_frames_inputs(config: WalkerConfig, finals: list):
    """``_solve_inputs`` of one rig (no joint limits) at many body matrices at once, concatenated: (seed, roots,
    up, pole or None, bias), equal to its rows within a few ulps (batched products)."""
    m = np.array(finals)
    rot_t = m[:, :3, :3].transpose(0, 2, 1)
    shift = m[:, None, :3, 3]
    legs, joints = config.chain_rest.shape[:2]
    seed = (config.chain_rest.reshape(1, -1, 3) @ rot_t + shift).reshape(-1, joints, 3)
    z = m[:, :3, 2]
    up = np.repeat(z / np.sqrt(np.einsum("ij,ij->i", z, z))[:, None], legs, axis=0)
    pole = None
    if _has_pole(config):
        pole = (config.pole[None] @ rot_t + shift).reshape(-1, 3)
    return seed, seed[:, 0], up, pole, np.tile(config.up_bias, len(m))


def _solve_group(configs: list, finals: list, feet: list, planted: list, frames: bool = False):
    """``_solve`` for several rigs with the same IK settings and joint count in one ``fabrik.solve``.
    ``frames``: the configs come in runs of one rig's frames (``solve_joints``): then without joint limits each
    run's inputs are computed together (``_solve_frames_inputs``, within ulps of ``_solve_inputs``')."""
    c = configs[0]
    if frames and c.limits is None:
        # runs of one rig's frames (several rigs' runs when they share a chunk): each run's inputs together
        starts = [i for i in range(len(configs)) if i == 0 or configs[i] is not configs[i - 1]] + [len(configs)]
        runs = [(configs[a], a, b) for a, b in zip(starts, starts[1:], strict=False)]
        parts = [_solve_frames_inputs(rig, finals[a:b]) for rig, a, b in runs]
        seed, roots, up, bias = (np.concatenate([part[k] for part in parts]) for k in (0, 1, 2, 4))
        pole = None
        if any(part[3] is not None for part in parts):
            pole = np.concatenate([part[3] if part[3] is not None else np.full(((b - a) * rig.legs, 3), np.nan)
                                   for part, (rig, a, b) in zip(parts, runs, strict=True)])
        lengths = np.concatenate([np.tile(rig.lengths, (b - a, 1)) for rig, a, b in runs])
        counts = np.concatenate([np.tile(rig.joint_counts, b - a) for rig, a, b in runs])
        return _solve_with(c, seed, lengths, counts, roots, np.concatenate(feet), up, pole, None, bias,
                           np.concatenate(planted))
    ins = [_solve_inputs(c, m, f) for c, m, f in zip(configs, finals, feet, strict=True)]
    seed = np.concatenate([x[0] for x in ins])
    roots = np.concatenate([x[1] for x in ins])
    up = np.repeat(np.array([x[2] for x in ins]), [c.legs for c in configs], axis=0)
    pole = None
    if any(x[3] is not None for x in ins):
        pole = np.concatenate([x[3] if x[3] is not None else np.full((c.legs, 3), np.nan)
                               for x, c in zip(ins, configs, strict=True)])
    limits = None
    if ins[0][4] is not None:
        limits = fabrik.JointLimits(*(np.concatenate([getattr(x[4], f.name) for x in ins])
                                      for f in dataclasses.fields(fabrik.JointLimits)))
    bias = np.concatenate([x[5] for x in ins])
    lengths = np.concatenate([c.lengths for c in configs])
    counts = np.concatenate([c.joint_counts for c in configs])
    return _solve_with(configs[0], seed, lengths, counts, roots, np.concatenate(feet), up, pole, limits, bias,
                       np.concatenate(planted))


def _cast_down(ground: Ground, points: np.ndarray, above: np.ndarray, distance: np.ndarray | float):
    """Straight-down rays from ``above`` metres over ``points`` (N,3); returns hit, points, normals, and
    filters hits farther than ``distance`` below the origin."""
    origins = points + np.asarray(above, dtype=float).reshape(-1, 1) * UP
    dirs = np.broadcast_to(_DOWN, origins.shape).copy()
    max_d = float(np.max(distance)) if np.size(distance) else 0.0
    hit, pts, nrm = ground(origins, dirs, max_d)
    hit = np.asarray(hit, dtype=bool) & (origins[:, 2] - pts[:, 2] <= distance + 1e-12)
    return hit, np.asarray(pts, dtype=float), np.asarray(nrm, dtype=float)


def _keep_in_reach(config: WalkerConfig, final: np.ndarray, feet: np.ndarray, planted: np.ndarray,
                   height: float) -> np.ndarray:
    """Lower the body by up to the height offset it was given so no planted foot ends up beyond
    ``reach_limit`` x its chain length from its hip (the body offset must not pull a leg straight)."""
    if height <= 0.0 or not planted.any():
        return final
    k = _small_rig(config)
    if _clearly_in_reach(k.reach_radii, _apply_list(final.tolist(), k.hips), feet.tolist(), planted.tolist()):
        return final
    hips = apply(final, config.hips[planted])
    f = feet[planted]
    limit = config.reach_limit * config.total_length[planted]
    dxy2 = np.sum((f[:, :2] - hips[:, :2]) ** 2, axis=1)
    ok = dxy2 < limit * limit
    if not ok.any():
        return final
    bound = f[ok, 2] + np.sqrt(limit[ok] ** 2 - dxy2[ok])
    excess = float(np.max(hips[ok, 2] - bound))
    if excess <= 0.0:
        return final
    out = np.array(final, copy=True)
    out[2, 3] -= min(excess, height)
    return out


def _clearly_in_reach(limits: list, hips: list, feet: list, planted: list) -> bool:
    """Whether ``_keep_in_reach`` certainly leaves the final body alone: every planted foot clearly beyond the reach
    radius across (it is not checked) or with its hip clearly below the reach sphere's top over the foot.
    Python floats (the reach radii ``reach_limit`` x chain length, the hips under the final body, feet rows,
    planted flags as lists), with margins far above the rounding differences to the numpy test (a doubtful leg:
    False)."""
    for (hx, hy, hz), (fx, fy, fz), p, limit in zip(hips, feet, planted, limits, strict=True):
        if not p:
            continue
        scale = 1e-9 * (1.0 + abs(hx) + abs(hy) + abs(hz) + abs(fx) + abs(fy) + abs(fz))
        dxy2 = (fx - hx) ** 2 + (fy - hy) ** 2
        room = limit * limit - dxy2
        if room <= -scale:
            continue  # clearly out of reach across: not a constraint
        if not (room > 1e3 * scale and hz - (fz + math.sqrt(room)) < -10.0 * scale):
            return False
    return True


# -- init / step ----------------------------------------------------------------------------------------

def init_state(config: WalkerConfig, body_matrix: np.ndarray, ground: Ground, time: float = 0.0) -> WalkerState:
    """Feet planted at their rest points projected straight down onto the ground (rest point kept where
    no ground is found), body offset settled at once, chains solved."""
    m = np.asarray(body_matrix, dtype=float)
    n = config.legs
    rest_w = apply(m, config.rest)
    above = np.full(n, config.ray_height)
    hit, pts, nrm = _cast_down(ground, rest_w, above, config.ray_height + config.max_ray_distance)
    feet = np.where(hit[:, None], pts, rest_w)
    normals = np.where(hit[:, None], nrm, UP)
    if n:
        # the same search a step does (slope limit, walls, ledges); a plain down-cast where it finds nothing
        ok, fp, fn, _ = _footholds(config, np.arange(n), rest_w, rest_w, apply(m, config.hips), ground)
        feet = np.where(ok[:, None], fp, feet)
        normals = np.where(ok[:, None], fn, normals)
    bp = dataclasses.replace(config.body_params, time_constant=0.0)
    h, tilt = body_mod.settle(bp, feet.tolist(), rest_w.tolist(), 0.0, (0.0, 0.0, 0.0), 1.0)
    final = body_mod.offset_body(h, tilt, m, m[:3, 3].tolist())
    if final is m:
        final = np.array(m, copy=True)
    res = _solve(config, final, feet)
    return WalkerState(
        time=float(time), feet=_frozen(feet), swing_start=_frozen(feet), swing_target=_frozen(feet),
        progress=_frozen(np.ones(n)), swing_duration=_frozen(config.step_duration),
        swing_apex=_frozen(config.step_height), normals=_frozen(normals), phase=0.0, cycle=0,
        lift_cycle=_frozen(gait.initial_lift_cycle(config.gait_params), np.int64), body_height=float(h),
        body_tilt=_frozen(tilt), joints=_frozen(res.positions), steps=_frozen(np.zeros(n), np.int64),
        ik_status=_frozen(res.status, np.int8), body_matrix=_frozen(final))


_INWARD = np.array([0.1, 0.2, 0.3, 0.45, 0.6, 0.75])  # aim -> hip (ledge search)
_OUTWARD = np.array([0.1, 0.2])  # aim -> past the aim


def _cast_many(ground: Ground, origins: np.ndarray, directions: np.ndarray, distance: np.ndarray):
    """One ground call for rays with per-ray lengths ``distance`` (hits farther away are dropped)."""
    if not len(origins):
        return np.zeros(0, bool), np.zeros((0, 3)), np.zeros((0, 3))
    hit, pts, nrm = ground(origins, directions, float(distance.max()))
    hit = np.asarray(hit, dtype=bool)
    pts = np.asarray(pts, dtype=float)
    nrm = np.asarray(nrm, dtype=float)
    along = np.einsum("ij,ij->i", pts - origins, directions)
    hit = hit & np.isfinite(pts).all(axis=1) & (along <= distance + 1e-12)
    return hit, pts, nrm


def _footholds(config: WalkerConfig, idx: np.ndarray, aim: np.ndarray, rest_w: np.ndarray,
               hip_landing: np.ndarray, ground: Ground, rest_landing: np.ndarray | None = None,
               start: np.ndarray | None = None):
    """``_footholds_gen`` of one rig run on its own (see there)."""
    return _run_casts([_footholds_gen(_search_of(config), idx, aim, rest_w, hip_landing, ground, rest_landing,
                                      start)])[0]


def _footholds_gen(search: _SearchLegs, idx: np.ndarray, aim: np.ndarray, rest_w: np.ndarray,
                   hip_landing: np.ndarray, ground: Ground, rest_landing: np.ndarray | None = None,
                   start: np.ndarray | None = None):
    """Footholds for lifting legs ``idx`` (rows of ``search``'s per-leg arrays and of the rest points ``rest_w``):
    aims (m,3), hips at landing (m,3), rest points at landing (m,3) or None, swing starts (m,3) or None (no swing:
    init). Returns (ok (m,), points (m,3), normals (m,3), apex (m,): the swing apex clearing the ground on the way,
    see ``_probe``).

    1. the aim, checked by ``_probe`` (a down-cast, the wall cast from the hip, the casts along the swing);
    2. where that fails (a miss, too steep, out of reach, behind a wall, over an obstacle the arc cannot
       clear), the first good one of, in this order: in front of the wall the aim is behind
       (``wall_margin`` before it); the shortened step toward the rest point (1/3, 2/3, all the way); the
       rest point at landing; with ``ledge_search``, inward from the aim toward the hip (a ledge nearer
       the body) and a little outward past the aim. Each is checked like the aim, casting only what it
       needs (``_first_good``). None: not ok (the leg stays planted).

    A generator (``_run_casts`` drives it): it yields its ground queries and receives their results, so
    the queries of many searches sharing a ground go out as one call."""
    good, pts, nrm, apex, wall, wall_pts, wall_nrm = yield from _probe(search, idx, aim, None, hip_landing, start,
                                                                       ground)
    if good.all():
        return good, pts, nrm, apex
    ok = good.copy()
    out_p = np.where(good[:, None], pts, 0.0)
    out_n = np.where(good[:, None], nrm, 0.0)
    out_a = np.where(good, apex, 0.0)
    retry = np.flatnonzero(~good)
    r = len(retry)
    a = aim[retry]
    across = a - hip_landing[retry]
    across[:, 2] = 0.0
    rest = rest_w[idx[retry]]
    yes = np.ones(r, dtype=bool)
    # off the wall along its (horizontal) normal, or back along the leg where it has none
    away = horizontal(wall_nrm[retry])
    back = -across / np.maximum(np.linalg.norm(across, axis=1), 1e-9)[:, None]
    away = np.where((np.linalg.norm(away, axis=1) > 1e-6)[:, None], normalize(away), back)
    front = wall_pts[retry] + away * search.wall_margin
    front[:, 2] = a[:, 2]
    groups = [(front, wall[retry])]
    groups += [(a + (rest - a) * f, yes) for f in _RETRY_FRACTIONS[1:]]
    if rest_landing is not None:
        groups.append((rest_landing[retry], yes))
    if search.ledge_search:
        groups += [(a - across * f, yes) for f in _INWARD]
        groups += [(a + across * f, yes) for f in _OUTWARD]
    k = len(groups)
    cand = np.stack([g[0] for g in groups], axis=1).reshape(r * k, 3)
    valid = np.stack([g[1] for g in groups], axis=1).reshape(r * k) & np.isfinite(cand).all(axis=1)
    found, p2, n2, a2 = yield from _first_good(search, idx, cand, np.repeat(retry, k), valid, k, hip_landing, start,
                                               ground)
    ok[retry] = found
    out_p[retry] = p2
    out_n[retry] = n2
    out_a[retry] = a2
    return ok, out_p, out_n, out_a


def _first_good(search: _SearchLegs, idx: np.ndarray, cand: np.ndarray, rows: np.ndarray, valid: np.ndarray, k: int,
                hip_landing: np.ndarray, start: np.ndarray | None, ground: Ground):
    """For each of ``len(cand) // k`` legs, the first good of its ``k`` candidates (rows ``rows`` of the lifting legs
    ``idx``; ``valid`` False: skipped) as ``_probe`` would judge them all, casting only what is needed: no ray for
    a candidate farther across from the hip than the reach radius; the down-casts of the others in one round; then,
    round by round, the wall and swing casts of each leg's first candidate whose down-cast was good, until one
    passes. Returns (found (r,), points (r,3), normals (r,3), apex (r,)), zeros where none is found."""
    hips = hip_landing[rows]
    radius = search.radius[idx[rows]]
    # the distance to a foothold straight below the candidate is at least this (a little slack for the hit's xy)
    d = cand[:, :2] - hips[:, :2]
    within = np.sqrt(np.einsum("ij,ij->i", d, d)) <= radius * (1.0 + 1e-9) + 1e-9
    sel = np.flatnonzero(valid & within)
    n = len(cand)
    r = n // k
    hit, pts, nrm = np.zeros(n, bool), np.zeros((n, 3)), np.zeros((n, 3))
    if len(sel):
        (h, p, q), = yield [(ground, "down", cand[sel] + search.ray_height * UP, _down_rays(len(sel)),
                             np.full(len(sel), search.cast_length))]
        hit[sel], pts[sel], nrm[sel] = h, p, q
    landing = (hit & (nrm[:, 2] >= search.cos_limit) & (np.linalg.norm(pts - hips, axis=1) <= radius)).reshape(r, k)
    found = np.zeros(r, bool)
    out_p, out_n, out_a = np.zeros((r, 3)), np.zeros((r, 3)), np.zeros(r)
    while landing.any():
        legs_left = np.flatnonzero(landing.any(axis=1))
        first = np.argmax(landing[legs_left], axis=1)
        at = legs_left * k + first
        good, _, _, apex, _, _, _ = yield from _probe(search, idx, cand[at], rows[at], hip_landing, start, ground,
                                                      down=(hit[at], pts[at], nrm[at]))
        done = legs_left[good]
        found[done] = True
        out_p[done], out_n[done], out_a[done] = pts[at[good]], nrm[at[good]], apex[good]
        landing[done] = False
        landing[legs_left[~good], first[~good]] = False
    return found, out_p, out_n, out_a


def _down_rays(n: int) -> np.ndarray:
    """(n,3) straight-down unit vectors (a new array per query: the ground may keep or change it)."""
    d = np.zeros((n, 3))
    d[:, 2] = -1.0
    return d


def _probe(search: _SearchLegs, idx: np.ndarray, cand: np.ndarray, rows: np.ndarray, hip_landing: np.ndarray,
           start: np.ndarray | None, ground: Ground, down: tuple | None = None):
    """Check candidate footholds ``cand`` (N,3) of the lifting legs ``idx[rows]`` (``rows`` index
    ``hip_landing`` (m,3) / ``start`` (m,3); None: one candidate per lifting leg), all in one round of ground
    calls:

    - a down-cast from ``ray_height`` above the candidate (``down``: its (hit, points, normals), already cast):
      it must hit a surface no steeper than ``slope_limit`` within ``reach_limit`` x the chain length of the
      hip at landing;
    - with ``ledge_search``, a horizontal cast from the hip at landing toward the candidate: a surface
      steeper than the slope limit in between (a wall) means the foothold lies behind or inside it;
    - with a swing ``start`` and ``clearance_samples`` > 0, down-casts along the swing
      (``swing.clearance_apex``): an obstacle the arc cannot clear even at ``max_apex`` rejects it (land
      before it instead).

    Returns (good (N,), points (N,3), normals (N,3), apex (N,) m, wall (N,) bool, wall points and wall
    normals (N,3)). A generator like ``_footholds_gen``."""
    n = len(cand)
    if rows is None:
        legs, hips, st = idx, hip_landing, start
    else:
        legs, hips, st = idx[rows], hip_landing[rows], None if start is None else start[rows]
    rh = search.ray_height
    ks = search.clearance_samples if start is not None else 0
    # the down-casts (the candidates' unless given, then those along the swings) in one call; the horizontal
    # casts (short, and not straight down: a heightfield marches them, so their own max_distance keeps that
    # cheap) in another
    if ks > 0:
        sp = swing.sample_points(st, cand, ks).reshape(-1, 3)
        above = (np.repeat(np.maximum(st[:, 2], cand[:, 2]), ks) - sp[:, 2]) + rh
        sp[:, 2] += above
        origins, dists = sp, above + 2.0 * search.max_ray_distance
        if down is None:
            origins = np.concatenate([cand + rh * UP, origins])
            dists = np.concatenate([np.full(n, search.cast_length), dists])
    elif down is None:
        origins, dists = cand + rh * UP, np.full(n, search.cast_length)
    else:
        origins = None
    requests = [] if origins is None else [(ground, "down", origins, _down_rays(len(origins)), dists)]
    side = None
    if search.ledge_search:
        across = cand - hips
        across[:, 2] = 0.0
        span = np.sqrt(np.einsum("ij,ij->i", across, across))
        side = np.flatnonzero(span > 1e-9)
        if len(side):
            requests.append((ground, "side", hips[side], across[side] / span[side, None], span[side]))
        else:
            side = None
    results = yield requests
    if down is None:
        hit_all, pts_all, nrm_all = results[0]
        hit, pts, nrm = hit_all[:n], pts_all[:n], nrm_all[:n]
        hit_along, z_along = hit_all[n:], pts_all[n:, 2]
    else:
        hit, pts, nrm = down
        if ks > 0:
            hit_along, z_along = results[0][0], results[0][1][:, 2]
    wall = np.zeros(n, dtype=bool)
    wall_pts = np.zeros((n, 3))
    wall_nrm = np.zeros((n, 3))
    if side is not None:
        w_hit, w_pts, w_nrm = results[-1]
        wall[side] = w_hit & (w_nrm[:, 2] < search.cos_limit)
        wall_pts[side] = w_pts
        wall_nrm[side] = w_nrm
    e = pts - hips
    good = hit & (nrm[:, 2] >= search.cos_limit) & (np.sqrt(np.einsum("ij,ij->i", e, e)) <= search.radius[legs])
    good &= ~wall
    apex = search.step_height[legs]
    if ks > 0:
        heights = np.where(hit_along, z_along, -np.inf).reshape(n, ks)
        target = np.where(hit[:, None], pts, cand)
        need = swing.clearance_apex(st, target, heights, apex, search.swing_curve[legs],
                                    margin=search.clearance_margin)
        cap = search.max_apex[legs]
        good &= need <= cap + 1e-12
        apex = np.minimum(need, cap)
    return good, pts, nrm, apex, wall, wall_pts, wall_nrm


def _run_casts(gens: list) -> list:
    """Drive foothold searches (``_footholds_gen``): each round, the ground queries of every search go out as
    one call per (ground, kind) (down-casts, horizontal casts), then each search gets its own rows back.
    Returns the searches' results in order."""
    if len(gens) == 1:  # one search: its queries go out as they are
        g = gens[0]
        try:
            requests = g.send(None)
            while True:
                requests = g.send([_cast_many(ground, o, d, dist) for ground, _, o, d, dist in requests])
        except StopIteration as stop:
            return [stop.value]
    out = [None] * len(gens)
    pending = []
    for i, g in enumerate(gens):
        try:
            pending.append((i, g, g.send(None)))
        except StopIteration as stop:
            out[i] = stop.value
    while pending:
        groups: dict = {}
        for slot, (_, _, requests) in enumerate(pending):
            for k, (ground, kind, o, d, dist) in enumerate(requests):
                groups.setdefault((id(ground), kind), (ground, []))[1].append((slot, k, o, d, dist))
        answers = [[None] * len(req) for _, _, req in pending]
        for ground, items in groups.values():
            if len(items) == 1:
                slot, k, o, d, dist = items[0]
                answers[slot][k] = _cast_many(ground, o, d, dist)
                continue
            hit, pts, nrm = _cast_many(ground, np.concatenate([it[2] for it in items]),
                                       np.concatenate([it[3] for it in items]),
                                       np.concatenate([it[4] for it in items]))
            at = 0
            for slot, k, o, _, _ in items:
                n = len(o)
                answers[slot][k] = (hit[at:at + n], pts[at:at + n], nrm[at:at + n])
                at += n
        nxt = []
        for (i, g, _), ans in zip(pending, answers, strict=True):
            try:
                nxt.append((i, g, g.send(ans)))
            except StopIteration as stop:
                out[i] = stop.value
        pending = nxt
    return out


# -- per-rig scalar helpers (Python floats: a rig's body is 3 numbers, numpy's per-call cost dominates) ------

_OFFSET_BITS = struct.Struct("4d").pack


def _same_offset(height: float, tilt, height0: float, tilt0) -> bool:
    """Whether body offset (height, tilt) is bit for bit (height0, tilt0) (``==`` would take -0.0 for 0.0)."""
    return _OFFSET_BITS(height, *tilt) == _OFFSET_BITS(height0, *tilt0)


def _apply_rows(mats: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points (n,3) each transformed by its own 4x4 matrix (n,4,4); elementwise, so a row's result does not
    depend on the other rows (one rig stepped alone or in a batch gives bit-identical numbers)."""
    r = mats[:, :3]
    return (r[:, :, 0] * points[:, 0:1] + r[:, :, 1] * points[:, 1:2]) + (r[:, :, 2] * points[:, 2:3] + r[:, :, 3])


# -- batches ----------------------------------------------------------------------------------------------

class WalkerBatch:
    """Several rigs stepped together (``step_many``): every rig's legs stacked, with a per-leg rig index.
    Build it once from the configs (it only reads them) and pass it to ``step_many`` every frame."""

    def __init__(self, configs: Sequence[WalkerConfig]):
        self.configs = tuple(configs)
        cfgs = self.configs
        R = len(cfgs)
        counts = np.array([c.legs for c in cfgs], dtype=np.int64)
        self.counts = counts
        self.starts = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self.slices = [slice(int(a), int(b)) for a, b in zip(self.starts[:-1], self.starts[1:], strict=True)]
        self.rig = np.repeat(np.arange(R), counts)
        self.legs = int(self.starts[-1])

        def cat(get, dtype=float, width=None):
            parts = [np.asarray(get(c), dtype=dtype) for c in cfgs]
            if not parts:
                return np.zeros((0,) if width is None else (0, width), dtype)
            return np.concatenate(parts)

        def per_leg(get, dtype=float):
            return np.repeat(np.array([get(c) for c in cfgs], dtype=dtype), counts)

        self.rest = cat(lambda c: c.rest, width=3)
        self.hips = cat(lambda c: c.hips, width=3)
        self.swing_curve = cat(lambda c: c.swing_curve, np.int8)
        self.total_length = cat(lambda c: c.total_length)
        self.step_height = cat(lambda c: c.step_height)
        self.max_apex = cat(lambda c: c.max_apex)
        self.search_legs: dict = {}  # _search_key -> _SearchLegs
        gp = [c.gait_params for c in cfgs]
        self.reach = cat(lambda c: c.gait_params.reach)
        self.phase_offsets = cat(lambda c: c.gait_params.phase_offsets)
        self.stretch_soft = cat(lambda c: c.gait_params.stretch_soft)
        self.stretch_hard = cat(lambda c: c.gait_params.stretch_hard)
        self.horizon = cat(lambda c: c.gait_params.horizon)
        self.settle_leg = per_leg(lambda c: c.gait_params.settle_threshold)
        self.adaptive = np.array([p.mode == gait.ADAPTIVE for p in gp], dtype=bool)
        self.adaptive_leg = np.repeat(self.adaptive, counts)
        self.standing_speed = np.array([p.standing_speed for p in gp], dtype=float)
        self.cycle_time = np.array([p.cycle_time for p in gp], dtype=float)
        self.stride_min = np.array([p.stride_min for p in gp], dtype=float)
        self.stride_max = np.array([p.stride_max for p in gp], dtype=float)
        self.trend_threshold = np.array([p.trend_threshold for p in gp], dtype=float)
        self.half_window_leg = per_leg(lambda c: 0.5 * (1.0 - c.gait_params.duty))
        self.empty = counts == 0
        # neighbour table in stacked leg indices, -1 -> the sentinel row ``legs`` (never airborne)
        k = max([c.neighbours.shape[1] for c in cfgs if c.legs] + [0])
        nb = np.full((self.legs, k), self.legs, dtype=np.int64)
        for c, a in zip(cfgs, self.starts[:-1], strict=True):
            t = np.asarray(c.neighbours, dtype=np.int64)
            if c.legs and t.size:
                nb[a:a + c.legs, : t.shape[1]] = np.where(t >= 0, t + a, self.legs)
        self.neighbours = nb
        self.max_airborne = np.array([p.max_airborne for p in gp], dtype=np.int64)
        self.max_air_hard = np.array([max(n - 1, 1) if n > 1 else n for n in counts.tolist()], dtype=np.int64)
        # FABRIK: rigs whose chains can share one solve (same settings and joint count)
        groups: dict = {}
        for r, c in enumerate(cfgs):
            if c.legs:
                groups.setdefault(_solve_key(c), []).append(r)
        self.solve_groups = list(groups.values())


def _solve_key(c: WalkerConfig) -> tuple:
    """Configs with equal keys can share one ``fabrik.solve`` (same IK settings and joint count)."""
    return (float(c.ik_tolerance), int(c.ik_iterations), int(c.ik_retry_iterations), c.chain_rest.shape[1],
            c.limits is None, c.limit_frame)


def _single_batch(config: WalkerConfig) -> WalkerBatch:
    return memo(config, "_batch", lambda: WalkerBatch([config]))


def step(config: WalkerConfig, state: WalkerState, inputs: BodyInput, dt: float, ground: Ground, *,
         solve: bool = True) -> WalkerState:
    """Advance the walk by ``dt`` seconds. Pure: returns a new state, never modifies ``state``.

    ``solve=False`` skips the IK: the state has ``joints`` / ``ik_status`` None and is otherwise
    bit-identical (the joints never feed back into the walk); ``solve_joints`` solves them later, many
    frames in one batch."""
    if 0 < config.legs <= _SMALL_LEGS:
        return _step_small(config, state, inputs, float(dt), ground, solve)
    return _step_batch(_single_batch(config), [state], [inputs], dt, [ground], solve)[0]


_BATCH_CACHE: list = []


def step_many(configs: Sequence[WalkerConfig] | WalkerBatch, states: Sequence[WalkerState],
              inputs: Sequence[BodyInput], dt: float, grounds: Sequence[Ground] | Ground, *,
              solve: bool = True) -> list[WalkerState]:
    """``step`` for many rigs at once: ``[step(c, s, i, dt, g) for ...]`` with the same results (everything
    bit-identical except ``joints``, within about 1e-14 m: all chains go through one ``fabrik.solve``, whose
    numpy batch path agrees with its per-chain path to that level), in one set of numpy calls.

    ``configs``: the rigs' configs, or a ``WalkerBatch`` built from them once (faster: a list of configs is
    stacked on first use and reused while the same configs are passed). ``grounds``: one ground for all
    rigs or one per rig; rigs sharing a ground object share its ray batches (one call per ground and
    kind of cast per foothold-search round). ``solve=False``: as in ``step``."""
    batch = _as_batch(configs)
    R = len(batch.configs)
    if len(states) != R or len(inputs) != R:
        raise ValueError(f"step_many: {R} configs, {len(states)} states, {len(inputs)} inputs")
    if callable(grounds):
        grounds = [grounds] * R
    elif len(grounds) != R:
        raise ValueError(f"step_many: {R} configs but {len(grounds)} grounds")
    if not R:
        return []
    return _step_batch(batch, list(states), list(inputs), dt, list(grounds), solve)


def _as_batch(configs: Sequence[WalkerConfig] | WalkerBatch) -> WalkerBatch:
    """The WalkerBatch of these configs: the given one, a cached one built for the same config objects, or a
    new one (cached)."""
    if isinstance(configs, WalkerBatch):
        return configs
    configs = tuple(configs)
    for b in _BATCH_CACHE:
        if len(b.configs) == len(configs) and all(x is y for x, y in zip(b.configs, configs, strict=True)):
            return b
    batch = WalkerBatch(configs)
    _BATCH_CACHE[:] = [batch, *_BATCH_CACHE[:3]]
    return batch


# -- one small rig in Python floats (``step``'s fast path) -------------------------------------------------
#
# Two drivers walk the same rules: ``_step_batch`` (any number of rigs, their legs stacked in numpy arrays) and,
# for one rig of a few legs, ``_step_small`` below, whose per-leg bookkeeping (advancing swings, rest points, hips,
# which rigs may lift: ``_plan_small`` / ``_plan_batch``) is done on Python lists because numpy's per-call cost
# (~1 us) would be most of its work. The rules themselves exist once and both drivers call them: the planner
# (``gait.plan_floats`` via ``_lift``), the foothold search (``_footholds_gen``: numpy, all lifting legs of all
# rigs sharing a ground in one search), the swing (``swing.point``), the body offset (``body.settle``,
# ``body.offset_body``) and FABRIK (``_solve``). The drivers' states are bit-identical (test_walker_batch compares
# step with step_many, test_walker_small whole walks of both drivers); ``_SMALL_LEGS = 0`` sends every rig through
# ``_step_batch``.

_SMALL_LEGS = 16  # rigs up to this many legs take the float path


class _SmallRig:
    """Per-config constants of the small path as Python floats and lists."""

    def __init__(self, c: WalkerConfig):
        gp = c.gait_params
        self.rest = c.rest.tolist()
        self.hips = c.hips.tolist()
        self.reach = gp.reach.tolist()
        self.offsets = gp.phase_offsets.tolist()
        self.soft = gp.stretch_soft.tolist()
        self.hard = gp.stretch_hard.tolist()
        self.horizon = gp.horizon.tolist()
        self.nested = gait._plan_floats_params(gp).nested  # soft radius inside the hard one (see there)
        self.settle = float(gp.settle_threshold)
        self.half_window = 0.5 * (1.0 - gp.duty)
        self.adaptive = gp.mode == gait.ADAPTIVE
        self.standing_speed = float(gp.standing_speed)
        self.cycle_time, self.stride_min, self.stride_max = gp.cycle_time, gp.stride_min, gp.stride_max
        self.trend_threshold = float(gp.trend_threshold)
        self.neighbours = [frozenset(j for j in row if j >= 0) for row in c.neighbours.tolist()]
        self.max_airborne = gp.max_airborne
        n = c.legs
        self.max_air_hard = max(n - 1, 1) if n > 1 else n
        self.body_params = c.body_params
        self.curves = c.swing_curve.tolist()
        self.reach_radii = (c.reach_limit * c.total_length).tolist()  # _clearly_in_reach
        self.last = None  # (state, its _STATE_LISTS) of the last state ``_step_small`` made for this config


# the state arrays ``_step_small`` reads as Python lists, in this order
_STATE_LISTS = ("progress", "swing_duration", "swing_start", "swing_target", "swing_apex", "normals", "steps", "feet",
                "lift_cycle", "body_tilt")


def _state_lists(k: _SmallRig, state: WalkerState) -> list:
    """``state``'s ``_STATE_LISTS`` arrays as lists (shared: copy one before changing it). The state ``_step_small``
    made last for this config keeps the lists it was made from, so walking on from it skips ten conversions; any
    other state is converted. Only the time is saved: the lists equal the arrays whichever way they come."""
    last = k.last
    if last is not None and last[0] is state:
        return last[1]
    return [getattr(state, name).tolist() for name in _STATE_LISTS]


def _with_rows(array: np.ndarray, changed: list, rows: list) -> np.ndarray:
    """A read-only copy of ``array`` with its rows ``changed`` set from ``rows`` (all the rows, as lists)."""
    out = array.copy()
    for i in changed:
        out[i] = rows[i]
    out.setflags(write=False)
    return out


def _small_rig(config: WalkerConfig) -> _SmallRig:
    """The config's per-leg values as lists, built once: for rigs of any size (the batch path plans a lifting rig
    and updates its body in floats too), not only those ``_step_small`` walks."""
    return memo(config, "_small", lambda: _SmallRig(config))


def _apply_list(m, points) -> list:
    """``_apply_rows`` for one matrix (rows ``m``, nested lists) and points [[x, y, z], ...]."""
    (a0, a1, a2, a3), (b0, b1, b2, b3), (c0, c1, c2, c3) = m[0], m[1], m[2]
    return [[(a0 * x + a1 * y) + (a2 * z + a3), (b0 * x + b1 * y) + (b2 * z + b3), (c0 * x + c1 * y) + (c2 * z + c3)]
            for x, y, z in points]




def _lift(cfg: WalkerConfig, rest_w: list, feet_plan: list, air: list, origin, v, w, dt: float,
                phase: float, cycle: int, lift_cycle: list, hips_est: list, hip_vel: list):
    """``gait.plan_floats`` for one rig (lists in; ``phase``, ``cycle``, ``lift_cycle``: the state's) and,
    when it lifts legs, what their foothold search needs: (phase, cycle, the plan's lift cycles (a new list, or
    None: no lift), lifting legs, their durations, aims, hips at landing and rest points at landing)."""
    lift, target, duration, phase, cycle, lift_cycle = gait.plan_floats(
        cfg.gait_params, rest_w, feet_plan, air, origin, v, w, dt, phase, cycle, lift_cycle, hips_est, hip_vel)
    idx = [i for i, x in enumerate(lift) if x]
    if not idx:
        return phase, cycle, None, idx, [], [], [], []
    vx, vy, vz = v
    wx, wy, wz = w
    ox, oy, oz = origin
    dur, hip_landing, rest_landing = [], [], []
    for i in idx:
        du = duration[i]
        hx, hy, hz = hips_est[i]
        hvx, hvy, hvz = hip_vel[i]
        hip_landing.append([hx + hvx * du, hy + hvy * du, hz + hvz * du])
        rx, ry, rz = rest_w[i]
        bx, by, bz = rx - ox, ry - oy, rz - oz
        rest_landing.append([rx + (vx + (wy * bz - wz * by)) * du, ry + (vy + (wz * bx - wx * bz)) * du,
                             rz + (vz + (wx * by - wy * bx)) * du])
        dur.append(du)
    return phase, cycle, lift_cycle, idx, dur, [target[i] for i in idx], hip_landing, rest_landing


def _plan_small(k: _SmallRig, rest_w, feet_plan, air, origin, v, w, dt, phase, cycle, lift_cycle, hips_est,
                hip_vel):
    """``_plan_batch`` for one small rig in Python floats: (maybe lift, new phase, new cycle)."""
    ox, oy, oz = origin
    vx, vy, _ = v
    wx, wy, wz = w
    sqrt = math.sqrt
    n = len(rest_w)
    # per leg: rest point velocity (ux, uy) and its speed, displacement from rest in reaches (dx, dy)
    U, speeds, dxs, dys = [], [], [], []
    speed = -math.inf if n else 0.0
    for (rx, ry, rz), (fx, fy, _), reach in zip(rest_w, feet_plan, k.reach, strict=True):
        bx, by, bz = rx - ox, ry - oy, rz - oz
        ux = vx + (wy * bz - wz * by)
        uy = vy + (wz * bx - wx * bz)
        U.append((ux, uy))
        s = sqrt(ux * ux + uy * uy)
        speeds.append(s)
        if s > speed:
            speed = s
        dxs.append((rx - fx) / reach)
        dys.append((ry - fy) / reach)
    standing = speed < k.standing_speed
    clocked = not standing and not k.adaptive
    new_phase = phase + 0.0
    if clocked:
        stride = min(max(speed * k.cycle_time, k.stride_min), k.stride_max)
        period = stride / speed
        new_phase = phase + min(dt / period, 0.999)
    wrap = math.floor(new_phase)
    new_phase = new_phase - wrap
    new_cycle = cycle + wrap
    if not n:
        return False, new_phase, new_cycle
    # maybe = ((a candidate with no neighbour in the air and n_air < max_airborne) or a critical leg) and
    # n_air < max_air_hard, decided with the cheap checks first and the over-stretch times last
    n_air = sum(air)
    if n_air >= k.max_air_hard:
        return False, new_phase, new_cycle
    free = n_air < k.max_airborne
    up = {i for i in range(n) if air[i]}
    nb_air = [not up.isdisjoint(nb) for nb in k.neighbours] if up else [False] * n
    behind = [False] * n
    helps = []  # planted legs displaced past the settle threshold: a step would move them
    settle = k.settle
    for i in range(n):
        if air[i]:
            continue
        dx, dy = dxs[i], dys[i]
        ux, uy = U[i]
        dn = sqrt(dx * dx + dy * dy)
        behind[i] = b = dx * ux + dy * uy >= 0.0
        c = (dn > 1.0 and b) or (standing and dn > settle)
        if clocked and not c:
            local = (new_phase - k.offsets[i]) % 1.0
            leg_cycle = new_cycle + math.floor(new_phase - k.offsets[i])
            c = local < k.half_window and leg_cycle > lift_cycle[i]
        if c and free and not nb_air[i]:
            return True, new_phase, new_cycle
        if dn > settle:
            helps.append(i)
    if free and not standing and k.adaptive:
        margin = 1e-9 * (1.0 + k.trend_threshold)
        tx = ty = lag_sum = 0.0
        lags = []
        for dx, dy, (ux, uy), nu in zip(dxs, dys, U, speeds, strict=True):
            # airborne legs count too (their displacement is toward the swing target); max(nu, 1e-12) is nu here
            lag = dx * (ux / nu) + dy * (uy / nu) if nu > 1e-12 else dx * 0.0 + dy * 0.0
            tx += dx
            ty += dy
            lag_sum += lag
            lags.append(lag)
        t_len = sqrt(tx * tx + ty * ty)
        big_t = t_len > k.trend_threshold - margin
        big_l = lag_sum > k.trend_threshold - margin
        if big_t or big_l:
            for i in range(n):
                if air[i] or nb_air[i] or not behind[i]:
                    continue
                dx, dy = dxs[i], dys[i]
                dn = sqrt(dx * dx + dy * dy)
                if (big_t and dx * tx + dy * ty > -(1e-9 * dn * t_len)) or (big_l and lags[i] > 0.0):
                    return True, new_phase, new_cycle
    # over-stretch prediction: a critical leg lifts past every rule but max_air_hard, a due one like a candidate
    for i in helps:
        hx, hy, hz = hips_est[i]
        fx, fy, fz = feet_plan[i]
        hvx, hvy, hvz = hip_vel[i]
        ax, ay, az = hx - fx, hy - fy, hz - fz
        if gait.leaves_within(ax, ay, az, hvx, hvy, hvz, k.soft[i], k.horizon[i] + dt):
            if free and not nb_air[i]:
                return True, new_phase, new_cycle  # due or critical: either lifts
        elif k.nested[i]:
            continue  # not due: then not critical either (the hard radius is farther, dt sooner)
        if gait.leaves_within(ax, ay, az, hvx, hvy, hvz, k.hard[i], dt):
            return True, new_phase, new_cycle
    return False, new_phase, new_cycle


def _step_small(cfg: WalkerConfig, state: WalkerState, inputs: BodyInput, dt: float, ground: Ground,
                solve: bool) -> WalkerState:
    """``_step_batch`` for one rig of at most ``_SMALL_LEGS`` legs, bit-identical (see above)."""
    k = _small_rig(cfg)
    m = np.asarray(inputs.matrix, dtype=float)
    v = np.asarray(inputs.velocity, dtype=float)
    w = np.asarray(inputs.angular_velocity, dtype=float)
    ml = m.tolist()
    vl, wl = v.tolist(), w.tolist()
    origin = (ml[0][3], ml[1][3], ml[2][3])
    rest_w = _apply_list(ml, k.rest)

    # 1. advance swings
    lists = _state_lists(k, state)
    s_progress, s_duration, s_start, s_target, s_apex, s_normals, s_steps, s_feet, s_lift_cycle_l, s_tilt = lists
    progress = [min(p + dt / d, 1.0) if p < 1.0 else 1.0 for p, d in zip(s_progress, s_duration, strict=True)]
    air = [p < 1.0 for p in progress]
    feet_plan = [t if a else f for t, f, a in zip(s_target, s_feet, air, strict=True)]
    feet_now = s_feet
    if any(p < 1.0 and not a for p, a in zip(s_progress, air, strict=True)):  # landed exactly on their targets
        feet_now = [t if p < 1.0 and not a else f for t, f, p, a in zip(s_target, s_feet, s_progress, air,
                                                                        strict=True)]

    # 2. plan
    est = body_mod.offset_body(state.body_height, s_tilt, m, origin)
    hips_est = _apply_list(ml if est is m else est.tolist(), k.hips)
    vx, vy, vz = vl
    wx, wy, wz = wl
    ox, oy, oz = origin
    hip_vel = []
    for hx, hy, hz in hips_est:
        bx, by, bz = hx - ox, hy - oy, hz - oz
        hip_vel.append([vx + (wy * bz - wz * by), vy + (wz * bx - wx * bz), vz + (wx * by - wy * bx)])
    s_lift_cycle = state.lift_cycle
    maybe, phase, cycle = _plan_small(k, rest_w, feet_plan, air, origin, vl, wl, dt, state.phase, state.cycle,
                                      s_lift_cycle_l, hips_est, hip_vel)
    lift_cycle, swing_start, swing_target = s_lift_cycle, state.swing_start, state.swing_target
    duration, apex, normals, steps = state.swing_duration, state.swing_apex, state.normals, state.steps
    lift_cycle_l, ss, tg, du, ap, nr, sp = s_lift_cycle_l, s_start, s_target, s_duration, s_apex, s_normals, s_steps
    if maybe:
        phase, cycle, plan_lift_cycle, idx, dur, aims, hip_landing, rest_landing = _lift(
            cfg, rest_w, feet_plan, air, origin, vl, wl, dt, state.phase, state.cycle, s_lift_cycle_l, hips_est,
            hip_vel)
        if idx:
            found = _footholds(cfg, np.array(idx, dtype=np.intp), np.array(aims), np.array(rest_w),
                               np.array(hip_landing), ground, np.array(rest_landing),
                               start=np.array([feet_now[i] for i in idx]))
            ok, pts, nrm, apx = (a.tolist() for a in found)
            if not all(ok):
                for i, found in zip(idx, ok, strict=True):
                    if not found:
                        plan_lift_cycle[i] = s_lift_cycle_l[i]
            if plan_lift_cycle != s_lift_cycle_l:  # unchanged lift cycles keep the state's array
                lift_cycle, lift_cycle_l = _frozen(plan_lift_cycle, np.int64), plan_lift_cycle
            if any(ok):
                ss, tg, du, ap, nr, sp = list(ss), list(tg), list(du), list(ap), list(nr), list(sp)
                lifted = []
                for j, i in enumerate(idx):
                    if ok[j]:
                        ss[i], tg[i], du[i], ap[i], nr[i] = feet_now[i], pts[j], dur[j], apx[j], nrm[j]
                        sp[i] += 1
                        progress[i] = 0.0
                        air[i] = True
                        lifted.append(i)
                swing_start, swing_target, duration, apex, normals, steps = (
                    _with_rows(a, lifted, rows) for a, rows in ((swing_start, ss), (swing_target, tg), (duration, du),
                                                               (apex, ap), (normals, nr), (steps, sp)))

    # 3. feet in the air follow their arcs; planted feet are copied bit-for-bit
    feet = feet_now
    for i, p in enumerate(progress):
        if 0.0 < p < 1.0:
            if feet is feet_now:
                feet = list(feet_now)
            feet[i] = swing.point(ss[i], tg[i], p, ap[i], k.curves[i])

    # 4. body offset from the planted feet
    planted = [not a for a in air]
    fp = [f for f, p in zip(feet, planted, strict=True) if p]
    rp = [r for r, p in zip(rest_w, planted, strict=True) if p]
    h, tilt = body_mod.settle(k.body_params, fp, rp, state.body_height, s_tilt, dt)
    settled = _same_offset(h, tilt, state.body_height, s_tilt)  # last frame's offset again: the final body is est
    final = est if settled else body_mod.offset_body(h, tilt, m, origin)
    if final is m:
        final = np.array(final, copy=True)
    feet_a = state.feet if feet is s_feet else np.array(feet)
    planted_a = None
    if h > 0.0 and fp:
        hips = hips_est if settled else _apply_list(final.tolist(), k.hips)
        if not _clearly_in_reach(k.reach_radii, hips, feet, planted):
            planted_a = np.array(planted)
            final = _keep_in_reach(cfg, final, feet_a, planted_a, h)

    # 5. legs
    joints = status = None
    if solve:
        if planted_a is None:
            planted_a = np.array(planted)
        res = _solve(cfg, final, feet_a, planted_a)
        joints = _frozen(res.positions)
        status = _frozen(res.status, np.int8)
    if feet_a is not state.feet:
        feet_a.setflags(write=False)
    final.setflags(write=False)  # always a new array here (never ``m``)
    if progress == s_progress:
        progress, progress_a = s_progress, state.progress
    else:
        progress_a = _frozen(progress)
    new = _new_state(
        time=state.time + dt, feet=feet_a, swing_start=swing_start, swing_target=swing_target, progress=progress_a,
        swing_duration=duration, swing_apex=apex, normals=normals, phase=float(phase), cycle=int(cycle),
        lift_cycle=lift_cycle, body_height=float(h), body_tilt=_frozen(tilt), joints=joints, steps=steps,
        ik_status=status, body_matrix=final)
    k.last = (new, [progress, du, ss, tg, ap, nr, sp, feet, lift_cycle_l, tilt])  # in _STATE_LISTS' order
    return new


def _gather(states, name):
    if len(states) == 1:
        return getattr(states[0], name)
    return np.concatenate([getattr(s, name) for s in states])


def _plan_batch(b: WalkerBatch, states, rest_w, feet_plan, air, origin_l, v_l, w_l, vel_r, dt, lift_cycle,
                hips_est, hip_vel):
    """Which rigs may lift a leg this frame, and the gait clock of all of them.

    The checks mirror ``gait.plan``'s first round exactly (same operations, row by row): a rig none of whose
    legs is an emergency, settle, trend, phase, due or critical candidate lifts nothing, and its plan is
    (no lift, the new phase / cycle, lift cycles unchanged) with no call to ``gait.plan``. The trend sums
    are compared with a margin (their summation order differs), erring toward calling ``gait.plan``.
    Returns (maybe (R,) bool, new_phase (R,), new_cycle (R,) int)."""
    R = len(states)
    ri = b.rig
    u = horizontal(v_l + cross(w_l, rest_w - origin_l))
    speed_i = np.linalg.norm(u, axis=1)
    speed = np.zeros(R)
    if b.legs:
        speed = np.full(R, -np.inf)
        np.maximum.at(speed, ri, speed_i)
        speed[b.empty] = 0.0
    standing = speed < b.standing_speed
    phase = np.array([s.phase for s in states], dtype=float)
    cycle = np.array([s.cycle for s in states], dtype=np.int64)
    clocked = ~standing & ~b.adaptive
    if clocked.any():
        with np.errstate(all="ignore"):
            stride = np.minimum(np.maximum(speed * b.cycle_time, b.stride_min), b.stride_max)
            period = stride / speed
            dphase = np.where(clocked, np.minimum(dt / period, 0.999), 0.0)
        new_phase = phase + dphase
    else:
        new_phase = phase + 0.0
    wrap = np.floor(new_phase)
    new_phase = new_phase - wrap
    new_cycle = cycle + wrap.astype(np.int64)
    if not b.legs:
        return np.zeros(R, bool), new_phase, new_cycle
    planted = ~air
    d = horizontal(rest_w - feet_plan) / b.reach[:, None]
    dn = np.linalg.norm(d, axis=1)
    behind = np.einsum("ij,ij->i", d, u) >= 0.0
    standing_l = standing[ri]
    cand = planted & (dn > 1.0) & behind
    cand |= planted & standing_l & (dn > b.settle_leg)
    if clocked.any():
        ph_l = new_phase[ri]
        local = np.mod(ph_l - b.phase_offsets, 1.0)
        leg_cycle = new_cycle[ri] + np.floor(ph_l - b.phase_offsets).astype(np.int64)
        cand |= planted & clocked[ri] & (local < b.half_window_leg) & (leg_cycle > lift_cycle)
    t_soft, t_hard = gait.time_to_leave(hips_est - feet_plan, hip_vel, b.stretch_soft, b.stretch_hard)
    helps = planted & (dn > b.settle_leg)
    critical = helps & (t_hard <= dt)
    cand |= helps & (t_soft <= b.horizon + dt)
    trending = ~standing & b.adaptive
    if trending.any():
        margin = 1e-9 * (1.0 + b.trend_threshold)
        tx = np.bincount(ri, weights=d[:, 0], minlength=R)
        ty = np.bincount(ri, weights=d[:, 1], minlength=R)
        lag = np.einsum("ij,ij->i", d, normalize(u))
        lag_sum = np.bincount(ri, weights=lag, minlength=R)
        big_t = (trending & (np.sqrt(tx * tx + ty * ty) > b.trend_threshold - margin))[ri]
        big_l = (trending & (lag_sum > b.trend_threshold - margin))[ri]
        # gait.plan's candidates: along the trend (d . T > 0, with slack for the summation order) or lagging
        along = d[:, 0] * tx[ri] + d[:, 1] * ty[ri]
        slack = 1e-9 * dn * np.sqrt(tx * tx + ty * ty)[ri]
        cand |= planted & behind & ((big_t & (along > -slack)) | (big_l & (lag > 0.0)))
    # gait.plan's first round: a candidate lifts only with no neighbour in the air (critical legs override
    # that), below max_airborne (critical legs may pass it) and below the hard limit (never all legs up)
    if b.neighbours.shape[1]:
        air_ext = np.append(air, False)
        cand &= ~air_ext[b.neighbours].any(axis=1)
    n_air = np.bincount(ri, weights=air, minlength=R)
    crit_rig = np.bincount(ri, weights=critical, minlength=R) > 0
    any_cand = np.bincount(ri, weights=cand, minlength=R) > 0
    maybe = (any_cand & (n_air < b.max_airborne)) | crit_rig
    maybe &= n_air < b.max_air_hard
    return maybe, new_phase, new_cycle


def _search_lifts(b: WalkerBatch, lifts: list, rest_w: np.ndarray, feet_now: np.ndarray, grounds: list):
    """The foothold searches of every lifting leg of every rig: rigs with the same search settings on the same ground
    share one search (their legs stacked, one ground call per kind of cast and round), all searches driven together.
    ``lifts``: (rig, its lifting legs, durations, aims, hips at landing, rest points at landing) per rig. Yields
    (stacked leg indices, durations, (ok, points, normals, apex)) per search."""
    groups: dict = {}
    for r, idx, dur, aims, hip_landing, rest_landing in lifts:
        key = (_search_key(b.configs[r]), id(grounds[r]))
        groups.setdefault(key, (b.configs[r], grounds[r], []))[2].append((int(b.starts[r]) + idx, dur, aims,
                                                                          hip_landing, rest_landing))
    parts, gens = [], []
    for cfg, ground, members in groups.values():
        legs, dur, aims, hip_landing, rest_landing = (
            x[0] if len(members) == 1 else np.concatenate(x) for x in zip(*members, strict=True))
        parts.append((legs, dur))
        gens.append(_footholds_gen(_search_legs(b, cfg), legs, aims, rest_w, hip_landing, ground, rest_landing,
                                   start=feet_now[legs]))
    for (legs, dur), found in zip(parts, _run_casts(gens), strict=True):
        yield legs, dur, found


def _search_key(c: WalkerConfig) -> tuple:
    """Configs with equal keys search footholds with the same settings (their legs can share one search)."""
    return (float(c.ray_height), float(c.max_ray_distance), float(c.slope_limit), float(c.reach_limit),
            bool(c.ledge_search), float(c.wall_margin), int(c.clearance_samples), float(c.clearance_margin))


class _SearchLegs:
    """What the foothold search (``_footholds_gen``) reads: the search settings of one config and per-leg arrays of
    the legs it searches for (one rig's, or every rig's of a batch, stacked), computed once."""

    def __init__(self, c: WalkerConfig, legs):
        for name in ("ray_height", "max_ray_distance", "ledge_search", "wall_margin", "clearance_samples",
                     "clearance_margin"):
            setattr(self, name, getattr(c, name))
        self.cos_limit = float(np.cos(c.slope_limit)) - 1e-12
        self.cast_length = self.ray_height + self.max_ray_distance
        self.radius = c.reach_limit * np.asarray(legs.total_length, dtype=float)
        self.step_height = np.asarray(legs.step_height, dtype=float)
        self.max_apex = np.asarray(legs.max_apex, dtype=float)
        self.swing_curve = np.asarray(legs.swing_curve)


def _search_legs(b: WalkerBatch, c: WalkerConfig) -> _SearchLegs:
    """The search of config ``c``'s settings over batch ``b``'s stacked legs."""
    key = _search_key(c)
    found = b.search_legs.get(key)
    if found is None:
        found = b.search_legs[key] = _SearchLegs(c, b)
    return found


def _search_of(c: WalkerConfig) -> _SearchLegs:
    """The search of one rig."""
    return memo(c, "_search", lambda: _SearchLegs(c, c))


def _step_batch(b: WalkerBatch, states: list, inputs: list, dt: float, grounds: list, solve: bool = True) -> list:
    R = len(states)
    cfgs = b.configs
    ri = b.rig
    sl = b.slices
    dt = float(dt)
    ms = [np.asarray(x.matrix, dtype=float) for x in inputs]
    vs = [np.asarray(x.velocity, dtype=float) for x in inputs]
    ws = [np.asarray(x.angular_velocity, dtype=float) for x in inputs]
    if R == 1:
        mats = ms[0][None]
        vel_r, ang_r = vs[0][None], ws[0][None]
    else:
        mats, vel_r, ang_r = np.array(ms), np.array(vs), np.array(ws)
    mats_l = mats[ri]
    origin_l = mats_l[:, :3, 3]
    v_l, w_l = vel_r[ri], ang_r[ri]
    rest_w = _apply_rows(mats_l, b.rest)

    # 1. advance swings
    s_progress = _gather(states, "progress")
    s_target = _gather(states, "swing_target")
    s_feet = _gather(states, "feet")
    was_air = s_progress < 1.0
    progress = np.where(was_air, np.minimum(s_progress + dt / _gather(states, "swing_duration"), 1.0), 1.0)
    air = progress < 1.0
    feet_plan = np.where(air[:, None], s_target, s_feet)
    landed = was_air & ~air
    feet_now = np.where(landed[:, None], s_target, s_feet) if landed.any() else s_feet

    # 2. plan; the hips under this frame's body with last frame's offset, for the over-stretch prediction
    origins = [m[:3, 3].tolist() for m in ms]
    body_est = [body_mod.offset_body(s.body_height, s.body_tilt.tolist(), m, o) for s, m, o in zip(states, ms, origins,
                                                                                            strict=True)]
    est = body_est[0][None] if R == 1 else np.array(body_est)
    hips_est = _apply_rows(est[ri], b.hips)
    hip_vel = v_l + cross(w_l, hips_est - origin_l)
    s_lift_cycle = _gather(states, "lift_cycle")
    maybe, new_phase, new_cycle = _plan_batch(b, states, rest_w, feet_plan, air, origin_l, v_l, w_l, vel_r, dt,
                                              s_lift_cycle, hips_est, hip_vel)
    phases = new_phase.tolist()
    cycles = new_cycle.tolist()
    lift_cycle = s_lift_cycle
    swing_start, swing_target = _gather(states, "swing_start"), s_target
    duration, apex = _gather(states, "swing_duration"), _gather(states, "swing_apex")
    normals, steps = _gather(states, "normals"), _gather(states, "steps")
    lifts = []  # per rig that lifts: (rig, its lifting legs, their durations, aims, hips and rest points at landing)
    for r in np.flatnonzero(maybe).tolist():
        cfg, st, s, m = cfgs[r], states[r], sl[r], ms[r]
        origin = m[:3, 3]
        phases[r], cycles[r], plan_lift_cycle, idx, dur, aims, hip_landing, rest_landing = _lift(
            cfg, rest_w[s].tolist(), feet_plan[s].tolist(), air[s].tolist(), origin.tolist(), vs[r].tolist(),
            ws[r].tolist(), dt, st.phase, st.cycle, st.lift_cycle.tolist(), hips_est[s].tolist(), hip_vel[s].tolist())
        if not idx:
            continue
        if lift_cycle is s_lift_cycle:
            lift_cycle = np.array(s_lift_cycle, copy=True)
        lift_cycle[s] = plan_lift_cycle
        lifts.append((r, np.array(idx, dtype=np.intp), np.array(dur), np.array(aims), np.array(hip_landing),
                      np.array(rest_landing)))
    if lifts:
        progress = progress.copy()
        swing_start, swing_target = np.array(swing_start, copy=True), np.array(swing_target, copy=True)
        duration, apex = np.array(duration, copy=True), np.array(apex, copy=True)
        normals, steps = np.array(normals, copy=True), np.array(steps, copy=True)
        for legs, dur, (ok, pts, nrm, apx) in _search_lifts(b, lifts, rest_w, feet_now, grounds):
            cancelled = legs[~ok]
            if len(cancelled):
                lift_cycle[cancelled] = s_lift_cycle[cancelled]
            legs, dur = legs[ok], dur[ok]
            if len(legs):
                swing_start[legs] = feet_now[legs]
                swing_target[legs] = pts[ok]
                duration[legs] = dur
                apex[legs] = apx[ok]
                normals[legs] = nrm[ok]
                steps[legs] += 1
                progress[legs] = 0.0
        air = progress < 1.0

    # 3. feet in the air follow their arcs; planted feet are copied bit-for-bit
    feet = feet_now
    moving = np.flatnonzero(air & (progress > 0.0))
    if len(moving):
        feet = np.array(feet_now, copy=True)
        feet[moving] = [swing.point(*leg) for leg in zip(
            swing_start[moving].tolist(), swing_target[moving].tolist(), progress[moving].tolist(),
            apex[moving].tolist(), b.swing_curve[moving].tolist(), strict=True)]

    # 4. body offset from the planted feet
    planted = ~air
    heights, tilts, finals = [], [], []
    feet_l, rest_l, planted_l = feet.tolist(), rest_w.tolist(), planted.tolist()
    for r in range(R):
        cfg, st, s = cfgs[r], states[r], sl[r]
        p = planted[s]
        on = planted_l[s]
        h, tilt = body_mod.settle(_small_rig(cfg).body_params, [f for f, x in zip(feet_l[s], on, strict=True) if x],
                                     [f for f, x in zip(rest_l[s], on, strict=True) if x], st.body_height,
                                     st.body_tilt.tolist(), dt)
        final = body_mod.offset_body(h, tilt, ms[r], origins[r])
        if final is ms[r]:
            final = np.array(final, copy=True)
        heights.append(h)
        tilts.append(tilt)
        finals.append(_keep_in_reach(cfg, final, feet[s], p, h))

    # 5. legs
    if solve:
        joints, status = _solve_rigs(b, finals, feet, planted)
    else:
        joints = status = [None] * R
    out = []
    # one read-only copy of each stacked array; the rigs' states hold views of it
    big = [_frozen(a, a.dtype) for a in (feet, swing_start, swing_target, progress, duration, apex, normals,
                                          lift_cycle, steps)]
    parts = [big] if R == 1 else [[a[s] for a in big] for s in sl]
    for r in range(R):
        f, ss, stt, pr, du, ap, nr, lc, sp = parts[r]
        out.append(_new_state(
            time=states[r].time + dt, feet=f, swing_start=ss, swing_target=stt, progress=pr, swing_duration=du,
            swing_apex=ap, normals=nr, phase=float(phases[r]), cycle=int(cycles[r]), lift_cycle=lc,
            body_height=float(heights[r]), body_tilt=_frozen(tilts[r]), joints=joints[r], steps=sp,
            ik_status=status[r], body_matrix=_frozen(finals[r])))
    return out


def _solve_rigs(b: WalkerBatch, finals: list, feet: np.ndarray, planted: np.ndarray):
    """FABRIK for every rig: rigs with the same IK settings and joint count share one ``fabrik.solve``."""
    R = len(finals)
    joints, status = [None] * R, [None] * R
    for r in range(R):
        if not b.configs[r].legs:
            joints[r] = _frozen(np.zeros((0, b.configs[r].chain_rest.shape[1], 3)))
            status[r] = _frozen(np.zeros(0, np.int8), np.int8)
    for rigs in b.solve_groups:
        if len(rigs) == 1:
            r = rigs[0]
            s = b.slices[r]
            res = _solve(b.configs[r], finals[r], feet[s], planted[s])
            joints[r] = _frozen(res.positions)
            status[r] = _frozen(res.status, np.int8)
            continue
        res = _solve_group([b.configs[r] for r in rigs], [finals[r] for r in rigs],
                           [feet[b.slices[r]] for r in rigs], [planted[b.slices[r]] for r in rigs])
        pos = _frozen(res.positions)
        st = _frozen(res.status, np.int8)
        at = 0
        for r in rigs:
            n = b.configs[r].legs
            joints[r], status[r] = pos[at:at + n], st[at:at + n]
            at += n
    return joints, status


_SOLVE_CHUNK = 65536  # chains per fabrik.solve in solve_joints (bounds its temporaries to some 100 MB)


def solve_joints(configs: Sequence[WalkerConfig] | WalkerBatch, states: Sequence[WalkerState]) -> list[tuple]:
    """The IK of states stepped with ``solve=False``, all at once: ``[(joints (L,J,3), ik_status (L,) int8),
    ...]``, one per state, read-only, equal to what ``step(..., solve=True)`` gives (within about 1e-12 m:
    fabrik's batch path; status equal). The solve depends only on each state's config, ``body_matrix``,
    ``feet`` and ``planted`` (the chains start from the rest pose, with the planted retry of ``step``).

    ``configs``: one config per state (repeat a rig's config for its frames), or a ``WalkerBatch`` of them.
    States whose configs share the IK settings and joint count go through one ``fabrik.solve`` (chunks of
    ``_SOLVE_CHUNK`` chains): 1000 frames of a hexapod are one 6000-chain solve. Attach the result with
    ``with_joints``."""
    cfgs = configs.configs if isinstance(configs, WalkerBatch) else tuple(configs)
    if len(cfgs) != len(states):
        raise ValueError(f"solve_joints: {len(cfgs)} configs, {len(states)} states")
    out: list = [None] * len(states)
    groups: dict = {}
    keys: dict = {}
    for i, c in enumerate(cfgs):
        if not c.legs:
            out[i] = (_frozen(np.zeros((0, c.chain_rest.shape[1], 3))), _frozen(np.zeros(0, np.int8), np.int8))
            continue
        key = keys.get(id(c))
        if key is None:
            key = keys[id(c)] = _solve_key(c)
        groups.setdefault(key, []).append(i)
    for rows in groups.values():
        chunk, chains = [], 0
        for i in [*rows, None]:
            if i is not None and (not chunk or chains + cfgs[i].legs <= _SOLVE_CHUNK):
                chunk.append(i)
                chains += cfgs[i].legs
                continue
            if len(chunk) == 1:
                j = chunk[0]
                res = _solve(cfgs[j], states[j].body_matrix, states[j].feet, states[j].planted)
            else:
                res = _solve_group([cfgs[j] for j in chunk], [states[j].body_matrix for j in chunk],
                                   [states[j].feet for j in chunk], [states[j].planted for j in chunk], frames=True)
            pos = _frozen(res.positions)
            st = _frozen(res.status, np.int8)
            at = 0
            for j in chunk:
                n = cfgs[j].legs
                out[j] = (pos[at:at + n], st[at:at + n])
                at += n
            if i is not None:
                chunk, chains = [i], cfgs[i].legs
    return out


def with_joints(state: WalkerState, joints: np.ndarray, ik_status: np.ndarray) -> WalkerState:
    """``state`` with its solved chains (from ``solve_joints``) attached."""
    return dataclasses.replace(state, joints=_frozen(joints), ik_status=_frozen(ik_status, np.int8))


def velocities(body_matrices: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame (F,3) linear and angular velocities from consecutive matrices (backward differences;
    frame 0 copies frame 1's, a single frame is at rest)."""
    mats = np.asarray(body_matrices, dtype=float)
    f = len(mats)
    v = np.zeros((f, 3))
    w = np.zeros((f, 3))
    if f > 1:
        v[1:], w[1:] = body_velocities(mats[0], mats[1:], dt)
        v[0], w[0] = v[1], w[1]
    return v, w


def simulate(config: WalkerConfig, body_matrices: np.ndarray, dt: float, ground: Ground,
             state: WalkerState | None = None) -> list[WalkerState]:
    """Run a whole animation: one state per frame (F states). Frame 0 is ``init_state`` (or ``step`` from
    the given ``state``); velocities are finite differences of consecutive matrices."""
    mats = np.asarray(body_matrices, dtype=float)
    v, w = velocities(mats, dt)
    states = []
    if state is None:
        state = init_state(config, mats[0], ground)
    else:
        state = step(config, state, BodyInput(mats[0], v[0], w[0]), dt, ground)
    states.append(state)
    for i in range(1, len(mats)):
        state = step(config, state, BodyInput(mats[i], v[i], w[i]), dt, ground)
        states.append(state)
    return states
