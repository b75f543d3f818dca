"""The population (hierarchical) prior of per-pass vehicle parameters."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.integrate
import scipy.stats

from vbi_bayes.errors import ConfigError
from vbi_bayes.priors.distributions import LogUniform, Normal, Uniform
from vbi_bayes.priors.hierarchical import HierarchicalPriorSet, population_names

MEMBERS = ("k_s1@1", "k_s1@2", "k_s1@3")


def prior_set(members=MEMBERS, member_prior=None):
    priors = {"EI": Normal(1.0, 0.1)}
    priors.update({m: member_prior or Uniform(0.5, 1.5) for m in members})
    median, spread = population_names("k_s1")
    priors[median] = Uniform(0.7, 1.3)
    priors[spread] = LogUniform(0.01, 0.5)
    return HierarchicalPriorSet(priors, {"k_s1": members})


def test_log_density_is_the_truncated_log_normal_times_the_hyper_priors():
    ps = prior_set()
    assert ps.names == ("EI", *MEMBERS, "k_s1.median", "k_s1.spread")
    rng = np.random.default_rng(0)
    theta = np.column_stack([rng.normal(1, 0.1, 6), rng.uniform(0.6, 1.4, (6, 3)),
                             rng.uniform(0.8, 1.2, 6), rng.uniform(0.02, 0.3, 6)])  # fmt: skip
    ref = scipy.stats.norm(1, 0.1).logpdf(theta[:, 0])
    ref += -np.log(1.0)  # the members' flat prior: 1 / (1.5 - 0.5)
    ref += -np.log(0.6) - np.log(theta[:, 5]) - np.log(np.log(0.5 / 0.01))  # hyper-priors
    for j in range(1, 4):  # log m ~ N(log median, spread) truncated to [log 0.5, log 1.5]
        mu, s = np.log(theta[:, 4]), theta[:, 5]
        a, b = (np.log(0.5) - mu) / s, (np.log(1.5) - mu) / s
        x = np.log(theta[:, j])
        ref += scipy.stats.truncnorm.logpdf(x, a, b, loc=mu, scale=s) - x
    np.testing.assert_allclose(ps.logpdf(theta), ref, rtol=1e-12)
    outside = theta[:1].copy()
    outside[0, 2] = 1.6  # a member outside the box
    assert ps.logpdf(outside)[0] == -np.inf


def test_members_density_is_normalised_over_the_box():
    """One member, near the box's edge (median 0.6, spread 0.2: 18 % of the untruncated
    log-normal lies below 0.5): the density integrates to 1."""
    priors = {"k_s1@1": Uniform(0.5, 1.5), "k_s1.median": Uniform(0.5, 1.5),
              "k_s1.spread": Uniform(0.01, 0.5)}  # fmt: skip
    ps = HierarchicalPriorSet(priors, {"k_s1": ["k_s1@1"]})
    pop = ps.populations[0]

    def density(m):
        return float(np.exp(pop.logpdf(np.array([[m]]), np.array([0.6]), np.array([0.2]))[0]))

    total, _ = scipy.integrate.quad(density, 0.5, 1.5, points=[0.6], epsabs=1e-12)
    assert total == pytest.approx(1.0, abs=1e-9)


def test_ancestral_draws_follow_the_population():
    """Hyper-priors narrow around median 1.05, spread 0.08: the members' draws have the
    truncated log-normal's mean and sd of log m (20,000 draws each)."""
    priors = {
        **{m: Uniform(0.5, 1.5) for m in MEMBERS},
        "k_s1.median": Uniform(1.0499, 1.0501),
        "k_s1.spread": Uniform(0.0799, 0.0801),
    }
    ps = HierarchicalPriorSet(priors, {"k_s1": MEMBERS})
    draws = ps.sample(np.random.default_rng(3), 20000)
    logs = np.log(draws[:, :3])
    assert np.all((draws[:, :3] >= 0.5) & (draws[:, :3] <= 1.5))
    # truncation at log 0.5, log 1.5 is 9 and 4 sds away: the plain normal's moments
    np.testing.assert_allclose(logs.mean(axis=0), np.log(1.05), atol=4 * 0.08 / np.sqrt(2e4))
    np.testing.assert_allclose(logs.std(axis=0), 0.08, rtol=0.02)
    assert abs(np.corrcoef(logs[:, 0], logs[:, 1])[0, 1]) < 0.03  # hyper-parameters held


def test_bad_populations_are_one_line_errors():
    with pytest.raises(ConfigError, match=r"population of k_s1: no column 'k_s1@4'"):
        HierarchicalPriorSet(dict(prior_set()), {"k_s1": [*MEMBERS, "k_s1@4"]})
    with pytest.raises(ConfigError, match="need one flat prior"):
        prior_set(member_prior=Normal(1.0, 0.1))
    with pytest.raises(ConfigError, match="no prior transform"):
        prior_set().ppf(np.full((1, 6), 0.5))


def test_population_prior_of_multipass_columns():
    from vbi_bayes.priors.hierarchical import population_prior

    names = ("EI", "rhoA", "k_s1@1", "m_s@1", "k_s1@2", "m_s@2")
    ps = population_prior(names, ["k_s1", "m_s"], {"EI": "uniform:0.5:1.5",
                                                    "rhoA": "uniform:0.5:1.5"})  # fmt: skip
    assert ps.names == (*names, "k_s1.median", "k_s1.spread", "m_s.median", "m_s.spread")
    assert [p.members for p in ps.populations] == [("k_s1@1", "k_s1@2"), ("m_s@1", "m_s@2")]
    with pytest.raises(ConfigError, match=r"population of c_s1: no per-pass column c_s1@k"):
        population_prior(names[:3], ["c_s1"], {"EI": "uniform:0.5:1.5",
                                               "rhoA": "uniform:0.5:1.5",
                                               "k_s1@1": "uniform:0.5:1.5"})  # fmt: skip
    with pytest.raises(ConfigError, match=r"population prior: no prior for 'm_s@1'"):
        population_prior(names, ["k_s1"], {"EI": "uniform:0.5:1.5", "rhoA": "uniform:0.5:1.5"})
