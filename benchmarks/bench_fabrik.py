"""FABRIK cost per solve: vectorised ``fabrik.solve`` vs the per-chain Python loop
``fabrik.solve_reference`` (same algorithm), measured in the same run on the same frames.

Scene: 3-bone legs (4 joints) around bodies walking at 1 m/s at 60 fps; every foot target swings
back and forth with its own phase, so roots and targets move a little every frame and each frame
starts from the previous frame's solution, as the walker does.

    python benchmarks/bench_fabrik.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from procedural_legs.core import fabrik  # noqa: E402

LEG_COUNTS = (6, 60, 600, 6000)
FRAMES = {6: 200, 60: 200, 600: 60, 6000: 12}
TIMED_RUNS = 3  # best of: the VM is shared, take the least disturbed run
BIAS = 0.02
DT = 1.0 / 60.0
SPEED = 1.0


def make_scene(legs: int, seed: int = 0):
    """Hips on a ring around bodies (6 legs per body), feet on the ground outside the hips."""
    rng = np.random.default_rng(seed)
    angle = np.arange(legs) * (2 * np.pi / 6) + rng.uniform(-0.1, 0.1, legs)
    outward = np.stack([np.cos(angle), np.sin(angle), np.zeros(legs)], axis=1)
    body = np.repeat(rng.uniform(-20, 20, (legs // 6 + 1, 3)) * [1, 1, 0], 6, axis=0)[:legs]
    hips = body + outward * 0.3 + [0.0, 0.0, 0.6]
    lengths = np.array([0.25, 0.45, 0.55]) * rng.uniform(0.9, 1.1, (legs, 1))
    feet = body + outward * 0.8
    # Rest pose: up and out to the knee, down to the ankle, down to the foot.
    knee = hips + outward * 0.2 + [0.0, 0.0, 0.15]
    ankle = knee + outward * 0.25 + [0.0, 0.0, -0.35]
    pose = np.stack([hips, knee, ankle, feet], axis=1)
    phase = rng.uniform(0, 2 * np.pi, legs)
    return pose, lengths, hips, feet, phase


def make_limits(pose, hips, feet):
    """Knee (joint 1) hinge about the axis across the leg's vertical plane, from the rest bend
    minus 0.1 rad to 2.6 rad; ankle (joint 2) cone of 1.5 rad."""
    legs = len(pose)
    outward = (feet - hips) * [1.0, 1.0, 0.0]
    outward /= np.linalg.norm(outward, axis=1, keepdims=True)
    axis = np.cross(outward, [0.0, 0.0, 1.0])
    limits = fabrik.JointLimits.empty(legs, 4)
    seg = np.diff(pose, axis=1)
    unit = seg / np.linalg.norm(seg, axis=2, keepdims=True)
    normal = axis - unit[:, 0] * np.einsum("ij,ij->i", axis, unit[:, 0])[:, None]
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    bend = np.arctan2(
        np.einsum("ij,ij->i", np.cross(unit[:, 0], unit[:, 1]), normal), np.einsum("ij,ij->i", unit[:, 0], unit[:, 1])
    )
    limits.kind[:, 1] = fabrik.LIMIT_HINGE
    limits.axis[:, 1] = axis
    limits.min_angle[:, 1] = np.minimum(0.0, bend) - 0.1
    limits.max_angle[:, 1] = 2.6
    limits.kind[:, 2] = fabrik.LIMIT_CONE
    limits.cone_angle[:, 2] = 1.5
    return limits


def frame_inputs(hips, feet, phase, frame: int):
    """Roots and targets at a frame: body translation plus a per-leg foot swing."""
    shift = np.array([SPEED * DT * frame, 0.0, 0.0])
    t = frame * DT * 2 * np.pi * 1.5 + phase
    swing = np.stack([0.12 * np.sin(t), np.zeros_like(t), 0.05 * np.maximum(np.sin(t + np.pi / 2), 0)], axis=1)
    return hips + shift, feet + shift + swing


def run(solvers: dict, legs: int, frames: int, with_limits: bool = False) -> dict:
    """{name: (seconds per solve, mean iterations)} for each solver in ``solvers`` (name -> fn).

    The solvers take turns frame by frame, each keeping its own pose, so a busy machine slows
    them alike; each one's time is the best of TIMED_RUNS passes over the frames."""
    pose0, lengths, hips, feet, phase = make_scene(legs)
    extra = {"bias": BIAS}
    if with_limits:
        extra["limits"] = make_limits(pose0, hips, feet)
    inputs = [frame_inputs(hips, feet, phase, f) for f in range(frames + 1)]
    best = dict.fromkeys(solvers, np.inf)
    iterations = {}
    for _ in range(TIMED_RUNS):
        poses = {name: fn(pose0, lengths, *inputs[0], **extra).positions for name, fn in solvers.items()}  # settle
        spent = dict.fromkeys(solvers, 0.0)
        iterations = {name: [] for name in solvers}
        for roots, targets in inputs[1:]:
            for name, fn in solvers.items():
                start = time.perf_counter()
                result = fn(poses[name], lengths, roots, targets, **extra)
                spent[name] += time.perf_counter() - start
                poses[name] = result.positions
                iterations[name].append(result.iterations.mean())
        for name in solvers:
            best[name] = min(best[name], spent[name] / frames)
    return {name: (best[name], float(np.mean(iterations[name]))) for name in solvers}


