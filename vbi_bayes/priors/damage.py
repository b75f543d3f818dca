"""The damage prior: "mostly intact" per-element EI (the damage map is `posterior.damage_map`).

The parameters are per-element EI multipliers h_j = EI_j / EI_j,ref of a reference (healthy,
or an earlier campaign's) model, so the reduction of element j is delta_j = 1 - h_j.

Prior (`MostlyIntact`, dist ``"damage"``): a bridge is mostly healthy, so each element is
intact with probability 1 - weight, and then h_j ~ Normal(1, sigma) (the uncertainty of the
reference: a design tolerance, or the spread of a baseline posterior), or damaged with
probability ``weight``, and then its reduction is uniform on [0, max_reduction] (no opinion
on the severity). This spike-and-slab mixture shrinks every element towards intact unless
the data pull it away, and it states its own prior probability of damage, so a posterior
P(damaged) can be read against it. Both components live on [1 - max_reduction, upper].

"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import numpy as np
from scipy import special

from vbi_bayes.priors.distributions import Prior, TruncatedNormal, Uniform

__all__ = ["DEFAULT_THRESHOLD", "MostlyIntact"]


# A bound on the Newton steps of the mixture's quantile (it converges in far fewer).
_MAX_NEWTON_STEPS = 100


#: The reduction d of "damaged": P(EI_j < (1 - d) EI_j,ref).
DEFAULT_THRESHOLD = 0.05


@dataclasses.dataclass(frozen=True)
class MostlyIntact(Prior):
    """Spike-and-slab prior of an EI multiplier h: with probability 1 - weight
    Normal(1, sigma), with probability weight 1 - Uniform(0, max_reduction); both restricted
    to [1 - max_reduction, upper]. Spec ``damage:weight:sigma:max_reduction:upper``."""

    weight: float
    sigma: float
    max_reduction: float
    upper: float
    dist: ClassVar[str] = "damage"

    def _validate(self) -> None:
        self._require(0 < self.weight < 1, f"weight must be in (0, 1) (got {self.weight})")
        self._require(
            0 < self.max_reduction < 1,
            f"max_reduction must be in (0, 1) (got {self.max_reduction})",
        )
        self._require(self.upper > 1, f"upper must be > 1 (got {self.upper})")
        # Builds (and so validates) the components once.
        lower = 1.0 - self.max_reduction
        object.__setattr__(self, "_intact", TruncatedNormal(1.0, self.sigma, lower, self.upper))
        object.__setattr__(self, "_damaged", Uniform(lower, 1.0))

    @property
    def support(self) -> tuple[float, float]:
        return 1.0 - self.max_reduction, self.upper

    def _logpdf_inside(self, x: np.ndarray) -> np.ndarray:
        a = math.log1p(-self.weight) + self._intact.logpdf(x)
        b = math.log(self.weight) + self._damaged.logpdf(x)
        return np.logaddexp(a, b)

    def sample(self, rng: np.random.Generator, size=None):
        damaged = rng.random(size) < self.weight
        return np.where(damaged, self._damaged.sample(rng, size), self._intact.sample(rng, size))

    def cdf(self, h: np.ndarray | float) -> np.ndarray:
        """P(multiplier <= h) under the prior (closed form)."""
        h = np.clip(np.asarray(h, dtype=float), *self.support)
        lower = 1.0 - self.max_reduction
        a, b = (lower - 1.0) / self.sigma, (self.upper - 1.0) / self.sigma
        z = (h - 1.0) / self.sigma
        intact = (special.ndtr(z) - special.ndtr(a)) / (special.ndtr(b) - special.ndtr(a))
        damaged = np.clip((h - lower) / self.max_reduction, 0.0, 1.0)
        return (1.0 - self.weight) * intact + self.weight * damaged

    def _ppf_valid(self, u: np.ndarray) -> np.ndarray:
        # Above h = 1 only the intact part has mass: its closed-form quantile. Below, the
        # mixture's cdf has no closed-form inverse, but there its density rises towards 1
        # (the cdf is convex), so Newton's method started right of the root, at the quantile
        # of the slab alone, descends to it without overshooting; a few steps reach float
        # resolution where bisection needs 60 evaluations of the cdf.
        lower, w = 1.0 - self.max_reduction, self.weight
        at_kink = float(self.cdf(1.0))
        above = self._intact.ppf(np.clip((u - w) / (1.0 - w), 0.0, 1.0))
        x = np.minimum(lower + self.max_reduction * u / w, 1.0)
        for _ in range(_MAX_NEWTON_STEPS):
            step = np.maximum(self.cdf(x) - u, 0.0) / np.exp(self._logpdf_inside(x))
            x = np.maximum(x - step, lower)
            if np.all(step <= 4 * np.finfo(float).eps):
                break
        return np.where(u > at_kink, above, x)

    def damage_probability(self, d: float = DEFAULT_THRESHOLD) -> float:
        """The prior P(h < 1 - d), to read a posterior probability against."""
        return float(self.cdf(1.0 - d))
