"""How the sample scenes' bodies move: smooth paths in numpy (Catmull-Rom through points, resampled by arc
length) with a curve object the body follows (Follow Path), a choreography of moves turned into locations and
headings, keyframes of those (on the object or the body bone), draped over the environment, and a Follow Path
motion turned into keys. Plain bpy data creation, as ``scenery``."""

import math

import bpy
import numpy as np
from mathutils import Matrix


def smooth_path(points, *, spacing=0.05, closed=False):
    """A Catmull-Rom curve through the xy(z) ``points``, resampled every ``spacing`` metres of arc length.

    Returns (P,3) points; z defaults to 0 for 2-D input. Even spacing makes a curve's parameter match
    its arc length, so a Follow Path animation keyed linearly moves at constant speed."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.shape[1] == 2:
        pts = np.column_stack([pts, np.zeros(len(pts))])
    if closed:
        ext = np.concatenate([pts[-1:], pts, pts[:2]])
    else:
        ext = np.concatenate([2 * pts[:1] - pts[1:2], pts, 2 * pts[-1:] - pts[-2:-1]])
    t = np.linspace(0.0, 1.0, 64, endpoint=False)[:, None]
    dense = []
    for k in range(len(ext) - 3):
        p0, p1, p2, p3 = ext[k:k + 4]
        dense.append(0.5 * ((2 * p1) + (-p0 + p2) * t + (2 * p0 - 5 * p1 + 4 * p2 - p3) * t**2
                            + (-p0 + 3 * p1 - 3 * p2 + p3) * t**3))
    dense.append((ext[1] if closed else ext[-2])[None])
    dense = np.concatenate(dense)
    return resample(dense, spacing)


def resample(points, spacing):
    """``points`` (P,3) resampled at equal arc-length steps of about ``spacing`` (ends kept)."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    count = max(2, int(math.ceil(s[-1] / spacing)) + 1)
    target = np.linspace(0.0, s[-1], count)
    return np.column_stack([np.interp(target, s, points[:, i]) for i in range(3)])


def path_length(points):
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def path_curve(name, points, *, collection=None, closed=False):
    """A POLY curve object through ``points`` (P,3) (for Follow Path, or just to show the route)."""
    points = np.asarray(points, dtype=np.float64)
    curve = bpy.data.curves.new(name, type="CURVE")
    curve.dimensions = "3D"
    spline = curve.splines.new("POLY")
    spline.points.add(len(points) - 1)
    co = np.column_stack([points, np.ones(len(points))]).astype(np.float32)
    spline.points.foreach_set("co", co.ravel())
    spline.use_cyclic_u = closed
    obj = bpy.data.objects.new(name, curve)
    (collection or bpy.context.scene.collection).objects.link(obj)
    return obj


def headings(points):
    """Yaw (radians about +Z, 0 = facing +Y) along ``points`` (P,3), unwrapped (no 2*pi jumps)."""
    d = np.gradient(np.asarray(points, dtype=np.float64)[:, :2], axis=0)
    return np.unwrap(np.arctan2(-d[:, 0], d[:, 1]))


def _eased_distance(t, duration, ease):
    """Distance along a walk of speed 1 lasting ``duration`` (ramping up and down over ``ease`` each)."""
    ease = min(ease, duration / 2)
    t = np.clip(t, 0.0, duration)
    if ease <= 0:
        return t

    def ramp(x):  # integral of the cosine speed ramp (1 - cos(pi x / ease)) / 2
        return x / 2 - ease / (2 * math.pi) * np.sin(math.pi * x / ease)

    up = np.minimum(t, ease)
    down = np.clip(t - (duration - ease), 0.0, ease)
    return ramp(up) + np.clip(t - ease, 0.0, duration - 2 * ease) + (down - ramp(down))


