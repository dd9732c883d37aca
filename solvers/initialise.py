"""A first guess of the body for the solvers: per-frame 3D keypoints from
the detections, then inverse kinematics of the template body.

1. Each reported keypoint of each camera gives a 3D point: its ray
   (fisheye unprojection) scaled by the detected range, carried to the world
   through the measured headset pose and the nominal rig. Two cameras are
   merged by confidence; a point further than ``max_range_m`` from the head
   is dropped, and a running median over frames removes isolated outliers.
2. The head joint follows from the headset pose. A frame without one (a
   dropout, or a spike :func:`~egograph.solvers.problem.build_problem` left
   out) and without a pelvis detection starts below the head of the
   nearest earlier frame that has one.
3. Keypoints not seen in a frame stay unconstrained there: the fit's weak
   prior keeps those joints near the rest pose (limbs hanging), which is a
   safer start than a stale or false detection.
4. :func:`egograph.io.retarget.fit_configuration` fits the template body
   (bone lengths scaled to the height implied by the headset) to the points.
5. The upper arms and thighs turn about their own axes so that a bent
   elbow or knee bends in its hinge plane (:func:`turn_to_hinge_planes`);
   the forearms and shanks keep their rotations.
6. Each IMU segment takes the twist about its own axis of its IMU (which
   the keypoints cannot see; :func:`twist_segments_to_imus`), and the IMU
   mountings and headings are the ones that best explain the measured
   orientations under the calibration prior (:func:`initial_calibration`).
7. Where the feet of that first guess hover clear of the floor, its thighs
   and shanks are lengthened until it stands (:func:`legs_to_the_floor`):
   the template's leg proportions are not the wearer's, and where the
   cameras never see the legs nothing else would tell the solver, whose
   contacts start only at soles near the floor.

Without any detection or headset pose but with an IMU on the root segment
(an IMU-only recording, :mod:`egograph.solvers.problem`),
:func:`initialise_from_imus` makes the first guess from the IMUs alone:

1. every IMU's orientation through its nominal mounting (identity: the
   sensor frame is the segment frame) gives its segment's rotation; the root
   IMU's world is the estimate's world (its heading 0);
2. each other IMU's heading relative to the root is the circular mean over
   the frames of the yaw between its segment's forward (x) axis and the
   pelvis's, both projected on the floor: in the rest pose every segment
   faces the pelvis's way, and walking swings the legs in the pelvis's
   sagittal plane;
3. a segment without an IMU takes the midpoint rotation between its parent
   and its primary child when the child has one (a thigh between pelvis and
   shank), otherwise its parent's (rest relative to the parent);
4. the root position follows the feet (legged odometry): in each frame the
   stance foot stands still on the floor, which moves the root
   horizontally, and the lowest sole point touches the floor, which sets its
   height; the walk starts at the world origin. The stance foot is the one
   whose leg turns slower, by the angular speed of the most distal IMU on
   each leg (foot, shank or thigh): in walking the swinging shank turns
   several times faster than the one in stance, the classic gyroscope gait
   event cue. The kinematics alone would be a poor judge: which sole is
   lower depends on millimetres of leg length, which the nominal mountings'
   tilt errors change by more. Without an IMU on both legs, the lower sole
   is taken.
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass

import numpy as np

from egograph import camera as cam
from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.limits import HINGE_LIMITS, hinge_angles
from egograph.body.model import BodyModel
from egograph.factors.contacts import sole_point_supports, sole_points_local
from egograph.factors.core import CalibrationState
from egograph.factors.headset import HeadsetConfig
from egograph.factors.imu_orientation import CalibrationPriorConfig
from egograph.io.retarget import fit_configuration
from egograph.solvers.state import State

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class InitConfig:
    """Attributes:
    max_range_m: detections further from the camera are ignored [m].
    median_window: frames of the running median on each keypoint track (odd).
    start_from_learned_prior: where the problem carries the learned prior's
        prediction, the inverse kinematics starts from its joint rotations
        instead of the rest pose (the joints no target reaches stay there).
    support_percentile: :func:`legs_to_the_floor` puts this percentile over
        the frames of the lowest sole point's height on the floor [%] (a low
        one: the frames of standing on a straight leg; None: the template's
        legs as they are), where that percentile is above ``support_gate_m``.
    support_gate_m: the height [m] above which it does so: 5 cm, the
        contact decision's 3 cm plus four of its widths (a sole there weighs
        under 2 % as planted): a first guess above it in nine frames of ten
        has next to none where a contact could start.
    support_scale_bounds: the least and the most it scales the legs by [-]
        (at least 1: :func:`legs_to_the_floor` says why it never shortens them).
    flex_clear_bends: :func:`turn_to_hinge_planes` turns a clearly bent
        elbow or knee that the IK bent backwards to the flexion side. Off
        here: the solve over every frame recovers from such a guess (and
        measured mixed with the rule); the stream's first frame, which does
        not, has it on (docs/decisions.md "The stream's leg calibrations").
    """

    max_range_m: float = 2.5
    median_window: int = 5
    start_from_learned_prior: bool = True
    support_percentile: float | None = 10.0
    support_gate_m: float = 0.05
    support_scale_bounds: tuple[float, float] = (1.0, 1.25)
    flex_clear_bends: bool = False


def detected_points(problem, config: InitConfig = InitConfig()) -> tuple[np.ndarray, np.ndarray]:
    """(T, 15, 3) world keypoints [m] from the detections, and (T, 15) weights."""
    T = problem.num_frames
    acc = np.zeros((T, len(sk.KEYPOINTS), 3))
    wsum = np.zeros((T, len(sk.KEYPOINTS)))
    T_head = np.full((T, 4, 4), np.nan)
    T_head[problem.headset_frames] = problem.T_world_head
    for data in problem.cameras:
        c = data.camera
        rays = cam.unproject(c.K, c.D, np.nan_to_num(data.pixels))  # (F, K, 3)
        p_cam = rays * data.depth[..., None]
        T_wc = T_head[data.frames] @ c.T_head_cam
        p_world = np.einsum("fij,fkj->fki", T_wc[:, :3, :3], p_cam) + T_wc[:, None, :3, 3]
        ok = data.visible & np.isfinite(p_world).all(-1) & (data.depth < config.max_range_m)
        w = np.where(ok, data.confidence, 0.0)
        acc[data.frames] += np.nan_to_num(p_world) * w[..., None]
        wsum[data.frames] += w
    with np.errstate(invalid="ignore", divide="ignore"):
        points = acc / wsum[..., None]
    points[wsum == 0] = np.nan
    return _running_median(points, config.median_window), wsum


def _running_median(points: np.ndarray, window: int) -> np.ndarray:
    """Per-keypoint running median over frames, ignoring NaN (isolated outliers)."""
    half = window // 2
    pad = np.pad(points, ((half, half), (0, 0), (0, 0)), constant_values=np.nan)
    stack = np.stack([pad[i:i + len(points)] for i in range(window)])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN windows stay NaN
        med = np.nanmedian(stack, axis=0)
    return np.where(np.isfinite(points), med, np.nan)


def head_joint_positions(problem, headset: HeadsetConfig) -> np.ndarray:
    """(T, 3) head joint positions [m] implied by the headset (NaN without one)."""
    out = np.full((problem.num_frames, 3), np.nan)
    if len(problem.headset_frames):
        R = problem.T_world_head[:, :3, :3]
        out[problem.headset_frames] = problem.T_world_head[:, :3, 3] - R @ np.asarray(headset.p_headseg_head_m)
    return out


def height_from_headset(problem, headset: HeadsetConfig, default_m: float = sk.TEMPLATE_HEIGHT) -> float:
    """Body height [m] that puts the template's head joint at the headset's
    90th-percentile height above the floor, or above the top of a scene box
    the head is over (:meth:`~egograph.recording.Scene.support_offsets`;
    the default without a headset)."""
    head = head_joint_positions(problem, headset)
    if not np.isfinite(head).any():
        return default_m
    rest = BodyModel.template()
    from egograph.body.geometry import rest_pose_root_height

    head_height_template = rest_pose_root_height(rest) + rest.rest_joint_positions()[sk.JOINT_INDEX["head"], 2]
    z = np.nanpercentile(problem.scene.support_heights(head), 90)  # standing tall most of the time
    height = float(np.clip(default_m * z / head_height_template, 1.3, 2.2))
    return height


def initialise(
    problem,
    headset: HeadsetConfig,
    config: InitConfig = InitConfig(),
    calibration_prior: CalibrationPriorConfig = CalibrationPriorConfig(),
) -> State:
    """First guess of every unknown (module docstring); ``calibration_prior``
    is the solver's, which :func:`initial_calibration` leans on."""
    if root_imu_data(problem) is not None and not problem.cameras and len(problem.headset_frames) == 0:
        return initialise_from_imus(problem, headset, calibration_prior)
    height = height_from_headset(problem, headset)
    body = BodyModel.template(height)
    points, weights = detected_points(problem, config)
    head = head_joint_positions(problem, headset)
    joints = np.concatenate([sk.KEYPOINT_JOINTS, [sk.JOINT_INDEX["head"]]])
    targets = np.concatenate([points, head[:, None]], axis=1)
    w = np.concatenate([(weights > 0).astype(float), np.isfinite(head[:, :1]).astype(float) * 4.0], axis=1)
    # the head keypoint is the head joint: keep only the headset's version
    w[:, list(sk.KEYPOINTS).index("head")] = 0.0
    targets = np.nan_to_num(targets)  # weight 0 where missing: the fit's prior holds those joints near rest
    T0 = _initial_root(targets, w, problem, height)
    # the head segment turns with the headset (its frame is the head frame up to the neck's lean)
    R_target = np.tile(np.eye(3), (problem.num_frames, sk.NUM_JOINTS, 1, 1))
    rot_w = np.zeros((problem.num_frames, sk.NUM_JOINTS))
    R_target[problem.headset_frames, sk.JOINT_INDEX["head"]] = problem.T_world_head[:, :3, :3]
    rot_w[problem.headset_frames, sk.JOINT_INDEX["head"]] = HEAD_ROTATION_WEIGHT_M
    R0 = np.tile(np.eye(3), (problem.num_frames, sk.NUM_BONES, 1, 1))
    if config.start_from_learned_prior and problem.pose_prior is not None:
        R0 = problem.pose_prior.R_local.copy()
    fit = fit_configuration(
        body, targets, joints=joints, weights=w, R_target=R_target, rotation_weight_m=rot_w, init=(T0, R0), max_iterations=25
    )
    log.info("initialised %d frames: height %.2f m, IK RMS %.1f cm", problem.num_frames, height, 100 * np.nanmedian(fit.rms_m))
    R_local = turn_to_hinge_planes(body, fit.R_local, config.flex_clear_bends)
    kin = body.forward_kinematics(fit.T_world_pelvis, R_local)
    # the first calibration only gives the headings the twists are taken with
    calib = initial_calibration(problem, kin.R_world_seg, calibration_prior)
    R_local = twist_segments_to_imus(problem, body, R_local, kin.R_world_seg, calib)
    kin = body.forward_kinematics(fit.T_world_pelvis, R_local)
    calib = initial_calibration(problem, kin.R_world_seg, calibration_prior)
    _log_calibration(problem, calib)
    lengths = legs_to_the_floor(body, fit.T_world_pelvis, R_local, problem.scene, config)
    return State(fit.T_world_pelvis, R_local, lengths, calib)


