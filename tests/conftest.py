"""Shared by every test run, with or without Blender."""

import os
import sys

import pytest
from hypothesis import settings

# CI must not depend on luck: the same examples every run (and no deadline on a loaded 2-core VM).
# Locally, HYPOTHESIS_PROFILE=explore searches new examples.
settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True)
settings.register_profile("explore", deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

_exit_status = {}


def pytest_sessionfinish(session, exitstatus):
    _exit_status["value"] = int(exitstatus)


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config):
    # bpy 4.x as a module fails while the interpreter shuts down once any property with an update callback
    # was registered (seen with a one-property PropertyGroup: 4.2 crashes, 4.5 hangs; 5.0 and 5.3 do not).
    # Everything is reported by now, so leave with pytest's own status.
    bpy = sys.modules.get("bpy")
    if bpy is not None and bpy.app.version < (5, 0, 0):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(_exit_status.get("value", 1))