def _batch_only(*args, **kwargs):
    """fabrik.solve with the small-batch per-chain path switched off: the numpy batch alone."""
    saved = fabrik.PER_CHAIN_MAX_CHAINS
    fabrik.PER_CHAIN_MAX_CHAINS = 0
    try:
        return fabrik.solve(*args, **kwargs)
    finally:
        fabrik.PER_CHAIN_MAX_CHAINS = saved


def main(leg_counts=LEG_COUNTS) -> list[dict]:
    """One row per leg count. ``vectorised_ms`` is fabrik.solve as shipped (it hands batches of
    up to PER_CHAIN_MAX_CHAINS chains to its optimised per-chain path, bit-identical to
    fabrik.solve_reference but not sharing its code), ``batch_ms`` the numpy batch path
    forced, ``loop_ms`` the per-chain Python loop (fabrik.solve_reference), ``limits_ms``
    fabrik.solve with a knee hinge and an ankle cone on every leg."""
    rows = []
    for legs in leg_counts:
        frames = FRAMES.get(legs, 20)
        solvers = {"vectorised": fabrik.solve, "loop": fabrik.solve_reference}
        if legs <= fabrik.PER_CHAIN_MAX_CHAINS:
            solvers["batch"] = _batch_only  # else fabrik.solve is the batch path already
        measured = run(solvers, legs, frames)
        vec, vec_iters = measured["vectorised"]
        loop, loop_iters = measured["loop"]
        batch = measured.get("batch", measured["vectorised"])[0]
        limited, limited_iters = run({"limits": fabrik.solve}, legs, max(3, frames // 4), with_limits=True)["limits"]
        rows.append(
            {
                "legs": legs,
                "vectorised_ms": vec * 1e3,
                "batch_ms": batch * 1e3,
                "loop_ms": loop * 1e3,
                "speedup": loop / vec,
                "batch_speedup": loop / batch,
                "mean_iterations": vec_iters,
                "loop_mean_iterations": loop_iters,
                "limits_ms": limited * 1e3,
                "limits_mean_iterations": limited_iters,
            }
        )
    return rows


def table(rows: list[dict]) -> str:
    lines = [
        "| legs | vectorised ms/solve | per-chain loop ms/solve | speed-up | mean iterations "
        "| numpy batch path ms/solve | batch speed-up | with limits ms/solve (mean iterations) |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['legs']} | {r['vectorised_ms']:.3f} | {r['loop_ms']:.3f} | {r['speedup']:.2f}x "
            f"| {r['mean_iterations']:.2f} | {r['batch_ms']:.3f} | {r['batch_speedup']:.2f}x "
            f"| {r['limits_ms']:.3f} ({r['limits_mean_iterations']:.2f}) |"
        )
    lines.append(
        f"\nvectorised = fabrik.solve as shipped (batches of <= {fabrik.PER_CHAIN_MAX_CHAINS} chains go "
        "through its per-chain path); numpy batch path = the same call with that path off; "
        "with limits = fabrik.solve with a knee hinge + ankle cone on every leg."
    )
    return "\n".join(lines)


if __name__ == "__main__":
    print(table(main()))
