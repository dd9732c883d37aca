"""Benchmark metrics on hand-made truths and estimates with known answers."""

import json
from dataclasses import replace

import numpy as np
import pytest

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.geometry import rest_pose_root_height
from egograph.body.model import BodyModel
from egograph.eval import metrics as m
from egograph.recording import OCCLUDED, OUTSIDE, VISIBLE, Dynamics, Estimate, Scene, Truth

rng = np.random.default_rng(3)
BODY = BodyModel.template()
PERIOD_NS = 33_333_333  # 30 Hz
KP = {name: i for i, name in enumerate(sk.KEYPOINTS)}
LOWER = ("pelvis", "l_hip", "r_hip", "l_knee", "r_knee", "l_ankle", "r_ankle")


# ------------------------------------------------------------------ fixtures


def configuration(n, spread=0.0, root=None):
    """(n, 4, 4) root poses (upright, soles on the floor, shifted by ``root`` (n, 3)) and joint rotations."""
    t = np.zeros((n, 3)) if root is None else np.asarray(root, dtype=float)
    T = lie.make_pose(np.broadcast_to(np.eye(3), (n, 3, 3)), t + [0.0, 0.0, rest_pose_root_height(BODY)])
    R_local = lie.so3_exp(rng.normal(size=(n, sk.NUM_BONES, 3)) * spread)
    return T, R_local


def make_pair(T, R_local, stamps=None, **truth_fields):
    """A truth and a perfect estimate of the configuration on BODY."""
    n = T.shape[0]
    kin = BODY.forward_kinematics(T, R_local)
    stamps = np.arange(n, dtype=np.int64) * PERIOD_NS if stamps is None else stamps
    truth_fields.setdefault("segment_names", sk.SEGMENTS)
    truth_fields.setdefault("q_world_segment", lie.matrix_to_quat(kin.R_world_seg))
    truth_fields.setdefault("bone_lengths", BODY.bone_lengths)
    truth = Truth(stamps_ns=stamps, keypoints=kin.keypoints(), **truth_fields)
    est = Estimate("perfect", stamps, BodyModel.to_q(T, R_local), kin.keypoints(), BODY.bone_lengths)
    return truth, est, kin


def _unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def unit_offsets(shape, length):
    v = rng.normal(size=shape + (3,))
    return v / np.linalg.norm(v, axis=-1, keepdims=True) * length


# ------------------------------------------------------------------ frames


def test_match_stamps():
    ti, ei = m.match_stamps(np.arange(10) * 5, np.arange(3, 15) * 5)
    np.testing.assert_array_equal(ti, np.arange(3, 10))
    np.testing.assert_array_equal(ei, np.arange(0, 7))
    with pytest.raises(ValueError, match="no estimate stamp equals a truth stamp"):
        m.match_stamps(np.arange(10) * 5, np.arange(10) * 5 + 1)
    with pytest.raises(ValueError, match="repeat"):
        m.match_stamps(np.array([0, 5, 5]), np.array([0, 5]))


def test_evaluate_matches_frames_by_stamp():
    truth, est, _ = make_pair(*configuration(8, spread=0.3))
    # estimate frames 2..6 of the truth (1 cm off), plus two frames the truth does not have
    keep = np.arange(2, 7)
    stamps = np.r_[est.stamps_ns[keep], np.array([100, 101]) * PERIOD_NS]
    sub = replace(est, stamps_ns=stamps, q=est.q[np.r_[keep, 0, 1]],
                  keypoints=np.r_[est.keypoints[keep] + [0.01, 0.0, 0.0], np.zeros((2, 15, 3))])
    row = m.evaluate(truth, sub)
    assert row["num_frames"] == 5
    assert row["mpjpe_cm"] == pytest.approx(1.0)
    assert row["orientation_deg"] == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(ValueError, match="no estimate stamp equals a truth stamp"):
        m.evaluate(truth, replace(est, stamps_ns=est.stamps_ns + 1))


# ------------------------------------------------------------------ keypoints


@pytest.mark.parametrize(
    "left, right, combined",
    [
        (VISIBLE, OCCLUDED, VISIBLE),
        (OUTSIDE, VISIBLE, VISIBLE),
        (OCCLUDED, OUTSIDE, OCCLUDED),
        (OCCLUDED, OCCLUDED, OCCLUDED),
        (OUTSIDE, OUTSIDE, OUTSIDE),
    ],
)
def test_combine_visibility_rule(left, right, combined):
    out = m.combine_visibility([np.full((2, 3), left, np.int8), np.full((2, 3), right, np.int8)])
    assert out.dtype == np.int8 and np.all(out == combined)


