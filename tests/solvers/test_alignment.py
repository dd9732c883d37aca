"""Measurements aligned to frames (:mod:`egograph.solvers.alignment`): the
nearest orientation sample carried to its frame, the accelerometers' hat
averages (at a clock offset) and peaks."""

import numpy as np
import pytest

from egograph import lie
from egograph.factors.imu_acceleration import GRAVITY_WORLD, difference_weights
from egograph.factors.imu_orientation import measured_at_frame
from egograph.recording import ImuStream
from egograph.solvers.alignment import (
    acceleration_measurements,
    nearest_samples,
    orientation_measurements,
    peak_accelerations,
    rates_of_change,
)


def test_nearest_samples_half_period():
    period = 16_666_667  # 60 Hz [ns]
    imu = np.arange(10, dtype=np.int64) * period + 1_000_000_000
    frames = np.array([imu[0] - period, imu[0], imu[2] + period // 2 - 1, imu[2] + period // 2, imu[9] + 3_000_000,
                       imu[9] + period], dtype=np.int64)
    f, s = nearest_samples(frames, imu, period // 2)
    np.testing.assert_array_equal(f, [1, 2, 3, 4])
    np.testing.assert_array_equal(s, [0, 2, 2, 9])  # tie at exactly half a period: the earlier sample
    f2, s2 = nearest_samples(frames, imu)  # default: half the median period
    np.testing.assert_array_equal(f2, f)
    np.testing.assert_array_equal(s2, s)
    e, _ = nearest_samples(frames, np.zeros(0, dtype=np.int64), 10)
    assert e.shape == (0,)
    with pytest.raises(TypeError):
        nearest_samples(frames.astype(float), imu, 10)
    with pytest.raises(ValueError):
        nearest_samples(frames, imu[::-1], 10)


def test_orientation_measurements_take_the_nearest_sample():
    rng = np.random.default_rng(5)
    R = lie.so3_exp(rng.normal(size=(4, 3)))
    stream = ImuStream("l_wrist", np.arange(4, dtype=np.int64) * 10, lie.matrix_to_quat(R), np.zeros((4, 3)), np.zeros((4, 3)))
    f, meas = orientation_measurements(np.array([1, 19, 42], dtype=np.int64), stream)
    np.testing.assert_array_equal(f, [0, 1])
    np.testing.assert_allclose(meas.R_world_sensor, R[[0, 2]], atol=1e-12)
    np.testing.assert_allclose(meas.lead_s, [1e-9, -1e-9])


def _rotating_sensor(stamps_ns, heading, accel_fn):
    """Samples of a sensor that turns about a tilted axis and accelerates by ``accel_fn``."""
    t = stamps_ns * 1e-9
    R_true = lie.so3_exp(np.outer(t, RATE))
    f = np.einsum("nji,nj->ni", R_true, accel_fn(t) - GRAVITY_WORLD)
    q = lie.matrix_to_quat(lie.rot_z(heading) @ R_true)
    return ImuStream("s", stamps_ns, q, f, np.tile(RATE, (len(t), 1)))


RATE = np.array([0.4, -0.2, 1.5])
"""[rad/s] the test sensor's constant rate (about a fixed axis: world and body rates agree)."""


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
    frames, v, _ = acceleration_measurements(frames_ns, _rotating_sensor(imu_ns, heading, _sine))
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
    frames, _, _ = acceleration_measurements(frames_ns, stream)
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
    frames, v, _ = acceleration_measurements(frames_ns, stream)
    assert np.all(np.isfinite(v))
    # one missing 60 Hz sample leaves a gap of two periods (> 1.5): frames 4 and 5 lose theirs
    assert 4 not in frames and 5 not in frames and 3 in frames and 6 in frames


def _late_clock(stream: ImuStream, offset_s: float) -> ImuStream:
    """The same samples stamped by a clock ``offset_s`` ahead of true time."""
    return ImuStream(stream.name, stream.stamps_ns + int(round(offset_s * 1e9)), stream.q_world_sensor,
                     stream.specific_force, stream.angular_velocity)  # fmt: skip


def test_a_sample_is_carried_to_its_frame_on_the_imus_clock():
    frames_ns = np.arange(20, dtype=np.int64) * 33_333_333 + 5_000_000  # 5 ms off the 60 Hz samples
    true = _rotating_sensor(np.arange(45, dtype=np.int64) * 16_666_667, 0.0, _sine)
    R_at_frames = lie.so3_exp(np.outer(frames_ns * 1e-9, RATE))
    for offset in (0.0, 0.023, -0.017):
        f, meas = orientation_measurements(frames_ns, _late_clock(true, offset), clock_offset_s=offset)
        assert len(f) == 20
        # the nearest sample on the IMU's clock, within half a period of the frame's instant there
        assert np.all(np.abs(meas.lead_s + offset) <= 0.5 * 16_666_667e-9 + 1e-9)
        M = measured_at_frame(meas.R_world_sensor, meas.omega_sensor, meas.lead_s, offset)
        np.testing.assert_allclose(M, R_at_frames[f], atol=1e-9)  # exact at a constant rate
        # without the carrying (the nearest sample as it is) the frames are off by the rate times the lead
        wrong = np.degrees(lie.rotation_angle(np.swapaxes(meas.R_world_sensor, 1, 2) @ R_at_frames[f]))
        assert np.max(wrong) > 0.2


def test_the_specific_force_follows_the_clock_offset():
    frames_ns = np.arange(40, dtype=np.int64) * 33_333_333
    true = _rotating_sensor(np.arange(81, dtype=np.int64) * 16_666_667, 0.3, _sine)
    f0, v0, _ = acceleration_measurements(frames_ns, true)
    late = _late_clock(true, 0.02)
    f1, v1, _ = acceleration_measurements(frames_ns, late, clock_offset_s=0.02)
    common = np.intersect1d(f0, f1)
    np.testing.assert_allclose(v1[np.searchsorted(f1, common)], v0[np.searchsorted(f0, common)], atol=1e-9)
    # aligned at 0 instead, the first-order shift by the averages' rate recovers most of the offset's error
    f2, v2, rate = acceleration_measurements(frames_ns, late)
    k0, k2 = np.searchsorted(f0, common[2:-2]), np.searchsorted(f2, common[2:-2])
    err_shifted = np.abs(v2[k2] + 0.02 * rate[k2] - v0[k0]).max()
    err_raw = np.abs(v2[k2] - v0[k0]).max()
    assert err_shifted < 0.2 * err_raw


def test_rates_of_change_are_central_one_sided_or_zero():
    stamps = np.arange(10, dtype=np.int64) * 100_000_000  # 0.1 s
    frames = np.array([1, 2, 3, 6, 8, 9])
    values = (frames * 0.1)[:, None] ** 2 * np.array([[1.0, 2.0]])  # d/dt t^2 = 2t
    rate = rates_of_change(stamps, frames, values)
    np.testing.assert_allclose(rate[1], 2 * 0.2 * np.array([1.0, 2.0]))  # central: exact for a quadratic
    np.testing.assert_allclose(rate[0], (values[1] - values[0]) / 0.1)  # one-sided at a run's end
    np.testing.assert_allclose(rate[3], 0.0)  # frame 6 has no neighbour with a value
