"""core.foot: the sole in the foot frame, the foot laid on a surface (rest shape and lengths kept, sole on
the plane along the normal, heading followed), the toe-off roll (toes fixed, heel first, flat landing),
and no NaN for degenerate input."""

import numpy as np
import pytest

from procedural_legs.core import foot

# A human-like foot facing -Y: ankle 10 cm up, foot bone to the ball of the foot, a toe bone on the ground.
HUMAN_POINTS = np.array([[0.1, 0.02, 0.1], [0.1, -0.09, 0.0], [0.1, -0.16, 0.0]])
HUMAN_SOLE = np.array([[0.1, 0.05, 0.0], [0.1, -0.09, 0.0], [0.1, -0.16, 0.0], [0.06, 0.05, 0.001]])
# A dog's paw (one toe bone) and a hoof (pastern + hoof), both facing +Y.
PAW_POINTS = np.array([[0.0, 0.0, 0.04], [0.0, 0.13, 0.0], [0.0, 0.13, 0.0]])  # padded: zero-length bone
PAW_SOLE = np.array([[0.0, 0.13, 0.0], [0.0, 0.13, 0.0], [0.0, 0.13, 0.0], [0.0, 0.13, 0.0]])
HOOF_POINTS = np.array([[0.0, 0.0, 0.2], [0.0, 0.05, 0.1], [0.0, 0.09, 0.0]])
HOOF_SOLE = np.array([[0.0, 0.09, 0.0], [0.02, 0.07, 0.0], [-0.02, 0.07, 0.0], [0.0, 0.05, 0.001]])


