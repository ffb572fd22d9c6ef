"""What the SITL tests share: whether SITL can run here, and running a command inside a
private network namespace (SITL binds every interface, so it never runs outside one)."""

from __future__ import annotations

import contextlib
import json
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

from planner.flight import sitl
from planner.flight.processes import ProcessGroup
from vehicle_io.client import Vehicle

REPO = Path(__file__).resolve().parents[2]
RUNNER = Path(__file__).with_name("sitl_runner.py")
HOME = (-35.363262, 149.165237, 584.0)  # ArduPilot SITL's default home (CMAC)


def speedup_of(autopilot: str) -> float:
    """ArduCopter SITL is lockstep (a slow machine only slows it); PX4's SIH runs against
    the clock and misses its deadlines on 2 busy cores at high speedups."""
    return 10.0 if autopilot == "ardupilot" else 3.0


def missing(kind: str) -> str | None:
    """Why SITL of this kind cannot run here, or None."""
    if kind == "ardupilot" and sitl.found_arducopter() is None:
        return (f"ArduCopter SITL not found (set GPHT_SITL_ARDUCOPTER and GPHT_SITL_DEFAULTS, "
                f"or build it into {sitl.CACHE}/ardupilot; see docs/sitl.md)")
    if kind == "px4" and sitl.found_px4() is None:
        return (f"PX4 SITL not found (set GPHT_SITL_PX4_BUILD, or build it into "
                f"{sitl.CACHE}/px4; see docs/sitl.md)")
    if shutil.which("unshare") is None or subprocess.run(
            ["unshare", "-n", "true"], capture_output=True).returncode != 0:
        return "cannot make a private network namespace (unshare -n) for SITL"
    return None


def in_namespace(*argv: object, timeout: float) -> subprocess.CompletedProcess:
    """Run `argv` in a new network namespace with loopback up."""
    cmd = ["unshare", "-n", "sh", "-c", 'ip link set lo up && exec "$@"', "sh", *map(str, argv)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=REPO)


def runner(case: str, kind: str, config: Path, out: Path, speedup: float = 10.0,
           timeout: float = 480.0) -> subprocess.CompletedProcess:
    """`sitl_runner.py` (one planner on one SITL instance) inside a namespace."""
    return in_namespace(sys.executable, RUNNER, case, kind, config, out, speedup,
                        timeout=timeout)


def runner_json(script: Path, autopilot: str, out: Path, timeout: float = 240.0) -> dict:
    """Run a one-vehicle runner `script` (`script AUTOPILOT OUT SPEEDUP`) inside a
    namespace; the JSON line it printed last."""
    r = in_namespace(sys.executable, script, autopilot, out, speedup_of(autopilot),
                     timeout=timeout)  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


@contextlib.contextmanager
def one_vehicle(kind: str, out: str, speedup: float) -> Iterator[Vehicle]:
    """Inside the namespace: one SITL instance of `kind` at `HOME` (started by
    `planner.flight.sitl`, as `gpht run --sitl` does) and a `Vehicle` connected to it.
    Stops both, the instance by pid."""
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    group = ProcessGroup()
    try:
        inst = sitl.start(sitl.found_fleet(kind, speedup), [1], [HOME], folder, group)[0]
        v = Vehicle.connect(inst.connect, target_system=inst.system_id, timeout=60)
        try:
            yield v
        finally:
            v.close()
    finally:
        group.stop_all()
