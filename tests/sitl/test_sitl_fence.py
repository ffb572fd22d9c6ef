"""A geofence on a real autopilot through vehicle_io: uploaded, downloaded back equal
(to the wire's 1e-7 degree), enabled, and its parameters read back (PARAM_REQUEST_READ).
ArduCopter SITL, and PX4 SITL (SIH) where it is built."""

from __future__ import annotations

from pathlib import Path

import pytest
from sitl_support import runner_json

RUNNER = Path(__file__).with_name("fence_runner.py")


def close(a, b) -> bool:
    """Nested lists of numbers equal within 1e-7 (degrees) and float32 radii."""
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(close(x, y) for x, y in zip(a, b, strict=True))
    return abs(a - b) <= 1e-7 + 1e-6 * abs(a)


@pytest.mark.timeout(300)
def test_fence_round_trip_and_enable(autopilot, tmp_path):
    got = runner_json(RUNNER, autopilot, tmp_path / "run")
    assert got["sent"] == 4 + 4 + 1
    for key in ("inclusions", "exclusions", "circles"):
        assert close(got["back"][key], got["fence"][key]), (key, got)
    if autopilot == "ardupilot":
        p = got["params"]
        assert p["FENCE_ENABLE"] == 1 and p["FENCE_ACTION"] == 1
        assert int(p["FENCE_TYPE"]) & 4  # the polygon fences, with what was configured
        assert not int(p["FENCE_TYPE"]) & 2  # but not the stock circle round home
    else:
        assert got["params"] == {"GF_ACTION": 3}  # Return
