"""Point estimates of free parameters: minimise the objective J of an `InverseProblem`.

`fit(problem, names, method=...)` estimates any subset of the problem's free parameters (the
others are held at `base`, default 1.0) within `bounds` (default 0.5..1.5 for every fitted
parameter). Methods:

``"secant-paper"``
    The paper's iteration (docs/model.md section 11), 1-D only. It is a secant search for a *root*
    of J, started from `x0` and `x1`. Such a root exists only for noise-free data
    (J_min = 0 at the truth; J ~ a (h - h*)^2 there, a double root, so the secant converges
    linearly, by about 0.62 per step). With noise J_min > 0 and there is no root: the
    iteration stalls or wanders and the result says it did not converge. ``form="standard"``
    (default) is the usual secant step h_{k+1} = h_k - J_k (h_k - h_{k-1}) / (J_k - J_{k-1});
    ``form="printed"`` is the update exactly as printed in the paper, with J_{k-1} in front.
    The printed form does not converge even on J = (h - 1)^2: its iterates settle on a cycle
    around the minimum (it equals the usual step plus h_k - h_{k-1}); it is kept to show that.
``"secant"``
    A secant search for the root of dJ/dh (central differences, the three sets in one batch),
    1-D. A minimiser: works with noise. Where the secant slope of dJ/dh is negative (the step
    would climb towards a maximum of J) it steps downhill instead, by twice the last step; a
    step that raises J is halved until it does not (so it stays in the basin it started in).
``"local"``
    `scipy.optimize.minimize` with bounds: ``optimizer`` "L-BFGS-B" (default; the gradient by
    central differences, all 2 n + 1 sets in one batch), "Powell" or "Nelder-Mead". J is scaled
    by its value at the start (``transform="scale"``, so that scipy's absolute tolerances mean
    something at J ~ 1e-10 m^2) or replaced by log J (``transform="log"``).
``"global"``
    `scipy.optimize.differential_evolution`, vectorised (a whole population per batch), then
    polished with "local" (``polish=True``).
``"pso"``
    A particle swarm (constriction coefficients of Clerc and Kennedy, as in Murakami's VBI
    work), vectorised over the particles, then polished with "local".

Every method is deterministic for a given `seed`. `FitResult.evaluations` counts parameter
sets evaluated (rows of the batches), the polish and finite differences included.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.optimize

from vbi_bayes.errors import ConfigError
from vbi_bayes.identify.parameters import own_unit_range
from vbi_bayes.identify.sensor_map import sensor_objective

__all__ = ["DEFAULT_BOUNDS", "METHODS", "FitResult", "fit"]

METHODS = ("secant-paper", "secant", "local", "global", "pso")
#: Default bounds of every fitted multiplier.
DEFAULT_BOUNDS = (0.5, 1.5)
#: A minimiser's result counts as converged when no point this far (times the bounds' width)
#: along a coordinate has a lower J.
VERIFY_STEP = 1e-5
#: Step halvings of the "secant" method's descent safeguard.
MAX_BACKTRACK = 30

_OPTIONS: dict[str, dict[str, Any]] = {
    "secant-paper": {"x1": None, "form": "standard", "max_iter": 100, "xtol": 1e-10,
                     "ftol": 1e-16},
    "secant": {"x1": None, "step": 1e-5, "max_iter": 50, "xtol": 1e-9},
    "local": {"optimizer": "L-BFGS-B", "transform": "scale", "step": 1e-6, "max_iter": 500,
              "ftol": 1e-15, "gtol": 1e-10, "xtol": 1e-10},
    "global": {"popsize": 15, "max_iter": 100, "tol": 1e-3, "mutation": (0.5, 1.0),
               "recombination": 0.7, "init": "latinhypercube", "polish": True},
    "pso": {"n_particles": 32, "max_iter": 200, "inertia": 0.7298, "c1": 1.49618,
            "c2": 1.49618, "v_max": 0.2, "xtol": 1e-3, "patience": 40, "polish": True},
}  # fmt: skip
_LOCAL_OPTIMIZERS = ("L-BFGS-B", "Powell", "Nelder-Mead")


@dataclass(frozen=True)
class FitResult:
    """The outcome of `fit`.

    names: the fitted parameters; estimate: their multipliers (n,); objective: J there (m^2);
    evaluations: parameter sets evaluated; method; converged: "secant-paper": J reached a
    root; every other method: the estimate is a local minimum at the scale VERIFY_STEP (checked
    by evaluating its neighbours; for "global" and "pso" after the polish, without one the swarm
    or population criterion); history: (n_records, n + 1), per iteration the iterate (secant,
    local) or the best so far (global, pso) and its J in the last column; message: what
    stopped it; bounds (n, 2); base: every free parameter's value at the estimate (the unfitted
    ones at their base).
    """

    names: tuple[str, ...]
    estimate: np.ndarray
    objective: float
    evaluations: int
    method: str
    converged: bool
    history: np.ndarray
    message: str = ""
    bounds: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    base: dict[str, float] = field(default_factory=dict)

    def as_mapping(self) -> dict[str, float]:
        """{name: estimate}."""
        return {n: float(v) for n, v in zip(self.names, self.estimate, strict=True)}

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready summary (history as lists)."""
        return {
            "method": self.method,
            "names": list(self.names),
            "estimate": self.as_mapping(),
            "objective": _json_float(self.objective),
            "evaluations": int(self.evaluations),
            "converged": bool(self.converged),
            "message": self.message,
            "bounds": {
                n: [float(lo), float(hi)]
                for n, (lo, hi) in zip(self.names, self.bounds, strict=True)
            },  # fmt: skip
            "parameters": dict(self.base),
            "history": [[_json_float(v) for v in row] for row in self.history],
        }


