"""Issue 13 item 2: the textbook gaits of four and two legs (WALK, TROT, PACE, GALLOP, BIPED_WALK) lift the legs
in their footfall order and pairs, found from the rest layout (fore/hind, left/right by the rig's forward); the
adaptive rule of a quadruped changes over from walk to trot at a Froude number, so the speed scales with the
square root of the leg."""

import dataclasses
import math

import numpy as np
import pytest
import rigs
from test_gait_pairs import footed_biped
from test_walker_feet import footed_quadruped

from procedural_legs.core import gait, terrain, walker
from procedural_legs.core.walker import LegSpec, WalkerConfig

DT = 1.0 / 30.0
LF, RF, LH, RH = 0, 1, 2, 3  # footed_quadruped's legs: L1, R1, L2, R2 (front to back)


def _walk(config, mats, ground=None, dt=DT):
    """(airborne (F,L), phase (F,)) of a walk along ``mats`` (frames ``dt`` apart)."""
    ground = ground or terrain.flat(0.0)
    state = walker.init_state(config, mats[0], ground)
    air, phase = [], []
    for m0, m1 in zip(mats[:-1], mats[1:], strict=True):
        v, w = walker.velocities(np.array([m0, m1]), dt)
        state = walker.step(config, state, walker.BodyInput(m1, v[1], w[1]), dt, ground)
        air.append(state.airborne.copy())
        phase.append(state.phase)
    return np.array(air), np.array(phase)


def _lifts(air, skip=30):
    """(frame, leg) of every lift after the first ``skip`` frames, in time order (legs by index within a frame)."""
    rising = air[1:] & ~air[:-1]
    frames, legs = np.nonzero(rising[skip:])
    return list(zip((frames + skip + 1).tolist(), legs.tolist(), strict=True))


def _groups(lifts, within=1):
    """Lifts grouped where they come within ``within`` frames of the group's first: [(frame, {legs})]."""
    out = []
    for frame, leg in lifts:
        if out and frame - out[-1][0] <= within and leg not in out[-1][1]:
            out[-1][1].add(leg)
        else:
            out.append((frame, {leg}))
    return out


def _cyclic(sequence, order):
    """Whether ``sequence`` follows ``order`` round and round (from wherever it starts)."""
    start = order.index(sequence[0])
    return all(x == order[(start + k) % len(order)] for k, x in enumerate(sequence))


def test_layout_gives_each_gait_its_textbook_phases():
    rest = footed_quadruped()[0].rest
    offsets = {mode: gait.default_phase_offsets(mode, rest).tolist() for mode in gait.ANIMAL_GAITS}
    assert offsets["WALK"] == [0.25, 0.75, 0.0, 0.5]  # LH, LF, RH, RF a quarter apart
    assert offsets["TROT"] == [0.5, 0.0, 0.0, 0.5]  # diagonal pairs
    assert offsets["PACE"] == [0.0, 0.5, 0.0, 0.5]  # lateral pairs
    assert offsets["GALLOP"] == pytest.approx([0.6, 0.5, 0.0, 0.1])  # rotary: LH, RH, RF, LF
    # the order comes from the layout and the rig's forward, not from the legs' order: a rig facing -X
    turned = rest[[3, 0, 2, 1]] @ np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(gait.default_phase_offsets("WALK", turned, forward=(1.0, 0.0, 0.0)),
                               [0.5, 0.25, 0.0, 0.75])  # RH, LF, LH, RF
    assert gait.default_phase_offsets("BIPED_WALK", footed_biped().rest).tolist() == [0.0, 0.5]
    assert {m: gait.default_duty(m, rest) for m in gait.ANIMAL_GAITS} == {
        "WALK": 0.75, "TROT": 0.5, "PACE": 0.5, "GALLOP": 0.6, "BIPED_WALK": 0.6}


