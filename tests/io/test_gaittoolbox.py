"""Tests of the Gait Reconstruction Toolbox importer on the real S02 walking trial."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from egograph import lie
from egograph.body import skeleton as sk
from egograph.io.gaittoolbox import NOMINAL_R_SEGMENT_SENSOR, SENSORS, load_gaittoolbox, nominal_sensor_frames

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "imu" / "gaittoolbox-s02-walk"
TRIAL = "S02-Trial-Walk-1"
NUM_SAMPLES = 955

pytestmark = pytest.mark.skipif(
    not DATA.is_dir(), reason=f"real IMU data not found at {DATA} (../shared beside the repo)"
)


@pytest.fixture(scope="module")
def rec():
    return load_gaittoolbox(DATA)


def kp(rec, name):
    return rec.truth.keypoints[:, sk.KEYPOINTS.index(name)]


# ---------------------------------------------------------------- contents


def test_loads_all_streams(rec):
    assert rec.headset is None
    assert rec.rig.cameras == ()
    assert rec.keypoints == {}
    names = {s.name for s in SENSORS}
    assert set(rec.imus) == names == {p.name for p in rec.rig.imus}
    assert len(names) == 9
    segs = {p.name: p.segment for p in rec.rig.imus}
    assert segs["l_shank"] == segs["l_shank2"] == "l_shank"
    assert all(p.segment in sk.SEGMENT_INDEX and 0.0 <= p.along <= 1.0 for p in rec.rig.imus)
    assert rec.rig.keypoint_names == sk.KEYPOINTS


def test_shapes_and_stamps(rec):
    truth = rec.truth
    assert truth.stamps_ns.dtype == np.int64
    assert truth.stamps_ns.shape == (NUM_SAMPLES,)
    assert np.all(np.diff(truth.stamps_ns) == 10_000_000)  # 100 Hz
    assert truth.keypoints.shape == (NUM_SAMPLES, 15, 3)
    assert truth.q_world_segment.shape == (NUM_SAMPLES, len(truth.segment_names), 4)
    assert truth.segment_names == ("pelvis", "l_thigh", "r_thigh", "l_shank", "r_shank", "l_foot", "r_foot")
    assert truth.contacts.shape == (NUM_SAMPLES, 2) and truth.contacts.dtype == bool
    for s in rec.imus.values():
        assert s.stamps_ns.dtype == np.int64
        np.testing.assert_array_equal(s.stamps_ns, truth.stamps_ns)
        assert np.all(np.diff(s.stamps_ns) > 0)
        assert s.q_world_sensor.shape == (NUM_SAMPLES, 4)
        assert s.specific_force.shape == s.angular_velocity.shape == (NUM_SAMPLES, 3)


def test_quaternions_unit(rec):
    qs = [s.q_world_sensor for s in rec.imus.values()]
    qs += [rec.truth.q_world_segment, *rec.truth.imu_world_alignment.values()]
    for q in qs:
        np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-9)


def test_keypoints_lower_body_only(rec):
    k = rec.truth.keypoints
    lower = [sk.KEYPOINTS.index(n) for n in ("pelvis", "l_hip", "r_hip", "l_knee", "r_knee", "l_ankle", "r_ankle")]
    upper = [i for i in range(len(sk.KEYPOINTS)) if i not in lower]
    assert np.all(np.isfinite(k[:, lower]))
    assert np.all(np.isnan(k[:, upper]))


def test_vicon_geometry_plausible(rec):
    for side in "lr":
        thigh = np.linalg.norm(kp(rec, f"{side}_hip") - kp(rec, f"{side}_knee"), axis=-1)
        shank = np.linalg.norm(kp(rec, f"{side}_knee") - kp(rec, f"{side}_ankle"), axis=-1)
        assert 0.35 < thigh.mean() < 0.5 and thigh.std() < 0.01
        assert 0.33 < shank.mean() < 0.48 and shank.std() < 0.01
        # z up: hip above knee above ankle, ankle near the floor
        assert np.all(kp(rec, f"{side}_hip")[:, 2] > kp(rec, f"{side}_knee")[:, 2])
        assert np.all(kp(rec, f"{side}_knee")[:, 2] > kp(rec, f"{side}_ankle")[:, 2])
        assert 0.03 < kp(rec, f"{side}_ankle")[:, 2].min() < 0.12
    assert 0.85 < np.median(kp(rec, "pelvis")[:, 2]) < 1.05
    hip_width = np.linalg.norm(kp(rec, "l_hip") - kp(rec, "r_hip"), axis=-1)
    assert 0.12 < hip_width.mean() < 0.25


def test_segment_frames_follow_egograph_convention(rec):
    truth = rec.truth
    R = lie.quat_to_matrix(truth.q_world_segment)
    seg = {n: R[:, i] for i, n in enumerate(truth.segment_names)}
    for side in "lr":
        # thigh z (up along the bone) = knee -> hip, shank z = ankle -> knee
        for s, (a, b) in {"thigh": ("knee", "hip"), "shank": ("ankle", "knee")}.items():
            d = kp(rec, f"{side}_{b}") - kp(rec, f"{side}_{a}")
            d /= np.linalg.norm(d, axis=-1, keepdims=True)
            assert np.einsum("ni,ni->n", seg[f"{side}_{s}"][:, :, 2], d).min() > 0.999
        # feet level and pointing forward (like the pelvis) while flat on the floor
        c = truth.contacts[:, "lr".index(side)]
        foot = seg[f"{side}_foot"][c]
        assert np.mean(foot[:, 2, 2]) > 0.99
        assert np.mean(np.einsum("ni,ni->n", foot[:, :, 0], seg["pelvis"][c][:, :, 0])) > 0.75  # toe-out, turns
    # pelvis y axis = right hip -> left hip
    lr = kp(rec, "l_hip") - kp(rec, "r_hip")
    lr /= np.linalg.norm(lr, axis=-1, keepdims=True)
    assert np.einsum("ni,ni->n", seg["pelvis"][:, :, 1], lr).min() > 0.999


def test_contacts_mean_foot_still(rec):
    truth = rec.truth
    dt = 0.01
    for i, side in enumerate("lr"):
        ankle = kp(rec, f"{side}_ankle")
        speed = np.linalg.norm(np.gradient(ankle, dt, axis=0), axis=-1)
        c = truth.contacts[:, i]
        assert 0.1 < c.mean() < 0.6
        assert np.median(speed[c]) < 0.1 < 0.5 < np.median(speed[~c])
        assert ankle[c, 2].mean() < ankle[~c, 2].mean()


def test_imu_specific_force_at_rest(rec):
    for s in rec.imus.values():
        norm = np.linalg.norm(s.specific_force, axis=-1)
        # the subject stands still at the start: ~9.8 m/s^2 at some samples
        assert np.min(np.abs(norm - 9.81)) < 0.05
        up = np.einsum("nij,nj->ni", lie.quat_to_matrix(s.q_world_sensor[:20]), s.specific_force[:20])
        np.testing.assert_allclose(up.mean(0), [0, 0, 9.81], atol=1.3)  # sensor world is z up


def test_gyro_in_sensor_frame(rec):
    s = rec.imus["pelvis"]
    R = lie.quat_to_matrix(s.q_world_sensor)
    omega_body = lie.so3_log(np.swapaxes(R[:-1], -1, -2) @ R[1:]) / 0.01
    gyr = 0.5 * (s.angular_velocity[:-1] + s.angular_velocity[1:])
    assert np.sqrt(np.mean((omega_body - gyr) ** 2)) < 0.1


def test_world_alignment_matches_vicon_acceleration(rec):
    """The yaw fix maps the l_shank sensor's world onto the Vicon world: its
    acceleration then matches the ankle's Vicon acceleration much better."""
    s = rec.imus["l_shank"]
    q_fix = rec.truth.imu_world_alignment["l_shank"]
    assert set(rec.truth.imu_world_alignment) == {"pelvis", "l_shank", "r_shank", "l_foot", "r_foot"}
    R_ws = lie.quat_to_matrix(s.q_world_sensor)
    a_world = np.einsum("nij,nj->ni", R_ws, s.specific_force) - [0, 0, 9.81]
    knee, ankle = kp(rec, "l_knee"), kp(rec, "l_ankle")
    p = 0.2 * knee + 0.8 * ankle
    a_vicon = np.gradient(np.gradient(p, 0.01, axis=0), 0.01, axis=0)
    kernel = np.ones(7) / 7
    a_vicon = np.stack([np.convolve(a_vicon[:, i], kernel, "same") for i in range(3)], -1)
    a_world = np.stack([np.convolve(a_world[:, i], kernel, "same") for i in range(3)], -1)
    rms_raw = np.sqrt(np.mean((a_world - a_vicon)[:, :2] ** 2))
    rms_fixed = np.sqrt(np.mean((a_world @ lie.quat_to_matrix(q_fix).T - a_vicon)[:, :2] ** 2))
    assert rms_fixed < 0.6 * rms_raw


