"""The `gpht` command line: one subcommand per job, each defined in its own module.

`COMMANDS` names the module that defines each subcommand. A module has
`add_parser(subparsers)`, which registers its subcommands and sets `func` on the parsed
namespace. Only the module of the command being run is imported: `gpht sim` does not
pay for matplotlib, MAVLink or Rerun, and `gpht --help` imports none of them (it lists
the one-line helps kept here). User errors (ScenarioError, GphtError) end with one line
on stderr and a non-zero status, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from planner.errors import GphtError
from planner.flight.processes import SINGLE_THREADED
from vehicle_io.errors import VehicleIOError

# command -> (module that defines it, its line in `gpht --help`)
COMMANDS: dict[str, tuple[str, str]] = {
    "sim": ("planner.cli.offline", "one offline multi-agent run of a scenario"),
    "compare": ("planner.cli.offline",
                "methods side by side over many seeds, with figures"),
    "replay": ("planner.cli.replay",
               "check and summarise a recorded run from its .rrd files"),
    "stub": ("sim_stub.cli",
             "run a fleet of simulated MAVLink vehicles that ground software accepts"),
    "plan": ("planner.cli.plan", "fly one agent's part of GP-HT over MAVLink"),
    "run": ("planner.cli.run", "stub fleet + one planner per vehicle, then the report"),
}


def _command_in(argv: list[str]) -> str | None:
    """The subcommand named on the command line (gpht has no global option with a value,
    so it is the first word that is not an option)."""
    first = next((a for a in argv if not a.startswith("-")), None)
    return first if first in COMMANDS else None


def build_parser(argv: list[str] | None = None, load_all: bool = False
                 ) -> argparse.ArgumentParser:
    """The parser for `argv`: the full parser of the command it names (of every command
    with `load_all`), and a one-line entry for each of the others."""
    parser = argparse.ArgumentParser(
        prog="gpht",
        description="GP-HT: map a scalar field with a team of UAVs while avoiding its hot regions.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    wanted = _command_in(sys.argv[1:] if argv is None else argv)
    modules = dict.fromkeys(m for name, (m, _) in COMMANDS.items()
                            if load_all or name == wanted)
    for module in modules:
        importlib.import_module(module).add_parser(sub)
    for name, (_, help_) in COMMANDS.items():
        if name not in sub.choices:
            sub.add_parser(name, help=help_)
    return parser


def main(argv: list[str] | None = None) -> int:
    # One BLAS thread per process unless the user chose otherwise, set before numpy
    # loads: a GP step's products are too small to gain from threads, and gpht runs its
    # parallel work (compare's jobs, run's planners) as processes that would contend.
    for key, value in SINGLE_THREADED.items():
        os.environ.setdefault(key, value)
    args = build_parser(argv).parse_args(argv)
    from planner.scenario import ScenarioError  # loads numpy: not before --help is served

    try:
        return int(args.func(args) or 0)
    except ScenarioError as exc:
        print(f"gpht: error: {exc}", file=sys.stderr)
        return 2
    except (GphtError, VehicleIOError) as exc:
        print(f"gpht: error: {exc}", file=sys.stderr)
        return exc.status
    except KeyboardInterrupt:
        print("gpht: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
