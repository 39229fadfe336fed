"""Surface modes (pure numpy): whether a rig's up is the world's (GROUND) or the surface's under its feet (CLIMB).

GROUND (the default) is the walk as it always was: gravity along world -Z, rays straight down, the slope limit
against world +Z. CLIMB walks on any surface the legs reach (floor, wall, ceiling) by walking in the rig's own
*surface frame*: a rigid transform ``frame`` (4,4, world from frame, carried in ``WalkerState.surface``) under
which the surface the rig stands on lies level. Each frame of a climbing rig:

1. the state is read in the surface frame (``in_frame``) and the ground is queried through it
   (``FrameGround``): every rule of the ground walk (rays along the frame's down, the slope limit against its
   up, walls, ledges, swing clearance, the body's height and tilt from the planted feet, the IK's upward bias)
   then holds against the surface, on top of the user's animated motion, which is the motion in that frame;
2. the foothold search also casts from the hip toward each aim (``walker._footholds_gen``): a surface in
   between (a wall ahead, the ceiling above once on the wall) is taken where the ray hits it, when the slope
   limit (against the frame's up: set it above 90 degrees to climb a wall from the floor) and the reach allow;
   each foothold keeps its normal, and a foot swings along the sum of the normals of the surface it leaves and
   the one it lands on (``swing_up``: away from both);
3. after the step, the frame turns toward the surface under the feet (``turn``): the unit mean of the planted
   feet's normals and the normal of the plane through them, about the body's origin, smoothed with the body's
   time constant; the body keeps its ride height through the ground rules (``body.settle``) in the new frame.

The state handed out is in the world (``in_frame`` with the frame); planted feet keep their world positions
bit for bit. Nothing here sees bpy.
"""

from __future__ import annotations

import math

import numpy as np

from .transforms import apply, apply_vectors, compose, inverse_rigid, rotation_from_vector

GROUND = "GROUND"
CLIMB = "CLIMB"
SURFACES = (GROUND, CLIMB)

# the positional fields of a walker state: points (transformed with translation) and directions (rotated only)
POINT_FIELDS = ("feet", "swing_start", "swing_target", "joints")
VECTOR_FIELDS = ("normals", "swing_up")


def check_surface(mode: str) -> str:
    mode = str(mode).upper()
    if mode not in SURFACES:
        raise ValueError(f"surface must be one of {SURFACES}, got {mode!r}")
    return mode


class FrameGround:
    """The walker's ground query seen from a surface frame: rays in frame coordinates are cast in the world
    through ``ground`` and their hits returned in frame coordinates."""

    def __init__(self, ground, frame: np.ndarray):
        self.ground = ground
        self.frame = np.asarray(frame, dtype=float)
        self.inverse = inverse_rigid(self.frame)

    def __call__(self, origins, directions, max_distance):
        o = apply(self.frame, np.asarray(origins, dtype=float))
        d = apply_vectors(self.frame, np.asarray(directions, dtype=float))
        hit, pts, nrm = self.ground(o, d, max_distance)
        hit = np.asarray(hit, dtype=bool)
        pts = np.where(hit[:, None], apply(self.inverse, np.asarray(pts, dtype=float)), 0.0)
        nrm = np.where(hit[:, None], apply_vectors(self.inverse, np.asarray(nrm, dtype=float)), 0.0)
        return hit, pts, nrm


def moved_fields(state, m: np.ndarray) -> dict:
    """The positional fields of walker state ``state`` transformed by rigid ``m`` (4,4), as a dict of new
    read-only arrays (fields that are None stay out): points, directions, the body matrix and the feet's
    frames."""
    out = {}
    for name in POINT_FIELDS:
        value = getattr(state, name)
        if value is not None:
            out[name] = apply(m, value)
    for name in VECTOR_FIELDS:
        value = getattr(state, name)
        if value is not None:
            out[name] = apply_vectors(m, value)
    out["body_matrix"] = m @ np.asarray(state.body_matrix, dtype=float)
    if state.foot_frames is not None:
        out["foot_frames"] = np.einsum("ij,lkjm->lkim", m[:3, :3], state.foot_frames)
    for value in out.values():
        value.setflags(write=False)
    return out


def swing_up(leaving: np.ndarray, landing: np.ndarray) -> np.ndarray:
    """(N,3) unit directions a swing rises along: away from the surface the foot leaves and the one it lands
    on (the sum of their unit normals; the landing normal where they are opposite)."""
    s = np.asarray(leaving, dtype=float) + np.asarray(landing, dtype=float)
    n = np.linalg.norm(s, axis=-1, keepdims=True)
    return np.where(n > 1e-6, s / np.maximum(n, 1e-300), landing)


def surface_normal(feet: np.ndarray, normals: np.ndarray) -> np.ndarray | None:
    """The unit normal of the surface under planted ``feet`` (N,3) with ``normals`` (N,3): the mean of their
    normals plus the normal of the plane through them (least squares, turned to the mean's side) when they
    span one. None without feet."""
    if not len(feet):
        return None
    mean = np.asarray(normals, dtype=float).sum(axis=0)
    size = float(np.linalg.norm(mean))
    if size < 1e-9:
        return None
    mean = mean / size
    p = np.asarray(feet, dtype=float)
    if len(p) >= 3:
        q = p - p.mean(axis=0)
        _, sv, vt = np.linalg.svd(q, full_matrices=False)
        if sv[1] > 1e-6 * max(sv[0], 1e-300):
            plane = vt[-1] * (1.0 if vt[-1] @ mean >= 0.0 else -1.0)
            both = mean + plane
            size = float(np.linalg.norm(both))
            if size > 1e-9:
                return both / size
    return mean


def turn(body: np.ndarray, target_up: np.ndarray | None, dt: float, time_constant: float) -> np.ndarray:
    """(4,4) rigid turn about the body's origin that brings its up (``body``'s z axis) toward ``target_up``
    by the share ``1 - exp(-dt / time_constant)`` of the angle between them (all of it with no time
    constant); identity without a target."""
    if target_up is None:
        return np.eye(4)
    up = body[:3, 2] / np.linalg.norm(body[:3, 2])
    axis = np.cross(up, target_up)
    s = float(np.linalg.norm(axis))
    c = float(up @ target_up)
    angle = math.atan2(s, c)
    if angle < 1e-12:
        return np.eye(4)
    if s < 1e-12:  # opposite: about the body's forward axis
        axis, s = body[:3, 1] / np.linalg.norm(body[:3, 1]), 1.0
    share = 1.0 if time_constant <= 0.0 else 1.0 - math.exp(-dt / time_constant)
    r = rotation_from_vector(axis / s * angle * share)
    pivot = body[:3, 3]
    return compose(r, pivot - r @ pivot)
