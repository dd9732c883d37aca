"""Offline smoothing of a whole recording: Levenberg-Marquardt over every
frame, driven from Python, on GTSAM's sparse linear solver.

Why a Python loop: GTSAM's C++ optimisers hand every Python ``CustomFactor``
call a copy of the whole ``Values``, so their cost grows with the number of
variables (measured: 100 factors over 10,000 variables linearise in 4.8 ms
with ``graph.linearize`` but take 525 ms in one ``GaussNewtonOptimizer``
iteration). Here each factor family linearises all its factors in one
vectorised numpy call (:mod:`egograph.factors`); their normal equations go
into ``gtsam.HessianFactor``s over per-frame tangent increments
(:mod:`egograph.keys` increment layout, :mod:`egograph.solvers.assembly`); GTSAM eliminates
the damped system (frames in time order, multifrontal); the step is
retracted on the manifold in numpy and accepted when the total cost
decreases. The keypoints' marginal uncertainty comes from the same system
at the solution (:func:`keypoint_sigma`).

Contacts are inferred, not given: between iterations the contact weights
are re-estimated from the current estimate's sole heights and speeds.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import gtsam
import numpy as np
from tqdm import tqdm

from egograph import keys, lie
from egograph.body import skeleton as sk
from egograph.body.model import NV, BodyModel
from egograph.factors.core import BodyBatch, CalibrationState, Linearization, retract_configuration
from egograph.factors.bone_lengths import BoneLengthConfig, linearize_bone_length_prior, linearize_bone_symmetry
from egograph.factors.contacts import (
    ContactConfig,
    infer_contacts_from_batch,
    linearize_contact,
    linearize_floor_clearance,
    sole_points_local,
)
from egograph.factors.headset import HeadsetConfig, linearize_headset
from egograph.factors.imu_acceleration import ImuAccelerationConfig, linearize_imu_acceleration
from egograph.factors.imu_orientation import (
    CalibrationPriorConfig,
    ImuOrientationConfig,
    linearize_calibration_prior,
    linearize_imu_orientation,
    linearize_mounting_twist,
    mounting_twist_axes,
)
from egograph.factors.joint_limits import JointLimitConfig, linearize_joint_limits
from egograph.factors.keypoints import KeypointConfig, linearize_keypoints
from egograph.factors.posture import PostureConfig, linearize_posture
from egograph.factors.smoothness import SmoothnessConfig, linearize_smoothness
from egograph.recording import Estimate, Recording
from egograph.solvers import banded
from egograph.solvers.normal_equations import (
    CALIBRATION_DIM,
    BandedSystem,
    Layout,
    assemble,
    marquardt_damping,
    predicted_decrease,
    solve_gtsam,
    to_gtsam,
)
from egograph.solvers.initialise import InitConfig, State, height_from_headset, initialise
from egograph.solvers.problem import Problem, build_problem, segment_seen

log = logging.getLogger(__name__)

LINEAR_SOLVERS = ("banded", "gtsam")
"""The damped system's solvers: the compiled block-banded Cholesky
(:mod:`egograph.solvers.banded`) or GTSAM's elimination, the reference."""

BONE_LENGTH_BOUNDS = (0.5, 1.6)
"""Bone lengths stay within these factors of the template's at the headset
height (projected after each step): adults' segment proportions vary far
less, and a bone driven towards zero length would stall the solver."""


