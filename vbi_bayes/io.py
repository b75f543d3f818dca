"""Reading and writing datasets, and the checks every measurement passes.

A dataset is an :class:`xarray.Dataset` stored as NetCDF-4 (HDF5, written with h5netcdf). The
schema of a simulated dataset is in the README; what *any* measurement must hold (a simulated
file or, later, an imported CSV) is checked by :func:`validate_measurement`:

- a 1-D coordinate ``time`` (s), finite, strictly increasing and uniformly spaced;
- a variable ``acceleration`` with dims ``(time, channel)`` and a ``channel`` coordinate of
  unique names, holding finite numbers of at most `MAX_ABS_ACCELERATION` (1e6 m/s^2) in size.

A CSV measurement (`read_csv_measurement`) is checked cell by cell as well: every value finite
and plausible (`MAX_ABS_ACCELERATION`, `MAX_ABS_TIME`, `MAX_ABS_POSITION`, `MAX_SPEED`), with
the line and column of the first that is not; a UTF-8 byte-order mark is accepted.

Every problem is one :class:`~vbi_bayes.errors.DataError` line ``<source>: <problem>``. Every
write is atomic: the file is written to a temporary file in the same folder and renamed over
the target, so a failure never leaves a half-written file behind.
"""

from __future__ import annotations

import csv
import errno
import os
from collections.abc import Sequence
from os import PathLike
from pathlib import Path

import numpy as np
import xarray as xr

from vbi_bayes.config import Model, parse_model
from vbi_bayes.errors import ConfigError, DataError
from vbi_bayes.outputs import (
    atomic_path,
    check_output_file,
    check_output_folder,
    input_file,
)

__all__ = [
    "NETCDF_ENGINE",
    "TIME_UNIFORMITY_RTOL",
    "atomic_path",
    "check_output_file",
    "check_output_folder",
    "dataset_direction",
    "dataset_lane",
    "dataset_model",
    "dataset_source",
    "is_lane",
    "read_dataset",
    "validate_measurement",
    "write_dataset",
]

NETCDF_ENGINE = "h5netcdf"
#: Largest deviation of a time step from the median step, relative to it, for a uniform grid.
TIME_UNIFORMITY_RTOL = 1e-6

_HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"


def _one_line(text: object) -> str:
    """The first line of a message, stripped (error messages stay on one line)."""
    lines = [s.strip() for s in str(text).strip().splitlines() if s.strip()]
    return lines[0] if lines else ""


# --------------------------------------------------------------------------- writing


def write_dataset(ds: xr.Dataset, path: str | PathLike[str]) -> Path:
    """Write ``ds`` to ``path`` as NetCDF-4 (h5netcdf), atomically. Returns the path.

    An OSError (folder missing, no permission, disk full) propagates as it is; any other
    failure to serialise the dataset becomes a DataError. Either way nothing is left at
    ``path`` that was not there before.
    """
    target = Path(path)
    with atomic_path(target) as tmp:
        try:
            ds.to_netcdf(tmp, engine=NETCDF_ENGINE)
        except OSError:
            raise
        except Exception as exc:
            raise DataError(
                f"{target}: cannot write the dataset: {type(exc).__name__}: {_one_line(exc)}"
            ) from exc
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
    return target


# --------------------------------------------------------------------------- reading


def read_dataset(path: str | PathLike[str]) -> xr.Dataset:
    """Read a dataset file into memory (the file is closed again) and validate it.

    Raises DataError, naming the file, if it is missing, not a NetCDF file, or fails
    :func:`validate_measurement`.
    """
    p = input_file(path)
    try:
        with open(p, "rb") as fh:
            head = fh.read(8)
    except OSError as exc:
        raise DataError(f"{p}: cannot read dataset file: {exc.strerror or exc}") from None
    if head[:3] == b"CDF":
        engine = "scipy"  # NetCDF-3 classic, which h5netcdf does not read
    elif head == _HDF5_MAGIC:
        engine = NETCDF_ENGINE
    else:
        raise DataError(f"{p}: not a NetCDF file (no NetCDF/HDF5 signature)")
    try:
        ds = xr.load_dataset(p, engine=engine)
    except Exception as exc:  # h5py/xarray raise OSError, ValueError, KeyError, ...
        raise DataError(
            f"{p}: not a readable NetCDF dataset: {type(exc).__name__}: {_one_line(exc)}"
        ) from None
    ds.encoding.setdefault("source", str(p))
    return validate_measurement(ds, source=str(p))


