"""Whole walks on synthetic ground: the product's guarantees, measured with core.metrics."""

import dataclasses

import numpy as np
import pytest
import rigs

from procedural_legs.core import fabrik, metrics, terrain, walker
from procedural_legs.core import transforms as tf

DT = 1 / 30
GROUNDS = {
    "flat": terrain.flat(),
    "slope": terrain.slope(np.radians(12), (0, 1)),
    "steps": terrain.steps(0.08, 0.45, (0, 1), start=0.6),
    "noise": terrain.noise(0.06, 1.5, seed=2),
}


def _walk(cfg, ground, mats):
    states = walker.simulate(cfg, mats, DT, ground)
    return states, metrics.measure(states, cfg, ground)


def _check_walk(cfg, states, m, *, stable=True):
    s = m.summary()
    assert s["slide_max"] == 0.0  # planted feet are bit-identical frame to frame
    assert s["penetration_max"] <= 1e-6
    assert s["landing_error_max"] <= 1e-6
    assert s["all_legs_up_frames"] == 0
    assert s["airborne_max"] <= cfg.gait_params.max_airborne
    assert s["segment_error_max"] < 1e-9
    assert s["overstretched_frames"] == 0  # no planted foot beyond its chain's length
    assert s["unsolved_planted"] == 0  # every planted chain's tip on its foothold (IK SOLVED)
    if stable:
        assert s["unstable_frames"] == 0
    # footholds within the chain's length of the hip when they land
    for a, b in zip(states[:-1], states[1:], strict=True):
        landed = a.airborne & b.planted
        if landed.any():
            hips = b.joints[landed, 0]
            assert (np.linalg.norm(b.feet[landed] - hips, axis=1) <= cfg.total_length[landed] + 1e-9).all()
    for st in states:
        assert np.isfinite(st.joints).all()
    return s


@pytest.mark.parametrize("gait", ["ADAPTIVE", "TRIPOD"])
@pytest.mark.parametrize("ground_name", list(GROUNDS))
def test_straight_walk(ground_name, gait):
    g = GROUNDS[ground_name]
    cfg = rigs.hexapod(gait)
    mats = rigs.terrain_following(rigs.straight_path(300, 0.3, DT), g.height_at)
    states, m = _walk(cfg, g, mats)
    s = _check_walk(cfg, states, m)
    assert s["steps_min"] >= 8 and s["steps_max"] - s["steps_min"] <= 2
    # the feet came along: every foot is near its rest point at the end
    rest = tf.apply(mats[-1], cfg.rest)
    assert (np.linalg.norm(tf.horizontal(rest - states[-1].feet), axis=1) < 2.5 * cfg.reach).all()
    if ground_name == "flat":
        assert (states[-1].body_matrix == mats[-1]).all()  # nothing to correct on flat ground


def test_turning_in_place_steps_instead_of_twisting():
    cfg = rigs.hexapod()
    mats = rigs.turn_path(300, 0.8, DT)
    states, m = _walk(cfg, terrain.flat(), mats)
    s = _check_walk(cfg, states, m)
    assert s["steps_min"] >= 8 and s["steps_max"] - s["steps_min"] <= 3
    rest = tf.apply(mats[-1], cfg.rest)
    # no leg left twisted behind: every foot within reach (plus a swing's travel) of its rest point
    assert (np.linalg.norm(tf.horizontal(rest - states[-1].feet), axis=1) < 2.0 * cfg.reach).all()


@pytest.mark.parametrize("gait", ["ADAPTIVE", "TRIPOD", "WAVE"])
def test_stop_and_go_settles_with_zero_motion(gait):
    cfg = rigs.hexapod(gait)
    mats = rigs.stop_and_go([(75, 0.3), (120, 0.0), (75, 0.3), (120, 0.0)], DT)
    states, m = _walk(cfg, terrain.flat(), mats)
    _check_walk(cfg, states, m)
    for stop in (75, 270):
        standing = states[stop + 60: stop + 120]  # settled within 2 s of stopping
        first = standing[0]
        assert first.planted.all()
        rest = tf.apply(mats[stop + 60], cfg.rest)
        assert (np.linalg.norm(tf.horizontal(rest - first.feet), axis=1)
                <= cfg.settle_threshold * cfg.reach + 1e-9).all()
        for st in standing[1:]:
            assert (st.steps == first.steps).all()
            assert st.feet.tobytes() == first.feet.tobytes()
            assert st.joints.tobytes() == first.joints.tobytes()
            assert st.body_matrix.tobytes() == first.body_matrix.tobytes()
            assert st.phase == first.phase and st.cycle == first.cycle
    assert states[-1].steps.sum() > states[200].steps.sum()  # it walked again


