"""Offline smoothing of a whole recording: Levenberg-Marquardt over every
frame, driven from Python, on a compiled block-banded Cholesky.

Why a Python loop: GTSAM's C++ optimisers hand every Python ``CustomFactor``
call a copy of the whole ``Values``, so their cost grows with the number of
variables (measured: 100 factors over 10,000 variables linearise in 4.8 ms
with ``graph.linearize`` but take 525 ms in one ``GaussNewtonOptimizer``
iteration). Here every factor family linearises all its factors in one
vectorised numpy call (:mod:`egograph.solvers.graph`); their tiles go
straight into the block-banded normal equations
(:mod:`egograph.solvers.normal_equations`), which the banded Cholesky
solves (:mod:`egograph.solvers.banded`; GTSAM's multifrontal elimination of
the same system is the reference, ``linear_solver="gtsam"``); the step is
retracted on the manifold in numpy and accepted when the total cost
decreases. The keypoints' and the IMU clock offsets' marginal uncertainty
comes from the same system at the solution (:func:`uncertainty`).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field

import numpy as np
from tqdm import tqdm

from egograph import keys, lie
from egograph.body import skeleton as sk
from egograph.body.model import NV, BodyModel
from egograph.factors.core import BodyBatch, Linearization, retract_configuration
from egograph.prior.predict import with_learned_prior
from egograph.recording import UNDETERMINED_CLOCK_SIGMA_S, Estimate, Recording
from egograph.solvers import banded
from egograph.solvers.graph import (
    FactorsConfig,
    body_batch,
    contact_beliefs,
    headset_clock_estimated,
    linearize_all,
    problem_template_lengths,
    relinearize_contacts,
    total_cost,
    without_lengths,
)
from egograph.solvers.initialise import initialise
from egograph.solvers.normal_equations import (
    CALIBRATION_DIM,
    BandedSystem,
    Layout,
    assemble,
    marquardt_damping,
    predicted_decrease,
    solve_gtsam,
    static_keys,
    to_gtsam,
)
from egograph.solvers.problem import Problem, build_problem
from egograph.solvers.state import State
from egograph.workers import available_cores, can_fork_workers, fork_pool

log = logging.getLogger(__name__)

LINEAR_SOLVERS = ("banded", "gtsam")
"""The damped system's solvers: the compiled block-banded Cholesky
(:mod:`egograph.solvers.banded`) or GTSAM's elimination, the reference."""

FACTOR_PRECISIONS = {"float64": np.float64, "float32": np.float32}
"""The banded Cholesky's factor precision (``BatchConfig.factor_precision``)."""

BONE_LENGTH_BOUNDS = (0.5, 1.6)
"""Bone lengths stay within these factors of the template's at the headset
height (projected after each step): adults' segment proportions vary far
less, and a bone driven towards zero length would stall the solver."""


