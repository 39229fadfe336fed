"""Small helpers on 4x4 rigid transforms, 3x3 rotations and rotation vectors (pure numpy).

Conventions used by the whole core:

- world is right-handed, +Z is up (gravity points along -Z);
- a 4x4 matrix ``m`` maps body space to world: ``world = m[:3, :3] @ body + m[:3, 3]``
  (column vectors, the same layout as Blender's ``Matrix`` / ``matrix_world``);
- a rotation vector is ``axis * angle`` (radians);
- quaternions are ``(w, x, y, z)`` like mathutils.
"""

from __future__ import annotations

import numpy as np

UP = np.array([0.0, 0.0, 1.0])
_EPS = 1e-12


def identity() -> np.ndarray:
    return np.eye(4)


def compose(rotation: np.ndarray | None = None, translation: np.ndarray | None = None) -> np.ndarray:
    """4x4 matrix from a (3,3) rotation and a (3,) translation (either may be None)."""
    m = np.eye(4)
    if rotation is not None:
        m[:3, :3] = rotation
    if translation is not None:
        m[:3, 3] = translation
    return m


def translation(t) -> np.ndarray:
    return compose(None, np.asarray(t, dtype=float))


def apply(m: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Transform points (..., 3) by a 4x4 matrix (rotation + translation)."""
    p = np.asarray(points, dtype=float)
    return p @ m[:3, :3].T + m[:3, 3]


def apply_vectors(m: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """Rotate direction vectors (..., 3) by a 4x4 (or 3x3) matrix, without translation."""
    v = np.asarray(vectors, dtype=float)
    return v @ m[:3, :3].T


def inverse_rigid(m: np.ndarray) -> np.ndarray:
    """Inverse of a rigid (rotation + translation) 4x4 matrix."""
    r = m[:3, :3].T
    return compose(r, -r @ m[:3, 3])


def axis_angle(axis, angle: float) -> np.ndarray:
    """(3,3) rotation of ``angle`` radians about ``axis`` (need not be unit; zero axis -> identity)."""
    a = np.asarray(axis, dtype=float)
    n = float(np.linalg.norm(a))
    if n < _EPS or angle == 0.0:
        return np.eye(3)
    return rotation_from_vector(a * (angle / n))


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def rotation_from_vector(rotvec) -> np.ndarray:
    """(3,3) rotation from a rotation vector (axis * angle), Rodrigues' formula. Zero -> exact identity."""
    v = np.asarray(rotvec, dtype=float)
    theta = float(np.linalg.norm(v))
    if theta < _EPS:
        if theta == 0.0:
            return np.eye(3)
        return np.eye(3) + _skew(v)  # first order, keeps tiny rotations continuous
    k = _skew(v / theta)
    return np.eye(3) + np.sin(theta) * k + (1.0 - np.cos(theta)) * (k @ k)


def rotation_to_vector(r: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle, angle in [0, pi]) of a (3,3) rotation matrix."""
    r = np.asarray(r, dtype=float)[:3, :3]
    cos_t = np.clip((np.trace(r) - 1.0) * 0.5, -1.0, 1.0)
    theta = float(np.arccos(cos_t))
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    if theta < 1e-7:
        return 0.5 * w
    if np.pi - theta < 1e-5:
        # near pi: axis from the symmetric part
        b = (r + np.eye(3)) * 0.5
        i = int(np.argmax(np.diag(b)))
        axis = b[:, i] / np.sqrt(max(b[i, i], _EPS))
        if w @ axis < 0.0:
            axis = -axis
        return axis / np.linalg.norm(axis) * theta
    return w * (theta / (2.0 * np.sin(theta)))


def _unit_pair(a, b) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Directions ``a`` and ``b`` as unit vectors (zero stays zero) and their cross product a x b."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    a = a / max(np.linalg.norm(a), _EPS)
    b = b / max(np.linalg.norm(b), _EPS)
    return a, b, np.cross(a, b)


def rotation_between(a, b) -> np.ndarray:
    """Smallest (3,3) rotation taking direction ``a`` onto direction ``b``."""
    a, b, c = _unit_pair(a, b)
    s = float(np.linalg.norm(c))
    d = float(np.clip(a @ b, -1.0, 1.0))
    if s < 1e-12:
        if d > 0.0:
            return np.eye(3)
        # opposite: rotate pi about any axis perpendicular to a
        perp = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(perp) < 1e-6:
            perp = np.cross(a, [0.0, 1.0, 0.0])
        return axis_angle(perp, np.pi)
    return rotation_from_vector(c / s * np.arctan2(s, d))


def rotvec_between(a, b) -> np.ndarray:
    """Rotation vector of the smallest rotation taking direction ``a`` onto ``b``."""
    a, b, c = _unit_pair(a, b)
    s = float(np.sqrt(c @ c))
    d = float(a @ b)
    if s < 1e-9:
        if d > 0.0:
            return c  # tiny (or zero) rotation: first order
        return rotation_to_vector(rotation_between(a, b))
    return c * (np.arctan2(s, d) / s)


def yaw(m: np.ndarray, forward=(0.0, 1.0, 0.0)) -> float:
    """Heading angle (radians, about world +Z) of the body's ``forward`` axis; 0 when it points along +Y
    for the default forward, counter-clockwise positive."""
    f = np.asarray(m, dtype=float)[:3, :3] @ np.asarray(forward, dtype=float)
    f0 = np.asarray(forward, dtype=float)
    return float(np.arctan2(f[1], f[0]) - np.arctan2(f0[1], f0[0]))


def yaw_matrix(angle: float) -> np.ndarray:
    """(3,3) rotation of ``angle`` about world +Z."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def body_velocity(previous: np.ndarray, current: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Finite-difference world linear velocity (3,) of the origin and angular velocity (3,) (rad/s)
    between two 4x4 body matrices ``dt`` seconds apart (backward difference)."""
    if dt <= 0.0:
        return np.zeros(3), np.zeros(3)
    v = (current[:3, 3] - previous[:3, 3]) / dt
    dr = current[:3, :3] @ previous[:3, :3].T
    w = rotation_to_vector(dr) / dt
    return v, w


def body_velocities(previous: np.ndarray, matrices: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``body_velocity`` of each of the (F,4,4) ``matrices`` from the one before it (the first from
    ``previous``), as (F,3) linear and (F,3) angular velocities, bit-identical to calling it frame by frame
    (``rotation_to_vector``'s operations in the same order, row-wise; angles near pi take it itself)."""
    mats = np.asarray(matrices, dtype=float)
    prev = np.empty_like(mats)
    if len(mats):
        prev[0] = previous
        prev[1:] = mats[:-1]
    return velocities_between(prev, mats, dt)


def velocities_between(previous: np.ndarray, matrices: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``body_velocity`` of each (F,4,4) ``matrices[i]`` from ``previous[i]`` (pairs side by side, e.g. many rigs'
    last and next body), as (F,3) linear and (F,3) angular velocities, bit-identical to it pair by pair."""
    mats = np.asarray(matrices, dtype=float)
    prev = np.asarray(previous, dtype=float)
    f = len(mats)
    if dt <= 0.0 or f == 0:
        return np.zeros((f, 3)), np.zeros((f, 3))
    v = (mats[:, :3, 3] - prev[:, :3, 3]) / dt
    dr = mats[:, :3, :3] @ prev[:, :3, :3].transpose(0, 2, 1)  # numpy multiplies each 3x3 pair as ``@`` does
    cos_t = np.clip((dr[:, 0, 0] + dr[:, 1, 1] + dr[:, 2, 2] - 1.0) * 0.5, -1.0, 1.0)
    theta = np.arccos(cos_t)
    axis = np.stack([dr[:, 2, 1] - dr[:, 1, 2], dr[:, 0, 2] - dr[:, 2, 0], dr[:, 1, 0] - dr[:, 0, 1]], axis=1)
    still = theta < 1e-7  # rotation_to_vector's branches, row by row
    with np.errstate(all="ignore"):
        w = np.where(still[:, None], 0.5 * axis, axis * (theta / (2.0 * np.sin(theta)))[:, None])
    for i in np.flatnonzero(~still & (np.pi - theta < 1e-5)):  # near pi: rare, its own branch
        w[i] = rotation_to_vector(dr[i])
    return v, w / dt


# -- quaternions (w, x, y, z) -------------------------------------------------------------------------

def quat_from_matrix(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) with w >= 0 from a rotation matrix."""
    v = rotation_to_vector(r)
    return quat_from_vector(v)


def quat_from_vector(rotvec) -> np.ndarray:
    v = np.asarray(rotvec, dtype=float)
    theta = float(np.linalg.norm(v))
    if theta < _EPS:
        q = np.array([1.0, 0.5 * v[0], 0.5 * v[1], 0.5 * v[2]])
        return q / np.linalg.norm(q)
    s = np.sin(0.5 * theta) / theta
    return np.array([np.cos(0.5 * theta), v[0] * s, v[1] * s, v[2] * s])


def matrix_from_quat(q) -> np.ndarray:
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def quat_multiply(a, b) -> np.ndarray:
    """Hamilton products a b of quaternions (..., 4) (w, x, y, z), broadcasting."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b over the last axis (broadcasting, e.g. (3,) x (N,3)); np.cross's argument handling costs
    tens of microseconds per call, this a few."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    out = np.empty(a.shape if a.shape == b.shape else np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def horizontal(v: np.ndarray) -> np.ndarray:
    """Copy of vectors (..., 3) with the world Z component zeroed."""
    h = np.array(v, dtype=float, copy=True)
    h[..., 2] = 0.0
    return h


def normalize(v: np.ndarray, eps: float = 1e-12) -> np.ndarray:
    """Row-wise unit vectors; rows shorter than eps become zero (never NaN)."""
    v = np.asarray(v, dtype=float)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(n > eps, v / np.maximum(n, eps), 0.0)


def memo(frozen, name, build):
    """``build()`` computed once per frozen dataclass instance and kept on it under ``name`` (its fields never
    change, so what is derived from them is valid as long as the instance lives)."""
    value = frozen.__dict__.get(name)
    if value is None:
        value = build()
        object.__setattr__(frozen, name, value)
    return value