def dataset_source(ds: xr.Dataset, default: str = "<dataset>") -> str:
    """The file a dataset was read from, for messages (``default`` if it was not read)."""
    return str(ds.encoding.get("source", default))


def validate_measurement(ds: xr.Dataset, source: str | None = None) -> xr.Dataset:
    """Check that ``ds`` holds a usable measurement; return it unchanged.

    Required: coordinate ``time`` (1-D, numeric, >= 2 samples, finite, strictly increasing,
    uniform within TIME_UNIFORMITY_RTOL of the median step), variable ``acceleration`` with
    dims (time, channel), a ``channel`` coordinate of unique names, only finite values.
    ``source`` names the data in messages (default: the file it was read from).
    """
    if not isinstance(ds, xr.Dataset):
        raise DataError(
            f"{source or '<data>'}: expected an xarray Dataset, got {type(ds).__name__}"
        )
    src = source if source is not None else dataset_source(ds)

    def fail(problem: str) -> DataError:
        return DataError(f"{src}: {problem}")

    if "acceleration" not in ds.data_vars:
        present = ", ".join(map(str, ds.data_vars)) or "none"
        raise fail(f"missing variable 'acceleration' (variables present: {present})")
    if "time" not in ds.coords:
        raise fail("missing coordinate 'time' (s)")
    acc = ds["acceleration"]
    if acc.dims != ("time", "channel"):
        raise fail(f"variable 'acceleration' has dims {acc.dims}, expected ('time', 'channel')")
    if "channel" not in ds.coords:
        raise fail("missing coordinate 'channel' (the names of the acceleration channels)")
    names = [str(c) for c in ds["channel"].values]
    dupes = sorted({c for c in names if names.count(c) > 1})
    if dupes:
        raise fail(f"coordinate 'channel' repeats the name(s) {', '.join(map(repr, dupes))}")

    time = ds["time"]
    if time.ndim != 1:
        raise fail(f"coordinate 'time' must be 1-D, has dims {time.dims}")
    if not np.issubdtype(time.dtype, np.number) or np.issubdtype(time.dtype, np.complexfloating):
        raise fail(f"coordinate 'time' must hold real numbers (s), has dtype {time.dtype}")
    t = np.asarray(time.values, dtype=float)
    if t.size < 2:
        raise fail(f"coordinate 'time' has {t.size} sample(s), need at least 2")
    bad = ~np.isfinite(t)
    if bad.any():
        k = int(np.argmax(bad))
        raise fail(
            f"coordinate 'time' holds {int(bad.sum())} non-finite value(s), first at index {k}"
        )
    step = np.diff(t)
    if (step <= 0).any():
        k = int(np.argmax(step <= 0))
        raise fail(
            f"coordinate 'time' is not strictly increasing: t[{k + 1}] = {float(t[k + 1])!r} s "
            f"after t[{k}] = {float(t[k])!r} s"
        )
    dt = float(np.median(step))
    dev = np.abs(step - dt)
    k = int(np.argmax(dev))
    if dev[k] > TIME_UNIFORMITY_RTOL * dt:
        raise fail(
            f"coordinate 'time' is not uniformly spaced: step {k} (t = {t[k]:.6g} s) is "
            f"{step[k]:.6g} s, the median step is {dt:.6g} s"
        )

    if not np.issubdtype(acc.dtype, np.number) or np.issubdtype(acc.dtype, np.complexfloating):
        raise fail(f"variable 'acceleration' must hold real numbers, has dtype {acc.dtype}")
    a = np.asarray(acc.values, dtype=float)
    bad = ~np.isfinite(a)
    if bad.any():
        k, j = np.unravel_index(int(np.argmax(bad)), a.shape)
        kind = "NaN" if np.isnan(a[k, j]) else f"{float(a[k, j])!r}"
        raise fail(
            f"variable 'acceleration' holds {int(bad.sum())} non-finite value(s), first "
            f"{kind} at time {t[k]:.6g} s (index {k}), channel {names[j]!r}"
        )
    big = np.abs(a) > MAX_ABS_ACCELERATION
    if big.any():
        k, j = np.unravel_index(int(np.argmax(big)), a.shape)
        raise fail(
            f"variable 'acceleration' holds {int(big.sum())} value(s) beyond "
            f"{MAX_ABS_ACCELERATION:g} m/s^2 in size (no accelerometer reports more), first "
            f"{float(a[k, j]):g} at time {t[k]:.6g} s (index {k}), channel {names[j]!r}"
        )
    return ds


