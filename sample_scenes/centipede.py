"""Sample scene: a centipede with 44 legs following a winding path (the scale case).

Twenty-two pairs of 2-bone legs on one long body follow a gently winding route over slightly uneven
ground with a ripple gait (each side's legs step in overlapping waves).

Run with Blender's Python (the bpy module) from the checkout:
``python sample_scenes/centipede.py [--output sample_scenes/centipede.blend]``, or
``blender -b --python sample_scenes/centipede.py -- --output FILE``. Opening the saved file, the legs
are set up and the environment chosen: press play to walk.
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

NAME = "centipede"
OUTPUT = Path(__file__).with_name(f"{NAME}.blend")
FPS = 24
# The body bone carries the motion (the armature object stays at the origin): see scene_motion.key_motion.
BODY_BONE = "body"
PAIRS = 22
SPEED = 0.22  # m/s


def winding_route(length=5.5, amplitude=0.45, wavelength=6.0, start=-3.0):
    y = np.linspace(start, start + length, 200)
    x = amplitude * np.sin(2 * math.pi * (y - start) / wavelength)
    return np.column_stack([x, y, np.zeros_like(y)])


def build(*, speed=SPEED, pairs=PAIRS, ground_seed=11):
    scene = scenery.setup_scene(fps=FPS)
    scene.name = "Centipede"
    environment = scenery.new_collection("Environment")
    creature = scenery.new_collection("Centipede")
    guides = scenery.new_collection("Guides")
    ground_material = scenery.material("Sand", (0.45, 0.38, 0.27), roughness=0.95, checker=(0.5, (0.38, 0.31, 0.21)))

    ground = terrain.noise(0.015, 1.0, seed=ground_seed)
    scenery.terrain("Sand", ground.height_at, size=(5.0, 13.0), resolution=0.1, center=(0.0, 0.5),
                    collection=environment, material=ground_material)

    armature, legs = creatures.build_creature("CENTIPEDE", "Centipede", collection=creature, pairs=pairs)
    scenery.robot_mesh(armature, legs, collection=creature, scale=0.5, name="Centipede",
                       palette={"plate": (0.45, 0.1, 0.04), "frame": (0.1, 0.04, 0.02), "leg": (0.85, 0.55, 0.2),
                                "metallic": 0.0})
    scenery.setup_legs(armature, legs, environment=environment, gait="RIPPLE")
    armature.procedural_legs.stride = 0.18
    armature.procedural_legs.max_airborne = pairs  # half the legs may swing at once

    route = scene_motion.drape(scene_motion.resample(winding_route(), 0.05), environment, window=1.5)
    scene_motion.path_curve("Route", route, collection=guides).hide_render = True
    moves = [scene_motion.start_at(route[0], scene_motion.headings(route)[0]), ("hold", FPS), ("walk", route, speed),
             ("hold", int(1.5 * FPS))]
    locations, yaws, kinds = scene_motion.choreograph(moves, fps=FPS)
    scene.frame_end = scene_motion.key_motion(armature, 1, locations, yaws, bone=BODY_BONE)

    return scenery.finish_sample(
        NAME, scene, armature, environment, guides, kinds, camera_offset=(-2.0, -2.3, 1.5), body_bone=BODY_BONE,
        settle=FPS, description=f"centipede: {2 * pairs} legs on a winding path",
    )


if __name__ == "__main__":
    scenery.run_sample_script(build, OUTPUT, description=__doc__.splitlines()[0])
