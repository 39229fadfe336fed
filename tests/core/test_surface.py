"""Surface modes (issue 15 items 1 and 2): a climbing rig (``WalkerConfig.surface = "CLIMB"``) walks in its surface
frame, which turns toward the surface under its feet; GROUND (the default) is the walk as before (the pinned
reference walks are GROUND walks)."""

import dataclasses

import numpy as np
import pytest
import rigs

from procedural_legs.core import footholds, metrics, surface, swing, terrain, walker
from procedural_legs.core import transforms as tf

DT = 1 / 30


def box_room():
    """Floor (z = 0) 3 x 4 m, four walls 2.2 m high (the one ahead: y = 2) and a ceiling at z = 2: solid boxes that
    do not overlap (a ray from inside a box misses it)."""
    return terrain.union(terrain.box((0, 0, -0.1), (3, 4, 0.2)), terrain.box((0, 2.1, 1), (3, 0.2, 2.4)),
                         terrain.box((0, -2.1, 1), (3, 0.2, 2.4)), terrain.box((1.6, 0, 1), (0.2, 4.4, 2.4)),
                         terrain.box((-1.6, 0, 1), (0.2, 4.4, 2.4)), terrain.box((0, 0, 2.1), (3, 4, 0.2)))


def climber(**options):
    return rigs.spider(surface="CLIMB", slope_limit=np.radians(100.0), **options)


@pytest.fixture(scope="module")
def up_the_wall():
    """The spider keyed straight forward (+y, 0.3 m/s) across the floor into the wall: 460 frames (15 s; the keys
    go on through the wall and out of the room)."""
    cfg = climber()
    mats = rigs.straight_path(460, 0.3, DT, start=(0.0, 0.5))
    return cfg, mats, walker.simulate(cfg, mats, DT, box_room())


def test_surface_mode_is_checked():
    assert rigs.spider().surface == surface.GROUND
    assert rigs.spider(surface="climb").surface == surface.CLIMB
    with pytest.raises(ValueError):
        rigs.spider(surface="WALL")
    state = walker.init_state(rigs.spider(), rigs.body(), terrain.flat())
    assert state.surface is None and state.swing_up is None  # a ground rig's state is as before


def _depth(room, points):
    """How deep each point (N,3) is inside the room's solid boxes (0 outside)."""
    depth = np.zeros(len(points))
    for part in room.grounds:
        for lo, hi in zip(part.lo, part.hi, strict=True):
            depth = np.maximum(depth, np.minimum(points - lo, hi - points).min(axis=1))
    return depth


def test_spider_keyed_into_a_wall_walks_up_it_and_across_the_ceiling(up_the_wall):
    cfg, mats, states = up_the_wall
    room = box_room()
    bodies = np.array([s.body_matrix for s in states])
    ride = metrics.ride_heights(states, room) / rigs.BODY_HEIGHT
    # the keys go on at z = 0.3 through the wall (y = 2); the body goes up the wall, over the concave edge and
    # along the ceiling, its up the surface's normal and its ride height over it
    assert mats[-1][1, 3] > 4.0 and np.allclose(mats[:, 2, 3], rigs.BODY_HEIGHT)
    floor, wall, ceiling = slice(0, 80), slice(150, 216), slice(290, 460)
    assert np.abs(ride[floor] - 1.0).max() < 0.02
    assert (bodies[wall, :3, 2] @ [0.0, -1.0, 0.0]).min() > 0.99 and np.abs(ride[wall] - 1.0).max() < 0.05
    assert (bodies[ceiling, :3, 2] @ [0.0, 0.0, -1.0]).min() > 0.99 and np.abs(ride[ceiling] - 1.0).max() < 0.05
    assert np.ptp(bodies[wall, 2, 3]) > 0.6 and np.ptp(bodies[ceiling, 1, 3]) > 1.0, "it walks on the wall and ceiling"
    assert (bodies[:, 1, 3] < 2.0 - 0.2).all() and (bodies[:, 2, 3] < 2.0 - 0.2).all(), "the body stays off"
    planted = [s.feet[s.planted] for s in states[165:216]]
    assert all(((p[:, 1] > 2.0 - 1e-9) | (p[:, 2] > 2.0 - 1e-9)).all() for p in planted), "off the floor"
    feet = np.array([s.feet for s in states])
    assert _depth(room, feet.reshape(-1, 3)).max() < 1e-3, "no foot 1 mm inside a surface"
    m = metrics.measure(states, cfg).summary()
    assert m["all_legs_up_frames"] == 0 and m["airborne_max"] <= 4 and m["overstretched_frames"] == 0
    assert m["slide_max"] == 0.0, "planted feet keep their world positions bit for bit"
    assert m["segment_error_max"] < 1e-4 and m["steps_min"] >= 15
    # no leg cuts a surface, at the two edges too (the knees bend off the wall and the ceiling); the body keeps within
    # 20 % of its ride height above the nearest surface it stands on on every frame
    crossing = np.flatnonzero(metrics.segment_crossings(states, cfg, room).any(axis=1))
    assert not len(crossing), crossing
    height = metrics.surface_heights(states, room) / rigs.BODY_HEIGHT
    assert np.abs(height - 1.0).max() < 0.2


