"""The real-IMU evaluation: the lower-body estimator on the real Xsens + Vicon
walking trial, IMUs only, against Vicon."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.eval.real_imu import (
    DATASET,
    REAL_METHODS,
    RealImuConfig,
    default_batch_config,
    device_recording,
    estimate_real,
    evaluate_gaittoolbox,
    gaittoolbox_rows,
    heading_alignment,
    real_imu_metrics,
    real_summary_markdown,
)
from egograph.io.gaittoolbox import load_gaittoolbox, nominal_sensor_frames
from egograph.recording import Estimate, Truth

from conftest import GAITTOOLBOX_DIR, require

CHEAP = RealImuConfig(rate_hz=10.0, batch=dataclasses.replace(default_batch_config(), max_iterations=2))
"""10 Hz and two LM iterations: for the tests of what the methods read, not of their accuracy."""


@pytest.fixture(scope="module")
def rec():
    return nominal_sensor_frames(load_gaittoolbox(require(GAITTOOLBOX_DIR)))


@pytest.fixture(scope="module")
def rows():
    """Every method at the evaluation's defaults (the benchmark's rows; ~30 s)."""
    return {r["method"]: r for r in gaittoolbox_rows(require(GAITTOOLBOX_DIR))}


# ------------------------------------------------------------------ metric conventions (no estimator)


def test_heading_alignment_recovers_a_yaw():
    rng = np.random.default_rng(0)
    R_true = lie.so3_exp(rng.normal(scale=1.0, size=(50, 3)))
    psi = np.deg2rad(37.0)
    R_est = lie.rot_z(-psi) @ R_true @ lie.so3_exp(rng.normal(scale=0.01, size=(50, 3)))
    assert abs(heading_alignment(R_est, R_true) - psi) < np.deg2rad(0.5)


def _estimate_from_truth(truth: Truth, yaw_rad: float, shift_m: np.ndarray) -> Estimate:
    """The truth itself as an estimate, in a world turned by ``yaw_rad`` and shifted by ``shift_m``."""
    Rz = lie.rot_z(yaw_rad)
    names = truth.segment_names
    Q = lie.quat_to_matrix(truth.q_world_segment)
    n = len(truth.stamps_ns)
    R_world = np.empty((n, sk.NUM_JOINTS, 3, 3))
    for j, seg in enumerate(sk.SEGMENTS):
        R_world[:, j] = Rz @ Q[:, names.index(seg)] if seg in names else R_world[:, sk.PARENTS[j]]
    parents = np.array(sk.PARENTS[1:])
    R_local = np.swapaxes(R_world[:, parents], -1, -2) @ R_world[:, 1:]
    keypoints = truth.keypoints @ Rz.T + shift_m
    T_root = lie.make_pose(R_world[:, 0], keypoints[:, sk.KEYPOINTS.index("pelvis")])
    # headings as the yaw fixes imply them: h_imu = yaw - fix_imu
    yaw_fix = {k: 2.0 * np.arctan2(q[3], q[0]) for k, q in truth.imu_world_alignment.items()}
    return Estimate(
        method="truth",
        stamps_ns=truth.stamps_ns,
        q=BodyModel.to_q(T_root, R_local),
        keypoints=keypoints,
        bone_lengths=BodyModel.template().bone_lengths,
        imu_mountings=dict(truth.imu_mountings),
        imu_heading_offsets={k: np.full(n, yaw_rad - f) for k, f in yaw_fix.items()},
    )


@pytest.mark.parametrize("yaw_deg", [0.0, 30.0])
def test_the_truth_scores_zero(rec, yaw_deg):
    """The metrics of the truth itself, seen in a turned and shifted world, are zero:
    truth and estimate are read with the same conventions."""
    est = _estimate_from_truth(rec.truth, np.deg2rad(yaw_deg), np.array([2.0, -1.0, 0.0]))
    row = real_imu_metrics(rec.truth, est, contacts=rec.truth.contacts.astype(float))
    assert row["heading_offset_deg"] == pytest.approx(-yaw_deg, abs=1e-6)
    for key in ("orientation_deg", "hip_flexion_rmse_deg", "knee_flexion_rmse_deg", "mounting_error_deg"):
        assert row[key] == pytest.approx(0.0, abs=1e-5), key
    for key in ("ankle_position_cm", "pelvis_position_cm", "ankle_from_pelvis_cm"):
        assert row[key] == pytest.approx(0.0, abs=1e-6), key
    for imu in ("l_shank", "r_shank", "l_foot", "r_foot"):
        assert row[f"imu_heading_error_deg/{imu}"] == pytest.approx(0.0, abs=1e-6)
    assert row["contact_precision_pct"] == row["contact_recall_pct"] == 100.0
    # a knee bent 10 deg more in every frame costs exactly 10 deg of knee RMSE on that side
    T, R = BodyModel.from_q(est.q)
    R[:, sk.JOINT_INDEX["l_knee"] - 1] = R[:, sk.JOINT_INDEX["l_knee"] - 1] @ lie.rot_y(np.deg2rad(10.0))
    bent = real_imu_metrics(rec.truth, dataclasses.replace(est, q=BodyModel.to_q(T, R)))
    assert bent["knee_flexion_rmse_deg/l"] == pytest.approx(10.0, abs=0.5)
    assert bent["knee_flexion_bias_deg/l"] == pytest.approx(10.0, abs=0.5)
    assert bent["knee_flexion_rmse_deg/r"] == pytest.approx(0.0, abs=1e-5)


# ------------------------------------------------------------------ what the estimator reads


def test_device_recording_holds_only_the_inputs(rec):
    device = device_recording(rec, ("pelvis", "l_shank", "r_shank"), 25.0)
    assert device.truth is None and device.estimate is None
    assert set(device.imus) == {p.name for p in device.rig.imus} == {"pelvis", "l_shank", "r_shank"}
    assert device.keypoints == {} and device.headset is None
    for name, s in device.imus.items():
        np.testing.assert_array_equal(s.stamps_ns, rec.imus[name].stamps_ns[::4])  # 100 Hz -> 25 Hz
        np.testing.assert_array_equal(s.q_world_sensor, rec.imus[name].q_world_sensor[::4])
    with pytest.raises(ValueError, match="divided by an integer"):
        device_recording(rec, ("pelvis",), 30.0)
    with pytest.raises(ValueError, match="not in the recording"):
        device_recording(rec, ("pelvis", "l_wrist"), 25.0)


def _corrupted_truth(truth: Truth) -> Truth:
    """A truth that no estimate could ignore if it read it: moved keypoints,
    turned segments, no contacts, other mountings and world alignments."""
    q_turn = lie.matrix_to_quat(lie.rot_x(1.0))
    return dataclasses.replace(
        truth,
        keypoints=truth.keypoints + [3.0, -2.0, 0.5],
        q_world_segment=lie.matrix_to_quat(lie.quat_to_matrix(truth.q_world_segment) @ lie.rot_x(1.0)),
        contacts=np.zeros_like(truth.contacts),
        imu_mountings={k: q_turn for k in truth.imu_mountings},
        imu_world_alignment={k: q_turn for k in truth.imu_world_alignment},
    )


@pytest.mark.parametrize("method", REAL_METHODS)
def test_the_estimate_does_not_depend_on_the_truth(rec, method):
    a = estimate_real(rec, method, CHEAP)
    b = estimate_real(dataclasses.replace(rec, truth=_corrupted_truth(rec.truth)), method, CHEAP)
    np.testing.assert_array_equal(a.estimate.q, b.estimate.q)
    np.testing.assert_array_equal(a.estimate.bone_lengths, b.estimate.bone_lengths)
    for name, q in a.estimate.imu_mountings.items():
        np.testing.assert_array_equal(q, b.estimate.imu_mountings[name])
    if a.contacts is not None:
        np.testing.assert_array_equal(a.contacts, b.contacts)


def test_an_imu_only_estimate_keeps_its_clock_offsets_at_zero(rec):
    """Its frames are the root IMU's stamps: no camera clock to time the IMUs against."""
    est = estimate_real(rec, "egograph-batch", CHEAP).estimate
    assert est.imu_clock_offsets and all(np.all(v == 0.0) for v in est.imu_clock_offsets.values())


