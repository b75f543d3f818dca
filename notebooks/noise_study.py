# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Noise study with vbi_bayes
#
# How does measurement noise degrade the estimates of the bridge parameters? This notebook
# runs a small noise study through the Python API (the same machinery as `vbi-bayes study`):
# for each noise level and replicate a new road and a new noise realisation are simulated,
# the paper's point estimate (the minimum of J) is computed, and the exact grid posterior of
# EI and rhoA under the whitened and the iid likelihood is summarised. Then it draws the
# study's figures, and loads the study committed under `docs/study/` if there is one.

# %%
import os
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import vbi_bayes
from vbi_bayes.config import load_model
from vbi_bayes.study.design import StudyDesign
from vbi_bayes.study.execution import run_study
from vbi_bayes.study.report import study_table, write_study_report
from vbi_bayes.study.store import read_study

SMALL = os.environ.get("VBI_NOTEBOOK_SMALL") == "1"  # reduced size for the test suite
workdir = Path(os.environ.get("VBI_NOTEBOOK_DIR", "notebook-output"))
workdir.mkdir(exist_ok=True)

# %% [markdown]
# ## A small study
#
# Reduced size: a short, coarse record (dt = 4 ms, 6 s; the crossing still fits) and few
# replicates. Rerunning this cell resumes: replicates already in `study.nc.parts/` are skipped.

# %%
model = load_model("paper2021", ["scenario.dt=0.004", "scenario.duration=6.0"])
design = StudyDesign(
    model,
    levels=(0.001, 0.01, 0.1),
    replicates=2 if SMALL else 10,
    likelihoods=("whitened", "iid"),
    sampler="grid",
    grid_points=21 if SMALL else None,  # None: the grid sampler's default
    seed=0,
)
study = run_study(design, workdir / "study.nc", workers=1, progress=not SMALL)
print(f"{int(study['done'].sum())} replicates done")

# %% [markdown]
# ## Error and width against the noise level

# %%
table = study_table(study)
table[["level", "estimate", "parameter", "n", "median_error", "mae", "median_sd", "coverage_90"]]


# %%
def error_curves(ds, title):
    """Median absolute error of each estimate and the posterior sd, against the noise."""
    tab = study_table(ds)
    params = [str(p) for p in ds["parameter"].values]
    fig, axes = plt.subplots(1, len(params), figsize=(5 * len(params), 3.6), squeeze=False)
    for ax, p in zip(axes[0], params, strict=True):
        for name, rows in tab[tab.parameter == p].groupby("estimate", sort=False):
            ax.loglog(rows.level, rows.mae, "o-", label=f"{name}: median |error|")
            if rows.median_sd.notna().any():
                ax.loglog(rows.level, rows.median_sd, "s:", label=f"{name}: posterior sd")
        ax.set_xlabel("noise level (%)")
        ax.set_ylabel(f"{p} (multiplier)")
        ax.set_title(f"{title}: {p}")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize="small")
    fig.tight_layout()
    return fig


fig = error_curves(study, "small study")
fig.savefig(workdir / "error_curves.png")
mae = np.abs(study["point_estimate"] - 1.0).median("replicate")
print("median |error| of the J minimum by level (EI, rhoA):", mae.values.round(4).tolist())

# %% [markdown]
# ## The full report
#
# `write_study_report` writes what `vbi-bayes report STUDY.nc -o DIR` writes: bias, width,
# coverage, P-P and modes figures, the summary table and index.html.

# %%
index = write_study_report(workdir / "study.nc", workdir / "report")
print(f"report: {index}")

# %% [markdown]
# ## The committed study
#
# `docs/study/STUDY.nc` (the command that made it is in the README); skipped if absent.

# %%
committed = Path(vbi_bayes.__file__).resolve().parents[1] / "docs" / "study" / "STUDY.nc"
if committed.exists():
    headline = read_study(committed)
    print(f"{committed.name}: {int(headline['done'].sum())} of {headline['done'].size} done")
    error_curves(headline, "docs/study").savefig(workdir / "committed_error_curves.png")
    coverage = headline["posterior_covers_90"].where(headline["done"] == 1).mean("replicate")
    print(coverage.to_dataframe().unstack("parameter").round(2))
else:
    print("no committed study found")
