"""A self-contained HTML report of one posterior file: figures, summary table and warnings.

`write_report(posterior_path, out_dir)` writes into out_dir:

    index.html     run facts, warnings, summary table, physical values, correlation matrix
                   and the figures
    corner.png     corner plot, 5/50/95 % quantiles, truths marked when known (>= 1000 px)
    trace.png      draws of every walker (coloured by ensemble) and the marginal per ensemble
    rank.png       rank histograms per walker as a heat map (uniform when the chains agree)
    marginals.png  each marginal posterior against its prior density (own axis), truth line
    summary.csv    the `summarize` table, full precision
    summary.md     the same table, rounded, as Markdown, and the physical values with units
                   (and the modes table, when found)
    modes.csv      the modes: location, local sd, mass and its Monte Carlo error (when found)
    scan.png       the likelihood scan that located the modes, beside the posterior
    damage.png     per-element EI free: the damage map along the span (`damage_report`)
    damage.csv     the same per element: P(EI_j < (1 - d) EI_j,ref), the reduction's interval
    warnings.txt   one warning a line (empty when every diagnostic passed)

The figures can be ``svg`` or ``pdf`` instead of ``png`` (``fmt``). Multipliers are shown
beside the physical values they scale (EI = 1.56e11 N m^2 x 0.9994 = 1.559e11 N m^2), from the
model stored in the posterior file.

Only the report's own files are replaced: a folder that also holds other files (the posterior
itself, say) is refused unless ``force``, which writes beside them and keeps them. Everything is
written to a temporary folder first and moved into place at the end, so a failed run leaves
the old report (or nothing) behind.
"""

from __future__ import annotations

import html
import math
import os
import shutil
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import corner
import numpy as np
import pandas as pd
import scipy.stats
import xarray as xr
from matplotlib.colors import TwoSlopeNorm
from matplotlib.figure import Figure

from vbi_bayes.errors import DataError, OutputError
from vbi_bayes.posterior.diagnostics import (
    RunInfo,
    ci_columns,
    diagnostic_warnings,
    posterior_correlation,
    summarize,
    validate_tree,
)
from vbi_bayes.priors.damage import DEFAULT_THRESHOLD
from vbi_bayes.reporting import damage_report

CI_PROB = 0.9
#: Figure name (without suffix) -> caption.
FIGURES = {
    "corner": "Corner plot (5, 50, 95 % quantiles dashed; truth in blue)",
    "trace": "Trace of every walker and marginal per ensemble",
    "rank": "Rank histograms per walker (uniform, i.e. white, when chains agree)",
    "marginals": "Marginal posteriors (bars, left axis) against their priors (line, right axis)",
}
#: Figure formats a report can be written in.
FORMATS = ("png", "svg", "pdf")
#: The report's files besides the figures.
TABLES = ("index.html", "summary.csv", "summary.md", "warnings.txt", "modes.csv", "damage.csv")
#: Figures only a posterior with modes and a likelihood scan gets (beside the page, not in
#: the figure list).
MODE_FIGURES = ("scan", "damage")
#: Every file name a report may write: only these are ever replaced in an existing folder.
OWN_FILES = frozenset(TABLES) | {
    f"{name}.{fmt}" for name in (*FIGURES, *MODE_FIGURES) for fmt in FORMATS
}
MAX_CORNER_SAMPLES = 50_000
MAX_TRACE_POINTS = 1_000
RANK_BINS = 20
DPI = 100
#: Smallest side of the corner plot (inches at DPI): readable, at least 1000 px.
CORNER_MIN_INCHES = 10.0


