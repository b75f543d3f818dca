"""Noise model "channels": white noise with an sd of its own on every channel.

Hyper-parameters sigma_<channel> (m/s^2), one per channel whose noise reaches the residual.
Default prior: log-uniform over `SIGMA_PRIOR_FACTOR` either side of the white model's sd
estimate sqrt(Q/n) at the nominal parameters. The plug-in searches log sd within e^7 of
that estimate, from it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from vbi_bayes.noise.base import ChannelNoise, PerChannelNoiseModel

#: Default prior of sigma_<channel>: log-uniform over this factor either side of the white
#: model's sd estimate.
SIGMA_PRIOR_FACTOR = 100.0
#: The plug-in's search of log sd_<channel>: within this either side of log(white sd).
LOG_SD_SEARCH = 7.0


class ChannelsNoiseModel(PerChannelNoiseModel):
    name = "channels"
    summary = "an sd per channel (sigma_<channel>)"
    kinds = ("sigma",)
    white_channels = True

    def default_priors(self, channels: Sequence[str], white_sd: float) -> dict[str, object]:
        from vbi_bayes.priors.distributions import LogUniform

        prior = LogUniform(white_sd / SIGMA_PRIOR_FACTOR, white_sd * SIGMA_PRIOR_FACTOR)
        return {f"sigma_{c}": prior for c in channels}

    def in_domain(self, hyper: np.ndarray, channels: Sequence[str]) -> np.ndarray:
        hyper = np.atleast_2d(np.asarray(hyper, dtype=float))
        ok = np.all(np.isfinite(hyper), axis=1)
        return ok & np.all(self.split(hyper, channels)["sigma"] > 0, axis=1)

    def plugin_start(self, channels: Sequence[str], white_sd: float) -> np.ndarray:
        return np.full(len(channels), np.log(white_sd))

    def plugin_bounds(self, channels: Sequence[str], white_sd: float) -> list[tuple[float, float]]:
        lo = np.log(white_sd)
        return [(lo - LOG_SD_SEARCH, lo + LOG_SD_SEARCH)] * len(channels)

    def from_search(self, u: np.ndarray, channels: Sequence[str]) -> np.ndarray:
        """log sds first (then any further kinds as they are)."""
        m = len(channels)
        return np.r_[np.exp(u[:m]), u[m:]]

    def channel_noise(self, hyper: np.ndarray, channels: Sequence[str]) -> tuple[ChannelNoise, ...]:
        sd = self.split(hyper, channels)["sigma"][0]
        return tuple(ChannelNoise.first_order(s) for s in sd)

    def simulated_values(
        self, channels: Sequence[str], sds: Sequence[float], ar_phi: float
    ) -> dict[str, float]:
        return {f"sigma_{c}": float(s) for c, s in zip(channels, sds, strict=True)}
