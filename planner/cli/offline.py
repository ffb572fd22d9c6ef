"""`gpht sim` and `gpht compare`: the offline experiment of section V.

`sim` runs one seed with one method and prints a table per agent. `compare` runs
several methods from the same initial plans over N seeds (in parallel processes),
writes DIR/summary.json with the means over seeds, and draws the paper's figures and
the flown paths (fig9). Given `--config` several times, it runs each scenario in turn,
prints one table per scenario and writes each into DIR/<scenario name>/. With
`--family NAME --fields K` it runs on K generated fields of a family instead of the
scenario's field (`planner.scenario.families`) and reports the spread across fields: median,
10th and 90th percentiles and a bootstrap interval of the median, of every figure and
of each method's change per field against the baselines (`BASES`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from planner.core import metrics
from planner.core.record import RunRecord
from planner.errors import GphtError, InputError
from planner.flight.simulate import simulate
from planner.recording.flags import add_figures_flag, add_rerun_flags, finish_recording, sim_target
from planner.scenario import METHODS, Scenario, field_of, load, validate
from planner.scenario.families import FAMILIES, generate

SUMMARY_KEYS = metrics.keys("headline")


def add_parser(sub) -> None:
    p = sub.add_parser("sim", help="one offline multi-agent run of a scenario")
    p.add_argument("--config", required=True, help="scenario TOML file")
    p.add_argument("--method", choices=METHODS, help="override the scenario's method")
    p.add_argument("--seed", type=int, help="override the scenario's seed")
    p.add_argument("--out", type=Path,
                   help="also write summary.json, the figures and the GIS files here")
    add_figures_flag(p)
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
    p.add_argument("--scheduler-timeout", type=float, metavar="S",
                   help="seconds to wait for the Dask scheduler to answer (default 10)")
    p.add_argument("--family", metavar="NAME",
                   help="run on generated fields of this family instead of the scenario's "
                        f"field ({', '.join(FAMILIES)}); reports the median and the 10th "
                        "and 90th percentiles across fields (no figures)")
    p.add_argument("--fields", type=int, default=30, help="with --family: how many fields")
    p.add_argument("--family-seed", type=int, default=0,
                   help="with --family: which fields of the family (another seed, other fields)")
    p.add_argument("--noise-of-range", type=float, metavar="FRAC",
                   help="with --family: each field's sensor noise sd is FRAC of the field's "
                        "range on the test grid (instead of vehicle.sensor_noise)")
    add_figures_flag(p)
    p.set_defaults(func=cmd_compare)


TABLE_KEYS = metrics.keys("agents")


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
    method = args.method or s.scenario.method
    with Progress(TextColumn(f"{s.scenario.name} {method}"), BarColumn(),
                  MofNCompleteColumn(), TimeElapsedColumn(), transient=True) as bar:
        task = bar.add_task("steps", total=s.scenario.n_trn)
        target = sim_target(args, s, method)
        rec = simulate(s, method, progress=lambda t: bar.update(task, completed=t),
                       rerun=target)
    Console().print(agent_table(rec, f"{s.scenario.name}: {method}, seed {rec.seed}"))
    if target:
        Console().print(f"recorded {finish_recording(target, args.rerun)}")
    if args.out:
        # matplotlib, rasterio and shapely: loaded only when figures and GIS files are made
        from planner.recording import gis
        from vehicle_io.geodesy import GeoFrame

        args.out.mkdir(parents=True, exist_ok=True)
        pngs = []
        if args.figures == "on":
            from planner.recording import figures

            pngs = figures.run_figures(rec, args.out)
        (args.out / "summary.json").write_text(json.dumps(rec.team(), indent=2))
        # The scored nodes are the survey area's (every node without one).
        files = gis.write_gis(args.out, rec, GeoFrame.from_scenario(s), mask=rec.scored)
        Console().print(f"wrote summary.json, {len(pngs)} figures, "
                        f"{', '.join(p.name for p in files)} in {args.out}")
    return 0


def _run_one(job: tuple[Scenario, int, str]) -> RunRecord:
    s, seed, method = job
    return simulate(s.with_overrides(scenario={"seed": seed}), method)


def _run_team(job: tuple[Scenario, int, str]) -> dict[str, float]:
    """A job's team figures alone: a family sweep keeps no estimates or paths."""
    return _run_one(job).team()


def summarise(by_method: dict[str, list[RunRecord]] | dict[str, list[dict[str, float]]]
              ) -> dict[str, dict[str, float]]:
    """Means over seeds of the team figures (of records, or the figures themselves), per
    method, as summary.json holds them."""
    out = {}
    for method, recs in by_method.items():
        teams = [r if isinstance(r, dict) else r.team() for r in recs]
        keys = [k for k in teams[0] if k in SUMMARY_KEYS] + [
            k for k in teams[0] if k not in SUMMARY_KEYS]
        out[method] = {k: float(np.mean([t[k] for t in teams])) for k in keys}
        out[method]["seeds"] = len(recs)
    return out


