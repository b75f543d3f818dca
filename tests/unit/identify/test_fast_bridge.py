"""Tests of vbi_bayes.identify.fast_bridge: the modal-biquad engine against independent
references (plain Newmark on one oscillator, the full-matrix Newmark reference, NumPy's
eigensolver, a NumPy evaluation of the objective, and the static solution K^-1 F)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from vbi_bayes.errors import DataError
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
    newmark_biquad_coefficients,
)
from vbi_bayes.physics.bridge import assemble_matrices, evaluate_shapes, modal_analysis

# Paper bridge (docs/model.md section 4) and a two-axle vehicle 3 m long at 10 m/s.
L, NE, EI0, RHOA0, ZETA0 = 30.0, 6, 1.56e11, 3000.0, 0.02
DT, SPEED, SPACING = 1e-3, 10.0, 3.0
N_STEPS = 3301  # front axle enters at step 0, rear axle leaves at step 3300


def rel(a: np.ndarray, b: np.ndarray) -> float:
    """max |a - b| / max |b|."""
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def paper_case(n_steps: int = N_STEPS, dt: float = DT) -> MovingLoadCase:
    t = np.arange(n_steps) * dt
    return MovingLoadCase.from_positions(np.stack([SPEED * t, SPEED * t - SPACING]), L, NE, dt)


def noisy_loads(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    return 5e4 + 2e3 * rng.standard_normal(shape)


@pytest.fixture(scope="module")
def batch() -> dict[str, np.ndarray]:
    """8 sets with per-element random EI (0.5..1.5 x), per-set rhoA and zeta, batched loads,
    and their reference profiles (computed once: the reference takes about 0.4 s a set)."""
    rng = np.random.default_rng(7)
    n = 8
    EI = EI0 * rng.uniform(0.5, 1.5, (n, NE))
    rhoA = np.repeat(RHOA0 * rng.uniform(0.8, 1.2, (n, 1)), NE, axis=1)
    zeta = rng.uniform(0.0, 0.05, n)
    loads = noisy_loads(rng, (n, 2, N_STEPS))
    case = paper_case()
    ref = bridge_profiles_reference(case, loads, EI, rhoA, zeta)
    return {"EI": EI, "rhoA": rhoA, "zeta": zeta, "loads": loads, "ref": ref}


# ------------------------------------------------------------------ one mode: biquad == Newmark


def newmark_sdof(g: np.ndarray, omega: float, c: float, dt: float) -> np.ndarray:
    """Average-acceleration Newmark, acceleration form (docs/model.md section 6), from rest."""
    q = v = 0.0
    a = g[0]  # equation of motion at step 0
    out = np.zeros_like(g)
    A = 1.0 + 0.5 * dt * c + 0.25 * dt * dt * omega**2
    for k in range(1, g.size):
        a_new = (g[k] - c * (v + 0.5 * dt * a) - omega**2 * (q + dt * v + 0.25 * dt * dt * a)) / A
        q = q + dt * v + 0.25 * dt * dt * (a + a_new)
        v = v + 0.5 * dt * (a + a_new)
        a = a_new
        out[k] = q
    return out


@pytest.mark.parametrize(
    ("omega", "zeta"), [(63.7, 0.02), (2 * np.pi * 40.0, 0.0), (15500.0, 0.9), (9000.0, 1.7)]
)
def test_biquad_equals_newmark_on_one_mode(omega: float, zeta: float) -> None:
    rng = np.random.default_rng(1)
    g = 1.0 + rng.standard_normal(4000)
    dt = 1e-3
    c = 2.0 * zeta * omega
    b, a1, a2 = newmark_biquad_coefficients(np.array(omega), np.array(c), dt)
    q = np.zeros_like(g)
    q[1] = b * (g[1] + g[0])  # the start from rest with a_0 = g_0
    for k in range(2, g.size):
        q[k] = b * (g[k] + 2 * g[k - 1] + g[k - 2]) - a1 * q[k - 1] - a2 * q[k - 2]
    assert rel(q, newmark_sdof(g, omega, c, dt)) < 1e-12


# ------------------------------------------------------------------ modal analysis of the engine


def test_engine_modes_match_numpy_eigensolver() -> None:
    rng = np.random.default_rng(3)
    EI = EI0 * rng.uniform(0.5, 1.5, (LANES, NE))
    rhoA = RHOA0 * rng.uniform(0.5, 1.5, (LANES, NE))
    Kb, Mb = be._unit_element_matrices(NE, L)
    n = 2 * NE
    lam, Phi, ok = np.empty((n, LANES)), np.empty((n, n, LANES)), np.empty(LANES)
    be._group_modes(
        np.ascontiguousarray(EI.T), np.ascontiguousarray(rhoA.T), np.zeros((2, LANES)), Kb, Mb, lam,
        Phi, ok,
    )  # fmt: skip
    assert np.all(ok == 1.0)
    K, M = assemble_matrices(EI, rhoA, L)
    omega, _ = modal_analysis(K, M)
    for s in range(LANES):
        order = np.argsort(lam[:, s])
        assert rel(np.sqrt(lam[order, s]), omega[s]) < 1e-12
        P = Phi[:, order, s]
        assert np.max(np.abs(P.T @ M[s] @ P - np.eye(n))) < 1e-10
        assert rel(K[s] @ P, M[s] @ P * lam[order, s]) < 1e-10


# ------------------------------------------------------------------ profiles vs the reference


def test_paper_bridge_matches_reference() -> None:
    rng = np.random.default_rng(0)
    case = paper_case()
    loads = noisy_loads(rng, (2, N_STEPS))
    EI, rhoA, zeta = np.full((1, NE), EI0), np.full((1, NE), RHOA0), np.array([ZETA0])
    ref = bridge_profiles_reference(case, loads, EI, rhoA, zeta)
    fast = bridge_profiles(case, loads, EI, rhoA, zeta)
    assert fast.shape == ref.shape == (1, 2, N_STEPS)
    assert rel(fast, ref) < 1e-9
    # Sanity of the physics: downward loads deflect the bridge downward, by millimetres.
    assert 1e-4 < -ref.min() < 1e-2
    # Off the bridge the profile is exactly zero (rear axle before it enters).
    assert np.all(fast[0, 1, : int(SPACING / (SPEED * DT))] == 0.0)


def test_batch_with_per_element_EI_and_batched_loads(batch: dict[str, np.ndarray]) -> None:
    case = paper_case()
    fast = bridge_profiles(case, batch["loads"], batch["EI"], batch["rhoA"], batch["zeta"])
    for s in range(fast.shape[0]):
        assert rel(fast[s], batch["ref"][s]) < 1e-9


def test_grouping_padding_and_shared_loads() -> None:
    """A batch over several groups gives each set what it gets alone; shared loads equal
    the same loads repeated per set."""
    rng = np.random.default_rng(5)
    case = paper_case(n_steps=1200, dt=2e-3)
    n = LANES + 5
    EI = EI0 * rng.uniform(0.5, 1.5, (n, NE))
    rhoA, zeta = np.full((n, NE), RHOA0), np.full(n, ZETA0)
    loads = noisy_loads(rng, (2, case.n_steps))
    together = bridge_profiles(case, loads, EI, rhoA, zeta)
    repeated = bridge_profiles(case, np.broadcast_to(loads, (n, 2, case.n_steps)), EI, rhoA, zeta)
    np.testing.assert_array_equal(together, repeated)
    for s in (0, LANES - 1, LANES, n - 1):
        alone = bridge_profiles(case, loads, EI[s : s + 1], rhoA[s : s + 1], zeta[s : s + 1])
        np.testing.assert_allclose(together[s], alone[0], rtol=0, atol=1e-15 * np.abs(alone).max())
    ref = bridge_profiles_reference(case, loads, EI[n - 1 :], rhoA[n - 1 :], zeta[n - 1 :])
    assert rel(together[n - 1], ref[0]) < 1e-9


# ------------------------------------------------------------------ the fused objective


def make_grid(rng: np.random.Generator, n_sets: int | None) -> ResidualGrid:
    """Linear interpolation of each axle's profile at the times it passes x_j."""
    x = np.arange(0.37, 27.0, 0.05)
    t_steps = (x[None, :] + np.array([0.0, SPACING])[:, None]) / (SPEED * DT)
    index = np.floor(t_steps).astype(int)
    frac = t_steps - index
    weight = np.stack([1.0 - frac, frac], axis=-1)
    shape = (x.size,) if n_sets is None else (n_sets, x.size)
    return ResidualGrid(
        e0=1e-4 * rng.standard_normal(shape),
        index=index,
        weight=weight,
        sign=np.array([1.0, -1.0]),
        offset=2.5e-7,
    )


