"""The math of poses, in Blender's conventions: inverses of 3x3 and 4x4 matrices without LAPACK, the smallest
rotation between directions, and the rotation channels' values (quaternion, axis-angle, every Euler order) to
and from quaternions and matrices, for one frame (mathutils) or many at once (numpy, with mathutils' own
conventions, so the values are those the per-frame path writes through mathutils)."""

import numpy as np
from mathutils import Euler, Matrix, Quaternion

from ..core.transforms import cross, quat_multiply


def to_numpy(matrix):
    return np.array(matrix, dtype=np.float64)


def inverse(matrix):
    """Inverse of one 4x4 numpy matrix (mathutils: numpy's linalg costs tens of microseconds per call)."""
    return np.array(Matrix(np.asarray(matrix, dtype=np.float64).tolist()).inverted(), dtype=np.float64)


def to_matrix(matrix):
    """mathutils Matrix of a numpy (or nested sequence) matrix; Matrices pass through. The per-frame work on
    single 4x4 matrices is done with mathutils: a product costs ~0.1 us there against ~1 us in numpy."""
    return matrix if isinstance(matrix, Matrix) else Matrix(np.asarray(matrix, dtype=np.float64).tolist())


def solve3(a, b):
    """Batched a^-1 b for (N,3,3) matrices and (N,3) vectors (``inverse3``: no LAPACK call)."""
    return (inverse3(a) @ b[..., None])[..., 0]


def inverse3(a):
    """Inverses of (..., 3, 3) matrices by the adjugate: no LAPACK call (numpy's linalg.inv wakes OpenBLAS's
    threads, which then spin on the CPU the walk needs)."""
    c0, c1, c2 = a[..., :, 0], a[..., :, 1], a[..., :, 2]
    rows = np.stack([cross(c1, c2), cross(c2, c0), cross(c0, c1)], axis=-2)
    det = (c0 * rows[..., 0, :]).sum(axis=-1)
    return rows / det[..., None, None]


