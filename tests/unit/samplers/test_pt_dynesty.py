"""Engines pt (eryn parallel tempering) and dynesty (nested sampling) on targets whose answer is
known in closed form: Gaussian mixtures with unequal weights (modes 10 sd apart) and a Gaussian
likelihood under a uniform prior (evidence analytic); checkpoint resume and its refusals."""

import math

import emcee
import numpy as np
import pytest
from scipy.special import logsumexp

from vbi_bayes.errors import ConfigError
from vbi_bayes.priors.prior_set import PriorSet
from vbi_bayes.samplers import SAMPLERS, Target
from vbi_bayes.samplers.dynesty import SAMPLER as DYNESTY
from vbi_bayes.samplers.pt import SAMPLER as PT

WEIGHTS = np.array([0.8, 0.2])


class Mixture:
    """Isotropic two-component Gaussian mixture (sd 1), normalised: its log-likelihood."""

    def __init__(self, means: np.ndarray) -> None:
        self.means = np.asarray(means, dtype=float)  # (2, ndim)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        d2 = np.sum((x[:, None, :] - self.means[None]) ** 2, axis=-1)
        ndim = self.means.shape[1]
        return logsumexp(np.log(WEIGHTS) - 0.5 * d2, axis=1) - 0.5 * ndim * math.log(2 * math.pi)


class Interrupted(Exception):
    """Stands for Ctrl-C: raised by the likelihood after a number of calls."""


class Interrupting:
    def __init__(self, log_likelihood, after_calls: int) -> None:
        self.log_likelihood, self.after_calls, self.calls = log_likelihood, after_calls, 0

    def __call__(self, x):
        self.calls += 1
        if self.calls > self.after_calls:
            raise Interrupted
        return self.log_likelihood(x)


def mixture_1d() -> Target:
    return Target(Mixture([[0.0], [10.0]]), PriorSet({"x": "uniform:-20:30"}), {"data": "1d"})


def mixture_2d() -> Target:
    means = [[0.0, 0.0], [10 / math.sqrt(2), 10 / math.sqrt(2)]]
    priors = PriorSet({"x": "uniform:-15:25", "y": "uniform:-15:25"})
    return Target(Mixture(means), priors, {"data": "2d"})


def second_mode_mass(draws: np.ndarray, split: float = 5.0) -> tuple[float, float]:
    """Fraction of draws with sum of coordinates / sqrt(ndim) beyond `split`, and its MC
    standard error from the autocorrelation time of the indicator along the chains."""
    along = draws.sum(axis=-1) / math.sqrt(draws.shape[-1])
    indicator = (along > split).astype(float)
    with np.errstate(invalid="ignore"):  # a constant indicator has no autocorrelation
        tau = emcee.autocorr.integrated_time(indicator.T[:, :, None], tol=0, quiet=True)[0]
    tau = tau if math.isfinite(tau) else 1.0
    p = indicator.mean()
    return p, math.sqrt(p * (1 - p) * max(tau, 1.0) / indicator.size)


def pt_settings(**overrides):
    options = {"nwalkers": 16, "ntemps": 6, "min_steps": 2000, "max_steps": 4000, **overrides}
    if "ladder" in overrides:
        del options["ntemps"]
    return PT.settings(options)


