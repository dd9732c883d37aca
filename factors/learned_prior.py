"""The learned prior on the joint rotations: the network's prediction from
the measurements (:mod:`egograph.prior`) as a factor with its own noise.

::

    frame0 (joint rotations R_local[j]) --Log(R_mean_j^T R_local[j]) / sigma_j--> e_j (3)  --kernel-->  r_j

Residual per predicted joint: the joint rotation's error in the tangent at
the prediction ``e_j = Log(R_mean_j^T R_j)`` [rad], divided per axis by the
predicted sigma times ``sigma_scale``, with a robust kernel on ``|e_j|`` (a
motion the network has not seen must not drag the measurements). Jacobian
w.r.t. the right perturbation ``R_j <- R_j Exp(delta)``:
``d e_j = Jr^-1(e_j) delta``. Each joint's rows touch only its own three
columns (3 x 3 tiles).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.model import NV, BodyModel, joint_columns
from egograph.factors.core import BodyBatch, Linearization, Tiles, check_kernel, custom_factor, robust_whiten_measurements, row_groups


PRIOR_JOINTS = ("l_hip", "r_hip", "l_knee", "r_knee", "l_shoulder", "r_shoulder", "l_elbow", "r_elbow",
                "spine1", "spine2", "spine3", "neck")  # fmt: skip
"""The joints the factor holds by default: the limbs the rig sees worst and
the spine (the pelvis from the head); not the feet, wrists, collars or head
(chosen on the tuning clips: docs/decisions.md, "Learned prior")."""


@dataclass(frozen=True)
class LearnedPriorConfig:
    """Attributes:
    enabled: predict and add the prior (on by default: chosen on the
        tuning split, docs/decisions.md "Learned prior"; the recording's rig
        must be the one the network reads,
        :func:`egograph.prior.features.check_rig`; another rig is estimated
        without it, with a warning).
    joints: the joints (names, not the root) the factor holds.
    sigma_scale: factor on the predicted sigmas (> 1: trust the network less).
    kernel, kernel_threshold: robust kernel on each joint's whitened error
        and its width [sigmas].
    weights: the network's weights file (None: the shipped ones).
    """

    enabled: bool = True
    joints: tuple[str, ...] = PRIOR_JOINTS
    sigma_scale: float = 2.0
    kernel: str | None = "cauchy"
    kernel_threshold: float = 2.0
    weights: str | None = None

    def __post_init__(self):
        unknown = [j for j in self.joints if j not in sk.JOINT_INDEX or sk.JOINT_INDEX[j] == 0]
        if unknown or not self.joints:
            raise ValueError(f"LearnedPriorConfig.joints: {unknown or 'none'} are not joints of {sk.JOINTS[1:]}")
        if not self.sigma_scale > 0:
            raise ValueError("LearnedPriorConfig.sigma_scale must be > 0")
        check_kernel("LearnedPriorConfig", self.kernel, self.kernel_threshold)

    @property
    def joint_indices(self) -> np.ndarray:
        return np.array([sk.JOINT_INDEX[j] for j in self.joints], dtype=np.int64)


def linearize_learned_prior(
    batch: BodyBatch, frames: np.ndarray, R_mean: np.ndarray, sigma_rad: np.ndarray, config: LearnedPriorConfig
) -> Linearization:
    """The prior's factors of N frames (``batch`` holds their configurations).

    Args:
        R_mean: (N, 23, 3, 3) predicted joint rotations (parent to child).
        sigma_rad: (N, 23, 3) their sigmas [rad] per tangent axis.

    ``raw`` holds each joint's angle from its prediction [deg] (N, J).
    """
    joints = config.joint_indices
    R = batch.R_local[:, joints - 1]
    e = lie.so3_log(np.swapaxes(R_mean[:, joints - 1], -1, -2) @ R)  # (N, J, 3)
    sig = sigma_rad[:, joints - 1] * config.sigma_scale
    J = lie.so3_right_jacobian_inverse(e) / sig[..., None]  # (N, J, 3, 3)
    r, jac = robust_whiten_measurements(e / sig, {"frame0": J}, config.kernel, config.kernel_threshold)
    cols = np.array([np.arange(NV)[joint_columns(j)] for j in joints], dtype=np.int64)
    raw = np.degrees(np.linalg.norm(e, axis=-1))
    groups = row_groups(3 * len(joints), 3)
    return Linearization.tiled("learned_prior", np.asarray(frames)[:, None], r, {"frame0": Tiles(cols, jac["frame0"])}, groups, raw=raw)


def make_learned_prior_factor(t: int, body: BodyModel, R_mean: np.ndarray, sigma_rad: np.ndarray, config: LearnedPriorConfig):
    """Nonlinear learned-prior factor of frame ``t`` (keys: frame t);
    ``R_mean`` (23, 3, 3) and ``sigma_rad`` (23, 3) its prediction."""

    def one(batches, lengths, calib):
        return linearize_learned_prior(batches["frame0"], np.array([t]), R_mean[None], sigma_rad[None], config)

    return custom_factor(one, body, (t,), 3 * len(config.joints))
