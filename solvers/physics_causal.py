"""Causal physics: one quadratic programme per frame behind the stream, as PIP does.

::

    kinematic frame t (q_ref, its keypoints' sigmas), physical state (q, v) at t-1
        | Pinocchio at (q, v): the six unactuated rows, keypoint and sole-point Jacobians
        v
    QP over x = [a (75), lambda (P x E) >= 0, s (6)]:
        min   0.5 sum_j w_j |J_j a + J_j' v - a_j,des|^2          keypoints (world)
              + 0.5 |W (a - a_des)|^2                               the configuration (tangent)
              + 0.5 sum_k c_k |J_k (v + a dt)|^2 / sigma_slip^2      no sliding where in contact
              + 0.5 |lambda|^2 / sigma_f^2 + 0.5 |lambda - lambda_t-1|^2 / sigma_rate^2
              + 0.5 |s|^2 / sigma_s^2                               the residual root wrench
        s.t.  (M_u a + h_u) / (M |g|) - J_u^T G lambda - s = 0       the six unactuated rows
              n . (p_k + dt J_k (v + a dt)) >= offset_k              every sole point on or above its support
                                                                     (to first order in the step)
    --> v_t = v + a dt, q_t = q (+) v_t dt (semi-implicit Euler); tau = RNEA(q, v, a) - J^T f

``offset_k``: the floor's, or a scene box's top where the estimate's foot is
over the box (:meth:`~egograph.recording.Scene.sole_support_offsets`).

**Tracking** (a stable PD: its error and velocity taken at the end of the
step, so any gain is stable at the frame interval ``dt``)::

    a_des = (kp (e - dt v) + kd (v_ref - v)) / (1 + kp dt^2 + kd dt)

with ``e = q_ref (-) q`` and ``v_ref = (q_ref,t (-) q_ref,t-1) / dt`` for
the configuration (Pinocchio's tangent: the root in its own frame, each
joint in its parent segment's), and the same law on each keypoint's world
position and velocity for ``a_j,des``. A keypoint's weight is
``(sigma_min / sigma_j)^2 / sigma_keypoint_accel^2``: a well-seen keypoint
is held, an unseen one is free to obey the dynamics. ``sigma_j`` is the
estimate's keypoint marginal where it has one (the batch smoother's), else
the detections' stand-in (:func:`detected_keypoint_sigma`).

**Dynamics.** The first six rows of ``M(q) a + h(q, v) = S^T tau + sum_k
J_k^T f_k`` (Pinocchio's floating base, in the root's frame; ``M``'s six
rows by RNEA probes, because Pinocchio's CRBA assumes a depth-first joint
order, which the body's SMPL order is not), divided by the body weight.
The slack ``s`` is the residual root wrench [body weights]: penalised, not
zero, because a controller that looks one frame ahead cannot plan its
balance, and with the wrench held near zero the body falls within a
second on the tuning walks (``docs/decisions.md``); it is reported per
frame. The joint torques follow from the other rows.

**Contacts.** ``f_k = M |g| sum_e lambda_ke g_e`` (the window stage's
friction pyramid, inside the cone by construction), allowed where the
physical sole point is within ``contact_height_m`` of the floor. ``c_k``
is the point's contact weight in the kinematic estimate (height and speed
over the last interval, the smoother's contact inference), so a point the
estimate holds still does not slide. The state starts (and restarts after
a gap longer than ``max_interval_s``, or when the body has strayed more
than ``max_deviation_m`` from the estimate: logged) at rest at the
kinematic configuration, lifted out of the floor.

The body is the estimate's bone lengths; in the stream (:class:`StreamPhysics`)
it is rebuilt when the newest frame's lengths move more than
``length_tolerance_m`` from the body's.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
import pinocchio as pin
from tqdm import tqdm

from egograph.body import skeleton as sk
from egograph.body.inertia import segment_inertias
from egograph.body.model import NV, BodyModel
from egograph.factors.contacts import ContactConfig, sole_point_supports, sole_points_local
from egograph.recording import Dynamics, Estimate, KeypointStream, Scene
from egograph.solvers.contact_inference import infer_contacts, sole_heights_and_speeds
from egograph.solvers.physics import GRAVITY, PhysicsResult, pyramid_edges

log = logging.getLogger(__name__)

CAUSAL_PHYSICS_METHOD = "egograph-fixedlag-physics"


@dataclass(frozen=True)
class CausalPhysicsConfig:
    """Settings of the per-frame stage (module docstring for each term).

    Attributes:
        friction, pyramid_edges, contact_height_m: as the window stage's.
        kp, kd: the tracking's stiffness [1/s^2] and damping [1/s].
        sigma_keypoint_accel: a keypoint's acceleration tracking at
            ``sigma_min_m`` [m/s^2]; sigma_min_m, sigma_max_m: the clip of
            the keypoint sigmas [m].
        sigma_seen_m, sigma_unseen_m: the detections' stand-in for the
            keypoint marginals (:func:`detected_keypoint_sigma`).
        sigma_root_accel, sigma_joint_accel: the configuration's tracking
            (the root's 6 rows [m/s^2, rad/s^2], each joint's [rad/s^2]).
        sigma_force_bw, sigma_force_rate_bw: forces and their change per frame [body weights].
        sigma_slip_mps: a sole point's velocity after the step where the
            estimate holds it in contact [m/s].
        sigma_residual_bw: the residual root wrench [body weights].
        max_interval_s: an interval longer than this is a gap.
        max_deviation_m: a physical keypoint farther than this from the
            estimate's restarts the state.
        length_tolerance_m: the stream's body is rebuilt when a bone length moves more than this.
        solver: CasADi's QP plugin.
        progress: tqdm over the frames (:func:`apply_causal_physics`).
    """

    friction: float = 0.8
    pyramid_edges: int = 4
    contact_height_m: float = 0.03
    kp: float = 1600.0
    kd: float = 80.0
    sigma_keypoint_accel: float = 0.1
    sigma_min_m: float = 0.01
    sigma_max_m: float = 0.2
    sigma_seen_m: float = 0.01
    sigma_unseen_m: float = 0.03
    sigma_root_accel: float = 10.0
    sigma_joint_accel: float = 1.0
    sigma_force_bw: float = 1.0
    sigma_force_rate_bw: float = 0.2
    sigma_slip_mps: float = 0.01
    sigma_residual_bw: float = 0.01
    max_interval_s: float = 0.2
    max_deviation_m: float = 0.5
    length_tolerance_m: float = 0.005
    solver: str = "daqp"
    progress: bool = True

    def __post_init__(self) -> None:
        if not (np.isfinite(self.friction) and self.friction > 0):
            raise ValueError(f"CausalPhysicsConfig.friction must be finite and > 0, got {self.friction}")
        if self.pyramid_edges < 3:
            raise ValueError("CausalPhysicsConfig.pyramid_edges must be >= 3")
        if not all(np.isfinite(g) and g >= 0 for g in (self.kp, self.kd, self.contact_height_m, self.length_tolerance_m)):
            raise ValueError("CausalPhysicsConfig: kp, kd, contact_height_m and length_tolerance_m must be finite and >= 0")
        positive = [v for k, v in vars(self).items() if k.startswith("sigma_") or k in ("max_interval_s", "max_deviation_m")]
        if not all(np.isfinite(s) and s > 0 for s in positive) or self.sigma_min_m > self.sigma_max_m:
            raise ValueError("CausalPhysicsConfig: every sigma, max_interval_s and max_deviation_m must be finite and > 0, "
                             "sigma_min_m <= sigma_max_m")  # fmt: skip
        if not ca.has_conic(self.solver):
            raise ValueError(f"CausalPhysicsConfig.solver: CasADi has no QP plugin {self.solver!r}")


@dataclass(frozen=True)
class CausalFrame:
    """One frame of the per-frame stage.

    Attributes:
        stamp_ns: the frame's stamp.
        q: (99,) the physical configuration (Pinocchio's q).
        keypoints: (K, 3) its keypoints [m], world.
        com: (3,) its centre of mass [m], world.
        forces: (P, 3) contact force at each sole point [N], world.
        points: (P, 3) the sole points [m], world, before the step.
        allowed: (P,) bool: where a point could push.
        residual: (6,) residual root wrench [body weights] (force, then
            moment, in the root's frame [body weights x 1 m]); NaN on a frame
            without dynamics rows (a start or restart).
        torques: (69,) joint torques [N m], each joint's in its segment's frame; NaN as ``residual``.
        restarted: the state restarted at this frame (module docstring).
        seconds: wall time of the step.
    """

    stamp_ns: int
    q: np.ndarray
    keypoints: np.ndarray
    com: np.ndarray
    forces: np.ndarray
    points: np.ndarray
    allowed: np.ndarray
    residual: np.ndarray
    torques: np.ndarray
    restarted: bool
    seconds: float


class CausalPhysics:
    """The per-frame stage's state: feed it each new kinematic frame in order (:meth:`step`)."""

    def __init__(self, bone_lengths: np.ndarray, scene: Scene, config: CausalPhysicsConfig = CausalPhysicsConfig()):
        self.config = config
        self.scene = scene
        self.normal, _ = scene.floor_plane()
        self.contact_config = ContactConfig()
        self._build_body(np.asarray(bone_lengths, dtype=float))
        E = config.pyramid_edges
        self.edges = pyramid_edges(self.normal, config.friction, E)  # (E, 3)
        self.n_x = NV + self.P * E + 6
        self.w_accel = np.full(NV, 1.0 / config.sigma_joint_accel**2)
        self.w_accel[:6] = 1.0 / config.sigma_root_accel**2
        qp_options = {"error_on_fail": False, **({"printLevel": "none"} if config.solver == "qpoases" else {})}
        sparsity = {"h": ca.Sparsity.dense(self.n_x, self.n_x), "a": ca.Sparsity.dense(6 + self.P, self.n_x)}
        self.qp = ca.conic("causal_physics", config.solver, sparsity, qp_options)
        self.restarts = 0
        self._restart_state(None)

    def _build_body(self, bone_lengths: np.ndarray) -> None:
        """The body of ``bone_lengths``; a rebuilt body keeps its Pinocchio
        data (the tree is the same; creating it is most of a rebuild's cost)."""
        self.bone_lengths = bone_lengths.copy()
        self.body = BodyModel.template().with_bone_lengths(bone_lengths)
        self.model = self.body.pin_model
        if not hasattr(self, "data"):
            self.data = self.model.createData()
        segments, self.p_sole = sole_points_local(self.body)
        self.P = len(segments)
        self.sole_ids = [int(self.model.getJointId(sk.JOINTS[s])) for s in segments]
        self.keypoint_ids = [int(self.model.getJointId(sk.JOINTS[j])) for j in sk.KEYPOINT_JOINTS]
        mass, _, _ = segment_inertias(self.body.offsets, self.body.total_mass)
        self.weight = float(np.sum(mass)) * GRAVITY

    def _restart_state(self, q: np.ndarray | None) -> None:
        self.q, self.v = q, np.zeros(NV)
        self.lam = np.zeros(self.P * self.config.pyramid_edges)

    def _points(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The sole points (P, 3) and keypoints (K, 3) [m] of configuration ``q``."""
        pin.forwardKinematics(self.model, self.data, q)
        sole = np.array([self.data.oMi[j].act(p) for j, p in zip(self.sole_ids, self.p_sole)])
        return sole, np.array([self.data.oMi[j].translation for j in self.keypoint_ids])

    def _unactuated_inertia(self, q: np.ndarray) -> np.ndarray:
        """(6, 75) the joint-space inertia's first six rows: the transpose
        of its first six columns, by RNEA probes (module docstring)."""
        zero = np.zeros(NV)
        gravity = pin.rnea(self.model, self.data, q, zero, zero)
        return np.stack([pin.rnea(self.model, self.data, q, zero, e) - gravity for e in np.eye(NV)[:6]])

    def _jacobians(self, q: np.ndarray, v: np.ndarray):
        """At the physical state: keypoints (K, 3), their Jacobians (K, 3,
        75) and drifts ``J' v`` (K, 3), sole points (P, 3) and their
        Jacobians (P, 3, 75), all world-aligned."""
        model, data = self.model, self.data
        pin.computeJointJacobians(model, data, q)
        pin.forwardKinematics(model, data, q, v, np.zeros(NV))
        J_kp = np.array([pin.getJointJacobian(model, data, j, pin.LOCAL_WORLD_ALIGNED)[:3] for j in self.keypoint_ids])
        drift = np.array([pin.getClassicalAcceleration(model, data, j, pin.LOCAL_WORLD_ALIGNED).linear for j in self.keypoint_ids])
        kp = np.array([data.oMi[j].translation for j in self.keypoint_ids])
        J_sole = np.empty((self.P, 3, NV))
        sole = np.empty((self.P, 3))
        for k, (j, p_local) in enumerate(zip(self.sole_ids, self.p_sole)):
            sole[k] = data.oMi[j].act(p_local)
            J = pin.getJointJacobian(model, data, j, pin.LOCAL_WORLD_ALIGNED)
            J_sole[k] = J[:3] - np.cross(sole[k] - data.oMi[j].translation, J[3:].T).T  # v_p = v_o + w x r
        return kp, J_kp, drift, sole, J_sole

    def _pd(self, error: np.ndarray, v: np.ndarray, v_ref: np.ndarray, dt: float) -> np.ndarray:
        c = self.config
        return (c.kp * (error - dt * v) + c.kd * (v_ref - v)) / (1.0 + c.kp * dt**2 + c.kd * dt)

    def step(
        self,
        stamp_ns: int,
        q_ref: np.ndarray,
        keypoints_ref: np.ndarray | None = None,
        keypoint_sigma: np.ndarray | None = None,
        bone_lengths: np.ndarray | None = None,
    ) -> CausalFrame:
        """The physical frame at ``stamp_ns`` [ns] from the kinematic
        configuration ``q_ref`` (99,) there, its keypoints (K, 3) [m] (None:
        by the body's kinematics), their sigmas (K,) [m] (None: all at
        ``sigma_min_m``) and, in a stream, its bone lengths (23,) [m].

        Raises:
            ValueError: a stamp not after the previous one, a non-finite configuration.
        """
        start = time.perf_counter()
        c = self.config
        q_ref = np.asarray(q_ref, dtype=float)
        if not np.all(np.isfinite(q_ref)):
            raise ValueError(f"causal physics: the configuration at {stamp_ns} ns is not finite")
        if self.q is not None and stamp_ns <= self.stamp_ns:
            raise ValueError(f"causal physics: stamps must increase ({stamp_ns} ns after {self.stamp_ns} ns)")
        if bone_lengths is not None and np.max(np.abs(np.asarray(bone_lengths) - self.bone_lengths)) > c.length_tolerance_m:
            self._build_body(np.asarray(bone_lengths, dtype=float))
        ref_sole, ref_kp = self._points(q_ref)
        if keypoints_ref is not None:
            ref_kp = np.asarray(keypoints_ref, dtype=float)
        sigma = np.full(len(ref_kp), c.sigma_min_m) if keypoint_sigma is None else np.nan_to_num(keypoint_sigma, nan=c.sigma_max_m)
        if self.q is None or (stamp_ns - self.stamp_ns) * 1e-9 > c.max_interval_s:
            return self._restart(stamp_ns, q_ref, ref_sole, ref_kp, start)
        dt = (stamp_ns - self.stamp_ns) * 1e-9
        q, v = self.q, self.v
        kp, J_kp, drift, sole, J_sole = self._jacobians(q, v)
        if not np.all(np.isfinite(kp)) or np.max(np.linalg.norm(kp - ref_kp, axis=1)) > c.max_deviation_m:
            self.restarts += 1
            log.warning("causal physics: the body strayed more than %.2f m from the estimate at %d ns; restarting it there",
                        c.max_deviation_m, stamp_ns)  # fmt: skip
            return self._restart(stamp_ns, q_ref, ref_sole, ref_kp, start)
        contact = self._contact_weights(ref_sole, stamp_ns - self.stamp_ns)
        heights = sole @ self.normal - sole_point_supports(ref_sole, self.scene)
        allowed = heights <= c.contact_height_m
        a_des = self._pd(pin.difference(self.model, q, q_ref), v, pin.difference(self.model, self.q_ref, q_ref) / dt, dt)
        kv = J_kp @ v
        a_kp = self._pd(ref_kp - kp, kv, (ref_kp - self.ref_kp) / dt, dt)
        x = self._solve(dt, q, v, a_des, a_kp, sigma, J_kp, drift, J_sole, heights, allowed, contact)
        P, E = self.P, c.pyramid_edges
        a, lam, s = x[:NV], x[NV:NV + P * E], x[NV + P * E:]
        forces = np.einsum("ke,ei->ki", lam.reshape(P, E), self.edges) * self.weight
        tau = pin.rnea(self.model, self.data, q, v, a) - np.einsum("kin,ki->n", J_sole, forces)
        self.v = v + a * dt
        self.q = pin.integrate(self.model, q, self.v * dt)
        self.lam, self.q_ref, self.ref_sole, self.ref_kp, self.stamp_ns = lam, q_ref, ref_sole, ref_kp, stamp_ns
        _, out_kp = self._points(self.q)
        return CausalFrame(stamp_ns, self.q.copy(), out_kp, pin.centerOfMass(self.model, self.data, self.q).copy(),
                           forces, sole, allowed, s.copy(), tau[6:], False, time.perf_counter() - start)  # fmt: skip

    def _solve(self, dt, q, v, a_des, a_kp, sigma, J_kp, drift, J_sole, heights, allowed, contact) -> np.ndarray:
        """The QP of the module docstring; its solution ``[a, lambda, s]``."""
        c, P, E, n = self.config, self.P, self.config.pyramid_edges, self.n_x
        il, isl = slice(NV, NV + P * E), slice(NV + P * E, n)
        H, g = np.zeros((n, n)), np.zeros(n)
        w_kp = (c.sigma_min_m / np.clip(sigma, c.sigma_min_m, c.sigma_max_m)) ** 2 / c.sigma_keypoint_accel**2
        H[:NV, :NV] = np.diag(self.w_accel) + np.einsum("k,kij,kil->jl", w_kp, J_kp, J_kp)
        g[:NV] = -self.w_accel * a_des + np.einsum("k,kij,ki->j", w_kp, J_kp, drift - a_kp)
        w_slip = contact * allowed / c.sigma_slip_mps**2  # velocity after the step: J v + (J dt) a
        H[:NV, :NV] += dt**2 * np.einsum("k,kij,kil->jl", w_slip, J_sole, J_sole)
        g[:NV] += dt * np.einsum("k,kij,ki->j", w_slip, J_sole, J_sole @ v)
        H[il, il] = np.eye(P * E) * (1.0 / c.sigma_force_bw**2 + 1.0 / c.sigma_force_rate_bw**2)
        g[il] = -self.lam / c.sigma_force_rate_bw**2
        H[isl, isl] = np.eye(6) / c.sigma_residual_bw**2
        A = np.zeros((6 + P, n))
        A[:6, :NV] = self._unactuated_inertia(q) / self.weight
        A[:6, il] = -np.einsum("kin,ei->nke", J_sole[:, :, :6], self.edges).reshape(6, P * E)
        A[:6, isl] = -np.eye(6)
        h_u = pin.nonLinearEffects(self.model, self.data, q, v)[:6] / self.weight
        normal_J = np.einsum("i,kij->kj", self.normal, J_sole)
        A[6:, :NV] = dt**2 * normal_J
        lba = np.concatenate([-h_u, -heights - dt * normal_J @ v])
        uba = np.concatenate([-h_u, np.full(P, np.inf)])
        lbx = np.concatenate([np.full(NV, -np.inf), np.zeros(P * E), np.full(6, -np.inf)])
        ubx = np.concatenate([np.full(NV, np.inf), np.where(np.repeat(allowed, E), np.inf, 0.0), np.full(6, np.inf)])
        sol = self.qp(h=H, g=g, a=A, lba=lba, uba=uba, lbx=lbx, ubx=ubx, x0=np.concatenate([a_des, self.lam, np.zeros(6)]))
        if not self.qp.stats().get("success", False):
            log.warning("causal physics: the QP ended with %s", self.qp.stats().get("return_status"))
        return np.asarray(sol["x"]).ravel()

    def _restart(self, stamp_ns: int, q_ref: np.ndarray, ref_sole: np.ndarray, ref_kp: np.ndarray, start: float) -> CausalFrame:
        """The state at rest at ``q_ref``, lifted out of the floor."""
        support = sole_point_supports(ref_sole, self.scene)
        lift = max(0.0, float(np.max(support - ref_sole @ self.normal))) * self.normal
        q = q_ref.copy()
        q[:3] += lift
        self._restart_state(q)
        self.q_ref, self.ref_sole, self.ref_kp, self.stamp_ns = q_ref, ref_sole, ref_kp, stamp_ns
        sole = ref_sole + lift
        com = pin.centerOfMass(self.model, self.data, q).copy()
        return CausalFrame(stamp_ns, q.copy(), ref_kp + lift, com, np.zeros((self.P, 3)), sole,
                           sole @ self.normal - support <= self.config.contact_height_m,
                           np.full(6, np.nan), np.full(NV - 6, np.nan), True, time.perf_counter() - start)  # fmt: skip

    def _contact_weights(self, ref_sole: np.ndarray, dt_ns: int) -> np.ndarray:
        """(P,) the estimate's contact weight of each sole point over the last interval."""
        pts = np.stack([self.ref_sole, ref_sole])[:, None]  # (2, 1, P, 3)
        h, s = sole_heights_and_speeds(pts, np.array([0, dt_ns]), self.scene)
        return infer_contacts(h[1:], s[1:], self.contact_config)[0].reshape(-1)


def detected_keypoint_sigma(keypoints: dict[str, KeypointStream], stamps_ns: np.ndarray, config: CausalPhysicsConfig) -> np.ndarray:
    """(N, K) a stand-in for the keypoint marginals where the estimate has
    none (the stream's): ``sigma_seen_m`` at the frames where a camera
    reports the keypoint visible, and for the head (the headset's), else
    ``sigma_unseen_m``. Causal: frame t reads the detections at its own stamp only."""
    stamps_ns = np.asarray(stamps_ns)
    seen = np.zeros((len(stamps_ns), len(sk.KEYPOINTS)), dtype=bool)
    seen[:, sk.KEYPOINTS.index("head")] = True
    for stream in keypoints.values():
        if len(stream.stamps_ns) == 0:
            continue
        idx = np.minimum(np.searchsorted(stream.stamps_ns, stamps_ns), len(stream.stamps_ns) - 1)
        at = stream.stamps_ns[idx] == stamps_ns
        seen[at] |= stream.visible[idx[at]] & (stream.confidence[idx[at]] > 0)
    return np.where(seen, config.sigma_seen_m, config.sigma_unseen_m)


def result_from_frames(frames: list[CausalFrame], like: Estimate, stage: CausalPhysics) -> PhysicsResult:
    """The :class:`PhysicsResult` of the frames (their stamps ``like``'s), the
    estimate's calibrations carried over from ``like``."""
    forces, points, com = (np.stack([getattr(f, k) for f in frames]) for k in ("forces", "points", "com"))
    residual, torques = np.stack([f.residual for f in frames]), np.stack([f.torques for f in frames])
    est = Estimate(
        method=CAUSAL_PHYSICS_METHOD,
        stamps_ns=np.array([f.stamp_ns for f in frames], dtype=np.int64),
        q=np.stack([f.q for f in frames]),
        keypoints=np.stack([f.keypoints for f in frames]),
        bone_lengths=like.bone_lengths.copy(),
        imu_mountings=dict(like.imu_mountings),
        imu_heading_offsets=dict(like.imu_heading_offsets),
        imu_clock_offsets=dict(like.imu_clock_offsets),
        imu_clock_sigmas=dict(like.imu_clock_sigmas),
        dynamics=Dynamics(points, forces, com, residual * stage.weight, torques),
    )
    return PhysicsResult(
        estimate=est,
        forces=forces,
        points=points,
        contact_allowed=np.stack([f.allowed for f in frames]),
        com=com,
        root_residual=residual,
        torques=torques,
        body_weight_n=stage.weight,
        body_height_m=stage.body.height,
        friction=stage.config.friction,
        frame_seconds=np.array([f.seconds for f in frames]),
        restarts=stage.restarts,
    )


def apply_causal_physics(
    estimate: Estimate,
    scene: Scene,
    config: CausalPhysicsConfig = CausalPhysicsConfig(),
    keypoints: dict[str, KeypointStream] | None = None,
) -> PhysicsResult:
    """The per-frame stage over a whole estimate, frame by frame as a stream
    would feed it: each output frame depends on the frames up to its own
    (and on ``estimate.bone_lengths``, its final lengths: an estimate file
    keeps no others; :class:`StreamPhysics` follows a live stream's). The
    keypoint sigmas are the estimate's, else :func:`detected_keypoint_sigma`
    of ``keypoints``, else all ``sigma_min_m``."""
    N = len(estimate.stamps_ns)
    if N < 2:
        raise ValueError(f"causal physics needs at least 2 frames, got {N}")
    stage = CausalPhysics(estimate.bone_lengths, scene, config)
    if estimate.keypoint_sigma is not None:
        sigma = np.asarray(estimate.keypoint_sigma, dtype=float)
    elif keypoints:
        sigma = detected_keypoint_sigma(keypoints, estimate.stamps_ns, config)
    else:
        sigma = np.full((N, len(sk.KEYPOINTS)), config.sigma_min_m)
    steps = tqdm(range(N), desc="causal physics", unit="frame", disable=not config.progress)
    frames = [stage.step(int(estimate.stamps_ns[i]), estimate.q[i], estimate.keypoints[i], sigma[i]) for i in steps]
    return result_from_frames(frames, estimate, stage)


class StreamPhysics:
    """The per-frame stage behind a live stream: an ``on_output`` callback of
    :func:`egograph.solvers.replay.stream_recording` that steps the stage on
    each newest causal frame, with that frame's bone lengths and the
    detections at its stamp (the body is built at the first frame)."""

    def __init__(self, scene: Scene, keypoints: dict[str, KeypointStream], config: CausalPhysicsConfig = CausalPhysicsConfig()):
        self.scene, self.keypoints, self.config = scene, keypoints, config
        self.stage: CausalPhysics | None = None
        self.frames: list[CausalFrame] = []

    def __call__(self, out, estimator=None) -> None:
        newest = out.newest
        if self.stage is None:
            self.stage = CausalPhysics(newest.bone_lengths, self.scene, self.config)
        q = BodyModel.to_q(newest.T_world_pelvis[None], newest.R_local[None])[0]
        sigma = detected_keypoint_sigma(self.keypoints, np.array([newest.stamp_ns]), self.config)[0]
        self.frames.append(self.stage.step(int(newest.stamp_ns), q, newest.keypoints, sigma, newest.bone_lengths))

    def result(self, like: Estimate) -> PhysicsResult:
        """The stream's physical estimate so far (calibrations from ``like``,
        the stream's causal estimate)."""
        if self.stage is None:
            raise ValueError("causal physics: the stream produced no frames")
        return result_from_frames(self.frames, like, self.stage)
