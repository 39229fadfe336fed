"""Synthetic ground for tests, benchmarks and the demo (pure numpy).

Every terrain is a callable with the walker's ground-query signature::

    ground(origins (N,3), directions (N,3) unit, max_distance: float)
        -> hit (N,) bool, points (N,3), normals (N,3) unit

(misses have ``hit=False``, points and normals 0) plus ``height_at(xy (N,2)) -> (N,)`` for metrics: the
height of the top surface above each xy (``-inf`` where there is none, e.g. outside every box).

Heightfields (``flat``, ``slope``, ``steps``, ``noise``) cast straight-down rays exactly (the walker casts
only those); other rays march along the ray and bisect the first crossing (to ~1e-12 m). A ray that
starts below a heightfield surface, or inside a box, is a miss. ``boxes`` are solid axis-aligned boxes
(obstacles, walls, platforms) intersected exactly; ``union`` takes the nearest hit of several grounds.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

GroundResult = tuple[np.ndarray, np.ndarray, np.ndarray]
GroundQuery = Callable[[np.ndarray, np.ndarray, float], GroundResult]

_VERTICAL = 1e-12


def _as_rays(origins, directions):
    o = np.atleast_2d(np.asarray(origins, dtype=float))
    d = np.atleast_2d(np.asarray(directions, dtype=float))
    if d.shape != o.shape:
        d = np.broadcast_to(d, o.shape)
    return o, d


class Heightfield:
    """z = h(x, y) with an analytic gradient. ``height(xy (N,2)) -> (N,)``, ``gradient(xy) -> (N,2)``."""

    def __init__(self, height: Callable, gradient: Callable, march_step: float = 0.01, name: str = ""):
        self._h = height
        self._g = gradient
        self.march_step = float(march_step)
        self.name = name

    def height_at(self, xy) -> np.ndarray:
        xy = np.atleast_2d(np.asarray(xy, dtype=float))[:, :2]
        return self._h(xy)

    def normal_at(self, xy) -> np.ndarray:
        xy = np.atleast_2d(np.asarray(xy, dtype=float))[:, :2]
        n = np.empty((len(xy), 3))
        np.negative(self._g(xy), out=n[:, :2])
        n[:, 2] = 1.0
        return n / np.sqrt(np.add.reduce(n * n, axis=1, keepdims=True))  # np.linalg.norm's arithmetic

    def __call__(self, origins, directions, max_distance: float) -> GroundResult:
        o, d = _as_rays(origins, directions)
        n = len(o)
        down = d[:, 2] < 0.0
        if n and o.flags.c_contiguous and not d[:, :2].any() and down.all():
            # the common query (all exactly straight down): the general branch below without its gathers and
            # scatters; the same arrays (layouts too) go into the height and gradient functions
            h = self.height_at(o[:, :2])
            t = (o[:, 2] - h) / -d[:, 2]
            ok = (t >= 0.0) & (t <= max_distance)
            if ok.all():
                p = o.copy()
                p[:, 2] = h
                return np.ones(n, dtype=bool), p, self.normal_at(p[:, :2])
        hit = np.zeros(n, dtype=bool)
        pts = np.zeros((n, 3))
        nrm = np.zeros((n, 3))
        if n == 0:
            return hit, pts, nrm
        if not down.any():  # nothing vertical: all marched
            self._march(o, d, float(max_distance), np.arange(n), hit, pts, nrm)
            return hit, pts, nrm
        vertical = (np.abs(d[:, 0]) < _VERTICAL) & (np.abs(d[:, 1]) < _VERTICAL) & down
        if vertical.any():
            ov = o[vertical]
            h = self.height_at(ov[:, :2])
            t = (ov[:, 2] - h) / -d[vertical, 2]
            ok = (t >= 0.0) & (t <= max_distance)
            p = np.column_stack([ov[:, 0], ov[:, 1], h])
            idx = np.flatnonzero(vertical)
            hit[idx] = ok
            pts[idx[ok]] = p[ok]
            nrm[idx[ok]] = self.normal_at(p[ok, :2])
        if not vertical.any():
            self._march(o, d, float(max_distance), np.arange(n), hit, pts, nrm)
            return hit, pts, nrm
        rest = np.flatnonzero(~vertical)
        if len(rest):
            self._march(o[rest], d[rest], float(max_distance), rest, hit, pts, nrm)
        return hit, pts, nrm

    def _march(self, o, d, max_distance, idx, hit, pts, nrm):
        ts = _march_distances(max_distance, max(16, int(np.ceil(max_distance / self.march_step))))
        p = o[:, None, :] + d[:, None, :] * ts[None, :, None]  # (R, S, 3)
        f = p[..., 2] - self.height_at(p[..., :2].reshape(-1, 2)).reshape(p.shape[:2])
        below = f <= 0.0
        first = np.argmax(below, axis=1)
        crossed = below[np.arange(len(o)), first] & (first > 0)  # origin above, then at/below
        if not crossed.any():
            return
        for r in np.flatnonzero(crossed):
            lo, hi = ts[first[r] - 1], ts[first[r]]
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                q = o[r] + d[r] * mid
                if q[2] - self.height_at(q[None, :2])[0] > 0.0:
                    lo = mid
                else:
                    hi = mid
            q_lo = o[r] + d[r] * lo
            q_hi = o[r] + d[r] * hi
            h_lo = self.height_at(q_lo[None, :2])[0]
            h_hi = self.height_at(q_hi[None, :2])[0]
            i = idx[r]
            hit[i] = True
            if abs(h_hi - h_lo) > 1e-7:  # a discontinuity (a riser): hit its vertical face
                pts[i] = q_lo
                hd = np.array([d[r, 0], d[r, 1], 0.0])
                nrm[i] = -hd / max(np.linalg.norm(hd), 1e-12)
            else:
                pts[i] = [q_lo[0], q_lo[1], h_lo]  # snapped onto the surface
                nrm[i] = self.normal_at(q_lo[None, :2])[0]


def _march_distances(max_distance: float, steps: int) -> np.ndarray:
    """``np.linspace(0.0, max_distance, steps + 1)``: the same numbers, without its argument handling."""
    ts = np.arange(steps + 1.0) * (max_distance / steps)
    ts[-1] = max_distance
    return ts


def flat(z: float = 0.0) -> Heightfield:
    z = float(z)
    return Heightfield(lambda xy: np.full(len(xy), z), lambda xy: np.zeros((len(xy), 2)), name=f"flat({z})")


def _unit2(direction) -> np.ndarray:
    u = np.asarray(direction, dtype=float)[:2]
    return u / np.linalg.norm(u)


def slope(angle: float, direction=(1.0, 0.0), z: float = 0.0) -> Heightfield:
    """Plane rising at ``angle`` radians along the xy ``direction``, height ``z`` at the origin."""
    u = _unit2(direction)
    g = np.tan(angle) * u
    return Heightfield(lambda xy: z + xy @ g, lambda xy: np.broadcast_to(g, (len(xy), 2)).copy(),
                       name=f"slope({angle:.3f})")


def steps(height: float, depth: float, direction=(1.0, 0.0), start: float = 0.0,
          count: int | None = None) -> Heightfield:
    """Staircase along ``direction``: 0 before ``start``, then one riser of ``height`` every ``depth``
    metres (``count`` risers at most; negative ``height`` goes down)."""
    u = _unit2(direction)

    def h(xy):
        s = (xy @ u - start) / depth
        k = np.floor(s) + 1.0
        k = np.maximum(k, 0.0)
        if count is not None:
            k = np.minimum(k, count)
        return k * height

    return Heightfield(h, lambda xy: np.zeros((len(xy), 2)), march_step=min(0.01, depth / 8),
                       name=f"steps({height},{depth})")


def noise(amplitude: float, scale: float, seed: int = 0, components: int = 8, z: float = 0.0) -> Heightfield:
    """Smooth random rolling ground: a sum of ``components`` cosines with random directions, wavelengths
    around ``scale`` metres and phases from ``seed``; |h - z| <= amplitude."""
    rng = np.random.default_rng(seed)
    ang = rng.uniform(0.0, 2.0 * np.pi, components)
    wavelength = scale * rng.uniform(0.6, 1.6, components)
    k = np.column_stack([np.cos(ang), np.sin(ang)]) * (2.0 * np.pi / wavelength)[:, None]  # (C,2)
    phase = rng.uniform(0.0, 2.0 * np.pi, components)
    a = rng.uniform(0.5, 1.0, components)
    a = a * (amplitude / a.sum())

    def h(xy):
        return z + np.cos(xy @ k.T + phase) @ a

    def g(xy):
        return -(np.sin(xy @ k.T + phase) * a) @ k

    return Heightfield(h, g, march_step=min(0.01, scale / 20), name=f"noise({amplitude},{scale},{seed})")


class Boxes:
    """Solid axis-aligned boxes, ``lo`` and ``hi`` (B,3) corners."""

    def __init__(self, lo, hi):
        self.lo = np.atleast_2d(np.asarray(lo, dtype=float))
        self.hi = np.atleast_2d(np.asarray(hi, dtype=float))
        assert self.lo.shape == self.hi.shape and np.all(self.hi >= self.lo)

    def height_at(self, xy) -> np.ndarray:
        xy = np.atleast_2d(np.asarray(xy, dtype=float))[:, :2]
        inside = ((xy[:, None, :] >= self.lo[None, :, :2]) & (xy[:, None, :] <= self.hi[None, :, :2])).all(-1)
        top = np.where(inside, self.hi[None, :, 2], -np.inf)
        return top.max(axis=1) if len(self.lo) else np.full(len(xy), -np.inf)

    def distances(self, origins, directions, max_distance):
        """(t (N,), normals (N,3)); t = inf for a miss."""
        o, d = _as_rays(origins, directions)
        n = len(o)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / d  # (N,3), inf where d == 0
            t1 = (self.lo[None] - o[:, None]) * inv[:, None]  # (N,B,3)
            t2 = (self.hi[None] - o[:, None]) * inv[:, None]
        parallel = d[:, None, :] == 0.0
        inside_slab = (o[:, None, :] >= self.lo[None]) & (o[:, None, :] <= self.hi[None])
        tmin = np.where(parallel, np.where(inside_slab, -np.inf, np.inf), np.minimum(t1, t2))
        tmax = np.where(parallel, np.where(inside_slab, np.inf, -np.inf), np.maximum(t1, t2))
        t_near = tmin.max(axis=2)
        axis = tmin.argmax(axis=2)
        t_far = tmax.min(axis=2)
        ok = (t_near <= t_far) & (t_near >= 0.0) & (t_near <= max_distance)
        t_near = np.where(ok, t_near, np.inf)
        b = np.argmin(t_near, axis=1) if self.lo.shape[0] else np.zeros(n, dtype=int)
        rows = np.arange(n)
        t = t_near[rows, b] if self.lo.shape[0] else np.full(n, np.inf)
        normals = np.zeros((n, 3))
        if self.lo.shape[0]:
            ax = axis[rows, b]
            normals[rows, ax] = -np.sign(d[rows, ax])
        return t, normals

    def __call__(self, origins, directions, max_distance: float) -> GroundResult:
        o, d = _as_rays(origins, directions)
        t, normals = self.distances(o, d, max_distance)
        hit = np.isfinite(t)
        pts = np.where(hit[:, None], o + d * np.where(hit, t, 0.0)[:, None], 0.0)
        # snap hits on a top face exactly onto its height
        top = hit & (normals[:, 2] > 0.5)
        if top.any():
            pts[top, 2] = np.maximum(pts[top, 2], self.height_at(pts[top, :2]))
        return hit, pts, np.where(hit[:, None], normals, 0.0)


def boxes(lo, hi) -> Boxes:
    return Boxes(lo, hi)


def box(center, size) -> Boxes:
    c = np.asarray(center, dtype=float)
    s = np.asarray(size, dtype=float) * 0.5
    return Boxes(c - s, c + s)


class Union:
    """Nearest hit over several grounds; ``height_at`` is the maximum of their heights."""

    def __init__(self, *grounds):
        self.grounds = grounds

    def height_at(self, xy) -> np.ndarray:
        return np.max([g.height_at(xy) for g in self.grounds], axis=0)

    def __call__(self, origins, directions, max_distance: float) -> GroundResult:
        o, d = _as_rays(origins, directions)
        n = len(o)
        best = np.full(n, np.inf)
        hit = np.zeros(n, dtype=bool)
        pts = np.zeros((n, 3))
        nrm = np.zeros((n, 3))
        for g in self.grounds:
            h, p, nn = g(o, d, max_distance)
            t = np.where(h, np.einsum("ij,ij->i", p - o, d), np.inf)
            better = h & (t < best)
            best = np.where(better, t, best)
            hit |= better
            pts[better] = p[better]
            nrm[better] = nn[better]
        return hit, pts, nrm


def union(*grounds) -> Union:
    return Union(*grounds)


def down_rays(xy, top: float) -> tuple[np.ndarray, np.ndarray]:
    """Origins (N,3) at height ``top`` above each xy and straight-down directions."""
    xy = np.atleast_2d(np.asarray(xy, dtype=float))
    o = np.column_stack([xy[:, 0], xy[:, 1], np.full(len(xy), float(top))])
    d = np.broadcast_to(np.array([0.0, 0.0, -1.0]), o.shape).copy()
    return o, d
