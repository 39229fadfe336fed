"""The walk of one rig from the start frame to any frame, with its per-frame state cache (``Walk``), and the
stepping of many rigs together (``advance``).

``Walk`` simulates one rig: the body's world matrix at frame f is sampled from the user's own channels
(F-curves evaluated at f on the body bone and the object, their static values otherwise, parents as
evaluated now), or from its body track (``body_motion``), plus the preview walk when ``preview_walk`` is on.
State at the start frame is ``init_state``; each later frame is one ``step`` from the previous frame's state.
States are cached per frame, so a frame is reached from the nearest earlier cached frame: the same inputs
give the same states whatever order frames are visited in. The cache is bounded (``max_bytes``): when full,
frames are thinned to checkpoints (every 2nd, 4th, ... frame kept), which costs re-simulation, never accuracy.
"""

import dataclasses
import functools
import math

import numpy as np
from mathutils import Matrix

from ..core import transforms, walker
from . import ground as ground_mod
from . import pose, pose_math, user_channels
from .body_motion import body_motion_sources, motion_key, sampling_notice
from .cache_keys import channels_digest, object_base_key, rounded_key, static_channels
from .controls import ControlWriter
from .rig import RigError
from .rig_config import RigSetup

DEFAULT_MAX_BYTES = 64 * 1024 * 1024  # per rig


