"""Everything that touches bpy: settings, operators, panels, overlay, live preview, bake.

Kept thin: the walk itself lives in ``procedural_legs.core``.
"""
