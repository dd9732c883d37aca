"""Offline smoothing of a whole recording: Levenberg-Marquardt over every
frame, driven from Python, on GTSAM's sparse linear solver.

Why a Python loop: GTSAM's C++ optimisers hand every Python ``CustomFactor``
call a copy of the whole ``Values``, so their cost grows with the number of
variables (measured: 100 factors over 10,000 variables linearise in 4.8 ms
with ``graph.linearize`` but take 525 ms in one ``GaussNewtonOptimizer``
iteration). Here each factor family linearises all its factors in one
vectorised numpy call (:mod:`egograph.factors`); the Jacobians go into
``gtsam.JacobianFactor``s over per-frame tangent increments
(:mod:`egograph.keys` increment layout); GTSAM eliminates the damped system
(COLAMD ordering, multifrontal); the step is retracted on the manifold in
numpy and accepted when the total cost decreases.

Contacts are inferred, not given: between iterations the contact weights
are re-estimated from the current estimate's sole heights and speeds.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from functools import lru_cache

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
from egograph.factors.imu_orientation import (
    CalibrationPriorConfig,
    ImuOrientationConfig,
    linearize_calibration_prior,
    linearize_imu_orientation,
)
from egograph.factors.joint_limits import JointLimitConfig, linearize_joint_limits
from egograph.factors.keypoints import KeypointConfig, linearize_keypoints
from egograph.factors.smoothness import SmoothnessConfig, linearize_smoothness
from egograph.recording import Estimate, Recording
from egograph.solvers.initialise import InitConfig, State, height_from_headset, initialise
from egograph.solvers.problem import Problem, build_problem

log = logging.getLogger(__name__)

MIN_BONE_LENGTH_M = 0.005
"""A step that makes a bone shorter than this [m] is rejected."""


@dataclass(frozen=True)
class BatchConfig:
    """Settings of the offline smoother; every family's noise in its own config."""

    headset: HeadsetConfig = field(default_factory=HeadsetConfig)
    keypoints: KeypointConfig = field(default_factory=KeypointConfig)
    imu: ImuOrientationConfig = field(default_factory=ImuOrientationConfig)
    calibration_prior: CalibrationPriorConfig = field(default_factory=CalibrationPriorConfig)
    bone_lengths: BoneLengthConfig = field(default_factory=BoneLengthConfig)
    joint_limits: JointLimitConfig = field(default_factory=JointLimitConfig)
    contacts: ContactConfig = field(default_factory=ContactConfig)
    smoothness: SmoothnessConfig = field(default_factory=SmoothnessConfig)
    init: InitConfig = field(default_factory=InitConfig)
    max_iterations: int = 40
    initial_lambda: float = 1e-4
    relative_tolerance: float = 1e-5
    progress: bool = True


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


def linearize_all(problem: Problem, state: State, contact_weights: np.ndarray, config: BatchConfig) -> list[Linearization]:
    """Every factor of the recording, linearised at ``state``.

    ``contact_weights`` (T, 2) are the current contact beliefs of the feet
    (re-estimated by :func:`optimise` between iterations).
    """
    body = BodyModel.template().with_bone_lengths(state.lengths)
    batch = BodyBatch(body, state.T_world_pelvis, state.R_local)
    T = problem.num_frames
    frames = np.arange(T)
    out: list[Linearization] = []
    if len(problem.headset_frames):
        hf = problem.headset_frames
        out.append(linearize_headset(batch.take(hf), hf, problem.T_world_head, config.headset))
    for cam in problem.cameras:
        out.append(
            linearize_keypoints(
                batch.take(cam.frames), cam.frames, cam.pixels, cam.depth, cam.confidence, cam.visible, cam.camera, config.keypoints
            )
        )
    for imu in problem.imus:
        if len(imu.frames):
            out.append(
                linearize_imu_orientation(
                    batch.take(imu.frames), imu.frames, imu.R_world_sensor, imu.segment, imu.index, state.calib, config.imu
                )
            )
    if problem.imus:
        out.append(linearize_calibration_prior(state.calib, config.calibration_prior))
    out.append(linearize_bone_length_prior(state.lengths, problem_template_lengths(problem, config), config.bone_lengths))
    out.append(linearize_bone_symmetry(state.lengths, config.bone_lengths))
    out.append(linearize_joint_limits(batch, frames, config.joint_limits))
    sole = sole_points_local(BodyModel.template())
    out.append(linearize_floor_clearance(batch, frames, problem.scene, config.contacts, sole))
    if T >= 2:
        pairs = np.stack([frames[:-1], frames[1:]], axis=1)
        out.append(
            linearize_contact(batch.take(pairs[:, 0]), batch.take(pairs[:, 1]), pairs, problem.dt_s, contact_weights[1:], problem.scene, config.contacts, sole)
        )
    if T >= 3:
        f = np.stack([frames[:-2], frames[1:-1], frames[2:]], axis=1)
        dt = problem.dt_s
        out.append(linearize_smoothness(batch.take(f[:, 0]), batch.take(f[:, 1]), batch.take(f[:, 2]), f, dt[:-1], dt[1:], config.smoothness))
    return out


