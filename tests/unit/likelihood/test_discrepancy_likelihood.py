"""The discrepancy likelihood against the dense Gaussian of its nodes, and its settings."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import logsumexp

from tests.unit.likelihood.test_likelihood import dense_noise_map, short_problem  # noqa: F401
from vbi_bayes.config import load_model
from vbi_bayes.errors import ConfigError
from vbi_bayes.likelihood.discrepancy import DiscrepancyLikelihood
from vbi_bayes.noise.discrepancy import matern_covariance
from vbi_bayes.posterior.settings import InferenceSettings


def dense_loglik(e, S, sigma):
    """log N(e; 0, sigma^2 S), or Jeffreys' marginal over sigma (sigma None), dense."""
    n = S.shape[0]
    C = np.linalg.cholesky(S)
    Q = np.sum(np.linalg.solve(C, e.T) ** 2, axis=0)
    logdet = 2.0 * np.sum(np.log(np.diag(C)))
    if sigma is None:
        return -0.5 * n * np.log(Q) - 0.5 * logdet - 0.5 * n * np.log(2 * np.pi)
    return -0.5 * Q / sigma**2 - n * np.log(sigma) - 0.5 * logdet - 0.5 * n * np.log(2 * np.pi)


@pytest.fixture(scope="module")
def noise_cov(short_problem):  # noqa: F811
    """The dense sensor-noise covariance of the residual (one per problem: it costs)."""
    L = dense_noise_map(short_problem[2])
    return L @ L.T


@pytest.mark.parametrize(
    ("sigma", "kernel"), [(None, "matern32"), (3e-5, "matern32"), (None, "matern52+none")]
)
def test_mixture_of_nodes_equals_the_dense_gaussians(short_problem, noise_cov, sigma, kernel):  # noqa: F811
    """Two nodes of (disc_ratio, disc_length): log L = log of the mean of their dense
    Gaussian densities (noise sd sigma, discrepancy sd r s_1 sigma), to 1e-9; with "+none",
    the dense density of the noise alone joins with weight 1/2."""
    _, _, problem = short_problem
    S_noise = noise_cov
    ratios, lengths = (30.0, 300.0), (2.0,)
    lik = DiscrepancyLikelihood(problem, sigma, kernel, ratios, lengths,
                                reference=problem.space.nominal(), keep_log=np.inf)  # fmt: skip
    assert lik.kept.size == 2 and lik.none_kept == kernel.endswith("+none")
    rng = np.random.default_rng(4)
    theta = 1.0 + 0.01 * rng.normal(size=(3, 2))
    e = problem.residual(theta)
    e = e + 3e-5 * (rng.normal(size=(1, e.shape[1])) @ np.linalg.cholesky(S_noise).T)
    g0, g1 = lik._window
    outside = np.ones(e.shape[1], bool)
    outside[g0:g1] = False
    e[:, outside] = e[0, outside]  # outside the stretch every set shares the residual
    # the likelihood reads the residual of the problem: give it these (noisy) residuals
    lik._stretch = lambda params: e[:, g0:g1]
    lik._fixed = e[0]
    lik._models.clear()
    lik._nominal.condition_on(e[0], g0, g1)
    base = kernel.partition("+")[0]
    each = [
        dense_loglik(e, S_noise + matern_covariance(problem.x, base, r * lik.unit_sd, 2.0), sigma)
        for r in ratios
    ]
    if kernel.endswith("+none"):
        terms = [np.log(0.25) + each[0], np.log(0.25) + each[1],
                 np.log(0.5) + dense_loglik(e, S_noise, sigma)]  # fmt: skip
    else:
        terms = [np.log(0.5) + each[0], np.log(0.5) + each[1]]
    ref = logsumexp(np.stack(terms), axis=0)
    np.testing.assert_allclose(lik(theta), ref, rtol=1e-9)
    assert np.ptp(each[0] - each[1]) > 1e-3  # the nodes weigh the sets differently


def test_banded_nodes_equal_the_kalman_nodes(short_problem):  # noqa: F811
    """The default node filter (the noise's banded factor, the kept nodes in one pass) gives
    the log-likelihood of the integrator states' Kalman filter per node, to 1e-10 relative,
    for sets away from the reference; "+none" included."""
    _, _, problem = short_problem
    ref = problem.space.nominal()
    opts = dict(ratios=(1.0, 1e2, 1e4), lengths=(0.5, 4.0), reference=ref, keep_log=np.inf)
    banded = DiscrepancyLikelihood(problem, None, "matern52+none", **opts)
    kalman = DiscrepancyLikelihood(problem, None, "matern52+none", node_filter="kalman", **opts)
    theta = 1.0 + 0.02 * np.random.default_rng(7).normal(size=(5, 2))
    a, b = banded.node_loglik(theta), kalman.node_loglik(theta)
    assert a.shape == (5, 7)
    np.testing.assert_allclose(a, b, rtol=1e-10)
    np.testing.assert_allclose(banded(theta), kalman(theta), rtol=1e-10)
    assert np.ptp(a[:, 0] - a[:, -2]) > 1e-3  # the nodes differ
    with pytest.raises(ConfigError, match="node_filter 'dense'"):
        DiscrepancyLikelihood(problem, None, "matern32", node_filter="dense", **opts)


def test_settings_refuse_a_discrepancy_where_it_does_not_apply():
    model = load_model("paper2021")
    s = InferenceSettings.from_model(model)
    s.discrepancy = "matern72"
    with pytest.raises(ConfigError, match="discrepancy: unknown 'matern72'"):
        s.validate("m.toml")
    s.discrepancy, s.sigma = "matern32+none", "sample"
    with pytest.raises(ConfigError, match="discrepancy = 'matern32\\+none' needs the whitened"):
        s.validate("m.toml")
    s.sigma, s.likelihood = "marginal", "iid"
    with pytest.raises(ConfigError, match="m.toml: \\[inference\\] discrepancy"):
        s.validate("m.toml")
    s.likelihood = "whitened"
    s.validate("m.toml")


def test_vehicle_parameters_free_are_refused(short_problem):  # noqa: F811
    from vbi_bayes.identify.inverse import InverseProblem

    m, meas, _ = short_problem
    problem = InverseProblem(meas, m, ["EI", "k_s1"])
    with pytest.raises(ConfigError, match="discrepancy: for bridge parameters"):
        DiscrepancyLikelihood(problem, None, "matern32", (1.0,), (1.0,))
