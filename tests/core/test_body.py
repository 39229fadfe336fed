"""Body height / tilt offset from the planted feet."""

import numpy as np
import pytest

from procedural_legs.core import body
from procedural_legs.core import transforms as tf

REST = np.array([[-0.4, 0.3, 0.0], [0.4, 0.3, 0.0], [-0.4, -0.3, 0.0], [0.4, -0.3, 0.0], [0.0, 0.5, 0.0]])
PIVOT = np.array([0.0, 0.0, 0.3])


def test_weight_zero_is_exact_identity():
    p = body.BodyParams(0.0, 0.0, 0.1)
    feet = REST + [0, 0, 0.2]
    h, t, off = body.update(p, feet, REST, PIVOT, 0.0, np.zeros(3), 1 / 30)
    assert (off == np.eye(4)).all() and h == 0.0 and (t == 0).all()
    rng = np.random.default_rng(0)
    animated = tf.compose(tf.rotation_from_vector(rng.normal(size=3)), rng.normal(size=3))
    assert body.apply_offset(off, animated).tobytes() == animated.tobytes()


def test_height_follows_mean_foot_height_with_weight():
    p = body.BodyParams(0.5, 0.0, 0.0)
    feet = REST + [0, 0, 0.2]
    h, t, off = body.update(p, feet, REST, PIVOT, 0.0, np.zeros(3), 1 / 30)
    assert h == pytest.approx(0.1)
    np.testing.assert_allclose(off, tf.translation([0, 0, 0.1]))


def test_tilt_matches_the_feet_plane():
    p = body.BodyParams(0.0, 1.0, 0.0)
    angle = np.radians(15)
    feet = REST.copy()
    feet[:, 2] = np.tan(angle) * feet[:, 1]  # a slope rising along +y
    h, t, off = body.update(p, feet, REST, PIVOT, 0.0, np.zeros(3), 1 / 30)
    np.testing.assert_allclose(tf.apply_vectors(off, [0, 0, 1.0]), [0, -np.sin(angle), np.cos(angle)], atol=1e-12)
    np.testing.assert_allclose(tf.apply(off, PIVOT), PIVOT, atol=1e-12)  # about the body origin
    # half weight, half angle
    p = body.BodyParams(0.0, 0.5, 0.0)
    _, t2, _ = body.update(p, feet, REST, PIVOT, 0.0, np.zeros(3), 1 / 30)
    assert np.linalg.norm(t2) == pytest.approx(angle / 2)


def test_collinear_or_too_few_feet_keep_previous_tilt():
    p = body.BodyParams(1.0, 1.0, 0.0)
    prev = np.array([0.1, 0.0, 0.0])
    line = np.array([[0, 0, 0.0], [0, 1, 0.1], [0, 2, 0.2]])
    _, t, _ = body.update(p, line, line * [1, 1, 0], PIVOT, 0.0, prev, 0.1)
    np.testing.assert_array_equal(t, prev)
    h, t, _ = body.update(p, REST[:0], REST[:0], PIVOT, 0.25, prev, 0.1)
    assert h == 0.25
    np.testing.assert_array_equal(t, prev)


def test_smoothing_is_frame_rate_independent_and_settles_exactly():
    tau = 0.2
    a = body.smooth(0.0, 1.0, 0.1, tau)
    b = body.smooth(body.smooth(0.0, 1.0, 0.05, tau), 1.0, 0.05, tau)
    assert a == pytest.approx(b, rel=1e-12)
    assert a == pytest.approx(1 - np.exp(-0.5))
    x = 0.0
    for _ in range(2000):
        x = body.smooth(x, 0.3, 1 / 30, tau)
    assert x == 0.3  # bit-exact rest, no endless creeping
    assert body.smooth(0.0, 0.3, 1 / 30, 0.0) == 0.3


