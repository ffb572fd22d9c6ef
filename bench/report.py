"""One line per figure, so `make bench` reads as a checklist."""

from __future__ import annotations

FAILED: list[str] = []


def line(what: str, figure: str, detail: str, ok: bool | None) -> None:
    """A figure against its target (`ok`), or only a figure to know (`ok` None)."""
    mark = "info" if ok is None else "ok  " if ok else "MISS"
    if ok is False:
        FAILED.append(what)
    print(f"[{mark}] {what:<52} {figure:>12}   {detail}", flush=True)
