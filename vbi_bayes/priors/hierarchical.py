"""A population prior: passes of different vehicles, their parameters tied (hierarchical).

Crowdsourced passes come from different vehicles. With a vehicle parameter free per pass
(``k_s1@1``, ``k_s1@2``, ... in `likelihood.multipass`: multipliers of the nominal model's
value), the per-pass values are modelled as draws from one population, log-normal in the
multiplier,

    log m_k ~ Normal(log median, spread^2), truncated to the members' box [lo, hi],

whose median and spread are themselves free, with their own (hyper-)priors: the columns
``NAME.median`` (a multiplier: the population's typical vehicle) and ``NAME.spread`` (the sd
of log m, about the population's relative sd). The density of the members given the
hyper-parameters is normalised over the box (the truncated log-normal's mass enters), so the
hyper-parameters' posterior is exact however near the box the population comes.

`HierarchicalPriorSet` is a `PriorSet` whose log density adds these joint terms to the
independent priors of its columns (the members' own priors should be flat over their box:
the population is then their whole prior); `sample` draws ancestrally (hyper-parameters, then
members). It has no prior transform (`ppf`): nested sampling needs independent columns.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import special, stats

from vbi_bayes.errors import ConfigError
from vbi_bayes.priors.distributions import Prior, Uniform
from vbi_bayes.priors.prior_set import PriorSet

__all__ = [
    "DEFAULT_MEDIAN",
    "DEFAULT_SPREAD",
    "HierarchicalPriorSet",
    "Population",
    "population_names",
    "population_prior",
]

_LOG_SQRT_2PI = 0.5 * np.log(2.0 * np.pi)


def population_names(parameter: str) -> tuple[str, str]:
    """The hyper-parameter columns of a vehicle parameter's population: (median, spread)."""
    return f"{parameter}.median", f"{parameter}.spread"


@dataclass(frozen=True)
class Population:
    """The per-pass columns ``members`` of one vehicle parameter, log-normal around the
    columns ``median`` and ``spread`` (see the module docstring), truncated to [lo, hi]."""

    parameter: str
    members: tuple[str, ...]
    lo: float
    hi: float

    @property
    def median(self) -> str:
        return population_names(self.parameter)[0]

    @property
    def spread(self) -> str:
        return population_names(self.parameter)[1]

    def logpdf(self, members: np.ndarray, median: np.ndarray, spread: np.ndarray) -> np.ndarray:
        """log p(members | median, spread): members (..., K), median and spread (...)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            mu, s = np.log(median)[..., None], spread[..., None]
            x = np.log(members)
            z = (x - mu) / s
            # the truncated log-normal's mass in [lo, hi], per member
            mass = special.ndtr((np.log(self.hi) - mu) / s) - special.ndtr(
                (np.log(self.lo) - mu) / s
            )
            term = -0.5 * z * z - np.log(s) - _LOG_SQRT_2PI - x - np.log(mass)
            inside = (members >= self.lo) & (members <= self.hi) & (s > 0) & (mu > -np.inf)
            out = np.sum(np.where(inside, term, -np.inf), axis=-1)
        return np.where(np.isfinite(out), out, -np.inf)

    def draw(self, rng: np.random.Generator, median: np.ndarray, spread: np.ndarray) -> np.ndarray:
        """Members (n, K) given hyper-parameter rows (n,)."""
        mu, s = np.log(median)[:, None], spread[:, None]
        a, b = (np.log(self.lo) - mu) / s, (np.log(self.hi) - mu) / s
        shape = (median.size, len(self.members))
        return np.exp(stats.truncnorm.rvs(a, b, loc=mu, scale=s, size=shape, random_state=rng))


class HierarchicalPriorSet(PriorSet):
    """Independent priors of every column plus the joint terms of populations.

    priors: every column's own prior (members: flat over the box, e.g. uniform 0.5..1.5;
    ``NAME.median`` and ``NAME.spread``: the hyper-priors); populations: vehicle parameter
    -> its per-pass member columns. The box of a population is its members' prior support
    (all members alike)."""

    def __init__(
        self,
        priors: Mapping[str, Prior | Mapping[str, Any] | str],
        populations: Mapping[str, Sequence[str]],
    ) -> None:
        super().__init__(priors)
        self.populations: list[Population] = []
        self._index: list[tuple[list[int], int, int]] = []
        for parameter, members in populations.items():
            members = tuple(members)
            needed = [*members, *population_names(parameter)]
            missing = [n for n in needed if n not in self.names]
            if not members or missing:
                raise ConfigError(
                    f"population of {parameter}: "
                    + (f"no column {missing[0]!r} among the priors" if missing else "no members")
                )
            supports = {self[n].support for n in members}
            if len(supports) != 1 or not all(isinstance(self[n], Uniform) for n in members):
                raise ConfigError(
                    f"population of {parameter}: its members ({', '.join(members)}) need one "
                    "flat prior (uniform, the same bounds): the population is their prior"
                )
            lo, hi = supports.pop()
            if lo <= 0:
                raise ConfigError(f"population of {parameter}: a log-normal population needs "
                                  f"members > 0 (their prior's lower bound is {lo})")  # fmt: skip
            pop = Population(parameter, members, lo, hi)
            self.populations.append(pop)
            cols = [self.names.index(n) for n in members]
            self._index.append((cols, self.names.index(pop.median), self.names.index(pop.spread)))

    def logpdf(self, theta: np.ndarray) -> np.ndarray:
        """The independent priors' log density plus each population's log p(members |
        median, spread), less the members' flat log density (a constant, -log(hi - lo)
        each): the population is their whole prior, so the joint density is normalised, as
        the proposals that mix it with Gaussians (importance sampling, mode jumps) need."""
        theta = np.asarray(theta, dtype=float)
        out = super().logpdf(theta)
        for pop, (cols, m, s) in zip(self.populations, self._index, strict=True):
            flat = len(cols) * np.log(pop.hi - pop.lo)
            out = out + pop.logpdf(theta[..., cols], theta[..., m], theta[..., s]) + flat
        return out

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n joint draws: the hyper-parameters (and every other column) from their priors,
        then each population's members given them."""
        draws = super().sample(rng, n)
        for pop, (cols, m, s) in zip(self.populations, self._index, strict=True):
            draws[:, cols] = pop.draw(rng, draws[:, m], draws[:, s])
        return draws

    def ppf(self, u: np.ndarray) -> np.ndarray:
        raise ConfigError("a hierarchical (population) prior has no prior transform: its "
                          "columns are not independent (use emcee, not dynesty)")  # fmt: skip

    def cdf(self, theta: np.ndarray) -> np.ndarray:
        raise ConfigError("a hierarchical (population) prior has no joint cdf of independent "
                          "columns")  # fmt: skip


