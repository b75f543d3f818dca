"""The sampled posterior agrees with the exact posterior on a grid from the same likelihood."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from vbi_bayes.config import load_model
from vbi_bayes.posterior.build import build_posterior
from vbi_bayes.posterior.calibration import grid_intervals
from vbi_bayes.posterior.files import posterior_samples
from vbi_bayes.posterior.run import sample_posterior
from vbi_bayes.posterior.settings import InferenceSettings, sampler_settings
from vbi_bayes.simulation import simulate


@pytest.fixture(scope="module")
def noisy_paper():
    model = load_model("paper2021")
    noisy = dataclasses.replace(model.measurement, noise_percent=0.01)
    return model, simulate(model, warn=False).to_dataset(noisy)


@pytest.mark.slow
@pytest.mark.parametrize("free", [("rhoA",), ("EI", "rhoA")])
def test_sampler_matches_grid_posterior(noisy_paper, free):
    model, ds = noisy_paper
    settings = InferenceSettings(free=free, priors={n: "uniform:0.5:1.5" for n in free})
    post = build_posterior(ds, model, settings)
    grid = grid_intervals(post, np.ones(len(free)), prob=0.9, n=121 if len(free) == 1 else 61)
    tree = sample_posterior(
        post,
        sampler_settings(settings, nwalkers=16, max_steps=1250, min_steps=1250, progress=False,
                         burn_in=300, n_ensembles=2),
        model=model,
        sampler="mcmc",  # the scan-informed emcee (auto would take the grid or importance)
    )  # fmt: skip
    names, draws = posterior_samples(tree)
    assert tuple(names) == free
    sd = draws.std(axis=0)
    ess = draws.shape[0] / np.max([float(v) for v in _tau(tree).values()])
    lo, hi = np.quantile(draws, [0.05, 0.95], axis=0)
    # Quantile standard error of a near-Gaussian: ~ 1.7 sd / sqrt(ESS); allow 4 of them.
    tol = 4 * 1.7 * sd / np.sqrt(ess)
    np.testing.assert_array_less(np.abs(lo - grid.lower), tol)
    np.testing.assert_array_less(np.abs(hi - grid.upper), tol)
    if len(free) == 2:
        corr = np.corrcoef(draws.T)[0, 1]
        assert corr > 0.9  # the EI / rhoA ridge


def _tau(tree) -> dict[str, float]:
    import json

    return json.loads(tree.attrs["tau"])
