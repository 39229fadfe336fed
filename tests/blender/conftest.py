"""Blender tests: the add-on registered from the source tree once, a clean file for every test."""

import os
import tempfile

# Before bpy loads: keep the tests away from the real user's Blender configuration.
os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="procedural_legs_user_"))

import pytest  # noqa: E402

bpy = pytest.importorskip("bpy")

import procedural_legs  # noqa: E402


@pytest.fixture(scope="session", autouse=True)
def addon():
    procedural_legs.register()
    yield procedural_legs
    procedural_legs.unregister()


@pytest.fixture(autouse=True)
def clean_file(addon):
    """An empty file for each test (read_homefile keeps add-ons loaded; factory settings would not), with
    no injected preview fault and no ground trees cached from an earlier test."""
    from procedural_legs.blender import ground, preview

    preview.fault_hook = None
    ground.clear()
    bpy.ops.wm.read_homefile(use_empty=True)
    yield
    preview.fault_hook = None
    bpy.ops.wm.read_homefile(use_empty=True)
