"""The paper's figures 5-8 on our own simulated data, written to docs/figures/.

Data: the paper2021 scenario, noise-free and with 0.01 % uniform noise (docs/model.md section 10,
seed 7 unless --seed). Figures (J is the objective of docs/model.md section 9, other parameters at
their true values):

    fig5_EI1_clean.png        J(EI_1) over 0.5..1.5, noise-free          (paper fig. 5)
    fig6_rhoA_clean.png       J(rhoA) over 1..2, noise-free              (paper fig. 6)
    fig6_rhoA_wide_clean.png  J(rhoA) over 0.5..3, noise-free
    fig7_EI1_noisy.png        J(EI_1) over 0.5..1.5, 0.01 % noise        (paper fig. 7)
    fig8_rhoA_noisy.png       J(rhoA) over 1..2, 0.01 % noise            (paper fig. 8)
    fig8_rhoA_wide_noisy.png  J(rhoA) over 0.5..3, 0.01 % noise
    EI1_noisy_highpass.png    J(EI_1) with noise, without and with the 0.05 cycles/m high-pass
    EI_rhoA_noisy.png         log10(J - J_min) over (EI, rhoA) with noise: both move together

Prints one line per figure with the minima found, then as the last line a JSON summary.

    python benchmarks/make_landscape_figures.py [--out docs/figures] [--seed 7]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np  # noqa: E402

from vbi_bayes.config import load_model  # noqa: E402
from vbi_bayes.identify.inverse import InverseProblem, Measurement  # noqa: E402
from vbi_bayes.identify.scan import scan_1d, scan_2d, scan_minima  # noqa: E402
from vbi_bayes.reporting.scan_plots import plot_scan  # noqa: E402
from vbi_bayes.simulation import simulate  # noqa: E402

HIGHPASS = 0.05  # cycles/m


def grid(lo: float, hi: float, step: float) -> np.ndarray:
    return np.round(np.arange(lo, hi + 0.5 * step, step), 10)


def remedy_figure(plain, filtered, path: Path) -> None:
    """J(EI_1) with noise, without and with the high-pass, each over its own minimum."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.6), layout="constrained")
    curves = [(plain, "no filter", "tab:blue"),
              (filtered, f"high-pass {HIGHPASS:g} cycles/m", "tab:green")]  # fmt: skip
    for s, label, color in curves:
        x, J = s["EI_1"].values, s["J"].values
        best = scan_minima(s)[1]
        ax.plot(x, J / best["J"], color=color, lw=1.6,
                label=f"{label}: minimum at {best['EI_1']:.3g}")  # fmt: skip
        ax.plot(best["EI_1"], 1.0, "o", ms=9, mfc="none", mec=color, mew=2)
    ax.axvline(1.0, color="red", ls=":", lw=1.6, label="truth 1")
    ax.set_yscale("log")
    ax.set_xlabel("EI_1 (multiplier of the nominal value)")
    ax.set_ylabel("J / J$_{min}$")
    ax.set_xlim(x.min(), x.max())
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=9)
    fig.suptitle("J(EI_1) with 0.01 % uniform noise: the spatial high-pass remedy\n"
                 "(zero-phase Butterworth on R$_1$ - R$_2$; J(truth) stays 0 on clean data)",
                 fontsize=11)  # fmt: skip
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=130)
    os.replace(tmp, path)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/figures", help="output folder")
    parser.add_argument("--seed", type=int, default=7, help="noise seed")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    model = load_model("paper2021")
    sim = simulate(model, warn=False)
    data = {
        "clean": sim.to_dataset(),
        "noisy": sim.to_dataset(
            dataclasses.replace(model.measurement, noise_percent=0.01, seed=args.seed)
        ),
    }
    channels = list(sim.vehicle.dof_names)

    def problem(which, names, **kw):
        return InverseProblem(Measurement.from_dataset(data[which], channels, source=which),
                              model, names, **kw)  # fmt: skip

    summary = {}

    def report(name, s, path, **kw):
        plot_scan(s, path, **kw)
        minima, best = scan_minima(s)
        dims = list(s["J"].dims)
        summary[name] = {"minimum": best, "local_minima": [[m[d] for d in dims] for m in minima]}
        locs = ", ".join("(" + ", ".join(f"{m[d]:.3g}" for d in dims) + ")" for m in minima)
        where = ", ".join(f"{best[d]:.4g}" for d in dims)
        print(f"{path.name}: minimum at {where} (J = {best['J']:.3g}); local minima: {locs}")

    ei = grid(0.5, 1.5, 0.01)
    rho_paper = grid(1.0, 2.0, 0.005)
    rho_wide = grid(0.5, 3.0, 0.005)
    for which, tag in (("clean", "clean"), ("noisy", "noisy")):
        fig_ei, fig_rho = ("fig5", "fig6") if which == "clean" else ("fig7", "fig8")
        p = problem(which, ["EI_1", "rhoA"])
        report(f"EI1_{tag}", scan_1d(p, "EI_1", ei, data=data[which]),
               out / f"{fig_ei}_EI1_{tag}.png")  # fmt: skip
        report(f"rhoA_{tag}", scan_1d(p, "rhoA", rho_paper, data=data[which]),
               out / f"{fig_rho}_rhoA_{tag}.png")  # fmt: skip
        report(f"rhoA_wide_{tag}", scan_1d(p, "rhoA", rho_wide, data=data[which]),
               out / f"{fig_rho}_rhoA_wide_{tag}.png")  # fmt: skip

    plain = scan_1d(problem("noisy", ["EI_1"]), "EI_1", ei, data=data["noisy"])
    filtered = scan_1d(problem("noisy", ["EI_1"], highpass=HIGHPASS), "EI_1", ei,
                       data=data["noisy"])  # fmt: skip
    remedy_figure(plain, filtered, out / "EI1_noisy_highpass.png")
    summary["EI1_noisy_highpass"] = {"minimum": scan_minima(filtered)[1]}
    print(f"EI1_noisy_highpass.png: minimum without {scan_minima(plain)[1]['EI_1']:.3g}, "
          f"with the high-pass {scan_minima(filtered)[1]['EI_1']:.3g}")  # fmt: skip

    p2 = problem("noisy", ["EI", "rhoA"])
    s2 = scan_2d(p2, "EI", grid(0.9, 1.1, 0.0025), "rhoA", grid(0.9, 1.1, 0.0025),
                 data=data["noisy"])  # fmt: skip
    report("EI_rhoA_noisy", s2, out / "EI_rhoA_noisy.png", excess=True)
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
