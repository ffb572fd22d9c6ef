"""Rerun recording of a run: one `AgentLogger` per agent, one `WorldLogger` per driver.

Every process of a run records with application id `gpht` and the run's id as recording
id, and writes its own file (`DIR/agent-I.rrd`, `DIR/world.rrd`; two writers of one
.rrd lose data silently). Those files are the recording: the viewer opens them together
(`rerun DIR`), as does `gpht replay DIR`; no merged second copy is written. The
offline simulator, one process, writes one file when given a .rrd path.

Entity paths (pixel coordinates, see `planner.recording.rerun_layout`):

    /world/truth                 field image (below), static (a driver that knows it)
    /world/config                GphtWorld: scenario name, method, seed, threshold, grid
    /world/frame                 LineStrips2D, static: the domain's outline
    /agents/I/config             GphtConfig, static: what replay needs to rebuild the GP
    /agents/I/initial_plan       Points2D + GphtPlan (float64 domain points), static
    /agents/I/gp                 GphtStep: what replay re-runs, one row per step (below)
    /agents/I/estimate           field image of the GP's mean (display only)
    /agents/I/sigma              field image of the GP's standard deviation
    /agents/I/hot                LineStrips2D: outline of the hot-region map
    /agents/I/circles            LineStrips2D: the fitted circles, clipped to the domain
    /agents/I/plan               Points2D, the remaining plan
    /agents/I/position           Points2D
    /agents/I/trail              LineStrips2D, the last TRAIL_STEPS legs
    /agents/I/measurements       Points2D: every own measurement, coloured by its value
    /agents/I/summary            GphtSummary, static: the driver's end-of-run figures
    /metrics/Q/I, /metrics/Q/team  Scalars, one entity per quantity Q and agent
    /events/I, /events/world     TextLog (uploads, relocations, peers met, errors)

A field image is a SegmentationImage of colour classes spread evenly over a value range
(`rerun_layout.level_ids`), with an AnnotationContext whose labels name the quantity and
the value (the tooltip reads `field 0.117`) and a `GphtScale` (range, levels) to decode
it; both are logged when the range changes, static when the range is fixed.

The `/agents/I/gp` row of step k holds, in float64, the measurements the GP conditioned
on during that step in their order (own first, then peers' in `data` mode: the GP is
order dependent), the prior-mean grid if the step changed it (`average` mode), the
circles, the counters, and a digest of the float64 estimate after the step. Everything
replay needs is in that one row, so a file cut anywhere holds a step whole or not at all.

Rows are written in batches: a logger flushes after its first step, then every
BATCH_STEPS steps or BATCH_SECONDS seconds, whichever comes first, so each entity gets
one chunk per batch rather than one per step (chunks carry their schema; per-step chunks
were most of a file). A killed process loses at most its last batch from the recording
(its store keeps everything): replay then stops at that gap, and the steps a restarted
planner records after it are not replayed. A planner flushes after every step, so that
it loses none; its file is merged into few chunks when it closes (`compact`).

A restarted planner never overwrites its predecessor's file: it writes the next
segment `agent-I.rK.rrd`, whose first row restates the whole GP (`rebase`).

Disabled loggers (`enabled=False`, `--rerun off`) never import rerun and cost one
attribute test per call.
"""

from __future__ import annotations

import hashlib
import itertools
import os
import shutil
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from planner.recording.rerun_layout import (
    CIRCLE_COLOR,
    FIELD_COLORMAP,
    FIELD_LEVELS,
    HOT_COLOR,
    PLOTS,
    SIGMA_COLORMAP,
    SIGMA_LEVELS,
    TEAM_COLOR,
    TRAIL_STEPS,
    Extent,
    blueprint,
    circle_strips,
    color,
    from_image,
    hot_outline,
    level_classes,
    level_ids,
    to_image,
    to_pixels,
    value_colors,
)

if TYPE_CHECKING:
    from planner.core.agent import AgentConfig, AgentState, StepResult

__all__ = ["APP_ID", "RUN_FILE", "STEP_ARCHETYPE", "WORLD_FILE", "AgentLogger", "FleetRecorder",
           "RerunTarget", "WorldLogger", "agent_file", "estimate_digest", "from_image",
           "recording_files", "to_image", "to_pixels"]

