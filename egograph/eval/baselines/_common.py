"""What the visual baselines share: a blinded problem, the headset pose on
every frame, and inverse kinematics of the template body to 3D keypoints.

::

    Recording --blind (no truth)--> build_problem --headset held over gaps--> Problem
    keypoints (T, 15, 3) + weights --fit_body (initialise's IK recipe)--> body, T_world_pelvis, R_local

The IK is the recipe of :func:`egograph.solvers.initialise.initialise`
composed from its own pieces (height from the headset, the root guess, the
head joint and head rotation from the headset) with caller-given keypoint
targets: the baselines differ only in the targets.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np

from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.factors.headset import HeadsetConfig
from egograph.io.retarget import FitResult, fit_configuration
from egograph.recording import Estimate, Recording
from egograph.solvers import initialise as init
from egograph.solvers.problem import Problem, build_problem

log = logging.getLogger(__name__)

HEAD_KEYPOINT = list(sk.KEYPOINTS).index("head")
"""Column of the head keypoint: its joint comes from the headset, not the cameras."""


class BaselineError(ValueError):
    """A recording lacks what a baseline needs (headset poses, cameras, IMUs)."""


def blind(rec: Recording) -> Recording:
    """``rec`` without its truth and any earlier estimate: what a baseline may read."""
    if rec.truth is not None or rec.estimate is not None:
        rec = dataclasses.replace(rec, truth=None, estimate=None)
    return rec


def visual_problem(rec: Recording) -> Problem:
    """The recording's cameras and headset on the estimator's frames, without IMUs.

    The visual baselines use no IMU, so IMU streams are left out before
    :func:`build_problem` (a broken IMU stream cannot stop them). Frames
    without a headset pose get the last pose before them (the first one
    for a leading gap), logged: the detections of those frames are carried
    to the world through that held pose.

    Raises:
        BaselineError: no camera stream, or no headset pose at all (nothing
            carries the detections into the world).
    """
    rec = blind(rec)
    if not rec.keypoints:
        raise BaselineError("recording has no keypoint stream: the visual baselines need cameras")
    if rec.headset is None or len(rec.headset.stamps_ns) == 0:
        raise BaselineError(
            "recording has no headset pose: the visual baselines carry camera detections to the world through it"
        )
    rec = dataclasses.replace(rec, imus={}, rig=dataclasses.replace(rec.rig, imus=()))
    return with_headset_on_every_frame(build_problem(rec))


def with_headset_on_every_frame(problem: Problem) -> Problem:
    """``problem`` with a headset pose on every frame (held over dropouts, see :func:`visual_problem`)."""
    n = problem.num_frames
    if len(problem.headset_frames) == n:
        return problem
    T = np.full((n, 4, 4), np.nan)
    T[problem.headset_frames] = problem.T_world_head
    known = np.zeros(n, dtype=bool)
    known[problem.headset_frames] = True
    log.warning("headset: holding the last pose over %d of %d frames without one", n - int(known.sum()), n)
    T = init._fill_from_nearest_known(T, known)
    return dataclasses.replace(problem, headset_frames=np.arange(n), T_world_head=T)


def body_for(problem: Problem, headset: HeadsetConfig) -> BodyModel:
    """The template body scaled to the height the headset implies (as :func:`init.initialise`)."""
    return BodyModel.template(init.height_from_headset(problem, headset))


def fit_body(
    problem: Problem,
    body: BodyModel,
    keypoints: np.ndarray,
    weights: np.ndarray,
    headset: HeadsetConfig,
    max_iterations: int,
) -> FitResult:
    """Per-frame IK of ``body`` to world keypoints, the recipe of :func:`init.initialise`.

    Args:
        keypoints: (T, 15, 3) target keypoints [m], world; NaN where none.
        weights: (T, 15) non-negative weights (0: no target; the fit's weak
            prior then keeps the joint at the rest pose relative to its parent).
        headset: where the headset sits on the head; the head joint (weight
            4) and the head segment's rotation follow the headset pose, the
            head keypoint's own target is not used (the headset's is better).
        max_iterations: Levenberg-Marquardt iterations per frame.

    Every frame is fitted on its own, from the rest pose at the root guess
    (no temporal model).
    """
    n = problem.num_frames
    head = init.head_joint_positions(problem, headset)
    joints = np.concatenate([sk.KEYPOINT_JOINTS, [sk.JOINT_INDEX["head"]]])
    targets = np.concatenate([keypoints, head[:, None]], axis=1)
    w = np.concatenate([np.asarray(weights, dtype=float), np.isfinite(head[:, :1]) * 4.0], axis=1)
    w[:, HEAD_KEYPOINT] = 0.0
    w[~np.isfinite(targets).all(-1)] = 0.0
    targets = np.nan_to_num(targets)
    height = float(body.height)
    T0 = init._initial_root(targets, w, problem, height)
    R_target = np.tile(np.eye(3), (n, sk.NUM_JOINTS, 1, 1))
    rot_w = np.zeros((n, sk.NUM_JOINTS))
    R_target[problem.headset_frames, sk.JOINT_INDEX["head"]] = problem.T_world_head[:, :3, :3]
    rot_w[problem.headset_frames, sk.JOINT_INDEX["head"]] = init.HEAD_ROTATION_WEIGHT_M
    rest = (T0, np.tile(np.eye(3), (n, sk.NUM_BONES, 1, 1)))
    fit = fit_configuration(
        body, targets, joints=joints, weights=w, R_target=R_target, rotation_weight_m=rot_w,
        init=rest, max_iterations=max_iterations,
    )
    log.info("IK of %d frames: height %.2f m, median RMS %.1f cm", n, height, 100 * float(np.median(fit.rms_m)))
    return fit


def make_estimate(
    method: str,
    problem: Problem,
    body: BodyModel,
    T_world_pelvis: np.ndarray,
    R_local: np.ndarray,
    imu_mountings: dict[str, np.ndarray] | None = None,
    imu_heading_offsets: dict[str, np.ndarray] | None = None,
) -> Estimate:
    """An :class:`Estimate` whose keypoints are the forward kinematics of its configuration."""
    kin = body.forward_kinematics(T_world_pelvis, R_local)
    return Estimate(
        method=method,
        stamps_ns=problem.stamps_ns.copy(),
        q=BodyModel.to_q(T_world_pelvis, R_local),
        keypoints=kin.keypoints(),
        bone_lengths=body.bone_lengths.copy(),
        imu_mountings=dict(imu_mountings or {}),
        imu_heading_offsets=dict(imu_heading_offsets or {}),
    )


def reach_m(body: BodyModel) -> np.ndarray:
    """(15,) length [m] of the kinematic chain from the head joint to each
    keypoint's joint: no body pose puts a keypoint further from the head joint."""
    lengths = np.concatenate([[0.0], body.bone_lengths])  # lengths[j]: bone ending at joint j

    def ancestors(j: int) -> list[int]:
        out = []
        while j >= 0:
            out.append(j)
            j = sk.PARENTS[j]
        return out

    head = ancestors(sk.JOINT_INDEX["head"])
    out = np.empty(len(sk.KEYPOINTS))
    for i, j in enumerate(sk.KEYPOINT_JOINTS):
        chain = ancestors(int(j))
        common = next(a for a in chain if a in head)
        path = [a for a in chain[: chain.index(common)]] + [a for a in head[: head.index(common)]]
        out[i] = float(sum(lengths[a] for a in path))
    return out

