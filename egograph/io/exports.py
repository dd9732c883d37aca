"""Export an estimate to the formats other tools read: SMPL/AMASS ``.npz``,
C3D, OpenSim TRC and MOT.

Why: users take egograph's motion into AMASS-based learning tools, lab
motion-capture software (C3D) and OpenSim, none of which reads MCAP or BVH.

::

    Estimate --q--------> (T_world_pelvis, R_local) --> <stem>.smpl.npz   SMPL axis-angle, AMASS keys
             |                                     \\-> <stem>.mot        OpenSim joint angles [deg]
             \\--keypoints (N, K, 3) [m] -----------> <stem>.c3d        markers [mm], z up
                                                  \\-> <stem>.trc        OpenSim markers [mm], y up

Every file is written through :func:`egograph.io.atomic.atomic_output`: a
reader sees the old file or the complete new one, never half of one. Each
format has a reader here too (what the round-trip tests use).

**Time.** C3D, TRC and AMASS hold one frame rate and no stamps.
:func:`frame_grid` fits the period to the stamps (least squares through the
first one) and gives each frame its slot ``round((t - t0) / period)``. A
stamp more than :data:`JITTER_WARN_FRACTION` of a period off its slot is
logged as a warning (the files then carry that timing error, at most half a
period); two frames in one slot are refused. Missing slots (dropped camera
frames) are written as invalid markers in C3D and TRC, so that their time
axis stays true; the SMPL file has no invalid frames and keeps the frames
back to back, with a warning. MOT has a time column and carries the true
stamps ``(t - t0)`` [s].

**SMPL (AMASS npz).** Frames in names: ``W`` the world, ``seg`` an egograph
segment frame, ``c`` SMPL's canonical axes (x to the body's left, y up, z
forward), ``S`` an SMPL joint's frame. egograph's rest pose (every
``R_local = I``) stands upright facing +x of its segment axes (x forward, y
left, z up) with the arms hanging (:mod:`egograph.body.skeleton`); SMPL's rest
pose is a T-pose in ``c``, with every joint frame aligned with ``c``. A point
``u`` fixed on segment ``j`` (its frame) lies at ``v = R_c_seg[j] u`` on the
SMPL rest body, with

    R_c_seg[j] = R_c_ego @ D_j,
    R_c_ego = [[0, 1, 0], [0, 0, 1], [1, 0, 0]]   (x_c = y, y_c = z, z_c = x),

and ``D_j`` the rest-pose correction: ``Rx(+90 deg)`` for the segments of the
left arm (upper arm, forearm, hand, fingers), which lifts the hanging arm to
horizontal about the forward axis, ``Rx(-90 deg)`` for the right arm, and
``I`` elsewhere (legs, spine, head, clavicles already stand as in the
T-pose). Equating the world position of every such point on both bodies
gives, for every frame,

    R_W_S[j]  = R_W_seg[j] @ R_c_seg[j]^T
    poses[0]  = Log(R_W_pelvis @ R_c_seg[0]^T)                       (global orient)
    poses[j]  = Log(R_W_S[par]^T R_W_S[j]) = Log(R_c_seg[par] @ R_local[j] @ R_c_seg[j]^T)
    trans     = p_W_pelvis - J_0

with ``j`` in SMPL's joint order, which is egograph's (:data:`SMPL_JOINTS`),
``par`` its parent, ``Log`` the rotation vector [rad]. SMPL places its pelvis
at ``J_0(betas) + trans`` with ``J_0`` unrotated in the world (the global
orient turns the body about its pelvis), so ``trans`` subtracts the pelvis
rest position :data:`SMPL_PELVIS_REST_M` of the neutral mean shape: a neutral
SMPL body with ``betas = 0`` then has its pelvis on egograph's. The file's
world is egograph's ``W`` (z up, as AMASS's worlds; AMASS fixes no
horizontal axes), so no world rotation is folded in. The SMPL-topology
skeleton whose rest bones are ``J[j] - J[par] = R_c_seg[par] @ o[j]``
(egograph's rest offsets ``o`` put into the T-pose) reproduces egograph's
joint positions exactly under these poses; a real SMPL body has its own rest
directions (wider hips, feet turned out), a few degrees from egograph's, so
its joints follow within those. ``betas`` is written as zeros(10): ``trans``
is computed for that shape, and AMASS readers index ``betas[:10]`` (egograph's
bone lengths cannot become betas without the SMPL model file).

**OpenSim (TRC, MOT).** OpenSim's ground is y up, x forward, z to the
right; egograph's world and segment axes are turned into it by
``R_osim_ego = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]`` (x_o = x, y_o = z,
z_o = -y), for positions ``p_o = R_osim_ego p`` and rotations
``R_o = R_osim_ego R R_osim_ego^T`` (so the rest pose stays the identity).
C3D keeps egograph's z-up world: lab C3D files are z up.

MOT columns (egograph has no OpenSim model, so these are its own
coordinates): ``time`` [s]; ``pelvis_tx, pelvis_ty, pelvis_tz`` [m], the
pelvis position in OpenSim's ground; then, for the pelvis (its orientation in
ground) and every other egograph joint (``R_local``, child segment in its
parent's frame), ``<joint>_rz, <joint>_rx, <joint>_ry`` [deg], body-fixed
(intrinsic) Z-X-Y angles in OpenSim axes, ``R_o = Rz(rz) Rx(rx) Ry(ry)``:
flexion about the lateral axis first, ab/adduction about the forward axis,
axial rotation about the long axis last, the order of OpenSim's gait models
(hip flexion and knee extension positive). Each column is unwrapped over
time (no 360-degree jumps).
"""

