"""What moves a rig's body, and its body track.

Bodies moved by anything but their own F-curves (constraints such as Follow Path, drivers, NLA strips, an
animated parent object, keyed parent bones of the body bone) are walked from a *body track*: the body's
evaluated world matrix (without the preview's own body offset) on every frame of the scene's range,
sampled by stepping the frames with ``scene.frame_set`` while the preview's handler is suppressed
(``ensure_body_track``). ``frame_set`` is never called from inside the frame-change handler: doing so
crashes Blender (a segfault on 4.2 and 5.0, measured here), so the handler only asks for a track (see
``preview``). Tracks live in this module keyed by (scene name, object session_uid), are checked against a
digest of everything that moves the body (``track_key``: its animation, drivers, constraints and their
targets' animation and data, parents, the frame range) and are bounded in memory (``TRACK_BUDGET``).
Pure-F-curve bodies keep the analytic path.
"""

import contextlib
import itertools
import time
import zlib

import bpy
import numpy as np

from . import pose, rig, user_channels
from .cache_keys import fcurve_digest, floats_key, rna_digest, static_channels
from .rig import RigError
from .snapshots import snapshot_of

# --------------------------------------------------------------------------------------------------
# What moves the body
# --------------------------------------------------------------------------------------------------

_OBJECT_PROPS = user_channels.CHANNELS + ("delta_location", "delta_rotation_euler", "delta_rotation_quaternion",
                                    "delta_scale")
# Object constraints that act like a parent (world = their matrix @ the object's own): the preview can
# still put its body offset into the object's channels underneath them.
PARENT_LIKE_CONSTRAINTS = {"FOLLOW_PATH", "CHILD_OF"}
_MAX_DEPTH = 4  # how far constraint targets / driver targets / parents are followed for the track key


def _body_chain_names(obj, body_bone):
    if not body_bone:
        return []
    bone = obj.data.bones[body_bone]
    return [bone.name] + [p.name for p in bone.parent_recursive]


def _is_body_path(path, bones):
    if path in _OBJECT_PROPS:
        return True
    return any(path.startswith(f'pose.bones["{b}"].') and path.rsplit(".", 1)[-1] in user_channels.CHANNELS
               for b in bones)


def nla_in_use(anim):
    if anim is None:
        return False
    if anim.action is not None and (anim.action_influence < 1.0 or anim.action_blend_type != "REPLACE"):
        return True
    return anim.use_nla and any(not t.mute and len(t.strips) for t in anim.nla_tracks)


def id_animated(id_):
    anim = getattr(id_, "animation_data", None)
    return anim is not None and (anim.action is not None or len(anim.drivers) > 0 or nla_in_use(anim))


def parent_moves(obj):
    parent = obj.parent
    depth = 0
    while parent is not None and depth < 32:
        if id_animated(parent) or pose.active_constraints(parent):
            return True
        if parent.type == "CURVE" and getattr(parent.data, "use_path", False) and id_animated(parent.data):
            return True
        parent = parent.parent
        depth += 1
    return False


def body_motion_sources(obj, body_bone):
    """What moves the body besides its own F-curves (a list of phrases for the panel; empty: the analytic
    path, F-curves evaluated directly, is exact)."""
    found = []
    if pose.active_constraints(obj):
        found.append("constraints on the object")
    bones = _body_chain_names(obj, body_bone)
    for name in bones:
        if pose.active_constraints(obj.pose.bones[name]):
            found.append(f"constraints on bone '{name}'")
    if len(bones) > 1:
        # The analytic path takes the body bone's ancestors as evaluated at the current frame: keyed ones move the
        # body from frame to frame like an animated parent.
        keyed = {f.data_path.rsplit(".", 1)[0] for f in user_channels.action_fcurves(obj)
                 if not f.mute and f.data_path.rsplit(".", 1)[-1] in user_channels.CHANNELS}
        found.extend(f"keyframes on parent bone '{name}'" for name in bones[1:] if f'pose.bones["{name}"]' in keyed)
    anim = obj.animation_data
    if anim is not None:
        if any(not d.mute and _is_body_path(d.data_path, bones) for d in anim.drivers):
            found.append("drivers on the body")
        if nla_in_use(anim):
            found.append("NLA strips or action blending")
    if parent_moves(obj):
        found.append("an animated parent")
    return found