def test_constant_one_cm_offset_is_one_cm_in_every_class():
    truth, est, _ = make_pair(*configuration(6, spread=0.3))
    n, k = truth.keypoints.shape[:2]
    left = rng.integers(0, 3, size=(n, k)).astype(np.int8)
    right = np.full((n, k), OUTSIDE, np.int8)
    left[0, :3] = (VISIBLE, OCCLUDED, OUTSIDE)  # every class present
    truth = replace(truth, visibility={"left": left, "right": right})
    est = replace(est, keypoints=truth.keypoints + unit_offsets((n, k), 0.01))
    row = m.evaluate(truth, est)
    for key in ("mpjpe_cm", "mpjpe_visible_cm", "mpjpe_occluded_cm", "mpjpe_outside_cm"):
        assert row[key] == pytest.approx(1.0)
    for name in sk.KEYPOINTS:
        assert row[f"mpjpe_cm/{name}"] == pytest.approx(1.0)
    assert row["keypoints_missing_pct"] == 0.0
    json.dumps(row, allow_nan=False)


def test_class_split_and_empty_classes():
    errors = np.array([[0.01, 0.03, 0.03], [0.01, 0.01, np.nan]])
    classes = np.array([[VISIBLE, OCCLUDED, OCCLUDED], [VISIBLE, VISIBLE, OCCLUDED]])
    by_class = m.mpjpe_by_class(errors, classes)
    assert by_class["visible"] == pytest.approx(1.0)
    assert by_class["occluded"] == pytest.approx(3.0)  # the NaN entry is skipped
    assert by_class["outside"] is None
    assert m.mpjpe_cm(errors) == pytest.approx(9.0 / 5.0)
    # through evaluate: no cameras -> no classes, still a total
    truth, est, _ = make_pair(*configuration(3))
    row = m.evaluate(truth, est)
    assert row["mpjpe_cm"] == pytest.approx(0.0, abs=1e-9)
    assert row["mpjpe_visible_cm"] is None and row["mpjpe_occluded_cm"] is None and row["mpjpe_outside_cm"] is None


def test_nan_truth_is_skipped():
    """The real-IMU trial: no upper-body keypoints or rotations in the truth."""
    truth, est, kin = make_pair(*configuration(5, spread=0.3))
    upper = [i for n, i in KP.items() if n not in LOWER]
    lower = [KP[n] for n in LOWER]
    kp = truth.keypoints.copy()
    kp[:, upper] = np.nan
    lower_segments = ("pelvis", "l_thigh", "r_thigh", "l_shank", "r_shank")
    q = lie.matrix_to_quat(kin.R_world_seg[:, [sk.SEGMENT_INDEX[s] for s in lower_segments]])
    q[2, 1] = np.nan  # one missing l_thigh sample
    truth = replace(truth, keypoints=kp, segment_names=lower_segments, q_world_segment=q)
    est_kp = est.keypoints.copy()
    est_kp[:, lower] += unit_offsets((5, len(lower)), 0.01)
    est_kp[:, upper] += 0.05
    est_kp[0, KP["pelvis"]] = np.nan  # a keypoint the method did not report
    row = m.evaluate(truth, replace(est, keypoints=est_kp))
    assert row["mpjpe_cm"] == pytest.approx(1.0)
    assert row["mpjpe_cm/head"] is None and row["mpjpe_cm/l_knee"] == pytest.approx(1.0)
    assert row["keypoints_missing_pct"] == pytest.approx(100.0 / (5 * len(lower)))
    assert row["orientation_deg/l_upper_arm"] is None and row["orientation_deg/l_forearm"] is None
    assert row["orientation_deg/l_thigh"] == pytest.approx(0.0, abs=1e-6)
    assert row["orientation_imu_deg"] == pytest.approx(0.0, abs=1e-6)  # shanks only
    assert row["jitter_truth_mm"] is not None
    json.dumps(row, allow_nan=False)


# ------------------------------------------------------------------ bone rotations


