"""Several rigs advancing in one frame change are stepped together (``walk_setup.advance``: one
``walker.step_many`` per frame): the pose at frame F is the same as each rig jumped to F on its own, a rig
failing inside the batch stops only that rig, and cached states own their arrays (no views into the
batch's shared arrays)."""

import math

import bpy
import numpy as np
import pytest
from pose_probe import pose_snapshot

from procedural_legs.blender import creatures, ops, preview, scenery, walk_setup
from procedural_legs.core import terrain, walker

START, END = 1, 40


def hexapod(name, x, y=0.0, **settings):
    obj, legs = creatures.build_creature("HEXAPOD", name)
    for leg in legs:
        ops.add_leg(obj, leg.bones[-1], len(leg.bones))
    obj.location = (x, y, 0.0)
    obj.procedural_legs.preview_walk = True
    for key, value in settings.items():
        setattr(obj.procedural_legs, key, value)
    return obj


@pytest.fixture
def calls(monkeypatch):
    """Counts of the core's step and step_many calls, and the rigs per step_many call."""
    counts = {"step": 0, "step_many": []}
    step, step_many = walker.step, walker.step_many

    def counted_step(*args, **kwargs):
        counts["step"] += 1
        return step(*args, **kwargs)

    def counted_many(configs, states, *args, **kwargs):
        counts["step_many"].append(len(states))
        return step_many(configs, states, *args, **kwargs)

    monkeypatch.setattr(walker, "step", counted_step)
    monkeypatch.setattr(walker, "step_many", counted_many)
    return counts


def rigs_on_noise():
    s = bpy.context.scene
    s.frame_start, s.frame_end = START, END
    field = terrain.noise(0.05, 1.5, seed=4)
    scenery.terrain("Terrain", field.height_at, size=(9.0, 6.0), resolution=0.05, center=(1.5, 1.5))
    rigs = [
        hexapod("HexA", 0.0),
        hexapod("HexB", 3.0, gait="TRIPOD", preview_velocity=(0.0, 0.35, 0.0)),
        hexapod("HexC", -3.0, preview_turn_rate=0.4, slope_limit=math.radians(30.0)),
        hexapod("HexD", 1.5, 2.5, body_height_weight=0.5, align_feet=True),
    ]
    return s, rigs


def test_rigs_played_together_pose_as_each_rig_jumped_to_alone(calls):
    s, rigs = rigs_on_noise()
    for obj in rigs:
        obj.procedural_legs.live_preview = True
    played = {obj.name: {} for obj in rigs}
    # Switched on one by one at the start frame: each walked a first block alone.
    (ahead,) = {max(preview.walk_of(obj).states) for obj in rigs}
    calls["step_many"].clear()
    calls["step"] = 0
    for f in range(START, END + 1):
        s.frame_set(f)
        for obj in rigs:
            played[obj.name][f] = pose_snapshot(obj)
    # Playback stepped the four rigs together: one step_many of all of them per new frame, no lone steps.
    assert calls["step_many"] == [len(rigs)] * (END - ahead)
    assert calls["step"] == 0
    steps = {obj.name: int(sum(preview.walk_of(obj).states[END].steps)) for obj in rigs}
    assert min(steps.values()) >= 4, steps  # they walked
    assert all(preview.status(obj) is None for obj in rigs)

    checked = (7, 23, END)
    for obj in rigs:
        for other in rigs:
            if other is not obj:
                other.procedural_legs.live_preview = False
        preview.invalidate()
        calls["step_many"].clear()
        for f in checked:  # jumps forward from the start frame, rig alone: walker.step only
            s.frame_set(f)
            np.testing.assert_allclose(pose_snapshot(obj), played[obj.name][f], atol=1e-6, err_msg=f"{obj.name} {f}")
        assert calls["step_many"] == []
        preview.invalidate()
        s.frame_set(END - 1)
        s.frame_set(START + 3)  # backward: cached
        np.testing.assert_allclose(pose_snapshot(obj), played[obj.name][START + 3], atol=1e-6)
        for other in rigs:
            other.procedural_legs.live_preview = True
        obj.procedural_legs.live_preview = False


