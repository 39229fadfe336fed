"""Live preview as a user meets it: a whole playback of a keyed walk from an empty cache, against Blender's
own IK constraints posing the same number of six-legged armatures, in the same process.

Scenes: 1 and 100 hexapods (6 legs, 3 bones each), each keyed to walk ``WALK_METRES`` forward over
``FRAMES`` frames (its body bone's location keyed every ``KEY_EVERY`` frames, linear keys, as a walk keyed by
hand; ``--key-every 1`` keys every frame as the sample scenes do: the preview checks the body's keys on every
frame, at some 0.1 us a key), on a flat plane and on rough ground (``terrain.noise``). From frame 2 on every
leg is stepping. The live preview is switched on,
its cache emptied, and the scene played frame after frame with ``scene.frame_set`` from the start frame to
the last: each frame is timed whole (Blender's evaluation, the preview's handler, its write-back).

Peer: the same hexapods with the same keyed body, without the add-on, each tip bone with an IK constraint
(chain of 3) toward its own keyframed empty (a hand-made walk cycle moving with the body), played the same
way. IK does not look at the ground: it is measured once per run, on the flat scene.

Printed per scene: per-frame mean and median (ms), their ratios to IK's mean and median, and the first
frame's latency (the first ``frame_set`` from the empty cache: building the walk included) and the slowest
frame after it (the longest stall of the playback: a block simulated ahead). Every number
is the median over ``RUNS`` runs. Only ratios mean anything on a loaded machine (same run, same process).

    python benchmarks/bench_preview.py [--rigs 1 100] [--runs 3] [--ground flat rough] [--key-every 10]
        (needs bpy: scripts/env.sh blender-5.0)
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

import procedural_legs  # noqa: E402
from procedural_legs.blender import creatures, ops, preview, scene_motion, scenery  # noqa: E402
from procedural_legs.core import terrain  # noqa: E402

RIG_COUNTS = (1, 100)
GROUNDS = ("flat", "rough")
RUNS = 3
FRAMES = 250
WALK_METRES = 6.0
KEY_EVERY = 10
SPACING = 3.0
BODY_BONE = "body"
ROUGH = terrain.noise(0.06, 1.5, seed=2)  # the walker benchmark's rough ground


def _grid(count):
    side = int(np.ceil(np.sqrt(count)))
    return [((i % side) * SPACING, (i // side) * SPACING) for i in range(count)]


def _fresh(count, ground):
    """An empty scene of ``FRAMES`` frames with the ground under the whole walk of ``count`` hexapods."""
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, FRAMES
    side = int(np.ceil(np.sqrt(count))) * SPACING
    size = (side + 4.0, side + WALK_METRES + 4.0)
    center = ((side - SPACING) / 2, (side - SPACING + WALK_METRES) / 2)
    if ground == "flat":
        sx, sy = size[0] / 2, size[1] / 2
        cx, cy = center
        scenery.mesh_from_arrays("Ground", np.array([(cx - sx, cy - sy, 0), (cx + sx, cy - sy, 0),
                                                     (cx + sx, cy + sy, 0), (cx - sx, cy + sy, 0)]), [(0, 1, 2, 3)])
    else:
        scenery.terrain("Ground", ROUGH.height_at, size=size, resolution=0.1, center=center)
    return scene


def _hexapods(count, prefix):
    """``count`` hexapods at the origin whose body bones walk ``WALK_METRES`` along +y from their grid cell
    (linear location keys every ``KEY_EVERY`` frames and on the last)."""
    rigs = []
    frames = np.unique(np.append(np.arange(1, FRAMES + 1, KEY_EVERY), FRAMES))
    t = (frames - 1) / (FRAMES - 1)
    path = f'pose.bones["{BODY_BONE}"].location'
    for i, (x, y) in enumerate(_grid(count)):
        obj, legs = creatures.build_creature("HEXAPOD", f"{prefix}{i:03d}")
        rest = np.array(obj.data.bones[BODY_BONE].matrix_local, dtype=np.float64)[:3, :3]
        world = np.column_stack([np.full(len(t), x), y + WALK_METRES * t, np.zeros(len(t))])
        local = world @ rest  # the bone's location channel: the world offset in its rest axes
        scene_motion.key_channels(obj, frames, {(path, k): local[:, k] for k in range(3)}, group=BODY_BONE)
        rigs.append((obj, legs, (x, y)))
    return rigs


def build_preview(count, ground):
    scene = _fresh(count, ground)
    rigs = []
    for obj, legs, _cell in _hexapods(count, "Hex"):
        for leg in legs:
            ops.add_leg(obj, leg.bones[-1], len(leg.bones))
        obj.procedural_legs.body_bone = BODY_BONE
        rigs.append(obj)
    return scene, rigs


def build_ik(count):
    """The same keyed hexapods, each foot an IK constraint toward a keyframed empty stepping with the body."""
    scene = _fresh(count, "flat")
    for i, (obj, legs, (x, y)) in enumerate(_hexapods(count, "IK")):
        for k, leg in enumerate(legs):
            tip = obj.pose.bones[leg.bones[-1]]
            target = bpy.data.objects.new(f"T{i:03d}_{k}", None)
            scene.collection.objects.link(target)
            rest = np.array(obj.data.bones[tip.name].tail_local) + (x, y, 0.0)
            for f in range(1, FRAMES + 1, 6):
                phase = (f / 12.0 + k / 6.0) * np.pi
                forward = WALK_METRES * (f - 1) / (FRAMES - 1)
                target.location = (rest[0], rest[1] + forward + 0.12 * np.sin(phase),
                                   max(0.0, 0.08 * np.cos(phase)))
                target.keyframe_insert("location", frame=f)
            constraint = tip.constraints.new("IK")
            constraint.target = target
            constraint.chain_count = len(leg.bones)
    return scene


def _play(scene):
    """Seconds of each whole ``frame_set`` from the start frame to the end frame, in order."""
    times = []
    for f in range(scene.frame_start, scene.frame_end + 1):
        start = time.perf_counter()
        scene.frame_set(f)
        times.append(time.perf_counter() - start)
    return times


def _summary(times):
    return {"mean": statistics.fmean(times) * 1e3, "median": statistics.median(times) * 1e3,
            "first": times[0] * 1e3, "slowest": max(times[1:], default=0.0) * 1e3}


def play_preview(count, ground):
    scene, rigs = build_preview(count, ground)
    for obj in rigs:  # switched on at the start frame: walks that frame only
        obj.procedural_legs.live_preview = True
    preview.invalidate()  # the empty cache a playback starts from
    times = _play(scene)
    statuses = [preview.status(obj) for obj in rigs if preview.status(obj)]
    if statuses:
        raise RuntimeError(statuses[0])
    steps = sum(preview.walk_of(obj).simulated_steps for obj in rigs)
    if steps != count * (FRAMES - 1):
        raise RuntimeError(f"expected {count * (FRAMES - 1)} simulated steps, got {steps}")
    for obj in rigs:
        obj.procedural_legs.live_preview = False
    return _summary(times)


def play_ik(count):
    scene = build_ik(count)
    return _summary(_play(scene))


def measure(count, grounds, runs):
    """{name: {mean, median, first}} (each the median over ``runs``) for "ik" and every ground."""
    samples = {}
    for _ in range(runs):
        for name, result in [("ik", play_ik(count))] + [(g, play_preview(count, g)) for g in grounds]:
            samples.setdefault(name, []).append(result)
    return {name: {k: statistics.median(r[k] for r in results) for k in results[0]}
            for name, results in samples.items()}


def main(rig_counts=RIG_COUNTS, grounds=GROUNDS, runs=RUNS):
    """Run the benchmark; returns one row (dict) per rig count and ground and prints a markdown table."""
    procedural_legs.register()
    rows = []
    try:
        for count in rig_counts:
            m = measure(count, grounds, runs)
            ik = m["ik"]
            for ground in grounds:
                ours = m[ground]
                rows.append({
                    "rigs": count, "legs": 6 * count, "ground": ground, "runs": runs,
                    "ours_mean_ms": ours["mean"], "ours_median_ms": ours["median"],
                    "ik_mean_ms": ik["mean"], "ik_median_ms": ik["median"],
                    "ratio_mean": ours["mean"] / ik["mean"], "ratio_median": ours["median"] / ik["median"],
                    "ours_first_ms": ours["first"], "ik_first_ms": ik["first"],
                    "ours_slowest_ms": ours["slowest"], "ik_slowest_ms": ik["slowest"],
                })
    finally:
        procedural_legs.unregister()
    print(table(rows))
    return rows


def table(rows):
    lines = [f"bpy {bpy.app.version_string}; whole scene.frame_set per frame, {FRAMES} frames of a "
             f"{WALK_METRES:g} m walk keyed every {KEY_EVERY} frames, from an empty cache; ms, each the median of "
             "the runs", "",
             "| rigs | legs | ground | runs | ours: mean / median | IK constraints: mean / median "
             "| ours / IK: mean / median | first frame: ours / IK | slowest later frame: ours / IK |",
             "|" + "---|" * 9]
    for r in rows:
        lines.append(
            f"| {r['rigs']} | {r['legs']} | {r['ground']} | {r['runs']} "
            f"| {r['ours_mean_ms']:.3f} / {r['ours_median_ms']:.3f} "
            f"| {r['ik_mean_ms']:.3f} / {r['ik_median_ms']:.3f} "
            f"| {r['ratio_mean']:.2f}x / {r['ratio_median']:.2f}x "
            f"| {r['ours_first_ms']:.2f} / {r['ik_first_ms']:.2f} "
            f"| {r['ours_slowest_ms']:.2f} / {r['ik_slowest_ms']:.2f} |")
    return "\n".join(lines)


def _arguments(argv):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rigs", type=int, nargs="+", default=list(RIG_COUNTS))
    parser.add_argument("--runs", type=int, default=RUNS)
    parser.add_argument("--ground", nargs="+", choices=GROUNDS, default=list(GROUNDS))
    parser.add_argument("--key-every", type=int, default=KEY_EVERY)
    return parser.parse_args(argv)


if __name__ == "__main__":
    args = _arguments(sys.argv[1:])
    KEY_EVERY = args.key_every
    main(args.rigs, args.ground, args.runs)
    sys.stdout.flush()
    import os

    os._exit(0)  # bpy 4.x can crash or hang at interpreter shutdown
