"""The Python API in five calls, as ``import vbi_bayes as vb`` offers them.

    model = vb.load_model("paper2021", ["measurement.noise_percent=0.01"])
    data = vb.simulate(model, output="data.nc")          # an xarray Dataset
    data = vb.read_dataset("data.nc")                   # or a measured one
    tree = vb.sample(data, free=["EI", "rhoA"], nwalkers=16, output="posterior.nc")
    vb.report("posterior.nc", "report")                 # index.html and the figures

Each is a thin layer over the modules the command line uses (`vbi_bayes.config`,
`vbi_bayes.simulation`, `vbi_bayes.io`, `vbi_bayes.posterior.build`,
`vbi_bayes.reporting.posterior_report`); every user error is a `vbi_bayes.errors.VBIError`.
They are plain functions, and the modules they call have other names, so that importing one
of those modules never replaces ``vb.simulate`` or ``vb.report`` by a module.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

if TYPE_CHECKING:  # the heavy imports wait until a function is called
    import xarray as xr

    from vbi_bayes.config import Model
    from vbi_bayes.posterior.sampling import SamplerSettings
    from vbi_bayes.posterior.settings import InferenceSettings

__all__ = ["load_model", "read_dataset", "report", "sample", "simulate"]

PathLike = str | os.PathLike[str]


def load_model(path_or_preset: PathLike, overrides: Sequence[str] = ()) -> Model:
    """Load a validated model: a ``.toml`` path or a preset name (``"paper2021"``).

    ``overrides``: ``SECTION.KEY=VALUE`` strings, applied to the model before it is validated.
    """
    from vbi_bayes.config import load_model as load

    return load(path_or_preset, overrides)


def _model(model: Model | PathLike) -> Model:
    from vbi_bayes.config import Model

    return model if isinstance(model, Model) else load_model(model)


def simulate(
    model: Model | PathLike = "paper2021",
    *,
    noise_percent: float | None = None,
    seed: int | None = None,
    output: PathLike | None = None,
) -> xr.Dataset:
    """Simulate a crossing and return its dataset (the schema of ``vbi-bayes simulate``).

    ``noise_percent`` and ``seed`` replace the model's ``[measurement]`` values; ``output``
    also writes the dataset (NetCDF, atomically; its folder must exist).
    """
    from vbi_bayes.io import check_output_file, write_dataset
    from vbi_bayes.simulation import simulate as run

    model = _model(model)
    if output is not None:
        check_output_file(output, "dataset")
    changes: dict[str, Any] = {"noise_percent": noise_percent, "seed": seed}
    measurement = dataclasses.replace(
        model.measurement, **{k: v for k, v in changes.items() if v is not None}
    )
    model = dataclasses.replace(model, measurement=measurement)
    ds = run(model).to_dataset()
    if output is not None:
        write_dataset(ds, output)
        ds.encoding["source"] = str(output)
    return ds


def read_dataset(path: PathLike) -> xr.Dataset:
    """Read and validate a dataset file (``vbi-bayes simulate`` or ``import-csv``)."""
    from vbi_bayes.io import read_dataset as read

    return read(path)


def inference_settings(
    model: Model,
    *,
    free: Sequence[str] | str | None = None,
    priors: Mapping[str, Any] | None = None,
    likelihood: str | None = None,
    sigma: float | str | None = None,
    init: str | None = None,
    highpass: float | None = None,
    noise_model: str | None = None,
    noise_hyper: str | None = None,
    body_equation: str | None = None,
    cross_pass: bool | None = None,
    discrepancy: str | None = None,
    population: Sequence[str] | str | None = None,
) -> InferenceSettings:
    """Return the model's ``[inference]`` settings with the given ones replacing them, validated."""
    from vbi_bayes.errors import ConfigError
    from vbi_bayes.posterior.settings import InferenceSettings

    settings = InferenceSettings.from_model(model)
    if free is not None:
        names = free.split(",") if isinstance(free, str) else list(free)
        settings.free = tuple(str(n).strip() for n in names if str(n).strip())
        if not settings.free:
            raise ConfigError("free: no parameter names given (e.g. free = ['EI', 'rhoA'])")
    for key, value in (("likelihood", likelihood), ("sigma", sigma), ("init", init),
                       ("highpass", highpass), ("noise_model", noise_model),
                       ("noise_hyper", noise_hyper), ("body_equation", body_equation),
                       ("cross_pass", cross_pass), ("discrepancy", discrepancy)):  # fmt: skip
        if value is not None:
            setattr(settings, key, value)
    if population is not None:  # names free per pass, tied by a population prior
        names = population.split(",") if isinstance(population, str) else list(population)
        settings.population = tuple(str(n).strip() for n in names if str(n).strip())
    if priors:
        settings.priors.update(priors)
    settings.validate("arguments")
    return settings


