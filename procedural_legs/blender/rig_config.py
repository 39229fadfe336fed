"""From an armature's settings to the core's walk: ``RigSetup.build(obj)`` reads ``obj.procedural_legs`` and the
rest pose into a ``WalkerConfig`` (enabled legs only). The core's *body space* is the armature's rest space
carried by the body (the convention of ``rig.tip_from_pose``), moved to the centre of the hips and scaled to
world units, so the core sees a rigid body matrix and world-sized legs even when the armature object is scaled.

When the body's own channels are driven, or constrained in a way that overrides them, the preview cannot put
its height/tilt offset on them: such a rig walks with the body exactly as Blender evaluates it (the core's body
offset is off, ``RigSetup.writes_body`` False).
"""

import dataclasses
import zlib
from dataclasses import dataclass

import numpy as np

from ..core import body, fabrik, spine, transforms, walker
from . import controls, detect, pose_math, rig, spine_controls, user_channels
from .body_motion import body_writable
from .rig import RigError

LIMIT_KINDS = {"NONE": fabrik.LIMIT_NONE, "HINGE": fabrik.LIMIT_HINGE, "CONE": fabrik.LIMIT_CONE}
# Planted feet are re-solved every frame from the rest pose: they sit within this of their foothold.
IK_TOLERANCE = 1e-5


def leg_problem_messages(obj):
    """{leg index: the rig editor's first message for that leg} (``problems.find_problems``, checked once), and
    under None the first rig-wide problem of values no walk can be computed with (NaN, infinite or absurd
    settings, a zero or non-uniform scale: ``problems.value_problems``)."""
    from . import problems

    messages = {}
    for problem in problems.find_problems(obj):
        if problem.leg_index is not None or problem.code in (problems.NOT_FINITE, problems.DEGENERATE,
                                                             problems.NON_UNIFORM):
            messages.setdefault(problem.leg_index, problem.message)
    return messages


