"""Live preview in this process: determinism whatever the frame order, cache invalidation, restore,
faults, refusals, sub-frames, bounded memory, and the walk on terrain (feet on the surface, lengths kept)."""

import math

import bpy
import numpy as np
import pytest
from pose_probe import pose_snapshot
from test_bake_direct import object_bodied_rig
from walk_checks import cached_once, same_state

from procedural_legs.blender import creatures, ops, preview, scenery, snapshots, user_channels, walk_setup
from procedural_legs.core import terrain

START, END = 1, 48


def plane(name="Ground", size=40.0, z=0.0):
    h = size / 2
    return scenery.mesh_from_arrays(name, np.array([(-h, -h, z), (h, -h, z), (h, h, z), (-h, h, z)]),
                                    [(0, 1, 2, 3)])


def hexapod(name="Hex", walk=True, **options):
    obj, legs = creatures.build_creature("HEXAPOD", name, **options)
    for leg in legs:
        ops.add_leg(obj, leg.bones[-1], len(leg.bones))
    obj.procedural_legs.preview_walk = walk
    return obj, legs


def scene():
    s = bpy.context.scene
    s.frame_start, s.frame_end = START, END
    return s


def visit(s, obj, frames):
    out = {}
    for f in frames:
        s.frame_set(f)
        out[f] = pose_snapshot(obj)
    return out


def tip_world(obj, legs):
    bpy.context.view_layer.update()
    w = np.array(obj.matrix_world)
    tips = np.array([tuple(obj.pose.bones[leg.bones[-1]].tail) for leg in legs])
    return tips @ w[:3, :3].T + w[:3, 3]


def chain_world(obj, legs):
    bpy.context.view_layer.update()
    w = np.array(obj.matrix_world)
    out = []
    for leg in legs:
        bones = [obj.pose.bones[n] for n in leg.bones]
        p = np.array([tuple(b.head) for b in bones] + [tuple(bones[-1].tail)])
        out.append(p @ w[:3, :3].T + w[:3, 3])
    return np.array(out)


def test_preview_walks_and_pose_is_identical_played_jumped_reversed_or_random():
    plane()
    s = scene()
    obj, legs = hexapod()
    obj.procedural_legs.live_preview = True
    played = visit(s, obj, range(START, END + 1))
    walk = preview.walk_of(obj)
    assert walk is not None and len(walk.states) == END - START + 1
    assert sum(walk.states[END].steps) > 6  # the legs stepped
    body_y = obj.pose.bones["body"].location.y
    assert body_y == pytest.approx(0.5 * (END - START) / 24, rel=1e-3)  # preview walk speed
    orders = {
        "jump": [END, 30, 12],
        "reverse": list(range(END, START - 1, -1)),
        "random": list(np.random.default_rng(0).permutation(np.arange(START, END + 1))),
    }
    for name, frames in orders.items():
        preview.invalidate(obj)
        got = visit(s, obj, [int(f) for f in frames])
        for f, values in got.items():
            np.testing.assert_allclose(values, played[f], atol=1e-6, err_msg=f"{name} frame {f}")


def test_subframes_interpolate_between_cached_frames():
    plane()
    s = scene()
    obj, legs = hexapod()
    obj.procedural_legs.live_preview = True
    s.frame_set(20)
    a = tip_world(obj, legs)
    s.frame_set(21)
    b = tip_world(obj, legs)
    s.frame_set(20, subframe=0.5)
    mid = tip_world(obj, legs)
    moving = np.linalg.norm(b - a, axis=1) > 1e-4
    assert moving.any()
    # Between the two (not exactly the midpoint: joints interpolate, and the solver's tolerance is 1e-4).
    assert np.all(np.linalg.norm(mid - (a + b) / 2, axis=1) <= 0.5 * np.linalg.norm(b - a, axis=1) + 3e-4)
    assert np.linalg.norm(mid - a, axis=1).max() > 1e-3


def _states(obj):
    walk = preview.walk_of(obj)
    return None if walk is None else dict(walk.states)


@pytest.mark.parametrize("trigger", ["setting", "environment", "environment_modifier", "animation", "frame_start",
                                     "fps", "rest_pose", "rest_pose_head", "key_easing", "key_back",
                                     "fcurve_modifier"])
