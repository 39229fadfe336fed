"""walker's Python-float body helpers (used by ``step`` and ``step_many`` alike, so the walks' own tests pin their bits)
agree with their numpy twins in body.py to rounding: the same planes, the same None cases, the same smoothing."""

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from procedural_legs.core import body, walker

coord = st.floats(-3.0, 3.0, allow_nan=False, allow_infinity=False)
row = st.tuples(coord, coord, st.floats(-0.5, 0.5, allow_nan=False, allow_infinity=False))
points = st.lists(row, min_size=0, max_size=8)


def _same(got, want) -> bool:
    """Both None, or equal to rounding (numpy's dot products sum in another order)."""
    if want is None or got is None:
        return got is None and want is None
    return np.allclose(np.array(got, dtype=float), np.asarray(want, dtype=float), rtol=1e-12, atol=1e-12)


@given(pts=points)
def test_plane_f_matches_plane_normal(pts):
    want = body.plane_normal(np.array(pts).reshape(-1, 3))
    got = walker._plane_f([list(p) for p in pts])
    if (want is None) != (got is None):  # only a determinant within rounding of the collinearity threshold
        p = np.array(pts)
        x, y = p[:, 0] - p[:, 0].mean(), p[:, 1] - p[:, 1].mean()
        det, scale = (x @ x) * (y @ y) - (x @ y) ** 2, max(x @ x + y @ y, 1e-300) ** 2
        assert abs(det - 1e-12 * scale) <= 1e-13 * scale or x @ x + y @ y < 1e-17  # 100x det's rounding
        return
    assert _same(got, want)


def test_plane_f_of_collinear_and_level_points():
    level = [[0.1, 0.2, 0.3], [0.4, -0.2, 0.3], [-0.3, 0.5, 0.3], [0.7, 0.1, 0.3]]
    assert walker._plane_f(level) == (0.0, 0.0, 1.0) or _same(walker._plane_f(level), [0.0, 0.0, 1.0])
    assert walker._plane_f([[0.0, 0.0, 0.0], [1.0, 1.0, 0.2], [2.0, 2.0, -0.1]]) is None
    assert walker._plane_f(level[:2]) is None


@given(data=st.data(), height=st.floats(-0.3, 0.3), tilt=st.tuples(*[st.floats(-0.2, 0.2)] * 3),
       weights=st.sampled_from([(1.0, 1.0), (0.5, 0.0), (0.0, 0.7), (0.0, 0.0)]),
       tau=st.sampled_from([0.0, 0.1, 0.15]), dt=st.sampled_from([1 / 24, 1 / 30, 0.0]))
def test_body_update_lists_matches_body_update(data, height, tilt, weights, tau, dt):
    feet = data.draw(points)
    rest = data.draw(st.lists(row, min_size=len(feet), max_size=len(feet)))
    params = body.BodyParams(weights[0], weights[1], tau)
    h, t = walker._body_update_lists(params, [list(f) for f in feet], [list(r) for r in rest], height, tilt, dt)
    want_h, want_t, _ = body.update(params, np.array(feet).reshape(-1, 3), np.array(rest).reshape(-1, 3),
                                    np.zeros(3), height, np.array(tilt), dt)
    assert np.isclose(h, want_h, rtol=1e-12, atol=1e-12)
    assert np.allclose(t, want_t, rtol=1e-9, atol=1e-9)  # a rotation between two planes' normals: 1e-12 x cond.
