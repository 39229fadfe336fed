"""Puppet mode: with the timeline stopped, the legs of a rig with Live Preview and Puppet on step in real time
while the user moves its body (G, R, dragging a control), to block out a walk by hand.

Wall-clock time, not frames: the walk steps by the seconds between two updates (``update(dt)``), so what it
shows depends on how fast the body was moved and is not deterministic. It never changes what playback,
scrubbing or a bake produce: it keeps its own walker state per rig (nothing goes into the preview's cached
walks), writes only the leg bones (the body stays exactly where the user puts it: the walk's body height and
tilt are left out while puppeteering), and a frame change hands the rig back to the preview's walk (the next
update starts again from the pose the preview shows).

- ``on_depsgraph_update_puppet`` (``depsgraph_update_post``) only wakes the timer; the timer (``tick``, every
  ``INTERVAL`` seconds while a rig is awake) calls ``update`` with the wall-clock time since its last call
  (at most ``MAX_DT``). A rig whose body has not moved and whose feet have all been down for ``QUIET_SECONDS``
  sleeps (nothing stepped or written) until its body moves again; so does a rig just (re)started at a frame.
  Background sessions run no timers: call ``update(dt)``, as the timer does.
- The pose is the preview's: ``pose.apply`` through the preview's ``Snapshot`` (``snapshots``), so switching
  Puppet off (or Live Preview, or disabling the add-on) puts back what the user had as the preview does;
  switching Puppet off poses the walk of the current frame again (``preview.show_walk``).
- It stops itself on file load (every rig's Puppet off), drops its states on undo/redo (the next update starts
  from the rig as it is then), and ``unregister`` removes its timer and handlers. A failure in the update is
  printed once and switches Puppet off for that rig only; nothing raises out of a handler or the timer.
"""

import dataclasses
import time

import bpy
import numpy as np
from bpy.app.handlers import persistent

from ..core import transforms, walker
from . import handlers, pose, preview, props, user_channels
from .rig import RigError
from .snapshots import Snapshot, snapshot_for_writing, store_snapshot

INTERVAL = 1.0 / 60.0  # seconds between two updates of the timer while a rig is awake
MAX_DT = 0.1  # the longest step one update takes (a pause of the event loop is not a leap of the walk)
QUIET_SECONDS = 1.0  # a rig sleeps once its body has not moved and its feet were down this long
_SHOWN = 1e-5  # the body read from its channels (float32) is the walk's shown body within this

_puppets = {}  # session_uid -> _Puppet
_status = {}  # session_uid -> message of the failure that switched puppet mode off
_clock = {"last": None}  # wall-clock time of the timer's last update
_stats = {"updates": 0, "steps": 0}


@dataclasses.dataclass
class _Puppet:
    """One rig's puppet walk: the walk (setup and writer) it started from, the puppet's config (the walk's,
    without body height and tilt), the frame it runs at, its walker state and the body it last stepped to."""

    walk: object
    config: walker.WalkerConfig
    frame: float
    state: walker.WalkerState
    body: object  # (4,4) core body matrix
    quiet: float = 0.0  # seconds without body motion, with every foot down


def status(obj):
    """Why puppet mode switched itself off for ``obj`` (None when it did not)."""
    return _status.get(obj.session_uid)


def active(obj):
    """Whether ``obj`` is puppeteered: an armature with Live Preview and Puppet on."""
    settings = getattr(obj, "procedural_legs", None) if obj.type == "ARMATURE" else None
    return settings is not None and settings.live_preview and settings.puppet


def awake():
    """session_uids of the rigs the timer still steps (the others sleep until their body moves)."""
    return {uid for uid, p in _puppets.items() if p.quiet < QUIET_SECONDS}


def _puppet_config(config):
    return dataclasses.replace(config, height_weight=0.0, tilt_weight=0.0, spine=None)


def _current_body(obj, body_bone, evaluated, frame):
    """The body owner's ``pose.UserBody`` from its channels as they are now (moved by the user, not yet
    taken into the preview's snapshot), parents as evaluated."""
    current = Snapshot()
    current.record(obj, None)
    if body_bone is not None:
        current.record(obj, body_bone)
    return pose.user_body(obj, evaluated, current, body_bone, frame, {})


