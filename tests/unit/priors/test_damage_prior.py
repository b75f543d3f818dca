"""The "mostly intact" damage prior and the damage map of posterior draws."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.integrate
import scipy.stats

from vbi_bayes.config import load_model
from vbi_bayes.errors import ConfigError, DataError
from vbi_bayes.posterior.damage_map import (
    change_between,
    damage_probability,
    detection_rates,
    reductions,
    summarize_damage,
    true_reductions,
)
from vbi_bayes.priors.damage import MostlyIntact
from vbi_bayes.priors.prior_set import PriorSet

PRIOR = MostlyIntact(weight=0.1, sigma=0.01, max_reduction=0.5, upper=1.2)


def pdf(h):
    return float(np.exp(PRIOR.logpdf(h)))


def test_prior_is_a_normalised_mixture_with_a_closed_form_cdf():
    total = sum(scipy.integrate.quad(pdf, a, b, points=[1.0], epsabs=1e-13)[0]
                for a, b in ((0.5, 1.0), (1.0, 1.2)))  # fmt: skip
    assert total == pytest.approx(1.0, abs=1e-9)
    for h in (0.6, 0.9, 0.95, 0.99, 1.0, 1.01, 1.1):
        pieces = [(0.5, min(h, 1.0))] + ([(1.0, h)] if h > 1.0 else [])
        numeric = sum(scipy.integrate.quad(pdf, a, b, epsabs=1e-13)[0] for a, b in pieces)
        assert PRIOR.cdf(h) == pytest.approx(numeric, abs=1e-9)
    # The prior probability of a reduction beyond 5 %: the slab's 0.45 / 0.5 of its weight,
    # plus the intact normal's 5-sigma tail.
    expected = 0.1 * 0.9 + 0.9 * scipy.stats.norm.cdf(-5) / (1 - 2 * scipy.stats.norm.cdf(-50))
    assert PRIOR.damage_probability(0.05) == pytest.approx(expected, rel=1e-9)
    assert PRIOR.logpdf(0.49) == -np.inf and PRIOR.logpdf(1.21) == -np.inf


def test_prior_samples_follow_its_cdf():
    draws = PRIOR.sample(np.random.default_rng(1), 20000)
    assert scipy.stats.kstest(draws, PRIOR.cdf).pvalue > 0.01
    assert np.mean(draws < 0.95) == pytest.approx(PRIOR.damage_probability(), abs=0.006)


def test_prior_works_as_a_prior_set_member():
    priors = PriorSet({"EI_1": PRIOR, "EI_2": PRIOR})
    theta = np.array([[1.0, 0.8], [0.4, 1.0]])
    np.testing.assert_allclose(priors.logpdf(theta)[0], PRIOR.logpdf(1.0) + PRIOR.logpdf(0.8))
    assert priors.logpdf(theta)[1] == -np.inf
    assert priors.sample(np.random.default_rng(0), 5).shape == (5, 2)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(weight=1.0, sigma=0.01, max_reduction=0.5, upper=1.2), "weight must be in"),
        (dict(weight=0.1, sigma=0.0, max_reduction=0.5, upper=1.2), "sigma must be > 0"),
        (dict(weight=0.1, sigma=0.01, max_reduction=1.0, upper=1.2), "max_reduction"),
        (dict(weight=0.1, sigma=0.01, max_reduction=0.5, upper=1.0), "upper must be > 1"),
    ],
)
def test_prior_rejects_bad_parameters(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        MostlyIntact(**kwargs)


def test_damage_probability_and_summary_from_draws():
    draws = np.array([[0.90, 1.00], [0.96, 1.01], [0.94, 0.99], [1.00, 0.94]])
    np.testing.assert_array_equal(damage_probability(draws, 0.05), [0.5, 0.25])
    # Physical EI with the reference in the same units gives the same probabilities.
    np.testing.assert_array_equal(damage_probability(draws * 2e11, 0.05, 2e11), [0.5, 0.25])
    rng = np.random.default_rng(0)
    post = np.column_stack([rng.normal(0.8, 0.01, 4000), rng.normal(1.0, 0.01, 4000)])
    s = summarize_damage(post, d=0.05, interval=0.9)
    assert s.probability[0] == 1.0 and s.probability[1] == 0.0
    np.testing.assert_allclose(s.mean, [0.2, 0.0], atol=1e-3)
    half = 1.6449 * 0.01
    np.testing.assert_allclose(s.upper - s.lower, [2 * half, 2 * half], rtol=0.05)
    np.testing.assert_array_equal(s.covers([0.2, 0.0]), [True, True])
    np.testing.assert_array_equal(s.covers([0.1, 0.0]), [False, True])
    np.testing.assert_allclose(reductions(post[:3], 1.0), 1.0 - post[:3])


def test_true_reductions_of_the_damage_example():
    delta = true_reductions(load_model("damage_example").bridge)
    expected = np.zeros(60)
    expected[13:17] = 0.2  # 6.5..8.5 m at h = 0.5 m
    expected[29:31] = 0.1  # 14.5..15.5 m
    np.testing.assert_allclose(delta, expected, atol=1e-15)


def test_detection_and_false_alarm_rates():
    truth = np.array([0.2, 0.2, 0.0, 0.0, 0.03])
    assert detection_rates(np.array([0.95, 0.5, 0.1, 0.3, 0.19]), truth) == (0.5, 1 / 3)
    detected, false = detection_rates(np.array([0.1, 0.3]), np.zeros(2))
    assert math.isnan(detected) and false == 0.5


def test_change_between_two_campaigns():
    """Independent Gaussian posteriors: the ratio's P(< 0.95) against its normal approximation
    (sd of the ratio sqrt(0.01^2 (1 + r^2)) to first order)."""
    rng = np.random.default_rng(2)
    baseline = rng.normal(1.0, 0.01, (40000, 2))
    current = np.column_stack([rng.normal(0.96, 0.01, 40000), rng.normal(1.0, 0.01, 40000)])
    s = change_between(baseline, current, d=0.05, rng=np.random.default_rng(3))
    expected = [
        scipy.stats.norm.cdf((0.95 - r) / (0.01 * math.sqrt(1 + r**2))) for r in (0.96, 1.0)
    ]
    np.testing.assert_allclose(s.probability, expected, atol=0.01)
    np.testing.assert_allclose(s.mean, [0.04, 0.0], atol=1e-3)
    with pytest.raises(DataError, match="same elements"):
        change_between(baseline, current[:, :1])


def test_damage_spec_is_registered_with_a_monotone_ppf_inverting_the_cdf():
    from vbi_bayes.priors.registry import prior_from_spec

    assert prior_from_spec("EI_3", "damage:0.1:0.01:0.5:1.2") == PRIOR
    table = {"dist": "damage", "weight": 0.1, "sigma": 0.01, "max_reduction": 0.5, "upper": 1.2}
    assert prior_from_spec("EI_3", table) == PRIOR
    assert PriorSet({"EI_3": PRIOR}).to_spec() == {"EI_3": table}
    with pytest.raises(ConfigError, match="'EI_3'.*damage: weight must be in"):
        prior_from_spec("EI_3", "damage:1.5:0.01:0.5:1.2")
    u = np.linspace(0.0, 1.0, 2001)
    h = PRIOR.ppf(u)
    # u = 1 lands where the cdf reaches 1.0 in floating point (20 sigma short of `upper`).
    assert np.all(np.diff(h) >= 0) and h[0] == 0.5 and 1.0 < h[-1] <= 1.2
    np.testing.assert_allclose(PRIOR.cdf(h), u, atol=1e-12)
    # The quantile of the prior's damage probability is the threshold itself.
    assert PRIOR.ppf(PRIOR.damage_probability(0.05)) == pytest.approx(0.95, abs=1e-12)
    assert np.isnan(PRIOR.ppf(1.5))


@pytest.mark.parametrize("spec", ["damage:0.3:0.05:0.5:1.5", "damage:0.01:0.002:0.9:1.1",
                                  "damage:0.5:0.2:0.3:2.0"])  # fmt: skip
def test_ppf_inverts_the_cdf_for_wide_and_narrow_spikes(spec):
    from vbi_bayes.priors.registry import prior_from_spec

    prior = prior_from_spec("EI_1", spec)
    u = np.linspace(0.0, 1.0, 20001)
    h = prior.ppf(u)
    assert np.all(np.diff(h) >= 0)
    np.testing.assert_allclose(prior.cdf(h), u, atol=1e-12)


@pytest.mark.slow
def test_dynesty_samples_the_damage_prior_through_its_ppf():
    """Nested sampling maps unit-cube points through the ppf: prior x a Gaussian likelihood
    at h = 0.93 (sd 0.02), where the spike at 1 and the slab compete, must give the evidence
    and P(reduced) of quadrature."""
    from vbi_bayes.samplers import SAMPLERS
    from vbi_bayes.samplers.base import Target

    mu, sd = 0.93, 0.02

    def log_likelihood(x):
        return -0.5 * ((x[:, 0] - mu) / sd) ** 2 - math.log(math.sqrt(2 * math.pi) * sd)

    def weighted(h, power=0):
        return pdf(h) * math.exp(log_likelihood(np.array([[h]]))[0]) * h**power

    z = scipy.integrate.quad(weighted, 0.5, 1.2, points=[0.93, 1.0], limit=200)[0]
    p_reduced = scipy.integrate.quad(weighted, 0.5, 0.95, limit=200)[0] / z
    assert 0.2 < p_reduced < 0.8  # a test that can fail either way
    dyn = SAMPLERS["dynesty"]
    result = dyn.run(Target(log_likelihood, PriorSet({"EI_2": PRIOR}), {"data": "damage"}),
                     dyn.settings({"nlive": 300}), seed=3, progress=False)  # fmt: skip
    facts = result.facts
    assert abs(facts["log_z"] - math.log(z)) < 3 * facts["log_z_err"]
    draws = result.draws[0][:, 0]
    assert np.mean(draws < 0.95) == pytest.approx(p_reduced, abs=0.03)
    assert draws.mean() == pytest.approx(
        scipy.integrate.quad(lambda h: weighted(h, 1), 0.5, 1.2, points=[0.93, 1.0])[0] / z,
        abs=4 * sd / math.sqrt(facts["ess_kish"][0]),
    )
