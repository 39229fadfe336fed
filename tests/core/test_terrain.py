"""Synthetic ground queries (and the small transform helpers they and the walker share)."""

import numpy as np
import pytest

from procedural_legs.core import terrain
from procedural_legs.core import transforms as tf

DOWN = np.array([0.0, 0.0, -1.0])


def _down(xy, top=5.0):
    return terrain.down_rays(xy, top)


@pytest.mark.parametrize(
    "ground",
    [terrain.flat(0.3), terrain.slope(0.3, (1, 1)), terrain.steps(0.1, 0.4), terrain.noise(0.2, 1.5, seed=3)],
    ids=["flat", "slope", "steps", "noise"],
)
def test_vertical_rays_hit_heightfield_exactly(ground):
    rng = np.random.default_rng(0)
    xy = rng.uniform(-3, 3, (200, 2))
    o, d = _down(xy)
    hit, p, n = ground(o, d, 20.0)
    assert hit.all()
    np.testing.assert_array_equal(p[:, :2], xy)
    np.testing.assert_array_equal(p[:, 2], ground.height_at(xy))
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)
    assert (n[:, 2] > 0).all()


def test_max_distance_and_below_surface_miss():
    g = terrain.flat(0.0)
    o, d = _down([[0, 0], [1, 1]], top=2.0)
    hit, _, _ = g(o, d, 1.5)
    assert not hit.any()
    hit, _, _ = g(np.array([[0, 0, -0.1]]), DOWN[None], 10.0)
    assert not hit.any()


def test_slanted_rays_march_and_bisect():
    g = terrain.noise(0.3, 2.0, seed=1)
    rng = np.random.default_rng(2)
    o = np.column_stack([rng.uniform(-2, 2, (50, 2)), np.full(50, 2.0)])
    d = tf.normalize(np.column_stack([rng.uniform(-0.5, 0.5, (50, 2)), -np.ones(50)]))
    hit, p, n = g(o, d, 10.0)
    assert hit.all()
    np.testing.assert_allclose(p[:, 2], g.height_at(p[:, :2]), atol=1e-9)
    # the hit lies on the ray
    t = np.einsum("ij,ij->i", p - o, d)
    np.testing.assert_allclose(o + d * t[:, None], p, atol=1e-8)


def test_slope_normal_and_height():
    g = terrain.slope(np.radians(30), (1, 0))
    np.testing.assert_allclose(g.height_at([[1.0, 5.0]]), [np.tan(np.radians(30))])
    n = g.normal_at([[0.0, 0.0]])[0]
    np.testing.assert_allclose(n, [-np.sin(np.radians(30)), 0, np.cos(np.radians(30))])


def test_steps_riser_normal_from_side():
    g = terrain.steps(0.2, 0.5)
    hit, p, n = g(np.array([[-0.3, 0.0, 0.1]]), np.array([[1.0, 0.0, 0.0]]), 5.0)
    assert hit[0]
    np.testing.assert_allclose(p[0], [0.0, 0.0, 0.1], atol=1e-9)
    np.testing.assert_allclose(n[0], [-1, 0, 0])
    np.testing.assert_array_equal(g.height_at([[-0.1, 0], [0.1, 0], [0.6, 0]]), [0.0, 0.2, 0.4])


def test_boxes_exact_and_union_nearest():
    b = terrain.box((1.0, 0.0, 0.25), (0.5, 0.5, 0.5))
    g = terrain.union(terrain.flat(0.0), b)
    o, d = _down([[1.0, 0.1], [0.0, 0.0]], top=3.0)
    hit, p, n = g(o, d, 10.0)
    assert hit.all()
    np.testing.assert_array_equal(p[:, 2], [0.5, 0.0])
    np.testing.assert_array_equal(n, [[0, 0, 1], [0, 0, 1]])
    np.testing.assert_array_equal(g.height_at([[1.0, 0.1], [0.0, 0.0]]), [0.5, 0.0])
    # a wall from the side
    hit, p, n = b(np.array([[0.0, 0.0, 0.2]]), np.array([[1.0, 0.0, 0.0]]), 5.0)
    assert hit[0]
    np.testing.assert_allclose(p[0], [0.75, 0.0, 0.2])
    np.testing.assert_array_equal(n[0], [-1, 0, 0])
    assert np.isneginf(b.height_at([[5.0, 5.0]]))[0]