def update(dt, scene=None, depsgraph=None):
    """One update of every puppeteered rig of ``scene`` (default: the context's), ``dt`` seconds after the last:
    each awake rig steps its walk to its body as it is now and its legs are written. Returns how many rigs were
    posed. Never raises (a failing rig reports once and its Puppet goes off)."""
    scene = scene or bpy.context.scene
    if scene is None:
        return 0
    _stats["updates"] += 1
    rigs = [obj for obj in scene.objects if obj.type == "ARMATURE" and active(obj)]
    uids = {obj.session_uid for obj in rigs}
    for uid in [uid for uid in _puppets if uid not in uids]:
        del _puppets[uid]  # Puppet or Live Preview went off (the preview restored the rig)
    if not rigs:
        return 0
    try:
        depsgraph = depsgraph or bpy.context.evaluated_depsgraph_get()
    except Exception as error:  # noqa: BLE001 - no depsgraph to read: nothing is stepped
        print(f"procedural_legs: puppet mode cannot read the scene: {error}")
        return 0
    posed = 0
    for obj in rigs:
        try:
            posed += _update_rig(obj, scene, depsgraph, float(dt))
        except Exception as error:  # noqa: BLE001 - reported once, Puppet off for this rig only
            _fail(obj, error)
    return posed


def _update_rig(obj, scene, depsgraph, dt):
    frame = scene.frame_current + scene.frame_subframe
    walk = preview.walk_for(obj)
    entry = _puppets.get(obj.session_uid)
    evaluated = obj.evaluated_get(depsgraph)
    body_bone = walk.setup.body_bone
    user = _current_body(obj, body_bone, evaluated, frame)
    m = walk.core_body(user.world)
    if not np.isfinite(m).all():
        raise RigError(f"The body of '{obj.name}' is not finite (NaN or infinite): nothing was written")
    _signature, surface = preview.environment_surface(obj, depsgraph, None)
    surface.body_origin = m[:3, 3]
    if entry is None or entry.walk is not walk or entry.frame != frame:
        # (Re)start, asleep until the body moves, from the pose the preview shows at this frame (nothing written:
        # a leg it shows in the air stays there), else standing under the body as it is.
        config = _puppet_config(walk.setup.config)
        shown = preview.shown(obj)
        if shown is not None and shown[0] == frame and shown[1].joints is not None:
            entry = _puppets[obj.session_uid] = _Puppet(walk, config, frame, shown[1], m, QUIET_SECONDS)
            if np.abs(m - shown[1].body_matrix).max() <= _SHOWN:
                return 0
            entry.body = shown[1].body_matrix  # moved since it was shown: that move is stepped now
        else:
            state = walker.init_state(config, m, surface)
            entry = _puppets[obj.session_uid] = _Puppet(walk, config, frame, state, m, QUIET_SECONDS)
            _write(obj, depsgraph, entry, user, frame)
            return 1
    moved = not _same(m, entry.body)
    if not moved and entry.quiet >= QUIET_SECONDS:
        return 0  # asleep
    dt = min(max(dt, 0.0), MAX_DT)
    if dt <= 0.0:
        return 0
    velocity, angular = transforms.body_velocity(entry.body, m, dt)
    state = walker.step(entry.config, entry.state, walker.BodyInput(m, velocity, angular), dt, surface, solve=True)
    _stats["steps"] += 1
    busy = moved or bool((state.progress < 1.0).any()) or bool((state.steps != entry.state.steps).any())
    entry.quiet = 0.0 if busy else entry.quiet + dt
    entry.state, entry.body = state, m
    _write(obj, depsgraph, entry, user, frame)
    return 1


def _same(a, b):
    return bool((a == b).all())


def _write(obj, depsgraph, entry, user, frame):
    """Write the legs of ``entry``'s state (the body is left as the user has it) through the preview's snapshot."""
    walk, state = entry.walk, entry.state
    snapshot = snapshot_for_writing(obj)
    animated = user_channels.animated_channels(obj)
    snapshot.sync(obj, animated)  # the body the user moved is their body from now on (as the preview takes it)
    pose.apply(obj, depsgraph, walk.writer, snapshot, state.joints, None, walk.setup.body_bone, frame,
               body_frame=walk.body_frame_matrix, animated=animated, user=user,
               foot_rotations=walker.foot_rotations(entry.config, state), controls=walk.controls)
    store_snapshot(obj, snapshot)
    preview.show(obj, frame, state)


