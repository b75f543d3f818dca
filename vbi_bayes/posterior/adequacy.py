"""A verdict on the model beside the verdict on the sampler: are the whitened innovations what
the noise model says they are?

Under the likelihood's model the whitened innovations nu_g / sqrt(s_g) of the road mismatch
are independent, with the sensor's noise variance. Model error (a mis-known vehicle, tyre
damping, a sensor gain, a speed error, a coarse mesh) leaves structure in the mismatch that
the whitening cannot remove: the fitted noise sd grows beyond the sensor's and the innovations
are correlated. Three checks, on the innovations at posterior draws:

- ``noise_sd``: the fitted white-noise sd against the sensor's stated one (when the data or
  the model state it), within a tolerance (`SD_TOLERANCE`, relative) plus the sampling error
  of an sd from n innovations;
- ``whiteness``: the Ljung-Box statistic over the first `LAGS` lags, against chi^2(LAGS) at
  level `ALPHA`, the median p-value over the draws (they share one record's noise, so their
  statistics are not independent); with thousands of innovations this sees a correlation of
  a few 1e-2;
- the per-channel sd (reported, not judged, when a check fails): the plug-in of noise model
  'channels' at the posterior median, against the sensor's sd.

Normality is reported (excess kurtosis), not judged: the paper's uniform sensor noise keeps its
kurtosis through the whitening.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

#: Lags of the Ljung-Box statistic.
LAGS = 20
#: Level of the whiteness test (false alarms at this rate on a correct model).
ALPHA = 1e-3
#: Relative tolerance of the fitted noise sd against the sensor's, besides its sampling error.
SD_TOLERANCE = 0.1


@dataclasses.dataclass(frozen=True)
class ModelChecks:
    """The checks of one run: each check's pass, the figures behind them, and the verdict."""

    checks: dict[str, bool]
    figures: dict[str, float]
    culprits: tuple[str, ...] = ()

    @property
    def adequate(self) -> bool:
        return all(self.checks.values())

    def failed(self) -> list[str]:
        return [name for name, ok in self.checks.items() if not ok]

    def warning(self) -> str | None:
        """The one-line ``model misfit`` warning, or None for an adequate model."""
        if self.adequate:
            return None
        parts = []
        f = self.figures
        if not self.checks.get("noise_sd", True):
            parts.append(
                f"fitted noise sd {f['noise_sd_ratio']:.3g}x the sensor's "
                f"({f['fitted_noise_sd']:.3g} against {f['sensor_noise_sd']:.3g} m/s^2)"
            )
        if not self.checks.get("whiteness", True):
            parts.append(
                f"whitened innovations correlated (Ljung-Box {f['ljung_box']:.4g} over "
                f"{LAGS} lags, p = {f['ljung_box_p']:.2g}; lag-1 correlation "
                f"{f['lag1_correlation']:+.3f})"
            )
        text = "model misfit: " + "; ".join(parts)
        if self.culprits:
            text += f"; likely culprits: {', '.join(self.culprits)}"
        return text