@dataclass(frozen=True)
class BatchConfig:
    """Settings of the offline smoother; every family's noise in its own config.

    ``imu_acceleration`` None leaves the accelerometers out;
    ``keypoint_uncertainty`` adds each keypoint's marginal standard deviation
    to the estimate (:func:`keypoint_sigma`, about a tenth of the solve's
    time). A recording longer than ``window_frames`` frames is solved in windows of
    that many frames overlapping by ``window_overlap_frames`` (:func:`smooth`),
    which bounds the memory and the linear solves' size: measured peak RSS
    of a 900-frame recording, 2.35 GB in one window of 900 frames, 0.94 GB
    in windows of 300 (the dense 225 x 225 Hessian of each frame's
    constant-velocity factor and GTSAM's elimination dominate).
    ``calibrate_on_seen_segments_only``: an IMU orientation factor informs
    its IMU's calibration (mounting and heading) only on frames where a
    camera sees both ends of its segment
    (:func:`~egograph.solvers.problem.segment_seen`; on every frame for a
    segment without keypoints at both ends, or without cameras); on the
    others it holds the segment to the current calibration. The streaming
    estimator's default (:class:`~egograph.solvers.fixed_lag.FixedLagConfig`);
    offline, where the unseen frames are smoothed from both sides, they
    inform the calibration well (21 Bandai clips, seed 0: MPJPE 2.80 cm
    with them, 3.81 without; IMU mounting at the end 10.6 against 13.2 deg).
    """

    headset: HeadsetConfig = field(default_factory=HeadsetConfig)
    keypoints: KeypointConfig = field(default_factory=KeypointConfig)
    imu: ImuOrientationConfig = field(default_factory=ImuOrientationConfig)
    imu_acceleration: ImuAccelerationConfig | None = field(default_factory=ImuAccelerationConfig)
    calibration_prior: CalibrationPriorConfig = field(default_factory=CalibrationPriorConfig)
    bone_lengths: BoneLengthConfig = field(default_factory=BoneLengthConfig)
    joint_limits: JointLimitConfig = field(default_factory=JointLimitConfig)
    posture: PostureConfig = field(default_factory=PostureConfig)
    contacts: ContactConfig = field(default_factory=ContactConfig)
    smoothness: SmoothnessConfig = field(default_factory=SmoothnessConfig)
    init: InitConfig = field(default_factory=InitConfig)
    max_iterations: int = 40
    acceleration_start_iteration: int = 20
    acceleration_lengths_held_iterations: int = 10
    initial_lambda: float = 1e-4
    contact_update_iterations: int = 5
    relative_tolerance: float = 1e-5
    window_frames: int = 300
    window_overlap_frames: int = 60
    keypoint_uncertainty: bool = True
    calibrate_on_seen_segments_only: bool = False
    linear_solver: str = "banded"
    progress: bool = True

    def __post_init__(self):
        if self.linear_solver not in LINEAR_SOLVERS:
            raise ValueError(f"linear_solver must be one of {LINEAR_SOLVERS}, got {self.linear_solver!r}")
        if not 0 <= 2 * self.window_overlap_frames < self.window_frames:
            raise ValueError(
                f"window_overlap_frames ({self.window_overlap_frames}) must be >= 0 and under half of window_frames ({self.window_frames})"
            )


@dataclass(frozen=True)
class SolveReport:
    """What the optimiser did.

    Attributes:
        iterations: LM iterations run; cost_initial, cost_final: total cost.
        family_costs: family -> final cost; seconds: wall time of the solve.
    """

    iterations: int
    cost_initial: float
    cost_final: float
    family_costs: dict[str, float]
    seconds: float


# --------------------------------------------------------------------------
# linearising every family
# --------------------------------------------------------------------------


def body_batch(state: State) -> BodyBatch:
    """All frames of ``state`` on the template body with the state's bone lengths."""
    return BodyBatch(BodyModel.template().with_bone_lengths(state.lengths), state.T_world_pelvis, state.R_local)


