"""MCAP recordings: what a device reports, what egograph estimates, and ground
truth kept apart, in one file.

Every message is JSON (MCAP message encoding ``json``) described by a JSON
Schema (schema encoding ``jsonschema``, draft 2020-12) whose ``$id`` carries
the schema version: ``urn:egograph:schema:v<SCHEMA_VERSION>:<schema name>``.
Poses and transforms use Foxglove's well-known schemas, so Foxglove Studio
shows the head and the cameras in 3D; everything else is egograph's own
``egograph.<Name>``, and its one-off messages also carry ``schema_version``
(= :data:`egograph.recording.SCHEMA_VERSION`).

Channels. ``<cam>`` and ``<imu>`` are the rig's camera and IMU names; "1" marks
a one-off channel (one message, stamped with the recording's first stamp),
the others carry one message per entry of their stream::

    topic                           schema                          content
    ------------------------------  ------------------------------  -----------------------------------------
    /rig/calibration             1  egograph.RigCalibration         cameras: name, width, height [px], K [px],
                                                                    D, T_head_cam; IMU placements; keypoint
                                                                    names
    /scene                       1  egograph.Scene                  ground: unit normal, offset [m]; boxes [m] (axis-aligned: a level floor)
    /headset/pose                   foxglove.PoseInFrame            T_world_head: position [m], orientation
    /camera/<cam>/keypoints         egograph.CameraKeypoints        names, u, v [px], depth [m], confidence,
                                                                    visible
    /imu/<imu>                      egograph.ImuSample              orientation (sensor to world),
                                                                    specific_force [m/s^2], angular_velocity
                                                                    [rad/s] (sensor frame)
    /tf                             foxglove.FrameTransform         head -> cam_<cam> once, world -> head per
                                                                    headset frame; for viewers, not read
    /estimate/calibration        1  egograph.EstimateCalibration    method, bone_lengths [m], imu_mountings,
                                                                    imu_heading_offsets [rad] (per frame),
                                                                    optional imu_clock_offsets [s] (per frame),
                                                                    optional imu_clock_sigmas [s] (per frame),
                                                                    optional headset_clock_offsets [s] (per frame)
    /estimate/configuration         egograph.Configuration          q: Pinocchio configuration (99 floats)
    /estimate/keypoints             egograph.KeypointPositions      positions [m] (world), optional sigma [m]
    /estimate/dynamics              egograph.Dynamics               optional (a physics stage's): contact_points
                                                                    [m], contact_forces [N] (world), com [m],
                                                                    root_wrench [N, N m], joint_torques [N m]
    /truth/calibration           1  egograph.TruthCalibration       segment_names, bone_lengths [m] or null,
                                                                    imu_mountings, imu_heading_offsets [rad]
                                                                    (per IMU sample), imu_world_alignment,
                                                                    optional imu_clock_offsets [s] (per IMU
                                                                    sample: its stamp minus true time),
                                                                    optional headset_clock_offset [s]
    /truth/keypoints                egograph.KeypointPositions      positions [m] (world); the truth stamps
    /truth/segment_orientations     egograph.SegmentOrientations    orientations, in segment_names order
    /truth/camera/<cam>/visibility  egograph.KeypointVisibility     class per keypoint: 0 visible, 1 occluded,
                                                                    2 outside
    /truth/camera/<cam>/outliers    egograph.KeypointOutliers       outlier flag per keypoint
    /truth/contacts                 egograph.FootContacts           left, right foot in contact
    /truth/head_pose                foxglove.PoseInFrame            true T_world_head

The channels under ``/estimate/`` and ``/truth/`` exist only with their
calibration message, and their per-frame channels share its frame stamps
(those of ``/estimate/configuration`` and ``/truth/keypoints``).
``Recording.meta`` is the MCAP metadata record ``egograph.meta``.

Conventions in the files:

* ``timestamp`` is ``{sec, nsec}`` of the stamp; MCAP ``log_time`` and
  ``publish_time`` are the stamp [ns], ``sequence`` the message's index in its
  channel. Stamps strictly increase within a channel.
* Quaternions are objects with named fields ``{w, x, y, z}`` (egograph's
  (w, x, y, z), and the field names of Foxglove's ``Quaternion``), so there is
  no component order to get wrong. Vectors are ``{x, y, z}``.
* Keypoint arrays are in the rig's ``keypoint_names`` order; 3D positions are
  ``{x, y, z}`` objects, ``K`` is 9 numbers, row-major.
* JSON ``null`` is NaN (not reported / unknown) where a number's schema has
  the annotation ``"nullable": true``. Foxglove's JSON Schema parser takes a
  single ``type`` per field (no ``["number", "null"]``, no ``anyOf``, no arrays
  of arrays, ``properties`` on every object), so the schemas keep to that
  subset and say "nullable" this way, as OpenAPI does; a strict validator
  wants ``"type": ["number", "null"]`` there.
* Optional parts are absent channels (``headset``, truth fields set to None)
  or absent fields (``sigma``, truth ``bone_lengths``); an estimate with no
  frames reads back without ``keypoint_sigma`` and ``dynamics``.

Reading checks everything it returns (see :class:`RecordingError`), values
no device reports included (:data:`MAX_KEYPOINT_DEPTH_M` and the bounds
beside it; headset positions within ``max_head_distance_m`` of their median);
writing runs the same checks first and replaces the target file atomically.
The lenient reader (``lenient=True``, for streams) drops a device channel's
bad messages instead, counted by channel and reason (:class:`ReadReport`).
Channels and metadata records that egograph does not know are kept byte for
byte (``Recording.foreign_channels``, ``foreign_metadata``) and written back.
Quaternions are checked to be unit within
:data:`egograph.lie.UNIT_QUATERNION_TOLERANCE` and returned exactly as stored
(not renormalised), so files round-trip bit for bit, except ``T_head_cam``:
it is stored as position + quaternion and comes back to ~1e-15.
"""

from __future__ import annotations

import bisect
import dataclasses
import heapq
import json
import logging
import os
import re
import zlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from functools import partial
from itertools import count, repeat
from operator import itemgetter
from pathlib import Path
from typing import IO, Any

import numpy as np
from mcap.records import Channel, DataEnd, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from egograph import __version__, lie
from egograph.io.atomic import atomic_output
from egograph.body.model import NQ
from egograph.body.skeleton import NUM_BONES
from egograph.recording import (
    OCCLUDED,
    OUTSIDE,
    SCHEMA_VERSION,
    VISIBLE,
    Box,
    Dynamics,
    Estimate,
    FisheyeCamera,
    ForeignChannel,
    HeadsetStream,
    ImuPlacement,
    ImuStream,
    KeypointStream,
    Recording,
    Rig,
    Scene,
    Truth,
)

log = logging.getLogger(__name__)

__all__ = [
    "MAX_HEAD_DISTANCE_M",
    "SCHEMAS",
    "ReadReport",
    "RecordingError",
    "read_estimate",
    "read_recording",
    "read_recording_and_report",
    "validate_recording",
    "write_recording",
]


class RecordingError(ValueError):
    """A recording file, or a :class:`Recording` about to be written, is invalid.

    The message names the file or the channel, and the message (index in its
    channel, and stamp) where one message is at fault, e.g.
    ``/imu/l_wrist message 12 (stamp 200000000 ns): q_world_sensor: quaternion
    at index () has norm 1.370000, not 1 within 0.001``.

    ``reason`` classifies a fault of one message for the lenient reader's
    counts: "invalid JSON", "malformed" (missing field, wrong shape or type),
    "not finite", "non-unit quaternion", "out of range", "out of order",
    "duplicate", "implausible".
    """

    def __init__(self, message: str, reason: str = "malformed"):
        super().__init__(message)
        self.reason = reason


# --------------------------------------------------------------------------
# topics and schema names
# --------------------------------------------------------------------------

_RIG = "/rig/calibration"
_SCENE = "/scene"
_HEADSET = "/headset/pose"
_TF = "/tf"
_CAMERA = "/camera/{}/keypoints"
_IMU = "/imu/{}"
_ESTIMATE_CALIBRATION = "/estimate/calibration"
_ESTIMATE_CONFIGURATION = "/estimate/configuration"
_ESTIMATE_KEYPOINTS = "/estimate/keypoints"
_ESTIMATE_DYNAMICS = "/estimate/dynamics"
_TRUTH_CALIBRATION = "/truth/calibration"
_TRUTH_KEYPOINTS = "/truth/keypoints"
_TRUTH_SEGMENTS = "/truth/segment_orientations"
_TRUTH_VISIBILITY = "/truth/camera/{}/visibility"
_TRUTH_OUTLIERS = "/truth/camera/{}/outliers"
_TRUTH_CONTACTS = "/truth/contacts"
_TRUTH_HEAD = "/truth/head_pose"
_META = "egograph.meta"

_POSE_IN_FRAME = "foxglove.PoseInFrame"
_FRAME_TRANSFORM = "foxglove.FrameTransform"
_RIG_CALIBRATION = "egograph.RigCalibration"
_SCENE_SCHEMA = "egograph.Scene"
_CAMERA_KEYPOINTS = "egograph.CameraKeypoints"
_IMU_SAMPLE = "egograph.ImuSample"
_ESTIMATE_CALIBRATION_SCHEMA = "egograph.EstimateCalibration"
_CONFIGURATION = "egograph.Configuration"
_KEYPOINT_POSITIONS = "egograph.KeypointPositions"
_DYNAMICS = "egograph.Dynamics"
_TRUTH_CALIBRATION_SCHEMA = "egograph.TruthCalibration"
_SEGMENT_ORIENTATIONS = "egograph.SegmentOrientations"
_KEYPOINT_VISIBILITY = "egograph.KeypointVisibility"
_KEYPOINT_OUTLIERS = "egograph.KeypointOutliers"
_FOOT_CONTACTS = "egograph.FootContacts"

_WORLD, _HEAD = "world", "head"
_XYZ, _WXYZ = "xyz", "wxyz"
_NAME_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")
"""Camera and IMU names: they become parts of topics."""

_MAGIC = b"\x89MCAP0\r\n"
_NS_PER_S = 1_000_000_000
_MAX_SEC = (2**63 - 1) // _NS_PER_S - 1
"""Largest ``timestamp.sec`` read: any nsec added keeps the stamp within int64."""
_UNIT_TOLERANCE = 1e-6
"""Largest accepted deviation from orthonormal / unit for rig transforms and the ground normal."""

# What a device cannot report: beyond these a value is damage, not a measurement.
MAX_KEYPOINT_DEPTH_M = 100.0
"""Largest keypoint depth [m]; a body-worn camera sees its wearer within about 2 m."""
PIXEL_MARGIN = 1.0
"""A keypoint may lie outside its image by this many image widths / heights
(detectors extrapolate a little past the border), no farther."""
MAX_SPECIFIC_FORCE = 2000.0
"""Largest specific-force magnitude [m/s^2]: about 200 g, the widest MEMS accelerometer range."""
MAX_ANGULAR_VELOCITY = 70.0
"""Largest angular-velocity magnitude [rad/s]: about 4000 deg/s, past the widest MEMS gyroscope range."""


# --------------------------------------------------------------------------
# JSON schemas
# --------------------------------------------------------------------------

_ID_RE = re.compile(r"urn:egograph:schema:v(\d+):(.+)")


def _schema_id(name: str) -> str:
    return f"urn:egograph:schema:v{SCHEMA_VERSION}:{name}"


def _num(description: str = "", *, nullable: bool = False) -> dict[str, Any]:
    """A number; ``nullable``: or null (= NaN), marked by the annotation ``"nullable": true``."""
    out: dict[str, Any] = {"type": "number"}
    if description:
        out["description"] = description
    if nullable:
        out["nullable"] = True
    return out


def _obj(properties: dict[str, Any], description: str = "", optional: Iterable[str] = ()) -> dict[str, Any]:
    out: dict[str, Any] = {"type": "object"}
    if description:
        out["description"] = description
    out["properties"] = properties
    out["required"] = [k for k in properties if k not in set(optional)]
    return out


def _arr(items: dict[str, Any], description: str = "", length: int | None = None) -> dict[str, Any]:
    out: dict[str, Any] = {"type": "array"}
    if description:
        out["description"] = description
    out["items"] = items
    if length is not None:
        out["minItems"] = out["maxItems"] = length
    return out


def _vec3(description: str, *, nullable: bool = False) -> dict[str, Any]:
    return _obj({k: _num(nullable=nullable) for k in _XYZ}, description)


