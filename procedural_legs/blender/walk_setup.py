"""From an armature's settings to the core's walk, and the walk from the start frame to any frame.

``RigSetup.build(obj)`` reads ``obj.procedural_legs`` and the rest pose into a ``WalkerConfig`` (enabled
legs only). The core's *body space* is the armature's rest space carried by the body (the convention of
``rig.tip_from_pose``), moved to the centre of the hips and scaled to world units, so the core sees a
rigid body matrix and world-sized legs even when the armature object is scaled.

``Walk`` simulates one rig: the body's world matrix at frame f is sampled from the user's own channels
(F-curves evaluated at f on the body bone and the object, their static values otherwise, parents as
evaluated now), plus the preview walk when ``preview_walk`` is on. State at the start frame is
``init_state``; each later frame is one ``step`` from the previous frame's state. States are cached per
frame, so a frame is reached from the nearest earlier cached frame: the same inputs give bit-identical
states whatever order frames are visited in. The cache is bounded (``max_bytes``): when full, frames
are thinned to checkpoints (every 2nd, 4th, ... frame kept), which costs re-simulation, never accuracy.

Bodies moved by anything but their own F-curves (constraints such as Follow Path, drivers, NLA strips, an
animated parent object, keyed parent bones of the body bone) are walked from a *body track*: the body's
evaluated world matrix (without the preview's own body offset) on every frame of the scene's range,
sampled by stepping the frames with ``scene.frame_set`` while the preview's handler is suppressed
(``ensure_body_track``). ``frame_set`` is never called from inside the frame-change handler: doing so
crashes Blender (a segfault on 4.2 and 5.0, measured here), so the handler only asks for a track (see
``preview``). Tracks live in this module keyed by (scene name, object session_uid), are checked against a
digest of everything that moves the body (``track_key``: its animation, drivers, constraints and their
targets' animation and data, parents, the frame range) and are bounded in memory (``TRACK_BUDGET``).
Pure-F-curve bodies keep the analytic path.

When the body's own channels are driven, or constrained in a way that overrides them, the preview cannot
put its height/tilt offset on them: such a rig walks with the body exactly as Blender evaluates it (the
core's body offset is off, ``RigSetup.writes_body`` False).

The walk is the bake's source too: ``simulate_range`` gives per-frame states; ``RangeWalk`` and ``walk_to``
step many rigs frame after frame outside the handler (one ``walker.step_many`` per frame, optionally without
IK), and ``pose.pose_frames`` gives the channel values the preview would write on every frame at once.
"""

import contextlib
import dataclasses
import functools
import itertools
import math
import time
import zlib
from dataclasses import dataclass

import bpy
import numpy as np
from mathutils import Matrix

from ..core import fabrik, transforms, walker
from . import ground as ground_mod
from . import pose, rig
from .rig import RigError
from .snapshots import snapshot_of

LIMIT_KINDS = {"NONE": fabrik.LIMIT_NONE, "HINGE": fabrik.LIMIT_HINGE, "CONE": fabrik.LIMIT_CONE}
DEFAULT_MAX_BYTES = 64 * 1024 * 1024  # per rig
# Planted feet are re-solved every frame from the rest pose: they sit within this of their foothold.
IK_TOLERANCE = 1e-5


def leg_problem_messages(obj):
    """{leg index: the rig editor's first message for that leg} (``problems.find_problems``, checked once)."""
    from . import problems

    messages = {}
    for problem in problems.find_problems(obj):
        if problem.leg_index is not None:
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

    @classmethod
    def build(cls, obj):
        """The walk setup of armature ``obj``; raises RigError with a message for the user."""
        settings = obj.procedural_legs
        chains, indices, specs = [], [], []
        body_bone = rig.body_bone_name(obj)
        if settings.body_bone and body_bone is None:
            raise RigError(f"Body bone '{settings.body_bone}' is not in armature '{obj.name}'")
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
        world = np.array(obj.matrix_world, dtype=np.float64)
        # Rounded: the world matrix is float32 and, on a rotating body (a path, keys), its determinant
        # wobbles by ~1e-7 from frame to frame; the walk must not depend on the frame it was built on.
        scale = float(f"{abs(np.linalg.det(world[:3, :3])) ** (1.0 / 3.0):.6g}") or 1.0
        body_frame = pose.inverse(rest_body) @ transforms.translation(head) @ np.diag([1 / scale] * 3 + [1.0])
        to_body_rotation = np.eye(3)  # body space axes are the armature's rest axes

        def body_point(p):
            return scale * (np.asarray(p, dtype=np.float64) - head)

        limits_rows = []
        messages = leg_problem_messages(obj)
        for index, leg in enumerate(settings.legs):
            if not leg.enabled:
                continue
            message = messages.get(index)
            if message:
                raise RigError(message)
            chain = rig.read_chain(obj, leg.tip_bone, leg.chain_length)
            chains.append(chain.bones)
            indices.append(index)
            pole = body_point(leg.pole_position) if leg.use_pole else None
            specs.append(walker.LegSpec(
                joints=body_point(chain.joints), rest=body_point(leg.rest_position), reach=leg.reach,
                step_height=leg.step_height, step_duration=leg.step_duration, swing_curve=leg.swing_curve,
                up_bias=leg.upward_bias, pole=pole,
                phase_offset=leg.phase_offset if settings.gait == "CUSTOM" else None, name=leg.name,
            ))
            limits_rows.append((leg.limit_mode, leg.limit_min_angle, leg.limit_max_angle, leg.limit_cone_angle,
                                [tuple(to_body_rotation @ np.array(bones[b].matrix_local)[:3, 0])
                                 for b in chain.bones]))
        if not specs:
            raise RigError(f"Armature '{obj.name}' has no enabled leg")
        limits = None
        if any(row[0] != "NONE" for row in limits_rows):
            joints = max(len(c) for c in chains) + 1
            limits = fabrik.JointLimits.empty(len(specs), joints)
            for leg, (mode, lo, hi, cone, axes) in enumerate(limits_rows):
                for j in range(1, len(chains[leg])):  # interior joints: the head of bone j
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
        config = walker.WalkerConfig.from_legs(
            specs, gait=settings.gait, duty_factor=settings.duty_factor, max_airborne=settings.max_airborne,
            neighbours=neighbours, limits=limits,
            # Knee hinges turn with each leg's hip yaw, so a foot stepping out of its rest plane stays reachable.
            limit_frame="LEG" if limits is not None else "BODY",
            height_weight=height_weight, tilt_weight=tilt_weight,
            smoothing=settings.body_smoothing, slope_limit=settings.slope_limit,
            max_ray_distance=settings.max_ray_distance, ray_height=settings.max_ray_distance,
            ik_tolerance=IK_TOLERANCE,
        )
        return cls(config, tuple(chains), tuple(indices), body_bone, body_frame, scale, setup_key(obj),
                   writes_body)


def setup_key(obj):
    """Cheap per-frame check of what the setup reads besides the settings: the rest pose (bones' heads,
    tails and rest matrices), the object's scale, the number of legs."""
    bones = obj.data.bones
    count = len(bones)
    rest = np.empty(count * 22, dtype=np.float32)
    bones.foreach_get("head_local", rest[: count * 3])  # (matrix_local's translation is the head only within float32
    bones.foreach_get("tail_local", rest[count * 3: count * 6])  # rounding of its own computation)
    bones.foreach_get("matrix_local", rest[count * 6:])
    scale = tuple(float(f"{v:.6g}") for v in obj.matrix_world.to_scale())
    return (count, zlib.crc32(rest), scale, len(obj.procedural_legs.legs))


