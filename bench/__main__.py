"""Run every benchmark section and exit non-zero if a target was missed."""

from __future__ import annotations

import importlib
import os
import sys

from bench.report import FAILED
from planner.flight.processes import SINGLE_THREADED

# In-process figures run as gpht runs: one BLAS thread (set before numpy loads).
for _key, _value in SINGLE_THREADED.items():
    os.environ.setdefault(_key, _value)

SECTIONS = ["bench.core_bench", "bench.startup_bench", "bench.stub_bench", "bench.replay_bench",
            "bench.run_bench", "bench.sitl_bench"]


def main() -> int:
    for name in SECTIONS:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            print(f"[skip] {name}: {exc}")
            continue
        print(f"== {name.split('.')[-1]}", flush=True)
        module.run()
    if FAILED:
        print(f"missed targets: {', '.join(FAILED)}")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
