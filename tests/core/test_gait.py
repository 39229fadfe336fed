"""Step planner: trend rule, neighbours, max airborne, support, settle, phase gaits."""

import dataclasses

import numpy as np
import pytest
import rigs

from procedural_legs.core import gait, terrain, walker
from procedural_legs.core import transforms as tf

L1, R1, L2, R2, L3, R3 = range(6)


def _setup(mode="ADAPTIVE", **params):
    cfg = rigs.hexapod(mode)
    p = dataclasses.replace(cfg.gait_params, **params)
    m = rigs.body()
    rest = tf.apply(m, cfg.rest)
    return cfg, p, m, rest


def _plan(p, rest, feet, air=None, v=(0, 0.3, 0), w=(0, 0, 0), origin=(0, 0, rigs.BODY_HEIGHT), dt=1 / 30,
          phase=0.0, cycle=0, lift_cycle=None):
    n = len(rest)
    return gait.plan(p, rest_world=rest, feet=feet, airborne=np.zeros(n, bool) if air is None else air,
                     body_origin=np.array(origin, float), velocity=np.array(v, float),
                     angular_velocity=np.array(w, float), dt=dt, phase=phase, cycle=cycle,
                     lift_cycle=gait.initial_lift_cycle(p) if lift_cycle is None else lift_cycle)


def _displaced(rest, reach, amounts, direction=(0, 1, 0)):
    """Feet behind their rest points along ``direction`` by ``amounts`` reaches."""
    return rest - np.outer(amounts, direction) * reach[:, None]


def test_trend_rule_lifts_the_leg_displaced_furthest_along_the_trend():
    cfg, p, m, rest = _setup()
    amounts = np.array([0.15, 0.15, 0.15, 0.5, 0.15, 0.15])  # trend 1.25 > 1
    pl = _plan(p, rest, _displaced(rest, cfg.reach, amounts))
    assert pl.lift.tolist() == [False, False, False, True, False, False]
    u = np.array([0, 0.3, 0])
    expected = rest[R2] + u * cfg.step_duration[R2] + np.array([0, 1, 0]) * cfg.reach[R2]
    np.testing.assert_allclose(pl.target[R2], expected)
    assert pl.trend == pytest.approx(1.25)


def test_no_step_below_the_trend_threshold():
    cfg, p, m, rest = _setup()
    pl = _plan(p, rest, _displaced(rest, cfg.reach, np.full(6, 0.16)))  # trend 0.96
    assert not pl.lift.any()


def test_legs_ahead_of_the_motion_are_not_candidates():
    cfg, p, m, rest = _setup()
    # the trend points sideways (+x, e.g. left over from a side-step); R2 is the most displaced along
    # it but is ahead of the body's current motion (+y), so another leg steps
    d = np.tile([0.3, 0.0, 0.0], (6, 1))
    d[R2] = [0.6, -0.3, 0.0]
    feet = rest - d * cfg.reach[:, None]
    pl = _plan(p, rest, feet)
    assert pl.lift.any() and not pl.lift[R2]
    p_no_rule = dataclasses.replace(p)
    along = np.linalg.norm(d, axis=1) * (tf.normalize(d) @ tf.normalize(d.sum(0)))
    assert np.argmax(along) == R2 and p_no_rule is not p


def test_neighbours_in_the_air_block_a_leg():
    cfg, p, m, rest = _setup()
    amounts = np.array([0.3, 0.0, 0.1, 0.5, 0.25, 0.1])
    air = np.zeros(6, bool)
    air[R1] = True  # a neighbour of R2 and of L1
    pl = _plan(p, rest, _displaced(rest, cfg.reach, amounts), air=air)
    assert not pl.lift[R2] and not pl.lift[L1]
    assert pl.lift[L3]
    lifted_or_air = pl.lift | air
    for i in np.flatnonzero(pl.lift):
        nb = cfg.neighbours[i]
        assert not lifted_or_air[nb[nb >= 0]].any()


def test_max_airborne_is_respected():
    cfg, p, m, rest = _setup(max_airborne=2, neighbours=np.full((6, 3), -1), keep_support=False)
    amounts = np.full(6, 0.9)
    air = np.zeros(6, bool)
    air[[L1, R3]] = True
    assert not _plan(p, rest, _displaced(rest, cfg.reach, amounts), air=air).lift.any()
    air[R3] = False
    pl = _plan(p, rest, _displaced(rest, cfg.reach, amounts), air=air)
    assert pl.lift.sum() == 1


