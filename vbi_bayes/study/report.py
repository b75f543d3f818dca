"""The report of a noise study: how bias, spread, coverage and modes change with the noise.

`write_study_report(study_path, out_dir)` writes into out_dir (each file atomically):

    bias.png       median error of the point estimate and of each posterior median vs noise,
                   with the replicates' 25-75 % band; below, the median absolute error (log)
    width.png      posterior sd (median over replicates) against the actual RMSE of the
                   posterior median: an honest width lies on its RMSE
    coverage.png   fraction of replicates whose 50 % and 90 % intervals cover the truth, with
                   the binomial 95 % band of a calibrated posterior
    pp.png         P-P plot: the posterior mass below the truth, sorted over the replicates
                   of each level, with the binomial 95 % band (as bilby's make_pp_plot)
    modes.png      mean number of modes and mean mass outside the main mode vs noise
    ranks.png      simulation-based calibration (when the study has ranks): histogram of the
                   rank of the truth among L thinned draws per parameter, level and likelihood,
                   with the binomial 99 % band of uniform ranks
    ranks_ecdf.png the ranks' ECDF minus the uniform CDF, with the pointwise 99 % band
    summary.csv    one row per level, likelihood (or "point") and parameter, full precision
    summary.md     the same, rounded
    index.html     settings, the table and the figures
"""

from __future__ import annotations

import html
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import scipy.stats
import xarray as xr
from matplotlib.figure import Figure

from vbi_bayes.errors import DataError
from vbi_bayes.io import atomic_path
from vbi_bayes.study.store import read_study

__all__ = ["study_table", "write_study_report"]

DPI = 110
BAND = 0.95  # binomial band of a calibrated interval / P-P curve
RANK_BAND = 0.99  # binomial band of a rank histogram's bin / of the ranks' ECDF
#: Expected replicates per bin of a rank histogram at least (fewer bins for fewer replicates).
RANK_PER_BIN = 5
FIGURES = {
    "bias.png": "Bias against the noise level: median error over replicates (band: 25-75 % "
    "of the replicates); below, the median absolute error",
    "width.png": "Is the width honest? Posterior sd (median over replicates, solid) against "
    "the actual RMSE of the posterior median (dashed)",
    "coverage.png": "Coverage of the 50 % and 90 % intervals against the noise level; grey: "
    f"the binomial {BAND:.0%} band of a calibrated posterior",
    "pp.png": "P-P plot per level: the posterior mass below the truth over the replicates; "
    f"grey: the {BAND:.0%} band of a calibrated posterior",
    "modes.png": "Multimodality: mean number of marginal modes and mean mass outside the main mode",
}
RANK_FIGURES = {
    "ranks.png": "Simulation-based calibration: rank of the truth among L thinned posterior "
    "draws, per level and likelihood (rows) and parameter (columns); grey: the binomial "
    f"{RANK_BAND:.0%} band of a bin's count for uniform ranks (a calibrated posterior); a U "
    "shape: too narrow, a hump: too wide, a slope: biased",
    "ranks_ecdf.png": "The ranks' ECDF minus the uniform CDF (normalised rank (r + 0.5) / "
    f"(L + 1)); grey: the pointwise {RANK_BAND:.0%} band of uniform ranks",
}
POINT = "point (min J)"


def _levels(ds: xr.Dataset) -> tuple[np.ndarray, list[str]]:
    """Evenly spaced x positions for the levels (0 has no log) and their labels."""
    levels = ds["level"].values
    return np.arange(levels.size), [f"{v:g} %" for v in levels]


def _offsets(n: int) -> np.ndarray:
    """Small x shifts so that the curves of n estimates do not hide each other."""
    return np.linspace(-0.1, 0.1, n) if n > 1 else np.zeros(1)


def _positive(v: np.ndarray) -> np.ndarray:
    """NaN where a log axis cannot show the value (an exact zero at zero noise)."""
    return np.where(v > 0, v, np.nan)


def _done(ds: xr.Dataset) -> xr.DataArray:
    return ds["done"] == 1


def _colors(n: int) -> list:
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]


def _errors(ds: xr.Dataset) -> dict[str, xr.DataArray]:
    """Error of each estimate (point and posterior medians) as (level, replicate, parameter),
    NaN where not done."""
    done = _done(ds)
    out = {POINT: (ds["point_estimate"] - ds["truth"]).where(done)}
    for lik in ds["likelihood"].values:
        med = ds["posterior_median"].sel(likelihood=lik)
        out[str(lik)] = (med - ds["truth"]).where(done)
    return out


