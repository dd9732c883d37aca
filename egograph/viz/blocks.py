"""What the viewer logs of a set of frames, as plain arrays (no rerun here).

A :class:`FrameBlock` holds, for frames F of the estimator's grid, what goes
to the per-frame entities of :mod:`egograph.viz.entities`: the measurements,
the estimate's body, sensors and calibration, and its residuals
(:class:`TruthRows` the truth's). The offline path builds one block per
window of frames, the live path one per buffer of frames, and both send
blocks the same way (:mod:`egograph.viz.logger`). Arrays are (F, ...) with
NaN where a frame has no value.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.geometry import body_capsules, world_capsules
from egograph.factors.contacts import POINTS_PER_FOOT, sole_points_local
from egograph.factors.core import BodyBatch
from egograph.factors.imu_orientation import placement_segment
from egograph.recording import Estimate, Truth
from egograph.solvers.graph import FactorsConfig
from egograph.solvers.problem import Problem
from egograph.viz.residuals import Residuals, estimate_body, estimate_calibration, reprojections


@dataclass(frozen=True)
class SensorRows:
    """Measurements on the frames.

    Attributes:
        T_world_head: (F, 4, 4) measured headset pose, NaN without one.
        pixels: camera -> (F, 15, 2) [px] of the reported detections (visible
            and finite), NaN otherwise; confidence: camera -> (F, 15).
        R_world_sensor: IMU -> (F, 3, 3) reported orientation, NaN without a sample.
    """

    T_world_head: np.ndarray
    pixels: dict[str, np.ndarray]
    confidence: dict[str, np.ndarray]
    R_world_sensor: dict[str, np.ndarray]


@dataclass(frozen=True)
class EstimateRows:
    """The estimate on the frames.

    Attributes:
        p_world_joint: (F, 24, 3) [m].
        T_world_head: (F, 4, 4) the estimate's head frame (the keypoint factor's).
        T_world_imu: IMU -> (F, 4, 4): segment point at the placement, R_world_seg R_seg_imu.
        R_imu_measured: IMU -> (F, 3, 3) measured orientation (heading removed)
            in the estimated IMU frame, NaN without a sample.
        reprojections: camera -> (F, 15, 2) [px], NaN behind the camera.
        p_world_sole: (F, 2, 3) centre of each foot's sole points [m].
        capsule_T: (F, C, 4, 4) capsule frames (z along the axis, at p0), or None.
        mounting_deg: IMU -> (F, 3) rotation vector of R_seg_imu [deg].
        heading_deg: (F, I) [deg]; bone_lengths: (F, 23) [m].
        mounting_error_deg: (F, I) against the truth, or None.
        bone_length_errors: (F, 23) estimate - truth [m], or None.
    """

    p_world_joint: np.ndarray
    T_world_head: np.ndarray
    T_world_imu: dict[str, np.ndarray]
    R_imu_measured: dict[str, np.ndarray]
    reprojections: dict[str, np.ndarray]
    p_world_sole: np.ndarray
    capsule_T: np.ndarray | None
    mounting_deg: dict[str, np.ndarray]
    heading_deg: np.ndarray
    bone_lengths: np.ndarray
    mounting_error_deg: np.ndarray | None
    bone_length_errors: np.ndarray | None


@dataclass(frozen=True)
class TruthRows:
    """The truth on the frames (NaN / False where the truth has no frame).

    Attributes:
        keypoints: (F, 15, 3) [m]; ankles: (F, 2, 3) [m].
        contacts: (F, 2) 1.0 in contact, 0.0 not, NaN unknown.
        outliers: camera -> (F, 15) bool, the simulator's outlier flags.
    """

    keypoints: np.ndarray
    ankles: np.ndarray
    contacts: np.ndarray
    outliers: dict[str, np.ndarray]


@dataclass(frozen=True)
class FrameBlock:
    """Everything logged for frames ``frames`` (F,) of stamps ``stamps_ns`` (F,).

    ``contact_weights`` (F, 2) are the estimate's inferred contact weights.
    (The truth goes separately, :class:`TruthRows`: it is known up front.)
    """

    frames: np.ndarray
    stamps_ns: np.ndarray
    sensors: SensorRows
    estimate: EstimateRows | None = None
    residuals: Residuals | None = None
    contact_weights: np.ndarray | None = None


# --------------------------------------------------------------------------
# builders
# --------------------------------------------------------------------------


def _rows_of(measured_frames: np.ndarray, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rows in ``frames``, positions in ``measured_frames``) of the measured
    frames (sorted) that are among the sorted ``frames``."""
    pos = np.searchsorted(measured_frames, frames)
    pos = np.minimum(pos, max(len(measured_frames) - 1, 0))
    if len(measured_frames) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    hit = measured_frames[pos] == frames
    return np.nonzero(hit)[0], pos[hit]


