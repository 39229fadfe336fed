"""The sparse key mode of the bake: every channel fitted by ``core.keyfit`` (Bezier keys at a step's lift,
apex and landing, two keys per hold) and written into its F-curves with the fitted handles (FREE, or
ALIGNED where a component's two handles are collinear).

A channel's tolerance comes from the foot tolerance the user sets: how far a value error can move a foot
(``channel_tolerances``); the bake then measures the feet of the installed action on every frame and
keys the failing frames on the channels that move a failing foot (``refit``)."""

import numpy as np

from ..core import keyfit
from . import action_api

# Each channel's first tolerance as a share of the foot tolerance (the feet are then measured and the failing
# frames keyed). Measured on bench_bake's terrain walk (one hexapod, 1000 frames, 1 mm), keys per F-curve per
# step (passes): 0.5 -> 4.93 (2), 0.6 -> 4.87 (2), 0.7 -> 4.97 (3), 1.0 -> 6.54 (3).
SHARE = 0.6


def channel_tolerances(channels, foot_tolerance, span, scale, levers=None):
    """{data_path: norm tolerance} for ``channels`` (bake Channels): a rotation turns a foot up to its
    bone's lever away (``levers``: {bone: metres}, a leg bone's chain length from it to its foot; else
    ``span``, the whole rig's reach) (quaternion: a norm error d turns it by at most 2 asin(d); Euler and
    axis-angle: by at most sqrt(3) d and 2 d), a location or scale moves it by the error times the object's
    ``scale``; other properties (custom ones the user animates) keep 1e-6."""
    out = {}
    for channel in channels:
        prop = channel.prop
        lever = (levers or {}).get(channel.bone, span)
        if prop == "rotation_quaternion":
            tol = keyfit.rotation_tolerance(foot_tolerance / lever)
        elif prop == "rotation_euler":
            tol = keyfit.rotation_tolerance(foot_tolerance / lever, "XYZ")
        elif prop == "rotation_axis_angle":
            tol = 0.5 * foot_tolerance / lever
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
    """After a measuring pass: the channels with frames in ``failing`` ({data_path: frame indices}) fitted
    again with their keys and those frames as keys (so only the segments holding a failing frame change).
    Returns the refitted channels' curves."""
    redo = {c: v for c, v in values.items() if len(failing.get(c.data_path, ()))}
    if not redo:
        return {}
    frames = np.asarray(frames, dtype=np.float64)
    breaks = {c.data_path: np.union1d(np.searchsorted(frames, curves[c.data_path].frames), failing[c.data_path])
              for c in redo}
    return fit(frames, redo, tolerances, breaks)


def worst_failing(errors, bound):
    """(N, 2) rows (frame index, leg) of the worst frame of each run of frames where a foot's error (``errors``
    (F, L)) exceeds ``bound``: what ``refit`` keys. A key on every failing frame would key a whole run, where one
    key at its worst frame brings its neighbours back within the bound too (measured again afterwards)."""
    rows = [(frame, leg) for leg in range(errors.shape[1]) for frame in keyfit.worst_of_runs(errors[:, leg], bound)]
    return np.array(rows, dtype=np.int64).reshape(-1, 2)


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
    types = np.where(curve.aligned[:, index], action_api.handle_type("ALIGNED"),
                     action_api.handle_type("FREE")).astype(np.int32)
    points.foreach_set("handle_left_type", types)
    points.foreach_set("handle_right_type", types)
