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
* The upward bias of the write-up: before solving, the non-root joints are moved by
  ``bias[l] * up[l]``, so the knees start every solve from the same side and bend the same way
  frame after frame (a larger bias makes the leg look stiffer).
* Limits are per joint: joint ``j`` relates the parent segment (``j - 1 -> j``) and the child
  segment (``j -> j + 1``), so only interior joints ``1 .. count - 2`` can carry one; entries on the
  root and tip are ignored.
"""

from __future__ import annotations

import enum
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
    "solve_reference",
]

LIMIT_NONE = 0
LIMIT_HINGE = 1
LIMIT_CONE = 2

# Coordinates and lengths beyond this are treated as degenerate input: squaring them in a norm
# would overflow to inf, and no rig is a googol metres long.
_MAX_MAGNITUDE = 1e100
# Relative size under which two joints count as coincident, a segment as zero-length, or the
# target as sitting on the root.
_COINCIDENT = 1e-9
# A chain whose interior joints all lie within this fraction of its length from the root->target
# line cannot bend (every FABRIK pass keeps it on that line): it gets nudged sideways first.
_COLLINEAR = 1e-3
_COLLINEAR_NUDGE = 0.05
# Tolerance used to accept a previous pose as already obeying the joint limits (radians).
_LIMIT_SLACK = 1e-9

_Z_UP = np.array([0.0, 0.0, 1.0])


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
    Hinge: the child segment is the parent segment rotated about the world-space unit ``axis`` by
    a signed angle (right-handed about ``axis``) within [``min_angle``, ``max_angle``].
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
    distance: np.ndarray  # (L,) final tip-to-target distance (inf when the target is not finite)
    status: np.ndarray  # (L,) int8 Status values


# --------------------------------------------------------------------------------------------
# Small vector helpers over (..., 3) arrays
# --------------------------------------------------------------------------------------------


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("...i,...i->...", a, b)


def _norm(a: np.ndarray) -> np.ndarray:
    return np.sqrt(_dot(a, a))


def _rotate(v: np.ndarray, axis: np.ndarray, cos: np.ndarray, sin: np.ndarray) -> np.ndarray:
    """Rodrigues rotation of v about the unit axis (angle given by its cos and sin, shaped (...))."""
    cos = cos[..., None]
    sin = sin[..., None]
    return v * cos + np.cross(axis, v) * sin + axis * (_dot(axis, v)[..., None] * (1.0 - cos))


def _perpendicular(v: np.ndarray, preferred: np.ndarray) -> np.ndarray:
    """A unit vector perpendicular to the unit vectors v: ``preferred`` with its v part removed
    when that is usable, else a fixed choice. Deterministic, never NaN."""
    p = preferred - v * _dot(preferred, v)[..., None]
    n = _norm(p)
    bad = ~(n > 1e-6)
    if bad.any():
        # Cross with the world axis least aligned with v: always well conditioned.
        vb = v[bad]
        helper = np.where(
            (np.abs(vb[..., 0]) < 0.9)[..., None], np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
        )
        p[bad] = np.cross(vb, helper)
        n[bad] = _norm(p[bad])
    return p / n[..., None]


def _wrap_angle(a: np.ndarray) -> np.ndarray:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _hinge_angle(parent: np.ndarray, child: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Signed angle about axis from parent to child, both projected on the plane normal to axis."""
    pp = parent - axis * _dot(parent, axis)[..., None]
    cp = child - axis * _dot(child, axis)[..., None]
    return np.arctan2(_dot(np.cross(pp, cp), axis), _dot(pp, cp))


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
            axis = self.axis[k]
            phi = _hinge_angle(fixed, free, axis)  # from fixed to free
            theta = phi if free_is_child else -phi  # the joint angle runs parent -> child
            ref = self.theta[k]
            theta = np.clip(ref + _wrap_angle(theta - ref), self.lo[k], self.hi[k])
            rot = theta if free_is_child else -theta
            # A hinge child is its parent turned about the axis: rebuild free from fixed.
            hinge_dir = _rotate(fixed, axis, np.cos(rot), np.sin(rot))
            is_hinge = self.is_hinge[k]
            out = np.where(is_hinge[:, None], hinge_dir, out)
            self.theta[k] = np.where(is_hinge, theta, ref)
        if self.cone_at[k]:
            cos_cone = self.cos_cone[k]
            c = _dot(fixed, free)
            outside = self.is_cone[k] & (c < cos_cone)
            if outside.any():
                # Swing back to the cone surface inside the plane of the two segments.
                side = _perpendicular(fixed[outside], free[outside] - fixed[outside] * c[outside, None])
                side = np.where((_norm(free[outside] - fixed[outside] * c[outside, None]) > 1e-9)[:, None],
                                side, _perpendicular(fixed[outside], hint[outside]))
                out = out.copy() if out is free else out
                out[outside] = (
                    fixed[outside] * cos_cone[outside, None] + side * self.sin_cone[k][outside, None]
                )
        return out


class _Chains:
    """Per-chain constants of the working set. Lengths are (J-1, n, 1) so they broadcast
    against (n, 1) buffers without a reshape per call."""

    def __init__(self, ids, lengths, roots, targets, hint, limits):
        self.ids = ids  # row of each working chain in the caller's subset
        self.lengths = lengths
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
            self.hint[idx],
            None if self.limits is None else self.limits.take(idx),
        )


