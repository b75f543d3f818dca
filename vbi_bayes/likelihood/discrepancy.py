"""The whitened likelihood with a model-discrepancy term, its hyper-parameters marginalised.

The residual e = R_1 - R_2 is modelled as sensor noise (the whitened likelihood's) plus a
Matern Gaussian process delta(x) in position (`noise.discrepancy`), so that a smooth mismatch
the physics does not explain widens the posterior instead of biasing it:

    e ~ N(0, sigma^2 (S_noise + r^2 s_1^2 K(l_d)))

with sigma the sensor-noise scale (given, sampled or marginalised under Jeffreys' prior as in
`likelihood.base`), K(l_d) the unit Matern correlation of length scale l_d (m), s_1 the
residual noise's steady one-step innovation sd per unit sigma (m per m/s^2; `unit_sd`) and r
= s_d / (sigma s_1) the discrepancy's amplitude relative to it (`disc_ratio`, dimensionless;
s_d = r s_1 sigma in m). Writing the amplitude relative to sigma keeps Jeffreys'
marginalisation of sigma exact.

The hyper-parameters (disc_ratio, disc_length) are marginalised over a product grid of nodes,
equally spaced in their logarithms (a log-uniform prior discretised: `DEFAULT_RATIOS`,
`DEFAULT_LENGTHS`): log L(theta) = log sum_j w_j L_j(theta), each L_j the exact Gaussian
likelihood of node j, conditioned on the part of the grid off the bridge like the whitened
likelihood's (`noise.discrepancy.DiscrepancyBandedModel` on the whitened likelihood's own
noise factor, the kept nodes in one pass, `DiscrepancyNodes`; `node_filter="kalman"`: the
15-state `DiscrepancyKalmanModel` per node, the same numbers to about 1e-11, 0.6x the
speed). With thousands of grid points the nodes' posterior is sharp, so the nodes whose
weight at the reference theta (the maximum of the full mixture, found once by Nelder-Mead
from the nominal parameters) is below exp(-`KEEP_LOG`) of the best are dropped: each
evaluation then filters only the kept nodes (one to four on the cases of
docs/model-error.md). The dropped nodes' weights are below 1e-13 of the best at that theta;
that they stay negligible over the posterior of theta (a few sd around it) is assumed, not
checked. "<kernel>+none" adds the whitened likelihood
itself to the mixture (prior weight `NONE_WEIGHT`), pruned by the same rule.
"""

from __future__ import annotations

import numpy as np
import scipy.optimize
from scipy.special import logsumexp

from vbi_bayes.errors import ConfigError, DataError
from vbi_bayes.identify.inverse import InverseProblem
from vbi_bayes.likelihood.whitened import WhitenedLikelihood
from vbi_bayes.noise.discrepancy import (
    DISCREPANCY_KERNELS,
    DiscrepancyBandedModel,
    DiscrepancyKalmanModel,
    DiscrepancyNodes,
    grid_step,
)

__all__ = [
    "DEFAULT_LENGTHS",
    "DEFAULT_RATIOS",
    "DISCREPANCY",
    "DiscrepancyLikelihood",
]

#: What ``[inference] discrepancy`` and ``--discrepancy`` accept ("none": the likelihood as
#: is; "<kernel>+none": the evidence chooses between none and the kernel).
DISCREPANCY = ("none", *DISCREPANCY_KERNELS, *(f"{k}+none" for k in DISCREPANCY_KERNELS))
#: Nodes of r = s_d / (sigma s_1): 1 .. 1e8, two per decade. Below 1 the discrepancy's step
#: from one grid point to the next is far below the noise's (invisible: the same as none);
#: 1e8 is far beyond the largest the model-error cases chose (1e3, docs/model-error.md).
DEFAULT_RATIOS = tuple(10.0 ** (k / 2) for k in range(17))
#: Nodes of l_d (m): 0.25 .. 16 m, doubling (from 25 grid steps of 1 cm to half the span).
DEFAULT_LENGTHS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0)
#: Nodes more than this many log units below the best at the reference are dropped.
KEEP_LOG = 30.0
#: The prior weight of no discrepancy in a "<kernel>+none" mixture.
NONE_WEIGHT = 0.5


