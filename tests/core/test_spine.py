"""Leg groups hung along a bending spine (core/spine.py): each group's hips ride at its own feet's height."""

import dataclasses
import math

import numpy as np
import pytest
from rigs import BODY_HEIGHT, straight_path

from procedural_legs.core import fabrik, spine, terrain, walker
from procedural_legs.core.walker import LegSpec, WalkerConfig

DT = 1.0 / 24.0
HIND, FORE = -0.35, 0.35  # the groups' hips along +Y (forward)


def _legs():
    """Four 2-bone legs: two hind (hung from the body), two fore (hung from the chest)."""
    legs = []
    for y in (HIND, FORE):
        for sx in (-1.0, 1.0):
            joints = np.array([[0.12 * sx, y, 0.0], [0.14 * sx, y + 0.1, -0.15], [0.14 * sx, y, -BODY_HEIGHT]])
            legs.append(LegSpec(joints=joints, reach=0.08, step_height=0.05, step_duration=0.2))
    return legs


def _spine():
    # three spine bones between the hind hips and the chest, their heads along the back
    joints = [[0.0, y, 0.02] for y in (-0.2, 0.0, 0.2)]
    return spine.Spine.build([0, 0, 1, 1], [[], joints], [1.0, 0.0, 0.0])


def _configs():
    rigid = WalkerConfig.from_legs(_legs(), gait="ADAPTIVE")
    return rigid, dataclasses.replace(rigid, spine=_spine())


def _walk(config, ground, frames=150, speed=0.25):
    mats = straight_path(frames, speed, DT)
    return mats, walker.simulate(config, mats, DT, ground)


def _group_rise(config, state, ground, legs):
    """How far the mean of ``legs``' hips rides above its ride height over the mean ground under their feet."""
    hips = walker.hips_of(config, state, legs)
    under = ground.height_at(state.feet[legs, :2])
    return float(np.mean(hips[:, 2] - under) - BODY_HEIGHT)


def test_flat_ground_bends_nothing_and_walks_as_the_rigid_body():
    rigid, bent = _configs()
    ground = terrain.flat(0.0)
    _, a = _walk(rigid, ground)
    _, b = _walk(bent, ground)
    for x, y in zip(a, b, strict=True):
        assert (y.spine_bend == 0.0).all()
        assert np.array_equal(x.body_matrix, y.body_matrix)
        assert np.array_equal(x.feet, y.feet)
        np.testing.assert_allclose(x.joints, y.joints, atol=1e-12)


def test_transforms_share_the_bend_among_the_joints():
    s = _spine()
    m = np.array(spine.transforms(s, [0.0, 0.3])[1])
    # a rotation by the whole angle about the across axis
    np.testing.assert_allclose(m[:, :3], [[1, 0, 0], [0, math.cos(0.3), -math.sin(0.3)],
                                          [0, math.sin(0.3), math.cos(0.3)]], atol=1e-12)
    # a point past the last joint turns about each joint in turn
    p = spine.bent_points(s, [0.0, 0.3], np.array([[[0.0, -0.2, 0.02]], [[0.0, -0.2, 0.02]],
                                                    [[0.0, -0.2, 0.02]], [[0.0, 0.4, 0.02]]]))
    q = np.array([0.0, 0.4, 0.02])
    for j in (0.2, 0.0, -0.2):  # the last joint's turn first, then its parents'
        c = np.array([0.0, j, 0.02])
        r = np.array([[1, 0, 0], [0, math.cos(0.1), -math.sin(0.1)], [0, math.sin(0.1), math.cos(0.1)]])
        q = c + r @ (q - c)
    np.testing.assert_allclose(p[3, 0], q, atol=1e-12)
    np.testing.assert_allclose(p[0, 0], [0.0, -0.2, 0.02], atol=1e-12)  # group 0 does not move


