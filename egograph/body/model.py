"""The body as a Pinocchio model, and its vectorised kinematics.

::

    world --T_world_pelvis (free-flyer)--> pelvis --R_local[1..23] (spherical)--> ...

A body configuration is the root pose ``T_world_pelvis`` (4x4) plus the
23 local joint rotations ``R_local[j] = R_parent_j`` (3x3), which is exactly
what Pinocchio's ``q`` holds (see :meth:`BodyModel.to_q`). The Pinocchio model
carries the topology, the rest offsets, the segment inertias and named frames
(``kp_<keypoint>``, ``seg_<segment>``); it is the reference that dynamics and
the tests use.

Kinematics used by the factors are implemented here in numpy and vectorised
over frames (thousands of frames in one call), because a factor graph over a
whole recording needs keypoints and Jacobians of every frame at once; the
tests check them against Pinocchio to 1e-9.

Tangent (Jacobian column) layout, ``NV = 75`` columns::

    [root omega (3), root v (3), joint 1 delta (3), ..., joint 23 delta (3)]

* the root perturbation is GTSAM's ``Pose3`` right (body-frame) tangent
  ``T_world_pelvis <- T_world_pelvis * Exp([omega, v])``;
* a joint perturbation is the right (local) tangent of its rotation,
  ``R_local[j] <- R_local[j] * Exp(delta_j)``.

Pinocchio's velocity vector is the same except that its free-flyer part is
ordered [v, omega]; :func:`egograph.lie.twist_gtsam_to_pinocchio` converts.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np
import pinocchio as pin
from numba import njit

from egograph import lie
from egograph.body import skeleton as sk

log = logging.getLogger(__name__)

NV = 6 + 3 * sk.NUM_BONES
"""Number of tangent columns of a body configuration (75)."""

NQ = 7 + 4 * sk.NUM_BONES
"""Length of a Pinocchio configuration vector (99)."""

DEFAULT_MASS_KG = 75.0


def joint_columns(j: int) -> slice:
    """Tangent columns of joint ``j`` (0 = root rotation omega)."""
    return slice(0, 3) if j == 0 else slice(6 + 3 * (j - 1), 9 + 3 * (j - 1))


ROOT_TRANSLATION_COLUMNS = slice(3, 6)


def _ancestry() -> np.ndarray:
    """(24, 24) bool, ``A[s, j]`` true when joint j is s or an ancestor of s."""
    A = np.zeros((sk.NUM_JOINTS, sk.NUM_JOINTS), dtype=bool)
    for s in range(sk.NUM_JOINTS):
        j = s
        while j >= 0:
            A[s, j] = True
            j = sk.PARENTS[j]
    return A


ANCESTRY = _ancestry()


@lru_cache(maxsize=64)
def _ancestor_pairs(segments: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(item, ancestor joint) pairs of ``segments``: the item index, the
    joint index and the joint's first tangent column (:func:`joint_columns`)
    of each pair (int64, (M,)), items in order."""
    item_idx, joint_idx = np.nonzero(ANCESTRY[list(segments)])
    col_start = np.array([joint_columns(int(j)).start for j in joint_idx], dtype=np.int64)
    return item_idx.astype(np.int64), joint_idx.astype(np.int64), col_start


@njit(cache=True)
def _point_jacobian_blocks(p, p_joint, R_seg, point_idx, joint_idx, col_start, translation_start, out):
    """Into ``out`` (N, P, 3, 75), zeros: each (point i, ancestor joint j)
    pair's block ``-skew(p_i - o_j) R_world_j`` at joint j's columns
    (from ``col_start``), and ``R_world_root`` at the root translation's
    (from ``translation_start``)."""
    N, P = out.shape[0], out.shape[1]
    for n in range(N):
        for m in range(point_idx.shape[0]):
            i, j, c0 = point_idx[m], joint_idx[m], col_start[m]
            d0, d1, d2 = p[n, i, 0] - p_joint[n, j, 0], p[n, i, 1] - p_joint[n, j, 1], p[n, i, 2] - p_joint[n, j, 2]
            for k in range(3):
                r0, r1, r2 = R_seg[n, j, 0, k], R_seg[n, j, 1, k], R_seg[n, j, 2, k]
                out[n, i, 0, c0 + k] = d2 * r1 - d1 * r2
                out[n, i, 1, c0 + k] = d0 * r2 - d2 * r0
                out[n, i, 2, c0 + k] = d1 * r0 - d0 * r1
        for i in range(P):
            for r in range(3):
                for k in range(3):
                    out[n, i, r, translation_start + k] = R_seg[n, 0, r, k]


