"""IMU orientation (eq. 5.16) and a weak prior on the IMU calibration.

::

    frame0 (root + joints) --FK--> R_world_seg --R_seg_imu (mounting i)--> R_world_imu
        --Rz(heading i)--> R_world_sensor_est  <->  measured R_world_sensor, carried to the frame's
                                                    time on the IMU's clock (clock offset i, gyroscope)

    mounting i, heading i, clock offset i  -->  calibration prior (toward identity, 0 and 0)

Orientation residual (3): ``Log(M^T R_est) / sigma`` with

    R_est = Rz(h) R_world_seg(x) R_seg_imu,
    M     = R_k Exp(omega_k (lead_k + delta)),

``R_k`` the reported orientation of the sample next to the frame, ``omega_k``
its gyroscope rate [rad/s] (sensor frame: the right rate of the reported
orientation), ``lead_k`` [s] the frame's stamp minus the sample's and
``delta`` [s] the IMU's clock offset (its stamps = true time + delta, so the
frame's instant is stamped ``t + delta`` on the IMU's clock). ``M`` is the
reported orientation at that instant, at constant rate from the sample:
exact for a constant rate, within ``|omega_dot| tau^2 / 2`` otherwise
(``tau = lead_k + delta``: offline within half a sample period plus how
far ``delta`` moved since the stage began, each stage re-picking the
samples at the offsets it starts from; in the stream, which
carries the latest sample forward, up to a period plus the offset, 47 ms
for 60 Hz and 30 ms: 0.6 deg at a wrist's 10 rad/s^2). Why: the nearest 60 Hz sample is up to 8 ms off the
frame, and a real IMU's clock tens of ms off the cameras' (Kalibr and
VINS-Mono estimate the same temporal offset).

the model of the sensor's own fusion output (see :mod:`egograph.sim.imus` and
the profile's ``imus`` block): ``R_seg_imu`` is the unknown mounting of IMU
``i`` on its segment (``ImuPlacement.segment``) and ``h`` [rad] the heading
(yaw about world z) error its fusion has left. Units: [rad] before
whitening; a Huber kernel (per frame, in sigmas) caps sensor glitches and
magnetic disturbances.

Jacobians (``e = Log(R_meas^T R_est)``, ``Jr^-1`` the inverse right
Jacobian of SO(3) at ``e``; every perturbation is written as a right one of
``R_est``, then ``de = Jr^-1(e) d``):

* configuration: ``R_world_seg <- R_world_seg Exp(J_seg dx)`` gives
  ``R_est <- R_est Exp(R_seg_imu^T J_seg dx)``, so
  ``de/dx = Jr^-1(e) R_seg_imu^T J_seg`` (``J_seg`` from
  :meth:`BodyModel.rotation_jacobians`);
* mounting (right perturbation ``R_seg_imu <- R_seg_imu Exp(d)``):
  ``de/dd = Jr^-1(e)``;
* heading (``h <- h + dh``, the Vector(1) key; ``Rz(h + dh) = Exp(z dh) Rz(h)``
  is a rotation about world z on the left): ``Exp(z dh) R_est =
  R_est Exp(R_est^T z dh)``, so ``de/dh = Jr^-1(e) R_est^T z``;
* clock offset (``M <- M Exp(omega_k d_delta)``): ``E = M^T R_est`` becomes
  ``Exp(-omega_k d_delta) E = E Exp(-E^T omega_k d_delta)``, so
  ``de/d_delta = -Jr^-1(e) E^T omega_k``.

Calibration prior (5): ``[Log(R_seg_imu) / sigma_mounting ; h / sigma_heading ;
delta / sigma_clock]``, Jacobian ``diag(Jr^-1(Log R_seg_imu) / sigma_mounting,
1 / sigma_heading, 1 / sigma_clock)``; role ``calibration`` only (no frames).

Mounting twist prior (1, only for the segments of
``CalibrationPriorConfig.sigma_twist_rad``): ``a . Log(R_seg_imu) / sigma_twist``,
``a`` the segment's unit long axis, Jacobian ``a^T Jr^-1(Log R_seg_imu) / sigma_twist``
on the mounting. A forearm turned about its own axis with its IMU's mounting
turned back changes no measurement (no keypoint lies off the forearm's axis:
``tests/solvers/test_observability.py``), so a prior decides that turn;
without this one the forearm's per-frame twist prior (rest pose, every frame
counted again) decides it and the mounting takes the wearer's own pronation
(measured: 10-30 deg in the dataset-2 clips). The device's nominal placement
holds it instead.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.factors.core import (
    CALIBRATION_DIM,
    BodyBatch,
    CalibrationState,
    Linearization,
    check_kernel,
    custom_factor,
    robust_whiten,
)
from egograph.recording import ImuPlacement

Z_WORLD = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class ImuOrientationConfig:
    """Noise of an IMU's reported orientation.

    Attributes:
        sigma_rad: orientation noise [rad] per axis (the profile's sensors
            report 1 deg; 2 deg leaves room for soft-tissue motion of the strap).
        kernel: robust kernel per frame ("huber", "cauchy") or None.
        kernel_threshold: kernel width [sigmas].
    """

    sigma_rad: float = float(np.deg2rad(2.0))
    kernel: str | None = "huber"
    kernel_threshold: float = 3.0

    def __post_init__(self) -> None:
        if not self.sigma_rad > 0:
            raise ValueError("ImuOrientationConfig.sigma_rad must be > 0")
        check_kernel("ImuOrientationConfig", self.kernel, self.kernel_threshold)


@dataclass(frozen=True)
class CalibrationPriorConfig:
    """Weak prior of an IMU's calibration; it only regularises (gauge and
    poorly excited directions), the orientation factors determine it.

    Attributes:
        sigma_mounting_rad: spread [rad] of the mounting ``R_seg_imu`` about
            identity: mountings are within tens of degrees of nominal.
        sigma_heading_rad: spread [rad] of the heading error about 0 (what
            a heading reset leaves, plus drift).
        sigma_clock_offset_s: spread [s] of the IMU's clock offset against
            the cameras about 0 (wireless IMUs synchronised to tens of ms;
            the orientation factor's model holds for offsets of a few
            frames, so a larger known offset belongs in the stamps).
        sigma_twist_rad: segment name -> spread [rad] of the mounting's twist
            about that segment's long axis, for segments whose own turn no
            sensor of the rig sees (the forearms: no hand keypoint), so the
            nominal placement holds it (module docstring). Measured, 21
            clips seed 0, offline, forearms: none (the pronation prior
            decides) MPJPE 2.85 cm, bone orientation 12.1 deg (IMU bones
            12.9), mounting 13.1; 5 deg: 2.81 / 11.1 (11.4) / 11.4; 2 deg:
            2.80 / 10.4 (10.4) / 10.6, the wrists' twist error then that of
            the true mountings (4.4 and 8.9 deg against 4.1 and 8.8). Not
            the shanks: a bending knee shows their turn.
    """

    sigma_mounting_rad: float = float(np.deg2rad(30.0))
    sigma_heading_rad: float = float(np.deg2rad(45.0))
    sigma_clock_offset_s: float = 0.05
    sigma_twist_rad: dict[str, float] = field(
        default_factory=lambda: {"l_forearm": float(np.deg2rad(2.0)), "r_forearm": float(np.deg2rad(2.0))}
    )

    def __post_init__(self) -> None:
        if not (self.sigma_mounting_rad > 0 and self.sigma_heading_rad > 0 and self.sigma_clock_offset_s > 0):
            raise ValueError("CalibrationPriorConfig sigmas must be > 0")
        unknown = sorted(set(self.sigma_twist_rad) - {s for s in sk.SEGMENT_INDEX if sk.SEGMENT_INDEX[s] in sk.PRIMARY_CHILD})
        if unknown:
            raise ValueError(f"CalibrationPriorConfig.sigma_twist_rad: {unknown} are not segments with a long axis")
        if not all(v > 0 for v in self.sigma_twist_rad.values()):
            raise ValueError("CalibrationPriorConfig.sigma_twist_rad: sigmas must be > 0")


@dataclass(frozen=True)
class ImuOrientationMeasurements:
    """N reported samples, each next to one frame (module docstring).

    Attributes:
        R_world_sensor: (N, 3, 3) reported orientations ``R_k``.
        omega_sensor: (N, 3) their gyroscope rates [rad/s], sensor frame
            (0 where the sample has none: no carrying to the frame).
        lead_s: (N,) the frame's stamp minus the sample's [s].
    """

    R_world_sensor: np.ndarray
    omega_sensor: np.ndarray
    lead_s: np.ndarray

    @staticmethod
    def at_stamps(R_world_sensor: np.ndarray) -> "ImuOrientationMeasurements":
        """Samples taken at their frames' stamps, no rate."""
        R = np.asarray(R_world_sensor, dtype=float).reshape(-1, 3, 3)
        return ImuOrientationMeasurements(R, np.zeros((len(R), 3)), np.zeros(len(R)))

    def take(self, rows: np.ndarray) -> "ImuOrientationMeasurements":
        return ImuOrientationMeasurements(self.R_world_sensor[rows], self.omega_sensor[rows], self.lead_s[rows])