def test_climbing_is_deterministic_from_any_state(up_the_wall):
    """Scrub / jump: stepping on from a stored state gives the stored states again."""
    cfg, mats, states = up_the_wall
    v, w = walker.velocities(mats, DT)
    for start in (100, 170, 250):
        s = states[start]
        for f in range(start + 1, start + 20):
            s = walker.step(cfg, s, walker.BodyInput(mats[f], v[f], w[f]), DT, box_room())
            np.testing.assert_allclose(s.body_matrix, states[f].body_matrix, rtol=0, atol=1e-12)
            np.testing.assert_allclose(s.feet, states[f].feet, rtol=0, atol=1e-12)


def test_climbing_rigs_step_together_as_one_by_one(up_the_wall):
    """``step_many`` with a climbing and a ground rig gives each its own ``step``."""
    cfg, mats, states = up_the_wall
    ground_cfg = rigs.spider()
    g = box_room()
    v, w = walker.velocities(mats, DT)
    a, b = states[150], walker.init_state(ground_cfg, mats[150], g)
    for f in range(151, 171):
        x = walker.BodyInput(mats[f], v[f], w[f])
        both = walker.step_many([cfg, ground_cfg], [a, b], [x, x], DT, g)
        one = walker.step(cfg, a, x, DT, g), walker.step(ground_cfg, b, x, DT, g)
        for got, want in zip(both, one, strict=True):
            assert got.equals(dataclasses.replace(want, joints=got.joints))
            np.testing.assert_allclose(got.joints, want.joints, rtol=0, atol=1e-12)
        a, b = both


def box_on_the_floor():
    """A floor (z = 0) and a box 0.5 m high, 1.2 m deep (y 1.5 to 2.7) and 3 m wide across the way."""
    return terrain.union(terrain.box((0, 2, -0.1), (4, 8, 0.2)), terrain.box((0, 2.1, 0.25), (3, 1.2, 0.5)))


def _off_surface(ground, points):
    """How far each point (N,3) is from the nearest face of the ground's solid boxes (inside or out)."""
    out = np.full(len(points), np.inf)
    for part in ground.grounds:
        for lo, hi in zip(part.lo, part.hi, strict=True):
            outside = np.linalg.norm(np.maximum(np.maximum(lo - points, points - hi), 0.0), axis=1)
            inside = np.maximum(np.minimum(points - lo, hi - points).min(axis=1), 0.0)
            out = np.minimum(out, outside + inside)
    return out


