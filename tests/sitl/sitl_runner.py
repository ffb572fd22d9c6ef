"""Fly one planner against one SITL instance, inside the private network namespace the
test made (`unshare -n`): start SITL with `planner.flight.sitl` (the same code as
`gpht run --sitl`), run `gpht plan` on it, and do what the case asks midway:

- `one`: fly the mission to the end;
- `kill`: `kill -9` the planner after 3 measurements, start it again with the same
  command, fly to the end;
- `reboot`: after 3 measurements send MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN on a second link
  (forced, as an armed ArduPilot requires), fly to the end. (PX4 refuses to reboot
  while armed, whatever the parameters: it prints the refusal and flies on.)

Exit status 0 when the planner finished; everything it started is stopped by pid.

    python tests/sitl/sitl_runner.py CASE ardupilot|px4 CONFIG OUT SPEEDUP
"""

from __future__ import annotations

import os
import signal
import sqlite3
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from planner.cli.run import sitl_homes  # noqa: E402
from planner.flight import sitl  # noqa: E402
from planner.flight.processes import ProcessGroup, gpht_command  # noqa: E402
from planner.scenario import load  # noqa: E402

FORCE_REBOOT = 20190226  # ArduPilot reboots an armed vehicle only with this in param6
LIMIT_S = 400.0


def own_measurements(db: Path) -> int:
    try:
        with sqlite3.connect(db) as c:
            return c.execute("SELECT COUNT(*) FROM measurements WHERE origin = 1").fetchone()[0]
    except sqlite3.Error:
        return 0


def reboot(kind: str, system_id: int) -> None:
    """Send the reboot on the autopilot's second MAVLink port."""
    url = "tcp:127.0.0.1:5762" if kind == "ardupilot" else "udpin:127.0.0.1:14550"
    m = mavutil.mavlink_connection(url, source_system=254, source_component=190)
    try:
        m.wait_heartbeat(timeout=20)
        for _ in range(3):
            m.mav.command_long_send(system_id, 1,
                                    mavutil.mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 0,
                                    1, 0, 0, 0, 0, FORCE_REBOOT, 0)
            ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=2)
            if ack is not None and ack.command == 246:
                print(f"reboot ack {ack.result}", flush=True)
                return
        raise SystemExit("reboot not acknowledged")
    finally:
        m.close()


def main(case: str, kind: str, config: str, out: str, speedup: float) -> int:
    s = load(config)
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    fleet = sitl.found_fleet(kind, speedup)
    group = ProcessGroup()
    try:
        inst = sitl.start(fleet, [1], sitl_homes(s)[:1], folder, group)[0]
        argv = gpht_command("plan", "--config", config, "--agent", 1, "--connect", inst.connect,
                            "--system-id", inst.system_id, "--virtual-sensor", "--out", folder,
                            "--rerun", "off", "--heartbeat-timeout", 60)
        planner = group.start(argv, folder / "agent-1.log")
        db = folder / "agent-1.sqlite"
        start = time.monotonic()
        acted = case == "one"
        while planner.poll() is None:
            if time.monotonic() - start > LIMIT_S:
                print("planner did not finish in time", flush=True)
                return 1
            if not acted and own_measurements(db) >= 3:
                acted = True
                if case == "kill":
                    os.kill(planner.pid, signal.SIGKILL)
                    planner.wait()
                    print("planner killed", flush=True)
                    planner = group.start(argv, folder / "agent-1.resumed.log")
                elif case == "reboot":
                    reboot(kind, inst.system_id)
            time.sleep(0.2)
        print(f"planner exit {planner.returncode}", flush=True)
        return planner.returncode
    finally:
        group.stop_all()


if __name__ == "__main__":
    c, k, cfg, o, sp = sys.argv[1:6]
    sys.exit(main(c, k, cfg, o, float(sp)))
