"""What a bake keys and how: the channels the walk writes (``Channel``, ``walk_channels``), the user's values of the
others, and writing per-frame values into a new action's F-curves (``bake_channels``: the seam, through
``action_api``: legacy actions on 4.2/4.3, layered/slotted ones on 4.4+; keys go in through
``keyframe_points.add`` + ``foreach_set``, never ``keyframe_insert``)."""

import math
import re
from dataclasses import dataclass

import bpy
import numpy as np

from ..core import keyfit
from . import action_api, bake_sparse, detect, pose_math, rig, rig_config, user_channels
from .rig import RigError

# The walk reproduces the preview within this (metres, world space): checked by the tests.
EXACT_TOLERANCE = 1e-4
DEFAULT_TOLERANCE = 1e-3

ROTATION_PROPERTY = {"QUATERNION": ("rotation_quaternion", 4), "AXIS_ANGLE": ("rotation_axis_angle", 4)}
EULER = ("rotation_euler", 3)
SIZES = {"location": 3, "rotation_quaternion": 4, "rotation_axis_angle": 4, "rotation_euler": 3, "scale": 3,
         "ik_stretch": 1}  # a bone's IK Stretch: Controls output keys it (0) on the legs' IK chains
OBJECT_GROUP = "Object Transforms"

_BONE_PATH = re.compile(r'^pose\.bones\["((?:[^"\\]|\\.)*)"\]\.(\w+)$')


class BakeError(Exception):
    """A bake that cannot start or could not finish; the message is shown to the user as is."""


class BakeCancelled(BakeError):
    pass


def rotation_property(rotation_mode):
    return ROTATION_PROPERTY.get(rotation_mode, EULER)


def bone_path(bone, prop):
    return f'pose.bones["{bpy.utils.escape_identifier(bone)}"].{prop}'


def _unescape(name):
    return re.sub(r"\\(.)", r"\1", name)


@dataclass(frozen=True)
class Channel:
    """One animatable property: ``data_path`` on the armature object, ``size`` array items."""

    data_path: str
    size: int
    group: str = ""
    bone: str = ""  # pose bone name for pose-bone transform channels
    prop: str = ""  # location / rotation_* / scale for transform channels (bone or object)

    @classmethod
    def of_bone(cls, bone, prop):
        return cls(bone_path(bone, prop), SIZES[prop], bone, bone, prop)

    @classmethod
    def of_object(cls, prop):
        return cls(prop, SIZES[prop], OBJECT_GROUP, "", prop)

    @classmethod
    def from_path(cls, obj, data_path, indices=(), group=""):
        match = _BONE_PATH.match(data_path)
        if match and match.group(2) in SIZES:
            return cls.of_bone(_unescape(match.group(1)), match.group(2))
        if data_path in SIZES:
            return cls.of_object(data_path)
        try:
            value = obj.path_resolve(data_path)
        except (ValueError, AttributeError):
            return None
        if isinstance(value, (bool, int, float)):
            return cls(data_path, 1, group)
        try:
            items = [float(v) for v in value]
        except (TypeError, ValueError):
            return None  # not a number or an array of numbers: nothing to key
        return cls(data_path, len(items), group) if items else None


# -- which legs, which bones, which channels --------------------------------------------------------


@dataclass
class LegBones:
    name: str
    bones: tuple  # root first; the last one is the foot
    tip: str
    points: tuple = ()  # the bones whose tails the foot stands on: the chain's last bone (the ankle) and the foot's


def leg_chains(obj):
    """The enabled legs' bone chains; raises BakeError on a setup that cannot walk."""
    settings = obj.procedural_legs
    legs, used = [], {}
    for leg in settings.legs:
        if not leg.enabled:
            continue
        try:
            chain = rig.read_chain(obj, leg.tip_bone, leg.chain_length)
            # a leg with feet ends at its last foot bone (the walk turns every bone down to the toe), so the
            # verify measures the point the walk places: the whole leg, chain then foot
            split = (chain.bones, ()) if not leg.foot_bones else detect.foot_split(
                obj, leg.tip_bone, leg.chain_length, leg.foot_bones)
            names = tuple(split[0]) + tuple(split[1])
        except RigError as error:
            raise BakeError(f"Leg '{leg.name}': {error}") from error
        for bone in names:
            if bone in used:
                raise BakeError(f"Bone '{bone}' belongs to legs '{used[bone]}' and '{leg.name}'")
            used[bone] = leg.name
        legs.append(LegBones(leg.name, names, names[-1], tuple(split[0][-1:]) + tuple(split[1])))
    if not legs:
        raise BakeError(f"'{obj.name}' has no legs to walk with: add legs first")
    return legs


