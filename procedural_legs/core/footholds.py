"""The foothold search: where each lifting foot lands (pure numpy).

A leg that lifts has an aimed foothold (``gait.plan_floats``'s, carried by the body's motion), but the ground
there may be too steep, out of the leg's reach, behind a wall, or behind an obstacle its swing cannot clear; so
the search checks the aim against the environment and, where it fails, tries the nearby places a foot would
take instead (in front of the wall, a shorter step, the rest point, a ledge), in a fixed order, and the first good
one is the foothold; a leg with none stays planted. It sees the world only through ``Ground`` ray casts, which
are most of the walk's cost, so it casts only what a decision needs (``_first_good``) and is written as
generators (``_footholds_gen``, driven by ``_run_casts``) that yield their ground queries, so the searches of
every rig sharing a ground go out as one call per kind of cast and round.

Given a search (``_SearchLegs``: one config's search settings and the per-leg arrays of the legs it searches for,
one rig's or a batch's stacked; ``_search_of`` / ``walker._search_legs``), the lifting legs' rows, their aims,
rest points, hips and rest points at landing, swing starts, the body's height at the rest points and (climbing)
the normals they lift from, and the ground, it returns per lifting leg (ok, foothold point, its surface normal,
the swing apex that clears the ground on the way). The configs are ``walker.WalkerConfig`` (read only; this
module does not import walker, walker imports it). ``_rest_knees`` gives ``WalkerConfig.knee``, the knee model
of the leg-clearance check.

Its interface keeps the underscored names it had in ``walker.py``: only ``walker`` (``init_state``, the driver's
``_search_lifts``, ``WalkerConfig``) and the tests use ``_footholds``, ``_footholds_gen``, ``_run_casts``,
``_search_of``, ``_search_key``, ``_SearchLegs``, ``_rest_knees``, ``_DOWN`` and ``Ground``.
"""

from __future__ import annotations

import copy
import functools
from collections.abc import Callable

import numpy as np

from . import fabrik, swing
from . import surface as surface_mod
from .transforms import UP, horizontal, memo, normalize

Ground = Callable[[np.ndarray, np.ndarray, float], tuple[np.ndarray, np.ndarray, np.ndarray]]

_DOWN = np.array([0.0, 0.0, -1.0])
# row-wise dot products of (N,3) arrays: fabrik._dot's numbers (its (N,3) case), called without a Python frame
_dot = functools.partial(fabrik._einsum, "ij,ij->i")

_RETRY_FRACTIONS = np.array([0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0])  # aim -> rest point


_INWARD = np.array([0.1, 0.2, 0.3, 0.45, 0.6, 0.75])  # aim -> hip (ledge search)
_OUTWARD = np.array([0.1, 0.2])  # aim -> past the aim


def _cast_many(ground: Ground, origins: np.ndarray, directions: np.ndarray, distance: np.ndarray | float):
    """One ground call for rays with per-ray lengths ``distance`` ((N,), or one float for all; hits farther away
    are dropped, and those at a non-finite point: a non-finite point makes ``along`` non-finite)."""
    if not len(origins):
        return np.zeros(0, bool), np.zeros((0, 3)), np.zeros((0, 3))
    longest = distance if type(distance) is float else float(np.maximum.reduce(distance))
    hit, pts, nrm = ground(origins, directions, longest)
    hit = np.asarray(hit, dtype=bool)
    pts = np.asarray(pts, dtype=float)
    nrm = np.asarray(nrm, dtype=float)
    along = _dot(pts - origins, directions)
    hit = hit & np.isfinite(along) & (along <= distance + 1e-12)
    return hit, pts, nrm


def _footholds(config, idx: np.ndarray, aim: np.ndarray, rest_w: np.ndarray,
               hip_landing: np.ndarray, ground: Ground, rest_landing: np.ndarray | None = None,
               start: np.ndarray | None = None, height: np.ndarray | None = None,
               leaving: np.ndarray | None = None):
    """``_footholds_gen`` of one rig run on its own (see there; ``rest_w``: the rest points of all its legs)."""
    return _run_casts([_footholds_gen(_search_of(config), idx, aim, rest_w[idx], hip_landing, ground, rest_landing,
                                      start, height, leaving=leaving)])[0]


