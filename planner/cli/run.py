"""`gpht run`: the whole loop on one machine: a fleet, one planner per vehicle, and the
report.

It starts the fleet (`gpht stub` with N vehicles, or with `--sitl` / `--sitl-px4` one
SITL autopilot per agent, see `planner.flight.sitl`) and N `gpht plan` processes (each with its
own UDP peer port, told about the others), waits for them, stops everything it started,
and then scores the run against the truth, which only this command knows: a table per
agent and for the team, `summary.json`, the figures, the GIS files (`planner.recording.gis`)
and, per agent, the executed `.plan` (written by its planner). The flown path is the
stub's truth log, or, for SITL (which knows no field), the positions each vehicle
reported to its planner.
"""

from __future__ import annotations

import json
import math
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from planner.cli.offline import agent_table
from planner.core import metrics
from planner.core.agent import AgentConfig
from planner.core.exposure import trajectory
from planner.core.record import AgentRecord, RunRecord, team_figures
from planner.errors import GphtError
from planner.flight import sitl
from planner.flight.processes import ProcessGroup, gpht_command, wait_for_line
from planner.flight.restore import rebuild
from planner.flight.store import Store
from planner.recording.flags import add_figures_flag
from planner.recording.rerun_log import WorldLogger, log_scores
from planner.scenario import Scenario, field_of, homes, initial_plans, load
from vehicle_io.geodesy import GeoFrame
from vehicle_io.ports import free_udp_ports
from vehicle_io.signing import read_key

SCORES_FILE = "scores.rrd"


def add_parser(sub) -> None:
    p = sub.add_parser("run", help="stub fleet + one planner per vehicle, then the report")
    p.add_argument("--config", default="missions/paper.toml", help="scenario TOML file")
    p.add_argument("--speedup", type=float, default=50.0, help="stub simulated/wall time")
    p.add_argument("--out", type=Path, help="run folder (default runs/ID)")
    p.add_argument("--personality", choices=("ardupilot", "px4"), default="ardupilot")
    p.add_argument("--loss", type=float, default=0.0,
                   help="stub: drop probability per packet and direction")
    p.add_argument("--latency", type=float, default=0.0, metavar="MS",
                   help="stub: delay per packet and direction")
    p.add_argument("--jitter", type=float, default=0.0, metavar="MS",
                   help="stub: extra delay drawn uniformly from 0..MS per packet and "
                        "direction, so that packets reorder")
    p.add_argument("--duplicate", type=float, default=0.0, metavar="P",
                   help="stub: probability that a packet is delivered twice, each direction")
    p.add_argument("--timeout", type=float, default=600.0, help="wall seconds for the run")
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing key file for the stub and every planner")
    p.add_argument("--peer-key", metavar="FILE",
                   help="key file authenticating the planners' peer messages")
    p.add_argument("--rerun", choices=("on", "off"), default="on",
                   help="record every planner to Rerun (runs/ID/agent-I.rrd, merged into "
                        "run.rrd); default on")
    p.add_argument("--rerun-connect", metavar="URL",
                   help="also stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy")
    add_figures_flag(p)
    p.add_argument("--sitl", metavar="ARDUCOPTER", type=Path,
                   help="fly ArduCopter SITL instances (this binary) instead of the stub")
    p.add_argument("--sitl-defaults", metavar="PARM", type=Path,
                   help="ArduCopter SITL's default parameter file (e.g. copter.parm)")
    p.add_argument("--sitl-px4", metavar="BUILD_DIR", type=Path,
                   help="fly PX4 SITL (SIH) instances from this px4_sitl_default build")
    p.add_argument("--arm-timeout", type=float, default=60.0,
                   help="seconds each planner waits out the autopilot's pre-arm checks")
    p.set_defaults(func=cmd_run)


def new_run_id() -> str:
    return datetime.now(UTC).strftime("%Y%m%d-%H%M%S-") + f"{time.time_ns() % 10**6:06d}"


