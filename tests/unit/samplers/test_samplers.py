"""Engines and the multimodal machinery: the exact grid posterior against closed forms, the
mode-jump move's mode masses, the stuck-walker rule, the snooker move at scale 0.01, the case
built to fail, and the checkpoint rules (prelude reused, missing file refused)."""

from __future__ import annotations

import dataclasses
import json
import os
import signal

import emcee
import numpy as np
import pytest
import scipy.stats

from vbi_bayes.config import load_model
from vbi_bayes.errors import ConfigError
from vbi_bayes.posterior.build import build_posterior
from vbi_bayes.posterior.grid_check import compare_with_grid
from vbi_bayes.posterior.run import sample_posterior
from vbi_bayes.posterior.sampling import run_sampler
from vbi_bayes.posterior.settings import InferenceSettings, sampler_settings
from vbi_bayes.posterior.tree import build_tree
from vbi_bayes.priors.prior_set import PriorSet
from vbi_bayes.samplers import SAMPLERS, Target
from vbi_bayes.samplers.checkpoint import deferred_interrupt
from vbi_bayes.samplers.convergence import piled_at_bound, stuck_walkers
from vbi_bayes.samplers.emcee.moves import SnookerMove, mode_mixture
from vbi_bayes.samplers.emcee.sampler import SamplerSettings
from vbi_bayes.samplers.grid import grid_modes
from vbi_bayes.samplers.laplace import laplace_fit
from vbi_bayes.samplers.modes import modes_from_dataset, scan_modes

# 0.3 N(0, 0.02^2) + 0.7 N(1, 0.01^2): two narrow modes 50 sd apart
WEIGHTS, MEANS, SDS = np.array([0.3, 0.7]), np.array([0.0, 1.0]), np.array([0.02, 0.01])
PRIOR_1D = PriorSet({"x": "uniform:-1:2"})


def mixture(theta: np.ndarray) -> np.ndarray:
    x = theta[:, :1]
    return scipy.special.logsumexp(np.log(WEIGHTS) + scipy.stats.norm.logpdf(x, MEANS, SDS), axis=1)


def mixture_quantile(q: float) -> float:
    cdf = lambda x: np.sum(WEIGHTS * scipy.stats.norm.cdf(x, MEANS, SDS)) - q  # noqa: E731
    return scipy.optimize.brentq(cdf, -1, 2)


def test_grid_engine_1d_matches_closed_form():
    grid = SAMPLERS["grid"]
    result = grid.run(Target(mixture, PRIOR_1D), grid.settings({}), seed=0, progress=False)
    tree = build_tree(result, PRIOR_1D, seed=0, modes=grid_modes(result))
    masses = tree["modes"]["mass"].values
    locations = tree["modes"]["x_location"].values
    order = np.argsort(locations[:2])
    np.testing.assert_allclose(masses[:2][order], WEIGHTS, atol=1e-4)
    np.testing.assert_allclose(locations[:2][order], MEANS, atol=1e-6)
    np.testing.assert_allclose(tree["modes"]["x_sd"].values[:2][order], SDS, rtol=1e-3)
    w = result.weighted
    x, weight = w["x"].values, w["weight"].values
    np.testing.assert_allclose(np.sum(weight * x), WEIGHTS @ MEANS, atol=1e-5)
    draws = result.draws.ravel()
    for q in (0.05, 0.5, 0.95):
        ref = mixture_quantile(q)
        # equally weighted draws: quantile within a few binomial standard errors
        se = np.sqrt(q * (1 - q) / draws.size) / (np.exp(mixture(np.array([[ref]])))[0])
        assert abs(np.quantile(draws, q) - ref) < 4 * se + 1e-4


def test_grid_engine_2d_ridge_matches_gaussian():
    mean = np.array([1.0, 1.0])
    sd = np.array([0.002, 0.002])
    rho = 0.995
    cov = np.outer(sd, sd) * np.array([[1, rho], [rho, 1]])
    precision = np.linalg.inv(cov)

    def gauss(theta):
        d = theta - mean
        return -0.5 * np.einsum("ni,ij,nj->n", d, precision, d)

    priors = PriorSet({"a": "uniform:0.5:3", "b": "uniform:0.5:3"})
    grid = SAMPLERS["grid"]
    result = grid.run(Target(gauss, priors), grid.settings({}), seed=1, progress=False)
    w = result.weighted
    x = np.column_stack([w["a"].values, w["b"].values])
    weight = w["weight"].values
    m = weight @ x
    c = (x - m).T @ ((x - m) * weight[:, None])
    np.testing.assert_allclose(m, mean, atol=1e-6)
    np.testing.assert_allclose(c, cov, rtol=2e-3, atol=1e-12)
    assert result.checks["refined_mass"]