def _footholds_gen(search: _SearchLegs, idx: np.ndarray, aim: np.ndarray, rest: np.ndarray,
                   hip_landing: np.ndarray, ground: Ground, rest_landing: np.ndarray | None = None,
                   start: np.ndarray | None = None, height: np.ndarray | None = None, fan: bool = True,
                   leaving: np.ndarray | None = None):
    """Footholds for lifting legs ``idx`` (rows of ``search``'s per-leg arrays): aims (m,3), their rest points (m,3),
    hips at landing (m,3), rest points at landing (m,3) or None, swing starts (m,3) or None (no swing: init).
    Returns (ok (m,), points (m,3), normals (m,3), apex (m,): the swing apex clearing the ground on the way, see
    ``_probe``).

    1. the aim, checked by ``_probe`` (a down-cast, the wall cast from the hip, the casts along the swing);
    2. where that fails (a miss, too steep, out of reach, behind a wall, over an obstacle the arc cannot
       clear), the first good one of, in this order: in front of the wall the aim is behind
       (``wall_margin`` before it); the shortened step toward the rest point (1/3, 2/3, all the way); the
       rest point at landing; with ``ledge_search``, inward from the aim toward the hip (a ledge nearer
       the body) and a little outward past the aim. Each is checked like the aim, casting only what it
       needs (``_first_good``). None: not ok (the leg stays planted).

    ``height`` (m,): the body's offset at each lifting leg's rest point (the state's height plus what its tilt
    raises the point, ``body.tilt_rise``), with ``rest_landing``: a foothold lower than the leg's rest point at
    landing under the tilted body is judged from the hip as low as the body will come down for it once it is
    planted (``_in_reach``'s dive).

    A generator (``_run_casts`` drives it): it yields its ground queries and receives their results, so
    the queries of many searches sharing a ground go out as one call.

    A climbing rig's search (``fan``) first casts from each hip at landing toward its aim: a surface hit on the
    way (a wall ahead, the ceiling once on the wall) is the foothold where it is hit, within the slope limit and
    the reach; the other legs search as above (``_reach_toward``). With ``leaving`` (m,3), the normals of the
    surfaces the feet lift from, each swing found is then checked along its own path (``_swing_over``)."""
    if search.climb and fan:
        return (yield from _reach_toward(search, idx, aim, rest, hip_landing, ground, rest_landing, start, height,
                                         leaving))
    stance = dive = legs = None
    if rest_landing is not None:
        legs = _leg_rows(search, idx)
        # where the body goes while the foot stands: along the aim's lead over the rest point at landing (none
        # standing), until the foot is about its reach behind the rest point
        lead = aim - rest_landing
        lead[:, 2] = 0.0
        size = np.sqrt(_dot(lead, lead))
        moving = size > legs.still
        if np.count_nonzero(moving) == len(moving):
            stance = (rest_landing, lead / size[:, None], legs.reach)
        else:
            ahead = np.where(moving[:, None], lead / np.where(moving, size, 1.0)[:, None], 0.0)
            stance = (rest_landing, ahead, np.where(moving, legs.reach, 0.0))
        if height is not None and not search.climb:
            w = legs.height_weight
            dive = (np.asarray(height, dtype=float) + w * (rest_landing[:, 2] - legs.ankle_height), w, legs.crouch)
    good, pts, nrm, apex, wall, wall_pts, wall_nrm = yield from _probe(search, idx, aim, None, hip_landing, start,
                                                                       ground, dive=dive, stance=stance, per=legs)
    if np.count_nonzero(good) == len(good):
        return good, pts, nrm, apex
    ok = good.copy()
    out_p = np.where(good[:, None], pts, 0.0)
    out_n = np.where(good[:, None], nrm, 0.0)
    out_a = np.where(good, apex, 0.0)
    retry = np.flatnonzero(~good)
    r = len(retry)
    a = aim[retry]
    across = a - hip_landing[retry]
    across[:, 2] = 0.0
    rest = rest[retry]
    yes = np.ones(r, dtype=bool)
    # off the wall along its (horizontal) normal, or back along the leg where it has none
    away = horizontal(wall_nrm[retry])
    back = -across / np.maximum(np.linalg.norm(across, axis=1), 1e-9)[:, None]
    away = np.where((np.linalg.norm(away, axis=1) > 1e-6)[:, None], normalize(away), back)
    front = wall_pts[retry] + away * search.wall_margin
    front[:, 2] = a[:, 2]
    groups = [(front, wall[retry])]
    groups += [(a + (rest - a) * f, yes) for f in _RETRY_FRACTIONS[1:]]
    if rest_landing is not None:
        groups.append((rest_landing[retry], yes))
    if search.ledge_search:
        groups += [(a - across * f, yes) for f in _INWARD]
        groups += [(a + across * f, yes) for f in _OUTWARD]
    k = len(groups)
    cand = np.stack([g[0] for g in groups], axis=1).reshape(r * k, 3)
    valid = np.stack([g[1] for g in groups], axis=1).reshape(r * k) & np.isfinite(cand).all(axis=1)
    found, p2, n2, a2 = yield from _first_good(search, idx, cand, np.repeat(retry, k), valid, k, hip_landing, start,
                                               ground, dive, stance)
    ok[retry] = found
    out_p[retry] = p2
    out_n[retry] = n2
    out_a[retry] = a2
    return ok, out_p, out_n, out_a


def _swing_only(search: _SearchLegs) -> _SearchLegs:
    """``search`` without the wall and leg-clearance casts: ``_probe`` then checks a foothold found otherwise (a
    climbing rig's reach casts) only for its swing's clearance."""
    found = search.__dict__.get("_swing_only")
    if found is None:
        found = copy.copy(search)
        found.ledge_search = found.leg_clearance = False
        found.leg_rows = {}  # its rounds' layout differs (no casts beside the swing)
        search._swing_only = found
    return found


_REACH_MARGIN = 0.01  # m: a surface hit this much short of the aim, from the hip toward it, is in the way


