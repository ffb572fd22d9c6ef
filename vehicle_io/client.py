"""`Vehicle`: the one object a planner uses to fly a vehicle over MAVLink.

    from vehicle_io.client import Vehicle
    from vehicle_io.items import build_waypoint_mission, waypoint_seq

    v = Vehicle.connect("udpout:127.0.0.1:14550", target_system=1, timeout=10,
                        sensor_name="FIELD")
    v.takeoff(20.0)                          # waits for GPS/home, arms, climbs to ~20 m
    items = v.waypoint_mission([(lat, lon, 20.0), ...], acceptance_m=1.0)
    v.upload_mission(items)                  # returns when MISSION_ACK(ACCEPTED)
    v.start_mission()
    while True:
        for ev in v.poll(0.1):               # pump messages, get new events
            if isinstance(ev, Reached):      # ev.seq, ev.reading (SensorReading | None)
                ...
    v.rtl(); v.close()

Threading model: none. Everything runs in the caller's thread. `poll(timeout)` reads
messages for up to `timeout` seconds (returning early once an event arrived) and folds
them into `telemetry`. Blocking calls (`arm`, `upload_mission`, ...) run the same
receive loop until their transaction ends, so telemetry keeps updating while they wait;
events produced meanwhile are kept and returned by the next `poll`. Do not call one
`Vehicle` from two threads.

Errors: every failure raises a `vehicle_io.errors.VehicleIOError` (a `GphtError`) whose
message is one line fit for the user: `NoHeartbeatError`, `WrongSystemIdError`,
`CommandError`, `MissionError`, `MissionRejectedError` (`.result_name`, e.g.
"MAV_MISSION_OUT_OF_BOUNDS"; a refused geofence is one too, e.g. "fence rejected by
system 1: MAV_MISSION_ERROR").

Geofences (`fence.Fence`): `upload_fence`, `download_fence`, `clear_fence` move them with
the same mission protocol (mission type FENCE); `enable_fence(action)` sets the
autopilot's parameters so that it checks the fence and acts on a breach (see
`autopilot`: FENCE_ENABLE / FENCE_TYPE / FENCE_ACTION on ArduPilot, GF_ACTION on PX4).

Mission numbering depends on the autopilot (`v.autopilot.home_is_item0`): on ArduPilot
item 0 is home and waypoint i is seq i+1; on PX4 waypoint i is seq i. `Reached.seq` and
`set_current(seq)` use mission seq numbers; see `items.waypoint_seq`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Sequence
from typing import Any

from .autopilot import Autopilot
from .commands import CommandTx, ParamReadTx, ParamSetTx
from .errors import CommandError, NotReachedError, VehicleIOError
from .fence import Fence, fence_from_items, fence_items
from .items import MissionItem, as_stored, build_waypoint_mission, changed_span
from .link import AUTOPILOT_COMPONENT, DEFAULT_SOURCE_COMPONENT, DEFAULT_SOURCE_SYSTEM, Link
from .mav import mavlink
from .mission import (
    FENCE,
    MISSION,
    MISSION_RETRIES,
    MISSION_TIMEOUT_S,
    ClearTx,
    DownloadTx,
    SetCurrentMessageTx,
    UploadTx,
)
from .telemetry import DEFAULT_RATES_HZ, Event, Telemetry
from .transaction import Transaction

NAN = math.nan
# Re-sends of an unacknowledged command. MAVSDK uses 3; at 20% loss each way a command
# then fails 1.7% of the time, so one lost ACK in a long flight is near certain.
COMMAND_RETRIES = 6
RATES_RETRY_S = 5.0  # how often the streams are asked for again while they do not come
HOME_REQUEST_S = 2.0  # how often HOME_POSITION is asked for until it comes (MAVSDK: 2 s)
ARM_TIMEOUT_S = 60.0  # how long pre-arm refusals are waited out
ARM_RETRY_S = 1.0
ARM_RETRY_RESULTS = (mavlink.MAV_RESULT_FAILED, mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
                     mavlink.MAV_RESULT_DENIED)


class Vehicle:
    """A connected vehicle: telemetry, commands and the mission protocol (see module doc)."""

    DRAIN_AFTER_EVENT = 20

    def __init__(self, link: Link, target_system: int, heartbeat: Any,
                 sensor_name: str | None = None) -> None:  # fmt: skip
        """Use `Vehicle.connect`; this wraps a link that already heard `heartbeat`."""
        self.link = link
        self.target_system = target_system
        self.target_component = AUTOPILOT_COMPONENT
        self.autopilot: Autopilot = Autopilot.from_heartbeat(heartbeat.autopilot)
        self.mav_type: int = heartbeat.type
        self.telemetry = Telemetry(target_system, self.autopilot, sensor_name)
        self._events: list[Event] = []
        self.rate_errors: list[str] = []  # SET_MESSAGE_INTERVAL requests the vehicle refused
        self.rates_hz: dict[int, float] = DEFAULT_RATES_HZ
        self.telemetry.update(heartbeat)

    # --- connection ----------------------------------------------------------------------
    @classmethod
    def connect(
        cls,
        url: str,
        target_system: int = 1,
        timeout: float = 10.0,
        sensor_name: str | None = None,
        *,
        source_system: int = DEFAULT_SOURCE_SYSTEM,
        source_component: int = DEFAULT_SOURCE_COMPONENT,
        rates_hz: dict[int, float] | None = None,
        signing_key: bytes | None = None,
        link_id: int = 0,
    ) -> Vehicle:
        """Open `url`, wait up to `timeout` s for system `target_system`'s HEARTBEAT
        (component 1), detect the autopilot and request telemetry rates.

        `sensor_name`: the NAMED_VALUE_FLOAT name carrying the field reading (None: ignore
        such messages). `rates_hz`: message id -> Hz (default `telemetry.DEFAULT_RATES_HZ`);
        refusals are recorded in `rate_errors`, not raised (not every autopilot streams
        every message). `signing_key`: 32 bytes (`signing.read_key`) to sign everything
        sent and accept only correctly signed messages, on signing link `link_id`.
        Raises `NoHeartbeatError`, `WrongSystemIdError`, `LinkURLError`.
        """
        link = Link(url, source_system, source_component, signing_key=signing_key,
                    link_id=link_id)  # fmt: skip
        return cls.attach(link, target_system, timeout, sensor_name, rates_hz=rates_hz)

    @classmethod
    def attach(
        cls,
        link: Link,
        target_system: int = 1,
        timeout: float = 10.0,
        sensor_name: str | None = None,
        *,
        rates_hz: dict[int, float] | None = None,
    ) -> Vehicle:
        """`connect` on a `Link` already open (a planner opens its link first, so that
        its heartbeat goes out while the rest of it loads). The link is closed if the
        vehicle is not found."""
        early: list[Any] = []
        try:
            hb = link.wait_heartbeat(target_system, timeout, on_message=early.append)
        except VehicleIOError:
            link.close()
            raise
        v = cls(link, target_system, hb, sensor_name)
        for msg in early:
            v._dispatch(msg)
        v.rates_hz = DEFAULT_RATES_HZ if rates_hz is None else rates_hz
        try:
            v.request_rates(v.rates_hz)
        except CommandError as e:
            # Heard, but not answering yet (an autopilot still starting on a busy
            # machine): `wait_ready` asks again until the streams come.
            v.rate_errors.append(str(e))
        except VehicleIOError:
            link.close()
            raise
        return v

    def close(self) -> None:
        self.link.close()

    def __enter__(self) -> Vehicle:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- the receive loop ----------------------------------------------------------------
    def _dispatch(self, msg: Any) -> None:
        self._events.extend(self.telemetry.update(msg))

    def poll(self, timeout: float = 0.0) -> list[Event]:
        """Pump received messages into `telemetry` for up to `timeout` seconds and return
        the events since the last call (`Reached`, `SensorReading`, `ModeChanged`,
        `ArmedChanged`, `StatusText`, `Rebooted`). Returns soon after the first event: it
        then reads only what is already waiting, at most `DRAIN_AFTER_EVENT` messages, so
        a busy link cannot hold an event back. With timeout 0 it never waits."""
        deadline = time.monotonic() + timeout
        drained = 0
        while not self._events or drained < self.DRAIN_AFTER_EVENT:
            if self._events:
                drained += 1
                msg = self.link.recv(0)
            else:
                msg = self.link.recv(max(0.0, deadline - time.monotonic()))
            if msg is None:
                break
            self._dispatch(msg)
        events, self._events = self._events, []
        return events

    def run(self, tx: Transaction, limit_s: float = 120.0) -> Any:
        """Drive a transaction to its end while dispatching telemetry; returns its result.

        `limit_s` is only a backstop: transactions time out on their own retries.
        """
        start = time.monotonic()
        tx.start(start)
        while not tx.done:
            now = time.monotonic()
            if now - start > limit_s:
                raise VehicleIOError(f"{type(tx).__name__} did not finish within {limit_s:g} s")
            tx.tick(now)
            msg = self.link.recv(0.02)
            if msg is not None:
                self._dispatch(msg)
                tx.handle(msg, time.monotonic())
        return tx.result

    def wait_until(self, condition, timeout: float, what: str, quiet: bool = False) -> None:
        """Pump messages until `condition(telemetry)` holds; raises VehicleIOError on
        timeout (with `quiet`, just returns: a plain wait that keeps telemetry fresh)."""
        deadline = time.monotonic() + timeout
        while not condition(self.telemetry):
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                if quiet:
                    return
                raise NotReachedError(
                    f"system {self.target_system}: {what} not reached within {timeout:g} s"
                )
            msg = self.link.recv(min(remaining, 0.1))
            if msg is not None:
                self._dispatch(msg)

    # --- commands ------------------------------------------------------------------------
    def command(self, command: int, *params: float, use_int: bool = False,
                frame: int = mavlink.MAV_FRAME_GLOBAL, timeout: float = 1.0,
                retries: int = COMMAND_RETRIES) -> Any:  # fmt: skip
        """Send a MAV_CMD (COMMAND_LONG, or COMMAND_INT with `use_int`) and wait for its
        ACCEPTED COMMAND_ACK (returned). Raises `CommandError` otherwise."""
        tx = CommandTx(self.link, self.target_system, self.target_component, command, params,
                       use_int=use_int, frame=frame, timeout=timeout,
                       retries=retries)  # fmt: skip
        return self.run(tx)

    def set_param(self, name: str, value: float, *, integer: bool = False) -> None:
        """PARAM_SET a float parameter (with `integer`, an integer one, encoded as the
        autopilot carries integers), confirmed by PARAM_VALUE."""
        self.run(ParamSetTx(self.link, self.target_system, self.target_component, name, value,
                            integer=integer, bytewise=self.autopilot.param_bytewise))

    def get_param(self, name: str) -> float:
        """A parameter's value (PARAM_REQUEST_READ, answered by PARAM_VALUE)."""
        return self.run(ParamReadTx(self.link, self.target_system, self.target_component,
                                    name, bytewise=self.autopilot.param_bytewise))

    def request_rates(self, rates_hz: dict[int, float]) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL for each message id; refusals go to `rate_errors`."""
        for msg_id, hz in rates_hz.items():
            interval_us = -1 if hz <= 0 else 1e6 / hz  # -1 disables the stream
            try:
                self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us)
            except CommandError as e:
                if e.result is None:
                    raise  # no answer at all: the link is broken, not the message
                self.rate_errors.append(str(e))

    def wait_ready(self, timeout: float = 60.0) -> None:
        """Pump until the vehicle has a 3D GPS fix, a position and a home position.

        HOME_POSITION is asked for every `HOME_REQUEST_S` until it comes (as MAVSDK
        does): ArduPilot sends it once when home is set and otherwise only on request,
        and a request made before home was set is answered with nothing."""
        next_request = 0.0
        next_rates = time.monotonic() + RATES_RETRY_S

        def ready(t: Telemetry) -> bool:
            nonlocal next_request, next_rates
            now = time.monotonic()
            if t.home is None and now >= next_request:
                next_request = now + HOME_REQUEST_S
                try:
                    self.request_message(mavlink.MAVLINK_MSG_ID_HOME_POSITION)
                except CommandError:
                    pass  # no answer on a lossy link: asked again in HOME_REQUEST_S
            if (t.position is None or not t.has_fix) and now >= next_rates:
                next_rates = now + RATES_RETRY_S  # the streams it needs never came
                try:
                    self.request_rates(self.rates_hz)
                except CommandError as e:
                    self.rate_errors.append(str(e))
            return t.ready

        what = "GPS fix, position and home"
        try:
            self.wait_until(ready, timeout, what)
        except VehicleIOError:
            t = self.telemetry
            missing = [name for name, ok in (("3D fix", t.has_fix),
                                             ("position", t.position is not None),
                                             ("home", t.home is not None)) if not ok]
            raise VehicleIOError(f"system {self.target_system}: {what} not reached within "
                                 f"{timeout:g} s (no {', no '.join(missing)})") from None

    def request_message(self, msg_id: int) -> None:
        """Ask for one message (MAV_CMD_REQUEST_MESSAGE, or GET_HOME_POSITION where that
        is unsupported); a refusal is not an error, since the answer is the message."""
        try:
            self.command(mavlink.MAV_CMD_REQUEST_MESSAGE, msg_id, retries=1)
        except CommandError as e:
            if e.result == mavlink.MAV_RESULT_UNSUPPORTED and \
                    msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
                self.command(mavlink.MAV_CMD_GET_HOME_POSITION, retries=1)
            elif e.result is None:
                raise

    def arm(self, wait: bool = True, timeout: float = ARM_TIMEOUT_S) -> None:
        """MAV_CMD_COMPONENT_ARM_DISARM(1); with `wait`, until HEARTBEAT shows armed.

        An autopilot refuses to arm (MAV_RESULT_FAILED or TEMPORARILY_REJECTED) while
        its pre-arm checks are pending, for some seconds after the GPS fix on a real
        ArduCopter: see `until_accepted`. While SYS_STATUS says the pre-arm checks fail,
        nothing is sent (as a ground station waits for "ready to fly")."""
        deadline = time.monotonic() + timeout
        self.until_accepted(lambda: self._arm_once(deadline), deadline,
                            lambda: f"armable within {timeout:g} s")
        if wait:
            self.wait_until(lambda t: t.armed, 10.0, "armed")

    def _arm_once(self, deadline: float) -> None:
        """One arming command, once SYS_STATUS no longer says it would be refused."""
        self.await_prearm(deadline)
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def await_prearm(self, deadline: float) -> None:
        """Wait while SYS_STATUS reports the pre-arm checks failing, until shortly before
        `deadline`: an arming command then would only be refused. Time enough is left to
        send it anyway, so that a refusal that lasts is named by the autopilot's reply."""
        left = deadline - 2 * ARM_RETRY_S - time.monotonic()
        self.wait_until(lambda t: t.prearm_ok is not False, max(0.0, left), "", quiet=True)

    def until_accepted(self, send: Callable[[], None], deadline: float,
                       what: Callable[[], str]) -> None:
        """Run `send` (a command) until the autopilot accepts it. A refusal that means
        "not yet" (FAILED, TEMPORARILY_REJECTED, DENIED: pre-arm checks pending, or an
        estimator still settling after a reboot) is retried every `ARM_RETRY_S`, and is
        final only at `deadline`, named with the autopilot's own last `PreArm:`/`Arm:`
        text."""
        while True:
            try:
                send()
                return
            except CommandError as e:
                if e.result not in ARM_RETRY_RESULTS:
                    raise
                if time.monotonic() + ARM_RETRY_S > deadline:
                    why = self.telemetry.last_prearm or str(e)
                    raise CommandError(f"system {self.target_system} not {what()}: {why}",
                                       result=e.result) from None
                self.wait_until(lambda _t: False, ARM_RETRY_S, "", quiet=True)

    def disarm(self) -> None:
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)

    def set_mode(self, role: str, wait: bool = True, timeout: float = 5.0) -> None:
        """Switch to the mode playing `role` ("mission", "guided", "hold", "rtl", "land",
        "takeoff") with MAV_CMD_DO_SET_MODE as MAVSDK sends it; with `wait`, until the
        HEARTBEAT shows it."""
        name = self.autopilot.mode_name(role)
        self.command(mavlink.MAV_CMD_DO_SET_MODE,
                     *self.autopilot.set_mode_params(role, bool(self.telemetry.armed)))
        if wait:
            self.wait_until(lambda t: t.mode == name, timeout, f"mode {name}")

    def takeoff(self, alt: float, wait: bool = True, timeout: float = 120.0,
                arm_timeout: float = ARM_TIMEOUT_S) -> None:
        """Take off to `alt` metres above home, the autopilot's way, arming if needed.

        ArduPilot: GUIDED, arm, NAV_TAKEOFF(param7 = alt). PX4: MIS_TAKEOFF_ALT = alt, arm,
        NAV_TAKEOFF without altitude. Waits for `wait_ready` first, and for the pre-arm
        checks up to `arm_timeout` (see `arm`). With `wait`, returns once the relative
        altitude is within 5% (at least 0.5 m) of `alt`.
        """
        ap = self.autopilot
        self.wait_ready()
        if ap.takeoff_alt_param:
            self.set_param(ap.takeoff_alt_param, alt)
        deadline = time.monotonic() + arm_timeout

        def arm_and_take_off() -> None:
            # Again on each try: a vehicle refusing take-off may have left the mode or
            # disarmed itself meanwhile (ArduCopter disarms an idle vehicle).
            if ap.takeoff_mode and self.telemetry.mode_role != ap.takeoff_mode:
                self.set_mode(ap.takeoff_mode)
            if not self.telemetry.armed:
                # The accepted ACK is the proof: both autopilots arm before they answer.
                # Waiting for an armed HEARTBEAT too could miss it on a lossy link: at a
                # high speedup the vehicle may disarm itself (idle) before one gets
                # through, and a refused take-off below re-arms it.
                self._arm_once(deadline)
            if ap.takeoff_alt_param:
                self.command(mavlink.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, NAN)
            else:
                self.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt)

        def what() -> str:
            stage = "able to take off" if self.telemetry.armed else "armable"
            return f"{stage} within {arm_timeout:g} s"

        self.until_accepted(arm_and_take_off, deadline, what)
        if wait:
            margin = max(0.5, 0.05 * alt)
            self.wait_until(
                lambda t: t.position is not None and t.position.rel_alt >= alt - margin,
                timeout, f"take-off altitude {alt:g} m",
            )  # fmt: skip

    def start_mission(self) -> None:
        """Fly the uploaded mission: mission mode (AUTO / AUTO.MISSION); on ArduPilot also
        MAV_CMD_MISSION_START, as QGroundControl and MAVProxy do."""
        self.set_mode("mission")
        if self.autopilot.starts_with_mission_start:
            self.command(mavlink.MAV_CMD_MISSION_START, 0, 0)

    def set_speed(self, m_s: float) -> None:
        """Cruise ground speed for waypoint legs (MAV_CMD_DO_CHANGE_SPEED, speed type 1:
        ground speed), as both autopilots take it in mission mode."""
        self.command(mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, m_s, -1)

    def set_current(self, seq: int) -> None:
        """Make mission item `seq` the next one flown: MAV_CMD_DO_SET_MISSION_CURRENT, or
        MISSION_SET_CURRENT where the command is unsupported."""
        try:
            # param2 = 1 resets a finished mission, so ArduPilot flies it again from `seq`
            self.command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, seq, 1)
        except CommandError as e:
            if e.result not in (mavlink.MAV_RESULT_UNSUPPORTED, mavlink.MAV_RESULT_DENIED):
                raise
            self.run(SetCurrentMessageTx(self.link, self.target_system, self.target_component,
                                         seq))  # fmt: skip

    def rtl(self, wait: bool = True, timeout: float = 5.0) -> None:
        """Return to launch (MAV_CMD_NAV_RETURN_TO_LAUNCH, or the RTL mode if unsupported);
        with `wait`, until the HEARTBEAT shows the RTL mode (not until it has landed: see
        `wait_landed`)."""
        self._command_or_mode(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, "rtl", wait, timeout)

    def land(self, wait: bool = True, timeout: float = 5.0) -> None:
        """Land where it is (MAV_CMD_NAV_LAND, or the LAND mode if unsupported); with
        `wait`, until the HEARTBEAT shows the LAND mode."""
        self._command_or_mode(mavlink.MAV_CMD_NAV_LAND, "land", wait, timeout)

    def _command_or_mode(self, command: int, role: str, wait: bool, timeout: float) -> None:
        try:
            self.command(command, 0, 0, 0, NAN, 0, 0, 0)
        except CommandError as e:
            if e.result != mavlink.MAV_RESULT_UNSUPPORTED:
                raise
            self.set_mode(role, wait=False)
        if wait:
            name = self.autopilot.mode_name(role)
            self.wait_until(lambda t: t.mode == name, timeout, f"mode {name}")

    def wait_landed(self, timeout: float = 300.0) -> None:
        """Pump until EXTENDED_SYS_STATE says ON_GROUND, or, for a vehicle that never
        reports a landed state, until it disarms (both autopilots disarm after landing)."""

        def landed(t: Telemetry) -> bool:
            if t.landed_state == mavlink.MAV_LANDED_STATE_UNDEFINED:
                return t.armed is False
            return t.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND

        self.wait_until(landed, timeout, "landed")

    # --- missions ------------------------------------------------------------------------
    def waypoint_mission(self, points: Iterable[Sequence[float]],
                         acceptance_m: float) -> list[MissionItem]:  # fmt: skip
        """`items.build_waypoint_mission` for this vehicle's autopilot and home."""
        return build_waypoint_mission(points, self.autopilot, acceptance_m, self.telemetry.home)

    def upload_mission(self, items: Sequence[MissionItem], *, timeout: float = MISSION_TIMEOUT_S,
                       retries: int = MISSION_RETRIES, span: tuple[int, int] | None = None,
                       mission_type: int = MISSION) -> int:  # fmt: skip
        """Upload `items` (seq 0..n-1, home first on ArduPilot); returns the count once the
        vehicle answers MISSION_ACK(ACCEPTED). Raises `MissionRejectedError` (error ACK) or
        `MissionError` (timeout, protocol error). `timeout` is per step (devguide: 1.5 s);
        `retries` is how many timeouts in a row are tolerated. With `span = (a, b)` only
        items a..b go up (MISSION_WRITE_PARTIAL_LIST; see `update_mission`).
        `mission_type`: MAV_MISSION_TYPE_MISSION, or FENCE / RALLY for items of that type."""
        ids = (self.link, self.target_system, self.target_component)
        return self.run(UploadTx(*ids, items, timeout=timeout, retries=retries, span=span,
                                 mission_type=mission_type))  # fmt: skip

    def update_mission(self, on_board: Sequence[MissionItem] | None,
                       items: Sequence[MissionItem]) -> str:
        """Make the vehicle's mission `items`, knowing it holds `on_board` (None: not
        known). Sends only the changed items where the autopilot takes partial writes
        and the length is unchanged, else the whole mission. Returns what was done:
        "unchanged", "partial A..B" or "full"."""
        span = None
        if on_board is not None and len(on_board) == len(items):
            span = changed_span(on_board, items)
            if span is None:
                return "unchanged"
            if not self.autopilot.partial_writes:
                span = None
        self.upload_mission(items, span=span)
        return "full" if span is None else f"partial {span[0]}..{span[1]}"

    def holds_mission(self, items: Sequence[MissionItem]) -> bool:
        """Whether the vehicle's mission is `items`, as its autopilot keeps them
        (`items.as_stored`; ArduPilot's item 0 is its own home, not compared). Raises
        what `download_mission` raises."""
        ap = self.autopilot
        got = [as_stored(it, ap) for it in self.download_mission()]
        want = [as_stored(it, ap) for it in items]
        skip = 1 if ap.home_is_item0 else 0
        return len(got) == len(want) and got[skip:] == want[skip:]

    def download_mission(self, *, timeout: float = MISSION_TIMEOUT_S,
                         retries: int = MISSION_RETRIES,
                         mission_type: int = MISSION) -> list[MissionItem]:  # fmt: skip
        """The vehicle's current mission, as `MissionItem`s (home first on ArduPilot), or
        its items of another `mission_type`."""
        ids = (self.link, self.target_system, self.target_component)
        return self.run(DownloadTx(*ids, timeout=timeout, retries=retries,
                                   mission_type=mission_type))  # fmt: skip

    def clear_mission(self, *, timeout: float = MISSION_TIMEOUT_S,
                      retries: int = MISSION_RETRIES, mission_type: int = MISSION) -> None:
        """MISSION_CLEAR_ALL (of `mission_type`), confirmed by MISSION_ACK(ACCEPTED)."""
        ids = (self.link, self.target_system, self.target_component)
        self.run(ClearTx(*ids, timeout=timeout, retries=retries, mission_type=mission_type))

    # --- geofence ------------------------------------------------------------------------
    def upload_fence(self, fence: Fence, **kw: Any) -> int:
        """Upload `fence` as a FENCE mission (an empty fence clears the vehicle's);
        returns the item count. A refusal raises `MissionRejectedError` naming the
        MAV_MISSION_RESULT; the vehicle then keeps its old fence. `kw`: `timeout`,
        `retries` as for `upload_mission`."""
        return self.upload_mission(fence_items(fence), mission_type=FENCE, **kw)

    def download_fence(self, **kw: Any) -> Fence:
        """The vehicle's geofence (`MissionError` if it holds shapes a `Fence` cannot,
        such as inclusion circles)."""
        return fence_from_items(self.download_mission(mission_type=FENCE, **kw))

    def clear_fence(self, **kw: Any) -> None:
        """Remove the vehicle's geofence (MISSION_CLEAR_ALL of type FENCE)."""
        self.clear_mission(mission_type=FENCE, **kw)

    def enable_fence(self, action: str = "rtl") -> None:
        """Make the vehicle check its uploaded geofence and, on a breach, do `action`:
        "report" (tell and fly on), "rtl" or "land" (PX4 also "hold"). ArduPilot:
        FENCE_ACTION, then FENCE_TYPE with the polygon bit added to the fences already
        configured (an altitude ceiling stays), then FENCE_ENABLE = 1. Fences that were
        off lose FENCE_TYPE's circle round home first: Copter's default type has it, at
        a radius of 150 m, which FENCE_ENABLE = 1 would switch on and which cuts any area
        wider than that (ArduCopter SITL left a site survey for RTL: "Circle fence
        breached"). PX4: GF_ACTION (its fence is checked whenever one is uploaded and
        the action is not None). Each parameter is confirmed by its PARAM_VALUE echo
        (else `CommandError`)."""
        ap = self.autopilot
        actions = ap.fence_actions or {}
        if action not in actions:
            raise ValueError(f"{ap.name} has no fence action {action!r} "
                             f"(actions: {', '.join(actions)})")
        self.set_param(ap.fence_action_param, actions[action], integer=True)
        if ap.fence_type_param:
            kinds = int(self.get_param(ap.fence_type_param))
            if ap.fence_enable_param and not int(self.get_param(ap.fence_enable_param)):
                kinds &= ~ap.fence_circle_bit
            self.set_param(ap.fence_type_param, kinds | ap.fence_type_bit, integer=True)
        if ap.fence_enable_param:
            self.set_param(ap.fence_enable_param, 1, integer=True)
