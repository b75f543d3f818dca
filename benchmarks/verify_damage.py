"""Evidence that the damage posterior localises damage (issue 11, point 4).

Case: the paper bridge (paper2021) on ``--elements`` elements with one damage zone, 20 % of
EI lost over 6.5..8.5 m (2 m centred at L/4; on 16 elements the zone cuts elements 4 and 5,
each carrying the flexibility-weighted EI, a reduction of 11.8 %). Passes at speeds spread
evenly over 8..14 m/s (`campaign.plan_campaign`, spawned noise seeds), uniform noise.
Free: EI_1..EI_n as multipliers of the *intact* model; rhoA, damping and the vehicle are held
at their true values (stated, not sampled). Whitened likelihood, each pass's sigma
marginalised (`MultiPassLikelihood`). Prior of every EI_j: `MostlyIntact` ``damage:W:S:M:U``
(default 0.1:0.01:0.5:1.2). "Damaged" = P(EI_j < 0.95 EI_j,ref).

Parts (each prints its figures and one JSON line; `--json FILE` also writes that line):

* ``full``: the headline posterior with the package's sampler: `build_posterior` +
  `sample_posterior` (engine emcee, its MAP fit, scan and convergence verdict), its cost.
* ``surrogate``: the cheap method on the same data (`surrogate_posterior`, below), and, given
  ``--full FILE`` (the JSON of ``full``), the per-element differences to the full sampler.
* ``prelude``: the package's own path (`build_posterior` + `sample_posterior`'s prelude: MAP
  fit and likelihood scan) on the headline data, its cost and modes.
* ``plot``: the figure of a sweep's JSON (``--sweep FILE --plot PNG``).
* ``sweep``: the surrogate over replicates (a new road seed and new noise seeds each) for
  the number of passes (at ``--noise``) and the noise level (at 5 passes): detection rate,
  false-alarm rate and 90 % interval coverage; ``--plot PNG`` draws them.

The surrogate: a quadratic model of log L in u_j = log h_j (finite differences) at the
posterior mode (found by a trust-region Newton method on that model plus the exact prior), times the
exact damage prior (with the Jacobian of u), sampled by a griddy Gibbs sampler (each
coordinate drawn from its exact conditional on a local grid); then importance-corrected with
the exact multi-pass log-likelihood on a thinned subset of the draws (weights
L_exact / L_quadratic, effective sample size reported). Shared, loaded 2-core machine.

    python benchmarks/verify_damage.py full --json full.json
    python benchmarks/verify_damage.py surrogate --full full.json
    python benchmarks/verify_damage.py sweep --replicates 20 --plot docs/figures/damage_sweep.png
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from collections.abc import Callable

import numpy as np
import scipy.optimize
import scipy.special

from vbi_bayes.campaign import parse_speeds, plan_campaign, uniform_passes
from vbi_bayes.config import load_model
from vbi_bayes.errors import ConfigError
from vbi_bayes.likelihood.multipass import MultiPassLikelihood, problems_from_datasets
from vbi_bayes.posterior.damage_map import detection_rates, summarize_damage, true_reductions
from vbi_bayes.priors.damage import DEFAULT_THRESHOLD, MostlyIntact
from vbi_bayes.priors.damage_chain import DamageChain
from vbi_bayes.priors.registry import prior_from_spec
from vbi_bayes.simulation import simulate

ZONE = "bridge.damage=[{x_start = 6.5, x_end = 8.5, reduction = 0.2}]"
SPEEDS = "8:14"


def bridge_models(n: int, road_seed: int = 2021):
    """(truth model with the damage zone, intact nominal model) on n elements."""
    common = [f"bridge.n_elements={n}", f"road.seed={road_seed}"]
    return load_model("paper2021", [*common, ZONE]), load_model("paper2021", common)


def campaign(truth, n_passes: int, noises, seed: int, only=None) -> dict[float, list]:
    """One simulation per pass (speeds over 8..14 m/s; ``only``: those passes, 0-based);
    its datasets at each noise level (the same clean response, the noise drawn with the
    pass's own seed)."""
    speeds = parse_speeds(SPEEDS, n_passes) if n_passes > 1 else (11.0,)
    plan = plan_campaign(truth, uniform_passes(n_passes, speeds), seed=seed)
    sims = [simulate(p.model, warn=False) for i, p in enumerate(plan) if only is None or i in only]
    return {
        p: [s.to_dataset(dataclasses.replace(s.model.measurement, noise_percent=p)) for s in sims]
        for p in noises
    }


def multipass(data, nominal, n: int) -> MultiPassLikelihood:
    free = [f"EI_{j}" for j in range(1, n + 1)]
    return MultiPassLikelihood.from_problems(problems_from_datasets(data, free, model=nominal))


def parse_prior(spec: str) -> MostlyIntact:
    """``W:S:M:U`` (`MostlyIntact`) or a damage prior's full spec (``damage_chain:...``)."""
    if spec[:1].isalpha():
        prior = prior_from_spec("EI_j", spec)
        if not isinstance(prior, MostlyIntact):
            raise ConfigError(f"--prior {spec!r}: not a damage prior")
        return prior
    w, s, m, u = (float(v) for v in spec.split(":"))
    return MostlyIntact(w, s, m, u)


def damage_figures(draws: np.ndarray, truth: np.ndarray) -> dict:
    """Per-element P(damaged), median reduction, 90 % interval, coverage, rates."""
    s = summarize_damage(draws)
    detected, false = detection_rates(s.probability, truth)
    return {
        "probability": s.probability.tolist(),
        "median": s.median.tolist(),
        "lower": s.lower.tolist(),
        "upper": s.upper.tolist(),
        "covers": s.covers(truth).tolist(),
        "detection": detected,
        "false_alarm": false,
    }


def print_map(title: str, fig: dict, truth: np.ndarray, h: float) -> None:
    print(f"\n{title}: detection {fig['detection']:.2f}, false alarms {fig['false_alarm']:.2f}")
    print(f"{'el.':>4} {'x (m)':>6} {'true':>6} {'P':>6} {'median':>7} {'90 % interval':>16}")
    for j, t in enumerate(truth):
        print(f"{j + 1:4d} {(j + 0.5) * h:6.2f} {t:6.3f} {fig['probability'][j]:6.3f} "
              f"{fig['median'][j]:7.3f} [{fig['lower'][j]:6.3f}, {fig['upper'][j]:6.3f}]"
              f"{'' if fig['covers'][j] else '  (misses)'}")  # fmt: skip


CHUNK = 128


@dataclasses.dataclass(frozen=True)
class Coordinates:
    """The surrogate's coordinates u of a multiplier h: to_h, from_h and log |dh/du|."""

    name: str
    to_h: Callable[[np.ndarray], np.ndarray]
    from_h: Callable[[np.ndarray], np.ndarray]
    log_jac: Callable[[np.ndarray], np.ndarray]


#: u = log h (the default), and the flexibility v = 1 - 1/h: a beam's deflection is an integral
#: of M m / EI, linear in the flexibilities 1/EI_j, so the residual is nearly linear in v and the
#: quadratic model of log L holds farther out (a damaged element's slab spans 0..50 %).
LOG = Coordinates("log", np.exp, np.log, lambda u: u)
FLEXIBILITY = Coordinates("flexibility", lambda v: 1.0 / (1.0 - v), lambda h: 1.0 - 1.0 / h,
                          lambda v: -2.0 * np.log1p(-v))  # fmt: skip
#: The coordinates every function below works in (a script may set FLEXIBILITY).
COORDS = LOG


def loglike_u(loglike: MultiPassLikelihood, u: np.ndarray) -> np.ndarray:
    """The exact log-likelihood at multipliers h = exp(u), in batches of CHUNK sets."""
    h = COORDS.to_h(np.atleast_2d(u))
    return np.concatenate([loglike(h[i : i + CHUNK]) for i in range(0, len(h), CHUNK)])


def quadratic_model(loglike, u0: np.ndarray, step: float):
    """log L(u) ~ f0 + g.(u - u0) - (u - u0)' P (u - u0) / 2 by finite differences at u0:
    (f0, g, P, evaluations). g and the diagonal of P are central differences, the mixed
    terms forward ones, (f(u0 + e_i + e_j) - f(u0 + e_i) - f(u0 + e_j) + f0) / step^2
    (1 + 2n + n(n-1)/2 evaluations in one batch). P is made positive definite (eigenvalues
    clipped at 1e-6 of the largest: a direction that is not curved down becomes nearly flat,
    which only widens the proposal the importance weights correct)."""
    n = u0.size
    E = step * np.eye(n)
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    points = [u0, *(u0 + E), *(u0 - E), *(u0 + E[i] + E[j] for i, j in pairs)]
    f = loglike_u(loglike, np.array(points))
    f0, fp, fm = f[0], f[1 : n + 1], f[n + 1 : 2 * n + 1]
    g = (fp - fm) / (2 * step)
    H = np.diag((fp - 2 * f0 + fm) / step**2)
    for (i, j), fij in zip(pairs, f[2 * n + 1 :], strict=True):
        H[i, j] = H[j, i] = (fij - fp[i] - fp[j] + f0) / step**2
    w, V = np.linalg.eigh(-0.5 * (H + H.T))
    w = np.maximum(w, 1e-6 * w.max())
    return float(f0), g, (V * w) @ V.T, len(points)


def gibbs(u0, g, P, prior: MostlyIntact, rng, n_chains=64, sweeps=300, burn=100, cells=96,
          swaps=False, lines=False, line_cells=256, thin=1, start="mode"):  # fmt: skip
    """Draws (n_chains * (sweeps - burn) / thin, n) of u from exp(quadratic) x prior(e^u) e^u.

    Each sweep draws every coordinate from its conditional (`line_move` along e_j: a griddy
    proposal on ``cells`` cells, Metropolised, so exact). ``lines``: then the same move along
    each neighbour pair's direction e_j - e_{j+1} (``line_cells`` cells: that line spans most of
    the support): it transfers loss from one element to the next, which coordinate draws
    cannot where neighbours trade stiffness (the likelihood's weakest directions are these
    differences; its well-measured ones their sums). ``swaps``: after each sweep, a Metropolis
    swap of each pair of neighbours' values (the first remedy, kept for the runs made with it;
    the line moves include the swap's point). ``start``: "mode" (chains started near the
    expansion point u0, the posterior mode) or "prior" (each element drawn from the prior:
    overdispersed, so that R-hat across chains can expose a chain that has not mixed)."""
    n = u0.size
    if swaps and isinstance(prior, DamageChain):
        raise ValueError("swap moves need a prior that swapping neighbours leaves unchanged")
    lo, hi = COORDS.from_h(prior.support[0]), COORDS.from_h(prior.support[1])
    if start == "prior":
        u = COORDS.from_h(prior.sample(rng, (n_chains, n)))
    else:
        u = u0 + 0.005 * rng.standard_normal((n_chains, n))
    u = np.clip(u, lo + 1e-9, hi - 1e-9)
    passes = [[([j], [1.0], cells) for j in range(n)]]
    if lines:
        passes.append([([j, j + 1], [1.0, -1.0], line_cells) for j in range(n - 1)])
    windows = ChainWindows(prior) if isinstance(prior, DamageChain) else IndependentWindows(prior)
    out = []
    for sweep in range(sweeps):
        Pd = (u - u0) @ P  # kept up to date by the moves; recomputed against drift
        for moves in passes:  # each pass left to right, as `ChainWindows` needs
            windows.start(u)
            for idx, coef, m in moves:
                line_move(u, Pd, idx, coef, u0, g, P, windows.logpdf(idx), rng, m, lo, hi)
                windows.moved(idx[0], u)
        if swaps:
            for j in range(n - 1):
                dj = u[:, j + 1] - u[:, j]  # u_j += dj, u_j+1 -= dj
                curv = P[j, j] - 2 * P[j, j + 1] + P[j + 1, j + 1]
                dq = (g[j] - g[j + 1] - Pd[:, j] + Pd[:, j + 1]) * dj - 0.5 * curv * dj**2
                ok = np.log(rng.random(n_chains)) < dq
                u[ok, j], u[ok, j + 1] = u[ok, j + 1], u[ok, j]
                Pd[ok] += dj[ok, None] * (P[j] - P[j + 1])
        if sweep >= burn and (sweep - burn) % thin == 0:
            out.append(u.copy())
    return np.concatenate(out)


class IndependentWindows:
    """The log prior of a window of elements under an independent prior (`MostlyIntact`):
    the sum of its elements' (the others do not enter). The interface of `ChainWindows`."""

    def __init__(self, prior: MostlyIntact) -> None:
        self.prior = prior

    def start(self, u: np.ndarray) -> None:
        """A pass over the elements begins at the state u (nothing to prepare)."""

    def logpdf(self, idx):
        """x (chains, m, len(idx)) -> the window's log prior in u (chains, m)."""
        return lambda x: np.sum(self.prior.logpdf(COORDS.to_h(x)) + COORDS.log_jac(x), axis=-1)

    def moved(self, j: int, u: np.ndarray) -> None:
        """Element j has its new value in u (nothing to update)."""


def _step(a: np.ndarray, T: np.ndarray) -> np.ndarray:
    """log sum_a exp(a[..., a] + T[a, b]) -> (..., b), for the chain's two states (explicit:
    scipy's logsumexp costs far more on these small trailing axes)."""
    return np.stack([np.logaddexp(a[..., 0] + T[0, b], a[..., 1] + T[1, b]) for b in (0, 1)], -1)


class ChainWindows(IndependentWindows):
    """The log prior of a window of consecutive elements j..k under `DamageChain`, given the
    others: the indicator chain's forward message into j (from the elements before it) and
    backward message out of k (from those after), summed over the window's own indicator
    paths. The backward messages are computed at the start of a pass; a pass moves windows
    left to right, and after each the forward message is carried one element on (`moved`):
    the elements behind the window have their new values, those ahead not yet."""

    def _emission(self, x: np.ndarray) -> np.ndarray:
        return self.prior.log_components(COORDS.to_h(x)) + COORDS.log_jac(x)[..., None]

    def start(self, u: np.ndarray) -> None:
        T, e = self.prior.log_transition, self._emission(u)  # e: (chains, n, 2)
        n = u.shape[1]
        self.back = np.zeros((n, len(u), 2))  # log p(h_k+1..n | z_k)
        for k in range(n - 2, -1, -1):
            self.back[k] = _step(e[:, k + 1] + self.back[k + 1], T.T)
        self.into = np.broadcast_to(self.prior.log_initial, (len(u), 2))  # log p(z_j, h_<j)

    def logpdf(self, idx):
        T, into, back = self.prior.log_transition, self.into, self.back[idx[-1]]

        def window(x):  # x: (chains, m, k)
            e = self._emission(x)
            a = into[:, None, :] + e[:, :, 0]
            for i in range(1, e.shape[2]):
                a = _step(a, T) + e[:, :, i]
            return np.logaddexp(*np.moveaxis(a + back[:, None, :], -1, 0))

        return window

    def moved(self, j: int, u: np.ndarray) -> None:
        self.into = _step(self.into + self._emission(u[:, j]), self.prior.log_transition)


#: The share of a line move's proposals drawn uniformly over the whole line inside the
#: support (the rest from the grid): the proposal then has no gap, so a chain that finds
#: itself outside the grid (the conditional's +- 6 sd) can still leave.
UNIFORM_SHARE = 0.02


def line_move(u, Pd, idx, coef, u0, g, P, log_prior, rng, cells: int, lo, hi):
    """Move every chain (rows of u) along the direction a = sum_k coef_k e_idx_k, exactly.

    Along a line the density is the quadratic's Gaussian in the step t (mean mu, sd
    1 / sqrt(a'Pa); the same for every point of the line) times the prior of the moved
    elements. The proposal: a cell of a grid over mu +- 6 sd within the support, drawn by
    the density at its centre, and a point uniform inside it (or, with `UNIFORM_SHARE`, a
    point uniform on the line): an independence proposal on the line, accepted by the
    Metropolis-Hastings ratio, so the move leaves the surrogate exactly invariant (the
    griddy draw alone would be the conditional only to the grid's resolution). ``log_prior``:
    the moved elements' log prior (Jacobian included) given the others, of their values
    (chains, m, len(idx)) (`IndependentWindows.logpdf`). Updates u and Pd = (u - u0) P in
    place; returns the acceptance rate."""
    idx, c = np.asarray(idx), np.asarray(coef, dtype=float)
    aP = c @ P[idx]
    curv = float(c @ aP[idx])
    sd = 1.0 / np.sqrt(curv)
    mu = (g[idx] - Pd[:, idx]) @ c / curv
    x0 = u[:, idx]
    with np.errstate(divide="ignore"):
        t1, t2 = (lo - x0) / c, (hi - x0) / c
    tlo, thi = np.minimum(t1, t2).max(axis=1), np.maximum(t1, t2).min(axis=1)
    left = np.clip(mu - 6 * sd, tlo, np.maximum(tlo, thi - 12 * sd))
    right = np.minimum(left + 12 * sd, thi)
    width = np.maximum((right - left) / cells, 1e-300)

    def log_target(t):  # (chains, m) steps -> log density up to a constant per chain
        x = x0[:, None, :] + t[..., None] * c
        inside = -0.5 * curv * (t - mu[:, None]) ** 2
        return inside + log_prior(x)

    rows = np.arange(len(u))
    logp = log_target(left[:, None] + (np.arange(cells) + 0.5) / cells * (right - left)[:, None])
    log_cell = logp - scipy.special.logsumexp(logp, axis=1, keepdims=True)
    log_uniform = -np.log(np.maximum(thi - tlo, 1e-300))

    def log_q(t):  # the proposal's density at steps t (chains,)
        k = np.floor((t - left) / width).astype(int)
        on = (k >= 0) & (k < cells)
        grid = np.where(on, log_cell[rows, np.clip(k, 0, cells - 1)] - np.log(width), -np.inf)
        return np.logaddexp(np.log1p(-UNIFORM_SHARE) + grid, np.log(UNIFORM_SHARE) + log_uniform)

    cum = np.cumsum(np.exp(log_cell), axis=1)
    k = np.minimum(np.argmax(cum >= rng.random(len(u))[:, None] * cum[:, -1:], axis=1), cells - 1)
    t = left + (k + rng.random(len(u))) * width
    wide = rng.random(len(u)) < UNIFORM_SHARE
    t[wide] = tlo[wide] + rng.random(wide.sum()) * (thi - tlo)[wide]
    lt = log_target(np.stack([t, np.zeros_like(t)], axis=1))
    log_ratio = lt[:, 0] - lt[:, 1] + log_q(np.zeros_like(t)) - log_q(t)
    ok = np.log(rng.random(len(u))) < log_ratio
    t = np.where(ok, t, 0.0)
    u[:, idx] += t[:, None] * c
    Pd += t[:, None] * aP
    return float(ok.mean())


@dataclasses.dataclass
class Surrogate:
    draws: np.ndarray  # importance-resampled multipliers h (the estimate)
    raw: np.ndarray  # the surrogate's own draws of h, before the correction
    ess: float  # effective sample size of the importance weights
    n_weighted: int
    evaluations: int
    moves: int  # trust-region iterations of the mode search


def log_prior_u(prior: MostlyIntact, u: np.ndarray) -> np.ndarray:
    """log prior density of u (rows; `COORDS`), the Jacobian included (`DamageChain`: its
    joint density along the elements)."""
    h, jac = COORDS.to_h(u), np.sum(COORDS.log_jac(u), axis=-1)
    if isinstance(prior, DamageChain):
        return prior.joint_logpdf(h) + jac
    return np.sum(prior.logpdf(h), axis=-1) + jac


#: Start of the mode search: h = 0.998 for every element (inside the intact spike).
START_U = float(np.log(0.998))


def posterior_mode(loglike, prior: MostlyIntact, n: int, step: float, max_iter: int = 25,
                   quadratic=quadratic_model):  # fmt: skip
    """The posterior mode in u by a trust-region Newton method: at u the quadratic model of
    log L (`quadratic_model`) plus the exact log prior is maximised within a box of radius r
    (L-BFGS-B, no likelihood evaluations); the step is taken where the exact log posterior
    rises by at least a quarter of the predicted rise (r doubled when the prediction held
    to 3/4 at the box edge), else r is quartered. Starts at h = 0.998 (`START_U`).
    ``quadratic``: the local model (`quadratic_model`, or one with its signature).
    Returns (u, f0, g, P at u, evaluations, iterations)."""
    lo, hi = COORDS.from_h(prior.support[0]) + 1e-6, COORDS.from_h(prior.support[1]) - 1e-6
    # Not at h = 1 exactly: the slab's density ends there, and a finite-difference gradient
    # of the prior across that step stalls L-BFGS-B at its start.
    u, r = np.full(n, START_U if COORDS is LOG else COORDS.from_h(0.998)), 0.05
    f0, g, P, evaluations = quadratic(loglike, u, step)
    current = f0 + log_prior_u(prior, u)
    iterations = 0
    while iterations < max_iter:
        iterations += 1

        def model(v, u=u, f0=f0, g=g, P=P):
            d = v - u
            return f0 + d @ g - 0.5 * d @ P @ d + log_prior_u(prior, v)

        box = list(zip(np.maximum(u - r, lo), np.minimum(u + r, hi), strict=True))
        v = scipy.optimize.minimize(lambda v: -model(v), u, method="L-BFGS-B", bounds=box).x
        predicted = model(v) - current
        if predicted < 1e-3:
            break
        new = float(loglike_u(loglike, v[None])[0]) + log_prior_u(prior, v)
        evaluations += 1
        if new - current > 0.25 * predicted:
            if new - current > 0.75 * predicted and np.max(np.abs(v - u)) > 0.99 * r:
                r *= 2
            u, current = v, new
            f0, g, P, used = quadratic(loglike, u, step)
            evaluations += used
        else:
            r /= 4
    return u, f0, g, P, evaluations, iterations


#: Gibbs run of the headline (chains, sweeps, burn-in, cells) and of the sweep (cheaper).
HEADLINE_GIBBS = (48, 200, 60, 96)
SWEEP_GIBBS = (32, 150, 50, 64)


def surrogate_posterior(loglike, prior: MostlyIntact, n: int, rng, step: float = 5e-4,
                        n_weighted: int = 800, run=HEADLINE_GIBBS,
                        quadratic=quadratic_model, swaps=False, mode=None,
                        **moves) -> Surrogate:  # fmt: skip
    """The cheap posterior of EI_1..EI_n (see the module docstring): the quadratic model at
    the posterior mode (`posterior_mode`) times the exact prior, sampled by Gibbs, then
    importance-corrected with the exact likelihood. ``quadratic``: see `posterior_mode`;
    ``swaps`` and ``moves`` (lines, thin, start, line_cells): see `gibbs`; ``mode``:
    `posterior_mode`'s result when already known (a cached one: the sampler alone reruns)."""
    if mode is None:
        mode = posterior_mode(loglike, prior, n, step, quadratic=quadratic)
    u0, f0, g, P, evaluations, moves_made = mode
    chains, sweeps, burn, cells = run
    U = gibbs(u0, g, P, prior, rng, n_chains=chains, sweeps=sweeps, burn=burn, cells=cells,
              swaps=swaps, **moves)  # fmt: skip
    V = U[rng.choice(len(U), n_weighted, replace=False)]
    d = V - u0
    quad = f0 + d @ g - 0.5 * np.einsum("ij,jk,ik->i", d, P, d)
    logw = loglike_u(loglike, V) - quad
    evaluations += n_weighted
    w = np.exp(logw - logw.max())
    w /= w.sum()
    pick = rng.choice(n_weighted, size=4000, p=w)
    return Surrogate(COORDS.to_h(V[pick]), COORDS.to_h(U), float(1.0 / np.sum(w**2)), n_weighted,
                     evaluations, moves_made)  # fmt: skip


def chain_diagnostics(raw: np.ndarray, n_chains: int) -> dict:
    """Mixing of `gibbs`'s draws of h (sweep-major, chain-minor rows), per element's reduction
    1 - h: the plain Gelman-Rubin R-hat across the chains (the figure of the first runs), the
    rank-normalised split R-hat and the bulk ESS (arviz), and the split R-hat of the damage
    indicator (reduction > 5 %: does every chain agree on P(damaged)?)."""
    import arviz_stats as azs

    n = raw.shape[-1]
    red = (1 - raw).reshape(-1, n_chains, n).transpose(1, 0, 2)  # (chain, draw, n)
    m = red.shape[1]
    within = red.var(axis=1, ddof=1).mean(axis=0)
    between = m * red.mean(axis=1).var(axis=0, ddof=1)
    plain = np.sqrt(((m - 1) / m * within + between / m) / np.maximum(within, 1e-300))
    rank = np.array([float(azs.rhat(red[..., j])) for j in range(n)])
    ess = np.array([float(azs.ess(red[..., j])) for j in range(n)])
    flag = (red > DEFAULT_THRESHOLD).astype(float)
    with np.errstate(invalid="ignore", divide="ignore"):  # NaN where no chain ever flags it
        ind = np.array([float(azs.rhat(flag[..., j], method="split")) for j in range(n)])
    return {"max_rhat": float(plain.max()), "max_rhat_rank": float(rank.max()),
            "argmax_rhat_rank": int(rank.argmax()) + 1, "min_ess_bulk": float(ess.min()),
            "max_rhat_indicator": float(np.nanmax(ind)) if np.isfinite(ind).any() else None,
            "rhat_rank": rank.tolist(), "ess_bulk": ess.tolist()}  # fmt: skip


#: The sampler check's case (`part_check`): 6 elements, the loss of 20 % of EI (v = -0.25)
#: in elements 3 and 4, "measured" by Gaussian rows (value, sd): each element's own
#: flexibility and each neighbour pair's sum. The pair 3-4's sum is tight, the elements
#: themselves loose: the data fix the zone's total, not its split, and the prior prefers the
#: loss in one element (v = -0.5) to two, so the posterior has two modes (the loss in 3 or
#: in 4) that single-coordinate draws cannot join. The precision is tridiagonal, so the
#: exact marginals come from a forward-backward pass on a fine grid (`chain_marginals`).
CHECK_TRUTH = np.array([0.0, 0.0, -0.25, -0.25, 0.0, 0.0])
CHECK_SD_OWN = np.array([0.02, 0.05, 0.3, 0.3, 0.05, 0.02])
CHECK_SD_SUM = np.array([0.05, 0.3, 0.01, 0.3, 0.05])


def check_case():
    """(g, P) of the check's quadratic about u0 = 0: the Gaussian rows of `CHECK_TRUTH`."""
    n = CHECK_TRUTH.size
    S = np.eye(n, k=0)[:-1] + np.eye(n, k=1)[:-1]  # rows e_j + e_j+1
    P = S.T @ np.diag(CHECK_SD_SUM**-2) @ S + np.diag(CHECK_SD_OWN**-2)
    g = S.T @ (S @ CHECK_TRUTH / CHECK_SD_SUM**2) + CHECK_TRUTH / CHECK_SD_OWN**2
    return g, P


def chain_marginals(prior: MostlyIntact, points: int = 2400):
    """The exact marginals of the check case's density exp(g.v - v'Pv / 2) x prior, P
    tridiagonal: on a grid of ``points`` cells over the support in v, the unary factors
    (each element's own row and prior, Jacobian included) and the pair factors (each
    neighbour sum's row, <= 1) joined by a forward and a backward pass. Under `DamageChain`
    the chain's state is (v_j, z_j) (the value and the indicator): the unary factor is then
    the indicator's component and the pair factor carries the indicators' transition.
    Returns the grid (cell centres) and the marginal probabilities (n, points) of its cells."""
    lo, hi = COORDS.from_h(prior.support[0]), COORDS.from_h(prior.support[1])
    v = lo + (np.arange(points) + 0.5) * (hi - lo) / points
    n = CHECK_TRUTH.size
    if isinstance(prior, DamageChain):
        comp = np.moveaxis(prior.log_components(COORDS.to_h(v)), -1, 0)  # (2, points)
        T, start = np.exp(prior.log_transition), np.exp(prior.log_initial)
    else:
        comp, T, start = prior.logpdf(COORDS.to_h(v))[None], np.ones((1, 1)), np.ones(1)
    unary = np.array([comp - 0.5 * ((v - CHECK_TRUTH[j]) / CHECK_SD_OWN[j]) ** 2
                      for j in range(n)]) + COORDS.log_jac(v)  # (n, K, points)  # fmt: skip
    unary = np.exp(unary - unary.max(axis=(1, 2), keepdims=True))
    s = CHECK_TRUTH[:-1] + CHECK_TRUTH[1:]
    pair = [np.exp(-0.5 * ((v[:, None] + v[None, :] - s[j]) / CHECK_SD_SUM[j]) ** 2)
            for j in range(n - 1)]  # fmt: skip
    a = start[:, None] * unary[0]
    fwd, bwd = [a / a.sum()], [np.ones_like(unary[0])]
    for j in range(1, n):
        a = unary[j] * (T.T @ (fwd[-1] @ pair[j - 1]))
        fwd.append(a / a.sum())
    for j in range(n - 2, -1, -1):
        b = (T @ (unary[j + 1] * bwd[0])) @ pair[j].T
        bwd.insert(0, b / b.sum())
    marg = (np.array(fwd) * np.array(bwd)).sum(axis=1)  # the indicators summed out
    return v, marg / marg.sum(axis=1, keepdims=True)


def part_check(args) -> dict:
    """`gibbs` against the exact marginals of the check case (`CHECK_TRUTH`): under the
    damage prior with and without the line moves, under `DamageChain` (``--check-stay``)
    with them: per element P(damaged), the mean reduction and its 5 / 95 % quantiles, each
    sampled figure with its Monte Carlo error (the spread over independent chains)."""
    global COORDS
    COORDS = FLEXIBILITY
    prior = parse_prior(args.prior_spec.removeprefix("damage:"))
    chain = DamageChain(*dataclasses.astuple(prior), stay=args.check_stay)
    g, P = check_case()
    n = g.size
    out = {"part": "check", "stay": args.check_stay}
    runs = (("damage, coordinates + swaps", prior, {"swaps": True}),
            ("damage, lines", prior, {"lines": True}),
            ("damage_chain, lines", chain, {"lines": True}))  # fmt: skip
    for name, pr, moves in runs:
        v, marg = chain_marginals(pr)
        red = 1 - COORDS.to_h(v)
        cdf = np.cumsum(marg[:, ::-1], axis=1)  # over the reduction, ascending
        exact = {"P": marg[:, red > DEFAULT_THRESHOLD].sum(axis=1), "mean": marg @ red,
                 "q05": red[::-1][np.argmax(cdf >= 0.05, axis=1)],
                 "q95": red[::-1][np.argmax(cdf >= 0.95, axis=1)]}  # fmt: skip
        chains, sweeps, burn = 64, args.check_sweeps, args.check_sweeps // 4
        t0 = time.perf_counter()
        U = gibbs(np.zeros(n), g, P, pr, np.random.default_rng(args.seed), n_chains=chains,
                  sweeps=sweeps, burn=burn, start="prior", **moves)  # fmt: skip
        wall = time.perf_counter() - t0
        R = (1 - COORDS.to_h(U)).reshape(-1, chains, n)  # (draw, chain, n)
        per_chain = {"P": (R > DEFAULT_THRESHOLD).mean(axis=0), "mean": R.mean(axis=0)}
        got = {k: x.mean(axis=0) for k, x in per_chain.items()}
        got["q05"], got["q95"] = np.quantile(R.reshape(-1, n), [0.05, 0.95], axis=0)
        err = {k: x.std(axis=0, ddof=1) / np.sqrt(chains) for k, x in per_chain.items()}
        diag = chain_diagnostics(COORDS.to_h(U), chains)
        print(f"\n{name}: {chains} chains x {sweeps} sweeps ({burn} burn-in), {wall:.1f} s, "
              f"R-hat (rank) <= {diag['max_rhat_rank']:.3f}")  # fmt: skip
        print(f"{'el.':>4} {'P exact':>8} {'P Gibbs':>15} {'mean exact':>10} {'mean Gibbs':>17} "
              f"{'q05, q95 exact':>15} {'q05, q95 Gibbs':>15}")  # fmt: skip
        for j in range(n):
            print(f"{j + 1:4d} {exact['P'][j]:8.3f} {got['P'][j]:7.3f} +- {err['P'][j]:.3f} "
                  f"{exact['mean'][j]:10.4f} {got['mean'][j]:8.4f} +- {err['mean'][j]:.4f} "
                  f"{exact['q05'][j]:7.3f} {exact['q95'][j]:7.3f} "
                  f"{got['q05'][j]:7.3f} {got['q95'][j]:7.3f}")  # fmt: skip
        dP = np.abs(got["P"] - exact["P"])
        z = dP / np.maximum(err["P"], 1e-3)
        print(f"max |P - exact| {dP.max():.3f} (max {z.max():.1f} Monte Carlo errors)")
        out[name] = {"exact": {k: x.tolist() for k, x in exact.items()},
                     **{k: x.tolist() for k, x in got.items()},
                     "mcse_P": err["P"].tolist(), "mcse_mean": err["mean"].tolist(),
                     "max_abs_dP": float(dP.max()), "max_dP_in_mcse": float(z.max()),
                     "wall_s": wall, "max_rhat_rank": diag["max_rhat_rank"]}  # fmt: skip
    return out


def headline_data(args):
    truth_model, nominal = bridge_models(args.elements)
    t0 = time.perf_counter()
    data = campaign(truth_model, args.passes, [args.noise], seed=args.seed)[args.noise]
    return truth_model, nominal, data, time.perf_counter() - t0


def compare(fig: dict, full: dict) -> dict:
    """Per-element differences of a damage map to the full sampler's."""
    diff = {key: np.abs(np.subtract(fig[key], full[key])) for key in
            ("probability", "median", "lower", "upper")}  # fmt: skip
    return {"max_dP": float(diff["probability"].max()),
            "max_dmedian": float(diff["median"].max()),
            "max_dinterval_end": float(max(diff["lower"].max(), diff["upper"].max())),
            "dP": diff["probability"].tolist()}  # fmt: skip


def part_headline(args) -> dict:
    """The headline case: the surrogate, then the full sampler (emcee engine) started from
    the surrogate's draws, and their per-element differences."""
    from vbi_bayes.posterior.sampling import SamplerSettings
    from vbi_bayes.posterior.tree import build_tree
    from vbi_bayes.priors.prior_set import PriorSet
    from vbi_bayes.samplers import SAMPLERS
    from vbi_bayes.samplers.base import Target

    truth_model, nominal, data, sim_s = headline_data(args)
    n = args.elements
    loglike = multipass(data, nominal, n)
    prior = parse_prior(args.prior_spec.removeprefix("damage:"))
    truth = true_reductions(truth_model.bridge)
    h = truth_model.bridge.element_length
    rng = np.random.default_rng(args.seed)
    t0 = time.perf_counter()
    sur = surrogate_posterior(loglike, prior, n, rng)
    sur_s = time.perf_counter() - t0
    fig_sur, fig_raw = damage_figures(sur.draws, truth), damage_figures(sur.raw, truth)
    print_map("surrogate, importance-corrected", fig_sur, truth, h)
    print(
        f"surrogate: {sur_s:.1f} s, {sur.evaluations} log-likelihood evaluations, "
        f"{sur.moves} moves, importance ESS {sur.ess:.0f} of {sur.n_weighted}"
    )

    priors = PriorSet({f"EI_{j}": prior for j in range(1, n + 1)})
    sampler = SamplerSettings(nwalkers=args.walkers, n_ensembles=2, max_steps=args.steps,
                              min_steps=min(1000, args.steps), check_interval=250, stop="tau",
                              progress=True, seed=args.seed)  # fmt: skip
    start = sur.raw[rng.choice(len(sur.raw), 2 * args.walkers, replace=False)]
    t0 = time.perf_counter()
    result = SAMPLERS["emcee"].run(Target(loglike, priors), sampler, seed=args.seed,
                                  progress=True, start=start)  # fmt: skip
    tree = build_tree(result, priors, seed=args.seed)
    full_s = time.perf_counter() - t0
    draws = np.stack([tree["posterior"][f"EI_{j}"].values.ravel() for j in range(1, n + 1)], -1)
    fig_full = damage_figures(draws, truth)
    a = tree.attrs
    print_map(f"full posterior (emcee, {n} elements, {args.passes} passes, {args.noise} % noise)",
              fig_full, truth, h)  # fmt: skip
    print(f"full sampler: {full_s:.0f} s, {a['evaluations']} evaluations, steps {a['steps']}, "
          f"converged {a['converged']}, tau {a['tau']}, R-hat {a['rhat_ensembles']}, "
          f"warnings {a['run_warnings']}")  # fmt: skip
    vs = {"corrected": compare(fig_sur, fig_full), "uncorrected": compare(fig_raw, fig_full)}
    for key, d in vs.items():
        print(
            f"surrogate ({key}) vs full: max |dP| {d['max_dP']:.3f}, max |d median| "
            f"{d['max_dmedian']:.4f}, max |d interval end| {d['max_dinterval_end']:.4f}"
        )
    return {
        "part": "headline", "elements": n, "passes": args.passes, "noise_percent": args.noise,
        "prior": args.prior_spec, "true_reduction": truth.tolist(), "simulate_s": sim_s,
        "surrogate": {**fig_sur, "ess": sur.ess, "n_weighted": sur.n_weighted,
                      "evaluations": sur.evaluations, "moves": sur.moves, "wall_s": sur_s},
        "surrogate_uncorrected": fig_raw,
        "full": {**fig_full, "wall_s": full_s, "evaluations": a["evaluations"],
                 "steps": a["steps"], "converged": a["converged"], "tau": a["tau"],
                 "rhat": a["rhat_ensembles"], "warnings": a["run_warnings"],
                 "n_draws": int(draws.shape[0])},
        "surrogate_vs_full": vs,
    }  # fmt: skip


#: The sweep: passes at the headline noise, and noise levels at 5 passes. Each replicate
#: simulates one campaign of 10 passes (speeds 8, 8.67, ..., 14 m/s); the smaller cases are
#: subsets of it (indices below: 1 pass at 10.67 m/s; 8 and 14; 8, 9.33, 10.67, 12.67, 14).
SWEEP_PASSES = {1: (4,), 2: (0, 9), 5: (0, 2, 4, 7, 9), 10: tuple(range(10))}
SWEEP_NOISE = (0.001, 0.01, 0.1)


def part_prelude(args) -> dict:
    """The package's own path on the headline data: `build_posterior` with the damage prior,
    then `sample_posterior`'s prelude (the MAP fit and the likelihood scan along each of the
    n parameters, `posterior.prelude`), its cost and the modes it finds."""
    from vbi_bayes.posterior.build import build_posterior
    from vbi_bayes.posterior.run import prelude
    from vbi_bayes.posterior.settings import InferenceSettings

    truth_model, nominal, data, _ = headline_data(args)
    free = tuple(f"EI_{j}" for j in range(1, args.elements + 1))
    st = InferenceSettings(free=free, priors={n: args.prior_spec for n in free})
    post = build_posterior(data, [nominal] * len(data), st)
    counted = [0]

    class Counting:  # the likelihood, counting the parameter sets it is given
        def __init__(self, likelihood):
            self.likelihood = likelihood

        def __call__(self, theta: np.ndarray) -> np.ndarray:
            counted[0] += np.atleast_2d(theta).shape[0]
            return self.likelihood(theta)

        def __getattr__(self, name: str):
            return getattr(self.likelihood, name)

    post.likelihood = Counting(post.likelihood)
    cpu, wall = time.process_time(), time.perf_counter()
    scan = prelude(post, args.seed, None, False, None)
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    main_mode = scan.modes[0].location if scan.modes else scan.center
    where = np.round(main_mode, 3).tolist()
    print(f"prelude (MAP fit + scan of {args.elements} parameters, {args.passes} passes): "
          f"{cpu:.0f} CPU-s, {wall:.0f} s wall, {counted[0]} likelihood evaluations, "
          f"{len(scan.modes)} mode(s); main mode EI_j: {where}")  # fmt: skip
    return {"prelude_cpu_s": cpu, "prelude_wall_s": wall, "evaluations": counted[0],
            "modes": len(scan.modes), "main_mode": main_mode.tolist()}  # fmt: skip


def part_sweep(args) -> dict:
    """Detection, false alarms and coverage over replicates (surrogate posteriors)."""
    n = args.elements
    prior = parse_prior(args.prior_spec.removeprefix("damage:"))
    cases = [(k, args.noise) for k in SWEEP_PASSES]
    cases += [(5, p) for p in SWEEP_NOISE if p != args.noise]
    if args.cases:
        cases = [c for c in cases if f"{c[0]}@{c[1]}" in args.cases.split(",")]
    needed = sorted({i for k, _ in cases for i in SWEEP_PASSES[k]})
    rows = {f"{k}@{p}": [] for k, p in cases}
    levels = sorted({p for _, p in cases})
    t_start = time.perf_counter()
    for r in range(args.replicates):
        truth_model, nominal = bridge_models(n, road_seed=1000 + r)
        truth = true_reductions(truth_model.bridge)
        data = campaign(truth_model, 10, levels, seed=100 + r, only=needed)
        for k, p in cases:
            t0 = time.perf_counter()
            passes = [data[p][needed.index(i)] for i in SWEEP_PASSES[k]]
            sur = surrogate_posterior(multipass(passes, nominal, n), prior, n,
                                      np.random.default_rng([r, k]), n_weighted=500,
                                      run=SWEEP_GIBBS)  # fmt: skip
            fig = damage_figures(sur.draws, truth)
            rows[f"{k}@{p}"].append({
                "detection": fig["detection"], "false_alarm": fig["false_alarm"],
                "covers": fig["covers"], "probability": fig["probability"],
                "ess": sur.ess, "moves": sur.moves, "wall_s": time.perf_counter() - t0,
            })  # fmt: skip
        print(f"replicate {r + 1}/{args.replicates} done, {time.perf_counter() - t_start:.0f} s",
              flush=True)  # fmt: skip
        out = sweep_summary(rows, args, time.perf_counter() - t_start)
        if args.json:  # after every replicate: a cut run keeps what it finished
            with open(args.json, "w") as fh:
                fh.write(json.dumps({"verify_damage": out}) + "\n")
    print(f"\n{'passes':>6} {'noise %':>8} {'detect':>7} {'false al.':>9} {'cover':>6} "
          f"{'min cover':>9} {'ESS med':>7} {'s/post':>6}")  # fmt: skip
    for s in out["summary"].values():
        print(f"{s['passes']:>6} {s['noise_percent']:>8} {s['detection']:7.2f} "
              f"{s['false_alarm']:9.3f} {s['coverage']:6.2f} "
              f"{min(s['coverage_per_element']):9.2f} {s['ess_median']:7.0f} "
              f"{s['seconds_per_posterior']:6.1f}")  # fmt: skip
    if args.plot:
        plot_sweep(out["summary"], args.noise, args.plot)
    return out


def sweep_summary(rows: dict, args, wall: float) -> dict:
    """Per case: mean detection and false-alarm rates, the fraction of replicates with every
    damaged element detected / no false alarm, 90 % interval coverage (all elements, and per
    element), the importance ESS and the cost."""
    summary = {}
    for key, rs in rows.items():
        k, p = key.split("@")
        cov = np.array([x["covers"] for x in rs], dtype=float)
        summary[key] = {
            "passes": int(k), "noise_percent": float(p), "replicates": len(rs),
            "detection": float(np.mean([x["detection"] for x in rs])),
            "false_alarm": float(np.mean([x["false_alarm"] for x in rs])),
            "all_detected": float(np.mean([x["detection"] == 1.0 for x in rs])),
            "no_false_alarm": float(np.mean([x["false_alarm"] == 0.0 for x in rs])),
            "coverage": float(cov.mean()), "coverage_per_element": cov.mean(axis=0).tolist(),
            "ess_median": float(np.median([x["ess"] for x in rs])),
            "ess_min": float(np.min([x["ess"] for x in rs])),
            "seconds_per_posterior": float(np.mean([x["wall_s"] for x in rs])),
        }  # fmt: skip
    return {"part": "sweep", "elements": args.elements, "prior": args.prior_spec,
            "headline_noise": args.noise, "summary": summary, "rows": rows,
            "wall_s": wall}  # fmt: skip


#: Below this median importance ESS (of 500 weighted draws) a case's surrogate is not trusted.
TRUSTED_ESS = 100


def plot_sweep(summary: dict, noise: float, path: str) -> None:
    """Detection and false-alarm rates against passes and noise level; coverage beside."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
    by_passes = sorted((s for s in summary.values() if s["noise_percent"] == noise),
                       key=lambda s: s["passes"])  # fmt: skip
    by_noise = sorted((s for s in summary.values() if s["passes"] == 5),
                      key=lambda s: s["noise_percent"])  # fmt: skip
    for ax, rows, x, label, log in (
        (axes[0], by_passes, "passes", f"passes ({noise} % noise)", False),
        (axes[1], by_noise, "noise_percent", "noise level % (5 passes)", True),
    ):
        xs = [s[x] for s in rows]
        ax.plot(xs, [s["detection"] for s in rows], "o-", label="detection (P > 0.9)")
        ax.plot(xs, [s["false_alarm"] for s in rows], "s-", label="false alarms (P >= 0.2)")
        ax.plot(xs, [s["coverage"] for s in rows], "^--", label="90 % interval coverage")
        bad = [s for s in rows if s["ess_median"] < TRUSTED_ESS]
        if bad:
            ax.plot([s[x] for s in bad], [s["detection"] for s in bad], "rx", ms=12,
                    label=f"importance ESS < {TRUSTED_ESS}: surrogate not validated")  # fmt: skip
        ax.axhline(0.85, color="grey", lw=0.6, ls=":")
        ax.set_xlabel(label)
        if log:
            ax.set_xscale("log")
        else:
            ax.set_xticks(xs)
        ax.grid(alpha=0.3)
    n_rep = rows[0]["replicates"]
    axes[0].set_ylabel(f"rate over {n_rep} replicates")
    axes[0].set_ylim(-0.03, 1.03)
    axes[1].legend(loc="center right", fontsize=8)
    fig.suptitle("Damage localisation, 20 % EI loss over 2 m at L/4 (16 elements, surrogate "
                 "posterior)", fontsize=10)  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    print(f"wrote {path}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("part", choices=["headline", "prelude", "sweep", "plot", "check"])
    parser.add_argument("--elements", type=int, default=16)
    parser.add_argument("--passes", type=int, default=5)
    parser.add_argument("--noise", type=float, default=0.01)
    parser.add_argument("--prior", dest="prior_spec", default="damage:0.1:0.01:0.5:1.2")
    parser.add_argument("--seed", type=int, default=5)
    parser.add_argument("--walkers", type=int, default=32)
    parser.add_argument("--steps", type=int, default=1500)
    parser.add_argument("--replicates", type=int, default=20)
    parser.add_argument("--check-sweeps", type=int, default=2000, help="check: Gibbs sweeps")
    parser.add_argument("--check-stay", type=float, default=0.75,
                        help="check: the damage_chain prior's stay")  # fmt: skip
    parser.add_argument("--json", help="also write the JSON line to this file")
    parser.add_argument("--plot", help="sweep, plot: the figure (PNG)")
    parser.add_argument(
        "--sweep",
        nargs="+",
        help="plot: the JSON of sweeps (complete or cut; "
        "a later file's cases replace an earlier one's)",
    )
    parser.add_argument("--cases", help="sweep: only these cases, e.g. 1@0.01,5@0.1")
    args = parser.parse_args()
    parse_prior(args.prior_spec.removeprefix("damage:"))
    if args.part == "plot":
        summary = {}
        for path in args.sweep:
            with open(path) as fh:
                done = json.loads(fh.readline())["verify_damage"]
            summary.update(done["summary"])
        plot_sweep(summary, done["headline_noise"], args.plot)
        return
    parts = {"headline": part_headline, "prelude": part_prelude, "sweep": part_sweep,
             "check": part_check}  # fmt: skip
    out = parts[args.part](args)
    line = json.dumps({"verify_damage": out})
    print(line)
    if args.json:
        with open(args.json, "w") as fh:
            fh.write(line + "\n")


if __name__ == "__main__":
    main()
