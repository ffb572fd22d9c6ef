"""The algorithm's figures, each against its target and, where there is one, its baseline
measured in the same run: `detect_circles` against the implementation before issue 15
(bench/baseline_hotspots.py) on maps of fields no scenario ships; the GP update against
scikit-learn's refit and predict, with the share of this machine's flop and memory
limits it reaches; the paper experiment in a process and as a whole `gpht sim` command,
and its step cost with learned hyperparameters against fixed ones; the 500 x 500 and
1000 x 1000 grids; and a table of the step's cost against n and n_test. Memory is each
run's peak RSS, in a fresh child process so that one figure does not inherit another's."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np

from bench.report import line

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def _best_time(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def _unseen_maps() -> list[np.ndarray]:
    """High-intensity maps (100 x 100) that no shipped scenario makes: random point-source
    fields, thresholded as they are and as GP estimates after 15 to 120 readings."""
    from planner.core.gp import IncrementalGP
    from planner.core.hotspots import high_intensity_map
    from planner.scenario import grid_points
    from planner.scenario.fields import Sources

    rng = np.random.default_rng(20260415)
    T = grid_points((0, 1), (0, 1), 100)
    maps = []
    while len(maps) < 40:
        k = int(rng.integers(2, 7))
        f = Sources(rng.random((k, 2)), rng.uniform(1.3, 3.0, k), rng.uniform(0.04, 0.15, k))
        truth = f(T)
        maps.append(high_intensity_map(truth, (100, 100), 1.0))
        gp = IncrementalGP(T, 1.0, 0.1, 1e-6)
        X = rng.random((120, 2))
        y = f(X)
        for n in (15, 40, 120):
            gp.add_many(X[gp.n:n], y[gp.n:n])
            maps.append(high_intensity_map(gp.mean, (100, 100), 1.0))
    return [m for m in maps if m.any()]


def detect() -> None:
    from bench import baseline_hotspots as before
    from planner.core import hotspots

    extent = (0.0, 1.0, 0.0, 1.0)
    maps = _unseen_maps()
    new = [hotspots.detect_circles(B, extent, 0.05, 0.15) for B in maps]
    old = [before.detect_circles(B, extent, 0.05, 0.15) for B in maps]
    same = sum(np.array_equal(a, b) for a, b in zip(new, old, strict=True))
    # Each map timed by both in turn (best of 5), so that a change in the machine's load
    # falls on both alike.
    pairs = [(_best_time(lambda B=B: hotspots.detect_circles(B, extent, 0.05, 0.15), 5),
              _best_time(lambda B=B: before.detect_circles(B, extent, 0.05, 0.15), 5))
             for B in maps]
    t_new, t_old = np.mean(pairs, axis=0)
    cov = np.array([hotspots.coverage(c, B, extent) for c, B in zip(new, maps, strict=True)])
    cov_old = np.array([hotspots.coverage(c, B, extent)
                        for c, B in zip(old, maps, strict=True)])
    line("detect_circles, 100 x 100 map", f"{t_new * 1e3:.2f} ms",
         f"baseline {t_old * 1e3:.2f} ms ({t_old / t_new:.1f}x) on {len(maps)} unseen maps, "
         "target <= 1 ms", ok=t_new <= 1e-3)
    line("detect_circles coverage and spill vs baseline",
         f"{cov[:, 0].mean():.4f}/{cov[:, 1].mean():.4f}",
         f"baseline {cov_old[:, 0].mean():.4f}/{cov_old[:, 1].mean():.4f}; same circles on "
         f"{same}/{len(maps)} maps (target: unchanged or better)",
         ok=cov[:, 0].mean() >= cov_old[:, 0].mean() and cov[:, 1].mean() <= cov_old[:, 1].mean())


def _machine_limits() -> tuple[float, float]:
    """(flop/s of one core's DGEMM, bytes/s of a large copy), measured here and now."""
    a = np.random.default_rng(0).random((1500, 1500))
    t = _best_time(lambda: a @ a, 3)
    flops = 2 * 1500**3 / t
    src = np.ones(25_000_000)
    dst = np.empty_like(src)
    t = _best_time(lambda: np.copyto(dst, src), 3)
    return flops, 2 * src.nbytes / t


def gp_update() -> None:
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF
    from sklearn.gaussian_process.kernels import ConstantKernel as C

    from planner.core.gp import IncrementalGP
    from planner.scenario import grid_points

    T = grid_points((0, 1), (0, 1), 100)
    rng = np.random.default_rng(0)
    X = rng.random((160, 2))
    y = np.sin(2 * np.pi * X[:, 0]) + np.cos(4 * np.pi * X[:, 1])
    gp = IncrementalGP(T, 1.0, 0.1, 1e-6, capacity=256)
    gp.add_many(X[:99], y[:99])
    k = iter(range(99, 160))

    def one_add():  # the 100th, 101st, ... measurement: n ~ 100
        i = next(k)
        gp.add(X[i], y[i])

    t_inc = _median_time(one_add, 51)
    sk = GaussianProcessRegressor(C(1.0, "fixed") * RBF(0.1, "fixed"), alpha=1e-6,
                                  optimizer=None)
    t_sk = _median_time(lambda: sk.fit(X[:100], y[:100]).predict(T, return_std=True), 15)
    line("GP update, n=100, 10,000 test points", f"{t_inc * 1e3:.3f} ms",
         f"sklearn refit+predict {t_sk * 1e3:.1f} ms, ratio {t_sk / t_inc:.0f}x (target >= 150x)",
         ok=t_sk / t_inc >= 150)
    # One add: the product E_y^T diag(w) E_x of (100 x 101) by (101 x 100) factors, and
    # a few passes over the 10,000-point mean, variance and product.
    n, nx, ny = 100, 100, 100
    flop = 2 * ny * (n + 1) * nx + 8 * nx * ny + 2 * n * n
    moved = 8 * ((n + 1) * (nx + ny) + 7 * nx * ny)
    peak_flops, bandwidth = _machine_limits()
    print(f"       GP update: {flop / t_inc / 1e9:.1f} GFLOP/s = "
          f"{100 * flop / t_inc / peak_flops:.0f}% of one core's DGEMM "
          f"({peak_flops / 1e9:.1f} GFLOP/s here); {moved / t_inc / 1e9:.1f} GB/s = "
          f"{100 * moved / t_inc / bandwidth:.0f}% of copy bandwidth "
          f"({bandwidth / 1e9:.1f} GB/s here)", flush=True)


# Peak memory is VmHWM, the high-water mark of this process's own address space: unlike
# getrusage's ru_maxrss it does not inherit the parent's peak across fork and exec.
_CHILD = """
import json, sys, time
from planner.scenario import load, validate
from planner.flight.simulate import simulate
spec = json.loads(sys.argv[1])
s = load(spec["config"]) if "config" in spec else validate(spec["raw"])
s = s.with_overrides(**spec.get("overrides", {}))
# The modules a run loads on first use are start-up, as the rest of the imports are:
# timed apart, and counted in the whole command's figure.
t = time.perf_counter()
import cv2, numpy.random  # noqa: E401, F401
imports = time.perf_counter() - t
t = time.perf_counter()
rec = simulate(s, spec["method"])
dt = time.perf_counter() - t
again = None
if spec.get("again"):  # the same run in the same process: modules loaded, caches warm
    t = time.perf_counter()
    simulate(s, spec["method"])
    again = time.perf_counter() - t
hwm = next(l for l in open("/proc/self/status") if l.startswith("VmHWM:"))
print(json.dumps({"seconds": dt, "again": again, "imports": imports,
                  "peak_mb": int(hwm.split()[1]) / 1024,
                  "team": rec.team()}))
"""


def _child(spec: dict, timeout: float = 900) -> dict:
    out = subprocess.run([sys.executable, "-c", _CHILD, json.dumps(spec)], capture_output=True,
                         text=True, check=True, timeout=timeout, env=_single_threaded())
    return json.loads(out.stdout.strip().splitlines()[-1])


def _single_threaded() -> dict[str, str]:
    from planner.flight.processes import child_env

    return child_env()


def paper_experiment() -> None:
    # Best of 3 fresh processes, as for the whole command below: one run on this
    # machine has been seen anywhere from 0.7 to 1.2 s.
    runs = [_child({"config": "missions/paper.toml", "method": "gpht"}) for _ in range(3)]
    r = min(runs, key=lambda x: x["seconds"])
    line("paper experiment, 4 agents x 100 steps, GP-HT", f"{r['seconds']:.2f} s",
         "in process, metrics every step, best of 3 fresh processes (and "
         f"{r['imports'] * 1e3:.0f} ms importing cv2 and numpy.random before, counted in the "
         "whole command below); target <= 0.5 s", ok=r["seconds"] <= 0.5)
    line("paper experiment peak memory", f"{r['peak_mb']:.0f} MB", "target < 300 MB",
         ok=r["peak_mb"] < 300)
    from planner.flight.processes import SINGLE_THREADED

    gpht = [sys.executable, "-m", "planner.cli"]
    env = {k: v for k, v in os.environ.items() if k not in SINGLE_THREADED}  # as a user runs it

    def command(*argv: str) -> None:
        subprocess.run([*gpht, *argv], capture_output=True, check=True, cwd=REPO, env=env,
                       timeout=300)

    t_sim = _best_time(lambda: command("sim", "--config", "missions/paper.toml"), 3)
    t_help = _best_time(lambda: command("--help"), 3)
    line("gpht sim --config missions/paper.toml", f"{t_sim:.2f} s",
         f"whole command, start-up and table included (best of 3); gpht --help {t_help:.2f} s;"
         " target <= 1.0 s", ok=t_sim <= 1.0)


def learned_step_cost() -> None:
    """The paper experiment's step cost with learned hyperparameters (`[gp] learn =
    "ml2"`, its default refit_every and restarts) against fixed ones, each the best of
    3 fresh processes, run in turn so that a change in load falls on both."""
    steps = 4 * 100
    first: dict[str, list[float]] = {"none": [], "ml2": []}
    again: dict[str, list[float]] = {"none": [], "ml2": []}
    teams = {}
    for _ in range(3):
        for learn in first:
            r = _child({"config": "missions/paper.toml", "method": "gpht", "again": True,
                        "overrides": {"gp": {"learn": learn}}})
            first[learn].append(r["seconds"])
            again[learn].append(r["again"])
            teams[learn] = r["team"]
    fixed, learned = min(again["none"]), min(again["ml2"])
    cold = min(first["ml2"]) / min(first["none"])
    # The target is on the step cost; a fresh process also loads scipy.optimize once
    # (about 0.2 s here), which the first-run ratio includes.
    line("paper experiment step cost, learn = ml2", f"{learned / steps * 1e3:.2f} ms",
         f"fixed {fixed / steps * 1e3:.2f} ms, ratio {learned / fixed:.2f}x (target <= 2x); "
         f"first run of a process {cold:.2f}x; {teams['ml2'].get('refits', 0):.0f} refits "
         f"per agent; rmse {teams['ml2']['rmse']:.4f} against {teams['none']['rmse']:.4f}",
         ok=learned / fixed <= 2.0)


def scale() -> None:
    def raw(grid: int, n: int) -> dict:
        return {"scenario": {"agents": 1, "n_trn": n, "method": "gpht"},
                "domain": {"grid": grid}, "sharing": {"mode": "none"}}

    r = _child({"raw": raw(500, 500), "method": "gpht"})
    line("scale: 500 x 500 grid, 500 measurements, GP-HT", f"{r['seconds']:.1f} s",
         f"peak {r['peak_mb']:.0f} MB (targets <= 8 s, <= 400 MB)",
         ok=r["seconds"] <= 8 and r["peak_mb"] <= 400)
    r = _child({"raw": raw(1000, 1000), "method": "gpht"}, timeout=1800)
    line("scale: 1000 x 1000 grid, 1000 measurements", f"{r['seconds']:.1f} s",
         f"peak {r['peak_mb']:.0f} MB (no target; it runs)", ok=True)


def step_table() -> None:
    """What one agent step costs with n measurements already taken, for a few grid sizes,
    to size a mission: the GP update alone, and the whole step (update, map, circles,
    relocation) with the circles recomputed (a step whose map did not change skips them).
    One GP per grid, grown through the checkpoints; medians of 3."""
    from planner.core.agent import AgentConfig, condition, new_agent, step
    from planner.core.sharing import Measurement
    from planner.scenario import validate

    ns = (10, 30, 100, 300, 1000)
    grids = (50, 100, 200, 500)
    rng = np.random.default_rng(5)
    field = lambda p: np.sin(2 * np.pi * p[..., 0]) + np.cos(4 * np.pi * p[..., 1])  # noqa: E731
    update, whole = {}, {}
    for grid in grids:
        s = validate({"scenario": {"agents": 1, "n_trn": 2000}, "domain": {"grid": grid},
                      "sharing": {"mode": "none"}})
        cfg = AgentConfig.from_scenario(s, 1, "gpht")
        pts = rng.random((max(ns) + 50, 2))
        state = new_agent(cfg, pts[max(ns):], np.array([0.5, 0.5]))
        step(state, state.plan[0], float(field(state.plan[0])))  # warm-up, not timed
        seq = 0
        for n in ns:
            while state.gp.n < n:
                condition(state, Measurement(99, seq, *pts[seq], float(field(pts[seq]))))
                seq += 1
            adds, steps = [], []
            for _ in range(3):
                x = rng.random(2)
                t = time.perf_counter()
                state.gp.add(x, float(field(x)))
                adds.append(time.perf_counter() - t)
                state.binary_map = None  # force the circles
                p = state.plan[0]
                t = time.perf_counter()
                step(state, p, float(field(p)))
                steps.append(time.perf_counter() - t)
            update[grid, n], whole[grid, n] = float(np.median(adds)), float(np.median(steps))
    for title, table in (("GP update", update), ("whole step, circles recomputed", whole)):
        print(f"       {title} (ms), by measurements n (rows) and grid (n_test = side^2):")
        print("       " + f"{'n':>6}" + "".join(f"{f'{g}x{g}':>10}" for g in grids))
        for n in ns:
            print("       " + f"{n:>6}" + "".join(f"{table[g, n] * 1e3:>10.2f}" for g in grids))
    sys.stdout.flush()


def run() -> None:
    print(f"       load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs at the start",
          flush=True)
    detect()
    gp_update()
    paper_experiment()
    learned_step_cost()
    scale()
    step_table()