@pytest.mark.slow
@pytest.mark.parametrize("target", [mixture_1d, mixture_2d], ids=["1d", "2d"])
def test_pt_recovers_mixture_weights_from_one_mode(target):
    target = target()
    # every walker starts in the heavy mode: only the tempering can find the light one
    start = np.zeros((4, target.ndim)) + np.linspace(-0.5, 0.5, 4)[:, None]
    result = PT.run(target, pt_settings(), seed=2, progress=False, start=start)
    assert result.converged, result.warnings
    assert result.draws.shape[0] == 16 and result.draws.shape[2] == target.ndim
    p, se = second_mode_mass(result.draws)
    assert abs(p - WEIGHTS[1]) < 4 * se, (p, se)
    assert se < 0.02
    facts = result.facts
    assert facts["swap_acceptance_min"] >= 0.1 and len(facts["swap_acceptance"][0]) == 5
    assert facts["betas"][0][0] == 1.0 and facts["betas"][0][-1] == 0.0
    # one proposal per walker and step at each temperature, less those outside the prior
    proposals = facts["steps"][0] * 16 * 6
    assert 0.5 * proposals < result.evaluations <= proposals + 16 * 6
    # the light mode's mean is at its centre: walkers moved there, not just weight
    along = result.draws.sum(axis=-1) / math.sqrt(target.ndim)
    assert abs(along[along > 5].mean() - 10.0) < 0.2


def test_plain_emcee_from_one_mode_misses_the_light_mode():
    """The failure the tempering fixes: the same start, no temperatures. The light mode's
    mass then mirrors how many walkers happened to leak into it, not its weight."""
    target = mixture_2d()

    def log_prob(x):
        return target.priors.logpdf(x) + target.log_likelihood(x)

    masses = []
    for seed in range(4):
        sampler = emcee.EnsembleSampler(16, 2, log_prob, vectorize=True)
        sampler.random_state = np.random.RandomState(np.random.MT19937(seed)).get_state()
        start = np.random.default_rng(seed).normal(0.0, 0.5, (16, 2))
        sampler.run_mcmc(start, 1000)
        masses.append(second_mode_mass(np.swapaxes(sampler.get_chain(discard=500), 0, 1))[0])
    # pt's estimate above is within 4 x 0.02 of the weight; these scatter far more widely
    assert max(abs(m - WEIGHTS[1]) for m in masses) > 0.15
    assert np.std(masses) > 0.05


def test_pt_starts_where_it_is_told():
    """With a ladder too cool to cross the valley, the walkers stay in the mode they were
    seeded in: the light one here (and each ensemble draws its own order of the seeds)."""
    far = Target(Mixture([[0.0], [40.0]]), PriorSet({"x": "uniform:-20:60"}))
    start = np.array([[39.5], [40.0], [40.5]])
    settings = pt_settings(ladder=[1.0, 1.5], min_steps=200, max_steps=200, n_ensembles=2)
    result = PT.run(far, settings, seed=0, progress=False, start=start)
    assert np.all(np.abs(result.draws - 40.0) < 8.0)
    assert abs(result.draws.mean() - 40.0) < 0.3
    assert result.draws.shape == (32, 100, 1)


def test_pt_flags_a_ladder_too_sparse_to_swap():
    # the hot chain roams a prior 1000 sd wide: its points almost never suit the cold one
    wide = Target(Mixture([[0.0], [10.0]]), PriorSet({"x": "uniform:-500:500"}))
    result = PT.run(
        wide, pt_settings(ladder=[1.0, 1e6], min_steps=400, max_steps=400), seed=1, progress=False
    )
    assert not result.checks["swap_acceptance"] and not result.converged
    assert result.facts["swap_acceptance_min"] < 0.1
    assert any("add temperatures" in w for w in result.warnings)


