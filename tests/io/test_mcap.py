"""egograph.io.mcap: exact round trips, Foxglove layout, and one test per error class."""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from mcap_edit import edit_at, rewrite

from egograph import lie
from egograph.body.model import NQ
from egograph.body.skeleton import NUM_BONES
from egograph.io.mcap import (
    SCHEMAS,
    RecordingError,
    _increasing_run,
    read_estimate,
    read_recording,
    read_recording_and_report,
    write_recording,
)
from egograph.recording import (
    SCHEMA_VERSION,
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

KEYPOINTS = ("head", "l_wrist", "r_wrist", "l_ankle", "r_ankle")
CAMERAS = ("left", "right")
IMUS = ("l_wrist", "r_shank")
T0_NS = 1_700_000_000_123_456_789
FRAME_NS = 33_333_333


# --------------------------------------------------------------------------
# a random but valid Recording
# --------------------------------------------------------------------------


def _quats(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    q = rng.normal(size=(*shape, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _camera(rng: np.random.Generator, name: str) -> FisheyeCamera:
    fx, fy = rng.uniform(270.0, 290.0, 2)
    K = np.array([[fx, 0.0, 320.0], [0.0, fy, 240.0], [0.0, 0.0, 1.0]])
    T = lie.make_pose(lie.quat_to_matrix(_quats(rng, ())), rng.normal(scale=0.05, size=3))
    return FisheyeCamera(name, 640, 480, K, rng.normal(scale=0.01, size=4), T)


def _keypoints(rng: np.random.Generator, camera: str, stamps: np.ndarray) -> KeypointStream:
    n, k = len(stamps), len(KEYPOINTS)
    missing = rng.random((n, k)) < 0.25
    pixels = rng.uniform(0, 640, (n, k, 2))
    pixels[missing] = np.nan
    depth = np.where(missing, np.nan, rng.uniform(0.2, 2.0, (n, k)))
    confidence = np.where(missing, 0.0, rng.random((n, k)))
    return KeypointStream(camera, stamps, pixels, depth, confidence, ~missing)


def _configuration(rng: np.random.Generator, n: int) -> np.ndarray:
    q = np.empty((n, NQ))
    q[:, :3] = rng.normal(size=(n, 3))
    q[:, 3:] = lie.quat_wxyz_to_xyzw(_quats(rng, (n, 1 + NUM_BONES))).reshape(n, NQ - 3)
    return q


def make_recording(seed: int = 0, n: int = 12) -> Recording:
    """2 cameras, 2 IMUs at twice the camera rate, headset, scene, truth and estimate, all fields set."""
    rng = np.random.default_rng(seed)
    k = len(KEYPOINTS)
    stamps = T0_NS + FRAME_NS * np.arange(n, dtype=np.int64)
    imu_stamps = T0_NS + FRAME_NS // 2 * np.arange(2 * n, dtype=np.int64)
    rig = Rig(
        cameras=tuple(_camera(rng, c) for c in CAMERAS),
        imus=(ImuPlacement("l_wrist", "l_forearm", 0.9), ImuPlacement("r_shank", "r_shank", 0.45)),
        keypoint_names=KEYPOINTS,
    )
    m = 2 * n
    imus = {
        name: ImuStream(name, imu_stamps, _quats(rng, (m,)), rng.normal(size=(m, 3)), rng.normal(size=(m, 3)))
        for name in IMUS
    }
    true_keypoints = rng.normal(size=(n, k, 3))
    true_keypoints[:1, 1] = np.nan
    truth = Truth(
        stamps_ns=stamps,
        keypoints=true_keypoints,
        segment_names=("pelvis", "l_forearm", "r_shank"),
        q_world_segment=_quats(rng, (n, 3)),
        bone_lengths=rng.uniform(0.05, 0.5, NUM_BONES),
        imu_mountings={name: _quats(rng, ()) for name in IMUS},
        imu_heading_offsets={name: rng.normal(size=2 * n) for name in IMUS},
        visibility={c: rng.integers(0, 3, (n, k)).astype(np.int8) for c in CAMERAS},
        outliers={c: rng.random((n, k)) < 0.2 for c in CAMERAS},
        contacts=rng.random((n, 2)) < 0.5,
        p_world_head=rng.normal(size=(n, 3)),
        q_world_head=_quats(rng, (n,)),
        imu_world_alignment={IMUS[0]: _quats(rng, ())},
        imu_clock_offsets={name: rng.normal(size=2 * n) * 0.01 for name in IMUS},
        headset_clock_offset_s=0.007,
    )
    estimate = Estimate(
        method="batch",
        stamps_ns=stamps,
        q=_configuration(rng, n),
        keypoints=rng.normal(size=(n, k, 3)),
        bone_lengths=rng.uniform(0.05, 0.5, NUM_BONES),
        imu_mountings={name: _quats(rng, ()) for name in IMUS},
        imu_heading_offsets={name: rng.normal(size=n) for name in IMUS},
        keypoint_sigma=rng.uniform(0.0, 0.1, (n, k)),
        imu_clock_offsets={name: rng.normal(size=n) * 0.01 for name in IMUS},
        imu_clock_sigmas={name: rng.uniform(0.0, 0.05, n) for name in IMUS},
        dynamics=_dynamics(rng, n),
        headset_clock_offset_s=rng.normal(size=n) * 0.01,
    )
    return Recording(
        rig=rig,
        headset=HeadsetStream(stamps, rng.normal(size=(n, 3)), _quats(rng, (n,))),
        keypoints={c: _keypoints(rng, c, stamps) for c in CAMERAS},
        imus=imus,
        scene=Scene(np.array([0.0, 0.0, 1.0]), 0.015, (Box(rng.normal(size=3), rng.uniform(0.1, 1.0, 3)),)),
        truth=truth,
        estimate=estimate,
        meta={"subject": "s01", "source": "unit test"},
    )


def _dynamics(rng: np.random.Generator, n: int) -> Dynamics:
    """A physics stage's outputs at n frames, the first frame without dynamics rows."""
    wrench, torques = rng.normal(size=(n, 6)), rng.normal(size=(n, 3 * NUM_BONES))
    wrench[:1] = torques[:1] = np.nan
    return Dynamics(rng.normal(size=(n, 8, 3)), rng.normal(size=(n, 8, 3)), rng.normal(size=(n, 3)), wrench, torques)


def assert_same(expected: Any, actual: Any, path: str = "recording") -> None:
    """Exact equality of nested dataclasses, dicts, tuples and arrays (dtype included)."""
    if dataclasses.is_dataclass(expected):
        assert type(actual) is type(expected), path
        for f in dataclasses.fields(expected):
            assert_same(getattr(expected, f.name), getattr(actual, f.name), f"{path}.{f.name}")
    elif isinstance(expected, dict):
        assert isinstance(actual, dict) and set(actual) == set(expected), path
        for key in expected:
            assert_same(expected[key], actual[key], f"{path}[{key!r}]")
    elif isinstance(expected, tuple):
        assert isinstance(actual, tuple) and len(actual) == len(expected), path
        for i, (e, a) in enumerate(zip(expected, actual)):
            assert_same(e, a, f"{path}[{i}]")
    elif isinstance(expected, np.ndarray):
        assert isinstance(actual, np.ndarray) and actual.dtype == expected.dtype, f"{path}: {actual.dtype}"
        if path.endswith("T_head_cam"):  # stored as position + quaternion
            np.testing.assert_allclose(actual, expected, rtol=0, atol=1e-12, err_msg=path)
        else:
            np.testing.assert_array_equal(actual, expected, err_msg=path)
    else:
        assert type(actual) is type(expected) and actual == expected, path


# --------------------------------------------------------------------------
# editing a valid file into an invalid one
# --------------------------------------------------------------------------


@pytest.fixture
def recording() -> Recording:
    return make_recording()


@pytest.fixture
def valid_file(tmp_path: Path, recording: Recording) -> Path:
    path = tmp_path / "valid.mcap"
    write_recording(path, recording)
    return path


def imu_stamp(recording: Recording, name: str, i: int) -> int:
    return int(recording.imus[name].stamps_ns[i])


# --------------------------------------------------------------------------
# round trips
# --------------------------------------------------------------------------


def test_round_trip_is_exact(valid_file: Path, recording: Recording) -> None:
    back = read_recording(valid_file)
    assert_same(recording, back)
    assert back.imus["l_wrist"].stamps_ns.dtype == np.int64
    assert back.truth.visibility["left"].dtype == np.int8


def test_round_trip_without_optional_parts(tmp_path: Path, recording: Recording) -> None:
    truth = Truth(stamps_ns=recording.truth.stamps_ns, keypoints=recording.truth.keypoints)
    minimal = dataclasses.replace(
        recording,
        headset=None,
        keypoints={"right": recording.keypoints["right"]},
        imus={},
        scene=Scene(),
        truth=truth,
        estimate=dataclasses.replace(
            recording.estimate, keypoint_sigma=None, imu_mountings={}, imu_heading_offsets={}, imu_clock_offsets={}
        ),
        meta={},
    )
    write_recording(tmp_path / "minimal.mcap", minimal)
    assert_same(minimal, read_recording(tmp_path / "minimal.mcap"))


def test_round_trip_of_empty_streams(tmp_path: Path) -> None:
    empty = make_recording(n=0)
    write_recording(tmp_path / "empty.mcap", empty)
    back = read_recording(tmp_path / "empty.mcap")
    assert back.estimate.keypoint_sigma is None and back.estimate.dynamics is None  # no frame to carry them (documented)
    expected = dataclasses.replace(empty.estimate, keypoint_sigma=None, dynamics=None)
    assert_same(dataclasses.replace(empty, estimate=expected), back)


def test_dynamics_are_checked_before_writing(tmp_path: Path, recording: Recording) -> None:
    d = recording.estimate.dynamics
    forces = d.contact_forces.copy()
    forces[2, 3, 1] = np.inf
    for bad, message in ((dataclasses.replace(d, contact_forces=forces), "contact_forces"),
                         (dataclasses.replace(d, com=d.com[:-1]), "com has shape"),
                         (dataclasses.replace(d, root_wrench=np.full_like(d.root_wrench, np.inf)), "root_wrench")):  # fmt: skip
        with pytest.raises(RecordingError, match=message):
            write_recording(tmp_path / "bad.mcap", dataclasses.replace(recording, estimate=dataclasses.replace(recording.estimate, dynamics=bad)))
    assert not (tmp_path / "bad.mcap").exists()


def test_headset_clock_offsets_are_checked_before_writing(tmp_path: Path, recording: Recording) -> None:
    e, t = recording.estimate, recording.truth
    offsets = e.headset_clock_offset_s.copy()
    offsets[1] = np.nan
    cases = (
        (dataclasses.replace(e, headset_clock_offset_s=offsets), t, "headset_clock_offsets"),
        (dataclasses.replace(e, headset_clock_offset_s=offsets[:-1]), t, "headset_clock_offsets has shape"),
        (e, dataclasses.replace(t, headset_clock_offset_s=np.inf), "headset_clock_offset"),
    )
    for estimate, truth, message in cases:
        with pytest.raises(RecordingError, match=message):
            write_recording(tmp_path / "bad.mcap", dataclasses.replace(recording, estimate=estimate, truth=truth))
    assert not (tmp_path / "bad.mcap").exists()


def test_truth_and_estimate_can_be_left_out(valid_file: Path, recording: Recording) -> None:
    back = read_recording(valid_file, include_truth=False, include_estimate=False)
    assert back.truth is None and back.estimate is None
    assert_same(recording.imus, back.imus)
    assert_same(recording.estimate, read_estimate(valid_file))


def with_nulls(schema: Any) -> Any:
    """The schema as strict JSON Schema: ``"nullable": true`` numbers also accept null."""
    if isinstance(schema, list):
        return [with_nulls(s) for s in schema]
    if not isinstance(schema, dict):
        return schema
    out = {k: with_nulls(v) for k, v in schema.items() if k != "nullable"}
    if schema.get("nullable"):
        out["type"] = [schema["type"], "null"]
    return out


def assert_foxglove_parses(schema: dict[str, Any], path: str) -> None:
    """The rules of Foxglove's JSON Schema parser (foxglove/studio, mcap-support/src/parseJsonSchema.ts):
    objects have "properties", each field one "type" string, and arrays no array items."""
    assert schema.get("type") == "object" and isinstance(schema.get("properties"), dict), path
    for name, field in schema["properties"].items():
        kind = field.get("type")
        assert kind in ("boolean", "string", "number", "integer", "object", "array"), f"{path}.{name}: {kind}"
        if kind == "object":
            assert_foxglove_parses(field, f"{path}.{name}")
        if kind == "array":
            items = field["items"]
            assert items.get("type") in ("boolean", "string", "number", "integer", "object"), f"{path}.{name}[]"
            if items["type"] == "object":
                assert_foxglove_parses(items, f"{path}.{name}[]")


def test_schemas_are_json_schema_2020_12_and_foxglove_parses_them() -> None:
    jsonschema = pytest.importorskip("jsonschema")
    for name, schema in SCHEMAS.items():
        jsonschema.Draft202012Validator.check_schema(with_nulls(schema))
        assert schema["$id"] == f"urn:egograph:schema:v{SCHEMA_VERSION}:{name}"
        assert_foxglove_parses(schema, name)


def test_channels_use_foxglove_schemas_and_valid_json(valid_file: Path, recording: Recording) -> None:
    jsonschema = pytest.importorskip("jsonschema")
    tf: list[dict[str, Any]] = []
    with open(valid_file, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            msg = json.loads(message.data, parse_constant=lambda c: pytest.fail(f"{channel.topic}: {c} in JSON"))
            jsonschema.validate(msg, with_nulls(json.loads(schema.data)), cls=jsonschema.Draft202012Validator)
            stamp = msg["timestamp"]["sec"] * 1_000_000_000 + msg["timestamp"]["nsec"]
            assert message.log_time == message.publish_time == stamp, channel.topic
            if channel.topic == "/tf":
                tf.append(msg)
    assert topics["/headset/pose"] == topics["/truth/head_pose"] == "foxglove.PoseInFrame"
    assert topics["/tf"] == "foxglove.FrameTransform"
    assert topics["/imu/l_wrist"] == "egograph.ImuSample"
    frames = [(m["parent_frame_id"], m["child_frame_id"]) for m in tf]
    n = len(recording.headset.stamps_ns)
    assert frames == [("head", "cam_left"), ("head", "cam_right")] + [("world", "head")] * n


# --------------------------------------------------------------------------
# the file itself
# --------------------------------------------------------------------------


def test_truncated_file_is_refused(valid_file: Path, tmp_path: Path) -> None:
    cut = tmp_path / "cut.mcap"
    data = valid_file.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(RecordingError, match="truncated or corrupt"):
        read_recording(cut)


@pytest.mark.parametrize("fraction", np.linspace(0.0, 1.0, 41), ids=lambda f: f"at_{100 * f:.1f}pct")
def test_flipped_byte_is_refused(valid_file: Path, tmp_path: Path, fraction: float) -> None:
    data = bytearray(valid_file.read_bytes())
    data[int(fraction * (len(data) - 1))] ^= 0xFF
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match="corrupt|not an MCAP file"):
        read_recording(bad)


@pytest.mark.parametrize("content", [b"", b"timestamp,x,y\n0,1,2\n"])
def test_not_an_mcap_file(tmp_path: Path, content: bytes) -> None:
    (tmp_path / "x.mcap").write_bytes(content)
    with pytest.raises(RecordingError, match="not an MCAP file"):
        read_recording(tmp_path / "x.mcap")


# --------------------------------------------------------------------------
# content errors, one per class
# --------------------------------------------------------------------------


def test_newer_schema_version_in_message(valid_file: Path, tmp_path: Path) -> None:
    edit = edit_at("/rig/calibration", 0, lambda m: m.update(schema_version=SCHEMA_VERSION + 1))
    with pytest.raises(RecordingError, match=r"/rig/calibration message 0: schema version 2 is newer"):
        read_recording(rewrite(valid_file, tmp_path / "bad.mcap", edit))


def test_newer_schema_version_in_schema(valid_file: Path, tmp_path: Path) -> None:
    def newer(schema: dict[str, Any]) -> dict[str, Any]:
        return {**schema, "$id": schema["$id"].replace(f":v{SCHEMA_VERSION}:", f":v{SCHEMA_VERSION + 1}:")}

    with pytest.raises(RecordingError, match=r"schema egograph\.\w+: schema version 2 is newer"):
        read_recording(rewrite(valid_file, tmp_path / "bad.mcap", edit_schema=newer))


def test_non_unit_quaternion(valid_file: Path, tmp_path: Path, recording: Recording) -> None:
    edit = edit_at("/imu/l_wrist", 12, lambda m: m.update(orientation={"w": 1.37, "x": 0.0, "y": 0.0, "z": 0.0}))
    stamp = imu_stamp(recording, "l_wrist", 12)
    message = rf"/imu/l_wrist message 12 \(stamp {stamp} ns\): q_world_sensor: quaternion .* has norm 1\.37"
    with pytest.raises(RecordingError, match=message):
        read_recording(rewrite(valid_file, tmp_path / "bad.mcap", edit))


def test_null_quaternion(valid_file: Path, tmp_path: Path) -> None:
    edit = edit_at("/headset/pose", 4, lambda m: m["pose"]["orientation"].update(x=None))
    with pytest.raises(RecordingError, match=r"/headset/pose message 4 \(stamp \d+ ns\): q_world_head: .*not finite"):
        read_recording(rewrite(valid_file, tmp_path / "bad.mcap", edit))


@pytest.mark.parametrize("field", ["specific_force", "angular_velocity"])
def test_null_imu_measurement(valid_file: Path, tmp_path: Path, recording: Recording, field: str) -> None:
    edit = edit_at("/imu/r_shank", 5, lambda m: m[field].update(y=None))
    stamp = imu_stamp(recording, "r_shank", 5)
    message = rf"/imu/r_shank message 5 \(stamp {stamp} ns\): {field}\[1\] is not finite"
    with pytest.raises(RecordingError, match=message):
        read_recording(rewrite(valid_file, tmp_path / "bad.mcap", edit))


def test_nan_token_is_not_json(valid_file: Path, tmp_path: Path) -> None:
    edit = edit_at("/imu/r_shank", 2, lambda m: m["specific_force"].update(x=float("nan")))  # json.dumps writes NaN
    with pytest.raises(RecordingError, match=r"/imu/r_shank message 2 \(stamp \d+ ns\): is not valid JSON"):
        read_recording(rewrite(valid_file, tmp_path / "bad.mcap", edit))


@pytest.mark.parametrize(
    ("shift", "what"), [(-FRAME_NS, "out of order"), (-FRAME_NS // 2, "duplicate")], ids=["out_of_order", "duplicate"]
)
def test_stamps_must_increase(valid_file: Path, tmp_path: Path, shift: int, what: str) -> None:
    def move(msg: dict[str, Any]) -> None:
        ns = msg["timestamp"]["sec"] * 1_000_000_000 + msg["timestamp"]["nsec"] + shift
        msg["timestamp"] = {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}

    with pytest.raises(RecordingError, match=rf"/imu/l_wrist message 7 \(stamp \d+ ns\): stamp is not after .*{what}"):
        read_recording(rewrite(valid_file, tmp_path / "bad.mcap", edit_at("/imu/l_wrist", 7, move)))


def test_missing_rig_calibration(valid_file: Path, tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="missing channel /rig/calibration"):
        read_recording(rewrite(valid_file, tmp_path / "bad.mcap", drop=("/rig/calibration",)))


def test_keypoint_names_must_match_rig(valid_file: Path, tmp_path: Path) -> None:
    edit = edit_at("/camera/left/keypoints", 2, lambda m: m["names"].reverse())
    with pytest.raises(RecordingError, match=r"/camera/left/keypoints message 2 \(stamp \d+ ns\): keypoint names"):
        read_recording(rewrite(valid_file, tmp_path / "bad.mcap", edit))


def test_channel_of_unknown_sensor(valid_file: Path, tmp_path: Path) -> None:
    bad = rewrite(valid_file, tmp_path / "bad.mcap", rename={"/imu/r_shank": "/imu/r_foot"})
    with pytest.raises(RecordingError, match=r"/imu/r_foot: IMU 'r_foot' is not in the rig"):
        read_recording(bad)


@pytest.mark.parametrize(
    ("topic", "change", "message"),
    [
        ("/estimate/configuration", lambda m: m["q"].pop(), rf"q has shape \({NQ - 1},\), expected \({NQ},\)"),
        ("/camera/right/keypoints", lambda m: m["u"].append(1.0), r"u has shape \(6,\), expected \(5,\)"),
        ("/truth/keypoints", lambda m: m["positions"].pop(), r"positions has shape \(4, 3\), expected \(5, 3\)"),
        ("/estimate/keypoints", lambda m: m["positions"][1].pop("y"), r"positions must be a list of objects"),
        ("/truth/contacts", lambda m: m.update(left=1), r"left must be true or false \(got 1\)"),
        ("/imu/l_wrist", lambda m: m.pop("angular_velocity"), r"missing field angular_velocity"),
        ("/imu/l_wrist", lambda m: m.update(orientation=[1.0, 0.0, 0.0, 0.0]), r"orientation must be an object"),
    ],
    ids=["q_length", "u_count", "position_count", "position_field", "bool_type", "missing_field", "quaternion_list"],
)
def test_malformed_message(valid_file: Path, tmp_path: Path, topic: str, change: Callable, message: str) -> None:
    with pytest.raises(RecordingError, match=rf"{topic} message 3 \(stamp \d+ ns\): {message}"):
        read_recording(rewrite(valid_file, tmp_path / "bad.mcap", edit_at(topic, 3, change)))


def test_duplicate_keys_in_one_off_message(valid_file: Path, tmp_path: Path) -> None:
    def duplicate(t: str, i: int, msg: dict[str, Any]) -> Any:
        if t != "/estimate/calibration":
            return msg
        extra = '"l_wrist": {"w": 1, "x": 0, "y": 0, "z": 0}, '
        return json.dumps(msg).replace('"imu_mountings": {', '"imu_mountings": {' + extra, 1).encode()

    with pytest.raises(RecordingError, match=r"/estimate/calibration message 0 .*duplicate keys .*'l_wrist'"):
        read_recording(rewrite(valid_file, tmp_path / "bad.mcap", duplicate))


def test_frame_channels_must_share_stamps(valid_file: Path, tmp_path: Path) -> None:
    bad = rewrite(valid_file, tmp_path / "bad.mcap", lambda t, i, m: None if t == "/truth/contacts" and i == 11 else m)
    with pytest.raises(RecordingError, match=r"/truth/contacts message 11: stamps differ from /truth/keypoints"):
        read_recording(bad)


# --------------------------------------------------------------------------
# the writer
# --------------------------------------------------------------------------


def _broken_imu(recording: Recording, **changes: Any) -> Recording:
    imu = dataclasses.replace(recording.imus["l_wrist"], **changes)
    return dataclasses.replace(recording, imus={**recording.imus, "l_wrist": imu})


def test_writer_refuses_nan_quaternion(tmp_path: Path, recording: Recording) -> None:
    q = recording.imus["l_wrist"].q_world_sensor.copy()
    q[4, 2] = np.nan
    stamp = imu_stamp(recording, "l_wrist", 4)
    message = rf"/imu/l_wrist message 4 \(stamp {stamp} ns\): q_world_sensor: .*not finite"
    with pytest.raises(RecordingError, match=message):
        write_recording(tmp_path / "out.mcap", _broken_imu(recording, q_world_sensor=q))
    assert os.listdir(tmp_path) == []


def test_writer_refuses_bad_shape(tmp_path: Path, recording: Recording) -> None:
    stream = recording.keypoints["left"]
    bad = dataclasses.replace(stream, pixels=np.zeros((*stream.pixels.shape[:2], 3)))
    message = r"/camera/left/keypoints: pixels has shape \(12, 5, 3\), expected \(12, 5, 2\)"
    with pytest.raises(RecordingError, match=message):
        write_recording(tmp_path / "out.mcap", dataclasses.replace(recording, keypoints={"left": bad}))


def test_writer_refuses_unordered_stamps(tmp_path: Path, recording: Recording) -> None:
    stamps = recording.imus["l_wrist"].stamps_ns.copy()
    stamps[[5, 6]] = stamps[[6, 5]]
    with pytest.raises(RecordingError, match=r"/imu/l_wrist message 6 \(stamp \d+ ns\): stamp is not after"):
        write_recording(tmp_path / "out.mcap", _broken_imu(recording, stamps_ns=stamps))


def test_writer_refuses_names_outside_the_rig(tmp_path: Path, recording: Recording) -> None:
    truth = dataclasses.replace(recording.truth, imu_mountings={"r_foot": np.array([1.0, 0.0, 0.0, 0.0])})
    message = r"/truth/calibration message 0: imu_mountings: IMU 'r_foot' is not in the rig"
    with pytest.raises(RecordingError, match=message):
        write_recording(tmp_path / "out.mcap", dataclasses.replace(recording, truth=truth))


def test_failed_write_keeps_the_old_file(
    tmp_path: Path, valid_file: Path, recording: Recording, monkeypatch: pytest.MonkeyPatch
) -> None:
    def disk_full(self: Writer) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(Writer, "finish", disk_full)
    with pytest.raises(OSError, match="disk full"):
        write_recording(valid_file, make_recording(seed=1))
    monkeypatch.undo()
    assert os.listdir(tmp_path) == [valid_file.name]
    assert_same(recording, read_recording(valid_file))


# --------------------------------------------------------------------------
# values no device reports
# --------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("topic", "change", "message"),
    [
        ("/camera/left/keypoints", lambda m: m["depth"].__setitem__(1, -0.5), r"depth\[1\] must be in \(0, 100\] m"),
        ("/camera/left/keypoints", lambda m: m["depth"].__setitem__(1, 0.0), r"depth\[1\] must be in \(0, 100\] m"),
        ("/camera/left/keypoints", lambda m: m["u"].__setitem__(2, 1e30), r"u\[2\] is farther outside the 640 px image"),
        ("/imu/l_wrist", lambda m: m["specific_force"].update(x=1e30), r"specific_force magnitude is over 2000"),
        ("/imu/l_wrist", lambda m: m["angular_velocity"].update(z=-500.0), r"angular_velocity magnitude is over 70"),
        ("/headset/pose", lambda m: m["pose"]["position"].update(x=1e30), r"farther than 1000 m from the recording's median"),
    ],
    ids=["negative_depth", "zero_depth", "huge_pixel", "huge_force", "huge_rate", "far_headset"],
)
def test_implausible_values_are_refused(valid_file: Path, tmp_path: Path, topic: str, change: Callable, message: str) -> None:
    stamp = r"\(stamp \d+ ns\)"
    with pytest.raises(RecordingError, match=rf"{topic} message 3 {stamp}: .*{message}"):
        read_recording(rewrite(valid_file, tmp_path / "bad.mcap", edit_at(topic, 3, change)))


def test_headset_bound_is_configurable(valid_file: Path, tmp_path: Path) -> None:
    bad = rewrite(valid_file, tmp_path / "bad.mcap", edit_at("/headset/pose", 3, lambda m: m["pose"]["position"].update(x=50.0)))
    assert read_recording(bad).headset.p_world_head[3, 0] == 50.0
    with pytest.raises(RecordingError, match=r"/headset/pose message 3 .*farther than 20 m"):
        read_recording(bad, max_head_distance_m=20.0)


def test_writer_refuses_negative_depth(tmp_path: Path, recording: Recording) -> None:
    left = recording.keypoints["left"]
    depth = left.depth.copy()
    depth[2, np.flatnonzero(np.isfinite(depth[2]))[0]] = -1.0
    bad = dataclasses.replace(recording, keypoints={**recording.keypoints, "left": dataclasses.replace(left, depth=depth)})
    with pytest.raises(RecordingError, match=r"/camera/left/keypoints message 2 .*depth"):
        write_recording(tmp_path / "bad.mcap", bad)


def test_writer_refuses_a_negative_clock_sigma(tmp_path: Path, recording: Recording) -> None:
    est = recording.estimate
    name = next(iter(est.imu_clock_sigmas))
    sigma = est.imu_clock_sigmas[name].copy()
    sigma[1] = -0.001
    bad = dataclasses.replace(recording, estimate=dataclasses.replace(est, imu_clock_sigmas={**est.imu_clock_sigmas, name: sigma}))
    with pytest.raises(RecordingError, match=r"/estimate/calibration message 0: imu_clock_sigmas.*is negative"):
        write_recording(tmp_path / "bad.mcap", bad)


# --------------------------------------------------------------------------
# what egograph does not know is carried over
# --------------------------------------------------------------------------


def foreign_channels() -> tuple[ForeignChannel, ...]:
    notes = ForeignChannel(
        topic="/user/notes",
        message_encoding="json",
        schema_name="user.Note",
        schema_encoding="jsonschema",
        schema_data=b'{"type": "object"}',
        metadata={"author": "me"},
        log_times_ns=(T0_NS - 5, T0_NS + 7 * FRAME_NS),
        publish_times_ns=(T0_NS, T0_NS + 8 * FRAME_NS),
        sequences=(3, 9),
        data=(b'{"text": "start"}', b'{"text": "fell over"}'),
    )
    raw = ForeignChannel("/user/raw", "cbor", "", "", b"", {}, (T0_NS,), (T0_NS,), (0,), (b"\x00\xff",))
    return notes, raw


def test_foreign_channels_and_metadata_round_trip_untouched(tmp_path: Path, recording: Recording) -> None:
    rec = dataclasses.replace(recording, foreign_channels=foreign_channels(), foreign_metadata={"user.trial": {"k": "v"}})
    write_recording(tmp_path / "a.mcap", rec)
    back = read_recording(tmp_path / "a.mcap")
    assert_same(rec, back)
    # read, replace the estimate, write again (what `smooth --force` does): still there
    write_recording(tmp_path / "b.mcap", dataclasses.replace(back, estimate=None))
    again = read_recording(tmp_path / "b.mcap")
    assert_same(rec.foreign_channels, again.foreign_channels)
    assert again.foreign_metadata == {"user.trial": {"k": "v"}}


def test_writer_refuses_a_foreign_channel_on_an_egograph_topic(tmp_path: Path, recording: Recording) -> None:
    clash = dataclasses.replace(foreign_channels()[0], topic="/headset/pose")
    with pytest.raises(RecordingError, match="/headset/pose: a foreign channel has the topic"):
        write_recording(tmp_path / "bad.mcap", dataclasses.replace(recording, foreign_channels=(clash,)))
    assert not (tmp_path / "bad.mcap").exists()


# --------------------------------------------------------------------------
# the lenient reader
# --------------------------------------------------------------------------


def shift_stamp(ns: int) -> Callable[[dict[str, Any]], None]:
    def change(msg: dict[str, Any]) -> None:
        t = msg["timestamp"]["sec"] * 1_000_000_000 + msg["timestamp"]["nsec"] + ns
        msg["timestamp"] = {"sec": t // 1_000_000_000, "nsec": t % 1_000_000_000}

    return change


DAMAGE: dict[tuple[str, int], Callable[[dict[str, Any]], Any]] = {
    ("/imu/l_wrist", 3): lambda m: m["orientation"].update(w=None),
    ("/imu/l_wrist", 5): lambda m: m["orientation"].update(w=1.5),
    ("/imu/l_wrist", 9): shift_stamp(-FRAME_NS),  # behind message 8: out of order
    ("/imu/r_shank", 7): shift_stamp(-(FRAME_NS // 2)),  # message 6's stamp: a duplicate
    ("/imu/r_shank", 12): shift_stamp(10**15),  # far in the future: one message, not the rest
    ("/camera/left/keypoints", 2): lambda m: m["depth"].__setitem__(0, -1.0),
    ("/camera/left/keypoints", 4): lambda m: m.pop("u"),
    ("/headset/pose", 6): lambda m: m["pose"]["position"].update(x=1e30),
    ("/truth/keypoints", 1): lambda m: m["positions"].pop(),
}
"""One bad message each: channel, index -> the damage."""


def damaged(valid_file: Path, dst: Path) -> Path:
    def edit(topic: str, i: int, msg: dict[str, Any]) -> Any:
        if (topic, i) in DAMAGE:
            DAMAGE[topic, i](msg)
        return msg

    return rewrite(valid_file, dst, edit)


def test_lenient_reader_drops_bad_messages_and_counts_them(valid_file: Path, tmp_path: Path, recording: Recording) -> None:
    bad = damaged(valid_file, tmp_path / "bad.mcap")
    with pytest.raises(RecordingError, match="/headset/pose message 6"):
        read_recording(bad)
    rec, report = read_recording_and_report(bad, lenient=True)
    assert report.dropped == {
        "/imu/l_wrist": {"not finite": 1, "non-unit quaternion": 1, "out of order": 1},
        "/imu/r_shank": {"duplicate": 1, "out of order": 1},
        "/camera/left/keypoints": {"out of range": 1, "malformed": 1},
        "/headset/pose": {"implausible": 1},
    }
    assert report.messages_dropped == 9 - 1 and "/imu/l_wrist: 1 non-unit quaternion" in report.summary()

    def without(a: np.ndarray, dropped: list[int]) -> np.ndarray:
        return np.delete(a, dropped, axis=0)

    for name, dropped in (("l_wrist", [3, 5, 9]), ("r_shank", [7, 12])):
        want, got = recording.imus[name], rec.imus[name]
        np.testing.assert_array_equal(got.stamps_ns, without(want.stamps_ns, dropped))
        np.testing.assert_array_equal(got.specific_force, without(want.specific_force, dropped))
    np.testing.assert_array_equal(rec.keypoints["left"].pixels, without(recording.keypoints["left"].pixels, [2, 4]))
    np.testing.assert_array_equal(rec.headset.stamps_ns, without(recording.headset.stamps_ns, [6]))
    assert_same(recording.keypoints["right"], rec.keypoints["right"])
    # the damaged truth is left out, and carried over as it was
    assert rec.truth is None and "/truth/keypoints" in report.truth_error
    assert {c.topic for c in rec.foreign_channels} == {t for t in _topics(valid_file) if t.startswith("/truth/")}
    write_recording(tmp_path / "out.mcap", rec)
    assert _raw_messages(tmp_path / "out.mcap", "/truth/") == _raw_messages(bad, "/truth/")


def test_lenient_reader_keeps_the_truth_in_step_with_the_imu_samples(valid_file: Path, tmp_path: Path, recording: Recording) -> None:
    edit = edit_at("/imu/l_wrist", 4, lambda m: m["orientation"].update(w=2.0))
    rec, report = read_recording_and_report(rewrite(valid_file, tmp_path / "bad.mcap", edit), lenient=True)
    assert report.dropped == {"/imu/l_wrist": {"non-unit quaternion": 1}} and report.truth_error is None
    offsets = recording.truth.imu_heading_offsets["l_wrist"]
    np.testing.assert_array_equal(rec.truth.imu_heading_offsets["l_wrist"], np.delete(offsets, 4))
    clocks = recording.truth.imu_clock_offsets["l_wrist"]
    np.testing.assert_array_equal(rec.truth.imu_clock_offsets["l_wrist"], np.delete(clocks, 4))


def test_a_damaged_truth_can_be_left_out_in_strict_reading(valid_file: Path, tmp_path: Path, recording: Recording) -> None:
    edit = edit_at("/truth/contacts", 2, lambda m: m.update(left="yes"))
    bad = rewrite(valid_file, tmp_path / "bad.mcap", edit)
    with pytest.raises(RecordingError, match="/truth/contacts message 2"):
        read_recording(bad)
    rec, report = read_recording_and_report(bad, truth_errors="warn")
    assert rec.truth is None and "/truth/contacts message 2" in report.truth_error and not report.dropped
    assert_same(recording.imus, rec.imus)


@pytest.mark.parametrize(
    ("stamps", "kept"),
    [([1, 2, 3], [0, 1, 2]), ([1, 2, 100, 3, 4], [0, 1, 3, 4]), ([5, 1, 2, 3], [1, 2, 3]), ([1, 1, 2, 2, 3], [0, 2, 4]), ([], [])],
    ids=["increasing", "forward_glitch", "backward_glitch", "duplicates", "empty"],
)
def test_increasing_run_drops_the_fewest_messages(stamps: list[int], kept: list[int]) -> None:
    assert _increasing_run(np.array(stamps, dtype=np.int64)).tolist() == kept


def _topics(path: Path) -> set[str]:
    with open(path, "rb") as f:
        return {c.topic for c in make_reader(f).get_summary().channels.values()}


def _raw_messages(path: Path, prefix: str) -> dict[str, list[tuple[int, bytes]]]:
    out: dict[str, list[tuple[int, bytes]]] = {}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            if channel.topic.startswith(prefix):
                out.setdefault(channel.topic, []).append((message.log_time, message.data))
    return out


def test_boxes_on_a_tilted_floor_are_refused(valid_file: Path, tmp_path: Path) -> None:
    """The scene's boxes are axis-aligned, so their tops are supports only on a level floor."""
    edit = edit_at("/scene", 0, lambda m: m["ground"].update(normal={"x": 0.0, "y": 0.6, "z": 0.8}))
    with pytest.raises(RecordingError, match=r"/scene message 0.*floor's normal along the world's z"):
        read_recording(rewrite(valid_file, tmp_path / "bad.mcap", edit))
