"""The study's defaults that ``vbi-bayes study --help`` shows, in a module that imports
nothing numerical (`vbi_bayes.study.design` uses them)."""

#: Noise levels of the paper's question (percent of the largest unsprung acceleration).
DEFAULT_LEVELS: tuple[float, ...] = (0.0, 0.001, 0.01, 0.03, 0.1, 0.3, 1.0)
#: The sensor noise's distributions (as [measurement] noise_kind).
NOISE_KINDS: tuple[str, ...] = ("uniform", "gaussian")
