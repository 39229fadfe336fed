"""A spine that bends (issue 13 item 3): on Rigify's quadruped metarigs the fore legs hang from the chest, the hind
legs from the pelvis; the spine bones between them pitch so each group of legs carries its own part of the body at
its feet's height, over a 12 degree slope and a 12 cm step. Rigs whose legs share one parent (the human) have no
spine; the setting turns it off; the preview restores the spine bones; the bake keys them as the preview poses
them."""

import bpy
import numpy as np
import pytest
from test_detect_feet import rigify  # noqa: F401 - the fixture

from procedural_legs.blender import bake, ops, preview, rig, rig_config, scene_motion, scenery
from procedural_legs.core import foot

pytestmark = pytest.mark.usefixtures("rigify")
WALK, STAND, DISTANCE = 96, 24, 2.4
SLOPE = np.radians(12.0)
START = 12  # frames the walk takes to start: the keys start at full speed from standing
SETTLED = 6  # frames after a group's last landing its hips take to come to its feet's height (the body smoothing)


def _height(ground):
    if ground == "slope":  # rising along the walk (-Y) from the start
        return lambda xy: -xy[:, 1] * np.tan(SLOPE)
    if ground == "step":  # 12 cm up, 1.2 m ahead
        return lambda xy: np.where(xy[:, 1] < -1.2, 0.12, 0.0)
    return lambda xy: np.zeros(len(xy))


def _walking(kind, ground, spine=True, make=None):
    """The metarig (or the armature ``make()`` adds) keyed to walk ``DISTANCE`` (up the slope along its surface) then
    stand, over ``ground``."""
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 1 + WALK + STAND
    environment = scenery.new_collection("Environment")
    scenery.terrain("Ground", _height(ground), size=(3.0, 5.0), resolution=0.02, center=(0.0, -1.2),
                    collection=environment)
    if make is None:
        getattr(bpy.ops.object, f"armature_{kind}_metarig_add")()
    else:
        make()
    obj = bpy.context.object
    bpy.ops.object.mode_set(mode="OBJECT")
    ops.detect_legs(obj)
    obj.procedural_legs.environment = environment
    obj.procedural_legs.spine_bend = spine
    frames = 1 + np.arange(WALK + STAND + 1)
    along = np.minimum(frames - 1, WALK) / WALK * DISTANCE
    z = along * np.tan(SLOPE) if ground == "slope" else 0.0 * along
    scene_motion.key_transforms(obj, frames, np.column_stack([0.0 * along, -along, z]), np.zeros(len(frames)))
    return obj


def _groups(obj):
    """{Detect Legs' group: (leg indices, hip bones)}."""
    out = {}
    for i, leg in enumerate(obj.procedural_legs.legs):
        legs, hips = out.setdefault(leg.group, ([], []))
        legs.append(i)
        hips.append(rig.chain_bone_names(obj, leg.tip_bone, leg.chain_length)[0])
    return out


def _ground(height, config, state, legs):
    """(k,) the ground's height under the ankles of planted ``legs`` in ``state``: the ground their soles stand on
    (``_soles``), carried along its normal to under the ankle (a paw landed on a step's top with its ankle still behind
    the edge stands on the top; on a plane, the plane's height under the ankle)."""
    legs = np.asarray(legs, dtype=np.int64)
    soles = _soles(config, state, legs)
    ankles, normals = np.asarray(state.feet[legs]), np.asarray(state.normals[legs])
    away = np.einsum("ij,ij->i", ankles[:, :2] - soles[:, :2], normals[:, :2])
    return height(soles[:, :2]) - away / normals[:, 2]


def _soles(config, state, legs):
    """(k, 3) the centres of the soles of ``legs`` in ``state`` (their ankles less the foot's offset); the chains'
    ends for legs without a foot."""
    legs = np.asarray(legs, dtype=np.int64)
    out = np.array(state.feet[legs], dtype=np.float64)
    if config.feet is not None and state.foot_frames is not None:
        has = config.foot_bones[legs] > 0
        if has.any():
            out[has] -= foot.ankle_offset(config.feet.rows(legs[has]), state.foot_frames[legs[has], 1])  # landed
    return out


