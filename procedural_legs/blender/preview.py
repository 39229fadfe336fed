"""Live preview: one frame-change handler walks every armature whose ``live_preview`` is on.

Per rig (keyed by the object's ``session_uid``, never by bpy references, which undo invalidates):

- a ``walk_setup.Walk``: the walk setup and the cached walker states per frame. Going to frame F
  re-simulates from the nearest earlier cached frame (or the start frame), so F's pose is the same
  whether it was played, scrubbed or jumped to; sub-frames interpolate between two cached frames.
  The cache is dropped when a setting changes (``invalidate`` from the property callbacks), when the
  setup, the rest pose, the environment, the body animation or the frame range/rate no longer match
  what it was built from (checked every frame), on undo/redo and on file load;
- a ``snapshots.Snapshot`` of every channel the preview touches (``snapshots``: taken before its first write and
  stored on the object too), so switching the preview off, disabling the add-on, or switching off after a save
  and reload puts back exactly what the user had;
- a status message: a failure inside the handler is caught, printed once with its traceback, kept
  for the panel (``status``), and the preview is switched off for that rig only.

Bodies moved by constraints (Follow Path...), drivers, NLA, an animated parent or keyed parent bones walk on a
body track (``body_motion.ensure_body_track``), sampled with ``scene.frame_set`` and so never from inside the handler
(frame_set there crashes Blender). The handler suppresses itself while a track is sampled. When it finds
no valid track it shows the rig standing at the current frame (feet on the ground under the body as it
is now, not walking, nothing cached) and asks for one: switching the preview on, the Sample Motion
button and the clear-cache button sample at once; in an interactive session a one-shot
``bpy.app.timers`` callback (``sample_pending``) samples right after the frame change. Background
sessions have no event loop for timers: call ``body_motion.ensure_body_track`` (the bake does), or
``sample_pending``. ``track_status`` says which it is for the panel.
"""

import traceback

import bpy
import numpy as np
from bpy.app.handlers import persistent

from ..core import gait, transforms, walker
from . import body_motion, ground, handlers, pose, props, rig_config, user_channels, walk_setup
from .rig import RigError
from .snapshots import (
    clear_snapshots,
    delete_stored_snapshot,
    has_snapshot,
    pop_snapshot,
    snapshot_for_writing,
    snapshot_of,
    store_snapshot,
)

# Memory for cached walker states, shared by every rig (a 6-leg state is about 1.6 kB per frame).
CACHE_BUDGET = 256 * 1024 * 1024

_caches = {}  # session_uid -> walk_setup.Walk
_status = {}  # session_uid -> message of the failure that switched the preview off
_last = {}  # session_uid -> (frame, WalkerState) last shown, for the overlay
_stats = {"frames": 0, "suppressed": 0, "standing": 0, "batched": 0}
_pending = {}  # session_uid -> scene name: rigs whose body track the timer should sample
# Whether the handler schedules the one-shot sampling timer (None: in interactive sessions only; background
# sessions have no event loop to run it). Tests set it.
AUTO_SAMPLE = None

# Tests inject faults here: called with the object before each rig is walked.
fault_hook = None


def invalidate(obj=None):
    """Forget cached walks for ``obj`` (every rig when None); snapshots are kept."""
    if obj is None:
        _caches.clear()
        _last.clear()
    else:
        _caches.pop(obj.session_uid, None)
        _last.pop(obj.session_uid, None)


def track_status(obj, scene=None):
    """A line for the panel on the rig's body track, or None when its body needs none."""
    walk = walk_of(obj)
    if walk is None or not walk.needs_track:
        return None
    scene = scene or bpy.context.scene
    track = body_motion.valid_track(obj, scene, snapshot_of(obj)) if scene is not None else None
    if track is not None:
        return f"Body motion sampled: {len(track)} frames ({track.seconds * 1000:.0f} ms)"
    if obj.session_uid in _pending and _auto_sample():
        return "Body motion not sampled yet: sampling..."
    return "Body motion not sampled: the rig stands still; press Sample Motion"


