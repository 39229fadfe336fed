"""The bake's direct path (every rig walked without ``frame_set``, channels computed for all frames at once)
against the frame_set path on the same scene: the same channel values and feet. Rigs it cannot take exactly
go through frame_set, and say why (``BakeResult.method`` / ``fallback``); a job may mix both.

Channel values are compared within the float32 rounding of the frame_set path: the preview poses the rig
through mathutils (single precision), the direct path computes in float64 (its feet sit on the core's solved
tips within 1e-6 m). Axis-angle values are compared as rotations: at a zero angle the axis is arbitrary.
"""

from types import SimpleNamespace

import bpy
import numpy as np
import pytest
from mathutils import Euler, Matrix, Quaternion, Vector
from test_bake_helpers import make_rig, record_feet
from walk_checks import same_state

from procedural_legs.blender import (
    action_api,
    bake,
    bake_keys,
    bake_ops,
    body_motion,
    creatures,
    ops,
    pose,
    pose_math,
    range_walk,
    rig_config,
    scene_motion,
)

ROTATION_TOLERANCE = 1e-5  # rad (quaternion components, Euler angles, axis-angle rotations)
LOCATION_TOLERANCE = 1e-6  # m (and scale)
FOOT_TOLERANCE = 1e-5  # m


def keyed_values(obj):
    """{(data_path, index): (F,) key values} of the action ``obj`` plays."""
    out = {}
    for fcurve in action_api.fcurves(action_api.assigned(obj)):
        co = np.empty(2 * len(fcurve.keyframe_points), dtype=np.float32)
        fcurve.keyframe_points.foreach_get("co", co)
        out[(fcurve.data_path, fcurve.array_index)] = co[1::2].astype(np.float64)
    return out


def bake_both_ways(objects, frame_start=None, frame_end=None):
    """[(results, keyed values per rig, feet per rig)] of the frame_set bake then the direct bake of the same
    rigs on the same scene (the first bake restored before the second), over the scene's frames by default."""
    objects = objects if isinstance(objects, list) else [objects]
    scene = bpy.context.scene
    start = scene.frame_start if frame_start is None else frame_start
    end = scene.frame_end if frame_end is None else frame_end
    runs = []
    for direct in (False, True):
        job = bake.BakeJob(scene, objects, start, end, direct=direct)
        job.run()
        runs.append((job.results, [keyed_values(o) for o in objects], [r.feet.copy() for r in job.rigs]))
        for obj in objects:
            bake.restore_previous_action(obj)
    return runs


def rotation_error_bound(mode, values):
    """(F,) bound on the differences of rotation values: ROTATION_TOLERANCE, grown as 1 / |w| near half a
    turn, where the smallest rotation between two nearly opposite directions is ill-conditioned (float32
    rounding of 1e-7 moves its axis by 1e-7 / |w|)."""
    w = np.abs(pose_math.quaternions_of(mode, values)[:, 0])
    return ROTATION_TOLERANCE / np.maximum(w, 0.05)


def assert_same_channels(obj, frame_set, direct):
    assert frame_set.keys() == direct.keys()
    paths = {path for path, _ in frame_set}
    for path in paths:
        size = max(index for p, index in frame_set if p == path) + 1
        a = np.column_stack([frame_set[(path, i)] for i in range(size)])
        b = np.column_stack([direct[(path, i)] for i in range(size)])
        prop = path.rsplit(".", 1)[-1]
        if prop.startswith("rotation"):
            owner = obj.path_resolve(path.rsplit(".", 1)[0]) if path.startswith("pose.bones") else obj
            mode = {"rotation_quaternion": "QUATERNION", "rotation_axis_angle": "AXIS_ANGLE"}.get(
                prop, owner.rotation_mode if owner.rotation_mode not in ("QUATERNION", "AXIS_ANGLE") else "XYZ")
            bound = rotation_error_bound(mode, b)
            if prop == "rotation_axis_angle":  # compared as rotations: at a zero angle the axis is arbitrary
                qa, qb = pose_math.quaternions_of(mode, a), pose_math.quaternions_of(mode, b)
                error = 2.0 * np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", qa, qb)), 0.0, 1.0))
            else:
                error = np.abs(a - b).max(axis=1)
            assert (error <= bound).all(), (path, float((error / bound).max()))
        else:
            assert np.abs(a - b).max() <= LOCATION_TOLERANCE, (path, np.abs(a - b).max())


