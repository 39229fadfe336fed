"""Surface modes (pure numpy): whether a rig's up is the world's (GROUND) or the surface's under its feet (CLIMB).

GROUND (the default) is the walk as it always was: gravity along world -Z, rays straight down, the slope limit
against world +Z. CLIMB walks on any surface the legs reach (floor, wall, ceiling) by walking in the rig's own
*surface frame*: a rigid transform ``frame`` (4,4, world from frame, carried in ``WalkerState.surface``) under
which the surface the rig stands on lies level. Each frame of a climbing rig:

1. the state is read in the surface frame (``in_frame``) and the ground is queried through it
   (``FrameGround``): every rule of the ground walk (rays along the frame's down, the slope limit against its
   up, walls, ledges, swing clearance, the body's height and tilt from the planted feet, the IK's upward bias)
   then holds against the surface, on top of the user's animated motion, which is the motion in that frame;
2. the foothold search also casts from the hip toward each aim (``footholds._footholds_gen``): a surface in
   between (a wall ahead, the ceiling above once on the wall) is taken where the ray hits it, when the slope
   limit (against the frame's up: set it above 90 degrees to climb a wall from the floor) and the reach allow;
   each foothold keeps its normal, and a foot swings along the sum of the normals of the surface it leaves and
   the one it lands on (``swing_up``: away from both);
3. the chains are solved with their knees bent toward ``knee_poles``: away from the surface under each foot and
   the body's (at a concave edge a front leg on the wall ahead bends its knee back off the wall);
4. after the step, the frame turns toward the surface under the footholds (``turn``; planted feet and swing
   targets: the unit mean of their normals and the normal of the plane through them) about the animated body's
   origin and moves that surface to the animated body's ride height under it (its height over its rest points),
   smoothed with the body's time constant, the nearest foothold's surface no farther than 1.1 and none nearer
   than 0.85 of that height (``surface_gaps``: a surface's plane, or over a convex edge the solid of the two,
   a box's top and face; a surface ends where a ray along its normal stops meeting it, ``surface_ends``: past a box's
   top, stepping down to the floor, the top's distance is the one to its edge); a surface too near (a wall or a
   box's face ahead) is the height kept that frame, not the plane's. The body's height and tilt are the frame's
   alone (the ground rules' height and tilt weights, ``body.settle``, are 0 for a climbing rig: two rules for one
   height fight at an edge; nor does its foothold search count on the body coming down for a foothold below it). A
   swing between two surfaces across a convex edge rises high enough to pass outside it (``convex_apex``).

The state handed out is in the world (``in_frame`` with the frame); planted feet keep their world positions
bit for bit. Nothing here sees bpy.
"""

from __future__ import annotations

import math

import numpy as np

from . import swing as swing_mod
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


def knee_poles(roots: np.ndarray, feet: np.ndarray, normals: np.ndarray, up: np.ndarray,
               pole: np.ndarray | None = None) -> np.ndarray:
    """(L,3) the points a climbing rig's knees bend toward (``fabrik.solve``'s pole): away from the surface under each
    foot and the body's own, the middle of hip ``roots`` (L,3) and foot ``feet`` (L,3) moved by their distance along
    the unit sum of the foothold's normal ``normals`` (L,3) and the body's ``up`` ((3,) or (L,3)); on the body's
    surface that is straight up from the leg, so its knees stay where the upward bias bends them; at a concave edge
    (a front foot on the wall ahead) the knees turn back off the wall. A hip behind its foot's surface (a foot on a
    box's face under its top edge, the body over the top): along that normal alone, round the edge. Rows of ``pole``
    that are finite (a leg's own pole) are kept."""
    roots = np.asarray(roots, dtype=float)
    feet = np.asarray(feet, dtype=float)
    normals = np.asarray(normals, dtype=float)
    way = swing_up(np.broadcast_to(np.asarray(up, dtype=float), roots.shape), normals)
    # a hip behind its foot's surface (the foot on a box's face under its top edge, the body over the top): the knee
    # bends straight out of that surface, round the edge
    behind = np.einsum("ij,ij->i", roots - feet, normals) < 0.0
    way = np.where(behind[:, None], normals, way)
    span = np.sqrt(np.einsum("ij,ij->i", feet - roots, feet - roots))
    out = 0.5 * (roots + feet) + way * span[:, None]
    if pole is not None:
        own = np.isfinite(pole).all(axis=1)
        out = np.where(own[:, None], pole, out)
    return out