def test_known_rotation_offsets():
    truth, est, kin = make_pair(*configuration(4, spread=0.4))
    R = kin.R_world_seg.copy()
    fa, th = sk.SEGMENT_INDEX["l_forearm"], sk.SEGMENT_INDEX["r_thigh"]
    R[:, fa] = R[:, fa] @ lie.rot_z(np.radians(20.0))  # twist about the forearm's long axis (-z)
    R[:, th] = R[:, th] @ lie.rot_x(np.radians(30.0))  # swing of the thigh
    row = m.evaluate(replace(truth, q_world_segment=lie.matrix_to_quat(R)), est)
    assert row["orientation_deg/l_forearm"] == pytest.approx(20.0)
    assert row["direction_deg/l_forearm"] == pytest.approx(0.0, abs=1e-6)
    assert row["orientation_deg/r_thigh"] == pytest.approx(30.0)
    assert row["direction_deg/r_thigh"] == pytest.approx(30.0)
    assert row["orientation_deg/l_upper_arm"] == pytest.approx(0.0, abs=1e-6)
    assert row["orientation_deg"] == pytest.approx(50.0 / 8)
    assert row["direction_deg"] == pytest.approx(30.0 / 8)
    assert row["orientation_imu_deg"] == pytest.approx(20.0 / 4)
    assert row["direction_imu_deg"] == pytest.approx(0.0, abs=1e-6)


def test_rotation_and_direction_errors_pure():
    R = lie.so3_exp(rng.normal(size=(3, 2, 3)))
    offset = lie.rot_y(np.radians(170.0))
    err = m.rotation_errors_deg(R, R @ offset)
    np.testing.assert_allclose(err, 170.0)
    R_nan = R.copy()
    R_nan[1, 0] = np.nan
    err = m.rotation_errors_deg(R_nan, R)
    assert np.isnan(err[1, 0]) and np.count_nonzero(np.isnan(err)) == 1
    axes = np.array([[0.0, 0.0, -2.0], [1.0, 0.0, 0.0]])
    d = m.direction_errors_deg(R, R @ lie.rot_x(np.radians(40.0)), axes)
    np.testing.assert_allclose(d[:, 0], 40.0)
    np.testing.assert_allclose(d[:, 1], 0.0, atol=1e-6)  # x axis is the rotation axis
    np.testing.assert_allclose(BODY.long_axes([sk.SEGMENT_INDEX["l_forearm"], sk.SEGMENT_INDEX["l_foot"]]), _unit([[0, 0, -1], [0.13, 0, -0.06]]))


# ------------------------------------------------------------------ jitter


def test_jitter():
    t = np.arange(7.0)[:, None, None]
    line = np.array([0.1, -0.2, 0.3]) + t * np.array([[0.01, 0.02, -0.005], [0.0, 0.03, 0.0]])
    assert m.jitter_mm(line) == pytest.approx(0.0, abs=1e-12)
    spike = np.zeros((5, 1, 3))
    spike[2, 0, 2] = 0.004
    assert m.jitter_mm(spike) == pytest.approx(((2.0 + 4.0 + 2.0) / 3))  # d/2, d, d/2 [mm]
    terms = m.jitter_terms(spike, frames=np.array([0, 1, 2, 4, 5]))  # gap after frame 2
    assert np.isnan(terms[[0, 2, 3, 4]]).all() and terms[1, 0] == pytest.approx(0.002)
    assert m.jitter_mm(spike[:2]) is None


def test_jitter_through_evaluate():
    truth, est, _ = make_pair(*configuration(6, root=np.arange(6)[:, None] * [0.01, 0.0, 0.0]))
    kp = est.keypoints.copy()
    kp[3, :] += [0.0, 0.0, 0.004]  # every keypoint jumps 4 mm up in one frame
    row = m.evaluate(truth, replace(est, keypoints=kp))
    assert row["jitter_truth_mm"] == pytest.approx(0.0, abs=1e-9)
    assert row["jitter_mm"] == pytest.approx((2.0 + 4.0 + 2.0) / 4)  # 4 interior frames


# ------------------------------------------------------------------ ground contact