def _json_float(value: float) -> float | None:
    """A float for JSON: None for NaN and inf (which JSON lacks)."""
    value = float(value)
    return value if math.isfinite(value) else None


# --------------------------------------------------------------------------- plumbing


class _Objective:
    """J over the fitted coordinates: counts the parameter sets, keeps the best one seen."""

    def __init__(self, problem, full_base: np.ndarray, index: np.ndarray):
        self.problem = problem
        self.full_base = full_base
        self.index = index
        self.evaluations = 0
        self.best_x: np.ndarray | None = None
        self.best_J = math.inf

    def __call__(self, X: np.ndarray) -> np.ndarray:
        X = np.atleast_2d(np.asarray(X, dtype=float))
        theta = np.tile(self.full_base, (X.shape[0], 1))
        theta[:, self.index] = X
        J = np.asarray(self.problem(theta), dtype=float)
        J = np.where(np.isnan(J), np.inf, J)
        self.evaluations += X.shape[0]
        i = int(np.argmin(J))
        if J[i] < self.best_J:
            self.best_J, self.best_x = float(J[i]), X[i].copy()
        return J

    def one(self, x: np.ndarray | float) -> float:
        return float(self(np.atleast_1d(np.asarray(x, dtype=float))[None, :])[0])


def _resolve(problem, names: Sequence[str] | str | None) -> np.ndarray:
    free = tuple(problem.space.names)
    if names is None:
        return np.arange(len(free))
    if isinstance(names, str):
        names = [names]
    out = []
    for n in names:
        if n not in free:
            raise ConfigError(
                f"cannot fit '{n}': not a free parameter of this problem (free: {', '.join(free)})"
            )
        out.append(free.index(n))
    if len(set(out)) != len(out):
        raise ConfigError(f"parameters listed twice: {', '.join(names)}")
    if not out:
        raise ConfigError("no parameters to fit")
    return np.asarray(out)


