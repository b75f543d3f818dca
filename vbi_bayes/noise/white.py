"""Noise model "white": one white noise level on every channel, the likelihood's own sigma.

The whitened likelihood as it is: the sensor noise is white with the same sd on every
channel, and that sd is the likelihood's ``sigma`` (given, sampled as the parameter
``sigma``, or marginalised under Jeffreys' prior). No hyper-parameters of its own; the
filters see white unit noise on every channel (the sd scales the likelihood outside them).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from vbi_bayes.noise.base import UNIT_WHITE, ChannelNoise, NoiseModel


class WhiteNoiseModel(NoiseModel):
    name = "white"
    summary = "one white sd on every channel (the likelihood's sigma)"
    takes_sigma = True
    white_channels = True

    def parameter_names(self, channels: Sequence[str]) -> tuple[str, ...]:
        return ()

    def plugin_start(self, channels: Sequence[str], white_sd: float) -> np.ndarray:
        return np.zeros(0)

    def plugin_bounds(self, channels: Sequence[str], white_sd: float) -> list[tuple[float, float]]:
        return []

    def channel_noise(self, hyper: np.ndarray, channels: Sequence[str]) -> tuple[ChannelNoise, ...]:
        return (UNIT_WHITE,) * len(channels)
