"""The paper's figures (Figs. 1-8) as PNG files, drawn from RunRecords with matplotlib.

`paper_figures(records_by_method, out_dir)` takes, per method, the records of one or
more seeds; single-run figures use the first seed of the `gpht` method (else the first
method), comparison figures average over seeds.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from planner.core.record import RunRecord  # noqa: E402


def _shaped(values, rec: RunRecord) -> np.ndarray:
    """Values on the test grid as an image; a survey area's nodes outside it (or in a
    no-fly zone) are NaN, so every map is drawn on the area's shape."""
    v = np.asarray(values, dtype=float).ravel().copy()
    if rec.scored is not None:
        v[~np.asarray(rec.scored, dtype=bool).ravel()] = np.nan
    return v.reshape(rec.grid_shape)


def _labels(ax, rec: RunRecord) -> None:
    """Axes in metres (east, north) for a survey area, else in domain units."""
    if rec.scored is not None:
        ax.set_xlabel("east (m)")
        ax.set_ylabel("north (m)")
    else:
        ax.set_xlabel("x")
        ax.set_ylabel("y")


def _image(ax, values, rec: RunRecord, cmap="viridis", **kw):
    x0, x1, y0, y1 = rec.extent
    return ax.imshow(_shaped(values, rec), origin="lower", extent=(x0, x1, y0, y1),
                     cmap=cmap, **kw)


def _surface(fig, pos, values, rec: RunRecord, title: str) -> None:
    ax = fig.add_subplot(pos, projection="3d")
    x0, x1, y0, y1 = rec.extent
    ny, nx = rec.grid_shape
    gx, gy = np.meshgrid(np.linspace(x0, x1, nx), np.linspace(y0, y1, ny))
    ax.plot_surface(gx, gy, _shaped(values, rec), cmap="viridis", linewidth=0,
                    antialiased=False)
    ax.set_title(title)
    _labels(ax, rec)


def _map(ax, values, rec: RunRecord, title: str) -> None:
    _image(ax, np.asarray(values) > rec.threshold, rec, cmap="gray_r", vmin=0, vmax=1)
    ax.set_title(title)
    _labels(ax, rec)


# Fixed margins (figure fractions) that fit every figure's titles, tick labels and axis
# labels, in domain units and in metres: `tight_layout` found about the same ones, and
# measuring every text to do so took a third of the figures' time.
MARGINS = {"left": 0.12, "right": 0.97, "bottom": 0.11, "top": 0.9, "wspace": 0.28}


def _save(fig, path: Path) -> Path:
    fig.subplots_adjust(**MARGINS)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def run_figures(rec: RunRecord, out: Path, agent: int = 0) -> list[Path]:
    """Figs. 1-5 for one run."""
    out.mkdir(parents=True, exist_ok=True)
    a = rec.agents[agent]
    paths = []

    fig = plt.figure(figsize=(10, 4.5))
    _surface(fig, 121, rec.truth, rec, "Fig. 1a: true field g")
    _map(fig.add_subplot(122), rec.truth, rec, f"Fig. 1b: g > {rec.threshold:g}")
    paths.append(_save(fig, out / "fig1_true_field.png"))

    fig = plt.figure(figsize=(10, 4.5))
    _surface(fig, 121, a.mean, rec, f"Fig. 2a: agent {a.agent}'s estimate")
    _map(fig.add_subplot(122), a.mean, rec, f"Fig. 2b: agent {a.agent}'s map")
    paths.append(_save(fig, out / "fig2_learned_field.png"))

    fig, ax = plt.subplots(figsize=(5.5, 5))
    _map(ax, a.mean, rec, f"Fig. 3: circles of agent {a.agent} ({len(a.circles)})")
    for x, y, r in a.circles:
        ax.add_patch(Circle((x, y), r, fill=False, color="tab:red", lw=1.2))
    ax.set_xlim(rec.extent[0], rec.extent[1])
    ax.set_ylim(rec.extent[2], rec.extent[3])
    paths.append(_save(fig, out / "fig3_circles.png"))

    fig, axes = plt.subplots(1, 2, figsize=(10, 5))
    for ax, pts, title in ((axes[0], a.initial_plan, "Fig. 4a: planned"),
                           (axes[1], a.executed, "Fig. 4b: executed")):
        _map(ax, rec.truth, rec, f"{title} (agent {a.agent})")
        ax.scatter(pts[:, 0], pts[:, 1], s=9, c="tab:orange", edgecolors="k", linewidths=0.3)
    paths.append(_save(fig, out / "fig4_planned_vs_executed.png"))

    fig, ax = plt.subplots(figsize=(6.5, 4))
    for r in rec.agents:
        ax.plot(np.arange(1, len(r.l2) + 1), r.l2, label=f"agent {r.agent}")
    ax.set_xlabel("measurement")
    ax.set_ylabel(r"$\|g(X_{test}) - M\|_2$")
    ax.set_title(f"Fig. 5: error per step ({rec.method})")
    ax.legend()
    paths.append(_save(fig, out / "fig5_error_per_step.png"))
    return paths


