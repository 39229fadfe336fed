"""``python -m procedural_legs bake``: headless bakes of one or many files, messages and exit codes."""

import subprocess
import sys
from pathlib import Path

import bpy
import pytest
from blender_process import REPO
from test_bake_helpers import make_rig

from procedural_legs import __main__ as cli


def run_cli(*args, cwd=None):
    done = subprocess.run([sys.executable, "-m", "procedural_legs", *map(str, args)], capture_output=True,
                          text=True, timeout=600, cwd=cwd or REPO)
    return done.returncode, done.stdout, done.stderr


def save_rig_file(path, **options):
    make_rig(**options)
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.read_homefile(use_empty=True)
    return path


@pytest.fixture
def rig_files(tmp_path):
    first = save_rig_file(tmp_path / "first.blend")
    second = save_rig_file(tmp_path / "second.blend", walk=None)
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.collection.objects.link(bpy.data.objects.new("Ground", bpy.data.meshes.new("Ground")))
    scene.collection.objects.link(bpy.data.objects.new("Bare", bpy.data.armatures.new("Bare")))
    no_legs = tmp_path / "empty.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(no_legs))
    bpy.ops.wm.read_homefile(use_empty=True)
    return first, second, no_legs


def test_help_explains_the_command():
    code, out, _ = run_cli("bake", "--help")
    assert code == 0
    for word in ("--object", "--frames", "--output", "--overwrite", "Exit codes", "FILE.blend"):
        assert word in out
    code, out, _ = run_cli("--help")
    assert code == 0 and "bake" in out


def test_bakes_many_files_without_touching_the_inputs(rig_files, tmp_path):
    first, second, _ = rig_files
    before = first.read_bytes(), second.read_bytes()
    out_dir = tmp_path / "out"
    code, out, err = run_cli("bake", first, second, "--frames", "5-25", "--output", out_dir)
    assert code == 0, err
    assert "baked 'Hexapod' frames 5-25" in out
    assert (first.read_bytes(), second.read_bytes()) == before
    bpy.ops.wm.open_mainfile(filepath=str(out_dir / "first.blend"))
    obj = bpy.data.objects["Hexapod"]
    assert obj.animation_data.action.name == "_HexapodWalk"  # before HexapodUserAction
    assert obj.procedural_legs.bake_previous_action.name == "HexapodUserAction"
    assert (out_dir / "second.blend").is_file()


def test_default_output_and_no_overwrite(rig_files):
    first, _, _ = rig_files
    code, _, err = run_cli("bake", first, "--reduce")
    assert code == 0, err
    baked = first.with_name("first_baked.blend")
    assert baked.is_file()
    code, _, err = run_cli("bake", first)
    assert code == cli.FILE_ERROR and "already exists" in err and "--overwrite" in err
    code, _, err = run_cli("bake", first, "--output", first)
    assert code == cli.FILE_ERROR and "overwrite the input" in err
    stamp = first.stat().st_mtime_ns
    code, _, err = run_cli("bake", first, "--output", first, "--overwrite", "--object", "Hexapod")
    assert code == 0, err
    assert first.stat().st_mtime_ns != stamp


def test_clear_errors_and_exit_codes(rig_files, tmp_path):
    first, _, no_legs = rig_files
    code, _, err = run_cli("bake", tmp_path / "missing.blend")
    assert code == cli.FILE_ERROR and "no such file" in err
    code, _, err = run_cli("bake", first, "--object", "Nobody", "--output", tmp_path / "x.blend")
    assert code == cli.NO_RIG and "no object named 'Nobody'" in err
    code, _, err = run_cli("bake", no_legs, "--object", "Ground", "--output", tmp_path / "y.blend")
    assert code == cli.NO_RIG and "not an armature" in err
    code, _, err = run_cli("bake", no_legs, "--object", "Bare", "--output", tmp_path / "z.blend")
    assert code == cli.NO_RIG and "'Bare' has no legs" in err
    code, _, err = run_cli("bake", no_legs)
    assert code == cli.NO_RIG and "no armature with legs" in err
    assert not no_legs.with_name("empty_baked.blend").exists()
    code, _, err = run_cli("bake", first, "--frames", "9-3")
    assert code == cli.USAGE and "empty frame range" in err
    code, _, err = run_cli("bake")
    assert code == cli.USAGE
    # one bad file among good ones: the good one is still baked, the exit code reports the failure
    code, out, err = run_cli("bake", first, no_legs, "--output", tmp_path / "mixed")
    assert code == cli.NO_RIG and (tmp_path / "mixed" / "first.blend").is_file()


def test_bake_failure_exit_code(tmp_path):
    obj = make_rig()
    obj.procedural_legs.legs[0].tip_bone = "gone"
    path = tmp_path / "broken.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    code, _, err = run_cli("bake", path)
    assert code == cli.BAKE_FAILED and "'gone'" in err
    assert not path.with_name("broken_baked.blend").exists()


def test_frame_range_parser():
    assert cli.frame_range("1-250") == (1, 250)
    assert cli.frame_range("-10--2") == (-10, -2)
    assert cli.frame_range("3:7") == (3, 7)
    assert cli.main(["bake", "x.blend", "--frames", "abc"]) == cli.USAGE


def test_main_is_importable_without_running(capsys):
    assert cli.main(["--help"]) == 0
    assert "bake" in capsys.readouterr().out
    assert Path(cli.__file__).name == "__main__.py"
