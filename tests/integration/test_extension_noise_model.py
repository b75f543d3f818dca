"""A noise model of one's own, registered from outside the package (`vbi_bayes.noise`): the
command line, the settings and `vb.sample` take it by name, and its likelihood is the exact
one of the noise it describes.

The toy model: white noise with a fixed sd per channel, all scaled by one hyper-parameter
`scale`. At scale = s it is noise model "channels" with sds s x the fixed ones. A second
one, AR(2) noise with an sd per channel, checks the filters on noise of order two."""

from __future__ import annotations

import contextlib
import io
from collections.abc import Sequence

import numpy as np
import pytest
import scipy.linalg
import xarray as xr
from noise_fixtures import dense_noise_covariance, road_noise_maps

from vbi_bayes import cli
from vbi_bayes.config import load_model
from vbi_bayes.errors import ConfigError
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.io import write_dataset
from vbi_bayes.likelihood.noise_hyper import NoiseHyperLikelihood, PluginNoiseLikelihood
from vbi_bayes.noise import (
    NOISE_MODELS,
    ChannelNoise,
    NoiseModel,
    PerChannelNoiseModel,
    get_noise_model,
    register_noise_model,
    unregister_noise_model,
)
from vbi_bayes.posterior.build import build_posterior
from vbi_bayes.posterior.settings import InferenceSettings
from vbi_bayes.simulation import simulate

CHANNEL_SCALES = (1.0, 2.0, 0.5, 1.5)


class ScaledWhiteNoise(NoiseModel):
    """White noise of sd scale x sds[channel] on every channel; one hyper-parameter."""

    name = "toy"
    summary = "fixed white sds, one common scale"
    white_channels = True

    def __init__(self, sds: dict[str, float]):
        self.sds = dict(sds)

    def parameter_names(self, channels: Sequence[str]) -> tuple[str, ...]:
        return ("scale",)

    def is_parameter_name(self, name: str) -> bool:
        return name == "scale"

    def default_priors(self, channels, white_sd):
        from vbi_bayes.priors.distributions import LogUniform

        return {"scale": LogUniform(0.1, 10.0)}

    def in_domain(self, hyper, channels):
        return np.atleast_2d(hyper)[:, 0] > 0

    def plugin_start(self, channels, white_sd):
        return np.zeros(1)  # log scale

    def plugin_bounds(self, channels, white_sd):
        return [(-3.0, 3.0)]

    def from_search(self, u, channels):
        return np.exp(np.asarray(u, dtype=float))

    def channel_noise(self, hyper, channels) -> tuple[ChannelNoise, ...]:
        return tuple(ChannelNoise.first_order(self.sds[c] * float(hyper[0])) for c in channels)


@pytest.fixture(scope="module")
def record(tmp_path_factory):
    """A short, coarse, noisy crossing with per-channel white noise (uniform), on file."""
    model = load_model(
        "paper2021",
        ["scenario.duration=5.0", "scenario.dt=0.004", "measurement.noise_percent=0.01",
         f"measurement.channel_scales={list(CHANNEL_SCALES)}"],
    )  # fmt: skip
    ds = simulate(model, warn=False).to_dataset()
    path = tmp_path_factory.mktemp("toy") / "d.nc"
    write_dataset(ds, path)
    sd = ds.attrs["noise_amplitude"] / np.sqrt(3.0)  # uniform noise
    channels = [str(c) for c in ds["channel"].values]
    sds = {c: sd * s for c, s in zip(channels, CHANNEL_SCALES, strict=True)}
    return model, ds, path, sds


@pytest.fixture
def toy(record):
    """The toy model registered through the public registry for one test, then removed."""
    model = register_noise_model(ScaledWhiteNoise(record[3]))
    yield model
    unregister_noise_model("toy")