def _quat(description: str) -> dict[str, Any]:
    return _obj({k: _num() for k in _WXYZ}, f"{description} Unit quaternion with named components.")


def _map(values: dict[str, Any], description: str) -> dict[str, Any]:
    # "properties" although empty: Foxglove's parser requires it on every object
    return {"type": "object", "description": description, "properties": {}, "additionalProperties": values}


_STRING = {"type": "string"}
_BOOL_SCHEMA = {"type": "boolean"}
_TIME = _obj(
    {
        "sec": {"type": "integer", "minimum": 0, "description": "[s]"},
        "nsec": {"type": "integer", "minimum": 0, "maximum": _NS_PER_S - 1, "description": "[ns]"},
    },
    "Stamp on the recording's clock; MCAP log_time = sec * 1e9 + nsec.",
)
_POSE = _obj(
    {"position": _vec3("Origin [m]."), "orientation": _quat("Rotation, child to parent frame.")},
    "A pose T_parent_child.",
)
_POSITIONS = _arr(_vec3("[m], world; null = NaN.", nullable=True), "Per keypoint, in the rig's keypoint_names order.")
_NUMBERS = _arr(_num())
_IMU_QUATERNIONS = _map(_quat("Per IMU name: R_segment_sensor or an alignment rotation."), "IMU name -> rotation.")
_ESTIMATED_MOUNTINGS = _map(
    {
        "oneOf": [
            _quat("R_segment_sensor, static."),
            _arr(_quat("R_segment_sensor at one frame."), "Per frame (online estimators, whose calibration evolves)."),
        ]
    },
    "IMU name -> estimated mounting, static or per frame.",
)


def _message_schema(
    name: str,
    description: str,
    properties: dict[str, Any],
    optional: Iterable[str] = (),
    *,
    versioned: bool = False,
) -> dict[str, Any]:
    """A whole message schema: ``timestamp`` (+ ``schema_version``) and ``properties``."""
    head: dict[str, Any] = {"timestamp": _TIME}
    if versioned:
        head["schema_version"] = {"type": "integer", "minimum": 1, "description": "egograph.recording.SCHEMA_VERSION"}
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": _schema_id(name),
        "title": name,
        **_obj({**head, **properties}, description, optional),
    }


def _build_schemas() -> dict[str, dict[str, Any]]:
    camera = _obj(
        {
            "name": _STRING,
            "width": {"type": "integer", "minimum": 1, "description": "[px]"},
            "height": {"type": "integer", "minimum": 1, "description": "[px]"},
            "K": _arr(_num(), "Intrinsic matrix [px], 3 x 3 row-major.", length=9),
            "D": _arr(_num(), "OpenCV fisheye distortion k1..k4.", length=4),
            "T_head_cam": _POSE,
        },
        "One OpenCV-fisheye camera; optical frame x right, y down, z forward.",
    )
    imu = _obj(
        {"name": _STRING, "segment": _STRING, "along": _num("0 at the proximal joint, 1 at the distal joint.")},
        "Nominal IMU placement.",
    )
    box = _obj({"center": _vec3("[m], world."), "half_extents": _vec3("[m].")}, "Axis-aligned box.")
    keypoint_column = _arr(_num(nullable=True), "Per keypoint (rig order); null = not reported.")
    schemas = [
        _message_schema(
            _POSE_IN_FRAME,
            "A timestamped pose for an object or reference frame in 3D space.",
            {"frame_id": _STRING, "pose": _POSE},
        ),
        _message_schema(
            _FRAME_TRANSFORM,
            "A transform between two reference frames in 3D space.",
            {
                "parent_frame_id": _STRING,
                "child_frame_id": _STRING,
                "translation": _vec3("Child origin in the parent frame [m]."),
                "rotation": _quat("Child to parent."),
            },
        ),
        _message_schema(
            _RIG_CALIBRATION,
            "Nominal device calibration.",
            {"cameras": _arr(camera), "imus": _arr(imu), "keypoint_names": _arr(_STRING)},
            versioned=True,
        ),
        _message_schema(
            _SCENE_SCHEMA,
            "Known scene: ground plane normal . p = offset, and boxes.",
            {
                "ground": _obj({"normal": _vec3("Unit normal, world."), "offset": _num("[m]")}),
                "boxes": _arr(box),
            },
            versioned=True,
        ),
        _message_schema(
            _CAMERA_KEYPOINTS,
            "2D keypoint detections of one camera at one frame.",
            {
                "names": _arr(_STRING, "Keypoint names; must equal the rig's keypoint_names."),
                "u": keypoint_column,
                "v": keypoint_column,
                "depth": keypoint_column,
                "confidence": _arr(_num(), "Detector confidence in [0, 1]; 0 = not reported."),
                "visible": _arr(_BOOL_SCHEMA, "The detector's own visible flag."),
            },
        ),
        _message_schema(
            _IMU_SAMPLE,
            "One IMU sample in the sensor frame.",
            {
                "orientation": _quat("Sensor to world, from the sensor's fusion."),
                "specific_force": _vec3("[m/s^2], gravity included (at rest +9.81 up)."),
                "angular_velocity": _vec3("[rad/s]."),
            },
        ),
        _message_schema(
            _CONFIGURATION,
            "Body configuration: Pinocchio q of egograph's body model.",
            {"q": _arr(_num(), "[p_world_pelvis (3), quat xyzw (4), 23 joint quats xyzw (4 each)].", length=NQ)},
        ),
        _message_schema(
            _KEYPOINT_POSITIONS,
            "3D keypoint positions at one frame.",
            {"positions": _POSITIONS, "sigma": _arr(_num(), "Per keypoint marginal std [m].")},
            optional=("sigma",),
        ),
        _message_schema(
            _DYNAMICS,
            "What a physics stage adds to an estimate at one frame.",
            {
                "contact_points": _arr(_vec3("[m], world."), "The points that may push on the floor (the sole points)."),
                "contact_forces": _arr(_vec3("[N], world."), "The force at each contact point, in contact_points order."),
                "com": _vec3("The body's centre of mass [m], world."),
                "root_wrench": _arr(_num(nullable=True), "Residual root wrench: force [N] then moment [N m], in the "
                                    "root's frame; null where the frame has no dynamics.", length=6),
                "joint_torques": _arr(_num(nullable=True), "[N m], 23 joints x 3, each in its segment's frame; "
                                      "null where unknown.", length=3 * NUM_BONES),
            },
        ),
        _message_schema(
            _ESTIMATE_CALIBRATION_SCHEMA,
            "What an estimator reports once.",
            {
                "method": _STRING,
                "bone_lengths": _arr(_num(), "[m], egograph's bones.", length=NUM_BONES),
                "imu_mountings": _ESTIMATED_MOUNTINGS,
                "imu_heading_offsets": _map(_NUMBERS, "IMU name -> heading offset [rad] per frame."),
                "imu_clock_offsets": _map(_NUMBERS, "IMU name -> clock offset [s] (stamps minus camera time) per frame."),
                "imu_clock_sigmas": _map(_NUMBERS, "IMU name -> marginal standard deviation [s] of its clock offset per frame."),
                "headset_clock_offsets": _arr(_num(), "The headset's clock offset [s] (stamps minus camera time) per frame."),
            },
            optional=("imu_clock_offsets", "imu_clock_sigmas", "headset_clock_offsets"),
            versioned=True,
        ),
        _message_schema(
            _TRUTH_CALIBRATION_SCHEMA,
            "Ground truth that is not per frame.",
            {
                "segment_names": _arr(_STRING),
                "bone_lengths": _arr(_num(), "[m], egograph's bones; absent if unknown.", length=NUM_BONES),
                "imu_mountings": _IMU_QUATERNIONS,
                "imu_heading_offsets": _map(_NUMBERS, "IMU name -> heading error [rad] per IMU sample."),
                "imu_world_alignment": _IMU_QUATERNIONS,
                "imu_clock_offsets": _map(_NUMBERS, "IMU name -> stamp minus true time [s] per IMU sample."),
                "headset_clock_offset": _num("The headset's stamps minus true time [s]."),
            },
            optional=("bone_lengths", "imu_clock_offsets", "headset_clock_offset"),
            versioned=True,
        ),
        _message_schema(
            _SEGMENT_ORIENTATIONS,
            "True segment orientations (segment to world), in /truth/calibration segment_names order.",
            {"orientations": _arr(_quat("Segment to world."))},
        ),
        _message_schema(
            _KEYPOINT_VISIBILITY,
            "True visibility of each keypoint in one camera.",
            {
                "visibility": _arr(
                    {"type": "integer", "enum": [VISIBLE, OCCLUDED, OUTSIDE]}, "0 visible, 1 occluded, 2 outside."
                )
            },
        ),
        _message_schema(
            _KEYPOINT_OUTLIERS,
            "Whether each detection of one camera is an outlier.",
            {"outlier": _arr(_BOOL_SCHEMA)},
        ),
        _message_schema(
            _FOOT_CONTACTS,
            "True foot contacts.",
            {"left": _BOOL_SCHEMA, "right": _BOOL_SCHEMA},
        ),
    ]
    return {s["title"]: s for s in schemas}


SCHEMAS: dict[str, dict[str, Any]] = _build_schemas()
"""Schema name -> JSON Schema of every channel that egograph writes."""


# --------------------------------------------------------------------------
# checks shared by the writer and the reader
# --------------------------------------------------------------------------


_Messages = list[dict[str, Any]]
"""The decoded JSON messages of one channel, in file order."""


@dataclass(frozen=True)
class _Where:
    """A channel, and the stamps of its messages, for error messages."""

    topic: str
    stamps_ns: np.ndarray | None = None

    def fail(self, i: int, what: str, reason: str = "malformed") -> RecordingError:
        stamp = ""
        if self.stamps_ns is not None and 0 <= i < len(self.stamps_ns):
            stamp = f" (stamp {int(self.stamps_ns[i])} ns)"
        return RecordingError(f"{self.topic} message {i}{stamp}: {what}", reason)


_FLOAT_KINDS, _INT_KINDS, _BOOL_KINDS = "fiu", "iu", "b"
_KIND_NAMES = {_FLOAT_KINDS: "numbers", _INT_KINDS: "integers", _BOOL_KINDS: "booleans"}


def _py(x: Any) -> Any:
    return x.item() if isinstance(x, np.generic) else x


def _require(
    where: _Where,
    name: str,
    bad: np.ndarray,
    what: str,
    values: Any = None,
    *,
    one_off: bool = False,
    reason: str = "out of range",
) -> None:
    """Raise for the first true entry of ``bad`` (axis 0: message; ``one_off``: all of message 0)."""
    bad = np.asarray(bad, dtype=bool)
    if not bad.any():
        return
    if one_off:
        bad = bad[None]
        values = None if values is None else np.asarray(values)[None]
    idx = tuple(int(i) for i in np.argwhere(bad)[0])
    at = name + "".join(f"[{j}]" for j in idx[1:])
    got = "" if values is None else f" (got {_py(np.asarray(values, dtype=object)[idx])!r})"
    raise where.fail(idx[0], f"{at} {what}{got}", reason)


def _shaped(where: _Where, name: str, a: Any, shape: tuple[int, ...], kinds: str = _FLOAT_KINDS) -> np.ndarray:
    """``a`` as an array of ``shape`` whose dtype kind is one of ``kinds``."""
    a = np.asarray(a)
    if a.shape != shape:
        raise RecordingError(f"{where.topic}: {name} has shape {a.shape}, expected {shape}")
    if a.dtype.kind not in kinds:
        raise RecordingError(f"{where.topic}: {name} has dtype {a.dtype}, expected {_KIND_NAMES[kinds]}")
    return a


def _finite(
    where: _Where, name: str, a: Any, shape: tuple[int, ...], *, allow_nan: bool = False, one_off: bool = False
) -> np.ndarray:
    """Float array of ``shape``, finite (NaN allowed where ``allow_nan``)."""
    a = _shaped(where, name, a, shape).astype(float, copy=False)
    bad = np.isinf(a) if allow_nan else ~np.isfinite(a)
    _require(where, name, bad, "is infinite" if allow_nan else "is not finite", a, one_off=one_off, reason="not finite")
    return a