def body_bone(obj, legs):
    """The bone that carries the legs (settings.body_bone, else the common ancestor of the leg roots);
    '' when the object itself is the body."""
    if hasattr(rig, "body_bone_name"):  # the preview's own rule, when present
        name = rig.body_bone_name(obj)
        label, named = rig.body_setting(obj)
        if name is None and named:
            raise BakeError(f"{label} '{named}' is not in armature '{obj.name}'")
        return name or ""
    name = obj.procedural_legs.body_bone
    if name:
        if name not in obj.data.bones:
            raise BakeError(f"Body bone '{name}' is not in armature '{obj.name}'")
        return name
    parents = []
    for leg in legs:
        parent = obj.data.bones[leg.bones[0]].parent
        if parent is None:
            return ""
        parents.append(parent.name)
    return rig.common_ancestor(obj, parents) or ""


def walk_channels(obj, legs=None, setup=None):
    """Every channel the walk writes: each leg bone's location and rotation (in its rotation mode), and
    the body bone's (or, without one, the object's) location and rotation (``setup``: ``obj``'s
    ``rig_config.RigSetup`` when the caller has it)."""
    try:  # the preview's own list, when it provides one, is the authority
        channels = rig_config.walk_channels(obj, setup)
    except (ImportError, AttributeError):
        channels = None
    if channels is not None:
        return [c if isinstance(c, Channel) else Channel.of_bone(*c) if c[0] else Channel.of_object(c[1])
                for c in channels]
    legs = leg_chains(obj) if legs is None else legs
    result = []
    body = body_bone(obj, legs)
    bones = [body] if body else []
    bones += [bone for leg in legs for bone in leg.bones]
    if not body:
        result += [Channel.of_object("location"), Channel.of_object(rotation_property(obj.rotation_mode)[0]),
                   Channel.of_object("scale")]
    for name in bones:
        pose_bone = obj.pose.bones[name]
        rotation = rotation_property(pose_bone.rotation_mode)[0]
        result += [Channel.of_bone(name, "location"), Channel.of_bone(name, rotation)]
        if name == body:  # the preview writes the body's whole basis
            result.append(Channel.of_bone(name, "scale"))
    return result


def capture_static(obj, channels, animated_paths):
    """[bone, prop, values] of the transform channels in ``channels`` no action animates: what the user
    has in the pose now (their values must come back when the bake is taken off)."""
    result = []
    for channel in channels:
        if channel.prop and channel.data_path not in animated_paths:
            owner = obj.pose.bones[channel.bone] if channel.bone else obj
            result.append([channel.bone, channel.prop, np.atleast_1d(getattr(owner, channel.prop)).tolist()])
    return result


def apply_static(obj, values):
    """Write back what ``capture_static`` returned (bones that no longer exist are skipped). Only transform
    channels with values of their size and finite are written: the JSON is stored on the settings, where a
    script or a hand-edited preset could have put anything (a name, a visibility flag...)."""
    for row in values if isinstance(values, list) else ():
        if not (isinstance(row, list) and len(row) == 3):
            continue
        bone, prop, value = row
        if prop not in SIZES or not isinstance(bone, str) or not isinstance(value, list) or len(value) != SIZES[prop]:
            continue
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in value):
            continue
        owner = obj.pose.bones.get(bone) if bone else obj
        if owner is not None and (bone or prop != "ik_stretch"):
            setattr(owner, prop, value if SIZES[prop] > 1 else value[0])
    obj.update_tag()


def animated_channels(obj, target):
    """Channels the action ``target`` animates on ``obj`` (they must go on playing after the bake)."""
    paths = {}
    for fcurve in action_api.fcurves(target):
        if fcurve.mute:
            continue
        group = fcurve.group.name if fcurve.group is not None else ""
        paths.setdefault(fcurve.data_path, group)
    result = []
    for path, group in paths.items():
        channel = Channel.from_path(obj, path, group=group)
        if channel is not None:
            result.append(channel)
    return result


def merge_channels(*lists):
    seen, result = set(), []
    for channels in lists:
        for channel in channels:
            if channel.data_path not in seen:
                seen.add(channel.data_path)
                result.append(channel)
    return result


# -- reading the posed rig ---------------------------------------------------------------------------