@dataclass(frozen=True)
class BatchConfig:
    """Settings of the offline smoother: the factors' (:class:`FactorsConfig`)
    and the solver's.

    ``uncertainty`` adds each keypoint's and each IMU clock offset's
    marginal standard deviation to the estimate (:func:`uncertainty`). A recording longer than
    ``window_frames`` frames is solved in windows of that many frames
    overlapping by ``window_overlap_frames`` (:func:`smooth`), which bounds
    the memory and the linear solves' size, in ``window_chains`` chains
    solved on ``workers`` processes (0: one per core). The schedule
    (:func:`solve_stages`, :func:`_levenberg_marquardt`): at most
    ``max_iterations`` LM iterations in stages; a stage ends early when an
    accepted step decreases the cost by less than ``stage_tolerance``
    (relative; the last stage: ``relative_tolerance``); contacts are
    re-inferred when a step decreases the cost by less than
    ``contact_settle_tolerance`` or after ``contact_update_iterations``
    accepted steps; ``line_search`` retries a rejected step at half its
    length before solving again with more damping; ``clock_offsets_held_first``
    holds the IMUs' clock offsets through the first stage of a staged solve; the last
    ``floor_stage_iterations`` of a solve of at least twice as many hold the floor clearance's sigma
    at ``floor_stage_clearance_sigma_m`` and the contact terms' floor margin at ``floor_stage_margin_m``
    (None: the factors' own sigma throughout; the margin None: the factors' own). ``factor_precision``:
    the banded factor of the LM's steps (float32 takes about 60 % of float64's time; each step is still
    judged on the float64 cost). The options as measured on the tuning clips, and why the defaults stay
    off: ``docs/decisions.md``.
    """

    factors: FactorsConfig = field(default_factory=FactorsConfig)
    max_iterations: int = 40
    acceleration_start_iteration: int = 20
    acceleration_lengths_held_iterations: int = 10
    initial_lambda: float = 1e-4
    contact_update_iterations: int = 5
    contact_settle_tolerance: float = 0.0
    stage_tolerance: float = 0.0
    relative_tolerance: float = 1e-5
    line_search: bool = False
    clock_offsets_held_first: bool = True
    floor_stage_iterations: int = 10
    floor_stage_clearance_sigma_m: float | None = 0.002
    floor_stage_margin_m: float | None = 0.001
    window_frames: int = 300
    window_overlap_frames: int = 60
    window_chains: int = 4
    workers: int = 0
    uncertainty: bool = True
    linear_solver: str = "banded"
    factor_precision: str = "float32"
    progress: bool = True

    def __post_init__(self):
        if self.linear_solver not in LINEAR_SOLVERS:
            raise ValueError(f"linear_solver must be one of {LINEAR_SOLVERS}, got {self.linear_solver!r}")
        if self.factor_precision not in FACTOR_PRECISIONS:
            raise ValueError(f"factor_precision must be one of {tuple(FACTOR_PRECISIONS)}, got {self.factor_precision!r}")
        if not 0 <= 2 * self.window_overlap_frames < self.window_frames:
            raise ValueError(
                f"window_overlap_frames ({self.window_overlap_frames}) must be >= 0 and under half of window_frames ({self.window_frames})"
            )
        if self.floor_stage_iterations < 0 or not (self.floor_stage_clearance_sigma_m is None or self.floor_stage_clearance_sigma_m > 0):
            raise ValueError(
                f"floor_stage_iterations must be >= 0 and floor_stage_clearance_sigma_m > 0 or None, got "
                f"{self.floor_stage_iterations} and {self.floor_stage_clearance_sigma_m}"
            )
        if self.window_chains < 1 or self.workers < 0:
            raise ValueError(f"window_chains must be >= 1 and workers >= 0 (0: one per core), got {self.window_chains} and {self.workers}")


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
# solving the damped linear system
# --------------------------------------------------------------------------


@dataclass
class SolveBuffers:
    """The last system and factor of an LM, whose arrays the next ones
    overwrite (``reuse`` of :func:`assemble` and :func:`banded.factorize`)."""

    system: BandedSystem | None = None
    factor: banded.BandedCholesky | None = None


def solve_damped(
    system: BandedSystem,
    layout: Layout,
    damping: tuple[np.ndarray, np.ndarray],
    active_static: np.ndarray,
    method: str,
    buffers: SolveBuffers | None = None,
    precision: str = "float64",
) -> tuple[np.ndarray, np.ndarray]:
    """``(G + D) dx = g``: (T, 75) frames, (S,) statics (0 where held), by
    the compiled block-banded Cholesky ("banded", its factor in
    ``precision``, into ``buffers.factor`` when given) or GTSAM's
    multifrontal elimination ("gtsam", the reference). Raises
    :class:`~egograph.solvers.banded.NotPositiveDefinite`."""
    if method == "gtsam":
        return solve_gtsam(system, layout, damping, active_static)
    reuse = buffers.factor if buffers is not None else None
    factor = banded.factorize(
        system.band, system.border, system.corner, damping[0], damping[1], active_static,
        dtype=FACTOR_PRECISIONS[precision], reuse=reuse,
    )  # fmt: skip
    if buffers is not None:
        buffers.factor = factor
    return factor.solve(system.g_frames, system.g_static)


def retract(
    state: State, dx_frames: np.ndarray, dx_static: np.ndarray, layout: Layout, length_bounds: tuple[np.ndarray, np.ndarray]
) -> State:
    """Apply a solved increment to every unknown (on the manifolds): (T, 75)
    frames, (S,) statics in ``layout``; bone lengths are projected into
    ``length_bounds`` (min, max) [m]."""
    T_new, R_new = retract_configuration(state.T_world_pelvis, state.R_local, dx_frames)
    lengths = np.clip(state.lengths + dx_static[layout.length_columns], *length_bounds)
    imus = dx_static[layout.imu_offset(0):layout.headset_clock_column].reshape(layout.num_imus, CALIBRATION_DIM)
    calib = state.calib.retract(imus, dx_static[layout.headset_clock_column])
    return State(T_new, R_new, lengths, calib)


