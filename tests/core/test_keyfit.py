"""keyfit: sparse Bezier keys within a tolerance of every sample (walks' real channels, random curves, steps,
holds, constant channels), and the Bezier evaluation it assumes (Blender's, checked in tests/blender)."""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import rigs  # noqa: E402

from procedural_legs.core import keyfit, terrain, walker  # noqa: E402
from procedural_legs.core import transforms as tf  # noqa: E402

HALF_DEGREE = np.radians(0.5)


def played_error(curve, frames, values):
    values = np.asarray(values, dtype=float).reshape(len(frames), -1)
    return np.linalg.norm(keyfit.evaluate(curve, frames) - values, axis=1)


def walk(gait, frames=300):
    noise = terrain.noise(0.06, 1.5, seed=2)
    dt = 1 / 30
    mats = rigs.terrain_following(rigs.straight_path(frames, 0.3, dt), noise.height_at)
    return walker.simulate(rigs.hexapod(gait), mats, dt, noise)


@pytest.fixture(scope="module", params=["ADAPTIVE", "TRIPOD"])
def walk_channels(request):
    states = walk(request.param)
    feet = np.array([s.feet for s in states])
    body = np.array([s.body_matrix for s in states])
    quats = np.array([tf.quat_from_matrix(m[:3, :3]) for m in body])
    # a knee in the body's frame: what a bone rotation channel follows
    knees = np.array([tf.apply(tf.inverse_rigid(m), s.joints[:, 2]) for m, s in zip(body, states, strict=True)])
    return dict(feet=feet, body_location=body[:, :3, 3], body_rotation=quats, knees=knees,
                steps=states[-1].steps, frames=np.arange(len(states), dtype=float))


def test_walk_feet_are_keyed_at_lift_apex_landing_within_a_millimetre(walk_channels):
    w = walk_channels
    frames = w["frames"]
    feet = [w["feet"][:, leg] for leg in range(6)]
    curves = keyfit.fit_many(frames, feet, [1e-3] * 6)
    for leg, (curve, values) in enumerate(zip(curves, feet, strict=True)):
        assert played_error(curve, frames, values).max() <= 1e-3
        steps = int(w["steps"][leg])
        assert steps >= 8
        assert curve.keys <= 3 * steps + 3  # lift, apex, landing (the landing key holds until the next lift)
        assert curve.keys / steps <= 5.0


def test_walk_body_and_knees_fit_within_their_tolerances(walk_channels):
    w = walk_channels
    frames = w["frames"]
    rotation_tol = keyfit.rotation_tolerance(HALF_DEGREE)
    knees = [w["knees"][:, leg] for leg in range(6)]
    channels = [w["body_location"], w["body_rotation"], *knees]
    tolerances = [1e-3, rotation_tol] + [1e-3] * 6
    curves = keyfit.fit_many(frames, channels, tolerances)
    steps_per_leg = w["steps"].sum() / 6.0
    for curve, values, tol in zip(curves, channels, tolerances, strict=True):
        assert played_error(curve, frames, values).max() <= tol
    # the target (at most five keys per channel per step) on the body; the knees, which move in
    # the body's frame in stance and swing alike, measured 4.5-5.1 (ADAPTIVE) and 3.1-3.3 (TRIPOD) at 1 mm
    assert curves[0].keys / steps_per_leg <= 5.0 and curves[1].keys / steps_per_leg <= 5.0
    assert max(c.keys for c in curves[2:]) / steps_per_leg <= 5.5
    # the rotation bound holds as an angle (Blender normalises the played quaternion)
    played = keyfit.evaluate(curves[1], frames)
    played /= np.linalg.norm(played, axis=1, keepdims=True)
    angle = 2.0 * np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", played, w["body_rotation"])), 0.0, 1.0))
    assert angle.max() <= HALF_DEGREE


