"""The independent priors of all free parameters, in order: the ``priors`` of every `Target`."""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np

from vbi_bayes.errors import ConfigError
from vbi_bayes.priors.distributions import Prior
from vbi_bayes.priors.registry import prior_from_spec


class PriorSet(Mapping[str, Prior]):
    """Independent priors of the free parameters, in a fixed order (the columns of theta)."""

    def __init__(self, priors: Mapping[str, Prior | Mapping[str, Any] | str]) -> None:
        if not priors:
            raise ConfigError("priors: at least one free parameter is needed")
        self._priors: dict[str, Prior] = {}
        for name, spec in priors.items():
            if not isinstance(name, str) or not name:
                raise ConfigError(f"priors: parameter names must be non-empty strings ({name!r})")
            self._priors[name] = prior_from_spec(name, spec)

    @classmethod
    def from_spec(cls, spec: Mapping[str, Mapping[str, Any] | str]) -> PriorSet:
        """Inverse of `to_spec`."""
        return cls(spec)

    def __getitem__(self, name: str) -> Prior:
        return self._priors[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._priors)

    def __len__(self) -> int:
        return len(self._priors)

    def __repr__(self) -> str:
        inner = ", ".join(f"{name!r}: {prior!r}" for name, prior in self._priors.items())
        return f"PriorSet({{{inner}}})"

    @property
    def names(self) -> tuple[str, ...]:
        """Parameter names in column order."""
        return tuple(self._priors)

    @property
    def ndim(self) -> int:
        """Number of free parameters."""
        return len(self._priors)

    @property
    def support(self) -> tuple[np.ndarray, np.ndarray]:
        """Arrays (lo, hi) of shape (ndim,)."""
        lo, hi = zip(*(prior.support for prior in self._priors.values()), strict=True)
        return np.array(lo), np.array(hi)

    def logpdf(self, theta: np.ndarray) -> np.ndarray:
        """Joint log density of the rows of theta (..., ndim) -> (...)."""
        theta = self._columns(theta, "theta")
        return sum(
            (prior.logpdf(theta[..., i]) for i, prior in enumerate(self._priors.values())),
            start=np.zeros(theta.shape[:-1]),
        )

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """Return n joint draws, shape (n, ndim)."""
        return np.column_stack([prior.sample(rng, n) for prior in self._priors.values()])

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """Prior transform: unit-cube points u (..., ndim) -> theta (..., ndim).

        The inverse CDFs column by column (the priors are independent).
        """
        u = self._columns(u, "u")
        return np.stack([p.ppf(u[..., i]) for i, p in enumerate(self._priors.values())], -1)

    def cdf(self, theta: np.ndarray) -> np.ndarray:
        """Inverse of `ppf`: theta (..., ndim) -> unit-cube points (..., ndim)."""
        theta = self._columns(theta, "theta")
        return np.stack([p.cdf(theta[..., i]) for i, p in enumerate(self._priors.values())], -1)

    def _columns(self, x: np.ndarray, name: str) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.shape[-1:] != (self.ndim,):
            raise ValueError(f"{name} must have {self.ndim} columns, got shape {x.shape}")
        return x

    def to_spec(self) -> dict[str, dict[str, Any]]:
        """``{name: prior.to_spec()}``, JSON- and TOML-serialisable."""
        return {name: prior.to_spec() for name, prior in self._priors.items()}
