"""MAVLink 2 signing between `vehicle_io` and a signing stub (`gpht stub --signing-key`).

Real processes on 127.0.0.1, each stopped by its pid: the stub, and for the intrusion
test a separate intruder process that sends from its own socket to the vehicle's port.

What a client without the key sees: a signing stub answers only the sender of its last
*accepted* (correctly signed) message, so such a client hears nothing at all and
`Vehicle.connect` raises `NoHeartbeatError`. When the stub sends to a fixed address
(`--out`), a keyless client does hear the signed heartbeats (pymavlink without a key does
not check signatures) but none of its commands is ever acknowledged or obeyed; a client
with the wrong key refuses the vehicle's messages and its error says so.
"""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from planner.scenario import load
from sim_stub.testing import StubProcess, free_udp_base
from vehicle_io.client import Vehicle
from vehicle_io.errors import CommandError, NoHeartbeatError
from vehicle_io.geodesy import GeoFrame
from vehicle_io.mav import mavlink
from vehicle_io.signing import (
    SigningKeyError,
    enable_signing,
    mavlink_timestamp,
    read_key,
)
from vehicle_io.telemetry import ArmedChanged, ModeChanged

pytestmark = pytest.mark.stub

REPO = Path(__file__).resolve().parent.parent
CONFIG = REPO / "missions" / "paper.toml"
ALT = 20.0
KEY_HEX = "3f" * 8 + "a1b2c3d4" * 6  # 64 hex characters; a test key, not a secret
OTHER_KEY = bytes(range(100, 132))
LEGIT_IDS = (250, 191)  # vehicle_io's default ground-station ids


# --- key files -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def key_file(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("key") / "key.hex"
    p.write_text(KEY_HEX + "\n")  # as `openssl rand -hex 32 > key.hex` leaves it
    p.chmod(0o600)
    return p


def test_read_key_accepts_openssl_output(tmp_path):
    p = tmp_path / "k.hex"
    p.write_text(f"  {KEY_HEX.upper()}\r\n\n")
    assert read_key(p) == bytes.fromhex(KEY_HEX)


@pytest.mark.parametrize(
    "content",
    [KEY_HEX[:-2], KEY_HEX + "00", KEY_HEX[:-1] + "g", KEY_HEX[:32] + " " + KEY_HEX[32:],
     "0" * 64, "", "\xff\xfe" + KEY_HEX],
)  # fmt: skip
def test_read_key_rejects_bad_files_without_echoing_them(tmp_path, content):
    p = tmp_path / "k.hex"
    p.write_bytes(content.encode("latin-1"))
    with pytest.raises(SigningKeyError) as e:
        read_key(p)
    msg = str(e.value)
    assert msg.startswith(f"signing key file {p}: ") and "\n" not in msg
    assert KEY_HEX[:16] not in msg.lower() and "0" * 16 not in msg


def test_read_key_missing_file(tmp_path):
    with pytest.raises(SigningKeyError, match="no such file"):
        read_key(tmp_path / "absent.hex")


def test_forged_future_timestamp_cannot_lock_out_the_legitimate_stream():
    """pymavlink records a stream's timestamp before checking the hash; the guard checks
    the hash first, so a forged packet with the legitimate ids and a huge timestamp does
    not make the next genuine packet look replayed."""

    class Sink:
        def __init__(self) -> None:
            self.out: list[bytes] = []

        def write(self, b: bytes) -> None:
            self.out.append(bytes(b))

    key = bytes.fromhex(KEY_HEX)
    rx = mavlink.MAVLink(Sink(), 1, 1)
    rx.robust_parsing = True
    guard = enable_signing(rx, key)
    forger, legit = Sink(), Sink()
    f = mavlink.MAVLink(forger, *LEGIT_IDS)
    enable_signing(f, OTHER_KEY, link_id=0, initial_timestamp=2**48 - 100)
    g = mavlink.MAVLink(legit, *LEGIT_IDS)
    enable_signing(g, key, link_id=0)
    f.heartbeat_send(6, 8, 0, 0, 0)
    g.heartbeat_send(6, 8, 0, 0, 0)
    g.heartbeat_send(6, 8, 0, 0, 0)
    kinds = [m.get_type() for b in forger.out + legit.out for m in rx.parse_buffer(b) or []]
    assert kinds == ["BAD_DATA", "HEARTBEAT", "HEARTBEAT"]
    assert (guard.stats.bad_signature, guard.stats.replayed) == (1, 0)
    kinds = [m.get_type() for m in rx.parse_buffer(legit.out[0]) or []]  # a replay
    assert kinds == ["BAD_DATA"] and guard.stats.replayed == 1


