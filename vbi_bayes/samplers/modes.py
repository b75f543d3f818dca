"""Modes of a posterior: found by a likelihood scan, and their masses in a set of draws.

`scan_modes` evaluates the log posterior along each free parameter through a centre (the MAP)
over the prior's finite box (quantiles 1e-6 .. 1 - 1e-6), takes every local maximum of those
slices within `DEPTH` nats of the best as a candidate, climbs to the maximum of the full
posterior from each (`laplace_fit`: Newton steps, Nelder-Mead where they stop) and keeps the
distinct regular maxima with their Laplace (Gaussian) fits (the Hessian by differences at
the posterior's own scale: `laplace.laplace_fit`'s scaled steps). In one dimension the slice
is the posterior itself, so no mode is missed.

Mode membership (`assign`): a point belongs to mode k when it lies within BOX sd of it along
every principal axis of k's Gaussian fit and, among the modes that qualify, k's quadratic
approximation of log p is the highest there: score_k(x) = log p(m_k) - |t_k(x)|^2 / 2. Points
near no mode are ``other`` (label -1). The grid sampler partitions space the same way, so
masses from draws and from the grid are comparable.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np
import xarray as xr

from vbi_bayes.priors.prior_set import PriorSet
from vbi_bayes.samplers.laplace import Laplace, LogDensity, laplace_fit

#: Candidates: local maxima of a slice within DEPTH nats of its best point.
DEPTH = 30.0
#: Half-width, in local sd along each principal axis, of the box a mode claims.
BOX = 8.0
#: Finite search box of the priors: these quantiles (issue: no +-1e6 clipping).
BOX_QUANTILES = (1e-6, 1 - 1e-6)
SCAN_POINTS = 400


@dataclasses.dataclass(frozen=True)
class Mode:
    """One mode: location, Gaussian fit (covariance), log density there, Laplace log mass."""

    location: np.ndarray
    covariance: np.ndarray
    log_density: float
    log_mass: float

    @property
    def sd(self) -> np.ndarray:
        return np.sqrt(np.diag(self.covariance))

    def laplace(self) -> Laplace:
        w, V = np.linalg.eigh(self.covariance)
        return Laplace(self.location, self.log_density, self.covariance, V * np.sqrt(w))

    @classmethod
    def from_laplace(cls, fit: Laplace) -> Mode:
        return cls(fit.location, fit.covariance, fit.log_density, fit.log_mass)

    def to_json(self) -> dict[str, Any]:
        return {
            "location": self.location.tolist(),
            "covariance": self.covariance.tolist(),
            "log_density": self.log_density,
            "log_mass": self.log_mass,
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Mode:
        return cls(
            np.asarray(d["location"], float),
            np.asarray(d["covariance"], float),
            float(d["log_density"]),
            float(d["log_mass"]),
        )


@dataclasses.dataclass
class Scan:
    """Slices of the log posterior through `center`: values[i] (n,) along parameter i and
    log_posterior[i] (n,) there; and the modes found."""

    center: np.ndarray
    values: np.ndarray  # (ndim, n)
    log_posterior: np.ndarray  # (ndim, n)
    modes: list[Mode]

    def to_json(self) -> dict[str, Any]:
        return {
            "center": self.center.tolist(),
            "values": self.values.tolist(),
            # JSON has no -inf: points outside the support become null
            "log_posterior": np.where(
                np.isfinite(self.log_posterior), self.log_posterior, np.nan
            ).tolist(),
            "modes": [m.to_json() for m in self.modes],
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Scan:
        lp = np.array(d["log_posterior"], dtype=float)  # null -> nan
        return cls(
            np.asarray(d["center"], float),
            np.asarray(d["values"], float),
            np.where(np.isnan(lp), -np.inf, lp),
            [Mode.from_json(m) for m in d["modes"]],
        )


def search_box(priors: PriorSet) -> tuple[np.ndarray, np.ndarray]:
    """The finite box the MAP fit and the scan search: quantiles BOX_QUANTILES of each
    column's own prior (for independent priors, `PriorSet.ppf`'s; a population prior,
    `priors.hierarchical`, has no joint transform, its columns' priors bound it)."""
    lo = np.array([p.ppf(BOX_QUANTILES[0]) for p in priors.values()], dtype=float)
    hi = np.array([p.ppf(BOX_QUANTILES[1]) for p in priors.values()], dtype=float)
    return lo, hi


