"""Blender's official extension command line (it ships inside the bpy module): build and validate."""

import subprocess
import sys
from pathlib import Path

import bpy

SCRIPTS = Path(bpy.utils.system_resource("SCRIPTS"))
CLI = SCRIPTS / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py"
VALID_TAGS = SCRIPTS / "modules" / "_bpy_internal" / "extensions" / "tags.py"


def run(*args):
    done = subprocess.run([sys.executable, str(CLI), *map(str, args)], capture_output=True, text=True, timeout=300)
    if done.returncode != 0:
        raise AssertionError(f"blender_ext {args[0]} failed:\n{done.stdout}\n{done.stderr}")
    return done.stdout


def build(source_dir, output_dir):
    """Build the extension zip from ``source_dir`` with tag checking; returns its path."""
    Path(output_dir).mkdir(parents=True, exist_ok=True)
    run("build", "--source-dir", source_dir, "--output-dir", output_dir, "--valid-tags", VALID_TAGS)
    (zip_path,) = Path(output_dir).glob("procedural_legs-*.zip")
    return zip_path


def validate(path):
    return run("validate", "--valid-tags", VALID_TAGS, path)