def _reach_toward(search: _SearchLegs, idx: np.ndarray, aim: np.ndarray, rest: np.ndarray, hip_landing: np.ndarray,
                  ground: Ground, rest_landing: np.ndarray | None, start: np.ndarray | None,
                  height: np.ndarray | None, leaving: np.ndarray | None = None):
    """A climbing rig's foothold search (``_footholds_gen``'s ``fan``): two casts from each hip at landing, one
    toward its aim, one toward the point a reach (the leg's) above it and a reach beyond: a surface hit on the first
    more than ``_REACH_MARGIN`` short of the aim, else one hit on the second (a wall just past the aim), facing the
    hip, within the slope limit and the reach radius, and with ``leg_clearance`` clear of the environment on the line
    to the hip and on the leg's last segment toward its knee (``_knee_ends``, ``_chord_clear``), is the foothold
    (apex: the step height); the other legs search as a rig on the ground does. With swing ``start`` and
    ``leaving`` normals, every swing found then passes ``_swing_over``."""
    m = len(idx)
    ok, pts, nrm = np.zeros(m, bool), np.zeros((m, 3)), np.zeros((m, 3))
    apex = np.array(search.step_height[idx], dtype=float)
    reach = search.reach[idx]
    high = aim + reach[:, None] * UP
    spans = [aim - hip_landing, high - hip_landing]
    lengths = [np.sqrt(np.einsum("ij,ij->i", v, v)) for v in spans]
    rows = np.flatnonzero((lengths[0] > 1e-9) & (lengths[1] > 1e-9))
    if len(rows):
        d = [v[rows] / n[rows, None] for v, n in zip(spans, lengths, strict=True)]
        cast = [lengths[0][rows], lengths[1][rows] + reach[rows]]
        (hit, p, q), = yield [(ground, "reach", np.concatenate([hip_landing[rows]] * 2), np.concatenate(d),
                               np.concatenate(cast))]
        k = len(rows)
        ends = np.concatenate([lengths[0][rows] - _REACH_MARGIN, cast[1]])
        away = p - np.concatenate([hip_landing[rows]] * 2)
        dirs = np.concatenate(d)
        good = (hit & (np.einsum("ij,ij->i", away, dirs) < ends) & (q[:, 2] >= search.cos_limit)
                & (np.einsum("ij,ij->i", q, dirs) < 0.0)
                & (np.sqrt(np.einsum("ij,ij->i", away, away)) <= np.tile(search.radius[idx[rows]], 2)))
        if search.leg_clearance:  # its line to the hip and its last segment toward the knee clear (as on the ground)
            hips = np.concatenate([hip_landing[rows]] * 2)
            rest_l = np.concatenate([(rest if rest_landing is None else rest_landing)[rows]] * 2)
            knees = _knee_ends(np.tile(search.knee[idx[rows]], (2, 1)), p, q, hips, rest_l)
            good = yield from _lip_clear(good, p, q, hips, ground, search.clearance_margin)
            good = yield from _chord_clear(good, p, q, np.concatenate([hips, knees]), ground, search.cast_length)
        took = np.zeros(k, bool)
        for j in (0, 1):
            gj, pj, qj = good[j * k:(j + 1) * k] & ~took, p[j * k:(j + 1) * k], q[j * k:(j + 1) * k]
            ok[rows[gj]], pts[rows[gj]], nrm[rows[gj]] = True, pj[gj], qj[gj]
            took |= gj
        found = np.flatnonzero(ok)
        if start is not None and search.clearance_samples > 0 and len(found):
            # the swing's apex clears what lies on the way (a box's top stepped onto from the floor, or off it down
            # to the floor beside its face), as the ground search's casts along the swing make it; one it cannot
            # clear goes to the ground search
            clear, _, _, over, _, _, _ = yield from _probe(
                _swing_only(search), idx[found], pts[found], None, hip_landing[found], start[found], ground,
                down=(np.ones(len(found), bool), pts[found], nrm[found]))
            apex[found] = over
            ok[found] = clear
    rest_rows = np.flatnonzero(~ok)
    if len(rest_rows):
        def part(a):
            return None if a is None else np.asarray(a)[rest_rows]

        found = yield from _footholds_gen(search, idx[rest_rows], aim[rest_rows], rest[rest_rows],
                                          hip_landing[rest_rows], ground, part(rest_landing), part(start),
                                          part(height), fan=False)
        ok[rest_rows], pts[rest_rows], nrm[rest_rows], apex[rest_rows] = found
        if search.leg_clearance:  # the lip rule holds for them too (a foot from the floor onto a face under its top)
            ok[rest_rows] = yield from _lip_clear(ok[rest_rows], pts[rest_rows], nrm[rest_rows], hip_landing[rest_rows],
                                                  ground, search.clearance_margin)
    if start is not None and leaving is not None and ok.any():
        ok, apex = yield from _swing_over(search, idx, ok, pts, nrm, apex, start, leaving, ground)
    return ok, pts, nrm, apex


_CONVEX_SLACK = 0.5  # share of a leg's step height a foothold lies behind another's surface: a convex edge between
_PATH_CHORDS = 16  # a climbing swing's path is checked as this many lines (``_swing_over``)
_PATH_APEXES = np.arange(1, 9) / 8.0  # shares of the way from its apex to max_apex a cut swing tries


def _swing_over(search: _SearchLegs, idx: np.ndarray, ok: np.ndarray, pts: np.ndarray, nrm: np.ndarray,
                apex: np.ndarray, start: np.ndarray, leaving: np.ndarray, ground: Ground):
    """A climbing rig's swings checked along the path they take: each found foothold (``ok``; ``pts``, ``nrm``) is
    swung to from ``start`` rising along ``surface.swing_up`` of ``leaving`` and ``nrm`` (the search's casts along
    the swing look along the frame's down: over an edge, where the frame has turned part of the way, that is not
    the way the swing rises), its ``apex`` first raised to pass a convex edge between the two surfaces
    (``surface.convex_apex``); then the path (``swing.path``, ``_PATH_CHORDS`` lines), lowered by up to
    ``clearance_margin`` along the way it rises, must not hit the environment (``_lines_hit``; the foot's touch at
    either end is no hit): a swing from a box's top down to the floor past its far face, or across a step, rises
    until it passes the edge, at the lowest of ``_PATH_APEXES`` of the way to ``max_apex`` that clears (one more
    round of casts); one no apex up to ``max_apex`` clears is refused (the leg stays planted). Returns (ok, apex)."""
    rows = np.flatnonzero(ok)
    legs, st, tg, n0, n1 = idx[rows], start[rows], pts[rows], leaving[rows], nrm[rows]
    up = surface_mod.swing_up(n0, n1)
    codes, cap = search.swing_curve[legs], search.max_apex[legs]
    over = surface_mod.convex_apex(st, tg, n0, n1, up, codes, search.clearance_margin,
                                   _CONVEX_SLACK * search.step_height[legs])
    a = np.minimum(np.maximum(apex[rows], over), np.maximum(cap, apex[rows]))
    cut = yield from _path_cut(search, st, tg, a, up, codes, ground)
    ok, apex = ok.copy(), np.array(apex, dtype=float, copy=True)
    if cut.any():
        c = np.flatnonzero(cut)
        k = len(_PATH_APEXES)
        tries = a[c, None] + np.maximum(cap[c] - a[c], 0.0)[:, None] * _PATH_APEXES[None, :]
        again = yield from _path_cut(search, np.repeat(st[c], k, axis=0), np.repeat(tg[c], k, axis=0),
                                     tries.ravel(), np.repeat(up[c], k, axis=0), np.repeat(codes[c], k), ground)
        clear = ~again.reshape(len(c), k)
        some = clear.any(axis=1)
        a[c] = np.where(some, tries[np.arange(len(c)), np.argmax(clear, axis=1)], a[c])
        ok[rows[c[~some]]] = False
    apex[rows] = a
    return ok, apex


_PATH_TOUCH = 1e-3  # m: a hit this close to a swing's start or target is the foot on its surface (``_path_cut``)


