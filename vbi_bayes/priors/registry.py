"""The prior registry: a spec's ``dist`` name -> its `Prior` class, and the specs read through it.

The specs are TOML tables or command-line strings (``{dist = "uniform", lower = 0.5,
upper = 1.5}`` or ``"uniform:0.5:1.5"``). The built-in distributions are registered in
`vbi_bayes.priors`; `register_distribution` adds one of a user's.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from vbi_bayes.errors import ConfigError
from vbi_bayes.priors.distributions import Prior

#: dist -> prior class (filled in `vbi_bayes.priors`, explicitly).
DISTRIBUTIONS: dict[str, type[Prior]] = {}


def register_distribution(cls: type[Prior]) -> type[Prior]:
    """Add a prior class to the spec registry under its ``dist``."""
    DISTRIBUTIONS[cls.dist] = cls
    return cls


def _parse_spec(spec: Mapping[str, Any] | str) -> Prior:
    if isinstance(spec, str):
        dist, *fields = (part.strip() for part in spec.split(":"))
    elif isinstance(spec, Mapping):
        if "dist" not in spec:
            raise ConfigError("missing key 'dist'")
        dist, values = spec["dist"], {k: v for k, v in spec.items() if k != "dist"}
    else:
        raise ConfigError(f"expected a table or a 'dist:value:...' string, got {spec!r}")
    cls = DISTRIBUTIONS.get(dist) if isinstance(dist, str) else None
    if cls is None:
        raise ConfigError(f"unknown distribution {dist!r} (valid: {', '.join(DISTRIBUTIONS)})")
    names = cls.parameter_names()
    if isinstance(spec, str):
        if len(fields) != len(names):
            raise ConfigError(
                f"{dist!r} takes {len(names)} values ({dist}:{':'.join(names)}), "
                f"got {len(fields)} in {spec!r}"
            )
        try:
            values = dict(zip(names, map(float, fields), strict=True))
        except ValueError:
            raise ConfigError(f"values must be numbers in {spec!r}") from None
    for key in values:
        if key not in names:
            raise ConfigError(f"unknown key {key!r} for {dist} (valid: {', '.join(names)})")
    for key in names:
        if key not in values:
            raise ConfigError(f"missing key {key!r} for {dist}")
    return cls(**values)


def prior_from_spec(name: str, spec: Mapping[str, Any] | str | Prior) -> Prior:
    """Build the prior of parameter `name` from its TOML table or CLI string form.

    A `Prior` instance is returned as it is. Raises ConfigError naming `name`.
    """
    if isinstance(spec, Prior):
        return spec
    try:
        return _parse_spec(spec)
    except ConfigError as err:
        raise ConfigError(f"prior for {name!r}: {err}") from None
