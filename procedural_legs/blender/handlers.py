"""Adding and removing our app handlers so that exactly one copy of each is ever registered.

A module reload makes new function objects, so ``if f not in list`` would let old copies stay and the
walk would step twice: every handler we add carries a tag, and removal goes by that tag.
"""

import bpy

TAG = "_procedural_legs_handler"


def tagged(function):
    setattr(function, TAG, True)
    return function


def _ours(function):
    return getattr(function, TAG, False)


def _remove_copies(handlers, function):
    for existing in [f for f in handlers if _ours(f) and f.__name__ == function.__name__]:
        handlers.remove(existing)


def add(kind, function):
    """Register ``function`` in ``bpy.app.handlers.<kind>``, replacing any earlier copy of it."""
    handlers = getattr(bpy.app.handlers, kind)
    _remove_copies(handlers, function)
    handlers.append(tagged(function))


def add_each(pairs):
    """``add`` each (kind, function) of ``pairs``."""
    for kind, function in pairs:
        add(kind, function)


def remove(function):
    """Remove every copy of ``function`` (ours, by name) from every kind of handler."""
    for kind in dir(bpy.app.handlers):
        handlers = getattr(bpy.app.handlers, kind)
        if isinstance(handlers, list):
            _remove_copies(handlers, function)


def remove_all():
    """Remove every handler we ever added, from any loaded copy of the add-on."""
    for kind in dir(bpy.app.handlers):
        handlers = getattr(bpy.app.handlers, kind)
        if isinstance(handlers, list):
            for existing in [f for f in handlers if _ours(f)]:
                handlers.remove(existing)


def count():
    """How many of our handlers are registered, by kind (for tests and diagnostics)."""
    result = {}
    for kind in dir(bpy.app.handlers):
        handlers = getattr(bpy.app.handlers, kind)
        if isinstance(handlers, list):
            ours = sum(1 for f in handlers if _ours(f))
            if ours:
                result[kind] = ours
    return result
