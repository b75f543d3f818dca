"""Posterior engines behind one interface (`base.Engine`): emcee, pt, dynesty, grid.

Each engine module registers itself in `ENGINES` on import; an engine whose library is
missing is simply not offered.
"""

import importlib

from vbi_bayes.samplers import grid  # noqa: F401  (register the engines)
from vbi_bayes.samplers.base import ENGINES, EngineResult, Target, register
from vbi_bayes.samplers.emcee import sampler as _emcee  # noqa: F401

# The tempered and nested engines, each in its own module (one name here per engine).
for _name in ("pt", "dynesty"):
    try:
        importlib.import_module(f"{__name__}.{_name}")
    except ModuleNotFoundError as _err:
        if _err.name != f"{__name__}.{_name}":  # a missing dependency is a real error
            raise

__all__ = ["ENGINES", "EngineResult", "Target", "register"]
