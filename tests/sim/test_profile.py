from pathlib import Path

import logging

import numpy as np
import pytest
import yaml

from egograph import lie
from egograph.sim.profile import ProfileError, load_profile, rig_from_profile

SHARED = Path(__file__).resolve().parents[2].parent / "shared"
SHARED_PROFILE = SHARED / "bench" / "profiles" / "egovip.yaml"
REALISTIC_PROFILE = SHARED / "bench" / "profiles" / "egovip-realistic.yaml"
PACKAGED = Path(__file__).resolve().parents[2] / "egograph" / "profiles" / "egovip.yaml"


@pytest.fixture(scope="module")
def profile():
    return load_profile()


def test_packaged_profile_is_the_shared_one(profile):
    if not SHARED_PROFILE.is_file():
        pytest.skip(f"shared profile not found at {SHARED_PROFILE}")
    assert load_profile(SHARED_PROFILE) == profile


def test_values(profile):
    assert profile.name == "egovip"
    assert (profile.camera_rate_hz, profile.imu_rate_hz) == (30.0, 60.0)
    assert (profile.head_frame.forward_m, profile.head_frame.up_m) == (0.09, 0.07)
    assert [c.name for c in profile.cameras] == ["left", "right"]
    assert len(profile.keypoints) == 15
    assert profile.detections.pixel_sigma == 3.0
    assert profile.detections.capsule_radius["torso"] == 0.15
    assert [p.name for p in profile.imus.placements] == ["l_wrist", "r_wrist", "l_ankle", "r_ankle"]
    assert profile.imus.placements[0].segment == "l_forearm" and profile.imus.placements[0].along == 0.9
    assert profile.imus.mounting_offset_deg == (5.0, 20.0)
    assert profile.ground_normal == (0.0, 0.0, 1.0)
    for c in profile.cameras:
        assert abs(c.horizontal_fov_deg() - c.fov_deg) < 1.0


def test_eight_imu_variant(profile):
    p8 = load_profile(variant="egovip8")
    assert p8.name == "egovip8"
    names = [p.name for p in p8.imus.placements]
    assert names[:4] == [p.name for p in profile.imus.placements]
    assert names[4:] == ["l_upper_arm", "r_upper_arm", "l_thigh", "r_thigh"]
    assert load_profile("egovip8") == p8
    assert load_profile(variant="egovip") == profile
    with pytest.raises(ProfileError, match="unknown variant"):
        load_profile(variant="egovip9")


def test_a_file_named_like_the_variant_gets_its_imus(tmp_path):
    root = yaml.safe_load(PACKAGED.read_text())
    root["name"] = "egovip8"
    path = tmp_path / "egovip8.yaml"
    path.write_text(yaml.safe_dump(root))
    assert len(load_profile(path).imus.placements) == 8