def ljung_box(nu: np.ndarray, lags: int = LAGS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ljung-Box statistic Q = n (n + 2) sum_k rho_k^2 / (n - k) of each row of nu (m, n) (or
    of one sequence), its p-value against chi^2(lags), and the autocorrelations rho_1..rho_lags
    of each row: arrays (m,), (m,), (m, lags)."""
    from scipy import stats

    x = np.atleast_2d(np.asarray(nu, dtype=float))
    x = x - x.mean(axis=1, keepdims=True)
    n = x.shape[1]
    if n <= lags + 1:
        raise ValueError(f"ljung_box: {n} innovations, need more than {lags + 1}")
    denom = np.sum(x * x, axis=1)
    rho = np.stack([np.sum(x[:, k:] * x[:, :-k], axis=1) / denom for k in range(1, lags + 1)], 1)
    q = n * (n + 2) * np.sum(rho**2 / (n - np.arange(1, lags + 1)), axis=1)
    return q, stats.chi2.sf(q, lags), rho


def check_innovations(
    innovations: np.ndarray,
    *,
    sensor_sd: float | None = None,
    channel_sds: Mapping[str, float] | None = None,
    culprits: Sequence[str] = (),
    lags: int = LAGS,
    alpha: float = ALPHA,
) -> ModelChecks:
    """The model checks of whitened innovations in the sensor's units (m/s^2), (m, n): one
    row per posterior draw (each row's innovations of one parameter set, nu_g / sqrt(s_g)
    times the white-noise unit, so that their rms is the fitted noise sd).

    sensor_sd: the sensor's stated white-noise sd (None: not known, the check is skipped);
    channel_sds: the plug-in sd of each channel (reported; the furthest from sensor_sd named);
    culprits: the parameters to free, named in the warning when a check fails.
    """
    x = np.atleast_2d(np.asarray(innovations, dtype=float))
    if not np.all(np.isfinite(x)):
        raise ValueError("check_innovations: the innovations hold non-finite values")
    n = x.shape[1]
    fitted = float(np.sqrt(np.mean(x * x)))
    # The rows (posterior draws) share one record's noise: not independent sequences. Each
    # draw's own test, and the median over the draws (a posterior predictive p-value).
    q_rows, p_rows, rho_rows = ljung_box(x, lags)
    mid = int(np.argsort(p_rows)[len(p_rows) // 2])
    q, p, rho = float(q_rows[mid]), float(np.median(p_rows)), rho_rows[mid]
    centred = x - x.mean(axis=1, keepdims=True)
    kurtosis = float(np.mean(centred**4) / np.mean(centred**2) ** 2 - 3.0)
    figures: dict[str, float] = {
        "fitted_noise_sd": fitted,
        "ljung_box": q,
        "ljung_box_p": p,
        "lag1_correlation": float(rho[0]),
        "excess_kurtosis": kurtosis,
        "innovations": float(n),
    }
    checks = {"whiteness": bool(p >= alpha)}
    if sensor_sd is not None and sensor_sd > 0:
        ratio = fitted / sensor_sd
        # sd of an sd estimated from n independent values: about 1 / sqrt(2 n) relative
        allowed = SD_TOLERANCE + 5.0 / math.sqrt(2.0 * n)
        figures.update(sensor_noise_sd=float(sensor_sd), noise_sd_ratio=float(ratio))
        checks["noise_sd"] = bool(abs(ratio - 1.0) <= allowed)
    if channel_sds:
        for name, sd in channel_sds.items():
            figures[f"sd_{name}"] = float(sd)
        if sensor_sd:
            # Reported, not judged: one residual identifies some combinations of the channels'
            # sds only weakly (several channels integrate into the same drift), so a gain on
            # one channel can show up as another's sd.
            for name, sd in channel_sds.items():
                figures[f"sd_ratio_{name}"] = float(sd / sensor_sd)
    adequate = all(checks.values())
    return ModelChecks(checks, figures, () if adequate else tuple(culprits))


# --------------------------------------------------------------------------- on a posterior

#: Posterior draws at which the innovations are computed (evenly spread over the draws).
N_DRAWS = 6


def _pass_likelihoods(likelihood) -> list[tuple[Any, Any]]:
    """(pass likelihood, function theta -> that pass's parameter sets) of a posterior's
    likelihood: one for a single pass, one per pass of a multi-pass likelihood."""
    passes = getattr(likelihood, "passes", None)
    if passes is None:
        return [(likelihood, lambda theta: theta)]
    return [
        (lik, lambda theta, k=k: likelihood.pass_theta(theta, k)) for k, lik in enumerate(passes, 1)
    ]


def _whitening(likelihood) -> tuple[Any, dict[str, Any], bool] | None:
    """(problem, noise options of `VaryingKalmanNoiseModel`, whether the innovations are in
    the white model's unit, m/s^2) of a likelihood whose innovations the checks can read; None
    for those they cannot (iid, highpass, sampled noise hyper-parameters). Under a plug-in
    noise model the innovations have unit variance instead (its sds are fitted)."""
    from vbi_bayes.likelihood.noise_hyper import PluginNoiseLikelihood
    from vbi_bayes.likelihood.whitened import WhitenedLikelihood

    base = getattr(likelihood, "base", likelihood)  # the road term of a body-equation one
    if isinstance(base, PluginNoiseLikelihood):
        hyper = base.hyper_likelihood
        return hyper.problem, {"noise": hyper.channel_noise(base.hyper)}, False
    if isinstance(base, WhitenedLikelihood) and base.sigma != "sample":
        return base.problem, {"scales": base.channel_scales}, True
    return None


def whitened_innovations(likelihood, theta: np.ndarray) -> np.ndarray | None:
    """The whitened innovations of the road mismatch at parameter sets theta (m, ndim) of
    `likelihood` (one pass), in m/s^2 for the white model's unit noise (or unit variance under
    a plug-in noise model): (m, n_grid). None where the likelihood has none to read."""
    from vbi_bayes.noise.varying import VaryingKalmanNoiseModel
    from vbi_bayes.physics.vehicle import build_vehicle

    how = _whitening(likelihood)
    if how is None:
        return None
    problem, noise, _ = how
    space = problem.space
    theta = np.atleast_2d(np.asarray(theta, dtype=float))[:, : len(space.names)]
    e = problem.residual(theta)
    values = space.physical(theta).vehicle
    models: dict[tuple, Any] = {}
    out = np.empty(e.shape)
    for b in range(theta.shape[0]):
        key = tuple(float(v[b]) for v in values.values())
        if key not in models:
            vehicle = (
                build_vehicle(space.vehicle_config(dict(zip(values, key, strict=True))))
                if values
                else problem.vehicle
            )
            models[key] = VaryingKalmanNoiseModel(problem, vehicle, **noise)
        out[b] = models[key].innovations(e[b : b + 1])[0]
    return out


def posterior_model_checks(
    likelihood,
    draws: np.ndarray,
    sensor_sds: Sequence[float | None],
    *,
    free: Sequence[str] = (),
    seed: int = 0,
) -> ModelChecks | None:
    """The model checks of a posterior: innovations at `N_DRAWS` of its draws (n, ndim), each
    pass against its sensor's stated sd (`sensor_sds`, one per pass, None: unknown).
    None where the likelihood has no innovations to read (the verdict says "not checked")."""
    rng = np.random.default_rng(seed)
    pick = draws[rng.choice(draws.shape[0], size=min(N_DRAWS, draws.shape[0]), replace=False)]
    results = []
    for (lik, pass_theta), sensor_sd in zip(_pass_likelihoods(likelihood), sensor_sds,
                                            strict=True):  # fmt: skip
        how = _whitening(lik)
        if how is None:
            return None
        nu = whitened_innovations(lik, pass_theta(pick))
        sensor_sd = sensor_sd if how[2] else None
        culprits = _culprits(lik.problem.space.model, free)
        checks = check_innovations(nu, sensor_sd=sensor_sd, culprits=culprits)
        if not checks.adequate and sensor_sd:
            # Which channel carries the misfit: the plug-in sd of each, at the median draw.
            sds = channel_noise_sds(lik, np.median(pass_theta(draws), axis=0), sensor_sd)
            checks = check_innovations(nu, sensor_sd=sensor_sd, culprits=culprits,
                                       channel_sds=sds)  # fmt: skip
        results.append(checks)
    return _joined(results)


def channel_noise_sds(likelihood, theta: np.ndarray, start_sd: float) -> dict[str, float]:
    """Each channel's maximum-likelihood white-noise sd at theta (the plug-in of noise model
    'channels'), {} where the likelihood is not the bridge's road mismatch alone."""
    from vbi_bayes.likelihood.noise_hyper import NoiseHyperLikelihood, estimate_noise

    problem = _whitening(likelihood)[0]
    if problem.space.vehicle_names:
        return {}
    hyper_likelihood = NoiseHyperLikelihood(problem, "channels")
    theta = np.asarray(theta, dtype=float)[: len(problem.space.names)]
    sds = estimate_noise(hyper_likelihood, theta, start_sd, max_evaluations=300)
    return dict(zip(hyper_likelihood.channels, map(float, sds), strict=True))


def _culprits(model, free: Sequence[str]) -> tuple[str, ...]:
    """What to free when the checks fail: the vehicle's parameters and the bridge damping
    ratio that are not free yet, and the physics the model leaves out."""
    from vbi_bayes.identify.parameters import valid_parameter_names
    from vbi_bayes.posterior.settings import CONSTANT_LIKELIHOOD

    names = [
        n for n in valid_parameter_names(model)
        if not n.startswith(("EI", "rhoA")) and n not in free and n not in CONSTANT_LIKELIHOOD
    ]  # fmt: skip
    out = [f"free the vehicle or damping parameters ({', '.join(names)})"] if names else []
    return (*out, "or physics the model leaves out (docs: model error)")


def _joined(results: Sequence[ModelChecks]) -> ModelChecks:
    """One verdict of several passes' checks: a check passes if it passes in every pass; the
    figures of the worst pass (largest sd ratio, smallest Ljung-Box p)."""
    if len(results) == 1:
        return results[0]
    checks: dict[str, bool] = {}
    for r in results:
        for name, ok in r.checks.items():
            checks[name] = checks.get(name, True) and ok
    worst = min(results, key=lambda r: r.figures["ljung_box_p"])
    figures = {**worst.figures, "passes": float(len(results))}
    culprits = next((r.culprits for r in results if r.culprits), ())
    return ModelChecks(checks, figures, () if all(checks.values()) else culprits)
