"""One ordered list of classes, registered in order and unregistered in reverse, plus everything else
register() adds (the Object property, app handlers, the overlay draw handler), each removed again.

Each module in MODULES may define ``CLASSES`` (registered in module order), ``register_extra()`` (run
after all classes, in module order) and ``unregister_extra()`` (run first, in reverse order).
"""

import bpy

from . import bake_ops, ops, overlay, presets, preview, props, puppet, ui

MODULES = (props, ops, presets, ui, overlay, preview, puppet, bake_ops)
CLASSES = tuple(cls for module in MODULES for cls in getattr(module, "CLASSES", ()))


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    for module in MODULES:
        if hasattr(module, "register_extra"):
            module.register_extra()


def unregister():
    for module in reversed(MODULES):
        if hasattr(module, "unregister_extra"):
            module.unregister_extra()
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
