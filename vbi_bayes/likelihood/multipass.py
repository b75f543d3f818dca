"""Several passes over one bridge in one likelihood: log L(theta) = sum_k log L_k(theta_k).

Each pass k is its own `InverseProblem` (its accelerations, speed and vehicle) with its own
`Likelihood`; the bridge parameters (EI, EI_i, rhoA, rhoA_i, damping_ratio) are shared by
every pass, while what belongs to a pass stays its own: its free vehicle parameters and, with
``sigma = "sample"``, its noise scale, named ``NAME@k`` (k = 1, 2, ...). The default
``sigma = None`` marginalises each pass's sigma analytically, so every pass brings its own
noise level without a parameter. Passes are independent given theta (independent sensor
noise), so the sum is the exact joint log-likelihood of the passes' inverse-map residuals.
What the passes share beyond the bridge, the road, enters with a `cross_pass` term
(`likelihood.cross_pass`): log p(d | e) of the passes' mean roads' differences, added to the
sum, which makes it the joint log-likelihood of both.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from vbi_bayes.errors import ConfigError
from vbi_bayes.identify.parameters import parameter_batch
from vbi_bayes.likelihood.base import Likelihood
from vbi_bayes.likelihood.registry import make_likelihood
from vbi_bayes.threads import run_tasks, threads

__all__ = ["HyperColumns", "MultiPassLikelihood", "pass_name", "problems_from_datasets"]


def problems_from_datasets(
    datasets: Sequence, free: Sequence[str], model=None, solver: str = "fast"
) -> list:
    """One `InverseProblem` per dataset: under ``model`` (the nominal parameters of every
    pass) or, when None, under the model each dataset was simulated with."""
    from vbi_bayes.identify.inverse import InverseProblem, Measurement
    from vbi_bayes.io import dataset_model, dataset_source
    from vbi_bayes.physics.vehicle import build_vehicle

    problems = []
    for ds in datasets:
        source = dataset_source(ds)
        nominal = model if model is not None else dataset_model(ds, source)
        channels = build_vehicle(nominal.vehicle).dof_names
        measurement = Measurement.from_dataset(ds, channels, source)
        problems.append(InverseProblem(measurement, nominal, free, solver=solver))
    return problems


def pass_name(name: str, k: int) -> str:
    """The name of pass k's own parameter (k 1-based): ``k_s1@2``, ``sigma@3``."""
    return f"{name}@{k}"


