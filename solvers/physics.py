"""Physics: the kinematic estimate made dynamically consistent by optimal control (CasADi + IPOPT).

::

    Estimate (kinematic, with keypoint sigmas) + Scene
        | windows of W frames advanced by A (receding horizon); the first two frames
        | of each window held at the previous window's solution
        v
    one NLP per window:
        min   tracking + smoothness + force regularisers + slip + slack
        over  delta_t (75)     correction of frame t's configuration (egograph.body.symbolic)
              lambda_t (P x E) contact-force coefficients on each sole point's pyramid edges, >= 0
              s_t (6)          residual root wrench (a slack, heavily penalised, reported)
        s.t.  centroidal dynamics, 6 rows per interior frame
              sole points on or above their support (the floor or a box's top)
    --> PhysicsResult: the corrected Estimate, contact forces, CoM, root residual, joint torques

**Dynamics.** The six unactuated rows of the body's equations of motion
are its centroidal dynamics (Newton and Euler for the whole body, about a
window's fixed reference point ``o``)::

    sum_i m_i c_i'' = sum_k f_k + M g
    L' = sum_k (p_k - o) x f_k + (c - o) x M g,     L = sum_i m_i (c_i - o) x c_i' + R_i I_i w_i

(``c_i``, ``R_i``, ``I_i``, ``w_i``: segment i's centre of mass, rotation,
inertia about its centre of mass in its own frame and body-frame angular
velocity; ``c`` the body's centre of mass, ``M`` its mass). Discretised at
the frames' stamps, with ``dt0``, ``dt1`` the intervals before and after
frame t and ``h = (dt0 + dt1) / 2``::

    c_i'' ~ ((c_i,t+1 - c_i,t) / dt1 - (c_i,t - c_i,t-1) / dt0) / h
    L_t+1/2 = sum_i m_i (c_i,t - o) x (c_i,t+1 - c_i,t) / dt1 + R_i,t I_i vee(R_i,t^T R_i,t+1 - R_i,t+1^T R_i,t) / (2 dt1)
    L'_t ~ (L_t+1/2 - L_t-1/2) / h

Both rows are divided by the body weight ``M |g|`` (the angular ones by
``M |g| x 1 m``) and equal the slack ``s_t``. Why centroidal rather than
full RNEA rows: they are the same six equations, and the centroidal form
needs only each segment's centre of mass and rotation, which the tracking
cost computes anyway; the joint torques follow afterwards by inverse
dynamics (:func:`inverse_dynamics`, Pinocchio's RNEA with the contact forces).

**Contacts.** Each foot's 4 sole points (:func:`egograph.factors.contacts.sole_points_local`)
may push on its support with ``f_k = M |g| sum_e lambda_ke g_e``, ``lambda >= 0``,
the ``g_e = mu (cos a_e t1 + sin a_e t2) + n`` the edges of a pyramid
inscribed in the friction cone (``n`` the floor's normal, ``t1, t2`` its
tangents): every force is inside the cone by construction. A point may push
only on frames where the kinematic estimate holds it within
``contact_height_m`` of its support (a schedule from the estimate; a gate by
the sole's speed leaves no support at heel-strike and toe-off, as issue
24's prototype found). A loaded point is held
on its support and from sliding by costs weighted by its normal force (slip
and height below). Every sole point stays on or above its support (hard).
A foot's support is the floor, or the top face of a scene box where the
kinematic estimate's foot is over one (:meth:`~egograph.recording.Scene.sole_support_offsets`;
the tops are parallel to the floor, so the cones' axes are the floor's
normal): a parameter of each frame and point, taken from the estimate, so
a foot stepping onto a box lands on its top, but nothing stops a point
that the stage moves into a box from the side.

**Cost** (``0.5 sum (r / sigma)^2`` per term unless said):

* keypoints: the 15 keypoints against the kinematic estimate's, ``sigma``
  the estimate's keypoint sigma (clipped to ``[sigma_min, sigma_max]``):
  well-seen joints are held, unseen ones are free to obey the dynamics;
* accelerations: the joints' second differences of position [m/s^2];
* corrections: ``delta``'s second difference [rad] and ``delta`` itself,
  and, with ``sigma_twist_rad``, each joint's twist ``a_j . delta_j``
  (``a_j`` the unit long axis of its child segment) held closer: no
  keypoint sees a limb's twist, which the dynamics are otherwise free to turn;
* forces: ``lambda`` and its change between frames [body weights];
* slip: ``(f_n + w) d_t / sigma_slip`` per point, ``f_n`` its normal force
  [body weights], ``w`` its contact weight in the kinematic estimate (the
  smoother's contact inference, from the sole's height and speed), ``d_t``
  its tangential displacement since the frame before [m]: a point that
  carries the body or stands on the floor does not slide (with the force
  alone, foot skate doubled on the tuning walks: ``docs/decisions.md``);
  height: ``f_n h / sigma_height``, ``h`` its height above its support;
* the slack: ``s / sigma_residual``.

Frames next to an interval longer than ``max_interval_s`` (a gap) have no
dynamics rows: nothing links motion across a gap (their residual is NaN).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import pinocchio as pin
from tqdm import tqdm

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.geometry import segment_axes
from egograph.body.inertia import segment_inertias
from egograph.body.model import NV, BodyModel
from egograph.body.symbolic import SymbolicBody, frame_function
from egograph.factors.contacts import ContactConfig, sole_point_supports, sole_points_local
from egograph.factors.core import BodyBatch
from egograph.recording import Dynamics, Estimate, Scene
from egograph.solvers.contact_inference import infer_contacts_from_batch

log = logging.getLogger(__name__)

GRAVITY = 9.81
"""|g| [m/s^2]."""

PHYSICS_METHOD = "egograph-physics"

HESSIANS = ("gauss-newton", "exact", "limited-memory")
"""IPOPT's Hessian of the Lagrangian: the Gauss-Newton ``J^T J`` of the
least-squares residuals (the constraints' curvature left out), CasADi's
exact one, or IPOPT's quasi-Newton approximation."""


@dataclass(frozen=True)
class PhysicsConfig:
    """Settings of the physics stage (module docstring for each term).

    Attributes:
        friction: friction coefficient mu of the floor and the boxes.
        pyramid_edges: edges of the friction pyramid per point.
        contact_height_m: a sole point may push on frames where the kinematic
            estimate holds it within this height of its support.
        window: frames per window; advance: frames it moves on by (the
            windows overlap by ``window - advance``).
        sigma_min_m, sigma_max_m: clip of the keypoint sigmas.
        sigma_accel_mps2: joints' acceleration.
        sigma_correction_rad: ``delta`` (its rotations [rad], and the root's
            translation [m] at the same number); sigma_correction_dd_rad: its
            second difference.
        sigma_twist_rad: each joint's correction about its child segment's
            long axis (its twist, which no keypoint sees) [rad], on top of
            ``sigma_correction_rad``; None (the default): that alone. 0.1
            measured better on the bone orientation and the skate of two
            tuning clips, not yet on the benchmark (docs/decisions.md "The
            twists' prior").
        sigma_force_bw, sigma_force_rate_bw: forces and their change per frame [body weights].
        sigma_slip_m, sigma_height_m: a loaded point's slip and height.
        sigma_residual_bw: the residual root wrench's slack.
        max_interval_s: an interval longer than this is a gap.
        max_iterations, tolerance: IPOPT's.
        hessian: one of :data:`HESSIANS`.
        ipopt_options: further IPOPT options (CasADi's "ipopt.<name>" keys),
            e.g. ``{"ipopt.print_timing_statistics": "yes"}``.
        progress: tqdm over the windows.
    """

    friction: float = 0.8
    pyramid_edges: int = 4
    contact_height_m: float = 0.03
    window: int = 30
    advance: int = 15
    sigma_min_m: float = 0.005
    sigma_max_m: float = 0.2
    sigma_accel_mps2: float = 20.0
    sigma_correction_rad: float = 0.5
    sigma_correction_dd_rad: float = 0.02
    sigma_twist_rad: float | None = None
    sigma_force_bw: float = 1.0
    sigma_force_rate_bw: float = 0.2
    sigma_slip_m: float = 0.001
    sigma_height_m: float = 0.002
    sigma_residual_bw: float = 1e-3
    max_interval_s: float = 0.2
    max_iterations: int = 200
    tolerance: float = 1e-6
    hessian: str = "exact"
    ipopt_options: dict = field(default_factory=dict)
    progress: bool = True

    def __post_init__(self) -> None:
        if not (np.isfinite(self.friction) and self.friction > 0):
            raise ValueError(f"PhysicsConfig.friction must be finite and > 0, got {self.friction}")
        if not (np.isfinite(self.contact_height_m) and self.contact_height_m >= 0):
            raise ValueError(f"PhysicsConfig.contact_height_m must be finite and >= 0, got {self.contact_height_m}")
        if self.pyramid_edges < 3:
            raise ValueError("PhysicsConfig.pyramid_edges must be >= 3")
        if not (3 <= self.advance <= self.window - 3):
            raise ValueError(f"PhysicsConfig: need 3 <= advance <= window - 3, got window {self.window}, advance {self.advance}")
        if self.hessian not in HESSIANS:
            raise ValueError(f"PhysicsConfig.hessian must be one of {HESSIANS}, got {self.hessian!r}")
        sigmas = [v for k, v in vars(self).items() if k.startswith("sigma_") and v is not None]
        if not all(np.isfinite(s) and s > 0 for s in sigmas) or self.sigma_min_m > self.sigma_max_m:
            raise ValueError("PhysicsConfig: every sigma must be finite and > 0, sigma_min_m <= sigma_max_m")


@dataclass(frozen=True)
class WindowStats:
    """One window's solve: its first frame, frames, IPOPT's iterations and
    return status, wall seconds."""

    start: int
    frames: int
    iterations: int
    status: str
    seconds: float


@dataclass(frozen=True)
class PhysicsResult:
    """What the physics stage reports, at the estimate's frames (N).

    Attributes:
        estimate: the physically consistent estimate (method ``egograph-physics``).
        forces: (N, P, 3) contact force at each sole point [N], world frame.
        points: (N, P, 3) the sole points [m], world.
        contact_allowed: (N, P) bool: where a point could push (the schedule).
        com: (N, 3) the body's centre of mass [m], world.
        root_residual: (N, 6) the dynamics' residual (the slack): force
            [body weights] then moment [body weights x 1 m]; NaN where the
            frame has no dynamics rows (the first and last frames, gaps).
        torques: (N, 69) joint torques [N m] by inverse dynamics (23 joints x 3,
            each in its segment's frame).
        body_weight_n: M |g| [N]; body_height_m: the body's standing height [m].
        friction: the friction coefficient the forces obey.
        windows: each window's solve (the window stage).
        frame_seconds: (N,) each frame's wall time [s] (the per-frame
            stage, :mod:`egograph.solvers.physics_causal`), else None;
            restarts: that stage's restarts of a body that strayed.
    """

    estimate: Estimate
    forces: np.ndarray
    points: np.ndarray
    contact_allowed: np.ndarray
    com: np.ndarray
    root_residual: np.ndarray
    torques: np.ndarray
    body_weight_n: float
    body_height_m: float
    friction: float
    windows: list[WindowStats] = field(default_factory=list)
    frame_seconds: np.ndarray | None = None
    restarts: int = 0

    def per_frame(self) -> dict[str, np.ndarray]:
        """The per-frame outputs by name, for a JSON report (units as above)."""
        return {
            "stamps_ns": self.estimate.stamps_ns,
            "contact_forces_n": self.forces,
            "sole_points_m": self.points,
            "contact_allowed": self.contact_allowed,
            "com_m": self.com,
            "root_residual_bw": self.root_residual,
            "joint_torques_nm": self.torques,
        }


FRICTION_TOLERANCE = 1e-6
"""A force counts as outside its cone when ``|f_t| / (mu f_n)`` exceeds 1 by more than this."""


def physics_summary(res: PhysicsResult) -> dict[str, float]:
    """The physics stage's own figures (``../shared/bench/README.md``):
    the residual root wrench's RMS, force rows in % of the body weight and
    moment rows in % of body weight x height (and the largest moment row
    [body weights x 1 m]); the largest ``|f_t| / (mu f_n)`` over loaded
    points and the share of frames with a loaded point whose ratio exceeds
    1 [%]; the mean vertical force over the body weight; the windows' IPOPT
    iterations and seconds (the per-frame stage: its step's median and 99th
    percentile [ms] and restarts). The vertical force in quiet standing
    needs the truth: :func:`egograph.eval.metrics.evaluate` reads it from
    the estimate's :class:`~egograph.recording.Dynamics`."""
    r = res.root_residual
    f = res.forces
    fn = f[..., 2]
    loaded = fn > 1e-3 * res.body_weight_n
    ratio = np.zeros(fn.shape)
    ratio[loaded] = np.linalg.norm(f[..., :2], axis=-1)[loaded] / (res.friction * fn[loaded])
    contact_frames = loaded.any(axis=1)
    violated = (ratio > 1.0 + FRICTION_TOLERANCE).any(axis=1)
    finite = np.any(np.isfinite(r))
    common = {
        "root_residual_rms_pct_bw": 100.0 * float(np.sqrt(np.nanmean(np.sum(r[:, :3] ** 2, axis=1)))),
        "root_residual_moment_rms_pct_bwh": 100.0 * float(np.sqrt(np.nanmean(np.sum(r[:, 3:] ** 2, axis=1)))) / res.body_height_m,
        "root_residual_moment_max_bw_m": float(np.nanmax(np.abs(r[:, 3:]))) if finite else float("nan"),
        "friction_ratio_max": float(np.max(ratio)),
        "friction_violation_pct": 100.0 * float(violated[contact_frames].mean()) if contact_frames.any() else 0.0,
        "vertical_force_mean_bw": float(np.mean(fn.sum(axis=1)) / res.body_weight_n),
    }
    if res.frame_seconds is not None:
        return {
            **common,
            "physics_step_median_ms": 1e3 * float(np.median(res.frame_seconds)),
            "physics_step_p99_ms": 1e3 * float(np.percentile(res.frame_seconds, 99)),
            "restarts": res.restarts,
        }
    its = np.array([w.iterations for w in res.windows], dtype=float)
    return {
        **common,
        "windows": len(res.windows),
        "windows_failed": sum(w.status != "Solve_Succeeded" for w in res.windows),
        "ipopt_iterations_mean": float(its.mean()) if len(its) else 0.0,
        "window_seconds_median": float(np.median([w.seconds for w in res.windows])) if res.windows else 0.0,
    }


def pyramid_edges(normal: np.ndarray, friction: float, edges: int) -> np.ndarray:
    """(E, 3) edges ``mu (cos a t1 + sin a t2) + n`` of a friction pyramid
    inscribed in the cone of ``normal`` (3,) (unit)."""
    n = np.asarray(normal, dtype=float)
    t1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(n, t1)
    a = 2 * np.pi * (np.arange(edges) + 0.5) / edges
    return friction * (np.cos(a)[:, None] * t1 + np.sin(a)[:, None] * t2) + n


class _WindowProblem:
    """The NLP of one window length, built once and solved for every window
    of that length, of any body of ``body``'s skeleton: the body's constants
    are parameters (``self.body``, :class:`~egograph.body.symbolic.SymbolicBody`,
    the last entries of the NLP's parameter vector).

    Its terms are written once per frame as CasADi functions (the
    kinematics of a frame; the terms of one frame: keypoints, priors,
    heights; of one interval: slip, force rate; of one interior frame:
    accelerations, dynamics) and called on the window's unknowns, which
    inlines them into one SX graph; IPOPT gets its exact Hessian (the
    alternatives measured: ``docs/decisions.md``).
    """

    def __init__(self, body: BodyModel, W: int, normal: np.ndarray, config: PhysicsConfig):
        start = time.perf_counter()
        segs, p_sole = sole_points_local(body)
        P, E = len(segs), config.pyramid_edges
        K = len(sk.KEYPOINTS)
        self.E = E
        self.body = SymbolicBody(body, p_sole)
        B = self.body.sym
        mvec = ca.vertcat(*self.body.mass)
        inertia = [self.body.mat("inertia", i) for i in range(sk.NUM_JOINTS)]
        M = ca.sum1(mvec)
        G = ca.DM(pyramid_edges(normal, config.friction, E).T)  # (3, E)
        nv = ca.DM(normal)
        kin = frame_function(body, segs, p_sole, self.body)
        ends = np.cumsum([kin.size1_out(i) for i in range(kin.n_out())])  # joints, rotations, coms, points
        ny = int(ends[-1])

        def unpack(y):
            j = ca.reshape(y[0:ends[0]], 3, sk.NUM_JOINTS)
            r = y[ends[0]:ends[1]]
            c = ca.reshape(y[ends[1]:ends[2]], 3, sk.NUM_JOINTS)
            pts = ca.reshape(y[ends[2]:ends[3]], 3, P)
            return j, r, c, pts

        def force(lam):
            L = ca.reshape(lam, E, P)
            return G @ L, ca.sum1(L)  # (3, P) body weights, (1, P) normal parts

        # each joint's correction about its child segment's long axis (its twist), if held
        twist = np.zeros((0, NV))
        if config.sigma_twist_rad:
            axes = segment_axes(body.offsets)
            twist = np.zeros((sk.NUM_BONES, NV))
            for j in range(1, sk.NUM_JOINTS):
                twist[j - 1, 6 + 3 * (j - 1):9 + 3 * (j - 1)] = axes[j] / np.linalg.norm(axes[j])
        twist = ca.DM(twist)
        # one frame: keypoints, priors, heights (constraint), loaded height
        y, d, lam = ca.SX.sym("y", ny), ca.SX.sym("d", NV), ca.SX.sym("lam", P * E)
        kp_ref, kp_w, support = ca.SX.sym("kp_ref", 3 * K), ca.SX.sym("kp_w", K), ca.SX.sym("support", P)
        j, _, _, pts = unpack(y)
        h = nv.T @ pts - support.T
        _, fn = force(lam)
        r_frame = ca.vertcat(
            (ca.vec(j[:, list(sk.KEYPOINT_JOINTS)]) - kp_ref) * ca.vec(ca.repmat(kp_w.T, 3, 1)),
            d / config.sigma_correction_rad,
            (twist @ d) / (config.sigma_twist_rad or 1.0),
            lam / config.sigma_force_bw,
            (fn * h).T / config.sigma_height_m,
        )
        frame = ca.Function("frame", [y, d, lam, kp_ref, kp_w, support], [r_frame, h.T])
        # one interval: slip of loaded points, force rate
        y0, y1, lam0, lam1 = ca.SX.sym("y0", ny), ca.SX.sym("y1", ny), ca.SX.sym("lam0", P * E), ca.SX.sym("lam1", P * E)
        _, _, _, pts0 = unpack(y0)
        _, _, _, pts1 = unpack(y1)
        dp = pts1 - pts0
        dp_t = dp - nv @ (nv.T @ dp)
        _, fn1 = force(lam1)
        w1 = ca.SX.sym("contact1", P)
        r_interval = ca.vertcat(
            ca.vec(dp_t * ca.repmat(fn1 + w1.T, 3, 1)) / config.sigma_slip_m,
            (lam1 - lam0) / config.sigma_force_rate_bw,
        )
        interval = ca.Function("interval", [y0, y1, lam0, lam1, w1], [r_interval])
        # one interior frame: accelerations, correction's second difference, dynamics
        ya, yb, yc = ca.SX.sym("ya", ny), ca.SX.sym("yb", ny), ca.SX.sym("yc", ny)
        da, db, dc = ca.SX.sym("da", NV), ca.SX.sym("db", NV), ca.SX.sym("dc", NV)
        lamb, slack = ca.SX.sym("lamb", P * E), ca.SX.sym("slack", 6)
        dt0, dt1, origin = ca.SX.sym("dt0"), ca.SX.sym("dt1"), ca.SX.sym("origin", 3)
        (ja, ra, c_a, _), (jb, rb, c_b, pb), (jc, rc, c_c, _) = unpack(ya), unpack(yb), unpack(yc)
        o = ca.repmat(origin, 1, sk.NUM_JOINTS)
        c_a, c_b, c_c = c_a - o, c_b - o, c_c - o
        hh = 0.5 * (dt0 + dt1)
        acc = ((jc - jb) / dt1 - (jb - ja) / dt0) / hh
        cdd = ((c_c - c_b) / dt1 - (c_b - c_a) / dt0) / hh
        fb, _ = force(lamb)
        lin = (cdd @ mvec) / (M * GRAVITY) + nv - ca.sum2(fb)
        L1 = _momentum(c_b, c_c, rb, rc, dt1, mvec, inertia)
        L0 = _momentum(c_a, c_b, ra, rb, dt0, mvec, inertia)
        com = (c_b @ mvec) / M
        moment = ca.sum2(_cross(pb - ca.repmat(origin, 1, P), fb))
        ang = (L1 - L0) / hh / (M * GRAVITY) - moment - _cross(com, -nv)
        r_interior = ca.vertcat(
            ca.vec(acc) / config.sigma_accel_mps2,
            (dc - 2 * db + da) / config.sigma_correction_dd_rad,
            slack / config.sigma_residual_bw,
        )
        interior = ca.Function("interior", [ya, yb, yc, da, db, dc, lamb, slack, dt0, dt1, origin, B],
                               [r_interior, ca.vertcat(lin, ang) - slack])  # fmt: skip

        # the window: every frame's kinematics as expressions of its correction
        X_d = ca.SX.sym("delta", NV, W)
        X_l = ca.SX.sym("lambda", P * E, W)
        X_s = ca.SX.sym("slack", 6, W - 2)
        R_root = ca.SX.sym("R_root", 9, W)
        p_root = ca.SX.sym("p_root", 3, W)
        R_local = ca.SX.sym("R_local", 9 * sk.NUM_BONES, W)
        KP = ca.SX.sym("kp_ref", 3 * K, W)
        KW = ca.SX.sym("kp_w", K, W)
        CW = ca.SX.sym("contact_w", P, W)
        SO = ca.SX.sym("support", P, W)
        DT = ca.SX.sym("dt", 1, W - 1)
        O = ca.SX.sym("origin", 3)
        X_y = ca.horzcat(*[ca.vertcat(*kin(X_d[:, t], R_root[:, t], p_root[:, t], R_local[:, t], B)) for t in range(W)])
        r_all, g_dyn, g_h = [], [], []
        for t in range(W):
            rf, gh = frame(X_y[:, t], X_d[:, t], X_l[:, t], KP[:, t], KW[:, t], SO[:, t])
            r_all.append(rf)
            g_h.append(gh)
        for t in range(1, W):
            r_all.append(interval(X_y[:, t - 1], X_y[:, t], X_l[:, t - 1], X_l[:, t], CW[:, t]))
        for t in range(1, W - 1):
            rq, gd = interior(X_y[:, t - 1], X_y[:, t], X_y[:, t + 1], X_d[:, t - 1], X_d[:, t], X_d[:, t + 1],
                              X_l[:, t], X_s[:, t - 1], DT[t - 1], DT[t], O, B)  # fmt: skip
            r_all.append(rq)
            g_dyn.append(gd)
        x = ca.vertcat(ca.vec(X_d), ca.vec(X_l), ca.vec(X_s))
        p = ca.vertcat(ca.vec(R_root), ca.vec(p_root), ca.vec(R_local), ca.vec(KP), ca.vec(KW), ca.vec(CW), ca.vec(SO), ca.vec(DT), O, B)
        r = ca.vertcat(*r_all)
        g = ca.vertcat(*g_dyn, *g_h)
        opts = {
            "ipopt.print_level": 0,
            "print_time": False,
            "ipopt.sb": "yes",
            "ipopt.max_iter": config.max_iterations,
            "ipopt.tol": config.tolerance,
            "ipopt.linear_solver": "mumps",
            **config.ipopt_options,
        }
        if config.hessian == "gauss-newton":
            J = ca.jacobian(r, x)
            lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", g.numel())
            opts["hess_lag"] = ca.Function("hess_gn", [x, p, lam_f, lam_g], [ca.triu(lam_f * ca.mtimes(J.T, J))],
                                           ["x", "p", "lam:f", "lam:g"], ["triu:hess:gamma:x:x"])  # fmt: skip
        else:
            opts["ipopt.hessian_approximation"] = config.hessian
        self.solver = ca.nlpsol("physics_window", "ipopt", {"x": x, "p": p, "f": 0.5 * ca.sumsqr(r), "g": g}, opts)
        self.n_delta, self.n_lam, self.n_slack = NV * W, P * E * W, 6 * (W - 2)
        self.blocks_x = ((NV, W), (P * E, W), (6, W - 2))
        forces = ca.horzcat(*[ca.vec(G @ ca.reshape(X_l[:, t], E, P)) for t in range(W)])
        self.outputs = ca.Function("physics_outputs", [x, p], [X_y[int(ends[2]):ny, :], forces])
        log.info("physics: NLP of %d frames built in %.1f s (%d unknowns, %d constraints)",
                 W, time.perf_counter() - start, x.numel(), g.numel())  # fmt: skip

    def moved(self, x: np.ndarray, k: int) -> np.ndarray:
        """IPOPT's start from the solution ``x`` of the window ``k`` frames
        earlier: every frame-major block of the unknowns moved ``k`` frames
        on, the new frames at the last solved frame's values. (IPOPT's
        multipliers are not carried over: without its warm-start option it
        does not read them, and with it there was no gain, docs/decisions.md.)"""
        out, i = [], 0
        for width, rows in self.blocks_x:
            a = np.asarray(x).ravel()[i:i + width * rows].reshape(rows, width)
            i += width * rows
            out.append(np.vstack([a[k:], np.repeat(a[-1:], k, axis=0)]).reshape(-1))
        return np.concatenate(out)


_PROBLEMS: dict[tuple, _WindowProblem] = {}
"""The window NLPs built in this process, by window length, floor normal,
settings and the body's sparsity (:func:`window_problem`)."""


def window_problem(body: BodyModel, W: int, normal: np.ndarray, config: PhysicsConfig) -> _WindowProblem:
    """The NLP of ``W``-frame windows for ``body`` on a floor of ``normal``:
    built on the first call (about 45 s), then the same one for every body
    of the skeleton (its constants are parameters, :class:`SymbolicBody`),
    so a process smoothing many recordings builds it once."""
    _, p_sole = sole_points_local(body)
    pattern = SymbolicBody.sparsity(body, p_sole)
    key = (W, tuple(np.round(normal, 12)), repr(dataclasses.replace(config, progress=True)),
           tuple(m.tobytes() for m in pattern.values()))  # fmt: skip
    if key not in _PROBLEMS:
        _PROBLEMS[key] = _WindowProblem(body, W, normal, config)
    return _PROBLEMS[key]


def _momentum(c0, c1, r0, r1, dt, mass, inertia):
    """Angular momentum about the origin over one interval (module docstring):
    centres of mass ``c0, c1`` (3, 24) relative to the origin, rotations
    ``r0, r1`` (216,) row-major, segment masses ``mass`` (24, 1) and
    inertias ``inertia`` (24 of (3, 3))."""
    L = ca.sum2(_cross(c0, (c1 - c0) / dt) * ca.repmat(mass.T, 3, 1))
    for i in range(sk.NUM_JOINTS):
        R0 = ca.reshape(r0[9 * i:9 * i + 9], 3, 3).T
        R1 = ca.reshape(r1[9 * i:9 * i + 9], 3, 3).T
        A = R0.T @ R1
        w = ca.vertcat(A[2, 1] - A[1, 2], A[0, 2] - A[2, 0], A[1, 0] - A[0, 1]) / (2 * dt)
        L += R0 @ (inertia[i] @ w)
    return L


def _cross(a, b):
    """Column-wise cross products of (3, n) SX arrays."""
    return ca.vertcat(
        a[1, :] * b[2, :] - a[2, :] * b[1, :],
        a[2, :] * b[0, :] - a[0, :] * b[2, :],
        a[0, :] * b[1, :] - a[1, :] * b[0, :],
    )


def _cayley_np(w: np.ndarray) -> np.ndarray:
    """(..., 3, 3) Cayley rotations of (..., 3) vectors (as :func:`egograph.body.symbolic.cayley`)."""
    W = lie.skew(w)
    return np.eye(3) + (W + 0.5 * W @ W) / (1 + 0.25 * np.sum(w * w, axis=-1))[..., None, None]


def corrected_configuration(T_ref: np.ndarray, R_local_ref: np.ndarray, delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The configurations (N, 4, 4), (N, 23, 3, 3) of corrections ``delta``
    (N, 75) of a reference (module docstring of :mod:`egograph.body.symbolic`)."""
    T = T_ref.copy()
    T[:, :3, :3] = T_ref[:, :3, :3] @ _cayley_np(delta[:, 0:3])
    T[:, :3, 3] = T_ref[:, :3, 3] + delta[:, 3:6]
    R_local = R_local_ref @ _cayley_np(delta[:, 6:].reshape(-1, sk.NUM_BONES, 3))
    return T, R_local


def windows(num_frames: int, config: PhysicsConfig) -> list[tuple[int, int, int]]:
    """The windows ``(start, length, commit_end)``: each window commits its
    frames from the previous one's ``commit_end`` up to its own; the last
    ends at the recording's end."""
    W, A = config.window, config.advance
    if num_frames <= W:
        return [(0, num_frames, num_frames)]
    out, start = [], 0
    while start + W < num_frames:
        out.append((start, W, start + A + 2))
        start += A
    last = num_frames - W
    out.append((last, W, num_frames))
    return out


def apply_physics(estimate: Estimate, scene: Scene, config: PhysicsConfig = PhysicsConfig()) -> PhysicsResult:
    """The physics stage over a whole recording (module docstring): the
    kinematic ``estimate`` made dynamically consistent on ``scene``'s floor
    and boxes."""
    N = len(estimate.stamps_ns)
    if N < 3:
        raise ValueError(f"physics needs at least 3 frames, got {N}")
    if np.any(np.diff(estimate.stamps_ns) <= 0):
        raise ValueError("physics: the estimate's stamps must increase")
    if not (np.all(np.isfinite(estimate.q)) and np.all(np.isfinite(estimate.bone_lengths))):
        raise ValueError("physics: the estimate's configuration and bone lengths must be finite")
    body = BodyModel.template().with_bone_lengths(estimate.bone_lengths)
    normal, _ = scene.floor_plane()
    T_ref, R_ref = BodyModel.from_q(estimate.q)
    segs, p_sole = sole_points_local(body)
    P = len(segs)
    kin = body.forward_kinematics(T_ref, R_ref)
    p_ref = kin.points(segs, p_sole)
    support = sole_point_supports(p_ref, scene)  # (N, P): the floor or the box under each foot of the estimate
    allowed = p_ref @ normal - support <= config.contact_height_m
    slip_weight = infer_contacts_from_batch(BodyBatch(body, T_ref, R_ref), estimate.stamps_ns, scene, ContactConfig()).reshape(N, P)
    if estimate.keypoint_sigma is None:
        log.warning("physics: the estimate has no keypoint sigmas; every keypoint tracked at %.3f m", config.sigma_max_m)
        sigma = np.full((N, len(sk.KEYPOINTS)), config.sigma_max_m)
    else:
        sigma = np.nan_to_num(np.asarray(estimate.keypoint_sigma, dtype=float), nan=config.sigma_max_m)
    inv_sigma = 1.0 / np.clip(sigma, config.sigma_min_m, config.sigma_max_m)
    kp_ref = np.nan_to_num(kin.keypoints())
    dt = np.diff(estimate.stamps_ns).astype(float) * 1e-9
    mass, _, _ = segment_inertias(body.offsets, body.total_mass)
    weight = float(np.sum(mass)) * GRAVITY

    delta = np.zeros((N, NV))
    forces_bw = np.zeros((N, P, 3))
    points = np.zeros((N, P, 3))
    residual = np.full((N, 6), np.nan)
    stats = []
    plan = windows(N, config)
    problems = {W: window_problem(body, W, normal, config) for W in {W for _, W, _ in plan}}
    body_values = {W: prob.body.values(body, p_sole) for W, prob in problems.items()}
    committed = 0
    previous, previous_start = None, 0
    for start, W, commit_end in tqdm(plan, desc="physics", unit="window", disable=not config.progress):
        prob = problems[W]
        sl = slice(start, start + W)
        E = prob.E
        p = np.concatenate([
            T_ref[sl, :3, :3].reshape(-1), T_ref[sl, :3, 3].reshape(-1), R_ref[sl].reshape(-1),
            kp_ref[sl].reshape(-1), inv_sigma[sl].reshape(-1), slip_weight[sl].reshape(-1), support[sl].reshape(-1),
            dt[start:start + W - 1],
            T_ref[start, :3, 3], body_values[W],
        ])  # fmt: skip
        # bounds: frames committed already are held; forces only where allowed
        lbd, ubd = np.full((W, NV), -np.inf), np.full((W, NV), np.inf)
        held = np.arange(W) < committed - start
        lbd[held] = ubd[held] = delta[sl][held]
        ubl = np.where(np.repeat(allowed[sl], E, axis=1), np.inf, 0.0)
        lbx = np.concatenate([lbd.reshape(-1), np.zeros(W * P * E), np.full(prob.n_slack, -np.inf)])
        ubx = np.concatenate([ubd.reshape(-1), ubl.reshape(-1), np.full(prob.n_slack, np.inf)])
        gap = (dt[start:start + W - 2] > config.max_interval_s) | (dt[start + 1:start + W - 1] > config.max_interval_s)
        dyn_bound = np.where(np.repeat(gap, 6), np.inf, 0.0)
        lbg = np.concatenate([-dyn_bound, np.zeros(W * P)])
        ubg = np.concatenate([dyn_bound, np.full(W * P, np.inf)])
        # warm start: the previous window's solution moved on by the frames
        # between the windows, else no correction and a body weight shared
        # by the allowed points
        if previous is None:
            n_allowed = np.maximum(allowed[sl].sum(axis=1, keepdims=True), 1)
            lam0 = np.repeat(allowed[sl], E, axis=1) / (n_allowed * E)
            x0 = np.concatenate([np.zeros(prob.n_delta), lam0.reshape(-1), np.zeros(prob.n_slack)])
        else:
            x0 = prob.moved(previous, start - previous_start)
        t0 = time.perf_counter()
        sol = prob.solver(x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        previous, previous_start = np.asarray(sol["x"]).ravel(), start
        seconds = time.perf_counter() - t0
        st = prob.solver.stats()
        stats.append(WindowStats(start, W, int(st.get("iter_count", -1)), str(st.get("return_status", "")), seconds))
        if not st.get("success", False):
            log.warning("physics: window at frame %d: IPOPT %s after %d iterations", start, st.get("return_status"), st.get("iter_count", -1))
        x = np.asarray(sol["x"]).ravel()
        pts, frc = (np.asarray(o) for o in prob.outputs(x, p))
        take = slice(committed - start, commit_end - start)
        out = slice(committed, commit_end)
        delta[out] = x[:prob.n_delta].reshape(W, NV)[take]
        points[out] = pts.T.reshape(W, P, 3)[take]
        forces_bw[out] = frc.T.reshape(W, P, 3)[take]
        slack = np.full((W, 6), np.nan)
        slack[1:W - 1] = x[prob.n_delta + prob.n_lam:prob.n_delta + prob.n_lam + prob.n_slack].reshape(W - 2, 6)
        slack[1:W - 1][gap] = np.nan
        residual[out] = slack[take]
        committed = commit_end

    T, R_local = corrected_configuration(T_ref, R_ref, delta)
    kin = body.forward_kinematics(T, R_local)
    forces = forces_bw * weight
    q = BodyModel.to_q(T, R_local)
    com = centre_of_mass(body, kin)
    torques = inverse_dynamics(body, q, estimate.stamps_ns, forces, points, segs)[:, 6:]
    est = Estimate(
        method=PHYSICS_METHOD,
        stamps_ns=estimate.stamps_ns.copy(),
        q=q,
        keypoints=kin.keypoints(),
        bone_lengths=estimate.bone_lengths.copy(),
        imu_mountings=dict(estimate.imu_mountings),
        imu_heading_offsets=dict(estimate.imu_heading_offsets),
        imu_clock_offsets=dict(estimate.imu_clock_offsets),
        imu_clock_sigmas=dict(estimate.imu_clock_sigmas),
        dynamics=Dynamics(points, forces, com, residual * weight, torques),
    )
    return PhysicsResult(
        estimate=est,
        forces=forces,
        points=points,
        contact_allowed=allowed,
        com=com,
        root_residual=residual,
        torques=torques,
        body_weight_n=weight,
        body_height_m=body.height,
        friction=config.friction,
        windows=stats,
    )


def centre_of_mass(body: BodyModel, kin) -> np.ndarray:
    """(N, 3) the body's centre of mass [m] in the world (de Leva segments)."""
    mass, com, _ = segment_inertias(body.offsets, body.total_mass)
    c = kin.p_world_joint + np.einsum("nsij,sj->nsi", kin.R_world_seg, com)
    return np.einsum("nsi,s->ni", c, mass) / np.sum(mass)


def inverse_dynamics(
    body: BodyModel, q: np.ndarray, stamps_ns: np.ndarray, forces: np.ndarray, points: np.ndarray, segments: np.ndarray
) -> np.ndarray:
    """(N, 75) generalised forces by Pinocchio's RNEA with the contact
    ``forces`` (N, P, 3) [N] at ``points`` (N, P, 3) [m] on ``segments``
    (P,), velocities and accelerations by central differences of ``q``
    (one-sided at the ends). Pinocchio's layout: the root's residual wrench
    (force then moment [N, N m], in the pelvis frame; zero for a body the
    forces fully explain), then each joint's torque [N m] in its child
    segment's frame (spherical joints)."""
    model, data = body.pin_model, body.pin_data
    t = (stamps_ns - stamps_ns[0]).astype(float) * 1e-9
    N = len(q)
    v = np.zeros((N, model.nv))
    for i in range(N - 1):
        v[i] = pin.difference(model, q[i], q[i + 1]) / (t[i + 1] - t[i])
    v[-1] = v[-2]
    a = np.zeros_like(v)
    a[1:-1] = (v[1:-1] - v[:-2]) / ((t[2:] - t[:-2]) / 2)[:, None]
    vm = v.copy()
    vm[1:] = 0.5 * (v[1:] + v[:-1])  # velocity at the frame, not the interval after it
    tau = np.zeros((N, model.nv))
    joint_ids = [model.getJointId(name) for name in sk.JOINTS]
    for i in range(N):
        pin.forwardKinematics(model, data, q[i])
        fext = [pin.Force.Zero() for _ in range(model.njoints)]
        for k, s in enumerate(segments):
            jid = joint_ids[s]
            M = data.oMi[jid]
            f_local = M.rotation.T @ forces[i, k]
            r_local = M.rotation.T @ (points[i, k] - M.translation)
            fext[jid] += pin.Force(f_local, np.cross(r_local, f_local))
        tau[i] = pin.rnea(model, data, q[i], vm[i], a[i], fext)
    return tau
