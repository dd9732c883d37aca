"""Real-IMU evaluation: the lower-body estimator on the real Xsens + Vicon
walking trial (``../shared/data/imu/gaittoolbox-s02-walk``), IMUs only.

::

    load_gaittoolbox --nominal_sensor_frames--> Recording (9 IMUs, truth)
        |--keep the input IMUs, subsample to rate_hz, drop truth--> device recording
        |       |--> egograph-batch : smooth (offline LM, contacts inferred)
        |       |--> egograph-init  : its IMU-only first guess, not optimised
        |       '--> imu-direct     : each input IMU through its nominal mounting, nothing else
        '--truth (Vicon segments and joint centres, step flags, yaw fixes)--> metrics --> one row per method

What the estimator sees: the pelvis and the two ankle IMUs (``l_shank``,
``r_shank``: the MTx "slightly above the ankle", the protocol's "ankles and
pelvis IMUs"; the feet or the mid-shank sensors with ``inputs=``), in their
nominal segment-aligned frames (:func:`egograph.io.gaittoolbox.nominal_sensor_frames`),
subsampled from 100 Hz to ``rate_hz`` by keeping every k-th sample (so the
frames are the pelvis IMU's kept samples, on the recording's clock); no
camera, no headset, no truth. Every other stream and the whole truth are
removed before any method runs (:func:`device_recording`).

Metrics (truth and estimate paired by equal stamps; means over frames):

* **Flexion RMSE [deg]** ``hip_flexion_rmse_deg/<side>``,
  ``knee_flexion_rmse_deg/<side>`` and their mean over both sides: the
  swing-twist angle (:func:`egograph.body.limits.hinge_angles`) of the
  joint's relative rotation, ``R_pelvis^T R_thigh`` about -y (hip flexion:
  knee forwards, positive) and ``R_thigh^T R_shank`` about +y (knee flexion,
  positive), computed in the same way from the truth's Vicon segment frames
  (which use egograph's segment convention, see the importer) and from the
  estimate's segment frames. ``..._bias_deg/<side>``: the mean of estimate
  minus truth (a constant offset, e.g. a segment frame defined differently,
  is part of the RMSE).
* **Segment orientation [deg]** ``orientation_deg/<segment>`` for the pelvis,
  thighs and shanks, and their mean ``orientation_deg``: geodesic angle
  between ``Rz(psi) R_est`` and ``R_true``. ``psi`` (``heading_offset_deg``)
  is one constant heading that takes the estimate's world to Vicon's (an
  IMU-only estimate has no way to know Vicon's heading): the least-squares
  yaw over the first ``heading_window_s`` seconds and the scored segments,
  ``psi = atan2(A01 - A10, A00 + A11)`` with ``A = sum R_est R_true^T``.
* **Ankle position [cm]** ``ankle_position_cm`` (both ankles),
  ``ankle_position_cm/<ankle>``, ``ankle_position_end_cm`` (last frame),
  ``pelvis_position_cm``: 3D distance between the estimated and the true
  joint centres after a rigid horizontal alignment of the start: the
  estimate is turned by ``psi`` about the vertical and shifted horizontally
  so that the centroid of its first frame's pelvis and ankles falls on the
  truth's (heights are not aligned: the floor is z = 0 in both). The
  "pelvis" point is the midpoint of the hip joint centres in both (Vicon's
  ``PELV`` marker sits 5-10 cm from egograph's pelvis joint). The heading
  comes from the orientations rather than from the three points, whose
  20 cm baseline would turn a centimetre of error at the start into
  decimetres at the end of the walk. None for imu-direct (no translation).
  ``ankle_from_pelvis_cm``: error of the ankles relative to that pelvis
  point (turned by ``psi``), the leg pose without the global drift; it
  applies to imu-direct too.
* **Mounting** ``mounting_from_nominal_deg/<imu>``: angle of the estimated
  ``R_segment_sensor`` from the nominal placement; ``mounting_error_deg/<imu>``:
  angle from the truth mounting (importer: Vicon segment and yaw fix, only
  for the sensors with a yaw fix); ``imu_heading_error_deg/<imu>``: error
  of the estimated heading of each non-root input relative to the root's,
  against ``-(fix_imu - fix_pelvis)`` of the publisher's yaw fixes.
* **Contacts** ``contact_precision_pct``, ``contact_recall_pct`` (and per
  foot): the estimator's inferred contacts (its contact weight on the final
  estimate, :func:`egograph.solvers.batch.contact_beliefs`, above 0.5)
  against the step flags. The flags mark foot-flat only (heel strike and
  push-off read as no contact), so precision is understated by design;
  recall is the meaningful number. None for imu-direct.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.limits import hinge_angles
from egograph.body.model import BodyModel
from egograph.eval.metrics import match_stamps, rotation_errors_deg
from egograph.factors.core import CalibrationState
from egograph.factors.imu_orientation import ImuOrientationConfig
from egograph.factors.contacts import foot_contact_weights
from egograph.io.gaittoolbox import DEFAULT_TRIAL, load_gaittoolbox, nominal_sensor_frames
from egograph.recording import Estimate, ImuStream, Recording, Truth
from egograph.solvers.batch import BatchConfig, estimate_from_state, smooth
from egograph.solvers.graph import FactorsConfig, contact_beliefs
from egograph.solvers.initialise import initialise
from egograph.solvers.state import State
from egograph.solvers.problem import build_problem, root_imu

log = logging.getLogger(__name__)

__all__ = [
    "DATASET",
    "REAL_METHODS",
    "RealImuConfig",
    "default_batch_config",
    "device_recording",
    "estimate_real",
    "evaluate_gaittoolbox",
    "gaittoolbox_rows",
    "real_imu_metrics",
    "real_summary_markdown",
    "REAL_COLUMNS",
    "RealRun",
]

DATASET = "gaittoolbox-s02-walk"

REAL_METHODS: tuple[str, ...] = ("imu-direct", "egograph-init", "egograph-batch")
"""Methods of the real-IMU table, in table order."""

SCORED_SEGMENTS: tuple[str, ...] = ("pelvis", "l_thigh", "r_thigh", "l_shank", "r_shank")
"""Segments whose orientation is scored (all have Vicon truth)."""

HIP_FLEXION_AXIS = np.array([0.0, -1.0, 0.0])
"""Hip flexion (knee forwards) is a rotation of the thigh about the pelvis's -y."""

