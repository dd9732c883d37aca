"""IMU specific force: the accelerometer pins the sensor point's acceleration.

::

    frame0 (t-1) --FK--> p_world_imu(t-1) --+
    frame1 (t)   --FK--> p_world_imu(t)   --+--> second divided difference a_model(t)  [m/s^2]
    frame2 (t+1) --FK--> p_world_imu(t+1) --+            (lengths: the point moves with the bones)

    samples j in (t-1, t+1):  f_j (sensor frame), R_world_sensor_j (reported, heading error h)
        --hat-weighted sum--> v(t) = sum_j w_j R_meas_j f_j      (heading-rotated world frame)
    heading(i), clock offset(i) (calibration role) --> a_meas(t) = Rz(-h) (v(t) + delta v'(t)) + g_world

Residual (3) per IMU and interior frame: ``(a_model - a_meas) / sigma`` [m/s^2]
before whitening, Huber per frame (heel strikes, soft-tissue shocks).

Why a divided difference of frames, not samples. For any trajectory,
``((p2 - p1) / dt1 - (p1 - p0) / dt0) / ((dt0 + dt1) / 2)`` equals the
acceleration averaged with the normalised hat function that rises from
frame t-1 to frame t and falls to frame t+1 (the degree-1 B-spline on those
three stamps, the Peano kernel of the divided difference). So the model side
is exact for the estimator's frames at any spacing (30 Hz cameras, gaps) and
the measurement side is the same average of the accelerometer samples in
that span (trapezoidal weights, normalised; at 60 Hz IMU / 30 Hz frames the
weights are 1/4, 1/2, 1/4 on the samples at t - dt/2, t, t + dt/2). A span
with a gap in the IMU stream longer than
:data:`~egograph.solvers.alignment.MAX_GAP_PERIODS` sample periods gives no
measurement (logged by the problem builder; the averaging is in
:mod:`egograph.solvers.alignment`).

Clocks. The IMU's stamps are true time plus its clock offset ``delta``
(:mod:`egograph.factors.imu_orientation`), so the samples averaged over a
frame's span on the IMU's clock are those of the true span shifted by
``delta``; to first order the true span's average is ``v(t) + delta v'(t)``,
``v'`` the averages' rate of change over the neighbouring frames
(:func:`~egograph.solvers.alignment.rates_of_change`). Exact for a
constant rate, and small against the noise otherwise (a wrist's 50 m/s^3
over 30 ms is 1.5 m/s^2, the second-order term a few percent of it).

Frames. The sensor's reported orientation ``R_meas = Rz(h) R_world_sensor``
(:mod:`egograph.factors.imu_orientation`) rotates its specific force
``f = R_world_sensor^T (a - g)`` into the world up to that heading error:
``R_meas f = Rz(h) (a - g)``, and ``Rz(-h) g = g``, so
``a = Rz(-h) R_meas f + g``. The mounting ``R_seg_imu`` drops out (the sensor
reports its own orientation); the heading does not, and is a variable.
The sensor point is the placement's nominal one, a fraction ``along`` of the
way from the segment's joint to its primary child joint, on the bone axis
(as :mod:`egograph.sim.imus` places it; a real strap sits a few cm off the
axis, which adds rotational terms the Huber kernel must absorb).

Jacobians (``c = (c0, c1, c2)`` the divided-difference weights,
``J_imu = (1 - along) J_joint + along J_child`` from
:meth:`BodyModel.point_jacobians` / :meth:`BodyModel.length_jacobians`):

* frame k: ``c_k J_imu(x_k) / sigma``; lengths: ``sum_k c_k J_imu,L(x_k) / sigma``;
* heading (``Rz(-(h + dh)) v = Exp(-z dh) Rz(-h) v``, ``v`` here the
  shifted average): ``d(-Rz(-h) v)/dh = z x (Rz(-h) v)``, divided by
  sigma; clock offset: ``-Rz(-h) v' / sigma``; the mounting columns are zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.model import NV, BodyModel
from egograph.factors.core import (
    CALIBRATION_DIM,
    BodyBatch,
    CalibrationState,
    Linearization,
    check_kernel,
    custom_factor,
    robust_whitening,
)
from egograph.recording import ImuPlacement

GRAVITY_WORLD = np.array([0.0, 0.0, -9.81])
"""Gravity [m/s^2] in the world frame (z up)."""

Z_WORLD = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class ImuAccelerationConfig:
    """Noise of the accelerometer term.

    Attributes:
        sigma_mps2: acceleration noise [m/s^2] per axis of one frame's
            averaged measurement. Not the sensor's white noise alone
            (0.1 m/s^2 in the profile): a 2 deg error of the reported
            orientation leaks 0.34 m/s^2 of gravity into the horizontal, the
            strap moves on soft tissue, and the model's frames sample the
            motion at 30 Hz. Measured on 2 benchmark clips (seed 0, the
            solver's stages): 0.5 m/s^2 gave MPJPE 3.31 / 2.56 cm (walk /
            wave-both-hands), 1.0 gave 2.99 / 2.61.
        kernel: robust kernel per frame ("huber", "cauchy") or None.
        kernel_threshold: kernel width [sigmas].
    """

    sigma_mps2: float = 1.0
    kernel: str | None = "huber"
    kernel_threshold: float = 3.0

    def __post_init__(self) -> None:
        if not self.sigma_mps2 > 0:
            raise ValueError("ImuAccelerationConfig.sigma_mps2 must be > 0")
        check_kernel("ImuAccelerationConfig", self.kernel, self.kernel_threshold)


@dataclass(frozen=True)
class ImuPoint:
    """Where an IMU sits on the body: ``along`` of the way from joint
    ``segment`` (the segment's origin) to joint ``child``."""

    segment: int
    child: int
    along: float


def imu_point(placement: ImuPlacement) -> ImuPoint:
    """The sensor point of a placement (an end segment has no long axis: its joint)."""
    if placement.segment not in sk.SEGMENT_INDEX:
        raise ValueError(f"IMU {placement.name!r}: unknown segment {placement.segment!r}")
    s = sk.SEGMENT_INDEX[placement.segment]
    if s not in sk.PRIMARY_CHILD:
        return ImuPoint(s, s, 0.0)
    return ImuPoint(s, sk.PRIMARY_CHILD[s], float(placement.along))


# --------------------------------------------------------------------------
# factor
# --------------------------------------------------------------------------


def difference_weights(dt0_s: np.ndarray, dt1_s: np.ndarray) -> np.ndarray:
    """(N, 3) weights [1/s^2] of the second divided difference on frames
    (t-1, t, t+1) with intervals ``dt0``, ``dt1`` [s]."""
    dt0 = np.asarray(dt0_s, dtype=float)
    dt1 = np.asarray(dt1_s, dtype=float)
    half = 0.5 * (dt0 + dt1)
    c0, c2 = 1.0 / (dt0 * half), 1.0 / (dt1 * half)
    return np.stack([c0, -(c0 + c2), c2], axis=-1)


def imu_acceleration_residual(
    p_world_imu: np.ndarray, dt0_s: np.ndarray, dt1_s: np.ndarray, v_world_meas: np.ndarray, heading_rad: float
) -> np.ndarray:
    """(N, 3) raw residual [m/s^2]: divided difference of the sensor point's
    positions ``p_world_imu`` (N, 3 frames, 3) [m] less ``Rz(-h) v + g``."""
    c = difference_weights(dt0_s, dt1_s)
    a_model = np.einsum("nk,nki->ni", c, p_world_imu)
    return a_model - (np.asarray(v_world_meas) @ lie.rot_z(-heading_rad).T + GRAVITY_WORLD)


def _point(batch: BodyBatch, point: ImuPoint) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The sensor point (N, 3) and its Jacobians (N, 3, 75), (N, 3, 23)."""
    segs = np.array([point.segment, point.child])
    p, J, JL = batch.points(segs, np.zeros((2, 3)))
    a = point.along
    return (1 - a) * p[:, 0] + a * p[:, 1], (1 - a) * J[:, 0] + a * J[:, 1], (1 - a) * JL[:, 0] + a * JL[:, 1]


def linearize_imu_acceleration(
    batch: BodyBatch,
    rows: np.ndarray,
    frames: np.ndarray,
    dt0_s: np.ndarray,
    dt1_s: np.ndarray,
    v_world_meas: np.ndarray,
    v_rate: np.ndarray,
    point: ImuPoint,
    imu: int,
    calib: CalibrationState,
    config: ImuAccelerationConfig,
    aligned_offset_s: float = 0.0,
) -> Linearization:
    """Specific-force factors of N frame triples of IMU ``imu``.

    Args:
        batch: the configurations of the items' distinct frames, so that
            each frame's sensor point and its Jacobians are computed once
            (a frame is in up to three items).
        rows: (N, 3) the rows of ``batch`` holding frames t-1, t, t+1.
        frames: (N, 3) those frame indices.
        dt0_s, dt1_s: (N,) intervals [s] (t-1, t) and (t, t+1).
        v_world_meas: (N, 3) averaged ``R_meas f`` [m/s^2] at frame t and
            v_rate (N, 3) its rate of change [m/s^3]
            (:func:`~egograph.solvers.alignment.acceleration_measurements`).
        point: where the IMU sits (:func:`imu_point`).
        imu: IMU index; its heading and clock offset in ``calib`` are used.
        aligned_offset_s: the clock offset [s] ``v_world_meas`` was averaged
            at: the term's shift is ``(delta - aligned_offset_s) v_rate``.
    """
    rows = np.asarray(rows, dtype=np.int64)
    n = rows.shape[0]
    frames = np.asarray(frames)
    v_rate = np.asarray(v_rate, dtype=float)
    v = np.asarray(v_world_meas, dtype=float)
    if rows.shape != (n, 3) or frames.shape != (n, 3) or v.shape != (n, 3) or v_rate.shape != (n, 3):
        raise ValueError(
            f"imu_acceleration: expected rows, frames, v and v_rate of ({n}, 3), got {rows.shape}, {frames.shape}, {v.shape}, {v_rate.shape}"
        )
    h = float(calib.heading[imu])
    v = v + (float(calib.clock_offset_s[imu]) - aligned_offset_s) * v_rate
    p, J, JL = _point(batch, point)
    c = difference_weights(dt0_s, dt1_s)
    raw = imu_acceleration_residual(p[rows], dt0_s, dt1_s, v, h)
    sig = config.sigma_mps2
    r, M = robust_whitening((raw / sig)[:, None, :], config.kernel, config.kernel_threshold)
    M = np.ascontiguousarray(M[:, 0]) / sig
    jac = {role: np.empty((n, 3, dim)) for role, dim in (("frame0", NV), ("frame1", NV), ("frame2", NV), ("lengths", JL.shape[-1]))}
    _difference_rows(np.ascontiguousarray(J), np.ascontiguousarray(JL), rows, c, M, jac["frame0"], jac["frame1"], jac["frame2"], jac["lengths"])
    J_cal = np.zeros((n, 3, CALIBRATION_DIM))
    J_cal[:, :, 3] = np.cross(Z_WORLD, v @ lie.rot_z(-h).T)
    J_cal[:, :, 4] = -(v_rate @ lie.rot_z(-h).T)
    jac["calibration"] = M @ J_cal
    return Linearization.dense(
        "imu_acceleration", frames, r, jac, imu=np.full(n, imu, dtype=np.int64), raw=raw, meta={"segment": point.segment}
    )


@njit(cache=True)
def _difference_rows(J, JL, rows, c, M, out0, out1, out2, out_len):
    """Item n's rows ``M[n] c[n, k] J[rows[n, k]]`` into ``out{k}`` (N, 3, 75)
    and ``M[n] sum_k c[n, k] JL[rows[n, k]]`` into ``out_len`` (N, 3, 23):
    the whitened divided difference of the sensor point's Jacobians."""
    N, nv, nl = rows.shape[0], J.shape[2], JL.shape[2]
    outs = (out0, out1, out2)
    for n in range(N):
        for k in range(3):
            row, ck, out = rows[n, k], c[n, k], outs[k]
            for i in range(3):
                m0, m1, m2 = M[n, i, 0] * ck, M[n, i, 1] * ck, M[n, i, 2] * ck
                for col in range(nv):
                    out[n, i, col] = m0 * J[row, 0, col] + m1 * J[row, 1, col] + m2 * J[row, 2, col]
        for i in range(3):
            for col in range(nl):
                acc = 0.0
                for k in range(3):
                    row = rows[n, k]
                    acc += c[n, k] * (M[n, i, 0] * JL[row, 0, col] + M[n, i, 1] * JL[row, 1, col] + M[n, i, 2] * JL[row, 2, col])
                out_len[n, i, col] = acc


def make_imu_acceleration_factor(
    t: int,
    dt0_s: float,
    dt1_s: float,
    v_world_meas: np.ndarray,
    v_rate: np.ndarray,
    point: ImuPoint,
    imu: int,
    body: BodyModel,
    config: ImuAccelerationConfig,
):
    """Nonlinear specific-force factor at frame ``t`` (keys: frames t-1, t,
    t+1, the bone lengths and IMU ``imu``'s calibration); ``v_world_meas``, ``v_rate`` (3,)."""
    v = np.asarray(v_world_meas, dtype=float).reshape(1, 3)
    rate = np.asarray(v_rate, dtype=float).reshape(1, 3)
    frames = np.array([[t - 1, t, t + 1]])

    def one(batches, lengths, calib):
        # custom_factor's calibration holds this one IMU at index 0
        three = BodyBatch.concatenate([batches[f"frame{k}"] for k in range(3)])
        return linearize_imu_acceleration(three, np.array([[0, 1, 2]]), frames, np.array([dt0_s]), np.array([dt1_s]), v, rate, point, 0, calib, config)

    return custom_factor(one, body, (t - 1, t, t + 1), 3, uses_lengths=True, imu=imu)