def test_cache_is_invalidated_by_each_trigger(trigger):
    ground_obj = plane()
    s = scene()
    obj, legs = hexapod(walk=False)
    body = obj.pose.bones["body"]
    body.keyframe_insert("location", index=1, frame=START)
    body.location.y = 1.0
    body.keyframe_insert("location", index=1, frame=END)
    fcurve = next(f for f in user_channels.action_fcurves(obj)
                  if f.data_path.endswith("location") and f.array_index == 1)
    if trigger in ("key_easing", "key_back"):  # an eased key whose easing settings change below
        fcurve.keyframe_points[0].interpolation = "BACK"
    elif trigger == "fcurve_modifier":  # a modifier whose settings change below
        fcurve.modifiers.new("NOISE").strength = 0.0
    obj.procedural_legs.live_preview = True
    for f in range(START, 21):
        s.frame_set(f)
    before = _states(obj)
    assert cached_once(preview.walk_of(obj)) >= 20
    old_state = before[20]
    if trigger == "setting":
        obj.procedural_legs.legs[0].reach = 0.2
    elif trigger == "environment":
        ground_obj.location.z = 0.05
    elif trigger == "environment_modifier":
        ground_obj.modifiers.new("Lift", "DISPLACE").strength = 0.05  # same transform, moved vertices
    elif trigger == "animation":
        fcurve.keyframe_points[-1].co.y = 2.0
        fcurve.update()
    elif trigger == "key_easing":
        fcurve.keyframe_points[0].easing = "EASE_IN"
    elif trigger == "key_back":
        fcurve.keyframe_points[0].back = 4.0
    elif trigger == "fcurve_modifier":
        fcurve.modifiers[0].strength = 0.3
    elif trigger == "frame_start":
        s.frame_start = 5
    elif trigger == "fps":
        s.render.fps = 30
    elif trigger == "rest_pose":
        bpy.context.view_layer.objects.active = obj
        bpy.ops.object.mode_set(mode="EDIT")
        obj.data.edit_bones[legs[0].bones[-1]].tail.z -= 0.02
        bpy.ops.object.mode_set(mode="OBJECT")
    elif trigger == "rest_pose_head":  # the head only (the rest key reads it from the bone's rest matrix)
        bpy.context.view_layer.objects.active = obj
        bpy.ops.object.mode_set(mode="EDIT")
        bone = obj.data.edit_bones[legs[0].bones[-1]]
        bone.use_connect = False
        bone.head.x += 0.01
        bpy.ops.object.mode_set(mode="OBJECT")
    s.frame_set(20)
    after = _states(obj)
    assert after is not None and after.get(20) is not old_state
    assert not after[20].equals(old_state) or trigger == "fps"
    # Only frames from the start to 20 and the first block past it were simulated anew (the old cache is gone).
    assert set(after) <= set(range(s.frame_start, 20 + walk_setup.Walk.AHEAD_FIRST))
    assert all(state is not before.get(f) for f, state in after.items())


@pytest.mark.parametrize("interpolation", ["BEZIER", "LINEAR", "SINE"])
def test_a_key_handle_edit_invalidates_exactly_where_the_handles_shape_the_curve(interpolation):
    # The body's key digest reads the handles only of curves with a Bezier or eased key (a curve of constant and
    # linear keys is evaluated and extrapolated from the keys' positions alone): a handle moved on such a curve
    # starts the walk anew; on a linear one it keeps the cache, and the cached walk is the walk a fresh cache gives.
    plane()
    s = scene()
    obj, _ = hexapod(walk=False)
    body = obj.pose.bones["body"]
    for frame, y in ((START, 0.0), (24, 0.5), (END, 1.0)):
        body.location.y = y
        body.keyframe_insert("location", index=1, frame=frame)
    fcurve = next(f for f in user_channels.action_fcurves(obj)
                  if f.data_path.endswith("location") and f.array_index == 1)
    fcurve.extrapolation = "LINEAR"
    for point in fcurve.keyframe_points:
        point.interpolation = interpolation
        point.handle_left_type = point.handle_right_type = "FREE"
    obj.procedural_legs.live_preview = True
    for f in range(START, 21):
        s.frame_set(f)
    old_state = _states(obj)[20]
    point = fcurve.keyframe_points[1]
    point.handle_left = (point.co.x - 3.0, point.co.y + 0.4)
    point.handle_right = (point.co.x + 3.0, point.co.y - 0.4)
    fcurve.keyframe_points[0].handle_left = (-5.0, -0.3)  # the first key's: the linear extrapolation's slope
    s.frame_set(20)
    kept = _states(obj)[20]
    if interpolation == "LINEAR":
        assert kept is old_state
        shown = pose_snapshot(obj)
        preview.invalidate(obj)
        s.frame_set(20)
        assert same_state(_states(obj)[20], old_state)
        np.testing.assert_allclose(pose_snapshot(obj), shown, atol=1e-9)
    else:  # read: a new walk (on a Bezier curve a new body path; an eased one's handles shape its extrapolation only)
        assert kept is not old_state
        assert not kept.equals(old_state) or interpolation == "SINE"


