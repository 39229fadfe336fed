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

The walk is the bake's source too: ``simulate_range`` gives per-frame solved joints and body matrices,
and ``frame_channels`` the bone channel values the preview would write.
"""

import math
import zlib
from dataclasses import dataclass

import numpy as np
from mathutils import Matrix

from ..core import fabrik, transforms, walker
from . import ground as ground_mod
from . import pose, rig
from .rig import RigError

LIMIT_KINDS = {"NONE": fabrik.LIMIT_NONE, "HINGE": fabrik.LIMIT_HINGE, "CONE": fabrik.LIMIT_CONE}
DEFAULT_MAX_BYTES = 64 * 1024 * 1024  # per rig
# Planted feet are re-solved every frame from the rest pose: they sit within this of their foothold.
IK_TOLERANCE = 1e-5


def leg_problem(obj, index):
    """The rig editor's message for leg ``index`` (``problems.leg_problems``), or None."""
    try:
        from . import problems
    except ImportError:
        return None
    found = problems.leg_problems(obj, index)
    if not found:
        return None
    first = found[0]
    return getattr(first, "message", str(first))


@dataclass(frozen=True, eq=False)
class RigSetup:
    config: walker.WalkerConfig
    chains: tuple  # bone names per used leg, root first
    leg_indices: tuple  # index in settings.legs of each used leg
    body_bone: str | None
    body_frame: np.ndarray  # owner world @ body_frame = core body matrix
    scale: float
    key: tuple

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
        scale = float(abs(np.linalg.det(world[:3, :3])) ** (1.0 / 3.0)) or 1.0
        body_frame = pose.inverse(rest_body) @ transforms.translation(head) @ np.diag([1 / scale] * 3 + [1.0])
        to_body_rotation = np.eye(3)  # body space axes are the armature's rest axes

        def body_point(p):
            return scale * (np.asarray(p, dtype=np.float64) - head)

        limits_rows = []
        for index, leg in enumerate(settings.legs):
            if not leg.enabled:
                continue
            message = leg_problem(obj, index)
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
        neighbours = None
        if not settings.respect_neighbours:
            neighbours = np.full((len(specs), 1), -1, dtype=np.int64)
        config = walker.WalkerConfig.from_legs(
            specs, gait=settings.gait, duty_factor=settings.duty_factor, max_airborne=settings.max_airborne,
            neighbours=neighbours, limits=limits,
            height_weight=settings.body_height_weight, tilt_weight=settings.body_tilt_weight,
            smoothing=settings.body_smoothing, slope_limit=settings.slope_limit,
            max_ray_distance=settings.max_ray_distance, ray_height=settings.max_ray_distance,
            ik_tolerance=IK_TOLERANCE,
        )
        return cls(config, tuple(chains), tuple(indices), body_bone, body_frame, scale, setup_key(obj))


def settings_key(obj):
    """Every setting the walk setup reads (compared when a walk is rebuilt; the property callbacks drop
    the cache on any edit, so this is not checked per frame)."""
    settings = obj.procedural_legs
    values = []
    for group in [settings, *settings.legs]:
        for prop in group.bl_rna.properties:
            identifier = prop.identifier
            if identifier in ("rna_type", "legs", "active_leg_index", "live_preview") or identifier.startswith(
                    ("show_", "bake_")):
                continue
            value = getattr(group, identifier)
            if prop.type == "POINTER":
                value = value.name if value is not None else None
            elif getattr(prop, "is_array", False):
                value = tuple(value)
            values.append(value)
    return tuple(values)


def setup_key(obj):
    """Cheap per-frame check of what the setup reads besides the settings: the rest pose (bones' heads,
    tails and rest matrices), the object's scale, the number of legs."""
    bones = obj.data.bones
    count = len(bones)
    rest = np.empty(count * 22, dtype=np.float32)
    bones.foreach_get("head_local", rest[: count * 3])
    bones.foreach_get("tail_local", rest[count * 3: count * 6])
    bones.foreach_get("matrix_local", rest[count * 6:])
    scale = tuple(round(v, 9) for v in obj.matrix_world.to_scale())
    return (count, zlib.crc32(rest.tobytes()), scale, len(obj.procedural_legs.legs))


