"""The environment the feet stand on as users build it: collection instances (an Empty showing a collection of
ground meshes, nested, offset), and what the Problems box, the preview and the bake make of them."""

import math

import bpy
import numpy as np
import pytest
from test_preview import hexapod, tip_world

from procedural_legs.blender import bake_samplers, ground, preview, problems, scenery

FRAMES = range(1, 49)


def plane(name, size=40.0, z=0.0, collection=None):
    h = size / 2
    return scenery.mesh_from_arrays(name, np.array([(-h, -h, z), (h, -h, z), (h, h, z), (-h, h, z)]),
                                    [(0, 1, 2, 3)], collection=collection)


def instance(name, collection, location=(0.0, 0.0, 0.0), rotation_z=0.0, parent_collection=None):
    """An Empty showing ``collection`` (not linked to the scene itself, as a kit of ground pieces is)."""
    empty = bpy.data.objects.new(name, None)
    empty.instance_type, empty.instance_collection = "COLLECTION", collection
    empty.location, empty.rotation_euler.z = location, rotation_z
    (parent_collection or bpy.context.scene.collection).objects.link(empty)
    return empty


def depsgraph():
    return bpy.context.evaluated_depsgraph_get()


def cast_down(g, xy, top=3.0):
    xy = np.atleast_2d(xy)
    return g(np.column_stack([xy, np.full(len(xy), top)]), np.array([0.0, 0.0, -1.0]), 10.0)


def instanced_world_triangles():
    """The world positions Blender itself shows every instanced mesh's vertices at (``object_instances``)."""
    out = {}
    for inst in depsgraph().object_instances:
        if inst.is_instance and inst.object.type == "MESH":
            m = np.array(inst.matrix_world)
            co = np.array([tuple(v.co) for v in inst.object.data.vertices])
            out.setdefault(inst.object.name, []).append(co @ m[:3, :3].T + m[:3, 3])
    return out


def test_a_collection_instance_is_ground_where_blender_shows_it():
    kit = bpy.data.collections.new("Kit")  # a step 0.2 m high under its instance offset
    kit.instance_offset = (0.0, 0.0, 0.1)
    step = plane("Step", size=2.0, z=0.3, collection=kit)
    step.rotation_euler.z = 0.4
    inner = bpy.data.collections.new("Inner")  # nested: a collection instance inside the kit
    plane("Tile", size=1.0, z=0.05, collection=inner)
    instance("InnerInst", inner, location=(3.0, 0.0, 0.0), parent_collection=kit)
    outer = instance("KitInst", kit, location=(1.0, 2.0, 0.0), rotation_z=math.radians(30.0))
    outer.scale = (2.0, 2.0, 2.0)
    obj, _legs = hexapod()
    assert [o.name for o in ground.environment_objects(obj, depsgraph())] == ["KitInst"]
    assert problems.find_problems(obj) == []
    placed = ground.placed(ground.environment_objects(obj, depsgraph()), depsgraph())
    assert [name for name, _obj, _matrix in placed] == ["KitInst/InnerInst/Tile", "KitInst/Step"]
    _, g = ground.ground_for(obj, depsgraph())
    shown = instanced_world_triangles()
    assert set(shown) == {"Step", "Tile"}
    for name, z in (("Step", 2 * (0.3 - 0.1)), ("Tile", 2 * (0.05 - 0.1))):
        corners = shown[name][0]
        np.testing.assert_allclose(corners[:, 2], z, atol=1e-6)
        centre = corners.mean(axis=0)
        hit, points, _ = cast_down(g, [centre[:2]])
        assert hit[0] and points[0, 2] == pytest.approx(z, abs=1e-6)
    assert cast_down(g, [[-10.0, -10.0]])[0].tolist() == [False]
    # Moving the instance moves the ground (a new tree, as for any object).
    first = ground.tree_for(obj, depsgraph())[0]
    outer.location.z = 0.5
    assert ground.tree_for(obj, depsgraph())[0] != first


def test_an_environment_collection_holding_only_a_collection_instance_is_walked_on():
    kit = bpy.data.collections.new("Kit")
    plane("Floor", z=0.2, collection=kit)
    env = bpy.data.collections.new("Env")
    bpy.context.scene.collection.children.link(env)
    instance("FloorInst", kit, parent_collection=env)
    plane("Below", z=-0.5)  # outside the environment: never stood on
    obj, legs = hexapod()
    obj.procedural_legs.environment = env
    assert problems.find_problems(obj) == []
    obj.procedural_legs.live_preview = True
    scene = bpy.context.scene
    down = []
    for frame in FRAMES:
        scene.frame_set(frame)
        assert preview.status(obj) is None
        z = tip_world(obj, legs)[:, 2]
        assert np.isfinite(z).all() and z.min() > 0.2 - 1e-5
        down.append(np.isclose(z, 0.2, atol=1e-5).sum())
    assert min(down) >= 3  # planted on the instanced floor, never all in the air
    played = {frame: tip_world(obj, legs) for frame in FRAMES if scene.frame_set(frame) is None}
    # The bake (direct: the instance stands still) reproduces the preview.
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.procedural_legs.bake(frame_start=FRAMES[0], frame_end=FRAMES[-1]) == {"FINISHED"}
    for frame in FRAMES:
        scene.frame_set(frame)
        np.testing.assert_allclose(tip_world(obj, legs), played[frame], rtol=0, atol=1e-6)
    # An instancer that moves makes the ground move: the direct bake refuses it (baked frame by frame).
    instancer = bpy.data.objects["FloorInst"]
    instancer.keyframe_insert("location", frame=1)
    assert "'FloorInst' is animated" in bake_samplers._ground_moves(obj, depsgraph())
    instancer.animation_data_clear()
    kit.objects["Floor"].keyframe_insert("location", frame=1)
    assert "'Floor' is animated" in bake_samplers._ground_moves(obj, depsgraph())
    kit.objects["Floor"].animation_data_clear()
    # A collection instance of a collection without geometry is still no ground.
    empty_kit = bpy.data.collections.new("EmptyKit")
    empty_kit.objects.link(bpy.data.objects.new("Marker", None))
    env.objects.unlink(bpy.data.objects["FloorInst"])
    instance("EmptyInst", empty_kit, parent_collection=env)
    assert [p.code for p in problems.find_problems(obj)] == [problems.NO_ENVIRONMENT]