def optimise(problem: Problem, state: State, config: BatchConfig, hold_lengths: bool = False) -> tuple[State, SolveReport]:
    """Levenberg-Marquardt from ``state`` (module docstring), in stages when
    the accelerometers are used (:func:`solve_stages`), each stage on the
    IMU samples nearest the frames at the state's clock offsets
    (:meth:`Problem.realigned`); without cameras the clock offsets are held
    (its frames are the root IMU's stamps: nothing to time the IMUs against).
    ``hold_lengths`` keeps the bone lengths at ``state.lengths`` throughout
    (they leave the linear system)."""
    start = time.perf_counter()
    template = problem_template_lengths(problem, config.factors)
    cost0 = total_cost(linearize_all(problem, state, contact_beliefs(problem, state, config.factors), template, config.factors))
    iterations = 0
    stages = solve_stages(config)
    for k, stage in enumerate(stages):
        stage_config = stage.config
        tolerance = config.relative_tolerance if k == len(stages) - 1 else config.stage_tolerance
        problem = problem.realigned(state.calib.clock_offset_s)  # each stage's samples nearest its clock offsets
        hold_clocks = stage.hold_clocks or not problem.cameras  # an IMU-only recording has no camera clock to time them against
        state, lins, cost, it = _levenberg_marquardt(
            problem, state, stage_config, template, stage.iterations, stage.hold_lengths or hold_lengths, tolerance, hold_clocks
        )  # fmt: skip
        iterations += it
    if stage_config is not config:  # the report's cost is the whole objective's
        lins = linearize_all(problem, state, contact_beliefs(problem, state, config.factors), template, config.factors)
        cost = total_cost(lins)
    families: dict[str, float] = {}
    for lin in lins:
        families[lin.family] = families.get(lin.family, 0.0) + float(np.sum(lin.cost))
    report = SolveReport(iterations, cost0, cost, families, time.perf_counter() - start)
    log.info("LM: %d iterations, cost %.4g -> %.4g in %.2f s", iterations, cost0, cost, report.seconds)
    return state, report


@dataclass(frozen=True)
class Stage:
    """One stage of a solve: its families, iterations, and whether the bone
    lengths and the IMUs' clock offsets are held."""

    config: BatchConfig
    iterations: int
    hold_lengths: bool = False
    hold_clocks: bool = False


def solve_stages(config: BatchConfig) -> list[Stage]:
    """The stages of a solve.

    Without accelerometers, one stage of ``max_iterations``. With them:
    ``acceleration_start_iteration`` iterations without them (and the clock
    offsets held with ``clock_offsets_held_first``), then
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

    Then the floor stage (:func:`with_floor_stage`) takes the solve's last iterations.
    """
    first = min(config.acceleration_start_iteration, config.max_iterations)
    if config.factors.imu_acceleration is None or first == 0:
        return with_floor_stage([Stage(config, config.max_iterations)], config)
    held = min(config.acceleration_lengths_held_iterations, config.max_iterations - first)
    stages = [
        Stage(dataclasses.replace(config, factors=dataclasses.replace(config.factors, imu_acceleration=None)), first,
              hold_clocks=config.clock_offsets_held_first),
        Stage(config, held, hold_lengths=True),
        Stage(config, config.max_iterations - first - held),
    ]  # fmt: skip
    return with_floor_stage([s for s in stages if s.iterations > 0], config)