def _fcurve_digest(fcurves):
    parts = []
    for fcurve in sorted(fcurves, key=lambda f: (f.data_path, f.array_index)):
        count = len(fcurve.keyframe_points)
        values = np.empty(count * 6, dtype=np.float32)
        if count:
            fcurve.keyframe_points.foreach_get("co", values[: count * 2])
            fcurve.keyframe_points.foreach_get("handle_left", values[count * 2: count * 4])
            fcurve.keyframe_points.foreach_get("handle_right", values[count * 4:])
        interp = [k.interpolation for k in fcurve.keyframe_points] if count < 64 else []
        parts.append((fcurve.data_path, fcurve.array_index, fcurve.mute, zlib.crc32(values.tobytes()),
                      tuple(interp), fcurve.extrapolation, len(fcurve.modifiers)))
    return tuple(parts)


def _round(matrix):
    return tuple(round(float(v), 7) for v in np.asarray(matrix).ravel())


class Walk:
    """One rig's walk from the start frame, with its per-frame state cache. Holds no bpy references."""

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
        self.notice = sampling_notice(obj, self.setup.body_bone)

    # Inputs ------------------------------------------------------------------------------------------

    def inputs_key(self, obj, scene, depsgraph, snapshot, animated):
        """What the cached states depend on beyond the setup: frame range and rate, body animation,
        parents of the body as evaluated now."""
        evaluated = obj.evaluated_get(depsgraph)
        relevant = []
        prefixes = [f'pose.bones["{n}"].' for n in self._body_chain(obj)]
        for path, curves in animated.items():
            if not path.startswith("pose.") or any(path.startswith(p) for p in prefixes):
                relevant.extend(curves.values())
        base = pose.object_base_world(evaluated)
        parent = None
        if self.setup.body_bone:
            bone = obj.data.bones[self.setup.body_bone]
            if bone.parent is not None:
                parent = _round(pose.posed_matrix(obj, evaluated, bone.parent.name, {}, {}))
        statics = []
        for bone_name in [None, self.setup.body_bone] if self.setup.body_bone else [None]:
            if snapshot is not None and snapshot.covers(bone_name):
                entry = snapshot.values[bone_name]
                statics.append(tuple(entry[p] for p in ("rotation_mode", *pose.CHANNELS)))
            else:
                owner = obj if bone_name is None else obj.pose.bones[bone_name]
                statics.append((owner.rotation_mode, *(tuple(getattr(owner, p)) for p in pose.CHANNELS)))
        return (scene.frame_start, scene.render.fps, scene.render.fps_base, _fcurve_digest(relevant),
                _round(base), parent, tuple(statics))

    def _body_chain(self, obj):
        if not self.setup.body_bone:
            return []
        bone = obj.data.bones[self.setup.body_bone]
        return [bone.name] + [p.name for p in bone.parent_recursive]

    def body_matrix(self, obj, evaluated, snapshot, frame, animated, scene):
        """The animated body (core body frame, world, rigid) at an integer ``frame``, preview walk included."""
        cached = self.bodies.get(frame)
        if cached is not None:
            return cached
        owner, *_ = pose.user_body_world(obj, evaluated, snapshot, self.setup.body_bone, frame, animated)
        m = owner @ self.setup.body_frame
        m[:3, :3] /= np.linalg.norm(m[:3, :3], axis=0, keepdims=True)  # rigid (drops residual shear/scale)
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

    def state_at(self, obj, scene, depsgraph, snapshot, frame, ground):
        """The walker state at integer ``frame`` (frames before the start frame hold the start state)."""
        start = scene.frame_start
        frame = max(int(frame), start)
        state = self.states.get(frame)
        if state is not None:
            return state
        animated = pose.animated_channels(obj)
        evaluated = obj.evaluated_get(depsgraph)
        earlier = [f for f in self.states if f < frame]
        dt = 1.0 / fps(scene)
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
        while f < frame:
            f += 1
            m = self.body_matrix(obj, evaluated, snapshot, f, animated, scene)
            v, w = transforms.body_velocity(previous, m, dt)
            ground.body_origin = m[:3, 3]
            state = walker.step(self.setup.config, state, walker.BodyInput(m, v, w), dt, ground)
            self.simulated_steps += 1
            self._store(f, state, start)
            previous = m
        return state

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
        if not self.states:
            return 0
        one = next(iter(self.states.values())).nbytes
        return one * len(self.states) + 128 * len(self.bodies)

    @property
    def bytes_per_frame(self):
        return next(iter(self.states.values())).nbytes if self.states else 0