class ChannelReader:
    """Reads the current values of many channels at once: one ``foreach_get`` per bone property."""

    def __init__(self, obj, channels):
        self.obj_name = obj.name
        self.channels = list(channels)
        self.offsets = np.cumsum([0] + [c.size for c in self.channels])
        bone_index = {name: i for i, name in enumerate(obj.pose.bones.keys())}
        self.bone_props = {}  # prop -> (channel numbers, bone indices)
        self.others = []
        for number, channel in enumerate(self.channels):
            if channel.bone and channel.prop:
                numbers, indices = self.bone_props.setdefault(channel.prop, ([], []))
                numbers.append(number)
                indices.append(bone_index[channel.bone])
            else:
                self.others.append(number)
        self.bone_count = len(bone_index)

    @property
    def width(self):
        return int(self.offsets[-1])

    def read(self, obj, out):
        bones = obj.pose.bones
        for prop, (numbers, indices) in self.bone_props.items():
            size = SIZES[prop]
            buffer = np.empty(self.bone_count * size, dtype=np.float32)
            bones.foreach_get(prop, buffer)
            buffer = buffer.reshape(-1, size)
            for number, index in zip(numbers, indices, strict=True):
                out[self.offsets[number]:self.offsets[number + 1]] = buffer[index]
        for number in self.others:
            channel = self.channels[number]
            value = getattr(obj, channel.prop) if channel.prop else obj.path_resolve(channel.data_path)
            out[self.offsets[number]:self.offsets[number + 1]] = np.asarray(value, dtype=np.float64).ravel()
        return out


def foot_positions(obj, tips, depsgraph=None, indices=None):
    """World positions (L, 3) of the foot tips (tails of the tip bones) as evaluated now. ``indices``:
    the tips' indices in ``obj.pose.bones`` (then all tails are read in one ``foreach_get``)."""
    depsgraph = depsgraph or bpy.context.evaluated_depsgraph_get()
    evaluated = obj.evaluated_get(depsgraph)
    bones = evaluated.pose.bones
    if indices is None:
        tails = np.array([tuple(bones[name].tail) for name in tips], dtype=np.float64).reshape(-1, 3)
    else:
        every = np.empty(len(bones) * 3, dtype=np.float32)
        bones.foreach_get("tail", every)
        tails = every.reshape(-1, 3)[indices].astype(np.float64)
    matrix = np.array(evaluated.matrix_world, dtype=np.float64)
    return tails @ matrix[:3, :3].T + matrix[:3, 3]


# -- drivers: what poses the rig for a frame ------------------------------------------------------


def user_values(obj, channel, frames, animated):
    """(F, size) values of a channel the walk does not write: as it is now, its animated components from
    their F-curves (what frame_set puts there)."""
    if channel.prop:
        owner = obj.pose.bones[channel.bone] if channel.bone else obj
        current = getattr(owner, channel.prop)
    else:
        current = obj.path_resolve(channel.data_path)
    current = tuple(np.asarray(current, dtype=np.float64).reshape(-1).tolist())
    curves = animated.get(channel.data_path)
    values = user_channels.animated_values(current, curves, frames) if curves else current
    return pose_math.frame_rows(values, len(frames))


# -- keys --------------------------------------------------------------------------------------------


def make_continuous(channel, values):
    """Remove sign flips (quaternions) and 2 pi jumps (Euler) between frames so interpolation is short."""
    values = np.array(values, dtype=np.float64)
    if channel.prop == "rotation_quaternion" and len(values) > 1:
        # each frame flipped when it points away from the previous one as flipped: a running product of signs
        turns = np.where(np.einsum("ij,ij->i", values[1:], values[:-1]) < 0.0, -1.0, 1.0)
        values[1:] *= np.cumprod(turns)[:, None]
    elif channel.prop == "rotation_euler" and len(values) > 1:
        values = np.unwrap(values, axis=0)
    return values


def reduce_keys(values, tolerance):
    """Indices of the frames to key so that linear interpolation between them stays within ``tolerance``
    (per component, max over components) of every sample (Ramer-Douglas-Peucker on the frame axis)."""
    count = len(values)
    if count <= 2:
        return np.arange(count)
    values = values.reshape(count, -1)
    keep = np.zeros(count, dtype=bool)
    keep[0] = keep[-1] = True
    stack = [(0, count - 1)]
    while stack:
        a, b = stack.pop()
        if b - a < 2:
            continue
        t = np.linspace(0.0, 1.0, b - a + 1)[:, None]
        line = values[a] + (values[b] - values[a]) * t
        error = np.abs(values[a:b + 1] - line).max(axis=1)
        worst = int(np.argmax(error))
        if error[worst] > tolerance:
            keep[a + worst] = True
            stack.append((a, a + worst))
            stack.append((a + worst, b))
    return np.flatnonzero(keep)