@dataclass(frozen=True, eq=False)
class RigSetup:
    config: walker.WalkerConfig
    chains: tuple  # bone names per used leg, root first
    leg_indices: tuple  # index in settings.legs of each used leg
    body_bone: str | None
    body_frame: np.ndarray  # owner world @ body_frame = core body matrix
    scale: float
    key: tuple
    writes_body: bool = True  # False: the body's channels are driven/overridden, no body offset is written
    output_mode: str = "BONES"  # settings.output_mode: BONES (leg bone rotations) or CONTROLS (the rig's controls)
    spine_bones: tuple = ()  # per leg group of ``config.spine``, the bones bending for it, body side first (() none)
    spine_gains: tuple = ()  # per group, each of its bones' turn per radian of its bend (() all 1: bone rotations)
    spine_note: str | None = None  # why the spine stays rigid in Controls output (None: it bends, or has no groups)
    # Controls output: per used leg (IK Stretch bones, reach) of the rig's IK chains its target control moves
    # (``controls.ik_stretch``); () in Bone Rotations output
    ik_stretch: tuple = ()
    # Controls output: how much lower (m, world) than its rest pose the body rides so that every leg's rest stance
    # has room to stride under its reach cap (``_crouch``); 0: none
    crouch: float = 0.0

    @classmethod
    def build(cls, obj):
        """The walk setup of armature ``obj``; raises RigError with a message for the user."""
        settings = obj.procedural_legs
        chains, indices, specs = [], [], []
        body_bone = rig.body_bone_name(obj)
        label, named = rig.body_setting(obj)
        if named and body_bone is None:
            raise RigError(f"{label} '{named}' is not in armature '{obj.name}'")
        bones = obj.data.bones
        rest_body = np.array(bones[body_bone].matrix_local, dtype=np.float64) if body_bone else np.eye(4)
        # The core's body origin (its tilt pivot and the point kept over the support polygon): the centre
        # of the legs' hips at rest.
        roots = []
        for leg in settings.legs:
            if leg.enabled:
                try:
                    roots.append(rig.read_chain(obj, leg.tip_bone, leg.chain_length).joints[0])
                except RigError:
                    pass
        head = np.mean(roots, axis=0) if roots else rest_body[:3, 3].copy()
        messages = leg_problem_messages(obj)
        if None in messages:  # walking with these would write NaN into the rig (or not invert its matrix)
            raise RigError(messages[None])
        scale = rig.world_scale(obj)
        # Body space axes are the armature's rest axes turned upright (``detect.rig_upright``: +Z the rig's Up Axis,
        # the armature axis that was nearest the world's up when its first leg was added; the identity for a Z-up
        # rig): an FBX import's Y-up armature under its object's 90 degree turn walks with its knees bending up, not
        # toward its back.
        to_body_rotation = detect.rig_upright(obj)
        upright = np.eye(4)
        upright[:3, :3] = to_body_rotation.T
        body_frame = (pose_math.inverse(rest_body) @ transforms.translation(head) @ upright
                      @ np.diag([1 / scale] * 3 + [1.0]))

        def body_point(p):
            return scale * ((np.asarray(p, dtype=np.float64) - head) @ to_body_rotation.T)

        limits_rows, ik_legs = [], []
        for index, leg in enumerate(settings.legs):
            if not leg.enabled:
                continue
            message = messages.get(index)
            if message:
                raise RigError(message)
            chain, foot_bones, foot, rest = _chain_and_foot(obj, leg)
            chains.append(chain.bones + foot_bones)  # the writer's chain: the foot bones get the foot's turn
            ik_legs.append((leg.target_control, chain.bones[0], chain.bones[-1]))
            indices.append(index)
            pole = body_point(leg.pole_position) if leg.use_pole else None
            specs.append(walker.LegSpec(
                joints=body_point(chain.joints), rest=body_point(rest), reach=leg.reach,
                step_height=leg.step_height, step_duration=leg.step_duration, swing_curve=leg.swing_curve,
                up_bias=leg.upward_bias, pole=pole,
                phase_offset=leg.phase_offset if settings.gait == "CUSTOM" else None, name=leg.name,
                foot=None if foot is None else tuple(body_point(p) for p in foot),
            ))
            limits_rows.append((leg.limit_mode, leg.limit_min_angle, leg.limit_max_angle, leg.limit_cone_angle,
                                [tuple(to_body_rotation @ np.array(bones[b].matrix_local)[:3, 0])
                                 for b in chain.bones]))
        if not specs:
            raise RigError(f"Armature '{obj.name}' has no enabled leg")
        limits = None
        if any(row[0] != "NONE" for row in limits_rows):
            joints = max(len(row[4]) for row in limits_rows) + 1
            limits = fabrik.JointLimits.empty(len(specs), joints)
            for leg, (mode, lo, hi, cone, axes) in enumerate(limits_rows):
                for j in range(1, len(axes)):  # interior joints: the head of bone j
                    limits.kind[leg, j] = LIMIT_KINDS[mode]
                    limits.axis[leg, j] = axes[j]
                    limits.min_angle[leg, j] = lo
                    limits.max_angle[leg, j] = hi
                    limits.cone_angle[leg, j] = cone
        writes_body = body_writable(obj, body_bone)
        height_weight = settings.body_height_weight if writes_body else 0.0
        tilt_weight = settings.body_tilt_weight if writes_body else 0.0
        neighbours = None
        if not settings.respect_neighbours:
            neighbours = np.full((len(specs), 1), -1, dtype=np.int64)
        ik_stretch, max_reach, crouch = (), None, 0.0
        if settings.output_mode == "CONTROLS":
            # the walk's legs no straighter than the rig's own IK chains follow without stretching (``controls``)
            ik_stretch = controls.ik_stretch(obj, ik_legs)
            reach = np.array([r for _, r in ik_stretch], dtype=np.float64)
            if np.isfinite(reach).any():
                max_reach = controls.SAFE_REACH * scale * reach
                crouch = _crouch(specs, max_reach) if writes_body and height_weight > 0.0 else 0.0
                if crouch > 0.0:
                    specs = [_lowered(spec, crouch) for spec in specs]
        groups, gains, spine_note = (), (), None
        if writes_body and height_weight > 0.0 and settings.spine_bend:
            groups = spine_groups(obj, body_bone, [chain[0] for chain in chains])
            if settings.output_mode == "CONTROLS":  # the bones the rig offers for it (``spine_controls``)
                found = leg_paths(obj, body_bone, [chain[0] for chain in chains])
                if found:
                    paths, keys = found
                    groups, gains, spine_note = spine_controls.control_groups(
                        obj, body_bone, keys, {key: group_chain(paths, keys, key) for key in keys}, groups)
        config = walker.WalkerConfig.from_legs(
            specs, gait=settings.gait, duty_factor=settings.duty_factor, max_airborne=settings.max_airborne,
            neighbours=neighbours, limits=limits,
            # Knee hinges turn with each leg's hip yaw, so a foot stepping out of its rest plane stays reachable.
            limit_frame="LEG" if limits is not None else "BODY",
            height_weight=height_weight, tilt_weight=tilt_weight,
            smoothing=settings.body_smoothing, slope_limit=settings.slope_limit, surface=settings.surface_mode,
            max_ray_distance=settings.max_ray_distance, ray_height=settings.max_ray_distance,
            ik_tolerance=IK_TOLERANCE, clearance_margin=clearance_margin(specs), max_reach=max_reach,
        )
        spine_bones = ()
        if groups:
            legs, spine_bones = groups
            joints = [[body_point(bones[name].head_local) for name in names] for names in spine_bones]
            config = dataclasses.replace(config, spine=spine.Spine.build(legs, joints, _across(config.forward)))
        return cls(config, tuple(chains), tuple(indices), body_bone, body_frame, scale, setup_key(obj),
                   writes_body, settings.output_mode, spine_bones, gains, spine_note, ik_stretch, crouch)


