"""The model checks of vbi_bayes.posterior.adequacy against sequences of known structure."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from vbi_bayes.posterior.adequacy import LAGS, check_innovations, ljung_box


def test_ljung_box_of_white_noise_follows_its_chi2():
    """Q of white sequences has the chi^2(LAGS) distribution: its mean and a KS test over 400
    independent sequences of 2000 (the test's false alarms happen at the stated rate)."""
    rng = np.random.default_rng(1)
    q = ljung_box(rng.standard_normal((400, 2000)))[0]
    assert abs(q.mean() - LAGS) < 4 * np.sqrt(2 * LAGS / 400)
    assert stats.kstest(q, stats.chi2(LAGS).cdf).pvalue > 1e-3


def test_ljung_box_autocorrelation_of_an_ar1_sequence():
    """An AR(1) with phi = 0.3: rho_k = phi^k (to sampling error), and white is rejected."""
    rng = np.random.default_rng(2)
    n, phi = 20000, 0.3
    w = rng.standard_normal(n)
    x = np.empty(n)
    x[0] = w[0]
    for k in range(1, n):
        x[k] = phi * x[k - 1] + w[k]
    _, p, rho = ljung_box(x)
    np.testing.assert_allclose(rho[0, :3], phi ** np.arange(1, 4), atol=4 / np.sqrt(n))
    assert p[0] < 1e-12


def test_adequate_white_innovations_at_the_sensor_sd():
    rng = np.random.default_rng(3)
    nu = 3e-5 * rng.standard_normal((4, 5000))
    out = check_innovations(nu, sensor_sd=3e-5)
    assert out.adequate and out.warning() is None
    assert out.figures["noise_sd_ratio"] == pytest.approx(1.0, abs=0.02)


def test_misfit_named_with_its_figures_and_culprits():
    """A fitted sd 2.6x the sensor's and correlated innovations: both checks fail, the warning
    names the figures and the culprits; each channel's fitted sd is reported against the
    sensor's."""
    rng = np.random.default_rng(4)
    w = rng.standard_normal((2, 5001))
    nu = 7.8e-5 * (w[:, 1:] + 0.5 * w[:, :-1]) / np.sqrt(1.25)
    out = check_innovations(nu, sensor_sd=3e-5, culprits=("k_s1",),
                            channel_sds={"z_s1": 3.1e-5, "z_u2": 9e-5})  # fmt: skip
    assert not out.adequate and out.failed() == ["whiteness", "noise_sd"]
    text = out.warning()
    assert text.startswith("model misfit: fitted noise sd 2.")
    assert out.figures["noise_sd_ratio"] == pytest.approx(2.6, abs=0.05)
    assert "correlated" in text and "k_s1" in text
    assert out.figures["sd_ratio_z_u2"] == pytest.approx(3.0)
    assert out.figures["lag1_correlation"] == pytest.approx(0.4, abs=0.03)


def test_draws_sharing_one_record_do_not_inflate_the_whiteness_test():
    """Innovations at several posterior draws are nearly the same sequence (one record's
    noise): pooling their statistics as if independent would reject a white record about
    half the time at the 1e-3 level; each draw's own test, and their median p, does not."""
    rng = np.random.default_rng(6)
    rejected = 0
    for _ in range(200):
        base = rng.standard_normal(3000)
        rows = base + 1e-3 * rng.standard_normal((6, 3000))
        rejected += not check_innovations(rows).checks["whiteness"]
    assert rejected <= 3  # 0.2 expected at level 1e-3


def test_unknown_sensor_noise_checks_whiteness_only():
    rng = np.random.default_rng(5)
    out = check_innovations(rng.standard_normal(3000))
    assert set(out.checks) == {"whiteness"}
    with pytest.raises(ValueError, match="non-finite"):
        check_innovations(np.array([0.0, np.nan] * 100))
