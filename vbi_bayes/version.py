"""The package's version, in a module of its own.

Every module that records it (dataset and posterior attributes, ``vbi-bayes --version``) and
the build (pyproject's dynamic version) read it here, without importing the package's API.
"""

__version__ = "0.1.0"
