"""Free UDP ports on the loopback interface, for links a program is about to open.

A port is free when it is found, not when it is used: another program's socket may take
it in between. The kernel hands every socket that sends before binding (a `udpout` link,
a ground station, a client) a port of its ephemeral range, so a port found there by
binding port 0 and letting go is the very kind it hands out next, and with many links
opening at once (a team of planners, tests side by side) a planner's bind then failed
with "Address already in use". So the ports are drawn at random from below that range,
where the kernel gives out none by itself.
"""

from __future__ import annotations

import random
import socket
from pathlib import Path

# The lowest port drawn: above the well-known and most registered services' ports.
LOWEST = 10_000
_RANGE_FILE = Path("/proc/sys/net/ipv4/ip_local_port_range")


def ephemeral_range() -> tuple[int, int]:
    """The kernel's ephemeral port range (Linux's default where it cannot be read)."""
    try:
        lo, hi = map(int, _RANGE_FILE.read_text().split())
        return lo, hi
    except (OSError, ValueError):
        return 32768, 60999


def free_udp_ports(count: int, consecutive: bool = False) -> list[int]:
    """`count` distinct ports on 127.0.0.1 that are free now (and consecutive, if asked),
    below the ephemeral range where it leaves room, else inside it."""
    ephemeral = ephemeral_range()
    lo, hi = LOWEST, ephemeral[0] - 1
    if hi - lo < 100 * count:  # a kernel that gives out (nearly) every port itself
        lo, hi = ephemeral
    draw = random.Random()  # seeded from the OS: two programs do not draw alike
    for _ in range(200):
        if consecutive:
            base = draw.randint(lo, hi - count + 1)
            ports = list(range(base, base + count))
        else:
            ports = draw.sample(range(lo, hi + 1), count)
        socks: list[socket.socket] = []
        try:
            for p in ports:
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", p))
            return ports
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError(f"no {count} free UDP ports found")