def _axes_grid(nrows: int, ncols: int, width: float = 5.2, height: float = 3.6):
    fig = Figure(figsize=(width * ncols, height * nrows), dpi=DPI, layout="constrained")
    axes = np.asarray(fig.subplots(nrows, ncols, squeeze=False))
    return fig, axes


def _level_axis(ax, ds: xr.Dataset) -> None:
    x, labels = _levels(ds)
    ax.set_xticks(x, labels, rotation=30)
    ax.set_xlabel("noise level")
    ax.grid(alpha=0.3)


def _bias_figure(ds: xr.Dataset) -> Figure:
    params = [str(p) for p in ds["parameter"].values]
    errors = _errors(ds)
    fig, axes = _axes_grid(2, len(params))
    x, _ = _levels(ds)
    offsets = _offsets(len(errors))
    for j, p in enumerate(params):
        for (name, err), color, dx in zip(
            errors.items(), _colors(len(errors)), offsets, strict=True
        ):
            e = err.sel(parameter=p).values  # (level, replicate)
            with np.errstate(all="ignore"), _quiet():
                med = np.nanmedian(e, axis=1)
                q25, q75 = np.nanpercentile(e, [25, 75], axis=1)
                mae = np.nanmedian(np.abs(e), axis=1)
            ls = "--" if name == POINT else "-"
            axes[0, j].fill_between(x + dx, q25, q75, color=color, alpha=0.15, lw=0)
            axes[0, j].plot(x + dx, med, ls, marker="o", color=color, label=name)
            axes[1, j].plot(x + dx, _positive(mae), ls, marker="o", color=color, label=name)
        axes[0, j].axhline(0.0, color="k", lw=0.8)
        axes[0, j].set_ylabel(f"{p}: estimate - truth")
        axes[0, j].set_title(f"{p}: median error (bias)")
        axes[1, j].set_yscale("log")
        axes[1, j].set_ylabel(f"{p}: median |estimate - truth|")
        axes[1, j].set_title(f"{p}: median absolute error")
        for ax in axes[:, j]:
            _level_axis(ax, ds)
    axes[0, 0].legend(fontsize="small")
    return fig


def _width_figure(ds: xr.Dataset) -> Figure:
    params = [str(p) for p in ds["parameter"].values]
    liks = [str(v) for v in ds["likelihood"].values]
    errors = _errors(ds)
    fig, axes = _axes_grid(1, len(params))
    x, _ = _levels(ds)
    done = _done(ds)
    offsets = _offsets(len(liks) + 1)
    for j, p in enumerate(params):
        ax = axes[0, j]
        for lik, color, dx in zip(liks, _colors(len(liks) + 1)[1:], offsets[1:], strict=True):
            sd = ds["posterior_sd"].sel(likelihood=lik, parameter=p).where(done).values
            e = errors[lik].sel(parameter=p).values
            with np.errstate(all="ignore"), _quiet():
                ax.plot(x + dx, _positive(np.nanmedian(sd, axis=1)), "-", marker="o",
                        color=color, label=f"{lik}: posterior sd")  # fmt: skip
                ax.plot(x + dx, _positive(np.sqrt(np.nanmean(e**2, axis=1))), "--", marker="s",
                        color=color, label=f"{lik}: RMSE of the median")  # fmt: skip
        e = errors[POINT].sel(parameter=p).values
        with np.errstate(all="ignore"), _quiet():
            ax.plot(x + offsets[0], _positive(np.sqrt(np.nanmean(e**2, axis=1))), ":",
                    marker="^", color="0.3", label="RMSE of the point estimate")  # fmt: skip
        ax.set_yscale("log")
        ax.set_ylabel(f"{p} (multiplier)")
        ax.set_title(f"{p}: posterior width vs actual error")
        _level_axis(ax, ds)
    axes[0, 0].legend(fontsize="small")
    return fig


def binomial_band(n: int, p: float | np.ndarray, level: float = BAND) -> tuple:
    """Central `level` range of a Binomial(n, p) fraction (the spread of a calibrated
    coverage or P-P curve over n replicates)."""
    a = (1 - level) / 2
    return scipy.stats.binom.ppf(a, n, p) / n, scipy.stats.binom.ppf(1 - a, n, p) / n


