"""The cross-pass road term log p(d | e) against a dense Gaussian of both passes' road
estimates, and the conditions it needs."""

from __future__ import annotations

import numpy as np
import pytest
from noise_fixtures import dense_log_density, interpolation_matrix, road_noise_maps

from vbi_bayes.campaign import plan_campaign, uniform_passes
from vbi_bayes.config import load_model, model_to_dict, parse_model
from vbi_bayes.errors import ConfigError, DataError
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.likelihood.base import white_noise_sd
from vbi_bayes.likelihood.cross_pass import CrossPassTerm
from vbi_bayes.likelihood.whitened import WhitenedLikelihood
from vbi_bayes.posterior.build import build_posterior
from vbi_bayes.posterior.settings import InferenceSettings
from vbi_bayes.simulation import simulate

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


def _campaign(dx: float | None, free=("EI", "rhoA"), accelerations=(), **kwargs):
    """The passes' problems; accelerations: per pass a constant acceleration (m/s^2) of a
    varying-speed pass (its x_front in the file), for the first passes."""
    problems = []
    for k, (ds, model) in enumerate(_passes(dx, **kwargs)):
        if k < len(accelerations):
            model = load_model_dict(model, {"acceleration": accelerations[k]})
            ds = simulate(model, warn=False).to_dataset()
        meas = Measurement.from_dataset(ds, list(ds["channel"].values))
        problems.append(InverseProblem(meas, model, list(free)))
    return problems


def load_model_dict(model, scenario: dict):
    d = model_to_dict(model)
    d["scenario"].update(scenario)
    return parse_model(d)


CASES = {
    "one grid": dict(dx=0.097),
    "one grid, 3 passes": dict(dx=0.097, speeds=(9.7, 12.125, 8.0)),
    "time-sampled at other speeds": dict(dx=None),
    "a varying speed": dict(dx=None, speeds=(9.7, 9.7), accelerations=(0.0, 0.4)),
    "AR(1) noise per channel": dict(dx=None),
}
#: Per pass: each channel's sd and AR(1) coefficient (z_s1, z_s2, z_u1, z_u2) for that case.
AR1 = [([2e-4, 1e-4, 3e-4, 2.5e-4], [0.5, 0.0, 0.8, 0.3]),
       ([1.5e-4, 2e-4, 2e-4, 4e-4], [0.2, 0.6, 0.0, 0.9])]  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test_cross_pass_term_is_the_dense_conditional_density(case):
    problems = _campaign(**CASES[case])
    K = len(problems)
    sds = (*SDS, 1.5e-4)[:K]
    n_dof = problems[0].vehicle.n_dof
    scales = [np.full(n_dof, sd) for sd in sds]
    phis = [np.zeros(n_dof)] * K
    if case.startswith("AR(1)"):
        scales, phis = [np.array(a[0]) for a in AR1], [np.array(a[1]) for a in AR1]
    term = CrossPassTerm(problems, scales, phis=phis)
    theta = np.array([[1.0, 1.0], [1.02, 0.97]])
    ((e, d),) = term.contrasts([theta] * K)
    # Every channel's noise moves e_k = u_f - u_r and R_bar_k = (u_f + u_r) / 2 through the
    # axles' road maps; d_k = C_k R_bar_ref - R_bar_k, with the test's own interpolation C_k
    # of the reference (the pass with the most grid points) at pass k's points.
    ref = int(np.argmax([p.x.size for p in problems]))
    others = [k for k in range(K) if k != ref]
    interp = [interpolation_matrix(problems[k].x, problems[ref].x) for k in others]
    bars = [p.roads(theta).road.mean(axis=1) for p in problems]
    for k, (rows, C), dk in zip(others, interp, d, strict=True):
        want = bars[ref] @ C.T - bars[k][:, rows]
        np.testing.assert_allclose(dk, want, rtol=0, atol=1e-9 * np.abs(want).max())
    sizes = [p.x.size for p in problems] + [rows.size for rows, _ in interp]
    starts = np.concatenate([[0], np.cumsum(sizes)])
    maps = []
    for k, problem in enumerate(problems):
        n = problem.measurement.n_steps
        lag = np.abs(np.subtract.outer(np.arange(n), np.arange(n)))
        for axle, axle_maps in enumerate(road_noise_maps(problem)):
            for c, A in axle_maps:  # channel c's noise: sd scales[k][c], AR(1) phis[k][c]
                block = np.zeros((starts[-1], A.shape[1]))
                block[starts[k] : starts[k + 1]] = A if axle == 0 else -A  # e_k
                for i, (other, (rows, C)) in enumerate(zip(others, interp, strict=True)):
                    part = slice(starts[K + i], starts[K + i + 1])  # d of pass `other`
                    if k == ref:
                        block[part] = 0.5 * (C @ A)
                    elif k == other:
                        block[part] = -0.5 * A[rows]
                root = np.linalg.cholesky(phis[k][c] ** lag) if phis[k][c] else np.eye(n)
                maps.append(scales[k][c] * block @ root)
    if case.startswith(("time-sampled", "a varying")):  # most points between the reference's
        assert np.mean(interp[0][1].max(axis=1) < 1) > 0.7
    for s in range(theta.shape[0]):
        r = np.concatenate([*(v[s] for v in e), *(v[s] for v in d)])
        joint = dense_log_density(r, maps)
        own = dense_log_density(r[: starts[K]], [m[: starts[K]] for m in maps])
        got = term([theta[s : s + 1]] * K)[0]
        assert got == pytest.approx(joint - own, rel=1e-7, abs=1e-6)