def choreograph(moves, *, fps=24, ease=0.5):
    """Per-frame body motion (locations (F,3), yaws (F,), kinds (F,) 'hold'/'walk'/'turn') from a list of
    ``moves``, frame by frame:

    - ``("hold", frames)``: stand still;
    - ``("walk", points (P,3), speed)``: walk along ``points`` at ``speed`` m/s, facing along the path,
      accelerating and braking smoothly over ``ease`` seconds at each end;
    - ``("turn", angle, frames)``: turn in place by ``angle`` radians (counter-clockwise seen from above).

    The first move's first frame is the rest pose. Walk headings are unwrapped to continue from the yaw
    reached so far, so a walk must start facing along its path (within a turn's worth of 2*pi)."""
    locations, yaws, kinds = [], [], []
    here, yaw = None, 0.0
    for move in moves:
        kind = move[0]
        if kind == "walk":
            points, speed = np.asarray(move[1], dtype=np.float64), float(move[2])
            s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
            path_yaw = headings(points)
            path_yaw += 2 * math.pi * round((yaw - path_yaw[0]) / (2 * math.pi)) if here is not None else 0.0
            cruise = s[-1] / speed
            duration = cruise + ease  # the two ramps together cost half of each ramp's time
            count = max(1, int(math.ceil(duration * fps))) if s[-1] > 1e-3 else 0
            t = np.arange(1 if here is not None else 0, count + 1) / fps
            where = np.clip(_eased_distance(t, duration, ease) * speed, 0.0, s[-1])
            if len(t):
                where[-1] = s[-1]
            loc = np.column_stack([np.interp(where, s, points[:, i]) for i in range(3)])
            locations.append(loc)
            yaws.append(np.interp(where, s, path_yaw))
            kinds += ["walk" if s[-1] > 1e-3 else "hold"] * len(loc)
            here, yaw = loc[-1], float(yaws[-1][-1])
        elif kind == "turn":
            angle, frames = float(move[1]), int(move[2])
            if here is None:
                raise ValueError("a turn cannot be the first move: start with a hold or a walk")
            u = np.arange(1, frames + 1) / frames
            locations.append(np.repeat(here[None], frames, axis=0))
            yaws.append(yaw + angle * (0.5 - 0.5 * np.cos(math.pi * u)))
            kinds += ["turn"] * frames
            yaw += angle
        elif kind == "hold":
            frames = int(move[1])
            if here is None:
                raise ValueError("a hold cannot be the first move without a position: start with a walk")
            locations.append(np.repeat(here[None], frames, axis=0))
            yaws.append(np.full(frames, yaw))
            kinds += ["hold"] * frames
        else:
            raise ValueError(f"unknown move {kind!r}")
    return np.concatenate(locations), np.concatenate(yaws), np.array(kinds)


def start_at(position, yaw=0.0):
    """Moves helper: a zero-length 'walk' placing the body at ``position`` facing ``yaw``."""
    p = np.asarray(position, dtype=np.float64)
    forward = np.array([-math.sin(yaw), math.cos(yaw), 0.0]) * 1e-6
    return ("walk", np.array([p, p + forward]), 1.0)


def key_motion(obj, frame_start, locations, yaws, *, bone=None):
    """Keyframe the body motion (world locations (F,3) and yaws (F,) of the armature's origin, one per
    frame from ``frame_start``); returns the last frame.

    Without ``bone`` the object itself is keyed (location, Z rotation). With ``bone`` (a root bone, e.g.
    the body) the object stays put and the bone is keyed so it moves exactly as if the object did: its
    pose basis is ``rest^-1 @ motion @ rest`` (location and quaternion). The object must then sit at the
    world origin, unrotated and unscaled."""
    frames = frame_start + np.arange(len(locations))
    locations = np.asarray(locations, dtype=np.float64)
    yaws = np.asarray(yaws, dtype=np.float64)
    if bone is None:
        key_transforms(obj, frames, locations, yaws)
        return int(frames[-1])
    rest = np.array(obj.data.bones[bone].matrix_local, dtype=np.float64)
    rest_inverse = np.linalg.inv(rest)
    values = {("location", i): [] for i in range(3)}
    values.update({("rotation_quaternion", i): [] for i in range(4)})
    previous = None
    for p, yaw in zip(locations, yaws, strict=True):
        c, s = math.cos(yaw), math.sin(yaw)
        motion = np.array([[c, -s, 0.0, p[0]], [s, c, 0.0, p[1]], [0.0, 0.0, 1.0, p[2]], [0.0, 0.0, 0.0, 1.0]])
        basis = Matrix((rest_inverse @ motion @ rest).tolist())
        q = basis.to_quaternion()
        if previous is not None and q.dot(previous) < 0.0:
            q.negate()
        previous = q
        for i in range(3):
            values[("location", i)].append(basis.translation[i])
        for i in range(4):
            values[("rotation_quaternion", i)].append(q[i])
    pose_bone = obj.pose.bones[bone]
    pose_bone.rotation_mode = "QUATERNION"
    prefix = f'pose.bones["{bpy.utils.escape_identifier(bone)}"].'
    key_channels(obj, frames, {(prefix + path, i): np.array(v) for (path, i), v in values.items()}, group=bone)
    pose_bone.location = [values[("location", i)][0] for i in range(3)]
    pose_bone.rotation_quaternion = [values[("rotation_quaternion", i)][0] for i in range(4)]
    return int(frames[-1])


def environment_height(collection, xy, *, top=50.0, depsgraph=None):
    """Height (N,) of the highest surface of ``collection``'s meshes above each xy (NaN where none): a down-cast
    into the walk's own tree of them (``ground.build_tree``)."""
    from mathutils import Vector

    from . import ground

    depsgraph = depsgraph or bpy.context.evaluated_depsgraph_get()
    tree, _ = ground.build_tree([obj for obj in collection.all_objects if obj.type == "MESH"], depsgraph)
    xy = np.atleast_2d(np.asarray(xy, dtype=np.float64))
    out = np.full(len(xy), np.nan)
    if tree is None:
        return out
    down = Vector((0.0, 0.0, -1.0))
    for i, (x, y) in enumerate(xy):
        hit = tree.ray_cast(Vector((x, y, top)), down, 2 * top)
        if hit[0] is not None:
            out[i] = hit[0].z
    return out