def numpy_residual(grid: ResidualGrid, profiles: np.ndarray) -> np.ndarray:
    e = np.array(np.broadcast_to(grid.e0, (profiles.shape[0], grid.n_grid)))
    for i in range(grid.index.shape[0]):
        idx = grid.index[i]
        y0 = profiles[:, i, idx]
        y1 = profiles[:, i, np.minimum(idx + 1, profiles.shape[-1] - 1)]
        e -= grid.sign[i] * (grid.weight[i, :, 0] * y0 + grid.weight[i, :, 1] * y1)
    return e


@pytest.mark.parametrize("per_set_e0", [False, True])
def test_objective_and_residual_match_numpy(batch: dict[str, np.ndarray], per_set_e0: bool) -> None:
    rng = np.random.default_rng(11)
    n = batch["EI"].shape[0]
    grid = make_grid(rng, n if per_set_e0 else None)
    args = (paper_case(), batch["loads"], batch["EI"], batch["rhoA"], batch["zeta"], grid)
    e_ref = numpy_residual(grid, batch["ref"])
    J_ref = grid.offset + np.sum(e_ref**2, axis=-1)
    # The residual is small against e0 where the bridge term matters: check both terms.
    assert np.max(np.abs(e_ref - grid.e0)) > 0.1 * np.max(np.abs(grid.e0))
    e = mismatch_residual(*args)
    J = mismatch_objective(*args)
    assert e.shape == (n, grid.n_grid) and J.shape == (n,)
    assert rel(e, e_ref) < 1e-9
    assert np.max(np.abs(J - J_ref) / J_ref) < 1e-9
    np.testing.assert_allclose(J, grid.offset + np.sum(e**2, axis=-1), rtol=1e-12)


