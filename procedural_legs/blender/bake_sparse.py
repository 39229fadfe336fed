"""The sparse key mode of the bake: every channel fitted by ``core.keyfit`` (Bezier keys at a step's lift,
apex and landing, two keys per hold) and written into its F-curves with the fitted handles (FREE, or
ALIGNED where a component's two handles are collinear).

A channel's tolerance comes from the foot tolerance the user sets: how far a value error can move a foot
(``channel_tolerances``); the bake then measures the feet of the installed action on every frame and
refits the channels that move a failing foot with half their tolerance and the failing frames as keys
(``refit``)."""

import bpy
import numpy as np

from ..core import keyfit
from . import action_api

# Each channel's first tolerance as a share of the foot tolerance (the feet are then measured and the failing
# channels refitted). Measured on the test hexapod walking 240 frames at 1 mm: 0.5 -> 3499 keys (max 0.37 mm),
# 0.8 -> 3275, 1.0 -> 3159 (0.73 mm, one pass), 1.5 -> 3243 (two passes).
SHARE = 1.0


def channel_tolerances(channels, foot_tolerance, span, scale):
    """{data_path: norm tolerance} for ``channels`` (bake Channels): a rotation turns a foot ``span`` metres
    away (quaternion: a norm error d turns it by at most 2 asin(d); Euler and axis-angle: by at most sqrt(3) d
    and 2 d), a location or scale moves it by the error times the object's ``scale``; other properties
    (custom ones the user animates) keep 1e-6."""
    out = {}
    for channel in channels:
        prop = channel.prop
        if prop == "rotation_quaternion":
            tol = keyfit.rotation_tolerance(foot_tolerance / span)
        elif prop == "rotation_euler":
            tol = keyfit.rotation_tolerance(foot_tolerance / span, "XYZ")
        elif prop == "rotation_axis_angle":
            tol = 0.5 * foot_tolerance / span
        elif prop in {"location", "scale"}:
            tol = foot_tolerance / scale
        else:
            tol = 1e-6
        out[channel.data_path] = tol
    return out


def fit(frames, values, tolerances, breaks=None):
    """{data_path: KeyCurve} for ``values`` ({Channel: (F, size)}), one batched fit over every channel."""
    channels = list(values)
    curves = keyfit.fit_many(frames, [values[c] for c in channels], [tolerances[c.data_path] for c in channels],
                             breaks=None if breaks is None else [breaks.get(c.data_path, ()) for c in channels])
    return {c.data_path: curve for c, curve in zip(channels, curves, strict=True)}


def refit(frames, values, tolerances, curves, failing):
    """After a measuring pass: the channels with frames in ``failing`` ({data_path: frame indices})
    fitted again with half their tolerance and those frames (and the keys they had) as keys. Returns the
    new tolerances and curves (the others unchanged)."""
    tolerances, curves = dict(tolerances), dict(curves)
    redo = {c: v for c, v in values.items() if len(failing.get(c.data_path, ()))}
    if not redo:
        return tolerances, curves
    frames = np.asarray(frames, dtype=np.float64)
    breaks = {}
    for channel in redo:
        path = channel.data_path
        tolerances[path] *= 0.5
        kept = np.searchsorted(frames, curves[path].frames)
        breaks[path] = np.union1d(kept, failing[path])
    curves.update(fit(frames, redo, tolerances, breaks))
    return tolerances, curves


def key_count(curves):
    """Keys over all F-curves (each component of a channel is one F-curve)."""
    return sum(c.keys * c.values.shape[1] for c in curves.values())


def _enum_value(name):
    return bpy.types.Keyframe.bl_rna.properties["handle_left_type"].enum_items[name].value


def write_curve(fcurve, curve, index):
    """Fill an empty F-curve with component ``index`` of ``curve`` (a keyfit.KeyCurve): Bezier keys, both
    handles set (x and y) as fitted; no handle recalculation, which would move them."""
    count = curve.keys
    points = fcurve.keyframe_points
    points.add(count)
    for prop, xs, ys in (("co", curve.frames, curve.values), ("handle_left", curve.left_x, curve.left),
                         ("handle_right", curve.right_x, curve.right)):
        pairs = np.empty(2 * count, dtype=np.float32)
        pairs[0::2], pairs[1::2] = xs, ys[:, index]
        points.foreach_set(prop, pairs)
    points.foreach_set("interpolation", np.full(count, action_api.INTERPOLATION["BEZIER"], dtype=np.int32))
    types = np.where(curve.aligned[:, index], _enum_value("ALIGNED"), _enum_value("FREE")).astype(np.int32)
    points.foreach_set("handle_left_type", types)
    points.foreach_set("handle_right_type", types)