class Walk:
    """One rig's walk from the start frame, with its per-frame state cache. Holds no bpy references."""

    # Simulating ahead (``run_to(..., ahead=True)``, the preview): a frame that is not cached is reached with a
    # block of frames past it, stepped without IK and solved in one batch (``advance``). The first block is
    # short (a quick first frame); each next one of an unbroken playback is twice as long, up to AHEAD_MAX, and
    # up to AHEAD_RIG_FRAMES frames of all rigs stepped together: a block is one frame's wait, and 64 frames
    # of 100 rigs would stall the playback for some 2 s.
    AHEAD_FIRST = 4
    AHEAD_MAX = 64
    AHEAD_RIG_FRAMES = 256

    def __init__(self, obj, setup=None):
        self.uid = obj.session_uid
        self.name = obj.name
        self.setup = setup or RigSetup.build(obj)
        self.writer = pose.ChainWriter(obj, self.setup.chains, self.setup.config.foot_bones)
        # the spine bones the leg groups bend (None: a rigid body)
        self.spine = pose.SpineWriter(obj, self.setup.spine_bones, self.setup.config.spine.axis,
                                      self.setup.spine_gains or None) if self.setup.spine_bones else None
        # Controls output: the leg controls the walk poses instead of the leg bones (None: bone rotations)
        self.controls = ControlWriter(obj, self.setup) if self.setup.output_mode == "CONTROLS" else None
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
        # {frame: pose.UserBody} of frames stepped ahead, kept across frame changes until their write-back
        # (``begin_frame_change``): only for a body moved by its own F-curves alone (``needs_track`` False), whose
        # parents are the same on every frame while the cache holds (``inputs_key`` checks them).
        self._ahead_users = {}
        # (memo, frame change, pose.BodyCarrier): the carrier of the body bone while ``user_memo`` is that memo during
        # that frame change (``_user_body``); nothing above the body's own basis changes there.
        self._carrier = None
        self._frame_change = 0
        self.body_static = False  # set by ``inputs_key``: no F-curve moves the body, its UserBody is the same
        self._static_user = None  # on every frame: that one UserBody (dropped by ``reset``)
        self._static_core = None  # and its core body matrix
        self._static_matrices = None  # and the same UserBody in mathutils Matrices (``user_matrices``)
        self.body_frame_matrix = Matrix(self.setup.body_frame.tolist())  # setup.body_frame for mathutils
        self.notice = "; ".join(n for n in (sampling_notice(obj, self.setup.body_bone, self.motion_sources,
                                                            self.setup.writes_body), self.setup.spine_note) if n) \
            or None
        self.block = self.AHEAD_FIRST  # frames of the next block simulated ahead

    def spine_pose(self, state):
        """``pose.apply``'s ``spine`` for ``state``: (the spine writer, its bend), or None for a rigid body."""
        return None if self.spine is None else (self.spine, state.spine_bend)

    # Inputs ------------------------------------------------------------------------------------------

    def inputs_key(self, obj, scene, depsgraph, snapshot, animated):
        """What the cached states depend on beyond the setup: frame range and rate, body animation,
        parents of the body as evaluated now (analytic path), or the body track it walks on."""
        statics = static_channels(obj, self.setup.body_bone, snapshot, animated)
        self.body_static = False
        render = scene.render
        if self.needs_track:
            track = self.track
            return (scene.frame_start, render.fps, render.fps_base, track.serial if track is not None else None,
                    statics)
        evaluated = obj.evaluated_get(depsgraph)
        relevant = []
        if animated:
            prefixes = tuple(f'pose.bones["{n}"].' for n in self._body_chain(obj))
            for path, curves in animated.items():
                if not path.startswith("pose.") or path.startswith(prefixes):
                    relevant.extend((path, index, fcurve) for index, fcurve in curves.items())
        base = object_base_key(obj, evaluated)
        parent = None
        if self.setup.body_bone:
            bone = obj.data.bones[self.setup.body_bone]
            if bone.parent is not None:
                parent = rounded_key(pose.posed_matrix(obj, evaluated, bone.parent.name, {}, {}))
        # Nothing animated moves the body: what it is built from (static channels, parents as evaluated now)
        # is all in this key, so one UserBody serves every frame while the key holds (``user_body``).
        self.body_static = not relevant
        return (scene.frame_start, render.fps, render.fps_base, channels_digest(relevant) if relevant else (), base,
                parent, statics)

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

    def begin_frame_change(self):
        """The preview's frame change starts: ``user_body`` keeps each frame's UserBody, and a frame stepped ahead
        during an earlier frame change finds its own again (the write-back of a frame in a block then reads the
        user's body once, not twice); a body on a track reads its parents as evaluated now, so it keeps them for
        this frame change only."""
        self._frame_change += 1
        if self.needs_track:
            self.user_memo = {}
            return
        if len(self._ahead_users) > 2 * self.AHEAD_MAX:  # frames stepped past but never shown (jumps)
            self._ahead_users.clear()
        self.user_memo = self._ahead_users

    def end_frame_change(self, frame):
        """The pose of ``frame`` is written: its UserBody is no longer needed."""
        if self.user_memo is self._ahead_users:
            self._ahead_users.pop(frame, None)
        self.user_memo = None

    def user_matrices(self, user):
        """``user`` (a ``user_body``) for ``pose.apply``, which takes numpy or mathutils matrices: the static body's
        converted to mathutils once (the same values it would convert on every frame)."""
        if user is not self._static_user:
            return user
        if self._static_matrices is None:
            self._static_matrices = pose.user_body_matrices(user)
        return self._static_matrices

    def _user_body(self, obj, evaluated, snapshot, frame, animated):
        body_bone = self.setup.body_bone
        carrier = None
        memo = self.user_memo
        if memo is not None and body_bone is not None and (not animated or animated.keys().isdisjoint(
                user_channels.CHANNELS)):  # the object's own channels are not animated: one carrier for every frame
            kept = self._carrier
            if kept is None or kept[0] is not memo or kept[1] != self._frame_change:
                kept = self._carrier = (memo, self._frame_change,
                                        pose.body_carrier(obj, evaluated, snapshot, body_bone, frame, animated))
            carrier = kept[2]
        user = pose.user_body(obj, evaluated, snapshot, body_bone, frame, animated, carrier)
        track = self.track
        if (track is not None and self.setup.body_bone is None and self.setup.writes_body and frame == int(frame)
                and track.frame_start <= frame <= track.frame_end):
            # The object is the body and carries the preview's offset: its evaluated world has the float32
            # rounding of whatever offset was written last, so a pose would depend on the frames shown before.
            # The track holds the object's world with the user's own channels (as the direct bake takes it).
            world = track.matrix(frame)
            user = user._replace(world=world, base=world @ pose_math.affine_inverse(user.basis), object_world=world)
        return user

    def core_body(self, owner_world):
        """The core's body matrix (world, rigid) of the body owner's world matrix (4x4 numpy, or an (F,4,4) stack)."""
        m = owner_world @ self.setup.body_frame
        m[..., :3, :3] /= np.linalg.norm(m[..., :3, :3], axis=-2, keepdims=True)  # rigid (drops residual shear/scale)
        return m

    def _walked(self, m, frames, obj, scene):
        """``m``, the core body at ``frames`` ((4,4) for one frame, (F,4,4) for F), with the preview walk when on."""
        settings = obj.procedural_legs
        if not settings.preview_walk:
            return m
        walks = [preview_walk_matrix(settings.preview_velocity, settings.preview_turn_rate,
                                     (frame - scene.frame_start) / fps(scene), self.setup.scale) for frame in frames]
        return m @ (walks[0] if m.ndim == 2 else np.stack(walks))

    def body_matrices(self, obj, evaluated, snapshot, frames, animated, scene):
        """(the ``body_matrix`` of each integer frame of ``frames`` up to the first one that fails, that frame's error
        or None). A body on the user's channels that changes from frame to frame is sampled for all the frames not
        cached in one pass (``pose.user_bodies``, one stack of core bodies: the same values), the rest frame by
        frame."""
        memo = self.user_memo
        todo = [] if self.needs_track or self.body_static or self.track is not None else [
            f for f in frames if f not in self.bodies and (memo is None or f not in memo)]
        if len(todo) > 1:
            try:
                stacked, users = pose.user_bodies(obj, evaluated, snapshot, self.setup.body_bone, todo, animated)
                cores = self._walked(self.core_body(stacked.world), todo, obj, scene)
            except Exception:  # noqa: BLE001 - frame by frame below: the list ends at the frame that fails
                pass
            else:
                for frame, user, m in zip(todo, users, cores, strict=True):
                    if memo is not None:
                        memo[frame] = user
                    self.bodies[frame] = m
        bodies = []
        for frame in frames:
            try:
                bodies.append(self.body_matrix(obj, evaluated, snapshot, frame, animated, scene))
            except Exception as error:  # noqa: BLE001 - raised when the walk reaches that frame
                return bodies, error
        return bodies, None

    def body_matrix(self, obj, evaluated, snapshot, frame, animated, scene):
        """The animated body (core body frame, world, rigid) at an integer ``frame``, preview walk included."""
        cached = self.bodies.get(frame)
        if cached is not None:
            return cached
        if self.needs_track:
            if self.track is None:
                raise RigError(f"The body of '{obj.name}' moves by {', '.join(self.motion_sources)}: its motion "
                               "must be sampled first (body_motion.ensure_body_track)")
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
        m = self._walked(m, (frame,), obj, scene)
        self.bodies[frame] = m
        return m

    # States ------------------------------------------------------------------------------------------

    def reset(self):
        self.states.clear()
        self.bodies.clear()
        self.stride = 1
        self.block = self.AHEAD_FIRST
        self._static_user = self._static_core = self._static_matrices = None
        self._ahead_users.clear()
        self._carrier = None

    def state_at(self, obj, scene, depsgraph, snapshot, frame, ground, animated=None):
        """The walker state at integer ``frame`` (frames before the start frame hold the start state)."""
        run = self.run_to(obj, scene, depsgraph, snapshot, frame, ground, animated)
        if run is None:
            return self.states[max(int(frame), scene.frame_start)]
        advance([run])
        if run.error is not None:
            raise run.error
        return run.state

    def run_to(self, obj, scene, depsgraph, snapshot, frame, ground, animated=None, ahead=False, rigs=1):
        """None when the state at integer ``frame`` is cached, else a ``Run`` from the nearest earlier cached
        frame (the start state made and cached first when there is none) that ``advance`` steps to it.
        ``ahead``: the run goes on past ``frame`` to the end of a block (``block_end``; ``rigs``: how many rigs
        the frame change steps together)."""
        start = scene.frame_start
        frame = max(int(frame), start)
        if frame in self.states:
            return None
        if animated is None:
            animated = user_channels.animated_channels(obj)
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
        target = self.block_end(frame, scene, playing=f >= frame - 1, rigs=rigs) if ahead else frame
        return Run(self, obj, evaluated, snapshot, animated, scene, ground, f, target, state, previous, frame)

    def block_end(self, frame, scene, playing, rigs=1):
        """The last frame of the block simulated ahead from integer ``frame`` (never past the scene's end frame
        unless ``frame`` is): ``block`` frames long when ``playing`` (the frame before is cached, or it is the
        start), which then doubles for the next block; else (a jump) the first block's length again. With
        ``rigs`` stepped together a block holds at most ``AHEAD_RIG_FRAMES`` rig-frames (never under
        ``AHEAD_FIRST`` frames)."""
        longest = max(self.AHEAD_FIRST, min(self.AHEAD_MAX, self.AHEAD_RIG_FRAMES // max(1, int(rigs))))
        self.block = min(self.AHEAD_FIRST if not playing else self.block, longest)
        end = min(frame + self.block - 1, max(frame, scene.frame_end))
        self.block = min(2 * self.block, longest)
        return end

    def _store(self, frame, state, start):
        self.states[frame] = state
        if self.nbytes() > self.max_bytes:
            self._thin(start, frame)

    def _thin(self, start, keep):
        """The cache is full: keep checkpoints every ``stride`` frames from ``start`` (and ``keep``, the newest).

        ``stride`` is the smallest power of two (never smaller than before, until ``reset``) for which the
        checkpoints over the frames walked so far (``span``: ``start`` to the furthest cached frame) fill at most
        half of the ``capacity`` states that fit in ``max_bytes``; the other half takes the frames walked next.
        Every frame up to the furthest was walked, and a multiple of a power-of-two stride is one of every
        smaller stride, so each checkpoint is still cached: a jump back to any walked frame re-simulates at most
        ``stride - 1 < 4 * span / (capacity - 4)`` frames (the bound)."""
        capacity = max(self.max_bytes // (self.bytes_per_frame + 128), 4)  # a state and its body matrix
        span = max(self.states) - start + 1
        while span / self.stride + 2 > capacity / 2:  # checkpoints, ``start`` and ``keep``
            self.stride *= 2
        self._drop_between_checkpoints(start, keep)
        while self.nbytes() > self.max_bytes and len(self.states) > 2 and self.stride <= span:
            self.stride *= 2  # a tiny budget: fewer checkpoints rather than more memory
            self._drop_between_checkpoints(start, keep)

    def _drop_between_checkpoints(self, start, keep):
        for f in [f for f in self.states if (f - start) % self.stride and f != keep]:
            del self.states[f]
            self.bodies.pop(f, None)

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
                 "previous", "dt", "start", "error", "needed", "inputs")

    def __init__(self, walk, obj, evaluated, snapshot, animated, scene, ground, frame, target, state, previous,
                 needed=None):
        self.walk, self.obj, self.evaluated, self.snapshot = walk, obj, evaluated, snapshot
        self.animated, self.scene, self.ground = animated, scene, ground
        self.frame, self.target, self.state, self.previous = frame, target, state, previous
        self.needed = target if needed is None else needed
        self.dt = 1.0 / fps(scene)
        self.start = scene.frame_start
        self.error = None
        self.inputs = None  # the body inputs of the frames still to step (``advance``)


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


# From this many pairs on, ``_body_inputs`` takes their velocities in one numpy pass.
_BATCHED_VELOCITIES = 4


def _body_inputs(previous, bodies, dt):
    """``walker.BodyInput`` (or the error computing it raised) of each body matrix ``bodies[i]`` one frame (``dt``)
    after ``previous[i]``. Many pairs: one ``transforms.velocities_between`` of all of them, bit-identical to
    ``body_velocity`` pair by pair."""
    if len(bodies) >= _BATCHED_VELOCITIES:
        try:
            velocities, angular = transforms.velocities_between(np.array(previous), np.array(bodies), dt)
            return [walker.BodyInput(m, v, w) for m, v, w in zip(bodies, velocities, angular, strict=True)]
        except Exception:  # noqa: BLE001 - pair by pair below, so that only the failing pairs stop
            pass
    inputs = []
    for p, m in zip(previous, bodies, strict=True):
        try:
            inputs.append(walker.BodyInput(m, *transforms.body_velocity(p, m, dt)))
        except Exception as error:  # noqa: BLE001
            inputs.append(error)
    return inputs


def _run_inputs(run):
    """The ``walker.BodyInput`` of every frame ``run`` steps (``frame + 1`` to ``target``), or in its place the error
    computing it raised: the body matrices (``Walk.body_matrix``, which does not depend on the states: the list
    ends at the first frame whose body fails) and the velocities from each frame's previous one, all the frames'
    in one ``_body_inputs`` (a block of 64 frames: one numpy pass instead of 64 pair by pair)."""
    bodies, failed = run.walk.body_matrices(run.obj, run.evaluated, run.snapshot, range(run.frame + 1, run.target + 1),
                                            run.animated, run.scene)
    inputs = _body_inputs([run.previous, *bodies[:-1]], bodies, run.dt) if bodies else []
    if failed is not None:
        inputs.append(failed)
    return iter(inputs)


def advance(runs, solve=True):
    """Step every run to its target frame. Runs on the same frame rate step together: each frame, every rig
    still short of its target goes through one ``walker.step_many`` call without IK (rigs sharing a ground
    object share its ray casts), which gives the states ``walker.step`` gives rig by rig (bit-identical but for
    the solved joints; joints never feed the next step), so a frame's pose does not depend on which rigs were
    walked with it. Each run's body inputs are computed first, for all its frames at once (``_run_inputs``).
    Then the IK of every frame stepped, of every rig, is solved in one batch
    (``walker.solve_joints``: the joints ``step(..., solve=True)`` gives, within ~1e-12 m) and the states are
    cached. A rig whose step fails before its ``needed`` frame gets ``error`` set and stops; after it, the
    run just ends there (what was simulated ahead is kept); the others go on.
    ``solve=False`` leaves the IK out: the states' joints are None (``walker.solve_joints``)."""
    active = [r for r in runs if r.frame < r.target and r.error is None]
    for r in active:
        r.inputs = _run_inputs(r)
    stepped = []  # (run, frame, state) stepped without IK, solved and cached at the end
    while active:
        groups = {}
        for r in active:
            groups.setdefault(r.dt, []).append(r)
        for dt, group in groups.items():
            ready, inputs = [], []
            for r in group:
                item = next(r.inputs)  # (the inputs reach the target, or end with what stops the run)
                if isinstance(item, Exception):
                    _stop(r, item)  # this rig stops, the others go on
                    continue
                ready.append(r)
                inputs.append(item)
            if not ready:
                continue
            states = step_together(ready, inputs, dt, False, own=True)
            for r, i, state in zip(ready, inputs, states, strict=True):
                if state is None:
                    error, r.error = r.error, None
                    _stop(r, error)
                    continue
                r.frame += 1
                r.state, r.previous = state, i.matrix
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
    except Exception as error:  # noqa: BLE001 - find the failing run(s) one by one below
        by_run = {}
        for row in stepped:
            by_run.setdefault(id(row[0]), []).append(row)
        if len(by_run) == 1:  # this rig stops, the others go on
            run, frame = stepped[0][0], stepped[0][1]
            run.frame, run.target = frame - 1, frame - 1
            _stop(run, error)
            return
        for rows in by_run.values():
            _solve_and_store(rows)
        return
    for (r, frame, state), (joints, status) in zip(stepped, solved, strict=True):
        state = walker.with_joints(state, joints, status)
        r.walk._store(frame, state, r.start)
        if frame == r.frame:
            r.state = state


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
