"""Figures of objective landscapes (the scans of `vbi_bayes.identify.scan`).

1-D: J against the multiplier, as the paper draws it (linear axis by default, log optional),
the truth as a red dotted line (simulated data), the global minimum as a red circle and the
other local minima as small markers. 2-D: filled contours of log10 J with the truth (red cross)
and the minimum (red circle); local minima as small markers. Figures are written atomically.
"""

from __future__ import annotations

import json
from os import PathLike
from pathlib import Path

import numpy as np
import xarray as xr

from vbi_bayes.errors import DataError
from vbi_bayes.io import atomic_path

__all__ = ["plot_scan", "scan_title"]

_LINE = "tab:blue"
_TRUTH = "red"
#: Local minima listed in the legend of a 1-D plot (the rest are only marked).
_MAX_LISTED = 12


def _save_atomic(fig, path: str | PathLike[str], dpi: int) -> Path:
    target = Path(path)
    with atomic_path(target) as tmp:
        fig.savefig(tmp, dpi=dpi, format=(target.suffix[1:] or "png"))
    return target


def _attrs_json(ds: xr.Dataset, key: str, default):
    try:
        return json.loads(ds.attrs[key])
    except (KeyError, TypeError, json.JSONDecodeError):
        return default


def scan_title(ds: xr.Dataset) -> str:
    """A one-line description: data noise level and remedy."""
    parts = []
    noise = ds.attrs.get("noise_percent")
    if noise is not None:
        kind = ds.attrs.get("noise_kind", "")
        parts.append(
            "noise-free data" if float(noise) == 0 else f"{float(noise):g} % {kind} noise".strip()
        )
    hp = float(ds.attrs.get("highpass_cycles_per_m", 0.0) or 0.0)
    if hp > 0:
        parts.append(f"high-pass {hp:g} cycles/m")
    base = _attrs_json(ds, "base", {})
    dims = list(ds["J"].dims)
    held = {k: v for k, v in base.items() if k not in dims}
    if held:
        shown = ", ".join(f"{k} = {v:g}" for k, v in list(held.items())[:4])
        more = ", ..." if len(held) > 4 else ""
        parts.append(f"others at {shown}{more}")
    return "; ".join(parts)


def _fmt(value: float) -> str:
    return f"{value:.4g}"