def linearize_all(
    problem: Problem,
    state: State,
    contact_weights: np.ndarray,
    template_lengths: np.ndarray,
    config: BatchConfig,
    newest: np.ndarray | None = None,
    static: bool = True,
) -> list[Linearization]:
    """Every factor of the recording, linearised at ``state``.

    ``contact_weights`` (T, 2, 4) are the current contact beliefs of the sole points
    (re-estimated by :func:`optimise` between iterations);
    ``template_lengths`` (23,) [m] the bone lengths' prior
    (:func:`problem_template_lengths`). ``newest`` (frame indices) keeps
    only the items whose latest frame is one of them (a sliding window adds
    the factors of its new frames this way; default: every frame);
    ``static`` adds the priors on the bone lengths and IMU calibrations.
    """
    batch = body_batch(state)
    batch.kin  # once for all frames: every family's take() slices it
    taken: dict[bytes, BodyBatch] = {}

    def take(f: np.ndarray) -> BodyBatch:
        """One sub-batch per set of frames: families on the same frames share its memos (BodyBatch.memo)."""
        key = np.asarray(f, dtype=np.int64).tobytes()
        if key not in taken:
            taken[key] = batch.take(f)
        return taken[key]

    T = problem.num_frames
    frames = np.arange(T) if newest is None else np.unique(np.asarray(newest, dtype=int))
    keep = np.zeros(T, dtype=bool)
    keep[frames] = True
    out: list[Linearization] = []
    hf = problem.headset_frames[keep[problem.headset_frames]]
    if len(hf):
        out.append(linearize_headset(take(hf), hf, problem.T_world_head[keep[problem.headset_frames]], config.headset))
    for cam in problem.cameras:
        sel = keep[cam.frames]
        if np.any(sel):
            f = cam.frames[sel]
            out.append(
                linearize_keypoints(
                    take(f), f, cam.pixels[sel], cam.depth[sel], cam.confidence[sel], cam.visible[sel], cam.camera, config.keypoints
                )
            )
    for imu in problem.imus:
        sel = keep[imu.frames]
        if np.any(sel):
            f = imu.frames[sel]
            lin = linearize_imu_orientation(take(f), f, imu.R_world_sensor[sel], imu.segment, imu.index, state.calib, config.imu)
            seen = segment_seen(problem, imu.segment) if config.calibrate_on_seen_segments_only else None
            out.append(lin if seen is None else _without_calibration(lin, ~seen[f]))
        if config.imu_acceleration is not None and imu.point is not None:
            sel = keep[np.minimum(imu.accel_frames + 1, T - 1)]  # the item's latest frame is t + 1
            if np.any(sel):
                t = imu.accel_frames[sel]
                f = np.stack([t - 1, t, t + 1], axis=1)
                out.append(
                    linearize_imu_acceleration(
                        tuple(take(f[:, k]) for k in range(3)), f, problem.dt_s[t - 1], problem.dt_s[t],
                        imu.v_world[sel], imu.point, imu.index, state.calib, config.imu_acceleration,
                    )
                )
    if static:
        if problem.imus:
            out.append(linearize_calibration_prior(state.calib, config.calibration_prior))
            held, axes, sigmas = mounting_twist_axes(problem.rig.imus, batch.body, config.calibration_prior)
            if len(held):
                out.append(linearize_mounting_twist(state.calib.R_seg_imu[held], held, axes, sigmas))
        out.append(linearize_bone_length_prior(state.lengths, template_lengths, config.bone_lengths))
        out.append(linearize_bone_symmetry(state.lengths, config.bone_lengths))
    out.append(linearize_joint_limits(take(frames), frames, config.joint_limits))
    out.append(linearize_posture(take(frames), frames, config.posture))
    out.append(linearize_floor_clearance(take(frames), frames, problem.scene, config.contacts, SOLE))
    pairs = frames[frames >= 1]
    if len(pairs):
        out.append(_linearize_contacts(problem, take, contact_weights, pairs, config))
    triples = frames[frames >= 2]
    if len(triples):
        f = np.stack([triples - 2, triples - 1, triples], axis=1)
        dt = problem.dt_s
        out.append(
            linearize_smoothness(
                take(f[:, 0]), take(f[:, 1]), take(f[:, 2]), f, dt[triples - 2], dt[triples - 1], config.smoothness
            )
        )
    return out


SOLE = sole_points_local(BodyModel.template())
"""Sole points (segments, offsets) of the template's feet, fixed for the
contact factors (their offsets do not follow the bone lengths)."""


def _linearize_contacts(
    problem: Problem, take: Callable[[np.ndarray], BodyBatch], contact_weights: np.ndarray, newest: np.ndarray, config: BatchConfig
) -> Linearization:
    """Contact factors between each frame of ``newest`` (all >= 1) and the
    frame before it; ``take(frames)`` gives those frames' sub-batch."""
    pairs = np.stack([newest - 1, newest], axis=1)
    return linearize_contact(
        take(pairs[:, 0]), take(pairs[:, 1]), pairs, problem.dt_s[newest - 1], contact_weights[newest],
        problem.scene, config.contacts, SOLE,
    )


