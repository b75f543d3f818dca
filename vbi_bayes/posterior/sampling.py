"""Ensemble MCMC (emcee) of a posterior = PriorSet x vectorised log-likelihood: the library
entry point `run_sampler`, kept for callers of the API before the samplers had a registry.

The pieces live in their own modules: the emcee sampler (`samplers.emcee`: settings, the K
lockstep ensembles, the stop rule), moves (`moves`), the checkpoint file (`checkpoint`), the
convergence checks (`convergence`) and the DataTree builder shared by every sampler (`tree`).
"""

from __future__ import annotations

from collections.abc import Mapping

import xarray as xr

from vbi_bayes.posterior.tree import N_PRIOR_DRAWS, build_tree
from vbi_bayes.priors.prior_set import PriorSet
from vbi_bayes.samplers.base import LogLikelihood, Target
from vbi_bayes.samplers.emcee.moves import MOVE_SETS, SnookerMove
from vbi_bayes.samplers.emcee.sampler import INITS, EmceeSampler, SamplerSettings

__all__ = [
    "INITS",
    "MOVE_SETS",
    "N_PRIOR_DRAWS",
    "RUN_ATTRS",
    "SamplerSettings",
    "SnookerMove",
    "run_sampler",
]

# Root attributes of an emcee run's tree, besides the caller's.
RUN_ATTRS = (
    "vbi_bayes_version",
    "created",
    "sampler",
    "markov_chains",
    "free_parameters",
    "priors",
    "nwalkers",
    "n_ensembles",
    "steps",
    "burn_in",
    "thin",
    "moves",
    "seed",
    "tau",
    "tau_per_ensemble",
    "acceptance_fraction",
    "rhat_ensembles",
    "stuck_walkers",
    "stop_rule",
    "stopped_by",
    "checks",
    "converged",
    "run_warnings",
    "evaluations",
    "wall_s",
)


# Root attributes of an emcee run under the precision stop rule ("ess") only, and of the
# auto sampler's choice (`samplers.auto`).
PRECISION_ATTRS = ("ess_target", "quantile_mcse_target", "precision", "auto_choice",
                   "auto_reason", "auto_grid_cost", "auto_importance")  # fmt: skip


def check_attrs(attrs: Mapping[str, object]) -> dict[str, object]:
    """The caller's extra root attributes: plain str/int/float, no run attribute redefined."""
    extra = dict(attrs or {})
    clash = sorted(set(extra) & {*RUN_ATTRS, *PRECISION_ATTRS})
    if clash:
        raise ValueError(f"attrs may not redefine the run attributes {clash}")
    for key, value in extra.items():
        # what NetCDF attributes hold; structured values belong in JSON strings
        if (
            not isinstance(key, str)
            or isinstance(value, bool)
            or not isinstance(value, (str, int, float))
        ):
            raise ValueError(f"attrs[{key!r}] must be a str, int or float (got {value!r})")
    return extra


def run_sampler(
    log_likelihood: LogLikelihood,
    priors: PriorSet,
    settings: SamplerSettings,
    *,
    attrs: Mapping[str, str | int | float] | None = None,
    observed: xr.Dataset | None = None,
) -> xr.DataTree:
    """Sample the posterior prior x likelihood with emcee; return an ArviZ-style DataTree.

    `log_likelihood` maps an array (n, ndim) to (n,) values (-inf allowed) and is called only
    on rows inside the prior support. The tree has groups posterior, sample_stats, prior and
    (when `observed` is given) observed_data; its root attributes (`RUN_ATTRS`) describe the
    run, and every key of `attrs` is added to them.
    """
    extra = check_attrs(attrs or {})
    result = EmceeSampler().run(
        Target(log_likelihood, priors),
        settings,
        seed=settings.seed,
        checkpoint=settings.checkpoint,
        resume=settings.resume,
        progress=settings.progress,
    )
    return build_tree(result, priors, seed=settings.seed, attrs=extra, observed=observed)