APP_ID = "gpht"
WORLD_FILE = "world.rrd"
RUN_FILE = "run.rrd"  # a merged copy, as older versions wrote it; replay still reads one
STEP_ARCHETYPE = "GphtStep"
SIGMA_STRIDE = 2  # the sigma image keeps every other test-grid node
BATCH_STEPS = 10
BATCH_SECONDS = 5.0
# Events a step itself yields; `log_step` records them, in one wording, so a driver
# that also reports them (the planner, to its store) does not log them twice.
STEP_EVENTS = frozenset({"peers", "relocation", "reorder", "route"})


def estimate_digest(mean: np.ndarray) -> np.ndarray:
    """16-byte BLAKE2b digest of the float64 estimate: what replay checks bit for bit."""
    data = np.ascontiguousarray(np.asarray(mean, dtype=np.float64)).tobytes()
    return np.frombuffer(hashlib.blake2b(data, digest_size=16).digest(), dtype=np.uint8)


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
    """A run folder's .rrd files in replay order: world, then each agent's segments
    oldest first (a later segment's rows win for a step in both), then the rest
    (`scores.rrd`). A merged `run.rrd` of an older version is left out: it repeats them."""
    def key(p: Path) -> tuple[int, int, int]:
        if p.name == WORLD_FILE:
            return (0, 0, 0)
        stem = p.name.removeprefix("agent-").removesuffix(".rrd")
        agent, _, seg = stem.partition(".r")
        if p.name.startswith("agent-") and agent.isdigit() and (seg or "0").isdigit():
            return (1, int(agent), int(seg or 0))
        return (2, 0, 0)

    files = [p for p in Path(folder).glob("*.rrd") if p.name != RUN_FILE]
    return sorted(files, key=lambda p: (key(p), p.name))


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
                        f"one with `rerun --bind 127.0.0.1 --port {port}`") from None


def rerun_exe() -> str | None:
    """The `rerun` binary itself (rerun-sdk's rerun_cli; killing the wrapper script
    would orphan it), or None."""
    try:
        import rerun_cli

        exe = Path(rerun_cli.__file__).parent / "rerun"
        if exe.exists():
            return str(exe)
    except ImportError:
        pass
    return shutil.which("rerun")


COMPACT_MAX_SIZE = "256KiB"  # the largest merged chunk (see `compact`)


def compact(path: Path) -> None:
    """Rewrite a closed .rrd with its chunks merged (`rerun rrd optimize`), in place and
    atomically. A planner flushes after every step, so that a killed one leaves every step
    it stored, and each flush cuts one chunk per entity, each with its schema: about
    three times the size of the merged file. If that fails the file stays as written.

    Chunks stay under COMPACT_MAX_SIZE: the viewer (0.46) draws a segmentation image from
    a chunk of 100 estimate images (2 MB) with the wrong class colours (class k as about
    0.74 k, checked against the annotation context in the file), and from chunks of
    12 images right."""
    import warnings

    path = Path(path)
    part = path.with_name(path.name + ".part")  # not *.rrd: never read as a recording
    exe = rerun_exe()
    try:
        if exe is None:
            raise OSError("no rerun executable")
        subprocess.run([exe, "rrd", "optimize", "--max-size", COMPACT_MAX_SIZE, str(path),
                        "-o", str(part)], check=True, capture_output=True, timeout=120)
        os.replace(part, path)
    except (OSError, subprocess.SubprocessError) as exc:
        part.unlink(missing_ok=True)
        warnings.warn(f"rerun: {path.name} left unmerged ({exc})", stacklevel=2)


def _open_stream(path: Path, run_id: str, agents: list[int], kind: str, connect: str | None,
                 strict: bool):
    import rerun as rr

    if strict:  # process-wide: archetypes are checked when built, before any log call
        rr.set_strict_mode(True)

    if connect:
        check_viewer(connect)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # The loggers decide when a batch is written (`_Logger._step_done`); the SDK's own
    # batcher would cut a chunk every 200 ms.
    batcher = rr.ChunkBatcherConfig(flush_tick=3600.0, flush_num_bytes=256 << 20,
                                    flush_num_rows=1 << 30)
    rec = rr.RecordingStream(APP_ID, recording_id=run_id, batcher_config=batcher)
    bp = blueprint(agents, kind)
    if connect:
        rec.set_sinks(rr.FileSink(str(path)), rr.GrpcSink(connect), default_blueprint=bp)
    else:
        rec.save(path, default_blueprint=bp)
    return rec


