"""The walk simulation: ``new_state = step(config, state, inputs, dt, ground)`` (pure numpy).

One frame does, in order:

1. advance the feet in the air (``progress += dt / duration``); a swing reaching 1 lands exactly on its
   foothold;
2. plan lifts (``gait.plan_floats``: trend rule or phase gait, neighbours, max airborne, support polygon), with
   the over-stretch prediction: the walker passes the hips (under this frame's body and last frame's
   offset) and their velocity, so a planted foot about to leave ``stretch_limit`` x its chain length within
   about a step duration lifts first, and one about to pass ``reach_limit`` x its chain length is forced
   up past the neighbour / max-airborne / support rules (never all legs; see gait.py);
3. find footholds for the lifting legs (``footholds.py``, casting only what it needs): a down-cast from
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
5. body height/tilt offset from the planted feet (``body.settle``), on top of the animated body: the mean
   height, lower where the ground under a planted foot dropped beyond its leg's soft reach (never below the
   lowest foot's drop), lowered again at once if the smoothed height would pull a planted foot out of reach
   (``body.keep_in_reach``);
6. FABRIK (``fabrik.solve``) for every chain from its rest pose under the final body, biased along the
   body's up, so the result depends only on this frame's body and feet: no jitter, no drift. A planted
   chain left MAX_ITERATIONS / STALLED (a foot near full extension converges slowly) gets
   ``ik_retry_iterations`` more from where it stopped. With joint limits and ``limit_frame = "LEG"`` each
   leg's rest chain and limit axes are first turned about the body's up by the hip's yaw toward the foot
   (a robot leg's hip yaw joint turning its knee axes), and hinged legs get no upward bias.

A planted foot genuinely beyond its chain's reach (a teleport, a body faster than its legs, no foothold
anywhere for the forced step) is not dragged: it stays on its foothold, its chain points straight at it
and ``ik_status`` says UNREACHABLE until the foot lifts (``metrics`` counts such frames).

World +Z is up (rays go straight down) for a rig with ``surface`` GROUND (the default); a CLIMB rig is stepped the
same way in its surface frame, whose +Z is the surface's up (``surface.py``). ``ground(origins (N,3), directions
(N,3), max_distance) -> (hit (N,), points (N,3), normals (N,3))`` is the only way the simulation sees the world.
Nothing is global, nothing random; the input state is never modified (its arrays are read-only) and the same inputs
give a bit-identical state.
"""

from __future__ import annotations

import dataclasses
import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from . import body as body_mod
from . import fabrik, footholds, gait, swing
from . import foot as foot_mod
from . import spine as spine_mod
from . import surface as surface_mod
from .footholds import Ground
from .transforms import (
    UP,
    apply,
    apply_vectors,
    body_velocities,
    horizontal,
    inverse_rigid,
    memo,
    rotation_from_vector,
)

