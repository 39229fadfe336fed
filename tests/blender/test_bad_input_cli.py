"""The command line refuses an output it cannot write before it bakes (its own exit code), and takes negative
frame ranges as documented (issue 16, item 7)."""

import os
import tempfile

import bpy
import pytest
from test_bake_helpers import make_rig
from test_cli import run_cli

from procedural_legs import __main__ as cli


@pytest.fixture
def rig_file(tmp_path):
    make_rig(frames=(-5, 10))
    path = tmp_path / "walk.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.read_homefile(use_empty=True)
    return path


def _read_only_folder(tmp_path):
    """A folder no file can be created in: a chmod 555 one, or (as root, who may write there anyway) /sys."""
    folder = tmp_path / "locked"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError:
        return folder
    return "/sys"


@pytest.mark.parametrize("where", ["read-only folder", "under a file"])
def test_an_output_that_cannot_be_written_is_refused_before_baking(rig_file, tmp_path, where):
    if where == "read-only folder":
        target = os.path.join(_read_only_folder(tmp_path), "out.blend")
    else:
        blocker = tmp_path / "notes.txt"
        blocker.write_text("a file, not a folder")
        target = str(blocker / "sub" / "out.blend")
    before = rig_file.read_bytes()
    code, out, err = run_cli("bake", rig_file, "--output", target)
    assert code == cli.OUTPUT_ERROR == 5
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --output ") and "cannot be written" in lines[0]
    assert "Traceback" not in err and "baked" not in out  # refused before the bake ran
    assert not os.path.exists(target) and rig_file.read_bytes() == before


def test_the_exit_code_is_documented():
    code, out, _ = run_cli("bake", "--help")
    assert code == 0 and "5 an output cannot be written" in " ".join(out.split())
    assert "5 an output cannot be written" in cli.__doc__.replace("\n", " ")
    readme = open(os.path.join(os.path.dirname(cli.__file__), "..", "README.md"), encoding="utf-8").read()
    assert "| 5 |" in readme


@pytest.mark.parametrize("form", [["--frames", "-5--1"], ["-f", "-5--1"], ["--frames=-5--1"]])
def test_negative_frame_ranges_are_accepted_as_documented(rig_file, tmp_path, form):
    target = tmp_path / "negative.blend"
    code, out, err = run_cli("bake", rig_file, *form, "--output", target)
    assert code == 0, err
    assert "frames -5--1" in out
    bpy.ops.wm.open_mainfile(filepath=str(target))
    action = bpy.data.objects["Hexapod"].animation_data.action
    assert tuple(action.frame_range) == (-5.0, -1.0)


def test_negative_ranges_are_joined_before_argparse_sees_them():
    assert cli._negative_ranges(["bake", "a.blend", "--frames", "-5--1"]) == ["bake", "a.blend", "--frames=-5--1"]
    assert cli._negative_ranges(["bake", "a.blend", "--frames", "1-5"]) == ["bake", "a.blend", "--frames", "1-5"]
    assert cli._negative_ranges(["bake", "--frames", "--quiet"]) == ["bake", "--frames", "--quiet"]
    assert cli.main(["bake", "x.blend", "--frames", "-5-x"]) == cli.USAGE
