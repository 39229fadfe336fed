"""Regressions found by the walker's users: over-stretched planted legs (the live preview's terrain walk),
teleports, and a FABRIK stall the walker author saw."""

import dataclasses

import numpy as np
import pytest
import rigs

from procedural_legs.core import fabrik, metrics, terrain, walker

PREVIEW_DT = 1.0 / rigs.PREVIEW_FPS

# The grounds of tests/blender/test_preview.py::test_on_terrain_planted_tips_never_slide (analytic here; the
# Blender test walks a fine mesh of the same fields).
PREVIEW_GROUNDS = {
    "slope": terrain.slope(np.radians(12.0), (0.0, 1.0)),
    "steps": terrain.steps(0.04, 0.5, (0.0, 1.0), start=0.8, count=4),
    "noise": terrain.noise(0.05, 1.5, seed=2),
}


def _planted_reach_report(cfg, states):
    """(worst planted |foot - hip| / length, planted frames not SOLVED, worst tip slide while planted (m))."""
    worst, unsolved, slide = 0.0, 0, 0.0
    idx = np.arange(cfg.legs)
    tips_prev = None
    for prev, st in zip([None, *states[:-1]], states, strict=True):
        tips = st.joints[idx, cfg.joint_counts - 1]
        planted = st.planted
        ratio = np.linalg.norm(st.feet - st.joints[:, 0], axis=1) / cfg.total_length
        if planted.any():
            worst = max(worst, float(ratio[planted].max()))
        unsolved += int((planted & (st.ik_status != fabrik.Status.SOLVED)).sum())
        if prev is not None:
            same = planted & prev.planted & (st.steps == prev.steps)
            if same.any():
                slide = max(slide, float(np.linalg.norm(tips[same] - tips_prev[same], axis=1).max()))
        tips_prev = tips
    return worst, unsolved, slide


@pytest.mark.parametrize("float32", [False, True], ids=["f64", "f32"])
@pytest.mark.parametrize("speed", [0.4, 0.6])
@pytest.mark.parametrize("kind", list(PREVIEW_GROUNDS))
def test_preview_rig_planted_feet_never_overstretch(kind, speed, float32):
    """The live preview's hexapod (rig_config's LegSpecs: reach 0.35 x leg, step 0.25 s at 24 fps, IK
    tolerance 1e-5) walking its preview walk over slope / steps / noise: a rear leg used to be lifted too
    late and stretched past its chain (IK not SOLVED, the visible tip dragging ~1-2 cm)."""
    cfg = rigs.preview_hexapod(float32)
    g = PREVIEW_GROUNDS[kind]
    frames = 72 if speed == 0.4 else 96
    states = walker.simulate(cfg, rigs.preview_walk(frames, speed), PREVIEW_DT, g)
    worst, unsolved, slide = _planted_reach_report(cfg, states)
    assert worst <= cfg.reach_limit + 1e-9, worst
    assert unsolved == 0
    assert slide < 1e-4  # the solved tip sits on its foothold (IK tolerance 1e-5)
    s = metrics.measure(states, cfg, g).summary()
    assert s["slide_max"] == 0.0 and s["penetration_max"] <= 1e-6 and s["all_legs_up_frames"] == 0
    assert s["overstretched_frames"] == 0 and s["unsolved_planted"] == 0
    assert s["steps_min"] >= 2


@pytest.mark.parametrize("kind", ["slope", "steps", "noise"])
def test_core_hexapod_planted_feet_stay_well_inside_their_chain(kind):
    g = {"slope": terrain.slope(np.radians(12), (0, 1)), "steps": terrain.steps(0.08, 0.45, (0, 1), start=0.6),
         "noise": terrain.noise(0.06, 1.5, seed=2)}[kind]
    cfg = rigs.hexapod(ik_tolerance=1e-5)
    mats = rigs.terrain_following(rigs.straight_path(150, 0.45, 1 / 30), g.height_at)
    states = walker.simulate(cfg, mats, 1 / 30, g)
    worst, unsolved, slide = _planted_reach_report(cfg, states)
    assert worst <= cfg.stretch_limit and unsolved == 0 and slide < 1e-4


