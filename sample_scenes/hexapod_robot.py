"""Sample scene: the write-up's six-legged robot over rough ground, boxes and along a wall.

A hexapod armature (six 3-bone legs with hinge-limited knees) carrying a simple hard-surface mesh
(body plates, a deck, a segment and a joint block on every leg bone, each parented to its bone) walks
a curved route: over rolling rough ground, across a row of low boxes it has to step onto or over, then
close along a wall. It stands still for a second before and after the walk.

Run with Blender's Python (the bpy module) from the checkout:
``python sample_scenes/hexapod_robot.py [--output sample_scenes/hexapod_robot.blend]``,
or ``blender -b --python sample_scenes/hexapod_robot.py -- --output FILE``. Opening the saved file,
the legs are set up and the environment chosen: press play to walk.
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

NAME = "hexapod_robot"
OUTPUT = Path(__file__).with_name(f"{NAME}.blend")

# The route (xy), the obstacles on it and the wall beside it.
ROUTE = [(0.0, -4.0), (0.0, -2.6), (0.7, -1.2), (1.9, -0.2), (2.6, 1.0), (2.7, 2.4), (2.7, 4.2)]
BOXES = [  # (centre xy, size xy, height above the ground)
    ((0.25, -1.95), (0.30, 0.22), 0.07),
    ((0.75, -1.45), (0.26, 0.30), 0.09),
    ((-0.25, -1.75), (0.28, 0.26), 0.06),
    ((1.35, -0.95), (0.34, 0.24), 0.08),
]
WALL = ((3.42, 1.6), (3.42, 4.6))  # inner face ~0.7 m from the route: the left feet pass close by
SPEED = 0.35  # m/s
USE_HINGE_LIMITS = False
FPS = 24
# The body bone carries the motion (the armature object stays at the origin): see scene_motion.key_motion.
BODY_BONE = "body"


def build(*, speed=SPEED, ground_seed=7):
    scene = scenery.setup_scene(fps=FPS)
    scene.name = "Hexapod Robot"
    environment = scenery.new_collection("Environment")
    robot = scenery.new_collection("Robot")
    guides = scenery.new_collection("Guides")

    ground_material = scenery.material("Rough Ground", (0.3, 0.26, 0.2), roughness=0.9,
                                       checker=(0.5, (0.24, 0.2, 0.15)))
    block_material = scenery.material("Crate", (0.2, 0.32, 0.45), roughness=0.5)
    wall_material = scenery.material("Concrete", (0.5, 0.5, 0.48), roughness=0.8)

    ground = terrain.noise(0.035, 1.1, seed=ground_seed)
    scenery.terrain("Rough Ground", ground.height_at, size=(9.0, 11.0), resolution=0.08, center=(1.3, 0.2),
                    collection=environment, material=ground_material)
    for index, (centre, size, height) in enumerate(BOXES):
        base = float(ground.height_at(np.array([centre]))[0])
        bottom = base - 0.1
        top = base + height
        scenery.box(f"Box {index + 1}", (centre[0], centre[1], (top + bottom) / 2), (*size, top - bottom),
                    rotation_z=0.3 * index, collection=environment, material=block_material)
    scenery.wall("Wall", *WALL, height=0.8, thickness=0.15, base=-0.2, collection=environment,
                 material=wall_material)

    armature, legs = creatures.build_creature("HEXAPOD", "Hexapod", collection=robot)
    scenery.hinge_rolls(armature, legs)
    scenery.robot_mesh(armature, legs, collection=robot)
    # Knees bend about each leg's plane normal (the bones' X axes, see hinge_rolls) within these angles.
    # The walk's hinge limits keep the knee axes fixed in the body, so a foot that steps out of its
    # leg's rest plane cannot be reached: until the hip turns the axes, the knees stay hinge-like through
    # the upward bias alone and the limits are stored but off (USE_HINGE_LIMITS).
    scenery.setup_legs(
        armature, legs, environment=environment, limit_mode="HINGE" if USE_HINGE_LIMITS else "NONE",
        limit_min_angle=math.radians(-150.0), limit_max_angle=math.radians(60.0),
    )

    route = scene_motion.drape(scene_motion.smooth_path(ROUTE, spacing=0.05), environment, window=0.8)
    curve = scene_motion.path_curve("Route", route, collection=guides)
    curve.hide_render = True
    moves = [scene_motion.start_at(route[0], scene_motion.headings(route)[0]), ("hold", FPS), ("walk", route, speed),
             ("hold", int(1.5 * FPS))]
    locations, yaws, kinds = scene_motion.choreograph(moves, fps=FPS)
    last = scene_motion.key_motion(armature, 1, locations, yaws, bone=BODY_BONE)
    scene.frame_end = last

    return scenery.finish_sample(
        NAME, scene, armature, environment, guides, kinds, camera_offset=(-1.9, -2.2, 1.35), body_bone=BODY_BONE,
        settle=FPS, description="hexapod robot: rough ground, boxes, a wall",
    )


if __name__ == "__main__":
    scenery.run_sample_script(build, OUTPUT, description=__doc__.splitlines()[0])
