"""The sample scenes: each script builds its scene headless from an empty file, the walk meets the
issue's thresholds over every frame (planted feet slide < 1 mm, nothing sinks > 1 mm, never all feet in
the air, no steps while standing), the posed rig matches the walk, and the saved files stay small."""

import subprocess
import sys

import bpy
import numpy as np
import pytest

from procedural_legs import demo
from procedural_legs.blender import bake_keys
from procedural_legs.core import metrics

WALKING = ["hexapod_robot", "spider", "centipede"]
CLIMBING = ["climbing_spider"]  # Surface Climb: its floor is not the only ground (no heights from above)
ALL = [*WALKING, "plain_rig", "dog", *CLIMBING]
MAX_BLEND_BYTES = 2 * 1024 * 1024


@pytest.fixture(scope="module")
def walks():
    """Each walking scene built and simulated once for the module: (sample, record, metrics summary)."""
    out = {}
    for name in [*WALKING, *CLIMBING]:
        sample = demo.build_sample(name)
        obj = bpy.data.objects[sample.rig]
        record = demo.record_walk(obj, bpy.context.scene)
        out[name] = (sample, record, demo.measure(record)[1])
    bpy.ops.wm.read_homefile(use_empty=True)
    return out


@pytest.mark.parametrize("name", WALKING)
def test_sample_walk_meets_the_metrics(walks, name):
    sample, record, m = walks[name]
    assert m["frames"] == sample.frame_end - sample.frame_start + 1 > 200
    assert m["slide_max"] < demo.MAX_SLIDE
    assert m["penetration_max"] < demo.MAX_PENETRATION
    assert m["all_legs_up_frames"] == 0
    assert m["airborne_max"] < m["legs"]
    assert m["steps_min"] >= 5, "every leg walks"
    assert m["unstable_frames"] == 0, "the body stays over its support polygon"
    assert m["segment_error_max"] < 1e-6
    standing = demo.steps_while_standing(record, sample.standing, sample.settle)
    assert len(standing) >= 2, "the scene stands before and after walking"
    assert all(steps == 0 for _range, steps in standing), standing


@pytest.mark.parametrize("name", [
    "hexapod_robot", "spider", "centipede", "climbing_spider"])
def test_no_leg_segment_crosses_the_environment(walks, name):
    """Issue 15 item 3: a ray from every joint to the next against the environment's BVH hits nothing before
    it (the foot's touch at the chain's end aside), on every frame: before the foothold search refused
    footholds whose line to the hip crosses the environment, the hexapod's shins cut a box on 22 of 702 frames
    and the spider's its stairs' nosings on 32 of 803."""
    _sample, record, _m = walks[name]
    crossing = metrics.segment_crossings(record.states, record.config, record.height_at.ground)
    assert not crossing.any(), [int(f) for f in record.frames[crossing.any(axis=1)]]


def test_no_dog_leg_segment_crosses_the_environment():
    sample = demo.build_sample("dog")
    record = demo.record_walk(bpy.data.objects[sample.rig], bpy.context.scene)
    assert len(record.states) > 400
    crossing = metrics.segment_crossings(record.states, record.config, record.height_at.ground)
    assert not crossing.any(), [int(f) for f in record.frames[crossing.any(axis=1)]]


def test_spider_turns_in_place_and_climbs(walks):
    sample, record, _m = walks["spider"]
    bodies = np.array([s.body_matrix for s in record.states])
    yaw = np.unwrap(np.arctan2(-bodies[:, 0, 1], bodies[:, 1, 1]))
    still = np.linalg.norm(np.diff(bodies[:, :2, 3], axis=0), axis=1) < 2e-3
    assert np.abs(np.diff(yaw))[still].sum() > np.radians(150), "it turns in place"
    assert bodies[:, 2, 3].max() - bodies[0, 2, 3] > 0.2, "up the ramp onto the plateau"
    steps = record.states[-1].steps - record.states[0].steps
    assert steps.min() >= 10


