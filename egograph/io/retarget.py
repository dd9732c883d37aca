"""Retargeting real skeletons onto egograph's body model.

Given a :class:`~egograph.motion.Motion` of any known skeleton family, this
module produces, per frame:

* the 24 egograph joint positions (and so the 15 canonical keypoints),
* canonical segment rotations ``R_world_seg`` in the body model's
  segment-frame convention,
* a skeleton-exact :class:`~egograph.body.model.BodyModel` (rest offsets and
  bone lengths of this skeleton) with its configuration, which reproduces the
  joint positions to rounding error when the source skeleton is rigid,

and :func:`fit_configuration` fits any body model (for instance the
template, which the estimator uses) to target joint positions by
Levenberg-Marquardt least squares.

**Segment-frame convention.** egograph's segment frames are aligned with the
world in the rest pose (upright, facing +x, arms hanging). A mocap joint's
local axes follow its own rest conventions, so each segment gets a constant
correction ``C_seg``: ``R_world_seg(t) = R_world_srcjoint(t) @ C_seg``. The
correction is fixed at a reference frame ``t0`` (the first frame) where the
segment frame is the body's heading frame (forward = the mean horizontal
ankle-to-toe direction, up = world z) turned by the smallest rotation that
takes the segment's rest direction onto its actual direction. Segments
without a long axis (head, toes, fingers) keep their parent's correction.
Twist about a bone is therefore measured from the pose at ``t0``. egograph's
own skeleton (family "egograph") already carries its segment frames and
keeps them (``C_seg = I``); a family whose rig has a known axis convention
(:attr:`~egograph.io.skeletons.SkeletonFamily.segment_axes`) uses that
constant correction instead, so that the twist about a bone means the same
in every clip of that family.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.model import NV, BodyModel, Kinematics, joint_columns
from egograph.io.skeletons import SkeletonFamily, family_by_name
from egograph.motion import Motion

log = logging.getLogger(__name__)

RIGIDITY_WARN_M = 0.002
"""Log a warning when a source bone changes length by more than this [m]."""


@dataclass(frozen=True)
class Retargeted:
    """A motion expressed on egograph's body.

    Attributes:
        name: clip name.
        family: source skeleton family.
        stamps_ns: (T,) int64 frame stamps.
        p_world_joint: (T, 24, 3) egograph joint positions [m], world.
        R_world_seg: (T, 24, 3, 3) canonical segment rotations, world.
        body: skeleton-exact body model (offsets fitted to this skeleton).
        T_world_pelvis: (T, 4, 4) root pose of ``body``.
        R_local: (T, 23, 3, 3) joint rotations of ``body``.
        rigidity_m: largest deviation [m] of a bone offset from its mean
            over the clip (0 for a rigid source skeleton).
    """

    name: str
    family: str
    stamps_ns: np.ndarray
    p_world_joint: np.ndarray
    R_world_seg: np.ndarray
    body: BodyModel
    T_world_pelvis: np.ndarray
    R_local: np.ndarray
    rigidity_m: float

    @property
    def keypoints(self) -> np.ndarray:
        """(T, 15, 3) canonical keypoints [m]."""
        return self.p_world_joint[:, sk.KEYPOINT_JOINTS]

    @property
    def num_frames(self) -> int:
        return int(self.p_world_joint.shape[0])


def _next_mapped_on_chain(j: int, mapped: set[int]) -> tuple[int, float] | None:
    """The first mapped joint down ``j``'s primary chain, and the template
    fraction of the chain length at which ``j`` lies between its parent and it."""
    template = sk.template_offsets()
    lengths = np.linalg.norm(template, axis=-1)
    before = lengths[j]
    k, after = j, 0.0
    while k in sk.PRIMARY_CHILD:
        k_next = sk.PRIMARY_CHILD[k]
        after += lengths[k_next]
        if k_next in mapped:
            return k_next, before / (before + after)
        k = k_next
    return None


def _heading_frame(p: np.ndarray) -> np.ndarray:
    """(3, 3) body heading frame [forward, left, up] from one frame's joints."""
    J = sk.JOINT_INDEX
    toe = (p[J["l_foot"]] - p[J["l_ankle"]]) + (p[J["r_foot"]] - p[J["r_ankle"]])
    forward = np.array([toe[0], toe[1], 0.0])
    if np.linalg.norm(forward) < 0.02:  # feet give no heading: use the hips
        left = p[J["l_hip"]] - p[J["r_hip"]]
        forward = np.cross(left, [0.0, 0.0, 1.0])
        forward[2] = 0.0
    forward /= np.linalg.norm(forward)
    up = np.array([0.0, 0.0, 1.0])
    return np.column_stack([forward, np.cross(up, forward), up])