def test_spider_climbs_over_a_box():
    """Convex edges (issue 15 item 3): keyed straight forward across the floor into a box, the spider goes up its face,
    over the top edge, across the top, down its far face (the fan finds it past the edge) and on across the floor;
    every planted foot on a surface, none inside, no leg crossing the box, the body within 20 % of its ride height
    above the surface under it (at the convex edges: the distance to the edge or the top)."""
    cfg, g = climber(), box_on_the_floor()
    mats = rigs.straight_path(560, 0.3, DT, start=(0.0, 0.0))
    states = walker.simulate(cfg, mats, DT, g)
    bodies = np.array([s.body_matrix for s in states])
    assert (bodies[230:261, 2, 2] > 0.99).all() and np.abs(bodies[230:261, 2, 3] - 0.8).max() < 0.02, "on the top"
    assert (bodies[440:, 2, 2] > 0.99).all() and np.abs(bodies[440:, 2, 3] - 0.3).max() < 0.01, "on the floor beyond"
    assert bodies[-1, 1, 3] > 4.5, "walked on"
    far_face = [s.feet[s.planted & (s.normals[:, 1] > 0.99)] for s in states]
    assert any(len(f) and np.abs(f[:, 1] - 2.7).max() < 1e-9 for f in far_face), "down the far face"
    for s in states:
        assert _off_surface(g, s.feet[s.planted]).max() < 1e-3, "every planted foot on a surface"
    feet = np.array([s.feet for s in states])
    assert _depth(g, feet.reshape(-1, 3)).max() < 1e-3, "no foot 1 mm inside"
    assert not metrics.segment_crossings(states, cfg, g).any()
    assert np.abs(metrics.surface_heights(states, g) / rigs.BODY_HEIGHT - 1.0).max() < 0.2
    m = metrics.measure(states, cfg).summary()
    assert m["all_legs_up_frames"] == 0 and m["overstretched_frames"] == 0 and m["slide_max"] == 0.0
    assert m["segment_error_max"] < 1e-4


def test_swings_rise_away_from_both_surfaces():
    np.testing.assert_allclose(surface.swing_up([[0, 0, 1.0]], [[0, -1.0, 0]]), [[0, -np.sqrt(0.5), np.sqrt(0.5)]])
    np.testing.assert_allclose(surface.swing_up([[0, 0, 1.0]], [[0, 0, -1.0]]), [[0, 0, -1.0]])


def test_surface_gaps_at_edges():
    """A concave edge (floor and wall): each plane counts; a convex one (a box's top and face): the edge or the top."""
    floor_wall = (np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.5]]), np.array([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]))
    gaps, _ = surface.surface_gaps([0.0, 0.8, 0.3], *floor_wall, 0.03)
    np.testing.assert_allclose(gaps, [0.3, 0.2])
    top_face = (np.array([[0.0, 1.2, 0.5], [0.0, 1.0, 0.2]]), np.array([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]))
    gaps, ways = surface.surface_gaps([0.0, 0.7, 0.9], *top_face, 0.03)  # in front of both: the edge (y 1, z 0.5)
    np.testing.assert_allclose(gaps, [0.5, 0.5])
    np.testing.assert_allclose(ways[0], [0.0, -0.6, 0.8])
    gaps, _ = surface.surface_gaps([0.0, 1.1, 0.8], *top_face, 0.03)  # over the top, past the face's plane
    np.testing.assert_allclose(gaps, [0.3, 0.3])


def test_convex_apex_clears_the_edge():
    """A swing from a box's face over its top edge rises high enough to pass outside the edge; not between a floor
    and a wall (concave)."""
    start, target = np.array([[0.0, 1.0, 0.4]]), np.array([[0.0, 1.2, 0.5]])
    face, top = np.array([[0.0, -1.0, 0.0]]), np.array([[0.0, 0.0, 1.0]])
    up = surface.swing_up(face, top)
    apex = surface.convex_apex(start, target, face, top, up, np.array([1]), 0.01, 0.01)
    assert apex[0] > 0.0
    p = swing.position(np.repeat(start, 101, axis=0), np.repeat(target, 101, axis=0), np.linspace(0.0, 1.0, 101),
                       np.full(101, apex[0]), np.ones(101, np.int8), np.repeat(up, 101, axis=0))
    outside = np.maximum(1.0 - p[:, 1], p[:, 2] - 0.5)  # in front of the face or over the top
    assert outside[1:-1].min() > 0.0
    assert surface.convex_apex(target, start, top, face, up, np.array([1]), 0.01, 0.01)[0] > 0.0  # and back
    assert surface.convex_apex(np.array([[0.0, 0.5, 0.0]]), np.array([[0.0, 1.0, 0.3]]), top, face, up,
                               np.array([1]), 0.01, 0.01)[0] == 0.0


