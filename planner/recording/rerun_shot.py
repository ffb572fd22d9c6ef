"""Screenshots of a recording in the real Rerun viewer, on a machine without a screen.

`rerun --screenshot-to PNG FILES` renders the viewer and exits. Here it runs under a
private Xvfb display with Mesa's software Vulkan (Debian `xvfb`, `mesa-vulkan-drivers`),
its gRPC server bound to loopback on a free port, its warnings (the notification boxes
about the software rasterizer and the container) silenced, and with the shot variant
of the run's blueprint (`planner.recording.rerun_layout.blueprint(shot=True)`): side panels
hidden, and playback that ends on the last step before the shot.

    python -m planner.recording.rerun_shot RUN_FOLDER OUT.png [--size 1600x1000] [--width 1600]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from planner.recording.rerun_log import APP_ID, rerun_exe

XVFB = "Xvfb"
VULKAN_ICDS = Path("/usr/share/vulkan/icd.d")


def missing() -> str | None:
    """Why a screenshot cannot be taken here, or None if it can."""
    if rerun_exe() is None:
        return "no rerun viewer executable (rerun-sdk's rerun_cli)"
    if shutil.which(XVFB) is None:
        return "no Xvfb (Debian package xvfb)"
    if not any(VULKAN_ICDS.glob("lvp_icd*.json")):
        return "no Mesa software Vulkan driver (Debian package mesa-vulkan-drivers)"
    return None


def free_tcp_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _free_display() -> int:
    for n in range(90, 200):
        if not Path(f"/tmp/.X11-unix/X{n}").exists() and not Path(f"/tmp/.X{n}-lock").exists():
            return n
    raise RuntimeError("no free X display number in 90..199")


def _start_xvfb(size: tuple[int, int]) -> tuple[subprocess.Popen, int]:
    display = _free_display()
    # The pointer starts at the screen's centre: below the window (which the viewer
    # doubles for its shot), so that no tooltip covers a view.
    screen = (2 * size[0], 4 * size[1] + 200)
    proc = subprocess.Popen([XVFB, f":{display}", "-screen", "0", f"{screen[0]}x{screen[1]}x24",
                             "-nolisten", "tcp"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 10
    while not Path(f"/tmp/.X11-unix/X{display}").exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            proc.wait()
            raise RuntimeError(f"Xvfb :{display} did not start")
        time.sleep(0.05)
    return proc, display


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def run_layout(files: list[Path]) -> tuple[list[int], str]:
    """The agents and the run kind of a recording, as its blueprint was made for them."""
    from planner.recording.replay import load

    run = load(files)
    flown = any("uploads" in a.metrics for a in run.agents.values())
    return sorted(run.agents), "flight" if flown else "sim"


def _with_blueprint(files: list[Path], out: Path, bp) -> None:
    import rerun as rr

    from planner.recording.replay import read_chunks

    chunks = [c for f in files for c in read_chunks(f)]
    run_id = _recording_id(files[0])
    rec = rr.RecordingStream(APP_ID, recording_id=run_id, send_properties=False)
    rec.save(out, default_blueprint=bp)
    rec.send_chunks(chunks)
    rec.flush()
    rec.disconnect()


def _recording_id(path: Path) -> str:
    from rerun.chunk import RrdReader

    return RrdReader(path).recordings()[0].recording_id


def shoot(files: list[Path], out: Path, *, size: tuple[int, int] = (1600, 1000),
          timeout: float = 240.0) -> Path:
    """Render `files` (one recording) in the viewer at its last step into `out` (PNG, at
    the viewer's pixel density). Raises RuntimeError with the viewer's last words."""
    from planner.recording.rerun_layout import blueprint

    reason = missing()
    if reason:
        raise RuntimeError(f"cannot take a screenshot: {reason}")
    agents, kind = run_layout(files)
    out = Path(out).resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    out.unlink(missing_ok=True)
    with tempfile.TemporaryDirectory(prefix="gpht-shot-") as tmp:
        # A viewer given a blueprint file next to recordings keeps the recordings' own
        # default blueprint: the shot reads one temporary file with the shot variant as
        # its default instead.
        shot = Path(tmp) / "shot.rrd"
        _with_blueprint(files, shot, blueprint(agents, kind, shot=True))
        runtime = Path(tmp) / "xdg"
        runtime.mkdir(mode=0o700)
        xvfb, display = _start_xvfb(size)
        try:
            env = {**os.environ, "DISPLAY": f":{display}", "XDG_RUNTIME_DIR": str(runtime),
                   "RUST_LOG": "error", "WGPU_BACKEND": "vulkan", "HOME": tmp}
            argv = [rerun_exe(), "--bind", "127.0.0.1", "--port", str(free_tcp_port()),
                    "--window-size", f"{size[0]}x{size[1]}", "--hide-welcome-screen",
                    "--screenshot-to", str(out), str(shot)]
            log = Path(tmp) / "viewer.log"
            with open(log, "w") as f:
                viewer = subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT, env=env)
                try:
                    viewer.wait(timeout=timeout)
                except subprocess.TimeoutExpired:
                    _stop(viewer)
                    raise RuntimeError(f"viewer took over {timeout:g} s") from None
            if viewer.returncode != 0 or not out.exists():
                tail = log.read_text().strip().splitlines()[-3:]
                raise RuntimeError(f"viewer exit {viewer.returncode}: " + " | ".join(tail))
        finally:
            _stop(xvfb)
    return out


def shrink(png: Path, out: Path, width: int) -> Path:
    """A smaller copy for documentation: `width` pixels wide, 256 colours."""
    from PIL import Image

    img = Image.open(png).convert("RGB")
    h = round(img.height * width / img.width)
    img.resize((width, h), Image.LANCZOS).quantize(256).save(out, optimize=True)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m planner.recording.rerun_shot", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", type=Path, help="a run folder or .rrd files' folder")
    p.add_argument("out", type=Path, help="the PNG to write")
    p.add_argument("--size", default="1600x1000", help="viewer window, in points")
    p.add_argument("--width", type=int, help="shrink the PNG to this width (256 colours)")
    args = p.parse_args(argv)
    from planner.recording.replay import ReplayError, run_files

    try:
        w, h = (int(v) for v in args.size.lower().split("x"))
        files = run_files([args.run])
        shot = shoot(files, args.out, size=(w, h))
        if args.width:
            shrink(shot, shot, args.width)
    except (ValueError, ReplayError, RuntimeError) as exc:
        print(f"rerun_shot: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
