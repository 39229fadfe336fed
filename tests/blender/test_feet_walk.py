"""Feet on Rigify's metarigs (issue 13, items 1 and 2): Detect Legs' defaults, the armature keyed to walk forward
then stand, on flat ground. The foot bones keep their rest shape, laid on the ground: no foot point under
the ground, a touching point never slides, a planted foot lies as at rest, bone lengths kept, a standing
creature does not move, a left/right pair never has both feet up and half the feet stay down; a leg whose
foot bones are set to 0 is today's model (the foot a FABRIK segment); the bake keys the foot bones as the
preview poses them."""

import bpy
import numpy as np
import pytest
from test_detect_feet import rigify  # noqa: F401 - the fixture
from test_preview import plane

from procedural_legs.blender import (
    bake,
    creatures,
    detect,
    ops,
    preview,
    problems,
    rig,
    rig_config,
    scene_motion,
    scenery,
)
from procedural_legs.core import terrain

WALK, STAND, DISTANCE = 72, 80, 1.8  # the last STAND // 3 standing frames: the body settled (its tilt smooths on)
TOUCH = 0.003  # m: a point this close to its rest height touches the ground
pytestmark = pytest.mark.usefixtures("rigify")


def _walking(kind, ground="flat", walk=WALK, distance=DISTANCE, stand=STAND):
    """The rig keyed to walk ``distance`` in ``walk`` frames then stand ``stand`` frames, on a plane (``flat``) or
    on animal_walks' rolling terrain (``noise``: ``terrain.noise(0.3, 3.0, 1)``, +-0.3 m, as a 0.05 m mesh)."""
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 1 + walk + stand
    environment = ground_collection(ground)
    getattr(bpy.ops.object, f"armature_{kind}_metarig_add")()
    obj = bpy.context.object
    bpy.ops.object.mode_set(mode="OBJECT")
    ops.detect_legs(obj)
    obj.procedural_legs.environment = environment
    frames = 1 + np.arange(walk + stand + 1)
    along = np.minimum(frames - 1, walk) / walk * distance
    scene_motion.key_transforms(obj, frames, np.column_stack([0 * along, -along, 0 * along]), np.zeros(len(frames)))
    return obj


def ground_collection(ground):
    """A collection "Environment" with a plane (``flat``) or animal_walks' rolling terrain (``noise``)."""
    environment = scenery.new_collection("Environment")
    if ground == "flat":
        environment.objects.link(plane())
    else:
        scenery.terrain("Ground", terrain.noise(0.3, 3.0, 1).height_at, size=(5.0, 7.0), resolution=0.05,
                        center=(0.0, -2.0), collection=environment)
    return environment


def _foot_bones(obj, leg):
    tip = obj.data.bones[leg.tip_bone]
    return [tip.name] + [b.name for b in tip.children_recursive]


def _leg_bones(obj, leg):
    return list(rig.chain_bone_names(obj, leg.tip_bone, leg.chain_length)) + _foot_bones(obj, leg)[1:]


def _soles(obj, rest):
    """Per leg: (P,) which of ``_track``'s rest points are on its sole (``detect.foot_rest``; all for a leg without
    foot bones), and those rest points with their heights over the floor the foot stands on at rest (its sole's
    lowest point, which the walk lays on the ground: the cat's hind paws stand 3.2 mm over the armature's z = 0).
    animal_walks' measure."""
    out = []
    for leg, points in zip(obj.procedural_legs.legs, rest, strict=True):
        sole = detect.foot_rest(obj, leg.tip_bone, leg.chain_length, leg.foot_bones)[3]
        if sole is None:
            out.append((np.ones(len(points), dtype=bool), points - [0.0, 0.0, points[:, 2].min()]))
            continue
        on = np.linalg.norm(points[:, None] - sole[None], axis=-1).min(axis=1) < 1e-6
        out.append((on if on.any() else points[:, 2] <= points[:, 2].min(), points - [0.0, 0.0, sole[:, 2].min()]))
    return out


def _track(obj):
    """Per frame: per leg, the world tails of its tip bone and every bone below it; and every leg bone's length
    (its chain's and the bones below its tip)."""
    scene = bpy.context.scene
    w = np.array(obj.matrix_world)
    names = [_foot_bones(obj, leg) for leg in obj.procedural_legs.legs]
    frames, lengths = [], []
    for frame in range(scene.frame_start, scene.frame_end + 1):
        scene.frame_set(frame)
        bpy.context.view_layer.update()
        w = np.array(obj.matrix_world)
        frames.append([np.array([tuple(obj.pose.bones[n].tail) for n in leg]) @ w[:3, :3].T + w[:3, 3]
                       for leg in names])
        lengths.append([obj.pose.bones[n].length for leg in obj.procedural_legs.legs for n in _leg_bones(obj, leg)])
    rest = [np.array([tuple(obj.data.bones[n].tail_local) for n in leg]) for leg in names]
    return frames, np.array(lengths), rest


