"""run_sampler on analytic targets: accuracy, determinism, convergence stop, checkpoint
kill/resume, the output tree and its file round trip, and settings validation."""

import json
import math

import emcee
import h5py
import numpy as np
import pytest
import xarray as xr

from vbi_bayes.errors import ConfigError, DataError
from vbi_bayes.posterior.files import load_posterior, posterior_samples, save_posterior, truths
from vbi_bayes.posterior.sampling import RUN_ATTRS, SamplerSettings, SnookerMove, run_sampler
from vbi_bayes.priors.prior_set import PriorSet
from vbi_bayes.samplers.emcee.checkpoint import EmceeCheckpoint

MEAN = np.array([1.0, -1.0])
COV = np.array([[1.0, 0.8], [0.8, 2.0]])
PRECISION = np.linalg.inv(COV)
WIDE = PriorSet({"a": "uniform:-20:20", "b": "uniform:-20:20"})


def gaussian(theta: np.ndarray) -> np.ndarray:
    d = theta - MEAN
    return -0.5 * np.einsum("ni,ij,nj->n", d, PRECISION, d)


def settings(**kwargs) -> SamplerSettings:
    """Short fixed-length runs unless a test says otherwise."""
    base = dict(nwalkers=8, max_steps=200, min_steps=200, burn_in=0, progress=False, n_ensembles=1)
    return SamplerSettings(**{**base, **kwargs})


def data_groups(tree: xr.DataTree) -> dict[str, xr.Dataset]:
    return {g: tree[g].to_dataset() for g in ("posterior", "sample_stats", "prior")}


def assert_same_chains(tree_a: xr.DataTree, tree_b: xr.DataTree) -> None:
    for group, ds in data_groups(tree_a).items():
        xr.testing.assert_identical(ds.drop_attrs(), tree_b[group].to_dataset().drop_attrs())


def test_gaussian_mean_and_covariance():
    tree = run_sampler(
        gaussian, WIDE, settings(nwalkers=32, max_steps=2000, min_steps=1500, burn_in=300)
    )
    names, x = posterior_samples(tree)
    assert names == ["a", "b"]
    ess = len(x) / max(json.loads(tree.attrs["tau"]).values())
    se_mean = np.sqrt(np.diag(COV) / ess)
    np.testing.assert_array_less(np.abs(x.mean(0) - MEAN), 5 * se_mean)
    # standard error of a sample covariance of a Gaussian
    var = np.diag(COV)
    se_cov = np.sqrt((np.outer(var, var) + COV**2) / ess)
    np.testing.assert_array_less(np.abs(np.cov(x.T) - COV), 5 * se_cov)


def test_bimodal_weights_with_de_snooker():
    # 0.3 N(0, 1) + 0.7 N(6, 1): modes 6 sd apart
    def mixture(theta):
        x = theta[:, 0]
        return np.logaddexp(np.log(0.3) - 0.5 * x**2, np.log(0.7) - 0.5 * (x - 6.0) ** 2)

    priors = PriorSet({"x": "uniform:-10:16"})
    tree = run_sampler(
        mixture, priors, settings(nwalkers=32, max_steps=3000, min_steps=3000, burn_in=300)
    )
    _, x = posterior_samples(tree)
    assert abs(np.mean(x[:, 0] > 3.0) - 0.7) < 0.1


def test_snooker_move_is_unbiased():
    # emcee 3.1.6's own DESnookerMove gives this target a variance of about 0.78
    nwalkers, ndim, discard = 32, 3, 500
    sampler = emcee.EnsembleSampler(
        nwalkers, ndim, lambda x: -0.5 * np.sum(x**2, 1), vectorize=True, moves=SnookerMove()
    )
    sampler.random_state = np.random.RandomState(3).get_state()
    sampler.run_mcmc(np.random.default_rng(3).normal(size=(nwalkers, ndim)), 2000)
    x = sampler.get_chain(discard=discard, flat=True)
    tau = sampler.get_autocorr_time(discard=discard, tol=0).max()
    se_var = np.sqrt(2 * tau / len(x))
    np.testing.assert_array_less(np.abs(x.var(0) - 1.0), 5 * se_var)
    np.testing.assert_array_less(np.abs(x.mean(0)), 5 * np.sqrt(tau / len(x)))


