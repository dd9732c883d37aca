"""Rotations, poses and the conventions between libraries.

This is the ONLY module that converts conventions. Everything else in
egograph passes rotations as 3x3 matrices or (w, x, y, z) quaternions and
poses as 4x4 homogeneous matrices ``T_a_b`` (maps points from frame b to a).

Conventions handled here:

* quaternion order: (w, x, y, z) in GTSAM, the real-IMU files and egograph's
  recordings; (x, y, z, w) in Pinocchio configurations, rerun and Foxglove.
* twist order: GTSAM ``Pose3`` tangent is [rotation, translation];
  Pinocchio ``Motion`` is [linear, angular].

All functions are vectorised over leading axes.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = [
    "QuaternionError",
    "quat_wxyz_to_xyzw",
    "quat_xyzw_to_wxyz",
    "euler_zxy",
    "from_euler_zxy",
    "twist_gtsam_to_pinocchio",
    "twist_pinocchio_to_gtsam",
    "skew",
    "cross",
    "so3_exp",
    "so3_log",
    "quat_to_matrix",
    "matrix_to_quat",
    "check_unit_quaternions",
    "make_pose",
    "se3_exp",
    "invert_pose",
    "rotation_angle",
    "rot_x",
    "rot_y",
    "rot_z",
    "minimal_rotation",
    "project_to_rotation",
]

UNIT_QUATERNION_TOLERANCE = 1e-3
"""Largest accepted | ||q|| - 1 | for a quaternion read from outside."""


class QuaternionError(ValueError):
    """A quaternion is NaN, infinite or not of unit norm."""


# --------------------------------------------------------------------------
# conventions
# --------------------------------------------------------------------------


def quat_wxyz_to_xyzw(q_wxyz: np.ndarray) -> np.ndarray:
    """(..., 4) quaternion (w, x, y, z) -> (x, y, z, w)."""
    q = np.asarray(q_wxyz, dtype=float)
    return np.concatenate([q[..., 1:4], q[..., 0:1]], axis=-1)


def quat_xyzw_to_wxyz(q_xyzw: np.ndarray) -> np.ndarray:
    """(..., 4) quaternion (x, y, z, w) -> (w, x, y, z)."""
    q = np.asarray(q_xyzw, dtype=float)
    return np.concatenate([q[..., 3:4], q[..., 0:3]], axis=-1)


def twist_gtsam_to_pinocchio(xi_rot_trans: np.ndarray) -> np.ndarray:
    """(..., 6) GTSAM tangent [omega, v] -> Pinocchio motion [v, omega]."""
    xi = np.asarray(xi_rot_trans, dtype=float)
    return np.concatenate([xi[..., 3:6], xi[..., 0:3]], axis=-1)


def twist_pinocchio_to_gtsam(xi_lin_ang: np.ndarray) -> np.ndarray:
    """(..., 6) Pinocchio motion [v, omega] -> GTSAM tangent [omega, v]."""
    xi = np.asarray(xi_lin_ang, dtype=float)
    return np.concatenate([xi[..., 3:6], xi[..., 0:3]], axis=-1)


# --------------------------------------------------------------------------
# SO(3)
# --------------------------------------------------------------------------


def skew(v: np.ndarray) -> np.ndarray:
    """(..., 3) vector -> (..., 3, 3) matrix with skew(a) @ b = a x b."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., 3) cross products ``a x b``, broadcast (``np.cross`` spends most of a
    one-frame call on its axis handling: 30 -> 10 us)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def so3_exp(omega: np.ndarray) -> np.ndarray:
    """(..., 3) rotation vector [rad] -> (..., 3, 3) rotation matrix (Rodrigues:
    ``I + sin(t)/t K + (1 - cos(t))/t^2 K^2``, ``K = skew(omega)``, ``t = |omega|``)."""
    omega = np.asarray(omega, dtype=float)
    out = np.empty(omega.shape[:-1] + (3, 3))
    _so3_exp_kernel(_rows(omega, 3), out.reshape(-1, 3, 3))
    return out


def _rows(a: np.ndarray, *tail: int) -> np.ndarray:
    """``a`` as a C-contiguous (N, *tail) float array for the compiled kernels."""
    return np.ascontiguousarray(a, dtype=float).reshape((-1,) + tail)


# The compiled kernels below run the formulas element by element: these
# functions are called on one frame's few rotations thousands of times per
# second by the stream, where numpy's per-call overhead was most of their
# cost (so3_exp of one rotation 34 -> 2 us).


