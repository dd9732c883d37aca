"""The block-banded Cholesky solves the damped system as a dense solve and as
GTSAM's elimination do, gives the same covariance blocks, and refuses a
system that is not positive definite."""

from __future__ import annotations

import numpy as np
import pytest

from egograph.solvers import banded
from egograph.solvers.batch import marginal_covariances, solve_damped
from egograph.solvers.normal_equations import assemble, marquardt_damping, static_keys

N = 75


def random_system(rng: np.random.Generator, T: int, S: int, n: int = N, ridge: float = 40.0):
    """A random symmetric positive definite system of the banded pattern,
    as (band, border, corner) and as the dense matrix."""
    dim = T * n + S
    A = np.zeros((dim, dim))
    for t in range(T):
        for k in range(3):
            if t + k < T:
                A[t * n:(t + 1) * n, (t + k) * n:(t + k + 1) * n] = rng.normal(size=(n, n)) * 0.1
        A[t * n:(t + 1) * n, T * n:] = rng.normal(size=(n, S)) * 0.1
    A[T * n:, T * n:] = np.triu(rng.normal(size=(S, S)) * 0.1)
    A = np.triu(A) + np.triu(A, 1).T + ridge * np.eye(dim)
    band = np.zeros((T, 3, n, n))
    border = np.zeros((T, n, S))
    for t in range(T):
        for k in range(3):
            if t + k < T:
                band[t, k] = A[t * n:(t + 1) * n, (t + k) * n:(t + k + 1) * n]
        border[t] = A[t * n:(t + 1) * n, T * n:]
    return band, border, A[T * n:, T * n:].copy(), A


@pytest.mark.parametrize("T", [1, 2, 3, 9])
def test_solve_and_covariances_equal_the_dense_ones(T):
    rng = np.random.default_rng(T)
    S = 7
    band, border, corner, A = random_system(rng, T, S)
    d = rng.uniform(0.1, 1.0, size=T * N + S)
    g = rng.normal(size=T * N + S)
    active = np.ones(S, dtype=bool)
    active[[1, 4]] = False
    factor = banded.factorize(band, border, corner, d[:T * N].reshape(T, N), d[T * N:], active)
    x, xs = factor.solve(g[:T * N].reshape(T, N), g[T * N:])

    keep = np.r_[np.arange(T * N), T * N + np.flatnonzero(active)]
    H = (A + np.diag(d))[np.ix_(keep, keep)]
    reference = np.linalg.solve(H, g[keep])
    np.testing.assert_allclose(np.r_[x.ravel(), xs[active]], reference, rtol=0, atol=1e-12 * np.abs(reference).max())
    assert np.all(xs[~active] == 0.0)

    inverse = np.linalg.inv(H)
    cov = factor.frame_covariances()
    for t in range(T):
        np.testing.assert_allclose(cov[t], inverse[t * N:(t + 1) * N, t * N:(t + 1) * N], rtol=0, atol=1e-14)
    static = factor.static_covariance()
    np.testing.assert_allclose(static[np.ix_(active, active)], inverse[T * N:, T * N:], rtol=0, atol=1e-14)
    assert np.all(static[~active] == 0.0) and np.all(static[:, ~active] == 0.0)


def test_float32_factor_solves_to_single_precision():
    rng = np.random.default_rng(5)
    band, border, corner, A = random_system(rng, 6, 5)
    g = rng.normal(size=A.shape[0])
    zeros = np.zeros((6, N)), np.zeros(5)
    factor = banded.factorize(band, border, corner, *zeros, dtype=np.float32)
    x, xs = factor.solve(g[:6 * N].reshape(6, N), g[6 * N:])
    reference = np.linalg.solve(A, g)
    assert np.abs(np.r_[x.ravel(), xs] - reference).max() < 1e-5 * np.abs(reference).max()


def test_an_indefinite_frame_or_corner_is_refused_with_where():
    rng = np.random.default_rng(1)
    band, border, corner, _ = random_system(rng, 4, 3)
    zeros = np.zeros((4, N)), np.zeros(3)
    bad = band.copy()
    bad[2, 0, 10, 10] = -50.0
    with pytest.raises(banded.NotPositiveDefinite, match="frame 2") as info:
        banded.factorize(bad, border, corner, *zeros)
    assert info.value.frame == 2
    bad_corner = corner.copy()
    bad_corner[1, 1] = -50.0
    with pytest.raises(banded.NotPositiveDefinite, match="static corner") as info:
        banded.factorize(band, border, bad_corner, *zeros)
    assert info.value.frame is None and info.value.index == 1
    # a held static does not count
    banded.factorize(band, border, bad_corner, *zeros, np.array([True, False, True]))


def test_a_singular_direction_is_refused_not_solved_into_noise():
    rng = np.random.default_rng(2)
    band, border, corner, _ = random_system(rng, 3, 2)
    band[1, 0, :, 5] = band[1, 0, 5, :] = 0.0  # unknown 5 of frame 1 in no factor and undamped
    band[0, 1, :, 5] = band[1, 1, 5, :] = border[1, 5, :] = 0.0
    with pytest.raises(banded.NotPositiveDefinite, match="frame 1"):
        banded.factorize(band, border, corner, np.zeros((3, N)), np.zeros(2))


def test_a_real_step_and_its_covariances_equal_gtsams(real_lins):
    """Same damped step and the same frame and static marginals as GTSAM's multifrontal
    elimination, on every family of a real recording's linearisation."""
    lins, layout = real_lins
    system = assemble(lins, layout)
    active = system.active_static()
    damping = marquardt_damping(system, 1e-4)
    ours = solve_damped(system, layout, damping, active, "banded")
    reference = solve_damped(system, layout, damping, active, "gtsam")
    for a, b in zip(ours, reference):
        assert np.abs(a - b).max() <= 1e-9 * np.abs(b).max()
    cov, static = marginal_covariances(system, layout, damping, active, "banded")
    cov_ref, static_ref = marginal_covariances(system, layout, damping, active, "gtsam")
    assert np.abs(cov - cov_ref).max() <= 1e-9 * np.abs(cov_ref).max()
    for _, cols in static_keys(layout):  # GTSAM gives each static key's own block
        if np.any(active[cols]):
            assert np.abs(static[cols, cols] - static_ref[cols, cols]).max() <= 1e-9 * np.abs(static_ref).max()
