"""The ``filtered`` baseline: the ``triangulate`` keypoints through the
ad-hoc filters of the dissertation's chapter 4, then inverse kinematics.

::

    triangulated z_t (T, 15, 3), covariance R_t --constant-velocity Kalman filter per keypoint--> p_t
        --exponential smoothing (alpha 0.75)--> s_t --fill before the first estimate--> per-frame IK --> Estimate

Steps (all causal: frame t uses frames <= t only, except the IK's height
from the headset, as in ``triangulate``):

1. **Measurements** are the keypoints :func:`.triangulate.triangulate_points`
   measured in each frame (not its fill-ins), with its covariance: the
   detector spec per view scaled by the detection confidence (information
   ``c * Lambda``), fused over the views. Confidence therefore sets the
   measurement noise.
2. **Kalman filter**, one per keypoint, state ``[p (3) [m], v (3) [m/s]]``
   in the world, white-noise-acceleration constant-velocity model with
   acceleration spectral density ``q`` [m^2/s^3] per axis over the actual
   interval ``dt`` between frames::

       F = [[I, dt I], [0, I]]    Q = q [[dt^3/3 I, dt^2/2 I], [dt^2/2 I, dt I]]

   A frame without a measurement of the keypoint is a prediction only. A
   measurement whose innovation fails the chi-square gate
   ``y^T (P_pp + R)^-1 y > gate_chi2`` (3 dof) is not used (outliers, false
   detections). A track starts at a measurement with the headset's current
   velocity (the body's translation; backward difference of the headset
   positions, causal) +- ``sigma_v0_m_s``: started at rest, tracks of a
   running body failed the gate from their second frame. A track is deleted
   (track management, not a filter step) when it has coasted
   ``max_coast_s`` without a used measurement, or after ``reacquire_frames``
   rejected measurements in a row; it restarts at the next measurement.
   Constant-velocity extrapolation over a long occlusion (an arm raised out
   of view for a second) runs metres away: on the
   procedural clip a wrist coasting 1 s ended 3.7 m off and the returning
   detections then failed the gate.
3. **Exponential smoothing** of the filtered positions,
   ``s_t = alpha p_t + (1 - alpha) s_{t-1}`` with alpha = 0.75, starting
   (again) at a track's first filtered position. It runs relative to the
   head (default): no lag from the body's translation, but the headset's
   noise passes through unsmoothed. ``smoothing_frame="world"`` smooths in
   the world instead, where it also smooths the headset's noise, which
   every keypoint carries, but lags by ``(1 - alpha) / alpha`` frames
   (1 frame at alpha 0.5: 4 cm at walking speed). The head frame was
   chosen on the benchmark's tuning clips (lower MPJPE for ``filtered``,
   ``kmeans-calib`` and ``pd-physics``; ``docs/decisions.md``).
4. **Fill and IK.** Where a keypoint has no track (before its first
   measurement, after a deletion) it keeps its last smoothed position held
   in the head frame, or before that the first one (``triangulate``'s rule
   for a keypoint missing in both views); the IK is ``triangulate``'s.

Noise values (physical units; ``q`` and ``alpha`` chosen on the tuning
clips, the lowest MPJPE of a 4 x 3 grid, ``docs/decisions.md`` "The
baselines' configuration"):

* ``q = 4.0 m^2/s^3``: in a white-noise-acceleration model the velocity
  changes by ``sqrt(q dt)`` per step, 0.37 m/s at 30 Hz, i.e. about
  11 m/s^2 of unmodelled acceleration: a wrist's or ankle's in brisk
  walking and gestures (a punch or kick exceeds it for a few frames and is
  tracked with lag).
* ``alpha = 0.75``: the exponential smoothing's weight of the newest
  filtered position (a third of a frame's lag).
* ``sigma_v0_m_s = 1.0``: a limb point's speed relative to the body at walking pace.
* ``gate_chi2 = 16.27``: the 99.9 % quantile with 3 dof.
* ``max_coast_s = 0.07``: bridges the short dropouts of a flickering
  detector (up to 2 frames at 30 Hz); a longer gap is an occlusion, over
  which a limb's velocity turns (arm swing and gait cycles last about 1 s),
  so extrapolating overshoots and holding is better. Chosen on the tuning
  clips with ``sigma_v0_m_s``, ``gate_chi2`` and ``reacquire_frames``
  (``docs/decisions.md``).
* ``reacquire_frames = 10`` (1/3 s at 30 Hz): longer than an isolated run
  of outliers, short enough that a track lost in a fast motion recovers.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from egograph import lie
from egograph.body.model import BodyModel
from egograph.eval.baselines import _common
from egograph.eval.baselines.triangulate import (
    CHI2_3DOF_999,
    TriangulateConfig,
    Triangulation,
    fill_from_previous,
    triangulate_points,
)
from egograph.io.retarget import FitResult
from egograph.recording import Estimate, Recording
from egograph.solvers.problem import Problem

log = logging.getLogger(__name__)

METHOD = "filtered"

SMOOTHING_FRAMES = ("world", "head")


@dataclass(frozen=True)
class FilteredConfig:
    """Attributes:
    triangulate: the per-frame keypoints and the IK (:class:`TriangulateConfig`).
    accel_psd_m2_s3: acceleration spectral density q [m^2/s^3] per axis (module docstring).
    sigma_v0_m_s: initial velocity uncertainty of a track [m/s].
    gate_chi2: innovation gate (3 dof).
    max_coast_s: a track coasting longer than this without a used measurement is deleted [s].
    reacquire_frames: rejected measurements in a row after which a track restarts.
    alpha: exponential smoothing weight of the newest filtered position.
    smoothing_frame: "head" (default) or "world": the frame in which the
        exponential smoothing runs (module docstring, step 3).
    """

    triangulate: TriangulateConfig = TriangulateConfig()
    accel_psd_m2_s3: float = 4.0
    sigma_v0_m_s: float = 1.0
    gate_chi2: float = CHI2_3DOF_999
    max_coast_s: float = 0.07
    reacquire_frames: int = 10
    alpha: float = 0.75
    smoothing_frame: str = "head"

    def __post_init__(self) -> None:
        if not (self.accel_psd_m2_s3 > 0 and self.sigma_v0_m_s > 0 and self.gate_chi2 > 0):
            raise ValueError("FilteredConfig: accel_psd_m2_s3, sigma_v0_m_s and gate_chi2 must be > 0")
        if not self.max_coast_s > 0:
            raise ValueError("FilteredConfig: max_coast_s must be > 0")
        if self.reacquire_frames < 1:
            raise ValueError("FilteredConfig: reacquire_frames must be >= 1")
        if self.smoothing_frame not in SMOOTHING_FRAMES:
            raise ValueError(
                f"FilteredConfig: smoothing_frame must be one of {SMOOTHING_FRAMES}, got {self.smoothing_frame!r}"
            )
        if not 0.0 < self.alpha <= 1.0:
            raise ValueError(f"FilteredConfig: alpha must be in (0, 1], got {self.alpha}")


@dataclass(frozen=True)
class KalmanTracks:
    """Output of :func:`kalman_filter`.

    Attributes:
        p_world: (T, K, 3) filtered positions [m] (posterior, or prediction
            where no measurement was used); NaN before a track's first measurement.
        v_world: (T, K, 3) filtered velocities [m/s]; NaN likewise.
        cov_p: (T, K, 3, 3) position covariance [m^2]; NaN likewise.
        used: (T, K) bool, the frame's measurement was used (passed the gate).
    """

    p_world: np.ndarray
    v_world: np.ndarray
    cov_p: np.ndarray
    used: np.ndarray


def kalman_filter(
    stamps_ns: np.ndarray,
    z: np.ndarray,
    R: np.ndarray,
    measured: np.ndarray,
    config: FilteredConfig = FilteredConfig(),
    v_start: np.ndarray | None = None,
) -> KalmanTracks:
    """Constant-velocity Kalman filters of K points (step 2 of the module docstring).

    Args:
        stamps_ns: (T,) int64 frame stamps [ns], strictly increasing.
        z: (T, K, 3) measured positions [m]; R: (T, K, 3, 3) their covariance [m^2].
        measured: (T, K) bool, which measurements exist.
        v_start: (T, 3) velocity [m/s] a track starting at frame t starts
            with (default 0), uncertain by ``config.sigma_v0_m_s`` per axis.
    """
    n, K = measured.shape
    dt_all = np.diff(np.asarray(stamps_ns, dtype=np.int64)).astype(float) * 1e-9
    if np.any(dt_all <= 0):
        raise ValueError("kalman_filter: stamps must be strictly increasing")
    q, I3 = config.accel_psd_m2_s3, np.eye(3)
    x = np.zeros((K, 6))
    P = np.tile(np.eye(6), (K, 1, 1))
    live = np.zeros(K, dtype=bool)
    rejected = np.zeros(K, dtype=int)
    coast_s = np.zeros(K)
    out_p = np.full((n, K, 3), np.nan)
    out_v = np.full((n, K, 3), np.nan)
    out_P = np.full((n, K, 3, 3), np.nan)
    used = np.zeros((n, K), dtype=bool)
    lost = gated = deleted = 0
    for t in range(n):
        if t > 0:
            dt = dt_all[t - 1]
            F = np.block([[I3, dt * I3], [np.zeros((3, 3)), I3]])
            Q = q * np.block([[dt**3 / 3 * I3, dt**2 / 2 * I3], [dt**2 / 2 * I3, dt * I3]])
            x = x @ F.T
            P = F @ P @ F.T + Q
            coast_s += dt
            stale = live & (coast_s > config.max_coast_s + 1e-9)
            live &= ~stale
            deleted += int(stale.sum())
        m = measured[t]
        start = m & ~live
        if start.any():
            x[start, :3] = z[t, start]
            x[start, 3:] = 0.0 if v_start is None else v_start[t]
            P[start] = 0.0
            P[start, :3, :3] = R[t, start]
            P[start, 3:, 3:] = config.sigma_v0_m_s**2 * I3
            live |= start
            rejected[start] = 0
            coast_s[start] = 0.0
            used[t, start] = True
        upd = m & live & ~start
        if upd.any():
            y = z[t, upd] - x[upd, :3]
            S = P[upd, :3, :3] + R[t, upd]
            Sinv_y = np.linalg.solve(S, y[..., None])[..., 0]
            ok = np.einsum("ki,ki->k", y, Sinv_y) <= config.gate_chi2
            idx = np.flatnonzero(upd)
            good, bad = idx[ok], idx[~ok]
            if len(good):
                PHt = P[good, :, :3]  # (G, 6, 3) = P H^T with H = [I 0]
                gain = np.swapaxes(np.linalg.solve(S[ok], np.swapaxes(PHt, 1, 2)), 1, 2)  # P H^T S^-1
                x[good] += np.einsum("gij,gj->gi", gain, y[ok])
                P[good] = P[good] - gain @ P[good, :3, :]
                P[good] = 0.5 * (P[good] + np.swapaxes(P[good], 1, 2))
                rejected[good] = 0
                coast_s[good] = 0.0
                used[t, good] = True
            if len(bad):
                gated += len(bad)
                rejected[bad] += 1
                drop = bad[rejected[bad] >= config.reacquire_frames]
                live[drop] = False  # restarts at the next measurement
                lost += len(drop)
        out_p[t, live] = x[live, :3]
        out_v[t, live] = x[live, 3:]
        out_P[t, live] = P[live, :3, :3]
    log.info(
        "Kalman filter: %d of %d measurements used, %d gated out; tracks deleted: %d after coasting, "
        "%d after repeated rejections",
        int(used.sum()), int(measured.sum()), gated, deleted, lost,
    )
    return KalmanTracks(out_p, out_v, out_P, used)


def _to_head(problem: Problem, p_world: np.ndarray) -> np.ndarray:
    """(T, K, 3) world points [m] in each frame's head frame."""
    T = lie.invert_pose(problem.T_world_head)
    return np.einsum("tij,tkj->tki", T[:, :3, :3], p_world) + T[:, None, :3, 3]