def assert_direct_matches_frame_set(objects, frame_start=None, frame_end=None):
    (slow, slow_values, slow_feet), (fast, fast_values, fast_feet) = bake_both_ways(objects, frame_start, frame_end)
    assert [r.method for r in slow] == ["frame_set"] * len(slow)
    assert [r.method for r in fast] == ["direct"] * len(fast), [r.fallback for r in fast]
    objects = objects if isinstance(objects, list) else [objects]
    for obj, a, b, feet_a, feet_b in zip(objects, slow_values, fast_values, slow_feet, fast_feet, strict=True):
        assert_same_channels(obj, a, b)
        assert np.abs(feet_a - feet_b).max() <= FOOT_TOLERANCE
    return fast


# -- the same values either way ----------------------------------------------------------------------


@pytest.mark.parametrize("mode", ["QUATERNION", "XYZ", "ZXY", "AXIS_ANGLE"])
def test_each_rotation_mode(mode):
    assert_direct_matches_frame_set(make_rig(rotation_mode=mode))


def test_users_action_moving_the_object():
    obj = make_rig(walk="ACTION")
    assert_direct_matches_frame_set(obj)


def test_body_bone_with_keyframes():
    obj = make_rig(walk=None, rotation_mode="YXZ")
    body = obj.pose.bones["body"]
    for frame, y, z, yaw in ((1, 0.0, 0.0, 0.0), (30, 0.5, 0.05, 0.2), (60, 1.2, 0.0, 0.4)):
        body.location = (0.0, y, z)
        body.rotation_euler = (0.0, 0.0, yaw)
        body.keyframe_insert("location", frame=frame)
        body.keyframe_insert("rotation_euler", frame=frame)
    body.location, body.rotation_euler = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    assert_direct_matches_frame_set(obj)


def test_body_on_a_follow_path_walks_its_body_track():
    obj = make_rig(walk=None)
    curve = scene_motion.path_curve("Path", scene_motion.smooth_path(((0.0, 0.0), (0.0, 0.8), (0.3, 1.6), (0.9, 2.2)),
                                                           spacing=0.05))
    scene_motion.follow_path(obj, curve, 1, 60)
    assert body_motion.body_motion_sources(obj, "body")
    assert_direct_matches_frame_set(obj)


def test_scaled_and_rotated_object_with_the_preview_walk():
    obj = make_rig(rotation_mode="XYZ")
    obj.scale = (1.3, 1.3, 1.3)
    obj.rotation_euler = (0.0, 0.0, 0.5)
    obj.location = (2.0, 1.0, 0.1)
    obj.procedural_legs.preview_turn_rate = 0.3
    assert_direct_matches_frame_set(obj)


def test_legs_hanging_from_unconnected_bones_with_roll():
    assert_direct_matches_frame_set(make_rig("QUADRUPED"))


def test_aligned_feet_on_a_slope():
    obj = make_rig(ground=False)
    mesh = bpy.data.meshes.new("Slope")
    mesh.from_pydata([(-20, -20, -2.0), (20, -20, -2.0), (20, 20, 2.0), (-20, 20, 2.0)], [], [(0, 1, 2, 3)])
    bpy.context.scene.collection.objects.link(bpy.data.objects.new("Slope", mesh))
    obj.procedural_legs.align_feet = True
    assert_direct_matches_frame_set(obj)


def object_bodied_rig(frames=(1, 40)):
    """Two pairs of legs hanging from no bone: the armature object itself is the body."""
    bones, legs = creatures.insect_bones(pairs=2)
    bones = [creatures.BoneSpec(b.name, b.head, b.tail, "" if b.parent == "body" else b.parent, b.connected)
             for b in bones if b.name != "body"]
    obj = creatures.build_armature("Plain", bones, rotation_mode="ZXY")
    for leg in legs:
        ops.add_leg(obj, leg.bones[-1], len(leg.bones))
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = frames
    mesh = bpy.data.meshes.new("Ground")
    mesh.from_pydata([(-50, -50, 0), (50, -50, 0), (50, 50, 0), (-50, 50, 0)], [], [(0, 1, 2, 3)])
    bpy.context.scene.collection.objects.link(bpy.data.objects.new("Ground", mesh))
    assert rig_config.RigSetup.build(obj).body_bone is None
    return obj


def test_object_as_the_body_moved_by_its_action():
    obj = object_bodied_rig()
    for frame in (1, 40):
        obj.location = (0.0, 0.03 * (frame - 1), 0.0)
        obj.keyframe_insert("location", frame=frame)
    obj.rotation_mode = "AXIS_ANGLE"
    assert_direct_matches_frame_set(obj)


