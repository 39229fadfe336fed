"""transforms.body_velocities and velocities_between against body_velocity pair by pair."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from procedural_legs.core import transforms as tf

# per-frame turn (rotation vector) and move; tiny, moderate, near-pi and exactly-still turns
turn = st.one_of(st.floats(-1e-8, 1e-8), st.floats(-0.2, 0.2), st.floats(-3.2, 3.2), st.just(0.0))
frame = st.tuples(turn, turn, turn, st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1))


def _track(steps):
    m = np.eye(4)
    out = [m]
    for rx, ry, rz, x, y, z in steps:
        m = m.copy()
        m[:3, :3] = tf.rotation_from_vector([rx, ry, rz]) @ m[:3, :3]
        m[:3, 3] += (x, y, z)
        out.append(m)
    return out


@settings(max_examples=200, deadline=None)
@given(st.lists(frame, min_size=1, max_size=70), st.sampled_from([1 / 24, 1 / 30, 1 / 60, 0.5, 0.0]))
def test_body_velocities_bit_identical_to_body_velocity(steps, dt):
    mats = _track(steps)
    v, w = tf.body_velocities(mats[0], mats[1:], dt)
    assert v.shape == w.shape == (len(steps), 3)
    for i in range(len(steps)):
        vi, wi = tf.body_velocity(mats[i], mats[i + 1], dt)
        assert np.array_equal(v[i], vi) and np.array_equal(w[i], wi)


def test_body_velocities_of_a_half_turn_and_a_still_frame():
    half_turn = np.eye(4)
    half_turn[:3, :3] = tf.rotation_from_vector([0.0, 0.0, np.pi])
    half_turn[:3, 3] = (0.0, 2.0, 0.0)
    v, w = tf.body_velocities(np.eye(4), [half_turn, half_turn], 0.5)
    assert np.allclose(v, [[0.0, 4.0, 0.0], [0.0, 0.0, 0.0]])
    assert np.allclose(np.abs(w[0]), [0.0, 0.0, 2.0 * np.pi]) and np.array_equal(w[1], np.zeros(3))


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(frame, frame), min_size=1, max_size=20), st.sampled_from([1 / 24, 0.5, 0.0]))
def test_velocities_between_unrelated_pairs_bit_identical_to_body_velocity(pairs, dt):
    # each pair: one rig's last body and its next one (rigs stepped together), nothing shared between pairs
    previous = [_track([a])[1] for a, _ in pairs]
    current = [_track([a, b])[2] for a, b in pairs]
    v, w = tf.velocities_between(np.array(previous), np.array(current), dt)
    assert v.shape == w.shape == (len(pairs), 3)
    for i in range(len(pairs)):
        vi, wi = tf.body_velocity(previous[i], current[i], dt)
        assert np.array_equal(v[i], vi) and np.array_equal(w[i], wi)