def sensor_rows(problem: Problem, frames: np.ndarray) -> SensorRows:
    """The measurements of ``problem`` at its sorted frames ``frames``."""
    F = len(frames)
    T_head = np.full((F, 4, 4), np.nan)
    rows, pos = _rows_of(problem.headset_frames, frames)
    T_head[rows] = problem.T_world_head[pos]
    pixels, confidence = {}, {}
    for c in problem.cameras:
        rows, pos = _rows_of(c.frames, frames)
        reported = c.visible[pos] & np.all(np.isfinite(c.pixels[pos]), axis=-1)
        px = np.full((F, len(sk.KEYPOINTS), 2), np.nan)
        px[rows] = np.where(reported[..., None], c.pixels[pos], np.nan)
        conf = np.zeros((F, len(sk.KEYPOINTS)))
        conf[rows] = np.where(reported, c.confidence[pos], 0.0)
        pixels[c.camera.name], confidence[c.camera.name] = px, conf
    R_sensor = {}
    for i in problem.imus:
        rows, pos = _rows_of(i.frames, frames)
        R = np.full((F, 3, 3), np.nan)
        R[rows] = i.R_world_sensor[pos]
        R_sensor[i.name] = R
    return SensorRows(T_head, pixels, confidence, R_sensor)


def estimate_rows(
    problem: Problem,
    estimate: Estimate,
    sensors: SensorRows,
    config: FactorsConfig = FactorsConfig(),
    truth: Truth | None = None,
    capsules: bool = False,
) -> EstimateRows:
    """The estimate's per-frame entities; ``estimate``'s rows are the block's
    frames (those of ``sensors``)."""
    body = estimate_body(estimate)
    T, R_local = body.from_q(np.asarray(estimate.q))
    batch = BodyBatch(body, T, R_local)
    kin = batch.kin
    F = kin.num_frames
    cams, T_head = reprojections(batch, [c.camera for c in problem.cameras], config.keypoints)
    R_mount, heading, _ = estimate_calibration(estimate, problem.rig)
    mounting_rotvec = np.rad2deg(lie.so3_log(R_mount))  # (F, I, 3)
    T_imu, R_meas_rel, mounting = {}, {}, {}
    for i, placement in enumerate(problem.rig.imus):
        s = placement_segment(placement)
        p = kin.points(np.array([s]), body.segment_point(placement.segment, placement.along)[None])[:, 0]
        R_est = kin.R_world_seg[:, s] @ R_mount[:, i]
        T_imu[placement.name] = lie.make_pose(R_est, p)
        mounting[placement.name] = mounting_rotvec[:, i]
        if placement.name in sensors.R_world_sensor:
            R_meas = lie.rot_z(-heading[:, i]) @ sensors.R_world_sensor[placement.name]
            R_meas_rel[placement.name] = np.swapaxes(R_est, -1, -2) @ R_meas
    segments, p_sole = _sole_points(tuple(np.asarray(estimate.bone_lengths, dtype=float)))
    soles = kin.points(segments, p_sole).reshape(F, 2, POINTS_PER_FOOT, 3).mean(axis=2)
    capsule_T = _capsule_frames(body, kin) if capsules else None
    lengths = np.broadcast_to(np.asarray(estimate.bone_lengths, dtype=float), (F, sk.NUM_BONES)).copy()
    mount_err = length_err = None
    if truth is not None:
        if truth.imu_mountings:
            names = [p.name for p in problem.rig.imus]
            R_true = np.stack([
                lie.quat_to_matrix(np.asarray(truth.imu_mountings[n], dtype=float)) if n in truth.imu_mountings else np.full((3, 3), np.nan)
                for n in names
            ])
            with np.errstate(invalid="ignore"):
                mount_err = np.rad2deg(lie.rotation_angle(np.swapaxes(R_mount, -1, -2) @ R_true))
        if truth.bone_lengths is not None:
            length_err = lengths - np.asarray(truth.bone_lengths, dtype=float)
    return EstimateRows(
        p_world_joint=kin.p_world_joint,
        T_world_head=T_head,
        T_world_imu=T_imu,
        R_imu_measured=R_meas_rel,
        reprojections=cams,
        p_world_sole=soles,
        capsule_T=capsule_T,
        mounting_deg=mounting,
        heading_deg=np.rad2deg(heading),
        bone_lengths=lengths,
        mounting_error_deg=mount_err,
        bone_length_errors=length_err,
    )


