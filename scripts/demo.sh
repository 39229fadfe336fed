#!/usr/bin/env bash
# The main job: build the hexapod sample scene, walk and bake it, and write pictures and a report.
# Sets up what it needs on first run (Blender 5.0 as a bpy module in a virtual environment).
set -euo pipefail
cd "$(dirname "$0")/.."
output=${1:-demo_output}
python=$(scripts/env.sh blender-5.0)/bin/python
if ! "$python" -c "import procedural_legs.demo" 2>/dev/null; then
    echo "The demo does not exist yet (issue 'Sample scenes, the demo, and pictures'); nothing was run." >&2
    exit 1
fi
exec "$python" -m procedural_legs demo --output "$output"