def walk_channels(obj):
    """Every channel the preview writes on ``obj``, as (bone name, property) with "" for the object: each
    leg bone's rotation (in its rotation mode), and the body bone's (or the object's) location, rotation
    and scale. The bake keys exactly these."""
    setup = RigSetup.build(obj)
    body = setup.body_bone
    owner = obj if body is None else obj.pose.bones[body]
    channels = [(body or "", prop) for prop in ("location", pose.rotation_path(owner.rotation_mode), "scale")]
    for chain in setup.chains:
        for name in chain:
            channels.append((name, pose.rotation_path(obj.pose.bones[name].rotation_mode)))
    return channels


def _fcurve_digest(fcurves):
    parts = []
    for fcurve in sorted(fcurves, key=lambda f: (f.data_path, f.array_index)):
        points = fcurve.keyframe_points
        count = len(points)
        values = np.empty(count * 6, dtype=np.float32)
        interpolation = np.empty(count, dtype=np.int32)  # (read one by one in Python, 1 us a key, on every frame)
        if count:
            points.foreach_get("co", values[: count * 2])
            points.foreach_get("handle_left", values[count * 2: count * 4])
            points.foreach_get("handle_right", values[count * 4:])
            points.foreach_get("interpolation", interpolation)
        parts.append((fcurve.data_path, fcurve.array_index, fcurve.mute, zlib.crc32(values.tobytes()),
                      zlib.crc32(interpolation.tobytes()), fcurve.extrapolation, len(fcurve.modifiers)))
    return tuple(parts)


def _round(matrix):
    """A hashable key of a matrix's values rounded to 1e-7 (+ 0.0: -0.0 and 0.0 give the same key)."""
    return (np.round(np.asarray(matrix, dtype=np.float64), 7) + 0.0).tobytes()


def _object_base_key(obj, evaluated):
    """A key of the object's world with an identity basis (``pose.object_base_world``) on the analytic path (no
    object constraints) from what it is made of: that product carries the float32 rounding of the object's own
    channels, which change from frame to frame (its keys, or the body offset the preview writes there)."""
    parent = evaluated.parent
    if parent is None:
        return None  # the identity
    if obj.parent_type == "OBJECT" or (obj.parent_type == "BONE" and obj.parent_bone in parent.pose.bones):
        bone = _round(parent.pose.bones[obj.parent_bone].matrix) if obj.parent_type == "BONE" else None
        return (parent.name, obj.parent_type, obj.parent_bone, _round(obj.matrix_parent_inverse),
                _round(parent.matrix_world), bone)
    return _round(pose.object_base_world(evaluated))


