"""Screenshots of a recording in the real Rerun viewer, on a machine without a screen.

`rerun --screenshot-to PNG FILES` renders the viewer and exits. Here it runs under a
private Xvfb display with Mesa's software Vulkan (Debian `xvfb`, `mesa-vulkan-drivers`),
its gRPC server bound to loopback on a free port, its warnings (the notification boxes
about the software rasterizer and the container) silenced, and with the shot variant
of the run's blueprint (`planner.recording.rerun_layout.blueprint(shot=True)`): side panels
hidden, and playback that ends on the last step before the shot.

`hover` shows what a pointer held over a view reads (the tooltip), which `--screenshot-to`
cannot: the viewer runs on, the pointer is moved with `xdotool` (Debian `xdotool`), and
the screen is grabbed. Xvfb then runs without its Composite extension: with it the
viewer's window gets a 32-bit visual that an X grab reads as black.

    python -m planner.recording.rerun_shot RUN_FOLDER OUT.png [--size 1600x1000] [--width 1600]
        [--hover X,Y [--crop X0,Y0,X1,Y1]]   (window points: agent 1's estimate is near
        194,116 at 1600x1000)
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from planner.recording.rerun_log import APP_ID, rerun_exe

XVFB = "Xvfb"
XDOTOOL = "xdotool"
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


def _start_xvfb(screen: tuple[int, int], composite: bool = True) -> tuple[subprocess.Popen, int]:
    display = _free_display()
    argv = [XVFB, f":{display}", "-screen", "0", f"{screen[0]}x{screen[1]}x24", "-nolisten", "tcp"]
    if not composite:
        argv += ["-extension", "Composite"]
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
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


@contextlib.contextmanager
def _viewer(files: list[Path], size: tuple[int, int], screen: tuple[int, int],
            extra: list[str], composite: bool = True):
    """The viewer on `files` with the shot blueprint, on a private Xvfb display: yields
    (process, display number, its log file). Stops both."""
    from planner.recording.rerun_layout import blueprint

    reason = missing()
    if reason:
        raise RuntimeError(f"cannot take a screenshot: {reason}")
    agents, kind = run_layout(files)
    with tempfile.TemporaryDirectory(prefix="gpht-shot-") as tmp:
        # A viewer given a blueprint file next to recordings keeps the recordings' own
        # default blueprint: the shot reads one temporary file with the shot variant as
        # its default instead.
        shot = Path(tmp) / "shot.rrd"
        _with_blueprint(files, shot, blueprint(agents, kind, shot=True))
        runtime = Path(tmp) / "xdg"
        runtime.mkdir(mode=0o700)
        xvfb, display = _start_xvfb(screen, composite)
        viewer = None
        try:
            env = {**os.environ, "DISPLAY": f":{display}", "XDG_RUNTIME_DIR": str(runtime),
                   "RUST_LOG": "error", "WGPU_BACKEND": "vulkan", "HOME": tmp}
            argv = [rerun_exe(), "--bind", "127.0.0.1", "--port", str(free_tcp_port()),
                    "--window-size", f"{size[0]}x{size[1]}", "--hide-welcome-screen",
                    *extra, str(shot)]
            log = Path(tmp) / "viewer.log"
            with open(log, "w") as f:
                viewer = subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT, env=env)
                yield viewer, display, log
        finally:
            if viewer is not None:
                _stop(viewer)
            _stop(xvfb)


def _last_words(viewer: subprocess.Popen, log: Path) -> str:
    tail = log.read_text().strip().splitlines()[-3:]
    return f"viewer exit {viewer.returncode}: " + " | ".join(tail)


def shoot(files: list[Path], out: Path, *, size: tuple[int, int] = (1600, 1000),
          timeout: float = 240.0) -> Path:
    """Render `files` (one recording) in the viewer at its last step into `out` (PNG, at
    the viewer's pixel density). Raises RuntimeError with the viewer's last words."""
    out = Path(out).resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    out.unlink(missing_ok=True)
    # The pointer starts at the screen's centre: below the window (which the viewer
    # doubles for its shot), so that no tooltip covers a view.
    screen = (2 * size[0], 4 * size[1] + 200)
    with _viewer(files, size, screen, ["--screenshot-to", str(out)]) as (viewer, _, log):
        try:
            viewer.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise RuntimeError(f"viewer took over {timeout:g} s") from None
        if viewer.returncode != 0 or not out.exists():
            raise RuntimeError(_last_words(viewer, log))
    return out


def hover(files: list[Path], out: Path, at: tuple[int, int], *,
          size: tuple[int, int] = (1600, 1000), timeout: float = 240.0) -> Path:
    """The viewer on `files` at their last step with the pointer held at `at` (window
    points), grabbed into `out` (PNG, one pixel per point): what its tooltip shows there.
    The grab waits until the screen stops changing (playback has reached the end), then
    until the tooltip has come."""
    from PIL import ImageChops, ImageGrab

    if shutil.which(XDOTOOL) is None:
        raise RuntimeError("cannot move the pointer: no xdotool (Debian package xdotool)")
    out = Path(out).resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    with _viewer(files, size, size, [], composite=False) as (viewer, display, log):
        deadline = time.monotonic() + timeout

        def settled(quiet_s: int):
            """The screen once it has shown something and not changed for `quiet_s` s."""
            prev, quiet = None, 0
            while quiet < quiet_s:
                if viewer.poll() is not None:
                    raise RuntimeError(_last_words(viewer, log))
                if time.monotonic() > deadline:
                    raise RuntimeError(f"the viewer's screen still changed after {timeout:g} s")
                time.sleep(1.0)
                now = ImageGrab.grab(xdisplay=f":{display}").convert("RGB")
                blank = now.getextrema() == ((0, 0), (0, 0), (0, 0))
                same = prev is not None and ImageChops.difference(prev, now).getbbox() is None
                quiet = quiet + 1 if same and not blank else 0
                prev = now
            return prev

        settled(3)  # loaded, and playback at its end
        # A few small moves: egui shows a tooltip once the pointer has moved onto a view.
        for k in range(5):
            subprocess.run([XDOTOOL, "mousemove", str(at[0] - 4 + k), str(at[1] - 4 + k)],
                           env={**os.environ, "DISPLAY": f":{display}"}, check=True,
                           timeout=10)
            time.sleep(0.3)
        time.sleep(1.0)
        settled(2).save(out)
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
    p.add_argument("--hover", metavar="X,Y",
                   help="hold the pointer at window point X,Y and grab its tooltip")
    p.add_argument("--crop", metavar="X0,Y0,X1,Y1", help="with --hover: keep this box only")
    args = p.parse_args(argv)
    from planner.recording.replay import ReplayError, run_files

    try:
        w, h = (int(v) for v in args.size.lower().split("x"))
        files = run_files([args.run])
        if args.hover:
            x, y = (int(v) for v in args.hover.split(","))
            shot = hover(files, args.out, (x, y), size=(w, h))
            if args.crop:
                from PIL import Image

                box = tuple(int(v) for v in args.crop.split(","))
                Image.open(shot).crop(box).save(shot, optimize=True)
        else:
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