def _driven_owner(obj, body_bone):
    anim = obj.animation_data
    if anim is None:
        return False
    if body_bone is None:
        return any(not d.mute and d.data_path in _OBJECT_PROPS for d in anim.drivers)
    return any(not d.mute and _is_body_path(d.data_path, [body_bone]) and d.data_path.startswith("pose.")
               for d in anim.drivers)


def body_writable(obj, body_bone):
    """Whether the preview can put its body offset into the body's channels: not when they are driven
    (the driver overwrites them) or overridden by a constraint (any on a body bone, and on the object any
    but the parent-like ones)."""
    if _driven_owner(obj, body_bone):
        return False
    if body_bone is None:
        return all(c.type in PARENT_LIKE_CONSTRAINTS for c in pose.active_constraints(obj))
    return not pose.active_constraints(obj.pose.bones[body_bone])


def motion_key(obj, body_bone):
    """Cheap per-frame check that what moves the body is still of the same kind (else the walk is rebuilt)."""
    return (tuple(body_motion_sources(obj, body_bone)), body_writable(obj, body_bone))


def sampling_notice(obj, body_bone, sources=None, writes_body=True):
    """A note for the panel on how the body's motion is read (None for plain keyframes)."""
    sources = body_motion_sources(obj, body_bone) if sources is None else sources
    if not sources:
        return None
    text = f"The body moves by {', '.join(sources)}: its motion is sampled frame by frame (Sample Motion)"
    if not writes_body:
        text += "; its channels are driven or constrained, so the body height/tilt offset is off"
    return text


# --------------------------------------------------------------------------------------------------
# Digest of everything that moves the body (the body track's key)
# --------------------------------------------------------------------------------------------------


def _action_fcurves(action, slot=None):
    if action is None:
        return []
    if "slots" in action.bl_rna.properties:
        result = []
        for layer in action.layers:
            for strip in layer.strips:
                if strip.type != "KEYFRAME":
                    continue
                for bag in strip.channelbags:
                    if slot is None or bag.slot == slot:
                        result.extend(bag.fcurves)
        return result
    return list(action.fcurves)


def _driver_digest(fcurve, deps):
    driver = fcurve.driver
    variables = []
    for var in driver.variables:
        targets = []
        for target in var.targets:
            id_ = target.id
            if isinstance(id_, bpy.types.Object):
                deps.append(id_)
            targets.append((id_.name if id_ is not None else None, target.data_path, target.bone_target,
                            target.transform_type, target.transform_space, target.rotation_mode))
        variables.append((var.name, var.type, tuple(targets)))
    return (fcurve.data_path, fcurve.array_index, fcurve.mute, driver.type, driver.expression, driver.use_self,
            tuple(variables), fcurve_digest([fcurve]))


def anim_digest(id_, deps, keep=None):
    """(digest, animated paths) of an ID's action, drivers and NLA; ``keep(path)`` filters channels."""
    anim = getattr(id_, "animation_data", None)
    if anim is None:
        return None, set()
    keep = keep or (lambda _path: True)
    fcurves = [f for f in user_channels.action_fcurves(id_) if keep(f.data_path)]
    drivers = [d for d in anim.drivers if keep(d.data_path)]
    animated = {f.data_path for f in fcurves} | {d.data_path for d in drivers}
    nla = []
    for track in anim.nla_tracks:
        strips = []
        for strip in track.strips:
            curves = [f for f in _action_fcurves(strip.action) if keep(f.data_path)]
            animated |= {f.data_path for f in curves}
            strips.append((strip.name, strip.action.name if strip.action else None, floats_key(
                (strip.frame_start, strip.frame_end, strip.action_frame_start, strip.action_frame_end,
                 strip.influence, strip.repeat, strip.scale, strip.blend_in, strip.blend_out)),
                strip.blend_type, strip.extrapolation, strip.mute, strip.use_reverse,
                strip.use_animated_influence, strip.use_animated_time, fcurve_digest(curves)))
        nla.append((track.name, track.mute, track.is_solo, tuple(strips)))
    digest = (anim.action.name if anim.action else None, fcurve_digest(fcurves),
              tuple(_driver_digest(d, deps) for d in drivers), anim.use_nla, round(anim.action_influence, 9),
              anim.action_blend_type, anim.action_extrapolation, tuple(nla))
    return digest, animated


