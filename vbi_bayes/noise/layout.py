"""Where the sensor noise enters the residual grid: what every whitened-likelihood model needs.

`NoiseLayout` reads it from an `InverseProblem` (the sample of each axle at each grid point
and the rear axle's interpolation weights); `axle_coefficients` gives, per axle, the channels
and coefficients h of u_i = sum_c h_c . (a, v, z)_c (its contact equation divided by k_i).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vbi_bayes.errors import DataError


@dataclass(frozen=True)
class NoiseLayout:
    """Where the noise of each axle enters the grid (from an `InverseProblem`).

    dt: time step (s); front_start: sample of the front axle at grid point 0; rear_start: sample
    of the first rear tap at grid point 0; rear_taps (T,): weights of u_2[rear_start + g + t];
    n_grid: grid points. Both axles advance one sample per grid point.
    """

    dt: float
    front_start: int
    rear_start: int
    rear_taps: np.ndarray
    n_grid: int

    @classmethod
    def from_problem(cls, problem) -> NoiseLayout:
        """The layout of an `InverseProblem`; DataError unless its grid is the uniform one."""
        idx = problem.sample_index  # (n_axles, n_grid): first tap of each axle
        w = problem.sample_weight  # (n_axles, n_grid, T)
        if idx.shape[0] != 2 or not np.all(np.diff(idx, axis=1) == 1):
            raise DataError("whitened likelihood needs the uniform two-axle grid of the map")
        if not (np.all(w[0, :, 0] == 1.0) and np.all(w[0, :, 1:] == 0.0)):
            raise DataError("whitened likelihood needs the front axle on the grid samples")
        taps = w[1, 0]
        if not np.allclose(w[1], taps, rtol=0.0, atol=1e-12):
            raise DataError("whitened likelihood needs constant rear-axle interpolation weights")
        nz = np.flatnonzero(taps)
        taps = taps[nz[0] : nz[-1] + 1]
        return cls(
            float(problem.measurement.dt), int(idx[0, 0]), int(idx[1, 0] + nz[0]),
            np.array(taps, dtype=float), int(idx.shape[1]),
        )  # fmt: skip

    @property
    def bandwidth(self) -> int:
        """p: t_g depends on the noise of at most p + 1 consecutive samples."""
        return max(2, self.rear_taps.size + 1)

    @property
    def head(self) -> int:
        """Rows of the covariance of t computed explicitly (the rest is stationary)."""
        return self.bandwidth + 3


def axle_coefficients(vehicle) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Channels and coefficients h (n_channels, 3) with u_i = sum_c h_c . (a, v, z)_c, per axle.

    Returns (channels_front, h_front, channels_rear, h_rear).
    """
    out = []
    for axle in (0, 1):
        j = vehicle.contact_dof[axle]
        coef = np.stack([vehicle.M[j], vehicle.C[j], vehicle.K[j]], axis=-1)
        coef = coef / vehicle.contact_k[axle]
        channels = np.flatnonzero(np.any(coef != 0.0, axis=1))
        out += [channels, coef[channels]]
    if np.intersect1d(out[0], out[2]).size:
        raise DataError("whitened likelihood: front and rear profiles share a channel")
    return tuple(out)
