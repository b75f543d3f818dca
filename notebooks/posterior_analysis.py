# %% [markdown]
# # Posterior analysis with vbi_bayes
#
# This notebook uses the same Python API as the `vbi-bayes` command line: it simulates the
# paper scenario with 0.01 % sensor noise (or loads a posterior you already have), samples
# the posterior of the bridge parameters, and looks at it: corner plot, diagnostics, and the
# comparison with the truth.
#
# Set `POSTERIOR` to the path of a file written by `vbi-bayes sample` to analyse your own run.

# %%
import dataclasses
import os
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from vbi_bayes.config import load_model
from vbi_bayes.inference.diagnostics import (
    diagnostic_warnings,
    posterior_correlation,
    summarize,
)
from vbi_bayes.inference.posterior import (
    InferenceSettings,
    build_posterior,
    sample_posterior,
    sampler_settings,
)
from vbi_bayes.inference.result import load_posterior, posterior_samples, save_posterior, truths
from vbi_bayes.simulate import simulate

POSTERIOR = os.environ.get("VBI_POSTERIOR")  # an existing posterior file, or None
SMALL = os.environ.get("VBI_NOTEBOOK_SMALL") == "1"  # reduced size for the test suite
workdir = Path(os.environ.get("VBI_NOTEBOOK_DIR", "notebook-output"))
workdir.mkdir(exist_ok=True)

# %% [markdown]
# ## A posterior to look at

# %%
if POSTERIOR is None:
    model = load_model("paper2021")
    noisy = dataclasses.replace(model.measurement, noise_percent=0.01)
    data = simulate(model).to_dataset(noisy)
    settings = InferenceSettings(
        free=("EI", "rhoA"), priors={"EI": "uniform:0.5:1.5", "rhoA": "uniform:0.5:1.5"}
    )
    post = build_posterior(data, model, settings)
    sampler = sampler_settings(
        settings,
        nwalkers=12 if SMALL else 32,
        max_steps=600 if SMALL else 4000,
        min_steps=300 if SMALL else 1000,
        progress=False,
    )
    tree = sample_posterior(post, sampler, model=model)
    POSTERIOR = workdir / "posterior.nc"
    save_posterior(tree, POSTERIOR)
tree = load_posterior(POSTERIOR, groups=("posterior", "sample_stats", "prior"))
names, samples = posterior_samples(tree)
print(f"{POSTERIOR}: {samples.shape[0]} draws of {', '.join(names)}")

# %% [markdown]
# ## Diagnostics
# R-hat, effective sample sizes, Monte Carlo errors, autocorrelation times, and the warnings
# that the report would show.

# %%
table = summarize(tree)
print(table.round(5).to_string())
for line in diagnostic_warnings(table, posterior_correlation(tree)) or ["all diagnostics passed"]:
    print("-", line)

# %% [markdown]
# ## Corner plot with the truth

# %%
import corner  # noqa: E402

truth = truths(tree)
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
print("posterior correlation:\n", posterior_correlation(tree).round(3))
plt.close("all")
