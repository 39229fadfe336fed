"""Presets through Blender's preset system: save, load (ours and Blender's own loader), remove."""

import os
from types import SimpleNamespace

import bpy
import pytest

from procedural_legs.blender import creatures, ops, presets

MENU = "PROCEDURAL_LEGS_MT_presets"


@pytest.fixture
def spider():
    obj, _ = creatures.build_creature("SPIDER", rotation_mode="XYZ")
    bpy.context.view_layer.objects.active = obj
    ops.detect_legs(obj)
    settings = obj.procedural_legs
    settings.gait, settings.stride, settings.body_bone = "WAVE", 0.9, "body"
    settings.legs[3].reach, settings.legs[3].limit_mode, settings.legs[3].enabled = 0.42, "CONE", False
    settings.legs[5].rest_position = (0.4, -0.2, 0.01)
    settings.legs.move(0, 7)
    yield obj
    for name in os.listdir(presets.preset_directory(create=True)):
        os.remove(os.path.join(presets.preset_directory(), name))


def _save(name="Spider Walk"):
    assert bpy.ops.procedural_legs.preset_add(name=name) == {"FINISHED"}
    path = os.path.join(presets.preset_directory(), presets.PROCEDURAL_LEGS_OT_preset_add.as_filename(name) + ".py")
    assert os.path.isfile(path)
    return path


def test_preset_round_trip_through_our_loader_and_blenders(spider):
    saved = presets.settings_to_dict(spider.procedural_legs)
    assert [leg["tip_bone"] for leg in saved["legs"]][-1] == "leg1_4.L"  # legs by bone names, in list order
    path = _save()
    assert bpy.utils.preset_find("Spider_Walk", presets.PRESET_SUBDIR) == path
    for load in (lambda: bpy.ops.procedural_legs.preset_load(filepath=path),
                 lambda: bpy.ops.script.execute_preset(filepath=path, menu_idname=MENU)):
        bpy.ops.procedural_legs.reset()
        assert len(spider.procedural_legs.legs) == 0
        assert load() == {"FINISHED"}
        assert presets.settings_to_dict(spider.procedural_legs) == saved
    assert getattr(bpy.types, MENU).bl_label == "Spider Walk"


def test_preset_loads_onto_another_rig_with_the_same_bone_names(spider):
    path = _save()
    twin, _ = creatures.build_creature("SPIDER", "Twin")
    bpy.context.view_layer.objects.active = twin
    assert bpy.ops.procedural_legs.preset_load(filepath=path) == {"FINISHED"}
    assert presets.settings_to_dict(twin.procedural_legs) == presets.settings_to_dict(spider.procedural_legs)


def test_preset_leaves_out_the_scene_and_the_walk_state(spider):
    ground = bpy.data.collections.new("Ground")
    spider.procedural_legs.environment = ground
    data = presets.settings_to_dict(spider.procedural_legs)
    for key in ("live_preview", "environment", "active_leg_index"):
        assert key not in data["settings"]
    assert not [key for key in data["settings"] if key.startswith("bake_")]
    assert "chain_bones" not in data["legs"][0]
    path = _save("Scene Free")
    text = open(path, encoding="utf-8").read()
    assert "Ground" not in text and "DATA = " in text


def test_preset_onto_a_rig_without_those_bones_warns(spider):
    path = _save()
    dog, _ = creatures.build_creature("QUADRUPED")
    bpy.context.view_layer.objects.active = dog
    reports = []
    stand_in = SimpleNamespace(filepath=path, report=lambda kind, message: reports.append((kind, message)))
    assert presets.PROCEDURAL_LEGS_OT_preset_load.execute(stand_in, bpy.context) == {"FINISHED"}
    assert len(dog.procedural_legs.legs) == 8  # loaded as asked (undoable), and the problems say why not
    assert reports[0][0] == {"WARNING"} and "is missing" in reports[0][1]


def test_preset_remove_and_bad_files(spider, tmp_path):
    path = _save("Short Lived")
    assert bpy.ops.procedural_legs.preset_add(name="Short_Lived", remove_name=True) == {"FINISHED"}
    assert not os.path.exists(path)
    bogus = tmp_path / "bogus.py"
    bogus.write_text("import os\nos.remove('/nothing')\n")
    with pytest.raises(ValueError):
        presets.read_preset(str(bogus))
    with pytest.raises(RuntimeError, match="not a Procedural Legs preset"):
        bpy.ops.procedural_legs.preset_load(filepath=str(bogus))
    assert len(spider.procedural_legs.legs) == 8  # untouched, and nothing in the file ran


@pytest.mark.parametrize("data", ["{'legs': 3}", "{'legs': [1, 2]}", "{'legs': [], 'settings': [1]}", "[1]"])
def test_preset_of_the_wrong_shape_is_refused_with_a_report(spider, tmp_path, data):
    odd = tmp_path / "odd.py"
    odd.write_text(f"DATA = {data}\n")
    with pytest.raises(RuntimeError, match="not a Procedural Legs preset"):
        bpy.ops.procedural_legs.preset_load(filepath=str(odd))
    assert len(spider.procedural_legs.legs) == 8
