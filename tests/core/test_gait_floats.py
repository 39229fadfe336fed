"""gait's Python-float twins (``plan_floats``, ``time_to_leave_f``, ``leaves_within``) give ``plan`` /
``time_to_leave``'s results bit for bit: hypothesis cases plus seeded random ones (hypothesis favours simple
numbers, which round alike far more often than measured ones do) and mirror-symmetric rigs, whose ties make
``plan_floats`` take numpy's trend."""

import math

import numpy as np
import pytest
import rigs
from hypothesis import given
from hypothesis import strategies as st

from procedural_legs.core import gait
from procedural_legs.core import transforms as tf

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


def _lists(a):
    return None if a is None else np.asarray(a).tolist()


def _check(params, kw) -> int:
    want = gait.plan(params, **kw)
    lift, target, duration, phase, cycle, lift_cycle = gait.plan_floats(
        params, _lists(kw["rest_world"]), _lists(kw["feet"]), _lists(kw["airborne"]), _lists(kw["body_origin"]),
        _lists(kw["velocity"]), _lists(kw["angular_velocity"]), kw["dt"], kw["phase"], kw["cycle"],
        _lists(kw["lift_cycle"]), _lists(kw.get("hips")), _lists(kw.get("hip_velocity")))
    assert np.array(lift, dtype=bool).tobytes() == want.lift.tobytes()
    assert np.array(target, dtype=float).tobytes() == want.target.tobytes()
    assert np.array(duration, dtype=float).tobytes() == want.duration.tobytes()
    assert (phase, cycle) == (want.phase, want.cycle) and type(phase) is float and type(cycle) is int
    assert np.array(lift_cycle, dtype=np.int64).tobytes() == want.lift_cycle.tobytes()
    return int(want.lift.sum())


CONFIGS = {"adaptive": rigs.hexapod, "tripod": lambda: rigs.hexapod("TRIPOD"), "wave": lambda: rigs.hexapod("WAVE"),
           "ripple": lambda: rigs.hexapod("RIPPLE"), "quadruped": lambda: rigs.quadruped("ADAPTIVE"),
           "trot": rigs.quadruped, "preview": rigs.preview_hexapod,
           "no_support": lambda: rigs.hexapod(keep_support=False), "merged": lambda: rigs.many_hexapods(2)}


def _case(cfg, rng):
    """A random frame: body pose and motion, feet around their rest points (some exactly on it), legs in the
    air, the gait clock, with or without the over-stretch prediction."""
    n = cfg.legs
    m = tf.compose(tf.rotation_from_vector(rng.normal(size=3) * [0.2, 0.2, 2.0]), rng.normal(size=3))
    scale = rng.choice([1e-5, 0.1, 1.0, 3.0])
    v = rng.normal(size=3) * scale
    w = rng.normal(size=3) * scale * rng.choice([0.0, 1.0])
    rest = tf.apply(m, cfg.rest)
    feet = rest + rng.normal(size=(n, 3)) * rng.choice([0.01, 0.05, 0.15, 0.3]) * [1.0, 1.0, 0.2]
    on_rest = rng.random(n) < 0.2
    feet[on_rest] = rest[on_rest]
    hips = tf.apply(m, cfg.hips)
    kw = dict(rest_world=rest, feet=feet, airborne=rng.random(n) < rng.choice([0.0, 0.2, 0.4]), body_origin=m[:3, 3],
              velocity=v, angular_velocity=w, dt=DT, phase=float(rng.random()), cycle=int(rng.integers(0, 5)),
              lift_cycle=rng.integers(-1, 6, size=n).astype(np.int64))
    if rng.random() < 0.9:
        kw["hips"], kw["hip_velocity"] = hips, v + tf.cross(w, hips - m[:3, 3])
    return kw


@pytest.mark.parametrize("name", list(CONFIGS))
def test_plan_floats_matches_plan_on_random_frames(name):
    cfg = CONFIGS[name]()
    rng = np.random.default_rng(len(name))
    lifts = sum(_check(cfg.gait_params, _case(cfg, rng)) for _ in range(400))
    assert lifts > 100


@pytest.mark.parametrize("name", ["adaptive", "tripod", "quadruped"])
@given(data=st.data())
def test_plan_floats_matches_plan(name, data):
    cfg = CONFIGS[name]()
    _check(cfg.gait_params, _case(cfg, np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))))


def test_plan_floats_takes_numpy_trend_on_ties(monkeypatch):
    """Mirror-symmetric feet under a straight walk: left and right legs tie exactly (or nearly, in numpy's BLAS
    rounding), so the float trend cannot choose between them and numpy's decides."""
    exact = []
    trend_exact = gait._trend_exact
    monkeypatch.setattr(gait, "_trend_exact", lambda *a: exact.append(1) or trend_exact(*a))
    rng = np.random.default_rng(7)
    lifts = 0
    for t in range(1500):
        cfg = CONFIGS[("adaptive", "quadruped", "preview")[t % 3]]()
        n = cfg.legs
        m = tf.compose(None, [0.0, 0.25 * float(rng.integers(0, 3)), 0.3])
        v = np.array([0.0, rng.choice([0.0, 0.1, 0.3]), 0.0])
        rest = tf.apply(m, cfg.rest)
        offsets = np.repeat(np.round(rng.normal(size=(n // 2, 3)) * 8) / 64 * [1, 1, 0], 2, axis=0)
        offsets[1::2, 0] *= -1.0  # legs alternate left, right
        feet = rest + offsets * rng.choice([0.05, 0.12, 0.2, 0.3])
        air = np.zeros(n, bool)
        if rng.random() < 0.4:
            air[rng.integers(0, n)] = True
        lifts += _check(cfg.gait_params, dict(
            rest_world=rest, feet=feet, airborne=air, body_origin=m[:3, 3], velocity=v, angular_velocity=np.zeros(3),
            dt=DT, phase=0.0, cycle=0, lift_cycle=np.full(n, -1, np.int64), hips=tf.apply(m, cfg.hips),
            hip_velocity=np.repeat(v[None], n, axis=0)))
    assert lifts > 300 and len(exact) > 10
