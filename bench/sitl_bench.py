"""Real autopilots: `gpht run` on the paper scenario with the team on ArduCopter SITL and
on PX4 SITL (SIH), against the same run on the stub (same seed). ArduCopter flies at
speedup 5, where its latency targets are set; PX4's SIH is not lockstep, and four
instances on 2 cores starve at 3 or more, so PX4 flies at 2.

Prints, per autopilot, the decision latency (reached event to new mission accepted)
p50 and p99 against their targets, which transfer the uploads used (ArduPilot takes
partial writes, PX4 whole missions), and the parity with the stub: team RMSE within 15%
and inside count within 3 per agent. Skipped, saying why, when SITL is not built here
(docs/sitl.md).
"""

from __future__ import annotations

import json
import math
import os
import sqlite3
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

from bench.report import line
from planner.flight import sitl

REPO = Path(__file__).resolve().parent.parent
CONFIG = REPO / "missions" / "paper.toml"
SPEEDUP = 5  # the stub and ArduCopter SITL
PX4_SPEEDUP = 2
P50_MS, P99_MS = 30.0, 100.0
RMSE_REL, INSIDE_ABS = 0.15, 3
TIMEOUT_S = 1800


def gpht_run(out: Path, *flags: object, speedup: float = SPEEDUP) -> tuple[int, str, float]:
    argv = [sys.executable, "-m", "planner.cli", "run", "--config", str(CONFIG),
            "--speedup", str(speedup), "--out", str(out), "--rerun", "off",
            "--timeout", str(TIMEOUT_S), *map(str, flags)]
    start = time.monotonic()
    r = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=TIMEOUT_S + 120)
    return r.returncode, r.stdout + r.stderr, time.monotonic() - start


def transfers(out: Path) -> Counter:
    """How the accepted uploads went up: "full" or "partial"."""
    c: Counter = Counter()
    for db in sorted(out.glob("agent-*.sqlite")):
        with sqlite3.connect(db) as con:
            for (t,) in con.execute("SELECT transfer FROM uploads WHERE outcome = 'accepted'"):
                c[(t or "full").split()[0]] += 1
    return c


def summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def parity(name: str, got: dict, stub: dict) -> None:
    rel = got["team"]["rmse"] / stub["team"]["rmse"] - 1
    line(f"{name} parity: team rmse vs stub (target within {RMSE_REL:.0%})",
         f"{got['team']['rmse']:.4f} vs {stub['team']['rmse']:.4f}", f"{rel:+.1%}",
         abs(rel) <= RMSE_REL)
    diffs = [abs(a["inside_count"] - b["inside_count"])
             for a, b in zip(got["agents"], stub["agents"], strict=True)]
    line(f"{name} parity: inside count vs stub per agent (target within {INSIDE_ABS})",
         " ".join(f"{a['inside_count']:.0f}/{b['inside_count']:.0f}"
                  for a, b in zip(got["agents"], stub["agents"], strict=True)),
         f"max difference {max(diffs):.0f}", max(diffs) <= INSIDE_ABS)


def one(name: str, flags: list[object], stub: dict | None, tmp: Path,
        speedup: float = SPEEDUP) -> None:
    out = tmp / name.split()[0].lower()
    load = f"load {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    status, output, wall = gpht_run(out, *flags, speedup=speedup)
    if status != 0 or not (out / "summary.json").exists():
        last = output.strip().splitlines()[-1] if output.strip() else "no output"
        line(f"gpht run on {name}, paper.toml", f"exit {status}", last, False)
        return
    s = summary(out)
    team = s["team"]
    kinds = transfers(out)
    how = ", ".join(f"{n} {k}" for k, n in sorted(kinds.items()))
    note = f"speedup {speedup:g}, uploads: {how}; {load}"
    p50, p99 = team["latency_p50_ms"], team["latency_p99_ms"]
    line(f"{name} decision latency p50 (target < {P50_MS:g} ms)", f"{p50:.1f} ms", note,
         math.isfinite(p50) and p50 < P50_MS)
    line(f"{name} decision latency p99 (target < {P99_MS:g} ms)", f"{p99:.1f} ms", note,
         math.isfinite(p99) and p99 < P99_MS)
    line(f"{name} wall time, paper.toml", f"{wall:.0f} s",
         f"mission {team['mission_time_s']:.0f} s simulated, rmse {team['rmse']:.4f}, "
         f"inside {team['inside_count']:.1f}", None)
    if stub is not None:
        parity(name, s, stub)
    (Path(tempfile.gettempdir()) / f"gpht-bench-{out.name}.json").write_text(json.dumps(s))


def run() -> None:
    ap, px4 = sitl.found_arducopter(), sitl.found_px4()
    if ap is None and px4 is None:
        print("[skip] SITL: not built here (docs/sitl.md says how); no SITL figures")
        return
    with tempfile.TemporaryDirectory(prefix="gpht-bench-sitl-") as tmp_name:
        tmp = Path(tmp_name)
        status, output, _ = gpht_run(tmp / "stub")
        stub = summary(tmp / "stub") if status == 0 else None
        if ap is not None:
            one("ArduCopter SITL", ["--sitl", ap[0], "--sitl-defaults", ap[1]], stub, tmp)
        else:
            print("[skip] ArduCopter SITL: not built here")
        if px4 is not None:
            one("PX4 SITL", ["--sitl-px4", px4], stub, tmp, PX4_SPEEDUP)
        else:
            print("[skip] PX4 SITL: not built here")


if __name__ == "__main__":
    run()