def test_cross_pass_term_errors():
    a, b = _campaign(dx=None)
    apart = InverseProblem(b.measurement, b.model, ["EI", "rhoA"], window=(10.0, 30.0))
    before = InverseProblem(a.measurement, a.model, ["EI", "rhoA"], window=(-19.0, 5.0))
    with pytest.raises(ConfigError, match="pass 2's road .* does not overlap pass 1's"):
        CrossPassTerm([before, apart], SDS)
    with pytest.raises(ConfigError, match="needs the noise of each of the 2 passes"):
        CrossPassTerm([a, b], (1e-4,))
    with pytest.raises(ConfigError, match="pass 2 needs sds > 0 and AR"):
        CrossPassTerm([a, b], (1e-4, -1.0))
    with pytest.raises(ConfigError, match="3 lanes for 2 passes"):
        CrossPassTerm([a, b], SDS, lanes=[1, 1, 2])
    with pytest.raises(ConfigError, match="no two passes share a lane"):
        CrossPassTerm([a, b], SDS, lanes=[1, 2])


def test_passes_of_other_lanes_are_left_out_of_each_others_term():
    p1, p2, p3 = _campaign(dx=None, speeds=(9.7, 12.125, 8.0))
    sds = (*SDS, 1.5e-4)
    theta = np.array([[1.0, 1.0], [1.02, 0.97]])
    split = CrossPassTerm([p1, p2, p3], sds, lanes=[1, 2, 1])
    alone = CrossPassTerm([p1, p3], (sds[0], sds[2]))
    np.testing.assert_allclose(split([theta] * 3), alone([theta] * 2), rtol=1e-12)
    assert split.describe() == "cross-pass road term (lane 1: passes 1, 3)"
    two = CrossPassTerm([p1, p2, p3, p2], (*sds, SDS[1]), lanes=[1, 2, 1, 2])
    pair = CrossPassTerm([p2, p2], (SDS[1], SDS[1]))
    np.testing.assert_allclose(two([theta] * 4), alone([theta] * 2) + pair([theta] * 2),
                               rtol=1e-12)  # fmt: skip


def test_free_vehicle_parameters_keep_the_noise_factor_at_the_nominal_vehicle():
    """The contrasts use each set's vehicle, the gains the nominal one; against the exact
    term (built under the other vehicle) at 1 % off in k_s1 the difference is 0.030 nats of a
    term that moves by 38 (and by 1e-3 from one bridge set to another)."""
    passes = _passes(dx=None)
    free = _campaign(dx=None, free=("EI", "rhoA", "k_s1"))
    term = CrossPassTerm(free, SDS)
    assert term.nominal_vehicle and "nominal vehicle" in term.describe()
    bridge = np.array([[1.0, 1.0], [1.01, 0.99], [0.99, 1.01]])
    off = []
    for ds, model in passes:
        d = model_to_dict(model)
        d["vehicle"]["k_s1"] *= 1.01
        meas = Measurement.from_dataset(ds, list(ds["channel"].values))
        off.append(InverseProblem(meas, parse_model(d), ["EI", "rhoA"]))
    exact = CrossPassTerm(off, SDS)([bridge] * 2)
    theta = np.c_[bridge, np.full(3, 1.01)]
    approx = term([theta] * 2)
    at_nominal = term([np.c_[bridge, np.ones(3)]] * 2)
    assert np.all(at_nominal - exact > 20.0)  # the road consistency pins k_s1 too
    assert np.all(np.abs(approx - exact) < 0.1)
    assert np.ptp(approx - exact) < 0.01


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


@pytest.mark.slow
def test_each_pass_brings_its_plug_in_channel_noise_into_the_term():
    passes = _passes(dx=None)
    datasets, models = [p[0] for p in passes], [p[1] for p in passes]
    settings = dict(free=("EI", "rhoA"), noise_model="ar1")
    plain = build_posterior(datasets, models, InferenceSettings(**settings))
    cross = build_posterior(datasets, models, InferenceSettings(**settings, cross_pass=True))
    held = [lik.hyper_likelihood.split(lik.hyper[None, :]) for lik in plain.likelihood.passes]
    assert held[0][0][0, 0] != held[1][0][0, 0]  # each pass its own estimate
    problems = [lik.problem for lik in plain.likelihood.passes]
    by_hand = CrossPassTerm(problems, [h[0][0] for h in held], phis=[h[1][0] for h in held])
    theta = np.array([[1.0, 1.0], [1.01, 0.99]])
    want = plain.likelihood(theta) + by_hand([theta, theta])
    np.testing.assert_allclose(cross.likelihood(theta), want, rtol=1e-12)


def test_cross_pass_settings_errors():
    passes = _passes(dx=0.097)
    with pytest.raises(ConfigError, match="cross_pass = true needs two or more passes"):
        build_posterior(passes[0][0], passes[0][1], InferenceSettings(cross_pass=True))
    with pytest.raises(ConfigError, match="cross_pass = true needs the whitened likelihood"):
        InferenceSettings(cross_pass=True, noise_model="channels", noise_hyper="sample").validate()
    with pytest.raises(ConfigError, match="cross_pass = true needs the whitened likelihood"):
        InferenceSettings(cross_pass=True, likelihood="iid").validate()
    with pytest.raises(ConfigError, match="cross_pass: true or false"):
        InferenceSettings(cross_pass="yes").validate()
    datasets, models = [p[0] for p in passes], [p[1] for p in passes]
    datasets[1] = datasets[1].assign_attrs(lane=2)
    with pytest.raises(ConfigError, match=r"share a lane and a direction \(lanes 1, 2\)"):
        build_posterior(datasets, models, InferenceSettings(cross_pass=True))
    datasets[1] = datasets[1].assign_attrs(lane="left")
    with pytest.raises(DataError, match="attribute 'lane' must be an integer >= 1, got 'left'"):
        build_posterior(datasets, models, InferenceSettings(cross_pass=True))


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
