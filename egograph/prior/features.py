"""What the learned prior sees at a frame: the device's measurements over a
causal window, in the frame's heading frame.

::

    Problem (headset, keypoints, IMU orientations) --prior_inputs--> (T, LAGS, PER_LAG) inputs
        at frame t, for each lag in LAGS_S: the latest frame f with stamp <= stamp_t - lag,
        its measurements expressed in H_t (the heading frame of frame t)

The heading frame ``H_t`` of frame t: origin on the floor below the head,
``z`` the floor's normal (up), ``x`` the head's forward axis made horizontal,
``y = z x x``. Expressed in it, the inputs do not change when the wearer
turns or walks elsewhere (why: the body's pose does not depend on where it
is), and the head's height above the floor stays.

Per lag (:data:`PER_LAG` numbers):

* the head: ``R_H_head`` (its first two columns, 6), ``p_H_head`` [m] (3),
  1 if the headset reported that frame (else the last reported pose, held);
* each IMU of :data:`IMU_SEGMENTS`: its reported orientation ``R_H_sensor``
  (first two columns, 6), 1 if it has a sample at that frame (else zeros):
  the nominal calibration (no mounting, no heading error; the simulator's
  mountings and headings are in the training data, so the network learns
  to read through them);
* each camera and keypoint: the detection's unit ray in ``H_t`` (3), the
  ray times the reported range [m] (3, zeros without range) and the
  detector's confidence (1); all zeros where it reports none.

Frames before the first headset pose take the first one (the only
non-causal input, at the start of a recording).
"""

from __future__ import annotations

import numpy as np

from egograph import camera as cam
from egograph.body import skeleton as sk
from egograph.factors.imu_orientation import placement_segment
from egograph.recording import Rig
from egograph.solvers.problem import Problem

LAGS_S = (0.0, 1 / 30, 2 / 30, 0.1, 0.2, 0.4, 0.6, 0.9)
"""How far back [s] each lag of the window looks (about 1 s, denser near now)."""

IMU_SEGMENTS = ("l_forearm", "r_forearm", "l_shank", "r_shank")
"""The IMUs the prior reads, by segment (the egovip rig's wrists and ankles)."""

NUM_CAMERAS = 2
HEAD_DIM = 10
IMU_DIM = 7
KEYPOINT_DIM = 7
PER_LAG = HEAD_DIM + IMU_DIM * len(IMU_SEGMENTS) + KEYPOINT_DIM * NUM_CAMERAS * len(sk.KEYPOINTS)
INPUT_DIM = PER_LAG * len(LAGS_S)


class PriorInputError(ValueError):
    """The recording lacks what the prior reads (no headset, another rig)."""


def check_rig(rig: Rig) -> None:
    """PriorInputError unless the rig has the IMUs of :data:`IMU_SEGMENTS`
    (one each) and at most two cameras reporting the 15 keypoints in the
    skeleton's order."""
    segments = [sk.SEGMENTS[placement_segment(p)] for p in rig.imus]
    missing = [s for s in IMU_SEGMENTS if s not in segments]
    if missing or len(set(segments)) != len(segments):
        raise PriorInputError(f"the learned prior reads one IMU on each of {IMU_SEGMENTS}; this rig has {segments}")
    if len(rig.cameras) > NUM_CAMERAS or tuple(rig.keypoint_names) != tuple(sk.KEYPOINTS):
        raise PriorInputError(
            f"the learned prior reads at most {NUM_CAMERAS} cameras of the keypoints {sk.KEYPOINTS}; "
            f"this rig has {len(rig.cameras)} cameras of {tuple(rig.keypoint_names)}"
        )


def detections_without_depth(problem: Problem) -> bool:
    """Whether ``problem`` has keypoint detections and none of them a depth
    (a 2D keypoint detector's): inputs the network never saw in training
    (every training simulation had depth)."""
    detected = [d.visible & np.isfinite(d.confidence) for d in problem.cameras]
    with_depth = [v & np.isfinite(d.depth) for v, d in zip(detected, problem.cameras)]
    return any(np.any(v) for v in detected) and not any(np.any(v) for v in with_depth)


def check_problem(problem: Problem) -> None:
    """PriorInputError unless the rig is one the prior reads (:func:`check_rig`)
    and the recording has headset poses."""
    check_rig(problem.rig)
    if len(problem.headset_frames) == 0:
        raise PriorInputError("the learned prior needs headset poses; this recording has none")


def _two_columns(R: np.ndarray) -> np.ndarray:
    """(..., 6) the first two columns of rotations (..., 3, 3)."""
    return np.concatenate([R[..., :, 0], R[..., :, 1]], axis=-1)


def held_head_poses(problem: Problem) -> tuple[np.ndarray, np.ndarray]:
    """(T, 4, 4) head pose of every frame (the last reported one held; the
    first one before it) and (T,) whether the frame has its own."""
    T = problem.num_frames
    reported = np.zeros(T, dtype=bool)
    reported[problem.headset_frames] = True
    last = np.maximum.accumulate(np.where(reported, np.arange(T), -1))
    row = np.searchsorted(problem.headset_frames, np.maximum(last, problem.headset_frames[0]))
    return problem.T_world_head[row], reported


