"""A climbing spider's live preview against the same spider walking on flat ground, in the same process.

Scenes (as tests/blender/test_climb.py): the SPIDER creature (eight 4-bone legs), its body bone keyed straight
forward at 0.3 m/s for ``FRAMES`` frames at 30 fps, ray distance 0.8 m, slope limit 100 degrees. "climb": in a
3 x 4 x 2.2 m box room (one box mesh), Surface Climb, keyed from 1.5 m before the wall: it walks up the wall
and turns onto the ceiling. "flat": on a plane (the same box's floor only), Surface Ground, the same keys. The
live preview is switched on, its cache emptied, and the scene played with ``scene.frame_set`` from the start
frame to the last (``bench_preview``'s playback): each frame timed whole. Printed: per-frame mean and median
(ms), the first frame's latency and the slowest later frame, and climb / flat. Every number is the median
over ``RUNS`` runs; only the ratio means much on a loaded machine.

    python benchmarks/bench_climb.py [--runs 3]      (needs bpy: scripts/env.sh blender-5.0)
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import bpy  # noqa: E402
import numpy as np  # noqa: E402
from bench_preview import _play, _summary  # noqa: E402

from procedural_legs.blender import creatures, preview, scene_motion, scenery  # noqa: E402

FRAMES = 240
FPS = 30
RUNS = 3
CASES = ("flat", "climb")


def build(case):
    """The scene of ``case`` ("climb" or "flat"); returns (scene, armature)."""
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = scenery.setup_scene(frame_end=FRAMES, fps=FPS)
    environment = scenery.new_collection("Environment")
    if case == "climb":
        scenery.box("Room", (0.0, 0.0, 1.1), (3.0, 4.0, 2.2), collection=environment)
    else:
        scenery.terrain("Floor", np.zeros((2, 2)), size=(3.0, 8.0), center=(0.0, 2.0), collection=environment)
    armature, legs = creatures.build_creature("SPIDER", "Spider")
    scenery.setup_legs(armature, legs, environment=environment)
    settings = armature.procedural_legs
    settings.surface_mode = "CLIMB" if case == "climb" else "GROUND"
    settings.slope_limit = math.radians(100.0)
    settings.max_ray_distance = 0.8
    route = scene_motion.resample(np.array([[0.0, 0.5, 0.0], [0.0, 3.5, 0.0]]), 0.05)
    locations, yaws, _kinds = scene_motion.choreograph([scene_motion.start_at(route[0]), ("walk", route, 0.3)],
                                                       fps=FPS)
    scene_motion.key_motion(armature, 1, locations, yaws, bone="body")
    return scene, armature


def play(case):
    scene, armature = build(case)
    armature.procedural_legs.live_preview = True
    preview.invalidate()
    times = _play(scene)
    if preview.status(armature):
        raise RuntimeError(preview.status(armature))
    body = np.array(armature.matrix_world @ armature.pose.bones["body"].matrix)
    armature.procedural_legs.live_preview = False
    return _summary(times), float(body[2, 3])


def main(runs=RUNS):
    scenery.ensure_registered()
    samples = {case: [] for case in CASES}
    heights = {}
    for _ in range(runs):
        for case in CASES:  # alternating
            summary, heights[case] = play(case)
            samples[case].append(summary)
    rows = {case: {k: statistics.median(s[k] for s in samples[case]) for k in samples[case][0]} for case in CASES}
    print(f"bpy {bpy.app.version_string}; the spider, {FRAMES} frames at {FPS} fps, whole scene.frame_set per frame "
          f"from an empty cache; ms, medians of {runs} runs")
    print("| case | surface | mean / median | first frame | slowest later frame | body height at the end m |")
    print("|---|---|---|---|---|---|")
    for case in CASES:
        r = rows[case]
        print(f"| {case} | {'Climb' if case == 'climb' else 'Ground'} | {r['mean']:.3f} / {r['median']:.3f} "
              f"| {r['first']:.2f} | {r['slowest']:.2f} | {heights[case]:.2f} |")
    c, f = rows["climb"], rows["flat"]
    print(f"climb / flat: mean {c['mean'] / f['mean']:.2f}x, median {c['median'] / f['median']:.2f}x")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=RUNS)
    main(parser.parse_args(sys.argv[1:]).runs)
    sys.stdout.flush()
    import os

    os._exit(0)  # bpy 4.x can crash or hang at interpreter shutdown
