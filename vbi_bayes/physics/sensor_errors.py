"""Sensor errors of the simulator's record: channel gains and a lag of the body channels.

docs/model.md section 10. The record of channel c is gain_c x the true acceleration of that
DOF, the body channels (the DOFs that rest on no tyre: z_s1, z_s2 of a half car, z_s of a
quarter car) taken delay_body seconds late: recorded_c(t) = gain_c a_c(t - delay_body). Both
act on the true accelerations, before the sensor noise is added (the noise is the sensor's
own, of the same size whatever its gain). The recorded speed is speed / speed_scale (the
simulator's `to_dataset`).

The fractional delay is band-limited: the record's spectrum times exp(-i omega delay) (FFT),
of the record extended by zeros before t = 0 (the vehicle is at rest there: no acceleration)
and mirrored at its end (no jump for the periodic extension to ring at). The inverse map undoes
it with Lagrange taps (`identify.sensor_correction`), an independent method.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def body_channels(contact_dof: Sequence[int], n_dof: int) -> np.ndarray:
    """Indices of the channels that rest on no tyre (the body), (n_body,)."""
    return np.setdiff1d(np.arange(n_dof), np.asarray(contact_dof)[np.asarray(contact_dof) >= 0])


def channel_gains(measurement, dof_names: Sequence[str]) -> np.ndarray:
    """The gain of each channel from ``[measurement] gain_<channel>`` (1: exact), (n_dof,)."""
    return np.array([float(getattr(measurement, f"gain_{c}", 1.0)) for c in dof_names])


def band_limited_delay(signal: np.ndarray, delay_samples: float) -> np.ndarray:
    """signal (n, ...) delayed by a (fractional) number of samples along axis 0, band-limited.

    Zeros before the first sample (the record starts at rest), the mirror image after the last.
    """
    n = signal.shape[0]
    if delay_samples == 0.0 or n == 0:
        return np.array(signal, dtype=float)
    pad = int(np.ceil(abs(delay_samples))) + 16
    zeros = np.zeros((pad,) + signal.shape[1:])
    ext = np.concatenate([zeros, signal, signal[::-1], zeros])
    freq = np.fft.rfftfreq(ext.shape[0])
    phase = np.exp(-2j * np.pi * freq * delay_samples)
    shifted = np.fft.irfft(np.fft.rfft(ext, axis=0) * phase.reshape((-1,) + (1,) * (ext.ndim - 1)),
                           n=ext.shape[0], axis=0)  # fmt: skip
    return shifted[pad : pad + n]


def record_accelerations(
    acceleration: np.ndarray,
    dt: float,
    gains: np.ndarray,
    delay_body: float,
    body: np.ndarray,
) -> np.ndarray:
    """What the sensors record of the true accelerations (n_steps, n_dof), before the noise:
    gain_c a_c(t), the body channels `body` at t - delay_body (s)."""
    out = np.array(acceleration, dtype=float)
    if delay_body != 0.0 and body.size:
        out[:, body] = band_limited_delay(out[:, body], delay_body / dt)
    return out * np.asarray(gains, dtype=float)[None, :]
