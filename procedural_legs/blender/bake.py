"""Bake the walk into a new Action (its operators ``procedural_legs.bake`` and ``restore_action``: ``bake_ops``).

The bake samples the rig's walk frame by frame exactly as the live preview shows it, every channel the walk
moves plus every channel the user's own action animates, and writes them into a NEW action named after the
rig, assigned to the armature (or put on an NLA track). Two ways to sample (``bake_samplers``), with the
same values:

* direct (``DirectSampler``), for every rig ``direct_refusal`` accepts: the rigs of the job are walked
  together in memory with the preview's own walk (``range_walk.walk_to``: one ``walker.step_many`` per frame,
  no IK), every frame's IK is solved in one batch (``walker.solve_joints``) and turned into channel values for
  all frames at once (``pose.pose_frames``), with no ``scene.frame_set`` per frame;
* frame_set (``FrameSetDriver``), for the others: the live preview poses the rig on each ``frame_set`` and
  the channels and feet are read back.

``BakeResult.method`` says which one baked a rig (``fallback``: why not directly). Keys go in through
``keyframe_points.add`` + ``foreach_set`` (never ``keyframe_insert``) through ``action_api`` (legacy actions on
4.2/4.3, layered/slotted ones on 4.4+).

Non-destructive: the user's previous action is never written into; it is kept alive by a pointer on the
settings (``bake_previous_action``) and ``restore_action`` puts it back. Nothing is half-written: the new
action is complete before it is assigned, and an error or a cancel removes it and restores the rig.

The pieces, usable from scripts and tests:

* ``bake_keys.bake_channels(obj, frames, channel_values, ...)``: the seam; writes given per-frame values of
  channels into a new action (does not assign it).
* ``BakeJob``: the whole bake (validate, sample, build, install, verify) as a generator for progress and
  cancel; ``bake(obj, ...)`` runs one to the end.
"""

import contextlib
import json
import time
from dataclasses import dataclass, field

import bpy
import numpy as np

from . import action_api, bake_sparse, pose, rig, rig_config
from .bake_keys import (
    DEFAULT_TOLERANCE,
    EXACT_TOLERANCE,
    BakeError,
    ChannelReader,
    animated_channels,
    apply_static,
    bake_channels,
    body_bone,
    capture_static,
    foot_positions,
    key_ends,
    leg_chains,
    make_continuous,
    merge_channels,
    reduce_keys,
    splice_keys,
    users_curves,
    walk_channels,
    write_keys,
)
from .bake_samplers import DirectSampler, FrameSetDriver, default_driver, direct_refusal

FITTED = ("REDUCE", "SPARSE")  # key modes verified against the tolerance after installing (and refined)


@dataclass
class BakeResult:
    action_name: str = ""
    frames: int = 0
    channels: int = 0
    fcurves: int = 0
    keys: int = 0
    max_foot_error: float = 0.0  # metres, world space, measured on the installed action (when verified)
    verified: bool = False  # measured, and every foot within the tolerance on every frame
    nla_track: str = ""
    attempts: list = field(default_factory=list)  # largest foot error of each verification pass
    seconds: dict = field(default_factory=dict)
    method: str = ""  # how the walk was sampled: "direct" (DirectSampler) or "frame_set" (FrameSetDriver)
    fallback: str = ""  # why a rig went through frame_set (direct_refusal), "" when it did not

    @property
    def slow_path_note(self):
        """For the report: why this rig was baked frame by frame (the slower path), or ""."""
        return f" (baked frame by frame: {self.fallback})" if self.method == "frame_set" and self.fallback else ""


def check_bakeable(obj, frame_start, frame_end):
    """Raise BakeError with the reason when ``obj`` cannot be baked over the range."""
    if obj is None or obj.type != "ARMATURE":
        raise BakeError("Select an armature to bake")
    if obj.library is not None or not obj.is_editable:
        raise BakeError(f"'{obj.name}' is linked from a library and cannot be changed: make it local or override it")
    if obj.mode == "EDIT":
        raise BakeError("Leave Edit Mode before baking")
    if frame_end < frame_start:
        raise BakeError(f"Empty frame range {frame_start}-{frame_end}: the end comes before the start")
    legs = leg_chains(obj)
    body_bone(obj, legs)
    for problem in setup_problems(obj):
        raise BakeError(f"Cannot bake '{obj.name}': {problem}")
    return legs


