"""Noise studies (vbi_bayes.study): summaries against closed forms, seeds, resume after a kill,
the local pool against a real Dask LocalCluster, and the paper estimate's error vs noise.

Tiny studies on a short, coarse record (dt = 4 ms, 6 s: the crossing still fits), iid
likelihood and 21-point grids: the whole module costs about a minute on 2 shared cores.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import scipy.stats
import xarray as xr

from vbi_bayes.cli import main
from vbi_bayes.config import load_model
from vbi_bayes.errors import ConfigError
from vbi_bayes.posterior.settings import InferenceSettings
from vbi_bayes.study.design import StudyDesign, replicate_seeds
from vbi_bayes.study.execution import run_study
from vbi_bayes.study.replicate import posterior_summary, run_replicate, weighted_summary
from vbi_bayes.study.report import study_table
from vbi_bayes.study.store import PartStore, read_study

SHORT = ["scenario.dt=0.004", "scenario.duration=6.0"]
TINY = ["--levels", "0.001,0.01", "--replicates", "2", "--likelihood", "iid",
        "--grid-points", "21"]  # fmt: skip
TIMINGS = ["replicate_wall_s", "point_wall_s", "posterior_wall_s"]
#: The packed part files hold the wall times too.
TIMED = [*TIMINGS, "part_json"]


def _model():
    return load_model("paper2021", SHORT)


def _tiny_design() -> StudyDesign:
    """The design the CLI makes of `paper2021 --set SHORT ... TINY`."""
    m = _model()
    return StudyDesign(m, levels=(0.001, 0.01), replicates=2, likelihoods=("iid",),
                       grid_points=21, settings=InferenceSettings.from_model(m))  # fmt: skip


def _comparable(ds: xr.Dataset) -> xr.Dataset:
    """Everything but the wall times, which no two runs share."""
    return ds.drop_vars(TIMED)


def _cli(out) -> list[str]:
    """`vbi-bayes study` of the tiny design in a fresh process (one worker, in-process)."""
    return [sys.executable, "-c", "import sys; from vbi_bayes.cli import main; sys.exit(main())",
            "study", "paper2021", *[a for s in SHORT for a in ("--set", s)], "-o", str(out),
            *TINY, "--workers", "1", "--no-progress"]  # fmt: skip


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> xr.Dataset:
    """The tiny study, run without interruption in a fresh process (as every worker is: a
    long test session's process may carry cached engine state whose round-off differs in the
    last bits, which the optimisers then amplify)."""
    out = tmp_path_factory.mktemp("reference") / "study.nc"
    subprocess.run(_cli(out), check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return read_study(out)


# ------------------------------------------------------------------ summaries and seeds


def test_weighted_summary_of_a_gaussian_grid_matches_the_closed_form():
    mu, sd = np.array([1.02, 0.97]), np.array([0.01, 0.03])
    t = np.linspace(-8, 8, 4001)
    values = mu + sd * t[:, None]  # one fine grid per parameter (independent columns)
    weights = scipy.stats.norm.pdf(t)
    truth = np.array([1.0, 1.0])
    s = weighted_summary(values, weights, truth)
    np.testing.assert_allclose(s["mean"], mu, atol=1e-9)
    np.testing.assert_allclose(s["sd"], sd, rtol=1e-6)
    z = scipy.stats.norm.ppf([0.05, 0.25, 0.5, 0.75, 0.95])
    np.testing.assert_allclose(s["quantiles"], mu[:, None] + sd[:, None] * z, atol=2e-5 * sd.max())
    # truth 2 sd below the first mean: outside both intervals; 1 sd above the second: only 90 %
    assert s["covers_50"] == [0.0, 0.0] and s["covers_90"] == [0.0, 1.0]
    np.testing.assert_allclose(s["truth_cdf"], scipy.stats.norm.cdf((truth - mu) / sd), atol=1e-3)


def test_seeds_depend_only_on_study_seed_level_and_replicate():
    a, b = replicate_seeds(0, 0.01, 3), replicate_seeds(0, 0.01, 3)
    assert a == b
    others = {replicate_seeds(0, 0.01, r) for r in range(50)}
    others |= {replicate_seeds(0, lv, 3) for lv in (0.0, 0.001, 0.03, 1.0)}
    others |= {replicate_seeds(1, 0.01, 3)}
    assert len(others) == 50 + 4 + 1
    m = _model()
    wide = StudyDesign(m, levels=(1.0, 0.01, 0.1), replicates=9)
    narrow = StudyDesign(m, levels=(0.01,), replicates=4)
    for d in (wide, narrow):
        r = d.replicate_model(0.01, 3)
        assert (r.road.seed, r.measurement.seed) == (a.road, a.noise)
        assert r.measurement.noise_percent == 0.01 and r.measurement.noise_kind == "uniform"


def test_changed_settings_are_refused_for_the_same_output(tmp_path):
    m = _model()
    PartStore(tmp_path / "s.nc", StudyDesign(m, seed=1))
    PartStore(tmp_path / "s.nc", StudyDesign(m, seed=1, replicates=40, levels=(0.3,)))  # grows
    with pytest.raises(ConfigError, match="seed"):
        PartStore(tmp_path / "s.nc", StudyDesign(m, seed=2))


def test_cli_rejects_bad_study_input(tmp_path, capsys, monkeypatch):
    out = tmp_path / "s.nc"
    base = ["study", "paper2021", "-o", str(out), "--no-progress"]
    for extra, culprit in [
        (["--levels", "0.01,abc"], "--levels"),
        (["--levels", "0.01,-1"], "--levels"),
        (["--free", "EI_1,EI_2,rhoA", "--sampler", "grid"], "--sampler grid"),
        (["--likelihood", "whitened,gauss"], "--likelihood"),
        (["--replicates", "0"], "--replicates"),
    ]:
        assert main(base + extra) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error:") and culprit in err[0], err
    assert not out.exists()
    # A Dask scheduler that does not answer: one line, and no output, no parts folder.
    monkeypatch.setattr("vbi_bayes.study.execution.CONNECT_TIMEOUT", "1s")
    assert main([*base, "--scheduler", "tcp://127.0.0.1:1", "--replicates", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--scheduler" in err[0], err
    assert not out.exists() and not (tmp_path / "s.nc.parts").exists()


def test_grid_engine_with_the_mode_on_a_prior_bound():
    """rhoA alone, prior uniform 0.5..0.99 (the truth, 1.0, outside): the posterior piles up
    at 0.99; the study's summary (the grid engine's draws) agrees with a dense 1-D quadrature
    of the same posterior."""
    from vbi_bayes.posterior.build import build_posterior
    from vbi_bayes.simulation import simulate

    m = StudyDesign(_model()).replicate_model(0.01, 0)
    ds = simulate(m, warn=False).to_dataset()
    st = InferenceSettings(free=("rhoA",), likelihood="whitened",
                           priors={"rhoA": "uniform:0.5:0.99"})  # fmt: skip
    s = posterior_summary(ds, m, st, "grid")  # the default coarse grid: 2000 points
    # all the mass on the coarse grid (no mode to refine on the bound), 85 % of it in the last
    # cell: the coarse grid does not resolve it (its midpoint rule's error estimate is 3 % of
    # the mass, samplers.grid.coarse_error), and the verdict says so
    assert s["verdict"] == "not converged (refined_mass)"
    x = np.linspace(0.5, 0.99, 4001)
    lp = build_posterior(ds, m, st).log_posterior(x[:, None])
    w = np.exp(lp - lp.max())
    mean = np.sum(w * x) / np.sum(w)
    sd = np.sqrt(np.sum(w * (x - mean) ** 2) / np.sum(w))
    assert 0.95 < mean < 0.99 and sd < 0.01
    np.testing.assert_allclose(
        s["mean"], [mean], atol=0.5 * 0.49 / 202
    )  # half a cell of the former box grid
    assert s["covers_90"] == [0.0] and s["truth_cdf"] == [1.0]


class _TwoBumps:
    """A 2-D mixture likelihood: 0.6 N((0.3, 0.3), 0.03^2 I) + 0.4 N((0.7, 0.7), 0.05^2 I)."""

    def __call__(self, theta):
        def bump(mu, sd):
            r2 = np.sum((theta - mu) ** 2, axis=1) / sd**2
            return np.exp(-0.5 * r2) / (2 * np.pi * sd**2)

        return np.log(0.6 * bump(0.3, 0.03) + 0.4 * bump(0.7, 0.05))

    def describe(self) -> str:
        return "two bumps"


def test_grid_engine_finds_the_mass_away_from_the_main_mode():
    """The study's mode summary of the grid engine's tree: mean, number of modes and mass
    outside the main mode as the mixture's closed form (the second bump lies off the axes
    through the MAP, where the likelihood scan looks: the grid's own modes find it)."""
    from vbi_bayes.posterior.build import PosteriorProblem
    from vbi_bayes.posterior.run import sample_posterior
    from vbi_bayes.posterior.sampling import SamplerSettings
    from vbi_bayes.priors.distributions import Uniform
    from vbi_bayes.priors.prior_set import PriorSet
    from vbi_bayes.study.replicate import _mode_summary, _modes_table

    priors = PriorSet({"a": Uniform(0.0, 1.0), "b": Uniform(0.0, 1.0)})
    post = PosteriorProblem(_TwoBumps(), priors, InferenceSettings(free=("a", "b")), {})
    tree = sample_posterior(post, SamplerSettings(seed=0, progress=False), model=_model(),
                            sampler="grid")  # fmt: skip
    w = tree["weighted"]
    s = weighted_summary(np.c_[w["a"].values, w["b"].values], w["weight"].values,
                         np.array([0.5, 0.5]))  # fmt: skip
    np.testing.assert_allclose(s["mean"], [0.46, 0.46], atol=0.002)
    n_modes, outside = _mode_summary(_modes_table(tree, ("a", "b")), 2)
    assert n_modes.tolist() == [2.0, 2.0]
    np.testing.assert_allclose(outside, [0.4, 0.4], atol=0.01)