def _to_world(problem: Problem, p_head: np.ndarray) -> np.ndarray:
    """(T, K, 3) head-frame points [m] in the world."""
    T = problem.T_world_head
    return np.einsum("tij,tkj->tki", T[:, :3, :3], p_head) + T[:, None, :3, 3]


def headset_velocity(problem: Problem) -> np.ndarray:
    """(T, 3) headset velocity [m/s], world: backward difference of the
    positions (0 at the first frame); the problem has a pose on every frame."""
    p = problem.T_world_head[:, :3, 3]
    v = np.zeros_like(p)
    if len(p) > 1:
        v[1:] = np.diff(p, axis=0) / problem.dt_s[:, None]
    return v


def exponential_smoothing(p: np.ndarray, alpha: float) -> np.ndarray:
    """(T, K, 3) ``s_t = alpha p_t + (1 - alpha) s_{t-1}`` per point, starting
    at each point's first finite value; NaN where ``p`` is NaN before it, and
    a NaN later (a lost track) restarts the smoothing at the next value."""
    s = np.full_like(p, np.nan)
    prev = np.full(p.shape[1:], np.nan)
    for t in range(p.shape[0]):
        cur = p[t]
        ok = np.isfinite(cur).all(-1)
        fresh = ok & ~np.isfinite(prev).all(-1)
        nxt = np.where(fresh[:, None], cur, alpha * cur + (1.0 - alpha) * prev)
        prev = np.where(ok[:, None], nxt, np.nan)
        s[t] = prev
    return s