def _crouch(specs, max_reach):
    """How far (m, body space) the body comes down from its rest pose so that every leg's rest point stands within
    ``controls.CROUCH`` of its reach cap ``max_reach`` (L,) from its hip: 0 where every leg has that room. A rig whose
    legs stand at the cap at rest (a Rigify quadruped's fore legs: 98.0 % of their IK reach) could not stride; one
    height for the whole body, so its rest points' plane (its tilt) stays as it is."""
    hips = [tuple(float(v) for v in np.asarray(spec.joints, dtype=np.float64)[0]) for spec in specs]
    rest = [tuple(float(v) for v in np.asarray(spec.rest, dtype=np.float64)) for spec in specs]
    radii = [float(r) for r in controls.CROUCH * np.asarray(max_reach, dtype=np.float64)]
    return max(0.0, -body.reach_cap(rest, hips, radii))


def _lowered(spec, crouch):
    """Leg ``spec`` with its rest point and foot raised by ``crouch`` toward its hip (body space): the body, which
    rides at its feet's height against their rest points, stands that much lower over them."""
    up = np.array([0.0, 0.0, crouch])
    foot = None if spec.foot is None else tuple(np.asarray(p, dtype=np.float64) + up for p in spec.foot)
    return dataclasses.replace(spec, rest=np.asarray(spec.rest, dtype=np.float64) + up, foot=foot)


def _across(forward):
    """The body's across axis (body space): forward x up, the axis a spine pitches about."""
    return np.cross(np.asarray(forward, dtype=float), [0.0, 0.0, 1.0])


def spine_groups(obj, body_bone, hips):
    """The leg groups of a spine (``core.spine``): ``(group per leg, bones bending per group)``, or () when the legs
    do not hang from different bones of one chain below the body.

    Each leg (its chain's first bone ``hips[i]``) hangs from the bones between the body and its hip; its group's bone
    is the last of them that carries another leg too (the chest both fore legs hang from through their shoulders;
    none: the body itself). The groups' bones must lie along one chain (each below the one before): group 0 is the
    one nearest the body, and a further group's bending bones are those between the group before and its own bone
    (Rigify's quadruped: the hind legs on spine.005, the fore legs on spine.008 through spine.006 and .007). Legs
    that share their parent, all insects, spiders and robots, have one group: no spine."""
    found = leg_paths(obj, body_bone, hips)
    return _groups_along_one_chain(*found) if found else ()


def leg_paths(obj, body_bone, hips):
    """``(paths, keys)``: per leg (its chain's first bone ``hips[i]``) the bones from the body to its hip (body side
    first) and its group's bone (``spine_groups``; None: the body), or () when a leg does not hang below the body."""
    bones = obj.data.bones
    paths = []
    for hip in hips:
        path, bone = [], bones[hip].parent
        while bone is not None and bone.name != body_bone:
            path.append(bone.name)
            bone = bone.parent
        if bone is None and body_bone is not None:
            return ()  # the leg does not hang below the body
        paths.append(path[::-1])  # body side first
    keys = []
    for path in paths:
        shared = [name for name in path if sum(name in other for other in paths) >= 2]
        keys.append(shared[-1] if shared else None)
    return paths, keys


def group_chain(paths, keys, key):
    """The bones from the body to a group's bone ``key`` (``leg_paths``; none for the body's own group)."""
    if key is None:
        return []
    path = paths[keys.index(key)]
    return path[:path.index(key) + 1]


def _groups_along_one_chain(paths, keys):
    def chain_to(key):
        return group_chain(paths, keys, key)

    order = sorted(set(keys), key=lambda k: len(chain_to(k)))
    if len(order) < 2:
        return ()
    chains = [chain_to(k) for k in order]
    bending = []
    for before, now in zip(chains, chains[1:], strict=False):
        if now[:len(before)] != before or len(now) == len(before):
            return ()  # not one chain: the groups branch
        bending.append(tuple(now[len(before):]))
    return [order.index(k) for k in keys], ((), *bending)


