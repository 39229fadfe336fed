"""The demo: build the hexapod sample scene, walk and bake it, and write pictures and a report.

    python -m procedural_legs demo --output DIR [--frames N]
    python -m procedural_legs.demo --output DIR [--frames N]      (the same, without the subcommand)

Run it with Blender's Python (the ``bpy`` module, see ``scripts/demo.sh``) from the checkout: it needs
the sample scene scripts in ``sample_scenes/`` and matplotlib (a development dependency). No display is
needed. DIR receives:

- ``hexapod_gait.png``: the gait diagram (footfall chart: per leg, the frames its foot is on the ground);
- ``footfall_patterns.png``: the textbook footfall patterns of the gaits for four and two legs (walk, trot, pace,
  rotary gallop, biped walk), from the phases and duty factors the walker uses;
- ``hexapod_over_time.png``: legs in the air, static stability margin and body height over time;
- ``hexapod_frame_NNNN.png``: a few frames rendered with Cycles on the CPU, and ``hexapod_frames.png``,
  a contact sheet of them;
- ``climbing_spider_gait.png`` and ``climbing_spider_frame_NNNN.png``: the climbing spider sample's gait diagram
  (floor, wall, ceiling, far wall, floor) and a frame of it rendered on the ceiling;
- ``report.txt`` (and ``report.json``): foot slide, penetration, steps, stability margin, timings;
- ``hexapod_walk.blend``: the scene with the walk baked into an action.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SAMPLES = REPO / "sample_scenes"

# The sample scenes' walks must meet these (the issue's acceptance thresholds), metres.
MAX_SLIDE = 1e-3
MAX_PENETRATION = 1e-3


# ---------------------------------------------------------------------------------------------- scenes


def load_sample(name):
    """The module of ``sample_scenes/<name>.py`` (each has ``build()`` returning a scenery.SampleScene)."""
    path = SAMPLES / f"{name}.py"
    if not path.exists():
        raise FileNotFoundError(f"no sample scene script {path} (the demo runs from a checkout)")
    spec = importlib.util.spec_from_file_location(f"procedural_legs_sample_{name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def build_sample(name, **options):
    """Start from an empty file and build sample scene ``name``; returns its SampleScene."""
    import bpy

    from .blender import scenery

    scenery.ensure_registered()
    bpy.ops.wm.read_homefile(use_empty=True)
    return load_sample(name).build(**options)


# ------------------------------------------------------------------------------------------------ walk


@dataclass
class WalkRecord:
    """A simulated walk: one core WalkerState per frame, and what is needed to read it."""

    frames: np.ndarray  # (F,) frame numbers
    states: list
    config: object  # core WalkerConfig
    leg_names: tuple
    fps: float
    seconds: float  # time spent simulating
    height_at: object = None  # xy (N,2) -> ground height (N,), NaN/-inf where none
    extra: dict = field(default_factory=dict)

    @property
    def contacts(self):
        return np.array([state.progress >= 1.0 for state in self.states])

    def body_heights(self):
        """(body z, ground z under it) per frame, world metres; the body point is the centre of the hips."""
        hips = np.asarray(self.config.hips, dtype=np.float64).mean(axis=0)
        points = np.array([state.body_matrix[:3, :3] @ hips + state.body_matrix[:3, 3] for state in self.states])
        if self.height_at is None:
            return points[:, 2], None
        ground = np.asarray(self.height_at(points[:, :2]), dtype=np.float64)
        return points[:, 2], np.where(np.isfinite(ground), ground, np.nan)


class GroundHeight:
    """``height_at(xy)`` of a rig's environment: straight-down casts through the add-on's ground BVH."""

    def __init__(self, obj, depsgraph, top=50.0):
        from .blender import ground

        _signature, self.ground = ground.ground_for(obj, depsgraph)
        self.top = top

    def __call__(self, xy):
        xy = np.atleast_2d(np.asarray(xy, dtype=np.float64))
        origins = np.column_stack([xy, np.full(len(xy), self.top)])
        hit, points, _normals = self.ground.raw(origins, np.array([[0.0, 0.0, -1.0]]), 2 * self.top)
        return np.where(hit, points[:, 2], -np.inf)

    height_at = __call__


def simulate_rig(obj, scene, frame_start, frame_end):
    """(config, states) of ``obj``'s walk over the frames, exactly as the live preview computes it
    (``walk_setup.Walk``: the settings, the body's keyframes, the environment's ground)."""
    import bpy

    from .blender import range_walk, walk_setup

    walk = walk_setup.Walk(obj)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    frames = range_walk.simulate_range(obj, scene, depsgraph, frame_start, frame_end, walk=walk)
    return walk.setup.config, [state for _frame, state in frames]


def record_walk(obj, scene=None, frame_start=None, frame_end=None):
    """Simulate ``obj``'s walk over the scene's frame range (or the given one); returns a WalkRecord."""
    import bpy

    scene = scene or bpy.context.scene
    frame_start = scene.frame_start if frame_start is None else frame_start
    frame_end = scene.frame_end if frame_end is None else frame_end
    started = time.perf_counter()
    config, states = simulate_rig(obj, scene, frame_start, frame_end)
    seconds = time.perf_counter() - started
    scene.frame_set(frame_start)
    height = GroundHeight(obj, bpy.context.evaluated_depsgraph_get())
    return WalkRecord(np.arange(frame_start, frame_end + 1), states, config, tuple(config.names),
                      scene.render.fps / scene.render.fps_base, seconds, height)


def measure(record):
    """``core.metrics.measure`` of a record plus the checks the sample scenes must pass."""
    from .core import metrics

    result = metrics.measure(record.states, record.config, record.height_at)
    return result, result.summary()


def steps_while_standing(record, standing, settle):
    """Lifts counted in each standing range (after ``settle`` frames for the feet to catch up, except in
    a range the walk starts with: feet start at rest)."""
    out = []
    index = {int(f): i for i, f in enumerate(record.frames)}
    for first, last in standing:
        a, b = (first if first <= record.frames[0] else first + settle), last
        if a > b or a not in index or b not in index:
            continue
        steps = record.states[index[b]].steps - record.states[index[a]].steps
        out.append(((a, b), int(np.sum(steps))))
    return out


# --------------------------------------------------------------------------------------------- pictures


def render_frames(scene, frames, directory, prefix, *, width=320, height=180, samples=8):
    """Render ``frames`` with tiny, quick CPU Cycles settings into ``directory``; returns the PNG paths."""
    import bpy

    from .blender import scenery

    scenery.quick_cycles(scene, width=width, height=height, samples=samples)
    paths = []
    for frame in frames:
        scene.frame_set(int(frame))
        path = Path(directory) / f"{prefix}_frame_{int(frame):04d}.png"
        scene.render.filepath = str(path)
        bpy.ops.render.render(write_still=True, scene=scene.name)
        paths.append(path)
    return paths


# ------------------------------------------------------------------------------------------------- run


def run(output, *, frames=None, renders=4, width=320, height=180, samples=8, bake=True, log=print):
    """The whole demo; returns the report as a dict (also written to DIR/report.json and report.txt)."""
    import bpy

    from . import plots
    from .blender import scenery

    output = Path(output).resolve()
    output.mkdir(parents=True, exist_ok=True)
    timings = {}
    started = time.perf_counter()
    sample = build_sample("hexapod_robot")
    scene = bpy.context.scene
    obj = bpy.data.objects[sample.rig]
    if frames:
        scene.frame_end = min(scene.frame_end, scene.frame_start + int(frames) - 1)
    timings["build scene"] = time.perf_counter() - started
    log(f"built the hexapod scene: frames {scene.frame_start}-{scene.frame_end}")

    record = record_walk(obj, scene)
    timings["simulate"] = record.seconds
    walk_metrics, summary = measure(record)
    standing = steps_while_standing(record, sample.standing, sample.settle)
    log(f"simulated {len(record.states)} frames in {record.seconds:.2f} s")

    bake_result = None
    if bake:
        t = time.perf_counter()
        bake_result = bake_walk(obj, scene)
        timings["bake"] = time.perf_counter() - t
        log(f"baked in {timings['bake']:.2f} s" if bake_result else "bake not available: skipped")

    t = time.perf_counter()
    order = leg_order(record.leg_names)
    gait_png = plots.gait_diagram(record.contacts[:, order], output / "hexapod_gait.png",
                                  leg_names=[record.leg_names[i] for i in order],
                                  frames=record.frames, fps=record.fps, title="Hexapod robot: gait diagram")
    body_z, ground_z = record.body_heights()
    time_png = plots.time_plot(walk_metrics.airborne, walk_metrics.stability, body_z, output / "hexapod_over_time.png",
                               frames=record.frames, legs=len(record.leg_names), fps=record.fps, ground_height=ground_z,
                               title="Hexapod robot: legs in the air, stability, body height")
    gaits_png = plots.footfall_patterns(textbook_gaits(), output / "footfall_patterns.png",
                                        title="Gaits of four and two legs (phases and duty factors after Hildebrand)")
    timings["plots"] = time.perf_counter() - t

    t = time.perf_counter()
    picked = pick_render_frames(record, sample, renders)
    images = render_frames(scene, picked, output, "hexapod", width=width, height=height, samples=samples)
    sheet = None
    if len(images) > 1:
        sheet = plots.contact_sheet(images, output / "hexapod_frames.png", labels=[f"frame {f}" for f in picked],
                                    columns=2)
    timings["render"] = time.perf_counter() - t
    log(f"rendered {len(images)} frames in {timings['render']:.1f} s")

    scene.frame_set(scene.frame_start)
    blend = output / "hexapod_walk.blend"
    scenery.save_blend(blend)
    frame_range = [int(scene.frame_start), int(scene.frame_end)]

    t = time.perf_counter()
    dog_png, dog_trot = dog_gait(output)  # (opens the dog's file: the hexapod's scene is gone)
    timings["dog gait"] = time.perf_counter() - t
    log(f"the dog sample trots over frames {dog_trot[0]}-{dog_trot[1]}" if dog_trot else "the dog sample never trots")
    t = time.perf_counter()
    climb_pngs = climbing_pictures(output, renders=min(renders, 1), width=width, height=height, samples=samples)
    timings["climbing spider"] = time.perf_counter() - t
    log(f"the climbing spider: {', '.join(p.name for p in climb_pngs)}")
    timings["total"] = time.perf_counter() - started

    report = {
        "scene": sample.description,
        "frames": frame_range,
        "legs": len(record.leg_names),
        "metrics": summary,
        "steps_per_leg": dict(zip(record.leg_names, walk_metrics.steps.tolist(), strict=True)),
        "steps_while_standing": [{"frames": list(r), "steps": s} for r, s in standing],
        "bake": bake_result,
        "timings_s": timings,
        "simulate_ms_per_frame": 1000 * record.seconds / max(1, len(record.states)),
        "dog_trot_frames": list(dog_trot) if dog_trot else None,
        "files": [p.name for p in [gait_png, gaits_png, time_png, *images, *( [sheet] if sheet else []), blend,
                                   dog_png, *climb_pngs]],
    }
    (output / "report.json").write_text(json.dumps(report, indent=2, default=float))
    (output / "report.txt").write_text(format_report(report))
    log(format_report(report))
    return report


def dog_gait(output):
    """The dog sample's gait diagram (``dog_gait.png``: sample_scenes/dog.blend opened, its walk simulated as the
    preview walks it: a walk, a turn in place, a trot, standing) and the first and last frame it trots (None:
    never). Opens the file: run it after the demo's own scene is saved."""
    import bpy

    from . import plots

    bpy.ops.wm.open_mainfile(filepath=str(SAMPLES / "dog.blend"))
    obj = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    record = record_walk(obj)
    trot = record.frames[[bool(s.fast) for s in record.states]]
    span = (int(trot[0]), int(trot[-1])) if len(trot) else None
    order = leg_order(record.leg_names)
    title = "Dog: walk, turn" + (f", trot {span[0]}-{span[1]}" if span else "")
    path = plots.gait_diagram(record.contacts[:, order], output / "dog_gait.png",
                              leg_names=[record.leg_names[i] for i in order], frames=record.frames, fps=record.fps,
                              title=title)
    return path, span