def test_support_polygon_keeps_the_centre_inside():
    cfg, p, m, rest = _setup(max_airborne=5, neighbours=np.full((6, 3), -1))
    amounts = np.array([0.0, 0.0, 0.6, 0.5, 0.5, 0.5])
    air = np.zeros(6, bool)
    air[[L1, R1]] = True
    feet = _displaced(rest, cfg.reach, amounts)
    origin = (0.0, -0.1, rigs.BODY_HEIGHT)
    centre = np.array(origin[:2])
    assert gait.centre_inside(feet[[L2, R2, L3, R3], :2], centre)
    assert not gait.centre_inside(feet[[R2, L3, R3], :2], centre)
    pl = _plan(p, rest, feet, air=air, origin=origin)
    assert not pl.lift[L2]  # would leave the centre outside {R2, L3, R3}
    p2 = dataclasses.replace(p, keep_support=False)
    assert _plan(p2, rest, feet, air=air, origin=origin).lift[L2]


def test_a_leg_beyond_its_reach_steps_regardless_of_trend():
    cfg, p, m, rest = _setup(trend_threshold=100.0)
    amounts = np.array([0.0, 0.0, 1.2, 0.0, 0.0, 0.0])
    pl = _plan(p, rest, _displaced(rest, cfg.reach, amounts))
    assert pl.lift.tolist() == [False, False, True, False, False, False]


def test_turning_in_place_steps_legs_tangentially():
    cfg, p, m, rest = _setup()
    w = np.array([0.0, 0.0, 1.0])
    theta = 0.06  # the body turned this much since the feet were planted
    feet = tf.apply(tf.compose(tf.yaw_matrix(-theta)), rest - m[:3, 3]) + m[:3, 3]
    pl = _plan(p, rest, feet, v=(0, 0, 0), w=w)
    assert abs(np.sum(rest - feet, axis=0)[:2]).max() < 1e-12  # the plain trend cancels...
    assert pl.lift.any()  # ...the angular trend does not
    k = np.flatnonzero(pl.lift)[0]
    r = tf.horizontal(rest[k] - m[:3, 3])
    step = tf.horizontal(pl.target[k] - rest[k])
    assert np.cross(r, step)[2] > 0  # aimed along the turn


def test_standing_settles_to_rest_and_phase_freezes():
    cfg, p, m, rest = _setup("TRIPOD")
    amounts = np.array([0.3, 0.05, 0.0, 0.0, 0.0, 0.0])
    pl = _plan(p, rest, _displaced(rest, cfg.reach, amounts), v=(0, 0, 0), phase=0.3, cycle=7)
    assert pl.standing and pl.lift.tolist() == [True] + [False] * 5
    assert (pl.target[L1] == rest[L1]).all()
    assert pl.phase == 0.3 and pl.cycle == 7
    pl = _plan(p, rest, rest, v=(0, 0, 0), phase=0.3, cycle=7)
    assert not pl.lift.any()


def test_default_layout_tables():
    cfg = rigs.hexapod("TRIPOD")
    np.testing.assert_array_equal(cfg.phase_offsets, [0, 0.5, 0.5, 0, 0, 0.5])
    assert cfg.duty_factor == 0.5
    nb = cfg.neighbours
    assert set(nb[R2]) == {R1, R3, L2}
    assert set(nb[L1]) == {-1, L2, R1}
    wave = rigs.hexapod("WAVE")
    # one leg at a time, left back to front then right back to front
    order = np.argsort(wave.phase_offsets)
    assert order.tolist() == [L3, L2, L1, R3, R2, R1]
    assert wave.duty_factor == pytest.approx(5 / 6)
    ripple = rigs.hexapod("RIPPLE")
    assert ripple.duty_factor == pytest.approx(2 / 3)
    with pytest.raises(ValueError):
        rigs.hexapod("CANTER")  # not a gait here (GALLOP is)


def test_phase_gait_lifts_on_schedule():
    cfg, p, m, rest = _setup("TRIPOD")
    lc = gait.initial_lift_cycle(p)
    # group B (offset 0.5) lifts when the phase enters [0.5, 0.5 + window/2)
    before = _plan(p, rest, rest, phase=0.40, lift_cycle=lc, dt=1e-4)
    assert not before.lift[[R1, L2, R3]].any()
    pl = _plan(p, rest, rest, phase=0.499, lift_cycle=lc, dt=1 / 30)
    assert pl.lift.tolist() == [False, True, True, False, False, True]
    # ...and only once per cycle
    again = _plan(p, rest, rest, phase=pl.phase, lift_cycle=pl.lift_cycle, dt=1e-4)
    assert not again.lift[[R1, L2, R3]].any()


