"""The posterior report: files, contents, and clean failure on bad input."""

import html

import numpy as np
import pandas as pd
import pytest
from posterior_fixtures import ar1_draws, make_posterior_tree, write_posterior

import vbi_bayes.reporting.posterior_report as report
from vbi_bayes.errors import DataError, OutputError
from vbi_bayes.posterior.diagnostics import (
    diagnostic_warnings,
    posterior_correlation,
    summarize,
)
from vbi_bayes.reporting.posterior_report import load_posterior, write_report

FILES = [
    "index.html",
    "corner.png",
    "trace.png",
    "rank.png",
    "marginals.png",
    "summary.csv",
    "summary.md",
    "warnings.txt",
]
NAMES = ["k_bridge", "k_vehicle", "sigma"]
PRIORS = {"sigma": {"dist": "normal", "mu": 0.1, "sigma": 0.05}}  # others: uniform(0.5, 2)


def _draws(seed: int, *, ridge: bool, nwalkers: int = 8, n_ensembles: int = 2) -> dict:
    rng = np.random.default_rng(seed)
    n_chains = nwalkers * n_ensembles
    k_bridge = ar1_draws(rng, n_chains, 400, 0.3, loc=1.0, scale=0.04)
    k_vehicle = ar1_draws(rng, n_chains, 400, 0.3, loc=1.0, scale=0.04)
    if ridge:
        k_vehicle = 2.0 - k_bridge + 0.004 * rng.standard_normal(k_bridge.shape)
    sigma = ar1_draws(rng, n_chains, 400, 0.3, loc=0.1, scale=0.005)
    return dict(zip(NAMES, (k_bridge, k_vehicle, sigma), strict=True))


@pytest.fixture(scope="module")
def flawed_report(tmp_path_factory):
    """A report of a run with a ridge and a stuck walker, so that it has warnings."""
    folder = tmp_path_factory.mktemp("flawed")
    acceptance = np.full(16, 0.35)
    acceptance[11] = 0.02
    posterior = write_posterior(
        folder / "posterior.nc",
        _draws(1, ridge=True),
        nwalkers=8,
        n_ensembles=2,
        truths={"k_bridge": 1.0, "k_vehicle": 1.0},
        acceptance=acceptance,
        priors=PRIORS,
    )
    return posterior, write_report(posterior, folder / "report")


def test_report_writes_every_file(flawed_report):
    _, index = flawed_report
    assert index.name == "index.html"
    for name in FILES:
        assert (index.parent / name).stat().st_size > 0, name
    assert not [p for p in index.parent.parent.iterdir() if p.name.startswith(".report")]


def test_index_references_figures_parameters_and_warnings(flawed_report):
    posterior, index = flawed_report
    page = index.read_text(encoding="utf-8")
    for png in FILES[1:5]:
        assert f'src="{png}"' in page
    for name in NAMES:
        assert name in page
    warnings = (index.parent / "warnings.txt").read_text(encoding="utf-8").splitlines()
    assert any("ridge" in w and "k_bridge and k_vehicle" in w for w in warnings)
    assert any("1 of 16 walkers" in w for w in warnings)
    for warning in warnings:
        assert html.escape(warning) in page
    assert "All diagnostics passed" not in page
    for fact in ("gaussian", "synthetic_run.nc", "12.5 s", "ensembles"):
        assert fact in page


def test_summary_files_hold_the_summarize_table(flawed_report):
    posterior, index = flawed_report
    tree = load_posterior(posterior)
    expected = summarize(tree, ci_prob=report.CI_PROB)
    parsed = pd.read_csv(index.parent / "summary.csv", index_col="parameter")
    assert list(parsed.index) == NAMES
    assert list(parsed.columns) == list(expected.columns)
    numeric = expected.select_dtypes("number").columns
    np.testing.assert_allclose(parsed[numeric], expected[numeric], rtol=1e-12)
    assert list(parsed["rhat_basis"]) == ["ensembles"] * 3
    expected_warnings = diagnostic_warnings(expected, posterior_correlation(tree))
    lines = (index.parent / "warnings.txt").read_text(encoding="utf-8").splitlines()
    assert lines == expected_warnings
    markdown = (index.parent / "summary.md").read_text(encoding="utf-8").splitlines()
    assert markdown[0].startswith("| parameter | mean | sd | ci90_lb | ci90_ub |")
    assert [line.split(" | ")[0] for line in markdown[2:]] == [f"| {n}" for n in NAMES]


@pytest.mark.slow
def test_clean_run_says_all_diagnostics_passed(tmp_path):
    posterior = write_posterior(
        tmp_path / "ok.nc", _draws(2, ridge=False), nwalkers=8, n_ensembles=2
    )
    index = write_report(posterior, tmp_path / "out", burn_in_extra=100)
    page = index.read_text(encoding="utf-8")
    assert "All diagnostics passed" in page
    assert "100 more dropped" in page
    assert (tmp_path / "out" / "warnings.txt").read_text() == ""
    assert "truth" not in pd.read_csv(tmp_path / "out" / "summary.csv").columns


