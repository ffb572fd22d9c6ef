"""Offline replay of recorded runs: read .rrd files, re-run each agent's GP, check it.

`read_chunks(path)` reads one file with rerun's own reader (`rerun.chunk.RrdReader`, no
viewer), also a file cut short by a killed writer: the reader drops an incomplete last
message. `load(paths)` collects what `planner.recording.rerun_log` wrote; `replay(run, step)`
re-conditions each agent's GP on its logged measurement sequence (and logged priors),
checks the recomputed float64 estimate against the digest logged at every step, bit
for bit, and rebuilds the `RunRecord` from which `gpht run` and `gpht sim` print their
table and draw their figures.

A step counts as whole when its `/agents/I/gp` row is in the files, and every earlier
step is too; an agent replays up to its last whole step. A restarted planner writes a
new segment (`agent-I.rK.rrd`) whose first row restates the GP (`rebase`); replay checks
that it restates what it already has and goes on from there. Steps lost with a killed
writer's last batch end the replay there: after such a gap the restated GP could only be
rebuilt equal to rounding (a prior set in the gap), not proven bit for bit.

The reader is rerun-sdk's; TESTED_RERUN is the release range it is tested on (pinned in
pyproject.toml), and `writer_version` reads which release wrote a file.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from planner.core import metrics
from planner.core.gp import IncrementalGP
from planner.core.record import AgentRecord, RunRecord
from planner.core.sharing import grid_interpolator
from planner.recording.rerun_layout import level_values
from planner.recording.rerun_log import (
    RUN_FILE,
    STEP_ARCHETYPE,
    estimate_digest,
    from_image,
    recording_files,
)
from planner.scenario.grid import Grid

TOLERANCE = 1e-9  # files of older versions logged the float64 image, not a digest
TESTED_RERUN = ((0, 46), (0, 47))  # [from, to) (major, minor) releases
# Metrics the table gets from elsewhere (the record's own fields or the gp row).
_FIXED_METRICS = frozenset(metrics.keys("replay"))


class ReplayError(Exception):
    """A file or run that cannot be replayed at all."""


def writer_version(path: Path) -> tuple[int, int, int]:
    """The rerun-sdk release that wrote `path`, from its file header ("RRF2", then the
    version as major, minor, patch, build bytes, then the encoding options)."""
    with open(path, "rb") as f:
        head = f.read(12)
    if len(head) < 12 or head[:4] != b"RRF2":
        raise ReplayError(f"{path}: not an .rrd file")
    return head[4], head[5], head[6]


def read_chunks(path: Path) -> list:
    """All chunks of the first recording in `path`; a truncated file is read up to its
    last whole message."""
    from rerun.chunk import RrdReader

    path = Path(path)
    if not path.is_file():
        raise ReplayError(f"{path}: no such file")
    writer_version(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "no footer" is expected for a killed run
        try:
            return RrdReader(path).stream().to_chunks()
        except (RuntimeError, ValueError, OSError) as exc:
            raise ReplayError(f"{path}: unreadable: {exc}") from None


def run_files(paths: list[Path]) -> list[Path]:
    """The files to read for PATH arguments: a folder gives its per-process files (or,
    for a run of an older version that kept only a merged copy, its run.rrd)."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            files = recording_files(p)
            if not files and (p / RUN_FILE).exists():
                files = [p / RUN_FILE]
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
    per = len(raw) // (w * h)  # the images we log are float64, float32, uint16 or uint8
    dtype = {8: np.float64, 4: np.float32, 2: np.uint16, 1: np.uint8}[per]
    return raw.view(dtype).reshape(h, w)


@dataclass
class AgentLog:
    """What the files say about one agent."""

    agent: int
    config: dict[str, Any] = field(default_factory=dict)
    initial_plan: np.ndarray | None = None
    rows: dict[int, dict[str, np.ndarray]] = field(default_factory=dict)
    estimates: dict[int, tuple[Any, Any]] = field(default_factory=dict)  # decoded lazily
    # The estimate image's colour classes from step k on (-1: static); older files,
    # whose estimate was the float image itself, have none.
    scales: dict[int, tuple[float, float, int]] = field(default_factory=dict)
    metrics: dict[str, dict[int, float]] = field(default_factory=dict)
    summary: dict[str, float] = field(default_factory=dict)  # the driver's, in its order
    summary_step: int = -1  # the step the summary is of

    def last_whole_step(self) -> int:
        """The last step k with every step <= k whole; -1 if step 0 is not."""
        k = -1
        while (k + 1) in self.rows:
            k += 1
        return k

    def estimate(self, k: int) -> np.ndarray | None:
        """The logged image of step k, flattened to test-grid order (None if absent)."""
        if k not in self.estimates:
            return None
        image = from_image(_blob_image(*self.estimates[k])).astype(np.float64)
        since = [j for j in self.scales if j <= k]
        if not since:
            return image
        lo, hi, levels = self.scales[max(since)]
        return level_values(image, (lo, hi), levels)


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


