"""Importance sampling from the modes' Gaussian fits, corrected and diagnosed by Pareto
smoothed importance sampling (PSIS; Vehtari, Simpson, Gelman, Yao and Gabry 2024, JMLR 25).

The proposal q is the mixture of the likelihood scan's modes (`modes.Mode`: each MAP and its
Laplace covariance), each covariance widened by `ImportanceSettings.scale` (1.1: a proposal a
little wider than the posterior keeps the weights' tail light at a few per cent of the draws),
weighted by the modes' Laplace masses; a single mode makes it the Gaussian at the MAP. The log
ratios log p(x) - log q(x) of its draws (p the unnormalised posterior; draws outside the prior
support weigh nothing) are smoothed by PSIS (``arviz_stats``' ``psislw``), whose Pareto k
says whether the estimates can be trusted: k < min(0.7, 1 - 1 / log10 S) for S draws.

The draws come in rounds: first 1.25 ``ess``; then, while k passes but the precision does
not, as many more as the precision so far predicts (plus 10 %), up to ``max_draws`` (8
``ess``). A k that fails ends the run at once (more draws from a poor proposal do not help).
The precision targets are the MCMC stop rule's (`stopping`): the weights' effective sample
size 1 / sum(w^2) of at least ``ess``, and the 5/95 % quantiles' Monte Carlo error (the delta
method for a weighted quantile) at most ``quantile_mcse`` sd.

The weighted draws are the ``weighted`` group; the equally weighted ``posterior`` draws are
their systematic resample (no evaluation more: each draw's log-likelihood is known).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from vbi_bayes.errors import ConfigError
from vbi_bayes.priors.prior_set import PriorSet
from vbi_bayes.samplers.base import SamplerDefaults, SamplerResult, Target
from vbi_bayes.samplers.emcee.moves import GaussianMixture
from vbi_bayes.samplers.laplace import batched
from vbi_bayes.samplers.options import check_int, check_number, settings_from_options
from vbi_bayes.samplers.stopping import TAIL_PROBS

#: Pareto k above which importance sampling is not trusted (Vehtari et al.: 0.7, lower for
#: fewer than about 2,200 draws: 1 - 1 / log10 S).
K_MAX = 0.7
#: The first round draws this many times the ESS target.
FIRST_ROUND = 1.25
#: Later rounds aim this far beyond the predicted need.
AIM = 1.1
#: Probability half-width of the density estimate of a weighted quantile's Monte Carlo error.
DENSITY_BAND = 0.02


def k_threshold(n_draws: int) -> float:
    """The Pareto k below which PSIS estimates from n_draws draws are reliable."""
    return min(K_MAX, 1.0 - 1.0 / math.log10(max(n_draws, 11)))


@dataclasses.dataclass
class ImportanceSettings:
    """Targets (the MCMC stop rule's, `stopping.PrecisionTargets`), the proposal's widening,
    the most draws and the number of chains of the resampled draws. ``modes`` (not a user
    setting: `prepare` sets it from the likelihood scan) are the proposal's components."""

    ess: float = 2000.0
    quantile_mcse: float = 0.05
    scale: float = 1.1
    max_draws: int | None = None
    chains: int = 4
    modes: tuple[Any, ...] = dataclasses.field(default=(), repr=False)

    def __post_init__(self) -> None:
        self.ess = check_number("importance", "ess", self.ess)
        self.quantile_mcse = check_number("importance", "quantile_mcse", self.quantile_mcse)
        self.scale = check_number("importance", "scale", self.scale)
        self.chains = check_int("importance", "chains", self.chains, 1)
        if self.max_draws is None:
            self.max_draws = math.ceil(8 * self.ess)
        self.max_draws = check_int("importance", "max_draws", self.max_draws, 16)


def proposal(modes: Sequence[Any], priors: PriorSet, scale: float) -> GaussianMixture:
    """The mixture of the modes' Gaussian fits, covariances times scale^2, weighted by their
    Laplace masses (no prior component)."""
    log_mass = np.array([m.log_mass for m in modes])
    w = np.exp(log_mass - log_mass.max())
    return GaussianMixture(
        np.array([m.location for m in modes]),
        np.array([m.covariance for m in modes]) * scale**2,
        w / w.sum(),
        priors,
        prior_share=0.0,
    )


def psis(log_ratios: np.ndarray) -> tuple[np.ndarray, float]:
    """Normalised PSIS weights (0 where the ratio is -inf) and Pareto k (-inf when every
    ratio is the same: the proposal is the target)."""
    from arviz_stats.base import array_stats

    w = np.zeros(log_ratios.shape)
    ok = np.isfinite(log_ratios)
    if ok.sum() < 5:
        return w, math.inf
    try:
        smoothed, k = array_stats.psislw(-log_ratios[ok], r_eff=1.0)
        k = float(k)
    except ValueError:  # every tail ratio the same
        smoothed, k = log_ratios[ok] - log_ratios[ok].max(), -math.inf
    smoothed = np.asarray(smoothed, float)
    v = np.exp(smoothed - smoothed.max())
    w[ok] = v / v.sum()
    return w, k if math.isfinite(k) or k == -math.inf else math.inf


def weighted_quantile(x: np.ndarray, w: np.ndarray, p: float) -> float:
    order = np.argsort(x)
    cum = np.cumsum(w[order])
    cum /= cum[-1]
    return float(np.interp(p, cum - 0.5 * w[order] / w.sum(), x[order]))


def quantile_mcse(x: np.ndarray, w: np.ndarray, p: float) -> float:
    """Monte Carlo standard error of the weighted p-quantile of x (weights w, normalised):
    sqrt(sum w^2 (1{x <= q} - p)^2) / f(q), f from the quantiles at p -+ DENSITY_BAND."""
    q = weighted_quantile(x, w, p)
    spread = weighted_quantile(x, w, p + DENSITY_BAND) - weighted_quantile(x, w, p - DENSITY_BAND)
    if not spread > 0:
        return math.inf
    density = 2 * DENSITY_BAND / spread
    return float(np.sqrt(np.sum(w**2 * ((x <= q) - p) ** 2)) / density)


@dataclasses.dataclass(frozen=True)
class WeightedPrecision:
    """Pareto k, the weights' ESS and each parameter's larger 5/95 % quantile MC error / sd."""

    k: float
    k_max: float
    ess: float
    quantile_mcse: np.ndarray

    def checks(self, s: ImportanceSettings) -> dict[str, bool]:
        return {
            "pareto_k": self.k < self.k_max,
            "ess": self.ess >= s.ess,
            "quantile_mcse": bool(np.all(self.quantile_mcse <= s.quantile_mcse)),
        }

    def shortfall(self, s: ImportanceSettings) -> float:
        """The factor by which the draws must grow for the precision targets (ESS and MC
        error grow as the draws do)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            need = max(s.ess / self.ess, float(np.max(self.quantile_mcse / s.quantile_mcse)) ** 2)
        return need if math.isfinite(need) else math.inf


def weighted_precision(x: np.ndarray, w: np.ndarray, k: float) -> WeightedPrecision:
    n = len(w)
    if not w.sum() > 0:
        return WeightedPrecision(k, k_threshold(n), 0.0, np.full(x.shape[1], math.inf))
    ess = float(1.0 / np.sum(w**2))
    x, w = x[w > 0], w[w > 0]  # draws outside the support (weight 0) tell nothing
    errors = []
    for i in range(x.shape[1]):
        mean = float(np.sum(w * x[:, i]))
        sd = math.sqrt(max(float(np.sum(w * (x[:, i] - mean) ** 2)), 0.0))
        worst = max(quantile_mcse(x[:, i], w, p) for p in TAIL_PROBS) if sd > 0 else math.inf
        errors.append(worst / sd if sd > 0 else math.inf)
    return WeightedPrecision(k, k_threshold(n), ess, np.array(errors))


class ImportanceSampler(SamplerDefaults):
    """PSIS-corrected importance sampling from the modes' Gaussian fits (module docstring)."""

    name = "importance"

    @property
    def library(self) -> tuple[str, str]:
        """PSIS is arviz-stats'."""
        import arviz_stats

        return "arviz_stats", arviz_stats.__version__

    def settings(self, options: Mapping[str, Any]) -> ImportanceSettings:
        return settings_from_options(ImportanceSettings, "importance", options)

    def defaults_from(self, common: Any) -> dict[str, Any]:
        """The precision targets of the run's MCMC stop rule (``--ess``)."""
        return {"ess": common.ess, "quantile_mcse": common.quantile_mcse}

    def prepare(
        self, settings: ImportanceSettings, scan: Any, priors: PriorSet, init: str, seed: int
    ) -> tuple[ImportanceSettings, None]:
        return dataclasses.replace(settings, modes=tuple(scan.modes)), None

    def run(
        self,
        target: Target,
        settings: ImportanceSettings,
        *,
        seed: int,
        checkpoint: Path | None = None,
        resume: bool = False,
        progress: bool = True,
        start: np.ndarray | None = None,
    ) -> SamplerResult:
        t0 = time.perf_counter()
        if resume:
            raise ConfigError("sampler importance: nothing to resume (it takes no checkpoint)")
        if not settings.modes:
            raise ConfigError(
                "sampler importance: the likelihood scan found no regular mode (a MAP with a "
                "positive definite Hessian) to build its proposal from; use emcee"
            )
        q = proposal(settings.modes, target.priors, settings.scale)
        rng = np.random.default_rng(np.random.SeedSequence([seed, 22]))
        xs, logq, ll, lprior = [], [], [], []
        n_next, evaluations = math.ceil(FIRST_ROUND * settings.ess), 0
        while True:
            x = q.sample(rng, n_next)
            lp = target.priors.logpdf(x)
            like = np.full(n_next, -np.inf)
            inside = np.isfinite(lp)
            if inside.any():
                like[inside] = batched(target.log_likelihood, x[inside])
            evaluations += int(inside.sum())
            xs.append(x), logq.append(q.logpdf(x)), ll.append(like), lprior.append(lp)
            X, LL, LP = np.concatenate(xs), np.concatenate(ll), np.concatenate(lprior)
            w, k = psis(LP + LL - np.concatenate(logq))
            reached = weighted_precision(X, w, k)
            checks = reached.checks(settings)
            if not checks["pareto_k"] or all(checks.values()) or len(X) >= settings.max_draws:
                break
            want = math.ceil(len(X) * reached.shortfall(settings) * AIM) - len(X)
            n_next = int(
                min(max(want, math.ceil(0.25 * settings.ess)), settings.max_draws - len(X))
            )
        return self._result(target, settings, X, LL, LP, w, reached, checks, q, seed,
                            evaluations, time.perf_counter() - t0)  # fmt: skip

    def _result(self, target, settings, X, LL, LP, w, reached, checks, q, seed, evaluations,
                wall_s) -> SamplerResult:  # fmt: skip
        n_chain = settings.chains
        n = max(n_chain, len(X) // n_chain * n_chain)
        rng = np.random.default_rng(np.random.SeedSequence([seed, 23]))
        if w.sum() > 0:  # systematic resampling
            picks = np.searchsorted(np.cumsum(w), (rng.random() + np.arange(n)) / n)
            picks = np.minimum(picks, len(w) - 1)
        else:
            picks = np.arange(n) % len(w)
        rng.shuffle(picks)
        names = target.names
        shape = (n_chain, n // n_chain)
        weighted = xr.Dataset(
            {
                **{name: ("sample", X[:, i]) for i, name in enumerate(names)},
                "weight": ("sample", w),
                "log_likelihood": ("sample", LL),
                "log_posterior": ("sample", LL + LP),
            }
        )
        warnings_ = []
        if not checks["pareto_k"]:
            warnings_.append(
                f"importance: Pareto k {reached.k:.2f} is not below {reached.k_max:.2f}: the "
                "Gaussian fits at the modes are too poor a proposal for this posterior; use "
                "emcee (or auto, which falls back to it)"
            )
        elif not all(checks.values()):
            warnings_.append(
                f"importance: {len(X)} draws (max_draws) reach an ESS of {reached.ess:.0f}, "
                f"short of {settings.ess:g}"
            )
        errors = {n: (float(v) if math.isfinite(v) else None)
                  for n, v in zip(names, reached.quantile_mcse, strict=True)}  # fmt: skip
        return SamplerResult(
            sampler=self.name,
            draws=X[picks].reshape(*shape, target.ndim),
            log_likelihood=LL[picks].reshape(shape),
            log_prior=LP[picks].reshape(shape),
            n_ensembles=n_chain,
            converged=all(checks.values()),
            checks=checks,
            warnings=warnings_,
            facts={
                "pareto_k": reached.k if math.isfinite(reached.k) else None,
                "pareto_k_max": reached.k_max,
                "importance_ess": reached.ess,
                "importance_draws": int(len(X)),
                "proposal": (
                    f"mixture of the Gaussian fits at {len(q.means)} modes"
                    if len(q.means) > 1
                    else "the Gaussian fit at the MAP"
                )
                + f", covariance x {settings.scale:g}^2",  # fmt: skip
                "ess_target": settings.ess,
                "quantile_mcse_target": settings.quantile_mcse,
                "precision": {"quantile_mcse_sd": errors},
            },
            evaluations=evaluations,
            wall_s=wall_s,
            weighted=weighted,
        )


SAMPLER = ImportanceSampler()