@pytest.mark.slow
def test_emcee_engine_agrees_with_the_grid_engine(tmp_path):
    """One replicate, rhoA alone, whitened: emcee's 5/50/95 % quantiles match the exact grid
    posterior's within a fifth of its sd; the kept draws are a posterior file."""
    from vbi_bayes.posterior.files import load_posterior
    from vbi_bayes.simulation import simulate

    m = StudyDesign(_model()).replicate_model(0.01, 1)
    ds = simulate(m, warn=False).to_dataset()
    st = InferenceSettings(free=("rhoA",), likelihood="whitened")
    grid = posterior_summary(ds, m, st, "grid", grid_points=101)
    keep = tmp_path / "draws.nc"
    sampler = {"nwalkers": 16, "max_steps": 700, "min_steps": 700}
    mc = posterior_summary(ds, m, st, "emcee", seed=3, run_options=sampler, keep=keep)
    sd = grid["sd"][0]
    q_grid, q_mc = np.array(grid["quantiles"][0]), np.array(mc["quantiles"][0])
    print(f"quantiles grid {q_grid.round(5)}, emcee {q_mc.round(5)}, sd {sd:.2e}")
    np.testing.assert_allclose(q_mc[[0, 2, 4]], q_grid[[0, 2, 4]], atol=0.2 * sd)
    assert (
        mc["verdict"].startswith(("converged", "not converged")) and mc["evaluations"] >= 16 * 700
    )
    assert load_posterior(keep)["posterior"]["rhoA"].size > 5_000


