"""The study's results on disk: one part file per replicate, merged into ``STUDY.nc``.

Each finished replicate is written at once, atomically, as ``STUDY.nc.parts/<name>.json``
(JSON keeps every float exactly); ``design.json`` beside them records what the parts were
computed with, so that a rerun of the same command skips the replicates that are done and a
changed setting is refused. ``STUDY.nc`` is rebuilt from the parts of the requested levels and
replicates (missing ones are NaN with ``done = 0``): a study may grow by a rerun with more
levels or replicates, and the merged file does not depend on the order in which replicates
finished.

The parts are packed into ``STUDY.nc`` too (variable ``part_json``, the design in the root
attributes), so the file alone is the study: a rerun whose parts folder is gone unpacks them
from the file and resumes. The folder is a working copy; only the file needs keeping.

STUDY.nc (NetCDF via xarray): dims level (percent), replicate, parameter, likelihood,
quantile; root attribute ``vbi_bayes_kind = "noise_study"`` marks it for ``vbi-bayes report``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import xarray as xr

from vbi_bayes.config import model_to_dict, parse_model
from vbi_bayes.errors import ConfigError, DataError
from vbi_bayes.io import atomic_path
from vbi_bayes.study.defaults import part_failed
from vbi_bayes.study.design import OPTIONAL_SETTINGS, QUANTILES, StudyDesign, replicate_seeds
from vbi_bayes.study.replicate import RANK_KEYS, SUMMARY_KEYS, replicate_name
from vbi_bayes.version import __version__

__all__ = ["STUDY_KIND", "PartStore", "is_study_file", "merge_parts", "read_study", "write_study"]

STUDY_KIND = "noise_study"
DESIGN_FILE = "design.json"


class PartStore:
    """The folder of per-replicate results of one study output file."""

    def __init__(self, output: str | os.PathLike[str], design: StudyDesign) -> None:
        output = Path(output)
        self.folder = output.with_name(output.name + ".parts")
        self.design = design
        if not output.parent.is_dir():
            raise ConfigError(f"study -o: output folder '{output.parent}' does not exist")
        self.created = not self.folder.exists()
        self.folder.mkdir(exist_ok=True)
        if self.created and output.exists() and is_study_file(output):
            self._unpack(output)
        fingerprint = design.fingerprint()
        design_file = self.folder / DESIGN_FILE
        if design_file.exists():
            try:
                saved = json.loads(design_file.read_text())
            except ValueError as exc:
                raise DataError(f"{design_file}: not a study design file ({exc})") from None
            # A setting kept only when not at its default (data_overrides, truth) is absent
            # from the current fingerprint at the default: compare it too.
            optional = {k: None for k in OPTIONAL_SETTINGS if k in saved and k not in fingerprint}
            for key, value in {**fingerprint, **optional}.items():
                if not _same_setting(key, saved.get(key), value):
                    raise ConfigError(
                        f"{self.folder}: the done replicates were computed with {key} = "
                        f"{json.dumps(saved.get(key))[:80]}, not "
                        f"{json.dumps(value)[:80] if key in fingerprint else 'its default'}: "
                        "restore the setting, or choose another output file"
                    )
        else:
            self._write_json(design_file, fingerprint)

    def discard_if_unused(self) -> bool:
        """Remove the folder again if this run created it and stored nothing in it (a study
        that failed before its first replicate leaves nothing behind). True if removed."""
        if not self.created or any(self.folder.glob("L*.json")):
            return False
        (self.folder / DESIGN_FILE).unlink(missing_ok=True)
        try:
            self.folder.rmdir()
        except OSError:  # something else is in it: leave it
            return False
        return True

    def path(self, level: float, replicate: int) -> Path:
        return self.folder / f"{replicate_name(level, replicate)}.json"

    def is_done(self, level: float, replicate: int) -> bool:
        return self.path(level, replicate).exists()

    def is_failed(self, level: float, replicate: int) -> bool:
        """Whether a done replicate has a posterior that failed (`defaults.part_failed`)."""
        return self.is_done(level, replicate) and part_failed(self.read(level, replicate))

    def write(self, result: dict[str, Any]) -> Path:
        """Store one replicate's result (atomically: a killed run leaves no half file)."""
        path = self.path(result["level"], result["replicate"])
        self._write_json(path, result)
        return path

    def read(self, level: float, replicate: int) -> dict[str, Any]:
        path = self.path(level, replicate)
        try:
            return json.loads(path.read_text())
        except ValueError as exc:
            raise DataError(f"{path}: not a replicate result ({exc})") from None

    def _unpack(self, output: Path) -> None:
        """Restore the parts folder from the parts packed into the study file `output`."""
        ds = read_study(output)
        if "part_json" not in ds or "design" not in ds.attrs:
            return  # a file written before the parts were packed: nothing to restore
        design = {**json.loads(ds.attrs["design"]), "model_toml": ds.attrs["model_toml"]}
        self._write_json(self.folder / DESIGN_FILE, design)
        for text in ds["part_json"].values.ravel():
            if text:
                self.write(json.loads(str(text)))

    @staticmethod
    def _write_json(path: Path, obj: Any) -> None:
        with atomic_path(path) as tmp:
            tmp.write_text(json.dumps(obj, indent=1, sort_keys=True))


