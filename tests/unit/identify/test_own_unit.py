"""Parameters free in their own unit (identify/parameters.py): a nominal value of 0, where a
multiplier means nothing (the tyre damping of a spring-only tyre), makes the parameter's value
the physical one, 0 at the nominal model, with a default range per unit (0..5000 N s/m for a
damper). Every other parameter stays a multiplier."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest

from vbi_bayes.config import load_model
from vbi_bayes.errors import ConfigError
from vbi_bayes.identify.fit import _bounds
from vbi_bayes.identify.parameters import ParameterSpace, in_own_unit, own_unit_range
from vbi_bayes.posterior.diagnostics import ci_columns
from vbi_bayes.posterior.run import parameter_units
from vbi_bayes.posterior.settings import DEFAULT_PRIOR, default_prior
from vbi_bayes.priors.distributions import Uniform
from vbi_bayes.reporting.posterior_report import physical_values

PAPER = load_model("paper2021")


def damped(c1, c2=0.0):
    return dataclasses.replace(PAPER, vehicle=dataclasses.replace(PAPER.vehicle, c_u1=c1, c_u2=c2))


def test_zero_nominal_is_free_in_its_own_unit():
    space = ParameterSpace(PAPER, ["EI", "c_u1", "c_u2", "k_u1"])
    assert space.own_unit == (False, True, True, False)
    np.testing.assert_array_equal(space.nominal(), [1.0, 0.0, 0.0, 1.0])
    phys = space.physical(np.array([[1.1, 800.0, 0.0, 0.9], [1.0, -1.0, 5.0, 1.0]]))
    np.testing.assert_array_equal(phys.vehicle["c_u1"], [800.0, -1.0])
    np.testing.assert_array_equal(phys.vehicle["c_u2"], [0.0, 5.0])
    np.testing.assert_allclose(phys.vehicle["k_u1"], [0.9 * 6e4, 6e4])
    np.testing.assert_allclose(phys.EI[:, 0], [1.1 * 1.56e11, 1.56e11])
    np.testing.assert_array_equal(phys.valid, [True, False])  # a negative damper
    # A damped model's c_u1 is a multiplier as every other parameter.
    space = ParameterSpace(damped(1000.0), ["c_u1", "c_u2"])
    assert space.own_unit == (False, True)
    np.testing.assert_array_equal(space.physical(np.array([[1.2, 300.0]])).vehicle["c_u1"],
                                  [1200.0])  # fmt: skip
    # A zero damping ratio: its own unit (a ratio) too.
    undamped_bridge = dataclasses.replace(PAPER.bridge, damping_ratio=0.0)
    bridge0 = dataclasses.replace(PAPER, bridge=undamped_bridge)
    space = ParameterSpace(bridge0, ["damping_ratio"])
    assert space.own_unit == (True,)
    np.testing.assert_array_equal(space.physical(np.array([[0.03]])).damping_ratio, [0.03])


def test_default_priors_and_bounds():
    assert own_unit_range("c_u1") == (0.0, 5000.0)
    assert default_prior(PAPER, "c_u1") == Uniform(0.0, 5000.0)
    assert default_prior(PAPER, "c_u2@1") == Uniform(0.0, 5000.0)
    assert default_prior(PAPER, "EI") == DEFAULT_PRIOR
    assert default_prior(damped(1000.0), "c_u1") == DEFAULT_PRIOR
    assert not in_own_unit(PAPER, "sigma")
    with pytest.raises(ConfigError, match="give it a prior"):
        own_unit_range("d3")  # a length has no default range
    b = _bounds(("EI", "c_u1"), None, {"c_u1": own_unit_range("c_u1")})
    np.testing.assert_array_equal(b, [[0.5, 1.5], [0.0, 5000.0]])


def test_report_and_posterior_file_show_the_physical_value():
    lb, ub = ci_columns(0.9)
    summary = pd.DataFrame(
        {"mean": [1.001, 1012.0], "sd": [0.004, 55.0], lb: [0.995, 920.0], ub: [1.007, 1100.0]},
        index=["EI", "c_u1"],
    )
    lines = physical_values(summary, {"EI": (1.56e11, "N m^2"), "c_u1": (0.0, "N s/m")})
    assert lines[0].startswith("EI = 1.56e+11 N m^2 x 1.001 = 1.5616e+11 N m^2")
    assert lines[1] == "c_u1 = 1012 N s/m (sd 55 N s/m; 90%: 920 .. 1100 N s/m; in its own unit)"
    units = parameter_units(PAPER, ["EI", "rhoA", "c_u1", "c_u2", "sigma"])
    assert units == {"EI": "multiplier", "rhoA": "multiplier", "c_u1": "N s/m", "c_u2": "N s/m"}


def test_truth_of_a_simulated_dataset_is_its_physical_value():
    from vbi_bayes.identify.scan import true_multipliers
    from vbi_bayes.posterior.build import _true_multiplier
    from vbi_bayes.simulation import simulate

    true = damped(1000.0, 1200.0)
    true = dataclasses.replace(true, scenario=dataclasses.replace(true.scenario, duration=0.5))
    ds = simulate(true, warn=False).to_dataset()
    assert _true_multiplier(ds, PAPER, "c_u1") == 1000.0
    assert _true_multiplier(ds, PAPER, "EI") == 1.0
    assert _true_multiplier(ds, damped(500.0), "c_u1") == 2.0  # a multiplier of 500
    assert true_multipliers(ds, PAPER, ["EI", "c_u1", "c_u2"]) == {
        "EI": 1.0, "c_u1": 1000.0, "c_u2": 1200.0,
    }  # fmt: skip
