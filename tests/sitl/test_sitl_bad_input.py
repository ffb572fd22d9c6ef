"""`gpht run --sitl` on bad input: one line naming the problem, a non-zero status, and
no process left behind. The first three need no SITL (they fail before one would fly);
the last flies a real ArduCopter that can never arm."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from sitl_support import REPO, in_namespace

from planner.flight import sitl

SCENARIO = """
[scenario]
name = "bad"
agents = 1
n_trn = 4
[field]
kind = "paper"
"""


def gpht_run(*args: object, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "planner.cli", "run", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, cwd=REPO)


def one_line_error(r: subprocess.CompletedProcess) -> str:
    assert r.returncode != 0
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    return lines[0]


@pytest.fixture
def cfg(tmp_path: Path) -> Path:
    p = tmp_path / "bad.toml"
    p.write_text(SCENARIO)
    return p


def children_alive(pid_file_dir: Path) -> list[str]:
    out = subprocess.run(["pgrep", "-f", str(pid_file_dir)], capture_output=True, text=True)
    return out.stdout.split()


def test_missing_binary(cfg, tmp_path):
    parm = tmp_path / "copter.parm"
    parm.write_text("")
    line = one_line_error(gpht_run("--config", cfg, "--sitl", tmp_path / "nope",
                                   "--sitl-defaults", parm, "--out", tmp_path / "run"))
    assert "nope" in line and "does not exist" in line


def test_binary_not_executable(cfg, tmp_path):
    binary = tmp_path / "arducopter"
    binary.write_text("not a program")
    line = one_line_error(gpht_run("--config", cfg, "--sitl", binary, "--sitl-defaults", binary,
                                   "--out", tmp_path / "run"))
    assert str(binary) in line and "not an executable" in line


def test_binary_that_exits_at_start(cfg, tmp_path):
    if subprocess.run(["unshare", "-n", "true"], capture_output=True).returncode != 0:
        pytest.skip("cannot make a private network namespace (unshare -n)")
    binary = tmp_path / "arducopter"
    binary.write_text("#!/bin/sh\necho 'bad option' >&2\nexit 3\n")
    binary.chmod(0o755)
    r = gpht_run("--config", cfg, "--sitl", binary, "--sitl-defaults", binary,
                 "--out", tmp_path / "run")
    line = one_line_error(r)
    assert "exited at start with status 3" in line and "bad option" in line
    assert not children_alive(tmp_path)


def test_port_already_in_use(cfg, tmp_path):
    """Inside one namespace: something holds 5760, then `gpht run --sitl` starts."""
    if subprocess.run(["unshare", "-n", "true"], capture_output=True).returncode != 0:
        pytest.skip("cannot make a private network namespace (unshare -n)")
    binary = tmp_path / "arducopter"
    binary.write_text("#!/bin/sh\nsleep 30\n")
    binary.chmod(0o755)
    script = tmp_path / "hold.py"
    script.write_text(
        "import socket, subprocess, sys\n"
        "s = socket.socket(); s.bind(('127.0.0.1', 5760)); s.listen()\n"
        "r = subprocess.run(sys.argv[1:], capture_output=True, text=True,\n"
        f"                   env={{**__import__('os').environ, '{sitl.NETNS_ENV}': '1'}})\n"
        "sys.stderr.write(r.stderr); sys.exit(r.returncode)\n")
    r = in_namespace(sys.executable, script, sys.executable, "-m", "planner.cli", "run",
                     "--config", cfg, "--sitl", binary, "--sitl-defaults", binary,
                     "--out", tmp_path / "run", timeout=60)
    line = one_line_error(r)
    assert "port 5760" in line and "already in use" in line
    assert not children_alive(tmp_path)


@pytest.mark.sitl
@pytest.mark.timeout(300)
def test_never_armable_names_the_prearm_text(cfg, tmp_path):
    found = sitl.found_arducopter()
    if found is None:
        if os.environ.get("GPHT_REQUIRE_SITL") == "1":
            pytest.fail("ArduCopter SITL not found")
        pytest.skip("ArduCopter SITL not found (see docs/sitl.md)")
    binary, parm = found
    # A throttle failsafe above the throttle stick's resting PWM (1000): a pre-arm check
    # that never passes.
    bad = tmp_path / "copter.parm"
    bad.write_text(parm.read_text() + "\nFS_THR_ENABLE 1\nFS_THR_VALUE 1100\n")
    r = gpht_run("--config", cfg, "--sitl", binary, "--sitl-defaults", bad, "--speedup", 5,
                 "--arm-timeout", 15, "--out", tmp_path / "run", timeout=240)
    line = one_line_error(r)
    # ArduCopter 4.7 answers an arming command with "Arm: <check>" and repeats the
    # failing checks as "PreArm: <check>" every 30 s; the line carries the last of them.
    assert "not armable" in line and "Arm: Radio failsafe on" in line, line
    assert not children_alive(tmp_path)
