"""Messages from a recording, grouped into frames; bad messages dropped with a warning."""

import dataclasses
import logging

import numpy as np
import pytest

from egograph.messages import HeadsetMessage, ImuMessage, KeypointMessage, messages_from_recording
from egograph.sim.profile import load_profile
from egograph.sim.simulate import load_motion, simulate
from egograph.solvers.framing import FrameAssembler


@pytest.fixture(scope="module")
def rec():
    return simulate(load_motion("procedural:8"), load_profile(None), seed=1)


def frames_of(assembler, messages):
    out = [f for m in messages if (f := assembler.push(m)) is not None]
    last = assembler.finish()
    return out + ([last] if last is not None else [])


def test_messages_are_time_ordered_and_complete(rec):
    msgs = list(messages_from_recording(rec))
    stamps = [m.stamp_ns for m in msgs]
    assert stamps == sorted(stamps)
    n_expected = len(rec.headset.stamps_ns) + sum(len(k.stamps_ns) for k in rec.keypoints.values())
    n_expected += sum(len(s.stamps_ns) for s in rec.imus.values())
    assert len(msgs) == n_expected


def test_one_frame_per_camera_stamp_with_the_imu_sample_before_it(rec):
    frames = frames_of(FrameAssembler(rec.rig), messages_from_recording(rec))
    grid = np.unique(np.concatenate([rec.headset.stamps_ns] + [k.stamps_ns for k in rec.keypoints.values()]))
    assert [f.stamp_ns for f in frames] == list(grid)
    f = frames[10]
    assert set(f.detections) == {c.name for c in rec.rig.cameras}
    assert f.T_world_head is not None
    for name, stream in rec.imus.items():
        # folded: the latest sample at or before the frame's stamp
        i = np.searchsorted(stream.stamps_ns, f.stamp_ns, side="right") - 1
        from egograph import lie

        np.testing.assert_allclose(f.R_world_sensor[name], lie.quat_to_matrix(stream.q_world_sensor[i]), atol=1e-9)


def test_out_of_order_duplicate_and_invalid_messages_are_dropped_with_a_warning(rec, caplog):
    msgs = list(messages_from_recording(rec))
    cam = next(m for m in msgs[200:] if isinstance(m, KeypointMessage))
    imu = next(m for m in msgs[200:] if isinstance(m, ImuMessage))
    k = msgs.index(cam)
    bad = msgs[: k + 1] + [cam]  # duplicate image
    bad += [dataclasses.replace(msgs[5], stamp_ns=msgs[5].stamp_ns)]  # far in the past: out of order
    bad += [dataclasses.replace(imu, stamp_ns=cam.stamp_ns, q_world_sensor=np.array([np.nan, 0, 0, 1.0]))]
    bad += [HeadsetMessage(cam.stamp_ns, np.zeros(3), np.array([2.0, 0, 0, 0]))]  # not unit
    bad += [dataclasses.replace(cam, camera="third")]
    bad += msgs[k + 1:]
    assembler = FrameAssembler(rec.rig)
    with caplog.at_level(logging.WARNING, logger="egograph.solvers.framing"):
        frames = frames_of(assembler, bad)
    good = frames_of(FrameAssembler(rec.rig), msgs)
    assert [f.stamp_ns for f in frames] == [f.stamp_ns for f in good]
    c = assembler.counts
    assert (c.duplicate, c.out_of_order, c.invalid, c.unknown_sensor) == (1, 1, 2, 1)
    assert sum("dropped" in r.message for r in caplog.records) == 5


def test_each_frame_carries_the_rotated_specific_force_since_the_previous_frame(rec):
    from egograph import lie

    frames = frames_of(FrameAssembler(rec.rig), messages_from_recording(rec))
    prev, f = frames[9], frames[10]
    for name, stream in rec.imus.items():
        stamps, v = f.specific_force[name]
        sel = (stream.stamps_ns > prev.stamp_ns) & (stream.stamps_ns <= f.stamp_ns)
        np.testing.assert_array_equal(stamps, stream.stamps_ns[sel])
        R = lie.quat_to_matrix(stream.q_world_sensor[sel])
        np.testing.assert_allclose(v, np.einsum("nij,nj->ni", R, stream.specific_force[sel]), atol=1e-9)


def test_a_sample_without_a_finite_specific_force_keeps_its_orientation(rec, caplog):
    stream = rec.imus["l_wrist"]
    i = 21
    bad = ImuMessage("l_wrist", int(stream.stamps_ns[i]), stream.q_world_sensor[i], np.array([np.nan, 0.0, 9.8]))
    msgs = [m for m in messages_from_recording(rec) if not (isinstance(m, ImuMessage) and m.sensor == "l_wrist" and m.stamp_ns == stream.stamps_ns[i])]
    at = next(k for k, m in enumerate(msgs) if m.stamp_ns >= stream.stamps_ns[i])
    with caplog.at_level(logging.WARNING):
        frames = frames_of(FrameAssembler(rec.rig), msgs[:at] + [bad] + msgs[at:])
    assert any("not a finite 3-vector" in r.message for r in caplog.records)
    owner = next(f for f in frames if f.stamp_ns >= stream.stamps_ns[i])
    assert stream.stamps_ns[i] not in owner.specific_force["l_wrist"][0]
    assert "l_wrist" in owner.R_world_sensor