def _slice_maxima(lp: np.ndarray) -> np.ndarray:
    """Indices of the local maxima of a slice within DEPTH of its best point."""
    padded = np.concatenate([[-np.inf], lp, [-np.inf]])
    peak = (padded[1:-1] >= padded[:-2]) & (padded[1:-1] >= padded[2:]) & np.isfinite(lp)
    return np.flatnonzero(peak & (lp > np.max(lp) - DEPTH))


def _within_2sd(x: np.ndarray, location: np.ndarray, covariance: np.ndarray) -> bool:
    d = x - location
    return bool(d @ np.linalg.solve(covariance, d) < 4.0)


def distinct(modes: Sequence[Mode], candidate: Mode) -> bool:
    """Whether `candidate` is a different maximum from every one of `modes` (more than 2 sd
    of either mode's fit apart)."""
    for m in modes:
        d = candidate.location - m.location
        for cov in (m.covariance, candidate.covariance):
            if d @ np.linalg.solve(cov, d) < 4.0:
                return False
    return True


def climb(log_post: LogDensity, starts: np.ndarray, box, keep_depth: float = DEPTH) -> list[Mode]:
    """Distinct regular maxima reached from `starts` (k, d), best first, within keep_depth nats
    of the best. The starts are climbed best first, and one within 2 sd of a maximum already
    reached is not climbed again (it would give that maximum: `distinct` takes two maxima that
    close for one). A climb costs a few Newton steps of 2 d^2 + 1 points, a few thousand
    evaluations in 16 dimensions, and the scan's starts along each axis through the MAP mostly
    lie at the MAP itself."""
    found: list[Mode] = []
    starts = np.atleast_2d(np.asarray(starts, float))
    order = np.argsort(-np.nan_to_num(log_post(starts), nan=-np.inf), kind="stable")
    fits: list[Laplace | None] = []
    for s in starts[order]:
        reached = [f for f in fits if f is not None]
        if any(_within_2sd(s, f.location, f.covariance) for f in reached):
            continue
        fits.append(laplace_fit(log_post, s, box, scaled_steps=True))
    for fit in sorted((f for f in fits if f is not None), key=lambda f: -f.log_density):
        mode = Mode.from_laplace(fit)
        if distinct(found, mode):
            found.append(mode)
    if not found:
        return []
    best = found[0].log_density
    return [m for m in found if m.log_density > best - keep_depth]


def scan_modes(
    log_post: LogDensity, priors: PriorSet, center: np.ndarray, n: int = SCAN_POINTS
) -> Scan:
    """Scan the log posterior along each parameter through `center` and climb to the modes."""
    lo, hi = search_box(priors)
    center = np.clip(np.asarray(center, float), lo, hi)
    values = np.linspace(lo, hi, n).T  # (ndim, n)
    slices = []
    starts = [center]
    for i in range(priors.ndim):
        theta = np.tile(center, (n, 1))
        theta[:, i] = values[i]
        lp = log_post(theta)
        slices.append(lp)
        starts.extend(theta[j] for j in _slice_maxima(lp))
    modes = climb(log_post, np.array(starts), (lo, hi))
    return Scan(center, values, np.array(slices), modes)


def assign(x: np.ndarray, modes: Sequence[Mode], box: float = BOX) -> np.ndarray:
    """Mode label of each row of x (n, d): index into `modes`, or -1 (near none of them)."""
    x = np.atleast_2d(x)
    if not modes:
        return np.full(len(x), -1)
    scores = np.full((len(modes), len(x)), -np.inf)
    for k, m in enumerate(modes):
        w, V = np.linalg.eigh(m.covariance)
        t = (x - m.location) @ V / np.sqrt(w)
        inside = np.all(np.abs(t) <= box, axis=1)
        scores[k, inside] = m.log_density - 0.5 * np.sum(t[inside] ** 2, axis=1)
    label = np.argmax(scores, axis=0)
    return np.where(np.isfinite(scores.max(axis=0)), label, -1)


