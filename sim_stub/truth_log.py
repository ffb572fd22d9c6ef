"""The truth log: where each stub vehicle really was, for metrics the planners never see.

JSON lines, one object each: {"t", "sysid", "x", "y", "alt"} for positions (domain units,
altitude in metres above home) every `interval` simulated seconds, and
{"t", "sysid", "event", "x", "y", ...} for events such as "reached" (with "seq"),
"landed", "fence_breach" (with "shape": inclusion, exclusion or circle, and "action":
the mode switched to, or "report") and "fence_cleared". The file is buffered: read it
(`read_track`, `read_events`) once the stub has stopped.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import IO, Any


class TruthLog:
    def __init__(self, path: str, interval: float = 0.1) -> None:
        self.interval = interval
        self._f: IO[str] = open(path, "w", buffering=1 << 16)  # noqa: SIM115

    def _write(self, obj: dict[str, Any]) -> None:
        self._f.write(json.dumps(obj, separators=(",", ":")) + "\n")

    def position(self, sysid: int, t: float, x: float, y: float, alt: float) -> None:
        self._write({"t": round(t, 4), "sysid": sysid, "x": x, "y": y, "alt": round(alt, 3)})

    def event(self, sysid: int, t: float, kind: str, x: float, y: float, **extra: Any) -> None:
        self._write({"t": round(t, 4), "sysid": sysid, "event": kind, "x": x, "y": y, **extra})

    def flush(self) -> None:
        self._f.flush()

    def close(self) -> None:
        self._f.close()


def _rows(path: str | Path, sysid: int):
    with open(path) as f:
        for line in f:
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut short by a killed stub
            if row.get("sysid") == sysid:
                yield row


def read_track(path: str | Path, sysid: int) -> list[tuple[float, float, float, float]]:
    """Where vehicle `sysid` flew: (t, x, y, alt) in time order, domain units and metres
    above home."""
    return [(r["t"], r["x"], r["y"], r["alt"]) for r in _rows(path, sysid) if "event" not in r]


def read_events(path: str | Path, sysid: int, kind: str | None = None) -> list[dict[str, Any]]:
    """Vehicle `sysid`'s events (of one `kind`, or all), in time order."""
    return [r for r in _rows(path, sysid)
            if "event" in r and (kind is None or r["event"] == kind)]  # fmt: skip