def test_rig_extrinsics(profile):
    rig = rig_from_profile(profile)
    assert rig.keypoint_names == profile.keypoints
    assert [i.name for i in rig.imus] == [p.name for p in profile.imus.placements]
    left, right = rig.camera("left"), rig.camera("right")
    for c, side in ((left, 1.0), (right, -1.0)):
        R = c.T_head_cam[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        axis = R[:, 2]  # optical axis in the head frame
        assert axis[2] < 0 and side * axis[1] > 0 and axis[0] > 0  # down, outwards, forward
        assert np.degrees(np.arccos(-axis[2])) == pytest.approx(20.0)  # 70 deg below the horizon
        assert np.degrees(np.arctan2(side * axis[1], axis[0])) == pytest.approx(10.0)
        # image x points to the right of the wearer (-y head), image y downwards-ish
        assert R[1, 0] < 0
        np.testing.assert_allclose(c.K, [[229, 0, 320], [0, 229, 240], [0, 0, 1]])
        np.testing.assert_array_equal(c.D, np.zeros(4))
    np.testing.assert_allclose(left.T_head_cam[:3, 3], [0.02, 0.07, -0.02])
    np.testing.assert_allclose(right.T_head_cam[:3, 3], [0.02, -0.07, -0.02])
    # R_head_cam = Rz(yaw) Ry(pitch) R0, with R0 looking along head x
    R0 = lie.rot_y(np.radians(-70)) @ lie.rot_z(np.radians(-10)) @ left.T_head_cam[:3, :3]
    np.testing.assert_allclose(R0 @ [0, 0, 1], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(R0 @ [1, 0, 0], [0, -1, 0], atol=1e-12)


def test_without_noise(profile):
    quiet = profile.without_noise()
    assert quiet.detections.pixel_sigma == 0 and quiet.detections.outlier_rate == 0
    assert quiet.imus.acc_sigma == 0 and quiet.imus.time_jitter == 0 and quiet.headset.sigma_t == 0
    assert quiet.imus.mounting_offset_deg == profile.imus.mounting_offset_deg


def _write(tmp_path, edit):
    root = yaml.safe_load(PACKAGED.read_text())
    edit(root)
    path = tmp_path / "profile.yaml"
    path.write_text(yaml.safe_dump(root))
    return path


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda r: r["detections"].pop("pixel_sigma"), r"detections\.pixel_sigma: missing key"),
        (lambda r: r.pop("imus"), r"imus: missing key"),
        (lambda r: r["detections"].update(outlier_rate=1.5), r"detections\.outlier_rate: must be <= 1"),
        (lambda r: r["imus"].update(mounting_offset_deg=[20, 5]), r"mounting_offset_deg: range must be"),
        (lambda r: r["imus"]["placement"]["l_wrist"].update(segment="l_hand_x"), r"unknown segment"),
        (lambda r: r["cameras"].update(model="pinhole"), r"opencv_fisheye"),
        (lambda r: r["cameras"]["left"].update(t=[0, 1]), r"cameras\.left\.t: expected a list of 3"),
        (lambda r: r.update(keypoints=["head", "nose"]), r"keypoints: unknown"),
        (lambda r: r.update(head_frame="somewhere"), r"head_frame: must state"),
        (lambda r: r["headset"].update(sigma_t="big"), r"headset\.sigma_t: expected a finite number"),
        (lambda r: r["cameras"].update(width=640.7), r"cameras\.width: expected a whole number, got 640\.7"),
        (lambda r: r["cameras"].update(height=0), r"cameras\.height: must be >= 1, got 0"),
        (lambda r: r["rates_hz"].update(imu=1e5), r"rates_hz\.imu: must be <= 2000\.0, got 100000\.0"),
        (lambda r: r["rates_hz"].update(camera=3000), r"rates_hz\.camera: must be <= 240\.0, got 3000\.0"),
        (lambda r: r["rates_hz"].update(camera=0.5), r"rates_hz\.camera: must be >= 1\.0, got 0\.5"),
        (lambda r: r["detections"]["capsule_radius"].update(forarm=0.04),
         r"capsule_radius\.forarm: unknown capsule group \(did you mean 'forearm'\?\)"),
    ],
)
def test_clear_errors(tmp_path, edit, message):
    path = _write(tmp_path, edit)
    with pytest.raises(ProfileError, match=message) as info:
        load_profile(path)
    assert str(path) in str(info.value)


def test_missing_file():
    with pytest.raises(FileNotFoundError, match="packaged profile"):
        load_profile("no-such-profile")


def _section(root, path):
    for key in path.split(".") if path else ():
        root = root[key]
    return root


@pytest.mark.parametrize(
    "section, typo, hint",
    [
        ("", "rate_hz", "rates_hz"),
        ("rates_hz", "imuu", "imu"),
        ("cameras", "fxx", "fx"),
        ("cameras.left", "pitch_down", "pitch_down_deg"),
        ("detections", "pixel_sigm", "pixel_sigma"),
        ("headset", "dropout_rat", "dropout_rate"),
        ("imus", "acc_sigm", "acc_sigma"),
        ("imus.placement.l_wrist", "alng", "along"),
        ("scene", "ground_plan", "ground_plane"),
        ("scene.ground_plane", "offest", "offset"),
        ("eight_imu_variant.l_thigh", "segmnt", "segment"),
    ],
)
def test_an_unknown_key_in_any_section_is_refused_with_the_closest_known_one(tmp_path, section, typo, hint):
    path = _write(tmp_path, lambda r: _section(r, section).update({typo: 1.0}))
    expected = f"{section + '.' if section else ''}{typo} (did you mean {hint!r}?)"
    with pytest.raises(ProfileError, match="does not implement") as info:
        load_profile(path)
    assert str(info.value).endswith(expected) and str(path) in str(info.value)


