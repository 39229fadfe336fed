"""Climbing in Blender (issue 15 items 1 and 2): a spider in a plain box room (floor, four walls, ceiling: one box
mesh around it), its body keyed straight forward across the floor into a wall, Surface Climb: the walk (the
preview's, ``demo.record_walk``) goes up the wall, and the live preview poses the bones where the walk puts the
feet."""

import math

import bpy
import numpy as np
import pytest

from procedural_legs import demo
from procedural_legs.blender import bake_keys, creatures, preview, scene_motion, scenery
from procedural_legs.core import metrics

FPS = 30
FRAMES = 360  # the keys: 10 s (3 m) then still


def _room(surface="CLIMB", keyed=True):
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
    if keyed:
        route = scene_motion.resample(np.array([[0.0, 0.5, 0.0], [0.0, 3.5, 0.0]]), 0.05)
        locations, yaws, _kinds = scene_motion.choreograph([scene_motion.start_at(route[0]), ("walk", route, 0.3)],
                                                           fps=FPS)
        scene_motion.key_motion(armature, 1, locations, yaws, bone="body")
    else:  # the Preview Walk: constant velocity from the rest pose at the origin
        settings.preview_walk = True
        settings.preview_velocity = (0.0, 0.3, 0.0)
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


def test_spider_walks_up_the_wall_onto_the_ceiling(climb):
    _name, record = climb
    bodies = np.array([s.body_matrix for s in record.states])
    ride = metrics.ride_heights(record.states, record.height_at.ground) / 0.3
    # the keys go on at z = 0 through the wall (y = 2); the body turns its up to the wall's normal (-y), goes up
    # it, over the concave edge onto the ceiling, and stands there when the keys end, at its ride height
    floor, wall, ceiling = slice(0, 80), slice(170, 216), slice(340, 360)
    assert np.abs(ride[floor] - 1.0).max() < 0.05
    assert (bodies[wall, :3, 2] @ [0.0, -1.0, 0.0]).min() > 0.99 and np.abs(ride[wall] - 1.0).max() < 0.05
    assert (bodies[ceiling, :3, 2] @ [0.0, 0.0, -1.0]).min() > 0.99 and np.abs(ride[ceiling] - 1.0).max() < 0.05
    assert bodies[wall.stop, 2, 3] - bodies[130, 2, 3] > 0.7, "up the wall"
    assert (bodies[:, 1, 3] < 2.0 - 0.2).all() and (bodies[:, 2, 3] < 2.2 - 0.2).all(), "the body stays off"
    planted = [s.feet[s.planted] for s in record.states[180:256]]
    assert all(((p[:, 1] > 2.0 - 1e-3) | (p[:, 2] > 2.2 - 1e-3)).all() for p in planted), "off the floor"
    # every foot inside the room or on its faces (none more than 1 mm in a wall), every planted foot on a face
    for s in record.states:
        gap = _inside(s.feet)
        assert gap.min() > -1e-3 and np.abs(gap[s.planted]).max() < 1e-3
    m = metrics.measure(record.states, record.config).summary()
    assert m["all_legs_up_frames"] == 0 and m["slide_max"] < 1e-3 and m["segment_error_max"] < 1e-4
    assert m["overstretched_frames"] == 0
    # no leg segment cuts the room on any frame (the knees bend off the wall and the ceiling at the edges), and the
    # body keeps within 20 % of its ride height above the nearest surface it stands on, at the edges too
    crossing = record.frames[metrics.segment_crossings(record.states, record.config,
                                                       record.height_at.ground).any(axis=1)]
    assert not len(crossing), crossing
    assert np.abs(metrics.surface_heights(record.states, record.height_at.ground) / 0.3 - 1.0).max() < 0.2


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
    # scrub and jump: from an empty cache straight to frames on the wall and on the ceiling, then back: the pose the
    # playback showed there, within 1e-6 m
    played = {}
    for frame in (190, 340):
        scene.frame_set(frame)
        played[frame] = bake_keys.foot_positions(armature, tips)
    preview.invalidate()
    for frame in (340, 190, 340):
        scene.frame_set(frame)
        np.testing.assert_allclose(bake_keys.foot_positions(armature, tips), played[frame], rtol=0, atol=1e-6)


def test_ground_mode_stops_at_the_wall():
    scene, name = _room("GROUND")
    record = demo.record_walk(bpy.data.objects[name], scene)
    bodies = np.array([s.body_matrix for s in record.states])
    assert np.abs(bodies[:, 2, 3] - bodies[0, 2, 3]).max() < 0.05, "a ground rig does not climb"


def test_preview_walk_climbs():
    """The Preview Walk (a constant velocity, no keys) walks up the wall too."""
    scene, name = _room(keyed=False)
    scene.frame_end = 300
    record = demo.record_walk(bpy.data.objects[name], scene)
    bodies = np.array([s.body_matrix for s in record.states])
    assert bodies[0, 1, 3] == 0.0 and bodies[-1, 2, 3] > 1.4
    assert (bodies[200:251, :3, 2] @ [0.0, -1.0, 0.0]).min() > 0.99
    m = metrics.measure(record.states, record.config).summary()
    assert m["all_legs_up_frames"] == 0 and m["slide_max"] < 1e-3 and m["overstretched_frames"] == 0