def with_floor_stage(stages: list[Stage], config: BatchConfig) -> list[Stage]:
    """``stages`` with their last ``config.floor_stage_iterations`` iterations
    a stage of their own (split from the last stage, with its settings) whose
    floor clearance sigma is ``config.floor_stage_clearance_sigma_m`` and
    floor margin ``config.floor_stage_margin_m`` (if not None); unchanged
    when the sigma is None or the solve has fewer than twice as many iterations.

    Why: at the factors' soft 1 cm clearance the soles of a planted foot
    dip a millimetre or two below the floor in about one frame in ten
    (tuning clips: 91 % of frames without penetration); a stiff clearance
    from the start is a one-sided hinge that upset the solve (procedural
    clip: MPJPE 1.65 -> 2.32 cm, jitter 2.8 -> 6.7 mm). Stiffened only once
    the estimate has converged (sigma 2 mm, aimed 1 mm above the floor), it
    keeps 99 % of the frames above the floor for a few hundredths of a
    centimetre of MPJPE (``docs/decisions.md`` "The floor stage").
    """
    k, sigma = config.floor_stage_iterations, config.floor_stage_clearance_sigma_m
    if sigma is None or k == 0 or config.max_iterations < 2 * k:
        return stages
    last = stages[-1]
    contacts = dataclasses.replace(last.config.factors.contacts, sigma_clearance_m=sigma)
    if config.floor_stage_margin_m is not None:
        contacts = dataclasses.replace(contacts, floor_margin_m=config.floor_stage_margin_m)
    factors = dataclasses.replace(last.config.factors, contacts=contacts)
    floor = dataclasses.replace(last, config=dataclasses.replace(last.config, factors=factors), iterations=min(k, last.iterations))
    rest = [dataclasses.replace(last, iterations=last.iterations - floor.iterations)] if last.iterations > floor.iterations else []
    return stages[:-1] + rest + [floor]


@dataclass
class _Damping:
    """Nielsen's damping state of one stage of a solve."""

    lam: float
    nu: float = 2.0

    def accept(self, rho: float) -> None:
        self.lam = max(self.lam * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), 1e-9)
        self.nu = 2.0

    def reject(self) -> None:
        self.lam, self.nu = self.lam * self.nu, self.nu * 2.0


def _levenberg_marquardt(
    problem: Problem,
    state: State,
    config: BatchConfig,
    template: np.ndarray,
    iterations: int,
    hold_lengths: bool,
    tolerance: float,
    hold_clocks: bool = False,
) -> tuple[State, list[Linearization], float, int]:
    """Up to ``iterations`` LM steps, until an accepted step decreases the
    cost by less than ``tolerance`` (relative); returns the state, its
    linearisations, its cost and the iterations run.

    The damping follows Nielsen's rule (``lambda`` scaled by the gain ratio
    ``rho`` of actual to predicted decrease) from ``config.initial_lambda``
    (each stage changes the objective, so it starts afresh). With ``config.line_search`` a rejected step is
    first retried at half its length (the same direction, no new solve; the model's decrease at
    ``alpha dx`` is ``alpha g'dx - alpha^2 (g'dx - dx'D dx) / 2``); a damped
    system that is not positive definite counts as a rejected step.
    Contacts are re-inferred when the cost has settled (an accepted step's
    relative decrease under ``config.contact_settle_tolerance``) or after
    ``config.contact_update_iterations`` accepted steps without; the cost is
    then re-evaluated with the new weights.
    """
    layout = problem_layout(problem)
    bounds = (template * BONE_LENGTH_BOUNDS[0], template * BONE_LENGTH_BOUNDS[1])
    factors = config.factors
    weights = contact_beliefs(problem, state, factors)
    lins = linearize_all(problem, state, weights, template, factors)
    cost = total_cost(lins)
    it, since_contacts = 0, 0
    damping_state = _Damping(config.initial_lambda)
    bar = tqdm(total=iterations, desc="smoothing", unit="it", disable=not config.progress, leave=False)

    def evaluate(dx_frames: np.ndarray, dx_static: np.ndarray, predicted: float):
        candidate = retract(state, dx_frames, dx_static, layout, bounds)
        cand_lins = linearize_all(problem, candidate, weights, template, factors)
        cand_cost = total_cost(cand_lins)
        rho = (cost - cand_cost) / predicted if predicted > 0 else -1.0
        log.debug("  lambda %.1e: predicted decrease %.4g, actual %.4g", damping_state.lam, predicted, cost - cand_cost)
        return candidate, cand_lins, cand_cost, rho

    buffers = SolveBuffers()
    for it in range(1, iterations + 1):
        system = buffers.system = assemble(without_lengths(lins) if hold_lengths else lins, layout, reuse=buffers.system)
        active = system.active_static()
        if hold_clocks:
            active[layout.clock_columns()] = False
        cand_cost = np.inf
        while damping_state.lam <= 1e8:
            damping = marquardt_damping(system, damping_state.lam)
            try:
                dx_frames, dx_static = solve_damped(system, layout, damping, active, config.linear_solver, buffers, config.factor_precision)
            except banded.NotPositiveDefinite as exc:
                log.warning("LM: the damped system is not positive definite at lambda %.1e (%s): more damping", damping_state.lam, exc)
                damping_state.reject()
                continue
            predicted = predicted_decrease(system, dx_frames, dx_static, damping)
            candidate, cand_lins, cand_cost, rho = evaluate(dx_frames, dx_static, predicted)
            if rho > 0:
                damping_state.accept(rho)
                break
            if config.line_search:
                step_damping = float(np.sum(damping[0] * dx_frames**2) + np.sum(damping[1] * dx_static**2))
                slope = 2.0 * predicted - step_damping  # g'dx
                half = 0.5 * slope - 0.125 * (slope - step_damping)  # the model's decrease at dx / 2
                candidate, cand_lins, cand_cost, rho = evaluate(0.5 * dx_frames, 0.5 * dx_static, half)
                if rho > 0:
                    damping_state.reject()  # the full step overshot: damp the next one more
                    break
            damping_state.reject()
        bar.update(1)
        if cand_cost >= cost:
            log.info("LM stopped: no decrease at lambda %.1e", damping_state.lam)
            break
        improvement = (cost - cand_cost) / max(cost, 1e-12)
        state, lins, cost = candidate, cand_lins, cand_cost
        since_contacts += 1
        settled = improvement < config.contact_settle_tolerance
        if problem.num_frames >= 2 and (settled or since_contacts >= config.contact_update_iterations):
            # re-infer the contacts on the current estimate (iteratively re-weighted)
            weights = contact_beliefs(problem, state, factors)
            lins = relinearize_contacts(lins, problem, state, weights, factors)
            cost, since_contacts = total_cost(lins), 0
        bar.set_postfix(cost=f"{cost:.4g}")
        log.debug("LM iteration %d: cost %.6g, lambda %.1e", it, cost, damping_state.lam)
        if improvement < tolerance:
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


