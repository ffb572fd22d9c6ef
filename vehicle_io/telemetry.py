"""Telemetry state: the vehicle's latest reported status, updated message by message.

`Telemetry.update(msg)` folds one received message into the state and returns the
events it produced (`Reached`, `SensorReading`, `ModeChanged`, `ArmedChanged`,
`StatusText`, `Rebooted`). Every value carries the local receive time
(`time.monotonic()`), so that a caller can pair a sensor reading that arrived just
before a MISSION_ITEM_REACHED with it: each `Reached` holds the latest reading received
at or before it (`reading`) and the position at that moment.

Positions and readings are also kept in vehicle-time order (`position_history`,
`reading_history`, see `geotag`), so that a reading can be placed where it was taken
whatever order the link delivered it in; a reboot clears them (the clock restarts).

Readiness (`ready`) follows what the autopilot reports: a 3D fix from GPS_RAW_INT or,
where that stream never comes, the GPS health bit of SYS_STATUS; a position; a home.
Its pre-arm state is SYS_STATUS's PREARM_CHECK health bit, and the `PreArm:` texts it
sends say why it is not armable (`prearm_texts`).

Values no vehicle can report (a latitude beyond ±90°, a longitude beyond ±180°) are not
taken in: the message is dropped and counted in `rejected` by type, so a planner never
places a measurement from them. A non-finite sensor value is passed on as it is: the
planner logs it and keeps it out of the GP.
"""

from __future__ import annotations

import math
import time
from collections import Counter, deque
from dataclasses import dataclass

from .autopilot import Autopilot
from .geotag import History
from .mav import mavlink


@dataclass(frozen=True)
class Position:
    lat: float  # degrees
    lon: float  # degrees
    rel_alt: float  # metres above home
    alt_amsl: float  # metres
    time_boot_ms: int
    received: float  # time.monotonic() at receipt
    ground_speed: float = 0.0  # m/s, horizontal (GLOBAL_POSITION_INT vx, vy)


@dataclass(frozen=True)
class SensorReading:
    name: str
    value: float
    time_boot_ms: int
    received: float


@dataclass(frozen=True)
class Reached:
    """MISSION_ITEM_REACHED(seq), with the latest reading and position received before it."""

    seq: int
    received: float
    reading: SensorReading | None
    position: Position | None


@dataclass(frozen=True)
class ModeChanged:
    mode: str
    received: float


@dataclass(frozen=True)
class ArmedChanged:
    armed: bool
    received: float


@dataclass(frozen=True)
class StatusText:
    severity: int
    text: str
    received: float


@dataclass(frozen=True)
class Rebooted:
    """time_boot_ms went backwards: the autopilot restarted (its mission may be gone)."""

    time_boot_ms: int
    received: float


Event = Reached | SensorReading | ModeChanged | ArmedChanged | StatusText | Rebooted

# Message rates we ask for with MAV_CMD_SET_MESSAGE_INTERVAL (Hz).
DEFAULT_RATES_HZ: dict[int, float] = {
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: 2.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    # ArduPilot sends only what the link's rates ask for: without this request a stock
    # ArduCopter never reports its GPS fix.
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 2.0,
}
# How autopilots word a refusal to arm: ArduPilot's pre-arm checks and arming answer,
# PX4's arming refusal.
PREARM_PREFIXES = ("PreArm:", "Arm:", "Preflight Fail", "Arming denied")
STATUSTEXT_CHUNK = 50  # characters in one STATUSTEXT
GPS_HEALTH = mavlink.MAV_SYS_STATUS_SENSOR_GPS
PREARM_HEALTH = mavlink.MAV_SYS_STATUS_PREARM_CHECK

# A boot clock that falls back by more than this is a reboot, not reordering.
_REBOOT_SLACK_MS = 2000


def _valid_latlon(lat_e7: int, lon_e7: int) -> bool:
    return -900_000_000 <= lat_e7 <= 900_000_000 and -1_800_000_000 <= lon_e7 <= 1_800_000_000


