"""The truth log: where each stub vehicle really was, for metrics the planners never see.

JSON lines, one object each: {"t", "sysid", "x", "y", "alt"} for positions (domain units,
altitude in metres above home) every `interval` simulated seconds, and
{"t", "sysid", "event", "x", "y", ...} for events such as "reached" (with "seq").
"""

from __future__ import annotations

import json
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