def test_each_group_rides_over_its_own_feet_on_a_step():
    """A 6 cm step ahead: the rigid body's plane fit leaves a group's hips 1-4 cm off its feet's height while the fore
    feet stand on the step and the hind below; with the spine every group rides at its feet's height (its planted
    frames, a quarter second after its last landing: the body's smoothing, 0.1 s, takes the rest)."""
    rigid, bent = _configs()
    ground = terrain.steps(0.06, 10.0, direction=(0.0, 1.0), start=0.8, count=1)
    worst = {}
    for name, config in (("rigid", rigid), ("spine", bent)):
        _, states = _walk(config, ground, frames=200)
        dev = []
        for legs in ([0, 1], [2, 3]):
            landed = 0
            for f in range(1, len(states)):
                if (states[f].planted[legs] & ~states[f - 1].planted[legs]).any():
                    landed = f
                if states[f].planted[legs].all() and f - landed >= 6:
                    dev.append(_group_rise(config, states[f], ground, legs))
        worst[name] = float(np.max(np.abs(dev)))
    print(f"step 6 cm: worst group hip height off its feet, rigid {1000 * worst['rigid']:.1f} mm, "
          f"spine {1000 * worst['spine']:.1f} mm")
    assert worst["rigid"] > 0.01
    assert worst["spine"] < 0.005


def test_bend_is_bounded_and_planted_feet_stay_in_reach():
    _, bent = _configs()
    bent = dataclasses.replace(bent, spine=dataclasses.replace(bent.spine, max_bend=math.radians(5.0)))
    ground = terrain.steps(0.12, 10.0, direction=(0.0, 1.0), start=0.8, count=1)
    _, states = _walk(bent, ground, frames=200)
    bends = np.array([s.spine_bend for s in states])
    assert np.abs(bends).max() <= math.radians(5.0) + 1e-12
    assert np.abs(bends[:, 1]).max() > math.radians(1.0)
    # a planted foot stays within its chain's reach (the planner's hard radius, 0.98 of it, may be passed by a few
    # mm on the frame before a forced step: the body and the rigid tilt keep it, the bend moves the hips along too)
    for s in states:
        hips = walker.hips_of(bent, s)
        d = np.linalg.norm(s.feet - hips, axis=1)
        assert (d[s.planted] < bent.total_length[s.planted]).all()
        assert (s.ik_status[s.planted] != fabrik.Status.UNREACHABLE).all()


def test_spine_is_checked():
    with pytest.raises(ValueError):
        spine.Spine.build([0, 0], [[]], [1.0, 0.0, 0.0])
    rigid, bent = _configs()
    with pytest.raises(ValueError):
        dataclasses.replace(rigid, spine=spine.Spine.build([0, 1], [[], [[0.0, 0.0, 0.0]]], [1.0, 0.0, 0.0]))


def test_step_many_and_solve_joints_walk_a_spine_as_step_does():
    """One rule for step and step_many: a spine rig stepped with a rigid rig in one batch, and its IK solved later
    for all frames at once (solve_joints), gives step's states (bends, bodies bit for bit, joints within 1e-12 m)."""
    rigid, bent = _configs()
    ground = terrain.steps(0.06, 10.0, direction=(0.0, 1.0), start=0.8, count=1)
    mats, states = _walk(bent, ground, frames=120)
    v, w = walker.velocities(mats, DT)
    many = [walker.init_state(rigid, mats[0], ground), walker.init_state(bent, mats[0], ground)]
    later = [states[0]]
    for i in range(1, len(mats)):
        inputs = walker.BodyInput(mats[i], v[i], w[i])
        many = walker.step_many([rigid, bent], many, [inputs, inputs], DT, ground)
        later.append(walker.step(bent, later[-1], inputs, DT, ground, solve=False))
        assert np.array_equal(many[1].spine_bend, states[i].spine_bend)
        assert np.array_equal(many[1].body_matrix, states[i].body_matrix)
        np.testing.assert_allclose(many[1].joints, states[i].joints, atol=1e-12)
    solved = walker.solve_joints([bent] * (len(later) - 1), later[1:])
    for s, (joints, _) in zip(states[1:], solved, strict=True):
        np.testing.assert_allclose(joints, s.joints, atol=1e-12)
    assert max(float(np.abs(s.spine_bend).max()) for s in states) > 0.01
