"""Walk metrics on hand-made states."""

import dataclasses

import numpy as np
import pytest
import rigs

from procedural_legs.core import metrics, terrain, walker


def test_stability_margin_square():
    sq = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1.0]])
    assert metrics.stability_margin(sq, [0, 0]) == pytest.approx(1.0)
    assert metrics.stability_margin(sq, [0.5, 0]) == pytest.approx(0.5)
    assert metrics.stability_margin(sq, [3, 0]) == pytest.approx(-2.0)
    assert metrics.stability_margin(sq[:2], [0, 0]) == pytest.approx(-1.0)
    assert metrics.stability_margin(sq[:0], [0, 0]) == -np.inf
    hull = metrics.convex_hull(np.vstack([sq, [[0, 0], [0.5, 0.5]]]))
    assert len(hull) == 4


def test_metrics_detect_slide_penetration_and_steps():
    cfg = rigs.hexapod()
    g = terrain.flat()
    s0 = walker.init_state(cfg, rigs.body(), g)
    feet = np.array(s0.feet)
    feet[0] += [0.01, 0, 0]  # a planted foot slid 1 cm
    feet[1, 2] -= 0.02  # and one sank 2 cm
    steps = np.array(s0.steps)
    steps[2] += 1
    s1 = dataclasses.replace(s0, feet=feet, steps=steps)
    m = metrics.measure([s0, s1], cfg, g)
    s = m.summary()
    np.testing.assert_allclose(m.slide_max, [0.01, 0.02, 0, 0, 0, 0])
    assert s["slide_max"] == pytest.approx(0.02)
    assert s["penetration_max"] == pytest.approx(0.02)
    assert s["steps_total"] == 1 and m.steps[2] == 1
    assert s["airborne_max"] == 0
    assert s["segment_error_max"] < 1e-9
    assert s["stability_min"] > 0
    clean = metrics.measure([s0, s0], cfg, g).summary()
    assert clean["slide_max"] == 0 and clean["penetration_max"] == 0
    assert np.isnan(metrics.measure([s0], None, None).summary()["penetration_max"])


def test_segment_crossings_find_a_leg_through_a_box_not_a_foot_on_the_ground():
    cfg = rigs.hexapod()
    g = terrain.flat()
    s0 = walker.init_state(cfg, rigs.body(), g)
    assert not metrics.segment_crossings([s0], cfg, g).any(), "feet touching the ground are no crossing"
    sunk = dataclasses.replace(s0, joints=s0.joints - [0.0, 0.0, 0.01])  # every foot 1 cm into the ground
    assert metrics.segment_crossings([s0, sunk], cfg, g).tolist() == [[False] * 6, [True] * 6]
    knee = s0.joints[1, 2]  # a box between leg R1's knee and its foot
    tip = s0.joints[1, 3]
    block = terrain.union(g, terrain.box((knee + tip) / 2, (0.02, 0.02, 0.02)))
    assert metrics.segment_crossings([s0], cfg, block)[0].tolist() == [False, True, False, False, False, False]
