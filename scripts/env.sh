#!/usr/bin/env bash
# Usage: scripts/env.sh NAME   (NAME: core, blender-5.0, blender-4.2, blender-4.5, blender-5.3)
# Prints the path of a virtual environment holding requirements/NAME.txt, creating it when missing.
# Exit status 3: the Python version the requirements ask for is not installed.
# Environments live outside the checkout, keyed by the requirements' content, so a clean clone reuses
# them on the same machine and a changed pin builds a new one.
set -euo pipefail
name=${1:?usage: scripts/env.sh NAME}
root=$(cd "$(dirname "$0")/.." && pwd)
req="$root/requirements/$name.txt"
[ -f "$req" ] || { echo "env.sh: no requirements/$name.txt" >&2; exit 2; }
# The Python a requirements file asks for on a "# python: X.Y" line (bpy wheels exist for one version each),
# else 3.11 (or PROCEDURAL_LEGS_PYTHON).
wanted=$(sed -n 's/^# python: *\([0-9.]*\).*/\1/p' "$req" | head -n 1)
if [ -n "$wanted" ]; then
    python=python$wanted
    if ! "$python" -c "" 2>/dev/null; then  # not on PATH (or a pyenv shim of a version not selected)
        python=$(ls -d "${PYENV_ROOT:-$HOME/.pyenv}"/versions/"$wanted"*/bin/python"$wanted" 2>/dev/null | tail -n 1 || true)
        [ -n "$python" ] || { echo "env.sh: $name needs Python $wanted (python$wanted not found)" >&2; exit 3; }
    fi
else
    python=${PROCEDURAL_LEGS_PYTHON:-python3.11}
    command -v "$python" >/dev/null || python=python3
fi
key=$(cat "$root/requirements/dev.txt" "$req" | sha256sum | cut -c1-12)
base=${PROCEDURAL_LEGS_VENVS:-${XDG_CACHE_HOME:-$HOME/.cache}/procedural_legs/venvs}
venv="$base/$name-$key"
if [ ! -f "$venv/.complete" ]; then
    echo "env.sh: creating $venv (first run downloads Blender's bpy module, about 1 GB)" >&2
    rm -rf "$venv"
    mkdir -p "$base"
    "$python" -m venv "$venv" >&2
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$req" >&2
    touch "$venv/.complete"
fi
echo "$venv"