def load_posterior(path: str | Path) -> xr.DataTree:
    """Read a posterior file into memory and check its structure.

    Raises DataError naming the file when it is missing, unreadable, or not a posterior file
    (missing group, attribute or parameter variable).
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: posterior file not found")
    try:
        with xr.open_datatree(path, engine="h5netcdf") as tree:
            tree = tree.load()
    except (OSError, ValueError, KeyError, TypeError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise DataError(f"{path}: not a readable NetCDF posterior file ({reason})") from None
    try:
        validate_tree(tree)
    except DataError as exc:
        raise DataError(f"{path}: not a posterior file: {exc}") from None
    return tree


def drop_draws(tree: xr.DataTree, n: int) -> xr.DataTree:
    """A copy of `tree` without the first `n` draws of its posterior and sample_stats."""
    draws = tree["posterior"].sizes["draw"]
    if not 0 <= n <= draws - 4:
        raise DataError(f"burn_in_extra = {n}: must lie in [0, {draws - 4}] ({draws} draws)")
    tree = tree.copy()
    for group in ("posterior", "sample_stats"):
        if group in tree.children:
            tree[group] = tree[group].to_dataset().isel(draw=slice(n, None))
    return tree


def write_report(
    posterior_path: str | Path,
    out_dir: str | Path,
    *,
    burn_in_extra: int = 0,
    force: bool = False,
    fmt: str = "png",
    damage_threshold: float = DEFAULT_THRESHOLD,
) -> Path:
    """Write the report of `posterior_path` into `out_dir` and return the index.html path.

    `burn_in_extra` drops that many more draws from the start of every chain; `fmt` is the
    figures' format (png, svg or pdf); `damage_threshold` the d of the damage section's
    P(EI_j < (1 - d) EI_j,ref). In an existing out_dir only the report's own files
    (OWN_FILES) are replaced; one that holds the posterior or any other file is refused
    (OutputError) unless `force`, which keeps those files. Only out_dir itself is created,
    never its parent. Bad input raises DataError naming the file and creates nothing.
    """
    if fmt not in FORMATS:
        raise OutputError(f"format {fmt!r}: choose one of {', '.join(FORMATS)}")
    if not 0 < damage_threshold < 1:
        raise OutputError(f"damage threshold: a fraction in (0, 1), got {damage_threshold!r}")
    out_dir = Path(out_dir)
    check_report_folder(out_dir, posterior_path, force=force)
    tree = load_posterior(posterior_path)
    if burn_in_extra:
        tree = drop_draws(tree, burn_in_extra)
    existed = out_dir.is_dir()
    staging = Path(
        tempfile.mkdtemp(prefix=".report.tmp-", dir=out_dir if existed else out_dir.parent)
    )
    try:
        _write_all(tree, Path(posterior_path), staging, burn_in_extra, fmt, damage_threshold)
        if existed:
            _replace_own_files(staging, out_dir)
        else:
            staging.rename(out_dir)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return out_dir / "index.html"


def check_report_folder(out_dir: Path, posterior_path: str | Path, *, force: bool) -> None:
    """Refuse a report folder that cannot be written, or whose files a report would mix with
    or destroy: the input posterior, or files that no report writes (unless ``force``)."""
    from vbi_bayes.io import check_output_folder

    check_output_folder(out_dir, "report folder")
    if not out_dir.is_dir():
        return
    source = Path(posterior_path)
    inside = source.exists() and source.resolve().parent == out_dir.resolve()
    if inside and source.name in OWN_FILES:
        raise OutputError(f"{out_dir}: the report would overwrite its input {source.name}")
    foreign = sorted(p.name for p in out_dir.iterdir() if p.name not in OWN_FILES)
    if foreign and not force:
        if inside:  # name the input first
            foreign = [source.name] + [n for n in foreign if n != source.name]
        more = f" and {len(foreign) - 3} more" if len(foreign) > 3 else ""
        what = f"its input {source.name} and " if inside else ""
        raise OutputError(
            f"{out_dir}: report folder holds {what}files a report does not write "
            f"({', '.join(foreign[:3])}{more}); give a new or empty folder, or --force to "
            "write the report beside them (they are kept)"
        )


def _replace_own_files(staging: Path, out_dir: Path) -> None:
    """Move the new report's files over the old ones; drop old report files it no longer
    has (figures of another format); leave every other file alone."""
    new = {p.name for p in staging.iterdir()}
    for name in sorted(OWN_FILES - new):
        old = out_dir / name
        if old.is_file():
            old.unlink()
    for name in sorted(new):
        os.replace(staging / name, out_dir / name)


def _write_all(
    tree: xr.DataTree,
    source: Path,
    folder: Path,
    burn_in_extra: int,
    fmt: str = "png",
    damage_threshold: float = DEFAULT_THRESHOLD,
) -> None:
    info = RunInfo.from_tree(tree)
    summary = summarize(tree, ci_prob=CI_PROB)
    correlation = posterior_correlation(tree)
    warnings = diagnostic_warnings(summary, correlation)
    samples = _samples(tree, info)
    scales = physical_scales(info)
    plotters: dict[str, Callable[[], Figure]] = {
        "corner": lambda: _corner_figure(samples, info, scales),
        "trace": lambda: _trace_figure(samples, info, scales),
        "rank": lambda: _rank_figure(samples, info),
        "marginals": lambda: _marginals_figure(tree, samples, info, scales),
    }
    modes = _modes_table(tree, info)
    if "scan" in tree.children:
        plotters["scan"] = lambda: _scan_figure(tree, samples, info)
    for name, plot in plotters.items():
        plot().savefig(folder / f"{name}.{fmt}", dpi=DPI)
    summary.to_csv(folder / "summary.csv")
    table = _formatted(summary)
    values = physical_values(summary, scales)
    markdown = markdown_table(table)
    if values:
        markdown += "\nPhysical values (multiplier x nominal; mean, sd, 90 % interval):\n\n"
        markdown += "".join(f"- {line}\n" for line in values)
    if modes is not None:
        modes.to_csv(folder / "modes.csv")
        markdown += "\n## Modes\n\n" + markdown_table(_formatted_modes(modes))
    (folder / "summary.md").write_text(markdown, encoding="utf-8")
    (folder / "warnings.txt").write_text("".join(w + "\n" for w in warnings), encoding="utf-8")
    page = _html_page(
        source, info, summary, table, correlation, warnings, burn_in_extra, values, fmt, scales
    )
    if modes is not None:
        section = (
            "<h2>Modes</h2><p>Modes found by the likelihood scan (location, local sd of the "
            "Gaussian fit), their mass in the posterior draws with its Monte Carlo standard "
            'error, and the scan\'s Laplace estimate. Also in <a href="modes.csv">modes.csv'
            "</a>.</p>" + _formatted_modes(modes).to_html(classes="modes", border=0)
        )
        page = page.replace("<h2>Summary</h2>", section + "\n<h2>Summary</h2>", 1)
    if "scan" in plotters:
        fig = (f'<figure><img src="scan.{fmt}" alt="likelihood scan"><figcaption>Likelihood '
               "scan along each parameter through the MAP (line, right axis) beside the "
               "posterior (histogram); modes found marked. Below: the posterior's "
               "neighbourhood (shaded above), zoomed (the scan holds the others at the MAP)"
               "</figcaption></figure>")  # fmt: skip
        page = page.replace("<h2>Figures</h2>", "<h2>Figures</h2>" + fig, 1)
    section = _damage_section(samples, info, damage_threshold, folder, fmt)
    if section:
        page = page.replace("<h2>Summary</h2>", section + "\n<h2>Summary</h2>", 1)
    (folder / "index.html").write_text(page, encoding="utf-8")


def _damage_section(
    samples: dict[str, np.ndarray], info: RunInfo, d: float, folder: Path, fmt: str
) -> str:
    """damage.csv, the damage figure and the HTML section, when per-element EI are free
    and the posterior holds its model (the reference); else nothing."""
    from vbi_bayes.config import parse_model
    from vbi_bayes.errors import VBIError

    names = damage_report.element_names(info.free_parameters)
    if not names or not info.model_toml:
        return ""
    from vbi_bayes.identify.parameters import ei_zones

    try:
        model = parse_model(info.model_toml, "posterior model_toml")
        zones = ei_zones(model)  # EI_j of zones: one bar per zone
        m = damage_report.damage_map({n: samples[n] for n in names}, model.bridge, d,
                                     info.truths, zones)  # fmt: skip
    except VBIError:
        return ""
    table = damage_report.damage_table(m)
    table.to_csv(folder / "damage.csv")
    fig = damage_report.damage_figure(m, f"Damage map: P(EI_j < (1 - {d:g}) EI_j,ref)")
    fig.savefig(folder / f"damage.{fmt}", dpi=DPI)
    return damage_report.damage_html(m, f"damage.{fmt}", table)


def physical_scales(info: RunInfo) -> dict[str, tuple[float, str]]:
    """Parameter -> (nominal value, unit) for every multiplier whose nominal value the model
    stored in the posterior gives (empty without a model)."""
    from vbi_bayes.config import parse_model
    from vbi_bayes.errors import VBIError
    from vbi_bayes.identify.parameters import nominal_value, parameter_unit

    if not info.model_toml:
        return {}
    try:
        model = parse_model(info.model_toml, "posterior model_toml")
    except VBIError:
        return {}
    scales = {}
    for name in info.free_parameters:
        value = nominal_value(model, name)
        if value is not None:
            scales[name] = (value, parameter_unit(name))
    return scales


def physical_values(summary: pd.DataFrame, scales: dict[str, tuple[float, str]]) -> list[str]:
    """One line per scaled parameter: ``EI = 1.56e+11 N m^2 x 0.9994 = 1.559e+11 N m^2
    (sd ...; 90 %: ... .. ... N m^2)``."""
    lb, ub = ci_columns(CI_PROB)
    lines = []
    for name, (nominal, unit) in scales.items():
        row = summary.loc[name]
        u = f" {unit}" if unit and unit != "1" else ""
        if nominal == 0.0:  # free in its own unit: the values are physical already
            lines.append(
                f"{name} = {row['mean']:.5g}{u} (sd {row['sd']:.3g}{u}; "
                f"{CI_PROB:.0%}: {row[lb]:.5g} .. {row[ub]:.5g}{u}; in its own unit)"
            )
            continue
        lines.append(
            f"{name} = {nominal:.4g}{u} x {row['mean']:.5g} = {nominal * row['mean']:.5g}{u} "
            f"(sd {nominal * row['sd']:.3g}{u}; {CI_PROB:.0%}: {nominal * row[lb]:.5g} .. "
            f"{nominal * row[ub]:.5g}{u})"
        )
    return lines


def _unit_of(name: str, scales: dict[str, tuple[float, str]]) -> tuple[float, str]:
    """(scale, unit) that turn a parameter's draws into its physical value: the nominal value
    for a multiplier; 1 and m/s^2 for a sensor noise sd; 1 and no unit otherwise."""
    if name in scales:
        nominal, unit = scales[name]
        return nominal, "" if unit in ("", "1") else unit
    if name.partition("@")[0].startswith("sigma_"):
        return 1.0, "m/s^2"
    return 1.0, "" if name.partition("@")[0].startswith("phi_") else "x nominal"


def headline(
    summary: pd.DataFrame,
    info: RunInfo,
    scales: dict[str, tuple[float, str]],
    warnings: Sequence[str],
) -> list[tuple[str, str, str]]:
    """The report's answer, one line each: every parameter's physical value (posterior mean)
    with its units and 90 % interval, and the truth when the data carry it; then the
    sampler's verdict and the model's. (label, text, state: "ok", "bad" or "" (neutral))."""
    lb, ub = ci_columns(CI_PROB)
    lines = []
    for name in info.free_parameters:
        row = summary.loc[name]
        k, unit = _unit_of(name, scales)
        u = f" {unit}" if unit else ""
        text = (f"{k * row['mean']:.4g}{u}, {CI_PROB:.0%} interval {k * row[lb]:.4g} .. "
                f"{k * row[ub]:.4g}{u}")  # fmt: skip
        state = ""
        truth = (info.truths or {}).get(name)
        if truth is not None and np.isfinite(truth):
            inside = row[lb] <= truth <= row[ub]
            text += (f"; truth {k * truth:.4g}{u} ({'inside' if inside else 'outside'} the "
                     "interval)")  # fmt: skip
            state = "ok" if inside else "bad"
        lines.append((name, text, state))
    run_lines = [w for w in warnings if w != info.model_warning]
    if info.converged is False:
        failed = [k for k, ok in info.checks.items() if not ok]
        sampler = ("not converged" + (f" (failed: {', '.join(failed)})" if failed else "")
                   + "; do not trust this posterior")  # fmt: skip
        state = "bad"
    elif run_lines:
        sampler = (f"{'converged, but ' if info.converged else ''}{len(run_lines)} diagnostic "
                   f"warning{'s' if len(run_lines) != 1 else ''} (see Diagnostics)")  # fmt: skip
        state = "bad"
    else:
        sampler = ("converged: every check passed" if info.converged else
                   "every diagnostic passed")  # fmt: skip
        state = "ok"
    lines.append((f"sampler ({info.sampler})", sampler, state))
    if info.model_adequate is None:
        lines.append(("model", "not checked (this likelihood has no innovations to test)", ""))
    elif info.model_adequate:
        lines.append(("model", "adequate: the residuals are white, with the sensor's sd", "ok"))
    else:
        # the warning says "model misfit: ..." itself
        warning = (info.model_warning or "").removeprefix("model misfit: ")
        lines.append(("model", f"misfit: {warning or 'see Diagnostics'}", "bad"))
    return lines


def _axis_name(name: str) -> str:
    """A marginal's axis: ``EI multiplier``; the noise parameters are no multipliers:
    ``sigma_z_s1 (m/s^2)`` (a sensor noise sd), ``phi_z_s1 (AR(1) coefficient)``."""
    if name.partition("@")[0].startswith("sigma_"):
        return f"{name} (m/s^2, sensor noise sd)"
    if name.partition("@")[0].startswith("phi_"):
        return f"{name} (AR(1) coefficient)"
    return f"{name} multiplier"


def _label(name: str, scales: dict[str, tuple[float, str]]) -> str:
    """Axis label of a multiplier: ``EI (x 1.56e+11 N m^2)``."""
    if name not in scales:
        return name
    nominal, unit = scales[name]
    if nominal == 0.0:  # free in its own unit
        return f"{name} ({unit})" if unit and unit != "1" else name
    return f"{name} (x {nominal:.4g}{' ' + unit if unit and unit != '1' else ''})"


#: Modes listed in the report: at least this mass in the draws or in the Laplace estimate.
MIN_MODE_MASS = 1e-3


def _modes_table(tree: xr.DataTree, info: RunInfo) -> pd.DataFrame | None:
    """The posterior file's modes table (modes with some mass, and `other`), or None."""
    if "modes" not in tree.children:
        return None
    ds = tree["modes"].to_dataset()
    columns = [c for n in info.free_parameters for c in (f"{n}_location", f"{n}_sd")]
    df = ds[[*columns, "mass", "mass_mcse", "laplace_share"]].to_dataframe()
    keep = (df["mass"] >= MIN_MODE_MASS) | (df["laplace_share"].fillna(0) >= MIN_MODE_MASS)
    return df[keep]


