"""The foothold search casts only what it needs (``footholds._first_good``) and picks exactly what checking every
fallback candidate in full would pick: the first good one in the search's order."""

import numpy as np
import pytest
import rigs

from procedural_legs.core import footholds, terrain
from procedural_legs.core import transforms as tf

GROUNDS = {"noise": terrain.noise(0.06, 1.5, seed=2), "steps": terrain.steps(0.08, 0.45, (0, 1), start=0.6),
           "walls": terrain.union(terrain.flat(), terrain.box((0.3, 1.0, 0.1), (0.6, 0.3, 0.2)),
                                  terrain.box((-0.4, 1.6, 0.25), (0.4, 0.2, 0.5)),
                                  terrain.box((0.5, 2.4, 0.04), (0.8, 0.8, 0.08)))}


class Counting:
    def __init__(self, ground):
        self.ground, self.rays = ground, 0

    def __call__(self, origins, directions, max_distance):
        self.rays += len(origins)
        return self.ground(origins, directions, max_distance)


def _every_candidate(config, idx, cand, rows, valid, k, hip_landing, start, ground, dive=None, stance=None):
    """The rule spelled out: every valid candidate checked in full by ``_probe`` in one round, the first good
    one of each leg taken."""
    n = len(cand)
    good, pts, nrm, apex = np.zeros(n, bool), np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n)
    sel = np.flatnonzero(valid)
    if len(sel):
        g, p, q, a, *_ = yield from footholds._probe(config, idx, cand[sel], rows[sel], hip_landing, start, ground,
                                                  dive=dive, stance=stance)
        good[sel], pts[sel], nrm[sel], apex[sel] = g, p, q, a
    good = good.reshape(-1, k)
    found = good.any(axis=1)
    pick = np.arange(len(good)) * k + np.argmax(good, axis=1)
    keep = found[:, None]
    return found, np.where(keep, pts[pick], 0.0), np.where(keep, nrm[pick], 0.0), np.where(found, apex[pick], 0.0)


@pytest.mark.parametrize("ground_name", list(GROUNDS))
def test_search_picks_what_checking_every_candidate_picks_with_fewer_rays(ground_name, monkeypatch):
    g = GROUNDS[ground_name]
    rng = np.random.default_rng(4)
    heights = np.random.default_rng(5)  # every other case judges footholds in dips from a hip coming down
    staged, full = Counting(g), Counting(g)
    moved = 0
    for t in range(300):
        cfg = (rigs.hexapod(), rigs.preview_hexapod(), rigs.hexapod(ledge_search=False))[t % 3]
        n = cfg.legs
        m = tf.compose(tf.rotation_from_vector(rng.normal(size=3) * [0.05, 0.05, 2.0]),
                       np.array([rng.uniform(-1, 1), rng.uniform(0, 3), 0.3]))
        rest_w = tf.apply(m, np.asarray(cfg.rest))
        idx = np.flatnonzero(rng.random(n) < 0.4)
        if not len(idx):
            idx = np.array([int(rng.integers(0, n))])
        aim = rest_w[idx] + rng.normal(size=(len(idx), 3)) * [0.2, 0.2, 0.05]
        hips = tf.apply(m, np.asarray(cfg.hips)[idx]) + rng.normal(size=(len(idx), 3)) * 0.05
        start = rest_w[idx] + rng.normal(size=(len(idx), 3)) * [0.1, 0.1, 0.02]
        rest_landing = rest_w[idx] + rng.normal(size=(len(idx), 3)) * 0.05
        height = heights.uniform(-0.05, 0.1, len(idx)) if t % 2 else None
        got = footholds._footholds(cfg, idx, aim, rest_w, hips, staged, rest_landing, start=start, height=height)
        with monkeypatch.context() as patch:
            patch.setattr(footholds, "_first_good", _every_candidate)
            want = footholds._footholds(cfg, idx, aim, rest_w, hips, full, rest_landing, start=start, height=height)
        for a, b in zip(got, want, strict=True):
            assert a.dtype == b.dtype and a.shape == b.shape
            np.testing.assert_array_equal(a, b)
        moved += int((got[0] & np.any(got[1] != aim, axis=1)).sum())
    assert moved > 20  # the fallbacks found footholds too
    assert staged.rays < full.rays, (staged.rays, full.rays)


def test_no_ray_for_fallbacks_out_of_reach():
    """An aim far beyond every leg's reach over empty space: the fallbacks out of reach across are not cast."""
    cfg = rigs.hexapod()
    g = Counting(terrain.flat())
    m = np.eye(4)
    m[2, 3] = rigs.BODY_HEIGHT
    rest_w = tf.apply(m, np.asarray(cfg.rest))
    idx = np.array([0])
    hips = tf.apply(m, np.asarray(cfg.hips)[idx])
    aim = hips + [[0.0, 5.0, -rigs.BODY_HEIGHT]]  # 5 m ahead: no foothold there is in reach
    ok, pts, _, _ = footholds._footholds(cfg, idx, aim, rest_w, hips, g, rest_w[idx], start=rest_w[idx])
    assert ok[0]  # the shortened step or the rest point
    assert np.linalg.norm(pts[0] - hips[0]) <= cfg.reach_limit * cfg.total_length[0]
    # the aim's full check (1 down + 8 along the swing and 16 beside it under the leg + 1 wall) + the in-reach
    # fallbacks' down-casts + one full check of the first that lands (with its two leg-clearance casts): far fewer
    # than the 13 fallbacks' full checks (some 360 rays)
    assert g.rays < 70, g.rays