def test_grid_engine_refuses_three_parameters():
    priors = PriorSet({n: "uniform:0:1" for n in "abc"})
    grid = SAMPLERS["grid"]
    with pytest.raises(ConfigError, match="1 or 2 free parameters"):
        grid.run(Target(lambda t: np.zeros(len(t)), priors), grid.settings({}), seed=0)


@pytest.mark.slow
def test_mode_jumps_give_the_mode_masses_from_a_one_mode_start():
    # Every walker starts in the minor mode; DE moves alone cannot carry the last walker out
    # of a mode 50 sd wide of the other. With the scan's modes as jump proposals, the mass of
    # each mode comes out right.
    scan = scan_modes(lambda t: mixture(t) + PRIOR_1D.logpdf(t), PRIOR_1D, np.array([0.0]))
    assert len(scan.modes) == 2
    s = SamplerSettings(nwalkers=16, n_ensembles=2, max_steps=2000, min_steps=2000,
                        burn_in=200, progress=False, init="ball", init_center=[0.0],
                        init_scale=0.01)  # fmt: skip
    s = dataclasses.replace(s, jump=mode_mixture(scan.modes, PRIOR_1D))
    result = SAMPLERS["emcee"].run(Target(mixture, PRIOR_1D), s, seed=2, progress=False)
    tree = build_tree(result, PRIOR_1D, seed=2, scan=scan)
    modes = tree["modes"]
    major = int(np.argmin(np.abs(modes["x_location"].values[:2] - 1.0)))
    mass, mcse = float(modes["mass"][major]), float(modes["mass_mcse"][major])
    assert 0 < mcse < 0.03
    assert abs(mass - 0.7) < 3 * mcse
    assert tree.attrs["converged"] == 1, tree.attrs["checks"]


def test_stuck_walker_rule():
    rng = np.random.default_rng(0)
    ndim = 2
    lp = -0.5 * rng.chisquare(ndim, size=(32, 2000))
    assert stuck_walkers(lp, ndim).size == 0  # equilibrium walkers are never flagged
    lp[[3, 7]] -= 25.0  # two walkers 25 nats down, the whole run
    np.testing.assert_array_equal(stuck_walkers(lp, ndim), [3, 7])
    lp[11, :1000] -= 25.0  # a walker that came up in the first half is fine
    np.testing.assert_array_equal(stuck_walkers(lp, ndim), [3, 7])


def test_pile_up_at_a_prior_bound():
    rng = np.random.default_rng(1)
    lo, hi = np.array([0.5, 0.5]), np.array([3.0, 3.0])
    draws = np.column_stack([0.5 + rng.exponential(0.01, 4000), rng.normal(1.0, 0.05, 4000)])
    assert piled_at_bound(draws[None], lo, hi) == [(0, "lower")]
    flat = rng.uniform(0.5, 3.0, (1, 4000, 2))
    assert piled_at_bound(flat, lo, hi) == []


def test_snooker_move_is_unbiased_at_scale_001():
    # the uncorrected move (emcee <= 3.1.6, fixed upstream by emcee PR #531) is worst here:
    # variance ratio about 0.4
    scale, nwalkers, ndim, discard = 0.01, 32, 3, 500
    sampler = emcee.EnsembleSampler(
        nwalkers, ndim, lambda x: -0.5 * np.sum((x / scale) ** 2, 1), vectorize=True,
        moves=SnookerMove(),
    )  # fmt: skip
    sampler.random_state = np.random.RandomState(4).get_state()
    sampler.run_mcmc(scale * np.random.default_rng(4).normal(size=(nwalkers, ndim)), 2000)
    x = sampler.get_chain(discard=discard, flat=True) / scale
    tau = sampler.get_autocorr_time(discard=discard, tol=0).max()
    se_var = np.sqrt(2 * tau / len(x))
    np.testing.assert_array_less(np.abs(x.var(0) - 1.0), 5 * se_var)