LEG_BONES = tuple(sk.BONE_NAMES.index(f"{s}_{a}->{s}_{b}") for s in "lr" for a, b in (("hip", "knee"), ("knee", "ankle")))
"""The thighs and shanks (bone indices), which :func:`legs_to_the_floor` scales."""


def legs_to_the_floor(body: BodyModel, T_world_pelvis: np.ndarray, R_local: np.ndarray, scene, config: InitConfig) -> np.ndarray:
    """(23,) bone lengths [m]: ``body``'s, with its thighs and shanks scaled
    by one factor ``s`` so that the first guess stands on the floor where it
    hovers clear of every contact.

    With ``h_t`` the lowest of the eight sole points' heights above the
    floor in frame t and ``h`` its ``support_percentile``-th percentile over
    the frames (frame t*): if ``h > support_gate_m``, ``s <- s (1 + h / e)``
    with ``e`` the hip's height above the ankle in t* (the legs' vertical
    extent that ``s`` scales), three times, ``s`` kept within
    ``support_scale_bounds``; otherwise ``s = 1``.

    Why: the template's legs are 0.228 of the body height each (thigh,
    shank); the Bandai performers' are 0.25-0.27 at the same head height,
    9 cm longer together. Where the cameras never see the knees and ankles,
    the first guess's feet hover that high, no contact is ever inferred (a
    sole counts from 3 cm), and the solve keeps the short legs
    (egovip-realistic raise-up-left-hand, seed 15: sole height in contact
    94 mm, MPJPE 4.62 cm; 1.1 mm and 3.18 cm with this). Below the gate the
    solve brings the feet down itself from the frames whose soles come
    within reach, and lengthening those legs too made the ideal profile's
    estimates a little worse; nor are legs ever shortened: a first guess
    with its soles in the floor still has its contacts, and its pose is as
    likely wrong as its lengths (``docs/decisions.md`` "Legs that reach the
    floor")."""
    lengths = body.bone_lengths.copy()
    if config.support_percentile is None or T_world_pelvis.shape[0] == 0:
        return lengths
    n, _ = scene.floor_plane()
    lo, hi = config.support_scale_bounds
    hip_ankle = np.array([sk.JOINT_INDEX["l_hip"], sk.JOINT_INDEX["l_ankle"]])
    scale, before = 1.0, None
    for _ in range(3):
        scaled = lengths.copy()
        scaled[list(LEG_BONES)] *= scale
        legs = body.with_bone_lengths(scaled)
        kin = legs.forward_kinematics(T_world_pelvis, R_local)
        segments, p_seg = sole_points_local(legs)
        p_sole = kin.points(segments, p_seg)
        lowest = (p_sole @ n - sole_point_supports(p_sole, scene)).min(axis=-1)  # (T,)
        t = int(np.argsort(lowest)[min(int(len(lowest) * config.support_percentile / 100.0), len(lowest) - 1)])
        if before is None:
            before = float(lowest[t])
            if before <= config.support_gate_m:
                return lengths
        hip, ankle = kin.points(hip_ankle, np.zeros((2, 3)))[t]
        extent = max(float((hip - ankle) @ n), 0.3)
        scale = float(np.clip(scale * (1.0 + lowest[t] / extent), lo, hi))
    lengths[list(LEG_BONES)] *= scale
    log.info("legs scaled by %.3f to stand on the floor (the lowest sole's %g-th percentile was %.1f mm up)", scale, config.support_percentile, 1e3 * before)
    return lengths


