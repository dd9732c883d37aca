"""A real rig's recording assembled from the files its devices write
(``egograph import RIG.yaml --out rec.mcap``).

The rig file (YAML; paths relative to it; every key below, unknown keys refused)::

    keypoints:                       # 2D detections, one file per camera
      format: coco17                 # coco17 | openpose25 (keypoint_files)
      cameras:
        left:  {file: left.json,  stamps: left_stamps.txt}   # or fps: 30 (and start_s: 0)
        right: {file: right.json, stamps: right_stamps.txt, clock_offset_s: 0.0}
      time_unit: s                   # of the stamps files: s | ms | us | ns
    calibration:                     # camera models and where they sit on the head
      format: kalibr                 # kalibr | opencv (calibration_files)
      file: camchain.yaml            # kalibr: the camchain
      cameras: {left: cam0, right: cam1}   # kalibr: egograph camera -> Kalibr camera
      T_head_imu: [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]   # kalibr: its IMU in the head frame
      # T_head_first_cam: ...        # kalibr without T_cam_imu: first camera in the head frame
      # opencv: cameras: {left: {file: left.yaml, T_head_cam: [[...]]}, right: {...}}
    headset:                         # the tracker's head trajectory
      format: tum                    # tum | aria (trajectory_files)
      file: trajectory.txt
      T_device_head: identity        # egograph's head frame in the tracked device frame
      gravity_world: [0, 0, -9.81]   # tum only: gravity in the tracker's world
      clock_offset_s: 0.0
    floor: {head_height_m: 1.62}     # or {z_m: -1.55}: the floor in the levelled tracker world
    boxes:                           # optional: boxes the wearer may stand on (the floor at z = 0)
      - {center: [0.55, 0.0, 0.1], half_extents: [0.25, 0.5, 0.1]}   # axis-aligned [m]
    imus:                            # one CSV per sensor (imu_files)
      l_wrist: {file: l_wrist.csv, segment: l_forearm, along: 0.9, clock_offset_s: 0.0,
                columns: [t, qw, qx, qy, qz, ax, ay, az, gx, gy, gz], time_unit: s,
                acc_unit: m/s^2, gyro_unit: rad/s}
      pelvis:  {file: suit.mvnx, mvnx_sensor: Pelvis, segment: pelvis, along: 0.5}   # an Xsens suit's sensor (mvnx)
    truth: {format: mvnx, file: suit.mvnx, clock_offset_s: 0.0}   # a reference for evaluation, to /truth

Frames and conventions. egograph's head frame is x forward, y left, z up
(the headset factor's; ``T_device_head`` maps the tracker's device frame onto
it); the tracker's world is levelled (gravity onto -z, heading kept) and
shifted so that the floor is z = 0: ``floor.z_m`` is the floor's height in
the levelled world, or ``floor.head_height_m`` the head frame's height above
the floor at the first pose (the wearer standing). ``boxes`` are in that
world (floor at z = 0, axis-aligned), the scene's supports besides the
floor (:meth:`egograph.recording.Scene.support_offsets`).

Clocks. The cameras' clock is the recording's. Each source's
``clock_offset_s`` is its clock minus the cameras' [s] (the sign of
egograph's estimated IMU offsets), so its stamps become ``stamp -
offset``; an IMU's remaining offset is estimated by the smoother. A source
whose span does not overlap the cameras' (the headset's, without cameras)
after that is refused with the offset that would make their starts
coincide. Stamps are then counted from the earliest sample of any source on
that clock (the origin, in the cameras' clock, is kept in the recording's
meta ``clock_origin_ns``).

The headset's poses are interpolated at the camera frames' instants
(positions linearly, orientations along the geodesic): the estimator's
frames are the union of the camera and headset stamps, so a tracker at its
own rate would otherwise double them. A frame inside an interval between
poses longer than ``MAX_HEADSET_GAP_S`` (a tracking dropout) or outside the
trajectory gets none (logged). Detections carry no depth (NaN): the estimator triangulates by the
two views and the motion.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from egograph import lie
from egograph.body import skeleton as sk
from egograph.io.importers import ImportFileError
from egograph.io.importers import calibration_files, imu_files, keypoint_files, mvnx, trajectory_files
from egograph.io.importers.tables import read_table, stamps_ns
from egograph.io.mcap import RecordingError, validate_recording
from egograph.recording import (
    Box,
    FisheyeCamera,
    HeadsetStream,
    ImuPlacement,
    ImuStream,
    KeypointStream,
    Recording,
    Rig,
    Scene,
    Truth,
)
from egograph.yaml_config import Reader, load_yaml

log = logging.getLogger(__name__)

MAX_HEADSET_GAP_S = 0.1
"""Longest interval between two headset poses that a camera frame's pose is
interpolated across [s]: three frames at 30 Hz; a longer one is a tracking
dropout, and its frames get no pose."""

IDENTITY = "identity"


@dataclass(frozen=True)
class _Source:
    """One stream on its own clock: its stamps [ns], ``clock_offset_s``, and
    for errors the start of the recording's messages about its channel
    (``/imu/l_wrist `` with its space, so that ``/imu/l_wrist2`` is another)
    and the file it was read from."""

    what: str
    stamps_ns: np.ndarray
    clock_offset_s: float
    channel: str
    file: Path


class _RigReader(Reader):
    def __init__(self, path: Path):
        super().__init__(str(path), ImportFileError, refusal="unknown keys (not imported)")
        self.base = path.parent
        self.files: list[Path] = []

    def only(self, node: Mapping[str, Any], known: set[str], parent: str) -> None:
        """Refuse ``node``'s unknown keys now, before a key misspelt among them reads as missing."""
        self.note_unknown(node, known, parent)
        self.refuse_unknown()

    def file(self, node: Mapping[str, Any], key: str, parent: str) -> Path:
        name = self.string(node, key, parent)
        path = Path(name) if Path(name).is_absolute() else self.base / name
        if not path.exists():
            raise self.error(f"{parent}.{key}", f"no such file or directory: {path}")
        self.files.append(path)
        return path

    def pose(self, node: Mapping[str, Any], key: str, parent: str, default: Any = ...) -> np.ndarray | None:
        value, path = self.value(node, key, parent, default)
        if value is None:
            return None
        if value == IDENTITY:
            return np.eye(4)
        return calibration_files.rigid_pose(value, f"{self.source}: {path}")

    def offset(self, node: Mapping[str, Any], parent: str) -> float:
        return self.number(node, "clock_offset_s", parent, default=0.0)


