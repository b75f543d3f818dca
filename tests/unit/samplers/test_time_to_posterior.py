"""Time to a trustworthy posterior (issue 22): the likelihood's batches and the emcee ensembles
on several threads give bit-identical numbers whatever the thread count."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from threadpoolctl import threadpool_info, threadpool_limits

from vbi_bayes.config import load_model
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.physics.vehicle import build_vehicle
from vbi_bayes.posterior.build import build_posterior
from vbi_bayes.posterior.settings import InferenceSettings
from vbi_bayes.priors.prior_set import PriorSet
from vbi_bayes.samplers import SAMPLERS, Target
from vbi_bayes.samplers.emcee.sampler import SamplerSettings
from vbi_bayes.simulation import simulate
from vbi_bayes.threads import ALIGN, chunk_bounds, run_tasks, threaded, using_threads


@pytest.fixture(scope="module")
def paper_data():
    model = load_model("paper2021")
    noisy = dataclasses.replace(model.measurement, noise_percent=0.01)
    return model, simulate(model, warn=False).to_dataset(noisy)


def test_batches_are_cut_by_their_length_only_on_lane_groups():
    for n in (0, 1, 16, 127, 128, 129, 300, 1000, 4096, 100_000):
        bounds = chunk_bounds(n)
        assert bounds[0][0] == 0 and bounds[-1][1] == n
        assert all(a < b for a, b in bounds) or n == 0
        assert all(b == c for (_, b), (c, _) in zip(bounds, bounds[1:], strict=False))
        assert all(a % ALIGN == 0 for a, _ in bounds)
    assert len(chunk_bounds(100)) == 1 and len(chunk_bounds(4096)) == 16


def _blas_threads() -> list[int]:
    """The thread counts of the BLAS libraries loaded (numpy's and scipy's OpenBLAS)."""
    return sorted({int(i["num_threads"]) for i in threadpool_info() if i["user_api"] == "blas"})


def test_blas_runs_on_one_thread_inside_pooled_work_only():
    """A batch on the pool's threads runs BLAS on one thread (the Python API gets what the
    command line's OPENBLAS_NUM_THREADS=1 gives); outside it the user's setting is back, and
    with one thread (no pool) it stands."""
    seen = []

    def fn(theta: np.ndarray) -> np.ndarray:
        seen.append(_blas_threads())
        return (theta @ np.eye(2)).sum(axis=1)  # a BLAS product

    theta = np.ones((4 * 64, 2))
    with threadpool_limits(3, user_api="blas"):  # the user's setting
        assert _blas_threads() == [3]
        with using_threads(2):
            np.testing.assert_array_equal(threaded(fn)(theta), np.full(len(theta), 2.0))
        assert len(seen) == len(chunk_bounds(len(theta))) == 4 and seen == [[1]] * 4
        assert _blas_threads() == [3]
        seen.clear()
        with using_threads(1):
            threaded(fn)(theta)
        assert seen == [[3]] * 4
        with using_threads(2), pytest.raises(ValueError, match="a set"):  # a failed batch
            run_tasks([_blas_threads, lambda: int("a set")])
        assert _blas_threads() == [3]


@pytest.mark.parametrize("free", [("EI", "rhoA"), ("EI", "rhoA", "k_s1")])
def test_thread_count_gives_bit_identical_log_likelihoods(paper_data, free):
    model, ds = paper_data
    post = build_posterior(ds, model, InferenceSettings(free=free))
    rng = np.random.default_rng(1)
    theta = 1 + 0.02 * rng.standard_normal((300, len(free)))
    theta[7] = -1.0  # a non-physical set among them: -inf, the others unaffected
    loglike = threaded(post.likelihood)
    values = {}
    for n in (1, 2, 3):
        with using_threads(n):
            values[n] = loglike(theta)
    assert len(chunk_bounds(len(theta))) > 1  # the batch is cut
    np.testing.assert_array_equal(values[1], values[2])
    np.testing.assert_array_equal(values[1], values[3])
    assert values[1][7] == -np.inf and np.all(np.isfinite(np.delete(values[1], 7)))


def test_thread_count_gives_bit_identical_objective(paper_data):
    model, ds = paper_data
    meas = Measurement.from_dataset(ds, build_vehicle(model.vehicle).dof_names)
    problem = InverseProblem(meas, model, ["EI_1", "EI_2", "rhoA"])
    theta = 1 + 0.05 * np.random.default_rng(2).standard_normal((200, 3))
    with using_threads(1):
        one = problem.objective(theta)
    with using_threads(2):
        two = problem.objective(theta)
    np.testing.assert_array_equal(one, two)


def _banana(theta: np.ndarray) -> np.ndarray:
    x, y = theta[:, 0], theta[:, 1]
    return -0.5 * x**2 - 0.5 * ((y - 0.5 * x**2) / 0.5) ** 2


def test_ensembles_side_by_side_give_the_same_chains():
    priors = PriorSet({"x": "uniform:-8:8", "y": "uniform:-8:20"})
    emcee = SAMPLERS["emcee"]
    draws = {}
    for n in (1, 2):
        s = SamplerSettings(nwalkers=8, n_ensembles=3, max_steps=120, min_steps=120,
                            check_interval=40, progress=False, threads=n)  # fmt: skip
        result = emcee.run(Target(_banana, priors), s, seed=4, progress=False)
        draws[n] = (result.draws, result.log_likelihood, result.evaluations)
    np.testing.assert_array_equal(draws[1][0], draws[2][0])
    np.testing.assert_array_equal(draws[1][1], draws[2][1])
    assert draws[1][2] == draws[2][2]


# A correlated 3-D Gaussian: its 5 % and 95 % quantiles are mean -+ 1.645 sd exactly.
MEAN3 = np.array([1.0, -2.0, 0.5])
SD3 = np.array([1.0, 0.5, 2.0])
CORR3 = np.array([[1.0, 0.6, -0.3], [0.6, 1.0, 0.2], [-0.3, 0.2, 1.0]])
COV3 = CORR3 * np.outer(SD3, SD3)
PREC3 = np.linalg.inv(COV3)
BOX3 = PriorSet({"a": "uniform:-15:15", "b": "uniform:-15:15", "c": "uniform:-25:25"})


def gaussian3(theta: np.ndarray) -> np.ndarray:
    d = theta - MEAN3
    return -0.5 * np.einsum("ni,ij,nj->n", d, PREC3, d)


def _emcee(log_likelihood, priors, **kw):
    base = dict(nwalkers=16, n_ensembles=4, max_steps=5000, progress=False, seed=1)
    s = SamplerSettings(**{**base, **kw})
    return SAMPLERS["emcee"].run(Target(log_likelihood, priors), s, seed=s.seed, progress=False,
                                 checkpoint=s.checkpoint, resume=s.resume)  # fmt: skip


def test_ess_rule_stops_on_a_gaussian_and_its_quantiles_agree_within_their_mc_error():
    import arviz_stats as azs

    from vbi_bayes.samplers.convergence import pooled_chains

    result = _emcee(gaussian3, BOX3)
    facts = result.facts
    steps = facts["steps"][0]
    assert result.converged and all(result.checks.values()), result.checks
    assert {"ess_bulk", "ess_tail", "quantile_mcse", "rhat", "no_stuck_walkers"} <= set(
        result.checks
    )
    assert facts["stop_rule"] == "ess" and steps < 5000
    assert facts["stopped_by"].startswith("precision"), facts["stopped_by"]
    for key in ("ess_bulk", "ess_tail"):
        assert min(facts["precision"][key].values()) >= 2000
    assert max(facts["precision"]["quantile_mcse_sd"].values()) <= 0.05
    # the precision asked for, and no more than a few times it (the stop is not late)
    assert min(facts["precision"]["ess_bulk"].values()) < 3 * 2000
    for i in range(3):
        along = pooled_chains(result.draws[..., i], 4, 16, interleave=False)
        for p, z in ((0.05, -1.6448536), (0.95, 1.6448536)):
            exact = MEAN3[i] + z * SD3[i]
            estimate = float(np.quantile(result.draws[..., i], p))
            mcse = float(azs.mcse(along, method="quantile", prob=p))
            assert abs(estimate - exact) < 4 * mcse, (i, p, estimate, exact, mcse)


def test_a_tighter_target_costs_proportionally_more():
    loose = _emcee(gaussian3, BOX3, nwalkers=8, n_ensembles=2, ess=1000.0)
    tight = _emcee(gaussian3, BOX3, nwalkers=8, n_ensembles=2, ess=4000.0)
    assert loose.converged and tight.converged
    ratio = tight.evaluations / loose.evaluations
    assert 2.0 < ratio < 8.0, ratio  # ESS grows about in proportion to the draws
    assert min(tight.facts["precision"]["ess_tail"].values()) >= 4000


def test_ess_rule_resumes_and_stops_where_an_uninterrupted_run_stops(tmp_path):
    class Killer:
        def __init__(self, calls: int) -> None:
            self.calls = calls

        def __call__(self, theta):
            self.calls -= 1
            if self.calls < 0:
                raise KeyboardInterrupt
            return gaussian3(theta)

    run = dict(nwalkers=8, n_ensembles=2, ess=800.0, check_interval=50)
    reference = _emcee(gaussian3, BOX3, **run, checkpoint=tmp_path / "ref.h5")
    steps = reference.facts["steps"][0]
    assert steps > 150  # several checks before the stop
    path = tmp_path / "run.h5"
    with pytest.raises(KeyboardInterrupt):
        _emcee(Killer(2 * steps), BOX3, **run, checkpoint=path)  # about half way
    resumed = _emcee(gaussian3, BOX3, **run, checkpoint=path, resume=True)
    assert resumed.facts["steps"] == reference.facts["steps"]
    np.testing.assert_array_equal(resumed.draws, reference.draws)
    assert resumed.facts["stopped_by"] == reference.facts["stopped_by"]


def _auto(log_likelihood, priors, center, **run):
    """auto on a target after the MAP fit's work (Newton from `center`) and the scan."""
    from vbi_bayes.posterior.tree import build_tree
    from vbi_bayes.samplers.laplace import ascend
    from vbi_bayes.samplers.modes import scan_modes, search_box

    def log_post(theta):
        theta = np.atleast_2d(theta)
        lp = priors.logpdf(theta)
        out = np.full(len(theta), -np.inf)
        ok = np.isfinite(lp)
        out[ok] = lp[ok] + log_likelihood(theta[ok])
        return out

    auto = SAMPLERS["auto"]
    settings = auto.settings(SamplerSettings(progress=False, **run))
    scan = scan_modes(log_post, priors, ascend(log_post, np.asarray(center, float),
                                               search_box(priors)))  # fmt: skip
    settings, start = auto.prepare(settings, scan, priors, "fit", 0)
    result = auto.run(Target(log_likelihood, priors), settings, seed=0, progress=False,
                      start=start)  # fmt: skip
    return build_tree(result, priors, seed=0, scan=scan, modes=auto.modes(result))


