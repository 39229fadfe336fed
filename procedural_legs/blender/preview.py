"""Live preview: one frame-change handler walks every armature whose ``live_preview`` is on.

Per rig (keyed by the object's ``session_uid``, never by bpy references, which undo invalidates):

- a ``walk_setup.Walk``: the walk setup and the cached walker states per frame. Going to frame F
  re-simulates from the nearest earlier cached frame (or the start frame), so F's pose is the same
  whether it was played, scrubbed or jumped to; sub-frames interpolate between two cached frames.
  The cache is dropped when a setting changes (``invalidate`` from the property callbacks), when the
  setup, the rest pose, the environment, the body animation or the frame range/rate no longer match
  what it was built from (checked every frame), on undo/redo and on file load;
- a ``pose.Snapshot`` of every channel the preview touches, taken before its first write and stored
  on the object too (``SNAPSHOT_PROPERTY``, a hidden custom property), so switching the preview off,
  disabling the add-on, or switching off after a save and reload puts back exactly what the user had;
- a status message: a failure inside the handler is caught, printed once with its traceback, kept
  for the panel (``status``), and the preview is switched off for that rig only.
"""

import traceback

import bpy
from bpy.app.handlers import persistent

from . import ground, handlers, pose, walk_setup
from .rig import RigError

SNAPSHOT_PROPERTY = "_procedural_legs_snapshot"
# Memory for cached walker states, shared by every rig (a 6-leg state is about 1.6 kB per frame).
CACHE_BUDGET = 256 * 1024 * 1024

_caches = {}  # session_uid -> walk_setup.Walk
_snapshots = {}  # session_uid -> pose.Snapshot
_status = {}  # session_uid -> message of the failure that switched the preview off
_last = {}  # session_uid -> (frame, WalkerState) last shown, for the overlay
_stats = {"frames": 0}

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


def cached_rigs():
    return set(_caches)


def walk_of(obj):
    """The rig's current ``walk_setup.Walk`` (cache included), or None."""
    return _caches.get(obj.session_uid)


def status(obj):
    """Why the preview switched itself off for ``obj`` (None when it did not)."""
    return _status.get(obj.session_uid)


def cache_bytes():
    """Bytes held by every rig's cached states (at most ``CACHE_BUDGET``)."""
    return sum(walk.nbytes() for walk in _caches.values())


# --------------------------------------------------------------------------------------------------
# Snapshots
# --------------------------------------------------------------------------------------------------


def _snapshot(obj):
    snapshot = _snapshots.get(obj.session_uid)
    if snapshot is None:
        text = obj.get(SNAPSHOT_PROPERTY)
        snapshot = pose.Snapshot.from_json(text) if isinstance(text, str) else pose.Snapshot()
        _snapshots[obj.session_uid] = snapshot
    return snapshot


def _store_snapshot(obj, snapshot):
    if snapshot.dirty or SNAPSHOT_PROPERTY not in obj.keys():
        obj[SNAPSHOT_PROPERTY] = snapshot.to_json()
        snapshot.dirty = False


def restore(obj, scene=None):
    """Put back every channel the preview touched on ``obj``, and forget its snapshot and cache."""
    scene = scene or bpy.context.scene
    snapshot = _snapshots.pop(obj.session_uid, None)
    if snapshot is None and isinstance(obj.get(SNAPSHOT_PROPERTY), str):
        snapshot = pose.Snapshot.from_json(obj[SNAPSHOT_PROPERTY])
    if snapshot is not None:
        frame = scene.frame_current + scene.frame_subframe if scene is not None else None
        snapshot.restore(obj, frame=frame)
    if SNAPSHOT_PROPERTY in obj.keys():
        del obj[SNAPSHOT_PROPERTY]
    invalidate(obj)


# --------------------------------------------------------------------------------------------------
# Walking one rig
# --------------------------------------------------------------------------------------------------


def _walk_for(obj):
    walk = _caches.get(obj.session_uid)
    if walk is not None and walk.setup.key == walk_setup.setup_key(obj) and walk.name == obj.name:
        return walk
    walk = walk_setup.Walk(obj)
    _caches[obj.session_uid] = walk
    budget = CACHE_BUDGET // len(_caches)
    for other in _caches.values():
        other.max_bytes = budget
    return walk


def drive(obj, scene, depsgraph, frame=None):
    """Pose ``obj`` for ``frame`` (default: the scene's current frame and sub-frame)."""
    if fault_hook is not None:
        fault_hook(obj)
    if frame is None:
        frame = scene.frame_current + scene.frame_subframe
    walk = _walk_for(obj)
    snapshot = _snapshot(obj)
    signature, surface = ground.ground_for(obj, depsgraph)
    animated = pose.animated_channels(obj)
    snapshot.sync(obj, animated)
    inputs = walk.inputs_key(obj, scene, depsgraph, snapshot, animated)
    if walk.key != inputs or walk.ground_signature != signature:
        walk.reset()
        walk.key, walk.ground_signature = inputs, signature
    joints, body, state = walk_setup.state_joints_and_body(walk, obj, scene, depsgraph, snapshot, frame, surface)
    normals = state.normals if obj.procedural_legs.align_feet else None
    pose.apply(obj, depsgraph, walk.writer, snapshot, joints, body, walk.setup.body_bone, frame,
               body_frame=walk.setup.body_frame, animated=animated, foot_normals=normals)
    _store_snapshot(obj, snapshot)
    _last[obj.session_uid] = (frame, state)
    return state


