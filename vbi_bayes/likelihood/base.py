"""The likelihood interface: log L(theta) of a batch of parameter sets of an `InverseProblem`.

Each likelihood reduces a batch of parameter sets to a Mahalanobis term Q(theta) and a fixed
log-determinant over the n residual samples, so that with a noise scale sigma

    log L = -Q / (2 sigma^2) - n log sigma - logdet / 2 - (n / 2) log(2 pi).

sigma is given, sampled as the extra parameter `sigma`, or marginalised analytically under
Jeffreys' prior p(sigma) ~ 1/sigma, which gives log L = -(n/2) log Q - logdet/2 + const.
The likelihoods themselves: `iid` (iid, highpass) and `whitened` (the default), registered
by name in `vbi_bayes.likelihood` (`registry.make_likelihood`).
"""

from __future__ import annotations

import numpy as np

from vbi_bayes.errors import ConfigError
from vbi_bayes.identify.inverse import InverseProblem

__all__ = ["Likelihood", "white_noise_sd"]


class Likelihood:
    """log L(theta) for a batch of parameter sets of an `InverseProblem`.

    sigma: a number (fixed noise scale), None (marginalised analytically), or "sample" (the
    last column of theta is sigma).
    """

    kind = "base"
    sigma_units = ""

    def __init__(self, problem: InverseProblem, sigma: float | str | None = None):
        if isinstance(sigma, str) and sigma != "sample":
            raise ConfigError(f"sigma must be a number, 'sample' or None; got {sigma!r}")
        if isinstance(sigma, int | float) and not (np.isfinite(sigma) and sigma > 0):
            raise ConfigError(f"sigma must be > 0, got {sigma}")
        self.problem = problem
        self.sigma = sigma

    @property
    def names(self) -> tuple[str, ...]:
        """Names of theta's columns: the problem's parameters, then ``sigma`` if it is sampled."""
        extra = ("sigma",) if self.sigma == "sample" else ()
        return self.problem.space.names + extra

    def terms(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        """(Q, logdet, n) for parameter sets without the sigma column."""
        raise NotImplementedError

    def __call__(self, theta: np.ndarray) -> np.ndarray:
        """Return log L of each row of theta (n, len(names)), -inf where it is not finite."""
        theta = np.atleast_2d(np.asarray(theta, dtype=float))
        sigma: np.ndarray | float | str | None
        if self.sigma == "sample":
            theta, sigma = theta[:, :-1], theta[:, -1]
        else:
            sigma = self.sigma
        Q, logdet, n = self.terms(theta)
        with np.errstate(divide="ignore", invalid="ignore"):
            if sigma is None:
                out = -0.5 * n * np.log(Q) - 0.5 * logdet
            else:
                s = np.asarray(sigma, dtype=float)
                out = -0.5 * Q / s**2 - n * np.log(s) - 0.5 * logdet
            out = out - 0.5 * n * np.log(2 * np.pi)
        return np.where(np.isfinite(out), out, -np.inf)

    def describe(self) -> str:
        """Return the likelihood in one line (its kind and sigma), as posterior files record it."""
        s = "marginalised (Jeffreys)" if self.sigma is None else str(self.sigma)
        return f"{self.kind} (sigma: {s} {self.sigma_units})".strip()


def white_noise_sd(likelihood: Likelihood) -> float:
    """Return the white sensor-noise sd that maximises the likelihood at the nominal parameters.

    It is sqrt(Q / n) of the likelihood's unit-noise terms there (the plug-in estimate of one
    sd).
    """
    Q, _, n = likelihood.terms(likelihood.problem.space.nominal()[None, :])
    return float(np.sqrt(Q[0] / n))
