"""Fuzzing: mutations of a small valid recording through the reader (strict
and lenient), the streaming estimator and the offline smoother, each checked
against its documented outcome.

Outcomes (README, "Bad input"):

* damage to the file itself (truncation, a flipped byte in a compressed
  chunk): both readers refuse it, naming the file;
* a bad message on a device channel (invalid JSON, null or NaN, wrong
  lengths, non-unit quaternions, non-positive depths, values beyond any
  device, stamps backwards or repeated, missing fields): the strict reader
  refuses the file naming the channel; the lenient one drops exactly that
  message, counted by channel and reason, and keeps every other one;
* damage on ``/truth``: the strict reader refuses it naming the channel;
  with ``truth_errors="warn"`` the device streams are read as they are and
  the truth is left out;
* a missing channel: the rig's refuses the file; a camera's or an IMU's
  reads without it; the headset's is refused by the solvers;
* the recordings that read (leniently) stream through the fixed-lag
  estimator and smooth offline to an estimate whose error stays within a
  margin of the undamaged recording's; live messages with the same faults
  are dropped by the estimator itself.

Seeded. ``--fuzz-cases N`` (default 60) sets the reader cases; ``--fuzz-long``
runs 600 reader cases and the estimators on 12 damaged recordings (4 by default).
"""

from __future__ import annotations

import dataclasses
import json
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap_edit import rewrite

from egograph.eval.metrics import evaluate
from egograph.io.mcap import RecordingError, read_recording, read_recording_and_report, write_recording
from egograph.messages import HeadsetMessage, ImuMessage, KeypointMessage, messages_from_recording
from egograph.recording import Recording
from egograph.sim.profile import load_profile
from egograph.sim.simulate import load_motion, simulate
from egograph.solvers.batch import BatchConfig, smooth
from egograph.solvers.fixed_lag import FixedLagConfig, FixedLagEstimator, StreamOutput
from egograph.solvers.problem import ProblemError, build_problem
from egograph.solvers.replay import estimate_from_frames, stream_recording

SECONDS = 3.0
"""Length of the recording that is damaged [s]: short, so that each estimate is quick."""
STREAM_MARGIN_CM = 1.5
SMOOTH_MARGIN_CM = 1.5
"""How much worse [cm MPJPE] than the undamaged recording's estimate a damaged one's may be."""
SMOOTH_ITERATIONS = 8


# --------------------------------------------------------------------------
# the valid recording
# --------------------------------------------------------------------------


def crop(rec: Recording, seconds: float) -> Recording:
    """The first ``seconds`` of every stream of ``rec`` (truth included)."""
    t_end = int(rec.headset.stamps_ns[0]) + int(seconds * 1e9)

    def cut(obj: Any, stamps: np.ndarray, exclude: tuple[str, ...] = ()) -> Any:
        keep = np.asarray(stamps) <= t_end
        changes = {
            f.name: getattr(obj, f.name)[keep]
            for f in dataclasses.fields(obj)
            if f.name not in exclude and isinstance(getattr(obj, f.name), np.ndarray) and len(getattr(obj, f.name)) == len(keep)
        }
        return dataclasses.replace(obj, **changes)

    t = rec.truth
    truth = dataclasses.replace(
        cut(t, t.stamps_ns),
        visibility={c: v[t.stamps_ns <= t_end] for c, v in t.visibility.items()},
        outliers={c: v[t.stamps_ns <= t_end] for c, v in t.outliers.items()},
        imu_heading_offsets={n: a[rec.imus[n].stamps_ns <= t_end] for n, a in t.imu_heading_offsets.items()},
        imu_clock_offsets={n: a[rec.imus[n].stamps_ns <= t_end] for n, a in t.imu_clock_offsets.items()},
    )
    return dataclasses.replace(
        rec,
        headset=cut(rec.headset, rec.headset.stamps_ns),
        keypoints={n: cut(k, k.stamps_ns) for n, k in rec.keypoints.items()},
        imus={n: cut(s, s.stamps_ns) for n, s in rec.imus.items()},
        truth=truth,
    )