def _coverage_figure(ds: xr.Dataset) -> Figure:
    params = [str(p) for p in ds["parameter"].values]
    liks = [str(v) for v in ds["likelihood"].values]
    fig, axes = _axes_grid(2, len(params))
    x, _ = _levels(ds)
    n = ds["done"].sum("replicate").values
    done = _done(ds)
    for i, (prob, var) in enumerate(((0.5, "posterior_covers_50"), (0.9, "posterior_covers_90"))):
        for j, p in enumerate(params):
            ax = axes[i, j]
            lo, hi = binomial_band(np.maximum(n, 1), prob)
            ax.fill_between(x, lo, hi, color="0.85", step="mid", label=f"{BAND:.0%} band")
            ax.axhline(prob, color="k", lw=0.8)
            for lik, color in zip(liks, _colors(len(liks) + 1)[1:], strict=True):
                cov = ds[var].sel(likelihood=lik, parameter=p).where(done)
                ax.plot(x, cov.mean("replicate").values, marker="o", color=color, label=lik)
            ax.set_ylim(-0.03, 1.03)
            ax.set_ylabel("fraction covering the truth")
            ax.set_title(f"{p}: {prob:.0%} intervals")
            _level_axis(ax, ds)
    axes[0, 0].legend(fontsize="small")
    return fig


def _pp_figure(ds: xr.Dataset) -> Figure:
    params = [str(p) for p in ds["parameter"].values]
    liks = [str(v) for v in ds["likelihood"].values]
    fig, axes = _axes_grid(len(params), len(liks), width=4.2, height=4.0)
    grid = np.linspace(0, 1, 201)
    _, labels = _levels(ds)
    colors = _colors(ds.sizes["level"])
    for i, p in enumerate(params):
        for j, lik in enumerate(liks):
            ax = axes[i, j]
            n_max = 1
            for k, label in enumerate(labels):
                u = ds["posterior_truth_cdf"].sel(likelihood=lik, parameter=p).isel(level=k)
                u = np.sort(u.where(ds["done"].isel(level=k) == 1).values)
                u = u[np.isfinite(u)]
                if u.size == 0:
                    continue
                n_max = max(n_max, u.size)
                ecdf = np.searchsorted(u, grid, side="right") / u.size
                ax.plot(grid, ecdf, color=colors[k], lw=1.3, label=label)
            lo, hi = binomial_band(n_max, grid)
            ax.fill_between(grid, lo, hi, color="0.85", zorder=0)
            ax.plot([0, 1], [0, 1], "k", lw=0.8)
            ax.set_xlim(0, 1)
            ax.set_ylim(0, 1)
            ax.set_aspect("equal")
            ax.set_xlabel("posterior mass below the truth")
            ax.set_ylabel("fraction of replicates")
            ax.set_title(f"{p}, {lik}")
    axes[0, -1].legend(fontsize="x-small", title="noise", loc="lower right")
    return fig


def _modes_figure(ds: xr.Dataset) -> Figure:
    params = [str(p) for p in ds["parameter"].values]
    liks = [str(v) for v in ds["likelihood"].values]
    fig, axes = _axes_grid(2, len(params))
    x, _ = _levels(ds)
    done = _done(ds)
    top = max(2.0, float(ds["posterior_n_modes"].where(done).max()) + 0.5)
    mass_top = max(0.2, float(ds["posterior_mass_outside_main"].where(done).max()) + 0.05)
    markers = "osD^v<>"
    for j, p in enumerate(params):
        for k, (lik, color, dx) in enumerate(
            zip(liks, _colors(len(liks) + 1)[1:], _offsets(len(liks)), strict=True)
        ):
            modes = ds["posterior_n_modes"].sel(likelihood=lik, parameter=p).where(done)
            mass = ds["posterior_mass_outside_main"].sel(likelihood=lik, parameter=p).where(done)
            style = {"marker": markers[k % len(markers)], "color": color, "label": lik}
            axes[0, j].plot(x + dx, modes.mean("replicate").values, **style)
            axes[1, j].plot(x + dx, mass.mean("replicate").values, **style)
        axes[0, j].set_ylabel("mean number of modes")
        axes[0, j].set_title(f"{p}: marginal modes (simple count)")
        axes[0, j].set_ylim(0.8, top)
        axes[1, j].set_ylabel("mean mass outside the main mode")
        axes[1, j].set_title(f"{p}: mass outside the main mode")
        axes[1, j].set_ylim(-0.02, min(1.0, mass_top))
        for ax in axes[:, j]:
            _level_axis(ax, ds)
    axes[0, 0].legend(fontsize="small")
    return fig