def test_auto_chooses_the_grid_for_one_parameter():
    priors = PriorSet({"x": "uniform:-5:5"})
    tree = _auto(lambda t: -0.5 * ((t[:, 0] - 0.3) / 0.2) ** 2, priors, [0.0])
    assert tree.attrs["auto_choice"] == "grid" and tree.attrs["sampler"] == "grid"
    assert "1 free parameter" in tree.attrs["auto_reason"]
    assert "exact" in tree.attrs["auto_reason"]
    assert tree.attrs["converged"] == 1
    draws = tree.posterior.x.values.ravel()
    assert abs(draws.mean() - 0.3) < 0.02 and abs(draws.std() - 0.2) < 0.02


def test_auto_chooses_importance_for_a_gaussian_and_records_k():
    import json

    tree = _auto(gaussian3, BOX3, MEAN3 + 0.1)
    a = tree.attrs
    assert a["auto_choice"] == "importance" and a["sampler"] == "importance"
    assert a["pareto_k"] < 0.7 and "Pareto k" in a["auto_reason"]
    assert a["importance_ess"] >= 2000 and a["converged"] == 1
    assert json.loads(a["checks"])["pareto_k"]
    # the weighted draws give the exact quantiles within their Monte Carlo error
    w = tree["weighted"]
    weights = w["weight"].values
    from vbi_bayes.samplers.importance import quantile_mcse, weighted_quantile

    for i, name in enumerate(("a", "b", "c")):
        x = w[name].values
        for p, z in ((0.05, -1.6448536), (0.95, 1.6448536)):
            err = quantile_mcse(x[weights > 0], weights[weights > 0], p)
            exact = MEAN3[i] + z * SD3[i]
            assert abs(weighted_quantile(x, weights, p) - exact) < 4 * err