def mode_masses(labels: np.ndarray, n_modes: int, weights: np.ndarray | None = None) -> np.ndarray:
    """Mass of each mode 0..n_modes-1 and, last, of `other` (label -1)."""
    w = np.ones(len(labels)) if weights is None else np.asarray(weights, float)
    idx = np.where(labels < 0, n_modes, labels)
    return np.bincount(idx, weights=w, minlength=n_modes + 1) / w.sum()


def modes_dataset(
    names: Sequence[str],
    modes: Sequence[Mode],
    mass: np.ndarray,
    mass_mcse: np.ndarray,
) -> xr.Dataset:
    """The `modes` table: one row per mode plus `other`; location, local sd, Laplace share,
    mass and its Monte Carlo standard error."""
    k = len(modes)
    labels = [f"mode {i + 1}" for i in range(k)] + ["other"]
    nan = np.full(1, np.nan)
    data: dict[str, Any] = {}
    for i, name in enumerate(names):
        data[f"{name}_location"] = ("mode", np.concatenate([[m.location[i] for m in modes], nan]))
        data[f"{name}_sd"] = ("mode", np.concatenate([[m.sd[i] for m in modes], nan]))
    log_mass = np.array([m.log_mass for m in modes])
    share = np.exp(log_mass - log_mass.max()) if k else np.zeros(0)
    share = share / share.sum() if k else share
    data["laplace_share"] = ("mode", np.concatenate([share, nan]))
    data["log_density"] = ("mode", np.concatenate([[m.log_density for m in modes], nan]))
    d = len(names)
    cov = np.full((k + 1, d, d), np.nan)
    for j, m in enumerate(modes):
        cov[j] = m.covariance
    data["covariance"] = (("mode", "row", "column"), cov)
    data["mass"] = ("mode", np.asarray(mass, float))
    data["mass_mcse"] = ("mode", np.asarray(mass_mcse, float))
    return xr.Dataset(data, coords={"mode": labels})


def modes_from_dataset(ds: xr.Dataset, names: Sequence[str]) -> list[Mode]:
    """The modes of a `modes` table (the inverse of `modes_dataset`, without `other`)."""
    out = []
    for j in range(ds.sizes["mode"] - 1):
        location = np.array([float(ds[f"{n}_location"].values[j]) for n in names])
        out.append(Mode(location, ds["covariance"].values[j], float(ds["log_density"].values[j]),
                        float(np.log(ds["laplace_share"].values[j]))))  # fmt: skip
    return out


def mode_starts(
    modes: list[Mode], priors: PriorSet, n_ensembles: int, nwalkers: int, seed: int
) -> np.ndarray:
    """Walkers seeded in every mode, (n_ensembles * nwalkers, ndim): each ensemble gives the
    modes walkers in proportion to their Laplace masses (largest remainders), drawn from each
    mode's Gaussian fit and clipped into the prior support."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 7]))
    log_mass = np.array([m.log_mass for m in modes])
    share = np.exp(log_mass - log_mass.max())
    share /= share.sum()
    quota = share * nwalkers
    count = np.floor(quota).astype(int)
    order = np.argsort(-(quota - count))
    count[order[: nwalkers - count.sum()]] += 1
    lo, hi = priors.support
    lo, hi = np.nextafter(lo, np.inf), np.nextafter(hi, -np.inf)
    out = []
    for _ in range(n_ensembles):
        for m, c in zip(modes, count, strict=True):
            if c:
                x = rng.multivariate_normal(m.location, m.covariance, size=c)
                out.append(np.clip(x, lo, hi))
    return np.concatenate(out)