def _place(anchor, toward, length, d, s, out, guard_hint=None):
    """out = anchor + unit(toward - anchor) * length, in preallocated buffers d (n, 3), s (n, 1).

    Unguarded, coincident points give NaN: the caller detects it at the tip and retries those
    chains guarded (guard_hint given), which falls back to the hint direction. This keeps the
    common path at six numpy calls per joint."""
    np.subtract(toward, anchor, out=d)
    np.einsum("ij,ij->i", d, d, out=s[:, 0])
    if guard_hint is not None:
        bad = ~(s[:, 0] > 1e-200)
        if bad.any():
            d[bad] = guard_hint[bad]
            s[bad] = 1.0
    np.sqrt(s, out=s)
    np.divide(length, s, out=s)
    np.multiply(d, s, out=d)
    np.add(anchor, d, out=out)


def _place_limited(anchor, toward, length, k, other, free_is_child, limits, hint, guarded, out):
    """Like _place, but the new segment direction obeys the limit of joint k, whose other
    segment points along the unit vectors ``other``."""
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


def _segment_direction(a, b, length):
    """Unit direction a -> b of a segment whose length is already exact (0 for padding)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        u = (b - a) / length
    return np.nan_to_num(u, copy=False)


def _iterate(start, chains, tolerance, max_iterations, stall_tolerance, guarded):
    """Run FABRIK iterations on the working chains (joint-major start pose, (J, n, 3)).

    Each chain stops on its own (tolerance, stall, budget); finished chains are written out and
    dropped from the working set, so they stop changing and stop costing. Returns positions
    (J, n, 3), iterations, distance, status, and the rows that produced NaN (only unguarded)."""
    J, n = start.shape[:2]
    out_pos = np.empty_like(start)
    out_iter = np.zeros(n, np.int32)
    out_dist = np.zeros(n)
    out_status = np.zeros(n, np.int8)
    retry = []

    A = start.copy()  # previous iterate (or the start pose)
    B = np.empty_like(A)  # iterate being built
    d = np.empty((n, 3))
    s = np.empty((n, 1))
    prev_dist = _norm(A[-1] - chains.targets)
    hint = chains.hint if guarded else None

    for it in range(max_iterations):
        lengths, limits, roots, targets = chains.lengths, chains.limits, chains.roots, chains.targets
        # Forward pass: tip on the target, walk toward the root. Joint 0 is skipped: the backward
        # pass overwrites it with the root anyway.
        B[-1] = targets
        for i in range(J - 2, 0, -1):
            k = i + 1  # joint whose limit relates segment i (being placed) and segment k
            if limits is not None and k <= J - 2 and (limits.hinge_at[k] or limits.cone_at[k]):
                child = _segment_direction(B[k], B[k + 1], lengths[k])
                _place_limited(B[k], A[i], lengths[i], k, child, False, limits, chains.hint, guarded, B[i])
            else:
                _place(B[i + 1], A[i], lengths[i], d, s, B[i], hint)
        # Backward pass: joint 0 on the root, walk out to the tip.
        B[0] = roots
        for i in range(J - 1):
            if limits is not None and i >= 1 and (limits.hinge_at[i] or limits.cone_at[i]):
                parent = _segment_direction(B[i - 1], B[i], lengths[i - 1])
                _place_limited(B[i], B[i + 1], lengths[i], i, parent, True, limits, chains.hint, guarded,
                               B[i + 1])
            else:
                _place(B[i], B[i + 1], lengths[i], d, s, B[i + 1], hint)

        dist = _norm(B[-1] - targets)
        improvement = prev_dist - dist
        # NaN (a collapsed segment) fails both comparisons, so it stops the chain too.
        keep = (dist > tolerance) & (improvement >= stall_tolerance)
        last = it == max_iterations - 1
        if last or not keep.all():
            done = np.flatnonzero(~keep) if not last else np.arange(len(keep))
            nan = np.isnan(dist[done])
            if nan.any():
                retry.extend(chains.ids[done[nan]].tolist())
                done = done[~nan]
            rows = chains.ids[done]
            # Best pose seen: the previous iterate if this one got worse (not the start pose,
            # whose first segment may be stretched by a moved root).
            back = (dist[done] > prev_dist[done]) if it > 0 else np.zeros(len(done), bool)
            out_pos[:, rows] = np.where(back[None, :, None], A[:, done], B[:, done])
            best = np.where(back, prev_dist[done], dist[done])
            out_dist[rows] = best
            out_iter[rows] = it + 1
            stalled = ~(improvement[done] >= stall_tolerance)
            out_status[rows] = np.where(
                best <= tolerance, Status.SOLVED, np.where(stalled, Status.STALLED, Status.MAX_ITERATIONS)
            )
            if last or not keep.any():
                break
            alive = np.flatnonzero(keep)
            chains = chains.take(alive)
            B = B[:, alive]
            dist = dist[alive]
            A = np.empty_like(B)
            d = np.empty((len(alive), 3))
            s = np.empty((len(alive), 1))
            hint = chains.hint if guarded else None
        A, B = B, A
        prev_dist = dist
    return out_pos, out_iter, out_dist, out_status, np.array(retry, dtype=np.intp)