def convex_apex(start: np.ndarray, target: np.ndarray, leaving: np.ndarray, landing: np.ndarray, up: np.ndarray,
                codes: np.ndarray, margin: float, slack: float, samples: int = 16) -> np.ndarray:
    """(N,) the apex (m, along ``up`` (N,3): ``swing_up``) a swing from ``start`` (N,3) on a surface with normal
    ``leaving`` (N,3) to ``target`` (N,3) on one with normal ``landing`` (N,3) needs to pass ``margin`` outside a
    convex edge between them (each foothold more than ``slack`` behind the other's plane: from a box's face over its
    top edge, or from the top down its far face; the straight segment between them runs through the box): at
    ``samples`` points of the path (``swing.point``'s travel and arc for the curve ``codes`` (N,)) the foot is in
    front of one of the two planes by ``margin``. 0 where the surfaces make no convex edge."""
    start, target = np.asarray(start, dtype=float), np.asarray(target, dtype=float)
    leaving, landing, up = (np.asarray(x, dtype=float) for x in (leaving, landing, up))
    a = -np.einsum("ij,ij->i", target - start, leaving)  # how far the target lies behind the surface left
    b = -np.einsum("ij,ij->i", start - target, landing)  # and the start behind the one landed on
    out = np.zeros(len(start))
    convex = (a > slack) & (b > slack)
    if not convex.any():
        return out
    params = swing_mod.sample_params(samples)
    t = swing_mod.travel(params)[None, :]  # (1,K)
    lift = swing_mod.arc(np.broadcast_to(params, (len(start), samples)), np.asarray(codes)[:, None])  # (N,K)
    ua = np.einsum("ij,ij->i", up, leaving)[:, None]
    ub = np.einsum("ij,ij->i", up, landing)[:, None]
    # in front of the surface left by margin: -t a + L lift ua >= margin; of the one landed on: -(1 - t) b + L lift ub
    need_a = np.where(ua > 1e-6, (margin + t * a[:, None]) / np.maximum(lift * ua, 1e-9), np.inf)
    need_b = np.where(ub > 1e-6, (margin + (1.0 - t) * b[:, None]) / np.maximum(lift * ub, 1e-9), np.inf)
    need = np.minimum(need_a, need_b).max(axis=1)
    return np.where(convex & np.isfinite(need), need, 0.0)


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


def surface_gaps(pivot: np.ndarray, points: np.ndarray, normals: np.ndarray, slack: float,
                 ends: np.ndarray | None = None) -> tuple:
    """How far ``pivot`` (3,) is from the surface under each foothold ``points`` (N,3) with ``normals`` (N,3), and the
    unit direction away from it: (gaps (N,), directions (N,3)). A foothold's surface is its plane, except across a
    convex edge: where two footholds on surfaces turned more than 20 degrees apart lie behind each other's planes by
    more than ``slack`` together (the top of a box and its face), the two are one solid, whose distance is the larger
    of the two planes' where the pivot is behind one of them (over the top, past the face's plane) and the distance to
    their edge where it is in front of both. At a concave edge (floor and wall: each foothold in front of the other's
    plane) each plane counts. ``ends`` (``surface_ends``' three arrays): where each foothold's surface ends toward the
    pivot (inf: under all of it), the edge's point and the way across it; past that edge (stepping from a box's top
    down to the floor beyond it) the surface's distance is the one to its edge line (across it, not along the line
    the edge was searched on: a foothold off to the side of the body sees the edge slantwise): the body goes round it
    and down."""
    pivot = np.asarray(pivot, dtype=float)
    points = np.asarray(points, dtype=float)
    normals = np.asarray(normals, dtype=float)
    gaps = np.einsum("ij,ij->i", pivot - points, normals)
    ways = normals.copy()
    behind, convex = _edges(points, normals, slack)
    plane = gaps.copy()
    for i in np.flatnonzero(convex.any(axis=1)):
        others = np.flatnonzero(convex[i])
        j = int(others[np.argmax(plane[others])])
        a, b = float(plane[i]), float(plane[j])
        if a > 0.0 and b > 0.0:  # in front of both: the edge
            way = a * normals[i] + b * normals[j]
            size = float(np.sqrt(way @ way))
            gaps[i], ways[i] = size, way / max(size, 1e-300)
        elif b > a:
            gaps[i], ways[i] = b, normals[j]
    if ends is not None:
        along, edges, out = ends
        for i in np.flatnonzero(np.isfinite(along)):
            foot = pivot - plane[i] * normals[i]  # the pivot's foot on the plane
            beyond = float((foot - edges[i]) @ out[i])  # how far past the edge, across it
            if beyond > 0.0:
                way = plane[i] * normals[i] + beyond * out[i]
                gaps[i] = float(np.sqrt(way @ way))
                ways[i] = way / max(gaps[i], 1e-300)
    return gaps, ways


