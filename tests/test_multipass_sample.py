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
from vbi_bayes.inference.posterior import InferenceSettings, build_posterior
from vbi_bayes.io import dataset_model, read_dataset, write_dataset
from vbi_bayes.simulate import simulate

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


def test_a_list_of_one_pass_is_the_single_dataset_posterior(pass_files):
    ds = read_dataset(pass_files[0])
    options = dict(free=["EI"], engine="grid", seed=2, progress=False)
    one = vb.sample(ds, **options)
    listed = vb.sample([ds], **options)
    np.testing.assert_array_equal(listed.posterior["EI"].values, one.posterior["EI"].values)
    assert listed.attrs["data_sha256"] == one.attrs["data_sha256"]
    assert "passes" not in listed.attrs


def test_cli_samples_two_passes_into_one_posterior(pass_files, tmp_path):
    model = tmp_path / "model.toml"
    text = model_to_toml(load_model("paper2021", OVERRIDES))
    model.write_text(text + "\n" + GRID)
    out = tmp_path / "post.nc"
    code, _, err = run(["sample", *pass_files, "--model", model, "--free", "EI",
                        "--engine", "grid", "--no-progress", "-o", out])  # fmt: skip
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
                        "--engine", "grid", "--no-progress", "-o", one])  # fmt: skip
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
    code, stdout, err = run(["sample", pass_files[0], other, "--free", "EI", "--engine", "grid",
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


def test_checkpoint_fingerprint_holds_every_pass_file(pass_files, tmp_path):
    model = tmp_path / "model.toml"
    model.write_text(model_to_toml(load_model("paper2021", OVERRIDES)) + "\n" + GRID)
    ck = tmp_path / "ck.npz"
    common = ["--model", model, "--free", "EI", "--engine", "grid", "--no-progress",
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
