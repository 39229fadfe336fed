"""The sparse bake (issue 14 item 2): keyfit's Bezier keys on every channel, the baked playback within the
tolerance of the live walk on every frame (checked by the bake and here), far fewer keys than a key per
frame or the reduced bake; the default key mode is unchanged."""

import bpy
import numpy as np
import pytest
from test_bake_helpers import action_fcurves, make_rig, record_feet
from test_cli import run_cli, save_rig_file

from procedural_legs.blender import bake, rig

FRAMES = list(range(1, 121))


def keys_of(obj):
    return sum(len(fc.keyframe_points) for fc in action_fcurves(obj))


@pytest.mark.parametrize("tolerance", [0.001, 0.003])
def test_sparse_keys_keep_the_feet_within_the_tolerance_on_every_frame(tolerance):
    obj = make_rig(frames=(1, 120))
    preview = record_feet(obj, FRAMES, preview=True)
    result = bake.bake(obj, mode="SPARSE", tolerance=tolerance)
    assert result.verified and result.max_foot_error <= tolerance
    played = record_feet(obj, FRAMES, preview=False)
    assert np.linalg.norm(played - preview, axis=2).max() <= tolerance
    assert np.ptp(played[:, :, 1]) > 0.3  # it walks
    curves = action_fcurves(obj)
    assert result.keys == keys_of(obj) < 0.25 * len(curves) * len(FRAMES)
    for fcurve in curves:
        if fcurve.data_path == '["tag"]':  # the user's own curve, carried as they keyed it (linear)
            continue
        points = fcurve.keyframe_points
        assert {p.interpolation for p in points} == {"BEZIER"}
        values = np.array([[*p.co, *p.handle_left, *p.handle_right] for p in points])
        assert np.all(np.isfinite(values))


def test_sparse_uses_fewer_keys_than_reduced():
    obj = make_rig(frames=(1, 120))
    reduced = bake.bake(obj, mode="REDUCE", tolerance=0.001)
    bake.restore_previous_action(obj)
    sparse = bake.bake(obj, mode="SPARSE", tolerance=0.001)
    assert sparse.verified and reduced.verified
    assert sparse.keys < 0.6 * reduced.keys


def test_a_standing_rig_bakes_one_or_two_keys_per_curve():
    obj = make_rig(walk=None)
    preview = record_feet(obj, FRAMES[:60], preview=True)
    result = bake.bake(obj, 1, 60, mode="SPARSE")
    assert result.verified
    assert {len(fc.keyframe_points) for fc in action_fcurves(obj)} <= {1, 2}
    played = record_feet(obj, FRAMES[:60], preview=False)
    assert np.linalg.norm(played - preview, axis=2).max() <= bake.DEFAULT_TOLERANCE


def test_the_operator_offers_sparse_and_keeps_its_default():
    props = bpy.ops.procedural_legs.bake.get_rna_type().properties["key_mode"]
    assert "SPARSE" in {item.identifier for item in props.enum_items}
    assert props.default == "EVERY"
    obj = make_rig(frames=(1, 40))
    assert bpy.ops.procedural_legs.bake(key_mode="SPARSE") == {"FINISHED"}
    assert obj.animation_data.action == obj.procedural_legs.bake_action


def test_the_command_line_bakes_sparse_keys(tmp_path):
    source = save_rig_file(tmp_path / "rig.blend", frames=(1, 40))
    code, _, err = run_cli("bake", source, "--sparse", "0.002")
    assert code == 0, err
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "rig_baked.blend"))
    obj = bpy.data.objects["Hexapod"]
    points = [p for fc in action_fcurves(obj) for p in fc.keyframe_points if fc.data_path != '["tag"]']
    assert points and {p.interpolation for p in points} == {"BEZIER"}  # the walk's; the user's curve is linear
    assert len(points) < 0.5 * len(action_fcurves(obj)) * 40
    code, _, err = run_cli("bake", source, "--sparse", "0", "--overwrite")
    assert code != 0 and "--sparse needs a tolerance above 0" in err


def _pose_rotations(obj, frames, *, preview):
    """(F, B, 4) every pose bone's quaternion and (F, 3) the body bone's location at each frame."""
    scene = bpy.context.scene
    obj.procedural_legs.live_preview = preview
    rotations, body = [], []
    for frame in frames:
        scene.frame_set(frame)
        rotations.append([tuple(b.rotation_quaternion) for b in obj.pose.bones])
        body.append(tuple(obj.pose.bones["body"].location))
    return np.array(rotations), np.array(body)


