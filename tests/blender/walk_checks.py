"""Checks on the preview's cached walks shared by the tests: frames cached once each, states the same."""

import dataclasses

import numpy as np


def cached_once(walk, start=1):
    """Assert that ``walk`` caches every frame from ``start`` to its last cached one, each stepped once (the
    preview simulates a block of frames past the one shown, never a frame twice); returns that last frame."""
    last = max(walk.states)
    assert set(walk.states) == set(range(start, last + 1))
    assert walk.simulated_steps == last - start
    return last


def same_state(a, b, tol=1e-9):
    """``a`` and ``b`` are the same walk state: every field bit-identical but the solved joints, equal within
    ``tol`` metres (a frame's IK is solved in a batch whose make-up depends on how the frame was reached)."""
    assert a.joints is not None and b.joints is not None
    np.testing.assert_allclose(a.joints, b.joints, rtol=0, atol=tol)
    return a.equals(dataclasses.replace(b, joints=a.joints))
