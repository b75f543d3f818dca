"""Free channel gains and delay_body on the fast path (issue 19; `identify.sensor_map`,
`likelihood.sensor_interpolated`), against the per-set path (each set's own map and noise model,
`sensor_path="reference"`), the slow reference:

- the residual is affine in the channels' scales s_c = g0_c / g_c: the map's terms give each
  set's own map's residual at random gains (two free), the bridge's part included;
- so is it in the delay's taps: the body channels alone at whole-sample shifts give each
  set's own map's residual at delays over the default range, whole samples and fractions;
- the interpolated Q gives the per-set path's log-likelihood to 1e-9 of its size on random
  sets (one gain free, two, delay_body), a set outside the range takes the per-set path, and
  a non-physical one gives -inf;
- the barycentric interpolation is exact on polynomials of degree below its nodes.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from vbi_bayes.config import load_model, model_to_dict, parse_model
from vbi_bayes.errors import ConfigError
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.identify.sensor_map import DelayResidualMap, GainResidualMap, sensor_objective
from vbi_bayes.likelihood.sensor_interpolated import barycentric_matrix, chebyshev_nodes
from vbi_bayes.likelihood.whitened import WhitenedLikelihood
from vbi_bayes.posterior.model_checks import whitened_innovations
from vbi_bayes.simulation import simulate


def short_model(**measurement):
    d = model_to_dict(load_model("paper2021"))
    d["scenario"].update(dt=0.0025, duration=6.0)
    d["measurement"].update(measurement)
    return parse_model(d)


@pytest.fixture(scope="module")
def record():
    """0.01 % uniform noise on a record with gains 1.02 (z_s1) and 0.97 (z_u2); the nominal
    model assumes exact gains."""
    sim = simulate(short_model(gain_z_s1=1.02, gain_z_u2=0.97, noise_percent=0.01, seed=3),
                   warn=False)  # fmt: skip
    ds = sim.to_dataset()
    meas = Measurement.from_dataset(ds, list(sim.vehicle.dof_names))
    return short_model(), meas, float(ds.attrs["noise_amplitude"]) / np.sqrt(3.0)


def random_sets(rng, n, n_gains, spread=0.15):
    bridge = 1.0 + 0.003 * rng.standard_normal((n, 2))
    return np.hstack([bridge, rng.uniform(1 - spread, 1 + spread, (n, n_gains))])


def test_residual_is_affine_in_the_channel_scales(record):
    model, meas, _ = record
    problem = InverseProblem(meas, model, ["EI", "rhoA", "gain_z_s1", "gain_z_u2"])
    gm = GainResidualMap(problem)
    theta = random_sets(np.random.default_rng(1), 4, 2)
    mine = gm.residual(theta[:, :2], gm.coefficients(gm.scales(theta[:, 2:])))
    for b, t in enumerate(theta):
        sub = problem.sensor_problem({"gain_z_s1": t[2], "gain_z_u2": t[3]})
        ref = sub.residual(t[None, :2])[0]
        err = np.max(np.abs(mine[b] - ref)) / np.max(np.abs(ref))
        on = np.max(np.abs(mine[b, gm.bridge_points] - ref[gm.bridge_points]))
        print(f"gains {t[2]:.3f}, {t[3]:.3f}: max |diff| {err:.2g} of max |e| (bridge {on:.2g})")
        assert err < 1e-10


@pytest.mark.parametrize("names", [["gain_z_s1"], pytest.param(
    ["gain_z_s1", "gain_z_u2"], marks=pytest.mark.slow)], ids=["one", "two"])  # fmt: skip
def test_fast_gain_likelihood_is_the_per_set_one(record, names):
    model, meas, sigma = record
    free = ["EI", "rhoA", *names]
    fast = WhitenedLikelihood(InverseProblem(meas, model, free), sigma)
    ref = WhitenedLikelihood(InverseProblem(meas, model, free), sigma, sensor_path="reference")
    assert fast._fast_sensor is not None and ref._fast_sensor is None
    rng = np.random.default_rng(7)
    theta = random_sets(rng, 12, len(names))
    theta[0, 2:] = [1.02, 0.97][: len(names)]  # the truth
    theta[1, 2] = 1.3  # outside the interpolation's range: the per-set path
    theta[2, 0] = -1.0  # non-physical
    a, b = fast(theta), ref(theta)
    assert np.isneginf(a[2]) and np.isneginf(b[2])
    ok = np.isfinite(b)
    scale = np.maximum(np.abs(b[ok]), fast.problem.space.ndim + fast._nominal.n)
    rel = np.abs(a[ok] - b[ok]) / scale
    print(f"{names}: log L {b[ok].min():.4g}..{b[ok].max():.4g}, max |diff| / |log L| "
          f"{rel.max():.2g}; outside the range: {a[1] - b[1]:.2g}")  # fmt: skip
    assert rel.max() < 1e-9
    assert a[1] == b[1]


def test_barycentric_interpolation_is_exact_on_polynomials():
    nodes, weights = chebyshev_nodes(0.8, 1.25, 6)
    poly = np.polynomial.Polynomial([0.3, -2.0, 1.5, 0.7, -0.2, 0.05])
    x = np.r_[np.linspace(0.8, 1.25, 9), nodes[2]]
    w = barycentric_matrix(x, nodes, weights)
    np.testing.assert_allclose(w @ poly(nodes), poly(x), rtol=1e-13)
    assert np.array_equal(w[-1], np.eye(6)[2])


def test_sensor_path_is_checked(record):
    model, meas, sigma = record
    with pytest.raises(ConfigError, match="sensor_path"):
        WhitenedLikelihood(InverseProblem(meas, model, ["EI", "gain_z_s1"]), sigma,
                           sensor_path="slow")  # fmt: skip
    # speed_scale free: the per-set path
    lik = WhitenedLikelihood(InverseProblem(meas, dataclasses.replace(model),
                                            ["EI", "speed_scale"]), sigma)  # fmt: skip
    assert lik._fast_sensor is None


@pytest.fixture(scope="module")
def delayed():
    """0.01 % uniform noise on a record whose body channels lag by 5 ms (2 samples)."""
    sim = simulate(short_model(delay_body=0.005, noise_percent=0.01, seed=4), warn=False)
    ds = sim.to_dataset()
    meas = Measurement.from_dataset(ds, list(sim.vehicle.dof_names))
    return short_model(), meas, float(ds.attrs["noise_amplitude"]) / np.sqrt(3.0)


def delay_sets(rng, n):
    """Bridge multipliers near 1, delays over the default range: whole samples (dt 2.5 ms)
    and fractions, the truth and the range's ends."""
    delay = np.r_[0.005, 0.0, 0.02, 0.0075, rng.uniform(0.0, 0.02, n - 4)]
    return np.column_stack([1.0 + 0.003 * rng.standard_normal((n, 2)), delay])