@dataclass(frozen=True)
class Uncertainty:
    """Marginal standard deviations of a solution (:func:`uncertainty`).

    Attributes:
        keypoint_sigma: (T, 15) [m] of each keypoint position (sqrt of the
            mean eigenvalue of its 3x3 covariance).
        clock_sigma_s: (I,) [s] of each IMU's clock offset, or None for a
            recording without cameras (whose clocks are held, nothing to time them against).
    """

    keypoint_sigma: np.ndarray
    clock_sigma_s: np.ndarray | None


def uncertainty(problem: Problem, state: State, config: BatchConfig) -> Uncertainty | None:
    """The marginal standard deviations of ``state``, a solution; None
    (logged) when the marginals cannot be computed.

    The Gauss-Newton information of every factor at ``state`` (robust
    kernels included, as the solver weighs them) is factorised (the banded
    Cholesky, or GTSAM's multifrontal elimination) and each frame's and the
    statics' marginal covariance read from it; the keypoints' follow
    through their Jacobians, the clock offsets' are the statics' diagonal.
    The bone lengths are held (their uncertainty, shared by every frame, is
    left out). A Gaussian approximation at the solution: model errors (a
    template skeleton, unseen limbs, the stance model's timing) are not in
    it. Why the clocks': an offset that the recording cannot determine (a
    limb that barely moves, or that no camera sees and no contact times)
    stays near its prior, and its sigma says so (:data:`UNDETERMINED_CLOCK_SIGMA_S`).
    """
    template = problem_template_lengths(problem, config.factors)
    lins = linearize_all(problem, state, contact_beliefs(problem, state, config.factors), template, config.factors)
    layout = problem_layout(problem)
    system = assemble(without_lengths(lins), layout)
    active = system.active_static()
    d_frames, d_static = system.diagonal
    for prior_sigma in UNCERTAINTY_PRIOR_SIGMAS:
        prior = (np.full_like(d_frames, prior_sigma**-2), np.full_like(d_static, prior_sigma**-2))
        try:
            cov, cov_static = marginal_covariances(system, layout, prior, active, config.linear_solver)
            break
        except (RuntimeError, banded.NotPositiveDefinite) as exc:
            log.warning("uncertainty: failed with a %.2g prior (%s)", prior_sigma, str(exc).strip().splitlines()[0])
    else:
        log.warning("uncertainty left out of the estimate: the system is too poorly conditioned")
        return None
    batch = body_batch(state)
    J = batch.body.keypoint_jacobians(batch.kin).reshape(layout.num_frames, -1, NV)  # (T, 15 x 3, 75)
    C = np.sum((J @ cov) * J, axis=-1).reshape(layout.num_frames, -1, 3).sum(axis=-1)  # (T, 15) traces of J C J^T
    clocks = layout.clock_columns()[: layout.num_imus]
    timed = bool(problem.cameras) and bool(np.all(active[clocks]))
    clock_sigma = np.sqrt(np.maximum(np.diag(cov_static)[clocks], 0.0)) if timed else None
    return Uncertainty(np.sqrt(np.maximum(C, 0.0) / 3.0), clock_sigma)


