"""Real autopilots fly the planner: one agent with `gpht plan` (ArduCopter over TCP,
PX4 over UDP), one with a method that senses on the way (`safe-probe`), a planner killed
and resumed, an autopilot rebooted mid-mission, and the 4-agent team with sharing
through `gpht run --sitl` / `--sitl-px4`. Stock parameters:
nothing is tuned for the planner."""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest
from sitl_support import REPO, runner, speedup_of

from planner.flight import sitl

ONE = """
[scenario]
name = "sitl-one"
seed = 5
agents = 1
n_trn = 8
method = "gpht"
[domain]
grid = 40
[field]
kind = "paper"
[sharing]
mode = "none"
[world]
origin = [-35.363262, 149.165237, 584.0]
side_m = 120.0
altitude_m = 15.0
[vehicle]
speed_m_s = 8.0
acceptance_m = 1.0
"""

# Home clear of the field's hot regions, where a vehicle climbing would take a dose no
# method can avoid, and the readings on the way heeded.
SENSE = ONE.replace('name = "sitl-one"', 'name = "sitl-sense"').replace(
    'method = "gpht"', 'method = "safe-probe"').replace(
    "altitude_m = 15.0", "altitude_m = 15.0\nhomes = [[0.95, 0.95]]")

TEAM = ONE.replace('name = "sitl-one"', 'name = "sitl-team"').replace(
    "agents = 1", "agents = 4").replace('mode = "none"', 'mode = "data"\nR_c = 0.5').replace(
    "n_trn = 8", "n_trn = 6")


# The surveyed site (missions/site.toml: a field by SITL's default home, a building and
# a road to keep out of), one vehicle, in windows of 6 items: with the road's via-points
# a window holds few planned points and is topped up at nearly every item.
_site = (REPO / "missions" / "site.toml").read_text()
SITE = _site.replace('file = "site.geojson"',
                     f'file = "{REPO / "missions" / "site.geojson"}"').replace(
    "agents = 3", "agents = 1").replace("n_trn = 40", "n_trn = 8").replace(
    'method = "gpht"', 'method = "safe"').replace(
    "acceptance_m = 1.0", "acceptance_m = 1.0\nmission_window = 6")


def logs(r: subprocess.CompletedProcess, out: Path) -> str:
    """What went wrong, for an assertion message: the runner's and the planner's output."""
    log = out / "agent-1.log"
    return r.stdout + r.stderr + (log.read_text() if log.exists() else "")


def store(out: Path, agent: int = 1) -> sqlite3.Connection:
    return sqlite3.connect(out / f"agent-{agent}.sqlite")


def own(db: sqlite3.Connection, agent: int = 1) -> list[int]:
    return [s for (s,) in db.execute("SELECT seq FROM measurements WHERE origin = ? "
                                     "ORDER BY seq", (agent,))]


def kinds(db: sqlite3.Connection) -> list[str]:
    return [k for (k,) in db.execute("SELECT kind FROM events ORDER BY id")]


def check_flown(out: Path, n: int) -> sqlite3.Connection:
    db = store(out)
    assert own(db) == list(range(n)), "each point measured exactly once"
    assert dict(db.execute("SELECT key, value FROM meta"))["status"] == '"done"'
    assert "landed" in kinds(db)
    assert (out / "agent-1.plan").exists()
    # Readings are the field at the positions the vehicle reported: its track is stored
    assert db.execute("SELECT COUNT(*) FROM track").fetchone()[0] > 50
    return db



def fly(case: str, autopilot: str, tmp_path: Path, scenario: str
        ) -> tuple[str, sqlite3.Connection]:
    """Case `case` of the SITL runner on `scenario` (TOML text), one agent of 8 points:
    the runner's output and the planner's store, checked as flown (`check_flown`)."""
    cfg = tmp_path / "scenario.toml"
    cfg.write_text(scenario)
    out = tmp_path / "run"
    r = runner(case, autopilot, cfg, out, speedup_of(autopilot))
    assert r.returncode == 0, logs(r, out)
    return r.stdout, check_flown(out, 8)

@pytest.mark.timeout(600)
def test_one_agent_flies_the_mission(autopilot, tmp_path):
    _, db = fly("one", autopilot, tmp_path, ONE)
    ups = list(db.execute("SELECT outcome, transfer FROM uploads"))
    assert ups and all(o in ("accepted", "verified") for o, _ in ups if not o.startswith("retry"))
    if autopilot == "px4":  # PX4 takes whole missions only
        assert all(t == "full" for _, t in ups)


