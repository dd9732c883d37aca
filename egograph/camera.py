"""OpenCV fisheye camera model (equidistant + k1..k4), vectorised.

::

    p_cam = (X, Y, Z)        OpenCV optical frame: x right, y down, z along the axis
    r     = sqrt(X^2 + Y^2)
    theta = atan2(r, Z)                                   angle from the axis [rad]
    theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)
    (x', y') = theta_d / r * (X, Y)                       distorted normalised point
    u = fx x' + s y' + cx,   v = fy y' + cy               pixels; s = K[0, 1] (skew)

This is ``cv2.fisheye.projectPoints`` with ``rvec = tvec = 0`` and
``alpha = K[0, 1] / K[0, 0]``, written so that it broadcasts over any leading
shape and has an analytic Jacobian (the estimator's reprojection factor).
OpenCV computes ``theta = atan(r / Z)``, which is only meaningful for
``Z > 0``; :func:`project` uses ``atan2`` so that it stays finite and
continuous behind the camera (useful inside an optimiser) but flags such
points: a point is *in front* when ``Z > 0`` and ``theta`` is below the
model's valid angle (:func:`max_valid_angle`, where ``theta_d`` stops
increasing; pi/2 for D = 0).

:func:`project_opencv` is the same model through OpenCV itself; the simulator
uses it so that simulator and estimator do not share projection code.

Units: p_cam [m] (any unit, the model is scale-free), pixels [px], angles [rad].
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from numba import njit

__all__ = [
    "intrinsic_matrix",
    "max_valid_angle",
    "project",
    "project_jacobian",
    "project_opencv",
    "unproject",
]

_SMALL_RATIO = 1e-4
"""Below this r / Z the distortion scale uses its series about the axis."""

_NEWTON_ITERATIONS = 40


def intrinsic_matrix(fx: float, fy: float, cx: float, cy: float, skew: float = 0.0) -> np.ndarray:
    """(3, 3) intrinsic matrix [px] ``[[fx, skew, cx], [0, fy, cy], [0, 0, 1]]``."""
    return np.array([[fx, skew, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=float)


def _check(K: np.ndarray, D: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    K = np.asarray(K, dtype=float)
    D = np.asarray(D, dtype=float).reshape(-1)
    if K.shape != (3, 3):
        raise ValueError(f"K must be a (3, 3) intrinsic matrix, got shape {K.shape}")
    if D.shape != (4,):
        raise ValueError(f"D must hold the 4 fisheye coefficients k1..k4, got {D.size}")
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ValueError(f"focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}")
    return K, D


def _theta_d(theta: np.ndarray, D: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distorted angle theta_d(theta) and its derivative d theta_d / d theta."""
    t2 = theta * theta
    k1, k2, k3, k4 = D
    poly = 1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))
    dpoly = 1.0 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
    return theta * poly, dpoly


def max_valid_angle(D: np.ndarray) -> float:
    """Largest angle from the optical axis [rad] the model maps one-to-one:
    the first zero of d theta_d / d theta in (0, pi/2], else pi/2."""
    D = np.asarray(D, dtype=float).reshape(-1)
    if D.shape != (4,):
        raise ValueError(f"D must hold the 4 fisheye coefficients k1..k4, got {D.size}")
    return _max_valid_angle(tuple(D.tolist()))


@lru_cache(maxsize=64)
def _max_valid_angle(D: tuple[float, float, float, float]) -> float:
    """:func:`max_valid_angle` of one camera's coefficients, kept: every projection asks for it."""
    k1, k2, k3, k4 = D
    # d theta_d / d theta as a polynomial in u = theta^2, highest power first
    roots = np.roots(np.trim_zeros([9 * k4, 7 * k3, 5 * k2, 3 * k1, 1.0], "f"))
    u = roots[(np.abs(roots.imag) < 1e-12) & (roots.real > 0)].real
    limit = np.pi / 2
    return float(min([limit, *np.sqrt(u)]))


