"""The factor graph that the offline smoother, the stream and the viewer
share: every factor family in one registry, and linearising them all.

::

    Problem + State + contact weights --linearize_all--> [Linearization]   (one or a few per family)
                                         for family in FAMILIES: family.linearize(Context)

A :class:`Family` says what it acts on (the frames of the graph, or only the
static unknowns: bone lengths and IMU calibrations), how it linearises its
items whose newest frame is one of the context's frames (vectorised over
all of them: one numpy call per family, :mod:`egograph.factors`), the frame
the viewer attributes an item to, and its viewer series. Adding a family is
one module in ``factors/`` (residual and Jacobians, with its config) plus
its config field in :class:`FactorsConfig` and one entry in
:data:`FAMILIES`; the solvers, the viewer's tables and the Jacobian test
iterate over the registry.

Contacts are inferred, not given: between iterations the contact weights
are re-estimated from the current estimate's sole heights and speeds
(:func:`contact_beliefs`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.factors.bone_lengths import BoneLengthConfig, linearize_bone_length_prior, linearize_bone_symmetry
from egograph.factors.contacts import (
    ContactConfig,
    linearize_contact,
    linearize_floor_clearance,
    sole_points_local,
)
from egograph.factors.core import CALIBRATION_DIM, CALIBRATION_HEADING, CALIBRATION_MOUNTING, BodyBatch, Linearization
from egograph.factors.headset import HeadsetConfig, linearize_headset, linearize_headset_clock_prior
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
from egograph.factors.learned_prior import LearnedPriorConfig, linearize_learned_prior
from egograph.factors.posture import PostureConfig, linearize_posture
from egograph.factors.smoothness import SmoothnessConfig, linearize_smoothness
from egograph.solvers.contact_inference import infer_contacts_from_batch
from egograph.solvers.initialise import InitConfig, height_from_headset
from egograph.solvers.problem import Problem, segment_seen
from egograph.solvers.state import State


def unseen_frames_columns(segment: str, config: "FactorsConfig") -> np.ndarray | None:
    """The calibration columns an IMU factor of ``segment`` leaves out on the
    frames that do not see the segment (``calibrate_on_seen_segments_only``):
    all of them (None), or all but the heading (``headings_on_every_frame``)
    and the mounting (``mountings_on_every_frame``; on the frames under the
    rate limit, :func:`_imu_orientation`)."""
    kept = []
    if segment in config.headings_on_every_frame:
        kept.append(CALIBRATION_HEADING)
    if segment in config.mountings_on_every_frame:
        kept.extend(CALIBRATION_MOUNTING)
    return np.delete(np.arange(CALIBRATION_DIM), kept) if kept else None


@dataclass(frozen=True)
class FactorsConfig:
    """Every family's settings (noise, kernels) and the initialiser's: what
    the offline smoother and the stream share.

    ``imu_acceleration`` None leaves the accelerometers out.
    ``families``: the graph's families, every registered one
    (:data:`FAMILIES`) by default; another tuple of :class:`Family` replaces them (e.g. ``FAMILIES + (mine,)``: a
    family of one's own, its settings bound in its ``linearize``).
    ``calibrate_on_seen_segments_only``: an IMU orientation factor informs
    its IMU's calibration (mounting and heading) only on frames where a
    camera sees both ends of its segment
    (:func:`~egograph.solvers.problem.segment_seen`; on every frame for a
    segment without keypoints at both ends, or a rig without cameras); on the
    others it holds the segment to the current calibration, except the
    heading of the IMUs on ``headings_on_every_frame`` (segment names),
    which every frame informs, and the mounting of those on
    ``mountings_on_every_frame``, which the unseen frames inform while the
    IMU's gyroscope reads under ``mountings_max_rate_rad_s`` (a causal
    estimate of an unseen limb lags it most when it turns fast, and the
    mounting would take the lag up). The streaming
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
    learned_prior: LearnedPriorConfig = field(default_factory=LearnedPriorConfig)
    contacts: ContactConfig = field(default_factory=ContactConfig)
    smoothness: SmoothnessConfig = field(default_factory=SmoothnessConfig)
    init: InitConfig = field(default_factory=InitConfig)
    calibrate_on_seen_segments_only: bool = False
    headings_on_every_frame: tuple[str, ...] = ()
    mountings_on_every_frame: tuple[str, ...] = ()
    mountings_max_rate_rad_s: float = float("inf")
    families: tuple["Family", ...] = field(default_factory=lambda: FAMILIES)

    def __post_init__(self):
        for name in ("headings_on_every_frame", "mountings_on_every_frame"):
            unknown = sorted(set(getattr(self, name)) - set(sk.SEGMENTS))
            if unknown:
                raise ValueError(f"{name}: no segments {unknown}; the body's are {list(sk.SEGMENTS)}")
        if not self.mountings_max_rate_rad_s > 0:
            raise ValueError(f"mountings_max_rate_rad_s must be positive, got {self.mountings_max_rate_rad_s}")

    def with_learned_prior(self, enabled: bool = True) -> "FactorsConfig":
        """These settings with the learned prior's family on or off (its own settings kept)."""
        return dataclasses.replace(self, learned_prior=dataclasses.replace(self.learned_prior, enabled=enabled))


