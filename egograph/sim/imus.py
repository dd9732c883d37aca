"""Body-worn IMUs simulated on the mocap skeleton.

::

    mocap (30 Hz) p_world_joint --point at `along`--> p_world_imu(t_i)
        --pad (quadratic), smoothing spline (8 Hz)--> a_world(t)
    canonical R_world_seg(t_i) --scipy RotationSpline (C2)--> R_world_seg(t), omega_seg(t)

    sample at t_j = nominal_j + jitter_j (60 Hz):
        R_world_sensor = R_world_seg(t_j) R_seg_imu                 (true mounting)
        f     = R_world_sensor^T (a_world(t_j) - g_world) + n_acc   g = (0, 0, -9.81)
        omega = R_seg_imu^T omega_seg(t_j) + n_gyro                  (sensor frame)
        q_world_sensor = Rz(heading_j) R_world_sensor Exp(n_ori)    (reported, heading error)

Stamps are the nominal ones: jitter models the sampling-clock error that a
real IMU's timestamps do not reveal, and a clock offset and drift
(``clocks``) make each stamp's true time differ from it (true times are
clipped to the mocap span). Noise: ``n_acc``, ``n_gyro`` white per axis;
``n_ori`` a rotation vector, white per axis, applied in the sensor frame;
the heading error starts at a random-sign U(heading_offset_deg) and
random-walks. Biases, a slipping mounting and a strap off the bone axis are
the realistic profile's (:func:`simulate_imu`, :func:`off_axis_offset`).

Smoothing: accelerations are second derivatives of 30 Hz mocap, so the IMU
point's trajectory is fitted by a cubic smoothing spline whose penalty gives
a zero-phase gain of about ``1 / (1 + (f / fc)^4)`` on uniform samples, with
``fc`` = :data:`SMOOTHING_CUTOFF_HZ` = 8 Hz: above the 6 Hz that gait
analysis uses for marker data (Winter) so that faster arm motions (punch,
kick) keep most of their peaks, and well below the 15 Hz Nyquist frequency,
where differentiation noise lives (gain 0.08 there). A natural smoothing
spline forces zero acceleration at its ends, so each end is padded by
:data:`END_PAD_S` of the quadratic that fits the first/last
:data:`END_FIT_S` of the trajectory, moving that artefact into the padding.
Orientations need only first derivatives and are interpolated without
smoothing by scipy's C2 ``RotationSpline`` (cubic in rotation vectors);
its angular rate is the body-frame one.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import BSpline, make_smoothing_spline
from scipy.spatial.transform import Rotation, RotationSpline

from egograph import lie
from egograph.body import skeleton as sk
from egograph.recording import ImuPlacement, ImuStream
from egograph.sim.profile import ClockProfile, ImuProfile

GRAVITY_WORLD = np.array([0.0, 0.0, -9.81])
"""Gravity [m/s^2] in the world frame (z up)."""

SMOOTHING_CUTOFF_HZ = 8.0
"""Frequency [Hz] at which the position smoothing halves amplitudes."""

END_PAD_S = 0.5
"""Quadratic extrapolation [s] added at each end before smoothing."""

END_FIT_S = 0.2
"""Span [s] at each end to which that quadratic is fitted."""

MIN_FRAMES = 5
"""Fewest mocap frames the IMU splines accept."""


def imu_stamps_ns(last_stamp_ns: int, rate_hz: float) -> np.ndarray:
    """(M,) int64 nominal IMU stamps [ns] from 0 up to ``last_stamp_ns``."""
    period = int(round(1e9 / rate_hz))
    return np.arange(int(last_stamp_ns) // period + 1, dtype=np.int64) * period


def imu_point(p_world_joint: np.ndarray, placement: ImuPlacement) -> np.ndarray:
    """(T, 3) world position [m] of the sensor: fraction ``along`` of the way
    from the segment's joint to its primary child, on the given joints."""
    s = sk.SEGMENT_INDEX[placement.segment]
    p0 = p_world_joint[:, s]
    return p0 + placement.along * (p_world_joint[:, sk.PRIMARY_CHILD[s]] - p0)