# --------------------------------------------------------------------------
# placement
# --------------------------------------------------------------------------


def placement_segment(placement: ImuPlacement) -> int:
    """Segment index (:data:`skeleton.SEGMENTS`) an IMU is strapped to."""
    if placement.segment not in sk.SEGMENT_INDEX:
        raise ValueError(f"IMU {placement.name!r}: unknown segment {placement.segment!r}")
    return sk.SEGMENT_INDEX[placement.segment]


# --------------------------------------------------------------------------
# orientation factor
# --------------------------------------------------------------------------


def measured_at_frame(
    R_world_sensor_meas: np.ndarray, omega_sensor: np.ndarray, lead_s: np.ndarray, clock_offset_s: float | np.ndarray
) -> np.ndarray:
    """(N, 3, 3) ``M = R_k Exp(omega_k (lead_k + delta))``: the reported
    orientation at the frames' instants on the IMU's clock (module docstring)."""
    tau = np.asarray(lead_s, dtype=float) + clock_offset_s
    return R_world_sensor_meas @ lie.so3_exp(np.asarray(omega_sensor, dtype=float) * tau[..., None])


def imu_orientation_residual(
    R_world_sensor_meas: np.ndarray, R_world_seg: np.ndarray, R_seg_imu: np.ndarray, heading_rad: float | np.ndarray
) -> np.ndarray:
    """(N, 3) raw residual [rad]: ``Log(M^T Rz(heading) R_world_seg R_seg_imu)``,
    ``M`` the measurement at the frame (:func:`measured_at_frame`)."""
    R_est = lie.rot_z(heading_rad) @ R_world_seg @ R_seg_imu
    return lie.so3_log(np.swapaxes(R_world_sensor_meas, -1, -2) @ R_est)