def cmd_compare(args) -> int:
    configs = args.config if isinstance(args.config, list) else [args.config]
    scenarios = [load(c) for c in configs]
    names = [s.scenario.name for s in scenarios]
    if len(configs) > 1 and len(set(names)) < len(names):
        raise GphtError(f"--config: scenario names must differ to share --out, got {names}")
    for path, s in zip(configs, scenarios, strict=True):
        out = args.out if len(configs) == 1 else args.out / s.scenario.name
        _compare_one(args, path, s, out)
    return 0


def _compare_one(args, config, s, out: Path) -> None:
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    for m in methods:
        if m not in METHODS:
            raise InputError(f"--methods: unknown method {m!r} (expected {', '.join(METHODS)})")
    if args.seeds < 1:
        raise InputError(f"--seeds: must be >= 1, got {args.seeds}")
    timeout = getattr(args, "scheduler_timeout", None)
    if timeout is not None and timeout <= 0:
        raise InputError(f"--scheduler-timeout: must be > 0, got {timeout:g}")
    family = getattr(args, "family", None)
    if family is not None:
        _compare_family(args, s, family, methods, out)
        return
    seed0 = s.scenario.seed
    jobs = [(s, seed0 + k, m) for k in range(args.seeds) for m in methods]
    results = _sweep(args, f"compare {s.scenario.name}", jobs,
                     [f"{m}-seed{seed}" for _, seed, m in jobs], out)
    by_method: dict[str, list[RunRecord]] = {m: [] for m in methods}
    for (_, _, m), rec in zip(jobs, results, strict=True):
        by_method[m].append(rec)

    summary = summarise(by_method)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    first = by_method["gpht"][0] if "gpht" in by_method else results[0]
    paths = []
    if args.figures == "on":
        from planner.recording import figures  # matplotlib: loaded only when figures are drawn

        paths = (figures.run_figures(first, out) + figures.comparison_figures(by_method, out)
                 + figures.paths_figure(by_method, out))

    console = Console()
    if not console.is_terminal:
        console = Console(width=160)  # piped or logged: keep every column's figures whole
    table = Table(title=f"{s.scenario.name}: means over {args.seeds} seeds")
    table.add_column("method")
    keys = [k for k in metrics.keys("compare") if k in summary[methods[0]]]
    for k in keys:
        table.add_column(k, justify="right")
    for m in methods:
        table.add_row(m, *(f"{summary[m][k]:.4g}" for k in keys))
    console.print(table)
    for base_name, m in _pairs(methods):
        base = summary[base_name]
        parts = [f"{k} {_change(summary[m].get(k), base.get(k))}"
                 for k in ("inside_count", "path_exposure", "rmse") if k in base]
        console.print(f"{m} vs {base_name}: " + ", ".join(parts))
    console.print(f"wrote {out / 'summary.json'} and {len(paths)} figures in {out}")


def _sweep(args, label: str, jobs: list[tuple[Scenario, int, str]], names: list[str],
           out: Path, fn=_run_one) -> list:
    """Every job's record, with a progress bar; each is kept in out/jobs as it arrives."""
    # The scenario itself travels with each job, so a cluster's workers need no copy of
    # the file (planner.cli.sweep). Imported here: `gpht sim` runs no sweep and need not
    # load its process pool (20 ms).
    from planner.cli import sweep

    timeout = getattr(args, "scheduler_timeout", None)
    with Progress(TextColumn(label), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), transient=True) as bar:
        task = bar.add_task("runs", total=len(jobs))
        return sweep.run(fn, jobs, out / "jobs", names=names, workers=args.jobs,
                         fingerprint=sweep.code_fingerprint(),
                         scheduler=getattr(args, "scheduler", None),
                         connect_timeout=sweep.CONNECT_TIMEOUT_S if timeout is None else timeout,
                         on_result=lambda: bar.advance(task))


def family_scenario(s: Scenario, family: str, index: int, family_seed: int = 0,
                    noise_of_range: float | None = None) -> Scenario:
    """`s` with its field replaced by field `index` of `family` (planner.scenario.families), and
    with `noise_of_range`, a sensor noise sd of that fraction of the field's range."""
    spec = {"kind": "family", "family": family, "index": index, "family_seed": family_seed}
    f = validate({**s.raw, "field": spec}, s.path)
    if noise_of_range is None:
        return f
    span = float(np.ptp(field_of(f)(f.test_points())))
    return f.with_overrides(vehicle={"sensor_noise": noise_of_range * span})


