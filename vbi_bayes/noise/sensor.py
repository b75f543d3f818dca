"""Noise model "sensor": white noise, a constant offset and a random-walk drift per channel.

A channel's acceleration noise at record sample k (docs/model.md section 10b):

    n_k = sigma w_k + o + d_k,   d_0 = 0,  d_k = d_{k-1} + q eta_k,   o ~ N(0, OFFSET_PRIOR_SD^2)

w, eta white unit noise; sigma the white sd per sample (the density's sigma = D sqrt(rate / 2)
with the quantisation's LSB^2 / 12 added to sigma^2); q the drift's step sd per sample
(q = drift density x sqrt(dt)). Its covariance is sigma^2 delta_jk + OFFSET_PRIOR_SD^2 +
q^2 min(j, k). The offset and the drift are nuisance states marginalised exactly by the
filters: their prior is Gaussian, so the marginal is Gaussian with that covariance. The
offset's prior sd, `OFFSET_PRIOR_SD` (0.1 m/s^2, about 10 mg), is wide against what a record
keeps of a sensor's offset: vehicle accelerations are deviations from the static equilibrium,
so a record has its at-rest reading (with the offset) taken off, and what remains is of the
order of the noise over the rest period. Wider priors cost precision in the covariance-form
filters (the offset's twice-integrated variance against the noise's: a ratio of 1e15 at
1 m/s^2); tests/unit/noise/test_sensor_noise.py states what the width changes.

The filters take one white input per channel (`base.ChannelNoise`). Offset + drift is one
level m (o at k = 0, then a random walk); level plus white noise has the same covariance as
its innovations form with one input, which is what `sensor_channel` builds:

    n_k = e_k + m_k,   m_k = m_{k-1} + g e_{k-1},   e_k ~ N(0, sigma^2 / (1 - g))

with g^2 / (1 - g) = q^2 / sigma^2 and Var(m_0) = OFFSET_PRIOR_SD^2 - g sigma^2 / (1 - g): the
covariances agree term by term (equal variances, equal lag-j covariances for every j), so the
likelihood is exact, not a steady-state approximation.

Hyper-parameters per channel whose noise reaches the residual: sigma_<channel> (m/s^2) and
walk_<channel> (the drift's step sd per record sample, m/s^2; the density is walk /
sqrt(dt)). Default priors: sigma as in "channels"; walk log-uniform over
`WALK_PRIOR_RANGE` x sigma's estimate. Domain: sigma, walk > 0 and the drift's one-step share
of the level, g sigma^2 / (1 - g) (about walk x sigma), within the offsets' prior variance.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from vbi_bayes.noise.base import ChannelNoise
from vbi_bayes.noise.channels import ChannelsNoiseModel

#: The offset's prior sd (m/s^2): a proper Gaussian, wide enough to be effectively diffuse.
OFFSET_PRIOR_SD = 0.1
#: Default prior of walk_<channel>: log-uniform over these factors of the white sd estimate.
WALK_PRIOR_RANGE = (1e-7, 1e-1)
#: The plug-in's search of log walk_<channel>: from this factor of the white sd estimate ...
WALK_START = 1e-3
#: ... within these factors of it.
WALK_SEARCH_RANGE = (1e-9, 1e-1)


def _innovations(sigma, walk):
    """(g, var_e) of the innovations form: g the root in [0, 1) of g^2 = r (1 - g),
    r = (walk / sigma)^2, and var_e = sigma^2 / (1 - g); elementwise on arrays."""
    r = (np.asarray(walk, dtype=float) / sigma) ** 2
    g = 0.5 * (np.sqrt(r * r + 4.0 * r) - r)
    return g, sigma * sigma / (1.0 - g)


def sensor_channel(sigma: float, walk: float, offset_sd: float = OFFSET_PRIOR_SD) -> ChannelNoise:
    """One channel's white noise (sd sigma), offset (prior sd offset_sd) and drift (step sd
    walk per sample) as a `ChannelNoise` of order 2 in innovations form (module docstring).

    State s = (e, m): a = e + m, e_k = sigma_e w_k, m_k = m_{k-1} + g e_{k-1}.
    """
    sigma, walk = float(sigma), float(walk)
    g, var_e = _innovations(sigma, walk)
    var_m0 = offset_sd * offset_sd - g * var_e
    if not var_m0 >= 0.0:
        raise ValueError(
            f"sensor_channel: offset prior sd {offset_sd:g} below the drift's innovation "
            f"sqrt(g var_e) = {np.sqrt(g * var_e):g} m/s^2"
        )
    return ChannelNoise(
        np.array([[0.0, 0.0], [g, 1.0]]),
        np.array([np.sqrt(var_e), 0.0]),
        np.array([1.0, 1.0]),
        np.diag([var_e, var_m0]),
    )


def sensor_covariance(
    n: int, sigma: float, walk: float, offset_sd: float = OFFSET_PRIOR_SD
) -> np.ndarray:
    """The (n, n) covariance of one channel's noise over n samples, built from the physical
    model directly: sigma^2 delta_jk + offset_sd^2 + walk^2 min(j, k) (the tests' reference)."""
    k = np.arange(n)
    return sigma * sigma * np.eye(n) + offset_sd * offset_sd + walk * walk * np.minimum.outer(k, k)


class SensorNoiseModel(ChannelsNoiseModel):
    name = "sensor"
    summary = ("white sd, offset and random-walk drift per channel (sigma_<channel>, "
               "walk_<channel>; the offsets marginalised)")  # fmt: skip
    kinds = ("sigma", "walk")
    white_channels = False
    #: The offsets' prior sd (m/s^2); an instance may set its own.
    offset_sd: float = OFFSET_PRIOR_SD

    def default_priors(self, channels: Sequence[str], white_sd: float) -> dict[str, object]:
        from vbi_bayes.priors.distributions import LogUniform

        out = super().default_priors(channels, white_sd)
        lo, hi = WALK_PRIOR_RANGE
        out.update({f"walk_{c}": LogUniform(white_sd * lo, white_sd * hi) for c in channels})
        return out

    def in_domain(self, hyper: np.ndarray, channels: Sequence[str]) -> np.ndarray:
        parts = self.split(hyper, channels)
        ok = super().in_domain(hyper, channels) & np.all(parts["walk"] > 0, axis=1)
        with np.errstate(all="ignore"):  # rows outside fail the first test anyway
            g, var_e = _innovations(parts["sigma"], parts["walk"])
        # the drift's one-step share of the level must fit under the offsets' prior
        return ok & np.all(g * var_e <= self.offset_sd**2, axis=1)

    def plugin_start(self, channels: Sequence[str], white_sd: float) -> np.ndarray:
        start = np.log(white_sd * WALK_START)
        return np.r_[super().plugin_start(channels, white_sd), np.full(len(channels), start)]

    def plugin_bounds(self, channels: Sequence[str], white_sd: float) -> list[tuple[float, float]]:
        lo, hi = (np.log(white_sd * f) for f in WALK_SEARCH_RANGE)
        return super().plugin_bounds(channels, white_sd) + [(lo, hi)] * len(channels)

    def from_search(self, u: np.ndarray, channels: Sequence[str]) -> np.ndarray:
        """log sds, then log walks."""
        return np.exp(np.asarray(u, dtype=float))

    def channel_noise(self, hyper: np.ndarray, channels: Sequence[str]) -> tuple[ChannelNoise, ...]:
        parts = self.split(hyper, channels)
        return tuple(sensor_channel(s, w, self.offset_sd)
                     for s, w in zip(parts["sigma"][0], parts["walk"][0], strict=True))  # fmt: skip
