"""pymavlink, imported once with MAVLink 2 selected.

pymavlink chooses the wire protocol from the `MAVLINK20` environment variable when
`mavutil` is first imported, so every vehicle_io module imports `mavutil` from here.
If someone imported `mavutil` earlier without it, the dialect is reloaded as MAVLink 2.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402  (must follow the environment variable)

if not mavutil.mavlink.WIRE_PROTOCOL_VERSION.startswith("2"):
    mavutil.set_dialect(mavutil.current_dialect)

mavlink = mavutil.mavlink


def drop_partial_frame(mav) -> int:
    """Forget an unfinished frame in a pymavlink parser; returns the bytes dropped.

    Over UDP every datagram holds whole frames, but pymavlink parses datagrams as one
    byte stream: a truncated frame (or a forged header announcing 255 bytes) would wait
    for, and then swallow, the genuine messages of the next datagrams. Calling this
    before each datagram makes each one stand alone.
    """
    left = len(mav.buf) - mav.buf_index
    if left:
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink.HEADER_LEN_V1 + 2  # pymavlink's initial state
        mav.total_receive_errors += 1
    return left


def enum_name(enum: str, value: int) -> str:
    """The MAVLink name of an enum value, e.g. enum_name("MAV_RESULT", 4) -> "MAV_RESULT_FAILED"."""
    entry = mavlink.enums.get(enum, {}).get(value)
    return entry.name if entry is not None else f"{enum}({value})"


__all__ = ["drop_partial_frame", "enum_name", "mavlink", "mavutil"]
