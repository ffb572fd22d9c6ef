"""A survey area flown on the real stub over MAVLink: the fence goes up before take-off,
the flown path (the stub's own truth log) never enters a no-fly zone nor leaves the
area, the GIS outputs land on the site, and a fence the vehicle refuses keeps it on the
ground."""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import rasterio
import shapely

from planner.flight.fences import fence_of
from planner.scenario import load
from sim_stub.testing import StubProcess
from sim_stub.truth_log import read_events, read_track
from vehicle_io.fence import fence_items
from vehicle_io.geodesy import GeoFrame

# Foreground: the in-flight race these flights check widens with a loaded planner's
# upload latency, so they are not among the parallel tiers' workers; `make test` runs
# them beside those, at the normal priority while the workers run at nice 19. Among the
# workers, their two planners at speedup 50 starved the timing-bound stub and MAVSDK
# tests.
pytestmark = [pytest.mark.flight, pytest.mark.foreground]

REPO = Path(__file__).resolve().parents[1]
GPHT = [sys.executable, "-m", "planner.cli"]


def _site(tmp: Path, extra: str = "", method: str = "gpht") -> Path:
    """missions/site.toml, shorter (2 agents, 14 points each), its files found from tmp."""
    text = (REPO / "missions" / "site.toml").read_text()
    text = text.replace('file = "site.geojson"', f'file = "{REPO / "missions" / "site.geojson"}"')
    text = text.replace("agents = 3", "agents = 2").replace("n_trn = 40", "n_trn = 14")
    text = text.replace('method = "gpht"', f'method = "{method}"')
    p = tmp / "site.toml"
    p.write_text(text + extra)
    return p


def _airborne(track) -> np.ndarray:
    return np.array([(x, y) for _t, x, y, alt in track if alt > 1.0])


def _run(config: Path, out: Path) -> None:
    # Speedup 25, not gpht run's 50: a second the machine lets a planner or the stub
    # wait is then 250 m of flight, not 500 (at 50, beside a loaded machine, the stub
    # once fell 55 simulated seconds behind and a vehicle met the fence).
    r = subprocess.run([*GPHT, "run", "--config", config, "--out", out, "--rerun", "off",
                        "--figures", "off", "--speedup", "25"], capture_output=True, text=True,
                       timeout=280)
    assert r.returncode == 0, r.stdout + r.stderr


def _kept_to_the_area(s, out: Path) -> None:
    """Both vehicles' flown paths (the stub's truth log) stay over the area and off its
    no-fly zones, no fence was breached, and the fence went up before take-off."""
    area = s.area
    outline = shapely.union_all([area.allowed, area.nofly.intersection(
        shapely.box(0, 0, *s.grid.hi))])  # the area itself, no-fly zones and all
    fence = fence_of(area, GeoFrame.from_scenario(s))
    for agent in (1, 2):
        path = _airborne(read_track(out / "truth.jsonl", agent))
        assert len(path) > 100
        line = shapely.LineString(path)
        assert not line.intersects(area.nofly), f"agent {agent} flew over a no-fly zone"
        assert outline.buffer(0.5).contains(line), f"agent {agent} left the area"
        assert read_events(out / "truth.jsonl", agent, "fence_breach") == []
        events = dict(sqlite3.connect(out / f"agent-{agent}.sqlite")
                      .execute("SELECT kind, text FROM events WHERE kind = 'fence'"))
        assert events["fence"].startswith(f"{len(fence_items(fence))} fence item(s)")


