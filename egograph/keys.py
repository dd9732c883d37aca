"""GTSAM keys: the ONLY place that makes them.

Two layouts of the same unknowns:

* **nonlinear** (``gtsam.Values``, for CustomFactors and ISAM2):
  ``root(t)`` Pose3 ``T_world_pelvis``, ``joint(t, j)`` Rot3 ``R_local[j]``
  (j = 1..23), ``lengths()`` Vector(23) bone lengths [m],
  ``mounting(i)`` Rot3 ``R_seg_imu``, ``heading(i)`` Vector(1) [rad],
  ``clock_offset(i)`` Vector(1) [s], ``headset_clock_offset()`` Vector(1) [s];
* **increment** (the batch solver's linear systems): one tangent vector per
  frame ``config(t)`` (75 = root 6 + joints 69, the layout of
  :mod:`egograph.body.model`), ``lengths()`` (23), ``imu_calibration(i)``
  (5 = mounting rotation 3 + heading 1 + clock offset 1) and
  ``headset_clock_offset()`` (1).

Frame indices ``t`` are recording frame indices (integers), IMU indices
``i`` positions in the rig's IMU list.
"""

from __future__ import annotations

import gtsam

MAX_FRAMES = 2**40
"""Frame indices must stay below this (keys pack the joint into low bits)."""


def _frame_index(t: int) -> int:
    t = int(t)
    if not 0 <= t < MAX_FRAMES:
        raise ValueError(f"frame index {t} out of range")
    return t


def root(t: int) -> int:
    """Pose3 ``T_world_pelvis`` of frame ``t``."""
    return gtsam.symbol("x", _frame_index(t))


def joint(t: int, j: int) -> int:
    """Rot3 ``R_local[j]`` (1 <= j <= 23) of frame ``t``."""
    if not 1 <= j <= 23:
        raise ValueError(f"joint index {j} out of range 1..23")
    return gtsam.symbol("q", _frame_index(t) * 32 + j)


def config(t: int) -> int:
    """75-vector tangent increment of frame ``t`` (batch solver)."""
    return gtsam.symbol("b", _frame_index(t))


def lengths() -> int:
    """The 23 bone lengths [m] (or their increment)."""
    return gtsam.symbol("l", 0)


def mounting(i: int) -> int:
    """Rot3 ``R_seg_imu`` of IMU ``i``."""
    return gtsam.symbol("m", int(i))


def heading(i: int) -> int:
    """Vector(1) heading offset [rad] of IMU ``i``."""
    return gtsam.symbol("h", int(i))


def clock_offset(i: int) -> int:
    """Vector(1) clock offset [s] of IMU ``i`` (its stamps minus true time)."""
    return gtsam.symbol("o", int(i))


def headset_clock_offset() -> int:
    """Vector(1) clock offset [s] of the headset (its stamps minus true time), or its increment."""
    return gtsam.symbol("k", 0)


def imu_calibration(i: int) -> int:
    """5-vector increment [mounting rotation (3), heading (1), clock offset (1)] of IMU ``i`` (batch solver)."""
    return gtsam.symbol("c", int(i))
