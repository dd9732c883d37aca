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
    acceleration_measurements,
    difference_weights,
    imu_point,
    linearize_imu_acceleration,
    make_imu_acceleration_factor,
    peak_accelerations,
)
from egograph.recording import ImuPlacement, ImuStream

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
    return [
        ("imu_acceleration_far", make_imu_acceleration_factor(3, DT, 1.3 * DT, far, SHANK, 1, body, ImuAccelerationConfig()), values),
        ("imu_acceleration_near", make_imu_acceleration_factor(3, DT, 1.3 * DT, near, SHANK, 1, body, ImuAccelerationConfig()), values),
        ("imu_acceleration_ls_root", make_imu_acceleration_factor(
            3, DT, DT, far, imu_point(ImuPlacement("pelvis", "pelvis", 0.2)), 1, body, ImuAccelerationConfig(kernel=None)), values),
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


def _rotating_sensor(stamps_ns, heading, accel_fn):
    """Samples of a sensor that turns about a tilted axis and accelerates by ``accel_fn``."""
    t = stamps_ns * 1e-9
    R_true = lie.so3_exp(np.outer(t, [0.4, -0.2, 1.5]))
    f = np.einsum("nji,nj->ni", R_true, accel_fn(t) - GRAVITY_WORLD)
    q = lie.matrix_to_quat(lie.rot_z(heading) @ R_true)
    return ImuStream("s", stamps_ns, q, f, np.zeros_like(f))


def _sine(t):
    w = 2 * np.pi * 1.5
    return np.stack([np.sin(w * t), 0.5 * np.cos(w * t), 0.2 * np.sin(2 * w * t)], axis=1) * 3.0


def _sine_position(t):
    w = 2 * np.pi * 1.5
    return -np.stack([np.sin(w * t), 0.5 * np.cos(w * t), 0.2 * np.sin(2 * w * t) / 4], axis=1) * 3.0 / w**2


def test_measurements_match_the_trajectory_up_to_heading():
    frames_ns = np.arange(61, dtype=np.int64) * 33_333_333
    imu_ns = np.arange(121, dtype=np.int64) * 16_666_667
    heading = 0.7
    frames, v = acceleration_measurements(frames_ns, _rotating_sensor(imu_ns, heading, _sine))
    np.testing.assert_array_equal(frames, np.arange(1, 60))
    a_meas = v @ lie.rot_z(-heading).T + GRAVITY_WORLD
    p = _sine_position(frames_ns * 1e-9)
    c = difference_weights(np.diff(frames_ns)[frames - 1] * 1e-9, np.diff(frames_ns)[frames] * 1e-9)
    a_dd = c[:, 0, None] * p[frames - 1] + c[:, 1, None] * p[frames] + c[:, 2, None] * p[frames + 1]
    # both are hat averages of the same acceleration (exact and trapezoidal): equal to a few percent of 3 m/s^2
    assert np.max(np.abs(a_meas - a_dd)) < 0.1
    # the measurement is not the raw sample at the frame: that differs more (the average smooths)
    assert np.max(np.abs(a_meas - _sine(frames_ns[frames] * 1e-9))) > np.max(np.abs(a_meas - a_dd))


def test_a_gap_in_the_samples_drops_the_frames_it_touches():
    frames_ns = np.arange(31, dtype=np.int64) * 33_333_333
    imu_ns = np.arange(61, dtype=np.int64) * 16_666_667
    keep = (imu_ns < 10 * 33_333_333) | (imu_ns > 14 * 33_333_333)  # nothing in (10, 14) frames
    stream = _rotating_sensor(imu_ns[keep], 0.0, _sine)
    frames, _ = acceleration_measurements(frames_ns, stream)
    # intervals (10, 11) .. (13, 14) have no sample: frames 10 .. 14 touch them
    assert not np.any((frames >= 10) & (frames <= 14))
    assert {1, 9, 15, 29} <= set(frames.tolist())


def test_peak_accelerations_take_each_frame_interval_and_ignore_the_heading():
    frames_ns = np.array([0, 10, 20, 30, 40], dtype=np.int64) * 1_000_000
    samples_ns = np.array([5, 10, 15, 25], dtype=np.int64) * 1_000_000  # nothing in (30, 40]
    a_world = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, -3.0], [4.0, 0.0, 3.0]])  # [m/s^2]
    heading = 0.6
    v = (a_world - GRAVITY_WORLD) @ lie.rot_z(heading).T  # what the sensor reports, R_meas f
    peaks = peak_accelerations(frames_ns, samples_ns, v)
    # frame 0 has no interval; (0, 10] holds the samples at 5 and 10 ms; (30, 40] none
    np.testing.assert_allclose(peaks[1:4], [2.0, 3.0, 5.0])
    assert np.isnan(peaks[0]) and np.isnan(peaks[4])


def test_non_finite_specific_force_is_left_out():
    frames_ns = np.arange(11, dtype=np.int64) * 33_333_333
    imu_ns = np.arange(21, dtype=np.int64) * 16_666_667
    stream = _rotating_sensor(imu_ns, 0.0, _sine)
    stream.specific_force[9] = np.nan  # between frames 4 and 5
    frames, v = acceleration_measurements(frames_ns, stream)
    assert np.all(np.isfinite(v))
    # one missing 60 Hz sample leaves a gap of two periods (> 1.5): frames 4 and 5 lose theirs
    assert 4 not in frames and 5 not in frames and 3 in frames and 6 in frames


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
    lin = linearize_imu_acceleration(
        tuple(batch.take(f[:, k]) for k in range(3)), f, dt[t - 1], dt[t], v, SHANK, 1, calib, ImuAccelerationConfig()
    )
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
