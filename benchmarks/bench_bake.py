"""Bake benchmark: our bake against ``bpy.ops.nla.bake`` of the same legs posed by Blender's IK, same run.

For 1 hexapod and for 100 hexapods (600 legs), over 1000 frames:

* ours: ``bake.bake_many`` (what the CLI runs) of the rigs walking by the preview walk at 0.6 m/s over a
  ground plane. These rigs take the direct path (``bake.DirectSampler``: every rig walked together without
  ``frame_set``, the IK of all frames solved in one batch, channels computed for all frames at once), then
  keyed with foreach_set;
* ours through frame_set (for reference, 1 hexapod by default): the same bake with ``direct=False``, the
  path ineligible rigs take (one ``frame_set`` per frame with the live preview posing the rigs);
* peer: the same armatures with an IK constraint (chain of 3) on every foot bone toward an empty whose
  location is keyframed (a stepping pattern), baked with ``bpy.ops.nla.bake(visual_keying=True,
  bake_types={'POSE'})``, Blender's own "Bake Action".

The walk the issue measured (``--terrain-frames``, default 1000; 0 skips it): one hexapod keyed to walk 30 m
(``--terrain-distance``) in those frames over a rolling noise terrain (``terrain.noise(0.06, 1.5)`` as a mesh),
baked by our bake operator (``bpy.ops.procedural_legs.bake``) against ``bpy.ops.nla.bake`` of the same
six-legged armature posed by IK constraints toward keyframed targets (the stepping pattern above), same
process, interleaved; it prints the speedup (the goal: at least 4x) and the rays our bake casts per frame
(and per frame per leg), counted in a separate, untimed run. Then the same walk baked with sparse keys
(``mode="SPARSE"``, 1 mm), each leg's keys shared by its rotations and per rotation: keys per F-curve per step
(the leg joints' and the body's apart), the largest distance of a baked foot from the live walk on any frame and
the bake's seconds.

Each case is built afresh and run ``--repeat`` times (``--repeat-many`` for 50 rigs or more), the three
measurements interleaved; medians and means are printed. Run:
``$(scripts/env.sh blender-5.0)/bin/python benchmarks/bench_bake.py [--frames N] [--rigs 1 100]``.
``main()`` returns the rows (dicts) it prints. A benchmark, not a test: nothing is asserted.
"""

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="procedural_legs_bench_"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

import procedural_legs  # noqa: E402
from procedural_legs.blender import (  # noqa: E402
    action_api,
    bake,
    bake_sparse,
    creatures,
    ops,
    rig,
    scene_motion,
    scenery,
)
from procedural_legs.blender import ground as ground_mod  # noqa: E402
from procedural_legs.core import terrain  # noqa: E402


def _ground():
    mesh = bpy.data.meshes.new("Ground")
    mesh.from_pydata([(-500, -500, 0), (500, -500, 0), (500, 500, 0), (-500, 500, 0)], [], [(0, 1, 2, 3)])
    bpy.context.scene.collection.objects.link(bpy.data.objects.new("Ground", mesh))