@lru_cache(maxsize=8)
def _sole_points(bone_lengths: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """The sole points (segments, offsets) of the template with these bone lengths."""
    from egograph.body.model import BodyModel

    return sole_points_local(BodyModel.template().with_bone_lengths(np.array(bone_lengths)))


def capsule_geometry(body) -> tuple[np.ndarray, np.ndarray]:
    """Lengths (C,) and radii (C,) [m] of ``body``'s collision capsules."""
    caps = body_capsules(body)
    return np.array([np.linalg.norm(c.p1 - c.p0) for c in caps]), np.array([c.radius for c in caps])


def _capsule_frames(body, kin) -> np.ndarray:
    """(F, C, 4, 4) frame of each capsule: origin at p0, z along p0 -> p1."""
    caps = body_capsules(body)
    a, _, _ = world_capsules(caps, kin)
    segments = np.array([c.segment for c in caps])
    axes = np.stack([c.p1 - c.p0 for c in caps])
    point = np.linalg.norm(axes, axis=-1) < 1e-12  # a sphere (the head's): any orientation
    z = np.array([0.0, 0.0, 1.0])
    R_seg_cap = lie.minimal_rotation(z, np.where(point[:, None], z, axes))
    return lie.make_pose(kin.R_world_seg[:, segments] @ R_seg_cap, a)


def truth_rows(problem: Problem, frames: np.ndarray, truth: Truth) -> TruthRows:
    """The truth at problem frames ``frames``, matched by stamp."""
    F = len(frames)
    stamps = problem.stamps_ns[frames]
    t_stamps = np.asarray(truth.stamps_ns, dtype=np.int64)
    pos = np.minimum(np.searchsorted(t_stamps, stamps), max(len(t_stamps) - 1, 0))
    hit = (t_stamps[pos] == stamps) if len(t_stamps) else np.zeros(F, dtype=bool)
    rows, pos = np.nonzero(hit)[0], pos[hit]
    kp = np.full((F, len(sk.KEYPOINTS), 3), np.nan)
    kp[rows] = truth.keypoints[pos]
    ankles = kp[:, [sk.KEYPOINTS.index("l_ankle"), sk.KEYPOINTS.index("r_ankle")]]
    contacts = np.full((F, 2), np.nan)
    if truth.contacts is not None:
        contacts[rows] = truth.contacts[pos].astype(float)
    outliers = {}
    for cam, flags in truth.outliers.items():
        o = np.zeros((F, len(sk.KEYPOINTS)), dtype=bool)
        o[rows] = flags[pos]
        outliers[cam] = o
    return TruthRows(kp, ankles, contacts, outliers)


# --------------------------------------------------------------------------
# concatenation (runs of live frames -> one block)
# --------------------------------------------------------------------------


def _concat(values: list):
    first = values[0]
    if first is None:
        if any(v is not None for v in values):
            raise ValueError("blocks differ in what they hold (some have a part the others lack)")
        return None
    if isinstance(first, np.ndarray):
        return np.concatenate(values, axis=0)
    if isinstance(first, dict):
        if any(v.keys() != first.keys() for v in values):
            raise ValueError("blocks differ in their cameras, IMUs or families")
        return {k: _concat([v[k] for v in values]) for k in first}
    if isinstance(first, tuple):
        if any(len(v) != len(first) for v in values):
            raise ValueError("blocks differ in their residual series")
        return tuple(_concat([v[i] for v in values]) for i in range(len(first)))
    if dataclasses.is_dataclass(first):
        return dataclasses.replace(first, **{f.name: _concat([getattr(v, f.name) for v in values]) for f in dataclasses.fields(first)})
    return first  # names and labels, equal in every block


def concat_rows(parts: list):
    """One part (rows, residuals, block) of the frames of ``parts``, in order;
    all hold the same cameras, IMUs, families and optional parts."""
    if not parts:
        raise ValueError("nothing to concatenate")
    return parts[0] if len(parts) == 1 else _concat(list(parts))