def _same_setting(key: str, saved: Any, value: Any) -> bool:
    """Whether a stored design setting equals the current one. Models compare as the models
    they parse to, not as TOML text: a key added to the model files later, with a default
    that leaves the model as it was, does not make the done replicates stale."""
    if key == "model_toml" and isinstance(saved, str) and isinstance(value, str):
        try:
            return model_to_dict(parse_model(saved)) == model_to_dict(parse_model(value))
        except (ConfigError, DataError, ValueError):  # an unreadable stored model differs
            return False
    return saved == value


def merge_parts(store: PartStore) -> xr.Dataset:
    """The study dataset of every (level, replicate) of the design; undone ones are NaN."""
    d = store.design
    levels = sorted(d.levels)
    L, R, P, K, Q = len(levels), d.replicates, len(d.free), len(d.likelihoods), len(QUANTILES)
    nan = np.nan

    def full(*shape: int, fill: float = nan) -> np.ndarray:
        return np.full(shape, fill)

    done = np.zeros((L, R), dtype=np.int8)
    seeds = {k: np.zeros((L, R), dtype=np.int64) for k in ("road", "noise", "sampler")}
    amplitude, rep_wall = full(L, R), full(L, R)
    point = {k: full(L, R) for k in ("objective", "evaluations", "converged", "wall_s")}
    point_est = full(L, R, P)
    post = {k: full(L, R, K, P) for k in SUMMARY_KEYS + RANK_KEYS}
    rank_draws = np.zeros((L, R, K), dtype=np.int64)
    truth = full(L, R, P)
    quant = full(L, R, K, P, Q)
    post_eval, post_wall, adequate = full(L, R, K), full(L, R, K), full(L, R, K)
    verdict = np.full((L, R, K), "", dtype=object)
    part_json = np.full((L, R), "", dtype=object)
    for i, level in enumerate(levels):
        for r in range(R):
            s = replicate_seeds(d.seed, level, r)
            for k in seeds:
                seeds[k][i, r] = getattr(s, k)
            truth[i, r] = d.true_parameters(level, r)  # known before the replicate is run
            if not store.is_done(level, r):
                continue
            res = store.read(level, r)
            part_json[i, r] = json.dumps(res, sort_keys=True)
            done[i, r] = 1
            amplitude[i, r], rep_wall[i, r] = res["noise_amplitude"], res["wall_s"]
            point_est[i, r] = res["point"]["estimate"]
            for k in point:
                point[k][i, r] = res["point"][k]
            for j, lik in enumerate(d.likelihoods):
                summary = res["posterior"][lik]
                for k in SUMMARY_KEYS:
                    post[k][i, r, j] = summary[k]
                for k in RANK_KEYS:  # parts written before the ranks were kept: NaN
                    post[k][i, r, j] = summary.get(k, nan)
                rank_draws[i, r, j] = summary.get("rank_draws", 0)
                quant[i, r, j] = summary["quantiles"]
                post_eval[i, r, j], post_wall[i, r, j] = summary["evaluations"], summary["wall_s"]
                verdict[i, r, j] = summary["verdict"]
                # Parts written before the model checks entered the study have none.
                adequate[i, r, j] = summary.get("model_adequate", nan)
    lr, lrk, lrkp = ("level", "replicate"), ("level", "replicate", "likelihood"), (
        "level", "replicate", "likelihood", "parameter")  # fmt: skip
    data = {
        "done": (lr, done, {"long_name": "replicate finished (1) or not yet (0)"}),
        "road_seed": (lr, seeds["road"], {}),
        "noise_seed": (lr, seeds["noise"], {}),
        "sampler_seed": (lr, seeds["sampler"], {"long_name": "seed of the fit and the sampler"}),
        "noise_amplitude": (lr, amplitude, {"units": "m/s^2"}),
        "replicate_wall_s": (lr, rep_wall, {"units": "s"}),
        "truth": (
            (*lr, "parameter"),
            truth,
            {"long_name": "true parameter set (multiplier, or own unit)", "drawn_from": d.truth},
        ),
        "point_estimate": (
            (*lr, "parameter"),
            point_est,
            {"long_name": "minimum of J (the paper's estimate)"},
        ),
        "point_objective": (lr, point["objective"], {"units": "m^2"}),
        "point_evaluations": (lr, point["evaluations"], {}),
        "point_converged": (lr, point["converged"], {}),
        "point_wall_s": (lr, point["wall_s"], {"units": "s"}),
        "posterior_quantile": ((*lrkp, "quantile"), quant, {}),
        "verdict": (lrk, verdict.astype(str), {}),
        "posterior_evaluations": (lrk, post_eval, {}),
        "posterior_wall_s": (lrk, post_wall, {"units": "s"}),
        "model_adequate": (
            lrk,
            adequate,
            {"long_name": "the model checks' verdict: 1 adequate, 0 misfit, NaN not checked"},
        ),
        "part_json": (lr, part_json.astype(str), {"long_name": "the replicate's part file"}),
    }
    for k in SUMMARY_KEYS + RANK_KEYS:
        data[f"posterior_{k}"] = (lrkp, post[k], {})
    data["posterior_truth_cdf"][2]["long_name"] = "posterior mass below the truth"
    data["posterior_rank"][2]["long_name"] = "thinned posterior draws below the truth (0..L)"
    data["posterior_rank_draws"] = (lrk, rank_draws, {"long_name": "L of the rank (0: none)"})
    ds = xr.Dataset(
        {name: xr.Variable(dims, values, attrs) for name, (dims, values, attrs) in data.items()},
        coords={
            "level": ("level", np.array(levels), {"units": "%", "long_name": "noise level"}),
            "replicate": np.arange(R),
            "parameter": list(d.free),
            "likelihood": list(d.likelihoods),
            "quantile": list(QUANTILES),
        },
    )
    fp = d.fingerprint()
    ds.attrs = {
        "vbi_bayes_kind": STUDY_KIND,
        "vbi_bayes_version": __version__,
        "model_toml": fp.pop("model_toml"),
        "design": json.dumps(fp, sort_keys=True),
        "sampler": d.sampler,
        "noise_kind": d.noise_kind,
        "truth": d.truth,
        "seed": d.seed,
        "seed_rule": "SeedSequence(seed, spawn_key=(round(level / 1e-6 %), replicate))"
        ".generate_state(3) >> 1 -> road, noise, sampler seeds",
        "replicates_done": int(done.sum()),
    }
    return ds


def write_study(ds: xr.Dataset, path: str | os.PathLike[str]) -> Path:
    """Write the study dataset atomically (NetCDF-4 via h5netcdf)."""
    path = Path(path)
    with atomic_path(path) as tmp:
        ds.to_netcdf(tmp, engine="h5netcdf")
    return path


def is_study_file(path: str | os.PathLike[str]) -> bool:
    """True if `path` is a study file (any other file, readable or not, is not)."""
    try:
        with h5py.File(path, "r") as f:
            kind = f.attrs.get("vbi_bayes_kind")
    except (OSError, ValueError):
        return False
    if isinstance(kind, bytes):
        kind = kind.decode()
    return kind == STUDY_KIND


def read_study(path: str | os.PathLike[str]) -> xr.Dataset:
    """Load a study file into memory (DataError if it is not one)."""
    if not is_study_file(path):
        raise DataError(f"{path}: not a study file (written by 'vbi-bayes study')")
    with xr.open_dataset(path, engine="h5netcdf") as ds:
        return ds.load()