HINGE_BEND_SINES = (np.sin(np.deg2rad(5.0)), np.sin(np.deg2rad(20.0)))
"""Sines of the bend below which a hinge's plane is not used, and above which
it is used in full, by :func:`turn_to_hinge_planes` (in between: a share)."""


def turn_to_hinge_planes(body: BodyModel, R_local: np.ndarray, flex_clear_bends: bool = False) -> np.ndarray:
    """(T, 23, 3, 3) joint rotations with each hinge's parent segment (upper
    arm, thigh) turned about its own long axis ``a_p`` so that the child bone
    bends in the hinge plane: its direction ``d = R_hinge a`` (parent frame)
    points along ``m = n x a_p`` (forward at the elbow, backward at the knee,
    ``n`` the hinge axis of :data:`egograph.body.limits.HINGE_LIMITS`), or
    against it for a hyperextended joint. The parent takes ``Exp(b a_p)`` and
    the hinge ``Exp(-b a_p)`` on the other side, so the child segment and
    everything below it keep their world rotations; ``b`` is the angle from
    ``m`` to ``d``'s part normal to ``a_p``, used in full where the bend is
    clear (:data:`HINGE_BEND_SINES`) and not at all for a nearly straight
    limb, whose plane the keypoints do not show. The IK's rest prior alone
    would leave the parent's twist wherever the fit started. With
    ``flex_clear_bends`` a clear bend also takes the flexion side (``m``
    itself): bent by 20 deg or more it cannot be a hyperextension the
    limits allow (5 deg), so the bend is the IK's, not the body's
    (:attr:`InitConfig.flex_clear_bends`)."""
    R_local = R_local.copy()
    lo, hi = HINGE_BEND_SINES
    for lim in HINGE_LIMITS:
        j, parent = lim.joint, sk.PARENTS[lim.joint]
        a_p = body.bone_directions[j - 1]
        m = np.cross(lim.axis, a_p)
        d = R_local[:, j - 1] @ body.bone_directions[sk.PRIMARY_CHILD[j] - 1]
        d_perp = d - np.outer(d @ a_p, a_p)
        b = np.arctan2(np.cross(m, d_perp) @ a_p, d_perp @ m)
        share = np.clip((np.linalg.norm(d_perp, axis=-1) - lo) / (hi - lo), 0.0, 1.0)
        plane = (b + np.pi / 2) % np.pi - np.pi / 2  # the plane, not the side: hyperextension keeps it
        b = np.where(flex_clear_bends & (share >= 1.0), b, plane)
        turn = lie.so3_exp((share * b)[:, None] * a_p)
        R_local[:, parent - 1] = R_local[:, parent - 1] @ turn
        R_local[:, j - 1] = np.swapaxes(turn, -1, -2) @ R_local[:, j - 1]
    return R_local