def enable_learned_prior(config, enabled: bool = True):
    """``config`` (any estimator's settings holding ``factors``: BatchConfig,
    FixedLagConfig, ViewerConfig) with the learned prior's family on or off
    (a command's ``--no-learned-prior``)."""
    return dataclasses.replace(config, factors=config.factors.with_learned_prior(enabled))


# --------------------------------------------------------------------------
# the registry
# --------------------------------------------------------------------------


@dataclass
class Context:
    """What a family linearises from.

    Attributes:
        problem: the measurements on frames.
        state: the linearisation point.
        contact_weights: (T, 2, 4) contact beliefs of the sole points.
        template_lengths: (23,) the bone lengths' prior [m].
        config: every family's settings.
        keep: (T,) bool: the frames whose items are wanted (an item is
            wanted when its newest frame is kept).
        batch: the body of every frame of ``state``.
    """

    problem: Problem
    state: State
    contact_weights: np.ndarray
    template_lengths: np.ndarray
    config: FactorsConfig
    keep: np.ndarray
    batch: BodyBatch
    _taken: dict[bytes, BodyBatch] = field(default_factory=dict, repr=False)

    @cached_property
    def sole(self) -> tuple[np.ndarray, np.ndarray]:
        """The sole points of the body's own feet at the state's lengths
        (:func:`sole_points_local`), once for the floor and contact families."""
        return sole_points_local(self.batch.body)

    @property
    def frames(self) -> np.ndarray:
        """The kept frames' indices, ascending."""
        return np.flatnonzero(self.keep)

    def take(self, frames: np.ndarray) -> BodyBatch:
        """The sub-batch of ``frames``, one per set of frames: families on
        the same frames share its memos (:meth:`BodyBatch.memo`)."""
        key = np.asarray(frames, dtype=np.int64).tobytes()
        if key not in self._taken:
            self._taken[key] = self.batch.take(frames)
        return self._taken[key]

    def take_distinct(self, frames: np.ndarray) -> tuple[BodyBatch, np.ndarray]:
        """The sub-batch of the distinct frames of ``frames`` (N, k) and the
        row of each entry in it (N, k): a family whose items share frames
        (t-1, t, t+1) computes each frame's kinematic terms once."""
        distinct, rows = np.unique(np.asarray(frames, dtype=np.int64), return_inverse=True)
        return self.take(distinct), rows.reshape(np.shape(frames))

    def newest_in(self, frames: np.ndarray) -> np.ndarray:
        """(N,) bool: which of ``frames`` (N,) are kept (for items whose
        newest frame is ``frames``)."""
        return self.keep[np.asarray(frames, dtype=np.int64)]


@dataclass(frozen=True)
class Family:
    """One factor family of the graph.

    Attributes:
        name: the ``family`` of its linearisations.
        linearize: its linearisations in a :class:`Context` (none where it
            has no items there).
        static: it acts on the static unknowns only (bone lengths, IMU
            calibrations): added once, not per frame.
        attributed_role: the frame role (0, 1, 2) whose frame an item is
            counted at in the viewer (e.g. a three-frame term at its middle).
        series: its residual series under ``/residuals/<name>/`` in the
            viewer (``whitened`` first; :mod:`egograph.viz.residuals`).
        per_sensor: one linearisation per camera or IMU (or over all IMUs).
    """

    name: str
    linearize: Callable[[Context], list[Linearization]]
    static: bool = False
    attributed_role: int = 0
    series: tuple[str, ...] = ("whitened",)
    per_sensor: bool = False


