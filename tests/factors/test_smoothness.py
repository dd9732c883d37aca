import numpy as np

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.factors.core import BodyBatch
from egograph.factors.smoothness import SmoothnessConfig, linearize_smoothness, make_smoothness_factor

from jacobian_check import assert_factor_jacobians, random_values


def jacobian_cases(rng):
    body = BodyModel.template()
    values = random_values(rng, [4, 5, 7], body)
    # random configurations are far from smooth: a threshold of 0.5 sigma puts
    # every 3-vector in the kernel's linear (robust) part
    robust = SmoothnessConfig(kernel="huber", kernel_threshold=0.5)
    return [
        ("smoothness", make_smoothness_factor((4, 5, 7), 1 / 30, 2 / 30, body, SmoothnessConfig(kernel=None)), values),
        ("smoothness_huber", make_smoothness_factor((4, 5, 7), 1 / 30, 2 / 30, body, robust), values),
    ]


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


def test_kernel_caps_a_burst_of_acceleration():
    """One joint's sudden acceleration (a kick) costs linearly, not quadratically,
    beyond the threshold; the other parts are untouched."""
    rng = np.random.default_rng(4)
    body = BodyModel.template()
    T, R = _constant_velocity(3, 1 / 30, rng)
    knee = sk.JOINT_INDEX["l_knee"]
    R[2, knee - 1] = R[2, knee - 1] @ lie.so3_exp(np.array([0.0, 0.4, 0.0]))  # 0.4 rad in one frame
    b = BodyBatch(body, T, R)
    f = np.array([[0, 1, 2]])
    args = (b.take([0]), b.take([1]), b.take([2]), f, np.array([1 / 30]), np.array([1 / 30]))
    plain = linearize_smoothness(*args, SmoothnessConfig(q_joint=100.0, kernel=None))
    robust = linearize_smoothness(*args, SmoothnessConfig(q_joint=100.0, kernel="huber", kernel_threshold=3.0))
    s = np.linalg.norm(plain.residual[0].reshape(25, 3), axis=1)  # root rotation, root translation, joints
    g = knee + 1
    assert s[g] > 3.0 and np.all(np.delete(s, g) < 1e-9)
    np.testing.assert_allclose(robust.cost[0], 3.0 * s[g] - 4.5, rtol=1e-9)  # Huber: k s - k^2 / 2
    np.testing.assert_allclose(plain.cost[0], 0.5 * s[g] ** 2, rtol=1e-9)
