"""Bake benchmark: our bake against ``bpy.ops.nla.bake`` of the same legs posed by Blender's IK, same run.

For 1 hexapod and for 100 hexapods (600 legs), over 1000 frames:

* ours: ``bake.bake_many`` (what the CLI runs: one pass over the frames walks every rig) of the rigs
  walking by the preview walk at 0.6 m/s over a ground plane: the walk is simulated, raycast and
  solved on every frame, then keyed with foreach_set;
* preview playback: the same frames played with live preview on and nothing keyed (the walk's own
  cost, which the bake cannot go below since it replays the preview); ours minus this is the bake's
  overhead (reading channels and feet, building and assigning the action);
* peer: the same armatures with an IK constraint (chain of 3) on every foot bone toward an empty whose
  location is keyframed (a stepping pattern), baked with ``bpy.ops.nla.bake(visual_keying=True,
  bake_types={'POSE'})``, Blender's own "Bake Action".

Run: ``$(scripts/env.sh blender-5.0)/bin/python benchmarks/bench_bake.py [--frames N] [--rigs 1 100]``.
``main()`` returns the rows (dicts) it prints. A benchmark, not a test: nothing is asserted.
"""

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="procedural_legs_bench_"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import bpy  # noqa: E402

import procedural_legs  # noqa: E402
from procedural_legs.blender import bake, creatures, ops  # noqa: E402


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


def ours(count, frames):
    rigs = _hexapods(count, frames)
    for obj, legs in rigs:
        for leg in legs:
            ops.add_leg(obj, leg.bones[-1], len(leg.bones))
        obj.procedural_legs.preview_velocity = (0.0, 0.6, 0.0)
        obj.procedural_legs.preview_walk = True
    # What the live preview alone costs over the same frames (the walk the bake replays), all rigs
    # walking at once as the bake runs them: the bake's own overhead is the difference.
    scene = bpy.context.scene
    start = time.perf_counter()
    for obj, _ in rigs:
        obj.procedural_legs.live_preview = True
    for frame in range(1, frames + 1):
        scene.frame_set(frame)
    for obj, _ in rigs:
        obj.procedural_legs.live_preview = False
    playback = time.perf_counter() - start
    start = time.perf_counter()
    results = bake.bake_many([obj for obj, _ in rigs], 1, frames)
    seconds = time.perf_counter() - start
    keys = sum(r.keys for r in results)
    return seconds, keys, playback


def peer(count, frames):
    rigs = _hexapods(count, frames)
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
    keys = 0
    from procedural_legs.blender import action_api

    for obj, _ in rigs:
        keys += sum(len(fc.keyframe_points) for fc in action_api.fcurves(action_api.assigned(obj)))
    return seconds, keys


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1000)
    parser.add_argument("--rigs", type=int, nargs="+", default=[1, 100])
    args = parser.parse_args(argv)
    procedural_legs.register()
    rows = []
    try:
        for count in args.rigs:
            our_seconds, our_keys, playback = ours(count, args.frames)
            peer_seconds, peer_keys = peer(count, args.frames)
            rows.append({
                "rigs": count, "legs": 6 * count, "frames": args.frames,
                "ours_s": our_seconds, "ours_keys": our_keys, "preview_playback_s": playback,
                "nla_bake_s": peer_seconds, "nla_bake_keys": peer_keys,
                "speedup": peer_seconds / our_seconds if our_seconds else float("inf"),
                "ours_ms_per_frame": 1000 * our_seconds / args.frames,
                "nla_bake_ms_per_frame": 1000 * peer_seconds / args.frames,
            })
    finally:
        bpy.ops.wm.read_homefile(use_empty=True)
    print(f"bpy {bpy.app.version_string}, {os.cpu_count()} cores, {args.frames} frames")
    print(f"{'rigs':>5} {'legs':>5} {'ours s':>9} {'nla.bake s':>11} {'speedup':>8} {'ours/frame':>11} "
          f"{'nla/frame':>10} {'preview play s':>15} {'bake overhead s':>16} {'our keys':>10} {'nla keys':>10}")
    for r in rows:
        print(f"{r['rigs']:>5} {r['legs']:>5} {r['ours_s']:>9.2f} {r['nla_bake_s']:>11.2f} {r['speedup']:>7.2f}x "
              f"{r['ours_ms_per_frame']:>9.2f}ms {r['nla_bake_ms_per_frame']:>8.2f}ms {r['preview_playback_s']:>15.2f} "
              f"{r['ours_s'] - r['preview_playback_s']:>16.2f} {r['ours_keys']:>10} {r['nla_bake_keys']:>10}")
    return rows


if __name__ == "__main__":
    main()
    sys.stdout.flush()
    os._exit(0)  # bpy 4.2 can crash at interpreter exit after registering the add-on