def _headset(ctx: Context) -> list[Linearization]:
    p = ctx.problem
    sel = ctx.newest_in(p.headset_frames)
    if not np.any(sel):
        return []
    f = p.headset_frames[sel]
    config = ctx.config.headset
    if not headset_clock_estimated(p, config):
        return [linearize_headset(ctx.take(f), f, p.T_world_head[sel], config)]
    offset = ctx.state.calib.headset_clock_offset_s
    return [linearize_headset(ctx.take(f), f, p.T_world_head[sel], config, p.headset_rates[sel], offset)]


def headset_clock_estimated(problem: Problem, config: HeadsetConfig) -> bool:
    """Whether the headset's clock offset is an unknown of ``problem``: the
    config asks for it, the problem carries the headset's rates (offline)
    and has cameras to time the headset against."""
    has_headset = problem.headset_rates is not None and len(problem.headset_frames) > 0
    return config.estimate_clock_offset and has_headset and bool(problem.cameras)


def _headset_clock_prior(ctx: Context) -> list[Linearization]:
    if not headset_clock_estimated(ctx.problem, ctx.config.headset):
        return []
    return [linearize_headset_clock_prior(ctx.state.calib.headset_clock_offset_s, ctx.config.headset)]


def _keypoints(ctx: Context) -> list[Linearization]:
    out = []
    for cam in ctx.problem.cameras:
        sel = ctx.newest_in(cam.frames)
        if np.any(sel):
            f = cam.frames[sel]
            out.append(linearize_keypoints(
                ctx.take(f), f, cam.pixels[sel], cam.depth[sel], cam.confidence[sel], cam.visible[sel], cam.camera,
                ctx.config.keypoints,
            ))  # fmt: skip
    return out


def _imu_orientation(ctx: Context) -> list[Linearization]:
    out = []
    for imu in ctx.problem.imus:
        sel = ctx.newest_in(imu.frames)
        if not np.any(sel):
            continue
        f, meas = imu.frames[sel], imu.orientations.take(sel)
        lin = linearize_imu_orientation(ctx.take(f), f, meas, imu.segment, imu.index, ctx.state.calib, ctx.config.imu)
        if ctx.config.calibrate_on_seen_segments_only:
            segment = sk.SEGMENTS[imu.segment]
            unseen = ~segment_seen(ctx.problem, imu.segment)[f]
            lin = lin.with_items_zeroed("calibration", unseen, unseen_frames_columns(segment, ctx.config))
            if segment in ctx.config.mountings_on_every_frame:
                fast = np.linalg.norm(meas.omega_sensor, axis=-1) > ctx.config.mountings_max_rate_rad_s
                lin = lin.with_items_zeroed("calibration", unseen & fast, CALIBRATION_MOUNTING)
        out.append(lin)
    return out


def _imu_acceleration(ctx: Context) -> list[Linearization]:
    config, p = ctx.config.imu_acceleration, ctx.problem
    if config is None:
        return []
    out = []
    for imu in p.imus:
        if imu.point is None:
            continue
        sel = ctx.newest_in(np.minimum(imu.accel_frames + 1, p.num_frames - 1))  # the item's newest frame is t + 1
        if not np.any(sel):
            continue
        t = imu.accel_frames[sel]
        f = np.stack([t - 1, t, t + 1], axis=1)
        out.append(linearize_imu_acceleration(
            *ctx.take_distinct(f), f, p.dt_s[t - 1], p.dt_s[t],
            imu.v_world[sel], imu.v_rate[sel], imu.point, imu.index, ctx.state.calib, config, imu.aligned_offset_s,
        ))  # fmt: skip
    return out


def _calibration_prior(ctx: Context) -> list[Linearization]:
    if not ctx.problem.imus:
        return []
    return [linearize_calibration_prior(ctx.state.calib, ctx.config.calibration_prior)]


def _mounting_twist(ctx: Context) -> list[Linearization]:
    if not ctx.problem.imus:
        return []
    held, axes, sigmas = mounting_twist_axes(ctx.problem.rig.imus, ctx.batch.body, ctx.config.calibration_prior)
    return [linearize_mounting_twist(ctx.state.calib.R_seg_imu[held], held, axes, sigmas)] if len(held) else []


def _bone_length_prior(ctx: Context) -> list[Linearization]:
    return [linearize_bone_length_prior(ctx.state.lengths, ctx.template_lengths, ctx.config.bone_lengths)]


def _bone_symmetry(ctx: Context) -> list[Linearization]:
    return [linearize_bone_symmetry(ctx.state.lengths, ctx.config.bone_lengths)]


