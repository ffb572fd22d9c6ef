"""Rerun recording and replay on the paper's scenario (4 agents x 100 steps): what
recording costs the offline sim, the file size, the merge, and `gpht replay` against
its 10 s target. Each figure is measured in a fresh child process."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.report import line

CONFIG = "missions/paper.toml"

_RECORD = """
import json, sys, time
from pathlib import Path
from planner.scenario import load
from planner.simulate import simulate
from planner.rerun_log import RerunTarget, finish_recording
s = load(sys.argv[1])
folder = Path(sys.argv[2])
t = time.perf_counter(); simulate(s); off = time.perf_counter() - t
target = RerunTarget(folder, "bench")
t = time.perf_counter(); simulate(s, rerun=target); on = time.perf_counter() - t
t = time.perf_counter(); finish_recording(target, str(folder)); merge = time.perf_counter() - t
parts = sum(f.stat().st_size for f in folder.glob("*.rrd") if f.name != "run.rrd")
print(json.dumps({"off": off, "on": on, "merge": merge, "mb": parts / 1e6}))
"""

_CORE = """
import json, sys, time
from pathlib import Path
from planner import replay
t = time.perf_counter(); run = replay.load([Path(sys.argv[1])]); load = time.perf_counter() - t
t = time.perf_counter(); r = replay.replay(run); check = time.perf_counter() - t
print(json.dumps({"load": load, "check": check, "checked": r.checked,
                  "mismatches": len(r.mismatches)}))
"""


def _child(code: str, *args: str) -> dict:
    out = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                         check=True, timeout=600)
    return json.loads(out.stdout.strip().splitlines()[-1])


def run() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "run"
        r = _child(_RECORD, CONFIG, str(folder))
        line("paper sim with Rerun recording (4 x 100 steps)", f"{r['on']:.2f} s",
             f"without {r['off']:.2f} s; {r['mb']:.0f} MB in 5 files (target < 3 s extra)",
             ok=r["on"] - r["off"] < 3)
        line("merge into run.rrd", f"{r['merge']:.2f} s", "target < 5 s", ok=r["merge"] < 5)

        c = _child(_CORE, str(folder))
        line("replay check: read files, re-run 4 GPs, compare", f"{c['load'] + c['check']:.2f} s",
             f"read {c['load']:.2f} s, {c['checked']} estimates checked, "
             f"{c['mismatches']} mismatches (target < 10 s)",
             ok=c["load"] + c["check"] < 10 and c["mismatches"] == 0)

        t = time.perf_counter()
        out = subprocess.run([sys.executable, "-m", "planner.cli", "replay", str(folder),
                              "--out", str(Path(tmp) / "figs")], capture_output=True,
                             text=True, timeout=600)
        dt = time.perf_counter() - t
        load = os.getloadavg()[0]
        line("gpht replay of a default run (table + figures)", f"{dt:.2f} s",
             f"whole command, start-up included (target < 10 s); load average {load:.1f} "
             f"on {os.cpu_count()} CPUs"
             if out.returncode == 0 else f"exit {out.returncode}: {out.stderr.strip()[-80:]}",
             ok=out.returncode == 0 and dt < 10)