class Walk:
    """One rig's walk from the start frame, with its per-frame state cache. Holds no bpy references."""

    # Simulating ahead (``run_to(..., ahead=True)``, the preview): a frame that is not cached is reached with a
    # block of frames past it, stepped without IK and solved in one batch (``advance``). The first block is
    # short (a quick first frame); each next one of an unbroken playback is twice as long, up to AHEAD_MAX.
    AHEAD_FIRST = 4
    AHEAD_MAX = 64

    def __init__(self, obj, setup=None):
        self.uid = obj.session_uid
        self.name = obj.name
        self.setup = setup or RigSetup.build(obj)
        self.writer = pose.ChainWriter(obj, self.setup.chains)
        self.states = {}  # frame -> WalkerState
        self.bodies = {}  # frame -> sampled animated body matrix (before the core's offset)
        self.key = None
        self.ground_signature = None
        self.max_bytes = DEFAULT_MAX_BYTES
        self.stride = 1  # cache checkpoint spacing once thinned
        self.simulated_steps = 0  # for tests and benchmarks
        self._state_bytes = None
        # What moves the body besides its own F-curves: when anything does, the walk needs a body track.
        self.motion_sources = tuple(body_motion_sources(obj, self.setup.body_bone))
        self.motion_key = motion_key(obj, self.setup.body_bone)
        self.needs_track = bool(self.motion_sources)
        self.track = None  # the BodyTrack the states were built from (set by the caller each frame)
        # {frame: pose.UserBody} computed during one frame change (``user_body``), for the write-back to reuse;
        # None (nothing kept) unless the caller (the preview's handler) sets it to {} for that frame change.
        self.user_memo = None
        self.body_static = False  # set by ``inputs_key``: no F-curve moves the body, its UserBody is the same
        self._static_user = None  # on every frame: that one UserBody (dropped by ``reset``)
        self._static_core = None  # and its core body matrix
        self._static_matrices = None  # and the same UserBody in mathutils Matrices (``user_matrices``)
        self.body_frame_matrix = Matrix(self.setup.body_frame.tolist())  # setup.body_frame for mathutils
        self.notice = sampling_notice(obj, self.setup.body_bone, self.motion_sources, self.setup.writes_body)
        self.block = self.AHEAD_FIRST  # frames of the next block simulated ahead

    # Inputs ------------------------------------------------------------------------------------------

    def inputs_key(self, obj, scene, depsgraph, snapshot, animated):
        """What the cached states depend on beyond the setup: frame range and rate, body animation,
        parents of the body as evaluated now (analytic path), or the body track it walks on."""
        statics = _static_channels(obj, self.setup.body_bone, snapshot, animated)
        self.body_static = False
        if self.needs_track:
            track = self.track
            return (scene.frame_start, scene.render.fps, scene.render.fps_base,
                    track.serial if track is not None else None, statics)
        evaluated = obj.evaluated_get(depsgraph)
        relevant = []
        if animated:
            prefixes = [f'pose.bones["{n}"].' for n in self._body_chain(obj)]
            for path, curves in animated.items():
                if not path.startswith("pose.") or any(path.startswith(p) for p in prefixes):
                    relevant.extend(curves.values())
        base = _object_base_key(obj, evaluated)
        parent = None
        if self.setup.body_bone:
            bone = obj.data.bones[self.setup.body_bone]
            if bone.parent is not None:
                parent = _round(pose.posed_matrix(obj, evaluated, bone.parent.name, {}, {}))
        # Nothing animated moves the body: what it is built from (static channels, parents as evaluated now)
        # is all in this key, so one UserBody serves every frame while the key holds (``user_body``).
        self.body_static = not relevant
        return (scene.frame_start, scene.render.fps, scene.render.fps_base, _fcurve_digest(relevant) if relevant
                else (), base, parent, statics)

    def _body_chain(self, obj):
        if not self.setup.body_bone:
            return []
        bone = obj.data.bones[self.setup.body_bone]
        return [bone.name] + [p.name for p in bone.parent_recursive]

    def user_body(self, obj, evaluated, snapshot, frame, animated):
        """``pose.user_body`` of the rig at ``frame``. During the preview's frame change (``user_memo`` a dict)
        each frame's is computed once, and while ``body_static`` one serves every frame until ``reset``."""
        memo = self.user_memo
        if memo is None:
            return self._user_body(obj, evaluated, snapshot, frame, animated)
        if self.body_static:
            if self._static_user is None:
                self._static_user = self._user_body(obj, evaluated, snapshot, frame, animated)
            return self._static_user
        user = memo.get(frame)
        if user is None:
            user = memo[frame] = self._user_body(obj, evaluated, snapshot, frame, animated)
        return user

    def user_matrices(self, user):
        """``user`` (a ``user_body``) for ``pose.apply``, which takes numpy or mathutils matrices: the static body's
        converted to mathutils once (the same values it would convert on every frame)."""
        if user is not self._static_user:
            return user
        if self._static_matrices is None:
            self._static_matrices = pose.user_body_matrices(user)
        return self._static_matrices

    def _user_body(self, obj, evaluated, snapshot, frame, animated):
        user = pose.user_body(obj, evaluated, snapshot, self.setup.body_bone, frame, animated)
        track = self.track
        if (track is not None and self.setup.body_bone is None and self.setup.writes_body and frame == int(frame)
                and track.frame_start <= frame <= track.frame_end):
            # The object is the body and carries the preview's offset: its evaluated world has the float32
            # rounding of whatever offset was written last, so a pose would depend on the frames shown before.
            # The track holds the object's world with the user's own channels (as the direct bake takes it).
            world = track.matrix(frame)
            user = user._replace(world=world, base=world @ pose.affine_inverse(user.basis), object_world=world)
        return user

    def core_body(self, owner_world):
        """The core's body matrix (world, rigid) of the body owner's world matrix (4x4 numpy)."""
        m = owner_world @ self.setup.body_frame
        m[:3, :3] /= np.linalg.norm(m[:3, :3], axis=0, keepdims=True)  # rigid (drops residual shear/scale)
        return m

    def body_matrix(self, obj, evaluated, snapshot, frame, animated, scene):
        """The animated body (core body frame, world, rigid) at an integer ``frame``, preview walk included."""
        cached = self.bodies.get(frame)
        if cached is not None:
            return cached
        if self.needs_track:
            if self.track is None:
                raise RigError(f"The body of '{obj.name}' moves by {', '.join(self.motion_sources)}: its motion "
                               "must be sampled first (walk_setup.ensure_body_track)")
            owner = self.track.matrix(frame)
            m = self.core_body(owner)
        else:
            user = self.user_body(obj, evaluated, snapshot, frame, animated)
            if user is self._static_user:  # the same body on every frame: its core matrix too
                if self._static_core is None:
                    self._static_core = self.core_body(user.world)
                m = self._static_core.copy()
            else:
                m = self.core_body(user.world)
        settings = obj.procedural_legs
        if settings.preview_walk:
            m = m @ preview_walk_matrix(settings.preview_velocity, settings.preview_turn_rate,
                                        (frame - scene.frame_start) / fps(scene), self.setup.scale)
        self.bodies[frame] = m
        return m

    # States ------------------------------------------------------------------------------------------

    def reset(self):
        self.states.clear()
        self.bodies.clear()
        self.stride = 1
        self.block = self.AHEAD_FIRST
        self._static_user = self._static_core = self._static_matrices = None

    def state_at(self, obj, scene, depsgraph, snapshot, frame, ground, animated=None):
        """The walker state at integer ``frame`` (frames before the start frame hold the start state)."""
        run = self.run_to(obj, scene, depsgraph, snapshot, frame, ground, animated)
        if run is None:
            return self.states[max(int(frame), scene.frame_start)]
        advance([run])
        if run.error is not None:
            raise run.error
        return run.state

    def run_to(self, obj, scene, depsgraph, snapshot, frame, ground, animated=None, ahead=False):
        """None when the state at integer ``frame`` is cached, else a ``Run`` from the nearest earlier cached
        frame (the start state made and cached first when there is none) that ``advance`` steps to it.
        ``ahead``: the run goes on past ``frame`` to the end of a block (``block_end``)."""
        start = scene.frame_start
        frame = max(int(frame), start)
        if frame in self.states:
            return None
        if animated is None:
            animated = pose.animated_channels(obj)
        evaluated = obj.evaluated_get(depsgraph)
        if frame - 1 in self.states:  # playback: the previous frame (no scan of the whole cache)
            f = frame - 1
            state = self.states[f]
        else:
            earlier = [f for f in self.states if f < frame]
            if earlier:
                f = max(earlier)
                state = self.states[f]
            else:
                f = start
                m = self.body_matrix(obj, evaluated, snapshot, f, animated, scene)
                ground.body_origin = m[:3, 3]
                state = walker.init_state(self.setup.config, m, ground)
                self._store(f, state, start)
        previous = self.body_matrix(obj, evaluated, snapshot, f, animated, scene)
        target = self.block_end(frame, scene, playing=f >= frame - 1) if ahead else frame
        return Run(self, obj, evaluated, snapshot, animated, scene, ground, f, target, state, previous, frame)

    def block_end(self, frame, scene, playing):
        """The last frame of the block simulated ahead from integer ``frame`` (never past the scene's end frame
        unless ``frame`` is): ``block`` frames long when ``playing`` (the frame before is cached, or it is the
        start), which then doubles for the next block; else (a jump) the first block's length again."""
        if not playing:
            self.block = self.AHEAD_FIRST
        end = min(frame + self.block - 1, max(frame, scene.frame_end))
        self.block = min(2 * self.block, self.AHEAD_MAX)
        return end

    def _store(self, frame, state, start):
        self.states[frame] = state
        if self.nbytes() > self.max_bytes:
            self._thin(start, frame)

    def _thin(self, start, keep):
        while self.nbytes() > self.max_bytes and len(self.states) > 2:
            self.stride *= 2
            for f in [f for f in self.states if (f - start) % self.stride and f != keep]:
                del self.states[f]
                self.bodies.pop(f, None)
            if self.stride > 1 << 20:
                break

    def nbytes(self):
        """Bytes held by the cached states (every state of a rig has the same size) and body matrices."""
        if not self.states:
            return 0
        if self._state_bytes is None:
            self._state_bytes = next(iter(self.states.values())).nbytes
        return self._state_bytes * len(self.states) + 128 * len(self.bodies)

    @property
    def bytes_per_frame(self):
        return next(iter(self.states.values())).nbytes if self.states else 0


class Run:
    """One rig's walk from cached frame ``frame`` (``state``, body ``previous``) to frame ``target``; ``advance``
    steps it (and caches every state on the way). ``needed``: the frame asked for (``target`` lies past it when
    the walk simulates ahead: a failure after ``needed`` only ends the run there). ``error``: what stopped it
    short of ``needed``, if anything."""

    __slots__ = ("walk", "obj", "evaluated", "snapshot", "animated", "scene", "ground", "frame", "target", "state",
                 "previous", "dt", "start", "error", "needed")

    def __init__(self, walk, obj, evaluated, snapshot, animated, scene, ground, frame, target, state, previous,
                 needed=None):
        self.walk, self.obj, self.evaluated, self.snapshot = walk, obj, evaluated, snapshot
        self.animated, self.scene, self.ground = animated, scene, ground
        self.frame, self.target, self.state, self.previous = frame, target, state, previous
        self.needed = target if needed is None else needed
        self.dt = 1.0 / fps(scene)
        self.start = scene.frame_start
        self.error = None


def _owned(state):
    """``state`` holding no view into arrays shared with other rigs in the fields of ``_ARRAY_FIELDS``. Cached
    as a view, one rig's state would keep the whole batch's arrays alive, and the cache's byte count (``nbytes``
    counts the views) would be wrong."""
    owned = state
    for name in _ARRAY_FIELDS:
        value = getattr(state, name)
        if value is not None and value.base is not None:
            own = value.copy()
            own.setflags(write=False)
            if owned is state:  # a shallow copy of the frozen dataclass (dataclasses.replace costs 4x more)
                owned = object.__new__(type(state))
                vars(owned).update(vars(state))
            vars(owned)[name] = own
    return owned


# The state's array fields but the solved joints and their status (``joints``, ``ik_status``): those stay views
# of the frame's batch (copying them costs ~0.6 ms a frame at 100 rigs), shared by the rigs stepped together, so
# a batch lives on while any of its rigs keeps that frame cached.
_ARRAY_FIELDS = tuple(f.name for f in dataclasses.fields(walker.WalkerState)
                      if f.type in ("np.ndarray", np.ndarray))


