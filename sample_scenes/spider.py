"""Sample scene: a spider (eight 4-bone legs) on noise terrain, up a ramp, turning in place, down stairs.

The spider stands, walks up a ramp onto a plateau, turns a quarter turn in place, walks down a flight
of stairs onto rolling ground, turns in place again and stands.

Run with Blender's Python (the bpy module) from the checkout:
``python sample_scenes/spider.py [--output sample_scenes/spider.blend]``, or
``blender -b --python sample_scenes/spider.py -- --output FILE``. Opening the saved file, the legs are
set up and the environment chosen: press play to walk.
"""

import math
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from procedural_legs.blender import creatures, scene_motion, scenery  # noqa: E402
from procedural_legs.core import terrain  # noqa: E402

NAME = "spider"
OUTPUT = Path(__file__).with_name(f"{NAME}.blend")
FPS = 24
# The body bone carries the motion (the armature object stays at the origin): see scene_motion.key_motion.
BODY_BONE = "body"
SPEED = 0.3  # m/s
PLATEAU = 0.28  # m above the ground
STEPS, STEP_DEPTH = 4, 0.34
PLATEAU_X, PLATEAU_Y = (-1.2, 1.2), (-0.6, 0.9)  # the ramp's flat top
TURN = (0.0, 0.15)  # where it turns in place on the plateau


def build(*, speed=SPEED, ground_seed=3):
    scene = scenery.setup_scene(fps=FPS)
    scene.name = "Spider"
    environment = scenery.new_collection("Environment")
    creature = scenery.new_collection("Spider")
    guides = scenery.new_collection("Guides")

    ground_material = scenery.material("Forest Floor", (0.22, 0.25, 0.16), roughness=0.95,
                                       checker=(0.5, (0.17, 0.2, 0.12)))
    stone = scenery.material("Stone", (0.45, 0.43, 0.4), roughness=0.7)

    ground = terrain.noise(0.03, 1.3, seed=ground_seed)
    scenery.terrain("Noise Ground", ground.height_at, size=(9.0, 9.0), resolution=0.08, center=(1.2, -0.5),
                    collection=environment, material=ground_material)
    width = PLATEAU_X[1] - PLATEAU_X[0]
    ramp_length = 1.3
    scenery.ramp("Ramp", (0.0, PLATEAU_Y[0] - ramp_length), direction=(0.0, 1.0), length=ramp_length, width=width,
                 rise=PLATEAU, flat=PLATEAU_Y[1] - PLATEAU_Y[0], collection=environment, material=stone)
    stairs_foot = PLATEAU_X[1] + STEPS * STEP_DEPTH
    scenery.stairs("Stairs", (stairs_foot, TURN[1]), direction=(-1.0, 0.0), count=STEPS, rise=PLATEAU / STEPS,
                   depth=STEP_DEPTH, width=PLATEAU_Y[1] - PLATEAU_Y[0] + 0.6, collection=environment,
                   material=stone)

    armature, legs = creatures.build_creature("SPIDER", "Spider", collection=creature)
    scenery.robot_mesh(armature, legs, collection=creature, scale=0.8, name="Spider",
                       palette={"plate": (0.12, 0.07, 0.05), "frame": (0.5, 0.1, 0.05), "leg": (0.2, 0.13, 0.08),
                                "metallic": 0.0})
    scenery.setup_legs(armature, legs, environment=environment)

    start = np.array([0.0, -3.4, 0.0])
    up_ramp = scene_motion.drape(scene_motion.resample(np.array([start, [0.0, TURN[1], 0.0]]), 0.05), environment,
                            window=0.7)
    down_stairs = scene_motion.drape(
        scene_motion.resample(np.array([[TURN[0], TURN[1], 0.0], [stairs_foot + 1.3, TURN[1], 0.0]]), 0.05),
        environment, window=0.7)
    moves = [
        scene_motion.start_at(up_ramp[0]), ("hold", FPS), ("walk", up_ramp, speed),
        ("turn", -math.pi / 2, 2 * FPS), ("walk", down_stairs, speed),
        ("turn", math.pi * 0.75, 3 * FPS), ("hold", int(1.5 * FPS)),
    ]
    locations, yaws, kinds = scene_motion.choreograph(moves, fps=FPS)
    scene.frame_end = scene_motion.key_motion(armature, 1, locations, yaws, bone=BODY_BONE)
    scene_motion.path_curve("Route", np.concatenate([up_ramp, down_stairs]), collection=guides).hide_render = True

    return scenery.finish_sample(
        NAME, scene, armature, environment, guides, kinds, camera_offset=(2.4, -2.4, 1.8), moving=("walk", "turn"),
        body_bone=BODY_BONE, settle=FPS, description="spider: noise ground, a ramp, stairs, turning in place",
    )


if __name__ == "__main__":
    scenery.run_sample_script(build, OUTPUT, description=__doc__.splitlines()[0])
