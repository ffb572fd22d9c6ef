"""The MAVLink mission protocol, client side, as transactions (see transaction.py).

Upload: MISSION_COUNT; the vehicle asks for each item with MISSION_REQUEST_INT (PX4) or
MISSION_REQUEST (ArduPilot) and we answer every request, repeated ones too, with
MISSION_ITEM_INT; the upload succeeds only on MISSION_ACK(ACCEPTED) after the last item
was requested. MISSION_COUNT is re-sent while no request comes; once items flow it is the
vehicle's job to re-request (devguide), so we only wait, up to `retries` timeouts in a
row without progress, except that the last item is re-sent when its ACK does not come.
An error ACK raises `MissionRejectedError` naming the result
(e.g. MAV_MISSION_OUT_OF_BOUNDS); the vehicle then keeps its old mission. One exception:
MAV_MISSION_ERROR for a waypoint mission once every item was sent raises `MissionError`,
as the outcome is unknown: ArduPilot answers so an item that reaches it after its
transfer ended, our copy re-sent when its ACCEPTED was lost; a download tells.

Partial upload (`span`): MISSION_WRITE_PARTIAL_LIST(start, end) instead of the count,
then the same requests for items start..end only. ArduPilot handles it (an end up to the
current count, so a mission can grow by one item at most); PX4 does not, so the client
uses it only where the autopilot says it can (`Autopilot.partial_writes`).

Download: MISSION_REQUEST_LIST, MISSION_COUNT, then MISSION_REQUEST_INT(seq) for each
item (re-sent on timeout), then our MISSION_ACK(ACCEPTED).

Clear: MISSION_CLEAR_ALL answered by MISSION_ACK. Set current without a command:
MISSION_SET_CURRENT answered by MISSION_CURRENT (for autopilots without
MAV_CMD_DO_SET_MISSION_CURRENT).

Every message of a transfer carries its mission_type (MISSION, FENCE or RALLY), and
replies of another type are not ours: the same transactions move waypoint missions and
geofences (fence.py). Errors name what was moved ("mission", "fence", "rally points").

Timeouts follow the devguide (1.5 s default, 5 retries).
"""

from __future__ import annotations

from collections.abc import Sequence

from .errors import MissionError, MissionRejectedError
from .items import MissionItem
from .link import Link
from .mav import enum_name, mavlink
from .transaction import Transaction

MISSION_TIMEOUT_S = 1.5
RESEND_S = 0.25  # the devguide's per-item timeout
MISSION_RETRIES = 5
MISSION = mavlink.MAV_MISSION_TYPE_MISSION
FENCE = mavlink.MAV_MISSION_TYPE_FENCE
_WHAT = {MISSION: "mission", FENCE: "fence", mavlink.MAV_MISSION_TYPE_RALLY: "rally points"}


def check_items(items: Sequence[MissionItem]) -> None:
    """Reject what a vehicle would: non-contiguous seq, mixed mission types."""
    for i, it in enumerate(items):
        if it.seq != i:
            raise MissionError(f"mission item {i} has seq {it.seq}: seq must run 0..n-1")
    if len({it.mission_type for it in items}) > 1:
        raise MissionError("mission items have different mission_type values")


def _result_name(result: int) -> str:
    return enum_name("MAV_MISSION_RESULT", result)


class _MissionTx(Transaction):
    def __init__(self, link: Link, target_system: int, target_component: int,
                 mission_type: int, timeout: float, retries: int) -> None:  # fmt: skip
        super().__init__(link, target_system, target_component)
        self.mission_type, self.timeout, self.retries = mission_type, timeout, retries
        self.what = _WHAT.get(mission_type, f"mission type {mission_type}")
        self.deadline = 0.0
        self.misses = 0  # timeouts in a row without progress

    def _is_reply(self, msg, *types: str) -> bool:
        return (
            msg.get_type() in types
            and self.from_target(msg)
            and self.addressed_to_us(msg)
            and getattr(msg, "mission_type", MISSION) == self.mission_type
        )

    def _progress(self, now: float) -> None:
        self.misses = 0
        self.deadline = now + self.timeout

    def _expired(self, now: float, what: str) -> bool:
        """True when the timeout passed and a retry is allowed; raises when none is left."""
        if now < self.deadline:
            return False
        self.misses += 1
        if self.misses > self.retries:
            raise MissionError(
                f"{self.what} {what}: system {self.target_system} did not answer "
                f"({self.misses} timeouts of {self.timeout:g} s)"
            )
        self.deadline = now + self.timeout
        return True