def normalised_ranks(ds: xr.Dataset) -> xr.DataArray:
    """(rank + 0.5) / (L + 1) in (0, 1), NaN where there is no rank (not done, failed, or a
    study written before the ranks were kept): uniform for a calibrated posterior whose
    truths are drawn from its prior."""
    if "posterior_rank" not in ds:
        return xr.full_like(ds["posterior_truth_cdf"], np.nan)
    L = ds["posterior_rank_draws"].where(ds["posterior_rank_draws"] > 0)
    return ((ds["posterior_rank"] + 0.5) / (L + 1)).where(_done(ds))


def has_ranks(ds: xr.Dataset) -> bool:
    """Whether the study has at least one rank (then the report draws the rank figures)."""
    return bool(np.isfinite(normalised_ranks(ds).values).any())


def rank_bins(n: int, draws: int) -> int:
    """Bins of a rank histogram of n replicates with ranks 0..draws: a divisor of the draws + 1
    rank values (every bin holds as many), as many as keep RANK_PER_BIN replicates per bin."""
    divisors = [b for b in range(1, draws + 2) if (draws + 1) % b == 0]
    return max([b for b in divisors if b * RANK_PER_BIN <= max(n, 1)] or [1])


def rank_uniformity(u: np.ndarray, bins: int) -> float:
    """Chi-square p-value of normalised ranks `u` (finite ones) being uniform over `bins`."""
    u = u[np.isfinite(u)]
    if u.size == 0 or bins < 2:
        return float("nan")
    counts = np.histogram(u, bins=bins, range=(0.0, 1.0))[0]
    return float(scipy.stats.chisquare(counts).pvalue)


def _rank_draws(ds: xr.Dataset) -> int:
    """The study's L (0 for a file written before the ranks were kept)."""
    if "posterior_rank_draws" not in ds:
        return 0
    L = ds["posterior_rank_draws"].where(_done(ds)).max()
    return int(L) if np.isfinite(L) else 0


def _ranks_figure(ds: xr.Dataset) -> Figure:
    params = [str(p) for p in ds["parameter"].values]
    liks = [str(v) for v in ds["likelihood"].values]
    _, labels = _levels(ds)
    u_all, draws = normalised_ranks(ds), _rank_draws(ds)
    rows = [(k, lik) for k in range(len(labels)) for lik in liks]
    fig, axes = _axes_grid(len(rows), len(params), width=4.2, height=2.6)
    for i, (k, lik) in enumerate(rows):
        for j, p in enumerate(params):
            ax = axes[i, j]
            u = u_all.sel(likelihood=lik, parameter=p).isel(level=k).values
            u = u[np.isfinite(u)]
            bins = rank_bins(u.size, draws)
            lo, hi = binomial_band(max(u.size, 1), 1.0 / bins, RANK_BAND)
            ax.axhspan(lo * u.size, hi * u.size, color="0.85", zorder=0)
            ax.axhline(u.size / bins, color="k", lw=0.8)
            ax.hist(u * (draws + 1), bins=bins, range=(0, draws + 1), color="C0",
                    edgecolor="white")  # fmt: skip
            p_value = rank_uniformity(u, bins)
            ax.set_title(f"{p}, {lik}, {labels[k]} (n {u.size}, chi2 p {p_value:.2g})",
                         fontsize="small")  # fmt: skip
            ax.set_xlim(0, draws + 1)
            ax.set_xlabel(f"rank of the truth among L = {draws} draws")
            ax.set_ylabel("replicates")
    return fig


