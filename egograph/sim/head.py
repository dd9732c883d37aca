"""The head frame on a mocap skeleton, and the headset's noisy report of it.

::

         up = unit(p_head - p_neck)            x forward, y left, z up
          ^   o origin = head + 0.09 m forward + 0.07 m up (between the eyes)
          |  /
    head  o ----> forward = canonical head segment x, made orthogonal to up
          |
    neck  o

Forward comes from the *canonical* head segment frame of retargeting
(:mod:`egograph.io.retarget`), whose x axis is aligned at the reference frame
with the body's facing direction (mean ankle-to-toe heading) and then
carried by the mocap head joint's rotation. The BVH rest pose cannot be used:
in the Bandai-Namco files every rest bone points along +x.
"""

from __future__ import annotations

import numpy as np

from egograph import lie
from egograph.body import skeleton as sk
from egograph.sim.profile import HeadFrameProfile, HeadsetProfile

_PARALLEL_TOLERANCE = 1e-6


def head_poses(p_world_joint: np.ndarray, R_world_seg: np.ndarray, frame: HeadFrameProfile) -> np.ndarray:
    """(T, 4, 4) true ``T_world_head``.

    Args:
        p_world_joint: (T, 24, 3) egograph joint positions [m] of the mocap
            skeleton (neck and head are its own joints).
        R_world_seg: (T, 24, 3, 3) canonical segment rotations.
        frame: origin offsets of the profile.
    """
    neck = p_world_joint[:, sk.JOINT_INDEX["neck"]]
    head = p_world_joint[:, sk.JOINT_INDEX["head"]]
    up = head - neck
    up /= np.linalg.norm(up, axis=-1, keepdims=True)
    forward = R_world_seg[:, sk.SEGMENT_INDEX["head"], :, 0]
    forward = forward - np.sum(forward * up, axis=-1, keepdims=True) * up
    norm = np.linalg.norm(forward, axis=-1, keepdims=True)
    if np.any(norm < _PARALLEL_TOLERANCE):
        bad = int(np.argmax(norm[:, 0] < _PARALLEL_TOLERANCE))
        raise ValueError(f"frame {bad}: the head segment's forward axis is parallel to neck->head")
    forward /= norm
    left = np.cross(up, forward)
    R = np.stack([forward, left, up], axis=-1)
    origin = head + frame.forward_m * forward + frame.up_m * up
    return lie.make_pose(R, origin)


def headset_measurements(
    rng: np.random.Generator, T_world_head: np.ndarray, frame_time_s: float, noise: HeadsetProfile
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The headset's report of ``T_world_head`` (T, 4, 4), one per camera frame.

    Position: truth + white noise ``sigma_t`` per axis + a random-walk drift
    from zero whose std per axis reaches ``drift_t_per_min`` after 60 s +
    relocalisation jumps (Poisson, ``relocalisation_rate_per_min``; each
    moves it by ``relocalisation_step`` in a random horizontal direction
    from then on). Orientation: ``Exp(drift) R_world_head Exp(delta)``:
    delta a rotation vector with ``sigma_rot_deg`` per axis (head-frame
    perturbation), drift a world-frame random walk from zero reaching
    ``drift_rot_deg_per_min`` about z and a fifth of it about x and y after
    60 s. Frames are lost in bursts: a two-state Markov chain whose lost
    share is ``dropout_rate`` and whose bursts last ``dropout_burst_s`` on
    average (0: each frame on its own, i.i.d.).

    Returns:
        kept: (N,) indices of the reported frames; p_world_head (N, 3) [m];
        q_world_head (N, 4) (w, x, y, z).
    """
    n = T_world_head.shape[0]
    white_t = rng.normal(0.0, noise.sigma_t, (n, 3))
    white_r = rng.normal(0.0, np.radians(noise.sigma_rot_deg), (n, 3))
    step = rng.normal(0.0, noise.drift_t_per_min * np.sqrt(frame_time_s / 60.0), (n, 3))
    drift = np.cumsum(step, axis=0) - step[0]  # zero at the first frame
    lost = _bursts(rng.random(n), noise.dropout_rate, noise.dropout_burst_s / frame_time_s)
    kept = np.flatnonzero(~lost)
    # the realistic terms draw after the others, so a profile without them simulates as before
    rot_sigma = np.radians(noise.drift_rot_deg_per_min) * np.sqrt(frame_time_s / 60.0) * np.array([0.2, 0.2, 1.0])
    rot_step = rng.normal(0.0, 1.0, (n, 3)) * rot_sigma
    rot_drift = np.cumsum(rot_step, axis=0) - rot_step[0]
    jumps = rng.random(n) < noise.relocalisation_rate_per_min * frame_time_s / 60.0
    heading = rng.uniform(0.0, 2.0 * np.pi, n)
    jump = noise.relocalisation_step * np.stack([np.cos(heading), np.sin(heading), np.zeros(n)], axis=-1)
    relocalised = np.cumsum(jump * jumps[:, None], axis=0)
    p = T_world_head[:, :3, 3] + white_t + drift + relocalised
    R = lie.so3_exp(rot_drift) @ T_world_head[:, :3, :3] @ lie.so3_exp(white_r)
    return kept, p[kept], lie.matrix_to_quat(R[kept])


def _bursts(u: np.ndarray, rate: float, burst_frames: float) -> np.ndarray:
    """(n,) lost flags from uniforms ``u``: lost with probability ``stay``
    after a lost frame and ``enter`` after a kept one, where ``stay = 1 -
    1 / burst_frames`` (mean burst length) and ``enter`` keeps the
    stationary lost share at ``rate``; i.i.d. (``u < rate``) when bursts are
    at most one frame long."""
    if burst_frames <= 1.0 or rate <= 0.0 or rate >= 1.0:
        return u < rate
    leave = 1.0 / burst_frames
    enter = min(1.0, rate * leave / (1.0 - rate))
    lost = np.empty(len(u), dtype=bool)
    state = False
    for i, x in enumerate(u):
        state = bool(x < (rate if i == 0 else 1.0 - leave if state else enter))  # the first frame: stationary
        lost[i] = state
    return lost


def poses_at(T_world_head: np.ndarray, times_s: np.ndarray, query_s: np.ndarray) -> np.ndarray:
    """(Q, 4, 4) head poses at ``query_s`` (clipped to the span of ``times_s``):
    positions linear, rotations by scipy's C2 ``RotationSpline``."""
    from scipy.spatial.transform import Rotation, RotationSpline

    q = np.clip(query_s, times_s[0], times_s[-1])
    p = np.stack([np.interp(q, times_s, T_world_head[:, k, 3]) for k in range(3)], axis=-1)
    R = RotationSpline(times_s, Rotation.from_matrix(T_world_head[:, :3, :3]))(q).as_matrix()
    return lie.make_pose(R, p)
