"""Posterior engines behind one interface (`base.Engine`): emcee, pt, dynesty, grid."""

from . import dynesty, pt  # noqa: F401  (each registers its engine)
from .base import ENGINES, EngineResult, Target, register

__all__ = ["ENGINES", "EngineResult", "Target", "register"]
