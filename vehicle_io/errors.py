"""Errors raised by vehicle_io. Each is a `VehicleIOError`, whose message is one line
for the user and whose `status` is the exit status a command line should end with."""

from __future__ import annotations


class VehicleIOError(Exception):
    """Base class of every vehicle_io error (a link, a vehicle or a file the user can fix)."""

    status = 1


class LinkURLError(VehicleIOError):
    """A connection URL that cannot be opened (bad scheme, host or port)."""

    status = 2


class NoHeartbeatError(VehicleIOError):
    """Nothing (or nothing from the target system) was heard within the timeout."""


class WrongSystemIdError(NoHeartbeatError):
    """Heartbeats arrived, but only from other system ids than the target."""


class NotReachedError(VehicleIOError):
    """A state waited for (a mode, armed, an altitude) did not show within the timeout."""


class CommandError(VehicleIOError):
    """A COMMAND_LONG/COMMAND_INT that was refused or never acknowledged.

    `result` is the MAV_RESULT of a refusal, or None for a timeout.
    """

    def __init__(self, message: str, result: int | None = None) -> None:
        super().__init__(message)
        self.result = result


class MissionError(VehicleIOError):
    """A mission transfer that failed: timeout, protocol error or an error MISSION_ACK."""


class MissionRejectedError(MissionError):
    """The vehicle answered a mission transfer with an error MISSION_ACK."""

    def __init__(self, message: str, result: int, result_name: str) -> None:
        super().__init__(message)
        self.result = result
        self.result_name = result_name


class MissionFileError(VehicleIOError):
    """A mission file (.plan or .waypoints) that cannot be read."""

    status = 2
