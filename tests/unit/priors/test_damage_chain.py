"""The damage_chain prior: its joint density against a brute-force sum over indicator paths."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.integrate
import scipy.stats

from vbi_bayes.errors import ConfigError
from vbi_bayes.priors import prior_from_spec
from vbi_bayes.priors.damage import MostlyIntact
from vbi_bayes.priors.damage_chain import DamageChain, DamageChainPriorSet, chained
from vbi_bayes.priors.prior_set import PriorSet

CHAIN = DamageChain(weight=0.1, sigma=0.01, max_reduction=0.5, upper=1.2, stay=0.75)


def brute_force(h: np.ndarray) -> float:
    """The chain's density at h written out: the sum over all 2^n indicator paths of
    P(path) x prod_j (intact: truncated normal pdf; damaged: uniform pdf) of h_j."""
    w, s, m, up = 0.1, 0.01, 0.5, 1.2
    p01 = w * (1 - 0.75) / (1 - w)
    step = {(0, 0): 1 - p01, (0, 1): p01, (1, 0): 0.25, (1, 1): 0.75}
    mass = scipy.stats.norm.cdf((up - 1) / s) - scipy.stats.norm.cdf(-m / s)
    intact = lambda x: scipy.stats.norm.pdf(x, 1, s) / mass * (1 - m <= x <= up)  # noqa: E731
    damaged = lambda x: (1 - m <= x <= 1) / m  # noqa: E731
    total = 0.0
    for z in itertools.product((0, 1), repeat=len(h)):
        p = w if z[0] else 1 - w
        for a, b in itertools.pairwise(z):
            p *= step[a, b]
        for zj, x in zip(z, h, strict=True):
            p *= damaged(x) if zj else intact(x)
        total += p
    return total


@pytest.mark.parametrize("n", [3, 4])
def test_joint_density_is_the_sum_over_indicator_paths(n):
    rng = np.random.default_rng(n)
    # points in the spike, the slab, the shoulder where both matter, and one outside
    h = np.vstack([CHAIN.sample_joint(rng, 20, n), rng.uniform(0.5, 1.2, (20, n)),
                   np.full((1, n), 0.97), [[0.8] * (n - 1) + [0.45]]])  # fmt: skip
    expect = np.array([brute_force(row) for row in h])
    got = np.exp(CHAIN.joint_logpdf(h))
    np.testing.assert_allclose(got, expect, rtol=1e-10, atol=0)
    assert got[-1] == 0.0  # 0.45 lies below the support


def test_each_marginal_is_mostly_intact_and_stay_equal_weight_is_independent():
    marginal = MostlyIntact(0.1, 0.01, 0.5, 1.2)
    for x in (0.7, 0.96, 1.0, 1.01):  # integrate element 2 out of the 2-element density
        f = lambda y, x=x: float(np.exp(CHAIN.joint_logpdf(np.array([x, y]))))  # noqa: E731
        got = scipy.integrate.quad(f, 0.5, 1.2, points=[0.95, 1.0, 1.05], limit=200)[0]
        assert got == pytest.approx(float(np.exp(marginal.logpdf(x))), rel=1e-7)
    independent = DamageChain(0.1, 0.01, 0.5, 1.2, stay=0.1)
    h = np.random.default_rng(1).uniform(0.5, 1.2, (10, 5))
    np.testing.assert_allclose(independent.joint_logpdf(h), marginal.logpdf(h).sum(axis=1),
                               rtol=1e-12)  # fmt: skip


def test_joint_draws_follow_the_chain():
    h = CHAIN.sample_joint(np.random.default_rng(2), 200_000, 3)
    d = h < 0.95  # "damaged" at 5 %: P from the chain and the components' cdfs
    F = np.array([CHAIN._intact.cdf(0.95), CHAIN._damaged.cdf(0.95)])
    pi, T = np.exp(CHAIN.log_initial), np.exp(CHAIN.log_transition)
    both = float(np.einsum("a,ab,a,b->", pi, T, F, F))
    for got, expect in ((d[:, 1].mean(), pi @ F), ((d[:, 0] & d[:, 1]).mean(), both)):
        se = np.sqrt(expect * (1 - expect) / len(h))
        assert abs(got - expect) < 4 * se
    assert both > 5 * (pi @ F) ** 2  # neighbours are damaged together far more than alone


def test_prior_set_joins_the_chain_columns_in_element_order():
    spec = "damage_chain:0.1:0.01:0.5:1.2:0.75"
    assert prior_from_spec("EI_1", spec) == CHAIN
    priors = chained(PriorSet({"EI_2": spec, "rhoA": "uniform:0.5:1.5", "EI_1": spec,
                               "EI_3": spec}))  # fmt: skip
    assert isinstance(priors, DamageChainPriorSet)
    theta = np.array([[0.8, 1.0, 0.99, 1.0], [1.0, 1.2, 0.7, 0.75]])  # EI_2, rhoA, EI_1, EI_3
    expect = CHAIN.joint_logpdf(theta[:, [2, 0, 3]]) + np.log(1.0)
    np.testing.assert_allclose(priors.logpdf(theta), expect, rtol=1e-12)
    assert priors.sample(np.random.default_rng(0), 7).shape == (7, 4)
    with pytest.raises(ConfigError, match="no prior transform"):
        priors.ppf(np.full((1, 4), 0.5))
    plain = PriorSet({"EI_1": "damage:0.1:0.01:0.5:1.2"})
    assert chained(plain) is plain


@pytest.mark.parametrize(
    ("priors", "message"),
    [
        ({"EI_1": "S", "EI_3": "S"}, "consecutive elements"),
        ({"EI_1": "S", "EI_2": "damage_chain:0.1:0.01:0.5:1.2:0.8"}, "the same values"),
        ({"k_s": "S"}, "per-element EI_j"),
    ],
)
def test_prior_set_rejects_a_chain_it_cannot_follow(priors, message):
    spec = "damage_chain:0.1:0.01:0.5:1.2:0.75"
    with pytest.raises(ConfigError, match=message):
        chained(PriorSet({k: spec if v == "S" else v for k, v in priors.items()}))


def test_bad_stay_is_rejected():
    with pytest.raises(ConfigError, match="stay must be in"):
        DamageChain(0.1, 0.01, 0.5, 1.2, stay=1.0)
    with pytest.raises(ConfigError, match="stay must exceed"):
        DamageChain(0.6, 0.01, 0.5, 1.2, stay=0.1)
