"""procedural_legs: procedural walking for multi-legged Blender armatures.

Importing this package needs only numpy: the Blender side (``procedural_legs.blender``) is imported
inside ``register()``, so ``procedural_legs.core`` can be used, tested and benchmarked without bpy.
"""

__version__ = "0.1.0"


def register():
    from .blender import registration

    registration.register()


def unregister():
    from .blender import registration

    registration.unregister()