def _banana3(theta: np.ndarray) -> np.ndarray:
    x, y, z = theta[:, 0], theta[:, 1], theta[:, 2]
    return -0.5 * x**2 - 0.5 * ((y - x**2) / 0.3) ** 2 - 0.5 * z**2


def test_auto_falls_back_to_mcmc_on_a_banana_and_says_why():
    priors = PriorSet({"x": "uniform:-6:6", "y": "uniform:-3:30", "z": "uniform:-6:6"})
    tree = _auto(_banana3, priors, [0.1, 0.1, 0.1], nwalkers=16, n_ensembles=2, ess=400.0)
    a = tree.attrs
    assert a["auto_choice"] == "mcmc" and a["sampler"] == "emcee"
    assert "Pareto k" in a["auto_reason"] and "MCMC" in a["auto_reason"]
    assert a["stop_rule"] == "ess"
    tried = __import__("json").loads(a["auto_importance"])
    assert tried["pareto_k"] >= 0.7
    # the failed attempt's evaluations count in the run's
    assert a["evaluations"] > tried["evaluations"] > 0


def test_scaled_steps_see_the_width_of_a_maximum_at_a_small_jump():
    # A Gaussian of sd 0.01 whose density drops by 0.6 % at its peak (the damage prior's slab
    # ends at an intact multiplier of 1, where such a MAP sits): differences of 1e-5 across
    # the jump see an sd far too small; steps at the density's own scale see its width.
    from vbi_bayes.samplers.laplace import laplace_fit

    def log_density(theta):
        x = np.atleast_2d(theta)[:, 0]
        return -0.5 * ((x - 1.0) / 0.01) ** 2 + np.where(x < 1.0, np.log(1.006), 0.0)

    box = (np.array([0.9]), np.array([1.1]))
    at_the_jump = np.array([1.0 - 1e-6])
    plain = laplace_fit(log_density, at_the_jump, box, polish=False)
    scaled = laplace_fit(log_density, at_the_jump, box, polish=False, scaled_steps=True)
    assert plain is None or float(np.sqrt(plain.covariance[0, 0])) < 0.1 * 0.01
    assert 0.8 < float(np.sqrt(scaled.covariance[0, 0])) / 0.01 < 1.25
    # a smooth maximum: the same fit either way
    smooth = lambda t: -0.5 * ((np.atleast_2d(t)[:, 0] - 0.3) / 0.02) ** 2  # noqa: E731
    one = laplace_fit(smooth, np.array([0.25]))
    two = laplace_fit(smooth, np.array([0.25]), scaled_steps=True)
    np.testing.assert_allclose(two.covariance, one.covariance, rtol=1e-4)
