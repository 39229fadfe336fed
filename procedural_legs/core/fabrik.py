"""Batch FABRIK: bend many leg chains toward their foot targets in one vectorised call.

FABRIK (Forward And Backward Reaching IK) alternates two passes over a chain of joints: the
forward pass pins the tip to the target and walks toward the root, re-placing every joint at its
segment length from the joint after it; the backward pass pins joint 0 to the root and walks back
out. Lengths are exact after every pass, the root is exact after every backward pass.

Everything here is plain numpy (no bpy, no mathutils) and works on whole (legs, joints, 3) arrays:
numpy costs about a microsecond per call whatever the array size, so the loops below run over
joints (3-6) and iterations, never over chains.

Conventions
-----------
* ``positions[l, 0]`` is the root joint (hip), ``positions[l, J - 1]`` the tip (foot).
* Chains with fewer joints share one call through padding: ``J`` is the largest joint count and
  ``joint_counts[l]`` the real count of chain ``l``. Padded entries of ``positions`` and ``lengths``
  are ignored (padded lengths are taken as 0, padded joints start at the real tip), which makes the
  padded joints ride along on the tip, so every output has them equal to the real tip, and
  ``distance`` is measured from the real tip. Limits on padded joints are ignored.
  ``joint_counts`` must be integers in [2, J] (ValueError otherwise); None means all J.
* The upward bias of the write-up: before solving, the non-root joints are moved by
  ``bias[l] * up[l]``, so the knees start every solve from the same side and bend the same way
  frame after frame (a larger bias makes the leg look stiffer).
* Limits are per joint: joint ``j`` relates the parent segment (``j - 1 -> j``) and the child
  segment (``j -> j + 1``), so only interior joints ``1 .. count - 2`` can carry one; entries on the
  root and tip are ignored. They are applied in both passes, as a projection of the segment being
  placed onto the nearest allowed direction. A hinge keeps its current angle (read from the input
  pose, then carried from step to step) as a reference and unwraps every new angle next to it
  before clamping, so an over-bent knee stays on the boundary it crossed instead of flipping to the
  other end of its range, within a solve and from frame to frame.
* Straight chains lying on the root->target line cannot bend by themselves; they are bowed out
  toward (in order of preference) the bend side of their first one-sided hinge, the pole, up.
  A hinge resting on the end of its range (a straight knee that may bend one way only) is turned
  a little into its range before the solve. Caveat: a bias whose ``up`` pushes knees against their
  hinge range can still pin a leg straight (status STALLED): point ``up`` to the side knees bend.

One implementation serves every batch size: its numpy calls run over joints (3-6) and
iterations, never over chains, so 1 chain and 6000 chains take the same calls (about 140 for the
checks and setup, about 45 per iteration of a 4-joint batch, every chain of a batch riding along
until the slowest one stops). A large batch costs its arithmetic; a small one costs those calls
(a microsecond or so each): on 6 chains it is slower than a Python-float loop over the chains
would be (benchmarks/bench_fabrik.py measures both, the loop being the benchmark's own peer).
"""

from __future__ import annotations

import enum
import functools
import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "LIMIT_CONE",
    "LIMIT_HINGE",
    "LIMIT_NONE",
    "FabrikResult",
    "JointLimits",
    "Status",
    "limit_violation",
    "solve",
]

LIMIT_NONE = 0
LIMIT_HINGE = 1
LIMIT_CONE = 2

# Coordinates and lengths beyond this are treated as degenerate input: squaring them in a norm
# would overflow to inf, and no rig is a googol metres long.
_MAX_MAGNITUDE = 1e100
# Segments shorter than this (absolute, or relative to the chain) count as zero-length.
_MIN_LENGTH = 1e-100
# Relative size under which two joints count as coincident, a segment as zero-length, or the
# target as sitting on the root.
_COINCIDENT = 1e-9
# A chain whose interior joints all lie within this fraction of its length from the root->target
# line cannot bend (every FABRIK pass keeps it on that line): it gets nudged sideways first.
_COLLINEAR = 1e-3
_COLLINEAR_NUDGE = 0.05
# Tolerance used to accept a previous pose as already obeying the joint limits (radians).
_LIMIT_SLACK = 1e-9
# Finished chains are dropped from the working arrays once at least this many (and a quarter of
# them) have piled up: below that, computing them along costs less than the gathers.
_COMPACT_MIN = 32

_Z_UP = np.array([0.0, 0.0, 1.0])

# np.einsum without its Python wrapper (np.einsum calls it as it is when not optimising): the wrapper is
# about a third of the call on small arrays, and the solve makes a dozen such calls per iteration.
try:
    from numpy._core.multiarray import c_einsum as _einsum  # numpy 2
except ImportError:
    try:
        from numpy.core.multiarray import c_einsum as _einsum  # numpy 1.x
    except ImportError:
        _einsum = np.einsum

# ndarray.any()/.all() go through a Python wrapper that costs more than the reduction on small arrays.
_any = functools.partial(np.logical_or.reduce, axis=None)
_all = functools.partial(np.logical_and.reduce, axis=None)


