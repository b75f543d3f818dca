"""Convergence of MCMC runs: autocorrelation times, R-hat across ensembles, stuck walkers.

The verdict of an MCMC sampler rests on checks a stuck walker cannot hide from:

* ``chain_over_tau``, ``tau_stable``: every ensemble is longer than `tau_factor` (50) integrated
  autocorrelation times and tau has settled (changed by less than `tau_rtol` since the last
  check);
* ``rhat``: the rank-normalised split R-hat across K >= 2 independent ensembles (each pooled
  into one chain, walkers interleaved in time) is below 1.01 for every parameter. R-hat across
  the walkers of one ensemble is not used: they are not independent chains;
* ``no_stuck_walkers``: no walker stays far below the rest in log-probability for the whole
  second half of the run (`stuck_walkers`).
"""

from __future__ import annotations

import math

import arviz_stats as azs
import emcee
import numpy as np
import scipy.stats

MAX_R_HAT = 1.01
#: A walker is stuck when even its best log-probability of the second half lies this far
#: into the upper tail of how far below the typical walker a posterior draw falls.
STUCK_TAIL = 1e-3


def autocorr_time(chain: np.ndarray) -> np.ndarray:
    """emcee's integrated autocorrelation time per parameter of chain (step, walker, d),
    NaN where undefined."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return emcee.autocorr.integrated_time(chain, tol=0, quiet=True)


def rhat_across_ensembles(draws: np.ndarray, n_ensembles: int) -> np.ndarray:
    """Rank-normalised split R-hat per parameter of draws (n_chain, n_draw, d), each of the
    n_ensembles groups of chains pooled into one chain in time order. NaN for one ensemble."""
    if n_ensembles < 2:
        return np.full(draws.shape[-1], math.nan)
    nwalkers = draws.shape[0] // n_ensembles
    out = []
    for i in range(draws.shape[-1]):
        pooled = pooled_chains(draws[..., i], n_ensembles, nwalkers, interleave=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            out.append(float(azs.rhat(pooled)))
    return np.array(out)


def stuck_walkers(log_prob: np.ndarray, ndim: int) -> np.ndarray:
    """Indices of the chains (walkers) of log_prob (n_chain, n_draw) that are stuck.

    Near a mode, a posterior draw lies chi2_d / 2 nats below the peak, so the typical walker
    (median over walkers of each walker's median) is about d / 2 below it and a walker that
    mixes reaches at least that level within the second half. Stuck: a walker whose *best*
    log-probability over the second half is still more than chi2_d(1 - STUCK_TAIL) / 2 below
    the typical walker, an excursion an equilibrium walker makes with probability STUCK_TAIL
    per independent draw, so practically never for a whole half run.
    """
    half = log_prob[:, log_prob.shape[1] // 2 :]
    if half.shape[1] == 0:
        return np.array([], dtype=int)
    typical = float(np.median(np.median(half, axis=1)))
    margin = 0.5 * scipy.stats.chi2.ppf(1 - STUCK_TAIL, ndim)
    with np.errstate(invalid="ignore"):
        return np.flatnonzero(~(half.max(axis=1) >= typical - margin))


def piled_at_bound(
    draws: np.ndarray, lo: np.ndarray, hi: np.ndarray, share: float = 0.01
) -> list[tuple[int, str]]:
    """(parameter index, 'lower'/'upper') where the draws pile up against a finite prior
    bound: more than `share` of them within 0.5 % of the prior range of it, and more than a
    flat density over that band would hold (so a posterior that merely touches the bound,
    or a uniform posterior, does not count)."""
    flat = draws.reshape(-1, draws.shape[-1])
    out = []
    for i in range(flat.shape[1]):
        if not (math.isfinite(lo[i]) and math.isfinite(hi[i])):
            continue
        band = 0.005 * (hi[i] - lo[i])
        spread = np.ptp(flat[:, i]) or band
        expected = band / spread  # share of a flat density over the draws' own range
        for side, near in (
            ("lower", flat[:, i] <= lo[i] + band),
            ("upper", flat[:, i] >= hi[i] - band),
        ):
            frac = float(near.mean())
            if frac > max(share, 3 * expected):
                out.append((i, side))
    return out


def pooled_chains(
    values: np.ndarray, n_ensembles: int, nwalkers: int, *, interleave: bool
) -> np.ndarray:
    """Reshape draws (chain = ensemble * nwalkers + walker, draw) to (ensemble, pooled draw).

    With `interleave` the pooled draws run in time order (every walker's step t, then step t+1);
    otherwise one walker's draws follow the previous walker's. A single ensemble is returned
    unchanged, one chain per walker.
    """
    if n_ensembles == 1:
        return values
    by_walker = values.reshape(n_ensembles, nwalkers, values.shape[-1])
    if interleave:
        by_walker = by_walker.transpose(0, 2, 1)
    return by_walker.reshape(n_ensembles, -1)