def cached_rigs():
    return set(_caches)


def walk_of(obj):
    """The rig's current ``walk_setup.Walk`` (cache included), or None."""
    return _caches.get(obj.session_uid)


def status(obj):
    """Why the preview switched itself off for ``obj`` (None when it did not)."""
    return _status.get(obj.session_uid)


def shown(obj):
    """(frame, WalkerState) of the pose last written on ``obj`` (for the overlay and puppet mode), or None."""
    return _last.get(obj.session_uid)


def show(obj, frame, state):
    """``state`` is the pose now written on ``obj`` (puppet mode writes poses outside the walk)."""
    _last[obj.session_uid] = (frame, state)


def cache_bytes():
    """Bytes held by every rig's cached states (at most ``CACHE_BUDGET``)."""
    return sum(walk.nbytes() for walk in _caches.values())


# --------------------------------------------------------------------------------------------------
# Restore
# --------------------------------------------------------------------------------------------------


def restore(obj, scene=None):
    """Put back every channel the preview touched on ``obj``, and forget its snapshot and cache."""
    scene = scene or bpy.context.scene
    snapshot = pop_snapshot(obj)
    if snapshot is not None:
        frame = scene.frame_current + scene.frame_subframe if scene is not None else None
        snapshot.restore(obj, frame=frame)
    delete_stored_snapshot(obj)
    invalidate(obj)


# --------------------------------------------------------------------------------------------------
# Walking one rig
# --------------------------------------------------------------------------------------------------


def walk_for(obj):
    """The rig's ``walk_setup.Walk``, built anew when its setup, name or body motion sources changed."""
    walk = _caches.get(obj.session_uid)
    if (walk is not None and walk.setup.key == rig_config.setup_key(obj) and walk.name == obj.name
            and walk.motion_key == body_motion.motion_key(obj, walk.setup.body_bone)):
        return walk
    walk = walk_setup.Walk(obj)
    _caches[obj.session_uid] = walk
    budget = CACHE_BUDGET // len(_caches)
    for other in _caches.values():
        other.max_bytes = budget
    return walk


def drive(obj, scene, depsgraph, frame=None):
    """Pose ``obj`` for ``frame`` (default: the scene's current frame and sub-frame)."""
    job = _prepare(obj, scene, depsgraph, frame)
    if isinstance(job, _Job):
        walk_setup.advance([job.run] if job.run is not None else [])
        return _finish(job, scene, depsgraph)
    return job


class _Job:
    """One rig on its way to a frame: what ``_prepare`` found, the ``walk_setup.Run`` still to step (None when
    the states it needs are cached), and ``_finish`` writes the pose."""

    __slots__ = ("obj", "walk", "snapshot", "surface", "animated", "frame", "run")

    def __init__(self, obj, walk, snapshot, surface, animated, frame, run):
        self.obj, self.walk, self.snapshot, self.surface = obj, walk, snapshot, surface
        self.animated, self.frame, self.run = animated, frame, run


def environment_surface(obj, depsgraph, shared):
    """(signature, Ground) of the rig's environment; rigs on the same tree with the same slope limit get the
    same Ground object from ``shared`` (one frame's dict), so ``step_many`` sends their rays as one batch."""
    signature, bvh = ground.tree_for(obj, depsgraph)
    slope = obj.procedural_legs.slope_limit
    if shared is None:
        return signature, ground.Ground(bvh, slope)
    key = (id(bvh), slope)
    surface = shared.get(key)
    if surface is None:
        surface = shared[key] = ground.Ground(bvh, slope)
    return signature, surface


