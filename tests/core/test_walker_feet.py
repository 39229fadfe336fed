"""Legs with feet (issue 13): the chain ends at the ankle, the foot keeps its rest shape, laid flat on the
ground while planted (sole on the surface, heading with the body), rolls heel first about its planted toes
at lift-off and lands flat; no sole point moves sideways while it is within 3 mm of the ground; legs
without a foot walk as before; a standing rig does not move."""

import numpy as np
import pytest
from rigs import BODY_HEIGHT, straight_path

from procedural_legs.core import foot, terrain, walker
from procedural_legs.core.walker import LegSpec, WalkerConfig

DT = 1.0 / 24.0
GROUND_Z = -BODY_HEIGHT  # the ground in body space at rest
TOUCH = 0.003
IK = 2e-4  # the chains are solved to ik_tolerance (1e-4 m): the foot hangs from the solved ankle


def _foot(x, y, kind):
    """(points, sole) of a foot whose ankle is at (x, y) in body space, heading +Y."""
    if kind == "plantigrade":  # a foot bone to the ball, a toe bone; the heel behind the ankle on the sole
        points = [[x, y, GROUND_Z + 0.08], [x, y + 0.08, GROUND_Z], [x, y + 0.12, GROUND_Z]]
        sole = [[x, y - 0.03, GROUND_Z], [x, y + 0.08, GROUND_Z], [x, y + 0.12, GROUND_Z]]
    else:  # digitigrade: one toe bone down to the ground in front of the ankle
        points = [[x, y, GROUND_Z + 0.04], [x, y + 0.07, GROUND_Z]]
        sole = [[x, y + 0.07, GROUND_Z]]
    return np.array(points), np.array(sole)


def footed_quadruped(kinds=("plantigrade", "digitigrade", "plantigrade", "digitigrade"), **options):
    """Four 2-bone legs L1, R1, L2, R2 (front to back) ending at an ankle above the ground, each with a foot
    (None in ``kinds``: a leg as today, its chain down to the ground)."""
    legs = []
    for (y, side, x), kind in zip([(0.25, "L", -0.14), (0.25, "R", 0.14), (-0.25, "L", -0.14), (-0.25, "R", 0.14)],
                                  kinds, strict=True):
        if kind is None:
            joints = [[x, y, 0.0], [x, y + 0.08, -0.15], [x, y, GROUND_Z]]
            legs.append(LegSpec(joints=joints, reach=0.1, step_height=0.06, step_duration=0.25, name=side + str(y)))
            continue
        points, sole = _foot(x, y, kind)
        joints = [[x, y, 0.0], [x, y + 0.08, points[0][2] / 2], points[0]]
        legs.append(LegSpec(joints=joints, reach=0.1, step_height=0.06, step_duration=0.25, name=side + str(y),
                            foot=(points, sole)))
    return WalkerConfig.from_legs(legs, **options), legs


def _walk(config, mats, ground=None):
    ground = ground or terrain.flat(0.0)
    state = walker.init_state(config, mats[0], ground)
    states = [state]
    for m0, m1 in zip(mats[:-1], mats[1:], strict=True):
        v, w = walker.velocities(np.array([m0, m1]), DT)
        state = walker.step(config, state, walker.BodyInput(m1, v[1], w[1]), DT, ground)
        states.append(state)
    return states


def _foot_points(config, specs, state):
    """Per leg with a foot: its points and sole in the world, hung from the solved ankle with the walker's
    rotation; the ankle target (state.feet) and the solved ankle."""
    rotations = walker.foot_rotations(config, state)
    out = {}
    for leg, spec in enumerate(specs):
        if spec.foot is None:
            continue
        points, sole = spec.foot
        ankle = state.joints[leg, config.joint_counts[leg] - 1]
        r = rotations[leg]
        out[leg] = ((points - points[0]) @ r.T + ankle, (sole - points[0]) @ r.T + ankle)
    return out


