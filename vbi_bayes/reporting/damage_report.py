"""The damage map of a posterior over per-element EI: table, figure and HTML section.

When the free parameters include per-element multipliers EI_1..EI_n (at least two), each
draw gives the reduction of element j against the healthy reference, the nominal model's
EI_j before damage (`BridgeConfig.EI_intact`): delta_j = 1 - h_j EI_j,nominal / EI_j,intact
(1 - h_j for a nominal model without damage). Per element: P(delta_j > d), i.e.
P(EI_j < (1 - d) EI_j,ref), and the reduction's median and 90 % interval
(`priors.damage.summarize_damage`), plotted along the span; with `[inference] EI_zones`
(`identify.parameters.ei_zones`) EI_j are zone multipliers and the map shows one bar per zone
(its probability spans the zone's elements); for simulated data the true
reduction (the truths of the multipliers against the same reference) is marked. `compare`
uses the same table and figure for the change between two campaigns (`change_between`).
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from vbi_bayes.errors import DataError
from vbi_bayes.posterior.damage_map import DamageSummary, summarize_damage

#: The probabilities a damage map is read against: detected above, clear below.
DETECT, CLEAR = 0.9, 0.2
_ELEMENT = re.compile(r"^EI_(\d+)$")


@dataclasses.dataclass(frozen=True)
class DamageMap:
    """Per free element (1-based ``elements``, edges ``x_start``/``x_end`` in m): the
    damage summary and, where known, the true reduction."""

    elements: np.ndarray
    x_start: np.ndarray
    x_end: np.ndarray
    length: float
    summary: DamageSummary
    truth: np.ndarray | None
    zones: bool = False  # EI_j are zone multipliers (``elements`` holds zone numbers)


def element_names(names: Sequence[str]) -> list[str]:
    """The per-element EI multipliers among ``names`` in element order; empty unless two
    or more (a single EI_j has no map to draw)."""
    found = sorted((int(m.group(1)), n) for n in names if (m := _ELEMENT.match(n)))
    return [n for _, n in found] if len(found) >= 2 else []


def reference_factors(bridge, names: Sequence[str], zones: np.ndarray | None = None) -> np.ndarray:
    """EI_j,nominal / EI_j,intact of the named elements (or zones, `zones` the zone of each
    element): what turns a multiplier of the nominal EI into one of the healthy reference.
    A zone must have one ratio (a DataError otherwise)."""
    index = [int(_ELEMENT.match(n).group(1)) - 1 for n in names]
    ratio = np.asarray(bridge.EI) / np.asarray(bridge.EI_intact)
    if zones is None:
        return ratio[index]
    out = []
    for j in index:
        r = ratio[zones == j]
        if np.ptp(r) > 1e-12 * np.max(r):
            raise DataError(f"[inference] EI_zones: zone {j + 1} holds elements of different "
                            f"nominal damage; its multiplier has no single reference")  # fmt: skip
        out.append(r[0])
    return np.array(out)


def damage_map(
    draws: Mapping[str, np.ndarray],
    bridge,
    d: float,
    truths: Mapping[str, float] | None = None,
    zones: np.ndarray | None = None,
) -> DamageMap:
    """The damage map of posterior draws (name -> multipliers, any shape) of the per-element
    (or, given ``zones``, the zone of each element, per-zone) EI of ``bridge`` (the
    posterior's nominal `BridgeConfig`)."""
    names = element_names(list(draws))
    factor = reference_factors(bridge, names, zones)
    h = np.column_stack([np.ravel(draws[n]) for n in names]) * factor
    truth = None
    if truths and all(n in truths for n in names):
        truth = 1.0 - np.array([truths[n] for n in names]) * factor
    return make_map(names, bridge, summarize_damage(h, d), truth, zones)


def make_map(
    names: Sequence[str], bridge, summary: DamageSummary, truth, zones: np.ndarray | None = None
) -> DamageMap:
    elements = np.array([int(_ELEMENT.match(n).group(1)) for n in names])
    h = bridge.length / bridge.n_elements
    if zones is None:
        return DamageMap(elements, (elements - 1) * h, elements * h, float(bridge.length),
                         summary, truth)  # fmt: skip
    first = np.array([np.flatnonzero(zones == j - 1)[0] for j in elements])
    last = np.array([np.flatnonzero(zones == j - 1)[-1] for j in elements])
    return DamageMap(elements, first * h, (last + 1) * h, float(bridge.length), summary, truth,
                     zones=True)  # fmt: skip


def damage_table(m: DamageMap, what: str = "reduction") -> pd.DataFrame:
    """One row per element: its span, P(what > d), the mean, median and interval of
    ``what`` and, where known, its true value."""
    s = m.summary
    pct = f"{s.interval:.0%}"
    table = pd.DataFrame(
        {
            "x_start_m": m.x_start,
            "x_end_m": m.x_end,
            f"P({what} > {s.threshold:g})": s.probability,
            f"{what}_mean": s.mean,
            f"{what}_median": s.median,
            f"{what}_{pct}_lower": s.lower,
            f"{what}_{pct}_upper": s.upper,
        },
        index=pd.Index([f"EI_{j}" for j in m.elements], name="zone" if m.zones else "element"),
    )
    if m.truth is not None:
        table[f"true_{what}"] = m.truth
    return table


def damage_figure(m: DamageMap, title: str, what: str = "reduction") -> Figure:
    """Along the span: P(what > d) per element (top) and the posterior of ``what`` (median,
    interval; bottom), the true values marked (red) where known."""
    s = m.summary
    fig = Figure(figsize=(10, 6.5), layout="constrained")
    top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=(1, 1.3))
    width = m.x_end - m.x_start
    centre = 0.5 * (m.x_start + m.x_end)
    colours = np.where(s.probability > DETECT, "tab:red",
                       np.where(s.probability >= CLEAR, "tab:orange", "tab:green"))  # fmt: skip
    top.bar(m.x_start, s.probability, width=width, align="edge", color=colours,
            edgecolor="black", linewidth=0.5)  # fmt: skip
    if len(centre) <= 16:  # the value on each bar (a P of 0 draws no bar at all)
        for x, p in zip(centre, s.probability, strict=True):
            top.text(x, min(p, 0.9) + 0.03, f"{p:.2f}", ha="center", fontsize=8)
    for level, style in ((DETECT, "--"), (CLEAR, ":")):
        top.axhline(level, color="grey", linestyle=style, linewidth=1)
    top.set_ylim(0, 1.08)
    top.set_ylabel(f"P({what} > {s.threshold:.0%})")
    top.set_title(title)
    top.text(0.995, 0.97, f"red: > {DETECT:g}; orange: >= {CLEAR:g}; green: < {CLEAR:g}",
             transform=top.transAxes, ha="right", va="top", fontsize=8)  # fmt: skip
    err = np.vstack([s.median - s.lower, s.upper - s.median])
    bottom.errorbar(centre, s.median, yerr=err, fmt="o", color="tab:blue", capsize=3,
                    label=f"posterior median, {s.interval:.0%} interval")  # fmt: skip
    if m.truth is not None:
        edges = np.append(m.x_start, m.x_end[-1])
        bottom.stairs(m.truth, edges, color="tab:red", linewidth=2, label=f"true {what}")
    bottom.axhline(0.0, color="black", linewidth=0.8)
    bottom.axhline(s.threshold, color="grey", linestyle="--", linewidth=1,
                   label=f"threshold d = {s.threshold:.0%}")  # fmt: skip
    bottom.set_ylabel(f"{what} of EI (1 = all lost)")
    bottom.set_xlabel("position along the span (m)")
    bottom.set_xlim(0, m.length)
    bottom.legend(loc="best", fontsize=8)
    for ax in (top, bottom):
        ax.set_xticks(np.append(m.x_start, m.x_end[-1]), minor=True)
        ax.grid(axis="x", which="minor", alpha=0.3)
    return fig


def damage_html(m: DamageMap, figure: str, table: pd.DataFrame) -> str:
    """The report's damage section: what the numbers mean, the figure and the table."""
    s = m.summary
    return (
        "<h2>Damage</h2><p>Per element: the probability that its EI is reduced by more than "
        f"d = {s.threshold:g} against the healthy reference (the nominal model's EI before "
        f"damage), P(EI_j &lt; (1 - d) EI_j,ref), and the posterior of the reduction (median, "
        f"{s.interval:.0%} interval); the true reduction is marked for simulated data. Also in "
        '<a href="damage.csv">damage.csv</a>.</p>'
        f'<figure><img src="{figure}" alt="damage map"><figcaption>Damage map along the span'
        "</figcaption></figure>"
        + table.to_html(classes="damage", border=0, float_format=lambda v: f"{v:.4g}")
    )