def test_object_as_the_body_on_a_follow_path_walks_its_solved_feet():
    # The preview writes its body offset into the object's own channels here: its body track stays valid.
    obj = object_bodied_rig()
    obj.rotation_mode = "XZY"
    route = scene_motion.smooth_path(((0.0, 0.0), (0.2, 0.6), (0.6, 1.2)), spacing=0.05)
    curve = scene_motion.path_curve("Path", route)
    scene_motion.follow_path(obj, curve, 1, 40)
    assert body_motion.body_writable(obj, None)  # the preview's offset goes under the constraint
    scene = bpy.context.scene
    states = range_walk.simulate_range(obj, scene, bpy.context.evaluated_depsgraph_get(), 1, 40)
    tips = np.array([state.joints[:, -1] for _, state in states])
    assert np.ptp(tips[:, :, 1]) > 0.5  # it walks along the path
    assert_direct_matches_frame_set(obj)
    job = bake.BakeJob(scene, obj, 1, 40)
    job.run()
    assert job.result.method == "direct"
    assert np.abs(job.rigs[0].feet - tips).max() < 1e-6
    assert np.abs(record_feet(obj, range(1, 41), preview=False) - tips).max() < bake_keys.EXACT_TOLERANCE


def test_a_bake_range_inside_the_scene_range_walks_from_the_scene_start():
    assert_direct_matches_frame_set(make_rig(walk="ACTION", frames=(1, 60)), 20, 45)


def test_frames_before_the_scene_start_hold_the_start_state():
    assert_direct_matches_frame_set(make_rig(walk="ACTION", frames=(10, 40)), 5, 25)


def test_range_walks_give_the_cached_walks_states_in_any_order():
    # walk_to steps on from where it was (its body inputs computed ahead); a frame behind it starts again from
    # the walk's cache. Either way: the states Walk.state_at (the preview's path) gives.
    obj = make_rig(walk="ACTION", frames=(1, 150))
    scene = bpy.context.scene
    depsgraph = bpy.context.evaluated_depsgraph_get()
    walk = range_walk.RangeWalk(obj, scene, depsgraph, frame_end=150)
    reference = range_walk.RangeWalk(obj, scene, depsgraph)
    for frame in (1, 2, 3, 70, 71, 150, 40, 41, 149):
        (state,) = range_walk.walk_to([walk], scene, depsgraph, frame)
        expected = reference.walk.state_at(obj, scene, depsgraph, reference.snapshot, frame, reference.ground,
                                           reference.animated)
        assert walk.frame == frame and same_state(state, expected), frame


def test_a_body_failing_later_stops_the_walk_at_that_frame(monkeypatch):
    obj = make_rig(frames=(1, 40))
    scene = bpy.context.scene
    depsgraph = bpy.context.evaluated_depsgraph_get()
    walks = [range_walk.RangeWalk(obj, scene, depsgraph, frame_end=40)]
    body_matrix = walks[0].walk.body_matrix

    def failing(obj, evaluated, snapshot, frame, animated, scene):
        if frame >= 30:
            raise ValueError(f"no body at frame {frame}")
        return body_matrix(obj, evaluated, snapshot, frame, animated, scene)

    monkeypatch.setattr(walks[0].walk, "body_matrix", failing)
    for frame in range(1, 30):  # the inputs computed ahead reach frame 30: the walk goes on up to it
        assert range_walk.walk_to(walks, scene, depsgraph, frame)[0] is not None
    assert walks[0].error is None
    assert range_walk.walk_to(walks, scene, depsgraph, 30) == [None]
    assert "frame 30" in str(walks[0].error) and walks[0].frame == 29


def test_direct_feet_are_the_solved_tips():
    obj = make_rig(frames=(1, 80))
    scene = bpy.context.scene
    states = range_walk.simulate_range(obj, scene, bpy.context.evaluated_depsgraph_get(), 1, 80)
    job = bake.BakeJob(scene, obj, 1, 80)
    job.run()
    assert job.result.method == "direct"
    tips = np.array([state.joints[:, -1] for _, state in states])
    assert np.abs(job.rigs[0].feet - tips).max() < 1e-6


# -- refusals fall back to frame_set ---------------------------------------------------------------


def _nla_strip(obj):
    other = bpy.data.actions.new("Other")
    track = obj.animation_data.nla_tracks.new()
    track.strips.new("Other", 1, other)


def _driver(obj):
    obj.driver_add("pass_index").driver.expression = "frame"


def _constrained_leg(obj):
    obj.pose.bones["leg2_2.L"].constraints.new("LIMIT_ROTATION")