def _formatted_modes(modes: pd.DataFrame) -> pd.DataFrame:
    table = modes.astype(object).map(_format_value)
    for col in ("mass", "mass_mcse", "laplace_share"):
        table[col] = [f"{100 * v:.2f} %" if np.isfinite(v) else "" for v in modes[col]]
    return table


def _mode_marks(tree: xr.DataTree, name: str) -> list[tuple[float, float]]:
    """(location of `name`, mass) of each mode with at least 1 % of the draws, in order of
    location (so that staggered labels of neighbouring modes differ in height)."""
    if "modes" not in tree.children:
        return []
    ds = tree["modes"].to_dataset()
    loc, mass = ds[f"{name}_location"].values, ds["mass"].values
    return sorted((float(x), float(m)) for x, m in zip(loc, mass, strict=True)
                  if np.isfinite(x) and m >= 0.01)  # fmt: skip


#: The zoomed panel of the scan figure: the posterior's 0.1 .. 99.9 % range, widened by this
#: share of it on each side.
ZOOM_PAD = 0.5


def _zoom_range(draws: np.ndarray) -> tuple[float, float]:
    lo, hi = (float(v) for v in np.quantile(draws, [0.001, 0.999]))
    width = hi - lo if hi > lo else max(abs(lo), 1.0) * 1e-6
    return lo - ZOOM_PAD * width, hi + ZOOM_PAD * width


