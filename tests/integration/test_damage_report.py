"""The report's damage section (per-element EI free) and `vbi-bayes compare`."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest
from posterior_fixtures import make_posterior_tree
from test_io_cli import run

from vbi_bayes.config import DamageZone, load_model, model_to_toml

#: Paper bridge: 6 elements of 5 m; elements 2 and 3 lose 20 % in the "truth".
TRUE_H = np.array([1.0, 0.8, 0.8, 1.0, 1.0, 1.0])


def element_draws(seed: int, centre: np.ndarray, sd: float = 0.02) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {f"EI_{j}": rng.normal(c, sd, (4, 500)) for j, c in enumerate(centre, 1)}


def write_tree(path, draws, model, truths=None):
    tree = make_posterior_tree(draws, nwalkers=1, n_ensembles=4, truths=truths)
    tree.attrs["model_toml"] = model_to_toml(model)
    tree.to_netcdf(path, engine="h5netcdf")
    return path


@pytest.mark.slow
def test_report_has_a_damage_map_with_probabilities_and_truth(tmp_path):
    draws = element_draws(0, TRUE_H)
    truths = {f"EI_{j}": float(h) for j, h in enumerate(TRUE_H, 1)}
    post = write_tree(tmp_path / "post.nc", draws, load_model("paper2021"), truths)
    code, _, err = run(["report", post, "-o", tmp_path / "rep", "--damage-threshold", "0.1"])
    assert code == 0, err
    table = pd.read_csv(tmp_path / "rep" / "damage.csv", index_col=0)
    h = np.column_stack([draws[f"EI_{j}"].ravel() for j in range(1, 7)])
    np.testing.assert_allclose(table["P(reduction > 0.1)"], np.mean(h < 0.9, axis=0))
    np.testing.assert_allclose(table["reduction_median"], np.median(1 - h, axis=0))
    np.testing.assert_allclose(table["true_reduction"], 1 - TRUE_H, atol=1e-15)
    np.testing.assert_allclose(table["x_start_m"], [0, 5, 10, 15, 20, 25])
    assert table["P(reduction > 0.1)"].iloc[1] == 1.0 and table["P(reduction > 0.1)"].iloc[0] == 0
    assert (tmp_path / "rep" / "damage.png").stat().st_size > 10_000
    assert "<h2>Damage</h2>" in (tmp_path / "rep" / "index.html").read_text()


@pytest.mark.slow
def test_damage_is_measured_against_the_intact_reference(tmp_path):
    """A nominal model with damage over element 2 (20 %): multipliers of 1 there mean a
    reduction of 0.2 against the healthy EI, and that is the truth of 1.0."""
    model = load_model("paper2021")
    bridge = dataclasses.replace(model.bridge, damage=(DamageZone(5.0, 10.0, 0.2),))
    model = dataclasses.replace(model, bridge=bridge)
    draws = element_draws(1, np.ones(6), sd=0.01)
    post = write_tree(tmp_path / "post.nc", draws, model, dict.fromkeys(draws, 1.0))
    code, _, err = run(["report", post, "-o", tmp_path / "rep"])
    assert code == 0, err
    table = pd.read_csv(tmp_path / "rep" / "damage.csv", index_col=0)
    np.testing.assert_allclose(table["true_reduction"], [0, 0.2, 0, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(
        table["reduction_mean"].iloc[1], 1 - 0.8 * draws["EI_2"].mean(), rtol=1e-12
    )
    assert table["P(reduction > 0.05)"].iloc[1] == 1.0


@pytest.mark.slow
def test_report_without_per_element_EI_has_no_damage_section(tmp_path):
    rng = np.random.default_rng(2)
    draws = {"EI": rng.normal(1, 0.01, (4, 300)), "rhoA": rng.normal(1, 0.01, (4, 300))}
    post = write_tree(tmp_path / "post.nc", draws, load_model("paper2021"))
    assert run(["report", post, "-o", tmp_path / "rep"])[0] == 0
    assert not (tmp_path / "rep" / "damage.csv").exists()


@pytest.mark.parametrize("bad", ["0", "1.5", "nan"])
def test_report_refuses_a_bad_threshold(tmp_path, bad):
    post = write_tree(tmp_path / "post.nc", element_draws(0, TRUE_H), load_model("paper2021"))
    code, _, err = run(["report", post, "-o", tmp_path / "rep", "--damage-threshold", bad])
    assert code == 2 and err.startswith("error: --damage-threshold") and err.count("\n") == 1
    assert not (tmp_path / "rep").exists()


def test_compare_gives_the_change_between_two_campaigns(tmp_path):
    healthy = {f"EI_{j}": 1.0 for j in range(1, 7)}
    damaged = {f"EI_{j}": float(h) for j, h in enumerate(TRUE_H, 1)}
    model = load_model("paper2021")
    base = write_tree(tmp_path / "base.nc", element_draws(3, np.ones(6)), model, healthy)
    now_draws = element_draws(4, TRUE_H)
    now = write_tree(tmp_path / "now.nc", now_draws, model, damaged)
    code, out, err = run(["compare", base, now, "-o", tmp_path / "cmp"])
    assert code == 0, err
    assert "EI_2: P(reduction > 0.05) = 1.000" in out
    table = pd.read_csv(tmp_path / "cmp" / "change.csv", index_col=0)
    np.testing.assert_allclose(table["true_change"], 1 - TRUE_H, atol=1e-15)
    # Independent check: the change of element 1 is 1 - N(1, .02) / N(1, .02), whose
    # P(> 0.05) is that of a ratio of independent normals (Monte Carlo, large sample).
    rng = np.random.default_rng(9)
    ratio = rng.normal(1, 0.02, 10**6) / rng.normal(1, 0.02, 10**6)
    assert table["P(change > 0.05)"].iloc[0] == pytest.approx(np.mean(ratio < 0.95), abs=0.01)
    assert table["P(change > 0.05)"].iloc[1] == 1.0
    assert table["change_median"].iloc[1] == pytest.approx(0.2, abs=0.01)
    assert {p.name for p in (tmp_path / "cmp").iterdir()} == {
        "change.csv",
        "change.md",
        "change.png",
    }


def test_compare_refuses_posteriors_without_the_same_elements(tmp_path):
    model = load_model("paper2021")
    base = write_tree(tmp_path / "base.nc", element_draws(3, np.ones(6)), model)
    fewer = dict(list(element_draws(4, np.ones(6)).items())[:4])
    other = write_tree(tmp_path / "other.nc", fewer, model)
    for argv, culprit in (
        ([base, other], "other.nc: free elements (EI_1, EI_2, EI_3, EI_4) differ"),
        ([base, tmp_path / "missing.nc"], "missing.nc: posterior file not found"),
        ([base, base, "--damage-threshold", "2"], "--damage-threshold 2.0"),
    ):
        code, _, err = run(["compare", *argv, "-o", tmp_path / "cmp"])
        assert code == 2 and culprit in err and err.count("\n") == 1, err
    assert not (tmp_path / "cmp").exists()
