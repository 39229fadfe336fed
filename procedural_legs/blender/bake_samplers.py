"""The two ways a bake samples its rigs, with the same values: ``DirectSampler`` (for every rig ``direct_refusal``
accepts) walks the rigs together in memory with the preview's own walk (``range_walk.walk_to``, no IK), solves
every frame's IK in one batch and turns it into channel values for all frames at once (``pose.pose_frames``),
with no ``scene.frame_set`` per frame; ``FrameSetDriver`` (the others) lets the live preview pose the rig on each
``frame_set`` and reads the channels and feet back."""

import bpy
import numpy as np

from ..core import walker
from . import body_motion, pose, pose_math, range_walk, snapshots, user_channels, walk_setup
from . import ground as ground_mod
from .bake_keys import BakeError, body_bone, user_values
from .rig import RigError, active_constraints


class FrameSetDriver:
    """Poses rigs for a frame the way the viewport does: ``scene.frame_set`` with live preview on runs
    the preview's frame-change handler, so the bake is what the preview shows, by construction. Several
    rigs are posed by one ``frame_set``; with no rig started (every rig of the job baked directly), ``pose``
    does nothing."""

    def __init__(self, scene, objects=()):
        self.scene_name = scene.name
        self.posing = set()  # names of the rigs started and not finished

    def start(self, obj):
        self.posing.add(obj.name)
        obj.procedural_legs.live_preview = True
        self.check(obj, bpy.data.scenes[self.scene_name].frame_current)

    def pose(self, frame):
        if self.posing:
            bpy.data.scenes[self.scene_name].frame_set(frame)

    @staticmethod
    def check(obj, frame):
        """The preview switches itself off for a rig whose walk fails: then the bake must fail too."""
        from . import preview

        message = preview.status(obj) if hasattr(preview, "status") else None
        if message or not obj.procedural_legs.live_preview:
            raise BakeError(f"'{obj.name}': the walk failed at frame {frame}: "
                            f"{message or 'live preview switched off'}")

    def finish(self, obj):
        self.posing.discard(obj.name)
        obj.procedural_legs.live_preview = False


def default_driver(scene, objects):
    """The driver the operator uses (tests may replace this function)."""
    return FrameSetDriver(scene, objects)


# -- the direct path: every frame without frame_set -----------------------------------------------

# Modifiers that never change a mesh by themselves from frame to frame (their object and ID settings are
# checked separately): anything else (simulations, Wave, Build, geometry nodes...) may move the ground.
STILL_MODIFIERS = frozenset({
    "ARMATURE", "ARRAY", "BEVEL", "BOOLEAN", "CAST", "CORRECTIVE_SMOOTH", "CURVE", "DATA_TRANSFER", "DECIMATE",
    "DISPLACE", "EDGE_SPLIT", "HOOK", "LAPLACIANDEFORM", "LAPLACIANSMOOTH", "LATTICE", "MASK", "MESH_DEFORM",
    "MIRROR", "MULTIRES", "NORMAL_EDIT", "REMESH", "SCREW", "SHRINKWRAP", "SIMPLE_DEFORM", "SKIN", "SMOOTH",
    "SOLIDIFY", "SUBSURF", "SURFACE_DEFORM", "TRIANGULATE", "UV_PROJECT", "UV_WARP", "VERTEX_WEIGHT_EDIT",
    "VERTEX_WEIGHT_MIX", "VERTEX_WEIGHT_PROXIMITY", "WARP", "WEIGHTED_NORMAL", "WELD", "WIREFRAME", "COLLISION",
})


def _object_moves(obj):
    """Why ``obj`` (an environment object or what one depends on) may move over the frames, or None."""
    if body_motion.id_animated(obj):
        return "is animated"
    if active_constraints(obj):
        return "has constraints"
    if body_motion.parent_moves(obj):
        return "has an animated parent"
    if getattr(obj, "rigid_body", None) is not None:
        return "is a rigid body"
    data = obj.data
    if data is not None and getattr(data, "animation_data", None) is not None:
        _, paths = body_motion.anim_digest(data, [])
        if isinstance(data, bpy.types.Curve):
            paths.discard("eval_time")  # where followers are along the path: the curve's shape stays
        if paths:
            return "has animated data"
    keys = getattr(data, "shape_keys", None)
    if keys is not None and body_motion.id_animated(keys):
        return "has animated shape keys"
    return None


