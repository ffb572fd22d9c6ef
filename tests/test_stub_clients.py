"""The stub against MAVProxy (non-interactive) and pymavlink's mavwp loader/saver."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

pytestmark = pytest.mark.stub

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil, mavwp  # noqa: E402

from sim_stub.testing import StubProcess  # noqa: E402

MAVPROXY = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent))


@pytest.fixture
def stub():
    s = StubProcess("--speedup", "5")
    yield s
    status, out = s.stop()
    assert status == 0, out


def run_mavproxy(port: int, cmd: str, until: str, cwd: Path, timeout: float = 30.0) -> str:
    """Run MAVProxy until a line containing `until` appears; stop it by pid."""
    assert MAVPROXY, "mavproxy.py is not installed next to this Python"
    proc = subprocess.Popen(
        [sys.executable, MAVPROXY, f"--master=udpout:127.0.0.1:{port}", "--target-system=1",
         "--target-component=1", "--non-interactive", f"--cmd={cmd}"],
        cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    lines: list[str] = []
    done = threading.Event()

    def read() -> None:
        for line in proc.stdout:
            lines.append(line)
            if until in line:
                done.set()
        done.set()

    threading.Thread(target=read, daemon=True).start()
    try:
        done.wait(timeout)
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGTERM)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                os.kill(proc.pid, signal.SIGKILL)
                proc.wait()
    out = "".join(lines)
    assert until in out, out
    return out


@pytest.mark.timeout(90)
def test_mavproxy_wp_load_and_list(stub, tmp_path):
    lat, lon, alt = stub.home()
    rows = [
        (0, 1, 0, 16, lat, lon, alt),
        (1, 0, 3, 22, 0.0, 0.0, 10.0),
        (2, 0, 3, 16, lat + 2e-4, lon + 1e-4, 15.0),
        (3, 0, 3, 16, lat + 1e-4, lon + 3e-4, 15.0),
    ]
    text = "QGC WPL 110\n" + "".join(
        f"{i}\t{cur}\t{frame}\t{cmd}\t0\t0\t0\t0\t{la:.7f}\t{lo:.7f}\t{z}\t1\n"
        for i, cur, frame, cmd, la, lo, z in rows
    )
    (tmp_path / "mission.txt").write_text(text)
    out = run_mavproxy(stub.port, "wp load mission.txt", "TYPE_MISSION: ACCEPTED", tmp_path)
    assert "Sent all 4 waypoints" in out
    out = run_mavproxy(stub.port, "wp list", "Saved 4 waypoints", tmp_path)
    listed = [ln.split() for ln in out.splitlines() if ln.startswith(("16 ", "22 "))]
    assert [(int(r[0]), int(r[1])) for r in listed] == [(16, 0), (22, 3), (16, 3), (16, 3)]
    for row, (_, _, _, _, la, lo, z) in zip(listed[2:], rows[2:], strict=True):
        assert float(row[2]) == pytest.approx(la, abs=2e-7)
        assert float(row[3]) == pytest.approx(lo, abs=2e-7)
        assert float(row[4]) == pytest.approx(z)


def gcs(port: int):
    c = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255,
                                   source_component=190)
    for _ in range(40):  # repeated, so that a lossy link still learns our address
        c.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS,
                             mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        if c.wait_heartbeat(timeout=0.5) is not None:
            return c
    raise AssertionError("no HEARTBEAT from the stub")


def ask(c, *msg_ids: int, hz: float = 4.0) -> None:
    """SET_MESSAGE_INTERVAL for each message, as a ground station must on ArduPilot."""
    for msg_id in msg_ids:
        c.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                msg_id, 1e6 / hz, 0, 0, 0, 0, 0)
        expect(c, "COMMAND_ACK", cond=lambda m: m.command == 511)


def ask_for_streams(port: int) -> None:
    """A stock ArduCopter streams nothing until asked, and MAVSDK does not ask for what
    its health and progress need; with SITL, the MAVProxy that sim_vehicle.py starts
    asks (REQUEST_DATA_STREAM at 4 Hz). Do the same, then leave the link to MAVSDK."""
    c = gcs(port)
    c.mav.request_data_stream_send(1, 1, mavutil.mavlink.MAV_DATA_STREAM_ALL, 4, 1)
    ask(c, mavutil.mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE)
    c.close()


def expect(c, kind, timeout: float = 10.0, cond=lambda m: True):
    while True:
        m = c.recv_match(type=kind, blocking=True, timeout=timeout)
        assert m is not None, f"no {kind}"
        if cond(m):
            return m


def upload(c, items) -> int:
    """Upload MISSION_ITEM_INTs as a GCS does; returns the MISSION_ACK type."""
    c.mav.mission_count_send(1, 1, len(items), 0)
    while True:
        m = expect(c, ["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"])
        if m.get_type() == "MISSION_ACK":
            return m.type
        it = items[m.seq]
        c.mav.mission_item_int_send(1, 1, m.seq, it.frame, it.command, it.current,
                                    it.autocontinue, it.param1, it.param2, it.param3,
                                    it.param4, round(it.x * 1e7), round(it.y * 1e7), it.z, 0)


def download(c) -> list:
    """Download as MISSION_ITEMs (degrees as floats), the form mavwp stores."""
    c.mav.mission_request_list_send(1, 1, 0)
    n = expect(c, "MISSION_COUNT").count
    items = []
    for seq in range(n):
        c.mav.mission_request_send(1, 1, seq, 0)
        items.append(expect(c, "MISSION_ITEM", cond=lambda m, s=seq: m.seq == s))
    c.mav.mission_ack_send(1, 1, 0, 0)
    return items


@pytest.mark.timeout(60)
def test_mavwp_round_trip(stub, tmp_path):
    lat, lon, alt = stub.home()
    c = gcs(stub.port)
    M = mavutil.mavlink
    src = mavwp.MAVWPLoader(target_system=1, target_component=1)
    src.add(M.MAVLink_mission_item_message(1, 1, 0, 0, 16, 1, 1, 0, 0, 0, 0, lat, lon, alt, 0))
    for i, (dlat, dlon) in enumerate(((1e-4, 1e-4), (2e-4, -1e-4)), start=1):
        src.add(M.MAVLink_mission_item_message(
            1, 1, i, 3, 16, 0, 1, 2.0, 3.0, 0, 0, lat + dlat, lon + dlon, 20.0, 0))
    assert upload(c, [src.wp(i) for i in range(src.count())]) == M.MAV_MISSION_ACCEPTED
    got = download(c)
    loader = mavwp.MAVWPLoader(target_system=1, target_component=1)
    for m in got:
        loader.add(m)
    path = tmp_path / "round.txt"
    loader.save(str(path))
    again = mavwp.MAVWPLoader()
    assert again.load(str(path)) == 3
    assert path.read_text().startswith("QGC WPL 110")
    for i in range(3):
        a, b = src.wp(i), again.wp(i)
        assert (a.command, a.frame) == (b.command, b.frame)
        # MISSION_ITEM carries float32 degrees: about 1e-5 degrees of resolution.
        assert b.x == pytest.approx(a.x, abs=2e-5)
        assert b.y == pytest.approx(a.y, abs=2e-5)
        assert b.z == pytest.approx(a.z)
        if i:
            assert (b.param1, b.param2) == (2.0, 3.0)