def test_load_terms_equal_their_dense_loads(batch: dict[str, np.ndarray]) -> None:
    """Loads given as per-set weights of a few signals (formed per step in the kernel, as
    the vehicle-free inverse map passes them) against the same loads written out, and the
    reference profiles of those loads."""
    rng = np.random.default_rng(17)
    n = batch["EI"].shape[0]
    case = paper_case()
    signal = np.stack([noisy_loads(rng, (3, N_STEPS)), noisy_loads(rng, (3, N_STEPS))])
    weight = rng.uniform(-1.0, 1.0, (n, 2, 3))
    weight[:, 1, 2] = 0.0  # a padded term
    terms = LoadTerms(weight, signal)
    dense = np.einsum("sit,itk->sik", weight, signal)
    params = (batch["EI"], batch["rhoA"], batch["zeta"])
    grid = make_grid(rng, n)
    e = mismatch_residual(case, terms, *params, grid)
    e_dense = mismatch_residual(case, dense, *params, grid)
    assert rel(e, e_dense) < 1e-13
    J = mismatch_objective(case, terms, *params, grid)
    np.testing.assert_allclose(J, mismatch_objective(case, dense, *params, grid), rtol=1e-12)
    one = LoadTerms(weight[:1], signal)
    ref = bridge_profiles_reference(case, one, *(p[:1] for p in params))
    assert rel(bridge_profiles(case, terms, *params)[0], ref[0]) < 1e-9
    with pytest.raises(DataError, match="load terms"):
        mismatch_objective(case, LoadTerms(weight[:2], signal), *params, grid)