def marginal_covariances(
    system: BandedSystem, layout: Layout, damping: tuple[np.ndarray, np.ndarray], active_static: np.ndarray, method: str
) -> tuple[np.ndarray, np.ndarray]:
    """The frames' diagonal blocks (T, 75, 75) of ``(G + D)^-1`` and its
    statics' block (S, S): by selected inversion of the banded Cholesky, or
    (method "gtsam") from GTSAM's Bayes tree (there each static key's own
    block, the blocks between keys 0)."""
    if method == "gtsam":
        graph, ordering = to_gtsam(system, layout, damping, active_static)
        tree = graph.eliminateMultifrontal(ordering)
        frames = np.stack([tree.marginalCovariance(keys.config(t)) for t in range(layout.num_frames)])
        statics = np.zeros((len(active_static), len(active_static)))
        for key, cols in static_keys(layout):
            if np.any(active_static[cols]):
                statics[cols, cols] = tree.marginalCovariance(key)
        return frames, statics
    factor = banded.factorize(system.band, system.border, system.corner, damping[0], damping[1], active_static)
    return factor.frame_covariances(), factor.static_covariance()


def log_undetermined_clocks(estimate: Estimate) -> None:
    """Warn of each IMU whose clock offset's sigma exceeds
    :data:`UNDETERMINED_CLOCK_SIGMA_S` on any of the estimate's frames."""
    for name, sigma in estimate.imu_clock_sigmas.items():
        over = np.asarray(sigma) > UNDETERMINED_CLOCK_SIGMA_S
        if np.any(over):
            log.warning(
                "IMU %s: its clock offset is not determined by this recording (sigma up to %.0f ms on %.0f %% of the "
                "frames: the limb barely moves, or nothing times it against the cameras); it stays near its prior",
                name, 1e3 * float(np.max(sigma)), 100.0 * float(np.mean(over)),
            )  # fmt: skip


def estimate_from_state(
    problem: Problem, state: State, method: str, sigmas: Uncertainty | None = None, headset_clock: bool = False
) -> Estimate:
    """The :class:`Estimate` (configuration, keypoints, calibrations, and
    the marginal sigmas if given) of a state; ``headset_clock``: it reports
    the state's headset clock offset (where it was estimated)."""
    kin = body_batch(state).kin
    names = [p.name for p in problem.rig.imus]
    mountings = {n: lie.matrix_to_quat(state.calib.R_seg_imu[i]) for i, n in enumerate(names)}
    headings = {n: np.full(problem.num_frames, state.calib.heading[i]) for i, n in enumerate(names)}
    clocks = {n: np.full(problem.num_frames, state.calib.clock_offset_s[i]) for i, n in enumerate(names)}
    clock_sigma = None if sigmas is None else sigmas.clock_sigma_s
    clock_sigmas = {} if clock_sigma is None else {n: np.full(problem.num_frames, clock_sigma[i]) for i, n in enumerate(names)}
    return Estimate(
        method=method,
        stamps_ns=problem.stamps_ns,
        q=BodyModel.to_q(state.T_world_pelvis, state.R_local),
        keypoints=kin.keypoints(),
        bone_lengths=state.lengths.copy(),
        imu_mountings=mountings,
        imu_heading_offsets=headings,
        keypoint_sigma=None if sigmas is None else sigmas.keypoint_sigma,
        imu_clock_offsets=clocks,
        imu_clock_sigmas=clock_sigmas,
        headset_clock_offset_s=np.full(problem.num_frames, state.calib.headset_clock_offset_s) if headset_clock else None,
    )


