"""SITL fleets for `gpht run --sitl` / `--sitl-px4`: one real autopilot per agent.

ArduCopter SITL (`arducopter`): instance `-I k` listens for MAVLink on TCP 5760 + 10 k,
starts simulating when a client connects, and takes its home and system id from the
command line. PX4 SITL with SIH (`px4 -i k`): runs from a copy of the build's `rootfs`,
home and simulator from its environment, and sends its API link to UDP 14540 + k; its
system id is k + 1 (its start script sets MAV_SYS_ID so).

Both bind every interface, so a run that starts SITL runs inside a private network
namespace (`unshare -n`, loopback only): `gpht run` re-executes itself there
(`in_private_network` / `reexec_in_namespace`). Each instance gets its own working folder
in the run folder (`sitl-K/`), where it writes its parameters, logs and output.

Where the binaries are: `--sitl BINARY --sitl-defaults PARM` and `--sitl-px4 BUILD`, or
the environment (`GPHT_SITL_ARDUCOPTER`, `GPHT_SITL_DEFAULTS`, `GPHT_SITL_PX4_BUILD`),
or the default build folder `~/.cache/gpht/sitl/` (see docs/sitl.md).
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from planner.errors import GphtError

NETNS_ENV = "GPHT_PRIVATE_NETNS"  # set inside the namespace this module made
CACHE = Path.home() / ".cache" / "gpht" / "sitl"
DEFAULT_ARDUCOPTER = CACHE / "ardupilot" / "build" / "sitl" / "bin" / "arducopter"
DEFAULT_DEFAULTS = CACHE / "ardupilot" / "Tools" / "autotest" / "default_params" / "copter.parm"
DEFAULT_PX4_BUILD = CACHE / "px4" / "build" / "px4_sitl_default"
ARDUPILOT_TCP_BASE = 5760
PX4_API_BASE = 14540
START_TIMEOUT_S = 30.0


class SitlError(GphtError):
    """SITL could not be started (one line naming what and why)."""


def found_arducopter() -> tuple[Path, Path] | None:
    """(binary, defaults) from the environment or the default build, if both exist."""
    binary = Path(os.environ.get("GPHT_SITL_ARDUCOPTER", DEFAULT_ARDUCOPTER))
    parm = Path(os.environ.get("GPHT_SITL_DEFAULTS", DEFAULT_DEFAULTS))
    return (binary, parm) if binary.is_file() and parm.is_file() else None


def found_px4() -> Path | None:
    """The PX4 SITL build folder from the environment or the default build, if it holds
    `bin/px4` and `rootfs`."""
    build = Path(os.environ.get("GPHT_SITL_PX4_BUILD", DEFAULT_PX4_BUILD))
    ok = (build / "bin" / "px4").is_file() and (build / "etc").is_dir()
    return build if ok else None


def found_fleet(kind: str, speedup: float) -> Sitl:
    """The SITL found at its default place for `kind` ("ardupilot" or "px4"); raises
    SitlError when it is not built."""
    if kind == "ardupilot":
        found = found_arducopter()
        if found is None:
            raise SitlError("no ArduCopter SITL built (docs/sitl.md)")
        return ArduPilotSitl(found[0], found[1], speedup)
    build = found_px4()
    if build is None:
        raise SitlError("no PX4 SITL built (docs/sitl.md)")
    return Px4Sitl(build, speedup)


def check_executable(path: Path, what: str) -> None:
    if not path.exists():
        raise SitlError(f"{what}: {path} does not exist")
    if not path.is_file() or not os.access(path, os.X_OK):
        raise SitlError(f"{what}: {path} is not an executable file")


def in_private_network() -> bool:
    return os.environ.get(NETNS_ENV) == "1"


def reexec_in_namespace(argv: list[str]) -> int:
    """Run `argv` (this very command) in a new network namespace with only loopback up,
    and return its exit status. A one-line SitlError when that is impossible."""
    unshare = shutil.which("unshare")
    ip = shutil.which("ip")
    if unshare is None or ip is None:
        missing = "unshare" if unshare is None else "ip"
        raise SitlError(f"cannot isolate SITL: `{missing}` is not installed (SITL binds every "
                        "network interface, so gpht runs it only in a private namespace)")
    probe = subprocess.run([unshare, "-n", "true"], capture_output=True, text=True)
    if probe.returncode != 0:
        why = (probe.stderr.strip().splitlines() or ["failed"])[-1]
        raise SitlError(f"cannot isolate SITL: `unshare -n` failed ({why}); it needs root or "
                        "user namespaces (SITL binds every network interface)")
    script = f'{ip} link set lo up && exec "$@"'
    env = {**os.environ, NETNS_ENV: "1"}
    return subprocess.call([unshare, "-n", "sh", "-c", script, "sh", *argv], env=env)


def port_free(port: int, kind: int = socket.SOCK_STREAM) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


@dataclass(frozen=True)
class Instance:
    """One SITL autopilot: what the planner connects to, and its system id."""

    agent: int
    connect: str
    system_id: int
    folder: Path
    log: Path


@dataclass(frozen=True)
class ArduPilotSitl:
    binary: Path
    defaults: Path
    speedup: float

    name = "ArduCopter SITL"

    def check(self) -> None:
        check_executable(self.binary, "--sitl")
        if not self.defaults.is_file():
            raise SitlError(f"--sitl-defaults: {self.defaults} is not a file")

    def instance(self, agent: int, out: Path) -> Instance:
        k = agent - 1
        port = ARDUPILOT_TCP_BASE + 10 * k
        folder = out / f"sitl-{agent}"
        return Instance(agent, f"tcp:127.0.0.1:{port}", agent, folder, folder / "sitl.log")

    def ports(self, inst: Instance) -> list[tuple[int, int]]:
        base = ARDUPILOT_TCP_BASE + 10 * (inst.agent - 1)
        return [(base + d, socket.SOCK_STREAM) for d in (0, 2, 3)]

    def prepare(self, inst: Instance) -> None:
        pass  # --wipe starts it from its defaults

    def argv(self, inst: Instance, home: tuple[float, float, float]) -> list[str]:
        lat, lon, alt = home
        return [str(self.binary), "--model", "+", "--speedup", f"{self.speedup:g}",
                "--defaults", str(self.defaults), "-I", str(inst.agent - 1),
                "--home", f"{lat:.7f},{lon:.7f},{alt:.2f},0", "--sysid", str(inst.system_id),
                "--wipe"]

    def env(self, inst: Instance, home: tuple[float, float, float]) -> dict[str, str]:
        return {}


@dataclass(frozen=True)
class Px4Sitl:
    build: Path
    speedup: float

    name = "PX4 SITL (SIH)"

    @property
    def binary(self) -> Path:
        return self.build / "bin" / "px4"

    def check(self) -> None:
        check_executable(self.binary, "--sitl-px4")
        if not (self.build / "etc").is_dir():
            raise SitlError(f"--sitl-px4: {self.build} has no etc/ (not a px4_sitl build)")

    def instance(self, agent: int, out: Path) -> Instance:
        k = agent - 1
        folder = out / f"sitl-{agent}"
        return Instance(agent, f"udpin:127.0.0.1:{PX4_API_BASE + k}", agent, folder,
                        folder / "sitl.log")

    def ports(self, inst: Instance) -> list[tuple[int, int]]:
        return [(PX4_API_BASE + inst.agent - 1, socket.SOCK_DGRAM)]

    def prepare(self, inst: Instance) -> None:
        """A fresh rootfs: its start scripts are found by the relative path `etc`."""
        link = inst.folder / "etc"
        if not link.exists():
            link.symlink_to(self.build / "etc")

    def argv(self, inst: Instance, home: tuple[float, float, float]) -> list[str]:
        # -i k: instance k (its ports are offset by k, its MAV_SYS_ID is k + 1); -d: no
        # interactive shell
        return [str(self.binary), "-i", str(inst.agent - 1), "-d"]

    def env(self, inst: Instance, home: tuple[float, float, float]) -> dict[str, str]:
        lat, lon, alt = home
        return {"PX4_SYS_AUTOSTART": "10040", "PX4_SIMULATOR": "sihsim",
                "PX4_SIM_MODEL": "sihsim_quadx", "PX4_HOME_LAT": f"{lat:.7f}",
                "PX4_HOME_LON": f"{lon:.7f}", "PX4_HOME_ALT": f"{alt:.2f}",
                "PX4_SIM_SPEED_FACTOR": f"{self.speedup:g}"}


Sitl = ArduPilotSitl | Px4Sitl


def start(sitl: Sitl, agents: list[int], homes: list[tuple[float, float, float]], out: Path,
          group) -> list[Instance]:
    """Start one instance per agent in `group` (a `processes.ProcessGroup`, which stops
    them by pid). Checks the binary and the ports first; an instance that exits at start
    is a SitlError naming it and the last line of its log."""
    sitl.check()
    instances = [sitl.instance(a, out) for a in agents]
    for inst in instances:
        for port, kind in sitl.ports(inst):
            if not port_free(port, kind):
                raise SitlError(f"{sitl.name} instance {inst.agent}: port {port} on "
                                "127.0.0.1 is already in use")
    for inst, home in zip(instances, homes, strict=True):
        inst.folder.mkdir(parents=True, exist_ok=True)
        sitl.prepare(inst)
        group.start(sitl.argv(inst, home), inst.log, cwd=inst.folder,
                    env=sitl.env(inst, home))
    time.sleep(0.5)
    for inst, p in zip(instances, group.procs[-len(instances):], strict=True):
        if p.poll() is not None:
            lines = inst.log.read_text(errors="replace").strip().splitlines()
            raise SitlError(f"{sitl.name} instance {inst.agent} ({sitl.argv(inst, (0, 0, 0))[0]}) "
                            f"exited at start with status {p.returncode}: "
                            f"{lines[-1] if lines else 'no output'}")
    return instances


def python_argv() -> list[str]:
    """This process's command line, to run it again inside the namespace."""
    return [sys.executable, "-m", "planner.cli", *sys.argv[1:]]
