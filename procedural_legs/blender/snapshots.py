"""The user's values of every channel the live preview touches, per rig (a ``pose.Snapshot`` keyed by the object's
``session_uid``), taken before the preview's first write and stored on the object too (``SNAPSHOT_PROPERTY``, a
hidden custom property), so switching the preview off, disabling the add-on, or switching off after a save and
reload puts back exactly what the user had. The preview writes them; the walk reads the user's values from them."""

from . import pose

SNAPSHOT_PROPERTY = "_procedural_legs_snapshot"

_snapshots = {}  # session_uid -> pose.Snapshot


def snapshot_of(obj):
    """The preview's snapshot of ``obj``'s channels (the user's values), or None when it touched nothing."""
    snapshot = _snapshots.get(obj.session_uid)
    if snapshot is None and isinstance(obj.get(SNAPSHOT_PROPERTY), str):
        snapshot = pose.Snapshot.from_json(obj[SNAPSHOT_PROPERTY])
    return snapshot


def snapshot_for_writing(obj):
    """``obj``'s snapshot, made (from the stored one, or empty) and kept in memory when it has none yet."""
    snapshot = _snapshots.get(obj.session_uid)
    if snapshot is None:
        text = obj.get(SNAPSHOT_PROPERTY)
        snapshot = pose.Snapshot.from_json(text) if isinstance(text, str) else pose.Snapshot()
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
        snapshot = pose.Snapshot.from_json(obj[SNAPSHOT_PROPERTY])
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