def test_climbing_knees_solved_later_match_step(up_the_wall):
    """``solve_joints`` (the bake's and the preview's batch IK) bends a climbing rig's knees toward the same poles
    as ``step``: frames stepped without IK over the concave edge, solved afterwards in one batch."""
    cfg, mats, states = up_the_wall
    v, w = walker.velocities(mats, DT)
    s, unsolved = states[110], []
    for f in range(111, 141):
        s = walker.step(cfg, s, walker.BodyInput(mats[f], v[f], w[f]), DT, box_room(), solve=False)
        unsolved.append(s)
    solved = walker.solve_joints([cfg] * len(unsolved), unsolved)
    for f, (joints, status) in zip(range(111, 141), solved, strict=True):
        np.testing.assert_allclose(joints, states[f].joints, rtol=0, atol=1e-9)
        assert (status == states[f].ik_status).all()
    one = walker.solve_joints([cfg], unsolved[:1])[0][0]  # one state: the per-state path
    np.testing.assert_allclose(one, states[111].joints, rtol=0, atol=1e-9)


def test_a_swing_from_a_box_top_down_past_its_far_face_rises_over_the_edge():
    """A foot stepping from a box's top down to the floor just past its far face (top and floor parallel: no convex
    edge between the two surfaces, ``convex_apex`` 0), searched in the surface frame of a body going over the edge
    (turned 18 degrees down the far face): its swing rises along the two surfaces' normals, not the frame's up the
    casts along the swing look down, and its path passes over the edge by the clearance margin. (Before,
    ``_swing_over``'s check of the path, the walk over the box cut the edge 6.4 mm deep on one frame.) The hip at
    landing is within reach of that floor: a climbing body does not come down for a foothold below it (no dive in
    ``_in_reach``), so one 0.97 m from the hip (the leg's reach 0.91 m) is not taken."""
    cfg, g = climber(), box_on_the_floor()
    frame = tf.compose(tf.rotation_from_vector([-0.3133, 0.0, 0.0]), [0.0, -0.32, 1.5])
    ground = surface.FrameGround(g, frame)
    back = tf.inverse_rigid(frame)

    def seen(*points):
        return tf.apply(back, np.array(points, dtype=float))

    leg = np.array([5])
    start = seen([0.67, 2.65, 0.5])  # on the top, 5 cm before the far face (y = 2.7)
    rest_w = np.zeros((cfg.legs, 3))
    rest_w[5] = seen([0.76, 2.72, 0.54])[0]
    leaving = tf.apply_vectors(back, np.array([[0.0, 0.0, 1.0]]))
    ok, pts, nrm, apex = footholds._footholds(cfg, leg, seen([0.76, 2.88, 0.49]), rest_w, seen([0.36, 2.95, 0.70]),
                                           ground, seen([0.76, 2.79, 0.52]), start=start, height=np.zeros(1),
                                           leaving=leaving)
    assert ok[0]
    target, normal = tf.apply(frame, pts)[0], tf.apply_vectors(frame, nrm)[0]
    assert target[1] > 2.7 and abs(target[2]) < 1e-9 and normal[2] > 0.999, "on the floor past the far face"
    up = surface.swing_up(leaving, nrm)
    s = np.linspace(0.0, 1.0, 401)
    path = swing.position(np.repeat(start, len(s), axis=0), np.repeat(pts, len(s), axis=0), s, np.full(len(s), apex[0]),
                          np.full(len(s), cfg.swing_curve[5]), np.repeat(up, len(s), axis=0))
    world = tf.apply(frame, path)
    assert _depth(g, world).max() == 0.0, "the foot never inside the box"
    edge = np.flatnonzero((world[:-1, 1] < 2.7) & (world[1:, 1] >= 2.7))  # where it passes over the edge
    assert len(edge) == 1 and world[edge[0]:edge[0] + 2, 2].min() > 0.5 + 0.99 * cfg.clearance_margin