@pytest.mark.timeout(300)
@pytest.mark.parametrize("method", ["gpht", "safe", "safe-probe"])
def test_a_site_is_flown_without_entering_a_no_fly_zone(tmp_path, method):
    # `safe-probe` turns at its sentinels (70 times in one flight here) and probes, and
    # each new leg keeps to the same limits.
    config = _site(tmp_path, method=method)
    s = load(config)
    out = tmp_path / "run"
    _run(config, out)
    area = s.area
    _kept_to_the_area(s, out)
    # The GIS outputs are on the site: the estimate is masked off it, the flights start
    # where the stub's vehicles did.
    frame = GeoFrame.from_scenario(s)
    with rasterio.open(out / "estimate.tif") as tif:
        est = tif.read(1)[::-1].ravel()  # rows north to south -> test-grid order
    inside = ~area.forbidden_mask(s.grid).ravel()
    assert np.isnan(est[~inside]).all() and np.isfinite(est[inside]).all()
    flights = json.loads((out / "flights.geojson").read_text())
    paths = {f["properties"]["agent"]: f["geometry"]["coordinates"]
             for f in flights["features"] if f["properties"]["kind"] == "path"}
    for agent in (1, 2):
        x, y = read_track(out / "truth.jsonl", agent)[0][1:3]
        lat, lon, _ = frame.to_geodetic(x, y)
        assert paths[agent][0] == pytest.approx([float(lon), float(lat)], abs=1e-6)


@pytest.mark.timeout(300)
def test_a_small_mission_window_is_topped_up_along_a_routed_leg(tmp_path):
    # A window of 6 items holds a routed leg's via-points and few planned points, so it
    # is topped up at nearly every item. A top-up used to start again at the leg's first
    # via-point, sending the vehicle back along its route, and one due again as soon as
    # it was up went up again at every poll: the vehicles shuttled and the run never
    # ended (about 20,000 uploads a vehicle in 200 s).
    config = _site(tmp_path, method="safe")
    config.write_text(config.read_text().replace(
        "acceptance_m = 1.0", "acceptance_m = 1.0\nmission_window = 6"))
    s = load(config)
    assert s.vehicle.mission_window == 6
    out = tmp_path / "run"
    _run(config, out)
    _kept_to_the_area(s, out)
    for agent in (1, 2):
        db = sqlite3.connect(out / f"agent-{agent}.sqlite")
        own = db.execute("SELECT COUNT(*) FROM measurements WHERE origin = ?", (agent,))
        assert own.fetchone() == (14,)
        refills = db.execute("SELECT COUNT(*) FROM events WHERE kind = 'upload' AND text "
                             "LIKE 'next window%'").fetchone()[0]
        assert 0 < refills <= 10 * 14, refills


@pytest.mark.timeout(120)
def test_a_fence_the_vehicle_refuses_keeps_it_on_the_ground(tmp_path):
    # A no-fly zone of 300 vertices: more fence items than the stub (like an
    # ArduCopter's fence storage) holds.
    t = np.linspace(0.0, 2.0 * np.pi, 300, endpoint=False)
    ring = [[-35.3625 + 0.0001 * np.sin(a), 149.1650 + 0.0001 * np.cos(a)] for a in t]
    config = _site(tmp_path, extra="")
    text = config.read_text().replace(
        "\n[[area.nofly]]", f"\n[[area.nofly]]\npolygon = {json.dumps(ring)}\n\n[[area.nofly]]", 1)
    config.write_text(text)
    truth = tmp_path / "truth.jsonl"
    stub = StubProcess("--config", str(config), "--speedup", "20", "--truth-log", str(truth),
                       vehicles=1)
    try:
        r = subprocess.run([*GPHT, "plan", "--config", str(config), "--agent", "1", "--connect",
                            f"udpout:127.0.0.1:{stub.port}", "--out", str(tmp_path / "o"),
                            "--rerun", "off"], capture_output=True, text=True, timeout=100)
    finally:
        stub.stop()
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert "refused the survey area's fence" in lines[0] and "MAV_MISSION" in lines[0]
    db = sqlite3.connect(tmp_path / "o" / "agent-1.sqlite")
    kinds = {k for (k,) in db.execute("SELECT kind FROM events")}
    assert "takeoff" not in kinds and "error" in kinds
    assert db.execute("SELECT COUNT(*) FROM uploads").fetchone() == (0,)
    assert all(alt <= 0.0 for _t, _x, _y, alt in read_track(truth, 1))  # never left the ground
