"""step(solve=False) + solve_joints: the walk without IK, the chains solved afterwards in one batch, give what
step(solve=True) gives (the IK never feeds back into the walk)."""

import dataclasses

import numpy as np
import pytest
import rigs

from procedural_legs.core import fabrik, terrain, walker

DT = 1 / 30
GROUNDS = {"flat": terrain.flat(), "noise": terrain.noise(0.06, 1.5, seed=2)}


def _unsolved(state: walker.WalkerState) -> walker.WalkerState:
    return dataclasses.replace(state, joints=None, ik_status=None)


def _assert_solved_later(solved: list, unsolved: list, configs: list):
    """``unsolved`` (solve=False states) equal ``solved`` but for the IK, and solve_joints restores it."""
    assert len(solved) == len(unsolved) == len(configs)
    for a, b in zip(solved, unsolved, strict=True):
        assert b.joints is None and b.ik_status is None
        assert _unsolved(a).equals(b)
    joints = walker.solve_joints(configs, unsolved)
    assert len(joints) == len(solved)
    for a, b, (j, st) in zip(solved, unsolved, joints, strict=True):
        assert j.shape == a.joints.shape and j.dtype == a.joints.dtype and not j.flags.writeable
        assert st.dtype == np.int8 and not st.flags.writeable
        np.testing.assert_allclose(j, a.joints, rtol=0, atol=1e-9)
        assert st.tobytes() == a.ik_status.tobytes()
        attached = walker.with_joints(b, j, st)
        assert _unsolved(attached).equals(b)
        assert attached.ik_status.tobytes() == a.ik_status.tobytes()


def _walk_both_ways(cfg, mats, g, solved: list, unsolved: list, configs: list):
    """Walk ``cfg`` along ``mats`` with and without IK, appending each frame's states (and its config)."""
    v, w = walker.velocities(mats, DT)
    a = b = walker.init_state(cfg, mats[0], g)
    for i in range(1, len(mats)):
        x = walker.BodyInput(mats[i], v[i], w[i])
        a = walker.step(cfg, a, x, DT, g)
        b = walker.step(cfg, b, x, DT, g, solve=False)
        solved.append(a)
        unsolved.append(b)
        configs.append(cfg)
    return a


def _hexapod_with_poles():
    return walker.WalkerConfig.from_legs([dataclasses.replace(leg, pole=(2.0 * np.sign(leg.joints[-1][0]), 0.0, 0.6))
                                          for leg in rigs.hexapod_legs()])


def _count_solves(monkeypatch) -> list:
    calls = []
    real = fabrik.solve

    def counting(positions, *args, **kwargs):
        calls.append(len(positions))
        return real(positions, *args, **kwargs)

    monkeypatch.setattr(fabrik, "solve", counting)
    return calls


@pytest.mark.parametrize("gait", ["ADAPTIVE", "TRIPOD"])
@pytest.mark.parametrize("ground_name", list(GROUNDS))
def test_hexapod_walk_solved_later_matches_step(ground_name, gait, monkeypatch):
    g = GROUNDS[ground_name]
    cfg = rigs.hexapod(gait)
    mats = rigs.terrain_following(rigs.straight_path(300, 0.35, DT), g.height_at)
    solved, unsolved, configs = [], [], []
    a = _walk_both_ways(cfg, mats, g, solved, unsolved, configs)
    assert int(a.steps.sum()) >= 40  # it walked
    calls = _count_solves(monkeypatch)
    _assert_solved_later(solved, unsolved, configs)
    # one batch for all 299 frames x 6 legs (plus at most one retry of the unconverged planted chains)
    assert calls[0] == 6 * len(unsolved) and len(calls) <= 2


