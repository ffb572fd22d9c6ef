"""Child processes of `gpht run`: start them, wait for a ready line, stop them by pid.

Every process started here is tracked in a `ProcessGroup`, and `stop_all` ends each one
by its own pid (SIGTERM, then SIGKILL after a grace period), so that Ctrl-C or a failure
never leaves a stub or a planner behind. On Linux each child also asks the kernel for a
SIGTERM when its parent dies, so that a `gpht run` killed outright (SIGKILL, as a test's
timeout does) does not leave them either.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

# One BLAS thread per child unless the caller chose otherwise: N planners and the stub
# already run in parallel, and the GP's products (at most n_trn rows against the test
# grid) are too small to gain from threads. Measured here on 2 cores: the paper agent's step
# took 3x longer with OpenBLAS's default threads, and much longer under load. OpenCV's
# HoughCircles likewise: one thread used a quarter less CPU per call and was faster.
SINGLE_THREADED = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
                   "OPENCV_FOR_THREADS_NUM": "1"}


PR_SET_PDEATHSIG = 1  # prctl(2)


def _die_with_parent() -> None:
    """In the child, before exec: SIGTERM when the parent process dies (Linux only)."""
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def gpht_command(*args: object) -> list[str]:
    """The argv that runs `gpht ARGS` with this interpreter."""
    return [sys.executable, "-m", "planner.cli", *map(str, args)]


def child_env() -> dict[str, str]:
    """The environment of a child process: ours, single-threaded BLAS by default."""
    return {**SINGLE_THREADED, **os.environ, "PYTHONUNBUFFERED": "1"}


@dataclass
class ProcessGroup:
    """The processes one run started."""

    procs: list[subprocess.Popen] = field(default_factory=list)

    def start(self, argv: list[str], log: Path, cwd: Path | None = None,
              env: dict[str, str] | None = None) -> subprocess.Popen:
        """Start `argv` with stdout and stderr to the file `log` (in folder `cwd`, with
        `env` added to the environment)."""
        with open(log, "w") as out:
            p = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, text=True,
                                 stdin=subprocess.DEVNULL, env={**child_env(), **(env or {})},
                                 cwd=cwd,
                                 preexec_fn=_die_with_parent if sys.platform == "linux" else None)
        self.procs.append(p)
        return p

    def stop(self, p: subprocess.Popen, grace: float = 5.0) -> None:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(grace)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()

    def stop_all(self, grace: float = 5.0) -> None:
        for p in reversed(self.procs):
            self.stop(p, grace)


def wait_for_line(p: subprocess.Popen, log: Path, marker: str, timeout: float) -> list[str]:
    """Wait until `p`'s log file has a line containing `marker`; its lines so far."""
    deadline = time.monotonic() + timeout
    lines: list[str] = []
    while time.monotonic() < deadline:
        lines = log.read_text().splitlines() if log.exists() else []
        if any(marker in line for line in lines):
            return lines
        if p.poll() is not None:
            break
        time.sleep(0.05)
    tail = " | ".join(lines[-3:]) or "no output"
    raise RuntimeError(f"no {marker!r} line within {timeout:g} s ({tail})")
