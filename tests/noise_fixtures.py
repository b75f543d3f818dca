"""The residual's noise covariance written out densely: the independent reference of the
Kalman noise models (small problems only)."""

from __future__ import annotations

import numpy as np
from scipy.interpolate import BarycentricInterpolator

from vbi_bayes.noise.layout import axle_coefficients
from vbi_bayes.physics.newmark import integrate_acceleration


def road_noise_maps(p) -> list[list[tuple[int, np.ndarray]]]:
    """Per axle, (channel c, A_c): the axle's road estimate on the grid moves by A_c a_c for
    a noise a_c on channel c. u = h . (a, v, z) with (v, z) the Newmark integrals of
    impulses, read at the grid samples with the problem's taps."""
    n = p.measurement.n_steps
    eye = np.eye(n)
    v, z = integrate_acceleration(eye, p.measurement.dt, axis=0)
    ch_f, h_front, ch_r, h_rear = axle_coefficients(p.vehicle)
    rows = np.arange(p.x.size)
    maps = []
    for axle, channels, hs in ((0, ch_f, h_front), (1, ch_r, h_rear)):
        S = np.zeros((p.x.size, n))
        for t in range(p.sample_weight.shape[-1]):
            k = np.minimum(p.sample_index[axle] + t, n - 1)
            np.add.at(S, (rows, k), p.sample_weight[axle, :, t])
        maps.append(
            [
                (int(c), S @ (h[0] * eye + h[1] * v + h[2] * z))
                for c, h in zip(channels, hs, strict=True)
            ]
        )
    return maps


def dense_noise_covariance(p, scales=None, phi=None):
    """Cov(e) of the sensor noise: per channel c sd scales[c] and AR(1) coefficient phi[c]
    (default white, unit), Cov(a_c[i], a_c[j]) = scales[c]^2 phi[c]^|i-j|."""
    n = p.measurement.n_steps
    n_dof = p.vehicle.n_dof
    scales = np.ones(n_dof) if scales is None else np.asarray(scales, float)
    phi = np.zeros(n_dof) if phi is None else np.asarray(phi, float)
    lag = np.abs(np.subtract.outer(np.arange(n), np.arange(n)))
    cov = np.zeros((p.x.size, p.x.size))
    for axle_maps in road_noise_maps(p):
        for c, A in axle_maps:
            R = scales[c] ** 2 * phi[c] ** lag if phi[c] > 0 else scales[c] ** 2 * np.eye(n)
            cov += A @ R @ A.T
    return cov


def dense_log_density(r: np.ndarray, maps: list[np.ndarray]) -> float:
    """log N(r; 0, sum_j A_j A_j^T) for the noise maps A_j (one per independent noise)."""
    cov = sum(A @ A.T for A in maps)
    L = np.linalg.cholesky(cov)
    z = np.linalg.solve(L, r)
    return float(-0.5 * (z @ z + 2 * np.sum(np.log(np.diag(L))) + r.size * np.log(2 * np.pi)))


def interpolation_matrix(x_ref: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows of x_ref (pass k's points) that x (the reference's, increasing) surrounds with 6
    points (or holds), and the matrix C with (C f)[i] = f's value at x_ref[row i]: the
    degree-5 polynomial through the 6 points around it (scipy's barycentric form), or f
    itself at a shared point. The cross-pass term's independent reference."""
    rows, C = [], []
    for i, xr in enumerate(x_ref):
        hit = np.flatnonzero(np.abs(x - xr) <= 1e-6)
        c = np.zeros(x.size)
        if hit.size:
            c[hit[0]] = 1.0
        else:
            j = np.searchsorted(x, xr) - 1
            if j - 2 < 0 or j + 3 >= x.size:
                continue
            for t in range(6):
                unit = np.zeros(6)
                unit[t] = 1.0
                c[j - 2 + t] = BarycentricInterpolator(x[j - 2 : j + 4], unit)(xr)
        rows.append(i)
        C.append(c)
    return np.array(rows), np.array(C)