def test_non_physical_sets_give_inf_and_leave_the_others(batch: dict[str, np.ndarray]) -> None:
    rng = np.random.default_rng(13)
    case, grid = paper_case(), make_grid(rng, None)
    EI, rhoA, zeta = batch["EI"][:4], batch["rhoA"][:4], batch["zeta"][:4]
    loads = batch["loads"][0]
    good = mismatch_objective(case, loads, EI, rhoA, zeta, grid)
    bad_EI, bad_rhoA = EI[0].copy(), rhoA[0].copy()
    bad_EI[2] = -1.0
    bad_rhoA[4] = 0.0
    nan_EI = EI[0].copy()
    nan_EI[0] = np.nan
    inf_rhoA = rhoA[0].copy()
    inf_rhoA[1] = np.inf
    # Rows: good 0, EI < 0, good 1, rhoA = 0, zeta = 1, good 2, EI nan, rhoA inf, zeta < 0, good 3
    EIx = np.stack([EI[0], bad_EI, EI[1], EI[0], EI[0], EI[2], nan_EI, EI[0], EI[0], EI[3]])
    rhoAx = np.stack([rhoA[0], rhoA[0], rhoA[1], bad_rhoA, rhoA[0], rhoA[2], rhoA[0], inf_rhoA,
                      rhoA[0], rhoA[3]])  # fmt: skip
    zetax = np.array([zeta[0], zeta[0], zeta[1], zeta[0], 1.0, zeta[2], zeta[0], zeta[0], -0.1,
                      zeta[3]])  # fmt: skip
    J = mismatch_objective(case, loads, EIx, rhoAx, zetax, grid)
    e = mismatch_residual(case, loads, EIx, rhoAx, zetax, grid)
    y = bridge_profiles(case, loads, EIx, rhoAx, zetax)
    ref = bridge_profiles_reference(case, loads, EIx[[1, 3]], rhoAx[[1, 3]], zetax[[1, 3]])
    good_rows, bad_rows = [0, 2, 5, 9], [1, 3, 4, 6, 7, 8]
    np.testing.assert_allclose(J[good_rows], good, rtol=1e-14)
    assert np.all(J[bad_rows] == np.inf)
    assert np.all(np.isnan(e[bad_rows])) and np.all(np.isfinite(e[good_rows]))
    assert np.all(np.isnan(y[bad_rows])) and np.all(np.isfinite(y[good_rows]))
    assert np.all(np.isnan(ref))


# ------------------------------------------------------------------ support springs


def test_engine_modes_with_springs_match_numpy_eigensolver() -> None:
    """K = sum_e EI_e K_e + k_rot1 E_1 + k_rot2 E_2 in the kernel against `assemble_matrices`
    with the springs and the beam's own modal analysis (which factors K for springs)."""
    rng = np.random.default_rng(4)
    EI = EI0 * rng.uniform(0.5, 1.5, (LANES, NE))
    rhoA = RHOA0 * rng.uniform(0.5, 1.5, (LANES, NE))
    k_rot = 10.0 ** rng.uniform(7.0, 12.0, (LANES, 2))  # k L / EI from 1e-3 to 200
    k_rot[0] = 0.0
    k_rot[1, 1] = 0.0
    Kb, Mb = be._unit_element_matrices(NE, L)
    n = 2 * NE
    lam, Phi, ok = np.empty((n, LANES)), np.empty((n, n, LANES)), np.empty(LANES)
    be._group_modes(
        np.ascontiguousarray(EI.T), np.ascontiguousarray(rhoA.T), np.ascontiguousarray(k_rot.T),
        Kb, Mb, lam, Phi, ok,
    )  # fmt: skip
    assert np.all(ok == 1.0)
    K, M = assemble_matrices(EI, rhoA, L, k_rot[:, 0], k_rot[:, 1])
    omega, _ = modal_analysis(K, M, "stiffness")
    for s in range(LANES):
        order = np.argsort(lam[:, s])
        # measured: <= 1.4e-12 on the highest mode, 4e-13 on modes 1-3 (factoring K favours the
        # low ones)
        np.testing.assert_allclose(np.sqrt(lam[order, s]), omega[s], rtol=1e-11)
        np.testing.assert_allclose(np.sqrt(lam[order[:3], s]), omega[s, :3], rtol=1e-12)
        P = Phi[:, order, s]
        assert np.max(np.abs(P.T @ M[s] @ P - np.eye(n))) < 1e-10
        assert rel(K[s] @ P, M[s] @ P * lam[order, s]) < 1e-10
    # The springs raise every frequency above the simply supported beam's.
    omega0, _ = modal_analysis(*assemble_matrices(EI, rhoA, L))
    assert np.all(omega[2:] > omega0[2:])


