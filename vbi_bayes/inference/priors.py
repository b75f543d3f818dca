"""Prior distributions of the free parameters, and their TOML / command-line specs.

Every prior is a frozen dataclass whose fields are its parameters, in the order of the
command-line form (``"truncnormal:mu:sigma:lower:upper"``) and with the names of the TOML
keys (``{dist = "truncnormal", mu = 1, sigma = 0.1, lower = 0.5, upper = 1.5}``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator, Mapping
from typing import Any, ClassVar

import numpy as np
from scipy import special

from vbi_bayes.errors import ConfigError

_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)
#: Smallest width of a normal prior relative to its location (max(1, |mu|)): a narrower one
#: cannot be told from a point in double precision, and its density overflows.
MIN_RELATIVE_SIGMA = 1e-12


def _sigma_ok(sigma: float, location: float) -> bool:
    return sigma >= MIN_RELATIVE_SIGMA * max(1.0, abs(location))


@dataclasses.dataclass(frozen=True)
class Prior:
    """Base class of one-dimensional priors (normalised densities)."""

    dist: ClassVar[str] = ""

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            # bool is an int subclass: `lower = true` in TOML is surely a mistake.
            if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
                raise ConfigError(f"{self.dist}: {field.name} must be a number (got {value!r})")
            value = float(value)
            if not math.isfinite(value):
                raise ConfigError(f"{self.dist}: {field.name} must be finite (got {value})")
            object.__setattr__(self, field.name, value)
        self._validate()

    def _validate(self) -> None:
        """Check the parameter values; raise ConfigError naming the culprit."""

    def _require(self, ok: bool, message: str) -> None:
        if not ok:
            raise ConfigError(f"{self.dist}: {message}")

    @property
    def support(self) -> tuple[float, float]:
        """Closed interval (lo, hi) outside which the density is zero."""
        raise NotImplementedError

    def logpdf(self, x: np.ndarray | float) -> np.ndarray:
        """Log density at x (any shape), -inf outside the support."""
        x = np.asarray(x, dtype=float)
        lo, hi = self.support
        inside = (x >= lo) & (x <= hi)
        # Evaluate on a safe dummy value outside the support so logs of <= 0 never warn.
        safe = np.where(inside, x, self._inside_point())
        return np.where(inside, self._logpdf_inside(safe), -np.inf)

    def _inside_point(self) -> float:
        lo, hi = self.support
        if math.isfinite(lo) and math.isfinite(hi):
            return 0.5 * (lo + hi)
        return hi - 1.0 if math.isfinite(hi) else lo + 1.0 if math.isfinite(lo) else 0.0

    def _logpdf_inside(self, x: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def sample(self, rng: np.random.Generator, size: int | tuple[int, ...] | None = None):
        """Independent draws (shape `size`) using the generator `rng`."""
        raise NotImplementedError

    def to_spec(self) -> dict[str, Any]:
        """The TOML form: ``{"dist": ..., <parameter>: value, ...}``."""
        return {"dist": self.dist, **dataclasses.asdict(self)}

    @classmethod
    def parameter_names(cls) -> tuple[str, ...]:
        """Names of the parameters, in command-line order."""
        return tuple(field.name for field in dataclasses.fields(cls))


@dataclasses.dataclass(frozen=True)
class Uniform(Prior):
    """Uniform on [lower, upper]."""

    lower: float
    upper: float
    dist: ClassVar[str] = "uniform"

    def _validate(self) -> None:
        self._require(
            self.lower < self.upper, f"lower must be < upper (got {self.lower}, {self.upper})"
        )

    @property
    def support(self) -> tuple[float, float]:
        return self.lower, self.upper

    def _logpdf_inside(self, x: np.ndarray) -> np.ndarray:
        return np.full_like(x, -math.log(self.upper - self.lower))

    def sample(self, rng: np.random.Generator, size=None):
        return rng.uniform(self.lower, self.upper, size)


@dataclasses.dataclass(frozen=True)
class LogUniform(Prior):
    """Density proportional to 1/x on [lower, upper], 0 < lower < upper."""

    lower: float
    upper: float
    dist: ClassVar[str] = "loguniform"

    def _validate(self) -> None:
        self._require(self.lower > 0, f"lower must be > 0 (got {self.lower})")
        self._require(
            self.lower < self.upper, f"lower must be < upper (got {self.lower}, {self.upper})"
        )

    @property
    def support(self) -> tuple[float, float]:
        return self.lower, self.upper

    def _logpdf_inside(self, x: np.ndarray) -> np.ndarray:
        return -np.log(x) - math.log(math.log(self.upper / self.lower))

    def sample(self, rng: np.random.Generator, size=None):
        return np.exp(rng.uniform(math.log(self.lower), math.log(self.upper), size))


@dataclasses.dataclass(frozen=True)
class Normal(Prior):
    """Normal with mean mu and standard deviation sigma."""

    mu: float
    sigma: float
    dist: ClassVar[str] = "normal"

    def _validate(self) -> None:
        self._require(self.sigma > 0, f"sigma must be > 0 (got {self.sigma})")
        self._require(
            _sigma_ok(self.sigma, self.mu),
            f"sigma must be >= {MIN_RELATIVE_SIGMA:g} x max(1, |mu|) (got {self.sigma})",
        )

    @property
    def support(self) -> tuple[float, float]:
        return -math.inf, math.inf

    def _logpdf_inside(self, x: np.ndarray) -> np.ndarray:
        z = (x - self.mu) / self.sigma
        return -0.5 * z**2 - math.log(self.sigma) - _LOG_SQRT_2PI

    def sample(self, rng: np.random.Generator, size=None):
        return rng.normal(self.mu, self.sigma, size)


@dataclasses.dataclass(frozen=True)
class LogNormal(Prior):
    """log(x) is normal with mean log(median) and standard deviation sigma."""

    median: float
    sigma: float
    dist: ClassVar[str] = "lognormal"

    def _validate(self) -> None:
        self._require(self.median > 0, f"median must be > 0 (got {self.median})")
        self._require(self.sigma > 0, f"sigma must be > 0 (got {self.sigma})")
        self._require(
            _sigma_ok(self.sigma, 1.0),
            f"sigma must be >= {MIN_RELATIVE_SIGMA:g} (got {self.sigma})",
        )

    @property
    def support(self) -> tuple[float, float]:
        # The density vanishes at 0, so including it in the closed interval is harmless.
        return 0.0, math.inf

    def _inside_point(self) -> float:
        return self.median

    def _logpdf_inside(self, x: np.ndarray) -> np.ndarray:
        positive = x > 0
        log_x = np.log(np.where(positive, x, self.median))
        z = (log_x - math.log(self.median)) / self.sigma
        return np.where(
            positive, -0.5 * z**2 - log_x - math.log(self.sigma) - _LOG_SQRT_2PI, -np.inf
        )

    def sample(self, rng: np.random.Generator, size=None):
        return self.median * np.exp(rng.normal(0.0, self.sigma, size))


def _log_normal_mass(a: float, b: float) -> float:
    """log(Phi(b) - Phi(a)) for a < b, accurate far out in either tail."""
    if a > 0:  # both in the upper tail: use the symmetry Phi(b) - Phi(a) = Phi(-a) - Phi(-b)
        a, b = -b, -a
    log_b, log_a = special.log_ndtr(b), special.log_ndtr(a)
    if log_b == -np.inf:  # beyond float range: no mass at all
        return -math.inf
    return float(log_b + np.log1p(-np.exp(log_a - log_b)))


@dataclasses.dataclass(frozen=True)
class TruncatedNormal(Prior):
    """Normal(mu, sigma) restricted to [lower, upper] and renormalised."""

    mu: float
    sigma: float
    lower: float
    upper: float
    dist: ClassVar[str] = "truncnormal"

    def _validate(self) -> None:
        self._require(self.sigma > 0, f"sigma must be > 0 (got {self.sigma})")
        self._require(
            _sigma_ok(self.sigma, self.mu),
            f"sigma must be >= {MIN_RELATIVE_SIGMA:g} x max(1, |mu|) (got {self.sigma})",
        )
        self._require(
            self.lower < self.upper, f"lower must be < upper (got {self.lower}, {self.upper})"
        )
        log_mass = _log_normal_mass(*self._standard_bounds())
        self._require(
            math.isfinite(log_mass), "[lower, upper] holds no probability mass of the normal"
        )
        object.__setattr__(self, "_log_norm", log_mass + math.log(self.sigma) + _LOG_SQRT_2PI)

    def _standard_bounds(self) -> tuple[float, float]:
        return (self.lower - self.mu) / self.sigma, (self.upper - self.mu) / self.sigma

    @property
    def support(self) -> tuple[float, float]:
        return self.lower, self.upper

    def _logpdf_inside(self, x: np.ndarray) -> np.ndarray:
        z = (x - self.mu) / self.sigma
        return -0.5 * z**2 - self._log_norm

    def sample(self, rng: np.random.Generator, size=None):
        # Imported here: scipy.stats takes about a second to import. Its sampler stays
        # accurate in the tails, where inverting Phi by hand would not.
        from scipy.stats import truncnorm

        a, b = self._standard_bounds()
        return truncnorm.rvs(a, b, self.mu, self.sigma, size=size, random_state=rng)


DISTRIBUTIONS: dict[str, type[Prior]] = {
    cls.dist: cls for cls in (Uniform, LogUniform, Normal, LogNormal, TruncatedNormal)
}


def _parse_spec(spec: Mapping[str, Any] | str) -> Prior:
    if isinstance(spec, str):
        dist, *fields = (part.strip() for part in spec.split(":"))
    elif isinstance(spec, Mapping):
        if "dist" not in spec:
            raise ConfigError("missing key 'dist'")
        dist, values = spec["dist"], {k: v for k, v in spec.items() if k != "dist"}
    else:
        raise ConfigError(f"expected a table or a 'dist:value:...' string, got {spec!r}")
    cls = DISTRIBUTIONS.get(dist) if isinstance(dist, str) else None
    if cls is None:
        raise ConfigError(f"unknown distribution {dist!r} (valid: {', '.join(DISTRIBUTIONS)})")
    names = cls.parameter_names()
    if isinstance(spec, str):
        if len(fields) != len(names):
            raise ConfigError(
                f"{dist!r} takes {len(names)} values ({dist}:{':'.join(names)}), "
                f"got {len(fields)} in {spec!r}"
            )
        try:
            values = dict(zip(names, map(float, fields), strict=True))
        except ValueError:
            raise ConfigError(f"values must be numbers in {spec!r}") from None
    for key in values:
        if key not in names:
            raise ConfigError(f"unknown key {key!r} for {dist} (valid: {', '.join(names)})")
    for key in names:
        if key not in values:
            raise ConfigError(f"missing key {key!r} for {dist}")
    return cls(**values)


def prior_from_spec(name: str, spec: Mapping[str, Any] | str | Prior) -> Prior:
    """Build the prior of parameter `name` from its TOML table or CLI string form.

    A `Prior` instance is returned as it is. Raises ConfigError naming `name`.
    """
    if isinstance(spec, Prior):
        return spec
    try:
        return _parse_spec(spec)
    except ConfigError as err:
        raise ConfigError(f"prior for {name!r}: {err}") from None


class PriorSet(Mapping[str, Prior]):
    """Independent priors of the free parameters, in a fixed order (the columns of theta)."""

    def __init__(self, priors: Mapping[str, Prior | Mapping[str, Any] | str]) -> None:
        if not priors:
            raise ConfigError("priors: at least one free parameter is needed")
        self._priors: dict[str, Prior] = {}
        for name, spec in priors.items():
            if not isinstance(name, str) or not name:
                raise ConfigError(f"priors: parameter names must be non-empty strings ({name!r})")
            self._priors[name] = prior_from_spec(name, spec)

    @classmethod
    def from_spec(cls, spec: Mapping[str, Mapping[str, Any] | str]) -> PriorSet:
        """Inverse of `to_spec`."""
        return cls(spec)

    def __getitem__(self, name: str) -> Prior:
        return self._priors[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._priors)

    def __len__(self) -> int:
        return len(self._priors)

    def __repr__(self) -> str:
        inner = ", ".join(f"{name!r}: {prior!r}" for name, prior in self._priors.items())
        return f"PriorSet({{{inner}}})"

    @property
    def names(self) -> tuple[str, ...]:
        """Parameter names in column order."""
        return tuple(self._priors)

    @property
    def ndim(self) -> int:
        """Number of free parameters."""
        return len(self._priors)

    @property
    def support(self) -> tuple[np.ndarray, np.ndarray]:
        """Arrays (lo, hi) of shape (ndim,)."""
        lo, hi = zip(*(prior.support for prior in self._priors.values()), strict=True)
        return np.array(lo), np.array(hi)

    def logpdf(self, theta: np.ndarray) -> np.ndarray:
        """Joint log density of the rows of theta (..., ndim) -> (...)."""
        theta = np.asarray(theta, dtype=float)
        if theta.shape[-1:] != (self.ndim,):
            raise ValueError(f"theta must have {self.ndim} columns, got shape {theta.shape}")
        return sum(
            (prior.logpdf(theta[..., i]) for i, prior in enumerate(self._priors.values())),
            start=np.zeros(theta.shape[:-1]),
        )

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n joint draws, shape (n, ndim)."""
        return np.column_stack([prior.sample(rng, n) for prior in self._priors.values()])

    def to_spec(self) -> dict[str, dict[str, Any]]:
        """``{name: prior.to_spec()}``, JSON- and TOML-serialisable."""
        return {name: prior.to_spec() for name, prior in self._priors.items()}
