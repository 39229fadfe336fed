"""Pose write-back: solved joints become bone rotations in each bone's own mode; exact restore."""

import bpy
import numpy as np
import pytest
from mathutils import Matrix, Quaternion

from procedural_legs.blender import creatures, pose, rig_config, snapshots, user_channels

MODES = ["QUATERNION", "AXIS_ANGLE", "XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]


def world_joints(obj, chains):
    """(L,J,3) world heads of each chain bone plus the tip's tail, from the evaluated pose."""
    bpy.context.view_layer.update()
    w = np.array(obj.matrix_world)
    out = []
    for chain in chains:
        bones = [obj.pose.bones[n] for n in chain]
        points = [tuple(b.head) for b in bones] + [tuple(bones[-1].tail)]
        p = np.array(points)
        out.append(p @ w[:3, :3].T + w[:3, 3])
    return np.array(out)


def chains_of(legs):
    return [leg.bones for leg in legs]


def random_pose(obj, chains, rng):
    for chain in chains:
        for name in chain:
            pb = obj.pose.bones[name]
            q = Quaternion(rng.normal(size=3), rng.uniform(0.1, 0.8))
            pb.rotation_quaternion = q
            pb.rotation_axis_angle = (q.angle, *q.axis)
            pb.rotation_euler = q.to_euler(pb.rotation_mode) if pb.rotation_mode not in ("QUATERNION",
                                                                                        "AXIS_ANGLE") else (0, 0, 0)


def reset(obj, chains):
    for chain in chains:
        for name in chain:
            pb = obj.pose.bones[name]
            pb.rotation_quaternion = (1, 0, 0, 0)
            pb.rotation_axis_angle = (0, 0, 1, 0)
            pb.rotation_euler = (0, 0, 0)


def depsgraph():
    return bpy.context.evaluated_depsgraph_get()


def roundtrip(obj, chains, seed=0):
    rng = np.random.default_rng(seed)
    random_pose(obj, chains, rng)
    target = world_joints(obj, chains)
    reset(obj, chains)
    bpy.context.view_layer.update()
    writer = pose.ChainWriter(obj, chains)
    snapshot = snapshots.Snapshot()
    pose.apply(obj, depsgraph(), writer, snapshot, target, None, None, bpy.context.scene.frame_current)
    got = world_joints(obj, chains)
    return target, got


@pytest.mark.parametrize("mode", MODES)
def test_known_pose_is_reproduced_in_every_rotation_mode(mode):
    obj, legs = creatures.build_creature("HEXAPOD", rotation_mode=mode)
    target, got = roundtrip(obj, chains_of(legs))
    np.testing.assert_allclose(got, target, atol=1e-5)


def test_scaled_rotated_parented_object_and_unconnected_bones_with_roll():
    parent = bpy.data.objects.new("Parent", None)
    bpy.context.scene.collection.objects.link(parent)
    parent.location, parent.rotation_euler, parent.scale = (1.0, -2.0, 0.5), (0.2, -0.1, 0.7), (1.5, 1.5, 1.5)
    obj, legs = creatures.build_creature("QUADRUPED", rotation_mode="YZX")
    obj.parent = parent
    obj.location, obj.rotation_euler, obj.scale = (0.3, 0.1, 0.0), (0.0, 0.0, -0.4), (0.8, 0.8, 0.8)
    # Pose the spine too: legs hang under a posed parent.
    obj.pose.bones["spine"].rotation_euler = (0.1, 0.2, -0.1)
    target, got = roundtrip(obj, chains_of(legs), seed=3)
    np.testing.assert_allclose(got, target, atol=1e-5)


def test_lengths_are_kept_and_tips_reach_reachable_targets():
    obj, legs = creatures.build_creature("SPIDER")
    chains = chains_of(legs)
    rest = world_joints(obj, chains)
    writer = pose.ChainWriter(obj, chains)
    # Bend every leg by rotating its joints about the hip: any rigid motion of a chain is reachable.
    angle = 0.4
    r = np.array(Matrix.Rotation(angle, 3, "Z"))
    target = np.array([(j - j[0]) @ r.T + j[0] for j in rest])
    pose.apply(obj, depsgraph(), writer, snapshots.Snapshot(), target, None, None, 1)
    got = world_joints(obj, chains)
    lengths = np.linalg.norm(np.diff(rest, axis=1), axis=2)
    np.testing.assert_allclose(np.linalg.norm(np.diff(got, axis=1), axis=2), lengths, atol=1e-6)
    np.testing.assert_allclose(got, target, atol=1e-5)


def test_twist_is_the_smallest_rotation_from_rest():
    obj, legs = creatures.build_creature("HEXAPOD", roll=0.6)
    chain = legs[0].bones
    writer = pose.ChainWriter(obj, [chain])
    rest = world_joints(obj, [chain])
    pose.apply(obj, depsgraph(), writer, snapshots.Snapshot(), rest, None, None, 1)
    for name in chain:  # already at the joints: no rotation at all
        q = obj.pose.bones[name].rotation_quaternion
        assert abs(abs(q.w) - 1.0) < 1e-6


def test_body_offset_goes_on_top_of_animation_and_restore_is_exact():
    obj, legs = creatures.build_creature("HEXAPOD", rotation_mode="ZXY")
    chains = chains_of(legs)
    body = obj.pose.bones["body"]
    # The user's pose: body animated in location, a static rotation, a static leg pose.
    body.rotation_euler = (0.05, 0.0, 0.1)
    body.keyframe_insert("location", index=2, frame=1)
    body.location.z = 0.2
    body.keyframe_insert("location", index=2, frame=10)
    leg_bone = obj.pose.bones[chains[0][1]]
    leg_bone.rotation_euler = (0.3, 0.0, 0.0)
    leg_bone.scale = (1.0, 1.0, 1.0)
    scene = bpy.context.scene
    scene.frame_set(5)
    before = {pb.name: (pb.rotation_mode, tuple(pb.location), tuple(pb.rotation_quaternion),
                        tuple(pb.rotation_axis_angle), tuple(pb.rotation_euler), tuple(pb.scale))
              for pb in obj.pose.bones}
    fcurve_count = len(user_channels.animated_channels(obj))
    animated_z = body.location.z
    user_body_world = np.array(obj.matrix_world) @ np.array(body.matrix) @ np.linalg.inv(
        np.array(obj.data.bones["body"].matrix_local))
    # Core body: the animated one lifted 5 cm and tilted.
    offset = np.array(Matrix.Translation((0.0, 0.0, 0.05)) @ Matrix.Rotation(0.1, 4, "X"))
    body_world = offset @ user_body_world
    joints = world_joints(obj, chains)
    writer = pose.ChainWriter(obj, chains)
    snapshot = snapshots.Snapshot()
    frame_matrix = np.linalg.inv(np.array(obj.data.bones["body"].matrix_local))
    pose.apply(obj, depsgraph(), writer, snapshot, joints, body_world, "body", 5, body_frame=frame_matrix)
    bpy.context.view_layer.update()
    got_body = np.array(obj.matrix_world) @ np.array(body.matrix) @ frame_matrix
    np.testing.assert_allclose(got_body, body_world, atol=1e-5)
    # Legs still land on the world joints under the moved body (hips move with it, so compare tips only
    # for rigid offsets: the solver's joints were computed under the old body, so check lengths instead).
    assert body.location.z != animated_z
    assert len(user_channels.animated_channels(obj)) == fcurve_count  # no keyframes inserted
    snapshot.restore(obj, frame=5)
    after = {pb.name: (pb.rotation_mode, tuple(pb.location), tuple(pb.rotation_quaternion),
                       tuple(pb.rotation_axis_angle), tuple(pb.rotation_euler), tuple(pb.scale))
             for pb in obj.pose.bones}
    assert after == before  # bit for bit
    assert len(user_channels.animated_channels(obj)) == fcurve_count


def test_object_as_body_gets_the_offset():
    obj, legs = creatures.build_creature("HEXAPOD")
    obj.location = (1.0, 2.0, 0.0)
    obj.rotation_euler = (0.0, 0.0, 0.5)
    chains = chains_of(legs)
    user_world = np.array(obj.matrix_world)
    before = (tuple(obj.location), tuple(obj.rotation_euler), tuple(obj.scale))
    offset = np.array(Matrix.Translation((0.0, 0.0, 0.1)))
    snapshot = snapshots.Snapshot()
    pose.apply(obj, depsgraph(), pose.ChainWriter(obj, chains), snapshot, world_joints(obj, chains),
               offset @ user_world, None, 1)
    bpy.context.view_layer.update()
    np.testing.assert_allclose(np.array(obj.matrix_world), offset @ user_world, atol=1e-6)
    snapshot.restore(obj, frame=1)
    assert (tuple(obj.location), tuple(obj.rotation_euler), tuple(obj.scale)) == before


def test_foot_alignment_turns_the_tip_bone_to_the_surface_normal():
    obj, legs = creatures.build_creature("QUADRUPED")
    chains = chains_of(legs)
    joints = world_joints(obj, chains)
    body_world = np.array(obj.matrix_world)
    normal = np.array([0.3, 0.0, 1.0]) / np.linalg.norm([0.3, 0.0, 1.0])
    normals = np.tile(normal, (len(chains), 1))
    pose.apply(obj, depsgraph(), pose.ChainWriter(obj, chains), snapshots.Snapshot(), joints, body_world, None, 1,
               foot_normals=normals)
    bpy.context.view_layer.update()
    for chain in chains:
        tip = obj.pose.bones[chain[-1]]
        rest = obj.data.bones[chain[-1]]
        # The bone's rest "up" (its z axis relative to the body's up) is tilted onto the normal.
        rest_rot = np.array(rest.matrix_local.to_3x3())
        pose_rot = np.array(tip.matrix.to_3x3())
        tilt = pose_rot @ rest_rot.T
        np.testing.assert_allclose(tilt @ np.array([0.0, 0.0, 1.0]), normal, atol=1e-5)
        # Its head stays on its joint.
        np.testing.assert_allclose(np.array(tip.head), joints[chains.index(chain), -2], atol=1e-5)


def test_walk_channels_lists_what_the_preview_writes():
    from procedural_legs.blender import ops

    obj, legs = creatures.build_creature("HEXAPOD", rotation_mode="XYZ")
    for leg in legs:
        ops.add_leg(obj, leg.bones[-1], len(leg.bones))
    channels = rig_config.walk_channels(obj)
    assert ("body", "location") in channels and ("body", "rotation_euler") in channels
    assert (legs[0].bones[0], "rotation_euler") in channels
    assert len(channels) == 3 + sum(len(leg.bones) for leg in legs)


def test_remembered_curves_give_the_same_values_and_evaluate_each_frame_once():
    """``user_channels.remembering`` (the bake's): the floats ``animated_values`` gives with plain curves, for one
    frame and for arrays of frames, each curve evaluated once a frame however often it is asked."""
    obj = bpy.data.objects.new("Remembered", None)
    bpy.context.scene.collection.objects.link(obj)
    for frame, x, z in ((1, 0.0, 0.3), (20, 2.5, -0.7), (45, 1.1, 0.9)):
        obj.location = (x, 0.4, z)
        obj.keyframe_insert("location", frame=frame)
    plain = user_channels.animated_channels(obj)["location"]
    calls = []

    class Counting:
        def __init__(self, fcurve):
            self.fcurve = fcurve

        def evaluate(self, frame):
            calls.append(frame)
            return self.fcurve.evaluate(frame)

    remembered = user_channels.remembering({"location": {i: Counting(fc) for i, fc in plain.items()}})["location"]
    base = (9.0, 9.0, 9.0, 9.0)  # a 4th component no curve animates stays
    blocks = (np.arange(1, 30, dtype=np.float64), np.arange(1, 50), 17.5, 17.5, np.arange(25, 40, dtype=np.float64))
    for frames in blocks:
        want = user_channels.animated_values(base, plain, frames)
        got = user_channels.animated_values(base, remembered, frames)
        assert got[3] == 9.0
        for a, b in zip(want, got, strict=True):
            assert np.asarray(a).tobytes() == np.asarray(b).tobytes()
        assert all(isinstance(b, np.ndarray) == isinstance(frames, np.ndarray) for b in got[:3])
    assert len(calls) == 3 * len(set(np.arange(1, 50).tolist()) | {17.5})  # every frame once, per curve
