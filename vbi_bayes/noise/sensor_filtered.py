"""Noise model "sensor_filtered": a sensor whose white noise enters before its anti-aliasing
filter (a MEMS sensor's front end before its digital filter), plus offset and drift.

A channel's noise at record sample k (docs/model.md section 10b; the simulator's
``[measurement] noise_stage = "before_filter"``, `sensors.filtered_white`):

    n_k = y_{m k} + o + d_k,   y = G (sigma sqrt(m) w),   d as in "sensor"

w white unit noise at the simulation step (m steps per record sample, `factor`), G the
causal filter of PSD |H|^4 (`sensors.noise_filter_sos`: the anti-aliasing Butterworth twice,
whose output noise has the covariance of the zero-phase filter's), y stationary. sigma is
the density's sd at the output rate, D sqrt(rate / 2), as in "sensor" (so the sd at the
simulation step is sigma sqrt(m)); the filtered noise's own sd is about 0.85 sigma.

The state space, exact: G in the cascade form of its sections at the simulation step,
x_{j+1} = F x_j + B w_j, y_j = C x_j + D w_j (order 2 x sections). At the record's samples,
x_{m(k+1)} = F^m x_{mk} + sum_{i<m} F^(m-1-i) B w_{mk+i}: process covariance
Q = sum_i F^i B B^T F^i^T, the output's own noise D w_{mk} (variance D^2) correlated with it
(S = F^(m-1) B D). With the level l = o + d (a random walk from the offset's prior), the
record's noise is the output of a two-input state space with start covariance
P0 = diag(Pi, OFFSET_PRIOR_SD^2) (Pi the filter's stationary covariance). The filters take
one white input per channel: its innovations form with the steady-state gain K (the
discrete Riccati equation's P_inf),

    n_k = C' xh_k + e_k,  xh_{k+1} = A' xh_k + K e_k,  e_k ~ N(0, C' P_inf C'^T + D^2),
    xh_0 ~ N(0, P0 - P_inf),

has the same distribution: the state x_0 = xh_0 + eps_0 with eps_0 ~ N(0, P_inf) makes the
Kalman filter steady from the first sample, its innovations e white and independent of xh_0.
It needs P0 - P_inf >= 0 (the offset's prior wide against the noise: the model's domain as in
"sensor"); its eigenvalues at -1e-10 of the noise's variance (rounding) are set to 0.
Without decimation (factor 1) there is no filter and the model is "sensor".
"""

from __future__ import annotations

import copy
from functools import lru_cache

import numpy as np
import scipy.linalg
import scipy.signal

from vbi_bayes.noise.base import ChannelNoise
from vbi_bayes.noise.sensor import OFFSET_PRIOR_SD, SensorNoiseModel, sensor_channel
from vbi_bayes.sensors import decimation_factor, noise_filter_sos