class _Logger:
    """What the agent and world loggers share: the stream, batching, events, close."""

    # A viewer that goes away must not stall or kill a planner: flushes are bounded and
    # their errors are warnings (the file sink is flushed first, being listed first).
    FLUSH_TIMEOUT_S = 2.0

    def __init__(self, rec: Any, events_path: str, strict: bool, owns: bool = True,
                 file: Path | None = None) -> None:
        self._rec = rec
        self._file = file  # the .rrd this logger alone writes, if any
        self._events = events_path
        self._strict = strict
        self._owns = owns  # False: a stream shared with other loggers (one-file sim)
        self._flush_failed = False
        self._grid_shape: tuple[int, int] | None = None
        self._pending = 0
        self._steps_logged = 0
        self._flushes = 0
        self._last_flush = time.monotonic()
        self._series: set[str] = set()  # entities whose SeriesLines style is logged
        self._scales: dict[str, tuple[float, float, int]] = {}  # each field image's classes

    @property
    def enabled(self) -> bool:
        return self._rec is not None

    def _log(self, path: str, *archetypes: Any, static: bool = False) -> None:
        self._rec.log(path, *archetypes, static=static, strict=self._strict)

    def _log_field(self, path: str, image: np.ndarray, value_range: tuple[float, float],
                   name: str, colormap: str, levels: int, *, static: bool = False,
                   fixed_range: bool = False) -> None:
        """`image` (values, image order) as a field image at `path` (see the module
        docstring); its classes are logged again only when the range changes."""
        import rerun as rr

        self._log_classes(path, value_range, name, colormap, levels, static or fixed_range)
        self._log(path, rr.SegmentationImage(level_ids(image, value_range, levels),
                                             opacity=1.0), static=static)

    def _log_classes(self, path: str, value_range: tuple[float, float], name: str,
                     colormap: str, levels: int, static: bool) -> None:
        """A field image's colour classes and scale, unless `path` has them already.
        Building them takes tens of ms: a planner logs those of a fixed range before
        it flies (`AgentLogger._log_config`), not at a step on its decision path."""
        import rerun as rr

        scale = (float(value_range[0]), float(value_range[1]), levels)
        if self._scales.get(path) == scale:
            return
        self._scales[path] = scale
        self._log(path, rr.AnnotationContext(level_classes(name, scale[:2], colormap, levels)),
                  rr.DynamicArchetype("GphtScale", components={
                      "range": np.array(scale[:2], np.float64),
                      "levels": np.array([levels], np.int64)}),
                  static=static)

    def _time(self, step: int, sim_time: float) -> None:
        self._rec.set_time("step", sequence=int(step))
        self._rec.set_time("sim_time", duration=float(sim_time))

    def _step_done(self) -> None:
        """Write the batch when it is BATCH_STEPS steps or BATCH_SECONDS old; the first
        step at once, so that a file replays as soon as it has one."""
        self._pending += 1
        self._steps_logged += 1
        if self._steps_logged == 1 or self._pending >= BATCH_STEPS or \
                time.monotonic() - self._last_flush >= BATCH_SECONDS:
            self.flush()

    def log_event(self, kind: str, text: str, level: str = "INFO",
                  step: int | None = None, sim_time: float | None = None) -> None:
        """A TextLog line `kind: text` (kind: upload, error, link, ...), at the current
        step unless `step` is given. Kinds in STEP_EVENTS come from `log_step`."""
        if self._rec is None or kind in STEP_EVENTS:
            return
        self._event(kind, text, level, step, sim_time)

    def _event(self, kind: str, text: str, level: str = "INFO", step: int | None = None,
               sim_time: float | None = None) -> None:
        import rerun as rr

        if step is not None:
            self._time(step, sim_time or 0.0)
        who = self._events.rsplit("/", 1)[-1]
        who = f"agent {who}" if who.isdigit() else who
        self._log(self._events, rr.TextLog(f"{who:<8} {kind}: {text}", level=level))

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
        # The float64 values too, once: replay scores against them.
        self._log_field("/world/truth", to_image(truth, grid_shape), (lo, hi), "field",
                        FIELD_COLORMAP, FIELD_LEVELS, static=True)
        # The float64 values too, once: replay scores against them.
        self._log("/world/truth", rr.DynamicArchetype("GphtTruth", components={
            "values": np.asarray(truth, np.float64).ravel()}), static=True)

    def _log_frame(self, grid_shape: tuple[int, int]) -> None:
        """The domain's outline, static: the team view's extent."""
        import rerun as rr

        ny, nx = grid_shape
        box = np.array([[0, 0], [nx, 0], [nx, ny], [0, ny], [0, 0]], dtype=np.float32)
        self._log("/world/frame", rr.LineStrips2D([box], colors=[(90, 90, 90)], radii=0.3),
                  static=True)

    def flush(self) -> None:
        """Write everything logged so far to the file (and viewer): after a flush, a
        killed process leaves a file that replays up to this point."""
        self._pending = 0
        self._last_flush = time.monotonic()
        if self._rec is None:
            return
        self._flushes += 1
        try:
            self._rec.flush(timeout_sec=self.FLUSH_TIMEOUT_S)
        except Exception as exc:  # rerun raises plain exceptions for sink failures
            if not self._flush_failed:
                self._flush_failed = True
                import warnings

                warnings.warn(f"rerun: flush failed ({exc}); recording goes on", stacklevel=2)

    def close(self) -> None:
        """Flush and write the file's footer; merge its chunks if it was flushed more
        often than its batches (see `compact`). Safe to call twice."""
        if self._rec is not None:
            self.flush()
            if self._owns:
                self._rec.disconnect()
                if self._file is not None and \
                        self._flushes > 2 + 2 * self._steps_logged // BATCH_STEPS:
                    compact(self._file)
            self._rec = None

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class WorldLogger(_Logger):
    """The driver's own file (`world.rrd`): the truth, the run's description, the team's
    figures, its events."""

    @classmethod
    def open(cls, path: Path, run_id: str, *, agents: list[int], kind: str = "flight",
             connect: str | None = None, enabled: bool = True, strict: bool = False,
             rec: Any = None) -> WorldLogger:
        """`path` is a run folder (the file is `world.rrd` in it) or a .rrd path; `kind`
        picks the blueprint (`planner.recording.rerun_layout.RUN_KINDS`); `rec`: a stream to share
        instead (the caller closes it)."""
        if not enabled:
            return cls(None, "/events/world", strict)
        if rec is not None:
            return cls(rec, "/events/world", strict, owns=False)
        path = Path(path)
        if path.suffix != ".rrd":
            path = path / WORLD_FILE
        return cls(_open_stream(path, run_id, agents, kind, connect, strict), "/events/world",
                   strict, file=path)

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
        self._log_frame(self._grid_shape)

    def log_team(self, name: str, value: float, step: int, sim_time: float) -> None:
        """A team figure (e.g. rmse over all agents) at `step`, under /metrics/NAME/team."""
        if self._rec is None:
            return
        import rerun as rr

        self._time(step, sim_time)
        path = f"/metrics/{name}/team"
        if path not in self._series:
            self._series.add(path)
            self._log(path, rr.SeriesLines(names=["team"], colors=[TEAM_COLOR], widths=[2.5]),
                      static=True)
        self._log(path, rr.Scalars([float(value)]))

    def step_done(self) -> None:
        """One step of the team is logged: write the batch if it is due."""
        if self._rec is not None:
            self._step_done()