def problem_template_lengths(problem: Problem, config: BatchConfig) -> np.ndarray:
    """(23,) prior bone lengths [m]: the template at the height implied by the headset."""
    return BodyModel.template(height_from_headset(problem, config.headset)).bone_lengths


def contact_beliefs(problem: Problem, state: State, config: BatchConfig) -> np.ndarray:
    """(T, 2, 4) contact weights of the sole points inferred from ``state``
    and the feet's IMU accelerations."""
    return infer_contacts_from_batch(
        body_batch(state), problem.stamps_ns, problem.scene, config.contacts, SOLE, problem.foot_acceleration_mps2
    )


# --------------------------------------------------------------------------
# solving the damped linear system
# --------------------------------------------------------------------------


def solve_damped(
    system: BandedSystem, layout: Layout, damping: tuple[np.ndarray, np.ndarray], active_static: np.ndarray, method: str
) -> tuple[np.ndarray, np.ndarray]:
    """``(G + D) dx = g``: (T, 75) frames, (S,) statics (0 where held), by
    the compiled block-banded Cholesky ("banded") or GTSAM's multifrontal
    elimination ("gtsam", the reference). Raises
    :class:`~egograph.solvers.banded.NotPositiveDefinite`."""
    if method == "gtsam":
        return solve_gtsam(system, layout, damping, active_static)
    factor = banded.factorize(system.band, system.border, system.corner, damping[0], damping[1], active_static)
    return factor.solve(system.g_frames, system.g_static)


def retract(
    state: State, dx_frames: np.ndarray, dx_static: np.ndarray, layout: Layout, length_bounds: tuple[np.ndarray, np.ndarray]
) -> State:
    """Apply a solved increment to every unknown (on the manifolds): (T, 75)
    frames, (S,) statics in ``layout``; bone lengths are projected into
    ``length_bounds`` (min, max) [m]."""
    T_new, R_new = retract_configuration(state.T_world_pelvis, state.R_local, dx_frames)
    lengths = np.clip(state.lengths + dx_static[layout.length_columns], *length_bounds)
    calib = dx_static[layout.imu_offset(0):].reshape(layout.num_imus, CALIBRATION_DIM)
    R_mount = state.calib.R_seg_imu @ lie.so3_exp(calib[:, :3]) if layout.num_imus else state.calib.R_seg_imu.copy()
    heading = state.calib.heading + calib[:, 3]
    return State(T_new, R_new, lengths, CalibrationState(R_mount, heading))


def _without_lengths(lin: Linearization) -> Linearization:
    """``lin`` with the bone lengths held: their Jacobians dropped (a family
    that only has them then adds nothing to the linear system)."""
    return lin.without("lengths")


def _without_calibration(lin: Linearization, items: np.ndarray) -> Linearization:
    """``lin`` with the calibration Jacobian of ``items`` (N,) bool zeroed:
    those items no longer inform the calibration."""
    return lin.with_items_zeroed("calibration", items)


def total_cost(lins: list[Linearization]) -> float:
    return float(sum(np.sum(lin.cost) for lin in lins))


def optimise(problem: Problem, state: State, config: BatchConfig, hold_lengths: bool = False) -> tuple[State, SolveReport]:
    """Levenberg-Marquardt from ``state`` (module docstring), in stages when
    the accelerometers are used (:func:`solve_stages`). ``hold_lengths``
    keeps the bone lengths at ``state.lengths`` throughout (they leave the
    linear system)."""
    start = time.perf_counter()
    template = problem_template_lengths(problem, config)
    cost0 = total_cost(linearize_all(problem, state, contact_beliefs(problem, state, config), template, config))
    iterations = 0
    for stage_config, n, hold in solve_stages(config):
        state, lins, cost, it = _levenberg_marquardt(problem, state, stage_config, template, n, hold or hold_lengths)
        iterations += it
    if stage_config is not config:  # the report's cost is the whole objective's
        lins = linearize_all(problem, state, contact_beliefs(problem, state, config), template, config)
        cost = total_cost(lins)
    families: dict[str, float] = {}
    for lin in lins:
        families[lin.family] = families.get(lin.family, 0.0) + float(np.sum(lin.cost))
    report = SolveReport(iterations, cost0, cost, families, time.perf_counter() - start)
    log.info("LM: %d iterations, cost %.4g -> %.4g in %.2f s", iterations, cost0, cost, report.seconds)
    return state, report