def test_truth_mountings_explain_the_sensors(rec):
    """Vicon segment @ truth mounting reproduces each aligned sensor orientation
    (to soft-tissue motion), for the five sensors with a yaw fix only."""
    truth = rec.truth
    assert set(truth.imu_mountings) == set(truth.imu_world_alignment)
    R_seg = {n: lie.quat_to_matrix(truth.q_world_segment[:, i]) for i, n in enumerate(truth.segment_names)}
    segment = {s.name: s.segment for s in SENSORS}
    for name, q in truth.imu_mountings.items():
        R_meas = lie.quat_to_matrix(truth.imu_world_alignment[name]) @ lie.quat_to_matrix(rec.imus[name].q_world_sensor)
        R_model = R_seg[segment[name]] @ lie.quat_to_matrix(q)
        err = np.degrees(lie.rotation_angle(np.swapaxes(R_meas, -1, -2) @ R_model))
        assert np.median(err) < 12.0, (name, np.median(err))


def test_nominal_sensor_frames(rec):
    nominal = nominal_sensor_frames(rec)
    assert set(NOMINAL_R_SEGMENT_SENSOR) == {s.name for s in SENSORS}
    for R in NOMINAL_R_SEGMENT_SENSOR.values():
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
    for name, s in nominal.imus.items():
        raw = rec.imus[name]
        R_v, R_s = lie.quat_to_matrix(s.q_world_sensor), lie.quat_to_matrix(raw.q_world_sensor)
        # the same physical motion: world-frame specific force and angular velocity are unchanged
        np.testing.assert_allclose(np.einsum("nij,nj->ni", R_v, s.specific_force),
                                   np.einsum("nij,nj->ni", R_s, raw.specific_force), atol=1e-9)
        np.testing.assert_allclose(np.einsum("nij,nj->ni", R_v, s.angular_velocity),
                                   np.einsum("nij,nj->ni", R_s, raw.angular_velocity), atol=1e-9)
        # the nominal frame is segment-like: gravity along its z at the start (the pelvis sensor sits
        # on the sloping sacrum, so it is the furthest off)
        g = s.specific_force[:10].mean(axis=0)
        assert np.degrees(np.arccos(g[2] / np.linalg.norm(g))) < 35.0, name
    # the truth mountings follow: R_segment_v = R_segment_sensor R_n^T, within tens of degrees of identity
    for name, q in nominal.truth.imu_mountings.items():
        R = lie.quat_to_matrix(q)
        np.testing.assert_allclose(R, lie.quat_to_matrix(rec.truth.imu_mountings[name]) @ NOMINAL_R_SEGMENT_SENSOR[name].T, atol=1e-9)
        assert np.degrees(lie.rotation_angle(R)) < 35.0, name