def _hexapods(count, frames):
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, frames
    _ground()
    rigs = []
    for i in range(count):
        obj, legs = creatures.build_creature("HEXAPOD", f"Hexapod{i:03d}")
        obj.location = ((i % 10) * 2.0, (i // 10) * 2.0, 0.0)
        rigs.append((obj, legs))
    return rigs


def ours(count, frames, direct=True):
    """(seconds, keys, methods) of one ``bake_many`` of ``count`` walking hexapods."""
    rigs = _hexapods(count, frames)
    for obj, legs in rigs:
        for leg in legs:
            ops.add_leg(obj, leg.bones[-1], len(leg.bones))
        obj.procedural_legs.preview_velocity = (0.0, 0.6, 0.0)
        obj.procedural_legs.preview_walk = True
    start = time.perf_counter()
    results = bake.bake_many([obj for obj, _ in rigs], 1, frames, direct=direct)
    seconds = time.perf_counter() - start
    return seconds, sum(r.keys for r in results), sorted({r.method for r in results})


def _terrain_walker(frames, distance):
    """One hexapod on a rolling noise terrain (its environment), keyed to walk ``distance`` m in ``frames``."""
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, frames
    environment = scenery.new_collection("Environment")
    field = terrain.noise(0.06, 1.5, seed=2)
    scenery.terrain("Terrain", field.height_at, size=(6.0, distance + 6.0), resolution=0.1,
                    center=(0.0, distance / 2.0), collection=environment)
    obj, legs = creatures.build_creature("HEXAPOD", "Hexapod")
    locations = np.zeros((frames, 3))
    locations[:, 1] = np.linspace(0.0, distance, frames)
    scene_motion.key_motion(obj, 1, locations, np.zeros(frames))
    return obj, legs, environment


def ours_on_terrain(frames, distance, count_rays=False):
    """(seconds, keys, rays) of our bake operator on the terrain walk (rays counted only with ``count_rays``,
    which wraps the ground's cast and so is not for timing)."""
    obj, legs, environment = _terrain_walker(frames, distance)
    for leg in legs:
        ops.add_leg(obj, leg.bones[-1], len(leg.bones))
    obj.procedural_legs.environment = environment
    bpy.ops.object.select_all(action="DESELECT")
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj
    rays = [0]
    raw = ground_mod.Ground.raw
    if count_rays:
        def counted(self, origins, directions, max_distance):
            rays[0] += len(np.atleast_2d(origins))
            return raw(self, origins, directions, max_distance)

        ground_mod.Ground.raw = ground_mod.Ground.__call__ = counted
    try:
        start = time.perf_counter()
        result = bpy.ops.procedural_legs.bake(frame_start=1, frame_end=frames)
        seconds = time.perf_counter() - start
    finally:
        ground_mod.Ground.raw = ground_mod.Ground.__call__ = raw
    if result != {"FINISHED"}:
        raise RuntimeError(f"bake operator: {result}")
    keys = sum(len(fc.keyframe_points) for fc in action_api.fcurves(action_api.assigned(obj)))
    return seconds, keys, rays[0]


def peer_on_terrain(frames, distance):
    """(seconds, keys) of ``bpy.ops.nla.bake`` of the same hexapod over the same terrain, posed by IK."""
    obj, legs, _ = _terrain_walker(frames, distance)
    return _nla_bake_ik([(obj, legs)], frames)


def terrain_case(frames, distance, repeat):
    mine, theirs = [], []
    keys = peer_keys = 0
    for _ in range(max(1, repeat)):
        seconds, keys, _ = ours_on_terrain(frames, distance)
        mine.append(seconds)
        seconds, peer_keys = peer_on_terrain(frames, distance)
        theirs.append(seconds)
    _, _, rays = ours_on_terrain(frames, distance, count_rays=True)
    (ours_s, ours_mean), (nla_s, nla_mean) = _stats(mine), _stats(theirs)
    return {"frames": frames, "distance": distance, "runs": len(mine), "ours_s": ours_s, "ours_mean_s": ours_mean,
            "nla_bake_s": nla_s, "nla_bake_mean_s": nla_mean, "speedup": nla_s / ours_s,
            "ours_ms_per_frame": 1000 * ours_s / frames, "rays_per_frame": rays / frames,
            "rays_per_leg_frame": rays / frames / 6, "ours_keys": keys, "nla_bake_keys": peer_keys}


def terrain_table(row):
    return "\n".join([
        f"One hexapod keyed to walk {row['distance']:.0f} m in {row['frames']} frames over rolling noise terrain: "
        "our bake operator vs nla.bake of the IK rig, same process; seconds: median (mean) of the runs", "",
        "| runs | ours s | nla.bake s | speedup (goal >= 4x) | ours per frame | rays per frame | rays per frame per "
        "leg | our keys | nla.bake keys |", "|" + "---|" * 9,
        f"| {row['runs']} | {row['ours_s']:.2f} ({row['ours_mean_s']:.2f}) | {row['nla_bake_s']:.2f} "
        f"({row['nla_bake_mean_s']:.2f}) | {row['speedup']:.2f}x | {row['ours_ms_per_frame']:.2f} ms | "
        f"{row['rays_per_frame']:.2f} | {row['rays_per_leg_frame']:.3f} | {row['ours_keys']} | "
        f"{row['nla_bake_keys']} |"])


def _feet(obj, frames, preview):
    """(F, L, 3) world feet of ``obj`` on every frame, posed by the live preview or by its action."""
    tips = [leg.tip_bone for leg in obj.procedural_legs.legs if leg.enabled]
    obj.procedural_legs.live_preview = preview
    feet = []
    for frame in range(1, frames + 1):
        bpy.context.scene.frame_set(frame)
        feet.append(bake.foot_positions(obj, tips))
    return np.array(feet)


def sparse_case(frames, distance, tolerance=None, shared=True):
    """The terrain walk baked with sparse keys: keys per F-curve per step (steps: the lifts of each leg in the
    live walk, counted from its feet) and the largest distance of a baked foot from the live walk's on any
    frame, measured here (preview on, then the baked action) besides the bake's own check. ``shared``: the keys of
    a leg fitted together at the same frames on all its rotations (``bake_sparse.SHARED_KEYS``), else per rotation."""
    tolerance = tolerance or bake.DEFAULT_TOLERANCE
    bake_sparse.SHARED_KEYS, before = shared, bake_sparse.SHARED_KEYS
    obj, legs, environment = _terrain_walker(frames, distance)
    for leg in legs:
        ops.add_leg(obj, leg.bones[-1], len(leg.bones))
    obj.procedural_legs.environment = environment
    live = _feet(obj, frames, preview=True)
    moving = np.linalg.norm(np.diff(live, axis=0), axis=2) > 1e-4  # (F-1, L): over 0.1 mm a frame
    leg_steps = (np.diff(moving.astype(np.int8), axis=0) == 1).sum(axis=0) + moving[0]
    steps = float(np.mean(leg_steps))
    start = time.perf_counter()
    try:
        result = bake.bake(obj, 1, frames, mode="SPARSE", tolerance=tolerance)
    finally:
        bake_sparse.SHARED_KEYS = before
    seconds = time.perf_counter() - start
    played = _feet(obj, frames, preview=False)
    curves = action_api.fcurves(action_api.assigned(obj))
    keys = np.array([len(fc.keyframe_points) for fc in curves])
    per_curve = keys / steps
    # each leg bone's F-curves against the steps of its own leg (the body's and the object's: the mean)
    leg_of = {name: leg for leg, setting in enumerate(obj.procedural_legs.legs)
              for name in rig.chain_bone_names(obj, setting.tip_bone, setting.chain_length)}
    own = keys / np.array([leg_steps[leg_of[b]] if (b := _bone_of(fc.data_path)) in leg_of else steps
                           for fc in curves], dtype=np.float64)
    joint = np.array([_bone_of(fc.data_path) in leg_of for fc in curves])
    return {"frames": frames, "tolerance": tolerance, "shared": shared, "seconds": seconds, "keys": result.keys,
            "joints_mean": float(own[joint].mean()), "joints_max": float(own[joint].max()),
            "others_mean": float(own[~joint].mean()), "others_max": float(own[~joint].max()),
            "fcurves": len(per_curve), "steps_per_leg": steps, "steps_of_each_leg": leg_steps.tolist(),
            "keys_per_curve_step": float(per_curve.mean()), "keys_per_curve_step_max": float(per_curve.max()),
            "keys_per_curve_own_step_max": float(own.max()),
            "worst_curve": f"{curves[int(np.argmax(own))].data_path}", "deviation": float(
                np.linalg.norm(played - live, axis=2).max()), "bake_check": result.max_foot_error,
            "passes": len(result.attempts), "phases": dict(result.seconds)}


def _bone_of(data_path):
    return data_path.split('"')[1] if data_path.startswith('pose.bones["') else None


def sparse_table(rows):
    """The sparse rows (``sparse_case``) as a Markdown table."""
    rows = rows if isinstance(rows, list) else [rows]
    lines = [
        f"The same walk baked with sparse keys (tolerance {1000 * rows[0]['tolerance']:g} mm): keys per F-curve per "
        "step (mean / max over the F-curves; steps: lifts per leg in the live walk; the leg joints' against their own "
        "leg's steps, the body's and the object's against the mean) and the largest distance of a baked foot from the "
        "live walk on any frame; a leg's keys shared by its rotations or per rotation", "",
        "| frames | steps per leg | leg keys | F-curves | keys | keys per F-curve per step (goal <= 5) | "
        "max per F-curve | leg joints per own step, mean / max | body and object, mean / max | worst F-curve | "
        "baked vs live, max mm | bake's own check mm | passes | seconds |", "|" + "---|" * 14]
    for row in rows:
        lines.append(
            f"| {row['frames']} | {row['steps_per_leg']:.1f} ({'/'.join(map(str, row['steps_of_each_leg']))}) | "
            f"{'shared' if row['shared'] else 'per rotation'} | {row['fcurves']} | {row['keys']} | "
            f"{row['keys_per_curve_step']:.2f} | {row['keys_per_curve_step_max']:.2f} | {row['joints_mean']:.2f} / "
            f"{row['joints_max']:.2f} | {row['others_mean']:.2f} / {row['others_max']:.2f} | "
            f"{row['keys_per_curve_own_step_max']:.2f} ({row['worst_curve']}) | {1000 * row['deviation']:.3f} | "
            f"{1000 * row['bake_check']:.3f} | {row['passes']} | {row['seconds']:.2f} |")
    return "\n".join(lines)


def peer(count, frames):
    """(seconds, keys) of ``bpy.ops.nla.bake`` of ``count`` IK-driven hexapods."""
    return _nla_bake_ik(_hexapods(count, frames), frames)


def _nla_bake_ik(rigs, frames):
    """(seconds, keys) of ``bpy.ops.nla.bake`` of these (armature, legs) posed by IK toward stepping targets."""
    scene = bpy.context.scene
    for obj, legs in rigs:
        for n, leg in enumerate(legs):
            tip = obj.data.bones[leg.bones[-1]]
            target = bpy.data.objects.new(f"{obj.name}_target{n}", None)
            scene.collection.objects.link(target)
            rest = obj.matrix_world @ tip.tail_local
            # a stepping pattern: a 0.2 m step every 20 frames, half the legs out of phase
            for frame in range(1, frames + 1, 10):
                phase = (frame // 10 + n) % 2
                target.location = (rest.x, rest.y + 0.1 * (frame // 20) + 0.05 * phase, 0.04 * phase)
                target.keyframe_insert("location", frame=frame)
            constraint = obj.pose.bones[leg.bones[-1]].constraints.new("IK")
            constraint.target = target
            constraint.chain_count = len(leg.bones)
    bpy.ops.object.select_all(action="DESELECT")
    for obj, _ in rigs:
        obj.select_set(True)
    bpy.context.view_layer.objects.active = rigs[0][0]
    bpy.ops.object.mode_set(mode="POSE")
    bpy.ops.pose.select_all(action="SELECT")
    start = time.perf_counter()
    bpy.ops.nla.bake(frame_start=1, frame_end=frames, only_selected=True, visual_keying=True,
                     clear_constraints=False, use_current_action=False, bake_types={"POSE"})
    seconds = time.perf_counter() - start
    bpy.ops.object.mode_set(mode="OBJECT")
    keys = sum(sum(len(fc.keyframe_points) for fc in action_api.fcurves(action_api.assigned(obj))) for obj, _ in rigs)
    return seconds, keys


def _stats(times):
    return (statistics.median(times), statistics.fmean(times)) if times else (None, None)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1000)
    parser.add_argument("--rigs", type=int, nargs="*", default=[1, 100])
    parser.add_argument("--frame-set-rigs", type=int, nargs="*", default=[1],
                        help="rig counts also baked through frame_set (direct=False), for reference")
    parser.add_argument("--repeat", type=int, default=3, help="runs of each case under 50 rigs")
    parser.add_argument("--repeat-many", type=int, default=1, help="runs of each case with 50 rigs or more")
    parser.add_argument("--terrain-frames", type=int, default=1000,
                        help="frames of the keyed terrain walk of one hexapod (0: skip that case)")
    parser.add_argument("--terrain-distance", type=float, default=30.0, help="metres the terrain walk covers")
    args = parser.parse_args(argv)
    procedural_legs.register()
    rows = []
    try:
        if args.terrain_frames > 0:
            row = terrain_case(args.terrain_frames, args.terrain_distance, args.repeat)
            print(terrain_table(row))
            print()
            print(sparse_table([sparse_case(args.terrain_frames, args.terrain_distance, shared=shared)
                                for shared in (True, False)]))
            print()
        for count in args.rigs:
            runs = args.repeat if count < 50 else args.repeat_many
            direct, frame_set, nla = [], [], []
            methods, our_keys, peer_keys = set(), 0, 0
            for _ in range(max(1, runs)):
                seconds, our_keys, used = ours(count, args.frames)
                direct.append(seconds)
                methods.update(used)
                if count in args.frame_set_rigs:
                    seconds, _keys, used = ours(count, args.frames, direct=False)
                    frame_set.append(seconds)
                seconds, peer_keys = peer(count, args.frames)
                nla.append(seconds)
            (ours_s, ours_mean), (fs_s, fs_mean), (nla_s, nla_mean) = _stats(direct), _stats(frame_set), _stats(nla)
            rows.append({
                "rigs": count, "legs": 6 * count, "frames": args.frames, "runs": len(direct),
                "method": "+".join(sorted(methods)),
                "ours_s": ours_s, "ours_mean_s": ours_mean,
                "frame_set_s": fs_s, "frame_set_mean_s": fs_mean,
                "nla_bake_s": nla_s, "nla_bake_mean_s": nla_mean,
                "speedup": nla_s / ours_s if ours_s else float("inf"),
                "speedup_of_frame_set": nla_s / fs_s if fs_s else None,
                "ours_ms_per_frame": 1000 * ours_s / args.frames,
                "nla_bake_ms_per_frame": 1000 * nla_s / args.frames,
                "ours_keys": our_keys, "nla_bake_keys": peer_keys,
            })
    finally:
        bpy.ops.wm.read_homefile(use_empty=True)
    if rows:
        print(table(rows))
    return rows


def table(rows):
    """The rows as a Markdown table (medians; means in brackets; frame_set only where it was measured)."""

    def both(median, mean):
        return "-" if median is None else f"{median:.2f} ({mean:.2f})"

    lines = [f"bpy {bpy.app.version_string}, {os.cpu_count()} cores, {rows[0]['frames'] if rows else 0} frames; "
             "seconds: median (mean) of the runs; speedup = nla.bake median / ours median", "",
             "| rigs | legs | runs | ours (direct) s | ours frame_set s | nla.bake s | speedup | frame_set speedup "
             "| ours per frame | our keys | nla.bake keys |", "|" + "---|" * 11]
    for r in rows:
        fs_speedup = "-" if r["speedup_of_frame_set"] is None else f"{r['speedup_of_frame_set']:.2f}x"
        lines.append(
            f"| {r['rigs']} | {r['legs']} | {r['runs']} | {both(r['ours_s'], r['ours_mean_s'])} "
            f"| {both(r['frame_set_s'], r['frame_set_mean_s'])} | {both(r['nla_bake_s'], r['nla_bake_mean_s'])} "
            f"| {r['speedup']:.2f}x | {fs_speedup} | {r['ours_ms_per_frame']:.2f} ms | {r['ours_keys']} "
            f"| {r['nla_bake_keys']} |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
    sys.stdout.flush()
    os._exit(0)  # bpy 4.x can crash or hang at interpreter exit after registering the add-on
