"""Running a sampler on a posterior problem: the prelude (MAP fit and likelihood scan), the
chosen sampler of the registry, and the posterior DataTree with the run's attributes.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import xarray as xr

from vbi_bayes.config import Model, model_to_toml
from vbi_bayes.identify.parameters import in_own_unit, parameter_unit, valid_parameter_names
from vbi_bayes.posterior.build import PosteriorProblem
from vbi_bayes.posterior.sampling import SamplerSettings, check_attrs
from vbi_bayes.posterior.tree import build_tree
from vbi_bayes.samplers import get_sampler
from vbi_bayes.samplers.base import Target
from vbi_bayes.samplers.checkpoint import load_prelude, require_resumable, save_prelude
from vbi_bayes.samplers.modes import Scan, scan_modes
from vbi_bayes.threads import threaded, using_threads


def prelude(post: PosteriorProblem, seed: int, checkpoint, resume: bool, fingerprint) -> Scan:
    """MAP fit and likelihood scan; stored beside a checkpoint so that a resume reuses them
    (a resumed run starts from exactly the same modes without recomputing them)."""
    saved = load_prelude(checkpoint, fingerprint) if resume else None
    if saved is not None:
        return Scan.from_json(saved["scan"])
    center = post.fit(seed=seed)
    scan = scan_modes(post.log_posterior, post.priors, center)
    if checkpoint is not None:
        save_prelude(checkpoint, fingerprint, {"map": center.tolist(), "scan": scan.to_json()})
    return scan


def sample_posterior(
    post: PosteriorProblem,
    run: SamplerSettings,
    *,
    model: Model,
    data_file: str = "",
    observed: xr.Dataset | None = None,
    sampler: str | None = None,
) -> xr.DataTree:
    """Sample a posterior problem with a sampler (default `post.settings.sampler`, auto);
    return the posterior DataTree (`tree.build_tree`: the same groups for every sampler).

    `run` holds the emcee settings and, for every sampler, the seed, checkpoint, resume and
    progress; another sampler's own options come from its ``[inference.<name>]`` table.
    The likelihood's batches run on `run.threads` threads (`vbi_bayes.threads`).
    """
    with using_threads(run.threads):
        return _sample_posterior(post, run, model, data_file, observed, sampler)


def _sample_posterior(
    post: PosteriorProblem,
    run: SamplerSettings,
    model: Model,
    data_file: str,
    observed: xr.Dataset | None,
    sampler: str | None,
) -> xr.DataTree:
    chosen = get_sampler(sampler or post.settings.sampler)
    attrs = check_attrs({
        "model_toml": model_to_toml(model),
        "truths": json.dumps(post.truths),
        "likelihood": post.likelihood.describe(),
        "data_file": data_file,
        "data_sha256": _sha256(data_file),
        "init_mode": post.settings.init,
        "parameter_units": json.dumps(parameter_units(model, post.names)),
        **_pass_attrs(post),
        **_population_attrs(post),
    })  # fmt: skip
    target = Target(
        threaded(post.likelihood),
        post.priors,
        {
            "data_sha256": attrs["data_sha256"],
            "likelihood": attrs["likelihood"],
            "free_parameters": list(post.names),
            "priors": post.priors.to_spec(),
            **_population_attrs(post),  # none without one: other fingerprints unchanged
        },
    )
    require_resumable(run.checkpoint, run.resume)
    # Bad settings are refused before the MAP fit and the scan, which take a while (and
    # would leave a prelude file behind the error).
    if chosen.options_table == "sampler":
        settings = chosen.settings(run)
    else:
        options = {
            **chosen.defaults_from(run),
            **post.settings.sampler_options.get(chosen.name, {}),
        }
        settings = chosen.settings(options)
    chosen.check(target, settings)
    scan = prelude(post, run.seed, run.checkpoint, run.resume, target.fingerprint)
    settings, start = chosen.prepare(settings, scan, post.priors, post.settings.init, run.seed)
    result = chosen.run(target, settings, seed=run.seed, checkpoint=run.checkpoint,
                        resume=run.resume, progress=run.progress, start=start)  # fmt: skip
    tree = build_tree(result, post.priors, seed=run.seed, attrs=attrs,
                      observed=observed, scan=scan, modes=chosen.modes(result))  # fmt: skip
    attach_model_checks(tree, post, run.seed)
    return tree


def parameter_units(model: Model, names) -> dict[str, str]:
    """What each free parameter's draws are: "multiplier" (of the model's nominal value), or
    the unit of a parameter free in its own unit (nominal 0: the draws are physical values,
    e.g. "N s/m" for the tyre damping c_u1); noise parameters are left out."""
    valid = set(valid_parameter_names(model))
    out = {}
    for name in names:
        base = name.partition("@")[0]
        if base in valid:
            out[name] = parameter_unit(base) if in_own_unit(model, base) else "multiplier"
    return out


def _pass_attrs(post: PosteriorProblem) -> dict[str, object]:
    """Multi-pass: every pass's file and sha256 (JSON lists, in pass order; they replace the
    single ``data_file`` / ``data_sha256``, so they enter the checkpoint fingerprint) and each
    pass's model TOML. Nothing for one dataset, whose attributes stay as they were."""
    if not post.sources:
        return {}
    return {
        "passes": len(post.sources),
        "data_file": json.dumps(list(post.sources)),
        "data_sha256": json.dumps([_sha256(s) for s in post.sources]),
        "pass_models_toml": json.dumps([model_to_toml(m) for m in post.models]),
    }


def _population_attrs(post: PosteriorProblem) -> dict[str, object]:
    """A population prior's members per vehicle parameter (JSON, ``{"k_s1": ["k_s1@1",
    ...]}``): the tree's ``priors`` attribute holds each column's own prior only, this says
    which columns are tied (their hyper-parameters ``k_s1.median``, ``k_s1.spread``)."""
    populations = getattr(post.priors, "populations", None)
    if not populations:
        return {}
    return {"population": json.dumps({p.parameter: list(p.members) for p in populations})}


def _sha256(path: str) -> str:
    if not path or not Path(path).is_file():
        return ""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def attach_model_checks(tree: xr.DataTree, post: PosteriorProblem, seed: int = 0) -> None:
    """The verdict on the model (`posterior.adequacy`) in the tree's root attributes:
    ``model_adequate`` (1, 0; absent where the likelihood has no innovations to check),
    ``model_checks`` (JSON: each check, its figures, the culprits) and ``model_warning``."""
    import numpy as np

    from vbi_bayes.posterior.model_checks import posterior_model_checks

    posterior = tree["posterior"]
    draws = np.column_stack([posterior[n].values.reshape(-1) for n in post.names])
    sensor = post.sensor_sds or (None,) * len(getattr(post.likelihood, "passes", (0,)))
    checks = posterior_model_checks(post.likelihood, draws, sensor, free=post.settings.free,
                                    seed=seed, settings=post.settings)  # fmt: skip
    if checks is None:
        tree.attrs["model_checks"] = json.dumps({"checked": False})
        return
    tree.attrs["model_adequate"] = int(checks.adequate)
    tree.attrs["model_checks"] = json.dumps(
        {"checks": checks.checks, "figures": checks.figures, "culprits": list(checks.culprits),
         **({"culprit_gains": checks.gains} if checks.gains else {})}
    )  # fmt: skip
    if not checks.adequate:
        tree.attrs["model_warning"] = checks.warning()