# ------------------------------------------------------------------ wild headset poses

SPIKES = ((40, (3.0, 0.0, 0.0)), (80, (0.0, 0.0, 1e6)))
"""Headset poses moved far off (a tracker's glitch), by pose index: 3 m sideways, 1000 km up."""


def with_headset_moved(rec, moves):
    p = rec.headset.p_world_head.copy()
    for i, d in moves:
        p[i] += d
    return dataclasses.replace(rec, headset=dataclasses.replace(rec.headset, p_world_head=p))


def test_an_implausible_headset_pose_is_dropped_with_a_warning(rec, caplog):
    assembler = FrameAssembler(rec.rig)
    with caplog.at_level(logging.WARNING, logger="egograph.solvers.framing"):
        frames = frames_of(assembler, messages_from_recording(with_headset_moved(rec, SPIKES)))
    good = frames_of(FrameAssembler(rec.rig), messages_from_recording(rec))
    assert assembler.counts.implausible == len(SPIKES)
    assert sum("(implausible)" in r.message for r in caplog.records) == len(SPIKES)
    wild = {int(rec.headset.stamps_ns[i]) for i, _ in SPIKES}
    assert [f.stamp_ns for f in frames] == [f.stamp_ns for f in good]  # the frames stay, without a headset pose
    for f, g in zip(frames, good):
        if f.stamp_ns in wild:
            assert f.T_world_head is None
        elif g.T_world_head is not None:
            np.testing.assert_array_equal(f.T_world_head, g.T_world_head)


def test_a_relocalised_tracker_is_followed_after_a_run_of_agreeing_poses(rec, caplog):
    from egograph.solvers.problem import HeadsetGateConfig

    n = HeadsetGateConfig().spike_poses
    moved = rec.headset.p_world_head + np.where(np.arange(len(rec.headset.stamps_ns))[:, None] >= 100, [2.0, 0.0, 0.0], 0.0)
    stepped = dataclasses.replace(rec, headset=dataclasses.replace(rec.headset, p_world_head=moved))
    assembler = FrameAssembler(rec.rig)
    with caplog.at_level(logging.WARNING, logger="egograph.solvers.framing"):
        frames = frames_of(assembler, messages_from_recording(stepped))
    assert assembler.counts.implausible == n  # the first n poses after the step, then the step is taken
    assert sum("relocalisation" in r.message for r in caplog.records) == 1
    by_stamp = {f.stamp_ns: f for f in frames}
    for i in range(100 + n, len(moved)):
        np.testing.assert_allclose(by_stamp[int(rec.headset.stamps_ns[i])].T_world_head[:3, 3], moved[i])


def first_seconds(rec, seconds):
    """``rec``'s device streams cut to their first ``seconds`` (the truth kept whole)."""

    def cut(stream):
        keep = (stream.stamps_ns - rec.headset.stamps_ns[0]) * 1e-9 < seconds
        arrays = {f.name: getattr(stream, f.name) for f in dataclasses.fields(stream)}
        return dataclasses.replace(stream, **{k: v[keep] for k, v in arrays.items() if isinstance(v, np.ndarray)})

    return dataclasses.replace(
        rec, headset=cut(rec.headset), keypoints={k: cut(v) for k, v in rec.keypoints.items()},
        imus={k: cut(v) for k, v in rec.imus.items()},
    )


def test_streaming_is_not_carried_away_by_wild_headset_poses(rec):
    """Without the gate the 1000 km pose took the body with it (causal MPJPE
    6.9e5 cm, seed 0). Measured (the first 4 s): causal 4.37 cm clean, 4.39
    with these poses; smoothed 4.05 and 4.07 (seed 0: 3.07, 3.07; 2.78, 2.79)."""
    from egograph.eval.metrics import evaluate
    from egograph.solvers.fixed_lag import FixedLagConfig
    from egograph.solvers.replay import stream_recording

    rec = first_seconds(rec, 4.0)
    clean, clean_smoothed, _ = stream_recording(rec, FixedLagConfig(lag_s=1.0))
    causal, smoothed, stats = stream_recording(with_headset_moved(rec, SPIKES), FixedLagConfig(lag_s=1.0))
    assert stats.dropped_messages["implausible"] == len(SPIKES) and stats.recoveries == 0

    def mpjpe(est):
        return evaluate(rec.truth, est, scene=rec.scene)["mpjpe_cm"]

    assert mpjpe(causal) < mpjpe(clean) + 0.5, (mpjpe(causal), mpjpe(clean))
    assert mpjpe(smoothed) < mpjpe(clean_smoothed) + 0.5, (mpjpe(smoothed), mpjpe(clean_smoothed))