def _ranks_ecdf_figure(ds: xr.Dataset) -> Figure:
    params = [str(p) for p in ds["parameter"].values]
    liks = [str(v) for v in ds["likelihood"].values]
    fig, axes = _axes_grid(len(params), len(liks), width=4.2, height=3.2)
    grid = np.linspace(0, 1, 201)
    _, labels = _levels(ds)
    colors = _colors(ds.sizes["level"])
    u_all = normalised_ranks(ds)
    for i, p in enumerate(params):
        for j, lik in enumerate(liks):
            ax = axes[i, j]
            n_max = 1
            for k, label in enumerate(labels):
                u = u_all.sel(likelihood=lik, parameter=p).isel(level=k).values
                u = np.sort(u[np.isfinite(u)])
                if u.size == 0:
                    continue
                n_max = max(n_max, u.size)
                ecdf = np.searchsorted(u, grid, side="right") / u.size
                ax.plot(grid, ecdf - grid, color=colors[k], lw=1.3, label=label)
            lo, hi = binomial_band(n_max, grid, RANK_BAND)
            ax.fill_between(grid, lo - grid, hi - grid, color="0.85", zorder=0)
            ax.axhline(0, color="k", lw=0.8)
            ax.set_xlim(0, 1)
            ax.set_xlabel("normalised rank")
            ax.set_ylabel("ECDF - uniform")
            ax.set_title(f"{p}, {lik}")
    axes[0, -1].legend(fontsize="x-small", title="noise", loc="lower right")
    return fig


class _quiet:
    """Silence numpy's all-NaN warnings (levels with no finished replicate yet)."""

    def __enter__(self):
        import warnings

        self._ctx = warnings.catch_warnings()
        self._ctx.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *exc):
        return self._ctx.__exit__(*exc)


def _posterior_columns(ds: xr.Dataset, level, likelihood: str, parameter) -> dict:
    """The posterior-only columns of one row of `study_table`."""
    done = _done(ds).sel(level=level)
    at = {"level": level, "likelihood": likelihood}
    one = {**at, "parameter": parameter}

    def mean(var: str) -> float:
        return float(ds[var].sel(one).where(done).mean())

    verdicts = [str(v) for v in ds["verdict"].sel(at).values[done.values]]
    # z against each replicate's own truth: sd 1 over the replicates when calibrated
    # (files written before the truth was per replicate have it per parameter only)
    truth = ds["truth"].sel({k: v for k, v in one.items() if k in ds["truth"].dims})
    z = ((ds["posterior_mean"].sel(one) - truth) / ds["posterior_sd"].sel(one)).where(done).values
    u = normalised_ranks(ds).sel(one).values
    return {
        "median_sd": float(ds["posterior_sd"].sel(one).where(done).median()),
        "coverage_50": mean("posterior_covers_50"),
        "coverage_90": mean("posterior_covers_90"),
        "mean_modes": mean("posterior_n_modes"),
        "mean_mass_outside": mean("posterior_mass_outside_main"),
        "z_sd": float(np.nanstd(z)) if np.isfinite(z).any() else float("nan"),
        "rank_chi2_p": rank_uniformity(u, rank_bins(int(np.isfinite(u).sum()), _rank_draws(ds))),
        "failed": sum(v.startswith("failed") for v in verdicts),
        # a verdict names the failed checks: "not converged (rhat, mode_masses)"
        "not_converged": sum(v.startswith("not converged") for v in verdicts),
        "median_wall_s": float(ds["posterior_wall_s"].sel(at).where(done).median()),
        "median_evaluations": float(ds["posterior_evaluations"].sel(at).where(done).median()),
        **_adequacy_columns(ds, at, one, done, truth),
    }


def _adequacy_columns(
    ds: xr.Dataset, at: dict, one: dict, done: xr.DataArray, truth: xr.DataArray
) -> dict:
    """adequate (replicates the model checks passed) and adequate_wrong (of those, the ones
    whose posterior is wrong: |median - truth| > 3 sd or the 90 % interval misses the truth;
    truth: the replicates' own, as `_posterior_columns` selects it), NaN for a study made
    before the model checks entered it."""
    if "model_adequate" not in ds:
        return {"adequate": math.nan, "adequate_wrong": math.nan}
    ok = ds["model_adequate"].sel(at).where(done)
    if not bool(ok.notnull().any()):
        return {"adequate": math.nan, "adequate_wrong": math.nan}
    z = (ds["posterior_median"].sel(one) - truth) / ds["posterior_sd"].sel(one)
    wrong = (np.abs(z) > 3) | (ds["posterior_covers_90"].sel(one) == 0)
    return {"adequate": float((ok == 1).sum()), "adequate_wrong": float(((ok == 1) & wrong).sum())}


