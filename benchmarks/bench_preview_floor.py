"""The floor of a Python preview: what any frame handler that poses rigs must pay, against Blender's own IK
constraints and our live preview, all in the same process on ``bench_preview``'s scenes.

Per rig count (1 and 100 hexapods, 250 frames of the keyed walk on rough ground or ``--ground flat``, whole
``scene.frame_set`` per frame, ms), in this order:

- (e) ours: the live preview from an empty cache (``bench_preview.play_preview``); afterwards every frame's
  written channels (each pose bone's rotation quaternion and location) and the evaluated bones' matrices are
  read back (untimed): the precomputed arrays of (c) and (d), and the reference they are compared against;
- (a) no handler: the same keyed hexapods, nothing posing them (the preview's own handler removed);
- (b) re-tag: a ``frame_change_post`` handler that writes one bone's rotation per rig (its own value: the least
  a write costs) and tags the rig: Blender evaluates each rig twice a frame (its animation, then the write);
- (c) write: a ``frame_change_post`` handler that writes the walked bones' rotations and the body's location from
  the precomputed arrays, three ways: ``foreach`` (one ``foreach_set`` per property per rig, the update tag),
  ``matrix_basis`` (per walked bone, a prebuilt Matrix), ``per_bone`` (per walked bone ``rotation_quaternion``
  and the body's ``location``);
- (d) pre: (c)'s ``foreach`` writes in ``frame_change_pre``, before the frame's evaluation (one evaluation a
  frame); its evaluated bone matrices are compared against (e)'s (largest difference printed: the body's
  location is keyed, so in ``frame_change_pre`` the animation evaluated after the handler replaces the body's
  written location);
- (f) IK constraints (``bench_preview.play_ik``).

Printed: mean and median ms per frame and their ratios to IK's; ``--runs`` repeats everything and takes the
median of each number. Only ratios mean anything on a loaded machine.

    python benchmarks/bench_preview_floor.py [--rigs 1 100] [--runs 1] [--ground rough]
        (needs bpy: scripts/env.sh blender-5.0)
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import bpy  # noqa: E402
import numpy as np  # noqa: E402
from mathutils import Matrix, Quaternion  # noqa: E402

import procedural_legs  # noqa: E402
from benchmarks import bench_preview  # noqa: E402
from procedural_legs.blender import handlers, preview  # noqa: E402

RIG_COUNTS = (1, 100)
RUNS = 1
CASES = ("e ours", "a no handler", "b re-tag", "c write: foreach", "c write: matrix_basis", "c write: per_bone",
         "d pre: foreach", "f IK constraints")


def _read(rigs, depsgraph):
    """Per rig: (rotation quaternions (B,4), locations (B,3), evaluated matrices (B,16)) as now."""
    out = []
    for obj in rigs:
        bones = obj.pose.bones
        count = len(bones)
        quats = np.empty(count * 4, dtype=np.float32)
        locs = np.empty(count * 3, dtype=np.float32)
        bones.foreach_get("rotation_quaternion", quats)
        bones.foreach_get("location", locs)
        evaluated = np.empty(count * 16, dtype=np.float32)
        obj.evaluated_get(depsgraph).pose.bones.foreach_get("matrix", evaluated)
        out.append((quats, locs, evaluated.reshape(count, 16)))
    return out


def _capture(scene, rigs):
    """{frame: _read(...)} over the playback (the preview's cache is full: nothing is stepped)."""
    frames = {}
    for f in range(scene.frame_start, scene.frame_end + 1):
        scene.frame_set(f)
        frames[f] = _read(rigs, bpy.context.evaluated_depsgraph_get())
    return frames


def _walked(frames, rigs):
    """Per rig, the indices of the bones whose rotation or location changes over the frames."""
    result = []
    for r, obj in enumerate(rigs):
        q = np.array([frames[f][r][0] for f in frames]).reshape(len(frames), -1, 4)
        loc = np.array([frames[f][r][1] for f in frames]).reshape(len(frames), -1, 3)
        moving = (q != q[:1]).any(axis=(0, 2)) | (loc != loc[:1]).any(axis=(0, 2))
        result.append(np.flatnonzero(moving))
        if not len(obj.pose.bones):
            raise RuntimeError("no bones")
    return result


def _handler(kind, rigs, frames, walked):
    """A frame handler of ``kind`` (re-tag, foreach, matrix_basis, per_bone) posing ``rigs`` from ``frames``."""
    names = [[obj.pose.bones[i].name for i in w] for obj, w in zip(rigs, walked, strict=True)]
    if kind == "matrix_basis":  # prebuilt matrices, as a handler holding its poses as mathutils values would
        matrices = {f: [[Matrix.LocRotScale(rows[1].reshape(-1, 3)[i], Quaternion(rows[0].reshape(-1, 4)[i]),
                                            None) for i in w] for rows, w in zip(frames[f], walked, strict=True)]
                    for f in frames}
    if kind == "per_bone":
        values = {f: [[(tuple(rows[0].reshape(-1, 4)[i]), tuple(rows[1].reshape(-1, 3)[i])) for i in w]
                      for rows, w in zip(frames[f], walked, strict=True)] for f in frames}

    def on_frame(scene, depsgraph=None):
        f = scene.frame_current
        if f not in frames:
            return
        for r, obj in enumerate(rigs):
            bones = obj.pose.bones
            if kind == "re-tag":
                bone = bones[names[r][0]]
                bone.rotation_quaternion = bone.rotation_quaternion
                obj.update_tag(refresh={"DATA"})
            elif kind == "foreach":
                quats, locs, _ = frames[f][r]
                bones.foreach_set("rotation_quaternion", quats)
                bones.foreach_set("location", locs)
                obj.update_tag(refresh={"DATA"})
            elif kind == "matrix_basis":
                for name, m in zip(names[r], matrices[f][r], strict=True):
                    bones[name].matrix_basis = m
            else:
                for name, (q, loc) in zip(names[r], values[f][r], strict=True):
                    bone = bones[name]
                    bone.rotation_quaternion = q
                    bone.location = loc

    return on_frame


def _timed(scene, kind, when, rigs, frames, walked):
    """ms summary of a playback with the handler of ``kind`` in ``bpy.app.handlers.<when>`` (None: no handler),
    and the largest difference of the evaluated bone matrices from ``frames``' over the playback."""
    function = _handler(kind, rigs, frames, walked) if kind else None
    if function is not None:
        getattr(bpy.app.handlers, when).append(function)
    try:
        scene.frame_set(scene.frame_end)  # not the first frame: every frame of the playback changes
        times = bench_preview._play(scene)
        worst = 0.0
        if function is not None:
            for f in (2, scene.frame_end // 2, scene.frame_end):
                scene.frame_set(f)
                now = _read(rigs, bpy.context.evaluated_depsgraph_get())
                worst = max(worst, max(float(np.abs(n[2] - w[2]).max()) for n, w in zip(now, frames[f],
                                                                                          strict=True)))
    finally:
        if function is not None:
            getattr(bpy.app.handlers, when).remove(function)
    return {**bench_preview._summary(times), "error": worst}


def measure(count, ground="flat"):
    """{case: summary} for one run with ``count`` hexapods on ``ground``."""
    ik = bench_preview.play_ik(count)
    scene, rigs = bench_preview.build_preview(count, ground)
    for obj in rigs:
        obj.procedural_legs.live_preview = True
    preview.invalidate()
    ours = bench_preview._summary(bench_preview._play(scene))
    frames = _capture(scene, rigs)
    for obj in rigs:
        obj.procedural_legs.live_preview = False  # restores the rigs' own channels
    handlers.remove(preview.on_frame_change)
    try:
        walked = _walked(frames, rigs)
        result = {"e ours": {**ours, "error": 0.0}, "a no handler": _timed(scene, None, None, rigs, frames, walked),
                  "b re-tag": _timed(scene, "re-tag", "frame_change_post", rigs, frames, walked)}
        for kind in ("foreach", "matrix_basis", "per_bone"):
            result[f"c write: {kind}"] = _timed(scene, kind, "frame_change_post", rigs, frames, walked)
        result["d pre: foreach"] = _timed(scene, "foreach", "frame_change_pre", rigs, frames, walked)
        result["f IK constraints"] = {**ik, "error": 0.0}
    finally:
        handlers.add("frame_change_post", preview.on_frame_change)
    return result


def main(rig_counts=RIG_COUNTS, runs=RUNS, ground="rough"):
    procedural_legs.register()
    rows = []
    try:
        for count in rig_counts:
            samples = [measure(count, ground) for _ in range(runs)]
            merged = {case: {k: statistics.median(s[case][k] for s in samples) for k in samples[0][case]}
                      for case in CASES}
            ik = merged["f IK constraints"]
            for case in CASES:
                m = merged[case]
                rows.append({"rigs": count, "ground": ground, "runs": runs, "case": case,
                             "mean": m["mean"], "median": m["median"],
                             "ratio_mean": m["mean"] / ik["mean"], "ratio_median": m["median"] / ik["median"],
                             "error": m["error"]})
    finally:
        procedural_legs.unregister()
    print(table(rows))
    return rows


def table(rows):
    runs, ground = (rows[0]["runs"], rows[0]["ground"]) if rows else (RUNS, "")
    lines = [f"bpy {bpy.app.version_string}; whole scene.frame_set per frame, {bench_preview.FRAMES} frames of the "
             f"keyed walk on {ground} ground; ms, median of {runs} run(s); evaluated matrices: largest difference from "
             "the preview's", "",
             "| rigs | case | mean / median | / IK: mean / median | evaluated matrices vs (e) |",
             "|" + "---|" * 5]
    for r in rows:
        lines.append(f"| {r['rigs']} | {r['case']} | {r['mean']:.3f} / {r['median']:.3f} "
                     f"| {r['ratio_mean']:.2f}x / {r['ratio_median']:.2f}x | {r['error']:.2e} |")
    return "\n".join(lines)


def _arguments(argv):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rigs", type=int, nargs="+", default=list(RIG_COUNTS))
    parser.add_argument("--runs", type=int, default=RUNS)
    parser.add_argument("--ground", choices=bench_preview.GROUNDS, default="rough")
    return parser.parse_args(argv)


if __name__ == "__main__":
    args = _arguments(sys.argv[1:])
    main(args.rigs, args.runs, args.ground)
    sys.stdout.flush()
    import os

    os._exit(0)  # bpy 4.x can crash or hang at interpreter shutdown