class DiscrepancyLikelihood(WhitenedLikelihood):
    """The whitened likelihood of the bridge parameters with a Matern discrepancy on the
    residual, its amplitude and length scale marginalised over log-spaced nodes (module
    docstring). Bridge parameters only, at a constant speed, spring-only tyres.

    kernel: "matern32" or "matern52", or either with "+none": the no-discrepancy likelihood
    joins the mixture with prior weight `NONE_WEIGHT` (the nodes share the rest), so that the
    evidence chooses between the whitened likelihood as it is and one with a discrepancy."""

    kind = "whitened"
    sigma_units = "m/s^2"

    def __init__(
        self,
        problem: InverseProblem,
        sigma: float | str | None = None,
        kernel: str = "matern32",
        ratios: tuple[float, ...] = DEFAULT_RATIOS,
        lengths: tuple[float, ...] = DEFAULT_LENGTHS,
        reference: np.ndarray | None = None,
        keep_log: float = KEEP_LOG,
        node_filter: str = "banded",
    ):
        """reference: the parameter set at which the nodes are pruned (default: the maximum of
        the full mixture, searched from the nominal parameters); keep_log: how far below the
        best (in log posterior weight) a node is kept there (inf: every node); node_filter:
        "banded" (`noise.discrepancy.DiscrepancyBandedModel`, the kept nodes in one pass) or
        "kalman" (`DiscrepancyKalmanModel`, the integrator states' filter per node: the same
        numbers to about 1e-10, the reference and the benchmark's baseline)."""
        if node_filter not in ("banded", "kalman"):
            raise ConfigError(f"discrepancy: node_filter {node_filter!r} (valid: banded, kalman)")
        base, plus, none = kernel.partition("+")
        if base not in DISCREPANCY_KERNELS or (plus and none != "none"):
            raise ConfigError(f"discrepancy: unknown {kernel!r} (valid: {', '.join(DISCREPANCY)})")
        super().__init__(problem, sigma)
        if problem.space.vehicle_names or self.varying:
            raise ConfigError(
                "discrepancy: for bridge parameters at a constant speed with spring-only tyres "
                "(vehicle parameters free, a varying speed or a damped tyre: not yet)"
            )
        if not (min(ratios) > 0 and min(lengths) > 0):
            raise ConfigError("discrepancy: nodes of disc_ratio and disc_length must be > 0")
        self.discrepancy, self.kernel, self.keep_log = kernel, base, float(keep_log)
        self.node_filter = node_filter
        self.with_none = bool(plus)
        pts = problem.bridge_points
        self._window = (int(pts[0]), int(pts[-1]) + 1)
        self._fixed = problem.residual(problem.space.nominal()[None, :])[0]
        #: s_1: the residual noise's steady one-step innovation sd per unit sigma (m per m/s^2)
        self.unit_sd = float(np.sqrt(self._nominal.d[-1]))  # the Kalman filter's s at the end
        self.ratios, self.lengths = tuple(map(float, ratios)), tuple(map(float, lengths))
        self.nodes = np.array([(r, ln) for r in ratios for ln in lengths], dtype=float)
        w_none = NONE_WEIGHT if self.with_none else 0.0
        self._log_prior_node = np.log((1.0 - w_none) / len(self.nodes))
        self._log_prior_none = np.log(w_none) if self.with_none else -np.inf
        self._models: dict[int, DiscrepancyBandedModel | DiscrepancyKalmanModel] = {}
        self._passes: dict[tuple[int, ...], DiscrepancyNodes] = {}
        self.kept = np.arange(len(self.nodes))
        self.none_kept = self.with_none
        if reference is None:
            self.reference = self._search()
        else:
            self.reference = np.asarray(reference, dtype=float)
            self._prune(self.reference, self.kept)
        w = self._log_weights(self.reference)
        self.reference_weights = np.exp(w - logsumexp(w))
        for j in set(self._models) - set(self.kept.tolist()):
            del self._models[j]  # free the filters of dropped nodes
        self._passes.clear()

    def _model(self, j: int) -> DiscrepancyBandedModel | DiscrepancyKalmanModel:
        """Node j's filter, built and conditioned on the fixed part of the grid once."""
        if j not in self._models:
            r, length = self.nodes[j]
            sd = r * self.unit_sd
            if self.node_filter == "banded":  # on the whitened likelihood's noise factor
                dx = grid_step(self.problem)
                model = DiscrepancyBandedModel(self._nominal, self.kernel, sd, length, dx)
            else:
                model = DiscrepancyKalmanModel(
                    self.problem, self.problem.vehicle, self.kernel, sd, length
                )
            model.condition_on(self._fixed, *self._window)
            self._models[j] = model
        return self._models[j]

    def _node_mahalanobis(self, stretch: np.ndarray) -> np.ndarray:
        """Q of each kept node (n_sets, n_kept) for the residuals' stretch (n_sets, g1 - g0)."""
        if self.node_filter == "banded":
            key = tuple(self.kept.tolist())
            models = [self._model(j) for j in key]
            nodes = self._passes.get(key)
            if nodes is None or any(a is not b for a, b in zip(nodes.models, models, strict=True)):
                if len(self._passes) > 16:  # the search prunes and prunes again
                    self._passes.clear()
                nodes = self._passes[key] = DiscrepancyNodes(models)
            return nodes.stretch_mahalanobis(stretch)
        g0, g1 = self._window
        e = np.zeros((stretch.shape[0], g1))  # what the conditioned filters read (from g0)
        e[:, g0:] = stretch
        cols = [self._model(int(j)).mahalanobis(e) for j in self.kept]
        return np.stack(cols, axis=1) if cols else np.empty((stretch.shape[0], 0))

    def _split_sigma(self, theta: np.ndarray):
        theta = np.atleast_2d(np.asarray(theta, dtype=float))
        if self.sigma == "sample":
            return theta[:, :-1], theta[:, -1]
        return theta, self.sigma

    def _loglik(self, Q: np.ndarray, logdet: np.ndarray, sigma) -> np.ndarray:
        """log L of the Mahalanobis terms Q (n_sets, n_cols) under covariances of
        log-determinants logdet (n_cols,); sigma None (marginalised), a value or one per set."""
        n = self._nominal.n
        with np.errstate(divide="ignore", invalid="ignore"):
            if sigma is None:
                ll = -0.5 * n * np.log(Q) - 0.5 * logdet
            else:
                s = np.asarray(sigma, dtype=float)
                s = s[:, None] if s.ndim == 1 else s
                ll = -0.5 * Q / s**2 - n * np.log(s) - 0.5 * logdet
        return ll - 0.5 * n * np.log(2 * np.pi)

    def node_loglik(self, theta: np.ndarray) -> np.ndarray:
        """log L of each kept column (n_sets, n_kept (+ 1)): the kept nodes, then the
        no-discrepancy likelihood where it is kept; prior weights left out; theta with the
        sigma column when sigma is sampled."""
        params, sigma = self._split_sigma(theta)
        stretch = self._stretch(params)
        bad = ~np.all(np.isfinite(stretch), axis=1)
        if np.any(bad):  # non-physical sets give NaN residuals
            stretch = np.where(bad[:, None], 0.0, stretch)
        Q = self._node_mahalanobis(stretch)
        logdet = [self._model(int(j)).logdet for j in self.kept]
        if self.none_kept:
            Q = np.column_stack([Q, self._nominal.stretch_mahalanobis(stretch)])
            logdet.append(self._nominal.logdet)
        out = self._loglik(Q, np.array(logdet), sigma)
        out[bad] = -np.inf
        return np.where(np.isfinite(out), out, -np.inf)

    def _column_priors(self) -> np.ndarray:
        return np.r_[np.full(self.kept.size, self._log_prior_node),
                     [self._log_prior_none] if self.none_kept else []]  # fmt: skip

    def _log_weights(self, x: np.ndarray) -> np.ndarray:
        """log prior + log L of each kept column at one parameter set x."""
        return self.node_loglik(x[None, :])[0] + self._column_priors()

    def __call__(self, theta: np.ndarray) -> np.ndarray:
        """log sum_j w_j L_j(theta) over the kept columns (module docstring)."""
        ll = self.node_loglik(theta) + self._column_priors()
        top = np.max(ll, axis=1)  # -inf where every column is (then out is NaN: -inf below)
        with np.errstate(invalid="ignore"):
            out = top + np.log(np.sum(np.exp(ll - top[:, None]), axis=1))
        return np.where(np.isfinite(out), out, -np.inf)

    def terms(self, theta):
        raise NotImplementedError("the discrepancy's nodes have each their own log-determinant")

    def _neighbours(self, nodes: np.ndarray) -> np.ndarray:
        """These nodes and their neighbours on the (ratio, length) grid (3 x 3 blocks)."""
        shape = (len(self.ratios), len(self.lengths))
        i, k = np.unravel_index(np.asarray(nodes, dtype=np.int64), shape)
        di, dk = np.meshgrid([-1, 0, 1], [-1, 0, 1], indexing="ij")
        i = np.clip(i[:, None] + di.ravel(), 0, shape[0] - 1)
        k = np.clip(k[:, None] + dk.ravel(), 0, shape[1] - 1)
        return np.unique(np.ravel_multi_index((i.ravel(), k.ravel()), shape))

    def _prune(self, x: np.ndarray, candidates: np.ndarray) -> int:
        """Keep the candidates (and the no-discrepancy column, where the mixture has it) whose
        posterior weight at x is within keep_log of the best; return the best node."""
        self.kept, self.none_kept = np.asarray(candidates, dtype=np.int64), self.with_none
        w = self._log_weights(x)
        if not np.any(np.isfinite(w)):
            raise DataError("discrepancy: the likelihood is not finite at the reference")
        keep = w >= np.max(w) - self.keep_log
        best = int(self.kept[np.argmax(w[: self.kept.size])])
        self.kept = self.kept[keep[: self.kept.size]]
        self.none_kept = self.with_none and bool(keep[-1])
        return best

    def _search(self) -> np.ndarray:
        """The maximum of the mixture over the free parameters (the reference of the
        pruning), without building every node's filter: every other node of the grid at the
        nominal parameters, the fine nodes around the kept ones and the best, then
        Nelder-Mead over theta with the kept columns, the neighbours added and pruned again
        there, until the best node stays (at most 3 rounds). Nodes never built are those
        whose coarse neighbours were all below exp(-keep_log) of the best."""
        if self.sigma == "sample":
            raise ConfigError("discrepancy with sigma = 'sample': give the reference parameters")
        x = self.problem.space.nominal()
        scale = 0.02 * np.where(x != 0.0, np.abs(x), 1.0)
        shape = (len(self.ratios), len(self.lengths))
        coarse = np.ravel_multi_index(
            np.meshgrid(np.arange(0, shape[0], 2), np.arange(0, shape[1], 2), indexing="ij"),
            shape,
        ).ravel()
        best = self._prune(x, coarse)
        best = self._prune(x, self._neighbours(np.r_[self.kept, best]))

        def neg(t: np.ndarray) -> float:
            v = self(t[None, :])[0]
            return -v if np.isfinite(v) else 1e300

        for _ in range(3):
            res = scipy.optimize.minimize(
                neg, x, method="Nelder-Mead",
                options={"initial_simplex": np.vstack([x, x + np.diag(scale)]),
                         "xatol": 1e-6, "fatol": 1e-4, "maxfev": 400},
            )  # fmt: skip
            x, scale = np.asarray(res.x, dtype=float), scale / 4
            previous = best
            best = self._prune(x, self._neighbours(np.r_[self.kept, best]))
            if best == previous:
                break
        return x

    def hyper_summary(self) -> dict[str, float]:
        """The mixture's posterior at the reference: the weight of no discrepancy, and given
        a discrepancy its mean log10 disc_ratio, geometric-mean disc_length (m) and s_d (m, at
        the plug-in sigma of the best node when sigma is marginalised)."""
        w = self.reference_weights
        w_nodes = w[: self.kept.size]
        out = {"p_none": float(w[-1]) if self.none_kept else 0.0,
               "nodes_kept": int(self.kept.size)}  # fmt: skip
        if not self.kept.size:
            return out
        w_nodes = w_nodes / w_nodes.sum()
        r, length = self.nodes[self.kept].T
        params, sigma = self._split_sigma(self.reference[None, :])
        if sigma is None:
            model = self._model(int(self.kept[np.argmax(w_nodes)]))
            Q = self._nominal.stretch_mahalanobis(self._stretch(params))  # white noise alone
            sigma = float(np.sqrt(Q[0] / model.n))
        sd = float(np.ravel(sigma)[0])
        out.update({
            "log10_disc_ratio": float(w_nodes @ np.log10(r)),
            "disc_length": float(np.exp(w_nodes @ np.log(length))),
            "disc_sd_m": float(np.exp(w_nodes @ np.log(r))) * self.unit_sd * sd,
        })  # fmt: skip
        return out

    def describe(self) -> str:
        h = self.hyper_summary()
        s = "marginalised (Jeffreys)" if self.sigma is None else str(self.sigma)
        text = f"whitened + discrepancy {self.discrepancy} (sigma: {s} m/s^2"
        if self.with_none:
            text += f"; P(no discrepancy) = {h['p_none']:.3g}"
        if h["nodes_kept"]:
            text += (f"; disc_ratio ~ 10^{h['log10_disc_ratio']:.2f}, disc_length ~ "
                     f"{h['disc_length']:.3g} m, s_d ~ {h['disc_sd_m']:.3g} m")  # fmt: skip
        return text + f"; {h['nodes_kept']} of {len(self.nodes)} nodes kept)"
