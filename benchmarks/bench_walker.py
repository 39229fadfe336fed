"""Per-frame cost of ``walker.step`` for 1, 10 and 100 hexapods (6, 60, 600 legs), and of 100 separate hexapod
rigs stepped one by one (``step`` per rig, as the live preview did) against ``walker.step_many``. Run:
``python benchmarks/bench_walker.py`` from the repository root (prints markdown tables); ``main()`` returns
the rows (``rigs`` rows: ``kind`` "merged" / "one_by_one" / "step_many", the last two with ``ratio`` =
one-by-one time / this row's time, measured on the same frames in the same run). Each case walks straight at
0.3 m/s on flat ground and on rolling noise ground; the 10 and 100 hexapod "merged" cases are one WalkerConfig
whose legs are 10 or 100 hexapods side by side under one shared body (the neighbour table keeps each hexapod's
own legs as neighbours, support checks off). The 100-rig cases are 100 ordinary hexapod configs with their own
bodies, paths (speeds 0.25-0.35 m/s) and states, all on one ground object, with the IK and without
(``solve=False``, as the direct bake steps). ``merged`` rows with ``solve=False`` step without IK
(``walker.step(..., solve=False)``); the ``solve_later`` rows walk 1000 frames of one hexapod that way and
then solve all the chains in one ``walker.solve_joints`` call: their per-frame times include that call's
share, and ``ratio`` is the ``solve=True`` walk's time over it (the same frames, same run). The ``float path``
/ ``numpy path`` rows walk 1000 frames of one hexapod on noise ground through ``step``'s single-rig driver
(``_step_small``) and through the batch driver (``walker._SMALL_LEGS = 0``: ``_step_batch`` with one rig),
``ratio`` = the numpy path's mean time over this row's. Times are medians (and means) of per-frame wall-clock
times after a warm-up, on this machine.

Rays: one hexapod walks 1000 frames at 0.3 m/s and at 0.9 m/s (30 m in 1000 frames at 30 fps) over flat
ground, the rolling noise ground and stairs (0.06 m steps every 0.4 m: the foothold search's fallbacks),
its ground wrapped in a counter (``CountingGround``); the table prints rays per frame per leg, rays per
lift and ground calls per frame.
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tests", "core"))

import rigs  # noqa: E402  (the hexapod used by the walk tests)

from procedural_legs.core import terrain, walker  # noqa: E402

DT = 1 / 30


class CountingGround:
    """A ground that counts the rays (and calls) going through it to the wrapped ground."""

    def __init__(self, ground):
        self.ground = ground
        self.name = getattr(ground, "name", "?")
        self.height_at = ground.height_at
        self.rays = 0
        self.calls = 0

    def __call__(self, origins, directions, max_distance):
        self.rays += len(origins)
        self.calls += 1
        return self.ground(origins, directions, max_distance)


def _rays_case(ground, speed: float, frames: int = 1000) -> dict:
    """Rays cast by one hexapod walking ``frames`` frames at ``speed`` over ``ground`` (init_state's not counted)."""
    cfg = rigs.hexapod()
    mats = rigs.terrain_following(rigs.straight_path(frames + 1, speed, DT), ground.height_at)
    v, w = walker.velocities(mats, DT)
    counted = CountingGround(ground)
    state = start = walker.init_state(cfg, mats[0], counted)
    counted.rays = counted.calls = 0
    for i in range(1, len(mats)):
        state = walker.step(cfg, state, walker.BodyInput(mats[i], v[i], w[i]), DT, counted, solve=False)
    lifts = int((state.steps - start.steps).sum())
    return {"ground": counted.name, "speed": speed, "frames": frames, "legs": cfg.legs, "lifts": lifts,
            "rays_per_frame": counted.rays / frames, "rays_per_leg_frame": counted.rays / frames / cfg.legs,
            "rays_per_lift": counted.rays / max(lifts, 1), "calls_per_frame": counted.calls / frames}


def rays_table(rows: list[dict]) -> str:
    out = ["| ground | m/s | frames | lifts | rays per frame | rays per frame per leg | rays per lift | ground calls "
           "per frame |", "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        out.append(f"| {r['ground']} | {r['speed']:.1f} | {r['frames']} | {r['lifts']} | {r['rays_per_frame']:.2f} | "
                   f"{r['rays_per_leg_frame']:.3f} | {r['rays_per_lift']:.1f} | {r['calls_per_frame']:.2f} |")
    return "\n".join(out)


def rays_main(frames: int | None = None) -> list[dict]:
    grounds = (terrain.flat(), terrain.noise(0.06, 1.5, seed=2),
               terrain.steps(0.06, 0.4, direction=(0.0, 1.0), start=0.8, count=40))
    return [_rays_case(g, speed, frames or 1000) for speed in (0.3, 0.9) for g in grounds]


def _case(count: int, ground, frames: int, warmup: int = 30, gait: str = "ADAPTIVE", solve: bool = True) -> dict:
    cfg = rigs.hexapod(gait) if count == 1 else rigs.many_hexapods(count, gait=gait)
    mats = rigs.terrain_following(rigs.straight_path(frames + warmup, 0.3, DT), ground.height_at)
    v, w = walker.velocities(mats, DT)
    state = walker.init_state(cfg, mats[0], ground)
    times = []
    lifts = 0
    for i in range(1, len(mats)):
        t0 = time.perf_counter()
        new = walker.step(cfg, state, walker.BodyInput(mats[i], v[i], w[i]), DT, ground, solve=solve)
        t1 = time.perf_counter()
        if i > warmup:
            times.append(t1 - t0)
            lifts += int((new.steps - state.steps).sum())
        state = new
    ms = float(np.median(times)) * 1e3
    return {"kind": "merged" if solve else "merged, solve=False", "rigs": 1, "hexapods": count, "legs": cfg.legs,
            "ground": getattr(ground, "name", "?"), "gait": gait,
            "ms_per_frame": ms, "ms_per_leg": ms / cfg.legs, "mean_ms": float(np.mean(times)) * 1e3,
            "lifts_per_frame": lifts / len(times), "bytes_per_leg": state.bytes_per_leg}


def _rigs_case(count: int, ground, frames: int, warmup: int = 20, solve: bool = True) -> list[dict]:
    """``count`` separate hexapods: ``step`` per rig vs ``step_many`` (one WalkerBatch), same frames (``solve``:
    with the IK, or without as the direct bake and the preview's block ahead step)."""
    cfgs = [rigs.hexapod() for _ in range(count)]
    paths = [rigs.terrain_following(rigs.straight_path(frames + warmup, 0.25 + 0.1 * r / max(count - 1, 1), DT,
                                                       start=(2.0 * r, 0.05 * r)), ground.height_at)
             for r in range(count)]
    vel = [walker.velocities(p, DT) for p in paths]
    one = [walker.init_state(c, p[0], ground) for c, p in zip(cfgs, paths, strict=True)]
    many = list(one)
    batch = walker.WalkerBatch(cfgs)
    t_one, t_many = [], []
    lifts = 0
    for i in range(1, frames + warmup):
        inputs = [walker.BodyInput(p[i], v[i], w[i]) for p, (v, w) in zip(paths, vel, strict=True)]
        t0 = time.perf_counter()
        new = [walker.step(c, s, x, DT, ground, solve=solve) for c, s, x in zip(cfgs, one, inputs, strict=True)]
        t1 = time.perf_counter()
        new_many = walker.step_many(batch, many, inputs, DT, ground, solve=solve)
        t2 = time.perf_counter()
        if i > warmup:
            t_one.append(t1 - t0)
            t_many.append(t2 - t1)
            lifts += sum(int((b.steps - a.steps).sum()) for a, b in zip(many, new_many, strict=True))
        one, many = new, new_many
    same = all(a.feet.tobytes() == b.feet.tobytes() for a, b in zip(one, many, strict=True))
    base = float(np.median(t_one)) * 1e3
    rows = []
    for kind, times in (("one_by_one", t_one), ("step_many", t_many)):
        ms = float(np.median(times)) * 1e3
        rows.append({"kind": kind if solve else f"{kind}, solve=False", "rigs": count, "hexapods": count,
                     "legs": 6 * count, "ground": getattr(ground, "name", "?"), "gait": "ADAPTIVE", "ms_per_frame": ms,
                     "ms_per_leg": ms / (6 * count), "mean_ms": float(np.mean(times)) * 1e3,
                     "lifts_per_frame": lifts / len(times), "ratio": base / ms, "same_feet": same,
                     "bytes_per_leg": many[0].bytes_per_leg})
    return rows


def _solve_later_case(ground, frames: int = 1000, warmup: int = 30) -> list[dict]:
    """One hexapod, ``frames`` frames: step(solve=True) per frame vs step(solve=False) + one solve_joints."""
    cfg = rigs.hexapod()
    mats = rigs.terrain_following(rigs.straight_path(frames + warmup + 1, 0.3, DT), ground.height_at)
    v, w = walker.velocities(mats, DT)
    inputs = [walker.BodyInput(mats[i], v[i], w[i]) for i in range(len(mats))]
    start = walker.init_state(cfg, mats[0], ground)
    for i in range(1, warmup + 1):
        start = walker.step(cfg, start, inputs[i], DT, ground)
    times = {}
    walked = {}
    for solve in (True, False):
        state, ts, states = start, [], []
        for i in range(warmup + 1, len(mats)):
            t0 = time.perf_counter()
            state = walker.step(cfg, state, inputs[i], DT, ground, solve=solve)
            ts.append(time.perf_counter() - t0)
            states.append(state)
        times[solve], walked[solve] = np.array(ts), states
    t0 = time.perf_counter()
    solved = walker.solve_joints([cfg] * len(walked[False]), walked[False])
    batch = time.perf_counter() - t0
    err = max(float(np.abs(j - s.joints).max()) for (j, _), s in zip(solved, walked[True], strict=True))
    lifts = int((walked[True][-1].steps - walked[True][0].steps).sum()) / frames
    rows = []
    base_mean = float(np.mean(times[True])) * 1e3
    for kind, ts, extra in (("solve_later: step(solve=True)", times[True], 0.0),
                            ("solve_later: step(solve=False) + solve_joints", times[False], batch / frames)):
        mean = (float(np.mean(ts)) + extra) * 1e3
        rows.append({"kind": kind, "rigs": 1, "hexapods": 1, "legs": cfg.legs, "ground": getattr(ground, "name", "?"),
                     "gait": "ADAPTIVE", "ms_per_frame": (float(np.median(ts)) + extra) * 1e3,
                     "ms_per_leg": mean / cfg.legs, "mean_ms": mean, "lifts_per_frame": lifts,
                     "ratio": base_mean / mean, "solve_joints_ms": batch * 1e3, "joint_error": err,
                     "bytes_per_leg": walked[True][-1].bytes_per_leg})
    return rows


def _float_path_case(ground, frames: int = 1000, warmup: int = 30) -> list[dict]:
    """One hexapod, the same frames through ``step``'s Python-float path (the default for rigs of up to
    ``walker._SMALL_LEGS`` legs) and through the numpy path every rig took before it (``_SMALL_LEGS = 0``), with and
    without the IK; ``ratio`` = numpy path time / float path time (means)."""
    cfg = rigs.hexapod()
    mats = rigs.terrain_following(rigs.straight_path(frames + warmup + 1, 0.3, DT), ground.height_at)
    v, w = walker.velocities(mats, DT)
    inputs = [walker.BodyInput(mats[i], v[i], w[i]) for i in range(len(mats))]
    start = walker.init_state(cfg, mats[0], ground)
    rows = []
    small = walker._SMALL_LEGS
    for solve in (True, False):
        times = {}
        for path, legs in (("numpy path", 0), ("float path", small)):
            walker._SMALL_LEGS = legs
            try:
                state, ts = start, []
                for i in range(1, len(mats)):
                    t0 = time.perf_counter()
                    state = walker.step(cfg, state, inputs[i], DT, ground, solve=solve)
                    if i > warmup:
                        ts.append(time.perf_counter() - t0)
            finally:
                walker._SMALL_LEGS = small
            times[path] = np.array(ts)
        base = float(np.mean(times["numpy path"]))
        for path, ts in times.items():
            mean = float(np.mean(ts)) * 1e3
            rows.append({"kind": f"{path}, solve={solve}", "rigs": 1, "hexapods": 1, "legs": cfg.legs,
                         "ground": getattr(ground, "name", "?"), "gait": "ADAPTIVE",
                         "ms_per_frame": float(np.median(ts)) * 1e3, "ms_per_leg": mean / cfg.legs, "mean_ms": mean,
                         "lifts_per_frame": int(state.steps.sum() - start.steps.sum()) / frames,
                         "ratio": base / float(np.mean(ts)), "bytes_per_leg": state.bytes_per_leg})
    return rows


def main(frames: int | None = None) -> list[dict]:
    print(rays_table(rays_main(frames)))
    print()
    rows = []
    for ground in (terrain.flat(), terrain.noise(0.06, 1.5, seed=2)):
        for count, n in ((1, 300), (10, 200), (100, 60)):
            rows.append(_case(count, ground, frames or n))
        rows.append(_case(1, ground, frames or 300, solve=False))
    rows.append(_case(1, terrain.flat(), frames or 300, gait="TRIPOD"))
    rows.extend(_solve_later_case(terrain.noise(0.06, 1.5, seed=2), frames or 1000))
    rows.extend(_float_path_case(terrain.noise(0.06, 1.5, seed=2), frames or 1000))
    for ground in (terrain.flat(), terrain.noise(0.06, 1.5, seed=2)):
        rows.extend(_rigs_case(100, ground, frames or 60))
        rows.extend(_rigs_case(100, ground, frames or 60, solve=False))
    return rows


def table(rows: list[dict]) -> str:
    out = ["| case | rigs | legs | ground | gait | ms/frame (median) | ms per leg | mean ms/frame | lifts/frame "
           "| speed-up vs one by one (solve_later: vs solve=True; float/numpy path: vs the numpy path) |",
           "|---|---:|---:|---|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        ratio = f"{r['ratio']:.2f}x" if "ratio" in r else ""
        out.append(f"| {r['kind']} | {r['rigs']} | {r['legs']} | {r['ground']} | {r['gait']} | "
                   f"{r['ms_per_frame']:.3f} | {r['ms_per_leg']:.4f} | {r['mean_ms']:.3f} | "
                   f"{r['lifts_per_frame']:.2f} | {ratio} |")
    return "\n".join(out)


if __name__ == "__main__":
    t = time.perf_counter()
    result = main()
    print(table(result))
    later = [r for r in result if "solve_joints_ms" in r]
    if later:
        print(f"\nsolve_joints: {later[-1]['solve_joints_ms']:.1f} ms for all frames in one call; largest joint "
              f"difference to step(solve=True) {later[-1]['joint_error']:.1e} m")
    print(f"\nstate: {result[0]['bytes_per_leg']:.0f} bytes per 3-bone leg; total run {time.perf_counter() - t:.1f} s")