def _quaternions(where: _Where, name: str, q: Any, shape: tuple[int, ...], *, one_off: bool = False) -> None:
    """Unit (w, x, y, z) quaternions of ``shape`` (axis 0: message unless ``one_off``)."""
    q = _shaped(where, name, q, shape)
    try:
        lie.check_unit_quaternions(q, name)
    except lie.QuaternionError as exc:
        if one_off:
            raise where.fail(0, str(exc), "non-unit quaternion") from exc
        for i, qi in enumerate(q):  # find the message at fault
            try:
                lie.check_unit_quaternions(qi, name)
            except lie.QuaternionError as exc_i:
                reason = "non-unit quaternion" if np.all(np.isfinite(qi)) else "not finite"
                raise where.fail(i, str(exc_i), reason) from exc_i
        raise


def _stamps(topic: str, stamps_ns: Any) -> _Where:
    """Check (N,) integer stamps [ns], >= 0 and strictly increasing; the channel's _Where."""
    s = np.asarray(stamps_ns)
    if s.ndim != 1 or s.dtype.kind not in _INT_KINDS:
        raise RecordingError(f"{topic}: stamps_ns must be a 1-D integer array [ns], got {s.dtype} {s.shape}")
    where = _Where(topic, s.astype(np.int64))
    _require(where, "stamp", s < 0, "is negative (MCAP log times are unsigned)", s)
    bad = np.flatnonzero(np.diff(where.stamps_ns) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        prev = int(where.stamps_ns[i - 1])
        reason = "duplicate" if where.stamps_ns[i] == prev else "out of order"
        raise where.fail(i, f"stamp is not after the previous message's ({prev} ns): out of order or duplicate", reason)
    return where


def _names(where: _Where, name: str, names: Iterable[Any], *, topic_safe: bool = False) -> None:
    names = list(names)
    for i, n in enumerate(names):
        if not isinstance(n, str) or not n:
            raise where.fail(0, f"{name}[{i}] must be a non-empty string, got {n!r}")
        if topic_safe and not _NAME_RE.fullmatch(n):
            raise where.fail(0, f"{name}[{i}] = {n!r} may only use letters, digits, '_', '.', '-' (it names topics)")
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise where.fail(0, f"{name} has duplicates {dupes}")


def _member(topic: str, what: str, name: str, names: Iterable[str]) -> None:
    names = list(names)
    if name not in names:
        raise RecordingError(f"{topic}: {what} {name!r} is not in the rig (it has {names})")


def _keyed(topic: str, key: str, name: str) -> None:
    if key != name:
        raise RecordingError(f"{topic}: stored under key {key!r} but named {name!r}")


def _visibility(where: _Where, v: np.ndarray) -> np.ndarray:
    """Integer visibility classes -> int8, checked before the cast."""
    _require(where, "visibility", ~np.isin(v, (VISIBLE, OCCLUDED, OUTSIDE)), "is not 0, 1 or 2", v)
    return v.astype(np.int8)


def _configuration_quaternions(q: np.ndarray) -> np.ndarray:
    """(N, NQ) Pinocchio q -> (N, 1 + NUM_BONES, 4) its quaternion blocks (root, then joints)."""
    return np.concatenate([q[:, None, 3:7], q[:, 7:].reshape(len(q), NUM_BONES, 4)], axis=1)


# -- per dataclass -----------------------------------------------------------


def validate_recording(rec: Recording) -> None:
    """Raise :class:`RecordingError` for everything :func:`write_recording`
    refuses and :func:`read_recording` never returns (importers check what
    they assemble with it)."""
    _validate_recording(rec)


def _validate_recording(rec: Recording) -> None:
    """Everything :func:`write_recording` refuses and :func:`read_recording` never returns."""
    _validate_rig(rec.rig)
    _validate_scene(rec.scene)
    if rec.headset is not None:
        _validate_poses(_HEADSET, rec.headset.stamps_ns, rec.headset.p_world_head, rec.headset.q_world_head, "head")
    for key, stream in rec.keypoints.items():
        _validate_keypoints(key, stream, rec.rig)
    for key, imu in rec.imus.items():
        _validate_imu(key, imu, rec.rig)
    if rec.truth is not None:
        _validate_truth(rec.truth, rec)
    if rec.estimate is not None:
        _validate_estimate(rec.estimate, rec)
    if not all(isinstance(k, str) and isinstance(v, str) for k, v in rec.meta.items()):
        raise RecordingError(f"meta ({_META}) must map str to str, got {rec.meta!r}")


def _validate_rig(rig: Rig) -> None:
    where = _Where(_RIG)
    _names(where, "cameras", [c.name for c in rig.cameras], topic_safe=True)
    _names(where, "imus", [i.name for i in rig.imus], topic_safe=True)
    _names(where, "keypoint_names", rig.keypoint_names)
    for i, cam in enumerate(rig.cameras):
        at = f"cameras[{i}]"
        if not all(type(n) is int and n > 0 for n in (cam.width, cam.height)):
            size = f"{cam.width!r} x {cam.height!r}"
            raise where.fail(0, f"{at}: width, height must be positive integers [px], got {size}")
        _finite(where, f"{at}.K", cam.K, (3, 3), one_off=True)
        _finite(where, f"{at}.D", cam.D, (4,), one_off=True)
        _rigid(where, f"{at}.T_head_cam", cam.T_head_cam)
    for i, imu in enumerate(rig.imus):
        if not isinstance(imu.segment, str) or not imu.segment:
            raise where.fail(0, f"imus[{i}].segment must be a non-empty string, got {imu.segment!r}")
        _finite(where, f"imus[{i}].along", imu.along, (), one_off=True)


def _rigid(where: _Where, name: str, T: Any) -> None:
    T = _finite(where, name, T, (4, 4), one_off=True)
    R = T[:3, :3]
    orthonormal = np.allclose(R.T @ R, np.eye(3), rtol=0, atol=_UNIT_TOLERANCE) and np.linalg.det(R) > 0
    if not orthonormal or not np.array_equal(T[3], [0.0, 0.0, 0.0, 1.0]):
        raise where.fail(0, f"{name} is not a rigid transform (orthonormal rotation, det +1, last row 0 0 0 1)")


def _validate_scene(scene: Scene) -> None:
    where = _Where(_SCENE)
    normal = _finite(where, "ground_normal", scene.ground_normal, (3,), one_off=True)
    if abs(np.linalg.norm(normal) - 1.0) > _UNIT_TOLERANCE:
        raise where.fail(0, f"ground_normal must be a unit vector, got {normal.tolist()}")
    _finite(where, "ground_offset", scene.ground_offset, (), one_off=True)
    for i, box in enumerate(scene.boxes):
        _finite(where, f"boxes[{i}].center", box.center, (3,), one_off=True)
        half = _finite(where, f"boxes[{i}].half_extents", box.half_extents, (3,), one_off=True)
        _require(where, f"boxes[{i}].half_extents", half <= 0, "must be positive [m]", half, one_off=True)


def _validate_poses(topic: str, stamps_ns: Any, p: Any, q: Any, frame: str) -> None:
    where = _stamps(topic, stamps_ns)
    n = len(where.stamps_ns)
    _finite(where, f"p_world_{frame}", p, (n, 3))
    _quaternions(where, f"q_world_{frame}", q, (n, 4))


def _validate_keypoints(key: str, s: KeypointStream, rig: Rig) -> None:
    topic = _CAMERA.format(s.camera)
    _keyed(topic, key, s.camera)
    _member(topic, "camera", s.camera, [c.name for c in rig.cameras])
    where = _stamps(topic, s.stamps_ns)
    shape = (len(where.stamps_ns), len(rig.keypoint_names))
    pixels = _finite(where, "pixels", s.pixels, (*shape, 2), allow_nan=True)
    camera = rig.camera(s.camera)
    for axis, name, size in ((0, "u", camera.width), (1, "v", camera.height)):
        c = pixels[..., axis]
        outside = (c < -PIXEL_MARGIN * size) | (c > (1 + PIXEL_MARGIN) * size)
        _require(where, name, outside, f"is farther outside the {size} px image than {PIXEL_MARGIN:g} x its size", c)
    depth = _finite(where, "depth", s.depth, shape, allow_nan=True)
    _require(where, "depth", (depth <= 0) | (depth > MAX_KEYPOINT_DEPTH_M),
             f"must be in (0, {MAX_KEYPOINT_DEPTH_M:g}] m or null", depth)
    confidence = _finite(where, "confidence", s.confidence, shape)
    _require(where, "confidence", (confidence < 0) | (confidence > 1), "is outside [0, 1]", confidence)
    _shaped(where, "visible", s.visible, shape, _BOOL_KINDS)


def _validate_imu(key: str, s: ImuStream, rig: Rig) -> None:
    topic = _IMU.format(s.name)
    _keyed(topic, key, s.name)
    _member(topic, "IMU", s.name, [i.name for i in rig.imus])
    where = _stamps(topic, s.stamps_ns)
    n = len(where.stamps_ns)
    _quaternions(where, "q_world_sensor", s.q_world_sensor, (n, 4))
    for name, value, bound, unit in (
        ("specific_force", s.specific_force, MAX_SPECIFIC_FORCE, "m/s^2"),
        ("angular_velocity", s.angular_velocity, MAX_ANGULAR_VELOCITY, "rad/s"),
    ):
        magnitude = np.linalg.norm(_finite(where, name, value, (n, 3)), axis=-1)
        _require(where, name, magnitude > bound, f"magnitude is over {bound:g} {unit}, beyond any IMU's range", magnitude)


def _validate_imu_rotations(where: _Where, rig: Rig, name: str, rotations: dict[str, Any]) -> None:
    """A per-IMU dict of (4,) unit quaternions (w, x, y, z), keyed by rig IMUs."""
    for imu, q in rotations.items():
        _member(f"{where.topic} message 0: {name}", "IMU", imu, [i.name for i in rig.imus])
        _quaternions(where, f"{name}[{imu!r}]", q, (4,), one_off=True)


def _validate_imu_series(
    where: _Where, rig: Rig, offsets: dict[str, Any], length: Callable[[str, Any], int], name: str
) -> None:
    """A per-IMU dict of (length(imu, value),) finite values (heading [rad] or clock [s] offsets), keyed by rig IMUs."""
    for imu, a in offsets.items():
        _member(f"{where.topic} message 0: {name}", "IMU", imu, [i.name for i in rig.imus])
        _finite(where, f"{name}[{imu!r}]", a, (length(imu, a),), one_off=True)


def _validate_bone_lengths(where: _Where, bone_lengths: Any) -> None:
    lengths = _finite(where, "bone_lengths", bone_lengths, (NUM_BONES,), one_off=True)
    _require(where, "bone_lengths", lengths <= 0, "must be positive [m]", lengths, one_off=True)


def _validate_truth(t: Truth, rec: Recording) -> None:
    rig = rec.rig
    where = _stamps(_TRUTH_KEYPOINTS, t.stamps_ns)
    n, k = len(where.stamps_ns), len(rig.keypoint_names)
    _finite(where, "keypoints", t.keypoints, (n, k, 3), allow_nan=True)
    calibration = _Where(_TRUTH_CALIBRATION)
    _names(calibration, "segment_names", t.segment_names)
    if t.q_world_segment is not None:
        segments = _Where(_TRUTH_SEGMENTS, where.stamps_ns)
        _quaternions(segments, "q_world_segment", t.q_world_segment, (n, len(t.segment_names), 4))
    if t.bone_lengths is not None:
        _validate_bone_lengths(calibration, t.bone_lengths)

    _validate_imu_rotations(calibration, rig, "imu_mountings", t.imu_mountings)
    _validate_imu_rotations(calibration, rig, "imu_world_alignment", t.imu_world_alignment)

    def samples(imu: str, a: Any) -> int:  # one offset per IMU sample, where the IMU's stream is there
        return len(rec.imus[imu].stamps_ns) if imu in rec.imus else int(np.size(a))

    _validate_imu_series(calibration, rig, t.imu_heading_offsets, samples, "imu_heading_offsets")
    _validate_imu_series(calibration, rig, t.imu_clock_offsets, samples, "imu_clock_offsets")
    if t.headset_clock_offset_s is not None:
        _finite(calibration, "headset_clock_offset", np.asarray(t.headset_clock_offset_s, dtype=float), (), one_off=True)
    cameras = [c.name for c in rig.cameras]
    for cam, vis in t.visibility.items():
        topic = _TRUTH_VISIBILITY.format(cam)
        _member(topic, "camera", cam, cameras)
        at_camera = _Where(topic, where.stamps_ns)
        _visibility(at_camera, _shaped(at_camera, "visibility", vis, (n, k), _INT_KINDS))
    for cam, out in t.outliers.items():
        topic = _TRUTH_OUTLIERS.format(cam)
        _member(topic, "camera", cam, cameras)
        _shaped(_Where(topic), "outliers", out, (n, k), _BOOL_KINDS)
    if t.contacts is not None:
        _shaped(_Where(_TRUTH_CONTACTS), "contacts", t.contacts, (n, 2), _BOOL_KINDS)
    if (t.p_world_head is None) != (t.q_world_head is None):
        raise RecordingError(f"{_TRUTH_HEAD}: p_world_head and q_world_head must both be set or both be None")
    if t.p_world_head is not None:
        _validate_poses(_TRUTH_HEAD, t.stamps_ns, t.p_world_head, t.q_world_head, "head")


def _validate_estimate(e: Estimate, rec: Recording) -> None:
    calibration = _Where(_ESTIMATE_CALIBRATION)
    if not isinstance(e.method, str) or not e.method:
        raise calibration.fail(0, f"method must be a non-empty string, got {e.method!r}")
    where = _stamps(_ESTIMATE_CONFIGURATION, e.stamps_ns)
    n, k = len(where.stamps_ns), len(rec.rig.keypoint_names)
    q = _finite(where, "q", e.q, (n, NQ))
    _quaternions(where, "q", _configuration_quaternions(q), (n, 1 + NUM_BONES, 4))
    keypoints = _Where(_ESTIMATE_KEYPOINTS, where.stamps_ns)
    _finite(keypoints, "keypoints", e.keypoints, (n, k, 3))
    if e.keypoint_sigma is not None:
        sigma = _finite(keypoints, "keypoint_sigma", e.keypoint_sigma, (n, k))
        _require(keypoints, "keypoint_sigma", sigma < 0, "is negative", sigma)
    _validate_bone_lengths(calibration, e.bone_lengths)
    for imu, q in e.imu_mountings.items():
        _member(f"{calibration.topic} message 0: imu_mountings", "IMU", imu, [i.name for i in rec.rig.imus])
        shape = (4,) if np.ndim(q) == 1 else (n, 4)
        _quaternions(calibration, f"imu_mountings[{imu!r}]", q, shape, one_off=True)
    _validate_imu_series(calibration, rec.rig, e.imu_heading_offsets, lambda imu, a: n, "imu_heading_offsets")
    _validate_imu_series(calibration, rec.rig, e.imu_clock_offsets, lambda imu, a: n, "imu_clock_offsets")
    _validate_imu_series(calibration, rec.rig, e.imu_clock_sigmas, lambda imu, a: n, "imu_clock_sigmas")
    for imu, a in e.imu_clock_sigmas.items():
        _require(calibration, f"imu_clock_sigmas[{imu!r}]", np.asarray(a) < 0, "is negative", np.asarray(a), one_off=True)
    if e.headset_clock_offset_s is not None:
        _finite(calibration, "headset_clock_offsets", e.headset_clock_offset_s, (n,), one_off=True)
    if e.dynamics is not None:
        _validate_dynamics(_Where(_ESTIMATE_DYNAMICS, where.stamps_ns), e.dynamics, n)


def _validate_dynamics(where: _Where, d: Dynamics, n: int) -> None:
    p = np.shape(d.contact_points)[1] if np.ndim(d.contact_points) == 3 else -1
    _finite(where, "contact_points", d.contact_points, (n, p, 3))
    _finite(where, "contact_forces", d.contact_forces, (n, p, 3))
    _finite(where, "com", d.com, (n, 3))
    _finite(where, "root_wrench", d.root_wrench, (n, 6), allow_nan=True)
    _finite(where, "joint_torques", d.joint_torques, (n, 3 * NUM_BONES), allow_nan=True)


# --------------------------------------------------------------------------
# writing: Recording -> JSON objects per channel
# --------------------------------------------------------------------------


_CHUNK_FRAMES = 2048
"""Frames converted to JSON-ready objects at a time: bounds the writer's memory."""


@dataclass(frozen=True)
class _Stream:
    """One channel to write, in stamp order: ``encode(frames)`` makes the messages of a slice of frames."""

    topic: str
    schema: str
    stamps_ns: np.ndarray
    encode: Callable[[slice], Iterable[dict[str, Any]]]

    def messages(self) -> Iterator[dict[str, Any]]:
        for start in range(0, len(self.stamps_ns), _CHUNK_FRAMES):
            yield from self.encode(slice(start, start + _CHUNK_FRAMES))


def _times(stamps_ns: np.ndarray) -> list[dict[str, int]]:
    sec, nsec = np.divmod(np.asarray(stamps_ns, dtype=np.int64), _NS_PER_S)
    return [{"sec": s, "nsec": ns} for s, ns in zip(sec.tolist(), nsec.tolist())]


def _floats(a: Any) -> list[Any]:
    """Float array -> nested lists for JSON, NaN as null (vectorised)."""
    a = np.asarray(a, dtype=float)
    nan = np.isnan(a)
    if not nan.any():
        return a.tolist()
    out = a.astype(object)
    out[nan] = None
    return out.tolist()


def _named(a: Any, keys: str) -> Any:
    """(..., len(keys)) array -> objects with one field per key (NaN as null), nested as the leading axes (<= 2)."""
    a = np.asarray(a, dtype=float)
    lead = a.shape[:-1]
    objects = [dict(zip(keys, row)) for row in _floats(a.reshape(-1, len(keys)))]
    if not lead:
        return objects[0]
    if len(lead) == 1:
        return objects
    m = lead[1]
    return [objects[i * m : (i + 1) * m] for i in range(lead[0])]


def _to_list(a: np.ndarray) -> list[Any]:
    return a.tolist()


_vectors_json = partial(_named, keys=_XYZ)
"""(..., 3) [x, y, z] -> {x, y, z} objects, NaN as null."""
_quaternions_json = partial(_named, keys=_WXYZ)
"""(..., 4) (w, x, y, z) -> {w, x, y, z} objects."""


def _frames(stamps_ns: np.ndarray, **columns: list[Any]) -> Iterator[dict[str, Any]]:
    """One message per stamp: its timestamp and the i-th entry of every column."""
    names = list(columns)
    for t, *values in zip(_times(stamps_ns), *columns.values(), strict=True):
        yield {"timestamp": t, **dict(zip(names, values))}


def _one_off(topic: str, schema: str, t0: int, **content: Any) -> _Stream:
    stamps = np.array([t0], dtype=np.int64)
    message = {"timestamp": _times(stamps)[0], "schema_version": SCHEMA_VERSION, **content}
    return _Stream(topic, schema, stamps, lambda frames: [message])


def _frame_stream(topic: str, schema: str, stamps_ns: np.ndarray, **columns: Callable[[slice], list[Any]]) -> _Stream:
    """A per-frame stream whose columns are ``column(frames)``: JSON-ready values of a slice of frames."""

    def encode(frames: slice) -> Iterator[dict[str, Any]]:
        return _frames(stamps_ns[frames], **{name: column(frames) for name, column in columns.items()})

    return _Stream(topic, schema, stamps_ns, encode)


def _json_rows(a: Any, to_json: Callable[[Any], list[Any]] = _floats) -> Callable[[slice], list[Any]]:
    """A column for ``_frame_stream``: ``to_json`` of the rows of ``a`` at the frames asked for."""
    a = np.asarray(a)
    return lambda frames: to_json(a[frames])


def _pose_object(T: np.ndarray) -> dict[str, Any]:
    T = np.asarray(T, dtype=float)
    return {"position": _named(T[:3, 3], _XYZ), "orientation": _named(lie.matrix_to_quat(T[:3, :3]), _WXYZ)}


def _pose_stream(topic: str, stamps_ns: np.ndarray, p: Any, q: Any) -> _Stream:
    positions, orientations = _json_rows(p, _vectors_json), _json_rows(q, _quaternions_json)

    def poses(frames: slice) -> list[dict[str, Any]]:
        return [{"position": a, "orientation": b} for a, b in zip(positions(frames), orientations(frames))]

    frame_ids = _json_rows(np.full(len(stamps_ns), _WORLD), _to_list)
    return _frame_stream(topic, _POSE_IN_FRAME, stamps_ns, frame_id=frame_ids, pose=poses)


def _tf_stream(rig: Rig, headset: HeadsetStream | None, t0: int) -> _Stream:
    """head -> cam_<name> once at t0, then world -> head per headset frame."""
    T = np.array([c.T_head_cam for c in rig.cameras], dtype=float).reshape(-1, 4, 4)
    p, q, stamps = [T[:, :3, 3]], [lie.matrix_to_quat(T[:, :3, :3])], [np.full(len(T), t0, np.int64)]
    n = 0
    if headset is not None:
        n = len(headset.stamps_ns)
        p.append(headset.p_world_head)
        q.append(headset.q_world_head)
        stamps.append(np.asarray(headset.stamps_ns, dtype=np.int64))
    return _frame_stream(
        _TF,
        _FRAME_TRANSFORM,
        np.concatenate(stamps),
        parent_frame_id=_json_rows(np.array([_HEAD] * len(T) + [_WORLD] * n), _to_list),
        child_frame_id=_json_rows(np.array([f"cam_{c.name}" for c in rig.cameras] + [_HEAD] * n), _to_list),
        translation=_json_rows(np.concatenate(p), _vectors_json),
        rotation=_json_rows(np.concatenate(q), _quaternions_json),
    )


def _rig_stream(rig: Rig, t0: int) -> _Stream:
    cameras = [
        {
            "name": c.name,
            "width": c.width,
            "height": c.height,
            "K": _floats(np.reshape(c.K, 9)),
            "D": _floats(c.D),
            "T_head_cam": _pose_object(c.T_head_cam),
        }
        for c in rig.cameras
    ]
    imus = [{"name": i.name, "segment": i.segment, "along": float(i.along)} for i in rig.imus]
    return _one_off(_RIG, _RIG_CALIBRATION, t0, cameras=cameras, imus=imus, keypoint_names=list(rig.keypoint_names))


def _scene_stream(scene: Scene, t0: int) -> _Stream:
    ground = {"normal": _named(scene.ground_normal, _XYZ), "offset": float(scene.ground_offset)}
    boxes = [{"center": _named(b.center, _XYZ), "half_extents": _named(b.half_extents, _XYZ)} for b in scene.boxes]
    return _one_off(_SCENE, _SCENE_SCHEMA, t0, ground=ground, boxes=boxes)


def _camera_stream(s: KeypointStream, names: tuple[str, ...]) -> _Stream:
    pixels = np.asarray(s.pixels, dtype=float)
    return _frame_stream(
        _CAMERA.format(s.camera),
        _CAMERA_KEYPOINTS,
        s.stamps_ns,
        names=_json_rows(np.broadcast_to(np.array(names), (len(s.stamps_ns), len(names))), _to_list),
        u=_json_rows(pixels[..., 0]),
        v=_json_rows(pixels[..., 1]),
        depth=_json_rows(s.depth),
        confidence=_json_rows(s.confidence),
        visible=_json_rows(s.visible, _to_list),
    )


def _imu_stream(s: ImuStream) -> _Stream:
    return _frame_stream(
        _IMU.format(s.name),
        _IMU_SAMPLE,
        s.stamps_ns,
        orientation=_json_rows(s.q_world_sensor, _quaternions_json),
        specific_force=_json_rows(s.specific_force, _vectors_json),
        angular_velocity=_json_rows(s.angular_velocity, _vectors_json),
    )


def _quaternion_map(values: dict[str, np.ndarray]) -> dict[str, Any]:
    return {name: _named(q, _WXYZ) for name, q in values.items()}


def _floats_map(values: dict[str, np.ndarray]) -> dict[str, Any]:
    return {name: _floats(a) for name, a in values.items()}


def _estimate_streams(e: Estimate, t0: int) -> list[_Stream]:
    calibration = _one_off(
        _ESTIMATE_CALIBRATION,
        _ESTIMATE_CALIBRATION_SCHEMA,
        t0,
        method=e.method,
        bone_lengths=_floats(e.bone_lengths),
        imu_mountings=_quaternion_map(e.imu_mountings),
        imu_heading_offsets=_floats_map(e.imu_heading_offsets),
        **({"imu_clock_offsets": _floats_map(e.imu_clock_offsets)} if e.imu_clock_offsets else {}),
        **({"imu_clock_sigmas": _floats_map(e.imu_clock_sigmas)} if e.imu_clock_sigmas else {}),
        **({"headset_clock_offsets": _floats(e.headset_clock_offset_s)} if e.headset_clock_offset_s is not None else {}),
    )
    keypoints = {"positions": _json_rows(e.keypoints, _vectors_json)}
    if e.keypoint_sigma is not None:
        keypoints["sigma"] = _json_rows(e.keypoint_sigma)
    streams = [
        calibration,
        _frame_stream(_ESTIMATE_CONFIGURATION, _CONFIGURATION, e.stamps_ns, q=_json_rows(e.q)),
        _frame_stream(_ESTIMATE_KEYPOINTS, _KEYPOINT_POSITIONS, e.stamps_ns, **keypoints),
    ]
    if e.dynamics is not None:
        d = e.dynamics
        streams.append(_frame_stream(
            _ESTIMATE_DYNAMICS, _DYNAMICS, e.stamps_ns,
            contact_points=_json_rows(d.contact_points, _vectors_json), contact_forces=_json_rows(d.contact_forces, _vectors_json),
            com=_json_rows(d.com, _vectors_json), root_wrench=_json_rows(d.root_wrench), joint_torques=_json_rows(d.joint_torques),
        ))  # fmt: skip
    return streams


def _truth_streams(t: Truth, t0: int) -> list[_Stream]:
    stamps = t.stamps_ns
    calibration = {
        "segment_names": list(t.segment_names),
        "imu_mountings": _quaternion_map(t.imu_mountings),
        "imu_heading_offsets": _floats_map(t.imu_heading_offsets),
        "imu_world_alignment": _quaternion_map(t.imu_world_alignment),
    }
    if t.bone_lengths is not None:
        calibration["bone_lengths"] = _floats(t.bone_lengths)
    if t.imu_clock_offsets:
        calibration["imu_clock_offsets"] = _floats_map(t.imu_clock_offsets)
    if t.headset_clock_offset_s is not None:
        calibration["headset_clock_offset"] = float(t.headset_clock_offset_s)
    streams = [
        _one_off(_TRUTH_CALIBRATION, _TRUTH_CALIBRATION_SCHEMA, t0, **calibration),
        _frame_stream(_TRUTH_KEYPOINTS, _KEYPOINT_POSITIONS, stamps, positions=_json_rows(t.keypoints, _vectors_json)),
    ]
    if t.q_world_segment is not None:
        orientations = _json_rows(t.q_world_segment, _quaternions_json)
        streams.append(_frame_stream(_TRUTH_SEGMENTS, _SEGMENT_ORIENTATIONS, stamps, orientations=orientations))
    for cam, vis in t.visibility.items():
        topic = _TRUTH_VISIBILITY.format(cam)
        streams.append(_frame_stream(topic, _KEYPOINT_VISIBILITY, stamps, visibility=_json_rows(vis, _to_list)))
    for cam, out in t.outliers.items():
        topic = _TRUTH_OUTLIERS.format(cam)
        streams.append(_frame_stream(topic, _KEYPOINT_OUTLIERS, stamps, outlier=_json_rows(out, _to_list)))
    if t.contacts is not None:
        contacts = np.asarray(t.contacts)
        left, right = _json_rows(contacts[:, 0], _to_list), _json_rows(contacts[:, 1], _to_list)
        streams.append(_frame_stream(_TRUTH_CONTACTS, _FOOT_CONTACTS, stamps, left=left, right=right))
    if t.p_world_head is not None:
        streams.append(_pose_stream(_TRUTH_HEAD, stamps, t.p_world_head, t.q_world_head))
    return streams


def _first_stamp(rec: Recording) -> int:
    """Smallest stamp of the recording [ns] (0 if it has none): the stamp of one-off messages."""
    streams = (*rec.keypoints.values(), *rec.imus.values(), rec.headset, rec.truth, rec.estimate)
    firsts = [int(np.min(s.stamps_ns)) for s in streams if s is not None and len(s.stamps_ns)]
    return min(firsts, default=0)


def _encode_recording(rec: Recording) -> list[_Stream]:
    t0 = _first_stamp(rec)
    streams = [_rig_stream(rec.rig, t0), _scene_stream(rec.scene, t0), _tf_stream(rec.rig, rec.headset, t0)]
    if rec.headset is not None:
        h = rec.headset
        streams.append(_pose_stream(_HEADSET, h.stamps_ns, h.p_world_head, h.q_world_head))
    streams += [_camera_stream(s, rec.rig.keypoint_names) for s in rec.keypoints.values()]
    streams += [_imu_stream(s) for s in rec.imus.values()]
    if rec.estimate is not None:
        streams += _estimate_streams(rec.estimate, t0)
    if rec.truth is not None:
        streams += _truth_streams(rec.truth, t0)
    return streams


_ENCODER = json.JSONEncoder(allow_nan=False, separators=(",", ":"), check_circular=False)


def _serialise(stream: _Stream) -> Iterator[bytes]:
    """The stream's messages as JSON bytes, one at a time."""
    for i, message in enumerate(stream.messages()):
        try:
            yield _ENCODER.encode(message).encode()
        except ValueError as exc:  # a value the checks let through, e.g. an inf where NaN is allowed
            raise _Where(stream.topic, stream.stamps_ns).fail(i, f"is not JSON-compliant: {exc}") from exc


def _write_mcap(f: IO[bytes], streams: list[_Stream], rec: Recording) -> None:
    """All streams, merged in stamp order (one-off messages and /tf statics first at equal stamps),
    then the recording's foreign channels and metadata as they were read."""
    writer = Writer(f, compression=CompressionType.ZSTD, enable_crcs=True, enable_data_crcs=True)
    writer.start(profile="", library=f"egograph {__version__}")
    schema_ids: dict[tuple[str, str, bytes], int] = {}

    def schema_id(name: str, encoding: str, data: bytes) -> int:
        if not encoding:
            return 0  # MCAP: no schema
        if (name, encoding, data) not in schema_ids:
            schema_ids[name, encoding, data] = writer.register_schema(name, encoding, data)
        return schema_ids[name, encoding, data]

    queues = []
    for stream in streams:
        data = json.dumps(SCHEMAS[stream.schema], separators=(",", ":")).encode()
        channel = writer.register_channel(stream.topic, "json", schema_id(stream.schema, "jsonschema", data))
        stamps = np.asarray(stream.stamps_ns).tolist()
        queues.append(zip(stamps, stamps, count(), repeat(channel), _serialise(stream), strict=False))
    ours = {stream.topic for stream in streams}
    for fc in rec.foreign_channels:
        if fc.topic in ours:
            raise RecordingError(f"{fc.topic}: a foreign channel has the topic of a channel egograph writes")
        if not len(fc.log_times_ns) == len(fc.publish_times_ns) == len(fc.sequences) == len(fc.data):
            raise RecordingError(f"{fc.topic}: a foreign channel's times, sequences and data differ in length")
        sid = schema_id(fc.schema_name, fc.schema_encoding, fc.schema_data)
        channel = writer.register_channel(fc.topic, fc.message_encoding, sid, dict(fc.metadata))
        queues.append(zip(fc.log_times_ns, fc.publish_times_ns, fc.sequences, repeat(channel), fc.data))
    for log_time, publish_time, sequence, channel, data in heapq.merge(*queues, key=itemgetter(0)):
        writer.add_message(channel, log_time=log_time, data=data, publish_time=publish_time, sequence=sequence)
    writer.add_metadata(_META, dict(rec.meta))
    for name, values in rec.foreign_metadata.items():
        writer.add_metadata(name, dict(values))
    writer.finish()


def write_recording(path: str | os.PathLike[str], recording: Recording) -> None:
    """Write ``recording`` (with its truth and estimate, where set) to an MCAP file.

    The recording is checked first (as :func:`read_recording` checks a file)
    and the file at ``path`` is replaced atomically: it either keeps its old
    content or has the complete new one; no partial file is left behind.

    Raises:
        RecordingError: the recording is invalid (NaN or non-unit quaternions,
            stamps out of order, shapes, names that do not match the rig, ...).
    """
    path = Path(path)
    _validate_recording(recording)
    streams = _encode_recording(recording)
    with atomic_output(path) as f:
        _write_mcap(f, streams, recording)
    messages = sum(len(s.stamps_ns) for s in streams)
    log.info("wrote %s: %d channels, %d messages, %.1f MB", path, len(streams), messages, path.stat().st_size / 1e6)


# --------------------------------------------------------------------------
# reading: MCAP records -> JSON objects per channel
# --------------------------------------------------------------------------


@dataclass
class _RawChannel:
    topic: str
    message_encoding: str
    schema: Schema | None
    metadata: dict[str, str]
    log_times: list[int] = field(default_factory=list)
    publish_times: list[int] = field(default_factory=list)
    sequences: list[int] = field(default_factory=list)
    data: list[bytes] = field(default_factory=list)

    def foreign(self) -> ForeignChannel:
        """This channel, untouched, for a recording to carry."""
        s = self.schema
        return ForeignChannel(
            topic=self.topic,
            message_encoding=self.message_encoding,
            schema_name="" if s is None else s.name,
            schema_encoding="" if s is None else s.encoding,
            schema_data=b"" if s is None else bytes(s.data),
            metadata=dict(self.metadata),
            log_times_ns=tuple(self.log_times),
            publish_times_ns=tuple(self.publish_times),
            sequences=tuple(self.sequences),
            data=tuple(self.data),
        )


def _parse_records(
    f: IO[bytes], size: int, skip: tuple[str, ...]
) -> tuple[dict[str, _RawChannel], dict[str, dict[str, str]]]:
    """Every channel's messages (file order; none kept for topics starting with ``skip``) and the
    metadata; raises on any damage."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, _RawChannel] = {}
    metadata: dict[str, dict[str, str]] = {}
    footer = data_end = None
    reader = StreamReader(f, validate_crcs=True, record_size_limit=size)
    for record in reader.records:
        if isinstance(record, Message):
            if record.channel_id not in channels:
                raise ValueError(f"message on channel id {record.channel_id} before its channel record")
            channel = channels[record.channel_id]
            if not channel.topic.startswith(skip):
                channel.log_times.append(record.log_time)
                channel.publish_times.append(record.publish_time)
                channel.sequences.append(record.sequence)
                channel.data.append(record.data)
        elif isinstance(record, Channel) and record.id not in channels:
            if record.schema_id and record.schema_id not in schemas:
                raise ValueError(f"channel {record.topic} refers to unknown schema id {record.schema_id}")
            channels[record.id] = _RawChannel(
                record.topic, record.message_encoding, schemas.get(record.schema_id), dict(record.metadata)
            )
        elif isinstance(record, Schema):
            schemas.setdefault(record.id, record)
        elif isinstance(record, Metadata):
            metadata[record.name] = dict(record.metadata)
        elif isinstance(record, DataEnd):
            data_end = record
        elif isinstance(record, Footer):
            footer = record
    if data_end is None:  # the stream reader checks the data section's CRC there, and skips unknown opcodes
        raise ValueError("no DataEnd record")
    _check_summary_crc(f, size, footer)
    by_topic: dict[str, _RawChannel] = {}
    for channel in channels.values():
        if channel.topic in by_topic:
            raise ValueError(f"two channels have topic {channel.topic}")
        by_topic[channel.topic] = channel
    return by_topic, metadata


def _check_summary_crc(f: IO[bytes], size: int, footer: Footer | None) -> None:
    """The summary section's CRC (mcap's stream reader checks the data section and chunks only)."""
    if footer is None:
        raise ValueError("no footer")
    if footer.summary_start == 0 or footer.summary_crc == 0:
        return
    end = size - len(_MAGIC) - 4  # the CRC covers the summary and the footer up to the CRC itself
    if not 0 < footer.summary_start <= end:
        raise ValueError(f"summary start {footer.summary_start} outside the file")
    f.seek(footer.summary_start)
    if zlib.crc32(f.read(end - footer.summary_start)) != footer.summary_crc:
        raise ValueError("summary section CRC mismatch")


def _read_file(path: Path, skip: tuple[str, ...]) -> tuple[dict[str, _RawChannel], dict[str, dict[str, str]]]:
    with open(path, "rb") as f:
        if f.read(len(_MAGIC)) != _MAGIC:
            raise RecordingError(f"{path}: not an MCAP file (it does not start with the MCAP magic bytes)")
        f.seek(0)
        try:
            return _parse_records(f, os.fstat(f.fileno()).st_size, skip)
        except Exception as exc:  # mcap raises many types on damaged input (its own, struct, zstd, unicode, ...)
            raise RecordingError(f"{path}: truncated or corrupt MCAP file ({type(exc).__name__}: {exc})") from exc


def _reject_constant(name: str) -> None:
    raise ValueError(f"{name} is not JSON")


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    obj = dict(pairs)
    if len(obj) != len(pairs):
        keys = [k for k, _ in pairs]
        raise ValueError(f"duplicate keys in an object: {sorted({k for k in keys if keys.count(k) > 1})}")
    return obj


_DECODER = json.JSONDecoder(parse_constant=_reject_constant)
"""Strict JSON: NaN and Infinity tokens are refused (they are not JSON)."""
_ONE_OFF_DECODER = json.JSONDecoder(parse_constant=_reject_constant, object_pairs_hook=_unique_keys)
"""Stricter still for one-off messages, whose name-keyed maps would silently keep the last duplicate."""


def _parse_json(where: _Where, data: list[bytes], decoder: json.JSONDecoder = _DECODER) -> _Messages:
    decode = decoder.decode
    try:
        messages = [decode(d.decode()) for d in data]
    except ValueError:  # JSONDecodeError and UnicodeDecodeError: find the message
        for i, d in enumerate(data):
            try:
                decode(d.decode())
            except ValueError as exc:
                raise where.fail(i, f"is not valid JSON: {exc}", "invalid JSON") from exc
        raise
    for i, m in enumerate(messages):
        if type(m) is not dict:
            raise where.fail(i, f"is not a JSON object: {m!r:.60}", "invalid JSON")
    return messages


def _check_schema(topic: str, raw: _RawChannel, expected: str) -> None:
    """The channel has the expected schema, JSON encoding, and (egograph schemas) a supported version."""
    s = raw.schema
    if raw.message_encoding != "json":
        raise RecordingError(f"{topic}: message encoding {raw.message_encoding!r}, expected 'json'")
    if s is None or s.encoding != "jsonschema" or s.name != expected:
        got = "none" if s is None else f"{s.name!r} ({s.encoding})"
        raise RecordingError(f"{topic}: schema {got}, expected {expected!r} (jsonschema)")
    if not expected.startswith("egograph."):
        return
    try:
        schema_id = json.loads(s.data).get("$id")
    except (ValueError, AttributeError):
        schema_id = None
    match = _ID_RE.fullmatch(schema_id) if isinstance(schema_id, str) else None
    if match is None or match.group(2) != expected:
        raise RecordingError(f"{topic}: schema {expected} has no egograph version in its $id (got {schema_id!r})")
    _check_version(f"{topic}: schema {expected}", int(match.group(1)))


def _check_version(where: str, version: int) -> None:
    if version > SCHEMA_VERSION:
        raise RecordingError(
            f"{where}: schema version {version} is newer than this egograph supports ({SCHEMA_VERSION}); "
            "update egograph"
        )
    if version < 1:
        raise RecordingError(f"{where}: invalid schema version {version}")


# -- JSON values -> arrays, naming the message at fault ----------------------


@dataclass(frozen=True)
class _Kind:
    """What a JSON leaf must be: numpy dtype kinds taken as they are, else a per-element test."""

    what: str
    dtype: type
    kinds: str
    element: Callable[[Any], bool]


_FLOAT = _Kind("a number or null", np.float64, _FLOAT_KINDS, lambda x: x is None or type(x) in (int, float))
_INT = _Kind("an integer", np.int64, _INT_KINDS, lambda x: type(x) is int)
_BOOL = _Kind("true or false", np.bool_, _BOOL_KINDS, lambda x: type(x) is bool)


def _shape_of(value: Any) -> Any:
    try:
        return np.shape(value)
    except ValueError:
        return "ragged"


def _array(where: _Where, name: str, values: list[Any], shape: tuple[int, ...], kind: _Kind) -> np.ndarray:
    """JSON values of N messages -> (N, *shape) array of ``kind``; null -> NaN for floats."""
    expected = (len(values), *shape)
    if not values:
        return np.zeros(expected, kind.dtype)
    try:
        a = np.array(values)
    except ValueError:  # ragged
        a = None
    if a is None or a.shape != expected:
        for i, v in enumerate(values):
            if _shape_of(v) != shape:
                raise where.fail(i, f"{name} has shape {_shape_of(v)}, expected {shape}")
        raise RecordingError(f"{where.topic}: {name} is malformed")
    if a.dtype.kind not in kind.kinds:
        a = np.array(values, dtype=object)
        ok = np.frompyfunc(kind.element, 1, 1)(a).astype(bool)
        _require(where, name, ~ok, f"must be {kind.what}", a, reason="malformed")
    try:
        return a.astype(kind.dtype)
    except (OverflowError, ValueError, TypeError) as exc:
        raise RecordingError(f"{where.topic}: {name}: {exc}") from exc


def _column(where: _Where, objects: list[Any], key: str, at: str = "") -> list[Any]:
    """``object[key]`` of every message's object."""
    try:
        return [o[key] for o in objects]
    except (KeyError, TypeError, IndexError):
        i = next(i for i, o in enumerate(objects) if not isinstance(o, dict) or key not in o)
        raise where.fail(i, f"missing field {at + '.' if at else ''}{key}") from None


