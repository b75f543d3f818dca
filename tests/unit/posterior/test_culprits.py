"""Ranking the held parameters by the log-likelihood they gain when freed (`posterior.culprits`).

Records of our simulator with one thing the identification model holds wrong (a +2 % gain on
z_s1, the body channels 5 ms late), identified with EI and rhoA free: the matching parameter
ranks first, at about its true value, and its gain is a lower bound of the exact profile
gain, the free parameters climbed to their maximum at the best scan value (`ascend`).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from vbi_bayes.config import load_model
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.posterior.build import _pass_likelihood
from vbi_bayes.posterior.culprits import (
    GAIN_FLOOR,
    candidate_groups,
    culprit_phrases,
    rank_culprits,
)
from vbi_bayes.posterior.settings import InferenceSettings
from vbi_bayes.samplers.laplace import ascend
from vbi_bayes.simulation import simulate

SHORT = ["scenario.duration=4.0", "scenario.dt=0.005"]


def problem_of(data_overrides: list[str], noise: float = 0.01) -> InverseProblem:
    data = load_model("paper2021", [*SHORT, f"measurement.noise_percent={noise}",
                                    *data_overrides])  # fmt: skip
    sim = simulate(data, warn=False)
    meas = Measurement.from_dataset(sim.to_dataset(), sim.vehicle.dof_names)
    return InverseProblem(meas, load_model("paper2021", SHORT), ["EI", "rhoA"])


def posterior_fit(problem: InverseProblem, settings: InferenceSettings):
    """The restricted model's maximum and its covariance (the inverse Hessian), by ascend and
    central differences: what the posterior's median and covariance stand for."""
    lik, _ = _pass_likelihood(problem, settings, "<test>")
    x = ascend(lik, np.ones(2), (np.full(2, 0.5), np.full(2, 1.5)))
    h = 1e-4
    E = np.eye(2) * h
    f = lambda y: float(lik(np.atleast_2d(y))[0])  # noqa: E731
    H = np.array([[(f(x + E[i] + E[j]) - f(x + E[i] - E[j]) - f(x - E[i] + E[j])
                    + f(x - E[i] - E[j])) / (4 * h * h) for j in range(2)]
                  for i in range(2)])  # fmt: skip
    return x, np.linalg.inv(-H)


@pytest.mark.slow
@pytest.mark.parametrize(
    "overrides, first, truth",
    [(["measurement.gain_z_s1=1.02"], ("gain_z_s1",), 1.02),
     (["measurement.delay_body=0.005"], ("delay_body",), 0.005)],
    ids=["gain", "delay"],
)  # fmt: skip
def test_the_matching_parameter_ranks_first_near_its_truth(overrides, first, truth):
    settings = InferenceSettings(free=("EI", "rhoA"))
    problem = problem_of(overrides)
    x, cov = posterior_fit(problem, settings)
    ranked = rank_culprits(problem, settings, x, cov)
    print("\n" + "; ".join(c.describe() for c in ranked[:4]))
    assert ranked[0].names == first
    # the nearest rival: the other body channel's gain (0.98 on z_s2 mimics part of it)
    assert ranked[0].gain > max(5 * GAIN_FLOOR, 1.5 * ranked[1].gain)
    assert ranked[0].value == pytest.approx(truth, rel=0.25)
    # a lower bound of the exact profile gain at that value (the free parameters climbed)
    names = ("EI", "rhoA", *first)
    lik, _ = _pass_likelihood(problem.with_free(names),
                              dataclasses.replace(settings, free=names), "<test>")  # fmt: skip

    def at(y):
        y = np.atleast_2d(y)
        return lik(np.column_stack([y, np.full(y.shape[0], ranked[0].value)]))

    exact = float(at(ascend(at, x, (np.full(2, 0.5), np.full(2, 1.5))))[0])
    base = float(lik(np.append(x, 1.0 if first[0].startswith("gain") else 0.0)[None])[0])
    assert 0.5 * (exact - base) <= ranked[0].gain <= (exact - base) * (1 + 1e-9) + 1e-6
    assert culprit_phrases(ranked)[0].startswith(f"free {first[0]} (log L +")


@pytest.mark.slow
def test_a_correct_model_gains_nothing_worth_naming():
    """On the identification model's own data no held parameter gains a fifth of GAIN_FLOOR
    (chance gains: a few nats): the warning (were the checks to fail by chance) says no held
    parameter explains it."""
    settings = InferenceSettings(free=("EI", "rhoA"))
    problem = problem_of([])
    x, cov = posterior_fit(problem, settings)
    ranked = rank_culprits(problem, settings, x, cov)
    print(f"\n[correct model] largest gain {ranked[0].describe()}")
    assert ranked[0].gain < 0.2 * GAIN_FLOOR
    assert all(c.gain >= 0.0 for c in ranked)
    assert culprit_phrases(ranked)[0].startswith("no held parameter explains it")


def test_candidates_are_the_held_parameters_and_the_axle_pairs():
    model = load_model("paper2021")
    groups = candidate_groups(model, ("EI", "rhoA", "k_s1"))
    assert ("c_u1", "c_u2") in groups and ("k_rot1", "k_rot2") in groups
    singles = {g[0] for g in groups if len(g) == 1}
    assert {"gain_z_s1", "speed_scale", "delay_body", "damping_ratio", "m_s"} <= singles
    assert "k_s1" not in singles and not any(g[0].startswith(("EI", "rhoA")) for g in groups)
    assert "I_s" not in singles  # enters no input profile: its likelihood is constant


def test_several_vehicle_values_are_told_to_be_freed_together():
    """A vehicle off in several values shows as several single values each absorbing part
    (measured: k_s1, c_s2, m_s off -> c_s1 and c_s2 named): the phrase says so."""
    from vbi_bayes.posterior.culprits import Culprit

    ranked = [Culprit(("c_s1",), 18296.0, 0.9, "", True),
              Culprit(("c_s2",), 16843.0, 0.9, "", True),
              Culprit(("gain_z_u2",), 2511.0, 1.01, "", False)]  # fmt: skip
    text = culprit_phrases(ranked)[0]
    assert text.startswith("free c_s1 (log L +18,296 or more at 0.9), or c_s2")
    assert "gain_z_u2" not in text and "free the vehicle's together" in text
    one = culprit_phrases([ranked[0], ranked[2]])[0]
    assert "together" not in one
