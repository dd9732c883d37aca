"""The streaming fixed-lag estimator: causal, bounded, survives failures.

Accuracy bounds are regression bounds with margin on short procedural
clips; latency and long-stream memory are measured by ``egograph bench``
and ``egograph stream --stats``, not asserted here.
"""

import dataclasses
import logging

import gtsam
import numpy as np
import pytest

from egograph import keys
from egograph.eval.metrics import evaluate
from egograph.messages import messages_from_recording
from egograph.sim.profile import ClockProfile, load_profile
from egograph.sim.simulate import load_motion, simulate
from egograph.solvers.fixed_lag import FixedLagConfig, FixedLagEstimator
from egograph.solvers.graph import enable_learned_prior
from egograph.solvers.replay import stream_recording

SECONDS = 4.0
"""Device streams are cut to the first seconds of the 8 s procedural clip
(the truth is kept whole: evaluation matches frames by stamp)."""


@pytest.fixture(scope="module")
def rec():
    full = simulate(load_motion("procedural:8"), load_profile(None), seed=0)
    return first_seconds(full, SECONDS)


def first_seconds(rec, seconds):
    t0 = rec.headset.stamps_ns[0]

    def cut(stream):
        keep = (stream.stamps_ns - t0) * 1e-9 < seconds
        fields = {f.name: getattr(stream, f.name) for f in dataclasses.fields(stream)}
        return dataclasses.replace(stream, **{k: v[keep] for k, v in fields.items() if isinstance(v, np.ndarray)})

    return dataclasses.replace(
        rec,
        headset=cut(rec.headset),
        keypoints={k: cut(v) for k, v in rec.keypoints.items()},
        imus={k: cut(v) for k, v in rec.imus.items()},
    )


@pytest.fixture(scope="module")
def streamed(rec):
    return stream_recording(rec, FixedLagConfig(lag_s=1.0))


def mpjpe(rec, est) -> float:
    return evaluate(rec.truth, est, scene=rec.scene)["mpjpe_cm"]


def test_stream_outputs_every_frame_causally_and_smoothed(rec, streamed):
    causal, smoothed, stats = streamed
    n = len(np.unique(np.concatenate([rec.headset.stamps_ns] + [k.stamps_ns for k in rec.keypoints.values()])))
    assert stats.frames == n and len(causal.stamps_ns) == n and len(smoothed.stamps_ns) == n
    assert stats.recoveries == 0 and stats.skipped == 0
    assert causal.imu_mountings["l_wrist"].shape == (n, 4)
    assert mpjpe(rec, causal) < 8.0
    # the window's smoothing improves on the causal estimate
    assert mpjpe(rec, smoothed) < mpjpe(rec, causal)
    assert stats.latency_ms["median"] > 0


def test_the_newest_frame_is_relinearised_until_its_step_is_small(rec, streamed):
    """``step_tolerance`` ends an update's Gauss-Newton iterations once a step
    is small against the damping: by default some frames stop before the
    most and none runs past it; with 0 every frame runs to ``iterations``,
    with a tolerance no step fails every frame stops after one."""
    _, _, stats = streamed
    assert 1.0 < stats.relinearisations < FixedLagConfig().iterations
    short = first_seconds(rec, 1.0)
    for tolerance, expected in ((0.0, 3.0), (1e9, 1.0)):
        _, _, s = stream_recording(short, FixedLagConfig(lag_s=1.0, iterations=3, step_tolerance=tolerance))
        assert s.relinearisations == expected
    with pytest.raises(ValueError, match="step_tolerance"):
        FixedLagConfig(step_tolerance=-1.0)


def test_the_estimator_loads_the_compiled_kernels_before_its_first_frame(rec):
    """Numba's runtime loads on a process's first compiled call (about 0.5 s):
    making the estimator does it, so the stream's first frame does not."""
    import numba

    from egograph.factors.core import _used_columns

    FixedLagEstimator(rec.rig, None, FixedLagConfig(), rec.scene)
    warm = (numba.types.Array(numba.float64, 3, "C"), numba.types.Array(numba.int64, 2, "C"))
    assert warm in _used_columns.signatures