def off_axis_offset(
    rng: np.random.Generator, p_world_joint: np.ndarray, R_world_seg: np.ndarray, placement: ImuPlacement, distance_m: float
) -> np.ndarray:
    """(T, 3) world offset [m] of a strap ``distance_m`` off the bone axis:
    a random direction perpendicular to the bone, fixed in the segment's frame."""
    s = sk.SEGMENT_INDEX[placement.segment]
    bone = R_world_seg[0, s].T @ (p_world_joint[0, sk.PRIMARY_CHILD[s]] - p_world_joint[0, s])
    bone /= np.linalg.norm(bone)
    v = rng.normal(size=3)
    u = v - (v @ bone) * bone
    return R_world_seg[:, s] @ (distance_m * u / np.linalg.norm(u))


def _check_times(times_s: np.ndarray) -> np.ndarray:
    times_s = np.asarray(times_s, dtype=float)
    if times_s.shape[0] < MIN_FRAMES:
        raise ValueError(
            f"motion too short for the IMU splines: {times_s.shape[0]} frames, need at least {MIN_FRAMES}"
        )
    return times_s


def _quadratic_pad(t: np.ndarray, y: np.ndarray, t_pad: np.ndarray) -> np.ndarray:
    """Values at ``t_pad`` of the least-squares quadratic through (t, y (n, d))."""
    A = np.vander(t - t[0], 3)
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    return np.vander(t_pad - t[0], 3) @ coef


def smoothed_trajectory(times_s: np.ndarray, p: np.ndarray, cutoff_hz: float = SMOOTHING_CUTOFF_HZ) -> BSpline:
    """Cubic smoothing spline of (T, d) samples ``p`` at uniform ``times_s``
    [s], padded at both ends (module docstring); evaluate ``spline(t, 2)``
    for accelerations."""
    t = _check_times(times_s)
    p = np.asarray(p, dtype=float)
    dt = float(np.mean(np.diff(t)))
    n_pad = int(np.ceil(END_PAD_S / dt))
    n_fit = min(len(t), max(3, int(round(END_FIT_S / dt)) + 1))
    before = t[0] - dt * np.arange(n_pad, 0, -1)
    after = t[-1] + dt * np.arange(1, n_pad + 1)
    t_all = np.concatenate([before, t, after])
    p_all = np.concatenate([
        _quadratic_pad(t[:n_fit], p[:n_fit], before), p, _quadratic_pad(t[-n_fit:], p[-n_fit:], after)
    ])
    lam = 1.0 / (dt * (2.0 * np.pi * cutoff_hz) ** 4)
    return make_smoothing_spline(t_all, p_all, lam=lam)


