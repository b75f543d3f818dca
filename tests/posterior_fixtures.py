"""Synthetic posterior trees and files in the format the sampler writes, for tests.

The format: an `xarray.DataTree` with groups posterior (one variable per free parameter, dims
(chain, draw), chain = ensemble * nwalkers + walker), sample_stats (lp, log_likelihood,
log_prior) and prior (dims (chain=1, draw)), and the run facts as root attributes, JSON strings
where structured.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import scipy.signal
import xarray as xr

DEFAULT_PRIOR = {"dist": "uniform", "lower": 0.5, "upper": 2.0}


def ar1_draws(
    rng: np.random.Generator,
    n_chains: int,
    n_draws: int,
    rho: float,
    *,
    loc: float | np.ndarray = 0.0,
    scale: float = 1.0,
) -> np.ndarray:
    """Stationary AR(1) chains (n_chains, n_draws) with lag-1 autocorrelation `rho`.

    Each chain has marginal N(loc, scale^2); `loc` may be one value per chain. rho = 0 gives
    iid draws.
    """
    noise = rng.standard_normal((n_chains, n_draws))
    noise[:, 0] /= np.sqrt(1 - rho**2)  # start in the stationary distribution
    chains = scipy.signal.lfilter([np.sqrt(1 - rho**2)], [1.0, -rho], noise, axis=1)
    return np.reshape(loc, (-1, 1)) + scale * chains


def prior_draws(rng: np.random.Generator, spec: Mapping[str, Any], n: int) -> np.ndarray:
    """Draws from a prior spec: {"dist": "uniform", "lower", "upper"} or normal (mu, sigma)."""
    if spec["dist"] == "uniform":
        return rng.uniform(spec["lower"], spec["upper"], n)
    if spec["dist"] == "normal":
        return rng.normal(spec["mu"], spec["sigma"], n)
    raise ValueError(f"fixture cannot draw from prior {spec}")


def make_posterior_tree(
    draws: Mapping[str, np.ndarray],
    *,
    nwalkers: int,
    n_ensembles: int = 1,
    priors: Mapping[str, Mapping[str, Any]] | None = None,
    truths: Mapping[str, float] | None = None,
    tau: Mapping[str, float] | None = None,
    acceptance: np.ndarray | None = None,
    converged: bool = True,
    steps: list[int] | None = None,
    seed: int = 0,
    drop_groups: tuple[str, ...] = (),
) -> xr.DataTree:
    """A posterior tree holding `draws` (name -> (chain, draw) array) and plausible run facts.

    Unset facts get defaults that pass every diagnostic: tau = 1, steps = 100 * draws,
    acceptance 0.3, uniform(0.5, 2) priors. `drop_groups` leaves groups out (to test errors).
    """
    rng = np.random.default_rng(seed)
    names = list(draws)
    n_chains, n_draws = next(iter(draws.values())).shape
    priors = {n: dict((priors or {}).get(n, DEFAULT_PRIOR)) for n in names}
    dims = ("chain", "draw")
    posterior = xr.Dataset({n: (dims, np.asarray(draws[n], dtype=float)) for n in names})
    log_likelihood = -0.5 * sum(((posterior[n] - 1.0) / 0.05) ** 2 for n in names)
    log_prior = xr.zeros_like(log_likelihood) - 1.0
    sample_stats = xr.Dataset(
        {
            "lp": log_likelihood + log_prior,
            "log_likelihood": log_likelihood,
            "log_prior": log_prior,
        }
    )
    prior = xr.Dataset({n: (dims, prior_draws(rng, priors[n], 4000)[None, :]) for n in names})
    groups = {"posterior": posterior, "sample_stats": sample_stats, "prior": prior}
    tree = xr.DataTree.from_dict({k: v for k, v in groups.items() if k not in drop_groups})
    if acceptance is None:
        acceptance = np.full(n_chains, 0.3)
    tree.attrs = {
        "free_parameters": json.dumps(names),
        "priors": json.dumps(priors),
        "nwalkers": nwalkers,
        "n_ensembles": n_ensembles,
        "steps": json.dumps(steps or [100 * n_draws] * n_ensembles),
        "burn_in": 50,
        "thin": 1,
        "moves": "DEMove:0.8,DESnookerMove:0.2",
        "seed": seed,
        "tau": json.dumps(dict(tau) if tau is not None else dict.fromkeys(names, 1.0)),
        "acceptance_fraction": json.dumps([float(a) for a in acceptance]),
        "converged": int(converged),
        "evaluations": n_chains * n_draws,
        "wall_s": 12.5,
        "truths": json.dumps(dict(truths or {})),
        "model_toml": '[bridge]\nspan = 20.0\n[noise]\nsigma = "free"\n',
        "likelihood": "gaussian",
        "data_file": "synthetic_run.nc",
        "vbi_bayes_version": "0.1.0",
    }
    return tree


def write_posterior(path: Path, draws: Mapping[str, np.ndarray], **kwargs: Any) -> Path:
    """Write `make_posterior_tree(draws, **kwargs)` to `path` (NetCDF, h5netcdf); return path."""
    make_posterior_tree(draws, **kwargs).to_netcdf(path, engine="h5netcdf")
    return Path(path)
