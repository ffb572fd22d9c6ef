"""`gpht run` and `gpht plan` end to end against the real stub, over real MAVLink on
loopback: parity with the offline simulator, both personalities, and the failure paths."""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from planner.flight.simulate import simulate
from planner.scenario import load
from sim_stub.testing import StubProcess, ctrl_c_able, free_udp_base
from vehicle_io.missionfiles import read_plan

pytestmark = pytest.mark.flight

GPHT = [sys.executable, "-m", "planner.cli"]

# Sharing off: parity then isolates what flight changes (readings taken where the
# vehicle reached the waypoint); with sharing on, peers' timing differs as well.
PARITY = """
[scenario]
name = "parity"
seed = 3
agents = 2
n_trn = 25
[field]
kind = "paper"
[sharing]
mode = "none"
"""


@pytest.fixture
def parity_config(tmp_path: Path) -> Path:
    p = tmp_path / "parity.toml"
    p.write_text(PARITY)
    return p


def gpht(*args, timeout=240):
    return subprocess.run([*GPHT, *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.long
@pytest.mark.timeout(300)
@pytest.mark.parametrize("personality, method, speedup", [("ardupilot", "gpht", 25),
                                                          ("px4", "gpht", 25),
                                                          ("ardupilot", "safe", 15)])
def test_run_agrees_with_the_offline_sim(parity_config, tmp_path, personality, method,
                                         speedup):
    parity_config.write_text(parity_config.read_text().replace(
        'name = "parity"', f'name = "parity"\nmethod = "{method}"'))
    out = tmp_path / "run"
    # A decision that comes late lets the vehicle pass points unreported, and the flight
    # then parts from the sim. At speedup 50, with the CPUs loaded (three busy loops on
    # two cores, or CI), uploads took up to 360 ms wall, i.e. 18 s of flight, and `safe`
    # missed the 10% in 2 of 5 runs; at 25 it stayed within 3.5% in 3 of 3, and in 6 of 6
    # beside two busy loops, but missed once (+14%) among `make test`'s workers. `safe`,
    # whose step is the dearest, flies at 15.
    # The figures of one case are checked; the others check that --figures off draws none.
    figures = "on" if (personality, method) == ("ardupilot", "gpht") else "off"
    r = gpht("run", "--config", parity_config, "--speedup", speedup, "--out", out,
             "--personality", personality, "--figures", figures)
    assert r.returncode == 0, r.stdout + r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary) == {"team", "agents"} and len(summary["agents"]) == 2
    for key in ("rmse", "l2_error", "inside_count", "inside_intensity", "uploads",
                "mission_time_s", "latency_p50_ms", "latency_p99_ms", "path_exposure",
                "time_above_s", "distance"):
        assert key in summary["team"]
        assert all(key in a for a in summary["agents"])

    sim = simulate(load(parity_config))
    for a, s_agent in zip(summary["agents"], sim.agents, strict=True):
        assert a["measurements"] == 25
        assert a["rmse"] == pytest.approx(s_agent.rmse[-1], rel=0.10)
        assert abs(a["inside_count"] - int(np.sum(s_agent.values > 1.0))) <= 2
        assert a["uploads"] >= 1 and a["mission_time_s"] > 0
        # Distance from the stub's own record of the flight: at least the sim's straight
        # legs, and more only by the turns and detours real flight adds.
        assert 0.9 * s_agent.extra["distance"] <= a["distance"] <= 2 * s_agent.extra["distance"]

    for i in (1, 2):
        plan = read_plan(out / f"agent-{i}.plan")
        assert len([it for it in plan.items if it.command == 16]) >= 25
        db = sqlite3.connect(out / f"agent-{i}.sqlite")
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        assert db.execute("SELECT value FROM meta WHERE key='status'").fetchone()[0] == '"done"'
        own = db.execute("SELECT COUNT(*) FROM measurements WHERE origin=?", (i,)).fetchone()
        assert own[0] == 25
        outcomes = {o for (o,) in db.execute("SELECT outcome FROM uploads")}
        assert outcomes == {"accepted"}
    assert len(list(out.glob("*.png"))) == (5 if figures == "on" else 0)
    assert "team" in r.stdout and "latency_p50_ms" in r.stdout
    # The GIS files (tests/test_gis.py checks their contents): the paths are the stub's
    # tracks, far denser than the 25 measurement points.
    assert (out / "estimate.tif").exists() and (out / "hotspots.geojson").exists()
    flights = json.loads((out / "flights.geojson").read_text())["features"]
    paths = [f for f in flights if f["properties"]["kind"] == "path"]
    assert [f["properties"]["agent"] for f in paths] == [1, 2]
    assert all(len(f["geometry"]["coordinates"]) > 100 for f in paths)
    assert sum(f["properties"]["kind"] == "measurement" for f in flights) == 50

    if method == "safe":
        kinds = {k for i in (1, 2) for (k,) in sqlite3.connect(out / f"agent-{i}.sqlite")
                 .execute("SELECT kind FROM events")}
        assert "reorder" in kinds
    # Every planner recorded to Rerun; replaying the run folder from those files alone
    # re-runs each GP, matches every logged estimate and gives back the run's figures.
    assert (out / "world.rrd").exists() and not (out / "run.rrd").exists()  # no merged copy
    rp = gpht("replay", out, "--out", tmp_path / "replay")
    assert rp.returncode == 0, rp.stdout + rp.stderr
    replayed = json.loads((tmp_path / "replay" / "summary.json").read_text())
    assert replayed["rmse"] == pytest.approx(summary["team"]["rmse"], rel=1e-9)
    assert replayed["inside_count"] == summary["team"]["inside_count"]
    assert replayed["uploads"] == summary["team"]["uploads"]


def assert_failed_cleanly(r, store: Path, words: str):
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], r.stderr
    assert "Traceback" not in r.stderr
    db = sqlite3.connect(store)
    assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    status = json.loads(db.execute("SELECT value FROM meta WHERE key='status'").fetchone()[0])
    assert status.startswith("failed")


