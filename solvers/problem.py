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

Camera keypoints without headset poses are refused (:func:`check_anchored`):
the cameras see the body from the head, so without the head tracking
nothing places the body in the world.

Headset poses that are spikes against their neighbours (a tracker glitch:
a pose metres away from the ones around it) are dropped from the headset term
and from the first guess, with one warning (:class:`HeadsetGateConfig`,
:func:`headset_spikes`); a step that the following poses keep (the tracker
relocalised) is kept.

Degradations, each logged: a frame without any detection keeps only its
priors; a camera stream with frames whose keypoints are all unreported
contributes nothing there; cameras that report no keypoint at all leave
the estimate to the headset and the IMUs (a warning); an IMU stream whose
samples never overlap the frames (another clock) is unused (a warning with
the clocks' difference); an IMU sample with no frame near it is unused;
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
from egograph.factors.contacts import NUM_FEET
from egograph.factors.imu_acceleration import ImuPoint, imu_point
from egograph.factors.imu_orientation import ImuOrientationMeasurements, placement_segment
from egograph.recording import FisheyeCamera, ImuStream, Recording, Rig, Scene
from egograph.solvers.alignment import (
    acceleration_measurements,
    orientation_measurements,
    peak_accelerations,
    rotated_specific_force,
)
from egograph.solvers.contact_inference import foot_of_imu_segment

log = logging.getLogger(__name__)


class ProblemError(ValueError):
    """A recording cannot be estimated (nothing to estimate from, bad rig)."""


@dataclass(frozen=True)
class HeadsetGateConfig:
    """When headset positions are plausible as one head's motion.

    Two poses ``dt`` apart agree (:func:`headset_positions_agree`) when
    ``|p_b - p_a| <= margin_m + max_speed_mps |dt|``. Offline a pose is a
    spike when fewer than half of its neighbours within ``spike_poses``
    poses on either side agree with it (:func:`headset_spikes`): a run of up
    to ``spike_poses`` wild poses is caught, and a step (relocalisation)
    passes, since the poses on each side of it agree with their own side. In
    the stream (:class:`~egograph.solvers.framing.FrameAssembler`) a pose
    must agree with the last accepted one, and ``spike_poses + 1``
    consecutive rejected poses that agree with each other are taken as the
    tracker's relocalisation.

    The orientation is not gated: a head turns too fast for a useful bound
    (a spin turns it 43 deg between frames), and a wrong orientation harms
    its own frame only. Figures: docs/decisions.md, "Headset gate".

    Attributes:
        max_speed_mps: fastest head motion [m/s]: a sprint's.
        margin_m: allowance at any interval [m] (tracker noise, small corrections).
        spike_poses: longest run of wild poses taken as a spike [poses]
            (0.1 s at 30 Hz).
    """

    max_speed_mps: float = 10.0
    margin_m: float = 0.1
    spike_poses: int = 3

    def __post_init__(self):
        if self.spike_poses < 1:
            raise ValueError(f"spike_poses must be at least 1, got {self.spike_poses}")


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
        frames: (F,) frame indices; R_world_sensor: (F, 3, 3) the reported
            orientation of the sample next to each frame, omega_sensor (F, 3)
            its gyroscope rate [rad/s] and lead_s (F,) the frame's stamp minus
            the sample's [s] (None: zeros; :class:`~egograph.factors.imu_orientation.ImuOrientationMeasurements`).
        point: where the sensor sits on the body (for its accelerations;
            None: no acceleration term).
        accel_frames: (A,) interior frames t with a specific-force measurement
            over (t-1, t+1); v_world: (A, 3) its hat-weighted ``R_meas f``
            [m/s^2] and v_rate (A, 3) its rate of change [m/s^3] (None:
            zeros; :func:`~egograph.solvers.alignment.acceleration_measurements`).
        aligned_offset_s: the clock offset [s] the measurements were
            aligned at (:func:`align_imu`).
        stream: the IMU's samples, to align them again at another clock
            offset (:meth:`Problem.realigned`); None: they stay as they are.
    """

    index: int
    name: str
    segment: int
    frames: np.ndarray
    R_world_sensor: np.ndarray
    point: ImuPoint | None = None
    accel_frames: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    v_world: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    omega_sensor: np.ndarray | None = None
    lead_s: np.ndarray | None = None
    v_rate: np.ndarray | None = None
    aligned_offset_s: float = 0.0
    stream: ImuStream | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.omega_sensor is None:
            object.__setattr__(self, "omega_sensor", np.zeros((len(self.frames), 3)))
        if self.lead_s is None:
            object.__setattr__(self, "lead_s", np.zeros(len(self.frames)))
        if self.v_rate is None:
            object.__setattr__(self, "v_rate", np.zeros((len(self.accel_frames), 3)))

    @property
    def orientations(self) -> ImuOrientationMeasurements:
        """The orientation samples of :attr:`frames`."""
        return ImuOrientationMeasurements(self.R_world_sensor, self.omega_sensor, self.lead_s)


@dataclass(frozen=True)
class JointRotationPrior:
    """A prediction of every frame's joint rotations with its uncertainty.

    Attributes:
        R_local: (T, 23, 3, 3) mean joint rotations (parent to child).
        sigma_rad: (T, 23, 3) sigma [rad] per axis of the tangent at the mean.
    """

    R_local: np.ndarray
    sigma_rad: np.ndarray

    def frames(self, start: int, stop: int) -> "JointRotationPrior":
        return JointRotationPrior(self.R_local[start:stop], self.sigma_rad[start:stop])


@dataclass(frozen=True)
class Problem:
    """Measurements of one recording on the estimator's frames.

    Attributes:
        stamps_ns: (T,) int64 frame stamps.
        headset_frames: (H,) frames with a headset pose (spikes dropped,
            :func:`headset_spikes`); T_world_head: (H, 4, 4).
        headset_rates: (H, 6) the measured head's body-frame rate [rad/s]
            and world velocity [m/s] at each pose (:func:`headset_rates`),
            which carry the poses to the cameras' clock; None: the headset's
            clock is taken as the cameras'.
        cameras: per camera, its detections.
        imus: per IMU, its orientations.
        pose_prior: the learned prior's prediction on every frame (None:
            no prior; :func:`egograph.prior.predict.with_learned_prior`).
        foot_acceleration_mps2: (T, 2) peak acceleration [m/s^2] of the
            IMUs on each foot's shank or foot over (t-1, t] (left, right;
            the largest where several), NaN where none measured it; None:
            no such IMU. The contact inference's stillness evidence
            (:func:`egograph.solvers.contact_inference.foot_stillness`).
    """

    rig: Rig
    scene: Scene
    stamps_ns: np.ndarray
    headset_frames: np.ndarray
    T_world_head: np.ndarray
    cameras: tuple[CameraData, ...]
    imus: tuple[ImuData, ...]
    foot_acceleration_mps2: np.ndarray | None = None
    pose_prior: "JointRotationPrior | None" = None
    headset_rates: np.ndarray | None = None

    @property
    def num_frames(self) -> int:
        return int(len(self.stamps_ns))

    @property
    def dt_s(self) -> np.ndarray:
        """(T-1,) intervals between consecutive frames [s]."""
        return np.diff(self.stamps_ns).astype(float) * 1e-9

    def realigned(self, clock_offset_s: np.ndarray, tolerance_s: float = 1e-4) -> "Problem":
        """The problem with each IMU's measurements aligned again at its clock
        offset ``clock_offset_s[imu.index]`` [s] (:func:`align_imu`), where it
        moved by more than ``tolerance_s`` and the IMU keeps its samples; why:
        the orientation factor carries a sample to its frame at a constant
        rate, good over a few ms, so the sample should stay the nearest one."""
        imus = tuple(
            align_imu(i.index, i.name, i.segment, i.point, i.stream, self.stamps_ns, float(clock_offset_s[i.index]))
            if i.stream is not None and abs(float(clock_offset_s[i.index]) - i.aligned_offset_s) > tolerance_s
            else i
            for i in self.imus
        )
        return dataclasses.replace(self, imus=imus)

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
                i, frames=i.frames[m] - start, R_world_sensor=i.R_world_sensor[m], omega_sensor=i.omega_sensor[m],
                lead_s=i.lead_s[m], accel_frames=i.accel_frames[a] - start, v_world=i.v_world[a], v_rate=i.v_rate[a],
            ))
        h = keep(self.headset_frames)
        feet = self.foot_acceleration_mps2
        return dataclasses.replace(
            self,
            foot_acceleration_mps2=None if feet is None else feet[start:stop],
            pose_prior=None if self.pose_prior is None else self.pose_prior.frames(start, stop),
            stamps_ns=self.stamps_ns[start:stop],
            headset_frames=self.headset_frames[h] - start,
            T_world_head=self.T_world_head[h],
            headset_rates=None if self.headset_rates is None else self.headset_rates[h],
            cameras=tuple(cams),
            imus=tuple(imus),
        )


_KEYPOINT_OF_JOINT = {int(j): k for k, j in enumerate(sk.KEYPOINT_JOINTS)}
"""Joint index -> index of its keypoint (for the joints that have one)."""


def segment_seen(problem: Problem, segment: int) -> np.ndarray | None:
    """(T,) whether a camera detects both ends of ``segment`` (the keypoints
    at its joint and at its primary child's) in each frame, i.e. whether the
    cameras see the segment's direction; None when no keypoint sits at one
    of its ends or the rig has no camera (nothing visual to compare the
    segment's IMU with). A rig camera without detections in ``problem``
    (say a stream's window whose camera frames were all dropped) sees
    nothing: False."""
    child = sk.PRIMARY_CHILD.get(segment)
    if not problem.rig.cameras or segment not in _KEYPOINT_OF_JOINT or child not in _KEYPOINT_OF_JOINT:
        return None
    ends = [_KEYPOINT_OF_JOINT[segment], _KEYPOINT_OF_JOINT[child]]
    seen = np.zeros(problem.num_frames, dtype=bool)
    for cam in problem.cameras:
        seen[cam.frames[np.all(cam.visible[:, ends], axis=1)]] = True
    return seen


def align_imu(
    index: int, name: str, segment: int, point: ImuPoint | None, stream: ImuStream, grid: np.ndarray, clock_offset_s: float = 0.0
) -> ImuData:
    """One IMU's measurements on the frames ``grid`` (stamps [ns]) with its
    clock ``clock_offset_s`` [s] ahead of the cameras': each frame's sample
    nearest the frame's instant on the IMU's clock, and the specific force
    averaged over each frame's span at the samples' true times
    (:mod:`egograph.solvers.alignment`)."""
    # a lone sample matches only a frame at its own stamp
    f_idx, samples = orientation_measurements(grid, stream, None if len(stream.stamps_ns) > 1 else 0, clock_offset_s)
    a_idx, v, v_rate = acceleration_measurements(grid, stream, clock_offset_s)
    return ImuData(
        index, name, segment, f_idx, samples.R_world_sensor, point, a_idx, v,
        samples.omega_sensor, samples.lead_s, v_rate, float(clock_offset_s), stream,
    )  # fmt: skip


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


HEADSET_RATE_GAP_PERIODS = 3.0
"""A headset pose's neighbour farther than this many median intervals gives it no rate."""
HEADSET_MAX_ACCELERATION = (200.0, 50.0)
"""Largest plausible change of the head's rate between poses, [rad/s^2] and
[m/s^2]: beyond it the two sides of a pose disagree (a relocalisation step)
and the pose takes the side with the smaller rate."""


def headset_rates(stamps_ns: np.ndarray, T_world_head: np.ndarray) -> np.ndarray:
    """(H, 6) rate of each of H headset poses: body-frame angular rate
    ``omega`` [rad/s] (``R(t + d) = R(t) Exp(omega d)``) and world velocity
    ``v`` [m/s].

    Central differences of the neighbouring poses; one-sided where one
    neighbour is missing or farther than :data:`HEADSET_RATE_GAP_PERIODS`
    median intervals, 0 where both are; where the two one-sided rates differ
    by more than :data:`HEADSET_MAX_ACCELERATION` times the span (a
    relocalisation's step on one side) the smaller one. Why: the headset's
    clock offset carries each pose to the cameras' instant at this rate
    (:mod:`egograph.factors.headset`)."""
    t = np.asarray(stamps_ns, dtype=np.int64).astype(float) * 1e-9
    H = len(t)
    out = np.zeros((H, 6))
    if H < 2:
        return out
    dt = np.diff(t)
    ok = dt <= HEADSET_RATE_GAP_PERIODS * float(np.median(dt))  # (H-1,) usable intervals
    R, p = T_world_head[:, :3, :3], T_world_head[:, :3, 3]
    side = np.zeros((H - 1, 6))  # rate over each interval
    side[:, :3] = lie.so3_log(np.swapaxes(R[:-1], -1, -2) @ R[1:]) / dt[:, None]
    side[:, 3:] = (p[1:] - p[:-1]) / dt[:, None]
    before = np.vstack([np.zeros((1, 6)), side])  # (H, 6): interval ending at each pose
    after = np.vstack([side, np.zeros((1, 6))])
    dt_before = np.concatenate([[0.0], dt * ok])  # (H,) 0 where that side is missing
    dt_after = np.concatenate([dt * ok, [0.0]])
    span = dt_before + dt_after
    has_before, has_after = dt_before > 0, dt_after > 0
    both = has_before & has_after
    out[has_after & ~has_before], out[has_before & ~has_after] = after[has_after & ~has_before], before[has_before & ~has_after]
    # the three-point derivative (exact for a quadratic) where both sides are there
    out[both] = (dt_after[both, None] * before[both] + dt_before[both, None] * after[both]) / span[both, None]
    for cols, limit in zip((slice(0, 3), slice(3, 6)), HEADSET_MAX_ACCELERATION):
        jump = both & (np.linalg.norm(after[:, cols] - before[:, cols], axis=1) > limit * span)
        smaller = np.where((np.linalg.norm(before[:, cols], axis=1) <= np.linalg.norm(after[:, cols], axis=1))[:, None],
                           before[:, cols], after[:, cols])  # fmt: skip
        out[jump, cols] = smaller[jump]
    return out


def headset_positions_agree(dt_s: np.ndarray, p_a: np.ndarray, p_b: np.ndarray, gate: HeadsetGateConfig) -> np.ndarray:
    """Whether headset positions ``p_a`` and ``p_b`` (..., 3) [m], ``dt_s``
    [s] apart, can be one head's motion (:class:`HeadsetGateConfig`); a
    non-finite position agrees with none."""
    with np.errstate(over="ignore", invalid="ignore"):
        dist = np.linalg.norm(np.asarray(p_b, dtype=float) - p_a, axis=-1)
        return dist <= gate.margin_m + gate.max_speed_mps * np.abs(dt_s)


def headset_spikes(stamps_ns: np.ndarray, p_world_head: np.ndarray, gate: HeadsetGateConfig) -> np.ndarray:
    """(N,) whether each of N headset poses (stamps [ns], positions (N, 3)
    [m]) is a spike: fewer than half of its neighbours (the poses within
    ``gate.spike_poses`` on either side, fewer at the ends) agree with it
    (:func:`headset_positions_agree`). A pose with under two neighbours is never
    one (nothing to outvote it)."""
    n = len(stamps_ns)
    agree, neighbours = np.zeros(n, dtype=int), np.zeros(n, dtype=int)
    t, p = np.asarray(stamps_ns, dtype=np.int64), p_world_head
    for k in range(1, min(gate.spike_poses, n - 1) + 1):
        ok = headset_positions_agree((t[k:] - t[:-k]) * 1e-9, p[:-k], p[k:], gate)
        agree[:-k] += ok
        agree[k:] += ok
        neighbours[:-k] += 1
        neighbours[k:] += 1
    return (neighbours >= 2) & (2 * agree < neighbours)


def check_anchored(rec: Recording) -> None:
    """Raise :class:`ProblemError` where nothing in ``rec`` places the body in
    the world: camera keypoints without headset poses (the cameras measure
    the body from the head, so the body's global position and heading are
    undetermined), or neither cameras nor headset nor an IMU on the root
    segment. :func:`build_problem` calls it; a caller that streams a
    recording calls it before the first message."""
    has_cameras = any(len(kp.stamps_ns) for kp in rec.keypoints.values())
    has_headset = rec.headset is not None and len(rec.headset.stamps_ns) > 0
    if has_cameras and not has_headset:
        raise ProblemError(
            "recording has camera keypoints but no headset poses: the cameras see the body from the head, "
            "so without the head tracking (T_world_head) the body's position and heading in the world are "
            "undetermined; record or add the headset stream, or remove the keypoint streams to estimate from "
            f"the IMUs alone (this needs an IMU on the {sk.SEGMENTS[0]})"
        )
    if not has_cameras and not has_headset and root_imu(rec) is None:
        raise ProblemError(
            "recording has neither camera keypoints nor headset poses, nor an IMU on the root segment "
            f"({sk.SEGMENTS[0]}): nothing anchors the body"
        )


def _frames_list(frames: np.ndarray, stamps_ns: np.ndarray, shown: int = 10) -> str:
    """'frame 60 (2.00 s), ...' of the first ``shown`` frames, seconds from the first frame."""
    items = [f"frame {f} ({(stamps_ns[f] - stamps_ns[0]) * 1e-9:.2f} s)" for f in frames[:shown]]
    return ", ".join(items) + (f" and {len(frames) - shown} more" if len(frames) > shown else "")


def build_problem(rec: Recording, gate: HeadsetGateConfig = HeadsetGateConfig()) -> Problem:
    """Align a recording's streams to the estimator's frames (module
    docstring); ``gate`` tells the headset's spikes."""
    if list(rec.rig.keypoint_names) != list(sk.KEYPOINTS):
        raise ProblemError(f"rig keypoints {rec.rig.keypoint_names} differ from the body's {sk.KEYPOINTS}")
    check_anchored(rec)
    parts = [kp.stamps_ns for kp in rec.keypoints.values()]
    if rec.headset is not None:
        parts.append(rec.headset.stamps_ns)
    imu_only = not parts or sum(len(p) for p in parts) == 0
    if imu_only:
        root = root_imu(rec)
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
    if cameras and not any(np.any(c.visible) for c in cameras):
        log.warning(
            "the cameras report no keypoint at all (%d cameras, %d frames): the estimate rests on the headset "
            "and the IMUs alone",
            len(cameras), grid.size,
        )

    if rec.headset is not None:
        h_frames = _index_of(grid, rec.headset.stamps_ns)
        T_head = lie.make_pose(lie.quat_to_matrix(rec.headset.q_world_head), rec.headset.p_world_head)
        spikes = headset_spikes(rec.headset.stamps_ns, rec.headset.p_world_head, gate)
        if np.any(spikes):
            log.warning(
                "headset: %d of %d poses dropped as spikes (each farther than %.2f m + %g m/s x the interval from "
                "most of the %d poses on either side): %s",
                int(spikes.sum()), len(spikes), gate.margin_m, gate.max_speed_mps, gate.spike_poses,
                _frames_list(h_frames[spikes], grid),
            )
            h_frames, T_head = h_frames[~spikes], T_head[~spikes]
        h_rates = headset_rates(grid[h_frames], T_head)
        missing = grid.size - len(rec.headset.stamps_ns)
        if missing:
            log.warning("headset: %d of %d frames have no pose (dropouts)", missing, grid.size)
    else:
        h_frames, T_head, h_rates = np.zeros(0, dtype=int), np.zeros((0, 4, 4)), None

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
        imu = align_imu(i, placement.name, segment, imu_point(placement), stream, grid)
        f_idx, a_idx = imu.frames, imu.accel_frames
        if len(stream.stamps_ns) and (stream.stamps_ns.max() < grid[0] or stream.stamps_ns.min() > grid[-1]):
            t0, t1, c0, c1 = (float(x) * 1e-9 for x in (stream.stamps_ns.min(), stream.stamps_ns.max(), grid[0], grid[-1]))
            log.warning(
                "IMU %s: its samples (%.3f..%.3f s) never overlap the %s (%.3f..%.3f s): the clocks differ by "
                "about %.3g s (first sample against first frame); it is unused",
                placement.name, t0, t1, "root IMU's samples" if imu_only else "camera frames", c0, c1, t0 - c0,
            )
        elif len(f_idx) < grid.size:
            log.info("IMU %s: %d of %d frames have no sample nearby", placement.name, grid.size - len(f_idx), grid.size)
        bad_rate = int(np.sum(~np.all(np.isfinite(stream.angular_velocity), axis=1)))
        if bad_rate:
            log.warning("IMU %s: %d samples without a finite gyroscope rate: not carried to their frames' instants", placement.name, bad_rate)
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
        imus.append(imu)
    return Problem(rec.rig, rec.scene, grid, h_frames, T_head, tuple(cameras), tuple(imus), feet, headset_rates=h_rates)