def setup_problems(obj):
    """Messages of the setup problems the panel shows (rig-wide, and of the enabled legs)."""
    try:
        from . import problems
    except ImportError:
        return []
    enabled = {i for i, leg in enumerate(obj.procedural_legs.legs) if leg.enabled}
    return [p.message for p in problems.find_problems(obj) if p.leg_index is None or p.leg_index in enabled]


class BakeJob:
    """One bake of one or several rigs as a generator: ``for fraction in job.steps(): ...``; ``cancel()``
    between steps undoes everything. ``run()`` does it all at once and returns the (first) BakeResult.

    All rigs are checked before anything changes, then sampled together (per frame, one ``walker.step_many``
    walks every direct rig and one ``frame_set`` poses every other), so baking many rigs costs one pass over
    the frames, not one per rig. ``direct=False`` samples every rig through the driver."""

    def __init__(self, scene, obj, frame_start, frame_end, *, mode="EVERY", step=1, tolerance=DEFAULT_TOLERANCE,
                 use_nla=False, interpolation="LINEAR", driver=None, verify=None, action_name=None, direct=True,
                 into_bake=False):
        if mode not in {"EVERY", "STEP", *FITTED}:
            raise ValueError(f"unknown key mode {mode!r}")
        objects = list(obj) if isinstance(obj, (list, tuple)) else [obj]
        self.scene_name = scene.name
        self.frame_start, self.frame_end = int(frame_start), int(frame_end)
        self.mode, self.step_size, self.tolerance = mode, max(1, int(step)), float(tolerance)
        self.use_nla, self.interpolation = use_nla, interpolation
        self.driver = driver or default_driver(scene, objects)
        # Rigs direct_refusal accepts skip frame_set (False: every rig through the driver, as before)
        self.direct = direct
        # True: frames start..end are baked into each rig's existing bake (``baked_target``), keys outside them
        # unchanged, instead of into a new action
        self.into_bake = into_bake
        self.verify = (mode in FITTED) if verify is None else verify
        # first per-channel tolerance as a share of the foot tolerance (then verified in world space);
        # measured best on a walking hexapod
        self.guess = 0.5 if interpolation == "LINEAR" else 1.0
        self.rigs = [_RigBake(self, o.name, action_name if len(objects) == 1 else None) for o in objects]
        self._undo = []
        self._done = False

    @property
    def scene(self):
        return bpy.data.scenes[self.scene_name]

    @property
    def result(self):
        return self.rigs[0].result

    @property
    def results(self):
        return [r.result for r in self.rigs]

    @property
    def obj_name(self):
        return self.rigs[0].obj_name

    def run(self):
        for _ in self.steps():
            pass
        return self.result

    def steps(self):
        """Yields progress in [0, 1]; raises BakeError (after rolling back) when it cannot finish."""
        try:
            yield from self._steps()
        except BaseException:
            self.rollback()
            raise
        self._done = True

    def cancel(self):
        if not self._done:
            self.rollback()

    def rollback(self):
        for rig_bake in reversed(self.rigs):
            rig_bake.rollback()
        while self._undo:
            with contextlib.suppress(Exception):
                self._undo.pop()()

    def _steps(self):
        clock = time.perf_counter()
        scene = self.scene
        for rig_bake in self.rigs:  # every rig checked before anything changes
            rig_bake.legs = check_bakeable(rig_bake.obj, self.frame_start, self.frame_end)
            if self.into_bake:
                baked_target(rig_bake.obj)  # refuses the user's own action before anything changes
        names = [r.obj_name for r in self.rigs]
        if len(set(names)) != len(names):
            raise BakeError("The same armature is listed twice")
        frames = np.arange(self.frame_start, self.frame_end + 1)
        original_frame = scene.frame_current
        self._undo.append(lambda: self.scene.frame_set(original_frame))
        for rig_bake in self.rigs:
            rig_bake.prepare(frames)

        # 1. sample the walk frame by frame: the direct rigs walk together in memory, one frame_set poses
        # every other rig
        self._choose_methods(scene)
        direct = [r for r in self.rigs if r.result.method == "direct"]
        posed = [r for r in self.rigs if r.result.method == "frame_set"]
        sampler = DirectSampler(scene, direct, frames) if direct else None
        if sampler is not None:
            sampler.start()
        for rig_bake in posed:
            self.driver.start(rig_bake.obj)
        sample_share = 0.8 if self.verify else 0.95
        for number, frame in enumerate(frames.tolist()):
            self.driver.pose(frame)
            if sampler is not None:
                sampler.step(number, frame, scene)
            if posed:
                depsgraph = bpy.context.evaluated_depsgraph_get()
                for rig_bake in posed:
                    obj = rig_bake.obj
                    self.driver.check(obj, frame)
                    rig_bake.sample(obj, number, depsgraph)
            if number % 10 == 0:
                yield sample_share * (number + 1) / len(frames)
        for rig_bake in posed:
            self.driver.finish(rig_bake.obj)
        if sampler is not None:
            for _ in sampler.finish():
                yield sample_share
        seconds = time.perf_counter() - clock

        # 2. build every action, complete, before anything points at it; 3. install them
        for rig_bake in self.rigs:
            rig_bake.result.seconds["sample"] = seconds
            rig_bake.build(frames)
        yield sample_share
        for rig_bake in self.rigs:
            rig_bake.install()

        # 4. reduced keys are verified in world space on the installed actions; failing frames get keys
        if self.verify:
            clock = time.perf_counter()
            pending = list(self.rigs)
            for attempt in range(9):
                for rig_bake in pending:
                    rig_bake.errors = np.empty((len(frames), len(rig_bake.tips)))
                for number, frame in enumerate(frames):
                    scene.frame_set(int(frame))
                    depsgraph = bpy.context.evaluated_depsgraph_get()
                    for rig_bake in pending:
                        rig_bake.measure(number, depsgraph)
                    if number % 25 == 0:
                        yield sample_share + (1.0 - sample_share) * (number + 1) / len(frames) / 2
                pending = [r for r in pending if not r.refine(frames, attempt)]
                if not pending:
                    break
            for rig_bake in self.rigs:
                rig_bake.result.seconds["verify"] = time.perf_counter() - clock

        scene.frame_set(original_frame)
        for rig_bake in self.rigs:
            if self.into_bake:
                rig_bake.splice(frames)
            else:
                rig_bake.finalize(frames)
        self._undo.clear()
        yield 1.0

    def _choose_methods(self, scene):
        """Each rig's ``result.method``: "direct" unless ``direct_refusal`` gives a reason (kept in
        ``result.fallback``), the job asks for frame_set, or a custom driver poses the rigs."""
        depsgraph = bpy.context.evaluated_depsgraph_get()
        for rig_bake in self.rigs:
            if not self.direct:
                reason = "the direct path is switched off"
            elif not isinstance(self.driver, FrameSetDriver):
                reason = "a custom driver poses the rigs"
            else:
                reason = direct_refusal(rig_bake.obj, rig_bake.legs, scene, depsgraph, self.frame_start,
                                        self.frame_end)
            rig_bake.result.method = "frame_set" if reason else "direct"
            rig_bake.result.fallback = reason or ""