def _ride(obj, ground):
    """Per group, its hips' mean height over the mean ground under its planted feet against the same standing (at rest,
    less the setup's crouch: ``rig_config._crouch``), on the
    frames after the start (``START``) with a foot of it planted and settled (``SETTLED`` frames after its last
    landing), m; the largest bend (deg); the spine bones' rotations per frame."""
    scene = bpy.context.scene
    height = _height(ground)
    groups = _groups(obj)
    rest = {g: float(np.mean([obj.data.bones[n].head_local[2] for n in hips])) for g, (_, hips) in groups.items()}
    obj.procedural_legs.live_preview = True
    walk = preview.walk_of(obj)
    spine = [n for names in walk.setup.spine_bones for n in names]
    off = {g: [] for g in groups}
    landed = dict.fromkeys(groups, 0)
    bend, turns = 0.0, []
    for frame in range(scene.frame_start, scene.frame_end + 1):
        scene.frame_set(frame)
        bpy.context.view_layer.update()
        w = np.array(obj.matrix_world)
        state, before = walk.states[frame], walk.states.get(frame - 1)
        if state.spine_bend is not None:
            bend = max(bend, float(np.degrees(np.abs(state.spine_bend).max())))
        turns.append([tuple(obj.pose.bones[n].rotation_quaternion) for n in spine])
        for g, (legs, hips) in groups.items():
            if before is not None and (state.planted[legs] & ~before.planted[legs]).any():
                landed[g] = frame
            down = [i for i in legs if state.planted[i]]
            if down and frame - landed[g] >= SETTLED and frame > START:
                p = np.array([tuple(obj.pose.bones[n].head) for n in hips]) @ w[:3, :3].T + w[:3, 3]
                ground = _ground(height, walk.setup.config, state, down).mean()
                off[g].append(float(p[:, 2].mean() - ground) - rest[g] + walk.setup.crouch)
    obj.procedural_legs.live_preview = False
    return {g: np.array(v) for g, v in off.items()}, bend, np.array(turns)


def test_spine_groups_of_the_metarigs():
    expected = {"basic_quadruped": ("spine.006", "spine.007", "spine.008"),
                "wolf": ("spine.006", "spine.007", "spine.008"),
                "horse": ("spine.003", "spine.004", "spine.005"),
                "cat": ("spine.001", "spine.002", "spine.003"), "human": None}
    for kind, bones in expected.items():
        bpy.ops.wm.read_homefile(use_empty=True)
        getattr(bpy.ops.object, f"armature_{kind}_metarig_add")()
        obj = bpy.context.object
        bpy.ops.object.mode_set(mode="OBJECT")
        ops.detect_legs(obj)
        setup = rig_config.RigSetup.build(obj)
        if bones is None:
            assert setup.spine_bones == () and setup.config.spine is None
            continue
        assert setup.spine_bones == ((), bones), kind
        fore = [i for i, chain in enumerate(setup.chains) if "front" in chain[0] or "upper_arm" in chain[0]]
        assert setup.config.spine.group.tolist() == [1 if i in fore else 0 for i in range(len(setup.chains))]
        assert {name for name, _ in rig_config.walk_channels(obj)} >= set(bones)
        obj.procedural_legs.spine_bend = False
        assert rig_config.RigSetup.build(obj).config.spine is None


@pytest.mark.parametrize("ground", ["slope", "step"])
def test_each_group_rides_at_its_feet_height(ground):
    worst = {}
    for spine in (False, True):
        bpy.ops.wm.read_homefile(use_empty=True)
        obj = _walking("basic_quadruped", ground, spine)
        off, bend, _ = _ride(obj, ground)
        worst[spine] = max(float(np.abs(v).max()) for v in off.values())
        print(f"{ground}, spine {'on' if spine else 'off'}: each group's hips over its planted feet "
              + ", ".join(f"group {g} {1000 * v.min():+.0f}/{1000 * v.max():+.0f} mm" for g, v in off.items())
              + f"; mean |{1000 * np.mean([np.abs(v).mean() for v in off.values()]):.1f}| mm"
              + f"; largest bend {bend:.1f} deg")
    assert worst[True] < 0.02
    assert worst[True] < 0.5 * worst[False]


def test_flat_ground_bends_nothing_and_the_preview_restores_the_spine():
    obj = _walking("basic_quadruped", "flat")
    spine = ("spine.006", "spine.007", "spine.008")
    before = [tuple(obj.pose.bones[n].rotation_quaternion) for n in spine]
    _, bend, turns = _ride(obj, "flat")
    assert bend < 0.05
    assert np.abs(turns - np.array(before)[None]).max() < 1e-3
    assert [tuple(obj.pose.bones[n].rotation_quaternion) for n in spine] == before


def test_the_bake_keys_the_spine_as_the_preview_bends_it():
    obj = _walking("basic_quadruped", "step")
    _, bend, turns = _ride(obj, "step")
    assert bend > 2.0
    result = bake.bake_many([obj], 1, 1 + WALK + STAND)[0]
    assert result.keys > 0
    spine = ("spine.006", "spine.007", "spine.008")
    paths = {c.data_path for c in obj.animation_data.action.fcurves} if hasattr(obj.animation_data.action, "fcurves") \
        else None
    if paths is not None:
        assert {f'pose.bones["{n}"].rotation_quaternion' for n in spine} <= paths
    scene = bpy.context.scene
    for frame in range(scene.frame_start, scene.frame_end + 1, 8):
        scene.frame_set(frame)
        baked = np.array([tuple(obj.pose.bones[n].rotation_quaternion) for n in spine])
        np.testing.assert_allclose(baked, turns[frame - scene.frame_start], atol=2e-3)
