"""Live preview cost per frame vs Blender's own IK constraints posing the same legs, in the same run.

Scenes: 1 hexapod (6 legs) and 100 hexapods (600 legs) on a ground plane, each walking with the
preview walk (0.5 m/s). Peers: the same hexapods without the add-on, each tip bone with an IK
constraint (chain of 3) toward its own keyframed empty, and the same hexapods and keyframed empties
without the constraints (floor: what ``frame_set`` costs anyway, the empties' animation included).

Measured per frame (median and mean over the frames, each the best of ``RUNS`` runs):

- ``handler``: time inside the preview's frame-change handler (plan, raycasts, FABRIK, write-back) on
  frames never seen before (the walk is simulated one step per frame, every rig in one ``step_many``;
  "of which core step" is the time in ``walker.step`` / ``step_many``), and on frames already cached
  (scrubbing back: look-up and write-back only). The mean over all new frames is the honest cost (a
  frame that happens to be cheap, or work moved to other frames, shows in the median only);
- ``floor handler``: the least any Python ``frame_change_post`` handler pays to pose the same armatures:
  one ``foreach_set`` of precomputed rotation quaternions per armature (18 leg bones, the body's left as
  they are) and ``update_tag`` of the pose, timed inside the handler like the preview's. What Python can do at best,
  next to the C code of Blender's IK;
- ``frame_set``: the whole ``scene.frame_set`` with the preview on, with IK constraints, with the floor
  handler, and with none of them (floor). IK's own cost is ``IK frame_set - floor``.

    python benchmarks/bench_preview.py        (needs bpy: scripts/env.sh blender-5.0)
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

import procedural_legs  # noqa: E402
from procedural_legs.blender import creatures, ops, preview, scenery  # noqa: E402

RIG_COUNTS = (1, 100)
FRAMES = {1: 120, 100: 24}
RUNS = 3
SPACING = 3.0


def _fresh():
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 1000
    scenery.mesh_from_arrays("Ground", np.array([(-200, -200, 0), (200, -200, 0), (200, 200, 0), (-200, 200, 0)]),
                             [(0, 1, 2, 3)])
    return scene


def _grid(count):
    side = int(np.ceil(np.sqrt(count)))
    return [((i % side) * SPACING, (i // side) * SPACING) for i in range(count)]


def build_preview(count):
    scene = _fresh()
    rigs = []
    for i, (x, y) in enumerate(_grid(count)):
        obj, legs = creatures.build_creature("HEXAPOD", f"Hex{i:03d}")
        obj.location = (x, y, 0.0)
        for leg in legs:
            ops.add_leg(obj, leg.bones[-1], len(leg.bones))
        obj.procedural_legs.preview_walk = True
        rigs.append(obj)
    return scene, rigs


def build_ik(count, frames, with_ik=True):
    """Hexapods whose feet follow keyframed empties, with IK constraints (or, for the floor, the same
    animated empties and armatures without the constraints)."""
    scene = _fresh()
    for i, (x, y) in enumerate(_grid(count)):
        obj, legs = creatures.build_creature("HEXAPOD", f"IK{i:03d}")
        obj.location = (x, y, 0.0)
        for k, leg in enumerate(legs):
            tip = obj.pose.bones[leg.bones[-1]]
            target = bpy.data.objects.new(f"T{i:03d}_{k}", None)
            scene.collection.objects.link(target)
            rest = np.array(obj.matrix_world) @ np.append(np.array(obj.data.bones[tip.name].tail_local), 1.0)
            # The foot target moves forward and back and lifts, keyframed like a hand-made walk cycle.
            for f in range(1, frames + 2, 6):
                phase = (f / 12.0 + k / 6.0) * np.pi
                target.location = (rest[0], rest[1] + 0.12 * np.sin(phase), max(0.0, 0.08 * np.cos(phase)))
                target.keyframe_insert("location", frame=f)
            if with_ik:
                constraint = tip.constraints.new("IK")
                constraint.target = target
                constraint.chain_count = len(leg.bones)
    return scene


def _time_frames(scene, frames):
    per_frame = []
    for f in frames:
        start = time.perf_counter()
        scene.frame_set(f)
        per_frame.append(time.perf_counter() - start)
    return statistics.median(per_frame) * 1e3


class _FloorHandler:
    """A frame_change_post handler that only writes precomputed rotation quaternions into every armature of
    the scene (one ``foreach_set`` each, values changing from frame to frame) and tags it for update."""

    def __init__(self, scene, frames):
        self.rigs = [o for o in scene.objects if o.type == "ARMATURE"]
        self.values = {}
        rng = np.random.default_rng(0)
        for obj in self.rigs:
            count = len(obj.pose.bones)
            table = np.zeros((frames + 2, count, 4), dtype=np.float32)
            table[..., 0] = 1.0
            legs = [i for i, b in enumerate(obj.pose.bones) if b.parent is not None][:18]
            q = rng.normal(scale=0.05, size=(frames + 2, len(legs), 4))
            q[..., 0] += 1.0
            table[:, legs] = q / np.linalg.norm(q, axis=-1, keepdims=True)
            self.values[obj.name] = table.reshape(frames + 2, -1)
        self.samples = []

    def __call__(self, scene, depsgraph=None):
        start = time.perf_counter()
        frame = scene.frame_current % len(next(iter(self.values.values())))
        for obj in self.rigs:
            obj.pose.bones.foreach_set("rotation_quaternion", self.values[obj.name][frame])
            obj.update_tag(refresh={"DATA"})  # the cheapest tag that has the pose evaluated
        self.samples.append(time.perf_counter() - start)

    def __enter__(self):
        bpy.app.handlers.frame_change_post.append(self)
        return self

    def __exit__(self, *exc):
        bpy.app.handlers.frame_change_post.remove(self)


class _StepTimer:
    """Times the core's ``walker.step`` and ``walker.step_many`` calls (the simulation inside the handler;
    rigs advancing in the same frame change are stepped together by one ``step_many``)."""

    def __init__(self):
        from procedural_legs.core import walker

        self.walker = walker
        self.total = 0.0
        self.originals = {name: getattr(walker, name) for name in ("step", "step_many")}

    def __enter__(self):
        for name, original in self.originals.items():
            setattr(self.walker, name, self._timed(original))
        return self

    def _timed(self, original):
        def timed(*args, **kwargs):
            start = time.perf_counter()
            result = original(*args, **kwargs)
            self.total += time.perf_counter() - start
            return result

        return timed

    def __exit__(self, *exc):
        for name, original in self.originals.items():
            setattr(self.walker, name, original)


class _HandlerTimer:
    """Times the preview's work inside its frame-change handler (and, with a _StepTimer, the part of it
    spent in the core's step)."""

    def __init__(self, steps=None):
        self.samples = []
        self.step_samples = []
        self.steps = steps
        self.original = preview.walk_rigs

    def __enter__(self):
        def timed(scene, depsgraph):
            before = self.steps.total if self.steps is not None else 0.0
            start = time.perf_counter()
            result = self.original(scene, depsgraph)
            self.samples.append(time.perf_counter() - start)
            if self.steps is not None:
                self.step_samples.append(self.steps.total - before)
            return result

        preview.walk_rigs = timed
        return self

    def __exit__(self, *exc):
        preview.walk_rigs = self.original

    def median_ms(self):
        return statistics.median(self.samples) * 1e3 if self.samples else float("nan")

    def mean_ms(self):
        return statistics.fmean(self.samples) * 1e3 if self.samples else float("nan")

    def median_step_ms(self):
        return statistics.median(self.step_samples) * 1e3 if self.step_samples else float("nan")

    def mean_step_ms(self):
        return statistics.fmean(self.step_samples) * 1e3 if self.step_samples else float("nan")


