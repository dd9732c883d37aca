"""The egocentric sensor simulator: a mocap :class:`Motion` -> a :class:`Recording`.

::

    Motion (mocap skeleton, world) --retarget--> joints p_world_joint, canonical R_world_seg
        |-- head.head_poses ------------> T_world_head --> headset (noise, drift, dropouts)
        |-- cameras.view_keypoints -----> visibility per camera --> cameras.detect
        |-- imus.simulate_imu ----------> 60 Hz orientation, specific force, angular velocity
        '-- foot_contacts, truth -------> Truth (never read by estimators)

Everything is simulated on the mocap skeleton itself: retargeting is used
only for the egograph names of its joints (the mocap joints' own positions;
a joint the skeleton lacks, such as Bandai's third spine joint, is placed
between its mapped neighbours and only shapes the torso capsules), the
canonical segment frames of that same skeleton and its bone lengths, never
for egograph's template body. The recording's rig is the nominal
calibration of the profile (the cameras that see may be off it:
``calibration_error``); the true IMU mountings, heading errors,
visibility classes and outlier flags go to :class:`Truth`.

Determinism: every stream draws from its own generator, a child of
``SeedSequence(seed)`` keyed by the stream's name (:func:`stream_rng`), so a
recording depends only on (motion, profile, seed), and adding or removing a
stream (say the eight-IMU variant) leaves the other streams unchanged.

Foot contacts (truth): each foot has two sole points on the mocap foot, the
ankle joint and the toe tip (the toe joint's End Site when the file has one,
else the toe joint), each lowered along the floor normal by the lowest
height that kind of point reaches over the clip and both feet (the clip's
flat-foot stance stands in for a rest pose, which Bandai-Namco files do not
have). A foot is in contact in a frame when
one of its sole points is within :data:`CONTACT_HEIGHT_M` of the floor (or
of the top of a scene box the foot is over) and
slower than :data:`CONTACT_SPEED_M_S` (central differences), the benchmark's
definition. On a clip whose feet never stand flat the sole sits low, which
errs towards contact.
"""

from __future__ import annotations

import dataclasses
import logging
import zlib
from pathlib import Path

import numpy as np

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.model import Kinematics
from egograph.io.retarget import retarget
from egograph.io.skeletons import family_by_name
from egograph.motion import Motion, resample_motion
from egograph.recording import (
    VISIBILITY_NAMES,
    HeadsetStream,
    KeypointStream,
    Recording,
    Scene,
    Truth,
)
from egograph.sim import cameras, head, imus
from egograph.sim.profile import SensorProfile, rig_from_profile

log = logging.getLogger(__name__)

__all__ = [
    "simulate",
    "load_motion",
    "stream_rng",
    "foot_contacts",
    "estimated_peak_bytes",
    "CONTACT_HEIGHT_M",
    "CONTACT_SPEED_M_S",
]

CONTACT_HEIGHT_M = 0.02
"""A sole point this close to the floor [m] (or below it) may be in contact."""

CONTACT_SPEED_M_S = 0.1
"""... if it is also slower than this [m/s]."""

RATE_TOLERANCE = 1e-3
"""Largest relative difference between the motion's frame rate and the camera rate."""

PROCEDURAL = "procedural"
STEP_UP = "step-up"

PEAK_BASE_BYTES = 200e6
PEAK_BYTES_PER_MESSAGE = 3e3
"""Peak memory of :func:`simulate` and writing its recording: the base plus this
per message simulated (measured, docs/decisions.md)."""


def estimated_peak_bytes(duration_s: float, profile: SensorProfile) -> float:
    """About the peak memory [bytes] of simulating ``duration_s`` of motion on
    ``profile`` and writing the recording (to refuse a job that cannot fit
    before it runs, rather than fail with MemoryError an hour in)."""
    frames = duration_s * profile.camera_rate_hz * (len(profile.cameras) + 1)  # + the headset
    samples = duration_s * profile.imu_rate_hz * len(profile.imus.placements)
    return PEAK_BASE_BYTES + PEAK_BYTES_PER_MESSAGE * (frames + samples)


def stream_rng(seed: int, stream: str) -> np.random.Generator:
    """The generator of one named stream ("camera/left", "headset", "imu/l_wrist"):
    the child of ``SeedSequence(seed)`` whose spawn key is the CRC-32 of the name."""
    key = zlib.crc32(stream.encode("utf-8"))
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(key,)))


