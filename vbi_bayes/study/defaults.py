"""The study's defaults that ``vbi-bayes study --help`` shows and its levels' rule, in a module
that imports nothing numerical (`vbi_bayes.study.design` uses them; the preflight too)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from vbi_bayes.errors import ConfigError

#: Noise levels of the paper's question (percent of the largest unsprung acceleration).
DEFAULT_LEVELS: tuple[float, ...] = (0.0, 0.001, 0.01, 0.03, 0.1, 0.3, 1.0)
#: The sensor noise's distributions (as [measurement] noise_kind).
NOISE_KINDS: tuple[str, ...] = ("uniform", "gaussian")
#: Where a replicate's true parameters come from: the model's nominal values, or a draw from
#: the prior of the free parameters (simulation-based calibration).
TRUTHS: tuple[str, ...] = ("nominal", "prior")
#: The largest noise level (percent of the largest unsprung acceleration): noise as large as
#: the signal's peak; beyond it a record holds no measurement, only noise.
MAX_LEVEL = 100.0


def part_failed(part: Mapping[str, Any]) -> bool:
    """Whether a replicate's part (its JSON record) has a posterior that failed (a verdict
    "failed: ...", `replicate.failed_summary`): what ``study --retry-failed`` runs again."""
    posteriors = part.get("posterior", {}).values()
    return any(str(p.get("verdict", "")).startswith("failed") for p in posteriors)


def parse_levels(text: str | Sequence[float]) -> tuple[float, ...]:
    """Levels from "0,0.001,0.01" (percent) or a sequence; each finite, 0 .. MAX_LEVEL."""
    if not isinstance(text, str):
        return tuple(float(v) for v in text)
    out = []
    for item in text.split(","):
        item = item.strip().rstrip("%")
        if not item:
            continue
        try:
            value = float(item)
        except ValueError:
            raise ConfigError(f"study --levels: not a number: {item!r}") from None
        if not (math.isfinite(value) and 0 <= value <= MAX_LEVEL):
            raise ConfigError(
                f"study --levels {text}: a level is a noise in percent of the signal's peak, "
                f"0 .. {MAX_LEVEL:g}, got {item}"
            )
        out.append(value)
    return tuple(out)
