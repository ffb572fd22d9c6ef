"""User-facing errors: the CLI prints their message on one line and exits with `status`."""

from __future__ import annotations


class GphtError(Exception):
    """An error the user can fix (bad input, unreachable vehicle, rejected mission)."""

    status = 1


class InputError(GphtError):
    """Bad command-line input: one line and exit status 2, as for a bad scenario."""

    status = 2