def spread(values: list[float]) -> dict[str, float]:
    """Median and 10th and 90th percentiles, over the finite values only, and a 95%
    bootstrap confidence interval of the median (seeded, so a summary is reproducible)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if not len(v):
        nan = float("nan")
        return {"median": nan, "p10": nan, "p90": nan, "ci_lo": nan, "ci_hi": nan, "n": 0}
    p10, med, p90 = np.percentile(v, [10, 50, 90])
    boot = np.median(np.random.default_rng(0).choice(v, (2000, len(v))), axis=1)
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return {"median": float(med), "p10": float(p10), "p90": float(p90),
            "ci_lo": float(lo), "ci_hi": float(hi), "n": len(v)}


def _compare_family(args, s: Scenario, family: str, methods: list[str], out: Path) -> None:
    if family not in FAMILIES:
        raise InputError(f"--family: unknown family {family!r} (expected one of "
                         f"{', '.join(FAMILIES)})")
    if args.fields < 1:
        raise InputError(f"--fields: must be >= 1, got {args.fields}")
    noise = getattr(args, "noise_of_range", None)
    if noise is not None and not (np.isfinite(noise) and noise >= 0):
        raise InputError(f"--noise-of-range: must be >= 0, got {noise}")
    fields = [family_scenario(s, family, k, args.family_seed, noise)
              for k in range(args.fields)]
    seed0 = s.scenario.seed
    jobs = [(f, seed0 + j, m) for f in fields for j in range(args.seeds) for m in methods]
    names = [f"{m}-field{f.field.index}-seed{seed}" for f, seed, m in jobs]
    results = iter(_sweep(args, f"compare {family} x {args.fields}", jobs, names, out,
                          fn=_run_team))
    # Means over seeds on each field, then their spread across fields.
    per_field = []
    for f in fields:
        by_method = {m: [] for m in methods}
        for _ in range(args.seeds):
            for m in methods:
                by_method[m].append(next(results))
        g = generate(family, f.field.index, s.domain.x, s.domain.y, args.family_seed)
        per_field.append({"index": f.field.index, "family": g.family,
                          "length_scale": g.length_scale,
                          "sensor_noise": f.vehicle.sensor_noise, **summarise(by_method)})
    keys = [k for k in per_field[0][methods[0]] if k != "seeds"]
    across = {m: {k: spread([p[m][k] for p in per_field]) for k in keys} for m in methods}
    changes = {f"{m} vs {base}": {
        k: spread([_ratio(p[m][k], p[base][k]) for p in per_field])
        for k in ("inside_count", "path_exposure", "rmse") if k in keys}
        for base, m in _pairs(methods)}
    out.mkdir(parents=True, exist_ok=True)
    summary = {"family": family, "family_seed": args.family_seed, "fields": args.fields,
               "seeds": args.seeds, "noise_of_range": noise, "methods": across, "changes": changes,
               "per_field": per_field}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))

    console = Console()
    if not console.is_terminal:
        console = Console(width=200)
    table = Table(title=f"{s.scenario.name} on {args.fields} {family} fields, "
                        f"{args.seeds} seeds each: median [10th, 90th percentile] across fields")
    table.add_column("method")
    shown = [k for k in metrics.keys("compare") if k in keys]
    for k in shown:
        table.add_column(k, justify="right")
    for m in methods:
        table.add_row(m, *(_fmt_spread(across[m][k]) for k in shown))
    console.print(table)
    for name, per_key in changes.items():
        parts = [f"{k} {100 * v['median']:+.1f}% (CI {100 * v['ci_lo']:+.1f}.."
                 f"{100 * v['ci_hi']:+.1f}; p10/p90 {100 * v['p10']:+.1f}/"
                 f"{100 * v['p90']:+.1f}; {v['n']} fields)" for k, v in per_key.items()]
        console.print(f"{name}, median change per field: " + ", ".join(parts))
    console.print(f"wrote {out / 'summary.json'}")


BASES = ("gp", "gp+tour", "gpht")  # what the other methods are measured against


def _pairs(methods: list[str]) -> list[tuple[str, str]]:
    """(base, method) for each base compared and each method not a base before it."""
    return [(base, m) for i, base in enumerate(BASES) if base in methods
            for m in methods if m != base and m not in BASES[:i]]


def _fmt_spread(v: dict[str, float]) -> str:
    return f"{v['median']:.4g} [{v['p10']:.3g}, {v['p90']:.3g}]"


def _ratio(new: float, old: float) -> float:
    """new / old - 1, undefined (NaN) where old is 0."""
    return new / old - 1 if old else float("nan")


def _change(new: float | None, old: float | None) -> str:
    if new is None or old is None or not old:
        return "n/a"
    return f"{100 * (new / old - 1):+.1f}%"