def _preview_walk(obj, walk):
    """The live preview's walk of ``obj``, tracked frame by frame: (frames, lengths, soles, each sole's rest
    points, (walk, L) airborne in the walker's states), the preview switched off again."""
    obj.procedural_legs.live_preview = True
    frames, lengths, rest = _track(obj)
    soles = _soles(obj, rest)
    states = preview.walk_of(obj).states
    air = np.array([states[f].airborne for f in range(1, 1 + walk)])
    obj.procedural_legs.live_preview = False
    return frames, lengths, soles, [points for _, points in soles], air


@pytest.mark.parametrize("kind", ["basic_quadruped", "wolf", "human", "basic_human", "horse", "cat", "bird"])
def test_feet_keep_their_rest_shape_on_the_ground(kind):
    obj = _walking(kind)
    assert all(leg.foot_bones for leg in obj.procedural_legs.legs)
    frames, lengths, soles, rest, air = _preview_walk(obj, WALK)
    # Item 2's rules: never both legs of a left/right pair up, at least two of four (one of two) feet down.
    for group in {leg.group for leg in obj.procedural_legs.legs}:
        pair = [i for i, leg in enumerate(obj.procedural_legs.legs) if leg.group == group]
        assert len(pair) == 2 and not (air[:, pair[0]] & air[:, pair[1]]).any()
    assert (~air).sum(axis=1).min() >= (2 if len(rest) == 4 else 1)
    rest_lengths = np.array([obj.data.bones[n].length for leg in obj.procedural_legs.legs
                             for n in _leg_bones(obj, leg)])
    assert np.abs(lengths - rest_lengths).max() < 1e-4
    legs = len(rest)
    sink, slide, stepped = 0.0, 0.0, 0
    for i in range(legs):
        above = np.array([f[i][:, 2] - rest[i][:, 2] for f in frames])  # (F, P) height over the rest height
        xy = np.array([f[i][:, :2] for f in frames])
        sink = max(sink, -float(above.min()))
        slide = max(slide, _touch_and_slide(above, xy, soles[i][0])[1])
        stepped += int(np.any(above.min(axis=1) > 2 * TOUCH))
    assert stepped == legs  # every foot left the ground at some time (the bird's 70 mm legs lift it 16 mm)
    assert sink <= 0.003  # no foot point under its rest height (the ground is flat)
    assert slide <= 0.002
    standing = np.array([np.concatenate(f) for f in frames[-STAND // 3:]])
    assert np.abs(standing - standing[0]).max() < 1e-6  # a standing creature does not move


def _touch_and_slide(above, xy, sole=None):
    """(F, P) heights over the rest heights and (F, P, 2) positions of one leg's points, ``sole`` (P,) which of them
    touch the ground at rest (None: all): (touching (F,): some sole point within TOUCH of its rest height, the most
    a sole point moves during one touch)."""
    sole = np.ones(above.shape[1], dtype=bool) if sole is None else np.asarray(sole)
    above = np.where(sole, above, np.inf)  # a point above the sole (a fetlock over a rolling hoof) touches nothing
    slide = 0.0
    for k in np.flatnonzero(sole):
        start = None
        for f in range(len(above)):
            if above[f, k] <= TOUCH:
                start = xy[f, k] if start is None else start
                slide = max(slide, float(np.linalg.norm(xy[f, k] - start)))
            else:
                start = None
    return (above <= TOUCH).any(axis=1), slide


@pytest.mark.parametrize("kind", ["basic_quadruped", "wolf", "human", "basic_human", "horse", "cat", "bird"])
def test_feet_stay_planted_on_rough_ground(kind):
    """Issue 13 item 3 on the noise terrain: the body comes down (and goes up) with the ground, so the planted feet
    stay reached. Must hold (the issue's numbers; animal_walks on bpy 5.0 measured sink 2.6 / 1.4 / 1.7 mm, under
    0.2 / 0.2 / 1.7 mm, slide 1.6 / 1.2 / 1.0 mm for basic quadruped / wolf / human, pair up 0, < 2 (1) down 0):
    a left/right pair never both up and two of four (one of two) feet touching on every walking frame, in the
    walker's states and in the pose; bone lengths within 1e-4; standing still (the last 20 of 100 standing
    frames); no point more than 3 mm under the ground or under its rest height above it; a touching point slides
    at most 2 mm."""
    walk = 160  # animal_walks' walk: 4 m (0.6 m/s), over the hollows where the fore feet were left behind
    obj = _walking(kind, "noise", walk, 4.0, 100)
    frames, lengths, soles, rest, air = _preview_walk(obj, walk)
    legs = obj.procedural_legs.legs
    need = 2 if len(rest) == 4 else 1
    ground = scene_motion.environment_height(obj.procedural_legs.environment,
                                             np.concatenate([np.concatenate(f) for f in frames])[:, :2])
    assert np.isfinite(ground).all()
    touching, sink, under, slide, at = [], 0.0, 0.0, 0.0, 0
    for i in range(len(rest)):
        count = len(rest[i])
        g = np.array([ground[at + sum(len(r) for r in rest) * f + np.arange(count)] for f in range(len(frames))])
        at += count
        z = np.array([f[i][:, 2] for f in frames])
        above = z - g - rest[i][:, 2]
        sink, under = max(sink, -float(above.min())), max(under, -float((z - g).min()))
        down, moved = _touch_and_slide(above, np.array([f[i][:, :2] for f in frames]), soles[i][0])
        touching.append(down)
        slide = max(slide, moved)
    touching = np.array(touching).T[:walk]  # (walking frames, legs)
    for group in {leg.group for leg in legs}:
        pair = [i for i, leg in enumerate(legs) if leg.group == group]
        assert not (air[:, pair[0]] & air[:, pair[1]]).any()
        assert (touching[:, pair[0]] | touching[:, pair[1]]).all()
    assert (~air).sum(axis=1).min() >= need
    assert touching.sum(axis=1).min() >= need
    rest_lengths = np.array([obj.data.bones[n].length for leg in legs for n in _leg_bones(obj, leg)])
    assert np.abs(lengths - rest_lengths).max() < 1e-4
    standing = np.array([np.concatenate(f) for f in frames[-20:]])  # the body settled onto the ground it stopped on
    assert np.abs(standing - standing[0]).max() < 1e-6
    assert sink <= 0.003 and under <= 0.003
    assert slide <= 0.002


def test_foot_bones_zero_is_the_old_model_and_the_bake_keys_the_feet():
    obj = _walking("basic_quadruped")
    obj.procedural_legs.live_preview = True
    with_feet, _, rest = _track(obj)
    obj.procedural_legs.live_preview = False
    for leg in obj.procedural_legs.legs:
        leg.foot_bones = 0
    obj.procedural_legs.live_preview = True
    without, _, _ = _track(obj)
    obj.procedural_legs.live_preview = False
    # Without a foot the toe is carried by the last FABRIK segment: it dips under its rest height.
    dips = [min(float((f[i][:, 2] - rest[i][:, 2]).min()) for f in without) for i in range(len(rest))]
    assert min(dips) < -0.01
    assert min(min(float((f[i][:, 2] - rest[i][:, 2]).min()) for f in with_feet) for i in range(len(rest))) > -0.003
    # The bake keys what the preview poses (the foot bones' rotations included).
    for leg in obj.procedural_legs.legs:
        leg.foot_bones = 1
    result = bake.bake_many([obj], 1, 1 + WALK + STAND)[0]
    assert result.keys > 0
    baked, _, _ = _track(obj)
    for a, b in zip(baked, with_feet, strict=True):
        for x, y in zip(a, b, strict=True):
            np.testing.assert_allclose(x, y, atol=2e-4)


def test_foot_bones_that_leave_no_chain_are_a_problem_the_walk_refuses():
    obj, legs = creatures.build_creature("QUADRUPED")
    leg = ops.add_leg(obj, "foot_front.L", 2, foot_bones=3)  # two bones and the toe: all foot, no chain
    messages = [p.message for p in problems.leg_problems(obj, 0)]
    assert messages and "leave no chain above the foot" in messages[0]
    with pytest.raises(rig.RigError, match="no chain above the foot"):
        rig_config.RigSetup.build(obj)
    leg.foot_bones = 2
    assert not problems.leg_problems(obj, 0)
    assert rig_config.RigSetup.build(obj).config.foot_bones.tolist() == [2]