@pytest.mark.parametrize("body", ["bone", "object"])
def test_an_object_moved_by_its_own_keys_costs_one_step_per_frame(body):
    # Only the object's keys move the body (no preview walk): the next frame is one step from the cached one.
    # The object's evaluated world carries the float32 rounding of its channels, which change on every frame
    # (its keys and, for a rig without a body bone, the body offset the preview writes there): the cache's
    # key must not change with them.
    s = scene()
    if body == "bone":
        plane()
        obj, _ = hexapod(walk=False)
    else:
        obj = object_bodied_rig(frames=(START, END))
        obj.procedural_legs.preview_walk = False
    for frame, y, yaw in ((START, 0.0, 0.0), (END, 1.2, 0.4)):
        obj.location.y, obj.rotation_euler.z = y, yaw
        obj.keyframe_insert("location", index=1, frame=frame)
        obj.keyframe_insert("rotation_euler", index=2, frame=frame)
    s.frame_set(START)
    obj.procedural_legs.live_preview = True
    last = START + 19
    for f in range(START, last + 1):
        s.frame_set(f)
    walk = preview.walk_of(obj)
    assert not walk.needs_track and (walk.setup.body_bone is None) == (body == "object")
    assert cached_once(walk) >= last
    assert walk.states[last].steps.sum() > 0
    # Editing one of those keys starts the walk anew.
    old = walk.states[last]
    fcurve = next(f for f in user_channels.action_fcurves(obj) if f.data_path == "location")
    fcurve.keyframe_points[-1].co.y = 2.0
    fcurve.update()
    s.frame_set(last)
    walk = preview.walk_of(obj)
    assert set(walk.states) == set(range(START, max(walk.states) + 1)) and not walk.states[last].equals(old)


@pytest.mark.parametrize("edit", ["object_moved", "object_turned", "body_edited", "parent_moved"])
def test_a_static_body_edited_while_walking_walks_from_its_new_place(edit):
    # No F-curve moves the body (the preview walk): what it is built from is read once, and an edit of the
    # user's static channels (the object's, or the body bone's that the preview writes) starts the walk anew.
    plane()
    s = scene()
    obj, _ = hexapod()
    if edit == "parent_moved":  # parented to an empty the user moves (not animated: no body track)
        parent = bpy.data.objects.new("Carrier", None)
        s.collection.objects.link(parent)
        obj.parent = parent
    obj.procedural_legs.live_preview = True
    for f in range(START, 21):
        s.frame_set(f)
    old_state = _states(obj)[20]
    if edit == "object_moved":
        obj.location.x += 0.5
    elif edit == "object_turned":
        obj.rotation_euler.z += 0.3
    elif edit == "body_edited":
        obj.pose.bones["body"].rotation_quaternion = (0.98, 0.0, 0.0, 0.2)
    else:
        obj.parent.location.y -= 0.4
    s.frame_set(21)
    s.frame_set(20)
    assert not _states(obj)[20].equals(old_state)
    shown = pose_snapshot(obj)
    preview.invalidate(obj)  # a fresh walk from the start frame
    s.frame_set(20)
    np.testing.assert_allclose(pose_snapshot(obj), shown, atol=1e-6)


def test_undo_handler_and_file_load_drop_every_cache():
    plane()
    s = scene()
    obj, _ = hexapod()
    obj.procedural_legs.live_preview = True
    s.frame_set(10)
    assert preview.cached_rigs()
    preview.on_undo_redo(s)
    assert not preview.cached_rigs()
    s.frame_set(11)
    assert preview.cached_rigs()
    preview.on_file_load(None)
    assert not preview.cached_rigs()