def test_a_lifting_knee_turns_from_the_surface_left():
    """A climbing foot's knee pole normal (``walker._knee_normals``) is the surface it left at lift-off (as while it
    stood there), the way its swing rises half way, the landing surface's at landing: from a box's face (-y) to its top
    (+z), the knee does not swing over the top edge the moment the foot lifts."""
    face, top = np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    up = surface.swing_up(face[None], top[None])[0]
    s = walker.init_state(climber(), rigs.body(), terrain.flat())
    n = len(s.feet)
    for p, want in ((0.0, face), (0.5, up), (1.0 - 1e-9, top), (0.25, 0.5 * (face + up))):
        state = dataclasses.replace(s, progress=np.full(n, p), normals=np.tile(top, (n, 1)),
                                    swing_up=np.tile(up, (n, 1)))
        np.testing.assert_allclose(walker._knee_normals(state)[0], want, atol=1e-6)


def test_a_foothold_on_a_face_just_under_its_top_edge_is_refused():
    """``footholds._lip_clear``: a foothold whose surface does not go on ``margin`` toward the hip (a box's face 1 mm
    under its top edge, the hip over the top) is refused; 5 cm under it, kept."""
    g = box_on_the_floor()  # the box's near face at y = 1.5, its top at z = 0.5
    pts = np.array([[0.0, 1.5, 0.499], [0.0, 1.5, 0.45]])
    nrm = np.array([[0.0, -1.0, 0.0], [0.0, -1.0, 0.0]])
    hips = np.array([[0.0, 1.7, 0.8], [0.0, 1.7, 0.8]])
    gen = footholds._lip_clear(np.ones(2, bool), pts, nrm, hips, g, 0.02)
    good = footholds._run_casts([gen])[0]
    assert good.tolist() == [False, True]


def test_a_surface_ends_at_its_edge():
    """``surface.surface_ends``: over a box's top the top goes on (inf); past its far edge (y = 2.7) the top ends there,
    found by rays along its normal between its footholds and the body's foot, and ``surface_gaps`` measures the top
    from that edge (the body 0.2 m past it and 0.25 m over the top's plane: 0.32 m, not the plane's 0.25)."""
    g = box_on_the_floor()  # the top z = 0.5, y 1.5 to 2.7
    pts = np.array([[-0.3, 2.3, 0.5], [0.3, 2.4, 0.5], [0.0, 3.2, 0.0]])
    nrm = np.array([[0.0, 0.0, 1.0]] * 3)
    over = surface.surface_ends([0.0, 2.5, 0.8], pts, nrm, g, 0.03)
    assert np.isinf(over[0]).all()
    pivot = np.array([0.0, 2.9, 0.75])
    ends = surface.surface_ends(pivot, pts, nrm, g, 0.03)
    assert np.isinf(ends[0][2]), "the floor goes on under the body"
    centre = pts[:2].mean(axis=0)
    assert abs(centre[1] + ends[0][0] - 2.7) < 0.02 and ends[0][0] == ends[0][1], "one search for the top's footholds"
    assert abs(ends[1][0][1] - 2.7) < 0.02, "the edge's point"
    np.testing.assert_allclose(ends[2][:2], [[0.0, 1.0, 0.0]] * 2, atol=1e-9)  # across the edge: the far face's normal
    gaps, ways = surface.surface_gaps(pivot, pts, nrm, 0.03, ends)
    assert abs(gaps[0] - np.hypot(0.25, 0.2)) < 0.02 and ways[0][1] > 0.5, "from the edge"
    np.testing.assert_allclose(gaps[2], 0.75)
    unbounded, _ = surface.surface_gaps(pivot, pts, nrm, 0.03)
    np.testing.assert_allclose(unbounded[:2], 0.25)


