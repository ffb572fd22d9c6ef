"""The planner's SQLite file beside its readers: `gpht run`'s progress bar reads each
planner's store while the planner creates it."""

from __future__ import annotations

import sqlite3
import threading

import pytest

from planner.cli.run import own_count
from planner.core.sharing import Measurement
from planner.flight.store import Store

pytestmark = pytest.mark.unit


def test_stores_are_created_while_the_progress_bar_reads_them(tmp_path):
    """`gpht run` counts each planner's measurements (`own_count`) while the planners
    create their stores. Before the fix the count opened the store as a writer, and one
    creation in about 50 failed ("database is locked"): a planner of `gpht run` once
    exited so."""
    failures = []
    for k in range(100):
        path = tmp_path / f"agent-{k}.sqlite"
        done = threading.Event()

        def count(path=path, done=done) -> None:
            while not done.is_set():
                own_count(path, 1)

        reader = threading.Thread(target=count)
        reader.start()
        try:
            Store(path).close()
        except sqlite3.OperationalError as exc:
            failures.append(str(exc))
        finally:
            done.set()
            reader.join()
    assert not failures, failures
    store = Store(tmp_path / "agent-0.sqlite")
    store.add_measurement(Measurement(1, 0, 0.5, 0.5, 1.0), step=1)
    assert own_count(store.path, 1) == 1
    store.close()
    assert own_count(store.path, 1) == 1  # and once its planner has closed it


def test_the_progress_reader_writes_nothing(tmp_path):
    """`own_count` opens a store read-only: a file without tables yet stays without them
    (the planner creates them), and counts 0."""
    path = tmp_path / "agent-1.sqlite"
    sqlite3.connect(path).close()
    assert own_count(path, 1) == 0
    tables = sqlite3.connect(path).execute("SELECT name FROM sqlite_master").fetchall()
    assert tables == []