def _integer_attr(ds, key: str, default: int, valid, rule: str, source: str | None) -> int:
    """The attribute ``key`` (``default`` when absent) as an int; DataError unless
    ``valid(value)``, saying ``rule``."""
    value = ds.attrs.get(key, default)
    if isinstance(value, np.ndarray) and value.size == 1:  # as a NetCDF file may give it
        value = value.item()
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or not valid(value):
        src = source if source is not None else dataset_source(ds)
        raise DataError(f"{src}: attribute '{key}' must be {rule}, got {value!r}")
    return int(value)


def is_lane(value: object) -> bool:
    """A lane number: an integer >= 1 (a dataset's ``lane`` attribute, a campaign pass's
    ``lane``)."""
    return isinstance(value, int | np.integer) and not isinstance(value, bool) and value >= 1


def dataset_lane(ds: xr.Dataset, source: str | None = None) -> int:
    """The lane a dataset's pass drove in (its ``lane`` attribute; 1 when it has none)."""
    return _integer_attr(ds, "lane", 1, is_lane, "an integer >= 1", source)


def dataset_direction(ds: xr.Dataset, source: str | None = None) -> int:
    """The way a dataset's pass went: 1 towards +x, -1 towards -x (its ``direction``
    attribute; 1 when it has none)."""
    return _integer_attr(ds, "direction", 1, lambda v: v in (1, -1), "1 or -1", source)


def dataset_model(ds: xr.Dataset, source: str | None = None) -> Model:
    """The model a simulated dataset was made with (its ``model_toml`` attribute)."""
    src = source if source is not None else dataset_source(ds)
    text = ds.attrs.get("model_toml")
    if text is None:
        raise DataError(
            f"{src}: no 'model_toml' attribute (not a dataset written by vbi-bayes simulate)"
        )
    if not isinstance(text, str):
        raise DataError(f"{src}: attribute 'model_toml' must be text, got {type(text).__name__}")
    try:
        return parse_model(text, source=f"{src} [model_toml]")
    except ConfigError as exc:
        raise DataError(_one_line(exc)) from None


#: Optional constant columns of a CSV measurement.
CSV_CONSTANT_COLUMNS = ("speed", "x0")
#: Optional column of the front axle's position (m) at every sample: a varying speed.
CSV_POSITION_COLUMN = "x_front"