def _path_cut(search: _SearchLegs, start: np.ndarray, target: np.ndarray, apex: np.ndarray, up: np.ndarray,
              codes: np.ndarray, ground: Ground):
    """(N,) whether each swing's path (``swing.path``) lowered along ``up`` by its height over the start -> target
    segment, at most ``clearance_margin``, hits the environment anywhere but within ``_PATH_TOUCH`` of its ends
    (one round of casts, ``_lines_hit``)."""
    points, lift = swing.path(start, target, apex, codes, up, _PATH_CHORDS)
    low = points - up[:, None, :] * np.minimum(lift, search.clearance_margin)[:, :, None]
    hit, at = yield from _lines_hit(low[:, :-1].reshape(-1, 3), low[:, 1:].reshape(-1, 3), ground,
                                    search.cast_length)
    k = _PATH_CHORDS
    off = np.minimum(np.linalg.norm(at - np.repeat(start, k, axis=0), axis=1),
                     np.linalg.norm(at - np.repeat(target, k, axis=0), axis=1))
    return (hit & (off > _PATH_TOUCH)).reshape(-1, k).any(axis=1)


def _lip_clear(good: np.ndarray, pts: np.ndarray, nrm: np.ndarray, hips: np.ndarray, ground: Ground, margin: float):
    """``good`` with the footholds (``pts``, normals ``nrm``) whose surface does not go on ``margin`` toward the hip
    (``hips``, across the surface) refused: a ray from ``margin`` over the surface there back along the normal must meet
    a surface turned less than 20 degrees from the foothold's within ``margin`` / 2 of that point. A foothold a fan
    cast finds on a box's face just under its top edge (the hip over the top) is refused: the leg reaching down over
    the lip would touch the edge. One round of casts, only for the good ones (a generator like ``_probe``)."""
    rows = np.flatnonzero(good)
    if not len(rows):
        return good
    p, q = pts[rows], nrm[rows]
    way = hips[rows] - p
    way -= q * np.einsum("ij,ij->i", way, q)[:, None]
    size = np.sqrt(np.einsum("ij,ij->i", way, way))
    some = size > 1e-9
    rows, p, q, way, size = rows[some], p[some], q[some], way[some], size[some]
    if not len(rows):
        return good
    on = p + way * (margin / size)[:, None]
    (hit, at, n), = yield [(ground, ("lip", 2.0 * margin), on + margin * q, -q, np.full(len(rows), 2.0 * margin))]
    off = at - on
    fine = (hit & (np.sqrt(np.einsum("ij,ij->i", off, off)) <= 0.5 * margin)
            & (np.einsum("ij,ij->i", n, q) > surface_mod._TURNED))
    if fine.all():
        return good
    good = good.copy()
    good[rows[~fine]] = False
    return good


def _first_good(search: _SearchLegs, idx: np.ndarray, cand: np.ndarray, rows: np.ndarray, valid: np.ndarray, k: int,
                hip_landing: np.ndarray, start: np.ndarray | None, ground: Ground, dive: tuple | None = None,
                stance: tuple | None = None):
    """For each of ``len(cand) // k`` legs, the first good of its ``k`` candidates (rows ``rows`` of the lifting legs
    ``idx``; ``valid`` False: skipped) as ``_probe`` would judge them all, casting only what is needed: no ray for
    a candidate farther across from the hip than the reach radius; the down-casts of the others in one round; then,
    round by round, the wall and swing casts of each leg's first candidate whose down-cast was good, until one
    passes. Returns (found (r,), points (r,3), normals (r,3), apex (r,)), zeros where none is found."""
    hips = hip_landing[rows]
    radius = search.radius[idx[rows]]
    # the distance to a foothold straight below the candidate is at least this (a little slack for the hit's xy)
    d = cand[:, :2] - hips[:, :2]
    within = np.sqrt(np.einsum("ij,ij->i", d, d)) <= radius * (1.0 + 1e-9) + 1e-9
    sel = np.flatnonzero(valid & within)
    n = len(cand)
    r = n // k
    hit, pts, nrm = np.zeros(n, bool), np.zeros((n, 3)), np.zeros((n, 3))
    if len(sel):
        (h, p, q), = yield [(ground, "down", cand[sel] + search.ray_height * UP, _down_rays(len(sel)),
                             np.full(len(sel), search.cast_length))]
        hit[sel], pts[sel], nrm[sel] = h, p, q
    landing = (hit & (nrm[:, 2] >= search.cos_limit) & _in_reach(pts, hips, radius, dive, rows)).reshape(r, k)
    found = np.zeros(r, bool)
    out_p, out_n, out_a = np.zeros((r, 3)), np.zeros((r, 3)), np.zeros(r)
    while landing.any():
        legs_left = np.flatnonzero(landing.any(axis=1))
        first = np.argmax(landing[legs_left], axis=1)
        at = legs_left * k + first
        good, _, _, apex, _, _, _ = yield from _probe(search, idx, cand[at], rows[at], hip_landing, start, ground,
                                                      down=(hit[at], pts[at], nrm[at]), dive=dive, stance=stance)
        done = legs_left[good]
        found[done] = True
        out_p[done], out_n[done], out_a[done] = pts[at[good]], nrm[at[good]], apex[good]
        landing[done] = False
        landing[legs_left[~good], first[~good]] = False
    return found, out_p, out_n, out_a


def _in_reach(pts: np.ndarray, hips: np.ndarray, radius: np.ndarray, dive: tuple | None,
              rows: np.ndarray | None) -> np.ndarray:
    """Footholds ``pts`` (N,3) within ``radius`` (N,) of their ``hips`` (N,3). With ``dive`` ((m,) arrays of the
    lifting legs: the body height plus ``height_weight`` x the rest sole's height at landing, ``height_weight``,
    the most the body crouches) a foothold below the rest sole is judged from the hip lowered by what the body
    will come down for it (``body.settle`` takes the body down to the lowest planted foot's drop times the
    height weight), at most the crouch; ``rows``: each candidate's lifting leg (None: one each)."""
    e = pts - hips
    if dive is not None:
        base, w, most = dive if rows is None else (d[rows] for d in dive)
        e[:, 2] += np.minimum(np.maximum(base - w * pts[:, 2], 0.0), most)  # np.clip's values, a ufunc call less
    return np.sqrt(_dot(e, e)) <= radius