def test_plane_normal_of_a_tilted_plane_and_its_degenerate_cases():
    rng = np.random.default_rng(3)
    xy = rng.uniform(-1.0, 1.0, size=(7, 2))
    a, b, c = 0.3, -0.2, 0.5
    pts = np.column_stack([xy, a * xy[:, 0] + b * xy[:, 1] + c])
    want = np.array([-a, -b, 1.0]) / np.sqrt(a * a + b * b + 1.0)
    np.testing.assert_allclose(body.plane_normal(pts), want, atol=1e-12)
    assert body.plane_normal(pts[:2]) is None  # fewer than 3 points
    line = np.column_stack([np.linspace(0, 1, 5), 2.0 * np.linspace(0, 1, 5), np.linspace(0, 0.3, 5)])
    assert body.plane_normal(line) is None  # collinear in xy


def test_offset_matrix_rotates_about_the_pivot_then_lifts():
    tilt = np.array([0.1, -0.2, 0.05])
    off = body.offset_matrix(0.07, tilt, PIVOT)
    np.testing.assert_allclose(off[:3, :3], tf.rotation_from_vector(tilt), atol=1e-15)
    np.testing.assert_allclose(off[:3, :3] @ PIVOT + off[:3, 3], PIVOT + [0.0, 0.0, 0.07], atol=1e-15)
    assert (body.offset_matrix(0.0, np.zeros(3), PIVOT) == np.eye(4)).all()


def test_a_foot_in_a_dip_brings_the_body_down_within_reach_and_level_ground_is_unchanged():
    p = body.BodyParams(1.0, 0.0, 0.0)
    rest = [[-0.4, 0.3, 0.0], [0.4, 0.3, 0.0], [-0.4, -0.3, 0.0], [0.4, -0.3, 0.0]]
    hips = [[x, y, 0.5] for x, y, _ in rest]
    radii = [0.55] * 4
    origin = (0.0, 0.0, 0.5)
    # level ground: the mean (0), whatever the radii say (the feet are as high as their rest points)
    assert body.settle(p, rest, rest, 0.0, (0.0, 0.0, 0.0), 0.1, (hips, [0.45] * 4, origin))[0] == 0.0
    # one foot 0.2 m down: the mean (-0.05) leaves it 0.65 m from its hip; the body comes down to 0.55 m from it
    feet = [list(r) for r in rest]
    feet[0][2] = -0.2
    h, _ = body.settle(p, feet, rest, 0.0, (0.0, 0.0, 0.0), 0.1, (hips, radii, origin))
    assert h == pytest.approx(-0.2 + 0.55 - 0.5)
    assert body.settle(p, feet, rest, 0.0, (0.0, 0.0, 0.0), 0.1)[0] == pytest.approx(-0.05)  # no reach given
    # never below the lowest foot's drop (a tighter radius: the hip would have to go under the foot's rest gap)
    h, _ = body.settle(p, feet, rest, 0.0, (0.0, 0.0, 0.0), 0.1, (hips, [0.3] * 4, origin))
    assert h == pytest.approx(-0.2)
    # half the height weight: half of it
    h, _ = body.settle(body.BodyParams(0.5, 0.0, 0.0), feet, rest, 0.0, (0.0, 0.0, 0.0), 0.1, (hips, radii, origin))
    assert h == pytest.approx(0.5 * (-0.2 + 0.55 - 0.5))


def test_keep_in_reach_lowers_at_once_but_not_below_the_lowest_drop():
    p = body.BodyParams(1.0, 0.0, 0.1)
    final = tf.translation([0.0, 0.0, 0.0])
    feet, rest, hips = [[0.0, 0.0, -0.3]], [[0.0, 0.0, 0.0]], [[0.0, 0.0, 0.5]]
    # the hip 0.8 m above the foot, radius 0.6: 0.2 m down, allowed (the height 0 may go down to -0.3)
    out = body.keep_in_reach(p, final, hips, feet, rest, [0.6], 0.0)
    assert out[2, 3] == pytest.approx(-0.2)
    out = body.keep_in_reach(p, final, hips, feet, rest, [0.4], 0.0)
    assert out[2, 3] == pytest.approx(-0.3)  # the lowest foot's drop
    level = [[0.0, 0.0, 0.0]]
    assert body.keep_in_reach(p, final, hips, level, level, [0.4], 0.0) is final  # level ground: untouched


