"""Unknown noise: per-channel sds and AR(1) coefficients in the simulator and as the whitened
likelihood's hyper-parameters, against the dense Gaussian of the written-out noise map."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from noise_fixtures import dense_noise_covariance

from vbi_bayes.config import load_model
from vbi_bayes.errors import ConfigError
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.likelihood.noise_hyper import (
    NoiseHyperLikelihood,
    PluginNoiseLikelihood,
    noise_parameter_names,
)
from vbi_bayes.noise.varying import VaryingKalmanNoiseModel
from vbi_bayes.physics.vehicle import build_vehicle
from vbi_bayes.simulation import measurement_noise, simulate

SCALES = np.array([1.0, 2.0, 0.5, 1.5])
PHI = np.array([0.9, 0.5, 0.8, 0.3])


@pytest.fixture(scope="module")
def coarse():
    """A short, coarse crossing (dt = 4 ms; 9.7 m/s: a fractional wheelbase)."""
    model = load_model(
        "paper2021", ["scenario.speed=9.7", "scenario.duration=5.0", "scenario.dt=0.004"]
    )
    ds = simulate(model, warn=False).to_dataset()
    return InverseProblem(Measurement.from_dataset(ds, list(ds["channel"].values)), model,
                          ["EI", "rhoA"])  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize("phi", [None, PHI])
def test_channel_and_ar1_noise_filter_equals_the_dense_gaussian(coarse, phi):
    p = coarse
    L = np.linalg.cholesky(dense_noise_covariance(p, SCALES, phi))
    e = np.random.default_rng(2).standard_normal((3, p.x.size)) @ L.T
    Q_dense = np.sum(scipy.linalg.solve_triangular(L, e.T, lower=True) ** 2, axis=0)
    kalman = VaryingKalmanNoiseModel(p, p.vehicle, SCALES, phi)
    np.testing.assert_allclose(kalman.mahalanobis(e), Q_dense, rtol=1e-8)
    assert abs(kalman.logdet - 2 * np.sum(np.log(np.diag(L)))) < 1e-8 * abs(kalman.logdet)


def test_hyper_likelihood_is_the_dense_log_density(coarse):
    p = coarse
    lik = NoiseHyperLikelihood(p, "ar1")
    assert lik.names == ("EI", "rhoA", *noise_parameter_names(p.vehicle, "ar1"))
    assert lik.noise_names[:2] == ("sigma_z_s1", "sigma_z_s2")
    sd = 1e-4 * SCALES
    theta = np.r_[1.1, 0.95, sd, PHI]
    e = p.residual(theta[None, :2])[0]
    C = dense_noise_covariance(p, sd, PHI)
    sign, logdet = np.linalg.slogdet(C)
    dense = -0.5 * (e @ np.linalg.solve(C, e) + logdet + e.size * np.log(2 * np.pi))
    out = lik(np.stack([theta, np.r_[theta[:-1], 1.0]]))
    assert out[0] == pytest.approx(dense, rel=1e-9)
    assert out[1] == -np.inf  # phi = 1 is outside the domain
    plugin = PluginNoiseLikelihood(lik, theta[2:])
    assert plugin.names == ("EI", "rhoA")
    assert plugin(theta[None, :2])[0] == pytest.approx(dense, rel=1e-12)  # the exact filter


@pytest.mark.slow
@pytest.mark.parametrize("model", ["channels", "ar1"])
def test_batched_hyper_filter_is_the_dense_log_density_at_several_sets(coarse, model):
    """The sampled path (every row its own filter, fused and frozen once steady) against the
    dense Gaussian of the written-out noise map, at two hyper-parameter sets per model, in
    one batch with a row outside the domain."""
    p = coarse
    lik = NoiseHyperLikelihood(p, model)
    sets = [(1e-4 * SCALES, PHI), (3e-4 * SCALES[::-1], PHI[::-1] * 0.5)]
    rows, dense = [], []
    for sd, phi in sets:
        phi = phi if model == "ar1" else np.zeros(4)
        theta = np.r_[0.97, 1.04, sd, phi if model == "ar1" else []]
        e = p.residual(theta[None, :2])[0]
        C = dense_noise_covariance(p, sd, phi)
        logdet = np.linalg.slogdet(C)[1]
        dense.append(-0.5 * (e @ np.linalg.solve(C, e) + logdet + e.size * np.log(2 * np.pi)))
        rows.append(theta)
    outside = rows[0].copy()
    outside[3] = -1e-4  # a negative sd
    out = lik(np.array([rows[0], outside, rows[1]]))
    np.testing.assert_allclose(out[[0, 2]], dense, rtol=1e-9)
    assert out[1] == -np.inf
    # the one-set exact filter (the plug-in's) agrees with both
    exact = lik.noise_model_for(rows[1][2:])
    q = exact.mahalanobis(p.residual(rows[1][None, :2]))[0]
    assert -0.5 * (q + exact.logdet + exact.n * np.log(2 * np.pi)) == pytest.approx(
        dense[1], rel=1e-10
    )


def test_chain_start_covariance_by_doubling_equals_the_step_by_step_recursion():
    from vbi_bayes.noise.kalman import _chain_blocks, _chain_cov

    noise = (np.array([2.0, 0.5]), np.array([0.9, 0.3]))
    Fb, Gb = _chain_blocks(0.001, noise)
    P = np.diag([4.0, 0.0, 0.0, 0.25, 0.0, 0.0])
    for _ in range(1234):
        P = Fb @ P @ Fb.T + Gb @ Gb.T
    np.testing.assert_allclose(_chain_cov(2, 1234, 0.001, noise)[0], P, rtol=1e-12,
                               atol=1e-14 * np.abs(P).max())  # fmt: skip


def test_simulated_noise_has_the_asked_scales_and_memory():
    model = load_model("paper2021")
    vehicle = build_vehicle(model.vehicle)
    clean = np.zeros((200_000, 4))
    clean[0, 2] = 100.0  # A = 1 % of this at 1 % noise
    w = measurement_noise(clean, vehicle, 1.0, "gaussian", 3, tuple(SCALES), 0.9)
    np.testing.assert_allclose(w.std(axis=0), SCALES, rtol=0.03)
    lag1 = np.sum(w[1:] * w[:-1], axis=0) / np.sum(w * w, axis=0)
    np.testing.assert_allclose(lag1, 0.9, atol=0.01)


def test_bad_noise_options_are_config_errors():
    with pytest.raises(ConfigError, match="ar_phi"):
        load_model("paper2021", ["measurement.ar_phi=1.0"])
    with pytest.raises(ConfigError, match="channel_scales"):
        load_model("paper2021", ["measurement.channel_scales=[1.0, -2.0]"])
    model = load_model("paper2021", ["measurement.channel_scales=[1.0, 2.0]"])
    with pytest.raises(ConfigError, match="channel_scales: 2 values"):
        simulate(model, warn=False).measure()


@pytest.fixture(scope="module")
def channel_data():
    """A short, coarse, noisy crossing with per-channel noise levels (white, uniform)."""
    model = load_model(
        "paper2021",
        ["scenario.duration=5.0", "scenario.dt=0.004", "measurement.noise_percent=0.01",
         "measurement.channel_scales=[1.0, 2.0, 0.5, 1.5]"],
    )  # fmt: skip
    return model, simulate(model, warn=False).to_dataset()


def test_inference_noise_model_builds_the_plugin_posterior(channel_data):
    import dataclasses

    from vbi_bayes.posterior.build import build_posterior
    from vbi_bayes.posterior.settings import InferenceSettings

    model, ds = channel_data
    post = build_posterior(ds, dataclasses.replace(model, inference={"noise_model": "channels"}))
    assert isinstance(post.likelihood, PluginNoiseLikelihood)
    assert post.names == ("EI", "rhoA")
    hyper = post.likelihood.hyper_likelihood
    at_estimate = post.likelihood(np.ones((1, 2)))[0]
    at_start = hyper(np.r_[1.0, 1.0, np.full(4, 1e-4)][None])[0]
    assert np.isfinite(at_estimate) and at_estimate > at_start  # the estimate is an optimum
    with pytest.raises(ConfigError, match="noise_model"):
        InferenceSettings(likelihood="iid", noise_model="ar1").validate()
    with pytest.raises(ConfigError, match="noise_model: unknown"):
        InferenceSettings(noise_model="pink").validate()


@pytest.fixture(scope="module")
def scaled_data():
    """A short, coarse, noisy crossing with per-channel noise levels (uniform noise)."""
    model = load_model(
        "paper2021",
        ["scenario.duration=5.0", "scenario.dt=0.004", "measurement.noise_percent=0.01",
         "measurement.channel_scales=[1.0, 2.0, 0.5, 1.5]", "measurement.ar_phi=0.6"],
    )  # fmt: skip
    return model, simulate(model, warn=False).to_dataset()


def test_sampled_noise_hyper_parameters_priors_truths_and_errors(scaled_data):
    from vbi_bayes.likelihood.multipass import MultiPassLikelihood  # noqa: F401
    from vbi_bayes.posterior.build import build_posterior
    from vbi_bayes.posterior.settings import InferenceSettings
    from vbi_bayes.priors.distributions import LogUniform, Uniform

    model, ds = scaled_data
    st = InferenceSettings(noise_model="ar1", noise_hyper="sample",
                           priors={"sigma_z_s1": "loguniform:1e-6:1e-3"})  # fmt: skip
    post = build_posterior(ds, model, st)
    names = noise_parameter_names(post.likelihood.problem.vehicle, "ar1")
    assert post.names == ("EI", "rhoA", *names)
    assert isinstance(post.likelihood, NoiseHyperLikelihood)
    Q, _, n = build_posterior(ds, model).likelihood.terms(np.ones((1, 2)))
    white_sd = np.sqrt(Q[0] / n)
    assert post.priors["sigma_z_s1"] == LogUniform(1e-6, 1e-3)  # overridden
    assert post.priors["sigma_z_u2"] == LogUniform(white_sd / 100, white_sd * 100)
    assert post.priors["phi_z_u1"] == Uniform(0.0, 0.99)
    sd = ds.attrs["noise_amplitude"] / np.sqrt(3.0)  # uniform noise
    assert post.truths["sigma_z_s2"] == pytest.approx(2.0 * sd)
    assert post.truths["sigma_z_u1"] == pytest.approx(0.5 * sd)
    assert post.truths["phi_z_s1"] == 0.6
    truth = np.array([[post.truths[name] for name in post.names]])
    assert np.isfinite(post.log_posterior(truth)[0])
    with pytest.raises(ConfigError, match="sigma_z_s9: not a noise hyper-parameter"):
        build_posterior(
            ds,
            model,
            InferenceSettings(
                noise_model="channels", noise_hyper="sample", priors={"sigma_z_s9": "uniform:0:1"}
            ),
        )
    with pytest.raises(ConfigError, match="phi_z_s1, which is not free"):
        InferenceSettings(noise_model="channels", noise_hyper="sample",
                          priors={"phi_z_s1": "uniform:0:1"}).validate()  # fmt: skip
    with pytest.raises(ConfigError, match="noise_hyper = 'sample' needs noise_model"):
        InferenceSettings(noise_hyper="sample").validate()
    with pytest.raises(ConfigError, match="noise_hyper: unknown 'maybe'"):
        InferenceSettings(noise_model="ar1", noise_hyper="maybe").validate()
    with pytest.raises(ConfigError, match="one dataset at a time"):
        build_posterior([ds, ds], model, InferenceSettings(noise_model="ar1", noise_hyper="sample"))
    # the Python API takes them where the other inference overrides go (vb.sample)
    from vbi_bayes.api import inference_settings

    api = inference_settings(model, noise_model="ar1", noise_hyper="sample")
    assert (api.noise_model, api.noise_hyper) == ("ar1", "sample")
    with pytest.raises(ConfigError, match="noise_model: unknown 'pink'"):
        inference_settings(model, noise_model="pink")


@pytest.mark.slow
def test_cli_noise_model_flag_help_errors_and_plugin_run(scaled_data, tmp_path):
    import contextlib
    import io

    from vbi_bayes import cli
    from vbi_bayes.io import write_dataset

    def run(argv):
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = cli.main([str(a) for a in argv])
            except SystemExit as exc:  # argparse's --help and bad choices
                code = exc.code
        return code, out.getvalue(), err.getvalue()

    _, ds = scaled_data
    data = tmp_path / "d.nc"
    write_dataset(ds, data)
    code, out, _ = run(["sample", "--help"])
    assert code == 0 and "--noise-model" in out and "--noise-hyper" in out
    code, _, err = run(["sample", data, "--noise-model", "pink", "-o", tmp_path / "p.nc"])
    assert code == 2 and "--noise-model" in err and "pink" in err
    code, _, err = run(["sample", data, "--noise-model", "channels", "--prior",
                        "sigma_z_s1=loguniform:1e-6:1e-3", "-o", tmp_path / "p.nc"])  # fmt: skip
    assert code == 2 and "sigma_z_s1 is not free" in err
    code, _, err = run(["sample", data, "--noise-hyper", "sample", "-o", tmp_path / "p.nc"])
    assert code == 2 and "noise_hyper = 'sample' needs noise_model" in err
    assert not (tmp_path / "p.nc").exists()
    code, out, err = run(["sample", data, "--free", "rhoA", "--noise-model", "channels",
                          "--sampler", "grid", "--no-progress", "-o",
                          tmp_path / "p.nc"])  # fmt: skip
    assert code == 0, err
    import xarray as xr

    tree = xr.open_datatree(tmp_path / "p.nc", engine="h5netcdf")
    assert tree.attrs["likelihood"].startswith("whitened, noise model channels (sigma_z_s1 = ")
    assert list(tree["posterior"].data_vars) == ["rhoA"]


def test_report_shows_noise_hyper_parameters_with_truths(tmp_path):
    import pandas as pd
    from posterior_fixtures import write_posterior

    from vbi_bayes.reporting.posterior_report import _axis_name, write_report

    rng = np.random.default_rng(4)
    draws = {"EI": 1.0 + 0.01 * rng.standard_normal((8, 200)),
             "sigma_z_s1": 2e-4 * np.exp(0.05 * rng.standard_normal((8, 200))),
             "phi_z_s1": 0.9 + 0.01 * rng.standard_normal((8, 200))}  # fmt: skip
    priors = {"sigma_z_s1": {"dist": "uniform", "lower": 1e-6, "upper": 1e-2},
              "phi_z_s1": {"dist": "uniform", "lower": 0.0, "upper": 0.99}}  # fmt: skip
    truths = {"EI": 1.0, "sigma_z_s1": 2e-4, "phi_z_s1": 0.9}
    posterior = write_posterior(
        tmp_path / "p.nc", draws, nwalkers=4, n_ensembles=2, priors=priors, truths=truths
    )
    write_report(posterior, tmp_path / "rep")
    table = pd.read_csv(tmp_path / "rep" / "summary.csv", index_col=0)
    assert table.loc["sigma_z_s1", "truth"] == 2e-4 and table.loc["phi_z_s1", "truth"] == 0.9
    assert table.loc["sigma_z_s1", "mean"] == pytest.approx(2e-4, rel=0.02)
    assert bool(table.loc["phi_z_s1", "truth_in_ci"])
    assert "sigma_z_s1" in (tmp_path / "rep" / "index.html").read_text()
    assert (tmp_path / "rep" / "marginals.png").stat().st_size > 10_000
    assert _axis_name("sigma_z_s1") == "sigma_z_s1 (m/s^2, sensor noise sd)"
    assert _axis_name("phi_z_u2") == "phi_z_u2 (AR(1) coefficient)"
    assert _axis_name("EI") == "EI multiplier"


@pytest.mark.slow
def test_channel_scales_with_the_vehicle_free_are_the_dense_log_density(channel_data):
    """Noise model 'channels' with vehicle parameters free: the banded per-set path with each
    channel's sd folded into its coefficients, against the dense Gaussian of the vehicle each
    set stands for (a problem whose nominal vehicle is that one); and what build_posterior
    makes of the setting (plug-in sds, the body equation; ar1 refused)."""
    import dataclasses

    from vbi_bayes.config import model_to_dict, parse_model
    from vbi_bayes.likelihood.body_equation import WithBodyEquation
    from vbi_bayes.likelihood.whitened import WhitenedLikelihood
    from vbi_bayes.posterior.build import build_posterior
    from vbi_bayes.posterior.settings import InferenceSettings

    model, ds = channel_data
    meas = Measurement.from_dataset(ds, list(ds["channel"].values))
    free = ["EI", "rhoA", "k_s1", "m_u2"]
    problem = InverseProblem(meas, model, free)
    sd = ds.attrs["noise_amplitude"] / np.sqrt(3.0) * SCALES  # uniform noise
    like = WhitenedLikelihood(problem, 1.0, channel_scales=sd)
    theta = np.array([[1.01, 0.99, 1.07, 0.95]])
    got = like(theta)
    for row, (EI, rhoA, k_s1, m_u2) in zip(got, theta, strict=True):
        d = model_to_dict(model)
        d["vehicle"].update(k_s1=d["vehicle"]["k_s1"] * k_s1, m_u2=d["vehicle"]["m_u2"] * m_u2)
        same = InverseProblem(meas, parse_model(d), ["EI", "rhoA"])
        e = same.residual(np.array([[EI, rhoA]]))[0]
        L = np.linalg.cholesky(dense_noise_covariance(same, sd))
        z = scipy.linalg.solve_triangular(L, e, lower=True)
        dense = -0.5 * z @ z - np.sum(np.log(np.diag(L))) - 0.5 * e.size * np.log(2 * np.pi)
        # The vehicle-free path's tolerance: 1e-2 absolute, about 1e-7 of a larger log L.
        assert row == pytest.approx(dense, rel=1e-7, abs=1e-2)
    with pytest.raises(ConfigError, match="channel_scales: for vehicle parameters free"):
        WhitenedLikelihood(InverseProblem(meas, model, ["EI"]), 1.0, channel_scales=sd)
    inf = {"noise_model": "channels", "free": ["EI", "rhoA", "k_s1"]}
    post = build_posterior(ds, dataclasses.replace(model, inference=inf))
    assert isinstance(post.likelihood, WithBodyEquation)
    assert "noise model channels (sigma_z_s1 = " in post.likelihood.describe()
    # One residual does not separate the four sds (the body channels reach e weakly, and b
    # mostly through one combination of the two body accelerations): what the data fix is
    # that combination, sum_c (h_c sd_c)^2 over b's acceleration coefficients h_c.
    est = post.likelihood.base.channel_scales
    body = post.likelihood.body
    h_a = body._h({n: np.array([body.reference[n]]) for n in body._rows.names}, 1)[0, :, 0]
    h_a = h_a / est  # the body term holds the estimated sds in its coefficients
    assert np.sum((h_a * est) ** 2) == pytest.approx(np.sum((h_a * sd) ** 2), rel=0.1)
    with pytest.raises(ConfigError, match="'ar1' with vehicle parameters free"):
        build_posterior(ds, model, InferenceSettings(free=("EI", "k_s1"), noise_model="ar1"))
