"""`gpht stub`: run a fleet of MAVLink stub vehicles until Ctrl-C or SIGTERM.

Builds the scenario (from --config, or the defaults with --field), one `SimVehicle` per
system id on its own UDP endpoint, prints one line per vehicle with its endpoint and home,
then runs the fleet loop; on a signal it prints each link's counters and exits 0.
"""

from __future__ import annotations

import argparse
import random
import signal
import sys
import time

from planner.errors import GphtError
from planner.scenario import Scenario, ScenarioError, field_of, homes, load, validate
from planner.scenario.fields import FIELD_KINDS
from sim_stub.fleet import Fleet
from sim_stub.mavlink_endpoint import Endpoint
from sim_stub.personality import PERSONALITIES
from sim_stub.simvehicle import SimVehicle, StubConfig
from sim_stub.truth_log import TruthLog
from sim_stub.vehicle import Params, Vehicle
from vehicle_io.errors import VehicleIOError
from vehicle_io.geodesy import GeoFrame
from vehicle_io.signing import read_key


def add_parser(sub) -> None:
    p = sub.add_parser(
        "stub",
        help="run a fleet of simulated MAVLink vehicles that ground software accepts",
        description="Simulated multicopters speaking MAVLink 2 over UDP, one endpoint each.",
    )
    p.add_argument("--vehicles", type=int, default=None,
                   help="number of vehicles (default: the scenario's agents)")
    p.add_argument("--port", type=int, default=14550,
                   help="UDP port of vehicle 1; vehicle i uses port + i - 1 (default 14550)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--out", default=None, metavar="udp:HOST:PORT",
                   help="send to a listening ground station instead, one port per vehicle")
    p.add_argument("--speedup", type=float, default=1.0, help="simulated/wall time (default 1)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--config", default=None, help="scenario TOML file")
    src.add_argument("--field", choices=FIELD_KINDS, default=None,
                     help="truth field with default scenario settings")
    p.add_argument("--personality", choices=sorted(PERSONALITIES), default="ardupilot")
    p.add_argument("--loss", type=float, default=0.0,
                   help="drop probability per packet and direction (default 0)")
    p.add_argument("--latency", type=float, default=0.0, metavar="MS",
                   help="delay per packet and direction in ms (default 0)")
    p.add_argument("--jitter", type=float, default=0.0, metavar="MS",
                   help="further delay per packet and direction, uniform in 0..MS, so "
                        "packets overtake each other (default 0)")
    p.add_argument("--duplicate", type=float, default=0.0, metavar="P",
                   help="probability per packet and direction of delivering it twice "
                        "(default 0)")
    p.add_argument("--seed", type=int, default=None, help="seed for homes, loss and noise")
    p.add_argument("--rate", type=float, default=10.0,
                   help="position/attitude rate in simulated Hz (default 10)")
    p.add_argument("--sensor-rate", type=float, default=None,
                   help="NAMED_VALUE_FLOAT rate in simulated Hz, 0 for none besides the "
                        "reading at each reached waypoint (default: the scenario's "
                        "vehicle.sensor_rate_hz, 2)")
    p.add_argument("--gps-delay", type=float, default=2.0,
                   help="simulated seconds from boot to a 3-D GPS fix (default 2)")
    p.add_argument("--home-delay", type=float, default=1.0,
                   help="simulated seconds from the fix to home being set (default 1; "
                        "ArduCopter SITL: about 10)")
    p.add_argument("--prearm-delay", type=float, default=3.0,
                   help="simulated seconds from home to passing the pre-arm checks "
                        "(default 3; ArduCopter SITL: about 21 in GUIDED)")
    p.add_argument("--upload-timeout", type=float, default=None, metavar="S",
                   help="wall seconds without a mission item before an open upload is "
                        "given up (default: the personality's, ArduPilot 8, PX4 5)")
    p.add_argument("--step", type=float, default=0.02,
                   help="physics step in simulated seconds (default 0.02)")
    p.add_argument("--truth-log", default=None, metavar="FILE",
                   help="write true positions and events as JSON lines")
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="MAVLink 2 signing: the file holding the 32-byte key as 64 hex "
                        "characters (openssl rand -hex 32); accept only signed messages")
    p.add_argument("--duration", type=float, default=None,
                   help="stop after this many wall seconds (default: run until a signal)")
    p.set_defaults(func=run)


def _scenario(args) -> Scenario:
    s = load(args.config) if args.config else validate({})
    if args.field:
        if args.field != "paper":
            raise GphtError(f"--field {args.field}: needs parameters; use --config FILE")
        s = s.with_overrides(field={"kind": args.field})
    over = {}
    if args.vehicles is not None:
        over["agents"] = args.vehicles
    if args.seed is not None:
        over["seed"] = args.seed
    return s.with_overrides(scenario=over) if over else s


def _parse_out(text: str) -> tuple[str, int]:
    parts = text.split(":")
    if len(parts) != 3 or parts[0] != "udp":
        raise GphtError(f"--out {text}: expected udp:HOST:PORT")
    try:
        return parts[1], int(parts[2])
    except ValueError:
        raise GphtError(f"--out {text}: bad port") from None