def affine_inverse(m):
    """Inverses of (..., 4, 4) affine matrices (last row 0 0 0 1), as ``inverse3`` does it."""
    m = np.asarray(m, dtype=np.float64)
    out = np.zeros(m.shape)
    r = inverse3(m[..., :3, :3])
    out[..., :3, :3] = r
    out[..., :3, 3] = -(r @ m[..., :3, 3:])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def quat_between(a, b):
    """(N,4) unit quaternions (w, x, y, z): the smallest rotations taking directions a onto b (N,3)."""
    a = a / np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-300)
    b = b / np.maximum(np.linalg.norm(b, axis=1, keepdims=True), 1e-300)
    d = np.einsum("ij,ij->i", a, b)
    q = np.empty((len(a), 4))
    q[:, 0] = 1.0 + d
    q[:, 1:] = cross(a, b)
    opposite = d < -1.0 + 1e-12
    if opposite.any():
        # Half a turn about any axis across a.
        ao = a[opposite]
        helper = np.where((np.abs(ao[:, 0]) < 0.9)[:, None], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
        axis = cross(ao, helper)
        q[opposite] = np.column_stack([np.zeros(len(ao)), axis])
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def quat_matrix(q):
    """(N,3,3) rotation matrices of (N,4) unit quaternions."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    m = np.empty((len(q), 3, 3))
    m[:, 0, 0] = 1 - 2 * (y * y + z * z)
    m[:, 0, 1] = 2 * (x * y - z * w)
    m[:, 0, 2] = 2 * (x * z + y * w)
    m[:, 1, 0] = 2 * (x * y + z * w)
    m[:, 1, 1] = 1 - 2 * (x * x + z * z)
    m[:, 1, 2] = 2 * (y * z - x * w)
    m[:, 2, 0] = 2 * (x * z - y * w)
    m[:, 2, 1] = 2 * (y * z + x * w)
    m[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return m


def quat_axis_angle(q):
    """(N,4) axis-angle values (angle, x, y, z) of (N,4) unit quaternions."""
    q = np.where(q[:, :1] < 0.0, -q, q)
    s = np.linalg.norm(q[:, 1:], axis=1)
    angle = 2.0 * np.arctan2(s, q[:, 0])
    axis = np.where((s > 1e-12)[:, None], q[:, 1:] / np.maximum(s, 1e-300)[:, None], [0.0, 1.0, 0.0])
    return np.column_stack([angle, axis])


def basis_matrix(mode, location, rotation, scale):
    """mathutils 4x4 T(location) R(rotation given in ``mode``) S(scale)."""
    return Matrix.LocRotScale(location, rotation_quaternion_of(mode, rotation), scale)


def rotation_quaternion_of(mode, values):
    """Quaternion (w, x, y, z) of a rotation given in ``mode`` with the values of that mode's channel."""
    if mode == "QUATERNION":
        q = Quaternion(values)
        return q.normalized() if q.magnitude > 0.0 else Quaternion()
    if mode == "AXIS_ANGLE":
        return Quaternion(values[1:], values[0])
    return Euler(values, mode).to_quaternion()


_EULER_AXES = {"X": 0, "Y": 1, "Z": 2}
_FLT_EPSILON = 1.1920929e-07


def frame_rows(values, count):
    """(count, k) float array of a channel's values: a tuple of numbers and (count,) arrays (the animated
    components), or an array."""
    if isinstance(values, np.ndarray):
        return np.broadcast_to(values.astype(np.float64), (count, values.shape[-1]))
    return np.column_stack([np.broadcast_to(np.asarray(v, dtype=np.float64), (count,)) for v in values])


def quaternions_of(mode, values):
    """(N,4) unit quaternions of (N,k) values of the rotation channel of ``mode`` (``rotation_quaternion_of``
    for many rows)."""
    values = np.asarray(values, dtype=np.float64)
    if mode == "QUATERNION":
        length = np.linalg.norm(values, axis=1, keepdims=True)
        return np.where(length > 0.0, values / np.maximum(length, 1e-300), [1.0, 0.0, 0.0, 0.0])
    if mode == "AXIS_ANGLE":
        length = np.linalg.norm(values[:, 1:], axis=1, keepdims=True)
        half = 0.5 * values[:, :1]
        q = np.column_stack([np.cos(half), np.sin(half) * values[:, 1:] / np.maximum(length, 1e-300)])
        return np.where(length > 0.0, q, [1.0, 0.0, 0.0, 0.0])
    q = np.tile([1.0, 0.0, 0.0, 0.0], (len(values), 1))
    for axis in (_EULER_AXES[a] for a in mode):  # the first axis of the order turns first
        half = 0.5 * values[:, axis]
        turn = np.zeros((len(values), 4))
        turn[:, 0] = np.cos(half)
        turn[:, axis + 1] = np.sin(half)
        q = quat_multiply(turn, q)
    return q


def basis_matrices(count, mode, location, rotation, scale):
    """(count,4,4) numpy T(location) R(rotation given in ``mode``) S(scale) (``basis_matrix`` for many
    frames); each value a tuple of numbers and (count,) arrays."""
    q = quaternions_of(mode, frame_rows(rotation, count))
    m = np.zeros((count, 4, 4))
    m[:, :3, :3] = quat_matrix(q) * frame_rows(scale, count)[:, None, :]
    m[:, :3, 3] = frame_rows(location, count)
    m[:, 3, 3] = 1.0
    return m


def matrix_quaternions(rotations):
    """(N,4) quaternions (w >= 0) of (N,3,3) rotations, columns normalised first and a mirror taken out
    (``Matrix.to_quaternion``)."""
    r = rotations / np.maximum(np.linalg.norm(rotations, axis=1, keepdims=True), 1e-300)
    r = np.where((np.linalg.det(r) < 0.0)[:, None, None], -r, r)
    # Shepperd: of the four ways to read a quaternion off the matrix, the one with the largest term is stable.
    t = np.stack([1.0 + r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2], 1.0 + r[:, 0, 0] - r[:, 1, 1] - r[:, 2, 2],
                  1.0 - r[:, 0, 0] + r[:, 1, 1] - r[:, 2, 2], 1.0 - r[:, 0, 0] - r[:, 1, 1] + r[:, 2, 2]], axis=1)
    d0, d1, d2 = r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]
    s01, s02, s12 = r[:, 1, 0] + r[:, 0, 1], r[:, 0, 2] + r[:, 2, 0], r[:, 2, 1] + r[:, 1, 2]
    ways = np.stack([np.column_stack([t[:, 0], d0, d1, d2]), np.column_stack([d0, t[:, 1], s01, s02]),
                     np.column_stack([d1, s01, t[:, 2], s12]), np.column_stack([d2, s02, s12, t[:, 3]])], axis=1)
    q = ways[np.arange(len(r)), np.argmax(t, axis=1)]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return np.where(q[:, :1] < 0.0, -q, q)


