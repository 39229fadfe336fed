"""Foot trajectory while a foot is in the air (vectorised over legs, pure numpy).

A swing goes from ``start`` (lift-off) to ``target`` (the foothold) as ``progress`` runs 0 -> 1. The path is
fixed at lift-off and parametrised by ``s = ease(progress)``: the foot rises by ``apex * arc(s)`` along
``up`` (world +Z) while it travels the straight segment start -> target by the horizontal fraction
``travel(s)``, which stays 0 for the first ``LIFT`` of the path and reaches 1 at ``1 - LIFT`` (smoothstep in
between): the foot lifts before it moves and comes down onto the foothold from above, so a riser right
next to either foot is cleared too. The curve chooses timing and arc shape:

=========  ======================  =====================================
curve      timing ``ease(p)``      shape ``arc(s)`` (1 at s = 0.5)
=========  ======================  =====================================
LINEAR     p                       4 s (1 - s)           parabola
SMOOTH     3p^2 - 2p^3             4 s (1 - s)           parabola, soft lift/land
SHARP      6p^5 - 15p^4 + 10p^3    sqrt(4 s (1 - s))     near-vertical lift and touchdown
=========  ======================  =====================================

Guarantees: at ``progress <= 0`` the result is ``start`` bit-for-bit (a planted foot never moves) and at
``progress >= 1`` it is ``target`` bit-for-bit (the foot lands exactly on the foothold).

``clearance_apex`` raises the apex so the path clears ground heights sampled along it (the walker casts a
few rays along each new swing), which is how a leg steps over a box or up a stair.
"""

from __future__ import annotations

import math

import numpy as np

CURVES = {"LINEAR": 0, "SMOOTH": 1, "SHARP": 2}
UP = np.array([0.0, 0.0, 1.0])


def curve_code(name: str | int) -> int:
    if isinstance(name, int | np.integer):
        if int(name) not in CURVES.values():
            raise ValueError(f"unknown swing curve code {name}")
        return int(name)
    try:
        return CURVES[name.upper()]
    except KeyError as e:
        raise ValueError(f"unknown swing curve {name!r}; expected one of {sorted(CURVES)}") from e


def arc(s: np.ndarray, codes: np.ndarray) -> np.ndarray:
    """Arc shape per leg: path parameter (L,) -> height fraction (L,), 0 at both ends, 1 at s = 0.5."""
    s = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)
    codes = np.broadcast_to(np.asarray(codes), s.shape)
    par = 4.0 * s * (1.0 - s)
    return np.where(codes == 2, np.sqrt(par), par)


LIFT = 0.12  # fraction of the path spent rising before moving (and descending after), each end