def retarget(motion: Motion, family: SkeletonFamily | None = None, *, reference_frame: int = 0) -> Retargeted:
    """Express ``motion`` on egograph's body (see the module docstring)."""
    family = family or family_by_name(motion.family)
    T = motion.num_frames
    src = {sk.JOINT_INDEX[j]: motion.index(name) for j, name in family.joint_map.items()}
    missing = [n for n in ("pelvis", "l_hip", "r_hip", "l_ankle", "r_ankle", "l_foot", "r_foot") if sk.JOINT_INDEX[n] not in src]
    if missing:
        raise ValueError(f"{family.name} map lacks joints retargeting needs: {missing}")
    mapped = set(src)
    template = sk.template_offsets()
    t0 = reference_frame

    # source joint whose rotation each egograph segment follows
    follow = np.empty(sk.NUM_JOINTS, dtype=int)
    for j in range(sk.NUM_JOINTS):
        follow[j] = src[j] if j in src else follow[sk.PARENTS[j]]

    # 1. positions of interior joints (mapped, or interpolated along a chain)
    P = np.full((T, sk.NUM_JOINTS, 3), np.nan)
    ends: list[int] = []
    for j in range(sk.NUM_JOINTS):
        if j in src:
            P[:, j] = motion.p_world_joint[:, src[j]]
    for j in range(sk.NUM_JOINTS):
        if j in src:
            continue
        chain = _next_mapped_on_chain(j, mapped)
        if chain is None:
            ends.append(j)
        else:
            k, f = chain
            P[:, j] = (1 - f) * P[:, sk.PARENTS[j]] + f * P[:, k]

    # 2. canonical segment frames, parents first; unmapped ends ride rigidly
    scale = _height_scale(P[t0])
    H = _heading_frame(P[t0])
    R_src = motion.R_world_joint[:, follow]  # (T, 24, 3, 3)
    C = np.empty((sk.NUM_JOINTS, 3, 3))
    for j in range(sk.NUM_JOINTS):
        par = sk.PARENTS[j]
        if j in ends:
            P[:, j] = P[:, par] + np.einsum("tij,j->ti", R_src[:, par] @ C[par], template[j] * scale)
        fixed = family.axes_matrix(sk.SEGMENTS[j]) if j in src else None
        if family.canonical_frames:
            C[j] = np.eye(3)
        elif fixed is not None:
            C[j] = fixed
        else:
            C[j] = R_src[t0, j].T @ _reference_frame(j, P[t0], R_src[t0], C, H, ends, template)
    R_seg = R_src @ C

    # 3. skeleton-exact offsets and configuration
    par_idx = np.array(sk.PARENTS[1:])
    rel = np.einsum("tbji,tbj->tbi", R_seg[:, par_idx], P[:, 1:] - P[:, par_idx])  # (T, 23, 3)
    mean_off = rel.mean(axis=0)
    rigidity = float(np.max(np.linalg.norm(rel - mean_off, axis=-1)))
    if rigidity > RIGIDITY_WARN_M:
        log.warning("%s: source skeleton not rigid: a bone offset varies by %.1f mm", motion.name, rigidity * 1e3)
    offsets = np.zeros((sk.NUM_JOINTS, 3))
    offsets[1:] = mean_off
    body = BodyModel(offsets)
    T_root = lie.make_pose(R_seg[:, 0], P[:, 0])
    R_local = np.swapaxes(R_seg[:, par_idx], -1, -2) @ R_seg[:, 1:]
    return Retargeted(
        name=motion.name,
        family=family.name,
        stamps_ns=motion.stamps_ns(),
        p_world_joint=P,
        R_world_seg=R_seg,
        body=body,
        T_world_pelvis=T_root,
        R_local=R_local,
        rigidity_m=rigidity,
    )


def _reference_frame(
    j: int, p0: np.ndarray, R_src0: np.ndarray, C: np.ndarray, H: np.ndarray, ends: list[int], template: np.ndarray
) -> np.ndarray:
    """Segment ``j``'s canonical frame at the reference frame (module
    docstring): the heading frame turned by the smallest rotation onto the
    segment's actual long axis, or rigid with its parent where it has none."""
    child = sk.PRIMARY_CHILD.get(j)
    par = sk.PARENTS[j]
    if child is not None and not np.isnan(p0[child]).any() and child not in ends:
        return H @ lie.minimal_rotation(template[child], H.T @ (p0[child] - p0[j]))
    if par >= 0:
        return R_src0[par] @ C[par]
    return H