@pytest.fixture(scope="module")
def clean(tmp_path_factory) -> tuple[Recording, Path]:
    rec = crop(simulate(load_motion("procedural:8"), load_profile(None), seed=5), SECONDS)
    path = tmp_path_factory.mktemp("fuzz") / "clean.mcap"
    write_recording(path, rec)
    return read_recording(path), path


def device_topics(rec: Recording) -> list[str]:
    return ["/headset/pose", *(f"/camera/{c}/keypoints" for c in rec.keypoints), *(f"/imu/{n}" for n in rec.imus)]


def count(rec: Recording, topic: str) -> int:
    if topic == "/headset/pose":
        return len(rec.headset.stamps_ns)
    kind, name = topic.split("/")[1:3]
    return len((rec.keypoints if kind == "camera" else rec.imus)[name].stamps_ns)


# --------------------------------------------------------------------------
# mutations of one message: (kind, reason the lenient reader gives)
# --------------------------------------------------------------------------

Change = Callable[[dict[str, Any], dict[str, Any]], Any]
"""change(message, previous message) -> the new message (a dict, or raw bytes)."""


def _set(path: tuple[str | int, ...], value: Any) -> Change:
    def change(msg: dict[str, Any], prev: dict[str, Any]) -> Any:
        node = msg
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value
        return msg

    return change


def _pop(path: tuple[str | int, ...]) -> Change:
    def change(msg: dict[str, Any], prev: dict[str, Any]) -> Any:
        node = msg
        for key in path[:-1]:
            node = node[key]
        node.pop(path[-1])
        return msg

    return change


def _nan_token(path: tuple[str | int, ...]) -> Change:
    def change(msg: dict[str, Any], prev: dict[str, Any]) -> Any:
        return json.dumps(_set(path, float("nan"))(msg, prev)).encode()  # json.dumps writes NaN

    return change


def _scale_quaternion(path: tuple[str, ...], factor: float) -> Change:
    def change(msg: dict[str, Any], prev: dict[str, Any]) -> Any:
        node = msg
        for key in path:
            node = node[key]
        for k in "wxyz":
            node[k] *= factor
        return msg

    return change


