"""Sample scene: a dog with a skinned mesh walking, turning and trotting over rough ground (issue 13 item 4).

The dog-like armature of ``plain_rig`` (spine, chest, neck and head, a tail, four legs of upper, lower and
foot bones with a toe under each foot) carries one mesh deformed by an Armature modifier through vertex
groups (body, head, tail and legs, blended at the joints), not bone-parented pieces. Its legs are set up
by Detect Legs as a user would: each a chain (upper, lower) plus a foot (foot and toe bones, Foot Bones 2)
laid on the ground. The body bone (root) walks a curve over rolling rough ground, turns in place, trots on
and stands; the adaptive gait keeps a left/right pair from lifting together and two feet down, and changes
over from its walk to a trot (diagonal pairs) at the speed the dog's legs can walk (``gait.with_changeover``).

Run with Blender's Python (the bpy module) from the checkout:
``python sample_scenes/dog.py [--output sample_scenes/dog.blend]``, or
``blender -b --python sample_scenes/dog.py -- --output FILE``. Opening the saved file, the legs are set
up and the environment chosen: press play to walk.
"""

import dataclasses
import math
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from procedural_legs.blender import creatures, ops, scene_motion, scenery  # noqa: E402
from procedural_legs.core import terrain  # noqa: E402

NAME = "dog"
OUTPUT = Path(__file__).with_name(f"{NAME}.blend")
ROUTE = [(0.0, -3.0), (0.0, -1.8), (0.5, -0.6), (1.3, 0.2)]
ROUTE_ON = [(1.3, 0.2), (0.4, 0.9), (-0.2, 2.0), (0.1, 2.8)]
SPEED = 0.4  # m/s: a walk
TROT_SPEED = 0.9  # m/s: a trot (the dog's change-over: 0.54 m/s, back to the walk below 0.43 m/s)
FPS = 24
BODY_BONE = "root"
BODY = ("root", "spine", "chest")
LEG_SUFFIXES = ("_front.L", "_front.R", "_hind.L", "_hind.R")


def dog_bones(knee=0.13):
    """``creatures.quadruped_bones`` with the knees (elbows and hocks) bent ``knee`` m forward or back: the plain
    rig stands straight-legged (hip to ankle 99 % of the leg), which leaves a walk over rough ground no reach."""
    bones, _legs = creatures.quadruped_bones(connected=True)
    out = []
    for bone in bones:
        head, tail = np.array(bone.head, dtype=float), np.array(bone.tail, dtype=float)
        front = "_front." in bone.name
        if bone.name.startswith("upper"):
            tail[1] = head[1] + (-knee if front else knee)
        elif bone.name.startswith("lower"):
            head[1] = tail[1] + (-knee if front else knee)
        out.append(dataclasses.replace(bone, head=tuple(head.tolist()), tail=tuple(tail.tolist())))
    return out


def dog_mesh(armature, collection, fur):
    """The dog's skin: a body tube along the spine, neck and head, tail, and a tube down every leg; weights by
    distance to the bones of each part (``scenery.bone_weights``), so the joints bend smoothly."""
    bones = armature.data.bones

    def along(names, stations):
        heads = [np.array(bones[n].head_local) for n in names]
        path = np.array(heads + [np.array(bones[names[-1]].tail_local)])
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
        t = np.linspace(0.0, s[-1], stations)
        return np.column_stack([np.interp(t, s, path[:, i]) for i in range(3)]), t / s[-1]

    parts = []

    def tube(names, stations, radius, weight_bones=None):
        points, u = along(names, stations)
        vertices, faces = scenery.tube_arrays(points, radius(u), sides=10)
        parts.append((vertices, faces, scenery.bone_weights(armature, list(weight_bones or names), vertices)))

    # body: thick in the chest and hips, thinner at the waist; a little deeper than wide
    tube(BODY, 12, lambda u: np.column_stack([0.13 + 0.02 * np.cos(2 * math.pi * u), 0.15 + 0.02 * np.cos(
        2 * math.pi * u)]) * np.minimum(1.0, 0.35 + 3.0 * np.minimum(u, 1.0 - u))[:, None])
    tube(("neck", "head"), 8, lambda u: np.column_stack([0.07 - 0.02 * u, 0.08 - 0.02 * u]))
    tube(("tail1", "tail2"), 6, lambda u: 0.035 * (1.0 - 0.7 * u))
    for suffix in LEG_SUFFIXES:
        top = "shoulder" if "front" in suffix else "hip"
        names = [f"upper{suffix}", f"lower{suffix}", f"foot{suffix}", f"toe{suffix}"]
        tube(names, 10, lambda u: 0.055 * (1.0 - 0.55 * u), weight_bones=[top + suffix, *names])
    return scenery.skinned_mesh("Dog Skin", armature, parts, collection=collection, material=fur)


def build(*, speed=SPEED, trot_speed=TROT_SPEED, ground_seed=3):
    scene = scenery.setup_scene(fps=FPS)
    scene.name = "Dog"
    environment = scenery.new_collection("Environment")
    creature = scenery.new_collection("Dog")
    guides = scenery.new_collection("Guides")

    ground_material = scenery.material("Rough Ground", (0.28, 0.3, 0.18), roughness=0.95,
                                       checker=(0.5, (0.22, 0.24, 0.14)))
    fur = scenery.material("Fur", (0.45, 0.3, 0.16), roughness=0.8)
    ground = terrain.noise(0.04, 1.3, seed=ground_seed)
    scenery.terrain("Rough Ground", ground.height_at, size=(6.0, 8.0), resolution=0.08, center=(0.5, -0.3),
                    collection=environment, material=ground_material)

    armature = creatures.build_armature("Dog", dog_bones(), collection=creature)
    dog_mesh(armature, creature, fur)
    ops.detect_legs(armature)  # as a user would: chains plus feet (foot and toe bones)
    settings = armature.procedural_legs
    settings.environment = environment
    settings.body_bone = BODY_BONE
    for leg in settings.legs:  # L1 R1 front, L2 R2 hind (the gait diagram's order)
        leg.name = f"{leg.side[0]}{leg.group}"

    route = scene_motion.drape(scene_motion.smooth_path(ROUTE, spacing=0.05), environment, window=0.6)
    route_on = scene_motion.drape(scene_motion.smooth_path(ROUTE_ON, spacing=0.05), environment, window=0.6)
    curve = scene_motion.path_curve("Route", np.concatenate([route, route_on]), collection=guides)
    curve.hide_render = True
    turn = scene_motion.headings(route_on)[0] - scene_motion.headings(route)[-1]
    turn = (turn + math.pi) % (2 * math.pi) - math.pi
    moves = [scene_motion.start_at(route[0], scene_motion.headings(route)[0]), ("hold", FPS), ("walk", route, speed),
             ("turn", turn, 4 * FPS), ("walk", route_on, trot_speed), ("hold", int(1.5 * FPS))]
    locations, yaws, kinds = scene_motion.choreograph(moves, fps=FPS)
    scene.frame_end = scene_motion.key_motion(armature, 1, locations, yaws, bone=BODY_BONE)

    return scenery.finish_sample(
        NAME, scene, armature, environment, guides, kinds, camera_offset=(2.2, -2.0, 1.3), moving=("walk", "turn"),
        body_bone=BODY_BONE, settle=FPS,
        description="dog: a skinned mesh, feet, rough ground, a turn in place, walk then trot",
    )


if __name__ == "__main__":
    scenery.run_sample_script(build, OUTPUT, description=__doc__.splitlines()[0])