@njit(cache=True)
def _so3_exp_kernel(w, out):
    for n in range(w.shape[0]):
        x, y, z = w[n, 0], w[n, 1], w[n, 2]
        t2 = x * x + y * y + z * z
        theta = math.sqrt(t2)
        if theta < 1e-8:
            a, b = 1.0 - t2 / 6.0, 0.5 - t2 / 24.0
        else:
            a, b = math.sin(theta) / theta, (1.0 - math.cos(theta)) / t2
        _rodrigues(x, y, z, t2, a, b, out[n])


@njit(cache=True)
def _rodrigues(x, y, z, t2, a, b, out):
    """``out = I + a K + b K^2`` for ``K = skew((x, y, z))`` (``K^2 = w w^T - t2 I``)."""
    out[0, 0] = 1.0 + b * (x * x - t2)
    out[1, 1] = 1.0 + b * (y * y - t2)
    out[2, 2] = 1.0 + b * (z * z - t2)
    out[0, 1] = -a * z + b * x * y
    out[1, 0] = a * z + b * x * y
    out[0, 2] = a * y + b * x * z
    out[2, 0] = -a * y + b * x * z
    out[1, 2] = -a * x + b * y * z
    out[2, 1] = a * x + b * y * z


SO3_LOG_QUATERNION_COS = -0.9
"""Below this cosine of the angle (about 154 deg) :func:`so3_log` goes
through the quaternion: near a half turn the skew part it reads the axis
from vanishes."""