def _edges(points: np.ndarray, normals: np.ndarray, slack: float) -> tuple:
    """``behind`` (N,N): [i, j] how far foothold j is over i's plane; ``convex`` (N,N): i and j make a convex edge
    (``surface_gaps``)."""
    behind = np.einsum("ijk,ik->ij", points[None, :, :] - points[:, None, :], normals)
    return behind, (behind + behind.T < -slack) & (normals @ normals.T < _TURNED)


def _toward(pivot, points, normals, behind, slack, i) -> tuple:
    """The middle of the footholds on foothold ``i``'s plane (3,), the unit direction in that plane from it toward
    ``pivot``'s foot on the plane (3,) and the distance there."""
    level = (np.abs(behind[i]) <= slack) & (normals @ normals[i] > _TURNED)
    centre = points[level].mean(axis=0)
    q = pivot - centre
    q = q - (q @ normals[i]) * normals[i]
    size = float(np.sqrt(q @ q))
    return centre, q / max(size, 1e-300), size


_END_STEPS = 6  # halvings of the span between the footholds and the pivot's foot that find where a surface ends


def surface_ends(pivot: np.ndarray, points: np.ndarray, normals: np.ndarray, ground, slack: float) -> tuple:
    """(ends (N,), edges (N,3), across (N,3)): where the surface of each foothold ``points`` (N,3) with ``normals``
    (N,3) ends toward ``pivot`` (3,): the distance from the middle of the footholds on its plane, along it toward the
    pivot's foot on it; inf where the pivot is over the surface. Over: a ray through ``ground`` (the walker's ground
    query) back along the normal, from the pivot (from ``2 slack`` in front of the plane where the pivot is nearer it
    or behind it), meets a surface no more than ``slack`` past the plane (the plane's, or one nearer). Past a
    surface's edge (a box's top, the body beyond it, over the floor or already down at its level) it meets none or one
    farther, and the edge is found on the line from the middle of the footholds on that plane to the pivot's foot by
    ``_END_STEPS`` halvings (rays along the normal to the plane; one search per plane): ``edges`` the point found,
    ``across`` the unit way across the edge in the plane (the in-plane part of the normal of the face a ray from the
    pivot's foot, ``slack`` behind the plane, meets going back toward the middle: a box's side face under its top's
    edge; the search line where it meets none). A foothold across a convex edge from another (``surface_gaps`` makes
    the two one solid): inf, no ray."""
    pivot = np.asarray(pivot, dtype=float)
    points, normals = np.asarray(points, dtype=float), np.asarray(normals, dtype=float)
    gaps = np.einsum("ij,ij->i", pivot - points, normals)
    ends, edges, across = np.full(len(points), np.inf), points.copy(), np.zeros_like(normals)
    out = (ends, edges, across)
    behind, convex = _edges(points, normals, slack)
    ask = np.flatnonzero(~convex.any(axis=1))
    if not len(ask):
        return out
    lift = np.maximum(2.0 * slack - gaps[ask], 0.0)
    origins = pivot + lift[:, None] * normals[ask]
    reach = gaps[ask] + lift + slack
    hit, pts, _ = ground(origins, -normals[ask], float(reach.max()))
    along = np.einsum("ij,ij->i", origins - np.asarray(pts, dtype=float), normals[ask])
    past = ask[~(np.asarray(hit, dtype=bool) & (along <= reach))]
    if not len(past):
        return out
    # one search per plane: the footholds on it share their middle and the line from it to the pivot's foot
    level = (np.abs(behind) <= slack) & (normals @ normals.T > _TURNED)
    first = np.array([int(np.flatnonzero(level[i] & np.isin(np.arange(len(points)), past))[0]) for i in past])
    lines = np.unique(first)
    found = [_toward(pivot, points, normals, behind, slack, i) for i in lines]
    centre, u = np.array([f[0] for f in found]), np.array([f[1] for f in found])
    lo, hi = np.zeros(len(lines)), np.array([f[2] for f in found])  # the middle on the surface, the foot past it
    n = normals[lines]
    for _ in range(_END_STEPS):
        mid = 0.5 * (lo + hi)
        o = centre + mid[:, None] * u + 2.0 * slack * n
        hit, pts, _ = ground(o, -n, 3.0 * slack)
        depth = np.einsum("ij,ij->i", o - np.asarray(pts, dtype=float), n)
        there = np.asarray(hit, dtype=bool) & (depth >= slack)
        lo, hi = np.where(there, mid, lo), np.where(there, hi, mid)
    end = 0.5 * (lo + hi)
    edge = centre + end[:, None] * u
    # the way across the edge: the normal of the surface's side face under it (a box's face below its top), met by a
    # ray from the pivot's foot, ``slack`` behind the plane, back toward the middle; the search line's where none is
    size = np.array([f[2] for f in found])
    foot = centre + size[:, None] * u - slack * n
    hit, _, face = ground(foot, -u, float((size - end).max()) + slack)
    face = np.asarray(face, dtype=float)
    face = face - np.einsum("ij,ij->i", face, n)[:, None] * n
    norm = np.linalg.norm(face, axis=1)
    side = np.asarray(hit, dtype=bool) & (norm > 0.5) & (np.einsum("ij,ij->i", face, u) > 0.2 * norm)
    way = np.where(side[:, None], face / np.maximum(norm, 1e-300)[:, None], u)
    row = np.searchsorted(lines, first)
    ends[past], edges[past], across[past] = end[row], edge[row], way[row]
    return out


