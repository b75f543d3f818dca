"""Figures of a simulated crossing: what the paper's figures 3 and 4 show, and contact forces.

`plot_simulation(ds, path)` draws, against time, one panel per axle with the sprung and
unsprung displacement and the input profile u = road + bridge profile under that tyre (paper
figure 3), the bridge midspan displacement (paper figure 4), and the contact forces. The
interval with an axle on the bridge is shaded in every panel. Displacements in mm, positive
up; contact forces in kN, positive down.
"""

from __future__ import annotations

from os import PathLike
from pathlib import Path

import numpy as np
import xarray as xr

from vbi_bayes.errors import DataError, VBIError
from vbi_bayes.io import atomic_path, dataset_model, dataset_source

__all__ = ["SIMULATION_VARIABLES", "axle_channels", "on_bridge_interval", "plot_simulation"]

#: Variables of a simulated dataset that the figure needs.
SIMULATION_VARIABLES = (
    "displacement_clean",
    "axle_position",
    "contact_force",
    "road_profile",
    "bridge_profile",
    "bridge_midspan_displacement",
)

_SPRUNG, _UNSPRUNG, _INPUT, _ROAD = "tab:blue", "tab:orange", "black", "0.55"
_AXLE_COLORS = ("tab:red", "tab:purple", "tab:green", "tab:brown")
# Legends to the right of the panels, where they hide no data.
_LEGEND = dict(loc="upper left", bbox_to_anchor=(1.005, 1.0), fontsize=8, frameon=False)


def axle_channels(channels: list[str], axle: int, n_axles: int) -> dict[str, str]:
    """The displacement channels that belong to axle ``axle`` (0-based), by role.

    Returns a subset of {"sprung": name, "unsprung": name}: half-car z_s1/z_u1 (front) and
    z_s2/z_u2 (rear); quarter car z_s/z_u; sprung mass z (its one mass rides on the contact
    spring, so it is drawn as the sprung mass); a moving force has none.
    """
    out: dict[str, str] = {}
    n = axle + 1
    for role, stem in (("sprung", "z_s"), ("unsprung", "z_u")):
        for name in (f"{stem}{n}", stem if n_axles == 1 else None):
            if name in channels:
                out[role] = name
                break
    if not out and n_axles == 1 and channels == ["z"]:
        out["sprung"] = "z"
    return out


def on_bridge_interval(
    time: np.ndarray, axle_position: np.ndarray, length: float
) -> tuple[float, float] | None:
    """(first, last) time with any axle on the bridge 0 <= x <= length, or None."""
    on = ((axle_position >= 0.0) & (axle_position <= length)).any(axis=1)
    if not on.any():
        return None
    idx = np.flatnonzero(on)
    return float(time[idx[0]]), float(time[idx[-1]])


def _require(ds: xr.Dataset, source: str) -> None:
    missing = [v for v in SIMULATION_VARIABLES if v not in ds.variables]
    if missing:
        raise DataError(
            f"{source}: missing variable(s) {', '.join(map(repr, missing))} needed for the "
            "simulation figure (is it a dataset written by vbi-bayes simulate?)"
        )