def _stamp(relative_ns: int | None) -> Change:
    """The previous message's stamp plus ``relative_ns`` (None: equal to it)."""

    def change(msg: dict[str, Any], prev: dict[str, Any]) -> Any:
        t = prev["timestamp"]["sec"] * 1_000_000_000 + prev["timestamp"]["nsec"] + (relative_ns or 0)
        msg["timestamp"] = {"sec": t // 1_000_000_000, "nsec": t % 1_000_000_000}
        return msg

    return change


def _garbage(msg: dict[str, Any], prev: dict[str, Any]) -> Any:
    return b"\xff\xfe{\"timestamp\": garbage"


def _shorten(key: str) -> Change:
    def change(msg: dict[str, Any], prev: dict[str, Any]) -> Any:
        msg[key] = msg[key][:-1]
        return msg

    return change


MUTATIONS: dict[str, list[tuple[str, Change, str]]] = {
    "headset": [
        ("nan_token", _nan_token(("pose", "position", "x")), "invalid JSON"),
        ("garbage", _garbage, "invalid JSON"),
        ("null_position", _set(("pose", "position", "y"), None), "not finite"),
        ("null_orientation", _set(("pose", "orientation", "w"), None), "not finite"),
        ("non_unit", _scale_quaternion(("pose", "orientation"), 1.5), "non-unit quaternion"),
        ("huge_position", _set(("pose", "position", "z"), 1e30), "implausible"),
        ("backwards", _stamp(-1), "out of order"),
        ("duplicate", _stamp(None), "duplicate"),
        ("missing_field", _pop(("pose",)), "malformed"),
        ("wrong_frame", _set(("frame_id",), "map"), "malformed"),
    ],
    "camera": [
        ("nan_token", _nan_token(("u", 0)), "invalid JSON"),
        ("garbage", _garbage, "invalid JSON"),
        ("null_confidence", _set(("confidence", 1), None), "not finite"),
        ("wrong_length", _shorten("v"), "malformed"),
        ("negative_depth", _set(("depth", 2), -0.3), "out of range"),
        ("zero_depth", _set(("depth", 3), 0.0), "out of range"),
        ("huge_pixel", _set(("u", 4), 1e30), "out of range"),
        ("confidence_above_one", _set(("confidence", 0), 7.0), "out of range"),
        ("backwards", _stamp(-1), "out of order"),
        ("duplicate", _stamp(None), "duplicate"),
        ("missing_field", _pop(("visible",)), "malformed"),
        ("string_value", _set(("depth", 0), "1.2"), "malformed"),
    ],
    "imu": [
        ("nan_token", _nan_token(("specific_force", "x")), "invalid JSON"),
        ("garbage", _garbage, "invalid JSON"),
        ("null_orientation", _set(("orientation", "x"), None), "not finite"),
        ("null_force", _set(("specific_force", "z"), None), "not finite"),
        ("non_unit", _scale_quaternion(("orientation",), 0.5), "non-unit quaternion"),
        ("huge_force", _set(("specific_force", "y"), 1e30), "out of range"),
        ("huge_rate", _set(("angular_velocity", "x"), 1e6), "out of range"),
        ("backwards", _stamp(-1), "out of order"),
        ("duplicate", _stamp(None), "duplicate"),
        ("missing_field", _pop(("angular_velocity",)), "malformed"),
        ("quaternion_as_list", _set(("orientation",), [1.0, 0.0, 0.0, 0.0]), "malformed"),
    ],
}


def family(topic: str) -> str:
    return {"headset": "headset", "camera": "camera", "imu": "imu"}[topic.split("/")[1]]


def damage(src: Path, dst: Path, faults: dict[tuple[str, int], Change]) -> Path:
    """``src`` with ``faults[(topic, index)]`` applied to those messages."""
    previous: dict[str, dict[str, Any]] = {}

    def edit(topic: str, i: int, msg: dict[str, Any]) -> Any:
        prev, previous[topic] = previous.get(topic), json.loads(json.dumps(msg))
        change = faults.get((topic, i))
        return msg if change is None else change(msg, prev)

    return rewrite(src, dst, edit)


# --------------------------------------------------------------------------
# the cases
# --------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Case:
    name: str
    make: Callable[[Path, Path], Path]
    outcome: str  # "container", "message", "truth", "missing_rig", "missing_stream", "missing_headset"
    topic: str = ""
    reason: str = ""


def cases(clean_rec: Recording, n: int, seed: int) -> list[Case]:
    rng = np.random.default_rng(seed)
    topics = device_topics(clean_rec)
    truth_topics = ["/truth/keypoints", "/truth/contacts", "/truth/segment_orientations", "/truth/head_pose"]
    out: list[Case] = []
    for k in range(n):
        draw = rng.random()
        if draw < 0.08:
            fraction = rng.uniform(0.05, 0.98)

            def truncate(src: Path, dst: Path, fraction: float = fraction) -> Path:
                data = src.read_bytes()
                dst.write_bytes(data[: int(fraction * len(data))])
                return dst

            out.append(Case(f"{k}-truncate-{fraction:.2f}", truncate, "container"))
        elif draw < 0.16:
            fraction = rng.uniform(0.02, 0.6)  # the data section: compressed chunks

            def flip(src: Path, dst: Path, fraction: float = fraction) -> Path:
                data = bytearray(src.read_bytes())
                data[int(fraction * len(data))] ^= 0x5A
                dst.write_bytes(bytes(data))
                return dst

            out.append(Case(f"{k}-flip-{fraction:.2f}", flip, "container"))
        elif draw < 0.24:
            topic = str(rng.choice(truth_topics))
            index = int(rng.integers(1, 20))

            def truth_damage(src: Path, dst: Path, topic: str = topic, index: int = index) -> Path:
                return damage(src, dst, {(topic, index): _garbage})

            out.append(Case(f"{k}-truth-{topic}-{index}", truth_damage, "truth", topic))
        elif draw < 0.30:
            topic = str(rng.choice(["/rig/calibration", *topics]))
            outcome = {"/rig/calibration": "missing_rig", "/headset/pose": "missing_headset"}.get(topic, "missing_stream")
            out.append(Case(f"{k}-drop-{topic}", lambda src, dst, t=topic: rewrite(src, dst, drop=(t,)), outcome, topic))
        else:
            topic = str(rng.choice(topics))
            kind, change, reason = MUTATIONS[family(topic)][int(rng.integers(len(MUTATIONS[family(topic)])))]
            index = int(rng.integers(2, count(clean_rec, topic)))  # a previous message with a stamp above 0

            def one(src: Path, dst: Path, topic: str = topic, index: int = index, change: Change = change) -> Path:
                return damage(src, dst, {(topic, index): change})

            out.append(Case(f"{k}-{topic}-{index}-{kind}", one, "message", topic, reason))
    return out


def fuzz_cases(config) -> int:
    return 600 if config.getoption("--fuzz-long") else config.getoption("--fuzz-cases")


def test_every_mutation_gets_its_documented_outcome(clean, tmp_path, request, caplog) -> None:
    rec, path = clean
    caplog.set_level(logging.ERROR)
    checked: dict[str, int] = {}
    for case in cases(rec, fuzz_cases(request.config), seed=request.config.getoption("--fuzz-seed")):
        bad = case.make(path, tmp_path / "bad.mcap")
        try:
            check(case, rec, bad)
        except AssertionError as exc:
            raise AssertionError(f"fuzz case {case.name}: {exc}") from exc
        checked[case.outcome] = checked.get(case.outcome, 0) + 1
        if case.reason:
            checked[f"message: {case.reason}"] = checked.get(f"message: {case.reason}", 0) + 1
    print(f"fuzz cases by outcome: {checked}")  # shown with pytest -s
    assert checked.get("message", 0) > 0
    assert sum(v for k, v in checked.items() if not k.startswith("message: ")) == fuzz_cases(request.config)


def check(case: Case, rec: Recording, bad: Path) -> None:
    if case.outcome == "container":
        for lenient in (False, True):
            with pytest.raises(RecordingError, match=rf"{bad}: (truncated or corrupt|not an MCAP file)"):
                read_recording(bad, lenient=lenient)
        return
    if case.outcome == "missing_rig":
        with pytest.raises(RecordingError, match="missing channel /rig/calibration"):
            read_recording(bad, lenient=True)
        return
    if case.outcome == "truth":
        with pytest.raises(RecordingError, match=case.topic):
            read_recording(bad)
        back, report = read_recording_and_report(bad, truth_errors="warn")
        assert back.truth is None and case.topic in report.truth_error and not report.dropped
        assert_same_streams(rec, back)
        return
    if case.outcome in ("missing_stream", "missing_headset"):
        back, report = read_recording_and_report(bad, lenient=True)
        assert count_or_none(back, case.topic) is None and not report.dropped
        assert_same_streams(rec, back, without=case.topic)
        if case.outcome == "missing_headset":
            with pytest.raises(ProblemError, match="headset"):
                build_problem(dataclasses.replace(back, truth=None))
        return
    assert case.outcome == "message"
    with pytest.raises(RecordingError, match=rf"{case.topic} message \d+"):
        read_recording(bad)
    back, report = read_recording_and_report(bad, lenient=True)
    assert report.dropped == {case.topic: {case.reason: 1}}, report.dropped
    assert count(back, case.topic) == count(rec, case.topic) - 1
    assert_same_streams(rec, back, without=case.topic)
    assert back.truth is not None  # its IMU heading offsets followed the samples kept


def count_or_none(rec: Recording, topic: str) -> int | None:
    try:
        return count(rec, topic)
    except (KeyError, AttributeError, TypeError):
        return None


def assert_same_streams(rec: Recording, back: Recording, without: str = "") -> None:
    for topic in device_topics(rec):
        if topic == without:
            continue
        assert count(back, topic) == count(rec, topic), topic
    for name, stream in rec.imus.items():
        if f"/imu/{name}" != without:
            np.testing.assert_array_equal(back.imus[name].specific_force, stream.specific_force)


# --------------------------------------------------------------------------
# the estimators on damaged recordings
# --------------------------------------------------------------------------


def several_faults(rec: Recording, rng: np.random.Generator, n: int) -> dict[tuple[str, int], Change]:
    """``n`` message faults on distinct device messages, and one on the truth."""
    topics = device_topics(rec)
    faults: dict[tuple[str, int], Change] = {("/truth/keypoints", int(rng.integers(1, 20))): _garbage}
    while len(faults) < n + 1:
        topic = str(rng.choice(topics))
        options = MUTATIONS[family(topic)]
        faults[topic, int(rng.integers(2, count(rec, topic)))] = options[int(rng.integers(len(options)))][1]
    return faults


@pytest.fixture(scope="module")
def clean_errors(clean) -> dict[str, float]:
    rec, _ = clean
    device = dataclasses.replace(rec, truth=None)
    causal, _, _ = stream_recording(device, FixedLagConfig())
    est, _ = smooth(device, BatchConfig(max_iterations=SMOOTH_ITERATIONS, progress=False, uncertainty=False))
    return {"stream": evaluate(rec.truth, causal)["mpjpe_cm"], "smooth": evaluate(rec.truth, est)["mpjpe_cm"]}


def estimator_cases(config) -> int:
    return 12 if config.getoption("--fuzz-long") else 4


def test_damaged_recordings_stream_and_smooth_to_a_bounded_error(clean, clean_errors, tmp_path, request) -> None:
    rec, path = clean
    rng = np.random.default_rng(request.config.getoption("--fuzz-seed") + 1)
    for k in range(estimator_cases(request.config)):
        faults = several_faults(rec, rng, n=4)
        bad = damage(path, tmp_path / f"bad{k}.mcap", faults)
        back, report = read_recording_and_report(bad, lenient=True)
        assert report.messages_dropped == 4 and back.truth is None, (k, report.dropped)
        device = dataclasses.replace(back, truth=None)
        causal, _, stats = stream_recording(device, FixedLagConfig())
        error = evaluate(rec.truth, causal)["mpjpe_cm"]
        assert error <= clean_errors["stream"] + STREAM_MARGIN_CM, (k, sorted(faults), error, clean_errors)
        if k < 2:  # offline: the slower one, on fewer
            est, _ = smooth(device, BatchConfig(max_iterations=SMOOTH_ITERATIONS, progress=False, uncertainty=False))
            error = evaluate(rec.truth, est)["mpjpe_cm"]
            assert error <= clean_errors["smooth"] + SMOOTH_MARGIN_CM, (k, sorted(faults), error, clean_errors)


def live_faults(message: Any, rng: np.random.Generator, last: dict[str, Any]) -> list[Any]:
    """What a live device might send instead of ``message``: itself, and now and then a bad copy."""
    out = [message]
    draw = rng.random()
    if draw < 0.02:
        out.append(message)  # a duplicate
    elif draw < 0.04 and type(message).__name__ in last:
        out.append(last[type(message).__name__])  # an old message again: out of order
    elif draw < 0.05 and isinstance(message, ImuMessage):
        out.append(dataclasses.replace(message, q_world_sensor=np.array([np.nan, 0.0, 0.0, 1.0])))
    elif draw < 0.06 and isinstance(message, KeypointMessage):
        out.append(dataclasses.replace(message, camera="middle"))  # a camera the rig does not have
    elif draw < 0.07 and isinstance(message, HeadsetMessage):
        out = [dataclasses.replace(message, p_world_head=message.p_world_head + 1e6)]  # a tracker glitch
    last[type(message).__name__] = message
    return out


def test_the_streaming_estimator_drops_bad_live_messages(clean, clean_errors, request) -> None:
    rec, _ = clean
    device = dataclasses.replace(rec, truth=None)
    rng = np.random.default_rng(request.config.getoption("--fuzz-seed") + 2)
    est = FixedLagEstimator(device.rig, None, FixedLagConfig(), device.scene)
    outputs, last, sent = [], {}, 0
    for message in messages_from_recording(device):
        for m in live_faults(message, rng, last):
            sent += 1
            out = est.push(m)
            if out is not None:
                outputs.append(out.newest)
    outputs += [item.newest for item in est.finish() if isinstance(item, StreamOutput)]
    dropped = dict(vars(est.dropped_messages))
    assert sum(dropped.values()) > 0 and dropped.get("duplicate", 0) > 0, dropped
    causal = estimate_from_frames(outputs, device.rig, "fuzzed")
    error = evaluate(rec.truth, causal)["mpjpe_cm"]
    assert error <= clean_errors["stream"] + STREAM_MARGIN_CM, (error, clean_errors, dropped)
