"""Autopilot personalities: what differs between ArduCopter and PX4 on the wire.

Each personality owns its autopilot id, its flight-mode encoding (HEARTBEAT custom_mode
and DO_SET_MODE parameters), its mission numbering (ArduPilot's item 0 is home), the
message it requests mission items with, and its parameter names. Everything else in
the stub is shared and speaks in the canonical mode names used here.
"""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

# Canonical modes, as the vehicle model knows them.
STABILIZE, ALT_HOLD, AUTO, GUIDED, LOITER, RTL, LAND, TAKEOFF = (
    "STABILIZE", "ALT_HOLD", "AUTO", "GUIDED", "LOITER", "RTL", "LAND", "TAKEOFF",
)
MANUAL, ALTCTL, POSCTL, OFFBOARD = "MANUAL", "ALTCTL", "POSCTL", "OFFBOARD"

# name -> (Params attribute, factor from parameter units to SI units)
ParamMap = dict[str, tuple[str, float]]


@dataclass(frozen=True)
class Personality:
    name: str
    autopilot: int
    first_seq: int  # index of the first flyable mission item
    request_int: bool  # request items with MISSION_REQUEST_INT (else MISSION_REQUEST)
    modes: dict[int, str]  # custom_mode -> canonical mode
    params: ParamMap
    retry_s: float  # wall seconds before the vehicle re-requests a mission item
    partial_writes: bool = False  # handles MISSION_WRITE_PARTIAL_LIST (ArduPilot)

    def custom_mode(self, mode: str) -> int:
        for number, name in self.modes.items():
            if name == mode:
                return number
        raise KeyError(mode)

    def mode_from_command(self, p1: float, p2: float, p3: float) -> str | None:
        """The canonical mode a DO_SET_MODE asks for, or None if unknown."""
        if not int(p1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return None
        if self.autopilot == mavlink.MAV_AUTOPILOT_PX4:
            number = (int(p2) << 16) | (int(p3) << 24)
        else:
            number = int(p2)
        return self.modes.get(number)


def _px4(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


ARDUPILOT = Personality(
    name="ardupilot",
    autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
    first_seq=1,
    request_int=False,
    modes={0: STABILIZE, 2: ALT_HOLD, 3: AUTO, 4: GUIDED, 5: LOITER, 6: RTL, 9: LAND},
    params={
        "WPNAV_SPEED": ("speed", 0.01),
        "WPNAV_ACCEL": ("accel", 0.01),
        "WPNAV_SPEED_UP": ("climb", 0.01),
        "WPNAV_RADIUS": ("acceptance", 0.01),
        "PILOT_TKOFF_ALT": ("takeoff_alt", 0.01),
        "RTL_ALT": ("rtl_alt", 0.01),
    },
    retry_s=1.0,
    partial_writes=True,
)

PX4 = Personality(
    name="px4",
    autopilot=mavlink.MAV_AUTOPILOT_PX4,
    first_seq=0,
    request_int=True,
    modes={
        _px4(1): MANUAL, _px4(2): ALTCTL, _px4(3): POSCTL, _px4(4, 2): TAKEOFF,
        _px4(4, 3): LOITER, _px4(4, 4): AUTO, _px4(4, 5): RTL, _px4(4, 6): LAND,
        _px4(6): OFFBOARD,
    },
    params={
        "MPC_XY_CRUISE": ("speed", 1.0),
        "MPC_ACC_HOR": ("accel", 1.0),
        "MPC_Z_VEL_MAX_UP": ("climb", 1.0),
        "NAV_ACC_RAD": ("acceptance", 1.0),
        "MIS_TAKEOFF_ALT": ("takeoff_alt", 1.0),
        "RTL_RETURN_ALT": ("rtl_alt", 1.0),
    },
    retry_s=0.5,
)

PERSONALITIES = {p.name: p for p in (ARDUPILOT, PX4)}