@pytest.mark.timeout(60)
def test_plan_without_a_vehicle_fails_with_one_line(parity_config, tmp_path):
    port = free_udp_base(1)
    r = gpht("plan", "--config", parity_config, "--agent", 1, "--connect",
             f"udpout:127.0.0.1:{port}", "--out", tmp_path, "--heartbeat-timeout", 2)
    assert_failed_cleanly(r, tmp_path / "agent-1.sqlite", "no heartbeat")


@pytest.mark.timeout(60)
def test_plan_against_the_wrong_system_id(parity_config, tmp_path):
    stub = StubProcess("--config", str(parity_config), "--speedup", "20", vehicles=1)
    try:
        r = gpht("plan", "--config", parity_config, "--agent", 1, "--system-id", 7,
                 "--connect", f"udpout:127.0.0.1:{stub.port}", "--out", tmp_path,
                 "--heartbeat-timeout", 3)
    finally:
        stub.stop()
    assert_failed_cleanly(r, tmp_path / "agent-1.sqlite", "wrong system id")


@pytest.mark.timeout(120)
def test_plan_whose_mission_is_rejected(parity_config, tmp_path):
    # The vehicle's geofence is a 50 m square; the planner's area is 200 m wide.
    strict = tmp_path / "strict.toml"
    strict.write_text(PARITY + "[world]\nside_m = 50.0\nfence_margin_m = 0.0\n")
    stub = StubProcess("--config", str(strict), "--speedup", "20", vehicles=1)
    try:
        r = gpht("plan", "--config", parity_config, "--agent", 1,
                 "--connect", f"udpout:127.0.0.1:{stub.port}", "--out", tmp_path)
    finally:
        stub.stop()
    assert_failed_cleanly(r, tmp_path / "agent-1.sqlite", "MAV_MISSION_INVALID_PARAM")
    db = sqlite3.connect(tmp_path / "agent-1.sqlite")
    (outcome,) = db.execute("SELECT outcome FROM uploads").fetchone()
    assert outcome.startswith("failed")


def children_of(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True,
                         text=True).stdout
    return [int(p) for p in out.split()]


def measured(db: Path) -> int:
    """Measurements in a planner's store so far (0 before it has created its tables)."""
    if not db.exists():
        return 0
    try:
        return sqlite3.connect(db).execute("SELECT COUNT(*) FROM measurements").fetchone()[0]
    except sqlite3.OperationalError:
        return 0  # the planner is still creating its tables


def alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.timeout(120)
def test_ctrl_c_stops_every_process_and_leaves_a_readable_folder(parity_config, tmp_path):
    import os
    import signal
    import time

    out = tmp_path / "run"
    kids: list[int] = []
    # A long plan: the run is interrupted after 2 measurements, and 25 points at speedup
    # 20 were seen to finish first on a loaded machine.
    parity_config.write_text(parity_config.read_text().replace("n_trn = 25", "n_trn = 200"))
    p = subprocess.Popen([*GPHT, "run", "--config", str(parity_config), "--speedup", "20",
                          "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         text=True, preexec_fn=ctrl_c_able)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            kids = children_of(p.pid)
            # Agent 2 too has measured: under load one planner was seen starting seconds
            # after the other, and its store then had nothing to keep.
            if len(kids) == 3 and measured(out / "agent-1.sqlite") >= 2 \
                    and measured(out / "agent-2.sqlite") >= 1:
                break
            time.sleep(0.2)
        assert len(kids) == 3, "expected a stub and two planners"
        p.send_signal(signal.SIGINT)
        output, _ = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        for k in kids:  # whatever happened above, leave nothing running
            if alive(k):
                os.kill(k, signal.SIGKILL)
    assert p.returncode == 130
    assert "interrupted" in output and "Traceback" not in output
    time.sleep(0.5)
    assert not [k for k in kids if alive(k)]
    for i in (1, 2):
        db = sqlite3.connect(out / f"agent-{i}.sqlite")
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        assert db.execute("SELECT COUNT(*) FROM measurements").fetchone()[0] >= 1


@pytest.mark.timeout(300)
def test_run_signed_with_authenticated_peers(tmp_path):
    """`gpht run --signing-key --peer-key`: the stub and every planner sign their MAVLink,
    the planners authenticate their peer messages, and the run completes with sharing."""
    cfg = tmp_path / "shared.toml"
    cfg.write_text(PARITY.replace('mode = "none"', 'mode = "data"\nR_c = 0.5'))
    key, peer_key = tmp_path / "mav.hex", tmp_path / "peer.hex"
    key.write_text(bytes(range(32)).hex() + "\n")
    peer_key.write_text(bytes(range(100, 132)).hex())
    out = tmp_path / "run"
    r = gpht("run", "--config", cfg, "--speedup", 100, "--out", out, "--rerun", "off",
             "--figures", "off", "--signing-key", key, "--peer-key", peer_key)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "signed" in (out / "stub.log").read_text()
    assert key.read_text().strip() not in r.stdout + (out / "stub.log").read_text()
    peers_seen = 0
    for i in (1, 2):
        db = sqlite3.connect(out / f"agent-{i}.sqlite")
        other = db.execute("SELECT COUNT(*) FROM measurements WHERE origin != ?", (i,))
        peers_seen += other.fetchone()[0]
    assert peers_seen > 0  # authenticated peer measurements were applied


def test_bad_key_file_is_one_line_exit_2(parity_config, tmp_path):
    bad = tmp_path / "bad.hex"
    bad.write_text("not a key")
    for cmd in (["run", "--config", parity_config], ["plan", "--config", parity_config,
                                                     "--agent", 1, "--connect", "udpout:x:1"]):
        r = gpht(*cmd, "--signing-key", bad, "--out", tmp_path / "o")
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert "not a key" not in r.stderr


def test_plan_bad_arguments_are_one_line_exit_2_and_write_nothing(parity_config, tmp_path):
    port = free_udp_base(1)
    for args, says in ((["--agent", 9], "--agent: must be 1..2"),
                       (["--agent", 1, "--peers", "nowhere"], "--peers: expected HOST:PORT"),
                       (["--agent", 1, "--connect", "tcp:nohost"], "expected tcp:HOST:PORT")):
        r = gpht("plan", "--config", parity_config, "--connect", f"udpout:127.0.0.1:{port}",
                 *args, "--out", tmp_path / "o")
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1, r.stderr
        assert lines[0].startswith("gpht: error: ") and says in lines[0]
    assert not (tmp_path / "o").exists()


def test_plan_with_its_peer_port_taken_says_so_in_one_line(parity_config, tmp_path):
    """A --listen port another program holds ends `gpht plan` in one line naming it (it
    was a traceback from the socket's bind)."""
    import socket

    held = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    held.bind(("127.0.0.1", 0))
    try:
        port = held.getsockname()[1]
        r = gpht("plan", "--config", parity_config, "--agent", 1, "--connect",
                 f"udpout:127.0.0.1:{free_udp_base(1)}", "--listen", f"127.0.0.1:{port}",
                 "--out", tmp_path / "o", "--rerun", "off", timeout=60)
    finally:
        held.close()
    lines = r.stderr.strip().splitlines()
    assert r.returncode != 0 and len(lines) == 1, r.stderr
    assert lines[0].startswith("gpht: error: ") and f"--listen 127.0.0.1:{port}" in lines[0]
    assert "in use" in lines[0]


def _children(pid: int) -> list[int]:
    with open(f"/proc/{pid}/task/{pid}/children") as f:
        return [int(c) for c in f.read().split()]


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ")[1][0] != "Z"  # a zombie has exited
    except FileNotFoundError:
        return False


def _proc_children_known() -> bool:
    import os

    return os.path.exists(f"/proc/{os.getpid()}/task/{os.getpid()}/children")


@pytest.mark.skipif(not _proc_children_known(),
                    reason="needs Linux's /proc/PID/task/PID/children (and prctl)")
@pytest.mark.timeout(120)
def test_a_run_killed_outright_leaves_no_process(parity_config, tmp_path):
    """SIGKILL to `gpht run` (a test's timeout does that) gives it no chance to stop its
    stub and planners: they end by themselves (parent-death signal)."""
    import os
    import signal
    import time

    run = subprocess.Popen([*GPHT, "run", "--config", str(parity_config), "--speedup", "2",
                            "--out", str(tmp_path / "run"), "--rerun", "off"],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        kids: list[int] = []
        while len(kids) < 3 and time.monotonic() < deadline:  # the stub and 2 planners
            time.sleep(0.2)
            kids = _children(run.pid)
        assert len(kids) == 3, kids
    finally:
        os.kill(run.pid, signal.SIGKILL)
        run.wait()
    deadline = time.monotonic() + 30
    while any(map(_alive, kids)) and time.monotonic() < deadline:
        time.sleep(0.2)
    left = [k for k in kids if _alive(k)]
    for k in left:  # do not leave them to the next test either
        os.kill(k, signal.SIGKILL)
    assert not left, f"still running after their parent was killed: {left}"
