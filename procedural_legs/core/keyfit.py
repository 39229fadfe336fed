"""Sparse Bezier keys for channels sampled on every frame (pure numpy): the fitting rule of the sparse bake.

A channel is a (F, D) array of values on increasing frames (a location: D = 3, a quaternion: D = 4, one
F-curve each, the keys shared by its components). ``fit_many`` chooses, per channel, the frames to key and
both Bezier handles of every key (x and y, as Blender's F-curves store them) so that the curve Blender
plays back stays within the channel's tolerance of every sample, with as few keys as it can:

* a channel within tolerance of its first value everywhere gets one key;
* the ends of every hold (a run of frames where the value does not move) are keys, so a planted foot is
  two keys however long it stands, and its lift and landing are where the keys are;
* between those keys, a segment is one cubic: its end values are the samples, its two inner handles
  are the least-squares fit to the samples in between, their lengths the pair of ``HANDLE_FRACTIONS`` that fits
  best (at thirds of the segment the frame maps linearly to the curve parameter; shorter or longer handles
  ease in or out); a segment fits when no sample is further than the tolerance from it. From each key
  the next one is the farthest frame whose segment fits (searched for every channel at once, four ends per
  channel and round, one batched fit): a step's swing splits at its apex;
* a key's two handles are fitted on their own segments (free handles: a landing may be a corner); a
  component whose handles happen to be collinear is marked aligned.
* channels that move the same points (a leg's rotations, its foot) can be fitted together (``Points``): keys
  at the same frames, a segment accepted when the points stay within their tolerance (and each channel within
  its own), the handles of all of them the least-squares fit of the points' and the channels' errors at once,
  so one joint's error may make up for another's at the foot.

``evaluate`` is Blender's F-curve Bezier evaluation (constant extrapolation, handles shortened where they
overlap, the cubic in x solved for the curve parameter); ``fit_many`` verifies its result with it on the
values rounded to float32 (what an F-curve stores) and keys any frame still out of tolerance.

Tolerances are per channel, on the Euclidean norm of the component errors: a location's in metres
(``1e-3``: 1 mm), a rotation's from ``rotation_tolerance`` (the angle bound for quaternion or Euler values).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

_RIDGE = 1e-6  # pulls a segment's handles towards the straight line where few samples pin them down
_FLT_EPSILON = float(np.finfo(np.float32).eps)
_EXACT = 0.0001  # frames: Blender returns a key's own value within this distance of it (its binary search)
_ALIGNED = 1e-9  # relative slope difference under which a key's handles count as collinear


@dataclass(frozen=True, eq=False)
class KeyCurve:
    """The keys of one channel: ``frames`` (K,), ``values`` (K, D); handles ``left_x``/``right_x`` (K,)
    (frames, shared by the components), ``left``/``right`` (K, D) values; ``aligned`` (K, D): the
    component's two handles are collinear (Blender's ALIGNED handle type; FREE otherwise)."""

    frames: np.ndarray
    values: np.ndarray
    left_x: np.ndarray
    left: np.ndarray
    right_x: np.ndarray
    right: np.ndarray
    aligned: np.ndarray

    @property
    def keys(self) -> int:
        return len(self.frames)


def rotation_tolerance(angle: float, mode: str = "QUATERNION") -> float:
    """The norm tolerance on a rotation channel's values that keeps its rotation within ``angle`` radians:
    a unit quaternion moved by ``d`` turns by at most 2 asin(|d|) (Blender normalises it); an XYZ Euler
    rotation by at most the sum of its three angle errors, sqrt(3) |d|."""
    if mode == "QUATERNION":
        return float(np.sin(0.5 * angle))
    return float(angle / np.sqrt(3.0))


def fit(frames, values, tolerance: float, *, breaks=()) -> KeyCurve:
    """``fit_many`` for one channel (``values`` (F,) or (F, D))."""
    return fit_many(frames, [values], [tolerance], breaks=[breaks])[0]


@dataclass(frozen=True, eq=False)
class Points:
    """Points that several channels move together (a leg's foot and sole): ``channels`` (indices into
    ``fit_many``'s channels) are keyed at the same frames and a segment of them fits when every point stays within
    ``tolerance`` of where the samples put it (each channel within its own tolerance too: a rotation's 0.5 degree).
    ``jacobians`` {channel index: (F, P, 3, D)}: how the P points move with each of the D components of each channel
    that moves them, on every frame: their error is taken as the sum over those channels of jacobian @ (played -
    sampled value), linear in the channels' errors (the second order term at a 1 mm tolerance is of the order of
    a micrometre). Channels in ``jacobians`` but not in ``channels`` are fitted on their own first (a body the legs
    hang from): their errors then count against the points' tolerance. ``shared`` False: after the shared fit, each
    channel drops the keys it does not need (``_thin``), the points still within tolerance."""

    channels: tuple
    jacobians: dict
    tolerance: float
    shared: bool = True


def fit_many(frames, channels: Sequence, tolerances: Sequence[float], *, breaks: Sequence | None = None,
             groups: Sequence[Points] = ()) -> list[KeyCurve]:
    """One ``KeyCurve`` per channel (see the module's docstring). ``frames`` (F,) increasing; ``channels``
    (F,) or (F, D) arrays; ``tolerances`` one positive number per channel; ``breaks`` optional per channel:
    frame indices that must be keys (a step's lift, apex and landing, say); ``groups``: ``Points`` whose
    channels are fitted together against the points' error (their keys shared) instead of one by one. Raises
    ValueError on non-finite input."""
    x = np.asarray(frames, dtype=np.float64)
    if x.ndim != 1 or len(x) == 0 or not np.all(np.isfinite(x)) or np.any(np.diff(x) <= 0.0):
        raise ValueError("frames must be a non-empty, finite, increasing 1-D array")
    columns = [np.asarray(c, dtype=np.float64).reshape(len(x), -1) for c in channels]
    tol = np.asarray(tolerances, dtype=np.float64).reshape(-1)
    if len(tol) != len(columns):
        raise ValueError(f"{len(columns)} channels but {len(tol)} tolerances")
    if not np.all(np.isfinite(tol) & (tol > 0.0)):
        raise ValueError("tolerances must be finite and positive")
    for c in columns:
        if not np.all(np.isfinite(c)):
            raise ValueError("channel values must be finite")
    if not columns:
        return []
    width = max(c.shape[1] for c in columns)
    y = np.zeros((len(columns), len(x), width))
    for i, c in enumerate(columns):
        y[i, :, :c.shape[1]] = c
    # what float32 storage can cost at these magnitudes, kept out of the fit's budget
    magnitude = np.abs(y).max(axis=(1, 2))
    inner = np.maximum(tol - 16.0 * _FLT_EPSILON * magnitude, 0.5 * tol)
    forced = [_forced_keys(y[c], tol[c], None if breaks is None else breaks[c]) for c in range(len(y))]
    groups = [_Group.of(g, columns, tol, inner, forced, breaks, len(x)) for g in groups]
    grouped = {c for g in groups for c in g.channels}
    out = [None] * len(y)
    todo = [c for c in range(len(y)) if c not in grouped]
    for _round in range(4):
        _fit_alone(x, y, columns, tol, inner, forced, todo, out)
        for g in groups:
            for c in g.upstream:
                if out[c] is None:
                    raise ValueError(f"channel {c} moves points of two groups")
        # where the channels fitted alone already move a group's points by more than its tolerance, they are keyed
        # (the worst frame of each run) and fitted again: the group then has some budget on every frame
        base = [_upstream_error(x, g, out, columns) for g in groups]
        todo = []
        for g, b in zip(groups, base, strict=True):
            if not g.channels:
                continue
            worst = worst_of_runs(np.linalg.norm(b.reshape(len(x), -1, 3), axis=2).max(axis=1),
                                  g.points.tolerance)
            for c in g.upstream if len(worst) else ():
                if len(forced[c]) > 1:  # a channel that does not move keeps its one key
                    forced[c] = np.union1d(forced[c], np.union1d(np.searchsorted(x, out[c].frames), worst))
                    todo.append(c)
        todo = sorted(set(todo))
        if not todo:
            break
    _fit_groups(x, groups, base, out, columns)
    return out


def _upstream_error(x, group, out, columns):
    """(F, Q) how far the channels fitted before ``group`` (in ``out``) move its points, as they play."""
    points = np.shape(next(iter(group.points.jacobians.values())))[1] if group.points.jacobians else 0
    error = np.zeros((len(x), 3 * points))
    for c in group.upstream:
        jac = np.asarray(group.points.jacobians[c], dtype=np.float64).reshape(len(x), -1, columns[c].shape[1])
        error += np.einsum("fqd,fd->fq", jac, evaluate(out[c], x) - columns[c])
    return error


def _fit_alone(x, y, columns, tol, inner, forced, todo, out):
    """Channels fitted one by one into ``out``: the keys searched, the stored curve measured, the worst frame of
    each run out of tolerance keyed, until every one fits."""
    forced = list(forced)
    for _round in range(8):
        if not todo:
            break
        keys = _fit_keys(x, forced, todo, lambda seg: _fit_segments(x, y, seg, inner[seg[:, 0]])[2] /
                         inner[seg[:, 0]])
        bad = []
        for c in todo:
            curve = _curve(x, y[c], keys[c], columns[c].shape[1])
            stored = _as_stored(curve)
            error = np.linalg.norm(evaluate(stored, x) - columns[c], axis=1)
            out[c] = stored
            worst = worst_of_runs(error, tol[c])
            if len(worst):
                forced[c] = np.union1d(forced[c], np.union1d(keys[c], worst))
                bad.append(c)
        todo = bad


@dataclass(eq=False)
class _Group:
    """A ``Points`` group as the fit uses it: its moving channels' values side by side (F, D), their jacobians
    (F, Q, D) with the points' coordinates flattened (Q = 3 P), and the channels fitted before it."""

    channels: list  # own channels that move (a constant one is fitted alone, one key, and counts as upstream)
    upstream: list  # channels fitted before the group whose errors move its points
    widths: list
    y: np.ndarray
    jac: np.ndarray
    points: Points
    ctol: np.ndarray  # the own channels' tolerances (inner: float32 storage kept out)
    forced: np.ndarray

    @classmethod
    def of(cls, group, columns, tol, inner, forced, breaks, count):
        own = [c for c in group.channels if len(forced[c]) > 1]
        if not (np.isfinite(group.tolerance) and group.tolerance > 0.0):
            raise ValueError("a group's tolerance must be finite and positive")
        jac = [np.asarray(group.jacobians[c], dtype=np.float64).reshape(count, -1, columns[c].shape[1])
               for c in own]
        for j in jac + [np.asarray(group.jacobians[c]) for c in group.jacobians if c not in own]:
            if not np.all(np.isfinite(j)):
                raise ValueError("jacobians must be finite")
        widths = [columns[c].shape[1] for c in own]
        y = np.concatenate([columns[c] for c in own], axis=1) if own else np.zeros((count, 0))
        scale = np.repeat([inner[c] for c in own], widths) if own else np.ones(0)
        wanted = [np.asarray(breaks[c], dtype=np.int64) for c in own if breaks is not None and len(breaks[c])]
        group_forced = _forced_keys(y / scale, 1.0, np.concatenate(wanted) if wanted else None) if own else \
            np.array([0])
        return cls(own, [c for c in group.jacobians if c not in own], widths, y,
                   np.concatenate(jac, axis=2) if jac else np.zeros((count, 0, 0)), group,
                   np.array([inner[c] for c in own]), group_forced)


class _GroupArrays:
    """Every group padded to the same shape for batched segment fits: values Y (G, F, D); per frame the normal
    matrix K = J^T J / tol^2 + diag(1 / channel tol^2) (G, F, D, D) and J^T base / tol^2 (G, F, D); the jacobians J
    (G, F, Q, D), the other channels' point errors base (G, F, Q) and each point's tolerance there (G, F, P):
    where the upstream channels alone (``allowed``, else ``base``) miss the points' tolerance, the group must not
    make it worse."""

    def __init__(self, groups, base, allowed=None):
        count = len(groups[0].y)
        d = max(1, max(g.y.shape[1] for g in groups))
        q = max(3, max(g.jac.shape[1] for g in groups))
        n = max(1, max(len(g.channels) for g in groups))
        size = len(groups)
        self.y = np.zeros((size, count, d))
        self.jac = np.zeros((size, count, q, d))
        self.base = np.zeros((size, count, q))
        self.weight = np.ones((size, d))  # 1 / tol^2 of each component's channel (padding: 1)
        self.member = np.zeros((size, d, n))  # component -> own channel
        self.ctol = np.ones((size, n))
        for i, (g, b) in enumerate(zip(groups, base, strict=True)):
            width, rows = g.y.shape[1], g.jac.shape[1]
            self.y[i, :, :width] = g.y
            self.jac[i, :, :rows, :width] = g.jac
            self.base[i, :, :b.shape[1]] = b
            self.weight[i, :width] = np.repeat(1.0 / g.ctol ** 2, g.widths)
            self.member[i, np.arange(width), np.repeat(np.arange(len(g.widths)), g.widths)] = 1.0
            self.ctol[i, :len(g.ctol)] = g.ctol
        self.tol = np.array([g.points.tolerance for g in groups])
        scaled = self.jac / self.tol[:, None, None, None]
        self.k = np.einsum("gfqd,gfqe->gfde", scaled, scaled)
        self.k[..., np.arange(d), np.arange(d)] += self.weight[:, None, :]
        self.jb = np.einsum("gfqd,gfq->gfd", scaled, self.base / self.tol[:, None, None])
        upstream = np.zeros_like(self.base)
        for i, b in enumerate(base if allowed is None else allowed):
            upstream[i, :, :b.shape[1]] = b
        self.ptol = np.maximum(self.tol[:, None, None], np.linalg.norm(upstream.reshape(size, count, -1, 3), axis=3))

    def segments(self, x, seg, rescue=False):
        """``_fit_segments`` for segments (S, 3) rows (group, first, last frame index), every channel of a group
        fitted at once against its points: (h1, h2 (S, D), error over tolerance (S,), worst frame, a, b)."""
        return _bucketed(seg, self.y.shape[2], lambda rows: self._bucket(x, seg[rows], rescue))

    def _bucket(self, x, seg, rescue):
        g, a, b = seg[:, 0], seg[:, 1], seg[:, 2]
        offset = np.arange(int((b - a).max()) + 1)
        inside = offset[None, :] <= (b - a)[:, None]
        idx = np.minimum(a[:, None] + offset[None, :], b[:, None])
        u = (x[idx] - x[a][:, None]) / (x[b] - x[a])[:, None]
        gi = g[:, None]
        data = (u, inside, self.y[gi, idx], self.y[g, a], self.y[g, b], self.k[gi, idx], self.jb[gi, idx],
                self.jac[gi, idx], self.base[gi, idx], self.ptol[gi, idx], g, a)
        return _best_fractions(lambda rows, pairs: self._handles(tuple(v[rows] for v in data), pairs), len(seg),
                               1.0 if rescue else None)

    def _handles(self, data, pairs):
        """The segments of ``data`` fitted with each pair of handle fractions of ``pairs``, in one batch: (h1, h2,
        error over tolerance, worst frame, a, b), the pairs one after the other."""
        u, inside, samples, y0, y3, k, jb, jac, base, ptol, g, first = data
        weights = [_inner_weights(u, inside, samples, y0, y3, fa, fb) for fa, fb in pairs]
        b1, b2, rest = (np.concatenate(part) for part in zip(*weights, strict=True))  # (P S, W[, D])
        fa = np.repeat([pair[0] for pair in pairs], len(u))[:, None]
        fb = np.repeat([pair[1] for pair in pairs], len(u))[:, None]
        tile = np.tile(np.arange(len(u)), len(pairs))
        k, y0, y3, g = k[tile], y0[tile], y3[tile], g[tile]
        v = np.einsum("swde,swe->swd", k, rest) - jb[tile]  # the normal equations' right side per frame
        d = y0.shape[1]
        ridge = _RIDGE * self.weight[g]
        line1, line2 = y0 + fa * (y3 - y0), y3 - fb * (y3 - y0)

        def solve(rows, omega):  # the handles of segments ``rows``, their frames weighted by omega; the errors
            w1, w2, kk = omega * b1[rows], omega * b2[rows], k[rows]
            normal = np.empty((len(rows), 2 * d, 2 * d))
            normal[:, :d, :d] = np.einsum("sw,swde->sde", w1 * b1[rows], kk)
            normal[:, :d, d:] = np.einsum("sw,swde->sde", w1 * b2[rows], kk)
            normal[:, d:, :d] = normal[:, :d, d:].transpose(0, 2, 1)
            normal[:, d:, d:] = np.einsum("sw,swde->sde", w2 * b2[rows], kk)
            diagonal = np.arange(2 * d)
            normal[:, diagonal, diagonal] += np.concatenate([ridge[rows], ridge[rows]], axis=1)
            right = np.concatenate([np.einsum("sw,swd->sd", w1, v[rows]) + ridge[rows] * line1[rows],
                                    np.einsum("sw,swd->sd", w2, v[rows]) + ridge[rows] * line2[rows]], axis=1)
            h = _solve_spd(normal, right)
            miss = b1[rows, :, None] * h[:, None, :d] + b2[rows, :, None] * h[:, None, d:] - rest[rows]
            points = base[tile[rows]] + np.einsum("swqd,swd->swq", jac[tile[rows]], miss)
            over = np.linalg.norm(points.reshape(*points.shape[:2], -1, 3), axis=3) / ptol[tile[rows]]
            channel = np.sqrt(np.einsum("swd,sdn->swn", miss * miss, self.member[g[rows]]))
            channel /= self.ctol[g[rows]][:, None]
            return h, np.where(inside[tile[rows]], np.maximum(over.max(axis=2), channel.max(axis=2)), 0.0)

        every = np.arange(len(g))
        h, err = solve(every, np.ones(b1.shape))
        # segments that just miss: Lawson's reweighting towards the least largest error (frames weighted by their
        # error), the best of the rounds kept
        rows = every[(err.max(axis=1) > 1.0) & (err.max(axis=1) <= _LAWSON_RANGE)]
        omega = np.ones((len(rows), b1.shape[1]))
        for _round in range(LAWSON if len(rows) else 0):
            omega = omega * (0.5 + err[rows] / err[rows].max(axis=1, keepdims=True))
            omega /= omega.max(axis=1, keepdims=True)
            new_h, new_err = solve(rows, omega)
            better = new_err.max(axis=1) < err[rows].max(axis=1)
            h[rows[better]], err[rows[better]] = new_h[better], new_err[better]
        h1, h2 = h[:, :d], h[:, d:]
        at = np.argmax(err, axis=1)
        return h1, h2, err[np.arange(len(g)), at], first[tile] + at, fa[:, 0], fb[:, 0]

    def measure(self, i, played):
        """(F,) error over tolerance of group ``i`` on every frame with its channels played as ``played`` (F, D)."""
        width = played.shape[1]
        miss = played - self.y[i, :, :width]
        points = self.base[i] + np.einsum("fqd,fd->fq", self.jac[i, :, :, :width], miss)
        over = np.linalg.norm(points.reshape(len(points), -1, 3), axis=2) / self.ptol[i]
        channel = np.sqrt((miss * miss) @ self.member[i, :width]) / self.ctol[i]
        return np.maximum(over.max(axis=1), channel.max(axis=1))


def _solve_spd(a, b):
    """Solutions x of a x = b for (S, n, n) symmetric positive definite matrices and (S, n) right sides: numpy's
    Cholesky (LAPACK's unblocked one at these sizes), then the two triangular solves in numpy. Not LAPACK's batched
    solve: it wakes OpenBLAS's threads for every small matrix (20x slower on two busy cores)."""
    n = a.shape[1]
    try:
        low = np.linalg.cholesky(a)
    except np.linalg.LinAlgError:  # not positive definite in floating point: Gaussian elimination, no pivoting
        m = np.concatenate([a, b[:, :, None]], axis=2)
        for j in range(n - 1):
            m[:, j + 1:, j:] -= (m[:, j + 1:, j] / m[:, j, j][:, None])[:, :, None] * m[:, j, None, j:]
        low, b = None, m
    if low is not None:  # forward: L z = b, column by column
        right = b.copy()
        for j in range(n):
            right[:, j] /= low[:, j, j]
            right[:, j + 1:] -= low[:, j + 1:, j] * right[:, j, None]
        upper = low.transpose(0, 2, 1)
    else:
        upper, right = b[:, :, :n], b[:, :, n].copy()
    for j in range(n - 1, -1, -1):  # back: U x = right, column by column
        right[:, j] /= upper[:, j, j]
        right[:, :j] -= upper[:, :j, j] * right[:, j, None]
    return right


def _fit_groups(x, groups, base, out, columns):
    """The groups' channels into ``out``, each group's keys shared by its channels: searched as ``_fit_alone``
    searches one channel's, a segment fitting when the group's points (with the upstream channels' errors as
    they play, ``base``) and each channel stay within their tolerances; then measured as stored."""
    base = [b for g, b in zip(groups, base, strict=True) if g.channels]
    groups = [g for g in groups if g.channels]
    if not groups:
        return
    arrays = _GroupArrays(groups, base)
    forced = [g.forced for g in groups]
    todo = list(range(len(groups)))
    for _round in range(8):
        if not todo:
            break
        keys = _fit_keys(x, forced, todo, lambda seg: arrays.segments(x, seg, rescue=True)[2])
        bad = []
        for i in todo:
            g, k = groups[i], keys[i]
            seg = np.stack([np.full(len(k) - 1, i), k[:-1], k[1:]], axis=1)
            h1, h2, _, _, fa, fb = arrays.segments(x, seg) if len(k) > 1 else (None,) * 6
            played, start = [], 0
            for c, width in zip(g.channels, g.widths, strict=True):
                part = slice(start, start + width)
                handles = None if len(k) == 1 else (h1[:, part], h2[:, part], fa, fb)
                out[c] = _as_stored(_curve(x, columns[c], k, width, handles))
                played.append(evaluate(out[c], x))
                start += width
            error = arrays.measure(i, np.concatenate(played, axis=1))
            worst = worst_of_runs(error, 1.0)
            if len(worst):
                forced[i] = np.union1d(forced[i], np.union1d(k, worst))
                bad.append(i)
        todo = bad
    thin = [i for i, g in enumerate(groups) if not g.points.shared and len(g.channels) > 1]
    if thin:
        _thin(x, [groups[i] for i in thin], [base[i] for i in thin], out, columns)


def _thin(x, groups, base, out, columns):
    """Per-channel keys from shared ones: each channel of each group in turn (the groups batched) drops every other
    key (not forced) whose two segments, fitted again as one with the other channels as they now play, keep the
    group's points and the channel within their tolerances; twice over the channels. A group whose stored result
    misses anywhere gets its shared keys back."""
    shared = {c: out[c] for g in groups for c in g.channels}

    def error_of(g, c, start, width):  # (F, Q): channel c's error at the points
        return np.einsum("fqd,fd->fq", g.jac[:, :, start:start + width], evaluate(out[c], x) - columns[c])

    for _sweep in range(2):
        for j in range(max(len(g.channels) for g in groups)):
            for parity in (1, 2):
                members = [(g, b) for g, b in zip(groups, base, strict=True) if j < len(g.channels)]
                singles, others = [], []
                for g, b in members:
                    starts = np.cumsum([0] + g.widths)
                    others.append(b + sum(error_of(g, c, starts[o], width) for o, (c, width) in
                                          enumerate(zip(g.channels, g.widths, strict=True)) if o != j))
                    singles.append(_Group([g.channels[j]], [], [g.widths[j]], columns[g.channels[j]],
                                          g.jac[:, :, starts[j]:starts[j + 1]], g.points, g.ctol[j:j + 1], g.forced))
                rows = []
                for i, ((g, _), single) in enumerate(zip(members, singles, strict=True)):
                    keys = np.searchsorted(x, out[single.channels[0]].frames)
                    drop = np.arange(parity, len(keys) - 1, 2)
                    rows += [(i, keys[m - 1], keys[m + 1], m) for m in drop[~np.isin(keys[drop], g.forced)]]
                if not rows:
                    continue
                rows = np.array(rows, dtype=np.int64)
                arrays = _GroupArrays(singles, others, [b for _, b in members])
                h1, h2, err, _, fa, fb = arrays.segments(x, rows[:, :3])
                for i, single in enumerate(singles):
                    c, mine = single.channels[0], (rows[:, 0] == i) & (err <= 1.0)
                    if mine.any():
                        out[c] = _merged(x, columns[c], out[c], rows[mine, 3], h1[mine], h2[mine], fa[mine], fb[mine],
                                         single.widths[0])
    for g, b in zip(groups, base, strict=True):
        played = np.concatenate([evaluate(out[c], x) for c in g.channels], axis=1)
        if (_GroupArrays([g], [b]).measure(0, played) > 1.0).any():
            for c in g.channels:
                out[c] = shared[c]


def _merged(x, y, curve, drop, h1, h2, fa, fb, width):
    """``curve`` (stored) without its keys at positions ``drop``, each pair of segments around one of them
    becoming one with handles h1, h2 and fractions fa, fb; the other segments as they were."""
    kx = curve.frames
    gap = np.diff(kx)
    old = (curve.right[:-1], curve.left[1:], (curve.right_x[:-1] - kx[:-1]) / gap, (kx[1:] - curve.left_x[1:]) / gap)
    keep = np.ones(len(kx), dtype=bool)
    keep[drop] = False
    # segment m - 1 (starting at the key before a dropped one) takes the merged handles; segment m goes
    seg_h1, seg_h2, seg_fa, seg_fb = (np.array(v, dtype=np.float64) for v in old)
    seg_h1[drop - 1], seg_h2[drop - 1], seg_fa[drop - 1], seg_fb[drop - 1] = h1, h2, fa, fb
    segments = np.ones(len(kx) - 1, dtype=bool)
    segments[drop] = False
    keys = np.searchsorted(x, kx[keep])
    return _as_stored(_curve(x, y, keys, width, (seg_h1[segments], seg_h2[segments], seg_fa[segments],
                                                  seg_fb[segments])))


def evaluate(curve: KeyCurve, at) -> np.ndarray:
    """(N, D) values of ``curve`` at frames ``at``, as Blender's F-curves evaluate Bezier keys (constant
    extrapolation, float32 arithmetic for the value). Handles must point into their segment without
    overlapping one another (as ``fit_many`` writes them): the segment's x is then monotone and has one
    root, where Blender's solver would pick among several."""
    t_in = np.atleast_1d(np.asarray(at, dtype=np.float64))
    kx = curve.frames
    count = len(kx)
    if count == 1:
        return np.repeat(curve.values[:1], len(t_in), axis=0)
    seg = np.clip(np.searchsorted(kx, t_in, side="right") - 1, 0, count - 2)
    x0, x3 = kx[seg], kx[seg + 1]
    x1, x2 = curve.right_x[seg].copy(), curve.left_x[seg + 1].copy()
    y0, y3 = curve.values[seg], curve.values[seg + 1]
    y1, y2 = curve.right[seg].copy(), curve.left[seg + 1].copy()
    # BKE_fcurve_correct_bezpart: a handle longer (in x) than its segment is shortened to the segment
    for hx, kx_, hy, ky in ((x1, x0, y1, y0), (x2, x3, y2, y3)):
        length = np.abs(kx_ - hx)
        over = length > (x3 - x0)
        if np.any(over):
            fac = np.where(over, (x3 - x0) / np.where(over, length, 1.0), 1.0)
            hx[:] = kx_ - fac * (kx_ - hx)
            hy[:] = ky - fac[:, None] * (ky - hy)
    # the curve parameter solved in double, the value computed in float as Blender's berekeny does
    t = _solve_x(t_in, x0, x1, x2, x3).astype(np.float32)[:, None]
    f1, f2, f3, f4 = (np.asarray(v, dtype=np.float32) for v in (y0, y1, y2, y3))
    three = np.float32(3.0)
    c1 = three * (f2 - f1)
    c2 = three * (f1 - np.float32(2.0) * f2 + f3)
    c3 = f4 - f1 + three * (f2 - f3)
    tt = t * t
    out = (f1 + t * c1 + tt * c2 + tt * t * c3).astype(np.float64)
    flat = (np.abs(y0 - y3) < _FLT_EPSILON) & (np.abs(y1 - y2) < _FLT_EPSILON) & (np.abs(y2 - y3) < _FLT_EPSILON)
    out = np.where(flat, y0, out)
    # on a key (Blender's binary search threshold) and outside the keys: the key's own value
    nearest = np.clip(np.searchsorted(kx, t_in), 0, count - 1)
    below = np.clip(nearest - 1, 0, count - 1)
    nearest = np.where(np.abs(kx[below] - t_in) < np.abs(kx[nearest] - t_in), below, nearest)
    exact = np.abs(kx[nearest] - t_in) < _EXACT
    out = np.where(exact[:, None], curve.values[nearest], out)
    out = np.where((t_in <= kx[0])[:, None], curve.values[0], out)
    return np.where((t_in >= kx[-1])[:, None], curve.values[-1], out)


def _solve_x(at, x0, x1, x2, x3):
    """The curve parameter in [0, 1] where the segment's x cubic reaches ``at`` (x monotone); the cubic's
    coefficients in float, as Blender's findzero computes them before solving in double."""
    f0, f1, f2, f3, fx = (np.asarray(v, dtype=np.float32) for v in (x0, x1, x2, x3, at))
    three = np.float32(3.0)
    c0 = (f0 - fx).astype(np.float64)
    c1 = (three * (f1 - f0)).astype(np.float64)
    c2 = (three * (f0 - np.float32(2.0) * f1 + f2)).astype(np.float64)
    c3 = (f3 - f0 + three * (f1 - f2)).astype(np.float64)
    lo = np.zeros_like(at)
    hi = np.ones_like(at)
    t = np.clip((at - x0) / (x3 - x0), 0.0, 1.0)
    for _ in range(8):  # Newton, kept inside the bracket
        f = c0 + t * (c1 + t * (c2 + t * c3))
        lo = np.where(f < 0.0, t, lo)
        hi = np.where(f > 0.0, t, hi)
        d = c1 + t * (2.0 * c2 + 3.0 * t * c3)
        step = np.where(np.abs(d) > 1e-300, f / np.where(np.abs(d) > 1e-300, d, 1.0), 0.0)
        t_new = t - step
        t = np.where((t_new > lo) & (t_new < hi), t_new, 0.5 * (lo + hi))
    for _ in range(4):  # plain bisection where Newton has not converged (flat handles)
        f = c0 + t * (c1 + t * (c2 + t * c3))
        if np.all(np.abs(f) <= 1e-12 * (1.0 + np.abs(at))):
            break
        lo = np.where(f < 0.0, t, lo)
        hi = np.where(f > 0.0, t, hi)
        for _ in range(12):
            t = 0.5 * (lo + hi)
            f = c0 + t * (c1 + t * (c2 + t * c3))
            lo = np.where(f < 0.0, t, lo)
            hi = np.where(f > 0.0, t, hi)
    return t


# -- fitting ---------------------------------------------------------------------------------------


def _forced_keys(y: np.ndarray, tol: float, breaks) -> np.ndarray:
    """Frame indices that are keys whatever the fit: the ends, every hold's two ends, ``breaks``."""
    count = len(y)
    if count == 1 or np.linalg.norm(y - y[0], axis=1).max() <= tol:
        return np.array([0])
    still = np.linalg.norm(np.diff(y, axis=0), axis=1) <= 1e-3 * tol  # frame i -> i + 1 does not move
    # a hold: two or more still steps in a row; its first and last frames are keys
    edges = np.flatnonzero(np.diff(np.concatenate([[0], still.astype(np.int8), [0]])))
    starts, ends = edges[0::2], edges[1::2]
    long = ends - starts >= 2
    keys = [np.array([0, count - 1]), starts[long], ends[long]]
    if breaks is not None and len(breaks):
        b = np.asarray(breaks, dtype=np.int64)
        keys.append(b[(b >= 0) & (b < count)])
    return np.unique(np.concatenate(keys))


_TRIES = 4  # segment ends tested per channel and round
_GROW = np.array([1, 1.5, 2, 3])  # with no failing end known: multiples of the last segment's length
_SPLIT = np.arange(1, _TRIES + 1) / (_TRIES + 1)  # with one: fractions of the open interval


def _fit_keys(x, forced, channels, error) -> dict:
    """From each channel's (or group's) first key, the next key is the farthest frame (up to its next forced key)
    whose segment still fits: ``error`` (S, 3) rows (channel, first, last frame index) -> (S,) the segments' errors
    over their tolerance (1: just fits). Each round tests four ends per channel: with no failing end known yet 1,
    2, 4 and 8 times the length of the channel's last segment, then four points inside the interval between the
    farthest end that fits and the nearest that does not, until they are neighbours; every channel advances
    in lockstep, one batched fit per round. Returns {channel: key indices}."""
    count = len(x)
    keys = {c: forced[c] for c in channels if len(forced[c]) == 1}
    active = np.array([c for c in channels if len(forced[c]) > 1], dtype=np.int64)
    if not len(active):
        return keys
    n = len(active)
    is_key = np.zeros((n, count), dtype=bool)
    nxt = np.empty((n, count), dtype=np.int64)  # the first forced key after each frame
    for row, c in enumerate(active):
        f = forced[c]
        is_key[row, f] = True
        nxt[row] = f[np.minimum(np.searchsorted(f, np.arange(count), side="right"), len(f) - 1)]
    rows = np.arange(n)
    pos = np.zeros(n, dtype=np.int64)  # the last key placed
    good = pos + 1  # the farthest end known to fit (one frame on always does)
    bad = np.full(n, -1, dtype=np.int64)  # the nearest end known not to fit (-1: none yet)
    last = np.full(n, 4, dtype=np.int64)  # the length of the channel's last segment
    live = np.ones(n, dtype=bool)
    while live.any():
        r = rows[live]
        end = nxt[r, pos[r]]
        lo, hi = good[r], np.where(bad[r] < 0, end + 1, bad[r])
        grow = pos[r][:, None] + np.ceil(last[r][:, None] * _GROW[None, :]).astype(np.int64)
        inside = lo[:, None] + np.ceil((hi - lo)[:, None] * _SPLIT[None, :]).astype(np.int64)
        test = np.where((bad[r] < 0)[:, None], grow, inside)
        test = np.clip(test, lo[:, None] + 1, np.minimum(hi, end + 1)[:, None] - 1)
        test = np.where(good[r][:, None] >= end[:, None], end[:, None], test)
        seg = np.stack([np.repeat(active[r], _TRIES), np.repeat(pos[r], _TRIES), test.ravel()], axis=1)
        fits = ((error(seg) <= 1.0) | (seg[:, 2] - seg[:, 1] <= 1)).reshape(-1, _TRIES)
        # the nearest failing end, and the farthest fitting one before it
        failing = np.where(fits, np.iinfo(np.int64).max, test).min(axis=1)
        fitting = np.where(fits & (test < failing[:, None]), test, -1).max(axis=1)
        good[r] = np.maximum(good[r], fitting)
        bad[r] = np.where(failing < np.iinfo(np.int64).max,
                          np.where(bad[r] < 0, failing, np.minimum(bad[r], failing)), bad[r])
        done = (good[r] >= end) | ((bad[r] >= 0) & (bad[r] - good[r] <= 1))
        placed = r[done]
        is_key[placed, good[placed]] = True
        last[placed] = np.maximum(good[placed] - pos[placed], 1)
        pos[placed] = good[placed]
        good[placed] = pos[placed] + 1
        bad[placed] = -1
        live[placed] = pos[placed] < count - 1
    for row, c in enumerate(active):
        keys[c] = np.flatnonzero(is_key[row])
    return keys


# The handle lengths a segment may take, as fractions (a, b) of its length for the first key's right handle and the
# second key's left handle: thirds (the frame maps linearly to the curve parameter) first, then shorter and longer
# ones (an ease: a step's landing settles fast then slowly). Each segment takes the pair that fits it best.
# Measured on bench_bake's terrain walk (one hexapod, 1000 frames, 1 mm): keys per F-curve per step 5.06 -> 4.82
# (mean), 6.42 -> 6.15 (the worst F-curve, a knee); thirds alone against all nine pairs.
HANDLE_FRACTIONS = ((1.0 / 3.0, 1.0 / 3.0),) + tuple(
    (a, b) for a in (1.0 / 3.0, 0.15, 0.5) for b in (1.0 / 3.0, 0.15, 0.5) if (a, b) != (1.0 / 3.0, 1.0 / 3.0))
_TABLE = np.linspace(0.0, 1.0, 1025)  # curve parameters where ``_parameter``'s tables sample x
_tables = {}


def _parameter(u, a, b):
    """The curve parameter t in [0, 1] where a segment's x reaches ``u`` (its share of the segment, in [0, 1]) for
    handle fractions ``a``, ``b`` (a + b <= 1: x is monotone): the table's interpolation, then Newton."""
    if a == b == 1.0 / 3.0:
        return u
    c1, c2, c3 = 3.0 * a, 3.0 * (1.0 - b) - 6.0 * a, 1.0 - 3.0 * (1.0 - b) + 3.0 * a
    table = _tables.get((a, b))
    if table is None:
        table = _tables[(a, b)] = _TABLE * (c1 + _TABLE * (c2 + _TABLE * c3))
    t = np.interp(u, table, _TABLE)
    for _ in range(3):
        f = t * (c1 + t * (c2 + t * c3)) - u
        d = c1 + t * (2.0 * c2 + 3.0 * t * c3)
        t = np.clip(t - f / np.maximum(d, 1e-9), 0.0, 1.0)
    return t


# Measured, not adopted (bench_bake's terrain walk, 1000 frames, 1 mm, bpy 5.0; 17,419 keys, 5.03 keys per F-curve per
# step, 2 passes here): the fit alone (fit_many on the bake's first channels and tolerances: 4,261 keys) improves by
# 1% with each unforced key's value fitted with its segment's handles (least squares, the next segment starting on
# it) and by 2-5% with Lawson's reweighting towards the least largest error on top, 3-9x slower; but the bake then
# needs more keys (17,990-20,065, 3-4 passes): every channel's error sits near its tolerance on most frames (not 0 on
# the keys), a leg's joints add up at its foot, and the foot check keys more frames. Per-channel fits are not the
# lever towards 5 keys per step; fitting a leg's channels together against its foot error is (``Points``: 17,419 ->
# 14,537 keys, 5.03 -> 4.20 keys per F-curve per step, one pass).
# A leg's segment that just misses (by at most _LAWSON_RANGE times) is fitted again LAWSON times with its frames
# weighted by their error (Lawson's reweighting towards the least largest error), the best fit kept. Measured on
# bench_bake's terrain walk (1000 frames, 1 mm), the legs fitted together: 14,861 keys (none), 14,681 (one round),
# 14,537 (two; the leg joints 4.97 -> 4.86 keys per F-curve per own step, at most 5.83 -> 5.70), 14,369 (four, the
# fit twice as slow); the range 2.0 keys as 1.3 does. (Per channel it did not pay: see above; against the foot it
# does, the foot being what is measured.)
LAWSON = 2
_LAWSON_RANGE = 1.3
_RESCUE = 4.0  # a segment off by more than this many tolerances with thirds is not tried with other handles


def _fit_segments(x, y, seg, tol=None):
    """Least-squares inner handles of segments ``seg`` (S, 3) rows (channel, first, last frame index), each with
    the handle lengths of ``HANDLE_FRACTIONS`` that fit it best. ``tol`` (S,): where given, only segments that miss
    it at thirds by at most ``_RESCUE`` times are fitted with the other lengths (the search only asks whether a
    segment fits). Returns handle values h1, h2 (S, D), the largest error norm (S,), the frame index of the worst
    sample (S,) and the handle fractions a, b (S,)."""
    return _bucketed(seg, y.shape[2], lambda rows: _fit_bucket(x, y, seg[rows], None if tol is None else tol[rows]))


def _bucketed(seg, width, fit):
    """``fit(rows)`` of segments ``seg`` (S, 3) in buckets of similar length where one padded batch would waste
    much: the (h1, h2, error, worst, a, b) of every segment."""
    spans = seg[:, 2] - seg[:, 1]
    every = np.arange(len(seg))
    if len(seg) * (int(spans.max()) + 1) <= 4 * int(spans.sum() + len(seg)) + 4096:
        return fit(every)
    count = len(seg)
    out = (np.empty((count, width)), np.empty((count, width)), np.zeros(count),
           np.zeros(count, dtype=np.int64), np.zeros(count), np.zeros(count))
    bucket = np.ceil(np.log2(np.maximum(spans, 1))).astype(np.int64)
    for b in np.unique(bucket):
        rows = every[bucket == b]
        for target, value in zip(out, fit(rows), strict=True):
            target[rows] = value
    return out


def _fit_bucket(x, y, seg, tol=None):
    ch, a, b = seg[:, 0], seg[:, 1], seg[:, 2]
    width = int((b - a).max()) + 1
    offset = np.arange(width)
    inside = offset[None, :] <= (b - a)[:, None]
    idx = np.minimum(a[:, None] + offset[None, :], b[:, None])
    u = (x[idx] - x[a][:, None]) / (x[b] - x[a])[:, None]
    data = (u, inside, y[ch[:, None], idx], y[ch, a], y[ch, b], a)  # samples (S, W, D), end values (S, D)
    return _best_fractions(lambda rows, pairs: _each_pair(lambda r, fa, fb: _fit_handles(*(d[r] for d in data), fa, fb),
                                                         rows, pairs), len(seg), tol)


def _best_fractions(fit, count, tol=None):
    """The (h1, h2, error, worst, a, b) of ``count`` segments with the ``HANDLE_FRACTIONS`` that fit each best:
    ``fit(rows, pairs)`` fits rows of them with each pair of fractions (the results of the pairs one after the
    other); thirds first, the others only where thirds miss ``tol`` (S,) by at most ``_RESCUE`` times (every
    segment without ``tol``); thirds kept where nothing fits better."""
    every = np.arange(count)
    best = fit(every, HANDLE_FRACTIONS[:1])
    rows = every if tol is None else np.flatnonzero((best[2] > tol) & (best[2] <= _RESCUE * tol))
    if not len(rows):
        return best
    others = fit(rows, HANDLE_FRACTIONS[1:])
    pairs = len(HANDLE_FRACTIONS)
    errors = np.concatenate([best[2][rows], others[2]]).reshape(pairs, len(rows))
    choice = np.argmin(errors, axis=0) * len(rows) + np.arange(len(rows))  # the first of the least
    for target, first, new in zip(best, best, others, strict=True):
        target[rows] = np.concatenate([first[rows], new])[choice]
    return best


def _each_pair(fit, rows, pairs):
    """``fit(rows, a, b)`` for each pair (a, b) of ``pairs``, concatenated (``_best_fractions``' ``fit``)."""
    results = [fit(rows, fa, fb) for fa, fb in pairs]
    return tuple(np.concatenate(parts) for parts in zip(*results, strict=True))


def _inner_weights(u, inside, samples, y0, y3, fa, fb):
    """The Bernstein weights b1, b2 (S, W) of a segment's inner handles at its samples' curve parameters (0 past
    the segment's end, where its last sample is repeated), and what the handles must make up (S, W, D): the samples
    less the end keys' share."""
    t = _parameter(u, fa, fb)
    s = 1.0 - t
    b0, b1, b2, b3 = s * s * s, 3.0 * s * s * t, 3.0 * s * t * t, t * t * t
    rest = samples - b0[..., None] * y0[:, None] - b3[..., None] * y3[:, None]
    return np.where(inside, b1, 0.0), np.where(inside, b2, 0.0), rest


def _fit_handles(u, inside, samples, y0, y3, first, fa, fb):
    """``_fit_bucket``'s segments with handle fractions ``fa``, ``fb``: (h1, h2, error, worst frame, fa, fb)."""
    b1, b2, rest = _inner_weights(u, inside, samples, y0, y3, fa, fb)
    line1, line2 = y0 + fa * (y3 - y0), y3 - fb * (y3 - y0)  # the handles on the straight line
    m11 = np.einsum("sw,sw->s", b1, b1) + _RIDGE
    m12 = np.einsum("sw,sw->s", b1, b2)
    m22 = np.einsum("sw,sw->s", b2, b2) + _RIDGE
    r1 = np.einsum("sw,swd->sd", b1, rest) + _RIDGE * line1
    r2 = np.einsum("sw,swd->sd", b2, rest) + _RIDGE * line2
    det = (m11 * m22 - m12 * m12)[:, None]
    h1 = (m22[:, None] * r1 - m12[:, None] * r2) / det
    h2 = (m11[:, None] * r2 - m12[:, None] * r1) / det
    miss = b1[..., None] * h1[:, None] + b2[..., None] * h2[:, None] - rest  # played - samples
    err = np.sqrt(np.einsum("swd,swd->sw", miss, miss))  # 0 outside the segment (its last sample repeated)
    at = np.argmax(err, axis=1)
    count = len(u)
    return h1, h2, err[np.arange(count), at], first + at, np.full(count, fa), np.full(count, fb)


def _curve(x, y, keys, width, handles=None) -> KeyCurve:
    """The KeyCurve of one channel keyed at ``keys``: its handles refitted per segment, or ``handles`` (h1, h2, a,
    b) of each segment as a group's fit gave them."""
    kx = x[keys]
    values = y[keys]
    count = len(keys)
    if count == 1:
        flat = values[:, :width]
        return KeyCurve(kx, flat, kx - 1.0, flat.copy(), kx + 1.0, flat.copy(), np.ones_like(flat, dtype=bool))
    seg = np.stack([np.zeros(count - 1, dtype=np.int64), keys[:-1], keys[1:]], axis=1)
    if handles is None:
        h1, h2, _, _, fa, fb = _fit_segments(x, y[None], seg)
    else:
        h1, h2, fa, fb = handles
    gap = np.diff(kx)
    right_x = np.empty(count)
    left_x = np.empty(count)
    right_x[:-1] = kx[:-1] + fa * gap
    left_x[1:] = kx[1:] - fb * gap
    right = np.empty_like(values)
    left = np.empty_like(values)
    right[:-1] = h1
    left[1:] = h2
    # the outer handles continue the inner ones (they shape nothing: constant extrapolation)
    left_x[0], left[0] = 2.0 * kx[0] - right_x[0], 2.0 * values[0] - right[0]
    right_x[-1], right[-1] = 2.0 * kx[-1] - left_x[-1], 2.0 * values[-1] - left[-1]
    slope_l = (values - left) / (kx - left_x)[:, None]
    slope_r = (right - values) / (right_x - kx)[:, None]
    aligned = np.abs(slope_l - slope_r) <= _ALIGNED * (1.0 + np.abs(slope_l) + np.abs(slope_r))
    d = slice(0, width)
    return KeyCurve(kx, values[:, d], left_x, left[:, d], right_x, right[:, d], aligned[:, d])


def _as_stored(curve: KeyCurve) -> KeyCurve:
    """The curve rounded to float32, as an F-curve holds it."""
    def r(a):
        return np.asarray(a, dtype=np.float32).astype(np.float64)
    return KeyCurve(r(curve.frames), r(curve.values), r(curve.left_x), r(curve.left), r(curve.right_x),
                    r(curve.right), curve.aligned)


def worst_of_runs(error: np.ndarray, tol: float) -> np.ndarray:
    """The worst frame index of every run of frames off by more than ``tol``."""
    bad = error > tol
    if not bad.any():
        return np.zeros(0, dtype=np.int64)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], bad.astype(np.int8), [0]])))
    return np.array([s + int(np.argmax(error[s:e])) for s, e in zip(edges[0::2], edges[1::2], strict=True)])
