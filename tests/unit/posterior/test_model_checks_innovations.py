"""The model checks' innovations from the whitened likelihood's own banded factor equal the
time-varying Kalman filter's (the reference, `VaryingKalmanNoiseModel.innovations`)."""

from __future__ import annotations

import numpy as np
import pytest

from vbi_bayes.config import load_model
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.likelihood.whitened import WhitenedLikelihood
from vbi_bayes.noise.varying import VaryingKalmanNoiseModel
from vbi_bayes.posterior.model_checks import whitened_innovations
from vbi_bayes.simulation import simulate


@pytest.fixture(scope="module")
def likelihood():
    model = load_model("paper2021", ["measurement.noise_percent=0.01", "scenario.duration=5.0"])
    sim = simulate(model, warn=False)
    meas = Measurement.from_dataset(sim.to_dataset(), sim.vehicle.dof_names)
    return WhitenedLikelihood(InverseProblem(meas, model, ["EI", "rhoA"]))


def test_banded_innovations_equal_the_kalman_filters(likelihood):
    theta = np.array([[1.0, 1.0], [1.02, 0.97], [0.9, 1.1]])
    fast = whitened_innovations(likelihood, theta)
    problem = likelihood.problem
    reference = VaryingKalmanNoiseModel(problem, problem.vehicle).innovations(
        problem.residual(theta)
    )
    assert fast.shape == reference.shape
    np.testing.assert_allclose(fast, reference, rtol=0, atol=1e-9 * np.abs(reference).max())
    # their sum of squares is the likelihood's Mahalanobis term
    Q, _, _ = likelihood.terms(theta)
    np.testing.assert_allclose(np.sum(fast**2, axis=1), Q, rtol=1e-7)