def _prepare(obj, scene, depsgraph, frame=None, shared=None, rigs=1):
    """Everything of ``drive`` up to the stepping: the cache checks, then a ``_Job`` (or, for a rig standing
    while its body track is missing, the state it was posed with). ``rigs``: how many rigs this frame change
    walks (the block simulated ahead is shorter for many)."""
    if fault_hook is not None:
        fault_hook(obj)
    if frame is None:
        frame = scene.frame_current + scene.frame_subframe
    walk = walk_for(obj)
    walk.begin_frame_change()  # the user's body per frame, computed once (for _finish)
    snapshot = snapshot_for_writing(obj)
    signature, surface = environment_surface(obj, depsgraph, shared)
    animated = user_channels.animated_channels(obj)
    snapshot.sync(obj, animated)
    if walk.needs_track:
        track = body_motion.valid_track(obj, scene, snapshot)
        walk.track = track
        if track is None:
            walk.reset()  # states walked on a stale track are stale too
            walk.key = None
            return _stand(obj, scene, depsgraph, walk, snapshot, surface, animated, frame)
        _pending.pop(obj.session_uid, None)
    inputs = walk.inputs_key(obj, scene, depsgraph, snapshot, animated)
    if walk.key != inputs or walk.ground_signature != signature:
        walk.reset()
        walk.key, walk.ground_signature = inputs, signature
    run = walk.run_to(obj, scene, depsgraph, snapshot, walk_setup.frames_needed(frame, scene), surface, animated,
                      ahead=True, rigs=rigs)
    return _Job(obj, walk, snapshot, surface, animated, frame, run)


def _finish(job, scene, depsgraph):
    """Write the pose of a prepared rig whose states are now cached (``walk_setup.advance``)."""
    if job.run is not None and job.run.error is not None:
        raise job.run.error
    obj, walk, snapshot, animated, frame = job.obj, job.walk, job.snapshot, job.animated, job.frame
    joints, body, state = walk_setup.state_joints_and_body(walk, obj, scene, depsgraph, snapshot, frame, job.surface,
                                                           animated)
    normals = state.normals if obj.procedural_legs.align_feet else None
    if not walk.setup.writes_body:
        body = None  # the body's channels are driven or constrained: it stays as Blender evaluates it
    user = walk.user_matrices(walk.user_body(obj, obj.evaluated_get(depsgraph), snapshot, frame, animated))
    walk.end_frame_change(frame)
    pose.apply(obj, depsgraph, walk.writer, snapshot, joints, body, walk.setup.body_bone, frame,
               body_frame=walk.body_frame_matrix, animated=animated, foot_normals=normals, user=user,
               foot_rotations=walker.foot_rotations(walk.setup.config, state), controls=walk.controls,
               spine=walk.spine_pose(state) if body is not None else None)
    store_snapshot(obj, snapshot)
    show(obj, frame, state)
    return state


def _stand(obj, scene, depsgraph, walk, snapshot, surface, animated, frame):
    """No body track yet: pose the rig standing under its body as evaluated now (feet at their rest points
    on the ground, nothing cached) and ask for the track to be sampled."""
    _request_sampling(obj, scene)
    evaluated = obj.evaluated_get(depsgraph)
    walk.user_memo = None
    user = pose.user_body(obj, evaluated, snapshot, walk.setup.body_bone, frame, animated)
    m = walk.core_body(user.world)
    surface.body_origin = m[:3, 3]
    state = walker.init_state(walk.setup.config, m, surface)
    body = state.body_matrix if walk.setup.writes_body else None
    normals = state.normals if obj.procedural_legs.align_feet else None
    pose.apply(obj, depsgraph, walk.writer, snapshot, state.joints, body, walk.setup.body_bone, frame,
               body_frame=walk.body_frame_matrix, animated=animated, foot_normals=normals, user=user,
               foot_rotations=walker.foot_rotations(walk.setup.config, state), controls=walk.controls,
               spine=walk.spine_pose(state) if body is not None else None)
    store_snapshot(obj, snapshot)
    show(obj, frame, state)
    _stats["standing"] += 1
    return state


def _auto_sample():
    return (not bpy.app.background) if AUTO_SAMPLE is None else bool(AUTO_SAMPLE)


def _request_sampling(obj, scene):
    _pending[obj.session_uid] = scene.name
    if _auto_sample() and not bpy.app.timers.is_registered(sample_pending):
        bpy.app.timers.register(sample_pending, first_interval=0.0)


