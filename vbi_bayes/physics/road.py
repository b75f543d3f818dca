"""ISO 8608 road profiles (docs/model.md section 7).

The displacement PSD is G_d(n) = G_d(n0) (n / n0)^-2 with n0 = 0.1 cycle/m; class A has
G_d(n0) = 16e-6 m^3 and each next class four times the previous. A profile is a sum of
harmonics at equally spaced spatial frequencies over [n_min, n_max] with random phases:

    R(x) = w(x) sum_j sqrt(2 G_d(n_j) dn) cos(2 pi n_j (x - x_start) + phi_j)

w(x) is 0 up to x_start (where the front axle starts), rises as a half cosine over
`taper_length`, and is 1 after, so the vehicle starts at rest in static equilibrium.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

N0 = 0.1  # cycle/m, reference spatial frequency of ISO 8608
ROAD_CLASSES = "ABCDEFGH"
_CHUNK = 4096  # positions evaluated per block, to bound the (positions x harmonics) temporary


def iso8608_gd0(road_class: str) -> float:
    """G_d(n0) in m^3 of an ISO 8608 class (geometric mean of the class band)."""
    return 16e-6 * 4.0 ** ROAD_CLASSES.index(road_class)


@dataclass(frozen=True)
class RoadProfile:
    """A road elevation R(x) (m, positive up) with its slope dR/dx."""

    frequencies: np.ndarray  # n_j, cycle/m
    amplitudes: np.ndarray  # m
    phases: np.ndarray  # rad
    x_start: float
    taper_length: float

    @classmethod
    def smooth(cls) -> RoadProfile:
        z = np.zeros(0)
        return cls(z, z, z, 0.0, 0.0)

    @classmethod
    def iso8608(
        cls,
        road_class: str,
        seed: int,
        x_start: float,
        n_min: float = 0.01,
        n_max: float = 2.0,
        n_harmonics: int = 1000,
        taper_length: float = 5.0,
    ) -> RoadProfile:
        """Random ISO 8608 profile of class `road_class` ('A'..'H', or 'smooth')."""
        if road_class == "smooth":
            return cls.smooth()
        dn = (n_max - n_min) / n_harmonics
        n = n_min + (np.arange(n_harmonics) + 0.5) * dn
        gd = iso8608_gd0(road_class) * (n / N0) ** -2
        phases = np.random.default_rng(seed).uniform(0.0, 2.0 * np.pi, n_harmonics)
        return cls(n, np.sqrt(2.0 * gd * dn), phases, float(x_start), float(taper_length))

    def _taper(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = x - self.x_start
        if self.taper_length <= 0:
            return (s >= 0).astype(float), np.zeros_like(s)
        a = np.clip(s / self.taper_length, 0.0, 1.0)
        w = 0.5 * (1.0 - np.cos(np.pi * a))
        inside = (s > 0) & (s < self.taper_length)
        dw = np.where(inside, 0.5 * np.pi / self.taper_length * np.sin(np.pi * a), 0.0)
        return w, dw

    def evaluate(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Elevation R(x) and slope dR/dx at positions x (any shape)."""
        x = np.asarray(x, dtype=float)
        flat = x.ravel()
        value = np.zeros_like(flat)
        slope = np.zeros_like(flat)
        if self.frequencies.size:
            k = 2.0 * np.pi * self.frequencies
            for lo in range(0, flat.size, _CHUNK):
                arg = np.outer(flat[lo : lo + _CHUNK] - self.x_start, k) + self.phases
                value[lo : lo + _CHUNK] = np.cos(arg) @ self.amplitudes
                slope[lo : lo + _CHUNK] = -np.sin(arg) @ (self.amplitudes * k)
            w, dw = self._taper(flat)
            value, slope = w * value, w * slope + dw * value
        return value.reshape(x.shape), slope.reshape(x.shape)

    def evaluate_grid(
        self, x_first: float, dx: float, n: int, block: int = 64
    ) -> tuple[np.ndarray, np.ndarray]:
        """Elevation and slope on the uniform grid x_first + dx * arange(n).

        Same values as `evaluate`, much faster: within a block of `block` points every
        harmonic is its block-start phasor times a fixed rotation, so the sum over harmonics
        becomes one complex matrix product (no recurrence, so no accumulated round-off).
        """
        value = np.zeros(n)
        slope = np.zeros(n)
        if self.frequencies.size and n:
            k = 2.0 * np.pi * self.frequencies
            n_blocks = -(-n // block)
            starts = x_first - self.x_start + dx * block * np.arange(n_blocks)
            Z = self.amplitudes * np.exp(1j * (np.outer(starts, k) + self.phases))
            rotation = np.exp(1j * np.outer(k, dx * np.arange(block)))
            both = np.concatenate([Z, Z * (1j * k)]) @ rotation
            value = both[:n_blocks].real.ravel()[:n]
            slope = both[n_blocks:].real.ravel()[:n]
            w, dw = self._taper(x_first + dx * np.arange(n))
            value, slope = w * value, w * slope + dw * value
        return value, slope

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return self.evaluate(x)[0]