def test_deterministic_and_input_state_untouched():
    cfg = rigs.hexapod()
    g = GROUNDS["noise"]
    mats = rigs.terrain_following(rigs.circle_path(120, 0.3, 1.5, DT), g.height_at)
    a = walker.simulate(cfg, mats, DT, g)
    b = walker.simulate(cfg, mats, DT, g)
    assert all(x.equals(y) for x, y in zip(a, b, strict=True))
    s = a[60]
    snapshot = s.copy()
    v, w = walker.velocities(mats[60:62], DT)
    nxt = walker.step(cfg, s, walker.BodyInput(mats[61], v[1], w[1]), DT, g)
    assert s.equals(snapshot)
    assert nxt.equals(a[61])
    with pytest.raises(ValueError):
        s.feet[0, 0] = 1.0  # state arrays are read-only
    c = s.copy()
    assert c.equals(s) and c.feet is not s.feet


def test_state_size():
    cfg = rigs.hexapod()
    s = walker.init_state(cfg, rigs.body(), terrain.flat())
    assert s.bytes_per_leg == 233.0  # 3-bone legs: documented in WalkerState
    assert s.nbytes == 6 * 233 + 200
    assert s.nbytes < 2048


def test_body_weight_zero_leaves_the_body_exactly_as_animated():
    cfg = rigs.hexapod(height_weight=0.0, tilt_weight=0.0)
    g = GROUNDS["noise"]
    mats = rigs.straight_path(150, 0.3, DT)
    states = walker.simulate(cfg, mats, DT, g)
    for st, mat in zip(states, mats, strict=True):
        assert st.body_matrix.tobytes() == mat.tobytes()


def test_body_follows_the_slope():
    angle = np.radians(12)
    g = terrain.slope(angle, (0, 1))
    cfg = rigs.hexapod(smoothing=0.05)
    mats = rigs.terrain_following(rigs.straight_path(200, 0.2, DT), g.height_at)
    states = walker.simulate(cfg, mats, DT, g)
    up = states[-1].body_matrix[:3, 2]
    tilt = np.arccos(np.clip(up[2], -1, 1))
    assert tilt == pytest.approx(angle, abs=np.radians(2.5))
    assert up[1] < 0  # leaning into the slope rising along +y


def test_feet_never_land_in_a_hole_or_on_a_wall():
    # two platforms with a 0.2 m gap, and a tall wall block on the right
    plat = terrain.boxes([[-5, -5, -1], [-5, 0.9, -1]], [[5, 0.7, 0.0], [5, 10, 0.0]])
    wall = terrain.box((0.45, 1.6, 0.3), (0.1, 0.3, 0.6))
    g = terrain.union(plat, wall)
    cfg = rigs.hexapod()
    mats = rigs.straight_path(240, 0.25, DT)
    states, m = _walk(cfg, g, mats)
    _check_walk(cfg, states, m, stable=False)
    for a, b in zip(states[:-1], states[1:], strict=True):
        landed = a.airborne & b.planted
        for p in b.feet[landed]:
            assert not (0.7 < p[1] < 0.9)  # not in the gap
            assert np.isfinite(g.height_at(p[None, :2]))[0]
        assert (b.normals[landed, 2] >= np.cos(cfg.slope_limit) - 1e-12).all()
    assert states[-1].steps.min() > 4


def test_steps_over_an_obstacle_without_touching_it():
    g = terrain.union(terrain.flat(), terrain.box((0.0, 1.0, 0.05), (2.0, 0.12, 0.1)))
    cfg = rigs.hexapod()
    mats = rigs.straight_path(200, 0.3, DT)
    states, m = _walk(cfg, g, mats)
    s = _check_walk(cfg, states, m, stable=False)
    assert s["penetration_max"] <= 1e-6  # swings (not only landings) stay above the box
    over = [st.feet[:, 1].max() for st in states]
    assert max(over) > 1.2  # the front feet got past it


def test_unreachable_ground_keeps_the_foot_planted():
    cfg = rigs.hexapod()
    g = terrain.flat()
    mats = rigs.straight_path(40, 0.3, DT)
    states = walker.simulate(cfg, mats, DT, g)
    # then the ground vanishes: feet stay where they are, nothing lifts into the void
    nothing = terrain.boxes(np.zeros((0, 3)), np.zeros((0, 3)))
    more = walker.simulate(cfg, rigs.straight_path(40, 0.3, DT, start=(0.0, 0.4)), DT, nothing,
                           state=states[-1])
    assert all(np.isfinite(st.swing_target).all() and np.isfinite(st.joints).all() for st in more)
    planted_before = states[-1].planted
    for st in more:
        keep = planted_before & st.planted & (st.steps == states[-1].steps)
        assert (st.feet[keep] == states[-1].feet[keep]).all()
    assert (more[-1].steps == states[-1].steps).all()