def own_count(path: Path, agent: int) -> int:
    """Own measurements in a planner's store so far (0 if it has none yet)."""
    if not path.exists():
        return 0
    try:
        s = Store(path, read_only=True)
        try:
            return sum(1 for m in s.measurements() if m.measurement.origin == agent)
        finally:
            s.close()
    except Exception:  # noqa: BLE001 - a store being created is simply not readable yet
        return 0


def sitl_of(args) -> sitl.Sitl | None:
    """The SITL fleet the flags ask for (None: the stub); one-line errors for bad ones."""
    if args.sitl and args.sitl_px4:
        raise GphtError("--sitl and --sitl-px4: choose one autopilot")
    if args.sitl:
        if args.sitl_defaults is None:
            raise GphtError("--sitl needs --sitl-defaults PARM (e.g. copter.parm)")
        return sitl.ArduPilotSitl(args.sitl, args.sitl_defaults, args.speedup)
    if args.sitl_px4:
        return sitl.Px4Sitl(args.sitl_px4, args.speedup)
    return None


def sitl_homes(s: Scenario) -> list[tuple[float, float, float]]:
    """Each agent's home as (lat, lon, alt AMSL), where its stub twin starts."""
    frame = GeoFrame.from_scenario(s)
    out = []
    for x, y in homes(s):
        lat, lon, alt = frame.to_geodetic(x, y, 0.0)
        out.append((float(lat), float(lon), float(alt)))
    return out


