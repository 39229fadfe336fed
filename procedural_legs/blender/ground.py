"""Ground under the feet: one BVH over the environment's evaluated meshes, in world space.

The walk core asks the ground through a plain function (``procedural_legs.core`` never sees bpy)::

    ground(origins (N,3), directions (N,3) unit, max_distance) -> hit (N,) bool, points (N,3), normals (N,3)

``Ground`` is that function over a ``mathutils.bvhtree.BVHTree``. The tree is built from the evaluated
meshes (modifiers applied; collection instances where they show their objects, ``placements``) of the rig's
environment: ``settings.environment`` when set, else every mesh the depsgraph shows that is not part of any
walking rig (the armature itself, its children, meshes
skinned to it or parented to its bones). Trees are cached by the environment's content signature (object
names, world matrices, evaluated vertex/face counts and a hash of the evaluated vertices), so a tree is
built once and rebuilt only when the environment changes; rigs sharing an environment share one tree.

Footholds (``Ground.footholds``): a downward cast from above the planned foothold; when it misses or
lands on a surface steeper than the slope limit, further casts look for a ledge or a wall: from the
body outward along the leg toward the foothold (a wall in between pulls the foothold back in front of
it), then down-casts stepping inward toward the body and a little outward past the foothold. The first
surface within the slope limit wins; none gives a miss, and the core keeps the foot where it is.
"""

import gc
import itertools
import math
import zlib

import numpy as np
from mathutils.bvhtree import BVHTree

# Evaluated meshes up to this many vertices are hashed whole for the signature; larger ones are sampled.
_FULL_HASH_VERTICES = 200_000
# How many trees to keep (one per distinct environment in use).
_MAX_TREES = 8
# Geometry types that can be turned into a mesh for raycasting.
_GEOMETRY_TYPES = {"MESH", "CURVE", "SURFACE", "FONT", "META"}
# Fallback search: fractions of the way from the planned foothold back toward the body, and past it.
_INWARD_STEPS = (0.1, 0.2, 0.3, 0.45, 0.6, 0.75)
_OUTWARD_STEPS = (0.1, 0.2)
# Distance kept between a foothold pulled back from a wall and the wall.
WALL_MARGIN = 0.02
_DOWN = (0.0, 0.0, -1.0)

_trees = {}  # signature -> _Tree, insertion ordered (oldest first)
# (environment collection name or None, depsgraph mode, frame) -> (signature, bvh): one environment scan
# per frame however many rigs share it (``begin_frame`` clears it).
_frame_memo = {}
# name of an environment object -> (its vertices' bytes, their crc32) as last read: the signature compares the bytes
# read on every frame with these (a memcmp, ~10 us for 9k vertices) instead of hashing them again (~0.1 ms).
_vertex_digests = {}
_MAX_VERTEX_DIGESTS = 16
stats = {"builds": 0, "hits": 0}


class _Tree:
    __slots__ = ("bvh", "triangles", "objects")

    def __init__(self, bvh, triangles, objects):
        self.bvh = bvh
        self.triangles = triangles
        self.objects = objects


# --------------------------------------------------------------------------------------------------
# Which objects are the environment
# --------------------------------------------------------------------------------------------------


def belongs_to_rig(obj, rig_names):
    """True when ``obj`` (original) is one of the armatures, descends from one, or is skinned to one."""
    if obj.name in rig_names:
        return True
    parent = obj.parent
    while parent is not None:
        if parent.name in rig_names:
            return True
        parent = parent.parent
    for modifier in getattr(obj, "modifiers", ()):
        if modifier.type == "ARMATURE" and modifier.object is not None and modifier.object.name in rig_names:
            return True
    return False


def walking_rigs(scene):
    """Armatures in ``scene`` that carry leg settings (every one of them is left out of default grounds)."""
    return [o for o in scene.objects if o.type == "ARMATURE" and len(o.procedural_legs.legs)]


def instanced_collection(obj):
    """The collection ``obj`` (an Empty) shows as a collection instance, or None."""
    if obj.type != "EMPTY" or obj.instance_type != "COLLECTION":
        return None
    return obj.instance_collection


