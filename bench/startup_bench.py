"""Start-up: how soon the command line answers, and how soon a child planner talks.

`gpht run` starts one `gpht plan` per vehicle, and a user types `gpht --help`: both pay
for Python and for what the CLI imports before it does anything. The CLI imports a
subcommand's module only when that subcommand runs (planner/cli/__init__.py). Figures,
best of 5 on this machine (target under 0.3 s each):

* `gpht --help`: process start to exit;
* `gpht plan`: process start to its first MAVLink datagram (its GCS heartbeat) on a
  loopback UDP socket, which is when it starts looking for its vehicle.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.report import line

REPO = Path(__file__).resolve().parent.parent
TARGET_S = 0.3
RUNS = 5
GPHT = [sys.executable, "-m", "planner.cli"]


def help_time() -> float:
    start = time.perf_counter()
    subprocess.run([*GPHT, "--help"], capture_output=True, check=True, cwd=REPO)
    return time.perf_counter() - start


def plan_time(config: Path, out: Path) -> float:
    """Spawn to the first datagram from a `gpht plan` pointed at our socket."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(10.0)
        port = sock.getsockname()[1]
        start = time.perf_counter()
        child = subprocess.Popen([*GPHT, "plan", "--config", str(config), "--agent", "1",
                                  "--connect", f"udpout:127.0.0.1:{port}", "--out", str(out),
                                  "--rerun", "off"],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=REPO)
        try:
            sock.recvfrom(65535)
            return time.perf_counter() - start
        finally:
            child.kill()
            child.wait()


def run() -> None:
    load = f"load {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    t_help = min(help_time() for _ in range(RUNS))
    line(f"gpht --help start to exit (target < {TARGET_S:g} s)", f"{t_help:.3f} s",
         f"best of {RUNS}; {load}", t_help < TARGET_S)
    with tempfile.TemporaryDirectory(prefix="gpht-bench-start-") as tmp:
        times = [plan_time(REPO / "missions" / "paper.toml", Path(tmp) / f"p{k}")
                 for k in range(RUNS)]
    t_plan = min(times)
    line(f"gpht plan start to first datagram (target < {TARGET_S:g} s)", f"{t_plan:.3f} s",
         f"best of {RUNS}, median {sorted(times)[RUNS // 2]:.3f} s; {load}", t_plan < TARGET_S)


if __name__ == "__main__":
    run()
