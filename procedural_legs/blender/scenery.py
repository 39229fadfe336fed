"""Scene building shared by the sample scenes, the demo, the tests and the benchmarks.

Terrain meshes from numpy heightfields, boxes, walls, ramps and stairs; a simple hard-surface robot mesh
parented to an armature's bones; materials, a camera, a sun and render settings; the legs' settings and the
sample scripts' frame. How the bodies move (paths, choreography, keys) is in ``scene_motion``.

Everything here is plain bpy data creation (no operators, no context beyond the scene) and works the
same on Blender 4.2 LTS and 5.0. Geometry is made from numpy arrays with ``foreach_set``, so even large
terrains build in milliseconds and the result is reproducible bit for bit from the same arguments.
"""

import math

import bpy
import numpy as np
from mathutils import Matrix

# ---------------------------------------------------------------------------------------------- meshes


def mesh_from_arrays(name, vertices, faces, *, collection=None, material=None, smooth=False):
    """A mesh object from ``vertices`` (V,3) and ``faces``: an (F,K) int array or a list of index lists.

    Returns the object, linked to ``collection`` (default: the scene's master collection)."""
    vertices = np.ascontiguousarray(vertices, dtype=np.float32).reshape(-1, 3)
    if isinstance(faces, np.ndarray) and faces.ndim == 2:
        sizes = np.full(len(faces), faces.shape[1], dtype=np.int32)
        flat = faces.astype(np.int32).ravel()
    else:
        sizes = np.array([len(f) for f in faces], dtype=np.int32)
        flat = np.array([i for f in faces for i in f], dtype=np.int32)
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(len(vertices))
    mesh.vertices.foreach_set("co", vertices.ravel())
    mesh.loops.add(len(flat))
    mesh.loops.foreach_set("vertex_index", flat)
    mesh.polygons.add(len(sizes))
    mesh.polygons.foreach_set("loop_start", np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int32))
    mesh.polygons.foreach_set("use_smooth", np.full(len(sizes), bool(smooth)))
    mesh.update(calc_edges=True)
    if mesh.validate(verbose=False):
        raise ValueError(f"mesh '{name}' had invalid geometry")
    if material is not None:
        mesh.materials.append(material)
    obj = bpy.data.objects.new(name, mesh)
    (collection or bpy.context.scene.collection).objects.link(obj)
    return obj


def prism_from_profile(profile, offset):
    """Vertices and faces of a solid extruded from the convex 2-D ``profile`` polygon.

    ``profile`` is a list of 3-D points (one side); the other side is ``profile + offset``."""
    a = np.asarray(profile, dtype=np.float64)
    n = len(a)
    vertices = np.concatenate([a, a + np.asarray(offset, dtype=np.float64)])
    faces = [list(range(n)), list(range(2 * n - 1, n - 1, -1))]
    faces += [[k, n + k, n + (k + 1) % n, (k + 1) % n] for k in range(n)]
    return vertices, faces


def grid_faces(nx, ny):
    """Quad faces (F,4) of an nx by ny vertex grid laid out row by row (x fastest), counter-clockwise."""
    i = np.arange(nx - 1)
    j = np.arange(ny - 1)
    a = (j[:, None] * nx + i[None, :]).ravel()
    return np.column_stack([a, a + 1, a + nx + 1, a + nx])


def heightfield_grid(height, size, resolution, center=(0.0, 0.0)):
    """Vertices (V,3) and faces of a heightfield over a ``size`` = (sx, sy) rectangle.

    ``height`` is a callable ``xy (N,2) -> z (N,)`` (e.g. ``procedural_legs.core.terrain.noise(...).height_at``)
    or an (ny, nx) array of heights sampled on the grid. ``resolution`` is the vertex spacing in metres
    (ignored for an array, whose shape fixes the grid)."""
    sx, sy = (float(s) for s in size)
    cx, cy = (float(c) for c in center)
    if callable(height):
        nx = max(2, int(round(sx / resolution)) + 1)
        ny = max(2, int(round(sy / resolution)) + 1)
    else:
        heights = np.asarray(height, dtype=np.float64)
        ny, nx = heights.shape
    xs = np.linspace(cx - sx / 2, cx + sx / 2, nx)
    ys = np.linspace(cy - sy / 2, cy + sy / 2, ny)
    gx, gy = np.meshgrid(xs, ys)
    xy = np.column_stack([gx.ravel(), gy.ravel()])
    z = np.asarray(height(xy), dtype=np.float64) if callable(height) else heights.ravel()
    return np.column_stack([xy, z]), grid_faces(nx, ny)