def _camera_stamps(rd: _RigReader, spec: Mapping[str, Any], path: str, num_frames: int, unit: str) -> np.ndarray:
    if "stamps" in spec:
        file = rd.file(spec, "stamps", path)
        table = read_table(file, delimiter=None)
        if table.values.shape[1] != 1:
            raise ImportFileError(f"{file}: expected one stamp per line")
        t = stamps_ns(file, table.values[:, 0], imu_files.TIME_UNITS_NS[unit])
        if t.size != num_frames:
            raise ImportFileError(f"{file}: {t.size} stamps for {num_frames} frames of detections")
        return t
    fps = rd.number(spec, "fps", path, positive=True)
    start = rd.number(spec, "start_s", path, default=0.0)
    return round(start * 1e9) + np.round(np.arange(num_frames) * (1e9 / fps)).astype(np.int64)


def _read_keypoints(rd: _RigReader, root: Mapping[str, Any]) -> tuple[dict[str, KeypointStream], list[_Source]]:
    node = rd.section(root, "keypoints")
    rd.only(node, {"format", "cameras", "time_unit"}, "keypoints")
    fmt = rd.string(node, "format", "keypoints", choices=tuple(keypoint_files.READERS))
    unit = rd.string(node, "time_unit", "keypoints", choices=tuple(imu_files.TIME_UNITS_NS), default="s")
    cameras = rd.section(node, "cameras", "keypoints")
    streams, sources = {}, []
    for name, spec in cameras.items():
        path = f"keypoints.cameras.{name}"
        if not isinstance(spec, Mapping):
            raise rd.error(path, "expected a mapping")
        rd.only(spec, {"file", "stamps", "fps", "start_s", "clock_offset_s"}, path)
        file = rd.file(spec, "file", path)
        det = keypoint_files.READERS[fmt](file)
        t = _camera_stamps(rd, spec, path, det.num_frames, unit)
        streams[name] = KeypointStream(
            camera=name, stamps_ns=t, pixels=det.pixels, depth=np.full(det.confidence.shape, np.nan),
            confidence=det.confidence, visible=det.confidence > 0,
        )
        sources.append(_Source(f"camera {name}", t, rd.offset(spec, path), f"/camera/{name}/", file))
    if not streams:
        raise rd.error("keypoints.cameras", "names no camera")
    return streams, sources