def measure(count):
    frames = FRAMES[count]
    best = {}

    def keep(name, value):
        best[name] = min(best.get(name, float("inf")), value)

    for _ in range(RUNS):
        scene, rigs = build_preview(count)
        for obj in rigs:
            obj.procedural_legs.live_preview = True
        preview.invalidate()
        scene.frame_set(1)
        with _StepTimer() as steps, _HandlerTimer(steps) as timer:
            total = _time_frames(scene, range(2, frames + 2))
        keep("preview_new_handler", timer.median_ms())
        keep("preview_new_handler_mean", timer.mean_ms())
        keep("core_step", timer.median_step_ms())
        keep("core_step_mean", timer.mean_step_ms())
        keep("preview_new_frame_set", total)
        with _HandlerTimer() as timer:
            total = _time_frames(scene, range(frames, 1, -1))
        keep("preview_cached_handler", timer.median_ms())
        keep("preview_cached_handler_mean", timer.mean_ms())
        keep("preview_cached_frame_set", total)
        statuses = [preview.status(obj) for obj in rigs if preview.status(obj)]
        if statuses:
            raise RuntimeError(statuses[0])
        for obj in rigs:
            obj.procedural_legs.live_preview = False

        scene = build_ik(count, frames)
        scene.frame_set(1)
        keep("ik_frame_set", _time_frames(scene, range(2, frames + 2)))
        scene = build_ik(count, frames, with_ik=False)
        scene.frame_set(1)
        keep("floor_frame_set", _time_frames(scene, range(2, frames + 2)))
        with _FloorHandler(scene, frames) as floor:
            scene.frame_set(1)
            floor.samples.clear()
            total = _time_frames(scene, range(2, frames + 2))
        keep("floor_handler", statistics.median(floor.samples) * 1e3)
        keep("floor_handler_mean", statistics.fmean(floor.samples) * 1e3)
        keep("floor_handler_frame_set", total)
    best["ik_cost"] = max(best["ik_frame_set"] - best["floor_frame_set"], 1e-9)
    return best


