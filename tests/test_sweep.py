"""`gpht compare` sweeps: on a real local Dask cluster (a scheduler and two workers on
127.0.0.1, as separate processes) the results equal the local pool's, a worker killed
mid-sweep loses no finished job and its unfinished ones run again, an interrupted sweep
resumes from its job files, and an unreachable scheduler is one line and a failure."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from planner.flight.processes import child_env
from sim_stub.testing import ctrl_c_able

pytestmark = pytest.mark.flight

GPHT = [sys.executable, "-m", "planner.cli"]
DASK = str(Path(sys.executable).with_name("dask"))

# Big enough that a job takes a while (so a worker can be caught mid-job), small enough
# that the whole sweep stays a few seconds of work.
MID = """
[scenario]
name = "mid"
seed = 4
agents = 2
n_trn = 40
method = "gpht"

[domain]
grid = 30

[field]
kind = "paper"

[sharing]
mode = "data"
R_c = 0.3
"""


@pytest.fixture
def mid_config(tmp_path: Path) -> Path:
    p = tmp_path / "mid.toml"
    p.write_text(MID)
    return p


def _stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.terminate()
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(10)


def _wait(predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture
def cluster(tmp_path: Path):
    """A scheduler and two single-threaded workers on 127.0.0.1; stopped by pid."""
    info = tmp_path / "scheduler.json"
    procs: list[subprocess.Popen] = []
    logs = {}

    def start(name: str, *argv: str) -> subprocess.Popen:
        logs[name] = tmp_path / f"{name}.log"
        with open(logs[name], "w") as log:
            # Scratch space and lock files in the test's folder, not the shared /tmp.
            env = {**child_env(), "DASK_TEMPORARY_DIRECTORY": str(tmp_path)}
            p = subprocess.Popen([DASK, *argv], stdout=log, stderr=subprocess.STDOUT,
                                 stdin=subprocess.DEVNULL, env=env, cwd=tmp_path)
        procs.append(p)
        return p

    try:
        start("scheduler", "scheduler", "--host", "127.0.0.1", "--port", "0",
              "--no-dashboard", "--scheduler-file", str(info))
        _wait(lambda: info.exists() and info.stat().st_size > 0, 60, "the scheduler")
        address = json.loads(info.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        workers = {}
        for name in ("w1", "w2"):
            # No nanny: each worker is one process, so killing its pid kills the worker.
            workers[name] = start(name, "worker", address, "--name", name, "--nthreads", "1",
                                  "--no-nanny", "--host", "127.0.0.1", "--no-dashboard")
        from distributed import Client

        with Client(address, timeout=30, set_as_default=False) as c:
            c.wait_for_workers(2, timeout=60)
        yield address, workers, logs
    finally:
        for p in reversed(procs):
            _stop(p)


# The sweeps' results are compared, not their figures: none are drawn.
COMPARE = [*GPHT, "compare", "--figures", "off"]


def _compare(*args, timeout=240) -> subprocess.CompletedProcess:
    return subprocess.run([*COMPARE, *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


def _summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def test_dask_sweep_equals_local_pool_and_survives_a_killed_worker(cluster, mid_config,
                                                                    tmp_path):
    address, workers, logs = cluster
    local = tmp_path / "local"
    r = _compare("--config", mid_config, "--seeds", 5, "--out", local, "--jobs", 2)
    assert r.returncode == 0, r.stderr

    out = tmp_path / "dask"
    jobs = out / "jobs"
    sweep = subprocess.Popen([*COMPARE, "--config", str(mid_config), "--seeds", "5",
                              "--out", str(out), "--scheduler", address],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        from distributed import Client

        with Client(address, timeout=30, set_as_default=False) as c:
            w1 = next(a for a, w in c.scheduler_info()["workers"].items()
                      if w["name"] == "w1")

            def busy_after_first_results() -> bool:
                done = list(jobs.glob("*.pkl")) if jobs.exists() else []
                return len(done) >= 2 and bool(c.processing().get(w1))

            _wait(busy_after_first_results, 180, "two results and a busy worker w1")
            finished = {p.name: p.stat().st_mtime_ns for p in jobs.glob("*.pkl")}
            # The jobs w1 holds and has not returned yet (a key names its job).
            lost = {k.split("-", 1)[1].rsplit("-", 1)[0] for k in c.processing()[w1]}
            workers["w1"].send_signal(signal.SIGKILL)
            workers["w1"].wait(10)
        stdout, stderr = sweep.communicate(timeout=240)
    finally:
        _stop(sweep)
    assert sweep.returncode == 0, stderr
    assert "means over 5 seeds" in stdout
    lost -= {Path(n).stem for n in finished}
    assert lost, "w1 held no unfinished job when it was killed"
    # Finished jobs were kept as they were; w1's unfinished ones ran again elsewhere.
    assert {p.name: p.stat().st_mtime_ns for p in jobs.glob("*.pkl")
            if p.name in finished} == finished
    assert {p.stem for p in jobs.glob("*.pkl")} == {
        f"{m}-seed{s}" for m in ("gp", "gpht") for s in range(4, 9)}
    assert lost <= {p.stem for p in jobs.glob("*.pkl")}
    assert "name: w1" in logs["scheduler"].read_text()  # the scheduler saw it go
    assert _summary(out) == _summary(local)


def test_unreachable_scheduler_is_one_line_and_a_failure(mid_config, tmp_path):
    with socket.socket() as s:  # a port on loopback that nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    r = _compare("--config", mid_config, "--seeds", 1, "--out", tmp_path / "o",
              "--scheduler", address, "--scheduler-timeout", 1, timeout=120)
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and address in lines[0] and "Traceback" not in r.stderr
    r = _compare("--config", mid_config, "--seeds", 1, "--out", tmp_path / "o",
              "--scheduler", "tcp://no-port-here", timeout=120)
    assert r.returncode != 0 and len(r.stderr.strip().splitlines()) == 1
    assert "tcp://no-port-here" in r.stderr


def test_interrupted_sweep_resumes_where_it_stopped(mid_config, tmp_path):
    # 16 jobs, interrupted after 2: on a loaded machine, the 4 left of 6 were seen to
    # finish before the interrupt landed.
    full = tmp_path / "full"
    r = _compare("--config", mid_config, "--seeds", 8, "--out", full, "--jobs", 1)
    assert r.returncode == 0, r.stderr

    out = tmp_path / "resumed"
    jobs = out / "jobs"
    p = subprocess.Popen([*COMPARE, "--config", str(mid_config), "--seeds", "8",
                          "--out", str(out), "--jobs", "1"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, preexec_fn=ctrl_c_able)
    try:
        _wait(lambda: jobs.exists() and len(list(jobs.glob("*.pkl"))) >= 2, 180,
              "two job files")
        p.send_signal(signal.SIGINT)
        _, stderr = p.communicate(timeout=60)
    finally:
        _stop(p)
    assert p.returncode == 130 and "interrupted" in stderr
    kept = {f.name: f.stat().st_mtime_ns for f in jobs.glob("*.pkl")}
    assert 2 <= len(kept) < 16 and not list(jobs.glob("*.tmp"))
    assert not (out / "summary.json").exists()

    # A damaged file is run again; the files already there are not.
    damaged = sorted(kept)[0]
    (jobs / damaged).write_bytes(b"not a pickle")
    r = _compare("--config", mid_config, "--seeds", 8, "--out", out, "--jobs", 2)
    assert r.returncode == 0, r.stderr
    now = {f.name: f.stat().st_mtime_ns for f in jobs.glob("*.pkl")}
    assert len(now) == 16
    assert all(now[n] == t for n, t in kept.items() if n != damaged)
    assert now[damaged] != kept[damaged]
    assert _summary(out) == _summary(full)

    # Other inputs (an edited scenario of the same name) never reuse these files.
    edited = tmp_path / "edited.toml"
    edited.write_text(MID.replace("n_trn = 40", "n_trn = 39"))
    r = _compare("--config", edited, "--seeds", 1, "--out", out, "--jobs", 1)
    assert r.returncode == 0, r.stderr
    assert all(f.stat().st_mtime_ns != now[f.name] for f in jobs.glob("*seed4.pkl"))


def test_the_code_fingerprint_follows_every_source_file(tmp_path):
    from planner.cli.sweep import code_fingerprint

    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "a.py").write_text("x = 1\n")
    (pkg / "sub" / "b.py").write_text("y = 2\n")
    (pkg / "notes.txt").write_text("not code")
    first = code_fingerprint(pkg)
    (pkg / "notes.txt").write_text("still not code")
    assert code_fingerprint(pkg) == first
    (pkg / "sub" / "b.py").write_text("y = 3\n")
    assert code_fingerprint(pkg) != first
    (pkg / "sub" / "b.py").write_text("y = 2\n")
    assert code_fingerprint(pkg) == first
    (pkg / "sub" / "b.py").rename(pkg / "b.py")  # same contents, another module
    assert code_fingerprint(pkg) != first


def test_a_job_file_from_other_code_is_run_again(mid_config, tmp_path):
    import pickle

    from planner.cli.sweep import code_fingerprint, job_key

    out = tmp_path / "o"
    r = _compare("--config", mid_config, "--seeds", 2, "--out", out, "--jobs", 1)
    assert r.returncode == 0, r.stderr
    files = sorted((out / "jobs").glob("*.pkl"))
    assert len(files) == 4
    before = {f.name: f.stat().st_mtime_ns for f in files}
    stored = pickle.loads(files[0].read_bytes())
    assert stored["key"] == job_key(stored["job"], code_fingerprint())  # this code's key
    # What a gpht without the fingerprint left: the same job, keyed by its inputs alone.
    stale = files[0]
    stored["key"] = job_key(stored["job"])
    stale.write_bytes(pickle.dumps(stored))
    stamped = stale.stat().st_mtime_ns
    r = _compare("--config", mid_config, "--seeds", 2, "--out", out, "--jobs", 1)
    assert r.returncode == 0, r.stderr
    after = {f.name: f.stat().st_mtime_ns for f in (out / "jobs").glob("*.pkl")}
    assert after[stale.name] != stamped
    assert pickle.loads(stale.read_bytes())["key"] != stored["key"]
    assert all(after[n] == t for n, t in before.items() if n != stale.name)