def write_fcurve(fcurve, frames, values, interpolation="LINEAR"):
    """Fill an empty F-curve with one key per frame (``frames`` increasing) in one go (no keyframe_insert)."""
    count = len(frames)
    fcurve.keyframe_points.add(count)
    co = np.empty(2 * count, dtype=np.float32)
    co[0::2] = frames
    co[1::2] = values
    points = fcurve.keyframe_points
    points.foreach_set("co", co)
    points.foreach_set("interpolation", np.full(count, action_api.INTERPOLATION[interpolation], action_api.KEY_ENUM))
    if interpolation == "BEZIER":
        handles = np.full(count, action_api.handle_type("AUTO_CLAMPED"), action_api.KEY_ENUM)
        points.foreach_set("handle_left_type", handles)
        points.foreach_set("handle_right_type", handles)
    points.handles_recalc()  # fcurve.update() without its sort: the keys go in in order


def write_keys(fcurve, frames, column, chosen, index, interpolation):
    """Component ``index`` of a channel's ``column`` (F, size) into an empty F-curve: at the frame indices
    ``chosen``, or as the fitted Bezier keys of ``chosen`` when it is a keyfit.KeyCurve (sparse keys)."""
    if isinstance(chosen, keyfit.KeyCurve):
        bake_sparse.write_curve(fcurve, chosen, index)
    else:
        write_fcurve(fcurve, frames[chosen], column[chosen, index], interpolation)


def bake_channels(obj, frames, channel_values, *, name=None, keys=None, interpolation="LINEAR", groups=None,
                  copies=()):
    """Write per-frame channel values into a NEW action for ``obj`` and return its ``action_api.Target``.

    ``frames``: (F,) increasing frame numbers. ``channel_values``: {data_path or Channel: (F, size) array};
    bone transform paths (``pose.bones["B"].rotation_quaternion``) are grouped by bone. ``keys``: optional
    {data_path: increasing frame indices to key, or a keyfit.KeyCurve} (default: every frame). ``copies``:
    ``CurveCopy``s of F-curves to write as they are (the user's keys on channels the walk does not write). The
    action is not assigned: the caller decides (``install``); on any error it is removed again, so nothing is
    left half-written."""
    frames = np.asarray(frames, dtype=np.float64)
    target = action_api.new_action(name or f"{obj.name}Walk", id_type="OBJECT", id_name=obj.name)
    try:
        for copy in copies:
            copy.write(target)
        for key, values in channel_values.items():
            channel = key if isinstance(key, Channel) else Channel.from_path(obj, key) or Channel(key, 1)
            values = np.asarray(values, dtype=np.float64).reshape(len(frames), -1)
            chosen = np.arange(len(frames)) if keys is None else keys[channel.data_path]
            group = (groups or {}).get(channel.data_path, channel.group)
            for index in range(values.shape[1]):
                fcurve = action_api.new_fcurve(target, channel.data_path, index, group)
                write_keys(fcurve, frames, values, chosen, index, interpolation)
        action = target.action
        if len(frames) and tuple(action.frame_range) != (frames[0], frames[-1]):
            # the user's keys reach past the baked frames: the action's range (the exporters' clip) stays those
            action.use_frame_range = True
            action.frame_start, action.frame_end = frames[0], frames[-1]
    except BaseException:
        action_api.remove_action(target)
        raise
    return target


# -- ranges of an existing bake ----------------------------------------------------------------------

# Everything a key holds, read and written back as stored (enums and flags as ints): keys outside a range go
# back bit for bit, with no handle recalculation (which would move the neighbours' auto handles).
_KEY_FLOATS = (("co", 2), ("handle_left", 2), ("handle_right", 2), ("back", 1), ("amplitude", 1), ("period", 1))
_KEY_INTS = ("handle_left_type", "handle_right_type", "interpolation", "easing", "type")


