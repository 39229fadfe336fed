"""Animal walks (issue 13's measurement): Blender's own Rigify metarigs walked as a new user would.

For each rig (``basic_quadruped``, ``wolf``, ``human``: ``addon_utils.enable("rigify")``, then
``bpy.ops.object.armature_<kind>_metarig_add()``) and each ground (``flat``: a plane at z = 0; ``noise``: a
rolling mesh terrain, ``terrain.noise(0.3, 3.0, seed)``, within +-0.3 m): Detect Legs with its defaults, the
ground collection as the environment, the armature object keyed to walk 4 m forward (Rigify's creatures face
-Y) in 160 frames (linear keys at constant height), then to stand for 100 frames; the live preview walks it
one ``frame_set`` per frame from frame 1. Measured on the whole foot of each leg: the tails of the leg's tip
bone and of every bone below it (its descendants), each against its height in the rest pose (``rest``: above the
floor the foot stands on at rest, its sole's lowest point, which the walk lays on the ground: z = 0 in the
armature for the Rigify quadruped, wolf and human; the cat's hind paws stand 3.2 mm above it, which had counted
as 3.2 mm of sink and widened every touch to 6.2 mm of rise; on the noise terrain the ground under the rest pose
is not that floor, and measuring against it had counted correctly planted feet as sunk or lifted by up to 20 mm):

* sink (mm): the most a point goes below its rest height above the ground under it (ground + rest - z);
* under (mm): the most a point goes below the ground itself;
* slide (mm): a point of the sole (a point the foot touches the ground with at rest: ``detect.foot_rest``'s
  sole, the lowest points within 3 % of the hip's height; a leg without foot bones: its tip) *touches* while it is
  within 3 mm of its rest height; the most a point moves horizontally during one touch, from where that touch
  began (a point higher up, a horse's fetlock 94 mm above its hoof's tip, touches nothing: it swings forward as
  the hoof rolls over its tip, and had counted as a 2.4 mm slide);
* pair up: frames on which both feet of a left/right pair (Detect Legs' pairs) touch nowhere (pair up walking:
  of the walking frames 1-160);
* < 2 down: walking frames (1-160) with fewer than two feet touching (one for a biped);
* walker: pair up, walker: < down: the same two counts from the walker's own states (a foot is up while it
  swings), whatever the pose shows (a planted foot its chain cannot reach hangs a few mm above the ground);
* stand (mm): the most any foot point moves over the last 50 standing frames;
* bones: the largest change of a leg bone's length (m).

The ground under a point is read from the environment mesh (a BVH ray cast, as
``scene_motion.environment_height``), the same surface the walk casts its rays at.
Run: ``$(scripts/env.sh blender-5.0)/bin/python benchmarks/animal_walks.py [--rigs ...] [--grounds flat noise]
[--seed N]``. ``main()`` returns the rows it prints. A measurement, not a test:
nothing is asserted.
"""

import argparse
import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="procedural_legs_bench_"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

import procedural_legs  # noqa: E402
from procedural_legs.blender import detect, ops, preview, scene_motion, scenery  # noqa: E402
from procedural_legs.core import terrain  # noqa: E402

RIGS = ("basic_quadruped", "wolf", "human")
OTHER_RIGS = ("horse", "cat", "bird", "basic_human")  # Rigify's other metarigs with legs (--rigs)
GROUNDS = ("flat", "noise")
WALK_FRAMES = 160
STAND_FRAMES = 100
DISTANCE = 4.0
TOUCH = 0.003  # m: a point within this of its rest height touches


def _scene(kind, ground, seed):
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 1 + WALK_FRAMES + STAND_FRAMES
    scene.render.fps = 24
    environment = scenery.new_collection("Environment")
    if ground == "flat":
        scenery.terrain("Ground", terrain.flat(0.0).height_at, size=(12.0, 12.0), resolution=12.0,
                        center=(0.0, -2.0), collection=environment)
    else:
        scenery.terrain("Ground", terrain.noise(0.3, 3.0, seed).height_at, size=(12.0, 12.0), resolution=0.05,
                        center=(0.0, -2.0), collection=environment)
    getattr(bpy.ops.object, f"armature_{kind}_metarig_add")()
    obj = bpy.context.object
    bpy.ops.object.mode_set(mode="OBJECT")
    detection, added, refused = ops.detect_legs(obj)
    settings = obj.procedural_legs
    settings.environment = environment
    frames = 1 + np.arange(WALK_FRAMES + STAND_FRAMES + 1)
    along = np.minimum(frames - 1, WALK_FRAMES) / WALK_FRAMES * DISTANCE
    locations = np.column_stack([np.zeros(len(frames)), -along, np.zeros(len(frames))])
    scene_motion.key_transforms(obj, frames, locations, np.zeros(len(frames)))
    return obj, environment, refused


