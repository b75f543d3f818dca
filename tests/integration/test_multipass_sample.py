"""Several passes in one posterior: `vbi-bayes sample A.nc B.nc`, `vb.sample([...])` and
`build_posterior` over a list of datasets (the summed likelihood of `MultiPassLikelihood`)."""

from __future__ import annotations

import dataclasses
import hashlib
import json

import numpy as np
import pytest
import xarray as xr
from test_io_cli import run

import vbi_bayes as vb
from vbi_bayes.campaign import parse_speeds, plan_campaign, uniform_passes
from vbi_bayes.config import load_model, model_to_toml
from vbi_bayes.errors import ConfigError
from vbi_bayes.io import dataset_model, read_dataset, write_dataset
from vbi_bayes.posterior.build import build_posterior
from vbi_bayes.posterior.settings import InferenceSettings
from vbi_bayes.simulation import simulate

#: Two short passes (the front axle is on the bridge from t = 2 s) keep the test fast.
OVERRIDES = ["measurement.noise_percent=0.01", "scenario.duration=5.0"]
GRID = "[inference.grid]\ncoarse_1d = 201\nfine_1d = 101\ndraws = 500\n"


@pytest.fixture(scope="module")
def pass_files(tmp_path_factory):
    """Two passes (10 and 14 m/s, own noise seeds) of the paper scenario, one road."""
    folder = tmp_path_factory.mktemp("passes")
    base = load_model("paper2021", OVERRIDES)
    plan = plan_campaign(base, uniform_passes(2, parse_speeds("10:14", 2)), seed=3)
    paths = []
    for k, p in enumerate(plan, 1):
        path = folder / f"pass{k}.nc"
        write_dataset(simulate(p.model, warn=False).to_dataset(), path)
        paths.append(path)
    return paths


def settings(free=("EI",), **changes) -> InferenceSettings:
    return dataclasses.replace(InferenceSettings(), free=tuple(free), **changes)


def test_two_pass_posterior_sums_the_single_pass_likelihoods(pass_files):
    datasets = [read_dataset(p) for p in pass_files]
    models = [dataset_model(d) for d in datasets]
    st = settings(("EI", "k_s1"), sigma="sample", priors={"sigma": "loguniform:1e-6:1e-2"})
    post = build_posterior(datasets, models, st, source=[str(p) for p in pass_files])
    assert post.names == ("EI", "k_s1@1", "sigma@1", "k_s1@2", "sigma@2")
    # Each pass's own parameter takes the prior given for its name.
    assert post.priors["sigma@2"] == post.priors["sigma@1"] != post.priors["EI"]
    alone = [build_posterior(d, m, st, source=str(p))
             for d, m, p in zip(datasets, models, pass_files, strict=True)]  # fmt: skip
    rng = np.random.default_rng(0)
    theta = np.column_stack([rng.uniform(0.99, 1.01, 5), rng.uniform(0.9, 1.1, 5),
                             rng.uniform(1e-5, 1e-4, 5), rng.uniform(0.9, 1.1, 5),
                             rng.uniform(1e-5, 1e-4, 5)])  # fmt: skip
    expected = alone[0].likelihood(theta[:, [0, 1, 2]]) + alone[1].likelihood(theta[:, [0, 3, 4]])
    np.testing.assert_allclose(post.likelihood(theta), expected, rtol=1e-13)
    # Truths of simulated passes: multipliers 1, each pass's own noise standard deviation.
    std = [float(d.attrs["noise_amplitude"]) / np.sqrt(3) for d in datasets]
    assert post.truths == pytest.approx(
        {"EI": 1.0, "k_s1@1": 1.0, "sigma@1": std[0], "k_s1@2": 1.0, "sigma@2": std[1]}
    )


@pytest.mark.slow
def test_a_list_of_one_pass_is_the_single_dataset_posterior(pass_files):
    ds = read_dataset(pass_files[0])
    options = dict(free=["EI"], sampler="grid", seed=2, progress=False)
    one = vb.sample(ds, **options)
    listed = vb.sample([ds], **options)
    np.testing.assert_array_equal(listed.posterior["EI"].values, one.posterior["EI"].values)
    assert listed.attrs["data_sha256"] == one.attrs["data_sha256"]
    assert "passes" not in listed.attrs


