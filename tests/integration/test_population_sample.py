"""Passes of vehicles that differ, tied by a population prior, from the model file and the
command line: ``[inference] population``, ``vbi-bayes sample --population`` (issue 20 item 4;
the prior itself: tests/unit/priors/test_hierarchical.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.stats
import xarray as xr
from test_io_cli import run

from vbi_bayes.api import inference_settings
from vbi_bayes.campaign import PassSpec, parse_speeds, plan_campaign
from vbi_bayes.config import load_model, model_to_toml
from vbi_bayes.io import read_dataset, write_dataset
from vbi_bayes.likelihood.multipass import HyperColumns
from vbi_bayes.posterior.build import build_posterior
from vbi_bayes.priors.distributions import LogUniform, Uniform
from vbi_bayes.priors.hierarchical import HierarchicalPriorSet
from vbi_bayes.simulation import simulate

#: Three short passes (the front axle on the bridge from t = 2 s), as test_multipass_sample.
OVERRIDES = ["measurement.noise_percent=0.01", "scenario.duration=5.0"]
#: Each pass's own vehicle: its k_s1 multiplier of the nominal (paper) vehicle's (the
#: sampled test frees k_s1 alone, per pass, for speed).
FACTORS = (1.05, 0.95, 1.0)


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    """Three passes (10, 12, 14 m/s) of three vehicles, one road; the nominal model file."""
    folder = tmp_path_factory.mktemp("population")
    nominal = load_model("paper2021", OVERRIDES)
    v = nominal.vehicle
    specs = [PassSpec(speed=s, overrides=(f"vehicle.k_s1={v.k_s1 * a!r}",))
             for s, a in zip(parse_speeds("10:14", 3), FACTORS, strict=True)]  # fmt: skip
    paths = []
    for k, p in enumerate(plan_campaign(nominal, specs, seed=3), 1):
        paths.append(folder / f"pass_{k}.nc")
        write_dataset(simulate(p.model, warn=False).to_dataset(), paths[-1])
    model = folder / "nominal.toml"
    model.write_text(model_to_toml(nominal))
    return paths, model


def test_the_model_file_population_is_the_prior_built_by_hand(campaign):
    paths, model_file = campaign
    model = load_model(model_file)
    st = inference_settings(model, free=["EI", "k_s1", "m_s"], population="k_s1,m_s",
                            priors={"k_s1": "uniform:0.7:1.3", "k_s1.median": "uniform:0.8:1.2",
                                    "m_s.spread": "loguniform:0.01:0.2"})  # fmt: skip
    post = build_posterior([read_dataset(p) for p in paths], model, st)
    members = [f"{n}@{k}" for k in (1, 2, 3) for n in ("k_s1", "m_s")]
    hyper = ["k_s1.median", "k_s1.spread", "m_s.median", "m_s.spread"]
    assert post.names == ("EI", *members, *hyper)
    assert isinstance(post.likelihood, HyperColumns) and post.likelihood.names == post.names
    by_hand = HierarchicalPriorSet(
        {"EI": Uniform(0.5, 1.5),
         **{m: Uniform(0.7, 1.3) if m.startswith("k_s1") else Uniform(0.5, 1.5) for m in members},
         "k_s1.median": Uniform(0.8, 1.2), "k_s1.spread": LogUniform(0.005, 0.5),
         "m_s.median": Uniform(0.7, 1.3), "m_s.spread": LogUniform(0.01, 0.2)},
        {"k_s1": members[0::2], "m_s": members[1::2]},
    )  # fmt: skip
    rng = np.random.default_rng(1)
    theta = by_hand.sample(rng, 200)
    np.testing.assert_allclose(post.priors.logpdf(theta), by_hand.logpdf(theta), rtol=1e-12)
    assert np.all(np.isfinite(by_hand.logpdf(theta)))
    # and against scipy, one row: the log-normal populations truncated to their boxes
    t = dict(zip(post.names, theta[0], strict=True))
    ref = -np.log(0.4) - np.log(t["k_s1.spread"] * np.log(100.0))  # k_s1's hyper-priors
    ref += -np.log(0.6) - np.log(t["m_s.spread"] * np.log(20.0))  # m_s's
    for name, (lo, hi) in (("k_s1", (0.7, 1.3)), ("m_s", (0.5, 1.5))):
        mu, s = np.log(t[f"{name}.median"]), t[f"{name}.spread"]
        x = np.log([t[f"{name}@{k}"] for k in (1, 2, 3)])
        a, b = (np.log(lo) - mu) / s, (np.log(hi) - mu) / s
        ref += np.sum(scipy.stats.truncnorm.logpdf(x, a, b, loc=mu, scale=s) - x)
    assert post.priors.logpdf(theta[:1])[0] == pytest.approx(ref, rel=1e-12)
    # the likelihood ignores the hyper-parameters: the passes' own columns only
    np.testing.assert_array_equal(
        post.likelihood(theta[:3]), post.likelihood.likelihood(theta[:3, : len(members) + 1])
    )


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--free", "EI,k_s1", "--population", "EI"],
         "population: 'EI' is not a vehicle parameter (free per pass: k_s1)"),
        (["--free", "EI,k_s1", "--population", "m_s"], "population: 'm_s' is not free"),
        (["--free", "EI,k_s1", "--population", "k_s1", "--prior", "k_s1.median=beta:2:2"],
         "--prior k_s1.median=beta:2:2:"),
        (["--free", "EI,k_s1", "--population", "k_s1", "--prior", "k_s1.mean=uniform:0.8:1.2"],
         "'k_s1.mean': a population has the hyper-parameters k_s1.median and k_s1.spread"),
        (["--free", "EI,k_s1", "--population", "k_s1", "--prior", "k_s1=normal:1:0.1"],
         "population: k_s1: its members' prior must be uniform"),
        (["--free", "EI,k_s1", "--population", "k_s1", "--sampler", "dynesty"],
         "sampler dynesty: a hierarchical (population) prior has no prior transform"),
    ],
)  # fmt: skip
def test_cli_refuses_bad_population_input_in_one_line(campaign, tmp_path, argv, message):
    paths, model = campaign
    out = tmp_path / "post.nc"
    code, _, err = run(["sample", *paths, "--model", model, *argv, "--no-progress", "-o", out])
    assert code == 2 and message in err and err.count("\n") == 1, err
    assert not out.exists()


def test_cli_refuses_a_population_of_one_pass(campaign, tmp_path):
    paths, model = campaign
    out = tmp_path / "post.nc"
    code, _, err = run(["sample", paths[0], "--model", model, "--free", "EI,k_s1",
                        "--population", "k_s1", "-o", out])  # fmt: skip
    assert code == 2 and err.count("\n") == 1, err
    assert "population = ['k_s1']: needs two or more passes (got one dataset" in err


def test_a_model_file_population_error_names_the_file(campaign, tmp_path):
    paths, model = campaign
    bad = tmp_path / "bad.toml"
    bad.write_text(model.read_text() + '\n[inference]\nfree = ["EI"]\npopulation = ["k_s1"]\n')
    code, _, err = run(["sample", *paths, "--model", bad, "-o", tmp_path / "p.nc"])
    assert code == 2 and f"{bad}: [inference] population: 'k_s1' is not free" in err, err


@pytest.mark.slow
def test_cli_samples_a_population_into_the_posterior_file_and_the_report(campaign, tmp_path):
    """`sample` with the model file's population (k_s1 per pass, EI shared) and emcee: the
    members and the hyper-parameters are the posterior's variables; each pass's k_s1 is
    found (0.01 % noise: to about 1e-4); the report renders with the dotted and @ names."""
    paths, model = campaign
    text = model.read_text() + (
        '\n[inference]\nfree = ["EI", "k_s1"]\npopulation = ["k_s1"]\nsampler = "emcee"\n'
        '[inference.priors]\n"k_s1.median" = "uniform:0.8:1.2"\n'
        "[inference.emcee]\nnwalkers = 16\nmax_steps = 300\nmin_steps = 300\n"
        "n_ensembles = 2\n"
    )
    model_file = tmp_path / "population.toml"
    model_file.write_text(text)
    out = tmp_path / "post.nc"
    code, _, err = run(["sample", *paths, "--model", model_file, "--no-progress", "-o", out])
    assert code == 0, err
    tree = xr.open_datatree(out)
    names = ["EI", "k_s1@1", "k_s1@2", "k_s1@3", "k_s1.median", "k_s1.spread"]
    assert list(tree.posterior.data_vars) == names
    assert json.loads(tree.attrs["population"]) == {"k_s1": names[1:4]}
    assert tree.attrs["sampler"] == "emcee"
    assert json.loads(tree.attrs["priors"])["k_s1.median"] == {"dist": "uniform", "lower": 0.8,
                                                              "upper": 1.2}  # fmt: skip
    post = tree.posterior
    for k, a in enumerate(FACTORS, 1):
        assert float(post[f"k_s1@{k}"].mean()) == pytest.approx(a, abs=2e-3)
    median = post["k_s1.median"].values.ravel()
    assert 0.8 <= median.min() and median.max() <= 1.2  # inside its hyper-prior
    assert abs(float(post["EI"].mean()) - 1.0) < 0.01
    report = tmp_path / "report"
    code, _, err = run(["report", out, "-o", report])
    assert code == 0, err
    html = (report / "index.html").read_text()
    for figure in ("corner.png", "trace.png", "marginals.png"):
        assert f'src="{figure}"' in html and (report / figure).stat().st_size > 0
    assert "k_s1.median" in (report / "summary.md").read_text()