LIMIT_FRAMES = ("BODY", "LEG")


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
    foot: (points (B+1,3), sole (S,3)) body space: the foot below the chain's end (the ankle), as
    ``foot.build`` takes it (None: no foot; the chain's end touches the ground). With a foot, ``joints``
    end at the ankle and ``rest`` is the ankle's rest position.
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
    foot: tuple | None = None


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
    ik_retry_iterations: int = 256  # planted chains left unsolved get up to this many more iterations (0 = off)
    ledge_search: bool = True  # wall / ledge search when the planned foothold is unusable
    wall_margin: float = 0.02  # m kept between a foothold and a wall in front of it
    leg_clearance: bool = True  # footholds whose line to the hip at landing crosses the environment are refused
    surface: str = surface_mod.GROUND  # GROUND: world +Z up; CLIMB: up is the surface's under the feet (surface.py)
    keep_support: bool = True
    trend_threshold: float = 1.0
    settle_threshold: float = 0.1  # in reaches: standing feet displaced more than this step back
    standing_speed: float = 1e-3  # m/s: slower rest points count as standing
    ahead: float = 1.0  # adaptive steps land ahead * reach beyond the predicted rest point
    clearance_samples: int = 8
    clearance_margin: float = 0.02  # m above sampled ground along a swing
    max_apex: np.ndarray | None = None  # (L,) cap on the raised apex (default 0.6 x leg length)
    # (L,) m: the farthest each chain's end may get from its hip, for a rig whose own IK reaches less far than the
    # chain (Controls output: ``controls.SAFE_REACH`` of the rig's IK chains' reach); None: the chain's length;
    # raised to the rest distance where the rest pose stands farther out. It caps the planted feet's hard radius
    # (``gait.stretch_radii``: a forced step, the body coming down), the footholds' search radius, a left-behind
    # foot's roll (``foot.stretch_pitch``) and the chains' IK targets (``_ik_targets``: a swing's arc).
    max_reach: np.ndarray | None = None
    forward: tuple[float, float, float] = (0.0, 1.0, 0.0)
    feet: foot_mod.Feet | None = None  # the legs' feet (``foot.rig_feet``), None: no leg has one
    spine: spine_mod.Spine | None = None  # leg groups hung along a bending spine (``spine.py``), None: a rigid body
    ik_tolerance: float = 1e-4
    ik_iterations: int = 16
    gait_params: gait.GaitParams = field(init=False, repr=False)
    total_length: np.ndarray = field(init=False, repr=False)
    rest_distance: np.ndarray = field(init=False, repr=False)  # (L,) |rest - hip|, body space
    foot_bones: np.ndarray = field(init=False, repr=False)  # (L,) int64 foot bones per leg (0: none)
    search_radius: np.ndarray = field(init=False, repr=False)  # (L,) footholds this close to the hip at landing
    # (L,) each: the body height weight, the ankle's height above the sole at rest (0: no foot) and the most the body
    # comes down for a foothold in a dip (half the hip's height above the rest sole), for the foothold search
    height_weights: np.ndarray = field(init=False, repr=False)
    ankle_height: np.ndarray = field(init=False, repr=False)
    crouch: np.ndarray = field(init=False, repr=False)
    # (L,4) for the leg-clearance check of a foothold: the chain's last joint where it bends at rest (the knee over
    # the foot; ``footholds._knee_joint``: a bone split into segment bones counts as one), from the hip, along (the rest
    # point's horizontal way from the hip, its left, up), and its length from there to the chain's end (0: no such
    # joint, or the rest point under the hip)
    knee: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        mode = gait.check_gait(self.gait)
        object.__setattr__(self, "gait", mode)
        frame = str(self.limit_frame).upper()
        if frame not in LIMIT_FRAMES:
            raise ValueError(f"limit_frame must be one of {LIMIT_FRAMES}, got {self.limit_frame!r}")
        object.__setattr__(self, "limit_frame", frame)
        object.__setattr__(self, "surface", surface_mod.check_surface(self.surface))
        n = len(self.rest)
        if self.spine is not None and len(self.spine.group) != n:
            raise ValueError(f"spine: {len(self.spine.group)} legs grouped, the rig has {n}")
        total = _frozen(self.lengths.sum(axis=1)) if n else _frozen(np.zeros(0))
        object.__setattr__(self, "total_length", total)
        feet = self.feet
        object.__setattr__(self, "foot_bones", feet.bones if feet is not None else _frozen(np.zeros(n), np.int64))
        radius = self.reach_limit * total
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
        cap = None
        if self.max_reach is not None:
            cap = np.asarray(self.max_reach, dtype=float).reshape(n)
            if not np.all(cap > 0.0):
                raise ValueError("max_reach must be positive")
            cap = _frozen(np.maximum(cap, rest_d))  # never nearer than the rest pose stands
            object.__setattr__(self, "max_reach", cap)
        soft, hard = gait.stretch_radii(total, rest_d, float(self.stretch_limit), float(self.reach_limit), cap)
        if cap is not None:
            radius = np.minimum(radius, hard)
        gp = gait.GaitParams(
            mode=mode, reach=self.reach, step_duration=self.step_duration, neighbours=self.neighbours,
            phase_offsets=np.mod(self.phase_offsets, 1.0), duty=float(self.duty_factor),
            max_airborne=max_air, keep_support=bool(self.keep_support),
            trend_threshold=float(self.trend_threshold), settle_threshold=float(self.settle_threshold),
            standing_speed=float(self.standing_speed), ahead=float(self.ahead),
            stride_min=smin, stride_max=smax, cycle_time=t_nom, stretch_soft=_frozen(soft),
            stretch_hard=_frozen(hard), horizon=_frozen(gait.step_horizon(self.step_duration, self.neighbours)),
            # animals (legs with feet): a foot that lands waits a frame before it is due again (gait.plan's ``landed``),
            # and keeps a left/right pair from lifting together; insects and robots walk as before
            chain_length=total if n and feet is not None else None,
            partners=_frozen(gait.default_partners(self.rest, self.forward), np.int64) if n and feet is not None
            else None)
        gp = gait.with_changeover(gp, self.rest, self.hips, self.forward)  # quadrupeds trot at speed
        object.__setattr__(self, "gait_params", gp)
        if feet is not None:
            # A foothold of a leg with a foot is on the ground, its chain's end (the ankle) that much above it; a
            # leg standing (nearly) straight at rest reaches as far as the planner's hard limit lets it.
            legs = feet.legs
            radius = radius.copy()
            radius[legs] = np.maximum(radius[legs], hard[legs]) + feet.height[legs]
        object.__setattr__(self, "search_radius", _frozen(radius))
        ankle = feet.height if feet is not None else np.zeros(n)
        object.__setattr__(self, "ankle_height", _frozen(ankle))
        object.__setattr__(self, "height_weights", _frozen(np.full(n, float(self.height_weight))))
        gap = np.asarray(self.hips, dtype=float).reshape(-1, 3)[:, 2] - np.asarray(self.rest, dtype=float).reshape(
            -1, 3)[:, 2] + ankle if n else np.zeros(0)
        object.__setattr__(self, "crouch", _frozen(0.5 * np.maximum(gap, 0.0)))
        object.__setattr__(self, "knee", _frozen(footholds._rest_knees(self)))

    @property
    def legs(self) -> int:
        return len(self.rest)

    @property
    def body_params(self) -> body_mod.BodyParams:
        if self.surface == surface_mod.CLIMB:  # a climbing rig's height and tilt are its surface frame's (surface.turn)
            return body_mod.BodyParams(0.0, 0.0, self.smoothing)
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
        options.setdefault("feet", foot_mod.rig_feet([leg.foot for leg in legs]))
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
    body_matrix (4,4) final body (offset @ animated), fast (the gait's change-over). Unchanged arrays may be
    shared with the previous state.

    For a 3-bone leg (J = 4) that is 8*(3+3+3+1+1+1+3+1+1+12) + 1 = 233 bytes per leg, plus 200 bytes of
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
    foot_frames: np.ndarray | None = None  # (L,2,3,3) rigs with feet: each foot's lift-off and landing frame
    foot_pitch: np.ndarray | None = None  # (L,) rigs with feet: each foot's heel-up roll about its toes
    fast: bool = False  # planned as the gait's ``fast`` one (an animal's trot: ``gait.with_changeover``)
    surface: np.ndarray | None = None  # (4,4) climbing rigs: the surface frame (world from frame, surface.py)
    swing_up: np.ndarray | None = None  # (L,3) climbing rigs: the direction each swing rises along
    spine_height: np.ndarray | None = None  # (G,) rigs with a spine: each leg group's smoothed height target
    spine_bend: np.ndarray | None = None  # (G,) rigs with a spine: each group's bend (radians; group 0's 0)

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
        return sum(a.nbytes for a in self._arrays()) + 8 * 6

    @property
    def bytes_per_leg(self) -> float:
        legs = len(self.feet)
        per_creature = self.body_tilt.nbytes + self.body_matrix.nbytes + 8 * 6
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

def _new_state(fields: dict) -> WalkerState:
    """``WalkerState(**fields)`` (every field given) without the frozen dataclass's per-field
    ``object.__setattr__``, a few microseconds of every step (and without a keyword call's copy of the dict)."""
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


def _solve(config: WalkerConfig, m: np.ndarray, feet: np.ndarray, planted: np.ndarray | None = None, bend=None,
           normals: np.ndarray | None = None):
    """FABRIK for every chain from its rest pose under body ``m`` (with ``limit_frame`` LEG the rest chain
    and its limit axes first turned about the body's up with the hip's yaw toward the foot, and no upward
    bias on hinged legs). Planted
    chains that end MAX_ITERATIONS or STALLED (a foot near full extension converges slowly) are solved
    again from that result with ``ik_retry_iterations`` more iterations and no bias; the better of the two
    is kept. ``bend``: a spine rig's bend (``WalkerState.spine_bend``; None: its rest). A climbing rig's knees bend
    toward ``surface.knee_poles`` of the feet's ``normals``."""
    seed, roots, up, pole, limits, bias = _solve_inputs(config, m, feet, bend, normals)
    # np.broadcast_to(up, roots.shape): the same read-only view of the one row, without its checks
    ups = np.ndarray(roots.shape, float, up, 0, (0, up.strides[0]))
    ups.setflags(write=False)
    return _solve_with(config, seed, config.lengths, config.joint_counts, roots, feet, ups, pole, limits, bias,
                       planted)


def _has_pole(config: WalkerConfig) -> bool:
    return memo(config, "_has_pole", lambda: bool(np.isfinite(config.pole).all(axis=1).any()))


def _solve_inputs(config: WalkerConfig, m: np.ndarray, feet: np.ndarray, bend=None, normals: np.ndarray | None = None):
    """(seed, roots, up (3,), pole or None, limits or None, bias (L,)) of ``_solve`` for body ``m`` (and a spine
    rig's ``bend``: each group's chains, poles and limit axes carried by it; a climbing rig's knee poles from the
    feet's ``normals``)."""
    seed = apply(m, _bent(config, bend, config.chain_rest))
    roots = seed[:, 0]
    z = m[:3, 2].ravel(order="K")  # np.linalg.norm's own steps (a contiguous copy, its dot), without its overhead
    up = m[:3, 2] / math.sqrt(z.dot(z))
    pole = None
    if _has_pole(config):
        pole = apply(m, _bent(config, bend, config.pole))
    if normals is not None and config.surface == surface_mod.CLIMB:
        pole = surface_mod.knee_poles(roots, feet, normals, up, pole)
    limits = config.limits
    if limits is not None and bend is not None and config.spine is not None and any(b != 0.0 for b in bend):
        limits = dataclasses.replace(limits, axis=spine_mod.bent_vectors(config.spine, bend, limits.axis))
    limits = _world_limits(limits, m)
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


def _solve_frames_inputs(config: WalkerConfig, finals: list, feet: list | None = None, normals: list | None = None):
    """``_solve_inputs`` of one rig (no joint limits) at many body matrices (with their frames' feet and normals)
    at once, concatenated: (seed, roots, up, pole or None, bias), equal to its rows within a few ulps (batched
    products)."""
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
    if normals is not None and config.surface == surface_mod.CLIMB:
        pole = surface_mod.knee_poles(seed[:, 0], np.concatenate(feet), np.concatenate(normals), up, pole)
    return seed, seed[:, 0], up, pole, np.tile(config.up_bias, len(m))


def _solve_group(configs: list, finals: list, feet: list, planted: list, frames: bool = False, bends=None,
                normals: list | None = None):
    """``_solve`` for several rigs with the same IK settings and joint count in one ``fabrik.solve`` (``normals``:
    each rig's feet's, for the climbing rigs' knee poles).
    ``frames``: the configs come in runs of one rig's frames (``solve_joints``): then without joint limits each
    run's inputs are computed together (``_solve_frames_inputs``, within ulps of ``_solve_inputs``'). ``bends``: per
    entry a spine rig's bend or None (all None when not given); a bent entry takes ``_solve_inputs``' path."""
    c = configs[0]
    if bends is None:
        bends = [None] * len(configs)
    if frames and c.limits is None and all(b is None for b in bends):
        # runs of one rig's frames (several rigs' runs when they share a chunk): each run's inputs together
        starts = [i for i in range(len(configs)) if i == 0 or configs[i] is not configs[i - 1]] + [len(configs)]
        runs = [(configs[a], a, b) for a, b in zip(starts, starts[1:], strict=False)]
        parts = [_solve_frames_inputs(rig, finals[a:b]) if normals is None or rig.surface != surface_mod.CLIMB
                 else _solve_frames_inputs(rig, finals[a:b], feet[a:b], normals[a:b]) for rig, a, b in runs]
        seed, roots, up, bias = (np.concatenate([part[k] for part in parts]) for k in (0, 1, 2, 4))
        pole = None
        if any(part[3] is not None for part in parts):
            pole = np.concatenate([part[3] if part[3] is not None else np.full(((b - a) * rig.legs, 3), np.nan)
                                   for part, (rig, a, b) in zip(parts, runs, strict=True)])
        lengths = np.concatenate([np.tile(rig.lengths, (b - a, 1)) for rig, a, b in runs])
        counts = np.concatenate([np.tile(rig.joint_counts, b - a) for rig, a, b in runs])
        return _solve_with(c, seed, lengths, counts, roots, np.concatenate(feet), up, pole, None, bias,
                           np.concatenate(planted))
    ins = [_solve_inputs(c, m, f, b, None if normals is None else normals[i])
           for i, (c, m, f, b) in enumerate(zip(configs, finals, feet, bends, strict=True))]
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
    dirs = np.broadcast_to(footholds._DOWN, origins.shape).copy()
    max_d = float(np.max(distance)) if np.size(distance) else 0.0
    hit, pts, nrm = ground(origins, dirs, max_d)
    hit = np.asarray(hit, dtype=bool) & (origins[:, 2] - pts[:, 2] <= distance + 1e-12)
    return hit, np.asarray(pts, dtype=float), np.asarray(nrm, dtype=float)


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
        ok, fp, fn, _ = footholds._footholds(config, np.arange(n), rest_w, rest_w, apply(m, config.hips), ground)
        feet = np.where(ok[:, None], fp, feet)
        normals = np.where(ok[:, None], fn, normals)
    foot_frames = None
    if config.feet is not None:
        feet, normals, foot_frames = _land_feet(config, feet, normals, m, np.arange(n), None, ground)
    bp = dataclasses.replace(config.body_params, time_constant=0.0)
    h, tilt = body_mod.settle(bp, feet.tolist(), rest_w.tolist(), 0.0, (0.0, 0.0, 0.0), 1.0)
    final = body_mod.offset_body(h, tilt, m, m[:3, 3].tolist())
    if final is m:
        final = np.array(m, copy=True)
    heights = bend = None
    if config.spine is not None:
        heights, final, bend = _spine_of(config, [0.0] * config.spine.groups, m, final, feet.tolist(),
                                         rest_w.tolist(), [True] * n, 1.0, 0.0)
    targets = feet
    if config.max_reach is not None:
        targets = _within_reach(config, feet, apply(final, _bent(config, bend, config.chain_rest)[:, 0]))
    # every foot starts planted: the retry too
    res = _solve(config, final, targets, np.ones(n, dtype=bool), bend, normals)
    return WalkerState(
        time=float(time), feet=_frozen(feet), swing_start=_frozen(feet), swing_target=_frozen(feet),
        progress=_frozen(np.ones(n)), swing_duration=_frozen(config.step_duration),
        swing_apex=_frozen(config.step_height), normals=_frozen(normals), phase=0.0, cycle=0,
        lift_cycle=_frozen(gait.initial_lift_cycle(config.gait_params), np.int64), body_height=float(h),
        body_tilt=_frozen(tilt), joints=_frozen(res.positions), steps=_frozen(np.zeros(n), np.int64),
        ik_status=_frozen(res.status, np.int8), body_matrix=_frozen(final),
        foot_frames=None if foot_frames is None else _frozen(foot_frames),
        foot_pitch=None if foot_frames is None else _frozen(np.zeros(n)),
        surface=_frozen(np.eye(4)) if config.surface == surface_mod.CLIMB else None,
        swing_up=_frozen(normals) if config.surface == surface_mod.CLIMB else None,
        spine_height=None if heights is None else _frozen(heights),
        spine_bend=None if bend is None else _frozen(bend))


def _spine_of(c: WalkerConfig, heights: list, m: np.ndarray, final: np.ndarray, feet: list, rest: list,
              planted: list, dt: float, tau: float, previous=None):
    """``spine.settle`` of a rig with a spine: (heights, the final body lifted (a new array), bend)."""
    k = _rig_floats(c)
    heights, lift, bend = spine_mod.settle(c.spine, heights, feet, rest, planted, _apply_list(m.tolist(), k.hips),
                                           final, k.hips, k.reach_radii, c.height_weight, dt, tau, previous)
    final = np.array(final, copy=True)
    final[2, 3] += lift
    return heights, final, bend


def _bent(config: WalkerConfig, bend, points: np.ndarray) -> np.ndarray:
    """Body-space per-leg ``points`` (the chains' rest joints, poles), each group's carried by its spine bend
    (``bend`` None or no spine: as they are)."""
    if bend is None or config.spine is None:
        return points
    return spine_mod.bent_points(config.spine, bend, points)


def hips_of(config: WalkerConfig, state: WalkerState, legs=None) -> np.ndarray:
    """World hips of ``state`` (rows ``legs``, default all): its body's, carried by its spine's bend."""
    rest = _bent(config, state.spine_bend, config.chain_rest)[:, 0]
    return apply(state.body_matrix, rest if legs is None else rest[legs])


# -- the driver ---------------------------------------------------------------------------------------------
#
# One driver steps one rig (``step``) and any number of rigs (``step_many``): every rig's frame (``_rig_frame``)
# keeps its per-leg bookkeeping (advancing swings, rest points, hips, the plan's inputs, the body) on Python lists,
# because numpy's per-call cost (~1 us) would be most of that work for a rig of a few legs; the numpy-heavy work
# of all rigs is batched: the foothold searches of every lifting leg of every rig sharing a ground and the search
# settings (``_search_lifts``: one ground call per kind of cast and round) and FABRIK for every chain of every rig
# sharing the IK settings (``_solve_rigs``). The rules exist once and the frame calls them: the planner
# (``gait.plan_floats`` via ``_lift``), the foothold search (``footholds._footholds_gen``), the swing
# (``swing.point``), the body offset (``body.settle``, ``body.offset_body``, ``body.keep_in_reach``) and FABRIK
# (``_solve``).

_OFFSET_BITS = struct.Struct("4d").pack


def _same_offset(height: float, tilt, height0: float, tilt0) -> bool:
    """Whether body offset (height, tilt) is bit for bit (height0, tilt0) (``==`` would take -0.0 for 0.0)."""
    return _OFFSET_BITS(height, *tilt) == _OFFSET_BITS(height0, *tilt0)


class WalkerBatch:
    """Several rigs stepped together (``step_many``): what their stacked foothold searches and shared solves need.
    Build it once from the configs (it only reads them) and pass it to ``step_many`` every frame."""

    def __init__(self, configs: Sequence[WalkerConfig]):
        self.configs = tuple(configs)
        cfgs = self.configs
        counts = [c.legs for c in cfgs]
        self.starts = [0]  # each rig's first leg in the stacked legs
        for n in counts:
            self.starts.append(self.starts[-1] + n)
        self.legs = self.starts[-1]

        def cat(get, dtype=float):
            parts = [np.asarray(get(c), dtype=dtype) for c in cfgs]
            return np.concatenate(parts) if parts else np.zeros(0, dtype)

        # the per-leg arrays of a search over every rig's legs stacked (``footholds._SearchLegs``)
        self.swing_curve = cat(lambda c: c.swing_curve, np.int8)
        self.total_length = cat(lambda c: c.total_length)
        self.search_radius = cat(lambda c: c.search_radius)
        self.reach = cat(lambda c: c.reach)
        self.step_height = cat(lambda c: c.step_height)
        self.max_apex = cat(lambda c: c.max_apex)
        self.height_weights = cat(lambda c: c.height_weights)
        self.ankle_height = cat(lambda c: c.ankle_height)
        self.crouch = cat(lambda c: c.crouch)
        self.knee = cat(lambda c: c.knee).reshape(-1, 4)
        self.search_legs: dict = {}  # footholds._search_key -> footholds._SearchLegs
        self.climbing = [r for r, c in enumerate(cfgs) if c.surface == surface_mod.CLIMB]  # rigs in surface frames
        # rigs whose frame ends in ``_step_rigs``: the legs' feet (``_feet_of``) or the IK targets within reach
        self.ending = [r for r, c in enumerate(cfgs) if c.feet is not None or c.max_reach is not None]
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
    return _step_rigs(_single_batch(config), (state,), (inputs,), float(dt), (ground,), solve)[0]


_BATCH_CACHE: list = []


def step_many(configs: Sequence[WalkerConfig] | WalkerBatch, states: Sequence[WalkerState],
              inputs: Sequence[BodyInput], dt: float, grounds: Sequence[Ground] | Ground, *,
              solve: bool = True) -> list[WalkerState]:
    """``step`` for many rigs at once: ``[step(c, s, i, dt, g) for ...]`` with the same results (everything
    bit-identical except ``joints``, within about 1e-14 m: the chains of rigs sharing the IK settings go through
    one ``fabrik.solve``, whose numpy batch path agrees with its per-chain path to that level), with the foothold
    searches and the IK of all rigs batched.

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
    return _step_rigs(batch, states, inputs, float(dt), grounds, solve)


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


def _step_rigs(b: WalkerBatch, states, inputs, dt: float, grounds, solve: bool) -> list:
    """The driver: every rig's frame (``_rig_frame``), the foothold searches of all rigs that lift
    (``_search_lifts``) and the IK of all rigs (``_solve_rigs``, with ``solve``) batched. A rig that lifts no leg
    goes on at once to its state (its lists still in the cache); only the lifting rigs wait for the searches. The IK
    is attached to the new states (not yet handed out) at the end."""
    R = len(states)
    given = states
    if b.climbing:  # climbing rigs step in their surface frames (surface.py)
        states, grounds = list(states), list(grounds)
        for r in b.climbing:
            frame = given[r].surface
            states[r] = dataclasses.replace(given[r], **surface_mod.moved_fields(given[r], inverse_rigid(frame)))
            grounds[r] = surface_mod.FrameGround(grounds[r], frame)
    frames, lifts, out, bodies = [None] * R, [None] * R, [None] * R, [None] * R
    lifting = False
    for r, (c, s, x) in enumerate(zip(b.configs, states, inputs, strict=True)):
        f = _rig_frame(c, s, x, dt)
        request = f.send(None)
        if request is None:
            out[r], bodies[r] = _finish(f, None)
        else:
            frames[r], lifts[r] = f, request
            lifting = True
    if lifting:
        for r, found in enumerate(_search_lifts(b, lifts, grounds)):
            if found is not None:
                out[r], bodies[r] = _finish(frames[r], found)
    for r in b.ending:
        c = b.configs[r]
        if c.feet is not None:  # the feet (ankles) of the legs that have one; the body is the frame's own
            out[r] = _feet_of(c, states[r], out[r], inputs[r], grounds[r])
            if bodies[r] is not None:
                bodies[r] = (bodies[r][0], _ik_targets(c, out[r]), _ik_planted(c, out[r]), bodies[r][3])
        elif c.max_reach is not None and bodies[r] is not None:  # the targets brought within its reach
            bodies[r] = (bodies[r][0], _ik_targets(c, out[r]), bodies[r][2], bodies[r][3])
    if solve:
        for state, (joints, status) in zip(out, _solve_rigs(b, bodies, [_knee_normals(s) for s in out]), strict=True):
            state.__dict__.update(joints=joints, ik_status=status)
    for r in b.climbing:
        out[r] = _climbed(b.configs[r], given[r], out[r], inputs[r], dt, grounds[r])
    return out


def _knee_normals(state: WalkerState) -> np.ndarray:
    """The normals a climbing rig's knees bend away from (``surface.knee_poles``): a planted foot's surface's, and
    for a foot in the air, along its progress, from the surface it left (at lift-off, as while it stood there) to the
    way its swing rises half way (away from the surface it left and the one it lands on: off a box's edge it goes
    over) and on to its landing surface's. The surface left is the landing normal mirrored about the way the swing
    rises (``surface.swing_up`` is their unit sum). Before, the knee turned at once to the way the swing rises when
    the foot lifted: a foot lifting from a box's face to its top swung its knee over the top edge, the leg's last
    segment through it. A ground rig's state: its normals (unused)."""
    if state.swing_up is None or state.planted.all():
        return state.normals
    up, landing = state.swing_up, state.normals
    left = 2.0 * np.einsum("ij,ij->i", up, landing)[:, None] * up - landing
    p = np.clip(state.progress, 0.0, 1.0)[:, None]
    first = np.minimum(2.0 * p, 1.0)
    second = np.maximum(2.0 * p - 1.0, 0.0)
    return np.where(p < 0.5, (1.0 - first) * left + first * up, (1.0 - second) * up + second * landing)


def _climbed(c: WalkerConfig, before: WalkerState, new: WalkerState, inputs: BodyInput, dt: float,
             ground) -> WalkerState:
    """A climbing rig's state ``new`` (stepped in the surface frame of ``before``, the world state it was stepped
    from) in the world, its frame turned toward the surface under its footholds and that surface moved to the
    animated body's ride height under it (``surface.turn``); feet planted in both keep their world positions bit
    for bit."""
    frame = np.asarray(before.surface, dtype=float)
    planted = new.planted
    target = surface_mod.surface_normal(new.swing_target, new.normals)
    m = np.asarray(inputs.matrix, dtype=float)
    ride = float(np.mean((m[:3, 3] - apply(m, c.rest)) @ (m[:3, 2] / np.linalg.norm(m[:3, 2])))) if c.legs else 0.0
    plane = (new.swing_target, new.normals, ride) if c.legs else None
    turned = frame @ surface_mod.turn(m, target, dt, c.smoothing, plane, ground)
    moved = surface_mod.moved_fields(new, frame)
    kept = planted & before.planted & (new.steps == before.steps)
    if kept.any():
        feet = np.array(moved["feet"], copy=True)
        feet[kept] = before.feet[kept]
        moved["feet"] = _frozen(feet)
    return dataclasses.replace(new, surface=_frozen(turned), **moved)


def _finish(frame, found):
    """What a ``_rig_frame`` returns once sent its footholds (None: it asked for none)."""
    try:
        frame.send(found)
    except StopIteration as stop:
        return stop.value
    raise RuntimeError("a rig's frame did not finish")


class _RigFloats:
    """Per-config constants of a rig's frame as Python floats and lists."""

    def __init__(self, c: WalkerConfig):
        self.rest = c.rest.tolist()
        self.hips = c.hips.tolist()
        self.body_params = c.body_params
        self.curves = c.swing_curve.tolist()
        # body.settle keeps planted feet within the planner's soft radii, body.keep_in_reach within its hard ones
        self.soft_radii = c.gait_params.stretch_soft.tolist()
        self.reach_radii = c.gait_params.stretch_hard.tolist()
        self.last = None  # (state, its ``_state_lists``) of the last state ``_rig_frame`` made for this config
        self.planted = {}  # tuple of airborne flags -> ``planted_of``
        self.planes = [None, None]  # body.settle_turned's plane through the planted feet, kept from frame to frame
        self.turn = (None, None)  # the last tilt (tuple) ``_rig_frame`` made and its ``body.tilt_rotation``

    def planted_of(self, air: list):
        """The planted legs of the airborne flags ``air`` and their constants: (planted flags, indices, hips under the
        body, soft radii, hard radii), made once for each pattern of legs in the air (shared: never changed)."""
        key = tuple(air)
        got = self.planted.get(key)
        if got is None:
            if len(self.planted) >= 256:  # (a rig of many legs: only the patterns of late)
                self.planted.clear()
            on = [i for i, a in enumerate(air) if not a]
            got = self.planted[key] = ([not a for a in air], on, [self.hips[i] for i in on],
                                       [self.soft_radii[i] for i in on], [self.reach_radii[i] for i in on])
        return got


def _rig_floats(config: WalkerConfig) -> _RigFloats:
    return memo(config, "_floats", lambda: _RigFloats(config))


# the state arrays ``_rig_frame`` reads as Python lists, in this order
_STATE_LISTS = ("progress", "swing_duration", "swing_start", "swing_target", "swing_apex", "normals", "steps", "feet",
                "lift_cycle", "body_tilt")


def _state_lists(k: _RigFloats, state: WalkerState) -> list:
    """``state``'s ``_STATE_LISTS`` arrays as lists (shared: copy one before changing it). The state ``_rig_frame``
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


def _apply_list(m, points) -> list:
    """Points [[x, y, z], ...] transformed by the 4x4 matrix with rows ``m`` (nested lists), elementwise in a
    fixed order."""
    (a0, a1, a2, a3), (b0, b1, b2, b3), (c0, c1, c2, c3) = m[0], m[1], m[2]
    return [[(a0 * x + a1 * y) + (a2 * z + a3), (b0 * x + b1 * y) + (b2 * z + b3), (c0 * x + c1 * y) + (c2 * z + c3)]
            for x, y, z in points]


def _velocities_at(v, w, origin, points) -> list:
    """Velocities [[x, y, z], ...] of ``points`` moving with a body whose ``origin`` moves at ``v`` and turns at
    ``w`` (three floats each): ``v + w x (p - origin)``."""
    vx, vy, vz = v
    wx, wy, wz = w
    ox, oy, oz = origin
    out = []
    for px, py, pz in points:
        bx, by, bz = px - ox, py - oy, pz - oz
        out.append([vx + (wy * bz - wz * by), vy + (wz * bx - wx * bz), vz + (wx * by - wy * bx)])
    return out


def _lift(cfg: WalkerConfig, rest_w: list, feet_plan: list, air: list, origin, v, w, dt: float,
          phase: float, cycle: int, lift_cycle: list, hips_est: list, hip_vel: list, fast: bool, landed: list):
    """``gait.plan_floats`` for one rig (lists in; ``phase``, ``cycle``, ``lift_cycle``, ``fast``: the state's;
    ``hips_est``: the hips under the body with last frame's offset; ``landed``: the legs whose foot landed this frame,
    see ``gait.plan``) and, when it lifts legs, what their foothold search needs: (phase, cycle, fast, the plan's
    lift cycles (a new list, or None: no lift), lifting legs, their durations, aims, hips at landing and rest points
    at landing)."""
    lift, target, duration, phase, cycle, lift_cycle, fast = gait.plan_floats(
        cfg.gait_params, rest_w, feet_plan, air, origin, v, w, dt, phase, cycle, lift_cycle, hips_est, hip_vel, fast,
        landed)
    if True not in lift:
        return phase, cycle, fast, None, [], [], [], [], []
    idx = [i for i, x in enumerate(lift) if x]
    rest = [rest_w[i] for i in idx]
    dur, hip_landing, rest_landing = [], [], []
    for i, (rx, ry, rz), (ux, uy, uz) in zip(idx, rest, _velocities_at(v, w, origin, rest), strict=True):
        du = duration[i]
        hx, hy, hz = hips_est[i]
        hvx, hvy, hvz = hip_vel[i]
        hip_landing.append([hx + hvx * du, hy + hvy * du, hz + hvz * du])
        rest_landing.append([rx + ux * du, ry + uy * du, rz + uz * du])
        dur.append(du)
    return phase, cycle, fast, lift_cycle, idx, dur, [target[i] for i in idx], hip_landing, rest_landing


_LANDING = 1e-9  # a swing this close to its end lands (the frames' sum of dt / duration falls short of 1 by rounding)


def _advanced(progress: float, share: float) -> float:
    """A swing's progress after a frame that is ``share`` of its duration: 1 (landed) once it is within ``_LANDING`` of
    the end, so a swing of a whole number of frames lands on its last frame rather than one frame later at
    0.9999999999999999 (hanging a frame over its foothold, out of the body's support and the planted IK)."""
    p = progress + share
    return 1.0 if p >= 1.0 - _LANDING else p


def _rig_frame(cfg: WalkerConfig, state: WalkerState, inputs: BodyInput, dt: float):
    """One rig's frame, a generator the driver (``_step_rigs``) advances: it yields its lift request (None, or
    (lifting legs, aims, their rest points, hips at landing, rest points at landing, swing starts, the body's offset
    at their rest points, the normals of the surfaces they lift from), lists) and
    receives the footholds found ((ok, points, normals, apex) lists; None without a request); it returns the new
    state without IK (joints and ik_status None) and what the IK needs: (final body, feet (L,3), planted flags, the
    spine's bend or None).
    Unchanged arrays are shared with ``state``."""
    k = _rig_floats(cfg)
    m = np.asarray(inputs.matrix, dtype=float)
    ml = m.tolist()
    vl = np.asarray(inputs.velocity, dtype=float).tolist()
    wl = np.asarray(inputs.angular_velocity, dtype=float).tolist()
    origin = (ml[0][3], ml[1][3], ml[2][3])
    rest_w = _apply_list(ml, k.rest)

    # 1. advance swings
    lists = _state_lists(k, state)
    s_progress, s_duration, s_start, s_target, s_apex, s_normals, s_steps, s_feet, s_lift_cycle_l, s_tilt = lists
    s_turn = k.turn[1] if k.turn[0] is s_tilt else body_mod.tilt_rotation(s_tilt)  # (the tilt's rotation, once)
    # (progress, in the air, landed this frame, feet now and the planner's feet: the planted legs' entries as they
    # are, then one pass over the legs in the air)
    # the planner sees an animal's foot that lands this frame where it lands (the bird's 2-frame swings: else
    # mid-swing, behind its target, so it stepped again at once); insects and robots as before (their last frame's
    # feet: with the landed feet, test_climb's spider walking up a wall tilted 0.21 rad off it on frames 200-250)
    n = len(s_progress)
    progress, feet_plan, air, landed = list(s_progress), list(s_feet), [False] * n, [False] * n
    feet_now = s_feet  # feet that landed are exactly on their targets
    moved = []  # the rows of the feet that will not be the state's: landed here, swinging below
    animal = cfg.feet is not None
    for i, p in enumerate(s_progress):
        if p < 1.0:
            p = progress[i] = _advanced(p, dt / s_duration[i])
            if p < 1.0:
                air[i] = True
                feet_plan[i] = s_target[i]
            else:
                landed[i] = True
                if feet_now is s_feet:
                    feet_now = list(s_feet)
                feet_now[i] = s_target[i]
                moved.append(i)
                if animal:
                    feet_plan[i] = s_target[i]
        elif p != 1.0:  # (a progress past 1, or NaN: planted)
            progress[i] = 1.0

    # 2. plan; the hips under this frame's body with last frame's offset, for the over-stretch prediction of the
    # planted feet but those that landed this frame
    est = body_mod.offset_body(state.body_height, s_tilt, m, origin, s_turn)
    hips_est = _apply_list(ml if est is m else est.tolist(), k.hips)
    hip_vel = _velocities_at(vl, wl, origin, hips_est)
    phase, cycle, fast, plan_lift_cycle, idx, dur, aims, hip_landing, rest_landing = _lift(
        cfg, rest_w, feet_plan, air, origin, vl, wl, dt, state.phase, state.cycle, s_lift_cycle_l, hips_est, hip_vel,
        state.fast, landed)
    lift_cycle, swing_start, swing_target = state.lift_cycle, state.swing_start, state.swing_target
    duration, apex, normals, steps = state.swing_duration, state.swing_apex, state.normals, state.steps
    lift_cycle_l, ss, tg, du, ap, nr, sp = s_lift_cycle_l, s_start, s_target, s_duration, s_apex, s_normals, s_steps
    up = state.swing_up
    if not idx:
        yield None
    else:
        rest_lift = [rest_w[i] for i in idx]
        rise = body_mod.tilt_rise(s_tilt, origin, rest_lift, s_turn)
        ok, pts, nrm, apx = yield (idx, aims, rest_lift, hip_landing, rest_landing, [feet_now[i] for i in idx],
                                   [state.body_height + u for u in rise], [s_normals[i] for i in idx])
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
            if up is not None:  # a climbing rig's swings rise away from the surface left and the one landed on
                # (high enough to pass the edges on the way: the search's ``footholds._swing_over``)
                up = np.array(up, copy=True)
                up[lifted] = surface_mod.swing_up(state.normals[lifted], normals[lifted])
                up.setflags(write=False)

    # 3. feet in the air follow their arcs; planted feet are copied bit-for-bit
    feet = feet_now
    for i, p in enumerate(progress):
        if 0.0 < p < 1.0:
            if feet is feet_now:
                feet = list(feet_now)
            feet[i] = swing.point(ss[i], tg[i], p, ap[i], k.curves[i]) if up is None else swing.point(
                ss[i], tg[i], p, ap[i], k.curves[i], up[i].tolist())
            moved.append(i)

    # 4. body offset from the planted feet, lowered again where it would pull a planted foot out of reach
    planted, on, hips_on, soft_on, hard_on = k.planted_of(air)
    fp = [feet[i] for i in on]
    rp = [rest_w[i] for i in on]
    h, tilt, turn = body_mod.settle_turned(k.body_params, fp, rp, state.body_height, s_tilt, dt,
                                           (_apply_list(ml, hips_on), soft_on, origin) if on else None, k.planes)
    # last frame's offset again: the final body is est
    settled = h == state.body_height and _same_offset(h, tilt, state.body_height, s_tilt)
    final = est if settled else body_mod.offset_body(h, tilt, m, origin, turn)
    if final is m:
        final = np.array(final, copy=True)
    if on:
        final = body_mod.keep_in_reach(k.body_params, final, [hips_est[i] for i in on] if settled else _apply_list(
            final.tolist(), hips_on), fp, rp, hard_on, h, tilt, origin, turn)
    heights = bend = None
    if cfg.spine is not None:  # each leg group carried by its own legs: the body's lift, the spine's bend
        heights, final, bend = _spine_of(cfg, state.spine_height.tolist(), m, final, feet, rest_w, planted, dt,
                                         k.body_params.time_constant, state.spine_bend.tolist())
    feet_a = state.feet if feet is s_feet else _with_rows(state.feet, moved, feet)

    # 5. the state, its legs unsolved (the driver attaches the IK); what the IK needs
    final.setflags(write=False)  # always a new array here (never ``m``)
    if progress == s_progress:
        progress, progress_a = s_progress, state.progress
    else:
        progress_a = _frozen(progress)
    new = _new_state({
        "time": state.time + dt, "feet": feet_a, "swing_start": swing_start, "swing_target": swing_target,
        "progress": progress_a, "swing_duration": duration, "swing_apex": apex, "normals": normals,
        "phase": float(phase), "cycle": int(cycle), "lift_cycle": lift_cycle, "body_height": float(h),
        "body_tilt": _frozen(tilt), "joints": None, "steps": steps, "ik_status": None, "body_matrix": final,
        "foot_frames": None, "foot_pitch": None, "fast": fast})
    if up is not None:
        new.__dict__.update(swing_up=up, surface=state.surface)
    if heights is not None:
        new.__dict__.update(spine_height=_frozen(heights), spine_bend=_frozen(bend))
    k.last = (new, [progress, du, ss, tg, ap, nr, sp, feet, lift_cycle_l, tilt])  # in _STATE_LISTS' order
    k.turn = (tilt, turn)
    return new, (final, feet_a, planted, bend)


def _search_lifts(b: WalkerBatch, lifts: list, grounds) -> list:
    """The foothold searches of every lift request (``_rig_frame``'s, None: none) of every rig: rigs with the same
    search settings on the same ground share one search (their legs stacked, one ground call per kind of cast and
    round), all searches driven together. Returns per rig (ok, points, normals, apex) as lists, or None."""
    out = [None] * len(lifts)
    live = [r for r, request in enumerate(lifts) if request is not None]
    groups: dict = {}
    if len(live) == 1:  # one rig lifting: its search alone
        groups[None] = live
    else:
        for r in live:
            groups.setdefault((footholds._search_key(b.configs[r]), id(grounds[r])), []).append(r)
    members, gens = [], []
    for rigs in groups.values():
        cfg = b.configs[rigs[0]]
        if len(rigs) == 1:
            legs, aims, rest, hip_landing, rest_landing, start, height, leaving = lifts[rigs[0]]
            search = footholds._search_of(cfg)
        else:
            parts = [lifts[r] for r in rigs]
            legs = [b.starts[r] + i for r, part in zip(rigs, parts, strict=True) for i in part[0]]
            aims, rest, hip_landing, rest_landing, start, height, leaving = (
                [row for part in parts for row in part[j]] for j in range(1, 8))
            search = _search_legs(b, cfg)
        members.append(rigs)
        # the lifting legs' point rows in one conversion (each (m,3) block of it a contiguous array)
        points = np.array([aims, rest, hip_landing, rest_landing, start] + ([leaving] if search.climb else []))
        gens.append(footholds._footholds_gen(search, np.array(legs, dtype=np.intp), points[0], points[1], points[2],
                                   grounds[rigs[0]], points[3], start=points[4], height=np.array(height),
                                   leaving=points[5] if search.climb else None))
    for rigs, found in zip(members, footholds._run_casts(gens), strict=True):
        ok, pts, nrm, apx = (a.tolist() for a in found)
        if len(rigs) == 1:
            out[rigs[0]] = ok, pts, nrm, apx
            continue
        at = 0
        for r in rigs:
            n = len(lifts[r][0])
            out[r] = ok[at:at + n], pts[at:at + n], nrm[at:at + n], apx[at:at + n]
            at += n
    return out


def _search_legs(b: WalkerBatch, c: WalkerConfig) -> footholds._SearchLegs:
    """The search of config ``c``'s settings over batch ``b``'s stacked legs."""
    key = footholds._search_key(c)
    found = b.search_legs.get(key)
    if found is None:
        found = b.search_legs[key] = footholds._SearchLegs(c, b)
    return found


def _land_feet(config: WalkerConfig, feet: np.ndarray, normals: np.ndarray, m: np.ndarray, legs: np.ndarray,
               frames: np.ndarray | None, ground: Ground, turn: np.ndarray | None = None):
    """``(feet, normals, foot_frames)`` with the footholds of ``legs`` turned into ankles for the legs that have a
    foot. The foothold was found under the aimed ankle; the sole's centre lies beside the ankle (a heel behind
    it, a paw in front), so the ground is cast again under the sole's centre, and the foot laid flat on that
    surface, heading with the body ``m`` (turned on by ``turn`` (L,3) rotation vectors: where it will head at
    landing), gives the ankle (over the aim on flat ground). Their lift-off frames become the landing frames
    they had (``frames`` None: a new state, lift-off = landing)."""
    with_foot = legs[config.foot_bones[legs] > 0]
    n = config.legs
    feet = np.array(feet, dtype=float, copy=True)
    normals = np.array(normals, dtype=float, copy=True)
    out = np.broadcast_to(np.eye(3), (n, 2, 3, 3)).copy() if frames is None else np.array(frames, copy=True)
    if len(with_foot):
        hits, up = feet[with_foot], normals[with_foot]
        rotation = m[:3, :3]
        if turn is not None:
            rotation = np.array([rotation_from_vector(t) @ rotation for t in turn[with_foot]])
        offset, _ = foot_mod.landing(config.feet, with_foot, np.zeros_like(hits), up, rotation)
        sole = hits - horizontal(offset)
        hit, pts, nrm = _cast_down(ground, sole, np.full(len(sole), config.ray_height),
                                   config.ray_height + config.max_ray_distance)
        good = hit & (nrm[:, 2] >= np.cos(config.slope_limit))
        hits = np.where(good[:, None], pts, hits)
        up = np.where(good[:, None], nrm, up)
        ankles, landing = foot_mod.landing(config.feet, with_foot, hits, up, rotation)
        feet[with_foot] = ankles
        normals[with_foot] = up
        out[with_foot, 0] = landing if frames is None else out[with_foot, 1]
        out[with_foot, 1] = landing
    return feet, normals, out


def _feet_of(c: WalkerConfig, before: WalkerState, new: WalkerState, inputs: BodyInput, ground: Ground) -> WalkerState:
    """``new`` (the frame's state, stepped from ``before``) for a rig with feet: the feet that lifted this frame get
    the ankle above their footholds as their swing target (``_land_feet``; a lifting foot heads where the body will
    head when it lands: its angular velocity over the swing), the feet in the air follow the swing path at its own
    progress (``foot.in_air``: it waits for the toe-off), and each foot gets its heel-up roll (``foot_pitch``): the
    toe-off's, and, while its toes are down (planted, or rolling up at lift-off), at least what brings its ankle
    within its chain's reach (``foot.stretch_pitch``: a foot the body has left behind rises onto its toes rather
    than hang over the ground), never a roll that slides a touching sole point (``foot.unslipped``). ``feet`` stay
    the flat ankles (the body depends only on the planted ones, so it is the frame's own); the chains' targets add
    the roll (``_ik_targets``)."""
    m = np.asarray(inputs.matrix, dtype=float)
    lifted = np.flatnonzero(new.steps > before.steps)
    frames = before.foot_frames
    if frames is None:  # a state made without feet: each foot flat on its foothold, heading with the body
        frames = np.broadcast_to(np.eye(3), (c.legs, 2, 3, 3)).copy()
        legs = c.feet.legs
        flat = foot_mod.frames(c.feet.rows(legs), before.normals[legs], foot_mod.headings(c.feet, legs, m[:3, :3]))
        frames[legs, 0] = frames[legs, 1] = flat
    target, normals = new.swing_target, new.normals
    if len(lifted):
        turn = np.asarray(inputs.angular_velocity, dtype=float) * new.swing_duration[:, None]
        target, normals, frames = _land_feet(c, target, normals, m, lifted, frames, ground, turn)
    feet = new.feet
    legs = c.feet.legs
    progress = new.progress[legs]
    travel, frame, pitch = foot_mod.in_air(c.feet, legs, progress, frames[legs, 0], frames[legs, 1])
    air = (progress < 1.0) & (travel > 0.0)
    if air.any():
        feet = np.array(feet, copy=True)
        rows = legs[air]
        start, tg, apex = new.swing_start[rows].tolist(), target[rows].tolist(), new.swing_apex[rows].tolist()
        curves = c.swing_curve[rows].tolist()
        for j, (i, t) in enumerate(zip(rows.tolist(), travel[air].tolist(), strict=True)):
            feet[i] = swing.point(start[j], tg[j], t, apex[j], curves[j])
    toes = ~air  # planted, or rolling up about its toes at lift-off
    if toes.any():
        rows = legs[toes]
        hips = hips_of(c, new, rows)
        reach = _STRETCH_REACH * c.total_length[rows]
        if c.max_reach is not None:
            reach = np.minimum(reach, c.max_reach[rows])
        needed = foot_mod.stretch_pitch(c.feet, rows, frame[toes], feet[rows], hips, reach)
        pitch = pitch.copy()
        pitch[toes] = foot_mod.unslipped(c.feet.rows(rows), np.maximum(pitch[toes], needed))
    every = np.zeros(c.legs)
    every[legs] = pitch
    if target is new.swing_target and feet is new.feet:
        new.__dict__.update(foot_frames=frames, foot_pitch=_frozen(every))  # just made: nobody else holds it yet
        return new
    return dataclasses.replace(new, swing_target=_frozen(target), feet=_frozen(feet), normals=_frozen(normals),
                               foot_frames=_frozen(frames), foot_pitch=_frozen(every))


_STRETCH_REACH = 0.99  # share of its chain's length within which a foot's roll brings its ankle (the IK's margin)


def _ik_targets(c: WalkerConfig, state: WalkerState) -> np.ndarray:
    """The chains' targets: ``state.feet``, plus each rolled foot's roll (``foot_pitch``) for a rig with feet, each
    brought within ``max_reach`` of its hip (where the config has one) along the line from the hip."""
    pitch = state.foot_pitch
    targets = state.feet
    if c.feet is not None and pitch is not None and pitch.any():
        legs = c.feet.legs
        legs = legs[pitch[legs] != 0.0]
        frames = state.foot_frames
        _, frame, _ = foot_mod.in_air(c.feet, legs, state.progress[legs], frames[legs, 0], frames[legs, 1])
        targets = np.array(targets, copy=True)
        targets[legs] += foot_mod.roll_offset(c.feet, legs, frame, pitch[legs])
    if c.max_reach is None:
        return targets
    return _within_reach(c, targets, hips_of(c, state))


def _within_reach(c: WalkerConfig, targets: np.ndarray, hips: np.ndarray) -> np.ndarray:
    """``targets`` (L,3), those farther than ``c.max_reach`` from their ``hips`` brought onto it along the line from
    the hip (a new array; ``targets`` itself when none is)."""
    away = targets - hips
    distance = np.linalg.norm(away, axis=1)
    over = distance > c.max_reach
    if not over.any():
        return targets
    targets = np.array(targets, copy=True)
    targets[over] = hips[over] + away[over] * (c.max_reach[over] / distance[over])[:, None]
    return targets


def _ik_planted(c: WalkerConfig, state: WalkerState) -> np.ndarray:
    """The chains solved as planted (with the retry iterations): the planted ones and, for a rig with feet, those
    whose toes are still down at lift-off (their roll is on the ground)."""
    if c.feet is None:
        return state.planted
    return state.planted | ((c.foot_bones > 0) & (state.progress <= foot_mod.TOE_OFF))


def foot_rotations(config: WalkerConfig, state: WalkerState) -> np.ndarray | None:
    """(L,3,3) world rotation of each leg's foot from its rest pose (identity for legs without a foot), None for a
    config without feet: what the foot bones are turned by, hung from the solved chain's end."""
    if config.feet is None or state.foot_frames is None:
        return None
    pitch = state.foot_pitch if state.foot_pitch is not None else np.zeros(config.legs)
    return foot_mod.rotations(config.feet, state.progress, state.foot_frames[:, 0], state.foot_frames[:, 1], pitch)


def _solve_rigs(b: WalkerBatch, bodies: list, normals: list) -> list:
    """FABRIK for every rig's (final body, feet, planted flags, spine bend or None) with its feet's ``normals`` (the
    climbing rigs' knee poles): rigs with the same IK settings and joint count share one ``fabrik.solve``. Returns
    (joints, ik_status) per rig, read-only."""
    cfgs = b.configs
    out = [None] * len(bodies)
    for r, c in enumerate(cfgs):
        if not c.legs:
            out[r] = (_frozen(np.zeros((0, c.chain_rest.shape[1], 3))), _frozen(np.zeros(0, np.int8), np.int8))
    for rigs in b.solve_groups:
        if len(rigs) == 1:
            final, feet, planted, bend = bodies[rigs[0]]
            res = _solve(cfgs[rigs[0]], final, feet, np.array(planted), bend, normals[rigs[0]])
        else:
            res = _solve_group([cfgs[r] for r in rigs], [bodies[r][0] for r in rigs], [bodies[r][1] for r in rigs],
                               [np.array(bodies[r][2]) for r in rigs], bends=[bodies[r][3] for r in rigs],
                               normals=[normals[r] for r in rigs])
        _split_solved(res, cfgs, rigs, out)
    return out


def _split_solved(res: fabrik.FabrikResult, cfgs, rows: list, out: list):
    """``out[r] = (joints, ik_status)`` of each of ``rows`` (in order, ``cfgs[r].legs`` chains each) from one solve's
    result, read-only (views of one array when several rows shared the solve)."""
    pos = _frozen(res.positions)
    st = _frozen(res.status, np.int8)
    if len(rows) == 1:
        out[rows[0]] = (pos, st)
        return
    at = 0
    for r in rows:
        n = cfgs[r].legs
        out[r] = (pos[at:at + n], st[at:at + n])
        at += n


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
                res = _solve(cfgs[j], states[j].body_matrix, _ik_targets(cfgs[j], states[j]),
                             _ik_planted(cfgs[j], states[j]), states[j].spine_bend, _knee_normals(states[j]))
            else:
                res = _solve_group([cfgs[j] for j in chunk], [states[j].body_matrix for j in chunk],
                                   [_ik_targets(cfgs[j], states[j]) for j in chunk],
                                   [_ik_planted(cfgs[j], states[j]) for j in chunk], frames=True,
                                   bends=[states[j].spine_bend for j in chunk],
                                   normals=[_knee_normals(states[j]) for j in chunk])
            _split_solved(res, cfgs, chunk, out)
            if i is not None:
                chunk, chains = [i], cfgs[i].legs
    return out


def with_joints(state: WalkerState, joints: np.ndarray, ik_status: np.ndarray) -> WalkerState:
    """``state`` with its solved chains (from ``solve_joints``) attached: a shallow copy of the frozen state with
    the two fields set (``dataclasses.replace`` runs ``__init__`` through every field, 4x the cost; a state has no
    ``__post_init__``)."""
    new = object.__new__(WalkerState)
    fields = vars(new)
    fields.update(vars(state))
    fields["joints"], fields["ik_status"] = _frozen(joints), _frozen(ik_status, np.int8)
    return new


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