def test_mixed_joint_counts_and_poles():
    legs = rigs.hexapod_legs()
    legs[0] = dataclasses.replace(legs[0], joints=np.asarray(legs[0].joints)[[0, 2, 3]])  # 2-bone leg
    legs[1] = dataclasses.replace(legs[1], pole=(1.0, 0.25, 0.5))
    cfg = walker.WalkerConfig.from_legs(legs)
    assert cfg.joint_counts.tolist() == [3, 4, 4, 4, 4, 4]
    states, m = _walk(cfg, terrain.flat(), rigs.straight_path(150, 0.3, DT))
    _check_walk(cfg, states, m)
    assert (states[-1].joints[0, 2] == states[-1].joints[0, 3]).all()  # padded joint rides on the tip
    assert set(np.unique([st.ik_status for st in states])) <= {int(x) for x in fabrik.Status}


@pytest.mark.slow
@pytest.mark.parametrize("gait", ["ADAPTIVE", "TRIPOD"])
def test_ten_thousand_frames_keep_rhythm(gait):
    g = GROUNDS["noise"]
    cfg = rigs.hexapod(gait)
    mats = rigs.terrain_following(rigs.circle_path(10_000, 0.3, 2.5, DT), g.height_at)
    states, m = _walk(cfg, g, mats)
    s = _check_walk(cfg, states, m)
    steps = m.steps
    assert steps.min() > 200
    if gait == "TRIPOD":
        # the two tripods still alternate at the end: in the last 300 frames, legs in the air together
        # always belong to one tripod, and every leg of a tripod lifted on the same frame
        groups = (cfg.phase_offsets == 0.5)
        for st in states[-300:]:
            air = st.airborne
            assert not (air & groups).any() or not (air & ~groups).any()
        lifts = np.array([b.steps - a.steps for a, b in zip(states[-300:-1], states[-299:], strict=True)])
        for row in lifts[lifts.any(axis=1)]:
            assert row[groups].all() != row[~groups].all()
            assert row[groups].all() or row[~groups].all()
        assert steps.max() - steps.min() <= 2
    else:
        # adaptive: no leg starves or hogs the steps, and no drift into lockstep (never more than
        # max_airborne, and lifts stay spread over frames)
        # legs on the outside of the turn travel further: compare steps per metre their rest points moved
        rest = np.array([tf.apply(mat, cfg.rest) for mat in mats])
        travelled = np.linalg.norm(np.diff(rest[..., :2], axis=0), axis=2).sum(axis=0)
        rate = steps / travelled
        assert rate.max() / rate.min() < 1.15, (steps, travelled)
        lifts = np.array([b.steps - a.steps for a, b in zip(states[:-1], states[1:], strict=True)])
        late = lifts[-3000:]
        assert late.sum(axis=1).max() <= 2
        assert s["stability_min"] > 0


def _inside(points, lo, hi, eps=1e-9):
    return np.all((points > np.asarray(lo) + eps) & (points < np.asarray(hi) - eps), axis=-1)


def test_feet_never_inside_a_tall_wall_beside_the_walk():
    # A wall taller than the rays start (ray_height = leg length) whose inner face is 2 cm inside the right
    # feet's rest points: a plain down-cast from inside it would find the floor in the wall. The walker's
    # cast from the hip along the leg finds the wall and puts the foot in front of it.
    lo, hi = (0.40, -5.0, -0.5), (0.60, 10.0, 1.2)
    g = terrain.union(terrain.flat(), terrain.boxes([lo], [hi]))
    cfg = rigs.hexapod()
    assert cfg.ray_height < hi[2]
    mats = rigs.straight_path(180, 0.3, DT)
    states, m = _walk(cfg, g, mats)
    s = _check_walk(cfg, states, m, stable=False)
    assert s["steps_min"] >= 5
    for st in states:  # planted or in the air, no foot is ever inside the wall
        assert not _inside(st.feet, lo, hi).any()
    right = [1, 3, 5]
    for st in states[1:]:
        planted = st.planted[right]
        assert (st.feet[right][planted, 0] <= lo[0] - cfg.wall_margin + 1e-9).all()
    # the straight-down casts alone put the feet inside it
    plain = dataclasses.replace(cfg, ledge_search=False)
    assert _inside(walker.simulate(plain, mats[:30], DT, g)[-1].feet, lo, hi).any()


