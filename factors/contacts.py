"""Foot-floor contact: the soles stay above the floor, and a foot in contact
stands still on it. Contact is not measured; it is inferred from the current
estimate and re-evaluated between solver iterations; where asked (the
streaming estimator), an IMU near the foot tells whether the foot stands
still (:mod:`egograph.solvers.contact_inference`).

::

    floor_clearance (one frame)
        frame0 (t) --FK--> 8 sole points p_world_sole --> height h = n . p - offset
                                                     residual (8): max(0, -h) / sigma_clearance

    contact (one frame pair, both feet; each sole point scaled by sqrt(w_point))
        frame0 (t-1) --FK--> p_world_sole(t-1) --+
                                                 +--> (p(t) - p(t-1)) / dt / sigma_velocity   (24)
        frame1 (t)   --FK--> p_world_sole(t)   --+--> soft-lowest height(t) / sigma_height    (2, scaled by sqrt(max w_point))
        lengths: both frames

    iteratively re-weighted contact (the solver's loop)
        estimate --sole_heights_and_speeds--> (T, 2, 4) heights, speeds --+
        shank / foot IMUs --peak |a| since the previous frame--> (T, 2) ---+--infer_contacts-->
            w (T, 2, 4) in [0, 1] --> contact factors of the next solve

The floor is the scene's ground plane ``normal . p = offset`` [m] (normalised
here, so any positive multiple of the normal works); a foot over one of
the scene's boxes stands on its top face instead (:meth:`Scene.sole_support_offsets`:
the support under each foot at the current estimate). Both are raised by
``floor_margin_m`` for these factors: heights ``h`` below are above that
raised support. The sole points are the
four of :func:`egograph.body.geometry.foot_geometry` per foot, left then
right, each foot in :data:`~egograph.body.geometry.SOLE_POINT_NAMES` order
(heel, medial ball, lateral ball, toe).

Choices:

* The contact height term constrains the *soft-lowest* sole point of the
  foot, ``h_c = sum_i s_i h_i`` with ``s = softmax(-h / tau)``: the
  softmax-weighted mean height. It equals the common height of a flat foot
  (so a foot flat on the floor costs nothing), tends to the lowest point's
  height when the others are more than a few ``tau`` higher (heel strike,
  toe-off, tiptoe: the foot touches but is not forced flat), and is smooth,
  unlike a hard minimum or a "points below a margin" selection, whose
  discontinuities would upset Gauss-Newton. Floor clearance keeps every
  point from sinking in, so together they place the lowest point on the floor.
* The margin (``floor_margin_m``, 2 mm): both terms are soft, so at their
  balance a foot in contact sits a little below the plane they aim at;
  aimed at the scene's floor itself, most standing frames ended a fraction
  of a millimetre under it. Aimed 2 mm above, the soles stand on the floor
  (the margin is the sole height error it costs). The offline smoother's
  last iterations stiffen the clearance to 2 mm and lower the margin to 1
  mm once the estimate has converged (:func:`egograph.solvers.batch.with_floor_stage`).
* The velocity term asks each sole point in contact (3D) to stand still
  over the interval, each with its own weight: a flat foot has all four
  points planted, a rolling foot (heel-off, toe pivot) only those on the
  floor. One weight per foot would ask a rolling foot's rising heel to stand
  still (measured on the procedural walk at its truth: contact cost 2604
  with one weight per foot).
* The IMU's stillness (``still_acceleration_mps2``; the streaming
  estimator's setting, off offline): a streaming estimate knows a foot's
  speed only from its prediction and two Gauss-Newton steps, and where no
  camera sees the leg that speed is the prediction's. An IMU on the shank or
  foot measures its point's acceleration (``|R_meas f + g|``, heading-free),
  near zero while the foot stands and large while it swings: the
  zero-velocity detection of foot-mounted inertial navigation. Where such
  an IMU measured the interval, its stillness takes the place of the
  estimate's sole speed; the height still decides.
* Weights come from the caller, one per sole point per frame pair, and
  scale the residuals by ``sqrt(w)`` so that each point's cost is ``w``
  times its (robust) cost; a foot's height term takes the largest weight of
  its points. They are not hand weights but the contact probability of the
  current estimate (iteratively re-weighted least squares).
* The foot geometry (sole points in the foot frames) is the body's own,
  :func:`~egograph.body.geometry.foot_geometry` of the batch's body (its
  current bone lengths; a ``sole`` argument overrides it): the feet the
  benchmark scores and the viewer draws, so the soles these factors put on
  the floor are the soles that are measured. It follows the lengths from one
  linearisation to the next, but its own dependence on them is left out of
  the length Jacobian (:meth:`BodyBatch.points` holds a point's segment
  offset fixed): the feet scale with the summed bone lengths (0.08 m of
  ankle height per 4.45 m), so a 1 cm change of any bone moves the soles
  0.2 mm in their foot frame, a Gauss-Newton approximation whose cost the
  solver checks.
  The nonlinear factors (:func:`make_contact_factor`) hold the feet of the
  body they are built with.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from egograph.body.geometry import SOLE_POINT_NAMES, foot_geometry
from egograph.body.model import NV, BodyModel
from egograph.factors.core import BodyBatch, Linearization, custom_factor, robust_whitening, row_groups
from egograph.recording import Scene

NUM_FEET = 2
"""Left, right."""

POINTS_PER_FOOT = len(SOLE_POINT_NAMES)
NUM_SOLE_POINTS = NUM_FEET * POINTS_PER_FOOT

CLEARANCE_DIM = NUM_SOLE_POINTS
"""Rows of a floor clearance factor: one per sole point."""

CONTACT_DIM = NUM_SOLE_POINTS * 3 + NUM_FEET
"""Rows of a contact factor: sole velocities (left 4 points x xyz, then
right), then the left and right contact heights."""


@dataclass(frozen=True)
class ContactConfig:
    """Noise of the contact families and the soft contact decision.

    Attributes:
        sigma_clearance_m: floor penetration tolerated per sole point [m].
        sigma_velocity_mps: sole point velocity of a foot in contact [m/s] per
            axis (0.075-0.1 measured better on the tuning clips but not on the
            test split, whose sole height in contact rose past its target;
            docs/decisions.md "The contact velocity's sigma").
        sigma_height_m: contact height of a foot in contact [m].
        height_softmin_m: temperature ``tau`` of the soft-lowest sole height [m].
        floor_margin_m: height [m] above the scene's floor of the plane that
            the clearance and contact height terms aim at (module docstring).
        kernel: robust kernel of the contact terms ("huber", "cauchy" or None);
            per sole point velocity and per foot height.
        kernel_threshold: kernel width [sigmas].
        contact_height_m: sole point height at which the point is half in contact [m].
        contact_height_width_m: width (logistic scale) of that decision [m].
        contact_speed_mps: horizontal sole point speed at which the point is
            half in contact [m/s].
        contact_speed_width_mps: width (logistic scale) of that decision [m/s].
        still_acceleration_mps2: peak acceleration [m/s^2] of a foot's IMU
            over a frame interval at which the foot is half still
            (:func:`~egograph.solvers.contact_inference.foot_stillness`); None: the estimate's speeds alone.
            Measured on the 21 benchmark clips (ankle IMUs 0.9 down the
            shank, seed 0, against the truth's contact labels): in contact
            median 0.45, 90th percentile 3.8 m/s^2 (heel strike, toe-off,
            the reported orientation's tilt leaking gravity); swinging 10th
            percentile 5.1, median 11.8; below 3 m/s^2: 87 % of contact
            frames, 2 % of the others. On the real gaittoolbox trial (Xsens shank IMUs,
            Vicon contact flags): in contact median 0.5, 90th percentile
            1.0 m/s^2, all below 3. Streaming (causal, 1 s lag, the
            simulated clips, prediction turned with the IMUs): MPJPE 6.24
            cm and foot skate 18.5 mm/frame with the estimate's speeds,
            6.16 and 11.6 with the IMU's stillness. Offline the estimate's
            own sole speeds decide well: the stillness (multiplying their
            weights) took the MPJPE from 2.84 to 2.81 cm but the foot skate
            from 1.9 to 2.9 mm/frame (running and pivoting on the toes
            accelerate the ankle while a sole point stands).
        still_acceleration_width_mps2: width (logistic scale) of that decision [m/s^2].
    """

    sigma_clearance_m: float = 0.01
    sigma_velocity_mps: float = 0.05
    sigma_height_m: float = 0.02
    height_softmin_m: float = 0.005
    floor_margin_m: float = 0.002
    kernel: str | None = None
    kernel_threshold: float = 3.0
    contact_height_m: float = 0.03
    contact_height_width_m: float = 0.005
    contact_speed_mps: float = 0.2
    contact_speed_width_mps: float = 0.04
    still_acceleration_mps2: float | None = None
    still_acceleration_width_mps2: float = 0.5

    def __post_init__(self) -> None:
        if self.still_acceleration_mps2 is not None and not (
            self.still_acceleration_mps2 > 0 and self.still_acceleration_width_mps2 > 0
        ):
            raise ValueError("ContactConfig: still_acceleration_mps2 and its width must be > 0 (or None: no IMU)")


# --------------------------------------------------------------------------
# geometry
# --------------------------------------------------------------------------


def sole_points_local(body: BodyModel) -> tuple[np.ndarray, np.ndarray]:
    """The 8 sole points of ``body``: their segments (8,) (the foot
    segments) and positions ``p_seg_sole`` (8, 3) [m] in those segments'
    frames; left foot then right, each in :data:`SOLE_POINT_NAMES` order."""
    feet = foot_geometry(body)
    segments = np.repeat([f.segment for f in feet], POINTS_PER_FOOT)
    return segments, np.concatenate([f.sole_points for f in feet])


def sole_heights(p_world_sole: np.ndarray, n_world_ground: np.ndarray, ground_offset_m: float | np.ndarray) -> np.ndarray:
    """(...) signed height [m] of world points (..., 3) above the plane
    ``n . p = offset`` (``offset`` a number or an array broadcast against the points)."""
    return p_world_sole @ n_world_ground - ground_offset_m


def soft_lowest(h: np.ndarray, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """Softmax-weighted mean of heights ``h`` (..., P) [m], favouring the
    lowest (temperature ``tau`` [m]), and its gradient (..., P) w.r.t. ``h``.

    ``h_c = sum_i s_i h_i`` with ``s = softmax(-h / tau)``;
    ``d h_c / d h_k = s_k (1 - (h_k - h_c) / tau)``.
    """
    z = -(h - h.min(axis=-1, keepdims=True)) / tau
    s = np.exp(z)
    s /= s.sum(axis=-1, keepdims=True)
    hc = np.sum(s * h, axis=-1)
    return hc, s * (1.0 - (h - hc[..., None]) / tau)


# --------------------------------------------------------------------------
# raw residuals
# --------------------------------------------------------------------------


def floor_clearance_residual(p_world_sole: np.ndarray, n_world_ground: np.ndarray, ground_offset_m: float | np.ndarray) -> np.ndarray:
    """(N, P) penetration depth [m] of sole points (N, P, 3): ``max(0, offset - n . p)``."""
    return np.maximum(0.0, -sole_heights(p_world_sole, n_world_ground, ground_offset_m))


def contact_residual(
    p_world_sole_prev: np.ndarray,
    p_world_sole: np.ndarray,
    dt_s: np.ndarray,
    n_world_ground: np.ndarray,
    ground_offset_m: float | np.ndarray,
    height_softmin_m: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Raw contact residual of N frame pairs.

    Args:
        p_world_sole_prev, p_world_sole: (N, 2, P, 3) sole points [m] at
            t-1 and t, per foot.
        dt_s: (N,) interval [s].

    Returns:
        v_world_sole: (N, 2, P, 3) sole point velocities [m/s];
        h_contact: (N, 2) soft-lowest sole height [m] of each foot at t.
    """
    v = (p_world_sole - p_world_sole_prev) / np.asarray(dt_s, dtype=float)[:, None, None, None]
    h, _ = soft_lowest(sole_heights(p_world_sole, n_world_ground, ground_offset_m), height_softmin_m)
    return v, h


# --------------------------------------------------------------------------
# linearisations
# --------------------------------------------------------------------------


def sole_point_supports(p_world_sole: np.ndarray, scene: Scene) -> np.ndarray:
    """(..., 8) support offsets [m] of the sole points (..., 8, 3), left foot
    then right: each foot's points on the surface under that foot
    (:meth:`Scene.sole_support_offsets`)."""
    p = np.asarray(p_world_sole, dtype=float)
    lead = p.shape[:-2]
    return scene.sole_support_offsets(p.reshape(lead + (NUM_FEET, POINTS_PER_FOOT, 3))).reshape(lead + (NUM_SOLE_POINTS,))


def _sole(batch: BodyBatch, sole: tuple[np.ndarray, np.ndarray] | None) -> tuple[np.ndarray, np.ndarray]:
    return sole_points_local(batch.body) if sole is None else sole


def linearize_floor_clearance(
    batch: BodyBatch,
    frames: np.ndarray,
    scene: Scene,
    config: ContactConfig,
    sole: tuple[np.ndarray, np.ndarray] | None = None,
) -> Linearization:
    """Floor clearance of N frames (``batch``, frame indices ``frames`` (N,)).

    ``sole``: the sole points (:func:`sole_points_local`), held fixed;
    default those of ``batch.body`` (its current lengths). The hinge's Jacobian is zero above the
    floor (one-sided; at ``h = 0`` exactly, the inactive side is taken).
    """
    segments, p_seg = _sole(batch, sole)
    p, Jp, JL = batch.points(segments, p_seg)
    n, _ = scene.floor_plane()
    raw = floor_clearance_residual(p, n, sole_point_supports(p, scene) + config.floor_margin_m)
    below = (raw > 0.0)[..., None] / config.sigma_clearance_m
    J_cfg = -np.einsum("i,npid->npd", n, Jp) * below
    J_len = -np.einsum("i,npid->npd", n, JL) * below
    return Linearization.dense(
        "floor_clearance",
        np.asarray(frames)[:, None],
        raw / config.sigma_clearance_m,
        {"frame0": J_cfg, "lengths": J_len},
        groups=row_groups(NUM_SOLE_POINTS, POINTS_PER_FOOT),  # one foot each: its leg's columns
        raw=raw,
    )


def linearize_contact(
    batch: BodyBatch,
    rows: np.ndarray,
    frames: np.ndarray,
    dt_s: np.ndarray,
    weights: np.ndarray,
    scene: Scene,
    config: ContactConfig,
    sole: tuple[np.ndarray, np.ndarray] | None = None,
) -> Linearization:
    """Contact factors of N frame pairs.

    Args:
        batch: the configurations of the items' distinct frames, so that
            each frame's sole points and their Jacobians are computed once
            (shared with the floor clearance of the same frames).
        rows: (N, 2) the rows of ``batch`` holding frames t-1 (role frame0)
            and t (frame1).
        frames: (N, 2) frame indices (t-1, t).
        dt_s: (N,) intervals [s], from the stamps.
        weights: (N, 2, 4) contact weight of each sole point in [0, 1]
            ((N, 2): one per foot, for all its points).
        sole: the sole points (:func:`sole_points_local`), held fixed;
            default those of ``batch.body`` (its current lengths).

    Residual rows (:data:`CONTACT_DIM`): 24 sole velocity components
    (left 4 points x xyz, then right), then the 2 contact heights, each
    whitened, robustified and scaled by ``sqrt(w)`` of its point (heights:
    of the foot's largest). ``raw``
    (N, 26) holds the same rows in [m/s] and [m], unweighted.
    """
    dt_s = np.asarray(dt_s, dtype=float)
    weights = np.asarray(weights, dtype=float)
    rows = np.asarray(rows, dtype=np.int64)
    n_items = rows.shape[0]
    if rows.shape != (n_items, 2):
        raise ValueError(f"rows must be (N, 2), got {rows.shape}")
    if dt_s.shape != (n_items,) or not np.all(dt_s > 0):
        raise ValueError(f"dt_s must be ({n_items},) positive seconds, got {dt_s}")
    if weights.shape == (n_items, NUM_FEET):
        weights = np.repeat(weights[..., None], POINTS_PER_FOOT, axis=-1)
    if weights.shape != (n_items, NUM_FEET, POINTS_PER_FOOT) or not np.all((weights >= 0) & (weights <= 1)):
        raise ValueError(f"weights must be ({n_items}, 2, {POINTS_PER_FOOT}) in [0, 1], got {weights}")
    segments, p_seg = _sole(batch, sole)
    p, J, L = batch.points(segments, p_seg)
    n, _ = scene.floor_plane()
    shape = (n_items, NUM_FEET, POINTS_PER_FOOT)
    p1 = p[rows[:, 1]]
    offset = (sole_point_supports(p1, scene) + config.floor_margin_m).reshape(shape)
    v, h = contact_residual(p[rows[:, 0]].reshape(shape + (3,)), p1.reshape(shape + (3,)), dt_s, n, offset, config.height_softmin_m)
    # velocity: (N, 8, 3) measurements of dimension 3; height: (N, 2, 1), at t only
    r_v, M_v = robust_whitening(v.reshape(n_items, NUM_SOLE_POINTS, 3) / config.sigma_velocity_mps, config.kernel, config.kernel_threshold)
    r_h, M_h = robust_whitening((h / config.sigma_height_m)[..., None], config.kernel, config.kernel_threshold)
    _, grad = soft_lowest(sole_heights(p1.reshape(shape + (3,)), n, offset), config.height_softmin_m)

    sw_point = np.sqrt(weights).reshape(n_items, NUM_SOLE_POINTS)
    sw_foot = np.sqrt(foot_contact_weights(weights))
    scale = np.concatenate([np.repeat(sw_point, 3, axis=1), sw_foot], axis=1)
    residual = np.concatenate([r_v, r_h], axis=1) * scale
    jac = {role: np.empty((n_items, CONTACT_DIM, dim)) for role, dim in (("frame0", NV), ("frame1", NV), ("lengths", L.shape[-1]))}
    _contact_jacobians(
        np.ascontiguousarray(J), np.ascontiguousarray(L), rows, 1.0 / (dt_s * config.sigma_velocity_mps),
        np.ascontiguousarray(M_v), grad.reshape(n_items, NUM_SOLE_POINTS), np.asarray(n, dtype=float),
        M_h[:, :, 0, 0] / config.sigma_height_m, scale, jac["frame0"], jac["frame1"], jac["lengths"],
    )  # fmt: skip
    raw = np.concatenate([v.reshape(n_items, -1), h], axis=1)
    return Linearization.dense(
        "contact", np.asarray(frames), residual, jac, groups=CONTACT_GROUPS, raw=raw, meta={"weights": weights}
    )


@njit(cache=True)
def _contact_jacobians(J, L, rows, inv_v, M_v, grad, n, inv_h, scale, out0, out1, out_len):
    """The contact rows' Jacobians into ``out0, out1`` (N, 26, 75) and
    ``out_len`` (N, 26, 23): sole point i's velocity rows ``scale M_v (J_i(t)
    - J_i(t-1)) inv_v`` (lengths: ``L``), each foot's height row ``scale
    inv_h sum_i grad_i n' J_i(t)`` over its points; ``J, L`` (F, 8, 3, .)
    the sole points' Jacobians of the batch's frames, ``rows`` (N, 2) the
    rows of t-1 and t."""
    N, P = rows.shape[0], J.shape[1]
    nv, nl = J.shape[3], L.shape[3]
    for i in range(N):
        a, b = rows[i, 0], rows[i, 1]
        for pt in range(P):
            for k in range(3):
                row = 3 * pt + k
                s = scale[i, row] * inv_v[i]
                m0, m1, m2 = M_v[i, pt, k, 0], M_v[i, pt, k, 1], M_v[i, pt, k, 2]
                for c in range(nv):
                    out0[i, row, c] = -s * (m0 * J[a, pt, 0, c] + m1 * J[a, pt, 1, c] + m2 * J[a, pt, 2, c])
                    out1[i, row, c] = s * (m0 * J[b, pt, 0, c] + m1 * J[b, pt, 1, c] + m2 * J[b, pt, 2, c])
                for c in range(nl):
                    out_len[i, row, c] = s * (m0 * (L[b, pt, 0, c] - L[a, pt, 0, c]) + m1 * (L[b, pt, 1, c] - L[a, pt, 1, c])
                                              + m2 * (L[b, pt, 2, c] - L[a, pt, 2, c]))  # fmt: skip
        per_foot = P // 2
        for foot in range(2):
            row = 3 * P + foot
            s = scale[i, row] * inv_h[i, foot]
            for c in range(nv):
                acc = 0.0
                for q in range(per_foot):
                    pt = foot * per_foot + q
                    acc += grad[i, pt] * (n[0] * J[b, pt, 0, c] + n[1] * J[b, pt, 1, c] + n[2] * J[b, pt, 2, c])
                out0[i, row, c] = 0.0
                out1[i, row, c] = s * acc
            for c in range(nl):
                acc = 0.0
                for q in range(per_foot):
                    pt = foot * per_foot + q
                    acc += grad[i, pt] * (n[0] * L[b, pt, 0, c] + n[1] * L[b, pt, 1, c] + n[2] * L[b, pt, 2, c])
                out_len[i, row, c] = s * acc


CONTACT_GROUPS = np.array(
    [[*range(3 * POINTS_PER_FOOT * foot, 3 * POINTS_PER_FOOT * (foot + 1)), 3 * NUM_SOLE_POINTS + foot] for foot in range(NUM_FEET)]
)
"""Rows of a contact item by foot (its points' velocities, then its height): one leg's columns each."""


def foot_contact_weights(point_weights: np.ndarray) -> np.ndarray:
    """(..., 2) contact weight of each foot: the largest of its sole points' (..., 2, P)."""
    return np.max(np.asarray(point_weights, dtype=float), axis=-1)


# --------------------------------------------------------------------------
# nonlinear factors
# --------------------------------------------------------------------------


def make_floor_clearance_factor(t: int, body: BodyModel, scene: Scene, config: ContactConfig):
    """Nonlinear floor clearance factor of frame ``t`` (keys: frame t, bone
    lengths), with the sole points of ``body`` held fixed."""
    sole = sole_points_local(body)

    def one(batches, lengths, calib):
        return linearize_floor_clearance(batches["frame0"], np.array([t]), scene, config, sole)

    return custom_factor(one, body, (t,), CLEARANCE_DIM, uses_lengths=True)


def make_contact_factor(
    t_prev: int, t: int, dt: float, weights: np.ndarray, body: BodyModel, scene: Scene, config: ContactConfig
):
    """Nonlinear contact factor of frame pair (``t_prev``, ``t``) (keys: both
    frames, bone lengths): interval ``dt`` [s] from the stamps, ``weights``
    (2, 4) the sole points' contact weights in [0, 1] ((2,): one per foot),
    the sole points of ``body`` held fixed."""
    sole = sole_points_local(body)
    fr = np.array([[t_prev, t]])
    dt_s = np.array([float(dt)])
    w = np.asarray(weights, dtype=float)
    if w.shape not in ((NUM_FEET,), (NUM_FEET, POINTS_PER_FOOT)) or not np.all((w >= 0) & (w <= 1)) or not dt > 0:
        raise ValueError(f"need weights (2,) or (2, {POINTS_PER_FOOT}) in [0, 1] and dt > 0 [s], got {w} and {dt}")
    w = w[None]

    def one(batches, lengths, calib):
        two = BodyBatch.concatenate([batches["frame0"], batches["frame1"]])
        return linearize_contact(two, np.array([[0, 1]]), fr, dt_s, w, scene, config, sole)

    return custom_factor(one, body, (t_prev, t), CONTACT_DIM, uses_lengths=True)
