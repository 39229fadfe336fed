"""Body height and tilt from the planted feet.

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

One implementation, in Python floats (a rig's body is a handful of numbers: numpy's per-call cost would be most
of the work): ``settle`` (the smoothed offset) and ``offset_body`` (the final body matrix) are what the walker
calls for every rig every frame; ``update``, ``targets``, ``plane_normal`` and ``offset_matrix`` take and give
arrays. A tilt's rotation (``tilt_rotation``) is computed once by whoever has the tilt and passed on to what turns
by it (``settle_turned`` gives the new tilt's; ``offset_body``, ``tilt_rise``, ``keep_in_reach`` take it).
"""

from __future__ import annotations

import math
import operator
import struct
from dataclasses import dataclass

import numpy as np

from .transforms import rotvec_between

_SNAP = 1e-12


@dataclass(frozen=True)
class BodyParams:
    height_weight: float = 1.0  # [0, 1]
    tilt_weight: float = 1.0  # [0, 1]
    time_constant: float = 0.1  # seconds, 0 = no smoothing

    @property
    def identity(self) -> bool:
        return self.height_weight == 0.0 and self.tilt_weight == 0.0


def _plane(points: list):
    """Unit normal (+Z side) of the least-squares plane z = a x + b y + c through rows [x, y, z] as three floats,
    or None when there are fewer than 3 points or they are (nearly) collinear in xy."""
    n = len(points)
    if n < 3:
        return None
    sx = sy = sz = 0.0
    for px, py, pz in points:
        sx += px
        sy += py
        sz += pz
    mx, my, mz = sx / n, sy / n, sz / n
    sxx = syy = sxy = sxz = syz = 0.0
    for px, py, pz in points:
        x, y, z = px - mx, py - my, pz - mz
        sxx += x * x
        syy += y * y
        sxy += x * y
        sxz += x * z
        syz += y * z
    det = sxx * syy - sxy * sxy
    # (nearly) collinear in xy: the 2x2 normal equations are singular
    if not det > 1e-12 * max(sxx + syy, 1e-300) ** 2 or sxx + syy < 1e-18:
        return None
    a = (syy * sxz - sxy * syz) / det
    b = (sxx * syz - sxy * sxz) / det
    s = math.sqrt(a * a + b * b + 1.0)
    return (-a / s, -b / s, 1.0 / s)


def plane_normal(points: np.ndarray) -> np.ndarray | None:
    """Unit normal (+Z side) of the least-squares plane z = a x + b y + c through points (N,3), or None
    when there are fewer than 3 points or they are (nearly) collinear in xy."""
    n = _plane(np.asarray(points, dtype=float).reshape(-1, 3).tolist())
    return None if n is None else np.array(n)


def _rotvec_between(a, b):
    """``transforms.rotvec_between`` for unit vectors, three floats each."""
    c = (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])
    s = math.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2])
    d = a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    if s < 1e-9:
        if d > 0.0:
            return c
        return tuple(float(x) for x in rotvec_between(np.array(a), np.array(b)))
    k = math.atan2(s, d) / s
    return (c[0] * k, c[1] * k, c[2] * k)


def _targets(params: BodyParams, feet: list, rest: list, height: float, tilt, planes=None):
    """``targets`` on rows [x, y, z] (the planted legs) and three tilt floats (``planes``: ``settle_turned``'s)."""
    hw, tw = params.height_weight, params.tilt_weight
    if not len(feet):
        return height, tuple(tilt)
    th = 0.0
    if hw != 0.0:
        for f, r in zip(feet, rest, strict=True):
            th += f[2] - r[2]
        th = hw * (th / len(feet))
    tt = tuple(tilt)
    if tw != 0.0:
        if planes is None:
            nf = _plane(feet)
        else:  # the plane through the same feet rows as last time is last time's
            kept, nf = planes
            if kept is None or len(kept) != len(feet) or not all(map(operator.is_, kept, feet)):
                nf = _plane(feet)
                planes[:] = (feet, nf)
        nr = _plane(rest)
        if nf is not None and nr is not None:
            c0, c1, c2 = _rotvec_between(nr, nf)
            tt = (tw * c0, tw * c1, tw * c2)
    else:
        tt = (0.0, 0.0, 0.0)
    return th, tt


