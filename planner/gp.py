r"""Exact Gaussian-process regression that grows one measurement at a time.

The kernel is the paper's squared exponential (eq. 2),

    k(x, x') = alpha^2 exp(-||x - x'||^2 / (2 beta^2)),

with fixed hyperparameters: alpha scales the output (its square is the prior variance),
beta is the length scale. With measurements (X, y) and noise variance sigma_n^2 the
posterior over the fixed test points X* is (eqs. 6, 7)

    M = K*^T (K + sigma_n^2 I)^-1 y,        S = K** - K*^T (K + sigma_n^2 I)^-1 K*,

where K = k(X, X) and K* = k(X, X*). We keep the Cholesky factor L of K + sigma_n^2 I,
V = L^-1 K* (n x n_test) and z = L^-1 y, so that M = V^T z and diag(S) = alpha^2 -
sum(V^2, axis=0). A new measurement appends one row to L, V and z by forward
substitution, so `add` costs O(n_test * n) rather than a refit's O(n^3 + n_test n^2).

An optional prior mean m(x) (`set_prior_mean`) turns this into a GP on the residual
y - m(X): M = m(X*) + V^T L^-1 (y - m(X)). The `average` sharing mode uses it to keep
a neighbour's estimate as prior knowledge. Changing the prior costs one O(n^2) solve
and one O(n n_test) product; the factor L and V are unchanged.

The noise term doubles as jitter: a duplicate point then adds a row with pivot
sigma_n^2 > 0. If round-off still drives a pivot below `min_pivot`, the pivot is clamped,
which is the same as giving that one measurement a little more noise.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.linalg import solve_triangular

MAX_FULL_COVARIANCE_POINTS = 4000  # 4000^2 doubles = 128 MB


def se_kernel(a: np.ndarray, b: np.ndarray, alpha: float, beta: float) -> np.ndarray:
    """Squared-exponential kernel matrix k(a_i, b_j) of eq. 2, shape (len(a), len(b))."""
    d2 = (
        np.sum(a * a, axis=1)[:, None] + np.sum(b * b, axis=1)[None, :] - 2.0 * a @ b.T
    )
    np.maximum(d2, 0.0, out=d2)
    return alpha**2 * np.exp(-d2 / (2.0 * beta**2))


class IncrementalGP:
    """Exact GP posterior on fixed test points, updated one measurement at a time.

    Parameters
    ----------
    test_points : (n_test, 2) array, the points X_test where `mean` and `var` live.
    alpha, beta : kernel hyperparameters of eq. 2 (output scale and length scale).
    noise : measurement noise variance sigma_n^2, also the jitter that keeps the
        factorisation positive definite for duplicate points.
    capacity : measurements to preallocate for; grows automatically.
    """

    def __init__(
        self,
        test_points: np.ndarray,
        alpha: float,
        beta: float,
        noise: float = 1e-6,
        capacity: int = 128,
    ) -> None:
        self.test_points = np.ascontiguousarray(test_points, dtype=float)
        self.alpha, self.beta, self.noise = float(alpha), float(beta), float(noise)
        self.min_pivot = max(self.noise, 1e-10 * self.alpha**2)
        n_test = len(self.test_points)
        self._X = np.empty((capacity, 2))
        self._y = np.empty(capacity)
        self._L = np.zeros((capacity, capacity))
        self._V = np.empty((capacity, n_test))
        self._z = np.empty(capacity)
        self._n = 0
        self._prior: Callable[[np.ndarray], np.ndarray] | None = None
        self._prior_test = np.zeros(n_test)
        self.mean = np.zeros(n_test)
        self.var = np.full(n_test, self.alpha**2)

    @property
    def n(self) -> int:
        """Number of measurements conditioned on so far."""
        return self._n

    @property
    def X(self) -> np.ndarray:
        return self._X[: self._n]

    @property
    def y(self) -> np.ndarray:
        return self._y[: self._n]

    def _grow(self) -> None:
        cap = 2 * len(self._X)
        n_test = len(self.test_points)
        X, y, L, V, z = (np.empty((cap, 2)), np.empty(cap), np.zeros((cap, cap)),
                         np.empty((cap, n_test)), np.empty(cap))
        n = self._n
        X[:n], y[:n], L[:n, :n], V[:n], z[:n] = (
            self._X[:n], self._y[:n], self._L[:n, :n], self._V[:n], self._z[:n])
        self._X, self._y, self._L, self._V, self._z = X, y, L, V, z

    def add(self, x: np.ndarray, y: float) -> None:
        """Condition on one measurement y at point x (shape (2,))."""
        x = np.asarray(x, dtype=float).reshape(1, 2)
        if self._n == len(self._X):
            self._grow()
        n = self._n
        k_new = se_kernel(self._X[:n], x, self.alpha, self.beta)[:, 0]
        l_row = solve_triangular(self._L[:n, :n], k_new, lower=True) if n else k_new
        pivot2 = self.alpha**2 + self.noise - float(l_row @ l_row)
        d = np.sqrt(max(pivot2, self.min_pivot))
        k_star = se_kernel(x, self.test_points, self.alpha, self.beta)[0]
        v_row = (k_star - l_row @ self._V[:n]) / d
        residual = float(y) - (float(self._prior(x)[0]) if self._prior else 0.0)
        z_new = (residual - float(l_row @ self._z[:n])) / d

        self._X[n], self._y[n] = x[0], y
        self._L[n, :n], self._L[n, n] = l_row, d
        self._V[n], self._z[n] = v_row, z_new
        self._n = n + 1
        self.mean += v_row * z_new
        self.var -= v_row * v_row
        np.maximum(self.var, 0.0, out=self.var)

    def add_many(self, X: np.ndarray, y: np.ndarray) -> None:
        for xi, yi in zip(np.asarray(X, dtype=float), np.asarray(y, dtype=float), strict=True):
            self.add(xi, yi)

    def set_prior_mean(self, prior: Callable[[np.ndarray], np.ndarray] | None) -> None:
        """Use `prior` (points (m, 2) -> values (m,)) as the GP's mean function m(x)."""
        self._prior = prior
        n = self._n
        self._prior_test = prior(self.test_points) if prior else np.zeros(len(self.test_points))
        resid = self._y[:n] - (prior(self._X[:n]) if prior else 0.0)
        if n:
            self._z[:n] = solve_triangular(self._L[:n, :n], resid, lower=True)
        self.mean = self._prior_test + self._V[:n].T @ self._z[:n]

    def predict(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean and variance at arbitrary points (not just X_test)."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        prior = self._prior(points) if self._prior else np.zeros(len(points))
        if self._n == 0:
            return prior, np.full(len(points), self.alpha**2)
        n = self._n
        W = solve_triangular(
            self._L[:n, :n], se_kernel(self._X[:n], points, self.alpha, self.beta), lower=True
        )
        var = self.alpha**2 - np.sum(W * W, axis=0)
        return prior + W.T @ self._z[:n], np.maximum(var, 0.0)

    def covariance(self) -> np.ndarray:
        """Eq. 7's full n_test x n_test posterior covariance; only for small grids."""
        n_test = len(self.test_points)
        if n_test > MAX_FULL_COVARIANCE_POINTS:
            raise ValueError(
                f"full covariance of {n_test} test points needs {n_test**2 * 8 / 1e9:.1f} GB; "
                f"refusing above {MAX_FULL_COVARIANCE_POINTS} points (use .var for the diagonal)"
            )
        V = self._V[: self._n]
        K = se_kernel(self.test_points, self.test_points, self.alpha, self.beta)
        return K - V.T @ V
