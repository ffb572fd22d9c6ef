"""The planner's missions on the vehicle: what goes up, and how.

`Uploading` is one job of `planner.flight.fly.Planner` (a mixin, as in scikit-learn: it
uses the planner's vehicle, state, store, tagger and clock). `upload` turns the remaining
plan into a waypoint mission (a window of it, led in from where the vehicle is going in a
survey area, with the routed legs' via-points) and puts it on the vehicle: only what
changed where the autopilot takes partial writes, verified by download when an ACK is in
doubt, retried on a lossy link. Then it makes the right item current, never one the
vehicle passed while the mission went up. Each accepted upload is kept (`Upload`), so a
later reached event is read against the mission that was on board when it came.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from planner.core import nofly
from planner.core.agent import mission
from planner.errors import GphtError
from vehicle_io.errors import MissionRejectedError, VehicleIOError
from vehicle_io.items import MissionItem, waypoint_seq
from vehicle_io.mav import mavlink

UPLOAD_ATTEMPTS = 5
# Error ACKs that say "try again" (the vehicle gave up on a lossy transfer), not "no".
# DENIED is "another transfer is running": on a link that delays and repeats datagrams,
# a late copy of our own earlier request can start one, and an ACK carries no transfer id.
TRANSIENT_RESULTS = (mavlink.MAV_MISSION_OPERATION_CANCELLED, mavlink.MAV_MISSION_ERROR,
                     mavlink.MAV_MISSION_DENIED)
# After the second refusal in a row, wait this long before the next try, doubling each
# time (1, 2, 4 s): a transfer that is not ours (another ground station's) may take a
# while. One that is ours, left open by a planner killed mid-upload, the vehicle client
# cancels at the first refusal (`vehicle_io.mission.UploadTx`), so the second try takes.
BUSY_BACKOFF_S = 1.0
PASSED_LOOKBACK_MS = 3000  # vehicle time before an upload in which a point counts as passed


def bounded(plan: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Plan points forced into the box [lo, hi], whatever computed them (the GP, a peer,
    a bug): infinities go to the nearest edge, NaN to the centre, the rest is clipped.
    Points are never dropped, since waypoint k must stay measurement k."""
    pts = np.array(plan, dtype=float).reshape(-1, 2)
    centre = (lo + hi) / 2.0
    for axis in (0, 1):
        pts[:, axis] = np.nan_to_num(pts[:, axis], nan=centre[axis], posinf=hi[axis],
                                     neginf=lo[axis])
    return np.clip(pts, lo, hi)


@dataclass
class Upload:
    """A mission that is (or was) on the vehicle: when it was accepted and what it holds."""

    accepted: float
    points: np.ndarray  # its waypoints in domain units
    items: list[MissionItem]  # as uploaded (home first on ArduPilot)
    # when its first item to fly was made current (acknowledged): MISSION_CURRENT and
    # reached events received before then may still count items of the mission before
    current_since: float = 0.0

    @property
    def count(self) -> int:
        return len(self.points)


