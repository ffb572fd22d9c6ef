"""The whole loop's figures: `gpht run` on the paper scenario (4 vehicles on loopback, the
stub at its default speedup), its decision latency (reached event to new mission
accepted, over every re-upload of every planner, from `summary.json`) and its wall time;
then the same for a team of 16 vehicles (missions/team16.toml), which must complete.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import tempfile
import time
from pathlib import Path

from bench.report import line
from planner.flight.processes import gpht_command

REPO = Path(__file__).resolve().parent.parent
CONFIG = REPO / "missions" / "paper.toml"
TEAM16 = REPO / "missions" / "team16.toml"
RUN_TIMEOUT_S = 300.0  # gpht run's own bound; the target is 120 s
TEAM16_TIMEOUT_S = 900.0
P50_MS, P99_MS, WALL_S = 50.0, 200.0, 120.0


def _gpht_run(out: Path, config: Path = CONFIG, timeout: float = RUN_TIMEOUT_S
              ) -> tuple[int, str, float]:
    """Run `gpht run` into `out`; (exit status, output, wall seconds). On overrun send
    SIGINT, on which gpht run stops every process it started, and only then SIGKILL."""
    argv = gpht_command("run", "--config", config, "--out", out, "--timeout", timeout)
    start = time.monotonic()
    p = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})  # fmt: skip
    try:
        output, _ = p.communicate(timeout=timeout + 60)
    except subprocess.TimeoutExpired:
        os.kill(p.pid, signal.SIGINT)
        try:
            output, _ = p.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            os.kill(p.pid, signal.SIGKILL)
            output, _ = p.communicate()
    return p.returncode, output, time.monotonic() - start


def run() -> None:
    # Latency is mostly scheduling: say how busy the machine was when the run started.
    load = f"load {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    with tempfile.TemporaryDirectory(prefix="gpht-bench-run-") as tmp:
        out = Path(tmp) / "run"
        status, output, wall = _gpht_run(out)
        summary = out / "summary.json"
        if status != 0 or not summary.exists():
            last = output.strip().splitlines()[-1] if output.strip() else "no output"
            line("gpht run, missions/paper.toml", f"exit {status}", last, False)
            return
        team = json.loads(summary.read_text())["team"]
    p50, p99 = team["latency_p50_ms"], team["latency_p99_ms"]
    uploads = f"{team['uploads']:.0f} uploads, 4 vehicles, default speedup, {load}"
    line(f"decision latency p50 (target < {P50_MS:g} ms)", f"{p50:.1f} ms", uploads,
         math.isfinite(p50) and p50 < P50_MS)  # fmt: skip
    line(f"decision latency p99 (target < {P99_MS:g} ms)", f"{p99:.1f} ms", uploads,
         math.isfinite(p99) and p99 < P99_MS)  # fmt: skip
    line(f"gpht run wall time, paper.toml (target < {WALL_S:g} s)", f"{wall:.1f} s",
         f"{team['measurements']:.0f} measurements, mission {team['mission_time_s']:.0f} s "
         "simulated", wall < WALL_S)  # fmt: skip
    team16()


def team16() -> None:
    """16 vehicles and 16 planner processes on this machine: it completes, and how fast."""
    load = f"load {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    with tempfile.TemporaryDirectory(prefix="gpht-bench-run16-") as tmp:
        out = Path(tmp) / "run"
        status, output, wall = _gpht_run(out, TEAM16, TEAM16_TIMEOUT_S)
        summary = out / "summary.json"
        if status != 0 or not summary.exists():
            last = output.strip().splitlines()[-1] if output.strip() else "no output"
            line("gpht run, missions/team16.toml (16 vehicles)", f"exit {status}", last, False)
            return
        team = json.loads(summary.read_text())["team"]
    line("gpht run, 16 vehicles (team16.toml): completes", f"{wall:.1f} s",
         f"wall; {team['measurements']:.0f} measurements, {team['uploads']:.0f} uploads, "
         f"{load}", True)
    print(f"       16 vehicles: decision latency p50 {team['latency_p50_ms']:.1f} ms, "
          f"p99 {team['latency_p99_ms']:.1f} ms", flush=True)


if __name__ == "__main__":
    run()