class AgentLogger(_Logger):
    """One agent's recording: config and initial plan (static), then `log_step` after each
    `planner.core.agent.step`. One per planner process, or one per agent in the simulator."""

    def __init__(self, rec: Any, config: AgentConfig | None, strict: bool,
                 value_range: tuple[float, float] | None, owns: bool = True,
                 file: Path | None = None) -> None:
        super().__init__(rec, f"/events/{config.agent}" if config else "/events/0", strict,
                         owns, file)
        self.config = config
        self._value_range = value_range
        self._drift: tuple[float, float] | None = None  # see `_drifting_range`
        self._n_known = 0
        self._prior_version = 0  # the prior last logged: state.prior_version ...
        self._prior_obj: Any = None  # ... or, for agents without it, the GP's prior object
        self._step: int | None = None
        self._last: dict[str, Any] = {}  # what `_changed` compares with
        if config is not None:
            self._grid_shape = config.grid_shape
        if rec is not None:
            self._root = f"/agents/{config.agent}"
            self._log_config()

    @classmethod
    def open(cls, path: Path, run_id: str, config: AgentConfig, *, connect: str | None = None,
             enabled: bool = True, strict: bool = False, agents: list[int] | None = None,
             value_range: tuple[float, float] | None = None, kind: str = "flight",
             rec: Any = None) -> AgentLogger:
        """Start recording agent `config.agent` of run `run_id`.

        `path`: a run folder, or a .rrd path. In a folder the file is `agent-I.rrd`, or,
            if that exists (a restarted planner), the next free `agent-I.rK.rrd`.
        `connect`: a viewer URL (`rerun+http://HOST:PORT/proxy`) to send to as well.
        `enabled=False`: a logger whose calls do nothing (and rerun is never imported).
        `strict`: malformed log calls raise instead of warning (tests); this turns on
            rerun's strict mode for the whole process.
        `agents`: every agent of the run, for the stored blueprint (default: this one).
        `value_range`: the colour range of the estimate (e.g. the field's bounds).
        `kind`: the run kind, for the blueprint (`flight` for `gpht plan`).
        `rec`: a stream to share with other loggers instead of a file (the caller
            closes it).
        """
        if not enabled:
            return cls(None, None, strict, value_range)
        if rec is not None:
            return cls(rec, config, strict, value_range, owns=False)
        path = Path(path)
        if path.suffix != ".rrd":
            path = free_agent_file(path, config.agent)
        rec = _open_stream(path, run_id, agents or [config.agent], kind, connect, strict)
        return cls(rec, config, strict, value_range, file=path)

    def _drifting_range(self, values: np.ndarray) -> tuple[float, float]:
        """The colour range of an estimate whose bounds were not given: its range widened
        by a quarter each side, kept while the values stay inside and fill half of it.
        A new range means new colour classes (about 0.2 s to build and log): a planner
        logs them a few times a run, not at every step, where they would delay its
        next decision."""
        lo, hi = float(np.min(values)), float(np.max(values))
        cur = self._drift
        if cur is not None and cur[0] <= lo and hi <= cur[1] and \
                hi - lo >= 0.5 * (cur[1] - cur[0]) / 1.5:
            return cur
        pad = 0.25 * max(hi - lo, 1e-9)
        self._drift = (lo - pad, hi + pad)
        return self._drift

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
            # a survey area's scored nodes (RMSE counts only these); absent: all
            **({} if c.scored is None else {"scored": np.asarray(c.scored, np.uint8)}),
        }), static=True)
        self._log_frame(c.grid_shape)
        # The sigma image's pixel (R, C) is test-grid pixel (S R, S C): scale it up so
        # that its pixel centres land on those pixels' centres.
        half = 0.5 * (SIGMA_STRIDE - 1)
        self._log(f"{self._root}/sigma", rr.Transform3D(
            translation=[-half, -half, 0.0], scale=float(SIGMA_STRIDE)), static=True)
        self._log_classes(f"{self._root}/sigma", (0.0, c.alpha), "sigma", SIGMA_COLORMAP,
                          SIGMA_LEVELS, static=True)
        if self._value_range is not None:
            self._log_classes(f"{self._root}/estimate", self._value_range, "field",
                              FIELD_COLORMAP, FIELD_LEVELS, static=True)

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
        """Everything about step `result.step`, read from `state` just after it;
        `metrics`: the driver's figures (quantities of `PLOTS` are plotted)."""
        if self._rec is None:
            return
        self._time(result.step, sim_time)
        self._log_row(state, result)
        self._log_maps(state)
        self._log_vehicle(state)
        for name, value in {"peers_met": state.peers_met, **(metrics or {})}.items():
            self._scalar(name, value)
        self._log_step_events(state, result)
        self._step_done()

    def _log_row(self, state: AgentState, result: StepResult) -> None:
        """The /agents/I/gp row: what replay re-runs and checks."""
        import rerun as rr

        # The first step this logger sees is not step 0 for a resumed planner: that row
        # then restates the GP (every measurement, the current prior).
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
            "digest": estimate_digest(gp.mean),
            # The GP's hyperparameters after the step: learned ones change at a refit,
            # which replay then makes as well.
            "hyper": np.array([gp.alpha, gp.beta, gp.noise], np.float64),
        }
        prior = self._prior_change(state)
        if rebase:
            row["rebase"] = np.array([1], np.int64)
            prior = self._current_prior(state)
        if prior is not None:
            row["prior_mean"] = prior
        self._log(f"{self._root}/gp", rr.DynamicArchetype(STEP_ARCHETYPE, components=row))

    def _log_maps(self, state: AgentState) -> None:
        """Estimate, sigma, the hot-region outline and the circles."""
        import rerun as rr

        c, root, gp = self.config, self._root, state.gp
        lo, hi = self._value_range or self._drifting_range(gp.mean)
        self._log_field(f"{root}/estimate", to_image(gp.mean, c.grid_shape), (lo, hi),
                        "field", FIELD_COLORMAP, FIELD_LEVELS,
                        fixed_range=self._value_range is not None)
        # Sigma is smooth on the kernel's length scale: every other node, drawn twice
        # the size (see _log_config).
        sigma = to_image(np.sqrt(np.maximum(gp.var, 0.0)), c.grid_shape)
        self._log_field(f"{root}/sigma",
                        np.ascontiguousarray(sigma[::SIGMA_STRIDE, ::SIGMA_STRIDE]),
                        (0.0, c.alpha), "sigma", SIGMA_COLORMAP, SIGMA_LEVELS,
                        fixed_range=True)
        # The map and circles change only when the estimate crosses the threshold
        # somewhere new: logged then, and shown as they were in between.
        hot = None if state.binary_map is None else np.asarray(state.binary_map, np.uint8)
        if self._changed("hot", hot):
            self._log(f"{root}/hot", rr.LineStrips2D(hot_outline(hot, c.grid_shape),
                                                     colors=[HOT_COLOR], radii=0.6))
        circles = np.asarray(state.circles, np.float64).reshape(-1, 3)
        if self._changed("circles", circles):
            self._log(f"{root}/circles", rr.LineStrips2D(
                circle_strips(circles, c.grid_shape, c.extent), colors=[CIRCLE_COLOR],
                radii=0.3))

    def _changed(self, name: str, value: np.ndarray | None) -> bool:
        """Whether `value` differs from the one last logged under `name` (and keep it)."""
        last = self._last.get(name, False)
        if last is not False and (value is None and last is None or value is not None and
                                  last is not None and np.array_equal(value, last)):
            return False
        self._last[name] = None if value is None else value.copy()
        return True

    def _log_vehicle(self, state: AgentState) -> None:
        """Position, short trail, remaining plan and the own measurements so far."""
        import rerun as rr

        c, root = self.config, self._root
        col = color(c.agent)
        self._log(f"{root}/position", rr.Points2D(
            self._px(state.position), radii=1.6, colors=[col], labels=[f"{c.agent}"],
            show_labels=False))
        trail = np.asarray(state.executed, dtype=float).reshape(-1, 2)[-(TRAIL_STEPS + 1):]
        self._log(f"{root}/trail", rr.LineStrips2D([self._px(trail)], colors=[col], radii=0.4))
        self._log(f"{root}/plan", rr.Points2D(self._px(state.plan), radii=0.5,
                                              colors=[(*col, 160)]))
        own = [m for m in state.known.values() if m.origin == c.agent]
        xy = np.array([[m.x, m.y] for m in own], dtype=float).reshape(-1, 2)
        values = np.array([m.value for m in own], dtype=float)
        lo, hi = self._value_range or self._drifting_range(state.gp.mean)
        self._log(f"{root}/measurements", rr.Points2D(
            self._px(xy), radii=1.3, colors=value_colors(values, (lo, hi))))

    def _log_step_events(self, state: AgentState, result: StepResult) -> None:
        n = len(np.asarray(state.circles).reshape(-1, 3))
        if result.moved:
            self._event("relocation", f"moved {result.moved} planned point(s) out of {n} "
                                      "circle(s)")
        if result.failed:
            self._event("relocation", f"{result.failed} point(s) could not be moved",
                        level="WARN")
        if result.peers:
            self._event("peers", "met agent(s) " + ", ".join(map(str, result.peers)))
        if getattr(result, "reordered", False):
            self._event("reorder", f"visiting order of {len(state.plan)} points shortened")
        if getattr(result, "route", 0):
            self._event("route", f"leg to the next point routed round the unsafe set or no-fly "
                                 f"zones by {result.route} via-point(s)")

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
        """Scalars under /metrics/NAME/I, at `step` or the last logged step."""
        if self._rec is None:
            return
        if step is not None:
            self._time(step, sim_time or 0.0)
        for name, value in metrics.items():
            self._scalar(name, value)

    def log_summary(self, extra: dict[str, float]) -> None:
        """End-of-run figures of this agent, as of its last step, in the driver's order,
        so that replay's table has the driver's columns in the driver's order."""
        if self._rec is None or not extra:
            return
        import rerun as rr

        self._log(f"{self._root}/summary", rr.DynamicArchetype("GphtSummary", components={
            "names": list(extra), "values": np.array(list(extra.values()), np.float64),
            "step": np.array([-1 if self._step is None else self._step], np.int64)}),
            static=True)

    def _scalar(self, name: str, value: float) -> None:
        """A point of a plotted quantity; others and NaN (no upload yet) are not drawn."""
        import rerun as rr

        if name not in PLOTS or not np.isfinite(value):
            return
        path = f"/metrics/{name}/{self.config.agent}"
        if path not in self._series:
            self._series.add(path)
            self._log(path, rr.SeriesLines(names=[f"agent {self.config.agent}"],
                                           colors=[color(self.config.agent)]), static=True)
        self._log(path, rr.Scalars([float(value)]))


