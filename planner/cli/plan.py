"""`gpht plan`: run one vehicle's planner process (see `planner.flight.fly`)."""

from __future__ import annotations

from pathlib import Path

from planner.errors import InputError
from planner.recording.flags import add_rerun_flags


def add_parser(sub) -> None:
    p = sub.add_parser("plan", help="fly one agent's part of GP-HT over MAVLink")
    p.add_argument("--config", required=True, help="scenario TOML file")
    p.add_argument("--agent", type=int, required=True, help="agent number, 1..N")
    p.add_argument("--connect", required=True,
                   help="vehicle URL: udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT, "
                        "or a serial device[,baud]")
    p.add_argument("--system-id", type=int, help="the vehicle's system id (default: agent)")
    p.add_argument("--listen", help="HOST:PORT for peer messages (default: no sharing)")
    p.add_argument("--peers", default="", help="comma-separated HOST:PORT of peer planners")
    p.add_argument("--out", type=Path, default=Path("runs/plan"), help="run folder")
    p.add_argument("--run-id", default="local", help="run id (shared by a run's planners)")
    p.add_argument("--heartbeat-timeout", type=float, default=15.0,
                   help="seconds to wait for the vehicle's first HEARTBEAT")
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing key file (64 hex characters); sign everything "
                        "sent and accept only signed messages from the vehicle")
    p.add_argument("--peer-key", metavar="FILE",
                   help="key file (64 hex characters) authenticating peer messages (HMAC)")
    p.add_argument("--virtual-sensor", action="store_true",
                   help="the vehicle has no field sensor (SITL): sample the scenario's field "
                        "at each reported position (as [vehicle] sensor = \"virtual\")")
    p.add_argument("--arm-timeout", type=float, default=60.0,
                   help="seconds to wait out the autopilot's pre-arm checks")
    add_rerun_flags(p)
    p.set_defaults(func=cmd_plan)


def _endpoint(flag: str, text: str) -> tuple[str, int]:
    from planner.flight.peers import parse_endpoint

    try:
        return parse_endpoint(text)
    except ValueError:
        raise InputError(f"{flag}: expected HOST:PORT, got {text!r}") from None


def cmd_plan(args) -> int:
    # The link opens, and says hello, before the planner loads: `gpht run` starts one
    # planner per vehicle, and the vehicle hears its ground station the sooner.
    from vehicle_io.link import Link
    from vehicle_io.signing import read_key

    # A bad key file fails here, before anything is written.
    signing_key = read_key(args.signing_key) if args.signing_key else None
    link = Link(args.connect, signing_key=signing_key)
    try:
        link.send_heartbeat()
        return _plan(args, link, signing_key)
    finally:
        link.close()  # (again, if the planner closed it: closing twice is harmless)


def _plan(args, link, signing_key: bytes | None) -> int:
    from planner.core.agent import AgentConfig
    from planner.flight.fly import Planner, PlanOptions
    from planner.recording.flags import logger_from_args
    from planner.scenario import load
    from vehicle_io.signing import read_key

    s = load(args.config)
    peers = tuple(_endpoint("--peers", p) for p in args.peers.split(",") if p.strip())
    peer_key = read_key(args.peer_key) if args.peer_key else None
    if not 1 <= args.agent <= s.scenario.agents:
        raise InputError(f"--agent: must be 1..{s.scenario.agents}, got {args.agent}")
    logger = logger_from_args(args, args.run_id, AgentConfig.from_scenario(s, args.agent),
                              agents=list(range(1, s.scenario.agents + 1)),
                              value_range=s.field.bounds)
    opts = PlanOptions(
        agent=args.agent, connect=args.connect, out=args.out, system_id=args.system_id,
        listen=_endpoint("--listen", args.listen) if args.listen else None, peers=peers,
        run_id=args.run_id, heartbeat_timeout=args.heartbeat_timeout,
        rerun=logger if logger.enabled else None,
        signing_key=signing_key, peer_key=peer_key,
        virtual_sensor=args.virtual_sensor, arm_timeout=args.arm_timeout, link=link,
    )
    try:
        planner = Planner(s, opts)
        try:
            return planner.run()
        finally:
            planner.store.close()
    finally:
        logger.close()
