"""The simulated multicopter: point-mass physics, flight modes and mission execution.

Pure and deterministic: no sockets, no clocks, no MAVLink encoding. The vehicle lives
in a local East-North-Up frame in metres whose origin is the scenario origin on the
ground; `step(dt)` advances simulated time by one fixed physics step and returns the
events (items reached, landings, status texts) for the MAVLink side to report.

Missions follow each autopilot (docs/sitl-behaviours.md). The item being flown is a
loaded copy (`nav`), as in ArduPilot's AP_Mission. ArduPilot's mission is written item
by item as an upload arrives (`truncate`, `write_item`); in AUTO its change detector
restarts the current item when it or the two after it change. Its mission state is
stopped, running or complete: a completed mission stays complete through new uploads,
and a new current item waits, stopped, for MISSION_START. PX4 replaces a mission whole
(`replace_mission`), starting at the item flagged current.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_stub import personality as pm

NAV_WAYPOINT = mavlink.MAV_CMD_NAV_WAYPOINT
NAV_LOITER_UNLIM = mavlink.MAV_CMD_NAV_LOITER_UNLIM
NAV_LOITER_TIME = mavlink.MAV_CMD_NAV_LOITER_TIME
NAV_RTL = mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH
NAV_LAND = mavlink.MAV_CMD_NAV_LAND
NAV_TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF
DO_CHANGE_SPEED = mavlink.MAV_CMD_DO_CHANGE_SPEED
NAV_COMMANDS = {NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TIME, NAV_RTL, NAV_LAND, NAV_TAKEOFF}
MISSION_COMMANDS = NAV_COMMANDS | {DO_CHANGE_SPEED}

ON_GROUND = mavlink.MAV_LANDED_STATE_ON_GROUND
IN_AIR = mavlink.MAV_LANDED_STATE_IN_AIR
TAKING_OFF = mavlink.MAV_LANDED_STATE_TAKEOFF
LANDING = mavlink.MAV_LANDED_STATE_LANDING

TOUCHDOWN_M = 0.05
LAND_SPEED_M_S = 1.0


@dataclass
class Params:
    """Tunables in SI units; the personality maps its parameter names onto these."""

    speed: float = 10.0
    accel: float = 5.0
    climb: float = 3.0
    acceptance: float = 1.0
    takeoff_alt: float = 10.0
    rtl_alt: float = 15.0


@dataclass
class MissionItem:
    """One MISSION_ITEM_INT as stored; `target` is its (east, north, up) in metres, with
    None for a coordinate the item leaves open (lat/lon 0 or relative altitude 0)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = 0
    target: tuple[float | None, float | None, float | None] = (None, None, None)


def _content(it: MissionItem) -> tuple:
    """What an item asks for, without its place in an upload (seq, current flag); NaN
    parameters compare equal."""
    values = (it.param1, it.param2, it.param3, it.param4, it.z)
    return (it.frame, it.command, it.autocontinue, it.x, it.y,
            *(None if math.isnan(v) else v for v in values))  # fmt: skip


def _contents(items: list[MissionItem]) -> list[tuple]:
    return [_content(it) for it in items]


@dataclass
class Event:
    kind: str  # "reached", "landed", "text", "mission_done"
    seq: int = -1
    text: str = ""
    severity: int = mavlink.MAV_SEVERITY_INFO