def _points_crc(collection, attribute, width):
    values = np.empty(len(collection) * width, dtype=np.float32)
    if len(collection):
        collection.foreach_get(attribute, values)
    return zlib.crc32(values.tobytes())


_CURVE_PROPS = ("use_path", "path_duration", "eval_time", "use_path_follow", "use_path_clamp", "use_radius",
                "use_stretch", "use_deform_bounds", "twist_mode", "twist_smooth", "dimensions", "resolution_u")


def _data_digest(data, deps):
    if isinstance(data, bpy.types.Curve):
        anim, animated = anim_digest(data, deps)
        props = tuple((p, getattr(data, p)) for p in _CURVE_PROPS if hasattr(data, p) and p not in animated)
        splines = []
        for spline in data.splines:
            if spline.type == "BEZIER":
                points = spline.bezier_points
                shape = tuple(_points_crc(points, a, 3) for a in ("co", "handle_left", "handle_right")) + tuple(
                    _points_crc(points, a, 1) for a in ("radius", "tilt"))
            else:
                points = spline.points
                shape = (_points_crc(points, "co", 4),) + tuple(_points_crc(points, a, 1) for a in ("radius", "tilt"))
            splines.append((spline.type, spline.use_cyclic_u, spline.use_endpoint_u, spline.use_bezier_u,
                            spline.order_u, spline.resolution_u, len(points), shape))
        return ("CURVE", data.name, anim, props, tuple(splines))
    if isinstance(data, bpy.types.Mesh):
        return ("MESH", data.name, len(data.vertices), len(data.polygons), _points_crc(data.vertices, "co", 3))
    return None


def _object_digest(obj, seen, depth, keep=None, extra=(), digested=()):
    """Everything of ``obj`` that can move it or what depends on it (recursively: parents, constraint and
    driver targets, up to ``_MAX_DEPTH``); ``digested``: ``obj``'s properties the caller keys itself."""
    if obj.name in seen or depth > _MAX_DEPTH:
        return (obj.name,)
    seen.add(obj.name)
    deps = []
    anim, animated = anim_digest(obj, deps, keep)
    statics = tuple((p, floats_key(getattr(obj, p))) for p in _OBJECT_PROPS if p not in animated and p not in digested)
    constraints = tuple(rna_digest(c, animated, f'constraints["{c.name}"].', deps) for c in obj.constraints)
    bone_constraints = []
    for name in extra:
        pose_bone = obj.pose.bones[name]
        prefix = f'pose.bones["{name}"].constraints'
        bone_constraints.append((name, tuple(rna_digest(c, animated, f'{prefix}["{c.name}"].', deps)
                                             for c in pose_bone.constraints)))
    parent = None
    if obj.parent is not None:
        parent = (obj.parent_type, obj.parent_bone, floats_key(obj.matrix_parent_inverse),
                  _object_digest(obj.parent, seen, depth + 1))
    data = _data_digest(obj.data, deps) if obj.type in ("CURVE", "MESH") and depth > 0 else None
    others = tuple(_object_digest(d, seen, depth + 1) for d in {d.name: d for d in deps}.values())
    return (obj.name, obj.type, obj.rotation_mode, anim, statics, constraints, tuple(bone_constraints), parent,
            data, others)


