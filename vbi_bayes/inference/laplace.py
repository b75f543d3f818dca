"""Local Gaussian (Laplace) approximations of a log density and grids along its axes.

Shared by the likelihood scan that finds modes (`modes`), the exact grid engine
(`engines.grid`) and the calibration study (`calibration`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.optimize

LogDensity = Callable[[np.ndarray], np.ndarray]
BATCH = 4096


def hessian(f: Callable[[np.ndarray], float], x: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Central-difference Hessian of a scalar function."""
    d = x.size
    H = np.empty((d, d))
    E = np.diag(h)
    f0 = f(x)
    for i in range(d):
        for j in range(i, d):
            if i == j:
                H[i, i] = (f(x + E[i]) - 2 * f0 + f(x - E[i])) / h[i] ** 2
            else:
                H[i, j] = H[j, i] = (
                    f(x + E[i] + E[j]) - f(x + E[i] - E[j]) - f(x - E[i] + E[j])
                    + f(x - E[i] - E[j])
                ) / (4 * h[i] * h[j])  # fmt: skip
    return H


def batched(log_density: LogDensity, X: np.ndarray) -> np.ndarray:
    """log_density over the rows of X in batches of BATCH rows."""
    return np.concatenate([log_density(X[i : i + BATCH]) for i in range(0, len(X), BATCH)])


@dataclass(frozen=True)
class Laplace:
    """A local maximum `location` of a log density, its value and the Gaussian fit there:
    covariance = inverse Hessian of -log p; axes: its principal axes scaled to one sd."""

    location: np.ndarray
    log_density: float
    covariance: np.ndarray
    axes: np.ndarray

    @property
    def log_mass(self) -> float:
        """log of the Gaussian approximation's mass: log p + log sqrt(det(2 pi cov))."""
        sign, logdet = np.linalg.slogdet(2 * np.pi * self.covariance)
        return float(self.log_density + 0.5 * logdet)


def laplace_fit(
    log_density: LogDensity,
    start: np.ndarray,
    bounds: tuple[np.ndarray, np.ndarray] | None = None,
    polish: bool = True,
) -> Laplace | None:
    """The local maximum near `start` (Nelder-Mead) and its Gaussian fit; None where the
    maximum is not a regular interior one (a non-positive Hessian: a bound or a plateau)."""

    def neg(x: np.ndarray) -> float:
        v = -float(log_density(x[None, :])[0])
        return v if np.isfinite(v) else 1e300

    x = np.asarray(start, float)
    if polish:
        x = scipy.optimize.minimize(
            neg, x, method="Nelder-Mead",
            bounds=None if bounds is None else list(zip(*bounds, strict=True)),
            options={"xatol": 1e-9, "fatol": 1e-7, "maxiter": 4000},
        ).x  # fmt: skip
    with np.errstate(over="ignore", invalid="ignore"):  # 1e300 outside the support
        H = hessian(neg, x, np.full(x.size, 1e-5) * np.maximum(1.0, np.abs(x)))
    if not np.all(np.isfinite(H)):
        return None
    w, V = np.linalg.eigh(0.5 * (H + H.T))
    if not np.all(w > 0) or neg(x) >= 1e300:
        return None
    return Laplace(x, -neg(x), (V / w) @ V.T, V / np.sqrt(w))


def rotated_grid(
    log_density: LogDensity, fit: Laplace, n: int, half_width: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """A grid of n points per axis over +-half_width sd along the principal axes of `fit`.

    The grid follows the posterior's principal axes, so that narrow ridges (EI/rhoA = const)
    are resolved; the map is linear, so no Jacobian enters. Returns (X (n^d, d) points,
    t (n^d, d) their coordinates in sd units, log density at X, cell volume).
    """
    d = fit.location.size
    t = np.linspace(-half_width, half_width, n)
    T = np.stack([m.ravel() for m in np.meshgrid(*[t] * d, indexing="ij")], -1)
    X = fit.location + T @ fit.axes.T
    cell = float(abs(np.linalg.det(fit.axes)) * (t[1] - t[0]) ** d)
    return X, T, batched(log_density, X), cell