_STRAIGHT = 1e-6  # 1 - cos of the largest turn between two segments that still counts as one (a split bone)


def _knee_joint(chain: np.ndarray, k: int) -> int:
    """The index of the last joint of the rest chain ``chain`` (``k`` joints) where it bends: its last interior joint,
    or the one before where the segments on both sides of it lie on one line (a bone split into segment bones, as
    Rigify's deform chains are: their joints between halves of one bone bend no more than the bone does); 0 where the
    whole chain is straight."""
    j = k - 2
    while j > 0:
        after = chain[k - 1] - chain[j]
        before = chain[j] - chain[j - 1]
        a, b = float(np.sqrt(after @ after)), float(np.sqrt(before @ before))
        if a <= 1e-12 or b <= 1e-12 or float(after @ before) < (1.0 - _STRAIGHT) * a * b:
            return j
        j -= 1
    return 0


def _rest_knees(c) -> np.ndarray:
    """``WalkerConfig.knee`` of config ``c``: per leg, the rest chain's last joint where it bends (``_knee_joint``)
    and the length from it to the chain's end."""
    n = len(c.rest)
    out = np.zeros((n, 4))
    for i in range(n):
        k = int(c.joint_counts[i])
        hip = np.asarray(c.hips[i], dtype=float)
        way = np.asarray(c.rest[i], dtype=float) - hip
        way[2] = 0.0
        size = float(np.sqrt(way @ way))
        j = _knee_joint(np.asarray(c.chain_rest[i], dtype=float), k) if k >= 3 else 0
        if j == 0 or size <= 1e-9:
            continue
        way /= size
        off = c.chain_rest[i, j] - hip
        length = float(c.lengths[i, j:k - 1].sum())  # from the knee to the chain's end
        out[i] = off[0] * way[0] + off[1] * way[1], off[1] * way[0] - off[0] * way[1], off[2], length
    return out


class _Knees:
    """Rows of ``WalkerConfig.knee`` laid out for ``_knee_ends``: each column spread to the (N,3) rows it scales (no
    broadcasting a call) and the constants it compares with as rows, made once (a ``_LegRows`` keeps its legs')."""

    __slots__ = ("across", "side", "up", "up_z", "length", "has", "tiny", "one", "zero")

    def __init__(self, knee: np.ndarray):
        knee = np.asarray(knee, dtype=float)
        self.across, self.side, self.up = (np.repeat(knee[:, j:j + 1], 3, axis=1) for j in range(3))
        self.up_z, self.length = knee[:, 2].copy(), knee[:, 3].copy()
        self.has = self.length > 0.0  # a leg with a knee
        self.tiny, self.one, self.zero = np.full(len(knee), 1e-9), np.ones(len(knee)), np.zeros(len(knee))


def _knee_ends(knee, pts: np.ndarray, nrm: np.ndarray, hips: np.ndarray, rest: np.ndarray) -> np.ndarray:
    """(N,3) where a leg's last segment (``knee``: rows of ``WalkerConfig.knee``, or their ``_Knees``) ends, standing
    on footholds ``pts`` (normals ``nrm``) with its hip at ``hips`` and its rest point at ``rest``: the rest knee laid
    out around the hip in the foothold's frame (up its normal, forward the rest point's way from the hip), the segment
    from the foothold toward it (the IK's first pass from a rest seed, which bends the same way). NaN rows: none."""
    k = knee if isinstance(knee, _Knees) else _Knees(knee)
    rest_off = rest - hips
    rest_up = _dot(rest_off, nrm)
    way = rest_off - nrm * rest_up[:, None]
    size = np.sqrt(_dot(way, way))
    ok = (size > k.tiny) & k.has
    way = way / np.where(ok, size, k.one)[:, None]
    at = hips + k.across * way + k.side * fabrik._cross(nrm, way) + k.up * nrm
    # never lower over the foothold than the rest knee stands over the rest point: a foothold above it (a step's top
    # before the body rises) bends the knee up, it does not sink the knee into the step
    low = (k.up_z - rest_up) - _dot(at - pts, nrm)
    at = at + np.maximum(low, k.zero)[:, None] * nrm
    seg = at - pts
    span = np.sqrt(_dot(seg, seg))
    ok &= span > k.tiny
    return np.where(ok[:, None], pts + seg * (k.length / np.where(ok, span, k.one))[:, None], np.nan)


def _down_rays(n: int) -> np.ndarray:
    """(n,3) straight-down unit vectors (a new array per query: the ground may keep or change it)."""
    d = np.zeros((n, 3))
    d[:, 2] = -1.0
    return d


