"""Offline replay of recorded runs: read .rrd files, re-run each agent's GP, check it.

`read_chunks(path)` reads one file with `rerun.chunk.RrdReader` (no viewer), also a file
cut short by a killed writer: such a file is first copied up to its last whole message.
`load(paths)` collects what `planner.rerun_log` wrote; `replay(run, step)` re-conditions
each agent's GP on its logged measurement sequence (and logged priors), checks the
recomputed estimate against the logged one at every step, and rebuilds the `RunRecord`
from which `gpht run` and `gpht sim` print their table and draw their figures.

A step counts as whole when both its `/agents/I/gp` row and its estimate are in the
file, and every earlier step is too; an agent replays up to its last whole step. A
restarted planner writes a new segment (`agent-I.rK.rrd`) whose first row restates the
GP (`rebase`); replay restarts the agent's GP there, and a later segment's rows win.
"""

from __future__ import annotations

import struct
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from planner import metrics
from planner.gp import IncrementalGP
from planner.record import AgentRecord, RunRecord
from planner.rerun_log import RUN_FILE, STEP_ARCHETYPE, from_image, recording_files
from planner.sharing import grid_interpolator

TOLERANCE = 1e-9
# Metrics the table gets from elsewhere (the record's own fields or the gp row).
_FIXED_METRICS = {"rmse", "l2_error", "inside_count", "inside_intensity", "relocations",
                  "measurements", "peers_met", "relocation_failures"}

# RRD framing, as written by rerun-sdk 0.41: a 12-byte file header ("RRF2", version,
# options), then messages of (kind u64, length u64, payload); kinds 1-3 are data
# (store info, Arrow chunk, blueprint activation), kind 0 ends the stream and is followed
# by the footer. A killed writer leaves a partial last message, which RrdReader rejects.
_HEADER = 12
_DATA_KINDS = {1, 2, 3}


class ReplayError(Exception):
    """A file or run that cannot be replayed at all."""


def whole_prefix(data: bytes) -> int:
    """Length of the longest prefix of `data` made of the header and whole messages."""
    if len(data) < _HEADER or data[:4] != b"RRF2":
        raise ReplayError("not an .rrd file")
    pos = _HEADER
    while pos + 16 <= len(data):
        kind, length = struct.unpack_from("<QQ", data, pos)
        if kind not in _DATA_KINDS or pos + 16 + length > len(data):
            break
        pos += 16 + length
    return pos


