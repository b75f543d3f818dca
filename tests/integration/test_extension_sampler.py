"""A sampler from outside the package: registered from this file, run by `vbi-bayes sample`.

The toy sampler is importance sampling from the prior (draws from the prior, weights
proportional to the likelihood, resampled): plainly right, slow in many dimensions, enough in
one. Its posterior of rhoA must agree with the exact grid sampler's on the same record within
its Monte Carlo error, through the same command line, file and diagnostics as the built-ins.
"""

from __future__ import annotations

import contextlib
import io
from typing import Any

import numpy as np
import pytest
import xarray as xr

from vbi_bayes import cli
from vbi_bayes.posterior.diagnostics import summarize
from vbi_bayes.posterior.files import load_posterior
from vbi_bayes.samplers import SamplerResult, Target, register, unregister
from vbi_bayes.samplers.base import SamplerDefaults

N_DRAWS = 6000


class PriorImportance(SamplerDefaults):
    """Importance sampling from the prior, resampled into equally weighted draws."""

    name = "toy-importance"
    library = ("vbi_bayes-tests", "1")

    def settings(self, options: dict[str, Any]) -> int:
        return int(options.get("draws", N_DRAWS))

    def run(
        self, target: Target, settings: int, *, seed: int, start=None, **_: Any
    ) -> SamplerResult:
        rng = np.random.default_rng(seed)
        theta = target.priors.sample(rng, settings)
        log_l = np.asarray(target.log_likelihood(theta), float)
        weights = np.exp(log_l - log_l.max())
        weights /= weights.sum()
        pick = rng.choice(settings, size=settings, p=weights)
        log_prior = target.priors.logpdf(theta)
        weighted = xr.Dataset(
            {name: ("sample", theta[:, i]) for i, name in enumerate(target.names)}
            | {"weight": ("sample", weights), "log_likelihood": ("sample", log_l)}
        )
        ess = float(1.0 / np.sum(weights**2))
        return SamplerResult(
            sampler=self.name,
            draws=theta[pick][None],
            log_likelihood=log_l[pick][None],
            log_prior=log_prior[pick][None],
            n_ensembles=1,
            converged=ess > 200,
            checks={"importance_ess": ess > 200},
            facts={"importance_ess": ess},
            evaluations=settings,
            weighted=weighted,
        )


@pytest.fixture
def toy_sampler():
    register(PriorImportance())
    yield "toy-importance"
    unregister("toy-importance")


def run(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


def test_a_registered_sampler_runs_through_sample(tmp_path, toy_sampler):
    data = tmp_path / "d.nc"
    assert run(["simulate", "paper2021", "-o", data, "--noise", "1",
                "--set", "scenario.duration=4.0"])[0] == 0  # fmt: skip
    common = ["sample", data, "--free", "rhoA", "--no-progress", "--sample-seed", 3]
    code, out, err = run([*common, "--sampler", toy_sampler, "-o", tmp_path / "toy.nc"])
    assert code == 0, err
    assert f"sampler {toy_sampler}, converged 1" in out
    code, _, err = run([*common, "--sampler", "grid", "-o", tmp_path / "grid.nc"])
    assert code == 0, err
    toy, grid = load_posterior(tmp_path / "toy.nc"), load_posterior(tmp_path / "grid.nc")
    assert toy.attrs["sampler"] == toy_sampler and toy.attrs["markov_chains"] == 0
    assert toy["posterior"].attrs["inference_library"] == "vbi_bayes-tests"
    x_toy = toy["posterior"]["rhoA"].values.ravel()
    x_grid = grid["posterior"]["rhoA"].values.ravel()
    ess = float(toy.attrs["importance_ess"])
    # the record at 1 % noise leaves rhoA wide: the test is not one of a prior-sized spike
    assert 0.02 < x_grid.std() < 0.3 and ess > 200
    mc_error = x_grid.std() / np.sqrt(ess)
    assert abs(x_toy.mean() - x_grid.mean()) < 4 * mc_error
    assert abs(x_toy.std() - x_grid.std()) < 0.15 * x_grid.std()
    # the diagnostics read the registry: no R-hat or tau for resampled points
    assert not summarize(toy).attrs["is_mcmc"]


def test_an_unregistered_name_is_a_one_line_error(tmp_path):
    data = tmp_path / "d.nc"
    assert run(["simulate", "paper2021", "-o", data, "--set", "scenario.duration=4.0"])[0] == 0
    code, _, err = run(["sample", data, "--sampler", "toy-importance", "-o", tmp_path / "p.nc"])
    assert code == 2
    assert err.count("\n") == 1 and "--sampler" in err and "toy-importance" in err
    assert not (tmp_path / "p.nc").exists()