def _check_finite_keys(obj, frames, values):
    """Raise BakeError, before any action is made, when a computed channel value is not finite (or would not fit
    Blender's float32 keys): a bake never writes a NaN key."""
    if values and (np.abs(np.concatenate(list(values.values()), axis=1)) < 3.0e38).all():
        return  # every value finite and within float32 (NaN compares False): all channels at once, the usual case
    for channel, column in values.items():
        bad = ~(np.isfinite(column) & (np.abs(column) < 3.0e38)).all(axis=1)
        if bad.any():
            raise BakeError(f"'{obj.name}': the walk gave a non-finite {channel.data_path} at frame "
                            f"{int(frames[np.flatnonzero(bad)[0]])}: nothing was baked (look for NaN, infinite or "
                            "huge settings, or a zero scale, in the Problems box)")


class _RigBake:
    """The part of a BakeJob that concerns one rig (holds names, never bpy references across steps)."""

    def __init__(self, job, obj_name, action_name):
        self.job, self.obj_name, self.action_name = job, obj_name, action_name
        self.result = BakeResult()
        self._undo = []  # callables restoring the rig, newest last
        self._created = None
        self.legs = []
        self.setup = None  # rig_config.RigSetup of the rig, read in ``prepare``
        self.leg_fits = []  # the legs a sparse bake fits together against their feet (bake_sparse.LegFit)

    @property
    def obj(self):
        return bpy.data.objects[self.obj_name]

    # the job's options
    mode = property(lambda self: self.job.mode)
    step_size = property(lambda self: self.job.step_size)
    tolerance = property(lambda self: self.job.tolerance)
    use_nla = property(lambda self: self.job.use_nla)
    interpolation = property(lambda self: self.job.interpolation)
    guess = property(lambda self: self.job.guess)
    frame_start = property(lambda self: self.job.frame_start)

    def rollback(self):
        while self._undo:
            undo = self._undo.pop()
            with contextlib.suppress(Exception):
                undo()
        if self._created is not None:
            with contextlib.suppress(Exception):
                action_api.remove_action(self._created)
            self._created = None

    def prepare(self, frames):
        obj = self.obj
        settings = obj.procedural_legs
        self.tips = [leg.tip for leg in self.legs]
        index = {name: i for i, name in enumerate(obj.pose.bones.keys())}
        self.tip_indices = np.array([index[name] for name in self.tips], dtype=np.int64)
        # Remember everything we may change, to put it back on error or cancel (undone newest first).
        original = action_api.assigned(obj)
        original_slot = original.slot_identifier if original else ""
        was_preview = settings.live_preview
        self._undo.append(lambda: setattr(self.obj.procedural_legs, "live_preview", was_preview))
        self._undo.append(lambda: self._reassign(original.action if original else None, original_slot))
        self.original = original

        # The walk is sampled over the user's own pose and animation: the preview's writes and a previous
        # bake are taken off first (preview off restores the user's channels; a bake's are stored).
        if was_preview:
            settings.live_preview = False
        source = self._source_target(obj, original)
        self.muted = self._mute_old_bake_tracks(obj)
        self.rebaking = self._is_our_bake(obj, original, self.muted)
        if self.rebaking and settings.bake_static_values:
            apply_static(obj, json.loads(settings.bake_static_values))
        if (source.action if source else None) != (original.action if original else None):
            action_api.assign(obj, source)

        # The walk's setup, read once: the channels it writes here, the direct path's walk (DirectSampler.start)
        self.setup = rig_config.RigSetup.build(obj)
        # The walk's channels are sampled; the user's keys on every other channel go into the bake as they are.
        walked = walk_channels(obj, self.legs, self.setup)
        self.copies, sampled = users_curves(source, {c.data_path for c in walked})
        self.channels = merge_channels(walked, [c for c in animated_channels(obj, source) if c.data_path in sampled])
        animated_paths = {fc.data_path for fc in action_api.fcurves(source) if not fc.mute}
        self.static_values = capture_static(obj, self.channels, animated_paths)
        self.reader = ChannelReader(obj, self.channels)
        self.samples = np.empty((len(frames), self.reader.width), dtype=np.float64)
        self.feet = np.empty((len(frames), len(self.tips), 3), dtype=np.float64)

    def sample(self, obj, number, depsgraph=None):
        self.reader.read(obj, self.samples[number])
        self.feet[number] = foot_positions(obj, self.tips, depsgraph, self.tip_indices)

    def build(self, frames):
        clock = time.perf_counter()
        obj, channels, reader = self.obj, self.channels, self.reader
        values = {}
        for number, channel in enumerate(channels):
            column = self.samples[:, reader.offsets[number]:reader.offsets[number + 1]]
            values[channel] = make_continuous(channel, column)
        _check_finite_keys(obj, frames, values)
        keys, tolerances = self._choose_keys(channels, values, frames, obj, self.legs)
        self._build(obj, frames, values, keys)
        # RDP already bounds linear interpolation; sparse curves are fitted with their handles
        if tolerances and self.mode == "REDUCE" and self.interpolation != "LINEAR":
            keys = self._fit_channels(frames, values, keys, tolerances)
        self.values, self.keys, self.tolerances = values, keys, tolerances
        self.result.seconds["build"] = time.perf_counter() - clock

    def install(self):
        self._install(self.obj, self.original, self.muted)

    def measure(self, number, depsgraph=None):
        feet = foot_positions(self.obj, self.tips, depsgraph, self.tip_indices)
        self.errors[number] = np.linalg.norm(feet - self.feet[number], axis=1)

    def refine(self, frames, attempt):
        """After a measuring pass: True when done (within the bound, or nothing more to try)."""
        errors = self.errors
        bound = self.tolerance if self.mode in FITTED else EXACT_TOLERANCE
        self.result.max_foot_error = float(errors.max()) if errors.size else 0.0
        self.result.attempts.append(self.result.max_foot_error)
        bad = np.argwhere(errors > bound * 0.999)
        self.result.verified = bool(len(bad) == 0)
        if self.mode not in FITTED or len(bad) == 0 or attempt == 8:
            return True
        if attempt < 7 and self.mode == "SPARSE":
            # the worst frame of each run of a foot's failing frames becomes a key of the channels moving it
            failing = self._refine({c.data_path: np.zeros(0, dtype=np.int64) for c in self.channels},
                                   self.channels, self.legs, bake_sparse.worst_failing(errors, bound * 0.999),
                                   len(frames), spread=0)
            self.keys = {**self.keys, **bake_sparse.refit(frames, self.values, self.tolerances, self.keys, failing,
                                                          self.leg_fits)}
        elif attempt < 7:
            self.keys = self._refine(self.keys, self.channels, self.legs, bad, len(frames))
        else:  # last resort: a key on every frame (measured once more)
            self.keys = {c.data_path: np.arange(len(frames)) for c in self.channels}
        self._rebuild(frames, self.values, self.keys)
        return False

    def finalize(self, frames):
        self.result.frames = len(frames)
        self.result.channels = len(self.channels)
        self.result.action_name = self._created.action.name
        curves = action_api.fcurves(self._created)
        self.result.fcurves = len(curves)
        self.result.keys = sum(len(fc.keyframe_points) for fc in curves)
        self._created = None  # installed: no longer ours to remove
        self._undo.clear()
        self.samples = self.values = None

    def splice(self, frames):
        """Range bake: the keys of the bake just made (installed only to be verified) go into the rig's earlier
        bake at its frames, that bake's keys outside them unchanged; then the rig is put back as it was (playing
        the earlier bake, the settings as they were) and the new action removed."""
        name, created = self.obj_name, self._created
        self._created = None
        try:
            self.rollback()  # the rig, its settings and its earlier bake's fake user as before this job
            target = baked_target(bpy.data.objects[name])
            curves = {(fc.data_path, fc.array_index): fc for fc in action_api.fcurves(target)}
            start, end = float(frames[0]), float(frames[-1])
            added = 0
            copied = {(copy.data_path, copy.index) for copy in self.copies}
            for source in action_api.fcurves(created):
                fcurve = curves.get((source.data_path, source.array_index))
                if fcurve is None:
                    group = source.group.name if source.group is not None else ""
                    fcurve = action_api.new_fcurve(target, source.data_path, source.array_index, group)
                if (source.data_path, source.array_index) not in copied:  # the user's keys go in as they are
                    key_ends(source, start, end)
                added += splice_keys(fcurve, start, end, source)[1]
        finally:
            action_api.remove_action(created)
        bpy.data.objects[name].update_tag()
        self.result.frames = len(frames)
        self.result.channels = len(self.channels)
        self.result.action_name = target.action.name
        self.result.fcurves = len(action_api.fcurves(target))
        self.result.keys = added
        self.samples = self.values = None

    # -- helpers -------------------------------------------------------------------------------------

    def _reassign(self, action, slot_identifier):
        obj = self.obj
        if action is None:
            action_api.assign(obj, None)
        else:
            action_api.assign(obj, action_api.Target(action, action_api.find_slot(action, slot_identifier)))

    def _source_target(self, obj, original):
        settings = obj.procedural_legs
        baked = settings.bake_action
        if original is not None and baked is not None and original.action == baked:
            previous = settings.bake_previous_action
            if previous is None:
                return None
            return action_api.Target(previous, action_api.find_slot(previous, settings.bake_previous_slot))
        if original is None and baked is not None and settings.bake_nla_track:
            previous = settings.bake_previous_action
            if previous is not None:
                return action_api.Target(previous, action_api.find_slot(previous, settings.bake_previous_slot))
        return original

    def _mute_old_bake_tracks(self, obj):
        """Mute NLA tracks holding earlier bakes of this rig during sampling (returns their names)."""
        settings = obj.procedural_legs
        anim = obj.animation_data
        if anim is None or settings.bake_action is None:
            return []
        muted = []
        for track in anim.nla_tracks:
            if not track.mute and any(strip.action == settings.bake_action for strip in track.strips):
                track.mute = True
                muted.append(track.name)
        name = obj.name

        def unmute():
            tracks = bpy.data.objects[name].animation_data.nla_tracks
            for track_name in muted:
                if track_name in tracks:
                    tracks[track_name].mute = False

        self._undo.append(unmute)
        return muted

    def _choose_keys(self, channels, values, frames, obj, legs):
        count = len(frames)
        if self.mode == "EVERY":
            return {c.data_path: np.arange(count) for c in channels}, None
        if self.mode == "STEP":
            chosen = np.unique(np.append(np.arange(0, count, self.step_size), count - 1))
            return {c.data_path: chosen for c in channels}, None
        # REDUCE, SPARSE: a first guess per channel from how far a value error moves a foot, verified later
        scale = float(np.max(np.abs(np.array(obj.matrix_world.to_scale())))) or 1.0
        parent = pose.object_base_world(obj)  # what carries the object's own location (its parent)
        object_scale = float(np.linalg.norm(parent[:3, :3], axis=0).max()) or 1.0
        longest = max(float(rig.read_chain(obj, leg.tip, len(leg.bones)).lengths.sum()) for leg in legs)
        span = max(longest, self._body_span(obj, legs)) * scale
        if self.mode == "SPARSE":
            levers = {}  # a leg bone turns its foot by its chain's length from it to the foot at most
            for leg in legs:
                chain = rig.read_chain(obj, leg.tip, len(leg.bones))
                for i, bone in enumerate(chain.bones):
                    levers[bone] = max(levers.get(bone, 0.0), float(chain.lengths[i:].sum()) * scale)
            tolerances, self.leg_fits = bake_sparse.plan(obj, legs, values, self.feet, self.tolerance, span, scale,
                                                         levers, object_scale)
            return bake_sparse.fit(frames, values, tolerances, legs=self.leg_fits), tolerances
        keys, tolerances = {}, {}
        for channel in channels:
            if channel.prop.startswith("rotation"):
                tolerance = self.guess * self.tolerance / span
            elif channel.prop in {"location", "scale"}:
                tolerance = self.guess * self.tolerance / bake_sparse.location_scale(channel, scale, object_scale)
            else:
                tolerance = 1e-6
            keys[channel.data_path] = reduce_keys(values[channel], tolerance)
            tolerances[channel.data_path] = tolerance
        return keys, tolerances

    def _fit_channels(self, frames, values, keys, tolerances):
        """Evaluate the written curves (whatever their interpolation) and key the worst frame of every run
        of frames off by more than the channel's tolerance, until every channel fits."""
        curves = {(fc.data_path, fc.array_index): fc for fc in action_api.fcurves(self._created)}
        keys = dict(keys)
        for _attempt in range(30):
            changed = False
            for channel, column in values.items():
                path = channel.data_path
                played = np.array([[curves[(path, i)].evaluate(float(f)) for i in range(column.shape[1])]
                                   for f in frames])
                error = np.abs(played - column).max(axis=1)
                bad = error > tolerances[path]
                if not bad.any():
                    continue
                # one new key at the worst frame of each run of bad frames
                edges = np.flatnonzero(np.diff(np.concatenate([[0], bad.astype(np.int8), [0]])))
                extra = [start + int(np.argmax(error[start:end])) for start, end in zip(edges[0::2], edges[1::2],
                                                                                         strict=True)]
                keys[path] = np.unique(np.concatenate([keys[path], extra]))
                for index in range(column.shape[1]):
                    fcurve = curves[(path, index)]
                    fcurve.keyframe_points.clear()
                    write_keys(fcurve, frames, column, keys[path], index, self.interpolation)
                changed = True
            if not changed:
                break
        return keys

    @staticmethod
    def _body_span(obj, legs):
        bones = obj.data.bones
        heads = np.array([tuple(bones[leg.bones[0]].head_local) for leg in legs])
        tails = np.array([tuple(bones[leg.tip].tail_local) for leg in legs])
        return float(np.linalg.norm(tails, axis=1).max()) + float(np.linalg.norm(heads, axis=1).max())

    def _refine(self, keys, channels, legs, bad, count, spread=1):
        """Key the failing frames (and their ``spread`` neighbours each side) on every channel that moves the
        failing feet."""
        leg_bones = [set(leg.bones) for leg in legs]
        all_leg_bones = set().union(*leg_bones)
        new = dict(keys)
        for channel in channels:
            if channel.bone in all_leg_bones:
                relevant = [i for i, bones in enumerate(leg_bones) if channel.bone in bones]
                failing = bad[np.isin(bad[:, 1], relevant), 0]
            else:
                failing = bad[:, 0]
            if len(failing):
                # an interpolation error spreads over the whole gap: key the neighbours too
                extra = np.concatenate([failing + d for d in range(-spread, spread + 1)])
                extra = extra[(extra >= 0) & (extra < count)]
                new[channel.data_path] = np.unique(np.concatenate([keys[channel.data_path], extra]))
        return new

    def _build(self, obj, frames, values, keys):
        name = self.action_name or f"{obj.name}Walk"
        self._created = bake_channels(obj, frames, values, name=name, keys=keys, interpolation=self.interpolation,
                                      copies=self.copies)

    def _rebuild(self, frames, values, keys):
        """Replace the keys of the installed (still ours) action in place."""
        target = self._created
        curves = {(fc.data_path, fc.array_index): fc for fc in action_api.fcurves(target)}
        for channel, column in values.items():
            chosen = keys[channel.data_path]
            for index in range(column.shape[1]):
                fcurve = curves[(channel.data_path, index)]
                fcurve.keyframe_points.clear()
                write_keys(fcurve, frames, column, chosen, index, self.interpolation)
        self.obj.update_tag()

    @staticmethod
    def _is_our_bake(obj, original, muted):
        baked = obj.procedural_legs.bake_action
        return baked is not None and ((original is not None and original.action == baked) or
                                      (original is None and bool(muted)))

    def _install(self, obj, original, muted):
        settings = obj.procedural_legs
        target = self._created
        old_previous = (settings.bake_previous_action, settings.bake_previous_slot, settings.bake_action,
                        settings.bake_nla_track, settings.bake_static_values)
        name = obj.name

        def restore_settings():
            s = bpy.data.objects[name].procedural_legs
            (s.bake_previous_action, s.bake_previous_slot, s.bake_action, s.bake_nla_track,
             s.bake_static_values) = old_previous

        self._undo.append(restore_settings)
        earlier = settings.bake_action
        if earlier is not None and earlier != target.action and not earlier.use_fake_user:
            # The earlier bake loses its last user here (bake_action points at the new one): a fake user keeps
            # it in the file, as the user expects of an action they made (Action editor, Browse Action).
            earlier_name = earlier.name
            earlier.use_fake_user = True
            self._undo.append(lambda: setattr(bpy.data.actions[earlier_name], "use_fake_user", False))
        if not self.rebaking:  # the user's own action (or none): keep it alive through the settings pointer
            settings.bake_previous_action = original.action if original else None
            settings.bake_previous_slot = original.slot_identifier if original else ""
        settings.bake_static_values = json.dumps(self.static_values)
        settings.bake_action = target.action
        _sort_first(target.action, [settings.bake_previous_action, earlier])
        settings.bake_nla_track = ""
        if self.use_nla:
            action_api.assign(obj, None)
            track = action_api.push_to_nla(obj, target, target.action.name, self.frame_start)
            track_name = track.name

            def remove_track():
                tracks = bpy.data.objects[name].animation_data.nla_tracks
                if track_name in tracks:
                    tracks.remove(tracks[track_name])

            self._undo.append(remove_track)
            settings.bake_nla_track = track_name
            self.result.nla_track = track_name
        else:
            action_api.assign(obj, target)
        obj.procedural_legs.live_preview = False