def test_an_environment_of_curves_and_texts_without_faces_is_a_problem_and_a_filled_text_is_ground():
    env = bpy.data.collections.new("Env")
    bpy.context.scene.collection.children.link(env)
    path = bpy.data.curves.new("Path", "CURVE")  # a 3D path (as Follow Path uses): edges, no faces
    path.dimensions = "3D"
    spline = path.splines.new("POLY")
    spline.points.add(1)
    spline.points[1].co = (0.0, 5.0, 0.0, 1.0)
    env.objects.link(bpy.data.objects.new("Path", path))
    env.objects.link(bpy.data.objects.new("Marker", None))
    edges = bpy.data.meshes.new("Edges")
    edges.from_pydata([(-1, 0, 0), (1, 0, 0)], [(0, 1)], [])
    env.objects.link(bpy.data.objects.new("Edges", edges))
    obj, _legs = hexapod()
    obj.procedural_legs.environment = env
    found = problems.find_problems(obj)
    assert [p.code for p in found] == [problems.NO_ENVIRONMENT]
    assert "no faces for the feet to stand on" in found[0].message
    bpy.context.view_layer.objects.active = obj
    with pytest.raises(RuntimeError, match="no faces for the feet to stand on"):
        bpy.ops.procedural_legs.bake(frame_start=1, frame_end=10)
    # A text's characters are filled: ground where they are.
    text = bpy.data.curves.new("Word", "FONT")
    text.body, text.size = "H", 2.0
    word = bpy.data.objects.new("Word", text)
    word.location.z = 0.1
    env.objects.link(word)
    assert problems.find_problems(obj) == []
    _, g = ground.ground_for(obj, depsgraph())
    hit, points, _ = cast_down(g, [[0.2, 0.7]])
    assert hit[0] and points[0, 2] == pytest.approx(0.1, abs=1e-6)


def test_modifiers_unapplied_transforms_and_linked_duplicates_are_ground_as_shown():
    """Array, Displace and Subdivision under an unapplied scale and rotation, a linked duplicate, and an object
    disabled in viewports (not in the viewport's depsgraph: not ground)."""
    tile = plane("Tile", size=1.0)
    tile.scale, tile.rotation_euler.z = (2.0, 2.0, 2.0), math.pi / 2  # 2 m square, turned a quarter
    array = tile.modifiers.new("Array", "ARRAY")  # along the tile's local x: the world's y after the turn
    array.count = 4
    tile.modifiers.new("Subdivision", "SUBSURF").levels = 1
    displace = tile.modifiers.new("Displace", "DISPLACE")  # no texture: every vertex along its normal
    displace.strength, displace.mid_level = 0.15, 0.0  # local: 0.3 m in the world under the scale
    twin = bpy.data.objects.new("Twin", tile.data)  # a linked duplicate, without the modifiers
    bpy.context.scene.collection.objects.link(twin)
    twin.location = (5.0, 0.0, 0.4)
    off = plane("Off", size=40.0, z=1.0)
    off.hide_viewport = True
    obj, _legs = hexapod()
    assert [o.name for o in ground.environment_objects(obj, depsgraph())] == ["Tile", "Twin"]
    _, g = ground.ground_for(obj, depsgraph())
    hit, points, _ = cast_down(g, [[0.0, 0.0], [0.0, 6.5], [0.0, 7.5], [5.0, 0.5], [5.0, 1.5]])
    assert hit.tolist() == [True, True, False, True, False]
    np.testing.assert_allclose(points[[0, 1, 3], 2], [0.3, 0.3, 0.4], atol=1e-5)


def test_an_environment_collection_holding_the_rig_and_its_meshes_stands_on_the_rest_only():
    env = bpy.data.collections.new("Everything")
    bpy.context.scene.collection.children.link(env)
    plane("Floor", z=0.05, collection=env)
    obj, legs = hexapod()
    env.objects.link(obj)
    shell = scenery.bone_parented_mesh("Shell", obj, "body", np.array([(-1, -1, 0), (1, -1, 0), (1, 1, 0),
                                                                          (-1, 1, 0)]) * 0.6, [(0, 1, 2, 3)],
                                       collection=env)
    skin = plane("Skin", size=3.0, z=0.2, collection=env)
    skin.modifiers.new("Armature", "ARMATURE").object = obj
    obj.procedural_legs.environment = env
    assert [o.name for o in ground.environment_objects(obj, depsgraph())] == ["Floor"]
    assert shell.name in env.objects and problems.find_problems(obj) == []
    obj.procedural_legs.live_preview = True
    for frame in FRAMES:
        bpy.context.scene.frame_set(frame)
        z = tip_world(obj, legs)[:, 2]
        assert preview.status(obj) is None and z.min() > 0.05 - 1e-5 and np.isclose(z, 0.05, atol=1e-5).sum() >= 3
