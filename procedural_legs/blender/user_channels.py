"""The user's own channels of a rig: the F-curves of the action it plays, which channels they animate, and the
values of a bone's (or the object's) location, rotation and scale as the user has them at a frame or over many
frames (their animation where animated, else what the snapshot recorded)."""

import itertools

import numpy as np

from .pose_math import basis_matrices, basis_matrix, to_numpy

ROTATION_PATHS = ("rotation_quaternion", "rotation_axis_angle", "rotation_euler")
CHANNELS = ("location", *ROTATION_PATHS, "scale")

_ROTATION_PATHS = {"QUATERNION": "rotation_quaternion", "AXIS_ANGLE": "rotation_axis_angle"}
_LAYERED = {}  # per Action type (one per Blender build): whether its actions are layered (slots, 4.4+)


def rotation_path(mode):
    return _ROTATION_PATHS.get(mode, "rotation_euler")


def action_fcurves(obj):
    """F-curves of the action ``obj`` plays: legacy ``action.fcurves`` (4.2/4.3) or, on layered actions
    (4.4+), those of the assigned slot's channelbags."""
    anim = obj.animation_data
    action = anim.action if anim is not None else None
    if action is None:
        return []
    layered = _LAYERED.get(type(action))
    if layered is None:
        layered = _LAYERED[type(action)] = "slots" in action.bl_rna.properties
    if layered:
        slot = anim.action_slot
        if slot is None:
            return []
        result = []
        for layer in action.layers:
            for strip in layer.strips:
                if strip.type == "KEYFRAME":
                    bag = strip.channelbag(slot)
                    if bag is not None:
                        result.extend(bag.fcurves)
        return result
    return list(action.fcurves)


def animated_channels(obj):
    """{data_path: {index: fcurve}} of ``obj``'s assigned action (F-curves only; drivers are not read)."""
    result = {}
    for fcurve in action_fcurves(obj):
        if not fcurve.mute:
            result.setdefault(fcurve.data_path, {})[fcurve.array_index] = fcurve
    return result


def bone_path(bone_name, prop):
    return f'pose.bones["{bone_name}"].{prop}'


def owner_of(obj, bone_name):
    return obj if bone_name is None else obj.pose.bones[bone_name]


def full_path(bone_name, prop):
    return prop if bone_name is None else bone_path(bone_name, prop)


def user_channels(obj, snapshot, bone_names, frame, animated):
    """{bone: location}, {bone: scale} of the user's own values (animation at ``frame`` or the snapshot)."""
    values = snapshot.values
    locations = {name: values[name]["location"] for name in bone_names}
    scales = {name: values[name]["scale"] for name in bone_names}
    if animated:
        for name in bone_names:
            for prop, channel in (("location", locations), ("scale", scales)):
                curves = animated.get(bone_path(name, prop))
                if curves:
                    channel[name] = animated_values(channel[name], curves, frame)
    return locations, scales


class _Remembered(dict):
    """{index: fcurve} of one data path that keeps each curve's value at every frame it was evaluated at."""

    def __init__(self, curves):
        super().__init__(curves)
        self.seen = {index: {} for index in curves}


def remembering(animated):
    """``animated`` ({data_path: {index: fcurve}}) whose curves ``animated_values`` evaluates once a frame (the
    same floats again after that): for one bake, whose walk, pose and samples read the same curves at the same
    frames while nothing can edit them. Not for anything that outlives the edits of a curve (the preview)."""
    return {path: _Remembered(curves) for path, curves in animated.items()}


def _evaluated(fcurve, frames, seen):
    """[``fcurve.evaluate(f)`` for ``frames``], each frame evaluated once into ``seen`` ({frame: value})."""
    try:
        return [seen[frame] for frame in frames]
    except KeyError:  # frames not evaluated yet
        for frame in frames:
            if frame not in seen:
                seen[frame] = fcurve.evaluate(frame)
    return [seen[frame] for frame in frames]


def animated_values(values, curves, frame):
    """``values`` (a tuple) with the components ``curves`` ({index: fcurve}) animate evaluated at ``frame``
    (a frame, or an array of them: then (F,) arrays)."""
    values = list(values)
    seen = getattr(curves, "seen", None)
    many = isinstance(frame, np.ndarray)
    frames = frame.tolist() if many else (frame,)
    for index, fcurve in curves.items():
        if index < len(values):
            row = ([fcurve.evaluate(f) for f in frames] if seen is None else _evaluated(fcurve, frames, seen[index]))
            values[index] = np.array(row) if many else row[0]
    return tuple(values)


def user_channel_values(obj, snapshot, bone_name, frame, animated):
    """(rotation mode, location, rotation in that mode, scale) of a channel owner (a bone, or the object for
    None) as the user has it at ``frame``: the snapshot's values where the preview writes them, else the
    owner's current ones; animated components from their F-curves."""
    if snapshot is not None and bone_name in snapshot.values:
        entry = snapshot.values[bone_name]
        mode = entry["rotation_mode"]
        location, rotation, scale = entry["location"], entry[rotation_path(mode)], entry["scale"]
    else:
        owner = owner_of(obj, bone_name)
        mode = owner.rotation_mode
        location, rotation, scale = owner.location[:], getattr(owner, rotation_path(mode))[:], owner.scale[:]
    if animated:
        values = {"location": location, "rotation": rotation, "scale": scale}
        for key, prop in (("location", "location"), ("rotation", rotation_path(mode)), ("scale", "scale")):
            curves = animated.get(full_path(bone_name, prop))
            if curves:
                values[key] = animated_values(values[key], curves, frame)
        location, rotation, scale = values["location"], values["rotation"], values["scale"]
    return mode, location, rotation, scale


def user_basis(obj, snapshot, bone_name, frame, animated):
    """Numpy 4x4 basis of the user's own location/rotation/scale channels of a bone (or the object); for an
    array of frames, a (F,4,4) stack."""
    values = user_channel_values(obj, snapshot, bone_name, frame, animated)
    return basis_matrices(len(frame), *values) if isinstance(frame, np.ndarray) else to_numpy(basis_matrix(*values))


def frame_bases(obj, snapshot, bone_name, frames, animated):
    """(F,4,4) stack of the ``user_basis`` of each frame of ``frames`` (an array), the very values it gives frame by
    frame (each basis made in mathutils, as the walk's body takes it); the channels read once, the animated
    components evaluated frame by frame. (``user_basis`` of an array of frames builds them in numpy instead.)"""
    mode, location, rotation, scale = user_channel_values(obj, snapshot, bone_name, frames, animated)
    count = len(frames)
    if not any(isinstance(v, np.ndarray) for channel in (location, rotation, scale) for v in channel):
        return np.repeat(to_numpy(basis_matrix(mode, location, rotation, scale))[None], count, axis=0)
    rows = (zip(*(v.tolist() if isinstance(v, np.ndarray) else itertools.repeat(v, count) for v in channel),
                strict=True)
            for channel in (location, rotation, scale))  # each frame's values, as the floats user_basis takes
    return np.array([basis_matrix(mode, *values) for values in zip(*rows, strict=True)], dtype=np.float64)