def _sort_first(action, rivals):
    """Rename our new bake (underscores in front) so that it comes before ``rivals`` (the user's kept previous
    action, the rig's earlier bake) by name, case-insensitively: the glTF exporter (one armature, its defaults)
    and the FBX exporter (its defaults) write every action of the file that fits the rig, those too, in that
    order, and their importers play the first, so the walk is the clip a re-import or a game engine plays.
    Left as it is when no prefix of up to 16 underscores gets there (a rival name starting with a digit)."""
    others = [a.name.casefold() for a in rivals if a is not None and a != action]
    if not others or action.name.casefold() < min(others):
        return
    first, base = min(others), action.name
    for count in range(1, 17):
        action.name = "_" * count + base  # Blender adds a suffix when the name is taken
        if action.name.casefold() < first:
            return
    action.name = base


def bake(obj, frame_start=None, frame_end=None, *, scene=None, **options):
    """Bake ``obj``'s walk (default: the scene's frame range); returns a BakeResult, raises BakeError."""
    scene = scene or bpy.context.scene
    start = scene.frame_start if frame_start is None else frame_start
    end = scene.frame_end if frame_end is None else frame_end
    return BakeJob(scene, obj, start, end, **options).run()


def baked_target(obj):
    """The ``action_api.Target`` of ``obj``'s own earlier bake, which a range bake or clear changes: the action
    it plays or the NLA track it holds when that is its bake; raises BakeError otherwise (no bake, or the rig
    plays another action: the user's own is never written into)."""
    settings = obj.procedural_legs
    if settings.bake_action is None:
        raise BakeError(f"'{obj.name}' has no baked action: bake the whole walk first (a range goes into a bake)")
    current = action_api.assigned(obj)
    if current is not None and current.action == settings.bake_action:
        return current
    track = _bake_track(obj)
    if current is None and track is not None:
        strip = next(s for s in track.strips if s.action == settings.bake_action)
        return action_api.Target(settings.bake_action, getattr(strip, "action_slot", None))
    playing = f"plays '{current.action.name}'" if current is not None else "plays no action"
    raise BakeError(f"'{obj.name}' {playing}, not its bake '{settings.bake_action.name}': a range is baked into or "
                    "cleared from the rig's own bake only, never the user's action (Restore or assign the bake)")