@pytest.mark.parametrize("mode", ["TRIPOD", "RIPPLE", "WAVE", "CUSTOM"])
def test_phase_gaits_duty_factor_and_neighbours(mode):
    options = {}
    if mode == "CUSTOM":
        options = {"phase_offsets": [0.0, 0.25, 0.5, 0.75, 0.0, 0.25], "duty_factor": 0.7,
                   "neighbours": np.full((6, 3), -1)}
    cfg = rigs.hexapod(mode, **options)
    dt = 1 / 60
    states = walker.simulate(cfg, rigs.straight_path(900, 0.25, dt), dt, terrain.flat())
    air = np.array([s.airborne for s in states[300:]])
    frac = air.mean(axis=0)
    window = 1 - cfg.duty_factor
    assert (frac <= window + 0.02).all(), frac
    assert (frac >= 0.4 * window).all(), frac
    # no two neighbours in the air together; never more than max_airborne
    for row in air:
        assert row.sum() <= cfg.gait_params.max_airborne
        for i in np.flatnonzero(row):
            nb = cfg.neighbours[i]
            assert not row[nb[nb >= 0]].any()
    # every leg lifts once per cycle
    steps = states[-1].steps - states[300].steps
    cycles = states[-1].cycle + states[-1].phase - states[300].cycle - states[300].phase
    assert np.all(np.abs(steps - cycles) <= 1.0), (steps, cycles)


def test_stride_scales_with_speed_then_cadence():
    cfg = rigs.hexapod("TRIPOD")
    p = cfg.gait_params
    dt = 1 / 30
    rates = []
    for speed in (0.05, 0.1, 0.2, 1.0):
        m = rigs.body()
        rest = tf.apply(m, cfg.rest)
        pl = _plan(p, rest, rest, v=(0, speed, 0), phase=0.1, dt=dt, lift_cycle=np.full(6, 10 ** 6))
        rates.append((pl.phase - 0.1) / dt)  # cycles per second
    stride = [s / r for s, r in zip((0.05, 0.1, 0.2, 1.0), rates, strict=True)]
    assert stride[0] < stride[1] < stride[2] <= p.stride_max + 1e-12
    assert stride[3] == pytest.approx(p.stride_max)
    assert rates[3] > rates[2]


def _stretch(cfg, p, rest, m, leg, t_soft, behind=0.3, v=0.3):
    """A foot for ``leg`` ``behind`` reaches behind its rest point and dropped so that, with the hip moving
    at ``v`` along +y, it passes the soft stretch radius in ``t_soft`` seconds."""
    hip = tf.apply(m, cfg.hips)[leg]
    foot = rest[leg] - np.array([0.0, behind * cfg.reach[leg], 0.0])
    r = p.stretch_soft[leg]
    # |hip + u t - foot| = r at t = t_soft: solve for the drop dz (foot lower)
    a_xy = (hip - foot)[:2] + np.array([0.0, v * t_soft])
    dz = np.sqrt(r * r - a_xy @ a_xy) - (hip[2] - foot[2])
    foot[2] -= dz
    return foot


def _plan_hips(cfg, p, rest, feet, m, air=None, v=(0, 0.3, 0), landed=None, **kw):
    hips = tf.apply(m, cfg.hips)
    return _plan(p, rest, feet, air=air, v=v, **kw), gait.plan(
        p, rest_world=rest, feet=feet, airborne=np.zeros(6, bool) if air is None else air,
        body_origin=np.array([0, 0, rigs.BODY_HEIGHT], float), velocity=np.array(v, float),
        angular_velocity=np.zeros(3), dt=1 / 30, phase=0.0, cycle=0, lift_cycle=gait.initial_lift_cycle(p),
        hips=hips, hip_velocity=np.broadcast_to(np.array(v, float), hips.shape), landed=landed, **kw)