def main(rig_counts=RIG_COUNTS):
    """Run the benchmark; returns one row (dict) per rig count and prints a markdown table."""
    procedural_legs.register()
    try:
        rows = []
        for count in rig_counts:
            m = measure(count)
            rows.append({
                "legs": 6 * count,
                "rigs": count,
                "preview_handler_new_ms": m["preview_new_handler"],
                "preview_handler_new_mean_ms": m["preview_new_handler_mean"],
                "preview_handler_cached_ms": m["preview_cached_handler"],
                "preview_handler_cached_mean_ms": m["preview_cached_handler_mean"],
                "floor_handler_ms": m["floor_handler"],
                "floor_handler_mean_ms": m["floor_handler_mean"],
                "floor_handler_frame_set_ms": m["floor_handler_frame_set"],
                "core_step_ms": m["core_step"],
                "core_step_mean_ms": m["core_step_mean"],
                "preview_frame_set_new_ms": m["preview_new_frame_set"],
                "preview_frame_set_cached_ms": m["preview_cached_frame_set"],
                "ik_frame_set_ms": m["ik_frame_set"],
                "floor_frame_set_ms": m["floor_frame_set"],
                "ik_cost_ms": m["ik_cost"],
                "ratio_new_vs_ik": m["preview_new_handler"] / m["ik_cost"],
                "ratio_new_mean_vs_ik": m["preview_new_handler_mean"] / m["ik_cost"],
                "ratio_floor_vs_ik": m["floor_handler"] / m["ik_cost"],
                "ratio_cached_vs_ik": m["preview_cached_handler"] / m["ik_cost"],
                "ratio_frame_set_new_vs_ik": m["preview_new_frame_set"] / m["ik_frame_set"],
            })
    finally:
        procedural_legs.unregister()
    print(table(rows))
    return rows


def table(rows):
    head = ("| legs | preview handler, new frame: median / mean | of which core step: median / mean "
            "| preview handler, cached: "
            "median / mean | floor handler: median / mean | IK cost (IK - floor frame_set) | new / IK cost: "
            "median / mean | cached / IK cost | floor handler / IK cost |")
    lines = [f"bpy {bpy.app.version_string}; ms per frame, each the best of {RUNS} runs", "", head, "|" + "---|" * 9]
    for r in rows:
        lines.append(
            f"| {r['legs']} | {r['preview_handler_new_ms']:.3f} / {r['preview_handler_new_mean_ms']:.3f} "
            f"| {r['core_step_ms']:.3f} / {r['core_step_mean_ms']:.3f} "
            f"| {r['preview_handler_cached_ms']:.3f} / {r['preview_handler_cached_mean_ms']:.3f} "
            f"| {r['floor_handler_ms']:.3f} / {r['floor_handler_mean_ms']:.3f} | {r['ik_cost_ms']:.3f} "
            f"| {r['ratio_new_vs_ik']:.2f}x / {r['ratio_new_mean_vs_ik']:.2f}x | {r['ratio_cached_vs_ik']:.2f}x "
            f"| {r['ratio_floor_vs_ik']:.2f}x |")
    lines += ["", "Whole frame_set (medians):", "",
              "| legs | preview (new) | IK constraints | floor handler | floor (no handler, no IK) "
              "| preview new / IK |", "|" + "---|" * 6]
    for r in rows:
        lines.append(
            f"| {r['legs']} | {r['preview_frame_set_new_ms']:.3f} | {r['ik_frame_set_ms']:.3f} "
            f"| {r['floor_handler_frame_set_ms']:.3f} | {r['floor_frame_set_ms']:.3f} "
            f"| {r['ratio_frame_set_new_vs_ik']:.2f}x |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
    sys.stdout.flush()
    import os

    os._exit(0)  # bpy 4.x can crash or hang at interpreter shutdown
