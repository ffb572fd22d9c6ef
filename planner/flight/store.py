"""Durable planner state: one SQLite file per planner process (`agent-I.sqlite`).

Everything the planner learns or decides is written here *before* it acts on it, in its
own transaction, so a planner killed at any moment leaves a consistent file it can
resume from:

* `measurements`: every measurement the agent took or was given by a peer, in
  conditioning order (`ord`), with the agent step it arrived in; a rejected reading
  (NaN, infinite, out of bounds) is kept with a NULL value and never conditioned on;
* `priors`: in sharing mode `average`, each change of the GP prior mean (a grid);
* `hypers`: with `learn = "ml2"`, each refit of the GP's hyperparameters (alpha, beta,
  noise variance), after the measurements it was fitted on;
* `sentinels`: with a method that senses on the way (`safe-sense`, `safe-probe`), each
  streamed reading above the sentinel that it took, after the measurements stored so far;
* `plans`: each version of the remaining plan (domain points) and why it changed;
* `uploads`: each mission upload, with its outcome and decision latency;
* `events`: anything else worth reading later (reconnects, errors, peers met);
* `track`: the positions the vehicle reported (vehicle time, lat, lon, height), which
  score a flight whose simulator knows no field (SITL) or a real one;
* `meta`: scenario path, agent, run id, status, and the agent's `snapshot` (what its
  measurements do not give back: counters, the method's bookkeeping).
"""

from __future__ import annotations

import json
import math
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planner.core.learn import Refit
from planner.core.sharing import Measurement

SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS measurements (
    ord INTEGER PRIMARY KEY, origin INTEGER NOT NULL, seq INTEGER NOT NULL,
    x REAL NOT NULL, y REAL NOT NULL, value REAL, step INTEGER NOT NULL,
    lat REAL, lon REAL, sim_time_s REAL, wall REAL NOT NULL, UNIQUE (origin, seq));
CREATE TABLE IF NOT EXISTS priors (
    ord INTEGER PRIMARY KEY, after_measurements INTEGER NOT NULL, step INTEGER NOT NULL,
    grid BLOB NOT NULL, wall REAL NOT NULL);
CREATE TABLE IF NOT EXISTS hypers (
    ord INTEGER PRIMARY KEY, after_measurements INTEGER NOT NULL, step INTEGER NOT NULL,
    n INTEGER NOT NULL, alpha REAL NOT NULL, beta REAL NOT NULL, noise REAL NOT NULL,
    wall REAL NOT NULL);
CREATE TABLE IF NOT EXISTS sentinels (
    ord INTEGER PRIMARY KEY, after_measurements INTEGER NOT NULL, step INTEGER NOT NULL,
    x REAL NOT NULL, y REAL NOT NULL, value REAL NOT NULL, time_boot_ms INTEGER,
    wall REAL NOT NULL);
CREATE TABLE IF NOT EXISTS plans (
    version INTEGER PRIMARY KEY, step INTEGER NOT NULL, reason TEXT NOT NULL,
    points TEXT NOT NULL, wall REAL NOT NULL);
CREATE TABLE IF NOT EXISTS uploads (
    id INTEGER PRIMARY KEY, plan_version INTEGER NOT NULL, step INTEGER NOT NULL,
    items INTEGER NOT NULL, outcome TEXT NOT NULL,
    latency_ms REAL, wall REAL NOT NULL, transfer TEXT);
CREATE TABLE IF NOT EXISTS track (
    id INTEGER PRIMARY KEY, boot INTEGER NOT NULL, time_boot_ms INTEGER NOT NULL,
    lat REAL NOT NULL, lon REAL NOT NULL, rel_alt REAL NOT NULL, wall REAL NOT NULL);
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY, step INTEGER NOT NULL, kind TEXT NOT NULL, text TEXT NOT NULL,
    wall REAL NOT NULL);