def cmd_run(args) -> int:
    s = load(args.config)
    n = s.scenario.agents
    fleet_sitl = sitl_of(args)
    if fleet_sitl is not None:
        fleet_sitl.check()  # a missing binary fails here, before any process starts
        if not sitl.in_private_network():
            return sitl.reexec_in_namespace(sitl.python_argv())
    key_args: list[object] = []
    for flag, path in (("--signing-key", args.signing_key), ("--peer-key", args.peer_key)):
        if path:
            read_key(path)  # a bad key file fails here, before any process starts
            key_args += [flag, path]
    stub_keys = key_args[:2] if args.signing_key else []
    run_id = new_run_id()
    out: Path = args.out or Path("runs") / run_id
    out.mkdir(parents=True, exist_ok=True)
    console = Console()
    group = ProcessGroup()
    failures: list[str] = []
    started = time.monotonic()
    try:
        peer_ports = free_udp_ports(n)
        if fleet_sitl is None:
            fleet, connects = start_stub(args, s, out, group, stub_keys)
            kind = args.personality
        else:
            instances = sitl.start(fleet_sitl, list(range(1, n + 1)), sitl_homes(s), out, group)
            fleet = group.procs[-n:]
            connects = [["--connect", inst.connect, "--system-id", inst.system_id,
                         "--virtual-sensor"] for inst in instances]
            kind = fleet_sitl.name
        rerun_args: list[object] = []
        if args.rerun == "on":
            rerun_args = ["--rerun", out]
            if args.rerun_connect:
                rerun_args += ["--rerun-connect", args.rerun_connect]
        planners = []
        for i in range(1, n + 1):
            peers = ",".join(f"127.0.0.1:{peer_ports[j - 1]}" for j in range(1, n + 1) if j != i)
            argv = gpht_command(
                "plan", "--config", s.path, "--agent", i, *connects[i - 1],
                "--listen", f"127.0.0.1:{peer_ports[i - 1]}", "--peers", peers,
                "--out", out, "--run-id", run_id, "--arm-timeout", args.arm_timeout,
                *rerun_args, *key_args)
            planners.append(group.start(argv, out / f"agent-{i}.log"))
        console.print(f"run {run_id}: {n} vehicles ({kind}, speedup "
                      f"{args.speedup:g}) in {out}")
        if args.rerun == "on":
            # While the planners start: the vehicles need not wait for the true field's
            # recording (rerun's imports alone take about a second).
            record_world(s, out, run_id, args.rerun_connect)
        total = n * s.scenario.n_trn
        with Progress(TextColumn("measurements"), BarColumn(), MofNCompleteColumn(),
                      TimeElapsedColumn(), console=console, transient=True) as bar:
            task = bar.add_task("run", total=total)
            while any(p.poll() is None for p in planners):
                if time.monotonic() - started > args.timeout:
                    raise GphtError(f"run did not finish within {args.timeout:g} s; "
                                    f"logs in {out}")
                for k, f in enumerate(fleet, start=1):
                    if f.poll() is not None:
                        what = "stub" if fleet_sitl is None else f"{kind} instance {k}"
                        raise GphtError(f"{what} exited with status {f.returncode}; logs "
                                        f"in {out}")
                done = sum(own_count(out / f"agent-{i}.sqlite", i) for i in range(1, n + 1))
                bar.update(task, completed=done)
                time.sleep(0.5)
        for i, p in enumerate(planners, start=1):
            if p.returncode != 0:
                lines = (out / f"agent-{i}.log").read_text().strip().splitlines()
                last = lines[-1].removeprefix("gpht: error: ") if lines else "no output"
                failures.append(f"agent {i}: exit {p.returncode}: {last}")
    except KeyboardInterrupt:
        group.stop_all()
        console.print(f"interrupted; stopped every process; partial run in {out}")
        return 130
    finally:
        group.stop_all()
    wall = time.monotonic() - started
    measured = sum(own_count(out / f"agent-{i}.sqlite", i) for i in range(1, n + 1))
    if failures and measured == 0:
        # Nothing flew (a vehicle never armable, a refused mission): nothing to score.
        more = f" (and {len(failures) - 1} more)" if len(failures) > 1 else ""
        raise GphtError(f"{failures[0]}{more}; logs in {out}")
    rec, per_agent, latencies = score(s, out)
    team = team_summary(per_agent, latencies)
    summary = {"team": team, "agents": per_agent}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    # matplotlib, rasterio and shapely: loaded once the flights are over, not before the
    # vehicles start (about 1 s of imports)
    from planner.recording import gis

    if args.figures == "on":
        from planner.recording import figures

        figures.run_figures(rec, out)
    # The scored nodes are the survey area's (every node without one).
    gis_files = gis.write_gis(out, rec, GeoFrame.from_scenario(s), mask=rec.scored)
    if args.rerun == "on":
        log_scores(out / SCORES_FILE, run_id, rec, out)
    console.print(agent_table(rec, f"run {run_id}: {s.scenario.name}"))
    console.print(run_table(per_agent, team))
    drawn = "figures, " if args.figures == "on" else ""
    console.print(f"wall time {wall:.1f} s; wrote {out / 'summary.json'}, {drawn}"
                  f"{', '.join(p.name for p in gis_files)}, agent-I.sqlite and "
                  f"agent-I.plan in {out}")
    for f in failures:
        console.print(f"[red]{f}[/red]")
    return 1 if failures else 0


def start_stub(args, s: Scenario, out: Path, group: ProcessGroup, stub_keys: list[object]):
    """`gpht stub` with the scenario's vehicles; (its process, each planner's --connect)."""
    n = s.scenario.agents
    vehicle_ports = free_udp_ports(n, consecutive=True)
    stub_log = out / "stub.log"
    stub = group.start(gpht_command(
        "stub", "--config", s.path, "--vehicles", n, "--port", vehicle_ports[0],
        "--speedup", args.speedup, "--personality", args.personality,
        "--loss", args.loss, "--latency", args.latency, "--jitter", args.jitter,
        "--duplicate", args.duplicate, *stub_keys,
        "--truth-log", out / "truth.jsonl"), stub_log)
    try:
        wait_for_line(stub, stub_log, "stub ready", 90.0)  # imports are slow on a busy machine
    except RuntimeError as exc:
        raise GphtError(f"stub did not start: {exc}") from None
    return [stub], [["--connect", f"udpout:127.0.0.1:{p}"] for p in vehicle_ports]


