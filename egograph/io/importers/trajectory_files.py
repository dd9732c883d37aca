"""Head trajectories from a headset's tracker (VSLAM), as pose streams of
the tracked device frame in the tracker's world.

TUM (``t tx ty tz qx qy qz qw``; the TUM RGB-D benchmark's format, written by ORB-SLAM, OpenVINS, evo)
    Whitespace-separated, ``#`` comments, time in seconds, position [m],
    quaternion x-first, device to world.
Aria MPS ``closed_loop_trajectory.csv``
    CSV with a header; the columns read are ``tracking_timestamp_us``,
    ``tx_world_device``, ``ty_world_device``, ``tz_world_device``,
    ``qx_world_device`` ... ``qw_world_device`` and ``gravity_x_world``,
    ``gravity_y_world``, ``gravity_z_world`` [m/s^2] (others are ignored).

egograph's world has z up. :func:`level_world` rotates the tracker's world
about a horizontal axis so that its gravity points along -z (TUM carries no
gravity: the rig file gives it, -z by default); the heading stays the
tracker's.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from egograph import lie
from egograph.io.importers import ImportFileError
from egograph.io.importers.tables import as_float, drop_nonfinite_rows, read_table, stamps_ns

ARIA_COLUMNS = (
    "tracking_timestamp_us",
    "tx_world_device", "ty_world_device", "tz_world_device",
    "qx_world_device", "qy_world_device", "qz_world_device", "qw_world_device",
)
ARIA_GRAVITY = ("gravity_x_world", "gravity_y_world", "gravity_z_world")


@dataclass(frozen=True)
class Trajectory:
    """Poses of the tracked device: stamps (N,) int64 ns on the tracker's
    clock, ``p_world_device`` (N, 3) [m], ``q_world_device`` (N, 4) (w, x, y,
    z), and the tracker world's gravity (3,) [m/s^2] where the file gives it."""

    stamps_ns: np.ndarray
    p_world_device: np.ndarray
    q_world_device: np.ndarray
    gravity_world: np.ndarray | None = None


def _poses(path: Path, t: np.ndarray, scale_to_ns: float, p: np.ndarray, q_xyzw: np.ndarray) -> Trajectory:
    p, q_xyzw = as_float(p), as_float(q_xyzw)
    ok = drop_nonfinite_rows(path, np.column_stack([as_float(t), p, q_xyzw]), "pose")
    q = lie.quat_xyzw_to_wxyz(q_xyzw[ok])
    try:
        q = lie.check_unit_quaternions(q, f"{path}: quaternion of pose row")
    except lie.QuaternionError as exc:
        raise ImportFileError(str(exc)) from None
    return Trajectory(stamps_ns(path, t[ok], scale_to_ns), p[ok], q)


def read_tum(path: str | Path) -> Trajectory:
    """A TUM trajectory file (module docstring)."""
    table = read_table(path, delimiter=None)
    if table.columns is not None or table.values.shape[1] != 8:
        raise ImportFileError(f"{path}: a TUM trajectory has 8 numbers per line (t tx ty tz qx qy qz qw), "
                              f"got {table.values.shape[1] if table.columns is None else 'a header line'}")
    v = table.values
    return _poses(table.path, v[:, 0], 1e9, v[:, 1:4], v[:, 4:8])


def read_aria_trajectory(path: str | Path) -> Trajectory:
    """An Aria MPS closed-loop trajectory (module docstring); its gravity is
    the median of the rows' ``gravity_*_world``."""
    table = read_table(path)
    needed = ARIA_COLUMNS + ARIA_GRAVITY
    missing = [c for c in needed if table.columns is None or c not in table.columns]
    if missing:
        raise ImportFileError(f"{path}: missing Aria MPS columns {missing}")
    col = table.column
    traj = _poses(table.path, col(ARIA_COLUMNS[0]), 1e3, np.column_stack([col(c) for c in ARIA_COLUMNS[1:4]]),
                  np.column_stack([col(c) for c in ARIA_COLUMNS[4:8]]))
    g = as_float(np.column_stack([col(c) for c in ARIA_GRAVITY]))
    g = np.median(g[np.all(np.isfinite(g), axis=1)], axis=0) if np.any(np.isfinite(g).all(axis=1)) else None
    return Trajectory(traj.stamps_ns, traj.p_world_device, traj.q_world_device, g)


READERS = {"tum": read_tum, "aria": read_aria_trajectory}
"""Trajectory format (the rig file's ``headset.format``) -> its reader."""


def level_world(gravity_world: np.ndarray, where: str) -> np.ndarray:
    """(3, 3) ``R_level_world``: the smallest rotation taking the tracker
    world's gravity direction onto -z (egograph's down)."""
    g = np.asarray(gravity_world, dtype=float)
    norm = np.linalg.norm(g)
    if not (np.all(np.isfinite(g)) and 5.0 < norm < 15.0):
        raise ImportFileError(f"{where}: gravity {g.tolist()} is not a plausible gravity vector (|g| {norm:.2f} m/s^2)")
    return lie.minimal_rotation(g / norm, np.array([0.0, 0.0, -1.0]))
