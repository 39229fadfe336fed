"""Foot trajectory while a foot is in the air (vectorised over legs, pure numpy).

A swing goes from ``start`` (lift-off) to ``target`` (the foothold) as ``progress`` runs 0 -> 1. The path is
fixed at lift-off: the straight segment start -> target raised by ``apex * arc(s)`` along ``up`` (world +Z),
where ``s = ease(progress)`` is the eased path parameter. The curve chooses both:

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


def ease(p: np.ndarray, codes: np.ndarray) -> np.ndarray:
    """Timing curve per leg: progress (L,) in [0,1] -> path parameter (L,) in [0,1], ease(0)=0, ease(1)=1."""
    p = np.clip(np.asarray(p, dtype=float), 0.0, 1.0)
    codes = np.broadcast_to(np.asarray(codes), p.shape)
    smooth = p * p * (3.0 - 2.0 * p)
    sharp = p * p * p * (p * (6.0 * p - 15.0) + 10.0)
    return np.where(codes == 0, p, np.where(codes == 1, smooth, sharp))


def arc(s: np.ndarray, codes: np.ndarray) -> np.ndarray:
    """Arc shape per leg: path parameter (L,) -> height fraction (L,), 0 at both ends, 1 at s = 0.5."""
    s = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)
    codes = np.broadcast_to(np.asarray(codes), s.shape)
    par = 4.0 * s * (1.0 - s)
    return np.where(codes == 2, np.sqrt(par), par)


def position(start: np.ndarray, target: np.ndarray, progress: np.ndarray, height: np.ndarray,
             codes: np.ndarray, up: np.ndarray = UP, clearance: np.ndarray | None = None) -> np.ndarray:
    """Foot positions (L,3) along each swing.

    start, target: (L,3) world; progress: (L,) (<= 0 -> start, >= 1 -> target exactly); height: (L,) apex
    metres above the start-target segment; codes: (L,) curve codes (see ``CURVES``); up: (3,) or (L,3);
    clearance: optional (L,) extra apex metres (e.g. from ``clearance_apex``).
    """
    start = np.asarray(start, dtype=float)
    target = np.asarray(target, dtype=float)
    p = np.asarray(progress, dtype=float)
    apex = np.asarray(height, dtype=float)
    if clearance is not None:
        apex = apex + np.asarray(clearance, dtype=float)
    s = ease(p, codes)
    lift = apex * arc(s, codes)
    pos = start + (target - start) * s[:, None] + np.asarray(up, dtype=float) * lift[:, None]
    pos = np.where((p >= 1.0)[:, None], target, pos)
    return np.where((p <= 0.0)[:, None], start, pos)


def sample_params(count: int) -> np.ndarray:
    """Path parameters (count,) of interior clearance samples, evenly spaced strictly inside (0, 1)."""
    return np.arange(1, count + 1) / (count + 1.0)


def clearance_apex(start: np.ndarray, target: np.ndarray, heights: np.ndarray, height: np.ndarray,
                   codes: np.ndarray, margin: float = 0.0, max_apex: np.ndarray | float = np.inf) -> np.ndarray:
    """Apex (L,) >= ``height`` such that the path clears ground ``heights`` (L,K) sampled (world z) at the
    interior path parameters ``sample_params(K)`` by ``margin``.

    Between samples the ground is taken as the higher of its two neighbouring samples (exact for stairs
    and boxes whose edges fall between samples; conservative for smooth ground) and the segment and arc
    as their lower end, so the whole path clears. The result is capped at ``max_apex``; rows of
    ``heights`` may be -inf (no ground there).
    """
    start = np.asarray(start, dtype=float)
    target = np.asarray(target, dtype=float)
    h_in = np.asarray(heights, dtype=float)
    n, k = h_in.shape
    s = np.concatenate([[0.0], sample_params(k), [1.0]])  # (K+2,)
    ground = np.concatenate([start[:, 2:3], h_in, target[:, 2:3]], axis=1)  # (L,K+2)
    line = start[:, 2:3] + (target[:, 2:3] - start[:, 2:3]) * s[None, :]
    a = arc(np.broadcast_to(s, (n, k + 2)), np.broadcast_to(np.asarray(codes)[:, None], (n, k + 2)))
    seg_ground = np.maximum(ground[:, :-1], ground[:, 1:])
    seg_line = np.minimum(line[:, :-1], line[:, 1:])
    seg_arc = np.minimum(a[:, :-1], a[:, 1:])
    # the end segments touch the feet (arc 0): use their inner end's arc instead
    seg_arc[:, 0] = a[:, 1]
    seg_arc[:, -1] = a[:, -2]
    need = seg_ground - seg_line + margin
    with np.errstate(divide="ignore", invalid="ignore"):
        req = np.where(need > 0.0, need / np.maximum(seg_arc, 1e-9), 0.0)
    apex = np.maximum(np.asarray(height, dtype=float), req.max(axis=1))
    return np.minimum(apex, max_apex)
