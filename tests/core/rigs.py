"""Test rigs and body paths for the walker tests (no bpy). The Blender side builds similar configs.

Conventions: body space +Y forward, +X right, +Z up; the body origin rides ``BODY_HEIGHT`` above the
ground and the feet rest on the ground under it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from procedural_legs.core import fabrik
from procedural_legs.core import transforms as tf
from procedural_legs.core.walker import LegSpec, WalkerConfig

BODY_HEIGHT = 0.3
LEG_Y = (0.25, 0.0, -0.25)  # front, middle, back


def hexapod_legs(scale: float = 1.0, **leg_options) -> list[LegSpec]:
    """Six 3-bone legs (coxa, femur, tibia), ordered L1, R1, L2, R2, L3, R3 (front to back)."""
    legs = []
    for row, y in enumerate(LEG_Y):
        for side, sx in (("L", -1.0), ("R", 1.0)):
            joints = np.array([
                [0.12 * sx, y, 0.0],  # hip
                [0.20 * sx, y, 0.02],  # coxa end
                [0.34 * sx, y, 0.12],  # knee
                [0.42 * sx, y, -BODY_HEIGHT],  # foot
            ]) * scale
            legs.append(LegSpec(joints=joints, reach=0.12 * scale, step_height=0.06 * scale,
                                step_duration=0.2, name=f"{side}{row + 1}", **leg_options))
    return legs


def hexapod(gait: str = "ADAPTIVE", scale: float = 1.0, leg_options=None, **options) -> WalkerConfig:
    return WalkerConfig.from_legs(hexapod_legs(scale, **(leg_options or {})), gait=gait, **options)


def many_hexapods(count: int, spacing: float = 1.5, gait: str = "ADAPTIVE", **options) -> WalkerConfig:
    """``count`` hexapods side by side merged into one config (one shared body): a benchmark load."""
    legs = []
    neighbours = []
    for c in range(count):
        off = np.array([0.0, 0.0, 0.0])
        off[0] = (c - (count - 1) / 2.0) * spacing
        for leg in hexapod_legs():
            legs.append(LegSpec(joints=np.asarray(leg.joints) + off, reach=leg.reach,
                                step_height=leg.step_height, step_duration=leg.step_duration, name=leg.name))
    single = hexapod().neighbours
    for c in range(count):
        neighbours.append(np.where(single >= 0, single + 6 * c, -1))
    return WalkerConfig.from_legs(legs, gait=gait, neighbours=np.concatenate(neighbours),
                                  max_airborne=3 * count, keep_support=False, **options)


def quadruped(gait="TRIPOD"):
    """Four 2-bone legs (J = 3): a different joint count, so a different FABRIK group."""
    legs = []
    for y in (0.2, -0.2):
        for sx in (-1.0, 1.0):
            joints = np.array([[0.1 * sx, y, 0.0], [0.25 * sx, y, 0.12], [0.35 * sx, y, -BODY_HEIGHT]])
            legs.append(LegSpec(joints=joints, reach=0.1, step_height=0.05, step_duration=0.2))
    return WalkerConfig.from_legs(legs, gait=gait)


def hinged_hexapod():
    """The hexapod with hinged knees (+-0.35 rad about the rest bend) solved in the LEG limit frame."""
    legs = hexapod_legs()
    limits = fabrik.JointLimits.empty(len(legs), 4)
    for i, leg in enumerate(legs):
        j = np.asarray(leg.joints, dtype=float)
        axis = np.array([0.0, 1.0 if j[-1, 0] > 0 else -1.0, 0.0])
        seg = np.diff(j, axis=0)
        rest = np.arctan2(np.cross(seg[1], seg[2]) @ axis, seg[1] @ seg[2])
        limits.kind[i, 2] = fabrik.LIMIT_HINGE
        limits.axis[i, 2] = axis
        limits.min_angle[i, 2] = rest - 0.35
        limits.max_angle[i, 2] = rest + 0.35
    return WalkerConfig.from_legs(legs, limits=limits, limit_frame="LEG")


def mixed_rigs() -> list[WalkerConfig]:
    """Twelve different rigs (gaits, joint counts, a pole, hinges, a merged rig, repeats) for batch tests."""
    mixed = hexapod_legs()
    mixed[1] = dataclasses.replace(mixed[1], pole=(1.0, 0.25, 0.5))
    return [
        hexapod(), hexapod("TRIPOD"), hexapod("WAVE"), hexapod("RIPPLE", smoothing=0.05),
        preview_hexapod(), quadruped(), quadruped("ADAPTIVE"), hinged_hexapod(),
        WalkerConfig.from_legs(mixed), many_hexapods(3), hexapod(), hexapod(),
    ]


def mixed_paths(frames: int, grounds, dt: float) -> list[np.ndarray]:
    """One path per rig of ``mixed_rigs``: straight, circling, stop-and-go and turning in place, over ``grounds``."""
    out = []
    for r, g in enumerate(grounds):
        start = (3.0 * r, 0.1 * r)
        if r % 4 == 3:
            mats = turn_path(frames, 0.7, dt)
            mats[:, 0, 3] += start[0]
        elif r % 4 == 2:
            mats = stop_and_go([(frames // 2, 0.35), (frames - frames // 2, 0.0)], dt)
            mats[:, 0, 3] += start[0]
        else:
            mats = circle_path(frames, 0.3 + 0.02 * r, 1.5 + 0.1 * r, dt) if r % 2 else \
                straight_path(frames, 0.3 + 0.03 * r, dt, start=start)
        out.append(terrain_following(mats, g.height_at))
    return out


def body(x=0.0, y=0.0, yaw=0.0, z=BODY_HEIGHT) -> np.ndarray:
    return tf.compose(tf.yaw_matrix(yaw), [x, y, z])


def straight_path(frames: int, speed: float, dt: float, heading=0.0, z=BODY_HEIGHT, start=(0.0, 0.0)):
    """Body matrices moving forward (+Y rotated by ``heading``) at ``speed`` m/s."""
    t = np.arange(frames) * dt
    fwd = np.array([-np.sin(heading), np.cos(heading)])
    xy = np.asarray(start) + np.outer(t * speed, fwd)
    return np.array([body(p[0], p[1], heading, z) for p in xy])


def turn_path(frames: int, rate: float, dt: float, z=BODY_HEIGHT):
    """Turning in place at ``rate`` rad/s."""
    return np.array([body(0.0, 0.0, rate * i * dt, z) for i in range(frames)])


def stop_and_go(segments, dt: float, z=BODY_HEIGHT):
    """Piecewise path: ``segments`` = [(frames, speed m/s), ...] along +Y."""
    mats = []
    y = 0.0
    for frames, speed in segments:
        for _ in range(frames):
            mats.append(body(0.0, y, 0.0, z))
            y += speed * dt
    return np.array(mats)


def terrain_following(mats: np.ndarray, height_at, z=BODY_HEIGHT) -> np.ndarray:
    """Same path with the body's z riding ``z`` above the ground under its origin."""
    out = np.array(mats, copy=True)
    out[:, 2, 3] = height_at(out[:, :2, 3]) + z
    return out


