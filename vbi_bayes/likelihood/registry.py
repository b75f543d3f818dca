"""The likelihood registry: name -> factory(problem, sigma) -> `Likelihood`.

``[inference] likelihood``, ``sample --likelihood`` and `make_likelihood` read it.

Registration is explicit: `vbi_bayes.likelihood` registers the built-in likelihoods in one
place (whitened, iid, highpass); one's own is registered by calling `register_likelihood`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from vbi_bayes.errors import ConfigError

if TYPE_CHECKING:
    from vbi_bayes.identify.inverse import InverseProblem
    from vbi_bayes.likelihood.base import Likelihood

#: A likelihood's factory: (problem, sigma) -> the likelihood.
Factory = Callable[["InverseProblem", "float | str | None"], "Likelihood"]

#: name -> factory, in registration order; its keys are the valid names.
LIKELIHOODS: dict[str, Factory] = {}


def register_likelihood(name: str, factory: Factory) -> Factory:
    """Add `factory` under `name` (a second one of that name replaces the first)."""
    LIKELIHOODS[name] = factory
    return factory


def unregister_likelihood(name: str) -> None:
    """Remove the likelihood `name` (no error if there is none)."""
    LIKELIHOODS.pop(name, None)


def likelihood_names() -> tuple[str, ...]:
    """Return the names ``[inference] likelihood`` accepts."""
    return tuple(LIKELIHOODS)


def make_likelihood(
    kind: str, problem: InverseProblem, sigma: float | str | None = None
) -> Likelihood:
    """Build the likelihood called `kind` ('whitened', 'iid', 'highpass' or a registered one)."""
    if kind not in LIKELIHOODS:
        raise ConfigError(f"unknown likelihood '{kind}' (valid: {', '.join(LIKELIHOODS)})")
    return LIKELIHOODS[kind](problem, sigma)