def _linearize(
    batch: BodyBatch,
    frames: np.ndarray,
    meas: ImuOrientationMeasurements,
    segment: int,
    calib: CalibrationState,
    imu: int,
    config: ImuOrientationConfig,
) -> Linearization:
    n = batch.num_frames
    frames = np.asarray(frames)
    if frames.shape != (n,) or meas.R_world_sensor.shape != (n, 3, 3):
        raise ValueError(
            f"imu_orientation: expected frames ({n},) and R_meas ({n}, 3, 3), got {frames.shape}, {meas.R_world_sensor.shape}"
        )
    R_seg_imu, heading = np.asarray(calib.R_seg_imu[imu], dtype=float), float(calib.heading[imu])
    M = measured_at_frame(meas.R_world_sensor, meas.omega_sensor, meas.lead_s, float(calib.clock_offset_s[imu]))
    R_ws = batch.kin.R_world_seg[:, segment]
    raw = imu_orientation_residual(M, R_ws, R_seg_imu, heading)
    R_est = lie.rot_z(heading) @ R_ws @ R_seg_imu  # for the heading and clock Jacobians
    E = np.swapaxes(M, -1, -2) @ R_est
    Jr_inv = lie.so3_right_jacobian_inverse(raw)  # (N, 3, 3)
    J_seg = batch.body.rotation_jacobians(batch.kin, np.array([segment]))[:, 0]  # (N, 3, 75)
    J_cfg = Jr_inv @ (R_seg_imu.T @ J_seg)
    J_heading = np.einsum("nij,nkj,k->ni", Jr_inv, R_est, Z_WORLD)  # Jr^-1 R_est^T z
    J_clock = -np.einsum("nij,nkj,nk->ni", Jr_inv, E, meas.omega_sensor)  # -Jr^-1 E^T omega
    J_cal = np.concatenate([Jr_inv, J_heading[..., None], J_clock[..., None]], axis=-1)
    s = config.sigma_rad
    e = (raw / s)[:, None, :]
    r, J = robust_whiten(
        e, {"frame0": (J_cfg / s)[:, None], "calibration": (J_cal / s)[:, None]}, config.kernel, config.kernel_threshold
    )
    return Linearization.dense(
        "imu_orientation", frames[:, None], r, J, imu=np.full(n, imu, dtype=np.int64), raw=raw, meta={"segment": segment}
    )