@pytest.mark.slow
def test_cli_samples_two_passes_into_one_posterior(pass_files, tmp_path):
    model = tmp_path / "model.toml"
    text = model_to_toml(load_model("paper2021", OVERRIDES))
    model.write_text(text + "\n" + GRID)
    out = tmp_path / "post.nc"
    code, _, err = run(["sample", *pass_files, "--model", model, "--free", "EI",
                        "--sampler", "grid", "--no-progress", "-o", out])  # fmt: skip
    assert code == 0, err
    tree = xr.open_datatree(out)
    a = tree.attrs
    assert a["passes"] == 2
    assert json.loads(a["data_file"]) == [str(p) for p in pass_files]
    assert json.loads(a["data_sha256"]) == [
        hashlib.sha256(p.read_bytes()).hexdigest() for p in pass_files
    ]
    assert len(json.loads(a["pass_models_toml"])) == 2
    assert a["likelihood"].startswith("2 passes, each whitened")
    obs = tree["observed_data"]
    for k, path in enumerate(pass_files, 1):
        np.testing.assert_array_equal(
            obs[f"acceleration_pass{k}"].values, read_dataset(path)["acceleration"].values
        )
    # Two passes know EI better than the first alone (same grid, same model).
    one = tmp_path / "one.nc"
    code, _, err = run(["sample", pass_files[0], "--model", model, "--free", "EI",
                        "--sampler", "grid", "--no-progress", "-o", one])  # fmt: skip
    assert code == 0, err
    sd_one = float(xr.open_datatree(one).posterior["EI"].std())
    assert float(tree.posterior["EI"].std()) < sd_one


def test_cli_refuses_passes_over_different_bridges(pass_files, tmp_path):
    ds = read_dataset(pass_files[1])
    model = dataset_model(ds)
    bridge = dataclasses.replace(model.bridge, EI_intact=tuple(1.1 * v for v in model.bridge.EI))
    ds.attrs["model_toml"] = model_to_toml(dataclasses.replace(model, bridge=bridge))
    other = tmp_path / "other_bridge.nc"
    write_dataset(ds, other)
    out = tmp_path / "post.nc"
    code, stdout, err = run(["sample", pass_files[0], other, "--free", "EI", "--sampler", "grid",
                             "--no-progress", "-o", out])  # fmt: skip
    assert code == 2 and err.count("\n") == 1
    assert "pass 2: its nominal [bridge] differs" in err and "other_bridge.nc" in err
    assert not out.exists()
    code, _, err = run(["sample", pass_files[0], pass_files[0], "-o", out])
    assert code == 2 and "given twice" in err and not out.exists()


def test_build_posterior_refuses_mismatched_lists(pass_files):
    datasets = [read_dataset(p) for p in pass_files]
    model = load_model("paper2021", OVERRIDES)
    with pytest.raises(ConfigError, match="2 datasets need as many models"):
        build_posterior(datasets, [model], settings())
    with pytest.raises(ConfigError, match="at least one pass"):
        build_posterior([], model, settings())


def test_truths_are_the_data_model_against_the_nominal_one(pass_files):
    """Data simulated with EI x 1 sampled against a nominal EI x 1.25: the truth is 0.8."""
    ds = read_dataset(pass_files[0])
    model = dataset_model(ds)
    stiffer = dataclasses.replace(
        model,
        bridge=dataclasses.replace(
            model.bridge, EI_intact=tuple(1.25 * v for v in model.bridge.EI)
        ),
    )
    assert build_posterior(ds, model, settings(("EI", "k_s1"))).truths == {"EI": 1.0, "k_s1": 1.0}
    truths = build_posterior(ds, stiffer, settings(("EI", "k_s1"))).truths
    assert truths == pytest.approx({"EI": 0.8, "k_s1": 1.0}, rel=1e-14)
    two = build_posterior([ds, ds], [stiffer, stiffer], settings(("EI_2", "k_s1")))
    assert two.truths == pytest.approx({"EI_2": 0.8, "k_s1@1": 1.0, "k_s1@2": 1.0}, rel=1e-14)


@pytest.mark.slow
def test_checkpoint_fingerprint_holds_every_pass_file(pass_files, tmp_path):
    model = tmp_path / "model.toml"
    model.write_text(model_to_toml(load_model("paper2021", OVERRIDES)) + "\n" + GRID)
    ck = tmp_path / "ck.npz"
    common = ["--model", model, "--free", "EI", "--sampler", "grid", "--no-progress",
              "--checkpoint", ck]  # fmt: skip
    assert run(["sample", *pass_files, *common, "-o", tmp_path / "a.nc"])[0] == 0
    # The same passes in another order are other data: the resume is refused.
    swapped = run(["sample", *pass_files[::-1], *common, "--resume", "-o", tmp_path / "b.nc"])
    assert swapped[0] == 2 and "data_sha256" in swapped[2] and swapped[2].count("\n") == 1
    assert not (tmp_path / "b.nc").exists()
    again = run(["sample", *pass_files, *common, "--resume", "-o", tmp_path / "c.nc"])
    assert again[0] == 0, again[2]
    a, c = (xr.open_datatree(tmp_path / f"{n}.nc") for n in "ac")
    np.testing.assert_array_equal(a.posterior["EI"].values, c.posterior["EI"].values)


