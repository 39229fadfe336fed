"""Ground raycasts: evaluated environment meshes, never the rig, one cached BVH, footholds with a slope limit."""

import math

import bpy
import numpy as np
import pytest

from procedural_legs.blender import creatures, ground


@pytest.fixture(autouse=True)
def fresh_trees():
    ground.clear()
    yield
    ground.clear()


def plane(name="Ground", size=10.0, location=(0.0, 0.0, 0.0), rotation=(0.0, 0.0, 0.0), collection=None):
    mesh = bpy.data.meshes.new(name)
    h = size / 2
    mesh.from_pydata([(-h, -h, 0), (h, -h, 0), (h, h, 0), (-h, h, 0)], [], [(0, 1, 2, 3)])
    obj = bpy.data.objects.new(name, mesh)
    (collection or bpy.context.scene.collection).objects.link(obj)
    obj.location, obj.rotation_euler = location, rotation
    return obj


def box(name, center, size, collection=None):
    mesh = bpy.data.meshes.new(name)
    sx, sy, sz = (s / 2 for s in size)
    verts = [(x, y, z) for x in (-sx, sx) for y in (-sy, sy) for z in (-sz, sz)]
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    mesh.from_pydata(verts, [], faces)
    obj = bpy.data.objects.new(name, mesh)
    (collection or bpy.context.scene.collection).objects.link(obj)
    obj.location = center
    return obj


def rig():
    obj, legs = creatures.build_creature("HEXAPOD", "Rig")
    leg = obj.procedural_legs.legs.add()
    leg.tip_bone, leg.chain_length = legs[0].bones[-1], 3
    return obj


def depsgraph():
    return bpy.context.evaluated_depsgraph_get()


def cast_down(g, xy, top=3.0, distance=10.0):
    xy = np.atleast_2d(xy)
    origins = np.column_stack([xy, np.full(len(xy), top)])
    return g(origins, np.tile([0.0, 0.0, -1.0], (len(xy), 1)), distance)


def foothold(g, xy, top=3.0, distance=10.0):
    xy = np.atleast_2d(xy)
    return g.footholds(np.column_stack([xy, np.full(len(xy), top)]), distance)


def test_core_interface_hits_world_space_surface():
    plane(location=(0.0, 0.0, 0.25), rotation=(0.0, 0.0, 0.3))
    armature = rig()
    _, g = ground.ground_for(armature, depsgraph())
    hit, points, normals = cast_down(g, [[0.5, 0.5], [20.0, 0.0]])
    assert hit.tolist() == [True, False]
    assert points.shape == (2, 3) and normals.shape == (2, 3)
    np.testing.assert_allclose(points[0], [0.5, 0.5, 0.25], atol=1e-6)
    np.testing.assert_allclose(normals[0], [0.0, 0.0, 1.0], atol=1e-6)
    np.testing.assert_array_equal(points[1], 0.0)
    # A sideways ray is a plain cast; normals face the ray even for back faces.
    hit, points, normals = g(np.array([[0.0, 0.0, -1.0]]), np.array([[0.0, 0.0, 1.0]]), 5.0)
    assert hit[0] and normals[0, 2] == pytest.approx(-1.0)
    # One direction for many rays, one ray as a plain point, and no rays at all keep the core's shapes.
    hit, points, normals = g(np.array([[0.5, 0.5, 3.0], [20.0, 0.0, 3.0]]), np.array([0.0, 0.0, -1.0]), 10.0)
    assert hit.tolist() == [True, False] and points.shape == normals.shape == (2, 3)
    hit, points, normals = g(np.array([0.5, 0.5, 3.0]), np.array([0.0, 0.0, -1.0]), 10.0)
    assert hit.tolist() == [True] and points[0, 2] == pytest.approx(0.25, abs=1e-6)
    hit, points, normals = g(np.zeros((0, 3)), np.zeros((0, 3)), 10.0)
    assert hit.dtype == bool and hit.shape == (0,) and points.shape == normals.shape == (0, 3)
    assert g.cast((0.5, 0.5, 3.0), (0.0, 0.0, -1.0), 10.0)[0][2] == pytest.approx(0.25, abs=1e-6)
    assert g.cast((20.0, 0.0, 3.0), (0.0, 0.0, -1.0), 10.0) is None