def track_key(obj, scene, snapshot=None, body_bone=None, animated=None):
    """Digest of everything the body track of ``obj`` depends on: the frame range, the body's own channels
    (static values, animation, drivers, NLA), its constraints and their targets (their animation and, for
    curves and meshes, their data), parents; never changes from frame to frame on its own."""
    animated = user_channels.animated_channels(obj) if animated is None else animated
    bones = _body_chain_names(obj, body_bone)

    def relevant(path):
        return not path.startswith("pose.") or any(path.startswith(f'pose.bones["{b}"].') for b in bones)

    # The object's own channels are keyed by ``static_channels``, from the user's values: for a rig without a
    # body bone the preview writes its body offset there on every frame.
    digest = _object_digest(obj, set(), 0, keep=relevant, extra=bones, digested=user_channels.CHANNELS)
    return (scene.name, scene.frame_start, scene.frame_end, body_bone, digest,
            static_channels(obj, body_bone, snapshot, animated), body_writable(obj, body_bone))


# --------------------------------------------------------------------------------------------------
# Body track: the body's evaluated world matrix on every frame, sampled with frame_set
# --------------------------------------------------------------------------------------------------

# Memory for every rig's body tracks together (128 bytes per frame each); oldest tracks are dropped first.
TRACK_BUDGET = 64 * 1024 * 1024
_tracks = {}  # (scene name, session_uid) -> BodyTrack, oldest first
_guard = {"sampling": 0, "handler": 0}
_serials = itertools.count(1)
stats = {"samplings": 0, "frames_sampled": 0}


class BodyTrack:
    """World matrices (F,4,4) of a body owner (the object, or the object @ the body bone's pose) for the
    frames ``frame_start``..``frame_start + F - 1``, without the preview's body offset."""

    __slots__ = ("frame_start", "matrices", "key", "serial", "seconds", "name")

    def __init__(self, frame_start, matrices, key, name, seconds=0.0):
        self.frame_start = int(frame_start)
        self.matrices = np.asarray(matrices, dtype=np.float64)
        self.key = key
        self.serial = next(_serials)
        self.seconds = seconds
        self.name = name

    @property
    def frame_end(self):
        return self.frame_start + len(self.matrices) - 1

    def __len__(self):
        return len(self.matrices)

    def matrix(self, frame):
        """The body owner's world matrix at integer ``frame`` (held at the ends outside the range)."""
        index = min(max(int(frame) - self.frame_start, 0), len(self.matrices) - 1)
        return self.matrices[index].copy()

    @property
    def nbytes(self):
        return self.matrices.nbytes


def sampling():
    """True while a body track is being sampled (the preview's handler must then do nothing)."""
    return _guard["sampling"] > 0


def in_handler():
    return _guard["handler"] > 0


@contextlib.contextmanager
def handler_scope():
    """The preview's frame-change handler runs inside this: no sampling (no frame_set) from in there."""
    _guard["handler"] += 1
    try:
        yield
    finally:
        _guard["handler"] -= 1


def _track_id(obj, scene):
    return (scene.name, obj.session_uid)


def stored_track(obj, scene):
    """The rig's body track as last sampled (valid or not), or None."""
    return _tracks.get(_track_id(obj, scene))


def valid_track(obj, scene, snapshot=None, key=None):
    """The rig's body track when it still matches what moves the body (``track_key``), else None (a stale
    track is dropped)."""
    ident = _track_id(obj, scene)
    track = _tracks.get(ident)
    if track is None:
        return None
    if key is None:
        snapshot = snapshot_of(obj) if snapshot is None else snapshot
        key = track_key(obj, scene, snapshot, rig.body_bone_name(obj))
    if track.key != key:
        del _tracks[ident]
        return None
    return track


def clear_tracks(obj=None):
    """Forget body tracks (of ``obj`` in any scene; every one when None)."""
    if obj is None:
        _tracks.clear()
        return
    for ident in [i for i in _tracks if i[1] == obj.session_uid]:
        del _tracks[ident]


def tracks_bytes():
    return sum(t.nbytes for t in _tracks.values())


def _store_track(ident, track):
    _tracks.pop(ident, None)
    if track.nbytes > TRACK_BUDGET:
        raise RigError(f"The frame range is too long to sample the body's motion ({len(track)} frames)")
    while _tracks and tracks_bytes() + track.nbytes > TRACK_BUDGET:
        del _tracks[next(iter(_tracks))]
    _tracks[ident] = track


