"""Keypoint detections of one fisheye camera: reprojection [px] and range [m].

::

    frame0 (root + joints) --FK--> p_world_kp (15 joints) ---------------------------+
        |                                                                            |
        +--FK--> neck, head segments --head frame--> T_world_head --T_head_cam--> T_world_cam
                                                                                     |
    lengths -----------------------------------------------------------------------> p_cam_kp
                                                                                     |
        measured (u, v, range, confidence, visible) x 15  <->  project(K, D, p_cam_kp), |p_cam_kp|

One item = the 15 detections of one camera in one frame; the residual has a
fixed size of 15 * 3 = 45 whatever is reported.

**Camera pose from the body.** ``T_world_cam = T_world_head(x) @ T_head_cam``
with ``T_head_cam`` the rig's nominal calibration and the head frame (the
headset's own frame) predicted from the body configuration ``x``:

* origin ``p_world_head = p_world_headjoint + R_world_head @ p_headseg_head_m``
  with ``p_headseg_head_m = (forward, left, up)`` offsets of the profile
  ("the head joint moved 0.09 m forward and 0.07 m up"), shared with
  :class:`~egograph.factors.headset.HeadsetConfig`;
* rotation, ``head_frame="profile"`` (default): the egovip profile's
  definition, which the simulator implements: ``up = R_world_neck d_head``
  (the unit neck-to-head direction; ``d_head`` the body's head-bone
  direction in the neck frame), ``forward`` = the head segment's x axis made
  orthogonal to up, ``left = up x forward``. It is a function of two segment
  rotations (neck and head), not a rigid offset on the head segment:
  whenever the head pitches relative to the neck the two differ;
* rotation, ``head_frame="segment"``: ``R_world_head = R_world_headseg``,
  i.e. ``T_headseg_head = (I, p_headseg_head_m)`` rigid on the head segment,
  the convention of :mod:`egograph.factors.headset`. Against the simulator it
  is off by 4.9 to 14.8 deg and 1 to 3 cm on ``procedural:8`` (6.3 deg at
  the rest pose, where the head bone leans 6.3 deg forward of the neck
  frame's z), i.e. up to 52 px (median 18 px) and 2.5 cm of range on the
  noise-free detections. No constant ``R_headseg_head`` fixes it (the best,
  Ry(6.3 deg), still leaves up to 30 px): the head pitches against the neck.

**Residual** of keypoint k (raw, :func:`keypoint_residual`, [px, px, m])::

    p_cam = R_world_cam^T (p_world_kp - t_world_cam)
    raw_k = [u(p_cam) - u_meas, v(p_cam) - v_meas, |p_cam| - depth_meas]
    e_k   = sqrt(confidence_k) [raw_u / sigma_px, raw_v / sigma_px, raw_r / sigma_depth]
    sigma_depth = max(depth_sigma_rel * depth_meas, depth_sigma_min_m)

``depth`` is the *range* from the camera centre (the recording's
convention), not the optical-axis Z. Each ``e_k`` then goes through the
robust kernel (:func:`~egograph.factors.core.robust_whiten`, per keypoint,
d = 3, threshold in whitened sigmas).

**Unused keypoints** get a zero residual and zero Jacobian rows: not
``visible``, a NaN pixel, a confidence of 0 or below ``min_confidence``, or
a predicted point that is not in front of the camera (``Z <= 0`` or beyond
the model's valid angle, see :func:`egograph.camera.project`). The last one
is decided at each linearisation from the current estimate, so a keypoint
that crosses behind the camera drops out of (or comes back into) the cost
between iterations: the cost is discontinuous there, as with any
behind-camera cull. A NaN depth (or ``use_depth=False``) drops only the
range row.

**Jacobians.** With ``R_world_cam = R_world_head R_head_cam`` and a right
perturbation ``psi`` of the head frame, ``d t_world_cam = d p_world_headjoint
- R_world_head [p_headseg_head + t_head_cam]_x psi`` and::

    d p_cam = R_world_cam^T (d p_world_kp - d t_world_cam) + [p_cam]_x R_head_cam^T psi

``psi`` is the head segment's rotation Jacobian for ``"segment"``; for
``"profile"``, with ``omega_n, omega_h`` the world-frame angular
perturbations of the neck and head segments, ``a`` the head segment's x
axis, ``g = a - (a.u) u`` and ``c = (a.u) / |g|``::

    psi = [f . omega_n,  l . omega_n,  u . omega_h + c f . (omega_n - omega_h)]

(``f, l, u`` the head frame's columns). The pixel rows chain
:func:`egograph.camera.project_jacobian`, the range row ``p_cam^T / |p_cam|``.
Bone lengths move the keypoints and the head joint; the head frame's
rotation does not depend on them (lengths keep the bone directions).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numba import njit

from egograph import camera as cam
from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.model import ANCESTRY, NV, ROOT_TRANSLATION_COLUMNS, BodyModel, joint_columns
from egograph.factors.core import (
    BodyBatch,
    Linearization,
    check_kernel,
    custom_factor,
    measurement_products,
    robust_whiten,
    Tiles,
    row_groups,
    tile_columns,
    tile_dense,
)
from egograph.factors.headset import HEAD_FRAMES, HeadsetConfig, head_frame
from egograph.recording import FisheyeCamera

HEAD = sk.SEGMENT_INDEX["head"]
NUM_KEYPOINTS = len(sk.KEYPOINTS)
RESIDUAL_DIM = 3
"""Rows per keypoint: u, v [px] and range [m]."""


P_HEADSEG_HEAD_M: tuple[float, float, float] = HeadsetConfig.p_headseg_head_m
"""Head-frame origin offsets from the head joint [m], the headset family's default."""