def _fail(obj, error):
    preview.report_failure(_status, obj, error, "puppet mode", prefix="Puppet mode stopped: ")
    _puppets.pop(obj.session_uid, None)
    try:
        if obj.procedural_legs.puppet:
            obj.procedural_legs.puppet = False  # its update callback poses the walk of the frame again
    except Exception as second:  # noqa: BLE001 - a handler never raises
        print(f"procedural_legs: could not switch puppet mode off on '{obj.name}': {second}")


def puppet_toggled(obj, context):
    """Puppet switched on (wakes the timer) or off (the walk of the current frame is posed again)."""
    _puppets.pop(obj.session_uid, None)
    if obj.procedural_legs.puppet:
        _status.pop(obj.session_uid, None)
        _wake()
        return
    if obj.procedural_legs.live_preview:
        scene = context.scene if context is not None and context.scene is not None else bpy.context.scene
        snapshot = snapshot_for_writing(obj)
        snapshot.sync(obj, user_channels.animated_channels(obj))  # keep where the user moved the body
        store_snapshot(obj, snapshot)
        preview.show_walk(obj, scene)


# --------------------------------------------------------------------------------------------------
# Timer and handlers
# --------------------------------------------------------------------------------------------------


def _playing():
    wm = getattr(bpy.context, "window_manager", None)
    if wm is None:
        return False
    return any(w.screen is not None and (w.screen.is_animation_playing or w.screen.is_scrubbing)
               for w in wm.windows)


def tick():
    """The timer: ``update`` with the wall-clock seconds since its last call; idle while the timeline plays.
    Returns the next interval, or None (the timer ends) when no rig is awake."""
    try:
        now = time.perf_counter()
        last, _clock["last"] = _clock["last"], now
        dt = INTERVAL if last is None else now - last
        if _playing():
            return INTERVAL
        update(dt)
        if awake() or any(active(o) and o.session_uid not in _puppets for o in bpy.context.scene.objects):
            return INTERVAL
    except Exception as error:  # noqa: BLE001 - a timer never raises
        print(f"procedural_legs: puppet timer stopped: {error}")
    _clock["last"] = None
    return None


def _wake():
    if not bpy.app.timers.is_registered(tick):
        _clock["last"] = None
        bpy.app.timers.register(tick, first_interval=0.0)


def timer_running():
    return bpy.app.timers.is_registered(tick)


@persistent
def on_depsgraph_update_puppet(scene, depsgraph=None):
    """Something changed (the user moving a body among it): wake the timer when a rig is puppeteered."""
    try:
        if not bpy.app.timers.is_registered(tick) and any(active(o) for o in scene.objects):
            _wake()
    except Exception as error:  # noqa: BLE001 - a handler never raises
        print(f"procedural_legs: puppet mode: {error}")


@persistent
def on_load_puppet(*_args):
    """A file was loaded: puppet mode stops on every rig (the walk of the frame posed again where the preview
    is on)."""
    stop()
    for obj in list(bpy.data.objects):
        try:
            if obj.type == "ARMATURE" and obj.procedural_legs.puppet:
                obj.procedural_legs.puppet = False
        except Exception as error:  # noqa: BLE001 - a handler never raises
            print(f"procedural_legs: could not switch puppet mode off on '{obj.name}': {error}")


@persistent
def on_undo_redo_puppet(*_args):
    # The data of another step, and the preview's walks dropped with it: start again from the rig as it is.
    _puppets.clear()


def stop():
    """Forget every puppet walk and end the timer."""
    _puppets.clear()
    _status.clear()
    if bpy.app.timers.is_registered(tick):
        bpy.app.timers.unregister(tick)
    _clock["last"] = None


def draw_toggle(layout, context):
    """The Puppet toggle (and why it went off) for the Preview panel."""
    obj = context.object
    if obj is None or obj.type != "ARMATURE":
        return
    row = layout.row()
    row.enabled = obj.procedural_legs.live_preview
    row.prop(obj.procedural_legs, "puppet", toggle=True, icon="ARMATURE_DATA")
    message = status(obj)
    if message:
        box = layout.box()
        box.alert = True
        box.label(text=message, icon="ERROR")


props.listen(puppet_toggled=puppet_toggled)


def register_extra():
    handlers.add_each((("depsgraph_update_post", on_depsgraph_update_puppet), ("load_post", on_load_puppet),
                       ("undo_post", on_undo_redo_puppet), ("redo_post", on_undo_redo_puppet)))


def unregister_extra():
    for function in (on_depsgraph_update_puppet, on_load_puppet, on_undo_redo_puppet):
        handlers.remove(function)
    stop()
