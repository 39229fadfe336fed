"""Issue 14 item 4: a baked rig exported with the exporters' DEFAULT settings carries the walk as the clip a
re-import plays (no hand-picked exporter option), feet within 0.1 mm of the baked rig on every frame.

The spider sample (its own action ``SpiderMotion`` keys the body bone) is baked over 41 frames and written
with ``bpy.ops.export_scene.gltf(filepath=...)`` / ``export_scene.fbx(filepath=...)`` and nothing else.
Both exporters also take the kept previous action: glTF (one armature in the export) every action in the
file that keys a bone, FBX every action whose paths all resolve on the rig, both ordered by action name; the
importers then play the first, ``SpiderMotion`` (measured: feet 352 mm (glTF) and 393 mm (FBX) off)."""

import bpy
import numpy as np
import pytest
from test_bake_helpers import record_feet, tips
from test_export import exporters, import_file, imported_feet  # noqa: F401 (the fixture enables the add-ons)

from procedural_legs.blender import action_api

SAMPLE = "sample_scenes/spider.blend"
FRAMES = 41

BROKEN = ("the kept previous action travels as a second clip that sorts before the walk, and the "
          "re-import plays it (issue 14 item 4)")


def baked_spider():
    bpy.ops.wm.open_mainfile(filepath=SAMPLE)
    scene = bpy.context.scene
    scene.frame_end = scene.frame_start + FRAMES - 1
    obj = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    bpy.context.view_layer.objects.active = obj
    previous = action_api.assigned(obj).action.name
    assert bpy.ops.procedural_legs.bake() == {"FINISHED"}
    return obj, previous


@pytest.mark.xfail(strict=True, reason=BROKEN)
@pytest.mark.parametrize("kind", ["gltf", "fbx"])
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
    arm = import_file(path, kind)
    played = imported_feet(arm, tip_names, lengths, frames)
    active = arm.animation_data.action.name
    assert walk in active and previous not in active, active
    assert np.ptp(played[:, :, 1]) > 0.05
    assert np.linalg.norm(played - baked, axis=2).max() < 1e-4
