"""The walk over a range of frames, outside the frame-change handler: the bake's source. ``simulate_range`` gives
per-frame states; ``RangeWalk`` and ``walk_to`` step many rigs frame after frame (one ``walker.step_many`` per
frame, optionally without IK), and ``pose.pose_frames`` gives the channel values the preview would write on
every frame at once."""

import bpy

from ..core import transforms, walker
from . import snapshots, user_channels
from .body_motion import in_handler, sample_body_track, scene_depsgraph, valid_track
from .snapshots import snapshot_of
from .walk_setup import Walk, fps, ground_for, step_together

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
        self.snapshot = snapshot or snapshot_of(obj) or snapshots.Snapshot()
        self.sampled = False
        self.error = None
        if self.walk.needs_track:
            track = valid_track(obj, scene, self.snapshot)
            if track is None and not in_handler():
                track = sample_body_track(obj, scene, self.snapshot)
                self.sampled = True
                obj = bpy.data.objects[self.name]
                depsgraph = scene_depsgraph(scene)
            if self.walk.track is not track:
                self.walk.reset()
                self.walk.track = track
        self.ground = ground if ground is not None else ground_for(obj, depsgraph)[1]
        self.animated = user_channels.animated_channels(obj)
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
        depsgraph = depsgraph or bpy.context.evaluated_depsgraph_get()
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
        evaluated = obj.evaluated_get(depsgraph or bpy.context.evaluated_depsgraph_get())
        walk, snapshot, animated, dt = self.walk, self.snapshot, self.animated, self.dt
        walk.user_memo = {}  # as in ``begin``
        try:
            bodies, failed = walk.body_matrices(obj, evaluated, snapshot, range(first, first + count), animated, scene)
        finally:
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
    and None for a state (and stays stopped); the others go on. ``solve=False``: no IK (``advance``).
    ``depsgraph`` None: the context's evaluated depsgraph, got where a walk reads it (``begin`` and each block of
    body inputs: once in 64 frames, not on every frame)."""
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


def simulate_range(obj, scene, depsgraph, frame_start, frame_end, walk=None, snapshot=None):
    """[(frame, state)] for every integer frame in [frame_start, frame_end], simulated from the scene's start
    frame as the preview does (a fresh walk unless ``walk`` is given; ``RangeWalk`` and ``walk_to``)."""
    rig = RangeWalk(obj, scene, depsgraph, walk, snapshot, frame_end=frame_end)
    if rig.sampled:
        depsgraph = scene_depsgraph(scene)
    result = []
    for frame in range(frame_start, frame_end + 1):
        (state,) = walk_to([rig], scene, depsgraph, frame)
        if rig.error is not None:
            raise rig.error
        result.append((frame, state))
    return result