def is_surface(obj):
    """True when ``obj`` has geometry the feet can stand on: a mesh-like object, or an Empty instancing a
    collection that has one (nested instances too)."""
    return any(True for _ in placements(obj, None))


def placements(obj, depsgraph, above=None, path=()):
    """(name, object, world matrix or None) of each surface ``obj`` puts in the scene: itself at its own
    ``matrix_world`` (None), or for a collection instance every geometry object of its collection (nested
    instances included) where the instance shows it: the instancer's world matrix (times ``above``, the
    instancers' around it, a 4x4 array) moved by the collection's instance offset, times the object's own.
    ``path``: (instancer name, collection name) of the instances around it (a collection instancing itself
    ends there)."""
    collection = instanced_collection(obj)
    if collection is None:
        if obj.type in _GEOMETRY_TYPES:
            yield ("/".join([*(i for i, _ in path), obj.name]), obj, above)
        return
    if any(name == collection.name for _, name in path):
        return
    evaluated = obj.evaluated_get(depsgraph) if depsgraph is not None else obj
    m = np.array(evaluated.matrix_world, dtype=np.float64)
    if above is not None:
        m = above @ m
    m[:3, 3] -= m[:3, :3] @ np.array(collection.instance_offset, dtype=np.float64)
    for child in sorted(collection.all_objects, key=lambda o: o.name):
        yield from placements(child, depsgraph, m, (*path, (obj.name, collection.name)))


def environment_objects(rig, depsgraph):
    """Original objects whose surfaces the feet of ``rig`` stand on (mesh-like objects and collection
    instances, ``placements``), sorted by name."""
    settings = rig.procedural_legs
    if settings.environment is not None:
        candidates = [o for o in settings.environment.all_objects
                      if o.type in _GEOMETRY_TYPES or instanced_collection(o) is not None]
    else:
        candidates = [o.original for o in depsgraph.objects
                      if o.type in _GEOMETRY_TYPES or (o.type == "EMPTY" and instanced_collection(o) is not None)]
    rig_names = None  # found only when needed: this runs every frame
    result = {}
    for obj in candidates:
        # Only a parent or an armature modifier can tie a mesh to a rig (no mesh has an armature's name).
        if obj.parent is not None or any(m.type == "ARMATURE" for m in getattr(obj, "modifiers", ())):
            if rig_names is None:
                rigs = walking_rigs(depsgraph.scene) if depsgraph is not None else []
                rig_names = {r.name for r in rigs} | {rig.name}
            if belongs_to_rig(obj, rig_names):
                continue
        result[obj.name] = obj
    return [result[name] for name in sorted(result)]


# --------------------------------------------------------------------------------------------------
# Signature and tree building
# --------------------------------------------------------------------------------------------------


def _evaluated_mesh(obj, depsgraph):
    """(evaluated object, mesh, owned): a mesh with modifiers applied; ``owned`` means call to_mesh_clear."""
    evaluated = obj.evaluated_get(depsgraph) if depsgraph is not None else obj
    if evaluated.type == "MESH":
        return evaluated, evaluated.data, False
    try:
        mesh = evaluated.to_mesh()
    except RuntimeError:
        return evaluated, None, False
    return evaluated, mesh, True


def has_faces(objects, depsgraph):
    """True when a placement (``placements``) of ``objects`` has a face once evaluated: a curve without Extrude,
    Bevel or Fill (a path), a text without characters or a mesh of loose edges gives the feet nothing to stand on."""
    for _name, obj, _above in placed(objects, depsgraph):
        evaluated, mesh, owned = _evaluated_mesh(obj, depsgraph)
        try:
            if mesh is not None and len(mesh.polygons):
                return True
        finally:
            if owned:
                evaluated.to_mesh_clear()
    return False


def _vertex_array(mesh):
    count = len(mesh.vertices)
    co = np.empty(count * 3, dtype=np.float32)
    positions = mesh.attributes.get("position")
    if positions is not None and len(positions.data) == count:
        # The same values as ``vertices.co``, read as one block (``vertices`` reads them one by one since 4.0:
        # 0.9 ms against 8 us for 9k vertices, every frame in the environment's signature).
        positions.data.foreach_get("vector", co)
    else:
        mesh.vertices.foreach_get("co", co)
    return co.reshape(count, 3)