def linearize_imu_orientation(
    batch: BodyBatch,
    frames: np.ndarray,
    meas: ImuOrientationMeasurements,
    segment: int,
    imu: int,
    calib: CalibrationState,
    config: ImuOrientationConfig,
) -> Linearization:
    """Orientation factors of N frames of IMU ``imu`` (on ``segment``).

    Args:
        batch: those frames' configurations (N items).
        frames: (N,) their frame indices.
        meas: the samples next to those frames (N items,
            :func:`~egograph.solvers.alignment.orientation_measurements`).
        segment: segment index of the IMU (:func:`placement_segment`).
        imu: IMU index; its mounting, heading and clock offset in ``calib`` are used.
        calib: current calibration of the rig's IMUs.
    """
    return _linearize(batch, frames, meas, segment, calib, imu, config)


def make_imu_orientation_factor(
    t: int, meas: ImuOrientationMeasurements, segment: int, imu: int, body: BodyModel, config: ImuOrientationConfig
):
    """Nonlinear orientation factor of frame ``t`` and IMU ``imu`` (keys: frame t,
    mounting(imu), heading(imu), clock_offset(imu)); ``meas`` holds one sample."""

    def one(batches, lengths, calib):
        # custom_factor's calibration holds this one IMU at index 0
        return _linearize(batches["frame0"], np.array([t]), meas, segment, calib, 0, config)

    return custom_factor(one, body, (t,), 3, imu=imu)


# --------------------------------------------------------------------------
# calibration prior
# --------------------------------------------------------------------------


def calibration_prior_residual(R_seg_imu: np.ndarray, heading_rad: np.ndarray, clock_offset_s: np.ndarray) -> np.ndarray:
    """(I, 5) raw residual: mounting rotation vector ``Log(R_seg_imu)`` [rad], heading [rad], clock offset [s]."""
    return np.concatenate(
        [lie.so3_log(R_seg_imu), np.asarray(heading_rad, dtype=float)[:, None], np.asarray(clock_offset_s, dtype=float)[:, None]],
        axis=-1,
    )


