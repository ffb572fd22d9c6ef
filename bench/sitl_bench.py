"""Real autopilots: `gpht run` on the paper scenario with the team on ArduCopter SITL and
on PX4 SITL (SIH), against the same run on the stub (same seed). ArduCopter flies at
speedup 5, where its latency targets are set; PX4's SIH is not lockstep, and four
instances on 2 cores starve at 3 or more, so PX4 flies at 2.

Prints, per autopilot, the decision latency (reached event to new mission accepted)
p50 and p99 against their targets, which transfer the uploads used (ArduPilot takes
partial writes, PX4 whole missions), and the parity with the stub: team RMSE within 15%
and inside count within 3 per agent. Skipped, saying why, when SITL is not built here
(docs/sitl.md).

Parity is measured on the mean of `REPEATS` runs of each fleet (same seed), and every
run is printed. One run against one does not measure parity: the stub alone, run again
on the same seed, spread from 0.102 to 0.133 in team RMSE here (when agents meet, and so
what they share, depends on timing), more than the 15% allowed. `GPHT_BENCH_SITL_REPEATS`
sets the count (PX4, whose runs take about 18 minutes each, flies `PX4_REPEATS`).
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
REPEATS = int(os.environ.get("GPHT_BENCH_SITL_REPEATS", "3"))
PX4_REPEATS = int(os.environ.get("GPHT_BENCH_PX4_REPEATS", "1"))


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


def mean_figures(runs: list[dict]) -> dict:
    """The team RMSE and each agent's inside count, averaged over runs of one fleet."""
    agents = zip(*(r["agents"] for r in runs), strict=True)
    return {"rmse": sum(r["team"]["rmse"] for r in runs) / len(runs),
            "inside": [sum(a["inside_count"] for a in same) / len(runs) for same in agents]}


def parity(name: str, got: list[dict], stub: list[dict]) -> None:
    g, s = mean_figures(got), mean_figures(stub)
    rel = g["rmse"] / s["rmse"] - 1
    each = ", ".join(f"{r['team']['rmse']:.4f}" for r in got)
    each_stub = ", ".join(f"{r['team']['rmse']:.4f}" for r in stub)
    line(f"{name} parity: team rmse vs stub, means of {len(got)} and {len(stub)} runs "
         f"(target within {RMSE_REL:.0%})", f"{g['rmse']:.4f} vs {s['rmse']:.4f}",
         f"{rel:+.1%}; runs {each} against {each_stub}", abs(rel) <= RMSE_REL)
    diffs = [abs(a - b) for a, b in zip(g["inside"], s["inside"], strict=True)]
    line(f"{name} parity: mean inside count vs stub per agent (target within {INSIDE_ABS})",
         " ".join(f"{a:.1f}/{b:.1f}" for a, b in zip(g["inside"], s["inside"], strict=True)),
         f"max difference {max(diffs):.1f}", max(diffs) <= INSIDE_ABS)


def fly(name: str, flags: list[object], tmp: Path, speedup: float = SPEEDUP) -> dict | None:
    """One `gpht run` of the team on `name`: its summary, with its figures printed."""
    out = tmp / name.lower().replace(" ", "-")
    load = f"load {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    status, output, wall = gpht_run(out, *flags, speedup=speedup)
    if status != 0 or not (out / "summary.json").exists():
        last = output.strip().splitlines()[-1] if output.strip() else "no output"
        line(f"gpht run on {name}, paper.toml", f"exit {status}", last, False)
        return None
    s = summary(out)
    team = s["team"]
    line(f"{name} wall time, paper.toml", f"{wall:.0f} s",
         f"mission {team['mission_time_s']:.0f} s simulated, rmse {team['rmse']:.4f}, "
         f"inside {team['inside_count']:.1f}; {load}", None)
    if not flags:
        return s
    kinds = transfers(out)
    how = ", ".join(f"{n} {k}" for k, n in sorted(kinds.items()))
    note = f"speedup {speedup:g}, uploads: {how}"
    p50, p99 = team["latency_p50_ms"], team["latency_p99_ms"]
    line(f"{name} decision latency p50 (target < {P50_MS:g} ms)", f"{p50:.1f} ms", note,
         math.isfinite(p50) and p50 < P50_MS)
    line(f"{name} decision latency p99 (target < {P99_MS:g} ms)", f"{p99:.1f} ms", note,
         math.isfinite(p99) and p99 < P99_MS)
    (Path(tempfile.gettempdir()) / f"gpht-bench-{out.name}.json").write_text(json.dumps(s))
    return s


def fleet(name: str, flags: list[object], repeats: int, tmp: Path,
          speedup: float = SPEEDUP) -> list[dict]:
    runs = [fly(f"{name} run {k + 1}", flags, tmp, speedup) for k in range(repeats)]
    return [r for r in runs if r is not None]


def run() -> None:
    ap, px4 = sitl.found_arducopter(), sitl.found_px4()
    if ap is None and px4 is None:
        print("[skip] SITL: not built here (docs/sitl.md says how); no SITL figures")
        return
    with tempfile.TemporaryDirectory(prefix="gpht-bench-sitl-") as tmp_name:
        tmp = Path(tmp_name)
        fleets = []
        if ap is not None:
            fleets.append(("ArduCopter SITL", ["--sitl", ap[0], "--sitl-defaults", ap[1]],
                           REPEATS, SPEEDUP))
        else:
            print("[skip] ArduCopter SITL: not built here")
        if px4 is not None:
            fleets.append(("PX4 SITL", ["--sitl-px4", px4], PX4_REPEATS, PX4_SPEEDUP))
        else:
            print("[skip] PX4 SITL: not built here")
        stub = fleet("stub", [], REPEATS, tmp)
        for name, flags, repeats, speedup in fleets:
            got = fleet(name, flags, repeats, tmp, speedup)
            if got and stub:
                parity(name, got, stub)

if __name__ == "__main__":
    run()