def drape(points, collection, *, window=0.5, offset=0.0):
    """``points`` (P,3) with z set to the environment's height under them, averaged over ``window``
    metres of path (so the body rides over bumps rather than following each), plus ``offset``."""
    points = np.array(points, dtype=np.float64)
    z = environment_height(collection, points[:, :2])
    z = np.where(np.isfinite(z), z, 0.0)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    smooth = np.array([z[np.abs(s - si) <= window / 2].mean() for si in s])
    points[:, 2] = smooth + offset
    return points


def key_channels(obj, frames, channels, *, group="Object Transforms"):
    """Linear keys on ``frames`` for each ``(data_path, index) -> values`` of ``obj``, in the action it
    plays (a new one named ``<obj>Motion`` when it has none); the channels must not be keyed yet. Both
    Action APIs through ``action_api`` (slotted on 4.4+, legacy on 4.2)."""
    from . import action_api

    target = action_api.assigned(obj)
    if target is None:
        target = action_api.new_action(f"{obj.name}Motion", id_name=obj.name)
        action_api.assign(obj, target)
    frames = np.asarray(frames, dtype=np.float64)
    linear = action_api.INTERPOLATION["LINEAR"]
    keyed = {(fc.data_path, fc.array_index) for fc in action_api.fcurves(target)}
    for (path, index), values in channels.items():
        if (path, index) in keyed:
            raise ValueError(f"{obj.name}: {path}[{index}] is keyed already")
        fcurve = action_api.new_fcurve(target, path, index, group)
        fcurve.keyframe_points.add(len(frames))
        co = np.column_stack([frames, np.asarray(values, dtype=np.float64)]).astype(np.float32)
        fcurve.keyframe_points.foreach_set("co", co.ravel())
        fcurve.keyframe_points.foreach_set("interpolation", np.full(len(frames), linear, action_api.KEY_ENUM))
        fcurve.update()
    return target.action


def key_transforms(obj, frames, locations, yaws):
    """Linear keys on every given frame for location (x, y, z) and rotation_euler z of ``obj``."""
    obj.rotation_mode = "XYZ"
    channels = {("location", i): locations[:, i] for i in range(3)}
    channels[("rotation_euler", 2)] = yaws
    key_channels(obj, frames, channels)
    obj.location = locations[0]
    obj.rotation_euler = (0.0, 0.0, float(yaws[0]))


def follow_path(obj, curve_obj, walk_start, walk_end):
    """Make ``obj`` follow ``curve_obj`` with a Follow Path constraint (facing +Y along the curve, Z up),
    standing at the curve's start until ``walk_start`` and at its end from ``walk_end`` (eased between).

    ``obj``'s own transform becomes an offset from the path: clear it."""
    curve = curve_obj.data
    curve.use_path = True
    curve.path_duration = 1000
    constraint = obj.constraints.new("FOLLOW_PATH")
    constraint.target = curve_obj
    constraint.use_curve_follow = True
    constraint.forward_axis = "FORWARD_Y"
    constraint.up_axis = "UP_Z"
    curve.eval_time = 0.0
    curve.keyframe_insert("eval_time", frame=walk_start)
    curve.eval_time = float(curve.path_duration)
    curve.keyframe_insert("eval_time", frame=walk_end)
    curve.eval_time = 0.0
    return constraint


def keys_from_follow_path(obj, frame_start, frame_end, *, bone=None, scene=None):
    """Turn ``obj``'s Follow Path motion into keys the live preview follows (it reads keyframes, not
    constraints): sample the evaluated location and heading on every frame, remove the object's Follow
    Path constraints, and key the motion on the object (or on ``bone``, see ``key_motion``).

    Returns (locations (F,3), yaws (F,))."""
    scene = scene or bpy.context.scene
    locations, yaws = [], []
    for frame in range(frame_start, frame_end + 1):
        scene.frame_set(frame)
        matrix = np.array(obj.matrix_world, dtype=np.float64)
        locations.append(matrix[:3, 3])
        yaws.append(math.atan2(-matrix[0, 1], matrix[1, 1]))
    for constraint in [c for c in obj.constraints if c.type == "FOLLOW_PATH"]:
        obj.constraints.remove(constraint)
    obj.location = (0.0, 0.0, 0.0)
    obj.rotation_euler = (0.0, 0.0, 0.0)
    locations, yaws = np.array(locations), np.unwrap(np.array(yaws))
    key_motion(obj, frame_start, locations, yaws, bone=bone)
    scene.frame_set(frame_start)
    return locations, yaws
