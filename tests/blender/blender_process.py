"""Run Blender code in a fresh Python process (undo, render and install tests need one).

The child gets its own empty Blender user folder, imports bpy, runs the given source and reports a
JSON value through ``emit(value)``; anything it raises fails the calling test with its traceback.
"""

import json
import os
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
_MARK = "PROCEDURAL_LEGS_RESULT:"

_PRELUDE = f"""
import json, os, sys
sys.path.insert(0, {str(REPO)!r})
def emit(value):
    print({_MARK!r} + json.dumps(value), flush=True)
"""

# bpy 4.x can crash (4.2) or hang (4.5) while the interpreter shuts down (after the work is reported): leave
# without the shutdown, so a crash during the test's own work still fails it.
_EXIT = """
sys.stdout.flush()
sys.stderr.flush()
os._exit(0)
"""

_REGISTER = """
import bpy
import procedural_legs
procedural_legs.register()
"""


def run_blender(source, *, register=True, timeout=600, env=None):
    """Run ``source`` in a child process with bpy; returns the value it passed to ``emit``."""
    with tempfile.TemporaryDirectory(prefix="procedural_legs_") as folder:
        script = Path(folder) / "script.py"
        body = _PRELUDE + (_REGISTER if register else "") + textwrap.dedent(source) + _EXIT
        script.write_text(body)
        child_env = {**os.environ, "BLENDER_USER_RESOURCES": str(Path(folder) / "user"), **(env or {})}
        done = subprocess.run(
            [sys.executable, str(script)], capture_output=True, text=True, timeout=timeout, env=child_env,
            cwd=folder,
        )
    results = [line[len(_MARK):] for line in done.stdout.splitlines() if line.startswith(_MARK)]
    if done.returncode != 0 or not results:
        raise AssertionError(
            f"Blender subprocess failed (exit {done.returncode}):\n{done.stdout[-4000:]}\n{done.stderr[-4000:]}"
        )
    return json.loads(results[-1])
