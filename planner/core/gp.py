r"""Exact Gaussian-process regression that grows one measurement at a time.

The kernel is the paper's squared exponential (eq. 2),

    k(x, x') = alpha^2 exp(-||x - x'||^2 / (2 beta^2)),

with hyperparameters fixed between refits (`refit`, for learned values;
`planner.core.learn`): alpha scales the output (its square is the prior variance),
beta is the length scale. With measurements (X, y) and noise variance sigma_n^2 the
posterior over the fixed test points X* is (eqs. 6, 7)

    M = K*^T (K + sigma_n^2 I)^-1 y,        S = K** - K*^T (K + sigma_n^2 I)^-1 K*,

where K = k(X, X) and K* = k(X, X*). With L the Cholesky factor of K + sigma_n^2 I,
z = L^-1 y and V = L^-1 K*, M = V^T z and diag(S) = alpha^2 - sum(V^2, axis=0), so a
new measurement adds one row v of V to both sums: `add` updates M and diag(S) in place,
in O(n^2 + n n_test), instead of a refit's O(n^3 + n_test n^2).

We keep the inverse factor L^-1 rather than L: a new measurement appends the row
(-w^T / d, 1 / d) to it (w and d below), so every solve with L is a product, and the
module needs numpy alone (scipy.linalg's import costs a tenth of a second of every
`gpht` start-up). Products with L^-1 lose a little accuracy against substitution with L
when L is ill-conditioned; at the noise floor sigma_n^2 = 1e-6 they agree with
scikit-learn's refit to 1e-8 (tests/test_gp.py).

V itself (n x n_test, 1 GB at n = 500 on a 500 x 500 grid) is never stored: its new row
is recomputed from the kernel. With l = L^-1 k(X, x) and pivot d,

    v = (k(x, X*) - l^T V) / d = (k(x, X*) - K*^T w) / d,     w = L^-T l = (L^-1)^T l,

and K*^T w is one product with the kernel rows K*. On a regular test grid (the
planner's, `planner.scenario.grid_points`) the kernel is separable,
k(x, (a, b)) = alpha^2 e_x(a) e_y(b), so K*^T w is the matrix product
E_y^T diag(w) E_x of two n x side factors: memory O(n (nx + ny)) and a
compute-bound product in place of a memory-bound pass over n x n_test numbers. Other
test points keep the kernel rows K* themselves (`_DenseRows`).

An optional prior mean m(x) (`set_prior_mean`) turns this into a GP on the residual
y - m(X): M = m(X*) + K*^T L^-T L^-1 (y - m(X)). The `average` sharing mode uses it to
keep a neighbour's estimate as prior knowledge. Changing the prior costs one O(n^2)
solve and one product with K*; the factor L is unchanged.

A measurement may carry noise of its own on top of sigma_n^2 (`add(..., extra_noise=v)`:
its diagonal entry of K + sigma_n^2 I becomes k(x, x) + sigma_n^2 + v), as the readings a
sensor streams on the move do for method `safe-probe`; a refit keeps it.

The noise term doubles as jitter: a duplicate point then adds a row with pivot
sigma_n^2 > 0. If round-off still drives a pivot below `min_pivot`, the pivot is clamped,
which is the same as giving that one measurement a little more noise.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

MAX_FULL_COVARIANCE_POINTS = 4000  # 4000^2 doubles = 128 MB
CHUNK_VALUES = 1 << 21  # a refit forms the kernel rows K* 16 MB at a time


def se_kernel(a: np.ndarray, b: np.ndarray, alpha: float, beta: float) -> np.ndarray:
    """Squared-exponential kernel matrix k(a_i, b_j) of eq. 2, shape (len(a), len(b))."""
    d2 = (
        np.sum(a * a, axis=1)[:, None] + np.sum(b * b, axis=1)[None, :] - 2.0 * a @ b.T
    )
    np.maximum(d2, 0.0, out=d2)
    return alpha**2 * np.exp(-d2 / (2.0 * beta**2))


def grid_axes(points: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(xs, ys) if `points` is the row-major grid of `grid_points` (x fastest), else None."""
    if points.ndim != 2 or points.shape[1] != 2 or len(points) < 2:
        return None
    ys0 = points[:, 1]
    nx = int(np.argmax(ys0 != ys0[0])) or len(points)
    if len(points) % nx:
        return None
    xs, ys = points[:nx, 0], points[::nx, 1]
    if not (np.array_equal(points[:, 0], np.tile(xs, len(ys)))
            and np.array_equal(ys0, np.repeat(ys, nx))):
        return None
    return xs.copy(), ys.copy()


# Row blocks of a lower-triangular product: 4 skip 3/8 of its multiplications.
_BLOCKS = 4


