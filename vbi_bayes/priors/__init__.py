"""Priors of the free parameters: the distributions and the damage prior."""

# The package registers the damage prior's spec ("damage:...") before any of its modules is
# used: damage.py imports distributions.py (the registry), not the other way round.
from vbi_bayes.priors import damage  # noqa: F401