def _optional_column(where: _Where, objects: _Messages, key: str) -> list[Any] | None:
    """Like :func:`_column` for a field that all messages have, or none."""
    if not any(key in o for o in objects):
        return None
    return _column(where, objects, key)


def _objects(
    where: _Where, name: str, values: list[Any], keys: Iterable[str], shape: tuple[int, ...] = (), kind: _Kind = _FLOAT
) -> np.ndarray:
    """Named-field objects (``shape`` () or (S,) per message) -> (N, *shape, len(keys)) of ``kind``."""
    keys = tuple(keys)
    get = itemgetter(*keys)
    rows: Callable[[Any], Any] = get if not shape else (lambda row: [get(o) for o in row])
    try:
        data = [rows(v) for v in values]
    except (KeyError, TypeError, IndexError):
        for i, v in enumerate(values):
            try:
                rows(v)
            except (KeyError, TypeError, IndexError):
                many = "a list of objects" if shape else "an object"
                raise where.fail(i, f"{name} must be {many} with fields {', '.join(keys)}") from None
        raise
    return _array(where, name, data, (*shape, len(keys)), kind)


def _field(where: _Where, messages: _Messages, key: str, shape: tuple[int, ...], kind: _Kind) -> np.ndarray:
    return _array(where, key, _column(where, messages, key), shape, kind)


