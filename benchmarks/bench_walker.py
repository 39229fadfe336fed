"""Per-frame cost of ``walker.step`` for 1, 10 and 100 hexapods (6, 60, 600 legs).

Run: ``python benchmarks/bench_walker.py`` from the repository root (prints a markdown table);
``main()`` returns the rows. Each case walks straight at 0.3 m/s on flat ground and on rolling noise
ground; the 10 and 100 hexapod cases are one WalkerConfig whose legs are 10 or 100 hexapods side by side
under one shared body (the neighbour table keeps each hexapod's own legs as neighbours, support checks
off). Times are medians of per-frame wall-clock times after a warm-up, on this machine.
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


def _case(count: int, ground, frames: int, warmup: int = 30, gait: str = "ADAPTIVE") -> dict:
    cfg = rigs.hexapod(gait) if count == 1 else rigs.many_hexapods(count, gait=gait)
    mats = rigs.terrain_following(rigs.straight_path(frames + warmup, 0.3, DT), ground.height_at)
    v, w = walker.velocities(mats, DT)
    state = walker.init_state(cfg, mats[0], ground)
    times = []
    lifts = 0
    for i in range(1, len(mats)):
        t0 = time.perf_counter()
        new = walker.step(cfg, state, walker.BodyInput(mats[i], v[i], w[i]), DT, ground)
        t1 = time.perf_counter()
        if i > warmup:
            times.append(t1 - t0)
            lifts += int((new.steps - state.steps).sum())
        state = new
    ms = float(np.median(times)) * 1e3
    return {"hexapods": count, "legs": cfg.legs, "ground": getattr(ground, "name", "?"), "gait": gait,
            "ms_per_frame": ms, "ms_per_leg": ms / cfg.legs, "mean_ms": float(np.mean(times)) * 1e3,
            "lifts_per_frame": lifts / len(times), "bytes_per_leg": state.bytes_per_leg}


def main(frames: int | None = None) -> list[dict]:
    rows = []
    for ground in (terrain.flat(), terrain.noise(0.06, 1.5, seed=2)):
        for count, n in ((1, 300), (10, 200), (100, 60)):
            rows.append(_case(count, ground, frames or n))
    rows.append(_case(1, terrain.flat(), frames or 300, gait="TRIPOD"))
    return rows


def table(rows: list[dict]) -> str:
    out = ["| legs | ground | gait | ms/frame (median) | ms per leg | mean ms/frame | lifts/frame |",
           "|---:|---|---|---:|---:|---:|---:|"]
    for r in rows:
        out.append(f"| {r['legs']} | {r['ground']} | {r['gait']} | {r['ms_per_frame']:.3f} | "
                   f"{r['ms_per_leg']:.4f} | {r['mean_ms']:.3f} | {r['lifts_per_frame']:.2f} |")
    return "\n".join(out)


if __name__ == "__main__":
    t = time.perf_counter()
    result = main()
    print(table(result))
    print(f"\nstate: {result[0]['bytes_per_leg']:.0f} bytes per 3-bone leg; total run {time.perf_counter() - t:.1f} s")
