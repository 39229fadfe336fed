# The extension format needs an __init__.py at the root of the extension; the add-on itself is the
# procedural_legs package beside it, which also runs outside Blender (python -m procedural_legs).
from .procedural_legs import register, unregister

__all__ = ["register", "unregister"]