def test_modifiers_are_applied():
    ground_obj = plane(size=2.0)
    modifier = ground_obj.modifiers.new("Thick", "SOLIDIFY")
    modifier.thickness, modifier.offset = 0.4, 1.0  # solid above the plane: top at z=0.4
    armature = rig()
    _, g = ground.ground_for(armature, depsgraph())
    hit, points, _ = cast_down(g, [[0.0, 0.0]])
    assert hit[0] and points[0, 2] == pytest.approx(0.4, abs=1e-5)


def test_rig_and_its_meshes_are_never_hit():
    armature = rig()
    skinned = box("Skin", (0.0, 0.0, 1.0), (1.0, 1.0, 0.2))
    skinned.modifiers.new("Arm", "ARMATURE").object = armature
    child = box("Child", (2.0, 0.0, 1.0), (1.0, 1.0, 0.2))
    child.parent = armature
    bone_child = box("BoneChild", (-2.0, 0.0, 1.0), (1.0, 1.0, 0.2))
    bone_child.parent, bone_child.parent_type, bone_child.parent_bone = armature, "BONE", "body"
    plane()
    objects = [o.name for o in ground.environment_objects(armature, depsgraph())]
    assert objects == ["Ground"]
    _, g = ground.ground_for(armature, depsgraph())
    hit, points, _ = cast_down(g, [[0.0, 0.0], [2.0, 0.0], [-2.0, 0.0]])
    assert hit.all() and np.allclose(points[:, 2], 0.0)


def test_hidden_meshes_are_skipped_but_an_environment_collection_is_used_as_is():
    plane()
    hidden = box("Hidden", (0.0, 0.0, 0.5), (1.0, 1.0, 1.0))
    hidden.hide_set(True)
    armature = rig()
    assert [o.name for o in ground.environment_objects(armature, depsgraph())] == ["Ground"]
    collection = bpy.data.collections.new("Env")
    bpy.context.scene.collection.children.link(collection)
    collection.objects.link(hidden)
    armature.procedural_legs.environment = collection
    assert [o.name for o in ground.environment_objects(armature, depsgraph())] == ["Hidden"]
    _, g = ground.ground_for(armature, depsgraph())
    hit, points, _ = cast_down(g, [[0.0, 0.0], [3.0, 0.0]])
    assert hit.tolist() == [True, False] and points[0, 2] == pytest.approx(1.0)


def test_tree_is_built_once_and_rebuilt_only_when_the_environment_changes():
    ground_obj = plane()
    armature = rig()
    builds = ground.stats["builds"]
    first, _ = ground.tree_for(armature, depsgraph())
    same, _ = ground.tree_for(armature, depsgraph())
    assert first == same and ground.stats["builds"] == builds + 1
    ground_obj.location.z = 0.5
    moved, g_bvh = ground.tree_for(armature, depsgraph())
    assert moved != first and ground.stats["builds"] == builds + 2
    g = ground.Ground(g_bvh)
    assert cast_down(g, [[0.0, 0.0]])[1][0, 2] == pytest.approx(0.5)
    # Editing the geometry (same transform, same vertex count) is seen too.
    ground_obj.data.vertices[0].co.z = 0.3
    ground_obj.data.update()
    edited, _ = ground.tree_for(armature, depsgraph())
    assert edited != moved
    # A second rig on the same environment shares the tree.
    other = rig()
    builds = ground.stats["builds"]
    shared, _ = ground.tree_for(other, depsgraph())
    assert shared == edited and ground.stats["builds"] == builds


