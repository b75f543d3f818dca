"""vbi_bayes: Bayesian identification of a bridge from the vibration of a vehicle crossing it.

The top level is the Python API (`vbi_bayes.api`); its names load that module on first use,
so that ``import vbi_bayes`` imports no numerical library:

    import vbi_bayes as vb
    model = vb.load_model("paper2021", ["measurement.noise_percent=0.01"])
    data = vb.simulate(model)                       # xarray Dataset
    tree = vb.sample(data, free=["EI", "rhoA"])    # ArviZ DataTree of the posterior
    vb.report(tree_file, "report")                  # a posterior file -> report folder
"""

from __future__ import annotations

from typing import Any

from vbi_bayes.version import __version__

#: The API functions of `vbi_bayes.api`, offered here (PEP 562: loaded on first use).
_API = ("load_model", "read_dataset", "report", "sample", "simulate")

__all__ = ["__version__", *_API]


def __getattr__(name: str) -> Any:
    if name not in _API:
        raise AttributeError(f"module 'vbi_bayes' has no attribute {name!r}")
    from vbi_bayes import api

    value = getattr(api, name)
    globals()[name] = value  # the next lookup finds it without calling __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
