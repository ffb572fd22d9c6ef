"""Stub benchmarks: 50 vehicles in real time, and the fastest speedup for 4 vehicles.

`run()` prints (1) the GLOBAL_POSITION_INT rate a ground station receives from one stub
process hosting 50 vehicles that fly missions at speedup 1, with that process's CPU share,
and (2) the largest speedup at which 4 flying vehicles keep their physics step (simulated
time keeps pace with speedup x wall time).
"""

from __future__ import annotations

import os
import re
import select
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from planner.scenario.schema import World  # noqa: E402
from sim_stub.testing import StubProcess  # noqa: E402

M = mavutil.mavlink


def _cpu_seconds(pid: int) -> float:
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _connect(stub: StubProcess, n: int) -> list:
    conns = []
    for i in range(n):
        c = mavutil.mavlink_connection(f"udpout:127.0.0.1:{stub.port + i}",
                                       source_system=255, source_component=190)
        c.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        conns.append(c)
    for c in conns:
        if c.wait_heartbeat(timeout=10) is None:
            raise RuntimeError("a stub vehicle did not answer")
    return conns


def _mission(c, lat: float, lon: float, legs: int = 40, speed_cm_s: float = 1000) -> None:
    """Home, take-off, then legs back and forth between two points of the default domain
    (its side is 200 m from the default origin: the stub refuses items outside it and
    its margin); arm and start."""
    c.mav.param_set_send(c.target_system, 1, b"WPNAV_SPEED", speed_cm_s, M.MAV_PARAM_TYPE_REAL32)
    lat0, lon0, _ = World().origin
    ends = [(lat0 + 5e-4, lon0 + 5e-4), (lat0 + 1.3e-3, lon0 + 1.6e-3)]  # 134 m apart
    items = [(0, 16, lat, lon, 584.0), (3, 22, 0.0, 0.0, 10.0)]
    for k in range(legs):
        items.append((3, 16, *ends[k % 2], 12.0))
    c.mav.mission_count_send(c.target_system, 1, len(items), 0)
    while True:
        m = c.recv_match(type=["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"],
                         blocking=True, timeout=5)
        if m is None:
            raise RuntimeError("mission upload stalled")
        if m.get_type() == "MISSION_ACK":
            # ArduPilot answers an item it did not expect (ours to a request it repeated
            # on its timer, which runs on simulated time) with INVALID_SEQUENCE, and the
            # upload goes on.
            if m.type == M.MAV_MISSION_INVALID_SEQUENCE:
                continue
            if m.type != M.MAV_MISSION_ACCEPTED:
                raise RuntimeError(f"mission refused: MISSION_ACK type {m.type}")
            break
        frame, cmd, la, lo, z = items[m.seq]
        c.mav.mission_item_int_send(c.target_system, 1, m.seq, frame, cmd, int(m.seq == 0), 1,
                                    0, 0, 0, 0, round(la * 1e7), round(lo * 1e7), z, 0)
    # Then telemetry, as a ground station asks for it: ArduPilot streams nothing but its
    # heartbeat until a link asks (its SRn_ groups). Asked after the upload, so that the
    # streams of a fast-forwarded vehicle do not bury its mission requests.
    c.mav.request_data_stream_send(c.target_system, 1, M.MAV_DATA_STREAM_ALL, 10, 1)
    c.recv_match(type="GPS_RAW_INT", condition="GPS_RAW_INT.fix_type>=3", blocking=True,
                 timeout=10)
    c.mav.command_long_send(c.target_system, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0,
                            0, 0, 0, 0)
    c.mav.command_long_send(c.target_system, 1, M.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0,
                            0, 0)


def fleet_50(seconds: float = 10.0) -> tuple[float, float]:
    """(position messages per second received, stub CPU share of one core)."""
    stub = StubProcess("--speedup", "1", "--gps-delay", "0", vehicles=50, timeout=60)
    try:
        conns = _connect(stub, 50)
        for i, c in enumerate(conns):
            lat, lon, _ = stub.home(i + 1)
            _mission(c, lat, lon)
        socks = {c.port.fileno(): c for c in conns}
        # Drop what queued up in our sockets while we were uploading, then count.
        for c in conns:
            while c.recv_msg() is not None:
                pass
        cpu0, t0 = _cpu_seconds(stub.proc.pid), time.monotonic()
        count = 0
        while time.monotonic() - t0 < seconds:
            ready, _, _ = select.select(list(socks), [], [], 0.1)
            for fd in ready:
                c = socks[fd]
                while (m := c.recv_msg()) is not None:
                    if m.get_type() == "GLOBAL_POSITION_INT":
                        count += 1
        wall = time.monotonic() - t0
        cpu = _cpu_seconds(stub.proc.pid) - cpu0
    finally:
        stub.stop()
    return count / wall, cpu / wall


def keeps_step(speedup: float, vehicles: int = 4, seconds: float = 8.0) -> float:
    """Achieved simulated/wall rate for `vehicles` flying vehicles at `speedup`, over the
    stub's `seconds` of wall time: connecting and uploading take the first 1-3 of them."""
    stub = StubProcess("--speedup", str(speedup), "--gps-delay", "0",
                       "--duration", str(seconds), vehicles=vehicles)
    try:
        conns = _connect(stub, vehicles)
        for i, c in enumerate(conns):
            lat, lon, _ = stub.home(i + 1)
            # Slow and long, so that even at the highest speedup they are still flying.
            _mission(c, lat, lon, legs=200, speed_cm_s=100)
        stub.proc.wait(seconds + 30)
    finally:
        _, out = stub.stop()
    m = re.search(r"sim ([\d.]+) s in wall ([\d.]+) s", out)
    if not m:
        raise RuntimeError("stub did not report its clock:\n" + out)
    return float(m.group(1)) / float(m.group(2))


def largest_speedup(vehicles: int = 4) -> tuple[float, dict[float, float]]:
    rates: dict[float, float] = {}
    best = 0.0
    for k in (50, 100, 200, 400, 800, 1600, 3200):
        rates[k] = keeps_step(k, vehicles)
        if rates[k] < 0.97 * k:
            break
        best = k
    return best, rates


def run() -> None:
    rate, cpu = fleet_50()
    print(f"stub: 50 vehicles at speedup 1: {rate:.0f} GLOBAL_POSITION_INT/s received "
          f"({rate / 50:.1f} Hz per vehicle, target 10), stub CPU {100 * cpu:.0f}% of one core")
    best, rates = largest_speedup()
    detail = ", ".join(f"x{k:g}: {r:.0f}" for k, r in rates.items())
    top = "at least " if best == max(rates) else ""
    print(f"stub: 4 vehicles keep their physics step (0.02 s) up to speedup {top}x{best:g} "
          f"(achieved sim/wall rate {detail})")


if __name__ == "__main__":
    run()
