"""`gpht sim` and `gpht compare`: the offline experiment of section V.

`sim` runs one seed with one method and prints a table per agent. `compare` runs
several methods from the same initial plans over N seeds (in parallel processes),
writes DIR/summary.json with the means over seeds, and draws the paper's figures and
the flown paths (fig9). Given `--config` several times, it runs each scenario in turn,
prints one table per scenario and writes each into DIR/<scenario name>/.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from planner.cli import sweep
from planner.core.record import RunRecord
from planner.errors import GphtError
from planner.flight.simulate import simulate
from planner.recording.rerun_log import add_rerun_flags, finish_recording, sim_target
from planner.scenario import METHODS, Scenario, load

SUMMARY_KEYS = ("rmse", "l2_error", "inside_count", "inside_intensity")
PATH_KEYS = ("path_exposure", "time_above_s", "distance")  # planner.core.exposure, team totals


def add_parser(sub) -> None:
    p = sub.add_parser("sim", help="one offline multi-agent run of a scenario")
    p.add_argument("--config", required=True, help="scenario TOML file")
    p.add_argument("--method", choices=METHODS, help="override the scenario's method")
    p.add_argument("--seed", type=int, help="override the scenario's seed")
    p.add_argument("--out", type=Path, help="also write figures and summary.json here")
    add_rerun_flags(p)
    p.set_defaults(func=cmd_sim)

    p = sub.add_parser("compare", help="methods side by side over many seeds, with figures")
    p.add_argument("--config", required=True, action="append",
                   help="scenario TOML file; repeat to compare on several scenarios")
    p.add_argument("--seeds", type=int, default=20, help="number of seeds (from the scenario's)")
    p.add_argument("--methods", default="gp,gpht", help="comma-separated methods to compare")
    p.add_argument("--out", type=Path, default=Path("runs/compare"), help="output folder")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="worker processes")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run the jobs on the Dask cluster whose scheduler is at ADDRESS "
                        "(tcp://host:8786) instead of local processes")
    p.set_defaults(func=cmd_compare)


TABLE_KEYS = ("rmse", "l2_error", "inside_count", "inside_intensity", "relocations",
              "peers_met", "path_exposure", "distance")


def agent_table(rec: RunRecord, title: str) -> Table:
    """The per-agent table printed by sim, run and replay (the columns each record has)."""
    per = [a.figures(rec.threshold) for a in rec.agents]
    keys = [k for k in TABLE_KEYS if k in per[0]]
    table = Table(title=title)
    table.add_column("agent")
    for k in keys:
        table.add_column(k, justify="right")
    fmt = lambda v: f"{v:.4g}" if isinstance(v, float) else str(v)  # noqa: E731
    for a, row in zip(rec.agents, per, strict=True):
        table.add_row(str(a.agent), *(fmt(row[k]) for k in keys))
    team = rec.team()
    table.add_row("team", *(fmt(team.get(k, float("nan"))) for k in keys), style="bold")
    return table


def cmd_sim(args) -> int:
    s = load(args.config)
    if args.seed is not None:
        s = s.with_overrides(scenario={"seed": args.seed})
    method = args.method or s.scenario["method"]
    with Progress(TextColumn(f"{s.scenario['name']} {method}"), BarColumn(),
                  MofNCompleteColumn(), TimeElapsedColumn(), transient=True) as bar:
        task = bar.add_task("steps", total=s.scenario["n_trn"])
        target = sim_target(args, s, method)
        rec = simulate(s, method, progress=lambda t: bar.update(task, completed=t),
                       rerun=target)
    Console().print(agent_table(rec, f"{s.scenario['name']}: {method}, seed {rec.seed}"))
    if target:
        Console().print(f"recorded {finish_recording(target, args.rerun)}")
    if args.out:
        from planner.recording import figures  # matplotlib: loaded only when figures are drawn

        figures.run_figures(rec, args.out)
        (args.out / "summary.json").write_text(json.dumps(rec.team(), indent=2))
    return 0


def _run_one(job: tuple[Scenario, int, str]) -> RunRecord:
    s, seed, method = job
    return simulate(s.with_overrides(scenario={"seed": seed}), method)


def summarise(by_method: dict[str, list[RunRecord]]) -> dict[str, dict[str, float]]:
    """Means over seeds of the team figures, per method, as summary.json holds them."""
    out = {}
    for method, recs in by_method.items():
        teams = [r.team() for r in recs]
        keys = [k for k in teams[0] if k in SUMMARY_KEYS] + [
            k for k in teams[0] if k not in SUMMARY_KEYS]
        out[method] = {k: float(np.mean([t[k] for t in teams])) for k in keys}
        out[method]["seeds"] = len(recs)
    return out


def cmd_compare(args) -> int:
    configs = args.config if isinstance(args.config, list) else [args.config]
    scenarios = [load(c) for c in configs]
    names = [s.scenario["name"] for s in scenarios]
    if len(configs) > 1 and len(set(names)) < len(names):
        raise GphtError(f"--config: scenario names must differ to share --out, got {names}")
    for path, s in zip(configs, scenarios, strict=True):
        out = args.out if len(configs) == 1 else args.out / s.scenario["name"]
        _compare_one(args, path, s, out)
    return 0


def _compare_one(args, config, s, out: Path) -> None:
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    for m in methods:
        if m not in METHODS:
            raise GphtError(f"--methods: unknown method {m!r} (expected {', '.join(METHODS)})")
    if args.seeds < 1:
        raise GphtError(f"--seeds: must be >= 1, got {args.seeds}")
    seed0 = s.scenario["seed"]
    # The scenario itself travels with each job, so a cluster's workers need no copy of
    # the file; each result is kept in out/jobs as it arrives (planner.cli.sweep).
    jobs = [(s, seed0 + k, m) for k in range(args.seeds) for m in methods]
    by_method: dict[str, list[RunRecord]] = {m: [] for m in methods}
    with Progress(TextColumn(f"compare {s.scenario['name']}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), transient=True) as bar:
        task = bar.add_task("runs", total=len(jobs))
        names = [f"{m}-seed{seed}" for _, seed, m in jobs]
        results = sweep.run(_run_one, jobs, out / "jobs", names=names, workers=args.jobs,
                            scheduler=getattr(args, "scheduler", None),
                            on_result=lambda: bar.advance(task))
    for (_, _, m), rec in zip(jobs, results, strict=True):
        by_method[m].append(rec)

    summary = summarise(by_method)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    first = by_method["gpht"][0] if "gpht" in by_method else results[0]
    from planner.recording import figures  # matplotlib: loaded only when figures are drawn

    paths = (figures.run_figures(first, out) + figures.comparison_figures(by_method, out)
             + figures.paths_figure(by_method, out))

    console = Console()
    if not console.is_terminal:
        console = Console(width=160)  # piped or logged: keep every column's figures whole
    table = Table(title=f"{s.scenario['name']}: means over {args.seeds} seeds")
    table.add_column("method")
    keys = [*SUMMARY_KEYS, "relocations", *(k for k in PATH_KEYS if k in summary[methods[0]])]
    for k in keys:
        table.add_column(k, justify="right")
    for m in methods:
        table.add_row(m, *(f"{summary[m][k]:.4g}" for k in keys))
    console.print(table)
    for base_name in ("gp", "gpht"):
        if base_name not in summary:
            continue
        base = summary[base_name]
        for m in methods:
            if m in ("gp", base_name):
                continue
            parts = [f"{k} {_change(summary[m].get(k), base.get(k))}"
                     for k in ("inside_count", "path_exposure", "rmse") if k in base]
            console.print(f"{m} vs {base_name}: " + ", ".join(parts))
    console.print(f"wrote {out / 'summary.json'} and {len(paths)} figures in {out}")


def _change(new: float | None, old: float | None) -> str:
    if new is None or old is None or not old:
        return "n/a"
    return f"{100 * (new / old - 1):+.1f}%"