def _world_matrix(evaluated, above):
    """The world matrix of a placement (``placements``): the object's own, or under its instancers'."""
    if above is None:
        return evaluated.matrix_world
    return above @ np.array(evaluated.matrix_world, dtype=np.float64)


def _object_signature(name, obj, above, depsgraph):
    evaluated, mesh, owned = _evaluated_mesh(obj, depsgraph)
    try:
        # The float32 values as they are (a tuple compares -0.0 equal to 0.0; numpy's round costs 5 us a matrix).
        matrix = tuple(itertools.chain.from_iterable(_world_matrix(evaluated, above)))
        if mesh is None:
            return (name, matrix, 0, 0, 0)
        count = len(mesh.vertices)
        if count <= _FULL_HASH_VERTICES:
            digest = _vertex_digest(name, _vertex_array(mesh).tobytes())
        else:
            step = max(1, count // 4096)
            digest = zlib.crc32(
                np.array([tuple(mesh.vertices[i].co) for i in range(0, count, step)], np.float32).tobytes()
            )
        return (name, matrix, count, len(mesh.polygons), digest)
    finally:
        if owned:
            evaluated.to_mesh_clear()


def _vertex_digest(name, data):
    """crc32 of ``data`` (an object's vertex bytes), reused while they are the same bytes as last time."""
    last = _vertex_digests.get(name)
    if last is not None and last[0] == data:
        return last[1]
    digest = zlib.crc32(data)
    _vertex_digests.pop(name, None)
    _vertex_digests[name] = (data, digest)
    while len(_vertex_digests) > _MAX_VERTEX_DIGESTS:
        _vertex_digests.pop(next(iter(_vertex_digests)))
    return digest


def environment_signature(objects, depsgraph):
    """A hashable value that changes when the environment's meshes or transforms change."""
    return tuple(_object_signature(*placement, depsgraph) for placement in placed(objects, depsgraph))


def placed(objects, depsgraph):
    """Every placement (``placements``) of ``objects``."""
    for obj in objects:
        if obj.type in _GEOMETRY_TYPES:  # (what placements gives it, without its calls: this runs every frame)
            yield obj.name, obj, None
        else:
            yield from placements(obj, depsgraph)


def mesh_triangles(mesh):
    """(T,3) vertex indices of ``mesh``'s loop triangles: Blender's own triangulation, in its order. Each triangle's
    corners (``loop_triangles``' ``loops``) through the corners' vertices (the ``.corner_vert`` attribute, one block
    copy): the same indices as ``loop_triangles``' ``vertices``, 1.5-2 ms sooner for 43k triangles (both are read
    triangle by triangle, ``vertices`` looking each corner's vertex up on the way)."""
    mesh.calc_loop_triangles()
    corners = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int32)
    mesh.loop_triangles.foreach_get("loops", corners)
    vertex_of = np.empty(len(mesh.loops), dtype=np.int32)
    corner_vert = mesh.attributes.get(".corner_vert")
    if corner_vert is not None and len(corner_vert.data) == len(vertex_of):
        corner_vert.data.foreach_get("value", vertex_of)
    else:
        mesh.loops.foreach_get("vertex_index", vertex_of)
    return vertex_of[corners].reshape(-1, 3)


def _world_triangles(obj, above, depsgraph):
    """(vertices (V,3) world, triangles (T,3) int) of one placement of an environment object."""
    evaluated, mesh, owned = _evaluated_mesh(obj, depsgraph)
    try:
        if mesh is None or len(mesh.vertices) == 0:
            return np.zeros((0, 3)), np.zeros((0, 3), np.int32)
        co = _vertex_array(mesh).astype(np.float64)
        m = np.array(_world_matrix(evaluated, above), dtype=np.float64)
        world = co @ m[:3, :3].T + m[:3, 3]
        return world, mesh_triangles(mesh)
    finally:
        if owned:
            evaluated.to_mesh_clear()


