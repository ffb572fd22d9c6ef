"""One stub vehicle on the wire: binds the vehicle model to its MAVLink endpoint.

Owns the telemetry streams (rates in simulated time, capped in wall time), the command
handlers (COMMAND_LONG / COMMAND_INT, each answered with COMMAND_ACK), the parameter
protocol over the personality's few parameters, the field sensor (NAMED_VALUE_FLOAT) and
the reporting of the model's events (reading, then MISSION_ITEM_REACHED, then
MISSION_CURRENT). The mission protocol itself lives in `mission_server`.
"""

from __future__ import annotations

import math
import random
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sim_stub import personality as pm
from sim_stub.mavlink_endpoint import AUTOPILOT_COMPONENT, Endpoint, mavlink
from sim_stub.mission_server import MAX_SPEED_M_S, ItemChecker, MissionServer
from sim_stub.truth_log import TruthLog
from sim_stub.vehicle import ON_GROUND, MissionItem, Vehicle
from vehicle_io.geodesy import GeoFrame

CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
)
SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)
FORCE_ARM = 21196  # param2 magic of COMPONENT_ARM_DISARM, as both autopilots use
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
FAILED = mavlink.MAV_RESULT_FAILED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
# What a PARAM_SET may set, in SI units (autopilots bound their parameters too): a speed
# of 1e-40 m/s or an acceptance radius of 1e36 m is refused, the old value echoed.
PARAM_RANGES = {
    "speed": (0.1, 50.0), "accel": (0.1, 50.0), "climb": (0.1, 20.0),
    "acceptance": (0.05, 100.0), "takeoff_alt": (0.5, 1000.0), "rtl_alt": (0.0, 1000.0),
}  # fmt: skip
MIN_INTERVAL_S = 0.001  # SET_MESSAGE_INTERVAL: faster requests are capped (1 kHz)


@dataclass
class StubConfig:
    personality: pm.Personality = pm.ARDUPILOT
    position_hz: float = 10.0
    sensor_hz: float = 2.0
    sensor_name: str = "FIELD"
    sensor_noise: float = 0.0
    gps_delay_s: float = 2.0  # simulated seconds before a 3-D fix
    max_alt_m: float = 120.0
    fence_margin_m: float = 20.0


def _int(x: float, default: int = 0) -> int:
    """An integer parameter of a command; MAVSDK sends NaN for the unused ones."""
    return int(x) if math.isfinite(x) else default


class Stream:
    """A periodic message: due when both its simulated and its wall interval have passed."""

    __slots__ = ("interval", "next_sim", "next_wall", "send")

    def __init__(self, interval: float, send: Callable[[], None]) -> None:
        self.interval = interval  # simulated seconds; <= 0 disables
        self.next_sim = 0.0
        self.next_wall = 0.0
        self.send = send