def sample(
    data: xr.Dataset | PathLike | Sequence[xr.Dataset | PathLike] | None = None,
    model: Model | PathLike | None = None,
    *,
    free: Sequence[str] | str | None = None,
    priors: Mapping[str, Any] | None = None,
    likelihood: str | None = None,
    sigma: float | str | None = None,
    init: str | None = None,
    highpass: float | None = None,
    noise_model: str | None = None,
    noise_hyper: str | None = None,
    body_equation: str | None = None,
    cross_pass: bool | None = None,
    discrepancy: str | None = None,
    population: Sequence[str] | str | None = None,
    sampler: str | None = None,
    output: PathLike | None = None,
    engine: str | None = None,
    **sampler_options: Any,
) -> xr.DataTree:
    """Sample the posterior of the free parameters of a dataset; return the ArviZ DataTree.

    ``data``: a dataset or its file, or a list of them (passes over one bridge: one
    posterior, the log-likelihood summed over the passes, the bridge parameters shared, each
    pass's own parameters named ``NAME@k``), or None: the files that the model's
    ``[inference] data`` names; ``model``: the nominal parameters (default: the model
    stored in each dataset). ``free``, ``priors`` (name -> spec such as
    ``"uniform:0.5:1.5"``), ``likelihood``, ``sigma``, ``init``, ``highpass``,
    ``noise_model`` ("white", "channels", "ar1" or a noise model registered with
    `vbi_bayes.noise.register_noise_model`), ``noise_hyper`` ("plugin", "sample") and
    ``body_equation`` ("auto", "on", "off") and ``cross_pass`` (True: add the passes' road
    consistency, `likelihood.cross_pass`) and ``discrepancy`` ("none", "matern32",
    "matern52": `likelihood.discrepancy`) and ``population`` (vehicle parameters free per
    pass, tied by a population prior with the columns ``NAME.median``, ``NAME.spread``;
    their hyper-priors in ``priors``) replace the model's ``[inference]`` settings
    (pass 1's model where each dataset brings its own);
    ``sampler_options`` are `SamplerSettings` fields (``nwalkers``, ``max_steps``,
    ``min_steps``, ``seed``, ``n_ensembles``, ``ess``, ``threads``, ``checkpoint``, ``resume``,
    ``progress``, ...); ``sampler`` picks the sampler (auto: the cheapest exact enough, grid,
    importance or mcmc; emcee, mcmc, pt, dynesty, grid, importance or a registered one;
    ``engine`` is its older name). ``output`` also writes the posterior file.
    """
    import xarray as xr

    from vbi_bayes.io import check_output_file, dataset_model, dataset_source

    passes: list[xr.Dataset | PathLike]
    if data is None:
        from vbi_bayes.errors import ConfigError
        from vbi_bayes.posterior.settings import inference_data_files

        if model is None:
            raise ConfigError("sample: give data, or a model whose [inference] data names it")
        model = _model(model)
        passes = list(inference_data_files(model))
    elif isinstance(data, list | tuple):
        passes = list(data)
    else:  # one pass: a dataset or its file (read_dataset refuses anything else)
        passes = [cast("xr.Dataset | PathLike", data)]
    datasets = [d if isinstance(d, xr.Dataset) else read_dataset(d) for d in passes]
    models = (
        [dataset_model(d) for d in datasets] if model is None else [_model(model)] * len(datasets)
    )
    if output is not None:
        check_output_file(output, "posterior file")
    settings = inference_settings(models[0], free=free, priors=priors, likelihood=likelihood,
                                  sigma=sigma, init=init, highpass=highpass,
                                  noise_model=noise_model, noise_hyper=noise_hyper,
                                  body_equation=body_equation, cross_pass=cross_pass,
                                  discrepancy=discrepancy, population=population)  # fmt: skip
    run = sampler_settings(settings, **sampler_options)
    sources = [dataset_source(d) for d in datasets]
    if len(datasets) == 1:  # one pass: exactly the single-dataset call
        tree = run_sampling(datasets[0], models[0], settings, run, sources[0],
                            sampler=sampler or engine)  # fmt: skip
    else:
        tree = run_sampling(datasets, models, settings, run, sources, sampler=sampler or engine)
    if output is not None:
        from vbi_bayes.posterior.files import save_posterior

        save_posterior(tree, output)
    return tree


def sampler_settings(settings: InferenceSettings, **options: Any) -> SamplerSettings:
    """Return the run settings of ``[inference.emcee]`` with ``options`` replacing them."""
    from vbi_bayes.posterior.settings import sampler_settings as build

    return build(settings, **options)


def run_sampling(
    ds: xr.Dataset | Sequence[xr.Dataset],
    model: Model | Sequence[Model],
    settings: InferenceSettings,
    run: SamplerSettings,
    source: str | Sequence[str],
    *,
    sampler: str | None = None,
) -> xr.DataTree:
    """Build the posterior of ``ds`` and sample it with validated settings.

    ``ds`` is one dataset, or a list of passes (then ``model`` is one for all or one per pass,
    ``source`` one per pass). This is what `sample` and ``vbi-bayes sample`` run once every
    input is checked.
    """
    import xarray as xr

    from vbi_bayes.posterior.build import as_passes, build_posterior, observed_passes
    from vbi_bayes.posterior.run import sample_posterior

    post = build_posterior(ds, model, settings, source=source)
    passes = [ds] if isinstance(ds, xr.Dataset) else ds
    if post.sources:  # several passes: pass 1's model holds the shared bridge
        return sample_posterior(post, run, model=post.models[0],
                                observed=observed_passes(passes), sampler=sampler)  # fmt: skip
    (one,), (one_model,), (one_source,) = as_passes(passes, model, source)
    return sample_posterior(post, run, model=one_model, data_file=one_source,
                            observed=one[["acceleration"]], sampler=sampler)  # fmt: skip


def report(
    posterior: PathLike,
    out_dir: PathLike,
    *,
    force: bool = False,
    fmt: str = "png",
    damage_threshold: float = 0.05,
) -> Path:
    """Write the report of a posterior file into ``out_dir``; return its index.html.

    Only the report's own files are replaced; a folder that holds the posterior or other
    files is refused unless ``force`` (which keeps those files). ``fmt``: the figures'
    format, ``png``, ``svg`` or ``pdf``. ``damage_threshold``: the d of the damage section
    (per-element EI free), P(EI_j < (1 - d) EI_j,ref).
    """
    from vbi_bayes.reporting.posterior_report import write_report

    return write_report(Path(posterior), Path(out_dir), force=force, fmt=fmt,
                        damage_threshold=damage_threshold)  # fmt: skip