def test_ground_penetration_pure():
    agp, ngp = m.ground_penetration(np.array([0.0, 0.007, -0.02, 1e-9, np.nan]))
    assert agp == pytest.approx(7.0)
    assert ngp == pytest.approx({0: 75.0, 5: 75.0, 10: 100.0, 15: 100.0, 20: 100.0})
    assert m.ground_penetration(np.array([-0.01]))[0] is None
    assert m.ground_penetration(np.array([np.nan])) == (None, dict.fromkeys(m.NGP_THRESHOLDS_MM))
    heights = m.plane_heights(np.array([[0.0, 0.0, 0.05], [1.0, 2.0, 0.12]]), normal=[0, 0, 2.0], offset=0.2)
    np.testing.assert_allclose(heights, [-0.05, 0.02])
    np.testing.assert_allclose(m.penetration_depths(np.array([[0.01, -0.003], [0.02, 0.01]])), [0.003, -0.01])


@pytest.mark.parametrize("floor", [0.0, 0.3])
def test_ground_penetration_through_evaluate(floor):
    """A sole point 7 mm below the floor in 1 of 4 frames."""
    root = np.array([[0, 0, 0.0], [0, 0, -0.007], [0, 0, 0.02], [0, 0, 0.0]]) + [0, 0, floor]
    truth, est, kin = make_pair(*configuration(4, root=root))
    soles = m.sole_points(BODY, kin)
    assert soles.shape == (4, 2, 4, 3)
    np.testing.assert_allclose(soles[0, ..., 2], floor, atol=1e-12)  # rest soles on the floor
    row = m.evaluate(truth, est, scene=Scene(ground_offset=floor))
    assert row["agp_mm"] == pytest.approx(7.0)
    assert row["ngp_0mm_pct"] == pytest.approx(75.0)
    assert row["ngp_5mm_pct"] == pytest.approx(75.0)
    assert row["ngp_10mm_pct"] == pytest.approx(100.0)
    assert row["ngp_20mm_pct"] == pytest.approx(100.0)


def test_foot_skate_pure():
    p = np.zeros((5, 1, 2, 3))
    p[:, 0, :, 0] = np.array([0.0, 0.001, 0.003, 0.006, 0.010])[:, None]  # steps 1, 2, 3, 4 mm
    p[:, 0, :, 2] = np.arange(5)[:, None] * 0.05  # vertical motion does not count
    contacts = np.array([[True], [True], [True], [False], [True]])
    assert m.foot_skate_mm_per_frame(p, contacts) == pytest.approx(1.5)  # steps 0->1, 1->2
    assert m.foot_skate_mm_per_frame(p, contacts, frames=np.array([0, 1, 3, 4, 5])) == pytest.approx(1.0)
    assert m.foot_skate_mm_per_frame(p, np.zeros((5, 1), bool)) is None


def test_foot_skate_through_evaluate():
    n = 5
    root = np.arange(n)[:, None] * [0.003, 0.0, 0.0] + np.array([0, 0, 1, 0, 1])[:, None] * [0, 0, 0.01]
    contacts = np.zeros((n, 2), bool)
    contacts[:, 0] = True  # left foot planted in the truth, right foot in the air
    truth, est, _ = make_pair(*configuration(n, spread=0.0, root=root), contacts=contacts)
    row = m.evaluate(truth, est)
    assert row["foot_skate_mm_per_frame"] == pytest.approx(3.0)
    assert m.evaluate(replace(truth, contacts=None), est)["foot_skate_mm_per_frame"] is None


def test_sole_heights_in_contact_score_a_hovering_foot():
    heights = np.full((4, 2, 3), 0.5)
    heights[:, 0] = [[0.010, 0.012, 0.030], [0.008, 0.02, 0.02], [0.006, 0.01, 0.01], [0.5, 0.5, 0.5]]  # left hovers
    contacts = np.array([[True, False], [True, False], [True, False], [False, False]])
    mean, p95 = m.sole_heights_in_contact_mm(heights, contacts)
    assert mean == pytest.approx(8.0) and p95 == pytest.approx(np.percentile([10.0, 8.0, 6.0], 95))
    heights[1, 0, 0] = -0.004  # below the floor counts negative
    assert m.sole_heights_in_contact_mm(heights, contacts)[0] == pytest.approx(4.0)
    assert m.sole_heights_in_contact_mm(heights, np.zeros((4, 2), bool)) == (None, None)