def _owner_world(obj, depsgraph, body_bone):
    evaluated = obj.evaluated_get(depsgraph)
    world = np.array(evaluated.matrix_world, dtype=np.float64)
    if body_bone:
        world = world @ np.array(evaluated.pose.bones[body_bone].matrix, dtype=np.float64)
    return world


def scene_depsgraph(scene):
    context_scene = getattr(bpy.context, "scene", None)
    if context_scene is not None and context_scene == scene:
        return bpy.context.evaluated_depsgraph_get()
    return scene.view_layers[0].depsgraph


def sample_body_track(obj, scene, snapshot=None):
    """Sample the body owner's evaluated world matrix on every frame of the scene's range by stepping the
    frames (the preview's handler suppressed), then go back to the frame the scene was on (which walks
    the rig with the new track). Returns the BodyTrack. Never call it from a frame-change handler."""
    if in_handler():
        raise RuntimeError("the body's motion cannot be sampled from inside a frame-change handler "
                           "(scene.frame_set there crashes Blender)")
    snapshot = snapshot_of(obj) if snapshot is None else snapshot
    body_bone = rig.body_bone_name(obj)
    obj_name = obj.name
    key = track_key(obj, scene, snapshot, body_bone)
    start, end = scene.frame_start, scene.frame_end
    if end < start:
        raise RigError(f"Scene '{scene.name}' has an empty frame range")
    if (end - start + 1) * 128 > TRACK_BUDGET:
        raise RigError(f"The frame range is too long to sample the body's motion ({end - start + 1} frames)")
    frame, subframe = scene.frame_current, scene.frame_subframe
    # The body channels hold the preview's offset: put the user's values back while sampling (animated
    # ones are re-evaluated by every frame_set anyway; the walk writes the offset again afterwards).
    if snapshot is not None and snapshot.covers(body_bone):
        owner = obj if body_bone is None else obj.pose.bones[body_bone]
        entry = snapshot.values[body_bone]
        owner.rotation_mode = entry["rotation_mode"]
        for prop in user_channels.CHANNELS:
            setattr(owner, prop, entry[prop])
    clock = time.perf_counter()
    matrices = np.empty((end - start + 1, 4, 4), dtype=np.float64)
    track = None
    try:
        _guard["sampling"] += 1
        try:
            for index, f in enumerate(range(start, end + 1)):
                scene.frame_set(f)
                matrices[index] = _owner_world(bpy.data.objects[obj_name], scene_depsgraph(scene), body_bone)
        finally:
            _guard["sampling"] -= 1
        obj = bpy.data.objects[obj_name]
        track = BodyTrack(start, matrices, key, obj_name, time.perf_counter() - clock)
        _store_track(_track_id(obj, scene), track)
        stats["samplings"] += 1
        stats["frames_sampled"] += len(matrices)
    finally:
        scene.frame_set(frame, subframe=subframe)
    obj = bpy.data.objects[obj_name]
    if track_key(obj, scene, snapshot_of(obj) if snapshot is None else snapshot, body_bone) != key:
        _tracks.pop(_track_id(obj, scene), None)
        raise RigError(f"What moves the body of '{obj_name}' changes from frame to frame (something it depends "
                       "on is not animated in a way the preview can follow): its motion cannot be cached")
    return track


def ensure_body_track(obj, scene=None, *, snapshot=None, force=False):
    """The valid body track of ``obj`` (sampled now when missing or stale, or when ``force``), or None when
    the body moves by its own F-curves only (the analytic path needs none). Call it outside frame-change
    handlers, e.g. before a bake: it steps the scene's frames and goes back to the current one."""
    scene = scene or bpy.context.scene
    body_bone = rig.body_bone_name(obj)
    if not body_motion_sources(obj, body_bone):
        return None
    snapshot = snapshot_of(obj) if snapshot is None else snapshot
    if not force:
        track = valid_track(obj, scene, snapshot)
        if track is not None:
            return track
    return sample_body_track(obj, scene, snapshot)