def _bounds(names: Sequence[str], bounds, defaults: Mapping[str, tuple] | None = None):
    """(n, 2) bounds; `defaults`: a name's own default pair (a parameter in its own unit)."""
    n = len(names)
    own = dict(defaults or {})
    if bounds is None:
        b = np.array([own.get(k, DEFAULT_BOUNDS) for k in names], dtype=float)
    elif isinstance(bounds, Mapping):
        unknown = [k for k in bounds if k not in names]
        if unknown:
            raise ConfigError(
                f"bounds given for {', '.join(unknown)}, which are not fitted ({', '.join(names)})"
            )
        b = np.array([bounds.get(k, own.get(k, DEFAULT_BOUNDS)) for k in names], dtype=float)
    else:
        b = np.asarray(bounds, dtype=float)
        if b.shape == (2,):
            b = np.tile(b, (n, 1))
    if b.shape != (n, 2):
        raise ConfigError(f"bounds must be one (low, high) pair per fitted parameter ({n})")
    for name, (lo, hi) in zip(names, b, strict=True):
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise ConfigError(f"bounds of {name} must be finite with low < high, got ({lo}, {hi})")
    return b


def _start(names: Sequence[str], x0, b: np.ndarray) -> np.ndarray:
    if x0 is None:
        return b.mean(axis=1)
    if isinstance(x0, Mapping):
        x = b.mean(axis=1)
        for k, v in x0.items():
            if k not in names:
                raise ConfigError(f"start value given for {k}, which is not fitted")
            x[list(names).index(k)] = float(v)
    else:
        x = np.atleast_1d(np.asarray(x0, dtype=float)).copy()
    if x.shape != (len(names),):
        raise ConfigError(f"x0 must have one value per fitted parameter ({len(names)})")
    bad = [n for n, v, (lo, hi) in zip(names, x, b, strict=True) if not lo <= v <= hi]
    if bad:
        raise ConfigError(f"start value(s) of {', '.join(bad)} outside the bounds")
    return x


def _options(method: str, given: Mapping[str, Any] | None) -> dict[str, Any]:
    opts = dict(_OPTIONS[method])
    for k, v in (given or {}).items():
        if k not in opts:
            raise ConfigError(f"unknown option '{k}' for method {method}; valid: {', '.join(opts)}")
        opts[k] = v
    return opts


def _is_local_minimum(f: _Objective, x: np.ndarray, J: float, b: np.ndarray) -> bool:
    """True if no neighbour x +- VERIFY_STEP * width along a coordinate (inside the bounds) is
    lower than J: the point is a minimum at that resolution (on a bound: a bound minimum)."""
    if not np.isfinite(J):
        return False
    n = x.size
    d = VERIFY_STEP * (b[:, 1] - b[:, 0])
    E = np.eye(n) * d
    cand = np.vstack([x + E, x - E])
    inside = np.all((cand >= b[:, 0]) & (cand <= b[:, 1]), axis=1)
    if not inside.any():
        return True
    return bool(np.all(f(cand[inside]) >= J))


def _second_point(x0: float, lo: float, hi: float, x1: float | None) -> float:
    if x1 is not None:
        if not lo <= x1 <= hi or x1 == x0:
            raise ConfigError(f"x1 = {x1} must lie in [{lo}, {hi}] and differ from x0")
        return float(x1)
    step = 0.03 * (hi - lo)
    # Step towards the middle of the bounds, so that the second point is inside.
    return float(x0 + step if x0 <= 0.5 * (lo + hi) else x0 - step)


# --------------------------------------------------------------------------- methods