def bake_range(obj, frame_start, frame_end, *, scene=None, **options):
    """Bake frames ``frame_start``..``frame_end`` of ``obj``'s walk into its existing bake (``baked_target``),
    keys outside the range unchanged (the walk at the start comes from the scene's start, as in a full bake);
    returns a BakeResult (``keys``: the keys written), raises BakeError and changes nothing when it cannot."""
    return BakeJob(scene or bpy.context.scene, obj, frame_start, frame_end, into_bake=True, **options).run()


def clear_range(obj, frame_start, frame_end):
    """Remove the walk's keys at frames ``frame_start``..``frame_end`` from ``obj``'s own bake (``baked_target``),
    keys outside unchanged bit for bit, the user's own curves the bake carries (``users_curves``) untouched (every
    curve's when the rig's setup cannot be read); returns the number of keys removed; raises BakeError (nothing
    changed)."""
    if obj is None or obj.type != "ARMATURE":
        raise BakeError("Select an armature")
    if obj.library is not None or not obj.is_editable:
        raise BakeError(f"'{obj.name}' is linked from a library and cannot be changed: make it local or override it")
    if frame_end < frame_start:
        raise BakeError(f"Empty frame range {frame_start}-{frame_end}: the end comes before the start")
    target = baked_target(obj)
    try:
        walked = {c.data_path for c in walk_channels(obj)}
    except rig.RigError:
        walked = None
    removed = sum(splice_keys(fc, float(frame_start), float(frame_end))[0] for fc in action_api.fcurves(target)
                  if walked is None or fc.data_path in walked)
    obj.update_tag()
    return removed