class UploadTx(_MissionTx):
    """Upload `items` (seq 0..n-1), or with `span = (start, end)` only those items of
    the mission `items` (a partial write); `result` is the number of items sent."""

    def __init__(self, link: Link, target_system: int, target_component: int,
                 items: Sequence[MissionItem], *, mission_type: int = MISSION,
                 timeout: float = MISSION_TIMEOUT_S, retries: int = MISSION_RETRIES,
                 span: tuple[int, int] | None = None) -> None:  # fmt: skip
        super().__init__(link, target_system, target_component, mission_type, timeout, retries)
        self.items = list(items)
        check_items(self.items)
        if self.items and self.items[0].mission_type != mission_type:
            raise MissionError(f"{self.what} upload of items of mission_type "
                               f"{self.items[0].mission_type}")
        if span is not None and not 0 <= span[0] <= span[1] < len(self.items):
            raise MissionError(f"partial upload of items {span[0]}..{span[1]} of a "
                               f"{len(self.items)}-item mission")
        self.span = span
        self.wanted = set(range(span[0], span[1] + 1)) if span else set(range(len(items)))
        self.requested: set[int] = set()
        self.last_seq: int | None = None
        self.last_request = 0.0

    def _send_count(self) -> None:
        if self.span is not None:
            self.mav.mission_write_partial_list_send(
                self.target_system, self.target_component, *self.span, self.mission_type)
            return
        self.mav.mission_count_send(self.target_system, self.target_component,
                                    len(self.items), self.mission_type)  # fmt: skip

    def start(self, now: float) -> None:
        self._send_count()
        self._progress(now)

    def handle(self, msg, now: float) -> None:
        if self._is_reply(msg, "MISSION_REQUEST_INT", "MISSION_REQUEST"):
            seq = msg.seq
            if seq not in self.wanted:
                raise MissionError(
                    f"{self.what} upload: system {self.target_system} asked for item {seq} "
                    f"of {len(self.items)}"
                    + (f" in a partial write of {self.span[0]}..{self.span[1]}"
                       if self.span else "")
                )
            # current=1 on item 0 only: MAVSDK insists on exactly one current item.
            self.mav.send(self.items[seq].to_msg(self.target_system, self.target_component,
                                                 current=seq == 0))  # fmt: skip
            self.last_seq, self.last_request = seq, now
            if seq not in self.requested:
                self.requested.add(seq)
                self._progress(now)
        elif self._is_reply(msg, "MISSION_ACK"):
            if msg.type == mavlink.MAV_MISSION_ACCEPTED:
                if self.items and not self.requested:
                    return  # a late duplicate ACK of the previous upload, not ours
                if len(self.requested) < len(self.wanted):
                    raise MissionError(
                        f"{self.what} upload: system {self.target_system} accepted after "
                        f"{len(self.requested)} of {len(self.wanted)} items (protocol error)"
                    )
                self.finish(len(self.wanted))
                return
            if msg.type == mavlink.MAV_MISSION_INVALID_SEQUENCE:
                # ArduPilot answers an item it did not ask for (our re-send of one it
                # already has, or a late copy) with this, and goes on with the upload:
                # it asks for the item it wants again.
                return
            if (msg.type == mavlink.MAV_MISSION_ERROR and self.mission_type == MISSION
                    and len(self.requested) == len(self.wanted)):
                # ArduPilot, receiving an item when no transfer runs: our last item re-sent
                # (or a late copy of one) after it had taken them all and its ACCEPTED was
                # lost, or a genuine refusal of the last item. Only a download can tell.
                # (A fence's ERROR here is its verdict on the whole fence: a refusal.)
                raise MissionError(
                    f"{self.what} upload: system {self.target_system} answered an item with "
                    "MAV_MISSION_ERROR after all were sent (its ACK lost?): unconfirmed"
                )
            if msg.type == mavlink.MAV_MISSION_ERROR and not self.requested:
                # PX4 refuses a new count from the partner of a transfer it is still
                # receiving ("Busy"): ours, left open by a planner killed mid-upload and
                # started again with the same ids. Every refused count restarts its 5 s
                # timeout, so retrying alone never ends it: the protocol's cancel does.
                self.mav.mission_ack_send(self.target_system, self.target_component,
                                          mavlink.MAV_MISSION_OPERATION_CANCELLED,
                                          self.mission_type)  # fmt: skip
            name = _result_name(msg.type)
            raise MissionRejectedError(
                f"{self.what} rejected by system {self.target_system}: {name}", msg.type, name
            )

    def tick(self, now: float) -> None:
        if (self.last_seq is not None and len(self.requested) < len(self.wanted)
                and now - self.last_request > RESEND_S):
            # On a lossy link the item we sent, or the vehicle's next request, may be
            # lost; the vehicle re-requests only after its own timeout (about 1 s on
            # ArduPilot). Sending the last requested item again is harmless either way:
            # the vehicle takes it, or, holding it already, asks again for the next one.
            self.last_request = now
            it = self.items[self.last_seq]
            self.mav.send(it.to_msg(self.target_system, self.target_component,
                                    current=it.seq == 0))  # fmt: skip
        if not self._expired(now, "upload"):
            return
        if not self.requested:
            self._send_count()  # the count (or the first request) was lost
        elif len(self.requested) == len(self.wanted):
            # Every item went out but no ACK came: the last item or the ACK was lost.
            # Re-sending the last item makes the vehicle accept it or repeat its ACK.
            # (Mid-transfer we only wait: the vehicle re-requests, and an unrequested
            # item can draw an error ACK such as MAV_MISSION_INVALID_SEQUENCE.)
            last = self.items[max(self.wanted)]
            self.mav.send(last.to_msg(self.target_system, self.target_component,
                                      current=last.seq == 0))  # fmt: skip


