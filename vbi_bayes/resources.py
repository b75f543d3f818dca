"""What a run will need, estimated before it starts: memory, disk and time.

Every command checks its run against the machine before it does any work (the preflight,
`vbi_bayes.cli.preflight`): a run that cannot fit in the memory available (`MEMORY_SHARE` of
it), whose files cannot fit on their disk, or that would not end within the command's limit is
refused with an error that names the flags or keys that set its size and the estimate; a long
one is announced with a warning. The estimates use the sizes of the arrays a run allocates and
rates measured on a 2-CPU x86_64 VM (`benchmarks/bench_startup.py` prints the preflight's own
cost); they are good to a factor of about two, which is what a refusal at the scale of
"cannot fit" needs. Nothing here imports a numerical library.

- `estimate_cost` / `check_cost`: one forward simulation (`vbi_bayes.simulation`);
- `scan_cost`: a grid of J (`vbi-bayes scan`);
- `sample_cost`: a sampling run (walkers x steps x ensembles x the data's size, and the
  checkpoint's and posterior file's size);
- `study_cost`: a noise study (levels x replicates x one replicate's cost, `replicate_seconds`).
"""

from __future__ import annotations

import math
import os
import shutil
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from vbi_bayes.errors import ConfigError

if TYPE_CHECKING:
    from vbi_bayes.config import Model

__all__ = [
    "LONG_RUN_S",
    "MAX_RUN_S",
    "MEMORY_SHARE",
    "RunCost",
    "SimulationCost",
    "available_memory",
    "check_cost",
    "check_run",
    "estimate_cost",
    "format_bytes",
    "format_duration",
    "free_disk",
    "replicate_seconds",
    "sample_cost",
    "scan_cost",
    "study_cost",
]

#: A run estimated to take longer than this (s) is announced with a warning.
LONG_RUN_S = 30.0
#: A run estimated to take longer than this (s) is refused: it would not end in a working day.
MAX_RUN_S = 12 * 3600.0
#: Share of the available memory that one simulation may plan to use.
MEMORY_SHARE = 0.8
#: Measured per-step costs (2-CPU x86_64 VM): a step's fixed cost, the monolithic dense solve
#: per n^3 (n = vehicle + bridge DOFs) and the iterative coupling's products per n^2.
_STEP_S, _MONOLITHIC_S_PER_N3, _ITERATIVE_S_PER_N2 = 1.3e-5, 7.0e-11, 5.2e-8

#: One evaluation of J or of the log-likelihood at one parameter set: a fixed cost and a cost
#: per time sample of the record (measured: 4.6e-9 .. 8.4e-9 s per sample for J with one or
#: two free parameters, 5.7e-9 .. 6.6e-9 s for the iid and whitened likelihoods, on 4000
#: samples of a half car; the rate kept is the larger, rounded up).
EVALUATION_S, EVALUATION_S_PER_SAMPLE = 2e-6, 1e-8
#: Bytes of work space per time sample of the record (its arrays and one evaluation's), and
#: per parameter set and time sample of a batch being evaluated (measured with tracemalloc: a
#: scan of 300 sets on 4000 samples peaks at 0.7 MB, one of 1e5 sets at 4.3 MB).
RECORD_BYTES_PER_SAMPLE, SET_BYTES_PER_SAMPLE = 256.0, 1.0
#: Parameter sets evaluated at once by a scan (`identify.scan.BATCH_SIZE`).
SCAN_BATCH = 256
#: A sampler step's own cost per ensemble (emcee's moves, its calls of the log-probability and
#: bookkeeping), beyond the evaluations (measured: 80 steps/s for 4 ensembles of 32 walkers on
#: 4000 samples, 3.1 ms per step and ensemble, 0.8 ms of it evaluations).
SAMPLER_STEP_S = 2.5e-3
#: Evaluations of the start: the MAP fit (differential evolution, Newton) and the mode scan.
START_EVALUATIONS = 5000
#: Evaluations of a study's point estimate (`identify.fit`, global) per replicate.
FIT_EVALUATIONS = 20000
#: A study replicate's fixed cost (its posterior trees, summaries and file), s (with the two
#: above: 6.7 s estimated for the default study of a 4 s record, 7 s measured).
REPLICATE_S = 1.5
#: Bytes a study keeps per replicate and per (likelihood x free parameter): its part file,
#: its copy in STUDY.nc and the merged arrays (measured: 2.2 kB per part of 2 x 2).
PART_BYTES, PART_BYTES_PER_ENTRY = 1200.0, 260.0
#: Smallest file a file system stores (a part file takes a block).
FILE_BLOCK = 4096
#: A sampling run or a scan estimated to take longer than this is announced with a warning.
LONG_SAMPLING_S = 600.0
#: A study estimated to take longer than this is announced; one beyond MAX_STUDY_S refused.
LONG_STUDY_S, MAX_STUDY_S = 3600.0, 30 * 86400.0


