"""The population prior's settings: ``[inference] population``, its hyper-priors'
keys in ``[inference.priors]`` and ``sample --population`` (issue 20 item 4)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.integrate

from vbi_bayes.cli import build_parser
from vbi_bayes.cli.sample import sampling_plan
from vbi_bayes.config import load_model
from vbi_bayes.errors import ConfigError, VBIError
from vbi_bayes.posterior.settings import InferenceSettings
from vbi_bayes.priors.distributions import LogUniform, Uniform
from vbi_bayes.priors.hierarchical import HierarchicalPriorSet
from vbi_bayes.priors.prior_set import PriorSet
from vbi_bayes.samplers import get_sampler
from vbi_bayes.samplers.base import Target
from vbi_bayes.samplers.modes import search_box

FREE = ["EI", "rhoA", "k_s1", "m_s"]


def model_with(**inference):
    model = load_model("paper2021")
    return dataclasses.replace(model, inference=inference, source="m.toml")


def test_model_file_population_and_hyper_priors_are_read():
    st = InferenceSettings.from_model(model_with(
        free=FREE, population=["k_s1", "m_s"],
        priors={"k_s1": "uniform:0.6:1.4", "k_s1.median": "uniform:0.8:1.2",
                # unquoted TOML `m_s.spread = ...` arrives as a table m_s = {spread = ...}
                "m_s": {"spread": "loguniform:0.01:0.3"}},
    ))  # fmt: skip
    assert st.population == ("k_s1", "m_s")
    assert st.priors == {"k_s1": "uniform:0.6:1.4", "k_s1.median": "uniform:0.8:1.2",
                         "m_s.spread": "loguniform:0.01:0.3"}  # fmt: skip
    assert st.is_population_name("m_s.median") and not st.is_population_name("EI.median")
    # one comma-separated string is a list too
    assert InferenceSettings.from_model(
        model_with(free=FREE, population="k_s1, m_s")
    ).population == (
        "k_s1",
        "m_s",
    )
    assert InferenceSettings.from_model(model_with(free=FREE)).population == ()


@pytest.mark.parametrize(
    ("inference", "message"),
    [
        ({"free": ["EI", "k_s1"], "population": ["m_s"]},
         "m.toml: [inference] population: 'm_s' is not free (free: EI, k_s1; add it to free)"),
        ({"free": FREE, "population": ["k_s1", "k_s1"]}, "population: 'k_s1' given twice"),
        ({"free": FREE, "population": []}, "population: a non-empty list"),
        ({"free": FREE, "population": [3]}, "population: a non-empty list"),
        ({"free": FREE, "population": ["k_s1"], "priors": {"k_s1.mean": "uniform:0.8:1.2"}},
         "'k_s1.mean': a population has the hyper-parameters k_s1.median and k_s1.spread"),
        ({"free": FREE, "populaton": ["k_s1"]}, "[inference] unknown key 'populaton'"),
        # a hyper-prior of a parameter that is not in the population is a prior of nothing
        ({"free": FREE, "priors": {"k_s1.median": "uniform:0.8:1.2"}},
         "prior for k_s1.median, which is not free"),
    ],
)  # fmt: skip
def test_bad_population_settings_are_refused_naming_the_key(inference, message):
    with pytest.raises(ConfigError) as err:
        InferenceSettings.from_model(model_with(**inference))
    assert message in str(err.value) and "\n" not in str(err.value)


def plan(*argv):
    args = build_parser().parse_args(["sample", "a.nc", "b.nc", "-o", "post.nc", *argv])
    return sampling_plan(args, load_model("paper2021")).settings


def test_population_flag_goes_into_the_settings():
    hyper = ["--prior", "k_s1.median=uniform:0.8:1.2", "--prior", "m_s.spread=lognormal:0.05:0.5"]
    st = plan("--free", "EI,rhoA,k_s1,m_s", "--population", "k_s1,m_s", *hyper)
    assert st.population == ("k_s1", "m_s")
    assert st.priors["k_s1.median"] == "uniform:0.8:1.2"
    assert st.priors["m_s.spread"] == "lognormal:0.05:0.5"


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--free", "EI,k_s1", "--population", "m_s"], "population: 'm_s' is not free"),
        (["--free", "EI,k_s1", "--population", ","], "--population ',': no parameter names"),
        (["--free", "EI,k_s1", "--population", "k_s1", "--prior", "k_s1.sd=uniform:0:1"],
         "'k_s1.sd': a population has the hyper-parameters k_s1.median and k_s1.spread"),
        (["--free", "EI,k_s1", "--prior", "k_s1.median=uniform:0.8:1.2"],
         "--prior k_s1.median=uniform:0.8:1.2: k_s1.median is not free"),
    ],
)  # fmt: skip
def test_bad_population_flags_are_refused(argv, message):
    with pytest.raises(VBIError) as err:
        plan(*argv)
    assert message in str(err.value) and "\n" not in str(err.value)


def hierarchical(box=(0.6, 1.4)):
    priors = {"EI": Uniform(0.5, 1.5), "k_s1@1": Uniform(*box), "k_s1@2": Uniform(*box),
              "k_s1.median": Uniform(0.8, 1.2), "k_s1.spread": LogUniform(0.05, 0.3)}  # fmt: skip
    return HierarchicalPriorSet(priors, {"k_s1": ["k_s1@1", "k_s1@2"]})


def test_population_prior_density_is_normalised_whatever_the_box():
    """The joint density of two members, given the hyper-parameters, integrates to 1 over a
    box of width 0.8 (the members' flat prior, 1/0.8 each, is not counted twice)."""
    ps = hierarchical()

    def density(m2, m1):
        theta = np.array([[1.0, m1, m2, 1.05, 0.15]])
        # the independent part at these hyper-parameters: EI's and the hyper-priors' density
        rest = 1.0 * (1 / 0.4) * (1 / (0.15 * np.log(0.3 / 0.05)))
        return float(np.exp(ps.logpdf(theta)[0])) / rest

    total, _ = scipy.integrate.dblquad(density, 0.6, 1.4, 0.6, 1.4, epsabs=1e-10)
    assert total == pytest.approx(1.0, abs=1e-7)


def test_search_box_reads_each_column_prior_and_dynesty_refuses_no_transform():
    ps = hierarchical()
    lo, hi = search_box(ps)  # no joint ppf: each column's own prior's quantiles
    np.testing.assert_allclose(lo, [0.5 + 1e-6, 0.6 + 0.8e-6, 0.6 + 0.8e-6, 0.8 + 0.4e-6,
                                    0.05 * 6**1e-6], rtol=1e-12)  # fmt: skip
    assert hi[1] == pytest.approx(1.4 - 0.8e-6, rel=1e-12)
    dynesty = get_sampler("dynesty")
    with pytest.raises(ConfigError, match=r"^sampler dynesty: a hierarchical \(population\) "
                       "prior has no prior transform"):  # fmt: skip
        dynesty.check(Target(lambda t: np.zeros(len(t)), ps), dynesty.settings({}))
    dynesty.check(Target(lambda t: np.zeros(len(t)), PriorSet(dict(ps))), None)  # independent


class _Passes:
    """A stand-in multi-pass likelihood: EI and three members, Gaussian around a truth."""

    names = ("EI", "k_s1@1", "k_s1@2", "k_s1@3")
    ndim = 4
    truth = np.array([1.0, 1.05, 0.95, 1.0])

    def __call__(self, theta):
        return -0.5 * np.sum(((np.atleast_2d(theta) - self.truth) / 1e-3) ** 2, axis=1)


def test_the_map_fit_puts_the_hyper_parameters_at_their_conditional_maximum():
    """The likelihood ignores the hyper-parameters: given the members, their maximum is the
    prior's, found here on a grid (median 0.95..1.05 by 2e-4, spread 0.01..0.15 by 2e-4).
    (On this cheap 6-column stand-in the Newton steps reach it too; on the 12 columns of
    three real passes they stopped at spread 0.36 against 0.035, the fit's final step.)"""
    from vbi_bayes.likelihood.multipass import HyperColumns
    from vbi_bayes.posterior.build import PosteriorProblem
    from vbi_bayes.priors.hierarchical import population_prior

    passes = _Passes()
    priors = population_prior(passes.names, ["k_s1"], {"EI": Uniform(0.5, 1.5)})
    post = PosteriorProblem(HyperColumns(passes, priors.names[4:]), priors, InferenceSettings(), {})
    best = post.fit(seed=0, maxiter=2)
    np.testing.assert_allclose(best[:4], passes.truth, atol=1e-4)
    median, spread = np.meshgrid(np.arange(0.95, 1.05, 2e-4), np.arange(0.01, 0.15, 2e-4))
    grid = np.column_stack([np.tile(best[:4], (median.size, 1)), median.ravel(), spread.ravel()])
    top = grid[np.argmax(priors.logpdf(grid)), 4:]
    np.testing.assert_allclose(best[4:], top, atol=3e-4)
    # the members' geometric mean, and about their sd of log m (the truncation and the
    # log-uniform hyper-prior shift it a little)
    assert best[4] == pytest.approx(np.exp(np.mean(np.log(best[1:4]))), abs=3e-4)
