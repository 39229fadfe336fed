"""The walk simulation: ``new_state = step(config, state, inputs, dt, ground)`` (pure numpy).

One frame does, in order:

1. advance the feet in the air (``progress += dt / duration``); a swing reaching 1 lands exactly on its
   foothold;
2. plan lifts (``gait.plan``: trend rule or phase gait, neighbours, max airborne, support polygon), with
   the over-stretch prediction: the walker passes the hips (under this frame's body and last frame's
   offset) and their velocity, so a planted foot about to leave ``stretch_limit`` x its chain length within
   about a step duration lifts first, and one about to pass ``reach_limit`` x its chain length is forced
   up past the neighbour / max-airborne / support rules (never all legs; see gait.py);
3. find footholds for the lifting legs (``_footholds``, one ground call per stage): a down-cast from
   ``ray_height`` above the aimed foothold, a horizontal cast from the hip (where it will be at landing)
   toward it, and down-casts along the swing. It is accepted on a surface no steeper than ``slope_limit``,
   within ``reach_limit`` x the chain length of the hip at landing, with no wall (a surface steeper than the
   slope limit) between hip and foothold, and with nothing on the way the swing apex cannot clear up to
   ``max_apex``. Otherwise the search tries, in order: in front of the wall that was hit, the shortened
   step toward the rest point, the rest point at landing, inward toward the body (a ledge) and a little
   outward. A leg with no acceptable foothold stays planted. The swing apex is raised to clear the
   ground sampled along the way (stairs, boxes); ``normals`` keeps each foothold's surface normal;
4. move the feet in the air along their arcs (``swing.position``); planted feet are copied bit-for-bit;
5. body height/tilt offset from the planted feet (``body.update``), on top of the animated body, lowered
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
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from . import body as body_mod
from . import fabrik, gait, swing
from .transforms import UP, apply, apply_vectors, body_velocity, cross, horizontal, normalize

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
    (fabrik.Status). Per creature: time, phase in [0,1), cycle, body_height, body_tilt (3,) rotation
    vector (smoothed body offset), body_matrix (4,4) final body (offset @ animated).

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
    joints: np.ndarray
    steps: np.ndarray
    ik_status: np.ndarray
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
        """Bit-identical comparison of every field (NaN-aware)."""
        for f in dataclasses.fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, np.ndarray):
                if a.shape != b.shape or a.dtype != b.dtype or a.tobytes() != b.tobytes():
                    return False
            elif a != b:
                return False
        return True


# -- helpers ------------------------------------------------------------------------------------------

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
    seed = apply(m, config.chain_rest)
    roots = seed[:, 0]
    up = np.broadcast_to(m[:3, 2] / np.linalg.norm(m[:3, 2]), roots.shape)
    pole = apply(m, config.pole)
    has_pole = bool(np.isfinite(config.pole).all(axis=1).any())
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
    res = fabrik.solve(seed, config.lengths, roots, feet, joint_counts=config.joint_counts, up=up,
                       bias=bias, pole=pole if has_pole else None, limits=limits,
                       tolerance=config.ik_tolerance, max_iterations=config.ik_iterations)
    if planted is None or config.ik_retry_iterations <= 0:
        return res
    rows = np.flatnonzero(planted & ((res.status == _RETRY_STATUS[0]) | (res.status == _RETRY_STATUS[1])))
    if not len(rows):
        return res
    again = fabrik.solve(res.positions[rows], config.lengths[rows], roots[rows], feet[rows],
                         joint_counts=config.joint_counts[rows], up=up[rows], bias=0.0,
                         pole=pole[rows] if has_pole else None, limits=_take_limits(limits, rows),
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


def _cast_down(ground: Ground, points: np.ndarray, above: np.ndarray, distance: np.ndarray | float):
    """Straight-down rays from ``above`` metres over ``points`` (N,3); returns hit, points, normals, and
    filters hits farther than ``distance`` below the origin."""
    origins = points + np.asarray(above, dtype=float).reshape(-1, 1) * UP
    dirs = np.broadcast_to(_DOWN, origins.shape).copy()
    max_d = float(np.max(distance)) if np.size(distance) else 0.0
    hit, pts, nrm = ground(origins, dirs, max_d)
    hit = np.asarray(hit, dtype=bool) & (origins[:, 2] - pts[:, 2] <= distance + 1e-12)
    return hit, np.asarray(pts, dtype=float), np.asarray(nrm, dtype=float)


def _body_offset(config, feet, planted, rest_world, pivot, height, tilt, dt):
    return body_mod.update(config.body_params, feet[planted], rest_world[planted], pivot, height, tilt, dt)


def _keep_in_reach(config: WalkerConfig, final: np.ndarray, feet: np.ndarray, planted: np.ndarray,
                   height: float) -> np.ndarray:
    """Lower the body by up to the height offset it was given so no planted foot ends up beyond
    ``reach_limit`` x its chain length from its hip (the body offset must not pull a leg straight)."""
    if height <= 0.0 or not planted.any():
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
    h, tilt, offset = body_mod.update(bp, feet, rest_w, m[:3, 3], 0.0, np.zeros(3), 1.0)
    final = body_mod.apply_offset(offset, m)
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
    hit, pts, nrm = ground(origins, directions, float(np.max(distance)))
    hit = np.asarray(hit, dtype=bool)
    pts = np.asarray(pts, dtype=float)
    nrm = np.asarray(nrm, dtype=float)
    along = np.einsum("ij,ij->i", pts - origins, directions)
    hit = hit & np.isfinite(pts).all(axis=1) & (along <= distance + 1e-12)
    return hit, pts, nrm


def _footholds(config: WalkerConfig, idx: np.ndarray, aim: np.ndarray, rest_w: np.ndarray,
               hip_landing: np.ndarray, ground: Ground, rest_landing: np.ndarray | None = None,
               start: np.ndarray | None = None):
    """Footholds for lifting legs ``idx``: aims (m,3), rest points (L,3), hips at landing (m,3), rest points
    at landing (m,3) or None, swing starts (m,3) or None (no swing: init). Returns (ok (m,), points (m,3),
    normals (m,3), apex (m,): the swing apex clearing the ground on the way, see ``_probe``).

    1. a down-cast from ``ray_height`` above the aim (checked by ``_probe``: slope, reach, wall, swing path);
    2. where that fails (a miss, too steep, out of reach, behind a wall, over an obstacle the arc cannot
       clear), the first good one of, in this order: in front of the wall the aim is behind
       (``wall_margin`` before it); the shortened step toward the rest point (1/3, 2/3, all the way); the
       rest point at landing; with ``ledge_search``, inward from the aim toward the hip (a ledge nearer
       the body) and a little outward past the aim. Each is checked like the aim. None: not ok (the leg
       stays planted)."""
    rows = np.arange(len(idx))
    good, pts, nrm, apex, wall, wall_pts, wall_nrm = _probe(config, idx, aim, rows, hip_landing, start, ground)
    ok = good.copy()
    out_p = np.where(good[:, None], pts, 0.0)
    out_n = np.where(good[:, None], nrm, 0.0)
    out_a = np.where(good, apex, 0.0)
    retry = np.flatnonzero(~good)
    if not len(retry):
        return ok, out_p, out_n, out_a
    r = len(retry)
    a = aim[retry]
    across = a - hip_landing[retry]
    across[:, 2] = 0.0
    rest = rest_w[idx[retry]]
    yes = np.ones(r, dtype=bool)
    groups = []
    # off the wall along its (horizontal) normal, or back along the leg where it has none
    away = horizontal(wall_nrm[retry])
    back = -across / np.maximum(np.linalg.norm(across, axis=1), 1e-9)[:, None]
    away = np.where((np.linalg.norm(away, axis=1) > 1e-6)[:, None], normalize(away), back)
    front = wall_pts[retry] + away * config.wall_margin
    front[:, 2] = a[:, 2]
    groups.append((front, wall[retry]))
    for f in _RETRY_FRACTIONS[1:]:
        groups.append((a + (rest - a) * f, yes))
    if rest_landing is not None:
        groups.append((rest_landing[retry], yes))
    if config.ledge_search:
        for f in _INWARD:
            groups.append((a - across * f, yes))
        for f in _OUTWARD:
            groups.append((a + across * f, yes))
    k = len(groups)
    cand = np.stack([g[0] for g in groups], axis=1).reshape(r * k, 3)
    valid = np.stack([g[1] for g in groups], axis=1).reshape(r * k)
    cand_rows = np.repeat(retry, k)
    sel = np.flatnonzero(valid & np.isfinite(cand).all(axis=1))
    g2 = np.zeros(r * k, dtype=bool)
    p2 = np.zeros((r * k, 3))
    n2 = np.zeros((r * k, 3))
    a2 = np.zeros(r * k)
    if len(sel):
        gg, pp, nn, aa, _, _, _ = _probe(config, idx, cand[sel], cand_rows[sel], hip_landing, start, ground)
        g2[sel], p2[sel], n2[sel], a2[sel] = gg, pp, nn, aa
    g2 = g2.reshape(r, k)
    first = np.argmax(g2, axis=1)
    found = g2.any(axis=1)
    pick = np.arange(r) * k + first
    ok[retry] = found
    out_p[retry] = np.where(found[:, None], p2[pick], 0.0)
    out_n[retry] = np.where(found[:, None], n2[pick], 0.0)
    out_a[retry] = np.where(found, a2[pick], 0.0)
    return ok, out_p, out_n, out_a


def _probe(config: WalkerConfig, idx: np.ndarray, cand: np.ndarray, rows: np.ndarray, hip_landing: np.ndarray,
           start: np.ndarray | None, ground: Ground):
    """Check candidate footholds ``cand`` (N,3) of the lifting legs ``idx[rows]`` (``rows`` index
    ``hip_landing`` (m,3) / ``start`` (m,3)), all in one ground call:

    - a down-cast from ``ray_height`` above the candidate: it must hit a surface no steeper than
      ``slope_limit`` within ``reach_limit`` x the chain length of the hip at landing;
    - with ``ledge_search``, a horizontal cast from the hip at landing toward the candidate: a surface
      steeper than the slope limit in between (a wall) means the foothold lies behind or inside it;
    - with a swing ``start`` and ``clearance_samples`` > 0, down-casts along the swing
      (``swing.clearance_apex``): an obstacle the arc cannot clear even at ``max_apex`` rejects it (land
      before it instead).

    Returns (good (N,), points (N,3), normals (N,3), apex (N,) m, wall (N,) bool, wall points and wall
    normals (N,3))."""
    n = len(cand)
    legs = idx[rows]
    cos_lim = np.cos(config.slope_limit) - 1e-12
    origins = [cand + config.ray_height * UP]
    dirs = [np.broadcast_to(_DOWN, (n, 3))]
    dists = [np.full(n, config.ray_height + config.max_ray_distance)]
    hips = hip_landing[rows]
    ks = int(config.clearance_samples) if start is not None else 0
    if ks > 0:
        st = start[rows]
        sp = swing.sample_points(st, cand, ks).reshape(-1, 3)
        top = np.repeat(np.maximum(st[:, 2], cand[:, 2]), ks)
        above = (top - sp[:, 2]) + config.ray_height
        origins.append(sp + above[:, None] * UP)
        dirs.append(np.broadcast_to(_DOWN, sp.shape))
        dists.append(above + 2.0 * config.max_ray_distance)
    # down-casts in one call; the horizontal casts (short, and not straight down: a heightfield marches
    # them, so their own max_distance keeps that cheap) in another
    hit_all, pts_all, nrm_all = _cast_many(ground, np.concatenate(origins), np.concatenate(dirs),
                                           np.concatenate(dists))
    hit, pts, nrm = hit_all[:n], pts_all[:n], nrm_all[:n]
    wall = np.zeros(n, dtype=bool)
    wall_pts = np.zeros((n, 3))
    wall_nrm = np.zeros((n, 3))
    if config.ledge_search:
        across = cand - hips
        across[:, 2] = 0.0
        span = np.linalg.norm(across, axis=1)
        side = np.flatnonzero(span > 1e-9)
        if len(side):
            w_hit, w_pts, w_nrm = _cast_many(ground, hips[side], across[side] / span[side, None], span[side])
            wall[side] = w_hit & (w_nrm[:, 2] < cos_lim)
            wall_pts[side] = w_pts
            wall_nrm[side] = w_nrm
    flat_enough = nrm[:, 2] >= cos_lim
    near = np.linalg.norm(pts - hips, axis=1) <= config.reach_limit * config.total_length[legs]
    good = hit & flat_enough & near & ~wall
    apex = config.step_height[legs].astype(float)
    if ks > 0:
        heights = np.where(hit_all[n:], pts_all[n:, 2], -np.inf).reshape(n, ks)
        target = np.where(hit[:, None], pts, cand)
        need = swing.clearance_apex(start[rows], target, heights, config.step_height[legs],
                                    config.swing_curve[legs], margin=config.clearance_margin)
        cap = config.max_apex[legs]
        good &= need <= cap + 1e-12
        apex = np.minimum(need, cap)
    return good, pts, nrm, apex, wall, wall_pts, wall_nrm


def step(config: WalkerConfig, state: WalkerState, inputs: BodyInput, dt: float, ground: Ground) -> WalkerState:
    """Advance the walk by ``dt`` seconds. Pure: returns a new state, never modifies ``state``."""
    m = np.asarray(inputs.matrix, dtype=float)
    v = np.asarray(inputs.velocity, dtype=float)
    w = np.asarray(inputs.angular_velocity, dtype=float)
    dt = float(dt)
    origin = m[:3, 3]
    rest_w = apply(m, config.rest)

    # 1. advance swings
    was_air = state.progress < 1.0
    progress = np.where(was_air, np.minimum(state.progress + dt / state.swing_duration, 1.0), 1.0)
    air = progress < 1.0
    feet_plan = np.where(air[:, None], state.swing_target, state.feet)
    landed = was_air & ~air
    feet_now = np.where(landed[:, None], state.swing_target, state.feet)

    # 2. plan; the hips under this frame's body with last frame's offset, for the over-stretch prediction
    body_est = body_mod.apply_offset(body_mod.offset_matrix(state.body_height, state.body_tilt, origin), m)
    hips_est = apply(body_est, config.hips)
    hip_vel = v + cross(w, hips_est - origin)
    pl = gait.plan(config.gait_params, rest_world=rest_w, feet=feet_plan, airborne=air, body_origin=origin,
                   velocity=v, angular_velocity=w, dt=dt, phase=state.phase, cycle=state.cycle,
                   lift_cycle=state.lift_cycle, hips=hips_est, hip_velocity=hip_vel)
    swing_start = state.swing_start
    swing_target = state.swing_target
    duration = state.swing_duration
    apex = state.swing_apex
    normals = state.normals
    steps = state.steps
    lift_cycle = pl.lift_cycle
    lift = pl.lift
    if lift.any():
        idx = np.flatnonzero(lift)
        dur = pl.duration[idx]
        hips_w = hips_est[idx]
        hip_landing = hips_w + hip_vel[idx] * dur[:, None]
        rest_landing = rest_w[idx] + (v + cross(w, rest_w[idx] - origin)) * dur[:, None]
        ok, pts, nrm, apx = _footholds(config, idx, pl.target[idx], rest_w, hip_landing, ground, rest_landing,
                                       start=feet_now[idx])
        cancelled = idx[~ok]
        if len(cancelled):
            lift = lift.copy()
            lift[cancelled] = False
            lift_cycle = lift_cycle.copy()
            lift_cycle[cancelled] = state.lift_cycle[cancelled]
        idx, dur, pts, nrm, apx = idx[ok], dur[ok], pts[ok], nrm[ok], apx[ok]
        if len(idx):
            start = feet_now[idx]
            swing_start = np.array(swing_start, copy=True)
            swing_target = np.array(swing_target, copy=True)
            duration = np.array(duration, copy=True)
            apex = np.array(apex, copy=True)
            normals = np.array(normals, copy=True)
            steps = np.array(steps, copy=True)
            swing_start[idx] = start
            swing_target[idx] = pts
            duration[idx] = dur
            apex[idx] = apx
            normals[idx] = nrm
            steps[idx] += 1
            progress = progress.copy()
            progress[idx] = 0.0
            air = progress < 1.0

    # 3. feet in the air follow their arcs; planted feet are copied bit-for-bit
    feet = feet_now
    moving = np.flatnonzero(air & (progress > 0.0))
    if len(moving):
        feet = np.array(feet_now, copy=True)
        feet[moving] = swing.position(swing_start[moving], swing_target[moving], progress[moving],
                                      apex[moving], config.swing_curve[moving])

    # 4. body offset from the planted feet
    planted = ~air
    h, tilt, offset = _body_offset(config, feet, planted, rest_w, origin, state.body_height, state.body_tilt, dt)
    final = _keep_in_reach(config, body_mod.apply_offset(offset, m), feet, planted, h)

    # 5. legs
    res = _solve(config, final, feet, planted)
    return WalkerState(
        time=state.time + dt, feet=_frozen(feet), swing_start=_frozen(swing_start),
        swing_target=_frozen(swing_target), progress=_frozen(progress), swing_duration=_frozen(duration),
        swing_apex=_frozen(apex), normals=_frozen(normals), phase=pl.phase, cycle=pl.cycle,
        lift_cycle=_frozen(lift_cycle, np.int64), body_height=float(h), body_tilt=_frozen(tilt),
        joints=_frozen(res.positions), steps=_frozen(steps, np.int64), ik_status=_frozen(res.status, np.int8),
        body_matrix=_frozen(final))


def velocities(body_matrices: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame (F,3) linear and angular velocities from consecutive matrices (backward differences;
    frame 0 copies frame 1's, a single frame is at rest)."""
    mats = np.asarray(body_matrices, dtype=float)
    f = len(mats)
    v = np.zeros((f, 3))
    w = np.zeros((f, 3))
    for i in range(1, f):
        v[i], w[i] = body_velocity(mats[i - 1], mats[i], dt)
    if f > 1:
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