def test_preview_off_restores_the_users_channels_bit_for_bit_and_leaves_no_keys():
    plane()
    s = scene()
    obj, legs = hexapod(rotation_mode="XZY")
    body = obj.pose.bones["body"]
    body.rotation_mode = "QUATERNION"
    body.keyframe_insert("location", frame=START)
    body.location = (0.0, 0.8, 0.05)
    body.keyframe_insert("location", frame=END)
    body.rotation_quaternion = (0.99, 0.0, 0.0, 0.14)  # static, unnormalised on purpose
    knee = obj.pose.bones[legs[2].bones[1]]
    knee.rotation_euler = (0.2, -0.1, 0.05)
    knee.keyframe_insert("rotation_euler", index=0, frame=START)
    obj.location = (0.5, 0.25, 0.0)
    s.frame_set(17)
    fcurves_before = [(f.data_path, f.array_index, len(f.keyframe_points)) for f in user_channels.action_fcurves(obj)]
    channels = lambda: [(pb.name, pb.rotation_mode, tuple(pb.location), tuple(pb.rotation_quaternion),  # noqa: E731
                         tuple(pb.rotation_axis_angle), tuple(pb.rotation_euler), tuple(pb.scale))
                        for pb in obj.pose.bones] + [(tuple(obj.location), tuple(obj.rotation_euler))]
    before = channels()
    obj.procedural_legs.live_preview = True
    for f in range(START, 30):
        s.frame_set(f)
    s.frame_set(17)
    assert channels() != before
    assert snapshots.SNAPSHOT_PROPERTY in obj.keys()
    obj.procedural_legs.live_preview = False
    assert channels() == before
    fcurves = user_channels.action_fcurves(obj)
    assert [(f.data_path, f.array_index, len(f.keyframe_points)) for f in fcurves] == fcurves_before
    assert snapshots.SNAPSHOT_PROPERTY not in obj.keys()
    s.frame_set(18)
    s.frame_set(17)
    assert channels() == before


def test_a_fault_inside_the_handler_is_reported_once_and_stops_only_that_rig(capsys):
    plane()
    s = scene()
    bad, _ = hexapod("Bad")
    good, _ = hexapod("Good")
    good.location.x = 3.0
    bad.procedural_legs.live_preview = True
    good.procedural_legs.live_preview = True
    s.frame_set(2)
    capsys.readouterr()
    user = tuple(bad.pose.bones["body"].location)

    def fault(obj):
        if obj.name == "Bad":
            raise ZeroDivisionError("injected")

    preview.fault_hook = fault
    rest_values = snapshots._snapshots[bad.session_uid].values["body"]["location"]
    for f in range(3, 8):
        s.frame_set(f)
    printed = capsys.readouterr().out
    assert printed.count("injected") >= 1 and printed.count("switched off") == 1
    assert not bad.procedural_legs.live_preview
    assert "injected" in preview.status(bad)
    assert tuple(bad.pose.bones["body"].location) == rest_values and user != rest_values
    assert good.procedural_legs.live_preview and preview.status(good) is None
    assert preview.walk_of(good) is not None and 7 in preview.walk_of(good).states
    # Switching it on again clears the message.
    preview.fault_hook = None
    bad.procedural_legs.live_preview = True
    assert preview.status(bad) is None


def test_a_leg_with_a_problem_is_refused_with_its_message():
    plane()
    s = scene()
    obj, legs = hexapod()
    obj.procedural_legs.legs[1].tip_bone = "no_such_bone"
    obj.procedural_legs.live_preview = True
    s.frame_set(3)
    assert not obj.procedural_legs.live_preview
    message = preview.status(obj)
    assert message and "no_such_bone" in message
    try:
        from procedural_legs.blender import problems
    except ImportError:
        return
    expected = problems.leg_problems(obj, 1)
    assert expected and message == getattr(expected[0], "message", str(expected[0]))


def test_cache_memory_is_bounded_and_thinning_keeps_the_result():
    plane()
    s = scene()
    s.frame_end = 200
    obj, _ = hexapod()
    obj.procedural_legs.live_preview = True
    s.frame_set(120)
    reference = pose_snapshot(obj)
    walk = preview.walk_of(obj)
    per_frame = walk.bytes_per_frame
    assert 0 < per_frame < 4096  # a 6-leg state is a couple of kilobytes
    preview.invalidate(obj)
    budget = preview.CACHE_BUDGET
    preview.CACHE_BUDGET = 30 * per_frame
    try:
        s.frame_set(START)
        walk = preview.walk_of(obj)
        assert walk.max_bytes == 30 * per_frame
        for f in range(START, 121):
            s.frame_set(f)
            assert preview.cache_bytes() <= 30 * per_frame
    finally:
        preview.CACHE_BUDGET = budget
    np.testing.assert_allclose(pose_snapshot(obj), reference, atol=1e-6)
    s.frame_set(77)
    s.frame_set(120)
    np.testing.assert_allclose(pose_snapshot(obj), reference, atol=1e-6)