@pytest.mark.parametrize("depth, height", [(1.0, 0.5), (1.0, 0.4), (1.2, 0.5), (1.2, 0.4)])
def test_spider_steps_down_off_a_box_top(depth, height):
    """Stepping from a box's top (3 m wide, ``depth`` deep, ``height`` high: the climbing sample's box and others) down
    to the floor beyond it, at 24 fps: the body goes round the top's edge and down (before surfaces ended at their
    edges, it rode on at the top's height until the last foot left the top: 0.75 m over the floor, 2.5x its ride
    height); within 20 % of its ride height above the surface under it on every frame, no leg past its reach, none
    crossing the box. The 1.0 x 0.4 m box: 0.78x before the edge's distance was measured across it (a rear foot off
    to the side saw the edge slantwise) and the body came down past a top's edge beside it (``surface.turn``). On the
    1.2 m deep boxes a rear foot on the floor stretches to 1.0006 of its reach on one frame as the body climbs the
    face (as before)."""
    cfg, dt = climber(), 1 / 24
    g = terrain.union(terrain.box((0, 0, -0.1), (4, 8, 0.2)), terrain.box((0, 0, height / 2), (3, depth, height)))
    mats = rigs.straight_path(300, 0.3, dt, start=(0.0, -1.3))
    states = walker.simulate(cfg, mats, dt, g)
    bodies = np.array([s.body_matrix for s in states])
    assert bodies[:, 2, 3].max() > height + 0.25 and abs(bodies[-1, 2, 3] - 0.3) < 0.01 and bodies[-1, 1, 3] > 1.0
    assert np.abs(metrics.surface_heights(states, g) / rigs.BODY_HEIGHT - 1.0).max() < 0.2
    assert not metrics.segment_crossings(states, cfg, g).any()
    m = metrics.measure(states, cfg).summary()
    assert m["all_legs_up_frames"] == 0 and m["stretch_max"] < 1.001 and m["slide_max"] == 0.0
    assert m["overstretched_frames"] == 0 or depth > 1.0
    feet = np.array([s.feet for s in states])
    assert _depth(g, feet.reshape(-1, 3)).max() < 1e-3, "no foot 1 mm inside"
    for s in states:
        assert _off_surface(g, s.feet[s.planted]).max() < 1e-3


def test_a_body_past_a_box_top_beside_its_edge_comes_down_to_the_floor():
    """``surface.turn``: past a box's top (y -1 to 0, 0.5 m high), its edge beside the body (the way to it across the
    body's up), the floor 0.43 m under it (1.43x the ride height; the climbing sample with the box on its way back):
    the body comes down until the floor is within 1.1 of the ride height (before: going down brought the nearest
    surface, the edge, no nearer, so the body stayed, and the plane through the footholds lifted it to 0.5 m)."""
    g = terrain.union(terrain.box((0, 0, -0.1), (4, 8, 0.2)), terrain.box((0, -0.5, 0.25), (3, 1, 0.5)))
    pts = np.array([[0.8, 0.7, 0.0], [0.85, 0.29, 0.0], [-0.47, 0.94, 0.0], [0.67, -0.26, 0.5], [-0.58, -0.31, 0.5]])
    nrm = np.tile([0.0, 0.0, 1.0], (5, 1))
    body = tf.compose(np.eye(3), [0.0, 0.42, 0.43])
    moved = surface.turn(body, np.array([0.0, 0.0, 1.0]), DT, 0.0, (pts, nrm, 0.3), g) @ body
    np.testing.assert_allclose(moved[:3, :3], np.eye(3), atol=1e-12)
    assert abs(moved[2, 3] - 1.1 * 0.3) < 1e-6 and abs(moved[1, 3] - 0.42) < 1e-9
    gaps, _ = surface.surface_gaps(moved[:3, 3], pts, nrm, 0.03, surface.surface_ends(moved[:3, 3], pts, nrm, g, 0.03))
    assert 0.85 * 0.3 < gaps.min() <= 1.1 * 0.3 + 1e-6