def targets(params: BodyParams, feet: np.ndarray, rest_world: np.ndarray,
            previous: tuple[float, np.ndarray]) -> tuple[float, np.ndarray]:
    """Weighted (height, tilt rotation vector) the body should reach, from planted ``feet`` (N,3) and the
    world rest points of the same legs (N,3); ``previous`` is used for what cannot be measured."""
    h, t = _targets(params, np.asarray(feet, dtype=float).reshape(-1, 3).tolist(),
                    np.asarray(rest_world, dtype=float).reshape(-1, 3).tolist(), float(previous[0]),
                    np.asarray(previous[1], dtype=float).tolist())
    return h, np.array(t)


def smooth(current: float, target: float, dt: float, time_constant: float) -> float:
    """One exponential-smoothing step (dt-aware) that snaps onto the target once within 1e-12."""
    return _toward(current, target, _alpha(dt, time_constant))


def _alpha(dt: float, time_constant: float) -> float:
    """``smooth``'s share of the way to the target one frame of ``dt`` covers."""
    return 1.0 if time_constant <= 0.0 else 1.0 - math.exp(-max(dt, 0.0) / time_constant)


def _toward(current: float, target: float, alpha: float) -> float:
    """``smooth`` with its ``_alpha``."""
    out = current + alpha * (target - current)
    return target if abs(target - out) <= _SNAP else out


def reach_cap(feet: list, hips: list, radii: list) -> float:
    """The most the hips (rows [x, y, z]) may rise along +Z before a foot leaves the sphere of its radius about its
    hip: the least ``foot z + sqrt(radius^2 - across^2) - hip z`` over the legs whose foot is within its radius
    across (negative: they must come down); ``inf`` when there is none."""
    cap = math.inf
    for (hx, hy, hz), (fx, fy, fz), r in zip(hips, feet, radii, strict=True):
        dx, dy = fx - hx, fy - hy
        room = r * r - (dx * dx + dy * dy)
        if room > 0.0:
            c = fz + math.sqrt(room) - hz
            if c < cap:
                cap = c
    return cap


def _lowest(feet: list, rest: list, rotation, origin) -> float:
    """The lowest planted foot's height against its rest point (rows [x, y, z]) under the body tilted by the
    ``tilt_rotation`` ``rotation`` about ``origin`` (``tilt_rise``)."""
    rise = tilt_rise(None, origin, rest, rotation)
    return min(f[2] - r[2] - u for f, r, u in zip(feet, rest, rise, strict=True))


def tilt_rise(tilt, origin, points: list, rotation=None) -> list:
    """How much the rotation vector ``tilt`` about ``origin`` (three floats each) raises each of ``points`` (rows
    [x, y, z]): a pitched body carries the hips at one end up by that much, so the drop of a foot under them is
    measured against its rest point raised by it (``settle``, ``keep_in_reach``, the walker's foothold dive).
    ``rotation``: ``tilt_rotation(tilt)`` when the caller has it (None: computed here)."""
    turned = _turned(tilt_rotation(tilt) if rotation is None else rotation, origin, points)
    return [0.0] * len(points) if turned is points else [t[2] - p[2] for t, p in zip(turned, points, strict=True)]