def circle_path(frames: int, speed: float, radius: float, dt: float, z=BODY_HEIGHT):
    """Walking forward around a circle (counter-clockwise), heading along the path."""
    mats = []
    for i in range(frames):
        a = speed * i * dt / radius
        x, y = radius * np.cos(a) - radius, radius * np.sin(a)
        mats.append(body(x, y, a, z))
    return np.array(mats)


# -- the rig the Blender live preview builds ---------------------------------------------------------------

PREVIEW_FPS = 24


def preview_hexapod_legs(float32: bool = False) -> list[LegSpec]:
    """The legs ``rig_config.RigSetup.build`` makes for ``creatures.build_creature("HEXAPOD")`` with
    ``ops.add_leg`` defaults, in the core's body space (origin at the centre of the hips, Blender's +X =
    the creature's left): 3-bone legs of 0.73 m, reach 0.35 x leg length, step height 0.25 x leg length,
    step duration 0.25 s, upward bias 0.05 m. ``float32`` rounds the numbers as Blender's properties do."""
    body_length, body_width, body_height, span, splay = 0.8, 0.3, 0.3, 0.45, 0.5236
    segments = [(0.2 * span, 0.0), (0.45 * span, 0.2 * span), (0.35 * span, None)]
    chains = []
    for pair in range(3):
        y = body_length / 2 - body_length * (pair + 0.5) / 3
        angle = splay * (1.0 - 2.0 * (pair + 0.5) / 3)
        for sx in (1.0, -1.0):
            out = np.array([sx * np.cos(angle), np.sin(angle), 0.0])
            head = np.array([sx * body_width / 2, y, body_height])
            joints = [head]
            for out_len, up in segments:
                tail = head + out * out_len + np.array([0.0, 0.0, up if up is not None else 0.0])
                if up is None:
                    tail[2] = 0.0
                joints.append(tail)
                head = tail
            chains.append(np.array(joints))
    centre = np.mean([c[0] for c in chains], axis=0)
    legs = []
    for i, c in enumerate(chains):
        c = c - centre
        if float32:
            c = c.astype(np.float32).astype(float)
        total = float(np.linalg.norm(np.diff(c, axis=0), axis=1).sum())
        values = [0.35 * total, 0.25 * total, 0.25, 0.05]
        if float32:
            values = [float(np.float32(v)) for v in values]
        reach, height, duration, bias = values
        legs.append(LegSpec(joints=c, rest=c[-1], reach=reach, step_height=height, step_duration=duration,
                            up_bias=bias, name=f"leg{i // 2 + 1}_3.{'LR'[i % 2]}"))
    return legs