# --- helpers ---------------------------------------------------------------------------------


def _counters(output: str, sysid: int = 1) -> dict[str, int]:
    line = next(ln for ln in output.splitlines() if ln.startswith(f"vehicle {sysid} link"))
    return {k: int(v) for k, v in (kv.split("=") for kv in line.split()[3:])}


def _stub(key_file: Path, *extra: str) -> StubProcess:
    return StubProcess("--signing-key", str(key_file), "--config", str(CONFIG),
                       "--speedup", "5", *extra)  # fmt: skip


class Capture:
    """Wraps a link's write: what an eavesdropper on the radio would record."""

    def __init__(self, v: Vehicle) -> None:
        self.packets: list[bytes] = []
        conn = v.link.conn
        original = conn.write

        def write(buf) -> None:
            self.packets.append(bytes(buf))
            original(buf)

        conn.write = write  # pymavlink's encoder writes through conn.write


class Encoder:
    """Packs messages into datagrams; unsigned, or signed with `key`."""

    def __init__(self, key: bytes | None = None, ts: int | None = None, link_id: int = 0):
        self.out: list[bytes] = []
        self.mav = mavlink.MAVLink(self, *LEGIT_IDS)  # impersonating the ground station
        if key is not None:
            enable_signing(self.mav, key, link_id=link_id, initial_timestamp=ts)

    def write(self, b: bytes) -> None:
        self.out.append(bytes(b))

    def attack(self) -> list[bytes]:
        """MISSION_CLEAR_ALL, a forced DISARM, DO_SET_MODE(LAND) and SET_MODE(RTL)."""
        m = self.mav
        m.mission_clear_all_send(1, 1, mavlink.MAV_MISSION_TYPE_MISSION)
        m.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196,
                            0, 0, 0, 0, 0)  # fmt: skip
        m.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 9, 0, 0, 0, 0, 0)
        m.set_mode_send(1, 1, 6)
        return self.out


INTRUDER = r"""
import socket, sys, time
port, path, rounds = int(sys.argv[1]), sys.argv[2], int(sys.argv[3])
packets = [bytes.fromhex(line) for line in open(path).read().split()]
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind(("127.0.0.1", 0))
s.settimeout(0.002)
got = 0
for _ in range(rounds):
    for p in packets:
        s.sendto(p, ("127.0.0.1", port))
        try:
            while True:
                s.recvfrom(65535); got += 1
        except (TimeoutError, OSError):
            pass
end = time.monotonic() + 1.0  # would the vehicle now talk to us?
while time.monotonic() < end:
    try:
        s.recvfrom(65535); got += 1
    except (TimeoutError, OSError):
        pass
print("received", got, flush=True)
"""


# --- the tests with processes ---------------------------------------------------------------


@pytest.mark.timeout(60)
def test_signed_client_flies_a_signing_stub(key_file):
    s = _stub(key_file)
    try:
        assert s.lines[0].rstrip().endswith(" signed")
        v = Vehicle.connect(f"udpout:127.0.0.1:{s.port}", 1, 10, "FIELD",
                            signing_key=read_key(key_file))  # fmt: skip
        geo = GeoFrame.from_scenario(load(CONFIG))
        v.takeoff(ALT)
        assert v.telemetry.armed and v.telemetry.position.rel_alt >= ALT - 1.0
        items = v.waypoint_mission(geo.waypoints([(0.3, 0.3), (0.6, 0.5)], ALT), 1.0)
        assert v.upload_mission(items) == len(items)
        assert v.download_mission()[1:] == items[1:]  # ArduPilot: item 0 is its home
        v.start_mission()
        assert v.telemetry.mode_role == "mission"
        assert v.link.signature_stats.total == 0  # every vehicle message was signed
        v.close()
    finally:
        code, out = s.stop()
    assert code == 0
    c = _counters(out)
    assert c["unsigned"] == c["bad_signature"] == c["replayed"] == 0
    assert c["rx_messages"] > 20
    assert KEY_HEX not in out.lower()


