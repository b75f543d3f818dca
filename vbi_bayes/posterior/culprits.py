"""Which held parameter to free when the model checks fail: the log-likelihood each would gain.

Each parameter the identification holds at its nominal value (a vehicle value, the bridge
damping ratio, a sensor's gain, speed_scale, delay_body, a support spring; the two tyre
dampings and the two support springs also as a pair at one common value) is freed in turn
beside the free parameters, and scanned over its default prior range (`default_prior`): at
each scan value the free parameters follow by Newton steps on the posterior's curvature (its
covariance, the restricted model's; they trade against the held one: freeing the tyre damping
moves EI by 30 of its sds), the best log-likelihood over the scan, less that at the nominal
value, is the candidate's gain. A profile scan rather than a local score test: a local test
at the nominal value misranks both the parameters that trade against EI and those whose
likelihood is far from quadratic over their range (the tyre damping from c_u = 0: +43 nats
at 10 N s/m, +7,000 at the true 1000 on an independent simulator's record).

The gains rank the culprits in the ``model misfit`` warning (`ModelChecks.culprits`); where
none gains `GAIN_FLOOR` nats, the held parameters do not explain the misfit and the warning
says so. Measured on the error cases of docs/model-error.md (`benchmarks/verify_culprits.py`).
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Sequence

import numpy as np

from vbi_bayes.config import VEHICLE_KEYS
from vbi_bayes.errors import VBIError

#: Scan values of a multiplier: 1 +- these fractions of its prior's half-width (the larger
#: side), clipped to the prior's range.
MULTIPLIER_FRACTIONS = (0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0)
#: Scan values of a parameter in its own unit (nominal 0): these fractions of its upper bound.
OWN_UNIT_FRACTIONS = (1e-3, 3e-3, 0.01, 0.03, 0.1, 0.3, 1.0)
#: Points refining the scan between the best value's neighbours, in this many passes.
REFINE_POINTS = 4
REFINE_PASSES = 2
#: Newton steps of the free parameters at each scan value, each the best of these multiples
#: of the step (the curvature is the restricted posterior's, not the point's own).
NEWTON_STEPS = 5
LINE_STEPS = (0.25, 0.5, 1.0, 2.0, 4.0)
#: Difference steps of the free parameters' gradient: this fraction of their posterior sd.
STEP_SD = 0.25
#: A candidate gaining less (nats) does not explain the misfit: on mesh errors, which no
#: parameter models, the largest gain seen was 20.4 (a gain on z_s2 absorbing a little of a
#: 24-element record's error, and 11.7 on VBI-2D's 60 elements, against the model's 6 at
#: 0.001 %, 3 seeds each); on the matching parameter of a held error 83 or more (the damping
#: ratio 0.025 against 0.02 at 0.01 %, the smallest error measured: docs/model-error.md).
GAIN_FLOOR = 50.0
#: Listed: the candidates gaining at least this fraction of the best one's gain (a quarter:
#: below, a partial mimic such as m_s for the tyre damping, +870 against +4,250), at most
#: `MAX_LISTED` of them.
RELATIVE_FLOOR = 0.25
MAX_LISTED = 3
#: Above this many free parameters no ranking (its gradients cost 2 x that many evaluations
#: per scan value and step): the culprits are named by kind only.
MAX_FREE = 8


@dataclasses.dataclass(frozen=True)
class Culprit:
    """A held parameter (or a pair at one common value) and what freeing it gains."""

    names: tuple[str, ...]
    #: The largest log-likelihood gain over the scan (nats), against its nominal value.
    gain: float
    #: The scan value of that gain (a multiplier, or the value in its own unit).
    value: float
    unit: str
    #: Whether it is a vehicle value (not the bridge's, the sensor's or the supports').
    vehicle: bool = False

    def describe(self) -> str:
        """One phrase: the names, the gain and where."""
        names = " = ".join(self.names)
        at = f"{self.value:.4g}" + (f" {self.unit}" if self.unit else "")
        # at least: the free parameters follow by a few Newton steps, not to their maximum
        return f"{names} (log L +{self.gain:,.0f} or more at {at})"


def candidate_groups(model, free: Sequence[str]) -> list[tuple[str, ...]]:
    """The held parameters to try, each alone, and the axle pairs (c_u1, c_u2; k_rot1,
    k_rot2) also together: a pair of one physics (both tyres damped, both supports
    restrained) gains little from either alone."""
    from vbi_bayes.identify.parameters import valid_parameter_names
    from vbi_bayes.posterior.settings import CONSTANT_LIKELIHOOD

    names = [
        n for n in valid_parameter_names(model)
        if not n.startswith(("EI", "rhoA")) and n not in free and n not in CONSTANT_LIKELIHOOD
    ]  # fmt: skip
    groups: list[tuple[str, ...]] = [(n,) for n in names]
    for stem in ("c_u", "k_rot"):
        pair = tuple(n for n in names if re.fullmatch(f"{stem}[12]", n))
        if len(pair) == 2:
            groups.append(pair)
    return groups


def scan_values(model, name: str) -> np.ndarray:
    """The values a candidate is scanned over (its default prior's range)."""
    from vbi_bayes.identify.parameters import in_own_unit
    from vbi_bayes.posterior.settings import default_prior

    lo, hi = default_prior(model, name).support
    if in_own_unit(model, name):
        return hi * np.asarray(OWN_UNIT_FRACTIONS)
    half = max(hi - 1.0, 1.0 - lo)
    f = np.asarray(MULTIPLIER_FRACTIONS) * half
    values = np.concatenate([1.0 - f[::-1], 1.0 + f])
    return np.unique(np.clip(values, lo, hi))


def rank_culprits(
    problem,
    settings,
    theta: np.ndarray,
    covariance: np.ndarray,
    *,
    source: str = "<dataset>",
) -> list[Culprit]:
    """Rank the held parameters of an inverse problem by the log-likelihood they gain.

    problem: the posterior's `InverseProblem`; settings: its `InferenceSettings`; theta (p,)
    the posterior median of its free parameters and covariance (p, p) their posterior
    covariance. Candidates whose likelihood cannot be built (a combination the likelihoods
    refuse) are left out. Sorted, largest gain first.
    """
    from vbi_bayes.identify.parameters import parameter_unit
    from vbi_bayes.posterior.build import _pass_likelihood

    theta = np.asarray(theta, dtype=float)
    cov = np.atleast_2d(np.asarray(covariance, dtype=float))
    sd = np.sqrt(np.diag(cov))
    model = problem.model
    out = []
    for group in candidate_groups(model, settings.free):
        names = (*settings.free, *group)
        try:
            # The road mismatch alone for every candidate: the body equation (on by default
            # with a vehicle parameter free) would add a term the others do not have.
            extended = dataclasses.replace(settings, free=names, body_equation="off")
            freed = problem.with_free(names)
            likelihood, _ = _pass_likelihood(freed, extended, source)
        except VBIError:
            continue
        values = scan_values(model, group[0])
        start = freed.space.nominal()  # the group at its nominal value (1, or 0 in its unit)
        start[: theta.size] = theta
        nominal = float(start[-1])
        base = float(likelihood(start[None])[0])
        if not np.isfinite(base):
            continue
        best = _profile(likelihood, theta, cov, sd, values, len(group))
        for _ in range(REFINE_PASSES):
            order = np.argsort(values)
            values, best = values[order], best[order]
            k = int(np.argmax(best))
            lo, hi = values[max(k - 1, 0)], values[min(k + 1, values.size - 1)]
            fine = np.linspace(lo, hi, REFINE_POINTS + 2)[1:-1]
            fine_best = _profile(likelihood, theta, cov, sd, fine, len(group))
            values, best = np.append(values, fine), np.append(best, fine_best)
        k = int(np.argmax(best))
        if not np.isfinite(best[k]):
            continue
        unit = parameter_unit(group[0]) if nominal == 0.0 else ""
        # no gain where every scan value fits worse than the nominal one
        gain, value = (best[k] - base, values[k]) if best[k] > base else (0.0, nominal)
        vehicle = group[0] in VEHICLE_KEYS[model.vehicle.type]
        out.append(Culprit(group, float(gain), float(value), unit, vehicle))
    return sorted(out, key=lambda c: -c.gain)


def _profile(likelihood, theta, cov, sd, values, width) -> np.ndarray:
    """The best log L seen at each scan value, the free parameters following by Newton steps
    (gradient by central differences, curvature the posterior's inverse covariance, each step
    the best of `LINE_STEPS` multiples of it): two batches per step for all values."""
    p, m = theta.size, values.size
    steps = STEP_SD * sd
    held = np.repeat(values[:, None], width, axis=1)

    def log_l(points: np.ndarray, per_value: int) -> np.ndarray:
        sets = np.hstack([points.reshape(-1, p), np.repeat(held, per_value, axis=0)])
        with np.errstate(invalid="ignore", over="ignore"):
            out = np.asarray(likelihood(sets), dtype=float).reshape(m, per_value)
        return np.where(np.isfinite(out), out, -np.inf)

    x = np.repeat(theta[None], m, axis=0)
    stencil = np.vstack([np.zeros(p), np.diag(steps), -np.diag(steps)])  # (1 + 2p, p)
    line = np.asarray(LINE_STEPS)
    best = np.full(m, -np.inf)
    for _ in range(NEWTON_STEPS):
        L = log_l(x[:, None, :] + stencil[None], 1 + 2 * p)
        best = np.maximum(best, L[:, 0])
        with np.errstate(invalid="ignore"):
            grad = (L[:, 1 : 1 + p] - L[:, 1 + p :]) / (2 * steps)
        step = np.where(np.isfinite(grad), grad, 0.0) @ cov  # cov symmetric: cov @ g per row
        trial = x[:, None, :] + line[None, :, None] * step[:, None, :]
        Lt = log_l(trial, line.size)
        k = np.argmax(Lt, axis=1)
        better = Lt[np.arange(m), k] > L[:, 0]
        x = np.where(better[:, None], trial[np.arange(m), k], x)
        best = np.maximum(best, Lt[np.arange(m), k])
    return best


def culprit_phrases(ranked: Sequence[Culprit]) -> tuple[str, ...]:
    """The warning's culprits from a ranking: the leading ones, or that none explains it."""
    physics = "or physics the model leaves out (docs: model error)"
    if not ranked or ranked[0].gain < GAIN_FLOOR:
        top = f" (the most: {ranked[0].describe()})" if ranked else ""
        return (f"no held parameter explains it{top}", "physics the model leaves out, e.g. "
                "a mesh too coarse for the record (identify on a finer one, --set "
                "bridge.n_elements=30; docs: model error)")  # fmt: skip
    floor = max(GAIN_FLOOR, RELATIVE_FLOOR * ranked[0].gain)
    listed = [c for c in ranked if c.gain >= floor][:MAX_LISTED]
    text = "free " + ", or ".join(c.describe() for c in listed)
    if sum(c.vehicle for c in listed) >= 2:
        # One value at a time: a vehicle off in several values shows as several that each
        # absorb part of it (k_s1, c_s2 and m_s off: c_s1 and c_s2 named).
        text += (
            " (several vehicle values: free the vehicle's together, e.g. k_s1,k_s2,c_s1,c_s2,m_s)"
        )
    return (text, physics)
