"""One ordered list of classes, registered in order and unregistered in reverse, plus everything else
register() adds (the Object property, app handlers, the overlay draw handler), each removed again."""

import bpy

from . import ops, overlay, preview, props, ui

CLASSES = props.CLASSES + ops.CLASSES + ui.CLASSES


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    props.register_properties()
    preview.add_handlers()
    overlay.add_draw_handler()


def unregister():
    overlay.remove_draw_handler()
    preview.remove_handlers()
    props.unregister_properties()
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