def load_motion(spec: str, *, units: str = "auto", up: str = "y") -> Motion:
    """A motion from a spec: a BVH path, "procedural" / "procedural:<seconds>"
    (the seconds a finite number within the procedural motion's bounds), or
    "step-up" (:mod:`egograph.sim.step_up`: onto a box and down, the box in
    the motion's scene).

    ``units`` and ``up`` are the BVH file's (:func:`egograph.io.bvh.read_bvh`);
    a procedural motion is in metres with z up, so other values are refused."""
    if spec.partition(":")[0] in (PROCEDURAL, STEP_UP) and (units, up) != ("auto", "y"):
        raise ValueError(f"motion spec {spec!r}: units and up (--units, --up) apply to BVH files, "
                         "a procedural motion is in metres with z up")
    if spec == STEP_UP:
        from egograph.sim.step_up import step_up_motion

        return step_up_motion()
    if spec == PROCEDURAL or spec.startswith(PROCEDURAL + ":"):
        from egograph.sim.procedural import procedural_motion

        if spec == PROCEDURAL:
            return procedural_motion()
        duration = spec.partition(":")[2]
        try:
            duration_s = float(duration)
        except ValueError:
            raise ValueError(f"motion spec {spec!r}: expected '{PROCEDURAL}:<seconds>', got {duration!r}") from None
        try:
            return procedural_motion(duration_s=duration_s)
        except ValueError as exc:
            raise ValueError(f"motion spec {spec!r}: {exc}") from None
    path = Path(spec)
    if not path.name.lower().endswith((".bvh", ".bvh.gz")):
        raise ValueError(f"motion spec {spec!r} is neither a .bvh (.bvh.gz) file nor '{PROCEDURAL}[:<seconds>]' nor '{STEP_UP}'")
    if not path.is_file():
        raise FileNotFoundError(f"motion file {spec!r} not found")
    from egograph.io.bvh import read_bvh

    return read_bvh(path, units=units, up=up)


def _check_motion(motion: Motion, profile: SensorProfile) -> None:
    try:
        family_by_name(motion.family)
    except KeyError as exc:
        raise ValueError(f"motion {motion.name!r}: {exc.args[0]}") from None
    if motion.num_frames < imus.MIN_FRAMES:
        raise ValueError(
            f"motion {motion.name!r} is too short for the IMU splines: "
            f"{motion.num_frames} frames, need at least {imus.MIN_FRAMES}"
        )
    if not np.all(np.isfinite(motion.p_world_joint)) or not np.all(np.isfinite(motion.R_world_joint)):
        raise ValueError(f"motion {motion.name!r} has non-finite joint positions or rotations")


def foot_contacts(motion: Motion, scene: Scene = Scene()) -> np.ndarray:
    """(T, 2) bool left/right foot contacts of a mocap motion (module
    docstring), heights above the floor or the box under each foot
    (:meth:`~egograph.recording.Scene.sole_support_heights`)."""
    family = family_by_name(motion.family)
    points = []
    for side in ("l", "r"):
        ankle = motion.index(family.joint_map[f"{side}_ankle"])
        toe = motion.index(family.joint_map[f"{side}_foot"])
        tip = motion.p_world_joint[:, toe] + motion.R_world_joint[:, toe] @ motion.end_offsets[toe]
        points.append(np.stack([motion.p_world_joint[:, ankle], tip], axis=1))
    p = np.stack(points, axis=1)  # (T, foot, point, 3)
    height = scene.sole_support_heights(p)
    rest = np.maximum(height.min(axis=(0, 1), keepdims=True), 0.0)  # per point kind, both feet
    sole_height = height - rest
    speed = np.linalg.norm(np.gradient(p, motion.frame_time_s, axis=0), axis=-1)
    return np.any((sole_height < CONTACT_HEIGHT_M) & (speed < CONTACT_SPEED_M_S), axis=-1)


