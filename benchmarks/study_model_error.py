"""The committed study under model error (issue 19 item 6): error types x settings x levels.

Each error type is something the records have and the identification model (paper2021) does
not, given to `vbi-bayes study` as `--data-set` overrides (the records only); each setting is
what the identification does about it:

- ``default``: `--free EI,rhoA` (the grid sampler, exact);
- ``freed``: EI, rhoA and the matching parameters free (the sampler `auto`); for the mesh,
  which no parameter models, its cure instead: a finer identification mesh (`CURES`);
- ``discrepancy``: EI, rhoA with the model-discrepancy term on, `matern32+none` (its
  hyper-parameters marginalised; the grid sampler).

Every (error type, setting) is one study file, `docs/study/model_error/<error>-<setting>/
STUDY.nc`, resumable: rerunning this script computes only what is missing. At the end the
coverage table (per error type, setting and level: replicates, the median z of EI and rhoA,
the 90 % coverage of each, the replicates the model checks judged adequate and the wrong ones
among them) is printed as Markdown and written to `docs/study/model_error/table.json` and
`table.md`, with the figure `coverage.png`.

    python benchmarks/study_model_error.py [--replicates 20] [--levels 0.01,0.1]
        [--errors all] [--settings default,freed,discrepancy] [--workers 1] [--table-only]
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "study" / "model_error"

#: Error type -> (the records' overrides, the parameters that model it; None: none does).
ERRORS: dict[str, tuple[list[str], list[str] | None]] = {
    # the baseline: the records from the identification model itself (a calibrated posterior
    # misses its 90 % interval in 1 of 10 replicates: "wrong" by the rule)
    "none": ([], None),
    "tyre": (["vehicle.c_u1=1000.0", "vehicle.c_u2=1000.0"], ["c_u1", "c_u2"]),
    "vehicle": (
        ["vehicle.k_s1=4725.0", "vehicle.c_s2=1800.0", "vehicle.m_s=9270.0"],
        ["k_s1", "c_s2", "m_s"],
    ),
    "gain": (["measurement.gain_z_s1=1.02"], ["gain_z_s1"]),
    "speed": (["measurement.speed_scale=1.01"], ["speed_scale"]),
    "delay": (["measurement.delay_body=0.005"], ["delay_body"]),
    "supports": (["bridge.k_rot1=1e9", "bridge.k_rot2=1e9"], ["k_rot1", "k_rot2"]),
    "mesh": (["bridge.n_elements=24", "bridge.EI=1.56e11", "bridge.rhoA=3000.0"], None),
    "damping": (["bridge.damping_ratio=0.025"], ["damping_ratio"]),
}

#: Setting -> the study's extra arguments, given the matching parameters.
SETTINGS = {
    "default": lambda free: ["--free", "EI,rhoA"],
    "freed": lambda free: ["--free", ",".join(["EI", "rhoA", *free]), "--sampler", "auto"],
    # the evidence chooses between a Matern 3/2 discrepancy and none (docs/model-error.md)
    "discrepancy": lambda free: [
        "--free",
        "EI,rhoA",
        "--set",
        'inference.discrepancy="matern32+none"',
    ],
}


#: Error type -> the identification's cure where no parameter models the error: the mesh's
#: is a finer identification mesh (30 elements against the records' 24; EI, rhoA free).
CURES: dict[str, list[str]] = {"mesh": ["--free", "EI,rhoA", "--set", "bridge.n_elements=30"]}


def study_command(error: str, setting: str, levels: str, replicates: int, workers: int):
    """The `vbi-bayes study` command of one (error type, setting), or None where the
    setting does not apply (the correct model has nothing to free)."""
    overrides, free = ERRORS[error]
    if setting == "freed" and free is None and error not in CURES:
        return None
    path = OUT / f"{error}-{setting}" / "STUDY.nc"
    data = [a for o in overrides for a in ("--data-set", o)]
    return [sys.executable, "-m", "vbi_bayes.cli", "study", "paper2021", "-o", str(path),
            "--levels", levels, "--replicates", str(replicates), "--likelihood", "whitened",
            *data, *(CURES[error] if setting == "freed" and free is None
                     else SETTINGS[setting](free or [])), "--workers", str(workers),
            "--no-progress"]  # fmt: skip


def summary_rows(error: str, setting: str) -> list[dict]:
    """Per level of one study file: n, median z and 90 % coverage of EI and rhoA, the
    replicates judged adequate and the wrong ones among them."""
    from vbi_bayes.study.store import read_study

    path = OUT / f"{error}-{setting}" / "STUDY.nc"
    if not path.exists():
        return []
    ds = read_study(path).sel(likelihood="whitened")
    rows = []
    for level in ds["level"].values:
        d = ds.sel(level=level)
        done = d["done"].values == 1
        if not done.any():
            continue
        row = {"error": error, "setting": setting, "level": float(level), "n": int(done.sum())}
        wrong = np.zeros(done.sum(), dtype=bool)
        for p in ("EI", "rhoA"):
            q = d.sel(parameter=p)
            z = ((q["posterior_median"] - 1.0) / q["posterior_sd"]).values[done]
            cover = q["posterior_covers_90"].values[done]  # NaN: a failed posterior
            wrong |= (np.abs(z) > 3) | (cover == 0)
            row[f"z_{p}"] = float(np.nanmedian(z))
            row[f"abs_z_{p}"] = float(np.nanmedian(np.abs(z)))
            row[f"cover90_{p}"] = int(np.nansum(cover))
        adequate = d["model_adequate"].values[done] == 1 if "model_adequate" in d else wrong * 0
        row["adequate"] = int(adequate.sum())
        row["adequate_wrong"] = int((adequate & wrong).sum())
        row["not_converged"] = int(sum(not str(v).startswith("converged")
                                       for v in d["verdict"].values[done]))  # fmt: skip
        rows.append(row)
    return rows


def markdown(rows: list[dict]) -> str:
    head = ("| error | setting | level % | n | median z EI (median abs) | median z rhoA "
            "(median abs) | 90 % covers EI | 90 % covers rhoA | adequate | adequate and wrong "
            "| not converged |")  # fmt: skip
    lines = [head, "|" + "---|" * 11]
    for r in rows:
        lines.append(
            f"| {r['error']} | {r['setting']} | {r['level']:g} | {r['n']} | {r['z_EI']:+.1f} "
            f"({r['abs_z_EI']:.1f}) | {r['z_rhoA']:+.1f} ({r['abs_z_rhoA']:.1f}) | "
            f"{r['cover90_EI']}/{r['n']} | {r['cover90_rhoA']}/{r['n']} | "
            f"{r['adequate']} | {r['adequate_wrong']} | {r['not_converged']} |"
        )
    return "\n".join(lines)


def plot(rows: list[dict], path: Path) -> None:
    """The study's report figure: per error type, the 90 % coverage of EI and the replicates
    judged adequate and wrong, one bar per setting, a panel per level."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    levels = sorted({r["level"] for r in rows})
    errors = [e for e in ERRORS if any(r["error"] == e for r in rows)]
    fig, axes = plt.subplots(2, len(levels), figsize=(5.5 * len(levels), 6.5), squeeze=False)
    width = 0.8 / len(SETTINGS)
    for j, level in enumerate(levels):
        for k, setting in enumerate(SETTINGS):
            at = {r["error"]: r for r in rows if r["level"] == level and r["setting"] == setting}
            x = np.arange(len(errors)) + (k - 1) * width
            cover = [at[e]["cover90_EI"] / at[e]["n"] if e in at else np.nan for e in errors]
            wrong = [at[e]["adequate_wrong"] / at[e]["n"] if e in at else np.nan for e in errors]
            axes[0, j].bar(x, cover, width, label=setting)
            axes[1, j].bar(x, wrong, width, label=setting)
        axes[0, j].axhline(0.9, color="k", lw=0.8, ls="--")
        axes[0, j].set_title(f"noise {level:g} %")
        axes[0, j].set_ylabel("EI: 90 % interval covers (fraction)")
        axes[1, j].set_ylabel("judged adequate and wrong (fraction)")
        for ax in axes[:, j]:
            ax.set_xticks(np.arange(len(errors)), errors, rotation=30)
            ax.set_ylim(0, 1.05)
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--replicates", type=int, default=20)
    ap.add_argument("--levels", default="0.01,0.1")
    ap.add_argument("--errors", default="all")
    ap.add_argument("--settings", default="default,freed,discrepancy")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--table-only", action="store_true")
    args = ap.parse_args()
    errors = list(ERRORS) if args.errors == "all" else args.errors.split(",")
    settings = args.settings.split(",")
    if not args.table_only:
        for error in errors:
            for setting in settings:
                cmd = study_command(error, setting, args.levels, args.replicates, args.workers)
                if cmd is None:
                    continue
                (OUT / f"{error}-{setting}").mkdir(parents=True, exist_ok=True)
                print("$", shlex.join(cmd[1:]), flush=True)
                done = subprocess.run(cmd, cwd=ROOT)
                if done.returncode != 0:
                    print(f"  ({error}, {setting}) stopped with exit {done.returncode}", flush=True)
    rows = [r for e in ERRORS for s in SETTINGS for r in summary_rows(e, s)]
    (OUT / "table.json").write_text(json.dumps(rows, indent=1) + "\n")
    (OUT / "table.md").write_text(markdown(rows) + "\n")
    plot(rows, OUT / "coverage.png")
    print(markdown(rows))


if __name__ == "__main__":
    main()
