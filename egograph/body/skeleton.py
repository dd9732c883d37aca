"""Topology and default shape of egograph's body: the SMPL 24-joint tree.

Frames (world and the body's rest pose): right-handed, x forward, y left,
z up, metres. In the rest pose the body stands upright facing +x with the
arms hanging at its sides and every segment frame aligned with the world, so
a joint rotation of identity means "as in the rest pose".

Each joint ``j`` (except the root) has a parent ``PARENTS[j]`` and a rest
offset: the position of ``j`` in its parent's segment frame. The offset is a
bone length times a unit direction; the body is parameterised by the vector
of the 23 bone lengths (one per non-root joint) and, optionally, per-skeleton
directions (retargeting fits them so that a mocap skeleton is reproduced
exactly).

The segment (rigid body) that starts at joint ``j`` is ``SEGMENTS[j]``.
"""

from __future__ import annotations

import numpy as np

JOINTS: tuple[str, ...] = (
    "pelvis",      # 0  root, free-flyer
    "l_hip",       # 1
    "r_hip",       # 2
    "spine1",      # 3
    "l_knee",      # 4
    "r_knee",      # 5
    "spine2",      # 6
    "l_ankle",     # 7
    "r_ankle",     # 8
    "spine3",      # 9
    "l_foot",      # 10 ball of the foot / toe base
    "r_foot",      # 11
    "neck",        # 12
    "l_collar",    # 13 sternoclavicular
    "r_collar",    # 14
    "head",        # 15
    "l_shoulder",  # 16 glenohumeral
    "r_shoulder",  # 17
    "l_elbow",     # 18
    "r_elbow",     # 19
    "l_wrist",     # 20
    "r_wrist",     # 21
    "l_hand",      # 22 end of the hand (knuckles)
    "r_hand",      # 23
)

PARENTS: tuple[int, ...] = (
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21,
)

SEGMENTS: tuple[str, ...] = (
    "pelvis",
    "l_thigh",
    "r_thigh",
    "lower_spine",
    "l_shank",
    "r_shank",
    "mid_spine",
    "l_foot",
    "r_foot",
    "upper_chest",
    "l_toes",
    "r_toes",
    "neck",
    "l_clavicle",
    "r_clavicle",
    "head",
    "l_upper_arm",
    "r_upper_arm",
    "l_forearm",
    "r_forearm",
    "l_hand",
    "r_hand",
    "l_fingers",
    "r_fingers",
)

NUM_JOINTS = len(JOINTS)
NUM_BONES = NUM_JOINTS - 1  # one bone (offset) per non-root joint

JOINT_INDEX = {name: i for i, name in enumerate(JOINTS)}
SEGMENT_INDEX = {name: i for i, name in enumerate(SEGMENTS)}

KEYPOINTS: tuple[str, ...] = (
    "head", "neck", "pelvis",
    "l_shoulder", "r_shoulder", "l_elbow", "r_elbow", "l_wrist", "r_wrist",
    "l_hip", "r_hip", "l_knee", "r_knee", "l_ankle", "r_ankle",
)
"""The 15 keypoints of the egovip profile; each sits at the joint of that name."""

KEYPOINT_JOINTS = np.array([JOINT_INDEX[k] for k in KEYPOINTS])

PRIMARY_CHILD: dict[int, int] = {
    0: 3, 3: 6, 6: 9, 9: 12, 12: 15,
    13: 16, 14: 17, 16: 18, 17: 19, 18: 20, 19: 21, 20: 22, 21: 23,
    1: 4, 2: 5, 4: 7, 5: 8, 7: 10, 8: 11,
}
"""The child joint that defines each segment's long axis (absent for ends)."""

IMU_SEGMENTS: tuple[str, ...] = (
    "l_forearm", "r_forearm", "l_shank", "r_shank",
    "l_upper_arm", "r_upper_arm", "l_thigh", "r_thigh",
)

