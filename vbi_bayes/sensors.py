"""The sensor chain: from the simulated (clean) accelerations to the record a real sensor gives.

docs/model.md section 10a states the model; docs/sensors.md the sensors and the keys. The
chain is an ordered list of steps (`SENSOR_STEPS`), each a function
``step(acc, chain, rng) -> acc`` on the (n_samples, n_channels) record; a step that its keys
leave off returns the record as it is. In order:

1. ``anti_alias``: a zero-phase Butterworth low-pass of order `AA_ORDER` at `AA_FRACTION` x
   the output rate on the simulation's grid (only when the record is decimated). Zero-phase
   (forward and backward, `scipy.signal.sosfiltfilt`): the record keeps the simulation's
   phase; a real sensor's filter is causal and delays the record by its group delay, which
   its data sheet states and which must be taken out before identification.
2. ``decimate``: every m-th sample, m = 1 / (output_rate dt), from t = 0.
3. ``offset``: a constant per channel (m/s^2).
4. ``drift``: a random walk per channel, d_0 = 0, d_k = d_{k-1} + D sqrt(dt_out) eta_k.
5. ``white``: Gaussian white noise of sd = density x sqrt(output_rate / 2) per sample
   (a density D in m/s^2/sqrt(Hz) is the one-sided PSD D^2 over 0 .. output_rate / 2).
   With ``noise_stage = "before_filter"`` (and decimation) the density's noise enters before
   the filter instead: white at the simulation step (sd D sqrt(f_sim / 2)), through the
   causal filter of PSD |H|^4 (`noise_filter_sos`: the Butterworth twice, the covariance of
   the zero-phase filter's output noise), started stationary, then decimated
   (`filtered_white`).
6. ``quantise``: rounding to the nearest multiple of the LSB.

The paper's percent noise (`simulation.measurement_noise`) is added to the decimated clean
record before the chain's noise steps (it is exclusive with a density). Another step (a
gain, a delay) is one more function in the list.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.signal

from vbi_bayes.config import MeasurementConfig
from vbi_bayes.errors import ConfigError

#: The anti-aliasing low-pass: Butterworth of this order (applied forward and backward) ...
AA_ORDER = 4
#: ... with its -3 dB point (of one pass) at this fraction of the output rate.
AA_FRACTION = 0.4
#: Relative mismatch tolerated between 1 / output_rate and a whole number of simulation steps.
_RATE_TOL = 1e-9
#: The noise filter starts this far (in energy) into its impulse response's tail: the noise
#: before the filter is made that many steps before the record, stationary to double precision.
_BURN_TAIL = 1e-32


@dataclass(frozen=True)
class SensorChain:
    """A `[measurement]` section resolved for one vehicle and time step (SI units).

    factor: simulation steps per record sample (1: no decimation); dt: the record's step (s);
    density, offset, drift: per channel (n_channels,); quantisation: LSB (m/s^2, 0: none).
    """

    factor: int
    dt: float
    density: np.ndarray
    offset: np.ndarray
    drift: np.ndarray
    quantisation: float
    #: Where the density's noise enters: "after_filter" or "before_filter" (`NOISE_STAGES`).
    noise_stage: str = "after_filter"

    @property
    def filtered_noise(self) -> bool:
        """Whether the density's noise passes the anti-aliasing filter (before it, decimated)."""
        return self.noise_stage == "before_filter" and self.factor > 1

    @property
    def rate(self) -> float:
        """The record's output rate (Hz)."""
        return 1.0 / self.dt

    @property
    def white_sd(self) -> np.ndarray:
        """The white noise's sd per sample (n_channels,): density x sqrt(rate / 2)."""
        return self.density * np.sqrt(0.5 * self.rate)

    @property
    def quantisation_sd(self) -> float:
        """The sd of the rounding error, LSB / sqrt(12) (uniform over one LSB)."""
        return self.quantisation / np.sqrt(12.0)


