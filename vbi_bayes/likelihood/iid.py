"""Likelihoods of independent residual samples: the paper's objective as a Gaussian.

- `iid`: Q = J, the paper's objective as independent Gaussian samples with standard deviation
  sigma (m). Over-confident: the residual is dominated by the drift of double-integrated noise.
- `highpass`: the same on the residual after a zero-phase spatial high-pass filter.
"""

from __future__ import annotations

import numpy as np

from vbi_bayes.errors import ConfigError
from vbi_bayes.identify.inverse import InverseProblem
from vbi_bayes.likelihood.base import Likelihood

__all__ = ["HighpassLikelihood", "IIDLikelihood"]


class IIDLikelihood(Likelihood):
    """Independent Gaussian residual samples: Q = J (the paper's objective)."""

    kind = "iid"
    sigma_units = "m"

    def terms(self, theta):
        J = self.problem.objective(theta)
        return J, np.zeros(J.shape), self.problem.x.size


class HighpassLikelihood(IIDLikelihood):
    """`iid` on the spatially high-pass filtered residual (the problem carries the filter)."""

    kind = "highpass"

    def __init__(self, problem: InverseProblem, sigma: float | str | None = None):
        if problem.highpass is None:
            raise ConfigError("the highpass likelihood needs a high-pass cut-off (--highpass)")
        super().__init__(problem, sigma)
