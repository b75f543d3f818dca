"""The model checks of `posterior.adequacy` on a posterior: the whitened innovations of each
pass at a few posterior draws, read from the likelihood's own noise model, and the verdict.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

#: Lags of the Ljung-Box statistic.
from vbi_bayes.posterior.adequacy import (
    ModelChecks,
    check_innovations,
)

#: Posterior draws at which the innovations are computed (evenly spread over the draws).
N_DRAWS = 6


def _pass_likelihoods(likelihood) -> list[tuple[Any, Any]]:
    """List each pass's likelihood with the function theta -> that pass's parameter sets.

    One for a single pass, one per pass of a multi-pass likelihood.
    """
    passes = getattr(likelihood, "passes", None)
    if passes is None:
        return [(likelihood, lambda theta: theta)]
    return [
        (lik, lambda theta, k=k: likelihood.pass_theta(theta, k)) for k, lik in enumerate(passes, 1)
    ]


def _whitening(likelihood) -> tuple[Any, dict[str, Any], bool] | None:
    """Say how a likelihood's innovations are read, or None where they cannot be.

    (problem, noise options of `VaryingKalmanNoiseModel`, whether the innovations are in the
    white model's unit, m/s^2); None for iid, highpass and sampled noise hyper-parameters.
    Under a plug-in noise model the innovations have unit variance instead (its sds are
    fitted).
    """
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
    """Compute the whitened innovations of the road mismatch at parameter sets theta.

    theta (m, ndim) of `likelihood` (one pass); the result (m, n_grid) is in m/s^2 for the
    white model's unit noise (unit variance under a plug-in noise model). None where the
    likelihood has none to read.
    """
    from vbi_bayes.noise.varying import VaryingKalmanNoiseModel
    from vbi_bayes.physics.vehicle import build_vehicle

    how = _whitening(likelihood)
    if how is None:
        return None
    problem, noise, _ = how
    theta = np.atleast_2d(np.asarray(theta, dtype=float))[:, : len(problem.space.names)]
    base = getattr(likelihood, "base", likelihood)
    if "scales" in noise and hasattr(base, "innovations"):
        # The whitened likelihood's own factor (compiled): a time-varying Kalman filter in
        # numpy per pass costs seconds, which a campaign of 100 passes pays 100 times.
        nu = base.innovations(theta)
        if nu is not None:
            return nu
    # With sensor parameters free each set has its own map (its grid moves with speed_scale,
    # its noise scales with the gains): whitened on that map's noise model.
    if problem.space.sensor_names:
        sets = [(sub, rest) for _, sub, rest in problem.sensor_sets(theta)]
    else:
        sets = [(problem, t) for t in theta]
    models: dict[tuple, Any] = {}
    rows = []
    for sub, t in sets:
        if sub is None:  # a non-physical set
            rows.append(None)
            continue
        values = sub.space.physical(t[None, :]).vehicle
        key = (id(sub), *(float(v[0]) for v in values.values()))
        if key not in models:
            vehicle = (
                build_vehicle(sub.space.vehicle_config({k: float(v[0]) for k, v in values.items()}))
                if values
                else sub.vehicle
            )
            models[key] = VaryingKalmanNoiseModel(sub, vehicle, **noise)
        rows.append(models[key].innovations(sub.residual(t[None, :]))[0])
    n = max(r.size for r in rows if r is not None)
    return np.array([np.full(n, np.nan) if r is None else r for r in rows])


def posterior_model_checks(
    likelihood,
    draws: np.ndarray,
    sensor_sds: Sequence[float | None],
    *,
    free: Sequence[str] = (),
    seed: int = 0,
    settings=None,
) -> ModelChecks | None:
    """Check the model of a posterior at `N_DRAWS` of its draws (n, ndim).

    Each pass against its sensor's stated sd (`sensor_sds`, one per pass, None: unknown).
    None where the likelihood has no innovations to read (the verdict says "not checked").
    With the posterior's `InferenceSettings` (`settings`), a failed check of one pass under
    white noise ranks the held parameters by the log-likelihood they gain when freed
    (`posterior.culprits`); else the culprits are named by kind.
    """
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
    if len(results) == 1 and not results[0].adequate and settings is not None:
        return _ranked(results[0], likelihood, draws, settings)
    return _joined(results)


def _ranked(checks: ModelChecks, likelihood, draws: np.ndarray, settings) -> ModelChecks:
    """The checks with their culprits ranked by `posterior.culprits` where that applies
    (white noise, no discrepancy term, at most `MAX_FREE` free parameters; the draws' columns
    the likelihood's own), else as they are."""
    import dataclasses

    from vbi_bayes.posterior.culprits import MAX_FREE, culprit_phrases, rank_culprits

    problem = _whitening(likelihood)[0]
    p = len(problem.space.names)
    if (
        not settings.noise.takes_sigma
        or settings.discrepancy != "none"
        or p > MAX_FREE
        or draws.shape[1] != p
        or draws.shape[0] < 2 * p + 2
    ):
        return checks
    ranked = rank_culprits(problem, settings, np.median(draws, axis=0), np.cov(draws.T),
                           source=problem.measurement.source)  # fmt: skip
    gains = {" = ".join(c.names): round(c.gain, 1) for c in ranked}
    return dataclasses.replace(checks, culprits=culprit_phrases(ranked), gains=gains)


def channel_noise_sds(likelihood, theta: np.ndarray, start_sd: float) -> dict[str, float]:
    """Estimate each channel's white-noise sd at theta by maximum likelihood.

    The plug-in of noise model 'channels'; {} where the likelihood is not the bridge's road
    mismatch alone (vehicle parameters free).
    """
    from vbi_bayes.likelihood.noise_hyper import NoiseHyperLikelihood, estimate_noise

    problem = _whitening(likelihood)[0]
    if problem.space.vehicle_names:
        return {}
    hyper_likelihood = NoiseHyperLikelihood(problem, "channels")
    theta = np.asarray(theta, dtype=float)[: len(problem.space.names)]
    sds = estimate_noise(hyper_likelihood, theta, start_sd, max_evaluations=300)
    return dict(zip(hyper_likelihood.channels, map(float, sds), strict=True))


def _culprits(model, free: Sequence[str]) -> tuple[str, ...]:
    """Name what to free when the checks fail.

    The vehicle's parameters and the bridge damping ratio that are not free yet, the
    sensor's (gains, speed_scale, delay_body: docs/model-error.md names their symptoms), the
    support springs, and the physics the model leaves out.
    """
    from vbi_bayes.identify.parameters import SUPPORT_NAMES, sensor_names, valid_parameter_names
    from vbi_bayes.posterior.settings import CONSTANT_LIKELIHOOD

    sensor = set(sensor_names(model))
    names = [
        n for n in valid_parameter_names(model)
        if not n.startswith(("EI", "rhoA")) and n not in free and n not in CONSTANT_LIKELIHOOD
    ]  # fmt: skip
    groups = (
        ("the vehicle or damping parameters", [n for n in names
                                               if n not in sensor and n not in SUPPORT_NAMES]),
        ("the sensor's", [n for n in names if n in sensor]),
        ("the support springs", [n for n in names if n in SUPPORT_NAMES]),
    )  # fmt: skip
    out = [f"free {what} ({', '.join(group)})" for what, group in groups if group]
    return (*out, "or physics the model leaves out (docs: model error)")


def _joined(results: Sequence[ModelChecks]) -> ModelChecks:
    """Join several passes' checks into one verdict.

    A check passes if it passes in every pass; the figures are the worst pass's (smallest
    Ljung-Box p).
    """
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
