"""A verdict on the model beside the verdict on the sampler, from the whitened innovations.

Are the whitened innovations what the noise model says they are?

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

import numpy as np

#: Lags of the Ljung-Box statistic.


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
    #: Where ranked (`posterior.culprits`): each held parameter's log-likelihood gain (nats)
    #: when freed, by name ("c_u1 = c_u2" for a pair at one value).
    gains: dict[str, float] = dataclasses.field(default_factory=dict)

    @property
    def adequate(self) -> bool:
        """Whether every check passed."""
        return all(self.checks.values())

    def failed(self) -> list[str]:
        """Return the names of the checks that failed."""
        return [name for name, ok in self.checks.items() if not ok]

    def warning(self) -> str | None:
        """Return the one-line ``model misfit`` warning, or None for an adequate model."""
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
    """Ljung-Box statistic Q = n (n + 2) sum_k rho_k^2 / (n - k), its p-value and autocorrelations.

    Of each row of nu (m, n), or of one sequence: Q and its p-value against chi^2(lags), arrays
    (m,), and the autocorrelations rho_1..rho_lags of each row, (m, lags).
    """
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
    """Run the model checks on whitened innovations in the sensor's units (m/s^2), (m, n).

    One row per posterior draw (each row's innovations of one parameter set, nu_g / sqrt(s_g)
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