def test_a_teleport_forces_steps_instead_of_dragging_planted_feet():
    """The body jumps 1 m (a cut in the animation): every planted foot is out of its chain's reach. The
    legs are forced to step (past max_airborne and the neighbour rule, never all at once) and within two
    step durations no planted foot is out of reach any more."""
    cfg = rigs.hexapod()
    g = terrain.flat()
    dt = 1 / 30
    before = rigs.straight_path(30, 0.3, dt)
    jump = rigs.straight_path(60, 0.3, dt, start=(0.0, float(before[-1][1, 3]) + 1.0))
    mats = np.concatenate([before, jump])
    v, w = walker.velocities(mats, dt)
    v[30] = v[29]  # the animation's own velocity; the cut itself is no motion
    state = walker.init_state(cfg, mats[0], g)
    states = [state]
    for i in range(1, len(mats)):
        state = walker.step(cfg, state, walker.BodyInput(mats[i], v[i], w[i]), dt, g)
        states.append(state)
    at = states[30]
    assert at.airborne.sum() == cfg.legs - 1  # all but one forced up at once, never all legs
    assert at.airborne.sum() > cfg.gait_params.max_airborne
    assert (at.steps - states[29].steps).sum() == cfg.legs - 1
    settle = int(np.ceil(2 * cfg.step_duration.max() / dt)) + 1
    for st in states[30 + settle:]:
        ratio = np.linalg.norm(st.feet - st.joints[:, 0], axis=1) / cfg.total_length
        assert (ratio[st.planted] <= cfg.reach_limit + 1e-9).all()
    s = metrics.measure(states, cfg, g).summary()
    assert s["all_legs_up_frames"] == 0 and s["slide_max"] == 0.0
    # the one leg left down is out of reach for at most one step duration, and its IK says so
    stretched = [st for st in states if (np.linalg.norm(st.feet - st.joints[:, 0], axis=1)
                                         > cfg.total_length + 1e-9)[st.planted].any()]
    assert 0 < len(stretched) <= int(np.ceil(cfg.step_duration.max() / dt)) + 1
    for st in stretched:
        far = st.planted & (np.linalg.norm(st.feet - st.joints[:, 0], axis=1) > cfg.total_length + 1e-9)
        assert (st.ik_status[far] == fabrik.Status.UNREACHABLE).all()


def test_straight_legged_rest_pose_does_not_step_forever():
    """A rig standing at 97 % of its chain length (past stretch_limit) settles and stands still: the stretch
    radii are raised above the rest pose's own hip-to-foot distance."""
    legs = []
    for leg in rigs.hexapod_legs():
        j = np.array(leg.joints, dtype=float)
        direction = j[-1] - j[0]
        total = float(np.linalg.norm(np.diff(j, axis=0), axis=1).sum())
        rest = j[0] + direction / np.linalg.norm(direction) * 0.97 * total
        legs.append(dataclasses.replace(leg, rest=rest))
    cfg = walker.WalkerConfig.from_legs(legs)
    assert (cfg.rest_distance / cfg.total_length > cfg.stretch_limit).all()
    g = terrain.flat(-1.0)  # the ground under the straight legs' rest points
    states = walker.simulate(cfg, rigs.stop_and_go([(30, 0.3), (150, 0.0)], 1 / 30), 1 / 30, g)
    standing = states[120:]
    assert all((st.steps == standing[0].steps).all() and st.planted.all() for st in standing)


def test_fabrik_stall_repro_from_the_walker_author():
    """Reported: this chain (a hexapod leg, rest pose as the seed, bias 0.068 along +Z) STALLED after one
    iteration with 1.26 cm error. With the current fabrik.py it is SOLVED, alone and in a batch."""
    seed = np.array([[0.12, 0.67, 0.3], [0.2, 0.67, 0.32], [0.34, 0.67, 0.42], [0.42, 0.67, 0.0]])
    lengths = np.array([0.08246, 0.17205, 0.42755])
    target = np.array([0.42, 0.675, 0.06])
    for count in (1, 16):
        r = fabrik.solve(np.repeat(seed[None], count, 0), np.repeat(lengths[None], count, 0),
                         np.repeat(seed[None, 0], count, 0), np.repeat(target[None], count, 0),
                         up=np.tile([0.0, 0.0, 1.0], (count, 1)), bias=0.068)
        assert (r.status == fabrik.Status.SOLVED).all(), (r.status, r.iterations, r.distance)
        assert r.distance.max() < 1e-4


@pytest.mark.parametrize("ground", ["flat", "noise"])
def test_planted_knees_move_smoothly(ground):
    """Each frame's IK starts from the rest pose with the upward bias. When a planted foot passed within the
    IK tolerance of its rest tip, FABRIK returned the unbiased rest pose for that frame: the knee jumped by
    ~55 mm and back, once per stride per leg (seen as popping knees and as jittery baked rotations). A
    planted leg must bend as smoothly as its hip moves: second differences of every joint stay within a
    millimetre of the hip's own (flat: 0.07 mm knees, 0.18 mm ankles, 110 mm before the fix; on noise the
    body's bounce gives the hip 2.3 mm and the knees follow it)."""
    cfg = rigs.hexapod()
    g = terrain.flat(0.0) if ground == "flat" else terrain.noise(0.03, 1.5, seed=4)
    dt = 1.0 / 30
    mats = rigs.terrain_following(rigs.straight_path(300, 0.3, dt), g.height_at)
    states = walker.simulate(cfg, mats, dt, g)
    joints = np.array([s.joints for s in states])
    planted = np.array([s.planted & (s.steps == states[max(i - 1, 0)].steps) for i, s in enumerate(states)])
    still = planted[2:] & planted[1:-1] & planted[:-2]
    accel = np.linalg.norm(joints[2:] - 2 * joints[1:-1] + joints[:-2], axis=-1)  # (F-2, L, J)
    assert still.sum() > 500
    hip = accel[..., 0][still].max()
    assert accel[still].max() < hip + 1e-3, (accel[still].max(), hip)
