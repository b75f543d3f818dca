"""Posterior engines behind one interface (`base.Engine`): emcee, pt, dynesty, grid."""

from .base import ENGINES, EngineResult, Target, register

__all__ = ["ENGINES", "EngineResult", "Target", "register"]