def test_every_unknown_key_is_named_in_one_error_without_a_suggestion_when_none_is_close(tmp_path):
    def edit(root):
        root["headset"].update(loop_closures=2)
        root["vicon"] = {"markers": 39}

    with pytest.raises(ProfileError) as info:
        load_profile(_write(tmp_path, edit))
    assert str(info.value).endswith(": vicon; headset.loop_closures")


def test_the_shipped_profiles_load_without_a_warning(caplog):
    with caplog.at_level(logging.WARNING, logger="egograph.sim.profile"):
        load_profile()
        load_profile("egovip8")
        if SHARED_PROFILE.is_file():
            load_profile(SHARED_PROFILE)
    assert caplog.records == []


def test_the_realistic_profile_loads_with_every_imperfection_read():
    if not REALISTIC_PROFILE.is_file():
        pytest.skip(f"shared profile not found at {REALISTIC_PROFILE}")
    p = load_profile(REALISTIC_PROFILE)
    assert p.name == "egovip-realistic"
    assert (p.detections.pixel_noise_dof, p.detections.frame_drop_rate) == (4.0, 0.02)
    assert (p.headset.drift_rot_deg_per_min, p.headset.dropout_burst_s, p.headset.relocalisation_step) == (1.0, 0.5, 0.02)
    assert (p.imus.gyro_bias_walk, p.imus.off_axis_m, p.imus.strap_slip_deg_per_min) == (0.0005, 0.02, 2.0)
    assert (p.clocks.imu_offset_s, p.clocks.headset_offset_s, p.clocks.drift_ppm) == ((-0.03, 0.03), 0.005, 20.0)
    assert p.calibration_error.rotation_sigma_deg == 1.0 and p.calibration_error.principal_point_sigma == 2.0
    assert load_profile().clocks.drift_ppm == 0 and load_profile().calibration_error.translation_sigma == 0


def test_the_detector_imperfections_are_read_and_checked(tmp_path):
    keys = dict(pixel_noise_dof=4, noise_correlation_s=0.15, keypoint_bias_m=0.02, confidence_overlap=0.1,
                frame_drop_rate=0.02)
    d = load_profile(_write(tmp_path, lambda r: r["detections"].update(keys))).detections
    assert {k: getattr(d, k) for k in keys} == keys
    assert load_profile().detections.pixel_noise_dof is None
    with pytest.raises(ProfileError, match=r"detections.pixel_noise_dof: must be > 2"):
        load_profile(_write(tmp_path, lambda r: r["detections"].update(pixel_noise_dof=2)))


def test_a_repeated_key_is_refused_with_its_line(tmp_path):
    """PyYAML would keep the second value silently."""
    lines = PACKAGED.read_text().splitlines()
    first = next(i for i, line in enumerate(lines) if line.strip().startswith("dropout_rate:"))
    lines.insert(first + 1, "  dropout_rate: 0.5")
    path = tmp_path / "profile.yaml"
    path.write_text("\n".join(lines) + "\n")
    message = rf"line {first + 2}: duplicate key 'dropout_rate' \(first on line {first + 1}\)"
    with pytest.raises(ProfileError, match=message) as info:
        load_profile(path)
    assert str(path) in str(info.value)


def test_a_yaml_merge_may_still_override_a_merged_key(tmp_path):
    lines = ["headset:\n  <<: {sigma_t: 0.5}" if line.startswith("headset:") else line
             for line in PACKAGED.read_text().splitlines()]
    path = tmp_path / "profile.yaml"
    path.write_text("\n".join(lines) + "\n")
    assert load_profile(path).headset.sigma_t == 0.005


def test_an_integer_valued_image_size_is_accepted_as_an_integer(tmp_path):
    path = _write(tmp_path, lambda r: r["cameras"].update(width=640.0))
    width = load_profile(path).cameras[0].width
    assert width == 640 and type(width) is int
