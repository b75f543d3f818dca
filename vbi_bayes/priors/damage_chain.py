"""The damage prior with contiguous zones: a Markov chain on the elements' indicators.

`MostlyIntact` (``damage``) makes every element damaged or not independently, so it prefers
one element carrying a zone's loss to two sharing it (a-priori weight^2 against weight for
one). Damage comes in zones (a crack, corrosion, a bearing) that span neighbouring elements.
`DamageChain` (dist ``"damage_chain"``) keeps `MostlyIntact`'s two components per element
(intact: h ~ Normal(1, sigma); damaged: reduction uniform on [0, max_reduction]; both on
[1 - max_reduction, upper]) but draws the indicators z_1..z_n (damaged / intact, element 1
at the beam's start) as a stationary two-state Markov chain along the beam:

    P(z_j+1 damaged | z_j damaged) = stay,
    P(z_j+1 damaged | z_j intact)  = weight (1 - stay) / (1 - weight),

so P(z_j damaged) = weight for every j: each element's marginal prior is exactly
``damage:weight:sigma:max_reduction:upper`` (the same prior P(damaged) to read a posterior
against), and only the joint differs. A damaged run lasts 1 / (1 - stay) elements on
average (`DEFAULT_STAY` = 0.75: 4 elements; state it with the element length: 2 m on 0.5 m
elements); stay = weight is the independent `MostlyIntact`. The joint density of h_1..h_n is
the chain's sum over the 2^n indicator paths, by the forward recursion (`joint_logpdf`).

Spec ``damage_chain:weight:sigma:max_reduction:upper:stay`` on the columns EI_1..EI_n
(consecutive elements, the same values): `DamageChainPriorSet` is the `PriorSet` that joins
them into one chain (`chained` makes it from a `PriorSet`). A single column's `logpdf`,
`cdf`, `ppf` and `sample` are its marginal (`MostlyIntact`'s).
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np
from scipy import special

from vbi_bayes.errors import ConfigError
from vbi_bayes.priors.damage import MostlyIntact
from vbi_bayes.priors.distributions import Prior
from vbi_bayes.priors.prior_set import PriorSet

__all__ = ["DEFAULT_STAY", "DamageChain", "DamageChainPriorSet", "chained"]

#: P(the next element is damaged | this one is): a damaged run of 4 elements on average.
DEFAULT_STAY = 0.75


@dataclasses.dataclass(frozen=True)
class DamageChain(MostlyIntact):
    """`MostlyIntact` per element, its damaged / intact indicators a Markov chain along the
    beam (module docstring). Spec ``damage_chain:weight:sigma:max_reduction:upper:stay``."""

    stay: float
    dist: ClassVar[str] = "damage_chain"

    def _validate(self) -> None:
        super()._validate()
        self._require(0 < self.stay < 1, f"stay must be in (0, 1) (got {self.stay})")
        # P(intact -> damaged) = weight (1 - stay) / (1 - weight) must be a probability.
        self._require(
            self.weight * (1 - self.stay) < 1 - self.weight,
            f"stay must exceed 1 - (1 - weight) / weight = "
            f"{1 - (1 - self.weight) / self.weight:g} (got {self.stay})",
        )

    @property
    def log_transition(self) -> np.ndarray:
        """log P(z_j+1 = b | z_j = a), rows a, columns b (0 intact, 1 damaged)."""
        up = self.weight * (1 - self.stay) / (1 - self.weight)
        return np.log([[1 - up, up], [1 - self.stay, self.stay]])

    @property
    def log_initial(self) -> np.ndarray:
        """log P(z_1), the stationary distribution (intact, damaged)."""
        return np.log([1 - self.weight, self.weight])

    def log_components(self, h: np.ndarray) -> np.ndarray:
        """log densities (..., 2) of h (...) under the intact and the damaged component."""
        h = np.asarray(h, dtype=float)
        return np.stack([self._intact.logpdf(h), self._damaged.logpdf(h)], axis=-1)

    def joint_logpdf(self, h: np.ndarray) -> np.ndarray:
        """log density of rows h (..., n) of consecutive elements' multipliers (forward
        recursion over the indicator chain; -inf outside the support)."""
        e = self.log_components(h)
        T = self.log_transition
        a = self.log_initial + e[..., 0, :]
        for j in range(1, e.shape[-2]):
            a = special.logsumexp(a[..., :, None] + T, axis=-2) + e[..., j, :]
        return special.logsumexp(a, axis=-1)

    def sample_joint(self, rng: np.random.Generator, size: int, n: int) -> np.ndarray:
        """``size`` joint draws (size, n) of n consecutive elements: the indicator chain,
        then each element from its component."""
        up = self.weight * (1 - self.stay) / (1 - self.weight)
        z = np.empty((size, n), dtype=bool)
        z[:, 0] = rng.random(size) < self.weight
        for j in range(1, n):
            z[:, j] = rng.random(size) < np.where(z[:, j - 1], self.stay, up)
        damaged = self._damaged.sample(rng, (size, n))
        return np.where(z, damaged, self._intact.sample(rng, (size, n)))


_ELEMENT = re.compile(r"EI_(\d+)$")


class DamageChainPriorSet(PriorSet):
    """A `PriorSet` whose `DamageChain` columns (EI_j of consecutive elements j, one set of
    values) are one chain: their joint density replaces the sum of their marginals."""

    def __init__(self, priors: Mapping[str, Prior | Mapping[str, Any] | str]) -> None:
        super().__init__(priors)
        chain = [(n, p) for n, p in self.items() if isinstance(p, DamageChain)]
        if not chain:
            raise ConfigError("damage_chain: no column has the damage_chain prior")
        elements = []
        for name, _ in chain:
            match = _ELEMENT.match(name)
            if match is None:
                raise ConfigError(f"prior for {name!r}: damage_chain is a prior of the "
                                  "per-element EI_j columns")  # fmt: skip
            elements.append(int(match.group(1)))
        if len({p for _, p in chain}) != 1:
            raise ConfigError("damage_chain: every EI_j column of the chain needs the same "
                              "values (one chain along the beam)")  # fmt: skip
        order = np.argsort(elements)
        if np.any(np.diff(np.sort(elements)) != 1):
            raise ConfigError(f"damage_chain: its columns must be consecutive elements (got "
                              f"EI_{', EI_'.join(map(str, sorted(elements)))})")  # fmt: skip
        self.chain: DamageChain = chain[0][1]
        #: the chain's columns, in element order along the beam
        self.chain_columns = [self.names.index(chain[k][0]) for k in order]
        self._others = [i for i in range(self.ndim) if i not in self.chain_columns]

    def logpdf(self, theta: np.ndarray) -> np.ndarray:
        """The other columns' independent priors plus the chain's joint density."""
        theta = self._columns(theta, "theta")
        out = self.chain.joint_logpdf(theta[..., self.chain_columns])
        for i in self._others:
            out = out + self[self.names[i]].logpdf(theta[..., i])
        return out

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n joint draws: the chain's columns jointly, the others independently."""
        draws = super().sample(rng, n)
        draws[:, self.chain_columns] = self.chain.sample_joint(rng, n, len(self.chain_columns))
        return draws

    def ppf(self, u: np.ndarray) -> np.ndarray:
        raise ConfigError("a damage_chain prior has no prior transform: its columns are not "
                          "independent (use emcee, not dynesty)")  # fmt: skip

    def cdf(self, theta: np.ndarray) -> np.ndarray:
        raise ConfigError("a damage_chain prior has no joint cdf of independent columns")


def chained(priors: PriorSet) -> PriorSet:
    """``priors`` as a `DamageChainPriorSet` where a column has the damage_chain prior (its
    columns then one chain), else ``priors`` itself."""
    if any(isinstance(p, DamageChain) for p in priors.values()):
        return DamageChainPriorSet(dict(priors))
    return priors
