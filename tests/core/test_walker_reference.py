"""The walker's trajectories pinned to stored reference output (tests/core/data/walker_reference.npz).

The reference was computed by the walker before its speed-up work (the numpy-per-step code, 2026-12-12), so
every later optimisation must reproduce it: the carried state (feet, body, swing progress, steps) bit for
bit in practice, checked to 1e-9, and the solved joints to 1e-9. Regenerate only for an intended change of
behaviour: ``PYTHONPATH=. python tests/core/test_walker_reference.py`` (from the repository root) rewrites the file.
"""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import rigs  # noqa: E402

from procedural_legs.core import terrain, walker  # noqa: E402

DATA = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data", "walker_reference.npz")
FRAMES = 300
EVERY = 5  # carried state stored every EVERY frames (a deviation carries on, so it cannot hide in between)
JOINTS_EVERY = 10


def _cases() -> dict:
    """name -> (config, body matrices, dt, ground)."""
    noise = terrain.noise(0.06, 1.5, seed=2)
    dt = 1 / 30
    straight = rigs.terrain_following(rigs.straight_path(FRAMES, 0.3, dt), noise.height_at)
    circle = rigs.terrain_following(rigs.circle_path(FRAMES, 0.3, 1.2, dt), noise.height_at)
    preview_dt = 1.0 / rigs.PREVIEW_FPS
    return {
        "hexapod_noise": (rigs.hexapod(), straight, dt, noise),
        "tripod_noise": (rigs.hexapod("TRIPOD"), straight, dt, noise),
        "hinged_circle_noise": (rigs.hinged_hexapod(), circle, dt, noise),
        "preview_noise": (rigs.preview_hexapod(), rigs.preview_walk(FRAMES, 0.6, preview_dt), preview_dt, noise),
    }


def _trajectory(cfg, mats, dt, ground) -> dict:
    states = walker.simulate(cfg, mats, dt, ground)
    carried = states[::EVERY]
    solved = states[::JOINTS_EVERY]
    return {
        "feet": np.array([s.feet for s in carried]),
        "body_matrix": np.array([s.body_matrix for s in carried]),
        "progress": np.array([s.progress for s in carried]),
        "swing_target": np.array([s.swing_target for s in carried]),
        "body_tilt": np.array([s.body_tilt for s in carried]),
        "phase": np.array([[s.phase, s.cycle, s.body_height] for s in carried]),
        "steps": np.array([s.steps for s in carried]),
        "joints": np.array([s.joints for s in solved]),
        "ik_status": np.array([s.ik_status for s in solved]),
    }


@pytest.fixture(scope="module")
def reference():
    with np.load(DATA) as data:
        return {k: data[k] for k in data.files}


@pytest.mark.parametrize("name", list(_cases()))
def test_walk_matches_the_stored_reference(name, reference):
    got = _trajectory(*_cases()[name])
    assert int(got["steps"][-1].sum()) >= 30  # the reference really walks
    for key, value in got.items():
        ref = reference[f"{name}/{key}"]
        assert value.shape == ref.shape, key
        if value.dtype.kind in "iu":
            np.testing.assert_array_equal(value, ref, err_msg=key)
        else:
            np.testing.assert_allclose(value, ref, rtol=0, atol=1e-9, err_msg=key)


if __name__ == "__main__":
    os.makedirs(os.path.dirname(DATA), exist_ok=True)
    out = {}
    for case, args in _cases().items():
        for key, value in _trajectory(*args).items():
            out[f"{case}/{key}"] = value
    np.savez_compressed(DATA, **out)
    print(f"wrote {DATA}: {os.path.getsize(DATA)} bytes")