@dataclass(frozen=True)
class RerunTarget:
    """Where a driver records: a run folder (one file per process) or a .rrd file (the
    simulator only: one process, one file), the run id, and an optional live viewer."""

    folder: Path
    run_id: str
    connect: str | None = None
    strict: bool = False

    @property
    def single_file(self) -> bool:
        return Path(self.folder).suffix == ".rrd"


def step_times(files: list[Path]) -> dict[int, dict[int, float]]:
    """agent -> step -> sim_time, read from the agents' /gp rows in `files`."""
    from planner.recording.replay import read_chunks

    out: dict[int, dict[int, float]] = {}
    for f in files:
        for chunk in read_chunks(f):
            parts = chunk.entity_path.strip("/").split("/")
            if len(parts) != 3 or parts[0] != "agents" or parts[2] != "gp" \
                    or not parts[1].isdigit():
                continue
            b = chunk.to_record_batch()
            if "sim_time" not in b.schema.names:
                continue
            times = out.setdefault(int(parts[1]), {})
            for k, t in zip(b.column("step").to_pylist(), b.column("sim_time").to_pylist(),
                            strict=True):
                if k is not None and t is not None:
                    times[k] = t.total_seconds() if hasattr(t, "total_seconds") else t / 1e9
    return out


def log_scores(path: Path, run_id: str, rec, folder: Path | None = None,
               kind: str = "flight") -> Path:
    """The truth-based figures of a flown run (`gpht run` computes them after the fact,
    since planners never see the truth) as /metrics/Q/I per agent and step, and the
    team's rmse, in one file of the run's recording. Each series is one `send_columns`
    call, on both timelines: the sim_time of a step is read from the agents' files in
    `folder` (0 where unknown); the team's step k is at the latest agent's time."""
    import rerun as rr

    times = step_times(recording_files(folder)) if folder is not None else {}
    stream = _open_stream(Path(path), run_id, sorted(a.agent for a in rec.agents), kind,
                          None, False)

    def series(entity: str, name: str, col, values: np.ndarray, t: np.ndarray) -> None:
        stream.log(entity, rr.SeriesLines(names=[name], colors=[col]), static=True)
        rr.send_columns(entity, indexes=[
            rr.TimeColumn("step", sequence=np.arange(len(values))),
            rr.TimeColumn("sim_time", duration=t)],
            columns=rr.Scalars.columns(scalars=np.asarray(values, np.float64)),
            recording=stream)

    team_t: dict[int, float] = {}
    for a in rec.agents:
        t = np.array([times.get(a.agent, {}).get(k, 0.0) for k in range(len(a.rmse))])
        for k, tk in enumerate(t):
            team_t[k] = max(team_t.get(k, 0.0), float(tk))
        series(f"/metrics/rmse/{a.agent}", f"agent {a.agent}", color(a.agent), a.rmse, t)
        inside = np.cumsum(np.asarray(a.values, float) > rec.threshold)
        series(f"/metrics/inside_count/{a.agent}", f"agent {a.agent}", color(a.agent),
               inside[:len(t)], t[:len(inside)])
    steps = min(len(a.rmse) for a in rec.agents)
    team = np.mean([a.rmse[:steps] for a in rec.agents], axis=0)
    series("/metrics/rmse/team", "team", TEAM_COLOR, team,
           np.array([team_t[k] for k in range(steps)]))
    stream.flush()
    stream.disconnect()
    return Path(path)


