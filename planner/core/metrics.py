"""Metrics of a run, computed by whoever knows the truth (simulator, stub), never by a
planner: the error of an estimate against the true field on the test grid, and the
measurements an agent took inside the true high-intensity region."""

from __future__ import annotations

import numpy as np


def rmse(truth: np.ndarray, estimate: np.ndarray) -> float:
    """Root-mean-square error over the test grid."""
    return float(np.sqrt(np.mean((np.asarray(truth) - np.asarray(estimate)) ** 2)))


def l2_error(truth: np.ndarray, estimate: np.ndarray) -> float:
    """The paper's error ||g(X_test) - M||_2 (Algorithm 1, Fig. 5)."""
    return float(np.linalg.norm(np.asarray(truth) - np.asarray(estimate)))


def inside(values: np.ndarray, threshold: float) -> tuple[int, float]:
    """(count, intensity) of measurements whose true value exceeds the threshold:
    how many were taken inside the high-intensity region, and the sum of g over them."""
    v = np.asarray(values, dtype=float)
    hot = v > threshold
    return int(hot.sum()), float(v[hot].sum())