def test_a_leg_about_to_overstretch_lifts_before_the_trend_leg():
    cfg, p, m, rest = _setup()
    amounts = np.array([0.15, 0.15, 0.15, 0.5, 0.15, 0.15])  # trend 1.25: R2 is the trend's leg
    feet = _displaced(rest, cfg.reach, amounts)
    feet[L3] = _stretch(cfg, p, rest, m, L3, t_soft=0.1)  # L3 will be over-stretched in 0.1 s
    hips = tf.apply(m, cfg.hips)
    t_hard = gait.time_to_leave((hips - feet)[[L3]], np.array([[0, 0.3, 0]]), p.stretch_hard[[L3]])[0]
    assert t_hard > 1 / 30  # due, not critical
    plain, predicted = _plan_hips(cfg, p, rest, feet, m)
    assert not plain.lift[L3] and plain.lift[R2]
    assert predicted.lift[L3]  # the predicted over-stretch goes first
    # a leg that will only over-stretch in more than its step duration does not
    feet[L3] = _stretch(cfg, p, rest, m, L3, t_soft=0.6)
    assert not _plan_hips(cfg, p, rest, feet, m)[1].lift[L3]


def test_a_foot_that_lands_this_frame_is_not_due_and_critical_only_past_its_whole_chain():
    """A foot landing this frame (``landed``) starts its stance: predicted past its soft radius it waits (a trotting
    dog's feet, due on landing, stepped again out of turn); past its hard radius but within its chain it stays (the
    body comes down for it); past its whole chain it steps again at once."""
    cfg, p, m, rest = _setup()
    assert p.chain_length is None  # an insect: off, a landed foot is judged as any planted one
    landed = np.zeros(6, bool)
    landed[L3] = True
    feet = _displaced(rest, cfg.reach, np.zeros(6))
    feet[L3] = _stretch(cfg, p, rest, m, L3, t_soft=0.1)
    assert _plan_hips(cfg, p, rest, feet, m, landed=landed)[1].lift[L3]
    p = dataclasses.replace(p, chain_length=cfg.total_length)  # as the walker sets it for a rig with feet
    assert _plan_hips(cfg, p, rest, feet, m)[1].lift[L3]
    assert not _plan_hips(cfg, p, rest, feet, m, landed=landed)[1].lift.any()
    hip = tf.apply(m, cfg.hips)[L3]
    ahead = tf.normalize(np.array([0.0, 0.6, -1.0]))  # ahead of its rest point: no trend, only the stretch lifts it
    hard, whole = p.stretch_hard[L3], cfg.total_length[L3]
    assert hard < whole
    for d, lifts in ((0.5 * (hard + whole), False), (1.01 * whole, True)):
        feet[L3] = hip + d * ahead
        assert _plan_hips(cfg, p, rest, feet, m)[1].lift[L3]  # critical, planted
        assert _plan_hips(cfg, p, rest, feet, m, landed=landed)[1].lift[L3] == lifts


def test_neighbours_of_a_waiting_overstretching_leg_stay_down():
    cfg, p, m, rest = _setup()
    amounts = np.array([0.0, 0.0, 0.0, 0.0, 0.3, 0.6])  # trend 0.9 + ...
    feet = _displaced(rest, cfg.reach, amounts)
    feet[L3] = _stretch(cfg, p, rest, m, L3, t_soft=0.1)
    air = np.zeros(6, bool)
    air[L2] = True  # L3 waits for its front neighbour; R3 (its other neighbour) would block it longer
    p = dataclasses.replace(p, trend_threshold=0.5)
    plain, predicted = _plan_hips(cfg, p, rest, feet, m, air=air)
    assert plain.lift[R3]
    assert not predicted.lift[R3] and not predicted.lift[L3]


def test_critical_legs_override_neighbours_and_max_airborne_but_never_lift_all():
    cfg, p, m, rest = _setup()
    hips = tf.apply(m, cfg.hips)
    feet = rest - np.array([0.0, 0.8, 0.0])  # the body jumped 0.8 m: every foot beyond its chain
    assert (np.linalg.norm(hips - feet, axis=1) > p.stretch_hard).all()
    air = np.zeros(6, bool)
    air[[L1, R2, L3]] = True  # max_airborne (3) legs in the air, neighbours of all the others
    plain, predicted = _plan_hips(cfg, p, rest, feet, m, air=air)
    assert not plain.lift.any()
    assert predicted.lift.sum() == 2 and (predicted.lift | air).sum() == cfg.legs - 1


def test_trend_sums_horizontal_displacements_in_reaches():
    rest = np.array([[0.0, 1.0, 0.0], [1.0, 1.0, 0.0], [2.0, 1.0, 0.5]])
    feet = rest - np.array([[0.0, 0.2, 0.3], [0.0, 0.1, -0.3], [0.1, 0.0, 0.0]])
    reach = np.array([0.2, 0.1, 0.1])
    np.testing.assert_allclose(gait.trend(rest, feet, reach), [1.0, 2.0, 0.0])  # height differences ignored