def density_to_sd(density: float | np.ndarray, rate: float) -> float | np.ndarray:
    """The white noise sd per sample (m/s^2) of a density (m/s^2/sqrt(Hz)) at `rate` (Hz)."""
    return np.asarray(density, dtype=float) * np.sqrt(0.5 * rate)


def sd_to_density(sd: float | np.ndarray, rate: float) -> float | np.ndarray:
    """The density (m/s^2/sqrt(Hz)) of white noise of sd `sd` per sample at `rate` (Hz)."""
    return np.asarray(sd, dtype=float) / np.sqrt(0.5 * rate)


def decimation_factor(output_rate: float, dt: float) -> int:
    """Simulation steps per record sample; output_rate 0 means the simulation's own step.

    A rate that is not 1 / (m dt) for a whole m >= 1 is a one-line ConfigError.
    """
    if output_rate == 0.0:
        return 1
    m = 1.0 / (output_rate * dt)
    k = round(m)
    if k < 1 or abs(m - k) > _RATE_TOL * max(m, 1.0):
        raise ConfigError(
            f"[measurement] output_rate: {output_rate:g} Hz is not 1 / (m dt) for a whole "
            f"m >= 1 with [scenario] dt = {dt:g} s (the simulation's rate {1 / dt:g} Hz divided "
            "by a whole number)"
        )
    return k


def _per_channel(key: str, values: Sequence[float], names: Sequence[str]) -> np.ndarray:
    """One value for all channels or one per channel, as (n_channels,)."""
    n = len(names)
    if not values:
        return np.zeros(n)
    if len(values) == 1:
        return np.full(n, float(values[0]))
    if len(values) != n:
        raise ConfigError(
            f"[measurement] {key}: {len(values)} values; one, or one per channel "
            f"({n}: {', '.join(names)})"
        )
    return np.asarray(values, dtype=float)


def sensor_chain(m: MeasurementConfig, channels: Sequence[str], dt: float) -> SensorChain:
    """The chain of a `[measurement]` section for these channels and simulation step dt."""
    factor = decimation_factor(m.output_rate, dt)
    return SensorChain(
        factor,
        factor * dt,
        _per_channel("noise_density", m.noise_density, channels),
        _per_channel("offset", m.offset, channels),
        _per_channel("drift", m.drift, channels),
        float(m.quantisation),
        m.noise_stage,
    )


def has_sensor(m: MeasurementConfig) -> bool:
    """Whether the section states a sensor in physical units (any of the chain's keys)."""
    return bool(m.noise_density or m.output_rate or m.offset or m.drift or m.quantisation)


def anti_alias(acc: np.ndarray, chain: SensorChain, rng: np.random.Generator) -> np.ndarray:
    """Step 1: the zero-phase low-pass at AA_FRACTION x the output rate (when decimating)."""
    if chain.factor == 1:
        return acc
    sim_rate = chain.rate * chain.factor
    sos = scipy.signal.butter(AA_ORDER, AA_FRACTION * chain.rate, fs=sim_rate, output="sos")
    return scipy.signal.sosfiltfilt(sos, acc, axis=0)


def anti_alias_sos(factor: int) -> np.ndarray:
    """One pass of the anti-aliasing filter at the simulation step, for `factor` steps per
    record sample (second-order sections; its cutoff AA_FRACTION / factor of the step's rate:
    `anti_alias`'s filter in the step's units, equal to it to rounding)."""
    return scipy.signal.butter(AA_ORDER, AA_FRACTION, fs=float(factor), output="sos")


def noise_filter_sos(factor: int) -> np.ndarray:
    """The causal filter whose output noise has the covariance of the zero-phase filter's: the
    Butterworth twice (|H|^2 squared = |H|^4, the PSD `sosfiltfilt` gives white noise)."""
    sos = anti_alias_sos(factor)
    return np.vstack([sos, sos])