# ---------------------------------------------------------------- bad input


def _small_copy(tmp_path: Path, rows: int = 40) -> Path:
    """Copy the trial's first ``rows`` samples (all files) into tmp_path."""
    out = tmp_path / "trial"
    parts = [("imu", f"{TRIAL}-*.csv"), ("vicon", f"{TRIAL}.csv"), ("step-detect", "*.csv"), ("calib", "*.txt")]
    for sub, pattern in parts:
        (out / sub).mkdir(parents=True, exist_ok=True)
        for f in (DATA / sub).glob(pattern):
            lines = f.read_text().splitlines()
            if sub != "calib":
                n_comment = sum(ln.startswith("//") for ln in lines)
                lines = lines[: n_comment + 1 + rows]
                lines = [re.sub(r"nSamples=\d+", f"nSamples={rows}", ln) for ln in lines]
            (out / sub / f.name).write_text("\n".join(lines) + "\n")
    return out


def _edit(path: Path, fn) -> None:
    path.write_text("\n".join(fn(path.read_text().splitlines())) + "\n")


def test_small_copy_loads(tmp_path):
    rec = load_gaittoolbox(_small_copy(tmp_path))
    assert rec.truth.keypoints.shape == (40, 15, 3)


def test_missing_file(tmp_path):
    d = _small_copy(tmp_path)
    victim = d / "imu" / f"{TRIAL}-L_LowLeg2.csv"
    victim.unlink()
    with pytest.raises(ValueError, match="L_LowLeg2.csv: file not found"):
        load_gaittoolbox(d)
    with pytest.raises(ValueError, match="not found"):
        load_gaittoolbox(tmp_path / "nowhere")


