"""The preview simulates ahead: a frame that is not cached is reached with a block of frames past it, stepped
without IK and solved in one batch. The poses are the ones frame-by-frame walking gives, whatever the order
frames are visited in; invalidation and setting changes in the middle of a block, the scene's end frame inside
a block, and a failure past the frame shown."""

import bpy
import numpy as np
import pytest
from pose_probe import pose_snapshot
from walk_checks import cached_once, same_state

from procedural_legs.blender import creatures, ops, preview, range_walk, scene_motion, scenery, walk_setup
from procedural_legs.core import terrain, walker

START, END = 1, 60
GROUND = terrain.noise(0.05, 1.2, seed=4)


def rough_ground():
    return scenery.terrain("Ground", GROUND.height_at, size=(6.0, 8.0), resolution=0.1, center=(0.0, 1.0))


def keyed_hexapod(name="Hex", metres=1.5):
    """A hexapod whose body bone is keyed to walk ``metres`` along +y over the scene's frames."""
    obj, legs = creatures.build_creature("HEXAPOD", name)
    for leg in legs:
        ops.add_leg(obj, leg.bones[-1], len(leg.bones))
    t = np.linspace(0.0, 1.0, END - START + 1)
    locations = np.column_stack([np.zeros_like(t), metres * t, np.zeros_like(t)])
    scene_motion.key_motion(obj, START, locations, np.zeros_like(t), bone="body")
    return obj


def scene():
    s = bpy.context.scene
    s.frame_start, s.frame_end = START, END
    s.frame_set(START)
    return s


@pytest.fixture
def solves(monkeypatch):
    """The number of states in each ``walker.solve_joints`` call."""
    sizes = []
    solve_joints = walker.solve_joints

    def counted(configs, states):
        sizes.append(len(states))
        return solve_joints(configs, states)

    monkeypatch.setattr(walker, "solve_joints", counted)
    return sizes


def play(s, obj, frames):
    poses, states = {}, {}
    for f in frames:
        s.frame_set(f)
        poses[f] = pose_snapshot(obj)
        states[f] = preview.walk_of(obj).states[f]
    return poses, states


def test_played_scrubbed_and_jumped_frames_pose_alike(solves):
    rough_ground()
    s = scene()
    obj = keyed_hexapod()
    obj.procedural_legs.live_preview = True
    played, states = play(s, obj, range(START, END + 1))
    walk = preview.walk_of(obj)
    assert cached_once(walk) == END and preview.status(obj) is None
    assert int(states[END].steps.sum()) >= 12  # every leg stepped, twice
    # Each block went through one IK solve: the start frame's block of 4 (3 steps), then blocks of 8 and 16,
    # then one of 32 that ends at the scene's end frame.
    assert solves == [3, 8, 16, 32]
    # Frame by frame, one step each (the reference: no block, IK solved with each step).
    reference = range_walk.simulate_range(obj, s, bpy.context.evaluated_depsgraph_get(), START, END)
    for f, state in reference:
        assert same_state(state, states[f]), f
    # Jumped to in any order, from an empty cache.
    preview.invalidate(obj)
    for f in (47, 9, 33, 34, END, 2, 20):
        s.frame_set(f)
        np.testing.assert_allclose(pose_snapshot(obj), played[f], atol=1e-6, err_msg=f"jumped to {f}")
    # Scrubbed backwards from the end, from an empty cache, then forwards through part of it again.
    preview.invalidate(obj)
    for f in [*range(END, END - 12, -1), *range(END - 20, END - 5)]:
        s.frame_set(f)
        np.testing.assert_allclose(pose_snapshot(obj), played[f], atol=1e-6, err_msg=f"scrubbed to {f}")
    assert preview.status(obj) is None


def test_an_invalidation_inside_a_block_walks_the_new_environment():
    ground = rough_ground()
    s = scene()
    obj = keyed_hexapod()
    obj.procedural_legs.live_preview = True
    play(s, obj, range(START, 14))
    walk = preview.walk_of(obj)
    inside = 15
    assert max(walk.states) > inside  # 14 and 15 are cached, stepped ahead with 13
    old = walk.states[inside]
    ground.location.z = 0.04
    s.frame_set(inside)
    new = walk.states[inside]
    assert new is not old and not new.equals(old)
    assert new.body_matrix[2, 3] > old.body_matrix[2, 3] + 0.02  # the body rose with the ground
    shown = pose_snapshot(obj)
    preview.invalidate(obj)
    s.frame_set(inside)
    np.testing.assert_allclose(pose_snapshot(obj), shown, atol=1e-6)