def climbing_pictures(output, *, renders=1, width=320, height=180, samples=8):
    """The climbing spider sample (built from its script: the scene before is gone): its gait diagram
    (``climbing_spider_gait.png``) and ``renders`` frames rendered while it walks on the ceiling, seen through the
    room's open side. Returns the PNG paths."""
    from . import plots

    sample = build_sample("climbing_spider")
    import bpy

    scene = bpy.context.scene
    obj = bpy.data.objects[sample.rig]
    record = record_walk(obj, scene)
    order = leg_order(record.leg_names)
    paths = [plots.gait_diagram(record.contacts[:, order], Path(output) / "climbing_spider_gait.png",
                                leg_names=[record.leg_names[i] for i in order], frames=record.frames, fps=record.fps,
                                title="Climbing spider: box, wall, ceiling, wall, floor")]
    if renders > 0:
        up = np.array([s.body_matrix[:3, 2] for s in record.states])
        ceiling = record.frames[up[:, 2] < -0.99]
        picks = [int(ceiling[len(ceiling) * (k + 1) // (renders + 1)]) for k in range(renders)] if len(ceiling) else []
        paths += render_frames(scene, picks, output, "climbing_spider", width=width, height=height, samples=samples)
    return paths


GAIT_TITLES = {"WALK": "walk (lateral sequence)", "TROT": "trot (diagonal pairs)", "PACE": "pace (lateral pairs)",
               "GALLOP": "rotary gallop", "BIPED_WALK": "biped walk"}


def textbook_gaits(samples=100):
    """The animal gaits' footfall patterns over one cycle as ``plots.footfall_patterns`` takes them, from the
    phases and duty factors the walker uses (``core.gait``) on a four-legged and a two-legged layout."""
    from .core import gait

    quadruped = np.array([[-0.15, -0.4, 0.0], [-0.15, 0.4, 0.0], [0.15, -0.4, 0.0], [0.15, 0.4, 0.0]])
    biped = np.array([[-0.1, 0.0, 0.0], [0.1, 0.0, 0.0]])
    phase = np.arange(samples) / samples
    out = []
    for mode, title in GAIT_TITLES.items():
        rest, names = (biped, ["left", "right"]) if mode == "BIPED_WALK" else (
            quadruped, ["left hind", "left fore", "right hind", "right fore"])
        offsets = gait.default_phase_offsets(mode, rest)
        duty = gait.default_duty(mode, rest)
        stance = np.mod(phase[:, None] - offsets[None, :], 1.0) >= 1.0 - duty
        out.append((f"{title}: duty factor {duty:.2f}", names, stance))
    return out


def leg_order(names):
    """Indices of legs named like L1/R1 ordered left side front to back, then right side (the usual
    order of a gait diagram); other names keep their order, after those."""
    import re

    def key(index):
        match = re.fullmatch(r"([LR])(\d+)", names[index])
        return (0, match.group(1), int(match.group(2))) if match else (1, "", index)

    return sorted(range(len(names)), key=key)


def pick_render_frames(record, sample, count):
    """``count`` frames spread over the walk (the boxes, the turn, the wall), for renders."""
    if count <= 0:
        return []
    walking = [f for a, b in sample.walking for f in range(a, b + 1) if record.frames[0] <= f <= record.frames[-1]]
    pool = walking or list(record.frames)
    picks = np.linspace(0, len(pool) - 1, count + 2)[1:-1] if len(pool) > count else np.arange(len(pool))
    return sorted({int(pool[int(round(i))]) for i in picks})


def bake_walk(obj, scene):
    """Bake through the add-on's bake (a new action); returns a summary dict, or None without a bake."""
    try:
        from .blender import bake
    except ImportError:
        return None
    result = bake.bake(obj, scene.frame_start, scene.frame_end, scene=scene, verify=True)
    return {
        "action": result.action_name, "keys": int(result.keys), "fcurves": int(result.fcurves),
        "max_foot_error_m": float(result.max_foot_error), "verified": bool(result.verified),
    }


def format_report(report):
    m = report["metrics"]
    t = report["timings_s"]
    lines = [
        "Procedural Legs demo: " + report["scene"],
        f"frames {report['frames'][0]}-{report['frames'][1]}, {report['legs']} legs",
        "",
        "Feet",
        f"  planted foot slide, max          {m['slide_max'] * 1000:.4f} mm",
        f"  penetration below ground, max    {m['penetration_max'] * 1000:.4f} mm",
        f"  landing height error, max        {m['landing_error_max'] * 1000:.4f} mm",
        f"  steps                            {m['steps_total']} ({m['steps_min']}-{m['steps_max']} per leg)",
        f"  legs in the air                  mean {m['airborne_mean']:.2f}, max {m['airborne_max']}, "
        f"all up on {m['all_legs_up_frames']} frames",
    ]
    for entry in report["steps_while_standing"]:
        a, b = entry["frames"]
        lines.append(f"  steps while standing (frames {a}-{b})  {entry['steps']}")
    lines += [
        "Stability (body centre inside the support polygon of the planted feet)",
        f"  margin min {m['stability_min'] * 1000:.1f} mm, mean {m['stability_mean'] * 1000:.1f} mm, "
        f"frames outside {m['unstable_frames']}",
        "Legs",
        f"  segment length error, max        {m['segment_error_max']:.2e} m",
        f"  foot-to-target distance, max     {m['reach_error_max'] * 1000:.3f} mm",
    ]
    bake = report.get("bake")
    if bake:
        check = (f"baked feet within {bake['max_foot_error_m'] * 1000:.4f} mm of the preview" if bake["verified"]
                 else "not checked against the preview")
        lines += ["Bake", f"  action {bake['action']}: {bake['fcurves']} F-curves, {bake['keys']} keys; {check}"]
    else:
        lines += ["Bake", "  not run"]
    lines += ["Timings"]
    lines += [f"  {name:<32} {seconds:8.2f} s" for name, seconds in t.items()]
    lines.append(f"  {'simulation per frame':<32} {report['simulate_ms_per_frame']:8.2f} ms")
    lines += ["Files", *[f"  {name}" for name in report["files"]]]
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------------------ command line


def add_arguments(parser):
    """The demo's options, for ``python -m procedural_legs demo`` and ``python -m procedural_legs.demo``."""
    parser.add_argument("--output", "-o", default="demo_output", help="folder for the pictures, report and .blend "
                        "(created; default: %(default)s)")
    parser.add_argument("--frames", type=int, default=None, help="walk only the first N frames (default: all)")
    parser.add_argument("--renders", type=int, default=4, help="how many frames to render (default: %(default)s)")
    parser.add_argument("--samples", type=int, default=8, help="Cycles samples per pixel (default: %(default)s)")
    parser.add_argument("--resolution", default="320x180", help="render size WxH (default: %(default)s)")
    parser.add_argument("--no-bake", action="store_true", help="skip the bake (faster; the .blend keeps live preview)")
    return parser


def add_parser(commands):
    """The ``demo`` subcommand of ``python -m procedural_legs`` (``commands``: its argparse subparsers)."""
    parser = commands.add_parser(
        "demo", help="build the hexapod sample scene, walk and bake it, write pictures and a report",
        description=__doc__.split("\n\n")[0] + " Writes a gait diagram, a time plot, rendered frames, a report "
        "and the baked .blend into --output. Needs the bpy module, matplotlib and the checkout's sample_scenes/.",
    )
    add_arguments(parser)
    parser.set_defaults(run=run_from_args)
    return parser


def run_from_args(args):
    """Run the demo from parsed arguments; returns a process exit status."""
    try:
        width, height = (int(v) for v in args.resolution.lower().split("x"))
    except ValueError:
        print(f"demo: --resolution must look like 320x180, not {args.resolution!r}", file=sys.stderr)
        return 2
    if args.frames is not None and args.frames < 2:
        print("demo: --frames must be at least 2", file=sys.stderr)
        return 2
    run(args.output, frames=args.frames, renders=args.renders, width=width, height=height, samples=args.samples,
        bake=not args.no_bake)
    return 0


def main(argv=None):
    parser = add_arguments(argparse.ArgumentParser(prog="python -m procedural_legs demo", description=__doc__
                                                   .split("\n\n")[0]))
    status = run_from_args(parser.parse_args(argv))
    sys.stdout.flush()
    return status


if __name__ == "__main__":
    import os

    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)  # bpy 4.x can crash or hang while the interpreter shuts down
