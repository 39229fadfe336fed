"""walker.step_many / WalkerBatch: many rigs stepped in one set of numpy calls give what step gives per rig."""

import dataclasses

import numpy as np
import pytest
import rigs

from procedural_legs.core import terrain, walker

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
    cfgs = rigs.mixed_rigs()
    grounds = [flat if r % 3 == 2 else noise for r in range(len(cfgs))]
    frames = 90
    paths = rigs.mixed_paths(frames, grounds, DT)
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
            assert not any(arr.flags.writeable for arr in b._arrays())
            lifts += int((b.steps - prev.steps).sum())
    assert lifts > 100  # the rigs really walked (and the comparison covered many foothold searches)


def test_step_many_single_ground_and_empty_inputs():
    g = terrain.flat()
    cfgs = [rigs.hexapod(), rigs.quadruped()]
    states = [walker.init_state(c, rigs.body(2.0 * r), g) for r, c in enumerate(cfgs)]
    inputs = [walker.BodyInput(rigs.body(2.0 * r, 0.01), np.array([0.0, 0.3, 0.0])) for r in range(2)]
    out = walker.step_many(cfgs, states, inputs, DT, g)
    for c, s, x, o in zip(cfgs, states, inputs, out, strict=True):
        _assert_same(walker.step(c, s, x, DT, g), o)
    assert walker.step_many([], [], [], DT, g) == []
    with pytest.raises(ValueError):
        walker.step_many(cfgs, states[:1], inputs, DT, g)