def _csv_table(path: str | PathLike[str], channels: Sequence[str]) -> tuple[list[str], np.ndarray]:
    """The header and the numbers of a CSV measurement; every defect is a DataError that names
    the file, the line and the column."""
    src = str(path)
    try:
        # utf-8-sig: a byte-order mark (as spreadsheet programs write) is not part of the header
        with open(path, encoding="utf-8-sig", newline="") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        if isinstance(exc, OSError) and exc.errno == errno.ELOOP:
            raise DataError(f"{src}: CSV file is a loop of symbolic links") from None
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else _one_line(exc)
        raise DataError(f"{src}: cannot read CSV ({reason})") from None
    numbered = [(i, row) for i, row in enumerate(rows, start=1) if any(c.strip() for c in row)]
    if not numbered:
        raise DataError(f"{src}: empty CSV (expected a header row: time, {', '.join(channels)})")
    header_line, header = numbered[0]
    cols = [c.strip() for c in header]
    allowed = ["time", *channels, *CSV_CONSTANT_COLUMNS, CSV_POSITION_COLUMN]
    for c in cols:
        if cols.count(c) > 1:
            raise DataError(f"{src}: line {header_line}: column {c!r} appears more than once")
        if c not in allowed:
            raise DataError(
                f"{src}: line {header_line}: unknown column {c!r} (valid: {', '.join(allowed)})"
            )
    missing = [c for c in ["time", *channels] if c not in cols]
    if missing:
        raise DataError(
            f"{src}: missing column(s) {', '.join(missing)} (header: {', '.join(cols)})"
        )
    data = numbered[1:]
    if len(data) < 2:
        raise DataError(f"{src}: {len(data)} data row(s), need at least 2")
    for line, row in data:
        if len(row) != len(cols):
            raise DataError(
                f"{src}: line {line}: {len(row)} values, the header has {len(cols)} columns"
            )
    try:
        table = np.array([row for _, row in data], dtype=float)
    except ValueError:  # find the first cell that is not a number, to name it
        for line, row in data:
            for c, cell in enumerate(row):
                try:
                    float(cell)
                except ValueError:
                    raise DataError(
                        f"{src}: line {line}, column {cols[c]!r}: not a number: {cell.strip()!r}"
                    ) from None
        raise DataError(f"{src}: cannot read the table as numbers") from None
    _check_plausible(src, cols, table, [line for line, _ in data], channels)
    return cols, table


#: What a measurement can hold (`read_csv_measurement` refuses anything beyond, naming the line
#: and column): an acceleration of at most 1e6 m/s^2 in size (about 1e5 g, the range of the
#: largest shock accelerometers: no accelerometer reports more, and a vehicle's vibration is
#: a few g; more is a unit, export or logger fault); a time of at most 1e10 s in size (Unix
#: time stamps fit); a position (x0, x_front) of at most 1e7 m (10 000 km); a speed of at most
#: 1e3 m/s (3600 km/h: no road vehicle). NaN and inf are no measurement either.
MAX_ABS_ACCELERATION = 1e6
MAX_ABS_TIME = 1e10
MAX_ABS_POSITION = 1e7
MAX_SPEED = 1e3


def _limit(column: str, channels: Sequence[str]) -> tuple[float, str]:
    """The largest plausible size of a column's values, and its rule in words."""
    if column in channels:
        return MAX_ABS_ACCELERATION, f"{MAX_ABS_ACCELERATION:g} m/s^2 (1e5 g: the range of the "\
            "largest shock accelerometers)"  # fmt: skip
    if column == "time":
        return MAX_ABS_TIME, f"{MAX_ABS_TIME:g} s"
    if column == "speed":
        return MAX_SPEED, f"{MAX_SPEED:g} m/s (no road vehicle is faster)"
    return MAX_ABS_POSITION, f"{MAX_ABS_POSITION:g} m"


def _check_plausible(src: str, cols: Sequence[str], table: np.ndarray, lines: Sequence[int],
                     channels: Sequence[str]) -> None:  # fmt: skip
    """Refuse a value that cannot be a measurement, naming its line and column: the first
    non-finite value, else the first beyond its column's limit (`MAX_ABS_ACCELERATION` ...)."""
    bad = ~np.isfinite(table)
    if bad.any():
        k, c = np.unravel_index(int(np.argmax(bad)), table.shape)
        kind = "NaN" if np.isnan(table[k, c]) else f"{float(table[k, c])!r}"
        raise DataError(
            f"{src}: column {cols[c]!r} holds {int(bad[:, c].sum())} non-finite value(s), first "
            f"{kind} at line {lines[k]}: NaN and inf cannot be a measurement"
        )
    limits = np.array([_limit(c, channels)[0] for c in cols])
    beyond = np.abs(table) > limits
    if beyond.any():
        k, c = np.unravel_index(int(np.argmax(beyond)), table.shape)
        raise DataError(
            f"{src}: line {lines[k]}, column {cols[c]!r}: {float(table[k, c]):g} cannot be a "
            f"measurement: beyond {_limit(cols[c], channels)[1]} in size"
        )


