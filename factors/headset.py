"""Headset pose (VSLAM) on the head frame.

::

    frame0 (root + joints) --FK--> neck, head segments --head frame--> T_world_head  <->  measured T_world_head

Residual (6): ``[Log(R_meas^T R_est) / sigma_rot ; (p_est - p_meas) / sigma_t]``
[rad, m before whitening], with ``R_est, p_est`` the head frame (the
headset's own frame) predicted from the body by :func:`head_frame`: by the
egovip profile's definition (default) the frame's up is the neck-to-head
bone direction, forward the head segment's x axis made orthogonal to up,
and its origin ``p_headseg_head_m`` = 0.09 m forward and 0.07 m up of the
head joint along those axes. The keypoint factors place the cameras on the
same head frame.

Clock. The headset's stamps are true (camera) time plus its clock offset
``delta`` [s], so the pose it tracked at a frame's instant ``t`` is the one
stamped ``t + delta``; to first order from the pose stamped ``t``,

    R_meas(delta) = R_meas Exp(omega delta),   p_meas(delta) = p_meas + v delta,

``omega`` the measured head's body-frame rate [rad/s] and ``v`` its world
velocity [m/s] (differences of the headset's own neighbouring poses,
:func:`egograph.solvers.problem.headset_rates`); within ``|a| delta^2 / 2``
(0.1 mm for 5 ms at 10 m/s^2). Why: a headset 5 ms off the cameras puts
the whole body 7 mm behind a head moving at walking pace. Offline only: the
stream takes the clocks as one (estimated causally the offset takes up the
newest frame's lag, about -17 ms whatever the truth; docs/decisions.md "The
stream's headset clock").

Jacobians on ``delta`` (role ``headset_clock``): rotation, with ``E =
R_meas(delta)^T R_est`` and ``e = Log(E)``, ``Exp(-omega d) E = E Exp(-E^T
omega d)``, so ``de/d delta = -Jr^-1(e) E^T omega``; position ``-v``; both
divided by their sigmas.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.factors.core import BodyBatch, Linearization, custom_factor, robust_whiten

HEAD = sk.SEGMENT_INDEX["head"]
NECK = sk.PARENTS[HEAD]
HEAD_FRAMES = ("profile", "segment")
"""How the head frame sits on the body: the profile's definition (up along
the neck-to-head bone, forward from the head segment) or rigid on the head
segment."""
_PARALLEL_TOLERANCE = 1e-9


@dataclass(frozen=True)
class HeadsetConfig:
    """Noise of the headset tracker and where it sits on the head.

    Attributes:
        sigma_t_m: position noise [m] per axis.
        sigma_rot_rad: orientation noise [rad].
        p_headseg_head_m: headset origin from the head joint, (forward, left, up) [m].
        head_frame: how the head frame sits on the body (:data:`HEAD_FRAMES`).
        estimate_clock_offset: estimate the headset's clock offset against
            the cameras offline (module docstring); False takes the clocks
            as one.
        sigma_clock_offset_s: spread [s] of that offset's prior about 0.
    """

    sigma_t_m: float = 0.01
    sigma_rot_rad: float = np.deg2rad(1.0)
    p_headseg_head_m: tuple[float, float, float] = (0.09, 0.0, 0.07)
    head_frame: str = "profile"
    estimate_clock_offset: bool = True
    sigma_clock_offset_s: float = 0.05

    def __post_init__(self) -> None:
        if not (self.sigma_t_m > 0 and self.sigma_rot_rad > 0 and self.sigma_clock_offset_s > 0):
            raise ValueError("HeadsetConfig sigmas must be > 0")


def headset_residual(
    R_world_head_est: np.ndarray, p_world_head_est: np.ndarray, R_world_head_meas: np.ndarray, p_world_head_meas: np.ndarray
) -> np.ndarray:
    """(N, 6) raw residual [rad, m]: rotation error Log(R_meas^T R_est) and position error."""
    rot = lie.so3_log(np.swapaxes(R_world_head_meas, -1, -2) @ R_world_head_est)
    return np.concatenate([rot, p_world_head_est - p_world_head_meas], axis=-1)


@dataclass(frozen=True)
class HeadFrame:
    """Predicted head frame of N configurations and its Jacobians.

    Attributes:
        R_world_head: (N, 3, 3); p_world_head: (N, 3) [m].
        J_rot: (N, 3, 75) right tangent of ``R_world_head`` w.r.t. the configuration.
        J_pos: (N, 3, 75) of ``p_world_head`` [m per tangent unit].
        J_pos_lengths: (N, 3, 23) of ``p_world_head`` w.r.t. the bone lengths.
    """

    R_world_head: np.ndarray
    p_world_head: np.ndarray
    J_rot: np.ndarray
    J_pos: np.ndarray
    J_pos_lengths: np.ndarray


def head_frame(batch: BodyBatch, p_headseg_head_m=None, mode: str = "profile") -> HeadFrame:
    """The head frame predicted from ``batch`` (module docstring), with
    Jacobians; once per batch (:meth:`BodyBatch.memo`: the headset and every
    camera's keypoints share it)."""
    if mode not in HEAD_FRAMES:
        raise ValueError(f"unknown head frame {mode!r}; use one of {HEAD_FRAMES}")
    off = np.asarray(HeadsetConfig.p_headseg_head_m if p_headseg_head_m is None else p_headseg_head_m, dtype=float)
    return batch.memo(("head_frame", mode, off.tobytes()), lambda: _head_frame(batch, off, mode))


def _head_frame(batch: BodyBatch, off: np.ndarray, mode: str) -> HeadFrame:
    kin, body = batch.kin, batch.body
    J_joint = body.point_jacobians(kin, np.array([HEAD]))[:, 0]
    J_joint_len = body.length_jacobians(kin, np.array([HEAD]))[:, 0]
    if mode == "segment":
        R = kin.R_world_seg[:, HEAD]
        J_rot = body.rotation_jacobians(kin, np.array([HEAD]))[:, 0]
    else:
        R_n, R_h = kin.R_world_seg[:, NECK], kin.R_world_seg[:, HEAD]
        u = R_n @ body.bone_directions[HEAD - 1]
        a = R_h[:, :, 0]
        au = np.sum(a * u, axis=-1, keepdims=True)
        g = a - au * u
        g_norm = np.linalg.norm(g, axis=-1, keepdims=True)
        if np.any(g_norm < _PARALLEL_TOLERANCE):
            bad = int(np.argmax(g_norm[:, 0] < _PARALLEL_TOLERANCE))
            raise ValueError(f"item {bad}: the head segment's forward axis is parallel to neck->head")
        f = g / g_norm
        left = lie.cross(u, f)
        R = np.stack([f, left, u], axis=-1)
        c = au / g_norm  # (N, 1)
        Jr = body.rotation_jacobians(kin, np.array([NECK, HEAD]))
        W_n = R_n @ Jr[:, 0]  # world angular perturbation of the neck segment (N, 3, 75)
        W_h = R_h @ Jr[:, 1]
        fW_n = np.einsum("ni,nik->nk", f, W_n)
        fW_h = np.einsum("ni,nik->nk", f, W_h)
        J_rot = np.stack(
            [fW_n, np.einsum("ni,nik->nk", left, W_n), np.einsum("ni,nik->nk", u, W_h) + c * (fW_n - fW_h)], axis=1
        )
    p = kin.p_world_joint[:, HEAD] + R @ off
    J_pos = J_joint - (R @ lie.skew(off)) @ J_rot
    return HeadFrame(R, p, J_rot, J_pos, J_joint_len)


def linearize_headset(
    batch: BodyBatch,
    frames: np.ndarray,
    T_world_head_meas: np.ndarray,
    config: HeadsetConfig,
    rates: np.ndarray | None = None,
    clock_offset_s: float = 0.0,
) -> Linearization:
    """Headset factors of N frames: ``batch`` holds those frames' configurations,
    ``T_world_head_meas`` (N, 4, 4) the measured head poses; with ``rates``
    (N, 6) [omega (rad/s, body frame), v (m/s, world)] the measurements are
    carried to the frames' instants at the headset's ``clock_offset_s`` [s]
    and the role ``headset_clock`` is its Jacobian (module docstring)."""
    hf = head_frame(batch, config.p_headseg_head_m, config.head_frame)
    R_meas, p_meas = T_world_head_meas[:, :3, :3], T_world_head_meas[:, :3, 3]
    if rates is not None:
        omega, v = rates[:, :3], rates[:, 3:]
        R_meas = R_meas @ lie.so3_exp(omega * clock_offset_s)
        p_meas = p_meas + v * clock_offset_s
    raw = headset_residual(hf.R_world_head, hf.p_world_head, R_meas, p_meas)
    Jr_inv = lie.so3_right_jacobian_inverse(raw[:, 0:3])
    J_rot = Jr_inv @ hf.J_rot
    sig = np.array([config.sigma_rot_rad] * 3 + [config.sigma_t_m] * 3)
    e = (raw / sig)[:, None, :]
    J_cfg = np.concatenate([J_rot, hf.J_pos], axis=1) / sig[None, :, None]
    J_len = np.concatenate([np.zeros((len(frames), 3, sk.NUM_BONES)), hf.J_pos_lengths], axis=1) / sig[None, :, None]
    jacobians = {"frame0": J_cfg[:, None], "lengths": J_len[:, None]}
    if rates is not None:
        E = np.swapaxes(R_meas, -1, -2) @ hf.R_world_head
        d_rot = -np.einsum("nij,nkj,nk->ni", Jr_inv, E, omega)  # -Jr^-1(e) E^T omega
        jacobians["headset_clock"] = (np.concatenate([d_rot, -v], axis=1) / sig[None, :])[:, None, :, None]
    r, J = robust_whiten(e, jacobians, None, 0.0)
    return Linearization.dense("headset", np.asarray(frames)[:, None], r, J, raw=raw)


def linearize_headset_clock_prior(clock_offset_s: float, config: HeadsetConfig) -> Linearization:
    """The headset clock offset's prior (1): ``delta / sigma_clock_offset_s``,
    role ``headset_clock`` only (one item, no frames)."""
    sigma = config.sigma_clock_offset_s
    return Linearization.dense(
        "headset_clock_prior", np.zeros((1, 0), dtype=np.int64), np.array([[clock_offset_s / sigma]]),
        {"headset_clock": np.full((1, 1, 1), 1.0 / sigma)}, raw=np.array([[clock_offset_s]]),
    )


def make_headset_factor(t: int, T_world_head_meas: np.ndarray, body: BodyModel, config: HeadsetConfig, rates: np.ndarray | None = None):
    """Nonlinear headset factor of frame ``t`` (keys: frame t, bone lengths,
    and the headset's clock offset where ``rates`` (6,) are given)."""
    T_meas = np.asarray(T_world_head_meas, dtype=float)[None]
    r = None if rates is None else np.asarray(rates, dtype=float).reshape(1, 6)

    def one(batches, lengths, calib):
        offset = 0.0 if calib is None else calib.headset_clock_offset_s
        return linearize_headset(batches["frame0"], np.array([t]), T_meas, config, r, offset)

    return custom_factor(one, body, (t,), 6, uses_lengths=True, uses_headset_clock=rates is not None)


def make_headset_clock_prior_factor(config: HeadsetConfig):
    """Nonlinear prior factor of the headset's clock offset (key: that offset)."""

    def one(batches, lengths, calib):
        return linearize_headset_clock_prior(calib.headset_clock_offset_s, config)

    return custom_factor(one, BodyModel.template(), (), 1, uses_headset_clock=True)