def smooth(rec: Recording, config: BatchConfig = BatchConfig()) -> tuple[Estimate, SolveReport]:
    """Offline estimate of a whole recording (reads no truth).

    Up to ``config.window_frames`` frames: one Levenberg-Marquardt solve over
    every frame. Longer: overlapping windows (:func:`window_bounds`) in
    chains solved in parallel, all with one set of bone lengths
    (:func:`_smooth_in_windows`)."""
    problem = with_learned_prior(build_problem(rec), config.factors.learned_prior)
    if problem.num_frames <= config.window_frames:
        state = initialise(problem, config.factors.headset, config.factors.init, config.factors.calibration_prior)
        state, report = optimise(problem, state, config)
        sigmas = uncertainty(problem, state, config) if config.uncertainty else None
        clocked = headset_clock_estimated(problem, config.factors.headset)
        estimate = estimate_from_state(problem, state, "egograph-batch", sigmas, clocked)
    else:
        estimate, report = _smooth_in_windows(problem, config)
    log_undetermined_clocks(estimate)
    return estimate, report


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


@dataclass(frozen=True)
class _Chain:
    """Consecutive windows solved one after another (a worker's job): each
    from the initialiser with the previous window's solution on the frames
    they share and its calibration; the first from ``state``, or from the
    initialiser when ``state`` is None."""

    problems: list[Problem]
    starts: list[int]
    state: State | None
    config: BatchConfig
    hold_lengths: bool


def _solve_chain(chain: _Chain) -> list[tuple[State, SolveReport, Uncertainty | None]]:
    """Each window's solution, report and marginal sigmas (None unless
    ``chain.config.uncertainty``)."""
    factors, out = chain.config.factors, []
    previous: tuple[int, State] | None = None
    for problem, start in zip(chain.problems, chain.starts):
        if previous is None and chain.state is not None:
            state = chain.state
        else:
            state = initialise(problem, factors.headset, factors.init, factors.calibration_prior)
            if previous is not None:
                prev_start, prev = previous
                shared = np.arange(start, min(prev_start + prev.T_world_pelvis.shape[0], start + problem.num_frames))
                state.T_world_pelvis[shared - start] = prev.T_world_pelvis[shared - prev_start]
                state.R_local[shared - start] = prev.R_local[shared - prev_start]
                state = dataclasses.replace(state, lengths=prev.lengths.copy(), calib=prev.calib)
        state, report = optimise(problem, state, chain.config, hold_lengths=chain.hold_lengths)
        sigmas = uncertainty(problem, state, chain.config) if chain.config.uncertainty else None
        out.append((state, report, sigmas))
        previous = (start, state)
    return out


def _solve_chains(chains: list[_Chain], workers: int, bar: tqdm) -> list[list[tuple[State, SolveReport, Uncertainty | None]]]:
    """Every chain's results in order: on ``workers`` forked processes, or
    in this one (one worker, one chain, or inside a pool's worker)."""
    workers = min(workers, len(chains))
    if workers <= 1 or not can_fork_workers():
        out = []
        for chain in chains:
            out.append(_solve_chain(chain))
            bar.update(len(chain.problems))
        return out
    with fork_pool(workers) as pool:
        out = []
        for results in pool.imap(_solve_chain, chains):
            out.append(results)
            bar.update(len(results))
        return out


MIN_CHAIN_WINDOWS = 2
"""A chain has at least this many windows (so fewer chains than
``window_chains`` on a short recording): a window started from its
predecessor's solution ends better than one from the initialiser (the
8 s procedural recording in three windows of 100 frames: MPJPE 1.69 cm in
one chain, 1.77 in two, 2.01 in three)."""