def study_table(ds: xr.Dataset) -> pd.DataFrame:
    """One row per (level, estimate, parameter); estimate is "point (min J)" or a likelihood.

    Columns: n (replicates done), median_error, mae (median absolute error), rmse; for the
    posteriors also median_sd, coverage_50, coverage_90, mean_modes, mean_mass_outside,
    z_sd (sd of (mean - truth) / sd over the replicates: 1 when calibrated), rank_chi2_p (the
    chi-square p-value of uniform ranks, `rank_bins` bins; NaN without ranks), failed and
    not_converged (replicates); median_wall_s and median_evaluations; adequate and
    adequate_wrong (replicates the model checks passed, and of those the wrong ones).
    """
    done = _done(ds)
    rows = []
    with np.errstate(all="ignore"), _quiet():
        for level in ds["level"].values:
            d = done.sel(level=level)
            for name, err in _errors(ds).items():
                for p in ds["parameter"].values:
                    e = err.sel(level=level, parameter=p).values
                    row = {
                        "level": float(level), "estimate": name, "parameter": str(p),
                        "n": int(d.sum()), "median_error": np.nanmedian(e),
                        "mae": np.nanmedian(np.abs(e)), "rmse": np.sqrt(np.nanmean(e**2)),
                    }  # fmt: skip
                    if name == POINT:
                        row["median_wall_s"] = float(
                            ds["point_wall_s"].sel(level=level).where(d).median()
                        )
                        row["median_evaluations"] = float(
                            ds["point_evaluations"].sel(level=level).where(d).median()
                        )
                    else:
                        row |= _posterior_columns(ds, level, name, p)
                    rows.append(row)
    return pd.DataFrame(rows)


def _fmt(v) -> str:
    if isinstance(v, float):
        if math.isnan(v):
            return ""
        return f"{v:.4g}"
    return str(v)


def _markdown(table: pd.DataFrame) -> str:
    lines = ["| " + " | ".join(table.columns) + " |", "|" + "---|" * len(table.columns)]
    for row in table.itertuples(index=False):
        lines.append("| " + " | ".join(_fmt(v) for v in row) + " |")
    return "\n".join(lines) + "\n"


def study_headline(table: pd.DataFrame) -> list[tuple[str, str, str]]:
    """The study's answer, one line per estimate (the point estimate, each likelihood's
    posterior): per parameter the median absolute error at the lowest and the highest level
    and, for a posterior, the 90 % coverage over all levels (nominal 0.9) and its failed or
    unconverged runs. (label, text, state: "ok", "bad" or "")."""
    lines = []
    if table.empty:
        return [("study", "no replicate done yet", "bad")]
    lo, hi = table["level"].min(), table["level"].max()
    for estimate, rows in table.groupby("estimate", sort=False):
        parts, state = [], ""
        for parameter, g in rows.groupby("parameter", sort=False):
            g = g.sort_values("level")
            part = f"{parameter}: median |error| {g['mae'].iloc[0]:.3g} .. {g['mae'].iloc[-1]:.3g}"
            if "coverage_90" in g and estimate != POINT and g["n"].sum() > 0:
                cover = float((g["coverage_90"] * g["n"]).sum() / g["n"].sum())
                part += f", 90 % coverage {cover:.2f}"
                ok = abs(cover - 0.9) <= max(0.1, 3 * math.sqrt(0.09 / g["n"].sum()))
                state = "bad" if not ok or state == "bad" else "ok"
            if "rank_chi2_p" in g and g["rank_chi2_p"].notna().any():  # an SBC study
                part += f", ranks' chi-square p >= {g['rank_chi2_p'].min():.2g}"
            parts.append(part)
        text = f"at {lo:g} .. {hi:g} % noise: " + "; ".join(parts)
        if estimate != POINT:
            failed = int(rows.drop_duplicates("level")["failed"].sum())
            unconverged = int(rows.drop_duplicates("level")["not_converged"].sum())
            if failed or unconverged:
                text += f"; {failed} failed, {unconverged} not converged"
                state = "bad"
        lines.append((str(estimate), text, state))
    return lines


