"""The fleet runner: N stub vehicles in one process, one selector loop, one clock.

Simulated time advances in fixed physics steps, `speedup` times faster than wall time;
when the loop falls behind it catches up a bounded number of steps at a time so that the
sockets are still served, and `stats()` says how far simulated time lagged.
"""

from __future__ import annotations

import os
import selectors
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

from sim_stub.simvehicle import SimVehicle

MAX_CATCHUP_STEPS = 20
MAX_IDLE_S = 0.05
DEBUG = bool(os.environ.get("GPHT_STUB_DEBUG"))  # print every received message


@dataclass
class RunStats:
    wall_s: float
    sim_s: float
    steps: int
    max_lag_s: float  # largest simulated-time shortfall seen after catching up

    @property
    def sim_rate(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else 0.0


class Fleet:
    def __init__(self, vehicles: list[SimVehicle], speedup: float, dt: float) -> None:
        self.vehicles = vehicles
        self.speedup = speedup
        self.dt = dt
        self.sim = 0.0
        self.steps = 0
        self.max_lag = 0.0
        self._wall0 = 0.0
        self._wall_end = 0.0

    def run(self, stop: Callable[[], bool], max_wall_s: float | None = None) -> RunStats:
        sel = selectors.DefaultSelector()
        for v in self.vehicles:
            sel.register(v.ep.sock, selectors.EVENT_READ, v)
        self._wall0 = start = time.monotonic()
        try:
            while not stop():
                now = time.monotonic()
                if max_wall_s is not None and now - start >= max_wall_s:
                    break
                target = (now - self._wall0) * self.speedup
                n = 0
                while self.sim + self.dt <= target and n < MAX_CATCHUP_STEPS:
                    for v in self.vehicles:
                        v.step(self.dt)
                    self.sim += self.dt
                    self.steps += 1
                    n += 1
                    # Answer what arrived meanwhile (a mission item request is one round
                    # trip per item) instead of after the whole catch-up batch.
                    for key, _ in sel.select(0):
                        _deliver(key.data, time.monotonic())
                if self.steps > 10:  # the first steps include start-up costs
                    self.max_lag = max(self.max_lag, target - self.sim - self.dt)
                now = time.monotonic()
                due = []
                for v in self.vehicles:
                    v.telemetry(now)
                    v.missions.tick(now)
                    v.ep.flush(now)
                    d = v.ep.next_due()
                    if d is not None:
                        due.append(d)
                        _deliver(v, now)
                wake = self._wall0 + (self.sim + self.dt) / self.speedup
                if due:
                    wake = min(wake, *due)
                timeout = min(max(wake - time.monotonic(), 0.0), MAX_IDLE_S)
                for key, _ in sel.select(timeout):
                    v = key.data
                    _deliver(v, time.monotonic())
        finally:
            sel.close()
            self._wall_end = time.monotonic()
        return self.stats()

    def stats(self) -> RunStats:
        wall = (self._wall_end or time.monotonic()) - self._wall0
        return RunStats(wall, self.sim, self.steps, self.max_lag)


def _deliver(v: SimVehicle, now: float) -> None:
    for m in v.ep.receive(now):
        if DEBUG:
            print(f"rx {v.sysid}: {m}", file=sys.stderr, flush=True)
        try:
            v.handle(m, now)
        except Exception:  # a well-formed message with nonsense fields must not stop us
            v.ep.counters.other_errors += 1