KNEE_FLEXION_AXIS = np.array([0.0, 1.0, 0.0])
"""Knee flexion is a rotation of the shank about the thigh's +y (as :data:`egograph.body.limits.KNEE_AXIS`)."""

SIDES = ("l", "r")


def default_batch_config() -> BatchConfig:
    """The smoother's settings for the real trial, fixed a priori (not fitted to the truth).

    Everything is :class:`BatchConfig`'s default except

    * the IMU orientation noise: 4 deg per axis instead of 2, for real
      straps (the MTx's own dynamic error of 1-2 deg plus skin and muscle
      motion under a strap of a few degrees in walking), with the same Huber
      kernel (3 sigmas);
    * no accelerometer factor. Measured on this trial (2026-12-13, pelvis and
      shank IMUs at 25 Hz): knee flexion RMSE 9.8 deg without, 11.4 with
      (sigma 1 m/s^2), 10.4 with sigma 3; hip flexion 12.7 against 16.6 and
      14.5; ankle position at the end 12.5 cm against 21.6 and 49.2. The
      factor's model (the sensor on the bone's axis, every sample a smooth
      acceleration) does not hold for these straps: they sit centimetres off
      the axis (a rotational term of several m/s^2 in the swing), heel
      strikes ring through them, and every 4th 100 Hz sample is kept
      without averaging. On simulated sensors it halves the unseen legs'
      error (:func:`egograph.solvers.batch.solve_stages`).
    """
    return BatchConfig(FactorsConfig(imu=ImuOrientationConfig(sigma_rad=float(np.deg2rad(4.0))), imu_acceleration=None), progress=False)