def heading_frames(T_world_head: np.ndarray, normal: np.ndarray, offset: float) -> tuple[np.ndarray, np.ndarray]:
    """(T, 3, 3) ``R_world_H`` and (T, 3) origin [m] of the heading frames (module docstring)."""
    n = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    forward = T_world_head[:, :3, 0] - np.outer(T_world_head[:, :3, 0] @ n, n)
    norm = np.linalg.norm(forward, axis=1, keepdims=True)
    fallback = np.cross(n, T_world_head[:, :3, 1])  # looking straight up or down: the head's left axis
    forward = np.where(norm > 1e-6, forward / np.maximum(norm, 1e-12), fallback / np.linalg.norm(fallback, axis=1, keepdims=True))
    R = np.stack([forward, np.cross(n, forward), np.broadcast_to(n, forward.shape)], axis=-1)
    p = T_world_head[:, :3, 3]
    origin = p - np.outer(p @ n - offset, n)
    return R, origin


def lag_frames(stamps_ns: np.ndarray) -> np.ndarray:
    """(T, LAGS) the latest frame at or before each lag of each frame
    (frame 0 where the window reaches before the recording)."""
    lags_ns = np.round(np.array(LAGS_S) * 1e9).astype(np.int64)
    wanted = stamps_ns[:, None] - lags_ns[None, :]
    return np.maximum(np.searchsorted(stamps_ns, wanted, side="right") - 1, 0)


def per_frame_measurements(problem: Problem) -> dict[str, np.ndarray]:
    """The measurements of every frame in the world frame: head poses
    (T, 4, 4) and whether reported (T,); IMU orientations (T, I, 3, 3) and
    presence (T, I); keypoint rays and range-scaled rays (T, C, K, 3) and
    confidences (T, C, K) (zeros where not reported)."""
    check_problem(problem)
    T = problem.num_frames
    T_head, head_reported = held_head_poses(problem)
    R_imu = np.zeros((T, len(IMU_SEGMENTS), 3, 3))
    imu_present = np.zeros((T, len(IMU_SEGMENTS)))
    for imu in problem.imus:
        k = IMU_SEGMENTS.index(sk.SEGMENTS[imu.segment])
        R_imu[imu.frames, k] = imu.R_world_sensor
        imu_present[imu.frames, k] = 1.0
    K = len(sk.KEYPOINTS)
    rays = np.zeros((T, NUM_CAMERAS, K, 3))
    points = np.zeros((T, NUM_CAMERAS, K, 3))
    confidence = np.zeros((T, NUM_CAMERAS, K))
    names = [c.name for c in problem.rig.cameras]
    for data in problem.cameras:
        c = names.index(data.camera.name)
        ray_cam = cam.unproject(data.camera.K, data.camera.D, np.nan_to_num(data.pixels))
        R_world_cam = T_head[data.frames, :3, :3] @ data.camera.T_head_cam[:3, :3]
        ray = np.einsum("fij,fkj->fki", R_world_cam, ray_cam)
        ok = data.visible & np.all(np.isfinite(ray), axis=-1) & np.isfinite(data.confidence)
        ray = np.where(ok[..., None], ray, 0.0)
        rays[data.frames, c] = ray
        points[data.frames, c] = ray * np.where(ok & np.isfinite(data.depth), data.depth, 0.0)[..., None]
        confidence[data.frames, c] = np.where(ok, data.confidence, 0.0)
    return {"T_head": T_head, "head_reported": head_reported, "R_imu": R_imu, "imu_present": imu_present,
            "rays": rays, "points": points, "confidence": confidence}  # fmt: skip


def prior_inputs(problem: Problem) -> np.ndarray:
    """(T, INPUT_DIM) float32 inputs of every frame (module docstring)."""
    m = per_frame_measurements(problem)
    return inputs_from_measurements(m, problem.stamps_ns, problem.scene.ground_normal, problem.scene.ground_offset)


def inputs_from_measurements(
    m: dict[str, np.ndarray], stamps_ns: np.ndarray, ground_normal: np.ndarray, ground_offset: float, frames: np.ndarray | None = None
) -> np.ndarray:
    """(N, INPUT_DIM) float32 inputs of ``frames`` (default every frame) from
    the world-frame measurements ``m`` of :func:`per_frame_measurements` on
    the frames of ``stamps_ns`` (the stream keeps the last second of them)."""
    frames = np.arange(len(stamps_ns)) if frames is None else np.asarray(frames, dtype=np.int64)
    R_world_H, origin = heading_frames(m["T_head"][frames], ground_normal, ground_offset)
    lag = lag_frames(stamps_ns)[frames]  # (N, L)
    R_H_world = np.swapaxes(R_world_H, -1, -2)[:, None]  # (N, 1, 3, 3)
    head_R = R_H_world @ m["T_head"][lag, :3, :3]
    head_p = np.einsum("tlij,tlj->tli", R_H_world, m["T_head"][lag, :3, 3] - origin[:, None])
    # rays and range-scaled rays start at their camera, which the head pose carries
    imu_R = np.einsum("tlij,tlkjm->tlkim", R_H_world, m["R_imu"][lag])
    rays = np.einsum("tlij,tlckj->tlcki", R_H_world, m["rays"][lag])
    points = np.einsum("tlij,tlckj->tlcki", R_H_world, m["points"][lag])
    N, L = lag.shape
    parts = [
        _two_columns(head_R), head_p, m["head_reported"][lag][..., None].astype(float),
        (_two_columns(imu_R) * m["imu_present"][lag][..., None]).reshape(N, L, -1), m["imu_present"][lag],
        np.concatenate([rays, points, m["confidence"][lag][..., None]], axis=-1).reshape(N, L, -1),
    ]  # fmt: skip
    out = np.concatenate(parts, axis=-1)
    assert out.shape == (N, L, PER_LAG), out.shape
    return out.reshape(N, INPUT_DIM).astype(np.float32)
