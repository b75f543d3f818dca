"""Samplers behind one interface (`base.Sampler`), registered here by name.

auto (emcee with the modes of a likelihood scan and mode-jump moves), emcee, pt (parallel
tempering, eryn), dynesty (nested sampling) and grid (the exact grid posterior of one or two
parameters). eryn and dynesty are plain dependencies of the package, so every sampler is
always offered.
"""

from vbi_bayes.samplers.base import SamplerResult, Target
from vbi_bayes.samplers.dynesty import DynestySampler
from vbi_bayes.samplers.emcee.sampler import AutoSampler, EmceeSampler
from vbi_bayes.samplers.grid import GridSampler
from vbi_bayes.samplers.pt import PTSampler
from vbi_bayes.samplers.registry import (
    SAMPLERS,
    get_sampler,
    is_markov,
    register,
    sampler_names,
    unregister,
)

for _sampler in (AutoSampler(), EmceeSampler(), PTSampler(), DynestySampler(), GridSampler()):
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