def test_mixed_rigs_solved_later_match_step_many(monkeypatch):
    noise, flat = GROUNDS["noise"], GROUNDS["flat"]
    cfgs = rigs.mixed_rigs()  # gaits, 2- and 3-bone legs, a pole, hinged knees in the LEG frame, a merged rig
    grounds = [flat if r % 3 == 2 else noise for r in range(len(cfgs))]
    frames = 90
    paths = rigs.mixed_paths(frames, grounds, DT)
    vel = [walker.velocities(p, DT) for p in paths]
    a = b = [walker.init_state(c, p[0], g) for c, p, g in zip(cfgs, paths, grounds, strict=True)]
    batch = walker.WalkerBatch(cfgs)
    solved, unsolved, configs = [], [], []
    for i in range(1, frames):
        inputs = [walker.BodyInput(p[i], v[i], w[i]) for p, (v, w) in zip(paths, vel, strict=True)]
        a = walker.step_many(batch, a, inputs, DT, grounds)
        b = walker.step_many(batch, b, inputs, DT, grounds, solve=False)
        solved += a
        unsolved += b
        configs += cfgs
    calls = _count_solves(monkeypatch)
    _assert_solved_later(solved, unsolved, configs)
    # one solve per IK group (hinged, 2-bone, the preview rig's tolerance, the rest), each possibly with one retry
    assert len(batch.solve_groups) == 4 and 4 <= len(calls) <= 8
    assert sum(int(s.steps.sum()) for s in a) > 100


def test_single_steps_solved_later_match_step_with_limits_and_poles():
    g = GROUNDS["noise"]
    cfgs = [rigs.hinged_hexapod(), _hexapod_with_poles(), rigs.quadruped()]
    solved, unsolved, configs = [], [], []
    for cfg in cfgs:
        _walk_both_ways(cfg, rigs.terrain_following(rigs.circle_path(120, 0.3, 1.2, DT), g.height_at), g, solved,
                        unsolved, configs)
    _assert_solved_later(solved, unsolved, configs)
    # a WalkerBatch works as the grouping too
    last = [s for s, c in zip(unsolved, configs, strict=True) if c is cfgs[0]][-3:]
    for (j, st), (j2, st2) in zip(walker.solve_joints(walker.WalkerBatch([cfgs[0]] * 3), last),
                                  walker.solve_joints([cfgs[0]] * 3, last), strict=True):
        assert j.tobytes() == j2.tobytes() and st.tobytes() == st2.tobytes()


def test_unsolved_state_helpers():
    g = GROUNDS["flat"]
    cfg = rigs.hexapod()
    s0 = walker.init_state(cfg, rigs.body(), g)
    x = walker.BodyInput(rigs.body(0.0, 0.01), np.array([0.0, 0.3, 0.0]))
    a = walker.step(cfg, s0, x, DT, g)
    b = walker.step(cfg, s0, x, DT, g, solve=False)
    assert b.nbytes == a.nbytes - a.joints.nbytes - a.ik_status.nbytes
    assert b.copy().equals(b) and b.copy().joints is None
    assert not a.equals(b) and not b.equals(a)
    # an unsolved state steps on exactly like a solved one
    assert _unsolved(walker.step(cfg, a, x, DT, g)).equals(walker.step(cfg, b, x, DT, g, solve=False))
    assert walker.solve_joints([], []) == []
    with pytest.raises(ValueError):
        walker.solve_joints([cfg], [a, b])


def test_several_rigs_frames_in_one_solve_match_step(monkeypatch):
    """Rig after rig (as the bake lists them): the frames of several rigs, with and without a pole, share one
    fabrik.solve, each rig's run of frames taking its own inputs."""
    g = GROUNDS["noise"]
    cfgs = [rigs.hexapod("ADAPTIVE"), _hexapod_with_poles(), rigs.hexapod("TRIPOD")]
    solved, unsolved, configs = [], [], []
    for n, cfg in enumerate(cfgs):
        _walk_both_ways(cfg, rigs.terrain_following(rigs.straight_path(120, 0.3 + 0.05 * n, DT), g.height_at), g,
                        solved, unsolved, configs)
    calls = _count_solves(monkeypatch)
    runs, per_state = [], []
    frames_inputs, state_inputs = walker._solve_frames_inputs, walker._solve_inputs
    monkeypatch.setattr(walker, "_solve_frames_inputs", lambda c, finals: runs.append(len(finals)) or
                        frames_inputs(c, finals))
    monkeypatch.setattr(walker, "_solve_inputs", lambda *a: per_state.append(1) or state_inputs(*a))
    _assert_solved_later(solved, unsolved, configs)
    assert calls[0] == 6 * len(unsolved) and len(calls) <= 2  # every rig's frames in one solve (and one retry)
    assert runs == [119, 119, 119] and not per_state  # each rig's frames take their inputs together