def _html(source: Path, ds: xr.Dataset, table: pd.DataFrame) -> str:
    from vbi_bayes.reporting.posterior_report import CSS, wide_table

    esc = html.escape
    design = json.loads(ds.attrs.get("design", "{}"))
    facts = {
        "study file": source.name,
        "replicates done": f"{int(ds['done'].sum())} of {ds['done'].size}",
        "levels (%)": ", ".join(f"{v:g}" for v in ds["level"].values),
        "replicates per level": ds.sizes["replicate"],
        "free parameters": ", ".join(str(p) for p in ds["parameter"].values),
        "likelihoods": ", ".join(str(v) for v in ds["likelihood"].values),
        "sampler": ds.attrs.get("sampler", ds.attrs.get("engine", "")),
        "noise kind": ds.attrs.get("noise_kind", ""),
        "study seed": ds.attrs.get("seed", ""),
        "truth": ds.attrs.get("truth", "nominal")
        + (f" (ranks among L = {_rank_draws(ds)} thinned draws)" if has_ranks(ds) else ""),
        "point estimate": f"identify.fit, method {design.get('fit_method', '')}",
        "version": ds.attrs.get("vbi_bayes_version", ""),
    }
    rows = "".join(f"<tr><th>{esc(k)}</th><td>{esc(str(v))}</td></tr>" for k, v in facts.items())
    shown_figures = {**FIGURES, **(RANK_FIGURES if has_ranks(ds) else {})}
    figures = "".join(
        f'<figure><img src="{name}" alt="{esc(name)}"><figcaption>{esc(caption)}</figcaption>'
        "</figure>"
        for name, caption in shown_figures.items()
    )
    shown = table.astype(object).map(_fmt)
    title = f"Noise study: {source.name}"
    done = f"{int(ds['done'].sum())} of {ds['done'].size} replicates done"
    answer = f"<li><b>study</b> {esc(done)}</li>" + "".join(
        f'<li class="{state}"><b>{esc(label)}</b> {esc(text)}</li>'
        for label, text, state in study_headline(table)
    )
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{esc(title)}</title>
<meta name="viewport" content="width=device-width, initial-scale=1">
<style>{CSS}</style></head><body>
<h1>{esc(title)}</h1>
<ul class="answer">{answer}</ul>
<h2>Figures</h2>{figures}
<h2>Summary</h2>
<p>Per level, estimate and parameter over the finished replicates: median error (bias), median
absolute error, RMSE; for each posterior the median sd, the coverage of the 50 % and 90 %
central intervals, the mean number of marginal modes and mass outside the main one, failed and
not converged runs. Also in <a href="summary.csv">summary.csv</a> and
<a href="summary.md">summary.md</a>.</p>
{wide_table(shown.to_html(classes="summary", border=0, index=False))}
<details class="settings"><summary>Study settings</summary>
<table class="facts">{rows}</table>
<details><summary>model TOML</summary><pre>{esc(ds.attrs.get("model_toml", ""))}</pre></details>
<details><summary>design</summary><pre>{esc(json.dumps(design, indent=1))}</pre></details>
</details>
</body></html>
"""


def write_study_report(study_path: str | Path, out_dir: str | Path) -> Path:
    """Write the report of a study file into `out_dir`; return the index.html path."""
    ds = read_study(study_path)
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise DataError(f"{out_dir}: report folder exists and is not a folder")
    if int(ds["done"].sum()) == 0:
        raise DataError(f"{study_path}: no replicate is done yet")
    out_dir.mkdir(parents=True, exist_ok=True)
    makers = {
        "bias.png": _bias_figure, "width.png": _width_figure, "coverage.png": _coverage_figure,
        "pp.png": _pp_figure, "modes.png": _modes_figure,
    }  # fmt: skip
    if has_ranks(ds):
        makers |= {"ranks.png": _ranks_figure, "ranks_ecdf.png": _ranks_ecdf_figure}
    for name, make in makers.items():
        with atomic_path(out_dir / name) as tmp:
            make(ds).savefig(tmp)
    table = study_table(ds)
    with atomic_path(out_dir / "summary.csv") as tmp:
        table.to_csv(tmp, index=False)
    with atomic_path(out_dir / "summary.md") as tmp:
        tmp.write_text(_markdown(table))
    with atomic_path(out_dir / "index.html") as tmp:
        tmp.write_text(_html(Path(study_path), ds, table), encoding="utf-8")
    return out_dir / "index.html"