def format_bytes(n: float) -> str:
    for unit, size in (("PiB", 2**50), ("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n / 2**10:.3g} KiB"


def format_duration(seconds: float) -> str:
    for unit, size in (("years", 365.25 * 86400.0), ("days", 86400.0), ("h", 3600.0),
                       ("min", 60.0)):  # fmt: skip
        if seconds >= size:
            return f"{seconds / size:.3g} {unit}"
    return f"{seconds:.2g} s"


_bytes, _duration = format_bytes, format_duration


def available_memory() -> float:
    """Bytes of memory available to a new allocation (MemAvailable on Linux, else physical)."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024.0
    except OSError:
        pass
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return float("inf")


def free_disk(folder: str | os.PathLike[str]) -> float:
    """Bytes free for this user on the file system of ``folder`` (inf if unknown)."""
    try:
        return float(shutil.disk_usage(folder).free)
    except OSError:
        return float("inf")


# --------------------------------------------------------------------------- a simulation


@dataclass(frozen=True)
class SimulationCost:
    """What a simulation will need, estimated from the model before anything is allocated."""

    n_steps: int
    n_dof: int  # vehicle + bridge free DOFs
    memory_bytes: float
    seconds: float

    def describe(self) -> str:
        return (
            f"{self.n_steps} steps x {self.n_dof} DOFs: about {_bytes(self.memory_bytes)} "
            f"and {_duration(self.seconds)}"
        )


def estimate_cost(model: Model) -> SimulationCost:
    """Memory and time of `simulate(model)`, from the sizes of its arrays and measured rates.

    Per step: the dense shape rows N and N_x of every axle (and one temporary), the response
    histories, the road evaluation; once: the bridge matrices and their modal analysis and,
    for the monolithic coupling, the coupled matrices. Good to a factor of about two.
    """
    sc = model.scenario
    n_steps = int(round(sc.duration / sc.dt))
    vehicle_dofs = {"half_car": 4, "quarter_car": 2, "sprung_mass": 1, "moving_force": 0}
    axles = 2 if model.vehicle.type == "half_car" else 1
    nv = vehicle_dofs[model.vehicle.type]
    nb = 2 * model.bridge.n_elements
    n = nv + nb
    per_step = 8.0 * (3 * axles * (nb + 1) + 6 * n + 120) + axles * model.road.n_harmonics * 0.75
    fixed = 8.0 * (16 * (nb + 2) ** 2 + (8 * n * n if sc.coupling == "monolithic" else 0))
    fixed += model.road.n_harmonics * (2 * 64 * 16 + 64)  # the road's per-harmonic rotations
    solve = (
        _MONOLITHIC_S_PER_N3 * n**3 if sc.coupling == "monolithic" else _ITERATIVE_S_PER_N2 * n**2
    )
    seconds = n_steps * (_STEP_S + solve) + 1e-9 * nb**3
    return SimulationCost(n_steps, n, n_steps * per_step + fixed, seconds)


def check_cost(model: Model, warn: bool = True) -> SimulationCost:
    """Refuse a simulation that cannot fit in memory or end in a working day (ConfigError
    naming the keys that set its size); warn (unless ``warn`` is False) about one that takes
    more than LONG_RUN_S."""
    cost = estimate_cost(model)
    keys = "[scenario] duration / dt and [bridge] n_elements"
    memory = available_memory()
    if cost.memory_bytes > MEMORY_SHARE * memory:
        raise ConfigError(
            f"{model.source}: {keys}: the simulation needs {cost.describe()}, more than the "
            f"{_bytes(memory)} of memory available; shorten the run or use fewer elements"
        )
    hint = (
        "; coupling = 'iterative' is faster on fine meshes"
        if (model.scenario.coupling == "monolithic" and model.bridge.n_elements > 50)
        else ""
    )
    if cost.seconds > MAX_RUN_S:
        raise ConfigError(
            f"{model.source}: {keys}: the simulation would take {cost.describe()}, more than "
            f"the limit of {_duration(MAX_RUN_S)}; shorten the run or use fewer elements{hint}"
        )
    if warn and cost.seconds > LONG_RUN_S:
        warnings.warn(f"a long simulation: {cost.describe()}{hint}", stacklevel=3)
    return cost


# --------------------------------------------------------------------------- runs


@dataclass(frozen=True)
class RunCost:
    """What a scan, a sampling run or a study will need.

    what: the run, in words ("1000000 evaluations of J on 4000 samples"); memory_bytes: its
    peak; disk: (folder, bytes) of each file it writes; seconds: its duration (the most, for
    a sampler that may stop early).
    """

    what: str
    memory_bytes: float
    seconds: float
    disk: tuple[tuple[Path, float], ...] = ()

    def describe(self) -> str:
        disk = sum(size for _, size in self.disk)
        files = f", {_bytes(disk)} of files" if disk else ""
        return (
            f"{self.what}: about {_bytes(self.memory_bytes)} of memory{files} and "
            f"{_duration(self.seconds)}"
        )


def _work_space(batch: float, n_samples: float) -> float:
    return n_samples * (RECORD_BYTES_PER_SAMPLE + SET_BYTES_PER_SAMPLE * batch)


def _evaluation_s(n_samples: float) -> float:
    return EVALUATION_S + EVALUATION_S_PER_SAMPLE * n_samples


def scan_cost(n_sets: int, n_free: int, n_samples: int) -> RunCost:
    """A scan of J at ``n_sets`` parameter sets of ``n_free`` free parameters, on a record of
    ``n_samples`` time samples: the grid, the parameter sets, J and the scan's dataset (about
    2 n_free + 4 numbers per set), plus the record's and one batch's work space."""
    memory = 8.0 * n_sets * (2 * n_free + 4) + _work_space(min(n_sets, SCAN_BATCH), n_samples)
    return RunCost(f"{n_sets:.4g} evaluations of J on {n_samples} samples", memory,
                   n_sets * _evaluation_s(n_samples))  # fmt: skip


def sample_cost(
    *,
    walkers: int,
    steps: int,
    ensembles: int,
    n_free: int,
    n_samples: int,
    grid_evaluations: int | None = None,
    output: Path | None = None,
    checkpoint: Path | None = None,
) -> RunCost:
    """A sampling run at its most steps: walkers x steps x ensembles evaluations (or
    ``grid_evaluations`` for the grid sampler) of the log-likelihood on ``n_samples`` time
    samples (all passes), plus the start's. Memory: the chains (each step's walkers' values,
    log-probability and blobs) and the work space of one step's walkers; files: the posterior
    (the chains again) and the checkpoint (HDF5 chains and log-probabilities)."""
    if grid_evaluations is not None:
        evaluations = float(grid_evaluations)
        draws = 4 * 2000.0  # the grid's resample (GridSettings chains x draws)
        batch = min(grid_evaluations, SCAN_BATCH)
        overhead = 0.0
    else:
        evaluations = float(walkers) * steps * ensembles + START_EVALUATIONS
        draws = float(walkers) * steps * ensembles
        batch = walkers
        overhead = SAMPLER_STEP_S * steps * ensembles
    chain_bytes = 8.0 * draws * (n_free + 3)
    memory = 2 * chain_bytes + _work_space(batch, n_samples)
    disk = []
    if output is not None:
        disk.append((output.parent, chain_bytes))
    if checkpoint is not None and grid_evaluations is None:
        disk.append((checkpoint.parent, 8.0 * draws * (n_free + 1)))
    what = (f"{grid_evaluations:.4g} grid points" if grid_evaluations is not None else
            f"{walkers} walkers x {steps} steps x {ensembles} ensembles")  # fmt: skip
    return RunCost(f"{what} on {n_samples} samples", memory,
                   evaluations * _evaluation_s(n_samples) + overhead, tuple(disk))  # fmt: skip


def replicate_seconds(model: Model, n_free: int, likelihood_evaluations: float) -> float:
    """One study replicate: its simulation, its point estimate and its posteriors
    (``likelihood_evaluations`` in all, over its likelihoods)."""
    n_samples = estimate_cost(model).n_steps
    per = _evaluation_s(n_samples)
    del n_free  # the evaluation's cost hardly depends on it (measured)
    return (estimate_cost(model).seconds + FIT_EVALUATIONS * per
            + likelihood_evaluations * per + REPLICATE_S)  # fmt: skip


def study_cost(
    *, todo: int, total: int, replicate_s: float, workers: int, entries: int, output: Path
) -> RunCost:
    """A study of ``total`` replicates, ``todo`` of them still to run, each ``replicate_s``
    s, on ``workers`` processes; ``entries`` = likelihoods x free parameters per replicate.
    Memory: the merged replicates; files: a part file per replicate and STUDY.nc."""
    part = PART_BYTES + PART_BYTES_PER_ENTRY * entries
    memory = 3.0 * total * part
    disk = ((output.parent, total * (max(part, FILE_BLOCK) + part)),)
    seconds = todo * replicate_s / max(1, workers)
    return RunCost(f"{todo} of {total} replicates of about {_duration(replicate_s)} on "
                   f"{workers} worker(s)", memory, seconds, disk)  # fmt: skip


def check_run(
    cost: RunCost, culprit: str, advice: str, *, long_s: float = LONG_SAMPLING_S,
    max_s: float = MAX_RUN_S,
) -> RunCost:  # fmt: skip
    """Refuse a run that cannot fit in memory, on its disk or in ``max_s`` (ConfigError:
    ``culprit``, the flags or keys that set its size, the estimate and ``advice``); warn
    about one longer than ``long_s``."""
    memory = available_memory()
    if not math.isfinite(cost.memory_bytes) or cost.memory_bytes > MEMORY_SHARE * memory:
        raise ConfigError(f"{culprit}: {cost.describe()}: more than the {_bytes(memory)} of "
                          f"memory available; {advice}")  # fmt: skip
    need: dict[Path, float] = {}
    for folder, size in cost.disk:
        need[folder] = need.get(folder, 0.0) + size
    for folder, size in need.items():
        free = free_disk(folder)
        if size > free:
            raise ConfigError(
                f"{culprit}: {cost.describe()}: its files need {_bytes(size)}, more than the "
                f"{_bytes(free)} free in '{folder}'; {advice}"
            )
    if cost.seconds > max_s:
        raise ConfigError(f"{culprit}: {cost.describe()}: longer than the limit of "
                          f"{_duration(max_s)}; {advice}")  # fmt: skip
    if cost.seconds > long_s:
        warnings.warn(f"a long run: {cost.describe()} ({culprit})", stacklevel=2)
    return cost
