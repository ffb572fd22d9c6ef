"""Rerun recording and replay on the paper scenario (4 agents x 100 steps): what
recording costs the offline sim, the size and chunk count of the default run's files
(`gpht run --config missions/paper.toml`) against 3 MB per agent per 100 steps, and
`gpht replay` of that run against its 10 s target. Each figure is measured in a fresh
child process."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.report import line

REPO = Path(__file__).resolve().parent.parent
CONFIG = "missions/paper.toml"
MB_PER_AGENT_100 = 3.0

_RECORD = """
import json, sys, time
from pathlib import Path
from planner.scenario import load
from planner.flight.simulate import simulate
from planner.recording.rerun_log import RerunTarget
s = load(sys.argv[1])
t, c = time.perf_counter(), time.process_time(); simulate(s)
off, cpu_off = time.perf_counter() - t, time.process_time() - c
t, c = time.perf_counter(), time.process_time()
simulate(s, rerun=RerunTarget(Path(sys.argv[2]), "bench"))
on, cpu_on = time.perf_counter() - t, time.process_time() - c
print(json.dumps({"off": off, "on": on, "cpu_off": cpu_off, "cpu_on": cpu_on}))
"""

_FILES = """
import json, sys, warnings
from pathlib import Path
from rerun.chunk import RrdReader
from planner.recording.replay import load
warnings.simplefilter("ignore")
folder = Path(sys.argv[1])
run = load([folder])
steps = {i: a.last_whole_step() + 1 for i, a in run.agents.items()}
files = {f.name: (f.stat().st_size, len(RrdReader(f).stream().to_chunks()))
         for f in sorted(folder.glob("*.rrd"))}
print(json.dumps({"steps": steps, "files": files}))
"""


def _child(code: str, *args: str) -> dict:
    out = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                         check=True, timeout=600, cwd=REPO)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _gpht(*args: str) -> tuple[subprocess.CompletedProcess, float]:
    t = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "planner.cli", *args], capture_output=True,
                         text=True, timeout=900, cwd=REPO)
    return out, time.perf_counter() - t


def run() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        r = _child(_RECORD, CONFIG, str(Path(tmp) / "sim"))
        line("paper sim with Rerun recording (4 x 100 steps)", f"{r['on']:.2f} s",
             f"without {r['off']:.2f} s; CPU {r['cpu_on']:.2f} s vs {r['cpu_off']:.2f} s, all "
             "threads (target < 3 s extra)", ok=r["on"] - r["off"] < 3)

        folder = Path(tmp) / "run"
        out, _ = _gpht("run", "--config", CONFIG, "--out", str(folder))
        if out.returncode != 0:
            line("gpht run for the recording figures", f"exit {out.returncode}",
                 out.stderr.strip()[-80:], ok=False)
            return
        f = _child(_FILES, str(folder))
        agents = {n: v for n, v in f["files"].items() if n.startswith("agent-")}
        per100 = [size / 1e6 / (f["steps"][n.split("-")[1].split(".")[0]] / 100)
                  for n, (size, _) in agents.items()]
        total = sum(size for size, _ in f["files"].values()) / 1e6
        chunks = [c for _, c in agents.values()]
        line("default run's recording, per agent per 100 steps", f"{max(per100):.2f} MB",
             f"agents {min(per100):.2f}-{max(per100):.2f} MB, {len(f['files'])} files "
             f"{total:.1f} MB in all, no merged copy (target <= {MB_PER_AGENT_100:g} MB)",
             ok=max(per100) <= MB_PER_AGENT_100)
        line("its chunks per agent file", f"{max(chunks)}",
             f"{min(chunks)}-{max(chunks)}: one per entity and batch, not per step "
             "(printed)", ok=True)

        out, dt = _gpht("replay", str(folder), "--out", str(Path(tmp) / "figs"))
        load = os.getloadavg()[0]
        line("gpht replay of the default run (table + figures)", f"{dt:.2f} s",
             f"every step checked bit for bit, start-up included (target < 10 s); load "
             f"average {load:.1f} on {os.cpu_count()} CPUs"
             if out.returncode == 0 else f"exit {out.returncode}: {out.stderr.strip()[-80:]}",
             ok=out.returncode == 0 and dt < 10)
