# %% [markdown]
# # Where is the bridge weaker? A damage map from a campaign of passes
#
# This notebook simulates a campaign of passes of the paper's vehicle over the paper bridge
# (6 elements of 5 m) with 20 % of EI lost over element 2 (5..10 m), samples one posterior of
# the per-element EI multipliers from all passes together (the log-likelihood summed over the
# passes, each pass's noise level marginalised) under the "mostly intact" damage prior, and
# reads the damage map: per element P(EI_j < 0.95 EI_j,ref) and the posterior of the
# reduction. A healthy campaign is the baseline, and the change between the two campaigns is
# the comparison a bridge owner would ask for.
#
# The sampler runs are kept short so that the notebook finishes in minutes; for real use, run
# longer chains (the report's diagnostics say when a run is too short).

# %%
import dataclasses
import os
from pathlib import Path

import pandas as pd
from IPython.display import Image, display

import vbi_bayes as vb
from vbi_bayes.campaign import parse_speeds, plan_campaign, uniform_passes
from vbi_bayes.config import DamageZone
from vbi_bayes.reporting.compare import compare_campaigns
from vbi_bayes.simulation import simulate

SMALL = os.environ.get("VBI_NOTEBOOK_SMALL") == "1"  # reduced size for the test suite
workdir = Path(os.environ.get("VBI_NOTEBOOK_DIR", "notebook-output"))
workdir.mkdir(exist_ok=True)

# %% [markdown]
# ## The bridge: healthy reference and damaged state
# The intact model is the reference of the multipliers (h_j = EI_j / EI_j,intact); the damaged
# bridge is the same model with a `[bridge] damage` zone.

# %%
overrides = ["measurement.noise_percent=0.01"]
if SMALL:
    overrides.append("scenario.duration=5.0")  # shorter records: a faster test
intact = vb.load_model("paper2021", overrides)
damaged = dataclasses.replace(
    intact, bridge=dataclasses.replace(intact.bridge, damage=(DamageZone(5.0, 10.0, 0.2),))
)
true = [round(1 - a / b, 3) for a, b in zip(damaged.bridge.EI, intact.bridge.EI, strict=True)]
print("true reduction per element:", true)

# %% [markdown]
# ## Two campaigns of passes
# Each pass has its own speed (8..14 m/s) and noise seed; all drive over the same road.


# %%
def campaign(model, n_passes: int, seed: int) -> list:
    plan = plan_campaign(model, uniform_passes(n_passes, parse_speeds("8:14", n_passes)), seed)
    return [simulate(p.model, warn=False).to_dataset() for p in plan]


n_passes = 2 if SMALL else 3
healthy_passes = campaign(intact, n_passes, seed=1)
damaged_passes = campaign(damaged, n_passes, seed=2)
print(f"{n_passes} passes per campaign at", [float(d.attrs["speed"]) for d in damaged_passes])

# %% [markdown]
# ## One posterior per campaign
# Free: EI_1..EI_6, each with the damage prior `damage:0.2:0.01:0.5:1.2` (intact, h ~ N(1, 0.01),
# with probability 0.8; damaged, reduction uniform on 0..0.5, with probability 0.2).

# %%
# (reduced size: the first three elements free, the others held at their nominal EI)
free = [f"EI_{j}" for j in range(1, (3 if SMALL else intact.bridge.n_elements) + 1)]
options = dict(
    model=intact,
    free=free,
    priors=dict.fromkeys(free, "damage:0.2:0.01:0.5:1.2"),
    sampler="emcee",
    nwalkers=14,
    n_ensembles=2,
    max_steps=60 if SMALL else 400,
    min_steps=30 if SMALL else 200,
    progress=False,
)
current = workdir / "current.nc"
baseline = workdir / "baseline.nc"
vb.sample(damaged_passes, output=current, **options)
vb.sample(healthy_passes, output=baseline, **options)
print("wrote", current, "and", baseline)

# %% [markdown]
# ## The damage map of the current campaign
# The report's damage section: `damage.csv` and the figure along the span (probability
# above, severity below, the true reduction in red).

# %%
index = vb.report(current, workdir / "report", force=True)
table = pd.read_csv(workdir / "report" / "damage.csv", index_col=0)
print("damage map:")
print(table.round(3).to_string())
display(Image(filename=str(workdir / "report" / "damage.png")))

# %% [markdown]
# ## What changed since the healthy baseline
# `compare_campaigns` (the `vbi-bayes compare` command) divides each current draw by a randomly
# paired baseline draw: the posterior of the change, P(EI_now < 0.95 EI_then) per element.

# %%
change = compare_campaigns(baseline, current, workdir / "change")
print("change since the baseline:")
print(pd.read_csv(workdir / "change" / "change.csv", index_col=0).round(3).to_string())
display(Image(filename=str(workdir / "change" / "change.png")))