def test_isam2_and_batch_backends_agree_when_the_lag_covers_the_clip(rec):
    short = first_seconds(rec, 1.0)
    whole = 10.0
    c1, s1, _ = stream_recording(short, FixedLagConfig(lag_s=whole, backend="isam2"))
    c2, s2, _ = stream_recording(short, FixedLagConfig(lag_s=whole, backend="batch"))
    # the same linear containers, eliminated incrementally or in batch
    np.testing.assert_allclose(c1.keypoints, c2.keypoints, atol=1e-4)
    np.testing.assert_allclose(s1.keypoints, s2.keypoints, atol=1e-4)
    assert mpjpe(rec, s1) <= mpjpe(rec, c1) + 0.1


def test_static_keys_survive_ten_times_the_lag(rec):
    lag = 0.2
    est = FixedLagEstimator(rec.rig, None, FixedLagConfig(lag_s=lag))
    first_stamp = None
    for m in messages_from_recording(dataclasses.replace(rec, truth=None)):
        out = est.push(m)
        if out is not None:
            first_stamp = first_stamp or out.newest.stamp_ns
            last = out.newest.stamp_ns
    assert (last - first_stamp) * 1e-9 > 10 * lag
    stamps = est._smoother.timestamps()
    for k in [keys.lengths()] + [keys.imu_calibration(i) for i in range(len(rec.rig.imus))]:
        assert k in stamps
    frames_alive = [k for k in stamps if gtsam.Symbol(k).chr() == gtsam.Symbol(keys.config(0)).chr()]
    assert 0 < len(frames_alive) <= int(lag * 30) + 2  # the window stays bounded
    assert est.recoveries == 0


def test_a_failed_update_rebuilds_the_window_and_the_stream_goes_on(rec, caplog):
    est = FixedLagEstimator(rec.rig, None, FixedLagConfig(lag_s=1.0))
    outputs = []
    messages = list(messages_from_recording(dataclasses.replace(rec, truth=None)))
    provoked = False
    with caplog.at_level(logging.WARNING, logger="egograph.solvers.fixed_lag"):
        for m in messages:
            out = est.push(m)
            if out is not None:
                outputs.append(out)
                if len(outputs) == 30 and not provoked:
                    # real GTSAM state the estimator did not make: every
                    # frame is marginalised behind its back (keys left behind)
                    far = 1e6
                    est._smoother.update(gtsam.NonlinearFactorGraph(), gtsam.Values(),
                                         {k: far for k in est._static_keys()}, [])
                    provoked = True
    assert est.recoveries >= 1
    # one warning line per recovery, with GTSAM's cause, and no error
    rebuilt = [r for r in caplog.records if "rebuilding the window" in r.getMessage()]
    assert len(rebuilt) == est.recoveries and all(r.levelno == logging.WARNING for r in rebuilt)
    assert all("\n" not in r.getMessage() and "RuntimeError: " in r.getMessage() for r in rebuilt)
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(outputs) == len({o.newest.frame for o in outputs}) >= 100
    late = [o for o in outputs[40:] if not o.newest.predicted]
    assert late, "frames after the restart are solved again"
    err = np.mean([np.linalg.norm(o.newest.keypoints - rec.truth.keypoints[o.newest.frame], axis=-1).mean() for o in late])
    assert err < 0.08