def plot_scan(
    ds: xr.Dataset,
    path: str | PathLike[str],
    *,
    log: bool = False,
    excess: bool = False,
    title: str | None = None,
    dpi: int = 130,
) -> Path:
    """Draw a 1-D or 2-D scan to `path` (format from the suffix; atomically). Returns it.

    log: 1-D only, a logarithmic J axis (the paper's figures are linear); 2-D always shows
    log10 J. excess: 2-D only, colour log10(J - J_min) instead, which shows the shape near the
    minimum of a noisy landscape (there J_min, the noise's own J, dominates J). title:
    replaces the default title.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    if "J" not in ds:
        raise DataError("not a scan data set: no variable 'J'")
    dims = [str(d) for d in ds["J"].dims]
    if len(dims) not in (1, 2):
        raise DataError(f"can plot 1-D and 2-D scans only, this one has dims {dims}")
    minima = _attrs_json(ds, "local_minima", [])
    best = _attrs_json(ds, "minimum", None)
    truth = {n: float(ds.attrs[f"truth_{n}"]) for n in dims if f"truth_{n}" in ds.attrs}
    subtitle = scan_title(ds)
    if len(dims) == 1:
        fig = _plot_1d(plt, ds, dims[0], minima, best, truth, log)
    else:
        fig = _plot_2d(plt, ds, dims, minima, best, truth, excess)
    head = title if title is not None else f"Objective J over {' and '.join(dims)}"
    fig.suptitle(head + (f"\n{subtitle}" if subtitle and title is None else ""), fontsize=11)
    try:
        return _save_atomic(fig, path, dpi)
    finally:
        plt.close(fig)


def _plot_1d(plt, ds, name, minima, best, truth, log):
    x = np.asarray(ds[name].values, dtype=float)
    J = np.asarray(ds["J"].values, dtype=float)
    finite = np.isfinite(J)
    fig, ax = plt.subplots(figsize=(7.0, 4.6), layout="constrained")
    ax.plot(x[finite], J[finite], color=_LINE, lw=1.5, marker="." if x.size <= 60 else None,
            label="J")  # fmt: skip
    if not finite.all():
        ax.plot(x[~finite], np.full((~finite).sum(), np.nan), lw=0)  # keeps the x range
    if name in truth:
        ax.axvline(truth[name], color=_TRUTH, ls=":", lw=1.6, label=f"truth {_fmt(truth[name])}")
    others = [m for m in minima if best is None or m[name] != best[name]]
    if others:
        label = "local minima: " + ", ".join(_fmt(m[name]) for m in others[:_MAX_LISTED])
        if len(others) > _MAX_LISTED:
            label += ", ..."
        ax.plot([m[name] for m in others], [m["J"] for m in others], ls="none", marker="v",
                ms=7, color="tab:orange", mec="k", mew=0.5, label=label)  # fmt: skip
    if best is not None:
        ax.plot(best[name], best["J"], ls="none", marker="o", ms=10, mfc="none", mec=_TRUTH,
                mew=2.0, label=f"minimum {_fmt(best[name])} (J = {best['J']:.3g})")  # fmt: skip
    if log:
        ax.set_yscale("log")
    else:
        ax.ticklabel_format(axis="y", style="sci", scilimits=(-3, 3))
    ax.set_xlabel(f"{name} (multiplier of the nominal value)")
    ax.set_ylabel("J (m$^2$)")
    pad = 0.01 * (x.max() - x.min())  # a truth or minimum on the edge stays visible
    ax.set_xlim(x.min() - pad, x.max() + pad)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best", framealpha=0.9)
    return fig


def _nice_levels(lo: float, hi: float, target: int = 24) -> np.ndarray | None:
    """Contour levels at round values of log10 J, about `target` of them, for any range (a
    noisy landscape may span a few per cent only)."""
    from matplotlib.ticker import MaxNLocator

    if not hi > lo:
        return None
    return MaxNLocator(nbins=target).tick_values(lo, hi)


def _plot_2d(plt, ds, dims, minima, best, truth, excess=False):
    n1, n2 = dims
    x = np.asarray(ds[n1].values, dtype=float)
    y = np.asarray(ds[n2].values, dtype=float)
    J = np.asarray(ds["J"].values, dtype=float)  # (n1, n2)
    label = "log$_{10}$ J (m$^2$)"
    if excess and np.isfinite(J).any():
        J = J - np.nanmin(np.where(np.isfinite(J), J, np.nan))
        positive = np.isfinite(J) & (J > 0)
        if positive.any():  # the minimum itself (0) takes the lowest colour
            J = np.where(np.isfinite(J) & (J <= 0), J[positive].min(), J)
        label = "log$_{10}$ (J - J$_{min}$) (m$^2$)"
    finite = np.isfinite(J) & (J > 0)
    fig, ax = plt.subplots(figsize=(7.0, 5.6), layout="constrained")
    if finite.any():
        logJ = np.where(finite, np.log10(np.where(finite, J, 1.0)), np.nan)
        lo, hi = np.nanmin(logJ), np.nanmax(logJ)
        # The round-off floor at a noise-free truth would swallow the colour scale.
        lo = max(lo, hi - 8.0)
        levels = _nice_levels(lo, hi)
        cs = ax.contourf(x, y, np.clip(logJ, lo, None).T, levels=levels, cmap="viridis",
                         extend="min" if np.nanmin(logJ) < lo else "neither")  # fmt: skip
        ax.contour(x, y, np.clip(logJ, lo, None).T, levels=levels[::4] if levels is not None
                   else None, colors="w", linewidths=0.4, alpha=0.6)  # fmt: skip
        fig.colorbar(cs, ax=ax, label=label)
    if n1 in truth and n2 in truth:
        ax.plot(truth[n1], truth[n2], ls="none", marker="x", ms=11, mew=2.2, color=_TRUTH,
                label=f"truth ({_fmt(truth[n1])}, {_fmt(truth[n2])})")  # fmt: skip
    else:
        if n1 in truth:
            ax.axvline(truth[n1], color=_TRUTH, ls=":", lw=1.5, label=f"truth {n1}")
        if n2 in truth:
            ax.axhline(truth[n2], color=_TRUTH, ls=":", lw=1.5, label=f"truth {n2}")
    others = [m for m in minima if best is None or (m[n1], m[n2]) != (best[n1], best[n2])]
    if others:
        label = f"{len(others)} other local minim{'um' if len(others) == 1 else 'a'}"
        ax.plot([m[n1] for m in others], [m[n2] for m in others], ls="none", marker="v", ms=6,
                color="tab:orange", mec="k", mew=0.5, label=label)  # fmt: skip
    if best is not None:
        ax.plot(best[n1], best[n2], ls="none", marker="o", ms=11, mfc="none", mec=_TRUTH,
                mew=2.0, label=f"minimum ({_fmt(best[n1])}, {_fmt(best[n2])})")  # fmt: skip
    ax.set_xlabel(f"{n1} (multiplier)")
    ax.set_ylabel(f"{n2} (multiplier)")
    ax.legend(fontsize=8, loc="upper right", framealpha=0.9)
    return fig