def build(args) -> tuple[list[SimVehicle], TruthLog | None]:
    for name, lo, hi in (("--loss", 0, 1), ("--duplicate", 0, 1), ("--speedup", 1e-3, 1e5),
                         ("--step", 1e-4, 1.0)):
        value = getattr(args, name[2:].replace("-", "_"))
        if not lo <= value <= hi:
            raise GphtError(f"{name}: must be in [{lo}, {hi}], got {value}")
    if min(args.latency, args.jitter, args.sensor_rate or 0, args.gps_delay,
           args.home_delay, args.prearm_delay) < 0 or args.rate <= 0:
        raise GphtError("--latency, --jitter, --rate, --sensor-rate and the delays must "
                        "be positive")
    if args.upload_timeout is not None and args.upload_timeout <= 0:
        raise GphtError(f"--upload-timeout: must be > 0, got {args.upload_timeout:g}")
    s = _scenario(args)
    n = s.scenario.agents
    if not 1 <= n <= 250:
        raise GphtError(f"--vehicles: must be in 1..250, got {n}")
    geo = GeoFrame.from_scenario(s)
    field = field_of(s)
    persona = PERSONALITIES[args.personality]
    w, vt = s.world, s.vehicle
    cfg = StubConfig(
        personality=persona, position_hz=args.rate,
        sensor_hz=vt.sensor_rate_hz if args.sensor_rate is None else args.sensor_rate,
        sensor_name=vt.sensor_name, sensor_noise=vt.sensor_noise,
        gps_delay_s=args.gps_delay, home_delay_s=args.home_delay,
        prearm_delay_s=args.prearm_delay, max_alt_m=w.max_altitude_m,
        fence_margin_m=w.fence_margin_m, upload_timeout_s=args.upload_timeout,
    )
    out = _parse_out(args.out) if args.out else None
    # Read before any port is opened; the key stays in memory, never printed.
    key = read_key(args.signing_key) if args.signing_key else None
    truth = TruthLog(args.truth_log) if args.truth_log else None
    rng = random.Random(s.scenario.seed)
    epoch_us = int(time.time() * 1e6)
    vehicles = []
    for i, (x, y) in enumerate(homes(s)):
        sysid = i + 1
        params = Params(
            speed=vt.speed_m_s, accel=vt.accel_m_s2, climb=vt.climb_m_s,
            acceptance=vt.acceptance_m, takeoff_alt=w.altitude_m,
            rtl_alt=min(max(w.altitude_m, 15.0), w.max_altitude_m),
        )
        e, nn = geo.to_enu(x, y)
        try:
            ep = Endpoint(
                sysid,
                bind=None if out else (args.host, args.port + i),
                out=(out[0], out[1] + i) if out else None,
                loss=args.loss, latency_s=args.latency / 1000.0,
                jitter_s=args.jitter / 1000.0, duplicate=args.duplicate,
                rng=random.Random(rng.random()), signing_key=key,
            )
        except OSError as exc:
            for v in vehicles:
                v.ep.close()
            raise GphtError(f"vehicle {sysid}: cannot open UDP port: {exc}") from None
        model = Vehicle(home=(float(e), float(nn)), params=params, personality=persona)
        vehicles.append(SimVehicle(sysid, ep, model, geo, field, cfg, truth, epoch_us))
    return vehicles, truth


def run(args) -> int:
    vehicles, truth = build(args)
    stopping = False

    def stop(signum, frame) -> None:
        nonlocal stopping
        stopping = True

    old = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        for v in vehicles:
            if v.ep.out:
                where = f"udpout:{v.ep.out[0]}:{v.ep.out[1]}"
            else:
                host, port = v.ep.address
                where = f"udp:{host}:{port}"
            print(
                f"vehicle {v.sysid} {where} home {v.home_lat:.7f} {v.home_lon:.7f} "
                f"{v.geo.alt0:.1f} personality {v.p.name}"
                f"{' signed' if v.ep.signing else ''}",
                flush=True,
            )
        print(f"stub ready: {len(vehicles)} vehicles, speedup {args.speedup:g}", flush=True)
        fleet = Fleet(vehicles, args.speedup, args.step)
        st = fleet.run(lambda: stopping, max_wall_s=args.duration)
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
        for v in vehicles:
            v.ep.close()
        if truth:
            truth.close()
    for v in vehicles:
        print(f"vehicle {v.sysid} link {v.ep.counters.summary()}", flush=True)
    print(
        f"stub stopped: sim {st.sim_s:.1f} s in wall {st.wall_s:.1f} s, "
        f"max lag {st.max_lag_s:.3f} s",
        flush=True,
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    """`python -m sim_stub`: the same command without the rest of the gpht CLI."""
    parser = argparse.ArgumentParser(prog="gpht")
    add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["stub", *(sys.argv[1:] if argv is None else argv)])
    try:
        return int(args.func(args) or 0)
    except (GphtError, ScenarioError, VehicleIOError) as exc:
        print(f"gpht: error: {exc}", file=sys.stderr)
        return 2