def _height_scale(p: np.ndarray) -> float:
    """Ratio of this skeleton's pelvis-to-head length to the template's."""
    J = sk.JOINT_INDEX
    rest = BodyModel.template().rest_joint_positions()
    ref = np.linalg.norm(rest[J["head"]] - rest[J["pelvis"]])
    return float(np.linalg.norm(p[J["head"]] - p[J["pelvis"]]) / ref)


# --------------------------------------------------------------------------
# least-squares fitting of a configuration
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class FitResult:
    """Result of :func:`fit_configuration`.

    Attributes:
        T_world_pelvis: (T, 4, 4); R_local: (T, 23, 3, 3).
        rms_m: (T,) RMS position error [m] over the weighted targets.
        iterations: LM iterations run.
    """

    T_world_pelvis: np.ndarray
    R_local: np.ndarray
    rms_m: np.ndarray
    iterations: int


def _retract(T_root: np.ndarray, R_local: np.ndarray, dx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Apply (T, 75) tangent steps (module layout of body.model)."""
    return T_root @ lie.se3_exp(dx[:, 0:6]), R_local @ lie.so3_exp(dx[:, 6:].reshape(-1, sk.NUM_BONES, 3))


def fit_configuration(
    body: BodyModel,
    p_target: np.ndarray,
    *,
    joints: np.ndarray | None = None,
    weights: np.ndarray | None = None,
    R_target: np.ndarray | None = None,
    rotation_weight_m: float | np.ndarray = 0.05,
    prior_sigma_rad: float = 3.0,
    init: tuple[np.ndarray, np.ndarray] | None = None,
    max_iterations: int = 30,
    tolerance: float = 1e-6,
) -> FitResult:
    """Fit per-frame configurations of ``body`` to target joint positions.

    Minimises, independently per frame, ``sum_k w_k ||p_k(x) - p_target_k||^2``
    plus optional segment-rotation targets (``rotation_weight_m`` [m/rad]
    turns an angle into an equivalent distance) and a weak prior
    ``||delta_j / prior_sigma_rad||^2`` on joint rotations away from rest,
    by Levenberg-Marquardt with the body's analytic Jacobians, all frames
    solved together as a batch of 75x75 systems.

    Args:
        p_target: (T, K, 3) target positions [m] of ``joints`` (default: all 24).
        joints: (K,) egograph joint indices of the targets.
        weights: (T, K) non-negative weights (0 = missing target); NaN
            targets are treated as missing.
        R_target: optional (T, 24, 3, 3) segment rotations to match (twist).
        rotation_weight_m: [m/rad], a scalar or (T, 24) per segment and frame
            (0 leaves a segment's rotation free).
        init: (T_world_pelvis, R_local) start; default: rest pose placed at
            the target pelvis (or target centroid).
        tolerance: stop once every frame's step is below this (tangent
            units, rad or m) or its cost stops decreasing (relative 1e-6).
    """
    p_target = np.asarray(p_target, dtype=float)
    n, K = p_target.shape[:2]
    joints = np.arange(sk.NUM_JOINTS) if joints is None else np.asarray(joints)
    w = np.ones((n, K)) if weights is None else np.asarray(weights, dtype=float).copy()
    missing = np.isnan(p_target).any(axis=-1)
    w[missing] = 0.0
    target = np.where(missing[..., None], 0.0, p_target)
    if init is None:
        centre = np.nansum(target * w[..., None], axis=1) / np.maximum(w.sum(axis=1, keepdims=True), 1e-12)
        pelvis = np.where((joints == 0).any(), target[:, list(joints).index(0)] if 0 in joints else centre, centre)
        T_root = lie.make_pose(np.tile(np.eye(3), (n, 1, 1)), pelvis)
        R_local = np.tile(np.eye(3), (n, sk.NUM_BONES, 1, 1))
    else:
        T_root, R_local = (np.array(a, dtype=float) for a in init)

    rot_w = np.broadcast_to(np.asarray(rotation_weight_m, dtype=float), (n, sk.NUM_JOINTS))
    # only segments with a rotation target in some frame have rows; the
    # prior on the joint rotations is diagonal, added to J^T J directly
    rotated = np.flatnonzero(np.any(rot_w != 0.0, axis=0)) if R_target is not None else np.zeros(0, dtype=int)
    prior_scale = 1e-3 / prior_sigma_rad

    def residuals(T_root, R_local):
        """Kinematics, the (n, rows) target residuals and the (n, 69) prior residuals."""
        kin = body.forward_kinematics(T_root, R_local)
        r = (kin.p_world_joint[:, joints] - target) * np.sqrt(w)[..., None]
        parts = [r.reshape(n, -1)]
        if rotated.size:
            dr = lie.so3_log(np.swapaxes(R_target[:, rotated], -1, -2) @ kin.R_world_seg[:, rotated]) * rot_w[:, rotated, None]
            parts.append(dr.reshape(n, -1))
        return kin, np.concatenate(parts, axis=1), lie.so3_log(R_local).reshape(n, -1) * prior_scale

    def jacobian(kin: Kinematics):
        Jp = body.point_jacobians(kin, joints) * np.sqrt(w)[..., None, None]
        parts = [Jp.reshape(n, -1, NV)]
        if rotated.size:
            Jr = body.rotation_jacobians(kin, rotated) * rot_w[:, rotated, None, None]
            parts.append(Jr.reshape(n, -1, NV))
        return np.concatenate(parts, axis=1)

    lam = np.full(n, 1e-3)
    kin, r, r_prior = residuals(T_root, R_local)
    cost = np.sum(r**2, axis=1) + np.sum(r_prior**2, axis=1)
    converged = np.zeros(n, dtype=bool)
    joint_cols = np.arange(joint_columns(1).start, NV)  # the prior's Jacobian: prior_scale * I on joints 1..23's columns
    it = 0
    for it in range(1, max_iterations + 1):
        J = jacobian(kin)
        H = np.swapaxes(J, 1, 2) @ J
        H[:, joint_cols, joint_cols] += prior_scale**2
        g = np.einsum("nki,nk->ni", J, r)
        g[:, joint_cols] += prior_scale * r_prior
        diag = np.einsum("nii->ni", H)
        A = H + (lam[:, None] * np.maximum(diag, 1e-9))[:, :, None] * np.eye(NV)
        dx = -np.linalg.solve(A, g[..., None])[..., 0]
        cost_prev = cost
        T_new, R_new = _retract(T_root, R_local, dx)
        kin_new, r_new, r_prior_new = residuals(T_new, R_new)
        cost_new = np.sum(r_new**2, axis=1) + np.sum(r_prior_new**2, axis=1)
        accept = (cost_new < cost) & ~converged
        T_root = np.where(accept[:, None, None], T_new, T_root)
        R_local = np.where(accept[:, None, None, None], R_new, R_local)
        r = np.where(accept[:, None], r_new, r)
        r_prior = np.where(accept[:, None], r_prior_new, r_prior)
        cost = np.where(accept, cost_new, cost)
        lam = np.where(accept, lam / 10.0, lam * 10.0).clip(1e-9, 1e9)
        kin = body.forward_kinematics(T_root, R_local)
        # a frame is done when its accepted step was tiny or barely lowered
        # the cost, or when LM keeps rejecting steps even with heavy damping
        small_step = np.max(np.abs(dx), axis=1) < tolerance
        stalled = cost_prev - cost <= 1e-6 * cost_prev
        converged |= (accept & (small_step | stalled)) | (~accept & (lam > 1e3)) | (cost < 1e-20)
        if np.all(converged):
            break
    err = np.linalg.norm(kin.p_world_joint[:, joints] - target, axis=-1)
    rms = np.sqrt(np.sum(w * err**2, axis=1) / np.maximum(w.sum(axis=1), 1e-12))
    return FitResult(T_root, R_local, rms, it)


def motion_from_body(
    body: BodyModel, T_world_pelvis: np.ndarray, R_local: np.ndarray, frame_time_s: float, name: str = "estimate"
) -> Motion:
    """A :class:`Motion` of egograph's own skeleton (family "egograph"), for BVH export."""
    kin = body.forward_kinematics(T_world_pelvis, R_local)
    return Motion(
        name=name,
        family="egograph",
        joint_names=sk.JOINTS,
        parents=sk.PARENTS,
        offsets=np.array(body.offsets),
        end_offsets=np.zeros((sk.NUM_JOINTS, 3)),
        frame_time_s=float(frame_time_s),
        p_world_joint=kin.p_world_joint,
        R_world_joint=kin.R_world_seg,
    )