def test_climbing_spider_goes_round_the_room(walks):
    """Issue 15 item 4: across the floor, up the end wall, along the ceiling, down the far end wall and back across the
    floor; every planted foot on a surface (a ray back along its normal from 5 mm over it meets the surface there),
    the body within 20 % of its ride height above the surface under it, planted feet never slide, never all up."""
    sample, record, _m = walks["climbing_spider"]
    bodies = np.array([s.body_matrix for s in record.states])
    up = bodies[:, :3, 2]
    assert (up @ [0.0, -1.0, 0.0]).max() > 0.99 and (up @ [0.0, 0.0, -1.0]).max() > 0.99, "on the wall, the ceiling"
    assert (up @ [0.0, 1.0, 0.0]).max() > 0.99, "down the far wall"
    assert bodies[:, 2, 3].max() > 1.2 and abs(bodies[-1, 2, 3] - 0.3) < 0.01 and bodies[-1, 2, 2] > 0.99, "back down"
    for s in record.states:
        feet, normals = s.feet[s.planted], s.normals[s.planted]
        hit, pts, _ = record.height_at.ground(feet + 5e-3 * normals, -normals, 0.02)
        assert np.asarray(hit).all() and np.abs(np.linalg.norm(np.asarray(pts) - feet, axis=1)).max() < 1e-3
    assert np.abs(metrics.surface_heights(record.states, record.height_at.ground) / 0.3 - 1.0).max() < 0.2
    m = metrics.measure(record.states, record.config).summary()
    assert m["slide_max"] < demo.MAX_SLIDE and m["all_legs_up_frames"] == 0 and m["overstretched_frames"] == 0
    assert m["segment_error_max"] < 1e-6 and m["steps_min"] >= 10


def test_centipede_is_the_scale_case(walks):
    _sample, record, m = walks["centipede"]
    assert m["legs"] >= 40
    bodies = np.array([s.body_matrix for s in record.states])
    heading = np.arctan2(-bodies[:, 0, 1], bodies[:, 1, 1])
    assert np.ptp(heading) > np.radians(20), "the path winds"


def test_hexapod_robot_has_a_bone_parented_mesh_boxes_and_a_wall():
    sample = demo.build_sample("hexapod_robot")
    obj = bpy.data.objects[sample.rig]
    parts = [o for o in bpy.data.objects if o.type == "MESH" and o.parent == obj]
    assert len(parts) >= 3 + 6 * 3
    assert all(o.parent_type == "BONE" and o.parent_bone in obj.data.bones for o in parts)
    environment = bpy.data.collections[sample.environment]
    assert obj.procedural_legs.environment == environment
    names = {o.name for o in environment.all_objects}
    assert "Wall" in names and sum(n.startswith("Box") for n in names) >= 3
    assert not set(o.name for o in parts) & names, "the robot's own mesh is not ground"
    assert len(obj.procedural_legs.legs) == 6
    assert all(leg.chain_length == 3 for leg in obj.procedural_legs.legs)


def test_posed_hexapod_feet_stay_put_and_on_the_ground():
    """The live preview's pose of the real bones (not only the core's state): foot tips of planted
    feet do not slide and no foot tip goes below the ground."""
    sample = demo.build_sample("hexapod_robot")
    scene = bpy.context.scene
    obj = bpy.data.objects[sample.rig]
    frames = range(sample.frame_start, min(sample.frame_end, sample.frame_start + 260))
    record = demo.record_walk(obj, scene, frames.start, frames.stop - 1)
    tips = [leg.tip_bone for leg in obj.procedural_legs.legs if leg.enabled]
    assert obj.procedural_legs.live_preview
    feet = []
    for frame in frames:
        scene.frame_set(frame)
        feet.append(bake_keys.foot_positions(obj, tips))
    feet = np.array(feet)
    planted = record.contacts
    both = planted[1:] & planted[:-1]
    slide = np.linalg.norm(np.diff(feet, axis=0), axis=2)[both]
    assert slide.max() < demo.MAX_SLIDE
    ground = record.height_at(feet.reshape(-1, 3)[:, :2]).reshape(len(feet), -1)
    assert (ground - feet[..., 2]).max() < demo.MAX_PENETRATION


