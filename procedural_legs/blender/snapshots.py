"""The user's values of every channel the live preview touches, per rig (a ``Snapshot`` keyed by the object's
``session_uid``), taken before the preview's first write and stored on the object too (``SNAPSHOT_PROPERTY``, a
hidden custom property), so switching the preview off, disabling the add-on, or switching off after a save and
reload puts back exactly what the user had. The preview writes them; the walk reads the user's values from them."""

import math

import numpy as np

from .pose_math import quat_axis_angle, rotation_quaternion_of
from .user_channels import CHANNELS, animated_channels, animated_values, full_path, owner_of, rotation_path

SNAPSHOT_PROPERTY = "_procedural_legs_snapshot"

_snapshots = {}  # session_uid -> Snapshot


class Snapshot:
    """Every channel the preview touches on one rig, as the user had it, keyed by bone name (None: the
    object itself); restores them exactly."""

    def __init__(self):
        self.values = {}  # (bone or None) -> {"rotation_mode": str, prop: tuple}
        self.written = {}  # (bone or None) -> {prop: tuple} last written by the preview
        self.dirty = False  # changed since last saved on the object

    def covers(self, bone_name):
        return bone_name in self.values

    def sync(self, obj, animated):
        """Take over user edits made while the preview runs: a static channel whose value is no longer
        what the preview last wrote was changed by the user, and that is their value from now on."""
        bones = obj.pose.bones
        for bone_name, written in self.written.items():
            owner = obj if bone_name is None else bones.get(bone_name)
            if owner is None:
                continue
            entry = self.values[bone_name]
            for prop, value in written.items():
                if animated and animated.get(full_path(bone_name, prop)):
                    continue
                current = getattr(owner, prop)[:]  # a tuple
                # NaN != NaN: a non-finite value is never taken for a user's edit (nothing finite wrote it).
                if current != value and all(math.isfinite(v) for v in current):
                    entry[prop] = current
                    written[prop] = current
                    self.dirty = True

    def wrote(self, obj, bone_name, props):
        """Remember what the preview wrote: ``props`` names channels to read back from the owner, or is a dict
        {prop: values exactly as Blender stores them} (``pose._write_channels`` gives one)."""
        entry = self.written.setdefault(bone_name, {})
        if isinstance(props, dict):
            entry.update(props)
            return
        owner = owner_of(obj, bone_name)
        for prop in props:
            entry[prop] = tuple(getattr(owner, prop))

    def to_json(self):
        import json

        return json.dumps([[name, entry] for name, entry in self.values.items()])

    @classmethod
    def from_json(cls, text):
        import json

        snapshot = cls()
        for name, entry in json.loads(text):
            snapshot.values[name] = {k: (tuple(v) if isinstance(v, list) else v) for k, v in entry.items()}
        return snapshot

    def record(self, obj, bone_name):
        if bone_name in self.values:
            return
        owner = owner_of(obj, bone_name)
        entry = {"rotation_mode": owner.rotation_mode}
        for prop in CHANNELS:
            entry[prop] = tuple(getattr(owner, prop))
        if bone_name is not None:  # the bone's rest matrix: finds it again after a rename (``_bone_of``)
            entry["rest"] = tuple(v for row in obj.data.bones[bone_name].matrix_local for v in row)
            entry["ik_stretch"] = owner.ik_stretch  # Controls output sets it to 0 on the legs' IK chains
        self.values[bone_name] = entry
        self.dirty = True

    def _bone_of(self, obj, bone_name, taken):
        """The pose bone the entry of ``bone_name`` belongs to: by name, else (renamed while the preview ran)
        the one bone not ``taken`` by another entry whose rest matrix is the one recorded; None when gone."""
        bones = obj.pose.bones if obj.pose is not None else None
        if bones is None:
            return None
        bone = bones.get(bone_name)
        if bone is not None:
            return bone
        rest = self.values[bone_name].get("rest")
        if rest is None:
            return None
        rest = np.array(rest, dtype=np.float64).reshape(4, 4)
        found = [b for b in obj.data.bones if b.name not in taken
                 and np.allclose(np.array(b.matrix_local, dtype=np.float64), rest, rtol=0.0, atol=1e-6)]
        return bones[found[0].name] if len(found) == 1 else None

    def base(self, obj, bone_name, prop, frame, animated):
        """The user's value of a channel at ``frame``: the animation's where animated, else the snapshot's."""
        values = tuple(self.values[bone_name][prop])
        curves = animated.get(full_path(bone_name, prop))
        return animated_values(values, curves, frame) if curves else values

    def restore(self, obj, frame=None):
        """Write every recorded channel back (animated ones from their F-curves at ``frame``). A bone renamed
        since is found by its rest matrix (``_bone_of``); a rotation mode the user changed since is kept, with
        the recorded rotation converted into it (the preview never changes a mode)."""
        animated = animated_channels(obj) if frame is not None else {}
        taken = {name for name in self.values if name is not None}
        for bone_name, entry in self.values.items():
            owner = obj if bone_name is None else self._bone_of(obj, bone_name, taken)
            if owner is None:
                continue
            mode = entry["rotation_mode"]
            for prop in CHANNELS:
                values = self.base(obj, bone_name, prop, frame, animated) if frame is not None else entry[prop]
                setattr(owner, prop, values)
            stretch = entry.get("ik_stretch")
            if isinstance(stretch, float) and owner.ik_stretch != stretch:
                owner.ik_stretch = stretch
            if owner.rotation_mode != mode:
                recorded = self.base(obj, bone_name, rotation_path(mode), frame, animated) if frame is not None \
                    else entry[rotation_path(mode)]
                q = rotation_quaternion_of(mode, recorded)
                new_mode = owner.rotation_mode
                if new_mode == "QUATERNION":
                    owner.rotation_quaternion = q
                elif new_mode == "AXIS_ANGLE":
                    owner.rotation_axis_angle = tuple(quat_axis_angle(np.array([q[:]], dtype=np.float64))[0])
                else:
                    owner.rotation_euler = q.to_euler(new_mode)
        obj.update_tag()