def test_resume_needs_an_existing_checkpoint(tmp_path):
    s = SamplerSettings(nwalkers=8, n_ensembles=1, max_steps=10, min_steps=10,
                        checkpoint=tmp_path / "none.h5", resume=True, progress=False)  # fmt: skip
    with pytest.raises(ConfigError, match="does not exist"):
        run_sampler(mixture, PRIOR_1D, s)


def test_constant_likelihood_parameters_are_refused():
    for name in ("I_s", "d3"):
        with pytest.raises(ConfigError, match=f"'{name}'.*constant"):
            InferenceSettings(free=("EI", name)).validate()


@pytest.fixture(scope="module")
def noisy_03(model, sim):
    noisy = dataclasses.replace(model.measurement, noise_percent=0.3)
    return sim.to_dataset(noisy)


@pytest.mark.slow
def test_case_built_to_fail_is_caught(model, noisy_03, tmp_path, monkeypatch):
    # stretch move, walkers in a ball at the MAP: the walkers never leave the main mode, and
    # the scan's modes (about 10 % of the mass below rhoA 0.93) show it
    st = InferenceSettings(free=("rhoA",), priors={"rhoA": "uniform:0.5:3"}, sampler="emcee")
    post = build_posterior(noisy_03, model, st)
    run = dict(nwalkers=8, n_ensembles=2, max_steps=300, min_steps=300, moves="stretch",
               progress=False, checkpoint=tmp_path / "c.h5")  # fmt: skip
    tree = sample_posterior(post, sampler_settings(st, **run), model=model)
    assert tree.attrs["converged"] == 0
    checks = json.loads(tree.attrs["checks"])
    assert checks["mode_masses"] is False
    warnings = json.loads(tree.attrs["run_warnings"])
    assert any("do not move between modes" in w for w in warnings)
    modes = modes_from_dataset(tree["modes"].to_dataset(), ("rhoA",))
    below = [m for m in modes if m.location[0] < 0.93]
    assert below and all(m.location[0] > 0.5 for m in below)
    # a resume reuses the stored MAP and scan instead of recomputing them
    monkeypatch.setattr(type(post), "fit", lambda *a, **k: pytest.fail("MAP fit recomputed"))
    again = sample_posterior(post, sampler_settings(st, **run, resume=True), model=model)
    np.testing.assert_array_equal(again.posterior.rhoA.values, tree.posterior.rhoA.values)


def test_ctrl_c_waits_for_a_checkpoint_write():
    # Python's own Ctrl-C handler (another test or a plugin may have replaced it)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    done = []
    try:
        with pytest.raises(KeyboardInterrupt):
            with deferred_interrupt():
                os.kill(os.getpid(), signal.SIGINT)
                done.append("the write went on to its end")
        assert done
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, previous)


def test_grid_checkpoint_resume_evaluates_nothing(tmp_path):
    grid = SAMPLERS["grid"]
    path = tmp_path / "grid.npz"
    first = grid.run(Target(mixture, PRIOR_1D), grid.settings({}), seed=3, checkpoint=path)

    def must_not_run(theta):
        raise AssertionError("the grid was evaluated again")

    # only the resampled draws' log-likelihood is evaluated again: give it the real one,
    # but refuse any grid point
    calls = []

    def counting(theta):
        calls.append(len(theta))
        return mixture(theta)

    again = grid.run(Target(counting, PRIOR_1D), grid.settings({}), seed=3, checkpoint=path,
                     resume=True)  # fmt: skip
    assert sum(calls) == first.draws.size  # the draws only, no grid point
    np.testing.assert_array_equal(again.draws, first.draws)
    with pytest.raises(ConfigError, match="exists"):
        grid.run(Target(must_not_run, PRIOR_1D), grid.settings({}), seed=3, checkpoint=path)
    with pytest.raises(ConfigError, match="coarse_1d"):
        grid.run(Target(must_not_run, PRIOR_1D), grid.settings({"coarse_1d": 100}), seed=3,
                 checkpoint=path, resume=True)  # fmt: skip


