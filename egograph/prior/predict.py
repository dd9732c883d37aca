"""The prior's prediction on a problem's frames, attached for the
``learned_prior`` factor family (:mod:`egograph.factors.learned_prior`)."""

from __future__ import annotations

import dataclasses
import logging

import numpy as np

from egograph import lie
from egograph.body.model import BodyModel
from egograph.factors.core import BodyBatch, CalibrationState
from egograph.factors.headset import HeadsetConfig, head_frame
from egograph.factors.learned_prior import LearnedPriorConfig
from egograph.prior import features
from egograph.prior.network import PosePrior, load_prior
from egograph.recording import Estimate, Recording, Rig, Scene
from egograph.solvers.initialise import height_from_headset
from egograph.solvers.problem import JointRotationPrior, Problem, build_problem
from egograph.solvers.state import State

log = logging.getLogger(__name__)


CHUNK_FRAMES = 2048
"""Frames whose inputs and network passes :func:`predict_joint_rotations`
computes at once: their float64 intermediates grow with the frames times
the window (measured on a 10-minute recording, 18,000 frames at once: 610
MB for the inputs and 520 MB more for the networks above the problem's own
650 MB; in these chunks the prediction stays within the 650 MB that reading
the recording peaked at)."""


def predict_joint_rotations(problem: Problem, prior: PosePrior | None = None) -> JointRotationPrior:
    """The prior's joint rotations and sigmas on every frame of ``problem``
    (each from that frame's causal window; ``prior`` None: the shipped
    weights), :data:`CHUNK_FRAMES` frames at a time. PriorInputError for a
    rig the network does not read."""
    prior = load_prior() if prior is None else prior
    m = features.per_frame_measurements(problem)
    T = problem.num_frames
    parts = []
    for start in range(0, max(T, 1), CHUNK_FRAMES):
        frames = np.arange(start, min(start + CHUNK_FRAMES, T))
        parts.append(prior.predict(features.inputs_from_measurements(
            m, problem.stamps_ns, problem.scene.ground_normal, problem.scene.ground_offset, frames=frames
        )))  # fmt: skip
    return JointRotationPrior(np.concatenate([R for R, _ in parts]), np.concatenate([s for _, s in parts]))


def usable_prior(rig: Rig, config: LearnedPriorConfig) -> PosePrior | None:
    """The prior's network where ``config.enabled`` and ``rig`` is one it
    reads (:func:`features.check_rig`); otherwise None (another rig is
    estimated without it, logged)."""
    if not config.enabled:
        return None
    try:
        features.check_rig(rig)
    except features.PriorInputError as exc:
        log.warning("learned prior left out: %s", exc)
        return None
    return load_prior(config.weights)


def prior_fits_scene(scene: Scene) -> bool:
    """Whether the prior was trained for ``scene``: level-floor motion only,
    so not a scene with boxes to stand on (logged), where it made the
    step-up motion's estimates worse offline and in the stream
    (docs/decisions.md "Scene boxes as supports")."""
    if scene.boxes:
        log.warning("learned prior left out: it was trained on level-floor motion; this scene has %d box(es) to stand on",
                    len(scene.boxes))  # fmt: skip
        return False
    return True


def with_learned_prior(problem: Problem, config: LearnedPriorConfig) -> Problem:
    """``problem`` with the prior's prediction when ``config.enabled``; a
    rig the network does not read, a recording without headset poses or one
    whose detections have no depth (:func:`features.detections_without_depth`:
    trained with depth, the network made the offline estimate worse on
    such recordings, README "Without depth") or whose scene has boxes to
    stand on (trained on level-floor motion, it made the step-up motion's
    estimates worse: docs/decisions.md "Scene boxes as supports") is
    estimated without it (logged)."""
    prior = usable_prior(problem.rig, config)
    if prior is None:
        return problem
    if features.detections_without_depth(problem):
        log.warning("learned prior left out: it was trained on detections with depth; this recording's have none")
        return problem
    if not prior_fits_scene(problem.scene):
        return problem
    try:
        prediction = predict_joint_rotations(problem, prior)
    except features.PriorInputError as exc:  # no headset poses
        log.warning("learned prior left out: %s", exc)
        return problem
    return dataclasses.replace(problem, pose_prior=prediction)


