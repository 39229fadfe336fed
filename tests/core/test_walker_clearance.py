"""Legs never pass through the world (issue 15 item 3), in ground mode: the foothold search refuses footholds
whose line to the hip (at landing, and where the hip will be when the foot lifts again) crosses the environment
(``WalkerConfig.leg_clearance``), so no leg segment crosses a box on any frame (``metrics.segment_crossings``)."""

import numpy as np
import pytest
import rigs

from procedural_legs.core import metrics, terrain, walker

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