@dataclass(frozen=True)
class KeypointConfig:
    """Keypoint detector noise (what a device's detector spec states) and the head frame.

    Attributes:
        sigma_px: pixel noise [px] per axis at confidence 1.
        depth_sigma_rel: range noise as a share of the measured range.
        depth_sigma_min_m: floor of the range noise [m].
        kernel: robust kernel, "cauchy", "huber" or None (least squares).
        kernel_threshold: kernel width [whitened sigmas] on the norm of a
            keypoint's 3-vector residual.
        use_depth: whether the range row is used.
        min_confidence: detections with a lower confidence are not used
            (a confidence of 0 never is).
        p_headseg_head_m: head-frame origin offsets (forward, left, up) [m]
            from the head joint, along the head frame's axes.
        head_frame: "profile" or "segment" (module docstring).
    """

    sigma_px: float = 3.0
    depth_sigma_rel: float = 0.05
    depth_sigma_min_m: float = 0.02
    kernel: str | None = "cauchy"
    kernel_threshold: float = 2.5
    use_depth: bool = True
    min_confidence: float = 0.0
    p_headseg_head_m: tuple[float, float, float] = P_HEADSEG_HEAD_M
    head_frame: str = "profile"

    def __post_init__(self):
        check_kernel("KeypointConfig", self.kernel, self.kernel_threshold)
        if self.head_frame not in HEAD_FRAMES:
            raise ValueError(f"unknown head frame {self.head_frame!r}; use one of {HEAD_FRAMES}")
        if not (self.sigma_px > 0 and self.depth_sigma_min_m > 0 and self.depth_sigma_rel >= 0):
            raise ValueError("sigma_px and depth_sigma_min_m must be positive, depth_sigma_rel non-negative")


# --------------------------------------------------------------------------
# pure residual and the head frame
# --------------------------------------------------------------------------


