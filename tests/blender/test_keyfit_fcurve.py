"""keyfit's Bezier evaluation is Blender's: keys and handles written into F-curves (free handles, x and y
set) evaluate in Blender as keyfit.evaluate says, to 1e-6, on keys, between them and outside them."""

import bpy
import numpy as np

from procedural_legs.blender import action_api, bake_sparse
from procedural_legs.core import keyfit


def write(curve, obj, data_path="location"):
    """One F-curve per component of ``curve`` on a new action of ``obj`` (the sparse bake's writer)."""
    target = action_api.new_action("Fit", id_name=obj.name)
    curves = []
    for index in range(curve.values.shape[1]):
        fcurve = action_api.new_fcurve(target, data_path, index)
        bake_sparse.write_curve(fcurve, curve, index)
        curves.append(fcurve)
    action_api.assign(obj, target)
    return curves


def empty():
    obj = bpy.data.objects.new("Thing", None)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def stored(curve):
    """The curve as float32 F-curve points hold it (what Blender evaluates)."""
    def r(a):
        return np.asarray(a, dtype=np.float32).astype(np.float64)
    return keyfit.KeyCurve(r(curve.frames), r(curve.values), r(curve.left_x), r(curve.left), r(curve.right_x),
                           r(curve.right), curve.aligned)


def blender_values(fcurves, at):
    return np.array([[fc.evaluate(float(f)) for fc in fcurves] for f in at])


def test_random_free_handles_evaluate_as_blender_does():
    rng = np.random.default_rng(3)
    count = 9
    frames = np.cumsum(rng.uniform(1.0, 9.0, size=count)) + 1.0
    values = rng.uniform(-2.0, 2.0, size=(count, 3))
    gaps = np.diff(frames)
    # handle x lengths from 5% to 50% of their segment (not overlapping: x stays monotone), and one handle
    # longer than its segment (Blender shortens it to the segment) opposite a short one
    right_x = frames.copy()
    left_x = frames.copy()
    right_x[:-1] += gaps * rng.uniform(0.05, 0.5, size=count - 1)
    left_x[1:] -= gaps * rng.uniform(0.05, 0.5, size=count - 1)
    right_x[3] = frames[3] + 1.6 * gaps[3]
    left_x[4] = frames[4] - 0.2 * gaps[3]
    left_x[0], right_x[-1] = frames[0] - 1.0, frames[-1] + 1.0
    curve = stored(keyfit.KeyCurve(frames, values, left_x, values + rng.uniform(-1, 1, size=(count, 3)),
                                   right_x, values + rng.uniform(-1, 1, size=(count, 3)),
                                   np.zeros((count, 3), dtype=bool)))
    fcurves = write(curve, empty())
    at = np.concatenate([np.linspace(frames[0] - 3.0, frames[-1] + 3.0, 701), curve.frames])
    np.testing.assert_allclose(blender_values(fcurves, at), keyfit.evaluate(curve, at), rtol=0, atol=1e-6)


def test_a_fitted_channel_plays_back_within_its_tolerance_in_blender():
    frames = np.arange(1.0, 241.0)
    t = frames / 24.0
    values = np.stack([0.3 * np.sin(2.1 * t), np.clip(np.sin(1.3 * t), 0.0, None) * 0.2, 0.1 * t], axis=1)
    curve = keyfit.fit(frames, values, 1e-3)
    assert curve.keys < 40
    fcurves = write(curve, empty())
    played = blender_values(fcurves, frames)
    assert np.linalg.norm(played - values, axis=1).max() <= 1e-3
    np.testing.assert_allclose(played, keyfit.evaluate(curve, frames), rtol=0, atol=1e-6)
    # the scene plays the same values (frame_set through the animation system)
    obj = bpy.data.objects["Thing"]
    for frame in (1, 37, 120, 240):
        bpy.context.scene.frame_set(frame)
        np.testing.assert_allclose(tuple(obj.location), values[frame - 1], atol=1e-3)
