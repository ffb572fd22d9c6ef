"""Faults in flight, with real processes over real MAVLink on loopback: a planner killed
and restarted, a link that goes silent, a vehicle that reboots, a peer that dies, and a
lossy link. Each test bounds its time and stops every process it started by its pid."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from planner.cli.run import score
from planner.flight.simulate import simulate
from planner.scenario import load
from sim_stub.testing import Relay, StubProcess, free_udp_base

# Foreground: each flight waits out a fault (a silent link, a reboot, a dead peer, lossy
# links) against the clock. Among the workers at nice 19, beside the foreground lane, a
# starved test noticed the 2nd measurement late, and the outage then fell inside an
# upload's retries instead of between the planner's link checks.
pytestmark = [pytest.mark.flight, pytest.mark.foreground]

GPHT = [sys.executable, "-m", "planner.cli"]

ONE = """
[scenario]
name = "faults"
seed = 5
agents = {agents}
n_trn = {n_trn}
[field]
kind = "paper"
bounds = [-2.0, 2.0]
[sharing]
mode = "{mode}"
R_c = 0.3
"""


def config(tmp_path: Path, agents: int = 1, mode: str = "none", n_trn: int = 20) -> Path:
    p = tmp_path / "faults.toml"
    p.write_text(ONE.format(agents=agents, mode=mode, n_trn=n_trn))
    return p


def own_measurements(db_path: Path, agent: int) -> list[int]:
    if not db_path.exists():
        return []
    try:
        db = sqlite3.connect(db_path)
        rows = db.execute("SELECT seq FROM measurements WHERE origin=?", (agent,)).fetchall()
        db.close()
        return [r[0] for r in rows]
    except sqlite3.OperationalError:
        return []  # the planner is still creating its tables


def wait_for(cond, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def plan_cmd(cfg: Path, agent: int, port: int, out: Path, *extra) -> list[str]:
    return [*GPHT, "plan", "--config", str(cfg), "--agent", str(agent), "--connect",
            f"udpout:127.0.0.1:{port}", "--out", str(out), *map(str, extra)]


def start(argv: list[str], log: Path) -> subprocess.Popen:
    with open(log, "w") as f:
        return subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT)


def stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def events(db_path: Path) -> list[tuple[str, str]]:
    db = sqlite3.connect(db_path)
    try:
        return db.execute("SELECT kind, text FROM events").fetchall()
    finally:
        db.close()


def assert_complete_once(out: Path, agent: int, n: int = 20) -> None:
    seqs = own_measurements(out / f"agent-{agent}.sqlite", agent)
    assert sorted(seqs) == list(range(n)), seqs  # every measurement once, none twice


@pytest.mark.long
@pytest.mark.timeout(240)
def test_planner_killed_and_restarted_resumes_and_finishes(tmp_path):
    cfg = config(tmp_path)
    out = tmp_path / "run"
    stub = StubProcess("--config", str(cfg), "--speedup", "30", vehicles=1)
    procs: list[subprocess.Popen] = []
    try:
        argv = plan_cmd(cfg, 1, stub.port, out, "--rerun", out)
        first = start(argv, tmp_path / "first.log")
        procs.append(first)
        wait_for(lambda: len(own_measurements(out / "agent-1.sqlite", 1)) >= 6, 120,
                 "six measurements")
        os.kill(first.pid, signal.SIGKILL)
        first.wait(10)
        killed_at = len(own_measurements(out / "agent-1.sqlite", 1))
        second = start(argv, tmp_path / "second.log")
        procs.append(second)
        assert second.wait(180) == 0, (tmp_path / "second.log").read_text()
    finally:
        for p in procs:
            stop(p)
        stub.stop()
    assert 6 <= killed_at < 20
    assert_complete_once(out, 1)
    assert any(k == "resume" for k, _ in events(out / "agent-1.sqlite"))
    s = load(cfg)
    rec, per_agent, _ = score(s, out)
    sim = simulate(s)
    assert per_agent[0]["rmse"] == pytest.approx(sim.agents[0].rmse[-1], rel=0.10)
    assert abs(per_agent[0]["inside_count"] - int(np.sum(sim.agents[0].values > 1))) <= 2
    # The restarted process recorded to a second Rerun file, and replay joins them.
    assert (out / "agent-1.r1.rrd").exists()
    r = subprocess.run([*GPHT, "replay", str(out), "--out", str(tmp_path / "replay")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr


def fly_through_proxy(tmp_path: Path, after: int, fault, speedup: float) -> Path:
    """Fly agent 1 of a one-vehicle scenario through a `Relay` at `speedup`; once `after`
    measurements are stored, call `fault(proxy)`; the planner must then finish with
    status 0."""
    cfg = config(tmp_path)
    out = tmp_path / "run"
    stub = StubProcess("--config", str(cfg), "--speedup", str(speedup), vehicles=1)
    proxy = Relay(stub.port)
    p = None
    try:
        p = start(plan_cmd(cfg, 1, proxy.port, out), tmp_path / "plan.log")
        wait_for(lambda: len(own_measurements(out / "agent-1.sqlite", 1)) >= after, 120,
                 f"{after} measurements")
        fault(proxy)
        assert p.wait(180) == 0, (tmp_path / "plan.log").read_text()
    finally:
        if p is not None:
            stop(p)
        proxy.close()
        stub.stop()
    return out


@pytest.mark.long
@pytest.mark.timeout(240)
def test_link_silent_for_ten_seconds_then_back(tmp_path):
    during: list[int] = []

    def outage(proxy: Relay) -> None:
        proxy.silent = True
        time.sleep(10)
        during.append(len(own_measurements(tmp_path / "run" / "agent-1.sqlite", 1)))
        proxy.silent = False

    # At 15 the vehicle flies on through 150 s of its mission unheard and is still in it
    # when the link comes back (at 20 it would have finished it).
    out = fly_through_proxy(tmp_path, 2, outage, speedup=15)
    assert during[0] < 20
    assert_complete_once(out, 1)
    texts = [t for k, t in events(out / "agent-1.sqlite") if k == "link"]
    assert any("no heartbeat" in t for t in texts) and any("back after" in t for t in texts)


@pytest.mark.timeout(240)
def test_vehicle_reboot_mid_mission(tmp_path):
    from vehicle_io.mav import mavlink

    def reboot(proxy: Relay) -> None:
        mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=191)
        # Armed, ArduPilot reboots only when forced: param6 = 20190226 (GCS_Common.cpp).
        msg = mav.command_long_encode(1, 1, mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 0,
                                      1, 0, 0, 0, 0, 20190226, 0)
        proxy.inject(msg.pack(mav))

    # At 30, as the killed planner's flight: the reboot comes at once, mid-mission.
    out = fly_through_proxy(tmp_path, 5, reboot, speedup=30)
    assert_complete_once(out, 1)
    kinds = [k for k, _ in events(out / "agent-1.sqlite")]
    assert "reboot" in kinds
    uploads = [t for k, t in events(out / "agent-1.sqlite") if k == "upload"]
    assert any(t.startswith("after reboot") for t in uploads)


@pytest.mark.timeout(240)
def test_a_dead_peer_is_like_one_out_of_range(tmp_path):
    cfg = config(tmp_path, agents=2, mode="data")
    out = tmp_path / "run"
    ports = [free_udp_base(1) for _ in range(2)]
    stub = StubProcess("--config", str(cfg), "--speedup", "30", vehicles=2)
    procs = []
    try:
        for i in (1, 2):
            other = ports[2 - i]
            procs.append(start(plan_cmd(cfg, i, stub.port + i - 1, out,
                                        "--listen", f"127.0.0.1:{ports[i - 1]}",
                                        "--peers", f"127.0.0.1:{other}"),
                               tmp_path / f"plan{i}.log"))
        wait_for(lambda: len(own_measurements(out / "agent-2.sqlite", 2)) >= 3, 120,
                 "agent 2 measuring")
        os.kill(procs[1].pid, signal.SIGKILL)
        assert procs[0].wait(180) == 0, (tmp_path / "plan1.log").read_text()
    finally:
        for p in procs:
            stop(p)
        stub.stop()
    assert_complete_once(out, 1)


@pytest.mark.long
@pytest.mark.timeout(420)
def test_lossy_links_complete_and_count_every_measurement_once(tmp_path):
    """20% loss each way and 50 ms latency on every vehicle link (the stub's --loss and
    --latency): the run completes, every measurement is stored once, and every upload
    ended accepted (or verified by download) after any retries."""
    # 12 points each: every step re-uploads the mission through the lossy link, and 20
    # points took 79 s alone (84 s among the test workers), 12 take 57 s. The loss
    # shows on every link either way.
    cfg = config(tmp_path, agents=2, n_trn=12)
    out = tmp_path / "run"
    r = subprocess.run([*GPHT, "run", "--config", str(cfg), "--out", str(out), "--speedup", "10",
                        "--loss", "0.2", "--latency", "50", "--rerun", "off", "--figures", "off"],
                       capture_output=True, text=True, timeout=400)
    assert r.returncode == 0, r.stdout + r.stderr
    summary = json.loads((out / "summary.json").read_text())
    for i in (1, 2):
        assert_complete_once(out, i, n=12)
        db = sqlite3.connect(out / f"agent-{i}.sqlite")
        final = [o for (o,) in db.execute("SELECT outcome FROM uploads")
                 if not o.startswith("retry")]
        assert final and set(final) <= {"accepted", "verified"}
    assert summary["team"]["measurements"] == 24
    # The loss was real: the stub counted packets it dropped each way on each link.
    links = [ln for ln in (out / "stub.log").read_text().splitlines() if " link " in ln]
    assert len(links) == 2
    for ln in links:
        fields = dict(kv.split("=") for kv in ln.split() if "=" in kv)
        assert int(fields["dropped_rx"]) > 0 and int(fields["dropped_tx"]) > 0


LATE_WINDOWS = """
[scenario]
name = "late-window"
seed = 5
agents = 1
n_trn = 12
[field]
kind = "paper"
[sharing]
mode = "none"
[vehicle]
mission_window = 5
"""


@pytest.mark.timeout(240)
def test_a_window_that_reaches_px4_after_it_finished_the_last_one_is_flown(tmp_path):
    """PX4 holds in AUTO.LOITER when it finishes a mission. Through a slow link (150 ms
    each way at speed-up 20: an upload's round trip is 6 s of flight) the vehicle flies
    the last items of a small window before the top-up is in. The top-up went up and was
    made current, the vehicle held on, and the planner waited for it to move, until
    `gpht run` gave up (seen once in `make test`, on a stalled stub). Now the planner
    starts the new mission, and the flight completes."""
    cfg = tmp_path / "late.toml"
    cfg.write_text(LATE_WINDOWS)
    out = tmp_path / "run"
    r = subprocess.run([*GPHT, "run", "--config", str(cfg), "--out", str(out), "--speedup", "20",
                        "--personality", "px4", "--latency", "150", "--timeout", "150",
                        "--rerun", "off", "--figures", "off"],
                       capture_output=True, text=True, timeout=200)
    assert r.returncode == 0, r.stdout + r.stderr
    assert_complete_once(out, 1, n=12)
    assert any(k == "fly-on" for k, _ in events(out / "agent-1.sqlite"))
