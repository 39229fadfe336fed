"""register()/unregister() from the source tree: everything added is removed, nothing is doubled."""

import importlib

import bpy

import procedural_legs
from procedural_legs.blender import handlers, overlay, preview, registration

OUR_HANDLER_KINDS = {"frame_change_post": 1, "load_post": 2, "undo_post": 2, "redo_post": 2, "depsgraph_update_post": 1}


def test_registered_once_with_every_handler():
    assert handlers.count() == OUR_HANDLER_KINDS
    assert hasattr(bpy.types.Object, "procedural_legs")
    for cls in registration.CLASSES:
        assert cls.is_registered, cls.__name__


def test_unregister_removes_everything_and_register_restores_it():
    for _ in range(2):
        procedural_legs.unregister()
        assert handlers.count() == {}
        assert not hasattr(bpy.types.Object, "procedural_legs")
        assert not any(cls.is_registered for cls in registration.CLASSES)
        assert not overlay.draw_handler_registered()
        procedural_legs.register()
        assert handlers.count() == OUR_HANDLER_KINDS
        assert all(cls.is_registered for cls in registration.CLASSES)


def test_reloaded_module_replaces_its_old_handlers():
    old = preview.on_frame_change
    reloaded = importlib.reload(preview)
    try:
        reloaded.add_handlers()
        ours = [f for f in bpy.app.handlers.frame_change_post if getattr(f, handlers.TAG, False)]
        assert len(ours) == 1 and ours[0] is not old
        assert handlers.count() == OUR_HANDLER_KINDS
    finally:
        # Put the session back on one consistent copy of every module.
        procedural_legs.unregister()
        importlib.reload(preview)
        importlib.reload(registration)
        procedural_legs.register()
    assert handlers.count() == OUR_HANDLER_KINDS


def test_adding_handlers_twice_keeps_one_copy():
    preview.add_handlers()
    preview.add_handlers()
    assert handlers.count() == OUR_HANDLER_KINDS


def test_handlers_survive_file_load():
    bpy.ops.wm.read_homefile(use_empty=True)
    assert handlers.count() == OUR_HANDLER_KINDS