@pytest.mark.slow
def test_inference_data_names_the_passes(pass_files, tmp_path):
    """``[inference] data`` (paths relative to the model file) gives `sample` its passes:
    the same posterior as the files given on the command line; a missing file is named."""
    text = model_to_toml(load_model("paper2021", OVERRIDES))
    model = pass_files[0].parent / "campaign.toml"
    model.write_text(text + '\n[inference]\ndata = ["pass1.nc", "pass2.nc"]\n' + GRID)
    listed, given = tmp_path / "listed.nc", tmp_path / "given.nc"
    common = ["--free", "EI", "--sampler", "grid", "--no-progress"]
    code, _, err = run(["sample", "--model", model, *common, "-o", listed])
    assert code == 0, err
    assert run(["sample", *pass_files, "--model", model, *common, "-o", given])[0] == 0
    a, b = xr.open_datatree(listed), xr.open_datatree(given)
    assert a.attrs["passes"] == 2 and a.attrs["data_sha256"] == b.attrs["data_sha256"]
    np.testing.assert_array_equal(a.posterior["EI"].values, b.posterior["EI"].values)
    api = vb.sample(model=model, free=["EI"], sampler="grid", progress=False)
    np.testing.assert_array_equal(api.posterior["EI"].values, a.posterior["EI"].values)
    # A missing file: one line naming the model and the file, nothing written.
    bad = pass_files[0].parent / "bad.toml"
    bad.write_text(text + '\n[inference]\ndata = ["pass1.nc", "nowhere.nc"]\n')
    out = tmp_path / "never.nc"
    code, _, err = run(["sample", "--model", bad, *common, "-o", out])
    assert code == 2 and err.count("\n") == 1 and not out.exists()
    assert "bad.toml: [inference] data: nowhere.nc: no such file" in err
    code, _, err = run(["sample", *common, "-o", out])
    assert code == 2 and "give the DATA.nc files, or --model" in err and not out.exists()
    wrong = tmp_path / "wrong.toml"
    wrong.write_text(text + "\n[inference]\ndata = [1, 2]\n")
    with pytest.raises(ConfigError, match=r"\[inference\] data: a file name or a non-empty"):
        vb.sample(model=wrong)


@pytest.mark.slow
def test_noise_model_is_a_plugin_per_pass():
    """``noise_model = "channels"`` over two passes: each pass gets its own plug-in
    likelihood, its hyper-parameters the maximum of its own data's noise likelihood at the
    nominal parameters (not pass 1's for all), and the posterior sums them."""
    from vbi_bayes.likelihood.noise_hyper import PluginNoiseLikelihood

    # Short passes on a coarse time grid (the hyper-parameter search is the cost).
    base = load_model("paper2021", [*OVERRIDES, "scenario.dt=0.004",
                                    "measurement.channel_scales=[1.0, 2.0, 0.5, 1.5]"])  # fmt: skip
    plan = plan_campaign(base, uniform_passes(2, parse_speeds("10:14", 2)), seed=3)
    datasets = [simulate(p.model, warn=False).to_dataset() for p in plan]
    post = build_posterior(datasets, [p.model for p in plan], settings(noise_model="channels"))
    passes = post.likelihood.passes
    assert all(isinstance(lik, PluginNoiseLikelihood) for lik in passes)
    assert not np.allclose(passes[0].hyper, passes[1].hyper)
    # Each pass's own estimate fits its own data better than the other pass's estimate does
    # (the per-pass point; the estimate is Powell's, not an exact maximum: some combinations
    # of the channels' sds are weakly identified, see noise_hyper.estimate_noise).
    for own, other in ((passes[0], passes[1]), (passes[1], passes[0])):
        hl = own.hyper_likelihood
        mine, theirs = (hl(np.r_[1.0, h][None])[0] for h in (own.hyper, other.hyper))
        assert mine > theirs + 1.0
    theta = np.array([[0.999], [1.0], [1.002]])
    np.testing.assert_allclose(post.likelihood(theta),
                               passes[0](theta) + passes[1](theta), rtol=1e-13)  # fmt: skip
