"""walker.step_many / WalkerBatch: many rigs stepped in one set of numpy calls give what step gives per rig."""

import dataclasses

import numpy as np
import pytest
import rigs

from procedural_legs.core import fabrik, terrain, walker

DT = 1 / 30


class CountingGround:
    """A ground that counts its calls and rays."""

    def __init__(self, ground):
        self.ground = ground
        self.height_at = ground.height_at
        self.calls = 0
        self.rays = 0

    def __call__(self, origins, directions, max_distance):
        self.calls += 1
        self.rays += len(origins)
        return self.ground(origins, directions, max_distance)


def _quadruped(gait="TRIPOD"):
    """Four 2-bone legs (J = 3): a different joint count, so a different FABRIK group."""
    legs = []
    for y in (0.2, -0.2):
        for sx in (-1.0, 1.0):
            joints = np.array([[0.1 * sx, y, 0.0], [0.25 * sx, y, 0.12], [0.35 * sx, y, -rigs.BODY_HEIGHT]])
            legs.append(walker.LegSpec(joints=joints, reach=0.1, step_height=0.05, step_duration=0.2))
    return walker.WalkerConfig.from_legs(legs, gait=gait)


def _hinged():
    legs = rigs.hexapod_legs()
    limits = fabrik.JointLimits.empty(len(legs), 4)
    for i, leg in enumerate(legs):
        j = np.asarray(leg.joints, dtype=float)
        axis = np.array([0.0, 1.0 if j[-1, 0] > 0 else -1.0, 0.0])
        seg = np.diff(j, axis=0)
        rest = np.arctan2(np.cross(seg[1], seg[2]) @ axis, seg[1] @ seg[2])
        limits.kind[i, 2] = fabrik.LIMIT_HINGE
        limits.axis[i, 2] = axis
        limits.min_angle[i, 2] = rest - 0.35
        limits.max_angle[i, 2] = rest + 0.35
    return walker.WalkerConfig.from_legs(legs, limits=limits, limit_frame="LEG")


def _mixed_rigs():
    mixed = rigs.hexapod_legs()
    mixed[1] = dataclasses.replace(mixed[1], pole=(1.0, 0.25, 0.5))
    return [
        rigs.hexapod(), rigs.hexapod("TRIPOD"), rigs.hexapod("WAVE"), rigs.hexapod("RIPPLE", smoothing=0.05),
        rigs.preview_hexapod(), _quadruped(), _quadruped("ADAPTIVE"), _hinged(),
        walker.WalkerConfig.from_legs(mixed), rigs.many_hexapods(3), rigs.hexapod(), rigs.hexapod(),
    ]


def _paths(frames, grounds):
    out = []
    for r, g in enumerate(grounds):
        start = (3.0 * r, 0.1 * r)
        if r % 4 == 3:
            mats = rigs.turn_path(frames, 0.7, DT)
            mats[:, 0, 3] += start[0]
        elif r % 4 == 2:
            mats = rigs.stop_and_go([(frames // 2, 0.35), (frames - frames // 2, 0.0)], DT)
            mats[:, 0, 3] += start[0]
        else:
            mats = rigs.circle_path(frames, 0.3 + 0.02 * r, 1.5 + 0.1 * r, DT) if r % 2 else \
                rigs.straight_path(frames, 0.3 + 0.03 * r, DT, start=start)
        out.append(rigs.terrain_following(mats, g.height_at))
    return out


def _assert_same(a: walker.WalkerState, b: walker.WalkerState):
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name == "joints":
            assert x.shape == y.shape and x.dtype == y.dtype
            np.testing.assert_allclose(y, x, rtol=0, atol=1e-12)
        elif isinstance(x, np.ndarray):
            assert x.shape == y.shape and x.dtype == y.dtype and x.tobytes() == y.tobytes(), f.name
        else:
            assert x == y, f.name


@pytest.mark.parametrize("prebuilt", [True, False], ids=["batch", "configs"])
def test_step_many_matches_step_per_rig(prebuilt):
    noise = CountingGround(terrain.noise(0.06, 1.5, seed=2))
    flat = CountingGround(terrain.flat())
    cfgs = _mixed_rigs()
    grounds = [flat if r % 3 == 2 else noise for r in range(len(cfgs))]
    frames = 90
    paths = _paths(frames, grounds)
    vel = [walker.velocities(p, DT) for p in paths]
    one = [walker.init_state(c, p[0], g) for c, p, g in zip(cfgs, paths, grounds, strict=True)]
    many = list(one)
    batch = walker.WalkerBatch(cfgs) if prebuilt else cfgs
    lifts = 0
    for i in range(1, frames):
        inputs = [walker.BodyInput(p[i], v[i], w[i]) for p, (v, w) in zip(paths, vel, strict=True)]
        before = many
        one = [walker.step(c, s, x, DT, g) for c, s, x, g in zip(cfgs, one, inputs, grounds, strict=True)]
        calls = noise.calls + flat.calls
        many = walker.step_many(batch, many, inputs, DT, grounds)
        # one call per ground and kind of cast per search round: at most 2 grounds x 2 kinds x 2 rounds
        assert noise.calls + flat.calls - calls <= 8
        assert len(many) == len(cfgs)
        for a, b, prev in zip(one, many, before, strict=True):
            _assert_same(a, b)
            assert not b.feet.flags.writeable
            lifts += int((b.steps - prev.steps).sum())
    assert lifts > 100  # the rigs really walked (and the comparison covered many foothold searches)


def test_step_many_single_ground_and_empty_inputs():
    g = terrain.flat()
    cfgs = [rigs.hexapod(), _quadruped()]
    states = [walker.init_state(c, rigs.body(2.0 * r), g) for r, c in enumerate(cfgs)]
    inputs = [walker.BodyInput(rigs.body(2.0 * r, 0.01), np.array([0.0, 0.3, 0.0])) for r in range(2)]
    out = walker.step_many(cfgs, states, inputs, DT, g)
    for c, s, x, o in zip(cfgs, states, inputs, out, strict=True):
        _assert_same(walker.step(c, s, x, DT, g), o)
    assert walker.step_many([], [], [], DT, g) == []
    with pytest.raises(ValueError):
        walker.step_many(cfgs, states[:1], inputs, DT, g)
