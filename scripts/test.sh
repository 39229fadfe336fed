#!/usr/bin/env bash
# Sets up what it needs (first run: five virtual environments, Blender 5.0, 4.2 LTS, 4.5 LTS and 5.3 as bpy
# modules) and runs every test: ruff, the core without Blender, then the whole suite on Blender 5.0, on 4.2 LTS
# (the oldest supported, legacy Action API), on 4.5 LTS (both Action APIs) and on 5.3 (the newest bpy, Python
# 3.13, numpy 2).
# Extra arguments go to every pytest run (for example -x or -k NAME).
set -uo pipefail
cd "$(dirname "$0")/.."
reports=$(mktemp -d)
trap 'rm -rf "$reports"' EXIT
status=0

core=$(scripts/env.sh core) || exit 1
blender50=$(scripts/env.sh blender-5.0) || exit 1
blender42=$(scripts/env.sh blender-4.2) || exit 1
blender45=$(scripts/env.sh blender-4.5) || exit 1
blender53=$(scripts/env.sh blender-5.3)
case $? in
    0) ;;
    3) blender53="" ;;  # no Python 3.13 on this machine: said below, the other suites still run
    *) exit 1 ;;
esac

echo "== ruff"
"$core/bin/ruff" check . || status=1

run() {  # run REPORT PYTHON ARGS...: one pytest process, its results kept for the total
    local report=$1 python=$2
    shift 2
    "$python" -m pytest -q -p no:cacheprovider --junitxml="$reports/$report.xml" "$@"
    local code=$?
    # 5: nothing selected in this file (a -k NAME from the command line); the closing line still fails a
    # whole suite in which nothing ran
    [ $code -eq 0 ] || [ $code -eq 5 ] || { echo "!! $report: pytest exit $code"; status=1; }
}
suite() {  # suite NAME PYTHON: the core tests in one process, then every Blender test file in a process of
    # its own: a fresh Blender per file, as a user's session is (Blender 4.2's glTF exporter was seen to
    # crash in frame_set after some 200 tests of other files in one process, never in a file on its own)
    local name=$1 python=$2
    echo "== $name"
    run "$name--core" "$python" tests/core "${extra[@]}"
    for file in tests/blender/test_*.py; do
        run "$name--$(basename "$file" .py)" "$python" "$file" "${extra[@]}"
    done
}
extra=("$@")
run core-without-blender "$core/bin/python" tests/core "${extra[@]}"
suite blender-5.0 "$blender50/bin/python"
suite blender-4.2 "$blender42/bin/python"
suite blender-4.5 "$blender45/bin/python"
if [ -n "$blender53" ]; then
    suite blender-5.3 "$blender53/bin/python"
else
    echo "== blender-5.3 NOT RUN: it needs Python 3.13 (python3.13 on PATH or installed by pyenv)"
fi

# One closing line over all runs; a run that executed no test fails the whole job.
"$core/bin/python" - "$reports" <<'PY' || status=1
import sys, pathlib, xml.etree.ElementTree as ET
passed = failed = skipped = 0
ran = {}
for report in sorted(pathlib.Path(sys.argv[1]).glob("*.xml")):
    suites = ET.parse(report).getroot()
    suites = [suites] if suites.tag == "testsuite" else list(suites)
    tests = sum(int(s.get("tests", 0)) for s in suites)
    bad = sum(int(s.get("failures", 0)) + int(s.get("errors", 0)) for s in suites)
    skip = sum(int(s.get("skipped", 0)) for s in suites)
    suite = report.stem.split("--")[0]
    ran[suite] = ran.get(suite, 0) + tests
    passed += tests - bad - skip
    failed += bad
    skipped += skip
empty = [name for name, tests in ran.items() if tests == 0]
for name in empty:
    print(f"no test ran in {name}")
print(f"total: {passed} passed, {failed} failed, {skipped} skipped")
sys.exit(1 if failed or empty or passed == 0 else 0)
PY
exit $status