def comparison_figures(by_method: dict[str, list[RunRecord]], out: Path) -> list[Path]:
    """Figs. 6-8: the methods against each other, averaged over seeds."""
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for method, recs in by_method.items():
        err = np.mean([[np.mean([a.l2[t] for a in r.agents]) for t in range(len(r.agents[0].l2))]
                       for r in recs], axis=0)
        ax.plot(np.arange(1, len(err) + 1), err, label=method)
    ax.set_xlabel("measurement")
    ax.set_ylabel("team mean error")
    ax.set_title(f"Fig. 6: error, mean over {len(next(iter(by_method.values())))} seeds")
    ax.legend()
    paths.append(_save(fig, out / "fig6_error_comparison.png"))

    fig, ax = plt.subplots(figsize=(6.5, 4))
    for method, recs in by_method.items():
        cum = np.mean([np.cumsum(np.where(r.agents[0].values > r.threshold,
                                          r.agents[0].values, 0.0)) for r in recs], axis=0)
        ax.plot(np.arange(1, len(cum) + 1), cum, label=method)
    ax.set_xlabel("measurement")
    ax.set_ylabel("intensity collected inside")
    ax.set_title("Fig. 7: intensity collected by agent 1")
    ax.legend()
    paths.append(_save(fig, out / "fig7_intensity.png"))

    fig, ax = plt.subplots(figsize=(6.5, 4))
    first = next(iter(by_method.values()))
    planned = np.mean([sum(int(np.sum(_truth_at(r, a.initial_plan) > r.threshold))
                           for a in r.agents) for r in first])
    labels, heights = ["initial plan"], [planned]
    for method, recs in by_method.items():
        labels.append(method)
        heights.append(np.mean([sum(int(np.sum(a.values > r.threshold)) for a in r.agents)
                                for r in recs]))
    ax.bar(labels, heights, color=["0.6"] + ["tab:blue", "tab:orange", "tab:green"][
        : len(labels) - 1])
    ax.set_ylabel("measurements inside (team)")
    ax.set_title("Fig. 8: measurements inside high-intensity regions")
    paths.append(_save(fig, out / "fig8_inside_counts.png"))
    return paths


def _truth_at(rec: RunRecord, points: np.ndarray) -> np.ndarray:
    """Nearest-grid-cell truth at points (for counting planned points inside)."""
    x0, x1, y0, y1 = rec.extent
    ny, nx = rec.grid_shape
    j = np.clip(np.rint((points[:, 0] - x0) / (x1 - x0) * (nx - 1)).astype(int), 0, nx - 1)
    i = np.clip(np.rint((points[:, 1] - y0) / (y1 - y0) * (ny - 1)).astype(int), 0, ny - 1)
    return rec.truth.reshape(rec.grid_shape)[i, j]


def paths_figure(by_method: dict[str, list[RunRecord]], out: Path, seed_index: int = 0
                 ) -> list[Path]:
    """The flown paths of every agent, one panel per method, over the true hot regions
    (g > threshold), for one seed; measurement points as dots. Needs `AgentRecord.path`."""
    runs = {m: recs[seed_index] for m, recs in by_method.items()
            if len(recs) > seed_index and all(a.path is not None for a in recs[seed_index].agents)}
    if not runs:
        return []
    out.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, len(runs), figsize=(4.6 * len(runs), 4.8), squeeze=False)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, (method, rec) in zip(axes[0], runs.items(), strict=True):
        _image(ax, np.asarray(rec.truth) > rec.threshold, rec, cmap="Reds", vmin=0, vmax=2.5)
        for k, a in enumerate(rec.agents):
            c = colours[k % len(colours)]
            ax.plot(a.path[:, 0], a.path[:, 1], "-", color=c, lw=0.7, alpha=0.85)
            ax.scatter(a.executed[:, 0], a.executed[:, 1], s=5, color=c, zorder=3)
            ax.scatter(*a.path[0], marker="^", s=40, color=c, edgecolors="k", zorder=4)
        team = rec.team()
        ax.set_title(f"{method}: exposure {team.get('path_exposure', float('nan')):.0f}, "
                     f"inside {team['inside_count']:.0f}", fontsize=10)
        ax.set_xlim(rec.extent[0], rec.extent[1])
        ax.set_ylim(rec.extent[2], rec.extent[3])
        _labels(ax, rec)
    fig.suptitle(f"Flown paths over the true regions g > {rec.threshold:g} (seed {rec.seed})")
    return [_save(fig, out / "fig9_paths.png")]