def test_a_jump_steps_every_rig_together_and_matches_playback(calls):
    s, rigs = rigs_on_noise()
    for obj in rigs:
        obj.procedural_legs.live_preview = True
    s.frame_set(START)
    preview.invalidate()
    calls["step_many"].clear()
    s.frame_set(25)  # and the first block past it
    assert calls["step_many"] == [len(rigs)] * (25 - START + walk_setup.Walk.AHEAD_FIRST - 1)
    jumped = {obj.name: pose_snapshot(obj) for obj in rigs}
    preview.invalidate()
    for f in range(START, 26):
        s.frame_set(f)
    for obj in rigs:
        np.testing.assert_allclose(pose_snapshot(obj), jumped[obj.name], atol=1e-6, err_msg=obj.name)


def test_rigs_at_different_cache_depths_and_subframes_step_together(calls):
    s, rigs = rigs_on_noise()
    for obj in rigs:
        obj.procedural_legs.live_preview = True
    for f in range(START, 11):
        s.frame_set(f)
    reference = {}
    for f in (12.5, 20.0):
        preview.invalidate(rigs[1])  # one rig from the start frame, the others from their cached frame
        s.frame_set(int(f), subframe=f - int(f))
        reference[f] = {obj.name: pose_snapshot(obj) for obj in rigs}
    assert max(calls["step_many"]) == len(rigs)
    for obj in rigs:
        for other in rigs:
            other.procedural_legs.live_preview = other is obj
        preview.invalidate()
        for f, poses in reference.items():
            s.frame_set(int(f), subframe=f - int(f))
            np.testing.assert_allclose(pose_snapshot(obj), poses[obj.name], atol=1e-6, err_msg=f"{obj.name} {f}")
        for other in rigs:
            other.procedural_legs.live_preview = True


def test_cached_states_own_their_arrays():
    s, rigs = rigs_on_noise()
    for obj in rigs:
        obj.procedural_legs.live_preview = True
    for f in range(START, 6):
        s.frame_set(f)
    for obj in rigs:
        walk = preview.walk_of(obj)
        for state in walk.states.values():
            for name in walk_setup._ARRAY_FIELDS:
                value = getattr(state, name)
                assert value.base is None and not value.flags.writeable, (obj.name, name)
        assert walk.nbytes() == sum(st.nbytes for st in walk.states.values()) + 128 * len(walk.bodies)


def test_a_rig_failing_inside_the_batch_stops_only_that_rig(monkeypatch, capsys):
    s, rigs = rigs_on_noise()
    for obj in rigs:
        obj.procedural_legs.live_preview = True
    s.frame_set(2)
    bad = rigs[2]
    bad_config = preview.walk_of(bad).setup.config
    step = walker.step

    def failing_step(config, *args, **kwargs):
        if config is bad_config:
            raise FloatingPointError("injected in the step")
        return step(config, *args, **kwargs)

    def failing_many(configs, *args, **kwargs):
        if any(c is bad_config for c in configs):
            raise FloatingPointError("injected in the batch")
        raise AssertionError("the batch without the failing rig never reaches here")

    monkeypatch.setattr(walker, "step", failing_step)
    monkeypatch.setattr(walker, "step_many", failing_many)
    new = min(max(preview.walk_of(obj).states) for obj in rigs) + 1  # the first frame not cached yet
    s.frame_set(new)
    printed = capsys.readouterr().out
    assert "injected in the step" in printed and printed.count("switched off") == 1
    assert not bad.procedural_legs.live_preview and "injected" in preview.status(bad)
    for obj in rigs:
        if obj is not bad:
            assert obj.procedural_legs.live_preview and preview.status(obj) is None
            assert new in preview.walk_of(obj).states