def _joint_limits(ctx: Context) -> list[Linearization]:
    return [linearize_joint_limits(ctx.take(ctx.frames), ctx.frames, ctx.config.joint_limits)]


def _posture(ctx: Context) -> list[Linearization]:
    return [linearize_posture(ctx.take(ctx.frames), ctx.frames, ctx.config.posture)]


def _learned_prior(ctx: Context) -> list[Linearization]:
    prior = ctx.problem.pose_prior
    if prior is None:
        return []
    f = ctx.frames
    return [linearize_learned_prior(ctx.take(f), f, prior.R_local[f], prior.sigma_rad[f], ctx.config.learned_prior)]


def _floor_clearance(ctx: Context) -> list[Linearization]:
    return [linearize_floor_clearance(ctx.take(ctx.frames), ctx.frames, ctx.problem.scene, ctx.config.contacts, ctx.sole)]


def _contact(ctx: Context) -> list[Linearization]:
    newest = ctx.frames[ctx.frames >= 1]
    return [contact_linearization(ctx, newest)] if len(newest) else []


def contact_linearization(ctx: Context, newest: np.ndarray) -> Linearization:
    """Contact factors between each frame of ``newest`` (all >= 1) and the
    frame before it, at ``ctx.contact_weights``."""
    pairs = np.stack([newest - 1, newest], axis=1)
    return linearize_contact(
        *ctx.take_distinct(pairs), pairs, ctx.problem.dt_s[newest - 1], ctx.contact_weights[newest],
        ctx.problem.scene, ctx.config.contacts, ctx.sole,
    )  # fmt: skip


def _smoothness(ctx: Context) -> list[Linearization]:
    newest = ctx.frames[ctx.frames >= 2]
    if not len(newest):
        return []
    f = np.stack([newest - 2, newest - 1, newest], axis=1)
    dt = ctx.problem.dt_s
    return [linearize_smoothness(
        ctx.take(f[:, 0]), ctx.take(f[:, 1]), ctx.take(f[:, 2]), f, dt[newest - 2], dt[newest - 1], ctx.config.smoothness
    )]  # fmt: skip


HEADSET = Family("headset", _headset, series=("whitened", "rotation_deg", "position_m"))
KEYPOINTS = Family("keypoints", _keypoints, series=("whitened", "pixel_px", "range_m", "weight"), per_sensor=True)
IMU_ORIENTATION = Family("imu_orientation", _imu_orientation, series=("whitened", "angle_deg"), per_sensor=True)
IMU_ACCELERATION = Family(
    "imu_acceleration", _imu_acceleration, attributed_role=1, series=("whitened", "error_m_s2"), per_sensor=True
)
CALIBRATION_PRIOR = Family(
    "calibration_prior", _calibration_prior, static=True, series=("whitened", "mounting_deg", "heading_deg"), per_sensor=True
)
HEADSET_CLOCK_PRIOR = Family("headset_clock_prior", _headset_clock_prior, static=True)
MOUNTING_TWIST = Family("mounting_twist", _mounting_twist, static=True, series=("whitened", "twist_deg"), per_sensor=True)
BONE_LENGTH_PRIOR = Family("bone_length_prior", _bone_length_prior, static=True, series=("whitened", "error_m"))
BONE_SYMMETRY = Family("bone_symmetry", _bone_symmetry, static=True, series=("whitened", "difference_m"))
JOINT_LIMITS = Family("joint_limits", _joint_limits, series=("whitened", "excess_deg"))
POSTURE = Family("posture", _posture, series=("whitened", "twist_deg", "hinge_plane_deg"))
LEARNED_PRIOR = Family("learned_prior", _learned_prior, series=("whitened", "angle_deg"))
FLOOR_CLEARANCE = Family("floor_clearance", _floor_clearance, series=("whitened", "penetration_m"))
CONTACT = Family("contact", _contact, attributed_role=1, series=("whitened", "velocity_m_s", "height_m"))
SMOOTHNESS = Family(
    "smoothness", _smoothness, attributed_role=1,
    series=("whitened", "root_rotation_deg_s", "root_position_m_s", "joints_deg_s"),
)  # fmt: skip

FAMILIES: tuple[Family, ...] = (
    HEADSET,
    KEYPOINTS,
    IMU_ORIENTATION,
    IMU_ACCELERATION,
    CALIBRATION_PRIOR,
    HEADSET_CLOCK_PRIOR,
    MOUNTING_TWIST,
    BONE_LENGTH_PRIOR,
    BONE_SYMMETRY,
    JOINT_LIMITS,
    POSTURE,
    LEARNED_PRIOR,
    FLOOR_CLEARANCE,
    CONTACT,
    SMOOTHNESS,
)
"""Every family of the graph, in the order they are linearised."""