@dataclass(frozen=True)
class RealImuConfig:
    """Settings of the real-IMU evaluation.

    Attributes:
        inputs: IMU ids the estimator gets (one of them on the pelvis).
        rate_hz: estimation rate [Hz]; the 100 Hz streams are subsampled by an
            integer factor (100 / rate_hz must be an integer). 25 Hz by
            default: on this trial 50 Hz took twice as long (55 s against
            26 s) for the same accuracy (within 1 deg and 2 cm).
        heading_window_s: span [s] from the start over which the global
            heading between estimate and Vicon is fitted.
        batch: the offline smoother's settings.
    """

    inputs: tuple[str, ...] = ("pelvis", "l_shank", "r_shank")
    rate_hz: float = 25.0
    heading_window_s: float = 1.0
    batch: BatchConfig = field(default_factory=default_batch_config)

    def __post_init__(self) -> None:
        if not self.inputs:
            raise ValueError("RealImuConfig.inputs must name at least the pelvis IMU")
        if not self.rate_hz > 0 or not self.heading_window_s > 0:
            raise ValueError("RealImuConfig.rate_hz and heading_window_s must be > 0")


# --------------------------------------------------------------------------
# what the estimator sees
# --------------------------------------------------------------------------


def _stride(stamps_ns: np.ndarray, rate_hz: float) -> int:
    period_ns = int(np.median(np.diff(stamps_ns)))
    stride = 1e9 / rate_hz / period_ns
    if abs(stride - round(stride)) > 1e-6 or round(stride) < 1:
        raise ValueError(f"rate {rate_hz} Hz is not the IMUs' rate ({1e9 / period_ns:g} Hz) divided by an integer")
    return int(round(stride))


def device_recording(rec: Recording, inputs: Sequence[str], rate_hz: float) -> Recording:
    """What the estimator may read: only the ``inputs`` IMUs (rig and streams),
    each subsampled to ``rate_hz`` (every k-th sample), no truth, no estimate."""
    missing = [n for n in inputs if n not in rec.imus]
    if missing:
        raise ValueError(f"input IMUs {missing} are not in the recording (has {sorted(rec.imus)})")
    placements = {p.name: p for p in rec.rig.imus}
    k = _stride(rec.imus[inputs[0]].stamps_ns, rate_hz)
    imus = {}
    for name in inputs:
        s = rec.imus[name]
        imus[name] = ImuStream(name, s.stamps_ns[::k], s.q_world_sensor[::k], s.specific_force[::k], s.angular_velocity[::k])
    rig = dataclasses.replace(rec.rig, imus=tuple(placements[n] for n in inputs))
    return dataclasses.replace(rec, rig=rig, imus=imus, truth=None, estimate=None)


# --------------------------------------------------------------------------
# methods
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class RealRun:
    """One method's output on the device recording.

    Attributes:
        estimate: what it estimated.
        contacts: (T, 2) its contact weights (left, right) on the estimate's
            frames, or None (a method without a contact model).
        translation: False when it estimates no translation.
        extra: method-specific fields for the row (iterations, costs).
    """

    estimate: Estimate
    contacts: np.ndarray | None
    translation: bool
    extra: dict


def _state_of(est: Estimate) -> State:
    """The solver state an estimate holds (to re-infer its contacts)."""
    T, R = BodyModel.from_q(np.asarray(est.q))
    names = list(est.imu_mountings)
    calib = CalibrationState(
        np.stack([lie.quat_to_matrix(est.imu_mountings[n]) for n in names]),
        np.array([float(np.ravel(est.imu_heading_offsets[n])[0]) for n in names]),
    )
    return State(T, R, np.asarray(est.bone_lengths, dtype=float), calib)


def _run_batch(device: Recording, config: RealImuConfig) -> RealRun:
    est, report = smooth(device, config.batch)
    problem = build_problem(device)
    contacts = foot_contact_weights(contact_beliefs(problem, _state_of(est), config.batch.factors))
    extra = {"iterations": report.iterations, "cost_initial": report.cost_initial, "cost_final": report.cost_final}
    return RealRun(est, contacts, True, extra)


def _run_init(device: Recording, config: RealImuConfig) -> RealRun:
    problem = build_problem(device)
    factors = config.batch.factors
    state = initialise(problem, factors.headset, factors.init, factors.calibration_prior)
    est = estimate_from_state(problem, state, "egograph-init")
    return RealRun(est, foot_contact_weights(contact_beliefs(problem, state, factors)), True, {})