def test_a_setting_changed_mid_playback_walks_every_frame_with_it():
    rough_ground()
    s = scene()
    obj = keyed_hexapod()
    obj.procedural_legs.live_preview = True
    play(s, obj, range(START, 20))
    old = preview.walk_of(obj).states[25]  # simulated ahead with the old setting
    for leg in obj.procedural_legs.legs:
        leg.step_height = 0.12
    played, _ = play(s, obj, range(20, END + 1))
    walk = preview.walk_of(obj)
    assert cached_once(walk) == END
    assert not walk.states[25].equals(old)
    preview.invalidate(obj)
    for f in (END, 25, 41):
        s.frame_set(f)
        np.testing.assert_allclose(pose_snapshot(obj), played[f], atol=1e-6, err_msg=f"jumped to {f}")


def test_blocks_end_at_the_scene_end_frame():
    rough_ground()
    s = scene()
    s.frame_end = 30
    obj = keyed_hexapod()
    obj.procedural_legs.live_preview = True
    for f in range(START, 30):
        s.frame_set(f)
        assert max(preview.walk_of(obj).states) <= 30
    walk = preview.walk_of(obj)
    assert cached_once(walk) == 30
    steps = walk.simulated_steps
    s.frame_set(30)
    assert walk.simulated_steps == steps  # cached
    s.frame_set(33)  # past the end frame: walked to, nothing ahead
    assert cached_once(walk) == 33 and preview.status(obj) is None


def test_a_failure_past_the_frame_shown_stops_the_block_not_the_preview(monkeypatch):
    rough_ground()
    s = scene()
    obj = keyed_hexapod()
    obj.procedural_legs.live_preview = True
    play(s, obj, range(START, 5))
    walk = preview.walk_of(obj)
    cached = max(walk.states)
    bad = cached + 3
    body_matrix = walk_setup.Walk.body_matrix

    def failing(self, obj_, evaluated, snapshot, frame, *args):
        if frame == bad:
            raise FloatingPointError("injected at a frame ahead")
        return body_matrix(self, obj_, evaluated, snapshot, frame, *args)

    monkeypatch.setattr(walk_setup.Walk, "body_matrix", failing)
    s.frame_set(cached + 1)  # its block runs into the failing frame: it ends there
    assert preview.status(obj) is None and obj.procedural_legs.live_preview
    assert max(walk.states) == bad - 1
    s.frame_set(bad - 1)
    assert preview.status(obj) is None
    s.frame_set(bad)  # the frame shown fails: the preview stops, once
    assert not obj.procedural_legs.live_preview and "injected at a frame ahead" in preview.status(obj)


def test_many_rigs_simulate_shorter_blocks(solves, monkeypatch):
    """A block holds at most Walk.AHEAD_RIG_FRAMES frames of all the rigs stepped together (a long block is one
    long wait), never fewer than AHEAD_FIRST frames; the states are the ones frame-by-frame walking gives."""
    monkeypatch.setattr(walk_setup.Walk, "AHEAD_RIG_FRAMES", 24)
    s = scene()
    rigs = [keyed_hexapod(f"Hex{i}") for i in range(3)]
    for i, obj in enumerate(rigs):
        obj.location.x = 2.0 * i
    for obj in rigs:
        obj.procedural_legs.live_preview = True
    solves.clear()
    preview.invalidate()  # whatever switching on posed at once: the playback starts from an empty cache
    s.frame_set(START)
    for f in range(START + 1, END + 1):
        s.frame_set(f)
    # three rigs in each solve: the start block of 4 (3 steps), then 8 frames each (24 // 3) up to the end frame
    assert solves == [3 * 3] + [3 * 8] * 7
    depsgraph = bpy.context.evaluated_depsgraph_get()
    for obj in rigs:
        walk = preview.walk_of(obj)
        assert cached_once(walk) == END and preview.status(obj) is None
        for f, state in range_walk.simulate_range(obj, s, depsgraph, START, END):
            assert same_state(state, walk.states[f]), (obj.name, f)


def test_a_failing_ik_solve_stops_only_its_rig(monkeypatch):
    """When the batched IK of a block fails, the rigs are solved one by one: the failing rig's preview stops with
    one report, the other walks on with the states it would have had alone."""
    s = scene()
    good, bad = keyed_hexapod("Good"), keyed_hexapod("Bad")
    bad.location.x = 2.0
    solve_joints = walker.solve_joints

    def failing(configs, states):
        walk = preview.walk_of(bad)
        if walk is not None and any(c is walk.setup.config for c in configs):
            raise ValueError("solver broke")
        return solve_joints(configs, states)

    for obj in (good, bad):
        obj.procedural_legs.live_preview = True
    preview.invalidate()
    monkeypatch.setattr(walker, "solve_joints", failing)
    for f in range(START, 30):
        s.frame_set(f)
    assert preview.status(good) is None and good.procedural_legs.live_preview
    assert "solver broke" in (preview.status(bad) or "") and not bad.procedural_legs.live_preview
    monkeypatch.setattr(walker, "solve_joints", solve_joints)
    walk = preview.walk_of(good)
    for f, state in range_walk.simulate_range(good, s, bpy.context.evaluated_depsgraph_get(), START, 29):
        assert same_state(state, walk.states[f]), f