def test_a_foot_lies_flat_while_planted_rolls_about_its_toes_and_never_slides_near_the_ground():
    config, specs = footed_quadruped()
    assert config.foot_bones.tolist() == [2, 1, 2, 1]
    mats = straight_path(150, 0.35, DT)
    states = _walk(config, mats)
    assert all(s.steps.min() >= 3 for s in states[-1:])  # every leg stepped
    previous = None
    rolled = planted = solved = stretched = 0
    for state in states:
        feet = _foot_points(config, specs, state)
        for leg, (points, sole) in feet.items():
            every = np.concatenate([points, sole])
            rest_points, rest_sole = specs[leg].foot
            rest = np.concatenate([rest_points, rest_sole])
            np.testing.assert_allclose(np.linalg.norm(every[:, None] - every[None], axis=-1),
                                       np.linalg.norm(rest[:, None] - rest[None], axis=-1), atol=1e-9)  # rigid
            assert every[:, 2].min() >= -IK  # nothing under the ground
            if state.progress[leg] >= 1.0:
                planted += 1
                if state.ik_status[leg] == 0:  # the chain reaches its ankle
                    solved += 1
                    if state.foot_pitch[leg] == 0.0:  # the foot lies as at rest
                        np.testing.assert_allclose(every[:, 2], rest[:, 2] - GROUND_Z, atol=IK)
                    else:  # the body moved on farther than the leg reaches: it stands on its toes
                        stretched += 1
                        toe = np.argmax(rest_sole[:, 1])
                        assert abs(sole[toe, 2]) <= IK and sole[:, 2].max() > sole[toe, 2]
            elif state.progress[leg] <= foot.TOE_OFF and state.progress[leg] > 0.0:
                rolled += 1
                assert sole[:, 2].max() > 0.003 or sole.shape[0] == 1  # the heel is up
            if previous is not None:
                before = np.concatenate(previous[leg])
                near = (before[:, 2] <= TOUCH) & (every[:, 2] <= TOUCH)
                moved = np.linalg.norm((every - before)[:, :2], axis=1)
                assert np.all(moved[near] <= 2 * IK), (leg, moved[near].max())
        previous = feet
    assert rolled > 0
    assert solved >= 0.95 * planted  # (a planted foot its chain cannot reach hangs from the chain's end)
    assert stretched < 0.2 * planted


def test_a_standing_rig_with_feet_does_not_move():
    config, specs = footed_quadruped()
    mats = straight_path(60, 0.0, DT)
    states = _walk(config, mats)
    first = _foot_points(config, specs, states[0])
    assert all(s.steps.sum() == 0 for s in states)
    for state in states[1:]:
        for leg, (points, sole) in _foot_points(config, specs, state).items():
            np.testing.assert_allclose(points, first[leg][0], atol=1e-9)
            np.testing.assert_allclose(sole, first[leg][1], atol=1e-9)
    # At rest the foot lies exactly as in the rest pose: the ankle over the same spot, the sole on the ground.
    rest = walker.init_state(config, mats[0], terrain.flat(0.0))
    for leg, (points, _) in _foot_points(config, specs, rest).items():
        np.testing.assert_allclose(points, specs[leg].foot[0] + mats[0][:3, 3], atol=IK)


def test_legs_without_a_foot_walk_as_before_beside_legs_with_one():
    mats = straight_path(80, 0.35, DT)
    config, specs = footed_quadruped(kinds=(None, "digitigrade", None, "plantigrade"))
    plain, _ = footed_quadruped(kinds=(None, None, None, None))
    assert plain.feet is None and config.foot_bones.tolist() == [0, 1, 0, 2]
    for state in _walk(config, mats):
        rotations = walker.foot_rotations(config, state)
        np.testing.assert_array_equal(rotations[[0, 2]], np.broadcast_to(np.eye(3), (2, 3, 3)))
    assert walker.foot_rotations(plain, _walk(plain, mats[:2])[-1]) is None


