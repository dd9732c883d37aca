"""Xsens MVNX (the XML export of MVN Analyze, as Nymeria and HPS ship their
suits' data): segment kinematics as a reference, sensors as IMU streams.

::

    <mvnx><subject frameRate="60">
      <segments><segment label="Pelvis"/>...</segments>       segment order of the frames
      <sensors><sensor label="Pelvis"/>...</sensors>          sensor order (each named by its segment)
      <frames>
        <frame type="tpose|identity|...">                      calibration poses: skipped
        <frame time="0" type="normal">                         time [ms] from the first frame
          <orientation>   w x y z per segment                  segment to global
          <position>      x y z per segment [m]                the segment's origin (its proximal joint)
          <sensorOrientation>      w x y z per sensor          sensor to global
          <sensorFreeAcceleration> x y z per sensor [m/s^2]    global frame, gravity removed

Conventions (Xsens MVN): the global frame is z up (x along the heading the
suit was reset to); in the N-pose (standing, arms at the sides) every
segment frame is aligned with it, x forward, y left, z up: egograph's rest
pose and segment convention, so segment orientations are used unchanged.

What egograph takes:

* Truth (``/truth``, a reference for evaluation): keypoints from the segment
  origins (:data:`KEYPOINT_SEGMENT`: a joint is its distal segment's origin;
  the pelvis keypoint the Pelvis origin, the hips' midpoint in MVN), segment
  orientations for :data:`SEGMENT_MAP`.
* IMU streams: ``q_world_sensor`` = sensorOrientation; specific force in the
  sensor frame ``R_world_sensor^T (a_free + g e_z)`` with ``g`` =
  :data:`GRAVITY`; MVNX has no gyroscope channel, so the angular velocity is
  the orientation's rate ``Log(R_k^T R_k+1) / dt`` (sensor frame, at each
  interval's start; the last sample repeats the one before), a logged
  degradation: the estimator uses it to carry a sample to the frame's
  instant, where the fused orientation's rate is what it needs.
"""

from __future__ import annotations

import logging
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from egograph import lie
from egograph.body import skeleton as sk
from egograph.io.importers import ImportFileError
from egograph.recording import ImuStream, Truth

log = logging.getLogger(__name__)

GRAVITY = 9.81
"""[m/s^2] added back to the free acceleration (MVN removes its local gravity,
within 0.01 m/s^2 of this)."""

KEYPOINT_SEGMENT = {
    "pelvis": "Pelvis", "neck": "Neck", "head": "Head",
    "l_shoulder": "LeftUpperArm", "r_shoulder": "RightUpperArm",
    "l_elbow": "LeftForeArm", "r_elbow": "RightForeArm",
    "l_wrist": "LeftHand", "r_wrist": "RightHand",
    "l_hip": "LeftUpperLeg", "r_hip": "RightUpperLeg",
    "l_knee": "LeftLowerLeg", "r_knee": "RightLowerLeg",
    "l_ankle": "LeftFoot", "r_ankle": "RightFoot",
}
"""egograph keypoint -> the MVN segment whose origin it is."""

SEGMENT_MAP = {
    "pelvis": "Pelvis", "upper_chest": "T8", "neck": "Neck", "head": "Head",
    "l_thigh": "LeftUpperLeg", "r_thigh": "RightUpperLeg", "l_shank": "LeftLowerLeg", "r_shank": "RightLowerLeg",
    "l_foot": "LeftFoot", "r_foot": "RightFoot", "l_toes": "LeftToe", "r_toes": "RightToe",
    "l_clavicle": "LeftShoulder", "r_clavicle": "RightShoulder",
    "l_upper_arm": "LeftUpperArm", "r_upper_arm": "RightUpperArm",
    "l_forearm": "LeftForeArm", "r_forearm": "RightForeArm", "l_hand": "LeftHand", "r_hand": "RightHand",
}
"""egograph segment -> MVN segment (the lumbar segments L5, L3, T12 split the
spine differently from egograph's three and are left out)."""

_CHANNELS = ("orientation", "position", "sensorOrientation", "sensorFreeAcceleration")


@dataclass(frozen=True)
class Mvnx:
    """An MVNX file's normal frames.

    Attributes:
        segments, sensors: labels in the file's order.
        time_ns: (N,) int64 from the frames' ``time`` [ms].
        q_segment: (N, S, 4) (w, x, y, z) segment to global; p_segment (N, S, 3) [m].
        q_sensor: (N, M, 4) sensor to global; free_acc: (N, M, 3) [m/s^2], global.
    """

    segments: tuple[str, ...]
    sensors: tuple[str, ...]
    time_ns: np.ndarray
    q_segment: np.ndarray
    p_segment: np.ndarray
    q_sensor: np.ndarray
    free_acc: np.ndarray


def _local(tag: str) -> str:
    return tag.rsplit("}", 1)[-1]


def _labels(root: ET.Element, group: str, item: str, path: Path) -> tuple[str, ...]:
    for el in root.iter():
        if _local(el.tag) == group:
            return tuple(child.get("label", "") for child in el if _local(child.tag) == item)
    raise ImportFileError(f"{path}: no <{group}> element")


def _numbers(text: str | None, n: int, where: str) -> np.ndarray:
    try:
        a = np.array((text or "").split(), dtype=float)
    except ValueError:
        raise ImportFileError(f"{where}: not numbers") from None
    if a.size != n:
        raise ImportFileError(f"{where}: {a.size} numbers, expected {n}")
    return a