def build_tree(objects, depsgraph):
    """A BVHTree over the world-space triangles of ``objects`` (None when there are none)."""
    vertices, triangles, offset = [], [], 0
    for _name, obj, above in placed(objects, depsgraph):
        v, t = _world_triangles(obj, above, depsgraph)
        if len(t):
            vertices.append(v)
            triangles.append(t + offset)
            offset += len(v)
    if not triangles:
        return None, 0
    v = np.concatenate(vertices)
    t = np.concatenate(triangles)
    # The tree takes nested lists: some 100k of them for a 40k-triangle terrain, garbage a moment later and holding no
    # cycles, whose allocation would set off the cyclic collector's passes over every Python object (a full pass
    # 25-90 ms in a bake's Blender, more with a larger scene): it waits until they are gone.
    collecting = gc.isenabled()
    gc.disable()
    try:
        bvh = BVHTree.FromPolygons(v.tolist(), t.tolist(), all_triangles=True)
    finally:
        if collecting:
            gc.enable()
    return bvh, len(t)


def begin_frame():
    """Start sharing environment scans between rigs until ``end_frame`` (one frame change)."""
    _frame_memo.clear()
    _frame_memo["active"] = True


def end_frame():
    _frame_memo.clear()


def tree_for(rig, depsgraph):
    """(signature, BVHTree or None) of ``rig``'s environment, built only when the signature is new.

    Between ``begin_frame`` calls, rigs with the same environment setting share one scan (the default
    environment leaves out every walking rig, so it is the same for all of them)."""
    environment = rig.procedural_legs.environment
    memo_key = (environment.name if environment is not None else None, depsgraph.mode if depsgraph else None)
    memo = _frame_memo.get(memo_key)
    if memo is not None:
        return memo
    objects = environment_objects(rig, depsgraph)
    signature = environment_signature(objects, depsgraph)
    tree = _trees.get(signature)
    if tree is None:
        bvh, count = build_tree(objects, depsgraph)
        tree = _Tree(bvh, count, tuple(o.name for o in objects))
        _trees[signature] = tree
        stats["builds"] += 1
        while len(_trees) > _MAX_TREES:
            _trees.pop(next(iter(_trees)))
    else:
        stats["hits"] += 1
    if _frame_memo.get("active"):
        _frame_memo[memo_key] = (signature, tree.bvh)
    return signature, tree.bvh


def clear():
    _trees.clear()
    _frame_memo.clear()
    _vertex_digests.clear()


# --------------------------------------------------------------------------------------------------
# The core's ground function
# --------------------------------------------------------------------------------------------------


_NO_HIT = (0.0, 0.0, 0.0)  # the point and normal rows of a ray that hit nothing