def read_chunks(path: Path) -> list:
    """All chunks of the first recording in `path`; a truncated file is read up to its
    last whole message."""
    from rerun.chunk import RrdReader

    path = Path(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "no footer" is expected for a killed run
        try:
            return RrdReader(path).stream().to_chunks()
        except (RuntimeError, ValueError, OSError):
            pass
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise ReplayError(f"{path}: cannot read: {exc.strerror}") from None
        try:
            n = whole_prefix(data)
        except ReplayError as exc:
            raise ReplayError(f"{path}: {exc}") from None
        with tempfile.TemporaryDirectory() as tmp:
            cut = Path(tmp) / "whole.rrd"
            cut.write_bytes(data[:n])
            try:
                return RrdReader(cut).stream().to_chunks()
            except (RuntimeError, ValueError) as exc:
                raise ReplayError(f"{path}: unreadable even up to its last whole "
                                  f"message: {exc}") from None


def run_files(paths: list[Path]) -> list[Path]:
    """The files to read for PATH arguments: a folder gives its run.rrd if there is one,
    else every .rrd in it (the per-process files of a run that was not merged)."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            merged = p / RUN_FILE
            files = [merged] if merged.exists() else recording_files(p)
            if not files:
                raise ReplayError(f"{p}: no .rrd files in this folder")
            out.extend(files)
        elif p.exists():
            out.append(p)
        else:
            raise ReplayError(f"{p}: no such file or folder")
    return out


# --- reading rows out of chunks ------------------------------------------------------

def _array(cell: Any) -> np.ndarray | None:
    """A list cell (pyarrow ListScalar) as a numpy array; None for a null cell."""
    if cell is None or not cell.is_valid:
        return None
    # A copy: computing on the Arrow buffer in place (a prior grid) gave results that
    # differed from the planner's in the last bit, likely numpy's alignment-dependent
    # SIMD paths; on a fresh array replay is bit-exact.
    return np.array(cell.values.to_numpy(zero_copy_only=False))


def _blob_image(buffer_cell: Any, format_cell: Any) -> np.ndarray:
    fmt = format_cell.values[0].as_py()
    w, h = fmt["width"], fmt["height"]
    raw = np.asarray(buffer_cell.values[0].values.to_numpy(zero_copy_only=False), np.uint8)
    per = len(raw) // (w * h)  # the images we log are float64, float32 or uint8
    dtype = {8: np.float64, 4: np.float32, 1: np.uint8}[per]
    return raw.view(dtype).reshape(h, w)


@dataclass
class AgentLog:
    """What the files say about one agent."""

    agent: int
    config: dict[str, Any] = field(default_factory=dict)
    initial_plan: np.ndarray | None = None
    rows: dict[int, dict[str, np.ndarray]] = field(default_factory=dict)
    estimates: dict[int, tuple[Any, Any]] = field(default_factory=dict)  # decoded lazily
    metrics: dict[str, dict[int, float]] = field(default_factory=dict)
    summary: list[str] = field(default_factory=list)  # the driver's order of its figures

    def last_whole_step(self) -> int:
        """The last step k with every step <= k whole; -1 if step 0 is not."""
        k = -1
        while (k + 1) in self.rows and (k + 1) in self.estimates:
            k += 1
        return k

    def estimate(self, k: int) -> np.ndarray:
        return from_image(_blob_image(*self.estimates[k]))


@dataclass
class RunLog:
    """Everything read from a run's files."""

    agents: dict[int, AgentLog]
    truth: np.ndarray | None
    world: dict[str, Any]
    files: list[Path]


def _static_values(batch, prefix: str) -> dict[str, Any]:
    out = {}
    for name in batch.schema.names:
        if name.startswith(prefix + ":"):
            cell = batch.column(name)[0]
            vals = cell.values.to_pylist() if cell.is_valid else []
            out[name.split(":", 1)[1]] = vals[0] if len(vals) == 1 else vals
    return out


def load(paths: list[Path]) -> RunLog:
    """Read run folders and/or .rrd files into a `RunLog`."""
    files = run_files(paths)
    agents: dict[int, AgentLog] = {}
    truth = None
    world: dict[str, Any] = {}

    def agent(i: int) -> AgentLog:
        return agents.setdefault(i, AgentLog(i))

    for f in files:
        for chunk in read_chunks(f):
            ent = chunk.entity_path
            parts = ent.strip("/").split("/")
            if parts[0] == "world":
                if ent == "/world/truth" and chunk.is_static:
                    b = chunk.to_record_batch()
                    truth = from_image(_blob_image(b.column("DepthImage:buffer")[0],
                                                   b.column("DepthImage:format")[0]))
                elif ent == "/world/config":
                    world.update(_static_values(chunk.to_record_batch(), "GphtWorld"))
                continue
            if parts[0] not in ("agents", "metrics") or len(parts) < 3:
                continue
            try:
                a = agent(int(parts[1]))
            except ValueError:
                continue
            leaf = parts[2]
            b = chunk.to_record_batch()
            if parts[0] == "metrics":
                if "Scalars:scalars" in b.schema.names and "step" in b.schema.names:
                    steps = b.column("step").to_pylist()
                    vals = b.column("Scalars:scalars")
                    series = a.metrics.setdefault(leaf, {})
                    for k, cell in zip(steps, vals, strict=True):
                        v = _array(cell)
                        if k is not None and v is not None and len(v):
                            series.setdefault(k, float(v[0]))
                continue
            if leaf == "config":
                a.config.update(_static_values(b, "GphtConfig"))
            elif leaf == "summary" and "GphtSummary:names" in b.schema.names:
                a.summary = b.column("GphtSummary:names")[0].values.to_pylist()
            elif leaf == "initial_plan" and "GphtPlan:points" in b.schema.names:
                a.initial_plan = _array(b.column("GphtPlan:points")[0]).reshape(-1, 2)
            elif leaf == "gp":
                steps = b.column("step").to_pylist()
                cols = {n.split(":", 1)[1]: b.column(n) for n in b.schema.names
                        if n.startswith(STEP_ARCHETYPE + ":")}
                for r, k in enumerate(steps):
                    # A step in two files: a restarted planner's later segment redid it.
                    a.rows[k] = {n: _array(c[r]) for n, c in cols.items()}
            elif leaf == "estimate" and "DepthImage:buffer" in b.schema.names:
                steps = b.column("step").to_pylist()
                buf, fmt = b.column("DepthImage:buffer"), b.column("DepthImage:format")
                for r, k in enumerate(steps):
                    if buf[r].is_valid:
                        a.estimates[k] = (buf[r], fmt[r])
    agents = {i: a for i, a in sorted(agents.items()) if a.config}
    if not agents:
        raise ReplayError("no agent recordings in " + ", ".join(map(str, files)))
    return RunLog(agents, truth, world, files)


# --- replay --------------------------------------------------------------------------

@dataclass(frozen=True)
class Mismatch:
    agent: int
    step: int
    max_diff: float


@dataclass
class Replay:
    """The rebuilt run: its record, the steps checked, and any mismatch."""

    record: RunRecord
    steps: dict[int, int]  # agent -> the last step replayed
    last_whole: dict[int, int]  # agent -> the last whole step in the files
    checked: int
    mismatches: list[Mismatch]
    has_truth: bool


def test_points(grid_shape: tuple[int, int], extent: tuple[float, ...]) -> np.ndarray:
    """The test grid as `planner.scenario.grid_points` builds it (bit for bit)."""
    ny, nx = grid_shape
    gx, gy = np.meshgrid(np.linspace(extent[0], extent[1], nx),
                         np.linspace(extent[2], extent[3], ny))
    return np.column_stack([gx.ravel(), gy.ravel()])


def _replay_agent(a: AgentLog, upto: int, truth: np.ndarray, threshold: float,
                  tol: float) -> tuple[AgentRecord, int, Mismatch | None]:
    c = a.config
    grid_shape = tuple(int(v) for v in c["grid_shape"])
    extent = tuple(float(v) for v in c["extent"])
    # The planner's default capacity, so that the factor grows at the same sizes: the
    # BLAS calls then see the same memory layout and give the same bits.
    gp = IncrementalGP(test_points(grid_shape, extent), c["alpha"], c["beta"], c["noise"])
    rmse, l2 = [], []
    own: dict[int, tuple[float, float, float]] = {}  # seq -> (x, y, value)
    mismatch = None
    checked = 0
    row: dict[str, np.ndarray] = {}
    for k in range(upto + 1):
        row = a.rows[k]
        if row.get("rebase") is not None:  # a resumed planner restated its whole GP
            gp = IncrementalGP(gp.test_points, c["alpha"], c["beta"], c["noise"])
        for o, q, x, y, v in zip(row["origin"], row["seq"], row["x"], row["y"], row["value"],
                                 strict=True):
            gp.add(np.array([x, y]), v)
            if int(o) == a.agent:
                own[int(q)] = (x, y, v)
        if row.get("prior_mean") is not None:
            gp.set_prior_mean(grid_interpolator(row["prior_mean"], grid_shape, extent))
        diff = float(np.max(np.abs(gp.mean - a.estimate(k))))
        checked += 1
        if not diff <= tol:  # NaN counts as a mismatch
            mismatch = Mismatch(a.agent, k, diff)
            break
        rmse.append(metrics.rmse(truth, gp.mean))
        l2.append(metrics.l2_error(truth, gp.mean))
    circles = row.get("circles")
    mine = np.array([own[q] for q in sorted(own)], dtype=float).reshape(-1, 3)
    executed = mine[:, :2]
    extra: dict[str, float] = {
        "peers_met": int(row["peers_met"][0]) if "peers_met" in row else 0,
        "relocation_failures": int(row["relocation_failures"][0])
        if "relocation_failures" in row else 0,
    }
    # Driver figures (exposure from the simulator, uploads and latency from a planner):
    # their latest value at or before the step, in the order the driver gave them.
    names = [*a.summary, *(n for n in a.metrics if n not in a.summary)]
    for name in names:
        series = a.metrics.get(name, {})
        at = [s for s in series if s <= upto]
        if name not in _FIXED_METRICS and at:
            extra[name] = series[max(at)]
    rec = AgentRecord(
        agent=a.agent,
        initial_plan=a.initial_plan if a.initial_plan is not None else executed,
        executed=executed, values=mine[:, 2].copy(), rmse=np.array(rmse),
        l2=np.array(l2), mean=gp.mean.copy(), var=gp.var.copy(),
        circles=(circles if circles is not None else np.zeros(0)).reshape(-1, 3),
        relocations=int(row["relocations"][0]) if "relocations" in row else 0,
        extra=extra,
    )
    return rec, checked, mismatch


def replay(run: RunLog, step: int | None = None, tol: float = TOLERANCE) -> Replay:
    """Re-run every agent up to `step` (default: its last whole step) and check it."""
    first = next(iter(run.agents.values())).config
    grid_shape = tuple(int(v) for v in first["grid_shape"])
    threshold = float(run.world.get("threshold", first["threshold"]))
    n_test = grid_shape[0] * grid_shape[1]
    truth = run.truth if run.truth is not None else np.full(n_test, np.nan)
    records, steps, last_whole, mismatches, checked = [], {}, {}, [], 0
    for i, a in run.agents.items():
        last = a.last_whole_step()
        last_whole[i] = last
        if last < 0:
            continue  # not even step 0 is whole: nothing to replay for this agent
        upto = last if step is None else min(step, last)
        rec, n, mm = _replay_agent(a, upto, truth, threshold, tol)
        records.append(rec)
        steps[i] = upto
        checked += n
        if mm:
            mismatches.append(mm)
    if not records:
        raise ReplayError("no agent has a whole step 0 in the files")
    record = RunRecord(
        method=str(first["method"]), seed=int(first["seed"]), threshold=threshold,
        extent=tuple(float(v) for v in first["extent"]), grid_shape=grid_shape,
        truth=truth, agents=records,
    )
    return Replay(record, steps, last_whole, checked, mismatches, run.truth is not None)