def test_springs_match_the_reference_on_random_sets(batch: dict[str, np.ndarray]) -> None:
    """Profiles, residual and J with per-set support springs (k L / EI from 0.002 to 20, one
    set without) against the full-matrix reference: 1e-9 relative, like the plain beam."""
    rng = np.random.default_rng(19)
    n = 5
    case = paper_case()
    params = (batch["EI"][:n], batch["rhoA"][:n], batch["zeta"][:n])
    loads = batch["loads"][:n]
    k_rot = 10.0 ** rng.uniform(7.0, 11.0, (n, 2))
    k_rot[2] = 0.0
    ref = bridge_profiles_reference(case, loads, *params, k_rot=k_rot)
    fast = bridge_profiles(case, loads, *params, k_rot=k_rot)
    for s in range(n):
        # measured: <= 5e-13 relative
        assert rel(fast[s], ref[s]) < 1e-9
    # The springs matter (the beam is stiffer: less deflection), and none is no spring at all.
    plain = batch["ref"][:n]
    assert np.all(np.max(np.abs(ref), axis=(1, 2))[[0, 1, 3, 4]]
                  < np.max(np.abs(plain), axis=(1, 2))[[0, 1, 3, 4]])  # fmt: skip
    np.testing.assert_array_equal(
        fast[2], bridge_profiles(case, loads[2], *(p[2:3] for p in params))[0]
    )
    grid = make_grid(rng, None)
    e_ref = numpy_residual(grid, ref)
    e = mismatch_residual(case, loads, *params, grid, k_rot=k_rot)
    J = mismatch_objective(case, loads, *params, grid, k_rot=k_rot)
    assert rel(e, e_ref) < 1e-9
    np.testing.assert_allclose(J, grid.offset + np.sum(e_ref**2, axis=-1), rtol=1e-9)
    # One pair (2,) is shared by every set.
    shared = bridge_profiles(case, loads, *params, k_rot=k_rot[0])
    np.testing.assert_array_equal(shared[0], fast[0])


def test_bad_springs_give_nan_and_leave_the_others(batch: dict[str, np.ndarray]) -> None:
    case = paper_case(n_steps=1200, dt=2e-3)
    loads = batch["loads"][0, :, :1200]
    EI, rhoA, zeta = batch["EI"][:3], batch["rhoA"][:3], batch["zeta"][:3]
    k_rot = np.array([[1e9, 1e9], [-1.0, 1e9], [1e9, np.nan]])
    y = bridge_profiles(case, loads, EI, rhoA, zeta, k_rot=k_rot)
    ref = bridge_profiles_reference(case, loads, EI, rhoA, zeta, k_rot=k_rot)
    assert np.all(np.isfinite(y[0])) and np.all(np.isnan(y[1:])) and np.all(np.isnan(ref[1:]))
    assert rel(y[0], ref[0]) < 1e-9
    with pytest.raises(DataError, match="k_rot"):
        bridge_profiles(case, loads, EI, rhoA, zeta, k_rot=np.zeros((2, 2)))


# ------------------------------------------------------------------ static limit


def static_profile(x: np.ndarray, P: np.ndarray, EI: float) -> np.ndarray:
    """N(x_i)^T K^-1 F for loads P_i at positions x_i (one time step)."""
    K, _ = assemble_matrices(np.full(NE, EI), np.full(NE, RHOA0), L)
    N = evaluate_shapes(x, L, NE).dense(2 * NE)
    return N @ scipy.linalg.solve(K, -N.T @ P, assume_a="pos")