def test_a_stream_that_starts_with_nothing_in_view_recovers_when_the_body_appears(rec):
    blind_s = 1.0
    t0 = rec.headset.stamps_ns[0]

    def hide(kp):
        early = (kp.stamps_ns - t0) * 1e-9 < blind_s
        return dataclasses.replace(
            kp,
            pixels=np.where(early[:, None, None], np.nan, kp.pixels),
            depth=np.where(early[:, None], np.nan, kp.depth),
            confidence=np.where(early[:, None], 0.0, kp.confidence),
            visible=np.where(early[:, None], False, kp.visible),
        )

    looking_up = dataclasses.replace(rec, keypoints={k: hide(v) for k, v in rec.keypoints.items()})
    causal, _, stats = stream_recording(looking_up, FixedLagConfig())
    assert stats.recoveries == 0
    t = (causal.stamps_ns - t0) * 1e-9
    n = len(t)
    err = np.linalg.norm(causal.keypoints - rec.truth.keypoints[:n], axis=-1).mean(axis=1)
    blind, late = err[(t > 0.3) & (t < blind_s)].mean(), err[t > blind_s + 1.5].mean()
    # measured 2026-12-12: 19.7 cm blind, 7-9 cm 1.5 s after (5-6 cm when seen throughout)
    assert late < 0.6 * blind and late < 0.10, (blind, late)


def test_a_stream_whose_first_camera_frames_are_missing_starts_on_the_headset_and_imus(rec):
    """Cameras that drop their frames (the realistic profile's frame_drop_rate):
    a window with no camera frame at all, while the rig has cameras, sees
    no segment, so the IMU calibrations are held, not informed."""
    t0 = rec.headset.stamps_ns[0]

    def drop_first(kp, seconds=0.2):
        keep = (kp.stamps_ns - t0) * 1e-9 >= seconds
        fields = {f.name: getattr(kp, f.name) for f in dataclasses.fields(kp)}
        return dataclasses.replace(kp, **{k: v[keep] for k, v in fields.items() if isinstance(v, np.ndarray)})

    dropped = dataclasses.replace(rec, keypoints={k: drop_first(v) for k, v in rec.keypoints.items()})
    causal, _, stats = stream_recording(dropped, FixedLagConfig(lag_s=1.0))
    assert stats.recoveries == 0 and len(causal.stamps_ns) == len(rec.headset.stamps_ns)
    assert mpjpe(rec, causal) < 1.5 * mpjpe(rec, stream_recording(rec, FixedLagConfig(lag_s=1.0))[0])


def test_config_is_validated():
    with pytest.raises(ValueError, match="backend"):
        FixedLagConfig(backend="kalman")
    with pytest.raises(ValueError, match="lag"):
        FixedLagConfig(lag_s=0.0)


def test_causal_estimate_with_per_frame_calibration_round_trips_through_mcap(rec, streamed, tmp_path):
    from egograph.io.mcap import read_recording, write_recording

    causal = streamed[0]
    path = tmp_path / "stream.mcap"
    write_recording(path, dataclasses.replace(rec, truth=None, estimate=causal))
    back = read_recording(path).estimate
    for name, q in causal.imu_mountings.items():
        assert back.imu_mountings[name].shape == q.shape == (len(causal.stamps_ns), 4)
        np.testing.assert_allclose(back.imu_mountings[name], q, atol=1e-9)
    np.testing.assert_allclose(back.keypoints, causal.keypoints, atol=1e-9)


def test_skipped_frames_output_the_prediction_and_never_enter_the_window(rec):
    est = FixedLagEstimator(rec.rig, None, FixedLagConfig())
    outputs = []
    for m in messages_from_recording(dataclasses.replace(rec, truth=None)):
        out = est.push(m, skip=len(outputs) % 3 == 2)  # drop every third frame's work
        if out is not None:
            outputs.append(out)
    skipped = [o for o in outputs if o.newest.predicted]
    assert est.skipped == len(skipped) > 0
    alive = {f.index for f in est._frames}
    assert not alive & {o.newest.frame for o in skipped}
    solved = [o for o in outputs[60:] if not o.newest.predicted]
    err = np.mean([np.linalg.norm(o.newest.keypoints - rec.truth.keypoints[o.newest.frame], axis=-1).mean() for o in solved])
    assert err < 0.10


