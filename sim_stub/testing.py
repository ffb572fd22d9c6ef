"""Helpers for tests and benchmarks that run the stub as a real subprocess.

`StubProcess` starts `python -m sim_stub ...` on free loopback ports, waits for its
readiness lines, and stops it by its pid (SIGTERM, then SIGKILL), returning its output.
`Relay` stands between a client and one stub vehicle to stage link faults.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from vehicle_io.ports import free_udp_ports

REPO = Path(__file__).resolve().parent.parent


def ctrl_c_able() -> None:
    """`preexec_fn` for a child a test interrupts with SIGINT: the default disposition,
    unblocked, as a shell gives a command. A child inherits an ignored or blocked SIGINT
    from the test process, and in the full suite an xdist worker was seen passing one on
    (the child then ran to its end through the interrupt)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def free_udp_base(n: int) -> int:
    """A base port with n consecutive free UDP ports on 127.0.0.1."""
    return free_udp_ports(n, consecutive=True)[0]


class Relay:
    """A UDP relay on 127.0.0.1 between one client and one stub vehicle (connect the
    client to `port`): `silent` drops everything both ways, a subclass's `drop` drops
    chosen datagrams from the vehicle, and `inject` sends one to the vehicle as if from
    the client."""

    def __init__(self, vehicle_port: int) -> None:
        self.vehicle = ("127.0.0.1", vehicle_port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.port = self.sock.getsockname()[1]
        self.client: tuple[str, int] | None = None
        self.silent = False
        self.running = True
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def drop(self, data: bytes) -> bool:
        """Whether to drop this datagram from the vehicle (none here)."""
        return False

    def _run(self) -> None:
        while self.running:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (TimeoutError, OSError):
                continue
            if self.silent:
                continue
            if addr != self.vehicle:
                self.client = addr
                self.sock.sendto(data, self.vehicle)
            elif self.client is not None and not self.drop(data):
                self.sock.sendto(data, self.client)

    def inject(self, data: bytes) -> None:
        self.sock.sendto(data, self.vehicle)

    def close(self) -> None:
        self.running = False
        self.thread.join(2)
        self.sock.close()


class StubProcess:
    """A running stub; `lines` collects its stdout as it arrives."""

    def __init__(self, *args: str, vehicles: int = 1, timeout: float = 20.0) -> None:
        self.port = free_udp_base(vehicles)
        cmd = [sys.executable, "-m", "sim_stub", "--vehicles", str(vehicles),
               "--port", str(self.port), *args]
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.proc = subprocess.Popen(
            cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env
        )
        self.lines: list[str] = []
        self._ready = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        if not self._ready.wait(timeout):
            self.stop()
            raise RuntimeError("stub did not become ready:\n" + "".join(self.lines))
        self.vehicles = [ln.split() for ln in self.lines if ln.startswith("vehicle ")]

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line)
            if line.startswith("stub ready"):
                self._ready.set()
        self._ready.set()  # EOF: the process died; let the waiter see it

    def home(self, sysid: int = 1) -> tuple[float, float, float]:
        parts = self.vehicles[sysid - 1]
        i = parts.index("home")
        return float(parts[i + 1]), float(parts[i + 2]), float(parts[i + 3])

    def stop(self, timeout: float = 10.0) -> tuple[int, str]:
        """SIGTERM by pid, SIGKILL if it lingers; returns (exit status, all output)."""
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                os.kill(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        self._reader.join(5)
        return self.proc.returncode, "".join(self.lines)


def leave_upload_open(v, items, received: int = 1, timeout: float = 20.0) -> None:
    """On `v` (a `vehicle_io.client.Vehicle`), what a planner killed mid-upload leaves on
    its vehicle: MISSION_COUNT for `items`, the first `received` of them sent as the
    vehicle asks for them, then silence; returns once it asks for the next one."""
    target = (v.target_system, v.target_component)
    deadline = time.monotonic() + timeout
    asked = False
    count_sent = -1.0
    while time.monotonic() < deadline:
        if not asked and time.monotonic() - count_sent > 1.0:  # lost, or sent too early
            v.link.mav.mission_count_send(*target, len(items), 0)
            count_sent = time.monotonic()
        msg = v.link.recv(0.1)
        if msg is None or msg.get_type() not in ("MISSION_REQUEST", "MISSION_REQUEST_INT"):
            continue
        asked = True
        if msg.seq >= received:
            return
        v.link.mav.send(items[msg.seq].to_msg(*target, current=msg.seq == 0))
    raise TimeoutError(f"the vehicle did not ask for item {received} within {timeout:g} s")
