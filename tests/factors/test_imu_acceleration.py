import numpy as np
import pytest

from egograph import keys, lie
from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.factors.core import BodyBatch, CalibrationState, read_frame
from egograph.factors.imu_acceleration import (
    GRAVITY_WORLD,
    ImuAccelerationConfig,
    ImuPoint,
    difference_weights,
    imu_point,
    linearize_imu_acceleration,
    make_imu_acceleration_factor,
)
from egograph.recording import ImuPlacement

from jacobian_check import assert_factor_jacobians, random_values

SHANK = imu_point(ImuPlacement("l_ankle", "l_shank", 0.9))
DT = 1.0 / 30.0


def _point_positions(values, frames, point, body):
    """(F, 3) sensor point of ``frames`` in nonlinear ``values``."""
    b = body.with_bone_lengths(np.asarray(values.atVector(keys.lengths())))
    out = []
    for t in frames:
        kin = read_frame(values, t, b).kin
        p = kin.p_world_joint[0]
        out.append((1 - point.along) * p[point.segment] + point.along * p[point.child])
    return np.stack(out)


def jacobian_cases(rng):
    body = BodyModel.template()
    values = random_values(rng, [2, 3, 4], body, imus=[1])
    p = _point_positions(values, [2, 3, 4], SHANK, body)
    c = difference_weights(np.array([DT]), np.array([1.3 * DT]))[0]
    a = c @ p
    h = values.atVector(keys.heading(1))[0]
    v_exact = (a - GRAVITY_WORLD) @ lie.rot_z(h).T  # Rz(h) (a - g)
    far = v_exact + rng.normal(size=3) * 5.0  # Huber, linear part
    near = v_exact + rng.normal(size=3) * 0.1
    rate = rng.normal(size=3) * 30.0  # [m/s^3]: the clock offset's column
    root = imu_point(ImuPlacement("pelvis", "pelvis", 0.2))
    return [
        ("imu_acceleration_far", make_imu_acceleration_factor(3, DT, 1.3 * DT, far, rate, SHANK, 1, body, ImuAccelerationConfig()), values),
        ("imu_acceleration_near", make_imu_acceleration_factor(3, DT, 1.3 * DT, near, rate, SHANK, 1, body, ImuAccelerationConfig()), values),
        ("imu_acceleration_ls_root", make_imu_acceleration_factor(
            3, DT, DT, far, rate, root, 1, body, ImuAccelerationConfig(kernel=None)), values),
    ]


@pytest.mark.parametrize("case", range(3))
def test_imu_acceleration_jacobians(case):
    name, factor, values = jacobian_cases(np.random.default_rng(3))[case]
    assert_factor_jacobians(factor, values)


def test_divided_difference_is_exact_for_a_quadratic():
    a = np.array([0.3, -1.0, 2.0])
    t = np.array([0.0, 0.03, 0.08])
    p = 0.5 * a * t[:, None] ** 2 + np.array([1.0, 2.0, 3.0]) * t[:, None]
    c = difference_weights(np.array([0.03]), np.array([0.05]))[0]
    np.testing.assert_allclose(c @ p, a, atol=1e-9)


def test_zero_residual_at_consistent_measurements():
    rng = np.random.default_rng(2)
    body = BodyModel.template()
    n = 5
    T = lie.make_pose(lie.so3_exp(rng.normal(size=(n, 3)) * 0.2), rng.normal(size=(n, 3)) * 0.1)
    R = lie.so3_exp(rng.normal(size=(n, 23, 3)) * 0.3)
    batch = BodyBatch(body, T, R)
    p = (1 - SHANK.along) * batch.kin.p_world_joint[:, SHANK.segment] + SHANK.along * batch.kin.p_world_joint[:, SHANK.child]
    dt = np.array([DT, 1.2 * DT, 0.8 * DT, DT])
    t = np.arange(1, n - 1)
    c = difference_weights(dt[t - 1], dt[t])
    a = c[:, 0, None] * p[t - 1] + c[:, 1, None] * p[t] + c[:, 2, None] * p[t + 1]
    calib = CalibrationState(np.stack([np.eye(3)] * 2), np.array([0.0, -0.4]))
    v = (a - GRAVITY_WORLD) @ lie.rot_z(-0.4).T
    f = np.stack([t - 1, t, t + 1], axis=1)
    lin = linearize_imu_acceleration(batch, f, f, dt[t - 1], dt[t], v, np.zeros_like(v), SHANK, 1, calib, ImuAccelerationConfig())
    np.testing.assert_allclose(lin.residual, 0, atol=1e-9)
    assert set(lin.jacobians) == {"frame0", "frame1", "frame2", "lengths", "calibration"}
    np.testing.assert_array_equal(lin.imu, 1)


def test_an_end_segment_sits_at_its_joint():
    p = imu_point(ImuPlacement("h", "head", 0.5))
    assert p == ImuPoint(sk.SEGMENT_INDEX["head"], sk.SEGMENT_INDEX["head"], 0.0)
    with pytest.raises(ValueError, match="unknown segment"):
        imu_point(ImuPlacement("x", "tail", 0.5))


def test_config_is_validated():
    with pytest.raises(ValueError, match="sigma_mps2"):
        ImuAccelerationConfig(sigma_mps2=0.0)
    with pytest.raises(ValueError, match="ImuAccelerationConfig: unknown robust kernel"):
        ImuAccelerationConfig(kernel="tukey")
    with pytest.raises(ValueError, match="ImuAccelerationConfig.kernel_threshold"):
        ImuAccelerationConfig(kernel_threshold=0.0)
    ImuAccelerationConfig(kernel=None, kernel_threshold=0.0)  # no kernel: no threshold needed