def test_random_smooth_curves_fit_with_far_fewer_keys_than_frames():
    rng = np.random.default_rng(7)
    frames = np.arange(1.0, 401.0)
    channels = []
    for _ in range(12):
        dims = int(rng.integers(1, 5))
        freq = rng.uniform(0.005, 0.05, size=(3, dims))
        phase = rng.uniform(0, 2 * np.pi, size=(3, dims))
        amp = rng.uniform(0.05, 2.0, size=(3, dims))
        channels.append((amp * np.sin(frames[:, None, None] * freq + phase)).sum(axis=1))
    tolerances = rng.uniform(1e-4, 1e-2, size=len(channels))
    curves = keyfit.fit_many(frames, channels, tolerances)
    for curve, values, tol in zip(curves, channels, tolerances, strict=True):
        assert curve.values.shape[1] == values.shape[1]
        assert played_error(curve, frames, values).max() <= tol
        assert 2 <= curve.keys <= len(frames) // 4
        assert np.all(np.isin(curve.frames, frames))


def test_steps_and_holds_are_two_keys_each():
    frames = np.arange(0.0, 120.0)
    levels = [0.0, 0.5, 0.5, -0.25]
    values = np.repeat(levels[:2] + levels[3:], 40)  # holds of 40 frames with one-frame jumps between
    curve = keyfit.fit(frames, values, 1e-3)
    assert played_error(curve, frames, values).max() <= 1e-3
    np.testing.assert_array_equal(curve.frames, [0, 39, 40, 79, 80, 119])
    # a hold inside a motion: its two ends are keys and nothing in between
    t = np.arange(0.0, 200.0)
    ramp = np.clip(t, 0, 60) * 0.01 + np.clip(t - 140, 0, None) * 0.02
    curve = keyfit.fit(t, np.stack([ramp, 0.5 * ramp], axis=1), 1e-3)
    assert played_error(curve, t, np.stack([ramp, 0.5 * ramp], axis=1)).max() <= 1e-3
    assert {60.0, 140.0} <= set(curve.frames.tolist())
    assert not np.any((curve.frames > 60) & (curve.frames < 140))
    assert curve.keys == 4


def test_constant_and_tiny_channels():
    frames = np.arange(10.0, 60.0)
    const = np.tile([0.3, -1.0, 2.0], (50, 1))
    curve = keyfit.fit(frames, const, 1e-3)
    assert curve.keys == 1 and curve.frames[0] == 10.0
    np.testing.assert_allclose(keyfit.evaluate(curve, [0.0, 10.0, 33.3, 100.0]), np.tile(const[0], (4, 1)))
    wobble = const + 1e-5 * np.sin(frames)[:, None]  # within tolerance of its first value
    assert keyfit.fit(frames, wobble, 1e-3).keys == 1
    one = keyfit.fit([5.0], [[1.0, 2.0]], 1e-3)
    assert one.keys == 1 and np.all(keyfit.evaluate(one, [0.0, 5.0, 9.0]) == [1.0, 2.0])
    two = keyfit.fit([1.0, 2.0], [0.0, 1.0], 1e-3)
    np.testing.assert_array_equal(two.frames, [1.0, 2.0])
    np.testing.assert_allclose(keyfit.evaluate(two, [1.0, 2.0])[:, 0], [0.0, 1.0])


def test_nothing_non_finite_comes_out_and_bad_input_is_refused():
    frames = np.arange(0.0, 30.0)
    cases = [np.zeros(30), np.full(30, 1e6), np.r_[np.zeros(15), np.full(15, 1e3)],
             np.linspace(0, 1, 30) ** 8, 1e-12 * np.arange(30.0)]
    for values in cases:
        curve = keyfit.fit(frames, values, 1e-3)
        for array in (curve.frames, curve.values, curve.left_x, curve.left, curve.right_x, curve.right):
            assert np.all(np.isfinite(array))
        assert np.all(np.isfinite(keyfit.evaluate(curve, np.linspace(-5, 35, 161))))
        assert played_error(curve, frames, values).max() <= 1e-3
    bad = np.zeros(30)
    bad[4] = np.nan
    with pytest.raises(ValueError):
        keyfit.fit(frames, bad, 1e-3)
    with pytest.raises(ValueError):
        keyfit.fit(frames, np.zeros(30), 0.0)
    with pytest.raises(ValueError):
        keyfit.fit(frames[::-1], np.zeros(30), 1e-3)