def _linearize_prior(
    R_seg_imu: np.ndarray, heading: np.ndarray, clock_offset_s: np.ndarray, imus: np.ndarray, config: CalibrationPriorConfig
) -> Linearization:
    R_seg_imu = np.asarray(R_seg_imu, dtype=float).reshape(-1, 3, 3)
    heading = np.asarray(heading, dtype=float).reshape(-1)
    n = len(R_seg_imu)
    clock = np.asarray(clock_offset_s, dtype=float).reshape(-1)
    if heading.shape != (n,) or clock.shape != (n,):
        raise ValueError(f"calibration_prior: {n} mountings but {heading.shape} headings, {clock.shape} clock offsets")
    raw = calibration_prior_residual(R_seg_imu, heading, clock)
    sig = np.array([config.sigma_mounting_rad] * 3 + [config.sigma_heading_rad, config.sigma_clock_offset_s])
    J = np.zeros((n, CALIBRATION_DIM, CALIBRATION_DIM))
    J[:, 0:3, 0:3] = lie.so3_right_jacobian_inverse(raw[:, 0:3])
    J[:, 3, 3] = J[:, 4, 4] = 1.0
    return Linearization.dense(
        "calibration_prior",
        np.zeros((n, 0), dtype=np.int64),
        raw / sig,
        {"calibration": J / sig[None, :, None]},
        imu=np.asarray(imus, dtype=np.int64),
        raw=raw,
    )


def linearize_calibration_prior(calib: CalibrationState, config: CalibrationPriorConfig) -> Linearization:
    """Calibration priors of every IMU of ``calib`` (item i = IMU i, frames (I, 0))."""
    R = np.asarray(calib.R_seg_imu, dtype=float).reshape(-1, 3, 3)
    return _linearize_prior(R, calib.heading, calib.clock_offset_s, np.arange(len(R)), config)


def mounting_twist_axes(imus: Sequence[ImuPlacement], body: BodyModel, config: CalibrationPriorConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The IMUs whose mounting twist ``config`` holds: (rig IMU indices (K,),
    unit long axes of their segments (K, 3) in the segment frames, sigmas (K,) [rad])."""
    held = [(i, p.segment) for i, p in enumerate(imus) if p.segment in config.sigma_twist_rad]
    index = np.array([i for i, _ in held], dtype=np.int64)
    axes = body.long_axes([sk.SEGMENT_INDEX[seg] for _, seg in held])
    sigmas = np.array([config.sigma_twist_rad[seg] for _, seg in held], dtype=float)
    return index, axes, sigmas


def linearize_mounting_twist(R_seg_imu: np.ndarray, imus: np.ndarray, axes: np.ndarray, sigmas: np.ndarray) -> Linearization:
    """Mounting twist priors (module docstring) of K IMUs: their mountings
    ``R_seg_imu`` (K, 3, 3), rig indices ``imus`` (K,), unit axes (K, 3) and
    sigmas (K,) [rad]; ``raw`` holds the twists [rad]."""
    w = lie.so3_log(np.asarray(R_seg_imu, dtype=float).reshape(-1, 3, 3))
    twist = np.einsum("ki,ki->k", axes, w)
    J = np.zeros((len(imus), 1, CALIBRATION_DIM))
    J[:, 0, :3] = np.einsum("ki,kij->kj", axes, lie.so3_right_jacobian_inverse(w)) / sigmas[:, None]
    return Linearization.dense(
        "mounting_twist", np.zeros((len(imus), 0), dtype=np.int64), (twist / sigmas)[:, None],
        {"calibration": J}, imu=np.asarray(imus, dtype=np.int64), raw=twist[:, None],
    )


def make_mounting_twist_factor(imu: int, axis: np.ndarray, sigma: float):
    """Nonlinear mounting twist prior of IMU ``imu`` (key: its calibration)."""
    axes, sigmas = np.asarray(axis, dtype=float).reshape(1, 3), np.array([float(sigma)])

    def one(batches, lengths, calib):
        return linearize_mounting_twist(calib.R_seg_imu, np.array([imu]), axes, sigmas)

    return custom_factor(one, None, (), 1, imu=imu)


def make_calibration_prior_factor(imu: int, config: CalibrationPriorConfig):
    """Nonlinear calibration prior of IMU ``imu`` (keys: mounting(imu), heading(imu), clock_offset(imu))."""

    def one(batches, lengths, calib):
        return _linearize_prior(calib.R_seg_imu, calib.heading, calib.clock_offset_s, np.array([imu]), config)

    # no frame and no length key: custom_factor never touches the body
    return custom_factor(one, None, (), CALIBRATION_DIM, imu=imu)