def bake_many(objects, frame_start=None, frame_end=None, *, scene=None, **options):
    """Bake several rigs in one pass over the frames; returns their BakeResults. All or nothing: raises
    BakeError (and changes nothing) when any rig cannot be baked."""
    scene = scene or bpy.context.scene
    start = scene.frame_start if frame_start is None else frame_start
    end = scene.frame_end if frame_end is None else frame_end
    job = BakeJob(scene, list(objects), start, end, **options)
    job.run()
    return job.results


def _bake_track(obj):
    """The NLA track the last bake was pushed to, when it is on the object and still holds that bake; else None
    (``bake_nla_track`` is only a name: another track may carry it now)."""
    settings = obj.procedural_legs
    anim = obj.animation_data
    if not settings.bake_nla_track or anim is None or settings.bake_action is None:
        return None
    track = anim.nla_tracks.get(settings.bake_nla_track)
    if track is None or not any(strip.action == settings.bake_action for strip in track.strips):
        return None
    return track


def playing_bake(obj):
    """Whether ``obj`` still plays its last bake (as its action or on its NLA track), so restoring is safe."""
    settings = obj.procedural_legs
    current = action_api.assigned(obj)
    return _bake_track(obj) is not None or (current is not None and current.action == settings.bake_action)


def restore_previous_action(obj):
    """Put back the action the rig had before its last bake; returns its name ('' for none)."""
    settings = obj.procedural_legs
    if settings.bake_action is None:
        raise BakeError(f"'{obj.name}' has no bake to undo")
    if not playing_bake(obj):
        # Already restored, or the user assigned another action since: replacing it would orphan it.
        current = action_api.assigned(obj)
        playing = f"it plays '{current.action.name}'" if current is not None else "it plays no action"
        raise BakeError(f"'{obj.name}' is not playing its bake ({playing}): nothing to restore")
    previous = settings.bake_previous_action
    if settings.bake_static_values:  # the user's un-animated pose, as it was before the bake
        with contextlib.suppress(ValueError):
            apply_static(obj, json.loads(settings.bake_static_values))
    track = _bake_track(obj)
    if track is not None:
        track.mute = True
    if previous is None:
        action_api.assign(obj, None)
    else:
        action_api.assign(obj, action_api.Target(previous, action_api.find_slot(previous, settings.bake_previous_slot)))
    # The baked action stays alive through bake_action (it can be assigned again by hand); forget the
    # previous pointer only once the action is back in use.
    settings.bake_previous_action = None
    settings.bake_previous_slot = ""
    settings.bake_nla_track = ""
    settings.bake_static_values = ""
    return previous.name if previous is not None else ""
