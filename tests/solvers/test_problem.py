"""Aligning a recording's streams to the estimator's frames, and the
smoother's survival of degraded input (gaps, frames without detections)."""

import dataclasses

import numpy as np
import pytest

from egograph.eval.metrics import evaluate
from egograph import lie
from egograph.recording import HeadsetStream, ImuPlacement, ImuStream, KeypointStream
from egograph.sim.profile import load_profile
from egograph.sim.simulate import load_motion, simulate
from egograph.solvers.batch import BatchConfig, smooth
from egograph.solvers.problem import HeadsetGateConfig, ProblemError, build_problem, check_anchored, headset_rates

FAST = BatchConfig(max_iterations=3, progress=False)
"""Few iterations: these tests check that smoothing runs and stays finite, not its accuracy."""

GAP = slice(100, 130)
"""30 camera frames (1 s at 30 Hz) dropped from both cameras and the headset."""

SILENT_FRAME = 120
"""A frame at which neither camera reports any keypoint."""


@pytest.fixture(scope="module")
def rec():
    """8 s of procedural motion on the default egovip profile (with truth)."""
    return simulate(load_motion("procedural:8"), load_profile(None), seed=0)


def blind(rec):
    """The recording as an estimator may see it: no truth."""
    return dataclasses.replace(rec, truth=None, estimate=None)


def _keep_keypoints(kp: KeypointStream, keep: np.ndarray) -> KeypointStream:
    return KeypointStream(kp.camera, kp.stamps_ns[keep], kp.pixels[keep], kp.depth[keep], kp.confidence[keep], kp.visible[keep])


def without_stamps(rec, drop_ns: np.ndarray):
    """``rec`` (truth removed) with the camera frames and headset poses at ``drop_ns`` removed."""
    keypoints = {name: _keep_keypoints(kp, ~np.isin(kp.stamps_ns, drop_ns)) for name, kp in rec.keypoints.items()}
    h = rec.headset
    keep = ~np.isin(h.stamps_ns, drop_ns)
    headset = HeadsetStream(h.stamps_ns[keep], h.p_world_head[keep], h.q_world_head[keep])
    return dataclasses.replace(blind(rec), keypoints=keypoints, headset=headset)


def silenced(rec, frame: int):
    """``rec`` (truth removed) with no keypoint reported at camera frame ``frame`` by any camera."""
    keypoints = {}
    for name, kp in rec.keypoints.items():
        visible, pixels, depth, confidence = kp.visible.copy(), kp.pixels.copy(), kp.depth.copy(), kp.confidence.copy()
        visible[frame] = False
        pixels[frame] = np.nan
        depth[frame] = np.nan
        confidence[frame] = 0.0
        keypoints[name] = KeypointStream(kp.camera, kp.stamps_ns, pixels, depth, confidence, visible)
    return dataclasses.replace(blind(rec), keypoints=keypoints)


# ------------------------------------------------------------------ alignment