def problem_template_lengths(problem: Problem, config: BatchConfig) -> np.ndarray:
    """(23,) prior bone lengths [m]: the template at the height implied by the headset."""
    return BodyModel.template(height_from_headset(problem, config.headset)).bone_lengths


def contact_beliefs(problem: Problem, state: State, config: BatchConfig) -> np.ndarray:
    """(T, 2) contact weights of the feet inferred from ``state``."""
    body = BodyModel.template().with_bone_lengths(state.lengths)
    batch = BodyBatch(body, state.T_world_pelvis, state.R_local)
    return infer_contacts_from_batch(batch, problem.stamps_ns, problem.scene, config.contacts, sole_points_local(BodyModel.template()))


# --------------------------------------------------------------------------
# assembling and solving the damped linear system
# --------------------------------------------------------------------------


@lru_cache(maxsize=256)
def _unit(dim: int) -> gtsam.noiseModel.Unit:
    return gtsam.noiseModel.Unit.Create(dim)


def _role_key(lin: Linearization, role: str, n: int) -> int:
    if role.startswith("frame"):
        return keys.config(int(lin.frames[n, int(role[-1])]))
    if role == "lengths":
        return keys.lengths()
    if role == "calibration":
        return keys.imu_calibration(int(lin.imu[n]))
    raise ValueError(role)


def assemble(lins: list[Linearization]) -> tuple[gtsam.GaussianFactorGraph, dict[int, np.ndarray]]:
    """The Gauss-Newton system of all linearisations as GTSAM HessianFactors.

    Items of every family that touch the same keys are summed into one
    ``HessianFactor`` (``G = J^T J``, ``g = -J^T r``, ``f = r^T r``), so the
    graph has a few factors per frame and GTSAM eliminates it by Cholesky.
    Items with no Jacobian (inactive hinges) are skipped. Also returns, per
    key, the diagonal of its ``G`` block (for Marquardt damping).
    """
    systems: dict[tuple[int, ...], list] = {}
    for lin in lins:
        roles = list(lin.jacobians)
        if len(roles) > 3:
            raise ValueError(f"{lin.family}: a factor takes at most 3 keys here, got roles {roles}")
        J = [lin.jacobians[r] for r in roles]
        active = np.zeros(lin.residual.shape[0], dtype=bool)
        for Jr in J:
            active |= np.any(Jr != 0, axis=(1, 2))
        idx = np.nonzero(active)[0]
        if len(idx) == 0:
            continue
        J = [Jr[idx] for Jr in J]
        b = -lin.residual[idx]
        Jt = [np.swapaxes(Ja, 1, 2) for Ja in J]
        G = {(a, c): Jt[a] @ J[c] for a in range(len(J)) for c in range(a, len(J))}
        g = [(Jt[a] @ b[..., None])[..., 0] for a in range(len(J))]
        f = np.sum(b**2, axis=1)
        for row, n in enumerate(idx):
            item_keys = [_role_key(lin, r, n) for r in roles]
            order = sorted(range(len(roles)), key=lambda a: item_keys[a])
            key = tuple(item_keys[a] for a in order)
            entry = systems.get(key)
            if entry is None:
                entry = systems[key] = [{}, [0.0] * len(key), 0.0]
            blocks, grads = entry[0], entry[1]
            for ia, a in enumerate(order):
                grads[ia] = grads[ia] + g[a][row]
                for ic in range(ia, len(order)):
                    c = order[ic]
                    block = G[(a, c)][row] if a <= c else G[(c, a)][row].T
                    blocks[(ia, ic)] = blocks[(ia, ic)] + block if (ia, ic) in blocks else block
            entry[2] += f[row]
    graph = gtsam.GaussianFactorGraph()
    diag: dict[int, np.ndarray] = {}
    for key, (blocks, grads, f) in systems.items():
        for ia, k in enumerate(key):
            d = np.diag(blocks[(ia, ia)])
            diag[k] = diag[k] + d if k in diag else d.copy()
        if len(key) == 1:
            factor = gtsam.HessianFactor(key[0], blocks[(0, 0)], grads[0], f)
        elif len(key) == 2:
            factor = gtsam.HessianFactor(key[0], key[1], blocks[(0, 0)], blocks[(0, 1)], grads[0], blocks[(1, 1)], grads[1], f)
        else:
            factor = gtsam.HessianFactor(
                key[0], key[1], key[2],
                blocks[(0, 0)], blocks[(0, 1)], blocks[(0, 2)], grads[0],
                blocks[(1, 1)], blocks[(1, 2)], grads[1], blocks[(2, 2)], grads[2], f,
            )
        graph.push_back(factor)
    return graph, diag