def test_delay_residual_is_affine_in_the_taps(delayed):
    model, meas, _ = delayed
    problem = InverseProblem(meas, model, ["EI", "rhoA", "delay_body"])
    dm = DelayResidualMap(problem)
    theta = delay_sets(np.random.default_rng(2), 5)
    _, c = dm.variables({"delay_body": theta[:, 2]})
    mine = dm.residual(theta[:, :2], c)
    for b, t in enumerate(theta):
        ref = problem.sensor_problem({"delay_body": t[2]}).residual(t[None, :2])[0]
        err = np.max(np.abs(mine[b] - ref)) / np.max(np.abs(ref))
        print(f"delay {t[2]:.5f}: max |diff| {err:.2g} of max |e|")
        assert err < 1e-10


def test_fast_delay_likelihood_is_the_per_set_one(delayed):
    model, meas, sigma = delayed
    free = ["EI", "rhoA", "delay_body"]
    fast = WhitenedLikelihood(InverseProblem(meas, model, free), sigma)
    ref = WhitenedLikelihood(InverseProblem(meas, model, free), sigma, sensor_path="reference")
    assert isinstance(fast._fast_sensor.map, DelayResidualMap)
    theta = delay_sets(np.random.default_rng(5), 10)
    theta[-1, 2] = 0.021  # beyond the terms: the per-set path
    a, b = fast(theta), ref(theta)
    scale = np.maximum(np.abs(b), fast.problem.space.ndim + fast._nominal.n)
    rel = np.abs(a - b) / scale
    print(f"delay: log L {b.min():.4g}..{b.max():.4g}, max |diff| / |log L| {rel.max():.2g}")
    assert rel.max() < 1e-9 and a[-1] == b[-1]


@pytest.mark.parametrize("case", ["gain", "delay"])
def test_fast_objective_is_the_per_set_one(record, delayed, case):
    """`identify.fit`'s J with a gain or the delay free (`sensor_map.SensorObjective`): the
    per-set path's J to 1e-10 on random sets; a delay beyond the terms takes that path."""
    model, meas, _ = record if case == "gain" else delayed
    name = "gain_z_s1" if case == "gain" else "delay_body"
    problem = InverseProblem(meas, model, ["EI", "rhoA", name])
    fast = sensor_objective(problem)
    rng = np.random.default_rng(8)
    theta = random_sets(rng, 8, 1) if case == "gain" else delay_sets(rng, 8)
    theta[-1, 2] = 0.021 if case == "delay" else 1.4
    theta[0, 0] = -1.0  # non-physical
    mine, ref = fast(theta), problem.objective(theta)
    assert np.isinf(mine[0]) and np.isinf(ref[0])
    print(f"{case}: J {ref[1:].min():.3g}..{ref[1:].max():.3g}, max rel diff "
          f"{np.max(np.abs(mine[1:] / ref[1:] - 1)):.2g}")  # fmt: skip
    np.testing.assert_allclose(mine[1:], ref[1:], rtol=1e-10)


def test_model_checks_whiten_each_sets_own_map():
    """speed_scale free: the model checks' innovations are whitened on each set's own map
    (its grid moves with the speed; whitening it on the nominal one failed on the grid's
    size): at the true speed_scale their sd is the noise's (1.009), 1 % off it is 2.6."""
    sim = simulate(short_model(speed_scale=1.01, noise_percent=0.01, seed=2), warn=False)
    ds = sim.to_dataset()
    meas = Measurement.from_dataset(ds, list(sim.vehicle.dof_names))
    sigma = float(ds.attrs["noise_amplitude"]) / np.sqrt(3.0)
    lik = WhitenedLikelihood(InverseProblem(meas, short_model(), ["EI", "speed_scale"]), sigma)
    nu = whitened_innovations(lik, np.array([[1.0, 1.01], [1.0, 1.0101]]))
    sd = np.std(nu, axis=1) / sigma
    print(f"innovation sd / sigma: {sd}")
    assert abs(sd[0] - 1.0) < 0.05 and sd[1] > 2.0
