"""Climbing in Blender (issue 15 items 1 and 2): a spider in a plain box room (floor, four walls, ceiling: one box
mesh around it), its body keyed straight forward across the floor into a wall, Surface Climb: the walk (the
preview's, ``demo.record_walk``) goes up the wall, and the live preview poses the bones where the walk puts the
feet."""

import math

import bpy
import numpy as np
import pytest

from procedural_legs import demo
from procedural_legs.blender import bake_keys, creatures, scene_motion, scenery
from procedural_legs.core import metrics

FPS = 30
FRAMES = 240


def _room(surface="CLIMB"):
    scenery.ensure_registered()
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = scenery.setup_scene(frame_end=FRAMES, fps=FPS)
    environment = scenery.new_collection("Environment")
    scenery.box("Room", (0.0, 0.0, 1.1), (3.0, 4.0, 2.2), collection=environment)
    armature, legs = creatures.build_creature("SPIDER", "Spider")
    scenery.setup_legs(armature, legs, environment=environment)
    settings = armature.procedural_legs
    settings.surface_mode = surface
    settings.slope_limit = math.radians(100.0)
    settings.max_ray_distance = 0.8  # rays start 0.8 m over a foothold: under the ceiling (2.2 m)
    route = scene_motion.resample(np.array([[0.0, 0.5, 0.0], [0.0, 3.5, 0.0]]), 0.05)
    locations, yaws, _kinds = scene_motion.choreograph([scene_motion.start_at(route[0]), ("walk", route, 0.3)],
                                                       fps=FPS)
    scene_motion.key_motion(armature, 1, locations, yaws, bone="body")
    settings.live_preview = True
    return scene, armature.name


def _inside(points):
    """Per point (N,3): its distance inside the room's box from the nearest face (negative: outside)."""
    lo, hi = np.array([-1.5, -2.0, 0.0]), np.array([1.5, 2.0, 2.2])
    return np.minimum(points - lo, hi - points).min(axis=1)


@pytest.fixture(scope="module")
def climb():
    scene, name = _room()
    return name, demo.record_walk(bpy.data.objects[name], scene)


def test_spider_walks_up_the_wall(climb):
    _name, record = climb
    bodies = np.array([s.body_matrix for s in record.states])
    # the keys go on at z = 0 through the wall (y = 2); the body turns its up to the wall's normal (-y) and goes up
    wall = slice(135, 196)
    assert (bodies[wall, :3, 2] @ [0.0, -1.0, 0.0]).min() > 0.95, "the body's up is the wall's normal"
    assert bodies[195, 2, 3] > 1.2, "up the wall"
    assert bodies[-1, :3, 2] @ [0.0, 0.0, -1.0] > 0.5, "turning onto the ceiling"
    assert (bodies[:, 1, 3] < 2.0 - 0.2).all(), "the body stays off the wall"
    planted = [s.feet[s.planted] for s in record.states[165:196]]
    assert all(((p[:, 1] > 2.0 - 1e-3) | (p[:, 2] > 2.2 - 1e-3)).all() for p in planted), "off the floor"
    # every foot inside the room or on its faces (none more than 1 mm in a wall), every planted foot on a face
    for s in record.states:
        gap = _inside(s.feet)
        assert gap.min() > -1e-3 and np.abs(gap[s.planted]).max() < 1e-3
    m = metrics.measure(record.states, record.config).summary()
    assert m["all_legs_up_frames"] == 0 and m["slide_max"] < 1e-3 and m["segment_error_max"] < 1e-4
    crossing = metrics.segment_crossings(record.states, record.config, record.height_at.ground)
    assert not crossing.any(), [int(f) for f in record.frames[crossing.any(axis=1)]]


def test_preview_poses_the_climbing_spider():
    scene, name = _room()
    armature = bpy.data.objects[name]
    record = demo.record_walk(armature, scene)
    tips = [leg.tip_bone for leg in armature.procedural_legs.legs if leg.enabled]
    for frame in range(1, FRAMES + 1, 3):
        scene.frame_set(frame)
        feet = bake_keys.foot_positions(armature, tips)
        state = record.states[frame - 1]
        assert np.isfinite(feet).all()
        np.testing.assert_allclose(feet, state.joints[np.arange(len(tips)), record.config.joint_counts - 1],
                                   atol=1e-4)


def test_ground_mode_stops_at_the_wall():
    scene, name = _room("GROUND")
    record = demo.record_walk(bpy.data.objects[name], scene)
    bodies = np.array([s.body_matrix for s in record.states])
    assert np.abs(bodies[:, 2, 3] - bodies[0, 2, 3]).max() < 0.05, "a ground rig does not climb"