def state_from_prediction(problem: Problem, prediction: JointRotationPrior, headset: HeadsetConfig) -> State:
    """The body the prediction alone gives (the ``learned-prior`` benchmark
    row): the template at the headset's height with the predicted joint
    rotations, its root placed so that the head frame
    (:func:`~egograph.factors.headset.head_frame`) has the headset's pose
    (the last reported one held through a dropout):
    ``T_world_pelvis = T_world_head T_pelvis_head^-1``. No calibration is
    estimated (identity mountings)."""
    body = BodyModel.template(height_from_headset(problem, headset))
    T_world_head, _ = features.held_head_poses(problem)
    T = problem.num_frames
    hf = head_frame(BodyBatch(body, np.tile(np.eye(4), (T, 1, 1)), prediction.R_local), headset.p_headseg_head_m, headset.head_frame)
    T_world_pelvis = T_world_head @ lie.invert_pose(lie.make_pose(hf.R_world_head, hf.p_world_head))
    n = len(problem.rig.imus)
    calib = CalibrationState(np.tile(np.eye(3), (n, 1, 1)), np.zeros(n), np.zeros(n))
    return State(T_world_pelvis, prediction.R_local, body.bone_lengths, calib)


def prior_estimate(rec: Recording, prior: PosePrior | None = None, headset: HeadsetConfig = HeadsetConfig()) -> Estimate:
    """The ``learned-prior`` estimate of a recording (:func:`state_from_prediction`)."""
    from egograph.solvers.batch import estimate_from_state

    problem = build_problem(rec)
    return estimate_from_state(problem, state_from_prediction(problem, predict_joint_rotations(problem, prior), headset), "learned-prior")


class StreamingPrior:
    """The prior frame by frame, for the stream: the world-frame
    measurements of the frames of the last ``LAGS_S[-1]`` seconds are kept
    (:func:`features.per_frame_measurements` once per frame), and each new
    frame's inputs are its window's rows (:func:`features.inputs_from_measurements`).
    Causal throughout: a frame before the first headset pose gets no
    prediction (offline it would take the first pose). Detections without
    depth keep it (unlike offline, :func:`with_learned_prior`: measured
    better in the stream, worse offline)."""

    def __init__(self, prior: PosePrior, ground_normal: np.ndarray, ground_offset: float):
        self.prior = prior
        self._ground = (np.asarray(ground_normal, dtype=float), float(ground_offset))
        self._stamps: list[int] = []
        self._rows: list[dict[str, np.ndarray]] = []
        self._last_head: np.ndarray | None = None

    def push(self, newest: Problem) -> tuple[np.ndarray, np.ndarray] | None:
        """The prediction (R_local (23, 3, 3), sigma_rad (23, 3)) of the one
        frame of ``newest`` (a :meth:`Problem.window` of the newest frame), or
        None before the first headset pose."""
        reported = len(newest.headset_frames) > 0
        if reported:
            self._last_head = newest.T_world_head[-1]
        elif self._last_head is None:
            return None
        else:
            newest = dataclasses.replace(newest, headset_frames=np.zeros(1, dtype=np.int64), T_world_head=self._last_head[None])
        row = features.per_frame_measurements(newest)
        row["head_reported"] = np.array([reported])
        stamp = int(newest.stamps_ns[0])
        if self._stamps and self._stamps[-1] == stamp:  # the same frame again (the stream's recovery): replace it
            self._stamps.pop()
            self._rows.pop()
        self._stamps.append(stamp)
        self._rows.append(row)
        horizon = stamp - int(round(features.LAGS_S[-1] * 1e9))
        while len(self._stamps) > 1 and self._stamps[1] <= horizon:  # keep one frame at or before the window's start
            self._stamps.pop(0)
            self._rows.pop(0)
        m = {k: np.concatenate([r[k] for r in self._rows]) for k in row}
        x = features.inputs_from_measurements(m, np.array(self._stamps, dtype=np.int64), *self._ground, frames=[len(self._stamps) - 1])
        R_mean, sigma = self.prior.predict(x)
        return R_mean[0], sigma[0]