def _sole(obj, leg, names):
    """(P,) whether each foot point bone's rest tail is a point of the leg's sole (``detect.foot_rest``; its
    lowest tail when none is) and the height of the foot's floor at rest (the sole's lowest point, which the walk
    lays on the ground); all points and the lowest tail for a leg without foot bones."""
    sole = detect.foot_rest(obj, leg.tip_bone, leg.chain_length, leg.foot_bones)[3]
    tails = np.array([tuple(obj.data.bones[n].tail_local) for n in names])
    if sole is None:
        return np.ones(len(names), dtype=bool), float(tails[:, 2].min())
    on = np.linalg.norm(tails[:, None] - sole[None], axis=-1).min(axis=1) < 1e-6
    return (on if on.any() else tails[:, 2] <= tails[:, 2].min()), float(sole[:, 2].min())


def _feet(obj):
    """Per leg: its name, its pair and side, the foot point bones (tip and descendants), its bones and which of
    the points are its sole."""
    feet = []
    for leg in obj.procedural_legs.legs:
        tip = obj.data.bones[leg.tip_bone]
        chain = [tip.name]
        while len(chain) < leg.chain_length and obj.data.bones[chain[-1]].parent is not None:
            chain.append(obj.data.bones[chain[-1]].parent.name)
        below = [b.name for b in tip.children_recursive]
        feet.append((leg.name, leg.group, leg.side, [tip.name] + below, chain + below,
                     _sole(obj, leg, [tip.name] + below)))
    return feet


def _height_function(collection):
    """xy (N,2) -> the environment's height (N,) (NaN where none): ``scene_motion.environment_height`` with the
    mesh read once (the ground does not move)."""
    from mathutils import Vector
    from mathutils.bvhtree import BVHTree

    tree = None
    for obj in collection.all_objects:
        mesh = obj.data
        co = np.array([v.co for v in mesh.vertices]) @ np.array(obj.matrix_world)[:3, :3].T \
            + np.array(obj.matrix_world)[:3, 3]
        tree = BVHTree.FromPolygons(co.tolist(), [tuple(p.vertices) for p in mesh.polygons])
    down = Vector((0.0, 0.0, -1.0))

    def height(xy):
        out = np.full(len(xy), np.nan)
        for i, (x, y) in enumerate(np.asarray(xy, dtype=np.float64)):
            hit = tree.ray_cast(Vector((x, y, 50.0)), down, 100.0)
            if hit[0] is not None:
                out[i] = hit[0].z
        return out

    return height


def _tails(obj, names):
    w = np.array(obj.matrix_world)
    tails = np.array([tuple(obj.pose.bones[n].tail) for n in names])
    return tails @ w[:3, :3].T + w[:3, 3]


def _lengths(obj, names):
    return np.array([obj.pose.bones[n].length for n in names])


