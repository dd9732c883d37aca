"""Headset pose (VSLAM) on the head frame.

::

    frame0 (root + joints) --FK--> T_world_headseg --T_headseg_head--> T_world_head  <->  measured T_world_head

Residual (6): ``[Log(R_meas^T R_est) / sigma_rot ; (p_est - p_meas) / sigma_t]``
with ``R_est, p_est`` the head frame (the headset's own frame) predicted
from the body: the head segment's pose times the nominal headset-on-head
calibration ``T_headseg_head`` (the profile defines the head frame 0.09 m in
front of and 0.07 m above the head joint). Units: [rad] and [m] before
whitening.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.factors.core import BodyBatch, Linearization, custom_factor, robust_whiten

HEAD = sk.SEGMENT_INDEX["head"]


@dataclass(frozen=True)
class HeadsetConfig:
    """Noise of the headset tracker and where it sits on the head.

    Attributes:
        sigma_t_m: position noise [m] per axis.
        sigma_rot_rad: orientation noise [rad].
        p_headseg_head_m: headset (head frame) origin in the head segment frame [m].
    """

    sigma_t_m: float = 0.01
    sigma_rot_rad: float = np.deg2rad(1.0)
    p_headseg_head_m: tuple[float, float, float] = (0.09, 0.0, 0.07)


def headset_residual(
    R_world_head_est: np.ndarray, p_world_head_est: np.ndarray, R_world_head_meas: np.ndarray, p_world_head_meas: np.ndarray
) -> np.ndarray:
    """(N, 6) raw residual [rad, m]: rotation error Log(R_meas^T R_est) and position error."""
    rot = lie.so3_log(np.swapaxes(R_world_head_meas, -1, -2) @ R_world_head_est)
    return np.concatenate([rot, p_world_head_est - p_world_head_meas], axis=-1)


def linearize_headset(
    batch: BodyBatch, frames: np.ndarray, T_world_head_meas: np.ndarray, config: HeadsetConfig
) -> Linearization:
    """Headset factors of N frames: ``batch`` holds those frames' configurations,
    ``T_world_head_meas`` (N, 4, 4) the measured head poses."""
    offset = np.asarray(config.p_headseg_head_m, dtype=float)[None]
    p, Jp, JL = batch.points(np.array([HEAD]), offset)
    R_ws = batch.kin.R_world_seg[:, HEAD]
    raw = headset_residual(R_ws, p[:, 0], T_world_head_meas[:, :3, :3], T_world_head_meas[:, :3, 3])
    # rotation: R_est = R_world_headseg (identity calibration rotation), right perturbation
    J_rot = batch.body.rotation_jacobians(batch.kin, np.array([HEAD]))[:, 0]
    J_rot = lie.so3_right_jacobian_inverse(raw[:, 0:3]) @ J_rot
    sig = np.array([config.sigma_rot_rad] * 3 + [config.sigma_t_m] * 3)
    e = (raw / sig)[:, None, :]
    J_cfg = np.concatenate([J_rot, Jp[:, 0]], axis=1) / sig[None, :, None]
    J_len = np.concatenate([np.zeros((len(frames), 3, sk.NUM_BONES)), JL[:, 0]], axis=1) / sig[None, :, None]
    r, J = robust_whiten(e, {"frame0": J_cfg[:, None], "lengths": J_len[:, None]}, None, 0.0)
    return Linearization("headset", np.asarray(frames)[:, None], r, J, raw=raw)


def make_headset_factor(t: int, T_world_head_meas: np.ndarray, body: BodyModel, config: HeadsetConfig):
    """Nonlinear headset factor of frame ``t`` (keys: frame t, bone lengths)."""
    T_meas = np.asarray(T_world_head_meas, dtype=float)[None]

    def one(batches, lengths, calib):
        return linearize_headset(batches["frame0"], np.array([t]), T_meas, config)

    return custom_factor(one, body, (t,), 6, uses_lengths=True)