def pending_samples():
    """session_uids of the rigs waiting for their body track."""
    return set(_pending)


def sample_pending():
    """Sample the body track of every rig that asked for one (the one-shot timer; callable directly where
    no timer runs). Returns None (the timer is not repeated)."""
    pending = dict(_pending)
    _pending.clear()
    for uid, scene_name in pending.items():
        scene = bpy.data.scenes.get(scene_name)
        if scene is None:
            continue
        obj = next((o for o in scene.objects if o.session_uid == uid), None)
        if obj is None or obj.type != "ARMATURE" or not obj.procedural_legs.live_preview:
            continue
        try:
            body_motion.ensure_body_track(obj, scene)
        except Exception as error:  # noqa: BLE001 - reported once, preview off for this rig only
            _fail(obj, error)
    return None


def ensure_tracks(scene, objects=None):
    """Sample the missing body tracks of ``objects`` (default: every rig of ``scene`` with preview on),
    outside any handler. Returns how many rigs have a valid track afterwards."""
    count = 0
    names = [o.name for o in (objects if objects is not None else scene.objects)]
    for name in names:
        obj = bpy.data.objects.get(name)
        if obj is None or obj.type != "ARMATURE" or not obj.procedural_legs.live_preview:
            continue
        try:
            if body_motion.ensure_body_track(obj, scene) is not None:
                count += 1
        except Exception as error:  # noqa: BLE001
            _fail(obj, error)
    return count


def report_failure(statuses, obj, error, feature, prefix=""):
    """Keep the message of ``error`` in ``statuses`` (session_uid -> message, for the panel) and print it once
    (with its traceback unless it is a ``RigError``, whose message says what to fix): ``feature`` of the rig
    switched off. Returns the message."""
    uid = obj.session_uid
    if isinstance(error, RigError):
        message = f"{prefix}{error}"
    else:
        message = f"{feature[:1].upper()}{feature[1:]} stopped: {type(error).__name__}: {error}"
    first = statuses.get(uid) != message
    statuses[uid] = message
    if first:
        print(f"procedural_legs: {feature} of '{obj.name}' switched off: {message}")
        if not isinstance(error, RigError):
            traceback.print_exception(error)
    return message


def _fail(obj, error):
    report_failure(_status, obj, error, "live preview")
    settings = obj.procedural_legs
    if settings.live_preview:
        settings.live_preview = False  # its update callback restores the rig's channels
    else:
        _safe_restore(obj)


def _safe_restore(obj, scene=None):
    try:
        restore(obj, scene)
    except Exception as error:  # noqa: BLE001 - a failing restore must not break playback either
        print(f"procedural_legs: could not restore '{obj.name}': {error}")


def walk_rigs(scene, depsgraph):
    """Walk every rig of ``scene`` with live preview on; returns how many were posed.

    Each rig is checked and prepared on its own (``_prepare``), then every rig that needs new frames is
    stepped together (``walk_setup.advance``: one ``step_many`` per frame for all of them, rigs on one
    environment sharing one Ground), then each pose is written (``_finish``). A failure at any stage stops
    the preview of that rig only."""
    posed = 0
    ground.begin_frame()
    try:
        jobs = []
        shared = {}
        rigs = [obj for obj in scene.objects if obj.type == "ARMATURE"
                and getattr(getattr(obj, "procedural_legs", None), "live_preview", False)]
        frame = scene.frame_current + scene.frame_subframe  # (read once: the same for every rig)
        for obj in rigs:
            try:
                job = _prepare(obj, scene, depsgraph, frame, shared=shared, rigs=len(rigs))
            except Exception as error:  # noqa: BLE001 - reported once, preview off for this rig only
                _fail(obj, error)
                continue
            if isinstance(job, _Job):
                jobs.append(job)
            else:
                posed += 1  # standing, already posed
        _stats["batched"] = sum(job.run is not None for job in jobs)
        walk_setup.advance([job.run for job in jobs if job.run is not None])
        for job in jobs:
            try:
                _finish(job, scene, depsgraph)
                posed += 1
            except Exception as error:  # noqa: BLE001
                _fail(job.obj, error)
    finally:
        ground.end_frame()
    return posed