def _read_calibration(rd: _RigReader, root: Mapping[str, Any], names: list[str]) -> tuple:
    node = rd.section(root, "calibration")
    fmt = rd.string(node, "format", "calibration", choices=("kalibr", "opencv"))
    if fmt == "kalibr":
        rd.only(node, {"format", "file", "cameras", "T_head_imu", "T_head_first_cam"}, "calibration")
        mapping = rd.section(node, "cameras", "calibration")
        cams = calibration_files.kalibr_cameras(
            rd.file(node, "file", "calibration"),
            {str(k): str(v) for k, v in mapping.items()},
            rd.pose(node, "T_head_imu", "calibration", default=None),
            rd.pose(node, "T_head_first_cam", "calibration", default=None),
        )
    else:
        rd.only(node, {"format", "cameras"}, "calibration")
        cams = []
        for name, spec in rd.section(node, "cameras", "calibration").items():
            path = f"calibration.cameras.{name}"
            if not isinstance(spec, Mapping):
                raise rd.error(path, "expected a mapping")
            rd.only(spec, {"file", "T_head_cam"}, path)
            intr = calibration_files.read_opencv_fisheye(rd.file(spec, "file", path))
            cams.append(FisheyeCamera(
                str(name), intr.width, intr.height, intr.K, intr.D, rd.pose(spec, "T_head_cam", path)))
        cams = tuple(cams)
    calibrated = {c.name for c in cams}
    missing = [n for n in names if n not in calibrated]
    if missing:
        raise rd.error("calibration.cameras", f"no calibration for the detections' camera(s) {missing}")
    return tuple(c for c in cams if c.name in names)


def _read_headset(rd: _RigReader, root: Mapping[str, Any]) -> tuple[trajectory_files.Trajectory, np.ndarray, _Source]:
    node = rd.section(root, "headset")
    rd.only(node, {"format", "file", "T_device_head", "gravity_world", "clock_offset_s"}, "headset")
    fmt = rd.string(node, "format", "headset", choices=tuple(trajectory_files.READERS))
    file = rd.file(node, "file", "headset")
    traj = trajectory_files.READERS[fmt](file)
    if traj.gravity_world is not None and "gravity_world" in node:
        raise rd.error("headset.gravity_world", f"the {fmt} file gives its own gravity")
    gravity = traj.gravity_world if traj.gravity_world is not None else np.array(
        rd.vector(node, "gravity_world", "headset", 3, default=(0.0, 0.0, -9.81)))
    R_level = trajectory_files.level_world(gravity, f"{rd.source}: headset gravity")
    T_world_device = lie.make_pose(R_level @ lie.quat_to_matrix(traj.q_world_device), traj.p_world_device @ R_level.T)
    T_world_head = T_world_device @ rd.pose(node, "T_device_head", "headset", default=IDENTITY)
    return traj, T_world_head, _Source("headset", traj.stamps_ns, rd.offset(node, "headset"), "/headset/", file)


