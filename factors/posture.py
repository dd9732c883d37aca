"""Anatomical posture priors of the limbs: axial twist, and the hinge plane
of the elbows and knees.

::

    frame0 (joint rotations R_local[j]) --swing-twist about the limb axis--> twist_j   <->  0
    frame0 (R_local[j] of a hinge)      --child bone off the hinge plane--> side_j    <->  0

Keypoints fix where a limb points but not how far it is turned about its own
axis, and an IMU's unknown mounting absorbs any such turn; the twist of the
hips, knees, shoulders and forearms is therefore weakly held near the rest
pose (palms facing the thighs, kneecaps forward) with anatomical spreads.
Residual per twisted joint: ``twist(R_local[j], a_j) / sigma_j`` [rad],
``a_j`` the limb's rest long axis (the child bone's direction), ``twist``
the swing-twist angle of :func:`egograph.body.limits.hinge_angles`.

The elbow and the knee are hinges: the forearm (shank) bends in the plane
normal to the hinge axis ``n`` of the upper arm (thigh), so a bent limb's
visible bend fixes the twist of its proximal segment, which no sensor
measures otherwise. Residual per hinge (:data:`egograph.body.limits.HINGE_LIMITS`):
``asin(n . R_local[j] a_j) / sigma_j`` [rad], the angle of the child bone
out of the hinge plane (zero for any flexion and any twist about the child's
own axis, which is pronation at the elbow). Jacobian w.r.t. the right
perturbation ``R <- R Exp(delta)``: ``d (n . R a) = -n^T R [a]x delta``,
divided by ``cos`` of the angle.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.limits import HINGE_LIMITS, hinge_angles
from egograph.body.model import NV, BodyModel, joint_columns
from egograph.factors.core import BodyBatch, Linearization, custom_factor, row_groups
from egograph.factors.joint_limits import hinge_angle_jacobians

_MAX_SIDE_SINE = 1.0 - 1e-9  # child bone along the hinge axis: the angle's derivative is infinite
_HINGES = {sk.JOINTS[lim.joint]: lim for lim in HINGE_LIMITS}  # hinge joint name -> its limit (and axis)


def _default_twist_sigmas() -> dict[str, float]:
    out = {}
    for side in ("l", "r"):
        out[f"{side}_hip"] = np.deg2rad(25.0)  # hip internal/external rotation
        out[f"{side}_knee"] = np.deg2rad(10.0)  # tibial rotation
        out[f"{side}_shoulder"] = np.deg2rad(35.0)  # humeral rotation
        out[f"{side}_elbow"] = np.deg2rad(40.0)  # forearm pronation/supination
    return out


def _default_hinge_sigmas() -> dict[str, float]:
    # real joints are not ideal hinges: the carrying angle changes with
    # flexion, skin and straps move. Measured on the real gaittoolbox trial
    # (pelvis and shank IMUs): 10 deg gave knee flexion RMSE 7.2 deg, hip
    # 12.2, against 9.8 / 12.7 without the prior and 9.4 / 14.5 with 5 deg.
    return {name: float(np.deg2rad(10.0)) for name in _HINGES}


@dataclass(frozen=True)
class PostureConfig:
    """Attributes:
    twist_sigma_rad: joint name -> spread [rad] of its twist.
    hinge_plane_sigma_rad: hinge joint name (elbows, knees) -> spread [rad]
        of its child bone's angle out of the hinge plane.
    """

    twist_sigma_rad: dict[str, float] = field(default_factory=_default_twist_sigmas)
    hinge_plane_sigma_rad: dict[str, float] = field(default_factory=_default_hinge_sigmas)

    def __post_init__(self):
        unknown = set(self.hinge_plane_sigma_rad) - set(_HINGES)
        if unknown:
            raise ValueError(f"PostureConfig.hinge_plane_sigma_rad: {sorted(unknown)} are not hinges ({sorted(_HINGES)})")
        if not all(s > 0 for s in [*self.twist_sigma_rad.values(), *self.hinge_plane_sigma_rad.values()]):
            raise ValueError("PostureConfig sigmas must be > 0")

    @property
    def dim(self) -> int:
        """Residual rows per frame: the twists, then the hinge planes."""
        return len(self.twist_sigma_rad) + len(self.hinge_plane_sigma_rad)


def hinge_plane_angles(R_local: np.ndarray, hinge_axes: np.ndarray, child_axes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Angle of each child bone out of its hinge plane, and its Jacobian.

    Args:
        R_local: (N, H, 3, 3) hinge joint rotations, parent to child.
        hinge_axes: (H, 3) unit hinge axes ``n`` (parent frame at rest).
        child_axes: (H, 3) unit rest directions ``a`` of the child bones.

    Returns:
        side: (N, H) ``asin(n . R a)`` [rad]; d_side: (N, H, 3) its derivative
        w.r.t. the right perturbation of each joint rotation.
    """
    sine = np.clip(np.einsum("hi,nhij,hj->nh", hinge_axes, R_local, child_axes), -_MAX_SIDE_SINE, _MAX_SIDE_SINE)
    nR = np.einsum("hi,nhij->nhj", hinge_axes, R_local)  # n^T R
    d_sine = -np.einsum("nhj,hjk->nhk", nR, lie.skew(child_axes))
    return np.arcsin(sine), d_sine / np.sqrt(1.0 - sine**2)[..., None]