# ------------------------------------------------------------------ execution


@pytest.mark.slow
def test_local_pool_and_dask_local_cluster_give_the_same_file(reference, tmp_path):
    from distributed import LocalCluster

    assert int(reference["done"].sum()) == 4
    assert np.all(np.isfinite(reference["posterior_median"])), "a tiny replicate failed"
    design = _tiny_design()
    run_study(design, tmp_path / "pool.nc", workers=2, progress=False)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:  # fmt: skip
        run_study(design, tmp_path / "dask.nc", scheduler=cluster.scheduler_address,
                  progress=False)  # fmt: skip
    for name in ("pool.nc", "dask.nc"):
        xr.testing.assert_identical(
            _comparable(read_study(tmp_path / name)), _comparable(reference)
        )


@pytest.mark.slow
def test_study_killed_mid_run_resumes_to_the_same_result(reference, tmp_path):
    out = tmp_path / "study.nc"
    cmd = _cli(out)
    parts = tmp_path / "study.nc.parts"
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 180
    while not list(parts.glob("L*.json")) and time.monotonic() < deadline:
        assert proc.poll() is None, "the study ended before it could be killed"
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done = len(list(parts.glob("L*.json")))
    assert 1 <= done < 4 and not out.exists()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    xr.testing.assert_identical(_comparable(read_study(out)), _comparable(reference))