def test_clear_cache_operator_and_panel_section():
    plane()
    s = scene()
    obj, _ = hexapod()
    obj.procedural_legs.live_preview = True
    s.frame_set(9)
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.procedural_legs.clear_cache() == {"FINISHED"}
    walk = preview.walk_of(obj)
    assert walk is not None and cached_once(walk) >= 9  # re-walked to the current frame
    assert callable(preview.draw_preview_section)
    data = preview.latest_overlay_data(obj)
    assert data["footholds"].shape == (6, 3) and data["support"].shape[1] == 3
    origin, vector = data["trend"]
    assert np.all(np.isfinite(origin)) and np.all(np.isfinite(vector))
    assert vector[1] > 0.0  # walking forward, the feet lag behind their rest points: the trend points ahead


def _walk_on(height_at, frames=72, velocity=(0.0, 0.4, 0.0), turn=0.0, x=0.0, name="Hex"):
    """Walk a hexapod with the preview; per frame, measure what Blender shows against the core's state."""
    s = scene()
    s.frame_end = frames
    obj, legs = hexapod(name)
    obj.location.x = x
    obj.procedural_legs.preview_velocity = velocity
    obj.procedural_legs.preview_turn_rate = turn
    obj.procedural_legs.live_preview = True
    rest_lengths = np.linalg.norm(np.diff(chain_world(obj, legs), axis=1), axis=2)
    m = {"write_back": 0.0, "foothold_gap": 0.0, "foothold_moved": 0.0, "length": 0.0,
         "tip_gap_solved": 0.0, "tip_slide_solved": 0.0, "tip_slide": 0.0, "unsolved_planted_frames": 0}
    planted_at, tips_all = {}, []
    for f in range(START, frames + 1):
        s.frame_set(f)
        state = preview.walk_of(obj).states[f]
        chain = chain_world(obj, legs)
        tips = chain[:, -1]
        tips_all.append(tips)
        m["write_back"] = max(m["write_back"], float(np.abs(chain - state.joints[:, : chain.shape[1]]).max()))
        m["length"] = max(m["length"], float(np.abs(np.linalg.norm(np.diff(chain, axis=1), axis=2)
                                                    - rest_lengths).max()))
        for leg in range(len(legs)):
            if state.progress[leg] < 1.0:
                planted_at.pop(leg, None)
                continue
            foot = state.feet[leg]
            m["foothold_gap"] = max(m["foothold_gap"], abs(float(foot[2] - height_at(foot[None, :2])[0])))
            solved = state.ik_status[leg] == 0
            if solved:
                m["tip_gap_solved"] = max(m["tip_gap_solved"], float(np.linalg.norm(tips[leg] - foot)))
            else:
                m["unsolved_planted_frames"] += 1
            if leg in planted_at:
                first_foot, first_tip = planted_at[leg]
                m["foothold_moved"] = max(m["foothold_moved"], float(np.abs(foot - first_foot).max()))
                slide = float(np.linalg.norm(tips[leg] - first_tip))
                m["tip_slide"] = max(m["tip_slide"], slide)
                if solved:
                    m["tip_slide_solved"] = max(m["tip_slide_solved"], slide)
            else:
                planted_at[leg] = (foot.copy(), tips[leg].copy())
    m["steps"] = int(preview.walk_of(obj).states[frames].steps.sum())
    return obj, legs, m, np.array(tips_all)


def _terrain(kind):
    if kind == "slope":
        field = terrain.slope(math.radians(12.0), direction=(0.0, 1.0))
    elif kind == "steps":
        field = terrain.steps(0.04, 0.5, direction=(0.0, 1.0), start=0.8, count=4)
    else:
        field = terrain.noise(0.05, 1.5, seed=2)
    # A fine mesh of the field: linear facets sit within ~0.1 mm of the smooth surface at this spacing.
    resolution = 0.02 if kind != "steps" else 0.01
    scenery.terrain("Terrain", field.height_at, size=(3.0, 5.0), resolution=resolution, center=(0.0, 1.5))
    return field