def test_a_foot_turns_with_the_body_on_landing_and_keeps_its_heading_while_planted():
    config, specs = footed_quadruped()
    frames = 120
    yaw = np.concatenate([np.linspace(0.0, np.pi / 2, frames), np.full(20, np.pi / 2)])  # then stands
    mats = np.array([np.array([[np.cos(a), -np.sin(a), 0, 0], [np.sin(a), np.cos(a), 0, 0], [0, 0, 1, BODY_HEIGHT],
                               [0, 0, 0, 1.0]]) for a in yaw])
    states = _walk(config, mats)
    last = states[-1]
    for leg, (points, _) in _foot_points(config, specs, last).items():
        heading = points[-1] - points[0]
        heading[2] = 0.0
        heading /= np.linalg.norm(heading)
        # Turned from +Y toward -X with the body (which turned a quarter), as far as when it last landed.
        landed = max(i for i, s in enumerate(states) if s.steps[leg] == last.steps[leg] and
                     (i == 0 or states[i - 1].progress[leg] < 1.0 or states[i - 1].steps[leg] < last.steps[leg]))
        assert heading @ np.array([-np.sin(yaw[landed]), np.cos(yaw[landed]), 0.0]) > np.cos(np.radians(5))
        assert yaw[landed] > np.radians(45)
    # While planted, a foot keeps its heading even as the body turns (it may rise onto its toes, not turn).
    for a, b in zip(states[:-1], states[1:], strict=True):
        both = (a.progress >= 1.0) & (b.progress >= 1.0) & (a.steps == b.steps)
        np.testing.assert_array_equal(a.foot_frames[both], b.foot_frames[both])
        flat = both & (a.foot_pitch == 0.0) & (b.foot_pitch == 0.0)
        np.testing.assert_array_equal(walker.foot_rotations(config, a)[flat], walker.foot_rotations(config, b)[flat])


@pytest.mark.parametrize("batch", [False, True])
def test_step_many_gives_the_same_feet(batch):
    config, _ = footed_quadruped()
    plain, _ = footed_quadruped(kinds=(None, None, None, None))
    mats = straight_path(40, 0.35, DT)
    ground = terrain.flat(0.0)
    alone = _walk(config, mats)
    states = [walker.init_state(config, mats[0], ground), walker.init_state(plain, mats[0], ground)]
    configs = [config, plain] if batch else [config]
    states = states[:len(configs)]
    for m0, m1, want in zip(mats[:-1], mats[1:], alone[1:], strict=True):
        v, w = walker.velocities(np.array([m0, m1]), DT)
        states = walker.step_many(configs, states, [walker.BodyInput(m1, v[1], w[1])] * len(configs), DT, ground)
        got = states[0]
        for name in ("feet", "swing_target", "progress", "normals", "foot_frames", "body_matrix"):
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name))
        np.testing.assert_allclose(got.joints, want.joints, atol=1e-12)


def test_a_state_made_without_feet_walks_on_with_them():
    config, specs = footed_quadruped()
    plain, _ = footed_quadruped(kinds=(None, None, None, None))
    mats = straight_path(30, 0.35, DT)
    ground = terrain.flat(0.0)
    state = walker.init_state(plain, mats[0], ground)
    assert state.foot_frames is None
    for m0, m1 in zip(mats[:-1], mats[1:], strict=True):
        v, w = walker.velocities(np.array([m0, m1]), DT)
        state = walker.step(config, state, walker.BodyInput(m1, v[1], w[1]), DT, ground)
        rotations = walker.foot_rotations(config, state)
        np.testing.assert_allclose(rotations @ np.swapaxes(rotations, -1, -2), np.broadcast_to(np.eye(3), (4, 3, 3)),
                                   atol=1e-12)
        for points, sole in _foot_points(config, specs, state).values():
            assert np.isfinite(points).all() and np.isfinite(sole).all()
    assert state.steps.min() >= 1


def test_the_body_comes_down_a_ledge_its_legs_cannot_reach_from_the_animated_height():
    """The rig walks off a platform onto ground 0.1 m lower (a third of its body height) at a constant animated
    height: the front feet's footholds below the ledge are out of reach from the hips at that height, so the body
    comes down for them (the search judges them from the hip as low as the body will come down, the body settles
    to keep the planted feet in reach). Before, the front feet stayed on the platform and were left a metre
    behind (their chains missing them by 1.09 m)."""
    config, _ = footed_quadruped()
    drop = 0.1
    ground = terrain.union(terrain.flat(-drop), terrain.box((0.0, -1.0, -0.5), (2.0, 2.6, 1.0)))  # top 0 up to y 0.3
    states = _walk(config, straight_path(150, 0.3, DT), ground)
    for s in states:
        ends = s.joints[np.arange(config.legs), config.joint_counts - 1]
        miss = np.linalg.norm(ends - walker._ik_targets(config, s), axis=1)
        assert miss[s.planted].max() < 1e-3
    last = states[-1]
    assert (last.steps >= 5).all()
    assert np.all(last.feet[:, 2] < -drop + 0.1)  # every foot below the ledge at the end (ankles 0.04-0.08 up)
    assert last.body_matrix[2, 3] < BODY_HEIGHT - 0.07  # the body came down
