r"""Learned hyperparameters (`[gp] learn = "ml2"`): type-II maximum likelihood.

alpha, beta (eq. 2) and the noise variance sigma_n^2 are chosen to maximise the log
marginal likelihood of the measurements (Rasmussen & Williams, eq. 5.8),

    log p(y | X) = -1/2 y^T K_y^-1 y - 1/2 log |K_y| - n/2 log 2 pi,    K_y = K + sigma_n^2 I,

whose gradient in each parameter theta_j is 1/2 tr((a a^T - K_y^-1) dK_y/dtheta_j) with
a = K_y^-1 y (eq. 5.9). We optimise over the logarithms of alpha, beta and sigma_n^2,
inside the scenario's bounds, with L-BFGS-B from the current values and from the best
of a few random starts (seeded), and keep the better. y is the measurements less the GP's prior
mean, which is what the kernel models.

`maybe_refit(state)` runs the fit every `refit_every` conditioned measurements (own and
peers': in `data` sharing an agent fits on the union of what it knows) and rebuilds
the GP's factor once with the result (`IncrementalGP.refit`); `state.hypers` keeps each
refit, which the planner stores and logs so that a restart or a replay applies the
same values at the same point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

_LOG_2PI = math.log(2 * math.pi)
FTOL = 1e-6


@dataclass(frozen=True)
class Refit:
    """One refit: at agent step `step`, after `n` conditioned measurements."""

    step: int
    n: int
    alpha: float
    beta: float
    noise: float


def neg_log_marginal_likelihood(theta: np.ndarray, d2: np.ndarray, y: np.ndarray,
                                gradient: bool = True) -> tuple[float, np.ndarray]:
    """-log p(y | X) and its gradient in theta = (log alpha, log beta, log sigma_n^2);
    `d2` is the matrix of squared distances between the measurement points. Without
    `gradient`, the gradient returned is zeros and costs nothing.

    LAPACK is called directly (Cholesky, solve, inverse from the factor): an optimiser
    evaluates this a few hundred times a refit on small matrices, where scipy.linalg's
    checks and copies cost as much as the arithmetic."""
    from scipy.linalg import lapack  # scipy: loaded only when learning

    a2, b2, s2 = math.exp(2 * theta[0]), math.exp(2 * theta[1]), math.exp(theta[2])
    n = len(y)
    Kf = np.exp(d2 * (-0.5 / b2))
    Kf *= a2
    Ky = Kf.copy()
    Ky.flat[:: n + 1] += s2
    L, info = lapack.dpotrf(Ky, lower=1, clean=1, overwrite_a=1)  # clean: upper zeros
    if info:
        return 1e25, np.zeros(3)  # not positive definite: steer away
    a, _ = lapack.dpotrs(L, y, lower=1)
    f = 0.5 * float(y @ a) + float(np.sum(np.log(L.diagonal()))) + 0.5 * n * _LOG_2PI
    if not gradient:
        return f, np.zeros(3)
    # K_y^-1 in the lower triangle, the upper left as it was (zeros): mirrored whole.
    inv, _ = lapack.dpotri(L, lower=1, overwrite_c=1)
    W = inv + inv.T
    W.flat[:: n + 1] *= 0.5
    W -= np.outer(a, a)
    # dKy/dlog alpha = 2 Kf; dKy/dlog beta = Kf d2 / beta^2; dKy/dlog s2 = s2 I.
    WK = W * Kf
    grad = 0.5 * np.array([2.0 * float(WK.sum()), float(np.sum(WK * d2)) / b2,
                           s2 * float(np.trace(W))])
    return f, grad


def fit(X: np.ndarray, y: np.ndarray, start: tuple[float, float, float],
        bounds: tuple[tuple[float, float], tuple[float, float], tuple[float, float]],
        restarts: int, rng: np.random.Generator) -> tuple[float, float, float]:
    """(alpha, beta, noise variance) maximising the marginal likelihood within `bounds`
    (alpha, beta, noise, each (lo, hi)), from `start` and the best of `restarts` random
    starts."""
    from scipy.optimize import minimize

    X = np.asarray(X, dtype=float)
    y = np.asarray(y, dtype=float)
    sq = np.sum(X * X, axis=1)
    d2 = np.maximum(sq[:, None] + sq[None, :] - 2.0 * X @ X.T, 0.0)
    (alo, ahi), (blo, bhi), (nlo, nhi) = bounds
    lb = np.array([math.log(alo), math.log(blo), math.log(nlo)])
    ub = np.array([math.log(ahi), math.log(bhi), math.log(nhi)])
    x0 = np.clip([math.log(start[0]), math.log(start[1]), math.log(start[2])], lb, ub)
    # The current values start one optimisation; of `restarts` random points, the one
    # of highest likelihood starts the other, so a refit costs two runs whatever the
    # number of restarts.
    starts = [x0]
    if restarts:
        draws = rng.uniform(lb, ub, (restarts, 3))
        starts.append(min(draws, key=lambda t: neg_log_marginal_likelihood(
            t, d2, y, gradient=False)[0]))
    best_f, best = math.inf, x0
    for s in starts:
        r = minimize(neg_log_marginal_likelihood, s, args=(d2, y), jac=True,
                     method="L-BFGS-B", bounds=list(zip(lb, ub, strict=True)),
                     options={"maxiter": 100, "ftol": FTOL})
        if r.fun < best_f:
            best_f, best = float(r.fun), np.clip(r.x, lb, ub)
    # exp(log(bound)) may round past the bound itself.
    a, b, v = (min(max(math.exp(t), lo), hi) for t, (lo, hi) in zip(best, bounds,
                                                                   strict=True))
    return a, b, v


def maybe_refit(state) -> Refit | None:
    """Fit and apply new hyperparameters if `refit_every` measurements have been
    conditioned since the last fit (state: planner.core.agent.AgentState)."""
    cfg, gp = state.config, state.gp
    last = state.hypers[-1].n if state.hypers else 0
    if cfg.learn != "ml2" or gp.n - last < cfg.refit_every:
        return None
    rng = np.random.default_rng([cfg.seed, cfg.agent, gp.n, 6])
    alpha, beta, noise = fit(gp.X, gp.residuals(), (gp.alpha, gp.beta, gp.noise),
                             (cfg.alpha_bounds, cfg.beta_bounds, cfg.noise_bounds),
                             cfg.restarts, rng)
    refit = Refit(state.step, gp.n, alpha, beta, noise)
    apply(state, refit)
    return refit


def apply(state, refit: Refit) -> None:
    """Rebuild the agent's GP with a refit's values and remember it."""
    state.gp.refit(refit.alpha, refit.beta, refit.noise)
    if state.safety is not None:  # the safety model follows (`safe-sense`)
        state.safety.refit(refit.alpha, refit.beta, refit.noise)
    state.hypers.append(refit)
