"""The built extension zip installs, enables, disables and re-enables cleanly in an isolated Blender."""

import zipfile

import pytest
from blender_process import REPO, run_blender
from extension_cli import build, validate

MODULE = "bl_ext.user_default.procedural_legs"
OPERATORS = ["add_leg", "remove_leg", "move_leg", "reset", "bake", "restore_action", "detect_legs",
             "capture_rest", "copy_setup", "preset_add", "preset_load"]
PANELS = ["PROCEDURAL_LEGS_PT_main", "PROCEDURAL_LEGS_PT_leg", "PROCEDURAL_LEGS_PT_walk", "PROCEDURAL_LEGS_PT_preview"]


@pytest.fixture(scope="module")
def extension_zip(tmp_path_factory):
    return build(REPO, tmp_path_factory.mktemp("build"))


def test_zip_validates_and_holds_only_runtime_files(extension_zip):
    assert "Success" in validate(extension_zip)
    names = zipfile.ZipFile(extension_zip).namelist()
    assert "blender_manifest.toml" in names and "__init__.py" in names
    assert "procedural_legs/core/__init__.py" in names
    assert "procedural_legs/blender/registration.py" in names
    unwanted = [n for n in names if n.startswith(("tests/", "benchmarks/", "sample_scenes/", "scripts/", "."))
                or "__pycache__" in n or n.endswith((".zip", ".pyc")) or "/." in n]
    assert unwanted == []


INSTALL_AND_CYCLE = """
import sys

import bpy  # first: addon_utils lives in Blender's own modules
import addon_utils

MODULE = {module!r}
OPERATORS = {operators!r}
PANELS = {panels!r}


def operator_exists(name):
    try:
        getattr(bpy.ops.procedural_legs, name).get_rna_type()
        return True
    except (AttributeError, KeyError):
        return False


def observe():
    from importlib import import_module
    handlers = {{}}
    for kind in ("frame_change_post", "load_post", "undo_post", "redo_post", "depsgraph_update_post"):
        handlers[kind] = sum(1 for f in getattr(bpy.app.handlers, kind)
                             if getattr(f, "_procedural_legs_handler", False))
    return {{
        "enabled": addon_utils.check(MODULE)[1],
        "operators": [name for name in OPERATORS if operator_exists(name)],
        "panels": [name for name in PANELS if hasattr(bpy.types, name)],
        "object_property": hasattr(bpy.types.Object, "procedural_legs"),
        "handlers": handlers,
    }}


result = bpy.ops.extensions.package_install_files(
    filepath={zip_path!r}, repo="user_default", enable_on_install=True)
states = {{"install_result": sorted(result), "module_loaded": MODULE in sys.modules,
           "installed": observe()}}
import importlib
states["module_file"] = importlib.import_module(MODULE).__file__
for cycle in range(2):
    addon_utils.disable(MODULE)
    states[f"disabled_{{cycle}}"] = observe()
    addon_utils.enable(MODULE)
    states[f"enabled_{{cycle}}"] = observe()
# A module reload (as "Reload Scripts" does) must not double any handler.
addon_utils.disable(MODULE)
addon_utils.enable(MODULE, refresh_handled=False, default_set=True)
states["after_reenable"] = observe()
# The properties work on a real armature in the installed copy.
arm = bpy.data.objects.new("Rig", bpy.data.armatures.new("Rig"))
bpy.context.scene.collection.objects.link(arm)
arm.procedural_legs.gait = "TRIPOD"
states["gait"] = arm.procedural_legs.gait
emit(states)
"""


def test_install_enable_disable_reenable(extension_zip, tmp_path):
    states = run_blender(
        INSTALL_AND_CYCLE.format(module=MODULE, operators=OPERATORS, panels=PANELS, zip_path=str(extension_zip)),
        register=False,
    )
    assert states["install_result"] == ["FINISHED"]
    assert states["module_loaded"]
    # The installed copy is the zip's, in the isolated user folder, not the source checkout.
    assert "extensions" in states["module_file"] and str(REPO) not in states["module_file"]
    one_each = {"frame_change_post": 1, "load_post": 2, "undo_post": 2, "redo_post": 2,  # preview's, puppet's
                "depsgraph_update_post": 1}
    none = dict.fromkeys(one_each, 0)
    for key in ("installed", "enabled_0", "enabled_1", "after_reenable"):
        state = states[key]
        assert state["enabled"], key
        assert state["operators"] == OPERATORS, key
        assert state["panels"] == PANELS, key
        assert state["object_property"], key
        assert state["handlers"] == one_each, key
    for key in ("disabled_0", "disabled_1"):
        state = states[key]
        assert not state["enabled"], key
        assert state["operators"] == [] and state["panels"] == [], key
        assert not state["object_property"], key
        assert state["handlers"] == none, key
    assert states["gait"] == "TRIPOD"