def euler_of(quaternions, mode):
    """(N,3) Euler angles of order ``mode`` of (N,4) quaternions, as ``Quaternion.to_euler(mode)`` picks them:
    of the two solutions, the one with the smaller sum of absolute angles."""
    q = np.asarray(quaternions, dtype=np.float64)
    r = quat_matrix(q / np.linalg.norm(q, axis=1, keepdims=True))
    i, j, k = (_EULER_AXES[a] for a in mode)
    cy = np.hypot(r[:, i, i], r[:, j, i])
    first = np.empty((len(q), 3))
    second = np.empty((len(q), 3))
    first[:, i] = np.arctan2(r[:, k, j], r[:, k, k])
    first[:, j] = np.arctan2(-r[:, k, i], cy)
    first[:, k] = np.arctan2(r[:, j, i], r[:, i, i])
    second[:, i] = np.arctan2(-r[:, k, j], -r[:, k, k])
    second[:, j] = np.arctan2(-r[:, k, i], -cy)
    second[:, k] = np.arctan2(-r[:, j, i], -r[:, i, i])
    locked = cy <= 16.0 * _FLT_EPSILON  # gimbal lock: one solution, with the last angle 0
    if locked.any():
        first[locked, i] = np.arctan2(-r[locked, j, k], r[locked, j, j])
        first[locked, k] = 0.0
        second[locked] = first[locked]
    if (j - i) % 3 != 1:  # odd orders (XZY, YXZ, ZYX)
        first, second = -first, -second
    return np.where((np.abs(first).sum(axis=1) > np.abs(second).sum(axis=1))[:, None], second, first)


def rotation_values(quaternions, mode):
    """(N,k) values of the rotation channel of ``mode`` for (N,4) quaternions: what ``pose.ChainWriter.write`` and
    ``pose._write_channels`` put there."""
    q = np.asarray(quaternions, dtype=np.float64)
    if mode == "QUATERNION":
        return q
    if mode == "AXIS_ANGLE":
        return quat_axis_angle(q)
    return euler_of(q, mode)


def decompose_bases(bases, mode):
    """(location (N,3), rotation (N,k) in ``mode``, scale (N,3)) of (N,4,4) bases, split as ``pose._write_channels``
    splits one (``Matrix.decompose``: a mirror goes into the scale)."""
    m = np.asarray(bases, dtype=np.float64)
    scale = np.linalg.norm(m[:, :3, :3], axis=1)
    scale = np.where((np.linalg.det(m[:, :3, :3]) < 0.0)[:, None], -scale, scale)
    q = matrix_quaternions(m[:, :3, :3] / scale[:, None, :])
    return m[:, :3, 3].copy(), rotation_values(q, mode), scale
