"""Fixtures shared by the test modules: the paper scenario and its noise-free simulation."""

from __future__ import annotations

import pytest

from vbi_bayes.config import load_model
from vbi_bayes.simulation import simulate


@pytest.fixture(scope="session")
def model():
    """The preset paper2021 model."""
    return load_model("paper2021")


@pytest.fixture(scope="session")
def sim(model):
    """The noise-free simulation of the paper scenario (simulated once per test run)."""
    return simulate(model)