def step_together(walks, inputs, dt, solve, own=False):
    """One frame of every walk in ``walks`` (each has ``walk``, ``state``, ``ground``, ``error``) with its
    ``walker.BodyInput``: all in one ``walker.step_many``; if that raises, rig by rig so that only the failing
    rigs get ``error`` (and None for a state). ``own``: copy batched states out of the batch (``_owned``)."""
    if len(walks) > 1:
        try:
            states = walker.step_many([w.walk.setup.config for w in walks], [w.state for w in walks], inputs, dt,
                                      [w.ground for w in walks], solve=solve)
            return [_owned(s) for s in states] if own else states
        except Exception:  # noqa: BLE001 - find the failing rig(s) one by one below
            pass
    states = []
    for w, i in zip(walks, inputs, strict=True):
        try:
            w.ground.body_origin = i.matrix[:3, 3]
            states.append(walker.step(w.walk.setup.config, w.state, i, dt, w.ground, solve=solve))
        except Exception as error:  # noqa: BLE001 - this rig stops, the others go on
            w.error = error
            states.append(None)
    return states


# From this many rigs stepped together on, ``_body_inputs`` takes their velocities in one numpy pass.
_BATCHED_VELOCITIES = 4


def _body_inputs(previous, bodies, dt):
    """``walker.BodyInput`` (or the error computing it raised) of each rig's body matrix ``bodies[i]`` one frame
    (``dt``) after ``previous[i]``. Many rigs: one ``transforms.velocities_between`` of all the pairs, bit-identical
    to ``body_velocity`` pair by pair."""
    if len(bodies) >= _BATCHED_VELOCITIES:
        try:
            velocities, angular = transforms.velocities_between(np.array(previous), np.array(bodies), dt)
            return [walker.BodyInput(m, v, w) for m, v, w in zip(bodies, velocities, angular, strict=True)]
        except Exception:  # noqa: BLE001 - pair by pair below, so that only the failing rigs stop
            pass
    inputs = []
    for p, m in zip(previous, bodies, strict=True):
        try:
            inputs.append(walker.BodyInput(m, *transforms.body_velocity(p, m, dt)))
        except Exception as error:  # noqa: BLE001
            inputs.append(error)
    return inputs


def advance(runs, solve=True):
    """Step every run to its target frame. Runs on the same frame rate step together: each frame, every rig
    still short of its target goes through one ``walker.step_many`` call without IK (rigs sharing a ground
    object share its ray casts), which gives the states ``walker.step`` gives rig by rig (bit-identical but for
    the solved joints; joints never feed the next step), so a frame's pose does not depend on which rigs were
    walked with it. Then the IK of every frame stepped, of every rig, is solved in one batch
    (``walker.solve_joints``: the joints ``step(..., solve=True)`` gives, within ~1e-12 m) and the states are
    cached. A rig whose step fails before its ``needed`` frame gets ``error`` set and stops; after it, the
    run just ends there (what was simulated ahead is kept); the others go on.
    ``solve=False`` leaves the IK out: the states' joints are None (``walker.solve_joints``)."""
    active = [r for r in runs if r.frame < r.target and r.error is None]
    stepped = []  # (run, frame, state) stepped without IK, solved and cached at the end
    while active:
        groups = {}
        for r in active:
            groups.setdefault(r.dt, []).append(r)
        for dt, group in groups.items():
            bodies, ready = [], []
            for r in group:
                try:
                    bodies.append(r.walk.body_matrix(r.obj, r.evaluated, r.snapshot, r.frame + 1, r.animated,
                                                     r.scene))
                except Exception as error:  # noqa: BLE001 - this rig stops, the others go on
                    _stop(r, error)
                    continue
                ready.append(r)
            if not ready:
                continue
            inputs = _body_inputs([r.previous for r in ready], bodies, dt)
            if any(isinstance(i, Exception) for i in inputs):
                for r, i in zip(ready, inputs, strict=True):
                    if isinstance(i, Exception):
                        _stop(r, i)
                kept = [k for k, i in enumerate(inputs) if not isinstance(i, Exception)]
                ready, bodies, inputs = [ready[k] for k in kept], [bodies[k] for k in kept], [inputs[k] for k in kept]
            if not ready:
                continue
            states = step_together(ready, inputs, dt, False, own=True)
            for r, m, state in zip(ready, bodies, states, strict=True):
                if state is None:
                    error, r.error = r.error, None
                    _stop(r, error)
                    continue
                r.frame += 1
                r.state, r.previous = state, m
                r.walk.simulated_steps += 1
                if solve:
                    stepped.append((r, r.frame, state))
                else:
                    r.walk._store(r.frame, state, r.start)
        active = [r for r in active if r.frame < r.target and r.error is None]
    if stepped:
        _solve_and_store(stepped)


def _stop(run, error):
    """``run`` could not step past ``run.frame``: an error when that is short of the frame asked for, else the
    end of what it simulates ahead."""
    if run.frame >= run.needed:
        run.target = run.frame
    else:
        run.error = error


def _solve_and_store(stepped):
    """Solve the IK of every (run, frame, state) of ``stepped`` in one ``walker.solve_joints`` and cache the
    solved states in their walks (each run's ``state`` becomes its last solved one). When the batch fails, run
    by run, so that only the failing runs stop (an error when they stepped their ``needed`` frame in it)."""
    try:
        solved = walker.solve_joints([r.walk.setup.config for r, _f, _s in stepped], [s for _r, _f, s in stepped])
    except Exception:  # noqa: BLE001 - find the failing run(s) one by one below
        by_run = {}
        for row in stepped:
            by_run.setdefault(id(row[0]), []).append(row)
        if len(by_run) == 1:
            run, frame = stepped[0][0], stepped[0][1]
            try:
                solved = walker.solve_joints([run.walk.setup.config] * len(stepped), [s for _r, _f, s in stepped])
            except Exception as error:  # noqa: BLE001 - this rig stops, the others go on
                run.frame, run.target = frame - 1, frame - 1
                _stop(run, error)
                return
        else:
            for rows in by_run.values():
                _solve_and_store(rows)
            return
    for (r, frame, state), (joints, status) in zip(stepped, solved, strict=True):
        state = walker.with_joints(state, joints, status)
        r.walk._store(frame, state, r.start)
        if frame == r.frame:
            r.state = state


# --------------------------------------------------------------------------------------------------
# What moves the body
# --------------------------------------------------------------------------------------------------

_OBJECT_PROPS = pose.CHANNELS + ("delta_location", "delta_rotation_euler", "delta_rotation_quaternion",
                                    "delta_scale")
# Object constraints that act like a parent (world = their matrix @ the object's own): the preview can
# still put its body offset into the object's channels underneath them.
PARENT_LIKE_CONSTRAINTS = {"FOLLOW_PATH", "CHILD_OF"}
_MAX_DEPTH = 4  # how far constraint targets / driver targets / parents are followed for the track key


def _body_chain_names(obj, body_bone):
    if not body_bone:
        return []
    bone = obj.data.bones[body_bone]
    return [bone.name] + [p.name for p in bone.parent_recursive]


def _is_body_path(path, bones):
    if path in _OBJECT_PROPS:
        return True
    return any(path.startswith(f'pose.bones["{b}"].') and path.rsplit(".", 1)[-1] in pose.CHANNELS
               for b in bones)


def nla_in_use(anim):
    if anim is None:
        return False
    if anim.action is not None and (anim.action_influence < 1.0 or anim.action_blend_type != "REPLACE"):
        return True
    return anim.use_nla and any(not t.mute and len(t.strips) for t in anim.nla_tracks)


def id_animated(id_):
    anim = getattr(id_, "animation_data", None)
    return anim is not None and (anim.action is not None or len(anim.drivers) > 0 or nla_in_use(anim))


