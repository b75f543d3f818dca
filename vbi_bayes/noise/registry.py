"""The noise-model registry: name -> `NoiseModel`.

``[inference] noise_model``, ``sample --noise-model`` and ``vb.sample(noise_model=...)`` read
it.

Registration is explicit: `vbi_bayes.noise` registers the built-in models in one place, and
a model of one's own is registered by calling `register_noise_model` (the tests do so with a
toy one).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from vbi_bayes.errors import ConfigError

if TYPE_CHECKING:
    from vbi_bayes.noise.base import NoiseModel

#: name -> noise model, in the order `sample --help` lists them.
NOISE_MODELS: dict[str, NoiseModel] = {}


def register_noise_model(model: NoiseModel) -> NoiseModel:
    """Add `model` under its ``name`` (a second one of that name replaces the first)."""
    if not model.name:
        raise ValueError(f"{type(model).__name__}: a noise model needs a name")
    NOISE_MODELS[model.name] = model
    return model


def unregister_noise_model(name: str) -> None:
    """Remove the noise model `name` (no error if there is none)."""
    NOISE_MODELS.pop(name, None)


def noise_model_names() -> tuple[str, ...]:
    """Return the names ``[inference] noise_model`` and ``--noise-model`` accept."""
    return tuple(NOISE_MODELS)


def get_noise_model(name: str, where: str = "noise_model") -> NoiseModel:
    """Return the noise model `name`.

    An unknown name is a one-line ConfigError naming `where` and the valid names.
    """
    try:
        return NOISE_MODELS[name]
    except (KeyError, TypeError):
        raise ConfigError(f"{where}: unknown {name!r} (valid: {', '.join(NOISE_MODELS)})") from None
