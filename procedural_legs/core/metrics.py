"""Walk quality metrics from a sequence of ``WalkerState`` (pure numpy).

``measure(states, config=None, height_at=None)`` returns a ``WalkMetrics``; ``summary()`` gives a flat
dict of plain floats/ints for reports and asserts. ``height_at(xy (N,2)) -> (N,)`` is the ground height
(terrain objects have one; pass ``terrain.height_at``); without it penetration and landing errors are
not measured (reported as NaN). Units: metres; frames are the states' order.

- slide: how far a foot moves between two consecutive frames in which it is planted in both (the
  walker guarantees exactly 0); per foot maximum and total;
- penetration: depth of feet below the ground (max over frames and legs; 0 when never below);
- landing error: |foot z - ground z| on the frame a foot lands;
- airborne: legs in the air per frame; steps: lifts per leg over the sequence;
- stability margin: signed distance of the body origin's ground projection (xy) inside the convex
  support polygon of the planted feet (negative outside; with fewer than three feet, minus the
  distance to the segment or point they form; -inf with none);
- segment error: max |solved segment length - configured length| (needs ``config``);
- reach error: max distance from a solved chain tip to its foot (needs ``config``);
- stretch: per frame, the largest |planted foot - hip| / chain length (hip = solved joint 0; needs
  ``config``; NaN otherwise); ``overstretched_frames`` counts frames where it exceeds 1 (a planted foot
  its chain cannot reach), ``unsolved_planted`` the planted (leg, frame) pairs whose IK status is not
  SOLVED (tip off its foothold by more than the solver's tolerance).

``surface_heights(states, ground)``: the body's height above the nearest surface its feet stand on (a climbing
body's ride height, at concave and convex edges too; with ``ground``, a surface ends at its edge);
``ride_heights(states, ground)`` measures along the body's down.

``segment_crossings(states, config, ground)`` (separate: it casts rays) checks every leg segment, joint to
joint, against the environment: a ray from each joint to the next through the walker's ground query, a hit
short of the next joint is a crossing (the foot's own touch, within ``tolerance`` of the chain's end, is not).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .surface import surface_ends, surface_gaps


def convex_hull(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull (H,2) of points (N,2) (Andrew's monotone chain, collinear dropped)."""
    p = np.unique(np.asarray(points, dtype=float).reshape(-1, 2), axis=0)
    if len(p) <= 2:
        return p

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for q in p:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], q) <= 0:
            lower.pop()
        lower.append(q)
    for q in p[::-1]:
        while len(upper) >= 2 and cross(upper[-2], upper[-1], q) <= 0:
            upper.pop()
        upper.append(q)
    return np.array(lower[:-1] + upper[:-1])


def _segment_distance(c, a, b):
    ab = b - a
    t = np.clip(np.dot(c - a, ab) / max(np.dot(ab, ab), 1e-300), 0.0, 1.0)
    return float(np.linalg.norm(c - (a + t * ab)))


def stability_margin(feet_xy: np.ndarray, centre_xy: np.ndarray) -> float:
    """Signed distance of ``centre_xy`` inside the convex hull of ``feet_xy`` (negative outside)."""
    c = np.asarray(centre_xy, dtype=float)
    hull = convex_hull(feet_xy)
    if len(hull) == 0:
        return -np.inf
    if len(hull) == 1:
        return -float(np.linalg.norm(c - hull[0]))
    if len(hull) == 2:
        return -_segment_distance(c, hull[0], hull[1])
    a = hull
    b = np.roll(hull, -1, axis=0)
    e = b - a
    cr = e[:, 0] * (c[1] - a[:, 1]) - e[:, 1] * (c[0] - a[:, 0])
    signed = cr / np.linalg.norm(e, axis=1)  # > 0 on the inner side of each ccw edge
    if (signed >= 0).all():
        return float(signed.min())
    return -min(_segment_distance(c, a[i], b[i]) for i in range(len(a)))