def _scan_figure(tree: xr.DataTree, samples: dict[str, np.ndarray], info: RunInfo) -> Figure:
    """Per parameter: the likelihood scan over the prior's range beside the posterior (top),
    and the posterior's neighbourhood (bottom: the same, zoomed to the draws' 0.1 .. 99.9 %
    range), where a narrow posterior is more than a spike on the prior's axis."""
    names = list(info.free_parameters)
    scan = tree["scan"].to_dataset()
    fig = Figure(figsize=(5.0 * len(names), 6.4), layout="constrained")
    grid = fig.subplots(2, len(names), squeeze=False)
    for column, name in enumerate(names):
        ax, zoom = grid[0, column], grid[1, column]
        x = scan[f"{name}_value"].values
        lp = scan[f"{name}_log_posterior"].values
        rel = np.where(np.isfinite(lp), lp - np.nanmax(np.where(np.isfinite(lp), lp, np.nan)),
                       np.nan)  # fmt: skip
        draws = samples[name].ravel()
        ax.hist(draws, bins=120, range=(x[0], x[-1]), density=True,
                color="tab:blue", alpha=0.5, label="posterior")  # fmt: skip
        ax.set_xlabel(f"{name} (prior's range)")
        ax.set_yticks([])
        twin = ax.twinx()
        twin.plot(x, np.maximum(rel, -60), color="k", lw=1, label="scan")
        twin.set_ylabel("log posterior - max (scan)")
        twin.set_ylim(-60, 5)
        for i, (loc, mass) in enumerate(_mode_marks(tree, name)):
            twin.axvline(loc, color="tab:red", ls=":", lw=1)
            # staggered so that the labels of close modes do not overlap
            twin.annotate(f"{100 * mass:.1f} %", (loc, 2 - 7 * (i % 3)), fontsize=7,
                          color="tab:red", ha="center")  # fmt: skip
        lo, hi = _zoom_range(draws)
        ax.axvspan(lo, hi, color="tab:orange", alpha=0.25, lw=0)
        zoom.hist(draws, bins=60, range=(lo, hi), density=True, color="tab:blue", alpha=0.5)
        zoom.set_xlim(lo, hi)
        zoom.set_xlabel(f"{name} (posterior's neighbourhood, shaded above)")
        zoom.set_yticks([])
        ztwin = zoom.twinx()
        inside = (x >= lo) & (x <= hi) & np.isfinite(rel)
        if inside.sum() >= 2:
            ztwin.plot(x[inside], rel[inside], color="k", lw=1, marker="." if inside.sum() < 30
                       else None)  # fmt: skip
        else:
            ztwin.annotate("the scan's grid is coarser than the posterior", (0.5, 0.9),
                           xycoords="axes fraction", ha="center", fontsize=8)  # fmt: skip
        ztwin.set_ylabel("log posterior - max (scan)")
        if inside.sum() >= 2:
            ztwin.set_ylim(max(float(np.min(rel[inside])), -30.0) - 1.0, 2.0)
        truth = (info.truths or {}).get(name)
        if truth is not None and lo <= truth <= hi:
            zoom.axvline(truth, color="tab:green", lw=1.5, label="truth")
            zoom.legend(loc="upper left", fontsize=8)
    return fig