def simulate(motion: Motion, profile: SensorProfile, seed: int) -> Recording:
    """Simulate every sensor of ``profile`` worn by the skeleton of ``motion``.

    Args:
        motion: mocap (or procedural) motion, world frame; resampled to the
            camera rate when it runs at another rate.
        profile: sensor profile (:func:`egograph.sim.profile.load_profile`).
        seed: non-negative integer; same inputs and seed, same recording.

    Returns:
        A :class:`Recording` with the nominal rig, one keypoint stream per
        camera, the headset stream, one IMU stream per placement, the scene
        (floor), and the truth.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    seed = int(seed)
    _check_motion(motion, profile)
    if abs(motion.fps - profile.camera_rate_hz) > RATE_TOLERANCE * profile.camera_rate_hz:
        log.info("resampling %s from %.3f to %g frames/s (the camera rate)", motion.name, motion.fps, profile.camera_rate_hz)
        motion = resample_motion(motion, profile.camera_rate_hz)
    ret = retarget(motion)
    scene = Scene(ground_normal=np.array(profile.ground_normal), ground_offset=profile.ground_offset, boxes=motion.boxes)
    stamps = motion.stamps_ns()
    times_s = stamps * 1e-9
    P, R_seg = ret.p_world_joint, ret.R_world_seg
    T_world_head = head.head_poses(P, R_seg, profile.head_frame)

    kp_joints = np.array([sk.JOINT_INDEX[k] for k in profile.keypoints])
    p_world_kp = P[:, kp_joints]
    det = profile.detections
    # the detector's notion of each joint: a constant offset in the frame of the segment starting there
    direction = stream_rng(seed, "keypoint_bias").normal(size=(len(kp_joints), 3))
    bias = det.keypoint_bias_m * direction / np.linalg.norm(direction, axis=-1, keepdims=True)
    p_detected_kp = p_world_kp + np.einsum("tkij,kj->tki", R_seg[:, kp_joints], bias)
    occluders = cameras.body_occluders(ret.body, Kinematics(R_seg, P), dict(det.capsule_radius), kp_joints)
    always_visible = np.isin(np.array(profile.keypoints), det.torso_keypoints)
    keypoint_streams, visibility, outliers = {}, {}, {}
    rig = rig_from_profile(profile)  # nominal: what the estimator gets
    for nominal in rig.cameras:
        c = cameras.true_camera(stream_rng(seed, f"rig/{nominal.name}"), nominal, profile.calibration_error)
        view = cameras.view_keypoints(c, T_world_head, p_world_kp, occluders, always_visible)
        # the detector sees the biased points with the true joints' visibility classes
        seen = view if det.keypoint_bias_m == 0 else dataclasses.replace(
            cameras.view_keypoints(c, T_world_head, p_detected_kp, occluders, always_visible), visibility=view.visibility
        )  # fmt: skip
        d = cameras.detect(stream_rng(seed, f"camera/{c.name}"), seen, c, det, motion.frame_time_s)
        f = d.frame_reported
        keypoint_streams[c.name] = KeypointStream(
            c.name, stamps[f], d.pixels[f], d.depth[f], d.confidence[f], d.visible[f]
        )  # fmt: skip
        visibility[c.name] = view.visibility
        outliers[c.name] = d.outlier

    # the headset's clock: the pose stamped t was tracked at true time t - offset
    offset = profile.clocks.headset_offset_s
    T_tracked = T_world_head if offset == 0 else head.poses_at(T_world_head, times_s, times_s - offset)
    kept, p_head, q_head = head.headset_measurements(
        stream_rng(seed, "headset"), T_tracked, motion.frame_time_s, profile.headset
    )
    headset = HeadsetStream(stamps[kept], p_head, q_head)

    imu_stamps = imus.imu_stamps_ns(stamps[-1], profile.imu_rate_hz)
    imu_streams, mountings, headings, clocks = {}, {}, {}, {}
    for placement in profile.imus.placements:
        s = sk.SEGMENT_INDEX[placement.segment]
        p_imu = imus.imu_point(P, placement)
        if profile.imus.off_axis_m > 0:
            p_imu = p_imu + imus.off_axis_offset(
                stream_rng(seed, f"imu_strap/{placement.name}"), P, R_seg, placement, profile.imus.off_axis_m
            )  # fmt: skip
        stream, mounting, heading, clock = imus.simulate_imu(
            stream_rng(seed, f"imu/{placement.name}"), placement, times_s,
            p_imu, R_seg[:, s], imu_stamps, profile.imus, profile.clocks,
        )
        imu_streams[placement.name] = stream
        mountings[placement.name] = mounting
        headings[placement.name] = heading
        clocks[placement.name] = clock

    truth = Truth(
        stamps_ns=stamps,
        keypoints=p_world_kp,
        segment_names=sk.SEGMENTS,
        q_world_segment=lie.matrix_to_quat(R_seg),
        bone_lengths=ret.body.bone_lengths,
        imu_mountings=mountings,
        imu_heading_offsets=headings,
        imu_clock_offsets=clocks,
        visibility=visibility,
        outliers=outliers,
        contacts=foot_contacts(motion, scene),
        p_world_head=T_world_head[:, :3, 3],
        q_world_head=lie.matrix_to_quat(T_world_head[:, :3, :3]),
        headset_clock_offset_s=float(offset),
    )
    _log_summary(motion, profile, seed, visibility, truth.contacts)
    return Recording(
        rig=rig,
        headset=headset,
        keypoints=keypoint_streams,
        imus=imu_streams,
        scene=scene,
        truth=truth,
        meta={
            "simulator": "egograph.sim",
            "profile": profile.name,
            "seed": str(seed),
            "motion": motion.name,
            "family": motion.family,
        },
    )


def _log_summary(
    motion: Motion, profile: SensorProfile, seed: int, visibility: dict[str, np.ndarray], contacts: np.ndarray
) -> None:
    if not log.isEnabledFor(logging.INFO):
        return
    classes = np.concatenate([v.ravel() for v in visibility.values()])
    shares = ", ".join(f"{name} {np.mean(classes == i):.0%}" for i, name in enumerate(VISIBILITY_NAMES))
    log.info(
        "simulated %s with %s (seed %d): %d frames, %.1f s; keypoints %s; feet in contact %.0f%%",
        motion.name, profile.name, seed, motion.num_frames, motion.duration_s, shares, 100 * contacts.mean(),
    )