@dataclass(frozen=True)
class WalkMetrics:
    frames: int
    legs: int
    slide_max: np.ndarray  # (L,) m
    slide_total: np.ndarray  # (L,) m
    penetration: np.ndarray  # (F,) deepest foot below ground per frame (0 if none), NaN if unmeasured
    landing_error: float  # max |z - ground| at touchdown, NaN if unmeasured or no landing
    airborne: np.ndarray  # (F,) legs in the air
    steps: np.ndarray  # (L,) lifts over the sequence
    stability: np.ndarray  # (F,) signed margin, m
    segment_error: float  # max |length error|, m (NaN without config)
    reach_error: float  # max tip-to-foot distance, m (NaN without config)
    landings: int
    stretch: np.ndarray | None = None  # (F,) max planted |foot - hip| / length (NaN without config)
    unsolved_planted: int = 0  # planted (leg, frame) pairs with an IK status other than SOLVED

    def summary(self) -> dict:
        steps = self.steps
        return {
            "frames": int(self.frames),
            "legs": int(self.legs),
            "slide_max": float(self.slide_max.max()) if self.legs else 0.0,
            "slide_total": float(self.slide_total.sum()),
            "penetration_max": float(np.max(self.penetration)) if self.frames else 0.0,
            "landing_error_max": float(self.landing_error),
            "landings": int(self.landings),
            "airborne_max": int(self.airborne.max()) if self.frames else 0,
            "airborne_mean": float(self.airborne.mean()) if self.frames else 0.0,
            "all_legs_up_frames": int((self.airborne >= self.legs).sum()) if self.legs else 0,
            "steps_total": int(steps.sum()),
            "steps_min": int(steps.min()) if self.legs else 0,
            "steps_max": int(steps.max()) if self.legs else 0,
            "stability_min": float(self.stability.min()) if self.frames else 0.0,
            "stability_mean": float(np.mean(self.stability[np.isfinite(self.stability)]))
            if np.isfinite(self.stability).any() else float("-inf"),
            "unstable_frames": int((self.stability < 0).sum()),
            "segment_error_max": float(self.segment_error),
            "reach_error_max": float(self.reach_error),
            "stretch_max": float(np.nanmax(self.stretch)) if self.stretch is not None and self.frames
            and np.isfinite(self.stretch).any() else float("nan"),
            "overstretched_frames": int((self.stretch > 1.0 + 1e-9).sum()) if self.stretch is not None else 0,
            "unsolved_planted": int(self.unsolved_planted),
        }


def measure(states, config=None, height_at=None) -> WalkMetrics:
    """Metrics over ``states`` (a list of WalkerState, in frame order)."""
    if height_at is not None and not callable(height_at):
        raise TypeError("height_at must be callable")
    if height_at is not None and hasattr(height_at, "height_at"):
        height_at = height_at.height_at
    f = len(states)
    feet = np.array([s.feet for s in states])  # (F,L,3)
    planted = np.array([s.progress >= 1.0 for s in states])  # (F,L)
    legs = feet.shape[1] if f else 0
    both = planted[1:] & planted[:-1]
    moved = np.linalg.norm(feet[1:] - feet[:-1], axis=2) if f > 1 else np.zeros((0, legs))
    slide = np.where(both, moved, 0.0)
    slide_max = slide.max(axis=0) if f > 1 else np.zeros(legs)
    slide_total = slide.sum(axis=0) if f > 1 else np.zeros(legs)

    landed = (~planted[:-1]) & planted[1:] if f > 1 else np.zeros((0, legs), bool)
    if height_at is not None and f:
        ground = np.asarray(height_at(feet[..., :2].reshape(-1, 2)), dtype=float).reshape(f, legs)
        depth = np.where(np.isfinite(ground), ground - feet[..., 2], 0.0)
        penetration = np.maximum(depth.max(axis=1), 0.0)
        err = np.abs(feet[1:, :, 2] - ground[1:])
        err = np.where(landed & np.isfinite(ground[1:]), err, 0.0)
        landing_error = float(err.max()) if landed.any() else 0.0
    else:
        penetration = np.full(f, np.nan)
        landing_error = float("nan")

    airborne = (~planted).sum(axis=1)
    steps = (states[-1].steps - states[0].steps) if f else np.zeros(0, np.int64)
    stability = np.array([stability_margin(s.feet[s.progress >= 1.0, :2], s.body_matrix[:2, 3]) for s in states])

    seg_err = float("nan")
    reach_err = float("nan")
    stretch = np.full(f, np.nan)
    unsolved = int(sum(int((s.planted & (s.ik_status != 0)).sum()) for s in states))
    if config is not None and f:
        joints = np.array([s.joints for s in states])  # (F,L,J,3)
        seg = np.linalg.norm(np.diff(joints, axis=2), axis=3)  # (F,L,J-1)
        real = np.arange(seg.shape[2])[None, :] < (np.asarray(config.joint_counts)[:, None] - 1)
        seg_err = float(np.max(np.abs(seg - config.lengths)[:, real])) if real.any() else 0.0
        tips = joints[:, np.arange(legs), np.asarray(config.joint_counts) - 1]
        reach_err = float(np.linalg.norm(tips - feet, axis=2).max())
        total = np.asarray(config.total_length, dtype=float)
        ratio = np.linalg.norm(feet - joints[:, :, 0], axis=2) / np.maximum(total, 1e-300)
        ratio = np.where(planted, ratio, -np.inf).max(axis=1)
        stretch = np.where(np.isfinite(ratio), ratio, 0.0)
    return WalkMetrics(f, legs, slide_max, slide_total, penetration, landing_error, airborne, steps,
                       stability, seg_err, reach_err, int(landed.sum()), stretch, unsolved)


