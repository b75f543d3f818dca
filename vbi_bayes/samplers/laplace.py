"""Local Gaussian (Laplace) approximations of a log density and grids along its axes.

Shared by the likelihood scan that finds modes (`modes`), the exact grid sampler
(`samplers.grid`) and the calibration study (`calibration`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.optimize

LogDensity = Callable[[np.ndarray], np.ndarray]
BATCH = 4096


def _stencil(x: np.ndarray, h: np.ndarray) -> np.ndarray:
    """The points of central differences at x: x, x +- h_i e_i, x +- h_i e_i +- h_j e_j (i < j)."""
    d = x.size
    E = np.diag(h)
    rows = [x]
    for i in range(d):
        rows += [x + E[i], x - E[i]]
    for i in range(d):
        for j in range(i + 1, d):
            rows += [x + E[i] + E[j], x + E[i] - E[j], x - E[i] + E[j], x - E[i] - E[j]]
    return np.array(rows)


def derivatives(
    f: Callable[[np.ndarray], np.ndarray], x: np.ndarray, h: np.ndarray
) -> tuple[float, np.ndarray, np.ndarray]:
    """Value, central-difference gradient and Hessian of a batched function f ((n, d) -> (n,))
    at x, from one batch of 2 d^2 + 1 points (so that the lanes of a batched likelihood are
    shared instead of 2 d^2 + 1 single calls)."""
    d = x.size
    v = np.asarray(f(_stencil(x, h)), float)
    f0 = float(v[0])
    plus, minus = v[1 : 2 * d + 1 : 2], v[2 : 2 * d + 1 : 2]
    g = (plus - minus) / (2 * h)
    H = np.diag((plus - 2 * f0 + minus) / h**2)
    k = 2 * d + 1
    for i in range(d):
        for j in range(i + 1, d):
            pp, pm, mp, mm = v[k : k + 4]
            H[i, j] = H[j, i] = (pp - pm - mp + mm) / (4 * h[i] * h[j])
            k += 4
    return f0, g, H


def batched(log_density: LogDensity, X: np.ndarray) -> np.ndarray:
    """log_density over the rows of X in batches of BATCH rows."""
    return np.concatenate([log_density(X[i : i + BATCH]) for i in range(0, len(X), BATCH)])


@dataclass(frozen=True)
class Laplace:
    """A local maximum `location` of a log density, its value and the Gaussian fit there:
    covariance = inverse Hessian of -log p; axes: its principal axes scaled to one sd."""

    location: np.ndarray
    log_density: float
    covariance: np.ndarray
    axes: np.ndarray

    @property
    def log_mass(self) -> float:
        """log of the Gaussian approximation's mass: log p + log sqrt(det(2 pi cov))."""
        sign, logdet = np.linalg.slogdet(2 * np.pi * self.covariance)
        return float(self.log_density + 0.5 * logdet)


#: Newton's stopping rule: the predicted maximum is within this many local sd (the square root
#: of the Newton decrement); the roundoff regime, where no step gains, is accepted below ROUNDOFF.
NEWTON_SD = 1e-5
ROUNDOFF_SD = 1e-3
NEWTON_ITERATIONS = 40
#: The line search's trial fractions of the Newton step: 1, 1/2, ..., 1/2048.
NEWTON_ALPHAS = 0.5 ** np.arange(12)
#: Where Newton stops unconverged (a Hessian not positive definite, no step that gains), its
#: difference steps grow by this factor, at most NEWTON_STEP_RETRIES times, before it gives up:
#: a log density of millions of nats (a campaign of 200 passes: 6.4e6) carries a roundoff
#: noise of about 1e-6 nats, which swamps the 2e-7 nats that steps of 1e-5 see of its
#: curvature at an sd of 0.015; steps of 1e-4 see 100 times more.
NEWTON_STEP_GROWTH = 10.0
NEWTON_STEP_RETRIES = 3
#: Nelder-Mead's tolerance on the value: this fraction of |log density| at least (its roundoff
#: noise, about 1.5e-13 of it at 100-200 passes; an absolute 1e-7 is never met there).
NELDER_MEAD_RELATIVE_FATOL = 1e-12