def snapshot_of(obj):
    """The preview's snapshot of ``obj``'s channels (the user's values), or None when it touched nothing."""
    snapshot = _snapshots.get(obj.session_uid)
    if snapshot is None and isinstance(obj.get(SNAPSHOT_PROPERTY), str):
        snapshot = Snapshot.from_json(obj[SNAPSHOT_PROPERTY])
    return snapshot


def snapshot_for_writing(obj):
    """``obj``'s snapshot, made (from the stored one, or empty) and kept in memory when it has none yet."""
    snapshot = _snapshots.get(obj.session_uid)
    if snapshot is None:
        text = obj.get(SNAPSHOT_PROPERTY)
        snapshot = Snapshot.from_json(text) if isinstance(text, str) else Snapshot()
        _snapshots[obj.session_uid] = snapshot
    return snapshot


def store_snapshot(obj, snapshot):
    """Store ``snapshot`` on the object when it changed (or was never stored)."""
    if snapshot.dirty or SNAPSHOT_PROPERTY not in obj.keys():
        obj[SNAPSHOT_PROPERTY] = snapshot.to_json()
        snapshot.dirty = False


def pop_snapshot(obj):
    """Forget ``obj``'s in-memory snapshot; returns it, or the one stored on the object, or None."""
    snapshot = _snapshots.pop(obj.session_uid, None)
    if snapshot is None and isinstance(obj.get(SNAPSHOT_PROPERTY), str):
        snapshot = Snapshot.from_json(obj[SNAPSHOT_PROPERTY])
    return snapshot


def delete_stored_snapshot(obj):
    if SNAPSHOT_PROPERTY in obj.keys():
        del obj[SNAPSHOT_PROPERTY]


def has_snapshot(obj):
    """Whether the preview holds or stored a snapshot of ``obj``."""
    return obj.session_uid in _snapshots or SNAPSHOT_PROPERTY in obj.keys()


def clear_snapshots():
    """Forget every in-memory snapshot (the stored ones stay on their objects)."""
    _snapshots.clear()