@lru_cache(maxsize=16)
def noise_filter_burn(factor: int) -> int:
    """Simulation steps after which the noise filter's impulse response keeps less than
    `_BURN_TAIL` of its energy: noise started that far back is stationary at the record."""
    n = 64 * AA_ORDER * factor
    while True:
        h = scipy.signal.sosfilt(noise_filter_sos(factor), np.r_[1.0, np.zeros(n - 1)])
        tail = np.cumsum((h * h)[::-1])[::-1] / np.sum(h * h)
        if tail[-1] < _BURN_TAIL:
            return int(np.argmax(tail < _BURN_TAIL))
        n *= 2


def filtered_white(shape: tuple[int, int], chain: SensorChain,
                   rng: np.random.Generator) -> np.ndarray:  # fmt: skip
    """The density's noise entered before the filter, on the record's grid (shape (n,
    n_channels)): white at the simulation step of sd density x sqrt(rate x factor / 2),
    through `noise_filter_sos` from `noise_filter_burn` steps before the first sample (a
    stationary process, as the noise model "sensor_filtered" takes it), every factor-th."""
    n, n_channels = shape
    m, burn = chain.factor, noise_filter_burn(chain.factor)
    w = rng.standard_normal((burn + m * (n - 1) + 1, n_channels)) * (chain.white_sd * np.sqrt(m))
    return scipy.signal.sosfilt(noise_filter_sos(m), w, axis=0)[burn::m]


def decimate(acc: np.ndarray, chain: SensorChain, rng: np.random.Generator) -> np.ndarray:
    """Step 2: every factor-th sample from the first."""
    return acc[:: chain.factor]


def add_offset(acc: np.ndarray, chain: SensorChain, rng: np.random.Generator) -> np.ndarray:
    """Step 3: the constant offset of each channel."""
    return acc + chain.offset if np.any(chain.offset) else acc


def add_drift(acc: np.ndarray, chain: SensorChain, rng: np.random.Generator) -> np.ndarray:
    """Step 4: a random walk from 0 at the first sample, increments of sd D sqrt(dt)."""
    if not np.any(chain.drift):
        return acc
    steps = rng.standard_normal(acc.shape) * (chain.drift * np.sqrt(chain.dt))
    steps[0] = 0.0
    return acc + np.cumsum(steps, axis=0)


def add_white(acc: np.ndarray, chain: SensorChain, rng: np.random.Generator) -> np.ndarray:
    """Step 5: Gaussian white noise of sd density x sqrt(rate / 2); entered before the
    filter (`SensorChain.filtered_noise`), `filtered_white`."""
    if not np.any(chain.density):
        return acc
    if chain.filtered_noise:
        return acc + filtered_white(acc.shape, chain, rng)
    return acc + rng.standard_normal(acc.shape) * chain.white_sd


def quantise(acc: np.ndarray, chain: SensorChain, rng: np.random.Generator) -> np.ndarray:
    """Step 6: the nearest multiple of the LSB."""
    if chain.quantisation == 0.0:
        return acc
    return np.round(acc / chain.quantisation) * chain.quantisation


Step = Callable[[np.ndarray, SensorChain, np.random.Generator], np.ndarray]
#: The chain's steps before the paper's percent noise (on the simulation grid, then decimated).
SAMPLING_STEPS: tuple[Step, ...] = (anti_alias, decimate)
#: The chain's noise steps on the record's grid, in order.
NOISE_STEPS: tuple[Step, ...] = (add_offset, add_drift, add_white, quantise)
#: All steps in order.
SENSOR_STEPS: tuple[Step, ...] = SAMPLING_STEPS + NOISE_STEPS


def sensor_rng(seed: int) -> np.random.Generator:
    """The chain's own stream (the paper's percent noise keeps `default_rng(seed)`)."""
    return np.random.default_rng([seed, 20])


def run_steps(acc: np.ndarray, chain: SensorChain, steps: Sequence[Step],
              rng: np.random.Generator) -> np.ndarray:  # fmt: skip
    """Apply `steps` in order."""
    for step in steps:
        acc = step(acc, chain, rng)
    return acc