def read_mvnx(path: str | Path) -> Mvnx:
    """The normal frames of an MVNX file (module docstring); cached while the
    file is unchanged, since a rig file's IMUs and truth read one suit file."""
    path = Path(path)
    try:
        stat = path.stat()
    except FileNotFoundError:
        raise ImportFileError(f"{path}: no such file") from None
    return _read_mvnx(path, stat.st_mtime_ns, stat.st_size)


@lru_cache(maxsize=2)
def _read_mvnx(path: Path, mtime_ns: int, size: int) -> Mvnx:
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise ImportFileError(f"{path}: not valid XML ({exc})") from None
    segments, sensors = _labels(root, "segments", "segment", path), _labels(root, "sensors", "sensor", path)
    widths = {"orientation": 4 * len(segments), "position": 3 * len(segments),
              "sensorOrientation": 4 * len(sensors), "sensorFreeAcceleration": 3 * len(sensors)}
    times, data = [], {c: [] for c in _CHANNELS}
    for frame in (el for el in root.iter() if _local(el.tag) == "frame"):
        if frame.get("type", "normal") != "normal":
            continue
        where = f"{path}: frame index {frame.get('index')}"
        children = {_local(c.tag): c.text for c in frame}
        missing = [c for c in _CHANNELS if c not in children]
        if missing:
            raise ImportFileError(f"{where}: no {missing}")
        try:
            times.append(float(frame.get("time", "")))
        except ValueError:
            raise ImportFileError(f"{where}: no time [ms]") from None
        for c in _CHANNELS:
            data[c].append(_numbers(children[c], widths[c], f"{where}: {c}"))
    if not times:
        raise ImportFileError(f"{path}: no normal frames")
    t = np.round(np.array(times) * 1e6).astype(np.int64)
    if np.any(np.diff(t) <= 0):
        k = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
        raise ImportFileError(f"{path}: normal frame {k}: time {times[k]} ms is not after the previous frame's")
    n, S, M = len(t), len(segments), len(sensors)
    try:
        q_segment = lie.check_unit_quaternions(np.array(data["orientation"]).reshape(n, S, 4), f"{path}: orientation")
        q_sensor = lie.check_unit_quaternions(np.array(data["sensorOrientation"]).reshape(n, M, 4),
                                              f"{path}: sensorOrientation")
    except lie.QuaternionError as exc:
        raise ImportFileError(str(exc)) from None
    return Mvnx(segments, sensors, t, q_segment, np.array(data["position"]).reshape(n, S, 3), q_sensor,
                np.array(data["sensorFreeAcceleration"]).reshape(n, M, 3))


def _index(labels: tuple[str, ...], label: str, what: str, path: Path) -> int:
    if label not in labels:
        raise ImportFileError(f"{path}: no {what} {label!r}; it has {list(labels)}")
    return labels.index(label)


def orientation_rate(q_world_sensor: np.ndarray, t_ns: np.ndarray) -> np.ndarray:
    """(N, 3) angular velocity [rad/s] in the sensor frame from orientations:
    ``Log(R_k^T R_k+1) / (t_k+1 - t_k)``, the last sample repeating the one before."""
    R = lie.quat_to_matrix(q_world_sensor)
    if len(R) < 2:
        return np.zeros((len(R), 3))
    w = lie.so3_log(np.swapaxes(R[:-1], -1, -2) @ R[1:]) / (np.diff(t_ns) * 1e-9)[:, None]
    return np.vstack([w, w[-1:]])


def mvnx_imu(path: Path, sensor: str, name: str) -> ImuStream:
    """The IMU stream of one MVNX sensor (module docstring), named ``name``."""
    m = read_mvnx(path)
    i = _index(m.sensors, sensor, "sensor", path)
    q = m.q_sensor[:, i].copy()
    R = lie.quat_to_matrix(q)
    f = np.einsum("nji,nj->ni", R, m.free_acc[:, i] + np.array([0.0, 0.0, GRAVITY]))
    log.info("%s: sensor %s has no gyroscope channel: angular velocity from its orientation's rate", path, sensor)
    return ImuStream(name, m.time_ns.copy(), q, f, orientation_rate(q, m.time_ns))


def mvnx_truth(path: Path) -> Truth:
    """The segment kinematics as egograph's truth (module docstring): keypoints
    where their segments are in the file (else NaN), orientations of the
    mapped segments the file has."""
    m = read_mvnx(path)
    keypoints = np.full((len(m.time_ns), len(sk.KEYPOINTS), 3), np.nan)
    for k, name in enumerate(sk.KEYPOINTS):
        if KEYPOINT_SEGMENT[name] in m.segments:
            keypoints[:, k] = m.p_segment[:, m.segments.index(KEYPOINT_SEGMENT[name])]
    mapped = [(ego, m.segments.index(src)) for ego, src in SEGMENT_MAP.items() if src in m.segments]
    if not mapped:
        raise ImportFileError(f"{path}: none of the MVN segments {sorted(SEGMENT_MAP.values())}; it has {list(m.segments)}")
    return Truth(
        stamps_ns=m.time_ns.copy(),
        keypoints=keypoints,
        segment_names=tuple(ego for ego, _ in mapped),
        q_world_segment=m.q_segment[:, [i for _, i in mapped]],
    )