def _turned(rotation, origin, points: list) -> list:
    """``points`` (rows [x, y, z]) turned by the ``tilt_rotation`` ``rotation`` about ``origin`` (three floats)."""
    if not rotation:
        return points
    (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = rotation
    px, py, pz = origin
    out = []
    for x, y, z in points:
        x, y, z = x - px, y - py, z - pz
        out.append((a0 * x + a1 * y + a2 * z + px, b0 * x + b1 * y + b2 * z + py, c0 * x + c1 * y + c2 * z + pz))
    return out


def settle(params: BodyParams, feet: list, rest: list, height: float, tilt, dt: float, reach=None):
    """``settle_turned`` without the rotation: (height, tilt as three floats)."""
    h, t, _ = settle_turned(params, feet, rest, height, tilt, dt, reach)
    return h, t


def settle_turned(params: BodyParams, feet: list, rest: list, height: float, tilt, dt: float, reach=None,
                  planes=None):
    """The smoothed body offset one frame on: (height, tilt as three floats), from the planted legs' feet and rest
    points (rows [x, y, z]) and last frame's height and tilt (three floats).

    ``reach``: None, or (hips, radii, origin) of the same planted legs: their hips under the animated body (rows),
    the radius each foot is kept within (``gait.stretch_radii``' soft one) and the body origin the tilt turns about.
    Where the mean height would leave a planted foot beyond its radius (the ground under it dropped more than the
    others'), the height aims lower, at ``reach_cap`` under this frame's tilt, but never below the lowest planted
    foot's drop, against its rest point under the tilted body (``tilt_rise``: a body pitched nose down on a slope
    carries its hind hips up, and comes down for the hind feet as far as they dropped below those hips): on level
    ground (every foot as high as its rest point, no tilt) nothing changes; both times ``height_weight``.

    Returns (height, tilt as three floats, ``tilt_rotation`` of that tilt). ``planes``: None, or a list [None, None]
    the caller keeps for one rig from frame to frame: the plane through ``feet`` is reused while the same rows (the
    same list objects: a planted foot's row stays while it stands) come again."""
    if params.identity:
        return 0.0, (0.0, 0.0, 0.0), ()
    th, tt = _targets(params, feet, rest, height, tilt, planes)
    alpha = _alpha(dt, params.time_constant)
    (c0, c1, c2), (t0, t1, t2) = tilt, tt
    new_tilt = (_toward(c0, t0, alpha), _toward(c1, t1, alpha), _toward(c2, t2, alpha))
    rotation = tilt_rotation(new_tilt)
    hw = params.height_weight
    if reach is not None and feet and hw != 0.0:
        hips, radii, origin = reach
        cap = reach_cap(feet, _turned(rotation, origin, hips), radii)
        if hw * cap < th:
            th = hw * max(_lowest(feet, rest, rotation, origin), cap)
    return _toward(height, th, alpha), new_tilt, rotation


def keep_in_reach(params: BodyParams, final: np.ndarray, hips: list, feet: list, rest: list, radii: list,
                  height: float, tilt=(0.0, 0.0, 0.0), origin=(0.0, 0.0, 0.0), rotation=None) -> np.ndarray:
    """``final`` (the offset body, 4x4) lowered so no planted foot is beyond its radius from its hip (the smoothed
    height must not pull a leg straight), by at most what takes the height offset ``height`` down to
    ``min(0, height_weight x the lowest planted foot's drop)``, against its rest point under the body tilted by
    ``tilt`` about ``origin`` (``tilt_rise``): a body is never pulled below its animated height on level ground.
    ``hips`` under ``final``; ``feet``, ``rest`` (under the animated body), ``hips``, ``radii``: the planted legs'
    (rows). ``rotation``: ``tilt_rotation(tilt)`` when the caller has it (None: computed here, if needed)."""
    if not feet:
        return final
    excess = -reach_cap(feet, hips, radii)  # (before the room: seldom a foot is beyond reach, and _lowest costs more)
    if not excess > 0.0:
        return final
    low = _lowest(feet, rest, tilt_rotation(tilt) if rotation is None else rotation, origin)
    room = height - min(0.0, params.height_weight * low)
    if not room > 0.0:
        return final
    out = np.array(final, copy=True)
    out[2, 3] -= min(excess, room)
    return out


def tilt_rotation(tilt):
    """``transforms.rotation_from_vector`` of the rotation vector ``tilt`` (three floats) in floats: rows of the (3,3)
    rotation, or () for none (a zero vector). What turns by a tilt takes it from whoever has the tilt: compute it
    once for each tilt."""
    x, y, z = tilt
    theta = math.sqrt(x * x + y * y + z * z)
    if theta < 1e-12:
        if theta == 0.0:
            return ()
        return ((1.0, -z, y), (z, 1.0, -x), (-y, x, 1.0))
    x, y, z = x / theta, y / theta, z / theta
    s, c = math.sin(theta), 1.0 - math.cos(theta)
    return ((1.0 - c * (y * y + z * z), -s * z + c * x * y, s * y + c * x * z),
            (s * z + c * x * y, 1.0 - c * (x * x + z * z), -s * x + c * y * z),
            (-s * y + c * x * z, s * x + c * y * z, 1.0 - c * (x * x + y * y)))


_IDENTITY4 = np.eye(4)
_IDENTITY4.setflags(write=False)


def offset_body(height: float, tilt, m: np.ndarray, origin, rotation=None) -> np.ndarray:
    """The offset (rotate by ``tilt`` about ``origin``, then lift by ``height`` along world +Z) applied to the
    animated body ``m`` (4,4): ``m`` itself when the offset is identity. ``tilt`` and ``origin`` (usually m's
    translation) are three floats each; ``rotation``: ``tilt_rotation(tilt)`` when the caller has it (None: computed
    here)."""
    tx, ty, tz = tilt
    if height == 0.0 and tx == 0.0 and ty == 0.0 and tz == 0.0:
        return m
    r = tilt_rotation(tilt) if rotation is None else rotation
    if not r:
        lift = _IDENTITY4.copy()  # (the quickest way to a new 4x4 array)
        lift[2, 3] = height
        return _product(lift, m)
    px, py, pz = origin
    (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = r
    # (read-only over the packed bytes, half np.array's cost from a tuple; only multiplied)
    offset = np.frombuffer(_MATRIX(a0, a1, a2, px - (a0 * px + a1 * py + a2 * pz), b0, b1, b2,
                                   py - (b0 * px + b1 * py + b2 * pz), c0, c1, c2, pz - (c0 * px + c1 * py + c2 * pz)
                                   + height, 0.0, 0.0, 0.0, 1.0)).reshape(4, 4)
    return _product(offset, m)


_MATRIX = struct.Struct("16d").pack  # a 4x4 matrix's rows as bytes


def _product(offset: np.ndarray, m: np.ndarray) -> np.ndarray:
    """``offset @ m`` (4x4 each): for a C-contiguous ``m`` (the walker's body matrices) ``np.dot``, the same BLAS call
    at half ``@``'s cost; a strided view goes through ``@`` (its own loop: other bits than BLAS)."""
    return np.dot(offset, m) if m.flags.c_contiguous else offset @ m


def offset_matrix(height: float, tilt: np.ndarray, pivot: np.ndarray) -> np.ndarray:
    """4x4 offset: rotate by ``tilt`` about ``pivot`` (world), then lift by ``height`` along world +Z."""
    return np.array(offset_body(float(height), np.asarray(tilt, dtype=float).tolist(), _IDENTITY4,
                                np.asarray(pivot, dtype=float).tolist()), copy=True)


def update(params: BodyParams, feet: np.ndarray, rest_world: np.ndarray, pivot: np.ndarray,
           height: float, tilt: np.ndarray, dt: float) -> tuple[float, np.ndarray, np.ndarray]:
    """Advance the smoothed (height, tilt) state one frame. Returns (height, tilt, offset 4x4)."""
    h, t = settle(params, np.asarray(feet, dtype=float).reshape(-1, 3).tolist(),
                  np.asarray(rest_world, dtype=float).reshape(-1, 3).tolist(), float(height),
                  np.asarray(tilt, dtype=float).tolist(), dt)
    return h, np.array(t), offset_matrix(h, t, pivot)


def apply_offset(offset: np.ndarray, animated: np.ndarray) -> np.ndarray:
    """``offset @ animated``; the animated matrix itself (a copy, bit-identical) when offset is identity."""
    if np.array_equal(offset, np.eye(4)):
        return np.array(animated, dtype=float, copy=True)
    return offset @ animated