def twist_segments_to_imus(
    problem, body: BodyModel, R_local: np.ndarray, R_world_seg: np.ndarray, calib: CalibrationState
) -> np.ndarray:
    """(T, 23, 3, 3) joint rotations with each IMU segment turned about its
    own long axis to the IMU's twist.

    Keypoints do not see a forearm's or shank's turn about itself (the wrist
    and ankle lie on the axis), so the IK leaves it arbitrary, and the first
    mountings absorbed it: measured on the benchmark clips, first wrist
    mountings of 20-178 deg for true ones of 5-20 deg, which the smoother
    could not undo. Here, in each frame with a sample, the segment takes the
    twist of the IMU's orientation through an identity mounting (the prior's
    centre) and the first heading: ``R_world_seg <- R_world_seg Exp(a tau)``
    with ``a`` the segment's long axis and ``tau`` the twist of
    ``R_world_seg^T Rz(-h) R_world_sensor`` about it. Its direction (from the
    keypoints) is kept; the children turn with it. Root IMUs are left alone
    (the root's heading comes from the headset).
    """
    R_local = R_local.copy()
    for imu in problem.imus:
        if imu.segment == 0 or len(imu.frames) == 0:
            continue
        axis = body.bone_directions[sk.PRIMARY_CHILD[imu.segment] - 1]
        R_target = lie.rot_z(-calib.heading[imu.index]) @ imu.R_world_sensor
        R_rel = np.swapaxes(R_world_seg[imu.frames, imu.segment], -1, -2) @ R_target
        tau = hinge_angles(R_rel, axis)[0]
        R_local[imu.frames, imu.segment - 1] = R_local[imu.frames, imu.segment - 1] @ lie.so3_exp(tau[:, None] * axis)
    return R_local