def test_quiet_standing_force_reads_the_frames_where_the_truth_stands_still():
    n = 8
    root = np.zeros((n, 3))
    root[5:, 0] = 0.1 * np.arange(1, 4)  # walks off at 3 m/s from frame 5
    contacts = np.ones((n, 2), bool)
    contacts[2, 1] = False  # one foot lifted at frame 2
    truth, est, _ = make_pair(*configuration(n, root=root), contacts=contacts)
    force = np.array([1.0, 0.9, 5.0, 1.1, 1.0, 9.0, 9.0, 9.0])
    # quiet: frames 1, 3 (both feet, still; the ends have no central difference, 4-7 move)
    assert m.quiet_standing_force_bw(truth, est.stamps_ns, force) == pytest.approx((0.9 + 1.1) / 2)
    assert m.quiet_standing_force_bw(replace(truth, contacts=None), est.stamps_ns, force) is None
    assert m.quiet_standing_force_bw(replace(truth, contacts=np.zeros((n, 2), bool)), est.stamps_ns, force) is None
    # through evaluate, from a physics estimate's dynamics [N]
    weight = BODY.total_mass * m.GRAVITY_MPS2
    forces = np.zeros((n, 8, 3))
    forces[:, :, 2] = force[:, None] * weight / 8
    dynamics = Dynamics(np.zeros((n, 8, 3)), forces, np.zeros((n, 3)), np.full((n, 6), np.nan), np.zeros((n, 69)))
    assert m.evaluate(truth, replace(est, dynamics=dynamics))["quiet_standing_force_bw"] == pytest.approx((0.9 + 1.1) / 2)
    assert "quiet_standing_force_bw" not in m.evaluate(truth, est)


def test_estimated_contacts_follow_the_truths_rule_and_are_scored():
    stamps = np.arange(6) * 33_333_333
    p = np.zeros((6, 1, 1, 3))
    p[:, 0, 0, 2] = [0.01, 0.01, 0.01, 0.10, 0.01, 0.03]  # low, low, low, lifted, low, too high
    p[:, 0, 0, 0] = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    p[4:, 0, 0, 0] = [0.0, 0.01]  # the last steps slide at 0.3 m/s
    heights = p[..., 2]
    contacts = m.estimated_contacts(heights, p, stamps)
    assert contacts[:, 0].tolist() == [True, True, False, False, False, False]  # frame 2: speed from lifting
    truth = np.array([[True], [True], [True], [False], [True], [False]])
    precision, recall = m.contact_precision_recall_pct(contacts, truth)
    assert precision == pytest.approx(100.0) and recall == pytest.approx(50.0)
    assert m.contact_precision_recall_pct(np.zeros((6, 1), bool), truth) == (None, 0.0)


def test_contact_metrics_through_evaluate():
    n = 5
    contacts = np.zeros((n, 2), bool)
    contacts[:, 0] = True
    truth, est, _ = make_pair(*configuration(n, spread=0.0), contacts=contacts)
    row = m.evaluate(truth, est)
    for key in ["sole_height_contact_mm", "sole_height_contact_p95_mm", "contact_precision_pct", "contact_recall_pct"]:
        assert row[key] is not None, key
    assert abs(row["sole_height_contact_mm"]) < 1e-6  # the rest pose's soles are on the floor
    assert row["contact_recall_pct"] == pytest.approx(100.0)  # standing still on the floor
    assert row["contact_precision_pct"] == pytest.approx(50.0)  # the right foot stands too, not in the truth
    none = m.evaluate(replace(truth, contacts=None), est)
    assert none["sole_height_contact_mm"] is None and none["contact_recall_pct"] is None


# ------------------------------------------------------------------ calibration, bone lengths


def test_frames_at_times():
    stamps = np.arange(901, dtype=np.int64) * PERIOD_NS  # 0 .. 30 s at 30 Hz (stamps rounded down)
    assert m.frames_at_times(stamps, [0.0, 5.0, 5.02, 10.0, 30.0, 30.01, 30.02]) == [0, 150, 151, 300, 900, 900, None]
    assert m.frames_at_times(stamps[:900], [29.98, 30.0]) == [899, None]
    with pytest.raises(ValueError, match="increasing"):
        m.frames_at_times(stamps[::-1], [1.0])