# ------------------------------------------------------------------ the benchmark rows


REQUIRED = (
    "method", "dataset", "inputs", "rate_hz", "num_frames", "heading_offset_deg",
    "hip_flexion_rmse_deg", "hip_flexion_rmse_deg/l", "hip_flexion_rmse_deg/r",
    "knee_flexion_rmse_deg", "knee_flexion_rmse_deg/l", "knee_flexion_rmse_deg/r",
    "orientation_deg", *(f"orientation_deg/{s}" for s in ("pelvis", "l_thigh", "r_thigh", "l_shank", "r_shank")),
    "ankle_position_cm", "ankle_position_end_cm", "ankle_from_pelvis_cm",
    *(f"mounting_from_nominal_deg/{i}" for i in ("pelvis", "l_shank", "r_shank")),
    *(f"mounting_error_deg/{i}" for i in ("pelvis", "l_shank", "r_shank")),
    "contact_precision_pct", "contact_recall_pct", "seconds",
)


def test_rows_have_every_field_and_serialise(rows):
    assert list(rows) == list(REAL_METHODS)
    for method, row in rows.items():
        missing = [k for k in REQUIRED if k not in row]
        assert not missing, (method, missing)
        assert row["method"] == method and row["dataset"] == DATASET
        assert row["inputs"] == "pelvis,l_shank,r_shank" and row["rate_hz"] == 25.0
        assert row["num_frames"] == 239  # 955 samples at 100 Hz, every 4th
        json.dumps(row, allow_nan=False)
    table = real_summary_markdown(list(rows.values()))
    assert table.count("\n| ") == 1 + len(rows) and "egograph-batch" in table