def _floor_z(rd: _RigReader, root: Mapping[str, Any], T_world_head: np.ndarray) -> float:
    node = rd.section(root, "floor")
    rd.only(node, {"z_m", "head_height_m"}, "floor")
    if ("z_m" in node) == ("head_height_m" in node):
        raise rd.error("floor", "give exactly one of z_m (the floor's height in the levelled tracker world) "
                       "and head_height_m (the head frame's height above the floor at the first pose)")
    if "z_m" in node:
        return rd.number(node, "z_m", "floor")
    return float(T_world_head[0, 2, 3]) - rd.number(node, "head_height_m", "floor", lo=0.3, hi=2.5)


def _read_boxes(rd: _RigReader, root: Mapping[str, Any]) -> tuple[Box, ...]:
    items, path = rd.value(root, "boxes", "")
    if not isinstance(items, list):
        raise rd.error(path, f"expected a list of boxes ({{center: [x, y, z], half_extents: [hx, hy, hz]}}), got {items!r}")
    boxes = []
    for i, item in enumerate(items):
        where = f"boxes[{i}]"
        if not isinstance(item, Mapping):
            raise rd.error(where, f"expected {{center: [x, y, z], half_extents: [hx, hy, hz]}}, got {item!r}")
        rd.only(item, {"center", "half_extents"}, where)
        half = np.array(rd.vector(item, "half_extents", where, 3))
        if not np.all(half > 0):
            raise rd.error(f"{where}.half_extents", f"must be positive [m], got {half.tolist()}")
        boxes.append(Box(center=np.array(rd.vector(item, "center", where, 3)), half_extents=half))
    return tuple(boxes)


def _read_imu(rd: _RigReader, spec: Mapping[str, Any], path: str, name: str,
              columns: tuple[str, ...] | None) -> tuple[ImuStream, Path]:
    """One IMU's stream and its file: an MVNX suit's sensor (``mvnx_sensor``) or a CSV file."""
    if "mvnx_sensor" in spec:
        rd.only(spec, {"file", "mvnx_sensor", "segment", "along", "clock_offset_s"}, path)
        file = rd.file(spec, "file", path)
        return mvnx.mvnx_imu(file, rd.string(spec, "mvnx_sensor", path), name), file
    rd.only(spec, {"file", "segment", "along", "clock_offset_s", "columns", "time_unit", "acc_unit", "gyro_unit"}, path)
    order, _ = rd.value(spec, "columns", path, default=None)
    if order is not None and not (isinstance(order, list) and all(isinstance(c, str) for c in order)):
        raise rd.error(f"{path}.columns", f"expected a list of column names, got {order!r}")
    time_unit = rd.string(spec, "time_unit", path, choices=tuple(imu_files.TIME_UNITS_NS)) if "time_unit" in spec else None
    file = rd.file(spec, "file", path)
    stream = imu_files.read_imu_csv(
        file, name,
        columns=tuple(order) if order is not None else columns,
        time_unit=time_unit,
        acc_unit=rd.string(spec, "acc_unit", path, choices=tuple(imu_files.ACC_UNITS), default="m/s^2"),
        gyro_unit=rd.string(spec, "gyro_unit", path, choices=tuple(imu_files.GYRO_UNITS), default="rad/s"),
    )
    return stream, file


