"""Live preview: one frame-change handler walks every armature whose ``live_preview`` is on.

Cached walker states are kept per rig in Python memory, keyed by the object's ``session_uid`` (never
by bpy references, which undo invalidates), and dropped on undo, redo and file load.
"""

from bpy.app.handlers import persistent

from . import handlers

# session_uid -> per-rig cache; filled by the walk driver.
_caches = {}


def invalidate(obj=None):
    """Forget cached walks for ``obj`` (every rig when None)."""
    if obj is None:
        _caches.clear()
    else:
        _caches.pop(obj.session_uid, None)


def cached_rigs():
    return set(_caches)


def live_preview_toggled(obj, context):
    invalidate(obj)


@persistent
def on_frame_change(scene, depsgraph=None):
    # The walk driver is wired in by the live preview feature; the handler exists from registration on
    # so that enable/disable/reload behaviour is fixed and tested from the start.
    pass


@persistent
def on_file_load(*_args):
    invalidate()


@persistent
def on_undo_redo(*_args):
    invalidate()


def register_extra():
    add_handlers()


def unregister_extra():
    remove_handlers()


def add_handlers():
    handlers.add("frame_change_post", on_frame_change)
    handlers.add("load_post", on_file_load)
    handlers.add("undo_post", on_undo_redo)
    handlers.add("redo_post", on_undo_redo)


def remove_handlers():
    handlers.remove_all()
    invalidate()