@pytest.mark.slow
def test_auto_reproduces_the_grid_posterior_at_03(model, noisy_03):
    # issue 7's 0.3 % case (rhoA uniform:0.5:3: four modes of 1.7 to 90 %), on a reduced
    # budget; benchmarks/verify_multimodal.py runs it with the default settings
    st = InferenceSettings(
        free=("rhoA",),
        priors={"rhoA": "uniform:0.5:3"},
        sampler_options={"grid": {"coarse_1d": 1000, "fine_1d": 201, "chains": 2, "draws": 1000}},
    )
    post = build_posterior(noisy_03, model, st)
    grid = sample_posterior(post, sampler_settings(st, progress=False), model=model,
                            sampler="grid")  # fmt: skip
    assert np.sum(grid["modes"]["mass"].values > 0.01) >= 3
    # The tree tabulates the grid's own modes (not the scan's), with their draws' masses.
    found = json.loads(grid.attrs["modes_found"])
    assert grid["modes"].sizes["mode"] == len(found) + 1  # and the row of the rest
    np.testing.assert_allclose(
        grid["modes"]["rhoA_location"].values[:-1], [m["location"][0] for m in found]
    )
    run = dict(nwalkers=16, n_ensembles=2, max_steps=500, min_steps=500, progress=False)
    # the scan-informed emcee that auto was (auto now takes the grid for one parameter)
    auto = sample_posterior(post, sampler_settings(st, **run), model=model, sampler="mcmc")
    rows = compare_with_grid(grid, auto)
    assert all(r.ok for r in rows), [r for r in rows if not r.ok]
    assert len(rows) >= 7 and rows[0].mcse > 0  # four modes and three quantiles at least


def test_sampler_from_the_model_file():
    m = load_model("paper2021", ['inference.sampler="grid"', "inference.grid.coarse_1d=500"])
    st = InferenceSettings.from_model(m)
    assert st.sampler == "grid" and st.sampler_options == {"grid": {"coarse_1d": 500}}
    with pytest.raises(ConfigError, match=r"sampler: unknown 'bogus' \(valid: auto, emcee"):
        InferenceSettings.from_model(load_model("paper2021", ['inference.sampler="bogus"']))


def test_older_spellings_engine_key_and_sampler_table():
    """`engine = NAME` and the table [inference.sampler] (emcee's options) still read as
    `sampler = NAME` and [inference.emcee]; both spellings at once is an error."""
    m = load_model("paper2021", ['inference.engine="grid"', "inference.sampler.nwalkers=12"])
    st = InferenceSettings.from_model(m)
    assert st.sampler == "grid" and st.run_options == {"nwalkers": 12}
    new = load_model("paper2021", ['inference.sampler="grid"', "inference.emcee.nwalkers=12"])
    assert InferenceSettings.from_model(new) == st
    with pytest.raises(ConfigError, match=r"engine and sampler name the same choice"):
        InferenceSettings.from_model(
            load_model("paper2021", ['inference.engine="grid"', 'inference.sampler="emcee"'])
        )


@pytest.mark.parametrize("d", [2, 7])
def test_laplace_fit_newton_on_a_correlated_gaussian(d):
    """Newton on batched central differences: a quadratic log density is climbed in one step
    (a handful of batched calls instead of Nelder-Mead's hundreds), location and covariance
    exact to the differences' roundoff."""
    rng = np.random.default_rng(d)
    A = rng.standard_normal((d, d))
    cov = A @ A.T * 1e-4 + np.eye(d) * 1e-6
    precision, m = np.linalg.inv(cov), 1 + 0.01 * rng.standard_normal(d)
    calls = []

    def log_density(X):
        calls.append(len(X))
        r = np.atleast_2d(X) - m
        return 5e4 - 0.5 * np.einsum("ni,ij,nj->n", r, precision, r)

    fit = laplace_fit(log_density, m + 0.003, (np.full(d, 0.5), np.full(d, 1.5)))
    assert len(calls) <= 6
    assert np.all(np.abs(fit.location - m) < 1e-5 * np.sqrt(np.diag(cov)).max())
    assert np.abs(fit.covariance - cov).max() < 1e-3 * np.abs(cov).max()
    assert abs(fit.log_density - 5e4) < 1e-8


