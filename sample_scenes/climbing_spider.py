"""Sample scene: a spider climbing (Surface Climb): across the floor, up a wall, across the ceiling, down the far wall,
across the floor again and over a box.

A room 3 m wide, 4 m long and 1.6 m high, open on one long side (the camera looks in there), a box 0.5 m high and
1.2 m deep across its floor. The spider's body bone is keyed straight forward at 0.3 m/s: in Surface Climb the keys are
its motion on the surface under its feet, so it walks to the end wall, up it, along the ceiling, down the other end
wall and back across the floor, up the box's face, over its top, down its far face, and stands.

Run with Blender's Python (the bpy module) from the checkout:
``python sample_scenes/climbing_spider.py [--output sample_scenes/climbing_spider.blend]``, or
``blender -b --python sample_scenes/climbing_spider.py -- --output FILE``. Opening the saved file, the legs are set
up, Surface Climb on and the environment chosen: press play to walk.
"""

import math
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from procedural_legs.blender import creatures, scene_motion, scenery  # noqa: E402

NAME = "climbing_spider"
OUTPUT = Path(__file__).with_name(f"{NAME}.blend")
FPS = 24
BODY_BONE = "body"
SPEED = 0.3  # m/s
ROOM = (3.0, 4.0, 1.6)  # x (wide), y (long), z (high), m: the floor's centre at the origin
SLAB = 0.1  # m: the floor's, walls' and ceiling's thickness
START_Y = -1.3
WALK_FRAMES = 716  # frames keyed forward: floor, the box, floor, wall, ceiling, far wall, floor
BOX = ((0.0, 0.0, 0.25), (3.0, 1.0, 0.5))  # centre, size (m): across the floor, 0.8 m ahead of the spider


def room(environment, material):
    """Floor, the two end walls, the far side wall and the ceiling as slabs (the near long side open)."""
    wide, long, high = ROOM
    t = SLAB
    scenery.box("Floor", (0.0, 0.0, -t / 2), (wide, long, t), collection=environment, material=material)
    scenery.box("Ceiling", (0.0, 0.0, high + t / 2), (wide, long, t), collection=environment, material=material)
    for name, y in (("End Wall", long / 2 + t / 2), ("Far End Wall", -long / 2 - t / 2)):
        scenery.box(name, (0.0, y, high / 2), (wide, t, high + 2 * t), collection=environment, material=material)
    scenery.box("Side Wall", (wide / 2 + t / 2, 0.0, high / 2), (t, long + 2 * t, high + 2 * t),
                collection=environment, material=material)
    scenery.box("Box", *BOX, collection=environment, material=material)


def build(*, speed=SPEED):
    import bpy

    scene = scenery.setup_scene(fps=FPS)
    scene.name = "Climbing Spider"
    environment = scenery.new_collection("Environment")
    creature = scenery.new_collection("Spider")
    guides = scenery.new_collection("Guides")

    plaster = scenery.material("Plaster", (0.45, 0.42, 0.36), roughness=0.9, checker=(0.5, (0.3, 0.28, 0.24)))
    room(environment, plaster)

    armature, legs = creatures.build_creature("SPIDER", "Spider", collection=creature)
    scenery.robot_mesh(armature, legs, collection=creature, scale=0.8, name="Spider",
                       palette={"plate": (0.12, 0.07, 0.05), "frame": (0.5, 0.1, 0.05), "leg": (0.2, 0.13, 0.08),
                                "metallic": 0.0})
    scenery.setup_legs(armature, legs, environment=environment)
    settings = armature.procedural_legs
    settings.surface_mode = "CLIMB"
    settings.slope_limit = math.radians(100.0)  # from the floor up a wall (90 degrees) and on
    settings.max_ray_distance = 0.8  # rays start 0.8 m over a foothold: under the ceiling

    length = speed * WALK_FRAMES / FPS
    route = scene_motion.resample(np.array([[0.0, START_Y, 0.0], [0.0, START_Y + length, 0.0]]), 0.05)
    moves = [scene_motion.start_at(route[0]), ("hold", FPS), ("walk", route, speed), ("hold", int(1.5 * FPS))]
    locations, yaws, kinds = scene_motion.choreograph(moves, fps=FPS)
    scene.frame_end = scene_motion.key_motion(armature, 1, locations, yaws, bone=BODY_BONE)

    sample = scenery.finish_sample(
        NAME, scene, armature, environment, guides, kinds, camera_offset=(-2.6, -1.6, 0.9), moving=("walk",),
        body_bone=BODY_BONE, settle=FPS,
        description="climbing spider: floor, up a wall, the ceiling, down the far wall, the floor, over a box",
    )
    # the room seen from its open side (the chase camera would look through the walls), lit through it
    scene.camera = scenery.camera_looking_at("Room Camera", (-3.6, 0.0, 0.8), (0.0, 0.0, 0.8), lens=16.0,
                                             scene=scene, collection=guides)
    light = bpy.data.lights.new("Room Light", "AREA")
    light.energy, light.size, light.shape = 60.0, 1.2, "SQUARE"
    lamp = bpy.data.objects.new("Room Light", light)
    guides.objects.link(lamp)
    lamp.location = (-1.6, 0.0, 0.8)
    lamp.rotation_euler = (0.0, -math.pi / 2, 0.0)  # facing +x, into the room
    bpy.context.view_layer.objects.active = armature
    return sample


if __name__ == "__main__":
    scenery.run_sample_script(build, OUTPUT, description=__doc__.splitlines()[0])
