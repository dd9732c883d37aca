import numpy as np
import pytest

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.factors.core import BodyBatch
from egograph.factors.learned_prior import LearnedPriorConfig, linearize_learned_prior, make_learned_prior_factor

from jacobian_check import random_values


def _prediction(rng):
    R_mean = lie.so3_exp(rng.normal(scale=0.6, size=(sk.NUM_BONES, 3)))
    sigma = rng.uniform(0.05, 0.5, size=(sk.NUM_BONES, 3))
    return R_mean, sigma


def jacobian_cases(rng):
    body = BodyModel.template()
    R_mean, sigma = _prediction(rng)
    cases = []
    for kernel in (None, "cauchy"):
        cfg = LearnedPriorConfig(joints=sk.JOINTS[1:], kernel=kernel, kernel_threshold=1.0)
        cases.append((f"learned_prior:{kernel}", make_learned_prior_factor(3, body, R_mean, sigma, cfg), random_values(rng, [3], body, spread=0.6)))
    return cases


def _linearize(R_local, R_mean, sigma, cfg):
    body = BodyModel.template()
    return linearize_learned_prior(BodyBatch(body, np.eye(4)[None], R_local[None]), np.array([0]), R_mean[None], sigma[None], cfg)


def test_residual_is_the_whitened_tangent_error_at_the_prediction():
    rng = np.random.default_rng(1)
    R_mean, sigma = _prediction(rng)
    e = rng.normal(scale=0.2, size=(sk.NUM_BONES, 3))
    R = R_mean @ lie.so3_exp(e)
    lin = _linearize(R, R_mean, sigma, LearnedPriorConfig(joints=sk.JOINTS[1:], kernel=None, sigma_scale=2.0))
    np.testing.assert_allclose(lin.residual[0], (e / (2.0 * sigma)).reshape(-1), atol=1e-12)
    np.testing.assert_allclose(lin.raw[0], np.degrees(np.linalg.norm(e, axis=1)), atol=1e-9)
    # each joint's rows touch its own three tangent columns only
    J = lin.jacobians["frame0"][0]
    for k in range(sk.NUM_BONES):
        rows = J[3 * k : 3 * k + 3]
        assert set(np.flatnonzero(np.any(rows, axis=0))) <= set(range(6 + 3 * k, 9 + 3 * k))


def test_the_kernel_bounds_the_pull_of_a_far_prediction():
    """Cauchy: a joint 10 sigmas from the prediction pulls (J^T r) less than
    one 2 sigmas away; least squares pulls 5 times more."""
    rng = np.random.default_rng(2)
    R_mean, _ = _prediction(rng)
    sigma = np.full((sk.NUM_BONES, 3), 0.1)
    axis = np.zeros((sk.NUM_BONES, 3))
    axis[:, 0] = 1.0

    def pull(n_sigmas, kernel):
        lin = _linearize(R_mean @ lie.so3_exp(axis * 0.1 * n_sigmas), R_mean, sigma, LearnedPriorConfig(kernel=kernel, kernel_threshold=2.0))
        g = lin.jacobians["frame0"][0].T @ lin.residual[0]
        return np.linalg.norm(g[6:9])

    assert pull(10, "cauchy") < pull(2, "cauchy")
    assert pull(10, None) == pytest.approx(5 * pull(2, None), rel=0.05)


def test_config_rejects_the_root_and_unknown_joints():
    with pytest.raises(ValueError, match="not joints"):
        LearnedPriorConfig(joints=("pelvis",))
    with pytest.raises(ValueError, match="not joints"):
        LearnedPriorConfig(joints=("l_wing",))
    with pytest.raises(ValueError, match="sigma_scale"):
        LearnedPriorConfig(sigma_scale=0.0)