def _read_imus(rd: _RigReader, root: Mapping[str, Any], columns: tuple[str, ...] | None
               ) -> tuple[dict[str, ImuStream], tuple[ImuPlacement, ...], list[_Source]]:
    node = rd.section(root, "imus")
    streams, placements, sources = {}, [], []
    for name, spec in node.items():
        name, path = str(name), f"imus.{name}"
        if not isinstance(spec, Mapping):
            raise rd.error(path, "expected a mapping")
        segment = rd.string(spec, "segment", path, choices=sk.SEGMENTS)
        along = rd.number(spec, "along", path, lo=0.0, hi=1.0)
        streams[name], file = _read_imu(rd, spec, path, name, columns)
        placements.append(ImuPlacement(name, segment, along))
        sources.append(_Source(f"IMU {name}", streams[name].stamps_ns, rd.offset(spec, path), f"/imu/{name} ", file))
    return streams, tuple(placements), sources


def _read_truth(rd: _RigReader, root: Mapping[str, Any]) -> tuple[Truth, _Source]:
    node = rd.section(root, "truth")
    rd.only(node, {"format", "file", "clock_offset_s"}, "truth")
    rd.string(node, "format", "truth", choices=("mvnx",))
    file = rd.file(node, "file", "truth")
    truth = mvnx.mvnx_truth(file)
    return truth, _Source("truth", truth.stamps_ns, rd.offset(node, "truth"), "/truth/", file)


def _on_reference_clock(sources: list[_Source], reference: _Source, rig_path: Path) -> dict[str, np.ndarray]:
    """Each source's stamps on the reference clock; a source that then does
    not overlap the reference's span is refused with the offset it needs."""
    ref = reference.stamps_ns - round(reference.clock_offset_s * 1e9)
    out = {}
    for s in sources:
        t = s.stamps_ns - round(s.clock_offset_s * 1e9)
        if t[-1] < ref[0] or t[0] > ref[-1]:
            needed = (s.stamps_ns[0] - ref[0]) * 1e-9
            raise ImportFileError(
                f"{rig_path}: {s.what}: its stamps ({t[0] * 1e-9:.3f}-{t[-1] * 1e-9:.3f} s) do not overlap the {reference.what}'s "
                f"({ref[0] * 1e-9:.3f}-{ref[-1] * 1e-9:.3f} s) on its clock_offset_s {s.clock_offset_s:g}: "
                f"another clock; clock_offset_s {needed:.6f} would make their starts coincide"
            )
        out[s.what] = t
    return out