def test_wrong_column_names(tmp_path):
    d = _small_copy(tmp_path)
    f = d / "vicon" / f"{TRIAL}.csv"
    _edit(f, lambda ls: [ln.replace("LFEO_2", "LFEO_Y") for ln in ls])
    with pytest.raises(ValueError, match=r"S02-Trial-Walk-1\.csv: missing columns \['LFEO_2'\]"):
        load_gaittoolbox(d)


def test_nan_value(tmp_path):
    d = _small_copy(tmp_path)
    f = d / "imu" / f"{TRIAL}-R_Foot.csv"

    def put_nan(ls):
        i = next(k for k, ln in enumerate(ls) if ln.startswith("ori_")) + 5
        fields = ls[i].split(",")
        fields[5] = "NaN"  # acc_2
        ls[i] = ",".join(fields)
        return ls

    _edit(f, put_nan)
    with pytest.raises(ValueError, match=r"R_Foot\.csv: non-finite value in data row 4, column 'acc_2'"):
        load_gaittoolbox(d)


def test_sample_counts_differ(tmp_path):
    d = _small_copy(tmp_path)
    f = d / "step-detect" / f"{TRIAL}-revStepDetect.csv"
    _edit(f, lambda ls: ls[:-3])
    with pytest.raises(ValueError, match=r"revStepDetect\.csv: 37 samples but S02-Trial-Walk-1\.csv has 40"):
        load_gaittoolbox(d)


def test_header_fields_checked(tmp_path):
    d = _small_copy(tmp_path)
    f = d / "imu" / f"{TRIAL}-Pelvis.csv"
    _edit(f, lambda ls: [re.sub("nSamples=40", "nSamples=41", ln) for ln in ls])
    with pytest.raises(ValueError, match=r"Pelvis\.csv: header says nSamples=41"):
        load_gaittoolbox(d)
    d = _small_copy(tmp_path / "b")
    f = d / "vicon" / f"{TRIAL}.csv"
    _edit(f, lambda ls: [ln.replace("posUnit=m", "posUnit=mm") for ln in ls])
    with pytest.raises(ValueError, match=r"S02-Trial-Walk-1\.csv: header says posUnit=mm, expected m"):
        load_gaittoolbox(d)


def test_non_unit_quaternion(tmp_path):
    d = _small_copy(tmp_path)
    f = d / "imu" / f"{TRIAL}-L_UpLeg.csv"

    def scale_q(ls):
        i = next(k for k, ln in enumerate(ls) if ln.startswith("ori_")) + 3
        fields = ls[i].split(",")
        fields[:4] = [str(2 * float(x)) for x in fields[:4]]
        ls[i] = ",".join(fields)
        return ls

    _edit(f, scale_q)
    with pytest.raises(lie.QuaternionError, match=r"L_UpLeg\.csv.*index \(2,\) has norm 2"):
        load_gaittoolbox(d)


def test_bad_calibration(tmp_path):
    d = _small_copy(tmp_path)
    f = d / "calib" / f"{TRIAL}-Calib-SensorYawFixWorldFrame.txt"
    _edit(f, lambda ls: [ls[0], "Pelvis,0.5,0,0,0", *ls[2:]])
    with pytest.raises(ValueError, match=r"SensorYawFixWorldFrame\.txt \(Pelvis\).*norm"):
        load_gaittoolbox(d)
    _edit(f, lambda ls: ["name,a,b,c,d", *ls[1:]])
    with pytest.raises(ValueError, match=r"SensorYawFixWorldFrame\.txt: header must be"):
        load_gaittoolbox(d)


def test_bad_step_flags(tmp_path):
    d = _small_copy(tmp_path)
    f = d / "step-detect" / f"{TRIAL}-revStepDetect.csv"
    _edit(f, lambda ls: [ls[0], "2,1", *ls[2:]])
    with pytest.raises(ValueError, match=r"revStepDetect\.csv: step flags must be 0 or 1"):
        load_gaittoolbox(d)
