"""Sample scene: a plain four-legged rig with nothing set up, to try the leg editor from scratch.

A dog-like armature (spine, neck and head, a tail, and legs with shoulder/hip, upper, lower, foot and
toe bones; unconnected bones with roll) stands on a ground plane in an "Environment" collection. No
leg is marked and no setting is changed: select the armature, open the sidebar's Legs tab and start.

Run with Blender's Python (the bpy module) from the checkout:
``python sample_scenes/plain_rig.py [--output sample_scenes/plain_rig.blend]``, or
``blender -b --python sample_scenes/plain_rig.py -- --output FILE``.
"""

import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

from procedural_legs.blender import creatures, scenery  # noqa: E402

NAME = "plain_rig"
OUTPUT = Path(__file__).with_name(f"{NAME}.blend")


def build():
    scene = scenery.setup_scene(frame_end=240)
    scene.name = "Plain Rig"
    environment = scenery.new_collection("Environment")
    guides = scenery.new_collection("Guides")
    ground_material = scenery.material("Ground", (0.4, 0.4, 0.4), roughness=0.9, checker=(0.5, (0.33, 0.33, 0.33)))
    scenery.terrain("Ground", np.zeros((2, 2)), size=(8.0, 8.0), collection=environment, material=ground_material)
    armature, _legs = creatures.build_creature("QUADRUPED", "Dog")
    scenery.camera_looking_at("Camera", (2.2, -2.2, 1.4), (0.0, 0.0, 0.35), lens=35.0, collection=guides)
    scenery.sun(collection=guides)
    scenery.world()
    scenery.quick_cycles(scene)
    bpy.context.view_layer.objects.active = armature
    armature.select_set(True)
    return scenery.SampleScene(NAME, armature.name, environment.name, scene.frame_start, scene.frame_end,
                               description="plain rig: nothing set up")


if __name__ == "__main__":
    scenery.run_sample_script(build, OUTPUT, description=__doc__.splitlines()[0])