HEAD_ROTATION_WEIGHT_M = 0.3
"""Weight [m/rad] of the headset's orientation on the head segment in the IK."""

HEADING_GRID = np.deg2rad(np.arange(-60.0, 61.0, 2.5))
"""Candidate heading offsets [rad] tried by :func:`initial_calibration`: the
IMUs' headings are reset at start-up (dissertation eq. 2.15), leaving errors
of tens of degrees, not arbitrary ones."""

INITIAL_SEGMENT_SIGMA_RAD = float(np.deg2rad(10.0))
"""Typical error [rad] of the first guess's segment rotations (IK on
triangulated keypoints, no twist information): the scale of the misfit term
in :func:`initial_calibration`."""


def initial_calibration(
    problem, R_world_seg: np.ndarray, prior: CalibrationPriorConfig = CalibrationPriorConfig()
) -> CalibrationState:
    """IMU mountings and headings that best explain the measured orientations
    given the initial segment rotations (T, 24, 3, 3).

    For each candidate heading h the mounting ``M_h`` is the chordal mean of
    ``R_world_seg^T Rz(-h) R_world_sensor`` over frames, and the candidate
    scores

        misfit(h) / INITIAL_SEGMENT_SIGMA_RAD^2 + angle(M_h)^2 / sigma_mounting^2 + h^2 / sigma_heading^2

    with ``misfit`` the mean squared angle [rad^2] of the frames about
    ``M_h`` (``(3 - ||mean||_F^2) / 2`` for small angles) and the sigmas of
    the calibration prior; the lowest score wins. The prior terms decide
    where the data cannot: a vertical shank turned about itself is
    indistinguishable from a heading offset (``Rz(h) R = R Rz(h)``), so
    without them the choice along that valley would be arbitrary, tens of
    degrees from the truth. Mountings start at identity for IMUs without samples.
    """
    n_imu = len(problem.rig.imus)
    R_mount = np.tile(np.eye(3), (n_imu, 1, 1))
    heading = np.zeros(n_imu)
    for imu in problem.imus:
        if len(imu.frames) == 0:
            continue
        R_seg = R_world_seg[imu.frames, imu.segment]  # (F, 3, 3)
        Rz = lie.rot_z(-HEADING_GRID)  # (H, 3, 3)
        M = np.swapaxes(R_seg, -1, -2)[None] @ Rz[:, None] @ imu.R_world_sensor[None]  # (H, F, 3, 3)
        mean = M.mean(axis=1)
        misfit = np.maximum(3.0 - np.sum(mean.reshape(len(HEADING_GRID), -1) ** 2, axis=1), 0.0) / 2.0
        candidates = lie.project_to_rotation(mean)
        score = (
            misfit / INITIAL_SEGMENT_SIGMA_RAD**2
            + lie.rotation_angle(candidates) ** 2 / prior.sigma_mounting_rad**2
            + HEADING_GRID**2 / prior.sigma_heading_rad**2
        )
        best = int(np.argmin(score))
        heading[imu.index] = HEADING_GRID[best]
        R_mount[imu.index] = candidates[best]
    return CalibrationState(R_mount, heading)