def test_keys_per_fcurve_per_step_and_the_playback_within_1_mm_and_half_a_degree():
    """Issue 14 item 2's target on a hexapod walking 240 frames at 0.6 m/s: at most five keys per F-curve per
    step on every F-curve (a leg's joints against its own steps), a lift, an apex and a landing per step. The legs'
    rotations are fitted together against their feet (each within half a degree once Blender normalises it), keyed
    at the same frames: measured 4.1 keys a step at most (the fore legs, the longest stance; 5.6 with each rotation
    fitted alone within its share of the foot tolerance), 3.3 on average; on bench_bake's rough terrain the legs'
    channels 4.9 at most per own step, 4.3 on average, the sample hexapod's 4.6 and 4.2."""
    frames = list(range(1, 241))
    obj = make_rig(frames=(1, 240))
    live = record_feet(obj, frames, preview=True)
    live_rotations, live_body = _pose_rotations(obj, frames, preview=True)
    moving = np.linalg.norm(np.diff(live, axis=0), axis=2) > 1e-4
    steps = (np.diff(moving.astype(np.int8), axis=0) == 1).sum(axis=0) + moving[0]
    assert steps.min() >= 8
    result = bake.bake(obj, mode="SPARSE", tolerance=0.001)
    assert result.verified
    leg_of = {name: i for i, leg in enumerate(obj.procedural_legs.legs)
              for name in rig.chain_bone_names(obj, leg.tip_bone, leg.chain_length)}
    per_step = []
    leg_keys = {}  # leg: the key frames of its rotations' F-curves (one set: shared)
    for fcurve in action_fcurves(obj):
        path = fcurve.data_path
        bone = path.split('"')[1] if path.startswith('pose.bones["') else None
        keys = len(fcurve.keyframe_points)
        per_step.append(keys / steps.mean())
        assert keys / (steps[leg_of[bone]] if bone in leg_of else steps.mean()) <= 5.0, path
        if bone in leg_of:
            leg_keys.setdefault(leg_of[bone], set()).add(tuple(p.co[0] for p in fcurve.keyframe_points))
    assert np.mean(per_step) <= 3.5
    assert sorted(leg_keys) == list(range(6)) and all(len(frames) == 1 for frames in leg_keys.values())
    played = record_feet(obj, frames, preview=False)
    assert np.linalg.norm(played - live, axis=2).max() <= 0.001
    rotations, body = _pose_rotations(obj, frames, preview=False)
    dots = np.abs(np.sum(rotations * live_rotations, axis=2))
    dots /= np.linalg.norm(rotations, axis=2) * np.linalg.norm(live_rotations, axis=2)
    assert np.degrees(2.0 * np.arccos(np.clip(dots, 0.0, 1.0))).max() <= 0.5
    assert np.linalg.norm(body - live_body, axis=1).max() <= 0.001


def test_a_leg_numpy_cannot_pose_is_fitted_channel_by_channel():
    """A leg whose foot the rig's kinematics in numpy does not put where Blender does (a Limit Rotation constraint
    on its knee, which the walk's rotations do not know of) is fitted channel by channel as before; the other five
    legs against their feet; the bake within the tolerance on every frame, as the live walk plays."""
    obj = make_rig(frames=(1, 120))
    knee = obj.procedural_legs.legs[0].tip_bone
    limit = obj.pose.bones[knee].constraints.new("LIMIT_ROTATION")
    limit.use_limit_x = limit.use_limit_z = True
    limit.min_x, limit.max_x = -0.2, 0.2
    limit.owner_space = "LOCAL"
    preview = record_feet(obj, FRAMES, preview=True)
    job = bake.BakeJob(bpy.context.scene, obj, 1, 120, mode="SPARSE", tolerance=0.001)
    result = job.run()
    assert result.verified and result.method == "frame_set"
    fitted = [fit.own for fit in job.rigs[0].leg_fits]
    assert len(fitted) == 5 and not any(f'"{knee}"' in path for own in fitted for path in own)
    played = record_feet(obj, FRAMES, preview=False)
    assert np.linalg.norm(played - preview, axis=2).max() <= 0.001
    assert np.ptp(played[:, 0, 1]) > 0.3  # the constrained leg walks too