@pytest.mark.slow
def test_pt_resume_after_interruption_is_bit_for_bit(tmp_path):
    target = mixture_1d()
    settings = pt_settings(nwalkers=8, ntemps=4, min_steps=300, max_steps=600, n_ensembles=2)
    settings.check_interval = 50
    reference = PT.run(target, settings, seed=3, progress=False)
    path = tmp_path / "pt.h5"
    broken = Target(Interrupting(target.log_likelihood, 2 * 230 + 1), target.priors, {"data": "1d"})
    with pytest.raises(Interrupted):
        PT.run(broken, settings, seed=3, progress=False, checkpoint=path)
    resumed = PT.run(target, settings, seed=3, progress=False, checkpoint=path, resume=True)
    assert resumed.facts["steps"] == reference.facts["steps"]
    np.testing.assert_array_equal(resumed.draws, reference.draws)
    np.testing.assert_array_equal(resumed.log_likelihood, reference.log_likelihood)
    assert resumed.facts["betas"] == reference.facts["betas"]
    assert resumed.evaluations >= reference.evaluations  # the interrupted step counts too
    # a finished run resumed again stops where it stopped
    again = PT.run(target, settings, seed=3, progress=False, checkpoint=path, resume=True)
    np.testing.assert_array_equal(again.draws, reference.draws)
    other = Target(target.log_likelihood, target.priors, {"data": "other"})
    with pytest.raises(ConfigError, match='was written with data = "1d", not "other"'):
        PT.run(other, settings, seed=3, progress=False, checkpoint=path, resume=True)
    with pytest.raises(ConfigError, match="was written with seed = 3, not 4"):
        PT.run(target, settings, seed=4, progress=False, checkpoint=path, resume=True)
    with pytest.raises(ConfigError, match="exists: pass --resume"):
        PT.run(target, settings, seed=3, progress=False, checkpoint=path)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"ntemps": 1}, "pt.ntemps: must be an integer >= 2"),
        ({"ntemp": 4}, "pt.ntemp: unknown option (valid: nwalkers, ntemps"),
        ({"ladder": [1, 2], "ntemps": 3}, "pt.ladder: give either ladder or ntemps/Tmax"),
        ({"ladder": [2, 4]}, "the first 1"),
        ({"ladder": [1, 4, 3]}, "pt.ladder: temperatures must increase"),
        ({"Tmax": 0.5}, "pt.Tmax: must be a number > 1"),
        ({"min_steps": 100, "burn_in": 100}, "pt.burn_in: must be < min_steps (100)"),
        ({"min_steps": 600, "max_steps": 500}, "pt.min_steps: must be <= max_steps (500)"),
        ({"adapt": "yes"}, "pt.adapt: must be true or false"),
        ({"min_swap_acceptance": 1.5}, "pt.min_swap_acceptance: must be a number in (0, 1)"),
    ],
)
def test_pt_settings_errors(options, message):
    with pytest.raises(ConfigError) as err:
        PT.settings(options)
    assert message in str(err.value) and "\n" not in str(err.value)


def test_pt_refuses_too_few_walkers_and_bad_starts():
    flat = Target(lambda x: np.zeros(len(x)), PriorSet(dict.fromkeys("abc", "uniform:0:1")))
    with pytest.raises(ConfigError, match="pt.nwalkers: 3 parameters need at least 6"):
        PT.run(flat, PT.settings({"nwalkers": 4}), seed=0)
    with pytest.raises(ConfigError, match="outside the prior support"):
        PT.run(mixture_1d(), pt_settings(), seed=0, start=np.array([[99.0]]), progress=False)


@pytest.mark.slow
def test_dynesty_evidence_of_a_gaussian_under_a_uniform_prior():
    mu, sd = np.array([0.3, -0.2]), np.array([0.05, 0.1])

    def log_likelihood(x):
        return -0.5 * np.sum(((x - mu) / sd) ** 2, axis=1) - np.sum(
            np.log(math.sqrt(2 * math.pi) * sd)
        )

    priors = PriorSet({"a": "uniform:-1:1", "b": "uniform:-1:2"})
    # the likelihood is a normalised density well inside the box: Z = 1 / prior volume
    log_z_exact = -math.log(2.0 * 3.0)
    result = DYNESTY.run(
        Target(log_likelihood, priors, {"data": "gauss"}),
        DYNESTY.settings({"nlive": 300}),
        seed=1,
        progress=False,
    )
    facts = result.facts
    assert result.converged and result.checks == {"dlogz": True}
    assert facts["dlogz_final"][0] < 0.1
    assert abs(facts["log_z"] - log_z_exact) < 3 * facts["log_z_err"]
    assert 0.05 < facts["log_z_err"] < 0.3  # an error of the size nested sampling has
    # the posterior is the likelihood itself: mean mu, sd sd (MC errors from the Kish ESS)
    draws = result.draws[0]
    ess = facts["ess_kish"][0]
    assert np.all(np.abs(draws.mean(axis=0) - mu) < 4 * sd / math.sqrt(ess))
    np.testing.assert_allclose(draws.std(axis=0), sd, rtol=0.1)
    weighted = result.weighted
    assert set(weighted.data_vars) == {"a", "b", "weight", "log_likelihood"}
    assert weighted["weight"].sum() == pytest.approx(1.0)
    mean_a = float((weighted["weight"] * weighted["a"]).sum())
    assert abs(mean_a - mu[0]) < 4 * sd[0] / math.sqrt(ess)
    np.testing.assert_allclose(result.log_prior, priors.logpdf(result.draws))