def _secant_root(f: _Objective, x0: float, lo: float, hi: float, o: dict) -> tuple:
    """The paper's secant search for a root of J."""
    form = o["form"]
    if form not in ("standard", "printed"):
        raise ConfigError(f"secant-paper form must be 'standard' or 'printed', got {form!r}")
    h = [x0, _second_point(x0, lo, hi, o["x1"])]
    J = [f.one(h[0]), f.one(h[1])]
    hist = [[h[0], J[0]], [h[1], J[1]]]
    J_ref = max(J[0], J[1])
    converged, msg = False, f"stopped after {o['max_iter']} iterations"
    for _ in range(int(o["max_iter"])):
        (ha, hb), (Ja, Jb) = h[-2:], J[-2:]
        if Jb <= o["ftol"] * J_ref:
            converged, msg = True, "J reached zero (a root: noise-free data)"
            break
        if Jb == Ja or not (np.isfinite(Ja) and np.isfinite(Jb)):
            msg = "secant undefined: J_k = J_{k-1} (or not finite)"
            break
        lead = Jb if form == "standard" else Ja
        hc = float(np.clip(hb - lead * (hb - ha) / (Jb - Ja), lo, hi))
        Jc = f.one(hc)
        h.append(hc)
        J.append(Jc)
        hist.append([hc, Jc])
        if abs(hc - hb) < o["xtol"]:
            root = Jc <= max(o["ftol"], 1e-12) * J_ref
            converged = bool(root)
            msg = ("step below xtol at a root of J" if root else
                   "step below xtol but J > 0: no root of J found (noisy data? the printed "
                   "form?); use method 'secant'")  # fmt: skip
            break
    # Not converged: the lowest point seen (the printed form's iterates circle the minimum).
    k = len(h) - 1 if converged else int(np.argmin(J))
    return np.array([h[k]]), J[k], converged, msg, np.array(hist)


def _secant_gradient(f: _Objective, x0: float, lo: float, hi: float, o: dict) -> tuple:
    """Secant search for a root of dJ/dh, the derivative by central differences."""
    d = float(o["step"]) * (hi - lo)

    def grad(h: float) -> tuple[float, float]:
        # One batch: J(h - d), J(h), J(h + d) (one-sided inside the bounds).
        a, b = max(h - d, lo), min(h + d, hi)
        Jm, J0, Jp = f(np.array([[a], [h], [b]]))
        return (Jp - Jm) / (b - a), J0

    h = [x0, _second_point(x0, lo, hi, o["x1"])]
    g0, J0 = grad(h[0])
    g1, J1 = grad(h[1])
    g, J = [g0, g1], [J0, J1]
    hist = [[h[0], J0], [h[1], J1]]
    converged, msg = False, f"stopped after {o['max_iter']} iterations"
    for _ in range(int(o["max_iter"])):
        (ha, hb), (ga, gb) = h[-2:], g[-2:]
        if gb == ga or not (np.isfinite(ga) and np.isfinite(gb)):
            msg = "secant undefined: equal or non-finite derivatives"
            converged = gb == 0.0
            break
        curvature = (gb - ga) / (hb - ha)
        if curvature > 0:
            hc = hb - gb / curvature
        else:  # the secant would climb towards a maximum: go downhill, doubling the step
            hc = hb - np.sign(gb) * 2.0 * abs(hb - ha)
        hc = float(np.clip(hc, lo, hi))
        gc, Jc = grad(hc)
        # Descent safeguard: halve a step that raises J (it jumped over into another basin).
        for _ in range(MAX_BACKTRACK):
            if Jc <= J[-1] or abs(hc - hb) < o["xtol"] * (hi - lo):
                break
            hc = 0.5 * (hb + hc)
            gc, Jc = grad(hc)
        h.append(hc)
        g.append(gc)
        J.append(Jc)
        hist.append([hc, Jc])
        if abs(hc - hb) < o["xtol"] * (hi - lo):
            converged, msg = True, "step below xtol (dJ/dh = 0)"
            break
        if hc in (lo, hi) and hb == hc:
            converged, msg = True, "at a bound"
            break
    # The secant may end on a maximum (dJ/dh = 0 there too): return the lowest point seen and
    # check that it is a minimum.
    k = int(np.argmin(J))
    x = np.array([h[k]])
    if converged and not _is_local_minimum(f, x, J[k], np.array([[lo, hi]])):
        converged, msg = False, msg + "; but not at a local minimum (a maximum?)"
    return x, J[k], converged, msg, np.array(hist)


