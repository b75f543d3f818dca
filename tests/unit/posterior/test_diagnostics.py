"""Diagnostics on synthetic chains whose properties are known."""

import json

import numpy as np
import pytest
from posterior_fixtures import ar1_draws, make_posterior_tree

from vbi_bayes.errors import DataError
from vbi_bayes.posterior.diagnostics import (
    Thresholds,
    diagnostic_warnings,
    pooled_chains,
    posterior_correlation,
    summarize,
)


@pytest.fixture(scope="module")
def iid_tree():
    rng = np.random.default_rng(1)
    draws = {
        "k_bridge": ar1_draws(rng, 32, 1000, 0.0, loc=1.0, scale=0.05),
        "sigma": ar1_draws(rng, 32, 1000, 0.0, loc=0.2, scale=0.01),
    }
    return make_posterior_tree(draws, nwalkers=32, truths={"k_bridge": 1.0})


def test_iid_draws_summary_matches_numpy(iid_tree):
    summary = summarize(iid_tree, ci_prob=0.9)
    for name in ("k_bridge", "sigma"):
        flat = iid_tree["posterior"][name].values.ravel()
        row = summary.loc[name]
        np.testing.assert_allclose(row["mean"], flat.mean(), rtol=1e-12)
        np.testing.assert_allclose(row["sd"], flat.std(ddof=1), rtol=1e-12)
        np.testing.assert_allclose(
            [row["ci90_lb"], row["ci90_ub"]], np.quantile(flat, [0.05, 0.95]), rtol=1e-12
        )
        assert abs(row["r_hat"] - 1.0) < 0.01
        assert 0.8 * flat.size < row["ess_bulk"] < 1.2 * flat.size
        assert 0.8 * flat.size < row["ess_tail"] < 1.2 * flat.size
        np.testing.assert_allclose(row["mcse_mean"], flat.std() / np.sqrt(flat.size), rtol=0.2)
    assert (summary["rhat_basis"] == "walkers").all()
    assert summary.attrs["rhat_basis"] == "walkers"
    assert summary.loc["k_bridge", "truth"] == 1.0
    assert summary.loc["k_bridge", "truth_in_ci"]
    assert summary["truth_in_ci"].isna()["sigma"]
    np.testing.assert_allclose(summary["acceptance"], 0.3)
    np.testing.assert_allclose(summary["chain_over_tau"], 100_000)
    assert diagnostic_warnings(summary, posterior_correlation(iid_tree)) == []


def test_interval_columns_follow_ci_prob(iid_tree):
    summary = summarize(iid_tree, ci_prob=0.95)
    assert {"ci95_lb", "ci95_ub"} <= set(summary.columns)
    with pytest.raises(DataError, match="ci_prob"):
        summarize(iid_tree, ci_prob=1.5)


def test_no_truth_columns_without_truths():
    rng = np.random.default_rng(2)
    tree = make_posterior_tree({"k": ar1_draws(rng, 8, 200, 0.0)}, nwalkers=8)
    assert "truth" not in summarize(tree).columns


def test_pooled_chains_layout():
    # chain = ensemble * nwalkers + walker; values encode (walker, draw) as 10 * chain + draw.
    values = 10.0 * np.arange(4)[:, None] + np.arange(3)[None, :]
    interleaved = pooled_chains(values, 2, 2, interleave=True)
    sequential = pooled_chains(values, 2, 2, interleave=False)
    np.testing.assert_array_equal(interleaved[1], [20, 30, 21, 31, 22, 32])
    np.testing.assert_array_equal(sequential[1], [20, 21, 22, 30, 31, 32])
    assert pooled_chains(values, 1, 4, interleave=True) is values


