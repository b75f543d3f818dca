"""Priors: normalisation, agreement with scipy.stats, sampling, specs and their errors."""

import json

import numpy as np
import pytest
from scipy import integrate, stats

from vbi_bayes.errors import ConfigError
from vbi_bayes.priors.distributions import LogNormal, LogUniform, Normal, TruncatedNormal, Uniform
from vbi_bayes.priors.prior_set import PriorSet
from vbi_bayes.priors.registry import DISTRIBUTIONS, prior_from_spec

# (prior, the same distribution in scipy.stats)
CASES = [
    (Uniform(0.5, 2.0), stats.uniform(0.5, 1.5)),
    (LogUniform(0.1, 10.0), stats.loguniform(0.1, 10.0)),
    (Normal(1.0, 0.1), stats.norm(1.0, 0.1)),
    (LogNormal(2.0, 0.3), stats.lognorm(s=0.3, scale=2.0)),
    (TruncatedNormal(1.0, 0.5, 0.2, 1.5), stats.truncnorm(-1.6, 1.0, 1.0, 0.5)),
    # far in the tails, where a naive Phi(b) - Phi(a) cancels to 0
    (TruncatedNormal(0.0, 1.0, 9.0, 12.0), stats.truncnorm(9.0, 12.0)),
    (TruncatedNormal(0.0, 1.0, -60.0, -50.0), stats.truncnorm(-60.0, -50.0)),
]
IDS = [repr(prior) for prior, _ in CASES]


@pytest.mark.parametrize(("prior", "ref"), CASES, ids=IDS)
def test_logpdf_integrates_to_one(prior, ref):
    lo, hi = ref.ppf(1e-12), ref.ppf(1 - 1e-12)
    mass, _ = integrate.quad(lambda x: np.exp(prior.logpdf(x)), lo, hi, limit=200)
    assert mass == pytest.approx(1.0, abs=1e-8)


@pytest.mark.parametrize(("prior", "ref"), CASES, ids=IDS)
def test_logpdf_matches_scipy(prior, ref):
    x = ref.ppf(np.linspace(0.001, 0.999, 101))
    np.testing.assert_allclose(prior.logpdf(x), ref.logpdf(x), rtol=1e-10, atol=1e-10)
    lo, hi = prior.support
    outside = np.array([lo - 1.0, hi + 1.0, -np.inf, np.inf])
    outside = outside[(outside < lo) | (outside > hi)]
    assert np.all(prior.logpdf(outside) == -np.inf)
    assert prior.logpdf(x.reshape(101, 1)).shape == (101, 1)


@pytest.mark.parametrize(("prior", "ref"), CASES, ids=IDS)
def test_samples_follow_distribution(prior, ref):
    n = 100_000
    x = prior.sample(np.random.default_rng(1), n)
    assert x.shape == (n,)
    lo, hi = prior.support
    assert np.all((x >= lo) & (x <= hi))
    # 5 standard errors: a false alarm about once in 10^6 runs
    assert abs(x.mean() - ref.mean()) < 5 * ref.std() / np.sqrt(n)
    for q in (0.05, 0.5, 0.95):
        assert abs(ref.cdf(np.quantile(x, q)) - q) < 5 * np.sqrt(q * (1 - q) / n)