def solve_stages(config: BatchConfig) -> list[tuple[BatchConfig, int, bool]]:
    """(families, iterations, bone lengths held) of each stage of a solve.

    Without accelerometers, one stage of ``max_iterations``. With them:
    ``acceleration_start_iteration`` iterations without them, then
    ``acceleration_lengths_held_iterations`` with them and the bone lengths
    held, then the rest with everything free (stages without iterations
    left out). Measured on the benchmark's clips (seed 0), reasons for each
    stage:

    * a second difference of the initialiser's per-frame poses is far from
      any accelerometer reading (procedural clip: median residual 8 m/s^2 at
      the wrists and 110 m/s^2 at the unseen ankles, 0.2 at the truth); from
      there the accelerometers dragged the whole estimate away (MPJPE 6.9 ->
      11.9 cm in 8 iterations);
    * after the first stage the legs still jitter with the IMUs' orientation
      noise (standing still in wave-both-hands: mean second difference of
      the ankle 10.5 mm per frame, truth 0.15); when the accelerometers then
      removed it with the lengths free, the length split of the legs
      absorbed it (thigh 0.36 -> 0.18 m, at its bound; MPJPE 2.94 -> 4.55
      cm); held for 10 iterations and freed after: 2.61 cm, while a walk
      keeps the accelerometers' gain (5.04 -> 2.99 cm).
    """
    first = min(config.acceleration_start_iteration, config.max_iterations)
    if config.imu_acceleration is None or first == 0:
        return [(config, config.max_iterations, False)]
    held = min(config.acceleration_lengths_held_iterations, config.max_iterations - first)
    stages = [
        (dataclasses.replace(config, imu_acceleration=None), first, False),
        (config, held, True),
        (config, config.max_iterations - first - held, False),
    ]
    return [s for s in stages if s[1] > 0]


def _levenberg_marquardt(
    problem: Problem, state: State, config: BatchConfig, template: np.ndarray, iterations: int, hold_lengths: bool
) -> tuple[State, list[Linearization], float, int]:
    """Up to ``iterations`` LM steps; returns the state, its linearisations,
    its cost and the iterations run.

    The damping follows Nielsen's rule (scaled by the gain ratio of actual to
    predicted decrease); a damped system that is not positive definite
    counts as a rejected step. Contacts are re-inferred every
    ``config.contact_update_iterations`` accepted steps; the cost is then
    re-evaluated with the new weights.
    """
    layout = problem_layout(problem)
    bounds = (template * BONE_LENGTH_BOUNDS[0], template * BONE_LENGTH_BOUNDS[1])
    weights = contact_beliefs(problem, state, config)
    lins = linearize_all(problem, state, weights, template, config)
    cost = total_cost(lins)
    lam, nu, it, accepted = config.initial_lambda, 2.0, 0, 0
    bar = tqdm(total=iterations, desc="smoothing", unit="it", disable=not config.progress, leave=False)
    for it in range(1, iterations + 1):
        system = assemble([_without_lengths(lin) for lin in lins] if hold_lengths else lins, layout)
        active = system.active_static()
        while True:
            damping = marquardt_damping(system, lam)
            try:
                dx_frames, dx_static = solve_damped(system, layout, damping, active, config.linear_solver)
            except banded.NotPositiveDefinite as exc:
                log.warning("LM: the damped system is not positive definite at lambda %.1e (%s): more damping", lam, exc)
                cand_cost, rho = np.inf, -1.0
            else:
                candidate = retract(state, dx_frames, dx_static, layout, bounds)
                cand_lins = linearize_all(problem, candidate, weights, template, config)
                cand_cost = total_cost(cand_lins)
                predicted = predicted_decrease(system, dx_frames, dx_static, damping)
                rho = (cost - cand_cost) / predicted if predicted > 0 else -1.0
                log.debug("  lambda %.1e: predicted decrease %.4g, actual %.4g", lam, predicted, cost - cand_cost)
            if rho > 0:
                lam = max(lam * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), 1e-9)
                nu = 2.0
                break
            lam, nu = lam * nu, nu * 2.0
            if lam > 1e8:
                break
        bar.update(1)
        if cand_cost >= cost:
            log.info("LM stopped: no decrease at lambda %.1e", lam)
            break
        improvement = (cost - cand_cost) / max(cost, 1e-12)
        state, lins, cost = candidate, cand_lins, cand_cost
        accepted += 1
        if accepted % config.contact_update_iterations == 0 and problem.num_frames >= 2:
            # re-infer the contacts on the current estimate (iteratively re-weighted)
            weights = contact_beliefs(problem, state, config)
            contacts = _linearize_contacts(problem, body_batch(state).take, weights, np.arange(1, problem.num_frames), config)
            lins = [contacts if lin.family == "contact" else lin for lin in lins]
            cost = total_cost(lins)
        bar.set_postfix(cost=f"{cost:.4g}")
        log.debug("LM iteration %d: cost %.6g, lambda %.1e", it, cost, lam)
        if improvement < config.relative_tolerance:
            break
    bar.close()
    return state, lins, cost, it


