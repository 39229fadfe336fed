"""walker's two drivers walk alike: the single-rig driver (``step`` for rigs of up to ``_SMALL_LEGS`` legs, its
bookkeeping on Python lists) and the batch driver (``_step_batch``, the legs stacked in numpy arrays) give
bit-identical states for whole walks, and the single-rig lift prefilter (``_plan_small``) never skips a frame on
which the planner would lift a leg."""

import contextlib
import types

import numpy as np
import pytest
import rigs
from hypothesis import given
from hypothesis import strategies as st

from procedural_legs.core import gait, terrain, walker
from procedural_legs.core import transforms as tf

DT = 1 / 30
finite = st.floats(-3.0, 3.0, allow_nan=False, allow_infinity=False)
vec = st.tuples(finite, finite, finite)


def _body_matrix(rotvec, origin):
    return tf.compose(tf.rotation_from_vector(np.array(rotvec)), np.array(origin))


@given(rotvec=vec, origin=vec, points=st.lists(vec, min_size=1, max_size=8))
def test_apply_list_matches_apply_rows(rotvec, origin, points):
    m = _body_matrix(rotvec, origin)
    p = np.array(points)
    want = walker._apply_rows(np.repeat(m[None], len(p), axis=0), p)
    assert np.array(walker._apply_list(m.tolist(), p.tolist())).tobytes() == want.tobytes()


def _check_plan_small(cfg, m, v, w, feet, air, phase, cycle, lift_cycle) -> bool:
    n = cfg.legs
    b = walker._single_batch(cfg)
    rest_w = walker._apply_rows(np.repeat(m[None], n, axis=0), b.rest)
    feet = rest_w + feet
    hips = walker._apply_rows(np.repeat(m[None], n, axis=0), b.hips)
    origin = m[:3, 3]
    hip_vel = v + tf.cross(w, hips - origin)
    state = types.SimpleNamespace(phase=phase, cycle=cycle)
    want = walker._plan_batch(b, [state], rest_w, feet, air, np.repeat(origin[None], n, 0), np.repeat(v[None], n, 0),
                              np.repeat(w[None], n, 0), v[None], DT, lift_cycle, hips, hip_vel)
    got = walker._plan_small(walker._small_rig(cfg), rest_w.tolist(), feet.tolist(), air.tolist(), origin.tolist(),
                             v.tolist(), w.tolist(), DT, phase, cycle, lift_cycle.tolist(), hips.tolist(),
                             hip_vel.tolist())
    assert got[0] == bool(want[0][0])
    assert got[1] == want[1][0] and got[2] == want[2][0]
    if not got[0]:  # the prefilter never skips a frame in which gait.plan lifts a leg
        pl = gait.plan(cfg.gait_params, rest_world=rest_w, feet=feet, airborne=air, body_origin=origin, velocity=v,
                       angular_velocity=w, dt=DT, phase=phase, cycle=cycle, lift_cycle=lift_cycle, hips=hips,
                       hip_velocity=hip_vel)
        assert not pl.lift.any()
    return got[0]


@pytest.mark.parametrize("gait_name", ["ADAPTIVE", "TRIPOD", "WAVE"])
@given(data=st.data())
def test_plan_small_matches_plan_batch(gait_name, data):
    cfg = rigs.hexapod(gait_name)
    n = cfg.legs
    m = _body_matrix(data.draw(st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-3.2, 3.2))),
                     data.draw(vec))
    v = np.array(data.draw(st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-0.2, 0.2))))
    w = np.array(data.draw(st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-2, 2))))
    if data.draw(st.booleans()):
        v, w = v * 1e-4, w * 1e-4  # standing
    feet = np.array(data.draw(st.lists(st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-0.1, 0.1)),
                                       min_size=n, max_size=n)))
    air = np.array(data.draw(st.lists(st.booleans(), min_size=n, max_size=n)))
    lift_cycle = np.array(data.draw(st.lists(st.integers(-1, 6), min_size=n, max_size=n)), np.int64)
    _check_plan_small(cfg, m, v, w, feet, air, data.draw(st.floats(0.0, 0.999)), data.draw(st.integers(0, 5)),
                      lift_cycle)


