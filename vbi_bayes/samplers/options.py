"""Validation of sampler options: one-line ConfigErrors that name ``<sampler>.<key>``.

Every sampler's settings are a dataclass; `settings_from_options` builds one from a mapping
(TOML table or CLI overrides), refusing unknown keys, and the checks below validate fields.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from vbi_bayes.errors import ConfigError


def settings_from_options[T](cls: type[T], sampler: str, options: Mapping[str, Any]) -> T:
    """``cls(**options)`` after refusing keys that are not fields of `cls`."""
    if not isinstance(options, Mapping):
        raise ConfigError(f"{sampler}: options must be a table of keys (got {options!r})")
    valid = [field.name for field in dataclasses.fields(cls)]  # type: ignore[arg-type]
    for key in options:
        if key not in valid:
            raise ConfigError(f"{sampler}.{key}: unknown option (valid: {', '.join(valid)})")
    return cls(**options)


def check_int(sampler: str, key: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ConfigError(f"{sampler}.{key}: must be an integer >= {minimum} (got {value!r})")
    return int(value)


def check_number(
    sampler: str, key: str, value: Any, *, low: float = 0.0, high: float = math.inf
) -> float:
    """A finite number in the open interval (low, high)."""
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float, np.number))
        or not math.isfinite(value)
        or not low < value < high
    ):
        where = f"> {low:g}" if high == math.inf else f"in ({low:g}, {high:g})"
        raise ConfigError(f"{sampler}.{key}: must be a number {where} (got {value!r})")
    return float(value)


def check_bool(sampler: str, key: str, value: Any) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise ConfigError(f"{sampler}.{key}: must be true or false (got {value!r})")
    return bool(value)


def check_choice(sampler: str, key: str, value: Any, valid: tuple[str, ...]) -> str:
    if value not in valid:
        raise ConfigError(f"{sampler}.{key}: unknown value {value!r} (valid: {', '.join(valid)})")
    return value