@dataclass
class Vehicle:
    """State and behaviour of one multicopter."""

    home: tuple[float, float]  # east, north of the take-off point, metres
    params: Params = field(default_factory=Params)
    personality: pm.Personality = pm.ARDUPILOT
    t: float = 0.0

    def __post_init__(self) -> None:
        self.pos = [self.home[0], self.home[1], 0.0]
        self.vel = [0.0, 0.0, 0.0]
        self.yaw = 0.0
        self.armed = False
        self.mode = self.initial_mode
        self.landed_state = ON_GROUND
        self.mission: list[MissionItem] = []
        self.current = self.personality.first_seq
        self.mission_started = False
        self.mission_done = False
        self.stopped = False  # ArduPilot: a new current item waits for MISSION_START
        self.nav: MissionItem | None = None  # the item being flown, as loaded
        self._upcoming: tuple = ()  # the items from nav on, when it was loaded
        self._written = False  # ArduPilot: items were stored since the last check
        self.speed_override: float | None = None
        self.hold: tuple[float, float, float] | None = None  # GUIDED / LOITER target
        self._hold_until: float | None = None  # loiter time of the current item
        self._item_reached = False
        self._rtl_phase = ""
        self.air_time = 0.0

    @property
    def initial_mode(self) -> str:
        return pm.LOITER if self.personality is pm.PX4 else pm.STABILIZE

    # ---- commands -------------------------------------------------------------------

    def arm(self) -> bool:
        if self.armed:
            return True
        self.armed = True
        return True

    def disarm(self) -> bool:
        if self.landed_state != ON_GROUND:
            return False
        self.armed = False
        return True

    def set_mode(self, mode: str) -> bool:
        if mode == pm.AUTO and self.mode != pm.AUTO:
            self._enter_item()
        if mode == pm.RTL:
            self._rtl_phase = "climb"
        if mode in (pm.GUIDED, pm.LOITER, pm.ALT_HOLD, pm.POSCTL, pm.ALTCTL, pm.STABILIZE):
            self.hold = (self.pos[0], self.pos[1], self.pos[2])
        self.mode = mode
        return True

    def takeoff(self, alt: float) -> bool:
        """Climb to `alt` metres above home (GUIDED on ArduPilot, TAKEOFF mode on PX4)."""
        if not self.armed:
            return False
        if self.personality is pm.PX4:
            self.mode = pm.TAKEOFF
        elif self.mode != pm.GUIDED:
            return False
        self.hold = (self.pos[0], self.pos[1], alt)
        if self.landed_state == ON_GROUND:
            self.landed_state = TAKING_OFF
        return True

    def reposition(self, east: float, north: float, up: float) -> bool:
        if not self.armed or self.landed_state == ON_GROUND:
            return False
        self.mode = pm.GUIDED if self.personality is pm.ARDUPILOT else pm.LOITER
        self.hold = (east, north, up)
        return True

    def start_mission(self) -> bool:
        """MISSION_START, or AUTO while armed: start or resume (a completed mission
        starts again from its first item)."""
        if not self.mission or not self.armed:
            return False
        if self.current < self.personality.first_seq or self.mission_done:
            self.current = self.personality.first_seq
            self.mission_done = False
        self.stopped = False
        self.mode = pm.AUTO
        self._enter_item()
        return True

    def set_current(self, seq: int, reset: bool = False) -> bool:
        """Make item `seq` current (0 means the first). ArduPilot flies to it at once
        only while its mission runs, or with `reset` (DO_SET_MISSION_CURRENT param2 =
        1); otherwise the mission stops there until it is started."""
        if not 0 <= seq < max(len(self.mission), 1):
            return False
        self.current = max(seq, self.personality.first_seq)
        running = self.mode == pm.AUTO and not self.mission_done and not self.stopped
        self.mission_done = False
        if self.personality is pm.ARDUPILOT and not running and not reset:
            self.stopped = True
        elif reset:
            self.stopped = False
        if self.mode == pm.AUTO:
            self._enter_item()
        return True

    def reboot(self) -> None:
        """An autopilot restart in the air: both autopilots keep their mission in
        storage, but forget where they were in it; the vehicle holds where it is (the
        simulator keeps it flying, so a planner can be tested on taking it up again)."""
        self.current = self.personality.first_seq
        self.mission_started = self.mission_done = self.stopped = False
        self.nav = None
        if self.landed_state == ON_GROUND:
            self.armed = False  # a restart disarms; only the air spares the simulation
            self.set_mode(self.initial_mode)
        else:
            self.set_mode(pm.LOITER)

    def replace_mission(self, items: list[MissionItem]) -> None:
        """PX4: a whole new mission, once its upload is complete. An unchanged mission
        changes nothing; otherwise it starts at the item flagged current, or else at
        the old current index (clamped); in AUTO the vehicle flies on to it."""
        if _contents(items) == _contents(self.mission):
            return
        flagged = [it.seq for it in items if it.current]
        if flagged and self.personality.current_flag:
            self.current = flagged[-1]
        else:
            self.current = min(max(self.current, self.personality.first_seq),
                               max(len(items) - 1, 0))  # fmt: skip
        self.mission = items
        self.mission_done = False
        if self.mode == pm.AUTO:
            self._enter_item()

    def truncate(self, count: int) -> None:
        """ArduPilot's MISSION_COUNT: the stored mission is cut to `count` items at once."""
        del self.mission[count:]
        self._written = True

    def write_item(self, item: MissionItem) -> bool:
        """ArduPilot: store one uploaded item in place, or after the last one."""
        if item.seq < len(self.mission):
            self.mission[item.seq] = item
        elif item.seq == len(self.mission):
            self.mission.append(item)
        else:
            return False
        self._written = True
        return True

    def clear_mission(self) -> bool:
        """MISSION_CLEAR_ALL; ArduPilot refuses while armed and flying its mission."""
        if self.personality is pm.ARDUPILOT and self.armed and self.running:
            return False
        self.mission = []
        self.current = self.personality.first_seq
        self.mission_done = self.stopped = False
        return True

    @property
    def running(self) -> bool:
        return (self.mode == pm.AUTO and self.mission_started and not self.mission_done
                and not self.stopped)  # fmt: skip

    @property
    def loaded(self) -> bool:
        """ArduPilot reports item 0 as current until one is loaded."""
        return self.nav is not None or self.stopped or self.mission_done

    def mission_state(self) -> int:
        """MISSION_CURRENT.mission_state as ArduPilot reports it (it never says PAUSED:
        a mission left in another mode is stopped)."""
        if len(self.mission) <= self.personality.first_seq:
            return mavlink.MISSION_STATE_NO_MISSION
        if self.mission_done:
            return mavlink.MISSION_STATE_COMPLETE
        if self.running:
            return mavlink.MISSION_STATE_ACTIVE
        return mavlink.MISSION_STATE_NOT_STARTED

    # ---- simulation -----------------------------------------------------------------

    def step(self, dt: float) -> list[Event]:
        events: list[Event] = []
        self.t += dt
        target = None
        descend = False
        if self.armed:
            if self.mode == pm.AUTO:
                target, descend = self._auto(events)
            elif self.mode == pm.RTL:
                target, descend = self._rtl()
            elif self.mode == pm.LAND:
                target, descend = (self.pos[0], self.pos[1], 0.0), True
            else:
                target = self.hold
                if self.mode == pm.TAKEOFF and target and abs(self.pos[2] - target[2]) < 0.3:
                    self.mode = pm.LOITER  # PX4 holds after take-off
        if target is not None:
            self._move(target, dt, descend)
        else:
            self.vel = [0.0, 0.0, 0.0]
        if self.landed_state != ON_GROUND:
            self.air_time += dt
        self._update_landed(events, target, descend)
        return events

    def _move(self, target: tuple[float, float, float], dt: float, descend: bool) -> None:
        p = self.params
        speed = self.speed_override or p.speed
        de, dn = target[0] - self.pos[0], target[1] - self.pos[1]
        dist = math.hypot(de, dn)
        # Climb off the ground before moving sideways, as a real take-off does.
        if self.pos[2] < 1.0 and target[2] > self.pos[2] and self.landed_state != IN_AIR:
            dist_eff = 0.0
        else:
            dist_eff = dist
        v_des = min(speed, math.sqrt(2.0 * p.accel * dist_eff)) if dist_eff > 1e-6 else 0.0
        ue, un = (de / dist, dn / dist) if dist > 1e-9 else (0.0, 0.0)
        ve, vn = v_des * ue, v_des * un
        dve, dvn = ve - self.vel[0], vn - self.vel[1]
        dv = math.hypot(dve, dvn)
        if dv > p.accel * dt:
            s = p.accel * dt / dv
            dve, dvn = dve * s, dvn * s
        self.vel[0] += dve
        self.vel[1] += dvn
        step = math.hypot(self.vel[0], self.vel[1]) * dt
        if dist_eff > 0.0 and step >= dist:
            self.pos[0], self.pos[1] = target[0], target[1]
            self.vel[0] = self.vel[1] = 0.0
        else:
            self.pos[0] += self.vel[0] * dt
            self.pos[1] += self.vel[1] * dt
        du = target[2] - self.pos[2]
        vmax = LAND_SPEED_M_S if descend and du < 0 else p.climb
        vu = math.copysign(min(vmax, math.sqrt(2.0 * p.accel * abs(du))), du)
        self.vel[2] += max(-p.accel * dt, min(p.accel * dt, vu - self.vel[2]))
        if abs(self.vel[2] * dt) >= abs(du):
            self.pos[2], self.vel[2] = target[2], 0.0
        else:
            self.pos[2] += self.vel[2] * dt
        self.pos[2] = max(self.pos[2], 0.0)
        if step > 1e-6:
            self.yaw = math.atan2(self.vel[0], self.vel[1])

    def _update_landed(self, events: list[Event], target, descend: bool) -> None:
        if self.landed_state == ON_GROUND:
            if self.armed and self.pos[2] > TOUCHDOWN_M:
                self.landed_state = TAKING_OFF
            return
        if self.landed_state == TAKING_OFF and (target is None or self.pos[2] >= target[2] - 0.3):
            self.landed_state = IN_AIR
        if descend and self.landed_state == IN_AIR:
            self.landed_state = LANDING
        if self.landed_state == LANDING and not descend:
            self.landed_state = IN_AIR
        if descend and self.pos[2] <= TOUCHDOWN_M:
            self.pos[2] = 0.0
            self.vel = [0.0, 0.0, 0.0]
            self.landed_state = ON_GROUND
            self.armed = False  # both autopilots disarm on landing
            events.append(Event("landed"))
            events.append(Event("text", text=self.personality.texts.landed))
            item = self.nav
            if self.mode == pm.AUTO and item is not None and not self.mission_done:
                if item.command in (NAV_LAND, NAV_RTL):
                    self._advance(events, item)

    # ---- mission execution ----------------------------------------------------------

    def _enter_item(self) -> None:
        self._hold_until = None
        self._item_reached = False
        self._rtl_phase = "climb"
        self.hold = (self.pos[0], self.pos[1], self.pos[2])
        ok = 0 <= self.current < len(self.mission)
        self.nav = self.mission[self.current] if ok else None
        self._upcoming = self._next_items()

    def _next_items(self) -> tuple:
        return tuple(_content(it) for it in self.mission[self.current:self.current + 3])

    def _watch_mission(self, events: list[Event]) -> None:
        """ArduCopter's mission change detector (AP_Mission_ChangeDetector): when the
        current item or the two after it changed, restart the current item from the
        new mission, or say it cannot (the mission no longer reaches it)."""
        upcoming = self._next_items()
        if upcoming == self._upcoming:
            return
        self._upcoming = upcoming
        critical = mavlink.MAV_SEVERITY_CRITICAL
        if self.current < len(self.mission):
            self._enter_item()
            events.append(Event("text", text="Auto mission changed, restarted command",
                                severity=critical))  # fmt: skip
        else:
            events.append(Event("text", severity=critical,
                                text="Auto mission changed but failed to restart command"))

    def _resolve(self, item: MissionItem) -> tuple[float, float, float]:
        e, n, u = item.target
        return (
            self.pos[0] if e is None else e,
            self.pos[1] if n is None else n,
            self.pos[2] if u is None else u,
        )

    def _auto(self, events: list[Event]) -> tuple[tuple[float, float, float] | None, bool]:
        if self._written and self.running:
            self._written = False
            self._watch_mission(events)
        item = self.nav
        if self.mission_done or self.stopped or item is None:
            return self.hold, False
        self.mission_started = True
        if item.command == DO_CHANGE_SPEED:
            if item.param2 > 0:
                self.speed_override = item.param2
            return self._advance(events, item), False
        if item.command == NAV_RTL:
            return self._rtl()  # completed by the touchdown, in _update_landed
        target = self._resolve(item)
        if item.command == NAV_TAKEOFF:
            target = (self.pos[0], self.pos[1], target[2]) if item.target[0] is None else target
            if not self._item_reached and abs(self.pos[2] - target[2]) <= 0.5:
                self._reach(events, item)
                return self._advance(events, item), False
            return target, False
        if item.command == NAV_LAND:
            horiz = math.hypot(target[0] - self.pos[0], target[1] - self.pos[1])
            if horiz > self.params.acceptance:
                return (target[0], target[1], self.pos[2]), False
            return (target[0], target[1], 0.0), True
        # Waypoints and loiters: go there, report, then wait out the hold time.
        if not self._item_reached:
            radius = item.param2 if item.command == NAV_WAYPOINT and item.param2 > 0 else (
                self.params.acceptance
            )
            horiz = math.hypot(target[0] - self.pos[0], target[1] - self.pos[1])
            if horiz <= radius and abs(target[2] - self.pos[2]) <= max(radius, 0.5):
                self._reach(events, item)
                if item.command == NAV_LOITER_UNLIM:
                    self.hold = target
                    return target, False
                hold_s = item.param1 if item.command in (NAV_WAYPOINT, NAV_LOITER_TIME) else 0
                self._hold_until = self.t + max(hold_s, 0.0)
            return target, False
        if item.command == NAV_LOITER_UNLIM:
            return target, False
        if self._hold_until is not None and self.t + 1e-9 >= self._hold_until:
            return self._advance(events, item), False
        return target, False

    def _reach(self, events: list[Event], item: MissionItem) -> None:
        self._item_reached = True
        events.append(Event("reached", seq=item.seq))

    def _advance(self, events: list[Event], item: MissionItem):
        if not self._item_reached:
            self._reach(events, item)
        if self.current + 1 >= len(self.mission):
            self.mission_done = True
            self.hold = (self.pos[0], self.pos[1], self.pos[2])
            events.append(Event("mission_done", seq=item.seq))
            if self.personality.texts.mission_done:
                events.append(Event("text", text=self.personality.texts.mission_done))
            if self.personality is pm.PX4:
                self.mode = pm.LOITER
            return self.hold
        self.current += 1
        self._enter_item()
        return self.hold

    def _rtl(self) -> tuple[tuple[float, float, float], bool]:
        p = self.params
        alt = max(self.pos[2], p.rtl_alt)
        if self._rtl_phase in ("", "climb"):
            self._rtl_phase = "climb"
            if self.pos[2] >= p.rtl_alt - 0.3 or self.landed_state == ON_GROUND:
                self._rtl_phase = "return"
            return (self.pos[0], self.pos[1], p.rtl_alt), False
        if self._rtl_phase == "return":
            if math.hypot(self.home[0] - self.pos[0], self.home[1] - self.pos[1]) < 0.5:
                self._rtl_phase = "land"
            return (self.home[0], self.home[1], alt), False
        return (self.home[0], self.home[1], 0.0), True
