"""The dog sample scene (issue 13 item 4): the committed .blend loads with its legs set up (chains plus feet), its
mesh is skinned (an Armature modifier and vertex groups, no bone-parented pieces), the live preview walks it over
the rough ground (the mesh deforms with the legs; the pair rule and two feet down while walking; no steps while
standing), walks then trots (diagonal pairs) and the bake keys the walk the preview shows."""

import bpy
import numpy as np
import pytest

from procedural_legs import demo
from procedural_legs.blender import bake, preview

FRAMES = 150  # the start (a second standing) and the first metres of the walk


@pytest.fixture
def dog():
    bpy.ops.wm.open_mainfile(filepath=str(demo.SAMPLES / "dog.blend"))
    armatures = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    assert len(armatures) == 1
    return armatures[0]


def _skin(obj):
    return [o for o in bpy.data.objects if o.type == "MESH" and o.parent == obj]


def test_dog_loads_with_feet_and_a_skinned_mesh(dog):
    settings = dog.procedural_legs
    assert [leg.name for leg in settings.legs] == ["L1", "R1", "L2", "R2"]
    assert all(leg.foot_bones == 2 and leg.tip_bone.startswith("foot_") for leg in settings.legs)
    assert settings.environment is not None and settings.live_preview and settings.body_bone == "root"
    skins = _skin(dog)
    assert len(skins) == 1 and skins[0].parent_type == "OBJECT"
    modifiers = [m for m in skins[0].modifiers if m.type == "ARMATURE"]
    assert len(modifiers) == 1 and modifiers[0].object == dog
    groups = {g.name for g in skins[0].vertex_groups}
    assert {"root", "spine", "chest", "head", "toe_front.L", "lower_hind.R"} <= groups
    assert all(name in dog.data.bones for name in groups)
    assert not [o for o in bpy.data.objects if o.parent_type == "BONE"]


def test_dog_previews_and_bakes(dog):
    scene = bpy.context.scene
    skin = _skin(dog)[0]
    rest = np.array([v.co for v in skin.data.vertices])
    toes = [f"toe{s}" for s in ("_front.L", "_front.R", "_hind.L", "_hind.R")]
    tracks, deformed = [], []
    for frame in range(scene.frame_start, scene.frame_start + FRAMES):
        scene.frame_set(frame)
        tracks.append([tuple(dog.matrix_world @ dog.pose.bones[t].tail) for t in toes])
        if frame % 50 == 0:
            evaluated = skin.evaluated_get(bpy.context.evaluated_depsgraph_get()).to_mesh()
            deformed.append(np.array([v.co for v in evaluated.vertices]))
            skin.evaluated_get(bpy.context.evaluated_depsgraph_get()).to_mesh_clear()
    tracks = np.array(tracks)
    walk = preview.walk_of(dog)
    assert walk is not None
    states = [walk.states[f] for f in range(scene.frame_start, scene.frame_start + FRAMES)]
    air = np.array([s.airborne for s in states])
    steps = np.array([s.steps for s in states])
    assert (steps[-1] - steps[0]).min() >= 3, "every leg walks"
    assert not (air[:, 0] & air[:, 1]).any() and not (air[:, 2] & air[:, 3]).any()
    assert air.sum(axis=1).max() <= 2
    assert (steps[24] == steps[0]).all(), "standing for the first second: no steps"
    assert np.ptp(tracks[:, :, 1], axis=0).min() > 0.3, "the toes go along"
    assert all(np.abs(d - rest).max() > 0.3 for d in deformed), "the skin moves with the bones"
    # The bake keys what the preview posed (every leg bone's tail, feet included, within 0.1 mm), and its own
    # verify measures the same points: the ends of the whole legs, toes included (it used to measure the tip
    # bones against the toes, 4 cm off on every frame).
    dog.procedural_legs.live_preview = False
    result = bake.bake(dog, scene.frame_start, scene.frame_start + FRAMES - 1, scene=scene, verify=True)
    assert result.keys > 1000 and dog.animation_data.action.name == result.action_name
    assert result.method == "direct" and result.verified and result.max_foot_error < 1e-4
    baked = []
    for frame in range(scene.frame_start, scene.frame_start + FRAMES):
        scene.frame_set(frame)
        baked.append([tuple(dog.matrix_world @ dog.pose.bones[t].tail) for t in toes])
    np.testing.assert_allclose(np.array(baked), tracks, atol=1e-4)


def _lift_groups(air, frames):
    """[(frame, {legs})] of the lifts in ``frames`` (a range of indices into ``air``), lifts within a frame of the
    group's first joined."""
    groups = []
    for f in frames:
        for leg in np.flatnonzero(air[f] & ~air[f - 1]).tolist():
            if groups and f - groups[-1][0] <= 1 and leg not in groups[-1][1]:
                groups[-1][1].add(leg)
            else:
                groups.append((f, {leg}))
    return groups


def test_dog_walks_then_trots(dog):
    """The walk (0.4 m/s) and the turn in place are walked, one foot lifting at a time in the main; the last stretch
    (0.9 m/s, over the dog's change-over speed of 0.54 m/s) is trotted: one span of trot frames (no flicker
    between the gaits), its lifts in diagonal pairs (L1 with R2, R1 with L2); the pair rule and two feet down
    throughout."""
    scene = bpy.context.scene
    for frame in range(scene.frame_start, scene.frame_end + 1):
        scene.frame_set(frame)
    walk = preview.walk_of(dog)
    states = [walk.states[f] for f in range(scene.frame_start, scene.frame_end + 1)]
    fast = np.array([s.fast for s in states])
    air = np.array([s.airborne for s in states])
    assert not (air[:, 0] & air[:, 1]).any() and not (air[:, 2] & air[:, 3]).any()
    assert air.sum(axis=1).max() <= 2
    trot = np.flatnonzero(fast)
    assert len(trot) >= 60 and np.all(np.diff(trot) == 1), "one span of trot"
    assert trot[0] > 0.6 * len(states), "the walk and the turn come first"
    walking = _lift_groups(air, range(1, trot[0]))
    assert len(walking) >= 30 and sum(len(legs) == 1 for _, legs in walking) >= 0.8 * len(walking)
    trotting = _lift_groups(air, range(trot[0] + 12, trot[-1] + 1))  # after the first strides of the change-over
    diagonal = [legs for _, legs in trotting if legs in ({0, 3}, {1, 2})]
    assert len(trotting) >= 8 and len(diagonal) >= 0.8 * len(trotting), trotting
