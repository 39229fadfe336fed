"""Run every benchmark in this folder and print their tables, headed by the machine they ran on.

    python benchmarks/run_all.py [--only NAME ...] [--output FILE.md]

Use the Blender environment's Python (``$(scripts/env.sh blender-5.0)/bin/python``) so the benchmarks
that need bpy run too; with a Python without bpy they are reported as skipped. Each ``bench_*.py`` runs
in its own process (a clean Blender state, no benchmark disturbing the next); its ``main()`` is called
and what it returns is printed: a string as is, a list of row dicts through the module's ``table(rows)``
when it has one, else as a Markdown table. What ``main()`` prints itself is shown too.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
_MARK = "RUN_ALL_RESULT:"

_RUNNER = """
import importlib.util, json, sys
sys.path.insert(0, {repo!r})
sys.path.insert(0, {here!r})
spec = importlib.util.spec_from_file_location({name!r}, {path!r})
module = importlib.util.module_from_spec(spec)
try:
    spec.loader.exec_module(module)
except ModuleNotFoundError as error:
    if error.name in ("bpy", "mathutils"):
        print({mark!r} + json.dumps({{"skipped": "needs " + error.name + " (run with the Blender environment)"}}))
        sys.exit(0)
    raise
result = module.main()
if isinstance(result, str):
    text = result
elif isinstance(result, list) and hasattr(module, "table"):
    text = module.table(result)
elif isinstance(result, list) and result and all(isinstance(row, dict) for row in result):
    text = None
else:
    text = "" if result is None else repr(result)
rows = result if text is None else None
print({mark!r} + json.dumps({{"text": text, "rows": rows}}, default=str), flush=True)
import os
sys.stdout.flush()
os._exit(0)  # bpy 4.x can crash or hang while the interpreter shuts down
"""


def markdown_table(rows):
    """A Markdown table of row dicts (columns in first-seen order; floats to 4 significant digits)."""
    columns = []
    for row in rows:
        columns += [key for key in row if key not in columns]

    def cell(value):
        if isinstance(value, float):
            return f"{value:.4g}"
        return str(value)

    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(cell(row.get(key, "")) for key in columns) + " |" for row in rows]
    return "\n".join(lines)


def cpu_model():
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def bpy_version(python):
    try:
        done = subprocess.run([python, "-c", "import bpy, os, sys; print(bpy.app.version_string); "
                               "sys.stdout.flush(); os._exit(0)"], capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired):
        return "not available"
    lines = done.stdout.strip().splitlines()
    return lines[-1] if done.returncode == 0 and lines else "not available"


def machine(python=sys.executable):
    try:
        import numpy

        numpy_version = numpy.__version__
    except ImportError:
        numpy_version = "not available"
    return {
        "CPU": cpu_model(),
        "cores": os.cpu_count(),
        "OS": f"{platform.system()} {platform.release()}",
        "Python": platform.python_version(),
        "numpy": numpy_version,
        "bpy": bpy_version(python),
    }


def benchmarks(only=()):
    found = sorted(HERE.glob("bench_*.py"))
    if only:
        found = [path for path in found if any(name in path.stem for name in only)]
    return found


def run_one(path, python=sys.executable, timeout=3600):
    """Run one benchmark's main() in a child process: (markdown text, seconds, ok)."""
    source = _RUNNER.format(repo=str(REPO), here=str(HERE), name=path.stem, path=str(path), mark=_MARK)
    started = time.perf_counter()
    done = subprocess.run([python, "-c", source], capture_output=True, text=True, timeout=timeout, cwd=str(REPO))
    seconds = time.perf_counter() - started
    printed, result = [], None
    for line in done.stdout.splitlines():
        if line.startswith(_MARK):
            result = json.loads(line[len(_MARK):])
        else:
            printed.append(line)
    if done.returncode != 0 or result is None:
        tail = "\n".join((done.stdout + done.stderr).strip().splitlines()[-15:])
        return f"FAILED (exit {done.returncode}):\n```\n{tail}\n```", seconds, False
    if "skipped" in result:
        return f"skipped: {result['skipped']}", seconds, True
    text = result["text"] if result["text"] is not None else markdown_table(result["rows"])
    shown = "\n".join(printed).strip()
    return (shown + "\n\n" if shown and shown != text.strip() else "") + text, seconds, True


def main(argv=None):
    parser = argparse.ArgumentParser(description="Run every benchmarks/bench_*.py and print their tables.")
    parser.add_argument("--only", nargs="*", default=(), help="run only benchmarks whose name contains these")
    parser.add_argument("--output", help="also write the report (Markdown) to this file")
    args = parser.parse_args(argv)
    paths = benchmarks(args.only)
    if not paths:
        print("no benchmarks found", file=sys.stderr)
        return 1
    info = machine()
    header = ["## Benchmarks", "", f"Machine: {info['CPU']}, {info['cores']} cores, {info['OS']}; "
              f"Python {info['Python']}, numpy {info['numpy']}, bpy {info['bpy']}.", ""]
    print("\n".join(header), flush=True)
    report, status = list(header), 0
    for path in paths:
        print(f"(running {path.name} ...)", file=sys.stderr, flush=True)
        text, seconds, ok = run_one(path)
        status |= 0 if ok else 1
        block = [f"### {path.stem} ({seconds:.0f} s)", "", text, ""]
        print("\n".join(block), flush=True)
        report += block
    if args.output:
        Path(args.output).write_text("\n".join(report))
    return status


if __name__ == "__main__":
    sys.exit(main())