def test_accelerometers_enter_the_window_when_enabled(rec):
    from egograph.factors.imu_acceleration import ImuAccelerationConfig
    from egograph.solvers.fixed_lag import CAUSAL_CONTACTS, CAUSAL_SMOOTHNESS
    from egograph.solvers.graph import FactorsConfig

    factors = FactorsConfig(smoothness=CAUSAL_SMOOTHNESS, contacts=CAUSAL_CONTACTS, imu_acceleration=ImuAccelerationConfig())
    est = FixedLagEstimator(rec.rig, None, FixedLagConfig(factors=factors))
    outputs = 0
    for m in messages_from_recording(dataclasses.replace(rec, truth=None)):
        if est.push(m) is not None:
            outputs += 1
            if outputs == 5:
                break
    acc = [lin for lin in est.last_linearizations if lin.family == "imu_acceleration"]
    assert len(acc) == len(rec.rig.imus)
    newest = est._frames[-1].index
    for lin in acc:
        np.testing.assert_array_equal(lin.frames, [[newest - 2, newest - 1, newest]])
        assert set(lin.jacobians) == {"frame0", "frame1", "frame2", "lengths", "calibration"}
    assert FixedLagConfig().factors.imu_acceleration is None  # off by default (FixedLagConfig docstring)


def test_a_gap_longer_than_the_lag_links_no_marginalised_frame(rec):
    """Two passes of the clip 1.5 s apart (lag 1 s): the first frame after the
    gap must not be tied to frames the same update marginalises (GTSAM:
    'key does not exist'), so no recovery is needed."""
    from egograph.solvers.replay import looped_messages

    est = FixedLagEstimator(rec.rig, None, FixedLagConfig(lag_s=1.0))
    duration = 2 * SECONDS + 1.0
    outputs = [out for _, m in looped_messages([rec], duration, gap_s=1.5) if (out := est.push(m)) is not None]
    assert est.recoveries == 0
    stamps = np.array([o.newest.stamp_ns for o in outputs])
    assert np.max(np.diff(stamps)) * 1e-9 > 1.4  # the gap is in the stream


def test_soak_loops_the_recordings_and_reports_memory(rec):
    from egograph.solvers.replay import soak

    stats = soak([rec, rec], 2 * SECONDS + 0.5, sample_every_s=1.0)
    assert stats.passes == 2 and stats.recoveries == 0 and stats.skipped == 0
    n = len(np.unique(np.concatenate([rec.headset.stamps_ns] + [k.stamps_ns for k in rec.keypoints.values()])))
    assert n + 1 <= stats.frames <= 2 * n
    assert stats.stream_s == pytest.approx(2 * SECONDS + 0.5, abs=0.1)
    assert len(stats.rss_mb) >= 8 and all(mb > 0 for _, mb in stats.rss_mb)
    assert stats.latency_ms["median"] > 0


def test_gaps_longer_than_the_lag_leave_nothing_behind_in_the_smoother(rec):
    """Each gap closes the window; the smoother does not collect one more
    factor on the static unknowns per gap (it did: 222 MB over 699 gaps)."""
    from egograph.solvers.replay import looped_messages

    est = FixedLagEstimator(rec.rig, None, FixedLagConfig(lag_s=1.0))
    counts = {}
    for n, m in looped_messages([rec], 4 * (SECONDS + 1.5) - 0.5, gap_s=1.5):
        if est.push(m) is not None:
            factors = est._smoother.getFactors()
            counts[n] = sum(1 for i in range(factors.size()) if factors.at(i) is not None)
    assert sorted(counts) == [0, 1, 2, 3] and est.recoveries == 0
    assert counts[3] <= counts[1] + 1, counts