def _ground_moves(obj, depsgraph):
    """Why the ground under ``obj``'s feet may change over the frames (None: it is the same on every frame)."""
    objects = ground_mod.environment_objects(obj, depsgraph)
    instanced = [placed for _name, placed, above in ground_mod.placed(objects, depsgraph) if above is not None]
    for env in [*objects, *instanced]:
        reason = _object_moves(env)
        if reason:
            return f"the ground '{env.name}' {reason}"
        for modifier in env.modifiers:
            if modifier.type not in STILL_MODIFIERS:
                return f"the ground '{env.name}' has a {modifier.type.replace('_', ' ').title()} modifier"
            for prop in modifier.bl_rna.properties:
                if prop.type != "POINTER" or prop.identifier == "rna_type":
                    continue
                target = getattr(modifier, prop.identifier, None)
                if isinstance(target, bpy.types.Object) and target != obj and _object_moves(target):
                    return f"the ground '{env.name}' follows '{target.name}', which {_object_moves(target)}"
                if isinstance(target, bpy.types.ID) and body_motion.id_animated(target):
                    return f"the ground '{env.name}' uses '{target.name}', which is animated"
    return None


def _carrying_bones(obj, legs, body):
    """Bones the legs hang from (every ancestor of a leg root, and of the body bone) but the body bone."""
    bones = obj.data.bones
    result = []
    for name in [leg.bones[0] for leg in legs] + ([body] if body else []):
        for parent in bones[name].parent_recursive:
            if parent.name != body and parent.name not in result:
                result.append(parent.name)
    return result


def direct_refusal(obj, legs, scene, depsgraph, frame_start, frame_end):
    """Why ``obj`` must be baked through frame_set (a phrase for the report), or None: then the direct path
    (``DirectSampler``) gives the very values posing each frame gives.

    The direct path walks the rig exactly as the preview does, evaluates the user's F-curves itself and takes
    everything else as it is now (posed parents, the ground, the object's parent), so it needs:

    * the action playing alone: no NLA strips in use, no action blending, no drivers on the rig, nothing
      animated on the armature data, the pose shown (not the rest position), no delta transforms;
    * the legs, the body bone and the bones the legs hang from free of constraints, each inheriting its
      parent's transform fully (Inherit Rotation, Full scale, Local Location: the pose math assumes it), and
      the bones the legs hang from (but the body) not animated, and no leg hanging from another leg;
    * animated channels that are numbers, and no animated walk settings;
    * a body moved by its own F-curves and the preview walk, or by object constraints / an animated parent
      (its sampled body track, ``body_motion.ensure_body_track``; the bake range within the scene's range,
      which the track covers; under an object the preview writes as the body, a Child Of using every
      channel);
    * a ground that cannot change over the frames (``_ground_moves``);
    * bone rotations output (in Controls output the rig's constraints pose the legs: only Blender evaluates them).
    Foot alignment is handled."""
    if obj.procedural_legs.output_mode == "CONTROLS":  # the rig's own constraints pose its legs from the controls
        return "it drives the rig's controls (Controls output)"
    anim = obj.animation_data
    if anim is not None:
        if body_motion.nla_in_use(anim):
            return "NLA strips or action blending are in use"
        if any(not driver.mute for driver in anim.drivers):
            return "it has drivers"
    data_anim = obj.data.animation_data
    if data_anim is not None and (data_anim.action is not None or len(data_anim.drivers)):
        return "its armature data is animated"
    if obj.data.pose_position != "POSE":
        return "the armature shows its rest position"
    if (any(obj.delta_location) or any(obj.delta_rotation_euler) or tuple(obj.delta_rotation_quaternion) != (
            1.0, 0.0, 0.0, 0.0) or tuple(obj.delta_scale) != (1.0, 1.0, 1.0)):
        return "it has delta transforms"
    body = body_bone(obj, legs)
    carriers = _carrying_bones(obj, legs, body)
    chain_bones = [bone for leg in legs for bone in leg.bones]
    hanging = set(carriers) & set(chain_bones)
    if hanging:  # the preview poses such a leg from the other one's pose of the frame before
        return f"a leg hangs from bone '{sorted(hanging)[0]}' of another leg"
    for name in chain_bones + ([body] if body else []) + carriers:
        if active_constraints(obj.pose.bones[name]):
            return f"bone '{name}' has constraints"
        bone = obj.data.bones[name]
        if not (bone.use_inherit_rotation and bone.inherit_scale == "FULL" and bone.use_local_location
                and not bone.use_relative_parent):
            return f"bone '{name}' does not inherit its parent's transform fully"
    if not body and body_motion.body_writable(obj, None):
        # The preview puts its offset under the object's constraints as if they were parents; the direct path
        # needs them to be exactly that (a Child Of leaving channels out is not).
        for constraint in active_constraints(obj):
            if constraint.type == "CHILD_OF" and not all(getattr(constraint, f"use_{kind}_{axis}")
                                                         for kind in ("location", "rotation", "scale")
                                                         for axis in "xyz"):
                return f"its Child Of constraint '{constraint.name}' leaves channels out"
    carried = {f'pose.bones["{bpy.utils.escape_identifier(name)}"].{prop}' for name in carriers
               for prop in user_channels.CHANNELS}
    for path in user_channels.animated_channels(obj):
        if path.startswith("procedural_legs"):
            return "its action animates the walk settings"
        if path.startswith("delta_"):
            return "its action animates delta transforms"
        if path in carried:
            return f"its action animates {path}, a bone the legs hang from"
        try:
            value = obj.path_resolve(path)
        except (ValueError, AttributeError):
            continue  # a path that does not resolve is not keyed by either path
        items = value if hasattr(value, "__len__") and not isinstance(value, str) else [value]
        if not all(isinstance(v, float) for v in items):
            return f"its action animates {path}, which is not a number"
    if body_motion.body_motion_sources(obj, body or None) and (
            frame_start < scene.frame_start or frame_end > scene.frame_end):
        return "its body's motion is sampled over the scene's frame range and the bake goes past it"
    return _ground_moves(obj, depsgraph)