class Ground:
    """The core's ground query over a BVH (``__call__``: plain casts), plus ``footholds``: the search with
    a slope limit (radians, or None) and ledge/wall fallbacks starting from ``body_origin`` (a world point
    or None; the walk driver sets it before every step).

    Plain casts stay plain because the core also casts straight down to sample the ground under a swing,
    where a substituted point would be wrong; the core applies its own slope limit to footholds.
    """

    # A ray's answer is the BVH's nearest hit whatever the call's max_distance past the ray's own length: the core
    # casts rays of different lengths in one call (and drops each ray's hits past its own length).
    exact_lengths = True

    def __init__(self, bvh, slope_limit=None, body_origin=None):
        self.bvh = bvh
        self.slope_limit = slope_limit
        self.cos_limit = math.cos(slope_limit) - 1e-9 if slope_limit is not None else None
        self.body_origin = None if body_origin is None else np.asarray(body_origin, dtype=np.float64)
        self.casts = 0

    # Plain casts -----------------------------------------------------------------------------------

    def cast(self, origin, direction, max_distance):
        """One ray: (point (3,), normal (3,) facing the ray) or None."""
        hit, points, normals = self.raw(origin, direction, max_distance)
        return (points[0], normals[0]) if hit[0] else None

    def raw(self, origins, directions, max_distance):
        """Plain casts in the core's format."""
        origins = np.asarray(origins, dtype=np.float64)
        if origins.ndim == 1:
            origins = origins[None]
        n = len(origins)
        self.casts += n
        if self.bvh is None or not n:
            return np.zeros(n, dtype=bool), np.zeros((n, 3)), np.zeros((n, 3))
        directions = np.asarray(directions, dtype=np.float64)
        if directions.shape != origins.shape:  # one direction for every ray
            directions = np.broadcast_to(directions, origins.shape)
        direction_rows = directions.tolist()
        # Ray by ray on plain floats (BVHTree takes lists): numpy's per-call cost would be most of the time here. The
        # casts come out of one map over the rows (no Python step around each), each hit's normal facing its ray.
        casts = map(self.bvh.ray_cast, origins.tolist(), direction_rows, itertools.repeat(float(max_distance), n))
        hit, points, normals = [False] * n, [_NO_HIT] * n, [_NO_HIT] * n
        i = 0
        for (location, normal, _index, _distance), (dx, dy, dz) in zip(casts, direction_rows, strict=True):
            if location is not None:  # the Vectors themselves: their floats are read once, below
                nx, ny, nz = normal
                hit[i], points[i] = True, location
                normals[i] = (-nx, -ny, -nz) if nx * dx + ny * dy + nz * dz > 0.0 else normal
            i += 1
        # one conversion of the flat floats (np.array would look into every row): (2, n, 3), each half contiguous
        found = np.fromiter(itertools.chain.from_iterable(points + normals), np.float64, 6 * n).reshape(2, n, 3)
        return np.array(hit), found[0], found[1]

    __call__ = raw

    # Footholds -------------------------------------------------------------------------------------

    def standable(self, normal):
        return self.cos_limit is None or normal[2] >= self.cos_limit

    def _down(self, origin, max_distance):
        found = self.cast(origin, _DOWN, max_distance)
        if found is not None and self.standable(found[1]):
            return found
        return None

    def footholds(self, origins, max_distance, body_origin=None):
        """Foothold search for points above planned footholds, in the core's ground format."""
        origins = np.atleast_2d(np.asarray(origins, dtype=np.float64))
        n = len(origins)
        hit = np.zeros(n, dtype=bool)
        points = np.zeros((n, 3))
        normals = np.zeros((n, 3))
        for i in range(n):
            found = self.foothold(origins[i], float(max_distance), body_origin)
            if found is not None:
                hit[i] = True
                points[i], normals[i] = found
        return hit, points, normals

    def foothold(self, origin, max_distance, body_origin=None):
        """Where a foot planned under ``origin`` (a point above the foothold) can stand, or None."""
        origin = np.asarray(origin, dtype=np.float64)
        found = self._down(origin, max_distance)
        if found is not None:
            return found
        body = self.body_origin if body_origin is None else np.asarray(body_origin, dtype=np.float64)
        if body is None:
            return None
        # Along the leg, from the body outward at the foothold's cast height: a wall in between means
        # the foothold lies behind it; stand in front of the wall instead.
        start = np.array([body[0], body[1], origin[2]])
        across = origin - start
        across[2] = 0.0
        span = float(np.linalg.norm(across))
        if span > 1e-9:
            direction = across / span
            wall = self.cast(start, direction, span)
            if wall is not None and not self.standable(wall[1]):
                pulled = wall[0] - direction * WALL_MARGIN
                found = self._down(np.array([pulled[0], pulled[1], origin[2]]), max_distance)
                if found is not None:
                    return found
            # Inward toward the body (a ledge nearer the body), then a little outward past the foothold.
            for fraction in _INWARD_STEPS:
                p = origin - across * fraction
                found = self._down(p, max_distance)
                if found is not None:
                    return found
            for fraction in _OUTWARD_STEPS:
                p = origin + across * fraction
                found = self._down(p, max_distance)
                if found is not None:
                    return found
        return None


def ground_for(rig, depsgraph, body_origin=None):
    """(signature, Ground) for ``rig``: its environment's tree and its slope limit."""
    signature, bvh = tree_for(rig, depsgraph)
    return signature, Ground(bvh, rig.procedural_legs.slope_limit, body_origin)
