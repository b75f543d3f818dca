"""A simple per-parameter mode count of a weighted sample (draws or grid points).

PLACEHOLDER: the engines' modes machinery (issue 7) will replace `marginal_modes`; a study
calls nothing else from here, so swapping it is one line in `replicate.py`.

The marginal of each parameter is a weighted histogram over its central 99.8 %, smoothed by a
Gaussian kernel of SMOOTH_BINS bins (or one grid cell, if wider: a grid's points form a comb in
projection); a mode is a local maximum above MIN_HEIGHT of the highest one whose valley
towards every taller neighbour is below MAX_VALLEY of its own height (so that histogram noise
on a flat top does not count). The main mode is the highest; its basin runs to
the valleys on either side, and the mass outside it is what the other basins hold.
"""

from __future__ import annotations

import numpy as np

BINS = 60
SMOOTH_BINS = 1.5
MIN_HEIGHT = 0.05
MAX_VALLEY = 0.5
TAIL = 1e-3


def _smoothed_histogram(
    x: np.ndarray, w: np.ndarray, resolution: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    order = np.argsort(x)
    cdf = np.cumsum(w[order]) / w.sum()
    lo, hi = np.interp([TAIL, 1 - TAIL], cdf, x[order])
    if not hi - lo > 1e-12 * max(1.0, abs(hi)):  # a spike (noise-free data): one mode
        return np.array([lo, hi]), np.array([1.0])
    edges = np.linspace(lo, hi, BINS + 1)
    h, _ = np.histogram(x, bins=edges, weights=w)
    # A grid's points are a comb in projection: smooth over at least one projected cell.
    width = max(SMOOTH_BINS, resolution / (edges[1] - edges[0]))
    k = np.arange(-int(np.ceil(4 * width)), int(np.ceil(4 * width)) + 1)
    kernel = np.exp(-0.5 * (k / width) ** 2)
    return edges, np.convolve(h, kernel / kernel.sum(), mode="same")


def _peaks(h: np.ndarray) -> list[int]:
    """Indices of the kept local maxima of a smoothed histogram, highest first."""
    padded = np.concatenate([[-np.inf], h, [-np.inf]])
    rising, falling = padded[1:-1] > padded[:-2], padded[1:-1] >= padded[2:]
    cand = np.flatnonzero(rising & falling).tolist()
    cand = [i for i in cand if h[i] >= MIN_HEIGHT * h.max()]
    kept = []
    for i in sorted(cand, key=lambda j: -h[j]):
        # The valley between this peak and every taller kept one must be deep enough.
        if all(h[min(i, j) : max(i, j) + 1].min() <= MAX_VALLEY * h[i] for j in kept):
            kept.append(i)
    return kept


def marginal_modes(
    values: np.ndarray, weights: np.ndarray | None = None, resolution: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(number of modes, mass outside the main mode) per column of `values` (n, d) or (n,),
    each row weighted by `weights` (n,) (default: equal weights, i.e. draws). resolution (d,):
    for grid points, the extent of one grid cell along each parameter (the smoothing is at
    least that wide)."""
    values = np.asarray(values, dtype=float)
    if values.ndim == 1:
        values = values[:, None]
    w = np.ones(values.shape[0]) if weights is None else np.asarray(weights, dtype=float)
    n_modes = np.zeros(values.shape[1])
    outside = np.zeros(values.shape[1])
    res = np.zeros(values.shape[1]) if resolution is None else np.asarray(resolution, float)
    for i in range(values.shape[1]):
        edges, h = _smoothed_histogram(values[:, i], w, float(res[i]))
        peaks = _peaks(h)
        n_modes[i] = max(len(peaks), 1)
        if len(peaks) < 2:
            continue
        ordered = sorted(peaks)
        main = ordered.index(peaks[0])
        # Basin of the main mode: from the valley below it to the valley above it.
        lo_edge = -np.inf if main == 0 else _valley(edges, h, ordered[main - 1], ordered[main])
        hi_edge = (
            np.inf if main == len(ordered) - 1
            else _valley(edges, h, ordered[main], ordered[main + 1])
        )  # fmt: skip
        x = values[:, i]
        inside = (x >= lo_edge) & (x <= hi_edge)
        outside[i] = float(w[~inside].sum() / w.sum())
    return n_modes, outside


def _valley(edges: np.ndarray, h: np.ndarray, a: int, b: int) -> float:
    """The x of the lowest histogram bin between peaks a < b."""
    j = a + int(np.argmin(h[a : b + 1]))
    return float(0.5 * (edges[j] + edges[j + 1]))