def _distorted(p_cam: np.ndarray, D: np.ndarray):
    """Intermediate quantities shared by projection and its Jacobian, each
    (...): X, Y, Z, theta, ``s = theta_d / r`` and ``g = (ds/dr) / r`` (their
    series near the axis) and ``ds/dZ``."""
    shape = p_cam.shape[:-1]
    out = np.empty((7,) + shape)
    _distorted_kernel(np.ascontiguousarray(p_cam, dtype=float).reshape(-1, 3), D, out.reshape(7, -1), _SMALL_RATIO)
    return tuple(out)


@njit(cache=True)
def _distorted_kernel(p, D, out, small_ratio):
    """:func:`_distorted` point by point (out: (7, N)); compiled because the
    stream projects one frame's 15 keypoints per call, where numpy's
    per-operation overhead was the cost."""
    k1, k2, k3, k4 = D[0], D[1], D[2], D[3]
    for n in range(p.shape[0]):
        X, Y, Z = p[n, 0], p[n, 1], p[n, 2]
        r = math.hypot(X, Y)
        rho2 = r * r + Z * Z
        theta = math.atan2(r, Z)
        t2 = theta * theta
        theta_d = theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
        dtheta_d = 1.0 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
        Z_safe = Z if Z > 0 else 1.0
        rho2_safe = rho2 if rho2 > 0 else 1.0
        if r < small_ratio * abs(Z):
            q = r / Z_safe
            s = (1.0 + (k1 - 1.0 / 3.0) * q * q) / Z_safe
            g = 2.0 * (k1 - 1.0 / 3.0) / Z_safe**3
        else:
            r_safe = 1.0 if r == 0 else r
            s = theta_d / r_safe
            g = (dtheta_d * Z * r / rho2_safe - theta_d) / r_safe**3
        out[0, n], out[1, n], out[2, n], out[3, n] = X, Y, Z, theta
        out[4, n], out[5, n], out[6, n] = s, g, -dtheta_d / rho2_safe


def _in_front(Z: np.ndarray, theta: np.ndarray, D: np.ndarray) -> np.ndarray:
    return (Z > 0) & (theta < max_valid_angle(D))


def _to_pixels(K: np.ndarray, xd: np.ndarray, yd: np.ndarray) -> np.ndarray:
    u = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
    v = K[1, 1] * yd + K[1, 2]
    return np.stack([u, v], axis=-1)