def test_a_knee_whose_hip_is_behind_its_foots_surface_bends_out_of_it():
    """``surface.knee_poles``: a foot on a box's face just under its top edge, the hip over the top (behind the face's
    plane): the pole lies straight out of the face (the knee round the edge, not over it); a foot on a wall ahead,
    the hip in front of it: along the face's and the body's normals, as before."""
    up, face = np.array([0.0, 0.0, 1.0]), np.array([[0.0, -1.0, 0.0]])
    pole = surface.knee_poles(np.array([[0.0, 0.0, 0.8]]), np.array([[0.0, -0.5, 0.49]]), face, up)[0]
    np.testing.assert_allclose(pole[2], 0.5 * (0.8 + 0.49))
    assert pole[1] < -0.5
    ahead = surface.knee_poles(np.array([[0.0, -1.0, 0.3]]), np.array([[0.0, -0.5, 0.4]]), face, up)[0]
    assert ahead[2] > 0.35 + 0.3 and ahead[1] < -0.75 + 0.0


def sample_room(box):
    """The climbing sample's room (3 x 4 m, 1.6 m high: floor, ceiling, the two end walls and both side walls as 0.1 m
    slabs) with a box (centre, size) on its floor."""
    t = 0.1
    return terrain.union(terrain.box((0, 0, -t / 2), (3, 4, t)), terrain.box((0, 0, 1.6 + t / 2), (3, 4, t)),
                         terrain.box((0, 2 + t / 2, 0.8), (3, t, 1.8)), terrain.box((0, -2 - t / 2, 0.8), (3, t, 1.8)),
                         terrain.box((1.5 + t / 2, 0, 0.8), (t, 4.2, 1.8)),
                         terrain.box((-1.5 - t / 2, 0, 0.8), (t, 4.2, 1.8)), terrain.box(*box))


def test_spider_crosses_a_box_after_the_walls_and_ceiling():
    """A box met on the way back (the climbing sample's room, the box 3 x 1 x 0.5 m at y -1 to 0, the spider keyed
    straight forward from y 0.9 at 24 fps): up the end wall, along the ceiling, down the far wall, back across the
    floor, up the box's face, over its top and down to the floor beyond; the must-holds on every frame. (In the
    sample's own rig, bpy, the body rode 1.42x over the floor past the box's top before ``surface.turn`` brought it
    down beside the top's edge.)"""
    cfg, dt = climber(), 1 / 24
    g = sample_room(((0.0, -0.5, 0.25), (3.0, 1.0, 0.5)))
    states = walker.simulate(cfg, rigs.straight_path(760, 0.3, dt, start=(0.0, 0.9)), dt, g)
    bodies = np.array([s.body_matrix for s in states])
    assert (bodies[:, :3, 2] @ [0.0, 0.0, -1.0]).max() > 0.99 and bodies[:, 2, 3].max() > 1.25, "on the ceiling"
    assert (bodies[:, :3, 2] @ [0.0, 1.0, 0.0]).max() > 0.99, "down the far wall"
    top = (bodies[:, 2, 2] > 0.99) & (np.abs(bodies[:, 2, 3] - 0.8) < 0.02) & (bodies[:, 1, 3] < 0.0)
    assert top.sum() > 20, "across the box's top"
    assert abs(bodies[-1, 2, 3] - 0.3) < 0.01 and bodies[-1, 2, 2] > 0.99 and bodies[-1, 1, 3] > 0.4, "down beyond"
    assert np.abs(metrics.surface_heights(states, g) / rigs.BODY_HEIGHT - 1.0).max() < 0.2
    assert not metrics.segment_crossings(states, cfg, g).any()
    feet = np.array([s.feet for s in states])
    assert _depth(g, feet.reshape(-1, 3)).max() < 1e-3, "no foot 1 mm inside"
    for s in states:
        assert _off_surface(g, s.feet[s.planted]).max() < 1e-3
    m = metrics.measure(states, cfg).summary()
    assert m["all_legs_up_frames"] == 0 and m["overstretched_frames"] == 0 and m["slide_max"] == 0.0
    assert m["segment_error_max"] < 1e-4
