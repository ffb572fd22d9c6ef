"""IncrementalGP against scikit-learn's exact GP, and its numerical edge cases."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.core.gp import IncrementalGP, grid_axes
from planner.scenario import grid_points

pytestmark = pytest.mark.unit


def sklearn_gp(X, y, alpha, beta, noise):
    # Imported here: every xdist worker collects this file, and scikit-learn's GP is
    # about 1 s of imports.
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF
    from sklearn.gaussian_process.kernels import ConstantKernel as C

    kernel = C(alpha**2, "fixed") * RBF(beta, "fixed")
    return GaussianProcessRegressor(kernel, alpha=noise, optimizer=None).fit(X, y)


@pytest.mark.parametrize("n", [1, 5, 40, 100])
def test_mean_and_variance_match_sklearn(n):
    rng = np.random.default_rng(n)
    T = grid_points((0, 1), (0, 1), 40)
    X = rng.random((n, 2))
    y = np.sin(2 * np.pi * X[:, 0]) + np.cos(4 * np.pi * X[:, 1])
    gp = IncrementalGP(T, alpha=1.0, beta=0.1, noise=1e-6)
    gp.add_many(X, y)
    ref = sklearn_gp(X, y, 1.0, 0.1, 1e-6)
    mean, std = ref.predict(T, return_std=True)
    assert gp.n == n
    np.testing.assert_allclose(gp.mean, mean, atol=1e-8)
    np.testing.assert_allclose(gp.var, std**2, atol=1e-8)
    m2, v2 = gp.predict(T[:50])
    np.testing.assert_allclose(m2, mean[:50], atol=1e-8)
    np.testing.assert_allclose(v2, std[:50] ** 2, atol=1e-8)


def test_other_hyperparameters_match_sklearn():
    rng = np.random.default_rng(7)
    T = rng.random((300, 2)) * 3
    X = rng.random((60, 2)) * 3
    y = rng.normal(size=60)
    gp = IncrementalGP(T, alpha=2.5, beta=0.4, noise=1e-3)
    gp.add_many(X, y)
    mean, std = sklearn_gp(X, y, 2.5, 0.4, 1e-3).predict(T, return_std=True)
    np.testing.assert_allclose(gp.mean, mean, atol=1e-8)
    np.testing.assert_allclose(gp.var, std**2, atol=1e-8)


def test_a_measurements_own_noise_matches_sklearn_and_survives_growth_and_refit():
    """Per-measurement noise (sklearn's array `alpha`): the factor grows past its
    capacity and is rebuilt by a refit at the same hyperparameters without losing it."""
    rng = np.random.default_rng(3)
    T = grid_points((0, 1), (0, 1), 30)
    X = rng.random((40, 2))
    y = np.sin(3 * X[:, 0]) + X[:, 1]
    extra = np.where(np.arange(40) % 3 == 0, 0.05, 0.0)
    gp = IncrementalGP(T, alpha=1.0, beta=0.15, noise=1e-6, capacity=8)
    for xi, yi, vi in zip(X, y, extra, strict=True):
        gp.add(xi, yi, extra_noise=vi)
    mean, std = sklearn_gp(X, y, 1.0, 0.15, 1e-6 + extra).predict(T, return_std=True)
    np.testing.assert_allclose(gp.mean, mean, atol=1e-7)
    np.testing.assert_allclose(gp.var, std**2, atol=1e-7)
    gp.refit(1.0, 0.15, 1e-6)
    np.testing.assert_allclose(gp.mean, mean, atol=1e-7)
    np.testing.assert_allclose(gp.var, std**2, atol=1e-7)
    # The noisy readings are not interpolated: the estimate passes beside them.
    exact = IncrementalGP(T, alpha=1.0, beta=0.15, noise=1e-6)
    exact.add_many(X, y)
    assert np.abs(gp.predict(X[extra > 0])[0] - y[extra > 0]).max() > 1e-4
    assert np.abs(exact.predict(X[extra > 0])[0] - y[extra > 0]).max() < 1e-4


def test_prior_is_flat_before_any_measurement():
    gp = IncrementalGP(grid_points((0, 1), (0, 1), 5), alpha=2.0, beta=0.1)
    assert gp.n == 0
    assert np.all(gp.mean == 0) and np.allclose(gp.var, 4.0)


@settings(max_examples=30, deadline=None)
@given(st.integers(2, 30), st.floats(0, 1e-9))
def test_duplicate_and_near_duplicate_points_keep_it_finite(repeats, eps):
    T = grid_points((0, 1), (0, 1), 10)
    gp = IncrementalGP(T, alpha=1.0, beta=0.1, noise=1e-6)
    for k in range(repeats):
        gp.add(np.array([0.5 + k * eps, 0.5]), 1.0)
    assert np.all(np.isfinite(gp.mean)) and np.all(np.isfinite(gp.var))
    assert np.all(gp.var >= 0)
    # Repeating one reading must not move the mean past it.
    assert gp.predict(np.array([[0.5, 0.5]]))[0][0] == pytest.approx(1.0, abs=1e-3)


def test_exact_duplicates_without_noise_do_not_break_the_factor():
    gp = IncrementalGP(grid_points((0, 1), (0, 1), 10), alpha=1.0, beta=0.1, noise=0.0)
    for _ in range(5):
        gp.add(np.array([0.2, 0.3]), -0.5)
    assert np.all(np.isfinite(gp.mean))


def test_growth_beyond_capacity():
    T = grid_points((0, 1), (0, 1), 12)
    rng = np.random.default_rng(3)
    X, y = rng.random((40, 2)), rng.normal(size=40)
    gp = IncrementalGP(T, 1.0, 0.2, 1e-4, capacity=4)
    gp.add_many(X, y)
    mean, _ = sklearn_gp(X, y, 1.0, 0.2, 1e-4).predict(T, return_std=True)
    np.testing.assert_allclose(gp.mean, mean, atol=1e-8)


def test_full_covariance_small_grid_and_refusal_on_large():
    T = grid_points((0, 1), (0, 1), 15)
    rng = np.random.default_rng(0)
    X, y = rng.random((20, 2)), rng.normal(size=20)
    gp = IncrementalGP(T, 1.0, 0.15, 1e-6)
    gp.add_many(X, y)
    _, cov = sklearn_gp(X, y, 1.0, 0.15, 1e-6).predict(T, return_cov=True)
    np.testing.assert_allclose(gp.covariance(), cov, atol=1e-8)
    big = IncrementalGP(grid_points((0, 1), (0, 1), 100), 1.0, 0.1)
    with pytest.raises(ValueError, match="refusing"):
        big.covariance()


def test_prior_mean_is_a_gp_on_the_residual():
    T = grid_points((0, 1), (0, 1), 20)
    rng = np.random.default_rng(4)
    X, y = rng.random((15, 2)), rng.normal(size=15)
    prior = lambda p: 0.5 + p[:, 0]  # noqa: E731
    gp = IncrementalGP(T, 1.0, 0.1, 1e-6)
    gp.add_many(X[:7], y[:7])
    gp.set_prior_mean(prior)
    gp.add_many(X[7:], y[7:])
    ref = sklearn_gp(X, y - prior(X), 1.0, 0.1, 1e-6)
    np.testing.assert_allclose(gp.mean, prior(T) + ref.predict(T), atol=1e-8)


def test_grid_axes_recognises_only_the_planner_grid():
    T = grid_points((0, 2), (-1, 1), 7)
    xs, ys = grid_axes(T)
    np.testing.assert_array_equal(xs, np.linspace(0, 2, 7))
    np.testing.assert_array_equal(ys, np.linspace(-1, 1, 7))
    rect = np.column_stack([np.tile(np.arange(5.0), 3), np.repeat(np.arange(3.0), 5)])
    assert [len(a) for a in grid_axes(rect)] == [5, 3]
    assert grid_axes(T[::-1]) is not None  # descending axes are still a grid
    assert grid_axes(T[:, ::-1]) is None  # y fastest is not the layout the kernel assumes
    assert grid_axes(np.random.default_rng(0).random((49, 2))) is None
    assert grid_axes(T[:-1]) is None


def test_separable_grid_and_stored_rows_give_the_same_posterior():
    """The grid's factored kernel rows and the dense rows of shuffled test points are two
    forms of one operator: mean, variance, prior and growth must agree."""
    T = grid_points((0, 1), (0, 1), 30)
    order = np.random.default_rng(5).permutation(len(T))
    grid_gp = IncrementalGP(T, 1.3, 0.12, 1e-5, capacity=8)
    dense_gp = IncrementalGP(T[order], 1.3, 0.12, 1e-5, capacity=8)
    assert grid_axes(dense_gp.test_points) is None
    rng = np.random.default_rng(6)
    X, y = rng.random((60, 2)), rng.normal(size=60)
    prior = lambda p: np.cos(3 * p[:, 1])  # noqa: E731
    for gp in (grid_gp, dense_gp):
        gp.add_many(X[:30], y[:30])
        gp.set_prior_mean(prior)
        gp.add_many(X[30:], y[30:])
    np.testing.assert_allclose(dense_gp.mean, grid_gp.mean[order], atol=1e-9)
    np.testing.assert_allclose(dense_gp.var, grid_gp.var[order], atol=1e-9)
    ref = sklearn_gp(X, y - prior(X), 1.3, 0.12, 1e-5)
    mean, std = ref.predict(T, return_std=True)
    np.testing.assert_allclose(grid_gp.mean, prior(T) + mean, atol=1e-8)
    np.testing.assert_allclose(grid_gp.var, std**2, atol=1e-8)