def keypoint_residual(
    K: np.ndarray, D: np.ndarray, p_cam_kp: np.ndarray, uv_meas: np.ndarray, range_meas: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Raw reprojection and range residual of camera-frame keypoints.

    Args:
        K: (3, 3) intrinsics [px]; D: (4,) fisheye k1..k4.
        p_cam_kp: (..., 3) predicted keypoints in the camera's optical frame [m].
        uv_meas: (..., 2) detected pixels [px]; range_meas: (...) measured range [m].

    Returns:
        raw: (..., 3) ``[u - u_meas, v - v_meas, |p_cam_kp| - range_meas]`` [px, px, m].
        in_front: (...) bool, where the projection is meaningful.
    """
    uv, in_front = cam.project(K, D, p_cam_kp)
    rng = np.linalg.norm(p_cam_kp, axis=-1)
    return np.concatenate([uv - uv_meas, (rng - range_meas)[..., None]], axis=-1), in_front


# --------------------------------------------------------------------------
# vectorised linearisation
# --------------------------------------------------------------------------


def _robust_weights(s: np.ndarray, kernel: str | None, k: float) -> np.ndarray:
    """w = rho'(s) / s of the kernel (1 for least squares and at s = 0)."""
    if kernel is None:
        return np.ones_like(s)
    if kernel == "cauchy":
        return 1.0 / (1.0 + (s / k) ** 2)
    return np.where(s <= k, 1.0, k / np.where(s > 0, s, 1.0))


def linearize_keypoints(
    batch: BodyBatch,
    frames: np.ndarray,
    pixels: np.ndarray,
    depth: np.ndarray,
    confidence: np.ndarray,
    visible: np.ndarray,
    camera: FisheyeCamera,
    config: KeypointConfig,
) -> Linearization:
    """Keypoint factors of N frames of one camera.

    Args:
        batch: the N frames' configurations.
        frames: (N,) frame indices.
        pixels: (N, 15, 2) detected pixels [px] (NaN = not reported).
        depth: (N, 15) measured range from the camera centre [m] (NaN = none).
        confidence: (N, 15) detector confidence in [0, 1].
        visible: (N, 15) the detector's visible flag.
        camera: the rig's nominal camera (K, D, T_head_cam).
        config: noise, kernel and head frame.

    Returns a Linearization with a (N, 45) residual and roles ``frame0`` and
    ``lengths``; ``raw`` (N, 15, 3) [px, px, m] (NaN in unused rows);
    ``meta["weights"]`` (N, 15) robust weight rho'(s)/s of each keypoint (1
    for least squares, NaN where unused), ``meta["used"]`` (N, 15) bool and
    ``meta["camera"]`` the camera name.
    """
    frames = np.asarray(frames)
    n = batch.num_frames
    pixels = np.asarray(pixels, dtype=float).reshape(n, NUM_KEYPOINTS, 2)
    depth = np.asarray(depth, dtype=float).reshape(n, NUM_KEYPOINTS)
    confidence = np.asarray(confidence, dtype=float).reshape(n, NUM_KEYPOINTS)
    visible = np.asarray(visible, dtype=bool).reshape(n, NUM_KEYPOINTS)

    # camera pose from the body
    hf = head_frame(batch, config.p_headseg_head_m, config.head_frame)
    T_hc = np.asarray(camera.T_head_cam, dtype=float)
    R_hc, t_hc = T_hc[:3, :3], T_hc[:3, 3]
    R_wc = hf.R_world_head @ R_hc
    t_wc = hf.p_world_head + hf.R_world_head @ t_hc
    J_t = hf.J_pos - (hf.R_world_head @ lie.skew(t_hc)) @ hf.J_rot  # (N, 3, 75)
    J_t_len = hf.J_pos_lengths

    # keypoints in the camera
    p_kp, J_kp, J_kp_len = batch.points(sk.KEYPOINT_JOINTS, np.zeros((NUM_KEYPOINTS, 3)))
    R_cw = np.swapaxes(R_wc, -1, -2)
    p_cam = np.einsum("nji,nkj->nki", R_wc, p_kp - t_wc[:, None])

    # measurements, sigmas and the rows in use
    pix_ok = np.all(np.isfinite(pixels), axis=-1)
    depth_ok = np.isfinite(depth) & config.use_depth
    conf_ok = np.isfinite(confidence) & (confidence > 0) & (confidence >= config.min_confidence)
    raw, in_front = keypoint_residual(
        camera.K, camera.D, p_cam, np.where(pix_ok[..., None], pixels, 0.0), np.where(depth_ok, depth, 0.0)
    )
    used = visible & conf_ok & in_front & (pix_ok | depth_ok)
    row_ok = np.stack([pix_ok, pix_ok, depth_ok], axis=-1) & used[..., None]  # (N, 15, 3)
    sigma_depth = np.maximum(config.depth_sigma_rel * np.where(depth_ok, depth, 0.0), config.depth_sigma_min_m)
    sqrt_conf = np.sqrt(np.where(used, confidence, 0.0))
    inv_px = np.full_like(sigma_depth, 1.0 / config.sigma_px)
    scale = np.stack([inv_px, inv_px, 1.0 / sigma_depth], axis=-1) * (sqrt_conf[..., None] * row_ok)  # 0 if unused
    e = np.where(row_ok, raw, 0.0) * scale

    # measurement Jacobian d[u, v, range] / d p_cam, whitened; the robust
    # kernel's (3, 3) factor is applied to it before chaining to the state
    # (M (G J) = (M G) J), which keeps the large (N, 45, 75) products to two
    rng = np.linalg.norm(p_cam, axis=-1, keepdims=True)
    d_range = (p_cam / np.where(rng > 0, rng, 1.0))[..., None, :]
    G = np.concatenate([cam.project_jacobian(camera.K, camera.D, p_cam), d_range], axis=-2) * scale[..., None]
    r, MG = robust_whiten(e, {"p_cam": G}, config.kernel, config.kernel_threshold)
    MG = MG["p_cam"].reshape(n, NUM_KEYPOINTS, RESIDUAL_DIM, 3)
    # d p_cam = R_cw (d p_kp - d t_wc) + [p_cam]_x R_hc^T psi
    A = MG @ R_cw[:, None]  # (N, 15, 3, 3), acts on d p_kp
    B = MG @ lie.skew(p_cam) @ R_hc.T  # acts on psi
    m = NUM_KEYPOINTS * RESIDUAL_DIM
    # each keypoint's tile: the columns of its joint's chain and of the head's
    # (less the root translation, which moves keypoint and camera alike)
    J_kp, J_t, J_rot = np.ascontiguousarray(J_kp), np.ascontiguousarray(J_t), np.ascontiguousarray(hf.J_rot)
    head = np.any(J_t != 0.0, axis=(0, 1)) | np.any(J_rot != 0.0, axis=(0, 1))
    moves = _chain_columns() | head
    moves[:, ROOT_TRANSLATION_COLUMNS] = False
    cols = tile_columns(moves)
    values = np.empty((n, NUM_KEYPOINTS, RESIDUAL_DIM, cols.shape[1]))
    _chain_tiles(np.ascontiguousarray(A), np.ascontiguousarray(B), J_kp, J_t, J_rot, cols, values)
    J_len = measurement_products(A, J_kp_len - J_t_len[:, None]).reshape(n, m, -1)
    groups = row_groups(m, RESIDUAL_DIM)  # one keypoint each: its chain's columns and the head's
    tiles = {"frame0": Tiles(cols, values), "lengths": tile_dense(J_len, groups)}
    s = np.linalg.norm(e, axis=-1)
    weights = np.where(used, _robust_weights(s, config.kernel, config.kernel_threshold), np.nan)
    return Linearization.tiled(
        "keypoints",
        frames[:, None],
        r,
        tiles,
        groups,
        raw=np.where(row_ok, raw, np.nan),
        meta={"weights": weights, "used": used, "camera": camera.name},
    )


@lru_cache(maxsize=1)
def _chain_columns() -> np.ndarray:
    """(15, 75) bool: the rotation columns that move each keypoint's joint
    (its strict ancestors'; a joint's own rotation leaves its origin)."""
    used = np.zeros((NUM_KEYPOINTS, NV), dtype=bool)
    for g, s in enumerate(sk.KEYPOINT_JOINTS):
        for j in np.flatnonzero(ANCESTRY[s]):
            if j != s:
                used[g, joint_columns(int(j))] = True
    used.flags.writeable = False
    return used


@njit(cache=True)
def _chain_tiles(A, B, J_kp, J_t, J_rot, cols, out):
    """``out[n, g, k, i] = (A (J_kp[g] - J_t) + B J_rot)[n, k, cols[g, i]]``
    (0 in padding columns): the whitened rows of keypoint g over its tile's
    columns, without the dense (N, 45, 75) product."""
    N, K = A.shape[0], A.shape[1]
    w = cols.shape[1]
    for n in range(N):
        for g in range(K):
            for i in range(w):
                c = cols[g, i]
                if c < 0:
                    for k in range(3):
                        out[n, g, k, i] = 0.0
                    continue
                d0, d1, d2 = J_kp[n, g, 0, c] - J_t[n, 0, c], J_kp[n, g, 1, c] - J_t[n, 1, c], J_kp[n, g, 2, c] - J_t[n, 2, c]
                r0, r1, r2 = J_rot[n, 0, c], J_rot[n, 1, c], J_rot[n, 2, c]
                for k in range(3):
                    out[n, g, k, i] = (A[n, g, k, 0] * d0 + A[n, g, k, 1] * d1 + A[n, g, k, 2] * d2
                                       + B[n, g, k, 0] * r0 + B[n, g, k, 1] * r1 + B[n, g, k, 2] * r2)  # fmt: skip


def make_keypoint_factor(
    t: int,
    pixels: np.ndarray,
    depth: np.ndarray,
    confidence: np.ndarray,
    visible: np.ndarray,
    camera: FisheyeCamera,
    body: BodyModel,
    config: KeypointConfig,
):
    """Nonlinear keypoint factor of camera ``camera`` in frame ``t`` (keys:
    frame t, bone lengths); ``pixels`` (15, 2), ``depth``, ``confidence``,
    ``visible`` (15,) as in :func:`linearize_keypoints`."""
    meas = (
        np.asarray(pixels, dtype=float).reshape(1, NUM_KEYPOINTS, 2).copy(),
        np.asarray(depth, dtype=float).reshape(1, NUM_KEYPOINTS).copy(),
        np.asarray(confidence, dtype=float).reshape(1, NUM_KEYPOINTS).copy(),
        np.asarray(visible, dtype=bool).reshape(1, NUM_KEYPOINTS).copy(),
    )

    def one(batches, lengths, calib):
        return linearize_keypoints(batches["frame0"], np.array([t]), *meas, camera, config)

    return custom_factor(one, body, (t,), NUM_KEYPOINTS * RESIDUAL_DIM, uses_lengths=True)