def test_a_search_of_no_legs_finds_no_footholds_and_casts_nothing():
    """No lifting legs (swing starts given, so the round would cast along the swings): empty answers, no ray."""
    cfg = rigs.hexapod()
    g = Counting(terrain.flat())
    rest_w = np.asarray(cfg.rest, dtype=float)
    none = np.zeros((0, 3))
    ok, pts, nrm, apex = footholds._footholds(cfg, np.zeros(0, np.intp), none, rest_w, none, g, none, start=none)
    assert ok.shape == (0,) and ok.dtype == bool
    assert pts.shape == nrm.shape == (0, 3) and apex.shape == (0,)
    assert g.rays == 0


class Calls(Counting):
    """``Counting`` that also counts calls and says whether its ground is exact (``footholds._exact``)."""

    def __init__(self, ground, exact):
        super().__init__(ground)
        self.calls, self.exact_lengths = 0, exact

    def __call__(self, origins, directions, max_distance):
        self.calls += 1
        return super().__call__(origins, directions, max_distance)


# boxes only (a floor slab, a low block, a wall): each ray's nearest hit, whatever the call's max_distance
BOXES = terrain.union(terrain.box((0.0, 1.5, -0.5), (8.0, 8.0, 1.0)), terrain.box((0.3, 1.0, 0.1), (0.6, 0.3, 0.2)),
                      terrain.box((-0.4, 1.6, 0.25), (0.4, 0.2, 0.5)))


def test_an_exact_ground_answers_a_round_in_one_call():
    """On a ground whose answer to a ray does not depend on the call's max_distance past the ray's own length
    (``exact_lengths``: boxes here, a BVH in Blender) a round's down-casts, wall casts and leg-clearance lines go out
    in one call, for one search and for several driven together; the footholds are the same, from the same rays."""
    rng = np.random.default_rng(7)
    plain, alone, together = Calls(BOXES, False), Calls(BOXES, True), Calls(BOXES, True)
    first = Calls(BOXES, False)  # the first search of each pair on its own, as ``alone`` casts it
    moved = 0
    for t in range(120):
        cfg = (rigs.hexapod(), rigs.preview_hexapod())[t % 2]
        searches = []
        for _ in range(2):
            m = tf.compose(tf.rotation_from_vector(rng.normal(size=3) * [0.05, 0.05, 2.0]),
                           np.array([rng.uniform(-1, 1), rng.uniform(0, 3), 0.3]))
            rest_w = tf.apply(m, np.asarray(cfg.rest))
            idx = np.flatnonzero(rng.random(cfg.legs) < 0.4)
            if not len(idx):
                idx = np.array([int(rng.integers(0, cfg.legs))])
            aim = rest_w[idx] + rng.normal(size=(len(idx), 3)) * [0.2, 0.2, 0.05]
            hips = tf.apply(m, np.asarray(cfg.hips)[idx]) + rng.normal(size=(len(idx), 3)) * 0.05
            start = rest_w[idx] + rng.normal(size=(len(idx), 3)) * [0.1, 0.1, 0.02]
            rest_landing = rest_w[idx] + rng.normal(size=(len(idx), 3)) * 0.05
            searches.append((idx, aim, rest_w, hips, rest_landing, start))
        want = [footholds._footholds(cfg, idx, aim, rest_w, hips, plain, rest_landing, start=start)
                for idx, aim, rest_w, hips, rest_landing, start in searches]
        footholds._footholds(cfg, *searches[0][:4], first, searches[0][4], start=searches[0][5])
        one = footholds._footholds(cfg, *searches[0][:4], alone, searches[0][4], start=searches[0][5])
        both = footholds._run_casts([footholds._footholds_gen(footholds._search_of(cfg), idx, aim, rest_w[idx], hips,
                                                             together, rest_landing, start)
                                     for idx, aim, rest_w, hips, rest_landing, start in searches])
        for got, ref in ((one, want[0]), *zip(both, want, strict=True)):
            for a, b in zip(got, ref, strict=True):
                assert a.dtype == b.dtype and a.shape == b.shape
                np.testing.assert_array_equal(a, b)
        moved += int((want[0][0] & np.any(want[0][1] != searches[0][1], axis=1)).sum())
    assert moved > 10  # fallbacks were searched too, not only aims
    assert (alone.rays, together.rays) == (first.rays, plain.rays)
    assert alone.calls < first.calls and together.calls < plain.calls, (alone.calls, first.calls, together.calls,
                                                                         plain.calls)