class Status(enum.IntEnum):
    SOLVED = 0  # tip within tolerance of the target
    UNREACHABLE = 1  # target at or beyond the chain's total length: chain points straight at it
    MAX_ITERATIONS = 2  # iteration budget spent; best pose seen is returned
    STALLED = 3  # improvement per iteration fell under stall_tolerance; best pose seen is returned
    DEGENERATE = 4  # input unusable (see solve); the previous pose, or a rest pose, is returned


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits, arrays shaped (L, J) (``axis``: (L, J, 3)).

    ``kind``: LIMIT_NONE, LIMIT_HINGE or LIMIT_CONE.
    Hinge: the child segment is the parent segment turned by a signed angle within
    [``min_angle``, ``max_angle``] (right-handed) about the world-space unit ``axis`` made
    perpendicular to the parent, as a knee's axis is to its thigh; the walker should pass the
    rig's current knee axis each frame. (Turning about the raw axis instead would copy the
    thigh's along-axis part into the shin, and a free hip then lets the leg drift along the axis
    frame after frame until the hinge loses its grip.)
    Cone: the child segment may swing at most ``cone_angle`` away from the parent's direction.
    """

    kind: np.ndarray
    axis: np.ndarray
    min_angle: np.ndarray
    max_angle: np.ndarray
    cone_angle: np.ndarray

    @classmethod
    def empty(cls, legs: int, joints: int) -> JointLimits:
        """No limits anywhere: fill in the joints you want to constrain."""
        return cls(
            kind=np.zeros((legs, joints), np.int8),
            axis=np.tile(np.array([1.0, 0.0, 0.0]), (legs, joints, 1)),
            min_angle=np.full((legs, joints), -math.pi),
            max_angle=np.full((legs, joints), math.pi),
            cone_angle=np.full((legs, joints), math.pi),
        )


@dataclass(frozen=True)
class FabrikResult:
    positions: np.ndarray  # (L, J, 3) solved joint positions, world units (metres)
    iterations: np.ndarray  # (L,) int32, 0 when no iteration was needed
    distance: np.ndarray  # (L,) final tip-to-target distance; inf where the target is unusable
    #                       (not finite or beyond 1e100, i.e. a DEGENERATE chain)
    status: np.ndarray  # (L,) int8 Status values


# --------------------------------------------------------------------------------------------
# Small vector helpers over (..., 3) arrays
# --------------------------------------------------------------------------------------------


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    if a.ndim == 2 and b.ndim == 2:
        return _einsum("ij,ij->i", a, b)  # the explicit form parses faster than "..."
    return _einsum("...i,...i->...", a, b)


def _norm(a: np.ndarray) -> np.ndarray:
    return np.sqrt(_dot(a, a))


_NEXT = np.array([1, 2, 0])
_PREV = np.array([2, 0, 1])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b over the last axis; np.cross costs ~20 us per call in argument handling alone."""
    return a[..., _NEXT] * b[..., _PREV] - a[..., _PREV] * b[..., _NEXT]


def _rotate(v: np.ndarray, axis: np.ndarray, cos: np.ndarray, sin: np.ndarray) -> np.ndarray:
    """Rodrigues rotation of v about the unit axis (angle given by its cos and sin, shaped (...))."""
    cos = cos[..., None]
    return v * cos + _cross(axis, v) * sin[..., None] + axis * (_dot(axis, v)[..., None] * (1.0 - cos))


