"""Samplers behind one interface (`base.Sampler`), registered here by name.

auto (emcee with the modes of a likelihood scan and mode-jump moves), emcee, pt (parallel
tempering, eryn), dynesty (nested sampling) and grid (the exact grid posterior of one or two
parameters). eryn and dynesty are plain dependencies of the package, so every sampler is
always offered.
"""

from vbi_bayes.samplers import dynesty, grid, pt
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
_BUILT_IN = (emcee_sampler.AUTO, emcee_sampler.SAMPLER, pt.SAMPLER, dynesty.SAMPLER, grid.SAMPLER)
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
