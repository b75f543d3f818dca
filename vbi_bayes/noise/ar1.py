"""Noise model "ar1": per channel an sd and an AR(1) coefficient.

a_k = phi a_{k-1} + sd sqrt(1 - phi^2) w_k on each channel whose noise reaches the residual:
hyper-parameters sigma_<channel> (the stationary sd, m/s^2, as in "channels") and
phi_<channel> (0 <= phi < 1). Default prior of phi_<channel>: uniform on
0 .. `PHI_PRIOR_UPPER`; the plug-in searches phi on 0 .. `PHI_SEARCH_UPPER` from
`PHI_START`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from vbi_bayes.noise.base import ChannelNoise
from vbi_bayes.noise.channels import ChannelsNoiseModel

#: Default prior of phi_<channel>: uniform on [0, PHI_PRIOR_UPPER].
PHI_PRIOR_UPPER = 0.99
#: The plug-in's search of phi_<channel>: from PHI_START within [0, PHI_SEARCH_UPPER].
PHI_START = 0.5
PHI_SEARCH_UPPER = 0.999


class AR1NoiseModel(ChannelsNoiseModel):
    name = "ar1"
    summary = "an sd and an AR(1) coefficient per channel (sigma_<channel>, phi_<channel>)"
    kinds = ("sigma", "phi")
    white_channels = False

    def default_priors(self, channels: Sequence[str], white_sd: float) -> dict[str, object]:
        from vbi_bayes.priors.distributions import Uniform

        out = super().default_priors(channels, white_sd)
        out.update({f"phi_{c}": Uniform(0.0, PHI_PRIOR_UPPER) for c in channels})
        return out

    def in_domain(self, hyper: np.ndarray, channels: Sequence[str]) -> np.ndarray:
        phi = self.split(hyper, channels)["phi"]
        return super().in_domain(hyper, channels) & np.all((phi >= 0) & (phi < 1), axis=1)

    def plugin_start(self, channels: Sequence[str], white_sd: float) -> np.ndarray:
        return np.r_[super().plugin_start(channels, white_sd), np.full(len(channels), PHI_START)]

    def plugin_bounds(self, channels: Sequence[str], white_sd: float) -> list[tuple[float, float]]:
        sds = super().plugin_bounds(channels, white_sd)
        return sds + [(0.0, PHI_SEARCH_UPPER)] * len(channels)

    def channel_noise(self, hyper: np.ndarray, channels: Sequence[str]) -> tuple[ChannelNoise, ...]:
        parts = self.split(hyper, channels)
        return tuple(ChannelNoise.first_order(s, p)
                     for s, p in zip(parts["sigma"][0], parts["phi"][0], strict=True))  # fmt: skip

    def simulated_values(
        self, channels: Sequence[str], sds: Sequence[float], ar_phi: float
    ) -> dict[str, float]:
        out = super().simulated_values(channels, sds, ar_phi)
        out.update({f"phi_{c}": float(ar_phi) for c in channels})
        return out
