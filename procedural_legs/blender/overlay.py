"""Viewport overlay: rest positions, reach circles, footholds, trend and support polygon.

Geometry is built by plain functions (tested headless); only the draw callback touches ``gpu``, which
background mode lacks.
"""

import math

import bpy
import numpy as np

# Kept in driver_namespace, which survives module reloads, so a reload never leaves a second handler.
_HANDLE_KEY = "procedural_legs_overlay_handle"
CIRCLE_SEGMENTS = 32


def circle_lines(center, radius, segments=CIRCLE_SEGMENTS):
    """Line-list vertices (2 per segment) of a horizontal circle."""
    angles = np.linspace(0.0, math.tau, segments + 1)
    ring = np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], axis=1) * radius + center
    return np.repeat(ring, 2, axis=0)[1:-1]


def rest_geometry(obj):
    """World-space points and line-list vertices for the rest positions and reach circles of ``obj``."""
    settings = obj.procedural_legs
    matrix = np.array(obj.matrix_world, dtype=np.float64)
    points, lines = [], []
    for leg in settings.legs:
        if not leg.enabled:
            continue
        rest = matrix[:3, :3] @ np.array(leg.rest_position) + matrix[:3, 3]
        if settings.show_rest:
            points.append(rest)
        if settings.show_reach:
            lines.append(circle_lines(rest, leg.reach))
    return {
        "points": np.array(points, dtype=np.float32).reshape(-1, 3),
        "lines": (np.concatenate(lines) if lines else np.zeros((0, 3))).astype(np.float32),
    }


def _draw():
    obj = bpy.context.object
    if obj is None or obj.type != "ARMATURE" or not obj.procedural_legs.legs:
        return
    import gpu
    from gpu_extras.batch import batch_for_shader

    geometry = rest_geometry(obj)
    shader = gpu.shader.from_builtin("UNIFORM_COLOR")
    gpu.state.blend_set("ALPHA")
    shader.uniform_float("color", (1.0, 0.6, 0.1, 0.9))
    if len(geometry["lines"]):
        batch_for_shader(shader, "LINES", {"pos": geometry["lines"]}).draw(shader)
    if len(geometry["points"]):
        gpu.state.point_size_set(6.0)
        batch_for_shader(shader, "POINTS", {"pos": geometry["points"]}).draw(shader)
    gpu.state.blend_set("NONE")


def register_extra():
    add_draw_handler()


def unregister_extra():
    remove_draw_handler()


def add_draw_handler():
    remove_draw_handler()
    if bpy.app.background:
        return  # no gpu and no viewport to draw in
    handle = bpy.types.SpaceView3D.draw_handler_add(_draw, (), "WINDOW", "POST_VIEW")
    bpy.app.driver_namespace[_HANDLE_KEY] = handle


def remove_draw_handler():
    handle = bpy.app.driver_namespace.pop(_HANDLE_KEY, None)
    if handle is not None:
        bpy.types.SpaceView3D.draw_handler_remove(handle, "WINDOW")


def draw_handler_registered():
    return _HANDLE_KEY in bpy.app.driver_namespace
