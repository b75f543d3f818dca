"""The damage map of a posterior over per-element EI (the damage prior: `priors.damage`).

Pure functions on posterior draws (an array (n_draws, n_elements) of multipliers, or of
physical EI with the reference in the same units) give per element P(EI_j < (1 - d) EI_ref),
the reduction's posterior summary, the change between two campaigns and the detection /
false-alarm figures of a study.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from vbi_bayes.errors import DataError
from vbi_bayes.priors.damage import DEFAULT_THRESHOLD


def reductions(draws: np.ndarray, reference: np.ndarray | float = 1.0) -> np.ndarray:
    """delta = 1 - EI / EI_ref for each draw and element (same shape as draws)."""
    return 1.0 - np.asarray(draws, dtype=float) / np.asarray(reference, dtype=float)


def damage_probability(
    draws: np.ndarray, d: float = DEFAULT_THRESHOLD, reference: np.ndarray | float = 1.0
) -> np.ndarray:
    """Per element P(EI_j < (1 - d) EI_j,ref): the fraction of draws (axis 0) below."""
    draws = np.asarray(draws, dtype=float)
    return np.mean(draws < (1.0 - d) * np.asarray(reference, dtype=float), axis=0)


@dataclasses.dataclass(frozen=True)
class DamageSummary:
    """Per element: P(reduced by more than d), the reduction's posterior mean, median and
    central interval (``interval``, e.g. 0.9)."""

    threshold: float
    interval: float
    probability: np.ndarray
    mean: np.ndarray
    median: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    def covers(self, truth: np.ndarray) -> np.ndarray:
        """Whether each element's interval holds the true reduction."""
        truth = np.asarray(truth, dtype=float)
        return (self.lower <= truth) & (truth <= self.upper)


def summarize_damage(
    draws: np.ndarray,
    d: float = DEFAULT_THRESHOLD,
    reference: np.ndarray | float = 1.0,
    interval: float = 0.9,
) -> DamageSummary:
    """The damage map of a posterior: per element probability and severity."""
    delta = reductions(draws, reference)
    tail = 0.5 * (1.0 - interval)
    lo, med, hi = np.quantile(delta, [tail, 0.5, 1.0 - tail], axis=0)
    return DamageSummary(d, interval, damage_probability(draws, d, reference),
                         delta.mean(axis=0), med, lo, hi)  # fmt: skip


def change_between(
    baseline: np.ndarray,
    current: np.ndarray,
    d: float = DEFAULT_THRESHOLD,
    rng: np.random.Generator | None = None,
    interval: float = 0.9,
) -> DamageSummary:
    """The change from a baseline campaign to the current one, per element.

    baseline, current: posterior draws (n_draws, n_elements) of the same EI quantities (same
    reference) from two independent campaigns. Pairs each current draw with a baseline draw
    drawn at random (independent posteriors: their product is the joint), so the ratio
    current / baseline is a draw of the change; its summary gives P(EI_now < (1 - d) EI_then).
    """
    baseline = np.asarray(baseline, dtype=float)
    current = np.asarray(current, dtype=float)
    if baseline.ndim != 2 or current.ndim != 2 or baseline.shape[1] != current.shape[1]:
        raise DataError(
            f"draws must be (n_draws, n_elements) with the same elements; got "
            f"{baseline.shape} and {current.shape}"
        )
    rng = np.random.default_rng(0) if rng is None else rng
    paired = baseline[rng.integers(0, baseline.shape[0], current.shape[0])]
    return summarize_damage(current / paired, d, 1.0, interval)


def true_reductions(bridge) -> np.ndarray:
    """1 - EI_j / EI_j,intact of a model's `BridgeConfig` (its damage, per element)."""
    return 1.0 - np.asarray(bridge.EI) / np.asarray(bridge.EI_intact)


def detection_rates(
    probability: np.ndarray,
    truth: np.ndarray,
    d: float = DEFAULT_THRESHOLD,
    detect: float = 0.9,
    clear: float = 0.2,
) -> tuple[float, float]:
    """(detection rate, false-alarm rate) of one damage map against the true reductions.

    An element damaged by more than d counts as detected when its probability exceeds
    ``detect``; an element damaged by less than d raises a false alarm when its probability
    is at least ``clear``. A rate is NaN where no element is of its kind.
    """
    probability, truth = np.asarray(probability, dtype=float), np.asarray(truth, dtype=float)
    damaged = truth > d
    detected = float(np.mean(probability[damaged] > detect)) if damaged.any() else math.nan
    false = float(np.mean(probability[~damaged] >= clear)) if (~damaged).any() else math.nan
    return detected, false