def test_breaks_are_keys_and_handles_point_into_their_segments():
    frames = np.arange(0.0, 100.0)
    values = np.sin(frames * 0.05)
    curve = keyfit.fit(frames, values, 1e-3, breaks=[17, 50])
    assert {17.0, 50.0} <= set(curve.frames.tolist())
    assert played_error(curve, frames, values).max() <= 1e-3
    assert np.all(curve.right_x[:-1] > curve.frames[:-1]) and np.all(curve.right_x[:-1] < curve.frames[1:])
    assert np.all(curve.left_x[1:] < curve.frames[1:]) and np.all(curve.left_x[1:] > curve.frames[:-1])


def test_evaluation_is_the_bezier_of_each_segment():
    """Handles at thirds: the frame maps linearly to the curve parameter; a handle longer than its segment
    is shortened to it (Blender's correction)."""
    curve = keyfit.KeyCurve(frames=np.array([0.0, 3.0]), values=np.array([[0.0], [3.0]]),
                            left_x=np.array([-1.0, 2.0]), left=np.array([[0.0], [2.0]]),
                            right_x=np.array([1.0, 4.0]), right=np.array([[1.0], [3.0]]),
                            aligned=np.ones((2, 1), dtype=bool))
    np.testing.assert_allclose(keyfit.evaluate(curve, np.linspace(0, 3, 7))[:, 0], np.linspace(0, 3, 7),
                               atol=1e-6)  # Blender computes the value in float
    t = 0.3
    bumped = keyfit.KeyCurve(curve.frames, curve.values, curve.left_x, np.array([[0.0], [5.0]]),
                             curve.right_x, np.array([[-2.0], [3.0]]), curve.aligned)
    expected = 3 * (1 - t) ** 2 * t * -2.0 + 3 * (1 - t) * t * t * 5.0 + t ** 3 * 3.0
    np.testing.assert_allclose(keyfit.evaluate(bumped, [3 * t])[0, 0], expected, atol=1e-6)
    # a handle longer than its segment is shortened to it (x 4.8 -> 3, its value by the same 0.625)
    long = keyfit.KeyCurve(curve.frames, curve.values, np.array([-1.0, 2.4]), np.array([[0.0], [2.0]]),
                           np.array([4.8, 4.0]), np.array([[1.6], [3.0]]), curve.aligned)
    # t = 0.5: x = (3 * 3 + 3 * 2.4 + 3) / 8 = 2.4, y = (3 * 1.0 + 3 * 2.0 + 3) / 8 = 1.5
    np.testing.assert_allclose(keyfit.evaluate(long, [2.4])[0, 0], 1.5, atol=1e-6)


def test_rotation_tolerance_bounds():
    assert keyfit.rotation_tolerance(HALF_DEGREE) == pytest.approx(np.sin(HALF_DEGREE / 2))
    assert keyfit.rotation_tolerance(HALF_DEGREE, "XYZ") == pytest.approx(HALF_DEGREE / np.sqrt(3))


# -- channels fitted together against the points they move (a leg's joints against its foot) -------------------

L1, L2 = 0.25, 0.3


def _two_link_walk(frames):
    """A planar two-link leg whose hip (channel 0, its height wobbling) walks forward while its foot plants for 24
    frames and swings for 12 (an arc 4 cm high): the joint angles (channels 1, 2) by inverse kinematics, the foot."""
    t = np.asarray(frames, dtype=float)
    hip = np.stack([0.01 * t, 0.45 + 0.01 * np.sin(0.3 * t)], axis=1)
    cycle, phase = np.divmod(t, 36.0)
    swing = np.clip((phase - 24.0) / 12.0, 0.0, 1.0)
    foot = np.stack([0.36 * (cycle + swing) + 0.1, 0.04 * np.sin(np.pi * swing)], axis=1)
    d = foot - hip
    r = np.linalg.norm(d, axis=1)
    knee = np.arccos(np.clip((r * r - L1 * L1 - L2 * L2) / (2 * L1 * L2), -1.0, 1.0))
    hip_angle = np.arctan2(d[:, 1], d[:, 0]) - np.arctan2(L2 * np.sin(knee), L1 + L2 * np.cos(knee))
    return hip, hip_angle[:, None], knee[:, None], foot


def _two_link_foot(hip, a1, a2):
    a1, a2 = a1[:, 0], a2[:, 0]
    return hip + np.stack([L1 * np.cos(a1) + L2 * np.cos(a1 + a2), L1 * np.sin(a1) + L2 * np.sin(a1 + a2)], axis=1)