def _run_direct(device: Recording, config: RealImuConfig) -> RealRun:
    """Each input IMU's orientation through its nominal (identity) mounting is
    its segment's; a segment without an IMU takes the midpoint between its
    parent and its primary child when the child has one (a thigh between
    pelvis and shank), else its parent's. No heading alignment, no
    optimisation; the root stays at the template's standing height at the
    origin (no translation)."""
    problem = build_problem(device)
    n = problem.num_frames
    measured: dict[int, np.ndarray] = {}
    for imu in problem.imus:
        if imu.segment in measured:
            continue
        R = np.tile(np.eye(3), (n, 1, 1))
        R[imu.frames] = imu.R_world_sensor
        measured[imu.segment] = R
    R_world = np.empty((n, sk.NUM_JOINTS, 3, 3))
    for j in range(sk.NUM_JOINTS):
        if j in measured:
            R_world[:, j] = measured[j]
            continue
        R_parent = R_world[:, sk.PARENTS[j]] if j > 0 else np.tile(np.eye(3), (n, 1, 1))
        child = sk.PRIMARY_CHILD.get(j)
        if child in measured:
            R_world[:, j] = R_parent @ lie.so3_exp(0.5 * lie.so3_log(np.swapaxes(R_parent, -1, -2) @ measured[child]))
        else:
            R_world[:, j] = R_parent
    parents = np.array(sk.PARENTS[1:])
    R_local = np.swapaxes(R_world[:, parents], -1, -2) @ R_world[:, 1:]
    body = BodyModel.template()
    T_root = lie.make_pose(R_world[:, 0], np.tile([0.0, 0.0, sk.TEMPLATE_PELVIS_HEIGHT], (n, 1)))
    kin = body.forward_kinematics(T_root, R_local)
    est = Estimate(
        method="imu-direct",
        stamps_ns=problem.stamps_ns,
        q=BodyModel.to_q(T_root, R_local),
        keypoints=kin.keypoints(),
        bone_lengths=body.bone_lengths,
        imu_mountings={p.name: np.array([1.0, 0.0, 0.0, 0.0]) for p in device.rig.imus},
        imu_heading_offsets={p.name: np.zeros(n) for p in device.rig.imus},
    )
    return RealRun(est, None, False, {})


_RUNNERS = {"egograph-batch": _run_batch, "egograph-init": _run_init, "imu-direct": _run_direct}


def estimate_real(rec: Recording, method: str, config: RealImuConfig = RealImuConfig()) -> RealRun:
    """Run ``method`` (one of :data:`REAL_METHODS`) on what the device reports
    of ``rec`` (:func:`device_recording`: the input IMUs, no truth)."""
    if method not in _RUNNERS:
        raise ValueError(f"unknown real-IMU method {method!r} (known: {', '.join(REAL_METHODS)})")
    device = device_recording(rec, config.inputs, config.rate_hz)
    if root_imu(device) is None:
        raise ValueError(f"the inputs {list(config.inputs)} have no IMU on the pelvis: nothing measures the root")
    return _RUNNERS[method](device, config)


# --------------------------------------------------------------------------
# metrics
# --------------------------------------------------------------------------


def _num(x) -> float | None:
    return float(x) if x is not None and np.isfinite(x) else None


def _rmse(d: np.ndarray) -> float | None:
    d = d[np.isfinite(d)]
    return float(np.sqrt(np.mean(d**2))) if d.size else None


def _mean(values) -> float | None:
    v = [x for x in values if x is not None]
    return float(np.mean(v)) if v else None


def _yaw(q_wxyz: np.ndarray) -> float:
    """Yaw [rad] of a rotation about z given as a quaternion."""
    R = lie.quat_to_matrix(q_wxyz)
    return float(np.arctan2(R[1, 0], R[0, 0]))


def _wrap_deg(a: float) -> float:
    return float((a + 180.0) % 360.0 - 180.0)


def heading_alignment(R_est: np.ndarray, R_true: np.ndarray) -> float:
    """Yaw ``psi`` [rad] minimising ``sum ||Rz(psi) R_est - R_true||_F^2`` over
    (..., 3, 3) pairs (non-finite pairs ignored)."""
    ok = np.isfinite(R_est).all(axis=(-1, -2)) & np.isfinite(R_true).all(axis=(-1, -2))
    A = np.einsum("nij,nkj->ik", R_est[ok], R_true[ok])
    return float(np.arctan2(A[0, 1] - A[1, 0], A[0, 0] + A[1, 1]))