@njit(cache=True)
def _rotation_jacobian_blocks(R_seg, segments, seg_idx, joint_idx, col_start, out):
    """Into ``out`` (N, S, 3, 75), zeros: each (segment i, ancestor joint j)
    pair's block ``R_world_s^T R_world_j`` (s = segments[i]) at joint j's
    columns (from ``col_start``)."""
    N = out.shape[0]
    for n in range(N):
        for m in range(seg_idx.shape[0]):
            i, j, c0 = seg_idx[m], joint_idx[m], col_start[m]
            s = segments[i]
            for r in range(3):
                for k in range(3):
                    out[n, i, r, c0 + k] = R_seg[n, s, 0, r] * R_seg[n, j, 0, k] + R_seg[n, s, 1, r] * R_seg[n, j, 1, k] + R_seg[n, s, 2, r] * R_seg[n, j, 2, k]


@dataclass(frozen=True)
class Kinematics:
    """World frames of every segment, for N frames.

    Attributes:
        R_world_seg: (N, 24, 3, 3) rotation of each segment frame in the world.
        p_world_joint: (N, 24, 3) position [m] of each joint (segment origin).
    """

    R_world_seg: np.ndarray
    p_world_joint: np.ndarray

    @property
    def num_frames(self) -> int:
        return self.p_world_joint.shape[0]

    def points(self, segments: np.ndarray, p_seg_point: np.ndarray) -> np.ndarray:
        """(N, P, 3) world positions of P points fixed on ``segments`` (P,) at
        ``p_seg_point`` (P, 3) [m] in each segment's frame."""
        segments = np.asarray(segments)
        R = self.R_world_seg[:, segments]
        return self.p_world_joint[:, segments] + np.einsum("npij,pj->npi", R, p_seg_point)

    def keypoints(self) -> np.ndarray:
        """(N, 15, 3) world positions [m] of the profile keypoints."""
        return self.p_world_joint[:, sk.KEYPOINT_JOINTS]