FAMILY_BY_NAME: dict[str, Family] = {f.name: f for f in FAMILIES}
"""The registered families by name (the viewer's lookup)."""


# --------------------------------------------------------------------------
# linearising the graph
# --------------------------------------------------------------------------


def body_batch(state: State) -> BodyBatch:
    """All frames of ``state`` on the template body with the state's bone lengths."""
    return BodyBatch(BodyModel.template().with_bone_lengths(state.lengths), state.T_world_pelvis, state.R_local)


def context(
    problem: Problem,
    state: State,
    contact_weights: np.ndarray,
    template_lengths: np.ndarray,
    config: FactorsConfig,
    newest: np.ndarray | None = None,
    batch: BodyBatch | None = None,
) -> Context:
    """The :class:`Context` of every frame (``newest`` None) or of the items
    whose newest frame is one of ``newest`` (frame indices); ``batch`` is
    :func:`body_batch` of ``state`` where the caller has it already."""
    keep = np.zeros(problem.num_frames, dtype=bool)
    keep[np.arange(problem.num_frames) if newest is None else np.asarray(newest, dtype=int)] = True
    batch = body_batch(state) if batch is None else batch
    batch.kin  # once for all frames: every family's take() slices it
    return Context(problem, state, contact_weights, template_lengths, config, keep, batch)


def linearize_all(
    problem: Problem,
    state: State,
    contact_weights: np.ndarray,
    template_lengths: np.ndarray,
    config: FactorsConfig,
    newest: np.ndarray | None = None,
    static: bool = True,
    batch: BodyBatch | None = None,
) -> list[Linearization]:
    """Every factor of ``config``'s families (:data:`FAMILIES` by default), linearised at ``state``.

    ``contact_weights`` (T, 2, 4) are the current contact beliefs of the
    sole points (:func:`contact_beliefs`); ``template_lengths`` (23,) [m]
    the bone lengths' prior (:func:`problem_template_lengths`). ``newest``
    (frame indices) keeps only the items whose newest frame is one of them
    (a sliding window adds the factors of its new frames this way; default:
    every frame); ``static`` adds the static families (priors on the bone
    lengths and IMU calibrations); ``batch`` is :func:`body_batch` of
    ``state`` where the caller has it already (the stream: shared with
    :func:`contact_beliefs`, the feet's geometry with it).
    """
    ctx = context(problem, state, contact_weights, template_lengths, config, newest, batch)
    return [lin for fam in config.families if static or not fam.static for lin in fam.linearize(ctx)]


def problem_template_lengths(problem: Problem, config: FactorsConfig) -> np.ndarray:
    """(23,) prior bone lengths [m]: the template at the height implied by the headset."""
    return BodyModel.template(height_from_headset(problem, config.headset)).bone_lengths


def contact_beliefs(problem: Problem, state: State, config: FactorsConfig, batch: BodyBatch | None = None) -> np.ndarray:
    """(T, 2, 4) contact weights of the sole points inferred from ``state``
    (``batch``: its :func:`body_batch` where the caller has it) and the
    feet's IMU accelerations."""
    return infer_contacts_from_batch(
        body_batch(state) if batch is None else batch, problem.stamps_ns, problem.scene, config.contacts, foot_acceleration_mps2=problem.foot_acceleration_mps2
    )


def relinearize_contacts(
    lins: list[Linearization], problem: Problem, state: State, contact_weights: np.ndarray, config: FactorsConfig
) -> list[Linearization]:
    """``lins`` with the contact factors of every frame relinearised at new ``contact_weights``."""
    if CONTACT not in config.families:
        return lins
    (new,) = CONTACT.linearize(context(problem, state, contact_weights, np.zeros(0), config))
    return [new if lin.family == CONTACT.name else lin for lin in lins]


def total_cost(lins: list[Linearization]) -> float:
    """Sum of every item's cost, 0.5 ||r||^2."""
    return float(sum(np.sum(lin.cost) for lin in lins))


def without_lengths(lins: list[Linearization]) -> list[Linearization]:
    """``lins`` with the bone lengths held: their Jacobians dropped (a family
    that only has them then adds nothing to the linear system)."""
    return [lin.without("lengths") for lin in lins]