def _damp(graph: gtsam.GaussianFactorGraph, diag: dict[int, np.ndarray], lam: float) -> gtsam.GaussianFactorGraph:
    damped = gtsam.GaussianFactorGraph()
    damped.push_back(graph)
    for key, d in diag.items():
        w = np.sqrt(lam * np.maximum(d, 1e-6))
        damped.add(gtsam.JacobianFactor(key, np.diag(w), np.zeros(len(d)), _unit(len(d))))
    return damped


def elimination_ordering(problem: Problem, present: set[int]) -> gtsam.Ordering:
    """Frames in time order, then the static unknowns (lengths, IMU
    calibrations) that every frame touches, so fill-in stays a band.
    Only keys in ``present`` (those in the graph) are ordered."""
    ordering = gtsam.Ordering()
    static = [keys.lengths()] + [keys.imu_calibration(i) for i in range(len(problem.rig.imus))]
    for k in [keys.config(t) for t in range(problem.num_frames)] + static:
        if k in present:
            ordering.push_back(k)
    return ordering


def retract(problem: Problem, state: State, delta: gtsam.VectorValues) -> State:
    """Apply a solved increment to every unknown (on the manifolds)."""
    T = problem.num_frames
    dx = np.zeros((T, NV))
    for t in range(T):
        k = keys.config(t)
        if delta.exists(k):
            dx[t] = delta.at(k)
    T_new, R_new = retract_configuration(state.T_world_pelvis, state.R_local, dx)
    lengths = state.lengths + (delta.at(keys.lengths()) if delta.exists(keys.lengths()) else 0.0)
    R_mount = state.calib.R_seg_imu.copy()
    heading = state.calib.heading.copy()
    for i in range(len(heading)):
        k = keys.imu_calibration(i)
        if delta.exists(k):
            d = delta.at(k)
            R_mount[i] = R_mount[i] @ lie.so3_exp(d[:3])
            heading[i] += d[3]
    return State(T_new, R_new, lengths, CalibrationState(R_mount, heading))


def total_cost(lins: list[Linearization]) -> float:
    return float(sum(np.sum(lin.cost) for lin in lins))


def optimise(problem: Problem, state: State, config: BatchConfig) -> tuple[State, SolveReport]:
    """Levenberg-Marquardt from ``state`` (module docstring)."""
    start = time.perf_counter()
    weights = contact_beliefs(problem, state, config)
    lins = linearize_all(problem, state, weights, config)
    cost = total_cost(lins)
    cost0, lam, it = cost, config.initial_lambda, 0
    bar = tqdm(total=config.max_iterations, desc="smoothing", unit="it", disable=not config.progress, leave=False)
    for it in range(1, config.max_iterations + 1):
        graph, diag = assemble(lins)
        ordering = elimination_ordering(problem, set(diag))
        while True:
            delta = _damp(graph, diag, lam).optimize(ordering)
            candidate = retract(problem, state, delta)
            if np.all(candidate.lengths > MIN_BONE_LENGTH_M):
                cand_lins = linearize_all(problem, candidate, weights, config)
                cand_cost = total_cost(cand_lins)
            else:  # a step through zero bone length is no step
                cand_lins, cand_cost = lins, np.inf
            if cand_cost < cost:
                break
            lam *= 10.0
            if lam > 1e8:
                break
        bar.update(1)
        if cand_cost >= cost:
            log.info("LM stopped: no decrease at lambda %.1e", lam)
            break
        improvement = (cost - cand_cost) / max(cost, 1e-12)
        state = candidate
        # re-infer the contacts on the new estimate (iteratively re-weighted)
        weights = contact_beliefs(problem, state, config)
        lins = linearize_all(problem, state, weights, config)
        cost = total_cost(lins)
        lam = max(lam / 10.0, 1e-9)
        bar.set_postfix(cost=f"{cost:.4g}")
        if improvement < config.relative_tolerance:
            break
    bar.close()
    families: dict[str, float] = {}
    for lin in lins:
        families[lin.family] = families.get(lin.family, 0.0) + float(np.sum(lin.cost))
    report = SolveReport(it, cost0, cost, families, time.perf_counter() - start)
    log.info("LM: %d iterations, cost %.4g -> %.4g in %.2f s", it, cost0, cost, report.seconds)
    return state, report


# --------------------------------------------------------------------------
# the offline smoother
# --------------------------------------------------------------------------


def estimate_from_state(problem: Problem, state: State, method: str) -> Estimate:
    """The :class:`Estimate` (configuration, keypoints, calibrations) of a state."""
    body = BodyModel.template().with_bone_lengths(state.lengths)
    kin = body.forward_kinematics(state.T_world_pelvis, state.R_local)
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
    )


def smooth(rec: Recording, config: BatchConfig = BatchConfig()) -> tuple[Estimate, SolveReport]:
    """Offline estimate of a whole recording (reads no truth)."""
    problem = build_problem(rec)
    state = initialise(problem, config.headset, config.init)
    state, report = optimise(problem, state, config)
    return estimate_from_state(problem, state, "egograph-batch"), report