def _object_field(
    where: _Where,
    messages: _Messages,
    key: str,
    keys: Iterable[str],
    shape: tuple[int, ...] = (),
    kind: _Kind = _FLOAT,
) -> np.ndarray:
    return _objects(where, key, _column(where, messages, key), keys, shape, kind)


def _get(where: _Where, obj: Any, key: str, types: type | tuple[type, ...], at: str = "") -> Any:
    """``obj[key]`` of a one-off message, of ``types`` (bool is no int here)."""
    path = f"{at}.{key}" if at else key
    if not isinstance(obj, dict) or key not in obj:
        raise where.fail(0, f"missing field {path}")
    value = obj[key]
    types = types if isinstance(types, tuple) else (types,)
    if not isinstance(value, types) or (type(value) is bool and bool not in types):
        raise where.fail(0, f"field {path} must be {' or '.join(t.__name__ for t in types)}, got {value!r:.60}")
    return value


def _one_object(where: _Where, name: str, value: Any, keys: str) -> np.ndarray:
    return _objects(where, name, [value], keys)[0]


def _get_object(where: _Where, obj: Any, key: str, keys: str, at: str = "") -> np.ndarray:
    """``obj[key]``, an object with fields ``keys``, of a one-off message, as floats."""
    return _one_object(where, f"{at}.{key}" if at else key, _get(where, obj, key, dict, at), keys)


