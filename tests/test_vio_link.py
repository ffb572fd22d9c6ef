"""Connection URLs and the no-vehicle timeout (no stub needed)."""

from __future__ import annotations

import socket

import pytest

from vehicle_io.client import Vehicle
from vehicle_io.errors import LinkURLError, NoHeartbeatError, WrongSystemIdError
from vehicle_io.link import parse_url

pytestmark = pytest.mark.stub


@pytest.mark.parametrize(
    "url, scheme, device",
    [
        ("udpout:127.0.0.1:14550", "udpout", "udpout:127.0.0.1:14550"),
        ("udpin:0.0.0.0:14550", "udpin", "udpin:0.0.0.0:14550"),
        ("tcp:localhost:5760", "tcp", "tcp:localhost:5760"),
        ("tcpin:127.0.0.1:5760", "tcpin", "tcpin:127.0.0.1:5760"),
        ("/dev/ttyUSB0", "serial", "/dev/ttyUSB0"),
        ("/dev/ttyACM0:57600", "serial", "/dev/ttyACM0"),
        ("serial:/dev/ttyS1:921600", "serial", "/dev/ttyS1"),
        ("COM3", "serial", "COM3"),
    ],
)
def test_parse_url(url, scheme, device):
    u = parse_url(url)
    assert (u.scheme, u.device) == (scheme, device)


def test_parse_baud():
    assert parse_url("/dev/ttyACM0:57600").baud == 57600
    assert parse_url("/dev/ttyACM0").baud == 115200


@pytest.mark.parametrize(
    "url, message",
    [
        ("", "empty"),
        ("udpout:127.0.0.1", "udpout:HOST:PORT"),
        ("udpout:127.0.0.1:0", "not in 1..65535"),
        ("udpout:127.0.0.1:70000", "not in 1..65535"),
        ("tcp::5760", "tcp:HOST:PORT"),
        ("http://example.com", "unknown form"),
        ("mission.tlog", "unknown form"),
    ],
)
def test_bad_urls(url, message):
    with pytest.raises(LinkURLError, match=message):
        parse_url(url)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.timeout(20)
def test_no_vehicle_times_out_with_a_clear_error():
    port = _free_udp_port()
    url = f"udpout:127.0.0.1:{port}"
    with pytest.raises(NoHeartbeatError) as e:
        Vehicle.connect(url, target_system=3, timeout=1.0)
    assert not isinstance(e.value, WrongSystemIdError)
    assert str(e.value) == f"no heartbeat from system 3 on {url} within 1 s"
    assert "\n" not in str(e.value)
