"""Free loopback UDP ports: free, distinct, and outside the range the kernel gives out."""

import socket

import pytest

from vehicle_io.ports import ephemeral_range, free_udp_ports

pytestmark = pytest.mark.unit


@pytest.mark.parametrize("consecutive", [False, True])
def test_ports_are_free_distinct_and_below_the_ephemeral_range(consecutive):
    lo, _ = ephemeral_range()
    for _ in range(20):
        ports = free_udp_ports(4, consecutive=consecutive)
        assert len(set(ports)) == 4
        if consecutive:
            assert ports == list(range(ports[0], ports[0] + 4))
        # A port from the ephemeral range, once let go, is what the kernel hands the
        # next socket that sends unbound: a planner binding it later then failed with
        # "Address already in use" while tests ran side by side.
        assert all(p < lo for p in ports), (ports, lo)
        socks = []
        try:
            for p in ports:
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", p))
        finally:
            for s in socks:
                s.close()