def test_plain_rig_has_nothing_set_up():
    sample = demo.build_sample("plain_rig")
    obj = bpy.data.objects[sample.rig]
    settings = obj.procedural_legs
    assert obj.type == "ARMATURE" and len(obj.data.bones) > 10
    assert len(settings.legs) == 0 and settings.environment is None and not settings.live_preview
    assert obj.animation_data is None


def test_sample_scripts_run_headless_and_save_small_files(tmp_path):
    """Every script as a user runs it (its own process), then the saved file opened again."""
    outputs = {}
    for name in ALL:
        path = tmp_path / f"{name}.blend"
        done = subprocess.run([sys.executable, str(demo.SAMPLES / f"{name}.py"), "--output", str(path)],
                              capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
        assert path.exists() and 0 < path.stat().st_size < MAX_BLEND_BYTES
        outputs[name] = path
    for name in [*WALKING, *CLIMBING]:
        bpy.ops.wm.open_mainfile(filepath=str(outputs[name]))
        armatures = [o for o in bpy.data.objects if o.type == "ARMATURE"]
        assert len(armatures) == 1
        settings = armatures[0].procedural_legs
        assert len(settings.legs) >= 6 and settings.environment is not None and settings.live_preview
        assert bpy.context.scene.frame_end > 200


@pytest.mark.parametrize("name", ALL)
def test_committed_sample_blend_is_small_and_opens_here(name):
    """The committed files are saved by Blender 4.2 (5.0's files do not open in 4.2): they open on every
    supported version with their setup."""
    path = demo.SAMPLES / f"{name}.blend"
    assert path.exists(), f"run: python sample_scenes/{name}.py (with Blender 4.2's bpy)"
    assert path.stat().st_size < MAX_BLEND_BYTES
    bpy.ops.wm.open_mainfile(filepath=str(path))
    armatures = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    assert len(armatures) == 1
    legs = {"hexapod_robot": 6, "spider": 8, "centipede": 44, "dog": 4, "climbing_spider": 8}
    assert len(armatures[0].procedural_legs.legs) == legs.get(name, 0)


def test_follow_path_motion_becomes_keys_the_walk_follows():
    from procedural_legs.blender import creatures, scene_motion, scenery

    scenery.ensure_registered()
    scene = scenery.setup_scene(frame_end=60)
    environment = scenery.new_collection("Environment")
    scenery.terrain("Ground", np.zeros((2, 2)), size=(8.0, 8.0), collection=environment)
    armature, legs = creatures.build_creature("HEXAPOD", "Hexapod")
    scenery.setup_legs(armature, legs, environment=environment)
    route = scene_motion.smooth_path([(0.0, 0.0), (0.3, 1.0), (1.0, 1.8)], spacing=0.05)
    curve = scene_motion.path_curve("Route", route)
    scene_motion.follow_path(armature, curve, 10, 50)
    scene.frame_set(50)
    end = np.array(armature.matrix_world.translation)
    locations, _yaws = scene_motion.keys_from_follow_path(armature, 1, 60, bone="body")
    assert not armature.constraints
    np.testing.assert_allclose(locations[49], end, atol=1e-5)
    np.testing.assert_allclose(locations[-1, :2], route[-1, :2], atol=1e-3)
    record = demo.record_walk(armature, scene)
    body_end = record.states[49].body_matrix[:2, 3]
    assert np.linalg.norm(body_end - end[:2]) < 0.05, "the walk moves with the keyed body"
    assert demo.measure(record)[1]["steps_total"] > 0
