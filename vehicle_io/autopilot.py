"""Autopilot conventions: what differs between ArduPilot and PX4 on the wire.

The planner asks for flight modes by role ("mission", "guided", "rtl", "land", ...);
`Autopilot` turns a role into that firmware's DO_SET_MODE parameters and decodes
HEARTBEAT modes back to names. Mode tables come from pymavlink (`mode_mapping_acm`,
`px4_map`, `interpret_px4_mode`) rather than being copied here.

Facts encoded (see /work/shared/mavlink-notes.md):
- ArduPilot: mission item 0 is home; it requests items with MISSION_REQUEST; take-off is
  GUIDED, arm, NAV_TAKEOFF with param7 = altitude; the mission is started with
  MISSION_START (as QGroundControl and MAVProxy do).
- PX4: item 0 is the first real item; the take-off altitude is the MIS_TAKEOFF_ALT
  parameter and NAV_TAKEOFF carries no altitude; the mission starts by switching to
  AUTO.MISSION (as MAVSDK does).
- ArduPilot handles MISSION_WRITE_PARTIAL_LIST; PX4 does not.
- Parameters: ArduPilot carries an integer parameter's value as a float (MAVLink's
  C-cast encoding, any PARAM_SET type accepted); PX4 carries the int32's bytes in the
  float field (bytewise encoding) and ignores a PARAM_SET whose type is not the
  parameter's own.
- Geofence (a FENCE mission, see fence.py): ArduPilot checks it only with FENCE_ENABLE
  = 1 and FENCE_TYPE bit 4 ("Inclusion/Exclusion Circles+Polygons" in AC_Fence.cpp; bit
  1 is the altitude ceiling, 2 the circle around home, 8 the floor), and acts by
  FENCE_ACTION (0 report only, 1 RTL or land, 2 land). PX4 checks an uploaded fence
  whenever GF_ACTION is not 0 (None) and acts by it (1 warning, 2 hold, 3 return,
  5 land; geofence_params.c). `enable_fence` defaults to the return on both.
- Anything that is not ArduPilot is treated like PX4, as MAVSDK does.
"""

from __future__ import annotations

from dataclasses import dataclass

from .mav import mavlink, mavutil

ROLES = ("mission", "guided", "hold", "rtl", "land", "takeoff")


@dataclass(frozen=True)
class Autopilot:
    """One firmware family's conventions; use `ARDUPILOT`, `PX4` or `from_heartbeat`."""

    name: str
    mav_autopilot: int
    home_is_item0: bool
    # role -> native mode name (ArduCopter names, or PX4 names as pymavlink spells them)
    modes: dict[str, str]
    takeoff_alt_param: str | None  # PX4 reads the take-off altitude from a parameter
    starts_with_mission_start: bool
    # ArduPilot accepts DO_SET_MODE only in GUIDED before an arm-and-takeoff
    takeoff_mode: str | None
    # MISSION_WRITE_PARTIAL_LIST: ArduPilot handles it (GCS_MAVLink's mission protocol);
    # PX4's mavlink_mission does not, so it always gets whole missions.
    partial_writes: bool = False
    # Integer parameters' values as the int32's bytes in PARAM_SET/PARAM_VALUE's float
    # (PX4) rather than converted to a float (ArduPilot).
    param_bytewise: bool = False
    # Geofence parameters: the switch (None: a fence is checked once uploaded), the
    # FENCE_TYPE-like bitmask and the bit that turns the uploaded polygons and circles
    # on, and the action parameter with its value for each role.
    fence_enable_param: str | None = None
    fence_type_param: str | None = None
    fence_type_bit: int = 0
    # The bit of the circle round home (FENCE_RADIUS) in that bitmask: a stock copter
    # has it set with its fences off, and switching them on must not bring it along.
    fence_circle_bit: int = 0
    fence_action_param: str = ""
    fence_actions: dict[str, int] | None = None
    # ArduCopter keeps a waypoint's delay alone (param1, whole seconds) of its four params
    # (AP_Mission packs an item in 15 bytes): a downloaded waypoint has param2..4 at 0.
    waypoint_keeps_delay_only: bool = False

    @staticmethod
    def from_heartbeat(autopilot: int) -> Autopilot:
        """Conventions for HEARTBEAT.autopilot (3 ArduPilot, anything else PX4)."""
        return ARDUPILOT if autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA else PX4

    def mode_name(self, role: str) -> str:
        if role not in self.modes:
            raise KeyError(f"{self.name} has no mode for role {role!r} (roles: {', '.join(ROLES)})")
        return self.modes[role]

    def set_mode_params(self, role: str, armed: bool) -> tuple[float, float, float]:
        """param1..3 of MAV_CMD_DO_SET_MODE for a role, as MAVSDK sends them."""
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        name = self.mode_name(role)
        if self.mav_autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
            number = {v: k for k, v in mavutil.mode_mapping_acm.items()}[name]
            return float(base), float(number), 0.0
        _, main, sub = mavutil.px4_map[name]
        return float(base), float(main), float(sub)

    def decode_mode(self, base_mode: int, custom_mode: int) -> str:
        """The native mode name of a HEARTBEAT, or "UNKNOWN"."""
        if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return "UNKNOWN"
        if self.mav_autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
            return mavutil.mode_mapping_acm.get(custom_mode, "UNKNOWN")
        return mavutil.interpret_px4_mode(base_mode, custom_mode)

    def role_of(self, mode: str) -> str | None:
        """The role a native mode name plays, e.g. "AUTO" -> "mission" on ArduPilot."""
        for role, name in self.modes.items():
            if name == mode:
                return role
        return None


ARDUPILOT = Autopilot(
    name="ArduPilot",
    mav_autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
    home_is_item0=True,
    modes={
        "mission": "AUTO",
        "guided": "GUIDED",
        "hold": "LOITER",
        "rtl": "RTL",
        "land": "LAND",
        "takeoff": "GUIDED",
    },
    takeoff_alt_param=None,
    waypoint_keeps_delay_only=True,
    starts_with_mission_start=True,
    takeoff_mode="guided",
    partial_writes=True,
    fence_enable_param="FENCE_ENABLE",
    fence_type_param="FENCE_TYPE",
    fence_type_bit=4,  # AC_FENCE_TYPE_POLYGON: the uploaded polygons and circles
    fence_circle_bit=2,  # AC_FENCE_TYPE_CIRCLE: FENCE_RADIUS (150 m) about home
    fence_action_param="FENCE_ACTION",
    fence_actions={"report": 0, "rtl": 1, "land": 2},  # 1: "RTL or Land"
)

PX4 = Autopilot(
    name="PX4",
    mav_autopilot=mavlink.MAV_AUTOPILOT_PX4,
    home_is_item0=False,
    modes={
        "mission": "MISSION",
        "guided": "LOITER",  # PX4's closest analogue to GUIDED for a GCS is AUTO.LOITER
        "hold": "LOITER",
        "rtl": "RTL",
        "land": "LAND",
        "takeoff": "TAKEOFF",
    },
    takeoff_alt_param="MIS_TAKEOFF_ALT",
    starts_with_mission_start=False,
    takeoff_mode=None,
    param_bytewise=True,
    fence_action_param="GF_ACTION",
    # 1 is "Warning": PX4 reports the breach and flies on (0 would not check at all)
    fence_actions={"report": 1, "hold": 2, "rtl": 3, "land": 5},
)
