import gtsam
import numpy as np
import pytest

from egograph import keys, lie
from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.factors.core import BodyBatch, CalibrationState
from egograph.factors.imu_orientation import (
    CalibrationPriorConfig,
    ImuOrientationConfig,
    ImuOrientationMeasurements,
    linearize_calibration_prior,
    linearize_imu_orientation,
    linearize_mounting_twist,
    make_calibration_prior_factor,
    make_imu_orientation_factor,
    make_mounting_twist_factor,
    mounting_twist_axes,
    placement_segment,
)
from egograph.recording import ImuPlacement

from jacobian_check import assert_factor_jacobians, random_values

SEG = sk.SEGMENT_INDEX["l_forearm"]


def _model_orientation(values, t, imu, segment, body):
    """R_world_sensor predicted from nonlinear values: Rz(h) R_world_seg R_seg_imu."""
    T = values.atPose3(keys.root(t)).matrix()[None]
    R = np.stack([values.atRot3(keys.joint(t, j)).matrix() for j in range(1, sk.NUM_JOINTS)])[None]
    R_ws = BodyBatch(body, T, R).kin.R_world_seg[0, segment]
    h = values.atVector(keys.heading(imu))[0]
    return lie.rot_z(h) @ R_ws @ values.atRot3(keys.mounting(imu)).matrix()


def jacobian_cases(rng):
    body = BodyModel.template()
    values = random_values(rng, [3], body, imus=[1])
    R_model = _model_orientation(values, 3, 1, SEG, body)
    omega, lead = rng.normal(size=(1, 3)) * 3.0, np.array([0.006])  # a sample 6 ms before the frame, turning at 3 rad/s
    # the samples that the model carries to the frame: R_k = M Exp(-omega (lead + delta))
    back = lie.so3_exp(-omega[0] * (lead[0] + values.atVector(keys.clock_offset(1))[0]))

    def sample(M):
        return ImuOrientationMeasurements((M @ back)[None], omega, lead)

    far = sample(R_model @ lie.so3_exp(rng.normal(size=3) * 0.4))  # Huber, linear part
    near = sample(R_model @ lie.so3_exp(rng.normal(size=3) * 0.01))  # Huber, quadratic part
    cases = [
        ("imu_orientation_far", make_imu_orientation_factor(3, far, SEG, 1, body, ImuOrientationConfig()), values),
        ("imu_orientation_near", make_imu_orientation_factor(3, near, SEG, 1, body, ImuOrientationConfig()), values),
        ("imu_orientation_cauchy", make_imu_orientation_factor(
            3, far, sk.SEGMENT_INDEX["r_shank"], 1, body, ImuOrientationConfig(kernel="cauchy")), values),
        ("imu_orientation_ls", make_imu_orientation_factor(3, far, 0, 1, body, ImuOrientationConfig(kernel=None)), values),
        ("calibration_prior", make_calibration_prior_factor(1, CalibrationPriorConfig()), values),
        ("mounting_twist", make_mounting_twist_factor(1, body.bone_directions[sk.PRIMARY_CHILD[SEG] - 1], 0.05), values),
    ]
    return cases


@pytest.mark.parametrize("case", range(6))
def test_imu_jacobians(case):
    name, factor, values = jacobian_cases(np.random.default_rng(0))[case]
    assert_factor_jacobians(factor, values)


def _truth(rng, n=6, imus=3):
    body = BodyModel.template()
    T = lie.make_pose(lie.so3_exp(rng.normal(size=(n, 3))), rng.normal(size=(n, 3)))
    R = lie.so3_exp(rng.normal(size=(n, 23, 3)) * 0.3)
    batch = BodyBatch(body, T, R)
    calib = CalibrationState(lie.so3_exp(rng.normal(size=(imus, 3)) * 0.3), rng.normal(size=imus) * 0.4)
    return batch, calib


def _measure(batch, calib, segment, imu):
    return lie.rot_z(calib.heading[imu]) @ batch.kin.R_world_seg[:, segment] @ calib.R_seg_imu[imu]


def test_zero_residual_at_truth():
    batch, calib = _truth(np.random.default_rng(1))
    R_meas = _measure(batch, calib, SEG, 2)
    lin = linearize_imu_orientation(batch, np.arange(6), ImuOrientationMeasurements.at_stamps(R_meas), SEG, 2, calib, ImuOrientationConfig())
    np.testing.assert_allclose(lin.residual, 0, atol=1e-9)
    assert lin.residual.shape == (6, 3) and lin.frames.shape == (6, 1)
    assert lin.jacobians["frame0"].shape == (6, 3, 75) and lin.jacobians["calibration"].shape == (6, 3, 5)
    np.testing.assert_array_equal(lin.imu, 2)


def test_wrong_mounting_gives_its_angle():
    batch, calib = _truth(np.random.default_rng(2))
    R_meas = _measure(batch, calib, SEG, 0)
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    wrong = CalibrationState(calib.R_seg_imu @ lie.so3_exp(np.deg2rad(15.0) * axis), calib.heading)
    lin = linearize_imu_orientation(batch, np.arange(6), ImuOrientationMeasurements.at_stamps(R_meas), SEG, 0, wrong, ImuOrientationConfig())
    np.testing.assert_allclose(np.rad2deg(np.linalg.norm(lin.raw, axis=-1)), 15.0, atol=1e-9)
    # 7.5 sigma is beyond the Huber threshold: the whitened norm is sqrt(2 rho(7.5)) < 7.5
    s = np.linalg.norm(lin.residual, axis=-1)
    np.testing.assert_allclose(s, np.sqrt(2 * (3.0 * 7.5 - 4.5)), rtol=1e-9)