def test_angles_are_finite_and_plausible(rows):
    for method, row in rows.items():
        for key in REQUIRED:
            if key.endswith("_deg") or "_deg/" in key:
                v = row[key]
                assert v is not None and np.isfinite(v), (method, key)
                assert 0.0 <= v < 90.0 or key == "heading_offset_deg", (method, key, v)
    # only the methods with a translation model report positions and contacts
    assert rows["imu-direct"]["ankle_position_cm"] is None and rows["imu-direct"]["contact_recall_pct"] is None
    assert rows["egograph-batch"]["ankle_position_cm"] is not None


def test_batch_accuracy_regression(rows):
    """Bounds with margin on what was measured (egograph-batch, 25 Hz, pelvis +
    ankle IMUs; 2026-12-13): hip 12.2, knee 7.2 deg; orientation 13.8 deg;
    ankles 56 cm (the walk covers 7.7 m); contact recall 100 %; mountings 10
    deg from the truth."""
    b = rows["egograph-batch"]
    assert b["hip_flexion_rmse_deg"] < 14.0
    assert b["knee_flexion_rmse_deg"] < 18.0
    assert b["orientation_deg"] < 20.0
    assert b["ankle_position_cm"] < 60.0
    assert b["contact_recall_pct"] > 90.0
    assert b["mounting_error_deg"] < 25.0
    assert b["iterations"] >= 5  # the smoother did work


def test_batch_beats_the_imu_direct_baseline(rows):
    b, d = rows["egograph-batch"], rows["imu-direct"]
    assert b["orientation_deg"] < d["orientation_deg"] - 10.0  # measured 13.8 against 33.2
    assert b["knee_flexion_rmse_deg"] < d["knee_flexion_rmse_deg"] - 8.0  # 7.2 against 26.6
    assert b["hip_flexion_rmse_deg"] < d["hip_flexion_rmse_deg"]  # 12.2 against 12.8


def test_evaluate_gaittoolbox_one_row_and_bad_requests():
    row = evaluate_gaittoolbox(require(GAITTOOLBOX_DIR), CHEAP, method="imu-direct")
    assert row["method"] == "imu-direct" and row["dataset"] == DATASET and row["num_frames"] == 96  # 10 Hz
    with pytest.raises(ValueError, match="unknown real-IMU method"):
        evaluate_gaittoolbox(GAITTOOLBOX_DIR, CHEAP, method="egograph-fixedlag")
    with pytest.raises(ValueError, match="no IMU on the pelvis"):
        evaluate_gaittoolbox(GAITTOOLBOX_DIR, dataclasses.replace(CHEAP, inputs=("l_shank", "r_shank")))