def test_same_seed_same_tree_other_seed_differs():
    a = run_sampler(gaussian, WIDE, settings(n_ensembles=2))
    b = run_sampler(gaussian, WIDE, settings(n_ensembles=2))
    assert_same_chains(a, b)
    varying = {"created", "wall_s"}
    assert {k: v for k, v in a.attrs.items() if k not in varying} == {
        k: v for k, v in b.attrs.items() if k not in varying
    }
    c = run_sampler(gaussian, WIDE, settings(n_ensembles=2, seed=1))
    assert not np.array_equal(a.posterior.a.values, c.posterior.a.values)
    assert not np.array_equal(a.prior.a.values, c.prior.a.values)


def test_ensembles_become_chains():
    tree = run_sampler(gaussian, WIDE, settings(n_ensembles=2))
    assert tree.posterior.sizes == {"chain": 16, "draw": 200}
    assert tree.sample_stats.sizes == {"chain": 16, "draw": 200}
    assert tree.prior.sizes == {"chain": 1, "draw": 4000}
    assert json.loads(tree.attrs["steps"]) == [200, 200]
    assert len(json.loads(tree.attrs["tau_per_ensemble"])) == 2
    assert len(json.loads(tree.attrs["acceptance_fraction"])) == 16
    # two independent ensembles: their first draws differ
    first = tree.posterior.a.values[:, 0]
    assert not np.array_equal(first[:8], first[8:])
    # the blobs: lp = log_likelihood + log_prior, log_prior of the uniform box
    stats = tree.sample_stats
    np.testing.assert_allclose(stats.lp, stats.log_likelihood + stats.log_prior)
    np.testing.assert_allclose(stats.log_prior, -2 * np.log(40.0))