from __future__ import annotations

import logging
import os
import re
import tempfile
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.io.atomic import atomic_output, check_output
from egograph.recording import Estimate

log = logging.getLogger(__name__)

__all__ = [
    "EXPORT_FORMATS",
    "FORMATS",
    "FrameGrid",
    "JointAngles",
    "Markers",
    "SmplMotion",
    "body_pose_from_mot",
    "body_pose_from_smpl",
    "export_paths",
    "frame_grid",
    "mot_columns",
    "parse_export_formats",
    "read_c3d",
    "read_mot",
    "read_smpl",
    "read_trc",
    "smpl_pose_from_body",
    "smpl_rest_rotations",
    "write_c3d",
    "write_exports",
    "write_mot",
    "write_smpl",
    "write_trc",
]

JITTER_WARN_FRACTION = 0.1
"""Warn when a stamp is further than this fraction of a period from its slot
on the fitted fixed-rate grid (camera stamps jitter by well under 1 %)."""

MARKER_UNITS_SCALE = {"m": 1.0, "cm": 0.01, "mm": 0.001}
"""Metres per unit of the marker units the readers accept."""

# --------------------------------------------------------------------------
# axes
# --------------------------------------------------------------------------

R_C_EGO = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
"""SMPL canonical axes (x left, y up, z forward) from egograph's (x forward, y left, z up)."""

R_OSIM_EGO = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
"""OpenSim axes (x forward, y up, z right) from egograph's (x forward, y left, z up)."""

for _R in (R_C_EGO, R_OSIM_EGO):
    _R.setflags(write=False)

# --------------------------------------------------------------------------
# SMPL conventions
# --------------------------------------------------------------------------

SMPL_JOINTS: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck",
    "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hand", "right_hand",
)
"""SMPL's 24 joints, in the order of its ``poses`` vector."""

SMPL_PARENTS: tuple[int, ...] = (
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21,
)
"""Parent of each SMPL joint (SMPL's kinematic tree)."""


def _egograph_joint_of_smpl(name: str) -> str:
    """SMPL joint name -> egograph joint name ("left_knee" -> "l_knee")."""
    return re.sub(r"^(left|right)_", lambda m: m[1][0] + "_", name)


SMPL_TO_EGOGRAPH = np.array([sk.JOINT_INDEX[_egograph_joint_of_smpl(n)] for n in SMPL_JOINTS])
"""(24,) egograph joint index of each SMPL joint: the identity, egograph's body
being SMPL's tree (the maths needs the same parents; the tests check both)."""

SMPL_PELVIS_REST_M = np.array([-0.0018, -0.2233, 0.0282])
"""Pelvis rest position ``J_0`` [m] of the neutral SMPL model with ``betas = 0``,
in SMPL's canonical axes (its joint regressor applied to its mean template,
as public code that loads the model lists it; no model file ships here).
``trans`` is the pelvis position minus this (module docstring); a body
loaded with another model file (male, female, SMPL-H) sits off by the
difference of its ``J_0``, up to about 2 cm."""
SMPL_PELVIS_REST_M.setflags(write=False)

SMPL_NUM_BETAS = 10
"""Length of the ``betas`` vector written (zeros: the mean shape)."""

_LEFT_ARM = ("l_shoulder", "l_elbow", "l_wrist", "l_hand")
_RIGHT_ARM = ("r_shoulder", "r_elbow", "r_wrist", "r_hand")