def _prior_rows(joints: list[int], angles: np.ndarray, d_angles: np.ndarray, sig: np.ndarray) -> np.ndarray:
    """(N, J, NV) Jacobian rows of per-joint angle priors, whitened."""
    J = np.zeros((angles.shape[0], len(joints), NV))
    for k, j in enumerate(joints):
        J[:, k, joint_columns(j)] = d_angles[:, k] / sig[k]
    return J


def linearize_posture(batch: BodyBatch, frames: np.ndarray, config: PostureConfig) -> Linearization:
    """Twist and hinge-plane priors of N frames (``batch`` holds their
    configurations); ``raw`` holds the angles [rad], twists first."""
    twisted = [sk.JOINT_INDEX[name] for name in config.twist_sigma_rad]
    twist_sig = np.array(list(config.twist_sigma_rad.values()))
    R = batch.R_local[:, [j - 1 for j in twisted]]  # (n, J, 3, 3)
    axes = batch.body.long_axes(twisted)
    twist = hinge_angles(R, axes)[0]
    J_twist = _prior_rows(twisted, twist, hinge_angle_jacobians(R, axes)[0], twist_sig)

    hinges = [_HINGES[name].joint for name in config.hinge_plane_sigma_rad]
    hinge_sig = np.array(list(config.hinge_plane_sigma_rad.values()))
    hinge_axes = np.array([_HINGES[name].axis for name in config.hinge_plane_sigma_rad]).reshape(-1, 3)
    child_axes = batch.body.long_axes(hinges)
    side, d_side = hinge_plane_angles(batch.R_local[:, [j - 1 for j in hinges]], hinge_axes, child_axes)
    J_side = _prior_rows(hinges, side, d_side, hinge_sig)

    raw = np.concatenate([twist, side], axis=1)
    residual = np.concatenate([twist / twist_sig, side / hinge_sig], axis=1)
    jac = np.concatenate([J_twist, J_side], axis=1)
    groups = row_groups(residual.shape[1], 1)  # one joint's angle each
    return Linearization.dense("posture", np.asarray(frames)[:, None], residual, {"frame0": jac}, groups=groups, raw=raw)


def make_posture_factor(t: int, body: BodyModel, config: PostureConfig):
    """Nonlinear posture prior of frame ``t`` (keys: frame t)."""

    def one(batches, lengths, calib):
        return linearize_posture(batches["frame0"], np.array([t]), config)

    return custom_factor(one, body, (t,), config.dim)
