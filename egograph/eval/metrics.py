"""Accuracy metrics of the benchmark protocol (``../shared/bench/README.md``).

::

    Truth ----------.                      .--> MPJPE (total, per class, per keypoint)
                     > match_stamps --> ---+--> bone orientation / direction
    Estimate --------'  (equal stamps)     +--> jitter (estimate and truth)
      |                                    +--> ground penetration (AGP, NGP)
      '-- q --> BodyModel FK --> segments, +--> foot skate
                                 sole pts  +--> IMU offset calibration, bone lengths

Pure functions on arrays come first; :func:`evaluate` binds them to a
:class:`~egograph.recording.Truth` and an
:class:`~egograph.recording.Estimate` and returns one flat, JSON-serialisable
row; :func:`summarise` and :func:`markdown_table` make the benchmark table.

Definitions (all means are over the entries that exist; an entry with a
non-finite truth or estimate is skipped; a mean over nothing is ``None``):

* **Frames.** Truth and estimate are paired by equal stamps
  (:func:`match_stamps`). "Consecutive" frames are consecutive truth frame
  indices (positions in ``Truth.stamps_ns``).
* **MPJPE [cm]** ``mpjpe_cm``: mean Euclidean distance between the
  estimate's and the truth's keypoints over all (frame, keypoint) entries;
  ``mpjpe_<class>_cm`` the same over the entries of one visibility class;
  ``mpjpe_cm/<keypoint>`` over the frames of one keypoint.
  ``keypoints_missing_pct``: share of the truth's finite entries where the
  estimate is not finite (those are not in the MPJPE).
* **Visibility class** of a keypoint in a frame, combining the cameras
  (:func:`combine_visibility`): VISIBLE if visible in any camera, else
  OCCLUDED if occluded (inside the image, hidden) in any camera, else
  OUTSIDE. Without cameras every class is ``None``.
* **Bone orientation [deg]** ``orientation_deg/<segment>``: geodesic angle
  ``|Log(R_est^T R_true)|`` of the world rotations of the segments in
  :data:`ORIENTATION_SEGMENTS`, mean over frames; ``orientation_deg`` over all
  (frame, segment) entries, ``orientation_imu_deg`` over those of
  :data:`IMU_BONE_SEGMENTS`. **Bone direction [deg]** ``direction_deg...``:
  the same means of the angle between ``R_est a`` and ``R_true a``, with
  ``a`` the segment's long axis (its primary child's rest direction, from
  the body given or the template; the truth's segment frames use the
  template's, see :mod:`egograph.io.retarget`).
* **Jitter [mm]** ``jitter_mm``, ``jitter_truth_mm``: mean over interior
  frames t and keypoints of ``|| j_t - (j_{t-1} + j_{t+1}) / 2 ||``
  (dissertation eq. 6.4), only where t-1, t, t+1 are consecutive and the
  truth and the estimate are finite at all three (same entries for both).
* **Ground penetration.** Per frame the depth is ``max`` over the
  estimate's sole points of ``offset - n . p`` (positive below the ground
  plane ``n . p = offset``, unit n; for a foot over a scene box, the top's
  plane: :meth:`~egograph.recording.Scene.sole_support_offsets`, which also
  measures the heights below). A frame penetrates when its depth
  exceeds ``penetration_tolerance_m`` (1 um by default, so that sole points
  held exactly on the floor do not count through rounding). ``agp_mm``:
  mean depth over penetrating frames (``None`` when none penetrates);
  ``ngp_<T>mm_pct``: share of frames with depth ``<= T`` for
  T = 0, 5, 10, 15, 20 mm (T = 0: frames that do not penetrate).
* **Foot skate [mm/frame]** ``foot_skate_mm_per_frame``: mean over steps
  (t-1 -> t, consecutive), feet and sole points of the horizontal
  (perpendicular to n) displacement of the estimate's sole points, over the
  steps where the truth foot is in contact in both frames.
* **Sole height in contact [mm]** ``sole_height_contact_mm`` (mean) and
  ``sole_height_contact_p95_mm`` (95th percentile): the height above the
  ground plane of the estimate's lowest sole point of a foot, over the
  (frame, foot) entries where the truth foot is in contact (a hovering foot
  scores here, not in AGP/NGP; negative below the floor).
* **Contact precision and recall [%]** ``contact_precision_pct``,
  ``contact_recall_pct``: the estimate's contacts, by the rule that made
  the truth's (:func:`estimated_contacts`: a foot with a sole point within
  ``CONTACT_HEIGHT_M`` of the floor and slower than ``CONTACT_SPEED_M_S``),
  against the truth's, over (frame, foot) entries; None where there is no
  contact to score (no truth contact for the recall, no estimated contact
  for the precision).
* **IMU offset calibration [deg]** ``imu_offset_<T>_deg/<sensor>``: geodesic
  angle between the estimated and the true ``R_segment_sensor`` at
  T = 5 s, 10 s, 30 s after the estimate's first stamp (its frame nearest
  to that time) and at its last frame (``end``); ``None`` when T lies more
  than half a frame period past the last frame (beyond the clip). A static
  (4,) estimate has the same value at every time. ``imu_offset_<T>_deg``:
  mean over the truth's sensors (a sensor the estimate lacks is None).
  ``imu_offset_twist_end_deg`` / ``imu_offset_swing_end_deg`` (and
  ``/<sensor>``), with the rig: the end error ``R_est R_true^T`` (segment
  frame) split into its twist about the segment's long axis and the swing
  of that axis (:func:`mounting_twist_swing_deg`). The swing is what bone
  directions reveal; the twist about a limb no keypoint turns (a forearm's
  pronation, a thigh's rotation while the knee is straight) is confounded
  with the segment's own twist, so no estimator can do better there than
  its priors.
* **IMU clock offset [ms]** ``imu_clock_end_ms/<sensor>``: absolute
  difference between the estimated clock offset at the estimate's last
  frame and the truth's mean stamp error of that sensor's samples (stamp
  minus true time), where both are given; ``imu_clock_end_ms``: their mean.
  Where the estimate gives each offset's sigma (``imu_clock_sigma_end_ms/<sensor>``,
  at the last frame): ``imu_clock_determined_end_ms`` the mean over the
  offsets the recording determined (sigma at most
  :data:`~egograph.recording.UNDETERMINED_CLOCK_SIGMA_S`), and
  ``imu_clock_determined_share`` their share of the IMUs (an offset that
  nothing times, a still limb's, is no estimator's to recover).
  ``headset_clock_end_ms``: the same for the headset's clock offset.
* **Bone length [cm]** ``bone_length_cm``: mean absolute difference over
  the 23 bones, when truth and estimate both have them.
* **Quiet-standing force [body weights]** ``quiet_standing_force_bw``, for
  an estimate with a physics stage's ``dynamics``: its contact forces'
  vertical part over the body weight on the truth's quiet-standing frames
  (:func:`quiet_standing_force_bw`).
"""

