"""The whitened likelihood through damped tyres whose filters change from set to set (c_u
free): banded per set, as with vehicle parameters free (`noise.banded`), instead of a
time-varying Kalman filter per vehicle (`noise.varying`, ~20 ms a set).

Through a damped tyre each axle's input profile is the IIR filter A_i u_i = B_i x_i of
x_i = g_i / k_i (`physics.newmark.tyre_filter_coefficients`: A_i = 1 - rho_i q^-1, B_i four
taps; rho_i = 0, B_i = 1 for a spring-only tyre). On the uniform grid (both axles one sample
per grid point) the filters commute with the rear axle's interpolation, so that

    s_g = (A_1 A_2 e)_{g+2} = (A_2 B_1 x_1)[k_1 + 2 + g] - sum_t c_t (A_1 B_2 x_2)[k_2 + 2 + g + t]

is a finite combination of each axle's x: the residual of a spring-only layout whose taps are
the filters' (front: A_2 B_1, five taps; rear: c * A_1 B_2). `noise.banded`'s factorisation and
compiled filter apply as they are, with the covariance of s per set from a Gram tensor of
single-tap bases (once per likelihood) contracted with the set's taps and contact
coefficients. s is e less its first two to four grid points (two where the grid starts at least two
samples into the record, so that s reads recorded samples only), through a unit lower-
triangular map: Q and logdet are those of the exact Gaussian density of s (the dropped points
carry the filters' states at the grid's start; what they say of the parameters is negligible
against thousands of points). `tests/unit/likelihood/test_tyre_likelihood.py` checks the
density against a dense Gaussian of s built by brute force.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vbi_bayes.errors import DataError
from vbi_bayes.noise.banded import _MAX_BAND, STEADY_TOLERANCE, _axle_basis, banded_filter_batch
from vbi_bayes.noise.layout import NoiseLayout
from vbi_bayes.physics.newmark import TYRE_FILTER_STEPS, tyre_filter_coefficients

#: Taps of B (the tyre filter's numerator) and of A_1 A_2 (the residual's transform).
_B_TAPS = TYRE_FILTER_STEPS + 1


def tyre_taps(tau: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(rho, b): per set and axle, the pole (n_sets, n_axles) and B's taps (n_sets, n_axles,
    4) of the tyre filter; rho = 0, b = (1, 0, 0, 0) where tau = 0 (a spring-only tyre)."""
    tau = np.asarray(tau, dtype=float)
    rho = np.zeros(tau.shape)
    b = np.zeros(tau.shape + (_B_TAPS,))
    b[..., 0] = 1.0
    for idx in zip(*np.nonzero(tau > 0.0), strict=True):
        bi, ai = tyre_filter_coefficients(float(tau[idx]), dt)
        b[idx], rho[idx] = bi, -ai[1]
    return rho, b


