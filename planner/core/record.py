"""What a finished run leaves behind, in one shape for every driver.

`gpht sim`, `gpht run` and `gpht replay` all reduce their run to a `RunRecord`, so the
summary table, `summary.json` and the figures are made by one piece of code.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from planner.core import metrics


@dataclass
class AgentRecord:
    """One agent's history: executed points, true values there, error per step."""

    agent: int
    initial_plan: np.ndarray  # (n_trn, 2), before any relocation
    executed: np.ndarray  # (steps, 2), where measurements were taken
    values: np.ndarray  # (steps,), the true field at those points
    rmse: np.ndarray  # (steps,), after each step
    l2: np.ndarray  # (steps,)
    mean: np.ndarray  # final estimate on the test grid
    var: np.ndarray  # final variance on the test grid
    circles: np.ndarray  # final circles (k, 3)
    relocations: int = 0
    extra: dict[str, float] = field(default_factory=dict)  # driver-specific figures
    path: np.ndarray | None = None  # (k, 2) the flown trajectory from home, if known

    def figures(self, threshold: float) -> dict[str, float]:
        count, intensity = metrics.inside(self.values, threshold)
        return {
            "rmse": float(self.rmse[-1]) if len(self.rmse) else float("nan"),
            "l2_error": float(self.l2[-1]) if len(self.l2) else float("nan"),
            "inside_count": count,
            "inside_intensity": intensity,
            "measurements": int(len(self.values)),
            "relocations": int(self.relocations),
            **self.extra,
        }


SUMMED = metrics.SUMMED  # team totals; every other figure is averaged over the agents


def team_figures(per_agent: list[dict[str, float]]) -> dict[str, float]:
    """Team figures from per-agent ones: counts, intensities and totals summed (SUMMED),
    errors and rates averaged. The `agent` number itself is not a figure."""
    keys = [k for k in per_agent[0] if k != "agent"]
    return {k: float(np.sum([p[k] for p in per_agent]) if k in SUMMED
                     else np.mean([p[k] for p in per_agent])) for k in keys}


@dataclass
class RunRecord:
    """A whole run: the truth on the test grid and every agent's record."""

    method: str
    seed: int
    threshold: float
    extent: tuple[float, float, float, float]
    grid_shape: tuple[int, int]
    truth: np.ndarray
    agents: list[AgentRecord]
    states: list | None = None  # the live AgentStates, when a driver keeps them
    # A survey area (`AgentConfig.scored`): the test-grid nodes inside it, off its no-fly
    # zones; its domain is in metres. None: the whole domain, in domain units.
    scored: np.ndarray | None = None

    def team(self) -> dict[str, float]:
        """Team figures: see `team_figures`."""
        return team_figures([a.figures(self.threshold) for a in self.agents])

    def without_states(self) -> RunRecord:
        return RunRecord(self.method, self.seed, self.threshold, self.extent, self.grid_shape,
                         self.truth, self.agents, None, self.scored)
