"""The Matern discrepancy in the residual's state space against its dense Gaussian."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from tests.unit.likelihood.test_likelihood import dense_noise_map, short_problem  # noqa: F401
from vbi_bayes.errors import ConfigError
from vbi_bayes.noise.banded import BandedNoiseModel
from vbi_bayes.noise.discrepancy import (
    DISCREPANCY_KERNELS,
    DiscrepancyBandedModel,
    DiscrepancyKalmanModel,
    DiscrepancyNodes,
    grid_step,
    matern_covariance,
    matern_state_space,
)
from vbi_bayes.noise.kalman import KalmanNoiseModel


@pytest.mark.parametrize("kernel", ["matern32", "matern52"])
def test_state_space_reproduces_the_matern_covariance(kernel):
    """Cov(delta_0, delta_g) = c A^g Pinf c^T: the closed-form kernel at g dx."""
    dx, sd, length = 0.05, 2e-3, 0.7
    A, Qd, Pinf, c = matern_state_space(kernel, sd, length, dx)
    x = dx * np.arange(40)
    ref = matern_covariance(x, kernel, sd, length)[0]
    got = []
    Ag = np.eye(A.shape[0])
    for _ in x:
        got.append(c @ Ag @ Pinf @ c)
        Ag = A @ Ag
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-12 * sd * sd)
    # the stationary covariance is kept by the discrete step
    np.testing.assert_allclose(A @ Pinf @ A.T + Qd, Pinf, rtol=1e-10, atol=1e-14 * Pinf.max())


@pytest.fixture(scope="module")
def noise_cov(short_problem):  # noqa: F811
    """The dense sensor-noise covariance of the residual (one per problem: it costs)."""
    L = dense_noise_map(short_problem[2])
    return L @ L.T


@pytest.mark.parametrize("kernel", ["matern32", "matern52"])
def test_kalman_with_discrepancy_equals_dense_gaussian(short_problem, noise_cov, kernel):  # noqa: F811
    """log N(e; 0, S_noise + K_matern) by the filter with the p extra states, to 1e-9; and by
    the innovations-form filter (the noise's banded factor + the discrepancy's states, for
    residuals e in a partial group of sets), with the dense log-determinant."""
    _, _, problem = short_problem
    S_noise = noise_cov
    # an sd of the order of the noise's own, a length of 30 grid points: both terms matter
    sd, length = float(np.sqrt(np.median(np.diag(S_noise)))), 30 * (problem.x[1] - problem.x[0])
    S = S_noise + matern_covariance(problem.x, kernel, sd, length)
    rng = np.random.default_rng(3)
    e = rng.normal(size=(11, S.shape[0])) @ np.linalg.cholesky(S).T
    model = DiscrepancyKalmanModel(problem, problem.vehicle, kernel, sd, length)
    n = S.shape[0]
    mine = -0.5 * (model.mahalanobis(e) + model.logdet + n * np.log(2 * np.pi))
    ref = multivariate_normal(np.zeros(n), S).logpdf(e)
    np.testing.assert_allclose(mine, ref, rtol=1e-9)
    noise_banded = BandedNoiseModel(problem, problem.vehicle)
    banded = DiscrepancyBandedModel(noise_banded, kernel, sd, length, grid_step(problem))
    assert banded.state_size == noise_banded.Lrow.shape[1] + 2 + DISCREPANCY_KERNELS[kernel]
    mine = -0.5 * (banded.mahalanobis(e) + banded.logdet + n * np.log(2 * np.pi))
    np.testing.assert_allclose(mine, ref, rtol=1e-9)
    np.testing.assert_allclose(banded.logdet, np.linalg.slogdet(S)[1], rtol=1e-10)
    # and it is not the noise alone: the discrepancy changes log L by far more than 1e-9
    noise = KalmanNoiseModel(problem, problem.vehicle)
    alone = -0.5 * (noise.mahalanobis(e) + noise.logdet + n * np.log(2 * np.pi))
    assert np.all(np.abs(alone - ref) > 1e3 * 1e-9 * np.abs(ref))
    # conditioning on the part outside the bridge stretch stays exact
    pts = problem.bridge_points
    e[:, : pts[0]] = e[0, : pts[0]]
    e[:, pts[-1] + 1 :] = e[0, pts[-1] + 1 :]
    full = model.mahalanobis(e)
    model.condition_on(e[0], int(pts[0]), int(pts[-1]) + 1)
    np.testing.assert_allclose(model.mahalanobis(e), full, rtol=1e-9)
    banded.condition_on(e[0], int(pts[0]), int(pts[-1]) + 1)
    np.testing.assert_allclose(banded.mahalanobis(e), full, rtol=1e-9)


@pytest.mark.parametrize(("ratio", "length_steps"), [(1.0, 400), (1e2, 3), (1e6, 50)])
def test_nodes_in_one_pass_equal_the_kalman_reference(short_problem, ratio, length_steps):  # noqa: F811
    """Several nodes in one pass (`DiscrepancyNodes`) against `DiscrepancyKalmanModel` of
    each (the integrator states), conditioned, at amplitudes from the noise's step to 1e6 of
    it and lengths from 3 to 400 grid steps (and twice that): Q to 1e-10 (relative)."""
    _, _, problem = short_problem
    dx = grid_step(problem)
    noise = BandedNoiseModel(problem, problem.vehicle)
    sd = ratio * float(np.sqrt(noise.d[-1]))
    pts = problem.bridge_points
    g0, g1 = int(pts[0]), int(pts[-1]) + 1
    rng = np.random.default_rng(6)
    fixed = 1e-6 * rng.normal(size=problem.x.size)
    stretch = fixed[g0:g1] + 1e-6 * rng.normal(size=(9, g1 - g0))
    e = np.repeat(fixed[None, :g1], 9, axis=0)
    e[:, g0:] = stretch
    for kernel in ("matern32", "matern52"):
        banded, ref = [], []
        for length in (length_steps * dx, 2 * length_steps * dx):
            b = DiscrepancyBandedModel(noise, kernel, sd, length, dx)
            k = DiscrepancyKalmanModel(problem, problem.vehicle, kernel, sd, length)
            b.condition_on(fixed, g0, g1)
            k.condition_on(fixed, g0, g1)
            np.testing.assert_allclose(b.logdet, k.logdet, rtol=1e-11)
            banded.append(b)
            ref.append(k.mahalanobis(e))
        got = DiscrepancyNodes(banded).stretch_mahalanobis(stretch)
        np.testing.assert_allclose(got, np.stack(ref, axis=1), rtol=1e-10)
        np.testing.assert_allclose(got[:, 1], banded[1].stretch_mahalanobis(stretch), rtol=1e-13)


def test_bad_kernel_or_hyper_parameters_are_refused():
    with pytest.raises(ConfigError, match="unknown kernel 'matern12'"):
        matern_state_space("matern12", 1.0, 1.0, 0.01)
    with pytest.raises(ConfigError, match="must be > 0"):
        matern_covariance(np.zeros(2), "matern32", -1.0, 1.0)
