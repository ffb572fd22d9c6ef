"""`gpht plan`: one vehicle's planner process, flying its agent's part of Algorithm 1.

The loop: take off, upload the remaining plan as a waypoint mission and start it; then,
at each MISSION_ITEM_REACHED, take the reading there, run the agent step (the same
`planner.core.agent.step` the offline simulator runs) and, if the remaining plan changed,
upload it again and make its first point the current item, so the vehicle flies on
without stopping and never goes back to a point it has measured. Peers' messages are
read without waiting and given to the next step. Everything is written to the SQLite
store before the planner acts on it; a restarted planner resumes from it.

Its jobs each have a module: `planner.flight.uploading` (the mission on the vehicle),
`matching` (reached events to planned points, points to readings), `progress` (points
passed unreported), `stepping` (the agent step, stored before it is acted on), `sensing`
(readings streamed on the way, for a method that senses) and `watching` (the link, the
streams, the track, the mode). `restore` rebuilds a restarted
planner's state, `store` is the SQLite store, `peers` the radio link to the team.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from planner.core import nofly
from planner.core.agent import AgentConfig, AgentState, new_agent
from planner.errors import GphtError, InputError
from planner.flight.fences import FENCE_ACTION, fence_of
from planner.flight.matching import NEAR_M, Matching
from planner.flight.peers import PeerLink
from planner.flight.progress import Progress
from planner.flight.readings import Tagger
from planner.flight.restore import rebuild
from planner.flight.sensing import Sensing
from planner.flight.stepping import Stepping
from planner.flight.store import Store
from planner.flight.uploading import Uploading
from planner.flight.watching import Watching
from planner.recording.rerun_log import AgentLogger
from planner.scenario import Scenario, field_of, homes, initial_plans
from vehicle_io.client import Vehicle
from vehicle_io.errors import CommandError, MissionRejectedError, NotReachedError, VehicleIOError
from vehicle_io.geodesy import GeoFrame
from vehicle_io.link import Link
from vehicle_io.missionfiles import write_plan
from vehicle_io.telemetry import Reached, Rebooted, StatusText

COMMAND_ATTEMPTS = 5


@dataclass(frozen=True)
class PlanOptions:
    """How to reach the vehicle and the peers, and where to write."""

    agent: int
    connect: str
    out: Path
    system_id: int | None = None  # the vehicle's MAVLink system id (default: the agent)
    listen: tuple[str, int] | None = None
    peers: tuple[tuple[str, int], ...] = ()
    peer_key: bytes | None = None
    signing_key: bytes | None = None
    run_id: str = "local"
    heartbeat_timeout: float = 15.0
    rerun: AgentLogger | None = None  # Rerun recording, or None when it is off
    virtual_sensor: bool = False  # sample the scenario's field (a vehicle without sensor)
    arm_timeout: float = 60.0  # how long pre-arm refusals are waited out
    link: Link | None = None  # `connect` already opened (see `gpht plan`), else opened here


@dataclass
class Planner(Uploading, Matching, Progress, Stepping, Sensing, Watching):
    """One vehicle's planner process. Its jobs are in their own modules (mixins, each with
    its own state): `Uploading` the mission, `Matching` reached events to planned points
    and readings, `Progress` catching points passed unreported, `Stepping` the agent on
    each measurement, `Sensing` the readings streamed on the way, `Watching` the link
    and the vehicle. This class holds what they
    share, resumes from the store, and runs the process: take-off, the loop, the way
    home and the outputs."""

    scenario: Scenario
    options: PlanOptions
    store: Store = field(init=False)
    state: AgentState = field(init=False)
    vehicle: Vehicle | None = None
    rebooted: bool = False
    last_text: str | None = None  # the vehicle's latest STATUSTEXT: why it left, if it did
    plan_version: int = 0  # the stored plan version the state's plan is
    # Seconds, on the clock the vehicle's receive times use (vehicle_io stamps messages
    # with time.monotonic): a test gives its own, so timing logic runs without sleeping.
    clock: Callable[[], float] = time.monotonic

    def __post_init__(self) -> None:
        s, o = self.scenario, self.options
        if not 1 <= o.agent <= s.scenario.agents:
            raise GphtError(f"--agent: must be 1..{s.scenario.agents}, got {o.agent}")
        o.out.mkdir(parents=True, exist_ok=True)
        self.frame = GeoFrame.from_scenario(s)
        self.config = AgentConfig.from_scenario(s, o.agent)
        self.altitude = s.world.altitude_m
        self.virtual_field = (field_of(s) if s.vehicle.sensor == "virtual"
                              or o.virtual_sensor else None)
        near = max(NEAR_M, 3 * s.vehicle.acceptance_m)
        self.tagger = Tagger(self.frame, near, self.virtual_field)
        self.store = Store(o.out / f"agent-{o.agent}.sqlite")
        self.store.set_meta(agent=o.agent, run_id=o.run_id, connect=o.connect,
                            config=str(s.path) if s.path else None, status="starting")
        plan0 = initial_plans(s)[o.agent - 1]
        home0 = homes(s)[o.agent - 1]
        self.home = np.asarray(home0, dtype=float)
        latest = self.store.latest_plan()
        if latest is not None:
            self.plan_version = latest[0]
            self.state = rebuild(self.config, self.store, plan0, home0)
            self.event("resume", f"resumed at step {self.state.step} with "
                                 f"{self.state.gp.n} measurements")
        else:
            self.state = new_agent(self.config, plan0, home0)
            self.save_plan("initial")

    # --- helpers -------------------------------------------------------------------------
    def save_plan(self, reason: str) -> None:
        """Store the remaining plan as a new version, before anything acts on it."""
        self.plan_version = self.store.add_plan(self.state.step, reason, self.state.plan)

    def event(self, kind: str, text: str) -> None:
        self.store.add_event(self.state.step, kind, text)
        if self.options.rerun is not None:
            self.options.rerun.log_event(kind, text)

    @property
    def done(self) -> bool:
        return len(self.state.plan) == 0

    # --- the process ---------------------------------------------------------------------
    def run(self) -> int:
        s, o = self.scenario, self.options
        self.peer_link = PeerLink(o.listen, list(o.peers), o.peer_key) if o.listen else None
        try:
            link = o.link or Link(o.connect, signing_key=o.signing_key)
            self.vehicle = Vehicle.attach(
                link, target_system=o.system_id or o.agent, timeout=o.heartbeat_timeout,
                sensor_name=s.vehicle.sensor_name if self.virtual_field is None else None)
            self.store.set_meta(sensor="virtual" if self.virtual_field else "vehicle")
            self.store.set_meta(status="flying", autopilot=self.vehicle.autopilot.name)
            if not self.done:
                self.upload_fence()
                self.fly()
            self.finish()
            self.store.set_meta(status="done")
            return 0
        except (GphtError, VehicleIOError) as exc:
            self.store.set_meta(status=f"failed: {exc}")
            self.event("error", str(exc))
            raise
        finally:
            if self.peer_link is not None:
                self.peer_link.close()
            if self.vehicle is not None:
                self.vehicle.close()

    def start_flying(self, reason: str) -> None:
        """Get the vehicle airborne and flying the remaining plan: after start-up, after
        a restart of this planner, or after the vehicle rebooted."""
        v = self.vehicle
        assert v is not None
        if not v.telemetry.in_air:
            if v.telemetry.time_boot_ms is not None and self.state.step == 0:
                self.store.set_meta(mission_start_s=v.telemetry.time_boot_ms / 1000.0)
            self.retry(lambda: v.takeoff(self.altitude, arm_timeout=self.options.arm_timeout),
                       done=lambda: v.telemetry.in_air)
            self.event("takeoff", f"at {self.altitude:g} m")
        self.upload(reason)
        self.retry(v.start_mission, done=lambda: v.telemetry.mode_role == "mission",
                   unseen=True)
        # The scenario's speed, not the autopilot's default (5 m/s on PX4, 10 on
        # ArduCopter): mission times then compare across vehicles and the simulator.
        try:
            v.set_speed(self.scenario.vehicle.speed_m_s)
        except CommandError as exc:
            self.event("speed", f"cruise speed not set: {exc}")

    def retry(self, action, done, attempts: int = COMMAND_ATTEMPTS,
              unseen: bool = False) -> None:
        """Run a command sequence again when its acknowledgement never came (a lossy
        link), unless `done()` shows it took effect anyway; a refusal is final. With
        `unseen`, also when the state it asked for did not show in time (a busy
        autopilot: PX4 SITL on a loaded machine was seen taking over 5 s for a mode)."""
        again = (CommandError, NotReachedError) if unseen else (CommandError,)
        for attempt in range(1, attempts + 1):
            try:
                action()
                return
            except again as exc:
                if done():
                    return  # the command got through; only its ACK was lost
                if getattr(exc, "result", None) is not None or attempt == attempts:
                    raise  # a refusal (a NotReachedError has no result)
                self.event("retry", f"{exc}; attempt {attempt + 1}")

    def fly(self) -> None:
        v = self.vehicle
        assert v is not None
        if self.options.rerun is not None:
            self.options.rerun.log_start(self.state)
        self.start_flying("initial" if self.state.step == 0 else "resume")
        while not self.done:
            # Shorter waits while a reached point waits for its reading, and with a
            # method that senses on the way: its readings wait for the position after
            # them, which is not an event, and a sentinel is worth no delay.
            quick = self.pending or self.state.safety is not None
            for ev in v.poll(0.02 if quick else 0.05):
                if isinstance(ev, StatusText):
                    self.last_text = ev.text
                if isinstance(ev, Reached):
                    self.on_reached(ev)
                elif isinstance(ev, Rebooted):
                    self.event("reboot", f"vehicle clock went back to {ev.time_boot_ms} ms")
                    self.on_reboot()
            if self.pending:
                self.resolve()
            self.watch_sensor()
            if self.peer_link is not None:
                self.inbox.extend(self.peer_link.receive())
            self.log_track()
            self.watch_link()
            if self.rebooted and not self.link_down:
                self.rebooted = False
                self.start_flying("after reboot")
            self.watch_progress()
            self.watch_mode()
            self.log_step()  # after any upload this round led to
        self.log_step()
        self.log_track(force=True)

    def on_reboot(self) -> None:
        """The autopilot restarted: its clock, and maybe its mission, are new."""
        self.log_track(force=True)
        self.rebooted = True
        self.boots += 1
        self.track_logged_ms = -1
        self.on_board = None
        self.pending.clear()  # their readings' times belong to the old clock
        self.tagger.forget()
        self.sensed_ms = self.sampled_ms = -1
        # A rebooted autopilot streams only its defaults: ask again now, not when the
        # position stream is seen stale.
        self.ask_streams()

    def upload_fence(self) -> None:
        """A survey area goes to the vehicle as its geofence, enabled, before take-off,
        so that the autopilot keeps to the same limits if this planner fails. A fence
        the vehicle refuses stops the planner here, on the ground."""
        area = self.scenario.area
        if area is None:
            return
        v = self.vehicle
        assert v is not None
        fence = fence_of(area, self.frame)
        try:
            n = v.upload_fence(fence)
            v.enable_fence(FENCE_ACTION)
        except (MissionRejectedError, CommandError) as exc:
            raise InputError(f"the vehicle refused the survey area's fence: {exc}") from None
        self.event("fence", f"{n} fence item(s) uploaded and enabled (breach: "
                            f"{FENCE_ACTION})")

    def route_home(self) -> None:
        """In a survey area, fly round the no-fly zones to where the straight way home
        is clear (RTL flies straight): a mission of the way's via-points, flown to its
        last, before RTL. Nothing to do when the straight way home is clear already."""
        v = self.vehicle
        assert v is not None
        vias = nofly.leg_vias(self.state, self.state.position, self.home)
        if not len(vias):
            return
        items = v.waypoint_mission(self.mission_points(vias),
                                   self.scenario.vehicle.acceptance_m)
        v.update_mission(None, items)
        self.on_board = None  # not the plan's mission: a later upload sends it whole
        since = self.clock()
        # From its first via-point: a finished mission would otherwise stay finished.
        self.retry(lambda: v.set_current(1 if v.autopilot.home_is_item0 else 0),
                   done=lambda: False)
        self.retry(v.start_mission, done=lambda: v.telemetry.mode_role == "mission",
                   unseen=True)
        last = len(items) - 1
        speed = self.scenario.vehicle.speed_m_s
        length_m = float(np.sum(np.linalg.norm(np.diff(
            np.vstack([self.state.position, vias]), axis=0), axis=1)))
        length_m *= self.frame.metres_per_unit
        v.wait_until(lambda t: any(r.seq == last and r.received >= since
                                   for r in t.reached_history),
                     timeout=30.0 + 3.0 * length_m / speed, what="the way home round the "
                     "no-fly zones")
        self.event("route", f"flew {len(vias)} via-point(s) round the no-fly zones "
                            "before RTL")

    def finish(self) -> None:
        """Plan done: come home, land, and write the executed mission."""
        v = self.vehicle
        assert v is not None
        if v.telemetry.in_air:
            self.route_home()
            v.rtl()
            v.wait_landed()
            self.event("landed", "after RTL")
        executed = np.array(self.state.executed).reshape(-1, 2)
        items = v.waypoint_mission(self.mission_points(executed),
                                   self.scenario.vehicle.acceptance_m)
        write_plan(self.options.out / f"agent-{self.options.agent}.plan", items,
                   v.autopilot.mav_autopilot,
                   home=v.telemetry.home)
        np.save(self.options.out / f"agent-{self.options.agent}-mean.npy", self.state.mean)