def _probe(search: _SearchLegs, idx: np.ndarray, cand: np.ndarray, rows: np.ndarray, hip_landing: np.ndarray,
           start: np.ndarray | None, ground: Ground, down: tuple | None = None, dive: tuple | None = None,
           stance: tuple | None = None, per: _LegRows | None = None):
    """Check candidate footholds ``cand`` (N,3) of the lifting legs ``idx[rows]`` (``rows`` index
    ``hip_landing`` (m,3) / ``start`` (m,3); None: one candidate per lifting leg), all in one round of ground
    calls:

    - a down-cast from ``ray_height`` above the candidate (``down``: its (hit, points, normals), already cast):
      it must hit a surface no steeper than ``slope_limit`` within ``reach_limit`` x the chain length of the
      hip at landing (lowered as the body will come down for a foothold in a dip: ``_in_reach``);
    - with ``ledge_search``, a horizontal cast from the hip at landing toward the candidate: a surface
      steeper than the slope limit in between (a wall) means the foothold lies behind or inside it;
    - with a swing ``start`` and ``clearance_samples`` > 0, down-casts along the swing
      (``swing.clearance_apex``): an obstacle the arc cannot clear even at ``max_apex`` rejects it (land
      before it instead);
    - with ``leg_clearance``, in a second round for the candidates still good, a cast from just above the
      foothold (``_CHORD_LIFT`` along its normal) to the hip at landing: the leg (its knees bend up, above that
      line) stands over the ground there only if the line is clear; a riser or a box edge across it (a foot at
      the foot of a step, its leg reaching over the step's edge) rejects it. With ``stance`` (rest points at
      landing, the unit direction the body goes (the aim's lead over its rest point, 0 standing) and how far
      behind its rest point a foot lifts (its reach)) the line to where the hip will be when the foot lifts
      again is cast too: the hip at landing moved on by the candidate's lead plus that reach.

    ``per``: the candidates' ``_LegRows`` where the caller has them (one candidate per lifting leg).

    Returns (good (N,), points (N,3), normals (N,3), apex (N,) m, wall (N,) bool, wall points and wall
    normals (N,3)). A generator like ``_footholds_gen``."""
    n = len(cand)
    if rows is None:
        legs, hips, st = idx, hip_landing, start
    else:
        legs, hips, st = idx[rows], hip_landing[rows], None if start is None else start[rows]
    per = _leg_rows(search, legs) if per is None else per
    ks = search.clearance_samples if start is not None else 0
    # every ray of the round laid out in one array: the down-casts (the candidates' unless given, then those along
    # the swings and beside them toward the hip), then the horizontal casts from the hips; they go out as one call
    # on an exact ground, else as two (a heightfield marches the horizontal ones: their own max_distance keeps that
    # cheap)
    first = n if down is None else 0
    nk = n * ks
    under = len(_UNDER_LEG) if ks > 0 and search.leg_clearance else 0
    nd = first + (1 + under) * nk
    total = nd + (n if search.ledge_search else 0)
    origins, dirs, dists = np.empty((total, 3)), np.empty((total, 3)), np.empty(total)
    dirs[:nd] = per.down[:nd]
    if first:
        np.add(cand, per.ray_up, out=origins[:n])
        dists[:n] = search.cast_length
    if ks > 0:
        sp = origins[first:first + nk]
        sp[:] = swing.sample_points(st, cand, ks).reshape(-1, 3)
        above = (np.maximum(st[:, 2], cand[:, 2]).repeat(ks) - sp[:, 2]) + per.ray_height
        sp[:, 2] += above
        np.add(above, per.beyond, out=dists[first:first + nk])
        if under:  # the ground under the leg beside the path: toward the hip at landing
            toward = hips.repeat(ks, axis=0) - sp
            toward[:, 2] = 0.0
            for j, share in enumerate(per.under, 1):
                np.add(sp, share * toward, out=origins[first + j * nk:first + (j + 1) * nk])
                dists[first + j * nk:first + (j + 1) * nk] = dists[first:first + nk]
    side = None  # the rows cast sideways: None (none), True (all), or a mask
    if search.ledge_search:
        across = cand - hips
        across[:, 2] = 0.0
        span = np.sqrt(_dot(across, across))
        side = span > 1e-9
        origins[nd:] = hips
        dists[nd:] = span
        np.divide(across, np.maximum(span, per.tiny)[:, None], out=dirs[nd:])  # the rows not cast are dropped
        if np.count_nonzero(side) == n:
            side = True
        else:  # a candidate straight out from its hip casts none
            keep = np.ones(total, bool)
            keep[nd:] = side
            origins, dirs, dists = origins[keep], dirs[keep], dists[keep]
    parts = [(kind, a, b) for kind, a, b in (("down", 0, nd), ("side", nd, len(origins))) if b > a]
    if len(parts) == 2 and _exact(ground):
        parts = [("round", 0, len(origins))]
    results = yield [(ground, kind, origins[a:b], dirs[a:b], dists[a:b]) for kind, a, b in parts]
    if len(results) == 1:
        hit_all, pts_all, nrm_all = results[0]
    else:  # two slices (or no ray at all)
        hit_all, pts_all, nrm_all = ((np.concatenate(x) for x in zip(*results, strict=True)) if results else
                                     (np.zeros(0, bool), np.zeros((0, 3)), np.zeros((0, 3))))
    if down is None:
        hit, pts, nrm = hit_all[:n], pts_all[:n], nrm_all[:n]
    else:
        hit, pts, nrm = down
    if side is True:
        wall_pts, wall_nrm = pts_all[nd:], nrm_all[nd:]
        wall = hit_all[nd:] & (wall_nrm[:, 2] < per.cos_limit)
    else:
        wall = np.zeros(n, dtype=bool)
        wall_pts = np.zeros((n, 3))
        wall_nrm = np.zeros((n, 3))
        if side is not None and len(origins) > nd:
            wall_pts[side] = pts_all[nd:]
            wall_nrm[side] = nrm_all[nd:]
            wall[side] = hit_all[nd:] & (nrm_all[nd:, 2] < search.cos_limit)
    good = hit & (nrm[:, 2] >= per.cos_limit) & _in_reach(pts, hips, per.radius, dive, rows)
    if side is not None:
        good &= ~wall
    apex = per.step_height
    if ks > 0:
        heights = np.where(hit_all[first:nd], pts_all[first:nd, 2], per.no_ground[:nd - first])
        top = heights[:nk]
        if under:
            # a line from the foot to the hip clears ground z at a fraction f of the way toward the hip when the
            # foot is at least (z - f * hip z) / (1 - f) high: that much ground under the path (the leg, its
            # knees up, is above the line); each sample takes the highest of its three
            hip_z = hips[:, 2].repeat(ks)
            for j, (share, rest) in enumerate(per.under_z, 1):
                beside = heights[j * nk:(j + 1) * nk]
                beside -= share * hip_z
                beside /= rest
                top = np.maximum(top, beside)
        heights = top.reshape(n, ks)
        if search.climb:
            # seen from a surface frame turning over an edge, the surface left lies behind the path: its hits (from
            # behind, higher over the path than any arc could rise) are no obstacle on the way
            top = np.maximum(st[:, 2], np.where(hit, pts[:, 2], cand[:, 2]))[:, None] + per.max_apex[:, None]
            heights = np.where(heights > top, -np.inf, heights)
        need = swing.clearance_apex(st, np.where(hit[:, None], pts, cand), heights, apex, per.codes,
                                    margin=search.clearance_margin)
        good &= need <= per.apex_cap
        apex = np.minimum(need, per.max_apex)
    if search.leg_clearance:
        ends = hips
        if stance is not None:
            rest_l, ahead, reach = stance if rows is None else (x[rows] for x in stance)
            travel = np.maximum(_dot(cand - rest_l, ahead) + reach, per.zero)
            moved = ahead * travel[:, None]
            # the leg at landing and when the foot lifts again (the hip moved on by ``moved``), its rows in one array:
            # both knees in one call
            hips2, pts2, nrm2, rest2 = np.concatenate([hips, hips, pts, pts, nrm, nrm, rest_l, rest_l]).reshape(
                4, 2 * n, 3)
            hips2[n:] += moved
            rest2[n:] += moved
            ends = np.concatenate([hips2, _knee_ends(per.knee2, pts2, nrm2, hips2, rest2)])
        good = yield from _chord_clear(good, pts, nrm, ends, ground, search.cast_length)
    return good, pts, nrm, apex, wall, wall_pts, wall_nrm