def plot_simulation(ds: xr.Dataset, path: str | PathLike[str], dpi: int = 120) -> Path:
    """Draw the simulation figure of a simulated dataset to ``path`` (atomically)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    source = dataset_source(ds)
    _require(ds, source)
    model = dataset_model(ds, source)
    length = model.bridge.length
    t = np.asarray(ds["time"].values, dtype=float)
    axles = [str(a) for a in ds["axle"].values]
    channels = [str(c) for c in ds["channel"].values] if "channel" in ds.coords else []
    z = ds["displacement_clean"]
    road = np.asarray(ds["road_profile"].values)
    u = road + np.asarray(ds["bridge_profile"].values)
    P = np.asarray(ds["contact_force"].values)
    x = np.asarray(ds["axle_position"].values)
    mid = np.asarray(ds["bridge_midspan_displacement"].values)
    span = on_bridge_interval(t, x, length)
    mm, kn = 1e3, 1e-3

    n_rows = len(axles) + 2
    fig, axes = plt.subplots(
        n_rows,
        1,
        sharex=True,
        figsize=(12.0, 2.4 * n_rows + 0.6),
        height_ratios=[1.0] * len(axles) + [1.0, 0.9],
        layout="constrained",
    )
    vtype = ds.attrs.get("vehicle_type", model.vehicle.type)
    fig.suptitle(
        f"Simulated crossing: {vtype}, v = {model.scenario.speed:g} m/s, "
        f"L = {length:g} m, road class {model.road.road_class}",
        fontsize=12,
    )

    def shade(ax, label: str | None = None) -> None:
        if span is not None:
            ax.axvspan(*span, color="0.92", zorder=0, label=label)

    for i, (ax, axle) in enumerate(zip(axes, axles, strict=False)):
        shade(ax)
        roles = axle_channels(channels, i, len(axles))
        n = i + 1
        if "sprung" in roles:
            name = roles["sprung"]
            ax.plot(t, mm * z.sel(channel=name), color=_SPRUNG, lw=1.2, label=f"sprung {name}")
        if "unsprung" in roles:
            name = roles["unsprung"]
            ax.plot(t, mm * z.sel(channel=name), color=_UNSPRUNG, lw=1.2, label=f"unsprung {name}")
        ax.plot(
            t,
            mm * u[:, i],
            color=_INPUT,
            lw=0.8,
            label=f"input profile\n$u_{n} = r_{n} + \\tilde{{y}}_{n}$",
        )
        ax.plot(t, mm * road[:, i], color=_ROAD, lw=0.8, ls="--", label=f"road $r_{n}$")
        ax.set_ylabel("displacement (mm)")
        letter = "a" if len(axles) == 1 else f"a{i + 1}"
        ax.set_title(f"({letter}) {axle} axle: vehicle displacement and input profile", loc="left")
        ax.legend(**_LEGEND)
        ax.grid(alpha=0.3)

    ax = axes[-2]
    shade(ax, "an axle on the bridge")
    ax.plot(t, mm * mid, color="tab:blue", lw=1.2, label="midspan deflection")
    k = int(np.argmin(mid))
    ax.plot(
        t[k],
        mm * mid[k],
        "v",
        color="tab:red",
        label=f"minimum {mm * mid[k]:.3g} mm\nat t = {t[k]:.3g} s",
    )
    ax.axhline(0.0, color="0.4", lw=0.6)
    ax.set_ylabel("displacement (mm)")
    ax.set_title(f"(b) bridge midspan (x = {length / 2:g} m) displacement", loc="left")
    ax.legend(**_LEGEND)
    ax.grid(alpha=0.3)

    ax = axes[-1]
    shade(ax)
    for i, axle in enumerate(axles):
        color = _AXLE_COLORS[i % len(_AXLE_COLORS)]
        ax.plot(t, kn * P[:, i], color=color, lw=1.0, label=f"{axle} $P_{i + 1}$")
    lost = (P < 0).any(axis=1)
    if lost.any():
        ax.axhline(0.0, color="red", lw=0.8, ls=":")
        ax.plot(t[lost], np.zeros(int(lost.sum())), "|", color="red", label="loss of contact")
    ax.set_ylabel("contact force (kN)")
    ax.set_xlabel("time (s)")
    ax.set_title("(c) contact forces (positive down)", loc="left")
    ax.legend(**_LEGEND)
    ax.grid(alpha=0.3)
    ax.set_xlim(t[0], t[-1])

    target = Path(path)
    try:
        fmt = target.suffix.lstrip(".").lower() or "png"
        supported = fig.canvas.get_supported_filetypes()
        if fmt not in supported:
            raise VBIError(
                f"{target}: unknown figure format {fmt!r} (use one of {', '.join(supported)})"
            )
        with atomic_path(target) as tmp:
            fig.savefig(tmp, dpi=dpi, format=fmt)
    finally:
        plt.close(fig)
    return target