def sampling_notice(obj, body_bone):
    """A note for the panel when the body moves by something the preview does not sample (it reads the
    body's keyframes only), else None."""
    owners = [("object", obj)]
    if body_bone:
        owners.append((f"bone '{body_bone}'", obj.pose.bones[body_bone]))
    found = []
    for label, owner in owners:
        if any(not c.mute and c.influence > 0.0 for c in owner.constraints):
            found.append(f"constraints on the {label}")
    anim = obj.animation_data
    if anim is not None:
        for driver in anim.drivers:
            path = driver.data_path
            if (body_bone and path.startswith(f'pose.bones["{body_bone}"].')) or path in (
                    "location", "rotation_euler", "rotation_quaternion", "rotation_axis_angle", "scale"):
                found.append("drivers on the body")
                break
    if not found:
        return None
    return f"The walk follows the body's keyframes only: {', '.join(found)} are not seen by the preview"


def fps(scene):
    return scene.render.fps / scene.render.fps_base


def preview_walk_matrix(velocity, turn_rate, t, scale=1.0):
    """Body-space displacement after ``t`` seconds of walking at ``velocity`` (body space, m/s) while
    turning at ``turn_rate`` (rad/s) about the body's up axis."""
    t = max(float(t), 0.0)
    vx, vy, vz = (float(c) for c in velocity)
    w = float(turn_rate)
    a = w * t
    if abs(w) < 1e-12:
        p = np.array([vx * t, vy * t, vz * t])
    else:
        s, c = math.sin(a), math.cos(a)
        p = np.array([(vx * s + vy * (c - 1.0)) / w, (vx * (1.0 - c) + vy * s) / w, vz * t])
    return transforms.compose(transforms.axis_angle([0.0, 0.0, 1.0], a), p)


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
    frame as the preview does (a fresh walk unless ``walk`` is given)."""
    walk = walk or Walk(obj)
    snapshot = snapshot or pose.Snapshot()
    _, ground = ground_for(obj, depsgraph)
    return [(f, walk.state_at(obj, scene, depsgraph, snapshot, f, ground)) for f in range(frame_start, frame_end + 1)]


def state_joints_and_body(walk, obj, scene, depsgraph, snapshot, frame, ground):
    """Joints (L,J,3) and body (4,4) at a possibly fractional ``frame`` (sub-frames interpolate)."""
    lower = math.floor(frame)
    alpha = frame - lower
    a = walk.state_at(obj, scene, depsgraph, snapshot, lower, ground)
    if alpha <= 1e-9 or lower < scene.frame_start:
        return a.joints, a.body_matrix, a
    b = walk.state_at(obj, scene, depsgraph, snapshot, lower + 1, ground)
    joints, body = interpolate(a, b, alpha)
    return joints, body, a


__all__ = ["RigSetup", "Walk", "simulate_range", "preview_walk_matrix", "interpolate", "RigError"]
