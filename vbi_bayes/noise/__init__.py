"""The residual's sensor-noise models and their Kalman filters.

The models (`base.NoiseModel`) are registered here by name; the filters are `kalman`,
`varying`, `hyper_filter` and `multirate` (`banded` for white noise).

Built-in models: white (one sd, the likelihood's sigma), channels (an sd per channel), ar1
(an sd and an AR(1) coefficient per channel), sensor (an sd and a random-walk drift per channel,
the offsets marginalised), sensor_filtered (the same with the white noise entered before the
anti-aliasing filter).
"""

from vbi_bayes.noise.ar1 import AR1NoiseModel
from vbi_bayes.noise.base import ChannelNoise, NoiseModel, PerChannelNoiseModel
from vbi_bayes.noise.channels import ChannelsNoiseModel
from vbi_bayes.noise.registry import (
    NOISE_MODELS,
    get_noise_model,
    noise_model_names,
    register_noise_model,
    unregister_noise_model,
)
from vbi_bayes.noise.sensor import SensorNoiseModel
from vbi_bayes.noise.sensor_filtered import FilteredSensorNoiseModel
from vbi_bayes.noise.white import WhiteNoiseModel

for _model in (
    WhiteNoiseModel(),
    ChannelsNoiseModel(),
    AR1NoiseModel(),
    SensorNoiseModel(),
    FilteredSensorNoiseModel(),
):
    register_noise_model(_model)

__all__ = [
    "NOISE_MODELS",
    "ChannelNoise",
    "NoiseModel",
    "PerChannelNoiseModel",
    "get_noise_model",
    "noise_model_names",
    "register_noise_model",
    "unregister_noise_model",
]