@pytest.mark.slow
def test_the_study_file_alone_resumes_without_recomputing(reference, tmp_path):
    """The parts are packed into STUDY.nc: with the parts folder gone, a rerun of the same
    command restores it from the file and computes nothing (the wall times are the first
    run's), and the file is the same."""
    first = tmp_path / "first.nc"
    subprocess.run(_cli(first), check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    packed = read_study(first)
    shutil.rmtree(tmp_path / "first.nc.parts")
    subprocess.run(_cli(first), check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    assert len(list((tmp_path / "first.nc.parts").glob("L*.json"))) == 4
    again = read_study(first)
    xr.testing.assert_identical(again.drop_vars("part_json"), packed.drop_vars("part_json"))
    assert list(again["part_json"].values.ravel()) == list(packed["part_json"].values.ravel())
    xr.testing.assert_identical(_comparable(again), _comparable(reference))


def _alive(pid: int) -> bool:
    """The process exists and is not a zombie (Linux /proc)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != "Z"


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="reads /proc (Linux)")
def test_pool_workers_end_with_a_killed_driver(tmp_path):
    cmd = [*_cli(tmp_path / "study.nc")[:-3], "--workers", "2", "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children")
    deadline = time.monotonic() + 120
    workers: list[int] = []
    while len(workers) < 2 and time.monotonic() < deadline:
        assert proc.poll() is None, "the study ended before it could be killed"
        workers = [int(c) for c in children.read_text().split()]
        time.sleep(0.05)
    # the pool's two workers (and possibly its resource tracker)
    assert len(workers) >= 2
    time.sleep(1.0)  # let them start their work
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    deadline = time.monotonic() + 15
    while any(_alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = [w for w in workers if _alive(w)]
    for w in left:  # do not leave them running whatever the outcome
        os.kill(w, signal.SIGKILL)
    assert left == [], "pool workers outlived their killed driver"


def test_a_data_override_of_a_free_parameter_is_the_truth_of_part_coverage_and_file(
    tmp_path, monkeypatch
):
    """--data-set of freed nuisance parameters: the part file's truth is the data's value
    (k_rot1 = 1e9 N m/rad, free in its own unit; speed_scale 1.01), the same truth the
    posterior's coverage is computed against, the one a posterior built on the record states,
    and the one of STUDY.nc (the report's bias and z)."""
    from vbi_bayes.posterior.build import build_posterior
    from vbi_bayes.study import replicate as rep
    from vbi_bayes.study.store import merge_parts

    free = ("EI", "rhoA", "k_rot1", "speed_scale")
    overrides = ("bridge.k_rot1=1e9", "measurement.speed_scale=1.01")
    design = dataclasses.replace(_tiny_design(), levels=(0.01,), replicates=1, free=free,
                                 sampler="auto", data_overrides=overrides)  # fmt: skip
    seen = {}

    def summary(ds, model, settings, sampler, **kw):
        seen["coverage"] = kw["truth"]
        seen["record"] = build_posterior(ds, model, settings).truths
        return rep.failed_summary(len(free), "failed: not sampled here")

    point = {"estimate": [1.0] * 4, "objective": 0.0, "evaluations": 0, "converged": 0.0,
             "wall_s": 0.0}  # fmt: skip
    monkeypatch.setattr(rep, "posterior_summary", summary)
    monkeypatch.setattr(rep, "point_estimate", lambda *a: point)
    result = run_replicate(design, 0.01, 0)
    assert result["truth"] == [1.0, 1.0, 1e9, 1.01]
    np.testing.assert_array_equal(seen["coverage"], result["truth"])
    assert [seen["record"][n] for n in free] == result["truth"]
    store = PartStore(tmp_path / "st.nc", design)
    store.write(result)
    np.testing.assert_array_equal(merge_parts(store)["truth"].values[0, 0], result["truth"])


# ------------------------------------------------------------------ science and report


@pytest.mark.slow
def test_paper_estimate_error_grows_with_noise_and_report(tmp_path, capsys):
    """Median absolute error of the J minimum over 4 replicates per level, 0.001 .. 0.1 %;
    the study report's table agrees with the numbers computed here from the file."""
    design = StudyDesign(_model(), levels=(0.001, 0.01, 0.1), replicates=4,
                         likelihoods=("iid",), grid_points=21)  # fmt: skip
    out = tmp_path / "study.nc"
    run_study(design, out, workers=1, progress=False)
    ds = read_study(out)
    mae = np.abs(ds["point_estimate"] - 1.0).median("replicate")  # (level, parameter)
    with capsys.disabled():
        print("\nmedian |error| of the J minimum (EI, rhoA) at 0.001, 0.01, 0.1 %:",
              mae.values.round(4).tolist())  # fmt: skip
    assert np.all(np.diff(mae.values, axis=0) > 0)
    assert main(["report", str(out), "-o", str(tmp_path / "report")]) == 0
    assert "index.html" in capsys.readouterr().out
    for name in ("bias.png", "width.png", "coverage.png", "pp.png", "modes.png"):
        assert (tmp_path / "report" / name).stat().st_size > 20_000
    table = pd.read_csv(tmp_path / "report" / "summary.csv")
    point = table[table.estimate == "point (min J)"].set_index(["level", "parameter"])
    for lv in design.levels:
        for j, p in enumerate(design.free):
            assert point.loc[(lv, p), "mae"] == pytest.approx(float(mae.sel(level=lv)[j]))
    iid = table[table.estimate == "iid"].set_index(["level", "parameter"])
    cov = ds["posterior_covers_90"].sel(likelihood="iid").mean("replicate")
    np.testing.assert_allclose(iid["coverage_90"].to_numpy(), cov.values.ravel())
    assert "| level | estimate |" in (tmp_path / "report" / "summary.md").read_text()
    # every verdict that is not "converged" counts, whatever checks it names
    verdicts = ds["verdict"].sel(likelihood="iid").values  # (level, replicate)
    verdicts[0, :3] = ["not converged (rhat)", "not converged (chain_over_tau, mode_masses)",
                       "failed: ValueError"]  # fmt: skip
    ds["verdict"].loc[{"likelihood": "iid"}] = verdicts
    rows = study_table(ds)
    at = rows[(rows.estimate == "iid") & (rows.level == design.levels[0])].iloc[0]
    want = sum(str(v).startswith("not converged") for v in verdicts[0])
    assert want >= 2 and at["not_converged"] == want and at["failed"] >= 1


@pytest.mark.slow
def test_data_overrides_make_the_records_and_leave_the_identification():
    """--data-set: the records come from the model with the override, the posterior from the
    model without it; a bad override is refused up front, naming the flag."""
    base = _tiny_design()
    design = dataclasses.replace(base, data_overrides=("vehicle.k_s1=4725.0",))
    nominal = design.replicate_model(0.01, 0)
    assert nominal.vehicle.k_s1 == 4500.0 and design.data_model(nominal).vehicle.k_s1 == 4725.0
    assert design.fingerprint()["data_overrides"] == ["vehicle.k_s1=4725.0"]
    assert "data_overrides" not in base.fingerprint()  # older studies keep their fingerprint
    with pytest.raises(ConfigError, match=r"study --data-set vehicle\.k_sx=1"):
        dataclasses.replace(base, data_overrides=("vehicle.k_sx=1",))
    right = run_replicate(base, 0.01, 0)["posterior"]["iid"]
    wrong = run_replicate(design, 0.01, 0)["posterior"]["iid"]
    # a 5 % stiffer suspension in the data only moves the estimate of EI by many sds
    shift = abs(wrong["median"][0] - right["median"][0])
    assert shift > 5 * right["sd"][0]
    # the replicate keeps the model checks' verdict: adequate on the right model, a misfit
    # on the stiffer suspension (whitened: the iid likelihood has no innovations to check)
    white = {"likelihoods": ("whitened",)}
    right = run_replicate(dataclasses.replace(base, **white), 0.01, 0)["posterior"]["whitened"]
    wrong = run_replicate(dataclasses.replace(design, **white), 0.01, 0)["posterior"]["whitened"]
    assert right["model_adequate"] == 1.0 and wrong["model_adequate"] == 0.0
