"""Real-time estimation: the offline smoother's factors in a sliding window
over GTSAM's fixed-lag smoothers, one frame at a time.

::

    message --> FrameAssembler --> frame t --> predict x_t (last pose, IMU segments turned as their IMUs)
        [--> the learned prior's prediction of frame t from the last second (StreamingPrior), if enabled]
        --> linearise the factors whose newest frame is t (graph.linearize_all)
        --> one LinearContainerFactor over  config(t-2) config(t-1) config(t)  lengths  imu_calibration(i)
        --> IncrementalFixedLagSmoother (ISAM2) | BatchFixedLagSmoother  (lag, e.g. 1 s)
        --> newest frame's estimate now; frames older than the lag: their smoothed estimate

Why linear containers instead of Python ``CustomFactor`` s: GTSAM's
optimisers hand every Python factor call a copy of the whole ``Values`` and
call it once per factor, so the families' vectorised numpy linearisation
(the same code as offline) runs here, once per frame and iteration, and
GTSAM receives ``LinearContainerFactor`` s (a Hessian and its linearisation
point) that it re-centres, eliminates and marginalises in C++. Each frame is
relinearised while it is the newest (its previous linearisation is removed
from the smoother and replaced): Gauss-Newton iterations on the newest
frame, damped by a transient prior at the current estimate (GTSAM sees only
quadratic models and cannot control the step), until a step is small
against that damping (``step_tolerance``) or after ``iterations`` of them;
older frames keep their last linearisation. Each frame also keeps weak
motion priors from its prediction: relative to the frame it was predicted
from (``prediction_sigma``) and, weaker, at the prediction itself
(``anchor_sigma``); they determine the joints no sensor sees before the
constant-velocity factors reach them.

Variables. Each frame is one Vector(75) key ``config(t)``: an increment
``delta`` on an anchor configuration fixed when the frame is created (its
prediction): root ``R = R_a Exp(delta[0:3])``, ``p = p_a + delta[3:6]``
(world), joints ``R_j = R_a,j Exp(delta_j)``. The families' Jacobians (right
perturbations at the current estimate) are carried to these coordinates by
the SO(3) right Jacobian of ``delta``. IMU calibrations are Vector(5) keys on
an anchor likewise (mounting ``R_a Exp(d[0:3])``, heading ``h_a + d[3]``,
clock offset ``o_a + d[4]``),
the bone lengths a Vector(23) key. The static keys (lengths, calibrations)
are re-stamped with the newest time on every update so the smoother never
marginalises them; the information of the frames it marginalises stays on
them through the marginal factors.

Cold start without a T-pose: mountings start at identity and headings at 0,
with the calibration prior's sigmas. While a calibration is uncertain, its
IMU's factors are down-weighted by that uncertainty ("consider" covariance):
the residual's covariance becomes ``I + J_c Sigma_c J_c^T`` (whitened units,
``J_c`` the factor's Jacobian on the calibration, ``Sigma_c`` the
calibration's current marginal covariance from the smoother, refreshed every
``covariance_every`` frames). The weight grows as the calibration converges,
not by a timer. The calibrations learn only from frames where the cameras
see both ends of the IMU's segment (``calibrate_on_seen_segments_only``,
on by default here): in an unseen frame the segment's orientation comes
from the causal prediction and the IMU itself, so its IMU residual is the
prediction's lag, and the mounting took it up (from the nominal placement,
12.4 deg off on average, it drifted to 16.9 deg; see :class:`FixedLagConfig`).
An unseen frame's IMU factor then holds its segment to the current
calibration at full weight: it has no calibration Jacobian, so the consider
weighting above leaves it alone. Down-weighting it by the calibration's
uncertainty all the same (a Schmidt consider parameter) was measured worse
on every figure, foot skate most (:class:`FixedLagConfig`): the limb then
follows the prediction, which lags, instead of its IMU. The shanks' IMUs
learn their headings on every frame all the same
(``headings_on_every_frame``, :data:`HEADINGS_ON_EVERY_FRAME`): the
glasses' cameras see a whole shank in 6-7 % of the frames (under 2 %
in most clips), so under the rule their headings (tens of degrees off in a
real device) never moved from 0, and for a near-vertical shank a heading
error is a turn about its long axis, which the knee's hinge carried to the
thigh (legs 25-38 deg off). The hip's and knee's priors (posture, learned
prior) are what tells that turn apart from the heading. With the learned
prior their mountings learn on the unseen frames too while the shank
turns slower than :data:`MOUNTING_MAX_RATE_RAD_S`
(``mountings_on_every_frame``): the lag that corrupted the mountings is
largest in a fast swing, and a slow shank (stance, standing) is held by
the foot's contact and the learned prior's hip and knee. Without the
prior, nothing but the posture prior holds the leg's own turn, and the
mountings learned so ran off (the realistic profile's stream 5.80 ->
6.21 cm), so there they learn on the seen frames only. The first frame's
guess turns a clearly bent elbow or knee that the inverse kinematics bent
backwards to the flexion side (``InitConfig.flex_clear_bends``): a single
frame's first step against the joint limits otherwise turned the limb,
and the IMU's calibration took the turn up for good (a forearm 124 deg off
through a whole clip).

Failures. Any exception of GTSAM during an update (indeterminate system,
keys left behind, ...) is caught and logged as one warning line with its
cause (:func:`failure_cause`: GTSAM's message without its paragraphs of
advice); the smoother is rebuilt from the
last good estimate (the newest good frame with a prior of
``recovery_sigma``, the static unknowns with their last marginal
covariances) and the frame is retried once; if that fails too it is skipped
(its output is the prediction, logged as an error). The stream never dies. After a gap longer
than the lag the window closes and a fresh smoother carries the static
unknowns over with their marginal covariances (:meth:`FixedLagEstimator._close_window_after_gap`).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace

import gtsam
import numpy as np

from egograph import keys, lie
from egograph.body import skeleton as sk
from egograph.body.model import NV, BodyModel
from egograph.factors.core import CALIBRATION_DIM, CalibrationState, Linearization, load_compiled_kernels
from egograph.factors.contacts import NUM_FEET, ContactConfig
from egograph.factors.imu_acceleration import imu_point
from egograph.factors.imu_orientation import placement_segment
from egograph.factors.learned_prior import LearnedPriorConfig
from egograph.factors.smoothness import SmoothnessConfig
from egograph.messages import Message
from egograph.prior.predict import StreamingPrior, prior_fits_scene, usable_prior
from egograph.recording import Rig, Scene
from egograph.solvers.alignment import acceleration_magnitudes, hat_averages
from egograph.solvers.assembly import StackedSystem, stack
from egograph.solvers.batch import BONE_LENGTH_BOUNDS
from egograph.solvers.contact_inference import foot_of_imu_segment
from egograph.solvers.graph import IMU_ORIENTATION, FactorsConfig, body_batch, contact_beliefs, linearize_all
from egograph.solvers.framing import FrameAssembler, FrameMeasurements
from egograph.solvers.initialise import InitConfig, height_from_headset, initialise
from egograph.solvers.problem import CameraData, ImuData, JointRotationPrior, Problem, ProblemError
from egograph.solvers.state import State

log = logging.getLogger(__name__)

BACKENDS = ("isam2", "batch")

CAUSAL_SMOOTHNESS = SmoothnessConfig(q_joint=600.0, kernel=None)
"""The constant-velocity prior of the streaming estimator: Gaussian and
loose, unlike the offline default. The causal estimate of the newest frame
has no later frame to balance a tight prior, so a tight one makes it lag
behind its measurements; measured (causal MPJPE, 1 s lag, seed 0): on the
8 s procedural motion 5.13 cm with this, 9.52 cm with the offline default
(Huber at 1 sigma, q_joint 60) and 5.44 cm with Huber at q_joint 600; on 6
Bandai clips 9.57 against 9.19 cm with the offline default."""

CAUSAL_LEARNED_PRIOR = LearnedPriorConfig(sigma_scale=1.5)
"""The streaming estimator's learned prior: its sigmas scaled by 1.5 (the
offline smoother's 2). Chosen on the tuning clips once the shanks'
mountings learned on slow frames (docs/decisions.md "The stream's shank
mountings on slow frames"); the offline smoother's was chosen on its own
(docs/decisions.md "The factor's joints and noise")."""

CAUSAL_CONTACTS = ContactConfig(still_acceleration_mps2=3.0, sigma_velocity_mps=0.1)
"""The streaming estimator's contacts. A sole point in contact moves at 0.1
m/s per axis (the offline smoother's 0.05): chosen on the tuning clips by
the causal MPJPE (docs/decisions.md "The contact velocity's sigma"). Its
inference: where a foot's IMU (shank or foot) measured the frame interval,
its stillness takes the place of the estimate's sole speed
(:func:`~egograph.solvers.contact_inference.foot_stillness`): the newest
frame's speed is its prediction's, and an unseen foot held at
its last pose looked planted and stayed pinned while the body walked on
(measured in :class:`~egograph.factors.contacts.ContactConfig` and at
``prediction_follows_imus``)."""


HEADINGS_ON_EVERY_FRAME = ("l_shank", "r_shank")
"""The segments whose IMU headings the stream learns on every frame, not
only where the cameras see the segment (module docstring); chosen on the
tuning clips (docs/decisions.md "The stream's leg calibrations")."""

MOUNTINGS_ON_EVERY_FRAME = ("l_shank", "r_shank")
"""The segments whose IMU mountings the stream learns on the unseen frames
too, below :data:`MOUNTING_MAX_RATE_RAD_S`, when it has the learned prior
(module docstring); without it they learn on the seen frames only."""

MOUNTING_MAX_RATE_RAD_S = 3.0
"""The gyroscope rate [rad/s] under which an unseen frame informs a
:data:`MOUNTINGS_ON_EVERY_FRAME` mounting; both chosen on the tuning clips
(docs/decisions.md "The stream's shank mountings on slow frames")."""


@dataclass(frozen=True)
class FixedLagConfig:
    """Settings of the streaming estimator.

    Attributes:
        factors: every family's noise and the initialiser (as offline,
            but with the :data:`CAUSAL_SMOOTHNESS` prior and without the
            accelerometer factor: set ``imu_acceleration`` to use it, the
            window then carries each IMU's specific force at its middle
            frame). Measured (causal MPJPE, 1 s lag, 8 s procedural motion,
            seed 0): 5.16 cm without, 9.57 cm with sigma 1 m/s^2, 9.08 cm
            with 3 m/s^2 (occluded 12.9 -> 25.7 cm), median latency 24 ->
            40 ms. A frame's factors are relinearised only while it is the
            newest (linear containers after), and the accelerometer couples
            three frames' rotations strongly and nonlinearly; offline, where
            every factor is relinearised at every iteration, it halves the
            error of the unseen legs. The IMU calibrations learn only on
            frames whose segment the cameras see
            (``calibrate_on_seen_segments_only``, module docstring), the
            shanks' headings on every frame (:data:`HEADINGS_ON_EVERY_FRAME`)
            and, with the learned prior, their mountings on every slow one
            (:data:`MOUNTINGS_ON_EVERY_FRAME`).
            Measured before that exception (causal, 1 s lag, 21 Bandai
            clips, seed 0; every frame / seen frames only): MPJPE 5.84 / 4.90 cm, occluded 12.15
            / 10.07, bone orientation 23.7 / 15.3 deg, IMU mounting at the
            end 16.9 / 11.0 deg (its swing 13.3 / 6.6), jitter 11.1 / 10.3
            mm, foot skate 12.1 / 11.2 mm per frame, fixed-lag smoothed
            MPJPE 5.02 / 4.48 cm. The unseen frames' IMU factors also
            down-weighted by the calibration's uncertainty: 5.19 cm,
            occluded 10.65, orientation 18.4, mounting 13.6, jitter 11.7;
            in the benchmark (21 clips x 3 seeds) 5.19 against 4.96 cm and
            foot skate 17.0 against 11.6. Calibration held at the nominal
            placement (prior sigmas 0.06 deg): 5.22 cm, mounting 12.4 deg.
        lag_s: smoother lag [s]: frames older than this leave the window.
        backend: "isam2" (IncrementalFixedLagSmoother) or "batch"
            (BatchFixedLagSmoother, for comparison).
        iterations: the most Gauss-Newton relinearisations of the newest
            frame per update.
        step_tolerance: the relinearisations stop after a step of the newest
            frame's increment below this share of ``damping_sigma`` in every
            component (0: always ``iterations``). Most frames converge in
            one or two; the damped steps of a fast or mispredicted frame
            need more (docs/decisions.md "The stream's iterations").
        covariance_every: frames between refreshes of the IMU calibrations'
            marginal covariances (for the consider down-weighting).
        first_frame_sigma: sigmas of the weak prior on the first frame's
            configuration increment: (root rotation [rad], root position [m],
            joint rotation [rad]); it only fixes what no sensor sees.
        prediction_sigma: the same for the weak prior of every later frame
            relative to the frame it was predicted from (a random-walk motion
            prior that keeps the joints no sensor sees determined before the
            constant-velocity factors reach them): the frame's increment
            minus that frame's change since the prediction,
            ``delta_t - (delta_s - delta_s,0)``, so the prior follows the
            earlier frame as the window smooths it. It is a prior at the
            prediction itself when that frame has left the window. Measured
            (causal, 1 s lag, 21 Bandai clips, seed 0), against the prior at
            the prediction alone (which kept pulling every frame towards the
            earlier frame's causal estimate): MPJPE 6.17 -> 5.77 cm, occluded
            12.86 -> 12.24, bone orientation 26.3 -> 22.7 deg, IMU mounting
            at the end 17.2 -> 15.5 deg, but foot skate 11.7 -> 18.2 mm per
            frame and jitter 10.9 -> 12.1 mm (the causal output moves with
            every revision of the window); see ``anchor_sigma``.
        anchor_sigma: the same for a second, weaker prior of every later
            frame at its prediction (None: none). It damps the revisions of
            the causal output. Measured as above, with the relative prior:
            (0.45, 0.15, 0.3) MPJPE 5.84 cm, occluded 12.15, orientation
            23.7 deg, mounting 16.9, skate 12.1, jitter 11.1, fixed-lag
            smoothed output 5.46 -> 5.02 cm; (0.6, 0.2, 0.4) 5.72 / 11.97 /
            23.0 / 16.2 / 13.4 / 11.3, smoothed 4.89; (0.9, 0.3, 0.6) 5.69 /
            11.96 / 22.9 / 15.8 / 15.0 / 11.6, smoothed 4.96.
        prediction_velocity_scale: the prediction extrapolates this share of
            the last frames' velocity (1: constant velocity, 0: the last
            pose). Extrapolating lets the joints that no sensor sees run
            away (the legs fold up within a few frames); measured on the 21
            Bandai clips, seed 0: causal MPJPE 9.45 cm with 0, 11.79 cm with
            0.5, worse with 1.
        prediction_follows_imus: the prediction turns each IMU's segment as
            its IMU turned since the last frame (:meth:`FixedLagEstimator._turned_with_imus`),
            so that the prediction prior does not hold a moving limb back
            against its own IMU (and the mounting with it). Measured (causal,
            1 s lag, 21 Bandai clips, seed 0, with :data:`CAUSAL_CONTACTS`):
            MPJPE 6.37 cm holding the last pose, 6.16 turning; IMU mounting
            at the end 22.6 -> 20.8 deg.
        damping_sigma: the same for the damping prior of each iteration
            (the step's scale: Levenberg damping as a factor).
        length_bound_sigma_m: sigma pulling a bone length back inside its
            bounds (those of the offline smoother) [m].
        recovery_sigma: the same for the prior that restarts a failed window.
        imu_max_age_s: an IMU sample older than this is not used for a frame [s].
        hold_after_gap_s: a gap longer than this between frames holds the
            last pose as the prediction instead of extrapolating [s].
    """

    factors: FactorsConfig = field(
        default_factory=lambda: FactorsConfig(
            smoothness=CAUSAL_SMOOTHNESS, contacts=CAUSAL_CONTACTS, imu_acceleration=None, learned_prior=CAUSAL_LEARNED_PRIOR,
            calibrate_on_seen_segments_only=True, headings_on_every_frame=HEADINGS_ON_EVERY_FRAME,
            mountings_on_every_frame=MOUNTINGS_ON_EVERY_FRAME, mountings_max_rate_rad_s=MOUNTING_MAX_RATE_RAD_S,
            init=InitConfig(flex_clear_bends=True),
        )
    )
    lag_s: float = 1.0
    backend: str = "isam2"
    iterations: int = 6
    step_tolerance: float = 0.6
    covariance_every: int = 10
    first_frame_sigma: tuple[float, float, float] = (1.0, 1.0, 1.0)
    prediction_sigma: tuple[float, float, float] = (0.3, 0.1, 0.2)
    anchor_sigma: tuple[float, float, float] | None = (0.45, 0.15, 0.3)
    prediction_velocity_scale: float = 0.0
    prediction_follows_imus: bool = True
    damping_sigma: tuple[float, float, float] = (0.05, 0.05, 0.1)
    length_bound_sigma_m: float = 0.001
    recovery_sigma: tuple[float, float, float] = (0.02, 0.01, 0.05)
    imu_max_age_s: float = 0.05
    hold_after_gap_s: float = 0.25

    def __post_init__(self):
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        if not self.lag_s > 0:
            raise ValueError(f"lag_s must be positive, got {self.lag_s}")
        if self.iterations < 1:
            raise ValueError(f"iterations must be >= 1, got {self.iterations}")
        if not self.step_tolerance >= 0:
            raise ValueError(f"step_tolerance must be >= 0, got {self.step_tolerance}")


@dataclass(frozen=True)
class FrameEstimate:
    """The estimate of one frame.

    Attributes:
        frame: frame number in the stream (0, 1, ...); stamp_ns: its stamp.
        T_world_pelvis: (4, 4); R_local: (23, 3, 3); keypoints: (15, 3) [m], world.
        bone_lengths: (23,) [m].
        R_seg_imu: (I, 3, 3) mountings, heading: (I,) [rad] and
            clock_offset_s: (I,) [s], in rig IMU order.
        predicted: True when the frame was not solved (skipped after a failure).
    """

    frame: int
    stamp_ns: int
    T_world_pelvis: np.ndarray
    R_local: np.ndarray
    keypoints: np.ndarray
    bone_lengths: np.ndarray
    R_seg_imu: np.ndarray
    heading: np.ndarray
    clock_offset_s: np.ndarray
    predicted: bool = False


@dataclass(frozen=True)
class StreamOutput:
    """What one completed frame produced.

    Attributes:
        newest: the causal estimate of the frame just completed.
        finalised: frames that left the window at this update, with their
            smoothed (fixed-lag) estimate, oldest first.
        latency_s: wall time of the update [s] (from the completing message
            to the estimate).
        recovered: the smoother failed and was rebuilt during this update.
        relinearisations: how often the newest frame was relinearised
            (``FixedLagConfig.step_tolerance``; 0 when it was not solved).
    """

    newest: FrameEstimate
    finalised: list[FrameEstimate]
    latency_s: float
    recovered: bool = False
    relinearisations: int = 0


def failure_cause(exc: BaseException) -> str:
    """One line naming a failure: the exception's type and the first
    paragraph of its message, its lines joined. GTSAM's exceptions explain
    themselves over a dozen lines (the indeterminate system's: the variable,
    then a paragraph of advice and links); the first paragraph names the
    cause and the variable."""
    paragraphs = [" ".join(p.split()) for p in str(exc).strip().split("\n\n")]
    first = next((p for p in paragraphs if p), "")
    return f"{type(exc).__name__}: {first}" if first else type(exc).__name__


class _Frame:
    """A frame alive in the window: its anchor, increment (``delta``, (75,))
    and measurements; its configuration is cached per increment."""

    def __init__(self, index: int, stamp_ns: int, T_anchor: np.ndarray, R_anchor: np.ndarray, measurements: FrameMeasurements):
        self.index, self.stamp_ns, self.measurements = index, stamp_ns, measurements
        self.T_anchor, self.R_anchor = T_anchor, R_anchor
        self.solved = False
        self.predicted_from: tuple[int, np.ndarray] | None = None  # (frame index, its increment then)
        self.delta = np.zeros(NV)

    @property
    def delta(self) -> np.ndarray:
        return self._delta

    @delta.setter
    def delta(self, value: np.ndarray) -> None:
        self._delta = np.asarray(value, dtype=float)
        self._configuration = None

    def configuration(self) -> tuple[np.ndarray, np.ndarray]:
        """(T_world_pelvis (4, 4), R_local (23, 3, 3)) at the current increment."""
        if self._configuration is None:
            self._configuration = _anchored(self.T_anchor, self.R_anchor, self._delta)
        return self._configuration


def _world_rotation(T_world_pelvis: np.ndarray, R_local: np.ndarray, segment: int) -> np.ndarray:
    """(3, 3) world rotation of ``segment`` in one configuration (its chain of joint rotations)."""
    R = np.eye(3)
    j = segment
    while j > 0:
        R = R_local[j - 1] @ R
        j = sk.PARENTS[j]
    return T_world_pelvis[:3, :3] @ R


def _anchored(T_anchor: np.ndarray, R_anchor: np.ndarray, delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Configuration at ``delta`` (75,) on an anchor (module docstring)."""
    T = T_anchor.copy()
    T[:3, :3] = T_anchor[:3, :3] @ lie.so3_exp(delta[0:3])
    T[:3, 3] = T_anchor[:3, 3] + delta[3:6]
    R = R_anchor @ lie.so3_exp(delta[6:].reshape(sk.NUM_BONES, 3))
    return T, R


class FixedLagEstimator:
    """Streaming estimator (module docstring).

    ``est = FixedLagEstimator(rig, body, config); for msg in stream: out = est.push(msg)``;
    ``est.finish()`` at the end of the stream returns the last frame and
    every frame still in the window.

    Args:
        rig: the device's nominal calibration.
        body: prior body model (its bone lengths are the lengths' prior);
            None: the template at the height implied by the first headset pose.
        config: settings.
        scene: floor and obstacles (default: floor at z = 0).
    """

    def __init__(self, rig: Rig, body: BodyModel | None = None, config: FixedLagConfig = FixedLagConfig(), scene: Scene = Scene()):
        if list(rig.keypoint_names) != list(sk.KEYPOINTS):
            raise ProblemError(f"rig keypoints {rig.keypoint_names} differ from the body's {sk.KEYPOINTS}")
        load_compiled_kernels()  # before the first frame, not during it
        self.rig = rig
        self.config = config
        self.scene = scene
        self._prior_body = body
        self._assembler = FrameAssembler(rig, int(config.imu_max_age_s * 1e9))
        self._segments = [placement_segment(p) for p in rig.imus]
        self._points = [imu_point(p) for p in rig.imus]
        self._feet = [foot_of_imu_segment(p.segment) for p in rig.imus]
        self._frames: list[_Frame] = []
        self._next_index = 0
        self._t0_ns: int | None = None
        self._template: np.ndarray | None = None
        self._lengths: np.ndarray | None = None
        self._lengths_raw: np.ndarray | None = None
        n_imu = len(rig.imus)
        self._calib_anchor = CalibrationState(np.tile(np.eye(3), (n_imu, 1, 1)), np.zeros(n_imu))
        self._calib_delta = np.zeros((n_imu, CALIBRATION_DIM))
        prior = config.factors.calibration_prior
        sigma0 = np.array([prior.sigma_mounting_rad] * 3 + [prior.sigma_heading_rad, prior.sigma_clock_offset_s])
        self._calib_cov = np.tile(np.diag(sigma0**2), (n_imu, 1, 1))
        self._lengths_cov: np.ndarray | None = None
        self._smoother = None
        self._transient: list[int] = []
        self._updates = 0
        self.recoveries = 0
        self.skipped = 0
        self._last: tuple[list[Linearization], np.ndarray] = ([], np.zeros(0, dtype=np.int64))
        prior = usable_prior(rig, config.factors.learned_prior)
        if prior is not None and not prior_fits_scene(scene):
            prior = None
        self._learned_prior = None if prior is None else StreamingPrior(prior, scene.ground_normal, scene.ground_offset)
        if self._learned_prior is None and config.factors.mountings_on_every_frame:
            log.info("no learned prior: every IMU mounting learns only on the frames that see its segment")
            self.config = replace(config, factors=replace(config.factors, mountings_on_every_frame=()))

    # ------------------------------------------------------------ public

    @property
    def last_linearizations(self) -> list[Linearization]:
        """The newest frame's factors at its last linearisation (whitened and
        raw residuals, frames numbered as the stream's), e.g. for the viewer."""
        lins, ids = self._last
        return [replace(lin, frames=ids[lin.frames]) for lin in lins]

    @property
    def dropped_messages(self):
        """Counts of dropped messages by reason (see :mod:`egograph.solvers.framing`)."""
        return self._assembler.counts

    def push(self, message: Message, skip: bool = False) -> StreamOutput | None:
        """Take one sensor message; returns the output of the frame it completed, if any.

        ``skip``: a frame this message completes is not solved (a real-time
        caller that has fallen behind drops the work): its output is the
        prediction, marked ``predicted``, and it never enters the window.
        """
        start = time.perf_counter()
        frame = self._assembler.push(message)
        if frame is None:
            return None
        if skip and self._frames:
            self.skipped += 1
            predicted = self._new_frame(frame)
            return StreamOutput(self._frame_estimate(predicted), [], time.perf_counter() - start)
        return self._process(frame, start)

    def finish(self) -> list[StreamOutput | FrameEstimate]:
        """End of stream: the output of the last frame (if one was pending),
        then the estimates of every frame still in the window."""
        out: list = []
        frame = self._assembler.finish()
        if frame is not None:
            out.append(self._process(frame, time.perf_counter()))
        out += [self._frame_estimate(f) for f in self._frames]
        self._frames = []
        return out

    def calibration(self) -> CalibrationState:
        """The current IMU calibrations (rig IMU order)."""
        return self._calib_anchor.retract(self._calib_delta)

    def calibration_sigma(self) -> np.ndarray:
        """(I, 5) marginal standard deviations of the calibrations (mounting
        rotation vector [rad], heading [rad], clock offset [s]); the prior's
        until the first refresh."""
        return np.sqrt(np.maximum(np.diagonal(self._calib_cov, axis1=1, axis2=2), 0.0))

    # ------------------------------------------------------------ one frame

    def _process(self, meas: FrameMeasurements, start: float) -> StreamOutput:
        if self._t0_ns is None:
            self._t0_ns = meas.stamp_ns
        dropped = self._close_window_after_gap(meas.stamp_ns)
        frame = self._new_frame(meas)
        recovered = False
        before = list(self._frames)
        try:
            relinearisations = self._solve(frame)
        except (RuntimeError, ValueError, IndexError) as exc:
            log.warning("frame %d: smoother failed (%s); rebuilding the window from the last good estimate",
                        frame.index, failure_cause(exc))
            recovered = True
            self.recoveries += 1
            self._frames = before
            try:
                dropped += self._restart()
                frame = self._new_frame(meas, index=frame.index)
                relinearisations = self._solve(frame)
            except (RuntimeError, ValueError, IndexError) as exc2:
                log.error("frame %d: failed again after the restart (%s); output is the prediction, the window starts afresh",
                          frame.index, failure_cause(exc2))
                dropped += [self._frame_estimate(f) for f in self._frames if f is not frame]
                self._frames, self._smoother, self._transient = [], None, []
                return StreamOutput(replace(self._frame_estimate(frame), predicted=True), dropped, time.perf_counter() - start, True)
        finalised = dropped + self._evict()
        self._updates += 1
        if self.rig.imus and self._updates % self.config.covariance_every == 0:
            self._refresh_covariances()
        return StreamOutput(self._frame_estimate(frame), finalised, time.perf_counter() - start, recovered, relinearisations)

    def _new_frame(self, meas: FrameMeasurements, index: int | None = None) -> _Frame:
        index = self._next_index if index is None else index
        self._next_index = index + 1
        T, R = self._predict(meas)
        frame = _Frame(index, meas.stamp_ns, T, R, meas)
        if self._frames:  # _predict started from the newest alive frame
            frame.predicted_from = (self._frames[-1].index, self._frames[-1].delta.copy())
        return frame

    def _predict(self, meas: FrameMeasurements) -> tuple[np.ndarray, np.ndarray]:
        """Anchor of a new frame: extrapolation of the last two frames (a
        share ``prediction_velocity_scale`` of their velocity), the last pose
        after a long gap, or (first frame, or no frame alive) the offline
        initialiser on this frame alone."""
        alive = self._frames
        if not alive:
            return self._initial_configuration(meas)
        b = alive[-1]
        T_b, R_b = b.configuration()
        dt = (meas.stamp_ns - b.stamp_ns) * 1e-9
        if len(alive) < 2 or dt > self.config.hold_after_gap_s:
            return self._turned_with_imus(T_b, R_b, b.measurements, meas)
        a = alive[-2]
        T_a, R_a = a.configuration()
        s = self.config.prediction_velocity_scale * min(dt / max((b.stamp_ns - a.stamp_ns) * 1e-9, 1e-6), 1.0)
        T = T_b.copy()
        T[:3, :3] = T_b[:3, :3] @ lie.so3_exp(s * lie.so3_log(T_a[:3, :3].T @ T_b[:3, :3]))
        T[:3, 3] = T_b[:3, 3] + s * (T_b[:3, 3] - T_a[:3, 3])
        R = R_b @ lie.so3_exp(s * lie.so3_log(np.swapaxes(R_a, -1, -2) @ R_b))
        return self._turned_with_imus(T, R, b.measurements, meas)

    def _turned_with_imus(
        self, T: np.ndarray, R: np.ndarray, before: FrameMeasurements, now: FrameMeasurements
    ) -> tuple[np.ndarray, np.ndarray]:
        """The prediction with each IMU's segment turned as the IMU turned
        since the frame it was predicted from (``prediction_follows_imus``):
        ``R_world_seg <- R_world_seg R_seg_imu (R_meas,before^T R_meas,now) R_seg_imu^T``
        (the heading cancels; the mounting only conjugates the turn), parents
        before children, each segment's children carried along."""
        if not self.config.prediction_follows_imus:
            return T, R
        T, R = T.copy(), R.copy()
        R_mount = self.calibration().R_seg_imu
        for i in sorted(range(len(self.rig.imus)), key=lambda i: self._segments[i]):
            name = self.rig.imus[i].name
            if name not in before.R_world_sensor or name not in now.R_world_sensor:
                continue
            seg = self._segments[i]
            turn = R_mount[i] @ before.R_world_sensor[name].T @ now.R_world_sensor[name] @ R_mount[i].T
            if seg == 0:
                T[:3, :3] = T[:3, :3] @ turn
                continue
            R_world_seg = _world_rotation(T, R, seg)
            R[seg - 1] = _world_rotation(T, R, sk.PARENTS[seg]).T @ R_world_seg @ turn
        return T, R

    def _initial_configuration(self, meas: FrameMeasurements) -> tuple[np.ndarray, np.ndarray]:
        problem = self._window_problem([meas])
        if self._template is None:
            body = self._prior_body or BodyModel.template(height_from_headset(problem, self.config.factors.headset))
            self._template = body.bone_lengths.copy()
            self._set_lengths(body.bone_lengths)
        state = initialise(problem, self.config.factors.headset, self.config.factors.init, self.config.factors.calibration_prior)
        return state.T_world_pelvis[0], state.R_local[0]

    def _window_problem(self, window: list[FrameMeasurements]) -> Problem:
        """A problem over the window's stamps (up to 3 frames) with the
        newest frame's measurements, and each IMU's specific force at the
        middle frame of a full window (the samples of the last two frames)."""
        stamps = np.array([f.stamp_ns for f in window], dtype=np.int64)
        meas = window[-1]
        last = np.array([len(window) - 1])
        cameras = tuple(
            CameraData(self.rig.camera(name), last, m.pixels[None], m.depth[None], m.confidence[None], m.visible[None])
            for name, m in meas.detections.items()
        )
        imus = []
        for i, p in enumerate(self.rig.imus):
            if p.name not in meas.R_world_sensor:
                continue
            accel_frames, v_world = np.zeros(0, dtype=np.int64), np.zeros((0, 3))
            parts = [f.specific_force[p.name] for f in window[1:] if p.name in f.specific_force]
            if self.config.factors.imu_acceleration is not None and len(window) == 3 and parts:
                sample_ns = np.concatenate([st for st, _ in parts])
                if len(sample_ns) >= 2:
                    rotated = np.concatenate([rf for _, rf in parts])
                    accel_frames, v_world = hat_averages(stamps, sample_ns, rotated, float(np.median(np.diff(sample_ns))))
            imus.append(ImuData(
                i, p.name, self._segments[i], last, meas.R_world_sensor[p.name][None], self._points[i], accel_frames, v_world,
                meas.omega_sensor[p.name][None], np.array([meas.imu_lead_s[p.name]]),
            ))  # fmt: skip
        if meas.T_world_head is not None:
            h_frames, T_head = last, meas.T_world_head[None]
        else:
            h_frames, T_head = np.zeros(0, dtype=int), np.zeros((0, 4, 4))
        return Problem(self.rig, self.scene, stamps, h_frames, T_head, cameras, tuple(imus), self._foot_accelerations(window))

    def _foot_accelerations(self, window: list[FrameMeasurements]) -> np.ndarray | None:
        """(W, 2) peak acceleration [m/s^2] of each foot's IMUs over each
        window frame's samples (those since the frame before it), NaN where
        none (:attr:`Problem.foot_acceleration_mps2`); None without such IMUs."""
        if not any(f is not None for f in self._feet):
            return None
        out = np.full((len(window), NUM_FEET), np.nan)
        for k, meas in enumerate(window):
            for p, foot in zip(self.rig.imus, self._feet):
                if foot is not None and p.name in meas.specific_force and len(meas.specific_force[p.name][1]):
                    out[k, foot] = np.fmax(out[k, foot], acceleration_magnitudes(meas.specific_force[p.name][1]).max())
        return out

    def _solve(self, frame: _Frame) -> int:
        """Add ``frame`` to the smoother and relinearise it until its step is
        small (``step_tolerance``), at most ``iterations`` times; returns how often.

        Each iteration replaces the frame's previous linearisation (every
        factor of it touches the frame's key) and adds the transient factor
        (:meth:`_transient_factor`: Levenberg damping as a factor, since
        GTSAM sees only quadratic models and cannot control the step); the
        last one is removed at the next update. The motion priors
        (:meth:`_prediction_priors`) stay: measured on the Bandai walk and
        bow clips (an earlier prior at the prediction alone, prediction
        velocity scale 0.5), removing it once the frame is no longer the newest made both
        the causal and the smoothed estimates worse (walk 10.8 -> 13.9 cm,
        bow 4.3 -> 6.0 cm causal)."""
        first = self._smoother is None
        if first:
            self._smoother = self._make_smoother()
        starts_window = first or not self._frames  # nothing to predict it from: the first frame's prior
        # frames this update marginalises (older than the lag) must not be
        # linked to: their keys leave the smoother
        recent = [f for f in self._frames if (frame.stamp_ns - f.stamp_ns) * 1e-9 < self.config.lag_s - 1e-6]
        window = (recent + [frame])[-3:]
        priors = self._prediction_priors(frame, starts_window, {f.index for f in recent})
        problem = self._with_learned_prior(self._window_problem([f.measurements for f in window]))
        remove = list(self._transient)
        now = (frame.stamp_ns - self._t0_ns) * 1e-9
        small_step = self.config.step_tolerance * self._sigmas(self.config.damping_sigma)
        for it in range(self.config.iterations):
            start = frame.delta.copy()
            factors = self._linearise(problem, window)
            for prior in priors:
                factors.push_back(prior)
            factors.push_back(self._transient_factor(frame))
            n_group = factors.size()
            values = gtsam.Values()
            if it == 0:
                values.insert(keys.config(frame.index), frame.delta.copy())
                if first:
                    # the static priors: once, never relinearised (linear in
                    # the lengths; the calibration prior is at its own mean)
                    self._insert_static(values)
                    static = self._linearise(self._with_every_imu(problem), window, static=True)
                    for i in range(static.size()):
                        factors.push_back(static.at(i))
            stamps = {k: now for k in [keys.config(frame.index)] + self._static_keys()}
            before = self._frame_factor_slots(frame.index, remove) if self.config.backend == "batch" else None
            self._smoother.update(factors, values, stamps, remove)
            remove = self._new_factor_indices(before, frame.index)[:n_group]
            self._transient = remove[-1:]
            if it == 0:
                self._frames.append(frame)
            self._read_estimate()
            if np.all(np.abs(frame.delta - start) < small_step):
                break
        frame.solved = True
        return it + 1

    def _with_learned_prior(self, problem: Problem) -> Problem:
        """``problem`` with the learned prior's prediction on its newest frame
        (the only one whose factors it adds; the others' rows are unused)."""
        if self._learned_prior is None:
            return problem
        n = problem.num_frames
        prediction = self._learned_prior.push(problem.window(n - 1, n))
        if prediction is None:
            return problem
        R = np.tile(np.eye(3), (n, sk.NUM_BONES, 1, 1))
        sigma = np.ones((n, sk.NUM_BONES, 3))
        R[-1], sigma[-1] = prediction
        return replace(problem, pose_prior=JointRotationPrior(R, sigma))

    def _with_every_imu(self, problem: Problem) -> Problem:
        """``problem`` with every rig IMU in it, those without a sample in
        its frames with no measurements: the static priors (calibration,
        mounting twist) cover every IMU's calibration key, which the smoother
        holds from its first update on whether or not that IMU has reported.
        The first frame's problem has only the IMUs sampled by its stamp;
        when none was (each IMU's first sample after the first camera frame,
        e.g. IMU stamps a few ms off the camera grid) the calibrations had
        no prior, and the next update, the first IMU factors on them, was an
        indeterminate system."""
        present = {imu.index for imu in problem.imus}
        unsampled = tuple(
            ImuData(i, p.name, self._segments[i], np.zeros(0, dtype=np.int64), np.zeros((0, 3, 3)), self._points[i])
            for i, p in enumerate(self.rig.imus) if i not in present
        )
        return replace(problem, imus=problem.imus + unsampled)

    def _linearise(self, problem: Problem, window: list[_Frame], static: bool = False) -> gtsam.NonlinearFactorGraph:
        """The newest frame's factors (with ``static``: only the priors on the
        bone lengths and calibrations instead), as linear containers in anchor
        coordinates."""
        T = np.stack([f.configuration()[0] for f in window])
        R = np.stack([f.configuration()[1] for f in window])
        state = State(T, R, self._lengths.copy(), self.calibration())
        batch = body_batch(state)
        weights = contact_beliefs(problem, state, self.config.factors, batch)
        newest = np.array([len(window) - 1])
        lins = linearize_all(problem, state, weights, self._template, self.config.factors, newest, static, batch)
        lins = [lin for lin in lins if any(r.startswith("frame") for r in lin.roles) != static]
        if not static:
            self._last = (lins, np.array([f.index for f in window]))
        system = stack([self._consider(lin) for lin in lins], [keys.config(f.index) for f in window], len(self.rig.imus))
        self._to_anchor_coordinates(system, window)
        out = gtsam.NonlinearFactorGraph()
        # one Hessian over every key the frame's factors touch: one smoother
        # slot per iteration (ISAM2 never reuses the slots of removed factors)
        factor = system.hessian_factor()
        if factor is None:
            return out
        point = self._linearisation_point(window)
        lp = gtsam.Values()
        for k in factor.keys():
            lp.insert(k, point[k])
        out.push_back(gtsam.LinearContainerFactor(factor, lp))
        return out

    def _consider(self, lin: Linearization) -> Linearization:
        """IMU factors down-weighted by their calibration's uncertainty (module docstring)."""
        if lin.family != IMU_ORIENTATION.name:
            return lin
        Jc = lin.jacobians["calibration"]  # (N, 3, CALIBRATION_DIM), whitened
        S = np.eye(3) + Jc @ self._calib_cov[lin.imu] @ np.swapaxes(Jc, 1, 2)
        w, V = np.linalg.eigh(S)
        W = V @ (np.swapaxes(V, 1, 2) / np.sqrt(w)[..., None])  # S^-1/2
        jac = {role: W @ J for role, J in lin.jacobians.items()}
        return lin.with_jacobians(jac, residual=(W @ lin.residual[..., None])[..., 0])

    def _to_anchor_coordinates(self, system: StackedSystem, window: list[_Frame]) -> None:
        """``system``'s Jacobians from right perturbations at the current
        estimate to the anchored increments of the keys, in place: per
        window frame, root rotation ``J_r(delta_root)``, root position
        ``R_root^T`` (world increment to body-frame perturbation), each joint
        ``J_r(delta_j)``; per IMU the mounting's ``J_r(d)``
        (:func:`~egograph.lie.so3_right_jacobian`)."""
        d = np.stack([f.delta for f in window])
        A = np.empty((len(window), NV // 3, 3, 3))  # block-diagonal: (root rotation, root position, 23 joints) per frame
        A[:, 0] = lie.so3_right_jacobian(d[:, 0:3])
        A[:, 1] = np.swapaxes(np.stack([f.configuration()[0][:3, :3] for f in window]), 1, 2)
        A[:, 2:] = lie.so3_right_jacobian(d[:, 6:].reshape(len(window), sk.NUM_BONES, 3))
        for w, f in enumerate(window):
            if keys.config(f.index) in system.columns:
                J = system.block(keys.config(f.index))
                J[:] = (J.reshape(len(J), NV // 3, 3).transpose(1, 0, 2) @ A[w]).transpose(1, 0, 2).reshape(len(J), NV)
        A_mount = lie.so3_right_jacobian(self._calib_delta[:, :3])
        for i in range(len(self.rig.imus)):
            if keys.imu_calibration(i) in system.columns:
                J = system.block(keys.imu_calibration(i))
                J[:, 0:3] = J[:, 0:3] @ A_mount[i]

    def _linearisation_point(self, window: list[_Frame]) -> dict[int, np.ndarray]:
        point = {keys.config(f.index): f.delta for f in window}
        point[keys.lengths()] = self._lengths
        for i in range(len(self.rig.imus)):
            point[keys.imu_calibration(i)] = self._calib_delta[i]
        return point

    # ------------------------------------------------------------ smoother plumbing

    def _make_smoother(self):
        if self.config.backend == "isam2":
            # every factor is a linear container: relinearising in GTSAM
            # only recomputes the same quadratic, so it is switched off
            params = gtsam.ISAM2Params()
            params.enableRelinearization = False
            return gtsam.IncrementalFixedLagSmoother(self.config.lag_s, params)
        return gtsam.BatchFixedLagSmoother(self.config.lag_s)

    def _static_keys(self) -> list[int]:
        return [keys.lengths()] + [keys.imu_calibration(i) for i in range(len(self.rig.imus))]

    def _insert_static(self, values: gtsam.Values) -> None:
        values.insert(keys.lengths(), self._lengths_raw.copy())
        for i in range(len(self.rig.imus)):
            values.insert(keys.imu_calibration(i), self._calib_delta[i].copy())

    @staticmethod
    def _sigmas(sigma: tuple[float, float, float]) -> np.ndarray:
        """(75,) sigmas of a configuration increment from (root rotation [rad], root position [m], joints [rad])."""
        return np.concatenate([np.full(3, sigma[0]), np.full(3, sigma[1]), np.full(NV - 6, sigma[2])])

    def _prediction_priors(self, frame: _Frame, starts_window: bool, linkable: set[int]) -> list[gtsam.NonlinearFactor]:
        """The frame's motion priors (``prediction_sigma``, ``anchor_sigma``):
        the first frame of a window at its anchor (``first_frame_sigma``);
        later ones relative to the frame they were predicted from when its
        key is ``linkable`` (stays in the smoother at this update), else at
        the anchor; plus the weaker prior at the anchor."""
        def at_anchor(sigma):
            noise = gtsam.noiseModel.Diagonal.Sigmas(self._sigmas(sigma))
            return gtsam.PriorFactorVector(keys.config(frame.index), np.zeros(NV), noise)

        if starts_window:
            return [at_anchor(self.config.first_frame_sigma)]
        if frame.predicted_from is None or frame.predicted_from[0] not in linkable:
            return [at_anchor(self.config.prediction_sigma)]
        source, delta0 = frame.predicted_from
        noise = gtsam.noiseModel.Diagonal.Sigmas(self._sigmas(self.config.prediction_sigma))
        priors = [gtsam.BetweenFactorVector(keys.config(source), keys.config(frame.index), -delta0, noise)]
        if self.config.anchor_sigma is not None:
            priors.append(at_anchor(self.config.anchor_sigma))
        return priors

    def _transient_factor(self, frame: _Frame) -> gtsam.NonlinearFactor:
        """What holds only while the frame is the newest, as one linear
        container over (config(t), lengths), removed at the next update (it
        is a Jacobian container, which tells it apart from the families'
        Hessian ones):

        * Levenberg damping of this iteration's step: a prior on the frame's
          increment at its current value, ``damping_sigma``;
        * the bone lengths' bounds: the smoother's lengths outside
          ``BONE_LENGTH_BOUNDS`` times the prior, pulled back to the bound with
          sigma ``length_bound_sigma_m``.
        """
        raw = self._lengths_raw
        lo, hi = self._length_bounds()
        out = np.nonzero((raw < lo) | (raw > hi))[0]
        rows = NV + len(out)
        A_cfg = np.zeros((rows, NV))
        A_cfg[:NV] = np.diag(1.0 / self._sigmas(self.config.damping_sigma))
        A_len = np.zeros((rows, sk.NUM_BONES))
        A_len[NV + np.arange(len(out)), out] = 1.0 / self.config.length_bound_sigma_m
        b = np.zeros(rows)
        b[NV:] = -(raw[out] - np.clip(raw[out], lo[out], hi[out])) / self.config.length_bound_sigma_m
        k_cfg, k_len = keys.config(frame.index), keys.lengths()
        factor = gtsam.JacobianFactor(k_cfg, A_cfg, k_len, A_len, b, gtsam.noiseModel.Unit.Create(rows))
        point = gtsam.Values()
        point.insert(k_cfg, frame.delta.copy())
        point.insert(k_len, raw.copy())
        return gtsam.LinearContainerFactor(factor, point)

    def _length_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) (23,) [m]: the offline smoother's bounds around the prior."""
        return self._template * BONE_LENGTH_BOUNDS[0], self._template * BONE_LENGTH_BOUNDS[1]

    def _set_lengths(self, raw: np.ndarray) -> None:
        """The smoother's lengths estimate; the lengths used (linearisation,
        output) are it projected into the bounds (a bound factor pulls the
        smoother's own value back)."""
        self._lengths_raw = np.asarray(raw, dtype=float).copy()
        self._lengths = np.clip(self._lengths_raw, *self._length_bounds())

    def _configuration_prior(self, frame: _Frame, sigma: tuple[float, float, float]) -> gtsam.NonlinearFactor:
        """Prior on the frame's increment at its current value."""
        noise = gtsam.noiseModel.Diagonal.Sigmas(self._sigmas(sigma))
        return gtsam.PriorFactorVector(keys.config(frame.index), frame.delta.copy(), noise)

    def _frame_factor_slots(self, index: int, removing: list[int] = ()) -> set[int]:
        """Slots of the (batch) smoother's factors on frame ``index``, but those in ``removing``."""
        graph = self._smoother.getFactors()
        key, gone = keys.config(index), set(removing)
        return {i for i in range(graph.size()) if i not in gone and graph.exists(i) and key in graph.at(i).keys()}

    def _new_factor_indices(self, before: set[int] | None, index: int) -> list[int]:
        """Indices of the factors on frame ``index`` just added: in the order
        added (ISAM2's own report), or (batch: those not there ``before``,
        freed slots being reused) with the damping factor, the new Jacobian
        container, last."""
        if before is None:
            return list(self._smoother.getISAM2Result().getNewFactorsIndices())
        graph = self._smoother.getFactors()
        new = sorted(self._frame_factor_slots(index) - before)

        def is_damping(i: int) -> bool:
            f = graph.at(i)
            return isinstance(f, gtsam.LinearContainerFactor) and f.isJacobian()

        return sorted(new, key=is_damping)

    def _read_estimate(self) -> None:
        est = self._smoother.calculateEstimate()
        for f in self._frames:
            k = keys.config(f.index)
            if est.exists(k):
                f.delta = np.asarray(est.atVector(k), dtype=float)
        self._set_lengths(est.atVector(keys.lengths()))
        for i in range(len(self.rig.imus)):
            self._calib_delta[i] = np.asarray(est.atVector(keys.imu_calibration(i)), dtype=float)

    def _evict(self) -> list[FrameEstimate]:
        """Frames the smoother marginalised: their final (smoothed) estimates."""
        stamps = self._smoother.timestamps()
        out, alive = [], []
        for f in self._frames:
            (alive if keys.config(f.index) in stamps else out).append(f)
        self._frames = alive
        return [self._frame_estimate(f) for f in out]

    def _refresh_covariances(self) -> None:
        """Marginal covariances of the static unknowns (ISAM2's own, or, for
        the batch backend, from the window's graph), from one joint marginal:
        measured (80 frames into a stream), 2.3 ms against 11.0 ms for one
        marginal per key, a spike on every ``covariance_every``-th frame."""
        static = self._static_keys()
        try:
            if self.config.backend == "isam2":
                joint = self._smoother.getISAM2().jointMarginalCovariance(gtsam.KeyVector(static))
            else:
                marginals = gtsam.Marginals(self._smoother.getFactors(), self._smoother.calculateEstimate())
                joint = marginals.jointMarginalCovariance(gtsam.KeyVector(static))
            covs = [joint.at(k, k) for k in static]
        except (RuntimeError, ValueError, IndexError) as exc:
            log.warning("marginal covariance of the static unknowns failed (%s); keeping the previous one", failure_cause(exc))
            return
        self._lengths_cov = np.asarray(covs[0])
        self._calib_cov = np.stack(covs[1:])

    def _close_window_after_gap(self, stamp_ns: int) -> list[FrameEstimate]:
        """After a gap in the stream longer than the lag (every frame of the
        window would leave it at this update): the window's frames, final,
        and a fresh smoother holding only the static unknowns, each with a
        prior at its last estimate and marginal covariance. Marginalising a
        whole window instead leaves one more factor on the static unknowns
        behind at every such gap, which ISAM2 keeps for ever: measured over
        one hour of looped clips (699 gaps), resident memory grew by 222 MB
        and the median latency rose from about 25 to 37 ms."""
        if self._smoother is None or not self._frames:
            return []
        if any((stamp_ns - f.stamp_ns) * 1e-9 < self.config.lag_s - 1e-6 for f in self._frames):
            return []
        if self.rig.imus:
            self._refresh_covariances()
        log.info("gap of %.2f s (longer than the lag): the window closes, the static unknowns carry over",
                 (stamp_ns - self._frames[-1].stamp_ns) * 1e-9)
        return self._restart(keep_newest=False)

    def _restart(self, keep_newest: bool = True) -> list[FrameEstimate]:
        """A fresh smoother holding the newest good frame (unless not
        ``keep_newest``) and the static unknowns, each with a prior at its
        last estimate; returns the final estimates of the frames it drops
        from the window."""
        good = [f for f in self._frames if f.solved]
        kept = good[-1:] if keep_newest else []
        latest = max([f.stamp_ns for f in good], default=self._t0_ns)
        dropped = [self._frame_estimate(f) for f in self._frames if f not in kept]
        self._frames = kept
        self._transient = []
        self._smoother = self._make_smoother()
        self._set_lengths(self._lengths)  # restart inside the bounds
        graph, values, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
        now = (latest - self._t0_ns) * 1e-9
        self._insert_static(values)
        for k in self._static_keys():
            stamps[k] = now
        graph.push_back(self._static_prior(keys.lengths(), self._lengths, self._lengths_cov, 0.05))
        for i in range(len(self.rig.imus)):
            graph.push_back(self._static_prior(keys.imu_calibration(i), self._calib_delta[i], self._calib_cov[i], 0.0))
        for f in self._frames:
            values.insert(keys.config(f.index), f.delta.copy())
            stamps[keys.config(f.index)] = now
            graph.push_back(self._configuration_prior(f, self.config.recovery_sigma))
        self._smoother.update(graph, values, stamps, [])
        return dropped

    @staticmethod
    def _static_prior(key: int, value: np.ndarray, cov: np.ndarray | None, sigma: float) -> gtsam.NonlinearFactor:
        if cov is None:
            noise = gtsam.noiseModel.Isotropic.Sigma(len(value), sigma)
        else:
            noise = gtsam.noiseModel.Gaussian.Covariance(cov + 1e-9 * np.eye(len(value)))
        return gtsam.PriorFactorVector(key, value.copy(), noise)

    # ------------------------------------------------------------ output

    def _frame_estimate(self, f: _Frame) -> FrameEstimate:
        T, R = f.configuration()
        body = BodyModel.template().with_bone_lengths(self._lengths)
        kp = body.forward_kinematics(T[None], R[None]).keypoints()[0]
        calib = self.calibration()
        return FrameEstimate(
            f.index, f.stamp_ns, T, R, kp, self._lengths.copy(), calib.R_seg_imu, calib.heading.copy(),
            calib.clock_offset_s.copy(), not f.solved,
        )  # fmt: skip
