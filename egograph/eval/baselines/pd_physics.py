"""The ``pd-physics`` baseline: PhysEgo's control loop (dissertation, chapter 6).

::

    reference Estimate (camera rate, kinematic: EgoVIP's output, here the ``kmeans-calib`` baseline)
        |  eq. 6.2: R_ref_t = slerp(R_ref_{t-1}, R_meas_t, alpha) per rotation, root position lerp
        |  slerp upsampling to the simulation clock (60 Hz, 4 control iterations per frame = 240 Hz)
        v
    q_ref, v_ref, a_ref --PD, eq. 6.3--> a_des --RNEA--> tau (joint torques + root "hand of god")
                                                          |
    sole points below the floor --penalty--> f_ext ---> ABA --> a --semi-implicit Euler--> q, v --.
        ^ (foot joints, local frame)                                                           |
        '--------------------------------------------------------------------------------------'
    240 Hz trajectory --> Estimate at the reference's stamps (q, FK keypoints, reference calibration)

The reference is made physical by simulating egograph's Pinocchio body
(free-flyer pelvis, 23 spherical joints, de Leva inertias, template bone
directions with the reference's bone lengths) under a PD tracking
controller and a penalty ground contact.

**Reference (eq. 6.2).** Every rotation (root orientation and the 23 local
joint rotations) is smoothed recursively over the camera frames,
``R_ref_t = R_ref_{t-1} Exp(alpha Log(R_ref_{t-1}^T R_meas_t))``, the root
position likewise by ``p_ref_t = p_ref_{t-1} + alpha (p_meas_t - p_ref_{t-1})``
(``alpha`` = :attr:`PdPhysicsConfig.smoothing_alpha`, the weight of the new
frame; a frame after a gap of g periods uses ``1 - (1 - alpha)^g``). This is
causal exponential smoothing: with alpha 0.5 it lags by about one frame,
with 0.75 (the default, chosen on the tuning clips among 0.5, 0.75 and 1
by the baselines' common rule, the lowest MPJPE; ``docs/decisions.md``
"The baselines' configuration") by a third of one.
The smoothed frames are upsampled by slerp (lerp for the root position) to
the simulation frames and their control iterations. Velocities
``v_ref`` (body-frame angular velocities of every rotation, world velocity of
the root position) and accelerations ``a_ref`` come from central
differences at the camera frames, interpolated linearly in between.

**Controller (eq. 6.3).** Per rotation, in its tangent space (current frame),

    a_des = a_ref + kp Log(R_cur^T R_ref) + kd (v_ref - v)        kp 50 1/s^2, kd 10 1/s,

with ``v_ref`` and ``a_ref`` transported from the reference's frame into the
current one (the chapter's kd is 5, damping ratio 0.35; 10, ratio 0.71, was
chosen on the tuning clips: lower MPJPE and jitter at no more penetration,
``docs/decisions.md`` "The baselines' configuration"), and for the root
position in the world frame,
``p_dd_des = p_dd_ref + kp (p_ref - p) + kd (p_d_ref - p_d)``, expressed in
Pinocchio's free-flyer coordinates (body-frame linear acceleration, less
``omega x v``). **The free-flyer root is driven by the same PD** as the
joints: inverse dynamics then asks for a 6-D force/torque on the pelvis that
no muscle provides (PhysEgo's residual "hand of god" force). It carries the
body weight and is what lets the simulation track the reference; without it
the body would fall, since nothing plans balance.

**Dynamics.** ``tau = RNEA(q, v, a_des)`` (Pinocchio) gives the joint torques
and the root residual; away from the floor ``a = ABA(q, v, tau) = a_des``
and the simulation follows the smoothed reference. Where sole points are
below the floor, the penalty forces ``f`` (below) act on the feet, and the
inverse dynamics is taken minus them, ``tau = RNEA(q, v, a_des + da,
f_ext)``, for a body whose joints keep their PD accelerations while the
ground reaction moves the body as a whole: ``da`` is zero on the joints and
``M_rr^-1 (J_c^T f)_root`` on the root (``M_rr`` the 6x6 root block of the
joint-space inertia, i.e. the whole body's composite rigid-body inertia).
The joint torques thereby hold the reference posture against the ground
reaction, and the root residual comes out equal to the contact-free one
(the "hand of god" is not told about the ground). Optionally
(:attr:`PdPhysicsConfig.compliant_joints`) some joints are left to the
ground too: ``da = M_SS^-1 (J_c^T f)_S`` on the root and those joints' columns
S, whose torques then also stay the contact-free ones. With the ankles
compliant the feet settle flat on the floor instead of the body rising
(measured on Bandai walk with a truth reference, where the template's
unobserved foot orientation digs the toes 4 cm into the floor: MPJPE 4.5
instead of 6.7 cm, AGP 0.7 instead of 6.7 mm, friction off in both), but a foot
whose ankle comes closer to the floor than the sole depth escapes by turning
over (ankle 30 deg off the reference at the median, up to 130 deg), so the
default keeps every joint stiff. Forward dynamics
``a = ABA(q, v, tau, f_ext)`` moves the body; integration is semi-implicit
Euler at the control rate, ``v += h a; q = integrate(q, h v)``,
``h = 1 / (60 Hz * 4) = 4.2 ms``. Two simpler readings fail: the same
``f_ext`` in RNEA and ABA with the root residual also compensating gives
``a = a_des`` exactly (the ground has no effect), and contact forces in ABA
only (``a = a_des + M^-1 J_c^T f``) let the ground flip the feet, because
an acceleration-level PD on a 1 kg foot resists with ``kp I`` = 0.25 N m/rad
(measured: ankles turned by 90-120 deg on a reference sunk 5 cm). Letting
the contact act through the root alone without the joint torques
compensating (``a = a_des + M^-1 S^T S J_c^T f``) is not passive: its
``J_c M^-1 S^T S J_c^T`` has negative eigenvalues and the simulation diverged.

**Ground contact (penalty).** The 8 sole points of the foot boxes
(:func:`egograph.body.geometry.foot_geometry`: heel, medial and lateral ball,
toe of each foot) below the scene's ground plane get a spring-damper normal
force ``f_n = max(0, k d - c v_n)`` (d depth [m], v_n normal velocity [m/s],
positive away from the floor) and a viscous tangential friction force
``f_t = -c_t v_t``, capped at ``mu f_n`` (Coulomb, mu 0.8). The gains are
sized to the body mass: ``k = m g / (8 sink)``, the stiffness at which both
flat feet (all 8 points) would carry the body weight at ``sink`` = 2.5 mm
(36.8 kN/m per point at 75 kg), and ``c = c_t = 2 zeta sqrt(k m / 8)``,
critical damping (zeta = 1) of the body bouncing on those 8 springs
(1.17 kN s/m per point at 75 kg). (The weight itself is carried by the root
residual; the ground pushes only against the PD, about ``m kp`` = 3.75 kN/m
for the whole body.) Each foot's point forces are summed into one spatial
force on its ankle joint, expressed in that joint's local frame, as
Pinocchio's ``f_ext`` requires.

Damping this strong is unstable under an explicit step at 240 Hz (it needs
``h^2 k w + 2 h c w < 4``; the points' inverse inertia ``w`` reaches
0.8 1/kg, giving 8). The penalty is therefore evaluated linearly
implicitly, as MuJoCo does its damping: the depth and velocity in the force
law are those at the end of the step, ``d+ = d - h v_n+``,
``v+ = v_free + h W f``, with ``W = J_S M_SS^-1 J_S^T`` the penetrating
points' inverse inertia (``J_S`` their Jacobian's root and compliant-joint
columns, ``M_SS`` that block of the joint-space inertia), solved
for f with an active set over points letting go (``f_n >= 0``) and
sliding (friction on its Coulomb bound, :func:`solve_penalty`). The forces
are still the penalty's; only their time discretisation differs.
``M_SS`` comes from RNEA (one probe per column): Pinocchio's CRBA and ``computeMinverse``
assume depth-first joint order, which the SMPL order of
:class:`~egograph.body.model.BodyModel` is not (their off-diagonal blocks
disagree with RNEA by up to 7.6 on this model; RNEA and ABA agree to 1e-9).

Output: the simulation's state at the reference's stamps (every camera
frame falls on a simulation frame: an interval of the reference is split
into ``round(dt * 60 Hz)`` simulation frames), keypoints by forward
kinematics, the reference's bone lengths and IMU calibrations.

Limitations: the controller plans no balance (the root residual does and
carries the weight), so physical plausibility is limited to the contact;
a foot floating above the floor in the reference stays there; the ground
corrects a penetrating foot by lifting (and tilting) the whole body, not by
bending the leg, so a reference whose legs are wrong moves the whole body;
friction, acting through the root too, resists sliding of the whole body
rather than of the foot (turning it off changed foot skate little and
gained about 0.5 cm MPJPE on the procedural clip); a few millimetres of penetration remain where the
reference pushes hard; a sliding point keeps the friction direction of its
viscous solve (no full friction-cone iteration); only the ground plane of
the scene is used (no boxes).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from tqdm import tqdm

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.geometry import foot_geometry
from egograph.body.model import NQ, NV, BodyModel
from egograph.recording import Estimate, Recording, Scene

log = logging.getLogger(__name__)

__all__ = ["METHOD", "PdPhysicsConfig", "run", "simulate_reference", "smooth_reference", "solve_penalty"]

METHOD = "pd-physics"

GRAVITY_M_S2 = 9.81
NUM_SOLE_POINTS = 8
"""Sole points of both feet together (4 per foot) that the gains are sized for."""

_ROT = np.r_[3:6, 6:NV]
"""Tangent columns of the 24 rotations (root omega, then the joints), in
Pinocchio's velocity layout [root v (3), root omega (3), joints (69)]."""

