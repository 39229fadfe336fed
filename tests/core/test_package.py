"""The core and the package import with numpy alone: no bpy, no mathutils."""

import ast
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
BLENDER_MODULES = {"bpy", "mathutils", "bmesh", "gpu", "gpu_extras", "bl_math", "addon_utils"}


def test_core_imports_without_blender():
    # Blocking the modules makes any import of them fail, even where bpy is installed.
    blocked = "; ".join(f"sys.modules[{name!r}] = None" for name in sorted(BLENDER_MODULES))
    code = (
        f"import sys, pkgutil, importlib; {blocked}\n"
        "import procedural_legs, procedural_legs.core as core\n"
        "for info in pkgutil.iter_modules(core.__path__):\n"
        "    importlib.import_module('procedural_legs.core.' + info.name)\n"
        "print('ok')"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "ok"


def test_core_sources_never_name_blender_modules():
    offenders = []
    for path in (REPO / "procedural_legs" / "core").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            offenders += [f"{path.name}: {n}" for n in names if n.split(".")[0] in BLENDER_MODULES]
    assert offenders == []