def clearance_margin(specs):
    """The swing's margin over the ground sampled along its path (``WalkerConfig.clearance_margin``, 20 mm), at
    most a tenth of the shortest leg: a bird's 70 mm legs (their apex capped at 0.6 of the leg, 42 mm) cannot
    arc 20 mm over flat ground as near the ends of a swing as its samples lie (the arc there is 0.42 of the
    apex), so every foothold was refused and its feet never left the ground. Legs of 0.2 m and longer (the
    hexapod, spider and centipede creatures, the Rigify quadruped, wolf, human and horse) keep 20 mm (the cat's
    0.18 m fore legs: 18 mm)."""
    shortest = min(float(np.linalg.norm(np.diff(np.asarray(spec.joints, dtype=float), axis=0), axis=1).sum())
                   for spec in specs)
    return min(walker.WalkerConfig.clearance_margin, 0.1 * shortest)


def _chain_and_foot(obj, leg):
    """``(chain, foot bone names, (points, sole) or None, rest)`` of a leg setting: the FABRIK chain (hip to
    ankle), its foot (``detect.foot_rest``, armature space) and the chain's rest target: the leg's rest
    position, which marks the tip bone's tail, carried to the ankle. The ankle is the first foot bone's head
    (``points[0]``), where the writer aims the chain's last bone as it aims every bone at its child's head: on a
    foot not connected to its shin (a gap between them) the shin's tail is not the ankle."""
    if not leg.foot_bones:
        return rig.read_chain(obj, leg.tip_bone, leg.chain_length), (), None, leg.rest_position
    names, foot, points, sole = detect.foot_rest(obj, leg.tip_bone, leg.chain_length, leg.foot_bones)
    chain = rig.read_chain(obj, names[-1], len(names))
    chain = dataclasses.replace(chain, joints=np.vstack([chain.joints[:-1], points[:1]]))
    tip_tail = np.array(obj.data.bones[leg.tip_bone].tail_local, dtype=np.float64)
    return chain, tuple(foot), (points, sole), np.array(leg.rest_position) + chain.joints[-1] - tip_tail


def setup_key(obj):
    """Cheap per-frame check of what the setup reads besides the settings: the rest pose (bones' heads,
    tails and rest matrices, which bones inherit their parent's rotation), the object's scale, the number of legs."""
    bones = obj.data.bones
    count = len(bones)
    rest = np.empty(count * 22, dtype=np.float32)
    bones.foreach_get("head_local", rest[: count * 3])  # (matrix_local's translation is the head only within float32
    bones.foreach_get("tail_local", rest[count * 3: count * 6])  # rounding of its own computation)
    bones.foreach_get("matrix_local", rest[count * 6:])
    inherit = np.empty(count, dtype=bool)  # the writer poses a bone not inheriting its parent's rotation apart
    bones.foreach_get("use_inherit_rotation", inherit)
    scale = tuple(float(f"{v:.6g}") for v in obj.matrix_world.to_scale())
    return (count, zlib.crc32(rest), zlib.crc32(inherit), scale, len(obj.procedural_legs.legs))


def walk_channels(obj, setup=None):
    """Every channel the preview writes on ``obj`` (``setup``: its ``RigSetup`` when the caller has it), as (bone name,
    property) with "" for the object: each
    leg bone's rotation (in its rotation mode) and each spine bone's the leg groups bend (``spine_groups``), or in
    Controls output each leg control's location and rotation, the rotation of the spine's controls
    (``spine_controls``) and the IK Stretch of the chains they move (``ControlWriter.stretchy``), and the body
    bone's (or the object's) location, rotation and scale. The bake keys exactly these."""
    setup = setup or RigSetup.build(obj)
    body = setup.body_bone
    owner = obj if body is None else obj.pose.bones[body]
    channels = [(body or "", prop) for prop in ("location", user_channels.rotation_path(owner.rotation_mode), "scale")]
    spine = tuple(n for names in setup.spine_bones for n in names)
    if setup.output_mode == "CONTROLS":  # the controls' location and rotation (``controls``), not the leg bones
        writer = controls.ControlWriter(obj, setup)
        for name in writer.names:
            channels += [(name, "location"), (name, user_channels.rotation_path(obj.pose.bones[name].rotation_mode))]
        channels += [(name, user_channels.rotation_path(obj.pose.bones[name].rotation_mode)) for name in spine]
        return channels + [(name, "ik_stretch") for name in writer.stretchy]  # 0 while the walk drives them
    for name in (*(n for chain in setup.chains for n in chain), *spine):
        channels.append((name, user_channels.rotation_path(obj.pose.bones[name].rotation_mode)))
    return channels
