"""Tests of the fast solver's banded path (vbi_bayes.identify.banded_kernel) on fine meshes,
against the full-matrix Newmark reference, SciPy's eigensolver, the modal path and a NumPy
evaluation of the objective."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from vbi_bayes.errors import DataError
from vbi_bayes.identify import banded_kernel as bk
from vbi_bayes.identify import fast_bridge as be
from vbi_bayes.identify.fast_bridge import (
    LANES,
    LoadTerms,
    MovingLoadCase,
    ResidualGrid,
    bridge_profiles,
    bridge_profiles_reference,
    mismatch_objective,
    mismatch_residual,
)
from vbi_bayes.physics.bridge import assemble_matrices

L, EI0, RHOA0, DT, SPEED, SPACING = 30.0, 1.56e11, 3000.0, 1e-3, 25.0, 3.0
N_STEPS = 700  # a fast vehicle: both axles cross 15 m, enough to excite and load every part


def rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def case_on(n_elements: int, n_steps: int = N_STEPS) -> MovingLoadCase:
    t = np.arange(n_steps) * DT
    x = np.stack([SPEED * t + 0.37, SPEED * t + 0.37 - SPACING])
    return MovingLoadCase.from_positions(x, L, n_elements, DT)


def random_sets(rng: np.random.Generator, n_sets: int, n_e: int) -> tuple[np.ndarray, ...]:
    EI = EI0 * rng.uniform(0.5, 1.5, (n_sets, n_e))
    rhoA = RHOA0 * rng.uniform(0.8, 1.2, (n_sets, n_e))
    zeta = rng.uniform(0.0, 0.05, n_sets)
    k_rot = np.where(
        rng.uniform(size=(n_sets, 2)) < 0.5, 0.0, 10.0 ** rng.uniform(8, 11, (n_sets, 2))
    )
    return EI, rhoA, zeta, k_rot


def test_path_is_chosen_by_the_mesh() -> None:
    assert not be.uses_banded_path(be.MODAL_MAX_ELEMENTS)
    assert be.uses_banded_path(be.MODAL_MAX_ELEMENTS + 1)
    assert be.MODAL_MAX_ELEMENTS <= be.MAX_MODES // 2


@pytest.mark.parametrize(("n_e", "tol"), [(40, 2e-10), (64, 1e-9)])
def test_fine_mesh_matches_the_reference(n_e: int, tol: float) -> None:
    """Per-element EI and rhoA, damping, support springs, batched loads: the banded path equals
    the full-matrix Newmark to the round-off of the reference's conditioning (measured 5e-11 at
    40 and 3e-10 at 64 elements on 3300 steps; docs/benchmarks.md)."""
    rng = np.random.default_rng(3)
    case = case_on(n_e)
    EI, rhoA, zeta, k_rot = random_sets(rng, 3, n_e)
    loads = 5e4 + 2e3 * rng.standard_normal((3, 2, N_STEPS))
    assert be.uses_banded_path(n_e)
    y = bridge_profiles(case, loads, EI, rhoA, zeta, k_rot)
    ref = bridge_profiles_reference(case, loads, EI, rhoA, zeta, k_rot)
    for s in range(3):
        assert rel(y[s], ref[s]) < tol
    assert np.max(np.abs(ref)) > 1e-4  # a real deflection (m), not a trivially zero one


def test_banded_path_equals_the_modal_path_on_a_coarse_mesh(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Two independent fast methods (modes + biquads, banded Newmark) on 8 elements."""
    rng = np.random.default_rng(5)
    case = case_on(8)
    EI, rhoA, zeta, k_rot = random_sets(rng, LANES + 3, 8)  # two groups, one padded
    loads = 5e4 + 2e3 * rng.standard_normal((2, N_STEPS))
    modal = bridge_profiles(case, loads, EI, rhoA, zeta, k_rot)
    monkeypatch.setattr(be, "uses_banded_path", lambda n: True)
    banded = bridge_profiles(case, loads, EI, rhoA, zeta, k_rot)
    assert rel(banded, modal) < 1e-11