def _half_room(x: np.ndarray, bounds) -> np.ndarray:
    """Half the distance from x to the nearer bound, per parameter (inf without bounds): the
    largest difference step whose stencil stays inside the support."""
    if bounds is None:
        return np.full(x.size, np.inf)
    return 0.5 * np.minimum(x - bounds[0], bounds[1] - x)


def _steps(x: np.ndarray, growth: float = 1.0, bounds=None) -> np.ndarray:
    """Finite-difference steps: 1e-5, relative beyond |x| = 1 (parameters are multipliers),
    times `growth` (roundoff, `NEWTON_STEP_GROWTH`), a grown step at most half the distance
    to a bound (a stencil point outside the support is 1e300: its differences overflow)."""
    h = np.full(x.size, 1e-5) * np.maximum(1.0, np.abs(x))
    if growth == 1.0:
        return h
    return np.maximum(np.minimum(growth * h, _half_room(x, bounds)), h)


def _hessian(neg, x: np.ndarray, bounds) -> tuple[float, np.ndarray]:
    """(value, Hessian) of `neg` at x by differences of 1e-5 (`_steps`), the steps grown as
    Newton's (`NEWTON_STEP_GROWTH`, at most NEWTON_STEP_RETRIES times) while the Hessian is not
    positive definite: roundoff, not a saddle, at a campaign's millions of nats."""
    for retry in range(NEWTON_STEP_RETRIES + 1):
        with np.errstate(over="ignore", invalid="ignore"):  # 1e300 outside the support
            f0, _, H = derivatives(neg, x, _steps(x, NEWTON_STEP_GROWTH**retry, bounds))
        if not np.all(np.isfinite(H)) or np.all(np.linalg.eigvalsh(0.5 * (H + H.T)) > 0):
            break
    return f0, H


def _newton_step(
    neg: Callable[[np.ndarray], np.ndarray],
    x: np.ndarray,
    f0: float,
    g: np.ndarray,
    H: np.ndarray,
    box: tuple[np.ndarray, np.ndarray],
) -> tuple[np.ndarray, str]:
    """One Newton step from x (value f0, gradient g, Hessian H) with a backtracking line
    search in the box (lo, hi), one batch of line-search points: (the point reached, "moved"),
    or x with "converged", "stuck" (every trial step leaves the box) or "retry" (the Hessian
    is not positive definite, or no step gains above roundoff: perhaps the differences'
    roundoff, which larger steps overcome)."""
    w, V = np.linalg.eigh(0.5 * (H + H.T))
    if not np.all(w > 0):
        return x, "retry"
    step = -(V @ ((V.T @ g) / w))
    decrement = float(-g @ step)  # g' H^-1 g: squared length of the step in local sd
    if np.sqrt(max(decrement, 0.0)) < NEWTON_SD:
        return x, "converged"
    trial = x + NEWTON_ALPHAS[:, None] * step
    inside = np.all((trial >= box[0]) & (trial <= box[1]), axis=1)
    if not inside.any():
        return x, "stuck"
    values = np.full(NEWTON_ALPHAS.size, np.inf)
    values[inside] = neg(trial[inside])
    gains = values <= f0 - 1e-4 * NEWTON_ALPHAS * decrement  # Armijo
    if gains.any():
        return trial[int(np.argmax(gains))], "moved"
    return x, "converged" if np.sqrt(decrement) < ROUNDOFF_SD else "retry"


def _newton(
    neg: Callable[[np.ndarray], np.ndarray],
    x: np.ndarray,
    bounds: tuple[np.ndarray, np.ndarray] | None,
) -> tuple[np.ndarray, bool]:
    """Minimise `neg` (batched) by Newton steps with a backtracking line search
    (`_newton_step`), each iteration one batch of derivative points and one of line-search
    points. Returns (the point reached, whether it converged); it stops unconverged where the
    Hessian is not positive definite or no step gains (after NEWTON_STEP_RETRIES growths of
    the difference steps), a value is not finite, or every trial step leaves the box."""
    box = (np.full(x.size, -np.inf), np.full(x.size, np.inf)) if bounds is None else bounds
    retries = 0
    for _ in range(NEWTON_ITERATIONS):
        with np.errstate(over="ignore", invalid="ignore"):  # 1e300 outside the support
            f0, g, H = derivatives(neg, x, _steps(x, NEWTON_STEP_GROWTH**retries, bounds))
        if f0 >= 1e300 or not (np.all(np.isfinite(g)) and np.all(np.isfinite(H))):
            return x, False
        x, outcome = _newton_step(neg, x, f0, g, H, box)
        if outcome == "retry" and retries < NEWTON_STEP_RETRIES:  # perhaps roundoff
            retries += 1  # larger difference steps next iteration
        elif outcome != "moved":
            return x, outcome == "converged"
    return x, False


