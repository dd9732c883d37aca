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

__all__ = ["cayley", "frame_function", "FRAME_OUTPUTS", "SymbolicBody"]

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


class SymbolicBody:
    """A body's constants as CasADi parameters: its joint offsets (24, 3),
    segment masses (24,), centres of mass (24, 3) and inertias (24, 3, 3)
    (:func:`~egograph.body.inertia.segment_inertias`) and P points fixed on
    its segments (P, 3), one symbol per entry that is non-zero in the body
    it is made from (``sym``), structural zeros elsewhere.

    Why: an NLP built on these symbols serves every body of the same
    skeleton (other bone lengths scale the template's offsets, and with
    them the centres of mass and inertias, so the zeros stay where they
    are), and building the physics stage's NLP takes most of a minute;
    with the zeros structural its expressions are as sparse as with the
    numbers baked in. :meth:`values` gives a body's parameter vector."""

    NAMES = ("offsets", "mass", "com", "inertia", "points")

    def __init__(self, body: BodyModel, p_seg_points: np.ndarray):
        self.pattern = self.sparsity(body, p_seg_points)
        self.sym = ca.SX.sym("body", int(sum(m.sum() for m in self.pattern.values())))
        start = 0
        for name in self.NAMES:
            mask = self.pattern[name]
            flat = np.empty(mask.size, dtype=object)
            flat[:] = [ca.SX(0) for _ in range(mask.size)]
            for i in np.flatnonzero(mask.ravel()):
                flat[i] = self.sym[start]
                start += 1
            setattr(self, name, flat.reshape(mask.shape))

    @classmethod
    def sparsity(cls, body: BodyModel, p_seg_points: np.ndarray) -> dict[str, np.ndarray]:
        """Where each of ``body``'s constants is non-zero (bool arrays by name)."""
        return {k: v != 0 for k, v in cls._constants(body, p_seg_points).items()}

    @staticmethod
    def _constants(body: BodyModel, p_seg_points: np.ndarray) -> dict[str, np.ndarray]:
        mass, com, inertia = segment_inertias(body.offsets, body.total_mass)
        return {"offsets": np.asarray(body.offsets, dtype=float), "mass": mass, "com": com, "inertia": inertia,
                "points": np.asarray(p_seg_points, dtype=float)}  # fmt: skip

    def values(self, body: BodyModel, p_seg_points: np.ndarray) -> np.ndarray:
        """The parameter vector of ``body`` and its points; ValueError where
        it has a non-zero constant that this one holds as a structural zero."""
        out = []
        for name, v in self._constants(body, p_seg_points).items():
            if v.shape != self.pattern[name].shape or np.any(v[~self.pattern[name]] != 0):
                raise ValueError(f"the body's {name} do not fit this symbolic body's sparsity")
            out.append(v[self.pattern[name]])
        return np.concatenate(out)

    def vec(self, name: str, i: int) -> ca.SX:
        """Row ``i`` of one of the (N, 3) constants as a (3, 1) SX vector."""
        return ca.vertcat(*getattr(self, name)[i])

    def mat(self, name: str, i: int) -> ca.SX:
        """Entry ``i`` of the (24, 3, 3) inertias as a (3, 3) SX matrix."""
        return ca.vertcat(*[ca.horzcat(*row) for row in getattr(self, name)[i]])


def frame_function(body: BodyModel, point_segments: np.ndarray, p_seg_points: np.ndarray,
                   parameters: SymbolicBody | None = None) -> ca.Function:  # fmt: skip
    """The kinematics of one frame as a CasADi function.

    Inputs: ``delta`` (75,), ``R_root`` (9,) and ``p_root`` (3,) the
    reference root pose (rotation row-major), ``R_local`` (207,) the 23
    reference joint rotations (row-major, joint by joint); with
    ``parameters``, also ``body``: the body's constants
    (:meth:`SymbolicBody.values`) instead of ``body``'s numbers.

    Outputs (all world frame, [m]): ``joints`` (72,) the 24 joint positions;
    ``rotations`` (216,) the 24 segment rotations (row-major); ``coms``
    (72,) the segments' centres of mass; ``points`` (3P,) the P points
    fixed on ``point_segments`` (P,) at ``p_seg_points`` (P, 3) in those
    segments' frames (the sole points).
    """
    if parameters is None:
        _, com, _ = segment_inertias(body.offsets, body.total_mass)
        offsets, fixed = body.offsets, np.asarray(p_seg_points, dtype=float)
    else:
        offsets, com, fixed = ([parameters.vec(name, i) for i in range(len(getattr(parameters, name)))]
                                for name in ("offsets", "com", "points"))  # fmt: skip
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
        p[j] = p[par] + R[par] @ offsets[j]
        c = 6 + 3 * (j - 1)
        R[j] = R[par] @ (mat(R_local[9 * (j - 1):9 * j]) @ cayley(delta[c:c + 3]))
    coms = [p[i] + R[i] @ com[i] for i in range(sk.NUM_JOINTS)]
    points = [p[s] + R[s] @ fixed[k] for k, s in enumerate(point_segments)]
    flat = [ca.vec(Ri.T) for Ri in R]  # row-major
    inputs, names = [delta, R_root, p_root, R_local], ["delta", "R_root", "p_root", "R_local"]
    if parameters is not None:
        inputs, names = inputs + [parameters.sym], names + ["body"]
    return ca.Function(
        "frame_kinematics",
        inputs,
        [ca.vertcat(*p), ca.vertcat(*flat), ca.vertcat(*coms), ca.vertcat(*points)],
        names,
        list(FRAME_OUTPUTS),
    )
