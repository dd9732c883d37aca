"""Sensor profiles: the YAML of ``../shared/bench/profiles`` as typed values.

::

    egovip.yaml --load_profile()--> SensorProfile --rig_from_profile()--> Rig (nominal)
                                        |
                                        +--> simulate() (noise, outliers, true offsets)

A :class:`SensorProfile` holds everything the simulator needs, including the
"truth" parts (noise levels, mounting and heading error ranges) that the
estimator must never read; :func:`rig_from_profile` extracts only what a
device reports: nominal camera calibration, nominal IMU placement and the
keypoint names.

Camera mounting (the profile's comment): the optical frame is OpenCV's;
``R_head_cam = Rz(yaw) Ry(pitch_down) R0`` with R0 pointing the optical axis
along head x (``z_cam = x_head, x_cam = -y_head, y_cam = -z_head``),
``Ry(+pitch_down)`` about head y tilting it down, and ``Rz`` turning it
outwards (+yaw for the left camera, -yaw for the right one).

Head frame: the profile states it in prose; the origin offsets ("moved
0.09 m forward and 0.07 m up") are read from that sentence so that the YAML
stays the single source.

Realistic imperfections (``egovip-realistic.yaml``'s NEW keys: the true
cameras' calibration error, the detector's, headset's and IMUs' further
errors, the devices' clocks) are fields with defaults that switch them off,
so a profile without them simulates as egovip always did. A key the
simulator does not know is an error, never ignored.

Units: metres, seconds, pixels, degrees only where a field says ``_deg``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from egograph import camera as cam
from egograph import lie
from egograph.body import geometry
from egograph.body import skeleton as sk
from egograph.recording import FisheyeCamera, ImuPlacement, Rig
from egograph.yaml_config import Reader, closest_hint, load_yaml

log = logging.getLogger(__name__)

__all__ = [
    "ProfileError",
    "CameraProfile",
    "DetectionProfile",
    "HeadFrameProfile",
    "HeadsetProfile",
    "ImuProfile",
    "ClockProfile",
    "CalibrationErrorProfile",
    "SensorProfile",
    "load_profile",
    "rig_from_profile",
    "PACKAGED_PROFILES",
]

PACKAGED_PROFILES = ("egovip",)
"""Profiles shipped in ``egograph/profiles`` (each also has its ``<name>8`` variant)."""

EIGHT_IMU_SUFFIX = "8"
"""A profile ``<name>8`` is ``<name>`` plus its ``eight_imu_variant`` placements."""

R0_HEAD_CAM = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
"""Optical frame looking along head x: columns are x_cam = -y_head,
y_cam = -z_head, z_cam = x_head (in head coordinates)."""

_YAW_SIGN = {"left": 1.0, "right": -1.0}
"""Outward yaw direction about head z: the left camera turns towards +y."""

_HEAD_ORIGIN = re.compile(r"moved\s+([0-9.]+)\s*m\s+forward\s+and\s+([0-9.]+)\s*m\s+up")

FOV_TOLERANCE_DEG = 1.0
"""Warn when the stated horizontal FOV and the one implied by fx, D disagree by more."""

CAMERA_RATE_HZ = (1.0, 240.0)
"""Accepted camera (and headset) rate [Hz]: real egocentric cameras run at
15-120 frames/s; the bound keeps a typo (3000 for 30) from simulating and
solving 100x the frames."""

IMU_RATE_HZ = (1.0, 2000.0)
"""Accepted IMU rate [Hz]: wearable IMUs report at 50-1000 Hz; at 2000 Hz a
10 min recording is already 1.2 M samples per sensor (``1e5`` would make
the simulator write for minutes)."""

class ProfileError(ValueError):
    """A sensor profile is malformed; the message names the file and the key."""


_REFUSAL = "keys the simulator does not implement (it refuses the profile rather than simulate without them)"
"""A key the simulator does not implement is an error, never ignored: a typo,
or an imperfection of a real device (``egovip-realistic.yaml``'s NEW keys)
that a benchmark would otherwise silently leave out."""


# --------------------------------------------------------------------------
# typed profile
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class CameraProfile:
    """One fisheye camera as the profile states it (nominal = true calibration).

    Attributes:
        name: "left" or "right".
        width, height: image size [px].
        fx, fy, cx, cy: intrinsics [px]; dist: (k1, k2, k3, k4).
        t_head_cam: (3,) camera centre in the head frame [m].
        pitch_down_deg, yaw_out_deg: mounting angles [deg] (module docstring).
        fov_deg: stated horizontal field of view [deg] (checked, not used).
    """

    name: str
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, float, float, float]
    t_head_cam: tuple[float, float, float]
    pitch_down_deg: float
    yaw_out_deg: float
    fov_deg: float

    @property
    def K(self) -> np.ndarray:
        """(3, 3) intrinsic matrix [px]."""
        return cam.intrinsic_matrix(self.fx, self.fy, self.cx, self.cy)

    @property
    def D(self) -> np.ndarray:
        """(4,) fisheye distortion k1..k4."""
        return np.array(self.dist, dtype=float)

    @property
    def R_head_cam(self) -> np.ndarray:
        """(3, 3) ``Rz(+-yaw_out) Ry(pitch_down) R0`` (module docstring)."""
        yaw = _YAW_SIGN[self.name] * math.radians(self.yaw_out_deg)
        return lie.rot_z(yaw) @ lie.rot_y(math.radians(self.pitch_down_deg)) @ R0_HEAD_CAM

    @property
    def T_head_cam(self) -> np.ndarray:
        """(4, 4) camera pose in the head frame."""
        return lie.make_pose(self.R_head_cam, np.array(self.t_head_cam, dtype=float))

    def horizontal_fov_deg(self) -> float:
        """Horizontal field of view [deg] implied by K and D across the image width."""
        edges = cam.unproject(self.K, self.D, np.array([[0.0, self.cy], [float(self.width), self.cy]]))
        angles = np.arccos(np.clip(edges[:, 2], -1.0, 1.0))
        return float(np.degrees(np.nansum(angles)))


@dataclass(frozen=True)
class DetectionProfile:
    """Keypoint detector model (the profile's ``detections``).

    Attributes:
        pixel_sigma: isotropic pixel noise [px] on visible keypoints.
        depth_sigma_rel, depth_sigma_min: depth noise sigma
            ``max(depth_sigma_rel * range, depth_sigma_min)`` [m].
        confidence_visible: (lo, hi) uniform confidence of reported keypoints.
        outlier_rate: share of visible keypoints replaced by an outlier.
        false_visible_rate: share of invisible (in front of the camera)
            keypoints reported anyway.
        capsule_radius: radius [m] of the occluding capsules per group
            (torso, head, upper_arm, forearm, thigh, shank); treat as read-only.
        outlier_depth_range: (lo, hi) [m] uniform depth of an outlier.
        false_visible_error_px: pixel error [px] of a false-visible detection.
        false_visible_confidence: (lo, hi) its uniform confidence.
        torso_keypoints: keypoints labelled visible whenever inside the image,
            even if occluded (the profile's rule, as in the dissertation's data).

    A real detector's imperfections (``egovip-realistic``; off by default):

        pixel_noise_dof: None (Gaussian) or the degrees of freedom (> 2) of
            Student-t pixel and depth noise, scaled to unit variance so that
            its std stays ``pixel_sigma`` (depth: its sigma) with heavy tails.
        noise_correlation_s: time constant [s] of AR(1) pixel and depth
            noise (0: independent frames), stationary at the same variance.
        keypoint_bias_m: size [m] of a constant offset per keypoint, random
            direction in the frame of the segment that starts at its joint,
            between the detector's notion of the joint and the mocap joint.
        confidence_overlap: share of false detections whose confidence is
            drawn like a true one's (outliers always are).
        frame_drop_rate: share of camera frames missing as a whole (per
            camera, independent).
    """

    pixel_sigma: float
    depth_sigma_rel: float
    depth_sigma_min: float
    confidence_visible: tuple[float, float]
    outlier_rate: float
    false_visible_rate: float
    capsule_radius: Mapping[str, float]
    outlier_depth_range: tuple[float, float] = (0.2, 2.0)
    false_visible_error_px: float = 40.0
    false_visible_confidence: tuple[float, float] = (0.1, 0.5)
    torso_keypoints: tuple[str, ...] = ("neck", "pelvis", "l_shoulder", "r_shoulder", "l_hip", "r_hip")
    pixel_noise_dof: float | None = None
    noise_correlation_s: float = 0.0
    keypoint_bias_m: float = 0.0
    confidence_overlap: float = 0.0
    frame_drop_rate: float = 0.0


@dataclass(frozen=True)
class HeadFrameProfile:
    """Head-frame origin: the mocap head joint moved ``forward_m`` along the
    head's forward axis and ``up_m`` along its up axis [m]."""

    forward_m: float
    up_m: float


@dataclass(frozen=True)
class HeadsetProfile:
    """Headset (VSLAM) head-pose noise.

    Attributes:
        sigma_t: white position noise per axis [m].
        sigma_rot_deg: white rotation noise per axis of a rotation vector [deg].
        drift_t_per_min: std [m] per axis of the random-walk position drift
            after one minute.
        dropout_rate: share of frames not reported.

    A real tracker's imperfections (``egovip-realistic``; off by default):

        drift_rot_deg_per_min: std [deg] after one minute of a random-walk
            orientation drift about gravity (a fifth of it about each
            horizontal axis), world frame.
        dropout_burst_s: mean length [s] of a burst of lost frames (0: each
            frame lost on its own); ``dropout_rate`` stays the share lost.
        relocalisation_rate_per_min: jumps per minute (a loop closure moves
            the reported position by ``relocalisation_step`` [m], random
            horizontal direction, from then on).
    """

    sigma_t: float
    sigma_rot_deg: float
    drift_t_per_min: float
    dropout_rate: float
    drift_rot_deg_per_min: float = 0.0
    dropout_burst_s: float = 0.0
    relocalisation_rate_per_min: float = 0.0
    relocalisation_step: float = 0.0


@dataclass(frozen=True)
class ImuProfile:
    """IMUs: nominal placement and the error model.

    Attributes:
        placements: nominal placement of every sensor.
        mounting_offset_deg: (lo, hi) angle [deg] of the true R_seg_imu about a
            random axis.
        heading_offset_deg: (lo, hi) magnitude [deg] of the initial heading
            error (random sign).
        heading_drift_deg_per_min: std [deg] of its random walk after one minute.
        orientation_sigma_deg: white orientation noise per axis [deg].
        acc_sigma: specific-force noise per axis [m/s^2].
        gyro_sigma: angular-velocity noise per axis [rad/s].
        time_jitter: std [s] of the sampling-time error of each sample.

    A real IMU's imperfections (``egovip-realistic``; off by default):

        gyro_bias_sigma: std [rad/s] per axis of a constant gyroscope bias,
            plus a random walk of ``gyro_bias_walk`` [rad/s/sqrt(s)].
        acc_bias_sigma: std [m/s^2] per axis of a constant accelerometer bias.
        off_axis_m: distance [m] of the sensor from the bone axis (random
            direction about it, fixed in the segment).
        strap_slip_deg_per_min: std [deg] after one minute of a random walk
            of the true mounting (rotation vector, segment frame).
    """

    placements: tuple[ImuPlacement, ...]
    mounting_offset_deg: tuple[float, float]
    heading_offset_deg: tuple[float, float]
    heading_drift_deg_per_min: float
    orientation_sigma_deg: float
    acc_sigma: float
    gyro_sigma: float
    time_jitter: float
    gyro_bias_sigma: float = 0.0
    gyro_bias_walk: float = 0.0
    acc_bias_sigma: float = 0.0
    off_axis_m: float = 0.0
    strap_slip_deg_per_min: float = 0.0


@dataclass(frozen=True)
class ClockProfile:
    """The devices' clocks against true time (``egovip-realistic``'s ``clocks``;
    default: one shared clock).

    Attributes:
        imu_offset_s: (lo, hi) uniform constant offset [s] per IMU: its
            stamps = true time + offset.
        headset_offset_s: constant offset [s] of the headset's stamps.
        drift_ppm: each IMU's clock runs this many parts per million fast or
            slow (random sign).
    """

    imu_offset_s: tuple[float, float] = (0.0, 0.0)
    headset_offset_s: float = 0.0
    drift_ppm: float = 0.0


@dataclass(frozen=True)
class CalibrationErrorProfile:
    """How each camera's true calibration differs from the nominal rig the
    estimator gets (``cameras.calibration_error``; default: none).

    Attributes:
        translation_sigma: std [m] per axis of the camera centre's error.
        rotation_sigma_deg: std [deg] of its rotation error (random axis).
        focal_sigma_rel: fx, fy scaled by ``1 + N(0, focal_sigma_rel)``.
        principal_point_sigma: std [px] per axis of cx, cy.
    """

    translation_sigma: float = 0.0
    rotation_sigma_deg: float = 0.0
    focal_sigma_rel: float = 0.0
    principal_point_sigma: float = 0.0


@dataclass(frozen=True)
class SensorProfile:
    """A whole sensor profile (see the module docstring).

    Attributes:
        name: profile name ("egovip", "egovip8").
        camera_rate_hz, imu_rate_hz: sampling rates [Hz].
        head_frame: head-frame origin offsets.
        cameras: the downward fisheye cameras.
        keypoints: keypoint names, each an egograph joint.
        detections, headset, imus: error models.
        ground_normal: (3,) unit floor normal; ground_offset: [m].
        eight_imu_variant: the extra placements of the ``<name>8`` variant.
        clocks: the devices' clock offsets and drift.
        calibration_error: the true cameras' deviation from the nominal rig.
        source: where it was read from.
    """

    name: str
    camera_rate_hz: float
    imu_rate_hz: float
    head_frame: HeadFrameProfile
    cameras: tuple[CameraProfile, ...]
    keypoints: tuple[str, ...]
    detections: DetectionProfile
    headset: HeadsetProfile
    imus: ImuProfile
    ground_normal: tuple[float, float, float] = (0.0, 0.0, 1.0)
    ground_offset: float = 0.0
    eight_imu_variant: tuple[ImuPlacement, ...] = ()
    clocks: ClockProfile = ClockProfile()
    calibration_error: CalibrationErrorProfile = CalibrationErrorProfile()
    source: str = field(default="", compare=False)

    def camera(self, name: str) -> CameraProfile:
        for c in self.cameras:
            if c.name == name:
                return c
        raise KeyError(f"profile {self.name!r} has no camera {name!r} (has {[c.name for c in self.cameras]})")

    def without_noise(self) -> "SensorProfile":
        """The same profile with every random measurement error switched off:
        pixel/depth/orientation/acc/gyro/headset noise, outliers, false
        visibles, keypoint biases, dropped frames, drift (the headset's, the
        IMU heading's, a slipping strap's), dropouts, relocalisations, IMU
        biases and time jitter. The calibration unknowns (IMU mounting,
        initial heading, strap off the bone axis, clock offsets, the true
        cameras' calibration error) stay."""
        d = dataclasses.replace(
            self.detections, pixel_sigma=0.0, depth_sigma_rel=0.0, depth_sigma_min=0.0,
            outlier_rate=0.0, false_visible_rate=0.0, keypoint_bias_m=0.0, frame_drop_rate=0.0,
        )
        h = HeadsetProfile(0.0, 0.0, 0.0, 0.0)
        i = dataclasses.replace(
            self.imus, heading_drift_deg_per_min=0.0, orientation_sigma_deg=0.0,
            acc_sigma=0.0, gyro_sigma=0.0, time_jitter=0.0,
            gyro_bias_sigma=0.0, gyro_bias_walk=0.0, acc_bias_sigma=0.0, strap_slip_deg_per_min=0.0,
        )
        return dataclasses.replace(self, detections=d, headset=h, imus=i)


# --------------------------------------------------------------------------
# parsing with located errors
# --------------------------------------------------------------------------


def _parse_cameras(rd: Reader, root: Mapping[str, Any]) -> tuple[CameraProfile, ...]:
    node = rd.section(root, "cameras")
    model = node.get("model")
    if model != "opencv_fisheye":
        raise rd.error("cameras.model", f"only 'opencv_fisheye' is supported, got {model!r}")
    shared = dict(
        width=rd.integer(node, "width", "cameras"),
        height=rd.integer(node, "height", "cameras"),
        fx=rd.number(node, "fx", "cameras", positive=True),
        fy=rd.number(node, "fy", "cameras", positive=True),
        cx=rd.number(node, "cx", "cameras"),
        cy=rd.number(node, "cy", "cameras"),
        dist=rd.vector(node, "dist", "cameras", 4),
        fov_deg=rd.number(node, "fov_deg", "cameras", positive=True),
    )
    names = [k for k in _YAW_SIGN if k in node]
    if not names:
        raise rd.error("cameras", f"needs at least one of {sorted(_YAW_SIGN)}")
    rd.note_unknown(node, {"model", "calibration_error", *shared, *_YAW_SIGN}, "cameras")
    cameras = []
    for name in names:
        path = f"cameras.{name}"
        c = rd.section(node, name, "cameras")
        rd.note_unknown(c, {"t", "pitch_down_deg", "yaw_out_deg"}, path)
        cp = CameraProfile(
            name=name,
            t_head_cam=rd.vector(c, "t", path, 3),
            pitch_down_deg=rd.number(c, "pitch_down_deg", path, lo=-90.0, hi=90.0),
            yaw_out_deg=rd.number(c, "yaw_out_deg", path, lo=-90.0, hi=90.0),
            **shared,
        )
        implied = cp.horizontal_fov_deg()
        if abs(implied - cp.fov_deg) > FOV_TOLERANCE_DEG:
            log.warning("%s: %s: fov_deg %.1f but fx and dist imply %.1f deg", rd.source, path, cp.fov_deg, implied)
        cameras.append(cp)
    return tuple(cameras)


def _parse_placements(rd: Reader, node: Mapping[str, Any], parent: str) -> tuple[ImuPlacement, ...]:
    out = []
    for name, spec in node.items():
        path = f"{parent}.{name}"
        if not isinstance(spec, Mapping):
            raise rd.error(path, f"expected {{segment: ..., along: ...}}, got {spec!r}")
        segment = spec.get("segment")
        if segment not in sk.SEGMENT_INDEX:
            raise rd.error(f"{path}.segment", f"unknown segment {segment!r}; known: {list(sk.SEGMENTS)}")
        if sk.SEGMENT_INDEX[segment] not in sk.PRIMARY_CHILD:
            raise rd.error(f"{path}.segment", f"segment {segment!r} has no long axis to place an IMU along")
        along = rd.number(spec, "along", path, lo=0.0, hi=1.0)
        rd.note_unknown(spec, {"segment", "along"}, path)
        out.append(ImuPlacement(str(name), segment, along))
    return tuple(out)


def _parse_imus(rd: Reader, root: Mapping[str, Any]) -> ImuProfile:
    node = rd.section(root, "imus")
    p = "imus"
    known = {"placement", "mounting_offset_deg", "heading_offset_deg", "heading_drift_deg_per_min",
             "orientation_sigma_deg", "acc_sigma", "gyro_sigma", "time_jitter", *_IMU_IMPERFECTIONS}
    rd.note_unknown(node, known, p)
    placements = _parse_placements(rd, rd.section(node, "placement", p), f"{p}.placement")
    if not placements:
        raise rd.error(f"{p}.placement", "needs at least one IMU")
    return ImuProfile(
        placements=placements,
        mounting_offset_deg=rd.interval(node, "mounting_offset_deg", p, lo=0.0, hi=180.0),
        heading_offset_deg=rd.interval(node, "heading_offset_deg", p, lo=0.0, hi=180.0),
        heading_drift_deg_per_min=rd.number(node, "heading_drift_deg_per_min", p, lo=0.0),
        orientation_sigma_deg=rd.number(node, "orientation_sigma_deg", p, lo=0.0),
        acc_sigma=rd.number(node, "acc_sigma", p, lo=0.0),
        gyro_sigma=rd.number(node, "gyro_sigma", p, lo=0.0),
        time_jitter=rd.number(node, "time_jitter", p, lo=0.0),
        **{k: rd.number(node, k, p, lo=0.0, hi=hi, default=0.0) for k, hi in _IMU_IMPERFECTIONS.items()},
    )


_IMU_IMPERFECTIONS = {"gyro_bias_sigma": 1.0, "gyro_bias_walk": 0.1, "acc_bias_sigma": 5.0, "off_axis_m": 0.2,
                      "strap_slip_deg_per_min": 90.0}
"""The IMU's realistic keys and their upper bounds (rad/s, rad/s/sqrt(s), m/s^2, m, deg)."""


def _parse_detections(rd: Reader, root: Mapping[str, Any]) -> DetectionProfile:
    node = rd.section(root, "detections")
    p = "detections"
    defaults = {f.name: f.default for f in dataclasses.fields(DetectionProfile)}
    radii_node = rd.section(node, "capsule_radius", p)
    groups = set(geometry.DEFAULT_CAPSULE_RADII)
    for k in radii_node:
        if k not in groups:  # an error, not a warning: the simulator would refuse it later
            hint = closest_hint(k, groups)
            raise rd.error(f"{p}.capsule_radius.{k}", f"unknown capsule group{hint}; known: {sorted(groups)}")
    radii = {str(k): rd.number(radii_node, k, f"{p}.capsule_radius", positive=True) for k in radii_node}
    torso, path = rd.value(node, "torso_keypoints", p, list(defaults["torso_keypoints"]))
    if not isinstance(torso, (list, tuple)) or not all(t in sk.JOINT_INDEX for t in torso):
        raise rd.error(path, f"expected a list of joint names, got {torso!r}")
    rd.note_unknown(node, set(defaults), p)
    return DetectionProfile(
        pixel_sigma=rd.number(node, "pixel_sigma", p, lo=0.0),
        depth_sigma_rel=rd.number(node, "depth_sigma_rel", p, lo=0.0),
        depth_sigma_min=rd.number(node, "depth_sigma_min", p, lo=0.0),
        confidence_visible=rd.interval(node, "confidence_visible", p, lo=0.0, hi=1.0),
        outlier_rate=rd.number(node, "outlier_rate", p, lo=0.0, hi=1.0),
        false_visible_rate=rd.number(node, "false_visible_rate", p, lo=0.0, hi=1.0),
        capsule_radius=radii,
        outlier_depth_range=rd.interval(node, "outlier_depth_range", p, lo=0.0, default=defaults["outlier_depth_range"]),
        false_visible_error_px=rd.number(node, "false_visible_error_px", p, lo=0.0,
                                         default=defaults["false_visible_error_px"]),
        false_visible_confidence=rd.interval(node, "false_visible_confidence", p, lo=0.0, hi=1.0,
                                             default=defaults["false_visible_confidence"]),
        torso_keypoints=tuple(torso),
        pixel_noise_dof=None if "pixel_noise_dof" not in node else _dof(rd, node, p),
        noise_correlation_s=rd.number(node, "noise_correlation_s", p, lo=0.0, default=0.0),
        keypoint_bias_m=rd.number(node, "keypoint_bias_m", p, lo=0.0, hi=0.2, default=0.0),
        confidence_overlap=rd.number(node, "confidence_overlap", p, lo=0.0, hi=1.0, default=0.0),
        frame_drop_rate=rd.number(node, "frame_drop_rate", p, lo=0.0, hi=0.9, default=0.0),
    )


def _dof(rd: Reader, node: Mapping[str, Any], parent: str) -> float:
    """Student-t degrees of freedom: above 2, where its variance is finite."""
    dof = rd.number(node, "pixel_noise_dof", parent)
    if not dof > 2:
        raise rd.error(f"{parent}.pixel_noise_dof", f"must be > 2 (finite variance), got {dof}")
    return dof


def _parse_clocks(rd: Reader, root: Mapping[str, Any]) -> ClockProfile:
    if "clocks" not in root:
        return ClockProfile()
    node, p = rd.section(root, "clocks"), "clocks"
    rd.note_unknown(node, {f.name for f in dataclasses.fields(ClockProfile)}, p)
    return ClockProfile(
        imu_offset_s=rd.interval(node, "imu_offset_s", p, lo=-1.0, hi=1.0, default=(0.0, 0.0)),
        headset_offset_s=rd.number(node, "headset_offset_s", p, lo=-1.0, hi=1.0, default=0.0),
        drift_ppm=rd.number(node, "drift_ppm", p, lo=0.0, hi=1000.0, default=0.0),
    )


def _parse_calibration_error(rd: Reader, cameras: Mapping[str, Any]) -> CalibrationErrorProfile:
    if "calibration_error" not in cameras:
        return CalibrationErrorProfile()
    p = "cameras.calibration_error"
    node = rd.section(cameras, "calibration_error", "cameras")
    fields = {f.name for f in dataclasses.fields(CalibrationErrorProfile)}
    rd.note_unknown(node, fields, p)
    return CalibrationErrorProfile(**{k: rd.number(node, k, p, lo=0.0, default=0.0) for k in sorted(fields)})


def _parse_head_frame(rd: Reader, root: Mapping[str, Any]) -> HeadFrameProfile:
    if "head_frame" not in root:
        raise rd.error("head_frame", "missing key")
    text = " ".join(str(root["head_frame"]).split())
    m = _HEAD_ORIGIN.search(text)
    if m is None:
        raise rd.error("head_frame", "must state the origin as '... moved <f> m forward and <u> m up ...'")
    return HeadFrameProfile(float(m.group(1)), float(m.group(2)))


def _parse(root: Any, source: str) -> SensorProfile:
    rd = Reader(source, ProfileError, refusal=_REFUSAL)
    if not isinstance(root, Mapping):
        raise ProfileError(f"{source}: expected a YAML mapping at the top level")
    known = {"name", "rates_hz", "head_frame", "cameras", "keypoints", "detections", "headset", "imus",
             "scene", "eight_imu_variant", "clocks"}
    rd.note_unknown(root, known, "")
    name = root.get("name")
    if not isinstance(name, str) or not name:
        raise rd.error("name", f"expected a profile name, got {name!r}")
    rates = rd.section(root, "rates_hz")
    rd.note_unknown(rates, {"camera", "imu"}, "rates_hz")
    keypoints = root.get("keypoints")
    if not isinstance(keypoints, list) or not keypoints:
        raise rd.error("keypoints", f"expected a list of joint names, got {keypoints!r}")
    unknown = [k for k in keypoints if k not in sk.JOINT_INDEX]
    if unknown or len(set(keypoints)) != len(keypoints):
        raise rd.error("keypoints", f"unknown or repeated joints {unknown or keypoints}; known: {list(sk.JOINTS)}")
    hs = rd.section(root, "headset")
    rd.note_unknown(hs, {f.name for f in dataclasses.fields(HeadsetProfile)}, "headset")
    headset = HeadsetProfile(
        sigma_t=rd.number(hs, "sigma_t", "headset", lo=0.0),
        sigma_rot_deg=rd.number(hs, "sigma_rot_deg", "headset", lo=0.0),
        drift_t_per_min=rd.number(hs, "drift_t_per_min", "headset", lo=0.0),
        dropout_rate=rd.number(hs, "dropout_rate", "headset", lo=0.0, hi=1.0),
        drift_rot_deg_per_min=rd.number(hs, "drift_rot_deg_per_min", "headset", lo=0.0, default=0.0),
        dropout_burst_s=rd.number(hs, "dropout_burst_s", "headset", lo=0.0, default=0.0),
        relocalisation_rate_per_min=rd.number(hs, "relocalisation_rate_per_min", "headset", lo=0.0, default=0.0),
        relocalisation_step=rd.number(hs, "relocalisation_step", "headset", lo=0.0, hi=1.0, default=0.0),
    )
    scene = rd.section(root, "scene")
    rd.note_unknown(scene, {"ground_plane"}, "scene")
    plane = rd.section(scene, "ground_plane", "scene")
    rd.note_unknown(plane, {"normal", "offset"}, "scene.ground_plane")
    normal = np.array(rd.vector(plane, "normal", "scene.ground_plane", 3))
    if not np.linalg.norm(normal) > 0:
        raise rd.error("scene.ground_plane.normal", "must be non-zero")
    imus = _parse_imus(rd, root)
    eight = root.get("eight_imu_variant") or {}
    if not isinstance(eight, Mapping):
        raise rd.error("eight_imu_variant", f"expected a mapping of placements, got {eight!r}")
    profile = SensorProfile(
        name=name,
        camera_rate_hz=rd.number(rates, "camera", "rates_hz", lo=CAMERA_RATE_HZ[0], hi=CAMERA_RATE_HZ[1]),
        imu_rate_hz=rd.number(rates, "imu", "rates_hz", lo=IMU_RATE_HZ[0], hi=IMU_RATE_HZ[1]),
        head_frame=_parse_head_frame(rd, root),
        cameras=_parse_cameras(rd, root),
        keypoints=tuple(keypoints),
        detections=_parse_detections(rd, root),
        headset=headset,
        imus=imus,
        ground_normal=tuple(float(x) for x in normal / np.linalg.norm(normal)),
        ground_offset=rd.number(plane, "offset", "scene.ground_plane"),
        eight_imu_variant=_parse_placements(rd, eight, "eight_imu_variant"),
        clocks=_parse_clocks(rd, root),
        calibration_error=_parse_calibration_error(rd, rd.section(root, "cameras")),
        source=source,
    )
    rd.refuse_unknown()
    return profile


def _with_eight_imus(profile: SensorProfile, name: str) -> SensorProfile:
    """``profile`` plus its eight-IMU placements (those not already present)."""
    if not profile.eight_imu_variant:
        raise ProfileError(f"{profile.source}: variant {name!r} needs an 'eight_imu_variant' section")
    have = {p.name: p for p in profile.imus.placements}
    extra = []
    for p in profile.eight_imu_variant:
        if p.name in have and have[p.name] != p:
            raise ProfileError(f"{profile.source}: eight_imu_variant.{p.name} conflicts with imus.placement.{p.name}")
        if p.name not in have:
            extra.append(p)
    imus = dataclasses.replace(profile.imus, placements=profile.imus.placements + tuple(extra))
    return dataclasses.replace(profile, name=name, imus=imus)


def _packaged_path(name: str) -> Path:
    return Path(str(resources.files("egograph") / "profiles" / f"{name}.yaml"))


def _resolve(path: str | os.PathLike | None) -> tuple[Path, str | None]:
    """The file to read and the variant a bare profile name asks for."""
    if path is None:
        return _packaged_path(PACKAGED_PROFILES[0]), None
    p = Path(path)
    if p.is_file():
        return p, None
    bare = str(path)
    for base in PACKAGED_PROFILES:
        if bare in (base, base + EIGHT_IMU_SUFFIX):
            return _packaged_path(base), bare
    raise FileNotFoundError(
        f"sensor profile {bare!r} is neither a file nor a packaged profile "
        f"({[n for b in PACKAGED_PROFILES for n in (b, b + EIGHT_IMU_SUFFIX)]})"
    )


def load_profile(path: str | os.PathLike | None = None, variant: str | None = None) -> SensorProfile:
    """Read and validate a sensor profile.

    Args:
        path: a profile YAML file; None for the packaged ``egovip`` (so that
            demos need no ``../shared``); a bare packaged name ("egovip",
            "egovip8") also works.
        variant: None or the profile's own name for the file as it is;
            ``<name>8`` adds the ``eight_imu_variant`` placements. A file
            whose own ``name`` is ``<something>8`` gets them without asking.

    Keys the simulator does not implement (all named in one error, with the
    closest known key), a key repeated in one mapping, a fractional image
    size and a rate outside :data:`CAMERA_RATE_HZ` / :data:`IMU_RATE_HZ`
    are errors.

    Raises:
        ProfileError: a missing key or an invalid value, naming both.
        FileNotFoundError: no such file or packaged profile.
    """
    file, implied = _resolve(path)
    root = load_yaml(file, ProfileError)
    profile = _parse(root, str(file))
    variant = variant or implied
    base = profile.name
    if base.endswith(EIGHT_IMU_SUFFIX) and profile.eight_imu_variant:
        base = base[: -len(EIGHT_IMU_SUFFIX)]
        variant = variant or profile.name
    if variant in (None, base):
        return profile
    if variant == base + EIGHT_IMU_SUFFIX:
        return _with_eight_imus(profile, variant)
    raise ProfileError(f"{file}: unknown variant {variant!r}; profile {base!r} has {[base, base + EIGHT_IMU_SUFFIX]}")


def rig_from_profile(profile: SensorProfile) -> Rig:
    """Nominal device calibration of ``profile``: what the estimator may read."""
    cameras = tuple(
        FisheyeCamera(name=c.name, width=c.width, height=c.height, K=c.K, D=c.D, T_head_cam=c.T_head_cam)
        for c in profile.cameras
    )
    return Rig(cameras=cameras, imus=profile.imus.placements, keypoint_names=profile.keypoints)
