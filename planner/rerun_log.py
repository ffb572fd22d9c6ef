"""Rerun recording of a run: one `AgentLogger` per agent, one `WorldLogger` per driver.

Every process of a run records with application id `gpht` and the run's id as recording
id, so the viewer shows one recording; each process writes its own file
(`DIR/agent-I.rrd`, `DIR/world.rrd`), because two writers of one .rrd lose data silently.
`merge_recordings` joins them into `DIR/run.rrd` at the end.

Entity paths (images are in pixel coordinates, y down, and every point is converted to
pixel space, so one Spatial2DView lines everything up):

    /world/truth                 DepthImage, static (only a driver that knows the truth)
    /world/config                GphtWorld: scenario name, method, seed, threshold, grid
    /agents/I/config             GphtConfig, static: what replay needs to rebuild the GP
    /agents/I/initial_plan       Points2D + GphtPlan (float64 domain points), static
    /agents/I/estimate           DepthImage, float64, every step (replay checks it)
    /agents/I/variance           DepthImage, float32 (display only)
    /agents/I/binary_map         SegmentationImage (0 cool, 1 hot)
    /agents/I/circles            Ellipses2D
    /agents/I/position           Points2D
    /agents/I/executed           LineStrips2D
    /agents/I/plan               Points2D, the remaining plan
    /agents/I/measurement        Points2D + GphtMeasurement (float64 x, y, value)
    /agents/I/gp                 GphtStep: what replay re-runs, one row per step (below)
    /metrics/I/NAME              Scalars (rmse, inside_count, uploads, latency, ...)
    /events/I, /events/world     TextLog (uploads, relocations, peers met, errors)

A restarted planner never overwrites its predecessor's file: it writes the next
segment `agent-I.rK.rrd`, whose first row restates the whole GP (`rebase`).

The `/agents/I/gp` row of step k holds, in float64, the measurements the GP conditioned
on during that step in their order (own first, then peers' in `data` mode: the GP is
order dependent), the prior-mean grid if the step changed it (`average` mode), the
circles, and the counters. A step only adds measurements before it changes the prior
(see `planner.agent.step`), and setting a prior recomputes the mean from the data alone,
so "add these, then set this prior" reproduces the step exactly. Everything replay
needs sits in one row, written by one log call, so a truncated file holds a step's row
whole or not at all.

Disabled loggers (`enabled=False`, `--rerun off`) never import rerun and cost one
attribute test per call.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from planner.agent import AgentConfig, AgentState, StepResult

APP_ID = "gpht"
WORLD_FILE = "world.rrd"
RUN_FILE = "run.rrd"
STEP_ARCHETYPE = "GphtStep"
COLORS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
          (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]

Extent = tuple[float, float, float, float]


def agent_file(folder: Path, agent: int, segment: int = 0) -> Path:
    """`agent-I.rrd`, or `agent-I.rK.rrd` for the K-th resumed segment."""
    return Path(folder) / (f"agent-{agent}.rrd" if segment == 0 else
                           f"agent-{agent}.r{segment}.rrd")


def free_agent_file(folder: Path, agent: int) -> Path:
    """The first agent file of `folder` that does not exist yet: a restarted planner
    writes a new segment rather than overwrite what its predecessor recorded."""
    k = 0
    while agent_file(folder, agent, k).exists():
        k += 1
    return agent_file(folder, agent, k)


def recording_files(folder: Path) -> list[Path]:
    """A run folder's per-process files in replay order: world, then each agent's
    segments oldest first (a later segment's rows win for a step in both)."""
    def key(p: Path) -> tuple[int, int]:
        stem = p.name.removeprefix("agent-").removesuffix(".rrd")
        agent, _, seg = stem.partition(".r")
        return (int(agent), int(seg or 0)) if agent.isdigit() and (seg or "0").isdigit() \
            else (1 << 30, 0)

    folder = Path(folder)
    world = [folder / WORLD_FILE] if (folder / WORLD_FILE).exists() else []
    return world + sorted(folder.glob("agent-*.rrd"), key=key)


def color(agent: int) -> tuple[int, int, int]:
    return COLORS[(agent - 1) % len(COLORS)]


def to_pixels(points: np.ndarray, grid_shape: tuple[int, int], extent: Extent) -> np.ndarray:
    """Domain points (m, 2) to image pixel coordinates (u right, v down); test-grid node
    (i, j) lands on the centre of pixel (j, ny - 1 - i)."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    x0, x1, y0, y1 = extent
    ny, nx = grid_shape
    u = (p[:, 0] - x0) / (x1 - x0) * (nx - 1) + 0.5
    v = (y1 - p[:, 1]) / (y1 - y0) * (ny - 1) + 0.5
    return np.column_stack([u, v])


def to_image(values: np.ndarray, grid_shape: tuple[int, int]) -> np.ndarray:
    """Test-grid values (rows = y up) as an image (rows = y down)."""
    return np.ascontiguousarray(np.asarray(values).reshape(grid_shape)[::-1])


def from_image(image: np.ndarray) -> np.ndarray:
    """The inverse of `to_image`, flattened back to test-grid order."""
    return np.ascontiguousarray(image[::-1]).ravel()


def blueprint(agents: list[int]):
    """The default layout: one map per agent (estimate, map, circles, paths, every agent's
    position), the true field, the metrics plots and the event log."""
    import rerun.blueprint as rrb

    maps = [
        rrb.Spatial2DView(
            name=f"agent {i}", origin="/",
            contents=[f"/agents/{i}/**", f"- /agents/{i}/variance",
                      *(f"/agents/{j}/position" for j in agents if j != i)],
        )
        for i in agents
    ]
    world = rrb.Spatial2DView(
        name="truth and paths", origin="/",
        contents=["/world/truth", *(f"/agents/{i}/executed" for i in agents),
                  *(f"/agents/{i}/position" for i in agents)],
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Grid(*maps, world),
            rrb.Vertical(rrb.TimeSeriesView(name="metrics", origin="/metrics"),
                         rrb.TextLogView(name="events", origin="/events")),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="step"),
        collapse_panels=False,
    )


def check_viewer(url: str, timeout: float = 2.0) -> None:
    """Fail early, in one line, if nothing listens at a viewer URL
    (`rerun+http://HOST:PORT/proxy`): rerun itself would retry in the background and
    block the first flush for 12 s."""
    import socket
    from urllib.parse import urlparse

    from planner.errors import GphtError

    u = urlparse(url.removeprefix("rerun+"))
    if u.scheme not in ("http", "https") or not u.hostname:
        raise GphtError(f"--rerun-connect: expected rerun+http://HOST:PORT/proxy, got {url!r}")
    port = u.port or (443 if u.scheme == "https" else 9876)
    try:
        socket.create_connection((u.hostname, port), timeout=timeout).close()
    except OSError as exc:
        raise GphtError(f"--rerun-connect: no viewer at {url} ({exc.strerror or exc}); start "
                        f"one with `rerun --port {port}`") from None


def _open_stream(path: Path, run_id: str, agents: list[int], connect: str | None,
                 strict: bool):
    import rerun as rr

    if strict:  # process-wide: archetypes are checked when built, before any log call
        rr.set_strict_mode(True)

    if connect:
        check_viewer(connect)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(APP_ID, recording_id=run_id)
    bp = blueprint(agents)
    if connect:
        rec.set_sinks(rr.FileSink(str(path)), rr.GrpcSink(connect), default_blueprint=bp)
    else:
        rec.save(path, default_blueprint=bp)
    return rec


class _Logger:
    """What the agent and world loggers share: the stream, strictness, events, close."""

    # A viewer that goes away must not stall or kill a planner: flushes are bounded and
    # their errors are warnings (the file sink is flushed first, being listed first).
    FLUSH_TIMEOUT_S = 2.0

    def __init__(self, rec: Any, events_path: str, strict: bool) -> None:
        self._rec = rec
        self._events = events_path
        self._strict = strict
        self._flush_failed = False
        self._grid_shape: tuple[int, int] | None = None

    @property
    def enabled(self) -> bool:
        return self._rec is not None

    def _log(self, path: str, *archetypes: Any, static: bool = False) -> None:
        self._rec.log(path, *archetypes, static=static, strict=self._strict)

    def _time(self, step: int, sim_time: float) -> None:
        self._rec.set_time("step", sequence=int(step))
        self._rec.set_time("sim_time", duration=float(sim_time))

    def log_event(self, kind: str, text: str, level: str = "INFO",
                  step: int | None = None, sim_time: float | None = None) -> None:
        """A TextLog line `kind: text` (kind: upload, relocation, peers, error, ...), at the
        current step unless `step` is given."""
        if self._rec is None:
            return
        import rerun as rr

        if step is not None:
            self._time(step, sim_time or 0.0)
        self._log(self._events, rr.TextLog(f"{kind}: {text}", level=level))

    def log_truth(self, truth: np.ndarray, grid_shape: tuple[int, int] | None = None,
                  value_range: tuple[float, float] | None = None) -> None:
        """The true field over the test grid, once and static, under /world/truth. Only a
        driver that knows the truth calls this (the simulator, `gpht run`). The grid
        shape defaults to the agent's (or the one given to `WorldLogger.log_config`)."""
        if self._rec is None:
            return
        import rerun as rr

        grid_shape = grid_shape or self._grid_shape
        if grid_shape is None:
            raise ValueError("log_truth: grid_shape is needed before log_config")

        lo, hi = value_range or (float(np.min(truth)), float(np.max(truth)))
        self._log("/world/truth", rr.DepthImage(to_image(np.asarray(truth, float), grid_shape),
                                                colormap="viridis", depth_range=[lo, hi]),
                  static=True)

    def flush(self) -> None:
        """Push everything logged so far to the file (and viewer): after a flush, a killed
        process leaves a file that replays up to this point."""
        if self._rec is None:
            return
        try:
            self._rec.flush(timeout_sec=self.FLUSH_TIMEOUT_S)
        except Exception as exc:  # rerun raises plain exceptions for sink failures
            if not self._flush_failed:
                self._flush_failed = True
                import warnings

                warnings.warn(f"rerun: flush failed ({exc}); recording goes on", stacklevel=2)

    def close(self) -> None:
        """Flush and write the file's footer. Safe to call twice."""
        if self._rec is not None:
            self.flush()
            self._rec.disconnect()
            self._rec = None

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class WorldLogger(_Logger):
    """The driver's own file (`world.rrd`): the truth, the run's description, its events."""

    @classmethod
    def open(cls, path: Path, run_id: str, *, agents: list[int], connect: str | None = None,
             enabled: bool = True, strict: bool = False) -> WorldLogger:
        """`path` is a run folder (the file is `world.rrd` in it) or a .rrd path."""
        if not enabled:
            return cls(None, "/events/world", strict)
        path = Path(path)
        if path.suffix != ".rrd":
            path = path / WORLD_FILE
        return cls(_open_stream(path, run_id, agents, connect, strict), "/events/world", strict)

    def log_config(self, *, name: str, method: str, seed: int, threshold: float,
                   grid_shape: tuple[int, int], extent: Extent, agents: int) -> None:
        if self._rec is None:
            return
        import rerun as rr

        self._grid_shape = tuple(grid_shape)
        self._log("/world/config", rr.DynamicArchetype("GphtWorld", components={
            "name": name, "method": method, "seed": np.array([seed], np.int64),
            "threshold": np.array([threshold], np.float64),
            "grid_shape": np.array(grid_shape, np.int64),
            "extent": np.array(extent, np.float64), "agents": np.array([agents], np.int64),
        }), static=True)


class AgentLogger(_Logger):
    """One agent's recording: config and initial plan (static), then `log_step` after each
    `planner.agent.step`. One per planner process, or one per agent in the simulator."""

    def __init__(self, rec: Any, config: AgentConfig | None, strict: bool,
                 value_range: tuple[float, float] | None) -> None:
        super().__init__(rec, f"/events/{config.agent}" if config else "/events/0", strict)
        self.config = config
        self._value_range = value_range
        self._n_known = 0
        self._prior_version = 0  # the prior last logged: state.prior_version ...
        self._prior_obj: Any = None  # ... or, for agents without it, the GP's prior object
        self._series: set[str] = set()
        self._step: int | None = None
        if config is not None:
            self._grid_shape = config.grid_shape
        if rec is not None:
            self._root = f"/agents/{config.agent}"
            self._log_config()

    @classmethod
    def open(cls, path: Path, run_id: str, config: AgentConfig, *, connect: str | None = None,
             enabled: bool = True, strict: bool = False, agents: list[int] | None = None,
             value_range: tuple[float, float] | None = None) -> AgentLogger:
        """Start recording agent `config.agent` of run `run_id`.

        `path`: a run folder, or a .rrd path. In a folder the file is `agent-I.rrd`, or,
            if that exists (a restarted planner), the next free `agent-I.rK.rrd`.
        `connect`: a viewer URL (`rerun+http://HOST:PORT/proxy`) to send to as well.
        `enabled=False`: a logger whose calls do nothing (and rerun is never imported).
        `strict`: malformed log calls raise instead of warning (tests); this turns on
            rerun's strict mode for the whole process.
        `agents`: every agent of the run, for the stored blueprint (default: this one).
        `value_range`: the colour range of the estimate (e.g. the field's bounds).
        """
        if not enabled:
            return cls(None, None, strict, value_range)
        path = Path(path)
        if path.suffix != ".rrd":
            path = free_agent_file(path, config.agent)
        rec = _open_stream(path, run_id, agents or [config.agent], connect, strict)
        return cls(rec, config, strict, value_range)

    def _px(self, points: np.ndarray) -> np.ndarray:
        return to_pixels(points, self.config.grid_shape, self.config.extent)

    def _log_config(self) -> None:
        import rerun as rr

        c = self.config
        self._log(f"{self._root}/config", rr.DynamicArchetype("GphtConfig", components={
            "agent": np.array([c.agent], np.int64), "method": c.method,
            "sharing": c.sharing, "seed": np.array([c.seed], np.int64),
            "alpha": np.array([c.alpha], np.float64), "beta": np.array([c.beta], np.float64),
            "noise": np.array([c.noise], np.float64),
            "threshold": np.array([c.threshold], np.float64),
            "grid_shape": np.array(c.grid_shape, np.int64),
            "extent": np.array(c.extent, np.float64),
            "r_min": np.array([c.r_min], np.float64), "r_max": np.array([c.r_max], np.float64),
            "R_c": np.array([c.R_c], np.float64),
        }), static=True)
        self._log(f"{self._root}/binary_map", rr.AnnotationContext(
            [(0, "cool", (0, 0, 0, 0)), (1, "hot", (255, 40, 40, 110))]), static=True)

    def log_start(self, state: AgentState) -> None:
        """The initial plan and home, static; call once, before the first step."""
        if self._rec is None:
            return
        import rerun as rr

        plan = np.asarray(state.plan, dtype=np.float64).reshape(-1, 2)
        self._log(f"{self._root}/initial_plan",
                  rr.Points2D(self._px(plan), radii=0.6, colors=[(200, 200, 200)]),
                  rr.DynamicArchetype("GphtPlan", components={
                      "points": plan.ravel(),
                      "home": np.asarray(state.position, np.float64).ravel()}),
                  static=True)
        # The static part goes to the file now, so that even a process killed early
        # leaves a file that says which agent and GP it was.
        self.flush()

    def log_step(self, state: AgentState, result: StepResult, sim_time: float = 0.0,
                 metrics: dict[str, float] | None = None) -> None:
        """Everything about step `result.step`, read from `state` just after it."""
        if self._rec is None:
            return
        import rerun as rr

        c = self.config
        root = self._root
        self._time(result.step, sim_time)

        # The first step this logger sees is not step 0 for a resumed planner: that row
        # then restates the GP from scratch (every measurement, the current prior), and
        # replay restarts its GP there. Equal to the live one to rounding: a prior change
        # recomputes the residuals of all measurements anyway.
        rebase = self._step is None and result.step > 0
        start = 0 if rebase else self._n_known
        self._step = result.step
        new = list(itertools.islice(state.known.values(), start, None))
        self._n_known = len(state.known)
        gp = state.gp
        row: dict[str, Any] = {
            "origin": np.array([m.origin for m in new], np.int64),
            "seq": np.array([m.seq for m in new], np.int64),
            "x": np.array([m.x for m in new], np.float64),
            "y": np.array([m.y for m in new], np.float64),
            "value": np.array([m.value for m in new], np.float64),
            "n": np.array([gp.n], np.int64),
            "circles": np.asarray(state.circles, np.float64).ravel(),
            "relocations": np.array([state.relocations], np.int64),
            "relocation_failures": np.array([state.relocation_failures], np.int64),
            "peers_met": np.array([state.peers_met], np.int64),
        }
        prior = self._prior_change(state)
        if rebase:
            row["rebase"] = np.array([1], np.int64)
            prior = self._current_prior(state)
        if prior is not None:
            row["prior_mean"] = prior
        self._log(f"{root}/gp", rr.DynamicArchetype(STEP_ARCHETYPE, components=row))

        m = result.measurement
        px = self._px(np.array([[m.x, m.y]]))
        col = color(c.agent)
        self._log(f"{root}/measurement",
                  rr.Points2D(px, radii=1.0, colors=[col], labels=[f"{m.value:.3g}"]),
                  rr.DynamicArchetype("GphtMeasurement", components={
                      "x": np.array([m.x]), "y": np.array([m.y]), "value": np.array([m.value])}))
        self._log(f"{root}/position", rr.Points2D(self._px(state.position), radii=2.0,
                                                  colors=[col], labels=[f"agent {c.agent}"]))
        self._log(f"{root}/executed", rr.LineStrips2D([self._px(np.array(state.executed))],
                                                      colors=[col], radii=0.3))
        self._log(f"{root}/plan", rr.Points2D(self._px(state.plan), radii=0.7, colors=[col]))

        lo, hi = self._value_range or (float(np.min(gp.mean)), float(np.max(gp.mean)) + 1e-12)
        self._log(f"{root}/estimate", rr.DepthImage(to_image(gp.mean, c.grid_shape),
                                                    colormap="viridis", depth_range=[lo, hi]))
        self._log(f"{root}/variance", rr.DepthImage(
            to_image(gp.var.astype(np.float32), c.grid_shape), colormap="magma",
            depth_range=[0.0, c.alpha**2]))
        if state.binary_map is not None:
            self._log(f"{root}/binary_map", rr.SegmentationImage(
                to_image(np.asarray(state.binary_map, np.uint8), c.grid_shape)))
        circles = np.asarray(state.circles, dtype=float).reshape(-1, 3)
        ny, nx = c.grid_shape
        x0, x1, y0, y1 = c.extent
        scale = np.array([(nx - 1) / (x1 - x0), (ny - 1) / (y1 - y0)])
        self._log(f"{root}/circles", rr.Ellipses2D(
            centers=self._px(circles[:, :2]), half_sizes=circles[:, 2:3] * scale,
            colors=[(255, 255, 255)], line_radii=0.4))

        scalars = {"relocations": state.relocations, "peers_met": state.peers_met,
                   "measurements": gp.n, **(metrics or {})}
        for name, value in scalars.items():
            self._scalar(name, value)

        if result.moved:
            self.log_event("relocation", f"moved {result.moved} planned point(s) out of "
                           f"{len(circles)} circle(s)")
        if result.failed:
            self.log_event("relocation", f"{result.failed} point(s) could not be moved",
                           level="WARN")
        if result.peers:
            self.log_event("peers", "met agent(s) " + ", ".join(map(str, result.peers)))

    def _prior_change(self, state: AgentState) -> np.ndarray | None:
        """The GP's prior-mean grid if it changed since the last step (`average` mode)."""
        version = getattr(state, "prior_version", None)
        if version is not None:  # the agent keeps the fused grid it set as prior
            if version == self._prior_version:
                return None
            self._prior_version = version
            return np.asarray(state.prior_grid, np.float64)
        # Older agents: the prior object changes only when a peer's average was applied,
        # and the GP keeps its values on the test grid (bilinear is exact at the nodes).
        if state.gp._prior is self._prior_obj:
            return None
        self._prior_obj = state.gp._prior
        return np.asarray(state.gp._prior_test, np.float64)

    @staticmethod
    def _current_prior(state: AgentState) -> np.ndarray | None:
        if getattr(state, "prior_version", 0):
            return np.asarray(state.prior_grid, np.float64)
        if getattr(state, "prior_version", None) is None and state.gp._prior is not None:
            return np.asarray(state.gp._prior_test, np.float64)
        return None

    def log_metrics(self, metrics: dict[str, float], step: int | None = None,
                    sim_time: float | None = None) -> None:
        """Scalars under /metrics/I/NAME, at `step` or the last logged step."""
        if self._rec is None:
            return
        if step is not None:
            self._time(step, sim_time or 0.0)
        for name, value in metrics.items():
            self._scalar(name, value)

    def log_summary(self, extra: dict[str, float]) -> None:
        """End-of-run figures of this agent (at the last step), and their order, so that
        replay's table has the driver's columns in the driver's order."""
        if self._rec is None or not extra:
            return
        import rerun as rr

        self.log_metrics(extra)
        self._log(f"{self._root}/summary", rr.DynamicArchetype("GphtSummary", components={
            "names": list(extra)}), static=True)

    def _scalar(self, name: str, value: float) -> None:
        import rerun as rr

        path = f"/metrics/{self.config.agent}/{name}"
        if name not in self._series:
            self._series.add(name)
            self._log(path, rr.SeriesLines(names=[f"{name} {self.config.agent}"],
                                           colors=[color(self.config.agent)]), static=True)
        self._log(path, rr.Scalars([float(value)]))


@dataclass(frozen=True)
class RerunTarget:
    """Where a driver records: a run folder, the run id, and an optional live viewer."""

    folder: Path
    run_id: str
    connect: str | None = None
    strict: bool = False


def merge_recordings(files: list[Path], out_path: Path, run_id: str,
                     agents: list[int] | None = None) -> Path:
    """Join per-process files into one recording (`runs/ID/run.rrd`) with the default
    blueprint for all agents. Files without a footer (a killed process) are read up to
    their last whole message."""
    import rerun as rr

    from planner.replay import read_chunks

    chunks = []
    for f in files:
        chunks.extend(read_chunks(Path(f)))
    if agents is None:
        agents = sorted({int(c.entity_path.split("/")[2]) for c in chunks
                         if c.entity_path.startswith("/agents/")})
    out_path = Path(out_path)
    tmp = out_path.with_suffix(".rrd.part")
    rec = rr.RecordingStream(APP_ID, recording_id=run_id, send_properties=False)
    rec.save(tmp, default_blueprint=blueprint(agents))
    rec.send_chunks(chunks)
    rec.flush()
    rec.disconnect()
    tmp.replace(out_path)
    return out_path


def log_scores(path: Path, run_id: str, scores: dict[int, dict[str, list[float]]]) -> Path:
    """The truth-based metrics of a flown run (`gpht run` computes them after the fact,
    since planners never see the truth), per agent and step, as /metrics/I/NAME in a
    file of the run's recording."""
    import rerun as rr

    rec = _open_stream(Path(path), run_id, sorted(scores), None, False)
    for agent, series in scores.items():
        for name, values in series.items():
            entity = f"/metrics/{agent}/{name}"
            rec.log(entity, rr.SeriesLines(names=[f"{name} {agent}"], colors=[color(agent)]),
                    static=True)
            for k, v in enumerate(values):
                rec.set_time("step", sequence=k)
                rec.log(entity, rr.Scalars([float(v)]))
    rec.flush()
    rec.disconnect()
    return Path(path)


class FleetRecorder:
    """Records an in-process fleet (the offline simulator) the way a run's processes do:
    `world.rrd` from the driver that knows the truth, and one file per agent."""

    def __init__(self, target: RerunTarget, *, name: str, method: str, seed: int,
                 states: list[AgentState], truth: np.ndarray,
                 metres_per_unit: float = 1.0, speed_m_s: float = 1.0) -> None:
        ids = [a.config.agent for a in states]
        cfg = states[0].config
        lo, hi = float(np.min(truth)), float(np.max(truth))
        self.folder = Path(target.folder)
        # A new simulated run replaces the folder's recordings (else its agents' files
        # would be taken for resumed segments of the old run).
        for old in [self.folder / RUN_FILE, *recording_files(self.folder)]:
            old.unlink(missing_ok=True)
        self.world = WorldLogger.open(self.folder, target.run_id, agents=ids,
                                      connect=target.connect, strict=target.strict)
        self.world.log_config(name=name, method=method, seed=seed, threshold=cfg.threshold,
                              grid_shape=cfg.grid_shape, extent=cfg.extent, agents=len(ids))
        self.world.log_truth(truth, cfg.grid_shape, (lo, hi))
        self.agents = []
        for a in states:
            log = AgentLogger.open(self.folder, target.run_id, a.config, connect=target.connect,
                                   strict=target.strict, agents=ids, value_range=(lo, hi))
            log.log_start(a)
            self.agents.append(log)
        self._threshold = cfg.threshold
        self._seconds_per_unit = metres_per_unit / speed_m_s
        self._clock = np.zeros(len(states))
        self._last = [np.asarray(a.position, float) for a in states]
        self._inside = np.zeros(len(states))
        self._intensity = np.zeros(len(states))

    def log_step(self, i: int, state: AgentState, result: StepResult, *, true_value: float,
                 rmse: float, l2_error: float) -> None:
        """Agent i's step, with the metrics only the simulator can compute."""
        m = result.measurement
        here = np.array([m.x, m.y])
        self._clock[i] += float(np.hypot(*(here - self._last[i]))) * self._seconds_per_unit
        self._last[i] = here
        if true_value > self._threshold:
            self._inside[i] += 1
            self._intensity[i] += true_value
        self.agents[i].log_step(state, result, sim_time=self._clock[i], metrics={
            "rmse": rmse, "l2_error": l2_error, "inside_count": self._inside[i],
            "inside_intensity": self._intensity[i]})

    def files(self) -> list[Path]:
        return [self.folder / WORLD_FILE, *(agent_file(self.folder, log.config.agent)
                                            for log in self.agents)]

    def close(self, extras: list[dict[str, float]] | None = None) -> list[Path]:
        """Close every file; `extras` (per agent, the record's driver figures such as
        exposure) are logged as final metrics so that replay prints the same table."""
        for log, extra in zip(self.agents, extras or [{}] * len(self.agents), strict=True):
            log.log_summary(extra)
        for log in [self.world, *self.agents]:
            log.close()
        return self.files()


# --- command-line plumbing shared by `gpht sim`, `gpht plan` and `gpht run` ------------

def add_rerun_flags(p) -> None:
    """`--rerun off|PATH` and `--rerun-connect URL` on an argparse parser."""
    p.add_argument("--rerun", default="off", metavar="off|PATH",
                   help="record to Rerun: a run folder (one file per agent, merged into "
                        "run.rrd) or a .rrd file; 'off' (default) records nothing")
    p.add_argument("--rerun-connect", metavar="URL",
                   help="also stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy")


def logger_from_args(args, run_id: str, config: AgentConfig, *, agents: list[int] | None = None,
                     value_range: tuple[float, float] | None = None) -> AgentLogger:
    """The `gpht plan` process's logger from `--rerun off|PATH` and `--rerun-connect`: a
    disabled one for `off`; else PATH is the run folder (`gpht run` passes runs/ID) or
    this process's own .rrd file."""
    if str(args.rerun).lower() == "off":
        if getattr(args, "rerun_connect", None):
            from planner.errors import GphtError

            raise GphtError("--rerun-connect needs --rerun PATH (the files are always written)")
        return AgentLogger.open(Path("."), run_id, config, enabled=False)
    return AgentLogger.open(Path(args.rerun), run_id, config, connect=args.rerun_connect,
                            agents=agents, value_range=value_range)


def sim_target(args, s, method: str) -> RerunTarget | None:
    """Where `gpht sim` records, from its flags; None when recording is off. A .rrd
    PATH gets its per-agent files in a `NAME.parts` folder next to it."""
    import time

    if str(args.rerun).lower() == "off":
        if args.rerun_connect:
            from planner.errors import GphtError

            raise GphtError("--rerun-connect needs --rerun PATH (the files are always written)")
        return None
    path = Path(args.rerun)
    folder = path.with_suffix(".parts") if path.suffix == ".rrd" else path
    run_id = f"{s.scenario['name']}-{method}-seed{s.scenario['seed']}-" + time.strftime(
        "%Y%m%d-%H%M%S")
    return RerunTarget(folder, run_id, args.rerun_connect)


def finish_recording(target: RerunTarget, spec: str) -> Path:
    """Merge a driver's per-process files: into `run.rrd` in the run folder, or into the
    .rrd PATH the user named (then the parts folder is removed)."""
    import shutil

    folder = Path(target.folder)
    files = recording_files(folder)
    path = Path(spec)
    if path.suffix == ".rrd":
        merge_recordings(files, path, target.run_id)
        shutil.rmtree(folder)
        return path
    return merge_recordings(files, folder / RUN_FILE, target.run_id)
