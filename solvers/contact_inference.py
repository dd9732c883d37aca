"""Contact inference: which sole points stand on the floor, from the
current estimate (heights and speeds of its sole points) and the feet's
IMUs (their peak accelerations), between solver iterations.

::

    estimate --FK--> sole points (T, 2, P, 3) --heights, speeds--+
    feet's IMUs --peak accelerations (T, 2)----------------------+--> contact weights (T, 2, P) in [0, 1]
                                                                        --> the contact factors' weights

The weights are soft (sigmoids of height and speed), so re-inferring them on
each new estimate (iteratively re-weighted least squares) changes them
gradually. The contact and floor factors themselves are
:mod:`egograph.factors.contacts`; inferring their weights belongs to the
solvers, beside the problem (:mod:`egograph.solvers.graph`).
"""

from __future__ import annotations

import numpy as np

from egograph.factors.contacts import (
    NUM_FEET,
    POINTS_PER_FOOT,
    ContactConfig,
    _sole,
)
from egograph.factors.core import BodyBatch
from egograph.recording import Scene


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * x))


def sole_heights_and_speeds(
    p_world_sole: np.ndarray, stamps_ns: np.ndarray, scene: Scene
) -> tuple[np.ndarray, np.ndarray]:
    """Heights and horizontal speeds of the sole points over a sequence.

    Args:
        p_world_sole: (T, 2, P, 3) sole points [m] per frame and foot.
        stamps_ns: (T,) int64 frame stamps [ns].

    Returns ``heights`` (T, 2, P) [m] above the floor (or the box under
    each foot, :meth:`~egograph.recording.Scene.sole_support_offsets`) and ``speeds``
    (T, 2, P) [m/s] along the floor: the backward difference over
    (t-1, t), i.e. the interval of the contact factor of frame pair
    (t-1, t); frame 0 takes the first interval's (0 when T == 1).
    """
    p = np.asarray(p_world_sole, dtype=float)
    stamps_ns = np.asarray(stamps_ns)
    n, _ = scene.floor_plane()
    heights = scene.sole_support_heights(p)
    speeds = np.zeros(heights.shape)
    if p.shape[0] > 1:
        dt = np.diff(stamps_ns).astype(float) * 1e-9
        if not np.all(dt > 0):
            raise ValueError("stamps_ns must increase strictly")
        v = np.diff(p, axis=0) / dt[:, None, None, None]
        v -= (v @ n)[..., None] * n
        s = np.linalg.norm(v, axis=-1)
        speeds[1:] = s
        speeds[0] = s[0]
    return heights, speeds


def infer_contacts(
    sole_heights_m: np.ndarray,
    sole_speeds_mps: np.ndarray,
    config: ContactConfig,
    foot_acceleration_mps2: np.ndarray | None = None,
) -> np.ndarray:
    """(T, 2, P) soft contact weight in [0, 1] of each sole point in each frame.

    ``w_i = sigmoid((h0 - h_i) / dh) * sigmoid((v0 - v_i) / dv)`` with the
    thresholds ``h0 = contact_height_m``, ``v0 = contact_speed_mps`` and
    widths ``dh, dv`` of ``config``: a sole point is in contact when it is
    near the floor and slow. With ``still_acceleration_mps2`` set, a foot
    whose IMU measured the interval takes :func:`foot_stillness` in place of
    the speed term. Smooth, so re-evaluating it on each new estimate
    (iteratively re-weighted least squares) changes the weights gradually.
    :func:`egograph.factors.contacts.foot_contact_weights` gives each foot's.

    Args:
        sole_heights_m: (T, 2, P) sole point heights [m] above the floor.
        sole_speeds_mps: (T, 2, P) horizontal sole point speeds [m/s]
            (:func:`sole_heights_and_speeds`); with those, ``w[t]`` is the
            weight of the contact factor of frame pair (t-1, t).
        foot_acceleration_mps2: (T, 2) peak acceleration [m/s^2] of each
            foot's IMU over (t-1, t], NaN where none measured it; None: no IMU.
    """
    h = np.asarray(sole_heights_m, dtype=float)
    v = np.asarray(sole_speeds_mps, dtype=float)
    near = _sigmoid((config.contact_height_m - h) / config.contact_height_width_m)
    slow = _sigmoid((config.contact_speed_mps - v) / config.contact_speed_width_mps)
    if foot_acceleration_mps2 is None or config.still_acceleration_mps2 is None:
        return near * slow
    measured = ~np.isnan(np.asarray(foot_acceleration_mps2, dtype=float))[..., None]
    return near * np.where(measured, foot_stillness(foot_acceleration_mps2, config)[..., None], slow)


def foot_stillness(foot_acceleration_mps2: np.ndarray, config: ContactConfig) -> np.ndarray:
    """(T, 2) probability in [0, 1] that each foot stands still, from the peak
    acceleration (T, 2) [m/s^2] its IMU measured over each frame interval:
    ``sigmoid((a0 - a) / da)`` with ``a0 = still_acceleration_mps2`` and
    ``da = still_acceleration_width_mps2``; 1 where nothing was measured
    (NaN; :func:`infer_contacts` takes the estimate's speed there)."""
    a = np.asarray(foot_acceleration_mps2, dtype=float)
    still = _sigmoid((config.still_acceleration_mps2 - np.nan_to_num(a, nan=0.0)) / config.still_acceleration_width_mps2)
    return np.where(np.isnan(a), 1.0, still)


FOOT_IMU_SEGMENTS: tuple[tuple[str, ...], tuple[str, ...]] = (
    ("l_shank", "l_foot", "l_toes"),
    ("r_shank", "r_foot", "r_toes"),
)
"""Segments whose IMU measures a foot's stillness (left, right): the foot's
own and the shank's, whose sensor sits near the ankle. A thigh turns about
the hip while its foot stands, so its IMU is not used."""


def foot_of_imu_segment(segment: str) -> int | None:
    """0 (left) or 1 (right) for an IMU on a segment of :data:`FOOT_IMU_SEGMENTS`, else None."""
    for foot, segments in enumerate(FOOT_IMU_SEGMENTS):
        if segment in segments:
            return foot
    return None


def infer_contacts_from_batch(
    batch: BodyBatch,
    stamps_ns: np.ndarray,
    scene: Scene,
    config: ContactConfig,
    sole: tuple[np.ndarray, np.ndarray] | None = None,
    foot_acceleration_mps2: np.ndarray | None = None,
) -> np.ndarray:
    """(T, 2, P) contact weights (:func:`infer_contacts`) of the T consecutive
    frames of ``batch`` (stamps ``stamps_ns`` (T,) [ns]), e.g. the current
    estimate between solver iterations, with the feet's IMU accelerations
    (T, 2) [m/s^2] where measured."""
    segments, p_seg = _sole(batch, sole)
    p = batch.kin.points(segments, p_seg).reshape(batch.num_frames, NUM_FEET, POINTS_PER_FOOT, 3)
    return infer_contacts(*sole_heights_and_speeds(p, stamps_ns, scene), config, foot_acceleration_mps2)
