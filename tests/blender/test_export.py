"""A baked walk exports with Blender's own glTF and FBX exporters and re-imports with the feet where
they were (within 1 mm at sampled frames), without the add-on doing anything at playback."""

import addon_utils
import bpy
import numpy as np
import pytest
from test_bake_helpers import make_rig, record_feet, tips

EXPORTERS = ("io_scene_gltf2", "io_scene_fbx")


@pytest.fixture(scope="module", autouse=True)
def exporters():
    enabled = [m for m in EXPORTERS if not addon_utils.check(m)[1]]
    for module in enabled:
        addon_utils.enable(module, default_set=False)
    yield
    for module in enabled:
        addon_utils.disable(module, default_set=False)


def export(obj, path, kind):
    bpy.ops.object.select_all(action="DESELECT")
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj
    if kind == "gltf":
        bpy.ops.export_scene.gltf(filepath=str(path), use_selection=True, export_animations=True,
                                  export_force_sampling=True, export_frame_range=True)
    else:
        bpy.ops.export_scene.fbx(filepath=str(path), use_selection=True, bake_anim=True, add_leaf_bones=False,
                                 bake_anim_use_all_actions=False, bake_anim_use_nla_strips=False,
                                 bake_anim_simplify_factor=0.0)


def import_file(path, kind):
    if kind == "gltf":
        bpy.ops.import_scene.gltf(filepath=str(path), bone_heuristic="BLENDER")
    else:
        bpy.ops.import_scene.fbx(filepath=str(path), use_anim=True, automatic_bone_orientation=False,
                                 ignore_leaf_bones=False, anim_offset=0.0)
    return next(o for o in bpy.data.objects if o.type == "ARMATURE")


def imported_feet(arm, tip_names, lengths, frames):
    """World positions of each foot tip: the tip bone's posed matrix applied to its original tail offset
    (importers may give leaf bones another length)."""
    feet = []
    for frame in frames:
        bpy.context.scene.frame_set(frame)
        evaluated = arm.evaluated_get(bpy.context.evaluated_depsgraph_get())
        world = np.array(evaluated.matrix_world)
        row = []
        for name in tip_names:
            tail = np.array(evaluated.pose.bones[name].matrix) @ np.array([0.0, lengths[name], 0.0, 1.0])
            row.append((world @ tail)[:3])
        feet.append(row)
    return np.array(feet)


@pytest.mark.parametrize("kind", ["gltf", "fbx"])
@pytest.mark.parametrize("walk", ["PREVIEW", "ACTION"])
def test_round_trip_keeps_the_feet_within_a_millimetre(tmp_path, kind, walk):
    obj = make_rig(walk=walk, frames=(1, 30))
    assert bpy.ops.procedural_legs.bake() == {"FINISHED"}
    frames = [1, 5, 11, 17, 23, 30]
    baked = record_feet(obj, frames, preview=False)
    tip_names = tips(obj)
    lengths = {name: obj.data.bones[name].length for name in tip_names}
    path = tmp_path / ("walk.glb" if kind == "gltf" else "walk.fbx")
    export(obj, path, kind)
    bpy.ops.wm.read_homefile(use_empty=True)
    arm = import_file(path, kind)
    assert arm.animation_data is not None and arm.animation_data.action is not None
    played = imported_feet(arm, tip_names, lengths, frames)
    assert np.ptp(played[:, :, 1]) > 0.1  # it really walks after the round trip
    assert np.linalg.norm(played - baked, axis=2).max() < 0.001