@pytest.mark.parametrize("beyond", ["cliff", "too_steep"])
def test_a_foot_finds_the_ledge_top_when_its_rest_point_has_no_footing(beyond):
    # The walk runs along the edge of a platform (top z = 0, edge at x = 0.36); the right feet rest at
    # x = 0.42, beyond it: over a drop deeper than the rays reach, or on a 60 degree rise (steeper than the
    # 50 degree slope limit). Searching inward from the planned foothold finds the ledge top.
    edge = 0.36
    platform = terrain.boxes([[-5.0, -5.0, -1.0]], [[edge, 10.0, 0.0]])
    if beyond == "cliff":
        g = platform
    else:
        g = terrain.union(platform, terrain.slope(np.radians(60.0), (1.0, 0.0), z=-np.tan(np.radians(60.0)) * edge))
    cfg = rigs.hexapod()
    mats = rigs.straight_path(180, 0.3, DT)
    states, m = _walk(cfg, g, mats)
    _check_walk(cfg, states, m, stable=False)
    right = [1, 3, 5]
    assert (states[-1].steps[right] >= 5).all()  # the right legs keep walking, on the ledge
    for st in states:
        feet = st.feet[right][st.planted[right]]
        assert (feet[:, 0] <= edge + 1e-9).all() and (feet[:, 2] == 0.0).all()
        assert (st.normals[st.planted, 2] >= np.cos(cfg.slope_limit) - 1e-12).all()


def _hinge_knees(lo_hi=((-15.0, 15.0), (-20.0, 20.0))):
    """Robot-style hinges on the hexapod: joint 1 (coxa-femur) and joint 2 (the knee) bend about the leg's
    plane normal only, within the given degrees around their rest angles (one-sided knees)."""
    legs = rigs.hexapod_legs()
    limits = fabrik.JointLimits.empty(len(legs), 4)
    for i, leg in enumerate(legs):
        j = np.asarray(leg.joints, dtype=float)
        axis = np.array([0.0, 1.0 if j[-1, 0] > 0 else -1.0, 0.0])  # the leg plane's normal (body space)
        seg = np.diff(j, axis=0)
        for k, (lo, hi) in zip((1, 2), lo_hi, strict=True):
            rest = np.arctan2(np.cross(seg[k - 1], seg[k]) @ axis, seg[k - 1] @ seg[k])
            limits.kind[i, k] = fabrik.LIMIT_HINGE
            limits.axis[i, k] = axis
            limits.min_angle[i, k] = rest + np.radians(lo)
            limits.max_angle[i, k] = rest + np.radians(hi)
    return legs, limits


def _hinge_angle(joints, axes, k):
    p = joints[:, k] - joints[:, k - 1]
    c = joints[:, k + 1] - joints[:, k]
    pn = tf.normalize(p)
    a = tf.normalize(axes[:, k] - np.einsum("ij,ij->i", axes[:, k], pn)[:, None] * pn)  # made normal to the parent
    return np.arctan2(np.einsum("ij,ij->i", np.cross(p, c), a), np.einsum("ij,ij->i", p, c))


@pytest.mark.parametrize("path", ["straight_noise", "circle_flat"])
def test_hinge_knees_are_respected_every_frame_and_feet_still_land(path):
    legs, limits = _hinge_knees()
    cfg = walker.WalkerConfig.from_legs(legs, limits=limits, limit_frame="LEG")
    g = GROUNDS["noise"] if path == "straight_noise" else terrain.flat()
    # (0.35 m/s on the circle: fast enough that the hinges reach their limits)
    mats = rigs.straight_path(150, 0.3, DT) if path == "straight_noise" else rigs.circle_path(150, 0.35, 1.5, DT)
    states, m = _walk(cfg, g, rigs.terrain_following(mats, g.height_at))
    s = _check_walk(cfg, states, m)
    assert s["steps_min"] >= 3 and s["unsolved_planted"] == 0
    closest = np.inf
    for st in states:
        world = walker.limits_in_world(cfg, st.body_matrix, st.feet)
        assert fabrik.limit_violation(st.joints, world, cfg.joint_counts).max() <= 1e-9
        for k in (1, 2):
            ang = _hinge_angle(st.joints, world.axis, k)
            closest = min(closest, float(np.min(np.minimum(ang - world.min_angle[:, k], world.max_angle[:, k] - ang))))
        tips = st.joints[np.arange(cfg.legs), cfg.joint_counts - 1]
        assert (np.linalg.norm(tips - st.feet, axis=1)[st.planted] <= cfg.ik_tolerance).all()  # feet reached
    assert closest > -1e-9  # the same, measured directly: every hinge angle within its range...
    if path == "circle_flat":
        assert closest < 1e-6  # ...and on the circle the limits were actually reached