def travel(s: np.ndarray) -> np.ndarray:
    """Horizontal fraction of the start -> target segment covered at path parameter s (0 -> 0, 1 -> 1)."""
    x = np.clip((np.asarray(s, dtype=float) - LIFT) / (1.0 - 2.0 * LIFT), 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def point(start, target, progress: float, height: float, code: int, up=(0.0, 0.0, 1.0)) -> list:
    """One foot's position [x, y, z] along its swing (three floats each for ``start``, ``target`` and ``up``):
    ``ease`` -> ``arc`` height and ``travel`` along the segment, in Python floats (a rig's few feet in the air:
    numpy's per-call cost would be most of the work). progress <= 0 -> start, >= 1 -> target, exactly."""
    if progress >= 1.0:
        return target
    if progress <= 0.0:
        return start
    if code == 0:
        s = progress
    elif code == 1:
        s = progress * progress * (3.0 - 2.0 * progress)
    else:
        s = progress * progress * progress * (progress * (6.0 * progress - 15.0) + 10.0)
    sc = min(max(s, 0.0), 1.0)
    a = 4.0 * sc * (1.0 - sc)
    if code == 2:
        a = math.sqrt(a)
    lift = height * a
    x = min(max((s - LIFT) / _TRAVEL_SPAN, 0.0), 1.0)
    t = x * x * (3.0 - 2.0 * x)
    sx, sy, sz = start
    tx, ty, tz = target
    ux, uy, uz = up
    return [(sx + (tx - sx) * t) + ux * lift, (sy + (ty - sy) * t) + uy * lift, (sz + (tz - sz) * t) + uz * lift]


_TRAVEL_SPAN = 1.0 - 2.0 * LIFT


def position(start: np.ndarray, target: np.ndarray, progress: np.ndarray, height: np.ndarray,
             codes: np.ndarray, up: np.ndarray = UP, clearance: np.ndarray | None = None) -> np.ndarray:
    """Foot positions (L,3) along each swing (``point`` per leg).

    start, target: (L,3) world; progress: (L,) (<= 0 -> start, >= 1 -> target exactly); height: (L,) apex
    metres above the start-target segment; codes: (L,) curve codes (see ``CURVES``); up: (3,) or (L,3);
    clearance: optional (L,) extra apex metres (e.g. from ``clearance_apex``).
    """
    start = np.asarray(start, dtype=float).reshape(-1, 3)
    n = len(start)
    apex = np.broadcast_to(np.asarray(height, dtype=float), (n,))
    if clearance is not None:
        apex = apex + np.asarray(clearance, dtype=float)
    ups = np.broadcast_to(np.asarray(up, dtype=float), (n, 3)).tolist()
    rows = zip(start.tolist(), np.asarray(target, dtype=float).reshape(-1, 3).tolist(),
               np.broadcast_to(np.asarray(progress, dtype=float), (n,)).tolist(), apex.tolist(),
               np.broadcast_to(np.asarray(codes), (n,)).tolist(), ups, strict=True)
    return np.array([point(*row) for row in rows], dtype=float).reshape(n, 3)


def path(start: np.ndarray, target: np.ndarray, apex: np.ndarray, codes: np.ndarray, up: np.ndarray,
         count: int) -> np.ndarray:
    """Points (N,count+1,3) of each swing's path (``point``'s curve, by its path parameter s = k / count: start,
    ..., target) from ``start`` (N,3) to ``target`` (N,3) rising ``apex`` (N,) along ``up`` (N,3), and (N,count+1)
    how high each point is over the start -> target segment (``apex * arc(s)``)."""
    s = np.linspace(0.0, 1.0, count + 1)
    start = np.asarray(start, dtype=float)
    lift = np.asarray(apex, dtype=float)[:, None] * arc(np.broadcast_to(s, (len(start), count + 1)),
                                                        np.asarray(codes)[:, None])
    points = (start[:, None, :] + (np.asarray(target, dtype=float) - start)[:, None, :] * travel(s)[None, :, None]
              + np.asarray(up, dtype=float)[:, None, :] * lift[:, :, None])
    return points, lift


def sample_params(count: int) -> np.ndarray:
    """Path parameters (count,) of the clearance samples: their ``travel`` is evenly spaced, k / (count+1)."""
    h = np.arange(1, count + 1) / (count + 1.0)
    x = 0.5 - np.sin(np.arcsin(1.0 - 2.0 * h) / 3.0)  # inverse smoothstep
    return LIFT + (1.0 - 2.0 * LIFT) * x


def sample_points(start: np.ndarray, target: np.ndarray, count: int) -> np.ndarray:
    """Points (L,count,3) on the start -> target segment under the clearance samples (cast rays there)."""
    f = _clearance_table(count)[0]
    start = np.asarray(start, dtype=float)
    return start[:, None, :] + (np.asarray(target, dtype=float) - start)[:, None, :] * f[None, :, None]


def clearance_apex(start: np.ndarray, target: np.ndarray, heights: np.ndarray, height: np.ndarray,
                   codes: np.ndarray, margin: float = 0.0, max_apex: np.ndarray | float = np.inf) -> np.ndarray:
    """Apex (L,) >= ``height`` such that the path clears ground ``heights`` (L,K) (world z, -inf = none)
    sampled under ``sample_points(start, target, K)`` by ``margin``.

    Between two samples (``1 / (K+1)`` of the step apart) the ground is taken as the higher of the two
    (exact for stairs and for boxes wider than the sample spacing) and the path as its lowest point
    there (the lower arc end and the lower segment end), so the whole path clears; the foot is over its
    own start / target for the first and last ``LIFT``. The result is capped at ``max_apex``.
    """
    start_z = np.asarray(start, dtype=float)[:, 2:3]
    target_z = np.asarray(target, dtype=float)[:, 2:3]
    h_in = np.asarray(heights, dtype=float)
    _, line_t, seg_arc = _clearance_table(h_in.shape[1])
    ground = np.concatenate([start_z, h_in, target_z], axis=1)  # (L,K+2)
    line = start_z + (target_z - start_z) * line_t
    need = np.maximum(ground[:, :-1], ground[:, 1:]) - np.minimum(line[:, :-1], line[:, 1:]) + margin
    req = np.where(need > 0.0, need / seg_arc[np.asarray(codes, dtype=np.intp)], 0.0)
    apex = np.maximum(np.asarray(height, dtype=float), req.max(axis=1))
    return np.minimum(apex, max_apex)


_CLEARANCE_TABLES: dict = {}


def _clearance_table(count: int) -> tuple:
    """Constants of ``count`` clearance samples, computed once: (the samples' travel (K,), the travel at the segment
    ends (K+2,) and, per curve code, the floored lowest arc of each segment (3, K+1))."""
    table = _CLEARANCE_TABLES.get(count)
    if table is None:
        s = np.concatenate([[LIFT], sample_params(count), [1.0 - LIFT]])
        a = arc(np.broadcast_to(s, (len(CURVES), count + 2)), np.arange(len(CURVES))[:, None])
        table = (travel(sample_params(count)), travel(s), np.maximum(np.minimum(a[:, :-1], a[:, 1:]), 1e-9))
        for x in table:
            x.setflags(write=False)
        _CLEARANCE_TABLES[count] = table
    return table
