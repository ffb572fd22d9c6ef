"""A method that senses on the way flies: `gpht run` with `safe-probe` against the real
stub, whose sensor streams NAMED_VALUE_FLOAT readings at 2 Hz of simulated time besides
the reading at each reached waypoint. The planner process hands those readings to the
same `planner.core.agent.sense` the offline simulator calls (`planner.flight.sensing`):
a sentinel is stored, its new plan goes up at once, and the team keeps out of the hot
regions in flight as it does offline, though less well (the vehicle turns only after
the decision and the upload, and brakes at 5 m/s^2, where the simulator turns at once).
"""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys

import pytest

from planner.flight.simulate import simulate
from planner.scenario import load

# In the foreground lane, beside the parallel tiers at the normal priority, as the site
# flights: a sentinel turns the vehicle one decision and upload later on a loaded
# planner, and among the workers at nice 19 one flight took 8 points inside where these
# take 4-6.
pytestmark = [pytest.mark.flight, pytest.mark.foreground]

# The paper's field, homes clear of its hot regions (a vehicle climbing inside one
# would take a dose no method can avoid), sharing on.
SCENARIO = """
[scenario]
name = "sense-flight"
seed = 3
agents = 2
n_trn = 20
method = "safe-probe"
[domain]
grid = 40
[field]
kind = "paper"
[sharing]
mode = "data"
[world]
homes = [[0.95, 0.95], [0.95, 0.05]]
"""


@pytest.mark.timeout(300)
def test_safe_probe_flies_and_its_sentinels_turn_the_vehicles(tmp_path):
    cfg = tmp_path / "sense.toml"
    cfg.write_text(SCENARIO)
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "planner.cli", "run", "--config", str(cfg),
                        "--speedup", "5", "--out", str(out), "--figures", "off"],
                       capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stdout + r.stderr
    team = json.loads((out / "summary.json").read_text())["team"]
    assert team["measurements"] == 40
    turned = 0
    for i in (1, 2):
        db = sqlite3.connect(out / f"agent-{i}.sqlite")
        own = [s for (s,) in db.execute("SELECT seq FROM measurements WHERE origin = ? "
                                        "ORDER BY seq", (i,))]
        assert own == list(range(20)), "each point measured once"
        sentinels = db.execute("SELECT value FROM sentinels").fetchall()
        assert sentinels and all(v > 0.8 for (v,) in sentinels)  # sentinel = 0.8 x 1.0
        events = db.execute("SELECT kind, text FROM events ORDER BY id").fetchall()
        # Each sentinel that changed the plan is followed by its upload, accepted.
        # (A "set-current" may come between: the vehicle passed the point meanwhile.)
        for k, (kind, _) in enumerate(events):
            if kind == "sentinel":
                turned += 1
                upload = next(text for kind, text in events[k + 1:] if kind == "upload")
                assert upload.startswith("sentinel:") and "accepted" in upload
        assert {o for (o,) in db.execute("SELECT outcome FROM uploads")} == {"accepted"}
    assert turned >= 2
    # Offline, GP-HT on the same team and field takes a dose of 92 here, and safe-probe
    # 7. Flights of safe-probe vary: 15-40 in three at once at this speedup, 28-49 at
    # speedup 10, where the stub's positions (capped at about 10 a wall second) come
    # 0.9 s of flight apart and a reading waits for the one after it; GP-HT's own flight
    # took 104.
    s = load(cfg)
    gpht = simulate(s, "gpht")
    gpht_exposure = sum(a.extra["path_exposure"] for a in gpht.agents)
    gpht_inside = sum(int((a.values > 1.0).sum()) for a in gpht.agents)
    assert team["path_exposure"] < 0.6 * gpht_exposure, (team["path_exposure"], gpht_exposure)
    assert team["inside_count"] <= gpht_inside