def live_preview_toggled(obj, context):
    scene = context.scene if context is not None and context.scene is not None else bpy.context.scene
    if obj.procedural_legs.live_preview:
        _status.pop(obj.session_uid, None)
        invalidate(obj)
        show_walk(obj, scene)
    else:
        _safe_restore(obj, scene)


def show_walk(obj, scene):
    """Pose ``obj`` (live preview on) with its walk at ``scene``'s current frame, outside the frame handler; a
    failure switches its preview off with the message (``_fail``), nothing raises."""
    if scene is None or obj.name not in scene.objects:
        return
    try:
        if not body_motion.in_handler():
            # Outside any handler: sample a body track now when the body needs one (this goes back to the current
            # frame, which walks the rig already).
            body_motion.ensure_body_track(obj, scene)
        drive(obj, scene, bpy.context.evaluated_depsgraph_get())
    except Exception as error:  # noqa: BLE001
        _fail(obj, error)


@persistent
def on_frame_change(scene, depsgraph=None):
    if depsgraph is None:
        depsgraph = bpy.context.evaluated_depsgraph_get()
    if body_motion.sampling():
        _stats["suppressed"] += 1  # a body track is being sampled: the frames it steps are not walked
        return
    _stats["frames"] += 1
    with body_motion.handler_scope():
        walk_rigs(scene, depsgraph)


@persistent
def on_file_load(*_args):
    invalidate()
    body_motion.clear_tracks()
    _pending.clear()
    clear_snapshots()
    _status.clear()
    ground.clear()


@persistent
def on_undo_redo(*_args):
    # Undo brings back the data of an earlier step, with the pose the preview had written then and the
    # snapshot stored beside it (SNAPSHOT_PROPERTY): that stored snapshot is the one that matches the
    # data now, so the in-memory ones (and what they remember writing) are dropped with every cache.
    invalidate()
    body_motion.clear_tracks()
    clear_snapshots()
    ground.clear()


def restore_all():
    """Restore every rig the preview has touched (add-on disabled)."""
    for obj in list(getattr(bpy.data, "objects", ())):
        try:
            if has_snapshot(obj):
                _safe_restore(obj)
        except ReferenceError:
            continue
    clear_snapshots()


# --------------------------------------------------------------------------------------------------
# Overlay data, panel section, operator
# --------------------------------------------------------------------------------------------------


def latest_overlay_data(obj):
    """What the viewport overlay draws from ``obj``'s latest walked frame, or None (nothing walked yet).

    ``{"footholds": (N, 3) planned footholds (swing targets of legs in the air, feet of planted legs),
    "support": (K, 3) planted feet around their centre, in order, "trend": (origin, vector): the adaptive
    gait's trend from the body, one reach long per unit of trend}`` (world space)."""
    entry = _last.get(obj.session_uid)
    if entry is None:
        return None
    _frame, state = entry
    planted = state.progress >= 1.0
    feet = np.asarray(state.feet)[planted]
    support = feet
    if len(feet) >= 3:
        centre = feet.mean(axis=0)
        order = np.argsort(np.arctan2(feet[:, 1] - centre[1], feet[:, 0] - centre[0]))
        support = feet[order]
    footholds = np.where(planted[:, None], state.feet, state.swing_target)
    data = {"footholds": np.array(footholds), "support": np.array(support)}
    walk = walk_of(obj)
    if walk is not None and len(state.feet):
        config = walk.setup.config
        body = np.asarray(state.body_matrix)
        vector = gait.trend(transforms.apply(body, config.rest), state.feet, config.reach)
        data["trend"] = (body[:3, 3].copy(), vector * float(np.mean(config.reach)))
    return data