def read_keys(fcurve):
    """{property: (K, size) float32 or (K,) ``action_api.KEY_ENUM`` array} of every key of ``fcurve``."""
    points = fcurve.keyframe_points
    count = len(points)
    data = {}
    for prop, size in _KEY_FLOATS:
        array = np.empty(count * size, dtype=np.float32)
        points.foreach_get(prop, array)
        data[prop] = array.reshape(count, size)
    for prop in _KEY_INTS:
        array = np.empty(count, dtype=action_api.KEY_ENUM)
        points.foreach_get(prop, array)
        data[prop] = array
    return data


def splice_keys(fcurve, frame_start, frame_end, source=None):
    """Replace the keys of ``fcurve`` at frames ``frame_start``..``frame_end`` (inclusive) by ``source``'s keys
    in that range (another F-curve; None: no keys there, a clear). Every key outside the range is written back
    exactly as it was (co, handles, interpolation, ...); returns (keys removed, keys added)."""
    old = read_keys(fcurve)
    x = old["co"][:, 0]
    before, after = x < frame_start, x > frame_end
    if source is not None:
        new = read_keys(source)
        nx = new["co"][:, 0]
        inside = (nx >= frame_start) & (nx <= frame_end)
    else:
        new, inside = old, np.zeros(len(x), dtype=bool)
    merged = {prop: np.concatenate([old[prop][before], new[prop][inside], old[prop][after]]) for prop in old}
    removed = int(len(x) - before.sum() - after.sum())
    _write_keys(fcurve, merged)
    return removed, int(inside.sum())


def key_ends(fcurve, frame_start, frame_end):
    """Give ``fcurve`` (keys sorted) a key at ``frame_start`` and at ``frame_end`` where it has none (a fitted
    curve keys a channel that does not move once): the curve's value there, flat handles, the nearest key's
    interpolation, so that spliced into a longer curve it holds its own values up to both ends."""
    data = read_keys(fcurve)
    x = data["co"][:, 0]
    if not len(x):
        return
    rows = []
    for frame in (frame_start, frame_end):
        if not np.any(x == np.float32(frame)):
            nearest = int(np.argmin(np.abs(x - frame)))
            row = {prop: values[nearest:nearest + 1].copy() for prop, values in data.items()}
            value = fcurve.evaluate(frame)
            row["co"][0] = (frame, value)
            row["handle_left"][0] = (frame - 1.0 / 3.0, value)
            row["handle_right"][0] = (frame + 1.0 / 3.0, value)
            row["handle_left_type"][0] = row["handle_right_type"][0] = action_api.handle_type("FREE")
            rows.append(row)
    if rows:
        merged = {prop: np.concatenate([values, *(row[prop] for row in rows)]) for prop, values in data.items()}
        order = np.argsort(merged["co"][:, 0], kind="stable")
        _write_keys(fcurve, {prop: values[order] for prop, values in merged.items()})


@dataclass(frozen=True)
class CurveCopy:
    """One F-curve as it plays (its keys as stored, ``read_keys``, and its extrapolation), to write into another
    action unchanged: the bake carries the user's keys on the channels the walk does not write this way, so they
    play exactly as in the user's action (between the bake's keys, past its frame range, held or eased)."""

    data_path: str
    index: int
    group: str
    extrapolation: str
    keys: dict

    @classmethod
    def of(cls, fcurve):
        group = fcurve.group.name if fcurve.group is not None else ""
        return cls(fcurve.data_path, fcurve.array_index, group, fcurve.extrapolation, read_keys(fcurve))

    def write(self, target):
        fcurve = action_api.new_fcurve(target, self.data_path, self.index, self.group)
        fcurve.extrapolation = self.extrapolation
        _write_keys(fcurve, self.keys)
        return fcurve


def users_curves(target, written):
    """``CurveCopy``s of the F-curves of ``target`` (the user's action) to carry into a bake as they are: not muted,
    on a path not in ``written`` (the walk's), without modifiers (a channel with a modifier is sampled as it plays
    instead: the paths of ``sampled``). Returns (copies, sampled paths)."""
    curves = [fc for fc in action_api.fcurves(target) if not fc.mute and fc.data_path not in written]
    sampled = {fc.data_path for fc in curves if len(fc.modifiers)}
    return [CurveCopy.of(fc) for fc in curves if fc.data_path not in sampled], sampled


def _write_keys(fcurve, data):
    """Replace every key of ``fcurve`` by ``data`` (``read_keys``' arrays, sorted by frame), as given."""
    points = fcurve.keyframe_points
    points.clear()
    count = len(data["co"])
    if count:
        points.add(count)
        for prop, values in data.items():
            points.foreach_set(prop, values.reshape(-1))