def reported_tracks(s: Scenario, out: Path) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Each vehicle's track (t, x, y) as it reported it to its planner (the store's
    `track`), airborne and up to its last own measurement: what scores a SITL flight.
    Each reboot restarts the vehicle clock, so later boots continue after earlier ones."""
    frame = GeoFrame.from_scenario(s)
    tracks = {}
    for i in range(1, s.scenario.agents + 1):
        path = out / f"agent-{i}.sqlite"
        if not path.exists():
            continue
        store = Store(path)
        try:
            rows = store.track()
            own = [m for m in store.measurements() if m.measurement.origin == i]
        finally:
            store.close()
        if not rows:
            continue
        boot, t_ms, lat, lon, alt = (np.array(c) for c in zip(*rows, strict=True))
        t = t_ms / 1000.0
        offset = 0.0
        for b in np.unique(boot)[1:]:
            offset = float(t[boot < b].max())
            t[boot == b] += offset
        last = own[-1].sim_time_s if own and own[-1].sim_time_s is not None else np.inf
        keep = (alt > 0.5) & (t <= last + offset)
        x, y = frame.from_geodetic(lat[keep], lon[keep])
        tracks[i] = (t[keep], np.asarray(x), np.asarray(y))
    return tracks


def flown_tracks(path: Path) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Each vehicle's true track (t, x, y) from the stub's truth log, airborne and up to
    its last reached mission item (the mission, as the offline sim counts it; not the
    flight home). The stub integrates its real motion, so exposure is measured on what
    was flown, not on straight legs."""
    rows: dict[int, list[tuple[float, float, float]]] = {}
    last_reached: dict[int, float] = {}
    if not path.exists():
        return {}
    with open(path) as f:
        for line in f:
            try:
                d = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut by the stub's exit
            sysid = int(d.get("sysid", 0))
            if d.get("event") == "reached":
                last_reached[sysid] = float(d["t"])
            elif "x" in d and d.get("alt", 0.0) > 0.5:
                rows.setdefault(sysid, []).append((d["t"], d["x"], d["y"]))
    tracks = {}
    for k, v in rows.items():
        t, x, y = (np.array(c) for c in zip(*v, strict=True))
        keep = t <= last_reached.get(k, np.inf)
        tracks[k] = (t[keep], x[keep], y[keep])
    return tracks


def record_world(s: Scenario, out: Path, run_id: str, connect: str | None) -> None:
    """The run's static part: what the planners never see (the true field)."""
    cfg = AgentConfig.from_scenario(s, 1)
    agents = list(range(1, s.scenario.agents + 1))
    with WorldLogger.open(out, run_id, agents=agents, connect=connect) as world:
        world.log_config(name=s.scenario.name, method=s.scenario.method,
                         seed=s.scenario.seed, threshold=cfg.threshold,
                         grid_shape=cfg.grid_shape, extent=cfg.extent, agents=len(agents))
        world.log_truth(field_of(s)(s.test_points()))


