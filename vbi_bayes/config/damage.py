"""The damage zones of a bridge as per-element factors of EI: what `BridgeConfig.EI` applies
to the file's intact EI, so that every part of the package (the beam, the simulator, the
inverse map's nominal model) reads the same damaged EI."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from vbi_bayes.config.model import DamageZone

__all__ = ["damage_factors", "unresolved_damage_edges"]


def damage_factors(length: float, n_elements: int, zones: Sequence[DamageZone]) -> np.ndarray:
    """EI_eff / EI_intact of each element (n_elements,) under damage zones.

    EI(x) is EI_intact times the product of (1 - reduction) of every zone that covers x
    (overlapping zones compound). An element that a zone covers whole gets that factor exactly;
    one that a zone edge cuts gets the flexibility-weighted (harmonic) mean over its length,
    h / integral(dx / factor(x)): its end rotations under a constant moment, and so its
    curvature energy, are those of the cut element (exact for constant moment; the error for
    a moment that varies over the element is in tests/unit/posterior/test_damage.py and the README).
    """
    h = length / n_elements
    nodes = np.arange(n_elements + 1) * h
    if not len(zones):
        return np.ones(n_elements)
    z = np.array([(zone.x_start, zone.x_end, zone.reduction) for zone in zones], dtype=float)
    # Pieces of constant EI: between consecutive breakpoints (nodes and zone edges).
    cuts = np.unique(np.concatenate([nodes, z[:, :2].ravel()]))
    left, right = cuts[:-1], cuts[1:]
    mid = 0.5 * (left + right)
    inside = (mid[:, None] > z[None, :, 0]) & (mid[:, None] < z[None, :, 1])
    factor = np.prod(np.where(inside, 1.0 - z[None, :, 2], 1.0), axis=1)
    element = np.clip(np.floor(mid / h).astype(int), 0, n_elements - 1)
    width = right - left
    flexibility = np.bincount(element, weights=width / factor, minlength=n_elements)
    # The pieces' own total length (h up to round-off) keeps an untouched element at exactly 1.
    return np.bincount(element, weights=width, minlength=n_elements) / flexibility


def unresolved_damage_edges(
    length: float, n_elements: int, zones: Sequence[DamageZone]
) -> list[float]:
    """Zone edges (m) that fall inside an element rather than on a node (relative 1e-9 of h):
    there the element carries the equivalent EI of `damage_factors`, not the exact step."""
    h = length / n_elements
    edges = sorted({x for zone in zones for x in (zone.x_start, zone.x_end)})
    return [x for x in edges if abs(x / h - round(x / h)) > 1e-9]