def _lower_sum_sq(M: np.ndarray, K: np.ndarray) -> np.ndarray:
    """sum_j ((M K)_j)^2, the column sums of squares of M K, for M lower triangular
    (L^-1): each block of M's rows multiplies only the rows of K its non-zeros meet."""
    n = M.shape[0]
    out = np.zeros(K.shape[1])
    step = -(-n // _BLOCKS)
    for r0 in range(0, n, step):
        r1 = min(n, r0 + step)
        V = M[r0:r1, :r1] @ K[:r1]
        out += np.einsum("ij,ij->j", V, V)
    return out


class _GridRows:
    """The kernel rows k(x_i, X*) on a regular grid, kept as their separable factors."""

    def __init__(self, xs: np.ndarray, ys: np.ndarray, alpha: float, beta: float,
                 capacity: int) -> None:
        self.xs, self.ys = xs, ys
        self.scale, self.c = alpha**2, -0.5 / beta**2
        self.ex = np.empty((capacity, len(xs)))
        self.ey = np.empty((capacity, len(ys)))

    def set(self, i: int, x: np.ndarray) -> None:
        np.exp(self.c * (self.xs - x[0]) ** 2, out=self.ex[i])
        np.exp(self.c * (self.ys - x[1]) ** 2, out=self.ey[i])

    def combine(self, w: np.ndarray) -> np.ndarray:
        """sum_i w_i k(x_i, X*) over the first len(w) rows, as a flat n_test vector."""
        m = len(w)
        # (ny x m) @ (m x nx): one BLAS product; the scale is folded into the weights.
        return ((self.ey[:m].T * (self.scale * w)) @ self.ex[:m]).ravel()

    def sum_sq(self, M: np.ndarray) -> np.ndarray:
        """sum_j ((M K*)_j)^2 over the rows of M (n x n, lower triangular; K* the first n
        kernel rows), as a flat n_test vector; K* is formed a band of grid rows at a
        time."""
        n, nx, ny = M.shape[1], len(self.xs), len(self.ys)
        out = np.empty(nx * ny)
        band = max(1, CHUNK_VALUES // max(1, n * nx))
        for b0 in range(0, ny, band):
            b1 = min(ny, b0 + band)
            K = (self.ey[:n, b0:b1, None] * self.ex[:n, None, :]).reshape(n, -1)
            out[b0 * nx:b1 * nx] = _lower_sum_sq(M, K) * self.scale**2
        return out

    def grown(self, capacity: int, n: int) -> _GridRows:
        g = _GridRows.__new__(_GridRows)
        g.xs, g.ys, g.scale, g.c = self.xs, self.ys, self.scale, self.c
        g.ex, g.ey = np.empty((capacity, len(self.xs))), np.empty((capacity, len(self.ys)))
        g.ex[:n], g.ey[:n] = self.ex[:n], self.ey[:n]
        return g


class _DenseRows:
    """The kernel rows k(x_i, X*) for arbitrary test points, stored whole."""

    def __init__(self, test_points: np.ndarray, alpha: float, beta: float,
                 capacity: int) -> None:
        self.test_points, self.alpha, self.beta = test_points, alpha, beta
        self.rows = np.empty((capacity, len(test_points)))

    def set(self, i: int, x: np.ndarray) -> None:
        self.rows[i] = se_kernel(x.reshape(1, 2), self.test_points, self.alpha, self.beta)[0]

    def combine(self, w: np.ndarray) -> np.ndarray:
        return w @ self.rows[: len(w)]

    def sum_sq(self, M: np.ndarray) -> np.ndarray:
        return _lower_sum_sq(M, self.rows[: M.shape[1]])

    def grown(self, capacity: int, n: int) -> _DenseRows:
        d = _DenseRows(self.test_points, self.alpha, self.beta, capacity)
        d.rows[:n] = self.rows[:n]
        return d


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
        self._axes = grid_axes(self.test_points)
        self._prior: Callable[[np.ndarray], np.ndarray] | None = None
        self._prior_test = np.zeros(len(self.test_points))
        self._reset(alpha, beta, noise, capacity)

    def _reset(self, alpha: float, beta: float, noise: float, capacity: int) -> None:
        """No measurements, these hyperparameters; the prior mean is kept."""
        self.alpha, self.beta, self.noise = float(alpha), float(beta), float(noise)
        self.min_pivot = max(self.noise, 1e-10 * self.alpha**2)
        self._X = np.empty((capacity, 2))
        self._y = np.empty(capacity)
        self._extra = np.zeros(capacity)  # each measurement's noise beyond sigma_n^2
        self._Li = np.zeros((capacity, capacity))  # L^-1, lower triangular
        self._z = np.empty(capacity)
        self._rows: _GridRows | _DenseRows = (
            _GridRows(*self._axes, self.alpha, self.beta, capacity) if self._axes is not None
            else _DenseRows(self.test_points, self.alpha, self.beta, capacity))
        self._n = 0
        self.mean = self._prior_test.copy()
        self.var = np.full(len(self.test_points), self.alpha**2)

    def refit(self, alpha: float, beta: float, noise: float) -> None:
        """New hyperparameters (a learned fit): the factor is rebuilt once from every
        measurement, by a Cholesky factorisation and one product V = L^-1 K* (in bands
        of the grid), in O(n^3 + n^2 n_test); later `add`s are incremental again. A
        replay or restore that refits at the same point gets the same bits."""
        X, y, extra = self.X.copy(), self.y.copy(), self._extra[: self._n].copy()
        n = len(X)
        self._reset(alpha, beta, noise, len(self._X))
        if not n:
            return
        K = se_kernel(X, X, self.alpha, self.beta)
        K.flat[:: n + 1] += self.noise + extra
        try:
            L = np.linalg.cholesky(K)
        except np.linalg.LinAlgError:  # round-off: the adds clamp their pivots instead
            self.add_many(X, y, extra)
            return
        Li = np.tril(np.linalg.inv(L))
        self._X[:n], self._y[:n], self._Li[:n, :n] = X, y, Li
        self._extra[:n] = extra
        for i in range(n):
            self._rows.set(i, X[i])
        self._n = n
        self._z[:n] = Li @ self.residuals()
        self.mean = self._prior_test + self._rows.combine(Li.T @ self._z[:n])
        self.var = np.maximum(self.alpha**2 - self._rows.sum_sq(Li), 0.0)

    def residuals(self) -> np.ndarray:
        """y - m(X): the measurements less the prior mean at them (what the kernel models)."""
        return self.y - (self._prior(self.X) if self._prior and self._n else 0.0)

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
        cap, n = 2 * len(self._X), self._n
        X, y, Li, z = np.empty((cap, 2)), np.empty(cap), np.zeros((cap, cap)), np.empty(cap)
        X[:n], y[:n], Li[:n, :n], z[:n] = self._X[:n], self._y[:n], self._Li[:n, :n], self._z[:n]
        self._X, self._y, self._Li, self._z = X, y, Li, z
        self._extra = np.concatenate([self._extra[:n], np.zeros(cap - n)])
        self._rows = self._rows.grown(cap, n)

    def _solve(self, b: np.ndarray, trans: int = 0) -> np.ndarray:
        """L^-1 b (trans 0) or L^-T b (trans 1), b a vector or a matrix of columns."""
        Li = self._Li[: self._n, : self._n]
        return (Li.T if trans else Li) @ b

    def add(self, x: np.ndarray, y: float, extra_noise: float = 0.0) -> None:
        """Condition on one measurement y at point x (shape (2,)), whose noise variance is
        sigma_n^2 + `extra_noise`."""
        x = np.asarray(x, dtype=float).reshape(2)
        if self._n == len(self._X):
            self._grow()
        n = self._n
        d2 = np.sum((self._X[:n] - x) ** 2, axis=1)
        k_new = self.alpha**2 * np.exp(d2 * (-0.5 / self.beta**2))
        l_row = self._solve(k_new) if n else k_new
        pivot2 = self.alpha**2 + self.noise + extra_noise - float(l_row @ l_row)
        d = np.sqrt(max(pivot2, self.min_pivot))
        # v = (k(x, X*) - K*^T w) / d with w = L^-T l; the new kernel row joins the
        # product with weight -1, so one combine gives -d v.
        self._rows.set(n, x)
        u = np.empty(n + 1)
        u[:n] = self._solve(l_row, trans=1) if n else l_row
        u[n] = -1.0
        g = self._rows.combine(u)
        residual = float(y) - (float(self._prior(x.reshape(1, 2))[0]) if self._prior else 0.0)
        z_new = (residual - float(l_row @ self._z[:n])) / d

        self._X[n], self._y[n], self._extra[n] = x, y, extra_noise
        self._Li[n, :n], self._Li[n, n] = u[:n] * (-1.0 / d), 1.0 / d
        self._z[n] = z_new
        self._n = n + 1
        self.mean -= g * (z_new / d)
        g *= g
        g *= 1.0 / (d * d)
        self.var -= g
        np.maximum(self.var, 0.0, out=self.var)

    def add_many(self, X: np.ndarray, y: np.ndarray,
                 extra_noise: np.ndarray | None = None) -> None:
        extra = np.zeros(len(y)) if extra_noise is None else np.asarray(extra_noise, float)
        for xi, yi, vi in zip(np.asarray(X, dtype=float), np.asarray(y, dtype=float), extra,
                              strict=True):
            self.add(xi, yi, float(vi))

    def set_prior_mean(self, prior: Callable[[np.ndarray], np.ndarray] | None) -> None:
        """Use `prior` (points (m, 2) -> values (m,)) as the GP's mean function m(x)."""
        self._prior = prior
        n = self._n
        self._prior_test = prior(self.test_points) if prior else np.zeros(len(self.test_points))
        resid = self._y[:n] - (prior(self._X[:n]) if prior else 0.0)
        if n:
            self._z[:n] = self._solve(resid)
        self.mean = self._prior_test + (self._rows.combine(self._solve(self._z[:n], trans=1))
                                        if n else 0.0)

    def predict(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean and variance at arbitrary points (not just X_test)."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        prior = self._prior(points) if self._prior else np.zeros(len(points))
        if self._n == 0:
            return prior, np.full(len(points), self.alpha**2)
        n = self._n
        W = self._solve(se_kernel(self._X[:n], points, self.alpha, self.beta))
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
        n = self._n
        K = se_kernel(self.test_points, self.test_points, self.alpha, self.beta)
        if n == 0:
            return K
        V = self._solve(se_kernel(self._X[:n], self.test_points, self.alpha, self.beta))
        return K - V.T @ V
