"""The 8-wide vector operations against NumPy, bit for bit, at offsets into one buffer."""

from __future__ import annotations

import numpy as np
from numba import njit

from vbi_bayes.noise.vector8 import WIDTH, data_pointer, vaxpy, vscale, vsquare_acc, vsub


@njit(cache=False)
def _apply(buf, a, w):
    p = data_pointer(buf)
    vscale(p, 4 * WIDTH, a, p, 0)  # row 4 = a row 0
    vaxpy(p, 5 * WIDTH, a, p, WIDTH, p, 2 * WIDTH)  # row 5 = a row 1 + row 2
    vsub(p, 6 * WIDTH, p, 2 * WIDTH, p, 3 * WIDTH)  # row 6 = row 2 - row 3
    vsquare_acc(p, 7 * WIDTH, p, 1, w)  # row 7 += (elements 1..8)^2 w: an unaligned offset


def test_vector_operations_equal_numpy():
    rng = np.random.default_rng(8)
    buf = rng.normal(size=(8, WIDTH))
    before = buf.copy()
    a, w = 1.7, 0.3
    _apply(buf, a, w)
    flat = before.ravel()
    np.testing.assert_array_equal(buf[4], a * before[0])
    np.testing.assert_array_equal(buf[5], a * before[1] + before[2])
    np.testing.assert_array_equal(buf[6], before[2] - before[3])
    np.testing.assert_array_equal(buf[7], before[7] + flat[1 : 1 + WIDTH] ** 2 * w)
    np.testing.assert_array_equal(buf[:4], before[:4])  # the sources are left alone