def _segment_rotations(truth: Truth, ti: np.ndarray) -> dict[str, np.ndarray]:
    idx = {n: i for i, n in enumerate(truth.segment_names)}
    return {s: lie.quat_to_matrix(np.asarray(truth.q_world_segment)[ti, idx[s]]) for s in SCORED_SEGMENTS}


def _flexion(R: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Hip and knee flexion [deg] per side from world segment rotations."""
    out = {}
    for side in SIDES:
        hip = np.swapaxes(R["pelvis"], -1, -2) @ R[f"{side}_thigh"]
        knee = np.swapaxes(R[f"{side}_thigh"], -1, -2) @ R[f"{side}_shank"]
        out[f"hip/{side}"] = np.degrees(hinge_angles(hip, HIP_FLEXION_AXIS)[0])
        out[f"knee/{side}"] = np.degrees(hinge_angles(knee, KNEE_FLEXION_AXIS)[0])
    return out


def _pelvis_and_ankles(keypoints: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """(F, 3, 3) hip-centre midpoint, left and right ankle [m] at ``frames``."""
    kp = np.asarray(keypoints, dtype=float)[frames]
    K = sk.KEYPOINTS
    hips = 0.5 * (kp[:, K.index("l_hip")] + kp[:, K.index("r_hip")])
    return np.stack([hips, kp[:, K.index("l_ankle")], kp[:, K.index("r_ankle")]], axis=1)


def _contact_scores(weights: np.ndarray, flags: np.ndarray) -> dict:
    inferred = np.asarray(weights) > 0.5
    flags = np.asarray(flags, dtype=bool)
    out = {}

    def pr(i, f):
        tp = np.sum(i & f)
        return (_num(100.0 * tp / i.sum()) if i.sum() else None, _num(100.0 * tp / f.sum()) if f.sum() else None)

    out["contact_precision_pct"], out["contact_recall_pct"] = pr(inferred, flags)
    for k, foot in enumerate(("l_foot", "r_foot")):
        out[f"contact_precision_pct/{foot}"], out[f"contact_recall_pct/{foot}"] = pr(inferred[:, k], flags[:, k])
    out["contact_inferred_pct"] = float(100.0 * inferred.mean())
    out["contact_flag_pct"] = float(100.0 * flags.mean())
    return out


def real_imu_metrics(
    truth: Truth,
    estimate: Estimate,
    *,
    contacts: np.ndarray | None = None,
    translation: bool = True,
    heading_window_s: float = 1.0,
    root_imu: str = "pelvis",
) -> dict:
    """The real-IMU metrics of one estimate (module docstring) as a flat row.

    Args:
        truth: the trial's truth, with its mountings in the estimator's sensor
            frames (as :func:`nominal_sensor_frames` leaves them).
        estimate: the method's output (frames paired by equal stamps).
        contacts: (T, 2) contact weights on the estimate's frames, or None.
        translation: False when the method estimates no translation (no
            position metrics then).
        root_imu: the input IMU on the pelvis (heading reference).
    """
    ti, ei = match_stamps(truth.stamps_ns, estimate.stamps_ns)
    body = BodyModel.template().with_bone_lengths(estimate.bone_lengths)
    kin = body.forward_kinematics(*BodyModel.from_q(np.asarray(estimate.q)[ei]))
    R_est = {s: kin.R_world_seg[:, sk.SEGMENT_INDEX[s]] for s in SCORED_SEGMENTS}
    R_true = _segment_rotations(truth, ti)
    row: dict = {"num_frames": int(ti.size)}

    # global heading from the first seconds, then orientation errors
    t_s = (truth.stamps_ns[ti] - truth.stamps_ns[ti[0]]) * 1e-9
    early = t_s < heading_window_s
    psi = heading_alignment(
        np.concatenate([R_est[s][early] for s in SCORED_SEGMENTS]), np.concatenate([R_true[s][early] for s in SCORED_SEGMENTS])
    )
    row["heading_offset_deg"] = float(np.degrees(psi))
    Rz = lie.rot_z(psi)
    for s in SCORED_SEGMENTS:
        row[f"orientation_deg/{s}"] = _num(np.nanmean(rotation_errors_deg(Rz @ R_est[s], R_true[s])))
    row["orientation_deg"] = _mean(row[f"orientation_deg/{s}"] for s in SCORED_SEGMENTS)

    # flexion angles, the same definition on both sides (global heading does not enter)
    f_est, f_true = _flexion(R_est), _flexion(R_true)
    for joint in ("hip", "knee"):
        for side in SIDES:
            d = f_est[f"{joint}/{side}"] - f_true[f"{joint}/{side}"]
            row[f"{joint}_flexion_rmse_deg/{side}"] = _rmse(d)
            row[f"{joint}_flexion_bias_deg/{side}"] = _num(np.nanmean(d))
            row[f"{joint}_flexion_range_true_deg/{side}"] = _num(np.ptp(f_true[f"{joint}/{side}"]))
        row[f"{joint}_flexion_rmse_deg"] = _mean(row[f"{joint}_flexion_rmse_deg/{side}"] for side in SIDES)

    # positions after aligning the start horizontally ("pelvis": the hip-centre midpoint)
    p_true, p_est = _pelvis_and_ankles(truth.keypoints, ti), _pelvis_and_ankles(estimate.keypoints, ei) @ Rz.T
    rel_err = 100.0 * np.linalg.norm((p_est[:, 1:] - p_est[:, :1]) - (p_true[:, 1:] - p_true[:, :1]), axis=-1)
    row["ankle_from_pelvis_cm"] = _num(np.mean(rel_err))
    for key in ("ankle_position_cm", "ankle_position_end_cm", "pelvis_position_cm",
                "ankle_position_cm/l_ankle", "ankle_position_cm/r_ankle", "distance_walked_m"):
        row[key] = None
    if translation:
        shift = p_true[0].mean(axis=0) - p_est[0].mean(axis=0)
        shift[2] = 0.0
        err = 100.0 * np.linalg.norm(p_est + shift - p_true, axis=-1)  # (T, 3) [cm]
        row["pelvis_position_cm"] = _num(np.mean(err[:, 0]))
        row["ankle_position_cm/l_ankle"] = _num(np.mean(err[:, 1]))
        row["ankle_position_cm/r_ankle"] = _num(np.mean(err[:, 2]))
        row["ankle_position_cm"] = _num(np.mean(err[:, 1:]))
        row["ankle_position_end_cm"] = _num(np.mean(err[-1, 1:]))
        row["distance_walked_m"] = float(np.linalg.norm(np.diff(p_true[:, 0, :2], axis=0), axis=-1).sum())

    # mountings and headings found
    heading = {n: float(np.ravel(h)[0]) for n, h in estimate.imu_heading_offsets.items()}
    fixes = truth.imu_world_alignment
    for name, q in estimate.imu_mountings.items():
        R_m = lie.quat_to_matrix(np.asarray(q, dtype=float).reshape(-1, 4)[-1])
        row[f"mounting_from_nominal_deg/{name}"] = float(np.degrees(lie.rotation_angle(R_m)))
        q_true = truth.imu_mountings.get(name)
        row[f"mounting_error_deg/{name}"] = (
            None if q_true is None else float(rotation_errors_deg(R_m, lie.quat_to_matrix(q_true)))
        )
        if name != root_imu and name in heading and root_imu in heading:
            rel = np.degrees(heading[name] - heading[root_imu])
            if name in fixes and root_imu in fixes:
                rel_true = -np.degrees(_yaw(fixes[name]) - _yaw(fixes[root_imu]))
                row[f"imu_heading_error_deg/{name}"] = abs(_wrap_deg(rel - rel_true))
            row[f"imu_heading_deg/{name}"] = _wrap_deg(rel)
    errs = [row[f"mounting_error_deg/{n}"] for n in estimate.imu_mountings]
    row["mounting_error_deg"] = _mean(errs)

    if contacts is not None and truth.contacts is not None:
        row.update(_contact_scores(np.asarray(contacts)[ei], np.asarray(truth.contacts)[ti]))
    else:
        row.update({k: None for k in ("contact_precision_pct", "contact_recall_pct")})
    return row


# --------------------------------------------------------------------------
# the rows
# --------------------------------------------------------------------------


def _load(directory: str | Path, trial: str) -> Recording:
    return nominal_sensor_frames(load_gaittoolbox(directory, trial))


def _row(rec: Recording, method: str, config: RealImuConfig, trial: str) -> dict:
    start = time.perf_counter()
    run = estimate_real(rec, method, config)
    seconds = time.perf_counter() - start
    row = {"method": method, "dataset": DATASET, "trial": trial, "inputs": ",".join(config.inputs),
           "rate_hz": float(config.rate_hz)}
    root = root_imu(device_recording(rec, config.inputs, config.rate_hz))
    row.update(real_imu_metrics(rec.truth, run.estimate, contacts=run.contacts, translation=run.translation,
                                heading_window_s=config.heading_window_s, root_imu=root))
    row.update(run.extra)
    row.update(seconds=seconds, frames_per_s=len(run.estimate.stamps_ns) / seconds if seconds > 0 else None)
    log.info("%s on %s (%s): knee flexion RMSE %s deg, orientation %s deg, ankle %s cm in %.1f s", method, trial,
             row["inputs"], _fmt(row["knee_flexion_rmse_deg"]), _fmt(row["orientation_deg"]),
             _fmt(row["ankle_position_cm"]), seconds)
    return row


def _fmt(v) -> str:
    return "n/a" if v is None else f"{v:.1f}"


def evaluate_gaittoolbox(
    directory: str | Path,
    config: RealImuConfig = RealImuConfig(),
    *,
    method: str = "egograph-batch",
    trial: str = DEFAULT_TRIAL,
) -> dict:
    """One method on the real trial in ``directory``, evaluated against Vicon:
    one JSON-serialisable row (module docstring). ``method`` is one of
    :data:`REAL_METHODS`."""
    return _row(_load(directory, trial), method, config, trial)


def gaittoolbox_rows(
    directory: str | Path,
    config: RealImuConfig = RealImuConfig(),
    *,
    methods: Sequence[str] = REAL_METHODS,
    trial: str = DEFAULT_TRIAL,
) -> list[dict]:
    """Every method of ``methods`` on the real trial (loaded once): one row each."""
    rec = _load(directory, trial)
    return [_row(rec, m, config, trial) for m in methods]


REAL_COLUMNS: dict[str, str] = {
    "method": "method",
    "inputs": "inputs",
    "hip_flexion_rmse_deg": "hip flex. RMSE [deg]",
    "knee_flexion_rmse_deg": "knee flex. RMSE [deg]",
    "orientation_deg": "orient. [deg]",
    "orientation_deg/pelvis": "pelvis",
    "orientation_deg/l_thigh": "l thigh",
    "orientation_deg/r_thigh": "r thigh",
    "orientation_deg/l_shank": "l shank",
    "orientation_deg/r_shank": "r shank",
    "ankle_position_cm": "ankle [cm]",
    "ankle_position_end_cm": "ankle end [cm]",
    "ankle_from_pelvis_cm": "ankle from pelvis [cm]",
    "mounting_error_deg": "mounting err. [deg]",
    "contact_recall_pct": "contact recall [%]",
    "contact_precision_pct": "contact prec. [%]",
    "seconds": "s",
}
"""Columns of the real-IMU summary table (field -> header)."""


def real_summary_markdown(rows: Sequence[dict], columns: dict[str, str] | None = None) -> str:
    """Markdown table of real-IMU rows, one line per row, with a note on what the numbers mean."""
    from egograph.eval.metrics import markdown_table

    cols = dict(REAL_COLUMNS if columns is None else columns)
    note = (
        f"Real IMUs ({DATASET}): lower body from the pelvis and ankle IMUs only, against Vicon. "
        "Orientation after one global heading fitted on the first second; ankle positions after aligning the "
        "start horizontally; contacts against the step flags (foot-flat only, so precision is understated)."
    )
    return "\n".join(["### Real IMU trial", "", markdown_table(list(rows), cols), note, ""])
