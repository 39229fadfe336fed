"""Tests for procedural_legs.core.fabrik (pure numpy, no Blender)."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from procedural_legs.core.fabrik import (
    LIMIT_CONE,
    LIMIT_HINGE,
    FabrikResult,
    JointLimits,
    Status,
    limit_violation,
    solve,
)

HYPOTHESIS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------


CROWD = 61  # other chains around the ones under test: more than the solver compacts at (32)


def in_a_crowd(positions, lengths, roots, targets, **kwargs):
    """fabrik.solve of the given chains interleaved among CROWD unrelated random chains (their own
    poses, targets, no limits, no pole), returning only the given chains' rows: a chain's answer
    must not depend on what else is in the batch (nor on where in it, nor on the others finishing
    first and being dropped from the working set)."""
    positions = np.asarray(positions, float)
    L, J = positions.shape[:2]
    rng = np.random.default_rng(L * 7919 + J)
    pose, crowd_lengths, crowd_roots = random_chains(rng, CROWD, J)
    crowd_targets = crowd_roots + rng.normal(size=crowd_roots.shape) * crowd_lengths.sum(axis=1, keepdims=True) * 0.7
    total = L + CROWD
    rows = np.sort(rng.choice(total, L, replace=False))  # where the given chains sit
    others = np.setdiff1d(np.arange(total), rows)

    def merge(mine, theirs):
        mine = np.asarray(mine)
        out = np.empty((total,) + mine.shape[1:], mine.dtype)
        out[rows] = mine
        out[others] = theirs
        return out

    fill = {
        "joint_counts": lambda: np.full(CROWD, J),
        "up": lambda: np.tile([0.0, 0.0, 1.0], (CROWD, 1)),
        "pole": lambda: np.full((CROWD, 3), np.nan),
        "bias": lambda: np.full(CROWD, 0.02),
    }
    merged = {}
    for name, value in kwargs.items():
        if name in fill and value is not None and np.ndim(value) > 0:
            value = merge(value, fill[name]())
        elif name == "limits" and value is not None:
            empty = JointLimits.empty(CROWD, J)
            fields = ("kind", "axis", "min_angle", "max_angle", "cone_angle")
            value = JointLimits(**{f: merge(getattr(value, f), getattr(empty, f)) for f in fields})
        merged[name] = value
    r = solve(
        merge(positions, pose),
        merge(lengths, crowd_lengths),
        merge(roots, crowd_roots),
        merge(targets, crowd_targets),
        **merged,
    )
    return FabrikResult(
        positions=r.positions[rows], iterations=r.iterations[rows], distance=r.distance[rows], status=r.status[rows]
    )


SOLVERS = {"alone": solve, "in_a_crowd": in_a_crowd}


@pytest.fixture(params=sorted(SOLVERS))
def solver(request):
    return SOLVERS[request.param]


def random_chains(rng, legs, joints, scale=1.0):
    """Random poses with exact lengths starting at their roots."""
    lengths = rng.uniform(0.1, 1.0, (legs, joints - 1)) * scale
    roots = rng.uniform(-5, 5, (legs, 3)) * scale
    dirs = rng.normal(size=(legs, joints - 1, 3))
    dirs /= np.linalg.norm(dirs, axis=2, keepdims=True)
    pose = np.concatenate([roots[:, None], roots[:, None] + np.cumsum(dirs * lengths[..., None], axis=1)], axis=1)
    return pose, lengths, roots


def reachable_targets(rng, roots, lengths, low=0.2, high=0.9):
    """Targets inside the reachable shell, away from both its walls (FABRIK crawls near them)."""
    total = lengths.sum(axis=1)
    inner = np.maximum(0.0, 2 * lengths.max(axis=1) - total)
    reach = inner + (total - inner) * rng.uniform(low, high, len(roots))
    u = rng.normal(size=(len(roots), 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return roots + u * reach[:, None]


def segment_lengths(positions):
    return np.linalg.norm(np.diff(positions, axis=1), axis=2)


def assert_valid_chains(result, lengths, roots, mask=None):
    """Exact lengths (1e-9 relative) and exact roots on the rows in mask."""
    mask = np.ones(len(roots), bool) if mask is None else mask
    seg = segment_lengths(result.positions)[mask]
    np.testing.assert_allclose(seg, lengths[mask], rtol=1e-9, atol=1e-12)
    assert np.array_equal(result.positions[mask, 0], roots[mask])


def hinge_angle(parent, child, axis):
    pp = parent - axis * (parent @ axis)
    cp = child - axis * (child @ axis)
    return math.atan2(np.cross(pp, cp) @ axis, pp @ cp)


# --------------------------------------------------------------------------------------------
# properties
# --------------------------------------------------------------------------------------------


@HYPOTHESIS
@given(
    seed=st.integers(0, 2**32 - 1),
    legs=st.integers(1, 20),
    joints=st.integers(2, 6),
    bias=st.floats(0, 0.3),
    scale=st.sampled_from([1e-3, 1.0, 100.0]),
)
def test_lengths_and_root_kept_and_reachable_targets_reached(seed, legs, joints, bias, scale):
    rng = np.random.default_rng(seed)
    pose, lengths, roots = random_chains(rng, legs, joints, scale)
    targets = reachable_targets(rng, roots, lengths)
    moved_roots = roots + rng.normal(size=roots.shape) * 0.1 * scale  # the body moved
    targets = targets - roots + moved_roots
    tol = 1e-5 * scale
    for solver_fn in SOLVERS.values():
        r = solver_fn(
            pose,
            lengths,
            moved_roots,
            targets,
            bias=bias * scale,
            tolerance=tol,
            max_iterations=1000,
            stall_tolerance=0.0,
        )
        assert_valid_chains(r, lengths, moved_roots)
        if joints == 2:
            continue  # a single segment reaches only its own sphere
        assert (r.status == Status.SOLVED).all(), (r.status, r.distance)
        assert (r.distance <= tol).all()
        np.testing.assert_allclose(r.distance, np.linalg.norm(r.positions[:, -1] - targets, axis=1))


# Kinds of chains a batch mixes: each has its documented answer (see fabrik.solve).
NORMAL, COLLINEAR, OUT_OF_REACH, BAD_DATA, TARGET_ON_ROOT, JOINT_ON_TARGET = range(6)


def mixed_batch(rng, legs, joints):
    """Random chains of every kind (pose, lengths, roots, targets, kinds, joint counts); padded slots
    hold garbage."""
    pose, lengths, roots = random_chains(rng, legs, joints)
    counts = rng.integers(2, joints + 1, legs)
    kinds = rng.integers(0, 6, legs)
    targets = np.empty((legs, 3))
    for l in range(legs):
        n = counts[l]
        real = lengths[l, : n - 1]
        targets[l] = reachable_targets(rng, roots[l : l + 1], real[None])[0]
        if kinds[l] == COLLINEAR:  # straight along the line to the target: needs the sideways nudge
            u = targets[l] - roots[l]
            u /= np.linalg.norm(u)
            pose[l, :n] = roots[l] + np.concatenate([[0.0], np.cumsum(real)])[:, None] * u
        elif kinds[l] == OUT_OF_REACH:
            targets[l] = roots[l] + (targets[l] - roots[l]) / np.linalg.norm(targets[l] - roots[l]) * real.sum() * 3
        elif kinds[l] == BAD_DATA:
            pose[l, rng.integers(n)] = rng.choice([np.nan, np.inf, -np.inf, 1e200])
        elif kinds[l] == TARGET_ON_ROOT:
            targets[l] = roots[l]
        elif kinds[l] == JOINT_ON_TARGET and n > 2:  # a step direction is 0/0 in the first pass
            targets[l] = pose[l, n - 2]
        pose[l, n:] = rng.choice([np.nan, 99.0])
        lengths[l, n - 1 :] = rng.choice([np.nan, -1.0, 0.0])
    return pose, lengths, roots, targets, kinds, counts


@HYPOTHESIS
@given(
    seed=st.integers(0, 2**32 - 1),
    legs=st.integers(1, 24),
    joints=st.integers(2, 6),
    with_pole=st.booleans(),
    with_up=st.booleans(),
    bias=st.sampled_from([0.0, 0.05]),
)
def test_every_kind_of_chain_gets_its_documented_answer(seed, legs, joints, with_pole, with_up, bias):
    rng = np.random.default_rng(seed)
    pose, lengths, roots, targets, kinds, counts = mixed_batch(rng, legs, joints)
    up = rng.normal(size=roots.shape) if with_up else None
    up_unit = np.tile([0.0, 0.0, 1.0], (legs, 1)) if up is None else up / np.linalg.norm(up, axis=1, keepdims=True)
    pole = np.where(rng.random((legs, 1)) < 0.3, np.nan, rng.normal(size=roots.shape) * 3) if with_pole else None
    tol = 1e-5  # FABRIK crawls the last microns of a chain started straight
    kwargs = dict(joint_counts=counts, up=up, bias=bias, pole=pole, tolerance=tol, max_iterations=1000,
                  stall_tolerance=0.0)
    r = solve(pose, lengths, roots, targets, **kwargs)
    assert np.isfinite(r.positions).all()
    for l in range(legs):
        n, kind = counts[l], kinds[l]
        real = lengths[l, : n - 1]
        got = r.positions[l, :n]
        assert (r.positions[l, n:] == got[-1]).all()  # padded joints ride on the real tip
        if kind in (BAD_DATA, TARGET_ON_ROOT):
            assert r.status[l] == Status.DEGENERATE and r.iterations[l] == 0
            if kind == TARGET_ON_ROOT:
                assert np.array_equal(got, pose[l, :n])  # the previous pose back
            else:  # not finite or absurd: a straight rest pose along up from the root
                rest = roots[l] + np.concatenate([[0.0], np.cumsum(real)])[:, None] * up_unit[l]
                np.testing.assert_allclose(got, rest, atol=1e-12)
            continue
        np.testing.assert_allclose(np.linalg.norm(np.diff(got, axis=0), axis=1), real, rtol=1e-9)
        assert np.array_equal(got[0], roots[l])
        assert r.distance[l] == pytest.approx(np.linalg.norm(got[-1] - targets[l]), abs=1e-12)
        if kind == OUT_OF_REACH:
            assert r.status[l] == Status.UNREACHABLE and r.iterations[l] == 0
            line = (targets[l] - roots[l]) / np.linalg.norm(targets[l] - roots[l])
            straight = roots[l] + np.concatenate([[0.0], np.cumsum(real)])[:, None] * line
            np.testing.assert_allclose(got, straight, atol=1e-12)
            assert r.distance[l] == pytest.approx(np.linalg.norm(targets[l] - roots[l]) - real.sum())
        elif n > 2 and kind in (NORMAL, COLLINEAR):
            assert r.status[l] == Status.SOLVED and r.distance[l] <= tol, (kind, r.status[l], r.distance[l])
        elif n > 2:
            assert r.status[l] != Status.DEGENERATE
    # Next frame from the solution, nothing moved: the solved chains come back as they are, free.
    again = solve(r.positions, lengths, roots, targets, **{**kwargs, "bias": 0.0})
    solved = r.status == Status.SOLVED
    assert (again.status[solved] == Status.SOLVED).all() and (again.iterations[solved] == 0).all()
    if pole is None:
        assert np.array_equal(again.positions[solved], r.positions[solved])
    else:  # the pole turn is applied again, by an angle of about 0
        np.testing.assert_allclose(again.positions[solved], r.positions[solved], rtol=0, atol=1e-12)


@HYPOTHESIS
@given(
    seed=st.integers(0, 2**32 - 1),
    legs=st.integers(1, 12),
    joints=st.integers(2, 6),
    limited=st.booleans(),
    with_pole=st.booleans(),
)
def test_a_chain_solves_the_same_alone_and_in_a_batch(seed, legs, joints, limited, with_pole):
    """One implementation serves 1 and 6000 chains: a chain's answer (pose, iterations, status) does
    not depend on the other chains of the batch, whatever kind of chain it is."""
    rng = np.random.default_rng(seed)
    if limited and joints > 2:
        pose, lengths, roots = hinge_pose(rng, legs, joints)
        limits = random_limits(rng, pose)
        targets = roots + rng.normal(size=roots.shape) * lengths.sum(axis=1, keepdims=True) * 0.6
        counts = rng.integers(2, joints + 1, legs)
    else:
        pose, lengths, roots, targets, _, counts = mixed_batch(rng, legs, joints)
        limits = None
    pole = rng.normal(size=roots.shape) * 3 if with_pole else None
    kwargs = dict(joint_counts=counts, bias=rng.uniform(0, 0.1, legs), pole=pole, limits=limits)
    alone = solve(pose, lengths, roots, targets, **kwargs)
    crowd = in_a_crowd(pose, lengths, roots, targets, **kwargs)
    assert np.array_equal(alone.status, crowd.status)
    assert np.array_equal(alone.iterations, crowd.iterations)
    np.testing.assert_allclose(crowd.positions, alone.positions, rtol=0, atol=1e-12)
    np.testing.assert_allclose(crowd.distance, alone.distance, rtol=0, atol=1e-12)


finite_or_not = st.floats(allow_nan=True, allow_infinity=True, width=64)
wild = st.one_of(finite_or_not, st.floats(-10, 10), st.sampled_from([0.0, 1.0, -1.0, 1e-300, 1e300]))


@HYPOTHESIS
@given(
    data=st.data(),
    legs=st.integers(1, 4),
    joints=st.integers(2, 5),
    with_limits=st.booleans(),
    with_pole=st.booleans(),
)
def test_never_nan_whatever_the_input(data, legs, joints, with_limits, with_pole):
    arr = lambda shape: data.draw(hnp.arrays(np.float64, shape, elements=wild))  # noqa: E731
    pose = arr((legs, joints, 3))
    lengths = arr((legs, joints - 1))
    roots, targets, up, pole = arr((legs, 3)), arr((legs, 3)), arr((legs, 3)), arr((legs, 3))
    bias = arr((legs,))
    counts = np.array(data.draw(st.lists(st.integers(2, joints), min_size=legs, max_size=legs)))
    limits = None
    if with_limits:
        limits = JointLimits(
            kind=np.array(
                data.draw(st.lists(st.integers(0, 2), min_size=legs * joints, max_size=legs * joints)), np.int8
            ).reshape(legs, joints),
            axis=arr((legs, joints, 3)),
            min_angle=arr((legs, joints)),
            max_angle=arr((legs, joints)),
            cone_angle=arr((legs, joints)),
        )
    kwargs = dict(joint_counts=counts, up=up, bias=bias, pole=pole if with_pole else None, limits=limits)
    solvers = list(SOLVERS.values())
    for solver_fn in solvers:
        r = solver_fn(pose, lengths, roots, targets, **kwargs)
        assert np.isfinite(r.positions).all()
        assert not np.isnan(r.distance).any()
        finite_target = (np.abs(targets) <= 1e100).all(axis=1)
        assert np.isfinite(r.distance[finite_target]).all()
        assert set(r.status.tolist()) <= {int(s) for s in Status}
        # Exact lengths only where float resolution allows it: lengths not drowned in coordinates.
        span = np.nanmax(np.abs(np.where(np.isfinite(pose), pose, 0)), axis=(1, 2))
        span = np.maximum.reduce(
            [
                span,
                np.abs(np.where(np.isfinite(roots), roots, 0)).max(axis=1),
                np.abs(np.where(np.isfinite(targets), targets, 0)).max(axis=1),
            ]
        )
        sane = (np.abs(lengths) >= 1e-4 * np.maximum(span, 1.0)[:, None]).all(axis=1) & (span < 1e50)
        ok = (r.status != Status.DEGENERATE) & sane
        if ok.any():
            n = counts[ok]
            seg = segment_lengths(r.positions[ok])
            real = np.arange(joints - 1) < (n - 1)[:, None]
            np.testing.assert_allclose(seg[real], lengths[ok][real], rtol=1e-9)
            assert np.array_equal(r.positions[ok, 0], roots[ok])


def random_limits(rng, pose, kinds=(LIMIT_HINGE, LIMIT_CONE)):
    """Limits that the given pose obeys (so a previous pose is a legal start), random otherwise."""
    legs, joints = pose.shape[:2]
    lim = JointLimits.empty(legs, joints)
    seg = np.diff(pose, axis=1)
    unit = seg / np.linalg.norm(seg, axis=2, keepdims=True)
    for l in range(legs):
        for j in range(1, joints - 1):
            kind = rng.choice(kinds)
            lim.kind[l, j] = kind
            parent, child = unit[l, j - 1], unit[l, j]
            if kind == LIMIT_HINGE:
                axis = np.cross(parent, child)
                axis = axis / np.linalg.norm(axis) if np.linalg.norm(axis) > 1e-6 else np.array([0.0, 1, 0])
                lim.axis[l, j] = axis
                angle = hinge_angle(parent, child, axis)
                lim.min_angle[l, j] = angle - rng.uniform(0, 1.5)
                lim.max_angle[l, j] = angle + rng.uniform(0, 1.5)
            else:
                angle = math.acos(np.clip(parent @ child, -1, 1))
                lim.cone_angle[l, j] = min(math.pi, angle + rng.uniform(0, 1.0))
    return lim


def hinge_pose(rng, legs, joints):
    """Planar chains (all joints in a vertical plane), so hinge limits about its normal hold."""
    lengths = rng.uniform(0.2, 1.0, (legs, joints - 1))
    roots = rng.uniform(-3, 3, (legs, 3))
    heading = rng.uniform(0, 2 * np.pi, legs)
    bends = np.cumsum(rng.uniform(-1.2, 1.2, (legs, joints - 1)), axis=1) - np.pi / 2
    inplane = np.stack([np.cos(bends), np.sin(bends)], axis=-1)  # (legs, J-1, 2): horizontal, vertical
    h = np.stack([np.cos(heading), np.sin(heading), np.zeros(legs)], axis=1)
    dirs = inplane[..., :1] * h[:, None] + inplane[..., 1:] * np.array([0.0, 0.0, 1.0])
    pose = np.concatenate([roots[:, None], roots[:, None] + np.cumsum(dirs * lengths[..., None], axis=1)], axis=1)
    return pose, lengths, roots


@HYPOTHESIS
@given(
    seed=st.integers(0, 2**32 - 1),
    legs=st.integers(1, 16),
    joints=st.integers(3, 6),
    kinds=st.sampled_from([(LIMIT_HINGE,), (LIMIT_CONE,), (LIMIT_HINGE, LIMIT_CONE)]),
    bias=st.floats(0, 0.2),
)
def test_limits_respected_after_solving(seed, legs, joints, kinds, bias):
    rng = np.random.default_rng(seed)
    pose, lengths, roots = hinge_pose(rng, legs, joints)
    limits = random_limits(rng, pose, kinds)
    assert (limit_violation(pose, limits) < 1e-9).all()
    targets = roots + rng.normal(size=roots.shape) * lengths.sum(axis=1, keepdims=True) * 0.7
    pole = rng.normal(size=roots.shape) * 3
    r = solve(pose, lengths, roots, targets, limits=limits, bias=bias, pole=pole)
    assert (r.status != Status.DEGENERATE).all()
    assert_valid_chains(r, lengths, roots)
    assert (limit_violation(r.positions, limits) <= 1e-7).all(), limit_violation(r.positions, limits)
    # The same chains padded into a longer batch, with garbage in the padding.
    counts = np.full(legs, joints)
    counts[::2] = rng.integers(2, joints + 1, len(counts[::2]))
    cut = pose.copy()
    cut_lengths = lengths.copy()
    for l, n in enumerate(counts):
        cut[l, n:] = 99.0
        cut_lengths[l, n - 1 :] = -1.0
    r = solve(cut, cut_lengths, roots, targets, joint_counts=counts, limits=limits, bias=bias, pole=pole)
    assert (r.status != Status.DEGENERATE).all()
    assert (limit_violation(r.positions, limits, joint_counts=counts) <= 1e-7).all()
    for l, n in enumerate(counts):
        np.testing.assert_allclose(segment_lengths(r.positions[l : l + 1, :n])[0], lengths[l, : n - 1], rtol=1e-9)
        assert (r.positions[l, n:] == r.positions[l, n - 1]).all()


# --------------------------------------------------------------------------------------------
# explicit cases
# --------------------------------------------------------------------------------------------


def straight_leg(n=4, length=1.0, direction=(1.0, 0.0, 0.0), root=(0.0, 0.0, 0.0)):
    direction = np.asarray(direction, float)
    root = np.asarray(root, float)
    pose = root + np.arange(n)[:, None] * length * direction
    return pose[None], np.full((1, n - 1), length), root[None]


def test_unreachable_target_gives_straight_chain(solver):
    pose, lengths, roots = straight_leg(direction=(0, 0, -1))
    target = np.array([[10.0, 0.0, 10.0]])
    r = solver(pose, lengths, roots, target)
    assert r.status[0] == Status.UNREACHABLE
    assert r.iterations[0] == 0
    u = target[0] / np.linalg.norm(target[0])
    np.testing.assert_allclose(r.positions[0], np.arange(4)[:, None] * u, atol=1e-12)
    np.testing.assert_allclose(segment_lengths(r.positions), lengths, rtol=1e-12)
    assert r.distance[0] == pytest.approx(np.linalg.norm(target) - 3.0)


def test_target_at_root_is_degenerate_and_returns_the_previous_pose(solver):
    pose, lengths, roots = random_chains(np.random.default_rng(1), 3, 4)
    targets = roots + 0.5
    targets[1] = roots[1]
    r = solver(pose, lengths, roots, targets)
    assert r.status.tolist() == [Status.SOLVED, Status.DEGENERATE, Status.SOLVED]
    assert np.array_equal(r.positions[1], pose[1])
    assert r.iterations[1] == 0


@pytest.mark.parametrize("direction", [(0, 0, -1), (1, 0, 0), (0.6, 0, -0.8)])
def test_straight_collinear_chain_bends_when_the_target_comes_nearer(solver, direction):
    pose, lengths, roots = straight_leg(direction=direction)
    target = roots + 0.6 * 3 * np.asarray(direction, float)
    r = solver(pose, lengths, roots, target)
    assert r.status[0] == Status.SOLVED
    assert_valid_chains(r, lengths, roots)
    line = np.asarray(direction, float)
    knee = r.positions[0, 1]
    off_line = knee - line * (knee @ line)
    assert np.linalg.norm(off_line) > 0.1
    if abs(line[2]) < 0.99:  # up has a part across the line: the knee goes that way
        assert off_line[2] > 0.1


def test_vertical_collinear_chain_bends_toward_the_pole():
    pose, lengths, roots = straight_leg(direction=(0, 0, -1))
    target = np.array([[0.0, 0.0, -2.0]])
    pole = np.array([[0.0, 5.0, -1.0]])
    for solver_fn in SOLVERS.values():
        r = solver_fn(pose, lengths, roots, target, pole=pole)
        assert r.status[0] == Status.SOLVED
        assert (r.positions[0, 1:3, 1] > 0.1).all()  # knees forward, toward +Y
        np.testing.assert_allclose(r.positions[0, 1:3, 0], 0.0, atol=1e-9)  # and in the pole plane


def test_zero_length_segment_is_degenerate_for_that_chain_only(solver):
    pose, lengths, roots = random_chains(np.random.default_rng(2), 3, 4)
    lengths = lengths.copy()
    lengths[2, 1] = 0.0
    targets = reachable_targets(np.random.default_rng(3), roots, lengths)
    r = solver(pose, lengths, roots, targets)
    assert r.status[2] == Status.DEGENERATE
    assert np.array_equal(r.positions[2], pose[2])
    assert (r.status[:2] == Status.SOLVED).all()


def test_mixed_joint_counts_in_one_call(solver):
    rng = np.random.default_rng(4)
    J = 5
    counts = np.array([3, 4, 5, 3])
    pose, lengths, roots = random_chains(rng, 4, J)
    targets = np.empty((4, 3))
    for l, n in enumerate(counts):
        targets[l] = reachable_targets(rng, roots[l : l + 1], lengths[l : l + 1, : n - 1])[0]
    # Padding content must not matter: garbage in the padded slots.
    pose = pose.copy()
    lengths = lengths.copy()
    for l, n in enumerate(counts):
        pose[l, n:] = np.nan
        lengths[l, n - 1 :] = 7.0
    r = solver(pose, lengths, roots, targets, joint_counts=counts, bias=0.05)
    assert (r.status == Status.SOLVED).all()
    for l, n in enumerate(counts):
        alone = solver(
            pose[l : l + 1, :n], lengths[l : l + 1, : n - 1], roots[l : l + 1], targets[l : l + 1], bias=0.05
        )
        np.testing.assert_allclose(r.positions[l, :n], alone.positions[0], atol=1e-12)
        assert np.array_equal(r.positions[l, n:], np.repeat(r.positions[l, n - 1 : n], J - n, axis=0))
        np.testing.assert_allclose(segment_lengths(r.positions[l : l + 1, :n])[0], lengths[l, : n - 1], rtol=1e-9)
        assert r.distance[l] == pytest.approx(np.linalg.norm(r.positions[l, n - 1] - targets[l]))


def test_bias_makes_knees_bend_toward_up(solver):
    # Two-bone leg hanging from a hip, knee slightly bent *down-backwards*; the foot target
    # comes nearer. Without bias the knee keeps its side; with bias it flips to the up side.
    root = np.array([[0.0, 0.0, 1.0]])
    pose = np.array([[[0, 0, 1.0], [0.7, 0.0, 0.3], [1.4, 0.0, -0.3]]])
    lengths = np.linalg.norm(np.diff(pose, axis=1), axis=2)
    target = np.array([[1.1, 0.0, 0.2]])

    def knee_side(r):
        a, k, b = r.positions[0, 0], r.positions[0, 1], r.positions[0, 2]
        line = (b - a) / np.linalg.norm(b - a)
        off = (k - a) - line * ((k - a) @ line)
        return off[2]

    plain = solver(pose, lengths, root, target)
    biased = solver(pose, lengths, root, target, bias=0.6)
    assert plain.status[0] == biased.status[0] == Status.SOLVED
    assert knee_side(plain) < 0
    assert knee_side(biased) > 0


def test_up_direction_sets_the_bias_direction():
    root = np.array([[0.0, 0.0, 0.0]])
    pose, lengths, _ = straight_leg(n=3, direction=(1, 0, 0))
    target = np.array([[1.2, 0.0, 0.0]])
    for solver_fn in SOLVERS.values():
        r = solver_fn(pose, lengths, root, target, up=np.array([[0.0, -1.0, 0.0]]), bias=0.3)
        assert r.status[0] == Status.SOLVED
        assert r.positions[0, 1, 1] < -0.1 and abs(r.positions[0, 1, 2]) < 1e-9


def test_pole_puts_the_knee_in_the_pole_plane(solver):
    rng = np.random.default_rng(5)
    pose, lengths, roots = random_chains(rng, 8, 3)
    targets = reachable_targets(rng, roots, lengths)
    pole = roots + rng.normal(size=roots.shape) * 2
    pole[3] = np.nan  # no pole for that one
    r = solver(pose, lengths, roots, targets, pole=pole, max_iterations=200)
    plain = solver(pose, lengths, roots, targets, max_iterations=200)
    assert (r.status == Status.SOLVED).all()
    assert_valid_chains(r, lengths, roots)
    np.testing.assert_array_equal(r.positions[:, 2], plain.positions[:, 2])  # the tip does not move
    for l in range(8):
        if l == 3:
            np.testing.assert_array_equal(r.positions[3], plain.positions[3])
            continue
        a, k, b = r.positions[l]
        axis = (b - a) / np.linalg.norm(b - a)
        normal = np.cross(axis, pole[l] - a)
        assert abs((k - a) @ normal) / np.linalg.norm(normal) < 1e-9
        knee_off = (k - a) - axis * ((k - a) @ axis)
        pole_off = (pole[l] - a) - axis * ((pole[l] - a) @ axis)
        assert knee_off @ pole_off > 0  # on the pole's side, not the opposite one


def test_best_solution_is_kept():
    # More iterations can only lower the distance if the best pose seen is what comes back; the
    # hinge-limited chains below do get worse in some iterations (checked by the final assert).
    rng = np.random.default_rng(6)
    pose, lengths, roots = hinge_pose(rng, 64, 5)
    limits = random_limits(rng, pose, (LIMIT_HINGE,))
    targets = roots + rng.normal(size=roots.shape) * lengths.sum(axis=1, keepdims=True) * 0.5
    previous = None
    stalled_worse = 0
    for budget in range(1, 25):
        r = solve(pose, lengths, roots, targets, limits=limits, max_iterations=budget, stall_tolerance=0.0)
        np.testing.assert_allclose(r.distance, np.linalg.norm(r.positions[:, -1] - targets, axis=1), atol=1e-12)
        if previous is not None:
            assert (r.distance <= previous.distance + 1e-15).all()
            # A chain that stopped because its last iterate got worse hands back the one before.
            worse = (r.status == Status.STALLED) & (r.iterations == budget)
            stalled_worse += int(worse.sum())
        previous = r
    assert stalled_worse > 0


def test_deterministic(solver):
    rng = np.random.default_rng(7)
    pose, lengths, roots = random_chains(rng, 30, 4)
    targets = roots + rng.normal(size=roots.shape)
    a = solver(pose, lengths, roots, targets, bias=0.1)
    b = solver(pose.copy(), lengths.copy(), roots.copy(), targets.copy(), bias=0.1)
    for field in ("positions", "iterations", "distance", "status"):
        assert np.array_equal(getattr(a, field), getattr(b, field))
        assert getattr(a, field).tobytes() == getattr(b, field).tobytes()


def test_inputs_are_not_mutated():
    rng = np.random.default_rng(8)
    pose, lengths, roots = hinge_pose(rng, 20, 4)
    targets = roots + rng.normal(size=roots.shape)
    up = np.tile([0.0, 0.0, 1.0], (20, 1))
    pole = rng.normal(size=roots.shape)
    counts = np.array([4, 3] * 10)
    limits = random_limits(rng, pose)
    arrays = [
        pose,
        lengths,
        roots,
        targets,
        up,
        pole,
        counts,
        limits.kind,
        limits.axis,
        limits.min_angle,
        limits.max_angle,
        limits.cone_angle,
    ]
    copies = [a.copy() for a in arrays]
    for a in arrays:
        a.flags.writeable = False  # any write raises
    for solver_fn, lim in ((solve, limits), (in_a_crowd, limits), (solve, None)):
        solver_fn(pose, lengths, roots, targets, up=up, pole=pole, joint_counts=counts, bias=0.1, limits=lim)
        solver_fn(pose[:1], lengths[:1], roots[:1], targets[:1], bias=0.1)
    for a, c in zip(arrays, copies, strict=True):
        assert np.array_equal(a, c)


def test_statuses(solver):
    pose, lengths, roots = straight_leg(direction=(0, 0, -1))
    pose = np.repeat(pose, 5, axis=0)
    lengths = np.repeat(lengths, 5, axis=0)
    roots = np.repeat(roots, 5, axis=0)
    targets = np.array([[0.5, 0, -1.5], [9, 0, 0], [np.nan, 0, 0], [0.3, 0.2, -2.0], [0, 0, 0]])
    r = solver(pose, lengths, roots, targets, max_iterations=1)
    assert r.status[0] in (Status.MAX_ITERATIONS, Status.SOLVED)
    assert r.status[1] == Status.UNREACHABLE
    assert r.status[2] == Status.DEGENERATE and r.distance[2] == np.inf
    assert r.status[4] == Status.DEGENERATE
    r = solver(pose, lengths, roots, targets, stall_tolerance=10.0)
    assert r.status[3] == Status.STALLED and r.iterations[3] == 2  # the first iterate cannot stall
    r = solver(pose, lengths, roots, targets)
    assert r.status[0] == Status.SOLVED and r.status[3] == Status.SOLVED
    assert (r.iterations[[1, 2, 4]] == 0).all()
    r1 = solver(pose[:1], lengths[:1], roots[:1], targets[:1], max_iterations=1)
    assert r1.status[0] == Status.MAX_ITERATIONS


def test_nothing_moved_costs_no_iteration(solver):
    rng = np.random.default_rng(9)
    pose, lengths, roots = random_chains(rng, 10, 4)
    targets = reachable_targets(rng, roots, lengths)
    first = solver(pose, lengths, roots, targets)
    again = solver(first.positions, lengths, roots, targets)
    assert (again.iterations == 0).all()
    assert (again.status == Status.SOLVED).all()
    assert np.array_equal(again.positions, first.positions)


def test_biased_solves_change_shape_continuously_as_the_target_passes_the_start_tip(solver):
    # The walker solves every frame from the leg's rest pose with a bias. When the planted foot passed
    # within tolerance of the rest tip, the solver used to return the unbiased rest pose for that one
    # frame: the knee jumped by ~50 mm and back. A biased solve now always starts from the biased pose.
    rest = np.array([[[0.0, 0.0, 0.0], [0.2, 0.0, 0.05], [0.35, 0.0, -0.1], [0.45, 0.0, -0.3]]])
    lengths = np.linalg.norm(np.diff(rest, axis=1), axis=2)
    roots = rest[:, 0]
    knees = []
    for y in np.linspace(-0.01, 0.01, 41):  # 0.5 mm apart, through the rest tip (y = 0)
        target = rest[:, -1] + np.array([[0.0, y, 0.0]])
        r = solver(rest, lengths, roots, target, bias=0.05)
        assert np.linalg.norm(r.positions[0, -1] - target[0]) <= 1e-4
        assert r.iterations[0] >= 1
        knees.append(r.positions[0, 1:3])
    steps = np.linalg.norm(np.diff(np.array(knees), axis=0), axis=2)
    assert steps.max() < 2e-3, steps.max()  # follows the 0.5 mm target steps, no jump


def test_non_finite_pose_falls_back_to_a_rest_pose_along_up(solver):
    pose, lengths, roots = random_chains(np.random.default_rng(10), 2, 4)
    pose = pose.copy()
    pose[0, 2, 1] = np.inf
    targets = reachable_targets(np.random.default_rng(11), roots, lengths)
    r = solver(pose, lengths, roots, targets, up=np.array([[0, 1.0, 0], [0, 0, 1.0]]))
    assert r.status.tolist() == [Status.DEGENERATE, Status.SOLVED]
    expected = roots[0] + np.concatenate([[0], np.cumsum(lengths[0])])[:, None] * [0, 1.0, 0]
    np.testing.assert_allclose(r.positions[0], expected)


def test_joint_exactly_on_the_target_does_not_collapse_a_segment(solver):
    # The forward pass puts the tip on the target, where joint 2 already sits: the step direction
    # is 0/0 there. The result must still have exact lengths.
    pose = np.array([[[0, 0, 0], [1.0, 0, 0], [1.0, 1.0, 0], [2.0, 1.0, 0]]])
    lengths = np.ones((1, 3))
    r = solver(pose, lengths, pose[:, 0], pose[:, 2])
    assert r.status[0] == Status.SOLVED
    assert_valid_chains(r, lengths, pose[:, 0])


def test_limits_hinge_saturates_on_its_own_side_without_flipping():
    # Two-bone leg bending about +Y; the knee may bend only forward, up to 2 rad. The foot
    # target comes ever closer to the hip, asking for more bend than allowed: frame after frame
    # the knee must sit at +2 rad and never jump to the straight (0) side.
    axis = np.array([0.0, 1.0, 0.0])
    pose = np.array([[[0, 0, 0], [0.1, 0, -0.99], [0.0, 0.0, -1.99]]])
    lengths = np.linalg.norm(np.diff(pose, axis=1), axis=2)
    limits = JointLimits.empty(1, 3)
    limits.kind[0, 1] = LIMIT_HINGE
    limits.axis[0, 1] = axis
    limits.min_angle[0, 1] = 0.0
    limits.max_angle[0, 1] = 2.0
    root = pose[:, 0]
    angles = []
    for dz in np.linspace(-1.9, -0.05, 30):
        r = solve(pose, lengths, root, np.array([[0.0, 0.0, dz]]), limits=limits)
        assert r.status[0] != Status.DEGENERATE
        assert limit_violation(r.positions, limits)[0] <= 1e-9
        pose = r.positions
        seg = np.diff(pose[0], axis=0)
        angles.append(hinge_angle(seg[0], seg[1], axis))
    angles = np.array(angles)
    assert (angles >= -1e-9).all() and (angles <= 2 + 1e-9).all()
    assert angles[-1] == pytest.approx(2.0, abs=1e-6)  # saturated at the far boundary
    assert (np.diff(angles) > -0.05).all()  # bends monotonically, no jump back toward 0


@pytest.mark.parametrize("direction", [(0, 0, -1), (1, 0, -1), (1, 0, 0)])
@pytest.mark.parametrize("lo,hi", [(0.0, 2.5), (-2.5, 0.0)])
@pytest.mark.parametrize("bias", [0.0, 0.05])
def test_straight_hinged_leg_bends_the_way_its_range_allows(direction, lo, hi, bias):
    # A straight knee sitting on the end of a one-sided range must still bend when the foot
    # comes nearer, in whatever direction the leg points.
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    pose = (np.arange(3)[:, None] * d)[None]
    lengths = np.ones((1, 2))
    limits = JointLimits.empty(1, 3)
    limits.kind[0, 1] = LIMIT_HINGE
    limits.axis[0, 1] = [0.0, 1.0, 0.0]
    limits.min_angle[0, 1] = lo
    limits.max_angle[0, 1] = hi
    up = np.cross(d, [0.0, 1.0, 0.0]) * np.sign(hi + lo)  # the side the knee bends to: bias helps
    r = solve(pose, lengths, pose[:, 0], 1.2 * d[None], limits=limits, bias=bias, up=up[None])
    assert r.status[0] == Status.SOLVED
    assert limit_violation(r.positions, limits)[0] <= 1e-9
    seg = np.diff(r.positions[0], axis=0)
    angle = hinge_angle(seg[0], seg[1], np.array([0.0, 1.0, 0.0]))
    assert lo - 1e-9 <= angle <= hi + 1e-9 and abs(angle) > 0.5


def test_pole_leaves_hinged_chains_alone():
    rng = np.random.default_rng(13)
    pose, lengths, roots = hinge_pose(rng, 6, 3)
    limits = random_limits(rng, pose, (LIMIT_HINGE,))
    targets = reachable_targets(rng, roots, lengths)
    pole = roots + rng.normal(size=roots.shape) * 2
    with_pole = solve(pose, lengths, roots, targets, limits=limits, pole=pole)
    without = solve(pose, lengths, roots, targets, limits=limits)
    assert np.array_equal(with_pole.positions, without.positions)


def test_hinged_legs_keep_up_with_a_walk():
    # Six legs around a body walking along +X, feet swinging along the walk (out of the knees'
    # planes for the side legs), knee hinge axes fixed in world space for the whole walk, ankle
    # cones. Each frame starts from the last one. The hinge turns about its axis made
    # perpendicular to the thigh; with the raw axis the side legs drifted along it frame after
    # frame until they could not reach any more (most frames STALLED, 0.1-0.5 m off).
    legs = 6
    angle = np.arange(legs) * (2 * np.pi / legs) + 0.3
    out = np.stack([np.cos(angle), np.sin(angle), np.zeros(legs)], axis=1)
    hips = out * 0.3 + [0.0, 0.0, 0.6]
    pose = np.stack([hips, hips + out * 0.2 + [0, 0, 0.15], hips + out * 0.45 + [0, 0, -0.2], out * 0.8], axis=1)
    lengths = np.tile([0.25, 0.45, 0.55], (legs, 1))
    axis = np.cross(out, [0.0, 0.0, 1.0])
    limits = JointLimits.empty(legs, 4)
    limits.kind[:, 1] = LIMIT_HINGE
    limits.axis[:, 1] = axis
    limits.min_angle[:, 1] = -2.6
    limits.max_angle[:, 1] = 0.1
    limits.kind[:, 2] = LIMIT_CONE
    limits.cone_angle[:, 2] = 1.5
    solved = 0
    for frame in range(90):
        shift = np.array([frame / 60.0, 0.0, 0.0])
        swing = np.sin(frame / 60.0 * 2 * np.pi * 1.5 + angle)[:, None] * [0.12, 0.0, 0.0]
        r = solve(pose, lengths, hips + shift, out * 0.8 + shift + swing, limits=limits, bias=0.02)
        assert (limit_violation(r.positions, limits) <= 1e-9).all()
        pose = r.positions
        solved += int((r.status == Status.SOLVED).sum())
    assert solved >= 0.95 * 90 * legs


def test_hinge_limit_excluding_straight_keeps_unreachable_chains_bent():
    pose = np.array([[[0, 0, 0], [0.5, 0, -0.8], [0.0, 0.0, -1.6]]])
    lengths = np.linalg.norm(np.diff(pose, axis=1), axis=2)
    limits = JointLimits.empty(1, 3)
    limits.kind[0, 1] = LIMIT_HINGE
    limits.axis[0, 1] = [0.0, 1.0, 0.0]
    limits.min_angle[0, 1] = 0.3
    limits.max_angle[0, 1] = 2.0
    r = solve(pose, lengths, pose[:, 0], np.array([[0.0, 0.0, -10.0]]), limits=limits)
    assert r.status[0] == Status.UNREACHABLE
    assert limit_violation(r.positions, limits)[0] <= 1e-9
    assert_valid_chains(r, lengths, pose[:, 0])


def test_cone_limit_keeps_the_swing_inside_the_cone():
    pose, lengths, roots = straight_leg(n=4, direction=(0, 0, -1))
    limits = JointLimits.empty(1, 4)
    limits.kind[0, 1:3] = LIMIT_CONE
    limits.cone_angle[0, 1:3] = 0.4
    target = np.array([[0.0, 1.0, -1.0]])
    r = solve(pose, lengths, roots, target, limits=limits, max_iterations=50)
    assert limit_violation(r.positions, limits)[0] <= 1e-9
    seg = np.diff(r.positions[0], axis=0)
    seg /= np.linalg.norm(seg, axis=1, keepdims=True)
    assert np.arccos(np.clip(seg[0] @ seg[1], -1, 1)) <= 0.4 + 1e-9


def test_nothing_moved_with_limits_costs_no_iteration():
    rng = np.random.default_rng(12)
    pose, lengths, roots = hinge_pose(rng, 20, 5)
    limits = random_limits(rng, pose)
    targets = pose[:, -1] + rng.normal(size=roots.shape) * 0.05
    first = solve(pose, lengths, roots, targets, limits=limits)
    again = solve(first.positions, lengths, roots, targets, limits=limits)
    redo = (first.status == Status.SOLVED) & (again.iterations == 0)
    assert redo.sum() == (first.status == Status.SOLVED).sum() > 0
    assert np.array_equal(again.positions[redo], first.positions[redo])


def test_joint_exactly_on_the_target_with_limits():
    pose = np.array([[[0, 0, 0], [1.0, 0, 0], [1.0, 1.0, 0], [2.0, 1.0, 0]]] * 20)
    lengths = np.ones((20, 3))
    limits = JointLimits.empty(20, 4)
    limits.kind[:, 1:3] = LIMIT_CONE
    limits.cone_angle[:, 1:3] = 2.0
    r = solve(pose, lengths, pose[:, 0], pose[:, 2], limits=limits)
    assert (r.status == Status.SOLVED).all()
    assert_valid_chains(r, lengths, pose[:, 0])
    assert (limit_violation(r.positions, limits) <= 1e-9).all()


def test_bad_shapes_raise():
    pose, lengths, roots = straight_leg()
    with pytest.raises(ValueError):
        solve(pose, lengths[:, :2], roots, roots)
    with pytest.raises(ValueError):
        solve(pose, lengths, roots, roots, joint_counts=np.array([1]))
    with pytest.raises(ValueError):
        solve(pose, lengths, roots, roots, max_iterations=0)
    with pytest.raises(ValueError):
        solve(pose[0], lengths, roots, roots)
    with pytest.raises(ValueError):
        solve(pose, lengths, roots, roots, tolerance=-1.0)
    with pytest.raises(ValueError):
        solve(pose, lengths, roots, roots, limits=JointLimits.empty(1, 3))


def test_empty_batch():
    r = solve(np.zeros((0, 4, 3)), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)))
    assert r.positions.shape == (0, 4, 3) and r.status.shape == (0,)


def test_benchmark_runs():
    path = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_fabrik.py"
    spec = importlib.util.spec_from_file_location("bench_fabrik", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    bench.FRAMES = {6: 5, 30: 3}
    bench.TIMED_RUNS = 1
    rows = bench.main((6, 30))
    assert [r["legs"] for r in rows] == [6, 30]
    assert all(r["solve_ms"] > 0 and r["loop_ms"] > 0 and r["limits_ms"] > 0 and r["limits_loop_ms"] > 0 for r in rows)
    # The peer solves the same problems: the same iteration counts to within a knife-edge stop or two.
    assert all(abs(r["mean_iterations"] - r["loop_mean_iterations"]) < 0.1 for r in rows)
    assert "| legs |" in bench.table(rows)
