"""Cache keys: cheap per-frame digests of what a cached walk was built from (the body's F-curves, the user's static
channels, the object's parents), compared on every frame the preview shows."""

import zlib

import bpy
import numpy as np

from . import action_api, pose, user_channels

# Keyframe interpolations (their DNA values, as ``foreach_get`` reads them): above LINEAR (BEZIER and the eased ones)
# a key's handles shape its segment or its curve's linear extrapolation; above BEZIER (SINE ... ELASTIC) easing, back,
# amplitude and period shape it too.
_LINEAR = 1
_EASED = 2


def fcurve_digest(fcurves):
    """A key of ``fcurves``: per curve (in channel order) its channel, mute and ``curve_digest``."""
    return tuple((f.data_path, f.array_index, f.mute, *curve_digest(f))
                 for f in sorted(fcurves, key=lambda f: (f.data_path, f.array_index)))


def channels_digest(curves):
    """``fcurve_digest`` of unmuted curves whose channels the caller has read already: ``curves`` (data path, array
    index, fcurve) (``user_channels.animated_channels`` gives them), so only their keys and settings are read."""
    return tuple((path, index, *curve_digest(f)) for path, index, f in sorted(curves, key=lambda c: c[:2]))


def curve_digest(fcurve):
    """What one F-curve's values are made of: its keys (positions, interpolation; the handles where a key is Bezier or
    eased, the easing fields where one is eased), its extrapolation and its modifiers' settings. A curve whose keys
    are all constant or linear is evaluated (extrapolated too) from their positions alone, so its handles, which
    nothing then reads, are left out (two ``foreach_get`` a curve less on every frame)."""
    points = fcurve.keyframe_points
    count = len(points)
    interpolation = np.empty(count, dtype=action_api.KEY_ENUM)  # on every frame: read as one block, not key by key
    eased = 0
    if count:
        points.foreach_get("interpolation", interpolation)
        top = max(interpolation.tolist())  # (numpy's max costs twice as much on a curve's keys)
        values = np.empty(count * (6 if top > _LINEAR else 2), dtype=np.float32)
        points.foreach_get("co", values[: count * 2])
        if top > _LINEAR:
            points.foreach_get("handle_left", values[count * 2: count * 4])
            points.foreach_get("handle_right", values[count * 4:])
        if top > _EASED:  # rare: only then pay the four more reads
            easing = np.empty(count * 4, dtype=np.float32)
            for i, name in enumerate(("back", "amplitude", "period")):
                points.foreach_get(name, easing[count * i: count * (i + 1)])
            kinds = np.empty(count, dtype=action_api.KEY_ENUM)
            points.foreach_get("easing", kinds)
            easing[count * 3:] = kinds
            eased = zlib.crc32(easing.tobytes())
        keys = zlib.crc32(values.tobytes())
    else:
        keys = 0
    modifiers = fcurve.modifiers
    modifiers = tuple(rna_digest(m, (), "", []) for m in modifiers) if len(modifiers) else ()
    return (keys, zlib.crc32(interpolation.tobytes()), eased, fcurve.extrapolation, modifiers)


def floats_key(values):
    return tuple(round(float(v), 9) for v in np.asarray(values, dtype=np.float64).ravel())


def rna_digest(struct, animated, prefix, deps):
    """Values of the simple RNA properties of ``struct`` (a constraint's or an F-curve modifier's settings), animated
    ones left out; pointers to objects are named and collected in ``deps``."""
    out = []
    for prop in struct.bl_rna.properties:
        ident = prop.identifier
        if ident == "rna_type" or prefix + ident in animated:
            continue
        try:
            value = getattr(struct, ident)
        except (AttributeError, RuntimeError):
            continue
        kind = prop.type
        if kind == "POINTER":
            if isinstance(value, bpy.types.ID):
                if isinstance(value, bpy.types.Object):
                    deps.append(value)
                value = value.name
            elif value is not None:
                continue
        elif kind == "COLLECTION":
            value = len(value)
        elif kind == "FLOAT":
            value = floats_key(value) if getattr(prop, "is_array", False) or not isinstance(value, float) else round(
                value, 9)
        elif kind == "ENUM" and getattr(prop, "is_enum_flag", False):
            value = tuple(sorted(value))
        elif getattr(prop, "is_array", False):
            value = tuple(np.asarray(value).ravel().tolist())
        out.append((ident, value))
    return tuple(out)


def rounded_key(matrix):
    """A hashable key of a matrix's values rounded to 1e-7 (+ 0.0: -0.0 and 0.0 give the same key)."""
    return (np.round(np.asarray(matrix, dtype=np.float64), 7) + 0.0).tobytes()


def object_base_key(obj, evaluated):
    """A key of the object's world with an identity basis (``pose.object_base_world``) on the analytic path (no
    object constraints) from what it is made of: that product carries the float32 rounding of the object's own
    channels, which change from frame to frame (its keys, or the body offset the preview writes there)."""
    parent = evaluated.parent
    if parent is None:
        return None  # the identity
    if obj.parent_type == "OBJECT" or (obj.parent_type == "BONE" and obj.parent_bone in parent.pose.bones):
        bone = rounded_key(parent.pose.bones[obj.parent_bone].matrix) if obj.parent_type == "BONE" else None
        return (parent.name, obj.parent_type, obj.parent_bone, rounded_key(obj.matrix_parent_inverse),
                rounded_key(parent.matrix_world), bone)
    return rounded_key(pose.object_base_world(evaluated))


def static_channels(obj, body_bone, snapshot, animated):
    """The user's static (not animated, not driven) channel values of the object and the body bone: from
    the snapshot where the preview writes them, else as they are."""
    anim = obj.animation_data
    driven = {(d.data_path, d.array_index) for d in anim.drivers if not d.mute} if anim is not None else set()
    out = []
    for bone_name in (None, body_bone) if body_bone else (None,):
        if snapshot is not None and snapshot.covers(bone_name):
            entry = snapshot.values[bone_name]
            mode = entry["rotation_mode"]
            values = [entry[p] for p in user_channels.CHANNELS]  # tuples (``Snapshot``)
        else:
            owner = obj if bone_name is None else obj.pose.bones[bone_name]
            mode = owner.rotation_mode
            values = [getattr(owner, p)[:] for p in user_channels.CHANNELS]
        if not animated and not driven:  # nothing to leave out: the same row as below, built faster
            out.append((mode, *values))
            continue
        row = [mode]
        for prop, value in zip(user_channels.CHANNELS, values, strict=True):
            path = prop if bone_name is None else user_channels.bone_path(bone_name, prop)
            curves = animated.get(path, {})
            if not curves and not (driven and any((path, i) in driven for i in range(len(value)))):
                row.append(value)  # a tuple, as the row below would rebuild it
                continue
            row.append(tuple(None if (i in curves or (path, i) in driven) else v for i, v in enumerate(value)))
        out.append(tuple(row))
    return tuple(out)