SEGMENT_TOLERANCE = 1e-3  # m: a hit this close to the chain's end is the foot touching its surface


def segment_crossings(states, config, ground, tolerance: float = SEGMENT_TOLERANCE) -> np.ndarray:
    """(F,L) bool: leg ``l``'s chain crosses the environment on frame ``f``: a ray cast through ``ground`` (the
    walker's ground query) from a joint toward the next one hits a surface before it (on the chain's last
    segment: more than ``tolerance`` before the chain's end, where the foot touches its surface; nor a hit within
    ``tolerance`` of the state's foot, its foothold: a chain's tip off its foot is the IK's error). One ground call
    for every segment of every frame; states need their ``joints``."""
    f = len(states)
    legs = config.legs
    if not f or not legs:
        return np.zeros((f, legs), bool)
    joints = np.array([s.joints for s in states], dtype=float)  # (F,L,J,3)
    a, b = joints[:, :, :-1], joints[:, :, 1:]
    seg = b - a
    length = np.linalg.norm(seg, axis=3)  # (F,L,J-1)
    counts = np.asarray(config.joint_counts)
    real = np.arange(seg.shape[2])[None, :] < (counts[:, None] - 1)  # (L,J-1)
    last = np.arange(seg.shape[2])[None, :] == (counts[:, None] - 2)
    use = real[None] & (length > 1e-12)
    o, d, n = a[use], seg[use], length[use]
    reach = n - np.where(np.broadcast_to(last[None], use.shape)[use], tolerance, 0.0)
    out = np.zeros(use.shape, bool)
    keep = reach > 0.0
    if keep.any():
        o, d, n, reach = o[keep], d[keep], n[keep], reach[keep]
        hit, pts, _ = ground(o, d / n[:, None], float(n.max()))
        hit = np.asarray(hit, dtype=bool)
        along = np.einsum("ij,ij->i", np.asarray(pts, dtype=float) - o, d / n[:, None])
        rows = np.flatnonzero(use.ravel())[keep]
        feet = np.broadcast_to(np.array([s.feet for s in states], dtype=float)[:, :, None], seg.shape)[use][keep]
        touch = np.linalg.norm(np.asarray(pts, dtype=float) - feet, axis=1) <= tolerance  # on the foothold itself
        out.ravel()[rows] = hit & (along < reach) & ~touch
    return out.any(axis=2)


def ride_heights(states, ground, distance: float = 5.0) -> np.ndarray:
    """(F,) per state: how far the surface lies under the body's origin along its down (its body matrix's -z),
    through the walker's ground query, up to ``distance``; NaN where nothing is hit."""
    if not len(states):
        return np.zeros(0)
    bodies = np.array([s.body_matrix for s in states], dtype=float)
    origins = bodies[:, :3, 3]
    down = -bodies[:, :3, 2] / np.linalg.norm(bodies[:, :3, 2], axis=1)[:, None]
    hit, pts, _ = ground(origins, down, float(distance))
    return np.where(np.asarray(hit, dtype=bool), np.linalg.norm(np.asarray(pts, dtype=float) - origins, axis=1),
                    np.nan)


def surface_heights(states, ground=None, slack: float = 0.03) -> np.ndarray:
    """(F,) per state: how high the body's origin is above the nearest of the surfaces its feet stand on or step onto
    (every leg's foothold: a planted foot's, a foot in the air's swing target, with their normals), by
    ``surface.surface_gaps``: each foothold's plane, the distance along its normal; on one surface, its ride height
    over it; at a concave edge, standing on floor and wall, the nearer of the two; over a convex edge, the top of a
    box and its face, the distance to the edge or to the top. With ``ground`` (the walker's ground query) a surface
    ends where it does (``surface.surface_ends``: rays along its normal): a body past a box's top, stepping down to
    the floor, is as far from the top as from its edge. This is the walk's own rule (``surface.turn``). Without it:
    no rays, every foothold's plane unbounded. ``slack`` (m): how far a foothold lies behind another's plane before
    they make a convex edge."""
    out = np.full(len(states), np.nan)
    for i, s in enumerate(states):
        if len(s.swing_target):
            origin = np.asarray(s.body_matrix, dtype=float)[:3, 3]
            ends = None if ground is None else surface_ends(origin, s.swing_target, s.normals, ground, slack)
            out[i] = surface_gaps(origin, s.swing_target, s.normals, slack, ends)[0].min()
    return out
