"""The interface every sampler implements (emcee, pt, dynesty, grid).

A sampler turns a `Target` (prior x vectorised log-likelihood) into a `SamplerResult`:
equally weighted draws arranged as chains, plus what the sampler knows about its own
reliability. Everything after that (the DataTree, the modes table, the verdict, the report) is
shared code and treats every sampler alike.

Chains: ``draws`` is (n_chain, n_draw, ndim) with n_chain = n_ensembles * chains_per_ensemble.
A Markov-chain sampler maps walkers to chains (ensemble-major); a weighted sampler (dynesty, grid)
resamples its weighted points into equally weighted draws, one chain per independent run (or
a single chain), and keeps the weighted originals in ``weighted``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import xarray as xr

from vbi_bayes.errors import ConfigError
from vbi_bayes.priors.prior_set import PriorSet

LogLikelihood = Callable[[np.ndarray], np.ndarray]
JSONValue = Any


@dataclasses.dataclass
class Target:
    """What a sampler samples: independent priors times a vectorised log-likelihood.

    log_likelihood maps theta (n, ndim) to (n,) values (-inf allowed, never NaN) and is only
    called on rows inside the prior support. fingerprint is JSON-able and names everything a
    checkpoint must match to be resumed (data sha256, likelihood, free parameters, priors).
    """

    log_likelihood: LogLikelihood
    priors: PriorSet
    fingerprint: dict[str, JSONValue] = dataclasses.field(default_factory=dict)

    @property
    def names(self) -> tuple[str, ...]:
        """Parameter names, in the order of theta's columns (the priors')."""
        return self.priors.names

    @property
    def ndim(self) -> int:
        """Number of free parameters (theta's columns)."""
        return self.priors.ndim


@dataclasses.dataclass
class SamplerResult:
    """Output of one sampler run, before the shared tree building.

    draws (n_chain, n_draw, ndim), log_likelihood and log_prior (n_chain, n_draw): equally
    weighted posterior draws (burn-in removed). n_ensembles: independent groups of chains
    (R-hat is computed across them). checks: each criterion of the sampler's own verdict
    (name -> passed); converged is their conjunction as the sampler judged it. facts:
    sampler-specific JSON-able numbers (tau, swap acceptance, ladder, log_z, log_z_err, ...).
    weighted: the weighted originals (dynesty's dead points, the grid's points): dims
    (sample,), one variable per parameter plus ``weight`` (normalised) and ``log_likelihood``.
    """

    sampler: str
    draws: np.ndarray
    log_likelihood: np.ndarray
    log_prior: np.ndarray
    n_ensembles: int
    converged: bool
    checks: dict[str, bool] = dataclasses.field(default_factory=dict)
    warnings: list[str] = dataclasses.field(default_factory=list)
    facts: dict[str, JSONValue] = dataclasses.field(default_factory=dict)
    evaluations: int = 0
    wall_s: float = 0.0
    weighted: xr.Dataset | None = None

    def __post_init__(self) -> None:
        if self.draws.ndim != 3:
            raise ValueError(f"draws must be (n_chain, n_draw, ndim), got {self.draws.shape}")
        if self.log_likelihood.shape != self.draws.shape[:2]:
            raise ValueError("log_likelihood must be (n_chain, n_draw)")
        if self.log_prior.shape != self.draws.shape[:2]:
            raise ValueError("log_prior must be (n_chain, n_draw)")
        if self.draws.shape[0] % self.n_ensembles:
            raise ValueError("n_chain must be a multiple of n_ensembles")


class Sampler(Protocol):
    """A sampler: its registry ``name``, what it is built on and how it runs.

    ``library``: (name, version) of the library behind it, recorded in every posterior file.
    ``markov_chains``: whether its draws are Markov chains (then the verdict checks R-hat
    across ensembles, autocorrelation and stuck walkers) or resampled weighted points.
    ``options_table``: the ``[inference.<table>]`` of a model file that holds its options.
    """

    # Read-only (properties): a sampler may set each as a class attribute or compute it.
    @property
    def name(self) -> str:
        """The registry name (``sample --sampler``, ``[inference] sampler``)."""

    @property
    def library(self) -> tuple[str, str]:
        """(name, version) of the library behind the sampler."""

    @property
    def markov_chains(self) -> bool:
        """Whether its draws are Markov chains."""

    @property
    def options_table(self) -> str:
        """The ``[inference.<table>]`` that holds its options."""

    def settings(self, options: Mapping[str, Any]) -> Any:
        """Validate sampler options (ConfigError naming the key) into a settings object."""

    def check(self, target: Target, settings: Any) -> None:
        """Refuse a target or settings the sampler cannot handle (ConfigError), before any work."""

    def prepare(self, settings: Any, scan: Any, priors: PriorSet, init: str, seed: int) -> Any:
        """Return the settings and start points from the likelihood scan's modes: (settings, start).

        start is (n, ndim) or None. init is ``[inference] init`` ("fit" or "prior").
        """

    def run(
        self,
        target: Target,
        settings: Any,
        *,
        seed: int,
        checkpoint: Path | None = None,
        resume: bool = False,
        progress: bool = True,
        start: np.ndarray | None = None,
    ) -> SamplerResult:
        """Sample target.

        checkpoint: the sampler's own file (a resume continues it to the same end; a
        fingerprint mismatch is a ConfigError); start: optional initial positions (n, ndim) for
        samplers that take them (walkers seeded in every mode).
        """

    def modes(self, result: SamplerResult) -> Any:
        """Return the modes the sampler itself found (a list of `modes.Mode`), or None.

        None: then the likelihood scan's modes are tabulated.
        """


class SamplerDefaults:
    """Defaults for samplers that take start points but no scan-informed moves (pt, dynesty, grid).

    Such a sampler draws what it needs from a pool of points seeded in every mode; its options
    are in ``[inference.<name>]``.
    """

    #: The registry name: each sampler sets its own.
    name: str
    markov_chains = False
    #: Whether its weights are exact (no Monte Carlo error on the mode masses): the grid's.
    exact_weights = False
    #: Seeded start points offered by `prepare` (the sampler takes what it needs).
    START_POOL = 256

    @property
    def options_table(self) -> str:
        """The sampler's name: its options are in ``[inference.<name>]``."""
        return self.name

    def check(self, target: Target, settings: Any) -> None:
        """Accept every target and settings (a sampler with limits overrides this)."""
        return None

    def defaults_from(self, common: Any) -> dict[str, Any]:
        """Option defaults taken from the run's common settings (`SamplerSettings`)."""
        return {}

    def prepare(self, settings: Any, scan: Any, priors: PriorSet, init: str, seed: int) -> Any:
        """Return (settings, start): `START_POOL` points seeded in the scan's modes, or None.

        The points are drawn when the scan found modes and init is "fit"; otherwise start is
        None. The settings are returned as they are.
        """
        from vbi_bayes.samplers.modes import mode_starts

        if scan.modes and init == "fit":
            return settings, mode_starts(scan.modes, priors, 1, self.START_POOL, seed)
        return settings, None

    def modes(self, result: SamplerResult) -> Any:
        """Return None: the likelihood scan's modes are tabulated."""
        return None


def check_fingerprint(
    path: Path, saved: Mapping[str, JSONValue], expected: Mapping[str, JSONValue]
) -> None:
    """Refuse to resume checkpoint `path` unless every key of `expected` matches `saved`.

    Raises ConfigError naming the file, the first differing key and both values.
    """
    import json

    for key, value in expected.items():
        if key not in saved or saved[key] != value:
            raise ConfigError(
                f"checkpoint file '{path}' was written with {key} = "
                f"{json.dumps(saved.get(key))}, not {json.dumps(value)}: "
                "restore the setting or delete the file"
            )