def _log_calibration(problem, calib: CalibrationState) -> None:
    for imu in problem.imus:
        if len(imu.frames):
            log.info(
                "IMU %s: initial heading %.0f deg, mounting %.1f deg from nominal",
                imu.name, np.rad2deg(calib.heading[imu.index]), np.rad2deg(lie.rotation_angle(calib.R_seg_imu[imu.index])),
            )


def _fill_from_nearest_known(values: np.ndarray, known: np.ndarray) -> np.ndarray:
    """(T, ...) ``values`` with each unknown row replaced by the last known
    row before it (the first known row for a leading gap)."""
    seen = np.nonzero(known)[0]
    if len(seen) == 0:
        return values
    idx = np.maximum.accumulate(np.where(known, np.arange(len(known)), 0))
    idx[: seen[0]] = seen[0]
    return values[idx]


def _initial_root(targets: np.ndarray, w: np.ndarray, problem, height: float) -> np.ndarray:
    """Root poses at the pelvis (or below the head joint), turned to the
    headset's heading (or, without a headset, to the hips' normal)."""
    n = problem.num_frames
    K = list(sk.KEYPOINTS)
    pelvis, lh, rh, head = K.index("pelvis"), K.index("l_hip"), K.index("r_hip"), targets.shape[1] - 1
    T = np.tile(np.eye(4), (n, 1, 1))
    has_pelvis = w[:, pelvis] > 0
    # a frame without a headset pose (a dropout, a spike left out by build_problem)
    # starts below the nearest earlier one's head, not at the world's origin
    head_at = _fill_from_nearest_known(targets[:, head], w[:, head] > 0)
    below_head = head_at - [0, 0, 0.6 * height / sk.TEMPLATE_HEIGHT]
    T[:, :3, 3] = np.where(has_pelvis[:, None], targets[:, pelvis], below_head)
    left = targets[:, lh] - targets[:, rh]
    yaw = np.arctan2(left[:, 1], left[:, 0]) - np.pi / 2
    if len(problem.headset_frames):
        fwd = np.full((n, 3), np.nan)
        fwd[problem.headset_frames] = problem.T_world_head[:, :3, 0]
        fwd = _fill_from_nearest_known(fwd, np.isfinite(fwd[:, 0]))
        yaw = np.arctan2(fwd[:, 1], fwd[:, 0])
    T[:, :3, :3] = lie.rot_z(np.nan_to_num(yaw))
    return T