class SimVehicle:
    """A stub vehicle: model, link, mission server, streams, commands, params, sensor."""

    def __init__(
        self,
        sysid: int,
        endpoint: Endpoint,
        vehicle: Vehicle,
        geo: GeoFrame,
        field: Callable[[np.ndarray], np.ndarray],
        cfg: StubConfig,
        truth: TruthLog | None = None,
        epoch_us: int | None = None,
    ) -> None:
        self.sysid = sysid
        self.ep = endpoint
        self.mav = endpoint.mav
        self.v = vehicle
        self.geo = geo
        self.field = field
        self.cfg = cfg
        self.p = cfg.personality
        self.truth = truth
        self.rng = random.Random(1000 + sysid)
        self.epoch_us = epoch_us if epoch_us is not None else int(time.time() * 1e6)
        self.boot_t = 0.0  # simulated time of the last (re)boot: time_boot_ms counts from it
        self.checker = ItemChecker(geo, cfg.fence_margin_m, cfg.max_alt_m)
        self.missions = MissionServer(
            self.mav, vehicle, self.checker, self._home_item, self.send_mission_current,
            self.text, on_reject=self._count_mission_reject,
        )
        lat, lon, _ = geo.to_geodetic(*geo.from_enu(*vehicle.home), 0.0)
        self.home_lat, self.home_lon = float(lat), float(lon)
        self._fix: tuple[int, int] = (0, 0)  # lat, lon degE7 at the last position update
        self._fix_t = -1.0
        self._next_truth = 0.0
        pos_dt = 1.0 / cfg.position_hz
        self.streams: dict[int, Stream] = {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: Stream(1.0, self.send_heartbeat),
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: Stream(1.0, self.send_sys_status),
            mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: Stream(0.5, self.send_gps_raw),
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: Stream(pos_dt, self.send_position),
            mavlink.MAVLINK_MSG_ID_ATTITUDE: Stream(pos_dt, self.send_attitude),
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: Stream(1.0, self.send_ext_state),
            mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: Stream(1.0, self.send_battery),
            mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: Stream(1.0, self.send_mission_current),
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: Stream(5.0, self.send_home),
            mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: Stream(1.0, self.send_system_time),
            mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: Stream(
                1.0 / cfg.sensor_hz if cfg.sensor_hz > 0 else 0.0, self.send_reading
            ),
        }
        self.defaults = {k: s.interval for k, s in self.streams.items()}
        self.on_demand: dict[int, Callable[[], None]] = {
            **{k: s.send for k, s in self.streams.items()},
            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self.send_version,
        }

    # ---- state helpers ------------------------------------------------------------

    @property
    def has_fix(self) -> bool:
        return self.v.t >= self.cfg.gps_delay_s

    def time_boot_ms(self) -> int:
        return int((self.v.t - self.boot_t) * 1000) & 0xFFFFFFFF

    def domain_xy(self) -> tuple[float, float]:
        x, y = self.geo.from_enu(self.v.pos[0], self.v.pos[1])
        return float(x), float(y)

    def latlon_e7(self) -> tuple[int, int]:
        # One conversion per simulated instant, shared by every message that needs it.
        if self._fix_t != self.v.t:
            x, y = self.geo.from_enu(self.v.pos[0], self.v.pos[1])
            lat, lon, _ = self.geo.to_geodetic(x, y, 0.0)
            self._fix = (round(float(lat) * 1e7), round(float(lon) * 1e7))
            self._fix_t = self.v.t
        return self._fix

    def _home_item(self) -> MissionItem:
        return MissionItem(
            0, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
            round(self.home_lat * 1e7), round(self.home_lon * 1e7), float(self.geo.alt0),
        )

    def mission_total(self) -> int:
        return len(self.missions.download_items()) if self.v.mission else 0

    # ---- telemetry ----------------------------------------------------------------

    def text(self, msg: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        self.mav.statustext_send(severity, msg[:50].encode())

    def send_heartbeat(self) -> None:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.v.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if self.v.mode in (pm.AUTO, pm.GUIDED, pm.RTL, pm.LAND, pm.TAKEOFF, pm.LOITER):
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.v.mode == pm.AUTO:
            base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED
        status = mavlink.MAV_STATE_ACTIVE if self.v.armed else mavlink.MAV_STATE_STANDBY
        self.mav.heartbeat_send(
            mavlink.MAV_TYPE_QUADROTOR, self.p.autopilot, base,
            self.p.custom_mode(self.v.mode), status, 3,
        )

    def send_sys_status(self) -> None:
        health = SENSORS if self.has_fix else SENSORS & ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
        if not self.has_fix or self.v.armed:
            health &= ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
        self.mav.sys_status_send(
            SENSORS, SENSORS, health, 100, int(self._voltage() * 1000), 500,
            self._remaining(), 0, 0, 0, 0, 0, 0,
        )

    def _remaining(self) -> int:
        return max(0, 100 - int(self.v.air_time / 18.0))  # a 30-minute battery

    def _voltage(self) -> float:
        return 12.6 + 4.2 * self._remaining() / 100.0

    def send_gps_raw(self) -> None:
        lat, lon = self.latlon_e7()
        fix = mavlink.GPS_FIX_TYPE_3D_FIX if self.has_fix else mavlink.GPS_FIX_TYPE_NO_FIX
        vel = math.hypot(self.v.vel[0], self.v.vel[1])
        cog = int(math.degrees(self.v.yaw) % 360 * 100)
        alt = int((self.geo.alt0 + self.v.pos[2]) * 1000)
        self.mav.gps_raw_int_send(
            int(self.v.t * 1e6), fix, lat, lon, alt, 80, 120, int(vel * 100), cog,
            12 if self.has_fix else 0,
        )

    def send_position(self) -> None:
        lat, lon = self.latlon_e7()
        up = self.v.pos[2]
        ve, vn, vu = self.v.vel
        hdg = int(math.degrees(self.v.yaw) % 360 * 100)
        self.mav.global_position_int_send(
            self.time_boot_ms(), lat, lon, int((self.geo.alt0 + up) * 1000), int(up * 1000),
            int(vn * 100), int(ve * 100), int(-vu * 100), hdg,
        )

    def send_attitude(self) -> None:
        # Level flight with the nose along the velocity: enough for a point mass.
        yaw = (self.v.yaw + math.pi) % (2 * math.pi) - math.pi
        self.mav.attitude_send(self.time_boot_ms(), 0.0, 0.0, yaw, 0.0, 0.0, 0.0)

    def send_ext_state(self) -> None:
        self.mav.extended_sys_state_send(mavlink.MAV_VTOL_STATE_UNDEFINED, self.v.landed_state)

    def send_battery(self) -> None:
        cells = [int(self._voltage() * 1000 / 4)] * 4 + [65535] * 6
        self.mav.battery_status_send(
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 2500, cells,
            500, -1, -1, self._remaining(),
        )

    def send_mission_current(self) -> None:
        seq = self.v.current if self.v.mission else 0
        self.mav.mission_current_send(seq, self.mission_total(), self.v.mission_state(), 0)

    def send_home(self) -> None:
        self.mav.home_position_send(
            round(self.home_lat * 1e7), round(self.home_lon * 1e7), int(self.geo.alt0 * 1000),
            self.v.home[0], self.v.home[1], 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
            int(self.v.t * 1e6),
        )

    def send_system_time(self) -> None:
        self.mav.system_time_send(self.epoch_us + int(self.v.t * 1e6), self.time_boot_ms())

    def send_version(self) -> None:
        self.mav.autopilot_version_send(
            CAPABILITIES, (4 << 24) | (5 << 16) | (0 << 8) | 255, 0, 0, 0,
            [0] * 8, [0] * 8, [0] * 8, 0, 0, self.sysid, [0] * 18,
        )

    def reading(self) -> float:
        value = float(self.field(np.array(self.domain_xy())))
        if self.cfg.sensor_noise > 0:
            value += self.rng.gauss(0.0, self.cfg.sensor_noise)
        return value

    def send_reading(self) -> None:
        self.mav.named_value_float_send(
            self.time_boot_ms(), self.cfg.sensor_name[:10].encode(), self.reading()
        )

    def telemetry(self, wall: float) -> None:
        t = self.v.t
        for s in self.streams.values():
            if s.interval > 0 and t >= s.next_sim and wall >= s.next_wall:
                # Keep the simulated schedule without drift; the wall cap allows a little
                # jitter but never more than about the nominal rate in wall time.
                s.next_sim = max(s.next_sim + s.interval, t)
                # The sensor is not throttled to its rate in wall time: a 5 Hz sensor
                # reads every 2 m at 10 m/s, whatever the speedup (up to 1 kHz of wall).
                sensor = s.send == self.send_reading
                s.next_wall = wall + (MIN_INTERVAL_S if sensor else 0.9 * s.interval)
                s.send()

    # ---- simulation ---------------------------------------------------------------

    def step(self, dt: float) -> None:
        for ev in self.v.step(dt):
            if ev.kind == "reached":
                # Position and reading first, so a planner has both, taken at this very
                # moment, when it handles the event (streamed positions can be far older
                # in simulated time at a high speedup).
                self.send_position()
                self.send_reading()
                self.mav.mission_item_reached_send(ev.seq)
                self.send_mission_current()
                if self.truth:
                    x, y = self.domain_xy()
                    self.truth.event(self.sysid, self.v.t, "reached", x, y, seq=ev.seq)
            elif ev.kind == "text":
                self.text(ev.text, ev.severity)
            elif ev.kind == "mission_done":
                self.send_mission_current()
            elif ev.kind == "landed" and self.truth:
                x, y = self.domain_xy()
                self.truth.event(self.sysid, self.v.t, "landed", x, y)
        if self.truth and self.v.t + 1e-9 >= self._next_truth:
            self._next_truth = self.v.t + self.truth.interval
            x, y = self.domain_xy()
            self.truth.position(self.sysid, self.v.t, x, y, self.v.pos[2])

    # ---- incoming -----------------------------------------------------------------

    def handle(self, m, wall: float) -> None:
        """Act on one accepted message; a handler that raises is counted, not fatal."""
        try:
            self._handle(m, wall)
        except Exception:  # nonsense fields must not stop the vehicle; the fuzz tests
            self.ep.counters.handler_errors += 1  # require this counter to stay 0

    def _handle(self, m, wall: float) -> None:
        kind = m.get_type()
        tsys = getattr(m, "target_system", 0)
        tcomp = getattr(m, "target_component", 0)
        if tsys not in (0, self.sysid) or tcomp not in (0, AUTOPILOT_COMPONENT):
            return  # for someone else (another vehicle or a camera)
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._command(m)
        elif kind.startswith("MISSION_"):
            self.missions.handle(m, wall)
        elif kind.startswith("PARAM_"):
            self._param(m)
        elif kind == "TIMESYNC" and m.tc1 == 0:
            self.mav.timesync_send(int(self.v.t * 1e9) + 1, m.ts1)
        elif kind == "SET_MODE":
            mode = self.p.modes.get(m.custom_mode)
            if mode:
                self._set_mode(mode)

    def _count_mission_reject(self) -> None:
        self.ep.counters.rejected_mission += 1

    def _ack(self, m, command: int, result: int) -> None:
        if result != ACCEPTED:
            self.ep.counters.rejected_commands += 1
        self.mav.command_ack_send(
            command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()
        )

    def _command(self, m) -> None:
        cmd = m.command
        p = [m.param1, m.param2, m.param3, m.param4]
        if m.get_type() == "COMMAND_INT":
            lat, lon, z, frame = m.x / 1e7, m.y / 1e7, m.z, m.frame
            has_pos = m.x != 0 or m.y != 0
        else:
            lat, lon, z, frame = m.param5, m.param6, m.param7, mavlink.MAV_FRAME_GLOBAL
            has_pos = math.isfinite(lat) and math.isfinite(lon) and (lat != 0 or lon != 0)
        handler = {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm,
            mavlink.MAV_CMD_DO_SET_MODE: self._cmd_mode,
            mavlink.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            mavlink.MAV_CMD_MISSION_START: self._cmd_mission_start,
            mavlink.MAV_CMD_DO_SET_MISSION_CURRENT: self._cmd_set_current,
            mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda *_: self._set_mode(pm.RTL),
            mavlink.MAV_CMD_NAV_LAND: lambda *_: self._set_mode(pm.LAND),
            mavlink.MAV_CMD_DO_REPOSITION: self._cmd_reposition,
            mavlink.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_capabilities,
            mavlink.MAV_CMD_GET_HOME_POSITION: self._cmd_home,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_interval,
            mavlink.MAV_CMD_DO_CHANGE_SPEED: self._cmd_speed,
            mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: self._cmd_reboot,
        }.get(cmd)
        if handler is None:
            self._ack(m, cmd, UNSUPPORTED)
            return
        try:
            result, after = handler(p, (lat, lon, z, frame, has_pos)), None
        except (ValueError, OverflowError):  # parameters that make no sense
            self._ack(m, cmd, mavlink.MAV_RESULT_DENIED)
            return
        if isinstance(result, tuple):
            result, after = result
        self._ack(m, cmd, result)
        if after:
            after()  # messages that answer a request follow their ACK

    def _cmd_reboot(self, p, _pos):
        """param1 = 1: restart the autopilot. Its boot clock starts again from zero,
        which is how a ground station tells a reboot from a glitch."""
        if _int(p[0]) != 1:
            return UNSUPPORTED

        def restart() -> None:
            self.boot_t = self.v.t
            self.v.reboot()
            self.text("Rebooting")

        return ACCEPTED, restart

    def _cmd_arm(self, p, _pos) -> int:
        force = _int(p[1]) == FORCE_ARM
        if p[0] >= 0.5:
            if not self.has_fix and not force:
                self.text("PreArm: GPS: no 3D fix", mavlink.MAV_SEVERITY_CRITICAL)
                return FAILED
            self.v.arm()
            self.text("Arming motors")
            return ACCEPTED
        if self.v.landed_state != ON_GROUND and not force:
            return FAILED
        self.v.armed = False
        return ACCEPTED

    def _set_mode(self, mode: str) -> int:
        if mode == pm.AUTO:
            if len(self.v.mission) <= self.p.first_seq:
                self.text("Mode change failed: no mission", mavlink.MAV_SEVERITY_WARNING)
                return FAILED
            if self.v.armed:
                self.v.start_mission()
            else:
                self.v.mode = pm.AUTO
            return ACCEPTED
        if mode in (pm.RTL, pm.LAND) and self.v.landed_state == ON_GROUND:
            self.v.mode = mode
            return ACCEPTED
        if mode == pm.TAKEOFF:
            return ACCEPTED if self.v.takeoff(self.v.params.takeoff_alt) else FAILED
        self.v.set_mode(mode)
        return ACCEPTED

    def _cmd_mode(self, p, _pos) -> int:
        mode = self.p.mode_from_command(_int(p[0]), _int(p[1]), _int(p[2]))
        return DENIED if mode is None else self._set_mode(mode)

    def _cmd_takeoff(self, p, pos) -> int:
        z = pos[2]
        alt = z if math.isfinite(z) and z > 0 else self.v.params.takeoff_alt
        if alt > self.cfg.max_alt_m:
            return DENIED
        return ACCEPTED if self.v.takeoff(alt) else FAILED

    def _cmd_mission_start(self, p, _pos) -> int:
        first = _int(p[0], -1)
        if first >= self.p.first_seq and first < len(self.v.mission):
            self.v.current = first
        return ACCEPTED if self.v.start_mission() else FAILED

    def _cmd_set_current(self, p, _pos):
        if not self.v.set_current(_int(p[0], -1)):
            return FAILED
        return ACCEPTED, self.send_mission_current

    def _cmd_reposition(self, p, pos) -> int:
        lat, lon, z, frame, has_pos = pos
        e, n = self.v.pos[0], self.v.pos[1]
        if has_pos:
            x, y = self.geo.from_geodetic(lat, lon)
            if not self.geo.contains(float(x), float(y), self.cfg.fence_margin_m):
                self.text("Reposition outside the fence", mavlink.MAV_SEVERITY_WARNING)
                return DENIED
            ee, nn = self.geo.to_enu(x, y)
            e, n = float(ee), float(nn)
        relative = frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                             mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
        if math.isfinite(z):
            up = z if relative else z - self.geo.alt0
        else:
            up = self.v.pos[2]
        if up > self.cfg.max_alt_m or up < 0:
            return DENIED  # above the limit, or below the ground
        if math.isfinite(p[0]) and p[0] > 0:
            if p[0] > MAX_SPEED_M_S:
                return DENIED
            self.v.speed_override = p[0]
        return ACCEPTED if self.v.reposition(e, n, up) else FAILED

    def _cmd_request_message(self, p, _pos):
        send = self.on_demand.get(_int(p[0], -1))
        return (ACCEPTED, send) if send else UNSUPPORTED

    def _cmd_capabilities(self, p, _pos):
        return ACCEPTED, self.send_version

    def _cmd_home(self, p, _pos):
        return ACCEPTED, self.send_home

    def _cmd_interval(self, p, _pos) -> int:
        stream = self.streams.get(_int(p[0], -1))
        if stream is None:
            return UNSUPPORTED
        us = p[1] if math.isfinite(p[1]) else 0.0
        if us < 0:
            stream.interval = 0.0
        elif us == 0:
            stream.interval = self.defaults[_int(p[0])]
        else:
            stream.interval = max(us / 1e6, MIN_INTERVAL_S)
        stream.next_sim = stream.next_wall = 0.0
        return ACCEPTED

    def _cmd_speed(self, p, _pos) -> int:
        if not math.isfinite(p[1]) or not 0 < p[1] <= MAX_SPEED_M_S:
            return DENIED
        self.v.speed_override = p[1]
        return ACCEPTED

    # ---- parameters ---------------------------------------------------------------

    def _param_value(self, name: str) -> None:
        names = list(self.p.params)
        attr, factor = self.p.params[name]
        self.mav.param_value_send(
            name.encode(), getattr(self.v.params, attr) / factor,
            mavlink.MAV_PARAM_TYPE_REAL32, len(names), names.index(name),
        )

    def _param(self, m) -> None:
        kind = m.get_type()
        names = list(self.p.params)
        if kind == "PARAM_REQUEST_LIST":
            for name in names:
                self._param_value(name)
        elif kind == "PARAM_REQUEST_READ":
            name = m.param_id if m.param_index < 0 else (
                names[m.param_index] if m.param_index < len(names) else ""
            )
            if name in self.p.params:
                self._param_value(name)
        elif kind == "PARAM_SET" and m.param_id in self.p.params:
            attr, factor = self.p.params[m.param_id]
            lo, hi = PARAM_RANGES[attr]
            value = m.param_value * factor
            if math.isfinite(value) and value > 0 and lo <= value <= hi:
                setattr(self.v.params, attr, value)
            else:
                self.ep.counters.rejected_commands += 1
            self._param_value(m.param_id)  # echoed, changed or not, as autopilots do