class PROCEDURAL_LEGS_OT_clear_cache(bpy.types.Operator):
    bl_idname = "procedural_legs.clear_cache"
    bl_label = "Clear Walk Cache"
    bl_description = "Forget the cached walk of the active armature (of every rig when none is active)"
    bl_options = {"REGISTER"}

    def execute(self, context):
        obj = context.object
        if obj is not None and obj.type == "ARMATURE":
            invalidate(obj)
            body_motion.clear_tracks(obj)
            _status.pop(obj.session_uid, None)
        else:
            invalidate()
            body_motion.clear_tracks()
        ground.clear()
        if context.scene is not None:
            ensure_tracks(context.scene)
            walk_rigs(context.scene, context.evaluated_depsgraph_get())
        return {"FINISHED"}


class PROCEDURAL_LEGS_OT_sample_motion(bpy.types.Operator):
    bl_idname = "procedural_legs.sample_motion"
    bl_label = "Sample Motion"
    bl_description = ("Sample the body's motion (constraints such as Follow Path, drivers, NLA, animated parents) "
                      "on every frame of the scene, so the live preview and the bake can walk it")
    bl_options = {"REGISTER"}

    @classmethod
    def poll(cls, context):
        obj = context.object
        return obj is not None and obj.type == "ARMATURE" and context.scene is not None

    def execute(self, context):
        obj, scene = context.object, context.scene
        try:
            track = body_motion.ensure_body_track(obj, scene, force=True)
        except RigError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        if track is None:
            self.report({"INFO"}, "The body moves by its own keyframes only: nothing to sample")
        else:
            self.report({"INFO"}, f"Sampled {len(track)} frames of the body's motion")
        return {"FINISHED"}


def draw_preview_section(layout, context):
    """Status, cache size and the clear-cache button; the walk panel calls this."""
    obj = context.object
    if obj is None or obj.type != "ARMATURE":
        return
    message = status(obj)
    if message:
        box = layout.box()
        box.alert = True
        for index, line in enumerate(_wrap(message, 60)):
            box.label(text=line, icon="ERROR" if index == 0 else "BLANK1")
    walk = walk_of(obj)
    if walk is not None and walk.notice:
        for line in _wrap(walk.notice, 60):
            layout.label(text=line, icon="INFO")
    line = track_status(obj, context.scene)
    if line is not None:
        row = layout.row(align=True)
        row.label(text=line, icon="CURVE_PATH")
        row.operator(PROCEDURAL_LEGS_OT_sample_motion.bl_idname, text="", icon="FILE_REFRESH")
    row = layout.row(align=True)
    if walk is not None and walk.states:
        row.label(text=f"Cached {len(walk.states)} frames, {walk.nbytes() / 1024:.0f} KiB", icon="FILE_CACHE")
    else:
        row.label(text="Nothing cached", icon="FILE_CACHE")
    row.operator(PROCEDURAL_LEGS_OT_clear_cache.bl_idname, text="", icon="TRASH")


def _wrap(text, width):
    words, lines, line = text.split(), [], ""
    for word in words:
        if line and len(line) + 1 + len(word) > width:
            lines.append(line)
            line = word
        else:
            line = f"{line} {word}".strip()
    if line:
        lines.append(line)
    return lines or [text]


CLASSES = (PROCEDURAL_LEGS_OT_clear_cache, PROCEDURAL_LEGS_OT_sample_motion)


def register_extra():
    add_handlers()


def unregister_extra():
    restore_all()
    remove_handlers()


props.listen(changed=invalidate, live_preview_toggled=live_preview_toggled)


def add_handlers():
    handlers.add_each((("frame_change_post", on_frame_change), ("load_post", on_file_load),
                       ("undo_post", on_undo_redo), ("redo_post", on_undo_redo)))


def remove_handlers():
    handlers.remove_all()
    if bpy.app.timers.is_registered(sample_pending):
        bpy.app.timers.unregister(sample_pending)
    _pending.clear()
    invalidate()
    body_motion.clear_tracks()