#: The default hyper-priors of a population (`population_prior`).
DEFAULT_MEDIAN = "uniform:0.7:1.3"
DEFAULT_SPREAD = "loguniform:0.005:0.5"


def _per_parameter(value: Any, parameter: str) -> Any:
    """`value` itself, or its entry for `parameter` where it is a mapping per parameter (a
    prior's own spec, ``{"dist": ...}``, has no parameter's name as a key)."""
    return value[parameter] if isinstance(value, Mapping) and parameter in value else value


def population_prior(
    names: Sequence[str],
    parameters: Sequence[str],
    priors: Mapping[str, Prior | Mapping[str, Any] | str],
    box: tuple[float, float] | Mapping[str, tuple[float, float]] = (0.5, 1.5),
    median: Prior | str | Mapping[str, Prior | str] = DEFAULT_MEDIAN,
    spread: Prior | str | Mapping[str, Prior | str] = DEFAULT_SPREAD,
) -> HierarchicalPriorSet:
    """The prior of a multi-pass posterior's columns `names` (``MultiPassLikelihood.names``)
    with each vehicle parameter of `parameters` (``k_s1``: its columns ``k_s1@1``, ...) tied
    by a population: members uniform over `box`, then the log-normal population; its
    hyper-parameters appended (``k_s1.median``, ``k_s1.spread``, in that order after every
    column of `names`) with the hyper-priors `median` (a multiplier) and `spread` (sd of the
    log; log-uniform: no scale preferred). `box`, `median` and `spread` are one for every
    parameter or a mapping parameter -> its own. `priors`: every other column's prior."""
    columns: dict[str, Prior | Mapping[str, Any] | str] = {}
    populations: dict[str, list[str]] = {p: [] for p in parameters}
    for name in names:
        base, at, k = name.partition("@")
        if at and base in populations and k.isdigit():
            populations[base].append(name)
            columns[name] = Uniform(*_per_parameter(box, base))
        elif name in priors:
            columns[name] = priors[name]
        else:
            raise ConfigError(f"population prior: no prior for {name!r}")
    for parameter in parameters:
        if not populations[parameter]:
            raise ConfigError(f"population of {parameter}: no per-pass column "
                              f"{parameter}@k among {', '.join(names)}")  # fmt: skip
        m, s = population_names(parameter)
        columns[m] = _per_parameter(median, parameter)
        columns[s] = _per_parameter(spread, parameter)
    return HierarchicalPriorSet(columns, populations)