def test_a_pitched_body_comes_down_for_the_feet_under_the_end_it_carries_up():
    """The drop a body may come down by is measured against the rest points under the tilted body: pitched by 0.1
    rad about an origin on the floor, the end 1 m ahead carries its hip sin(0.1) up (``tilt_rise``), so a foot
    there at its rest height, out of its hip's reach, brings the body down by that much (before: not at all, its
    drop against the untilted rest point being 0); the other end's hip goes down and needs nothing."""
    tilt, origin = (0.1, 0.0, 0.0), (0.0, 0.0, 0.0)
    rest = [[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]]
    assert body.tilt_rise(tilt, origin, rest) == pytest.approx([np.sin(0.1), -np.sin(0.1)])
    assert body.tilt_rise((0.0, 0.0, 0.0), origin, rest) == [0.0, 0.0]
    hips = [[x, y, 0.5] for x, y, _ in rest]
    p = body.BodyParams(1.0, 1.0, 0.0)  # two feet: the tilt stays as it is
    h, kept = body.settle(p, rest, rest, 0.0, tilt, 0.1, (hips, [0.5, 0.5], origin))
    assert kept == tilt and h == pytest.approx(-np.sin(0.1))
    assert body.settle(p, rest, rest, 0.0, (0.0, 0.0, 0.0), 0.1, (hips, [0.5, 0.5], origin))[0] == 0.0  # level
    # keep_in_reach: the hip 0.6 m over its foot (radius 0.5) comes down 0.1 m, at most what the tilt raised it
    final = tf.translation([0.0, 0.0, 0.0])
    feet, one = [[0.0, 1.0, 0.0]], [[0.0, 1.0, 0.6]]
    out = body.keep_in_reach(p, final, one, feet, feet, [0.5], 0.0, tilt, origin)
    assert out[2, 3] == pytest.approx(-np.sin(0.1))
    assert body.keep_in_reach(p, final, one, feet, feet, [0.5], 0.0) is final  # untilted: its drop is 0


def test_settle_turned_gives_the_tilts_rotation_and_reuses_the_plane_of_the_same_feet_rows():
    """``settle_turned`` is ``settle`` plus the rotation of the tilt it gives (``tilt_rotation``, what the offset body
    turns by); with ``planes`` it keeps the plane through the feet for the next call with the same rows (the same
    list objects) and fits afresh for other rows: the same numbers either way, bit for bit."""
    p = body.BodyParams(1.0, 1.0, 0.05)
    rng = np.random.default_rng(3)
    rest = (REST + rng.normal(scale=0.02, size=REST.shape)).tolist()
    hips = [[x, y, z + 0.5] for x, y, z in rest]
    origin = (0.0, 0.0, 0.5)
    feet = [[x, y, z + 0.1 * x - 0.05 * y] for x, y, z in rest]
    planes = [None, None]
    height, tilt = 0.0, (0.0, 0.0, 0.0)
    for frame in range(6):
        if frame == 3:  # a foot moved: new rows, a new plane
            feet = [list(f) for f in feet]
            feet[0][2] -= 0.03
        h, t, r = body.settle_turned(p, feet, rest, height, tilt, 1 / 30, (hips, [0.6] * 5, origin), planes)
        assert (h, t) == body.settle(p, feet, rest, height, tilt, 1 / 30, (hips, [0.6] * 5, origin))
        assert r == body.tilt_rotation(t) and planes[0] is feet
        np.testing.assert_allclose(np.array(r), tf.rotation_from_vector(np.array(t)), atol=1e-15)
        height, tilt = h, t
    assert planes[1] == body._plane(feet) and tilt != (0.0, 0.0, 0.0)
    assert body.tilt_rotation((0.0, 0.0, 0.0)) == ()
    # what turns by a tilt takes its rotation or computes it: the same numbers
    m = tf.compose(tf.rotation_from_vector(np.array([0.0, 0.1, 0.3])), np.array([1.0, 2.0, 0.5]))
    r = body.tilt_rotation(tilt)
    assert body.offset_body(h, tilt, m, origin, r).tobytes() == body.offset_body(h, tilt, m, origin).tobytes()
    assert body.tilt_rise(tilt, origin, rest, r) == body.tilt_rise(tilt, origin, rest)
