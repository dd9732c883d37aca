"""A procedural motion that steps up onto a box and down again, with its box:
the scene for testing contact with a box.

::

    t --> C2 ramps --> pelvis path, each foot's ankle path (feet flat)
      --> legs by inverse kinematics (hip flexion and abduction, knee), feet level
      --> upper body: lean, relaxed arms, head looking down
      --> forward kinematics --> Motion (with the box in ``Motion.boxes``)

Content (9 s at 30 frames/s, body height 1.75 m): standing 0.3 m in front
of a box 0.2 m high, 0.5 m deep and 1 m wide; the left foot steps onto the
box (1.0-2.1 s), the pelvis moves over it and rises while the right foot
follows (2.1-3.6 s); standing on the box (to 5.0 s); the right foot steps
down forward beyond the box (5.0-6.0 s), the left follows (6.4-7.4 s);
standing (to 9 s). The pelvis shifts sideways over the stance foot before
each swing. The feet stay level; a stance foot does not move (the legs'
inverse kinematics holds its ankle within :data:`IK_TOLERANCE_M`). Sole
points as :func:`egograph.factors.contacts.sole_points_local`: a foot on
the floor or the box stands with its sole on that surface.

World frame as :mod:`egograph.sim.procedural`: x forward, y left, z up,
metres, floor at z = 0.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.io.retarget import motion_from_body
from egograph.motion import Motion
from egograph.recording import Box
from egograph.sim.procedural import _T, _bump, _fraction, _limb, _ramp

__all__ = ["step_up_motion", "STEP_UP_BOX", "STEP_UP_DURATION_S"]

STEP_UP_DURATION_S = 9.0
"""Length of the motion [s]."""

STEP_UP_BOX = Box(center=np.array([0.55, 0.0, 0.1]), half_extents=np.array([0.25, 0.5, 0.1]))
"""The box stepped on [m]: front face 0.3 m ahead of the start's ankles, top 0.2 m up."""

IK_TOLERANCE_M = 1e-4
"""Largest miss [m] of an ankle's target by the legs' inverse kinematics."""

_J = sk.JOINT_INDEX
_TOP = float(STEP_UP_BOX.center[2] + STEP_UP_BOX.half_extents[2])
_STAND_Z = 0.95  # [m] pelvis height standing on the floor (height 1.75 m), knees a little bent


def _path(t: np.ndarray, start: float, *moves: tuple[float, float, float]) -> np.ndarray:
    """(T,) ``start + sum d * ramp(t, t0, t1)`` over ``moves`` (d, t0, t1)."""
    return start + sum(d * _ramp(t, t0, t1) for d, t0, t1 in moves)


def _ankle_targets(t: np.ndarray, scale: float, ankle_height: float) -> np.ndarray:
    """(T, 2, 3) left and right ankle positions [m], feet level: each foot
    steps up 0.45 m onto the top and later 0.6 m forward down to the floor,
    lifted over the box's edges on the way."""
    y = scale * 0.09
    left_x = _path(t, 0.0, (0.45, 1.25, 2.0), (0.6, 6.45, 7.25))
    left_z = _path(t, ankle_height, (_TOP, 1.0, 1.7), (-_TOP, 6.8, 7.4)) + 0.1 * _bump(t, 1.0, 2.1, 0.45) + 0.06 * _bump(t, 6.4, 7.4, 0.35)
    right_x = _path(t, 0.0, (0.45, 2.75, 3.5), (0.6, 5.05, 5.85))
    right_z = _path(t, ankle_height, (_TOP, 2.5, 3.2), (-_TOP, 5.4, 6.0)) + 0.1 * _bump(t, 2.5, 3.6, 0.45) + 0.06 * _bump(t, 5.0, 6.0, 0.35)
    left = np.column_stack([left_x, np.full_like(t, y), left_z])
    right = np.column_stack([right_x, np.full_like(t, -y), right_z])
    return np.stack([left, right], axis=1)


def _pelvis_path(t: np.ndarray, scale: float) -> np.ndarray:
    """(T, 3) pelvis positions [m]: over the stance foot before each swing,
    up onto the box with the second foot, down with the first foot off it."""
    s = 0.05
    x = _path(t, 0.0, (0.17, 2.0, 2.5), (0.28, 2.5, 3.5), (0.3, 5.0, 6.0), (0.3, 6.4, 7.4))
    y = _path(t, 0.0, (-s, 0.6, 1.0), (2 * s, 2.1, 2.5), (-s, 3.4, 3.8), (s, 4.6, 5.0), (-2 * s, 6.0, 6.4), (s, 7.3, 7.7))
    z = _path(t, _STAND_Z * scale, (-0.03, 0.8, 1.2), (_TOP + 0.03, 2.5, 3.3), (-_TOP - 0.08, 5.2, 6.1), (0.08, 6.6, 7.6))
    return np.column_stack([x, y, z])


