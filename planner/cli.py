"""The `gpht` command line: one subcommand per job, each defined in its own module.

Each module in COMMAND_MODULES has `add_parser(subparsers)`, which registers its
subcommand and sets `func` on the parsed namespace. User errors (ScenarioError,
GphtError) end with one line on stderr and a non-zero status, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from planner.errors import GphtError
from planner.scenario import ScenarioError

COMMAND_MODULES = [
    "planner.commands_offline",  # sim, compare
    "planner.commands_replay",  # replay
    "sim_stub.cli",  # stub
    "planner.commands_plan",  # plan
    "planner.commands_run",  # run
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gpht",
        description="GP-HT: map a scalar field with a team of UAVs while avoiding its hot regions.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ScenarioError as exc:
        print(f"gpht: error: {exc}", file=sys.stderr)
        return 2
    except GphtError as exc:
        print(f"gpht: error: {exc}", file=sys.stderr)
        return exc.status
    except KeyboardInterrupt:
        print("gpht: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