def _interpolate_poses(t_pose: np.ndarray, T: np.ndarray, t_frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Poses ``T`` (N, 4, 4) at ``t_pose`` interpolated at ``t_frames``: (M,) mask
    of the frames that get one (on a pose, or between two at most
    :data:`MAX_HEADSET_GAP_S` apart), and their (m, 4, 4)."""
    if len(t_pose) == 1:
        ok = t_frames == t_pose[0]
        return ok, T[np.zeros(int(ok.sum()), dtype=int)]
    i = np.clip(np.searchsorted(t_pose, t_frames), 1, len(t_pose) - 1)
    t0, t1 = t_pose[i - 1], t_pose[i]
    inside = (t_frames >= t_pose[0]) & (t_frames <= t_pose[-1])
    on_pose = (t_frames == t0) | (t_frames == t1)
    ok = inside & ((t1 - t0 <= MAX_HEADSET_GAP_S * 1e9) | on_pose)
    i, t0, t1 = i[ok], t0[ok], t1[ok]
    u = ((t_frames[ok] - t0) / (t1 - t0))[:, None]
    R0, R1 = T[i - 1, :3, :3], T[i, :3, :3]
    R = R0 @ lie.so3_exp(u * lie.so3_log(np.swapaxes(R0, -1, -2) @ R1))
    p = (1 - u) * T[i - 1, :3, 3] + u * T[i, :3, 3]
    return ok, lie.make_pose(R, p)


def import_recording(rig_path: str | Path, *, imu_columns: tuple[str, ...] | None = None) -> Recording:
    """The recording a rig file describes (module docstring).

    Args:
        rig_path: the rig file.
        imu_columns: the IMU CSVs' column order where the rig file gives none
            and the files' headers do not name them (``--imu-columns``).

    Raises:
        ImportFileError: a file is missing or malformed, a key unknown or
            invalid, or the streams' clocks do not overlap; the message names
            the file and the key or line.
    """
    rig_path = Path(rig_path)
    root = load_yaml(rig_path, ImportFileError)
    if not isinstance(root, Mapping):
        raise ImportFileError(f"{rig_path}: expected a mapping (keypoints, calibration, headset, floor, imus)")
    rd = _RigReader(rig_path)
    rd.only(root, {"keypoints", "calibration", "headset", "floor", "boxes", "imus", "truth"}, "")
    sources: list[_Source] = []
    keypoints, cameras = {}, ()
    if "keypoints" in root:
        keypoints, cam_sources = _read_keypoints(rd, root)
        cameras = _read_calibration(rd, root, list(keypoints))
        sources += cam_sources
    traj = T_world_head = None
    if "headset" in root:
        traj, T_world_head, head_source = _read_headset(rd, root)
        sources.append(head_source)
        T_world_head[:, 2, 3] -= _floor_z(rd, root, T_world_head)
    else:
        for key in ("floor", "boxes"):
            if key in root:
                raise rd.error(key, "only meaningful with a headset (placed in its world)")
    boxes = _read_boxes(rd, root) if "boxes" in root else ()
    imus, placements, imu_sources = _read_imus(rd, root, imu_columns) if "imus" in root else ({}, (), [])
    sources += imu_sources
    truth = None
    if "truth" in root:
        truth, truth_source = _read_truth(rd, root)
        sources.append(truth_source)
    if not sources:
        raise ImportFileError(f"{rig_path}: names no stream (keypoints, headset or imus)")

    on_ref = _on_reference_clock(sources, sources[0], rig_path)
    origin = int(min(t[0] for t in on_ref.values()))  # MCAP stamps are unsigned
    keypoints = {n: replace(s, stamps_ns=on_ref[f"camera {n}"] - origin) for n, s in keypoints.items()}
    imus = {n: replace(s, stamps_ns=on_ref[f"IMU {n}"] - origin) for n, s in imus.items()}
    if truth is not None:
        truth = replace(truth, stamps_ns=on_ref["truth"] - origin)
    headset = None
    if traj is not None:
        t_head = on_ref["headset"] - origin
        frames = np.unique(np.concatenate([s.stamps_ns for s in keypoints.values()])) if keypoints else t_head
        ok, T = _interpolate_poses(t_head, T_world_head, frames)
        if not np.all(ok):
            log.warning("headset: %d of %d camera frames get no pose (in a gap between poses over %.2f s, or outside "
                        "the trajectory)", int((~ok).sum()), ok.size, MAX_HEADSET_GAP_S)
        if not np.any(ok):
            raise ImportFileError(f"{rig_path}: the headset has no pose near any camera frame")
        headset = HeadsetStream(frames[ok], T[:, :3, 3], lie.matrix_to_quat(T[:, :3, :3]))
    rec = Recording(
        rig=Rig(cameras=cameras, imus=placements, keypoint_names=sk.KEYPOINTS),
        headset=headset, keypoints=keypoints, imus=imus, truth=truth, scene=Scene(boxes=boxes),
        meta={
            "source": f"egograph import {rig_path.name}",
            "clock_origin_ns": str(origin),
            "source_files": ";".join(str(f) for f in rd.files),
            **{f"clock_offset_s[{s.what}]": f"{s.clock_offset_s:g}" for s in sources},
        },
    )
    try:
        validate_recording(rec)
    except RecordingError as exc:
        culprit = next((f"{s.what} ({s.file})" for s in sources if str(exc).startswith(s.channel)),
                       "a stream")
        raise ImportFileError(f"{rig_path}: {culprit} holds a value no device reports ({exc})") from None
    log.info("imported %s: %d cameras, headset %s, %d IMUs", rig_path, len(keypoints),
             "yes" if headset else "no", len(imus))
    return rec
