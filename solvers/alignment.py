"""Measurements aligned to the estimator's frames: what the problem builder
and the stream do before any factor sees a measurement.

::

    IMU samples (stamps, q_world_sensor, f, omega) --nearest_samples--> R_k, omega_k, lead per frame   (orientation factors)
                                            --hat_averages-----------> v(t), dv/dt per interior frame (accelerometer factors)
                                            --peak_accelerations-----> |a| per frame interval      (contact inference)

Why here and not in ``factors/``: a factor module holds residuals and
Jacobians; which sample goes to which frame (nearest in time, averaged over
a span, a gap rule) belongs to the problem that owns the streams
(:mod:`egograph.solvers.problem`, :mod:`egograph.solvers.fixed_lag`). The
averaging that makes the accelerometer term exact is explained in
:mod:`egograph.factors.imu_acceleration`.
"""

from __future__ import annotations

import numpy as np

from egograph import lie
from egograph.factors.imu_acceleration import GRAVITY_WORLD
from egograph.factors.imu_orientation import ImuOrientationMeasurements
from egograph.recording import ImuStream


# --------------------------------------------------------------------------
# orientations: the nearest sample
# --------------------------------------------------------------------------


def nearest_samples(
    frame_stamps_ns: np.ndarray, imu_stamps_ns: np.ndarray, max_offset_ns: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Match frames to the IMU sample nearest in time.

    Args:
        frame_stamps_ns: (F,) int64 frame stamps [ns].
        imu_stamps_ns: (M,) int64 IMU sample stamps [ns], non-decreasing.
        max_offset_ns: largest accepted |frame - sample| [ns]; default half
            the median IMU period (so a sample is used only for the frames
            within +- half a period of it).

    Returns:
        ``(frame_idx, sample_idx)``: (K,) int64 indices of the frames that
        have a sample within ``max_offset_ns``, in frame order, and the index
        of that sample (ties go to the earlier sample).
    """
    f = np.asarray(frame_stamps_ns)
    s = np.asarray(imu_stamps_ns)
    if f.ndim != 1 or s.ndim != 1:
        raise ValueError("stamps must be 1-D arrays")
    if not (np.issubdtype(f.dtype, np.integer) and np.issubdtype(s.dtype, np.integer)):
        raise TypeError("stamps must be integer nanoseconds")
    f = f.astype(np.int64)
    s = s.astype(np.int64)
    if np.any(np.diff(s) < 0):
        raise ValueError("IMU stamps must be non-decreasing")
    empty = np.zeros(0, dtype=np.int64)
    if len(f) == 0 or len(s) == 0:
        return empty, empty
    if max_offset_ns is None:
        if len(s) < 2:
            raise ValueError("max_offset_ns is needed with fewer than 2 IMU samples")
        max_offset_ns = int(np.median(np.diff(s))) // 2
    if max_offset_ns < 0:
        raise ValueError("max_offset_ns must be >= 0")
    right = np.clip(np.searchsorted(s, f, side="left"), 0, len(s) - 1)
    left = np.clip(right - 1, 0, len(s) - 1)
    d_left = np.abs(f - s[left])
    d_right = np.abs(s[right] - f)
    pick = np.where(d_left <= d_right, left, right)
    offset = np.minimum(d_left, d_right)
    keep = offset <= max_offset_ns
    return np.nonzero(keep)[0].astype(np.int64), pick[keep].astype(np.int64)


def orientation_measurements(
    frame_stamps_ns: np.ndarray, stream: ImuStream, max_offset_ns: int | None = None, clock_offset_s: float = 0.0
) -> tuple[np.ndarray, ImuOrientationMeasurements]:
    """``(frame_idx (K,), samples)`` of the frames that have a sample of
    ``stream`` within ``max_offset_ns`` of their instant on the IMU's clock
    (frame stamp + ``clock_offset_s``; see :func:`nearest_samples`): each
    one's reported orientation, gyroscope rate (0 where not finite) and the
    frame's stamp minus the sample's [s] (:class:`~egograph.factors.imu_orientation.ImuOrientationMeasurements`)."""
    frames = np.asarray(frame_stamps_ns, dtype=np.int64)
    frame_idx, sample_idx = nearest_samples(frames + _ns(clock_offset_s), stream.stamps_ns, max_offset_ns)
    q = lie.check_unit_quaternions(stream.q_world_sensor[sample_idx], f"IMU {stream.name} q_world_sensor")
    omega = np.asarray(stream.angular_velocity, dtype=float)[sample_idx].reshape(-1, 3)
    omega = np.where(np.all(np.isfinite(omega), axis=1, keepdims=True), omega, 0.0)
    lead = (frames[frame_idx] - np.asarray(stream.stamps_ns, dtype=np.int64)[sample_idx]) * 1e-9
    return frame_idx, ImuOrientationMeasurements(lie.quat_to_matrix(q), omega, lead)


def _ns(seconds: float) -> int:
    return int(round(float(seconds) * 1e9))


# --------------------------------------------------------------------------
# specific force: hat averages over each frame's span
# --------------------------------------------------------------------------


MAX_GAP_PERIODS = 1.5
"""Longest gap between IMU samples (or between a frame and the nearest
sample inside its span), in median sample periods, that still gives a frame
its measurement: the hat average needs the span covered."""


def acceleration_measurements(
    frame_stamps_ns: np.ndarray, stream: ImuStream, clock_offset_s: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each interior frame's hat-weighted average of ``R_meas f`` (:mod:`egograph.factors.imu_acceleration`)
    and its rate of change.

    Args:
        frame_stamps_ns: (T,) int64 increasing frame stamps [ns].
        stream: the IMU's samples (stamps non-decreasing); samples whose
            specific force is not finite are left out.
        clock_offset_s: the IMU's clock offset [s]: sample stamp ``s`` is
            averaged at true time ``s - clock_offset_s``.

    Returns:
        ``(frames (K,), v_world (K, 3), v_rate (K, 3))``, see
        :func:`hat_averages` and :func:`rates_of_change`.
    """
    if len(stream.stamps_ns) < 2:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.zeros((0, 3))
    s, rotated = rotated_specific_force(stream)
    frames, v = hat_averages(frame_stamps_ns, s - _ns(clock_offset_s), rotated, float(np.median(np.diff(stream.stamps_ns))))
    return frames, v, rates_of_change(frame_stamps_ns, frames, v)


def rates_of_change(frame_stamps_ns: np.ndarray, frames: np.ndarray, values: np.ndarray) -> np.ndarray:
    """(K, d) rate [unit/s] of ``values`` (K, d) given on ``frames`` (K,)
    ascending: the central difference over the neighbouring frames where
    both have a value, one-sided where one has, 0 where neither (the
    accelerometer term's first-order model of a clock offset,
    :mod:`egograph.factors.imu_acceleration`)."""
    frames = np.asarray(frames, dtype=np.int64)
    values = np.asarray(values, dtype=float)
    t = np.asarray(frame_stamps_ns, dtype=np.int64)[frames] * 1e-9
    out = np.zeros_like(values)
    if len(frames) < 2:
        return out
    has_prev = np.r_[False, np.diff(frames) == 1]
    has_next = np.r_[np.diff(frames) == 1, False]
    lo = np.where(has_prev, np.arange(len(frames)) - 1, np.arange(len(frames)))
    hi = np.where(has_next, np.arange(len(frames)) + 1, np.arange(len(frames)))
    span = t[hi] - t[lo]
    ok = span > 0
    out[ok] = (values[hi[ok]] - values[lo[ok]]) / span[ok, None]
    return out


def rotated_specific_force(stream: ImuStream) -> tuple[np.ndarray, np.ndarray]:
    """The samples with a finite specific force: stamps (M,) [ns] and
    ``R_meas f`` (M, 3) [m/s^2] (:mod:`egograph.factors.imu_acceleration`); stamps must be non-decreasing."""
    s = np.asarray(stream.stamps_ns, dtype=np.int64)
    if np.any(np.diff(s) < 0):
        raise ValueError(f"IMU {stream.name}: stamps must be non-decreasing")
    force = np.asarray(stream.specific_force, dtype=float)
    ok = np.all(np.isfinite(force), axis=1)
    q = lie.check_unit_quaternions(stream.q_world_sensor[ok], f"IMU {stream.name} q_world_sensor")
    return s[ok], np.einsum("nij,nj->ni", lie.quat_to_matrix(q), force[ok])


def acceleration_magnitudes(v_samples: np.ndarray) -> np.ndarray:
    """(M,) acceleration magnitudes ``|a|`` [m/s^2] of the sensor point from
    samples ``v = R_meas f`` (M, 3): ``|v + g|``, since the heading error
    turns about gravity (``Rz(-h) v + g = a``, module docstring) and leaves
    the magnitude alone: no calibration is needed."""
    return np.linalg.norm(np.asarray(v_samples, dtype=float).reshape(-1, 3) + GRAVITY_WORLD, axis=1)


def peak_accelerations(frame_stamps_ns: np.ndarray, sample_stamps_ns: np.ndarray, v_samples: np.ndarray) -> np.ndarray:
    """(T,) largest :func:`acceleration_magnitudes` [m/s^2] of the samples in
    each frame's interval ``(t-1, t]``; NaN for frame 0 and for intervals
    without a sample."""
    f = np.asarray(frame_stamps_ns, dtype=np.int64)
    s = np.asarray(sample_stamps_ns, dtype=np.int64)
    out = np.full(len(f), np.nan)
    if len(f) < 2 or len(s) == 0:
        return out
    k = np.searchsorted(f, s, side="left")  # f[k-1] < s <= f[k]
    inside = (k >= 1) & (k < len(f))
    np.fmax.at(out, k[inside], acceleration_magnitudes(np.asarray(v_samples)[inside]))
    return out


def hat_averages(
    frame_stamps_ns: np.ndarray, sample_stamps_ns: np.ndarray, v_samples: np.ndarray, period_ns: float
) -> tuple[np.ndarray, np.ndarray]:
    """Hat-weighted averages of samples on the frames (:mod:`egograph.factors.imu_acceleration`).

    Args:
        frame_stamps_ns: (T,) int64 increasing frame stamps [ns].
        sample_stamps_ns: (M,) int64 non-decreasing sample stamps [ns].
        v_samples: (M, 3) ``R_meas f`` [m/s^2] of each sample.
        period_ns: the IMU's sample period [ns] (for the gap rule,
            :data:`MAX_GAP_PERIODS`).

    Returns:
        ``(frames (K,), v_world (K, 3))``: the frames ``1 <= t <= T - 2``
        whose span ``(t-1, t+1)`` is covered by samples, and their averages.
    """
    f_stamps = np.asarray(frame_stamps_ns, dtype=np.int64)
    s = np.asarray(sample_stamps_ns, dtype=np.int64)
    T = len(f_stamps)
    if T < 3 or len(s) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 3))
    # each sample in interval k = [f_k, f_k+1) feeds the falling hat of frame k and the rising one of k + 1
    k = np.searchsorted(f_stamps, s, side="right") - 1
    inside = (k >= 0) & (k < T - 1)
    s, rotated, k = s[inside], np.asarray(v_samples, dtype=float)[inside], k[inside]
    rising = (s - f_stamps[k]) / (f_stamps[k + 1] - f_stamps[k]).astype(float)
    w = np.zeros(T)
    v = np.zeros((T, 3))
    np.add.at(w, k, 1.0 - rising)
    np.add.at(w, k + 1, rising)
    np.add.at(v, k, (1.0 - rising)[:, None] * rotated)
    np.add.at(v, k + 1, rising[:, None] * rotated)
    covered = _intervals_covered(f_stamps, s, MAX_GAP_PERIODS * period_ns)
    frames = np.arange(1, T - 1)
    frames = frames[covered[frames - 1] & covered[frames] & (w[frames] > 0)]
    return frames.astype(np.int64), v[frames] / w[frames, None]


def _intervals_covered(f_stamps: np.ndarray, s: np.ndarray, max_gap_ns: float) -> np.ndarray:
    """(T-1,) whether each frame interval has no gap longer than ``max_gap_ns``
    between its ends and the samples inside it."""
    points = np.concatenate([f_stamps, s])
    is_frame = np.concatenate([np.ones(len(f_stamps), bool), np.zeros(len(s), bool)])
    order = np.lexsort((~is_frame, points))  # a sample on a frame stamp comes after the frame
    points = points[order]
    interval = np.searchsorted(f_stamps, points[:-1], side="right") - 1
    gaps = np.diff(points).astype(float)
    widest = np.zeros(len(f_stamps) - 1)
    valid = (interval >= 0) & (interval < len(f_stamps) - 1)
    np.maximum.at(widest, interval[valid], gaps[valid])
    return widest <= max_gap_ns