def test_transforms_roundtrip():
    rng = np.random.default_rng(4)
    for _ in range(20):
        v = rng.normal(size=3)
        v *= rng.uniform(0, 3.0) / np.linalg.norm(v)
        r = tf.rotation_from_vector(v)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(tf.rotation_to_vector(r), v, atol=1e-9)
        np.testing.assert_allclose(tf.matrix_from_quat(tf.quat_from_matrix(r)), r, atol=1e-9)
        m = tf.compose(r, rng.normal(size=3))
        np.testing.assert_allclose(tf.inverse_rigid(m) @ m, np.eye(4), atol=1e-12)
        a, b = tf.normalize(rng.normal(size=(2, 3)))
        np.testing.assert_allclose(tf.rotation_between(a, b) @ a, b, atol=1e-12)
    assert (tf.rotation_from_vector(np.zeros(3)) == np.eye(3)).all()
    np.testing.assert_allclose(tf.yaw(tf.compose(tf.yaw_matrix(0.7))), 0.7)
    m0 = tf.compose(tf.yaw_matrix(0.1), [0, 0, 0])
    m1 = tf.compose(tf.yaw_matrix(0.15), [0.02, 0, 0])
    v, w = tf.body_velocity(m0, m1, 0.1)
    np.testing.assert_allclose(v, [0.2, 0, 0])
    np.testing.assert_allclose(w, [0, 0, 0.5], atol=1e-12)


def test_rotvec_between_matches_matrix_form():
    rng = np.random.default_rng(5)
    for _ in range(50):
        a, b = tf.normalize(rng.normal(size=(2, 3)))
        np.testing.assert_allclose(tf.rotation_from_vector(tf.rotvec_between(a, b)) @ a, b, atol=1e-12)
    assert (tf.rotvec_between([0, 0, 1], [0, 0, 1]) == 0).all()
    np.testing.assert_allclose(np.linalg.norm(tf.rotvec_between([0, 0, 1], [0, 0, -1])), np.pi)


@pytest.mark.parametrize("ground", [terrain.noise(0.06, 1.5, seed=2), terrain.steps(0.08, 0.45, (0, 1)),
                                    terrain.slope(0.4, (1, 2))], ids=["noise", "steps", "slope"])
def test_all_down_queries_match_the_general_branch(ground):
    """A query of only straight-down rays (the walker's common one) takes a shortcut; a non-vertical ray
    appended sends the same rays through the general branch: bit-identical answers, misses included."""
    rng = np.random.default_rng(5)
    side = np.array([[0.0, 0.0, 1.0]])
    for top, max_d in ((2.0, 5.0), (0.3, 0.35), (0.05, 1.0)):
        o, d = _down(rng.uniform(-3, 3, (11, 2)), top)
        fast = ground(o, d, max_d)
        general = ground(np.concatenate([o, side]), np.concatenate([d, [[1.0, 0.0, 0.0]]]), max_d)
        for a, b in zip(fast, general, strict=True):
            assert a.dtype == b.dtype and a.tobytes() == b[:len(o)].tobytes()


@pytest.mark.parametrize("distance", [0.0, 1e-9, 0.1, 0.3, 1.0 / 3.0, 2.7, 1e6])
@pytest.mark.parametrize("steps", [1, 16, 17, 33, 100])
def test_march_distances_are_linspace(distance, steps):
    assert terrain._march_distances(distance, steps).tobytes() == np.linspace(0.0, distance, steps + 1).tobytes()
