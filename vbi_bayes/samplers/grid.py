"""The exact grid posterior for one or two free parameters: the reference sampler.

1. A coarse cell-centred grid over the prior's finite box (quantiles 1e-6 .. 1 - 1e-6):
   2000 points in 1-D, 200 x 200 in 2-D. Its local maxima within 30 nats of the best are
   climbed to the modes of the posterior (`modes.climb`).
2. Around every mode within `refine_depth` nats of the best, a fine grid along the mode's
   principal axes (`laplace.rotated_grid`, the calibration study's rotated grids) over
   +-BOX local sd: narrow modes and the EI/rhoA ridge are resolved whatever the coarse spacing.
3. Space is partitioned by `modes.assign`: a mode's fine grid counts only the points that
   belong to it, the coarse grid only the points that belong to no refined mode, so no mass
   is counted twice. Each point weighs density x cell volume.
4. The verdict (`refined_mass`): the coarse grid's own mass (outside every refined box) is
   trusted when it is below 1 % of the total, or when the coarse grid resolves it: its
   midpoint rule's error estimate (`coarse_error`, from second differences) is below 1e-3 of
   the mass, as for a broad posterior at high noise or one piled on a prior bound.

The weighted points go to the ``weighted`` group; the equally weighted draws are a systematic
resample of them, jittered uniformly within their cell. A checkpoint (``.npz``) stores the
evaluated grid, so a resume evaluates nothing again.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr
from scipy.ndimage import maximum_filter
from scipy.special import logsumexp

from vbi_bayes.errors import ConfigError, DataError
from vbi_bayes.samplers.base import SamplerDefaults, SamplerResult, Target, check_fingerprint
from vbi_bayes.samplers.checkpoint import require_resumable
from vbi_bayes.samplers.laplace import batched, rotated_grid
from vbi_bayes.samplers.modes import BOX, DEPTH, Mode, assign, climb, search_box
from vbi_bayes.samplers.options import check_int, check_number, settings_from_options


@dataclasses.dataclass
class GridSettings:
    """Grid resolution and the number of equally weighted draws (chains x draws)."""

    coarse_1d: int = 2000
    coarse_2d: int = 200
    fine_1d: int = 401
    fine_2d: int = 81
    refine_depth: float = 25.0
    chains: int = 4
    draws: int = 2000

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if f.name == "refine_depth":
                self.refine_depth = check_number("grid", f.name, self.refine_depth)
            else:  # grid sizes: at least 3 points per axis, a resample of at least one draw
                minimum = 1 if f.name in ("chains", "draws") else 3
                setattr(self, f.name, check_int("grid", f.name, getattr(self, f.name), minimum))


#: Largest midpoint-rule error (a fraction of the posterior mass, `coarse_error`) of the mass the
#: coarse grid weighs alone for the grid's verdict to trust it.
COARSE_TOLERANCE = 1e-3


class _Posterior:
    def __init__(self, target: Target) -> None:
        self.target = target
        self.evaluations = 0

    def __call__(self, theta: np.ndarray) -> np.ndarray:
        lp = self.target.priors.logpdf(theta)
        out = np.full(len(theta), -np.inf)
        inside = np.isfinite(lp)
        if inside.any():
            out[inside] = lp[inside] + self.target.log_likelihood(theta[inside])
            self.evaluations += int(inside.sum())
        return out


def _coarse(log_post, target: Target, n: int):
    lo, hi = search_box(target.priors)
    h = (hi - lo) / n
    axes = [lo[i] + h[i] * (np.arange(n) + 0.5) for i in range(target.ndim)]
    X = np.stack([m.ravel() for m in np.meshgrid(*axes, indexing="ij")], -1)
    return X, batched(log_post, X), float(np.prod(h)), np.diag(h), (lo, hi)


def coarse_error(cube: np.ndarray, background: np.ndarray, cell: float,
                 log_total: float) -> float:  # fmt: skip
    """The midpoint rule's error on the mass the coarse grid carries alone, relative to the
    whole posterior mass: sum over the background cells and axes of |f_{i-1} - 2 f_i + f_{i+1}|
    / 24 x cell (the rule's error on a cell is h^2 f'' / 24 per axis), f the density.

    cube: the coarse grid's log posterior (n,) * d; background: the cells no refined mode
    covers; log_total: log of the posterior mass over every grid. Small (below 1e-3) where
    the coarse grid resolves the density it weighs alone, e.g. a broad posterior of high
    noise or one piled on a prior bound over many cells; large for a narrow mode between
    coarse points.
    """
    if not background.any():
        return 0.0
    top = float(np.max(cube))
    f = np.exp(cube - top)
    err = 0.0
    for axis in range(cube.ndim):
        inner = [slice(None)] * cube.ndim
        inner[axis] = slice(1, -1)
        second = np.abs(np.diff(f, n=2, axis=axis))
        err += float(np.sum(second[background[tuple(inner)]])) / 24.0
    return float(err * cell * np.exp(top - log_total))


def _evaluate(log_post, target: Target, s: GridSettings) -> dict[str, Any]:
    """Every grid point: x, log posterior, cell volume, jitter matrix index, and the modes."""
    d = target.ndim
    n = s.coarse_1d if d == 1 else s.coarse_2d
    X, lp, cell, jitter, box = _coarse(log_post, target, int(n))
    cube = lp.reshape((int(n),) * d)
    peaks = (cube == maximum_filter(cube, size=3, mode="nearest")) & (cube > lp.max() - DEPTH)
    starts = X[np.flatnonzero(peaks.ravel())]
    modes = climb(log_post, starts, box)
    refined = [m for m in modes if m.log_density > modes[0].log_density - s.refine_depth]
    xs, lps, cells, grid_of = [X], [lp], [np.full(len(X), cell)], [np.zeros(len(X), int)]
    keep = [assign(X, refined) == -1]
    jitters = [jitter]
    fine = int(s.fine_1d if d == 1 else s.fine_2d)
    for k, m in enumerate(refined):
        fit = m.laplace()
        Xk, _, lpk, cellk = rotated_grid(log_post, fit, fine, BOX)
        xs.append(Xk)
        lps.append(lpk)
        cells.append(np.full(len(Xk), cellk))
        grid_of.append(np.full(len(Xk), k + 1))
        keep.append(assign(Xk, refined) == k)
        jitters.append(fit.axes * (2 * BOX / (fine - 1)))
    keep_all = np.concatenate(keep)
    log_mass = np.concatenate(lps)[keep_all] + np.log(np.concatenate(cells)[keep_all])
    background = keep[0].reshape(cube.shape)
    resolution = coarse_error(cube, background, cell, float(logsumexp(log_mass)))
    return {
        "coarse_error": resolution,
        "x": np.concatenate(xs)[keep_all],
        "log_posterior": np.concatenate(lps)[keep_all],
        "cell": np.concatenate(cells)[keep_all],
        "grid": np.concatenate(grid_of)[keep_all],
        "jitter": np.array(jitters),
        "modes": modes,
        "refined": len(refined),
    }


def _save(path: Path, fingerprint: dict[str, Any], g: dict[str, Any], evaluations: int) -> None:
    meta = {"fingerprint": fingerprint, "modes": [m.to_json() for m in g["modes"]],
            "refined": g["refined"], "evaluations": evaluations,
            "coarse_error": g["coarse_error"]}  # fmt: skip
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, x=g["x"], log_posterior=g["log_posterior"], cell=g["cell"], grid=g["grid"],
             jitter=g["jitter"], meta=np.array(json.dumps(meta)))  # fmt: skip
    tmp.replace(path)


def _load(path: Path, fingerprint: dict[str, Any]) -> tuple[dict[str, Any], int]:
    try:
        with np.load(path) as f:
            g = {k: f[k] for k in ("x", "log_posterior", "cell", "grid", "jitter")}
            meta = json.loads(str(f["meta"]))
    except (OSError, ValueError, KeyError) as err:
        raise DataError(f"checkpoint file '{path}' is not a grid checkpoint ({err})") from None
    check_fingerprint(path, meta["fingerprint"], fingerprint)
    g["modes"] = [Mode.from_json(m) for m in meta["modes"]]
    g["refined"] = meta["refined"]
    # Checkpoints written before the resolution check: the mass check alone, as then.
    g["coarse_error"] = float(meta.get("coarse_error", np.inf))
    return g, int(meta["evaluations"])


class GridSampler(SamplerDefaults):
    """Exact posterior on adaptive grids; see the module docstring."""

    name = "grid"
    exact_weights = True

    @property
    def library(self) -> tuple[str, str]:
        """The grid is this package's own."""
        from vbi_bayes.version import __version__

        return "vbi_bayes", __version__

    def modes(self, result: SamplerResult) -> list[Mode]:
        """The grid's own modes (it searches the whole box): the ones to tabulate and check,
        not the scan's along the axes through the MAP, which can miss a mode off them."""
        return grid_modes(result)

    def check(self, target: Target, settings: Any = None) -> None:
        """Refuse a target the grid cannot cover (more than two free parameters)."""
        if target.ndim not in (1, 2):
            raise ConfigError(
                f"sampler grid: needs 1 or 2 free parameters, got {target.ndim} "
                f"({', '.join(target.names)}); use emcee, pt or dynesty"
            )

    def settings(self, options: Mapping[str, Any]) -> GridSettings:
        return settings_from_options(GridSettings, "grid", options)

    def run(
        self,
        target: Target,
        settings: GridSettings,
        *,
        seed: int,
        checkpoint: Path | None = None,
        resume: bool = False,
        progress: bool = True,
        start: np.ndarray | None = None,
    ) -> SamplerResult:
        t0 = time.perf_counter()
        self.check(target)
        fingerprint = {**target.fingerprint, "sampler": "grid",
                       "grid": dataclasses.asdict(settings),
                       "free_parameters": list(target.names),
                       "priors": target.priors.to_spec()}  # fmt: skip
        require_resumable(checkpoint, resume)
        log_post = _Posterior(target)
        previous = 0
        if resume:
            g, previous = _load(Path(checkpoint), fingerprint)
        else:
            g = _evaluate(log_post, target, settings)
            if checkpoint is not None:
                _save(Path(checkpoint), fingerprint, g, log_post.evaluations)
        logw = g["log_posterior"] + np.log(g["cell"])
        w = np.exp(logw - logw.max())
        w /= w.sum()
        rng = np.random.default_rng(seed)
        n = settings.chains * settings.draws
        # systematic resampling, then uniform jitter within the cell of each chosen point
        picks = np.searchsorted(np.cumsum(w), (rng.random() + np.arange(n)) / n)
        picks = np.minimum(picks, len(w) - 1)
        u = rng.uniform(-0.5, 0.5, (n, target.ndim))
        draws = g["x"][picks] + np.einsum("nij,nj->ni", g["jitter"][g["grid"][picks]], u)
        lo, hi = target.priors.support
        draws = np.clip(draws, np.nextafter(lo, np.inf), np.nextafter(hi, -np.inf))
        rng.shuffle(draws)  # the draws are independent: no order to keep
        log_prior = target.priors.logpdf(draws)
        log_like = np.full(n, -np.inf)
        inside = np.isfinite(log_prior)
        log_like[inside] = target.log_likelihood(draws[inside])
        log_post.evaluations += int(inside.sum())
        names = target.names
        weighted = xr.Dataset(
            {
                **{name: ("sample", g["x"][:, i]) for i, name in enumerate(names)},
                "weight": ("sample", w),
                "log_posterior": ("sample", g["log_posterior"]),
            }
        )
        background = float(w[g["grid"] == 0].sum())
        # The coarse grid's own mass is trusted where little of it is left there, or where the
        # coarse grid resolves it (a broad posterior: the refined boxes cover only its core).
        resolved = background < 0.01 or g["coarse_error"] < COARSE_TOLERANCE
        shape = (settings.chains, settings.draws)
        return SamplerResult(
            sampler=self.name,
            draws=draws.reshape(*shape, target.ndim),
            log_likelihood=log_like.reshape(shape),
            log_prior=log_prior.reshape(shape),
            n_ensembles=settings.chains,
            converged=True,
            checks={"refined_mass": resolved},
            warnings=[]
            if resolved
            else [
                f"grid: {background:.1%} of the mass lies on the coarse grid, away from every "
                f"refined mode, where its midpoint rule may be off by {g['coarse_error']:.1%} "
                "of the mass: the grid posterior may be inaccurate there"
            ],  # fmt: skip
            facts={
                "grid_points": int(len(w)),
                "grid_modes": len(g["modes"]),
                "grid_refined_modes": int(g["refined"]),
                "grid_unrefined_mass": background,
                "grid_coarse_error": g["coarse_error"],
                "modes_found": [m.to_json() for m in g["modes"]],
            },  # fmt: skip
            evaluations=previous + log_post.evaluations,
            wall_s=time.perf_counter() - t0,
            weighted=weighted,
        )


SAMPLER = GridSampler()


def grid_modes(result: SamplerResult) -> list[Mode]:
    """The modes the grid sampler found (from its facts)."""
    return [Mode.from_json(m) for m in result.facts["modes_found"]]
