"""Viewport overlay: rest positions, reach circles, footholds, trend and support polygon.

Geometry is built by plain functions (tested headless); only the draw callback touches ``gpu``, which
background mode lacks.
"""

import math
from dataclasses import dataclass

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


# name -> (primitive, RGBA); drawn in this order.
STYLE = {
    "support": ("LINES", (1.0, 0.9, 0.2, 0.6)),
    "reach": ("LINES", (1.0, 0.6, 0.1, 0.7)),
    "trend": ("LINES", (0.2, 0.8, 1.0, 0.9)),
    "rest": ("POINTS", (1.0, 0.6, 0.1, 0.9)),
    "footholds": ("POINTS", (0.3, 1.0, 0.4, 0.9)),
}


@dataclass(frozen=True)
class Batch:
    """What one ``gpu`` batch draws: a primitive ('POINTS' or 'LINES': 2 vertices a segment), its world-space
    vertices (float32, (n, 3)) and its colour."""

    primitive: str
    coords: np.ndarray
    color: tuple


def _points(values):
    array = np.asarray(values, dtype=np.float64).reshape(-1, 3)
    return array[np.all(np.isfinite(array), axis=1)]


def polygon_lines(points):
    """Line-list vertices of the closed polygon through ``points`` (in order)."""
    points = _points(points)
    if len(points) < 2:
        return np.zeros((0, 3))
    return np.stack([points, np.roll(points, -1, axis=0)], axis=1).reshape(-1, 3)


def arrow_lines(origin, vector, head=0.2):
    """Line-list vertices of an arrow from ``origin`` along ``vector`` with a two-stroke head."""
    origin, vector = np.asarray(origin, dtype=np.float64), np.asarray(vector, dtype=np.float64)
    length = float(np.linalg.norm(vector))
    if not np.isfinite(length) or length < 1e-9 or not np.all(np.isfinite(origin)):
        return np.zeros((0, 3))
    tip = origin + vector
    direction = vector / length
    side = np.cross(direction, (0.0, 0.0, 1.0))
    if np.linalg.norm(side) < 1e-6:
        side = np.cross(direction, (1.0, 0.0, 0.0))
    side /= np.linalg.norm(side)
    back = tip - direction * length * head
    return np.array([origin, tip, tip, back + side * length * head * 0.5, tip, back - side * length * head * 0.5])


def overlay_data(obj):
    """The live preview's latest footholds / trend / support for ``obj`` (None until it provides them)."""
    from . import preview

    provider = getattr(preview, "latest_overlay_data", None)
    return provider(obj) if callable(provider) else None


def build_batches(obj, data=None):
    """Everything the overlay draws for armature ``obj``, as {name: Batch}, world space.

    Rest positions and reach circles come from the settings (carried by the body's current pose);
    footholds, trend and support polygon from ``data`` (default: ``overlay_data(obj)``; None skips them).
    Each is present only when its ``show_*`` setting is on and it has something to draw."""
    settings = obj.procedural_legs
    if data is None:
        data = overlay_data(obj)
    from . import detect, rig

    matrix = np.array(obj.matrix_world, dtype=np.float64) @ rig.body_offset_matrix(obj)

    def to_world(points):
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return points @ matrix[:3, :3].T + matrix[:3, 3]

    coords = {}
    rests = [(np.array(leg.rest_position, dtype=np.float64), leg.reach) for leg in settings.legs if leg.enabled]
    rests = [(p, r) for p, r in rests if np.all(np.isfinite(p)) and np.isfinite(r)]
    if settings.show_rest and rests:
        coords["rest"] = to_world([p for p, _ in rests])
    if settings.show_reach and rests:
        # world units (as the walk reads them) across the body's up (its upright frame's: an FBX import's Y-up
        # armature is no exception), carried by the body as the rest points are
        across = detect.rig_upright(obj) / rig.world_scale(obj)
        coords["reach"] = to_world(np.concatenate([p + circle_lines(np.zeros(3), r) @ across for p, r in rests]))
    if data:
        if settings.show_footholds and data.get("footholds") is not None:
            coords["footholds"] = _points(data["footholds"])
        if settings.show_trend and data.get("trend") is not None:
            origin, vector = data["trend"]
            coords["trend"] = arrow_lines(origin, vector)
        if settings.show_support and data.get("support") is not None:
            coords["support"] = polygon_lines(data["support"])
    batches = {}
    for name, (primitive, color) in STYLE.items():
        if name in coords and len(coords[name]):
            batches[name] = Batch(primitive, np.ascontiguousarray(coords[name], dtype=np.float32), color)
    return batches


_failed = set()


def _draw():
    obj = bpy.context.object
    if bpy.app.background or obj is None or obj.type != "ARMATURE" or not obj.procedural_legs.legs:
        return
    try:
        batches = build_batches(obj)
        if not batches:
            return
        import gpu
        from gpu_extras.batch import batch_for_shader

        shader = gpu.shader.from_builtin("UNIFORM_COLOR")
        gpu.state.blend_set("ALPHA")
        gpu.state.point_size_set(7.0)
        for batch in batches.values():
            shader.uniform_float("color", batch.color)
            batch_for_shader(shader, batch.primitive, {"pos": batch.coords}).draw(shader)
        gpu.state.blend_set("NONE")
    except Exception as error:  # a failing draw callback would fail (and print) on every redraw
        key = type(error).__name__ + str(error)
        if key not in _failed:
            _failed.add(key)
            print(f"procedural_legs overlay: {key}")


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