def problem_layout(problem: Problem) -> Layout:
    """The unknowns of ``problem``'s normal equations: its frames, then the statics of its rig's IMUs."""
    return Layout(problem.num_frames, len(problem.rig.imus))


# --------------------------------------------------------------------------
# the offline smoother
# --------------------------------------------------------------------------


UNCERTAINTY_PRIOR_SIGMAS = (1.0, 0.1)
"""Sigmas [rad, m] of the weak prior on every tangent component added for the
marginals only, tried in turn: directions that no factor constrains (a
forearm's twist moves no keypoint) would make the Gauss-Newton system
singular. The first's information (1) is negligible against a keypoint's
(1e4 /m^2 at 1 cm); the second is the fallback when GTSAM still finds the
system too poorly conditioned (measured: the bow clip with 1 px detection
noise, whose strong factors dwarf the first)."""


def keypoint_sigma(problem: Problem, state: State, config: BatchConfig) -> np.ndarray | None:
    """(T, 15) marginal standard deviation [m] of each keypoint (sqrt of the
    mean eigenvalue of its 3x3 covariance) at ``state``, a solution; None
    (logged) when GTSAM cannot compute the marginals.

    The Gauss-Newton information of every factor at ``state`` (robust
    kernels included, as the solver weighs them) is eliminated by GTSAM
    (multifrontal) and each frame's marginal covariance read from the Bayes
    tree; the keypoints' follow through their Jacobians. The bone lengths
    are held (their uncertainty, shared by every frame, is left out). A
    Gaussian approximation at the solution: model errors (a template
    skeleton, unseen limbs) are not in it.
    """
    template = problem_template_lengths(problem, config)
    lins = linearize_all(problem, state, contact_beliefs(problem, state, config), template, config)
    layout = problem_layout(problem)
    system = assemble([_without_lengths(lin) for lin in lins], layout)
    active = system.active_static()
    d_frames, d_static = system.diagonal
    for prior_sigma in UNCERTAINTY_PRIOR_SIGMAS:
        prior = (np.full_like(d_frames, prior_sigma**-2), np.full_like(d_static, prior_sigma**-2))
        try:
            cov = frame_covariances(system, layout, prior, active, config.linear_solver)
            break
        except (RuntimeError, banded.NotPositiveDefinite) as exc:
            log.warning("keypoint uncertainty: failed with a %.2g prior (%s)", prior_sigma, str(exc).strip().splitlines()[0])
    else:
        log.warning("keypoint uncertainty left out of the estimate: the system is too poorly conditioned")
        return None
    batch = body_batch(state)
    J = batch.body.keypoint_jacobians(batch.kin)  # (T, 15, 3, 75)
    C = np.einsum("tkia,tab,tkib->tk", J, cov, J)  # traces of J C J^T
    return np.sqrt(np.maximum(C, 0.0) / 3.0)


