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
`DEFAULT_LENGTHS`): log L(theta) = log sum_j w_j L_j(theta), each L_j the exact Kalman
likelihood of node j (`noise.discrepancy.DiscrepancyKalmanModel`, conditioned on the part of
the grid off the bridge like the whitened likelihood's reference filter). With thousands of
grid points the nodes' posterior is sharp, so the nodes whose weight at the reference theta
(the maximum of the full mixture, found once by Nelder-Mead from the nominal parameters) is
below exp(-`KEEP_LOG`) of the best are dropped: each evaluation then filters only the kept
nodes (usually one or two). The dropped nodes' weights are below 1e-13 of the best at that
theta; the posterior of theta lies within a few sd of it, where they stay negligible.
"""

from __future__ import annotations

import numpy as np
import scipy.optimize
from scipy.special import logsumexp

from vbi_bayes.errors import ConfigError, DataError
from vbi_bayes.identify.inverse import InverseProblem
from vbi_bayes.likelihood.whitened import WhitenedLikelihood
from vbi_bayes.noise.discrepancy import DISCREPANCY_KERNELS, DiscrepancyKalmanModel
from vbi_bayes.noise.kalman import KalmanNoiseModel

__all__ = [
    "DEFAULT_LENGTHS",
    "DEFAULT_RATIOS",
    "DISCREPANCY",
    "DiscrepancyLikelihood",
]

#: What ``[inference] discrepancy`` and ``--discrepancy`` accept ("none": the likelihood as is).
DISCREPANCY = ("none", *DISCREPANCY_KERNELS)
#: Nodes of r = s_d / (sigma s_1): 1 .. 1e8, two per decade. Below 1 the discrepancy's step
#: from one grid point to the next is far below the noise's (invisible: the same as none);
#: 1e8 is beyond the largest mismatch of the model-error cases (docs/model-error.md).
DEFAULT_RATIOS = tuple(10.0 ** (k / 2) for k in range(17))
#: Nodes of l_d (m): 0.25 .. 16 m, doubling (from 25 grid steps of 1 cm to half the span).
DEFAULT_LENGTHS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0)
#: Nodes more than this many log units below the best at the reference are dropped.
KEEP_LOG = 30.0


class DiscrepancyLikelihood(WhitenedLikelihood):
    """The whitened likelihood of the bridge parameters with a Matern discrepancy on the
    residual, its amplitude and length scale marginalised over log-spaced nodes (module
    docstring). Bridge parameters only, at a constant speed, spring-only tyres."""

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
    ):
        """reference: the parameter set at which the nodes are pruned (default: the maximum of
        the full mixture, searched from the nominal parameters)."""
        if kernel not in DISCREPANCY_KERNELS:
            raise ConfigError(f"discrepancy: unknown {kernel!r} (valid: {', '.join(DISCREPANCY)})")
        super().__init__(problem, sigma)
        if problem.space.vehicle_names or self.varying:
            raise ConfigError(
                "discrepancy: for bridge parameters at a constant speed with spring-only tyres "
                "(vehicle parameters free, a varying speed or a damped tyre: not yet)"
            )
        if not (min(ratios) > 0 and min(lengths) > 0):
            raise ConfigError("discrepancy: nodes of disc_ratio and disc_length must be > 0")
        self.discrepancy = kernel
        pts = problem.bridge_points
        self._window = (int(pts[0]), int(pts[-1]) + 1)
        self._fixed = problem.residual(problem.space.nominal()[None, :])[0]
        noise = KalmanNoiseModel(problem, problem.vehicle)
        #: s_1: the residual noise's steady one-step innovation sd per unit sigma (m per m/s^2)
        self.unit_sd = float(np.sqrt(noise.s[-1]))
        self.ratios, self.lengths = tuple(map(float, ratios)), tuple(map(float, lengths))
        self.nodes = np.array([(r, ln) for r in ratios for ln in lengths], dtype=float)
        self._log_prior = -np.log(len(self.nodes))
        self._models: dict[int, DiscrepancyKalmanModel] = {}
        self.kept = np.arange(len(self.nodes))
        self.reference = self._search() if reference is None else np.asarray(reference, float)
        if reference is not None:
            self._prune(self.reference, self.kept)
        ll = self.node_loglik(self.reference[None, :])[0]
        if not np.any(np.isfinite(ll)):
            raise DataError("discrepancy: the likelihood is not finite at the reference")
        keep = ll >= np.max(ll) - KEEP_LOG
        self.kept = self.kept[keep]
        self.reference_weights = np.exp(ll[keep] - logsumexp(ll[keep]))
        for j in set(self._models) - set(self.kept.tolist()):
            del self._models[j]  # free the filters of dropped nodes

    def _model(self, j: int) -> DiscrepancyKalmanModel:
        """Node j's filter, built and conditioned on the fixed part of the grid once."""
        if j not in self._models:
            r, length = self.nodes[j]
            model = DiscrepancyKalmanModel(
                self.problem, self.problem.vehicle, self.discrepancy, r * self.unit_sd, length
            )
            model.condition_on(self._fixed, *self._window)
            self._models[j] = model
        return self._models[j]

    def _residual(self, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The residual up to the end of the bridge stretch (n_sets, g1), what the
        conditioned filters read (their columns before g0 are not read), with non-finite
        rows (non-physical sets) zeroed, and which rows those were."""
        g0, g1 = self._window
        stretch = self._stretch(params)
        bad = ~np.all(np.isfinite(stretch), axis=1)
        e = np.zeros((stretch.shape[0], g1))
        e[:, g0:] = np.where(bad[:, None], 0.0, stretch)
        return e, bad

    def _split_sigma(self, theta: np.ndarray):
        theta = np.atleast_2d(np.asarray(theta, dtype=float))
        if self.sigma == "sample":
            return theta[:, :-1], theta[:, -1]
        return theta, self.sigma

    def node_loglik(self, theta: np.ndarray) -> np.ndarray:
        """log L_j(theta) of every kept node j, (n_sets, n_kept), the prior weights left out;
        theta with the sigma column when sigma is sampled."""
        params, sigma = self._split_sigma(theta)
        e, bad = self._residual(params)
        n = self._nominal.n
        out = np.empty((params.shape[0], self.kept.size))
        with np.errstate(divide="ignore", invalid="ignore"):
            for i, j in enumerate(self.kept):
                model = self._model(int(j))
                Q = model.mahalanobis(e)
                Q[bad] = np.inf
                if sigma is None:
                    ll = -0.5 * n * np.log(Q) - 0.5 * model.logdet
                else:
                    s = np.asarray(sigma, dtype=float)
                    ll = -0.5 * Q / s**2 - n * np.log(s) - 0.5 * model.logdet
                out[:, i] = ll - 0.5 * n * np.log(2 * np.pi)
        return np.where(np.isfinite(out), out, -np.inf)

    def __call__(self, theta: np.ndarray) -> np.ndarray:
        """log sum_j w_j L_j(theta) over the kept nodes (module docstring)."""
        ll = self.node_loglik(theta)
        with np.errstate(invalid="ignore"):
            out = logsumexp(ll, axis=1) + self._log_prior
        return np.where(np.isfinite(out), out, -np.inf)

    def terms(self, theta):
        raise NotImplementedError("the discrepancy's nodes have each their own log-determinant")

    def _neighbours(self, nodes: np.ndarray) -> np.ndarray:
        """These nodes and their neighbours on the (ratio, length) grid (3 x 3 blocks)."""
        shape = (len(self.ratios), len(self.lengths))
        i, k = np.unravel_index(nodes, shape)
        di, dk = np.meshgrid([-1, 0, 1], [-1, 0, 1], indexing="ij")
        i = np.clip(i[:, None] + di.ravel(), 0, shape[0] - 1)
        k = np.clip(k[:, None] + dk.ravel(), 0, shape[1] - 1)
        return np.unique(np.ravel_multi_index((i.ravel(), k.ravel()), shape))

    def _prune(self, x: np.ndarray, candidates: np.ndarray) -> int:
        """Keep the candidates within KEEP_LOG of the best at x; return the best node."""
        self.kept = np.asarray(candidates)
        ll = self.node_loglik(x[None, :])[0]
        self.kept = self.kept[ll >= np.max(ll) - KEEP_LOG]
        return int(self.kept[np.argmax(ll[ll >= np.max(ll) - KEEP_LOG])])

    def _search(self) -> np.ndarray:
        """The maximum of the mixture over the free parameters (the reference of the
        pruning), without building every node's filter: every other node of the grid at the
        nominal parameters, the fine nodes around those within KEEP_LOG of the best, then
        Nelder-Mead over theta with the kept nodes, their neighbours added and pruned again
        there, until the best node stays (at most 3 rounds). Nodes never built are those
        whose coarse neighbours were all below exp(-KEEP_LOG) of the best."""
        if self.sigma == "sample":
            raise ConfigError("discrepancy with sigma = 'sample': give the reference parameters")
        x = self.problem.space.nominal()
        scale = 0.02 * np.where(x != 0.0, np.abs(x), 1.0)
        shape = (len(self.ratios), len(self.lengths))
        coarse = np.ravel_multi_index(
            np.meshgrid(np.arange(0, shape[0], 2), np.arange(0, shape[1], 2), indexing="ij"),
            shape,
        ).ravel()
        self._prune(x, coarse)
        best = self._prune(x, self._neighbours(self.kept))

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
            previous, best = best, self._prune(x, self._neighbours(self.kept))
            if best == previous:
                break
        return x

    def hyper_summary(self) -> dict[str, float]:
        """The kept nodes' posterior at the reference: its mean log10 disc_ratio, disc_length
        (m) and s_d (m, at the plug-in sigma of the best node when sigma is marginalised)."""
        w = self.reference_weights
        r, length = self.nodes[self.kept].T
        best = int(self.kept[np.argmax(w)])
        params, sigma = self._split_sigma(self.reference[None, :])
        if sigma is None:
            model = self._model(best)
            sigma = float(np.sqrt(model.mahalanobis(self._residual(params)[0])[0] / model.n))
        sd = float(np.ravel(sigma)[0])
        return {
            "log10_disc_ratio": float(w @ np.log10(r)),
            "disc_length": float(np.exp(w @ np.log(length))),
            "disc_sd_m": float(np.exp(w @ np.log(r))) * self.unit_sd * sd,
            "nodes_kept": int(self.kept.size),
        }

    def describe(self) -> str:
        h = self.hyper_summary()
        s = "marginalised (Jeffreys)" if self.sigma is None else str(self.sigma)
        return (
            f"whitened + discrepancy {self.discrepancy} (sigma: {s} m/s^2; disc_ratio ~ "
            f"10^{h['log10_disc_ratio']:.2f}, disc_length ~ {h['disc_length']:.3g} m, s_d ~ "
            f"{h['disc_sd_m']:.3g} m; {h['nodes_kept']} of {len(self.nodes)} nodes kept)"
        )