@dataclass(frozen=True)
class FilteredKeypoints:
    """Everything ``filtered`` computes before its estimate (used by ``kmeans-calib``).

    Attributes:
        problem: the visual problem (headset pose on every frame).
        body: the template body scaled to the headset's height.
        triangulation: the per-frame keypoints (step 1).
        tracks: the Kalman filter's output (step 2).
        p_smooth: (T, 15, 3) smoothed keypoints [m] (step 3); NaN before a track starts.
        p_filled: (T, 15, 3) the IK's targets (step 4); NaN for keypoints never measured.
        fit: the IK of ``body`` to ``p_filled``.
    """

    problem: Problem
    body: BodyModel
    triangulation: Triangulation
    tracks: KalmanTracks
    p_smooth: np.ndarray
    p_filled: np.ndarray
    fit: FitResult


def filter_keypoints(rec: Recording, config: FilteredConfig = FilteredConfig()) -> FilteredKeypoints:
    """Steps 1-4 of the module docstring on a recording (reads no truth)."""
    problem = _common.visual_problem(rec)
    body = _common.body_for(problem, config.triangulate.headset)
    tri = triangulate_points(problem, body, config.triangulate)
    tracks = kalman_filter(
        problem.stamps_ns, tri.p_world, tri.cov_world, tri.measured, config, headset_velocity(problem)
    )
    if config.smoothing_frame == "world":
        p_smooth = exponential_smoothing(tracks.p_world, config.alpha)
    else:
        p_smooth = _to_world(problem, exponential_smoothing(_to_head(problem, tracks.p_world), config.alpha))
    known = np.isfinite(p_smooth).all(-1)
    p_filled = fill_from_previous(problem, p_smooth, known)
    weights = np.isfinite(p_filled).all(-1).astype(float)
    tri_config = config.triangulate
    fit = _common.fit_body(problem, body, p_filled, weights, tri_config.headset, tri_config.ik_iterations)
    return FilteredKeypoints(problem, body, tri, tracks, p_smooth, p_filled, fit)


def run(rec: Recording, config: FilteredConfig = FilteredConfig()) -> Estimate:
    """The ``filtered`` estimate of a recording (module docstring); reads no truth."""
    f = filter_keypoints(rec, config)
    return _common.make_estimate(METHOD, f.problem, f.body, f.fit.T_world_pelvis, f.fit.R_local)