def _leg_ankle(model: BodyModel, side: str, p_hip: np.ndarray, a: np.ndarray) -> np.ndarray:
    """(T, 3) ankle positions of a leg whose pelvis is level: hip flexion and
    abduction, knee flexion ``a`` (T, 3) [rad] (the channels of
    :mod:`egograph.sim.procedural`)."""
    R_thigh = _limb(a[:, 0], a[:, 1])
    R_shank = R_thigh @ lie.rot_y(a[:, 2])
    knee = p_hip + R_thigh @ model.offsets[_J[f"{side}_knee"]]
    return knee + R_shank @ model.offsets[_J[f"{side}_ankle"]]


def _leg_angles(model: BodyModel, side: str, p_hip: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(T, 3) hip flexion, abduction and knee flexion [rad] that put the
    ankle at ``target`` (T, 3): damped Gauss-Newton steps of at most 0.2
    rad from a bent knee (the forward-bending branch), central-difference
    Jacobians."""
    a = np.tile([0.15, 0.0, 0.5], (len(target), 1))
    eps = 1e-6
    for _ in range(60):
        r = _leg_ankle(model, side, p_hip, a) - target
        J = np.stack([(_leg_ankle(model, side, p_hip, a + eps * e) - _leg_ankle(model, side, p_hip, a - eps * e)) / (2 * eps) for e in np.eye(3)], axis=-1)
        JtJ = np.swapaxes(J, 1, 2) @ J + 1e-6 * np.eye(3)
        step = np.linalg.solve(JtJ, (np.swapaxes(J, 1, 2) @ r[..., None]))[..., 0]
        a = a - step * np.minimum(1.0, 0.2 / np.maximum(np.abs(step).max(axis=1, keepdims=True), 1e-12))
    miss = float(np.max(np.linalg.norm(_leg_ankle(model, side, p_hip, a) - target, axis=-1)))
    if miss > IK_TOLERANCE_M:
        raise RuntimeError(f"step-up motion: the {side} ankle's target is out of the leg's reach by {miss:.4f} m")
    return a


def step_up_motion(fps: float = 30.0, height: float = 1.75) -> Motion:
    """The step-up motion (module docstring) on the template body of ``height``
    [m] (1.6-1.9 m: the box and the steps' lengths stay as they are), at
    ``fps`` [1/s]; ``Motion.boxes`` holds :data:`STEP_UP_BOX`."""
    if not (fps > 0 and math.isfinite(fps)):
        raise ValueError(f"fps must be positive and finite, got {fps}")
    if not 1.6 <= height <= 1.9:
        raise ValueError(f"the step-up motion is made for bodies of 1.6-1.9 m, got {height}")
    model = BodyModel.template(height)
    scale = height / sk.TEMPLATE_HEIGHT
    n = int(round(STEP_UP_DURATION_S * fps))
    t = np.arange(n) / fps
    ankle_height = 0.08 * scale  # the template's soles lie 0.08 m below the ankles (feet level)
    targets = _ankle_targets(t, scale, ankle_height)
    p_root = _pelvis_path(t, scale)

    R_local = np.broadcast_to(np.eye(3), (n, sk.NUM_BONES, 3, 3)).copy()

    def put(joint: str, R: np.ndarray) -> None:
        R_local[:, _J[joint] - 1] = R

    for i, side in enumerate(("l", "r")):
        p_hip = p_root + model.offsets[_J[f"{side}_hip"]]
        a = _leg_angles(model, side, p_hip, targets[:, i])
        R_thigh = _limb(a[:, 0], a[:, 1])
        R_knee = lie.rot_y(a[:, 2])
        put(f"{side}_hip", R_thigh)
        put(f"{side}_knee", R_knee)
        put(f"{side}_ankle", _T(R_thigh @ R_knee))  # the foot level and facing forward
    lean = np.radians(8.0) * _bump(t, 1.0, 3.6, 0.5) + np.radians(6.0) * _bump(t, 5.0, 7.4, 0.5)
    spine = _fraction(lie.rot_y(lean), 1.0 / 3.0)
    for joint in ("spine1", "spine2", "spine3"):
        put(joint, spine)
    reach = np.radians(12.0) * (_bump(t, 1.0, 3.6, 0.5) + _bump(t, 5.0, 7.4, 0.5))
    for side, sign in (("l", 1.0), ("r", -1.0)):
        put(f"{side}_shoulder", _limb(reach, sign * np.radians(9.0)))
        put(f"{side}_elbow", lie.rot_y(-np.radians(15.0) - reach))
    R_world_head = lie.rot_y(np.radians(25.0) - lean)  # looking down at the box
    neck = _fraction(_T(spine @ spine @ spine) @ R_world_head, 0.5)
    put("neck", neck)
    put("head", neck)
    T_world_pelvis = lie.make_pose(np.broadcast_to(np.eye(3), (n, 3, 3)).copy(), p_root)
    motion = motion_from_body(model, T_world_pelvis, R_local, 1.0 / fps, name="step-up")
    return dataclasses.replace(motion, boxes=(STEP_UP_BOX,))