def test_plan_small_matches_plan_batch_on_measured_numbers():
    """Seeded random frames (hypothesis favours simple numbers), with feet far enough out to be due or critical."""
    rng = np.random.default_rng(3)
    cfgs = [rigs.hexapod(), rigs.hexapod("TRIPOD"), rigs.hexapod("WAVE"), rigs.quadruped("ADAPTIVE"),
            rigs.preview_hexapod(), rigs.hinged_hexapod()]
    maybe = 0
    for t in range(3000):
        cfg = cfgs[t % len(cfgs)]
        n = cfg.legs
        m = _body_matrix(rng.normal(size=3) * [0.1, 0.1, 2.0], rng.normal(size=3))
        v = rng.normal(size=3) * rng.choice([1e-5, 0.2, 1.0, 3.0])
        w = rng.normal(size=3) * rng.choice([0.0, 0.3, 2.0])
        feet = rng.normal(size=(n, 3)) * rng.choice([0.01, 0.05, 0.2, 0.5]) * [1.0, 1.0, 0.3]
        air = rng.random(n) < rng.choice([0.0, 0.2, 0.5])
        maybe += _check_plan_small(cfg, m, v, w, feet, air, float(rng.random()), int(rng.integers(0, 4)),
                                   rng.integers(-1, 5, size=n).astype(np.int64))
    assert 500 < maybe < 2500


GROUNDS = {"noise": terrain.noise(0.06, 1.5, seed=2), "steps": terrain.steps(0.08, 0.45, (0, 1), start=0.6),
           "walls": terrain.union(terrain.flat(), terrain.box((0.3, 1.0, 0.1), (0.6, 0.3, 0.2)),
                                  terrain.box((-0.4, 1.6, 0.25), (0.4, 0.2, 0.5)),
                                  terrain.box((0.5, 2.4, 0.04), (0.8, 0.8, 0.08)))}


@contextlib.contextmanager
def _numpy_path():
    """Every rig through the batch driver ``_step_batch``."""
    saved = walker._SMALL_LEGS
    walker._SMALL_LEGS = 0
    try:
        yield
    finally:
        walker._SMALL_LEGS = saved


PATHS = {
    "straight": lambda g: rigs.terrain_following(rigs.straight_path(240, 0.35, DT), g.height_at),
    "circle": lambda g: rigs.terrain_following(rigs.circle_path(240, 0.3, 1.0, DT), g.height_at),
    "stop_and_go": lambda g: rigs.terrain_following(rigs.stop_and_go([(100, 0.4), (60, 0.0), (80, -0.2)], DT),
                                                    g.height_at),
    "turn": lambda g: rigs.turn_path(240, 0.8, DT),
}
CONFIGS = {"hexapod": rigs.hexapod, "tripod": lambda: rigs.hexapod("TRIPOD"), "hinged": rigs.hinged_hexapod,
           "quadruped": lambda: rigs.quadruped("ADAPTIVE"), "preview": rigs.preview_hexapod}


@pytest.mark.parametrize("cfg_name", list(CONFIGS))
@pytest.mark.parametrize("ground_name", list(GROUNDS))
@pytest.mark.parametrize("path", list(PATHS))
def test_small_path_walks_exactly_like_the_numpy_path(cfg_name, ground_name, path):
    cfg = CONFIGS[cfg_name]()
    g = GROUNDS[ground_name]
    mats = PATHS[path](g)
    vel, ang = walker.velocities(mats, DT)
    a = b = walker.init_state(cfg, mats[0], g)
    lifts = 0
    for i in range(1, len(mats)):
        x = walker.BodyInput(mats[i], vel[i], ang[i])
        solve = i % 4 == 0
        a = walker.step(cfg, a, x, DT, g, solve=solve)
        with _numpy_path():
            new = walker.step(cfg, b, x, DT, g, solve=solve)
        lifts += int((new.steps - b.steps).sum())
        b = new
        assert a.equals(b), i
        assert not any(arr.flags.writeable for arr in a._arrays())
    assert lifts >= 10


def test_step_many_small_rigs_match_the_numpy_path():
    cfgs = rigs.mixed_rigs()
    grounds = [GROUNDS[("noise", "steps", "walls")[r % 3]] for r in range(len(cfgs))]
    frames = 120
    paths = rigs.mixed_paths(frames, grounds, DT)
    vel = [walker.velocities(p, DT) for p in paths]
    fast = numpy = [walker.init_state(c, p[0], g) for c, p, g in zip(cfgs, paths, grounds, strict=True)]
    batch = walker.WalkerBatch(cfgs)
    lifts = 0
    for i in range(1, frames):
        inputs = [walker.BodyInput(p[i], v[i], w[i]) for p, (v, w) in zip(paths, vel, strict=True)]
        fast = walker.step_many(batch, fast, inputs, DT, grounds, solve=i % 3 == 0)
        with _numpy_path():
            new = walker.step_many(batch, numpy, inputs, DT, grounds, solve=i % 3 == 0)
        lifts += sum(int((s.steps - p.steps).sum()) for s, p in zip(new, numpy, strict=True))
        numpy = new
        for a, b in zip(fast, numpy, strict=True):
            assert a.equals(b), i
    assert lifts > 100