def _run(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = cli.main([str(a) for a in argv])
        except SystemExit as exc:  # argparse's bad choices
            code = exc.code
    return code, out.getvalue(), err.getvalue()


def test_toy_likelihood_is_channels_with_the_same_sds_and_the_dense_gaussian(record, toy):
    model, ds, _, sds = record
    meas = Measurement.from_dataset(ds, list(ds["channel"].values))
    problem = InverseProblem(meas, model, ["EI"])
    mine = NoiseHyperLikelihood(problem, "toy")
    channels = NoiseHyperLikelihood(problem, "channels")
    assert mine.names == ("EI", "scale") and mine.noise is toy
    EI = np.array([[0.98], [1.0], [1.03]])
    for scale in (1.0, 1.7):
        theirs = np.array([sds[c] * scale for c in channels.channels])
        got = mine(np.c_[EI, np.full(3, scale)])
        want = channels(np.c_[EI, np.tile(theirs, (3, 1))])
        np.testing.assert_allclose(got, want, rtol=1e-10)
        held = PluginNoiseLikelihood(mine, [scale])(EI)
        np.testing.assert_allclose(held, PluginNoiseLikelihood(channels, theirs)(EI), rtol=1e-10)
    # at scale 1.7, the exact Gaussian of the written-out noise map
    e = problem.residual(EI[1:2])[0]
    C = dense_noise_covariance(problem, 1.7 * np.array([sds[c] for c in problem.vehicle.dof_names]))
    dense = -0.5 * (
        e @ np.linalg.solve(C, e) + np.linalg.slogdet(C)[1] + e.size * np.log(2 * np.pi)
    )
    assert held[1] == pytest.approx(dense, rel=1e-9)
    assert mine(np.array([[1.0, -1.0]]))[0] == -np.inf  # outside its domain


def test_cli_and_api_sample_with_the_toy_model(record, toy, tmp_path):
    model, ds, path, sds = record
    code, out, _ = _run(["sample", "--help"])
    listed = "white, channels, ar1, sensor, sensor_filtered, toy"
    assert code == 0 and listed in " ".join(out.split())  # lazy
    code, _, err = _run(["sample", path, "--noise-model", "toy", "--sampler", "grid", "--free",
                         "EI", "--no-progress", "-o", tmp_path / "p.nc"])  # fmt: skip
    assert code == 0, err
    # the plug-in: the scale estimated at the nominal EI, then held
    post = build_posterior(ds, model, InferenceSettings(free=("EI",), noise_model="toy"))
    (scale,) = post.likelihood.hyper
    assert 0.5 < scale < 2.0  # the record's noise is the toy's at scale ~1
    tree = xr.open_datatree(tmp_path / "p.nc", engine="h5netcdf")
    assert tree.attrs["likelihood"] == f"whitened, noise model toy (scale = {scale:.4g})"
    assert list(tree["posterior"].data_vars) == ["EI"]
    # every draw's log-likelihood in the file is noise model "channels" at scale x the sds
    EI = tree["posterior"]["EI"].values.ravel()
    stored = tree["sample_stats"]["log_likelihood"].values.ravel()
    channels = NoiseHyperLikelihood(post.likelihood.problem, "channels")
    theirs = np.array([sds[c] * scale for c in channels.channels])
    some = np.linspace(0, EI.size - 1, 50).astype(int)
    want = PluginNoiseLikelihood(channels, theirs)(EI[some, None])
    np.testing.assert_allclose(stored[some], want, rtol=1e-10)
    # the Python API takes the name too, and gives the same posterior
    import vbi_bayes as vb

    api = vb.sample(path, free="EI", noise_model="toy", sampler="grid", progress=False)
    assert api.attrs["likelihood"] == tree.attrs["likelihood"]
    np.testing.assert_array_equal(api["posterior"]["EI"].values, tree["posterior"]["EI"].values)


def test_toy_hyper_parameter_is_sampled_with_its_prior(record, toy):
    from vbi_bayes.priors.distributions import LogUniform

    model, ds, _, _ = record
    st = InferenceSettings(free=("EI",), noise_model="toy", noise_hyper="sample")
    post = build_posterior(ds, model, st)
    assert post.names == ("EI", "scale")
    assert post.priors["scale"] == LogUniform(0.1, 10.0)  # the model's default
    assert np.isfinite(post.log_posterior(np.array([[1.0, 1.0]]))[0])
    st = InferenceSettings(free=("EI",), noise_model="toy", noise_hyper="sample",
                           priors={"scale": "loguniform:0.5:2"})  # fmt: skip
    st.validate()  # a prior for the toy's own hyper-parameter
    with pytest.raises(ConfigError, match="sigma_z_s1, which is not free"):
        InferenceSettings(free=("EI",), noise_model="toy", noise_hyper="sample",
                          priors={"sigma_z_s1": "loguniform:1e-6:1e-3"}).validate()  # fmt: skip


class FixedAR2Noise(PerChannelNoiseModel):
    """AR(2) noise a_k = 0.6 a_{k-1} - 0.2 a_{k-2} + innovation on every channel, its
    stationary sd sigma_<channel> per channel: a noise state of order 2 in the filters."""

    name = "toy_ar2"
    kinds = ("sigma",)
    PHI = (0.6, -0.2)

    def in_domain(self, hyper, channels):
        return np.all(np.atleast_2d(hyper) > 0, axis=1)

    def plugin_start(self, channels, white_sd):
        return np.full(len(channels), np.log(white_sd))

    def plugin_bounds(self, channels, white_sd):
        return [(np.log(white_sd) - 7.0, np.log(white_sd) + 7.0)] * len(channels)

    def from_search(self, u, channels):
        return np.exp(u)

    def channel_noise(self, hyper, channels) -> tuple[ChannelNoise, ...]:
        A = np.array([[self.PHI[0], self.PHI[1]], [1.0, 0.0]])
        P = scipy.linalg.solve_discrete_lyapunov(A, np.diag([1.0, 0.0]))
        out = []
        for sd in np.asarray(hyper, dtype=float):
            k = sd / np.sqrt(P[0, 0])  # stationary sd of a: sd
            out.append(ChannelNoise(A, np.array([k, 0.0]), np.array([1.0, 0.0]), k * k * P))
        return tuple(out)


def test_second_order_noise_model_is_the_dense_gaussian(record):
    """A model whose channels carry two noise states (AR(2)): the batched filter of the
    sampled path and the exact filter of the plug-in against the dense Gaussian."""
    model, ds, _, sds = record
    register_noise_model(FixedAR2Noise())
    try:
        meas = Measurement.from_dataset(ds, list(ds["channel"].values))
        problem = InverseProblem(meas, model, ["EI"])
        lik = NoiseHyperLikelihood(problem, "toy_ar2")
        hyper = np.array([sds[c] for c in lik.channels])
        noise = lik.channel_noise(hyper)
        assert [n.order for n in noise] == [2] * 4
        assert noise[1].sd == pytest.approx(sds[lik.channels[1]], rel=1e-12)
        e = problem.residual(np.array([[1.02]]))[0]
        n = problem.measurement.n_steps
        lag = np.abs(np.subtract.outer(np.arange(n), np.arange(n)))
        cov = np.zeros((e.size, e.size))
        for axle_maps in road_noise_maps(problem):
            for c, A in axle_maps:
                cn = noise[c]  # autocovariance c A^k P c at lag k
                acf, s = np.empty(n), cn.P @ cn.c
                for k in range(n):
                    acf[k], s = cn.c @ s, cn.A @ s
                cov += A @ acf[lag] @ A.T
        dense = -0.5 * (e @ np.linalg.solve(cov, e) + np.linalg.slogdet(cov)[1]
                        + e.size * np.log(2 * np.pi))  # fmt: skip
        assert lik(np.r_[1.02, hyper][None, :])[0] == pytest.approx(dense, rel=1e-9)
        held = PluginNoiseLikelihood(lik, hyper)(np.array([[1.02]]))[0]
        assert held == pytest.approx(dense, rel=1e-9)
        with pytest.raises(ConfigError, match="not first-order noise"):
            lik.split(hyper[None, :])
    finally:
        unregister_noise_model("toy_ar2")


def test_unregistered_toy_is_unknown_everywhere(record, tmp_path):
    assert "toy" not in NOISE_MODELS and "toy_ar2" not in NOISE_MODELS  # removed again
    with pytest.raises(
        ConfigError,
        match=r"noise_model: unknown 'toy' \(valid: white, channels, ar1, sensor, sensor_filtered"
        r"\)",
    ):
        InferenceSettings(noise_model="toy").validate()
    with pytest.raises(ConfigError, match="unknown 'toy'"):
        get_noise_model("toy")
    code, _, err = _run(["sample", record[2], "--noise-model", "toy", "-o", tmp_path / "p.nc"])
    assert code == 2 and "--noise-model" in err and "toy" in err
