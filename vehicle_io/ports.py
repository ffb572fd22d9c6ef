"""Free UDP ports on the loopback interface, for links a program is about to open."""

from __future__ import annotations

import socket


def free_udp_ports(count: int, consecutive: bool = False) -> list[int]:
    """Ports on 127.0.0.1 that are free now (and consecutive, if asked)."""
    for _ in range(200):
        socks: list[socket.socket] = []
        try:
            first = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            first.bind(("127.0.0.1", 0))
            socks.append(first)
            base = first.getsockname()[1]
            for k in range(1, count):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                s.bind(("127.0.0.1", base + k if consecutive else 0))
                socks.append(s)
            return [s.getsockname()[1] for s in socks]
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError(f"no {count} free UDP ports found")

