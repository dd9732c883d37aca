"""The body's kinematics and centroidal momentum in CasADi SX, for optimal control.

::

    delta (75) + the frame's reference configuration --frame_function--> joints, segment rotations,
                                                                           segment centres of mass, sole points

The PyPI build of Pinocchio has no CasADi bindings, so the forward
kinematics of :class:`~egograph.body.model.BodyModel` are written again
here on CasADi's SX scalars (the tests check them against Pinocchio).

A configuration is a correction ``delta`` of a reference configuration
(the kinematic estimate), in the tangent layout of
:mod:`egograph.body.model` except that the root translation is a world-frame
offset::

    R_world_pelvis = R_ref Cay(omega),  p_world_pelvis = p_ref + v,  R_local[j] = R_ref[j] Cay(delta_j)

with the Cayley map ``Cay(w) = I + (W + W^2 / 2) / (1 + |w|^2 / 4)``
(``W = [w]x``): exactly a rotation, equal to ``Exp(w)`` to second order, and
rational, so that IPOPT's derivatives of it are cheap and have no
singularity at ``w = 0``.

The centroidal quantities are those of the de Leva segments
(:func:`egograph.body.inertia.segment_inertias`): segment ``i`` of mass
``m_i`` has its centre of mass ``c_i = p_i + R_i com_i`` and inertia
``R_i I_i R_i^T`` about it, so the body's angular momentum about a point
``o`` is ``L = sum_i m_i (c_i - o) x c_i' + R_i I_i w_i`` (``w_i`` the
segment's body-frame angular velocity).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from egograph.body import skeleton as sk
from egograph.body.inertia import segment_inertias
from egograph.body.model import NV, BodyModel

__all__ = ["cayley", "frame_function", "FRAME_OUTPUTS"]

FRAME_OUTPUTS = ("joints", "rotations", "coms", "points")
"""Outputs of :func:`frame_function`, in order."""


def _skew(w):
    return ca.vertcat(
        ca.horzcat(0, -w[2], w[1]),
        ca.horzcat(w[2], 0, -w[0]),
        ca.horzcat(-w[1], w[0], 0),
    )


def cayley(w):
    """(3, 3) rotation ``Cay(w)`` of a (3,) SX or numpy vector (module docstring)."""
    W = _skew(w)
    return ca.SX.eye(3) + (W + 0.5 * (W @ W)) / (1 + 0.25 * ca.dot(w, w))


def frame_function(body: BodyModel, point_segments: np.ndarray, p_seg_points: np.ndarray) -> ca.Function:
    """The kinematics of one frame as a CasADi function.

    Inputs: ``delta`` (75,), ``R_root`` (9,) and ``p_root`` (3,) the
    reference root pose (rotation row-major), ``R_local`` (207,) the 23
    reference joint rotations (row-major, joint by joint).

    Outputs (all world frame, [m]): ``joints`` (72,) the 24 joint positions;
    ``rotations`` (216,) the 24 segment rotations (row-major); ``coms``
    (72,) the segments' centres of mass; ``points`` (3P,) the P points
    fixed on ``point_segments`` (P,) at ``p_seg_points`` (P, 3) in those
    segments' frames (the sole points).
    """
    _, com, _ = segment_inertias(body.offsets, body.total_mass)
    delta = ca.SX.sym("delta", NV)
    R_root = ca.SX.sym("R_root", 9)
    p_root = ca.SX.sym("p_root", 3)
    R_local = ca.SX.sym("R_local", 9 * sk.NUM_BONES)

    def mat(v):
        return ca.reshape(v, 3, 3).T  # row-major (9,) -> (3, 3)

    R = [None] * sk.NUM_JOINTS
    p = [None] * sk.NUM_JOINTS
    R[0] = mat(R_root) @ cayley(delta[0:3])
    p[0] = p_root + delta[3:6]
    for j in range(1, sk.NUM_JOINTS):
        par = sk.PARENTS[j]
        p[j] = p[par] + R[par] @ body.offsets[j]
        c = 6 + 3 * (j - 1)
        R[j] = R[par] @ (mat(R_local[9 * (j - 1):9 * j]) @ cayley(delta[c:c + 3]))
    coms = [p[i] + R[i] @ com[i] for i in range(sk.NUM_JOINTS)]
    points = [p[s] + R[s] @ np.asarray(x, dtype=float) for s, x in zip(point_segments, p_seg_points)]
    flat = [ca.vec(Ri.T) for Ri in R]  # row-major
    return ca.Function(
        "frame_kinematics",
        [delta, R_root, p_root, R_local],
        [ca.vertcat(*p), ca.vertcat(*flat), ca.vertcat(*coms), ca.vertcat(*points)],
        ["delta", "R_root", "p_root", "R_local"],
        list(FRAME_OUTPUTS),
    )
