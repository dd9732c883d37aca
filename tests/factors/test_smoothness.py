import numpy as np

from egograph import lie
from egograph.body.model import BodyModel
from egograph.factors.core import BodyBatch
from egograph.factors.smoothness import SmoothnessConfig, linearize_smoothness, make_smoothness_factor

from jacobian_check import assert_factor_jacobians, random_values


def jacobian_cases(rng):
    body = BodyModel.template()
    values = random_values(rng, [4, 5, 7], body)
    return [("smoothness", make_smoothness_factor((4, 5, 7), 1 / 30, 2 / 30, body, SmoothnessConfig()), values)]


def test_smoothness_jacobians():
    for _, factor, values in jacobian_cases(np.random.default_rng(0)):
        assert_factor_jacobians(factor, values)


def _constant_velocity(n, dt, rng):
    w_root, v_root = rng.normal(size=3), rng.normal(size=3)
    w_joint = rng.normal(size=(23, 3))
    t = np.arange(n) * dt
    R0 = lie.so3_exp(rng.normal(size=3))
    T = lie.make_pose(R0 @ lie.so3_exp(t[:, None] * w_root), t[:, None] * v_root)
    R = lie.so3_exp(rng.normal(size=(23, 3)) * 0.3)[None] @ lie.so3_exp(t[:, None, None] * w_joint * 0.5)
    return T, R


def test_zero_for_constant_velocity_and_gaps():
    rng = np.random.default_rng(2)
    body = BodyModel.template()
    T, R = _constant_velocity(6, 0.05, rng)
    b = BodyBatch(body, T, R)
    # triples (0, 1, 2) regular and (1, 3, 4) across a gap
    frames = np.array([[0, 1, 2], [1, 3, 4]])
    lin = linearize_smoothness(b.take(frames[:, 0]), b.take(frames[:, 1]), b.take(frames[:, 2]), frames, np.array([0.05, 0.1]), np.array([0.05, 0.05]), SmoothnessConfig())
    np.testing.assert_allclose(lin.residual, 0, atol=1e-9)


def test_gap_weakens_the_prior():
    rng = np.random.default_rng(3)
    body = BodyModel.template()
    T, R = _constant_velocity(3, 0.05, rng)
    T[2, :3, 3] += 0.01  # an acceleration
    b = BodyBatch(body, T, R)
    f = np.array([[0, 1, 2]])
    cfg = SmoothnessConfig()
    short = linearize_smoothness(b.take([0]), b.take([1]), b.take([2]), f, np.array([0.05]), np.array([0.05]), cfg)
    long = linearize_smoothness(b.take([0]), b.take([1]), b.take([2]), f, np.array([0.05]), np.array([0.45]), cfg)
    sigma_short = short.raw[0, 3] / short.residual[0, 3]
    sigma_long = long.raw[0, 3] / long.residual[0, 3]
    np.testing.assert_allclose(sigma_short, np.sqrt(cfg.q_root_trans * 0.05))
    np.testing.assert_allclose(sigma_long, np.sqrt(cfg.q_root_trans * 0.25))
