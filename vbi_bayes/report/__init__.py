"""Figures and reports. Calling the package, ``vbi_bayes.report(posterior, out_dir)``, writes
the posterior report (`vbi_bayes.api.report`)."""

from vbi_bayes.api import make_module_callable, report

make_module_callable(__name__, report)