class FleetRecorder:
    """Records an in-process fleet (the offline simulator) the way a run's processes do:
    `world.rrd` from the driver that knows the truth and one file per agent, or, for a
    .rrd target, all of it in that one file."""

    def __init__(self, target: RerunTarget, *, name: str, method: str, seed: int,
                 states: list[AgentState], truth: np.ndarray,
                 metres_per_unit: float = 1.0, speed_m_s: float = 1.0,
                 field=None) -> None:
        from planner.core import exposure

        ids = [a.config.agent for a in states]
        cfg = states[0].config
        lo, hi = float(np.min(truth)), float(np.max(truth))
        self.target = target
        self.folder = Path(target.folder)
        self._shared = None
        if target.single_file:
            self.folder.unlink(missing_ok=True)
            self._shared = _open_stream(self.folder, target.run_id, ids, "sim", target.connect,
                                        target.strict)
        else:
            # A new simulated run replaces the folder's recordings (else its agents' files
            # would be taken for resumed segments of the old run).
            for old in [self.folder / RUN_FILE, *recording_files(self.folder)]:
                old.unlink(missing_ok=True)
        self.world = WorldLogger.open(self.folder, target.run_id, agents=ids, kind="sim",
                                      connect=target.connect, strict=target.strict,
                                      rec=self._shared)
        self.world.log_config(name=name, method=method, seed=seed, threshold=cfg.threshold,
                              grid_shape=cfg.grid_shape, extent=cfg.extent, agents=len(ids))
        self.world.log_truth(truth, cfg.grid_shape, (lo, hi))
        self.agents = []
        for a in states:
            log = AgentLogger.open(self.folder, target.run_id, a.config, connect=target.connect,
                                   strict=target.strict, agents=ids, value_range=(lo, hi),
                                   kind="sim", rec=self._shared)
            log.log_start(a)
            self.agents.append(log)
        self._threshold = cfg.threshold
        self._field = field
        self._exposure = exposure
        self._mpu, self._speed = metres_per_unit, speed_m_s
        self._step = exposure.leg_step(cfg.extent)
        self._seconds_per_unit = metres_per_unit / speed_m_s
        self._clock = np.zeros(len(states))
        self._last = [np.asarray(a.position, float) for a in states]
        self._inside = np.zeros(len(states))
        self._intensity = np.zeros(len(states))
        self._path_exposure = np.zeros(len(states))
        self._rmse = np.zeros(len(states))

    def log_step(self, i: int, state: AgentState, result: StepResult, *, true_value: float,
                 rmse: float, l2_error: float, leg: np.ndarray | None = None) -> None:
        """Agent i's step, with the metrics only the simulator can compute; `leg`: the
        points flown since the last step (from the last measurement, via-points
        included), for the path exposure."""
        m = result.measurement
        here = np.array([m.x, m.y])
        self._clock[i] += float(np.hypot(*(here - self._last[i]))) * self._seconds_per_unit
        self._last[i] = here
        if true_value > self._threshold:
            self._inside[i] += 1
            self._intensity[i] += true_value
        metrics = {"rmse": rmse, "l2_error": l2_error, "inside_count": self._inside[i],
                   "inside_intensity": self._intensity[i]}
        if self._field is not None and leg is not None:
            self._path_exposure[i] += self._exposure.polyline(
                self._field, leg, self._threshold, self._mpu, self._speed,
                self._step).path_exposure
            metrics["path_exposure"] = self._path_exposure[i]
        self.agents[i].log_step(state, result, sim_time=self._clock[i], metrics=metrics)
        self._rmse[i] = rmse
        if i == len(self.agents) - 1:  # the team's step is complete
            self.world.log_team("rmse", float(np.mean(self._rmse)), result.step,
                                float(np.max(self._clock)))
            self.world.step_done()

    def files(self) -> list[Path]:
        if self.target.single_file:
            return [self.folder]
        return [self.folder / WORLD_FILE, *(agent_file(self.folder, log.config.agent)
                                            for log in self.agents)]

    def close(self, extras: list[dict[str, float]] | None = None) -> list[Path]:
        """Close every file; `extras` (per agent, the record's driver figures such as
        exposure) are recorded as the agents' summaries so that replay prints the same
        table."""
        for log, extra in zip(self.agents, extras or [{}] * len(self.agents), strict=True):
            log.log_summary(extra)
        for log in [self.world, *self.agents]:
            log.close()
        if self._shared is not None:
            self._shared.flush()
            self._shared.disconnect()
            self._shared = None
        return self.files()