def walk(kind, ground, seed=1):
    """The measured row of one rig on one ground."""
    obj, environment, refused = _scene(kind, ground, seed)
    feet = _feet(obj)
    scene = bpy.context.scene
    points = [names for _, _, _, names, _, _ in feet]
    bones = [names for _, _, _, _, names, _ in feet]
    soles = [sole for *_, sole in feet]  # (mask, floor) per leg
    rest_tails = [np.array([tuple(obj.data.bones[n].tail_local) for n in names]) for names in points]
    rest_lengths = [np.array([obj.data.bones[n].length for n in names]) for names in bones]
    height = _height_function(environment)
    rest_height = [t[:, 2] - floor for t, (_, floor) in zip(rest_tails, soles, strict=True)]
    obj.procedural_legs.live_preview = True
    track = []  # per frame: per leg (P, 3) points and (P,) height above rest height
    airborne = []  # per frame: the walker's feet in the air (its state)
    bone_error = 0.0
    for frame in range(scene.frame_start, scene.frame_end + 1):
        scene.frame_set(frame)
        bpy.context.view_layer.update()  # the pose the handler wrote, evaluated (else pose bones may lag a frame)
        row = []
        for names, rest_h, bone_names, lengths in zip(points, rest_height, bones, rest_lengths, strict=True):
            p = _tails(obj, names)
            g = height(p[:, :2])
            g = np.where(np.isfinite(g), g, 0.0)
            row.append((p, p[:, 2] - g - rest_h, p[:, 2] - g))
            bone_error = max(bone_error, float(np.abs(_lengths(obj, bone_names) - lengths).max()))
        track.append(row)
        airborne.append(preview.walk_of(obj).states[frame].airborne)
    obj.procedural_legs.live_preview = False
    legs = len(feet)
    sink = max(max(0.0, -float(r[1].min())) for row in track for r in row)
    under = max(max(0.0, -float(r[2].min())) for row in track for r in row)
    slide = 0.0
    for i in range(legs):
        for k in np.flatnonzero(soles[i][0]):
            anchor = None
            for row in track:
                p, above, _ = row[i]
                if above[k] <= TOUCH:
                    if anchor is None:
                        anchor = p[k, :2]
                    slide = max(slide, float(np.linalg.norm(p[k, :2] - anchor)))
                else:
                    anchor = None
    down = np.array([[bool(np.any(r[1][sole] <= TOUCH)) for r, (sole, _) in zip(row, soles, strict=True)]
                     for row in track])  # (F, L): some sole point touches
    pairs = {}
    for i, (_, group, side, *_) in enumerate(feet):
        pairs.setdefault(group, {})[side] = i
    both_up = np.zeros(len(track), dtype=bool)
    for sides in pairs.values():
        if "LEFT" in sides and "RIGHT" in sides:
            both_up |= ~down[:, sides["LEFT"]] & ~down[:, sides["RIGHT"]]
    walking = slice(0, WALK_FRAMES)
    need = 2 if legs >= 4 else 1
    few_down = int(np.sum(down[walking].sum(axis=1) < need))
    air = np.array(airborne)
    air_pairs = np.zeros(len(track), dtype=bool)
    for sides in pairs.values():
        if "LEFT" in sides and "RIGHT" in sides:
            air_pairs |= air[:, sides["LEFT"]] & air[:, sides["RIGHT"]]
    few_planted = int(np.sum((~air[walking]).sum(axis=1) < need))
    last = np.array([np.concatenate([r[0] for r in row]) for row in track[-50:]])
    stand = float(np.linalg.norm(last - last[0], axis=-1).max())
    return {
        "rig": kind, "ground": ground, "legs": legs, "refused": len(refused),
        "foot bones": ",".join(str(leg.foot_bones) for leg in obj.procedural_legs.legs),
        "sink mm": 1000 * sink, "under mm": 1000 * under, "slide mm": 1000 * slide,
        "pair up": int(both_up.sum()), "pair up walking": int(both_up[walking].sum()),
        f"< {need} down": few_down, "walker: pair up": int(air_pairs.sum()), "walker: < down": few_planted,
        "stand mm": 1000 * stand, "bones m": bone_error,
    }


def _table(rows):
    keys = ["rig", "ground", "legs", "foot bones", "sink mm", "under mm", "slide mm", "pair up", "pair up walking",
            "< down", "walker: pair up", "walker: < down", "stand mm", "bones m"]
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    for row in rows:
        cells = []
        for key in keys:
            value = next((v for k, v in row.items() if k.startswith("< ")), "") if key == "< down" else row[key]
            cells.append(f"{value:.3g}" if isinstance(value, float) and key == "bones m" else
                         f"{value:.1f}" if isinstance(value, float) else str(value))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rigs", nargs="*", default=list(RIGS), choices=RIGS + OTHER_RIGS)
    parser.add_argument("--grounds", nargs="*", default=list(GROUNDS), choices=GROUNDS)
    parser.add_argument("--seed", type=int, default=1, help="the noise terrain's seed")
    args = parser.parse_args(argv)
    import addon_utils  # Blender's module: importable once bpy is

    procedural_legs.register()
    addon_utils.enable("rigify", default_set=True)
    rows = [walk(kind, ground, args.seed) for kind in args.rigs for ground in args.grounds]
    print(f"bpy {bpy.app.version_string}; walk {DISTANCE} m in {WALK_FRAMES} frames, stand {STAND_FRAMES}; "
          f"noise = terrain.noise(0.3, 3.0, {args.seed}); touching = within {TOUCH * 1000:.0f} mm of the rest height")
    print(_table(rows))
    sys.stdout.flush()
    return rows


if __name__ == "__main__":
    main()
    os._exit(0)  # bpy 4.x can crash or hang at interpreter exit after registering the add-on