def test_fixed_load_settles_to_the_static_deflection() -> None:
    """A constant load held at midspan (one axle), heavily damped: y~ -> -P L^3 / (48 EI);
    two loads held off the nodes: y~ -> N^T K^-1 F."""
    n_steps, P = 2000, 1e5
    EI, rhoA, zeta = np.full((1, NE), EI0), np.full((1, NE), RHOA0), np.array([0.9])
    one = MovingLoadCase.from_positions(np.full((1, n_steps), L / 2), L, NE, DT)
    loads = np.full((1, n_steps), P)
    expected = -P * L**3 / (48.0 * EI0)
    for y in (bridge_profiles(one, loads, EI, rhoA, zeta),
              bridge_profiles_reference(one, loads, EI, rhoA, zeta)):  # fmt: skip
        assert abs(y[0, 0, -1] / expected - 1.0) < 1e-9
    x = np.array([11.3, 20.7])
    two = MovingLoadCase.from_positions(np.repeat(x[:, None], n_steps, axis=1), L, NE, DT)
    P2 = np.array([7e4, 4e4])
    y = bridge_profiles(two, np.repeat(P2[:, None], n_steps, axis=1), EI, rhoA, zeta)
    assert rel(y[0, :, -1], static_profile(x, P2, EI0)) < 1e-9


def test_crawling_load_follows_the_static_influence_line() -> None:
    """A load crawling at 2 cm/s over 25 min: y~ is the static deflection under the load, up
    to the viscous lag of about v 2 zeta / omega_1 (5e-6 m here, 1e-5 of the deflection)."""
    dt, v, P, zeta = 2e-2, 0.02, 1e5, 0.5
    t = np.arange(int(L / (v * dt)) + 1) * dt
    case = MovingLoadCase.from_positions((v * t)[None, :], L, NE, dt)
    y = bridge_profiles(case, np.full((1, t.size), P), np.full((1, NE), EI0),
                        np.full((1, NE), RHOA0), np.array([zeta]))  # fmt: skip
    every = 100
    x = v * t[::every]
    static = np.array([static_profile(xi[None], np.array([P]), EI0)[0] for xi in x])
    assert rel(y[0, 0, ::every], static) < 5e-5


# ------------------------------------------------------------------ inputs


def test_from_positions_marks_axles_off_the_bridge() -> None:
    case = MovingLoadCase.from_positions(np.array([[-1.0, 0.0, 12.5, 30.0, 30.5]]), L, NE, DT)
    np.testing.assert_array_equal(case.element[0], [-1, 0, 2, 5, -1])
    assert np.all(case.shape[0, [0, 4]] == 0.0)
    np.testing.assert_allclose(case.shape[0, 2, [0, 2]], [0.5, 0.5])  # middle of element 2


def test_invalid_inputs_raise() -> None:
    case = paper_case(n_steps=50)
    EI, rhoA, zeta = np.full((1, NE), EI0), np.full((1, NE), RHOA0), np.array([ZETA0])
    with pytest.raises(DataError):
        MovingLoadCase(L, NE, DT, case.element, case.shape[:, :, :3], case.free_index)
    with pytest.raises(DataError):  # not the Hermite functions of one point
        MovingLoadCase(L, NE, DT, case.element, 1.01 * case.shape, case.free_index)
    with pytest.raises(DataError):  # loads of the wrong length
        bridge_profiles(case, np.ones((2, 49)), EI, rhoA, zeta)
    three = MovingLoadCase.from_positions(np.zeros((3, 50)) + 5.0, L, NE, DT)
    with pytest.raises(DataError):  # the fast solver takes one or two axles
        bridge_profiles(three, np.ones((3, 50)), EI, rhoA, zeta)
    bad = ResidualGrid(e0=np.zeros(2), index=np.array([[0, 49], [0, 49]]),
                       weight=np.ones((2, 2, 2)), sign=np.array([1.0, -1.0]))  # fmt: skip
    with pytest.raises(DataError):  # index + 1 = n_steps with a non-zero weight
        mismatch_objective(case, np.ones((2, 50)), EI, rhoA, zeta, bad)
