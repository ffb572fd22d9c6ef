"""`gpht replay PATH [--step K] [--out DIR]`: a recorded run, checked and summarised
from its .rrd files alone (no viewer, no vehicles).

PATH is a run folder (its per-process files) or .rrd files. Each agent's GP is re-run
from its logged measurements, and the recomputed float64 estimate must match the digest
logged at every step, bit for bit; a mismatch names the agent and step and exits with
status 3. Otherwise the same table as `gpht sim`/`gpht run` is printed and
the same figures (and summary.json) are written, at the last whole step or at step K.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from rich.console import Console

from planner.cli.offline import agent_table
from planner.errors import GphtError
from planner.recording import figures
from planner.recording.replay import ReplayError, load, replay


class ReplayMismatch(GphtError):
    """The logged estimate and the recomputed one differ."""

    status = 3


def add_parser(sub) -> None:
    p = sub.add_parser("replay", help="check and summarise a recorded run from its .rrd files")
    p.add_argument("paths", nargs="+", type=Path, metavar="PATH",
                   help="a run folder (runs/ID) or one or more .rrd files")
    p.add_argument("--step", type=int, metavar="K", help="replay up to step K (default: last)")
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="where to write figures and summary.json (default: FOLDER/replay, "
                        "next to the first PATH)")
    p.set_defaults(func=cmd_replay)


def _default_out(paths: list[Path]) -> Path:
    first = paths[0]
    return (first if first.is_dir() else first.parent) / "replay"


def cmd_replay(args) -> int:
    if args.step is not None and args.step < 0:
        raise GphtError(f"--step: must be >= 0, got {args.step}")
    t0 = time.perf_counter()
    try:
        run = load(args.paths)
        result = replay(run, args.step)
    except ReplayError as exc:
        raise GphtError(f"replay: {exc}") from None
    if result.mismatches:
        m = result.mismatches[0]
        others = f" (and {len(result.mismatches) - 1} more agent(s))" \
            if len(result.mismatches) > 1 else ""
        raise ReplayMismatch(
            f"replay: agent {m.agent} step {m.step}: the recomputed estimate does not match "
            f"the logged one (up to {m.max_diff:.3g} off the logged image){others}")
    console = Console()
    rec = result.record
    name = run.world.get("name", "run")
    steps = sorted(set(result.steps.values()))
    at = f"step {steps[0]}" if len(steps) == 1 else f"steps {steps[0]}-{steps[-1]}"
    console.print(agent_table(rec, f"replay {name}: {rec.method}, seed {rec.seed}, {at}"))
    for i, last in result.last_whole.items():
        if last < 0:
            console.print(f"agent {i}: no whole step in the files, left out")
        elif args.step is not None and args.step > last:
            console.print(f"agent {i}: files end at step {last} (asked for {args.step})")
        elif max(run.agents[i].rows) > last:
            console.print(f"agent {i}: step {last + 1} is missing from the files (a writer "
                          f"killed before its last batch); replayed up to step {last}")
    if not result.has_truth:
        console.print("no /world/truth in the files: rmse and l2_error are nan")
    out = args.out or _default_out(args.paths)
    paths = figures.run_figures(rec, out)
    (out / "summary.json").write_text(json.dumps(rec.team(), indent=2))
    console.print(f"checked {result.checked} logged estimates bit for bit in "
                  f"{time.perf_counter() - t0:.2f} s; wrote {len(paths)} "
                  f"figures and summary.json in {out}")
    return 0