def test_calibration_errors_static_and_series():
    n = 360  # 12 s at 30 Hz
    stamps = np.arange(n, dtype=np.int64) * PERIOD_NS
    q_true = lie.matrix_to_quat(lie.so3_exp(np.array([0.3, -0.2, 0.5])))
    q_static = lie.matrix_to_quat(lie.quat_to_matrix(q_true) @ lie.rot_x(np.radians(10.0)))
    err = m.calibration_errors_deg(stamps, q_static, q_true)
    assert err == pytest.approx({"5s": 10.0, "10s": 10.0, "30s": None, "end": 10.0})
    angle = 20.0 * (1.0 - np.arange(n) / (n - 1))
    q_series = lie.matrix_to_quat(lie.quat_to_matrix(q_true) @ lie.rot_z(np.radians(angle)))
    err = m.calibration_errors_deg(stamps, q_series, q_true)
    assert err["5s"] == pytest.approx(angle[150]) and err["10s"] == pytest.approx(angle[300])
    assert err["30s"] is None and err["end"] == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(ValueError, match="mounting"):
        m.calibration_errors_deg(stamps, q_series[:10], q_true)


def test_calibration_through_evaluate():
    q_true = lie.matrix_to_quat(lie.so3_exp(np.array([0.1, 0.2, 0.3])))
    truth, est, _ = make_pair(*configuration(10), imu_mountings={"l_wrist": q_true, "r_wrist": q_true})
    q_est = lie.matrix_to_quat(lie.quat_to_matrix(q_true) @ lie.rot_y(np.radians(6.0)))
    row = m.evaluate(truth, replace(est, imu_mountings={"l_wrist": q_est}), calibration_times_s=(0.1, 1.0))
    assert row["imu_offset_0.1s_deg/l_wrist"] == pytest.approx(6.0)
    assert row["imu_offset_0.1s_deg/r_wrist"] is None  # not calibrated by the method
    assert row["imu_offset_0.1s_deg"] == pytest.approx(6.0)
    assert row["imu_offset_1s_deg"] is None  # beyond the 0.33 s clip
    assert row["imu_offset_end_deg"] == pytest.approx(6.0)
    default = m.evaluate(truth, est)
    assert default["imu_offset_5s_deg"] is None and default["imu_offset_end_deg"] is None


def test_clock_offsets_are_scored_at_the_last_frame():
    truth, est, _ = make_pair(
        *configuration(10), imu_clock_offsets={"l_wrist": np.full(20, 0.02)}, headset_clock_offset_s=0.005
    )
    ramp = np.linspace(0.0, 0.004, 10)
    row = m.evaluate(truth, replace(est, imu_clock_offsets={"l_wrist": 0.015 + ramp}, headset_clock_offset_s=ramp))
    assert row["imu_clock_end_ms/l_wrist"] == pytest.approx(1.0)
    assert row["headset_clock_end_ms"] == pytest.approx(1.0)
    assert m.evaluate(truth, est)["headset_clock_end_ms"] is None  # not estimated
    assert row["imu_clock_determined_share"] is None  # no sigmas given


def test_only_the_clock_offsets_a_recording_determined_are_scored_as_determined():
    clocks = {"l_wrist": np.full(20, 0.02), "r_wrist": np.full(20, -0.01)}
    truth, est, _ = make_pair(*configuration(10), imu_clock_offsets=clocks)
    est = replace(
        est,
        imu_clock_offsets={"l_wrist": np.full(10, 0.021), "r_wrist": np.full(10, 0.0)},
        imu_clock_sigmas={"l_wrist": np.full(10, 0.001), "r_wrist": np.full(10, 0.04)},  # r_wrist: at its prior
    )
    row = m.evaluate(truth, est)
    assert row["imu_clock_end_ms"] == pytest.approx(5.5)
    assert row["imu_clock_determined_end_ms"] == pytest.approx(1.0)
    assert row["imu_clock_determined_share"] == pytest.approx(0.5)
    assert row["imu_clock_sigma_end_ms/r_wrist"] == pytest.approx(40.0)


def test_mounting_twist_swing_split():
    axis = np.array([0.1, -0.3, -1.0])  # any length, any direction
    a = _unit(axis)
    q_true = lie.matrix_to_quat(lie.so3_exp(np.array([0.2, -0.4, 0.1])))
    R_true = lie.quat_to_matrix(q_true)
    perp = _unit(np.cross(a, [1.0, 0.0, 0.0]))
    for twist, swing in ((12.0, 0.0), (0.0, 7.0), (25.0, 9.0)):
        # error in the segment frame: first the twist about the axis, then a swing of it
        E = lie.so3_exp(np.radians(swing) * perp) @ lie.so3_exp(np.radians(twist) * a)
        got = m.mounting_twist_swing_deg(lie.matrix_to_quat(E @ R_true), q_true, axis)
        assert got == pytest.approx((twist, swing), abs=1e-9)
        # the swing is the angle between the axis as the two mountings see it
        assert np.degrees(np.arccos(np.clip(a @ E @ a, -1, 1))) == pytest.approx(swing, abs=1e-6)
    assert np.isnan(m.mounting_twist_swing_deg(np.full(4, np.nan), q_true, axis)).all()