def parent_moves(obj):
    parent = obj.parent
    depth = 0
    while parent is not None and depth < 32:
        if id_animated(parent) or pose.active_constraints(parent):
            return True
        if parent.type == "CURVE" and getattr(parent.data, "use_path", False) and id_animated(parent.data):
            return True
        parent = parent.parent
        depth += 1
    return False


def body_motion_sources(obj, body_bone):
    """What moves the body besides its own F-curves (a list of phrases for the panel; empty: the analytic
    path, F-curves evaluated directly, is exact)."""
    found = []
    if pose.active_constraints(obj):
        found.append("constraints on the object")
    bones = _body_chain_names(obj, body_bone)
    for name in bones:
        if pose.active_constraints(obj.pose.bones[name]):
            found.append(f"constraints on bone '{name}'")
    if len(bones) > 1:
        # The analytic path takes the body bone's ancestors as evaluated at the current frame: keyed ones move the
        # body from frame to frame like an animated parent.
        keyed = {f.data_path.rsplit(".", 1)[0] for f in pose.action_fcurves(obj)
                 if not f.mute and f.data_path.rsplit(".", 1)[-1] in pose.CHANNELS}
        found.extend(f"keyframes on parent bone '{name}'" for name in bones[1:] if f'pose.bones["{name}"]' in keyed)
    anim = obj.animation_data
    if anim is not None:
        if any(not d.mute and _is_body_path(d.data_path, bones) for d in anim.drivers):
            found.append("drivers on the body")
        if nla_in_use(anim):
            found.append("NLA strips or action blending")
    if parent_moves(obj):
        found.append("an animated parent")
    return found


def _driven_owner(obj, body_bone):
    anim = obj.animation_data
    if anim is None:
        return False
    if body_bone is None:
        return any(not d.mute and d.data_path in _OBJECT_PROPS for d in anim.drivers)
    return any(not d.mute and _is_body_path(d.data_path, [body_bone]) and d.data_path.startswith("pose.")
               for d in anim.drivers)


def body_writable(obj, body_bone):
    """Whether the preview can put its body offset into the body's channels: not when they are driven
    (the driver overwrites them) or overridden by a constraint (any on a body bone, and on the object any
    but the parent-like ones)."""
    if _driven_owner(obj, body_bone):
        return False
    if body_bone is None:
        return all(c.type in PARENT_LIKE_CONSTRAINTS for c in pose.active_constraints(obj))
    return not pose.active_constraints(obj.pose.bones[body_bone])


def motion_key(obj, body_bone):
    """Cheap per-frame check that what moves the body is still of the same kind (else the walk is rebuilt)."""
    return (tuple(body_motion_sources(obj, body_bone)), body_writable(obj, body_bone))


def sampling_notice(obj, body_bone, sources=None, writes_body=True):
    """A note for the panel on how the body's motion is read (None for plain keyframes)."""
    sources = body_motion_sources(obj, body_bone) if sources is None else sources
    if not sources:
        return None
    text = f"The body moves by {', '.join(sources)}: its motion is sampled frame by frame (Sample Motion)"
    if not writes_body:
        text += "; its channels are driven or constrained, so the body height/tilt offset is off"
    return text


# --------------------------------------------------------------------------------------------------
# Digest of everything that moves the body (the body track's key)
# --------------------------------------------------------------------------------------------------


def _floats(values):
    return tuple(round(float(v), 9) for v in np.asarray(values, dtype=np.float64).ravel())


def _rna_digest(struct, animated, prefix, deps):
    """Values of the simple RNA properties of ``struct`` (constraint settings), animated ones left out;
    pointers to objects are named and collected in ``deps``."""
    out = []
    for prop in struct.bl_rna.properties:
        ident = prop.identifier
        if ident == "rna_type" or prefix + ident in animated:
            continue
        try:
            value = getattr(struct, ident)
        except (AttributeError, RuntimeError):
            continue
        kind = prop.type
        if kind == "POINTER":
            if isinstance(value, bpy.types.ID):
                if isinstance(value, bpy.types.Object):
                    deps.append(value)
                value = value.name
            elif value is not None:
                continue
        elif kind == "COLLECTION":
            value = len(value)
        elif kind == "FLOAT":
            value = _floats(value) if getattr(prop, "is_array", False) or not isinstance(value, float) else round(
                value, 9)
        elif kind == "ENUM" and getattr(prop, "is_enum_flag", False):
            value = tuple(sorted(value))
        elif getattr(prop, "is_array", False):
            value = tuple(np.asarray(value).ravel().tolist())
        out.append((ident, value))
    return tuple(out)


def _action_fcurves(action, slot=None):
    if action is None:
        return []
    if "slots" in action.bl_rna.properties:
        result = []
        for layer in action.layers:
            for strip in layer.strips:
                if strip.type != "KEYFRAME":
                    continue
                for bag in strip.channelbags:
                    if slot is None or bag.slot == slot:
                        result.extend(bag.fcurves)
        return result
    return list(action.fcurves)


def _driver_digest(fcurve, deps):
    driver = fcurve.driver
    variables = []
    for var in driver.variables:
        targets = []
        for target in var.targets:
            id_ = target.id
            if isinstance(id_, bpy.types.Object):
                deps.append(id_)
            targets.append((id_.name if id_ is not None else None, target.data_path, target.bone_target,
                            target.transform_type, target.transform_space, target.rotation_mode))
        variables.append((var.name, var.type, tuple(targets)))
    return (fcurve.data_path, fcurve.array_index, fcurve.mute, driver.type, driver.expression, driver.use_self,
            tuple(variables), _fcurve_digest([fcurve]))


def anim_digest(id_, deps, keep=None):
    """(digest, animated paths) of an ID's action, drivers and NLA; ``keep(path)`` filters channels."""
    anim = getattr(id_, "animation_data", None)
    if anim is None:
        return None, set()
    keep = keep or (lambda _path: True)
    fcurves = [f for f in pose.action_fcurves(id_) if keep(f.data_path)]
    drivers = [d for d in anim.drivers if keep(d.data_path)]
    animated = {f.data_path for f in fcurves} | {d.data_path for d in drivers}
    nla = []
    for track in anim.nla_tracks:
        strips = []
        for strip in track.strips:
            curves = [f for f in _action_fcurves(strip.action) if keep(f.data_path)]
            animated |= {f.data_path for f in curves}
            strips.append((strip.name, strip.action.name if strip.action else None, _floats(
                (strip.frame_start, strip.frame_end, strip.action_frame_start, strip.action_frame_end,
                 strip.influence, strip.repeat, strip.scale, strip.blend_in, strip.blend_out)),
                strip.blend_type, strip.extrapolation, strip.mute, strip.use_reverse,
                strip.use_animated_influence, strip.use_animated_time, _fcurve_digest(curves)))
        nla.append((track.name, track.mute, track.is_solo, tuple(strips)))
    digest = (anim.action.name if anim.action else None, _fcurve_digest(fcurves),
              tuple(_driver_digest(d, deps) for d in drivers), anim.use_nla, round(anim.action_influence, 9),
              anim.action_blend_type, anim.action_extrapolation, tuple(nla))
    return digest, animated


def _points_crc(collection, attribute, width):
    values = np.empty(len(collection) * width, dtype=np.float32)
    if len(collection):
        collection.foreach_get(attribute, values)
    return zlib.crc32(values.tobytes())


_CURVE_PROPS = ("use_path", "path_duration", "eval_time", "use_path_follow", "use_path_clamp", "use_radius",
                "use_stretch", "use_deform_bounds", "twist_mode", "twist_smooth", "dimensions", "resolution_u")