def smpl_rest_rotations() -> np.ndarray:
    """(24, 3, 3) ``R_c_seg[j]``: egograph segment ``j``'s axes -> SMPL's rest
    (T-pose) canonical axes, ``R_C_EGO @ D_j`` (module docstring). Indexed by
    joint: segment ``j`` starts at joint ``j``."""
    D = np.tile(np.eye(3), (sk.NUM_JOINTS, 1, 1))
    for names, angle in ((_LEFT_ARM, np.pi / 2), (_RIGHT_ARM, -np.pi / 2)):
        for name in names:
            D[sk.JOINT_INDEX[name]] = lie.rot_x(angle)
    return R_C_EGO @ D


def smpl_pose_from_body(T_world_pelvis: np.ndarray, R_local: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """egograph configuration -> SMPL pose in egograph's world.

    Args:
        T_world_pelvis: (N, 4, 4) root poses; R_local: (N, 23, 3, 3).

    Returns:
        poses: (N, 24, 3) rotation vectors [rad], SMPL joint order, and
        trans: (N, 3) [m] (module docstring).
    """
    R_c_seg = smpl_rest_rotations()
    par = np.array(sk.PARENTS[1:])
    R_smpl_local = np.empty((len(T_world_pelvis), sk.NUM_JOINTS, 3, 3))
    R_smpl_local[:, 0] = T_world_pelvis[:, :3, :3] @ R_c_seg[0].T
    R_smpl_local[:, 1:] = R_c_seg[par] @ R_local @ np.swapaxes(R_c_seg[1:], -1, -2)
    poses = lie.so3_log(R_smpl_local[:, SMPL_TO_EGOGRAPH])
    trans = T_world_pelvis[:, :3, 3] - SMPL_PELVIS_REST_M
    return poses, trans


def body_pose_from_smpl(poses: np.ndarray, trans: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`smpl_pose_from_body`: (N, 24, 3) poses [rad] and
    (N, 3) trans [m] -> ((N, 4, 4) T_world_pelvis, (N, 23, 3, 3) R_local)."""
    R_c_seg = smpl_rest_rotations()
    par = np.array(sk.PARENTS[1:])
    R_smpl_local = np.empty((len(poses), sk.NUM_JOINTS, 3, 3))
    R_smpl_local[:, SMPL_TO_EGOGRAPH] = lie.so3_exp(np.asarray(poses, dtype=float))
    R_world_pelvis = R_smpl_local[:, 0] @ R_c_seg[0]
    R_local = np.swapaxes(R_c_seg[par], -1, -2) @ R_smpl_local[:, 1:] @ R_c_seg[1:]
    return lie.make_pose(R_world_pelvis, np.asarray(trans, dtype=float) + SMPL_PELVIS_REST_M), R_local


# --------------------------------------------------------------------------
# time
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class FrameGrid:
    """The estimate's frames on a fixed-rate grid.

    Attributes:
        rate_hz: the fitted frame rate [1/s].
        slots: (N,) int64 grid index of each frame (0 for the first, strictly increasing).
        jitter_s: largest distance [s] of a stamp from its slot.
    """

    rate_hz: float
    slots: np.ndarray
    jitter_s: float

    @property
    def num_slots(self) -> int:
        """Frames of the fixed-rate file: the estimate's plus the missing ones."""
        return int(self.slots[-1]) + 1

    @property
    def missing(self) -> int:
        """Slots no estimate frame falls in (dropped frames)."""
        return self.num_slots - len(self.slots)


def frame_grid(stamps_ns: np.ndarray) -> FrameGrid:
    """Fit a fixed frame rate to (N,) int64 stamps [ns] (module docstring, Time).

    The period starts as the median stamp difference; the slots are the
    rounded multiples of it; the period is then refitted by least squares
    ``t - t0 = slot * period`` and the slots taken again, so that a long
    recording does not drift off its grid.

    Raises:
        ValueError: fewer than 2 frames, stamps that do not increase, or two
            frames in one slot.
    """
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    if stamps.ndim != 1 or len(stamps) < 2:
        raise ValueError(f"a fixed-rate file needs at least 2 frames to have a rate, the estimate has {stamps.size}")
    if np.any(np.diff(stamps) <= 0):
        raise ValueError("the estimate's stamps do not increase")
    rel = (stamps - stamps[0]).astype(float)
    period = float(np.median(np.diff(stamps)))
    for _ in range(2):
        slots = np.rint(rel / period).astype(np.int64)
        period = float(np.dot(rel, slots) / np.dot(slots, slots))
    slots = np.rint(rel / period).astype(np.int64)
    if np.any(np.diff(slots) < 1):
        raise ValueError(
            f"the estimate's stamps are too irregular for a fixed-rate file: two frames fall within one "
            f"period ({period * 1e-6:.3f} ms)"
        )
    jitter = float(np.max(np.abs(rel - slots * period)))
    grid = FrameGrid(rate_hz=1e9 / period, slots=slots, jitter_s=jitter * 1e-9)
    if jitter > JITTER_WARN_FRACTION * period:
        log.warning("stamps are up to %.2f ms off a fixed %.4g Hz grid: fixed-rate exports carry that timing error",
                    jitter * 1e-6, grid.rate_hz)
    if grid.missing:
        log.info("%d frames missing on the %.4g Hz grid", grid.missing, grid.rate_hz)
    return grid


# --------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------


def _configuration(estimate: Estimate) -> tuple[np.ndarray, np.ndarray]:
    """The estimate's (T_world_pelvis, R_local); refuses a non-finite q."""
    q = np.asarray(estimate.q, dtype=float)
    if q.ndim != 2 or q.shape[0] != len(estimate.stamps_ns):
        raise ValueError(f"q must be (N, 99) with N = {len(estimate.stamps_ns)} frames, got {q.shape}")
    bad = ~np.all(np.isfinite(q), axis=tuple(range(1, q.ndim)))
    if np.any(bad):
        raise ValueError(f"the estimate's configuration q is not finite at frame {int(np.argmax(bad))}: "
                         "no joint angles can be written")
    return BodyModel.from_q(q)


def _keypoints(estimate: Estimate, names: Sequence[str]) -> np.ndarray:
    """(N, K, 3) keypoints [m]; infinities become NaN (invalid markers)."""
    p = np.array(estimate.keypoints, dtype=float)
    if p.ndim != 3 or p.shape[0] != len(estimate.stamps_ns) or p.shape[2] != 3:
        raise ValueError(f"keypoints must be (N, K, 3) with N = {len(estimate.stamps_ns)} frames, got {p.shape}")
    if p.shape[1] != len(names):
        raise ValueError(f"{len(names)} keypoint names for {p.shape[1]} keypoints")
    p[~np.isfinite(p)] = np.nan
    return p


def _keypoint_sigma(estimate: Estimate) -> np.ndarray | None:
    """(N, K) marginal keypoint standard deviation [m], or None."""
    if estimate.keypoint_sigma is None:
        return None
    sigma = np.asarray(estimate.keypoint_sigma, dtype=float)
    return sigma if sigma.shape == np.shape(estimate.keypoints)[:2] else None


# --------------------------------------------------------------------------
# SMPL npz
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class SmplMotion:
    """What an AMASS-style SMPL file holds.

    Attributes:
        poses: (N, 24, 3) rotation vectors [rad], SMPL joint order.
        trans: (N, 3) root translation [m] (pelvis = trans + J_0(betas)).
        frame_rate_hz: ``mocap_framerate``.
        gender: "neutral", "male" or "female".
        betas: (B,) shape coefficients.
    """

    poses: np.ndarray
    trans: np.ndarray
    frame_rate_hz: float
    gender: str
    betas: np.ndarray


def write_smpl(path: str | os.PathLike, estimate: Estimate) -> None:
    """Write the estimate as an AMASS-style SMPL ``.npz`` (atomically).

    Keys: ``poses`` (N, 72) [rad], ``trans`` (N, 3) [m], ``mocap_framerate``
    and ``mocap_frame_rate`` (AMASS's SMPL+H and SMPL-X spellings) [1/s],
    ``gender`` "neutral", ``betas`` zeros(10); maths in the module docstring.
    No SMPL model file is needed.
    """
    grid = frame_grid(estimate.stamps_ns)
    if grid.missing:
        log.warning("%s: %d frames are missing on the %.4g Hz grid; an SMPL file has no invalid frames, so its "
                    "frames are written back to back", path, grid.missing, grid.rate_hz)
    poses, trans = smpl_pose_from_body(*_configuration(estimate))
    arrays = {
        "poses": poses.reshape(len(poses), -1),
        "trans": trans,
        "mocap_framerate": np.array(grid.rate_hz),
        "mocap_frame_rate": np.array(grid.rate_hz),
        "gender": np.array("neutral"),
        "betas": np.zeros(SMPL_NUM_BETAS),
    }
    with atomic_output(path, "wb") as f:
        np.savez(f, **arrays)
    log.info("wrote %s (%d frames, SMPL axis-angle at %.4g Hz)", path, len(poses), grid.rate_hz)


def read_smpl(path: str | os.PathLike) -> SmplMotion:
    """Read an AMASS-style SMPL ``.npz`` (the first 24 joints of ``poses``:
    SMPL+H and SMPL-X files carry hand joints after them)."""
    with np.load(path, allow_pickle=False) as data:
        poses = np.asarray(data["poses"], dtype=float)
        if poses.ndim != 2 or poses.shape[1] < 72:
            raise ValueError(f"{path}: poses must be (N, >= 72), got {poses.shape}")
        rate_key = "mocap_framerate" if "mocap_framerate" in data else "mocap_frame_rate"
        return SmplMotion(
            poses=poses[:, :72].reshape(-1, 24, 3),
            trans=np.asarray(data["trans"], dtype=float),
            frame_rate_hz=float(data[rate_key]),
            gender=str(data["gender"]) if "gender" in data else "neutral",
            betas=np.asarray(data["betas"], dtype=float) if "betas" in data else np.zeros(SMPL_NUM_BETAS),
        )


# --------------------------------------------------------------------------
# markers: C3D and TRC
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class Markers:
    """Marker trajectories read back from a C3D or TRC file, in egograph's world.

    Attributes:
        names: (K,) marker labels.
        rate_hz: the file's frame rate [1/s].
        p_world_marker: (F, K, 3) [m]; NaN where a marker is invalid.
        residual_m: (F, K) C3D residual [m] (-1 invalid), None for TRC.
    """

    names: tuple[str, ...]
    rate_hz: float
    p_world_marker: np.ndarray
    residual_m: np.ndarray | None = None

    @property
    def times_s(self) -> np.ndarray:
        """(F,) frame times [s] from the first frame."""
        return np.arange(self.p_world_marker.shape[0]) / self.rate_hz


def _on_grid(values: np.ndarray, grid: FrameGrid, fill: float) -> np.ndarray:
    """Place (N, ...) per-frame values in their (num_slots, ...) grid slots, ``fill`` elsewhere."""
    out = np.full((grid.num_slots,) + values.shape[1:], fill, dtype=float)
    out[grid.slots] = values
    return out


def write_c3d(path: str | os.PathLike, estimate: Estimate, keypoint_names: Sequence[str] = sk.KEYPOINTS) -> None:
    """Write the keypoints as C3D markers (atomically), with ezc3d.

    Markers in mm (``POINT:UNITS`` "mm") in egograph's z-up world, labelled
    with the keypoint names, at the fitted frame rate. A NaN keypoint or a
    missing frame is an invalid marker (zero coordinates, residual -1); a
    valid one's residual is the estimate's keypoint sigma where it has one,
    else 0 (C3D: a computed point). C3D keeps a residual in one byte of
    ``POINT:SCALE`` units (1 mm here): it is rounded to whole millimetres
    and clipped to :data:`C3D_MAX_RESIDUAL_MM`.
    """
    import ezc3d

    names = tuple(keypoint_names)
    grid = frame_grid(estimate.stamps_ns)
    keypoints = _keypoints(estimate, names)
    sigma = _keypoint_sigma(estimate)
    sigma_mm = np.zeros(keypoints.shape[:2]) if sigma is None else np.where(np.isfinite(sigma), sigma * 1e3, 0.0)
    sigma_mm = np.clip(np.rint(sigma_mm), 0.0, C3D_MAX_RESIDUAL_MM)  # one byte of whole millimetres
    p = _on_grid(keypoints, grid, np.nan) * 1e3  # (F, K, 3) [mm]
    residual = _on_grid(sigma_mm, grid, -1.0)  # (F, K)
    invalid = np.isnan(p).any(axis=-1)
    residual[invalid] = -1.0
    p[invalid] = 0.0
    c3d = ezc3d.c3d()
    point = c3d["parameters"]["POINT"]
    point["RATE"]["value"] = np.array([grid.rate_hz])
    point["LABELS"]["value"] = names
    point["UNITS"]["value"] = ["mm"]
    points = np.ones((4, len(names), grid.num_slots))
    points[:3] = np.transpose(p, (2, 1, 0))
    c3d["data"]["points"] = points
    c3d["data"]["meta_points"] = {"residuals": residual.T[None]}
    with tempfile.TemporaryDirectory(prefix="egograph-c3d-") as tmp:
        scratch = Path(tmp) / "out.c3d"
        c3d.write(str(scratch))  # ezc3d writes to a path only: copy the finished file in atomically
        data = scratch.read_bytes()
    with atomic_output(path, "wb") as f:
        f.write(data)
    log.info("wrote %s (%d frames, %d markers at %.4g Hz, %d invalid)", path, grid.num_slots, len(names),
             grid.rate_hz, int(invalid.sum()))


def read_c3d(path: str | os.PathLike) -> Markers:
    """Read a C3D file's markers with ezc3d (units from ``POINT:UNITS``)."""
    import ezc3d

    c3d = ezc3d.c3d(str(path))
    point = c3d["parameters"]["POINT"]
    units = str(point["UNITS"]["value"][0]).strip().lower() if "UNITS" in point else "mm"
    if units not in MARKER_UNITS_SCALE:
        raise ValueError(f"{path}: marker units {units!r} are not one of {sorted(MARKER_UNITS_SCALE)}")
    scale = MARKER_UNITS_SCALE[units]
    points = np.asarray(c3d["data"]["points"], dtype=float)  # (4, K, F), NaN where invalid
    residual = np.asarray(c3d["data"]["meta_points"]["residuals"], dtype=float)[0].T  # (F, K)
    return Markers(
        names=tuple(str(n).strip() for n in point["LABELS"]["value"]),
        rate_hz=float(point["RATE"]["value"][0]),
        p_world_marker=np.transpose(points[:3], (2, 1, 0)) * scale,
        residual_m=np.where(residual < 0, -1.0, residual * scale),
    )


C3D_MAX_RESIDUAL_MM = 255.0
"""Largest residual a C3D point holds (one byte of 1 mm units; ezc3d would wrap larger ones)."""

_TRC_DECIMALS = 5
"""Decimals of the TRC's millimetres (10 nm: below float64 noise of the estimate)."""


def write_trc(path: str | os.PathLike, estimate: Estimate, keypoint_names: Sequence[str] = sk.KEYPOINTS) -> None:
    """Write the keypoints as an OpenSim TRC marker file (atomically).

    Tab-separated, OpenSim's five header lines (``PathFileType 4 (X/Y/Z)``;
    ``DataRate CameraRate NumFrames NumMarkers Units OrigDataRate
    OrigDataStartFrame OrigNumFrames`` and their values; ``Frame# Time`` and
    the marker names; ``X1 Y1 Z1 ...``), a blank line, then one row per grid
    slot: frame number from 1, time [s] = slot / rate, positions [mm] in
    OpenSim's y-up ground (module docstring). Invalid markers and missing
    frames are written ``NaN``, which OpenSim reads as missing (it refuses
    rows whose trailing fields are empty, the other common spelling).
    """
    names = tuple(keypoint_names)
    if any(re.search(r"\s", n) or not n for n in names):
        raise ValueError(f"TRC marker names must be non-empty and without whitespace, got {names}")
    grid = frame_grid(estimate.stamps_ns)
    p_ego = _on_grid(_keypoints(estimate, names), grid, np.nan)
    p_osim = np.einsum("ij,fkj->fki", R_OSIM_EGO, p_ego) * 1e3  # [mm]
    rate = f"{grid.rate_hz:.6f}"
    lines = [
        f"PathFileType\t4\t(X/Y/Z)\t{Path(path).name}",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
        f"{rate}\t{rate}\t{grid.num_slots}\t{len(names)}\tmm\t{rate}\t1\t{grid.num_slots}",
        "Frame#\tTime\t" + "\t".join(f"{n}\t\t" for n in names),
        "\t\t" + "\t".join(f"X{i}\tY{i}\tZ{i}" for i in range(1, len(names) + 1)),
        "",
    ]
    for slot in range(grid.num_slots):
        values = ("NaN" if np.isnan(v) else f"{v:.{_TRC_DECIMALS}f}" for v in p_osim[slot].reshape(-1))
        lines.append(f"{slot + 1}\t{slot / grid.rate_hz:.9f}\t" + "\t".join(values))
    with atomic_output(path, "w") as f:
        f.write("\n".join(lines) + "\n")
    log.info("wrote %s (%d frames, %d markers at %.4g Hz)", path, grid.num_slots, len(names), grid.rate_hz)


def read_trc(path: str | os.PathLike) -> Markers:
    """Read an OpenSim TRC marker file into egograph's world [m] (``NaN`` or empty fields: missing)."""
    with open(path, encoding="utf-8") as f:
        lines = f.read().splitlines()
    if len(lines) < 5 or not lines[0].startswith("PathFileType"):
        raise ValueError(f"{path}: not a TRC file (no PathFileType header)")
    header = dict(zip(lines[1].split("\t"), lines[2].split("\t")))
    units = header.get("Units", "mm").strip().lower()
    if units not in MARKER_UNITS_SCALE:
        raise ValueError(f"{path}: marker units {units!r} are not one of {sorted(MARKER_UNITS_SCALE)}")
    names = tuple(n for n in lines[3].split("\t")[2:] if n.strip())
    num_markers = int(header["NumMarkers"])
    if len(names) != num_markers:
        raise ValueError(f"{path}: {len(names)} marker names for NumMarkers {num_markers}")
    rows = [line.split("\t") for line in lines[5:] if line.strip()]
    p = np.full((len(rows), num_markers * 3), np.nan)
    for i, row in enumerate(rows):
        for j, field in enumerate(row[2:2 + 3 * num_markers]):
            if field.strip():
                p[i, j] = float(field)
    p_osim = p.reshape(len(rows), num_markers, 3) * MARKER_UNITS_SCALE[units]
    return Markers(
        names=names,
        rate_hz=float(header["DataRate"]),
        p_world_marker=np.einsum("ji,fkj->fki", R_OSIM_EGO, p_osim),
    )


# --------------------------------------------------------------------------
# joint angles: MOT
# --------------------------------------------------------------------------


def _to_osim(R: np.ndarray) -> np.ndarray:
    """Rotations between egograph-axis frames -> the same between OpenSim-axis frames."""
    return R_OSIM_EGO @ R @ R_OSIM_EGO.T


MOT_ANGLE_SUFFIXES = ("rz", "rx", "ry")
"""Order of each joint's three angle columns (the order they compose in)."""


def mot_columns() -> tuple[str, ...]:
    """Column names of the MOT file, ``time`` first (module docstring)."""
    angles = tuple(f"{joint}_{axis}" for joint in sk.JOINTS for axis in MOT_ANGLE_SUFFIXES)
    return ("time", "pelvis_tx", "pelvis_ty", "pelvis_tz") + angles


@dataclass(frozen=True)
class JointAngles:
    """A motion (MOT/STO) file's table.

    Attributes:
        name: the first header line.
        columns: (C,) column names, ``time`` first.
        values: (N, C) the rows.
        in_degrees: whether angles are in degrees.
    """

    name: str
    columns: tuple[str, ...]
    values: np.ndarray
    in_degrees: bool

    def column(self, name: str) -> np.ndarray:
        """(N,) one column's values."""
        return self.values[:, self.columns.index(name)]


_MOT_DIGITS = 10
"""Significant digits of the MOT's numbers (1e-8 deg: the round trip is exact to 1e-9 rad)."""


def write_mot(path: str | os.PathLike, estimate: Estimate) -> None:
    """Write the estimate's configuration as an OpenSim motion file (atomically).

    Header ``<method>``, ``version=1``, ``nRows``, ``nColumns``,
    ``inDegrees=yes``, ``endheader``; then a tab-separated row per frame with
    the columns of :func:`mot_columns`: time [s] from the first frame, pelvis
    position [m] and Z-X-Y angles [deg] in OpenSim axes (module docstring).
    """
    T_world_pelvis, R_local = _configuration(estimate)
    stamps = np.asarray(estimate.stamps_ns, dtype=np.int64)
    if np.any(np.diff(stamps) <= 0):
        raise ValueError("the estimate's stamps do not increase: no motion file time column")
    R_all = np.concatenate([T_world_pelvis[:, None, :3, :3], R_local], axis=1)  # (N, 24, 3, 3)
    angles = np.unwrap(lie.euler_zxy(_to_osim(R_all)), axis=0)
    values = np.column_stack([
        (stamps - stamps[0]) * 1e-9,
        T_world_pelvis[:, :3, 3] @ R_OSIM_EGO.T,
        np.rad2deg(angles).reshape(len(stamps), -1),
    ])
    columns = mot_columns()
    lines = [
        estimate.method or "egograph",
        "version=1",
        f"nRows={values.shape[0]}",
        f"nColumns={values.shape[1]}",
        "inDegrees=yes",
        "endheader",
        "\t".join(columns),
    ]
    lines += ["\t".join(f"{v:.{_MOT_DIGITS}g}" for v in row) for row in values]
    with atomic_output(path, "w") as f:
        f.write("\n".join(lines) + "\n")
    log.info("wrote %s (%d frames, %d coordinates)", path, values.shape[0], values.shape[1] - 1)


def read_mot(path: str | os.PathLike) -> JointAngles:
    """Read an OpenSim motion/storage file (header up to ``endheader``, then a
    tab-separated table with a column-name row)."""
    with open(path, encoding="utf-8") as f:
        lines = f.read().splitlines()
    try:
        end = next(i for i, line in enumerate(lines) if line.strip().lower() == "endheader")
    except StopIteration:
        raise ValueError(f"{path}: no 'endheader' line: not an OpenSim motion file") from None
    header = dict(line.split("=", 1) for line in lines[1:end] if "=" in line)
    columns = tuple(c.strip() for c in lines[end + 1].split("\t"))
    rows = [line.split("\t") for line in lines[end + 2:] if line.strip()]
    values = np.array(rows, dtype=float).reshape(len(rows), len(columns))
    if "nRows" in header and int(header["nRows"]) != len(rows):
        raise ValueError(f"{path}: nRows={header['nRows']} but {len(rows)} rows")
    return JointAngles(
        name=lines[0].strip(),
        columns=columns,
        values=values,
        in_degrees=header.get("inDegrees", "no").strip().lower() == "yes",
    )


def body_pose_from_mot(table: JointAngles) -> tuple[np.ndarray, np.ndarray]:
    """A MOT table written by :func:`write_mot` -> ((N, 4, 4) T_world_pelvis, (N, 23, 3, 3) R_local)."""
    missing = [c for c in mot_columns() if c not in table.columns]
    if missing:
        raise ValueError(f"the motion table lacks egograph's columns {missing[:5]}{'...' if len(missing) > 5 else ''}")
    angles = np.stack([table.column(c) for c in mot_columns()[4:]], axis=-1).reshape(-1, sk.NUM_JOINTS, 3)
    if table.in_degrees:
        angles = np.deg2rad(angles)
    R_all = R_OSIM_EGO.T @ lie.from_euler_zxy(angles) @ R_OSIM_EGO
    p_osim = np.stack([table.column(c) for c in ("pelvis_tx", "pelvis_ty", "pelvis_tz")], axis=-1)
    return lie.make_pose(R_all[:, 0], p_osim @ R_OSIM_EGO), R_all[:, 1:]


# --------------------------------------------------------------------------
# the table and the entry point
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class ExportFormat:
    """One export format: its file suffix, writer and what it holds."""

    name: str
    suffix: str
    write: Callable[[Path, Estimate, Sequence[str]], None]
    what: str


FORMATS: dict[str, ExportFormat] = {
    f.name: f
    for f in (
        ExportFormat("smpl", ".smpl.npz", lambda p, e, names: write_smpl(p, e),
                     "SMPL-24 axis-angle poses + trans, AMASS keys"),
        ExportFormat("c3d", ".c3d", write_c3d, "keypoints as C3D markers [mm], z up"),
        ExportFormat("trc", ".trc", write_trc, "keypoints as OpenSim TRC markers [mm], y up"),
        ExportFormat("mot", ".mot", lambda p, e, names: write_mot(p, e),
                     "OpenSim MOT: pelvis translation and Z-X-Y joint angles [deg]"),
    )
}

EXPORT_FORMATS: tuple[str, ...] = tuple(FORMATS)
"""Names accepted by ``--export``: ("smpl", "c3d", "trc", "mot")."""


def parse_export_formats(text: str) -> tuple[str, ...]:
    """``"smpl,c3d"`` -> ("smpl", "c3d"), in the given order, duplicates dropped;
    ValueError naming the unknown ones and the known ones."""
    names = tuple(dict.fromkeys(n.strip().lower() for n in text.split(",") if n.strip()))
    unknown = [n for n in names if n not in FORMATS]
    if unknown or not names:
        raise ValueError(f"unknown export format(s) {unknown or [text]}: choose from {', '.join(EXPORT_FORMATS)}")
    return names


def export_paths(out_stem: str | os.PathLike, formats: Iterable[str]) -> dict[str, Path]:
    """Format name -> output path ``<stem><suffix>`` (``est`` -> ``est.smpl.npz``, ``est.c3d``, ...)."""
    stem = Path(out_stem)
    paths = {}
    for name in formats:
        if name not in FORMATS:
            raise ValueError(f"unknown export format {name!r}: choose from {', '.join(EXPORT_FORMATS)}")
        paths[name] = stem.with_name(stem.name + FORMATS[name].suffix)
    return paths


def write_exports(
    estimate: Estimate,
    out_stem: str | os.PathLike,
    formats: Iterable[str],
    *,
    keypoint_names: Sequence[str] = sk.KEYPOINTS,
) -> list[Path]:
    """Write ``estimate`` in each of ``formats`` (:data:`EXPORT_FORMATS`) beside
    ``out_stem``; returns the paths written, in the order of ``formats``.

    Args:
        estimate: the smoothed estimate (its q, keypoints and stamps).
        out_stem: path without suffix; each format adds its own
            (:func:`export_paths`).
        keypoint_names: the keypoints' names in the estimate's order (the
            recording's ``rig.keypoint_names``): the marker labels.

    Every path is checked (:func:`egograph.io.atomic.check_output`) before
    any is written, so that a directory in the way is refused before work
    is done; each file is then written atomically.
    """
    paths = export_paths(out_stem, formats)
    for path in paths.values():
        check_output(path)
    for name, path in paths.items():
        FORMATS[name].write(path, estimate, tuple(keypoint_names))
    return list(paths.values())
