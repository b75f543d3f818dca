"""Samplers behind one interface (`base.Sampler`), registered here by name.

auto (the cheapest exact-enough sampler, chosen after the likelihood scan: `auto`), emcee,
mcmc (emcee with the modes of a likelihood scan and mode-jump moves), pt (parallel
tempering, eryn), dynesty (nested sampling), grid (the exact grid posterior of one or two
parameters) and importance (PSIS-corrected importance sampling from the modes' Gaussian fits).
eryn and dynesty are plain dependencies of the package, so every sampler is always offered.
"""

from vbi_bayes.samplers import auto, dynesty, grid, importance, pt
from vbi_bayes.samplers.base import SamplerResult, Target
from vbi_bayes.samplers.emcee import sampler as emcee_sampler
from vbi_bayes.samplers.registry import (
    SAMPLERS,
    get_sampler,
    is_markov,
    register,
    sampler_names,
    unregister,
)

# Each module's one instance, in the order `sample --help` lists them.
_BUILT_IN = (auto.SAMPLER, emcee_sampler.SAMPLER, emcee_sampler.MCMC, pt.SAMPLER,
             dynesty.SAMPLER, grid.SAMPLER, importance.SAMPLER)  # fmt: skip
for _sampler in _BUILT_IN:
    register(_sampler)

__all__ = [
    "SAMPLERS",
    "SamplerResult",
    "Target",
    "get_sampler",
    "is_markov",
    "register",
    "sampler_names",
    "unregister",
]