def test_early_stop_on_easy_target():
    tree = run_sampler(
        gaussian,
        WIDE,
        settings(
            nwalkers=16,
            max_steps=5000,
            min_steps=200,
            check_interval=100,
            burn_in=None,
            n_ensembles=2,
            stop="tau",
        ),
    )
    steps = json.loads(tree.attrs["steps"])[0]
    assert tree.attrs["converged"] == 1
    assert all(json.loads(tree.attrs["checks"]).values())
    assert max(json.loads(tree.attrs["rhat_ensembles"]).values()) < 1.01
    assert steps < 5000
    tau = max(json.loads(tree.attrs["tau"]).values())
    assert steps > 50 * tau
    assert tree.attrs["burn_in"] == min(int(np.ceil(2 * tau)), steps // 2)
    assert tree.posterior.sizes["draw"] == steps - tree.attrs["burn_in"]


def test_max_steps_without_convergence():
    tree = run_sampler(
        gaussian, WIDE, settings(max_steps=300, min_steps=100, tau_factor=1e6, stop="tau")
    )
    assert tree.attrs["converged"] == 0
    assert json.loads(tree.attrs["steps"]) == [300]


class Killer:
    """A log-likelihood that dies (like Ctrl-C) after `calls` calls."""

    def __init__(self, calls: int) -> None:
        self.calls = calls

    def __call__(self, theta: np.ndarray) -> np.ndarray:
        self.calls -= 1
        if self.calls < 0:
            raise KeyboardInterrupt
        return gaussian(theta)


def saved_chains(path, n_ensembles: int) -> list[np.ndarray]:
    return [
        emcee.backends.HDFBackend(str(path), name=f"ensemble_{k}", read_only=True).get_chain()
        for k in range(n_ensembles)
    ]


def test_kill_and_resume(tmp_path):
    run = dict(n_ensembles=2, check_interval=50)
    reference = run_sampler(gaussian, WIDE, settings(**run, checkpoint=tmp_path / "ref.h5"))

    path = tmp_path / "run.h5"
    with pytest.raises(KeyboardInterrupt):
        run_sampler(Killer(300), WIDE, settings(**run, checkpoint=path))
    saved = saved_chains(path, 2)
    assert all(0 < len(c) < 200 for c in saved)

    with pytest.raises(ConfigError, match="--resume"):
        run_sampler(gaussian, WIDE, settings(**run, checkpoint=path))
    with pytest.raises(ConfigError, match="seed"):
        run_sampler(gaussian, WIDE, settings(**run, seed=5, checkpoint=path, resume=True))

    resumed = run_sampler(gaussian, WIDE, settings(**run, checkpoint=path, resume=True))
    assert json.loads(resumed.attrs["steps"]) == [200, 200]
    theta = np.stack([resumed.posterior.a.values, resumed.posterior.b.values], -1)
    for k, chain in enumerate(saved):
        # posterior chains are walkers: (walker, step, dim) vs emcee's (step, walker, dim)
        np.testing.assert_array_equal(
            theta[8 * k : 8 * (k + 1), : len(chain)], chain.swapaxes(0, 1)
        )
    # emcee stores its random state with every step, so resuming is exact
    assert_same_chains(resumed, reference)
    # the interrupted session's work is counted too
    assert resumed.attrs["evaluations"] >= reference.attrs["evaluations"]

    def must_not_run(theta):
        raise AssertionError("a finished run was sampled again")

    rebuilt = run_sampler(must_not_run, WIDE, settings(**run, checkpoint=path, resume=True))
    assert_same_chains(rebuilt, reference)

    # killed in the very first log-likelihood call, before any step was saved
    early = tmp_path / "early.h5"
    with pytest.raises(KeyboardInterrupt):
        run_sampler(Killer(0), WIDE, settings(**run, checkpoint=early))
    resumed = run_sampler(gaussian, WIDE, settings(**run, checkpoint=early, resume=True))
    assert_same_chains(resumed, reference)


def _on_disk(path, name="ensemble_0") -> int:
    """Steps of a checkpoint group as the file holds them (h5py, not the backend)."""
    with h5py.File(path, "r") as f:
        return int(f[name].attrs["iteration"])


def _blobbed(theta: np.ndarray) -> np.ndarray:
    return np.column_stack([gaussian(theta), gaussian(theta), np.zeros(len(theta))])


def test_checkpoint_buffers_steps_reads_see_them_and_a_kill_loses_only_those(tmp_path):
    def sampler(backend):
        s = emcee.EnsembleSampler(8, 2, _blobbed, vectorize=True, backend=backend)
        s.random_state = np.random.RandomState(np.random.MT19937(4)).get_state()
        return s

    start = np.random.default_rng(1).normal(size=(8, 2))
    reference = sampler(emcee.backends.Backend())
    reference.run_mcmc(start, 40)

    path = tmp_path / "c.h5"
    store = EmceeCheckpoint(path, {"run": 1}, resume=False, flush_s=math.inf)
    buffered = sampler(store.backend(0))
    buffered.run_mcmc(start, 30)
    assert _on_disk(path) == 0  # the 30 steps wait in memory
    np.testing.assert_array_equal(buffered.get_chain(), reference.get_chain()[:30])
    assert _on_disk(path) == 30  # reading wrote them first
    buffered.run_mcmc(None, 10)
    assert _on_disk(path) == 30  # killed here, these 10 steps would be lost; the file resumes:
    again = sampler(EmceeCheckpoint(path, {"run": 1}, resume=True).backend(0))
    assert again.iteration == 30
    again.run_mcmc(again.get_last_sample(), 10)
    for name in ("chain", "log_prob", "blobs"):
        np.testing.assert_array_equal(again.get_value(name), reference.get_value(name))
    np.testing.assert_array_equal(again.backend.accepted, reference.backend.accepted)

    buffered.backend._pending.clear()  # (the killed process is gone with its memory)

    ended = EmceeCheckpoint(tmp_path / "end.h5", {}, resume=False, flush_s=math.inf)
    sampler(ended.backend(0)).run_mcmc(start, 5)
    ended.record(7, 1.5)  # the run's end writes what waits
    assert _on_disk(ended.path) == 5
    every = tmp_path / "every.h5"
    sampler(EmceeCheckpoint(every, {}, resume=False, flush_s=0.0).backend(0)).run_mcmc(start, 5)
    assert _on_disk(every) == 5


def test_output_attrs_and_file_round_trip(tmp_path):
    observed = xr.Dataset({"acc": ("time", np.linspace(0.0, 1.0, 5))})
    extra = {"model_toml": "[bridge]\nspan = 20.0\n", "truths": json.dumps({"a": 1.0, "b": -1.0})}
    tree = run_sampler(gaussian, WIDE, settings(), attrs=extra, observed=observed)
    assert set(RUN_ATTRS) <= set(tree.attrs)
    for key, value in tree.attrs.items():
        assert isinstance(value, (str, int, float)), key
    for key in ("free_parameters", "priors", "steps", "tau", "tau_per_ensemble"):
        json.loads(tree.attrs[key])
    assert PriorSet.from_spec(json.loads(tree.attrs["priors"])) == WIDE
    assert tree.attrs["model_toml"] == extra["model_toml"]
    assert tree.attrs["evaluations"] > 0
    xr.testing.assert_identical(tree["observed_data"].to_dataset(), observed)

    path = save_posterior(tree, tmp_path / "out" / "posterior.nc")
    assert [p.name for p in path.parent.iterdir()] == ["posterior.nc"]  # no temp file left
    loaded = load_posterior(path)
    assert loaded.identical(tree)
    assert truths(loaded) == {"a": 1.0, "b": -1.0}
    names, x = posterior_samples(loaded)
    assert names == ["a", "b"] and x.shape == (8 * 200, 2)
    np.testing.assert_array_equal(x[:200, 0], tree.posterior.a.values[0])

    with pytest.raises(ValueError, match="seed"):
        run_sampler(gaussian, WIDE, settings(), attrs={"seed": 3})
    with pytest.raises(ValueError, match="truths"):
        run_sampler(gaussian, WIDE, settings(), attrs={"truths": {"a": 1.0}})


def test_load_errors(tmp_path):
    bad = tmp_path / "bad.nc"
    bad.write_text("not netcdf")
    with pytest.raises(DataError, match="bad.nc"):
        load_posterior(bad)
    with pytest.raises(DataError, match="does not exist"):
        load_posterior(tmp_path / "none.nc")
    only_prior = xr.DataTree.from_dict({"prior": xr.Dataset({"a": ("draw", np.zeros(3))})})
    save_posterior(only_prior, tmp_path / "p.nc")
    with pytest.raises(DataError, match="no group 'posterior'"):
        load_posterior(tmp_path / "p.nc")


def test_likelihood_sees_only_rows_inside_prior():
    priors = PriorSet({"a": "uniform:0:1", "b": "lognormal:1:0.5"})

    def checked(theta):
        assert np.all(np.isfinite(priors.logpdf(theta)))
        # -inf is allowed: the sampler must simply avoid the region
        return np.where(theta[:, 0] < 0.2, -np.inf, -0.5 * ((theta[:, 0] - 0.5) / 0.1) ** 2)

    tree = run_sampler(checked, priors, settings(burn_in=100))
    assert float(tree.posterior.a.min()) >= 0.2


def test_ball_init_starts_near_center():
    s = settings(init="ball", init_center=[1.0, 0.0], init_scale=1e-3, max_steps=1, min_steps=1)
    tree = run_sampler(gaussian, WIDE, s)
    # after one step the walkers are still in the tiny ball
    np.testing.assert_allclose(tree.posterior.a.values, 1.0, atol=0.05)
    np.testing.assert_allclose(tree.posterior.b.values, 0.0, atol=0.05)
    with pytest.raises(ConfigError, match="outside the prior support"):
        run_sampler(gaussian, WIDE, settings(init="ball", init_center=[30.0, 0.0]))
    with pytest.raises(ConfigError, match="needs 2 values"):
        run_sampler(gaussian, WIDE, settings(init="ball", init_center=[1.0]))


def test_bad_likelihood_output():
    with pytest.raises(ValueError, match="NaN"):
        run_sampler(lambda t: np.full(len(t), np.nan), WIDE, settings())
    with pytest.raises(ValueError, match="shape"):
        run_sampler(lambda t: np.zeros(3), WIDE, settings())


@pytest.mark.parametrize(
    ("kwargs", "culprit"),
    [
        ({"nwalkers": 3}, "sampler.nwalkers"),
        ({"nwalkers": 8.0}, "sampler.nwalkers"),
        ({"max_steps": 0}, "sampler.max_steps"),
        ({"min_steps": 300}, "sampler.min_steps"),
        ({"moves": "walk"}, "sampler.moves: unknown value 'walk' (valid: de-snooker, stretch)"),
        ({"seed": -1}, "sampler.seed"),
        ({"n_ensembles": 0}, "sampler.n_ensembles"),
        ({"init": "map"}, "sampler.init"),
        ({"init": "ball"}, "sampler.init_center: needed"),
        ({"init_center": [1.0, 2.0]}, "sampler.init_center: only used"),
        ({"init": "ball", "init_center": ["x"]}, "sampler.init_center"),
        ({"init_scale": 0.0}, "sampler.init_scale"),
        ({"check_interval": 0}, "sampler.check_interval"),
        ({"tau_factor": -1.0}, "sampler.tau_factor"),
        ({"tau_rtol": float("nan")}, "sampler.tau_rtol"),
        ({"burn_in": 200}, "sampler.burn_in: must be < min_steps"),
        ({"thin": 0}, "sampler.thin"),
        ({"checkpoint_interval": 0.0}, "sampler.checkpoint_interval"),
        ({"resume": True}, "sampler.resume"),
    ],
)
def test_bad_settings(kwargs, culprit):
    with pytest.raises(ConfigError) as err:
        settings(**kwargs)
    assert culprit in str(err.value)
    assert "\n" not in str(err.value)


def test_too_few_walkers_for_dimension():
    priors = PriorSet({f"p{i}": "normal:0:1" for i in range(5)})
    with pytest.raises(ConfigError, match="at least 10 walkers"):
        run_sampler(lambda t: np.zeros(len(t)), priors, settings())