def frame_covariances(
    system: BandedSystem, layout: Layout, damping: tuple[np.ndarray, np.ndarray], active_static: np.ndarray, method: str
) -> np.ndarray:
    """(T, 75, 75) the frames' diagonal blocks of ``(G + D)^-1``: by selected
    inversion of the banded Cholesky, or (method "gtsam") from GTSAM's Bayes tree."""
    if method == "gtsam":
        graph, ordering = to_gtsam(system, layout, damping, active_static)
        tree = graph.eliminateMultifrontal(ordering)
        return np.stack([tree.marginalCovariance(keys.config(t)) for t in range(layout.num_frames)])
    return banded.factorize(system.band, system.border, system.corner, damping[0], damping[1], active_static).frame_covariances()


def estimate_from_state(problem: Problem, state: State, method: str, keypoint_sigma: np.ndarray | None = None) -> Estimate:
    """The :class:`Estimate` (configuration, keypoints, calibrations, and
    ``keypoint_sigma`` (T, 15) [m] if given) of a state."""
    kin = body_batch(state).kin
    names = [p.name for p in problem.rig.imus]
    mountings = {n: lie.matrix_to_quat(state.calib.R_seg_imu[i]) for i, n in enumerate(names)}
    headings = {n: np.full(problem.num_frames, state.calib.heading[i]) for i, n in enumerate(names)}
    return Estimate(
        method=method,
        stamps_ns=problem.stamps_ns,
        q=BodyModel.to_q(state.T_world_pelvis, state.R_local),
        keypoints=kin.keypoints(),
        bone_lengths=state.lengths.copy(),
        imu_mountings=mountings,
        imu_heading_offsets=headings,
        keypoint_sigma=keypoint_sigma,
    )


def smooth(rec: Recording, config: BatchConfig = BatchConfig()) -> tuple[Estimate, SolveReport]:
    """Offline estimate of a whole recording (reads no truth).

    Up to ``config.window_frames`` frames: one Levenberg-Marquardt solve over
    every frame. Longer: consecutive windows of ``window_frames`` frames,
    each starting where the last one's kept part ends minus the overlap;
    each window starts from the initialiser, with the previous window's
    solution on the frames they share and its bone lengths and IMU
    calibrations; each keeps its frames away from its edges (half the
    overlap on each side), so every frame is estimated with at least half
    the overlap of context on both sides. The calibration of each frame is
    that of its window (the estimate's mountings are then per frame). Then
    every window but the last is solved again with the last window's bone
    lengths held, so that every frame's configuration goes with the
    estimate's one set of lengths (:func:`_smooth_in_windows`)."""
    problem = build_problem(rec)
    if problem.num_frames <= config.window_frames:
        state = initialise(problem, config.headset, config.init, config.calibration_prior)
        state, report = optimise(problem, state, config)
        sigma = keypoint_sigma(problem, state, config) if config.keypoint_uncertainty else None
        return estimate_from_state(problem, state, "egograph-batch", sigma), report
    return _smooth_in_windows(problem, config)