def _number_list(where: _Where, name: str, value: Any) -> np.ndarray:
    if not isinstance(value, list):
        raise where.fail(0, f"{name} must be a list of numbers, got {value!r:.60}")
    return _array(where, name, [value], (len(value),), _FLOAT)[0]


def _decode_map(
    where: _Where, doc: dict[str, Any], key: str, decode: Callable[[_Where, str, Any], np.ndarray]
) -> dict[str, np.ndarray]:
    return {name: decode(where, f"{key}[{name!r}]", v) for name, v in _get(where, doc, key, dict).items()}


def _quaternion_value(where: _Where, name: str, value: Any) -> np.ndarray:
    return _one_object(where, name, value, _WXYZ)


def _quaternion_value_or_track(where: _Where, name: str, value: Any) -> np.ndarray:
    """One (w, x, y, z) object -> (4,), or a list of them (one per frame) -> (N, 4)."""
    if isinstance(value, list):
        q = _objects(where, name, value, _WXYZ)
        _quaternions(where, name, q, q.shape, one_off=True)
        return lie.check_unit_quaternions(q, name)
    return _quaternion_value(where, name, value)


# -- channels -> dataclasses --------------------------------------------------


class _Contents:
    """The channels of one file, decoded on demand, with the topics that were used; channels
    under ``skip`` (prefixes) are not read.

    ``lenient``: :meth:`device` drops the messages of a device channel that
    fail (counted in ``dropped``, topic -> reason -> messages; ``kept``:
    topic -> (indices kept, messages in the file) where any were dropped)
    instead of refusing the file."""

    def __init__(self, path: Path, skip: tuple[str, ...], lenient: bool = False):
        self.path = path
        self.skip = skip
        self.lenient = lenient
        self._channels, metadata = _read_file(path, skip)
        self.meta = metadata.get(_META, {})
        self.foreign_metadata = {name: values for name, values in metadata.items() if name != _META}
        self._used: set[str] = set()
        self.keep_raw = False
        self.dropped: dict[str, dict[str, int]] = {}
        self.kept: dict[str, tuple[np.ndarray, int]] = {}

    def drop(self, topic: str, reason: str, n: int = 1) -> None:
        counts = self.dropped.setdefault(topic, {})
        counts[reason] = counts.get(reason, 0) + n

    def device(self, topic: str, schema: str, decode: Callable[[_Where, _Messages], Any]) -> Any:
        """``decode(where, messages)`` of a device channel: the checked stream.

        Strict: any bad message refuses the file. Lenient: a message that is
        not JSON, has a bad stamp, is out of order or a duplicate (the longest
        increasing run of stamps is kept), or fails ``decode`` on its own is
        dropped and counted.
        """
        if not self.lenient:
            return decode(*self.frames(topic, schema))
        raw = self._raw(topic, schema)
        log_times = np.array(raw.log_times, dtype=np.uint64)
        messages: list[Any] = []
        for i, data in enumerate(raw.data):
            try:
                messages.append(_parse_json(_Where(topic, log_times[i : i + 1]), [data])[0])
            except RecordingError as exc:
                messages.append(None)
                self.drop(topic, exc.reason)
        if not self.keep_raw:
            raw.data = []
        idx = np.array([i for i, m in enumerate(messages) if m is not None], dtype=int)

        def messages_at(j: np.ndarray) -> _Messages:
            return [messages[i] for i in j]

        idx = self._passing(topic, idx, lambda j: _decode_stamps(_Where(topic, log_times[j]), messages_at(j)))
        stamps = _decode_stamps(_Where(topic, log_times[idx]), messages_at(idx))
        run = _increasing_run(stamps)
        if run.size < idx.size:
            dropped = np.setdiff1d(np.arange(idx.size), run)
            duplicate = np.isin(stamps[dropped], stamps[run])
            self.drop(topic, "duplicate", int(duplicate.sum()))
            self.drop(topic, "out of order", int((~duplicate).sum()))
            self.dropped[topic] = {k: v for k, v in self.dropped[topic].items() if v}
            idx, stamps = idx[run], stamps[run]
        order = {i: k for k, i in enumerate(idx)}
        idx = self._passing(
            topic, idx, lambda j: decode(_Where(topic, stamps[[order[i] for i in j]]), messages_at(j))
        )
        if idx.size < len(messages):
            self.kept[topic] = (idx, len(messages))
        return decode(_Where(topic, stamps[[order[i] for i in idx]]), messages_at(idx))

    def _passing(self, topic: str, idx: np.ndarray, check: Callable[[np.ndarray], Any]) -> np.ndarray:
        """The entries j of ``idx`` for which ``check([j])`` passes (all at once when all pass)."""
        try:
            check(idx)
            return idx
        except RecordingError:
            pass
        good = []
        for j in idx:
            try:
                check(np.array([j]))
                good.append(j)
            except RecordingError as exc:
                self.drop(topic, exc.reason)
        return np.array(good, dtype=int)

    def release(self, prefix: str) -> None:
        """Give the channels under ``prefix`` up as foreign (carried untouched, not decoded)."""
        self._used = {t for t in self._used if not t.startswith(prefix)}

    def foreign(self) -> tuple[ForeignChannel, ...]:
        """The channels that were read but not decoded, untouched."""
        return tuple(self._channels[t].foreign() for t in self.unused())

    def has(self, topic: str) -> bool:
        return topic in self._channels

    def names_on(self, template: str, allowed: list[str], what: str) -> list[str]:
        """Names ``x`` with a channel ``template.format(x)``, in ``allowed`` (rig) order."""
        prefix, suffix = template.split("{}")
        found = [
            t[len(prefix) : len(t) - len(suffix)]
            for t in self._channels
            if t.startswith(prefix) and t.endswith(suffix) and len(t) > len(prefix) + len(suffix)
        ]
        for name in found:
            _member(template.format(name), what, name, allowed)
        return [n for n in allowed if n in found]

    def _raw(self, topic: str, schema: str) -> _RawChannel:
        if topic not in self._channels:
            raise RecordingError(f"{self.path}: missing channel {topic}")
        self._used.add(topic)
        raw = self._channels[topic]
        _check_schema(topic, raw, schema)
        return raw

    def frames(
        self, topic: str, schema: str, like: _Where | None = None, *, decoder: json.JSONDecoder = _DECODER
    ) -> tuple[_Where, _Messages]:
        """A channel's messages and its _Where (stamps checked, and equal to ``like``'s if given)."""
        raw = self._raw(topic, schema)
        by_log_time = _Where(topic, np.array(raw.log_times, dtype=np.uint64))  # until stamps are decoded
        messages = _parse_json(by_log_time, raw.data, decoder)
        if not self.keep_raw:
            raw.data = []  # decoded once; let the bytes go
        where = _stamps(topic, _decode_stamps(by_log_time, messages))
        if like is not None and not np.array_equal(where.stamps_ns, like.stamps_ns):
            n, m = len(where.stamps_ns), len(like.stamps_ns)
            differ = np.flatnonzero(where.stamps_ns[: min(n, m)] != like.stamps_ns[: min(n, m)])
            i = int(differ[0]) if differ.size else min(n, m)
            raise where.fail(i, f"stamps differ from {like.topic}'s from here on ({n} vs {m} messages)")
        return where, messages

    def single(self, topic: str, schema: str) -> tuple[_Where, dict[str, Any]] | None:
        """The one message of a one-off channel, its schema_version checked; None if there is no such channel."""
        if topic not in self._channels:
            return None
        where, messages = self.frames(topic, schema, decoder=_ONE_OFF_DECODER)
        if len(messages) != 1:
            raise RecordingError(f"{topic}: expected exactly one message, found {len(messages)}")
        _check_version(f"{topic} message 0", _get(where, messages[0], "schema_version", int))
        return where, messages[0]

    def section(self, prefix: str, topic: str, schema: str, decode: Callable[[_Where, dict[str, Any]], Any]) -> Any:
        """``decode(where, message)`` of the one-off ``topic`` that anchors the channels under
        ``prefix``; None if the file has none of them."""
        found = self.single(topic, schema)
        if found is None:
            if any(t.startswith(prefix) for t in self._channels):
                raise RecordingError(f"{self.path}: {prefix}... channels without {topic}")
            return None
        return decode(*found)

    def unused(self) -> list[str]:
        return [t for t in self._channels if t not in self._used and not t.startswith(self.skip)]