def _samples(tree: xr.DataTree, info: RunInfo) -> dict[str, np.ndarray]:
    """Posterior draws per parameter, shape (ensemble, walker, draw)."""
    shape = (info.n_ensembles, info.nwalkers, -1)
    return {
        name: np.asarray(tree["posterior"][name].values, dtype=float).reshape(shape)
        for name in info.free_parameters
    }


# --- figures --------------------------------------------------------------------------------


def _corner_figure(
    samples: dict[str, np.ndarray], info: RunInfo, scales: dict[str, tuple[float, str]]
) -> Figure:
    names = list(info.free_parameters)
    flat = np.column_stack([samples[n].ravel() for n in names])
    if len(flat) > MAX_CORNER_SAMPLES:
        flat = flat[:: math.ceil(len(flat) / MAX_CORNER_SAMPLES)]
    size = max(CORNER_MIN_INCHES, 3.0 * len(names))
    fig = Figure(figsize=(size, size))
    truths = [info.truths.get(n) for n in names] if info.truths else None
    # corner 2.3 cannot overplot truths on the single Axes of a 1-D posterior: draw it here.
    line_1d = truths[0] if truths and len(names) == 1 else None
    if len(names) == 1:
        truths = None
    quantiles = [0.05, 0.5, 0.95]
    corner.corner(
        flat,
        fig=fig,
        labels=[_label(n, scales) for n in names],
        truths=truths,
        truth_color="tab:blue",
        quantiles=quantiles,
        show_titles=True,
        title_quantiles=quantiles,
        title_fmt=".3g",
        title_kwargs={"fontsize": 12},
        label_kwargs={"fontsize": 13},
        bins=40,
    )
    if line_1d is not None:
        fig.axes[0].axvline(line_1d, color="tab:blue")
    return fig


