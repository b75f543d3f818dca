"""vbi_bayes: Bayesian identification of a bridge from the vibration of a vehicle crossing it.

The top level is the Python API (`vbi_bayes.api`); its names load their modules on first use,
so that ``import vbi_bayes`` stays cheap:

    import vbi_bayes as vb
    model = vb.load_model("paper2021", ["measurement.noise_percent=0.01"])
    data = vb.simulate(model)                       # xarray Dataset
    tree = vb.sample(data, free=["EI", "rhoA"])    # ArviZ DataTree of the posterior
    vb.report(tree_file, "report")                  # a posterior file -> report folder
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"
__all__ = ["__version__", "load_model", "read_dataset", "report", "sample", "simulate"]

#: Top-level name -> the module that provides it (``simulate`` and ``report`` are their
#: modules, made callable; see vbi_bayes.api).
_LAZY = {
    "load_model": "vbi_bayes.api",
    "read_dataset": "vbi_bayes.api",
    "sample": "vbi_bayes.api",
    "simulate": "vbi_bayes.simulate",
    "report": "vbi_bayes.report",
}


def __getattr__(name: str) -> Any:
    if name not in _LAZY:
        raise AttributeError(f"module 'vbi_bayes' has no attribute {name!r}")
    module = importlib.import_module(_LAZY[name])
    value = module if _LAZY[name].endswith(name) else getattr(module, name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