def score(s: Scenario, out: Path) -> tuple[RunRecord, list[dict[str, float]], list[float]]:
    """Score every agent's store against the truth: the RunRecord for the figures, and
    the per-agent figures of summary.json, and every upload's decision latency."""
    g = field_of(s)
    truth = g(s.test_points())
    plans0, homes0 = initial_plans(s), homes(s)
    truth_log = out / "truth.jsonl"
    tracks = flown_tracks(truth_log) if truth_log.exists() else reported_tracks(s, out)
    metres = GeoFrame.from_scenario(s).metres_per_unit
    records, per_agent, latencies = [], [], []
    for i in range(1, s.scenario.agents + 1):
        path = out / f"agent-{i}.sqlite"
        if not path.exists():
            continue
        store = Store(path)
        try:
            cfg = AgentConfig.from_scenario(s, i)
            state, rmse, l2 = errors_per_step(cfg, store, plans0[i - 1], homes0[i - 1], truth)
            uploads = [u for u in store.uploads() if u["outcome"] == "accepted"]
            lat = [u["latency_ms"] for u in uploads if u["latency_ms"] is not None]
            latencies.extend(lat)
            own = [m for m in store.measurements() if m.measurement.origin == i]
            times = [m.sim_time_s for m in own if m.sim_time_s is not None]
            start_s = store.meta().get("mission_start_s")
            mission_time = (times[-1] - (start_s if start_s is not None else times[0])
                            if times else math.nan)
        finally:
            store.close()
        executed = np.array(state.executed).reshape(-1, 2)
        values = g(executed) if len(executed) else np.zeros(0)
        t, x, y = tracks.get(i, (np.zeros(0), np.zeros(0), np.zeros(0)))
        # The flown path is the vehicle's track; without one, the legs from home through
        # the measurement points are the best account of it.
        flown = (np.column_stack([x, y]) if len(t) >= 2
                 else np.vstack([homes0[i - 1], executed]))
        rec = AgentRecord(
            agent=i, initial_plan=plans0[i - 1], executed=executed, values=values,
            rmse=np.array(rmse), l2=np.array(l2), mean=state.mean.copy(),
            var=state.var.copy(), circles=state.circles,
            relocations=state.relocations, path=flown,
        )
        records.append(rec)
        count, intensity = metrics.inside(values, cfg.threshold)
        exp = trajectory(g, t, x, y, cfg.threshold, metres)
        per_agent.append({
            "path_exposure": exp.path_exposure, "time_above_s": exp.time_above_s,
            "distance": exp.distance,
            "agent": i,
            "rmse": float(rmse[-1]) if rmse else math.nan,
            "l2_error": float(l2[-1]) if l2 else math.nan,
            "inside_count": count, "inside_intensity": intensity,
            "uploads": len(uploads), "mission_time_s": float(mission_time),
            "latency_p50_ms": float(np.percentile(lat, 50)) if lat else math.nan,
            "latency_p99_ms": float(np.percentile(lat, 99)) if lat else math.nan,
            "measurements": len(own),
        })
    if not records:
        raise GphtError(f"no planner store in {out}")
    cfg0 = AgentConfig.from_scenario(s, 1)
    rec = RunRecord("run:" + s.scenario.method, s.scenario.seed, cfg0.threshold,
                    cfg0.extent, cfg0.grid_shape, truth, records, scored=cfg0.scored)
    return rec, per_agent, latencies


def errors_per_step(cfg: AgentConfig, store: Store, plan0: np.ndarray, home0: np.ndarray,
                    truth: np.ndarray):
    """Rebuild the agent from its store; its RMSE and L2 error after every step."""
    rmse: list[float] = []
    l2: list[float] = []

    def on_step(_k: int, st) -> None:
        rmse.append(metrics.rmse(truth, st.mean, cfg.scored))
        l2.append(metrics.l2_error(truth, st.mean, cfg.scored))

    return rebuild(cfg, store, plan0, home0, on_step=on_step), rmse, l2


def team_summary(per_agent: list[dict[str, float]], latencies: list[float]) -> dict[str, float]:
    """`record.team_figures`, except that the mission lasts as long as its longest agent
    and the latency percentiles are over all uploads, not averaged."""
    team = team_figures(per_agent)
    team["mission_time_s"] = float(np.max([a["mission_time_s"] for a in per_agent]))
    for k, q in (("latency_p50_ms", 50), ("latency_p99_ms", 99)):
        team[k] = float(np.percentile(latencies, q)) if latencies else math.nan
    return team


def run_table(per_agent: list[dict[str, float]], team: dict[str, float]):
    from rich.table import Table

    t = Table(title="flight")
    keys = metrics.keys("flight")
    t.add_column("agent")
    for k in keys:
        t.add_column(k, justify="right")
    for a in per_agent:
        t.add_row(str(a["agent"]), *(f"{a[k]:.4g}" for k in keys))
    t.add_row("team", *(f"{team[k]:.4g}" for k in keys), style="bold")
    return t