def _ensemble_colors(n: int) -> list[Any]:
    from matplotlib import colormaps

    cmap = colormaps["tab10" if n <= 10 else "turbo"]
    return [cmap(i if n <= 10 else i / max(n - 1, 1)) for i in range(n)]


def _trace_figure(
    samples: dict[str, np.ndarray], info: RunInfo, scales: dict[str, tuple[float, str]]
) -> Figure:
    names = list(info.free_parameters)
    fig = Figure(figsize=(12, 1.9 * len(names) + 0.8), layout="constrained")
    axes = fig.subplots(len(names), 2, squeeze=False, width_ratios=[3, 1])
    colors = _ensemble_colors(info.n_ensembles)
    alpha = float(np.clip(4.0 / info.nwalkers, 0.05, 0.8))
    for row, name in enumerate(names):
        values = samples[name]
        stride = max(1, math.ceil(values.shape[-1] / MAX_TRACE_POINTS))
        draws = np.arange(values.shape[-1])[::stride]
        trace_ax, dist_ax = axes[row]
        for e, color in enumerate(colors):
            trace_ax.plot(draws, values[e, :, ::stride].T, color=color, lw=0.5, alpha=alpha)
            dist_ax.hist(
                values[e].ravel(), bins=50, density=True, histtype="step", color=color, lw=1.2
            )
        truth = info.truths.get(name)
        if truth is not None:
            trace_ax.axhline(truth, color="k", ls="--", lw=1)
            dist_ax.axvline(truth, color="k", ls="--", lw=1)
        trace_ax.set_ylabel(_label(name, scales))
        dist_ax.set_yticks([])
        trace_ax.margins(x=0)
    axes[-1, 0].set_xlabel("draw (after burn-in)")
    axes[-1, 1].set_xlabel("multiplier")
    layout = f"{info.n_ensembles} ensembles x " if info.n_ensembles > 1 else ""
    colours = ", one colour per ensemble" if info.n_ensembles > 1 else ""
    fig.suptitle(f"{layout}{info.nwalkers} walkers{colours}")
    return fig


def _rank_figure(samples: dict[str, np.ndarray], info: RunInfo) -> Figure:
    names = list(info.free_parameters)
    n_chains = info.n_ensembles * info.nwalkers
    height = min(3.0, 0.6 + 0.03 * n_chains)
    fig = Figure(figsize=(9, height * len(names) + 0.8), layout="constrained")
    axes = fig.subplots(len(names), 1, squeeze=False)[:, 0]
    norm = TwoSlopeNorm(vcenter=1.0, vmin=0.0, vmax=2.0)
    for ax, name in zip(axes, names, strict=True):
        values = samples[name].reshape(n_chains, -1)
        ranks = scipy.stats.rankdata(values, axis=None).reshape(values.shape) / values.size
        edges = np.linspace(0, 1, RANK_BINS + 1)
        counts = np.stack([np.histogram(r, bins=edges)[0] for r in ranks])
        relative = counts / (values.shape[1] / RANK_BINS)
        image = ax.imshow(
            relative,
            aspect="auto",
            cmap="RdBu_r",
            norm=norm,
            interpolation="nearest",
            extent=(0, 1, n_chains - 0.5, -0.5),
        )
        for boundary in range(1, info.n_ensembles):
            ax.axhline(boundary * info.nwalkers - 0.5, color="k", lw=1.5)
        ax.set_ylabel(f"{name}\nchain")
    axes[-1].set_xlabel("fractional rank among all draws")
    fig.colorbar(image, ax=list(axes), label="draws per rank bin / expected", shrink=0.6, aspect=40)
    return fig


def prior_density(
    spec: dict[str, Any] | None, prior_draws: np.ndarray, x: np.ndarray
) -> np.ndarray:
    """Prior density on `x`: exact for a uniform spec, otherwise a KDE of the prior draws."""
    if spec and spec.get("dist") == "uniform" and {"lower", "upper"} <= spec.keys():
        return scipy.stats.uniform.pdf(x, spec["lower"], spec["upper"] - spec["lower"])
    finite = prior_draws[np.isfinite(prior_draws)]
    if finite.size < 2 or np.ptp(finite) == 0:
        return np.full_like(x, np.nan)
    return scipy.stats.gaussian_kde(finite)(x)