@pytest.mark.parametrize(("prior", "ref"), CASES, ids=IDS)
def test_ppf_and_cdf_match_scipy(prior, ref):
    u = np.concatenate([[0.0, 1e-9, 1e-3], np.linspace(0.01, 0.99, 99), [0.999, 1 - 1e-9, 1.0]])
    x = prior.ppf(u)
    np.testing.assert_allclose(x, ref.ppf(u), rtol=1e-9, atol=1e-12)
    inner = (u > 0) & (u < 1)
    np.testing.assert_allclose(prior.cdf(x[inner]), u[inner], rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(prior.cdf(x[inner]), ref.cdf(x[inner]), rtol=1e-8, atol=1e-12)
    lo, hi = prior.support
    assert prior.cdf(lo - 1.0) == 0.0 and prior.cdf(hi + 1.0) == 1.0
    assert np.all(np.isnan(prior.ppf(np.array([-0.1, 1.1, np.nan]))))
    assert prior.ppf(u.reshape(-1, 1)).shape == (u.size, 1)


@pytest.mark.parametrize(("prior", "ref"), CASES, ids=IDS)
def test_spec_round_trip(prior, ref):
    spec = prior.to_spec()
    assert prior_from_spec("x", json.loads(json.dumps(spec))) == prior
    values = ":".join(repr(v) for k, v in spec.items() if k != "dist")
    assert prior_from_spec("x", f"{spec['dist']}:{values}") == prior
    assert eval(repr(prior)) == prior  # repr is constructor syntax


def test_spec_forms():
    assert prior_from_spec("EI_1", {"dist": "uniform", "lower": 0.5, "upper": 2}) == Uniform(
        0.5, 2.0
    )
    assert prior_from_spec("EI_1", "normal:1:0.1") == Normal(1.0, 0.1)
    assert prior_from_spec("EI_1", "truncnormal:1:0.1:0.5:1.5") == TruncatedNormal(
        1.0, 0.1, 0.5, 1.5
    )
    assert prior_from_spec("EI_1", " lognormal : 2 : 0.3 ") == LogNormal(2.0, 0.3)
    assert set(DISTRIBUTIONS) == {
        "uniform", "loguniform", "normal", "lognormal", "truncnormal", "damage",
        "damage_chain",
    }  # fmt: skip


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("unifrom:0.5:2", "unknown distribution 'unifrom' (valid: uniform, loguniform, normal"),
        ({"dist": "unifrom"}, "unknown distribution 'unifrom'"),
        ({"lower": 1.0, "upper": 2.0}, "missing key 'dist'"),
        ({"dist": "uniform", "lower": 1.0}, "missing key 'upper'"),
        ({"dist": "uniform", "lower": 1.0, "uper": 2.0}, "unknown key 'uper'"),
        ({"dist": "normal", "mu": "a", "sigma": 1.0}, "mu must be a number"),
        ({"dist": "normal", "mu": True, "sigma": 1.0}, "mu must be a number"),
        ("uniform:1", "takes 2 values (uniform:lower:upper), got 1"),
        ("truncnormal:1:0.1:0.5", "takes 4 values"),
        ("normal:1:x", "must be numbers"),
        ("normal:nan:1", "mu must be finite"),
        ("uniform:2:1", "lower must be < upper"),
        ("loguniform:0:1", "lower must be > 0"),
        ("normal:0:0", "sigma must be > 0"),
        ("lognormal:-1:0.5", "median must be > 0"),
        ("lognormal:1:-0.5", "sigma must be > 0"),
        ("truncnormal:0:1:1:1", "lower must be < upper"),
        ("truncnormal:0:1:1e200:1e201", "no probability mass"),
        (3.0, "expected a table"),
    ],
)
def test_bad_specs(spec, message):
    with pytest.raises(ConfigError) as err:
        prior_from_spec("EI_1", spec)
    text = str(err.value)
    assert text.startswith("prior for 'EI_1': ")
    assert message in text
    assert "\n" not in text


def test_constructors_validate():
    with pytest.raises(ConfigError, match="sigma"):
        Normal(0.0, -1.0)
    with pytest.raises(ConfigError, match="lower"):
        LogUniform(-1.0, 1.0)


def test_prior_set():
    priors = PriorSet(
        {"EI_1": "uniform:0.5:2", "k": {"dist": "lognormal", "median": 1.0, "sigma": 0.5}}
    )
    assert priors.names == ("EI_1", "k") and priors.ndim == 2 and list(priors) == ["EI_1", "k"]
    theta = priors.sample(np.random.default_rng(0), 7)
    assert theta.shape == (7, 2)
    expected = priors["EI_1"].logpdf(theta[:, 0]) + priors["k"].logpdf(theta[:, 1])
    np.testing.assert_array_equal(priors.logpdf(theta), expected)
    assert priors.logpdf(np.array([[3.0, 1.0], [1.0, -1.0]])).tolist() == [-np.inf, -np.inf]
    lo, hi = priors.support
    assert lo.tolist() == [0.5, 0.0] and hi.tolist() == [2.0, np.inf]
    spec = json.loads(json.dumps(priors.to_spec()))
    assert PriorSet.from_spec(spec) == priors
    assert "PriorSet({'EI_1': Uniform(lower=0.5, upper=2.0)" in repr(priors)
    with pytest.raises(ValueError, match="2 columns"):
        priors.logpdf(np.zeros((3, 3)))


def test_prior_set_ppf_is_the_column_wise_inverse_cdf():
    priors = PriorSet({"EI_1": "uniform:0.5:2", "k": "lognormal:1:0.5", "c": "normal:0:2"})
    u = np.random.default_rng(3).uniform(size=(50, 3))
    theta = priors.ppf(u)
    assert theta.shape == (50, 3)
    np.testing.assert_allclose(theta[:, 0], stats.uniform(0.5, 1.5).ppf(u[:, 0]), rtol=1e-12)
    np.testing.assert_allclose(theta[:, 1], stats.lognorm(s=0.5).ppf(u[:, 1]), rtol=1e-12)
    np.testing.assert_allclose(theta[:, 2], stats.norm(0, 2).ppf(u[:, 2]), rtol=1e-12)
    np.testing.assert_allclose(priors.cdf(theta), u, rtol=1e-10)
    assert priors.ppf(u[0]).shape == (3,)
    with pytest.raises(ValueError, match="3 columns"):
        priors.ppf(np.zeros((3, 2)))


def test_prior_set_errors():
    with pytest.raises(ConfigError, match="at least one"):
        PriorSet({})
    with pytest.raises(ConfigError, match="prior for 'b': unknown distribution"):
        PriorSet({"a": "normal:0:1", "b": "gauss:0:1"})
