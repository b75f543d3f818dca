"""emcee proposal moves: the corrected snooker move, a mode-jump move, and the move sets.

`SnookerMove` is the differential-evolution snooker update with the Jacobian emcee 3.1.6 gets
wrong (fixed upstream by emcee PR #531, released after 3.1.6). `ModeJumpMove` is an exact
Metropolis-Hastings independence proposal from a mixture of Gaussians at the modes a
likelihood scan found, plus the prior as a defensive component: it carries a walker between
modes in one step, which the DE moves cannot do for the last walker of a narrow mode (they
need a partner in the same mode).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import emcee
import numpy as np
from scipy.special import logsumexp

from vbi_bayes.priors.prior_set import PriorSet

#: Share of the mode-jump proposals drawn from the prior: keeps q > 0 wherever the posterior
#: is, so a walker in a mode the scan missed can still leave it.
PRIOR_SHARE = 0.1
#: The Gaussian components are widened by this factor (an independence proposal must have
#: heavier tails than the target to mix well).
WIDEN = 1.5


class SnookerMove(emcee.moves.RedBlueMove):
    """Differential-evolution snooker update of ter Braak & Vrugt (2008), Stat. Comput. 18.

    A drop-in for emcee's DESnookerMove, which (emcee 3.1.6) scales the jump by |x - z| and
    halves the exponent of the Jacobian: alone it gives a standard normal in 3-D a variance
    of about 0.78 (emcee PR #531 fixes the same bug upstream after 3.1.6). Here the jump is
    gamma times the projection of z1 - z2 onto the unit vector e along x - z, and the
    acceptance carries (|x' - z| / |x - z|)^(ndim - 1).
    """

    def __init__(self, gammas: float = 1.7) -> None:
        self.gammas = gammas
        # z, z1 and z2 come one from each of the three groups the walker is not in.
        super().__init__(nsplits=4)

    def get_proposal(
        self, s: np.ndarray, c: list[np.ndarray], random: np.random.RandomState
    ) -> tuple[np.ndarray, np.ndarray]:
        ns = len(s)
        picks = np.stack([group[random.randint(len(group), size=ns)] for group in c], axis=1)
        roles = np.argsort(random.rand(ns, 3), axis=1)  # which pick plays z, z1, z2
        z, z1, z2 = np.take_along_axis(picks, roles[..., None], axis=1).transpose(1, 0, 2)
        delta = s - z
        dist = np.linalg.norm(delta, axis=1)
        moving = dist > 0  # a walker on top of z has no line to move along: it stays
        e = np.divide(delta, dist[:, None], out=np.zeros_like(delta), where=moving[:, None])
        q = s + self.gammas * e * np.sum(e * (z1 - z2), axis=1, keepdims=True)
        # log 0 where a walker is (or lands) on z: that proposal is void or rejected.
        with np.errstate(divide="ignore", invalid="ignore"):
            log_ratio = np.log(np.linalg.norm(q - z, axis=1)) - np.log(dist)
            return q, np.where(moving, (s.shape[1] - 1.0) * log_ratio, 0.0)


class GaussianMixture:
    """Weighted Gaussians (means (k, d), covariances (k, d, d)) plus `prior_share` of the
    prior: the independence proposal of `ModeJumpMove`."""

    def __init__(
        self,
        means: np.ndarray,
        covariances: np.ndarray,
        weights: np.ndarray,
        priors: PriorSet,
        prior_share: float = PRIOR_SHARE,
    ) -> None:
        self.means = np.atleast_2d(np.asarray(means, float))
        self.chols = np.linalg.cholesky(np.asarray(covariances, float))
        w = np.asarray(weights, float)
        self.log_weights = np.log((1 - prior_share) * w / w.sum())
        self.log_prior_share = np.log(prior_share) if prior_share > 0 else -np.inf
        self.priors = priors
        d = self.means.shape[1]
        self._log_norm = -0.5 * d * np.log(2 * np.pi) - np.log(
            np.diagonal(self.chols, axis1=1, axis2=2)
        ).sum(axis=1)

    def logpdf(self, x: np.ndarray) -> np.ndarray:
        """log q(x) for rows x (n, d)."""
        # z_k = L_k^-1 (x - m_k) for every component: (k, n, d)
        diff = x[None, :, :] - self.means[:, None, :]
        z = np.linalg.solve(self.chols[:, None, :, :], diff[..., None])[..., 0]
        comp = self.log_weights[:, None] + self._log_norm[:, None] - 0.5 * np.sum(z**2, -1)
        parts = [comp]
        if np.isfinite(self.log_prior_share):
            parts.append((self.log_prior_share + self.priors.logpdf(x))[None, :])
        return logsumexp(np.concatenate(parts), axis=0)

    def sample(self, random: np.random.RandomState, n: int) -> np.ndarray:
        k = len(self.means)
        probs = np.exp(np.append(self.log_weights, self.log_prior_share))
        which = random.choice(k + 1, size=n, p=probs / probs.sum())
        z = random.standard_normal((n, self.means.shape[1]))
        out = np.empty_like(z)
        gauss = which < k
        idx = which[gauss]
        out[gauss] = self.means[idx] + np.einsum("nij,nj->ni", self.chols[idx], z[gauss])
        n_prior = int((~gauss).sum())
        if n_prior:
            # a Generator seeded from emcee's RandomState: a resumed run draws the same
            rng = np.random.default_rng(random.randint(2**32, size=4))
            out[~gauss] = self.priors.sample(rng, n_prior)
        return out


class ModeJumpMove(emcee.moves.MHMove):
    """Metropolis-Hastings independence proposal x' ~ q from a `GaussianMixture`.

    Acceptance min(1, p(x') q(x) / (p(x) q(x'))): exact for any q that is positive wherever
    p is (the prior component ensures it), so the mode masses come out right whatever the
    mixture weights; good weights only make it efficient.
    """

    def __init__(self, mixture: GaussianMixture) -> None:
        self.mixture = mixture
        super().__init__(self._propose, ndim=mixture.means.shape[1])

    def _propose(
        self, x: np.ndarray, random: np.random.RandomState
    ) -> tuple[np.ndarray, np.ndarray]:
        q = self.mixture.sample(random, len(x))
        return q, self.mixture.logpdf(x) - self.mixture.logpdf(q)


def mode_mixture(modes: Sequence[Any], priors: PriorSet, floor: float = 0.02) -> GaussianMixture:
    """The jump proposal for `modes` (objects with .location, .covariance, .log_mass): each
    mode's Laplace Gaussian widened by WIDEN, weighted by its Laplace mass, at least `floor`
    of the Gaussian share, so that every mode found is proposed now and then."""
    log_mass = np.array([m.log_mass for m in modes])
    w = np.exp(log_mass - log_mass.max())
    w = w / w.sum()
    w = np.maximum(w, floor)
    return GaussianMixture(
        np.array([m.location for m in modes]),
        np.array([m.covariance for m in modes]) * WIDEN**2,
        w,
        priors,
    )


MOVE_SETS = ("de-snooker", "stretch")


def move_set(name: str, jump: GaussianMixture | None = None) -> Any:
    """emcee moves of the named set; with `jump`, a fifth of the steps are mode jumps."""
    base: dict[str, Callable[[], list[tuple[Any, float]]]] = {
        # Differential evolution moves between walkers, plus snooker jumps: unlike the stretch
        # move they carry walkers between well separated modes.
        "de-snooker": lambda: [(emcee.moves.DEMove(), 0.8), (SnookerMove(), 0.2)],
        "stretch": lambda: [(emcee.moves.StretchMove(), 1.0)],
    }
    moves = base[name]()
    if jump is None:
        return moves if name != "stretch" else moves[0][0]
    return [(m, 0.8 * w) for m, w in moves] + [(ModeJumpMove(jump), 0.2)]