def _moving_ground(obj):
    ground = bpy.data.objects["Ground"]
    ground.keyframe_insert("location", frame=1)
    ground.location.z = 0.2
    ground.keyframe_insert("location", frame=60)


def _keyed_bool(obj):
    obj.keyframe_insert("hide_render", frame=1)


def _no_inherit_rotation(obj):
    obj.data.bones["leg1_2.R"].use_inherit_rotation = False


@pytest.mark.parametrize(("spoil", "reason"), [
    (_nla_strip, "NLA"), (_driver, "drivers"), (_constrained_leg, "constraints"), (_moving_ground, "ground"),
    (_keyed_bool, "not a number"), (_no_inherit_rotation, "inherit"),
])
def test_what_the_direct_path_cannot_reproduce_goes_through_frame_set(spoil, reason):
    obj = make_rig(frames=(1, 30))
    spoil(obj)
    preview = record_feet(obj, range(1, 31), preview=True)
    result = bake.bake(obj)
    assert result.method == "frame_set" and reason in result.fallback
    assert np.abs(record_feet(obj, range(1, 31), preview=False) - preview).max() < bake_keys.EXACT_TOLERANCE


def test_a_body_track_rig_baked_past_the_scene_range_goes_through_frame_set():
    obj = make_rig(walk=None, frames=(1, 40))
    curve = scene_motion.path_curve("Path", scene_motion.smooth_path(((0.0, 0.0), (0.0, 1.0)), spacing=0.05))
    scene_motion.follow_path(obj, curve, 1, 40)
    result = bake.bake(obj, 1, 50)
    assert result.method == "frame_set" and "range" in result.fallback


def test_a_job_mixing_both_paths():
    first = make_rig(name="First")
    second = make_rig(name="Second")
    second.location.x = 3.0
    _constrained_leg(second)
    preview = {o.name: record_feet(o, range(1, 61), preview=True) for o in (first, second)}
    for obj in (first, second):
        obj.procedural_legs.live_preview = False
    results = bake.bake_many([first, second])
    assert [r.method for r in results] == ["direct", "frame_set"]
    for obj in (first, second):
        assert not obj.procedural_legs.live_preview
        feet = record_feet(obj, range(1, 61), preview=False)
        assert np.abs(feet - preview[obj.name]).max() < bake_keys.EXACT_TOLERANCE


def test_switched_off_the_direct_path_is_not_used():
    result = bake.bake(make_rig(frames=(1, 20)), direct=False)
    assert result.method == "frame_set" and result.fallback


def test_the_report_says_when_and_why_a_rig_was_baked_frame_by_frame():
    reports = []
    stand_in = SimpleNamespace(report=lambda kind, message: reports.append((kind, message)))
    obj = make_rig(frames=(1, 20))
    job = bake.BakeJob(bpy.context.scene, obj, 1, 20)
    job.run()
    bake_ops.PROCEDURAL_LEGS_OT_bake._finished(stand_in, job)
    assert reports[-1][0] == {"INFO"} and "frame by frame" not in reports[-1][1]
    _driver(obj)
    job = bake.BakeJob(bpy.context.scene, obj, 1, 20)
    job.run()
    bake_ops.PROCEDURAL_LEGS_OT_bake._finished(stand_in, job)
    assert reports[-1][0] == {"INFO"} and "baked frame by frame: it has drivers" in reports[-1][1]


# -- the vectorised pose math against mathutils -----------------------------------------------------