from __future__ import annotations

import numbers
from collections.abc import Mapping, Sequence

import numpy as np

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.geometry import foot_geometry
from egograph.body.limits import hinge_angles
from egograph.body.model import BodyModel, Kinematics
from egograph.recording import OCCLUDED, OUTSIDE, UNDETERMINED_CLOCK_SIGMA_S, VISIBILITY_NAMES, VISIBLE, Estimate, Rig, Scene, Truth
from egograph.sim.simulate import CONTACT_HEIGHT_M, CONTACT_SPEED_M_S

__all__ = [
    "ORIENTATION_SEGMENTS",
    "IMU_BONE_SEGMENTS",
    "NGP_THRESHOLDS_MM",
    "CALIBRATION_TIMES_S",
    "DEFAULT_PENETRATION_TOLERANCE_M",
    "match_stamps",
    "combine_visibility",
    "keypoint_errors",
    "mpjpe_cm",
    "mpjpe_by_class",
    "rotation_errors_deg",
    "direction_errors_deg",
    "jitter_terms",
    "jitter_mm",
    "plane_heights",
    "penetration_depths",
    "ground_penetration",
    "foot_skate_mm_per_frame",
    "sole_heights_in_contact_mm",
    "quiet_standing_force_bw",
    "estimated_contacts",
    "contact_precision_recall_pct",
    "sole_points",
    "frames_at_times",
    "calibration_errors_deg",
    "bone_length_error_cm",
    "estimate_body",
    "evaluate",
    "summarise",
    "markdown_table",
]

CM_PER_M = 100.0
MM_PER_M = 1000.0

ORIENTATION_SEGMENTS: tuple[str, ...] = (
    "l_upper_arm", "r_upper_arm", "l_forearm", "r_forearm",
    "l_thigh", "r_thigh", "l_shank", "r_shank",
)
"""Segments whose orientation is scored (tables 5.5 and 5.7)."""

IMU_BONE_SEGMENTS: tuple[str, ...] = ("l_forearm", "r_forearm", "l_shank", "r_shank")
"""The scored segments that carry an IMU in the 4-IMU egovip profile."""

NGP_THRESHOLDS_MM: tuple[int, ...] = (0, 5, 10, 15, 20)
"""Depth thresholds [mm] of the NGP shares (table 6.2)."""

CALIBRATION_TIMES_S: tuple[float, ...] = (5.0, 10.0, 30.0)
"""Times [s] after the first frame at which the IMU offset error is read (plus the end)."""

DEFAULT_PENETRATION_TOLERANCE_M = 1e-6
"""Depth [m] at or below which a frame counts as not penetrating (rounding only)."""

UP = np.array([0.0, 0.0, 1.0])


# ------------------------------------------------------------------ helpers


def _mean(values, scale: float = 1.0) -> float | None:
    """Mean of the finite entries of ``values`` times ``scale``; None when there are none."""
    v = np.asarray(values, dtype=float).ravel()
    v = v[np.isfinite(v)]
    return float(v.mean() * scale) if v.size else None


def _unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _finite_rotations(R: np.ndarray) -> np.ndarray:
    """(...) bool: every entry of the (..., 3, 3) rotation is finite."""
    return np.all(np.isfinite(R), axis=(-2, -1))


def _per_item(errors: np.ndarray, names: Sequence[str], key: str, scale: float = 1.0) -> dict[str, float | None]:
    """``{key/name: mean over frames}`` of (N, I) errors, one entry per column."""
    return {f"{key}/{name}": _mean(errors[:, i], scale) for i, name in enumerate(names)}


# ------------------------------------------------------------------ frames