def _smooth_in_windows(problem: Problem, config: BatchConfig) -> tuple[Estimate, SolveReport]:
    """The windows in ``config.window_chains`` chains of consecutive
    windows (at least :data:`MIN_CHAIN_WINDOWS` each), the chains solved in
    parallel (``config.workers`` processes, 0: one per core); the estimate
    depends on the chains, not on the processes.

    1. The bone lengths: the first window of each chain solved with its
       lengths free; the estimate's lengths are their mean.
    2. Each chain with those lengths held, its first window from its
       solution above, each next one from the initialiser with the previous
       window's solution on the frames they share and its calibration. A
       window keeps its frames away from its edges (half the overlap on
       each side), so every frame is estimated with at least half the
       overlap of context on both sides. The calibration of each frame is
       that of its window (the estimate's mountings are then per frame).

    One set of lengths because the estimate reports one, so each frame's
    configuration must be the one solved with them (measured on the
    358-frame kick clip, when windows were solved with their own lengths:
    the first window's frames re-read with the second's put the soles 30 mm
    under the floor in 75 % of its frames). The alternatives measured (a 60
    s recording, 8 windows; a 10-minute one, 75 windows): ``docs/decisions.md``."""
    bounds = window_bounds(problem.num_frames, config.window_frames, config.window_overlap_frames)
    chains_of_two = max(1, len(bounds) // MIN_CHAIN_WINDOWS)
    splits = np.array_split(np.arange(len(bounds)), min(config.window_chains, chains_of_two))
    workers = min(config.workers or available_cores(), len(splits))
    log.info(
        "%d frames: solved in %d windows of %d frames, in %d chains on %d processes",
        problem.num_frames, len(bounds), config.window_frames, len(splits), workers,
    )  # fmt: skip
    inner = dataclasses.replace(config, progress=False)
    subs = [problem.window(start, stop) for start, stop, _, _ in bounds]
    starts = [b[0] for b in bounds]
    bar = tqdm(total=len(splits) + len(bounds), desc="smoothing", unit="window", disable=not config.progress)
    free = dataclasses.replace(inner, uncertainty=False)
    heads = [_Chain([subs[c[0]]], [starts[c[0]]], None, free, False) for c in splits]
    first = [results[0] for results in _solve_chains(heads, workers, bar)]
    lengths = np.mean([state.lengths for state, _, _ in first], axis=0)
    chains = [
        _Chain([subs[j] for j in c], [starts[j] for j in c], dataclasses.replace(head, lengths=lengths.copy()), inner, True)
        for c, (head, _, _) in zip(splits, first)
    ]
    second = [result for results in _solve_chains(chains, workers, bar) for result in results]
    bar.close()

    T, n_imu = problem.num_frames, len(problem.rig.imus)
    T_world_pelvis, R_local = np.zeros((T, 4, 4)), np.zeros((T, sk.NUM_BONES, 3, 3))
    R_mount, heading, clock = np.zeros((T, n_imu, 3, 3)), np.zeros((T, n_imu)), np.zeros((T, n_imu))
    headset_clock = np.zeros(T)
    sigma = np.full((T, len(sk.KEYPOINTS)), np.nan) if config.uncertainty else None
    clock_sigma = np.full((T, n_imu), np.nan) if config.uncertainty else None
    for (start, _, keep_start, keep_stop), (state, _, window_sigmas) in zip(bounds, second):
        k = np.arange(keep_start, keep_stop)
        T_world_pelvis[k], R_local[k] = state.T_world_pelvis[k - start], state.R_local[k - start]
        R_mount[k], heading[k], clock[k] = state.calib.R_seg_imu, state.calib.heading, state.calib.clock_offset_s
        headset_clock[k] = state.calib.headset_clock_offset_s
        if window_sigmas is None:
            sigma = clock_sigma = None  # one window without: the estimate goes without
        elif window_sigmas.clock_sigma_s is None:
            clock_sigma = None  # no cameras: nothing timed the clocks
        if sigma is not None:
            sigma[k] = window_sigmas.keypoint_sigma[k - start]
        if clock_sigma is not None:
            clock_sigma[k] = window_sigmas.clock_sigma_s
    families: dict[str, float] = {}
    for _, report, _ in second:
        for k, v in report.family_costs.items():
            families[k] = families.get(k, 0.0) + v
    kin = BodyBatch(BodyModel.template().with_bone_lengths(lengths), T_world_pelvis, R_local).kin
    names = [p.name for p in problem.rig.imus]
    estimate = Estimate(
        method="egograph-batch",
        stamps_ns=problem.stamps_ns,
        q=BodyModel.to_q(T_world_pelvis, R_local),
        keypoints=kin.keypoints(),
        bone_lengths=lengths.copy(),
        imu_mountings={n: lie.matrix_to_quat(R_mount[:, i]) for i, n in enumerate(names)},
        imu_heading_offsets={n: heading[:, i].copy() for i, n in enumerate(names)},
        keypoint_sigma=sigma,
        imu_clock_offsets={n: clock[:, i].copy() for i, n in enumerate(names)},
        imu_clock_sigmas={} if clock_sigma is None else {n: clock_sigma[:, i].copy() for i, n in enumerate(names)},
        headset_clock_offset_s=headset_clock if headset_clock_estimated(problem, config.factors.headset) else None,
    )
    reports = [r for _, r, _ in first + second]
    report = SolveReport(
        sum(r.iterations for r in reports),
        sum(r.cost_initial for _, r, _ in second),
        sum(r.cost_final for _, r, _ in second),
        families,
        sum(r.seconds for r in reports),
    )
    return estimate, report
