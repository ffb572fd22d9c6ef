"""The algorithm's figures: GP update against scikit-learn, the whole paper experiment,
and a 500 x 500 grid with 500 measurements. Memory is each run's peak RSS, measured in
a fresh child process so that one figure does not inherit another's."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np

from bench.report import line


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def gp_update() -> None:
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF
    from sklearn.gaussian_process.kernels import ConstantKernel as C

    from planner.gp import IncrementalGP
    from planner.scenario import grid_points

    T = grid_points((0, 1), (0, 1), 100)
    rng = np.random.default_rng(0)
    X = rng.random((130, 2))
    y = np.sin(2 * np.pi * X[:, 0]) + np.cos(4 * np.pi * X[:, 1])
    gp = IncrementalGP(T, 1.0, 0.1, 1e-6, capacity=256)
    gp.add_many(X[:99], y[:99])
    k = iter(range(99, 130))

    def one_add():  # the 100th, 101st, ... measurement: n ~ 100
        i = next(k)
        gp.add(X[i], y[i])

    t_inc = _median_time(one_add, 25)
    sk = GaussianProcessRegressor(C(1.0, "fixed") * RBF(0.1, "fixed"), alpha=1e-6,
                                  optimizer=None)
    t_sk = _median_time(lambda: sk.fit(X[:100], y[:100]).predict(T, return_std=True), 15)
    line("GP update, n=100, 10,000 test points", f"{t_inc * 1e3:.2f} ms",
         f"sklearn refit+predict {t_sk * 1e3:.1f} ms, ratio {t_sk / t_inc:.0f}x (target >= 50x)",
         ok=t_sk / t_inc >= 50)


_CHILD = """
import json, resource, sys, time
from planner.scenario import load, validate
from planner.simulate import simulate
spec = json.loads(sys.argv[1])
s = load(spec["config"]) if "config" in spec else validate(spec["raw"])
t = time.perf_counter()
rec = simulate(s, spec["method"])
dt = time.perf_counter() - t
print(json.dumps({"seconds": dt, "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
                  / 1024, "team": rec.team()}))
"""


def _child(spec: dict) -> dict:
    out = subprocess.run([sys.executable, "-c", _CHILD, json.dumps(spec)], capture_output=True,
                         text=True, check=True, timeout=900)
    return json.loads(out.stdout.strip().splitlines()[-1])


def paper_experiment() -> None:
    r = _child({"config": "missions/paper.toml", "method": "gpht"})
    line("paper experiment, 4 agents x 100 steps, GP-HT", f"{r['seconds']:.2f} s",
         "target < 3 s", ok=r["seconds"] < 3)
    line("paper experiment peak memory", f"{r['peak_mb']:.0f} MB", "target < 300 MB",
         ok=r["peak_mb"] < 300)


def scale() -> None:
    raw = {"scenario": {"agents": 1, "n_trn": 500, "method": "gpht"},
           "domain": {"grid": 500}, "sharing": {"mode": "none"}}
    r = _child({"raw": raw, "method": "gpht"})
    line("scale: 500 x 500 grid, 500 measurements, GP-HT", f"{r['seconds']:.1f} s",
         f"peak {r['peak_mb']:.0f} MB (no target; it runs)", ok=True)


def run() -> None:
    gp_update()
    paper_experiment()
    scale()
