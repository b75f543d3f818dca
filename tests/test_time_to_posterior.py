"""Time to a trustworthy posterior (issue 22): the likelihood's batches and the emcee ensembles
on several threads give bit-identical numbers whatever the thread count."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from vbi_bayes.config import load_model
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.physics.vehicle import build_vehicle
from vbi_bayes.posterior.build import InferenceSettings, build_posterior
from vbi_bayes.priors.prior_set import PriorSet
from vbi_bayes.samplers import SAMPLERS, Target
from vbi_bayes.samplers.emcee.sampler import SamplerSettings
from vbi_bayes.simulate import simulate
from vbi_bayes.threads import ALIGN, chunk_bounds, threaded, using_threads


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
