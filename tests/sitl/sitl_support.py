"""What the SITL tests share: whether SITL can run here, and running a command inside a
private network namespace (SITL binds every interface, so it never runs outside one)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

from planner.flight import sitl

REPO = Path(__file__).resolve().parents[2]
RUNNER = Path(__file__).with_name("sitl_runner.py")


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