def so3_log(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrix -> (..., 3) rotation vector [rad], angle in [0, pi].

    From the skew part ``R - R^T`` (``2 sin(theta) u``) and the trace
    (``1 + 2 cos(theta)``); near a half turn (cosine below
    :data:`SO3_LOG_QUATERNION_COS`) through the quaternion
    (:func:`matrix_to_quat`), since the skew part it reads the axis from vanishes.
    """
    R = np.asarray(R, dtype=float)
    out = np.empty(R.shape[:-2] + (3,))
    _so3_log_kernel(_rows(R, 3, 3), out.reshape(-1, 3), SO3_LOG_QUATERNION_COS)
    return out


@njit(cache=True)
def _so3_log_kernel(R, out, quaternion_cos):
    q = np.empty(4)
    for n in range(R.shape[0]):
        v0, v1, v2 = R[n, 2, 1] - R[n, 1, 2], R[n, 0, 2] - R[n, 2, 0], R[n, 1, 0] - R[n, 0, 1]
        c = 0.5 * (R[n, 0, 0] + R[n, 1, 1] + R[n, 2, 2] - 1.0)
        if c < quaternion_cos:
            _quat_of(R[n], q)
            w = min(max(q[0], -1.0), 1.0)  # q[0] >= 0
            s = math.sqrt(q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
            scale = (2.0 / (w if w != 0.0 else 1.0)) if s < 1e-12 else 2.0 * math.atan2(s, w) / s
            out[n, 0], out[n, 1], out[n, 2] = q[1] * scale, q[2] * scale, q[3] * scale
            continue
        s = 0.5 * math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
        theta = math.atan2(s, c)
        scale = 0.5 + theta * theta / 12.0 if s < 1e-8 else theta / (2.0 * s)
        out[n, 0], out[n, 1], out[n, 2] = v0 * scale, v1 * scale, v2 * scale


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> geodesic angle [rad] of each rotation, in [0, pi]."""
    return np.linalg.norm(so3_log(R), axis=-1)


def quat_to_matrix(q_wxyz: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternion (w, x, y, z) -> (..., 3, 3) rotation matrix."""
    q = np.asarray(q_wxyz, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrix -> (..., 4) unit quaternion (w, x, y, z), w >= 0
    (Shepperd's method: from the largest of the trace and the diagonal, for stability)."""
    R = np.asarray(R, dtype=float)
    out = np.empty(R.shape[:-2] + (4,))
    _matrix_to_quat_kernel(_rows(R, 3, 3), out.reshape(-1, 4))
    return out


@njit(cache=True)
def _matrix_to_quat_kernel(R, out):
    for n in range(R.shape[0]):
        _quat_of(R[n], out[n])


@njit(cache=True)
def _quat_of(R, q):
    """``q`` (4,) = the unit quaternion (w >= 0) of one (3, 3) rotation ``R``
    (a NaN on the diagonal or trace propagates, as numpy's argmax picks it)."""
    m00, m11, m22 = R[0, 0], R[1, 1], R[2, 2]
    trace = m00 + m11 + m22
    pick, best = 0, trace
    for i, c in enumerate((m00, m11, m22)):
        if math.isnan(best):
            break
        if math.isnan(c) or c > best:
            pick, best = i + 1, c
    r21, r12, r02, r20, r10, r01 = R[2, 1], R[1, 2], R[0, 2], R[2, 0], R[1, 0], R[0, 1]
    if pick == 0:
        s = math.sqrt(max(1.0 + trace, 1e-300)) * 2
        q[0], q[1], q[2], q[3] = 0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s
    elif pick == 1:
        s = math.sqrt(max(1.0 + m00 - m11 - m22, 1e-300)) * 2
        q[0], q[1], q[2], q[3] = (r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s
    elif pick == 2:
        s = math.sqrt(max(1.0 - m00 + m11 - m22, 1e-300)) * 2
        q[0], q[1], q[2], q[3] = (r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s
    else:
        s = math.sqrt(max(1.0 - m00 - m11 + m22, 1e-300)) * 2
        q[0], q[1], q[2], q[3] = (r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s
    sign = -1.0 if q[0] < 0 else 1.0
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    for i in range(4):
        q[i] = sign * q[i] / norm


def check_unit_quaternions(
    q: np.ndarray, what: str, tolerance: float = UNIT_QUATERNION_TOLERANCE
) -> np.ndarray:
    """Validate (..., 4) quaternions read from outside and return them normalised.

    Raises :class:`QuaternionError` naming ``what`` and the first bad index when
    a quaternion has a NaN/inf component or a norm further than ``tolerance``
    from 1.
    """
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (4,):
        raise QuaternionError(f"{what}: quaternions must have 4 components, got shape {q.shape}")
    finite = np.all(np.isfinite(q), axis=-1)
    if not np.all(finite):
        idx = tuple(int(i) for i in np.argwhere(~finite)[0])
        raise QuaternionError(f"{what}: quaternion at index {idx} is not finite: {q[idx]}")
    norm = np.linalg.norm(q, axis=-1)
    bad = np.abs(norm - 1.0) > tolerance
    if np.any(bad):
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise QuaternionError(
            f"{what}: quaternion at index {idx} has norm {norm[idx]:.6f}, "
            f"not 1 within {tolerance:g}"
        )
    return q / norm[..., None]


# --------------------------------------------------------------------------
# construction helpers
# --------------------------------------------------------------------------


def rot_x(angle: np.ndarray | float) -> np.ndarray:
    """Rotation about x by ``angle`` [rad]; vectorised over ``angle``."""
    a = np.asarray(angle, dtype=float)
    return so3_exp(a[..., None] * np.array([1.0, 0.0, 0.0]))


def rot_y(angle: np.ndarray | float) -> np.ndarray:
    """Rotation about y by ``angle`` [rad]; vectorised over ``angle``."""
    a = np.asarray(angle, dtype=float)
    return so3_exp(a[..., None] * np.array([0.0, 1.0, 0.0]))


def rot_z(angle: np.ndarray | float) -> np.ndarray:
    """Rotation about z by ``angle`` [rad]; vectorised over ``angle``. In
    closed form (the IMU factors' heading, several calls per frame)."""
    a = np.asarray(angle, dtype=float)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    out[..., 0, 0], out[..., 0, 1] = c, -s
    out[..., 1, 0], out[..., 1, 1] = s, c
    out[..., 2, 2] = 1.0
    return out


def euler_zxy(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 3) angles (rz, rx, ry) [rad] with R = Rz(rz) Rx(rx) Ry(ry)
    (the BVH writer's ZXY channels and the MOT export's joint angles).

    R[2,1] = sin(rx); R[0,1] = -sin(rz) cos(rx); R[1,1] = cos(rz) cos(rx);
    R[2,0] = -cos(rx) sin(ry); R[2,2] = cos(rx) cos(ry). At |rx| = 90 deg
    (gimbal lock) ry is 0 and rz carries the rest.
    """
    R = np.asarray(R, dtype=float)
    rx = np.arcsin(np.clip(R[..., 2, 1], -1.0, 1.0))
    rz = np.arctan2(-R[..., 0, 1], R[..., 1, 1])
    ry = np.arctan2(-R[..., 2, 0], R[..., 2, 2])
    gimbal = np.abs(R[..., 2, 1]) > 1 - 1e-9
    rz = np.where(gimbal, np.arctan2(R[..., 1, 0], R[..., 0, 0]), rz)
    ry = np.where(gimbal, 0.0, ry)
    return np.stack([rz, rx, ry], axis=-1)


def from_euler_zxy(angles: np.ndarray) -> np.ndarray:
    """(..., 3) (rz, rx, ry) [rad] -> (..., 3, 3) Rz(rz) Rx(rx) Ry(ry); inverts :func:`euler_zxy`."""
    angles = np.asarray(angles, dtype=float)
    return rot_z(angles[..., 0]) @ rot_x(angles[..., 1]) @ rot_y(angles[..., 2])


def minimal_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., 3, 3) smallest rotation taking direction ``a`` onto direction ``b``.

    Antiparallel inputs rotate by pi about an axis perpendicular to ``a``.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis, axis=-1)
    c = np.sum(a * b, axis=-1)
    angle = np.arctan2(s, c)
    # perpendicular fallback for (anti)parallel vectors
    helper = np.where(np.abs(a[..., :1]) < 0.9, np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))
    perp = np.cross(a, helper)
    perp /= np.linalg.norm(perp, axis=-1, keepdims=True)
    unit = np.where((s > 1e-12)[..., None], axis / np.where(s > 1e-12, s, 1.0)[..., None], perp)
    return so3_exp(unit * angle[..., None])


def project_to_rotation(M: np.ndarray) -> np.ndarray:
    """(..., 3, 3) nearest rotation matrix (SVD, det +1) to ``M``."""
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=float))
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.ones(U.shape[:-1])
    D[..., -1] = d
    return (U * D[..., None, :]) @ Vt


def make_pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation and (..., 3) translation -> (..., 4, 4) pose."""
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float)
    shape = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros(shape + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def invert_pose(T: np.ndarray) -> np.ndarray:
    """(..., 4, 4) inverse of rigid transforms."""
    T = np.asarray(T, dtype=float)
    R = T[..., :3, :3]
    Rt = np.swapaxes(R, -1, -2)
    return make_pose(Rt, -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3]))


def so3_right_jacobian(omega: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) right Jacobian: ``Exp(w + d) = Exp(w) Exp(Jr(w) d)`` to first order in d;
    ``Jr = I - (1 - cos t)/t^2 K + (t - sin t)/t^3 K^2``."""
    omega = np.asarray(omega, dtype=float)
    out = np.empty(omega.shape[:-1] + (3, 3))
    _right_jacobian_kernel(_rows(omega, 3), out.reshape(-1, 3, 3), False)
    return out


def so3_right_jacobian_inverse(omega: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) inverse right Jacobian: ``Log(Exp(w) Exp(d)) = w + Jr^-1(w) d``;
    ``Jr^-1 = I + K / 2 + (1/t^2 - (1 + cos t) / (2 t sin t)) K^2``."""
    omega = np.asarray(omega, dtype=float)
    out = np.empty(omega.shape[:-1] + (3, 3))
    _right_jacobian_kernel(_rows(omega, 3), out.reshape(-1, 3, 3), True)
    return out


@njit(cache=True)
def _right_jacobian_kernel(w, out, inverse):
    for n in range(w.shape[0]):
        x, y, z = w[n, 0], w[n, 1], w[n, 2]
        t2 = x * x + y * y + z * z
        theta = math.sqrt(t2)
        small = theta < 1e-6
        if inverse:
            a = 0.5
            b = 1.0 / 12 + t2 / 720 if small else 1 / t2 - (1 + math.cos(theta)) / (2 * theta * math.sin(theta))
        else:
            a = -(0.5 - t2 / 24 if small else (1 - math.cos(theta)) / t2)
            b = 1.0 / 6 - t2 / 120 if small else (theta - math.sin(theta)) / (t2 * theta)
        _rodrigues(x, y, z, t2, a, b, out[n])


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """(N, 6) GTSAM-ordered tangent [omega, v] -> (N, 4, 4) SE(3) exponential
    (the same map as ``gtsam.Pose3.Expmap``), vectorised."""
    w, v = xi[:, 0:3], xi[:, 3:6]
    theta = np.linalg.norm(w, axis=-1)[:, None, None]
    K = skew(w)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    b = np.where(small, 0.5 - theta**2 / 24, (1 - np.cos(safe)) / safe**2)
    c = np.where(small, 1.0 / 6 - theta**2 / 120, (safe - np.sin(safe)) / safe**3)
    V = np.eye(3) + b * K + c * (K @ K)
    return make_pose(so3_exp(w), np.einsum("nij,nj->ni", V, v))