def read_csv_measurement(
    path: str | PathLike[str],
    channels: Sequence[str],
    speed: float | None = None,
    x0: float | None = None,
    direction: int | None = None,
) -> xr.Dataset:
    """A measured data set from a CSV table: a header row, then one row per sample.

    Columns: ``time`` (s), one column per acceleration channel (m/s^2, names as the model's
    vehicle DOFs, e.g. z_s1, z_s2, z_u1, z_u2), and optionally ``speed`` (m/s) and ``x0``
    (m, front axle position at t = 0), constant columns; the options override them. Or, for a
    varying speed, ``x_front`` (m): the front axle's position at every sample (it must
    increase, or decrease for a vehicle going towards -x; then neither speed nor x0 may be
    given). direction: 1 (default) or -1, the way a constant-speed record went (an x_front
    column says it itself). A duplicate or unknown column, a
    ragged row or a cell that is not a number is a DataError naming the line. The result
    passes `validate_measurement` and has the dataset schema's ``acceleration`` (and
    ``x_front`` when given).
    """
    src = str(path)
    cols, table = _csv_table(path, channels)
    flags = {n for n, v in (("speed", speed), ("x0", x0)) if v is not None}  # for messages
    x_front = None
    if CSV_POSITION_COLUMN in cols:
        clash = [c for c in CSV_CONSTANT_COLUMNS if c in cols] + [
            f"--{n}" for n, v in (("speed", speed), ("x0", x0)) if v is not None
        ]
        if clash:
            raise DataError(f"{src}: column 'x_front' gives the travel; drop {', '.join(clash)}")
        x_front = table[:, cols.index(CSV_POSITION_COLUMN)]
        way = 1 if x_front[-1] > x_front[0] else -1  # towards +x or -x
        if direction is not None and direction != way:
            raise DataError(f"{src}: column 'x_front' runs towards {'+' if way > 0 else '-'}x; "
                            f"drop --direction {direction}")  # fmt: skip
        direction = way
        if not np.all(way * np.diff(x_front) > 0):
            k = int(np.argmax(way * np.diff(x_front) <= 0)) + 1
            raise DataError(
                f"{src}: column 'x_front' must increase or decrease throughout (the vehicle "
                f"moves forwards); row {k + 1} of the data: {x_front[k]!r} after "
                f"{x_front[k - 1]!r}"
            )
        duration = table[-1, cols.index("time")] - table[0, cols.index("time")]
        speed = float(abs(x_front[-1] - x_front[0]) / duration) if duration > 0 else None
        x0 = float(x_front[0])

    def constant(name: str, given: float | None) -> float:
        if given is not None:
            value = float(given)
        elif name in cols:
            values = table[:, cols.index(name)]
            if not np.all(values == values[0]):
                raise DataError(f"{src}: column '{name}' must be constant (constant speed)")
            value = float(values[0])
        else:
            raise DataError(f"{src}: no '{name}' column: give --{name}")
        column = CSV_POSITION_COLUMN if x_front is not None else name
        where = f"--{name} {value!r}" if name in flags else f"{src}: column {column!r}"
        if not np.isfinite(value) or (name == "speed" and value <= 0):
            raise DataError(
                f"{where}: {name} must be finite{' and > 0' if name == 'speed' else ''}, "
                f"got {value!r}"
            )
        limit, rule = _limit(name, ())
        if abs(value) > limit:
            raise DataError(f"{where}: {value:g} cannot be a measurement: beyond {rule} in size")
        return value

    ds = xr.Dataset(
        {"acceleration": (("time", "channel"), table[:, [cols.index(c) for c in channels]])},
        coords={"time": table[:, cols.index("time")], "channel": list(channels)},
    )
    ds["acceleration"].attrs["units"] = "m/s^2"
    if x_front is not None:  # speed and x0 are then its mean speed and start
        ds["x_front"] = ("time", x_front)
        ds["x_front"].attrs["units"] = "m"
    ds.attrs.update(
        {"speed": constant("speed", speed), "x0": constant("x0", x0), "source_csv": src,
         "simulated": 0, "direction": 1 if direction is None else direction}
    )  # fmt: skip
    validate_measurement(ds, src)
    ds.attrs["dt"] = float(np.median(np.diff(ds["time"].values)))
    return ds