@pytest.mark.parametrize("mode, order, pairs", [
    ("WALK", [LH, LF, RH, RF], []),
    ("TROT", [LF, RF], [{LF, RH}, {RF, LH}]),
    ("PACE", [LF, RF], [{LF, LH}, {RF, RH}]),
])
def test_quadruped_gaits_lift_in_their_footfall_order_and_pairs(mode, order, pairs):
    config, _ = footed_quadruped(gait=mode)
    air, _phase = _walk(config, rigs.straight_path(240, 0.25, DT))
    assert air.sum(axis=1).max() <= 2  # two feet down always
    assert not (air[:, LF] & air[:, RF]).any() and not (air[:, LH] & air[:, RH]).any()
    lifts = _lifts(air)
    counts = np.bincount([leg for _, leg in lifts], minlength=4)
    assert counts.min() >= 5 and counts.max() - counts.min() <= 1  # every leg steps once a cycle
    if pairs:
        groups = _groups(lifts)
        assert all(legs in pairs for _, legs in groups), groups
        assert _cyclic([min(legs) for _, legs in groups], order)  # the pairs take turns
    else:
        assert _cyclic([leg for _, leg in lifts], order), lifts


def test_the_rotary_gallop_lifts_the_hind_pair_then_the_fore_pair_each_in_its_order():
    config, _ = footed_quadruped(gait="GALLOP")
    air, _phase = _walk(config, rigs.straight_path(480, 0.25, DT / 2), dt=DT / 2)
    assert air.sum(axis=1).max() <= 2
    assert (air[:, LH] & air[:, RH]).any() and (air[:, LF] & air[:, RF]).any()  # the pairs swing together
    groups = _groups(_lifts(air, skip=60), within=5)
    assert len(groups) >= 12 and all(legs in ({LH, RH}, {RF, LF}) for _, legs in groups), groups
    assert _cyclic([min(legs) for _, legs in groups], [LH, LF])  # hind pair, fore pair, hind pair, ...
    lifts = _lifts(air, skip=60)
    leads = [[leg for frame, leg in lifts if first <= frame <= first + 5][0] for first, _ in groups]
    assert sum(lead in (LH, RF) for lead in leads) >= 0.75 * len(leads), leads  # LH before RH, RF before LF


def test_biped_walk_alternates_the_feet():
    biped = footed_biped()
    config = dataclasses.replace(biped, gait="BIPED_WALK", phase_offsets=gait.default_phase_offsets(
        "BIPED_WALK", biped.rest), duty_factor=gait.default_duty("BIPED_WALK", biped.rest))
    air, _phase = _walk(config, rigs.straight_path(240, 0.2, DT))
    assert air.sum(axis=1).max() <= 1
    lifts = _lifts(air)
    assert len(lifts) >= 10
    assert _cyclic([leg for _, leg in lifts], [0, 1])


# -- the walk-to-trot change-over ------------------------------------------------------------------------

def animal(hip_height):
    """A quadruped with digitigrade feet, every length proportional to ``hip_height`` (m): 0.25 a cat, 1.5 a
    horse; body length 1.6 x, step duration as for animals of that size (0.2 s x sqrt(h / 0.25))."""
    s = hip_height
    legs = []
    for y, side in ((0.8 * s, "F"), (-0.8 * s, "H")):
        for x, lr in ((-0.25 * s, "L"), (0.25 * s, "R")):
            ankle = [x, y, -0.88 * s]
            foot = ([ankle, [x, y + 0.12 * s, -s]], [[x, y + 0.12 * s, -s]])
            legs.append(LegSpec(joints=[[x, y, 0.0], [x, y + 0.1 * s, -0.45 * s], ankle], reach=0.6 * s,
                                step_height=0.1 * s, step_duration=0.2 * math.sqrt(s / 0.25), foot=foot,
                                name=lr + side))
    return WalkerConfig.from_legs(legs)


