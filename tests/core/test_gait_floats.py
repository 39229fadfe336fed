"""gait's Python-float helpers (``time_to_leave_f``, ``leaves_within``, ``_centre_inside_f``) give the numpy
``time_to_leave`` / ``centre_inside`` results bit for bit (the walker's numpy prefilter of the planner uses
``time_to_leave``, so the two must decide alike): hypothesis cases plus seeded random ones (hypothesis favours
simple numbers, which round alike far more often than measured ones do)."""

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from procedural_legs.core import gait

DT = 1 / 30
finite = st.floats(-3.0, 3.0, allow_nan=False, allow_infinity=False)
vec = st.tuples(finite, finite, finite)


@given(offset=vec, velocity=vec, radius=st.floats(0.0, 4.0))
def test_time_to_leave_f_matches_time_to_leave(offset, velocity, radius):
    want = gait.time_to_leave(np.array([offset]), np.array([velocity]), np.array([radius]))[0]
    assert gait.time_to_leave_f(*offset, *velocity, radius) == want


def _random_offsets(rng, n):
    a = rng.normal(size=(n, 3)) * 0.3
    u = rng.normal(size=(n, 3)) * rng.choice([0.0, 1e-10, 0.1, 1.0, 5.0], size=(n, 1))
    return a, u, np.abs(rng.normal(size=n)) * 0.5


def test_time_to_leave_f_matches_on_measured_numbers():
    rng = np.random.default_rng(1)
    a, u, r = _random_offsets(rng, 20000)
    want = gait.time_to_leave(a, u, r)
    got = [gait.time_to_leave_f(*x, *y, z) for x, y, z in zip(a.tolist(), u.tolist(), r.tolist(), strict=True)]
    assert np.array(got).tobytes() == want.tobytes()


def test_leaves_within_decides_like_the_exact_time():
    rng = np.random.default_rng(2)
    a, u, r = _random_offsets(rng, 20000)
    t = gait.time_to_leave(a, u, r)
    horizons = rng.choice([0.0, DT, 0.2, 0.5], size=len(t))
    checked = 0
    for x, y, z, tt, h in zip(a.tolist(), u.tolist(), r.tolist(), t.tolist(), horizons.tolist(), strict=True):
        cases = [h]
        if math.isfinite(tt):  # horizons right at the exact time, where only the exact time can decide
            cases += [tt, math.nextafter(tt, 0.0), math.nextafter(tt, 1.0), tt * (1 + 1e-12), tt * (1 - 1e-12)]
        for hz in cases:
            assert gait.leaves_within(*x, *y, z, hz) == (gait.time_to_leave_f(*x, *y, z) <= hz)
            checked += 1
    assert checked > 50000


@given(points=st.lists(st.tuples(finite, finite), min_size=0, max_size=7), centre=st.tuples(finite, finite))
def test_centre_inside_f_matches_centre_inside(points, centre):
    want = gait.centre_inside(np.array(points, dtype=float).reshape(-1, 2), np.array(centre))
    assert gait._centre_inside_f([list(p) for p in points], *centre) == want


def test_centre_inside_f_near_the_limit(monkeypatch):
    """The centre on an edge of the polygon (the widest angular gap is pi) and where the gap is the limit
    pi - eps itself, within rounding: there numpy's arctan2 decides."""
    calls = []
    centre_inside = gait.centre_inside
    monkeypatch.setattr(gait, "centre_inside", lambda *a: calls.append(1) or centre_inside(*a))
    for sx in (1.0, 0.5, 1e-3):
        for lift in (0.0, 1e-10, 1e-9, -1e-9, 2e-9):
            pts = [[-sx, 0.0], [sx, sx * lift], [0.3, 0.7], [-0.2, 0.4]]
            want = centre_inside(np.array(pts), np.zeros(2))
            assert gait._centre_inside_f(pts, 0.0, 0.0) == want
    assert calls  # some were too close to call in floats