def test_ensembles_stuck_at_different_means_are_flagged():
    rng = np.random.default_rng(3)
    nwalkers = 16
    loc = np.repeat([1.0, 1.2], nwalkers)  # ensemble 0 near 1.0, ensemble 1 near 1.2
    draws = {"k_bridge": ar1_draws(rng, 2 * nwalkers, 500, 0.5, loc=loc, scale=0.03)}
    tree = make_posterior_tree(draws, nwalkers=nwalkers, n_ensembles=2)
    summary = summarize(tree)
    assert summary.loc["k_bridge", "rhat_basis"] == "ensembles"
    assert summary.loc["k_bridge", "r_hat"] > 1.5
    warnings = diagnostic_warnings(summary)
    assert any(w.startswith("k_bridge: R-hat") and "ensembles" in w for w in warnings)


@pytest.mark.parametrize("n_ensembles", [1, 2])
def test_ar1_ess_matches_analytic(n_ensembles):
    rng = np.random.default_rng(4)
    rho, nwalkers, n_draws = 0.9, 32, 4000
    draws = {"k": ar1_draws(rng, n_ensembles * nwalkers, n_draws, rho)}
    tree = make_posterior_tree(draws, nwalkers=nwalkers, n_ensembles=n_ensembles)
    row = summarize(tree).loc["k"]
    n = n_ensembles * nwalkers * n_draws
    analytic = n * (1 - rho) / (1 + rho)
    assert row["ess_bulk"] == pytest.approx(analytic, rel=0.2)
    assert row["mcse_mean"] == pytest.approx(1 / np.sqrt(analytic), rel=0.2)
    assert abs(row["r_hat"] - 1) < 0.01


def test_ridge_warning_names_the_pair():
    rng = np.random.default_rng(5)
    k_bridge = ar1_draws(rng, 16, 400, 0.0, loc=1.0, scale=0.05)
    draws = {
        "k_bridge": k_bridge,
        "mass": k_bridge + 0.005 * rng.standard_normal(k_bridge.shape),
        "sigma": ar1_draws(rng, 16, 400, 0.0, loc=0.2, scale=0.01),
    }
    tree = make_posterior_tree(draws, nwalkers=16)
    correlation = posterior_correlation(tree)
    assert correlation.loc["k_bridge", "mass"] > 0.95
    np.testing.assert_allclose(np.diag(correlation), 1.0)
    ridges = [w for w in diagnostic_warnings(summarize(tree), correlation) if "ridge" in w]
    assert len(ridges) == 1
    assert "k_bridge and mass" in ridges[0] and "identify" in ridges[0]


def test_run_level_and_threshold_warnings():
    rng = np.random.default_rng(6)
    acceptance = np.full(16, 0.3)
    acceptance[3] = 0.01
    tree = make_posterior_tree(
        {"k": ar1_draws(rng, 16, 200, 0.0)},
        nwalkers=16,
        tau={"k": 100.0},
        steps=[2000],
        acceptance=acceptance,
        converged=False,
    )
    summary = summarize(tree)
    warnings = diagnostic_warnings(summary)
    text = "\n".join(warnings)
    assert "k: the chain is only 20.0 autocorrelation times long" in text
    assert "not converged" in text
    assert "1 of 16 walkers" in text and "chain 3" in text
    assert not any("ESS" in w for w in warnings)
    strict = diagnostic_warnings(summary, thresholds=Thresholds(min_ess=1e6, acceptance=(0.5, 1)))
    assert "k: bulk ESS" in "\n".join(strict) and "k: tail ESS" in "\n".join(strict)
    assert any("mean acceptance fraction 0.282" in w for w in strict)


def test_bad_trees_raise_data_error():
    rng = np.random.default_rng(7)
    draws = {"k": ar1_draws(rng, 8, 50, 0.0)}
    with pytest.raises(DataError, match="group 'prior'"):
        summarize(make_posterior_tree(draws, nwalkers=8, drop_groups=("prior",)))
    with pytest.raises(DataError, match="nwalkers . n_ensembles"):
        summarize(make_posterior_tree(draws, nwalkers=4))
    tree = make_posterior_tree(draws, nwalkers=8)
    tree.attrs["free_parameters"] = json.dumps(["k", "mass"])
    with pytest.raises(DataError, match="'mass'"):
        summarize(tree)
    tree.attrs["free_parameters"] = "[k"
    with pytest.raises(DataError, match="'free_parameters' is not valid JSON"):
        summarize(tree)
