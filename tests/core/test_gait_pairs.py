"""Issue 13 item 2's rules for animals (rigs whose legs have feet) of four or fewer legs: never both legs of a
left/right pair in the air, and at least half the feet down (two of four, one of two), even for a step the
over-stretch prediction calls critical; insects, robots and larger rigs keep today's rules."""

import numpy as np
import pytest
import rigs
from test_walker_feet import footed_quadruped

from procedural_legs.core import gait, terrain, walker
from procedural_legs.core.walker import LegSpec, WalkerConfig

DT = 1.0 / 30.0


def footed_biped():
    legs = []
    for sx in (-1.0, 1.0):
        ankle = [sx * 0.1, 0.0, 0.06 - rigs.BODY_HEIGHT]
        foot = ([ankle, [sx * 0.1, 0.08, -rigs.BODY_HEIGHT]],
                [[sx * 0.1, -0.03, -rigs.BODY_HEIGHT], [sx * 0.1, 0.08, -rigs.BODY_HEIGHT]])
        legs.append(LegSpec(joints=[[sx * 0.1, 0.0, 0.0], [sx * 0.1, 0.06, -0.12], ankle], reach=0.08,
                            step_height=0.04, step_duration=0.25, foot=foot))
    return WalkerConfig.from_legs(legs)


def _airborne(config, mats):
    ground = terrain.flat(0.0)
    state = walker.init_state(config, mats[0], ground)
    out = []
    for m0, m1 in zip(mats[:-1], mats[1:], strict=True):
        v, w = walker.velocities(np.array([m0, m1]), DT)
        state = walker.step(config, state, walker.BodyInput(m1, v[1], w[1]), DT, ground)
        out.append(state.airborne.copy())
    return np.array(out)


def test_partners_are_the_mutual_nearest_legs_across():
    np.testing.assert_array_equal(gait.default_partners(rigs.quadruped().rest), [1, 0, 3, 2])
    np.testing.assert_array_equal(gait.default_partners(rigs.hexapod().rest), [1, 0, 3, 2, 5, 4])
    one_side = np.array([[-0.2, 0.2, -0.3], [-0.2, -0.2, -0.3]])
    np.testing.assert_array_equal(gait.default_partners(one_side), [-1, -1])
    np.testing.assert_array_equal(footed_quadruped()[0].gait_params.partners, [1, 0, 3, 2])
    assert rigs.quadruped().gait_params.partners is None  # no feet: today's rules


@pytest.mark.parametrize("mode", ["ADAPTIVE", "TRIPOD"])
@pytest.mark.parametrize("speed", [0.3, 1.2])  # 1.2 m/s: faster than the legs, steps get critical
def test_an_animal_on_four_legs_never_lifts_both_legs_of_a_pair_and_keeps_two_feet_down(mode, speed):
    config, _ = footed_quadruped(gait=mode)
    air = _airborne(config, rigs.straight_path(120, speed, DT))
    assert air.any(axis=0).all()  # every leg stepped
    for a, b in ((0, 1), (2, 3)):
        assert not (air[:, a] & air[:, b]).any()
    assert air.sum(axis=1).max() <= 2


@pytest.mark.parametrize("speed", [0.2, 1.0])
def test_a_biped_never_has_both_feet_up(speed):
    air = _airborne(footed_biped(), rigs.straight_path(120, speed, DT))
    assert air.any(axis=0).all()
    assert air.sum(axis=1).max() <= 1
