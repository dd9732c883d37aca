"""The ``kmeans-calib`` baseline: the online k-means keeps a balanced set
of orientations, the direction-only calibration is exact on exact data and
robust to outliers, eq. 5.16 is what the estimate's lower bones follow, and
on a noisy clip the mounting error falls below the nominal's.

Accuracy bounds are regression bounds with margin (measured 2026-12-12 on
procedural:8, seed 0: mounting error at the end 4.1 and 8.8 deg on the
wrists, against 11.7 and 9.8 deg nominal and 4.1 and 8.8 deg attainable
with the nominal twist; the ankles, 98 % occluded, stay nominal).
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pytest

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.eval.baselines import BASELINES, BaselineError, _common
from egograph.eval.baselines import filtered as fl
from egograph.eval.baselines import kmeans_calib as km
from egograph.eval.metrics import evaluate
from egograph.recording import ImuPlacement
from egograph.sim.profile import load_profile
from egograph.sim.simulate import load_motion, simulate

MOTION = "procedural:8"
A_FOREARM = BodyModel.template().bone_directions[sk.JOINT_INDEX["l_wrist"] - 1]


@pytest.fixture(scope="module")
def noisy():
    return simulate(load_motion(MOTION), load_profile(None), seed=0)


@pytest.fixture(scope="module")
def result(noisy):
    est = km.run(_common.blind(noisy))
    return est, evaluate(noisy.truth, est, scene=noisy.scene)


def true_angle_deg(R_est: np.ndarray, q_true: np.ndarray) -> np.ndarray:
    return np.rad2deg(lie.rotation_angle(np.swapaxes(R_est, -1, -2) @ lie.quat_to_matrix(q_true)))


def attainable_deg(q_true: np.ndarray, a: np.ndarray) -> float:
    """Error of the best mounting with the nominal twist (step 4): the swing of the true one."""
    R = lie.quat_to_matrix(q_true)
    return float(true_angle_deg(lie.minimal_rotation(R.T @ a, a), q_true))


def synthetic(n: int, rng, heading=0.4, spread=1.2):
    """n pairs of a forearm turned about at random, seen through a known mounting and heading."""
    R_mount = lie.so3_exp(np.array([0.1, -0.2, 0.15]))
    R_seg = lie.so3_exp(rng.normal(scale=spread, size=(n, 3)))
    R_meas = lie.rot_z(heading) @ R_seg @ R_mount
    return R_meas, R_seg @ A_FOREARM, R_mount


# ------------------------------------------------------------------ online k-means


def test_kmeans_opens_clusters_until_full_then_balances():
    rng = np.random.default_rng(1)
    R = lie.so3_exp(rng.normal(size=(8, 3)))
    d = np.tile(A_FOREARM, (8, 1))
    k = km.OnlineKMeans(5)
    for i in range(5):
        assert k.add(R[i], d[i]) == i
    assert len(k) == 5 and k.counts.tolist() == [1.0] * 5
    # a repeated pose joins its cluster and moves nothing else: the set stays balanced
    for _ in range(20):
        assert k.add(R[2], d[2]) == 2
    assert k.counts.tolist() == [1.0, 1.0, 21.0, 1.0, 1.0]
    np.testing.assert_allclose(k.mean_R[2], R[2], atol=1e-12)
    # a new pose far from all: the two closest clusters merge, the pose opens one
    pair = np.linalg.norm(k.mean_R.reshape(5, 1, 9) - k.mean_R.reshape(1, 5, 9), axis=-1) + np.eye(5) * 1e9
    a, b = np.unravel_index(np.argmin(pair), pair.shape)
    far = lie.so3_exp(np.array([0.0, 0.0, np.pi - 1e-3])) @ R[2]
    total = k.counts.sum()
    i = k.add(far, d[0])
    assert len(k) == 5 and k.merges == 1 and k.counts.sum() == total + 1
    assert i in (a, b) and k.counts[i] == 1.0
    np.testing.assert_allclose(k.mean_R[i], far, atol=1e-12)


def test_kmeans_running_mean():
    k = km.OnlineKMeans(2)
    R0 = np.eye(3)
    k.add(R0, np.array([0.0, 0.0, -1.0]))
    k.add(lie.rot_z(np.pi - 0.1), np.array([0.0, 0.0, -1.0]))
    k.add(lie.rot_x(0.02), np.array([0.0, 1.0, 0.0]))  # nearer cluster 0 than the clusters are to each other
    assert k.counts.tolist() == [2.0, 1.0]
    np.testing.assert_allclose(k.mean_R[0], 0.5 * (R0 + lie.rot_x(0.02)))
    np.testing.assert_allclose(k.mean_d[0], [0.0, 0.5, -0.5])
    R_rep, d_rep = k.representatives()
    np.testing.assert_allclose(np.linalg.norm(d_rep, axis=-1), 1.0)
    np.testing.assert_allclose(R_rep[0], lie.rot_x(0.01), atol=1e-4)


# ------------------------------------------------------------------ calibration from directions


def test_solve_is_exact_on_exact_pairs():
    rng = np.random.default_rng(2)
    R_meas, d, R_mount = synthetic(40, rng)
    sol = km.solve_calibration(R_meas, d, A_FOREARM)
    assert sol.heading_rad == pytest.approx(0.4, abs=1e-7)
    np.testing.assert_allclose(sol.b_sensor, R_mount.T @ A_FOREARM, atol=1e-7)
    np.testing.assert_allclose(sol.R_seg_imu @ sol.b_sensor, A_FOREARM, atol=1e-9)
    np.testing.assert_allclose(sol.R_seg_imu, lie.minimal_rotation(R_mount.T @ A_FOREARM, A_FOREARM), atol=1e-6)
    assert sol.rms_deg < 1e-5 and sol.heading_std_deg < 1.0 and sol.axis_std_deg < 1.0


def test_solve_outside_the_heading_grid():
    rng = np.random.default_rng(3)
    R_meas, d, _ = synthetic(40, rng, heading=np.deg2rad(100.0))
    assert km.solve_calibration(R_meas, d, A_FOREARM).heading_rad == pytest.approx(np.deg2rad(100.0), abs=1e-6)


def test_solve_is_robust_to_outliers():
    rng = np.random.default_rng(4)
    R_meas, d, R_mount = synthetic(60, rng)
    bad = rng.choice(60, 12, replace=False)  # 20 % of the directions point anywhere
    d = d.copy()
    d[bad] = rng.normal(size=(12, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    sol = km.solve_calibration(R_meas, d, A_FOREARM)
    assert abs(np.rad2deg(sol.heading_rad - 0.4)) < 1.0
    b_err = np.rad2deg(np.arccos(np.clip(sol.b_sensor @ (R_mount.T @ A_FOREARM), -1, 1)))
    assert b_err < 1.0


def test_heading_of_a_vertical_bone_is_not_observable():
    # the bone always hangs straight down: turning the heading changes nothing seen
    rng = np.random.default_rng(5)
    R_seg = lie.rot_z(rng.uniform(-np.pi, np.pi, 30))
    R_meas = lie.rot_z(0.3) @ R_seg
    d = R_seg @ A_FOREARM
    sol = km.solve_calibration(R_meas, d, A_FOREARM)
    assert sol.heading_std_deg > 100.0 or not np.isfinite(sol.heading_std_deg)


# ------------------------------------------------------------------ the estimate


def test_mounting_error_falls_below_the_nominal(noisy, result):
    est, row = result
    assert est.method == "kmeans-calib"
    names = [p.name for p in noisy.rig.imus]
    assert set(est.imu_mountings) == set(names)
    nominal = {n: float(true_angle_deg(np.eye(3), noisy.truth.imu_mountings[n])) for n in names}
    assert row["imu_offset_end_deg"] < np.mean(list(nominal.values())) - 1.0
    for n in ("l_wrist", "r_wrist"):  # the ankles are 98 % occluded in this clip
        q = est.imu_mountings[n]
        assert q.shape == (240, 4) and est.imu_heading_offsets[n].shape == (240,)
        err = true_angle_deg(lie.quat_to_matrix(q), noisy.truth.imu_mountings[n])
        assert err[0] == pytest.approx(nominal[n])  # nominal before the first solve
        assert err[-1] < nominal[n] - 0.5
        assert np.mean(err[120:]) < np.mean(err[:120])  # it improves over time
        assert err[-1] < attainable_deg(noisy.truth.imu_mountings[n], A_FOREARM) + 2.0
        h_true = noisy.truth.imu_heading_offsets[n][-1]
        assert abs(np.rad2deg(est.imu_heading_offsets[n][-1] - h_true)) < 3.0


def test_lower_bones_follow_eq_5_16(noisy, result):
    est, _ = result
    body = BodyModel.template().with_bone_lengths(est.bone_lengths)
    kin = body.forward_kinematics(*BodyModel.from_q(est.q))
    np.testing.assert_allclose(kin.keypoints(), est.keypoints, atol=1e-9)
    from egograph.solvers.alignment import orientation_measurements

    for placement in noisy.rig.imus:
        frames, samples = orientation_measurements(est.stamps_ns, noisy.imus[placement.name])
        R_meas = samples.R_world_sensor
        R_mount = lie.quat_to_matrix(est.imu_mountings[placement.name])[frames]
        h = est.imu_heading_offsets[placement.name][frames]
        expected = lie.rot_z(-h) @ R_meas @ np.swapaxes(R_mount, -1, -2)
        np.testing.assert_allclose(kin.R_world_seg[frames, sk.SEGMENT_INDEX[placement.segment]], expected, atol=1e-9)


def test_imus_improve_the_lower_bones(noisy, result):
    _, row = result
    row_f = evaluate(noisy.truth, fl.run(_common.blind(noisy)), scene=noisy.scene)
    ours, theirs = row["orientation_imu_deg"], row_f["orientation_imu_deg"]
    assert ours < theirs - 5.0, (ours, theirs)
    assert row["mpjpe_cm"] < row_f["mpjpe_cm"]
    assert BASELINES["kmeans-calib"] is km.run


def test_reads_no_truth(noisy, result):
    est, _ = result
    garbage = dataclasses.replace(noisy.truth, imu_mountings={n: np.array([1.0, 0, 0, 0]) for n in noisy.imus})
    again = km.run(dataclasses.replace(noisy, truth=garbage))
    np.testing.assert_array_equal(again.q, est.q)
    for n in est.imu_mountings:
        np.testing.assert_array_equal(again.imu_mountings[n], est.imu_mountings[n])


# ------------------------------------------------------------------ bad input


def test_no_imus_is_a_clear_error(noisy):
    with pytest.raises(BaselineError, match="needs IMUs"):
        km.run(dataclasses.replace(noisy, imus={}))
    with pytest.raises(BaselineError, match="needs IMUs"):
        km.run(dataclasses.replace(noisy, rig=dataclasses.replace(noisy.rig, imus=())))


def test_bad_imu_samples_are_dropped(noisy, caplog):
    short = dataclasses.replace(noisy, rig=dataclasses.replace(noisy.rig, imus=noisy.rig.imus[:2]), truth=None)
    f = fl.filter_keypoints(short)
    imu = noisy.imus["l_wrist"]
    q = imu.q_world_sensor.copy()
    q[10:20] = np.nan
    q[30] *= 2.0
    all_bad = dataclasses.replace(noisy.imus["r_wrist"], q_world_sensor=np.full_like(q, np.nan))
    rec = dataclasses.replace(short, imus={"l_wrist": dataclasses.replace(imu, q_world_sensor=q), "r_wrist": all_bad})
    with caplog.at_level(logging.WARNING, logger="egograph.eval.baselines.kmeans_calib"):
        tracks = km.imu_tracks(rec, f, km.KmeansCalibConfig())
    assert [t.name for t in tracks] == ["l_wrist"]
    assert any("dropping 11 of" in r.message for r in caplog.records)
    assert any("r_wrist has no valid sample" in r.message for r in caplog.records)
    stamps = noisy.imus["l_wrist"].stamps_ns
    assert not np.isin(f.problem.stamps_ns[tracks[0].frames], stamps[10:20]).any()
    with pytest.raises(BaselineError, match="none usable"):
        km.imu_tracks(dataclasses.replace(rec, imus={"r_wrist": all_bad}), f, km.KmeansCalibConfig())


def test_an_imu_without_a_visible_bone_keeps_the_nominal(noisy, caplog):
    rig = dataclasses.replace(noisy.rig, imus=(ImuPlacement("pelvis", "pelvis", 0.5),))
    imus = {"pelvis": dataclasses.replace(noisy.imus["l_wrist"], name="pelvis")}
    rec = dataclasses.replace(noisy, rig=rig, imus=imus)
    with caplog.at_level(logging.WARNING, logger="egograph.eval.baselines.kmeans_calib"):
        est = km.run(rec)
    assert any("no two end keypoints" in r.message for r in caplog.records)
    np.testing.assert_array_equal(est.imu_mountings["pelvis"], np.tile([1.0, 0.0, 0.0, 0.0], (240, 1)))


def test_config_is_validated():
    for bad in ({"k": 1}, {"min_clusters": 2}, {"max_std_deg": 0.0}, {"orientation_segments": ("l_arm",)}):
        with pytest.raises(ValueError):
            km.KmeansCalibConfig(**bad)