@pytest.mark.parametrize(("n_e", "tol"), [(8, 3e-11), (64, 3e-7)])
def test_lowest_two_eigenvalues_match_scipy(n_e: int, tol: float) -> None:
    """SciPy's dense eigh(K, M) resolves lam_1 only to about eps lam_max / lam_1 relative (and
    so does any float64 assembly of K, whose entries cancel on smooth modes): 7e-12 at 8
    elements, 1e-8 at 64 (measured, 16 sets), hence the tolerances."""
    rng = np.random.default_rng(11)
    EI, rhoA, _, k_rot = random_sets(rng, LANES, n_e)
    EI[3, n_e // 3 : n_e // 2] *= 0.3  # a strong local loss: the modes are far from the sine start
    ke, me, dof, start = bk.banded_model_inputs(n_e, L)
    Kb = np.empty((2 * n_e, bk.BAND + 1, LANES))
    Mb = np.empty_like(Kb)
    bk._group_band_matrices(EI.T.copy(), rhoA.T.copy(), k_rot.T.copy(), ke, me, dof, Kb, Mb)
    lam, ok = np.empty((2, LANES)), np.ones(LANES)
    iterations = bk._lowest_two(Kb, Mb, start, lam, ok)
    assert np.all(ok == 1.0) and iterations < 30
    for v in range(LANES):
        K, M = assemble_matrices(EI[v], rhoA[v], L, *k_rot[v])
        # the banded storage holds exactly the assembled band
        for d in range(bk.BAND + 1):
            np.testing.assert_allclose(
                Kb[d:, d, v], np.diag(K, -d), rtol=0, atol=1e-14 * np.max(np.abs(K))
            )
        ref = scipy.linalg.eigh(K, M, eigvals_only=True, subset_by_index=(0, 1))
        np.testing.assert_allclose(lam[:, v], ref, rtol=tol)


def test_objective_residual_and_load_terms_on_the_banded_path() -> None:
    rng = np.random.default_rng(17)
    n_e, n_sets = 48, 5
    case = case_on(n_e)
    EI, rhoA, zeta, k_rot = random_sets(rng, n_sets, n_e)
    weight = rng.uniform(0.5, 1.5, (n_sets, 2, 2))
    signal = np.stack([np.full((2, N_STEPS), 4e4), 1e3 * rng.standard_normal((2, N_STEPS))], 1)
    terms = LoadTerms(weight, signal)
    n_grid = 300
    steps = rng.uniform(0, N_STEPS - 2, (2, n_grid))
    index = np.floor(steps).astype(np.int64)
    grid = ResidualGrid(
        e0=1e-4 * rng.standard_normal(n_grid), index=index,
        weight=np.stack([1 - (steps - index), steps - index], -1), sign=np.array([1.0, -1.0]),
        offset=0.25,
    )  # fmt: skip
    y = bridge_profiles(case, terms.dense(), EI, rhoA, zeta, k_rot)
    np.testing.assert_allclose(bridge_profiles(case, terms, EI, rhoA, zeta, k_rot), y, rtol=1e-13,
                               atol=1e-13 * np.max(np.abs(y)))  # fmt: skip
    e = np.array(np.broadcast_to(grid.e0, (n_sets, n_grid)))
    for i in range(2):
        e -= grid.sign[i] * (grid.weight[i, :, 0] * y[:, i, index[i]]
                             + grid.weight[i, :, 1] * y[:, i, index[i] + 1])  # fmt: skip
    res = mismatch_residual(case, terms, EI, rhoA, zeta, grid, k_rot)
    np.testing.assert_allclose(res, e, rtol=1e-12, atol=1e-12 * np.max(np.abs(e)))
    J = mismatch_objective(case, terms, EI, rhoA, zeta, grid, k_rot)
    np.testing.assert_allclose(J, 0.25 + np.sum(e * e, axis=1), rtol=1e-12)


def test_non_physical_sets_on_the_banded_path_leave_the_others() -> None:
    rng = np.random.default_rng(19)
    n_e = 40
    case = case_on(n_e, 200)
    EI, rhoA, zeta, _ = random_sets(rng, 4, n_e)
    loads = np.full((2, 200), 5e4)
    good = bridge_profiles(case, loads, EI, rhoA, zeta)
    EIx, rhoAx, zetax = EI.copy(), rhoA.copy(), zeta.copy()
    EIx[1, 7] = -1.0
    rhoAx[2, 0] = np.nan
    y = bridge_profiles(case, loads, EIx, rhoAx, zetax)
    assert np.all(np.isnan(y[[1, 2]]))
    np.testing.assert_array_equal(y[[0, 3]], good[[0, 3]])


def test_fixed_load_on_a_fine_mesh_settles_to_the_static_deflection() -> None:
    """A constant load at mid-span with heavy damping: y -> K^-1 F (independent of Newmark)."""
    n_e, n_steps = 64, 4000
    case = MovingLoadCase.from_positions(np.full((1, n_steps), 0.5 * L), L, n_e, DT)
    EI = np.full((1, n_e), EI0)
    rhoA = np.full((1, n_e), RHOA0)
    y = bridge_profiles(case, np.full((1, n_steps), 1e5), EI, rhoA, np.array([0.9]))
    static = -1e5 * L**3 / (48 * EI0)  # mid-span deflection of a simply supported beam
    assert abs(y[0, 0, -1] / static - 1.0) < 1e-6


def test_too_many_elements_is_refused() -> None:
    n_e = be.MAX_ELEMENTS + 1
    case = MovingLoadCase.from_positions(np.full((1, 5), 5.0), L, n_e, DT)
    with pytest.raises(DataError, match="n_elements"):
        bridge_profiles(case, np.ones((1, 5)), np.full((1, n_e), EI0), np.full((1, n_e), RHOA0),
                        np.array([0.02]))  # fmt: skip