def turn(body: np.ndarray, target_up: np.ndarray | None, dt: float, time_constant: float,
         plane: tuple | None = None, ground=None) -> np.ndarray:
    """(4,4) rigid turn about the origin of ``body`` (the animated body in the frame) that brings its up (its z
    axis) toward ``target_up`` by the share ``1 - exp(-dt / time_constant)`` of the angle between them (all of it
    with no time constant) and, with ``plane`` (footholds (N,3), their normals (N,3), the height (m) the body rides
    above them), moves each foothold's surface that share of the way to that height under the body along its
    normal (their mean: at a concave edge the wall ahead pushes the body back as the floor holds it up), then down
    along the target up until the nearest foothold's surface is within ``_FARTHEST`` of the height, and off any
    foothold's surface nearer than ``_NEAREST`` of it, that alone then (the plane's move dropped: holding both would
    pin the body where it is, at a box's face below its top); distances by ``surface_gaps``, with ``ground`` (the
    walker's ground query in the frame) the surfaces the pivot is past the edge of ending there (``surface_ends``).
    The moves are the pivot's (the turn itself is about the pivot). Identity without a target."""
    if target_up is None:
        return np.eye(4)
    share = 1.0 if time_constant <= 0.0 else 1.0 - math.exp(-dt / time_constant)
    up = body[:3, 2] / np.linalg.norm(body[:3, 2])
    pivot = body[:3, 3]
    axis = np.cross(up, target_up)
    s = float(np.linalg.norm(axis))
    angle = math.atan2(s, float(up @ target_up))
    r = np.eye(3)
    if angle >= 1e-12:
        if s < 1e-12:  # opposite: about the body's forward axis
            axis, s = body[:3, 1] / np.linalg.norm(body[:3, 1]), 1.0
        r = rotation_from_vector(axis / s * angle * share)
    move = np.zeros(3)  # where the pivot goes
    if plane is not None:
        # the plane through the footholds to the ride height under the body, along its normal; and no foothold's
        # own surface nearer than ``_NEAREST`` of that height (at a concave edge: the wall ahead pushes back)
        points, normals, height = (np.asarray(x, dtype=float) for x in plane)
        centre = points.mean(axis=0)
        move = share * (float(height) - float((pivot - centre) @ target_up)) * target_up
        slack = _SLACK * float(height)
        ends = None if ground is None else surface_ends(pivot, points, normals, ground, slack)
        gap, way = surface_gaps(pivot + move, points, normals, slack, ends)
        far = gap - _FARTHEST * float(height)
        toward = way @ target_up
        down = toward > 0.1
        nearest = int(np.argmin(gap))
        if down[nearest]:
            down = np.arange(len(gap)) == nearest
        if far[nearest] > 0.0 and down.any():  # the nearest of them no farther than ``_FARTHEST`` of it, down along
            # the body's up (at a concave edge the plane through the footholds cuts the corner: the body that high over
            # it is farther from the floor and the wall); where the nearest lies across the up (past a box's top, its
            # edge beside the body: going down brings it no nearer), the least move that brings another there (the
            # floor under the body)
            move = move - target_up * float((far[down] / toward[down]).min())
            gap, way = surface_gaps(pivot + move, points, normals, slack, ends)
        near = np.maximum(_NEAREST * float(height) - gap, 0.0)
        if near.any():
            # a surface in the way (a wall ahead, a box's face): that is the height kept, not the plane's (both at
            # once would hold the body where it is: the face's up the way on, the plane's across it)
            move = np.zeros(3)
            gap, way = surface_gaps(pivot, points, normals, slack, ends)
            near = np.maximum(_NEAREST * float(height) - gap, 0.0)
            move = move + way[np.argmax(near)] * near.max()
    return compose(r, pivot - r @ pivot + move)


_NEAREST = 0.85  # share of the ride height no surface under a foothold comes nearer the climbing body than
_TURNED = math.cos(math.radians(20.0))  # surfaces turned further apart than this make an edge (surface_gaps)
_SLACK = 0.1  # share of the ride height a foothold lies behind another's plane before the two make a convex edge
_FARTHEST = 1.1  # share of the ride height the nearest surface under a foothold is at most from the climbing body
