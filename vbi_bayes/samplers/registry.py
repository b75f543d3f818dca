"""The sampler registry: name -> `Sampler`.

`sample --sampler`, `[inference] sampler`, the diagnostics and the posterior files read it.

Registration is explicit: `vbi_bayes.samplers` registers the built-in samplers in one place,
and a user's own sampler is registered by calling `register` (tests do so with a toy one).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from vbi_bayes.errors import ConfigError

if TYPE_CHECKING:
    from vbi_bayes.samplers.base import Sampler

#: name -> sampler, in the order `sample --help` lists them.
SAMPLERS: dict[str, Sampler] = {}


def register(sampler: Sampler) -> Sampler:
    """Add `sampler` under its ``name`` (a second one of that name replaces the first)."""
    SAMPLERS[sampler.name] = sampler
    return sampler


def unregister(name: str) -> None:
    """Remove the sampler `name` (no error if there is none)."""
    SAMPLERS.pop(name, None)


def sampler_names() -> tuple[str, ...]:
    """Return the names `[inference] sampler` and `--sampler` accept."""
    return tuple(SAMPLERS)


def get_sampler(name: str, where: str = "sampler") -> Sampler:
    """Return the sampler `name`.

    An unknown name is a ConfigError naming `where` and the valid names.
    """
    try:
        return SAMPLERS[name]
    except KeyError:
        raise ConfigError(f"{where}: unknown {name!r} (valid: {', '.join(SAMPLERS)})") from None


def is_markov(name: str) -> bool:
    """Whether the draws of sampler `name` are Markov chains.

    For a name no longer registered (read from an old file): emcee and pt were the
    Markov-chain samplers.
    """
    sampler = SAMPLERS.get(name)
    if sampler is None:
        return name in ("emcee", "pt", "auto", "mcmc")
    return bool(sampler.markov_chains)
