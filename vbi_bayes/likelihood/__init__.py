"""Likelihoods of the roughness mismatch e = R_1 - R_2 (docs/model.md sections 9-10).

`base.Likelihood` is the interface; the built-in likelihoods, registered here by name
(`registry`): ``whitened`` (the default, `whitened`: the sensor-noise model itself, exactly
whitened by Kalman filters), ``iid`` and ``highpass`` (`iid`). Built on them: the noise
models' hyper-parameters (`noise_hyper`), the half car's body equation (`body_equation`),
several passes (`multipass`) and their road consistency (`cross_pass`).
"""

from vbi_bayes.likelihood.base import Likelihood, white_noise_sd
from vbi_bayes.likelihood.iid import HighpassLikelihood, IIDLikelihood
from vbi_bayes.likelihood.registry import (
    LIKELIHOODS,
    likelihood_names,
    make_likelihood,
    register_likelihood,
    unregister_likelihood,
)
from vbi_bayes.likelihood.whitened import WhitenedLikelihood

for _name, _factory in (
    ("whitened", WhitenedLikelihood),
    ("iid", IIDLikelihood),
    ("highpass", HighpassLikelihood),
):
    register_likelihood(_name, _factory)

__all__ = [
    "LIKELIHOODS",
    "HighpassLikelihood",
    "IIDLikelihood",
    "Likelihood",
    "WhitenedLikelihood",
    "likelihood_names",
    "make_likelihood",
    "register_likelihood",
    "unregister_likelihood",
    "white_noise_sd",
]