def project(K: np.ndarray, D: np.ndarray, p_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project camera-frame points to pixels.

    Args:
        K: (3, 3) intrinsics [px]; D: (4,) k1..k4.
        p_cam: (..., 3) points in the camera's optical frame.

    Returns:
        uv: (..., 2) pixels [px]; finite everywhere and continuous behind the
            camera (not meaningful there: check ``in_front``).
        in_front: (...) bool, Z > 0 and within :func:`max_valid_angle`.
    """
    K, D = _check(K, D)
    p_cam = np.asarray(p_cam, dtype=float)
    X, Y, Z, theta, s, _, _ = _distorted(p_cam, D)
    return _to_pixels(K, s * X, s * Y), _in_front(Z, theta, D)


def project_jacobian(K: np.ndarray, D: np.ndarray, p_cam: np.ndarray) -> np.ndarray:
    """(..., 2, 3) analytic Jacobian d uv / d p_cam [px per unit of p_cam] of
    :func:`project`; valid where the point is in front."""
    K, D = _check(K, D)
    p_cam = np.asarray(p_cam, dtype=float)
    X, Y, _, _, s, g, ds_dZ = _distorted(p_cam, D)
    J = np.empty(p_cam.shape[:-1] + (2, 3))
    J[..., 0, 0] = s + g * X * X
    J[..., 0, 1] = g * X * Y
    J[..., 0, 2] = X * ds_dZ
    J[..., 1, 0] = g * X * Y
    J[..., 1, 1] = s + g * Y * Y
    J[..., 1, 2] = Y * ds_dZ
    A = np.array([[K[0, 0], K[0, 1]], [0.0, K[1, 1]]])
    return A @ J


def project_opencv(K: np.ndarray, D: np.ndarray, p_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`project` through ``cv2.fisheye.projectPoints``, all points in one call.

    Returns:
        uv: (..., 2) pixels [px], NaN where the point is not in front.
        in_front: (...) bool, as in :func:`project`.
    """
    import cv2

    K, D = _check(K, D)
    p_cam = np.asarray(p_cam, dtype=float)
    shape = p_cam.shape[:-1]
    p = p_cam.reshape(-1, 3)
    theta = np.arctan2(np.hypot(p[:, 0], p[:, 1]), p[:, 2])
    front = _in_front(p[:, 2], theta, D)
    uv = np.full((p.shape[0], 2), np.nan)
    if front.any():
        pts = np.ascontiguousarray(p[front].reshape(-1, 1, 3))
        zero = np.zeros(3)
        img, _ = cv2.fisheye.projectPoints(pts, zero, zero, K, D, alpha=K[0, 1] / K[0, 0])
        uv[front] = img.reshape(-1, 2)
    return uv.reshape(shape + (2,)), front.reshape(shape)


def _state_repeats(state: tuple[np.ndarray, ...], previous: tuple[np.ndarray, ...]) -> bool:
    """Whether an iteration's arrays equal the previous iteration's, bit for bit (NaN equal to NaN)."""
    return all(np.array_equal(a, b, equal_nan=True) for a, b in zip(state, previous, strict=True))


def unproject(K: np.ndarray, D: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(..., 2) pixels -> (..., 3) unit rays in the camera's optical frame.

    Inverts the distortion by Newton's method on theta. Pixels beyond the
    image of :func:`max_valid_angle` have no ray and give NaN. The iteration
    stops early once its whole state (theta and the bracket) repeats: from
    there every further iteration would repeat it, so the rays are those of
    all ``_NEWTON_ITERATIONS`` to the bit (a few iterations instead of 40:
    the stream unprojects each frame's detections for the learned prior).
    """
    K, D = _check(K, D)
    uv = np.asarray(uv, dtype=float)
    yd = (uv[..., 1] - K[1, 2]) / K[1, 1]
    xd = (uv[..., 0] - K[0, 2] - K[0, 1] * yd) / K[0, 0]
    rd = np.hypot(xd, yd)
    theta_max = max_valid_angle(D)
    rd_max, _ = _theta_d(np.array(theta_max), D)
    # safeguarded Newton: theta_d is increasing on [0, theta_max], so keep a
    # bracket and bisect whenever a Newton step would leave it
    lo = np.zeros_like(rd)
    hi = np.full_like(rd, theta_max)
    theta = np.minimum(rd, theta_max)
    for _ in range(_NEWTON_ITERATIONS):
        f, df = _theta_d(theta, D)
        f = f - rd
        lo_next = np.where(f < 0, theta, lo)
        hi_next = np.where(f > 0, theta, hi)
        step = theta - f / np.where(df > 1e-12, df, 1e-12)
        theta_next = np.where((step > lo_next) & (step < hi_next), step, 0.5 * (lo_next + hi_next))
        repeated = _state_repeats((theta_next, lo_next, hi_next), (theta, lo, hi))
        theta, lo, hi = theta_next, lo_next, hi_next
        if repeated:
            break
    on_axis = rd < 1e-15
    scale = np.where(on_axis, 0.0, np.sin(theta) / np.where(on_axis, 1.0, rd))
    rays = np.stack([xd * scale, yd * scale, np.cos(theta)], axis=-1)
    return np.where((rd <= rd_max * (1 + 1e-12))[..., None], rays, np.nan)