class DownloadTx(_MissionTx):
    """Download the vehicle's mission; `result` is the list of `MissionItem`s."""

    def __init__(self, link: Link, target_system: int, target_component: int, *,
                 mission_type: int = MISSION, timeout: float = MISSION_TIMEOUT_S,
                 retries: int = MISSION_RETRIES) -> None:  # fmt: skip
        super().__init__(link, target_system, target_component, mission_type, timeout, retries)
        self.count: int | None = None
        self.items: list[MissionItem] = []

    def _request_next(self) -> None:
        if self.count is None:
            self.mav.mission_request_list_send(self.target_system, self.target_component,
                                               self.mission_type)  # fmt: skip
        else:
            self.mav.mission_request_int_send(self.target_system, self.target_component,
                                              len(self.items), self.mission_type)  # fmt: skip

    def _complete(self) -> None:
        self.mav.mission_ack_send(self.target_system, self.target_component,
                                  mavlink.MAV_MISSION_ACCEPTED, self.mission_type)  # fmt: skip
        self.finish(self.items)

    def start(self, now: float) -> None:
        self._request_next()
        self._progress(now)

    def handle(self, msg, now: float) -> None:
        if self.count is None and self._is_reply(msg, "MISSION_COUNT"):
            self.count = msg.count
            self._progress(now)
            if self.count == 0:
                self._complete()
            else:
                self._request_next()
        elif self.count is not None and self._is_reply(msg, "MISSION_ITEM_INT", "MISSION_ITEM"):
            if msg.seq != len(self.items):
                return  # a late duplicate; the item we want was re-requested
            self.items.append(MissionItem.from_msg(msg))
            self._progress(now)
            if len(self.items) == self.count:
                self._complete()
            else:
                self._request_next()
        elif self._is_reply(msg, "MISSION_ACK") and msg.type != mavlink.MAV_MISSION_ACCEPTED:
            name = _result_name(msg.type)
            raise MissionRejectedError(
                f"{self.what} download refused by system {self.target_system}: {name}",
                msg.type, name,
            )  # fmt: skip

    def tick(self, now: float) -> None:
        if self._expired(now, "download"):
            self._request_next()


class ClearTx(_MissionTx):
    """MISSION_CLEAR_ALL, confirmed by MISSION_ACK(ACCEPTED)."""

    def __init__(self, link: Link, target_system: int, target_component: int, *,
                 mission_type: int = MISSION, timeout: float = MISSION_TIMEOUT_S,
                 retries: int = MISSION_RETRIES) -> None:  # fmt: skip
        super().__init__(link, target_system, target_component, mission_type, timeout, retries)

    def _send(self) -> None:
        self.mav.mission_clear_all_send(self.target_system, self.target_component,
                                        self.mission_type)  # fmt: skip

    def start(self, now: float) -> None:
        self._send()
        self._progress(now)

    def handle(self, msg, now: float) -> None:
        if not self._is_reply(msg, "MISSION_ACK"):
            return
        if msg.type != mavlink.MAV_MISSION_ACCEPTED:
            name = _result_name(msg.type)
            raise MissionRejectedError(
                f"{self.what} clear refused by system {self.target_system}: {name}", msg.type,
                name,
            )
        self.finish(True)

    def tick(self, now: float) -> None:
        if self._expired(now, "clear"):
            self._send()


class SetCurrentMessageTx(_MissionTx):
    """MISSION_SET_CURRENT(seq), confirmed by a MISSION_CURRENT showing seq."""

    def __init__(self, link: Link, target_system: int, target_component: int, seq: int, *,
                 timeout: float = MISSION_TIMEOUT_S,
                 retries: int = MISSION_RETRIES) -> None:  # fmt: skip
        super().__init__(link, target_system, target_component, MISSION, timeout, retries)
        self.seq = seq

    def _send(self) -> None:
        self.mav.mission_set_current_send(self.target_system, self.target_component, self.seq)

    def start(self, now: float) -> None:
        self._send()
        self._progress(now)

    def handle(self, msg, now: float) -> None:
        if msg.get_type() == "MISSION_CURRENT" and self.from_target(msg) and msg.seq == self.seq:
            self.finish(self.seq)

    def tick(self, now: float) -> None:
        if self._expired(now, f"set current {self.seq}"):
            self._send()