def terrain(name, height, *, size=(10.0, 10.0), resolution=0.1, center=(0.0, 0.0), collection=None,
            material=None):
    """A terrain mesh object from a heightfield (callable or array, see ``heightfield_grid``)."""
    vertices, faces = heightfield_grid(height, size, resolution, center)
    return mesh_from_arrays(name, vertices, faces, collection=collection, material=material, smooth=True)


_BOX_FACES = np.array(
    [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]], dtype=np.int32
)


def box_vertices(lo, hi):
    """The 8 corners of the axis-aligned box ``lo``..``hi``: bottom face first, counter-clockwise."""
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    return np.array(
        [[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
         [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]],
        dtype=np.float64,
    )


def boxes_arrays(los, his):
    """Vertices and faces of several boxes in one mesh."""
    los, his = np.atleast_2d(los), np.atleast_2d(his)
    vertices = np.concatenate([box_vertices(lo, hi) for lo, hi in zip(los, his, strict=True)])
    faces = np.concatenate([_BOX_FACES + 8 * k for k in range(len(los))])
    return vertices, faces


def box(name, center, size, *, rotation_z=0.0, collection=None, material=None):
    """A box mesh object of ``size`` (sx, sy, sz) centred at ``center``, turned ``rotation_z`` radians."""
    half = np.asarray(size, dtype=np.float64) / 2
    vertices, faces = boxes_arrays(-half, half)
    obj = mesh_from_arrays(name, vertices, faces, collection=collection, material=material)
    obj.location = center
    obj.rotation_euler = (0.0, 0.0, rotation_z)
    return obj


def wall(name, start, end, *, height=1.0, thickness=0.1, base=0.0, collection=None, material=None):
    """A wall from the xy point ``start`` to ``end``, standing on z = ``base`` (its outer face along the line)."""
    start, end = np.asarray(start, dtype=np.float64)[:2], np.asarray(end, dtype=np.float64)[:2]
    along = end - start
    length = float(np.linalg.norm(along))
    mid = (start + end) / 2
    return box(name, (mid[0], mid[1], base + height / 2), (length, thickness, height),
               rotation_z=math.atan2(along[1], along[0]), collection=collection, material=material)


def ramp(name, start, *, direction=(0.0, 1.0), length=1.5, width=1.0, rise=0.3, flat=0.0, base=-0.2,
         collection=None, material=None):
    """A ramp starting at the xy point ``start`` rising ``rise`` over ``length`` along ``direction``,
    followed by a flat top ``flat`` metres long; a solid down to z = ``base`` (below the ground)."""
    u = np.asarray(direction, dtype=np.float64)[:2]
    u = u / np.linalg.norm(u)
    side = np.array([-u[1], u[0], 0.0]) * width
    s = np.array([*np.asarray(start, dtype=np.float64)[:2], 0.0]) - side / 2
    u3 = np.array([u[0], u[1], 0.0])
    up = np.array([0.0, 0.0, 1.0])
    # Profile in the vertical plane along the ramp: foot of the slope, its top, (flat top end,) down to base.
    profile = [s, s + u3 * length + up * rise]
    if flat > 0:
        profile.append(s + u3 * (length + flat) + up * rise)
    profile += [s + u3 * (length + max(flat, 0.0)) + up * base, s + up * base]
    vertices, faces = prism_from_profile(profile, side)
    obj = mesh_from_arrays(name, vertices, faces, collection=collection, material=material)
    _recalc_normals(obj)
    return obj


def stairs(name, start, *, direction=(0.0, 1.0), count=4, rise=0.06, depth=0.35, width=1.0, top_depth=0.0,
           base=-0.2, collection=None, material=None):
    """Stairs from the xy point ``start`` going up along ``direction``: ``count`` steps of ``rise`` and
    ``depth`` (the last one ``top_depth`` longer), each a solid box down to z = ``base``."""
    u = np.asarray(direction, dtype=np.float64)[:2]
    u = u / np.linalg.norm(u)
    s = np.asarray(start, dtype=np.float64)[:2]
    angle = math.atan2(u[1], u[0]) - math.pi / 2  # local +Y along the stairs
    los, his = [], []
    for k in range(count):
        far = (k + 1) * depth + (top_depth if k == count - 1 else 0.0)
        los.append([-width / 2, k * depth, base])
        his.append([width / 2, far, (k + 1) * rise])
    vertices, faces = boxes_arrays(np.array(los), np.array(his))
    obj = mesh_from_arrays(name, vertices, faces, collection=collection, material=material)
    obj.location = (s[0], s[1], 0.0)
    obj.rotation_euler = (0.0, 0.0, angle)
    return obj


def _recalc_normals(obj):
    """Make the normals of a closed mesh point outward, without operators (bmesh works headless)."""
    import bmesh

    bm = bmesh.new()
    bm.from_mesh(obj.data)
    bmesh.ops.recalc_face_normals(bm, faces=bm.faces)
    bm.to_mesh(obj.data)
    bm.free()
    obj.data.update()


# ------------------------------------------------------------------------------------------- materials


def material(name, color, *, roughness=0.5, metallic=0.0, checker=None):
    """A Principled BSDF material with base ``color`` (r, g, b); reused if it already exists.

    ``checker`` = (scale, darker color): a world-space checker pattern, so motion and relief read in renders."""
    existing = bpy.data.materials.get(name)
    if existing is not None:
        return existing
    mat = bpy.data.materials.new(name)
    mat.diffuse_color = (*color, 1.0)
    if bpy.app.version < (5, 0, 0):  # always node-based from 5.0 on (use_nodes is deprecated there)
        mat.use_nodes = True
    nodes = mat.node_tree.nodes
    bsdf = next((n for n in nodes if n.type == "BSDF_PRINCIPLED"), None)
    if bsdf is not None:
        bsdf.inputs["Base Color"].default_value = (*color, 1.0)
        bsdf.inputs["Roughness"].default_value = roughness
        bsdf.inputs["Metallic"].default_value = metallic
        if checker is not None:
            scale, dark = checker
            coordinates = nodes.new("ShaderNodeTexCoord")
            pattern = nodes.new("ShaderNodeTexChecker")
            pattern.inputs["Scale"].default_value = scale
            pattern.inputs["Color1"].default_value = (*color, 1.0)
            pattern.inputs["Color2"].default_value = (*dark, 1.0)
            links = mat.node_tree.links
            links.new(coordinates.outputs["Object"], pattern.inputs["Vector"])
            links.new(pattern.outputs["Color"], bsdf.inputs["Base Color"])
    return mat


# ---------------------------------------------------------------------------------------- robot meshes


def prism_arrays(length, width, depth, *, sides=6, taper=1.0):
    """A ``sides``-sided prism along +Y from y = -length to 0 (bone space: the tail at the origin)."""
    angles = np.linspace(0.0, 2 * math.pi, sides, endpoint=False) + math.pi / sides
    ring = np.column_stack([np.cos(angles) * width / 2, np.sin(angles) * depth / 2])
    head = np.column_stack([ring[:, 0], np.full(sides, -length), ring[:, 1]])
    tail = np.column_stack([ring[:, 0] * taper, np.zeros(sides), ring[:, 1] * taper])
    vertices = np.concatenate([head, tail])
    k = np.arange(sides)
    sides_f = np.column_stack([k, (k + 1) % sides, (k + 1) % sides + sides, k + sides])
    # Caps as triangle fans would mix face sizes; close them with quads of a (sides/2)-strip instead.
    caps = []
    for offset, flip in ((0, True), (sides, False)):
        for a in range(1, sides // 2):
            quad = [offset + a - 1, offset + a, offset + sides - a - 1, offset + (sides - a) % sides]
            caps.append(quad[::-1] if flip else quad)
    return vertices, np.concatenate([sides_f, np.array(caps, dtype=np.int64).reshape(-1, 4)])


def bone_parented_mesh(name, armature, bone_name, vertices, faces, *, collection=None, material=None):
    """A mesh object parented to ``bone_name``; ``vertices`` are in the bone's space with the origin at
    its tail (Blender's bone-parent space), so the part follows the bone exactly."""
    obj = mesh_from_arrays(name, vertices, faces, collection=collection, material=material)
    obj.parent = armature
    obj.parent_type = "BONE"
    obj.parent_bone = bone_name
    obj.matrix_parent_inverse = Matrix.Identity(4)
    _recalc_normals(obj)
    return obj


ROBOT_PALETTE = {"plate": (0.75, 0.42, 0.08), "frame": (0.08, 0.08, 0.09), "leg": (0.82, 0.82, 0.8), "metallic": 0.6}


def robot_mesh(armature, legs, *, body_bone="body", collection=None, scale=1.0, palette=None, name="Robot"):
    """A simple hard-surface body on ``armature``: two body plates and a deck on the body bone and a
    hexagonal segment (with a joint cap) on every leg bone, each parented to its bone.

    ``legs`` are ``creatures.LegSpec``s; ``palette``: colours of the "plate", "frame" and "leg" parts and
    their "metallic" factor (default ``ROBOT_PALETTE``); ``scale`` thickens or thins the parts. Returns
    the created mesh objects."""
    collection = collection or armature.users_collection[0]
    colors = {**ROBOT_PALETTE, **(palette or {})}
    metallic = colors["metallic"]
    plate = material(f"{name} Plate", colors["plate"], roughness=0.35, metallic=metallic)
    dark = material(f"{name} Frame", colors["frame"], roughness=0.45, metallic=min(1.0, metallic + 0.2))
    light = material(f"{name} Leg", colors["leg"], roughness=0.3, metallic=max(0.0, metallic - 0.1))
    bones = armature.data.bones
    body = bones[body_bone]
    length = body.length
    width = max(abs(bones[leg.bones[0]].head_local.x) for leg in legs) * 2 if legs else length / 2
    parts = []
    # Body-bone space has its origin at the tail (the front), y running back to -length at the head.
    for part, (w, d, z, mat) in {
        "Body Lower Plate": (width * 1.05, 0.05, -0.045, dark),
        "Body Upper Plate": (width * 0.95, 0.04, 0.02, plate),
        "Body Deck": (width * 0.55, 0.06, 0.07, plate),
    }.items():
        shrink = 0.08 if part == "Body Deck" else 0.0
        lo = np.array([-w / 2, -length * (1.0 - shrink) - 0.03, (z - d / 2) * scale])
        hi = np.array([w / 2, -length * shrink + 0.03, (z + d / 2) * scale])
        vertices, faces = boxes_arrays(lo, hi)
        parts.append(bone_parented_mesh(f"{armature.name} {part}", armature, body_bone, vertices, faces,
                                        collection=collection, material=mat))
    for leg in legs:
        for index, bone_name in enumerate(leg.bones):
            bone = bones[bone_name]
            thick = 0.05 * scale * (1.0 - 0.15 * index)
            vertices, faces = prism_arrays(bone.length, thick, thick, taper=0.75 if index == len(leg.bones) - 1
                                           else 0.9)
            mat = light if index % 2 else plate
            parts.append(bone_parented_mesh(f"{armature.name} {bone_name}", armature, bone_name, vertices, faces,
                                            collection=collection, material=mat))
            joint_v, joint_f = boxes_arrays(np.array([-thick * 0.7, -bone.length - thick * 0.5, -thick * 0.7]),
                                            np.array([thick * 0.7, -bone.length + thick * 0.5, thick * 0.7]))
            parts.append(bone_parented_mesh(f"{armature.name} {bone_name} joint", armature, bone_name, joint_v,
                                            joint_f, collection=collection, material=dark))
    return parts


# ------------------------------------------------------------------------------------------ skinned meshes


def tube_arrays(points, radii, *, sides=8):
    """Vertices (R*sides, 3) and quad faces of a tube through the centre ``points`` (R,3) with ``radii`` (R,) or
    (R,2) (half width along x, half height along the up-ish axis), closed at both ends; rings in order."""
    points = np.asarray(points, dtype=np.float64)
    radii = np.asarray(radii, dtype=np.float64).reshape(len(points), -1) * np.ones((1, 2))
    angles = np.linspace(0.0, 2 * math.pi, sides, endpoint=False)
    rings = []
    for k, (point, (rx, rz)) in enumerate(zip(points, radii, strict=True)):
        along = points[min(k + 1, len(points) - 1)] - points[max(k - 1, 0)]
        along /= max(np.linalg.norm(along), 1e-12)
        side = np.cross(along, (0.0, 0.0, 1.0))
        if np.linalg.norm(side) < 1e-6:
            side = np.cross(along, (0.0, 1.0, 0.0))
        side /= np.linalg.norm(side)
        up = np.cross(side, along)
        rings.append(point + np.outer(np.cos(angles) * rx, side) + np.outer(np.sin(angles) * rz, up))
    vertices = np.concatenate(rings)
    k = np.arange(sides)
    faces = [[r * sides + a, r * sides + (a + 1) % sides, (r + 1) * sides + (a + 1) % sides, (r + 1) * sides + a]
             for r in range(len(points) - 1) for a in k.tolist()]
    last = (len(points) - 1) * sides
    faces += [list(range(sides - 1, -1, -1)), list(range(last, last + sides))]
    return vertices, faces


def skinned_mesh(name, armature, parts, *, collection=None, material=None):
    """One mesh deformed by ``armature`` through an Armature modifier and vertex groups (a skinned character, not
    parts parented to bones). ``parts``: (vertices (V,3) in the armature's rest space, faces, weights) with
    ``weights`` a list of {bone name: weight} per vertex. Returns the object (parented to the armature)."""
    vertices, faces, weights = [], [], []
    base = 0
    for part_vertices, part_faces, part_weights in parts:
        vertices.append(np.asarray(part_vertices, dtype=np.float64))
        faces += [[base + i for i in face] for face in part_faces]
        weights += list(part_weights)
        base += len(part_vertices)
    obj = mesh_from_arrays(name, np.concatenate(vertices), faces, collection=collection, material=material,
                           smooth=True)
    groups = {}
    for index, vertex_weights in enumerate(weights):
        for bone, weight in vertex_weights.items():
            if bone not in groups:
                groups[bone] = obj.vertex_groups.new(name=bone)
            groups[bone].add([index], float(weight), "REPLACE")
    obj.parent = armature
    modifier = obj.modifiers.new("Armature", "ARMATURE")
    modifier.object = armature
    _recalc_normals(obj)
    return obj


def bone_weights(armature, bone_names, points):
    """Per point, {bone: weight} over ``bone_names`` by distance to each bone's segment (rest pose, armature
    space): the nearest bone, blended with the second nearest where the two are about as near."""
    bones = armature.data.bones
    heads = np.array([tuple(bones[n].head_local) for n in bone_names])
    tails = np.array([tuple(bones[n].tail_local) for n in bone_names])
    seg = tails - heads
    out = []
    for p in np.asarray(points, dtype=np.float64):
        t = np.clip(np.einsum("ij,ij->i", p - heads, seg) / np.maximum(np.einsum("ij,ij->i", seg, seg), 1e-12),
                    0.0, 1.0)
        d = np.linalg.norm(heads + t[:, None] * seg - p, axis=1)
        order = np.argsort(d)
        first = order[0]
        if len(order) > 1:
            second = order[1]
            share = float(np.clip(0.5 - (d[second] - d[first]) / (2.0 * max(0.04, 1e-9)), 0.0, 0.5))
        else:
            share = 0.0
        w = {bone_names[first]: 1.0 - share}
        if share > 0.0:
            w[bone_names[second]] = share
        out.append(w)
    return out


# ------------------------------------------------------------------------------------- scene and camera


def new_collection(name, parent=None):
    collection = bpy.data.collections.new(name)
    (parent or bpy.context.scene.collection).children.link(collection)
    return collection


def setup_scene(scene=None, *, frame_start=1, frame_end=240, fps=24):
    scene = scene or bpy.context.scene
    scene.frame_start, scene.frame_end = frame_start, frame_end
    scene.render.fps = fps
    scene.frame_set(frame_start)
    return scene


def camera_looking_at(name, location, target, *, lens=35.0, scene=None, collection=None):
    """A camera at ``location`` aimed at ``target`` (also made the scene camera)."""
    from mathutils import Vector

    scene = scene or bpy.context.scene
    data = bpy.data.cameras.new(name)
    data.lens = lens
    obj = bpy.data.objects.new(name, data)
    (collection or scene.collection).objects.link(obj)
    obj.location = location
    direction = Vector(target) - Vector(location)
    obj.rotation_euler = direction.to_track_quat("-Z", "Y").to_euler()
    scene.camera = obj
    return obj


def track_to(obj, target, bone=""):
    """Keep ``obj`` (a camera) aimed at ``target`` (an object, or its ``bone``) as it moves."""
    constraint = obj.constraints.new("TRACK_TO")
    constraint.target = target
    constraint.subtarget = bone
    constraint.track_axis = "TRACK_NEGATIVE_Z"
    constraint.up_axis = "UP_Y"
    return constraint


def sun(name="Sun", *, rotation=(0.75, 0.2, 0.9), energy=2.5, scene=None, collection=None):
    scene = scene or bpy.context.scene
    data = bpy.data.lights.new(name, "SUN")
    data.energy = energy
    data.angle = 0.03  # nearly hard shadows: little noise at a few samples
    obj = bpy.data.objects.new(name, data)
    (collection or scene.collection).objects.link(obj)
    obj.rotation_euler = rotation
    return obj


def world(color=(0.5, 0.6, 0.75), strength=0.45, scene=None):
    scene = scene or bpy.context.scene
    if scene.world is None:
        scene.world = bpy.data.worlds.new("World")
    scene.world.color = color
    if bpy.app.version < (5, 0, 0):
        scene.world.use_nodes = True
    background = next((n for n in scene.world.node_tree.nodes if n.type == "BACKGROUND"), None)
    if background is not None:
        background.inputs["Color"].default_value = (*color, 1.0)
        background.inputs["Strength"].default_value = strength
    return scene.world


def quick_cycles(scene=None, *, width=320, height=180, samples=8):
    """Tiny, quick CPU Cycles settings: a few samples, no denoising, few bounces."""
    scene = scene or bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.cycles.use_denoising = False
    if hasattr(scene.cycles, "use_adaptive_sampling"):
        scene.cycles.use_adaptive_sampling = False
    scene.cycles.max_bounces = 3
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.render.film_transparent = False
    return scene


# ------------------------------------------------------------------------------------------ rigs & legs


def setup_legs(armature, legs, *, environment=None, gait=None, **leg_settings):
    """Mark every generated leg (``creatures.LegSpec``) on ``armature`` through the add-on's own
    ``ops.add_leg`` (so defaults come from the rig), then apply ``leg_settings`` to each leg and choose
    the ``environment`` collection. Legs of a mirrored pair share a pair number; legs are named by side
    and pair, front to back (L1, R1, L2, ...). Returns the settings."""
    from . import ops

    settings = armature.procedural_legs
    pairs = {}
    for spec in legs:
        leg = ops.add_leg(armature, spec.bones[-1], len(spec.bones))
        leg.side = {"L": "LEFT", "R": "RIGHT"}.get(spec.side, "CENTER")
        base = spec.bones[-1].rsplit(".", 1)[0]
        leg.group = pairs.setdefault(base.split("_")[0], len(pairs) + 1)
        leg.name = f"{spec.side or 'C'}{leg.group}"  # L1 = front left, R3 = third right, ...
        for key, value in leg_settings.items():
            setattr(leg, key, value)
    settings.active_leg_index = 0
    if environment is not None:
        settings.environment = environment
    if gait is not None:
        settings.gait = gait
    return settings


class SampleScene:
    """What a sample scene script built: names (never bpy references) and its timeline.

    ``standing``: (first, last) frame ranges in which the body stands still (after ``settle`` frames at
    the start of each, the creature must not step); ``walking``: frame ranges in which it moves."""

    def __init__(self, name, rig, environment, frame_start, frame_end, *, standing=(), walking=(), settle=0,
                 description=""):
        self.name = name
        self.rig = rig
        self.environment = environment
        self.frame_start = int(frame_start)
        self.frame_end = int(frame_end)
        self.standing = tuple(standing)
        self.walking = tuple(walking)
        self.settle = int(settle)
        self.description = description

    def as_dict(self):
        return dict(vars(self))


def finish_sample(name, scene, armature, environment, guides, kinds, *, camera_offset, moving=("walk",),
                  body_bone="body", settle=24, description=""):
    """The part every sample scene ends with: chase camera, light, world, quick Cycles, live preview on
    at the first frame, the rig active; returns the SampleScene. ``kinds`` are the per-frame moves from
    ``choreograph``; ``moving`` the kinds in which the body moves."""
    chase_camera(armature, camera_offset, bone=body_bone, collection=guides)
    sun(collection=guides)
    world()
    quick_cycles(scene)
    armature.procedural_legs.live_preview = True
    scene.frame_set(scene.frame_start)
    bpy.context.view_layer.objects.active = armature
    walking = [span for kind in moving for span in frame_ranges(kinds, 1, kind)]
    return SampleScene(
        name, armature.name, environment.name, scene.frame_start, scene.frame_end,
        standing=frame_ranges(kinds, 1, "hold"), walking=walking, settle=settle, description=description,
    )


def frame_ranges(kinds, frame_start, kind):
    """(first, last) frame ranges where the per-frame ``kinds`` (from ``choreograph``) equal ``kind``."""
    mask = np.asarray(kinds) == kind
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return tuple((frame_start + int(a), frame_start + int(b) - 1) for a, b in zip(edges[::2], edges[1::2],
                                                                                   strict=True))


def chase_camera(target, offset=(-1.9, -2.2, 1.35), *, bone="", lens=32.0, scene=None, collection=None):
    """A scene camera that keeps ``offset`` (world axes) from ``target`` (or its ``bone``: the bone's
    head) and looks at it."""
    scene = scene or bpy.context.scene
    camera = camera_looking_at("Chase Camera", offset, (0.0, 0.0, 0.0), lens=lens, scene=scene,
                               collection=collection)
    follow = camera.constraints.new("COPY_LOCATION")
    follow.target = target
    follow.subtarget = bone
    follow.use_offset = True
    track_to(camera, target, bone)
    return camera


# --------------------------------------------------------------------------------------- sample scripts


def ensure_registered():
    """Register the add-on from this source tree unless it (or an installed copy) already is."""
    if not hasattr(bpy.types.Object, "procedural_legs"):
        from .. import register

        register()


def run_sample_script(build, default_output, argv=None, description=""):
    """The body of every ``sample_scenes/*.py``: start from an empty file, build, save the .blend.

    ``python sample_scenes/NAME.py [--output FILE.blend]`` (with Blender's bpy module) or
    ``blender -b --python sample_scenes/NAME.py -- [--output FILE.blend]``."""
    import argparse
    import sys

    if argv is None:
        argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--output", default=str(default_output), help="where to save the .blend (default: %(default)s)")
    args = parser.parse_args(argv)
    ensure_registered()
    bpy.ops.wm.read_homefile(use_empty=True)
    sample = build()
    save_blend(args.output)
    print(f"{sample.name}: saved {args.output}", flush=True)
    if bpy.app.version < (5, 0, 0):  # bpy 4.x as a module can crash (4.2) or hang (4.5) at interpreter shutdown
        import os

        sys.stderr.flush()
        os._exit(0)
    return sample


def save_blend(path):
    """Save the current file compressed (sample scenes stay small), keeping it the current file."""
    import os

    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    bpy.ops.wm.save_as_mainfile(filepath=os.path.abspath(str(path)), compress=True)
    return path


def hinge_rolls(armature, legs):
    """Roll every leg bone so its X axis is the normal of the leg's vertical plane (outward x up): the
    knees of a planar leg then all bend about their bones' X axes, as hinge limits expect."""
    view_layer = bpy.context.view_layer
    previous = view_layer.objects.active
    view_layer.objects.active = armature
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        edit_bones = armature.data.edit_bones
        for spec in legs:
            first = edit_bones[spec.bones[0]]
            outward = np.array(edit_bones[spec.bones[-1]].tail - first.head)
            outward[2] = 0.0
            normal = np.cross(outward / np.linalg.norm(outward), [0.0, 0.0, 1.0])
            for name in spec.bones:
                bone = edit_bones[name]
                direction = np.array(bone.tail - bone.head)
                direction /= np.linalg.norm(direction)
                bone.align_roll(tuple(np.cross(normal, direction)))
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
        if previous is not None:
            view_layer.objects.active = previous
