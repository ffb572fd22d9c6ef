"""Autopilot personalities: what differs between ArduCopter and PX4 on the wire.

Each personality owns its autopilot id, its flight-mode encoding (HEARTBEAT custom_mode
and DO_SET_MODE parameters), its mission numbering (ArduPilot's item 0 is home), the
message it requests mission items with, its parameter names, and the facts measured on
SITL that the rest of the stub acts on (docs/sitl-behaviours.md): whether it streams
unasked, how it refuses to arm, its status texts, its reboot rule and its mission
protocol, and its geofence rules (`FenceRules`, from the autopilots' sources).
Everything else in the stub is shared and speaks in the canonical mode names used here.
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

M = mavlink
# ArduCopter's REQUEST_DATA_STREAM groups (its SRn_ streams) for the messages the stub
# sends, from GCS_MAVLink_Parameters.cpp (FENCE_STATUS only while the fence is
# enabled); EXTENDED_SYS_STATE and HOME_POSITION are in
# none, only SET_MESSAGE_INTERVAL starts them.
ARDUPILOT_DATA_STREAMS: dict[int, tuple[int, ...]] = {
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (
        M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_MISSION_CURRENT,
        M.MAVLINK_MSG_ID_GPS_RAW_INT, M.MAVLINK_MSG_ID_FENCE_STATUS,
    ),
    M.MAV_DATA_STREAM_POSITION: (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,),
    M.MAV_DATA_STREAM_EXTRA1: (M.MAVLINK_MSG_ID_ATTITUDE,),
    M.MAV_DATA_STREAM_EXTRA3: (M.MAVLINK_MSG_ID_SYSTEM_TIME, M.MAVLINK_MSG_ID_BATTERY_STATUS),
}


@dataclass(frozen=True)
class Texts:
    """STATUSTEXTs of events, as each autopilot words them (None: it says nothing)."""

    armed: str
    auto_disarmed: str  # armed on the ground without taking off for AUTO_DISARM_S
    landed: str  # disarmed after touching down
    mission_done: str | None
    reached: str | None  # "{seq}" is the item reached


@dataclass(frozen=True)
class FenceRules:
    """How an autopilot treats an uploaded geofence (sim_stub.geofence) and a breach.

    ArduCopter (AC_Fence.cpp, ArduCopter/fence.cpp, GCS_Fence.cpp): checked with
    FENCE_ENABLE = 1 and bit 4 of FENCE_TYPE; a new breach sends FENCE_STATUS and the
    NOTICE "Polygon fence breached" (AC_Fence::print_fence_message; the uploaded
    polygons and circles are all its "Polygon" fence), leaving it "Fence breach
    cleared"; with bit 2 it also keeps within FENCE_RADIUS of home ("Circle fence
    breached"), a default that FENCE_ENABLE = 1 alone switches on; FENCE_ACTION
    picks the mode, with ArduCopter's fallbacks for the modes the stub lacks (SmartRTL
    falls back to RTL, Brake to LAND), and more than 100 m outside it lands.
    PX4 (navigator geofence, commander geofenceCheck.cpp and the failsafe framework):
    checked while GF_ACTION is not 0; a breach sends the critical texts "Geofence:
    approaching or outside geofence" and "Failsafe activated", and no FENCE_STATUS;
    flight termination (GF_ACTION 4) is not simulated, so it is refused.
    """

    params: dict[str, tuple[int, frozenset[int]]]  # name -> (default, accepted values)
    action_param: str
    actions: dict[int, str]  # action value -> canonical mode; absent: report only
    breached_texts: tuple[str, ...]
    severity: int
    cleared_text: str | None = None
    enable_param: str | None = None
    type_param: str | None = None
    type_bit: int = 0
    sends_status: bool = False  # FENCE_STATUS on a breach and in its stream
    validates_whole: bool = False  # ArduPilot judges the whole fence once it is in
    give_up_m: float | None = None  # this far outside, land whatever the action
    # ArduCopter's circle round home: its FENCE_TYPE bit, radius parameter and text
    circle_bit: int = 0
    radius_param: str | None = None
    circle_text: str = ""
    bytewise: bool = False  # integer PARAM_VALUEs carry the int32's bytes (PX4)


ARDUPILOT_FENCE = FenceRules(
    params={
        "FENCE_ENABLE": (0, frozenset({0, 1})),
        "FENCE_TYPE": (7, frozenset(range(16))),  # Copter's default: alt max, circle, polygon
        "FENCE_ACTION": (1, frozenset(range(6))),
        "FENCE_RADIUS": (150, frozenset(range(30, 10_001))),  # m (AC_FENCE_CIRCLE_RADIUS)
    },
    action_param="FENCE_ACTION",
    # 1 RTL or Land, 2 Always Land, 3 SmartRTL or RTL or Land, 4 Brake or Land,
    # 5 SmartRTL or Land
    actions={1: RTL, 2: LAND, 3: RTL, 4: LAND, 5: LAND},
    breached_texts=("Polygon fence breached",),
    severity=mavlink.MAV_SEVERITY_NOTICE,
    cleared_text="Fence breach cleared",
    enable_param="FENCE_ENABLE",
    type_param="FENCE_TYPE",
    type_bit=4,
    sends_status=True,
    validates_whole=True,
    give_up_m=100.0,  # AC_FENCE_GIVE_UP_DISTANCE
    circle_bit=2,  # AC_FENCE_TYPE_CIRCLE
    radius_param="FENCE_RADIUS",
    circle_text="Circle fence breached",
)

PX4_FENCE = FenceRules(
    params={"GF_ACTION": (2, frozenset({0, 1, 2, 3, 5}))},  # 2 (Hold) is PX4's default
    action_param="GF_ACTION",
    actions={2: LOITER, 3: RTL, 5: LAND},  # 1 Warning: report only
    breached_texts=("Geofence: approaching or outside geofence", "Failsafe activated"),
    severity=mavlink.MAV_SEVERITY_CRITICAL,
    bytewise=True,
)


@dataclass(frozen=True)
class Personality:
    name: str
    autopilot: int
    first_seq: int  # index of the first flyable mission item
    request_int: bool  # request items with MISSION_REQUEST_INT (else MISSION_REQUEST)
    modes: dict[int, str]  # custom_mode -> canonical mode
    params: ParamMap
    retry_s: float  # wall seconds before the vehicle re-requests a mission item
    upload_timeout_s: float  # wall seconds without an item before it gives an upload up
    texts: Texts
    partial_writes: bool = False  # handles MISSION_WRITE_PARTIAL_LIST (ArduPilot)
    # ArduCopter sends only HEARTBEAT (and events) until a link asks for a message with
    # SET_MESSAGE_INTERVAL or REQUEST_DATA_STREAM; PX4 streams its telemetry unasked.
    streams_unasked: bool = True
    data_streams: dict[int, tuple[int, ...]] | None = None  # REQUEST_DATA_STREAM groups
    arm_refused: int = M.MAV_RESULT_FAILED  # the COMMAND_ACK while pre-arm checks fail
    # param6 that lets ArduPilot reboot while armed (GCS_Common.cpp); PX4 never does.
    reboot_when_armed: int | None = None
    # PX4 replaces its mission only once an upload is complete, and starts it at the
    # item flagged current; ArduPilot truncates at MISSION_COUNT, writes each item as it
    # arrives, and ignores the flag.
    atomic_upload: bool = False
    current_flag: bool = False
    set_current_command: bool = True  # PX4 1.16 answers DO_SET_MISSION_CURRENT UNSUPPORTED
    reached_repeats: int = 0  # PX4 repeats the last MISSION_ITEM_REACHED at 1 Hz, 10 times
    fence: FenceRules = ARDUPILOT_FENCE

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
    upload_timeout_s=8.0,
    texts=Texts(armed="Arming motors", auto_disarmed="Disarming motors",
                landed="Disarming motors", mission_done=None,
                reached="Reached command #{seq}"),
    partial_writes=True,
    streams_unasked=False,
    data_streams=ARDUPILOT_DATA_STREAMS,
    reboot_when_armed=20190226,
    fence=ARDUPILOT_FENCE,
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
    retry_s=0.25,
    upload_timeout_s=5.0,
    texts=Texts(armed="Armed by external command",
                auto_disarmed="Disarmed by auto preflight disarming",
                landed="Disarmed by landing", mission_done="Mission finished, loitering",
                reached=None),
    arm_refused=M.MAV_RESULT_TEMPORARILY_REJECTED,
    atomic_upload=True,
    current_flag=True,
    set_current_command=False,
    reached_repeats=10,
    fence=PX4_FENCE,
)

PERSONALITIES = {p.name: p for p in (ARDUPILOT, PX4)}