"""


@dataclass(frozen=True)
class StoredMeasurement:
    measurement: Measurement
    step: int
    sim_time_s: float | None


class Store:
    """The planner's SQLite file. Each write is committed before the method returns."""

    def __init__(self, path: str | Path, read_only: bool = False) -> None:
        """Open (and create) the store at `path`. `read_only` is for a reader beside the
        planner that writes it (`gpht run`'s progress bar): it creates neither the file
        nor its tables. A second writer would: two connections that both switch a new
        file to write-ahead logging can deadlock, and SQLite then fails one of them at
        once ("database is locked"), whatever its busy timeout."""
        self.path = Path(path)
        if read_only:
            self.db = sqlite3.connect(f"{self.path.resolve().as_uri()}?mode=ro", uri=True)
            return
        self.db = sqlite3.connect(self.path, isolation_level=None)  # autocommit per statement
        self.db.execute("PRAGMA journal_mode=WAL")
        self.db.execute("PRAGMA synchronous=NORMAL")
        self.db.executescript(SCHEMA)

    def close(self) -> None:
        self.db.close()

    # --- writes --------------------------------------------------------------------------
    def set_meta(self, **values: object) -> None:
        with self.db:
            for k, v in values.items():
                self.db.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", (k, json.dumps(v)))

    def set_snapshot(self, snap: dict[str, object]) -> None:
        """The agent's snapshot (`planner.core.agent.snapshot`), for a restart."""
        self.set_meta(snapshot=snap)

    def add_measurement(self, m: Measurement, step: int, lat: float | None = None,
                        lon: float | None = None, sim_time_s: float | None = None) -> bool:
        """Record a measurement; False (and nothing written) if it is already stored."""
        try:
            with self.db:
                self.db.execute(
                    "INSERT INTO measurements (origin, seq, x, y, value, step, lat, lon,"
                    " sim_time_s, wall) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    (m.origin, m.seq, m.x, m.y, m.value if math.isfinite(m.value) else None,
                     step, lat, lon, sim_time_s, time.time()))
        except sqlite3.IntegrityError:
            return False
        return True

    def add_track(self, rows: list[tuple[int, int, float, float, float]]) -> None:
        """Append reported positions: (boot, time_boot_ms, lat, lon, rel_alt) each; `boot`
        counts the vehicle's reboots seen, since its clock restarts with each."""
        if not rows:
            return
        wall = time.time()
        with self.db:
            self.db.executemany(
                "INSERT INTO track (boot, time_boot_ms, lat, lon, rel_alt, wall)"
                " VALUES (?, ?, ?, ?, ?, ?)", [(*r, wall) for r in rows])

    def track(self) -> list[tuple[int, int, float, float, float]]:
        """The reported positions in the order they were stored."""
        return [tuple(r) for r in self.db.execute(
            "SELECT boot, time_boot_ms, lat, lon, rel_alt FROM track ORDER BY id")]

    def add_prior(self, grid: np.ndarray, step: int) -> None:
        n = self.db.execute("SELECT COUNT(*) FROM measurements").fetchone()[0]
        with self.db:
            self.db.execute("INSERT INTO priors (after_measurements, step, grid, wall) "
                            "VALUES (?, ?, ?, ?)",
                            (n, step, np.asarray(grid, dtype="<f8").tobytes(), time.time()))

    def add_hyper(self, refit: Refit) -> None:
        """A refit of the hyperparameters, after the measurements stored so far."""
        n = self.db.execute("SELECT COUNT(*) FROM measurements").fetchone()[0]
        with self.db:
            self.db.execute("INSERT INTO hypers (after_measurements, step, n, alpha, beta, "
                            "noise, wall) VALUES (?, ?, ?, ?, ?, ?, ?)",
                            (n, refit.step, refit.n, refit.alpha, refit.beta, refit.noise,
                             time.time()))

    def add_sentinel(self, step: int, x: float, y: float, value: float,
                     time_boot_ms: int | None = None) -> None:
        """A sentinel reading the agent took, after the measurements stored so far."""
        n = self.db.execute("SELECT COUNT(*) FROM measurements").fetchone()[0]
        with self.db:
            self.db.execute("INSERT INTO sentinels (after_measurements, step, x, y, value, "
                            "time_boot_ms, wall) VALUES (?, ?, ?, ?, ?, ?, ?)",
                            (n, step, x, y, value, time_boot_ms, time.time()))

    def add_plan(self, step: int, reason: str, points: np.ndarray) -> int:
        with self.db:
            cur = self.db.execute(
                "INSERT INTO plans (step, reason, points, wall) VALUES (?, ?, ?, ?)",
                (step, reason, json.dumps(np.asarray(points).tolist()), time.time()))
        return int(cur.lastrowid)

    def add_upload(self, plan_version: int, step: int, items: int, outcome: str,
                   latency_ms: float | None, transfer: str | None = None) -> None:
        """One upload attempt; `transfer` says how it went up ("full", "partial A..B")."""
        with self.db:
            self.db.execute(
                "INSERT INTO uploads (plan_version, step, items, outcome, latency_ms, wall,"
                " transfer) VALUES (?, ?, ?, ?, ?, ?, ?)",
                (plan_version, step, items, outcome, latency_ms, time.time(), transfer))

    def add_event(self, step: int, kind: str, text: str) -> None:
        with self.db:
            self.db.execute("INSERT INTO events (step, kind, text, wall) VALUES (?, ?, ?, ?)",
                            (step, kind, text, time.time()))

    # --- reads ---------------------------------------------------------------------------
    def meta(self) -> dict[str, object]:
        return {k: json.loads(v) for k, v in self.db.execute("SELECT key, value FROM meta")}

    def snapshot(self) -> dict | None:
        """The agent's last snapshot, or None. (A store written before the snapshot had a
        key of its own keeps it under `agent`, where a restart then wrote the agent's
        number over it.)"""
        meta = self.meta()
        snap = meta.get("snapshot", meta.get("agent"))
        return snap if isinstance(snap, dict) else None

    def measurements(self) -> list[StoredMeasurement]:
        rows = self.db.execute(
            "SELECT origin, seq, x, y, value, step, sim_time_s FROM measurements ORDER BY ord")
        # NULL is a reading that was rejected (NaN, infinite, out of bounds).
        return [StoredMeasurement(Measurement(o, s, x, y, math.nan if v is None else v), st, t)
                for o, s, x, y, v, st, t in rows]

    def priors(self) -> list[tuple[int, int, np.ndarray]]:
        rows = self.db.execute("SELECT after_measurements, step, grid FROM priors ORDER BY ord")
        return [(n, st, np.frombuffer(g, dtype="<f8").copy()) for n, st, g in rows]

    def hypers(self) -> list[tuple[int, Refit]]:
        """Each stored refit, with the number of stored measurements it came after."""
        rows = self.db.execute(
            "SELECT after_measurements, step, n, alpha, beta, noise FROM hypers ORDER BY ord")
        return [(k, Refit(st, n, a, b, v)) for k, st, n, a, b, v in rows]

    def sentinels(self) -> list[tuple[int, float, float, float]]:
        """Each stored sentinel as (measurements stored before it, x, y, value)."""
        return [tuple(r) for r in self.db.execute(
            "SELECT after_measurements, x, y, value FROM sentinels ORDER BY ord")]

    def latest_plan(self) -> tuple[int, int, np.ndarray] | None:
        row = self.db.execute(
            "SELECT version, step, points FROM plans ORDER BY version DESC LIMIT 1").fetchone()
        if row is None:
            return None
        return row[0], row[1], np.array(json.loads(row[2]), dtype=float).reshape(-1, 2)

    def plans(self) -> list[tuple[int, int, str, np.ndarray]]:
        rows = self.db.execute("SELECT version, step, reason, points FROM plans ORDER BY version")
        return [(v, st, r, np.array(json.loads(p), dtype=float).reshape(-1, 2))
                for v, st, r, p in rows]

    def uploads(self) -> list[dict[str, object]]:
        cur = self.db.execute("SELECT * FROM uploads ORDER BY id")
        cols = [c[0] for c in cur.description]
        return [dict(zip(cols, row, strict=True)) for row in cur]

    def events(self) -> list[tuple[int, str, str]]:
        return list(self.db.execute("SELECT step, kind, text FROM events ORDER BY id"))