def _model():
    points = np.stack([HUMAN_POINTS, PAW_POINTS, HOOF_POINTS])
    sole = np.stack([HUMAN_SOLE, PAW_SOLE, HOOF_SOLE])
    forward = np.array([[0.0, -1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
    return foot.build(points, sole, forward=forward), points, sole


def _distances(p):
    return np.linalg.norm(p[:, :, None] - p[:, None, :], axis=-1)


def _random_surfaces(rng, legs):
    normal = rng.normal(size=(legs, 3))
    normal[:, 2] = np.abs(normal[:, 2]) + 0.3
    return rng.normal(size=(legs, 3)) * 3.0, normal, rng.normal(size=(legs, 3))


def test_build_gives_the_sole_and_the_ankle_offset_in_the_foot_frame():
    model, points, _ = _model()
    # The frame's origin is on the rest ground under the sole's centre; up is +Z, forward the heading.
    np.testing.assert_allclose(model.rest_frame[0], [[0, 1, 0], [-1, 0, 0], [0, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(model.rest_origin[0], [0.09, -0.0375, 0.0], atol=1e-12)
    np.testing.assert_allclose(model.ankle[0], [-0.0575, 0.01, 0.1], atol=1e-12)  # behind the sole's centre
    assert model.ankle[1][0] < 0 and model.ankle[1][2] == pytest.approx(0.04)  # the paw's ankle behind, up
    np.testing.assert_allclose(model.sole[..., 2].min(axis=1), 0.0, atol=1e-12)
    np.testing.assert_allclose(model.lengths, np.linalg.norm(np.diff(points, axis=1), axis=-1), atol=1e-12)
    # The toe line is the front-most point on the ground: the human's toe tip, the hoof's tip.
    np.testing.assert_allclose(model.toe[0], [0.1225, 0.01, 0.0], atol=1e-12)
    np.testing.assert_allclose(model.toe[2], [0.02, 0.0, 0.0], atol=1e-12)


def test_laid_at_rest_gives_the_rest_pose_back_and_a_turned_heading_turns_the_foot():
    model, points, sole = _model()
    up = np.tile([0.0, 0.0, 1.0], (3, 1))
    ankle, heads, tails, laid_sole = foot.lay(model, model.rest_origin, up, model.rest_frame[..., 0])
    np.testing.assert_allclose(ankle, points[:, 0], atol=1e-12)
    np.testing.assert_allclose(heads, points[:, :-1], atol=1e-12)
    np.testing.assert_allclose(tails, points[:, 1:], atol=1e-12)
    np.testing.assert_allclose(laid_sole, sole, atol=1e-12)
    # A quarter turn of the heading about the normal turns every point a quarter turn about the foothold.
    turn = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    heading = model.rest_frame[..., 0] @ turn.T
    _, _, turned, _ = foot.lay(model, model.rest_origin, up, heading)
    expected = (points[:, 1:] - model.rest_origin[:, None]) @ turn.T + model.rest_origin[:, None]
    np.testing.assert_allclose(turned, expected, atol=1e-12)


def test_laid_on_any_surface_keeps_the_rest_shape_and_puts_the_sole_on_the_plane_along_the_normal():
    rng = np.random.default_rng(3)
    legs = 60
    base, points, sole = _model()
    picks = rng.integers(0, 3, size=legs)
    model = foot.build(points[picks], sole[picks], forward=base.rest_frame[picks, :, 0])
    foothold, normal, heading = _random_surfaces(rng, legs)
    ankle, heads, tails, laid_sole = foot.lay(model, foothold, normal, heading)
    laid = np.concatenate([ankle[:, None], tails], axis=1)
    np.testing.assert_allclose(_distances(laid), _distances(points[picks]), atol=1e-12)  # rigid: shape, lengths
    np.testing.assert_allclose(heads, laid[:, :-1], atol=0)
    unit = normal / np.linalg.norm(normal, axis=1, keepdims=True)
    heights = np.einsum("lsk,lk->ls", laid_sole - foothold[:, None], unit)
    np.testing.assert_allclose(heights, model.sole[..., 2], atol=1e-12)  # rest heights above the plane
    np.testing.assert_allclose(heights.min(axis=1), 0.0, atol=1e-12)  # the lowest sole point on it
    # The foot heads along the given heading projected onto the surface.
    frame_forward = heading - np.sum(heading * unit, axis=1, keepdims=True) * unit
    frame_forward /= np.linalg.norm(frame_forward, axis=1, keepdims=True)
    along = np.einsum("lk,lk->l", ankle - foothold, frame_forward)
    np.testing.assert_allclose(along, model.ankle[:, 0], atol=1e-12)


def test_toe_off_turns_about_the_planted_toes_heel_first_and_the_foot_lands_flat():
    model, points, _ = _model()
    up = np.tile([0.0, 0.0, 1.0], (3, 1))
    heading = model.rest_frame[..., 0]
    progress = np.linspace(0.0, 1.0, 101)
    pitches = foot.roll_pitch(progress)
    assert pitches[0] == 0.0 and pitches[-1] == 0.0
    assert np.all(pitches[progress >= foot.FLAT] == 0.0)  # flat before the landing
    rising = progress <= foot.TOE_OFF
    assert np.all(np.diff(pitches[rising]) > 0)  # the heel rises first
    assert pitches.max() == pytest.approx(foot.ROLL_ANGLE)
    assert np.array_equal(foot.toe_planted(progress), rising)
    flat = foot.lay(model, model.rest_origin, up, heading)
    toe_world = model.rest_origin + np.einsum("lck,lk->lc", model.rest_frame, model.toe)
    previous_heel = None
    for p, pitch in zip(progress, pitches, strict=True):
        ankle, _, tails, sole = foot.lay(model, model.rest_origin, up, heading, pitch=np.full(3, pitch))
        laid = np.concatenate([ankle[:, None], tails], axis=1)
        np.testing.assert_allclose(_distances(laid), _distances(points), atol=1e-12)
        # The toes (the front sole points on the ground) do not move at all: the human's toe tip, the paw,
        # the hoof's tip.
        np.testing.assert_allclose(sole[0, 2], HUMAN_SOLE[2], atol=1e-12)
        np.testing.assert_allclose(sole[1], PAW_SOLE, atol=1e-12)
        np.testing.assert_allclose(sole[2, 0], HOOF_SOLE[0], atol=1e-12)
        np.testing.assert_allclose(sole[[0, 1, 2], [2, 0, 0]], toe_world, atol=1e-12)
        if p <= foot.TOE_OFF:
            heel = sole[0, 0, 2]
            assert previous_heel is None or heel > previous_heel
            previous_heel = heel
            assert sole[..., 2].min() >= -1e-12  # nothing goes under the ground while rolling
    for got, want in zip(foot.lay(model, model.rest_origin, up, heading, pitch=np.zeros(3)), flat, strict=True):
        np.testing.assert_allclose(got, want, atol=1e-15)  # lands flat: the rest pose


def test_toes_side_by_side_all_stay_put():
    points = np.array([[[0.0, 0.0, 0.1], [0.0, 0.1, 0.0]]])
    # Two toes on the ground side by side, a heel, and a third toe 2 mm up (within the 3 mm of a toe).
    sole = np.array([[[0.03, 0.1, 0.0], [-0.03, 0.1, 0.0], [0.0, -0.02, 0.0], [0.01, 0.1, 0.002]]])
    model = foot.build(points, sole)
    for pitch in (0.1, foot.ROLL_ANGLE):
        _, _, _, laid = foot.lay(model, model.rest_origin, np.array([[0.0, 0.0, 1.0]]), np.array([[0.0, 1.0, 0.0]]),
                                 pitch=np.array([pitch]))
        np.testing.assert_allclose(laid[0, :2], sole[0, :2], atol=1e-12)
        assert laid[0, 2, 2] > 0.1 * np.sin(pitch)  # the heel is up
        # The raised toe turns about the toe line by its height: well under a millimetre here.
        assert np.linalg.norm(laid[0, 3] - sole[0, 3]) <= 0.002 * 2 * np.sin(pitch / 2) + 1e-12


def test_the_roll_stops_before_a_raised_front_goes_below_its_rest_height_or_the_ground():
    # A hoof whose tip is 2 cm up, 3 cm in front of the sole's front: rolling 30 degrees about the toe
    # line would put it 3 mm under the ground.
    points = np.array([[[0.0, 0.0, 0.2], [0.0, 0.05, 0.1], [0.0, 0.12, 0.02]], HOOF_POINTS])
    sole = np.array([[[0.0, 0.09, 0.0], [0.0, 0.05, 0.0]], HOOF_SOLE[:2]])
    model = foot.build(points, sole)
    assert 0.0 < model.max_pitch[0] < np.radians(10.0)
    assert model.max_pitch[1] >= foot.ROLL_ANGLE  # nothing in front of the hoof's tip: the whole roll
    up, heading = np.tile([0.0, 0.0, 1.0], (2, 1)), np.tile([0.0, 1.0, 0.0], (2, 1))
    for pitch in np.linspace(0.0, foot.ROLL_ANGLE, 31):
        ankle, _, tails, laid = foot.lay(model, model.rest_origin, up, heading, pitch=np.full(2, pitch))
        every = np.concatenate([ankle[:, None], tails, laid], axis=1)
        rest = np.concatenate([points, sole], axis=1)
        assert every[..., 2].min() >= -1e-12
        ahead = rest[..., 1] > 0.09 + 1e-9
        assert np.all(every[..., 2][ahead] >= rest[..., 2][ahead] - foot.TOE_TOLERANCE - 1e-12)
        np.testing.assert_allclose(laid[:, 0], sole[:, 0], atol=1e-12)  # the toes stay put
    np.testing.assert_allclose(tails[0, 1, 2], 0.02 - foot.TOE_TOLERANCE, atol=1e-12)  # stopped at the limit
    assert tails[1, 1, 2] == pytest.approx(0.0, abs=1e-12) and ankle[1, 2] > 0.2  # the other rolled fully


def test_a_foot_hung_from_its_ankle_is_the_rest_foot_turned_and_moved_rigidly():
    rng = np.random.default_rng(5)
    model, points, sole = _model()
    foothold, normal, heading = _random_surfaces(rng, 3)
    frame = foot.frames(model, normal, heading)
    for pitch in (None, np.array([0.0, 0.3, foot.ROLL_ANGLE])):
        ankle, _, tails, laid_sole = foot.lay(model, foothold, normal, heading, pitch=pitch)
        rotation, hung_tails, hung_sole = foot.hang(model, ankle, frame, pitch=pitch)
        np.testing.assert_allclose(hung_tails, tails, atol=1e-12)
        np.testing.assert_allclose(hung_sole, laid_sole, atol=1e-12)
        np.testing.assert_allclose(rotation @ np.swapaxes(rotation, -1, -2), np.broadcast_to(np.eye(3), (3, 3, 3)),
                                   atol=1e-12)
        np.testing.assert_allclose(np.linalg.det(rotation), 1.0, atol=1e-12)
        # The rotation carries every rest vector of the foot onto the hung foot's.
        rest = np.einsum("lij,lpj->lpi", rotation, points[:, 1:] - points[:, :1]) + ankle[:, None]
        np.testing.assert_allclose(rest, hung_tails, atol=1e-12)
        offset = foot.ankle_offset(model, frame, pitch)
        origin = ankle - offset
        heights = np.einsum("lsk,lk->ls", laid_sole - origin[:, None], frame[..., 2])
        if pitch is None:
            np.testing.assert_allclose(origin, foothold, atol=1e-12)  # the sole's centre on the foothold
            np.testing.assert_allclose(heights.min(axis=1), 0.0, atol=1e-12)


def test_frames_between_lift_off_and_landing_and_the_swing_waits_for_the_toe_off():
    rng = np.random.default_rng(8)
    model, _, _ = _model()
    _, n0, f0 = _random_surfaces(rng, 3)
    _, n1, f1 = _random_surfaces(rng, 3)
    a, b = foot.frames(model, n0, f0), foot.frames(model, n1, f1)
    np.testing.assert_allclose(foot.blend(a, b, np.zeros(3)), a, atol=1e-12)
    np.testing.assert_allclose(foot.blend(a, b, np.ones(3)), b, atol=1e-12)
    previous = a
    for t in np.linspace(0.0, 1.0, 21):
        m = foot.blend(a, b, np.full(3, t))
        np.testing.assert_allclose(np.swapaxes(m, -1, -2) @ m, np.broadcast_to(np.eye(3), (3, 3, 3)), atol=1e-12)
        assert np.all(np.einsum("lij,lij->l", m, previous) > 3.0 - 0.5)  # small turns, no flips
        previous = m
    progress = np.linspace(0.0, 1.0, 41)
    travel, pitch = foot.swing_phase(progress)
    assert np.all(travel[progress <= foot.TOE_OFF] == 0.0) and travel[-1] == 1.0
    assert np.all(np.diff(travel) >= 0.0) and np.all(np.diff(travel[progress > foot.TOE_OFF]) > 0.0)
    np.testing.assert_array_equal(pitch, foot.roll_pitch(progress))


def test_padding_a_short_foot_changes_nothing():
    one_bone = np.array([[[0.0, 0.0, 0.04], [0.0, 0.13, 0.0]]])
    sole = np.array([[[0.0, 0.13, 0.0]]])
    alone = foot.build(one_bone, sole)
    padded = foot.build(np.concatenate([one_bone, one_bone[:, -1:], one_bone[:, -1:]], axis=1),
                        np.repeat(sole, 4, axis=1))
    args = (np.array([[1.0, 2.0, 0.5]]), np.array([[0.2, 0.1, 1.0]]), np.array([[0.3, 1.0, 0.0]]))
    a = foot.lay(alone, *args, pitch=np.array([0.2]))
    b = foot.lay(padded, *args, pitch=np.array([0.2]))
    np.testing.assert_allclose(b[0], a[0], atol=1e-15)
    np.testing.assert_allclose(b[2][:, :1], a[2], atol=1e-15)
    np.testing.assert_allclose(b[2][:, 1:], np.repeat(a[2][:, -1:], 2, axis=1), atol=1e-15)


def test_degenerate_input_gives_finite_feet_with_their_lengths():
    bad = [np.nan, np.inf, -np.inf, 0.0, 1e300]
    points = np.array([HUMAN_POINTS, np.zeros((3, 3)), HOOF_POINTS, HUMAN_POINTS, HUMAN_POINTS])
    points[3, 1] = [np.nan, 0.0, 0.0]  # a non-finite rest point
    sole = np.array([HUMAN_SOLE, np.zeros((4, 3)), HOOF_SOLE, HUMAN_SOLE, HUMAN_SOLE])
    rest_ups = np.array([[0, 0, 1.0], [0, 0, 0.0], [np.nan, 0, 1], [0, 0, 1], [0, 0, 1]])
    rest_forwards = np.array([[0, 0, 1.0], [0, 0, 0.0], [0, 1, 0], [np.inf, 0, 0], [0, -1, 0]])
    model = foot.build(points, sole, up=rest_ups, forward=rest_forwards)
    for array in (model.points, model.sole, model.toe, model.rest_frame, model.rest_origin):
        assert np.isfinite(array).all()
    np.testing.assert_allclose(np.einsum("lki,lkj->lij", model.rest_frame, model.rest_frame),
                               np.broadcast_to(np.eye(3), (5, 3, 3)), atol=1e-12)
    assert np.all(model.lengths[1] == 0.0)  # zero-length bones stay zero
    normals = np.array([[0, 0, 0.0], [np.nan, 0, 1], [0, 0, 1e-300], [1, 0, 0], [0, 0, 1]])
    headings = np.array([[0, 0, 1.0], [0, 0, 0.0], [np.nan, 1, 0], [1, 0, 0], [0, 0, -5]])
    footholds = np.array([[np.inf, 0, 0], [0, np.nan, 0], [1, 2, 3], [0, 0, 0], [1e300, 0, 0]])
    for value in bad:
        pitch = np.full(5, value)
        out = foot.lay(model, footholds, normals, headings, pitch=pitch)
        for array in out:
            assert np.isfinite(array).all()
        laid = np.concatenate([out[0][:, None], out[2]], axis=1)
        finite = np.isfinite(value) and abs(value) < 1e10
        if finite:
            np.testing.assert_allclose(_distances(laid)[[1, 2, 4]], _distances(model.points)[[1, 2, 4]], atol=1e-9)
    assert np.isfinite(foot.roll_pitch(np.array(bad))).all()
    assert all(np.isfinite(x).all() for x in foot.swing_phase(np.array(bad)))
    frame = foot.frames(model, normals, headings)
    for pitch in (None, np.full(5, np.nan)):
        for array in foot.hang(model, footholds, frame, pitch=pitch):
            assert np.isfinite(array[[1, 2, 3]]).all()  # (the inf / 1e300 footholds stay what they are)
    blended = foot.blend(frame, np.full((5, 3, 3), np.nan), np.array([0.0, 0.5, 1.0, np.nan, np.inf]))
    assert np.isfinite(blended).all()
    assert np.isfinite(foot.roll_pitch(np.array([0.5]), angle=np.nan)).all()


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError):
        foot.build(np.zeros((2, 5, 3)), np.zeros((2, 1, 3)))  # four bones
    with pytest.raises(ValueError):
        foot.build(np.zeros((2, 2, 3)), np.zeros((2, 0, 3)))  # no sole


def _rig_feet():
    # Leg 0 and 2 have feet (a human foot facing -Y, a one-bone paw facing +Y), leg 1 none.
    return foot.rig_feet([(HUMAN_POINTS, HUMAN_SOLE), None, (PAW_POINTS[:2], PAW_SOLE[:1])])


def test_rig_feet_pads_the_feet_and_heads_each_along_its_own_rest_direction():
    feet = _rig_feet()
    assert foot.rig_feet([None, None]) is None
    assert feet.bones.tolist() == [2, 0, 1] and feet.row.tolist() == [0, -1, 1] and feet.legs.tolist() == [0, 2]
    np.testing.assert_allclose(feet.model.rest_frame[:, :, 0], [[0, -1, 0], [0, 1, 0]], atol=1e-12)
    np.testing.assert_allclose(feet.height, [0.1, 0.0, 0.04], atol=1e-12)
    np.testing.assert_allclose(feet.model.lengths[1], [np.linalg.norm(PAW_POINTS[1] - PAW_POINTS[0]), 0.0])


def test_landing_puts_the_ankle_over_the_foothold_as_at_rest_and_turns_with_the_body():
    feet = _rig_feet()
    legs = np.array([0, 2])
    up = np.tile([0.0, 0.0, 1.0], (2, 1))
    ankles, frames = foot.landing(feet, legs, feet.model.rest_origin, up, np.eye(3))
    np.testing.assert_allclose(ankles, [HUMAN_POINTS[0], PAW_POINTS[0]], atol=1e-12)
    np.testing.assert_allclose(frames, feet.model.rest_frame, atol=1e-12)
    # A body turned a quarter about Z turns the ankle's offset from the foothold with it.
    turn = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    turned, _ = foot.landing(feet, legs, np.zeros((2, 3)), up, turn)
    np.testing.assert_allclose(turned, (np.array([HUMAN_POINTS[0], PAW_POINTS[0]]) - feet.model.rest_origin) @ turn.T,
                               atol=1e-12)
    # One rotation per leg: each foot heads with its own (where the body will head when it lands).
    each, _ = foot.landing(feet, legs, np.zeros((2, 3)), up, np.stack([turn, np.eye(3)]))
    np.testing.assert_allclose(each[0], turned[0], atol=1e-12)
    np.testing.assert_allclose(each[1], PAW_POINTS[0] - feet.model.rest_origin[1], atol=1e-12)


def _laid_at_rest():
    """The two feet of ``_rig_feet`` laid as at rest: (feet, legs, model, ankles, frames, the toes' points)."""
    feet = _rig_feet()
    legs = np.array([0, 2])
    model = feet.rows(legs)
    ankle, frame = foot.landing(feet, legs, model.rest_origin, np.tile([0.0, 0.0, 1.0], (2, 1)), np.eye(3))
    return feet, legs, model, ankle, frame, model.rest_origin + np.einsum("lck,lk->lc", model.rest_frame, model.toe)


def test_a_foot_in_the_air_rolls_about_its_planted_toes_then_turns_to_its_landing_frame():
    feet, legs, model, start, lift, toe_rest = _laid_at_rest()
    tilted = np.tile([0.3, 0.0, 1.0], (2, 1))
    _, land = foot.landing(feet, legs, model.rest_origin + [0.0, 0.3, 0.0], tilted, np.eye(3))
    for p in np.linspace(0.0, 1.0, 41):
        progress = np.full(2, p)
        travel, frame, pitch = foot.in_air(feet, legs, progress, lift, land)
        roll = foot.roll_offset(feet, legs, frame, pitch)
        rotation, _, sole = foot.hang(model, start + roll, frame, pitch)
        if p < 1.0:
            np.testing.assert_array_equal(pitch, foot.swing_phase(progress)[1])
        if p <= foot.TOE_OFF:
            assert np.all(travel == 0.0)
            np.testing.assert_allclose(frame, lift, atol=0)
            np.testing.assert_allclose(sole[[0, 1], [2, 0]], toe_rest, atol=1e-12)  # the toes stay put
        if p >= foot.FLAT:
            np.testing.assert_allclose(roll, 0.0, atol=1e-12)  # flat again before it lands
        # ``rotations`` turns the rest foot as ``hang`` does; the leg without a foot is not turned.
        everything = np.full(3, p)
        every_lift = np.stack([lift[0], np.eye(3), lift[1]])
        every_land = np.stack([land[0], np.eye(3), land[1]])
        turned = foot.rotations(feet, everything, every_lift, every_land, np.array([pitch[0], 0.0, pitch[1]]))
        np.testing.assert_allclose(turned[[0, 2]], rotation if p < 1.0 else foot.hang(model, start, land)[0],
                                   atol=1e-12)
        np.testing.assert_array_equal(turned[1], np.eye(3))
    np.testing.assert_allclose(foot.in_air(feet, legs, np.ones(2), lift, land)[1], land, atol=1e-12)


def test_a_planted_foot_left_behind_rises_onto_its_toes_just_enough_for_its_leg_to_reach():
    feet, legs, model, ankle, frame, toe = _laid_at_rest()
    hips = ankle + [0.0, 0.0, 0.5]  # straight above the ankles: 0.5 m
    np.testing.assert_array_equal(foot.stretch_pitch(feet, legs, frame, ankle, hips, np.full(2, 0.6)), 0.0)
    for reach in (0.495, 0.49, 0.47):
        pitch = foot.stretch_pitch(feet, legs, frame, ankle, hips, np.full(2, reach))
        assert np.all(pitch > 0.0)
        rolled = ankle + foot.roll_offset(feet, legs, frame, pitch)
        reached = np.linalg.norm(rolled - hips, axis=1)
        at_most = pitch >= model.max_pitch - 1e-12
        np.testing.assert_allclose(reached[~at_most], reach, atol=1e-9)  # just enough
        _, _, sole = foot.hang(model, rolled, frame, pitch)
        np.testing.assert_allclose(sole[[0, 1], [2, 0]], toe, atol=1e-12)  # on its toes, where they were
    # A hip that moved on ahead: the least roll, whatever the side it is on; degenerate input stays finite.
    ahead = foot.stretch_pitch(feet, legs, frame, ankle, ankle + [0.0, 0.3, 0.45], np.full(2, 0.5))
    assert np.all((ahead >= 0.0) & (ahead <= model.max_pitch))
    bad = foot.stretch_pitch(feet, legs, frame, np.full((2, 3), np.nan), np.full((2, 3), np.inf), np.full(2, np.nan))
    assert np.isfinite(bad).all()


def test_a_roll_never_leaves_a_touching_sole_point_moved_along_the_ground():
    """``unslipped``: a cat-like paw (knuckles 6 mm over its toe tips, 9 mm behind them, both sole points) rolled
    a little moves its knuckles along the ground while they still touch; the roll is moved up past those rolls (or
    down, past ``max_pitch``), so every sole point has either moved at most ``SLIP`` along or risen more than
    ``TOUCH``. A sole lying flat (the human foot's, the hoof's) has no such rolls: their pitch is kept."""
    points = np.array([[[0.0, -0.06, 0.05], [0.0, -0.009, 0.006], [0.0, 0.0, 0.0]], HOOF_POINTS])
    sole = np.array([[[0.0, -0.009, 0.006], [0.003, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, -0.009, 0.006]],
                     HOOF_SOLE])
    model = foot.build(points, sole)
    flat, _, _ = _model()
    assert np.isfinite(model.slip[0, 0]).all() and np.isinf(model.slip[1]).all() and np.isinf(flat.slip).all()
    up, heading = np.tile([0.0, 0.0, 1.0], (2, 1)), np.tile([0.0, 1.0, 0.0], (2, 1))
    moved = 0
    for pitch in np.linspace(0.0, model.max_pitch[0], 200):
        kept = foot.unslipped(model, np.full(2, pitch))
        assert kept[1] == pitch and 0.0 <= kept[0] <= model.max_pitch[0]
        moved += kept[0] != pitch
        laid = foot.lay(model, model.rest_origin, up, heading, pitch=kept)[3]
        d = laid[0] - sole[0]
        assert np.all((np.abs(d[:, 1]) <= foot.SLIP + 1e-12) | (d[:, 2] > foot.TOUCH)), pitch
        raw = foot.lay(model, model.rest_origin, up, heading, pitch=np.full(2, pitch))[3][0] - sole[0]
        slid = (np.abs(raw[:, 1]) > 0.002) & (raw[:, 2] < 0.003)
        assert not slid.any() or kept[0] != pitch  # (unmoved, the knuckles slid 2 mm while touching)
    assert moved > 20
    np.testing.assert_array_equal(foot.unslipped(flat, np.array([0.1, 0.2, 0.3])), [0.1, 0.2, 0.3])