def _random_quaternions(rng, count):
    q = rng.normal(size=(count, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


@pytest.mark.parametrize("mode", ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"])
def test_euler_conversions_pick_what_mathutils_picks(mode):
    q = _random_quaternions(np.random.default_rng(3), 400)
    reference = np.array([tuple(Quaternion(v).to_euler(mode)) for v in q])
    away_from_lock = np.abs(np.cos(reference[:, "XYZ".index(mode[1])])) > 0.1  # float32 is coarse near the lock
    assert np.abs(pose_math.euler_of(q, mode) - reference)[away_from_lock].max() < 1e-5
    back = pose_math.quaternions_of(mode, reference)
    expected = np.array([tuple(Euler(e, mode).to_quaternion()) for e in reference])
    assert np.minimum(np.abs(back - expected).max(axis=1), np.abs(back + expected).max(axis=1)).max() < 1e-6


def test_bases_split_and_compose_as_mathutils_does():
    rng = np.random.default_rng(4)
    q = _random_quaternions(rng, 200)
    location, scale = rng.normal(size=(200, 3)), rng.uniform(0.5, 2.0, size=(200, 3))
    composed = pose_math.basis_matrices(200, "QUATERNION", tuple(location.T), tuple(q.T), tuple(scale.T))
    expected = np.array([Matrix.LocRotScale(Vector(a), Quaternion(b), Vector(c)) for a, b, c in zip(
        location, q, scale, strict=True)])
    assert np.abs(composed - expected).max() < 1e-6
    loc, rotation, size = pose_math.decompose_bases(composed, "QUATERNION")
    parts = [Matrix(m.tolist()).decompose() for m in composed]
    assert np.abs(loc - [tuple(p[0]) for p in parts]).max() < 1e-6
    assert np.abs(rotation - [tuple(p[1]) for p in parts]).max() < 1e-6
    assert np.abs(size - [tuple(p[2]) for p in parts]).max() < 1e-6


@pytest.mark.parametrize("channels", ["rest", "moved", "animated"])
def test_batched_rotations_equal_the_per_frame_ones(channels):
    obj, legs = creatures.build_creature("QUADRUPED")
    chains = [leg.bones for leg in legs]
    writer = pose.ChainWriter(obj, chains)
    rng = np.random.default_rng(5)
    rest = np.array([[tuple(obj.data.bones[n].head_local) for n in c] + [tuple(obj.data.bones[c[-1]].tail_local)]
                     for c in chains])
    joints = rest + 0.02 * rng.normal(size=(7, *rest.shape))
    parents = np.array([np.array(obj.data.bones[c[0]].parent.matrix_local) for c in chains])
    ones = {n: (1.0, 1.0, 1.0) for n in writer.bone_names}
    zeros = {n: (0.0, 0.0, 0.0) for n in writer.bone_names}
    if channels == "moved":  # the user's own location (unconnected bones) and scale, the same on every frame
        zeros = {n: tuple(0.01 * rng.normal(size=3)) for n in writer.bone_names}
        ones = {n: tuple(rng.uniform(0.8, 1.2, size=3)) for n in writer.bone_names}
    elif channels == "animated":  # different on every frame
        zeros = {n: 0.01 * rng.normal(size=(len(joints), 3)) for n in writer.bone_names}
        ones = {n: rng.uniform(0.8, 1.2, size=(len(joints), 3)) for n in writer.bone_names}
    quats, matrices = writer.rotations_batched(joints, parents, zeros, ones)
    for f in range(len(joints)):
        at = {n: v[f] if isinstance(v, np.ndarray) else v for n, v in zeros.items()}
        scale = {n: tuple(v[f]) if isinstance(v, np.ndarray) else v for n, v in ones.items()}
        one, one_matrices = writer.rotations(joints[f], parents, at, scale)
        for name in writer.bone_names:
            assert np.abs(quats[name][f] - np.array(one[name])).max() < 1e-5
            assert np.abs(matrices[name][f] - np.array(one_matrices[name])).max() < 1e-5
    tails = writer.tip_tails(matrices)  # (F, L, 3): the tip bones' tails
    for leg, chain in enumerate(chains):
        tip = matrices[chain[-1]]
        expected = tip[:, :3, 1] * obj.data.bones[chain[-1]].length + tip[:, :3, 3]
        assert np.abs(tails[:, leg] - expected).max() < 1e-6


# -- errors and cancels leave nothing behind, either way -------------------------------------------


def _rig_state(obj):
    anim = obj.animation_data
    return (sorted(a.name for a in bpy.data.actions), anim.action.name if anim and anim.action else None,
            obj.procedural_legs.live_preview, bpy.context.scene.frame_current)


@pytest.mark.parametrize("direct", [True, False])
def test_a_walk_failing_half_way_rolls_back(direct, monkeypatch):
    from procedural_legs.blender import preview

    obj = make_rig(frames=(1, 40))
    before = _rig_state(obj)
    calls = []

    def fault(rig):
        calls.append(rig.name)
        if len(calls) == 20:
            raise ValueError("injected")

    monkeypatch.setattr(preview, "fault_hook", fault)
    with pytest.raises(bake_keys.BakeError, match="injected"):
        bake.bake(obj, direct=direct)
    monkeypatch.setattr(preview, "fault_hook", None)
    assert _rig_state(obj) == before


@pytest.mark.parametrize("direct", [True, False])
def test_cancel_during_sampling_rolls_back(direct):
    obj = make_rig(frames=(1, 60))
    obj.procedural_legs.live_preview = True
    before = _rig_state(obj)
    job = bake.BakeJob(bpy.context.scene, obj, 1, 60, direct=direct)
    steps = job.steps()
    for _ in range(4):
        next(steps)
    job.cancel()
    assert _rig_state(obj) == before
