"""The cross-pass road term log p(d | e) against a dense Gaussian of both passes' road
estimates, and the conditions it needs."""

from __future__ import annotations

import numpy as np
import pytest
from noise_fixtures import road_noise_maps

from vbi_bayes.campaign import plan_campaign, uniform_passes
from vbi_bayes.config import load_model, model_to_dict, parse_model
from vbi_bayes.errors import ConfigError
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.inference.cross_pass import CrossPassTerm
from vbi_bayes.inference.likelihood import WhitenedLikelihood, white_noise_sd
from vbi_bayes.inference.posterior import InferenceSettings, build_posterior
from vbi_bayes.simulate import simulate

SDS = (2.0e-4, 3.0e-4)


def _passes(dx: float | None, speeds=(9.7, 12.125), **vehicle):
    """(dataset, model) of each pass of a short campaign (600 samples of 10 ms at 9.7 m/s)."""
    d = model_to_dict(load_model("paper2021"))
    d["scenario"].update(dt=0.01, duration=6.0, speed=9.7)
    d["measurement"]["noise_percent"] = 0.01
    d["vehicle"].update(vehicle)
    model = parse_model(d)
    plan = plan_campaign(model, uniform_passes(len(speeds), speeds), seed=4, dx=dx)
    return [(simulate(p.model, warn=False).to_dataset(), p.model) for p in plan]


def _campaign(dx: float | None, free=("EI", "rhoA"), **kwargs):
    problems = []
    for ds, model in _passes(dx, **kwargs):
        meas = Measurement.from_dataset(ds, list(ds["channel"].values))
        problems.append(InverseProblem(meas, model, list(free)))
    return problems


def _dense_log_density(r: np.ndarray, maps: list[np.ndarray]) -> float:
    """log N(r; 0, sum_j A_j A_j^T) for the noise maps A_j (one per independent noise)."""
    cov = sum(A @ A.T for A in maps)
    L = np.linalg.cholesky(cov)
    z = np.linalg.solve(L, r)
    return float(-0.5 * (z @ z + 2 * np.sum(np.log(np.diag(L))) + r.size * np.log(2 * np.pi)))


@pytest.mark.parametrize(
    ("speeds", "sds"), [((9.7, 12.125), SDS), ((9.7, 12.125, 8.0), (*SDS, 1.5e-4))]
)
def test_cross_pass_term_is_the_dense_conditional_density(speeds, sds):
    problems = _campaign(dx=0.097, speeds=speeds)
    K = len(problems)
    term = CrossPassTerm(problems, sds)
    theta = np.array([[1.0, 1.0], [1.02, 0.97]])
    obs = term.contrasts([theta] * K)  # (sets, grid, e_1..e_K d_2..d_K)
    # Every channel's noise moves (e, d) through the axles' road maps: e_k = u_f - u_r,
    # R_bar_k = (u_f + u_r) / 2, d_k = R_bar_1 - R_bar_k.
    n = problems[0].x.size
    maps = []
    for k, (problem, sd) in enumerate(zip(problems, sds, strict=True)):
        for axle, axle_maps in enumerate(road_noise_maps(problem)):
            for _, A in axle_maps:
                block = np.zeros(((2 * K - 1) * n, A.shape[1]))
                block[k * n : (k + 1) * n] = sd * (A if axle == 0 else -A)  # e_k
                for j in range(1, K):  # d_{j+1}: pass 1 in every one, pass j+1 in its own
                    if k in (0, j):
                        block[(K + j - 1) * n : (K + j) * n] = (0.5 if k == 0 else -0.5) * sd * A
                maps.append(block)
    for s in range(theta.shape[0]):
        r = obs[s].T.ravel()  # e_1..e_K, d_2..d_K stacked
        joint = _dense_log_density(r, maps)
        own = _dense_log_density(r[: K * n], [m[: K * n] for m in maps])
        got = term([theta[s : s + 1]] * K)[0]
        assert got == pytest.approx(joint - own, rel=1e-7, abs=1e-6)


def test_cross_pass_term_rejects_other_grids_and_free_vehicles():
    with pytest.raises(ConfigError, match="pass 2 samples the road at other positions"):
        CrossPassTerm(_campaign(dx=None), SDS)
    with pytest.raises(ConfigError, match="pass 1 has free vehicle parameters"):
        CrossPassTerm(_campaign(dx=0.097, free=("EI", "k_s1")), SDS)
    with pytest.raises(ConfigError, match="one sd > 0 per pass"):
        CrossPassTerm(_campaign(dx=0.097), (1e-4,))


def test_the_multipass_posterior_adds_the_term_and_it_sharpens_rhoA():
    passes = _passes(dx=0.097)
    datasets, models = [p[0] for p in passes], [p[1] for p in passes]
    plain = build_posterior(datasets, models, InferenceSettings(free=("EI", "rhoA")))
    cross = build_posterior(datasets, models,
                            InferenceSettings(free=("EI", "rhoA"), cross_pass=True))  # fmt: skip
    assert "cross-pass road term" in cross.likelihood.describe()
    term = cross.likelihood.cross_pass
    theta = np.array([[1.0, 1.0], [1.01, 0.99], [0.99, 1.02]])
    want = plain.likelihood(theta) + term([theta, theta])
    np.testing.assert_allclose(cross.likelihood(theta), want, rtol=1e-12)
    # what the road adds: the curvature of log L along rhoA at the truth grows
    h = np.array([[1.0, 1.0 - 2e-3], [1.0, 1.0], [1.0, 1.0 + 2e-3]])

    def curvature(lik):
        v = lik(h)
        return -(v[0] - 2 * v[1] + v[2]) / 2e-3**2

    assert curvature(cross.likelihood) > 1.05 * curvature(plain.likelihood)


def test_cross_pass_settings_errors():
    passes = _passes(dx=0.097)
    with pytest.raises(ConfigError, match="cross_pass = true needs two or more passes"):
        build_posterior(passes[0][0], passes[0][1], InferenceSettings(cross_pass=True))
    with pytest.raises(ConfigError, match="cross_pass = true needs the whitened likelihood"):
        InferenceSettings(cross_pass=True, noise_model="channels").validate()
    with pytest.raises(ConfigError, match="cross_pass: true or false"):
        InferenceSettings(cross_pass="yes").validate()
    datasets = [p[0] for p in _passes(dx=None)]
    with pytest.raises(ConfigError, match="pass 2 samples the road at other positions"):
        build_posterior(datasets, [p[1] for p in _passes(dx=None)],
                        InferenceSettings(cross_pass=True))  # fmt: skip


def test_plug_in_sds_are_each_pass_own_noise_sd():
    """At the paper's 1 ms sampling (at 10 ms the inverse map's own discretisation error
    adds 10-15 % to the residual), each pass's maximum-likelihood sd at the true values."""
    model = load_model("paper2021", ["measurement.noise_percent=0.01"])
    problems, true_sd = [], []
    for p in plan_campaign(model, uniform_passes(2, (10.0, 12.5)), seed=2, dx=0.01):
        ds = simulate(p.model, warn=False).to_dataset()
        meas = Measurement.from_dataset(ds, list(ds["channel"].values))
        problems.append(InverseProblem(meas, p.model, ["EI", "rhoA"]))
        true_sd.append(float(ds.attrs["noise_amplitude"]) / np.sqrt(3.0))
    assert true_sd[1] > 1.1 * true_sd[0]  # each pass its own noise level
    sds = [white_noise_sd(WhitenedLikelihood(p)) for p in problems]
    np.testing.assert_allclose(sds, true_sd, rtol=0.02)