def _read_truth(b) -> np.ndarray | None:
    if "GphtTruth:values" in b.schema.names:
        return _array(b.column("GphtTruth:values")[0])
    if "DepthImage:buffer" in b.schema.names:  # older files: the float64 image
        return from_image(_blob_image(b.column("DepthImage:buffer")[0],
                                      b.column("DepthImage:format")[0])).astype(np.float64)
    return None


def _read_estimate(a: AgentLog, static: bool, b) -> None:
    """The estimate images of a chunk (and their colour classes) into `a`."""
    steps = [-1] * b.num_rows if static else b.column("step").to_pylist()
    if "GphtScale:range" in b.schema.names:
        ranges, levels = b.column("GphtScale:range"), b.column("GphtScale:levels")
        for r, k in enumerate(steps):
            if ranges[r].is_valid:
                lo, hi = map(float, _array(ranges[r]))
                a.scales[k] = (lo, hi, int(_array(levels[r])[0]))
    for kind in ("SegmentationImage", "DepthImage"):  # DepthImage: older files
        if f"{kind}:buffer" in b.schema.names:
            buf, fmt = b.column(f"{kind}:buffer"), b.column(f"{kind}:format")
            for r, k in enumerate(steps):
                if buf[r].is_valid:
                    a.estimates[k] = (buf[r], fmt[r])


def _read_metrics(a: AgentLog, name: str, b) -> None:
    if "Scalars:scalars" not in b.schema.names or "step" not in b.schema.names:
        return
    series = a.metrics.setdefault(name, {})
    for k, cell in zip(b.column("step").to_pylist(), b.column("Scalars:scalars"), strict=True):
        v = _array(cell)
        if k is not None and v is not None and len(v):
            series.setdefault(k, float(v[0]))


def load(paths: list[Path]) -> RunLog:
    """Read run folders and/or .rrd files into a `RunLog`."""
    files = run_files(paths)
    agents: dict[int, AgentLog] = {}
    truth = None
    world: dict[str, Any] = {}

    def agent(text: str) -> AgentLog | None:
        return agents.setdefault(int(text), AgentLog(int(text))) if text.isdigit() else None

    for f in files:
        for chunk in read_chunks(f):
            parts = chunk.entity_path.strip("/").split("/")
            if parts[0] == "world":
                if chunk.entity_path == "/world/truth" and chunk.is_static:
                    # (the image and its colour classes may come in chunks of their own)
                    truth = _read_truth(chunk.to_record_batch()) if truth is None else truth
                elif chunk.entity_path == "/world/config":
                    world.update(_static_values(chunk.to_record_batch(), "GphtWorld"))
                continue
            if parts[0] not in ("agents", "metrics") or len(parts) != 3:
                continue
            b = chunk.to_record_batch()
            if parts[0] == "metrics":  # /metrics/QUANTITY/AGENT (older: /metrics/AGENT/Q)
                quantity, who = parts[1:] if not parts[1].isdigit() else parts[:0:-1]
                a = agent(who)
                if a is not None:
                    _read_metrics(a, quantity, b)
                continue
            a, leaf = agent(parts[1]), parts[2]
            if a is None:
                continue
            if leaf == "config":
                a.config.update(_static_values(b, "GphtConfig"))
            elif leaf == "summary" and "GphtSummary:values" in b.schema.names:
                # (older files held names only, their values being metrics)
                names = b.column("GphtSummary:names")[0].values.to_pylist()
                values = _array(b.column("GphtSummary:values")[0])
                a.summary = dict(zip(names, map(float, values), strict=True))
                a.summary_step = int(_array(b.column("GphtSummary:step")[0])[0])
            elif leaf == "initial_plan" and "GphtPlan:points" in b.schema.names:
                a.initial_plan = _array(b.column("GphtPlan:points")[0]).reshape(-1, 2)
            elif leaf == "gp":
                steps = b.column("step").to_pylist()
                cols = {n.split(":", 1)[1]: b.column(n) for n in b.schema.names
                        if n.startswith(STEP_ARCHETYPE + ":")}
                for r, k in enumerate(steps):
                    # A step in two files: a restarted planner's later segment redid it.
                    a.rows[k] = {n: _array(c[r]) for n, c in cols.items()}
            elif leaf == "estimate":
                _read_estimate(a, chunk.is_static, b)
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