class BodyModel:
    """A human body: rest offsets, mass properties and a Pinocchio model.

    Args:
        offsets: (24, 3) rest offset [m] of each joint in its parent segment
            frame (row 0, the root, is ignored).
        total_mass: body mass [kg], distributed over segments by
            :mod:`egograph.body.inertia`.
    """

    def __init__(self, offsets: np.ndarray, total_mass: float = DEFAULT_MASS_KG):
        offsets = np.array(offsets, dtype=float)
        if offsets.shape != (sk.NUM_JOINTS, 3):
            raise ValueError(f"offsets must have shape (24, 3), got {offsets.shape}")
        if not np.all(np.isfinite(offsets)):
            raise ValueError("offsets must be finite")
        if np.any(np.linalg.norm(offsets[1:], axis=-1) <= 0):
            raise ValueError("every non-root bone needs a positive length")
        if not (20.0 <= total_mass <= 250.0):
            raise ValueError(f"total_mass must be a human mass in kg, got {total_mass}")
        offsets[0] = 0.0
        offsets.setflags(write=False)
        self.offsets = offsets
        self.total_mass = float(total_mass)

    # ---------------------------------------------------------------- builders

    @classmethod
    def template(cls, height: float = sk.TEMPLATE_HEIGHT, total_mass: float = DEFAULT_MASS_KG) -> "BodyModel":
        """Default adult scaled to ``height`` [m]."""
        return cls(sk.template_offsets(height), total_mass)

    @classmethod
    def from_bone_lengths(
        cls, lengths: np.ndarray, directions: np.ndarray | None = None, total_mass: float = DEFAULT_MASS_KG
    ) -> "BodyModel":
        """Body with the (23,) ``lengths`` [m] along template (or given) directions."""
        return cls(sk.offsets_from_lengths(lengths, directions), total_mass)

    def with_bone_lengths(self, lengths: np.ndarray) -> "BodyModel":
        """Same directions and mass, new (23,) bone lengths [m]."""
        return BodyModel(sk.offsets_from_lengths(lengths, self.offsets), self.total_mass)

    @cached_property
    def bone_lengths(self) -> np.ndarray:
        """(23,) bone lengths [m], ordered as :data:`skeleton.BONE_NAMES`
        (read-only, as the offsets: computed once per model)."""
        lengths = sk.lengths_of(self.offsets)
        lengths.setflags(write=False)
        return lengths

    @cached_property
    def bone_directions(self) -> np.ndarray:
        """(23, 3) unit rest directions of the bones in their parent frames (read-only)."""
        directions = self.offsets[1:] / self.bone_lengths[:, None]
        directions.setflags(write=False)
        return directions

    def long_axes(self, segments) -> np.ndarray:
        """(S, 3) unit long axis of each segment (indices, :data:`skeleton.SEGMENTS`
        order) in its own frame: its primary child bone's rest direction; (0, 3)
        for no segments. An end segment (no primary child) has none: KeyError."""
        return np.array([self.bone_directions[sk.PRIMARY_CHILD[int(s)] - 1] for s in segments], dtype=float).reshape(-1, 3)

    def rest_joint_positions(self) -> np.ndarray:
        """(24, 3) joint positions [m] in the pelvis frame at the rest pose."""
        p = np.zeros((sk.NUM_JOINTS, 3))
        for j in range(1, sk.NUM_JOINTS):
            p[j] = p[sk.PARENTS[j]] + self.offsets[j]
        return p

    @property
    def height(self) -> float:
        """Standing height [m] in the rest pose: sole to the top of the head."""
        from egograph.body.geometry import rest_pose_root_height, segment_axes

        head = sk.JOINT_INDEX["head"]
        p_head = self.rest_joint_positions()[head]
        return float(rest_pose_root_height(self) + p_head[2] + segment_axes(self.offsets)[head][2])

    def segment_point(self, segment: str, along: float) -> np.ndarray:
        """(3,) point [m] in ``segment``'s frame at fraction ``along`` of its long axis."""
        s = sk.SEGMENT_INDEX[segment]
        if s not in sk.PRIMARY_CHILD:
            raise ValueError(f"segment {segment!r} has no long axis")
        return float(along) * self.offsets[sk.PRIMARY_CHILD[s]]

    # ---------------------------------------------------------------- pinocchio

    @cached_property
    def pin_model(self) -> pin.Model:
        """Pinocchio model: free-flyer pelvis, 23 spherical joints, segment
        inertias, frames ``seg_<segment>`` (bodies) and ``kp_<keypoint>``."""
        from egograph.body.inertia import segment_inertias

        mass, com, inertia = segment_inertias(self.offsets, self.total_mass)
        model = pin.Model()
        model.name = "egograph_body"
        pin_ids = [0] * sk.NUM_JOINTS
        joint_frames = [0] * sk.NUM_JOINTS
        for j, name in enumerate(sk.JOINTS):
            if j == 0:
                joint = pin.JointModelFreeFlyer()
                parent, placement = 0, pin.SE3.Identity()
            else:
                joint = pin.JointModelSpherical()
                parent = pin_ids[sk.PARENTS[j]]
                placement = pin.SE3(np.eye(3), self.offsets[j].copy())
            pin_ids[j] = model.addJoint(parent, joint, placement, name)
            joint_frames[j] = model.addJointFrame(pin_ids[j], joint_frames[sk.PARENTS[j]] if j else 0)
            model.appendBodyToJoint(pin_ids[j], pin.Inertia(mass[j], com[j], inertia[j]), pin.SE3.Identity())
            model.addBodyFrame("seg_" + sk.SEGMENTS[j], pin_ids[j], pin.SE3.Identity(), joint_frames[j])
        for kp in sk.KEYPOINTS:
            j = sk.JOINT_INDEX[kp]
            model.addFrame(pin.Frame("kp_" + kp, pin_ids[j], joint_frames[j], pin.SE3.Identity(), pin.FrameType.OP_FRAME))
        return model

    @cached_property
    def pin_data(self) -> pin.Data:
        return self.pin_model.createData()

    @staticmethod
    def to_q(T_world_pelvis: np.ndarray, R_local: np.ndarray) -> np.ndarray:
        """(N, 4, 4) root poses and (N, 23, 3, 3) joint rotations -> (N, 99) Pinocchio q."""
        T = np.asarray(T_world_pelvis, dtype=float)
        R_local = np.asarray(R_local, dtype=float)
        n = T.shape[0]
        q = np.empty((n, NQ))
        q[:, 0:3] = T[:, :3, 3]
        q[:, 3:7] = lie.quat_wxyz_to_xyzw(lie.matrix_to_quat(T[:, :3, :3]))
        q[:, 7:] = lie.quat_wxyz_to_xyzw(lie.matrix_to_quat(R_local)).reshape(n, -1)
        return q

    @staticmethod
    def from_q(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 99) Pinocchio q -> ((N, 4, 4) T_world_pelvis, (N, 23, 3, 3) R_local)."""
        q = np.asarray(q, dtype=float)
        if q.ndim != 2 or q.shape[1] != NQ:
            raise ValueError(f"q must have shape (N, {NQ}), got {q.shape}")
        n = q.shape[0]
        R_root = lie.quat_to_matrix(lie.quat_xyzw_to_wxyz(q[:, 3:7]))
        T = lie.make_pose(R_root, q[:, 0:3])
        R_local = lie.quat_to_matrix(lie.quat_xyzw_to_wxyz(q[:, 7:].reshape(n, sk.NUM_BONES, 4)))
        return T, R_local

    # ---------------------------------------------------------------- kinematics

    def forward_kinematics(self, T_world_pelvis: np.ndarray, R_local: np.ndarray) -> Kinematics:
        """World frames of all segments for N configurations.

        Args:
            T_world_pelvis: (N, 4, 4) root poses.
            R_local: (N, 23, 3, 3) joint rotations, parent segment to child.
        """
        T = np.asarray(T_world_pelvis, dtype=float)
        R_local = np.asarray(R_local, dtype=float)
        if T.ndim != 3 or T.shape[1:] != (4, 4):
            raise ValueError(f"T_world_pelvis must be (N, 4, 4), got {T.shape}")
        n = T.shape[0]
        if R_local.shape != (n, sk.NUM_BONES, 3, 3):
            raise ValueError(f"R_local must be ({n}, 23, 3, 3), got {R_local.shape}")
        R_w = np.empty((n, sk.NUM_JOINTS, 3, 3))
        p_w = np.empty((n, sk.NUM_JOINTS, 3))
        _forward_kinematics(np.ascontiguousarray(T), np.ascontiguousarray(R_local), self.offsets, _PARENTS, R_w, p_w)
        return Kinematics(R_w, p_w)

    def point_jacobians(
        self, kin: Kinematics, segments: np.ndarray, p_seg_point: np.ndarray | None = None
    ) -> np.ndarray:
        """(N, P, 3, 75) Jacobian of world point positions w.r.t. the configuration.

        Points are fixed on ``segments`` (P,) at ``p_seg_point`` (P, 3) [m]
        (default: the segment origins, i.e. the joints). Columns follow the
        module's tangent layout. Only (point, ancestor joint) pairs are
        computed: ``d p / d delta_j = -skew(p - o_j) R_world_j``.
        """
        segments = np.asarray(segments)
        p = kin.p_world_joint[:, segments] if p_seg_point is None else kin.points(segments, p_seg_point)
        n, P = p.shape[:2]
        point_idx, joint_idx, col_start = _ancestor_pairs(tuple(int(s) for s in segments))
        J = np.zeros((n, P, 3, NV))
        _point_jacobian_blocks(
            np.ascontiguousarray(p), np.ascontiguousarray(kin.p_world_joint), np.ascontiguousarray(kin.R_world_seg),
            point_idx, joint_idx, col_start, ROOT_TRANSLATION_COLUMNS.start, J,
        )  # fmt: skip
        return J

    def keypoint_jacobians(self, kin: Kinematics) -> np.ndarray:
        """(N, 15, 3, 75) Jacobian of the profile keypoints (see :meth:`point_jacobians`)."""
        return self.point_jacobians(kin, sk.KEYPOINT_JOINTS)

    def rotation_jacobians(self, kin: Kinematics, segments: np.ndarray) -> np.ndarray:
        """(N, S, 3, 75) Jacobian of segment rotations (right tangent) w.r.t. the configuration.

        ``R_world_seg <- R_world_seg * Exp(J @ dx)`` to first order, with
        ``d theta_s / d delta_j = R_world_s^T R_world_j`` for ancestors j.
        """
        segments = np.asarray(segments)
        n, S = kin.num_frames, len(segments)
        seg_idx, joint_idx, col_start = _ancestor_pairs(tuple(int(s) for s in segments))
        J = np.zeros((n, S, 3, NV))
        _rotation_jacobian_blocks(np.ascontiguousarray(kin.R_world_seg), segments.astype(np.int64), seg_idx, joint_idx, col_start, J)
        return J

    def length_jacobians(
        self, kin: Kinematics, segments: np.ndarray, p_seg_point: np.ndarray | None = None
    ) -> np.ndarray:
        """(N, P, 3, 23) Jacobian of world point positions w.r.t. the bone lengths [m/m].

        A bone's length moves every point downstream of it along the bone's
        world direction. A point's own offset on its segment (``p_seg_point``)
        is held fixed.
        """
        segments = np.asarray(segments)
        mask = ANCESTRY[segments][:, 1:]  # (P, 23), bone j-1 ends at joint j
        parents = np.array(sk.PARENTS[1:])
        dirs = np.einsum("nbij,bj->nbi", kin.R_world_seg[:, parents], self.bone_directions)  # (N, 23, 3)
        J = dirs[:, None] * mask[None, :, :, None]  # (N, P, 23, 3)
        return np.swapaxes(J, -1, -2)


_PARENTS = np.array(sk.PARENTS, dtype=np.int64)


@njit(cache=True)
def _forward_kinematics(T, R_local, offsets, parents, R_w, p_w):
    """Parents before children (``parents[j] < j``): ``R_w[j] = R_w[par] R_local[j - 1]``,
    ``p_w[j] = p_w[par] + R_w[par] offsets[j]``. Compiled: the stream's
    one-frame calls were 48 small numpy products each."""
    for n in range(T.shape[0]):
        for a in range(3):
            p_w[n, 0, a] = T[n, a, 3]
            for b in range(3):
                R_w[n, 0, a, b] = T[n, a, b]
        for j in range(1, parents.shape[0]):
            par = parents[j]
            for a in range(3):
                p_w[n, j, a] = p_w[n, par, a] + (
                    R_w[n, par, a, 0] * offsets[j, 0] + R_w[n, par, a, 1] * offsets[j, 1] + R_w[n, par, a, 2] * offsets[j, 2]
                )
                for b in range(3):
                    R_w[n, j, a, b] = (
                        R_w[n, par, a, 0] * R_local[n, j - 1, 0, b]
                        + R_w[n, par, a, 1] * R_local[n, j - 1, 1, b]
                        + R_w[n, par, a, 2] * R_local[n, j - 1, 2, b]
                    )
