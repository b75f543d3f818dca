"""Noise studies: bias, spread, coverage and modes of the estimates against the noise level.

A study simulates, for each noise level and replicate, a new road and a new noise realisation,
computes the paper's point estimate (the minimum of J) and the posterior of each requested
likelihood, and keeps a compact summary per replicate in one NetCDF file (``STUDY.nc``).

- `design`: the study's settings, levels, replicates and per-replicate seeds
- `replicate`: one replicate: simulate, point estimate, posterior summaries
- `modes`: a simple per-parameter mode count (placeholder for the samplers' modes machinery)
- `execution`: in-process, local process pool or Dask, with atomic per-replicate results
- `store`: the per-replicate part files and their merge into ``STUDY.nc``
- `report`: the study report (figures, tables, index.html)
- `defaults`: the default levels and noise kinds (what ``--help`` shows)

The ``vbi-bayes study`` command is `vbi_bayes.cli.study`.
"""
