"""The ``triangulate`` baseline: per-frame two-view triangulation of the
detected keypoints, then inverse kinematics; no temporal model (the
dissertation's HG3D-like visual baseline, ``../shared/bench/README.md``).

::

    camera c, frame t: pixel, range, confidence --unproject (fisheye)--> ray * range
        --T_world_head(t) T_head_cam--> p_c (world), information Lambda_c
    both views consistent --> p = (L_1 + L_2)^-1 (L_1 p_1 + L_2 p_2)
    one view          --> p = p_c
    no view           --> previous frame's keypoint, held in the head frame
    keypoints (T, 15, 3) --per-frame IK of the template body--> configuration --FK--> Estimate

Steps, each frame on its own:

1. **One view.** Each reported keypoint of each camera becomes a world point:
   its fisheye ray scaled by the detected range, carried to the world
   through the headset pose and the rig's nominal ``T_head_cam``
   (:func:`egograph.solvers.initialise.detected_points` restricted to that
   camera, without its running median). Ranges beyond ``max_range_m`` are
   dropped. Its uncertainty follows the detector spec of the keypoint
   factors (:class:`~egograph.factors.keypoints.KeypointConfig`): across
   the ray ``sigma_perp = range * sigma_px / f`` [m] (``f`` the mean focal
   length [px]; the angle of a pixel is at most 1/f rad in an equidistant
   fisheye), along it ``sigma_range = max(depth_sigma_rel * range,
   depth_sigma_min_m)``; the detector confidence ``c`` scales the
   information, ``Lambda = c [(I - r r^T) / sigma_perp^2 + r r^T / sigma_range^2]``
   (``r`` the unit ray, world).
2. **Reach.** A point further from the head joint (from the headset pose)
   than the body's chain from the head to that keypoint allows,
   ``reach * (1 + reach_margin) + reach_slack_m``, is not a detection of this
   body and is dropped (gross outliers, mostly).
3. **Two views.** Where both cameras keep a point, they are fused by least
   squares (the information-weighted mean above: the rays' perpendicular
   constraints triangulate across the 14 cm baseline, the ranges constrain
   depth). If the two disagree beyond the chi-square gate ``gate_chi2`` on
   ``(p_1 - p_2)^T (S_1 + S_2)^-1 (p_1 - p_2)`` (``S`` the covariances
   before confidence scaling, 3 dof), one of them is wrong and nothing says
   which: the keypoint counts as unseen in this frame.
4. **Missing.** A keypoint seen in neither view keeps the previous frame's
   position relative to the head (egocentric triangulation lives in the
   cameras' frame; the current headset pose carries it to the world), or,
   before its first detection, that first detection's. A keypoint never
   detected has no target: the IK's prior holds its joint at the template's
   rest pose relative to its parent.
5. **IK.** The template body, scaled to the height the headset implies, is
   fitted to the keypoints frame by frame (:func:`._common.fit_body`, the
   recipe of the solvers' initialisation, rest-pose start, head joint and
   head rotation from the headset). The estimate's keypoints are the
   forward kinematics of that fit, so keypoints and configuration agree.

Degradations (logged): frames without a headset pose use the last known
pose; a frame without any detection is entirely filled as in step 4.
Recordings without a headset stream or without cameras raise
:class:`._common.BaselineError`. IMUs are not read.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import numpy as np

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.eval.baselines import _common
from egograph.factors.headset import HeadsetConfig
from egograph.factors.keypoints import KeypointConfig
from egograph.recording import Estimate, Recording
from egograph.solvers.initialise import InitConfig, _fill_from_nearest_known, detected_points, head_joint_positions
from egograph.solvers.problem import Problem

log = logging.getLogger(__name__)

METHOD = "triangulate"

CHI2_3DOF_999 = 16.27
"""99.9 % quantile of the chi-square distribution with 3 degrees of freedom."""


@dataclass(frozen=True)
class TriangulateConfig:
    """Attributes:
    max_range_m: detections further from their camera are dropped [m]
        (the solvers' initialisation uses the same default).
    sigma_px, depth_sigma_rel, depth_sigma_min_m: the detector spec [px, -, m]
        (defaults: the keypoint factors').
    gate_chi2: two views whose Mahalanobis distance squared exceeds this disagree (3 dof).
    reach_margin: relative slack on the head-to-keypoint reach (body height
        from the headset is approximate) [-].
    reach_slack_m: absolute slack on the reach (measurement noise) [m].
    headset: where the headset sits on the head.
    ik_iterations: Levenberg-Marquardt iterations of the per-frame IK.
    """

    max_range_m: float = InitConfig.max_range_m
    sigma_px: float = KeypointConfig.sigma_px
    depth_sigma_rel: float = KeypointConfig.depth_sigma_rel
    depth_sigma_min_m: float = KeypointConfig.depth_sigma_min_m
    gate_chi2: float = CHI2_3DOF_999
    reach_margin: float = 0.15
    reach_slack_m: float = 0.10
    headset: HeadsetConfig = HeadsetConfig()
    ik_iterations: int = 25

    def __post_init__(self) -> None:
        if not (self.max_range_m > 0 and self.sigma_px > 0 and self.depth_sigma_min_m > 0):
            raise ValueError("TriangulateConfig: max_range_m, sigma_px and depth_sigma_min_m must be > 0")
        if self.depth_sigma_rel < 0 or self.reach_margin < 0 or self.reach_slack_m < 0:
            raise ValueError("TriangulateConfig: depth_sigma_rel, reach_margin and reach_slack_m must be >= 0")
        if not self.gate_chi2 > 0 or self.ik_iterations < 1:
            raise ValueError("TriangulateConfig: gate_chi2 must be > 0 and ik_iterations >= 1")


@dataclass(frozen=True)
class Triangulation:
    """Per-frame 3D keypoints of a problem's frames.

    Attributes:
        p_world: (T, 15, 3) triangulated keypoints [m], world; NaN where not measured.
        cov_world: (T, 15, 3, 3) their covariance [m^2] (confidence-scaled
            information inverted); NaN where not measured.
        measured: (T, 15) bool, triangulated in this frame (steps 1-3).
        views: (T, 15) int, number of camera views fused (0, 1, 2).
        p_filled: (T, 15, 3) keypoints with the missing ones filled (step 4);
            NaN only for keypoints never measured.
    """

    p_world: np.ndarray
    cov_world: np.ndarray
    measured: np.ndarray
    views: np.ndarray
    p_filled: np.ndarray


def _view(
    problem: Problem, camera_index: int, config: TriangulateConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One camera's world points (T, K, 3), confidence (T, K) (0 where unused),
    information (T, K, 3, 3) and unscaled covariance (T, K, 3, 3) (step 1)."""
    data = problem.cameras[camera_index]
    one = dataclasses.replace(problem, cameras=(data,))
    p, conf = detected_points(one, InitConfig(max_range_m=config.max_range_m, median_window=1))
    T_head = problem.T_world_head  # every frame has one (visual_problem)
    centre = (T_head @ data.camera.T_head_cam)[:, :3, 3]  # (T, 3) camera centre, world
    ray = p - centre[:, None]
    rng = np.linalg.norm(ray, axis=-1)
    ok = (conf > 0) & np.isfinite(rng) & (rng > 0)
    r = np.where(ok[..., None], ray / np.where(ok, rng, 1.0)[..., None], 0.0)
    f = 0.5 * (data.camera.K[0, 0] + data.camera.K[1, 1])
    rng = np.where(ok, rng, 1.0)
    sigma_perp = rng * config.sigma_px / f
    sigma_range = np.maximum(config.depth_sigma_rel * rng, config.depth_sigma_min_m)
    rrT = r[..., :, None] * r[..., None, :]
    perp = np.eye(3) - rrT
    info = perp / sigma_perp[..., None, None] ** 2 + rrT / sigma_range[..., None, None] ** 2
    cov = perp * sigma_perp[..., None, None] ** 2 + rrT * sigma_range[..., None, None] ** 2
    conf = np.where(ok, conf, 0.0)
    return np.where(ok[..., None], p, np.nan), conf, info * conf[..., None, None], cov


def triangulate_points(
    problem: Problem, body: BodyModel, config: TriangulateConfig = TriangulateConfig()
) -> Triangulation:
    """Steps 1-4 of the module docstring on every frame of ``problem``.

    Args:
        problem: the recording's cameras and a headset pose on every frame
            (:func:`._common.visual_problem`).
        body: the body whose reach bounds the keypoints (step 2).
    """
    n, K = problem.num_frames, len(sk.KEYPOINTS)
    if len(problem.headset_frames) != n:
        raise _common.BaselineError("triangulate_points needs a headset pose on every frame (use visual_problem)")
    head = head_joint_positions(problem, config.headset)
    limit = _common.reach_m(body) * (1.0 + config.reach_margin) + config.reach_slack_m
    num = np.zeros((n, K, 3))
    info = np.zeros((n, K, 3, 3))
    views = np.zeros((n, K), dtype=int)
    kept = []
    far = 0
    for c in range(len(problem.cameras)):
        p, conf, lam, cov = _view(problem, c, config)
        use = conf > 0
        out = use & (np.linalg.norm(p - head[:, None], axis=-1) > limit)
        far += int(out.sum())
        use &= ~out
        kept.append((np.where(use[..., None], p, np.nan), cov, use))
        num += np.einsum("tkij,tkj->tki", np.where(use[..., None, None], lam, 0.0), np.nan_to_num(p))
        info += np.where(use[..., None, None], lam, 0.0)
        views += use
    # two views that disagree: neither is trusted (step 3)
    disagree = np.zeros((n, K), dtype=bool)
    for a in range(len(kept)):
        for b in range(a + 1, len(kept)):
            pa, Sa, ua = kept[a]
            pb, Sb, ub = kept[b]
            both = ua & ub
            if not both.any():
                continue
            d = np.where(both[..., None], pa - pb, 0.0)
            S = np.where(both[..., None, None], Sa + Sb, np.eye(3))
            m2 = np.einsum("tki,tki->tk", d, np.linalg.solve(S, d[..., None])[..., 0])
            disagree |= both & (m2 > config.gate_chi2)
    measured = (views > 0) & ~disagree
    safe_info = np.where(measured[..., None, None], info, np.eye(3))
    cov_world = np.linalg.inv(safe_info)
    p_world = np.einsum("tkij,tkj->tki", cov_world, num)
    p_world[~measured] = np.nan
    cov_world[~measured] = np.nan
    views = np.where(measured, views, 0)
    log.info(
        "triangulated %d frames: %.0f%% of keypoints in two views, %.0f%% in one, %.0f%% in none "
        "(%d views beyond reach, %d two-view disagreements dropped)",
        n, 100 * np.mean(views == 2), 100 * np.mean(views == 1), 100 * np.mean(views == 0), far, int(disagree.sum()),
    )
    silent = ~measured.any(axis=1)
    if silent.any():
        log.warning(
            "%d of %d frames have no triangulated keypoint: filled from the previous frame", int(silent.sum()), n
        )
    return Triangulation(p_world, cov_world, measured, views, fill_from_previous(problem, p_world, measured))


def fill_from_previous(problem: Problem, p_world: np.ndarray, measured: np.ndarray) -> np.ndarray:
    """(T, 15, 3) keypoints with each unmeasured one replaced by its previous
    measured position in the head frame (its first one before that), carried
    to the world by the current headset pose (step 4); NaN where never measured."""
    T_head = problem.T_world_head
    T_head_world = lie.invert_pose(T_head)
    p_head = np.einsum("tij,tkj->tki", T_head_world[:, :3, :3], p_world) + T_head_world[:, None, :3, 3]
    filled = np.full_like(p_head, np.nan)
    for k in range(p_head.shape[1]):
        if measured[:, k].any():
            filled[:, k] = _fill_from_nearest_known(p_head[:, k], measured[:, k])
        elif k != _common.HEAD_KEYPOINT:  # the head joint comes from the headset anyway
            log.warning("keypoint %s is never triangulated: its joint stays at the rest pose", sk.KEYPOINTS[k])
    return np.einsum("tij,tkj->tki", T_head[:, :3, :3], filled) + T_head[:, None, :3, 3]


def run(rec: Recording, config: TriangulateConfig = TriangulateConfig()) -> Estimate:
    """The ``triangulate`` estimate of a recording (module docstring); reads no truth."""
    problem = _common.visual_problem(rec)
    body = _common.body_for(problem, config.headset)
    tri = triangulate_points(problem, body, config)
    weights = np.isfinite(tri.p_filled).all(-1).astype(float)
    fit = _common.fit_body(problem, body, tri.p_filled, weights, config.headset, config.ik_iterations)
    return _common.make_estimate(METHOD, problem, body, fit.T_world_pelvis, fit.R_local)
