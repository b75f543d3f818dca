"""Brute-force landscapes of the objective J over one or two free parameters (paper figs. 5-8).

`scan_1d` and `scan_2d` evaluate an `InverseProblem` on a grid of multipliers, in batches (the
objective's batch axis), and return an `xarray.Dataset`:

- variable ``J`` over one coordinate per scanned parameter (named by it, values = multipliers);
  +inf where a set is not physical;
- attributes (plain numbers and strings; structured ones are JSON strings, as in the posterior
  files): ``parameters`` (the scanned names), ``free_parameters`` and ``base`` (the problem's
  free parameters and the values the unscanned ones are held at), ``local_minima`` (a list of
  ``{name: value, ..., "J": J}``: interior grid points lower than all their neighbours, 2 in 1-D,
  8 in 2-D), ``minimum`` (the global minimum over the grid, edges included, as one such record),
  ``minimum_J`` and ``minimum_<name>``, ``truth_<name>`` (the true multiplier when the data are
  simulated, from the data set's own model file; omitted otherwise), and provenance: the data
  source, its noise level, kind and seed, the model file (TOML), the window, the high-pass
  cut-off and the bridge solver.

`find_local_minima` is the grid minimum finder; `write_scan` / `read_scan` store a scan as
NetCDF-4 (h5netcdf), atomically.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Mapping, Sequence
from itertools import product
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from vbi_bayes.config import Model, model_to_toml, parse_model
from vbi_bayes.errors import ConfigError, DataError
from vbi_bayes.identify.parameters import ParameterSpace, in_own_unit, nominal_value
from vbi_bayes.io import NETCDF_ENGINE, atomic_path
from vbi_bayes.version import __version__

__all__ = [
    "BATCH_SIZE",
    "evaluate_batched",
    "find_local_minima",
    "read_scan",
    "scan_1d",
    "scan_2d",
    "scan_minima",
    "scan_parameters",
    "true_multipliers",
    "write_scan",
]

#: Parameter sets per call of the objective.
BATCH_SIZE = 256
#: Scans with more batches than this show a progress bar (unless told otherwise).
PROGRESS_MIN_BATCHES = 4


# --------------------------------------------------------------------------- local minima


def find_local_minima(values: np.ndarray) -> list[tuple[int, ...]]:
    """Indices of the strict local minima of a 1-D or 2-D grid function.

    A point is a local minimum if it is an interior grid point (not on an edge), its value is
    finite, and it is strictly lower than every neighbour: 2 in 1-D, 8 in 2-D (any dimension
    works: the 3^d - 1 neighbours). Non-finite neighbours (inf for non-physical sets, NaN)
    count as higher. Returns index tuples in grid (row-major) order.
    """
    v = np.asarray(values, dtype=float)
    if v.ndim < 1:
        raise ValueError("find_local_minima needs a grid of at least one dimension")
    if any(n < 3 for n in v.shape):
        return []
    w = np.where(np.isnan(v), np.inf, v)
    interior = tuple(slice(1, n - 1) for n in v.shape)
    centre = w[interior]
    is_min = np.isfinite(centre)
    for offset in product((-1, 0, 1), repeat=v.ndim):
        if not any(offset):
            continue
        shifted = tuple(slice(1 + o, n - 1 + o) for o, n in zip(offset, v.shape, strict=True))
        is_min &= centre < w[shifted]
    return [tuple(int(i) + 1 for i in idx) for idx in np.argwhere(is_min)]


# --------------------------------------------------------------------------- evaluation


def evaluate_batched(
    objective: Callable[[np.ndarray], np.ndarray],
    theta: np.ndarray,
    *,
    batch_size: int = BATCH_SIZE,
    progress: bool | None = None,
    description: str = "J",
) -> np.ndarray:
    """objective(theta) for a (n_sets, n_free) array, in chunks of `batch_size` sets.

    progress: show a tqdm bar (None: only when there are more than PROGRESS_MIN_BATCHES
    batches).
    """
    theta = np.atleast_2d(np.asarray(theta, dtype=float))
    if batch_size < 1:
        raise ConfigError(f"batch size must be >= 1, got {batch_size}")
    n = theta.shape[0]
    starts = range(0, n, batch_size)
    if progress is None:
        progress = len(starts) > PROGRESS_MIN_BATCHES
    out = np.empty(n)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n, desc=description, unit="set", leave=False)
    try:
        for s in starts:
            chunk = theta[s : s + batch_size]
            out[s : s + chunk.shape[0]] = objective(chunk)
            if bar is not None:
                bar.update(chunk.shape[0])
    finally:
        if bar is not None:
            bar.close()
    return out


def _free_names(problem) -> tuple[str, ...]:
    return tuple(problem.space.names)


def _resolve_name(problem, name_or_index: str | int) -> int:
    names = _free_names(problem)
    if isinstance(name_or_index, (int, np.integer)) and not isinstance(name_or_index, bool):
        i = int(name_or_index)
        if not -len(names) <= i < len(names):
            raise ConfigError(
                f"parameter index {i} out of range: the problem has {len(names)} free "
                f"parameter(s) ({', '.join(names)})"
            )
        return i % len(names)
    if name_or_index not in names:
        raise ConfigError(
            f"'{name_or_index}' is not a free parameter of this problem; its free parameters: "
            f"{', '.join(names)}"
        )
    return names.index(name_or_index)


def _base_point(problem, base: Mapping[str, float] | Sequence[float] | None) -> np.ndarray:
    names = _free_names(problem)
    point = np.ones(len(names))
    if base is None:
        return point
    if isinstance(base, Mapping):
        for key, value in base.items():
            point[_resolve_name(problem, key)] = float(value)
        return point
    arr = np.asarray(base, dtype=float)
    if arr.shape != (len(names),):
        raise ConfigError(
            f"base point must have {len(names)} values ({', '.join(names)}), got shape {arr.shape}"
        )
    return arr.copy()


def _grid_values(values: Sequence[float] | np.ndarray, name: str) -> np.ndarray:
    v = np.asarray(values, dtype=float)
    if v.ndim != 1 or v.size < 1:
        raise ConfigError(f"scan values of {name} must be a non-empty 1-D sequence")
    if not np.all(np.isfinite(v)):
        raise ConfigError(f"scan values of {name} must be finite")
    if v.size > 1 and not (np.all(np.diff(v) > 0) or np.all(np.diff(v) < 0)):
        raise ConfigError(f"scan values of {name} must be strictly monotonic")
    return v


# --------------------------------------------------------------------------- truth, provenance


def true_multipliers(data: xr.Dataset | None, model: Model, names: Sequence[str]) -> dict:
    """The true multipliers of `names` for simulated data, {} otherwise.

    A data set with attribute ``simulated = 1`` carries the model file that made it
    (``model_toml``); the truth of each free parameter is its true physical value over the
    nominal one of `model` (1.0 when both model files agree; the true value itself for a
    parameter free in its own unit). A name whose truth is not one
    number (``EI`` when the true elements differ by different factors) is left out.
    """
    if data is None or int(data.attrs.get("simulated", 0)) != 1:
        return {}
    names = tuple(names)
    text = data.attrs.get("model_toml")
    if text is None:
        return {n: 1.0 for n in names}
    try:
        true_model = parse_model(str(text), source="<dataset model_toml>")
    except ConfigError as exc:
        raise DataError(f"the data set's model_toml is not a valid model file: {exc}") from None
    if true_model.bridge.n_elements != model.bridge.n_elements:
        return {}
    out = {}
    for name in names:
        if in_own_unit(model, name):  # free in its own unit: the true value itself
            ParameterSpace(model, [name])  # a ConfigError for an unknown name
            value = nominal_value(true_model, name)
            if value is not None:
                out[name] = value
            continue
        if name in ("EI", "rhoA", "damping_ratio") or name.startswith(("EI_", "rhoA_")):
            # Bridge parameters: physical values of both models at multiplier 1, elementwise.
            one = np.ones((1, 1))
            nom = ParameterSpace(model, [name]).physical(one)
            tru = ParameterSpace(true_model, [name]).physical(one)
            if name == "damping_ratio":
                a, b = tru.damping_ratio, nom.damping_ratio
            else:
                group = name.split("_")[0]
                a, b = getattr(tru, group)[0], getattr(nom, group)[0]
                if "_" in name:
                    k = int(name.split("_")[1]) - 1
                    a, b = a[k : k + 1], b[k : k + 1]
            if np.all(b != 0):
                ratio = np.asarray(a, dtype=float) / np.asarray(b, dtype=float)
                if np.allclose(ratio, ratio[0], rtol=1e-12):
                    out[name] = float(ratio[0])
        else:
            # A vehicle key, a support spring or a sensor parameter (gain, speed_scale).
            ParameterSpace(model, [name])  # a ConfigError for an unknown name
            nom, tru = nominal_value(model, name), nominal_value(true_model, name)
            if nom and tru is not None:
                out[name] = tru / nom
    return out


def _provenance(problem, data: xr.Dataset | None) -> dict[str, Any]:
    m = problem.measurement
    attrs: dict[str, Any] = {
        "title": "vbi_bayes objective landscape",
        "vbi_bayes_version": __version__,
        "data_source": str(m.source),
        "model_toml": model_to_toml(problem.model),
        "solver": str(problem.solver),
        "highpass_cycles_per_m": float(problem.highpass) if problem.highpass else 0.0,
        "window": json.dumps([float(problem.x[0]), float(problem.x[-1])]),
        "n_grid_points_J": int(problem.x.size),
        "free_parameters": json.dumps(list(_free_names(problem))),
    }
    if data is not None:
        src = data.encoding.get("source")
        if src:
            attrs["data_source"] = str(src)
        for key in ("simulated", "noise_percent", "noise_kind", "noise_seed", "noise_amplitude",
                    "road_seed", "coupling", "title"):  # fmt: skip
            if key in data.attrs:
                value = data.attrs[key]
                value = value.item() if isinstance(value, np.generic) else value
                attrs["data_title" if key == "title" else key] = value
    attrs.setdefault("simulated", 0)
    return attrs


def _record(names: Sequence[str], coords: Sequence[float], J: float) -> dict[str, float]:
    rec = {n: float(c) for n, c in zip(names, coords, strict=True)}
    rec["J"] = float(J)
    return rec


def _finish(
    problem,
    names: Sequence[str],
    grids: Sequence[np.ndarray],
    J: np.ndarray,
    base: np.ndarray,
    data: xr.Dataset | None,
    truth: Mapping[str, float] | None,
    elapsed: float,
) -> xr.Dataset:
    names = tuple(names)
    ds = xr.Dataset(
        {"J": (names, J)},
        coords={n: (n, g) for n, g in zip(names, grids, strict=True)},
    )
    ds["J"].attrs.update({"long_name": "objective J = sum_x (R_1 - R_2)^2", "units": "m^2"})
    for n in names:
        ds[n].attrs.update({"long_name": f"{n} multiplier of the nominal value", "units": "1"})
    attrs = _provenance(problem, data)
    attrs["parameters"] = json.dumps(list(names))
    attrs["base"] = json.dumps(dict(zip(_free_names(problem), map(float, base), strict=True)))
    minima = [
        _record(names, [g[i] for g, i in zip(grids, idx, strict=True)], J[idx])
        for idx in find_local_minima(J)
    ]
    attrs["local_minima"] = json.dumps(minima)
    attrs["n_local_minima"] = len(minima)
    finite = np.isfinite(J)
    if finite.any():
        idx = np.unravel_index(np.argmin(np.where(finite, J, np.inf)), J.shape)
        best = _record(names, [g[i] for g, i in zip(grids, idx, strict=True)], J[idx])
        attrs["minimum"] = json.dumps(best)
        attrs["minimum_J"] = best["J"]
        for n in names:
            attrs[f"minimum_{n}"] = best[n]
    else:
        attrs["minimum"] = json.dumps(None)
    if truth is None:
        truth = true_multipliers(data, problem.model, _free_names(problem))
    for n in names:
        if n in truth:
            attrs[f"truth_{n}"] = float(truth[n])
    attrs["n_evaluations"] = int(J.size)
    attrs["elapsed_s"] = float(elapsed)
    ds.attrs.update(attrs)
    return ds


# --------------------------------------------------------------------------- scans


def scan_1d(
    problem,
    name: str | int,
    values: Sequence[float] | np.ndarray,
    *,
    base: Mapping[str, float] | Sequence[float] | None = None,
    data: xr.Dataset | None = None,
    truth: Mapping[str, float] | None = None,
    batch_size: int = BATCH_SIZE,
    progress: bool | None = None,
) -> xr.Dataset:
    """J along one free parameter of `problem` (an InverseProblem), the others at `base`.

    name: a free parameter's name or its index in the problem's free parameters; values: the
    multipliers; base: values of the other free parameters (a mapping of names, or one value
    per free parameter; default 1.0); data: the data set the problem was built from, for the
    provenance and the truth (when simulated); truth: override the truth, {name: multiplier}.
    """
    i = _resolve_name(problem, name)
    pname = _free_names(problem)[i]
    grid = _grid_values(values, pname)
    point = _base_point(problem, base)
    theta = np.tile(point, (grid.size, 1))
    theta[:, i] = grid
    t0 = time.perf_counter()
    J = evaluate_batched(problem, theta, batch_size=batch_size, progress=progress,
                         description=f"scan {pname}")  # fmt: skip
    return _finish(problem, [pname], [grid], J, point, data, truth, time.perf_counter() - t0)


def scan_2d(
    problem,
    name1: str | int,
    values1: Sequence[float] | np.ndarray,
    name2: str | int,
    values2: Sequence[float] | np.ndarray,
    *,
    base: Mapping[str, float] | Sequence[float] | None = None,
    data: xr.Dataset | None = None,
    truth: Mapping[str, float] | None = None,
    batch_size: int = BATCH_SIZE,
    progress: bool | None = None,
) -> xr.Dataset:
    """J over a grid of two free parameters (J has dims (name1, name2)); see `scan_1d`."""
    i1, i2 = _resolve_name(problem, name1), _resolve_name(problem, name2)
    names = _free_names(problem)
    if i1 == i2:
        raise ConfigError(f"a 2-D scan needs two different parameters, got {names[i1]} twice")
    g1, g2 = _grid_values(values1, names[i1]), _grid_values(values2, names[i2])
    point = _base_point(problem, base)
    a, b = np.meshgrid(g1, g2, indexing="ij")
    theta = np.tile(point, (a.size, 1))
    theta[:, i1] = a.ravel()
    theta[:, i2] = b.ravel()
    t0 = time.perf_counter()
    J = evaluate_batched(problem, theta, batch_size=batch_size, progress=progress,
                         description=f"scan {names[i1]} x {names[i2]}")  # fmt: skip
    return _finish(problem, [names[i1], names[i2]], [g1, g2], J.reshape(a.shape), point, data,
                   truth, time.perf_counter() - t0)  # fmt: skip


def scan_minima(ds: xr.Dataset) -> tuple[list[dict[str, float]], dict[str, float] | None]:
    """(local minima, global minimum) of a scan, as records {name: value, ..., "J": J}."""
    try:
        return json.loads(ds.attrs["local_minima"]), json.loads(ds.attrs["minimum"])
    except (KeyError, TypeError, json.JSONDecodeError) as exc:
        raise DataError(f"not a scan data set (local_minima/minimum attributes: {exc})") from None


def scan_parameters(ds: xr.Dataset) -> list[str]:
    """The scanned parameters' names, in the order of J's dimensions."""
    if "J" not in ds:
        raise DataError("not a scan data set: no variable 'J'")
    return [str(d) for d in ds["J"].dims]


# --------------------------------------------------------------------------- files


def write_scan(ds: xr.Dataset, path: str | PathLike[str]) -> Path:
    """Write a scan to NetCDF-4 (h5netcdf) atomically (`io.atomic_path`). Returns the path."""
    with atomic_path(path) as tmp:
        ds.to_netcdf(tmp, engine=NETCDF_ENGINE)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
    return Path(path)


def read_scan(path: str | PathLike[str]) -> xr.Dataset:
    """Read a scan written by `write_scan` into memory."""
    p = Path(path)
    if not p.is_file():
        raise DataError(f"{p}: scan file not found")
    try:
        ds = xr.load_dataset(p, engine=NETCDF_ENGINE)
    except Exception as exc:  # h5py/xarray raise OSError, ValueError, KeyError, ...
        raise DataError(f"{p}: not a readable NetCDF scan: {type(exc).__name__}: {exc}") from None
    if "J" not in ds:
        raise DataError(f"{p}: not a scan file (no variable 'J')")
    ds.encoding.setdefault("source", str(p))
    return ds