def _data_digest(data, deps):
    if isinstance(data, bpy.types.Curve):
        anim, animated = anim_digest(data, deps)
        props = tuple((p, getattr(data, p)) for p in _CURVE_PROPS if hasattr(data, p) and p not in animated)
        splines = []
        for spline in data.splines:
            if spline.type == "BEZIER":
                points = spline.bezier_points
                shape = tuple(_points_crc(points, a, 3) for a in ("co", "handle_left", "handle_right")) + tuple(
                    _points_crc(points, a, 1) for a in ("radius", "tilt"))
            else:
                points = spline.points
                shape = (_points_crc(points, "co", 4),) + tuple(_points_crc(points, a, 1) for a in ("radius", "tilt"))
            splines.append((spline.type, spline.use_cyclic_u, spline.use_endpoint_u, spline.use_bezier_u,
                            spline.order_u, spline.resolution_u, len(points), shape))
        return ("CURVE", data.name, anim, props, tuple(splines))
    if isinstance(data, bpy.types.Mesh):
        return ("MESH", data.name, len(data.vertices), len(data.polygons), _points_crc(data.vertices, "co", 3))
    return None


def _object_digest(obj, seen, depth, keep=None, extra=(), digested=()):
    """Everything of ``obj`` that can move it or what depends on it (recursively: parents, constraint and
    driver targets, up to ``_MAX_DEPTH``); ``digested``: ``obj``'s properties the caller keys itself."""
    if obj.name in seen or depth > _MAX_DEPTH:
        return (obj.name,)
    seen.add(obj.name)
    deps = []
    anim, animated = anim_digest(obj, deps, keep)
    statics = tuple((p, _floats(getattr(obj, p))) for p in _OBJECT_PROPS if p not in animated and p not in digested)
    constraints = tuple(_rna_digest(c, animated, f'constraints["{c.name}"].', deps) for c in obj.constraints)
    bone_constraints = []
    for name in extra:
        pose_bone = obj.pose.bones[name]
        prefix = f'pose.bones["{name}"].constraints'
        bone_constraints.append((name, tuple(_rna_digest(c, animated, f'{prefix}["{c.name}"].', deps)
                                             for c in pose_bone.constraints)))
    parent = None
    if obj.parent is not None:
        parent = (obj.parent_type, obj.parent_bone, _floats(obj.matrix_parent_inverse),
                  _object_digest(obj.parent, seen, depth + 1))
    data = _data_digest(obj.data, deps) if obj.type in ("CURVE", "MESH") and depth > 0 else None
    others = tuple(_object_digest(d, seen, depth + 1) for d in {d.name: d for d in deps}.values())
    return (obj.name, obj.type, obj.rotation_mode, anim, statics, constraints, tuple(bone_constraints), parent,
            data, others)


def _static_channels(obj, body_bone, snapshot, animated):
    """The user's static (not animated, not driven) channel values of the object and the body bone: from
    the snapshot where the preview writes them, else as they are."""
    anim = obj.animation_data
    driven = {(d.data_path, d.array_index) for d in anim.drivers if not d.mute} if anim is not None else set()
    out = []
    for bone_name in (None, body_bone) if body_bone else (None,):
        if snapshot is not None and snapshot.covers(bone_name):
            entry = snapshot.values[bone_name]
            mode = entry["rotation_mode"]
            values = [entry[p] for p in pose.CHANNELS]  # tuples (``Snapshot``)
        else:
            owner = obj if bone_name is None else obj.pose.bones[bone_name]
            mode = owner.rotation_mode
            values = [getattr(owner, p)[:] for p in pose.CHANNELS]
        if not animated and not driven:  # nothing to leave out: the same row as below, built faster
            out.append((mode, *values))
            continue
        row = [mode]
        for prop, value in zip(pose.CHANNELS, values, strict=True):
            path = prop if bone_name is None else pose.bone_path(bone_name, prop)
            curves = animated.get(path, {})
            row.append(tuple(None if (i in curves or (path, i) in driven) else v for i, v in enumerate(value)))
        out.append(tuple(row))
    return tuple(out)


def track_key(obj, scene, snapshot=None, body_bone=None, animated=None):
    """Digest of everything the body track of ``obj`` depends on: the frame range, the body's own channels
    (static values, animation, drivers, NLA), its constraints and their targets (their animation and, for
    curves and meshes, their data), parents; never changes from frame to frame on its own."""
    animated = pose.animated_channels(obj) if animated is None else animated
    bones = _body_chain_names(obj, body_bone)

    def relevant(path):
        return not path.startswith("pose.") or any(path.startswith(f'pose.bones["{b}"].') for b in bones)

    # The object's own channels are keyed by ``_static_channels``, from the user's values: for a rig without a
    # body bone the preview writes its body offset there on every frame.
    digest = _object_digest(obj, set(), 0, keep=relevant, extra=bones, digested=pose.CHANNELS)
    return (scene.name, scene.frame_start, scene.frame_end, body_bone, digest,
            _static_channels(obj, body_bone, snapshot, animated), body_writable(obj, body_bone))


# --------------------------------------------------------------------------------------------------
# Body track: the body's evaluated world matrix on every frame, sampled with frame_set
# --------------------------------------------------------------------------------------------------

# Memory for every rig's body tracks together (128 bytes per frame each); oldest tracks are dropped first.
TRACK_BUDGET = 64 * 1024 * 1024
_tracks = {}  # (scene name, session_uid) -> BodyTrack, oldest first
_guard = {"sampling": 0, "handler": 0}
_serials = itertools.count(1)
stats = {"samplings": 0, "frames_sampled": 0}


class BodyTrack:
    """World matrices (F,4,4) of a body owner (the object, or the object @ the body bone's pose) for the
    frames ``frame_start``..``frame_start + F - 1``, without the preview's body offset."""

    __slots__ = ("frame_start", "matrices", "key", "serial", "seconds", "name")

    def __init__(self, frame_start, matrices, key, name, seconds=0.0):
        self.frame_start = int(frame_start)
        self.matrices = np.asarray(matrices, dtype=np.float64)
        self.key = key
        self.serial = next(_serials)
        self.seconds = seconds
        self.name = name

    @property
    def frame_end(self):
        return self.frame_start + len(self.matrices) - 1

    def __len__(self):
        return len(self.matrices)

    def matrix(self, frame):
        """The body owner's world matrix at integer ``frame`` (held at the ends outside the range)."""
        index = min(max(int(frame) - self.frame_start, 0), len(self.matrices) - 1)
        return self.matrices[index].copy()

    @property
    def nbytes(self):
        return self.matrices.nbytes


def sampling():
    """True while a body track is being sampled (the preview's handler must then do nothing)."""
    return _guard["sampling"] > 0


def in_handler():
    return _guard["handler"] > 0


@contextlib.contextmanager
def handler_scope():
    """The preview's frame-change handler runs inside this: no sampling (no frame_set) from in there."""
    _guard["handler"] += 1
    try:
        yield
    finally:
        _guard["handler"] -= 1


def _track_id(obj, scene):
    return (scene.name, obj.session_uid)


def stored_track(obj, scene):
    """The rig's body track as last sampled (valid or not), or None."""
    return _tracks.get(_track_id(obj, scene))


def valid_track(obj, scene, snapshot=None, key=None):
    """The rig's body track when it still matches what moves the body (``track_key``), else None (a stale
    track is dropped)."""
    ident = _track_id(obj, scene)
    track = _tracks.get(ident)
    if track is None:
        return None
    if key is None:
        snapshot = snapshot_of(obj) if snapshot is None else snapshot
        key = track_key(obj, scene, snapshot, rig.body_bone_name(obj))
    if track.key != key:
        del _tracks[ident]
        return None
    return track


