"""Metrics of a run, computed by whoever knows the truth (simulator, stub), never by a
planner: the error of an estimate against the true field on the test grid, and the
measurements an agent took inside the true high-intensity region; and `FIGURES`, the
one registry of every figure a run reports."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _scored(truth: np.ndarray, estimate: np.ndarray,
            scored: np.ndarray | None) -> np.ndarray:
    d = np.asarray(truth) - np.asarray(estimate)
    return d if scored is None else d[np.asarray(scored, dtype=bool).ravel()]


def rmse(truth: np.ndarray, estimate: np.ndarray, scored: np.ndarray | None = None) -> float:
    """Root-mean-square error over the test grid (over its `scored` nodes only, if given:
    a survey area's nodes outside no-fly zones, `AgentConfig.scored`)."""
    return float(np.sqrt(np.mean(_scored(truth, estimate, scored) ** 2)))


def rmse_hot(truth: np.ndarray, estimate: np.ndarray, threshold: float,
             scored: np.ndarray | None = None) -> float:
    """RMSE over the test-grid nodes where the truth exceeds the threshold (and are
    `scored`), NaN if there are none: where a method that keeps out of the hot regions
    measures least, and so where its estimate can be worst."""
    hot = np.asarray(truth).ravel() > threshold
    if scored is not None:
        hot &= np.asarray(scored, dtype=bool).ravel()
    return rmse(truth, estimate, hot) if hot.any() else float("nan")


def l2_error(truth: np.ndarray, estimate: np.ndarray,
             scored: np.ndarray | None = None) -> float:
    """The paper's error ||g(X_test) - M||_2 (Algorithm 1, Fig. 5), over `scored` nodes."""
    return float(np.linalg.norm(_scored(truth, estimate, scored)))


def inside(values: np.ndarray, threshold: float) -> tuple[int, float]:
    """(count, intensity) of measurements whose true value exceeds the threshold:
    how many were taken inside the high-intensity region, and the sum of g over them."""
    v = np.asarray(values, dtype=float)
    hot = v > threshold
    return int(hot.sum()), float(v[hot].sum())


@dataclass(frozen=True)
class Figure:
    """One figure a run is scored by: its key (in tables, summary.json and Rerun), its
    unit, how a team's figure comes from its agents' (`summed`, else averaged), where it
    is printed (`tables`) and what it means."""

    key: str
    unit: str
    summed: bool
    tables: frozenset[str]
    what: str


def _figure(key: str, unit: str, summed: bool, tables: str, what: str) -> Figure:
    return Figure(key, unit, summed, frozenset(tables.split()), what)


# Every figure once, in the order tables show them. Tables: `headline` (first in every
# summary), `agents` (gpht sim's and run's per-agent table), `compare` (gpht compare),
# `flight` (gpht run's flight table), `replay` (recomputed by gpht replay from the
# recording rather than copied from the run's summary).
FIGURES: dict[str, Figure] = {f.key: f for f in (
    _figure("rmse", "field", False, "headline agents compare replay",
            "root-mean-square error of the estimate M against the truth on the test grid"),
    _figure("rmse_hot", "field", False, "compare",
            "the same RMSE over the test grid's nodes where the truth exceeds the threshold"),
    _figure("l2_error", "field", False, "headline agents compare replay",
            "the paper's error ||g(X_test) - M||_2 (Fig. 5)"),
    _figure("inside_count", "measurements", True, "headline agents compare replay",
            "measurements taken where the true field exceeds the threshold"),
    _figure("inside_intensity", "field", True, "headline agents compare replay",
            "the sum of the true field over those measurements"),
    _figure("relocations", "points", True, "agents compare replay",
            "planned points moved out of the hot regions"),
    _figure("peers_met", "meetings", False, "agents replay",
            "peers within R_c whose messages were applied"),
    _figure("path_exposure", "field s", True, "agents compare",
            "the dose along the flown path: the field above the threshold, integrated in time"),
    _figure("time_above_s", "s", True, "compare",
            "time flown where the field exceeds the threshold"),
    _figure("distance", "m", True, "agents compare", "length of the flown path"),
    _figure("measurements", "measurements", True, "replay", "measurements taken"),
    _figure("relocation_failures", "points", False, "replay",
            "points that could not be moved out of a circle"),
    _figure("order_changes", "steps", True, "", "steps that changed the visiting order"),
    _figure("detours", "legs", True, "", "legs routed round the unsafe set"),
    _figure("uploads", "missions", True, "flight", "missions accepted by the vehicle"),
    _figure("mission_time_s", "s", False, "flight",
            "vehicle time from take-off to the last measurement (the team's: the longest)"),
    _figure("latency_p50_ms", "ms", False, "flight",
            "reached event to new mission accepted, median"),
    _figure("latency_p99_ms", "ms", False, "flight", "the same, 99th percentile"),
)}
SUMMED = frozenset(k for k, f in FIGURES.items() if f.summed)


def keys(table: str) -> tuple[str, ...]:
    """The figures a table shows, in order."""
    return tuple(k for k, f in FIGURES.items() if table in f.tables)
