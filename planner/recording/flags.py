"""The recording flags the subcommands share: `--rerun` and `--rerun-connect` (`gpht sim`,
`gpht plan`, `gpht run`) and the recorder each builds from them, and `--figures` (`gpht
sim`, `gpht compare`, `gpht run`). Light to import: the CLI adds these flags before it
knows whether anything will be recorded or drawn (`planner.recording.rerun_log` and
matplotlib load only when something is)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING

from planner.errors import GphtError

if TYPE_CHECKING:
    from planner.core.agent import AgentConfig
    from planner.recording.rerun_log import AgentLogger, RerunTarget


def add_rerun_flags(p) -> None:
    """`--rerun off|PATH` and `--rerun-connect URL` on an argparse parser."""
    p.add_argument("--rerun", default="off", metavar="off|PATH",
                   help="record to Rerun: a run folder (one file per process; open it with "
                        "`rerun FOLDER`) or, for `gpht sim`, one .rrd file; 'off' (default) "
                        "records nothing")
    p.add_argument("--rerun-connect", metavar="URL",
                   help="also stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy")


def add_figures_flag(p) -> None:
    """`--figures on|off` on an argparse parser: whether the PNG figures are drawn."""
    p.add_argument("--figures", choices=("on", "off"), default="on",
                   help="draw the PNG figures (default on); off writes everything else, "
                        "about a second of matplotlib less per run (CI, scripted runs)")


def logger_from_args(args, run_id: str, config: AgentConfig, *, agents: list[int] | None = None,
                     value_range: tuple[float, float] | None = None) -> AgentLogger:
    """The `gpht plan` process's logger from `--rerun off|PATH` and `--rerun-connect`: a
    disabled one for `off`; else PATH is the run folder (`gpht run` passes runs/ID) or
    this process's own .rrd file."""
    from planner.recording.rerun_log import AgentLogger

    if str(args.rerun).lower() == "off":
        if getattr(args, "rerun_connect", None):
            raise GphtError("--rerun-connect needs --rerun PATH (the files are always written)")
        return AgentLogger.open(Path("."), run_id, config, enabled=False)
    return AgentLogger.open(Path(args.rerun), run_id, config, connect=args.rerun_connect,
                            agents=agents, value_range=value_range, kind="flight")


def sim_target(args, s, method: str) -> RerunTarget | None:
    """Where `gpht sim` records, from its flags; None when recording is off."""
    if str(args.rerun).lower() == "off":
        if args.rerun_connect:
            raise GphtError("--rerun-connect needs --rerun PATH (the files are always written)")
        return None
    from planner.recording.rerun_log import RerunTarget

    run_id = f"{s.scenario.name}-{method}-seed{s.scenario.seed}-" + time.strftime(
        "%Y%m%d-%H%M%S")
    return RerunTarget(Path(args.rerun), run_id, args.rerun_connect)


def finish_recording(target: RerunTarget, spec: str) -> Path:
    """What a driver's recording is, to tell the user: the .rrd file or the run folder
    (whose files the viewer and `gpht replay` open together)."""
    return Path(target.folder)
