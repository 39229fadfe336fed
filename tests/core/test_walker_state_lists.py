"""Every rig's frame keeps the Python lists the last state was made from (walker._state_lists): they always equal
that state's arrays, and a step from any other state (converted afresh) gives the same state bit for bit."""

import numpy as np
import pytest
import rigs

from procedural_legs.core import terrain, walker

DT = 1 / 24
GROUNDS = {"flat": terrain.flat(), "noise": terrain.noise(0.06, 1.5, seed=2),
           "steps": terrain.steps(0.08, 0.45, (0, 1), start=0.6)}


def _walk(cfg, ground, frames, speed):
    mats = rigs.terrain_following(rigs.straight_path(frames + 1, speed, DT), ground.height_at)
    v, w = walker.velocities(mats, DT)
    inputs = [walker.BodyInput(mats[i], v[i], w[i]) for i in range(len(mats))]
    return walker.init_state(cfg, mats[0], ground), inputs[1:]


@pytest.mark.parametrize("ground_name", list(GROUNDS))
@pytest.mark.parametrize("make", [rigs.preview_hexapod, lambda: rigs.hexapod("TRIPOD")])
def test_kept_lists_match_the_state_and_a_fresh_step(ground_name, make):
    cfg, ground = make(), GROUNDS[ground_name]
    state, inputs = _walk(cfg, ground, 160, 0.6)
    k = walker._rig_floats(cfg)
    states, lifts = [state], 0
    for x in inputs:
        new = walker.step(cfg, state, x, DT, ground, solve=False)
        kept_state, kept = k.last
        assert kept_state is new
        for name, values in zip(walker._STATE_LISTS, kept, strict=True):
            array = getattr(new, name)
            assert np.array(values, dtype=array.dtype).reshape(array.shape).tobytes() == array.tobytes(), name
        lifts += int((new.steps != state.steps).any())
        states.append(new)
        state = new
    assert lifts > 10
    # every step again from its (no longer last) state: the lists are converted from the arrays instead
    for before, after, x in zip(states[:-1], states[1:], inputs, strict=True):
        k.last = None
        assert walker.step(cfg, before, x, DT, ground, solve=False).equals(after)
