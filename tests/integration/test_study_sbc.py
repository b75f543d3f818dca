"""Simulation-based calibration in studies (``study --truth prior``): the truths drawn from the
prior, the model at a true set, the rank statistic against an exact posterior, and a tiny
study with drawn truths end to end (file, resume, report); replicates of several passes.

The rank test uses a conjugate normal model (prior N(0, 1), one observation y ~ N(theta, s^2):
the posterior is N(y / (1 + s^2), s^2 / (1 + s^2)) exactly), a fake sampler that draws from it:
the ranks of truths drawn from the prior are then uniform, and the chi-square test at a fixed
seed rejects ranks computed against the nominal truth, or off by one.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest
import scipy.stats

from vbi_bayes.config import load_model
from vbi_bayes.errors import ConfigError
from vbi_bayes.identify.parameters import ParameterSpace, model_at, nominal_value
from vbi_bayes.posterior.settings import InferenceSettings
from vbi_bayes.study.design import StudyDesign, replicate_seeds
from vbi_bayes.study.execution import run_study
from vbi_bayes.study.replicate import RANK_DRAWS, rank_statistic, run_replicate
from vbi_bayes.study.report import rank_bins, rank_uniformity, write_study_report
from vbi_bayes.study.store import read_study, write_study

SHORT = ["scenario.dt=0.004", "scenario.duration=6.0"]


def _design(**kw) -> StudyDesign:
    m = load_model("paper2021", SHORT)
    settings = InferenceSettings.from_model(m)
    settings.priors.update({"EI": "uniform:0.7:1.3"})
    base = dict(levels=(0.001, 0.01), replicates=2, likelihoods=("iid",), grid_points=21,
                settings=settings, truth="prior")  # fmt: skip
    return StudyDesign(m, **{**base, **kw})


# ------------------------------------------------------------------ truths and the true model


def test_prior_truths_are_reproducible_inside_the_support_and_per_replicate():
    d = _design()
    draws = np.array([d.true_parameters(lv, r) for lv in (0.001, 0.01, 0.3) for r in range(40)])
    # EI from its --prior 0.7..1.3, rhoA from the default 0.5..1.5
    assert np.all((draws[:, 0] >= 0.7) & (draws[:, 0] <= 1.3))
    assert np.all((draws[:, 1] >= 0.5) & (draws[:, 1] <= 1.5))
    assert len(np.unique(draws[:, 0])) == len(draws)  # every replicate and level its own
    # uniform over the support: Kolmogorov-Smirnov at a fixed seed
    assert scipy.stats.kstest((draws[:, 1] - 0.5) / 1.0, "uniform").pvalue > 0.01
    # the same for a study with other levels, more replicates or another sampler seed stream
    other = _design(levels=(0.3, 0.001), replicates=7, grid_points=31)
    np.testing.assert_array_equal(other.true_parameters(0.001, 1), d.true_parameters(0.001, 1))
    assert not np.array_equal(_design(seed=1).true_parameters(0.001, 1),
                              d.true_parameters(0.001, 1))  # fmt: skip
    np.testing.assert_array_equal(_design(truth="nominal").true_parameters(0.01, 3), [1.0, 1.0])
    # the drawn truths enter the fingerprint (a nominal study's stays as it was)
    assert d.fingerprint()["truth"] == "prior"
    assert "truth" not in _design(truth="nominal").fingerprint()


def test_bad_truth_is_refused():
    with pytest.raises(ConfigError, match="study --truth: 'center'"):
        _design(truth="center")


def test_model_at_maps_a_set_as_the_parameter_space_does():
    m = load_model("paper2021")
    names, theta = ("EI_2", "rhoA", "k_s1", "c_u1"), np.array([0.8, 1.25, 1.1, 300.0])
    true = model_at(m, names, theta)
    phys = ParameterSpace(m, names).physical(theta)
    np.testing.assert_array_equal(true.bridge.EI, phys.EI[0])
    np.testing.assert_array_equal(true.bridge.rhoA, phys.rhoA[0])
    assert true.bridge.EI[1] == 0.8 * m.bridge.EI[1] and true.bridge.EI[0] == m.bridge.EI[0]
    assert true.vehicle.k_s1 == 1.1 * m.vehicle.k_s1 and true.vehicle.c_u1 == 300.0  # own unit
    assert nominal_value(true, "rhoA") / nominal_value(m, "rhoA") == 1.25
    with pytest.raises(ConfigError, match="EI_2=-0.1"):
        model_at(m, names, [-0.1, 1.0, 1.0, 0.0])


# ------------------------------------------------------------------ the rank statistic


def _conjugate_ranks(
    n_rep: int, seed: int, *, against_nominal: bool = False, width: float = 1.0
) -> np.ndarray:
    """Ranks of prior-drawn truths among exact posterior draws (4 chains x 250, the layout
    of a sampler's tree), by `rank_statistic`, for the conjugate normal model; width scales
    the posterior's sd (1: exact)."""
    rng = np.random.default_rng(seed)
    s2 = 0.5**2
    ranks = []
    for _ in range(n_rep):
        theta = rng.normal()
        y = theta + np.sqrt(s2) * rng.normal()
        mean, sd = y / (1 + s2), np.sqrt(s2 / (1 + s2))
        draws = mean + width * sd * rng.normal(size=(4, 250, 1))
        rank, L = rank_statistic(draws, [0.0 if against_nominal else theta])
        assert L == RANK_DRAWS
        ranks.append(int(rank[0]))
    return np.array(ranks)


def _chi2_p(ranks: np.ndarray, bins: int = 10) -> float:
    counts = np.histogram(ranks, bins=bins, range=(0, RANK_DRAWS + 1))[0]
    return float(scipy.stats.chisquare(counts).pvalue)


def test_ranks_of_an_exact_posterior_are_uniform_and_wrong_ranks_are_not():
    ranks = _conjugate_ranks(1000, seed=3)
    # 0..L, both ends reached: a rank counted from 1 (or with <= and a +1) would miss 0
    assert ranks.min() == 0 and ranks.max() == RANK_DRAWS
    assert _chi2_p(ranks) > 0.01
    # the same ranks through the report's normalisation and bins
    assert rank_uniformity((ranks + 0.5) / (RANK_DRAWS + 1), rank_bins(1000, RANK_DRAWS)) > 0.01
    # against the nominal truth (theta = 0, the prior's centre): far from uniform
    assert _chi2_p(_conjugate_ranks(1000, seed=3, against_nominal=True)) < 1e-6
    # a posterior half as wide as the exact one: the U of an overconfident posterior
    assert _chi2_p(_conjugate_ranks(1000, seed=3, width=0.5)) < 1e-6


def test_rank_statistic_thins_by_the_stride_and_spreads_the_draws():
    # chain c, draw t holds the value 1000 c + t: which draws were kept is readable
    draws = (1000.0 * np.arange(2)[:, None] + np.arange(50)[None, :])[..., None]
    rank, L = rank_statistic(draws, [1000.0], n_draws=99, stride=5)
    assert L == 20  # 2 chains x 10 kept draws: fewer than 99, all taken
    assert rank[0] == 10  # chain 0's kept draws (0, 5, .., 45) lie below 1000
    rank, L = rank_statistic(draws, [1000.0], n_draws=4, stride=1)
    assert L == 4 and rank[0] == 2  # evenly spread, step-major: both chains alike


def test_report_bins_divide_the_rank_values():
    assert rank_bins(50, 99) == 10 and rank_bins(100, 99) == 20 and rank_bins(3, 99) == 1


# ------------------------------------------------------------------ a tiny SBC study


@pytest.mark.slow
def test_prior_truth_study_file_resume_and_report(tmp_path):
    d = _design(levels=(0.001,), replicates=2)
    out = tmp_path / "study.nc"
    ds = run_study(d, out, workers=1, progress=False)
    truth = ds["truth"].values  # (level, replicate, parameter)
    assert truth.shape == (1, 2, 2)
    np.testing.assert_array_equal(truth[0, 1], d.true_parameters(0.001, 1))
    assert ds["truth"].attrs["drawn_from"] == "prior" and ds.attrs["truth"] == "prior"
    # the posterior is of the drawn truth's data: its median near it (0.001 % noise), not
    # near the nominal set
    med = ds["posterior_median"].values[0, :, 0]
    np.testing.assert_allclose(med, truth[0], atol=0.02)
    assert np.all(np.abs(truth[0, :, 1] - 1.0) > 0.2)  # rhoA at this seed: far from nominal
    # coverage against the replicate's own truth, from its own quantiles
    q = ds["posterior_quantile"].values[0, :, 0]  # (replicate, parameter, quantile)
    covers = (q[..., 0] <= truth[0]) & (truth[0] <= q[..., -1])
    np.testing.assert_array_equal(ds["posterior_covers_90"].values[0, :, 0], covers)
    ranks = ds["posterior_rank"].values[0, :, 0]
    assert np.all((ranks >= 0) & (ranks <= RANK_DRAWS))
    assert np.all(ds["posterior_rank_draws"].values == RANK_DRAWS)
    # the rank agrees with the posterior mass below the truth to the draws' resolution
    cdf = ds["posterior_truth_cdf"].values[0, :, 0]
    np.testing.assert_allclose(ranks / RANK_DRAWS, cdf, atol=0.2)
    # resume: a rerun computes nothing and gives the same file; a nominal rerun is refused
    again = run_study(d, out, workers=1, progress=False)
    np.testing.assert_array_equal(again["truth"].values, truth)
    np.testing.assert_array_equal(again["posterior_rank"].values, ds["posterior_rank"].values)
    with pytest.raises(ConfigError, match='truth = "prior", not its default'):
        run_study(dataclasses.replace(d, truth="nominal"), out, workers=1, progress=False)
    index = write_study_report(out, tmp_path / "report")
    assert (tmp_path / "report" / "ranks.png").stat().st_size > 0
    assert (tmp_path / "report" / "ranks_ecdf.png").exists()
    assert "ranks among L = 99" in index.read_text()
    assert read_study(out)["posterior_rank"].dims[-1] == "parameter"
    # a file of the format before (truth per parameter, no ranks) still gets its report
    old = read_study(out).drop_vars(["posterior_rank", "posterior_rank_draws"])
    old["truth"] = ("parameter", np.ones(2))
    write_study(old, tmp_path / "old.nc")
    write_study_report(tmp_path / "old.nc", tmp_path / "old")
    assert not (tmp_path / "old" / "ranks.png").exists()
    table = pd.read_csv(tmp_path / "old" / "summary.csv")
    assert table["rank_chi2_p"].isna().all() and table["z_sd"].notna().any()


# ------------------------------------------------------------------ several passes per replicate


def test_pass_models_are_a_campaign_at_8_to_14_m_s_with_own_noise_seeds():
    d = _design(passes=3)
    m = d.replicate_model(0.01, 1)
    seed = replicate_seeds(d.seed, 0.01, 1).noise
    truth = d.true_parameters(0.01, 1)
    data, ident = d.pass_models(d.data_model(m, truth), seed), d.pass_models(m, seed)
    assert [p.scenario.speed for p in data] == [8.0, 11.0, 14.0]
    assert len({p.measurement.seed for p in data}) == 3  # each pass its own noise
    # the identification's passes: the same speeds, durations and seeds, at the nominal bridge
    for a, b in zip(data, ident, strict=True):
        assert (a.scenario, a.measurement, a.road) == (b.scenario, b.measurement, b.road)
        assert a.bridge.EI[0] == truth[0] * b.bridge.EI[0] and b.bridge.EI == m.bridge.EI
    # distance kept: every pass covers the model's stretch of road
    dist = m.scenario.speed * m.scenario.duration
    np.testing.assert_allclose([p.scenario.speed * p.scenario.duration for p in data], dist)
    assert d.fingerprint()["passes"] == 3 and "passes" not in _design().fingerprint()
    assert d.pass_models(m, seed) != [m] and _design().pass_models(m, seed) == [m]
    with pytest.raises(ConfigError, match="study --passes: an integer >= 1, got 0"):
        _design(passes=0)
    with pytest.raises(ConfigError, match="free vehicle parameter k_s1"):
        _design(passes=2, free=("EI", "k_s1"))


@pytest.mark.slow
def test_a_two_pass_replicate_identifies_the_drawn_truth():
    d = _design(levels=(0.001,), passes=2)
    res = run_replicate(d, 0.001, 0)
    truth = np.array(res["truth"])
    post = res["posterior"]["iid"]
    assert res["passes"] == 2 and post["verdict"] == "converged"
    np.testing.assert_allclose(post["median"], truth, atol=0.02)
    assert all(0 <= r <= RANK_DRAWS for r in post["rank"]) and post["rank_draws"] == RANK_DRAWS