_UNDER_LEG = np.array([0.15, 0.4])  # the swing's ground samples beside the path: fractions of the way to the hip
_CHORD_LIFT = 2e-3  # m above a foothold (along its normal) the leg-clearance cast starts


def _chord_clear(good: np.ndarray, pts: np.ndarray, nrm: np.ndarray, ends: np.ndarray, ground: Ground, cast: float):
    """``good`` with the candidates whose line from just above the foothold to any of ``ends`` ((k*N,3): k blocks of N
    rows, NaN rows: none; the hip at landing, where it will be when the foot lifts again, the leg's last segment at
    both) hits the environment refused (``_lines_hit``: one round of casts, only for the good ones)."""
    rows = good.nonzero()[0]
    if not len(rows):
        return good
    n = len(good)
    k = len(ends) // n
    start = pts + _CHORD_LIFT * nrm
    if len(rows) < n:  # the good ones' rows of every block
        start, ends = start[rows], ends.reshape(k, n, 3)[:, rows].reshape(-1, 3)
    hit, _ = yield from _lines_hit(np.concatenate([start] * k), ends, ground, cast)
    if not np.count_nonzero(hit):
        return good
    good = good.copy()
    good[np.concatenate([rows] * k)[hit]] = False
    return good


def _lines_hit(origins: np.ndarray, ends: np.ndarray, ground: Ground, cast: float):
    """Which lines from ``origins`` (N,3) to ``ends`` (N,3) (NaN or zero length: none) hit the environment before
    their end, and where: (hit (N,), points (N,3)), one round of casts (a generator like ``_probe``). Every ray is
    cast ``cast`` metres, the hits past its line's end dropped: the ground sees the same query for a line whatever
    else is cast with it (a heightfield marches a ray in steps of the call's longest ray)."""
    span = ends - origins
    length = np.sqrt(_dot(span, span))
    cast_rows = np.isfinite(length) & (length > 1e-9)
    # the lines cast: every row as it is (the usual case), else the rows picked out and their answers put back
    rows = None if np.count_nonzero(cast_rows) == len(origins) else cast_rows.nonzero()[0]
    o, d, size = (origins, span, length) if rows is None else (origins[rows], span[rows], length[rows])
    if len(o):
        (h, p, _), = yield [(ground, ("chord", cast), o, d / size[:, None], float(cast))]
        h = h & (_dot(p - o, d) < size * size)
    else:
        h, p = np.zeros(0, bool), np.zeros((0, 3))
    if rows is None:
        return h, p
    hit, at = np.zeros(len(origins), bool), np.zeros((len(origins), 3))
    hit[rows], at[rows] = h, p
    return hit, at


def _exact(ground) -> bool:
    """Whether ``ground`` answers a ray the same whatever the call's max_distance past the ray's own length (a BVH's
    nearest hit; the ground says so with ``exact_lengths``): then rays of any lengths share one call, each ray's hits
    past its own length dropped (``_cast_many``). A heightfield, whose marching step follows the call's longest ray,
    is not."""
    return getattr(ground, "exact_lengths", False)


def _cast_group(ground, rays: list) -> list:
    """The answers to several queries' rays ((origins, directions, lengths) each) on one ground, in one call."""
    if len(rays) == 1:
        return [_cast_many(ground, *rays[0])]
    hit, pts, nrm = _cast_many(ground, np.concatenate([r[0] for r in rays]), np.concatenate([r[1] for r in rays]),
                               np.concatenate([np.full(len(r[0]), r[2]) if type(r[2]) is float else r[2]
                                               for r in rays]))
    out, at = [], 0
    for o, _, _ in rays:
        n = len(o)
        out.append((hit[at:at + n], pts[at:at + n], nrm[at:at + n]))
        at += n
    return out


def _run_casts(gens: list) -> list:
    """Drive foothold searches (``_footholds_gen``): each round, the ground queries of every search go out as
    one call per (ground, kind) (down-casts, horizontal casts; one call per ground where it is ``_exact``), then
    each search gets its own rows back. Returns the searches' results in order."""
    if len(gens) == 1:  # one search: its queries go out as they are (on an exact ground, together)
        g = gens[0]
        try:
            requests = g.send(None)
            while True:
                if len(requests) > 1 and _exact(requests[0][0]) and all(q[0] is requests[0][0] for q in requests):
                    answers = _cast_group(requests[0][0], [q[2:] for q in requests])
                else:
                    answers = [_cast_many(ground, o, d, dist) for ground, _, o, d, dist in requests]
                requests = g.send(answers)
        except StopIteration as stop:
            return [stop.value]
    out = [None] * len(gens)
    pending = []
    for i, g in enumerate(gens):
        try:
            pending.append((i, g, g.send(None)))
        except StopIteration as stop:
            out[i] = stop.value
    while pending:
        groups: dict = {}
        for slot, (_, _, requests) in enumerate(pending):
            for k, (ground, kind, o, d, dist) in enumerate(requests):
                key = (id(ground), None if _exact(ground) else kind)
                groups.setdefault(key, (ground, []))[1].append((slot, k, o, d, dist))
        answers = [[None] * len(req) for _, _, req in pending]
        for ground, items in groups.values():
            for (slot, k, _, _, _), found in zip(items, _cast_group(ground, [it[2:] for it in items]), strict=True):
                answers[slot][k] = found
        nxt = []
        for (i, g, _), ans in zip(pending, answers, strict=True):
            try:
                nxt.append((i, g, g.send(ans)))
            except StopIteration as stop:
                out[i] = stop.value
        pending = nxt
    return out