def _increasing_run(stamps: np.ndarray) -> np.ndarray:
    """Indices of the longest strictly increasing subsequence of ``stamps`` (the earliest such):
    the fewest messages to drop so that a channel's stamps increase (a stamp glitch
    forwards or backwards costs one message, not the rest of the channel); one of
    them where several are as long."""
    n = len(stamps)
    if n < 2 or np.all(np.diff(stamps) > 0):
        return np.arange(n)
    tails: list[int] = []  # tails[k]: stamp ending the best run of length k + 1
    tail_at: list[int] = []  # its index
    previous = np.full(n, -1)
    for i, s in enumerate(stamps.tolist()):
        k = bisect.bisect_left(tails, s)
        if k == len(tails):
            tails.append(s)
            tail_at.append(i)
        elif s < tails[k]:
            tails[k], tail_at[k] = s, i
        else:
            continue
        previous[i] = tail_at[k - 1] if k > 0 else -1
    run, i = [], tail_at[-1]
    while i >= 0:
        run.append(i)
        i = previous[i]
    return np.array(run[::-1], dtype=int)


def _decode_stamps(where: _Where, messages: _Messages) -> np.ndarray:
    """(N,) int64 stamps [ns] from the messages' ``timestamp`` objects."""
    sn = _object_field(where, messages, "timestamp", ("sec", "nsec"), kind=_INT)
    _require(where, "timestamp.sec", (sn[:, 0] < 0) | (sn[:, 0] > _MAX_SEC), "is out of range", sn[:, 0])
    _require(where, "timestamp.nsec", (sn[:, 1] < 0) | (sn[:, 1] >= _NS_PER_S), "is not in [0, 1e9)", sn[:, 1])
    return sn[:, 0] * _NS_PER_S + sn[:, 1]


def _decode_rig(c: _Contents) -> Rig:
    found = c.single(_RIG, _RIG_CALIBRATION)
    if found is None:
        raise RecordingError(f"{c.path}: missing channel {_RIG}; it is not an egograph recording")
    where, doc = found
    cameras = tuple(
        _decode_fisheye(where, f"cameras[{i}]", cam) for i, cam in enumerate(_get(where, doc, "cameras", list))
    )
    imus = tuple(
        ImuPlacement(
            name=_get(where, imu, "name", str, f"imus[{i}]"),
            segment=_get(where, imu, "segment", str, f"imus[{i}]"),
            along=float(_get(where, imu, "along", (int, float), f"imus[{i}]")),
        )
        for i, imu in enumerate(_get(where, doc, "imus", list))
    )
    return Rig(cameras=cameras, imus=imus, keypoint_names=tuple(_get(where, doc, "keypoint_names", list)))


def _decode_fisheye(where: _Where, at: str, cam: Any) -> FisheyeCamera:
    pose = _get(where, cam, "T_head_cam", dict, at)
    q = _get_object(where, pose, "orientation", _WXYZ, f"{at}.T_head_cam")
    _quaternions(where, f"{at}.T_head_cam.orientation", q, (4,), one_off=True)
    p = _get_object(where, pose, "position", _XYZ, f"{at}.T_head_cam")
    return FisheyeCamera(
        name=_get(where, cam, "name", str, at),
        width=_get(where, cam, "width", int, at),
        height=_get(where, cam, "height", int, at),
        K=_array(where, f"{at}.K", [_get(where, cam, "K", list, at)], (9,), _FLOAT)[0].reshape(3, 3),
        D=_array(where, f"{at}.D", [_get(where, cam, "D", list, at)], (4,), _FLOAT)[0],
        T_head_cam=lie.make_pose(lie.quat_to_matrix(q), p),
    )


def _decode_scene(c: _Contents) -> Scene:
    found = c.single(_SCENE, _SCENE_SCHEMA)
    if found is None:
        log.debug("%s: no %s channel, using the default scene", c.path, _SCENE)
        return Scene()
    where, doc = found
    ground = _get(where, doc, "ground", dict)
    boxes = tuple(
        Box(
            center=_get_object(where, box, "center", _XYZ, f"boxes[{i}]"),
            half_extents=_get_object(where, box, "half_extents", _XYZ, f"boxes[{i}]"),
        )
        for i, box in enumerate(_get(where, doc, "boxes", list))
    )
    try:
        return Scene(
            ground_normal=_get_object(where, ground, "normal", _XYZ, "ground"),
            ground_offset=float(_get(where, ground, "offset", (int, float), "ground")),
            boxes=boxes,
        )
    except ValueError as exc:
        raise where.fail(0, str(exc)) from None


def _decode_poses(where: _Where, messages: _Messages) -> tuple[np.ndarray, np.ndarray]:
    """PoseInFrame messages in the world frame -> (N, 3) positions [m], (N, 4) (w, x, y, z)."""
    frame_ids = _column(where, messages, "frame_id")
    other_frame = np.array([f != _WORLD for f in frame_ids], dtype=bool)
    _require(where, "frame_id", other_frame, f"must be {_WORLD!r}", frame_ids, reason="malformed")
    poses = _column(where, messages, "pose")
    p = _objects(where, "pose.position", _column(where, poses, "position", "pose"), _XYZ)
    q = _objects(where, "pose.orientation", _column(where, poses, "orientation", "pose"), _WXYZ)
    return p, q


MAX_HEAD_DISTANCE_M = 1000.0
"""Default bound [m] on a headset position's distance from the recording's
median head position: farther is no human walk (a 10-minute walk stays within
about 500 m of its median) but a tracker's glitch (1e30 m seen)."""


def _decode_headset(c: _Contents, max_distance_m: float) -> HeadsetStream | None:
    if not c.has(_HEADSET):
        return None

    def decode(where: _Where, messages: _Messages) -> HeadsetStream:
        p, q = _decode_poses(where, messages)
        _validate_poses(_HEADSET, where.stamps_ns, p, q, "head")
        return HeadsetStream(stamps_ns=where.stamps_ns, p_world_head=p, q_world_head=q)

    headset = c.device(_HEADSET, _POSE_IN_FRAME, decode)
    return _plausible_headset(c, headset, max_distance_m)


def _plausible_headset(c: _Contents, h: HeadsetStream, max_distance_m: float) -> HeadsetStream:
    """``h`` with every position within ``max_distance_m`` of its median
    position (strict: RecordingError at the first that is not; lenient: those
    are dropped as "implausible")."""
    if not len(h.stamps_ns):
        return h
    distance = np.linalg.norm(h.p_world_head - np.median(h.p_world_head, axis=0), axis=1)
    far = ~(distance <= max_distance_m)  # an overflow to inf is far too
    if not far.any():
        return h
    if not c.lenient:
        where = _Where(_HEADSET, h.stamps_ns)
        what = f"is farther than {max_distance_m:g} m from the recording's median head position [m]"
        _require(where, "distance of pose.position", far, what, distance, reason="implausible")
    c.drop(_HEADSET, "implausible", int(far.sum()))
    idx, n = c.kept.get(_HEADSET, (np.arange(len(far)), len(far)))
    c.kept[_HEADSET] = (idx[~far], n)
    return HeadsetStream(stamps_ns=h.stamps_ns[~far], p_world_head=h.p_world_head[~far], q_world_head=h.q_world_head[~far])


def _decode_camera(c: _Contents, camera: str, rig: Rig) -> KeypointStream:
    names = list(rig.keypoint_names)
    k = (len(names),)

    def decode(where: _Where, messages: _Messages) -> KeypointStream:
        for i, got in enumerate(_column(where, messages, "names")):
            if got != names:
                raise where.fail(i, f"keypoint names {got!r:.200} do not match the rig's keypoint_names {names}")
        u, v = _field(where, messages, "u", k, _FLOAT), _field(where, messages, "v", k, _FLOAT)
        stream = KeypointStream(
            camera=camera,
            stamps_ns=where.stamps_ns,
            pixels=np.stack([u, v], axis=-1),
            depth=_field(where, messages, "depth", k, _FLOAT),
            confidence=_field(where, messages, "confidence", k, _FLOAT),
            visible=_field(where, messages, "visible", k, _BOOL),
        )
        _validate_keypoints(camera, stream, rig)
        return stream

    return c.device(_CAMERA.format(camera), _CAMERA_KEYPOINTS, decode)


def _decode_imu(c: _Contents, name: str, rig: Rig) -> ImuStream:
    def decode(where: _Where, messages: _Messages) -> ImuStream:
        stream = ImuStream(
            name=name,
            stamps_ns=where.stamps_ns,
            q_world_sensor=_object_field(where, messages, "orientation", _WXYZ),
            specific_force=_object_field(where, messages, "specific_force", _XYZ),
            angular_velocity=_object_field(where, messages, "angular_velocity", _XYZ),
        )
        _validate_imu(name, stream, rig)
        return stream

    return c.device(_IMU.format(name), _IMU_SAMPLE, decode)