def test_an_unseen_walking_foot_is_not_pinned_behind_the_body():
    """The Bandai walk: no camera sees the left leg. Held at the last pose as
    each frame's prediction, with contact inferred from the estimate's sole
    speeds alone, the unseen foot looked planted, the contact term pinned it
    and the body walked away from it (measured: left ankle 38.5 cm off
    causally; 14.3 with the prediction turned by the IMUs and the ankle
    IMU's stillness deciding contact, 14.1 with the stillness alone, 17.1
    with the turned prediction alone; 2026-12-25, the stream's contact
    velocity sigma 0.1, the held variant's the offline 0.05: 14.2 now, 34.4
    held; with up to six relinearisations per frame: 14.1 now, 29.5 held).
    Without the learned prior, which fills in the unseen leg itself (the
    held variant 28.9 cm with it)."""
    from conftest import MOCAP_DIR, PROFILE, require
    from egograph.body import skeleton as sk
    from egograph.factors.contacts import ContactConfig
    from egograph.recording import VISIBLE

    clip = simulate(load_motion(str(require(MOCAP_DIR / "dataset-1_walk_normal_001.bvh"))), load_profile(require(PROFILE)), seed=0)
    ankle = sk.KEYPOINTS.index("l_ankle")
    assert all(np.mean(v[:, ankle] == VISIBLE) < 0.05 for v in clip.truth.visibility.values())

    def ankle_error_m(config):
        causal, _, _ = stream_recording(dataclasses.replace(clip, truth=None), config)
        n = min(len(causal.keypoints), len(clip.truth.keypoints))
        return float(np.mean(np.linalg.norm(causal.keypoints[:n, ankle] - clip.truth.keypoints[:n, ankle], axis=-1)))

    default = enable_learned_prior(FixedLagConfig(lag_s=1.0), False)
    held = dataclasses.replace(
        default, prediction_follows_imus=False, factors=dataclasses.replace(default.factors, contacts=ContactConfig())
    )
    now, pinned = ankle_error_m(default), ankle_error_m(held)
    assert now < 0.20 and pinned > 0.25, (now, pinned)


def test_the_prediction_turns_each_imu_segment_as_its_imu_turned(rec):
    from egograph import lie
    from egograph.body import skeleton as sk
    from egograph.body.model import BodyModel
    from egograph.solvers.fixed_lag import _world_rotation
    from egograph.solvers.framing import FrameMeasurements

    est = FixedLagEstimator(rec.rig, None, FixedLagConfig(lag_s=1.0))
    mount = lie.so3_exp(np.array([0.1, -0.2, 0.15]))
    est._calib_anchor = dataclasses.replace(est._calib_anchor, R_seg_imu=np.stack([mount] * len(rec.rig.imus)))
    rng = np.random.default_rng(3)
    T = np.eye(4)
    R = lie.so3_exp(rng.normal(scale=0.3, size=(sk.NUM_BONES, 3)))
    sensor = lie.so3_exp(np.array([0.3, 0.4, -0.2]))
    turn = lie.so3_exp(np.array([0.0, 0.5, 0.1]))  # the sensor turns about its own axes
    before = FrameMeasurements(0, R_world_sensor={"l_ankle": sensor, "r_wrist": sensor})
    now = FrameMeasurements(1, R_world_sensor={"l_ankle": sensor @ turn})  # r_wrist: no new sample
    T2, R2 = est._turned_with_imus(T, R, before, now)
    shank, foot, thigh = sk.SEGMENT_INDEX["l_shank"], sk.SEGMENT_INDEX["l_foot"], sk.SEGMENT_INDEX["l_thigh"]
    # the shank turned as the sensor did, seen through the mounting; its parent stayed, its child came along
    np.testing.assert_allclose(_world_rotation(T2, R2, shank), _world_rotation(T, R, shank) @ mount @ turn @ mount.T, atol=1e-12)
    np.testing.assert_allclose(_world_rotation(T2, R2, thigh), _world_rotation(T, R, thigh), atol=1e-12)
    np.testing.assert_allclose(R2[foot - 1], R[foot - 1])
    changed = np.nonzero(np.any(np.abs(R2 - R) > 0, axis=(1, 2)))[0] + 1
    assert changed.tolist() == [shank]  # the wrist IMU had no new sample
    kin = BodyModel.template().forward_kinematics(T2[None], R2[None])
    np.testing.assert_allclose(kin.R_world_seg[0, shank], _world_rotation(T2, R2, shank), atol=1e-12)
    held = FixedLagEstimator(rec.rig, None, FixedLagConfig(lag_s=1.0, prediction_follows_imus=False))
    T3, R3 = held._turned_with_imus(T, R, before, now)
    np.testing.assert_array_equal(R3, R)