def test_build_problem_aligns_streams(rec):
    problem = build_problem(blind(rec))
    stamps = rec.keypoints["left"].stamps_ns
    np.testing.assert_array_equal(problem.stamps_ns, stamps)  # frames = camera frames
    assert problem.stamps_ns.dtype == np.int64
    np.testing.assert_allclose(problem.dt_s, 1.0 / 30.0, rtol=1e-6)
    assert [c.camera.name for c in problem.cameras] == list(rec.keypoints)
    for cam, kp in zip(problem.cameras, rec.keypoints.values()):
        np.testing.assert_array_equal(problem.stamps_ns[cam.frames], kp.stamps_ns)
        assert cam.pixels.shape == (len(cam.frames), 15, 2) and cam.visible.dtype == bool
    # headset poses sit on the frames of their own stamps (dropouts leave frames out)
    np.testing.assert_array_equal(problem.stamps_ns[problem.headset_frames], rec.headset.stamps_ns)
    assert problem.T_world_head.shape == (len(rec.headset.stamps_ns), 4, 4)
    # each IMU: nearest sample within half its period, one per frame at most
    assert [imu.name for imu in problem.imus] == [p.name for p in rec.rig.imus]
    for imu in problem.imus:
        stream = rec.imus[imu.name]
        assert len(np.unique(imu.frames)) == len(imu.frames) >= problem.num_frames - 2
        assert imu.R_world_sensor.shape == (len(imu.frames), 3, 3)
        period = np.median(np.diff(stream.stamps_ns))
        nearest = np.min(np.abs(stream.stamps_ns[None] - problem.stamps_ns[imu.frames, None]), axis=1)
        assert np.all(nearest <= period // 2)


def test_build_problem_reads_no_truth(rec):
    """Same problem with and without the truth in the recording."""
    with_truth, without = build_problem(rec), build_problem(blind(rec))
    np.testing.assert_array_equal(with_truth.stamps_ns, without.stamps_ns)
    np.testing.assert_array_equal(with_truth.T_world_head, without.T_world_head)


def test_nothing_anchors_the_body(rec):
    with pytest.raises(ProblemError, match="neither camera keypoints nor headset"):
        build_problem(dataclasses.replace(blind(rec), keypoints={}, headset=None))


def test_cameras_without_the_headset_are_refused(rec):
    """The cameras see the body from the head: without the head tracking the
    body's place in the world is undetermined (it gave 165 cm MPJPE)."""
    h = rec.headset
    empty = HeadsetStream(h.stamps_ns[:0], h.p_world_head[:0], h.q_world_head[:0])
    for headset in (None, empty):
        cameras_only = dataclasses.replace(blind(rec), headset=headset)
        with pytest.raises(ProblemError, match="camera keypoints but no headset poses.*undetermined"):
            check_anchored(cameras_only)  # what a stream calls before its first message
        with pytest.raises(ProblemError, match="camera keypoints but no headset poses"):
            build_problem(cameras_only)
    check_anchored(blind(rec))


def imu_only(rec):
    """``rec`` (truth removed) without cameras and headset, plus a pelvis IMU
    that reports the true pelvis orientation at the truth's 30 Hz stamps."""
    pelvis = rec.truth.segment_names.index("pelvis")
    stamps = rec.truth.stamps_ns
    q = rec.truth.q_world_segment[:, pelvis]
    zeros = np.zeros((len(stamps), 3))
    stream = ImuStream("pelvis_imu", stamps, q, zeros + [0.0, 0.0, 9.81], zeros)
    rig = dataclasses.replace(rec.rig, imus=rec.rig.imus + (ImuPlacement("pelvis_imu", "pelvis", 0.0),))
    return dataclasses.replace(blind(rec), rig=rig, keypoints={}, headset=None, imus={**rec.imus, "pelvis_imu": stream})


def test_imu_only_recording_runs_on_the_root_imu_clock(rec):
    problem = build_problem(imu_only(rec))
    np.testing.assert_array_equal(problem.stamps_ns, rec.truth.stamps_ns)  # the pelvis IMU's stamps
    assert problem.cameras == () and len(problem.headset_frames) == 0
    assert [imu.name for imu in problem.imus] == [p.name for p in rec.rig.imus] + ["pelvis_imu"]
    assert all(len(imu.frames) > 0.9 * problem.num_frames for imu in problem.imus)  # 60 Hz IMUs: a sample near almost every frame


def test_imu_only_first_guess_follows_the_imus_and_stands_on_the_floor(rec):
    from egograph.body.model import BodyModel
    from egograph.factors.contacts import sole_points_local
    from egograph.factors.headset import HeadsetConfig
    from egograph.solvers.initialise import initialise

    problem = build_problem(imu_only(rec))
    state = initialise(problem, HeadsetConfig())
    root = problem.imus[-1]
    # the root turns exactly as its IMU says (nominal mounting, heading 0)
    np.testing.assert_allclose(state.T_world_pelvis[:, :3, :3], root.R_world_sensor, atol=1e-9)
    assert np.all(np.isfinite(state.T_world_pelvis)) and np.all(np.isfinite(state.R_local))
    # every IMU's segment follows it, up to the constant heading and mounting found
    kin = BodyModel.template().with_bone_lengths(state.lengths).forward_kinematics(state.T_world_pelvis, state.R_local)
    for imu in problem.imus:
        R_est = lie.rot_z(state.calib.heading[imu.index]) @ kin.R_world_seg[imu.frames, imu.segment] @ state.calib.R_seg_imu[imu.index]
        err = np.degrees(lie.rotation_angle(np.swapaxes(imu.R_world_sensor, -1, -2) @ R_est))
        assert np.median(err) < 5.0, imu.name
    # the lowest sole point touches the floor in every frame
    segments, p_seg = sole_points_local(BodyModel.template().with_bone_lengths(state.lengths))
    lowest = kin.points(segments, p_seg)[..., 2].min(axis=1)
    np.testing.assert_allclose(lowest, 0.0, atol=1e-9)


# ------------------------------------------------------------------ degraded input


@pytest.fixture(scope="module")
def gap_rec(rec):
    return without_stamps(rec, rec.keypoints["left"].stamps_ns[GAP])


def test_camera_gap_leaves_a_gap_in_the_frames(rec, gap_rec):
    problem = build_problem(gap_rec)
    stamps = rec.keypoints["left"].stamps_ns
    assert problem.num_frames == len(stamps) - (GAP.stop - GAP.start)
    assert not np.isin(stamps[GAP], problem.stamps_ns).any()
    dt = problem.dt_s
    assert np.argmax(dt) == GAP.start - 1  # the one long interval bridges the gap
    np.testing.assert_allclose(dt.max(), (stamps[GAP.stop] - stamps[GAP.start - 1]) * 1e-9)
    assert np.sum(dt > 1.5 / 30.0) == 1


def test_smoothing_across_a_camera_gap(rec, gap_rec):
    est, report = smooth(gap_rec, FAST)
    np.testing.assert_array_equal(est.stamps_ns, build_problem(gap_rec).stamps_ns)
    assert np.isfinite(est.q).all() and np.isfinite(est.keypoints).all() and np.isfinite(est.bone_lengths).all()
    assert np.isfinite(report.cost_final) and report.cost_final < report.cost_initial
    # sanity, not a target: the frames beside the gap are still a body near the truth
    m = evaluate(rec.truth, est, scene=rec.scene)
    assert m["num_frames"] == len(est.stamps_ns) and m["mpjpe_cm"] < 15.0


def test_frame_without_any_keypoint_is_survived(rec, caplog):
    quiet = silenced(rec, SILENT_FRAME)
    with caplog.at_level("INFO", logger="egograph.solvers.problem"):
        problem = build_problem(quiet)
    assert "report no keypoint" in caplog.text
    assert problem.num_frames == len(rec.keypoints["left"].stamps_ns)  # the frame stays, on its priors
    est, _ = smooth(quiet, FAST)
    assert np.isfinite(est.q).all() and np.isfinite(est.keypoints).all()
    # the silent frame is carried by its neighbours: its error is like theirs
    err = np.linalg.norm(est.keypoints - rec.truth.keypoints, axis=-1).mean(axis=1)
    neighbours = err[[SILENT_FRAME - 2, SILENT_FRAME - 1, SILENT_FRAME + 1, SILENT_FRAME + 2]]
    assert err[SILENT_FRAME] < max(2.0 * neighbours.max(), 0.05)


def test_an_imu_on_another_clock_is_left_out_with_a_warning(rec, caplog):
    stream = rec.imus["l_wrist"]
    late = dataclasses.replace(stream, stamps_ns=stream.stamps_ns + 100_000_000_000)  # 100 s later
    with caplog.at_level("WARNING", logger="egograph.solvers.problem"):
        problem = build_problem(dataclasses.replace(blind(rec), imus={**rec.imus, "l_wrist": late}))
    warned = [r.message for r in caplog.records if "never overlap" in r.message]
    assert len(warned) == 1 and "IMU l_wrist" in warned[0] and "differ by about 100 s" in warned[0], warned
    assert len(next(i for i in problem.imus if i.name == "l_wrist").frames) == 0


def test_cameras_that_report_no_keypoint_leave_the_estimate_to_the_headset_and_imus(rec, caplog):
    keypoints = {
        name: KeypointStream(kp.camera, kp.stamps_ns, np.full_like(kp.pixels, np.nan), np.full_like(kp.depth, np.nan),
                             np.zeros_like(kp.confidence), np.zeros_like(kp.visible))
        for name, kp in rec.keypoints.items()
    }
    blank = dataclasses.replace(blind(rec), keypoints=keypoints)
    with caplog.at_level("WARNING", logger="egograph.solvers.problem"):
        build_problem(blank)
    warned = [r.message for r in caplog.records if r.levelname == "WARNING"]
    assert len(warned) == 1 and "report no keypoint at all" in warned[0] and "headset and the IMUs" in warned[0], warned
    # still solved: a documented degradation (measured with FAST: 14.0 cm against 7.2 with the detections)
    est, _ = smooth(blank, FAST)
    assert np.isfinite(est.q).all() and np.isfinite(est.keypoints).all()
    assert evaluate(rec.truth, est, scene=rec.scene)["mpjpe_cm"] < 25.0


# ------------------------------------------------------------------ wild headset poses

SPIKES = ((60, (3.0, 0.0, 0.0)), (150, (0.0, 0.0, 1e6)))
"""Headset poses moved far off (a tracker's glitch), by pose index: 3 m sideways, 1000 km up."""


def with_headset(rec, p_world_head, R_world_head=None):
    h = rec.headset
    q = h.q_world_head if R_world_head is None else lie.matrix_to_quat(R_world_head)
    return dataclasses.replace(blind(rec), headset=HeadsetStream(h.stamps_ns, p_world_head, q))


@pytest.fixture(scope="module")
def wild_rec(rec):
    p = rec.headset.p_world_head.copy()
    for i, d in SPIKES:
        p[i] += d
    return with_headset(rec, p)


def test_headset_spikes_are_dropped_with_one_warning(rec, wild_rec, caplog):
    with caplog.at_level("WARNING", logger="egograph.solvers.problem"):
        problem = build_problem(wild_rec)
    warned = [r.message for r in caplog.records if "spikes" in r.message]
    assert len(warned) == 1 and "2 of 240 poses dropped" in warned[0], warned
    wild = [i for i, _ in SPIKES]
    frames = np.searchsorted(problem.stamps_ns, rec.headset.stamps_ns)
    for i in wild:
        assert f"frame {frames[i]} " in warned[0]
    keep = np.setdiff1d(np.arange(len(frames)), wild)
    np.testing.assert_array_equal(problem.headset_frames, frames[keep])
    np.testing.assert_allclose(problem.T_world_head, build_problem(blind(rec)).T_world_head[keep], atol=1e-12)
    # the first guess of those frames is beside its neighbours', not at a dropped pose (nor at the world's origin)
    from egograph.factors.headset import HeadsetConfig
    from egograph.solvers.initialise import initialise

    p_root = initialise(problem, HeadsetConfig()).T_world_pelvis[:, :3, 3]
    for i in wild:
        f = frames[i]
        assert np.linalg.norm(p_root[f] - 0.5 * (p_root[f - 1] + p_root[f + 1])) < 0.1


def test_a_tracker_step_and_a_spin_pass_and_the_clean_headset_loses_nothing(rec, caplog):
    """A step (a relocalisation: the poses after it agree with each other) is
    kept; a run of up to ``spike_poses`` wild poses is a spike, a longer one a
    step; the orientation is not gated (a spin turns the head 43 deg a frame)."""
    n = HeadsetGateConfig().spike_poses
    p = rec.headset.p_world_head
    i = np.arange(len(p))[:, None]

    def moved(where):
        return p + np.where(where, [3.0, 0.0, 0.0], 0.0)

    step, run, longer = moved(i >= 120), moved((i >= 120) & (i < 120 + n)), moved((i >= 120) & (i < 121 + n))
    spin = np.clip(np.arange(len(p)) - 100, 0, 9) * np.deg2rad(43.0)  # a turn about the vertical, 9 frames
    R_spun = lie.rot_z(spin) @ lie.quat_to_matrix(rec.headset.q_world_head)
    with caplog.at_level("WARNING", logger="egograph.solvers.problem"):
        assert len(build_problem(blind(rec)).headset_frames) == len(p)
        assert len(build_problem(with_headset(rec, step)).headset_frames) == len(p)
        assert len(build_problem(with_headset(rec, longer)).headset_frames) == len(p)
        assert len(build_problem(with_headset(rec, p, R_spun)).headset_frames) == len(p)
        assert not any("spikes" in r.message for r in caplog.records)
        assert len(build_problem(with_headset(rec, run)).headset_frames) == len(p) - n


def test_smoothing_is_not_carried_away_by_wild_headset_poses(rec, wild_rec):
    """Without the gate the 1000 km pose took the body with it (MPJPE 6.7e4 cm
    with FAST). Measured with FAST, seeds 0, 1, 2: 7.24 / 5.22 / 8.26 cm
    clean, 7.05 / 5.23 / 8.29 with these poses."""
    clean, _ = smooth(blind(rec), FAST)
    est, _ = smooth(wild_rec, FAST)
    assert np.isfinite(est.q).all()
    m_clean = evaluate(rec.truth, clean, scene=rec.scene)["mpjpe_cm"]
    m_wild = evaluate(rec.truth, est, scene=rec.scene)["mpjpe_cm"]
    assert m_wild < m_clean + 1.0, (m_wild, m_clean)


def test_the_ankle_imus_measure_each_foots_acceleration(rec):
    problem = build_problem(blind(rec))
    accel = problem.foot_acceleration_mps2
    assert accel.shape == (problem.num_frames, 2)
    assert np.all(np.isnan(accel[0])) and np.all(np.isfinite(accel[1:]))
    # the truth's planted feet: the sensor point near the ankle is nearly still
    planted = rec.truth.contacts[1:]
    assert np.median(accel[1:][planted]) < 1.0 < np.median(accel[1:][~planted])
    wrists_only = dataclasses.replace(rec, imus={k: v for k, v in rec.imus.items() if "wrist" in k})
    assert build_problem(blind(wrists_only)).foot_acceleration_mps2 is None


def test_specific_force_is_attached_to_interior_frames_and_windows_keep_whole_spans(rec, caplog):
    import logging

    force = rec.imus["l_ankle"].specific_force.copy()
    force[51] = np.nan  # between frames 25 and 26 (60 Hz samples, 30 Hz frames)
    broken = dataclasses.replace(rec, imus={**rec.imus, "l_ankle": dataclasses.replace(rec.imus["l_ankle"], specific_force=force)})
    with caplog.at_level(logging.WARNING):
        problem = build_problem(blind(broken))
    assert any("non-finite specific force" in r.message for r in caplog.records)
    T = problem.num_frames
    for imu in problem.imus:
        assert imu.accel_frames.min() >= 1 and imu.accel_frames.max() <= T - 2
        assert imu.v_world.shape == (len(imu.accel_frames), 3) and np.all(np.isfinite(imu.v_world))
        # at rest the average is about gravity, up: |v| within the body's accelerations of 9.81
        assert 5.0 < np.median(np.linalg.norm(imu.v_world, axis=1)) < 15.0
    ankle = next(i for i in problem.imus if i.name == "l_ankle")
    after = int(np.searchsorted(problem.stamps_ns, rec.imus["l_ankle"].stamps_ns[51]))
    # the interval (25, 26) lost its middle sample, a gap of two periods: both frames on it lose theirs
    assert after - 1 not in ankle.accel_frames and after not in ankle.accel_frames
    assert after - 2 in ankle.accel_frames and after + 1 in ankle.accel_frames
    sub = problem.window(40, 80)
    np.testing.assert_array_equal(sub.foot_acceleration_mps2, problem.foot_acceleration_mps2[40:80])
    for whole, part in zip(problem.imus, sub.imus):
        inside = whole.accel_frames[(whole.accel_frames >= 41) & (whole.accel_frames <= 78)] - 40
        np.testing.assert_array_equal(part.accel_frames, inside)


def test_a_segment_is_seen_where_a_camera_detects_both_its_ends(rec):
    """The left forearm is seen exactly on the frames where some camera
    reports both the left elbow and the left wrist; the pelvis (no keypoint
    at its child, the lower spine) and a camera-less rig give None; a rig
    camera without detections here (a stream window whose camera frames
    were all dropped) sees nothing."""
    from egograph.body import skeleton as sk
    from egograph.solvers.problem import segment_seen

    problem = build_problem(blind(rec))
    forearm = sk.SEGMENT_INDEX["l_forearm"]
    ends = [sk.KEYPOINTS.index("l_elbow"), sk.KEYPOINTS.index("l_wrist")]
    expected = np.zeros(problem.num_frames, dtype=bool)
    for cam in problem.cameras:
        expected[cam.frames[cam.visible[:, ends[0]] & cam.visible[:, ends[1]]]] = True
    seen = segment_seen(problem, forearm)
    np.testing.assert_array_equal(seen, expected)
    assert 0 < seen.sum() < problem.num_frames  # both cases occur in this recording
    assert segment_seen(problem, sk.SEGMENT_INDEX["pelvis"]) is None
    camera_less = dataclasses.replace(problem, rig=dataclasses.replace(problem.rig, cameras=()), cameras=())
    assert segment_seen(camera_less, forearm) is None
    np.testing.assert_array_equal(segment_seen(dataclasses.replace(problem, cameras=()), forearm), False)


def _poses_at(t, omega, v):
    """Head poses turning at body rate ``omega`` and moving at ``v`` from the origin."""
    R0 = lie.so3_exp(np.array([0.1, -0.2, 0.3]))
    return lie.make_pose(R0 @ lie.so3_exp(t[:, None] * omega), t[:, None] * v)


def test_headset_rates_are_exact_at_constant_rates_over_gaps_and_at_the_ends():
    omega, v = np.array([0.4, -1.5, 2.0]), np.array([1.3, -0.2, 0.05])
    t = np.array([0.0, 1, 2, 3, 4, 9, 10, 11, 20]) / 30.0  # a gap of 5 frames, then a pose alone
    rates = headset_rates(np.round(t * 1e9).astype(np.int64), _poses_at(t, omega, v))
    expected = np.tile(np.concatenate([omega, v]), (len(t), 1))
    expected[-1] = 0.0  # no neighbour within 3 median intervals
    np.testing.assert_allclose(rates, expected, atol=1e-9)


def test_a_relocalisation_step_takes_the_headset_rate_from_its_other_side():
    t = np.arange(8) / 30.0
    T = _poses_at(t, np.zeros(3), np.array([1.0, 0.0, 0.0]))
    T[4:, :3, 3] += [0.0, 0.3, 0.0]  # the tracker jumps 30 cm between poses 3 and 4
    rates = headset_rates(np.round(t * 1e9).astype(np.int64), T)
    np.testing.assert_allclose(rates[:, 3:], np.tile([1.0, 0.0, 0.0], (8, 1)), atol=1e-9)
