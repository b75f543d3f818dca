"""The multi-pass likelihood: the sum of the passes' log-likelihoods, bridge shared."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from vbi_bayes.campaign import parse_speeds, plan_campaign, uniform_passes
from vbi_bayes.config import load_model
from vbi_bayes.errors import ConfigError
from vbi_bayes.likelihood import make_likelihood
from vbi_bayes.likelihood.multipass import MultiPassLikelihood, problems_from_datasets
from vbi_bayes.simulation import simulate


@pytest.fixture(scope="module")
def passes():
    """Five passes (8..14 m/s) of the paper scenario at 0.01 % noise, one road."""
    base = load_model("paper2021", ["measurement.noise_percent=0.01"])
    plan = plan_campaign(base, uniform_passes(5, parse_speeds("8:14", 5)), seed=3)
    return [simulate(p.model, warn=False).to_dataset() for p in plan]


def test_sum_equals_the_passes_evaluated_alone(passes):
    problems = problems_from_datasets(passes[:2], ["EI", "rhoA", "k_s1"])
    mp = MultiPassLikelihood.from_problems(problems, sigma="sample")
    assert mp.names == ("EI", "rhoA", "k_s1@1", "sigma@1", "k_s1@2", "sigma@2")
    rng = np.random.default_rng(0)
    theta = np.column_stack([
        rng.uniform(0.98, 1.02, 4), rng.uniform(0.98, 1.02, 4),  # EI, rhoA (shared)
        rng.uniform(0.9, 1.1, 4), rng.uniform(1e-4, 1e-3, 4),  # pass 1: k_s1, sigma
        rng.uniform(0.9, 1.1, 4), rng.uniform(1e-4, 1e-3, 4),  # pass 2: k_s1, sigma
    ])  # fmt: skip
    alone = [
        make_likelihood("whitened", problems[0], "sample")(theta[:, [0, 1, 2, 3]]),
        make_likelihood("whitened", problems[1], "sample")(theta[:, [0, 1, 4, 5]]),
    ]
    np.testing.assert_allclose(mp(theta), alone[0] + alone[1], rtol=1e-13)
    np.testing.assert_allclose(mp.per_pass(theta), np.stack(alone), rtol=1e-13)
    np.testing.assert_array_equal(mp.pass_theta(theta, 2), theta[:, [0, 1, 4, 5]])
    # A non-physical set in one pass (k_s1 < 0) makes the joint -inf.
    bad = theta[:1].copy()
    bad[0, 4] = -1.0
    assert mp(bad)[0] == -np.inf
    with pytest.raises(ConfigError, match=r"shape \(n_sets, 6\)"):
        mp(theta[:, :5])


def test_five_passes_give_a_narrower_EI_posterior_than_one(passes):
    """Exact grid posterior of EI alone (uniform prior, sigma marginalised per pass)."""
    mp = MultiPassLikelihood.from_problems(problems_from_datasets(passes, ["EI"]))
    grid = np.linspace(0.99, 1.01, 401)
    logl = mp.per_pass(grid[:, None])

    def moments(log_post):
        p = np.exp(log_post - log_post.max())
        p /= p.sum()
        mean = float(p @ grid)
        return mean, float(np.sqrt(p @ (grid - mean) ** 2)), np.cumsum(p)

    m1, sd1, _ = moments(logl[0])
    m5, sd5, cdf5 = moments(logl.sum(axis=0))
    sds = [moments(row)[1] for row in logl]
    combined = np.sum(np.power(sds, -2)) ** -0.5  # what independent Gaussian passes would give
    print(f"\n[multipass] EI sd: pass 1 {sd1:.2e}, passes alone {np.round(sds, 6)}, "
          f"5 passes {sd5:.2e} (1/sqrt(sum 1/sd^2) = {combined:.2e})")  # fmt: skip
    assert sd5 < 0.7 * sd1 and sd5 < min(sds)
    # The narrower posterior still holds the truth: 1.0 inside its 90 % interval.
    lo, hi = grid[np.searchsorted(cdf5, 0.05)], grid[np.searchsorted(cdf5, 0.95)]
    assert lo < 1.0 < hi and abs(m5 - 1.0) < 3 * sd5


def test_passes_must_share_the_bridge(passes):
    a, b = problems_from_datasets(passes[:2], ["EI"])
    wrong = problems_from_datasets(passes[1:2], ["rhoA"])[0]
    with pytest.raises(ConfigError, match="pass 2: free bridge parameters"):
        MultiPassLikelihood.from_problems([a, wrong])
    model = dataclasses.replace(
        b.model, bridge=dataclasses.replace(b.model.bridge, EI_intact=(1e11,) * 6)
    )
    other = problems_from_datasets(passes[1:2], ["EI"], model=model)[0]
    with pytest.raises(ConfigError, match="pass 2: its nominal \\[bridge\\] differs"):
        MultiPassLikelihood.from_problems([a, other])


def test_passes_side_by_side_give_the_same_numbers_bit_for_bit(passes):
    """The passes run on the threads (`per_pass`): whatever the thread count, every pass is
    evaluated alone, so 1, 2 and 5 threads agree to the last bit, and each pass equals its
    own likelihood called outside the multi-pass one."""
    from vbi_bayes.threads import using_threads

    problems = problems_from_datasets(passes, ["EI", "rhoA"])
    mp = MultiPassLikelihood.from_problems(problems)
    theta = np.random.default_rng(1).uniform(0.99, 1.01, (24, 2))
    with using_threads(1):
        one = mp.per_pass(theta)
    for n in (2, 5):
        with using_threads(n):
            np.testing.assert_array_equal(mp.per_pass(theta), one)
    for k, lik in enumerate(mp.passes):
        np.testing.assert_array_equal(one[k], lik(theta))