def _decode_estimate(c: _Contents, rig: Rig, calibration: _Where, doc: dict[str, Any]) -> Estimate:
    where, messages = c.frames(_ESTIMATE_CONFIGURATION, _CONFIGURATION)
    at_keypoints, keypoint_messages = c.frames(_ESTIMATE_KEYPOINTS, _KEYPOINT_POSITIONS, like=where)
    k = len(rig.keypoint_names)
    sigma = _optional_column(at_keypoints, keypoint_messages, "sigma")
    dynamics = _decode_dynamics(*c.frames(_ESTIMATE_DYNAMICS, _DYNAMICS, like=where)) if c.has(_ESTIMATE_DYNAMICS) else None
    return Estimate(
        method=_get(calibration, doc, "method", str),
        stamps_ns=where.stamps_ns,
        q=_field(where, messages, "q", (NQ,), _FLOAT),
        keypoints=_object_field(at_keypoints, keypoint_messages, "positions", _XYZ, (k,)),
        bone_lengths=_number_list(calibration, "bone_lengths", _get(calibration, doc, "bone_lengths", list)),
        imu_mountings=_decode_map(calibration, doc, "imu_mountings", _quaternion_value_or_track),
        imu_heading_offsets=_decode_map(calibration, doc, "imu_heading_offsets", _number_list),
        keypoint_sigma=None if sigma is None else _array(at_keypoints, "sigma", sigma, (k,), _FLOAT),
        imu_clock_offsets=_decode_map(calibration, doc, "imu_clock_offsets", _number_list) if "imu_clock_offsets" in doc else {},
        imu_clock_sigmas=_decode_map(calibration, doc, "imu_clock_sigmas", _number_list) if "imu_clock_sigmas" in doc else {},
        dynamics=dynamics,
        headset_clock_offset_s=(
            _number_list(calibration, "headset_clock_offsets", _get(calibration, doc, "headset_clock_offsets", list))
            if "headset_clock_offsets" in doc else None
        ),
    )


def _decode_dynamics(where: _Where, messages: _Messages) -> Dynamics | None:
    """The dynamics of the messages; None without any (no frame to carry them)."""
    if not messages:
        return None
    points = _column(where, messages, "contact_points")
    p = len(points[0]) if points and isinstance(points[0], list) else 0
    return Dynamics(
        contact_points=_objects(where, "contact_points", points, _XYZ, (p,)),
        contact_forces=_object_field(where, messages, "contact_forces", _XYZ, (p,)),
        com=_object_field(where, messages, "com", _XYZ),
        root_wrench=_field(where, messages, "root_wrench", (6,), _FLOAT),
        joint_torques=_field(where, messages, "joint_torques", (3 * NUM_BONES,), _FLOAT),
    )


def _decode_segment_orientations(where: _Where, messages: _Messages, n_segments: int) -> np.ndarray:
    return _object_field(where, messages, "orientations", _WXYZ, (n_segments,))


def _decode_visibility(where: _Where, messages: _Messages, n_keypoints: int) -> np.ndarray:
    return _visibility(where, _field(where, messages, "visibility", (n_keypoints,), _INT))


def _decode_outliers(where: _Where, messages: _Messages, n_keypoints: int) -> np.ndarray:
    return _field(where, messages, "outlier", (n_keypoints,), _BOOL)


def _decode_contacts(where: _Where, messages: _Messages) -> np.ndarray:
    return np.stack([_field(where, messages, "left", (), _BOOL), _field(where, messages, "right", (), _BOOL)], -1)


def _decode_truth(c: _Contents, rig: Rig, calibration: _Where, doc: dict[str, Any]) -> Truth:
    where, messages = c.frames(_TRUTH_KEYPOINTS, _KEYPOINT_POSITIONS)
    k = len(rig.keypoint_names)
    segment_names = tuple(_get(calibration, doc, "segment_names", list))
    bone_lengths = _get(calibration, doc, "bone_lengths", list) if "bone_lengths" in doc else None
    cameras = [cam.name for cam in rig.cameras]

    def optional(topic: str, schema: str, decode: Callable[[_Where, _Messages], Any]) -> Any:
        return decode(*c.frames(topic, schema, like=where)) if c.has(topic) else None

    def per_camera(template: str, schema: str, decode: Callable[[_Where, _Messages], Any]) -> dict[str, Any]:
        names = c.names_on(template, cameras, "camera")
        return {cam: decode(*c.frames(template.format(cam), schema, like=where)) for cam in names}

    orientations = partial(_decode_segment_orientations, n_segments=len(segment_names))
    head = optional(_TRUTH_HEAD, _POSE_IN_FRAME, _decode_poses)
    return Truth(
        stamps_ns=where.stamps_ns,
        keypoints=_object_field(where, messages, "positions", _XYZ, (k,)),
        segment_names=segment_names,
        q_world_segment=optional(_TRUTH_SEGMENTS, _SEGMENT_ORIENTATIONS, orientations),
        bone_lengths=None if bone_lengths is None else _number_list(calibration, "bone_lengths", bone_lengths),
        imu_mountings=_decode_map(calibration, doc, "imu_mountings", _quaternion_value),
        imu_heading_offsets=_decode_map(calibration, doc, "imu_heading_offsets", _number_list),
        visibility=per_camera(_TRUTH_VISIBILITY, _KEYPOINT_VISIBILITY, partial(_decode_visibility, n_keypoints=k)),
        outliers=per_camera(_TRUTH_OUTLIERS, _KEYPOINT_OUTLIERS, partial(_decode_outliers, n_keypoints=k)),
        contacts=optional(_TRUTH_CONTACTS, _FOOT_CONTACTS, _decode_contacts),
        p_world_head=None if head is None else head[0],
        q_world_head=None if head is None else head[1],
        imu_world_alignment=_decode_map(calibration, doc, "imu_world_alignment", _quaternion_value),
        imu_clock_offsets=_decode_map(calibration, doc, "imu_clock_offsets", _number_list) if "imu_clock_offsets" in doc else {},
        headset_clock_offset_s=(
            float(_get(calibration, doc, "headset_clock_offset", (int, float))) if "headset_clock_offset" in doc else None
        ),
    )


@dataclass(frozen=True)
class ReadReport:
    """What reading a recording left out.

    Attributes:
        dropped: topic -> reason -> messages dropped by the lenient reader
            (reasons as :class:`RecordingError` names them).
        truth_error: why the file's truth was not read (None: read, or
            there was none); its channels are then carried as foreign.
    """

    dropped: dict[str, dict[str, int]] = field(default_factory=dict)
    truth_error: str | None = None

    @property
    def messages_dropped(self) -> int:
        return sum(sum(reasons.values()) for reasons in self.dropped.values())

    def summary(self) -> str:
        """One line: per channel, the messages dropped by reason."""
        return "; ".join(
            f"{topic}: " + ", ".join(f"{n} {reason}" for reason, n in sorted(reasons.items()))
            for topic, reasons in sorted(self.dropped.items())
        )


def read_recording(path: str | os.PathLike[str], **options: Any) -> Recording:
    """Read an egograph MCAP recording, checked as :func:`write_recording` checks.

    Arrays have the shapes, dtypes, units and frames documented in
    :mod:`egograph.recording` (stamps int64 [ns], ``visible`` / ``outliers`` /
    ``contacts`` bool, ``visibility`` int8, the rest float64). ``/tf`` is
    skipped; channels that this schema version does not know and metadata
    records other than egograph's are returned as the recording's
    ``foreign_channels`` and ``foreign_metadata`` (with a warning), so that
    writing the recording again carries them over untouched.

    Options (keywords; :func:`read_recording_and_report` also returns what was left out):
        include_truth: read the ``/truth/...`` channels (else ``truth`` is None).
        include_estimate: read the ``/estimate/...`` channels (else ``estimate`` is None).
        lenient: drop the device channels' bad messages (invalid JSON, bad
            or repeated stamps, NaN, non-unit quaternions, values out of
            range, implausible headset poses) instead of refusing the file.
            A damaged truth is then not read either (as ``truth_errors="warn"``).
        truth_errors: "raise", or "warn": a truth that cannot be read is
            left out with a warning and its channels carried as foreign (for
            jobs that do not need it to run).
        max_head_distance_m: a headset position farther than this from the
            recording's median head position is refused (lenient: dropped).

    Raises:
        RecordingError: not an MCAP file, truncated or corrupt, newer schema
            version, or any invalid content; the message names the channel and
            the message.
        OSError: the file cannot be read.
    """
    return read_recording_and_report(path, **options)[0]


def read_recording_and_report(
    path: str | os.PathLike[str],
    *,
    include_truth: bool = True,
    include_estimate: bool = True,
    lenient: bool = False,
    truth_errors: str = "raise",
    max_head_distance_m: float = MAX_HEAD_DISTANCE_M,
) -> tuple[Recording, ReadReport]:
    """:func:`read_recording` (its options), and what it left out (:class:`ReadReport`)."""
    if truth_errors not in ("raise", "warn"):
        raise ValueError(f"truth_errors must be 'raise' or 'warn', got {truth_errors!r}")
    if not max_head_distance_m > 0:
        raise ValueError(f"max_head_distance_m must be positive, got {max_head_distance_m}")
    skip = (_TF, *(() if include_truth else ("/truth/",)), *(() if include_estimate else ("/estimate/",)))
    c = _Contents(Path(path), skip, lenient)
    rig = _decode_rig(c)
    cameras = c.names_on(_CAMERA, [cam.name for cam in rig.cameras], "camera")
    imus = c.names_on(_IMU, [imu.name for imu in rig.imus], "IMU")
    estimate = None
    if include_estimate:
        estimate = c.section(
            "/estimate/", _ESTIMATE_CALIBRATION, _ESTIMATE_CALIBRATION_SCHEMA, partial(_decode_estimate, c, rig)
        )
    recording = Recording(
        rig=rig,
        headset=_decode_headset(c, max_head_distance_m),
        keypoints={name: _decode_camera(c, name, rig) for name in cameras},
        imus={name: _decode_imu(c, name, rig) for name in imus},
        scene=_decode_scene(c),
        estimate=estimate,
        meta=c.meta,
    )
    _validate_recording(recording)
    truth_error = None
    if include_truth:
        try:
            truth = _read_truth(c, recording)
        except RecordingError as exc:
            if truth_errors == "raise" and not lenient:
                raise
            truth, truth_error = None, str(exc)
            c.release("/truth/")
            log.warning("%s: the truth is not read (%s); its channels are carried over as they are", c.path, exc)
        recording = dataclasses.replace(recording, truth=truth)
    recording = dataclasses.replace(recording, foreign_channels=c.foreign(), foreign_metadata=c.foreign_metadata)
    for fc in recording.foreign_channels:
        if not (truth_error is not None and fc.topic.startswith("/truth/")):
            log.warning("%s: channel %s is unknown to schema version %d: carried over, not read",
                        c.path, fc.topic, SCHEMA_VERSION)
    report = ReadReport(dropped=c.dropped, truth_error=truth_error)
    if report.dropped:
        log.warning("%s: dropped %d bad messages: %s", c.path, report.messages_dropped, report.summary())
    log.info(
        "read %s: %d cameras, %d IMUs, truth %s, estimate %s",
        c.path,
        len(recording.keypoints),
        len(recording.imus),
        recording.truth is not None,
        recording.estimate is not None,
    )
    return recording, report


def _read_truth(c: _Contents, rec: Recording) -> Truth | None:
    """The truth section, checked against the recording; its raw channels kept until it is."""
    c.keep_raw = True
    truth = c.section("/truth/", _TRUTH_CALIBRATION, _TRUTH_CALIBRATION_SCHEMA, partial(_decode_truth, c, rec.rig))
    c.keep_raw = False
    if truth is None:
        return None
    def kept(per_sample: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """One value per IMU sample: follow the samples the lenient reader kept."""
        out = dict(per_sample)
        for imu, a in out.items():
            idx, n = c.kept.get(_IMU.format(imu), (None, -1))
            if idx is not None and len(a) == n:
                out[imu] = a[idx]
        return out

    truth = dataclasses.replace(
        truth, imu_heading_offsets=kept(truth.imu_heading_offsets), imu_clock_offsets=kept(truth.imu_clock_offsets)
    )
    _validate_truth(truth, rec)
    for topic, raw in c._channels.items():
        if topic.startswith("/truth/"):
            raw.data = []
    return truth


def read_estimate(path: str | os.PathLike[str]) -> Estimate:
    """The estimate of a recording file; RecordingError if it has none."""
    estimate = read_recording(path, include_truth=False).estimate
    if estimate is None:
        raise RecordingError(f"{path}: no estimate (no {_ESTIMATE_CALIBRATION} channel)")
    return estimate
