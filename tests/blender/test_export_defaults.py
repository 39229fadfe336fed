"""Issue 14 item 4: a baked rig exported with the exporters' DEFAULT settings carries the walk as the clip a
re-import plays (no hand-picked exporter option), feet within 0.1 mm of the baked rig on every frame.

The spider sample (its own action ``SpiderMotion`` keys the body bone) is baked over 41 frames, written
with ``bpy.ops.export_scene.gltf(filepath=...)`` / ``export_scene.fbx(filepath=...)`` and nothing else, and
read back with the importers' defaults. Both exporters also take the kept previous action: glTF (one armature
in the export) every action in the file that keys a bone, FBX every action whose paths all resolve on the
rig, both ordered by action name, and the importers play the first: the bake renames its action to come
first (``bake._sort_first``); before that the re-imports played ``SpiderMotion``, feet 352 mm (glTF) and
393 mm (FBX) off. FBX still fails: its default simplify (``bake_anim_simplify_factor`` 1.0) moves the feet
by up to 5.3 mm (with 0.0 the round trip is within 0.1 mm), and nothing the bake writes can change that.

What the simplify drops (``AnimationCurveNodeWrapper.simplify`` in io_scene_fbx/fbx_utils.py; measured on bpy
5.0): on every curve (x, y, z of each bone's Lcl Translation, Lcl Rotation in degrees and Lcl Scaling, the
bone's local transform under its parent, rest included) a sample is kept only where it differs from the one
before, or from the last one kept, by more than 1e-3 x max(|a| + |b|, 0.1), and the importer interpolates
linearly between the kept ones. The thresholds scale with the values, not with the motion: the spider's body
bone stands at y = -3.700 m under the armature (where the sample's walk goes), threshold 7.4 mm; it stands 24
frames, then moves off 0.07, 0.56, 1.87, 4.32 mm from rest on frames 26-29: those are dropped with the whole
hold before them, so the re-import ramps the body from frame 1 to frame 30 and is 6.99 mm off on frame 26 (the
translations alone simplified: feet 7.0 mm off). The legs' local angles are 50-120 degrees (the rig's bent rest
pose): leg4_3.L's X rotation, -118.021 degrees while standing, then 0.002-0.39 degrees from it up to frame 31
(threshold 0.236 degrees), is 0.32 degrees off (the rotations alone simplified: feet 5.38 mm off). The scales
(1.0) move the feet by 0.0014 mm; all together 5.25 mm (frame 27). The exporter samples the evaluated pose on
every frame, not the bake's keys, and the values it samples are the walk itself under the user's rig and scene
(the body's distance from the armature's origin, the legs' rest angles): only the exporter's own option keeps
every sample."""

import bpy
import numpy as np
import pytest
from test_bake_helpers import record_feet, tips
from test_export import exporters, imported_feet  # noqa: F401 (the fixture enables the add-ons)

from procedural_legs.blender import action_api

SAMPLE = "sample_scenes/spider.blend"
FRAMES = 41

FBX_SIMPLIFY = ("the FBX exporter's default simplify (bake_anim_simplify_factor 1.0) drops the samples within "
                "1e-3 x their magnitude of the last one kept: the body 3.7 m from the armature's origin starting "
                "from a stand (7.4 mm threshold, 6.99 mm off), leg angles of 118 degrees (0.24 degree threshold, "
                "0.32 degree off): the re-imported feet 5.25 mm off; not from the bake's keys (the module's note)")


def baked_spider():
    bpy.ops.wm.open_mainfile(filepath=SAMPLE)
    scene = bpy.context.scene
    scene.frame_end = scene.frame_start + FRAMES - 1
    obj = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    bpy.context.view_layer.objects.active = obj
    previous = action_api.assigned(obj).action.name
    assert bpy.ops.procedural_legs.bake() == {"FINISHED"}
    return obj, previous


@pytest.mark.parametrize("kind", ["gltf", pytest.param("fbx", marks=pytest.mark.xfail(strict=True,
                                                                                    reason=FBX_SIMPLIFY))])
def test_default_export_plays_the_walk(tmp_path, kind):
    obj, previous = baked_spider()
    walk = obj.procedural_legs.bake_action.name
    frames = list(range(bpy.context.scene.frame_start, bpy.context.scene.frame_end + 1))
    baked = record_feet(obj, frames, preview=False)
    tip_names = tips(obj)
    lengths = {name: obj.data.bones[name].length for name in tip_names}
    if kind == "fbx":
        # the FBX importer of the bpy module fails on lights (CyclesLightSettings has no cast_shadow): the
        # scene's lights go, not an exporter option
        for light in [o for o in bpy.data.objects if o.type == "LIGHT"]:
            bpy.data.objects.remove(light)
    path = tmp_path / ("walk.glb" if kind == "gltf" else "walk.fbx")
    if kind == "gltf":
        assert bpy.ops.export_scene.gltf(filepath=str(path)) == {"FINISHED"}
    else:
        assert bpy.ops.export_scene.fbx(filepath=str(path)) == {"FINISHED"}
    # the user's action is still safe in the baked file: restoring puts it back
    assert bpy.data.actions.get(previous) is not None
    bpy.ops.wm.read_homefile(use_empty=True)
    if kind == "gltf":  # the importers' defaults too (FBX: the clip starts at 0, anim_offset 1 puts it back)
        assert bpy.ops.import_scene.gltf(filepath=str(path)) == {"FINISHED"}
    else:
        assert bpy.ops.import_scene.fbx(filepath=str(path)) == {"FINISHED"}
    arm = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    played = imported_feet(arm, tip_names, lengths, frames)
    active = arm.animation_data.action.name
    assert walk in active and previous not in active, active
    assert walk.startswith("_")  # renamed to come first
    assert np.ptp(played[:, :, 1]) > 0.05
    assert np.linalg.norm(played - baked, axis=2).max() < 1e-4
