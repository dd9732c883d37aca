"""Hinge joint limits (elbows, knees) by swing-twist decomposition.

::

    R_local = R_parent_child  --swing-twist about the hinge axis n-->
        flexion  = twist angle about n, in (-pi, pi]     [rad]
        off_axis = swing angle about an axis normal to n, >= 0   [rad]

A rotation is split as ``R = R_swing @ R_twist`` with ``R_twist`` about ``n``
and ``R_swing`` about an axis perpendicular to ``n``. Both angles are the
same for the other order (``R_twist @ R_swing``), so it does not matter
whether ``n`` is read in the parent or the child frame; with the quaternion
``(w, v)`` of ``R``::

    flexion  = 2 atan2(v . n, w)
    off_axis = 2 atan2(|v - (v . n) n|, sqrt(w^2 + (v . n)^2))

Flexion directions (rest pose: arms hanging, z up, x forward, y left):
the elbow flexes the forearm forward and up, a rotation about -y; the knee
flexes the shank backward, a rotation about +y.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from egograph import lie
from egograph.body import skeleton as sk

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class HingeLimit:
    """Limits of a hinge-like joint.

    Attributes:
        joint: joint index (its rotation is ``R_local[joint - 1]``).
        axis: (3,) unit hinge axis in the parent segment frame at rest;
            positive flexion is a right-handed rotation about it.
        flexion_min_rad, flexion_max_rad: flexion range [rad].
        off_axis_max_rad: largest swing away from the hinge [rad], room for
            carrying angle, pronation coupling and soft-tissue motion.
    """

    joint: int
    axis: np.ndarray
    flexion_min_rad: float
    flexion_max_rad: float
    off_axis_max_rad: float

    def __post_init__(self) -> None:
        axis = np.array(self.axis, dtype=float)
        if axis.shape != (3,) or not np.isclose(np.linalg.norm(axis), 1.0):
            raise ValueError(f"HingeLimit.axis must be a unit (3,) vector, got {self.axis}")
        axis.setflags(write=False)
        object.__setattr__(self, "axis", axis)
        if not self.flexion_min_rad < self.flexion_max_rad:
            raise ValueError("HingeLimit needs flexion_min_rad < flexion_max_rad")
        if not self.off_axis_max_rad >= 0:
            raise ValueError("HingeLimit.off_axis_max_rad must be >= 0")


def _hinge(joint: str, axis: tuple[float, float, float], flex_deg: tuple[float, float], off_deg: float) -> HingeLimit:
    lo, hi, off = np.deg2rad([*flex_deg, off_deg])
    return HingeLimit(sk.JOINT_INDEX[joint], np.array(axis), float(lo), float(hi), float(off))


ELBOW_AXIS = (0.0, -1.0, 0.0)
KNEE_AXIS = (0.0, 1.0, 0.0)

HINGE_LIMITS: tuple[HingeLimit, ...] = (
    _hinge("l_elbow", ELBOW_AXIS, (-5.0, 150.0), 25.0),
    _hinge("r_elbow", ELBOW_AXIS, (-5.0, 150.0), 25.0),
    _hinge("l_knee", KNEE_AXIS, (-5.0, 150.0), 15.0),
    _hinge("r_knee", KNEE_AXIS, (-5.0, 150.0), 15.0),
)
"""Elbows: -5..150 deg (hyperextension to full flexion), 25 deg off-axis;
knees: -5..150 deg, 15 deg off-axis."""


_SINGULAR_TWIST_NORM = 5e-9  # |twist quaternion| below this: swing ~ pi, twist undefined


def hinge_angles(R_local: np.ndarray, axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Swing-twist angles of joint rotations about a hinge axis.

    Args:
        R_local: (..., 3, 3) joint rotations, parent segment to child.
        axis: (3,) unit hinge axis (parent frame at rest), or (..., 3) one per rotation.

    Returns:
        flexion: (...) twist angle [rad] in (-pi, pi]; 0 where the swing is
            pi (within 1e-8 rad), where the twist is undefined.
        off_axis: (...) swing angle [rad] in [0, pi].
    """
    q = lie.matrix_to_quat(R_local)  # (w, x, y, z), w >= 0
    n = np.asarray(axis, dtype=float)
    w = q[..., 0]
    v = q[..., 1:]
    vn = np.sum(v * n, axis=-1)
    twist_norm = np.hypot(w, vn)
    flexion = 2.0 * np.arctan2(vn, w)
    flexion = np.where(flexion <= -np.pi, flexion + 2.0 * np.pi, flexion)
    flexion = np.where(twist_norm < _SINGULAR_TWIST_NORM, 0.0, flexion)
    v_perp = np.linalg.norm(v - vn[..., None] * n, axis=-1)
    off_axis = 2.0 * np.arctan2(v_perp, twist_norm)
    return flexion, off_axis


def limit_violation(R_local: np.ndarray, limit: HingeLimit) -> np.ndarray:
    """(..., 2) one-sided hinge losses [rad]: (flexion, off-axis) excess
    beyond ``limit``, zero inside it and growing linearly outside.

    Args:
        R_local: (..., 3, 3) rotations of joint ``limit.joint``.
    """
    return hinge_excess(*hinge_angles(R_local, limit.axis), limit)


def hinge_excess(flexion: np.ndarray, off_axis: np.ndarray, limit: HingeLimit) -> np.ndarray:
    """(..., 2) :func:`limit_violation` from the hinge angles [rad] (:func:`hinge_angles`)."""
    flex_excess = np.maximum(limit.flexion_min_rad - flexion, 0.0) + np.maximum(flexion - limit.flexion_max_rad, 0.0)
    off_excess = np.maximum(off_axis - limit.off_axis_max_rad, 0.0)
    return np.stack([flex_excess, off_excess], axis=-1)
