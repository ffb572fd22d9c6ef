"""Sweeps: many independent jobs, each result kept on disk the moment it arrives.

`run(fn, jobs, folder, ...)` calls `fn(job)` for every job and returns the results in job
order. The jobs run on local processes (`workers`), or on a Dask distributed cluster
when `scheduler` is its address (`tcp://host:8786`): the same function on the same
inputs, so the results are the same either way.

Each result is written to `folder/<name>.pkl` as soon as it arrives (to a temporary file
first, then renamed, so a file is never half written). A file records the job's key, a
hash of the job and of `fingerprint`; a later sweep with the same key loads the file
instead of running the job again, so an interrupted sweep resumes where it stopped. A
file that cannot be read, or that belongs to other inputs, is run again and replaced.
`gpht compare` fingerprints the planner's own source (`code_fingerprint`), so a sweep
run again after the code changed (an upgrade, an edit) recomputes rather than reusing
results the new code would not give.

On Dask, a worker that dies takes with it only the jobs it was running: the scheduler
runs those again on the workers left, and every result that had arrived is already on
disk. The files are pickles: load only folders you wrote.
"""

from __future__ import annotations

import hashlib
import os
import pickle
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from planner.errors import GphtError

CONNECT_TIMEOUT_S = 10.0
PLANNER = Path(__file__).resolve().parents[1]  # the package whose code makes a result


def code_fingerprint(package: Path = PLANNER) -> str:
    """A hash of every Python source file of `package` (the planner), by path and
    contents: what a job's result depends on besides its inputs."""
    h = hashlib.sha256()
    for f in sorted(package.rglob("*.py")):
        h.update(f.relative_to(package).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


def job_key(job: Any, fingerprint: str = "") -> str:
    """What identifies a job's result: its inputs, as text, and the caller's fingerprint."""
    return hashlib.sha256(f"{fingerprint}\n{job!r}".encode()).hexdigest()


def _load(path: Path, key: str) -> tuple[bool, Any]:
    try:
        with open(path, "rb") as f:
            stored = pickle.load(f)
    except (OSError, EOFError, pickle.UnpicklingError, AttributeError, ImportError,
            IndexError, TypeError, ValueError):
        return False, None
    if not isinstance(stored, dict) or stored.get("key") != key:
        return False, None
    return True, stored.get("result")


def _store(path: Path, key: str, job: Any, result: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            pickle.dump({"key": key, "job": job, "result": result}, f,
                        protocol=pickle.HIGHEST_PROTOCOL)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:  # Ctrl-C mid-write included: leave no half-written file behind
        tmp.unlink(missing_ok=True)
        raise


def run(
    fn: Callable[[Any], Any],
    jobs: Sequence[Any],
    folder: Path,
    *,
    names: Sequence[str],
    fingerprint: str = "",
    workers: int = 1,
    scheduler: str | None = None,
    connect_timeout: float = CONNECT_TIMEOUT_S,
    on_result: Callable[[], None] | None = None,
) -> list[Any]:
    """Results of `fn(job)` for each job, in order; `names[i]` names job i's file."""
    if len(set(names)) != len(names) or len(names) != len(jobs):
        raise ValueError("sweep: every job needs its own name")
    folder.mkdir(parents=True, exist_ok=True)
    keys = [job_key(job, fingerprint) for job in jobs]
    paths = [folder / f"{name}.pkl" for name in names]
    results: list[Any] = [None] * len(jobs)
    todo = []
    for i, (path, key) in enumerate(zip(paths, keys, strict=True)):
        found, result = _load(path, key)
        if found:
            results[i] = result
            if on_result:
                on_result()
        else:
            todo.append(i)

    def arrived(i: int, result: Any) -> None:
        _store(paths[i], keys[i], jobs[i], result)
        results[i] = result
        if on_result:
            on_result()

    if scheduler and todo:
        _on_dask(fn, jobs, todo, keys, names, scheduler, arrived, connect_timeout)
    elif workers > 1 and len(todo) > 1:
        with ProcessPoolExecutor(max_workers=min(workers, len(todo))) as pool:
            futures = {pool.submit(fn, jobs[i]): i for i in todo}
            try:
                for fut in as_completed(futures):
                    arrived(futures[fut], fut.result())
            finally:
                for fut in futures:
                    fut.cancel()
    else:
        for i in todo:
            arrived(i, fn(jobs[i]))
    return results


def connect(address: str, timeout: float = CONNECT_TIMEOUT_S):
    """A `distributed.Client` on the scheduler at `address`, or a GphtError naming it."""
    from distributed import Client
    from distributed.comm import resolve_address

    try:
        # A malformed or unknown address fails here, before a Client exists: a Client
        # that never connected still tries to close itself at exit, for 20 s.
        resolve_address(address)
        return Client(address, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise GphtError(f"--scheduler: cannot reach the Dask scheduler at {address} "
                        f"({reason})") from None


def _on_dask(fn, jobs, todo, keys, names, address, arrived,
             timeout: float = CONNECT_TIMEOUT_S) -> None:
    from distributed import as_completed as dask_completed
    from distributed.scheduler import KilledWorker

    client = connect(address, timeout)
    try:
        # A key per job's inputs: two sweeps asking for the same job share its result.
        futures = {client.submit(fn, jobs[i], key=f"gpht-{names[i]}-{keys[i][:16]}",
                                 pure=False): i for i in todo}
        for fut in dask_completed(list(futures), loop=client.loop):
            i = futures[fut]
            try:
                result = fut.result()
            except KilledWorker:
                raise GphtError(f"job {names[i]}: the workers running it died again and "
                                "again; the finished jobs are kept, run again to resume"
                                ) from None
            arrived(i, result)
            fut.release()
    finally:
        client.close()
