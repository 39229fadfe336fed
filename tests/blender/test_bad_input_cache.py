"""A full preview cache keeps checkpoints over the whole range walked (issue 16, item 8)."""

import numpy as np
from pose_probe import pose_snapshot
from test_preview import START, hexapod, plane, scene

from procedural_legs.blender import preview

# -- 8. a full cache keeps checkpoints over the whole range ---------------------------------------------


def test_a_full_cache_keeps_checkpoints_so_a_jump_back_re_walks_a_bounded_number_of_frames():
    plane()
    s = scene()
    s.frame_end = 600
    obj, _ = hexapod()
    obj.procedural_legs.live_preview = True
    s.frame_set(START)
    walk = preview.walk_of(obj)
    capacity = 40
    budget = preview.CACHE_BUDGET
    preview.CACHE_BUDGET = capacity * (walk.bytes_per_frame + 128)
    try:
        preview.invalidate(obj)
        s.frame_set(START)
        walk = preview.walk_of(obj)
        for f in range(START, 601):
            s.frame_set(f)
            assert walk.nbytes() <= walk.max_bytes
        span = 600 - START + 1
        # The bound the thinning states: checkpoints every stride frames, stride < 4 * span / (capacity - 4).
        assert walk.stride < 4 * span / (capacity - 4)
        reference = {}
        for target in (5, 77, 300, 451, 599):
            steps = walk.simulated_steps
            s.frame_set(target)
            assert walk.simulated_steps - steps <= walk.stride - 1, target
            reference[target] = pose_snapshot(obj)
            assert walk.nbytes() <= walk.max_bytes
    finally:
        preview.CACHE_BUDGET = budget
    preview.invalidate(obj)  # the same frames walked with an unbounded cache
    for target, values in reference.items():
        s.frame_set(target)
        np.testing.assert_allclose(pose_snapshot(obj), values, atol=1e-6)