def _local(f: _Objective, x0: np.ndarray, b: np.ndarray, o: dict) -> tuple:
    optimizer, transform = o["optimizer"], o["transform"]
    if optimizer not in _LOCAL_OPTIMIZERS:
        raise ConfigError(
            f"unknown local optimizer {optimizer!r}; valid: {', '.join(_LOCAL_OPTIMIZERS)}"
        )
    if transform not in ("scale", "log"):
        raise ConfigError(f"transform must be 'scale' or 'log', got {transform!r}")
    J_start = f.one(x0)
    scale = J_start if np.isfinite(J_start) and J_start > 0 else 1.0
    tiny = 1e-300

    def t(J: np.ndarray) -> np.ndarray:
        return J / scale if transform == "scale" else np.log(np.maximum(J / scale, tiny))

    def dt(J: float, dJ: np.ndarray) -> np.ndarray:
        return dJ / scale if transform == "scale" else dJ / max(J, tiny * scale)

    hist = [[*x0, J_start]]
    n = x0.size
    lo, hi = b[:, 0], b[:, 1]
    h = float(o["step"]) * (hi - lo)
    seen: dict[tuple[float, ...], float] = {}  # J at the points scipy asked for

    def fun_grad(x: np.ndarray) -> tuple[float, np.ndarray]:
        x = np.clip(x, lo, hi)
        E = np.eye(n) * h
        plus, minus = np.minimum(x + E, hi), np.maximum(x - E, lo)
        J = f(np.vstack([x[None, :], plus, minus]))
        seen[tuple(x)] = float(J[0])
        if not np.isfinite(J[0]):
            return math.inf, np.zeros(n)
        dJ = (J[1 : n + 1] - J[n + 1 :]) / (plus - minus).diagonal()
        return float(t(J[:1])[0]), dt(float(J[0]), np.where(np.isfinite(dJ), dJ, 0.0))

    def fun(x: np.ndarray) -> float:
        x = np.clip(x, lo, hi)
        J = f.one(x)
        seen[tuple(x)] = J
        return float(t(np.array([J]))[0]) if np.isfinite(J) else math.inf

    def record(x: np.ndarray) -> None:
        xk = np.clip(np.asarray(x, dtype=float), lo, hi)
        hist.append([*xk, seen.get(tuple(xk), math.nan)])

    maxiter = int(o["max_iter"])
    if optimizer == "L-BFGS-B":
        res = scipy.optimize.minimize(
            fun_grad, x0, jac=True, method="L-BFGS-B", bounds=b, callback=record,
            options={"maxiter": maxiter, "ftol": o["ftol"], "gtol": o["gtol"]},
        )  # fmt: skip
    elif optimizer == "Powell":
        res = scipy.optimize.minimize(
            fun, x0, method="Powell", bounds=b, callback=record,
            options={"maxiter": maxiter, "xtol": o["xtol"], "ftol": o["ftol"]},
        )  # fmt: skip
    else:
        res = scipy.optimize.minimize(
            fun, x0, method="Nelder-Mead", bounds=b, callback=record,
            options={"maxiter": maxiter, "xatol": o["xtol"], "fatol": o["ftol"],
                     "initial_simplex": _simplex(x0, b)},
        )  # fmt: skip
    x = np.clip(np.asarray(res.x, dtype=float), lo, hi)
    J = seen[tuple(x)] if tuple(x) in seen else f.one(x)
    if f.best_J < J:  # the best set seen (a line-search trial may beat the last iterate)
        x, J = f.best_x.copy(), f.best_J
    hist.append([*x, J])
    converged = _is_local_minimum(f, x, J, b)
    msg = f"{optimizer}: {res.message}" + ("" if converged else "; not at a local minimum")
    return x, J, converged, msg, np.array(hist)