def test_laplace_fit_resolves_a_direction_far_flatter_than_the_others():
    """The tyre dampings' shape (closed form): EI, rhoA (multipliers, sd 2e-3) and c_u1,
    c_u2 ~ 1000 N s/m whose difference has sd 2.2e-4 N s/m and common value 4.3 N s/m, the
    log density offset by 6.4e4 (a record's log-likelihood) and rough at 1e-4 nats (the
    Kalman filters' roundoff over 10^4 steps: 1.6e-9 of it). Coordinate differences of
    1e-5 relative (0.01 N s/m) see the roughness as curvature and give the common sd a
    fraction of 4.3 N s/m (0.13-0.3 on the real record); re-measured along the principal
    axes, each at its own scale, it is right to 1 %."""
    rot = np.sqrt(0.5) * np.array([[1.0, 1.0], [1.0, -1.0]])  # (common, difference) axes
    cov = np.zeros((4, 4))
    cov[:2, :2] = [[4e-6, 3e-6], [3e-6, 4e-6]]
    cov[2:, 2:] = rot @ np.diag([2 * 4.3**2, 2 * 2.2e-4**2]) @ rot.T
    cov[0, 2] = cov[2, 0] = cov[0, 3] = cov[3, 0] = 0.5 * 2e-3 * 4.3  # EI with the common c_u
    precision, m = np.linalg.inv(cov), np.array([1.0, 1.0, 996.0, 996.0])

    def log_density(X):
        r = np.atleast_2d(X) - m
        rough = 1e-4 * np.sin(1e6 * (np.atleast_2d(X) @ [1.3, 1.7, 0.9e-3, 1.1e-3]))
        return 6.4e4 - 0.5 * np.einsum("ni,ij,nj->n", r, precision, r) + rough

    old = laplace_fit(log_density, m, polish=False, principal=False)
    new = laplace_fit(log_density, m, polish=False)
    sd_old, sd_new = np.sqrt(np.diag(old.covariance)), np.sqrt(np.diag(new.covariance))
    print(
        f"\n[laplace] common c_u sd: coordinate differences {sd_old[2]:.3g}, principal axes "
        f"{sd_new[2]:.4g} (truth 4.3)"
    )
    assert sd_old[2] < 0.5 * 4.3  # the failure: a fraction of the sd
    np.testing.assert_allclose(sd_new, np.sqrt(np.diag(cov)), rtol=0.01)
    np.testing.assert_allclose(new.covariance[0, 2], cov[0, 2], rtol=0.02)


def test_laplace_fit_falls_back_where_newton_cannot_work():
    """Where Newton cannot go on, Nelder-Mead does, as before: from the convex flank of a bump
    (log p = exp(-(x - 1)^2 / 0.02), at x = 1.3 the Hessian of -log p is negative) the fit
    still reaches the maximum at 1; a maximum only on the box's edge is refused (None)."""

    def bump(X):
        return np.exp(-((np.atleast_2d(X)[:, 0] - 1.0) ** 2) / 0.02)

    fit = laplace_fit(bump, np.array([1.3]))
    assert fit is not None and abs(fit.location[0] - 1.0) < 1e-4
    assert abs(fit.covariance[0, 0] - 0.01) < 1e-6  # -d2/dx2 log p = 2 / 0.02 at the top
    box = (np.array([0.5]), np.array([1.5]))
    assert laplace_fit(lambda X: -np.atleast_2d(X)[:, 0], np.array([0.7]), box) is None


def test_grid_coarse_error_estimates_the_midpoint_rule_error():
    """coarse_error bounds the midpoint rule's actual error on a 1-D Gaussian: resolved
    (sd = 20 cells) it is below the tolerance and above the true error; at sd = 0.6 cells it
    flags the grid (> 1 %), conservatively: a Gaussian's midpoint sum is still within 2e-3."""
    from vbi_bayes.samplers.grid import COARSE_TOLERANCE, coarse_error

    n, h = 200, 1.0 / 200
    x = (np.arange(n) + 0.5) * h
    for sd, resolved in ((20 * h, True), (0.6 * h, False)):
        mu = 0.5 + 0.3 * h  # off a grid point
        lp = -0.5 * ((x - mu) / sd) ** 2 - np.log(sd * np.sqrt(2 * np.pi))
        true_error = abs(np.exp(lp).sum() * h - 1.0)
        est = coarse_error(lp, np.ones(n, bool), h, 0.0)  # log_total 0: the exact mass 1
        assert (est < COARSE_TOLERANCE) is resolved
        if resolved:
            assert true_error < est < 10 * COARSE_TOLERANCE
        else:
            assert est > 0.01  # the rule's error is no longer small: flagged