def _perpendicular(v: np.ndarray, *preferred: np.ndarray) -> np.ndarray:
    """Unit vectors perpendicular to the unit vectors v: the first ``preferred`` vector whose part
    across v is usable, else a fixed choice. Deterministic, never NaN."""
    out = np.zeros_like(v)
    found = np.zeros(v.shape[:-1], bool)
    for number, pref in enumerate(preferred):
        p = pref - v * _dot(pref, v)[..., None]
        n = _norm(p)
        use = ~found & (n > 1e-6 * np.maximum(_norm(pref), 1e-300))
        if number == 0 and _all(use):  # the usual case (a hinge axis across its segment): no masking
            return p / n[..., None]
        out[use] = p[use] / n[use, None]
        found |= use
    if not _all(found):
        # Cross with the world axis least aligned with v: always well conditioned.
        vb = v[~found]
        helper = np.where((np.abs(vb[..., 0]) < 0.9)[..., None], np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
        c = _cross(vb, helper)
        out[~found] = c / _norm(c)[..., None]
    return out


def _wrap_angle(a: np.ndarray) -> np.ndarray:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _bend_normal(axis: np.ndarray, segment: np.ndarray) -> np.ndarray:
    """The hinge axis made perpendicular to a segment (unit vectors): a knee's axis always is
    perpendicular to the thigh, whichever way the free hip turned the thigh. Always a unit
    vector perpendicular to the segment (so turning about it keeps lengths exact); where the
    segment lies along the axis, any such vector (the hinge has no say there)."""
    return _perpendicular(segment, axis)


def _hinge_angle(parent: np.ndarray, child: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Signed bend angle from parent to child about the hinge axis made perpendicular to the
    parent (child projected onto the bend plane)."""
    normal = _bend_normal(axis, parent)
    return np.arctan2(_dot(_cross(parent, child), normal), _dot(parent, child))


def _nearest_in_range(angle: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Clamp an angle into [lo, hi], choosing the boundary nearer around the circle (so a knee
    bent far backwards is read as over-bent, not as straight)."""
    inside = (angle >= lo) & (angle <= hi)
    to_lo = np.abs(_wrap_angle(angle - lo))
    to_hi = np.abs(_wrap_angle(angle - hi))
    return np.where(inside, angle, np.where(to_lo <= to_hi, lo, hi))


# --------------------------------------------------------------------------------------------
# Working set: per-chain arrays of the chains still iterating, in joint-major layout
# --------------------------------------------------------------------------------------------


class _Limits:
    """Joint limits of the working chains, joint-major: (J, n) and (J, n, 3)."""

    def __init__(self, is_hinge, is_cone, axis, lo, hi, cos_cone, sin_cone, theta):
        self.is_hinge = is_hinge
        self.is_cone = is_cone
        self.axis = axis
        self.lo = lo
        self.hi = hi
        self.cos_cone = cos_cone
        self.sin_cone = sin_cone
        # Current hinge angle per joint. New angles are unwrapped next to it before clamping, so a
        # joint pushed past a boundary stays on that boundary instead of jumping to the other one.
        self.theta = theta
        self.hinge_at = [bool(x) for x in is_hinge.any(axis=1)]
        self.hinge_everywhere = [bool(x) for x in is_hinge.all(axis=1)]
        self.cone_at = [bool(x) for x in is_cone.any(axis=1)]

    def take(self, idx: np.ndarray) -> _Limits:
        return _Limits(
            self.is_hinge[:, idx],
            self.is_cone[:, idx],
            self.axis[:, idx],
            self.lo[:, idx],
            self.hi[:, idx],
            self.cos_cone[:, idx],
            self.sin_cone[:, idx],
            self.theta[:, idx].copy(),
        )

    def constrain(self, k: int, fixed: np.ndarray, free: np.ndarray, free_is_child: bool, hint):
        """Project the unit direction ``free`` of one segment at joint k so that the joint obeys
        its limit; ``fixed`` is the unit direction of the other segment at that joint."""
        out = free
        if self.hinge_at[k]:
            # Bend about the axis made perpendicular to the fixed segment; the two segments then
            # span the bend plane. (In the backward pass fixed is the parent, as in the
            # definition; the forward pass uses the child, the nearest it can know.)
            normal = _bend_normal(self.axis[k], fixed)
            side = _cross(normal, fixed)  # fixed turned by +90 degrees in the bend plane
            phi = np.arctan2(_dot(free, side), _dot(free, fixed))  # fixed -> free, projected
            theta = phi if free_is_child else -phi  # the joint angle runs parent -> child
            ref = self.theta[k]
            theta = np.clip(ref + _wrap_angle(theta - ref), self.lo[k], self.hi[k])
            rot = theta if free_is_child else -theta
            # Rebuild free as fixed turned by the clamped angle inside the bend plane.
            hinge_dir = fixed * np.cos(rot)[:, None] + side * np.sin(rot)[:, None]
            if self.hinge_everywhere[k]:  # the usual case: every leg has its knee there
                out = hinge_dir
                self.theta[k] = theta
            else:
                is_hinge = self.is_hinge[k]
                out = np.where(is_hinge[:, None], hinge_dir, out)
                self.theta[k] = np.where(is_hinge, theta, ref)
        if self.cone_at[k]:
            cos_cone = self.cos_cone[k]
            c = _dot(fixed, free)
            outside = self.is_cone[k] & (c < cos_cone)
            if outside.any():
                # Swing back onto the cone surface, inside the plane of the two segments (the
                # nearest allowed direction); the hint decides only when they are antiparallel.
                f = fixed[outside]
                side = free[outside] - f * c[outside, None]
                side_len = _norm(side)
                flat = ~(side_len > 1e-9)
                if flat.any():  # antiparallel: any side is as near, take the hint's
                    side[flat] = _perpendicular(f[flat], hint[outside][flat])
                    side_len[flat] = 1.0
                side /= side_len[:, None]
                out = out.copy()
                out[outside] = f * cos_cone[outside, None] + side * self.sin_cone[k][outside, None]
        return out


class _Chains:
    """Per-chain constants of the working set. Lengths are (J-1, n, 1) so they broadcast
    against (n, 1) buffers without a reshape per call."""

    def __init__(self, ids, lengths, roots, targets, hint, limits, inverse_lengths=None):
        self.ids = ids  # row of each working chain in the caller's subset
        self.lengths = lengths
        if inverse_lengths is None and limits is not None:
            inverse_lengths = np.divide(1.0, lengths, out=np.zeros_like(lengths), where=lengths > 0)
        self.inverse_lengths = inverse_lengths
        self.roots = roots
        self.targets = targets
        self.hint = hint  # unit vector across the root->target line: the preferred bend side
        self.limits = limits

    def take(self, idx: np.ndarray) -> _Chains:
        return _Chains(
            self.ids[idx],
            self.lengths[:, idx],
            self.roots[idx],
            self.targets[idx],
            None if self.hint is None else self.hint[idx],
            None if self.limits is None else self.limits.take(idx),
            None if self.inverse_lengths is None else self.inverse_lengths[:, idx],
        )


def _place_limited(anchor, toward, length, k, other, free_is_child, limits, hint, guarded, out):
    """out = anchor + unit(toward - anchor) * length, the direction projected to obey the limit of
    joint k, whose other segment points along the unit vectors ``other``."""
    d = toward - anchor
    n = _norm(d)
    if guarded:
        bad = ~(n > 1e-200)
        if bad.any():
            d[bad] = hint[bad]
            n[bad] = 1.0
    u = d / n[:, None]
    if free_is_child:
        u = limits.constrain(k, other, u, True, hint)
    else:
        # The free segment runs from the new joint to the anchor, i.e. opposite to u.
        u = -limits.constrain(k, other, -u, False, hint)
    np.add(anchor, u * length, out=out)


def _segment_direction(a, b, inverse_length):
    """Unit direction a -> b of a segment whose length is already exact (1/length is 0 for
    padding, whose direction is never used)."""
    return (b - a) * inverse_length


def _place(anchor, toward, length, out, d, s, hint):
    """out = anchor + unit(toward - anchor) * length in six calls with no temporaries (``d`` (n, 3)
    and ``s`` (n, 1) are scratch). With a ``hint``, a zero-length step takes the hint direction."""
    np.subtract(toward, anchor, out=d)
    _einsum("ij,ij->i", d, d, out=s[:, 0])
    if hint is not None:
        _guard(d, s, hint)
    np.sqrt(s, out=s)
    np.divide(length, s, out=s)
    np.multiply(d, s, out=d)
    np.add(anchor, d, out=out)


def _iterate(start, chains, tolerance, max_iterations, stall_tolerance, guarded):
    """Run FABRIK iterations on the working chains (joint-major start pose, (J, n, 3)).

    Each chain stops on its own (tolerance, stall, budget): its best pose goes out at once, its
    iterations, distance and status into the working set's results (masked copies), which go out
    when the set shrinks and at the end. Finished chains keep riding along in the arrays (cheaper
    than a gather for a few) until enough of them pile up to make dropping them worth it. Returns
    positions (J, n, 3), iterations, distance, status, and the rows that produced NaN (only unguarded)."""
    J, n = start.shape[:2]
    out_pos = np.empty_like(start)
    out_iter = np.zeros(n, np.int32)
    out_dist = np.zeros(n)
    out_status = np.zeros(n, np.int8)
    retry = []
    A = start.copy()  # previous iterate (or the start pose)
    # The start pose is no valid chain (bias, moved root), so the first iterate is compared with
    # nothing: it can neither stall nor lose against the start.
    prev_dist = np.full(n, np.inf)
    solved, stalled, spent = (np.int8(x) for x in (Status.SOLVED, Status.STALLED, Status.MAX_ITERATIONS))

    def working_set(chains, A):
        """Buffers and per-joint views for the current working chains (rebuilt after compaction)."""
        m = A.shape[1]
        B = np.empty_like(A)
        limits = chains.limits
        limited = [limits is not None and 1 <= k <= J - 2 and (limits.hinge_at[k] or limits.cone_at[k])
                   for k in range(J)]
        results = (np.zeros(m, np.int32), np.zeros(m), np.zeros(m, np.int8), np.zeros(m, bool))
        return B, list(A), list(B), list(chains.lengths), limited, np.ones(m, bool), np.empty((m, 3)), \
            np.empty((m, 1)), results

    def flush(chains, results, rows):
        """Write the working-set results of ``rows`` (working indices) to the outputs."""
        its, dist, status, nan = results
        ids = chains.ids[rows]
        out_iter[ids] = its[rows]
        out_dist[ids] = dist[rows]
        out_status[ids] = status[rows]
        retry.extend(ids[nan[rows]].tolist())

    B, Av, Bv, lengths, limited, alive, d, s, results = working_set(chains, A)
    hint = chains.hint if guarded else None
    for it in range(max_iterations):
        targets = chains.targets
        # Forward pass: tip on the target, walk toward the root. Joint 0 is skipped: the backward
        # pass overwrites it with the root anyway.
        Bv[-1][...] = targets
        for i in range(J - 2, 0, -1):
            k = i + 1  # joint whose limit relates segment i (being placed) and segment k
            if limited[k]:
                child = _segment_direction(Bv[k], Bv[k + 1], chains.inverse_lengths[k])
                _place_limited(Bv[k], Av[i], lengths[i], k, child, False, chains.limits, chains.hint, guarded, Bv[i])
            else:
                _place(Bv[k], Av[i], lengths[i], Bv[i], d, s, hint)
        # Backward pass: joint 0 on the root, walk out to the tip.
        Bv[0][...] = chains.roots
        for i in range(J - 1):
            if limited[i]:
                parent = _segment_direction(Bv[i - 1], Bv[i], chains.inverse_lengths[i - 1])
                _place_limited(Bv[i], Bv[i + 1], lengths[i], i, parent, True, chains.limits, chains.hint, guarded,
                               Bv[i + 1])
            else:
                _place(Bv[i], Bv[i + 1], lengths[i], Bv[i + 1], d, s, hint)

        np.subtract(Bv[-1], targets, out=d)
        dist = np.sqrt(_einsum("ij,ij->i", d, d))
        improvement = prev_dist - dist
        # NaN (a collapsed segment) fails both comparisons, so it stops the chain too.
        last = it == max_iterations - 1
        finishing = alive.copy() if last else ~((dist > tolerance) & (improvement >= stall_tolerance))
        finishing &= alive
        if _any(finishing):
            its, best_dist, status, nan = results
            bad = finishing & np.isnan(dist)
            if _any(bad):
                nan |= bad
                finishing &= ~bad
            # Best pose seen: the previous iterate if this one got worse. (Poses go out by index at
            # once: a mask broadcast over joints and coordinates makes copyto several times slower.)
            done = np.flatnonzero(finishing)
            out_pos[:, chains.ids[done]] = B[:, done]
            back = finishing & (dist > prev_dist)
            if _any(back):
                worse = np.flatnonzero(back)
                out_pos[:, chains.ids[worse]] = A[:, worse]
            best = np.minimum(dist, prev_dist)  # = prev_dist where back (NaN rows are not written)
            np.copyto(best_dist, best, where=finishing)
            np.copyto(its, it + 1, where=finishing)
            np.copyto(status, np.where(best <= tolerance, solved, np.where(improvement >= stall_tolerance, spent,
                                                                             stalled)), where=finishing)
            alive &= ~(finishing | bad)
            living = np.count_nonzero(alive)
            if living == 0:
                break
            if len(alive) - living >= max(_COMPACT_MIN, len(alive) // 4):
                flush(chains, results, np.flatnonzero(~alive))
                keep_rows = np.flatnonzero(alive)
                chains = chains.take(keep_rows)
                current = B[:, keep_rows]
                dist = dist[keep_rows]
                scratch, current_views, scratch_views, lengths, limited, alive, d, s, results = working_set(
                    chains, current
                )
                A, Av, B, Bv = scratch, scratch_views, current, current_views  # swapped back below
                hint = chains.hint if guarded else None
        A, B = B, A
        Av, Bv = Bv, Av
        prev_dist = dist
    flush(chains, results, np.arange(len(alive)))
    return out_pos, out_iter, out_dist, out_status, np.array(retry, dtype=np.intp)


def _guard(d, s, hint):
    """Replace zero-length step vectors by the hint direction (the guarded retry only)."""
    bad = ~(s[:, 0] > 1e-200)
    if _any(bad):
        d[bad] = hint[bad]
        s[bad] = 1.0


# --------------------------------------------------------------------------------------------
# Input handling
# --------------------------------------------------------------------------------------------


def _array(value, shape, name) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.shape != shape:
        try:
            a = np.broadcast_to(a, shape)
        except ValueError:
            raise ValueError(f"{name} must have shape {shape}, got {np.shape(value)}") from None
    return a


def _bounded(a: np.ndarray, axes) -> np.ndarray:
    """Finite and not absurdly large, per chain (NaN fails the comparison too)."""
    return (np.abs(a) <= _MAX_MAGNITUDE).all(axis=axes)


def _interior_mask(counts: np.ndarray, J: int) -> np.ndarray:
    """(L, J) True on joints 1 .. count - 2, the only ones a limit can act on."""
    j = np.arange(J)
    return (j >= 1) & (j[None, :] <= (counts - 2)[:, None])


def _effective_limits(limits: JointLimits, L: int, J: int, counts: np.ndarray):
    """Limits with padded/root/tip entries switched off, unit axes, and a per-chain flag saying
    whether the limit data itself is usable."""
    kind = np.asarray(limits.kind)
    if kind.shape != (L, J):
        raise ValueError(f"limits.kind must have shape {(L, J)}, got {kind.shape}")
    axis = _array(limits.axis, (L, J, 3), "limits.axis")
    lo = _array(limits.min_angle, (L, J), "limits.min_angle")
    hi = _array(limits.max_angle, (L, J), "limits.max_angle")
    cone = _array(limits.cone_angle, (L, J), "limits.cone_angle")
    interior = _interior_mask(counts, J)
    is_hinge = interior & (kind == LIMIT_HINGE)
    is_cone = interior & (kind == LIMIT_CONE)
    axis_len = _norm(axis)
    hinge_ok = (axis_len > 1e-12) & (axis_len <= _MAX_MAGNITUDE) & (np.abs(lo) <= 1e3) & (np.abs(hi) <= 1e3)
    hinge_ok &= lo <= hi
    cone_ok = (cone >= 0.0) & (cone <= math.pi)
    usable = (~is_hinge | hinge_ok).all(axis=1) & (~is_cone | cone_ok).all(axis=1)
    unit_axis = np.where(hinge_ok[..., None], axis / np.where(hinge_ok, axis_len, 1.0)[..., None], _Z_UP)
    return is_hinge, is_cone, unit_axis, lo, hi, np.where(cone_ok, cone, math.pi), usable


def _limit_violation_eff(P, is_hinge, is_cone, axis, lo, hi, cone) -> np.ndarray:
    """Largest violation (radians) over the limited joints of each chain."""
    seg = P[:, 1:] - P[:, :-1]
    n = _norm(seg)
    unit = seg / np.where(n > 0, n, 1.0)[..., None]
    parent, child = unit[:, :-1], unit[:, 1:]  # joints 1 .. J-2
    worst = np.zeros(P.shape[0])
    h = is_hinge[:, 1:-1]
    if _any(h):
        ax = axis[:, 1:-1]
        theta = _hinge_angle(parent, child, ax)
        l, u = lo[:, 1:-1], hi[:, 1:-1]
        # Smallest violation over the 2*pi aliases of the angle.
        over = np.min(
            [np.maximum(np.maximum(l - (theta + s), (theta + s) - u), 0.0) for s in (-2 * math.pi, 0.0, 2 * math.pi)],
            axis=0,
        )
        off_plane = np.abs(_dot(child, _bend_normal(ax, parent)))  # child out of the bend plane
        worst = np.maximum(worst, np.where(h, np.maximum(over, off_plane), 0.0).max(axis=1))
    c = is_cone[:, 1:-1]
    if _any(c):
        ang = np.arccos(np.clip(_dot(parent, child), -1.0, 1.0))
        worst = np.maximum(worst, np.where(c, np.maximum(ang - cone[:, 1:-1], 0.0), 0.0).max(axis=1))
    return worst


def limit_violation(positions, limits: JointLimits, joint_counts=None) -> np.ndarray:
    """(L,) largest limit violation in radians of each chain's pose (0 when all limits hold).

    Hinge joints count both the angle outside [min_angle, max_angle] and the child leaving the
    bend plane (its component along the axis made perpendicular to the parent)."""
    P = np.asarray(positions, dtype=np.float64)
    L, J = P.shape[:2]
    counts = np.full(L, J) if joint_counts is None else np.asarray(joint_counts)
    is_hinge, is_cone, axis, lo, hi, cone, _ = _effective_limits(limits, L, J, counts)
    with np.errstate(all="ignore"):
        return _limit_violation_eff(P, is_hinge, is_cone, axis, lo, hi, cone)


# --------------------------------------------------------------------------------------------
# Pole
# --------------------------------------------------------------------------------------------


def _apply_pole(P, pole, interior):
    """Turn the interior joints of each chain about its root->tip axis so that their mean
    sideways offset points at the pole. A rigid turn about that axis keeps root, tip, segment
    lengths and the angles between segments (so cone limits still hold)."""
    root, tip = P[:, :1], P[:, -1:]
    axis = tip - root
    axis_len = _norm(axis)
    a = axis / np.where(axis_len > 0, axis_len, 1.0)[..., None]
    V = P - root
    perp = V - a * _dot(V, a)[..., None]
    bend = np.where(interior[..., None], perp, 0.0).sum(axis=1)
    to_pole = pole - root[:, 0]
    to_pole -= a[:, 0] * _dot(to_pole, a[:, 0])[..., None]
    sin = _dot(_cross(bend, to_pole), a[:, 0])
    cos = _dot(bend, to_pole)
    scale = _norm(bend) * _norm(to_pole)
    usable = (axis_len[:, 0] > 0) & (scale > 1e-12 * np.maximum(axis_len[:, 0], 1e-300) ** 2)
    angle = np.where(usable, np.arctan2(sin, cos), 0.0)
    turned = root + _rotate(
        V, a, np.cos(angle)[:, None].repeat(P.shape[1], 1), np.sin(angle)[:, None].repeat(P.shape[1], 1)
    )
    return np.where((interior & usable[:, None])[..., None], turned, P)


# --------------------------------------------------------------------------------------------
# solve
# --------------------------------------------------------------------------------------------


def solve(
    positions,
    lengths,
    roots,
    targets,
    *,
    joint_counts=None,
    up=None,
    bias=0.0,
    pole=None,
    limits: JointLimits | None = None,
    tolerance: float = 1e-4,
    max_iterations: int = 16,
    stall_tolerance: float = 1e-7,
) -> FabrikResult:
    """Solve L chains at once. See the module docstring for conventions, padding and limits.

    positions (L, J, 3): current/previous pose, the starting guess. lengths (L, J-1). roots (L, 3):
    where joint 0 must sit. targets (L, 3): tip goals. up (L, 3) unit vectors (default +Z), bias
    scalar or (L,): pre-solve lift of the non-root joints. pole (L, 3) world points or None (rows
    with NaN: no pole): after solving, the interior joints are turned rigidly about the root->tip
    axis until their mean sideways offset points at the pole (a 3-joint leg gets its knee into the
    root-tip-pole plane, on the pole's side); lengths, root and tip do not change. Chains with
    hinge limits are left alone: their hinge axes already fix the bend plane.

    Per chain, iteration stops at ``tolerance`` (metres), when an iteration improves the distance
    by less than ``stall_tolerance`` (from the second iteration on: the biased start pose is not a
    valid chain to compare with), or after ``max_iterations``; the best pose seen is returned.
    A chain with no bias whose pose already reaches its target from its root (lengths intact, limits
    obeyed) returns unchanged with 0 iterations (the pole still applies); a biased chain is always
    solved from its biased pose, so its shape varies continuously with the target. A target at or
    beyond the total length gives the straight chain pointing at it (UNREACHABLE). Degenerate
    chains (non-finite or huge values, zero-length or negative segment, coincident input joints,
    target on the root, unusable limit data) get status DEGENERATE and their input pose back, or a
    straight rest pose along ``up`` from the root when the input pose is not finite. Outputs are
    always finite, except ``distance`` = inf where the target is unusable. Inputs are never
    modified.
    """
    args = _inputs(
        positions, lengths, roots, targets, joint_counts, up, bias, pole, max_iterations, tolerance, stall_tolerance
    )
    with np.errstate(all="ignore"):
        return _solve(*args, limits, float(tolerance), int(max_iterations), float(stall_tolerance))


def _inputs(
    positions, lengths, roots, targets, joint_counts, up, bias, pole, max_iterations, tolerance, stall_tolerance
):
    """Shape-check and convert the arguments (wrong shapes are caller bugs: ValueError; bad values
    are per-chain data problems, handled as DEGENERATE later)."""
    if max_iterations < 1:
        raise ValueError("max_iterations must be >= 1")
    if not tolerance >= 0 or not stall_tolerance >= 0:
        raise ValueError("tolerance and stall_tolerance must be >= 0")
    P = np.asarray(positions, dtype=np.float64)
    if P.ndim != 3 or P.shape[2] != 3 or P.shape[1] < 2:
        raise ValueError(f"positions must have shape (L, J, 3) with J >= 2, got {P.shape}")
    L, J = P.shape[:2]
    lengths = _array(lengths, (L, J - 1), "lengths")
    roots = _array(roots, (L, 3), "roots")
    targets = _array(targets, (L, 3), "targets")
    bias = _array(bias, (L,), "bias")
    up = None if up is None else _array(up, (L, 3), "up")
    pole = None if pole is None else _array(pole, (L, 3), "pole")
    counts = None
    if joint_counts is not None:
        counts = np.asarray(joint_counts)
        if counts.shape != (L,) or not np.issubdtype(counts.dtype, np.integer):
            raise ValueError(f"joint_counts must be an integer array of shape {(L,)}")
        if L and (counts.min() < 2 or counts.max() > J):
            raise ValueError(f"joint_counts must lie in [2, {J}]")
    return P, lengths, roots, targets, counts, up, bias, pole


def _solve(
    P, lengths, roots, targets, joint_counts, up, bias, pole, limits, tolerance, max_iterations, stall_tolerance
) -> FabrikResult:
    L, J = P.shape[:2]

    # Padding: zero-length padded segments make padded joints follow the real tip in both passes.
    if joint_counts is None:
        counts = np.full(L, J)
        padded = False
    else:
        counts = joint_counts
        padded = bool((counts != J).any())
    if padded:
        lengths = np.where(np.arange(J - 1) < (counts - 1)[:, None], lengths, 0.0)
        real_tip = P[np.arange(L), counts - 1]
        P = np.where((np.arange(J) < counts[:, None])[..., None], P, real_tip[:, None])

    if up is None:
        up_unit = np.broadcast_to(_Z_UP, (L, 3))
        up_ok = np.ones(L, bool)
    else:
        up_len = _norm(up)
        up_ok = (up_len > 1e-12) & (up_len <= _MAX_MAGNITUDE)
        up_unit = np.where(up_ok[:, None], up / np.where(up_ok, up_len, 1.0)[:, None], _Z_UP)

    # --- which chains are usable -------------------------------------------------------------
    roots_ok = _bounded(roots, 1)
    targets_ok = _bounded(targets, 1)
    pose_ok = _bounded(P, (1, 2))
    real_segment = np.arange(J - 1) < (counts - 1)[:, None] if padded else np.ones((L, J - 1), bool)
    total = lengths.sum(axis=1)
    long_enough = lengths > np.maximum(_MIN_LENGTH, _COINCIDENT * total)[:, None]
    lengths_ok = ((lengths <= _MAX_MAGNITUDE) & (long_enough | ~real_segment)).all(axis=1)
    in_segments = _norm(P[:, 1:] - P[:, :-1])
    coincident = ((in_segments <= _COINCIDENT * lengths) & real_segment).any(axis=1)
    to_target = targets - roots
    reach = _norm(to_target)
    valid = roots_ok & targets_ok & pose_ok & lengths_ok & up_ok & (np.abs(bias) <= _MAX_MAGNITUDE)
    valid &= ~coincident & ~(reach <= _COINCIDENT * total)

    lim = None
    straight_ok = np.ones(L, bool)
    if limits is not None:
        lim = _effective_limits(limits, L, J, counts)
        is_hinge, _, _, lo, hi, _, usable = lim
        valid &= usable
        # The straight pose is a hinge angle of 0: only allowed where 0 is inside every range.
        straight_ok = (~is_hinge | ((lo <= 0) & (hi >= 0))).all(axis=1)

    # --- nothing moved: the pose already solves this frame ----------------------------------
    # a biased solve always starts from the biased pose: skipping it only where the unbiased pose
    # happens to reach would snap a leg between two shapes as its foot passes that point
    fast = valid & (bias == 0)
    if _any(fast):  # (the walker's biased solves never take this exit: skip its checks)
        fast &= (P[:, 0] == roots).all(axis=1) & (_norm(P[:, -1] - targets) <= tolerance)
        fast &= (np.abs(in_segments - lengths) <= 1e-9 * lengths).all(axis=1)
    if lim is not None and _any(fast):
        fast &= _limit_violation_eff(P, *lim[:6]) <= _LIMIT_SLACK

    unreachable = valid & ~fast & (reach >= total)
    straight = unreachable & straight_ok
    iterate = valid & ~fast & ~straight

    # --- outputs, starting from the degenerate answer ------------------------------------------
    if _all(pose_ok):
        out = P.copy()
    else:
        base = np.where(roots_ok[:, None], roots, 0.0)
        safe_lengths = np.where((lengths > 0) & (lengths <= _MAX_MAGNITUDE), lengths, 0.0)
        along = np.concatenate([np.zeros((L, 1)), np.cumsum(safe_lengths, axis=1)], axis=1)
        rest = base[:, None] + up_unit[:, None] * along[..., None]
        out = np.where(pose_ok[:, None, None], P, rest)
    iterations = np.zeros(L, np.int32)
    status = np.full(L, Status.DEGENERATE, np.int8)
    status[fast] = Status.SOLVED
    status[straight] = Status.UNREACHABLE

    if _any(straight):
        idx = np.flatnonzero(straight)
        direction = to_target[idx] / reach[idx, None]
        along = np.concatenate([np.zeros((len(idx), 1)), np.cumsum(lengths[idx], axis=1)], axis=1)
        out[idx] = roots[idx, None] + direction[:, None] * along[..., None]

    if _any(iterate):
        idx = np.flatnonzero(iterate)
        whole = len(idx) == L
        pick = (lambda a: a) if whole else (lambda a: a[idx])
        pos, its, sts, failed = _solve_iteratively(
            pick(P),
            pick(lengths),
            pick(roots),
            pick(targets),
            pick(counts) if padded else None,
            pick(up_unit),
            pick(bias),
            None if pole is None else pick(pole),
            None if lim is None else [pick(x) for x in lim[:6]],
            pick(total),
            pick(to_target),
            pick(reach),
            tolerance,
            max_iterations,
            stall_tolerance,
        )
        if _any(failed):  # keep their degenerate answer
            pos = np.where(failed[:, None, None], out[idx], pos)
            sts = np.where(failed, Status.DEGENERATE, sts)
        # Unreachable chains iterated only because a hinge forbids the straight pose.
        sts = np.where(unreachable[idx] & ~failed, Status.UNREACHABLE, sts) if lim is not None else sts
        if whole:
            out[...] = pos
            iterations[...] = its
            status[...] = sts
        else:
            out[idx] = pos
            iterations[idx] = its
            status[idx] = sts

    if pole is not None:
        with_pole = _bounded(pole, 1) & (status != Status.DEGENERATE)
        if lim is not None:
            with_pole &= ~lim[0].any(axis=1)
        if _any(with_pole) and J > 2:
            idx = np.flatnonzero(with_pole)
            out[idx] = _apply_pole(out[idx], pole[idx], _interior_mask(counts[idx], J))

    gap = out[:, -1] - targets
    distance = np.hypot(np.hypot(gap[:, 0], gap[:, 1]), gap[:, 2])  # hypot: no overflow for huge targets
    distance[~targets_ok] = np.inf
    return FabrikResult(positions=out, iterations=iterations, distance=distance, status=status)


def _solve_iteratively(
    P,
    lengths,
    roots,
    targets,
    counts,
    up,
    bias,
    pole,
    lim,
    total,
    to_target,
    reach,
    tolerance,
    max_iterations,
    stall_tolerance,
):
    """FABRIK on the chains that need it (all valid). Returns (n, J, 3) positions, iterations,
    statuses, and a flag for chains that could not be solved without NaN (never seen so far)."""
    n, J = P.shape[:2]
    start = P.transpose(1, 0, 2).copy()  # joint-major: start[j] is joint j of every chain
    start[0] = roots
    if _any(bias):
        start[1:] += (bias[:, None] * up)[None]

    line = to_target / reach[:, None]
    preferences = []  # bend sides across the root->target line, best first
    if lim is not None:
        preferences.append(_hinge_bend_side(line, *lim[:5]))
    if pole is not None:
        preferences.append(np.where(_bounded(pole, 1)[:, None], pole - roots, 0.0))
    preferences.append(up)

    def bend_hint(rows):
        return _perpendicular(line[rows], *[p[rows] for p in preferences])

    if J > 2:
        _bow_out_collinear(start, roots, line, total, counts, bend_hint)

    limits = None
    if lim is not None:
        is_hinge, is_cone, axis, lo, hi, cone = lim
        theta = _hinge_references(P, axis, lo, hi)
        _prebend_straight_hinges(start, lengths, theta, reach < total * (1 - 1e-9), *lim[:5])
        limits = _Limits(
            is_hinge.T.copy(),
            is_cone.T.copy(),
            axis.transpose(1, 0, 2).copy(),
            lo.T.copy(),
            hi.T.copy(),
            np.cos(cone).T.copy(),
            np.sin(cone).T.copy(),
            theta.T.copy(),
        )

    # The hint is only needed by limits (antiparallel cone fallback) and by the guarded retry.
    hint = None if limits is None else bend_hint(slice(None))
    chains = _Chains(np.arange(n), lengths.T[..., None].copy(), roots, targets, hint, limits)
    pos, its, dist, sts, retry = _iterate(start, chains, tolerance, max_iterations, stall_tolerance, False)
    failed = np.zeros(n, bool)
    if len(retry):
        # Some segment collapsed onto a point (a joint exactly on the target, say): redo those
        # chains with the guarded step, which falls back to the hint direction.
        sub = chains.take(retry)
        sub.ids = np.arange(len(retry))
        sub.hint = bend_hint(retry)
        if limits is not None:
            sub.limits.theta = theta.T[:, retry].copy()  # the first run moved the references on
        rpos, rits, _, rsts, again = _iterate(start[:, retry], sub, tolerance, max_iterations, stall_tolerance, True)
        pos[:, retry] = rpos
        its[retry] = rits
        sts[retry] = rsts
        failed[retry[again]] = True
        bad = ~np.isfinite(pos).all(axis=(0, 2))
        failed |= bad
    return pos.transpose(1, 0, 2), its, sts, failed


def _bow_out_collinear(start, roots, line, total, counts, bend_hint):
    """A chain lying on the root->target line stays on it forever (every pass keeps it there), so
    bow its interior joints out sideways: on the side it already leans to if any (keeps frames
    continuous), else on the hint side. Works in place on the joint-major start pose."""
    J = start.shape[0]
    V = start[1:-1] - roots
    across = V - line * _dot(V, line)[..., None]
    offset = _norm(across)
    if counts is not None:
        offset = np.where(_interior_mask(counts, J)[:, 1:-1].T, offset, 0.0)
    collinear = offset.max(axis=0) <= _COLLINEAR * total
    if _any(collinear):
        c = np.flatnonzero(collinear)
        lean = across[:, c].sum(axis=0)
        lean = np.where((_norm(lean) > 1e-9 * total[c])[:, None], lean, 0.0)
        side = _perpendicular(line[c], lean, bend_hint(c))
        start[1:-1, c] += side * (_COLLINEAR_NUDGE * total[c])[:, None]


def _hinge_bend_side(line, is_hinge, is_cone, axis, lo, hi):
    """(n, 3) side the first hinge of each chain bends its knee to when it moves toward the middle
    of its range (0 where there is no hinge or the range is centred on straight)."""
    first = np.argmax(is_hinge, axis=1)
    rows = np.arange(len(line))
    a = axis[rows, first]
    mid = 0.5 * (lo[rows, first] + hi[rows, first])
    # Turning the child by +theta about a pushes the joint out along line x a.
    side = np.sign(mid)[:, None] * _cross(line, a)
    return np.where(is_hinge.any(axis=1)[:, None], side, 0.0)


def _hinge_references(P, axis, lo, hi):
    """(n, J) hinge angles of the previous pose, brought into range: the references that keep each
    joint on the side of its range it was on."""
    n, J = P.shape[:2]
    seg = P[:, 1:] - P[:, :-1]
    seg_len = _norm(seg)
    seg = seg / np.where(seg_len > 0, seg_len, 1.0)[..., None]  # padded segments stay 0
    theta = np.zeros((n, J))
    theta[:, 1:-1] = _hinge_angle(seg[:, :-1], seg[:, 1:], axis[:, 1:-1])
    return _nearest_in_range(theta, lo, hi)


def _prebend_straight_hinges(start, lengths, theta, needs_bend, is_hinge, is_cone, axis, lo, hi):
    """A hinge resting on a boundary of its range (typically a straight knee whose range allows
    bending one way only) is a trap: FABRIK's next proposal often lies past that boundary, the
    clamp puts it back, and the chain never bends. When the target asks for bending, turn such
    joints a little into their range in the start pose (and move their references along).
    Works in place on the joint-major start pose and on theta (n, J)."""
    span = hi - lo
    near_lo = theta - lo <= 1e-6
    near_hi = hi - theta <= 1e-6
    trapped = is_hinge & (near_lo | near_hi) & (span > 1e-6) & needs_bend[:, None]
    if not _any(trapped):
        return
    step = np.minimum(0.1, 0.25 * span)
    goal = np.where(near_lo, lo + step, hi - step)
    for k in range(1, start.shape[0] - 1):
        rows = np.flatnonzero(trapped[:, k])
        if not len(rows):
            continue
        parent = start[k, rows] - start[k - 1, rows]
        parent_len = _norm(parent)
        parent = parent / np.where(parent_len > 0, parent_len, 1.0)[:, None]
        g = goal[rows, k]
        child = _rotate(parent, _bend_normal(axis[rows, k], parent), np.cos(g), np.sin(g))
        moved = start[k, rows] + child * lengths[rows, k][:, None]
        start[k + 1 :, rows] += moved - start[k + 1, rows]  # the rest of the chain follows rigidly
        theta[rows, k] = g
