"""WalkerConfig.max_reach: a rig whose own IK reaches less far than its chain (Controls output) caps how far each
chain's end gets from its hip. The planted feet's hard radius and the footholds' search radius stay within it, the
walk's chains never end beyond it on any frame (planted, rolling onto the toes, swinging), and without it the same
walk goes beyond; step(solve=False) + solve_joints gives step's joints with it too."""

import dataclasses

import numpy as np
import pytest
import rigs
from test_walker_feet import DT, footed_quadruped

from procedural_legs.core import terrain, walker

GROUND = terrain.noise(0.05, 1.2, seed=3)


def _walk(config, mats, ground, solve=True):
    v, w = walker.velocities(mats, DT)
    state = walker.init_state(config, mats[0], ground)
    states = [state]
    for i in range(1, len(mats)):
        state = walker.step(config, state, walker.BodyInput(mats[i], v[i], w[i]), DT, ground, solve=solve)
        states.append(state)
    return states


def _reaches(config, states):
    """(F, L) distance of each chain's end from its hip."""
    ends = np.array([s.joints[np.arange(config.legs), config.joint_counts - 1] for s in states])
    hips = np.array([s.joints[:, 0] for s in states])
    return np.linalg.norm(ends - hips, axis=2)


def _capped(config, share):
    """``config`` with max_reach ``share`` of the way from its rest distance to its chain's length."""
    cap = config.rest_distance + share * (config.total_length - config.rest_distance)
    return dataclasses.replace(config, max_reach=cap), cap


@pytest.mark.parametrize("kind", ["feet", "hexapod"])
def test_no_chain_ends_beyond_max_reach(kind):
    if kind == "feet":
        config, _ = footed_quadruped()
        mats = rigs.terrain_following(rigs.straight_path(150, 0.45, DT), GROUND.height_at)
    else:
        config = rigs.hexapod()
        mats = rigs.terrain_following(rigs.straight_path(150, 0.5, DT), GROUND.height_at)
    free = _reaches(config, _walk(config, mats, GROUND))
    capped, cap = _capped(config, 0.5)
    np.testing.assert_array_equal(capped.max_reach, cap)
    assert np.all(capped.gait_params.stretch_hard <= cap) and np.all(capped.gait_params.stretch_soft <= cap)
    feet = capped.ankle_height
    assert np.all(capped.search_radius <= capped.gait_params.stretch_hard + feet + 1e-12)
    states = _walk(capped, mats, GROUND)
    reached = _reaches(capped, states)
    print(kind, "chain's end from its hip: free walk", (free / config.total_length).max(axis=0).round(3),
          "capped", (reached / config.total_length).max(axis=0).round(3), "cap", (cap / config.total_length).round(3))
    assert (free > cap + 1e-3).any()  # the walk without the cap goes beyond it
    assert np.all(reached <= cap + capped.ik_tolerance)
    assert min(int(s.steps.min()) for s in states[-1:]) >= 3  # it walks on
    planted = np.array([s.planted for s in states])
    solved = np.array([s.ik_status == 0 for s in states])
    assert solved[planted].mean() > 0.95  # the planted chains reach their feet: the body comes down instead
    assert walker.WalkerConfig.max_reach is None  # (off by default: the pinned reference walks)


def test_solve_later_with_max_reach_gives_steps_and_init_states_joints():
    config, _ = _capped(rigs.hexapod(), 0.3)
    mats = rigs.terrain_following(rigs.straight_path(60, 0.5, DT), GROUND.height_at)
    solved = _walk(config, mats, GROUND)
    unsolved = _walk(config, mats, GROUND, solve=False)
    assert np.all(_reaches(config, solved) <= config.max_reach + config.ik_tolerance)
    joints = walker.solve_joints([config] * len(unsolved), unsolved)  # the first: init_state's, solved there
    for a, (j, _) in zip(solved, joints, strict=True):
        np.testing.assert_allclose(j, a.joints, rtol=0, atol=1e-9)


@pytest.mark.parametrize("bad", [0.0, -1.0, np.nan])
def test_max_reach_must_be_positive(bad):
    config = rigs.hexapod()
    with pytest.raises(ValueError, match="max_reach"):
        dataclasses.replace(config, max_reach=np.full(config.legs, bad))