def test_steep_surface_is_refused_and_a_flat_one_beside_it_found():
    # A 60 degree ramp from x=1 outward, flat ground (z=0) from x<1.
    plane("Flat", size=2.0, location=(0.0, 0.0, 0.0))
    ramp = plane("Ramp", size=2.0, rotation=(0.0, -math.radians(60.0), 0.0))
    ramp.location = (1.0 + math.cos(math.radians(60.0)), 0.0, math.sin(math.radians(60.0)))
    armature = rig()
    armature.procedural_legs.slope_limit = math.radians(50.0)
    _, g = ground.ground_for(armature, depsgraph(), body_origin=(0.0, 0.0, 0.3))
    hit, points, normals = foothold(g, [[1.4, 0.0]])
    assert hit[0]
    assert points[0, 0] < 1.0 and points[0, 2] == pytest.approx(0.0, abs=1e-6)
    assert normals[0, 2] == pytest.approx(1.0)
    # With a 70 degree limit the ramp itself is fine.
    armature.procedural_legs.slope_limit = math.radians(70.0)
    _, g = ground.ground_for(armature, depsgraph(), body_origin=(0.0, 0.0, 0.3))
    hit, points, _ = foothold(g, [[1.4, 0.0]])
    assert hit[0] and points[0, 0] == pytest.approx(1.4) and points[0, 2] > 0.5


def test_ledge_beyond_an_edge_falls_back_inward():
    plane("Platform", size=2.0)  # x, y in [-1, 1]
    armature = rig()
    _, g = ground.ground_for(armature, depsgraph(), body_origin=(0.0, 0.0, 0.3))
    hit, points, _ = foothold(g, [[1.3, 0.0]], top=1.0, distance=2.0)
    assert hit[0] and points[0, 0] <= 1.0 and points[0, 2] == pytest.approx(0.0)
    # Without a body to search from, a miss stays a miss.
    g.body_origin = None
    assert not foothold(g, [[1.3, 0.0]], top=1.0, distance=2.0)[0][0]


def test_foothold_behind_a_wall_lands_in_front_of_it():
    plane("Floor", size=10.0, location=(-4.0, 0.0, 0.0))  # ends at x = 1: nothing beyond the wall
    box("Wall", (1.0, 0.0, 0.5), (0.1, 4.0, 1.0))  # wall faces at x = 0.95 and 1.05, 1 m high
    armature = rig()
    armature.procedural_legs.slope_limit = math.radians(50.0)
    _, g = ground.ground_for(armature, depsgraph(), body_origin=(0.0, 0.0, 0.3))
    # A foothold behind the wall over the void, searched from below the wall top: the wall blocks the leg.
    hit, points, _ = foothold(g, [[1.2, 0.0]], top=0.5)
    assert hit[0]
    assert points[0, 0] <= 0.95 - ground.WALL_MARGIN + 1e-6 and points[0, 2] == pytest.approx(0.0)
    # A foothold on top of the wall is a fine surface when searched from above it.
    hit, points, _ = foothold(g, [[1.0, 0.0]], top=2.0)
    assert hit[0] and points[0, 2] == pytest.approx(1.0)


def test_mesh_triangles_are_blenders_own_triangulation_in_its_order():
    """``ground.mesh_triangles`` (read through the corners) gives each loop triangle's vertices, as
    ``loop_triangles``' own ``vertices`` do, for quads, an n-gon and triangles in one mesh."""
    mesh = bpy.data.meshes.new("Mixed")
    ring = [(math.cos(a), math.sin(a), 0.3 * math.sin(3 * a)) for a in np.linspace(0.0, 2 * math.pi, 7)[:-1]]
    verts = ring + [(3, 0, 0), (4, 0, 0.2), (4, 1, 0), (3, 1, 0.4), (5, 0, 0)]
    mesh.from_pydata(verts, [], [tuple(range(6)), (6, 7, 8, 9), (7, 10, 8)])
    mesh.calc_loop_triangles()
    want = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int64)
    mesh.loop_triangles.foreach_get("vertices", want)
    got = ground.mesh_triangles(mesh)
    assert got.shape == (4 + 2 + 1, 3)
    np.testing.assert_array_equal(got, want.reshape(-1, 3))