def window_bounds(num_frames: int, window: int, overlap: int) -> list[tuple[int, int, int, int]]:
    """(start, stop, keep_start, keep_stop) of each window: solve frames
    ``[start, stop)`` and keep ``[keep_start, keep_stop)``; the kept parts
    tile ``[0, num_frames)``."""
    out, keep_start = [], 0
    while keep_start < num_frames:
        start = max(0, keep_start - overlap // 2)
        stop = min(num_frames, start + window)
        keep_stop = num_frames if stop == num_frames else stop - overlap // 2
        out.append((start, stop, keep_start, keep_stop))
        keep_start = keep_stop
    return out


def _smooth_in_windows(problem: Problem, config: BatchConfig) -> tuple[Estimate, SolveReport]:
    """Windows in time order, each started from the previous one's solution
    and calibration; then every window but the last once more with the last
    window's bone lengths held. The estimate has one set of bone lengths, so
    each frame's configuration must be the one solved with them: measured on
    the 358-frame kick clip (two windows), the first window's frames
    re-read with the second window's lengths put the soles 30 mm under the
    floor in 75 % of its frames."""
    bounds = window_bounds(problem.num_frames, config.window_frames, config.window_overlap_frames)
    log.info("%d frames: solved in %d windows of %d frames", problem.num_frames, len(bounds), config.window_frames)
    inner = dataclasses.replace(config, progress=False)
    T, n_imu = problem.num_frames, len(problem.rig.imus)
    T_world_pelvis, R_local = np.zeros((T, 4, 4)), np.zeros((T, sk.NUM_BONES, 3, 3))
    R_mount, heading = np.zeros((T, n_imu, 3, 3)), np.zeros((T, n_imu))
    previous: tuple[int, State] | None = None
    calibs: list[CalibrationState] = []
    first_pass: list[SolveReport] = []

    sigma = np.full((T, len(sk.KEYPOINTS)), np.nan) if config.keypoint_uncertainty else None

    def keep(state: State, start: int, keep_start: int, keep_stop: int) -> None:
        k = np.arange(keep_start, keep_stop)
        T_world_pelvis[k], R_local[k] = state.T_world_pelvis[k - start], state.R_local[k - start]
        R_mount[k], heading[k] = state.calib.R_seg_imu, state.calib.heading

    def keep_sigma(sub: Problem, state: State, start: int, keep_start: int, keep_stop: int) -> None:
        nonlocal sigma
        if sigma is not None:
            window_sigma = keypoint_sigma(sub, state, inner)
            if window_sigma is None:
                sigma = None  # one window without: the estimate goes without
            else:
                sigma[keep_start:keep_stop] = window_sigma[keep_start - start:keep_stop - start]

    windows = tqdm(total=2 * len(bounds) - 1, desc="smoothing", unit="window", disable=not config.progress)
    for start, stop, keep_start, keep_stop in bounds:
        sub = problem.window(start, stop)
        state = initialise(sub, config.headset, config.init, config.calibration_prior)
        if previous is not None:
            prev_start, prev = previous
            shared = np.arange(start, prev_start + prev.T_world_pelvis.shape[0])
            state.T_world_pelvis[shared - start] = prev.T_world_pelvis[shared - prev_start]
            state.R_local[shared - start] = prev.R_local[shared - prev_start]
            state = dataclasses.replace(state, lengths=prev.lengths.copy(), calib=prev.calib)
        state, report = optimise(sub, state, inner)
        keep(state, start, keep_start, keep_stop)
        calibs.append(state.calib)
        first_pass.append(report)
        previous = (start, state)
        windows.update(1)
    final = previous[1]
    last_start, _, last_keep_start, last_keep_stop = bounds[-1]
    keep_sigma(sub, final, last_start, last_keep_start, last_keep_stop)
    final_solves = [first_pass[-1]]  # the last solve of each window
    for (start, stop, keep_start, keep_stop), calib in zip(bounds[:-1], calibs[:-1]):
        state = State(T_world_pelvis[start:stop].copy(), R_local[start:stop].copy(), final.lengths.copy(), calib)
        sub = problem.window(start, stop)
        state, report = optimise(sub, state, inner, hold_lengths=True)
        keep(state, start, keep_start, keep_stop)
        keep_sigma(sub, state, start, keep_start, keep_stop)
        final_solves.append(report)
        windows.update(1)
    windows.close()
    families: dict[str, float] = {}
    for report in final_solves:
        for k, v in report.family_costs.items():
            families[k] = families.get(k, 0.0) + v
    kin = BodyBatch(BodyModel.template().with_bone_lengths(final.lengths), T_world_pelvis, R_local).kin
    names = [p.name for p in problem.rig.imus]
    estimate = Estimate(
        method="egograph-batch",
        stamps_ns=problem.stamps_ns,
        q=BodyModel.to_q(T_world_pelvis, R_local),
        keypoints=kin.keypoints(),
        bone_lengths=final.lengths.copy(),
        imu_mountings={n: lie.matrix_to_quat(R_mount[:, i]) for i, n in enumerate(names)},
        imu_heading_offsets={n: heading[:, i].copy() for i, n in enumerate(names)},
        keypoint_sigma=sigma,
    )
    solves = first_pass + final_solves[1:]
    report = SolveReport(
        sum(r.iterations for r in solves),
        sum(r.cost_initial for r in first_pass),
        sum(r.cost_final for r in final_solves),
        families,
        sum(r.seconds for r in solves),
    )
    return estimate, report
