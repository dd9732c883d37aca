"""Axial-rotation (twist) prior of the limbs.

::

    frame0 (joint rotations R_local[j]) --swing-twist about the limb axis--> twist_j  <->  0

Keypoints fix where a limb points but not how far it is turned about its own
axis, and an IMU's unknown mounting absorbs any such turn; the twist of the
hips, knees, shoulders and forearms is therefore weakly held near the rest
pose (palms facing the thighs, kneecaps forward) with anatomical spreads.
Residual per joint: ``twist(R_local[j], a_j) / sigma_j`` [rad], ``a_j`` the
limb's rest long axis (the child bone's direction), ``twist`` the
swing-twist angle of :func:`egograph.body.limits.hinge_angles`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from egograph.body import skeleton as sk
from egograph.body.limits import hinge_angles
from egograph.body.model import NV, BodyModel, joint_columns
from egograph.factors.core import BodyBatch, Linearization, custom_factor
from egograph.factors.joint_limits import hinge_angle_jacobians


def _default_sigmas() -> dict[str, float]:
    out = {}
    for side in ("l", "r"):
        out[f"{side}_hip"] = np.deg2rad(25.0)  # hip internal/external rotation
        out[f"{side}_knee"] = np.deg2rad(10.0)  # tibial rotation
        out[f"{side}_shoulder"] = np.deg2rad(35.0)  # humeral rotation
        out[f"{side}_elbow"] = np.deg2rad(40.0)  # forearm pronation/supination
    return out


@dataclass(frozen=True)
class PostureConfig:
    """Attributes: twist_sigma_rad: joint name -> spread [rad] of its twist."""

    twist_sigma_rad: dict[str, float] = field(default_factory=_default_sigmas)


def twist_axes(body: BodyModel, joints: list[int]) -> np.ndarray:
    """(J, 3) unit long axis of each joint's segment (its primary child bone)."""
    return np.stack([body.bone_directions[sk.PRIMARY_CHILD[j] - 1] for j in joints])


def linearize_posture(batch: BodyBatch, frames: np.ndarray, config: PostureConfig) -> Linearization:
    """Twist priors of N frames (``batch`` holds their configurations)."""
    n = batch.num_frames
    joints = [sk.JOINT_INDEX[name] for name in config.twist_sigma_rad]
    sig = np.array(list(config.twist_sigma_rad.values()))
    axes = twist_axes(batch.body, joints)
    R = batch.R_local[:, [j - 1 for j in joints]]  # (n, J, 3, 3)
    raw = hinge_angles(R, axes)[0]
    d_twist = hinge_angle_jacobians(R, axes)[0]
    J = np.zeros((n, len(joints), NV))
    for k, j in enumerate(joints):
        J[:, k, joint_columns(j)] = d_twist[:, k]
    return Linearization("posture", np.asarray(frames)[:, None], raw / sig, {"frame0": J / sig[None, :, None]}, raw=raw)


def make_posture_factor(t: int, body: BodyModel, config: PostureConfig):
    """Nonlinear twist prior of frame ``t`` (keys: frame t)."""

    def one(batches, lengths, calib):
        return linearize_posture(batches["frame0"], np.array([t]), config)

    return custom_factor(one, body, (t,), len(config.twist_sigma_rad))