def _marginals_figure(
    tree: xr.DataTree,
    samples: dict[str, np.ndarray],
    info: RunInfo,
    scales: dict[str, tuple[float, str]],
) -> Figure:
    names = list(info.free_parameters)
    ncols = min(3, len(names))
    nrows = math.ceil(len(names) / ncols)
    fig = Figure(figsize=(4.8 * ncols, 3.8 * nrows), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    for ax, name in zip(axes, names, strict=False):
        values = samples[name].ravel()
        truth = info.truths.get(name)
        lo, hi = np.quantile(values, [0.001, 0.999])
        if truth is not None:
            lo, hi = min(lo, truth), max(hi, truth)
        pad = 0.15 * (hi - lo) or 0.1 * max(abs(lo), 1.0)
        x = np.linspace(lo - pad, hi + pad, 400)
        ax.hist(values, bins=60, range=(x[0], x[-1]), density=True, color="tab:blue",
                alpha=0.6, label="posterior")  # fmt: skip
        prior = np.asarray(tree["prior"][name].values).ravel() if name in tree["prior"] else []
        # The prior is far wider than the posterior: on the posterior's axis it would lie flat
        # on zero, so it gets its own density axis on the right.
        prior_ax = ax.twinx()
        density = prior_density(info.priors.get(name), np.asarray(prior, float), x)
        prior_ax.plot(x, density, color="tab:orange", lw=2, label="prior")
        top = float(np.nanmax(density)) if np.isfinite(density).any() else 0.0
        prior_ax.set_ylim(0, 1.15 * top if top > 0 else 1.0)
        prior_ax.set_ylabel("prior density", color="tab:orange")
        prior_ax.tick_params(axis="y", colors="tab:orange")
        if truth is not None:
            ax.axvline(truth, color="k", ls="--", lw=1.2, label="truth")
        for i, (loc, mass) in enumerate(_mode_marks(tree, name)):
            if x[0] <= loc <= x[-1]:
                ax.axvline(loc, color="tab:red", ls=":", lw=1)
                # staggered so that the labels of close modes do not overlap
                ax.annotate(f"{100 * mass:.1f} %", (loc, 0.97 - 0.07 * (i % 3)),
                            xycoords=("data", "axes fraction"), fontsize=7, color="tab:red",
                            ha="center", va="top")  # fmt: skip
        ax.set_xlabel(_axis_name(name))
        ax.set_ylabel("posterior density")
        if name in scales:
            nominal, unit = scales[name]
            top_axis = ax.secondary_xaxis(
                "top", functions=(lambda m, k=nominal: m * k, lambda v, k=nominal: v / k)
            )
            top_axis.set_xlabel(f"{name} ({unit})" if unit and unit != "1" else name)
        else:
            ax.set_title(name)
        if ax is axes[0]:
            handles = ax.get_legend_handles_labels()[0] + prior_ax.get_legend_handles_labels()[0]
            ax.legend(handles=handles, fontsize=8)
    for ax in axes[len(names) :]:
        ax.set_visible(False)
    return fig


# --- tables and page ------------------------------------------------------------------------


def _figure_html(name: str, caption: str) -> str:
    esc = html.escape
    if name.endswith(".pdf"):  # browsers show a PDF in an object, not in an img
        body = (
            f'<object data="{name}" type="application/pdf" width="100%" height="700">'
            f'<a href="{name}">{name}</a></object>'
        )
    else:
        body = f'<img src="{name}" alt="{esc(caption)}">'
    return f"<figure>{body}<figcaption>{esc(caption)}</figcaption></figure>"


def _format_value(value: Any) -> str:
    if value is None or value is pd.NA:
        return ""
    if isinstance(value, bool | np.bool_):
        return "yes" if value else "no"
    if isinstance(value, float | np.floating):
        if math.isnan(value):
            return ""
        return f"{value:.0f}" if 1e4 <= abs(value) < 1e9 else f"{value:.4g}"
    return str(value)


def _formatted(summary: pd.DataFrame) -> pd.DataFrame:
    """The summary as strings: 4 significant digits, ESS as integers, R-hat to 3 decimals."""
    table = summary.astype(object).map(_format_value)
    for col, fmt in (("ess_bulk", ".0f"), ("ess_tail", ".0f"), ("r_hat", ".3f")):
        table[col] = [format(v, fmt) if np.isfinite(v) else "" for v in summary[col]]
    return table


def markdown_table(table: pd.DataFrame) -> str:
    """A data frame as a markdown table, its index as the first column."""
    header = [table.index.name or "", *table.columns]
    rows = [[str(i), *r] for i, r in zip(table.index, table.to_numpy().tolist(), strict=True)]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def _run_facts(
    source: Path, info: RunInfo, draws: int, burn_in_extra: int
) -> list[tuple[str, str]]:
    def fact(value: Any, unit: str = "") -> str:
        return "n/a" if value is None or value == () or value == {} else f"{value}{unit}"

    tau = ", ".join(f"{k} {v:.3g}" for k, v in info.tau.items()) or None
    burn_in = info.burn_in
    if burn_in is not None and burn_in_extra:
        burn_in = f"{burn_in} + {burn_in_extra} more dropped in this report"
    converged = None if info.converged is None else ("yes" if info.converged else "no")
    return [
        ("posterior file", str(source)),
        ("parameters", ", ".join(info.free_parameters)),
        ("likelihood", fact(info.likelihood)),
        ("data file", fact(info.data_file)),
        ("walkers per ensemble", str(info.nwalkers)),
        ("ensembles", str(info.n_ensembles)),
        ("steps per ensemble", fact(", ".join(map(str, info.steps)) or None)),
        ("burn-in", fact(burn_in)),
        ("thin", fact(info.thin)),
        ("draws per walker in report", str(draws)),
        ("moves", fact(info.moves)),
        ("seed", fact(info.seed)),
        ("autocorrelation time tau", fact(tau)),
        ("sampler", info.sampler),
        (
            "evidence log Z",
            fact(None if info.log_z is None else f"{info.log_z:.3f} +- {info.log_z_err or 0:.3f}"),
        ),  # fmt: skip
        ("converged (every check below passed)", fact(converged)),
        (
            "checks",
            fact(
                ", ".join(f"{k} {'ok' if v else 'FAILED'}" for k, v in info.checks.items()) or None
            ),
        ),
        ("log-probability evaluations", fact(info.evaluations)),
        ("wall time", fact(None if info.wall_s is None else f"{info.wall_s:.1f}", " s")),
        ("vbi_bayes version", fact(info.vbi_bayes_version)),
    ]


CSS = """
body { font-family: system-ui, sans-serif; margin: 1em auto; max-width: 1200px; color: #222;
       padding: 0 1em; }
h1 { font-size: 1.5em; margin: 0.3em 0; }
ul.answer { list-style: none; padding: 0.5em 1em; margin: 0.5em 0 1em; font-size: 1.1em;
            background: #f4f6fa; border: 1px solid #ccd3e0; }
ul.answer li { margin: 0.25em 0; padding-left: 0.6em; border-left: 5px solid #ccd3e0; }
ul.answer li.ok { border-left-color: #28a745; } ul.answer li.bad { border-left-color: #d9534f; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; font-size: 0.82em; }
th, td { padding: 0.2em 0.45em; border-bottom: 1px solid #ddd; text-align: right; }
table.summary th { white-space: normal; word-break: break-word; }
div.table { max-width: 100%; }
table.facts td, table.facts th { text-align: left; }
.warnings { background: #fff3cd; border: 2px solid #d39e00; padding: 0.6em 1.2em; }
.warnings li { margin: 0.3em 0; }
.passed { background: #d4edda; border: 2px solid #28a745; padding: 0.6em 1.2em; }
figure { margin: 1em 0 2em; } figure img { max-width: 100%; border: 1px solid #eee; }
pre { background: #f6f6f6; padding: 0.6em; white-space: pre-wrap; }
details.settings { margin: 2em 0; } details.settings summary { font-weight: bold; }
"""


def wide_table(table_html: str) -> str:
    """A table that must fit the page (1280 px windows): no horizontal scrolling; its column
    heads wrap (underscores become breakable)."""
    return f'<div class="table">{table_html.replace("_", "_<wbr>")}</div>'


def _html_page(
    source: Path,
    info: RunInfo,
    summary: pd.DataFrame,
    table: pd.DataFrame,
    correlation: pd.DataFrame,
    warnings: Sequence[str],
    burn_in_extra: int,
    values: Sequence[str] = (),
    fmt: str = "png",
    scales: dict[str, tuple[float, str]] | None = None,
) -> str:
    esc = html.escape
    facts = _run_facts(source, info, int(summary.attrs["draws"]), burn_in_extra)
    facts_rows = "".join(f"<tr><th>{esc(k)}</th><td>{esc(v)}</td></tr>" for k, v in facts)
    if warnings:
        items = "".join(f"<li>{esc(w)}</li>" for w in warnings)
        verdict = (
            f'<div class="warnings"><strong>{len(warnings)} diagnostic warning'
            f"{'s' if len(warnings) != 1 else ''}</strong><ul>{items}</ul></div>"
        )
    else:
        verdict = '<div class="passed"><strong>All diagnostics passed.</strong></div>'
    lb, ub = ci_columns(CI_PROB)
    basis = summary.attrs["rhat_basis"]
    figures = "".join(_figure_html(f"{name}.{fmt}", caption) for name, caption in FIGURES.items())
    physical = (
        "<h2>Physical values</h2><p>multiplier x the model's nominal value; mean, sd and "
        f"{CI_PROB:.0%} interval</p><ul>" + "".join(f"<li>{esc(v)}</li>" for v in values) + "</ul>"
        if values
        else ""
    )
    model = (
        f"<details><summary>model TOML</summary><pre>{esc(info.model_toml)}</pre></details>"
        if info.model_toml
        else ""
    )
    title = f"Posterior report: {source.name}"
    answer = "".join(
        f'<li class="{state}"><b>{esc(label)}</b> {esc(text)}</li>'
        for label, text, state in headline(summary, info, scales or {}, warnings)
    )
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{esc(title)}</title>
<meta name="viewport" content="width=device-width, initial-scale=1">
<style>{CSS}</style></head><body>
<h1>{esc(title)}</h1>
<ul class="answer">{answer}</ul>
<h2>Figures</h2>{figures}
<h2>Diagnostics</h2>{verdict}
<h2>Summary</h2>
<p>{lb}/{ub}: equal-tailed {CI_PROB:.0%} credible interval. R-hat is computed across {basis};
ESS and MCSE from arviz-stats; chain_over_tau = min(steps) / tau. Also in
<a href="summary.csv">summary.csv</a> and <a href="summary.md">summary.md</a>.</p>
{wide_table(table.to_html(classes="summary", border=0, index_names=False))}
{physical}
<h2>Posterior correlation</h2>
{
        wide_table(
            correlation.map(lambda v: f"{v:+.3f}").to_html(
                classes="correlation", border=0, index_names=False
            )
        )
    }
<details class="settings"><summary>Run settings</summary>
<table class="facts">{facts_rows}</table>{model}</details>
</body></html>
"""
