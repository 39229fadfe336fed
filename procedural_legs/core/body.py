"""Body height and tilt from the planted feet (pure numpy).

The animated body is left as it is and an *offset* transform is put on top of it (``final = offset @
animated``):

- height: the mean, over planted feet, of (foot z - rest point z), both in world, times ``height_weight``;
- tilt: the rotation taking the normal of a least-squares plane through the planted legs' rest points
  onto the normal of the plane through the planted feet, its angle times ``tilt_weight``, about the
  body origin. Fewer than three planted feet, or feet on a line, keep the previous tilt target.

Both are exponentially smoothed with time constant ``time_constant`` seconds (``alpha = 1 -
exp(-dt / tau)``, so the result does not depend on the frame rate; ``tau = 0`` follows at once) and
snap onto their target once within 1e-12 so a standing body comes to rest bit-for-bit. With both weights
0 the offset is exactly the identity and the body is returned untouched.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .transforms import UP, compose, rotation_from_vector, rotvec_between

_SNAP = 1e-12


@dataclass(frozen=True)
class BodyParams:
    height_weight: float = 1.0  # [0, 1]
    tilt_weight: float = 1.0  # [0, 1]
    time_constant: float = 0.1  # seconds, 0 = no smoothing

    @property
    def identity(self) -> bool:
        return self.height_weight == 0.0 and self.tilt_weight == 0.0


def plane_normal(points: np.ndarray) -> np.ndarray | None:
    """Unit normal (+Z side) of the least-squares plane z = a x + b y + c through points (N,3), or None
    when there are fewer than 3 points or they are (nearly) collinear in xy."""
    p = np.asarray(points, dtype=float)
    if len(p) < 3:
        return None
    x = p[:, 0] - p[:, 0].mean()
    y = p[:, 1] - p[:, 1].mean()
    z = p[:, 2] - p[:, 2].mean()
    sxx, syy, sxy = x @ x, y @ y, x @ y
    det = sxx * syy - sxy * sxy
    # (nearly) collinear in xy: the 2x2 normal equations are singular
    if not det > 1e-12 * max(sxx + syy, 1e-300) ** 2 or sxx + syy < 1e-18:
        return None
    sxz, syz = x @ z, y @ z
    a = (syy * sxz - sxy * syz) / det
    b = (sxx * syz - sxy * sxz) / det
    n = np.array([-a, -b, 1.0])
    return n / np.sqrt(n @ n)


def targets(params: BodyParams, feet: np.ndarray, rest_world: np.ndarray,
            previous: tuple[float, np.ndarray]) -> tuple[float, np.ndarray]:
    """Weighted (height, tilt rotation vector) the body should reach, from planted ``feet`` (N,3) and the
    world rest points of the same legs (N,3); ``previous`` is used for what cannot be measured."""
    h_prev, tilt_prev = previous
    height = h_prev
    tilt = np.asarray(tilt_prev, dtype=float)
    if len(feet) == 0:
        return height, tilt
    if params.height_weight != 0.0:
        height = params.height_weight * float(np.mean(feet[:, 2] - rest_world[:, 2]))
    else:
        height = 0.0
    if params.tilt_weight != 0.0:
        nf = plane_normal(feet)
        nr = plane_normal(rest_world)
        if nf is not None and nr is not None:
            tilt = params.tilt_weight * rotvec_between(nr, nf)
    else:
        tilt = np.zeros(3)
    return height, tilt


def smooth(current: float | np.ndarray, target: float | np.ndarray, dt: float, time_constant: float):
    """One exponential-smoothing step (dt-aware) that snaps onto the target once within 1e-12."""
    cur = np.asarray(current, dtype=float)
    tgt = np.asarray(target, dtype=float)
    alpha = 1.0 if time_constant <= 0.0 else 1.0 - np.exp(-max(dt, 0.0) / time_constant)
    out = cur + alpha * (tgt - cur)
    out = np.where(np.abs(tgt - out) <= _SNAP, tgt, out)
    return float(out) if out.ndim == 0 else out


def offset_matrix(height: float, tilt: np.ndarray, pivot: np.ndarray) -> np.ndarray:
    """4x4 offset: rotate by ``tilt`` about ``pivot`` (world), then lift by ``height`` along world +Z."""
    r = rotation_from_vector(tilt)
    t = np.asarray(pivot, dtype=float) - r @ np.asarray(pivot, dtype=float) + height * UP
    if height == 0.0 and not np.any(tilt):
        return np.eye(4)
    return compose(r, t)


def update(params: BodyParams, feet: np.ndarray, rest_world: np.ndarray, pivot: np.ndarray,
           height: float, tilt: np.ndarray, dt: float) -> tuple[float, np.ndarray, np.ndarray]:
    """Advance the smoothed (height, tilt) state one frame. Returns (height, tilt, offset 4x4)."""
    if params.identity:
        return 0.0, np.zeros(3), np.eye(4)
    th, tt = targets(params, feet, rest_world, (height, tilt))
    h = smooth(height, th, dt, params.time_constant)
    t = smooth(np.asarray(tilt, dtype=float), tt, dt, params.time_constant)
    return h, t, offset_matrix(h, t, pivot)


def apply_offset(offset: np.ndarray, animated: np.ndarray) -> np.ndarray:
    """``offset @ animated``; the animated matrix itself (a copy, bit-identical) when offset is identity."""
    if np.array_equal(offset, np.eye(4)):
        return np.array(animated, dtype=float, copy=True)
    return offset @ animated