def test_heading_derivative_sign():
    """A heading increase turns the predicted sensor about +z of the world."""
    batch, calib = _truth(np.random.default_rng(3))
    R_meas = _measure(batch, calib, SEG, 1)
    cfg = ImuOrientationConfig(kernel=None)
    d = 1e-3
    turned = CalibrationState(calib.R_seg_imu, calib.heading + np.array([0.0, d, 0.0]))
    meas = ImuOrientationMeasurements.at_stamps(R_meas)
    lin = linearize_imu_orientation(batch, np.arange(6), meas, SEG, 1, turned, cfg)
    world_error = np.einsum("nij,nj->ni", R_meas, lin.raw)  # R_meas Log(R_meas^T R_est), world frame
    np.testing.assert_allclose(world_error, np.tile([0.0, 0.0, d], (6, 1)), atol=1e-12)
    lin0 = linearize_imu_orientation(batch, np.arange(6), meas, SEG, 1, calib, cfg)
    J_h = lin0.jacobians["calibration"][:, :, 3] * cfg.sigma_rad
    np.testing.assert_allclose(np.einsum("nij,nj->ni", R_meas, J_h), np.tile([0.0, 0.0, 1.0], (6, 1)), atol=1e-12)


def test_rejects_mismatched_measurements():
    batch, calib = _truth(np.random.default_rng(4))
    with pytest.raises(ValueError):
        linearize_imu_orientation(
            batch, np.arange(6), ImuOrientationMeasurements.at_stamps(np.tile(np.eye(3), (5, 1, 1))), SEG, 0, calib, ImuOrientationConfig()
        )
    with pytest.raises(ValueError):
        ImuOrientationConfig(kernel="tukey")


def test_calibration_prior():
    cfg = CalibrationPriorConfig()
    calib = CalibrationState(np.tile(np.eye(3), (3, 1, 1)), np.zeros(3))
    lin = linearize_calibration_prior(calib, cfg)
    np.testing.assert_allclose(lin.residual, 0, atol=1e-15)
    assert lin.frames.shape == (3, 0) and list(lin.imu) == [0, 1, 2]
    R = lie.so3_exp(np.array([[0.0, np.deg2rad(30.0), 0.0]]))
    lin = linearize_calibration_prior(CalibrationState(R, np.array([np.deg2rad(-45.0)]), np.array([0.1])), cfg)
    np.testing.assert_allclose(lin.residual, [[0.0, 1.0, 0.0, -1.0, 2.0]], atol=1e-12)
    # the factor reads only the calibration keys
    factor = make_calibration_prior_factor(4, cfg)
    assert list(factor.keys()) == [keys.mounting(4), keys.heading(4), keys.clock_offset(4)]
    values = gtsam.Values()
    values.insert(keys.mounting(4), gtsam.Rot3(R[0]))
    values.insert(keys.heading(4), np.array([np.deg2rad(-45.0)]))
    values.insert(keys.clock_offset(4), np.array([-0.05]))
    np.testing.assert_allclose(factor.whitenedError(values), [0.0, 1.0, 0.0, -1.0, -1.0], atol=1e-12)


def test_mounting_twist_prior_holds_only_the_turn_about_the_limb():
    body = BodyModel.template()
    rig = (ImuPlacement("l_wrist", "l_forearm", 0.9), ImuPlacement("l_ankle", "l_shank", 0.9), ImuPlacement("r_wrist", "r_forearm", 0.9))
    held, axes, sigmas = mounting_twist_axes(rig, body, CalibrationPriorConfig())
    assert list(held) == [0, 2]  # the forearms, not the shank
    np.testing.assert_allclose(axes[0], body.bone_directions[sk.PRIMARY_CHILD[SEG] - 1])
    np.testing.assert_allclose(np.linalg.norm(axes, axis=1), 1.0)
    a, sigma = axes[0], sigmas[0]
    side = np.cross(a, [1.0, 0.0, 0.0])
    side /= np.linalg.norm(side)
    twisted = lie.so3_exp(np.deg2rad(6.0) * a)
    swung = lie.so3_exp(np.deg2rad(15.0) * side)
    lin = linearize_mounting_twist(np.stack([twisted, swung]), np.array([0, 2]), np.stack([a, a]), np.array([sigma, sigma]))
    np.testing.assert_allclose(lin.residual[:, 0], [np.deg2rad(6.0) / sigma, 0.0], atol=1e-12)
    assert list(lin.imu) == [0, 2] and lin.frames.shape == (2, 0)
    none = CalibrationPriorConfig(sigma_twist_rad={})
    assert len(mounting_twist_axes(rig, body, none)[0]) == 0
    with pytest.raises(ValueError, match="long axis"):
        CalibrationPriorConfig(sigma_twist_rad={"l_toes_tip": 0.1})


def test_placement_segment():
    assert placement_segment(ImuPlacement("l_wrist", "l_forearm", 0.9)) == SEG
    with pytest.raises(ValueError):
        placement_segment(ImuPlacement("x", "tail", 0.5))
