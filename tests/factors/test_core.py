"""The shared linearisation helpers of factors/core.py that no family test isolates."""

import numpy as np

from egograph.factors.core import measurement_products, robust_whiten_measurements


def test_measurement_products_equal_numpys_matmul_on_strided_stacks():
    rng = np.random.default_rng(0)
    M = rng.normal(size=(7, 5, 3, 3))
    J = np.swapaxes(rng.normal(size=(7, 5, 11, 3)), -1, -2)  # (7, 5, 3, 11), not contiguous
    np.testing.assert_allclose(measurement_products(M, J), M @ J, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(measurement_products(M[:, ::2], J[:, ::2]), M[:, ::2] @ J[:, ::2], rtol=1e-14, atol=1e-14)


def test_a_kernel_scales_the_jacobians_by_its_own_matrix():
    """``dr = M de``: the whitened Jacobians are ``M J``, and least squares leaves them as they are."""
    rng = np.random.default_rng(1)
    e = rng.normal(size=(4, 6, 3)) * 3.0
    J = rng.normal(size=(4, 6, 3, 8))
    r, out = robust_whiten_measurements(e, {"frame0": J}, None, 1.0)
    np.testing.assert_array_equal(out["frame0"], J)
    r, out = robust_whiten_measurements(e, {"frame0": J}, "huber", 1.0)
    step = 1e-7 * rng.normal(size=(4, 6, 3))
    r2, _ = robust_whiten_measurements(e + step, {"frame0": J}, "huber", 1.0)
    dr = (r2 - r).reshape(4, 6, 3)
    M_step = np.einsum("npij,npjk->npik", out["frame0"], np.linalg.pinv(J))  # M J J^+ = M (J has full row rank)
    np.testing.assert_allclose(dr, np.einsum("npij,npj->npi", M_step, step), atol=1e-11)