def preview_hexapod(float32: bool = False, **options) -> WalkerConfig:
    """``preview_hexapod_legs`` with the settings' defaults as ``rig_config`` passes them."""
    settings = dict(gait="ADAPTIVE", duty_factor=0.6, max_airborne=3, height_weight=1.0, tilt_weight=1.0,
                    smoothing=0.15, slope_limit=np.radians(50.0), max_ray_distance=5.0, ray_height=5.0,
                    ik_tolerance=1e-5)
    settings.update(options)
    return WalkerConfig.from_legs(preview_hexapod_legs(float32), **settings)


def preview_walk(frames: int, speed: float, dt: float = 1.0 / PREVIEW_FPS, z: float = BODY_HEIGHT) -> np.ndarray:
    """The preview walk: the body moves along +Y at ``speed`` at a constant height (it does not follow the
    ground; the core's body offset does)."""
    return np.array([body(0.0, speed * i * dt, 0.0, z) for i in range(frames)])


def spider_legs() -> list[LegSpec]:
    """Eight 4-bone legs like the Blender spider's (creatures.insect_bones, 4 pairs, span 0.6 m, splayed 30 degrees
    fore and aft), hips ``BODY_HEIGHT`` above the feet, ordered L1, R1, ... L4, R4 (front to back)."""
    legs = []
    shape = [(0.09, 0.0), (0.24, 0.15), (0.18, -0.12), (0.09, None)]
    for pair in range(4):
        y = 0.3 - 0.6 * (pair + 0.5) / 4
        angle = 0.5236 * (1.0 - 2.0 * (pair + 0.5) / 4)
        for side, sx in (("L", -1.0), ("R", 1.0)):
            out = np.array([sx * np.cos(angle), np.sin(angle), 0.0])
            p = np.array([sx * 0.15, y, 0.0])
            joints = [p]
            for across, up in shape:
                p = p + out * across
                p = np.array([p[0], p[1], -BODY_HEIGHT if up is None else p[2] + up])
                joints.append(p)
            legs.append(LegSpec(joints=np.array(joints), reach=0.1, step_height=0.06, step_duration=0.25,
                                name=f"{side}{pair + 1}"))
    return legs


def spider(**options) -> WalkerConfig:
    return WalkerConfig.from_legs(spider_legs(), **options)