LEFT_RIGHT_PAIRS: tuple[tuple[int, int], ...] = tuple(
    (i, JOINT_INDEX["r_" + n[2:]]) for i, n in enumerate(JOINTS) if n.startswith("l_")
)
"""(left joint, right joint) index pairs, for bone-length symmetry."""

TEMPLATE_HEIGHT = 1.75
"""Standing height [m] of the template (floor to top of head)."""

TEMPLATE_PELVIS_HEIGHT = 0.96
"""Height [m] of the pelvis joint above the floor in the template's rest pose."""

HEAD_TOP_ABOVE_HEAD_JOINT = 0.20
"""Distance [m] from the head joint (skull base) to the top of the head, template."""

# Template rest offsets [m], each in the parent's segment frame (= world at rest).
_TEMPLATE_OFFSETS = {
    "l_hip": (0.0, 0.09, -0.08),
    "r_hip": (0.0, -0.09, -0.08),
    "spine1": (-0.01, 0.0, 0.11),
    "l_knee": (0.0, 0.0, -0.40),
    "r_knee": (0.0, 0.0, -0.40),
    "spine2": (0.0, 0.0, 0.13),
    "l_ankle": (0.0, 0.0, -0.40),
    "r_ankle": (0.0, 0.0, -0.40),
    "spine3": (0.0, 0.0, 0.05),
    "l_foot": (0.13, 0.0, -0.06),
    "r_foot": (0.13, 0.0, -0.06),
    "neck": (0.0, 0.0, 0.21),
    "l_collar": (0.0, 0.07, 0.11),
    "r_collar": (0.0, -0.07, 0.11),
    "head": (0.01, 0.0, 0.09),
    "l_shoulder": (-0.01, 0.12, 0.03),
    "r_shoulder": (-0.01, -0.12, 0.03),
    "l_elbow": (0.0, 0.0, -0.28),
    "r_elbow": (0.0, 0.0, -0.28),
    "l_wrist": (0.0, 0.0, -0.25),
    "r_wrist": (0.0, 0.0, -0.25),
    "l_hand": (0.0, 0.0, -0.08),
    "r_hand": (0.0, 0.0, -0.08),
}


def template_offsets(height: float = TEMPLATE_HEIGHT) -> np.ndarray:
    """(24, 3) rest offsets [m] of a default adult of ``height`` [m]; row 0 is zero.

    Scales the template uniformly, which is how anthropometric tables scale
    segment lengths with stature to first order.
    """
    if not (0.5 < height < 2.6):
        raise ValueError(f"height must be a human stature in metres, got {height}")
    out = np.zeros((NUM_JOINTS, 3))
    for name, off in _TEMPLATE_OFFSETS.items():
        out[JOINT_INDEX[name]] = off
    return out * (height / TEMPLATE_HEIGHT)


def offsets_from_lengths(lengths: np.ndarray, directions: np.ndarray | None = None) -> np.ndarray:
    """(23,) bone lengths [m] (+ optional (24, 3) directions) -> (24, 3) offsets [m]."""
    lengths = np.asarray(lengths, dtype=float)
    if lengths.shape != (NUM_BONES,):
        raise ValueError(f"expected {NUM_BONES} bone lengths, got shape {lengths.shape}")
    if not np.all(np.isfinite(lengths)) or np.any(lengths <= 0):
        raise ValueError("bone lengths must be finite and positive")
    if directions is None:
        directions = template_offsets()
    d = np.asarray(directions, dtype=float).copy()
    norms = np.linalg.norm(d[1:], axis=-1, keepdims=True)
    d[1:] = d[1:] / norms
    d[0] = 0.0
    d[1:] *= lengths[:, None]
    return d


def lengths_of(offsets: np.ndarray) -> np.ndarray:
    """(24, 3) offsets -> (23,) bone lengths [m]."""
    return np.linalg.norm(np.asarray(offsets)[1:], axis=-1)


BONE_NAMES: tuple[str, ...] = tuple(f"{JOINTS[PARENTS[j]]}->{JOINTS[j]}" for j in range(1, NUM_JOINTS))
"""Name of each entry of the bone-length vector, ``parent->child``."""