@pytest.mark.slow
@pytest.mark.parametrize("target", [mixture_1d, mixture_2d], ids=["1d", "2d"])
def test_dynesty_recovers_mixture_weights_and_evidence(target):
    target = target()
    result = DYNESTY.run(target, DYNESTY.settings({"nlive": 400}), seed=4, progress=False)
    weighted = result.weighted
    along = sum(weighted[n] for n in target.names) / math.sqrt(target.ndim)
    p = float(weighted["weight"].where(along > 5, 0.0).sum())
    se = math.sqrt(p * (1 - p) / result.facts["ess_kish"][0])
    assert abs(p - WEIGHTS[1]) < 4 * se, (p, se)
    p_draws, _ = second_mode_mass(result.draws)
    assert abs(p_draws - p) < 3 * se  # the resampling keeps the weights
    # the mixture is normalised and well inside the box: Z = 1 / prior volume
    lo, hi = target.priors.support
    log_z_exact = -float(np.sum(np.log(hi - lo)))
    assert abs(result.facts["log_z"] - log_z_exact) < 3 * result.facts["log_z_err"]


def test_dynesty_resume_after_interruption_reaches_the_same_end(tmp_path):
    target = mixture_1d()
    settings = DYNESTY.settings({"nlive": 100, "checkpoint_every": 0.02, "queue_size": 8})
    reference = DYNESTY.run(target, settings, seed=5, progress=False)
    path = tmp_path / "dynesty.pkl"
    broken = Target(Interrupting(target.log_likelihood, 150), target.priors, {"data": "1d"})
    with pytest.raises(Interrupted):
        DYNESTY.run(broken, settings, seed=5, progress=False, checkpoint=path)
    assert path.exists()
    resumed = DYNESTY.run(target, settings, seed=5, progress=False, checkpoint=path, resume=True)
    assert resumed.facts["log_z"] == reference.facts["log_z"]
    np.testing.assert_array_equal(resumed.draws, reference.draws)
    other = Target(target.log_likelihood, target.priors, {"data": "other"})
    with pytest.raises(ConfigError, match='was written with data = "1d", not "other"'):
        DYNESTY.run(other, settings, seed=5, progress=False, checkpoint=path, resume=True)
    with pytest.raises(ConfigError, match="exists: pass --resume"):
        DYNESTY.run(target, settings, seed=5, progress=False, checkpoint=path)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"nlive": 5}, "dynesty.nlive: must be an integer >= 10"),
        ({"sample": "hmc"}, "dynesty.sample: unknown value 'hmc' (valid: auto, unif"),
        ({"dlogz": 0}, "dynesty.dlogz: must be a number > 0"),
        ({"live": 100}, "dynesty.live: unknown option (valid: nlive"),
    ],
)
def test_dynesty_settings_errors(options, message):
    assert SAMPLERS["dynesty"] is DYNESTY and SAMPLERS["pt"] is PT  # registered
    with pytest.raises(ConfigError) as err:
        DYNESTY.settings(options)
    assert message in str(err.value)