def _fail(obj, error):
    uid = obj.session_uid
    if isinstance(error, RigError):
        message = str(error)
    else:
        message = f"Live preview stopped: {type(error).__name__}: {error}"
    first = _status.get(uid) != message
    _status[uid] = message
    if first:
        print(f"procedural_legs: live preview of '{obj.name}' switched off: {message}")
        if not isinstance(error, RigError):
            traceback.print_exception(error)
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
    """Walk every rig of ``scene`` with live preview on; returns how many were posed."""
    posed = 0
    ground.begin_frame()
    try:
        for obj in scene.objects:
            if obj.type != "ARMATURE":
                continue
            settings = getattr(obj, "procedural_legs", None)
            if settings is None or not settings.live_preview:
                continue
            try:
                drive(obj, scene, depsgraph)
                posed += 1
            except Exception as error:  # noqa: BLE001 - reported once, preview off for this rig only
                _fail(obj, error)
    finally:
        ground.end_frame()
    return posed


def live_preview_toggled(obj, context):
    scene = context.scene if context is not None and context.scene is not None else bpy.context.scene
    if obj.procedural_legs.live_preview:
        _status.pop(obj.session_uid, None)
        invalidate(obj)
        if scene is not None and obj.name in scene.objects:
            try:
                drive(obj, scene, bpy.context.evaluated_depsgraph_get())
            except Exception as error:  # noqa: BLE001
                _fail(obj, error)
    else:
        _safe_restore(obj, scene)


@persistent
def on_frame_change(scene, depsgraph=None):
    if depsgraph is None:
        depsgraph = bpy.context.evaluated_depsgraph_get()
    _stats["frames"] += 1
    walk_rigs(scene, depsgraph)


@persistent
def on_file_load(*_args):
    invalidate()
    _snapshots.clear()
    _status.clear()
    ground.clear()


@persistent
def on_undo_redo(*_args):
    # Undo brings back the data of an earlier step, with the pose the preview had written then and the
    # snapshot stored beside it (SNAPSHOT_PROPERTY): that stored snapshot is the one that matches the
    # data now, so the in-memory ones (and what they remember writing) are dropped with every cache.
    invalidate()
    _snapshots.clear()
    ground.clear()


def restore_all():
    """Restore every rig the preview has touched (add-on disabled)."""
    uids = set(_snapshots)
    for obj in list(getattr(bpy.data, "objects", ())):
        try:
            if obj.session_uid in uids or SNAPSHOT_PROPERTY in obj.keys():
                _safe_restore(obj)
        except ReferenceError:
            continue
    _snapshots.clear()


# --------------------------------------------------------------------------------------------------
# Overlay data, panel section, operator
# --------------------------------------------------------------------------------------------------


def latest_overlay_data(obj):
    """What the viewport overlay draws from ``obj``'s latest walked frame, or None (nothing walked yet).

    ``{"footholds": (N, 3) planned footholds (swing targets of legs in the air, feet of planted legs),
    "support": (K, 3) planted feet around their centre, in order}`` (world space; no "trend" yet)."""
    entry = _last.get(obj.session_uid)
    if entry is None:
        return None
    import numpy as np

    _frame, state = entry
    planted = state.progress >= 1.0
    feet = np.asarray(state.feet)[planted]
    support = feet
    if len(feet) >= 3:
        centre = feet.mean(axis=0)
        order = np.argsort(np.arctan2(feet[:, 1] - centre[1], feet[:, 0] - centre[0]))
        support = feet[order]
    footholds = np.where(planted[:, None], state.feet, state.swing_target)
    return {"footholds": np.array(footholds), "support": np.array(support)}


class PROCEDURAL_LEGS_OT_clear_cache(bpy.types.Operator):
    bl_idname = "procedural_legs.clear_cache"
    bl_label = "Clear Walk Cache"
    bl_description = "Forget the cached walk of the active armature (of every rig when none is active)"
    bl_options = {"REGISTER"}

    def execute(self, context):
        obj = context.object
        if obj is not None and obj.type == "ARMATURE":
            invalidate(obj)
            _status.pop(obj.session_uid, None)
        else:
            invalidate()
        ground.clear()
        if context.scene is not None:
            walk_rigs(context.scene, context.evaluated_depsgraph_get())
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


CLASSES = (PROCEDURAL_LEGS_OT_clear_cache,)


def register_extra():
    add_handlers()


def unregister_extra():
    restore_all()
    remove_handlers()


def add_handlers():
    handlers.add("frame_change_post", on_frame_change)
    handlers.add("load_post", on_file_load)
    handlers.add("undo_post", on_undo_redo)
    handlers.add("redo_post", on_undo_redo)


def remove_handlers():
    handlers.remove_all()
    invalidate()