@pytest.mark.timeout(600)
def test_one_agent_senses_on_the_way(autopilot, tmp_path):
    """SITL has no sensor: the planner's virtual sensor reads the field along the track
    the autopilot reports, and each such reading goes to `planner.core.agent.sense`."""
    _, db = fly("one", autopilot, tmp_path, SENSE)
    assert db.execute("SELECT COUNT(*) FROM sentinels").fetchone()[0] > 0
    events = db.execute("SELECT kind, text FROM events ORDER BY id").fetchall()
    turns = [k for k, (kind, _) in enumerate(events) if kind == "sentinel"]
    assert turns, "a sentinel changed the plan"
    for k in turns:  # and its mission went up
        upload = next(text for kind, text in events[k + 1:] if kind == "upload")
        assert upload.startswith("sentinel:")
    assert all(o in ("accepted", "verified") for (o,) in db.execute(
        "SELECT outcome FROM uploads") if not o.startswith("retry"))


@pytest.mark.timeout(600)
def test_a_survey_area_in_small_windows(autopilot, tmp_path):
    """A top-up starts where the vehicle is going: one that began again at the route's
    first via-point sent the stub's vehicles back and forth without end."""
    _, db = fly("one", autopilot, tmp_path, SITE)
    assert "fence" in kinds(db)
    refills = [t for (t,) in db.execute("SELECT text FROM events WHERE kind = 'upload' "
                                        "AND text LIKE 'next window%'")]
    assert 0 < len(refills) <= 10 * 8, len(refills)


@pytest.mark.timeout(600)
def test_planner_killed_and_resumed(autopilot, tmp_path):
    """With `safe-probe`, whose restart needs its sentinels and its snapshot too (a
    restarted one that lost its snapshot once crashed here on ArduCopter)."""
    stdout, db = fly("kill", autopilot, tmp_path, SENSE)
    assert "planner killed" in stdout
    assert "resume" in kinds(db)
    assert db.execute("SELECT COUNT(*) FROM sentinels").fetchone()[0] > 0


@pytest.mark.timeout(600)
def test_autopilot_rebooted_mid_mission(autopilot, tmp_path):
    stdout, db = fly("reboot", autopilot, tmp_path, ONE)
    if autopilot == "px4":
        # PX4 refuses to reboot an armed vehicle (MAV_RESULT_DENIED), forced or not
        assert "reboot ack 2" in stdout and "reboot" not in kinds(db)
        return
    assert "reboot ack 0" in stdout
    assert "reboot" in kinds(db)
    uploads = [t for (t,) in db.execute("SELECT text FROM events WHERE kind = 'upload'")]
    assert any(t.startswith("after reboot") for t in uploads)


@pytest.mark.timeout(900)
def test_team_of_four_with_sharing(autopilot, tmp_path):
    cfg = tmp_path / "team.toml"
    cfg.write_text(TEAM)
    out = tmp_path / "run"
    flag = (["--sitl", *map(str, sitl.found_arducopter())] if autopilot == "ardupilot"
            else ["--sitl-px4", str(sitl.found_px4())])
    if autopilot == "ardupilot":
        flag.insert(2, "--sitl-defaults")
    # ArduCopter SITL runs in lockstep (a slow machine only slows it down); PX4's SIH runs
    # against the clock, and four at a high speedup starve each other's sensors on 2 cores
    # ("Accel #0 fail: TIMEOUT", no home): at 3 they flew here on a quiet machine and
    # failed under other heavy jobs, so the team flies at 2.
    speedup = "10" if autopilot == "ardupilot" else "2"
    r = subprocess.run([sys.executable, "-m", "planner.cli", "run", "--config", str(cfg), *flag,
                        "--speedup", speedup, "--out", str(out), "--timeout", "600"],
                       capture_output=True, text=True, timeout=800, cwd=REPO)
    assert r.returncode == 0, r.stdout + r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["agents"]) == 4
    for a in summary["agents"]:
        assert a["measurements"] == 6
        assert a["distance"] > 0  # from the vehicle's own reported track
    met = sum(kinds(store(out, i)).count("peers") for i in range(1, 5))
    assert met > 0, "agents within R_c shared their measurements"
    for i in range(1, 5):
        assert (out / f"sitl-{i}").is_dir()