def match_stamps(truth_stamps_ns: np.ndarray, estimate_stamps_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pair truth and estimate frames with equal stamps.

    Args:
        truth_stamps_ns, estimate_stamps_ns: (N,), (M,) int64 stamps [ns],
            each without repeats.

    Returns:
        (P,) truth indices and (P,) estimate indices, in increasing stamp order.

    Raises:
        ValueError: a stamp repeats, or no stamp is shared.
    """
    truth_stamps_ns = np.asarray(truth_stamps_ns, dtype=np.int64)
    estimate_stamps_ns = np.asarray(estimate_stamps_ns, dtype=np.int64)
    for what, s in (("truth", truth_stamps_ns), ("estimate", estimate_stamps_ns)):
        if np.unique(s).size != s.size:
            raise ValueError(f"{what} stamps repeat; each frame needs its own stamp")
    _, ti, ei = np.intersect1d(truth_stamps_ns, estimate_stamps_ns, assume_unique=True, return_indices=True)
    if ti.size == 0:
        def span(s):
            return f"[{s.min()}, {s.max()}] ns ({s.size} frames)" if s.size else "empty"
        raise ValueError(
            f"no estimate stamp equals a truth stamp: truth {span(truth_stamps_ns)}, "
            f"estimate {span(estimate_stamps_ns)}"
        )
    return ti, ei


# ------------------------------------------------------------------ keypoints


def combine_visibility(per_camera: Sequence[np.ndarray]) -> np.ndarray:
    """(N, K) int8 visibility class of each keypoint over all cameras.

    VISIBLE if visible in any camera, else OCCLUDED if occluded (inside the
    image but hidden) in any camera, else OUTSIDE.

    Args:
        per_camera: one (N, K) class array (VISIBLE, OCCLUDED, OUTSIDE) per camera.
    """
    if len(per_camera) == 0:
        raise ValueError("combine_visibility needs at least one camera")
    v = np.stack([np.asarray(c) for c in per_camera])
    return np.where(
        np.any(v == VISIBLE, axis=0), VISIBLE, np.where(np.any(v == OCCLUDED, axis=0), OCCLUDED, OUTSIDE)
    ).astype(np.int8)


def keypoint_errors(p_est: np.ndarray, p_true: np.ndarray) -> np.ndarray:
    """(N, K) Euclidean keypoint error [m] of (N, K, 3) positions [m]; NaN where either is not finite."""
    p_est, p_true = np.asarray(p_est, dtype=float), np.asarray(p_true, dtype=float)
    if p_est.shape != p_true.shape:
        raise ValueError(f"keypoint arrays differ in shape: estimate {p_est.shape}, truth {p_true.shape}")
    ok = np.all(np.isfinite(p_est), axis=-1) & np.all(np.isfinite(p_true), axis=-1)
    return np.where(ok, np.linalg.norm(np.where(ok[..., None], p_est - p_true, 0.0), axis=-1), np.nan)


def mpjpe_cm(errors_m: np.ndarray, mask: np.ndarray | None = None) -> float | None:
    """Mean per-joint position error [cm] of (N, K) errors [m], over ``mask`` if given."""
    errors_m = np.asarray(errors_m, dtype=float)
    return _mean(errors_m if mask is None else errors_m[np.asarray(mask, dtype=bool)], CM_PER_M)


def mpjpe_by_class(errors_m: np.ndarray, classes: np.ndarray) -> dict[str, float | None]:
    """MPJPE [cm] per visibility class name ("visible", "occluded", "outside").

    Args:
        errors_m: (N, K) keypoint errors [m].
        classes: (N, K) combined visibility classes (:func:`combine_visibility`).
    """
    classes = np.asarray(classes)
    return {VISIBILITY_NAMES[c]: mpjpe_cm(errors_m, classes == c) for c in (VISIBLE, OCCLUDED, OUTSIDE)}


def jitter_terms(p_world: np.ndarray, frames: np.ndarray | None = None) -> np.ndarray:
    """(N, K) ``|| j_t - (j_{t-1} + j_{t+1}) / 2 ||`` [m] of (N, K, 3) positions [m] (eq. 6.4).

    NaN at the first and last frame, where ``frames`` (N,) int frame indices
    (default 0..N-1) are not consecutive around t, and where a position is
    not finite.
    """
    p = np.asarray(p_world, dtype=float)
    out = np.full(p.shape[:2], np.nan)
    if p.shape[0] < 3:
        return out
    step = np.diff(np.arange(p.shape[0]) if frames is None else np.asarray(frames))
    consecutive = (step[:-1] == 1) & (step[1:] == 1)
    with np.errstate(invalid="ignore"):
        dev = np.linalg.norm(p[1:-1] - 0.5 * (p[:-2] + p[2:]), axis=-1)
    out[1:-1] = np.where(consecutive[:, None], dev, np.nan)
    return out


def jitter_mm(p_world: np.ndarray, frames: np.ndarray | None = None) -> float | None:
    """Jitter [mm]: mean of :func:`jitter_terms` over interior frames and keypoints."""
    return _mean(jitter_terms(p_world, frames), MM_PER_M)


# ------------------------------------------------------------------ bone rotations


def rotation_errors_deg(R_est: np.ndarray, R_true: np.ndarray) -> np.ndarray:
    """(...) geodesic angle [deg] of ``R_est^T R_true`` for (..., 3, 3) rotations; NaN where either is not finite."""
    R_est, R_true = np.broadcast_arrays(np.asarray(R_est, dtype=float), np.asarray(R_true, dtype=float))
    ok = _finite_rotations(R_est) & _finite_rotations(R_true)
    out = np.full(ok.shape, np.nan)
    out[ok] = np.degrees(lie.rotation_angle(np.swapaxes(R_est[ok], -1, -2) @ R_true[ok]))
    return out


def direction_errors_deg(R_est: np.ndarray, R_true: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """(N, S) angle [deg] between the long axes ``R_est a`` and ``R_true a``.

    Args:
        R_est, R_true: (N, S, 3, 3) segment rotations, segment to world.
        axes: (S, 3) long axis of each segment in its own frame (any length).
    """
    a = _unit(axes)
    d_est = np.einsum("nsij,sj->nsi", np.asarray(R_est, dtype=float), a)
    d_true = np.einsum("nsij,sj->nsi", np.asarray(R_true, dtype=float), a)
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(d_est, d_true), axis=-1), np.sum(d_est * d_true, axis=-1)))


# ------------------------------------------------------------------ ground contact


def plane_heights(p_world: np.ndarray, normal: np.ndarray = UP, offset: float = 0.0) -> np.ndarray:
    """(...) signed height [m] of (..., 3) points above the plane ``normal . p = offset``."""
    normal = np.asarray(normal, dtype=float)
    norm = float(np.linalg.norm(normal))
    return (np.asarray(p_world, dtype=float) @ normal - offset) / norm


def penetration_depths(heights_m: np.ndarray) -> np.ndarray:
    """(N,) penetration depth [m] per frame of (N, P) sole-point heights [m]: ``max_p(-h)``.

    Positive when a point is below the floor; NaN for a frame with a NaN height.
    """
    return np.max(-np.asarray(heights_m, dtype=float), axis=-1)


def ground_penetration(
    depths_m: np.ndarray,
    thresholds_mm: Sequence[float] = NGP_THRESHOLDS_MM,
    tolerance_m: float = DEFAULT_PENETRATION_TOLERANCE_M,
) -> tuple[float | None, dict[float, float | None]]:
    """AGP [mm] and NGP [%] of (N,) per-frame depths [m] (table 6.2).

    Returns:
        AGP: mean depth [mm] over the frames that penetrate (depth >
        ``tolerance_m``), None when none does; NGP: threshold [mm] -> share
        [%] of frames with depth <= threshold (threshold 0: <= ``tolerance_m``).
        Frames with a NaN depth are not counted; all None when none is left.
    """
    d = np.asarray(depths_m, dtype=float)
    d = d[np.isfinite(d)]
    if d.size == 0:
        return None, {t: None for t in thresholds_mm}
    agp = _mean(d[d > tolerance_m], MM_PER_M)
    ngp = {t: float(100.0 * np.mean(d <= max(t / MM_PER_M, tolerance_m))) for t in thresholds_mm}
    return agp, ngp


def foot_skate_mm_per_frame(
    p_sole: np.ndarray, contacts: np.ndarray, normal: np.ndarray = UP, frames: np.ndarray | None = None
) -> float | None:
    """Mean horizontal sole-point speed [mm/frame] while the truth foot is in contact.

    Args:
        p_sole: (N, F, P, 3) world sole points [m], P points on each of F feet.
        contacts: (N, F) bool, truth contact of each foot.
        normal: ground normal; "horizontal" is perpendicular to it.
        frames: (N,) int frame indices (default 0..N-1).

    A step t-1 -> t counts for a foot when the frames are consecutive and the
    foot is in contact in both; the mean runs over counted (step, foot, point).
    """
    p = np.asarray(p_sole, dtype=float)
    contacts = np.asarray(contacts, dtype=bool)
    if p.shape[0] < 2:
        return None
    up = _unit(normal)
    d = np.diff(p, axis=0)
    speed = np.linalg.norm(d - (d @ up)[..., None] * up, axis=-1)  # (N-1, F, P)
    step = np.diff(np.arange(p.shape[0]) if frames is None else np.asarray(frames)) == 1
    counted = step[:, None] & contacts[1:] & contacts[:-1]
    return _mean(speed[counted], MM_PER_M)


GRAVITY_MPS2 = 9.81
"""|g| [m/s^2]: a body weight is its mass times this (as the physics stages weigh it)."""

QUIET_SPEED_MPS = 0.05
"""The truth's pelvis speed under which a frame with both feet in contact is quiet standing [m/s]."""


def quiet_standing_force_bw(truth: Truth, stamps_ns: np.ndarray, vertical_force_bw: np.ndarray) -> float | None:
    """Mean vertical ground reaction force over the body weight (the
    protocol's physics metric) on the frames of quiet standing in the
    truth: both feet in contact and the pelvis slower than
    :data:`QUIET_SPEED_MPS` (central differences of the truth's pelvis
    keypoint). ``vertical_force_bw`` (N,) at ``stamps_ns`` (N,); None where
    the truth has no contacts or no quiet frame.
    """
    if truth.contacts is None:
        return None
    ti, ei = match_stamps(truth.stamps_ns, stamps_ns)
    pelvis = truth.keypoints[:, sk.KEYPOINTS.index("pelvis")]
    t = truth.stamps_ns.astype(float) * 1e-9
    speed = np.full(len(t), np.inf)
    if len(t) > 2:
        speed[1:-1] = np.linalg.norm(pelvis[2:] - pelvis[:-2], axis=1) / (t[2:] - t[:-2])
    quiet = np.asarray(truth.contacts, dtype=bool).all(axis=1) & (np.nan_to_num(speed, nan=np.inf) < QUIET_SPEED_MPS)
    chosen = quiet[ti]
    if not chosen.any():
        return None
    return float(np.mean(np.asarray(vertical_force_bw, dtype=float)[ei][chosen]))


def sole_heights_in_contact_mm(heights_m: np.ndarray, contacts: np.ndarray) -> tuple[float | None, float | None]:
    """Mean and 95th percentile [mm] of the lowest sole point's height.

    Args:
        heights_m: (N, F, P) sole-point heights [m] above the ground plane.
        contacts: (N, F) bool, truth contact of each foot.

    Over the (frame, foot) entries in contact with a finite height; (None,
    None) when there is none.
    """
    lowest = np.min(np.asarray(heights_m, dtype=float), axis=-1)[np.asarray(contacts, dtype=bool)]
    lowest = lowest[np.isfinite(lowest)]
    if lowest.size == 0:
        return None, None
    return float(np.mean(lowest) * MM_PER_M), float(np.percentile(lowest, 95) * MM_PER_M)


def estimated_contacts(heights_m: np.ndarray, p_sole: np.ndarray, stamps_ns: np.ndarray) -> np.ndarray:
    """(N, F) bool contacts of an estimate's feet by the simulator's rule for
    the truth (:func:`egograph.sim.simulate.foot_contacts`): a sole point
    within ``CONTACT_HEIGHT_M`` of the floor and slower than
    ``CONTACT_SPEED_M_S`` (central differences over ``stamps_ns``).

    Args:
        heights_m: (N, F, P) sole-point heights [m]; p_sole: (N, F, P, 3)
            the points [m]; stamps_ns: (N,) their times.
    """
    if len(stamps_ns) < 2:
        return np.zeros(np.shape(heights_m)[:2], dtype=bool)
    t = np.asarray(stamps_ns, dtype=np.int64)
    speed = np.linalg.norm(np.gradient(np.asarray(p_sole, dtype=float), (t - t[0]) * 1e-9, axis=0), axis=-1)
    return np.any((np.asarray(heights_m) < CONTACT_HEIGHT_M) & (speed < CONTACT_SPEED_M_S), axis=-1)


def contact_precision_recall_pct(estimated: np.ndarray, truth: np.ndarray) -> tuple[float | None, float | None]:
    """Precision and recall [%] of (N, F) estimated contacts against the truth's."""
    estimated, truth = np.asarray(estimated, dtype=bool), np.asarray(truth, dtype=bool)
    both = float(np.sum(estimated & truth))
    precision = 100.0 * both / estimated.sum() if estimated.any() else None
    recall = 100.0 * both / truth.sum() if truth.any() else None
    return precision, recall


def sole_points(body: BodyModel, kin: Kinematics) -> np.ndarray:
    """(N, 2, P, 3) world sole points [m] of the left and right foot (:func:`foot_geometry`)."""
    feet = foot_geometry(body)
    segments = np.repeat([f.segment for f in feet], [len(f.sole_points) for f in feet])
    p = kin.points(segments, np.concatenate([f.sole_points for f in feet]))
    return p.reshape(kin.num_frames, len(feet), -1, 3)


# ------------------------------------------------------------------ calibration, bone lengths


def frames_at_times(stamps_ns: np.ndarray, times_s: Sequence[float]) -> list[int | None]:
    """Index of the frame whose stamp is nearest to ``stamps[0] + t``, for each time ``t`` [s].

    Ties go to the earlier frame. None where ``t`` lies more than half a
    (median) frame period past the last frame, i.e. beyond the clip; the
    half period absorbs the integer-nanosecond rounding of frame stamps.
    """
    s = np.asarray(stamps_ns, dtype=np.int64)
    if s.size == 0 or np.any(np.diff(s) <= 0):
        raise ValueError("stamps must be non-empty and strictly increasing")
    half_period = int(np.median(np.diff(s))) // 2 if s.size > 1 else 0
    targets = s[0] + np.round(np.asarray(times_s, dtype=float) * 1e9).astype(np.int64)
    idx = np.argmin(np.abs(s[None, :] - targets[:, None]), axis=1)
    return [int(i) if t <= s[-1] + half_period else None for i, t in zip(idx, targets)]


def calibration_errors_deg(
    stamps_ns: np.ndarray, q_est: np.ndarray, q_true: np.ndarray, times_s: Sequence[float] = CALIBRATION_TIMES_S
) -> dict[str, float | None]:
    """Geodesic mounting error [deg] at ``times_s`` and at the end.

    Args:
        stamps_ns: (N,) int64 estimate stamps.
        q_est: (4,) static or (N, 4) per-frame estimated R_segment_sensor (w, x, y, z).
        q_true: (4,) true R_segment_sensor (w, x, y, z).

    Returns:
        ``{"5s": ..., "10s": ..., "30s": ..., "end": ...}`` (labels ``f"{t:g}s"``);
        None beyond the clip (:func:`frames_at_times`) or where the estimate is not finite.
    """
    q_est = np.asarray(q_est, dtype=float)
    n = len(stamps_ns)
    if q_est.shape == (4,):
        q_est = np.broadcast_to(q_est, (n, 4))
    elif q_est.shape != (n, 4):
        raise ValueError(f"an estimated mounting must be (4,) or ({n}, 4) for {n} frames, got {q_est.shape}")
    labels = [f"{t:g}s" for t in times_s] + ["end"]
    idx = frames_at_times(stamps_ns, times_s) + [n - 1]
    picked = [i for i in idx if i is not None]
    with np.errstate(invalid="ignore", divide="ignore"):
        err = rotation_errors_deg(lie.quat_to_matrix(q_est[picked]), lie.quat_to_matrix(q_true))
    by_index = dict(zip(picked, (float(e) if np.isfinite(e) else None for e in err)))
    return {label: None if i is None else by_index[i] for label, i in zip(labels, idx)}


def mounting_twist_swing_deg(q_est: np.ndarray, q_true: np.ndarray, axis: np.ndarray) -> tuple[float, float]:
    """Mounting error [deg] split about a segment's long axis.

    Args:
        q_est, q_true: (4,) estimated and true R_segment_sensor (w, x, y, z).
        axis: (3,) the segment's long axis in its own frame (any length).

    Returns:
        (twist, swing): the absolute twist angle of the error ``R_est R_true^T``
        (segment frame) about ``axis``, and its swing angle, the angle
        between the axis as the estimated and as the true sensor see it.
        NaN where either quaternion is not finite.
    """
    q = np.stack([np.asarray(q_est, dtype=float), np.asarray(q_true, dtype=float)])
    if not np.all(np.isfinite(q)):
        return float("nan"), float("nan")
    R_est, R_true = lie.quat_to_matrix(q)
    twist, swing = hinge_angles(R_est @ R_true.T, _unit(np.asarray(axis, dtype=float)))
    return float(np.degrees(abs(twist))), float(np.degrees(swing))


def bone_length_error_cm(est_m: np.ndarray | None, true_m: np.ndarray | None) -> float | None:
    """Mean absolute bone length error [cm] over the bones both (23,) arrays [m] have; None if either is None."""
    if est_m is None or true_m is None:
        return None
    est_m, true_m = np.asarray(est_m, dtype=float), np.asarray(true_m, dtype=float)
    if est_m.shape != true_m.shape:
        raise ValueError(f"bone length arrays differ in shape: estimate {est_m.shape}, truth {true_m.shape}")
    return _mean(np.abs(est_m - true_m), CM_PER_M)


# ------------------------------------------------------------------ evaluate


def _truth_rotations(truth: Truth, segments: Sequence[str], frames: np.ndarray) -> np.ndarray:
    """(P, S, 3, 3) truth rotations of ``segments`` at truth ``frames``; NaN where the truth has none."""
    out = np.full((len(frames), len(segments), 3, 3), np.nan)
    if truth.q_world_segment is None:
        return out
    q = np.asarray(truth.q_world_segment, dtype=float)
    if q.shape[1:] != (len(truth.segment_names), 4):
        raise ValueError(f"truth.q_world_segment must be (N, {len(truth.segment_names)}, 4), got {q.shape}")
    index = {name: i for i, name in enumerate(truth.segment_names)}
    pairs = [(j, index[s]) for j, s in enumerate(segments) if s in index]
    if pairs:
        cols, src = (list(x) for x in zip(*pairs))
        with np.errstate(invalid="ignore", divide="ignore"):
            out[:, cols] = lie.quat_to_matrix(q[frames][:, src])
    return out


def _keypoint_metrics(truth: Truth, estimate: Estimate, ti: np.ndarray, ei: np.ndarray) -> dict:
    p_true = np.asarray(truth.keypoints, dtype=float)[ti]
    p_est = np.asarray(estimate.keypoints, dtype=float)[ei]
    err = keypoint_errors(p_est, p_true)
    truth_ok = np.all(np.isfinite(p_true), axis=-1)
    missing = truth_ok & ~np.all(np.isfinite(p_est), axis=-1)
    out = {"mpjpe_cm": mpjpe_cm(err)}
    if truth.visibility:
        classes = combine_visibility([v[ti] for v in truth.visibility.values()])
        out.update({f"mpjpe_{c}_cm": v for c, v in mpjpe_by_class(err, classes).items()})
    else:
        out.update({f"mpjpe_{c}_cm": None for c in VISIBILITY_NAMES})
    out.update(_per_item(err, sk.KEYPOINTS, "mpjpe_cm", CM_PER_M))
    out["keypoints_missing_pct"] = float(100.0 * missing.sum() / truth_ok.sum()) if truth_ok.any() else None
    est_terms, true_terms = jitter_terms(p_est, ti), jitter_terms(p_true, ti)
    both = np.isfinite(est_terms) & np.isfinite(true_terms)
    out["jitter_mm"] = _mean(est_terms[both], MM_PER_M)
    out["jitter_truth_mm"] = _mean(true_terms[both], MM_PER_M)
    return out


def _bone_metrics(truth: Truth, kin: Kinematics, axes_body: BodyModel, ti: np.ndarray) -> dict:
    segs = ORIENTATION_SEGMENTS
    R_est = kin.R_world_seg[:, [sk.SEGMENT_INDEX[s] for s in segs]]
    R_true = _truth_rotations(truth, segs, ti)
    imu = [segs.index(s) for s in IMU_BONE_SEGMENTS]
    out = {}
    for key, err in (
        ("orientation_deg", rotation_errors_deg(R_est, R_true)),
        ("direction_deg", direction_errors_deg(R_est, R_true, axes_body.long_axes([sk.SEGMENT_INDEX[s] for s in segs]))),
    ):
        out[key] = _mean(err)
        out[key.replace("_deg", "_imu_deg")] = _mean(err[:, imu])
        out.update(_per_item(err, segs, key))
    return out


def _contact_metrics(
    truth: Truth, p_sole: np.ndarray, scene: Scene, ti: np.ndarray, tolerance_m: float
) -> dict:
    heights = scene.sole_support_heights(p_sole)  # (N, F, P), above the floor or the box under each foot
    agp, ngp = ground_penetration(penetration_depths(heights.reshape(len(ti), -1)), NGP_THRESHOLDS_MM, tolerance_m)
    out = {"agp_mm": agp, **{f"ngp_{t:g}mm_pct": v for t, v in ngp.items()}}
    keys = ("foot_skate_mm_per_frame", "sole_height_contact_mm", "sole_height_contact_p95_mm", "contact_precision_pct", "contact_recall_pct")
    if truth.contacts is None:
        return {**out, **dict.fromkeys(keys)}
    contacts = np.asarray(truth.contacts, dtype=bool)[ti]
    out["foot_skate_mm_per_frame"] = foot_skate_mm_per_frame(p_sole, contacts, scene.ground_normal, ti)
    out["sole_height_contact_mm"], out["sole_height_contact_p95_mm"] = sole_heights_in_contact_mm(heights, contacts)
    estimated = estimated_contacts(heights, p_sole, np.asarray(truth.stamps_ns)[ti])
    out["contact_precision_pct"], out["contact_recall_pct"] = contact_precision_recall_pct(estimated, contacts)
    return out


def _calibration_metrics(
    truth: Truth, estimate: Estimate, times_s: Sequence[float], imu_axes: Mapping[str, np.ndarray]
) -> dict:
    labels = [f"{t:g}s" for t in times_s] + ["end"]
    per_sensor = {
        name: (
            calibration_errors_deg(estimate.stamps_ns, estimate.imu_mountings[name], q_true, times_s)
            if name in estimate.imu_mountings
            else dict.fromkeys(labels)
        )
        for name, q_true in truth.imu_mountings.items()
    }
    out = {}
    for label in labels:
        values = [e[label] for e in per_sensor.values() if e[label] is not None]
        out[f"imu_offset_{label}_deg"] = _mean(values)
        out.update({f"imu_offset_{label}_deg/{name}": e[label] for name, e in per_sensor.items()})
    split = {}
    for name, q_true in truth.imu_mountings.items():
        angles = (np.nan, np.nan)
        if name in imu_axes and name in estimate.imu_mountings:
            q_est = np.asarray(estimate.imu_mountings[name], dtype=float)
            angles = mounting_twist_swing_deg(q_est if q_est.ndim == 1 else q_est[-1], q_true, imu_axes[name])
        split[name] = [a if np.isfinite(a) else None for a in angles]
    for k, part in enumerate(("twist", "swing")):
        values = [v[k] for v in split.values() if v[k] is not None]
        out[f"imu_offset_{part}_end_deg"] = _mean(values)
        out.update({f"imu_offset_{part}_end_deg/{name}": v[k] for name, v in split.items()})
    clocks = {
        name: abs(float(np.ravel(estimate.imu_clock_offsets[name])[-1]) - float(np.mean(err))) * 1e3
        for name, err in truth.imu_clock_offsets.items()
        if name in estimate.imu_clock_offsets and np.size(err) and np.size(estimate.imu_clock_offsets[name])
    }
    out["imu_clock_end_ms"] = _mean(list(clocks.values()))
    out.update({f"imu_clock_end_ms/{name}": v for name, v in clocks.items()})
    sigmas = {name: float(np.ravel(estimate.imu_clock_sigmas[name])[-1]) for name in clocks if np.size(estimate.imu_clock_sigmas.get(name, ()))}
    determined = [clocks[name] for name, s in sigmas.items() if s <= UNDETERMINED_CLOCK_SIGMA_S]
    out["imu_clock_determined_end_ms"] = _mean(determined)
    out["imu_clock_determined_share"] = len(determined) / len(sigmas) if sigmas else None
    out.update({f"imu_clock_sigma_end_ms/{name}": s * 1e3 for name, s in sigmas.items()})
    headset = estimate.headset_clock_offset_s
    known = truth.headset_clock_offset_s is not None and headset is not None and np.size(headset)
    out["headset_clock_end_ms"] = abs(float(np.ravel(headset)[-1]) - truth.headset_clock_offset_s) * 1e3 if known else None
    return out


def estimate_body(estimate: Estimate, body: BodyModel | None = None) -> BodyModel:
    """The body the estimate's ``q`` moves: ``body``'s (or the template's) bone
    directions and mass with the estimate's bone lengths."""
    return (body or BodyModel.template()).with_bone_lengths(estimate.bone_lengths)


def evaluate(
    truth: Truth,
    estimate: Estimate,
    body: BodyModel | None = None,
    *,
    scene: Scene | None = None,
    penetration_tolerance_m: float = DEFAULT_PENETRATION_TOLERANCE_M,
    calibration_times_s: Sequence[float] = CALIBRATION_TIMES_S,
    rig: Rig | None = None,
) -> dict[str, float | int | str | None]:
    """Every metric of the protocol for one estimate, as one flat JSON-serialisable row.

    Args:
        truth: ground truth of the recording.
        estimate: the method's output; frames paired with the truth by equal stamps.
        body: bone directions (and mass) of the body the estimate's ``q``
            refers to; the template when None. Its bone lengths are replaced
            by ``estimate.bone_lengths`` (see :func:`estimate_body`), and its
            rest directions give the long axes of the direction error.
        scene: its ground plane is the floor (default z = 0), its boxes
            supports too (:meth:`~egograph.recording.Scene.support_heights`).
        penetration_tolerance_m: depth [m] below which a frame does not penetrate.
        calibration_times_s: times [s] of the IMU offset error (plus the end).
        rig: the recording's nominal rig: which segment carries each IMU,
            for the twist / swing split of the mounting error (None without).

    Returns:
        ``{"method", "num_frames", <metric>: float | None, ...}``; the keys and
        their definitions are in the module docstring. None where a metric
        does not apply (no visibility, no truth rotation, no contact, ...).

    Raises:
        ValueError: no stamps match, stamps repeat, or shapes disagree.
    """
    scene = scene or Scene()
    if np.asarray(estimate.keypoints).shape[1:] != np.asarray(truth.keypoints).shape[1:]:
        raise ValueError(
            f"estimate keypoints {np.asarray(estimate.keypoints).shape} and truth keypoints "
            f"{np.asarray(truth.keypoints).shape} differ in keypoints per frame"
        )
    ti, ei = match_stamps(truth.stamps_ns, estimate.stamps_ns)
    est_body = estimate_body(estimate, body)
    kin = est_body.forward_kinematics(*BodyModel.from_q(np.asarray(estimate.q)[ei]))
    row: dict = {"method": estimate.method, "num_frames": int(ti.size)}
    row.update(_keypoint_metrics(truth, estimate, ti, ei))
    row.update(_bone_metrics(truth, kin, est_body, ti))
    row.update(_contact_metrics(truth, sole_points(est_body, kin), scene, ti, penetration_tolerance_m))
    imus = () if rig is None else rig.imus
    imu_axes = {p.name: est_body.long_axes([sk.SEGMENT_INDEX[p.segment]])[0] for p in imus
                if sk.SEGMENT_INDEX.get(p.segment) in sk.PRIMARY_CHILD}
    row.update(_calibration_metrics(truth, estimate, calibration_times_s, imu_axes))
    row["bone_length_cm"] = bone_length_error_cm(estimate.bone_lengths, truth.bone_lengths)
    if estimate.dynamics is not None:  # a physics stage's: its forces' vertical part over the body weight
        normal = np.asarray(scene.ground_normal, dtype=float) / np.linalg.norm(scene.ground_normal)
        vertical = np.asarray(estimate.dynamics.contact_forces) @ normal
        row["quiet_standing_force_bw"] = quiet_standing_force_bw(
            truth, estimate.stamps_ns, vertical.sum(axis=1) / (est_body.total_mass * GRAVITY_MPS2)
        )
    return row


# ------------------------------------------------------------------ tables


def _is_number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def summarise(
    rows: Sequence[Mapping], group_by: Sequence[str] = ("method",), ignore: Sequence[str] = ("seed",)
) -> list[dict]:
    """Means of the numeric fields of ``rows`` per group, ignoring None.

    Groups are the distinct values of the ``group_by`` fields, in order of
    first appearance; each summary row holds those fields, ``num_rows``, and
    the mean of every field whose values are numbers or None (None when all
    are None), except ``group_by`` and ``ignore``. Text fields are dropped.
    """
    groups: dict[tuple, list[Mapping]] = {}
    for r in rows:
        groups.setdefault(tuple(r.get(k) for k in group_by), []).append(r)
    keys = list(dict.fromkeys(k for r in rows for k in r if k not in group_by and k not in ignore))
    numeric = [k for k in keys if all(r.get(k) is None or _is_number(r.get(k)) for r in rows)]
    out = []
    for values, members in groups.items():
        summary = dict(zip(group_by, values))
        summary["num_rows"] = len(members)
        summary.update({k: _mean([r[k] for r in members if _is_number(r.get(k))]) for k in numeric})
        out.append(summary)
    return out


def markdown_table(
    summary: Sequence[Mapping], columns: Sequence[str] | Mapping[str, str], digits: int = 2
) -> str:
    """A Markdown table of ``summary`` rows.

    Args:
        columns: field names, or field name -> header.
        digits: decimals of floats; None shows as ``n/a``.
    """
    headers = dict(columns) if isinstance(columns, Mapping) else {c: c for c in columns}

    def cell(v) -> str:
        if v is None:
            return "n/a"
        if isinstance(v, float):
            return f"{v:.{digits}f}"
        return str(v).replace("|", "\\|")

    lines = [
        "| " + " | ".join(cell(h) for h in headers.values()) + " |",
        "|" + "|".join("---" for _ in headers) + "|",
    ]
    lines += ["| " + " | ".join(cell(r.get(k)) for k in headers) + " |" for r in summary]
    return "\n".join(lines) + "\n"
