"""Legs never pass through the world (issue 15 item 3), in ground mode: the foothold search refuses footholds
whose line to the hip (at landing, and where the hip will be when the foot lifts again) crosses the environment
(``WalkerConfig.leg_clearance``), so no leg segment crosses a box on any frame (``metrics.segment_crossings``)."""

import numpy as np
import pytest
import rigs

from procedural_legs.core import footholds, metrics, terrain, walker

DT = 1 / 30
FRAMES = 300


def _field(seed: int):
    """Flat ground with a dozen low boxes (6-12 cm) across the hexapod's path, none where it starts."""
    rng = np.random.default_rng(seed)
    boxes = [terrain.box((rng.uniform(-0.5, 0.5), rng.uniform(0.6, 2.7), 0.03),
                         (rng.uniform(0.1, 0.3), rng.uniform(0.1, 0.3), rng.uniform(0.12, 0.24))) for _ in range(12)]
    return terrain.union(terrain.flat(), *boxes)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_no_leg_crosses_a_box(seed):
    g = _field(seed)
    mats = rigs.straight_path(FRAMES, 0.3, DT)
    cfg = rigs.hexapod()
    states = walker.simulate(cfg, mats, DT, g)
    crossing = metrics.segment_crossings(states, cfg, g)
    assert not crossing.any(), np.flatnonzero(crossing.any(axis=1))
    m = metrics.measure(states, cfg, g).summary()
    assert m["steps_min"] >= 8 and m["all_legs_up_frames"] == 0 and m["overstretched_frames"] == 0
    assert m["penetration_max"] < 1e-9 and m["slide_max"] == 0.0


def test_the_boxes_cut_legs_without_the_rule():
    cut = [int(metrics.segment_crossings(walker.simulate(rigs.hexapod(leg_clearance=False),
                                                         rigs.straight_path(FRAMES, 0.3, DT), DT, _field(seed)),
                                         rigs.hexapod(), _field(seed)).any(axis=1).sum()) for seed in range(4)]
    assert sum(cut) > 50, cut


@pytest.mark.parametrize("knee_y, refused", [(-0.15, True), (0.15, False)])
def test_a_knee_splayed_back_over_an_edge_refuses_the_foothold(knee_y, refused):
    """A foot 5 cm past a 10 cm step's edge, its hip 30 cm up and 5 cm behind the edge: the line from the foot to
    the hip clears the edge (15 cm over it) either way, but a knee at rest 15 cm behind the hip puts the leg's last
    segment through the edge (6 cm up where it passes it): that foothold is refused; the same leg with its knee 15 cm
    ahead of the hip stands there."""
    leg = walker.LegSpec(joints=[[-0.1, 0.0, 0.0], [-0.3, knee_y, 0.0], [-0.35, 0.1, -0.3]], reach=0.1,
                         step_height=0.05, step_duration=0.2)
    cfg = walker.WalkerConfig.from_legs([leg])
    g = terrain.union(terrain.flat(), terrain.box((-0.35, -0.2, 0.05), (0.6, 0.5, 0.1)))
    m = np.eye(4)
    m[2, 3] = 0.3
    rest_w = np.asarray(cfg.rest) + m[:3, 3]
    hips = np.asarray(cfg.hips) + m[:3, 3]
    idx = np.array([0])
    ok, pts, _, _ = footholds._footholds(cfg, idx, rest_w, rest_w, hips, g, rest_w)
    at_aim = bool(ok[0]) and np.linalg.norm(pts[0] - rest_w[0]) < 1e-9
    assert at_aim != refused, (ok, pts, rest_w)
    if refused and ok[0]:  # the foothold it takes instead: its last segment toward the knee clears the step
        knee = footholds._knee_ends(cfg.knee[idx], pts, np.array([[0.0, 0.0, 1.0]]), hips, rest_w)
        d = knee[0] - pts[0]
        hit, hp, _ = g((pts[0] + [0.0, 0.0, 2e-3])[None], (d / np.linalg.norm(d))[None], float(np.linalg.norm(d)))
        assert not hit[0], hp


def _stepping_leg(split: bool):
    """A leg (hip 0.6 m up, knee 0.27 m over the rest foot) whose shin is one bone, or two on one line (a deform chain's
    segment bones, as a Rigify-generated rig's)."""
    hip, knee, foot = np.array([0.0, 0.0, 0.0]), np.array([0.0, -0.1, -0.33]), np.array([0.0, 0.05, -0.6])
    joints = [hip, knee, 0.5 * (knee + foot), foot] if split else [hip, knee, foot]
    return walker.WalkerConfig.from_legs([walker.LegSpec(joints=joints, reach=0.2, step_height=0.05,
                                                         step_duration=0.25)])


def test_a_bone_split_into_segments_keeps_its_knee():
    """The leg-clearance check's knee is the last joint where the chain bends: a shin split into two segment bones on
    one line has the knee (and the last segment's length) of the whole shin."""
    whole, split = _stepping_leg(False), _stepping_leg(True)
    assert whole.joint_counts[0] == 3 and split.joint_counts[0] == 4
    np.testing.assert_allclose(split.knee, whole.knee, atol=1e-12)
    assert whole.knee[0, 3] == pytest.approx(np.hypot(0.15, 0.27))


@pytest.mark.parametrize("split", [False, True])
@pytest.mark.parametrize("height", [0.12, 0.3])
def test_a_foothold_on_a_step_above_the_rest_knee_is_not_refused(split, height):
    """The foot's next foothold on top of a step (its edge 10 cm behind it) while the hip is still at its height over
    the floor: the rest knee laid out from the hip lies 27 cm over the floor, below a 30 cm step's top. The knee
    bends up over the foothold instead (at least as high over it as it stands over the rest foot), so the leg's last
    segment does not point into the step and the foothold is taken, for a shin of one bone or two; the same for a
    12 cm step, under the rest knee."""
    cfg = _stepping_leg(split)
    g = terrain.union(terrain.flat(), terrain.box((0.0, 0.5, 0.5 * height), (1.0, 0.8, height)))
    hips = np.array([[0.0, 0.15, 0.6]])
    aim = np.array([[0.0, 0.2, 0.0]])
    ok, pts, _, _ = footholds._footholds(cfg, np.array([0]), aim, aim, hips, g, aim)
    assert ok[0] and np.linalg.norm(pts[0] - [0.0, 0.2, height]) < 1e-9, (ok, pts)