@pytest.mark.timeout(60)
def test_clients_without_the_key_hear_nothing_and_change_nothing(key_file):
    s = _stub(key_file)
    try:
        url = f"udpout:127.0.0.1:{s.port}"
        with pytest.raises(NoHeartbeatError, match="no heartbeat from system 1"):
            Vehicle.connect(url, 1, 1.0)
        with pytest.raises(NoHeartbeatError, match="no heartbeat from system 1"):
            Vehicle.connect(url, 1, 1.0, signing_key=OTHER_KEY)
        # Raw commands (GUIDED, forced arm) from both: none may take effect.
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            for enc in (Encoder(), Encoder(OTHER_KEY)):
                m = enc.mav
                m.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0)
                m.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 21196,
                                    0, 0, 0, 0, 0)  # fmt: skip
                for p in enc.out:
                    sock.sendto(p, ("127.0.0.1", s.port))
        time.sleep(0.3)
        v = Vehicle.connect(url, 1, 10, signing_key=read_key(key_file))
        v.poll(1.5)
        assert v.telemetry.armed is False and v.telemetry.mode == "STABILIZE"
        v.close()
    finally:
        code, out = s.stop()
    c = _counters(out)
    assert c["unsigned"] >= 2 and c["bad_signature"] >= 2
    assert c["rejected_commands"] == 0  # refused before any handler saw them


@pytest.mark.timeout(60)
def test_client_refuses_a_vehicle_signed_with_another_key(key_file):
    listen = free_udp_base(1)
    s = _stub(key_file, "--out", f"udp:127.0.0.1:{listen}")
    try:
        with pytest.raises(NoHeartbeatError) as e:
            Vehicle.connect(f"udpin:127.0.0.1:{listen}", 1, 2.0, signing_key=OTHER_KEY)
        assert "wrongly signed" in str(e.value) and "signing key" in str(e.value)
        # Without a key it hears the (signed) vehicle, but is never obeyed.
        v = Vehicle.connect(f"udpin:127.0.0.1:{listen}", 1, 5.0, rates_hz={})
        with pytest.raises(CommandError) as ce:
            v.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196, timeout=0.3, retries=2)
        assert ce.value.result is None  # no COMMAND_ACK at all
        v.poll(1.2)
        assert v.telemetry.armed is False
        v.close()
    finally:
        code, out = s.stop()
    assert _counters(out)["unsigned"] >= 3


@pytest.mark.timeout(90)
def test_intruder_cannot_clear_disarm_or_switch_mode(key_file, tmp_path):
    """Unsigned, wrongly signed (one with a far-future timestamp on the legitimate
    stream) and replayed captured packets: all refused and counted; mission, arming and
    mode unchanged; the stub keeps answering the legitimate client, not the intruder."""
    s = _stub(key_file)
    try:
        key = read_key(key_file)
        v = Vehicle.connect(f"udpout:127.0.0.1:{s.port}", 1, 10, "FIELD", signing_key=key)
        cap = Capture(v)
        # Legitimate traffic an eavesdropper records: clear, GUIDED, arm, disarm.
        v.clear_mission()
        v.wait_ready(30)
        v.set_mode("guided")
        # Ready to fly in GUIDED, as a ground station shows it: a SYS_STATUS sent since the
        # mode changed says the pre-arm checks pass. Then no legitimate command is refused,
        # and every refusal the stub counts would be the intruder's.
        before = v.telemetry.messages.get("SYS_STATUS")
        v.wait_until(lambda t: t.messages.get("SYS_STATUS") is not before and t.prearm_ok,
                     20, "pre-arm checks passing in GUIDED")
        v.arm()
        v.disarm()
        v.wait_until(lambda t: t.armed is False, 5, "disarmed")
        captured = list(cap.packets)
        geo = GeoFrame.from_scenario(load(CONFIG))
        v.takeoff(ALT)
        xy = [(0.1, 0.1), (0.9, 0.1), (0.9, 0.9), (0.1, 0.9), (0.1, 0.1)]
        items = v.waypoint_mission(geo.waypoints(xy, ALT), 1.0)
        v.upload_mission(items)
        v.start_mission()
        mode = v.telemetry.mode
        assert v.telemetry.armed and v.telemetry.mode_role == "mission"
        v.poll(0)  # take the events of the legitimate set-up out of the way

        unsigned = Encoder().attack()
        wrong = Encoder(OTHER_KEY).attack()
        future = Encoder(OTHER_KEY, ts=2**48 - 1000).attack()  # poisoning attempt
        # Signed with the key on the legitimate stream but older than its last packet, as
        # anything recorded from it is. (Newer would be a fresh message: the timestamp is a
        # counter, not a clock, once a stream is known.)
        old = Encoder(key, ts=_timestamp(captured[0]) - 1000).attack()
        stale = Encoder(key, ts=mavlink_timestamp(time.time() - 120), link_id=7).attack()
        wanted = {"MISSION_CLEAR_ALL", "COMMAND_LONG"}
        replays = [p for p in captured if _kind(p) in wanted]
        assert len(replays) >= 5
        plan = unsigned + wrong + future + replays + old + stale
        path = tmp_path / "packets.hex"
        path.write_text("\n".join(p.hex() for p in plan))
        rounds = 3
        intruder = subprocess.Popen(
            [sys.executable, "-c", INTRUDER, str(s.port), str(path), str(rounds)],
            stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )  # fmt: skip
        events = []
        try:
            deadline = time.monotonic() + 20
            while intruder.poll() is None and time.monotonic() < deadline:
                events += v.poll(0.1)
            out_intruder = intruder.communicate(timeout=5)[0]
        finally:
            if intruder.poll() is None:
                intruder.kill()
                intruder.wait()
        assert out_intruder.split() == ["received", "0"]  # the link was not stolen
        events += v.poll(1.5)
        assert not [e for e in events if isinstance(e, ArmedChanged | ModeChanged)]
        assert v.telemetry.armed is True and v.telemetry.mode == mode
        assert v.telemetry.heartbeat_age() < 2.0  # the stub still talks to us
        down = v.download_mission()  # our signed stream was not locked out either
        assert down[1:] == items[1:]
        assert all(math.isfinite(it.alt) for it in down)
        v.close()
    finally:
        code, out = s.stop()
    assert code == 0
    c = _counters(out)
    assert c["unsigned"] == rounds * len(unsigned)
    assert c["bad_signature"] == rounds * (len(wrong) + len(future))
    # `stale` is a new stream (link id 7) two minutes behind the stub's clock.
    assert c["replayed"] == rounds * (len(replays) + len(stale) + len(old))
    assert c["rejected_commands"] == 0 and c["rejected_mission"] == 0
    assert KEY_HEX not in out.lower()