def _search_key(c) -> tuple:
    """Configs with equal keys search footholds with the same settings (their legs can share one search)."""
    return memo(c, "_search_key", lambda: (
        float(c.ray_height), float(c.max_ray_distance), float(c.slope_limit), float(c.reach_limit),
        bool(c.ledge_search), float(c.wall_margin), int(c.clearance_samples), float(c.clearance_margin),
        bool(c.leg_clearance), c.surface))


class _SearchLegs:
    """What the foothold search (``_footholds_gen``) reads: the search settings of one config and per-leg arrays of
    the legs it searches for (one rig's, or every rig's of a batch, stacked), computed once."""

    def __init__(self, c, legs):
        for name in ("ray_height", "max_ray_distance", "ledge_search", "wall_margin", "clearance_samples",
                     "clearance_margin", "leg_clearance"):
            setattr(self, name, getattr(c, name))
        self.climb = c.surface == surface_mod.CLIMB
        self.cos_limit = float(np.cos(c.slope_limit)) - 1e-12
        self.cast_length = self.ray_height + self.max_ray_distance
        self.ray_up = self.ray_height * UP  # a candidate's down-cast starts this far over it
        self.radius = np.asarray(legs.search_radius, dtype=float)
        self.reach = np.asarray(legs.reach, dtype=float)
        self.step_height = np.asarray(legs.step_height, dtype=float)
        self.max_apex = np.asarray(legs.max_apex, dtype=float)
        self.swing_curve = np.asarray(legs.swing_curve, dtype=np.intp)  # the codes as the index type they are used as
        self.height_weight = np.asarray(legs.height_weights, dtype=float)
        self.ankle_height = np.asarray(legs.ankle_height, dtype=float)
        self.crouch = np.asarray(legs.crouch, dtype=float)
        self.knee = np.asarray(legs.knee, dtype=float)
        self.leg_rows: dict = {}  # the legs' bytes -> their ``_LegRows`` (``_leg_rows``)


_LEG_ROWS_KEPT = 64  # leg sets whose ``_LegRows`` a search keeps: one rig's few sets, again and again
_LEG_ROWS_KEPT_LEGS = 24  # ... of at most this many legs (many rigs' stacked sets differ from frame to frame)


class _LegRows:
    """The per-leg values of one set of a search's legs (one row per lifting leg or candidate, in order), gathered
    once per set and kept by the search (``_leg_rows``): a rig's legs lift in the same few sets again and again, so a
    search's gathers and the constants derived from them are made once, not every search and round. Read-only."""

    __slots__ = ("radius", "step_height", "max_apex", "knee", "reach", "height_weight", "ankle_height", "crouch",
                 "codes", "still", "apex_cap", "zero", "tiny", "cos_limit", "ray_up", "down", "ray_height", "beyond",
                 "no_ground", "under", "under_z", "knee2")

    def __init__(self, search: _SearchLegs, legs: np.ndarray):
        for name in ("radius", "step_height", "max_apex", "knee", "reach", "height_weight", "ankle_height", "crouch"):
            setattr(self, name, getattr(search, name)[legs])
        self.codes = search.swing_curve[legs]
        self.still = 1e-6 * self.radius  # a lead this short over the rest point at landing: the body stands
        self.apex_cap = self.max_apex + 1e-12  # the highest apex a swing may need
        # the search's constants as rows of ``_probe``'s round (same-shaped operands: no broadcasting a call)
        n, ks = len(legs), search.clearance_samples
        nk = n * ks
        under = len(_UNDER_LEG) if ks > 0 and search.leg_clearance else 0
        self.zero, self.tiny, self.cos_limit = np.zeros(n), np.full(n, 1e-9), np.full(n, search.cos_limit)
        self.ray_up = np.tile(search.ray_up, (n, 1))
        self.down = np.tile(_DOWN, (n + (1 + under) * nk, 1))  # the round's down-cast directions
        self.ray_height, self.beyond = np.full(nk, search.ray_height), np.full(nk, 2.0 * search.max_ray_distance)
        self.no_ground = np.full((1 + under) * nk, -np.inf)  # a sample's height where its ray hits nothing
        self.under = [np.full((nk, 3), share) for share in _UNDER_LEG[:under]]
        self.under_z = [(np.full(nk, share), np.full(nk, 1.0 - share)) for share in _UNDER_LEG[:under]]
        for name in self.__slots__[:-3]:
            getattr(self, name).setflags(write=False)
        for a in self.under + [x for pair in self.under_z for x in pair]:
            a.setflags(write=False)
        self.knee2 = _Knees(np.concatenate([self.knee, self.knee]))  # each leg's knee at landing, when it lifts again


def _leg_rows(search: _SearchLegs, legs: np.ndarray) -> _LegRows:
    """``search``'s ``_LegRows`` of its legs ``legs`` (intp)."""
    if len(legs) > _LEG_ROWS_KEPT_LEGS:
        return _LegRows(search, legs)
    key = legs.tobytes()
    found = search.leg_rows.get(key)
    if found is None:
        if len(search.leg_rows) >= _LEG_ROWS_KEPT:
            search.leg_rows.clear()
        found = search.leg_rows[key] = _LegRows(search, legs)
    return found


def _search_of(c) -> _SearchLegs:
    """The search of one rig."""
    return memo(c, "_search", lambda: _SearchLegs(c, c))
