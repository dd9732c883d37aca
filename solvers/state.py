"""The unknowns of the graph: every frame's body configuration, the bone
lengths and the IMU calibrations."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from egograph.factors.core import CalibrationState


@dataclass(frozen=True)
class State:
    """The unknowns of a whole recording.

    Attributes:
        T_world_pelvis: (T, 4, 4) root poses; R_local: (T, 23, 3, 3) joint rotations.
        lengths: (23,) bone lengths [m].
        calib: IMU calibrations, indexed by rig IMU index.
    """

    T_world_pelvis: np.ndarray
    R_local: np.ndarray
    lengths: np.ndarray
    calib: CalibrationState
