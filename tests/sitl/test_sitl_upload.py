"""An upload left open by a planner killed mid-upload, on a real autopilot: the restarted
planner's upload (same link, same ids) takes at its first or second try. PX4 refuses the
new count while it receives the old transfer ("Busy"), and each refused count restarts
its 5 s timeout, so only cancelling the old transfer (what vehicle_io does at that
refusal) lets the next try through; ArduPilot starts the upload again at the new count.
ArduCopter SITL, and PX4 SITL (SIH) where it is built."""

from __future__ import annotations

from pathlib import Path

import pytest
from sitl_support import runner_json

RUNNER = Path(__file__).with_name("upload_runner.py")


@pytest.mark.timeout(300)
def test_an_upload_left_open_gives_way_to_the_next(autopilot, tmp_path):
    got = runner_json(RUNNER, autopilot, tmp_path / "run")
    expected = ["MAV_MISSION_ERROR", "accepted"] if autopilot == "px4" else ["accepted"]
    assert got["tries"] == expected, got
    assert got["on_board"], got
