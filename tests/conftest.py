"""Shared fixtures: small scenario files written into a temporary folder."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from planner.flight.processes import SINGLE_THREADED

# As `gpht` itself does (planner.cli.main), before numpy loads: one BLAS and OpenCV thread
# in the tests that compute in process. Beside the other workers and their children,
# threads only contend for the two cores.
for _key, _value in SINGLE_THREADED.items():
    os.environ.setdefault(_key, _value)

REPO = Path(__file__).resolve().parents[1]

SMALL = """
[scenario]
name = "small"
seed = 1
agents = 2
n_trn = 12
method = "gpht"

[domain]
grid = 30

[field]
kind = "paper"

[sharing]
mode = "data"
R_c = 0.3
"""


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The suite's longest tests (marker `long`) first, each group in its own order:
    pytest-xdist hands tests out in order, and one handed out last would keep its worker
    busy long after the others had finished."""
    items.sort(key=lambda item: item.get_closest_marker("long") is None)


@pytest.fixture
def small_config(tmp_path: Path) -> Path:
    p = tmp_path / "small.toml"
    p.write_text(SMALL)
    return p