def _simplex(x0: np.ndarray, b: np.ndarray) -> np.ndarray:
    """A Nelder-Mead start simplex of 10 % of the bounds' width, inside the bounds."""
    n = x0.size
    s = np.tile(x0, (n + 1, 1))
    for i in range(n):
        step = 0.1 * (b[i, 1] - b[i, 0])
        s[i + 1, i] = x0[i] + step if x0[i] + step <= b[i, 1] else x0[i] - step
    return s


def _polish(f: _Objective, x: np.ndarray, b: np.ndarray) -> tuple:
    return _local(f, x, b, _options("local", None))


def _global(f: _Objective, x0: np.ndarray | None, b: np.ndarray, o: dict, seed) -> tuple:
    hist = []

    def func(X: np.ndarray) -> np.ndarray:  # X: (n, S) from scipy
        return f(np.asarray(X).T)

    def callback(intermediate_result) -> None:
        hist.append([*np.asarray(intermediate_result.x, dtype=float),
                     float(intermediate_result.fun)])  # fmt: skip

    res = scipy.optimize.differential_evolution(
        func, b, strategy="best1bin", maxiter=int(o["max_iter"]), popsize=int(o["popsize"]),
        tol=float(o["tol"]), atol=0.0, mutation=o["mutation"],
        recombination=float(o["recombination"]), rng=np.random.default_rng(seed),
        callback=callback, polish=False, init=o["init"], updating="deferred",
        vectorized=True, x0=x0,
    )  # fmt: skip
    x, J = np.asarray(res.x, dtype=float), float(res.fun)
    hist.append([*x, J])
    converged, msg = bool(res.success), f"differential evolution: {res.message}"
    return x, J, converged, msg, np.array(hist)


def _pso(f: _Objective, b: np.ndarray, o: dict, seed) -> tuple:
    rng = np.random.default_rng(seed)
    n, k = int(o["n_particles"]), b.shape[0]
    if n < 2:
        raise ConfigError("pso needs at least 2 particles")
    lo, hi = b[:, 0], b[:, 1]
    width = hi - lo
    v_max = float(o["v_max"]) * width
    w, c1, c2 = float(o["inertia"]), float(o["c1"]), float(o["c2"])
    # Latin-hypercube start: each coordinate's n strata used once.
    strata = np.stack([rng.permutation(n) for _ in range(k)], axis=1)
    X = lo + width * (strata + rng.random((n, k))) / n
    V = (2.0 * rng.random((n, k)) - 1.0) * v_max
    fX = f(X)
    P, fP = X.copy(), fX.copy()
    g = int(np.argmin(fP))
    hist = [[*P[g], fP[g]]]
    stall, converged = 0, False
    msg = f"stopped after {o['max_iter']} iterations"
    for _ in range(int(o["max_iter"])):
        r1, r2 = rng.random((n, k)), rng.random((n, k))
        V = w * V + c1 * r1 * (P - X) + c2 * r2 * (P[g] - X)
        V = np.clip(V, -v_max, v_max)
        X = X + V
        out = (X < lo) | (X > hi)
        X = np.clip(X, lo, hi)
        V[out] = 0.0  # absorbing walls
        fX = f(X)
        better = fX < fP
        P[better], fP[better] = X[better], fX[better]
        g_new = int(np.argmin(fP))
        stall = stall + 1 if not fP[g_new] < hist[-1][-1] else 0
        g = g_new
        hist.append([*P[g], fP[g]])
        spread = np.max(np.abs(P - P[g]) / width)
        if spread < float(o["xtol"]):
            converged, msg = True, f"swarm collapsed (personal bests within xtol = {o['xtol']})"
            break
        if stall >= int(o["patience"]):
            converged, msg = True, f"best unchanged for {o['patience']} iterations"
            break
    return P[g].copy(), float(fP[g]), converged, "pso: " + msg, np.array(hist)