def _rebase(row: dict[str, np.ndarray], added: list[tuple[float, float, float]]) -> int:
    """How many of a rebase row's restated measurements replay already has; raises if
    they are not the ones it conditioned on, in that order."""
    n = len(added)
    restated = np.column_stack([row["x"], row["y"], row["value"]])
    if len(restated) < n or not np.array_equal(restated[:n], np.array(added).reshape(-1, 3)):
        raise ReplayError("a resumed segment restates measurements that differ from the "
                          "earlier segment's")
    return n


def _replay_agent(a: AgentLog, upto: int, truth: np.ndarray, threshold: float,
                  tol: float) -> tuple[AgentRecord, int, Mismatch | None]:
    c = a.config
    grid_shape = tuple(int(v) for v in c["grid_shape"])
    extent = tuple(float(v) for v in c["extent"])
    # The planner's default capacity, so that the factor grows at the same sizes: the
    # BLAS calls then see the same memory layout and give the same bits.
    gp = IncrementalGP(Grid.of(grid_shape, extent).points(), c["alpha"], c["beta"], c["noise"])
    scored = np.asarray(c["scored"], dtype=bool) if "scored" in c else None
    rmse, l2 = [], []
    own: dict[int, tuple[float, float, float]] = {}  # seq -> (x, y, value)
    added: list[tuple[float, float, float]] = []
    prior: np.ndarray | None = None
    mismatch = None
    checked = 0
    row: dict[str, np.ndarray] = {}
    for k in range(upto + 1):
        row = a.rows[k]
        # A resumed planner rebuilt its GP from its store with the same operations, so
        # replay goes on with its own GP after the restated part.
        skip = _rebase(row, added) if row.get("rebase") is not None else 0
        for o, q, x, y, v in list(zip(row["origin"], row["seq"], row["x"], row["y"],
                                      row["value"], strict=True))[skip:]:
            gp.add(np.array([x, y]), v)
            added.append((x, y, v))
            if int(o) == a.agent:
                own[int(q)] = (x, y, v)
        new_prior = row.get("prior_mean")
        if new_prior is not None and not (prior is not None and skip and
                                          np.array_equal(new_prior, prior)):
            prior = new_prior
            gp.set_prior_mean(grid_interpolator(prior, grid_shape, extent))
        hyper = row.get("hyper")
        if hyper is not None and tuple(map(float, hyper)) != (gp.alpha, gp.beta, gp.noise):
            gp.refit(*map(float, hyper))  # a learned refit, after the step's priors
        checked += 1
        digest = row.get("digest")
        logged = a.estimate(k)
        if digest is not None:
            if not np.array_equal(estimate_digest(gp.mean), digest.astype(np.uint8)):
                # How far off, against the (rounded) image, if it is there.
                diff = float(np.max(np.abs(gp.mean - logged))) if logged is not None \
                    else float("nan")
                mismatch = Mismatch(a.agent, k, diff)
                break
        else:  # an older file: the float64 image itself
            diff = float(np.max(np.abs(gp.mean - logged))) if logged is not None \
                else float("nan")
            if not diff <= tol:  # NaN counts as a mismatch
                mismatch = Mismatch(a.agent, k, diff)
                break
        rmse.append(metrics.rmse(truth, gp.mean, scored))
        l2.append(metrics.l2_error(truth, gp.mean, scored))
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
    final = upto >= a.summary_step
    for name in [*a.summary, *(n for n in a.metrics if n not in a.summary)]:
        series = a.metrics.get(name, {})
        at = [s for s in series if s <= upto]
        if name in _FIXED_METRICS:
            continue
        if name in a.summary and final:
            extra[name] = a.summary[name]
        elif at:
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
        scored=np.asarray(first["scored"], dtype=bool) if "scored" in first else None,
    )
    return Replay(record, steps, last_whole, checked, mismatches, run.truth is not None)
