"""Swing trajectory: exact lift-off and landing, arcs, clearance."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from procedural_legs.core import swing

finite = st.floats(-10, 10, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(finite, finite, finite, finite, finite, finite), min_size=1, max_size=8),
       st.sampled_from(["LINEAR", "SMOOTH", "SHARP"]), st.floats(0, 1))
def test_lands_exactly_and_planted_does_not_move(rows, curve, h):
    a = np.array(rows)
    start, target = a[:, :3], a[:, 3:]
    n = len(a)
    codes = np.full(n, swing.curve_code(curve))
    height = np.full(n, h)
    at1 = swing.position(start, target, np.ones(n), height, codes)
    assert (at1 == target).all()  # bit-identical
    at_over = swing.position(start, target, np.full(n, 1.7), height, codes)
    assert (at_over == target).all()
    at0 = swing.position(start, target, np.zeros(n), height, codes)
    assert (at0 == start).all()


@pytest.mark.parametrize("curve", ["LINEAR", "SMOOTH", "SHARP"])
def test_arc_apex_and_monotone_progress(curve):
    start = np.array([[0.0, 0.0, 0.0]])
    target = np.array([[1.0, 0.0, 0.0]])
    code = np.array([swing.curve_code(curve)])
    ps = np.linspace(0, 1, 101)
    path = np.array([swing.position(start, target, np.array([p]), np.array([0.2]), code)[0] for p in ps])
    assert np.all(np.diff(path[:, 0]) >= 0)
    assert path[:, 2].max() == pytest.approx(0.2, abs=1e-9)
    assert path[50, 2] == pytest.approx(0.2)
    assert (path[:, 2] >= 0).all()


def test_unknown_curve_rejected():
    with pytest.raises(ValueError):
        swing.curve_code("BOUNCY")


def test_extra_clearance_raises_apex():
    s = np.zeros((1, 3))
    t = np.array([[1.0, 0, 0]])
    p = swing.position(s, t, np.array([0.5]), np.array([0.1]), np.array([1]), clearance=np.array([0.3]))
    assert p[0, 2] == pytest.approx(0.4)


@pytest.mark.parametrize("curve", [0, 1, 2])
@pytest.mark.parametrize("rise", [0.25, -0.25, 0.0])
def test_clearance_apex_clears_a_step_anywhere_along_the_path(curve, rise):
    # a riser (up, down, or a 0.25 m box edge when rise == 0) anywhere between the feet, even touching one
    k = 8
    for riser in np.linspace(0.0, 1.0, 41)[1:-1]:
        if rise == 0 and min(riser, 1 - riser) < 0.07:
            continue  # the box would be under a foot
        start = np.array([[0.0, 0.0, 0.0]])
        target = np.array([[1.0, 0.0, max(rise, 0.0)]])
        if rise < 0:
            start, target = np.array([[0.0, 0.0, 0.25]]), np.array([[1.0, 0.0, 0.0]])

        def ground_at(x, riser=riser):
            if rise > 0:
                return np.where(x >= riser, 0.25, 0.0)
            if rise < 0:
                return np.where(x < riser, 0.25, 0.0)
            return np.where(np.abs(x - riser) < 0.06, 0.25, 0.0)

        xs = swing.sample_points(start, target, k)[0, :, 0]
        heights = ground_at(xs)[None]
        apex = swing.clearance_apex(start, target, heights, np.array([0.05]), np.array([curve]), margin=0.01)
        p = np.linspace(0, 1, 4001)
        path = swing.position(np.repeat(start, len(p), 0), np.repeat(target, len(p), 0), p,
                              np.full(len(p), apex[0]), np.full(len(p), curve))
        assert (path[:, 2] >= ground_at(path[:, 0]) - 1e-12).all(), (riser, apex)
        assert apex[0] >= 0.05