@pytest.mark.slow
def test_rerun_replaces_report_and_failed_run_keeps_old_one(tmp_path, monkeypatch):
    draws = _draws(3, ridge=False, nwalkers=4, n_ensembles=1)
    posterior = write_posterior(tmp_path / "p.nc", draws, nwalkers=4)
    out = tmp_path / "out"
    write_report(posterior, out)
    before = (out / "summary.csv").read_text()

    def broken(*args, **kwargs):
        raise RuntimeError("plot failed")

    monkeypatch.setattr(report, "_rank_figure", broken)
    with pytest.raises(RuntimeError, match="plot failed"):
        write_report(posterior, out, burn_in_extra=10)
    assert (out / "summary.csv").read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "p.nc"]
    assert sorted(p.name for p in out.iterdir()) == sorted(FILES)


@pytest.mark.slow
def test_report_never_destroys_files_it_did_not_write(tmp_path):
    """A folder holding the input or other files is refused; --force writes beside them."""
    draws = _draws(6, ridge=False, nwalkers=4, n_ensembles=1)
    folder = tmp_path / "p"
    folder.mkdir()
    posterior = write_posterior(folder / "posterior.nc", draws, nwalkers=4)
    (folder / "notes.txt").write_text("mine")
    with pytest.raises(OutputError, match=r"input posterior\.nc and files .*notes\.txt.*--force"):
        write_report(posterior, folder)
    assert sorted(p.name for p in folder.iterdir()) == ["notes.txt", "posterior.nc"]
    write_report(posterior, folder, force=True)
    assert sorted(p.name for p in folder.iterdir()) == sorted([*FILES, "notes.txt", "posterior.nc"])
    assert (folder / "notes.txt").read_text() == "mine"
    # A rerun in another format replaces the report's own figures and nothing else.
    write_report(posterior, folder, force=True, fmt="svg")
    names = sorted(p.name for p in folder.iterdir())
    assert "corner.svg" in names and "corner.png" not in names and "notes.txt" in names
    assert (folder / "corner.svg").read_text().lstrip().startswith("<?xml")
    assert 'src="corner.svg"' in (folder / "index.html").read_text()
    with pytest.raises(OutputError, match="format 'jpg'"):
        write_report(posterior, tmp_path / "new", fmt="jpg")
    with pytest.raises(OutputError, match="does not exist"):
        write_report(posterior, tmp_path / "missing" / "report")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p"]


@pytest.mark.slow
def test_physical_values_and_readable_figures(tmp_path):
    """Multipliers are shown with the physical value and unit; corner.png >= 1000 px."""
    from matplotlib.image import imread

    from vbi_bayes.config import load_model, model_to_toml

    rng = np.random.default_rng(7)
    draws = {
        "EI": ar1_draws(rng, 8, 400, 0.3, loc=0.9994, scale=0.002),
        "rhoA": ar1_draws(rng, 8, 400, 0.3, loc=1.0, scale=0.002),
    }
    tree = make_posterior_tree(draws, nwalkers=8, n_ensembles=1)
    tree.attrs["model_toml"] = model_to_toml(load_model("paper2021"))
    tree.to_netcdf(tmp_path / "p.nc", engine="h5netcdf")
    index = write_report(tmp_path / "p.nc", tmp_path / "rep")
    mean = float(np.mean(draws["EI"]))
    expected = f"EI = 1.56e+11 N m^2 x {mean:.5g} = {1.56e11 * mean:.5g} N m^2"
    assert expected in (index.parent / "summary.md").read_text()
    assert html.escape(expected) in index.read_text()
    assert "rhoA = 3000 kg/m x" in index.read_text()
    height, width = imread(index.parent / "corner.png").shape[:2]
    assert min(height, width) >= 1000
    fig = report._marginals_figure(
        load_posterior(tmp_path / "p.nc"),
        report._samples(tree, report.RunInfo.from_tree(tree)),
        report.RunInfo.from_tree(tree),
        report.physical_scales(report.RunInfo.from_tree(tree)),
    )
    axes = fig.axes + [c for a in fig.axes for c in a.child_axes]  # the top axis is a child
    labels = [a.get_ylabel() for a in axes] + [a.get_xlabel() for a in axes]
    assert "prior density" in labels and "posterior density" in labels
    assert "EI (N m^2)" in labels and "EI multiplier" in labels
    # The prior (uniform 0.5..2, density 2/3) has its own axis, so it is not flat at zero.
    prior_axis = next(a for a in fig.axes if a.get_ylabel() == "prior density")
    assert prior_axis.get_ylim()[1] == pytest.approx(1.15 / 1.5)


def test_bad_input_raises_data_error_and_writes_nothing(tmp_path):
    out = tmp_path / "out"
    missing = tmp_path / "missing.nc"
    with pytest.raises(DataError, match="missing.nc"):
        write_report(missing, out)
    text_file = tmp_path / "notes.nc"
    text_file.write_text("not a netcdf file")
    with pytest.raises(DataError, match="notes.nc"):
        write_report(text_file, out)
    no_prior = tmp_path / "no_prior.nc"
    make_posterior_tree(
        _draws(4, ridge=False), nwalkers=8, n_ensembles=2, drop_groups=("prior",)
    ).to_netcdf(no_prior, engine="h5netcdf")
    with pytest.raises(DataError, match=r"no_prior\.nc.*group 'prior'"):
        write_report(no_prior, out)
    good = write_posterior(tmp_path / "good.nc", _draws(5, ridge=False), nwalkers=8, n_ensembles=2)
    with pytest.raises(DataError, match="burn_in_extra"):
        write_report(good, out, burn_in_extra=400)
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["good.nc", "no_prior.nc", "notes.nc"]