def clear_tracks(obj=None):
    """Forget body tracks (of ``obj`` in any scene; every one when None)."""
    if obj is None:
        _tracks.clear()
        return
    for ident in [i for i in _tracks if i[1] == obj.session_uid]:
        del _tracks[ident]


def tracks_bytes():
    return sum(t.nbytes for t in _tracks.values())


def _store_track(ident, track):
    _tracks.pop(ident, None)
    if track.nbytes > TRACK_BUDGET:
        raise RigError(f"The frame range is too long to sample the body's motion ({len(track)} frames)")
    while _tracks and tracks_bytes() + track.nbytes > TRACK_BUDGET:
        del _tracks[next(iter(_tracks))]
    _tracks[ident] = track


def _owner_world(obj, depsgraph, body_bone):
    evaluated = obj.evaluated_get(depsgraph)
    world = np.array(evaluated.matrix_world, dtype=np.float64)
    if body_bone:
        world = world @ np.array(evaluated.pose.bones[body_bone].matrix, dtype=np.float64)
    return world


def _depsgraph(scene):
    context_scene = getattr(bpy.context, "scene", None)
    if context_scene is not None and context_scene == scene:
        return bpy.context.evaluated_depsgraph_get()
    return scene.view_layers[0].depsgraph


def sample_body_track(obj, scene, snapshot=None):
    """Sample the body owner's evaluated world matrix on every frame of the scene's range by stepping the
    frames (the preview's handler suppressed), then go back to the frame the scene was on (which walks
    the rig with the new track). Returns the BodyTrack. Never call it from a frame-change handler."""
    if in_handler():
        raise RuntimeError("the body's motion cannot be sampled from inside a frame-change handler "
                           "(scene.frame_set there crashes Blender)")
    snapshot = snapshot_of(obj) if snapshot is None else snapshot
    body_bone = rig.body_bone_name(obj)
    obj_name = obj.name
    key = track_key(obj, scene, snapshot, body_bone)
    start, end = scene.frame_start, scene.frame_end
    if end < start:
        raise RigError(f"Scene '{scene.name}' has an empty frame range")
    if (end - start + 1) * 128 > TRACK_BUDGET:
        raise RigError(f"The frame range is too long to sample the body's motion ({end - start + 1} frames)")
    frame, subframe = scene.frame_current, scene.frame_subframe
    # The body channels hold the preview's offset: put the user's values back while sampling (animated
    # ones are re-evaluated by every frame_set anyway; the walk writes the offset again afterwards).
    if snapshot is not None and snapshot.covers(body_bone):
        owner = obj if body_bone is None else obj.pose.bones[body_bone]
        entry = snapshot.values[body_bone]
        owner.rotation_mode = entry["rotation_mode"]
        for prop in pose.CHANNELS:
            setattr(owner, prop, entry[prop])
    clock = time.perf_counter()
    matrices = np.empty((end - start + 1, 4, 4), dtype=np.float64)
    track = None
    try:
        _guard["sampling"] += 1
        try:
            for index, f in enumerate(range(start, end + 1)):
                scene.frame_set(f)
                matrices[index] = _owner_world(bpy.data.objects[obj_name], _depsgraph(scene), body_bone)
        finally:
            _guard["sampling"] -= 1
        obj = bpy.data.objects[obj_name]
        track = BodyTrack(start, matrices, key, obj_name, time.perf_counter() - clock)
        _store_track(_track_id(obj, scene), track)
        stats["samplings"] += 1
        stats["frames_sampled"] += len(matrices)
    finally:
        scene.frame_set(frame, subframe=subframe)
    obj = bpy.data.objects[obj_name]
    if track_key(obj, scene, snapshot_of(obj) if snapshot is None else snapshot, body_bone) != key:
        _tracks.pop(_track_id(obj, scene), None)
        raise RigError(f"What moves the body of '{obj_name}' changes from frame to frame (something it depends "
                       "on is not animated in a way the preview can follow): its motion cannot be cached")
    return track


def ensure_body_track(obj, scene=None, *, snapshot=None, force=False):
    """The valid body track of ``obj`` (sampled now when missing or stale, or when ``force``), or None when
    the body moves by its own F-curves only (the analytic path needs none). Call it outside frame-change
    handlers, e.g. before a bake: it steps the scene's frames and goes back to the current one."""
    scene = scene or bpy.context.scene
    body_bone = rig.body_bone_name(obj)
    if not body_motion_sources(obj, body_bone):
        return None
    snapshot = snapshot_of(obj) if snapshot is None else snapshot
    if not force:
        track = valid_track(obj, scene, snapshot)
        if track is not None:
            return track
    return sample_body_track(obj, scene, snapshot)

def fps(scene):
    return scene.render.fps / scene.render.fps_base


def preview_walk_matrix(velocity, turn_rate, t, scale=1.0):
    """Body-space displacement after ``t`` seconds of walking at ``velocity`` (body space, m/s) while
    turning at ``turn_rate`` (rad/s) about the body's up axis (read-only: rigs walking alike share it)."""
    vx, vy, vz = (float(c) for c in velocity)
    return _preview_walk(vx, vy, vz, float(turn_rate), max(float(t), 0.0))


@functools.lru_cache(maxsize=1024)
def _preview_walk(vx, vy, vz, w, t):
    a = w * t
    c, s = math.cos(a), math.sin(a)  # a turn about the body's z axis, written out (no general axis-angle)
    if abs(w) < 1e-12:
        px, py = vx * t, vy * t
    else:
        px, py = (vx * s + vy * (c - 1.0)) / w, (vx * (1.0 - c) + vy * s) / w
    m = np.array([[c, -s, 0.0, px], [s, c, 0.0, py], [0.0, 0.0, 1.0, vz * t], [0.0, 0.0, 0.0, 1.0]])
    m.setflags(write=False)
    return m


def interpolate(a, b, alpha):
    """(joints (L,J,3), body (4,4)) between two states (``alpha`` in [0, 1])."""
    joints = a.joints + (b.joints - a.joints) * alpha
    ma, mb = Matrix(a.body_matrix.tolist()), Matrix(b.body_matrix.tolist())
    body = np.array(ma.lerp(mb, alpha), dtype=np.float64)
    return joints, body


def ground_for(obj, depsgraph):
    return ground_mod.ground_for(obj, depsgraph)


def simulate_range(obj, scene, depsgraph, frame_start, frame_end, walk=None, snapshot=None):
    """[(frame, state)] for every integer frame in [frame_start, frame_end], simulated from the scene's start
    frame as the preview does (a fresh walk unless ``walk`` is given; ``RangeWalk`` and ``walk_to``)."""
    rig = RangeWalk(obj, scene, depsgraph, walk, snapshot, frame_end=frame_end)
    if rig.sampled:
        depsgraph = _depsgraph(scene)
    result = []
    for frame in range(frame_start, frame_end + 1):
        (state,) = walk_to([rig], scene, depsgraph, frame)
        if rig.error is not None:
            raise rig.error
        result.append((frame, state))
    return result


def frames_needed(frame, scene):
    """The last integer frame whose state a (possibly fractional) ``frame`` needs."""
    lower = math.floor(frame)
    if frame - lower <= 1e-9 or lower < scene.frame_start:
        return lower
    return lower + 1


