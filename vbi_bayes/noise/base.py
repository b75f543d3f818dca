"""The sensor-noise model interface: what a noise model tells the likelihoods and filters.

A noise model (`NoiseModel`) describes the sensor noise of each vehicle channel whose noise
reaches the residual (`likelihood.noise_hyper.noise_channels`), as a small linear
state-space model driven by white unit noise (`ChannelNoise`), with hyper-parameters that
set it (an sd per channel, an AR(1) coefficient per channel, ...). It gives

- its registry `name` (what ``[inference] noise_model``, ``--noise-model`` and
  ``vb.sample(noise_model=...)`` accept; `noise.registry`);
- its hyper-parameters' names for a vehicle's channels (`parameter_names`), their default
  priors (`default_priors`) and domain (`in_domain`);
- the plug-in estimate's start, bounds and search coordinates (`plugin_start`,
  `plugin_bounds`, `from_search`: `noise_hyper.estimate_noise` maximises the likelihood over
  them);
- its state-space form per channel (`channel_noise`), which is all the Kalman filters
  (`noise.kalman`, `noise.varying`, `noise.hyper_filter`, `noise.multirate` through the
  cross-pass term) take: the channel's acceleration noise a_k is c . s_k, the output of
  s_k = A s_{k-1} + b w_k with w_k white unit noise and s_0 stationary (covariance P). The
  filters append the channel's Newmark integrals (v, z) to s.

The built-in models (`noise.white`, `noise.channels`, `noise.ar1`) are registered by
`vbi_bayes.noise`; a model of one's own is a subclass registered with
`noise.registry.register_noise_model` (tests/integration/test_extension_noise_model.py does so).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True, eq=False)
class ChannelNoise:
    """One channel's sensor noise: a linear state-space model driven by white unit noise.

    a_k = c . s_k, s_k = A s_{k-1} + b w_k (w_k white, unit variance), s_0 ~ N(0, P) (P: the
    stationary covariance, so that the noise is stationary from the first sample). A (p, p),
    b (p,), c (p,), P (p, p); p is the model's order. P may also be the covariance of a
    non-stationary start (a constant offset or a random walk: A with eigenvalue 1, P its
    prior at the record's first sample, `noise.sensor`); the filters only propagate it.
    """

    A: np.ndarray
    b: np.ndarray
    c: np.ndarray
    P: np.ndarray

    def __post_init__(self) -> None:
        p = np.asarray(self.b).size
        for name, shape in (("A", (p, p)), ("b", (p,)), ("c", (p,)), ("P", (p, p))):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != shape:
                raise ValueError(f"ChannelNoise.{name}: shape {shape} expected, got {value.shape}")
            object.__setattr__(self, name, value)

    @property
    def order(self) -> int:
        """The number of noise states p."""
        return self.b.size

    @property
    def sd(self) -> float:
        """The sd of a_k at the first sample, sqrt(c P c) (stationary noise: its sd)."""
        return float(np.sqrt(self.c @ self.P @ self.c))

    @property
    def white(self) -> bool:
        """Whether a_k is white (independent from sample to sample)."""
        return self.order == 1 and self.A[0, 0] == 0.0

    @classmethod
    def first_order(cls, sd: float, phi: float = 0.0) -> ChannelNoise:
        """AR(1) noise a_k = phi a_{k-1} + sd sqrt(1 - phi^2) w_k, stationary sd `sd`.

        With phi = 0, white noise of sd `sd`. Every built-in model's channels are of this form.
        """
        sd, phi = float(sd), float(phi)
        return cls(
            np.array([[phi]]),
            np.array([sd * np.sqrt(1.0 - phi * phi)]),
            np.array([1.0]),
            np.array([[sd * sd]]),
        )


#: White unit noise: a channel the noise model leaves alone (the whitened likelihood's).
UNIT_WHITE = ChannelNoise.first_order(1.0)


def first_order_channels(
    scales: Sequence[float] | np.ndarray, phi: Sequence[float] | np.ndarray | None = None
) -> tuple[ChannelNoise, ...]:
    """Per channel sd scales[c] and AR(1) coefficient phi[c] (default 0: white), as `ChannelNoise`.

    One `ChannelNoise` per channel, from the (scales, phi) spelling that the filters also take.
    """
    scales = np.asarray(scales, dtype=float).ravel()
    phi = np.zeros(scales.size) if phi is None else np.asarray(phi, dtype=float).ravel()
    return tuple(ChannelNoise.first_order(s, p) for s, p in zip(scales, phi, strict=True))


class NoiseModel:
    """A sensor-noise model of the whitened likelihood (see the module docstring).

    Subclasses set `name` and `summary` and implement the methods below; ``channels`` is
    always the vehicle channels whose noise reaches the residual, in the vehicle's order, and
    ``hyper`` a row of the model's hyper-parameters in `parameter_names` order.
    """

    #: The registry name (``[inference] noise_model``).
    name: str = ""
    #: One line for the command line's help.
    summary: str = ""
    #: True for the model whose one white sd is the likelihood's own sigma (given, sampled
    #: or marginalised: the "white" model); it has no hyper-parameters of its own.
    takes_sigma: bool = False
    #: True when every channel's noise is white whatever the hyper-parameters: the banded
    #: likelihood then takes it as channel scales (vehicle parameters free, plug-in).
    white_channels: bool = False

    def parameter_names(self, channels: Sequence[str]) -> tuple[str, ...]:
        """Return the hyper-parameters' names for these channels."""
        raise NotImplementedError

    def is_parameter_name(self, name: str) -> bool:
        """Whether `name` may be one of this model's hyper-parameters for some vehicle.

        It is what the settings accept a prior for before the vehicle's channels are known.
        """
        return False

    def default_priors(self, channels: Sequence[str], white_sd: float) -> dict[str, object]:
        """Return the default priors of the hyper-parameters (name -> prior distribution).

        white_sd is the white model's sd estimate sqrt(Q/n) at the nominal parameters (m/s^2).
        """
        return {}

    def in_domain(self, hyper: np.ndarray, channels: Sequence[str]) -> np.ndarray:
        """Whether each row of hyper (n_sets, k) is inside the hyper-parameters' domain."""
        hyper = np.atleast_2d(np.asarray(hyper, dtype=float))
        return np.all(np.isfinite(hyper), axis=1)

    def plugin_start(self, channels: Sequence[str], white_sd: float) -> np.ndarray:
        """Where the plug-in's search starts, in its search coordinates (`from_search`)."""
        raise NotImplementedError

    def plugin_bounds(self, channels: Sequence[str], white_sd: float) -> list[tuple[float, float]]:
        """Return the plug-in search's bounds, one (low, high) per search coordinate."""
        raise NotImplementedError

    def from_search(self, u: np.ndarray, channels: Sequence[str]) -> np.ndarray:
        """Hyper-parameters from the plug-in search's coordinates u (default: the same)."""
        return np.asarray(u, dtype=float)

    def channel_noise(self, hyper: np.ndarray, channels: Sequence[str]) -> tuple[ChannelNoise, ...]:
        """Return the state-space form of each channel's noise under one row of hyper-parameters.

        The row is inside the domain; the result is one `ChannelNoise` per channel, in
        `channels` order.
        """
        raise NotImplementedError

    def for_problem(self, problem: Any) -> NoiseModel:
        """Return the model for one inverse problem; default: itself.

        A model that depends on the problem's model file (the record's decimation,
        `noise.sensor_filtered`) specialises itself here.
        """
        return self

    def simulated_values(
        self, channels: Sequence[str], sds: Sequence[float], ar_phi: float
    ) -> dict[str, float]:
        """Return the hyper-parameters of this model that the simulator's noise had.

        sds: each channel's sd, m/s^2; ar_phi: its AR(1) coefficient. The values are those of
        the hyper-parameters the model has: the truths of a simulated dataset.
        """
        return {}


class PerChannelNoiseModel(NoiseModel):
    """A model whose hyper-parameters are per channel, named ``<kind>_<channel>``.

    One for each kind in `kinds` and each channel (kind by kind, channels in order:
    sigma_z_s1, sigma_z_s2, ..., phi_z_s1, ...). `split` gives them per kind as
    (n_sets, n_channels) arrays.
    """

    #: The per-channel kinds of hyper-parameter, in order.
    kinds: tuple[str, ...] = ()

    def parameter_names(self, channels: Sequence[str]) -> tuple[str, ...]:
        """Return ``<kind>_<channel>`` for every kind in `kinds` and channel, kind by kind."""
        return tuple(f"{kind}_{c}" for kind in self.kinds for c in channels)

    def is_parameter_name(self, name: str) -> bool:
        """Whether `name` is ``<kind>_...`` for one of the `kinds`."""
        return name.startswith(tuple(f"{kind}_" for kind in self.kinds))

    def split(self, hyper: np.ndarray, channels: Sequence[str]) -> dict[str, np.ndarray]:
        """Rows of hyper-parameters (n_sets, k) as kind -> (n_sets, n_channels)."""
        hyper = np.atleast_2d(np.asarray(hyper, dtype=float))
        m = len(channels)
        if hyper.shape[1] != m * len(self.kinds):
            raise ValueError(
                f"noise model {self.name!r}: {m * len(self.kinds)} hyper-parameters for "
                f"{m} channels, got {hyper.shape[1]}"
            )
        return {kind: hyper[:, i * m : (i + 1) * m] for i, kind in enumerate(self.kinds)}