def test_change_over_speed_scales_with_the_square_root_of_the_leg():
    cat, horse = animal(0.25), animal(1.5)
    v_cat, v_horse = cat.gait_params.changeover_speed, horse.gait_params.changeover_speed
    # These legs (reach 0.6 hip height, steps of 0.2 s sqrt(h / 0.25)) walk at most 1.8 reach (1 - 0.75) /
    # (0.75 step) fast, under their Froude speed: they change over there, before the walk over-stretches them.
    froude = math.sqrt(0.5 * 9.81 * 0.88 * 0.25)  # Fr = v^2 / (g h) = 0.5, h hip to ankle
    walk_top = 1.8 * 0.6 * 0.25 * 0.25 / (0.75 * 0.2)
    assert v_cat == pytest.approx(min(froude, walk_top)) and walk_top < froude
    assert v_horse / v_cat == pytest.approx(math.sqrt(1.5 / 0.25))  # both speeds grow so
    assert cat.gait_params.changeback_speed == pytest.approx(gait.TROT_WALK_SHARE * v_cat)
    # Legs that reach far enough walk up to the Froude speed.
    long = dataclasses.replace(cat.gait_params, reach=5.0 * cat.gait_params.reach)
    assert gait.with_changeover(long, cat.rest, cat.hips, cat.forward).changeover_speed == pytest.approx(froude)
    # insects, robots and non-adaptive gaits: no change-over
    assert rigs.quadruped("ADAPTIVE").gait_params.changeover_speed == math.inf
    assert footed_quadruped(gait="WALK")[0].gait_params.changeover_speed == math.inf


@pytest.mark.parametrize("hip_height", [0.25, 1.5])
def test_each_animal_walks_below_its_change_over_speed_and_trots_above(hip_height):
    config = animal(hip_height)
    v = config.gait_params.changeover_speed
    ground = terrain.flat(-hip_height)
    for factor, trots in ((0.8, False), (1.15, True)):
        mats = rigs.straight_path(300, factor * v, DT / 2, z=0.0)
        air, phase = _walk(config, mats, ground, DT / 2)
        assert air.sum(axis=1).max() <= 2
        assert not (air[:, 0] & air[:, 1]).any() and not (air[:, 2] & air[:, 3]).any()
        assert (np.ptp(phase) > 0.5) == trots  # the trot's clock runs; the adaptive rule has none
        if trots:
            groups = _groups(_lifts(air))
            diagonal = [legs for _, legs in groups if legs in ({0, 3}, {1, 2})]
            assert len(diagonal) >= 0.8 * len(groups) and len(groups) >= 6, groups


def test_the_change_over_has_hysteresis():
    """Speeding up past the change-over speed the animal trots; slowing to between the trot-to-walk speed and it,
    it trots on (no flicker about the change-over speed); below the trot-to-walk speed it walks again."""
    config = animal(0.25)
    up, down = config.gait_params.changeover_speed, config.gait_params.changeback_speed
    dt = DT / 2
    ground = terrain.flat(-0.25)
    speeds = np.concatenate([np.full(150, 0.7 * up), np.full(150, 1.15 * up), np.full(150, 0.5 * (up + down)),
                             np.full(150, 0.9 * down)])
    y = np.concatenate([[0.0], np.cumsum(speeds[1:] * dt)])
    mats = np.array([rigs.body(0.0, yy, 0.0, 0.0) for yy in y])
    state = walker.init_state(config, mats[0], ground)
    fast = []
    for m0, m1 in zip(mats[:-1], mats[1:], strict=True):
        v, w = walker.velocities(np.array([m0, m1]), dt)
        state = walker.step(config, state, walker.BodyInput(m1, v[1], w[1]), dt, ground)
        fast.append(state.fast)
    fast = np.array([False, *fast])
    assert not fast[:150].any()  # walking below the change-over
    assert fast[160:300].all()  # trotting above it
    assert fast[300:450].all()  # and on, a little slower (no change back at the change-over speed itself)
    assert not fast[460:].any()  # walking again below the trot-to-walk speed