def state_joints_and_body(walk, obj, scene, depsgraph, snapshot, frame, ground, animated=None):
    """Joints (L,J,3) and body (4,4) at a possibly fractional ``frame`` (sub-frames interpolate)."""
    lower = math.floor(frame)
    alpha = frame - lower
    a = walk.state_at(obj, scene, depsgraph, snapshot, lower, ground, animated)
    if alpha <= 1e-9 or lower < scene.frame_start:
        return a.joints, a.body_matrix, a
    b = walk.state_at(obj, scene, depsgraph, snapshot, lower + 1, ground, animated)
    joints, body = interpolate(a, b, alpha)
    return joints, body, a


__all__ = ["RigSetup", "Walk", "Run", "advance", "BodyTrack", "simulate_range", "ensure_body_track",
           "sample_body_track", "valid_track", "clear_tracks", "preview_walk_matrix", "interpolate", "RigError",
           "RangeWalk", "walk_to"]


# --------------------------------------------------------------------------------------------------
# Walking rigs over a range of frames, outside the frame-change handler (simulate_range, the bake)
# --------------------------------------------------------------------------------------------------


class RangeWalk:
    """One rig walked frame after frame from outside the frame-change handler: its ``Walk`` (a fresh one
    unless given), the user's channels (``snapshot``: the preview's when it has one; ``animated``), its
    ground (``ground_for`` unless given) and, when the body needs one, its body track (sampled now when
    missing or stale; ``sampled`` says so: the scene stepped its frames and came back). ``error``: what
    stopped the walk in ``walk_to``, if anything. ``frame_end``: the last frame ``walk_to`` will be asked for
    (None: not known), so the body inputs computed ahead (``next_input``) go no further. Holds the object's
    name, never the object."""

    # Frames of body inputs computed together (``next_input``): the body matrices of a run of frames, then their
    # velocities, then the steps cost some 15% less than the three frame by frame (a hexapod; fewer cache misses).
    AHEAD = 64

    def __init__(self, obj, scene, depsgraph, walk=None, snapshot=None, ground=None, frame_end=None):
        self.name = obj.name
        self.walk = walk or Walk(obj)
        self.snapshot = snapshot or snapshot_of(obj) or pose.Snapshot()
        self.sampled = False
        self.error = None
        if self.walk.needs_track:
            track = valid_track(obj, scene, self.snapshot)
            if track is None and not in_handler():
                track = sample_body_track(obj, scene, self.snapshot)
                self.sampled = True
                obj = bpy.data.objects[self.name]
                depsgraph = _depsgraph(scene)
            if self.walk.track is not track:
                self.walk.reset()
                self.walk.track = track
        self.ground = ground if ground is not None else ground_for(obj, depsgraph)[1]
        self.animated = pose.animated_channels(obj)
        self.walk.inputs_key(obj, scene, depsgraph, self.snapshot, self.animated)  # as the preview: body_static
        # Where ``walk_to`` left the walk: the frame, its state and body matrix (frame None: not started).
        self.frame = self.state = self.body = None
        self.dt = 1.0 / fps(scene)
        self.frame_end = frame_end
        self._ahead, self._next = [], 0  # BodyInputs of the frames after ``frame`` (``next_input``)

    def begin(self, scene, depsgraph, frame):
        """Put the walk at the latest cached frame at or before integer ``frame`` (the start state when none;
        ``Walk.run_to``), the scene's start frame for earlier frames."""
        obj = bpy.data.objects[self.name]
        walk = self.walk
        frame = max(int(frame), scene.frame_start)
        walk.user_memo = {}  # one UserBody per frame, as during one of the preview's frame changes
        try:
            run = walk.run_to(obj, scene, depsgraph, self.snapshot, frame, self.ground, self.animated)
            if run is None:  # cached
                state = walk.states[frame]
                body = walk.body_matrix(obj, obj.evaluated_get(depsgraph), self.snapshot, frame, self.animated,
                                        scene)
            else:
                frame, state, body = run.frame, run.state, run.previous
        finally:
            walk.user_memo = None
        self.frame, self.state, self.body = frame, state, body
        self._ahead, self._next = [], 0

    def next_input(self, scene, depsgraph):
        """The ``walker.BodyInput`` of the frame after ``frame``: its body matrix (``Walk.body_matrix``) and the
        velocities from ``body`` (``advance``'s inputs), computed ``AHEAD`` frames at a time; raises what
        computing it raised. The user's body is taken as evaluated when a run of frames is computed."""
        if self._next == len(self._ahead):
            self._compute_ahead(scene, depsgraph)
        item = self._ahead[self._next]
        self._next += 1
        if isinstance(item, Exception):
            self._next -= 1  # it stays the next input: the walk is stopped there
            raise item
        return item

    def _compute_ahead(self, scene, depsgraph):
        """The next ``AHEAD`` frames' inputs (to ``frame_end``), ending with the error that stopped them, if any."""
        first = self.frame + 1
        count = self.AHEAD if self.frame_end is None else min(self.AHEAD, max(1, self.frame_end - self.frame))
        obj = bpy.data.objects[self.name]
        evaluated = obj.evaluated_get(depsgraph)
        walk, snapshot, animated, dt = self.walk, self.snapshot, self.animated, self.dt
        bodies, failed = [], None
        walk.user_memo = {}  # as in ``begin``
        for frame in range(first, first + count):
            try:
                bodies.append(walk.body_matrix(obj, evaluated, snapshot, frame, animated, scene))
            except Exception as error:  # noqa: BLE001 - raised when the walk reaches that frame
                failed = error
                break
        walk.user_memo = None
        inputs = []
        if bodies:
            try:
                velocities, angular = transforms.body_velocities(self.body, bodies, dt)
            except Exception as error:  # noqa: BLE001
                failed = error
            else:
                inputs = [walker.BodyInput(m, v, w) for m, v, w in zip(bodies, velocities, angular, strict=True)]
        if failed is not None:
            inputs.append(failed)
        self._ahead, self._next = inputs, 0


def walk_to(walks, scene, depsgraph, frame, *, solve=True):
    """Step every ``RangeWalk`` to integer ``frame`` from where the last call left it (from its walk's latest
    cached frame the first time, or when ``frame`` lies before it: ``RangeWalk.begin``), all together; returns
    their states at ``frame`` (frames before the scene's start hold the start state). Each frame is one
    ``walker.step_many`` for every rig still short of it, as ``advance`` steps them (the same states), with none
    of its per-frame bookkeeping: the states are not cached in the walks. A rig whose walk fails gets ``error``
    and None for a state (and stays stopped); the others go on. ``solve=False``: no IK (``advance``)."""
    target = max(int(frame), scene.frame_start)
    for each in walks:
        if each.error is None and (each.frame is None or each.frame > target):
            try:
                each.begin(scene, depsgraph, target)
            except Exception as error:  # noqa: BLE001 - this rig stops, the others go on
                each.error = error
    active = [each for each in walks if each.error is None and each.frame < target]
    while active:
        _step_once(active, scene, depsgraph, solve)
        active = [each for each in active if each.error is None and each.frame < target]
    return [each.state if each.error is None else None for each in walks]


def _step_once(walks, scene, depsgraph, solve):
    """Step every ``RangeWalk`` of ``walks`` (one frame rate) one frame, as one iteration of ``advance`` (the
    states of ``step_many`` stay views of its batch: they are not cached, see ``_owned``)."""
    ready, inputs = [], []
    dt = walks[0].dt
    for each in walks:
        try:
            inputs.append(each.next_input(scene, depsgraph))
        except Exception as error:  # noqa: BLE001 - this rig stops, the others go on
            each.error = error
            continue
        ready.append(each)
    states = step_together(ready, inputs, dt, solve)
    for each, i, state in zip(ready, inputs, states, strict=True):
        if state is not None:
            each.frame += 1
            each.state, each.body = state, i.matrix
            each.walk.simulated_steps += 1
