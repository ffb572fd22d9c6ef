"""SITL tests: they fly real autopilots (ArduCopter SITL, PX4 SITL with SIH).

They run when SITL is found (`planner.flight.sitl.found_arducopter` / `found_px4`: the variables
GPHT_SITL_ARDUCOPTER + GPHT_SITL_DEFAULTS and GPHT_SITL_PX4_BUILD, or the default build
folder ~/.cache/gpht/sitl, see docs/sitl.md) and skip with that reason otherwise; with
GPHT_REQUIRE_SITL=1 (`make test-sitl`) a missing SITL fails instead. Everything SITL
and its clients do happens inside a private network namespace (`unshare -n`).
"""

from __future__ import annotations

import os

import pytest
from sitl_support import missing

AUTOPILOTS = ("ardupilot", "px4")


def pytest_collection_modifyitems(items):
    for item in items:
        if "tests/sitl/" in str(item.fspath).replace(os.sep, "/"):
            item.add_marker(pytest.mark.sitl)


@pytest.fixture(params=AUTOPILOTS)
def autopilot(request) -> str:
    why = missing(request.param)
    if why:
        if os.environ.get("GPHT_REQUIRE_SITL") == "1":
            pytest.fail(why)
        pytest.skip(why)
    return request.param
