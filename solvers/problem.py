"""A recording's measurements aligned to the estimator's frames.

The estimator's frames are the camera frames: the sorted union of the stamps
of every keypoint stream and of the headset. Every measurement is attached
to a frame by its stamp (exact for cameras and headset, nearest sample
within half an IMU period for IMUs). Nothing from ``/truth`` is read.

IMU-only recordings (no keypoint stream and no headset, e.g. a real IMU
suit) are estimated when an IMU sits on the root segment (the pelvis): it
measures the root's orientation, the other IMUs their segments', and the
floor contacts carry the body's position. Their frames are the stamps of
that root IMU (the first one in rig order if there are several); every other
IMU is attached by the same nearest-sample rule. To estimate at a lower
rate, subsample the streams before (the frames follow the root IMU's
samples). Without a root IMU nothing measures the pelvis and nothing anchors
the body: :class:`ProblemError`.

Degradations, each logged: a frame without any detection keeps only its
priors; a camera stream with frames whose keypoints are all unreported
contributes nothing there; an IMU sample with no frame near it is unused;
a frame whose span (previous to next frame) has a gap in an IMU's samples
gets no specific force from it; samples with a non-finite specific force
are left out;
an IMU-only recording has no camera and no headset term at all.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field

import numpy as np

from egograph import lie
from egograph.body import skeleton as sk
from egograph.factors.contacts import NUM_FEET, foot_of_imu_segment
from egograph.factors.imu_acceleration import (
    ImuPoint,
    acceleration_measurements,
    imu_point,
    peak_accelerations,
    rotated_specific_force,
)
from egograph.factors.imu_orientation import orientation_measurements, placement_segment
from egograph.recording import FisheyeCamera, Recording, Rig, Scene

log = logging.getLogger(__name__)


class ProblemError(ValueError):
    """A recording cannot be estimated (nothing to estimate from, bad rig)."""


@dataclass(frozen=True)
class CameraData:
    """One camera's detections on the estimator's frames.

    Attributes:
        camera: nominal calibration.
        frames: (F,) frame indices with a message of this camera.
        pixels (F, K, 2) [px], depth (F, K) [m], confidence (F, K), visible (F, K).
    """

    camera: FisheyeCamera
    frames: np.ndarray
    pixels: np.ndarray
    depth: np.ndarray
    confidence: np.ndarray
    visible: np.ndarray


@dataclass(frozen=True)
class ImuData:
    """One IMU's measurements on the estimator's frames.

    Attributes:
        index: position of the IMU in the rig.
        name: sensor name; segment: body segment index.
        frames: (F,) frame indices; R_world_sensor: (F, 3, 3) measured orientation.
        point: where the sensor sits on the body (for its accelerations;
            None: no acceleration term).
        accel_frames: (A,) interior frames t with a specific-force measurement
            over (t-1, t+1); v_world: (A, 3) its hat-weighted ``R_meas f``
            [m/s^2] (:func:`~egograph.factors.imu_acceleration.acceleration_measurements`).
    """

    index: int
    name: str
    segment: int
    frames: np.ndarray
    R_world_sensor: np.ndarray
    point: ImuPoint | None = None
    accel_frames: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    v_world: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


@dataclass(frozen=True)
class Problem:
    """Measurements of one recording on the estimator's frames.

    Attributes:
        stamps_ns: (T,) int64 frame stamps.
        headset_frames: (H,) frames with a headset pose; T_world_head: (H, 4, 4).
        cameras: per camera, its detections.
        imus: per IMU, its orientations.
        foot_acceleration_mps2: (T, 2) peak acceleration [m/s^2] of the
            IMUs on each foot's shank or foot over (t-1, t] (left, right;
            the largest where several), NaN where none measured it; None:
            no such IMU. The contact inference's stillness evidence
            (:func:`egograph.factors.contacts.foot_stillness`).
    """

    rig: Rig
    scene: Scene
    stamps_ns: np.ndarray
    headset_frames: np.ndarray
    T_world_head: np.ndarray
    cameras: tuple[CameraData, ...]
    imus: tuple[ImuData, ...]
    foot_acceleration_mps2: np.ndarray | None = None

    @property
    def num_frames(self) -> int:
        return int(len(self.stamps_ns))

    @property
    def dt_s(self) -> np.ndarray:
        """(T-1,) intervals between consecutive frames [s]."""
        return np.diff(self.stamps_ns).astype(float) * 1e-9

    def window(self, start: int, stop: int) -> "Problem":
        """The measurements of frames ``[start, stop)``, re-indexed from 0."""

        def keep(frames: np.ndarray) -> np.ndarray:
            return (frames >= start) & (frames < stop)

        cams = []
        for c in self.cameras:
            m = keep(c.frames)
            cams.append(CameraData(c.camera, c.frames[m] - start, c.pixels[m], c.depth[m], c.confidence[m], c.visible[m]))
        imus = []
        for i in self.imus:
            m = keep(i.frames)
            a = (i.accel_frames >= start + 1) & (i.accel_frames < stop - 1)  # both neighbours inside
            imus.append(dataclasses.replace(
                i, frames=i.frames[m] - start, R_world_sensor=i.R_world_sensor[m],
                accel_frames=i.accel_frames[a] - start, v_world=i.v_world[a],
            ))
        h = keep(self.headset_frames)
        feet = self.foot_acceleration_mps2
        return dataclasses.replace(
            self,
            foot_acceleration_mps2=None if feet is None else feet[start:stop],
            stamps_ns=self.stamps_ns[start:stop],
            headset_frames=self.headset_frames[h] - start,
            T_world_head=self.T_world_head[h],
            cameras=tuple(cams),
            imus=tuple(imus),
        )


_KEYPOINT_OF_JOINT = {int(j): k for k, j in enumerate(sk.KEYPOINT_JOINTS)}
"""Joint index -> index of its keypoint (for the joints that have one)."""


def segment_seen(problem: Problem, segment: int) -> np.ndarray | None:
    """(T,) whether a camera detects both ends of ``segment`` (the keypoints
    at its joint and at its primary child's) in each frame, i.e. whether the
    cameras see the segment's direction; None when no keypoint sits at one
    of its ends or the recording has no camera (nothing visual to compare
    the segment's IMU with)."""
    child = sk.PRIMARY_CHILD.get(segment)
    if not problem.cameras or segment not in _KEYPOINT_OF_JOINT or child not in _KEYPOINT_OF_JOINT:
        return None
    ends = [_KEYPOINT_OF_JOINT[segment], _KEYPOINT_OF_JOINT[child]]
    seen = np.zeros(problem.num_frames, dtype=bool)
    for cam in problem.cameras:
        seen[cam.frames[np.all(cam.visible[:, ends], axis=1)]] = True
    return seen


def _index_of(grid: np.ndarray, stamps: np.ndarray) -> np.ndarray:
    idx = np.searchsorted(grid, stamps)
    assert np.all(grid[idx] == stamps)
    return idx


def root_imu(rec: Recording) -> str | None:
    """Name of the first rig IMU on the root segment that has samples (None if none)."""
    for placement in rec.rig.imus:
        stream = rec.imus.get(placement.name)
        if placement.segment == sk.SEGMENTS[0] and stream is not None and len(stream.stamps_ns) > 0:
            return placement.name
    return None


def build_problem(rec: Recording) -> Problem:
    """Align a recording's streams to the estimator's frames (module docstring)."""
    if list(rec.rig.keypoint_names) != list(sk.KEYPOINTS):
        raise ProblemError(f"rig keypoints {rec.rig.keypoint_names} differ from the body's {sk.KEYPOINTS}")
    parts = [kp.stamps_ns for kp in rec.keypoints.values()]
    if rec.headset is not None:
        parts.append(rec.headset.stamps_ns)
    imu_only = not parts or sum(len(p) for p in parts) == 0
    if imu_only:
        root = root_imu(rec)
        if root is None:
            raise ProblemError(
                "recording has neither camera keypoints nor headset poses, nor an IMU on the root segment "
                f"({sk.SEGMENTS[0]}): nothing anchors the body"
            )
        grid = np.unique(rec.imus[root].stamps_ns).astype(np.int64)
        log.warning(
            "IMU-only recording (no camera, no headset): %d frames at the stamps of root IMU %s; "
            "the body's position rests on the floor contacts alone",
            grid.size, root,
        )
    else:
        grid = np.unique(np.concatenate(parts)).astype(np.int64)

    cameras = []
    for name, kp in rec.keypoints.items():
        frames = _index_of(grid, kp.stamps_ns)
        silent = ~np.any(kp.visible, axis=1)
        if np.any(silent):
            log.info("camera %s: %d of %d frames report no keypoint", name, int(silent.sum()), len(silent))
        cameras.append(CameraData(rec.rig.camera(name), frames, kp.pixels, kp.depth, kp.confidence, kp.visible))

    if rec.headset is not None:
        h_frames = _index_of(grid, rec.headset.stamps_ns)
        T_head = lie.make_pose(lie.quat_to_matrix(rec.headset.q_world_head), rec.headset.p_world_head)
        missing = grid.size - h_frames.size
        if missing:
            log.warning("headset: %d of %d frames have no pose (dropouts)", missing, grid.size)
    else:
        if not imu_only:
            log.warning("recording has no headset stream: the head pose rests on the cameras alone")
        h_frames, T_head = np.zeros(0, dtype=int), np.zeros((0, 4, 4))

    imus = []
    feet = None
    for i, placement in enumerate(rec.rig.imus):
        stream = rec.imus.get(placement.name)
        if stream is None:
            log.warning("IMU %s is in the rig but has no stream: unused", placement.name)
            continue
        try:
            segment = placement_segment(placement)
        except ValueError as exc:
            raise ProblemError(str(exc)) from None
        # a lone sample matches only a frame at its own stamp
        f_idx, R = orientation_measurements(grid, stream, None if len(stream.stamps_ns) > 1 else 0)
        if len(f_idx) < grid.size:
            log.info("IMU %s: %d of %d frames have no sample nearby", placement.name, grid.size - len(f_idx), grid.size)
        a_idx, v = acceleration_measurements(grid, stream)
        foot = foot_of_imu_segment(placement.segment)
        if foot is not None:
            feet = np.full((grid.size, NUM_FEET), np.nan) if feet is None else feet
            feet[:, foot] = np.fmax(feet[:, foot], peak_accelerations(grid, *rotated_specific_force(stream)))
        bad_force = int(np.sum(~np.all(np.isfinite(stream.specific_force), axis=1)))
        if bad_force:
            log.warning("IMU %s: %d samples with a non-finite specific force left out", placement.name, bad_force)
        if grid.size > 2 and len(a_idx) < grid.size - 2:
            log.info(
                "IMU %s: %d of %d interior frames have no specific-force measurement (gaps in its samples)",
                placement.name, grid.size - 2 - len(a_idx), grid.size - 2,
            )
        imus.append(ImuData(i, placement.name, segment, f_idx, R, imu_point(placement), a_idx, v))
    return Problem(rec.rig, rec.scene, grid, h_frames, T_head, tuple(cameras), tuple(imus), feet)
