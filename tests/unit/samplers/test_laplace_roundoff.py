"""Newton's maximum of a log density of millions of nats (a campaign of 200 passes): its
roundoff noise swamps the curvature that steps of 1e-5 see, and the steps must grow."""

import numpy as np

from vbi_bayes.samplers.laplace import ascend, laplace_fit

SD = np.array([0.015, 0.02])
PEAK = np.array([0.97, 1.01])
LEVEL = 6.4e6  # |log density| of the 200-pass campaign of benchmarks/bench_campaign.py


def noisy_gaussian(calls: list[int]):
    """log p = LEVEL - 0.5 |(x - PEAK) / SD|^2 + a deterministic 'roundoff' of +-1e-6 nats
    (the 200-pass likelihood's, measured): a hash of x's bits, as rough at every scale as
    roundoff is, and a function of x alone."""

    def log_p(X: np.ndarray) -> np.ndarray:
        X = np.ascontiguousarray(np.atleast_2d(X), dtype=float)
        calls[0] += len(X)
        z = (X - PEAK) / SD
        bits = X.view(np.uint64)
        with np.errstate(over="ignore"):
            mixed = bits[:, 0] * np.uint64(0x9E3779B97F4A7C15) ^ bits[:, 1] * np.uint64(
                0xBF58476D1CE4E5B9
            )
        jitter = 2e-6 * ((mixed >> np.uint64(11)).astype(float) / 2.0**53 - 0.5)
        return -LEVEL - 0.5 * np.sum(z * z, axis=1) + jitter

    return log_p


def test_newton_grows_its_steps_over_roundoff():
    calls = [0]
    x = ascend(noisy_gaussian(calls), np.array([1.0, 1.0]), (np.full(2, 0.5), np.full(2, 1.5)))
    # within 1e-3 sd of the peak, by Newton steps (a few batches of 9 points), not the
    # thousands of single evaluations of a Nelder-Mead fallback
    assert np.all(np.abs(x - PEAK) / SD < 1e-3)
    assert calls[0] < 300


def test_laplace_fit_sd_over_roundoff():
    fit = laplace_fit(noisy_gaussian([0]), np.array([1.0, 1.0]),
                      (np.full(2, 0.5), np.full(2, 1.5)))  # fmt: skip
    assert fit is not None
    np.testing.assert_allclose(np.sqrt(np.diag(fit.covariance)), SD, rtol=1e-3)


def test_laplace_fit_over_roundoff_without_polish():
    # at this point steps of 1e-5 see a negative definite Hessian (roundoff: eigenvalues -1e4
    # and -284 where the truth is 4444 and 2500): the fit grows them rather than report no
    # regular maximum (the Gaussian's curvature is the same everywhere)
    fit = laplace_fit(noisy_gaussian([0]), np.array([0.975, 1.0]),
                      (np.full(2, 0.5), np.full(2, 1.5)), polish=False)  # fmt: skip
    assert fit is not None
    np.testing.assert_allclose(np.sqrt(np.diag(fit.covariance)), SD, rtol=1e-3)


def test_laplace_fit_on_a_bound_does_not_raise():
    """A climb ending on the box's edge (a support spring piled at k_rot = 0 in a model-error
    study at 0.1 %): the principal-axes re-measure has no room for its steps there and is
    skipped (the coordinate Hessian stands), where its zero-length steps raised 'Singular
    matrix' and stopped four replicates of 20."""

    def log_p(X):
        X = np.atleast_2d(X)
        return -0.5 * np.sum(((X - [0.5, -0.1]) / [0.1, 0.2]) ** 2, axis=1)

    box = (np.zeros(2), np.ones(2))
    fit = laplace_fit(log_p, np.array([0.5, 0.0]), box, polish=False, scaled_steps=True)
    assert fit is None or np.all(np.linalg.eigvalsh(fit.covariance) > 0.0)
    fit = laplace_fit(log_p, np.array([0.5, 0.4]), (np.zeros(2) - 1.0, np.ones(2)),
                      scaled_steps=True)  # fmt: skip
    np.testing.assert_allclose(fit.location, [0.5, -0.1], atol=1e-6)
    np.testing.assert_allclose(np.sqrt(np.diag(fit.covariance)), [0.1, 0.2], rtol=1e-4)