FLIP_WARNING_DEG = 90.0
"""A reference rotation turning further than this [deg] between two frames is
reported: slerp smoothing (eq. 6.2) and the PD then pass through poses the
reference never had (per-frame IK without a temporal model flips bone twists
while its keypoints stay put)."""

_CHUNK_INTERVALS = 256
"""Reference intervals whose control targets are computed at once (memory bound)."""


@dataclass(frozen=True)
class PdPhysicsConfig:
    """Settings of the PhysEgo control loop.

    Attributes:
        smoothing_alpha: weight of the new frame in the recursive slerp
            smoothing of eq. 6.2, in (0, 1] (1: no smoothing).
        kp_per_s2: PD stiffness of eq. 6.3 [1/s^2] (acceleration per unit error).
        kd_per_s: PD damping of eq. 6.3 [1/s].
        sim_rate_hz: simulation frame rate [Hz].
        control_iterations: PD + inverse dynamics + integration steps per
            simulation frame (the control rate is ``sim_rate_hz`` times this).
        body_mass_kg: mass [kg] of the simulated body (the reference carries none).
        contact_sink_m: sizes the contact stiffness: the 8 sole points
            together carry the body weight at this depth [m],
            ``k = m g / (8 sink)`` per point.
        contact_damping_ratio: sizes the normal damping: ``c = 2 zeta sqrt(k m / 8)``
            [N s/m] per point, critical (1) for the body on the 8 springs.
        friction_damping_ratio: the same for the viscous tangential friction ``c_t``.
        friction_coefficient: Coulomb cap ``|f_t| <= mu f_n`` [1].
        compliant_joints: joints (:data:`egograph.body.skeleton.JOINTS`)
            whose actuators, like the root's residual, do not compensate the
            ground reaction, so that the contact turns them; every other
            joint holds its PD acceleration (default none: the ground moves
            the body as a whole). ``("l_ankle", "r_ankle")`` lets the feet
            settle flat on the floor instead of lifting the body, but a
            foot whose ankle comes closer to the floor than the sole depth
            escapes by turning over (module docstring). Only joints on a
            path from the root to a foot matter.
        progress: show a progress bar over the reference frames.
    """

    smoothing_alpha: float = 0.75
    kp_per_s2: float = 50.0
    kd_per_s: float = 10.0
    sim_rate_hz: float = 60.0
    control_iterations: int = 4
    body_mass_kg: float = 75.0
    contact_sink_m: float = 0.0025
    contact_damping_ratio: float = 1.0
    friction_damping_ratio: float = 1.0
    friction_coefficient: float = 0.8
    compliant_joints: tuple[str, ...] = ()
    progress: bool = False

    def __post_init__(self) -> None:
        if not 0.0 < self.smoothing_alpha <= 1.0:
            raise ValueError(f"smoothing_alpha must lie in (0, 1], got {self.smoothing_alpha}")
        for name in ("kp_per_s2", "kd_per_s", "contact_damping_ratio", "friction_damping_ratio", "friction_coefficient"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be non-negative, got {getattr(self, name)}")
        for name in ("sim_rate_hz", "contact_sink_m"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        iters = self.control_iterations
        if isinstance(iters, bool) or not isinstance(iters, (int, np.integer)) or iters < 1:
            raise ValueError(f"control_iterations must be a positive integer, got {self.control_iterations}")
        unknown = [j for j in self.compliant_joints if j not in sk.JOINT_INDEX or j == sk.JOINTS[0]]
        if unknown:
            raise ValueError(f"compliant_joints must name non-root joints of the skeleton, got {unknown}")
        if not 20.0 <= self.body_mass_kg <= 250.0:
            raise ValueError(f"body_mass_kg must be a human mass in kg, got {self.body_mass_kg}")

    @property
    def contact_stiffness_n_per_m(self) -> float:
        """Normal stiffness k [N/m] of one sole point (36.8e3 at 75 kg)."""
        return self.body_mass_kg * GRAVITY_M_S2 / (NUM_SOLE_POINTS * self.contact_sink_m)

    @property
    def contact_damping_n_s_per_m(self) -> float:
        """Normal damping c [N s/m] of one sole point (1.17e3 at 75 kg)."""
        return self.contact_damping_ratio * self._critical_damping()

    @property
    def friction_damping_n_s_per_m(self) -> float:
        """Viscous tangential friction c_t [N s/m] of one sole point (1.17e3 at 75 kg)."""
        return self.friction_damping_ratio * self._critical_damping()

    def _critical_damping(self) -> float:
        return 2.0 * np.sqrt(self.contact_stiffness_n_per_m * self.body_mass_kg / NUM_SOLE_POINTS)


# ------------------------------------------------------------------ reference (eq. 6.2)


def _check_reference(reference: Estimate) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validated (N,) stamps, (N, 99) q and (23,) bone lengths of ``reference``."""
    q = np.asarray(reference.q, dtype=float)
    stamps = np.asarray(reference.stamps_ns)
    if q.ndim != 2 or q.shape[1] != NQ:
        raise ValueError(f"reference.q must have shape (N, {NQ}), got {q.shape}")
    n = q.shape[0]
    if n == 0:
        raise ValueError("the reference has no frames; pd-physics needs at least 2")
    if n < 2:
        raise ValueError(f"the reference has {n} frame; pd-physics needs at least 2 to simulate between them")
    if stamps.shape != (n,) or not np.issubdtype(stamps.dtype, np.integer):
        raise ValueError(f"reference.stamps_ns must be ({n},) integer nanoseconds, got {stamps.shape} {stamps.dtype}")
    if np.any(np.diff(stamps) <= 0):
        i = int(np.flatnonzero(np.diff(stamps) <= 0)[0])
        raise ValueError(f"reference stamps must increase strictly: frame {i + 1} ({stamps[i + 1]} ns) after {stamps[i]} ns")
    bad = ~np.all(np.isfinite(q), axis=1)
    if np.any(bad):
        frames = np.flatnonzero(bad)
        raise ValueError(
            f"the reference configuration is not finite (NaN/inf) in {frames.size} of {n} frames, "
            f"first at frame {frames[0]} (stamp {stamps[frames[0]]} ns); pd-physics needs a complete reference"
        )
    lie.check_unit_quaternions(q[:, 3:7], "reference.q root orientation")
    lie.check_unit_quaternions(q[:, 7:].reshape(n, sk.NUM_BONES, 4), "reference.q joint rotations")
    lengths = np.asarray(reference.bone_lengths, dtype=float)
    if lengths.shape != (sk.NUM_BONES,) or not np.all(np.isfinite(lengths)) or np.any(lengths <= 0):
        raise ValueError(f"reference.bone_lengths must be ({sk.NUM_BONES},) positive finite lengths [m]")
    return stamps.astype(np.int64), q, lengths


def _warn_flips(R: np.ndarray) -> None:
    """Log a warning when (N, 24, 3, 3) reference rotations jump by more than
    :data:`FLIP_WARNING_DEG` between frames."""
    step = np.degrees(lie.rotation_angle(np.swapaxes(R[:-1], -1, -2) @ R[1:]))  # (N-1, 24)
    jumps = step > FLIP_WARNING_DEG
    if jumps.any():
        per_joint = jumps.sum(axis=0)
        worst = [f"{sk.JOINTS[j]} {per_joint[j]}" for j in np.argsort(-per_joint)[:4] if per_joint[j]]
        log.warning(
            "pd-physics: the reference's rotations jump by more than %.0f deg between frames %d times "
            "(%.1f%% of frame steps and joints; most: %s); eq. 6.2's slerp and the PD will swing through "
            "poses the reference never had",
            FLIP_WARNING_DEG, int(jumps.sum()), 100.0 * jumps.mean(), ", ".join(worst),
        )


def _slerp(R0: np.ndarray, R1: np.ndarray, s: np.ndarray | float) -> np.ndarray:
    """(..., 3, 3) rotations a fraction ``s`` (broadcast over ``...``) of the way
    from R0 to R1 along the geodesic: ``R0 Exp(s Log(R0^T R1))``."""
    w = lie.so3_log(np.swapaxes(R0, -1, -2) @ R1)
    return R0 @ lie.so3_exp(np.asarray(s, dtype=float)[..., None] * w)


def smooth_reference(
    R: np.ndarray, p: np.ndarray, stamps_ns: np.ndarray, alpha: float
) -> tuple[np.ndarray, np.ndarray]:
    """Recursive slerp smoothing of a reference (eq. 6.2), causal.

    Args:
        R: (N, S, 3, 3) rotations per frame (root orientation and local joint
            rotations, each smoothed in its own right).
        p: (N, 3) root position [m], world.
        stamps_ns: (N,) int64 frame stamps; a frame after a gap of g median
            periods uses the weight ``1 - (1 - alpha)^g``.
        alpha: weight of the new frame, in (0, 1].

    Returns:
        (N, S, 3, 3) smoothed rotations and (N, 3) smoothed positions [m].
    """
    n = R.shape[0]
    dt = np.diff(np.asarray(stamps_ns, dtype=np.int64)).astype(float)
    weights = 1.0 - (1.0 - alpha) ** (dt / np.median(dt)) if n > 1 else np.zeros(0)
    R_s = np.empty_like(R)
    p_s = np.empty_like(p)
    R_s[0], p_s[0] = R[0], p[0]
    for t in range(1, n):
        R_s[t] = _slerp(R_s[t - 1], R[t], weights[t - 1])
        p_s[t] = p_s[t - 1] + weights[t - 1] * (p[t] - p_s[t - 1])
    return lie.project_to_rotation(R_s), p_s


def _knot_rates(steps: np.ndarray, dt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First and second derivatives at N knots from the (N-1, ...) per-interval
    increments ``steps`` over (N-1,) durations ``dt`` [s]: weighted central
    differences inside; at the ends the neighbour's acceleration and the
    interval rate less (more) half an interval of it, second-order one-sided
    (zero acceleration for N = 2)."""
    shape = (-1,) + (1,) * (steps.ndim - 1)
    u = steps / dt.reshape(shape)  # interval rates
    n = u.shape[0] + 1
    rate = np.empty((n,) + u.shape[1:])
    acc = np.zeros_like(rate)
    rate[0], rate[-1] = u[0], u[-1]
    if n > 2:
        d0, d1 = dt[:-1].reshape(shape), dt[1:].reshape(shape)
        rate[1:-1] = (d1 * u[:-1] + d0 * u[1:]) / (d0 + d1)
        acc[1:-1] = (u[1:] - u[:-1]) / (0.5 * (d0 + d1))
        acc[0], acc[-1] = acc[1], acc[-2]
        rate[0] = u[0] - 0.5 * dt[0] * acc[0]
        rate[-1] = u[-1] + 0.5 * dt[-1] * acc[-1]
    return rate, acc


@dataclass(frozen=True)
class _Reference:
    """The smoothed reference at the camera frames, with its rates.

    Attributes:
        t_s: (N,) frame times [s] from the first frame.
        R: (N, 24, 3, 3) root orientation (world) and joint rotations (local).
        w: (N-1, 24, 3) ``Log(R_i^T R_{i+1})`` per interval [rad].
        omega, alpha: (N, 24, 3) body-frame angular velocity [rad/s] and
            acceleration [rad/s^2] of each rotation, in its own (child) frame.
        p, p_dot, p_ddot: (N, 3) root position [m], velocity [m/s],
            acceleration [m/s^2], world.
    """

    t_s: np.ndarray
    R: np.ndarray
    w: np.ndarray
    omega: np.ndarray
    alpha: np.ndarray
    p: np.ndarray
    p_dot: np.ndarray
    p_ddot: np.ndarray

    @classmethod
    def make(cls, R: np.ndarray, p: np.ndarray, stamps_ns: np.ndarray) -> "_Reference":
        t = (stamps_ns - stamps_ns[0]) * 1e-9
        dt = np.diff(t)
        w = lie.so3_log(np.swapaxes(R[:-1], -1, -2) @ R[1:])
        omega, alpha = _knot_rates(w, dt)
        p_dot, p_ddot = _knot_rates(np.diff(p, axis=0), dt)
        return cls(t, R, w, omega, alpha, p, p_dot, p_ddot)


@dataclass(frozen=True)
class _Targets:
    """The reference at K control instants (see :func:`_sample`).

    Attributes:
        q: (K, 99) Pinocchio configuration.
        R_root: (K, 3, 3) root orientation.
        p, p_dot, p_ddot: (K, 3) root position [m], velocity [m/s], acceleration [m/s^2], world.
        omega, alpha: (K, 24, 3) body-frame angular velocity [rad/s] and
            acceleration [rad/s^2] of the 24 rotations.
    """

    q: np.ndarray
    R_root: np.ndarray
    p: np.ndarray
    p_dot: np.ndarray
    p_ddot: np.ndarray
    omega: np.ndarray
    alpha: np.ndarray


def _sample(ref: _Reference, interval: np.ndarray, s: np.ndarray) -> _Targets:
    """The reference a fraction ``s`` (K,) into each ``interval`` (K,): rotations
    by slerp, position by lerp, rates by linear interpolation of the knots'."""
    i = np.asarray(interval)
    s1 = np.asarray(s, dtype=float)
    s0 = 1.0 - s1
    R = ref.R[i] @ lie.so3_exp(s1[:, None, None] * ref.w[i])
    p = s0[:, None] * ref.p[i] + s1[:, None] * ref.p[i + 1]

    def lerp(x: np.ndarray) -> np.ndarray:
        shape = (-1,) + (1,) * (x.ndim - 1)
        return s0.reshape(shape) * x[i] + s1.reshape(shape) * x[i + 1]

    q = BodyModel.to_q(lie.make_pose(R[:, 0], p), R[:, 1:])
    return _Targets(q, R[:, 0], p, lerp(ref.p_dot), lerp(ref.p_ddot), lerp(ref.omega), lerp(ref.alpha))


# ------------------------------------------------------------------ simulation


@dataclass(frozen=True)
class _Contact:
    """Penalty contact of one control step.

    Attributes:
        wrenches: (foot index, (6,) [linear, angular] spatial force [N, N m]
            on its ankle joint, in that joint's local frame) per touching foot.
        da: (75,) extra acceleration ``M_SS^-1 (J_c^T f)_S`` on the root and
            compliant-joint columns S, zero elsewhere (Pinocchio tangent layout).
        feet, points: (P,) foot index and sole point index of the points below the ground.
        depth: (P,) their depth below the ground [m] at the start of the step.
        forces: (P, 3) their penalty forces [N], world.
    """

    wrenches: list[tuple[int, np.ndarray]]
    da: np.ndarray
    feet: np.ndarray
    points: np.ndarray
    depth: np.ndarray
    forces: np.ndarray


def solve_penalty(
    W: np.ndarray, v_free: np.ndarray, depth: np.ndarray, n: np.ndarray,
    k: float, c: float, c_t: float, mu: float, h: float,
) -> np.ndarray:
    """(P, 3) linearly implicit penalty forces [N] of P points below a plane.

    Per point, with ``v+ = v_free + h W f`` the velocities at the end of the
    step and ``v_n+ = n . v+``::

        f_n = k (d - h v_n+) - c v_n+        (>= 0, else the point lets go: f = 0)
        f_t = -c_t (v+ - v_n+ n)             (sticking), or
        f_t = mu f_n t                       (sliding, once |f_t| would exceed mu f_n;
                                              t the unit direction it had)

    solved exactly for the normal forces with the friction of sliding points
    at its Coulomb bound, by an active set over letting go and sliding (each
    point changes status at most twice).

    Args:
        W: (3P, 3P) point inverse inertia [1/kg] (world, point-major).
        v_free: (P, 3) point velocities [m/s] at the end of a step without the forces.
        depth: (P,) depth [m] below the plane at the start of the step.
        n: (3,) unit plane normal.
        k, c, c_t: stiffness [N/m], normal and tangential damping [N s/m].
        mu: Coulomb coefficient [1]; h: step [s].
    """
    P = depth.size
    nn = np.outer(n, n)
    B = (k * h + c) * nn + c_t * (np.eye(3) - nn)
    A = np.eye(3 * P) + h * np.einsum("ij,pjk->pik", B, W.reshape(P, 3, 3 * P)).reshape(3 * P, 3 * P)
    rhs = (k * depth[:, None] * n - v_free @ B.T).ravel()
    # rows in a per-point basis [n, t1, t2]: the normal row is the same law for sticking and sliding
    t1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    t1 /= np.linalg.norm(t1)
    basis = np.stack([n, t1, np.cross(n, t1)])  # (3, 3) rows
    A_b = np.einsum("ij,pjk->pik", basis, A.reshape(P, 3, 3 * P))  # (P, 3, 3P)
    rhs_b = (rhs.reshape(P, 3) @ basis.T)  # (P, 3)
    off = np.zeros(P, dtype=bool)
    sliding = np.zeros(P, dtype=bool)
    direction = np.zeros((P, 3))
    f = np.zeros((P, 3))
    for _ in range(2 * P + 1):
        M = A_b.copy()
        r = rhs_b.copy()
        for p in np.flatnonzero(sliding & ~off):  # f_t - mu f_n t = 0, in the tangent basis
            M[p, 1:] = 0.0
            M[p, 1:, 3 * p : 3 * p + 3] = basis[1:] - mu * np.outer(basis[1:] @ direction[p], n)
            r[p, 1:] = 0.0
        for p in np.flatnonzero(off):  # f = 0
            M[p] = 0.0
            M[p, :, 3 * p : 3 * p + 3] = np.eye(3)
            r[p] = 0.0
        f = np.linalg.solve(M.reshape(3 * P, 3 * P), r.ravel()).reshape(P, 3)
        f_n = f @ n
        pulling = ~off & (f_n < 0.0)
        if pulling.any():
            off |= pulling
            continue
        f_t = f - f_n[:, None] * n
        t_norm = np.linalg.norm(f_t, axis=1)
        slips = ~off & ~sliding & (t_norm > mu * f_n * (1.0 + 1e-9))
        if not slips.any():
            break
        sliding |= slips
        direction[slips] = f_t[slips] / t_norm[slips, None]
    f[off] = 0.0
    return f


def _rotation_vectors(x: np.ndarray) -> np.ndarray:
    """(24, 3) root and joint angular parts of a (75,) Pinocchio tangent vector."""
    return x[_ROT].reshape(sk.NUM_JOINTS, 3)


class _Simulator:
    """PD + inverse dynamics + penalty contact + semi-implicit Euler on one body."""

    def __init__(self, body: BodyModel, scene: Scene, config: PdPhysicsConfig):
        self.model = body.pin_model
        self.data_kin = self.model.createData()  # forward kinematics, Jacobians
        self.data_dyn = self.model.createData()  # RNEA, ABA of the step
        self.data_w = self.model.createData()  # RNEA probes of the inertia block
        self.fext = pin.StdVec_Force()
        for _ in range(self.model.njoints):
            self.fext.append(pin.Force.Zero())
        feet = foot_geometry(body)
        self.foot_joints = [self.model.getJointId(sk.JOINTS[f.segment]) for f in feet]
        self.sole = [np.array(f.sole_points) for f in feet]  # (4, 3) each, foot frame [m]
        normal = np.asarray(scene.ground_normal, dtype=float)
        norm = float(np.linalg.norm(normal))
        if not np.isfinite(norm) or norm <= 0:
            raise ValueError(f"scene.ground_normal must be a non-zero finite vector, got {scene.ground_normal}")
        self.n = normal / norm
        self.offset = float(scene.ground_offset) / norm
        self.kp, self.kd = float(config.kp_per_s2), float(config.kd_per_s)
        self.k = config.contact_stiffness_n_per_m
        self.c = config.contact_damping_n_s_per_m
        self.c_t = config.friction_damping_n_s_per_m
        self.mu = float(config.friction_coefficient)
        self.a_des = np.zeros(NV)
        self.root_mask = np.zeros(NV, dtype=bool)
        self.root_mask[0:6] = True
        self.free_mask = np.zeros(NV, dtype=bool)  # compliant joints' columns
        for name in config.compliant_joints:
            col = 6 + 3 * (sk.JOINT_INDEX[name] - 1)
            self.free_mask[col : col + 3] = True
        self._unit_wrenches = [pin.Force(e) for e in np.eye(6)]
        self._zero_wrench = pin.Force.Zero()
        # diagnostics; ``last``: (a_des, tau, contact or None) of the latest step
        self.last: tuple[np.ndarray, np.ndarray, _Contact | None] | None = None
        self.contact_steps = 0
        self.steps = 0
        self.root_force_sum = 0.0
        self.contact_force_sum = 0.0

    # -------------------------------------------------------------- controller

    def desired_acceleration(self, q: np.ndarray, v: np.ndarray, tg: _Targets, k: int) -> np.ndarray:
        """(75,) eq. 6.3 at control instant ``k`` of ``tg``, Pinocchio tangent layout."""
        e = pin.difference(self.model, q, tg.q[k])
        e_rot = _rotation_vectors(e)  # Log(R_cur^T R_ref) per rotation, current frame
        E = lie.so3_exp(e_rot)  # R_cur^T R_ref: reference frame -> current frame
        omega_ref = np.einsum("kij,kj->ki", E, tg.omega[k])
        alpha_ref = np.einsum("kij,kj->ki", E, tg.alpha[k])
        a_rot = alpha_ref + self.kp * e_rot + self.kd * (omega_ref - _rotation_vectors(v))
        R = tg.R_root[k] @ E[0].T  # current root orientation
        v_lin, w_root = v[0:3], v[3:6]
        p_ddot = tg.p_ddot[k] + self.kp * (tg.p[k] - q[0:3]) + self.kd * (tg.p_dot[k] - R @ v_lin)
        a = self.a_des
        a[0:3] = R.T @ p_ddot - lie.cross(w_root, v_lin)  # d/dt (R^T p_dot) = R^T p_ddot - omega x v
        a[_ROT] = a_rot.ravel()
        return a

    # -------------------------------------------------------------- contact

    def _penetrating(self, q: np.ndarray, v: np.ndarray) -> list[tuple[int, np.ndarray]]:
        """(foot, point indices) of the feet with sole points below the ground;
        ``data_kin`` then holds the forward kinematics of (q, v)."""
        pin.forwardKinematics(self.model, self.data_kin, q, v)
        out = []
        for f, jid in enumerate(self.foot_joints):
            M = self.data_kin.oMi[jid]
            height = (self.sole[f] @ M.rotation.T + M.translation) @ self.n - self.offset
            below = np.flatnonzero(height < 0.0)
            if below.size:
                out.append((f, below))
        return out

    def _inertia_block(self, q: np.ndarray, v: np.ndarray, a: np.ndarray, tau: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """(S, S) block ``M[cols, cols]`` of the joint-space inertia, from RNEA
        (``tau`` = RNEA(q, v, a) is affine in ``a`` with slope M): for the root
        columns, the whole body's composite rigid-body inertia in the pelvis
        frame [kg, kg m, kg m^2]."""
        M = np.empty((cols.size, cols.size))
        probe = a.copy()
        for i, col in enumerate(cols):
            probe[col] += 1.0
            M[:, i] = pin.rnea(self.model, self.data_w, q, v, probe)[cols]
            probe[col] = a[col]
        M -= tau[cols, None]
        return 0.5 * (M + M.T)

    def contact(self, q: np.ndarray, v: np.ndarray, a_des: np.ndarray, tau: np.ndarray, h: float) -> _Contact | None:
        """Penalty forces of the sole points below the ground and the
        acceleration they cause, or None when no sole point is below.

        The penalty law is evaluated at the end of the step
        (:func:`solve_penalty`), with ``v+ = v_free + h W f``: ``v_free``
        the point velocities after a step at ``a_des`` and
        ``W = J_S M_SS^-1 J_S^T`` the points' inverse inertia when the
        contact moves the body through the root and the compliant joints
        only (S their tangent columns, ``J_S`` the points' Jacobian columns
        there, ``M_SS`` that block of the joint-space inertia; see :meth:`step`).
        """
        hit = self._penetrating(q, v)
        if not hit:
            return None
        model, dk = self.model, self.data_kin
        pin.computeJointJacobians(model, dk, q)
        nf = len(hit)
        J = np.concatenate([pin.getJointJacobian(model, dk, self.foot_joints[f], pin.LOCAL) for f, _ in hit])  # (6F, 75)
        # S: the root and the compliant joints that carry these feet
        S = np.flatnonzero((np.any(J != 0.0, axis=0) & self.free_mask) | self.root_mask)
        M_SS_inv = np.linalg.inv(self._inertia_block(q, v, a_des, tau, S))
        # point maps G_p = R [I, -skew(p)]: foot twist (local) -> world point velocity
        G_blocks, depths, owner = [], [], []
        for slot, (f, idx) in enumerate(hit):
            M = dk.oMi[self.foot_joints[f]]
            R, pts = M.rotation, self.sole[f][idx]
            G = np.zeros((len(idx), 3, 6 * nf))
            G[:, :, 6 * slot : 6 * slot + 3] = R
            G[:, :, 6 * slot + 3 : 6 * slot + 6] = -R @ lie.skew(pts)
            G_blocks.append(G)
            depths.append(self.offset - (pts @ R.T + M.translation) @ self.n)
            owner.append(np.full(len(idx), slot))
        G = np.concatenate(G_blocks).reshape(-1, 6 * nf)  # (3P, 6F)
        depth = np.concatenate(depths)  # (P,) [m], > 0
        owner = np.concatenate(owner)
        P = depth.size
        Jr = G @ J[:, S]  # (3P, S) world point velocity per root / compliant-joint velocity
        W = Jr @ M_SS_inv @ Jr.T  # (3P, 3P) [1/kg]
        v_free = G @ (J @ (v + h * a_des))  # (3P,) point velocities after a free step
        f = solve_penalty(W, v_free.reshape(P, 3), depth, self.n, self.k, self.c, self.c_t, self.mu, h)
        # point forces (world) -> one spatial force per foot, local frame
        wrenches = []
        for slot, (foot, idx) in enumerate(hit):
            R = dk.oMi[self.foot_joints[foot]].rotation
            f_local = f[owner == slot] @ R  # rows R^T f
            torque = (lie.skew(self.sole[foot][idx]) @ f_local[:, :, None]).sum(axis=0)[:, 0]  # sum of p x f
            wrenches.append((foot, np.concatenate([f_local.sum(axis=0), torque])))
        self.contact_force_sum += float(np.linalg.norm(f.sum(axis=0)))
        feet = np.array([foot for foot, _ in hit])[owner]
        points = np.concatenate([idx for _, idx in hit])
        da = np.zeros(NV)
        da[S] = M_SS_inv @ (Jr.T @ f.ravel())
        return _Contact(wrenches, da, feet, points, depth, f)

    # -------------------------------------------------------------- step

    def step(self, q: np.ndarray, v: np.ndarray, tg: _Targets, k: int, h: float) -> tuple[np.ndarray, np.ndarray]:
        """One control iteration of length ``h`` [s] towards instant ``k`` of ``tg``.

        Without ground contact ``tau = RNEA(q, v, a_des)`` (joint torques and
        the root residual) and ``a = ABA(q, v, tau) = a_des``. With contact
        forces ``f`` the ground moves the body as a whole: the root (and the
        compliant joints, columns S) gain ``da_S = M_SS^-1 (J_c^T f)_S`` (the
        whole body's rigid-body response), the other joints keep their PD
        accelerations, and ``tau = RNEA(q, v, a_des + da, f_ext)``, the
        inverse dynamics minus the contact forces: joint torques that hold
        the posture against the ground reaction, and a root residual (and
        compliant-joint torques) equal to the contact-free ones (the "hand of
        god" is not told about the ground). Forward dynamics
        ``a = ABA(q, v, tau, f_ext)`` then moves the body.
        """
        model, dyn = self.model, self.data_dyn
        a_des = self.desired_acceleration(q, v, tg, k)
        tau = pin.rnea(model, dyn, q, v, a_des).copy()  # joint torques + root residual
        self.root_force_sum += float(np.linalg.norm(tau[0:3]))
        self.steps += 1
        touch = self.contact(q, v, a_des, tau, h)
        if touch is None:
            a = pin.aba(model, dyn, q, v, tau)
        else:
            self.contact_steps += 1
            fext = self.fext
            for foot, w in touch.wrenches:
                fext[self.foot_joints[foot]] = pin.Force(w)
            a_contact = a_des + touch.da
            tau = pin.rnea(model, dyn, q, v, a_contact, fext).copy()  # minus the contact forces
            a = pin.aba(model, dyn, q, v, tau, fext)
            for foot, _ in touch.wrenches:
                fext[self.foot_joints[foot]] = self._zero_wrench
        self.last = (a_des.copy(), tau, touch)
        v = v + h * a
        return pin.integrate(model, q, h * v), v


def _initial_velocity(tg: _Targets) -> np.ndarray:
    """(75,) Pinocchio velocity of the reference at its first instant."""
    v = np.zeros(NV)
    v[0:3] = tg.R_root[0].T @ tg.p_dot[0]
    v[_ROT] = tg.omega[0].ravel()
    return v


def _simulation_frames(stamps_ns: np.ndarray, rate_hz: float) -> np.ndarray:
    """(N-1,) simulation frames per reference interval: ``round(dt * rate)``, at least 1."""
    dt = np.diff(stamps_ns) * 1e-9
    return np.maximum(1, np.round(dt * rate_hz)).astype(int)


def simulate_reference(
    reference: Estimate, scene: Scene, config: PdPhysicsConfig = PdPhysicsConfig()
) -> np.ndarray:
    """(N, 99) simulated configurations at the reference's N stamps.

    Args:
        reference: kinematic estimate to make physical (its ``q``, stamps and
            bone lengths are used).
        scene: its ground plane is the floor.
        config: the control loop's settings.
    """
    stamps, q_meas, lengths = _check_reference(reference)
    body = BodyModel.template(total_mass=config.body_mass_kg).with_bone_lengths(lengths)
    T, R_local = BodyModel.from_q(q_meas)
    R = np.concatenate([T[:, None, :3, :3], R_local], axis=1)  # (N, 24, 3, 3)
    _warn_flips(R)
    R_s, p_s = smooth_reference(R, T[:, :3, 3], stamps, config.smoothing_alpha)
    ref = _Reference.make(R_s, p_s, stamps)
    sim = _Simulator(body, scene, config)
    frames = _simulation_frames(stamps, config.sim_rate_hz)
    iters = int(config.control_iterations)
    n = stamps.size
    out = np.empty((n, NQ))
    started = time.perf_counter()
    q, v = None, None
    bar = tqdm(total=n - 1, desc="pd-physics", unit="frame", disable=not config.progress)
    for c0 in range(0, n - 1, _CHUNK_INTERVALS):
        intervals = np.arange(c0, min(c0 + _CHUNK_INTERVALS, n - 1))
        counts = frames[intervals] * iters  # control instants per interval
        interval = np.repeat(intervals, counts)
        first = np.cumsum(counts) - counts
        s = (np.arange(interval.size) - np.repeat(first, counts)) / np.repeat(counts, counts)
        tg = _sample(ref, interval, s)
        if q is None:
            q, v = tg.q[0].copy(), _initial_velocity(tg)
        for i, k0, count in zip(intervals, first, counts):
            out[i] = q
            h = (ref.t_s[i + 1] - ref.t_s[i]) / count
            for k in range(k0, k0 + count):
                q, v = sim.step(q, v, tg, k, h)
            if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
                raise RuntimeError(f"pd-physics simulation diverged in reference interval {i} (stamp {stamps[i]} ns)")
            bar.update(1)
    bar.close()
    out[-1] = q
    out = BodyModel.to_q(*BodyModel.from_q(out))  # unit quaternions, w >= 0
    elapsed = time.perf_counter() - started
    log.info(
        "pd-physics: %d frames in %.2f s (%.0f frames/s), %d control steps at %.0f Hz, contact in %.0f%%; "
        "mean root residual force %.0f N, mean contact force %.0f N",
        n, elapsed, n / max(elapsed, 1e-9), sim.steps, config.sim_rate_hz * iters,
        100.0 * sim.contact_steps / max(sim.steps, 1), sim.root_force_sum / max(sim.steps, 1),
        sim.contact_force_sum / max(sim.contact_steps, 1),
    )
    return out


# ------------------------------------------------------------------ the baseline


def run(rec: Recording, config: PdPhysicsConfig = PdPhysicsConfig(), reference: Estimate | None = None) -> Estimate:
    """The ``pd-physics`` baseline on one recording (reads no truth).

    Args:
        rec: the recording (its scene gives the floor; without ``reference``
            also the sensors its reference baseline estimates from).
        config: the control loop's settings.
        reference: the kinematic estimate to make physical (PhysEgo takes
            EgoVIP's output); default: the ``kmeans-calib`` baseline of
            ``rec`` (EgoVIP's method here), or ``filtered`` for a recording
            without IMUs.

    Returns:
        An :class:`Estimate` with method ``"pd-physics"`` at the reference's
        stamps: simulated ``q``, keypoints by forward kinematics, the
        reference's bone lengths and IMU calibrations.

    Raises:
        ValueError: the reference has no (or one) frame, non-finite values,
            non-increasing stamps, or bad bone lengths.
    """
    from egograph.eval.baselines import _common, filtered, kmeans_calib

    rec = _common.blind(rec)
    if reference is None:
        with_imus = bool(rec.imus and rec.rig.imus)
        reference = kmeans_calib.run(rec) if with_imus else filtered.run(rec)
        log.info("pd-physics: reference from the %s baseline (%d frames)", reference.method, len(reference.stamps_ns))
    q = simulate_reference(reference, rec.scene, config)
    lengths = np.asarray(reference.bone_lengths, dtype=float).copy()
    body = BodyModel.template(total_mass=config.body_mass_kg).with_bone_lengths(lengths)
    kin = body.forward_kinematics(*BodyModel.from_q(q))
    return Estimate(
        method=METHOD,
        stamps_ns=np.asarray(reference.stamps_ns, dtype=np.int64).copy(),
        q=q,
        keypoints=kin.keypoints(),
        bone_lengths=lengths,
        imu_mountings={name: np.array(m, dtype=float) for name, m in reference.imu_mountings.items()},
        imu_heading_offsets={name: np.array(h, dtype=float) for name, h in reference.imu_heading_offsets.items()},
    )