def simulate_imu(
    rng: np.random.Generator,
    placement: ImuPlacement,
    times_s: np.ndarray,
    p_world_imu: np.ndarray,
    R_world_seg: np.ndarray,
    stamps_ns: np.ndarray,
    model: ImuProfile,
    clock: ClockProfile = ClockProfile(),
) -> tuple[ImuStream, np.ndarray, np.ndarray, np.ndarray]:
    """One IMU's samples (module docstring).

    Args:
        rng: this sensor's own generator.
        placement: its nominal placement (name, segment).
        times_s: (T,) mocap frame times [s].
        p_world_imu: (T, 3) sensor position [m] on the mocap skeleton.
        R_world_seg: (T, 3, 3) canonical rotation of its segment.
        stamps_ns: (M,) nominal sample stamps [ns] within the mocap span.
        model: the profile's error model.
        clock: the IMU clocks' offsets and drift: the sample stamped ``s``
            was taken at true time ``(s - offset) / (1 + drift)``, offset
            U(``imu_offset_s``), drift ``+-drift_ppm`` 1e-6.

    A real IMU's terms (:class:`~egograph.sim.profile.ImuProfile`): the
    gyroscope reads ``omega + b_g + walk(t)``, the accelerometer ``f + b_a``;
    the mounting slips, ``R_seg_imu(t) = R_seg_imu Exp(slip(t))``, a random
    walk of the rotation vector.

    Returns:
        stream; q_seg_imu (4,) true mounting (w, x, y, z) at the first sample;
        heading (M,) [rad] heading error of each sample; clock (M,) [s] each
        stamp minus its true time (offset and drift; not the jitter).
    """
    t = _check_times(times_s)
    m = stamps_ns.shape[0]
    dt = float(stamps_ns[1] - stamps_ns[0]) * 1e-9 if m > 1 else 0.0
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    R_seg_imu = lie.so3_exp(axis * np.radians(rng.uniform(*model.mounting_offset_deg)))
    heading0 = rng.choice([-1.0, 1.0]) * np.radians(rng.uniform(*model.heading_offset_deg))
    jitter = rng.normal(0.0, model.time_jitter, m)
    steps = rng.normal(0.0, np.radians(model.heading_drift_deg_per_min) * np.sqrt(dt / 60.0), m)
    n_ori = rng.normal(0.0, np.radians(model.orientation_sigma_deg), (m, 3))
    n_acc = rng.normal(0.0, model.acc_sigma, (m, 3))
    n_gyro = rng.normal(0.0, model.gyro_sigma, (m, 3))
    # the realistic terms draw after the others, so a profile without them simulates as before
    b_gyro = rng.normal(0.0, model.gyro_bias_sigma, 3)
    b_gyro = b_gyro + np.cumsum(rng.normal(0.0, model.gyro_bias_walk * np.sqrt(dt), (m, 3)), axis=0)
    b_acc = rng.normal(0.0, model.acc_bias_sigma, 3)
    slip_steps = rng.normal(0.0, np.radians(model.strap_slip_deg_per_min) * np.sqrt(dt / 60.0 / 3.0), (m, 3))
    offset_s = rng.uniform(*clock.imu_offset_s)
    drift = rng.choice([-1.0, 1.0]) * clock.drift_ppm * 1e-6

    t_true = (stamps_ns * 1e-9 - offset_s) / (1.0 + drift)  # exactly the stamps when both are 0
    t_sample = np.clip(t_true + jitter, t[0], t[-1])
    rotations = RotationSpline(t, Rotation.from_matrix(R_world_seg))
    R_seg = rotations(t_sample).as_matrix()
    omega_seg = rotations(t_sample, 1)
    a_world = smoothed_trajectory(t, p_world_imu)(t_sample, 2)

    R_mount = R_seg_imu  # (3, 3), or (M, 3, 3) while the strap slips
    if model.strap_slip_deg_per_min > 0:
        R_mount = R_seg_imu @ lie.so3_exp(np.cumsum(slip_steps, axis=0) - slip_steps[0])
    R_true = R_seg @ R_mount
    heading = heading0 + np.cumsum(steps) - steps[0]
    f = np.einsum("mji,mj->mi", R_true, a_world - GRAVITY_WORLD) + n_acc + b_acc
    omega_sensor = omega_seg @ R_mount if R_mount.ndim == 2 else np.einsum("mji,mj->mi", R_mount, omega_seg)
    omega = omega_sensor + n_gyro + b_gyro  # R_mount^T omega_seg, row-wise
    R_reported = lie.rot_z(heading) @ R_true @ lie.so3_exp(n_ori)
    stream = ImuStream(
        name=placement.name,
        stamps_ns=stamps_ns,
        q_world_sensor=lie.matrix_to_quat(R_reported),
        specific_force=f,
        angular_velocity=omega,
    )
    return stream, lie.matrix_to_quat(R_seg_imu), heading, stamps_ns * 1e-9 - t_true
