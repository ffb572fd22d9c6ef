"""One line per figure, so `make bench` reads as a checklist."""

from __future__ import annotations

FAILED: list[str] = []


def line(what: str, figure: str, detail: str, ok: bool) -> None:
    mark = "ok  " if ok else "MISS"
    if not ok:
        FAILED.append(what)
    print(f"[{mark}] {what:<52} {figure:>12}   {detail}", flush=True)