class Telemetry:
    """The latest state of one vehicle (system `target_system`, component 1)."""

    def __init__(self, target_system: int, autopilot: Autopilot, sensor_name: str | None,
                 history: int = 10_000) -> None:  # fmt: skip
        self.target_system = target_system
        self.autopilot = autopilot
        # NAMED_VALUE_FLOAT.name is char[10]: a longer configured name arrives truncated.
        self.sensor_name = sensor_name[:10] if sensor_name else None
        self.position: Position | None = None
        self.home: tuple[float, float, float] | None = None  # lat, lon, alt AMSL
        self.armed: bool | None = None
        self.mode: str = "UNKNOWN"  # the autopilot's own name (AUTO, MISSION, GUIDED, ...)
        self.base_mode = 0
        self.custom_mode = 0
        self.landed_state: int = mavlink.MAV_LANDED_STATE_UNDEFINED
        self.mission_seq: int | None = None
        self.mission_total: int | None = None
        self.mission_state: int | None = None  # MISSION_STATE: 1 none .. 5 complete
        self.mission_current_received: float | None = None
        self.gps_fix_type: int = 0  # GPS_FIX_TYPE: 3 is a 3D fix
        self.satellites: int = 0
        self.time_boot_ms: int | None = None
        self.last_heartbeat: float | None = None
        self.last_reading: SensorReading | None = None
        self.readings: deque[SensorReading] = deque(maxlen=history)  # in arrival order
        self.position_history: History[Position] = History(history)  # in vehicle time
        self.reading_history: History[SensorReading] = History(history)
        self.sys_status_health: int | None = None  # SYS_STATUS onboard_control_sensors_health
        self.sys_status_present: int = 0
        self._chunks: dict[int, list[str]] = {}  # STATUSTEXT id -> the chunks so far
        self.prearm_texts: deque[str] = deque(maxlen=20)  # the autopilot's "PreArm: ..." texts
        self.reached: deque[Reached] = deque()  # consumed by the caller: pop_reached()
        self.reached_history: deque[Reached] = deque(maxlen=history)
        self.messages: dict[str, object] = {}  # latest message of each type, for debugging
        self.rejected: Counter[str] = Counter()  # messages dropped for impossible values

    # --- queries -------------------------------------------------------------------------
    @property
    def in_air(self) -> bool:
        return self.landed_state in (
            mavlink.MAV_LANDED_STATE_IN_AIR,
            mavlink.MAV_LANDED_STATE_TAKEOFF,
            mavlink.MAV_LANDED_STATE_LANDING,
        )

    @property
    def has_fix(self) -> bool:
        """A 3D fix by GPS_RAW_INT, or by SYS_STATUS's GPS health where GPS_RAW_INT has
        not come (an autopilot streams only what was asked for)."""
        if "GPS_RAW_INT" in self.messages:
            return self.gps_fix_type >= mavlink.GPS_FIX_TYPE_3D_FIX
        health = self.sys_status_health
        return health is not None and bool(self.sys_status_present & health & GPS_HEALTH)

    @property
    def ready(self) -> bool:
        """A 3D GPS fix, a position and a home: what arming and a mission need."""
        return self.has_fix and self.position is not None and self.home is not None

    @property
    def prearm_ok(self) -> bool | None:
        """SYS_STATUS's pre-arm health bit: True armable, False not, None not reported."""
        if self.sys_status_health is None or not self.sys_status_present & PREARM_HEALTH:
            return None
        return bool(self.sys_status_health & PREARM_HEALTH)

    @property
    def last_prearm(self) -> str | None:
        return self.prearm_texts[-1] if self.prearm_texts else None

    @property
    def mode_role(self) -> str | None:
        """The current mode as a role ("mission", "rtl", ...), or None."""
        return self.autopilot.role_of(self.mode)

    def heartbeat_age(self, now: float | None = None) -> float:
        """Seconds since the last vehicle HEARTBEAT (inf if none)."""
        if self.last_heartbeat is None:
            return float("inf")
        return (time.monotonic() if now is None else now) - self.last_heartbeat

    def pop_reached(self) -> Reached | None:
        return self.reached.popleft() if self.reached else None

    def reading_before(self, t: float) -> SensorReading | None:
        """The latest reading received at or before monotonic time `t`."""
        for r in reversed(self.readings):
            if r.received <= t:
                return r
        return None

    # --- updates -------------------------------------------------------------------------
    def update(self, msg, now: float | None = None) -> list[Event]:
        """Fold one message in; messages from other systems/components are ignored."""
        if msg.get_srcSystem() != self.target_system:
            return []
        now = time.monotonic() if now is None else now
        kind = msg.get_type()
        self.messages[kind] = msg
        handler = getattr(self, f"_on_{kind.lower()}", None)
        boot = getattr(msg, "time_boot_ms", None)
        events: list[Event] = []
        if boot is not None and msg.get_srcComponent() == 1:
            if self.time_boot_ms is not None and boot + _REBOOT_SLACK_MS < self.time_boot_ms:
                events.append(Rebooted(boot, now))
                self.position_history.clear()
                self.reading_history.clear()
                # What the old boot reported says nothing of the new one: a rebooted
                # autopilot is on the ground until it says otherwise.
                self.position = None
                self.landed_state = mavlink.MAV_LANDED_STATE_UNDEFINED
                self.mission_seq = self.mission_current_received = None
                self.time_boot_ms = boot
            else:
                # A late message carries an older time: the clock is the newest seen.
                self.time_boot_ms = max(boot, self.time_boot_ms or 0)
        if handler is not None:
            events.extend(handler(msg, now) or [])
        return events

    def _on_heartbeat(self, msg, now: float) -> list[Event]:
        if msg.get_srcComponent() != 1 or msg.type == mavlink.MAV_TYPE_GCS:
            return []
        self.last_heartbeat = now
        events: list[Event] = []
        armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        if armed != self.armed:
            self.armed = armed
            events.append(ArmedChanged(armed, now))
        self.base_mode, self.custom_mode = msg.base_mode, msg.custom_mode
        mode = self.autopilot.decode_mode(msg.base_mode, msg.custom_mode)
        if mode != self.mode:
            self.mode = mode
            events.append(ModeChanged(mode, now))
        return events

    def _on_global_position_int(self, msg, now: float) -> None:
        if not _valid_latlon(msg.lat, msg.lon):
            self.rejected["GLOBAL_POSITION_INT"] += 1
            return
        p = Position(msg.lat / 1e7, msg.lon / 1e7, msg.relative_alt / 1000.0,
                     msg.alt / 1000.0, msg.time_boot_ms, now,
                     math.hypot(msg.vx, msg.vy) / 100.0)  # fmt: skip
        self.position_history.add(p)
        if self.position is None or p.time_boot_ms >= self.position.time_boot_ms:
            self.position = p  # the newest in vehicle time, not the last to arrive

    def _on_sys_status(self, msg, now: float) -> None:
        self.sys_status_present = msg.onboard_control_sensors_present
        self.sys_status_health = msg.onboard_control_sensors_health

    def _on_gps_raw_int(self, msg, now: float) -> None:
        self.gps_fix_type, self.satellites = msg.fix_type, msg.satellites_visible

    def _on_home_position(self, msg, now: float) -> None:
        if not _valid_latlon(msg.latitude, msg.longitude):
            self.rejected["HOME_POSITION"] += 1
            return
        self.home = (msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0)

    def _on_extended_sys_state(self, msg, now: float) -> None:
        self.landed_state = msg.landed_state

    def _on_mission_current(self, msg, now: float) -> None:
        self.mission_seq = msg.seq
        # total and mission_state are MAVLink 2 extensions; 0 means "not sent"
        self.mission_total = getattr(msg, "total", None)
        self.mission_state = getattr(msg, "mission_state", None)
        self.mission_current_received = now

    def _on_mission_item_reached(self, msg, now: float) -> list[Event]:
        ev = Reached(msg.seq, now, self.last_reading, self.position)
        self.reached.append(ev)
        self.reached_history.append(ev)
        return [ev]

    def _on_named_value_float(self, msg, now: float) -> list[Event]:
        name = msg.name.rstrip("\x00") if isinstance(msg.name, str) else msg.name
        if self.sensor_name is None or name != self.sensor_name:
            return []
        r = SensorReading(name, float(msg.value), msg.time_boot_ms, now)
        if not self.reading_history.add(r):
            return []  # the same reading again (a duplicated datagram)
        self.last_reading = r
        self.readings.append(r)
        return [r]

    def _on_statustext(self, msg, now: float) -> list[Event]:
        text = msg.text.rstrip("\x00") if isinstance(msg.text, str) else str(msg.text)
        chunk_id = getattr(msg, "id", 0)
        if chunk_id:
            # A text longer than one message comes in chunks of STATUSTEXT_CHUNK chars
            # with the same id (PX4 splits its "Arming denied: ..."); a shorter chunk
            # ends it.
            parts = self._chunks.setdefault(chunk_id, [])
            parts.append(text)
            if len(text) >= STATUSTEXT_CHUNK:
                return []
            text = "".join(self._chunks.pop(chunk_id))
        text = text.strip()
        if text.startswith(PREARM_PREFIXES):
            self.prearm_texts.append(text)
        return [StatusText(msg.severity, text, now)]