def cascade_state_space(sos: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(F, B, C, D) of second-order sections in series, x_{j+1} = F x_j + B u_j,
    y_j = C x_j + D u_j: section by section (a transfer function of the whole cascade loses
    1e-8 to its repeated poles)."""
    F, B, C, D = np.zeros((0, 0)), np.zeros(0), np.zeros(0), 1.0
    for section in np.atleast_2d(sos):
        a, b, c, d = scipy.signal.tf2ss(section[:3], section[3:])
        b, c, d = b[:, 0], c[0], float(d[0, 0])
        n = F.shape[0]
        G = np.zeros((n + a.shape[0], n + a.shape[0]))
        G[:n, :n], G[n:, :n], G[n:, n:] = F, np.outer(b, C), a
        F, B, C, D = G, np.r_[B, b * D], np.r_[d * C, c], d * D
    return F, B, C, D


@lru_cache(maxsize=16)
def decimated_filter(factor: int) -> tuple[np.ndarray, ...]:
    """The noise filter G of unit white input at the record's samples, for `factor` steps per
    sample: (A, Q, S, R, C, Pi) with x_{k+1} = A x_k + u_k, y_k = C x_k + v_k,
    Cov(u) = Q, Cov(u, v) = S, Var(v) = R, Pi the stationary Cov(x) (module docstring).
    The input's variance is factor (sd sqrt(m) at the simulation step for sigma = 1)."""
    F, B, C, D = cascade_state_space(noise_filter_sos(factor))
    powers = [np.eye(F.shape[0])]
    for _ in range(factor):
        powers.append(F @ powers[-1])
    Q = factor * sum(np.outer(Fi @ B, Fi @ B) for Fi in powers[:factor])
    S = factor * (powers[factor - 1] @ B) * D
    Pi = scipy.linalg.solve_discrete_lyapunov(F, factor * np.outer(B, B))
    return powers[factor], Q, S, factor * D * D, C, 0.5 * (Pi + Pi.T)


def filtered_autocovariance(factor: int, lags: int) -> np.ndarray:
    """Cov(y_0, y_j), j = 0 .. lags - 1, of the filtered, decimated unit noise from the filter's
    impulse response at the simulation step (the tests' independent reference):
    factor x sum_i h_i h_{i + factor j}."""
    n = 4 * AA_IMPULSE_STEPS * factor + factor * lags
    h = scipy.signal.sosfilt(noise_filter_sos(factor), np.r_[1.0, np.zeros(n - 1)])
    return np.array([factor * h[: n - factor * j] @ h[factor * j :] for j in range(lags)])


#: Impulse-response steps per unit of factor the reference sums over (beyond 1e-20 of it).
AA_IMPULSE_STEPS = 128


@lru_cache(maxsize=16)
def filtered_innovations(factor: int) -> tuple[np.ndarray, ...]:
    """The filtered, decimated unit noise alone in innovations form (stage 1 of the module
    docstring): (A, K, C, var_e, Pi_h) with y_k = C xh_k + e_k, xh_{k+1} = A xh_k + K e_k,
    e_k ~ N(0, var_e), xh_0 ~ N(0, Pi_h) (Pi - P_inf): the stationary process exactly."""
    A, Q, S, R, C, Pi = decimated_filter(factor)
    P = scipy.linalg.solve_discrete_are(A.T, C[:, None], Q, np.array([[R]]), s=S[:, None])
    var_e = float(C @ P @ C) + R
    return A, (A @ P @ C + S) / var_e, C, var_e, _psd(Pi - P, var_e)


def _psd(M: np.ndarray, scale: float) -> np.ndarray:
    """M symmetric with its rounding's eigenvalues (above -1e-8 x scale - 1e-12 x its
    largest entry: a wide offset prior's (offset_sd / sigma)^2) set to 0."""
    values, vectors = np.linalg.eigh(0.5 * (M + M.T))
    if values[0] < -1e-8 * scale - 1e-12 * np.abs(M).max():
        raise ValueError(f"start covariance eigenvalue {values[0]:g} (scale {scale:g})")
    return (vectors * np.maximum(values, 0.0)) @ vectors.T


def _doubling_riccati(A: np.ndarray, G: np.ndarray, H: np.ndarray, steps: int = 64) -> np.ndarray:
    """X = A^T X (I + G X)^-1 A + H by the structure-preserving doubling algorithm (H_k -> X
    as rho^(2^k), rho the closed loop's spectral radius: robust near the unit circle, where
    a slow random walk puts the level's pole and the pencil solver gives up)."""
    eye = np.eye(A.shape[0])
    for _ in range(steps):
        W = np.linalg.solve(eye + G @ H, eye)
        A_next = A @ W @ A
        G_next = G + A @ W @ G @ A.T
        H_next = H + A.T @ H @ W @ A
        done = np.abs(H_next - H).max() <= 1e-15 * max(np.abs(H_next).max(), 1e-300)
        A, G, H = A_next, 0.5 * (G_next + G_next.T), 0.5 * (H_next + H_next.T)
        if done:
            break
    return H


@lru_cache(maxsize=256)  # the domain check and the filters ask for the same sets
def filtered_sensor_channel(
    sigma: float, walk: float, factor: int, offset_sd: float = OFFSET_PRIOR_SD
) -> ChannelNoise:
    """One channel's noise entered before the filter (sd sigma at the output rate), offset
    (prior sd offset_sd) and drift (step sd walk per sample) as a one-input `ChannelNoise`
    (the innovations form of the module docstring), of order 2 x sections + 2.

    In units of sigma, then scaled. Stage 2: the level l added to the filtered noise's
    innovations form, z = (xh, l), n_k = [C, 1] z_k + e_k with process noise (K e_k, q eta_k)
    correlated with e_k; taking the correlation out (A~ = Az - [K; 0] [C, 1], process
    covariance diag(0, q^2)), the steady prediction covariance by doubling."""
    sigma, walk = float(sigma), float(walk)
    if factor == 1:
        return sensor_channel(sigma, walk, offset_sd)
    A, K, C, var_e, Pi_h = filtered_innovations(factor)
    n = A.shape[0]
    Cz = np.r_[C, 1.0]
    Kz = np.r_[K, 0.0]
    Az = scipy.linalg.block_diag(A, 1.0)
    At = Az - np.outer(Kz, Cz)
    H = np.zeros((n + 1, n + 1))
    H[n, n] = (walk / sigma) ** 2
    P = _doubling_riccati(At.T, np.outer(Cz, Cz) / var_e, H)
    var_n = float(Cz @ P @ Cz) + var_e
    gain = (Az @ P @ Cz + Kz * var_e) / var_n
    start = _psd(scipy.linalg.block_diag(Pi_h, (offset_sd / sigma) ** 2) - P, var_e)
    As = np.zeros((n + 2, n + 2))
    As[: n + 1, : n + 1], As[: n + 1, n + 1] = Az, gain
    b = np.zeros(n + 2)
    b[n + 1] = sigma * np.sqrt(var_n)
    return ChannelNoise(As, b, np.r_[Cz, 1.0],
                        sigma * sigma * scipy.linalg.block_diag(start, var_n))  # fmt: skip


def filtered_sensor_covariance(
    n: int, sigma: float, walk: float, factor: int, offset_sd: float = OFFSET_PRIOR_SD
) -> np.ndarray:
    """The (n, n) covariance of one channel's noise over n samples from the physical model
    directly: sigma^2 x the impulse response's autocovariance (`filtered_autocovariance`)
    + offset_sd^2 + walk^2 min(j, k) (the tests' reference)."""
    r = filtered_autocovariance(factor, n) if factor > 1 else np.r_[1.0, np.zeros(n - 1)]
    k = np.arange(n)
    return (sigma * sigma * scipy.linalg.toeplitz(r) + offset_sd * offset_sd
            + walk * walk * np.minimum.outer(k, k))  # fmt: skip


class FilteredSensorNoiseModel(SensorNoiseModel):
    name = "sensor_filtered"
    summary = (
        "as sensor, its white noise entered before the anti-aliasing filter "
        "(sigma_<channel>: the density's sd at the output rate; walk_<channel>)"
    )
    #: Simulation steps per record sample (the filter's); set per problem (`for_problem`).
    factor: int = 1

    def for_problem(self, problem) -> FilteredSensorNoiseModel:
        """This model with the decimation of the problem's model file (``[measurement]
        output_rate``, ``[scenario] dt``: the sensor's internal step)."""
        model = problem.model
        factor = decimation_factor(model.measurement.output_rate, model.scenario.dt)
        if factor == self.factor:
            return self
        out = copy.copy(self)  # the registered instance stays as it is
        out.factor = factor
        return out

    def in_domain(self, hyper: np.ndarray, channels) -> np.ndarray:
        """ "sensor"'s domain, and rows whose start covariance is a covariance (the one-input
        form exists: `filtered_sensor_channel` raises otherwise)."""
        hyper = np.atleast_2d(np.asarray(hyper, dtype=float))
        ok = super().in_domain(hyper, channels)
        for row in np.flatnonzero(ok):
            try:
                self.channel_noise(hyper[row], channels)
            except (ValueError, np.linalg.LinAlgError):
                ok[row] = False
        return ok

    def channel_noise(self, hyper: np.ndarray, channels) -> tuple[ChannelNoise, ...]:
        parts = self.split(hyper, channels)
        return tuple(filtered_sensor_channel(s, w, self.factor, self.offset_sd)
                     for s, w in zip(parts["sigma"][0], parts["walk"][0], strict=True))  # fmt: skip
