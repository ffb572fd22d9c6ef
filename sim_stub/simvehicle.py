"""One stub vehicle on the wire: binds the vehicle model to its MAVLink endpoint.

Owns the command handlers (COMMAND_LONG / COMMAND_INT, each answered with COMMAND_ACK),
the parameter protocol over the personality's few parameters, the field sensor
(NAMED_VALUE_FLOAT at its own rate, like a Lua script or a companion computer, plus one
reading at each reached item), the boot sequence (fix, home, pre-arm checks, see
`prearm`), and the reporting of the model's events (reading, then MISSION_ITEM_REACHED,
then MISSION_CURRENT). Which telemetry goes out unasked is `streams`' business, the
mission protocol `mission_server`'s, the fence's shapes and parameters `geofence`'s;
here the fence is checked on the true position and a breach reported and acted on as
the personality says (`FenceRules`). What differs between autopilots follows what was
measured on SITL (docs/sitl-behaviours.md): HOME_POSITION once when home is set (and on
arming, ArduPilot) and on request; arming refused with the autopilot's own result and
texts while the checks fail; disarmed again AUTO_DISARM_S after arming without a
take-off; a reboot that ArduPilot refuses while armed unless forced, and PX4 always
refuses while armed; a reboot forgets the requested streams.
"""

from __future__ import annotations

import math
import random
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sim_stub import personality as pm
from sim_stub import prearm
from sim_stub.geofence import Geofence
from sim_stub.mavlink_endpoint import AUTOPILOT_COMPONENT, Endpoint, mavlink
from sim_stub.mission_server import MAX_SPEED_M_S, ItemChecker, MissionServer
from sim_stub.streams import Stream, Streams
from sim_stub.truth_log import TruthLog
from sim_stub.vehicle import ON_GROUND, MissionItem, Vehicle
from vehicle_io.geodesy import GeoFrame

CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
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
AUTO_DISARM_S = 10.0  # both autopilots disarm when armed this long without taking off
FENCE_CHECK_S = 0.04  # ArduCopter checks its fence at 25 Hz (fence_checks_async)
CRITICAL = mavlink.MAV_SEVERITY_CRITICAL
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


@dataclass
class StubConfig:
    personality: pm.Personality = pm.ARDUPILOT
    position_hz: float = 10.0
    sensor_hz: float = 2.0
    sensor_name: str = "FIELD"
    sensor_noise: float = 0.0
    gps_delay_s: float = 2.0  # simulated seconds from boot to a 3-D fix
    home_delay_s: float = 1.0  # from the fix to home (ArduCopter SITL: about 10 s)
    prearm_delay_s: float = 3.0  # from home to armable (ArduCopter SITL: about 21 s)
    max_alt_m: float = 120.0
    fence_margin_m: float = 20.0
    upload_timeout_s: float | None = None  # None: the personality's (ArduCopter 8 s)