@dataclass(kw_only=True)
class Uploading:
    """Putting the remaining plan on the vehicle as its mission (see the module)."""

    # the accepted uploads, oldest first
    uploads: list[Upload] = field(default_factory=list, init=False)
    # the vehicle's mission, when known exactly
    on_board: list[MissionItem] | None = field(default=None, init=False)
    # decision latencies: reached event to mission accepted
    latencies_ms: list[float] = field(default_factory=list, init=False)

    def mission_points(self, plan: np.ndarray) -> list[tuple[float, float, float]]:
        """The plan as (lat, lon, rel_alt) inside the operating area (see `bounded`)."""
        pts = bounded(plan, self.config.lo, self.config.hi)
        alt = min(self.altitude, self.scenario.world.max_altitude_m)
        return self.frame.waypoints(pts, alt)

    def upload(self, reason: str, since: float | None = None, keep: int = 0) -> None:
        """Upload the remaining plan and make its first waypoint current.

        With `keep = k`, the first k items of the mission on board (flown already) stay
        as they are and the plan follows them, so the mission keeps its length and an
        autopilot with partial writes gets only the items that changed
        (`Vehicle.update_mission`); else the plan goes up as a new mission.

        Only MISSION_ACK(ACCEPTED) counts. A transfer that times out leaves the outcome in
        doubt (the vehicle may hold the mission and its ACK got lost), so the planner
        downloads the mission and compares; if that fails too it uploads again, up to
        UPLOAD_ATTEMPTS times. An error ACK (the vehicle refuses the mission) is final."""
        v = self.vehicle
        assert v is not None
        # The route's via-points (method `safe`) come first; they are flown, not measured:
        # a reached via-point is not in the plan, so `on_reached` passes it by.
        window = self.scenario.vehicle.mission_window
        self.drop_flown_vias()
        points, measured = self.lead_in(*mission(self.state, limit=window or None))
        if window:
            # A window of the plan, topped up as the vehicle flies it (`watch_progress`):
            # an upload costs a round trip per item, which on a slow or lossy link is
            # what delays a relocation reaching the vehicle.
            points, measured = points[:window], measured[:window]
        board = self.uploads[-1] if self.uploads and self.on_board is not None else None
        first = 0
        if board is not None and 0 < keep < board.count and len(points) >= board.count - keep:
            points = np.vstack([board.points[:keep], points[:board.count - keep]])
            measured = np.concatenate([np.ones(keep, dtype=bool),
                                       measured[:board.count - keep]])
            first = keep
        items = v.waypoint_mission(self.mission_points(points),
                                   self.scenario.vehicle.acceptance_m)
        how = "full"
        started_ms = v.telemetry.time_boot_ms or 0
        record = lambda outcome, latency=None: self.store.add_upload(  # noqa: E731
            self.plan_version, self.state.step, len(items), outcome, latency, how)
        for attempt in range(1, UPLOAD_ATTEMPTS + 1):
            try:
                how = v.update_mission(self.on_board, items)
                outcome = "accepted"
                break
            except MissionRejectedError as exc:
                self.on_board = None  # a refused partial write: the next try sends it all
                if exc.result not in TRANSIENT_RESULTS or attempt == UPLOAD_ATTEMPTS:
                    record(f"failed: {exc}")
                    raise
                record(f"retry {attempt}: {exc}")
                if attempt >= 2:  # telemetry (and its events) keeps flowing meanwhile
                    v.wait_until(lambda _t: False, BUSY_BACKOFF_S * 2 ** (attempt - 2),
                                 "a busy mission transfer", quiet=True)
            except VehicleIOError as exc:
                self.on_board = None
                if self.holds(items):
                    outcome = "verified"
                    break
                record(f"retry {attempt}: {exc}")
                if attempt == UPLOAD_ATTEMPTS:
                    raise GphtError(f"mission upload failed {attempt} times: {exc}") from None
        self.on_board = list(items)
        accepted = self.clock()
        latency = None if since is None else (accepted - since) * 1e3
        self.uploads.append(Upload(accepted, points.copy(), list(items), accepted))
        record(outcome, latency)
        if latency is not None:
            self.latencies_ms.append(latency)
        # The vehicle flew the old mission during the transfer (seconds, on a lossy
        # link), and just before it: making a point it passed then current would send it
        # back. Such a point is measured from the history instead (`watch_progress`),
        # once its readings are placed.
        t, since = v.telemetry, started_ms - PASSED_LOOKBACK_MS
        # In a survey area only measurement points are skipped: a via-point skipped
        # would be a corner cut, across what it was there to go round.
        area = self.config.forbidden is not None
        while first < len(points) and (measured[first] or not area) and \
                self.tagger.passed_near(points[first], t.position_history, since):
            first += 1
        if first == len(points):
            self.event("set-current", "the vehicle passed every waypoint of the upload "
                                      "while it went up; not sent")  # fmt: skip
        else:
            self.set_current(first)
            self.uploads[-1].current_since = self.clock()
        self.event("upload", f"{reason}: {len(points) - first} waypoints for "
                             f"{len(self.state.plan)} planned points from measurement "
                             f"{self.state.step}, {outcome} ({how})"
                             + ("" if latency is None else f", {latency:.1f} ms"))

    def holds(self, items: list) -> bool:
        """Whether the vehicle's mission is `items` (False when it cannot be read)."""
        assert self.vehicle is not None
        try:
            return self.vehicle.holds_mission(items)
        except VehicleIOError:
            return False

    def set_current(self, index: int) -> None:
        """Make waypoint `index` of the mission current; on a lossy link the command may
        be lost, and then `watch_progress` notices the vehicle heading elsewhere and
        uploads again."""
        v = self.vehicle
        assert v is not None
        try:
            v.set_current(waypoint_seq(v.autopilot, index))
        except VehicleIOError as exc:
            self.event("set-current", f"not confirmed: {exc}")

    def upload_of(self, received: float) -> Upload | None:
        """The upload that was on the vehicle at local time `received`."""
        mission = None
        for u in self.uploads:
            if u.accepted <= received:
                mission = u
        return mission

    def target(self) -> tuple[Upload | None, int | None]:
        """The mission on board and the index in it of the item the vehicle is flying to
        (`current_seq`), each None when not known."""
        board = self.uploads[-1] if self.uploads else None
        seq = None if board is None or self.vehicle is None else self.current_seq()
        if seq is None:
            return board, None
        assert self.vehicle is not None
        k = seq - waypoint_seq(self.vehicle.autopilot, 0)
        return board, k if 0 <= k < board.count else None

    def drop_flown_vias(self) -> None:
        """Leave out of the leg's route the via-points that the vehicle has flown on its
        current mission: a window topped up halfway along a routed leg then starts where
        the vehicle is going. Starting again at the route's first via-point would send
        it back along the route, and the top-up after that again."""
        board, k = self.target()
        if k is None:
            return
        assert board is not None
        flown, route = board.points[:k], self.state.route
        j = 0
        while j < len(route) and bool(np.all(flown == route[j], axis=1).any()):
            j += 1
        if j:
            self.state.route = route[j:]

    def lead_in(self, points: np.ndarray,
                measured: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """In a survey area, the mission `points` (and its `measured` mask) made to start
        from where the vehicle is going rather than from where it last measured: by the
        time a mission is accepted the vehicle has flown on along its old leg, and a
        straight line from there to the new first point was never checked. So the
        mission first goes to a point on that old, checked path, then round the no-fly
        zones to its first point. Outside a survey area: `points` as they are."""
        t = self.vehicle.telemetry if self.vehicle is not None else None
        if self.config.forbidden is None or t is None or t.position is None \
                or not len(points) or not t.in_air:
            return points, measured
        here = np.array(self.frame.from_geodetic(t.position.lat, t.position.lon),
                        dtype=float).ravel()
        # Better still, the item it is flying to: it gets there along a checked leg, and
        # if it passes it before the upload lands it comes back along one.
        board, k = self.target()
        if k is not None:
            assert board is not None
            here = np.asarray(board.points[k], dtype=float)
            if np.array_equal(points[0], here):
                return points, measured  # it is flying to the first one already
        lead = np.vstack([here, nofly.leg_vias(self.state, here, points[0])])
        return (np.vstack([lead, points]),
                np.concatenate([np.zeros(len(lead), dtype=bool), measured]))
