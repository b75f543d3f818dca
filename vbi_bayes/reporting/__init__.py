"""Figures and reports: the posterior report (`posterior_report`, what ``vb.report`` and
``vbi-bayes report`` write), the damage section, the comparison of two campaigns, and the
figures of a scan and of a simulation."""