def _failure(error):
    return str(error) if isinstance(error, RigError) else f"{type(error).__name__}: {error}"


class DirectSampler:
    """Samples rigs without ``frame_set``: walks all of them together (``range_walk.walk_to``: one
    ``walker.step_many`` per frame, no IK), then solves every frame's IK at once (``walker.solve_joints``)
    and turns joints and bodies into channel values with ``pose.pose_frames`` (every frame of a rig in one
    pass) and the feet by forward kinematics of those values. For the rigs ``direct_refusal`` accepts, the
    values are what posing each frame gives (the tests compare both paths)."""

    def __init__(self, scene, rig_bakes, frames):
        self.scene_name = scene.name
        self.rigs = list(rig_bakes)
        self.frames = np.asarray(frames, dtype=np.int64)
        self.walks = []
        self.states = [[None] * len(self.frames) for _ in self.rigs]
        from . import preview

        self._preview = preview  # its test hook is read on every frame (imported when used, as elsewhere here)

    @property
    def scene(self):
        return bpy.data.scenes[self.scene_name]

    def start(self):
        """Each rig's walk, from the user's channels as they are now (sampling body tracks where needed)."""
        from . import preview

        scene = self.scene
        shared = {}  # rigs on one ground share its Ground, so step_many batches their ray casts (as the preview)
        ground_mod.begin_frame()
        try:
            for rig_bake in self.rigs:
                obj = rig_bake.obj
                try:
                    walk = walk_setup.Walk(obj, rig_bake.setup)
                except RigError as error:
                    raise BakeError(f"'{obj.name}': {error}") from error
                snapshot = snapshots.Snapshot()  # the user's values, as the preview records them before writing
                for name in (walk.setup.body_bone, *walk.writer.bone_names,
                             *(walk.spine.names if walk.spine is not None else ())):
                    snapshot.record(obj, name)
                depsgraph = bpy.context.evaluated_depsgraph_get()
                _, surface = preview.environment_surface(obj, depsgraph, shared)
                try:
                    rig = range_walk.RangeWalk(obj, scene, depsgraph, walk, snapshot, surface,
                                               frame_end=int(self.frames[-1]))
                except RigError as error:
                    raise BakeError(f"'{obj.name}': {error}") from error
                # the walk, pose_frames and the samples read the user's curves at the same frames: once each
                rig.animated = user_channels.remembering(rig.animated)
                self.walks.append(rig)
        finally:
            ground_mod.end_frame()

    def step(self, number, frame, scene=None):
        """Walk every rig to ``frame`` (the ``number``-th frame of the bake; ``scene``: the bake's scene, the job's
        own reference of it on every frame, else looked up by name)."""
        fault_hook = self._preview.fault_hook
        if fault_hook is not None:  # the preview's test hook: called before each rig is walked
            for rig_bake in self.rigs:
                try:
                    fault_hook(rig_bake.obj)
                except Exception as error:
                    raise BakeError(f"'{rig_bake.obj_name}': the walk failed at frame {frame}: "
                                    f"{_failure(error)}") from error
        states = range_walk.walk_to(self.walks, scene or self.scene, None, frame, solve=False)
        for rig_bake, rig_states, walk, state in zip(self.rigs, self.states, self.walks, states, strict=True):
            if state is None:
                raise BakeError(f"'{rig_bake.obj_name}': the walk failed at frame {frame}: "
                                f"{_failure(walk.error)}") from walk.error
            rig_states[number] = state

    def finish(self):
        """Solve the IK of every frame of every rig, then fill each rig's samples and feet (a generator:
        yields after the solve and after each rig)."""
        configs, unsolved = [], []  # the states stepped without IK (the start state has its joints)
        for walk, states in zip(self.walks, self.states, strict=True):
            rows = [state for state in states if state.joints is None]
            configs += [walk.walk.setup.config] * len(rows)
            unsolved += rows
        solved = iter(walker.solve_joints(configs, unsolved) if unsolved else ())
        joints = [[s.joints if s.joints is not None else next(solved)[0] for s in states] for states in self.states]
        yield
        for index, (rig_bake, walk) in enumerate(zip(self.rigs, self.walks, strict=True)):
            self._sample(rig_bake, walk, self.states[index], np.stack(joints[index]))
            self.states[index] = joints[index] = None
            yield

    def _sample(self, rig_bake, walk, states, joints):
        obj = rig_bake.obj
        frames = self.frames
        setup = walk.walk.setup
        bodies = np.stack([s.body_matrix for s in states]) if setup.writes_body else None
        normals = np.stack([s.normals for s in states]) if obj.procedural_legs.align_feet else None
        owner_world = None
        track = walk.walk.track if walk.walk.needs_track else None
        if track is not None:
            owner_world = track.matrices[np.clip(frames - track.frame_start, 0, len(track) - 1)]
        evaluated = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        feet = None
        if setup.config.feet is not None:
            feet = np.stack([walker.foot_rotations(setup.config, s) for s in states])
        spine = None
        if walk.walk.spine is not None and bodies is not None:
            spine = (walk.walk.spine, np.stack([s.spine_bend for s in states]))
        posed = pose.pose_frames(obj, evaluated, walk.walk.writer, walk.snapshot, joints, bodies, setup.body_bone,
                                 frames, body_frame=setup.body_frame, animated=walk.animated, foot_normals=normals,
                                 owner_world=owner_world, foot_rotations=feet, spine=spine)
        bones = obj.pose.bones
        body = setup.body_bone or ""
        reader = rig_bake.reader
        for number, channel in enumerate(rig_bake.channels):
            mode = bones[channel.bone].rotation_mode if channel.bone in posed.quats else None
            if mode is not None and channel.prop == user_channels.rotation_path(mode):
                values = pose_math.rotation_values(posed.quats[channel.bone], mode)
            elif posed.body is not None and channel.bone == body and channel.prop in posed.body:
                values = posed.body[channel.prop]
            else:
                values = user_values(obj, channel, frames, walk.animated)
            rig_bake.samples[:, reader.offsets[number]:reader.offsets[number + 1]] = values
        tails = walk.walk.writer.tip_tails(posed.matrices)
        world = posed.object_world
        rig_bake.feet[:] = tails @ world[:, :3, :3].transpose(0, 2, 1) + world[:, None, :3, 3]
