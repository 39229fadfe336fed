"""What a user sees of a rig's pose, as one array, for exact before/after comparisons in tests."""

import bpy
import numpy as np


def pose_snapshot(obj):
    """Every pose channel of ``obj`` and the world positions of all its bones' heads and tails."""
    bpy.context.view_layer.update()
    values = []
    for pb in obj.pose.bones:
        values += list(pb.location) + list(pb.rotation_quaternion) + list(pb.rotation_euler) + list(pb.scale)
    w = np.array(obj.matrix_world)
    points = np.array([tuple(pb.head) + tuple(pb.tail) for pb in obj.pose.bones]).reshape(-1, 3)
    return np.concatenate([np.array(values), (points @ w[:3, :3].T + w[:3, 3]).ravel()])