@dataclass(frozen=True)
class TyreBandedGram:
    """Inner products of single-tap bases of each axle (noise.banded's `_axle_basis`), so
    that the covariance of s for any taps is a contraction: per axle (L, L, 3, 3, head, head)
    flattened to (L L 9, head head)."""

    layout: NoiseLayout  # of s: its first x sample per axle, its points, p for the taps
    dropped: int  # the grid points of e that s leaves out
    front: np.ndarray
    rear: np.ndarray
    rear_taps: np.ndarray  # the map's rear interpolation weights c_t

    @classmethod
    def build(cls, layout: NoiseLayout) -> TyreBandedGram:
        taps = np.asarray(layout.rear_taps, dtype=float)
        n_front, n_rear = _B_TAPS + 1, taps.size + _B_TAPS  # A B: 5 taps; c * A B
        p = max(2, max(n_front, n_rear) + 1)
        if p > _MAX_BAND:
            raise DataError(f"whitened likelihood: at most {_MAX_BAND - 1 - _B_TAPS} rear-axle "
                            "taps with damped tyres")  # fmt: skip
        # s_g reads x from sample start + dropped - 2 + g - 2 on (A_1 A_2 has two delays, B
        # three more): at least 2 so that every sample is a recorded one (the grid may start
        # at the record's first sample).
        dropped = 2 + max(0, 2 - min(layout.front_start, layout.rear_start))
        shift = dropped - 4
        # The layout of s: the bandwidth is set by a placeholder of the longer axle's taps.
        s_layout = NoiseLayout(layout.dt, layout.front_start + shift, layout.rear_start + shift,
                               np.ones(p - 1), layout.n_grid - dropped)  # fmt: skip
        n = max(s_layout.front_start + n_front, s_layout.rear_start + n_rear) + s_layout.head + 1

        def gram(start: int, n_taps: int) -> np.ndarray:
            bases = np.stack([_axle_basis(start + m, np.ones(1), s_layout, n)
                              for m in range(n_taps)])  # (L, head, 3, n)  # fmt: skip
            g = np.einsum("mrxk,nsyk->mnxyrs", bases, bases)
            return g.reshape(n_taps * n_taps * 9, -1)

        return cls(s_layout, dropped, gram(s_layout.front_start, n_front),
                   gram(s_layout.rear_start, n_rear), taps)  # fmt: skip

    def taps(self, rho: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each axle's taps on x over the samples start + g + m (oldest first), per set:
        front reversed(A_2 B_1) (n_sets, 5), rear c * reversed(A_1 B_2) (n_sets, T + 4)."""
        n_sets = rho.shape[0]
        out = []
        for axle, other in ((0, 1), (1, 0)):
            ab = np.zeros((n_sets, _B_TAPS + 1))  # (1 - rho_other q^-1) B_axle
            ab[:, :-1] += b[:, axle]
            ab[:, 1:] -= rho[:, other, None] * b[:, axle]
            rev = ab[:, ::-1]
            if axle == 1:
                rev = np.stack([np.convolve(self.rear_taps, r) for r in rev])
            out.append(rev)
        return out[0], out[1]

    def covariance(self, h_front, h_rear, rho, b) -> tuple[np.ndarray, np.ndarray]:
        """Head block (n_sets, head, head) and stationary band (n_sets, p + 1) of Cov(t),
        t the second difference of s; h_front, h_rear (n_sets, n_channels, 3) as in
        `noise.banded.NoiseGram.covariance`."""
        head = 0.0
        for h, w, gram in zip((h_front, h_rear), self.taps(rho, b), (self.front, self.rear),
                              strict=True):  # fmt: skip
            hh = np.einsum("vcx,vcy->vxy", h, h)  # the axle's channels: independent noise
            ww = w[:, :, None] * w[:, None, :]
            z = (ww[:, :, :, None, None] * hh[:, None, None]).reshape(w.shape[0], -1)
            head = head + z @ gram
        G = self.layout.head
        head = np.ascontiguousarray(head.reshape(-1, G, G))
        p = self.layout.bandwidth
        return head, np.ascontiguousarray(head[:, 2, 2 : 3 + p])


def transformed_residual(e: np.ndarray, rho: np.ndarray, dropped: int = 2) -> np.ndarray:
    """s = (A_1 A_2 e)[dropped:] per set: e (n_sets, n_grid), rho (n_sets, 2)."""
    a1 = -(rho[:, 0] + rho[:, 1])[:, None]
    a2 = (rho[:, 0] * rho[:, 1])[:, None]
    d = dropped
    return e[:, d:] + a1 * e[:, d - 1 : -1] + a2 * e[:, d - 2 : e.shape[1] - 2]


def tyre_banded_terms(gram: TyreBandedGram, e, h_front, h_rear, tau, dt,
                      tol: float = STEADY_TOLERANCE):  # fmt: skip
    """(Q, logdet) of s per set, each set with its own contact coefficients h and tyre time
    constants tau (n_sets, 2); of n - gram.dropped values. Also returns, per set, the grid
    point of s where its factor froze. Q = inf where e is not finite."""
    rho, b = tyre_taps(tau, dt)
    heads, gammas = gram.covariance(h_front, h_rear, rho, b)
    s = transformed_residual(np.asarray(e, dtype=float), rho, gram.dropped)
    return banded_filter_batch(s, heads, gammas, tol)