def _two_link_jacobians(a1, a2):
    """{channel: (F, 1, 3, D)}: the foot (z = 0) against the hip's location and the two angles."""
    a1, a2 = a1[:, 0], a2[:, 0]
    count = len(a1)
    hip = np.zeros((count, 1, 3, 2))
    hip[:, 0, 0, 0] = hip[:, 0, 1, 1] = 1.0
    j1, j2 = np.zeros((count, 1, 3, 1)), np.zeros((count, 1, 3, 1))
    j2[:, 0, 0, 0], j2[:, 0, 1, 0] = -L2 * np.sin(a1 + a2), L2 * np.cos(a1 + a2)
    j1[:, 0, 0, 0] = -L1 * np.sin(a1) + j2[:, 0, 0, 0]
    j1[:, 0, 1, 0] = L1 * np.cos(a1) + j2[:, 0, 1, 0]
    return {0: hip, 1: j1, 2: j2}


@pytest.mark.parametrize("shared", [True, False])
def test_a_legs_joints_fitted_together_keep_its_foot_within_the_tolerance(shared):
    """The angles fitted against the foot (forward kinematics of the played curves within 1 mm on every frame,
    each angle within half a degree), the hip's height fitted first on its own (its error counts at the foot):
    fewer keys than each angle fitted within its share of the foot tolerance (the sparse bake's other way); with
    ``shared`` the angles keyed at the same frames, else each keeps only the keys it needs."""
    frames = np.arange(0.0, 360.0)
    hip, a1, a2, foot = _two_link_walk(frames)
    assert np.abs(_two_link_foot(hip, a1, a2) - foot).max() < 1e-12
    angle = np.radians(0.5)
    group = keyfit.Points((1, 2), _two_link_jacobians(a1, a2), 1e-3, shared)
    curves = keyfit.fit_many(frames, [hip, a1, a2], [3e-4, angle, angle], groups=[group])
    played = [keyfit.evaluate(c, frames) for c in curves]
    assert np.linalg.norm(played[0] - hip, axis=1).max() <= 3e-4
    assert np.linalg.norm(_two_link_foot(*played) - foot, axis=1).max() <= 1e-3
    assert max(np.abs(played[i] - v).max() for i, v in ((1, a1), (2, a2))) <= angle
    if shared:
        np.testing.assert_array_equal(curves[1].frames, curves[2].frames)
    else:  # each angle keyed at some of the shared keys' frames
        together = keyfit.fit_many(frames, [hip, a1, a2], [3e-4, angle, angle],
                                   groups=[keyfit.Points((1, 2), group.jacobians, 1e-3)])
        for c in (1, 2):
            assert set(curves[c].frames) <= set(together[c].frames)
    # each angle within its share of the foot tolerance (0.6 mm over its lever to the foot)
    alone = keyfit.fit_many(frames, [hip, a1, a2], [3e-4, 0.6e-3 / (L1 + L2), 0.6e-3 / L2])
    assert curves[1].keys + curves[2].keys < alone[1].keys + alone[2].keys  # measured 72 against 85


def test_a_group_refuses_non_finite_jacobians_and_bad_tolerances():
    frames = np.arange(0.0, 72.0)
    hip, a1, a2, _ = _two_link_walk(frames)
    jacobians = _two_link_jacobians(a1, a2)
    jacobians[2] = jacobians[2].copy()
    jacobians[2][5] = np.nan
    with pytest.raises(ValueError):
        keyfit.fit_many(frames, [hip, a1, a2], [3e-4, 0.01, 0.01], groups=[keyfit.Points((1, 2), jacobians, 1e-3)])
    with pytest.raises(ValueError):
        keyfit.fit_many(frames, [hip, a1, a2], [3e-4, 0.01, 0.01],
                        groups=[keyfit.Points((1, 2), _two_link_jacobians(a1, a2), 0.0)])


def test_a_group_that_does_not_move_gets_one_key_per_channel():
    frames = np.arange(0.0, 40.0)
    hip, a1, a2, _ = _two_link_walk(np.zeros(40))
    jacobians = _two_link_jacobians(a1, a2)
    curves = keyfit.fit_many(frames, [hip, a1, a2], [3e-4, 0.01, 0.01], groups=[keyfit.Points((1, 2), jacobians, 1e-3)])
    assert [c.keys for c in curves] == [1, 1, 1]