# --------------------------------------------------------------------------- entry point


def fit(
    problem,
    names: Sequence[str] | str | None = None,
    *,
    method: str = "local",
    bounds: Mapping[str, tuple[float, float]] | Sequence | None = None,
    x0: Mapping[str, float] | Sequence[float] | float | None = None,
    base: Mapping[str, float] | None = None,
    seed: int | None = 0,
    options: Mapping[str, Any] | None = None,
    objective: Callable[[np.ndarray], np.ndarray] | None = None,
) -> FitResult:
    """Estimate `names` (default: all free parameters of `problem`) by minimising J.

    method: one of METHODS (see the module docstring); bounds: {name: (low, high)}, a list of
    pairs, or one pair for all (default DEFAULT_BOUNDS); x0: start (secant, local; default the
    middle of the bounds; the global methods ignore it except "global", which puts it into its
    first population); base: values of the free parameters that are not fitted (default the
    nominal: 1.0, 0 for one in its own unit; its bounds then default to its unit's range);
    seed: the random seed of "global" and "pso"; options: method-specific settings (an unknown
    key is a ConfigError listing the valid ones); objective: replaces `problem` as the
    function of the full batch (n_sets, n_free) -> J (for tests and wrappers).
    """
    if method not in METHODS:
        raise ConfigError(f"unknown fit method {method!r}; valid: {', '.join(METHODS)}")
    free = tuple(problem.space.names)
    index = _resolve(problem, names)
    fit_names = tuple(free[i] for i in index)
    # A parameter free in its own unit (nominal 0) starts there, its bounds its unit's range.
    own_unit = getattr(problem.space, "own_unit", (False,) * len(free))
    full = np.where(own_unit, 0.0, 1.0)
    for k, v in (base or {}).items():
        if k not in free:
            raise ConfigError(f"base value for '{k}', not a free parameter ({', '.join(free)})")
        full[free.index(k)] = float(v)
    own = {n: own_unit_range(n) for n, o in zip(free, own_unit, strict=True) if o}
    b = _bounds(fit_names, bounds, own)
    opts = _options(method, options)
    if method in ("secant-paper", "secant") and len(fit_names) != 1:
        raise ConfigError(
            f"method {method} fits one parameter; got {len(fit_names)} ({', '.join(fit_names)}); "
            "use 'local', 'global' or 'pso'"
        )
    # free gains or delay_body: J from the affine map (no map per set; `sensor_map`)
    f = _Objective(objective or sensor_objective(problem) or problem, full, index)
    if method == "secant-paper":
        x, J, conv, msg, hist = _secant_root(f, float(_start(fit_names, x0, b)[0]), *b[0], opts)
    elif method == "secant":
        x, J, conv, msg, hist = _secant_gradient(f, float(_start(fit_names, x0, b)[0]), *b[0], opts)
    elif method == "local":
        x, J, conv, msg, hist = _local(f, _start(fit_names, x0, b), b, opts)
    else:
        if method == "global":
            start = None if x0 is None else _start(fit_names, x0, b)
            x, J, conv, msg, hist = _global(f, start, b, opts, seed)
        else:
            x, J, conv, msg, hist = _pso(f, b, opts, seed)
        if opts["polish"]:
            xp, Jp, conv_p, msg_p, hist_p = _polish(f, x, b)
            if Jp <= J:
                x, J = xp, Jp
            conv = conv_p
            msg = f"{msg}; polish: {msg_p}"
            hist = np.vstack([hist, hist_p[1:]])
    full_at = full.copy()
    full_at[index] = x
    return FitResult(
        names=fit_names, estimate=np.asarray(x, dtype=float), objective=float(J),
        evaluations=int(f.evaluations), method=method, converged=bool(conv), history=hist,
        message=msg, bounds=b, base=dict(zip(free, map(float, full_at), strict=True)),
    )  # fmt: skip