# --------------------------------------------------------------------------
# IMU-only recordings
# --------------------------------------------------------------------------


def root_imu_data(problem):
    """The first IMU of ``problem`` on the root segment with samples (None if none)."""
    for imu in problem.imus:
        if imu.segment == 0 and len(imu.frames) > 0:
            return imu
    return None


def _imu_rotations_on_all_frames(problem, imu) -> np.ndarray:
    """(T, 3, 3) measured ``R_world_sensor`` of ``imu``; frames without a
    sample take the nearest earlier one (the first for a leading gap)."""
    R = np.tile(np.eye(3), (problem.num_frames, 1, 1))
    known = np.zeros(problem.num_frames, dtype=bool)
    R[imu.frames] = imu.R_world_sensor
    known[imu.frames] = True
    return _fill_from_nearest_known(R, known)


def _floor_yaw(R_world_seg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T,) yaw [rad] of the segments' x axes projected on the floor, and (T,)
    the length of that projection (0 where x is vertical)."""
    x = R_world_seg[:, :, 0]
    return np.arctan2(x[:, 1], x[:, 0]), np.hypot(x[:, 0], x[:, 1])


def relative_heading(R_world_seg: np.ndarray, R_world_root: np.ndarray) -> float:
    """Heading [rad] of segment rotations (T, 3, 3) relative to the root's
    (T, 3, 3): circular mean over frames of the difference of their floor
    yaws, each frame weighted by how horizontal both x axes are."""
    yaw_s, w_s = _floor_yaw(R_world_seg)
    yaw_r, w_r = _floor_yaw(R_world_root)
    w = w_s * w_r
    d = yaw_s - yaw_r
    return float(np.arctan2(np.sum(w * np.sin(d)), np.sum(w * np.cos(d))))


def _midpoint(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """(T, 3, 3) geodesic midpoint of rotations ``R_a`` and ``R_b`` (T, 3, 3)."""
    return R_a @ lie.so3_exp(0.5 * lie.so3_log(np.swapaxes(R_a, -1, -2) @ R_b))


def _segment_rotations_from_imus(problem) -> tuple[np.ndarray, dict[int, float], set[int]]:
    """(T, 24, 3, 3) world segment rotations from the IMUs (module docstring,
    steps 1 to 3), the heading [rad] found for each IMU index used, and the
    segments that have an IMU."""
    root = root_imu_data(problem)
    R_root = _imu_rotations_on_all_frames(problem, root)
    measured: dict[int, np.ndarray] = {0: R_root}
    headings = {root.index: 0.0}
    for imu in problem.imus:
        if imu.segment in measured or len(imu.frames) == 0:
            continue  # one IMU per segment: the first in rig order
        R = _imu_rotations_on_all_frames(problem, imu)
        h = relative_heading(R, R_root)
        measured[imu.segment] = lie.rot_z(-h) @ R
        headings[imu.index] = h
    R_world_seg = np.empty((problem.num_frames, sk.NUM_JOINTS, 3, 3))
    for j in range(sk.NUM_JOINTS):  # parents come before their children
        if j in measured:
            R_world_seg[:, j] = measured[j]
            continue
        R_parent = R_world_seg[:, sk.PARENTS[j]]
        child = sk.PRIMARY_CHILD.get(j)
        R_world_seg[:, j] = _midpoint(R_parent, measured[child]) if child in measured else R_parent
    return R_world_seg, headings, set(measured)


LEG_SEGMENTS: tuple[tuple[str, ...], tuple[str, ...]] = (("l_foot", "l_shank", "l_thigh"), ("r_foot", "r_shank", "r_thigh"))
"""Segments of the left and right leg, distal first: the stance cue uses the first with an IMU."""


def stance_from_imus(problem, R_world_seg: np.ndarray, measured: set[int]) -> np.ndarray | None:
    """(T,) index (0 left, 1 right) of the stance foot in each frame: the leg
    whose most distal IMU turns slower (module docstring, step 4); None
    without an IMU on each leg or with a single frame."""
    cue = [next((sk.SEGMENT_INDEX[s] for s in leg if sk.SEGMENT_INDEX[s] in measured), None) for leg in LEG_SEGMENTS]
    if None in cue or problem.num_frames < 2:
        return None
    speed = []
    for seg in cue:
        R = R_world_seg[:, seg]
        w = lie.rotation_angle(np.swapaxes(R[:-1], -1, -2) @ R[1:]) / problem.dt_s  # (T-1,) [rad/s]
        speed.append(np.concatenate([w[:1], w]))  # frame t: the interval (t-1, t); frame 0 the first
    return (speed[1] < speed[0]).astype(int)


def _legged_odometry(
    problem, body: BodyModel, R_world_pelvis: np.ndarray, R_local: np.ndarray, stance: np.ndarray | None
) -> np.ndarray:
    """(T, 3) root positions [m] that keep the stance foot still on the floor
    (module docstring, step 4); ``stance`` (T,) the stance foot of each
    frame, or None for the foot with the lowest sole point."""
    from egograph.factors.contacts import sole_points_local

    n = problem.num_frames
    segments, p_seg = sole_points_local(body)
    kin = body.forward_kinematics(lie.make_pose(R_world_pelvis, np.zeros((n, 3))), R_local)
    p_rel = kin.points(segments, p_seg).reshape(n, 2, -1, 3)  # sole points with the root at the origin
    normal, offset = problem.scene.floor_plane()
    height = p_rel @ normal  # (T, 2, P) relative to the root
    if stance is None:
        stance = np.argmin(height.min(axis=-1), axis=1)
    centre = p_rel[np.arange(n), stance].mean(axis=1)  # (T, 3) that foot's sole centre
    p_root = np.zeros((n, 3))
    if n > 1:
        # the stance foot of frame t stands still from t-1 to t
        prev = p_rel[np.arange(n - 1), stance[1:]].mean(axis=1)
        step = -(centre[1:] - prev)
        step -= (step @ normal)[:, None] * normal
        p_root[1:] = np.cumsum(step, axis=0)
    p_root += (offset - height.min(axis=(1, 2)))[:, None] * normal
    return p_root


def initialise_from_imus(
    problem, headset: HeadsetConfig, calibration_prior: CalibrationPriorConfig = CalibrationPriorConfig()
) -> State:
    """First guess of an IMU-only recording (module docstring): the template
    body at the default height (no headset to scale it), segment rotations
    from the IMUs, root positions by legged odometry, then the IMU
    calibrations that explain the measured orientations (:func:`initial_calibration`)."""
    height = height_from_headset(problem, headset)
    body = BodyModel.template(height)
    R_world_seg, headings, measured = _segment_rotations_from_imus(problem)
    parents = np.array(sk.PARENTS[1:])
    R_local = np.swapaxes(R_world_seg[:, parents], -1, -2) @ R_world_seg[:, 1:]
    R_root = R_world_seg[:, 0]
    p_root = _legged_odometry(problem, body, R_root, R_local, stance_from_imus(problem, R_world_seg, measured))
    T_world_pelvis = lie.make_pose(R_root, p_root)
    span = np.linalg.norm(p_root[-1, :2] - p_root[0, :2])
    log.info(
        "initialised %d frames from the IMUs alone: height %.2f m, headings relative to the root %s deg, "
        "odometry %.2f m from start to end",
        problem.num_frames, height,
        ", ".join(f"{problem.rig.imus[i].name} {np.rad2deg(h):.0f}" for i, h in headings.items()), span,
    )
    kin = body.forward_kinematics(T_world_pelvis, R_local)
    calib = initial_calibration(problem, kin.R_world_seg, calibration_prior)
    _log_calibration(problem, calib)
    return State(T_world_pelvis, R_local, body.bone_lengths, calib)
