# %% [markdown]
# # Posterior analysis with vbi_bayes
#
# This notebook uses the package's top-level Python API, the same calls the `vbi-bayes`
# command line makes: it simulates the paper scenario with 0.01 % sensor noise (or loads a
# posterior you already have), samples the posterior of the bridge parameters, writes the
# report and looks at the result: diagnostics, corner plot, and the comparison with the truth.
#
# Set `VBI_POSTERIOR` to the path of a file written by `vbi-bayes sample` to analyse your own
# run.

# %%
import json
import os
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import xarray as xr

import vbi_bayes as vb

POSTERIOR = os.environ.get("VBI_POSTERIOR")  # an existing posterior file, or None
SMALL = os.environ.get("VBI_NOTEBOOK_SMALL") == "1"  # reduced size for the test suite
workdir = Path(os.environ.get("VBI_NOTEBOOK_DIR", "notebook-output"))
workdir.mkdir(exist_ok=True)

# %% [markdown]
# ## A posterior to look at
# `vb.simulate` returns the dataset (an xarray Dataset); `vb.sample` the posterior (an ArviZ
# DataTree), and with `output=` it also writes the posterior file.

# %%
if POSTERIOR is None:
    model = vb.load_model("paper2021", ["measurement.noise_percent=0.01"])
    data = vb.simulate(model)
    POSTERIOR = workdir / "posterior.nc"
    vb.sample(
        data,
        free=["EI", "rhoA"],
        priors={"EI": "uniform:0.5:1.5", "rhoA": "uniform:0.5:1.5"},
        nwalkers=12 if SMALL else 32,
        max_steps=600 if SMALL else 4000,
        min_steps=300 if SMALL else 1000,
        progress=False,
        output=POSTERIOR,
    )
with xr.open_datatree(POSTERIOR, engine="h5netcdf") as tree:
    tree = tree.load()
names = json.loads(tree.attrs["free_parameters"])
truth = json.loads(tree.attrs.get("truths", "{}"))
samples = np.column_stack([tree["posterior"][n].values.ravel() for n in names])
print(f"{POSTERIOR}: {samples.shape[0]} draws of {', '.join(names)}")

# %% [markdown]
# ## Report and diagnostics
# `vb.report` writes the report folder (index.html, figures, summary tables, warnings): R-hat,
# effective sample sizes, Monte Carlo errors, autocorrelation times, and the physical values
# behind the multipliers.

# %%
index = vb.report(POSTERIOR, workdir / "report")
table = pd.read_csv(index.parent / "summary.csv", index_col="parameter")
print(table.round(5).to_string())
warnings = (index.parent / "warnings.txt").read_text().splitlines()
for line in warnings or ["all diagnostics passed"]:
    print("-", line)
print((index.parent / "summary.md").read_text().split("\n\n", 1)[-1])

# %% [markdown]
# ## Corner plot with the truth

# %%
import corner  # noqa: E402

fig = corner.corner(
    samples,
    labels=list(names),
    truths=[truth.get(n) for n in names],
    quantiles=[0.05, 0.5, 0.95],
    show_titles=True,
    title_fmt=".4f",
)
fig.savefig(workdir / "corner.png", dpi=90)

# %% [markdown]
# ## Comparison with the truth
# Each parameter's posterior mean, 90 % interval and its distance from the truth in
# posterior standard deviations.

# %%
lo, hi = np.quantile(samples, [0.05, 0.95], axis=0)
for i, name in enumerate(names):
    t = truth.get(name)
    z = (samples[:, i].mean() - t) / samples[:, i].std() if t is not None else float("nan")
    print(
        f"{name}: mean {samples[:, i].mean():.5f}, 90 % [{lo[i]:.5f}, {hi[i]:.5f}], "
        f"truth {t}, z = {z:+.2f}"
    )
print("posterior correlation:\n", np.corrcoef(samples.T).round(3))
plt.close("all")
