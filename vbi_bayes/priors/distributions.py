"""Prior distributions of the free parameters, and their TOML / command-line specs.

Every prior is a frozen dataclass whose fields are its parameters, in the order of the
command-line form (``"truncnormal:mu:sigma:lower:upper"``) and with the names of the TOML
keys (``{dist = "truncnormal", mu = 1, sigma = 0.1, lower = 0.5, upper = 1.5}``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, ClassVar, overload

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

    def sample(
        self, rng: np.random.Generator, size: int | tuple[int, ...] | None = None
    ) -> np.ndarray | float:
        """Independent draws (shape `size`) using the generator `rng`."""
        raise NotImplementedError

    def cdf(self, x: np.ndarray | float) -> np.ndarray:
        """Cumulative distribution function at x (any shape): 0 below, 1 above the support."""
        x = np.asarray(x, dtype=float)
        lo, hi = self.support
        inside = (x > lo) & (x < hi)
        safe = np.where(inside, x, self._inside_point())
        return np.where(inside, self._cdf_inside(safe), np.where(x >= hi, 1.0, 0.0))

    def _cdf_inside(self, x: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def ppf(self, u: np.ndarray | float) -> np.ndarray:
        """Inverse of `cdf` (the quantile function) at u in [0, 1] (any shape), NaN outside.

        It maps uniform draws to draws of the prior (the prior transform of nested sampling).
        Results are clipped to the support so that rounding never leaves it.
        """
        u = np.asarray(u, dtype=float)
        valid = (u >= 0.0) & (u <= 1.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            x = self._ppf_valid(np.where(valid, u, 0.5))
        lo, hi = self.support
        return np.where(valid, np.clip(x, lo, hi), np.nan)

    def _ppf_valid(self, u: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def to_spec(self) -> dict[str, Any]:
        """Return the TOML form: ``{"dist": ..., <parameter>: value, ...}``."""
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
        """The closed interval (lower, upper)."""
        return self.lower, self.upper

    def _logpdf_inside(self, x: np.ndarray) -> np.ndarray:
        return np.full_like(x, -math.log(self.upper - self.lower))

    def sample(
        self, rng: np.random.Generator, size: int | tuple[int, ...] | None = None
    ) -> np.ndarray | float:
        """Draw uniformly on [lower, upper] (shape `size`) with the generator `rng`."""
        return rng.uniform(self.lower, self.upper, size)

    def _cdf_inside(self, x: np.ndarray) -> np.ndarray:
        return (x - self.lower) / (self.upper - self.lower)

    def _ppf_valid(self, u: np.ndarray) -> np.ndarray:
        return self.lower + u * (self.upper - self.lower)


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
        """The closed interval (lower, upper)."""
        return self.lower, self.upper

    def _logpdf_inside(self, x: np.ndarray) -> np.ndarray:
        return -np.log(x) - math.log(math.log(self.upper / self.lower))

    def sample(
        self, rng: np.random.Generator, size: int | tuple[int, ...] | None = None
    ) -> np.ndarray | float:
        """Draw exp(uniform on [log lower, log upper]) (shape `size`) with the generator `rng`."""
        return np.exp(rng.uniform(math.log(self.lower), math.log(self.upper), size))

    def _cdf_inside(self, x: np.ndarray) -> np.ndarray:
        return np.log(x / self.lower) / math.log(self.upper / self.lower)

    def _ppf_valid(self, u: np.ndarray) -> np.ndarray:
        return self.lower * np.exp(u * math.log(self.upper / self.lower))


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
        """The whole real line (-inf, inf)."""
        return -math.inf, math.inf

    def _logpdf_inside(self, x: np.ndarray) -> np.ndarray:
        z = (x - self.mu) / self.sigma
        return -0.5 * z**2 - math.log(self.sigma) - _LOG_SQRT_2PI

    def sample(
        self, rng: np.random.Generator, size: int | tuple[int, ...] | None = None
    ) -> np.ndarray | float:
        """Draw from the normal (shape `size`) with the generator `rng`."""
        return rng.normal(self.mu, self.sigma, size)

    def _cdf_inside(self, x: np.ndarray) -> np.ndarray:
        return special.ndtr((x - self.mu) / self.sigma)

    def _ppf_valid(self, u: np.ndarray) -> np.ndarray:
        return self.mu + self.sigma * special.ndtri(u)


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
        """The half-line (0, inf), 0 included."""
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

    def sample(
        self, rng: np.random.Generator, size: int | tuple[int, ...] | None = None
    ) -> np.ndarray | float:
        """Draw median * exp(normal(0, sigma)) (shape `size`) with the generator `rng`."""
        return self.median * np.exp(rng.normal(0.0, self.sigma, size))

    def _cdf_inside(self, x: np.ndarray) -> np.ndarray:
        return special.ndtr(np.log(x / self.median) / self.sigma)

    def _ppf_valid(self, u: np.ndarray) -> np.ndarray:
        return self.median * np.exp(self.sigma * special.ndtri(u))


@overload
def _log_normal_mass(a: float, b: float) -> float: ...
@overload
def _log_normal_mass(a: float, b: np.ndarray) -> np.ndarray | float: ...
def _log_normal_mass(a: np.ndarray | float, b: np.ndarray | float) -> np.ndarray | float:
    """log(Phi(b) - Phi(a)) for a <= b (arrays or floats), accurate far out in either tail."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    # both in the upper tail: use the symmetry Phi(b) - Phi(a) = Phi(-a) - Phi(-b)
    upper = a > 0
    a, b = np.where(upper, -b, a), np.where(upper, -a, b)
    log_b, log_a = special.log_ndtr(b), special.log_ndtr(a)
    with np.errstate(divide="ignore", invalid="ignore"):
        # log_b == -inf: beyond float range, no mass at all
        out = np.where(log_b == -np.inf, -np.inf, log_b + np.log1p(-np.exp(log_a - log_b)))
    return float(out) if out.ndim == 0 else out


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
        self._require(
            math.isfinite(self._log_mass), "[lower, upper] holds no probability mass of the normal"
        )

    # Computed once per instance (cached_property writes the instance's __dict__ directly,
    # which a frozen dataclass allows); they are not fields, so not parameters of the spec.
    @functools.cached_property
    def _log_mass(self) -> float:
        # log of the normal's mass on [lower, upper]
        return _log_normal_mass(*self._standard_bounds())

    @functools.cached_property
    def _log_norm(self) -> float:
        return self._log_mass + math.log(self.sigma) + _LOG_SQRT_2PI

    def _standard_bounds(self) -> tuple[float, float]:
        return (self.lower - self.mu) / self.sigma, (self.upper - self.mu) / self.sigma

    @property
    def support(self) -> tuple[float, float]:
        """The closed interval (lower, upper)."""
        return self.lower, self.upper

    def _logpdf_inside(self, x: np.ndarray) -> np.ndarray:
        z = (x - self.mu) / self.sigma
        return -0.5 * z**2 - self._log_norm

    def sample(
        self, rng: np.random.Generator, size: int | tuple[int, ...] | None = None
    ) -> np.ndarray | float:
        """Draw from the truncated normal (shape `size`) with the generator `rng`."""
        # Imported here: scipy.stats takes about a second to import. Its sampler stays
        # accurate in the tails, where inverting Phi by hand would not.
        from scipy.stats import truncnorm

        a, b = self._standard_bounds()
        return truncnorm.rvs(a, b, self.mu, self.sigma, size=size, random_state=rng)

    def _cdf_inside(self, x: np.ndarray) -> np.ndarray:
        a, _ = self._standard_bounds()
        return np.exp(_log_normal_mass(a, (x - self.mu) / self.sigma) - self._log_mass)

    def _ppf_valid(self, u: np.ndarray) -> np.ndarray:
        # Phi(z) = Phi(a) + u (Phi(b) - Phi(a)), solved in log space so that bounds far in
        # the lower tail (Phi underflows) stay exact; bounds in the upper tail are mirrored.
        a, b = self._standard_bounds()
        mirrored = a > 0
        if mirrored:
            a, b, u = -b, -a, 1.0 - u
        log_phi = np.logaddexp(special.log_ndtr(a), np.log(u) + self._log_mass)
        z = special.ndtri_exp(np.minimum(log_phi, 0.0))
        return self.mu + self.sigma * (-z if mirrored else z)