class MultiPassLikelihood:
    """The summed log-likelihood of passes that share the bridge parameters.

    likelihoods: one per pass, each over an `InverseProblem` with the same free bridge
    parameters (same names, same order) and the same nominal bridge (a multiplier must mean
    the same EI in every pass). ``names``: the shared bridge names, then each pass's own.
    """

    def __init__(self, likelihoods: Sequence[Likelihood], cross_pass=None):
        self.passes = tuple(likelihoods)
        self.cross_pass = cross_pass  # a CrossPassTerm over these passes' problems, or None
        if not self.passes:
            raise ConfigError("a multi-pass likelihood needs at least one pass")
        first = self.passes[0].problem.space
        self.shared = first.bridge_names
        names = list(self.shared)
        columns = []
        for k, lik in enumerate(self.passes, 1):
            space = lik.problem.space
            if space.bridge_names != self.shared:
                raise ConfigError(
                    f"pass {k}: free bridge parameters ({', '.join(space.bridge_names)}) differ "
                    f"from pass 1's ({', '.join(self.shared)}); the bridge is shared"
                )
            if space.model.bridge != first.model.bridge:
                raise ConfigError(
                    f"pass {k}: its nominal [bridge] differs from pass 1's "
                    f"({space.model.source} vs {first.model.source}); give every pass the same "
                    "nominal bridge, so that a multiplier means the same EI in every pass"
                )
            index = []
            for name in lik.names:
                if name in self.shared:
                    index.append(self.shared.index(name))
                else:
                    names.append(pass_name(name, k))
                    index.append(len(names) - 1)
            columns.append(np.array(index, dtype=int))
        self.names: tuple[str, ...] = tuple(names)
        self._columns = tuple(columns)
        # each pass's inverse-map parameters among its likelihood's (no sigma column)
        self._road_columns = tuple(
            cols[[lik.names.index(n) for n in lik.problem.space.names]]
            for lik, cols in zip(self.passes, self._columns, strict=True)
        )

    @classmethod
    def from_problems(
        cls, problems: Sequence, kind: str = "whitened", sigma: float | str | None = None
    ) -> MultiPassLikelihood:
        """One likelihood of ``kind`` (`make_likelihood`) per `InverseProblem`."""
        return cls([make_likelihood(kind, p, sigma) for p in problems])

    @property
    def ndim(self) -> int:
        return len(self.names)

    @property
    def n_passes(self) -> int:
        return len(self.passes)

    def pass_theta(self, theta: np.ndarray, k: int) -> np.ndarray:
        """Pass k's own parameter sets (k 1-based) from a batch of joint sets."""
        return self._as_batch(theta)[:, self._columns[k - 1]]

    def per_pass(self, theta: np.ndarray) -> np.ndarray:
        """(n_passes, n_sets) log-likelihood of each pass."""
        theta = self._as_batch(theta)
        pairs = list(zip(self.passes, self._columns, strict=True))
        # The passes side by side on the threads (their kernels release the GIL): emcee's
        # batches of a few dozen sets are too short for `threads.map_batch` to cut, while 100
        # passes are 100 independent pieces. Each pass is evaluated alone whatever the
        # grouping, so the numbers do not depend on the thread count.
        groups = np.array_split(np.arange(len(pairs)), min(threads(), len(pairs)))

        def run(group: np.ndarray) -> list[np.ndarray]:
            return [pairs[k][0](theta[:, pairs[k][1]]) for k in group]

        parts = run_tasks([lambda g=g: run(g) for g in groups])
        return np.stack([ll for part in parts for ll in part])

    def __call__(self, theta: np.ndarray) -> np.ndarray:
        """(n_sets,) sum over the passes (and the cross-pass term); -inf where any is."""
        total = np.sum(self.per_pass(theta), axis=0)
        if self.cross_pass is not None:
            theta = self._as_batch(theta)
            total = total + self.cross_pass([theta[:, c] for c in self._road_columns])
        return total

    def _as_batch(self, theta: np.ndarray) -> np.ndarray:
        return parameter_batch(theta, self.names)

    def describe(self) -> str:
        cross = "" if self.cross_pass is None else f" + {self.cross_pass.describe()}"
        return f"{self.n_passes} passes, each {self.passes[0].describe()}{cross}"


class HyperColumns:
    """A likelihood over its own columns followed by columns it does not depend on (a
    population prior's hyper-parameters, `priors.hierarchical`): theta's first
    ``likelihood.ndim`` columns are passed on, the rest dropped."""

    def __init__(self, likelihood: MultiPassLikelihood, hyper: Sequence[str]):
        self.likelihood = likelihood
        self.names: tuple[str, ...] = (*likelihood.names, *hyper)

    @property
    def ndim(self) -> int:
        return len(self.names)

    def __call__(self, theta: np.ndarray) -> np.ndarray:
        return self.likelihood(self.inner(theta))

    def inner(self, theta: np.ndarray) -> np.ndarray:
        """The wrapped likelihood's columns of a batch of joint sets."""
        return parameter_batch(theta, self.names)[:, : self.likelihood.ndim]

    @property
    def passes(self) -> tuple[Likelihood, ...]:
        """The passes' likelihoods (the model checks read each pass's innovations)."""
        return self.likelihood.passes

    def pass_theta(self, theta: np.ndarray, k: int) -> np.ndarray:
        """Pass k's own parameter sets (k 1-based) from a batch of joint sets."""
        return self.likelihood.pass_theta(self.inner(theta), k)

    def describe(self) -> str:
        return f"{self.likelihood.describe()}, population hyper-parameters " + ", ".join(
            self.names[self.likelihood.ndim :]
        )