def _int(x: float, default: int = 0) -> int:
    """An integer parameter of a command; MAVSDK sends NaN for the unused ones."""
    return int(x) if math.isfinite(x) else default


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
        self.fence = Geofence(self.p, geo)
        self.next_fence_check = 0.0
        self.missions = MissionServer(
            self.mav, vehicle, self.checker, self._home_item, self._mission_changed,
            self.text, on_reject=self._count_mission_reject, fence=self.fence,
            upload_timeout_s=cfg.upload_timeout_s,
        )
        lat, lon, _ = geo.to_geodetic(*geo.from_enu(*vehicle.home), 0.0)
        self.home_lat, self.home_lon = float(lat), float(lon)
        self._fix: tuple[int, int] = (0, 0)  # lat, lon degE7 at the last position update
        self._fix_t = -1.0
        self._next_truth = 0.0
        self.ready = prearm.Readiness(cfg.gps_delay_s, cfg.home_delay_s, cfg.prearm_delay_s)
        self.home_sent = False  # HOME_POSITION announced once home is set, each boot
        self.next_prearm_text = prearm.PREARM_PERIOD_S  # boot time of ArduPilot's next
        self.armed_t: float | None = None
        self.text_id = 0  # STATUSTEXT.id of the last text sent in chunks
        self.last_reached = -1
        self.reached_left = 0  # PX4's repeats of the last MISSION_ITEM_REACHED
        self.hb_state: tuple[bool, str] | None = None  # (armed, mode) last sent
        pos_dt = 1.0 / cfg.position_hz
        M = mavlink
        senders = {
            M.MAVLINK_MSG_ID_HEARTBEAT: self.send_heartbeat,
            M.MAVLINK_MSG_ID_SYS_STATUS: self.send_sys_status,
            M.MAVLINK_MSG_ID_GPS_RAW_INT: self.send_gps_raw,
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.send_position,
            M.MAVLINK_MSG_ID_ATTITUDE: self.send_attitude,
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self.send_ext_state,
            M.MAVLINK_MSG_ID_BATTERY_STATUS: self.send_battery,
            M.MAVLINK_MSG_ID_MISSION_CURRENT: self.stream_mission_current,
            M.MAVLINK_MSG_ID_HOME_POSITION: self.send_home,
            M.MAVLINK_MSG_ID_SYSTEM_TIME: self.send_system_time,
        }
        if self.p.fence.sends_status:
            senders[M.MAVLINK_MSG_ID_FENCE_STATUS] = self.stream_fence_status
        unasked = {  # PX4's rates, in simulated seconds (its onboard link is faster)
            M.MAVLINK_MSG_ID_HEARTBEAT: 1.0, M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
            M.MAVLINK_MSG_ID_GPS_RAW_INT: 0.5, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: pos_dt,
            M.MAVLINK_MSG_ID_ATTITUDE: pos_dt, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
            M.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0, M.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
            M.MAVLINK_MSG_ID_HOME_POSITION: 2.0, M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
        }  # fmt: skip
        self.streams = Streams(self.p, senders, unasked)
        # The sensor is not the autopilot's: its rate is its own, whatever a link asks.
        # A sensor is not throttled in wall time: a 5 Hz sensor reads every 2 m at
        # 10 m/s whatever the speedup, as a geotagging planner expects.
        self.sensor = Stream(1.0 / cfg.sensor_hz if cfg.sensor_hz > 0 else 0.0,
                             self.send_reading, wall_cap=False)  # fmt: skip
        self.on_demand: dict[int, Callable[[], None]] = {
            **senders,
            M.MAVLINK_MSG_ID_MISSION_CURRENT: self.send_mission_current,
            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self.send_version,
        }

    # ---- state helpers ------------------------------------------------------------

    @property
    def since_boot(self) -> float:
        return self.v.t - self.boot_t

    @property
    def has_fix(self) -> bool:
        return self.ready.has_fix(self.since_boot)

    @property
    def home_set(self) -> bool:
        return self.ready.home_set(self.since_boot)

    def prearm_failures(self) -> list[str]:
        return prearm.failures(self.p, self.ready, self.since_boot, self.v.mode)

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
        """MISSION_CURRENT.total: ArduPilot leaves home out; PX4 says 65535 for none."""
        n = len(self.v.mission)
        if self.p is pm.ARDUPILOT:
            return max(n - 1, 0)
        return n if n else 0xFFFF

    # ---- telemetry ----------------------------------------------------------------

    def text(self, msg: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        """STATUSTEXT; PX4 ends its texts with a tab. A text longer than the 50-byte
        field goes in chunks sharing a nonzero id, as both autopilots send them."""
        raw = (msg + "\t" if self.p is pm.PX4 else msg).encode()
        if len(raw) <= 50:
            self.mav.statustext_send(severity, raw)
            return
        self.text_id = self.text_id % 0xFFFF + 1
        for seq, i in enumerate(range(0, len(raw), 50)):
            self.mav.statustext_send(severity, raw[i:i + 50], self.text_id, seq)

    def send_heartbeat(self) -> None:
        self.hb_state = (self.v.armed, self.v.mode)
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.v.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if self.v.mode in (pm.AUTO, pm.GUIDED, pm.RTL, pm.LAND, pm.TAKEOFF, pm.LOITER):
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.v.mode == pm.AUTO:
            base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED
        if self.v.armed:
            status = mavlink.MAV_STATE_ACTIVE
        elif self.p is pm.PX4 and self.prearm_failures():
            status = mavlink.MAV_STATE_UNINIT  # PX4, until its health checks pass
        else:
            status = mavlink.MAV_STATE_STANDBY
        self.mav.heartbeat_send(
            mavlink.MAV_TYPE_QUADROTOR, self.p.autopilot, base,
            self.p.custom_mode(self.v.mode), status, 3,
        )

    def send_sys_status(self) -> None:
        """The PREARM_CHECK health bit is the pre-arm result for the current mode (it
        stays set once armed); PX4 sets it in health only, not in present/enabled."""
        health = SENSORS if self.has_fix else SENSORS & ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
        if not self.v.armed and self.prearm_failures():
            health &= ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
        present = SENSORS
        if self.p is pm.PX4:
            present &= ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
        self.mav.sys_status_send(
            present, present, health, 100, int(self._voltage() * 1000), 500,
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
        """ArduPilot: item 0 until one is loaded, its own mission_state, mission_mode 1
        in AUTO. PX4 1.16 leaves mission_state and mission_mode 0."""
        v = self.v
        if self.p is pm.ARDUPILOT:
            seq = v.current if v.mission and v.loaded else 0
            state, mode = v.mission_state(), int(v.mode == pm.AUTO)
        else:
            seq, state, mode = (v.current if v.mission else 0), 0, 0
        self.mav.mission_current_send(seq, self.mission_total(), state, mode)

    def _mission_changed(self) -> None:
        self.reached_left = 0  # PX4 forgets the last reached item with a new mission
        self.send_mission_current()

    def stream_mission_current(self) -> None:
        self.send_mission_current()
        if self.reached_left > 0:  # PX4 repeats the last reached item with it, 10 times
            self.reached_left -= 1
            self.mav.mission_item_reached_send(self.last_reached)

    def send_home(self) -> None:
        if not self.home_set:
            return  # nothing to tell yet, even when asked
        self.mav.home_position_send(
            round(self.home_lat * 1e7), round(self.home_lon * 1e7), int(self.geo.alt0 * 1000),
            self.v.home[0], self.v.home[1], 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
            int(self.v.t * 1e6),
        )

    def send_fence_status(self) -> None:
        """FENCE_STATUS as ArduPilot fills it: breached now, the count of breaches, the
        type (BOUNDARY for its polygon fences) and the boot time of the last one."""
        f = self.fence
        self.mav.fence_status_send(
            int(f.breached), f.breach_count,
            mavlink.FENCE_BREACH_BOUNDARY if f.breached else mavlink.FENCE_BREACH_NONE,
            f.breach_time_ms, mavlink.FENCE_MITIGATE_NONE,
        )

    def stream_fence_status(self) -> None:
        if self.fence.enabled:  # GCS_Fence.cpp sends nothing while the fence is disabled
            self.send_fence_status()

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
        if self.hb_state is not None and self.hb_state != (self.v.armed, self.v.mode):
            # At once, not at the next beat: with streams capped in wall time a beat can
            # be many simulated seconds away, where SITL would have sent several.
            self.send_heartbeat()
        for send in self.streams.due(self.v.t, wall):
            send()
        if self.sensor.due(self.v.t, wall):
            self.send_reading()

    # ---- simulation ---------------------------------------------------------------

    def step(self, dt: float) -> None:
        self._boot_events()
        for ev in self.v.step(dt):
            if ev.kind == "reached":
                # Position and reading first, so a planner has both, taken at this very
                # moment, when it handles the event (streamed positions can be far older
                # in simulated time at a high speedup); the position only if positions
                # were asked for.
                if self.streams.on(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT):
                    self.send_position()
                self.send_reading()
                self.mav.mission_item_reached_send(ev.seq)
                self.last_reached, self.reached_left = ev.seq, self.p.reached_repeats
                if self.p.texts.reached:
                    self.text(self.p.texts.reached.format(seq=ev.seq))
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
        if self.v.t + 1e-9 >= self.next_fence_check:
            self.next_fence_check = self.v.t + FENCE_CHECK_S
            self._check_fence()
        if self.truth and self.v.t + 1e-9 >= self._next_truth:
            self._next_truth = self.v.t + self.truth.interval
            x, y = self.domain_xy()
            self.truth.position(self.sysid, self.v.t, x, y, self.v.pos[2])

    def _check_fence(self) -> None:
        """The fence against the true position, while armed in the air. A new breach is
        reported (and counted) once, then acted on; leaving the breach is reported too
        by ArduPilot (see `personality.FenceRules`)."""
        f, v = self.fence, self.v
        if not (f.active and v.armed and v.landed_state != ON_GROUND):
            return
        breach = f.breach(v.pos[0], v.pos[1], (float(v.home[0]), float(v.home[1])))
        if breach is None:
            if f.breached:
                f.breached = False
                if f.rules.cleared_text:
                    self.text(f.rules.cleared_text, f.rules.severity)
                self._truth_event("fence_cleared")
            return
        if f.breached:
            return
        f.breached = True
        f.breach_count = min(f.breach_count + 1, 65535)
        f.breach_time_ms = self.time_boot_ms()
        if f.rules.sends_status:
            self.send_fence_status()
        for t in ((f.rules.circle_text,) if breach.shape == "home circle"
                  else f.rules.breached_texts):
            self.text(t, f.rules.severity)
        mode = f.action()
        if mode is not None and f.rules.give_up_m is not None and (
            breach.distance_m > f.rules.give_up_m
        ):
            mode = pm.LAND  # ArduCopter: too far outside to come back
        self._truth_event("fence_breach", shape=breach.shape, action=mode or "report")
        if mode is not None and self._set_mode(mode) != ACCEPTED and mode != pm.LAND:
            self._set_mode(pm.LAND)  # ArduCopter: "RTL, if that fails, LAND"

    def _truth_event(self, kind: str, **extra) -> None:
        if self.truth:
            x, y = self.domain_xy()
            self.truth.event(self.sysid, self.v.t, kind, x, y, **extra)

    def _boot_events(self) -> None:
        """Home announced once it is set; ArduPilot's PreArm texts every 30 s of boot
        time while its checks fail; the disarm of a vehicle armed but never flown."""
        if not self.home_sent and self.home_set:
            self.home_sent = True
            self.send_home()
        v = self.v
        if not v.armed and self.p is pm.ARDUPILOT and self.since_boot >= self.next_prearm_text:
            self.next_prearm_text += prearm.PREARM_PERIOD_S
            for f in self.prearm_failures():
                self.text(f"PreArm: {f}", CRITICAL)
        if v.armed and v.landed_state != ON_GROUND:
            self.armed_t = None  # flying: no auto-disarm until it lands (and disarms)
        elif v.armed and self.armed_t is not None and v.t - self.armed_t >= AUTO_DISARM_S:
            v.armed = False
            self.armed_t = None
            self.text(self.p.texts.auto_disarmed)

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
        elif kind == "REQUEST_DATA_STREAM":
            self.streams.request_data_stream(m.req_stream_id, m.req_message_rate, m.start_stop)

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
        if m.get_type() == "COMMAND_INT":
            p = [m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z]
            lat, lon, z, frame = m.x / 1e7, m.y / 1e7, m.z, m.frame
            has_pos = m.x != 0 or m.y != 0
        else:
            p = [m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7]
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
        which is how a ground station tells a reboot from a glitch; it forgets which
        streams were asked for and looks for its fix and home again. While armed,
        ArduPilot reboots only with param6 = 20190226 (FAILED otherwise), PX4 never."""
        if self.v.armed:
            if self.p.reboot_when_armed is None:
                return DENIED
            if _int(p[5]) != self.p.reboot_when_armed:
                return FAILED
        if _int(p[0]) != 1:
            return UNSUPPORTED

        def restart() -> None:
            self.boot_t = self.v.t
            self.v.reboot()
            self.streams.reset()
            self.home_sent = False
            self.next_prearm_text = prearm.PREARM_PERIOD_S
            self.armed_t = None
            self.reached_left = 0
            self.text("Rebooting")

        return ACCEPTED, restart

    def _cmd_arm(self, p, _pos) -> int:
        force = _int(p[1]) == FORCE_ARM
        if p[0] >= 0.5:
            if self.v.armed:
                return ACCEPTED
            failed = [] if force else self.prearm_failures()
            if failed:
                for t in prearm.arm_texts(self.p, failed):
                    self.text(t, CRITICAL)
                return self.p.arm_refused
            self.v.arm()
            self.armed_t = self.v.t
            self.text(self.p.texts.armed)
            if self.p is pm.ARDUPILOT:
                return ACCEPTED, self.send_home  # home is set again where it arms
            return ACCEPTED
        if self.v.landed_state != ON_GROUND and not force:
            return FAILED
        self.v.armed = False
        self.armed_t = None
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
        """ArduPilot: DENIED out of range; param2 = 1 also restarts a stopped or
        completed mission. PX4 1.16 does not handle the command (MISSION_SET_CURRENT
        only)."""
        if not self.p.set_current_command:
            return UNSUPPORTED
        if not self.v.set_current(_int(p[0], -1), reset=_int(p[1]) == 1):
            return DENIED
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
        """The message follows the ACK (HOME_POSITION only once home is set: ArduPilot
        accepts the request before, and sends nothing)."""
        send = self.on_demand.get(_int(p[0], -1))
        if send is None:
            return FAILED if self.p is pm.ARDUPILOT else UNSUPPORTED
        return ACCEPTED, send

    def _cmd_capabilities(self, p, _pos):
        return ACCEPTED, self.send_version

    def _cmd_home(self, p, _pos):
        if not self.home_set:
            return FAILED  # ArduPilot's answer to GET_HOME_POSITION before home
        return ACCEPTED, self.send_home

    def _cmd_interval(self, p, _pos) -> int:
        msg_id = _int(p[0], -1)
        if not self.streams.knows(msg_id):
            if self.p is pm.ARDUPILOT:
                self.text(f"No ap_message for mavlink id ({msg_id})")
                return DENIED
            return UNSUPPORTED
        self.streams.set_interval(msg_id, p[1])
        return ACCEPTED

    def _cmd_speed(self, p, _pos) -> int:
        if not math.isfinite(p[1]) or not 0 < p[1] <= MAX_SPEED_M_S:
            return DENIED
        self.v.speed_override = p[1]
        return ACCEPTED

    # ---- parameters ---------------------------------------------------------------

    def _param_names(self) -> list[str]:
        return [*self.p.params, *self.p.fence.params]

    def _param_value(self, name: str) -> None:
        names = self._param_names()
        if name in self.p.fence.params:
            # Integers: ArduPilot sends the value as a float (its FENCE_ parameters are
            # INT8), PX4 the int32's bytes in the float field.
            n = self.fence.params[name]
            if self.p.fence.bytewise:
                value = struct.unpack("<f", struct.pack("<i", n))[0]
                ptype = mavlink.MAV_PARAM_TYPE_INT32
            else:
                value, ptype = float(n), mavlink.MAV_PARAM_TYPE_INT8
        else:
            attr, factor = self.p.params[name]
            value = getattr(self.v.params, attr) / factor
            ptype = mavlink.MAV_PARAM_TYPE_REAL32
        self.mav.param_value_send(name.encode(), value, ptype, len(names), names.index(name))

    def _set_fence_param(self, m) -> None:
        """PX4 ignores a PARAM_SET whose type is not the parameter's (no echo at all);
        ArduPilot converts whatever comes. A value the stub does not take is not set."""
        if self.p.fence.bytewise:
            if m.param_type != mavlink.MAV_PARAM_TYPE_INT32:
                return
            value = float(struct.unpack("<i", struct.pack("<f", m.param_value))[0])
        else:
            value = m.param_value
        if not self.fence.set_param(m.param_id, value):
            self.ep.counters.rejected_commands += 1
        self._param_value(m.param_id)

    def _param(self, m) -> None:
        kind = m.get_type()
        names = self._param_names()
        if kind == "PARAM_REQUEST_LIST":
            for name in names:
                self._param_value(name)
        elif kind == "PARAM_REQUEST_READ":
            name = m.param_id if m.param_index < 0 else (
                names[m.param_index] if m.param_index < len(names) else ""
            )
            if name in names:
                self._param_value(name)
        elif kind == "PARAM_SET" and m.param_id in self.p.fence.params:
            self._set_fence_param(m)
        elif kind == "PARAM_SET" and m.param_id in self.p.params:
            attr, factor = self.p.params[m.param_id]
            lo, hi = PARAM_RANGES[attr]
            value = m.param_value * factor
            if math.isfinite(value) and value > 0 and lo <= value <= hi:
                setattr(self.v.params, attr, value)
            else:
                self.ep.counters.rejected_commands += 1
            self._param_value(m.param_id)  # echoed, changed or not, as autopilots do