def _negated(log_density: LogDensity) -> Callable[[np.ndarray], np.ndarray]:
    """-log_density for a batch, 1e300 where it is not finite (outside the support)."""

    def neg(X: np.ndarray) -> np.ndarray:
        v = -np.asarray(log_density(np.atleast_2d(X)), float)
        return np.where(np.isfinite(v), v, 1e300)

    return neg


def ascend(
    log_density: LogDensity,
    start: np.ndarray,
    bounds: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """The local maximum near `start`: Newton steps on batched central differences
    (`_newton`: a few batches instead of hundreds of single evaluations), then Nelder-Mead
    from the point reached where they stop unconverged (far from a quadratic region, at a
    bound, a spike narrower than the difference steps)."""
    neg = _negated(log_density)
    x, converged = _newton(neg, np.asarray(start, float), bounds)
    if not converged:
        with np.errstate(over="ignore", invalid="ignore"):
            value = float(neg(x)[0])
        fatol = max(1e-7, NELDER_MEAD_RELATIVE_FATOL * abs(value)) if value < 1e300 else 1e-7
        x = scipy.optimize.minimize(
            lambda y: float(neg(y)[0]), x, method="Nelder-Mead",
            bounds=None if bounds is None else list(zip(*bounds, strict=True)),
            options={"xatol": 1e-9, "fatol": fatol, "maxiter": 4000},
        ).x  # fmt: skip
    return x


#: Scaled steps (`laplace_fit`): the difference steps of the Hessian are this fraction of each
#: parameter's conditional sd, found by iterating from the default steps, at most
#: SCALED_ITERATIONS times, until no step grows by more than SCALED_SETTLED.
SCALED_SD = 0.25
SCALED_ITERATIONS = 8
SCALED_SETTLED = 1.2


def _scaled_hessian(neg, x: np.ndarray, bounds) -> tuple[float, np.ndarray]:
    """(value, Hessian) of `neg` at x with steps a SCALED_SD fraction of each parameter's
    conditional sd 1 / sqrt(H_ii), iterated from the default steps (each at most half the
    distance to a bound). Where the density has a small jump or kink at x (the damage prior's
    slab ends at an intact multiplier of 1), steps of 1e-5 see the jump as an enormous
    curvature (0.006 nats over 1e-5: an sd 77 times too small); steps at the posterior's own
    scale see its width. For a smooth maximum it is one Hessian more."""
    h = _steps(x)
    room = _half_room(x, bounds)
    for _ in range(SCALED_ITERATIONS):
        with np.errstate(over="ignore", invalid="ignore"):  # 1e300 outside the support
            f0, _, H = derivatives(neg, x, h)
        diag = np.diag(H)
        if not (np.all(np.isfinite(H)) and np.all(diag > 0)):
            break
        grown = np.minimum(np.maximum(h, SCALED_SD / np.sqrt(diag)), np.maximum(room, h))
        if np.all(grown <= SCALED_SETTLED * h):
            break
        h = grown
    return f0, H


def _principal_hessian(
    neg, x: np.ndarray, H: np.ndarray, bounds
) -> tuple[float, np.ndarray] | None:
    """The Hessian of `neg` at x re-measured along the principal axes of an estimate H: steps
    a SCALED_SD fraction of each axis's sd (1 / sqrt(eigenvalue)), iterated until no step
    changes by more than SCALED_SETTLED (at most SCALED_ITERATIONS times); None where H is not
    positive definite.

    Coordinate differences cannot resolve a direction far flatter than the others: with the
    tyre dampings c_u1, c_u2 free the residual pins c_u1 - c_u2 (curvature ~2e7 per (N s/m)^2)
    and hardly their common value (~0.02): H's (c_u1, c_u2) block is a +- b with a ~ 1e7 and
    a + b ~ 0.02, which differences of 1e-5 relative error cannot give (the common sd came out
    0.13-0.3 N s/m against emcee's 4.3). Along the axes every curvature is measured at its own
    scale, the Hessian there is about SCALED_SD^-2 times the identity (well conditioned), and
    the rotation back is exact."""
    room = np.inf
    if bounds is not None:
        room = 0.35 * float(np.min(np.minimum(x - bounds[0], bounds[1] - x)))
    h = None
    f0 = float("nan")
    for _ in range(SCALED_ITERATIONS):
        w, V = np.linalg.eigh(0.5 * (H + H.T))
        if not np.all(w > 0) or not np.all(np.isfinite(w)):
            return None
        new = np.minimum(SCALED_SD / np.sqrt(w), room)
        if not np.all(new > 0.0):  # x on a bound: no room for a step (a bound maximum)
            return None
        if (
            h is not None
            and np.all(new <= SCALED_SETTLED * h)
            and np.all(h <= SCALED_SETTLED * new)
        ):
            break
        h = new
        B = V * h  # columns: the axes' steps

        def along(T: np.ndarray, B=B) -> np.ndarray:
            return neg(x + np.atleast_2d(T) @ B.T)

        with np.errstate(over="ignore", invalid="ignore"):  # 1e300 outside the support
            f0, _, Ht = derivatives(along, np.zeros(x.size), np.ones(x.size))
        if not np.all(np.isfinite(Ht)):
            return None
        Binv = np.linalg.inv(B)
        H = Binv.T @ Ht @ Binv
    return f0, H


def laplace_fit(
    log_density: LogDensity,
    start: np.ndarray,
    bounds: tuple[np.ndarray, np.ndarray] | None = None,
    polish: bool = True,
    scaled_steps: bool = False,
    principal: bool = True,
) -> Laplace | None:
    """The local maximum near `start` (`ascend`, unless polish is False) and its Gaussian fit;
    None where the maximum is not a regular interior one (a non-positive Hessian: a bound or
    a plateau). scaled_steps: the Hessian by differences at the posterior's own scale
    (`_scaled_hessian`), not at 1e-5. principal: then re-measured along its principal axes,
    each at its own scale (`_principal_hessian`: exact where one direction is far flatter
    than the others, as the common tyre damping is)."""

    neg = _negated(log_density)
    x = ascend(log_density, start, bounds) if polish else np.asarray(start, float)
    if scaled_steps:
        f0, H = _scaled_hessian(neg, x, bounds)
    else:
        f0, H = _hessian(neg, x, bounds)
    if not np.all(np.isfinite(H)):
        return None
    if principal and x.size > 1 and f0 < 1e300:
        refined = _principal_hessian(neg, x, H, bounds)
        if refined is not None:
            H = refined[1]
    w, V = np.linalg.eigh(0.5 * (H + H.T))
    if not np.all(w > 0) or f0 >= 1e300:
        return None
    return Laplace(x, -f0, (V / w) @ V.T, V / np.sqrt(w))


def rotated_grid(
    log_density: LogDensity, fit: Laplace, n: int, half_width: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """A grid of n points per axis over +-half_width sd along the principal axes of `fit`.

    The grid follows the posterior's principal axes, so that narrow ridges (EI/rhoA = const)
    are resolved; the map is linear, so no Jacobian enters. Returns (X (n^d, d) points,
    t (n^d, d) their coordinates in sd units, log density at X, cell volume).
    """
    d = fit.location.size
    t = np.linspace(-half_width, half_width, n)
    T = np.stack([m.ravel() for m in np.meshgrid(*[t] * d, indexing="ij")], -1)
    X = fit.location + T @ fit.axes.T
    cell = float(abs(np.linalg.det(fit.axes)) * (t[1] - t[0]) ** d)
    return X, T, batched(log_density, X), cell