def _timestamp(packet: bytes) -> int:
    """The 48-bit signing timestamp of a signed packet (before the 6-byte hash)."""
    return int.from_bytes(packet[-12:-6], "little")


def _kind(packet: bytes) -> str:
    m = mavlink.MAVLink(None)
    m.robust_parsing = True
    msgs = m.parse_buffer(packet) or []
    return msgs[0].get_type() if msgs else ""


@pytest.mark.timeout(30)
def test_stub_refuses_a_bad_key_file_in_one_line(tmp_path):
    bad = tmp_path / "bad.hex"
    bad.write_text("not a key\n")
    port = free_udp_base(1)
    for path in (bad, tmp_path / "absent.hex"):
        r = subprocess.run([sys.executable, "-m", "sim_stub", "--port", str(port),
                            "--signing-key", str(path), "--duration", "1"],
                           cwd=REPO, capture_output=True, text=True, timeout=20)  # fmt: skip
        assert r.returncode == 2
        assert r.stderr.strip().count("\n") == 0 and str(path) in r.stderr
        assert "Traceback" not in r.stderr and "not a key" not in r.stderr


def test_timestamps_keep_up_with_the_clock_for_a_restarted_receiver():
    """A receiver that restarted (a rebooted vehicle) refuses a new stream more than a
    minute behind its clock; a long session must therefore not lag the wall clock."""
    out: list[bytes] = []

    class Sink:
        def write(self, b: bytes) -> None:
            out.append(bytes(b))

    key = bytes.fromhex(KEY_HEX)
    tx = mavlink.MAVLink(Sink(), *LEGIT_IDS)
    guard = enable_signing(tx, key, initial_timestamp=mavlink_timestamp(time.time() - 300))
    tx.heartbeat_send(6, 8, 0, 0, 0)  # five minutes behind
    guard.keep_up_with_clock()
    tx.heartbeat_send(6, 8, 0, 0, 0)
    rx = mavlink.MAVLink(None, 1, 1)
    rx.robust_parsing = True
    enable_signing(rx, key)  # just started: its clock is now
    assert [m.get_type() for b in out for m in rx.parse_buffer(b) or []] == [
        "BAD_DATA", "HEARTBEAT"]  # fmt: skip
