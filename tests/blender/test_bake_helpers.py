"""Helpers for the bake, export and CLI tests: rigs with legs, ground, and a body that moves.

The bake is tested against the real live preview (``blender/preview.py``): "what the preview shows" is
recorded with ``record_feet(..., preview=True)`` and compared with the baked action played back.
"""

import bpy
import numpy as np

from procedural_legs.blender import bake_keys, creatures, ops


def make_rig(kind="HEXAPOD", name=None, *, rotation_mode="QUATERNION", walk="PREVIEW", frames=(1, 60), speed=0.6,
             ground=True, **options):
    """A creature with every leg added, standing on a ground plane, active. ``walk``:

    * ``"PREVIEW"``: the body walks at ``speed`` m/s through the preview walk, and the user's own action
      animates a custom property (so there is an action to keep alive and restore);
    * ``"ACTION"``: the user's action moves the object forward at ``speed`` m/s (linear keys);
    * ``None``: the rig stands, no action."""
    obj, legs = creatures.build_creature(kind, name, rotation_mode=rotation_mode, **options)
    for leg in legs:
        ops.add_leg(obj, leg.bones[-1], len(leg.bones))
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = frames
    if ground and "Ground" not in bpy.data.objects:
        mesh = bpy.data.meshes.new("Ground")
        mesh.from_pydata([(-50, -50, 0), (50, -50, 0), (50, 50, 0), (-50, 50, 0)], [], [(0, 1, 2, 3)])
        scene.collection.objects.link(bpy.data.objects.new("Ground", mesh))
    fps = scene.render.fps / scene.render.fps_base
    if walk == "PREVIEW":
        obj.procedural_legs.preview_velocity = (0.0, speed, 0.0)
        obj.procedural_legs.preview_walk = True
        for frame, value in zip(frames, (0.0, 1.0), strict=True):
            obj["tag"] = value
            obj.keyframe_insert('["tag"]', frame=frame)
    elif walk == "ACTION":
        for frame in frames:
            obj.location = (0.0, speed * (frame - frames[0]) / fps, 0.0)
            obj.keyframe_insert("location", frame=frame)
        obj.location = (0.0, 0.0, 0.0)
    if walk:
        obj.animation_data.action.name = f"{obj.name}UserAction"
        for fcurve in action_fcurves(obj):
            for point in fcurve.keyframe_points:
                point.interpolation = "LINEAR"
    bpy.context.view_layer.objects.active = obj
    return obj


def action_fcurves(obj, action=None):
    from procedural_legs.blender import action_api

    target = action_api.assigned(obj) if action is None else action_api.Target(
        action, action.slots[0] if action_api.LAYERED and len(action.slots) else None)
    return action_api.fcurves(target)


def tips(obj):
    return [leg.tip_bone for leg in obj.procedural_legs.legs if leg.enabled]


def record_feet(obj, frames, *, preview):
    """Feet (F, L, 3) in world space at each frame, with live preview on or off."""
    scene = bpy.context.scene
    obj.procedural_legs.live_preview = preview
    feet = []
    for frame in frames:
        scene.frame_set(frame)
        feet.append(bake_keys.foot_positions(obj, tips(obj)))
    return np.array(feet)


def test_the_preview_walks_the_rig_and_repeats_exactly():
    obj = make_rig()
    frames = [1, 17, 40, 17]
    feet = record_feet(obj, frames, preview=True)
    assert np.ptp(feet[:3, :, 1]) > 0.1  # the feet really walk forward
    assert np.abs(feet[1] - feet[3]).max() < 1e-6  # same frame, same pose, whatever the order
