"""Priors of the free parameters: the distributions, the registry of their specs, `PriorSet`.

The distributions include the damage priors (`MostlyIntact`, and `DamageChain`: its indicators
a Markov chain along the beam, joined by `damage_chain.DamageChainPriorSet`); `PriorSet` is the
set of all free parameters' priors.

The built-in distributions are registered here, explicitly; `register_distribution` adds a
user's own prior class (a `Prior` with its ``dist`` name) to the specs of model files and
``--prior``.
"""

from vbi_bayes.priors.damage import MostlyIntact
from vbi_bayes.priors.damage_chain import DamageChain
from vbi_bayes.priors.distributions import (
    LogNormal,
    LogUniform,
    Normal,
    Prior,
    TruncatedNormal,
    Uniform,
)
from vbi_bayes.priors.prior_set import PriorSet
from vbi_bayes.priors.registry import DISTRIBUTIONS, prior_from_spec, register_distribution

for _cls in (Uniform, LogUniform, Normal, LogNormal, TruncatedNormal, MostlyIntact, DamageChain):
    register_distribution(_cls)

__all__ = [
    "DISTRIBUTIONS",
    "DamageChain",
    "LogNormal",
    "LogUniform",
    "MostlyIntact",
    "Normal",
    "Prior",
    "PriorSet",
    "TruncatedNormal",
    "Uniform",
    "prior_from_spec",
    "register_distribution",
]
