"""Motion of a real (or procedural) skeleton, in egograph's world frame.

A :class:`Motion` is what a BVH file holds once converted: the skeleton's own
joints, their global positions and rotations per frame. It is the input of
the simulator (which simulates on this skeleton, not on egograph's body
model) and of retargeting.

World frame: x forward, y left, z up, metres, floor at z = 0.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from egograph.recording import Box


@dataclass(frozen=True)
class Motion:
    """Global joint trajectories of one skeleton.

    Attributes:
        name: clip name (file stem).
        family: skeleton family key of :mod:`egograph.io.skeletons`
            ("bandai", "xsens", "cmu", "egograph").
        joint_names: (J,) names as in the source.
        parents: (J,) parent index, -1 for the root.
        offsets: (J, 3) rest offset [m] of each joint in its parent joint's
            frame (the source's local frame, units converted, axes not).
        end_offsets: (J, 3) offset [m] of each joint's End Site in its own
            frame, zero where it has none.
        frame_time_s: sampling period [s].
        p_world_joint: (T, J, 3) joint positions [m], world.
        R_world_joint: (T, J, 3, 3) rotation of each joint's local frame in
            the world (source local axes, so rest-pose conventions vary).
        boxes: the scene's boxes that the motion stands on (a procedural
            step-up's, :mod:`egograph.sim.step_up`); none for mocap, whose
            files hold no scene. The simulator puts them in the recording's scene.
    """

    name: str
    family: str
    joint_names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    end_offsets: np.ndarray
    frame_time_s: float
    p_world_joint: np.ndarray
    R_world_joint: np.ndarray
    boxes: tuple[Box, ...] = ()

    @property
    def num_frames(self) -> int:
        return int(self.p_world_joint.shape[0])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time_s

    @property
    def duration_s(self) -> float:
        return self.num_frames * self.frame_time_s

    def index(self, joint: str) -> int:
        try:
            return self.joint_names.index(joint)
        except ValueError:
            raise KeyError(f"motion {self.name!r} has no joint {joint!r}") from None

    def stamps_ns(self) -> np.ndarray:
        """(T,) int64 frame stamps [ns] from 0, exact multiples of the frame period."""
        period_ns = int(round(self.frame_time_s * 1e9))
        return np.arange(self.num_frames, dtype=np.int64) * period_ns


def resample_motion(motion: Motion, fps: float) -> Motion:
    """``motion`` resampled at ``fps`` [Hz] over the same time span.

    Positions follow a cubic spline through the frames, rotations a slerp
    between neighbouring frames (one per joint), so a rigid skeleton stays
    rigid to first order. Frames land at ``k / fps`` for ``k / fps`` within
    the original span.
    """
    from scipy.interpolate import CubicSpline
    from scipy.spatial.transform import Rotation, Slerp

    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    if motion.num_frames < 2:
        raise ValueError(f"motion {motion.name!r} has {motion.num_frames} frame(s); cannot resample")
    t_old = np.arange(motion.num_frames) * motion.frame_time_s
    t_new = np.arange(int(np.floor(t_old[-1] * fps + 1e-9)) + 1) / fps
    p = CubicSpline(t_old, motion.p_world_joint, axis=0)(t_new)
    R = np.empty((len(t_new),) + motion.R_world_joint.shape[1:])
    for j in range(motion.R_world_joint.shape[1]):
        R[:, j] = Slerp(t_old, Rotation.from_matrix(motion.R_world_joint[:, j]))(t_new).as_matrix()
    return replace(motion, frame_time_s=1.0 / fps, p_world_joint=p, R_world_joint=R)
