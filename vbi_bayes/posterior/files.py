"""Posterior files: the DataTree of `run_sampler` as NetCDF-4 (HDF5, h5netcdf engine).

Structured root attributes (free_parameters, priors, truths, tau, ...) are JSON strings, so
that every attribute is a plain str, int or float that any NetCDF reader understands.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import xarray as xr

from vbi_bayes.errors import DataError
from vbi_bayes.io import atomic_path

ENGINE = "h5netcdf"


def save_posterior(tree: xr.DataTree, path: str | os.PathLike) -> Path:
    """Write `tree` to `path` atomically: a failed write leaves any old file untouched."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        tree.to_netcdf(tmp, engine=ENGINE)
    return path


def load_posterior(path: str | os.PathLike, groups: Sequence[str] = ("posterior",)) -> xr.DataTree:
    """Read a posterior file fully into memory (the file is closed on return).

    Raises DataError if the file is unreadable or lacks one of `groups`.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"posterior file '{path}' does not exist")
    try:
        with xr.open_datatree(path, engine=ENGINE) as tree:
            tree = tree.load()
    except (OSError, ValueError, KeyError) as err:
        raise DataError(f"posterior file '{path}' is unreadable ({err})") from None
    missing = [g for g in groups if g not in tree.children]
    if missing:
        raise DataError(f"posterior file '{path}' has no group {', '.join(map(repr, missing))}")
    return tree


def _json_attr(tree: xr.DataTree, key: str, default: object) -> object:
    if key not in tree.attrs:
        return default
    try:
        return json.loads(tree.attrs[key])
    except (TypeError, ValueError):
        raise DataError(f"posterior attribute {key!r} is not valid JSON") from None


def posterior_samples(tree: xr.DataTree) -> tuple[list[str], np.ndarray]:
    """(names, samples (n_chain * n_draw, d)), chains one after the other.

    The columns follow the root attribute free_parameters, else the posterior's variables.
    """
    if "posterior" not in tree.children:
        raise DataError("the result has no 'posterior' group")
    posterior = tree["posterior"].to_dataset()
    names = _json_attr(tree, "free_parameters", list(posterior.data_vars))
    missing = [n for n in names if n not in posterior]
    if missing:
        raise DataError(f"the posterior has no variable {', '.join(map(repr, missing))}")
    columns = [posterior[n].transpose("chain", "draw").values.ravel() for n in names]
    return list(names), np.column_stack(columns)


def truths(tree: xr.DataTree) -> dict[str, float]:
    """The true parameter values the caller stored in the JSON attribute truths ({} if none)."""
    values = _json_attr(tree, "truths", {})
    if not isinstance(values, dict):
        raise DataError("posterior attribute 'truths' is not a JSON object")
    try:
        return {str(k): float(v) for k, v in values.items()}
    except (TypeError, ValueError):
        raise DataError("posterior attribute 'truths' holds a value that is not a number") from None
