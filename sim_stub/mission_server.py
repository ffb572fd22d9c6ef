"""The mission protocol, vehicle side, and what makes a mission item acceptable.

`MissionServer` answers uploads (MISSION_COUNT or MISSION_WRITE_PARTIAL_LIST, then
MISSION_REQUEST[_INT] per item, then MISSION_ACK), downloads (MISSION_REQUEST_LIST),
MISSION_CLEAR_ALL and MISSION_SET_CURRENT, and re-requests the expected item on its
timeout, each autopilot its own way (measured on SITL, docs/sitl-behaviours.md):

- ArduPilot (GCS_MAVLink's MissionItemProtocol): MISSION_COUNT truncates the stored
  mission at once and each item is stored as it arrives, so an upload that fails half
  way leaves a mixed mission; an item out of sequence draws MISSION_ACK
  INVALID_SEQUENCE and the upload goes on; an item when no upload runs draws ERROR;
  downloads are DENIED during an upload; CLEAR_ALL is refused while the mission runs;
  an upload left silent for 8 s is CANCELLED. It requests with MISSION_REQUEST.
- PX4 (mavlink_mission.cpp): the new mission replaces the old only once complete; an
  item out of sequence is ignored; the last item again after the ACK is ACKed again;
  an upload left silent for 5 s ends with a text and no ACK; a new MISSION_COUNT from
  its partner once an item came is refused ("Busy", MAV_MISSION_ERROR) and restarts
  that timeout, and the partner's MISSION_ACK OPERATION_CANCELLED ends the transfer.
  It requests with MISSION_REQUEST until the ground station shows it speaks
  MISSION_ITEM_INT (or refuses the request with MISSION_ACK UNSUPPORTED, as MAVSDK does).

Geofences (mission type FENCE) go through the same upload, download and clear, with
every request and ACK of the transfer carrying that type; what is stored and judged is
`geofence.Geofence`'s. Both autopilots replace a fence whole once its upload is
complete: ArduPilot judges the whole fence then (MAV_MISSION_ERROR with its texts), PX4
each item as it comes. Partial writes and the rally type are answered UNSUPPORTED.

`ItemChecker` turns a received item into a `MissionItem` with a local target, or names
the MAV_MISSION_RESULT that rejects it (unsupported command or frame, outside the
operating area, above the altitude limit).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_stub import personality as pm
from sim_stub.geofence import FENCE, MAX_FENCE_ITEMS, Geofence
from sim_stub.vehicle import (
    MISSION_COMMANDS,
    NAV_LAND,
    NAV_TAKEOFF,
    NAV_WAYPOINT,
    MissionItem,
    Vehicle,
)
from vehicle_io.geodesy import GeoFrame

MISSION = mavlink.MAV_MISSION_TYPE_MISSION
RELATIVE_FRAMES = {mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
AMSL_FRAMES = {mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT}
MAX_ITEMS = 700  # ArduCopter's default storage on SITL is of this order
MAX_SPEED_M_S = 50.0  # DO_CHANGE_SPEED items above this are refused
MAX_ACCEPTANCE_M = 100.0  # a waypoint acceptance radius above this is refused


@dataclass(frozen=True)
class ItemChecker:
    """The operating area: the field domain grown by `margin_m`, up to `max_alt_m`."""

    geo: GeoFrame
    margin_m: float
    max_alt_m: float

    def check(self, m, personality: pm.Personality) -> tuple[MissionItem | None, int]:
        """A received MISSION_ITEM_INT or MISSION_ITEM -> (item, MAV_MISSION_ACCEPTED) or
        (None, the error result)."""
        if m.get_type() == "MISSION_ITEM_INT":
            x, y = int(m.x), int(m.y)
        else:  # MISSION_ITEM carries degrees as floats
            x = 0 if not math.isfinite(m.x) else round(m.x * 1e7)
            y = 0 if not math.isfinite(m.y) else round(m.y * 1e7)
        item = MissionItem(
            m.seq, m.frame, m.command, m.current, m.autocontinue,
            m.param1, m.param2, m.param3, m.param4, x, y, m.z, MISSION,
        )
        if personality is pm.ARDUPILOT and m.seq == 0:
            return item, mavlink.MAV_MISSION_ACCEPTED  # home: ArduPilot keeps its own
        if m.command not in MISSION_COMMANDS:
            return None, mavlink.MAV_MISSION_UNSUPPORTED
        if m.command == mavlink.MAV_CMD_DO_CHANGE_SPEED and not (
            m.param2 == -1 or 0 < m.param2 <= MAX_SPEED_M_S  # NaN fails both: refused
        ):
            return None, mavlink.MAV_MISSION_INVALID_PARAM2
        if m.command == NAV_WAYPOINT and m.param2 > MAX_ACCEPTANCE_M:
            return None, mavlink.MAV_MISSION_INVALID_PARAM2  # reached from anywhere
        positional = m.command in (NAV_WAYPOINT, NAV_LAND, NAV_TAKEOFF) or m.command in (
            mavlink.MAV_CMD_NAV_LOITER_UNLIM, mavlink.MAV_CMD_NAV_LOITER_TIME,
        )
        if not positional:
            return item, mavlink.MAV_MISSION_ACCEPTED
        if m.frame not in RELATIVE_FRAMES | AMSL_FRAMES:
            return None, mavlink.MAV_MISSION_UNSUPPORTED_FRAME
        east = north = None
        if x != 0 or y != 0:
            lat, lon = x / 1e7, y / 1e7
            if not -90 <= lat <= 90:
                return None, mavlink.MAV_MISSION_INVALID_PARAM5_X
            if not -180 <= lon <= 180:
                return None, mavlink.MAV_MISSION_INVALID_PARAM6_Y
            dx, dy = self.geo.from_geodetic(lat, lon)
            dx, dy = float(dx), float(dy)
            m_unit = self.margin_m / self.geo.metres_per_unit
            # x is latitude (north, domain y) and y longitude (east, domain x).
            if not self.geo.y_range[0] - m_unit <= dy <= self.geo.y_range[1] + m_unit:
                return None, mavlink.MAV_MISSION_INVALID_PARAM5_X
            if not self.geo.x_range[0] - m_unit <= dx <= self.geo.x_range[1] + m_unit:
                return None, mavlink.MAV_MISSION_INVALID_PARAM6_Y
            e, n = self.geo.to_enu(dx, dy)
            east, north = float(e), float(n)
        z = float(m.z) if math.isfinite(m.z) else 0.0
        up = z if m.frame in RELATIVE_FRAMES else z - self.geo.alt0
        if up > self.max_alt_m or (m.command != NAV_LAND and up < 0):
            return None, mavlink.MAV_MISSION_INVALID_PARAM7
        keep_alt = m.command == NAV_LAND or (m.frame in RELATIVE_FRAMES and z == 0.0)
        item.target = (east, north, None if keep_alt else up)
        return item, mavlink.MAV_MISSION_ACCEPTED


@dataclass
class _Upload:
    peer: tuple[int, int]
    count: int  # items to receive
    items: list[MissionItem]
    last_tx: float  # when the expected item was last requested
    last_rx: float  # when the upload last made progress
    start: int = 0  # a partial write's first index (MISSION_WRITE_PARTIAL_LIST)
    mission_type: int = MISSION

    @property
    def expected(self) -> int:
        return self.start + len(self.items)


class MissionServer:
    """Server side of the mission protocol for one vehicle."""

    def __init__(
        self,
        mav: mavlink.MAVLink,
        vehicle: Vehicle,
        checker: ItemChecker,
        home_item: Callable[[], MissionItem],
        on_change: Callable[[], None],
        text: Callable[..., None],
        on_reject: Callable[[], None] | None = None,
        fence: Geofence | None = None,
        upload_timeout_s: float | None = None,
    ) -> None:
        self.mav = mav
        self.fence = fence  # None: the FENCE type is answered UNSUPPORTED
        self.on_reject = on_reject  # counts every error MISSION_ACK we send
        self.vehicle = vehicle
        self.p = vehicle.personality
        self.ardupilot = self.p is pm.ARDUPILOT
        # wall seconds without an item before an open upload is given up
        self.upload_timeout_s = (self.p.upload_timeout_s if upload_timeout_s is None
                                 else upload_timeout_s)
        self.checker = checker
        self.home_item = home_item
        self.on_change = on_change  # the current item or the mission changed
        self.text = text
        self.upload: _Upload | None = None
        self.int_mode = False  # PX4: the ground station spoke MISSION_*_INT
        self._last_done: tuple[tuple[int, int], int, int] | None = None  # peer, count, type

    # ---- helpers ------------------------------------------------------------------

    def _ack(self, peer: tuple[int, int], result: int, mission_type: int = MISSION) -> None:
        if result != mavlink.MAV_MISSION_ACCEPTED and self.on_reject is not None:
            self.on_reject()
        self.mav.mission_ack_send(peer[0], peer[1], result, mission_type)

    def _request(self, up: _Upload, now: float) -> None:
        if self.p.request_int and self.int_mode:
            self.mav.mission_request_int_send(up.peer[0], up.peer[1], up.expected,
                                              up.mission_type)  # fmt: skip
        else:
            self.mav.mission_request_send(up.peer[0], up.peer[1], up.expected, up.mission_type)
        up.last_tx = now

    def _accepted(self, peer: tuple[int, int], mission_type: int = MISSION) -> None:
        self._ack(peer, mavlink.MAV_MISSION_ACCEPTED, mission_type)
        if mission_type != MISSION:
            return
        if self.ardupilot:
            self.text("Flight plan received")
        self.on_change()

    def _supported(self, mission_type: int) -> bool:
        return mission_type == MISSION or (mission_type == FENCE and self.fence is not None)

    def download_items(self, mission_type: int = MISSION) -> list[MissionItem]:
        if mission_type == FENCE and self.fence is not None:
            return list(self.fence.items)
        if self.ardupilot:
            return [self.home_item(), *self.vehicle.mission[1:]]
        return list(self.vehicle.mission)

    # ---- protocol -----------------------------------------------------------------

    def handle(self, m, now: float) -> bool:
        """Process one message if it belongs to the mission protocol."""
        kind = m.get_type()
        peer = (m.get_srcSystem(), m.get_srcComponent())
        mission_type = getattr(m, "mission_type", MISSION)
        if kind in ("MISSION_COUNT", "MISSION_REQUEST_LIST", "MISSION_CLEAR_ALL") and (
            not self._supported(mission_type)
        ):
            self._ack(peer, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)
            return True
        if kind == "MISSION_COUNT":
            self._on_count(m, peer, now)
        elif kind == "MISSION_WRITE_PARTIAL_LIST":
            if not self.p.partial_writes:
                return True  # PX4 ignores it: no answer at all
            self._on_partial(m, peer, now)
        elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self._on_item(m, peer, now)
        elif kind in ("MISSION_REQUEST_LIST", "MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if self.ardupilot and self.upload is not None and kind != "MISSION_REQUEST":
                self._ack(peer, mavlink.MAV_MISSION_DENIED, mission_type)  # no reading now
            elif kind == "MISSION_REQUEST_LIST":
                count = len(self.download_items(mission_type))
                self.mav.mission_count_send(peer[0], peer[1], count, mission_type)
            else:
                self._on_request(m, peer, kind == "MISSION_REQUEST_INT")
        elif kind == "MISSION_CLEAR_ALL":
            if mission_type == FENCE:
                self._on_clear_fence(peer)
            else:
                self._on_clear(peer)
        elif kind == "MISSION_SET_CURRENT":
            if self.vehicle.set_current(m.seq):
                self.on_change()
            else:
                self.text(f"Mission seq {m.seq} out of range")
        elif kind == "MISSION_ACK":
            up = self.upload
            if up is not None and up.peer == peer and m.type == mavlink.MAV_MISSION_UNSUPPORTED:
                # PX4: the ground station refuses this request form; ask the other way
                # (MAVSDK answers MISSION_REQUEST so, to get MISSION_REQUEST_INT).
                self.int_mode = not self.int_mode
                self._request(up, now)
            elif (up is not None and up.peer == peer and not self.ardupilot
                  and m.type == mavlink.MAV_MISSION_OPERATION_CANCELLED):
                self.upload = None  # PX4: the partner cancelled; the old mission stays
            # otherwise the end of a download: nothing to do
        else:
            return False
        return True

    def _busy(self, peer: tuple[int, int], mission_type: int = MISSION) -> bool:
        """Another ground station is uploading: one uploader at a time."""
        if self.upload is not None and self.upload.peer != peer:
            self._ack(peer, mavlink.MAV_MISSION_DENIED, mission_type)
            return True
        return False

    def _on_count(self, m, peer: tuple[int, int], now: float) -> None:
        mission_type = getattr(m, "mission_type", MISSION)
        if self._busy(peer, mission_type):
            return
        up = self.upload
        if not self.ardupilot and up is not None and up.items:
            # PX4, receiving from this very partner: its count again is welcome only
            # before the first item (a lost request); later it is refused, and restarts
            # the transfer's timeout. ArduPilot starts the upload again.
            up.last_rx = now
            self.text("WPM: REJ. CMD: Busy\t", mavlink.MAV_SEVERITY_CRITICAL)
            self._ack(peer, mavlink.MAV_MISSION_ERROR, mission_type)
            return
        self.upload = None  # the same uploader may start again
        if mission_type == FENCE:
            self._on_fence_count(m, peer, now)
            return
        if m.count > MAX_ITEMS:
            self._ack(peer, mavlink.MAV_MISSION_NO_SPACE)
            if self.ardupilot:
                self.text(f"Only {MAX_ITEMS} items are supported", mavlink.MAV_SEVERITY_WARNING)
            return
        if self.ardupilot:
            self.vehicle.truncate(m.count)
        if m.count == 0:
            if not self.ardupilot:
                self.vehicle.replace_mission([])
            self._accepted(peer)
            return
        self.upload = _Upload(peer, m.count, [], now, now)
        self._request(self.upload, now)

    def _on_fence_count(self, m, peer: tuple[int, int], now: float) -> None:
        """Both autopilots collect a fence and replace the old one once it is whole."""
        if m.count > MAX_FENCE_ITEMS:
            self._ack(peer, mavlink.MAV_MISSION_NO_SPACE, FENCE)
            return
        if m.count == 0:
            self._fence_complete(peer, [])
            return
        self.upload = _Upload(peer, m.count, [], now, now, mission_type=FENCE)
        self._request(self.upload, now)

    def _fence_complete(self, peer: tuple[int, int], items: list[MissionItem]) -> None:
        assert self.fence is not None
        texts = self.fence.complete(items)
        for t in texts:
            self.text(t, mavlink.MAV_SEVERITY_WARNING)
        if texts:
            self._ack(peer, mavlink.MAV_MISSION_ERROR, FENCE)  # the old fence stays
            return
        self._last_done = (peer, len(items), FENCE)
        self._accepted(peer, FENCE)

    def _on_clear_fence(self, peer: tuple[int, int]) -> None:
        assert self.fence is not None
        if self.ardupilot and self._busy(peer, FENCE):
            return
        if self.upload is not None and self.upload.mission_type == FENCE:
            self.upload = None
        self.fence.clear()
        self._ack(peer, mavlink.MAV_MISSION_ACCEPTED, FENCE)

    def _on_partial(self, m, peer: tuple[int, int], now: float) -> None:
        """ArduPilot's checks: no other transfer running, start <= end <= item count
        (so a partial write grows a mission by one item at most)."""
        if getattr(m, "mission_type", MISSION) != MISSION:
            self._ack(peer, mavlink.MAV_MISSION_UNSUPPORTED, m.mission_type)
            return
        if self.upload is not None:
            self._ack(peer, mavlink.MAV_MISSION_DENIED)
            return
        count = len(self.download_items())
        if not 0 <= m.start_index <= m.end_index <= count:
            self.text("Flight plan update rejected", mavlink.MAV_SEVERITY_WARNING)
            self._ack(peer, mavlink.MAV_MISSION_ERROR)
            return
        self.upload = _Upload(peer, m.end_index - m.start_index + 1, [], now, now,
                              start=m.start_index)  # fmt: skip
        self._request(self.upload, now)

    def _on_item(self, m, peer: tuple[int, int], now: float) -> None:
        up = self.upload
        mission_type = getattr(m, "mission_type", MISSION)
        if up is not None and up.mission_type != mission_type:
            up = None  # no transfer of this type runs
        if up is None:
            if not self.ardupilot and self._last_done == (peer, m.seq + 1, mission_type):
                self._ack(peer, mavlink.MAV_MISSION_ACCEPTED, mission_type)  # our ACK was lost
                return
            if not self.ardupilot:
                self.text("IGN MISSION_ITEM: No transfer", mavlink.MAV_SEVERITY_CRITICAL)
            self._ack(peer, mavlink.MAV_MISSION_ERROR, mission_type)
            return
        if up.peer != peer:
            if self.ardupilot:
                self._ack(peer, mavlink.MAV_MISSION_DENIED, mission_type)
            return  # PX4 ignores items from anyone but its transfer partner
        if m.seq != up.expected:
            if self.ardupilot:  # the upload goes on; the vehicle re-requests on its timer
                self._ack(peer, mavlink.MAV_MISSION_INVALID_SEQUENCE, mission_type)
            return
        if m.get_type() == "MISSION_ITEM_INT":
            self.int_mode = True
        fence = mission_type == FENCE and self.fence is not None
        if fence:
            item, result = self.fence.check_item(m)
            stored = True  # kept aside until the fence is whole
        else:
            item, result = self.checker.check(m, self.p)
            stored = item is not None and (not self.ardupilot or self.vehicle.write_item(item))
        if item is None or not stored:
            self.upload = None  # PX4 keeps its old mission; ArduPilot keeps what it stored
            self._ack(peer, result if item is None else mavlink.MAV_MISSION_ERROR, mission_type)
            if not fence:
                name = mavlink.enums["MAV_MISSION_RESULT"][result].name
                self.text(f"Mission item {m.seq} rejected: {name}")
            return
        up.items.append(item)
        up.last_rx = now
        if len(up.items) < up.count:
            self._request(up, now)
            return
        self.upload = None
        if fence:
            self._fence_complete(peer, up.items)
            return
        self._last_done = (peer, up.start + up.count, MISSION)
        if not self.ardupilot:
            self.vehicle.replace_mission(up.items)
        self._accepted(peer)

    def _on_clear(self, peer: tuple[int, int]) -> None:
        if self.ardupilot and self._busy(peer):
            return
        self.upload = None
        if not self.vehicle.clear_mission():
            self._ack(peer, mavlink.MAV_MISSION_ERROR)  # ArduPilot: its mission is running
            return
        self._ack(peer, mavlink.MAV_MISSION_ACCEPTED)
        self.on_change()

    def _on_request(self, m, peer: tuple[int, int], as_int: bool) -> None:
        self.int_mode = as_int
        mission_type = getattr(m, "mission_type", MISSION)
        if not self._supported(mission_type):
            self._ack(peer, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)
            return
        items = self.download_items(mission_type)
        if not 0 <= m.seq < len(items):
            self._ack(peer, mavlink.MAV_MISSION_INVALID_SEQUENCE, mission_type)
            return
        it = items[m.seq]
        v = self.vehicle
        current = 1 if m.seq == v.current and (v.loaded or not self.ardupilot) else 0
        if mission_type != MISSION:
            current = 0
        if as_int:
            self.mav.mission_item_int_send(
                peer[0], peer[1], it.seq, it.frame, it.command, current, it.autocontinue,
                it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, mission_type,
            )
        else:
            self.mav.mission_item_send(
                peer[0], peer[1], it.seq, it.frame, it.command, current, it.autocontinue,
                it.param1, it.param2, it.param3, it.param4, it.x / 1e7, it.y / 1e7, it.z,
                mission_type,
            )

    def tick(self, now: float) -> None:
        """Re-request the expected item after the personality's retry time; give the
        upload up after its timeout without progress."""
        up = self.upload
        if up is None:
            return
        if now - up.last_rx >= self.upload_timeout_s:
            self.upload = None
            if self.ardupilot:
                self._ack(up.peer, mavlink.MAV_MISSION_OPERATION_CANCELLED, up.mission_type)
                what = "Fence" if up.mission_type == FENCE else "Mission"
                self.text(f"{what} upload timeout", mavlink.MAV_SEVERITY_WARNING)
            else:
                self.text("Operation timeout", mavlink.MAV_SEVERITY_CRITICAL)
            return
        if now - up.last_tx >= self.p.retry_s:
            self._request(up, now)