def test_the_motion_prior_follows_the_frame_it_was_predicted_from(rec):
    from egograph.body.model import NV
    from egograph.solvers.fixed_lag import _Frame
    from egograph.solvers.framing import FrameMeasurements

    est = FixedLagEstimator(rec.rig, None, FixedLagConfig(lag_s=1.0))
    rng = np.random.default_rng(5)
    frame = _Frame(7, 0, np.eye(4), np.tile(np.eye(3), (23, 1, 1)), FrameMeasurements(0))
    delta0 = rng.normal(scale=0.1, size=NV)  # the source frame's increment when frame 7 was predicted from it
    frame.predicted_from = (6, delta0)
    between, anchor = est._prediction_priors(frame, False, {5, 6})
    assert isinstance(between, gtsam.BetweenFactorVector) and list(between.keys()) == [keys.config(6), keys.config(7)]
    assert isinstance(anchor, gtsam.PriorFactorVector) and list(anchor.keys()) == [keys.config(7)]
    moved = rng.normal(scale=0.05, size=NV)  # the window smoothed the source frame since
    values = gtsam.Values()
    values.insert(keys.config(6), delta0 + moved)
    values.insert(keys.config(7), moved)
    assert between.error(values) < 1e-20  # the prior moved with it ...
    assert anchor.error(values) > 0.01  # ... the weaker one stays at the prediction
    values.update(keys.config(7), np.zeros(NV))
    assert between.error(values) > 0.01

    # the source frame leaving the window at this update, or the window's first frame: at the anchor only
    (alone,) = est._prediction_priors(frame, False, {5})
    assert isinstance(alone, gtsam.PriorFactorVector) and list(alone.keys()) == [keys.config(7)]
    (first,) = est._prediction_priors(frame, True, {5, 6})
    assert isinstance(first, gtsam.PriorFactorVector)
    no_anchor = FixedLagEstimator(rec.rig, None, FixedLagConfig(lag_s=1.0, anchor_sigma=None))
    assert [type(f) for f in no_anchor._prediction_priors(frame, False, {6})] == [gtsam.BetweenFactorVector]


def imus_shifted(rec, shift_ns):
    """``rec`` with every IMU's stamps shifted by ``shift_ns`` (off the camera frames' grid)."""
    return dataclasses.replace(
        rec, imus={k: dataclasses.replace(v, stamps_ns=v.stamps_ns + np.int64(shift_ns)) for k, v in rec.imus.items()}
    )


def test_imus_off_the_camera_grid_stream_without_a_recovery(rec, streamed, caplog):
    """Every IMU 5 ms after the camera frames: the first frame has no IMU
    sample, and the calibration keys, in the smoother from the first update,
    got no prior from it; the next update (the first IMU factors on them) was
    an indeterminate system, logged as a dozen lines of GTSAM's advice at
    ERROR, and a recovery. Measured (this 4 s clip, seed 0): causal MPJPE
    3.07 cm on the grid, 3.15 off it (3.11 with the recovery before the
    fix); 20 ms off, 3.26."""
    off = imus_shifted(rec, 5_000_000)
    first_frame = min(rec.headset.stamps_ns[0], *(k.stamps_ns[0] for k in rec.keypoints.values()))
    assert all(s.stamps_ns[0] > first_frame for s in off.imus.values())
    with caplog.at_level(logging.WARNING, logger="egograph.solvers"):
        causal, _, stats = stream_recording(off, FixedLagConfig(lag_s=1.0))
    assert stats.recoveries == 0
    assert not [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING and r.name.startswith("egograph.solvers")]
    assert mpjpe(rec, causal) < mpjpe(rec, streamed[0]) + 0.5