def test_mounting_split_through_evaluate_needs_the_rig():
    from egograph.recording import ImuPlacement, Rig

    q_true = lie.matrix_to_quat(lie.so3_exp(np.array([0.1, 0.2, 0.3])))
    truth, est, _ = make_pair(*configuration(10), imu_mountings={"l_wrist": q_true, "r_wrist": q_true})
    a = BODY.long_axes([sk.SEGMENT_INDEX["l_forearm"]])[0]
    twisted = lie.matrix_to_quat(lie.so3_exp(np.radians(15.0) * a) @ lie.quat_to_matrix(q_true))
    series = np.broadcast_to(twisted, (10, 4))  # per-frame: the last frame counts
    est = replace(est, imu_mountings={"l_wrist": series, "r_wrist": q_true})
    rig = Rig(cameras=(), imus=(ImuPlacement("l_wrist", "l_forearm", 0.9), ImuPlacement("r_wrist", "r_forearm", 0.9)),
              keypoint_names=sk.KEYPOINTS)
    row = m.evaluate(truth, est, rig=rig)
    assert row["imu_offset_end_deg/l_wrist"] == pytest.approx(15.0)
    assert row["imu_offset_twist_end_deg/l_wrist"] == pytest.approx(15.0)
    assert row["imu_offset_swing_end_deg/l_wrist"] == pytest.approx(0.0, abs=1e-6)
    assert row["imu_offset_twist_end_deg"] == pytest.approx(7.5)
    assert m.evaluate(truth, est)["imu_offset_twist_end_deg"] is None  # no rig, no segments


def test_bone_length_error():
    truth, est, _ = make_pair(*configuration(3))
    row = m.evaluate(truth, replace(est, bone_lengths=BODY.bone_lengths + 0.01))
    assert row["bone_length_cm"] == pytest.approx(1.0)
    assert m.evaluate(replace(truth, bone_lengths=None), est)["bone_length_cm"] is None
    assert m.bone_length_error_cm(np.array([0.3, np.nan]), np.array([0.32, 0.4])) == pytest.approx(2.0)


def test_perfect_estimate_is_all_zero_and_serialisable():
    truth, est, _ = make_pair(*configuration(5, spread=0.3))
    row = m.evaluate(truth, est)
    assert row["method"] == "perfect" and row["num_frames"] == 5
    for key in ("mpjpe_cm", "orientation_deg", "direction_deg", "bone_length_cm"):
        assert row[key] == pytest.approx(0.0, abs=1e-5), key
    assert row["jitter_mm"] == pytest.approx(row["jitter_truth_mm"]) and row["jitter_mm"] > 0
    json.dumps(row, allow_nan=False)


# ------------------------------------------------------------------ tables


def test_summarise_and_markdown_table():
    rows = [
        {"method": "a", "clip": "x", "seed": 0, "mpjpe_cm": 1.0, "agp_mm": None, "num_frames": 10},
        {"method": "a", "clip": "y", "seed": 1, "mpjpe_cm": 3.0, "agp_mm": 4.0, "num_frames": 20},
        {"method": "b", "clip": "x", "seed": 0, "mpjpe_cm": 2.0, "agp_mm": None},
    ]
    summary = m.summarise(rows)
    assert summary == [
        {"method": "a", "num_rows": 2, "mpjpe_cm": 2.0, "agp_mm": 4.0, "num_frames": 15.0},
        {"method": "b", "num_rows": 1, "mpjpe_cm": 2.0, "agp_mm": None, "num_frames": None},
    ]
    by_clip = m.summarise(rows, group_by=("method", "clip"))
    assert [(s["method"], s["clip"]) for s in by_clip] == [("a", "x"), ("a", "y"), ("b", "x")]
    table = m.markdown_table(summary, {"method": "method", "mpjpe_cm": "MPJPE [cm]", "agp_mm": "AGP [mm]"})
    assert table.splitlines() == [
        "| method | MPJPE [cm] | AGP [mm] |",
        "|---|---|---|",
        "| a | 2.00 | 4.00 |",
        "| b | 2.00 | n/a |",
    ]
