"""One-sided (hinge-loss) limits of the elbows and knees.

::

    frame0 joints l_elbow, r_elbow, l_knee, r_knee: R_local[j - 1]
        --swing-twist about the hinge axis n (body.limits)--> flexion, off_axis
        --excess beyond the limits--> residual (2 per joint, 8)

Residual per frame (8): for each :class:`~egograph.body.limits.HingeLimit`
``[flexion excess, off-axis excess] / sigma`` with the excesses of
:func:`egograph.body.limits.limit_violation` [rad]: zero inside the limits,
growing linearly outside. The angles come from that module's swing-twist
decomposition (same quaternion, same formulas), so the factor penalises
exactly what the limit table describes.

Jacobian w.r.t. the right perturbation ``R <- R Exp(delta)`` of the joint
rotation. With the quaternion ``q = (w, v)`` of ``R`` (w >= 0, as
:func:`lie.matrix_to_quat`), ``q <- q (1, delta / 2)`` gives
``dw = -v . delta / 2`` and ``dv = (w delta + v x delta) / 2``. Write
``v = a n + b u`` (``a = v . n``, ``b = |v_perp| >= 0``, ``u`` the unit
swing axis, normal to n), ``t = sqrt(w^2 + a^2)`` (so ``t^2 + b^2 = 1``) and
``m = n x u``. From ``flexion = 2 atan2(a, w)`` and
``off_axis = 2 atan2(b, t)``::

    d flexion  / d delta = n + (b / t^2) (w m + a u)
    d off_axis / d delta = (w u - a m) / t

(pure twist: ``n``; pure swing: ``u``, as expected).

Kinks: the hinge ``max(x, 0)`` is not differentiable where an angle sits
exactly on a limit; the factor uses the derivative from *inside* the limits
there (zero: a limit is active only when strictly violated; the residual is
zero at the kink either way, so both one-sided choices give the same
gradient ``J^T r = 0``). The decomposition itself is singular where
``b = 0`` (no swing: ``u`` undefined; the off-axis excess is zero there
unless ``off_axis_max_rad = 0``, and its derivative is taken as zero) and
where ``t = 0`` (swing of pi: the twist is undefined, limits.py reports
flexion 0; derivatives are taken as zero).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from egograph import lie
from egograph.body.limits import HINGE_LIMITS, HingeLimit, hinge_angles, hinge_excess, limit_violation
from egograph.body.model import NV, BodyModel, joint_columns
from egograph.factors.core import BodyBatch, Linearization, custom_factor, row_groups

_NO_SWING = 1e-9  # |v_perp| below this: no swing, its axis u is undefined
_SINGULAR_TWIST_NORM = 5e-9  # t below this: swing ~ pi, twist undefined (as body.limits)


@dataclass(frozen=True)
class JointLimitConfig:
    """Hinge-loss limits.

    Attributes:
        sigma_rad: angle [rad] of excess beyond a limit that costs one sigma.
        limits: the limited joints (default the elbows and knees).
    """

    sigma_rad: float = float(np.deg2rad(2.0))
    limits: tuple[HingeLimit, ...] = HINGE_LIMITS

    def __post_init__(self) -> None:
        if not self.sigma_rad > 0:
            raise ValueError("JointLimitConfig.sigma_rad must be > 0")
        if not self.limits:
            raise ValueError("JointLimitConfig.limits must not be empty")


def joint_limit_residual(R_local: np.ndarray, limits: tuple[HingeLimit, ...] = HINGE_LIMITS) -> np.ndarray:
    """(N, 2 L) raw residual [rad]: ``limit_violation`` (flexion, off-axis
    excess) of each limit's joint, ``R_local`` (N, 23, 3, 3)."""
    return np.concatenate([limit_violation(R_local[:, lim.joint - 1], lim) for lim in limits], axis=-1)


def hinge_angle_jacobians(R_local: np.ndarray, axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(..., 3) derivatives of (flexion, off_axis) of :func:`limits.hinge_angles`
    w.r.t. the right perturbation of ``R_local`` (..., 3, 3) (``axis`` (3,) or
    (..., 3), as there); zero where the
    decomposition is singular (see the module docstring)."""
    n = np.asarray(axis, dtype=float)
    q = lie.matrix_to_quat(R_local)
    w, v = q[..., 0:1], q[..., 1:]
    a = np.sum(v * n, axis=-1)
    v_perp = v - a[..., None] * n
    b = np.linalg.norm(v_perp, axis=-1)
    t = np.hypot(w[..., 0], a)
    has_swing = b > _NO_SWING
    has_twist = t >= _SINGULAR_TWIST_NORM
    u = v_perp / np.where(has_swing, b, 1.0)[..., None]
    m = lie.cross(n, u)
    t_safe = np.where(has_twist, t, 1.0)[..., None]
    a_, b_ = a[..., None], b[..., None]
    d_flex = n + (b_ / t_safe**2) * (w * m + a_ * u)
    d_off = (w * u - a_ * m) / t_safe
    d_flex = np.where(has_twist[..., None], d_flex, 0.0)
    d_off = np.where((has_swing & has_twist)[..., None], d_off, 0.0)
    return d_flex, d_off


def linearize_joint_limits(batch: BodyBatch, frames: np.ndarray, config: JointLimitConfig) -> Linearization:
    """Joint-limit factors of N frames (``batch`` holds their configurations)."""
    n = batch.num_frames
    frames = np.asarray(frames)
    if frames.shape != (n,):
        raise ValueError(f"joint_limits: expected frames ({n},), got {frames.shape}")
    L = len(config.limits)
    J = np.zeros((n, 2 * L, NV))
    R = batch.R_local[:, [lim.joint - 1 for lim in config.limits]]  # (n, L, 3, 3)
    axes = np.stack([np.asarray(lim.axis, dtype=float) for lim in config.limits])  # (L, 3)
    flex, off = hinge_angles(R, axes)
    d_flex, d_off = hinge_angle_jacobians(R, axes)
    raw = np.concatenate([hinge_excess(flex[:, k], off[:, k], lim) for k, lim in enumerate(config.limits)], axis=-1)
    for k, lim in enumerate(config.limits):
        # one-sided: -d flexion below the minimum, +d flexion above the maximum, 0 on and inside the limits
        s_flex = (flex[:, k] < lim.flexion_min_rad) * -1.0 + (flex[:, k] > lim.flexion_max_rad) * 1.0
        s_off = (off[:, k] > lim.off_axis_max_rad) * 1.0
        cols = joint_columns(lim.joint)
        J[:, 2 * k, cols] = s_flex[:, None] * d_flex[:, k]
        J[:, 2 * k + 1, cols] = s_off[:, None] * d_off[:, k]
    s = config.sigma_rad
    return Linearization.dense("joint_limits", frames[:, None], raw / s, {"frame0": J / s}, groups=row_groups(2 * L, 2), raw=raw)


def make_joint_limit_factor(t: int, body: BodyModel, config: JointLimitConfig):
    """Nonlinear joint-limit factor of frame ``t`` (keys: frame t)."""

    def one(batches, lengths, calib):
        return linearize_joint_limits(batches["frame0"], np.array([t]), config)

    return custom_factor(one, body, (t,), 2 * len(config.limits))