def test_the_stream_learns_a_clock_offset_from_the_frames_that_see_the_limb():
    """IMU stamps 20 ms ahead of the cameras: by the end of the 8 s clip the
    wrists' offsets are within a few ms (measured: 19.09 and 21.02 ms). The
    ankles learn their clocks only in the few frames that see the shank
    whole (measured: -30.9 and -27.9 ms; -7.1 and 1.6 before their
    mountings learned on the slow frames), so they are not asserted; their
    headings learn on every frame and their mountings on the slow ones,
    which takes the headings nearer the truth (measured 3.1 and 4.7 deg
    off) than learning only where seen (17.1 and 18.9)."""
    profile = dataclasses.replace(load_profile(None), clocks=ClockProfile(imu_offset_s=(0.02, 0.02)))
    rec = simulate(load_motion("procedural:8"), profile, seed=0)
    causal, _, stats = stream_recording(rec, FixedLagConfig(lag_s=1.0))
    assert stats.recoveries == 0
    for wrist in ("l_wrist", "r_wrist"):
        assert abs(causal.imu_clock_offsets[wrist][-1] - 0.02) < 0.005, (wrist, causal.imu_clock_offsets[wrist][-1])
    default = FixedLagConfig(lag_s=1.0)
    seen_only = dataclasses.replace(
        default, factors=dataclasses.replace(default.factors, headings_on_every_frame=(), mountings_on_every_frame=())
    )
    gated, _, _ = stream_recording(rec, seen_only)
    for ankle in ("l_ankle", "r_ankle"):
        truth = np.degrees(rec.truth.imu_heading_offsets[ankle][-1])
        error = abs(np.degrees(causal.imu_heading_offsets[ankle][-1]) - truth)
        assert error < abs(np.degrees(gated.imu_heading_offsets[ankle][-1]) - truth) - 3.0, (ankle, error)


def test_the_shanks_mountings_learn_on_slow_unseen_frames_with_the_learned_prior_only(rec):
    """Without the prior nothing but the posture prior holds a leg's turn
    about itself, and mountings learned on unseen frames ran off (the
    realistic profile's stream 5.80 -> 6.21 cm): the estimator then keeps
    every mounting to the frames that see its segment."""
    from egograph.solvers.fixed_lag import MOUNTINGS_ON_EVERY_FRAME

    with_prior = FixedLagEstimator(rec.rig, config=FixedLagConfig(lag_s=1.0), scene=rec.scene)
    assert with_prior.config.factors.mountings_on_every_frame == MOUNTINGS_ON_EVERY_FRAME == ("l_shank", "r_shank")
    without = FixedLagEstimator(rec.rig, config=enable_learned_prior(FixedLagConfig(lag_s=1.0), False), scene=rec.scene)
    assert without.config.factors.mountings_on_every_frame == ()
    assert without.config.factors.headings_on_every_frame == with_prior.config.factors.headings_on_every_frame


def test_a_failure_is_named_in_one_line():
    from egograph.solvers.fixed_lag import failure_cause

    graph = gtsam.NonlinearFactorGraph()  # b1 - b0 = 1, and nothing fixes b0: indeterminate
    graph.push_back(gtsam.BetweenFactorVector(keys.config(0), keys.config(1), np.ones(1), gtsam.noiseModel.Unit.Create(1)))
    values = gtsam.Values()
    values.insert(keys.config(0), np.zeros(1))
    values.insert(keys.config(1), np.zeros(1))
    with pytest.raises(RuntimeError) as caught:
        gtsam.GaussNewtonOptimizer(graph, values).optimize()
    assert len(str(caught.value).strip().splitlines()) > 5  # GTSAM's own message
    cause = failure_cause(caught.value)
    assert "\n" not in cause and cause.startswith("RuntimeError: Indeterminate linear system") and "(Symbol: b" in cause
    assert failure_cause(ValueError("")) == "ValueError"