@pytest.mark.parametrize("kind", ["slope", "steps", "noise"])
def test_on_terrain_planted_feet_sit_on_the_surface_and_the_pose_is_the_cores(kind):
    field = _terrain(kind)
    _, _, m, _ = _walk_on(field.height_at)
    assert m["steps"] >= 6
    assert m["write_back"] < 1e-5  # Blender shows exactly the core's solved joints
    assert m["length"] < 1e-4  # bone lengths kept
    assert m["foothold_gap"] < 1e-3  # raycast footholds on the surface
    assert m["foothold_moved"] == 0.0  # a planted foothold never moves
    assert m["tip_gap_solved"] < 1e-3 and m["tip_slide_solved"] < 1e-3


@pytest.mark.parametrize("kind", ["slope", "steps", "noise"])
def test_on_terrain_planted_tips_never_slide(kind):
    # Every planted chain solved (no over-stretched leg dragging its tip), tips fixed within 1 mm.
    field = _terrain(kind)
    _, _, m, _ = _walk_on(field.height_at)
    assert m["unsolved_planted_frames"] == 0
    assert m["tip_slide"] < 1e-3


def test_feet_never_inside_a_wall_walked_along():
    plane()
    # A low wall right beside the right feet (their rest points are 3 cm from its face), along the walk,
    # and a drift toward it: feet that would land in it land on top of it or beside it, swings clear it.
    lo = np.array([-0.70, -1.5, 0.0])
    hi = np.array([-0.60, 4.5, 0.15])
    scenery.box("Wall", (lo + hi) / 2, hi - lo)
    obj, legs, m, tips = _walk_on(lambda xy: np.zeros(len(xy)), velocity=(-0.03, 0.4, 0.0))
    inside = np.all((tips > lo + 1e-4) & (tips < hi - 1e-4), axis=2)
    assert not inside.any(), np.argwhere(inside)[:5]
    states = preview.walk_of(obj).states
    feet = np.array([states[f].feet for f in sorted(states)])
    assert (np.abs(feet[..., 2] - hi[2]) < 1e-4).any()  # some footholds are on top of the wall
    assert m["length"] < 1e-4 and m["steps"] >= 6


def test_body_moved_by_a_constraint_is_noted_for_the_panel():
    plane()
    s = scene()
    obj, _ = hexapod()
    obj.constraints.new("COPY_LOCATION")
    obj.procedural_legs.live_preview = True
    s.frame_set(2)
    assert "constraints on the object" in preview.walk_of(obj).notice


@pytest.mark.parametrize("limit_degrees", [45.0, 70.0])
def test_feet_land_only_on_surfaces_within_the_slope_limit(limit_degrees):
    # Flat ground up to x = -0.62, then a 60 degree bank rising outward on the right; the rig drifts right.
    scenery.mesh_from_arrays("Flat", np.array([(-0.62, -3, 0), (3, -3, 0), (3, 6, 0), (-0.62, 6, 0)]), [(0, 1, 2, 3)])
    rise = math.tan(math.radians(60.0))
    scenery.mesh_from_arrays("Bank", np.array([(-0.62, -3, 0), (-0.62, 6, 0), (-1.2, 6, 0.58 * rise),
                                               (-1.2, -3, 0.58 * rise)]), [(0, 1, 2, 3)])
    s = scene()
    s.frame_end = 72
    obj, legs = hexapod()
    obj.procedural_legs.slope_limit = math.radians(limit_degrees)
    obj.procedural_legs.preview_velocity = (-0.05, 0.4, 0.0)
    obj.procedural_legs.live_preview = True
    for f in range(START, 73):
        s.frame_set(f)
    states = preview.walk_of(obj).states
    normals = np.array([states[f].normals[states[f].progress >= 1.0] for f in sorted(states)], dtype=object)
    steepest = max(math.degrees(math.acos(min(1.0, float(n[2])))) for frame in normals for n in frame)
    assert steepest <= limit_degrees + 1e-6
    if limit_degrees > 60.0:
        assert steepest > 55.0  # the bank is used when allowed


def test_simulate_range_gives_the_previews_states():
    from procedural_legs.blender import range_walk

    plane()
    s = scene()
    obj, _ = hexapod()
    frames = range_walk.simulate_range(obj, s, bpy.context.evaluated_depsgraph_get(), 5, 20)
    assert [f for f, _ in frames] == list(range(5, 21))
    obj.procedural_legs.live_preview = True
    s.frame_set(20)
    walk = preview.walk_of(obj)
    for f, state in frames:
        s.frame_set(f)
        assert same_state(state, walk.states[f])
