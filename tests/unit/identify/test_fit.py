"""Point estimates (vbi_bayes.identify.fit) on the simulated paper data and on synthetic
functions. Measured errors are quoted next to each assertion."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from vbi_bayes.errors import ConfigError
from vbi_bayes.identify.fit import METHODS, fit
from vbi_bayes.identify.inverse import InverseProblem, Measurement


def _problem(ds, model, names, **kw):
    return InverseProblem(Measurement.from_dataset(ds, list(ds["channel"].values)), model, names,
                          **kw)  # fmt: skip


@pytest.fixture(scope="module")
def clean(sim, model):
    return _problem(sim.to_dataset(), model, ["EI", "rhoA"])


@pytest.fixture(scope="module")
def noisy(sim, model):
    ds = sim.to_dataset(dataclasses.replace(model.measurement, noise_percent=0.01, seed=7))
    return _problem(ds, model, ["EI", "rhoA"])


class Counting:
    """Wraps an objective, counting the sets and keeping every one evaluated."""

    def __init__(self, f):
        self.f, self.n, self.seen = f, 0, []

    def __call__(self, theta):
        theta = np.atleast_2d(theta)
        self.n += theta.shape[0]
        self.seen.append(theta.copy())
        return self.f(theta)


class Synthetic:
    """A stand-in for an InverseProblem: named parameters and a batched function."""

    def __init__(self, names, f):
        self.space = type("Space", (), {"names": tuple(names)})()
        self.f = f

    def __call__(self, theta):
        return self.f(np.atleast_2d(theta))


# --------------------------------------------------------------------------- paper data

# (method, options, accuracy asserted, measured error)
ONE_D = [
    ("secant-paper", None, 1e-6, "3e-9 (EI), 2e-10 (rhoA)"),
    ("secant", None, 1e-7, "1e-10"),
    ("local", None, 1e-7, "1e-12"),
    ("local", {"optimizer": "Powell"}, 1e-7, "2e-12"),
    ("local", {"optimizer": "Nelder-Mead"}, 1e-7, "0"),
    ("local", {"transform": "log"}, 1e-7, "4e-11"),
    ("global", None, 1e-7, "3e-13"),
    ("pso", None, 1e-7, "2e-12"),
]


@pytest.mark.parametrize(("method", "options", "tol", "measured"), ONE_D)
@pytest.mark.parametrize(("name", "x0", "x1"), [("EI", 0.7, 0.73), ("rhoA", 0.96, 0.98)])
def test_each_method_recovers_the_truth_on_clean_data(
    clean, method, options, tol, measured, name, x0, x1
):
    opts = dict(options or {})
    if method.startswith("secant"):
        opts["x1"] = x1
    r = fit(clean, [name], method=method, x0=[x0], options=opts, seed=1)
    assert r.names == (name,)
    assert abs(r.estimate[0] - 1.0) < tol, (r.estimate, r.message)
    assert r.converged, r.message
    assert r.objective < 1e-20  # J at a 10 % error: 1e-10 .. 1e-9
    assert r.evaluations > 0 and r.history.shape[1] == 2
    assert r.base == {name: pytest.approx(r.estimate[0]), ("rhoA" if name == "EI" else "EI"): 1.0}


def test_paper_secant_seeks_a_root_which_noisy_data_lack(noisy):
    r = fit(noisy, ["EI"], method="secant-paper", x0=[0.7])
    assert not r.converged
    assert "no root" in r.message


@pytest.mark.parametrize("method", ["secant", "local", "global", "pso"])
def test_minimisers_agree_on_noisy_data(noisy, method):
    r = fit(noisy, ["EI"], method=method, x0=[0.7], seed=2)
    # measured: 1.02451 with every minimiser (the noise moves the minimum by 2.5 %)
    assert r.converged, r.message
    assert r.estimate[0] == pytest.approx(1.02451, abs=2e-5)


def test_global_fit_of_EI_and_rhoA(clean, noisy):
    r = fit(clean, method="global", seed=0)
    assert r.names == ("EI", "rhoA")
    # measured: 1e-13 on both
    np.testing.assert_allclose(r.estimate, [1.0, 1.0], atol=1e-7)
    assert r.converged and r.evaluations < 5000
    rn = fit(noisy, method="global", seed=0)
    # measured: (1.02656, 1.02641): with noise, EI and rhoA move together (their ratio sets
    # the frequencies), both by 2.6 %
    np.testing.assert_allclose(rn.estimate, [1.02656, 1.02641], atol=1e-4)


def test_the_local_method_finds_the_local_minimum_of_its_basin(clean):
    # J(rhoA) has a local minimum at 1.165 next to the truth (see test_landscapes).
    r = fit(clean, ["rhoA"], method="local", x0=[1.12])
    assert r.estimate[0] == pytest.approx(1.165, abs=2e-3)
    g = fit(clean, ["rhoA"], method="pso", seed=4)
    assert g.estimate[0] == pytest.approx(1.0, abs=1e-7)


def test_evaluations_are_counted_and_bounds_respected(clean):
    for method in METHODS:
        counter = Counting(clean)
        r = fit(clean, ["EI"], method=method, bounds={"EI": (1.1, 1.4)}, x0=[1.3],
                objective=counter, seed=0)  # fmt: skip
        assert r.evaluations == counter.n, method
        seen = np.vstack(counter.seen)
        assert np.all(seen[:, 0] >= 1.1) and np.all(seen[:, 0] <= 1.4), method
        assert np.all(seen[:, 1] == 1.0), method  # rhoA held at its base
        assert 1.1 <= r.estimate[0] <= 1.4
        if method != "secant-paper":  # J has no root in the bounds: the paper's method fails
            assert r.estimate[0] == pytest.approx(1.1, abs=1e-6), method
            assert r.converged, (method, r.message)


@pytest.mark.parametrize("method", ["global", "pso"])
def test_seeded_determinism(clean, method):
    opts = {"polish": False, "max_iter": 25}
    a = fit(clean, method=method, seed=11, options=opts)
    b = fit(clean, method=method, seed=11, options=opts)
    c = fit(clean, method=method, seed=12, options=opts)
    np.testing.assert_array_equal(a.history, b.history)
    assert a.evaluations == b.evaluations
    assert not np.array_equal(a.history, c.history)


# --------------------------------------------------------------------------- synthetic


def test_printed_secant_cycles_around_the_minimum():
    """The update as printed in the paper (J_{k-1} in front) equals the usual secant step
    plus h_k - h_{k-1}: on J = (h - 1)^2 its iterates circle the root and never converge,
    while the usual form converges linearly (ratio 0.62)."""
    prob = Synthetic(["h"], lambda t: (t[:, 0] - 1.0) ** 2)
    printed = fit(prob, method="secant-paper", x0=[0.5], options={"form": "printed", "x1": 0.6})
    assert not printed.converged
    tail = printed.history[-20:, 0]
    assert np.abs(tail - 1.0).min() > 1e-3 and np.abs(tail - 1.0).max() > 0.1
    usual = fit(prob, method="secant-paper", x0=[0.5], options={"x1": 0.6})
    assert usual.converged and abs(usual.estimate[0] - 1.0) < 1e-6
    steps = np.abs(usual.history[2:12, 0] - 1.0) / np.abs(usual.history[1:11, 0] - 1.0)
    np.testing.assert_allclose(steps[3:], (np.sqrt(5) - 1) / 2, atol=0.02)


def test_global_methods_on_a_multimodal_function():
    def rastrigin(t):
        z = t - 0.3
        return 10 * z.shape[1] + np.sum(z**2 - 10 * np.cos(2 * np.pi * z), axis=1)

    prob = Synthetic(["a", "b", "c"], rastrigin)
    for method in ("global", "pso"):
        r = fit(prob, method=method, bounds=(-2.0, 2.0), seed=3,
                options={"n_particles": 64} if method == "pso" else None)  # fmt: skip
        np.testing.assert_allclose(r.estimate, 0.3, atol=1e-6, err_msg=method)
    local = fit(prob, method="local", bounds=(-2.0, 2.0), x0=[1.3, -1.2, 1.1])
    assert np.abs(local.estimate - 0.3).max() > 0.5  # stuck in a local minimum


def test_to_dict_is_json(clean):
    r = fit(clean, ["EI"], method="secant", x0=[0.8])
    d = json.loads(json.dumps(r.to_dict()))
    assert d["method"] == "secant" and d["names"] == ["EI"]
    assert d["estimate"]["EI"] == pytest.approx(1.0, abs=1e-7)
    assert d["evaluations"] == r.evaluations
    assert d["bounds"] == {"EI": [0.5, 1.5]}
    assert len(d["history"]) == len(r.history)


def test_fit_errors(clean):
    with pytest.raises(ConfigError, match="valid: secant-paper"):
        fit(clean, method="newton")
    with pytest.raises(ConfigError, match="fits one parameter"):
        fit(clean, method="secant")
    with pytest.raises(ConfigError, match="not a free parameter"):
        fit(clean, ["EI_1"])
    with pytest.raises(ConfigError, match="low < high"):
        fit(clean, ["EI"], bounds=(1.2, 1.1))
    with pytest.raises(ConfigError, match="outside the bounds"):
        fit(clean, ["EI"], x0=[2.0])
    with pytest.raises(ConfigError, match="unknown option 'popsiz'.*popsize"):
        fit(clean, method="global", options={"popsiz": 3})
    with pytest.raises(ConfigError, match="L-BFGS-B"):
        fit(clean, ["EI"], options={"optimizer": "BFGS"})
