"""``egograph import``: a real rig's files assembled into a recording.

The example files (``tests/io/data/import_example``, written by its
``make_example.py`` from a simulated recording) are imported and compared
with that recording, smoothed and viewed; each reader's malformed inputs
get a clear error naming the file.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from egograph import lie
from egograph.body import skeleton as sk
from egograph.cli import main
from egograph.io.importers import ImportFileError
from egograph.io.importers.calibration_files import read_kalibr_camchain, read_opencv_fisheye
from egograph.io.importers.imu_files import read_imu_csv
from egograph.io.importers.keypoint_files import COCO17, read_coco17, read_openpose25
from egograph.io.importers.rig_file import import_recording
from egograph.io.importers.trajectory_files import read_aria_trajectory, read_tum
from egograph.solvers.batch import smooth

EXAMPLE = Path(__file__).parent / "data" / "import_example"
sys.path.insert(0, str(EXAMPLE))
import make_example  # noqa: E402

COCO_KEYPOINTS = [sk.KEYPOINTS.index(k) for k in sk.KEYPOINTS if k not in ("head", "neck", "pelvis")]


@pytest.fixture(scope="module")
def sim():
    return make_example.simulated()


@pytest.fixture(scope="module")
def imported():
    return import_recording(EXAMPLE / "rig.yaml")


def world_shift(imported, sim) -> np.ndarray:
    """The tracker world's horizontal origin: the import keeps it (any origin is a world)."""
    return np.array([make_example.p_TRACKER_WORLD[0], -make_example.p_TRACKER_WORLD[2], 0.0])


# ---------------------------------------------------------------- the example


def test_the_example_imports_as_the_recording_it_was_written_from(imported, sim):
    h, h0 = imported.headset, sim.headset
    assert np.abs(h.stamps_ns - h0.stamps_ns).max() <= 500  # written in us
    assert np.abs(h.p_world_head - world_shift(imported, sim) - h0.p_world_head).max() < 2e-6 + 1e-4  # floor: 0.1 mm
    dR = np.swapaxes(lie.quat_to_matrix(h0.q_world_head), -1, -2) @ lie.quat_to_matrix(h.q_world_head)
    assert np.degrees(lie.rotation_angle(dR)).max() < 1e-3
    for c0, c in zip(sim.rig.cameras, imported.rig.cameras):
        assert c.name == c0.name and (c.width, c.height) == (c0.width, c0.height)
        np.testing.assert_allclose(c.T_head_cam, c0.T_head_cam, atol=1e-9)
        np.testing.assert_allclose(c.K, c0.K, atol=1e-4)
    for name, kp0 in sim.keypoints.items():
        kp = imported.keypoints[name]
        assert np.abs(kp.stamps_ns - kp0.stamps_ns).max() <= 500
        assert np.all(np.isnan(kp.depth))
        reported = kp0.visible[:, COCO_KEYPOINTS] & np.isfinite(kp0.pixels[:, COCO_KEYPOINTS, 0])
        np.testing.assert_array_equal(kp.visible[:, COCO_KEYPOINTS], reported)
        assert not kp.visible[:, [sk.KEYPOINTS.index("neck"), sk.KEYPOINTS.index("pelvis")]].any()
        assert np.abs(kp.pixels[:, COCO_KEYPOINTS][reported] - kp0.pixels[:, COCO_KEYPOINTS][reported]).max() <= 0.005
    assert [p.name for p in imported.rig.imus] == [p.name for p in sim.rig.imus]
    for name, s0 in sim.imus.items():
        s = imported.imus[name]  # each file in its own dialect and on its own clock
        assert np.abs(s.stamps_ns - s0.stamps_ns).max() <= 50_000  # Xsens SampleTimeFine: 100 us
        np.testing.assert_allclose(s.q_world_sensor, s0.q_world_sensor, atol=2e-6)
        np.testing.assert_allclose(s.specific_force, s0.specific_force, atol=1e-5)
        np.testing.assert_allclose(s.angular_velocity, s0.angular_velocity, atol=1e-5)


def _mpjpe_cm(rec, truth, shift) -> float:
    est, _ = smooth(rec)
    n = len(est.stamps_ns)
    return 100 * float(np.nanmean(np.linalg.norm(est.keypoints - shift - truth.keypoints[:n], axis=-1)))


def test_the_imported_example_smooths_as_well_as_the_same_measurements_simulated(imported, sim):
    """The same information simulated (no depth, no head/neck/pelvis
    detections, as COCO gives) and imported smooth to the same accuracy."""
    def as_coco(kp):
        v, c = kp.visible.copy(), kp.confidence.copy()
        absent = [k for k in range(len(sk.KEYPOINTS)) if k not in COCO_KEYPOINTS]
        v[:, absent], c[:, absent] = False, 0.0
        return dataclasses.replace(kp, depth=np.full_like(kp.depth, np.nan), visible=v, confidence=c)

    same = dataclasses.replace(sim, truth=None, keypoints={n: as_coco(k) for n, k in sim.keypoints.items()})
    reference = _mpjpe_cm(same, sim.truth, 0.0)
    got = _mpjpe_cm(imported, sim.truth, world_shift(imported, sim))
    assert reference < 3.0
    assert got < 1.05 * reference


def test_import_smooth_and_view_from_the_command_line(tmp_path, capsys):
    rec, est, rrd = tmp_path / "rec.mcap", tmp_path / "est.mcap", tmp_path / "view.rrd"
    assert main(["import", str(EXAMPLE / "rig.yaml"), "--out", str(rec)]) == 0
    assert "camera left 91 frames" in capsys.readouterr().out
    argv = ["smooth", str(rec), "--out", str(est), "--iterations", "2", "--no-progress", "--export", "smpl,c3d,trc,mot"]
    assert main(argv) == 0
    assert all((tmp_path / f"est{suffix}").stat().st_size > 0 for suffix in (".smpl.npz", ".c3d", ".trc", ".mot"))
    assert main(["view", str(rec), "--estimate", str(est), "--rrd", str(rrd)]) == 0
    assert rrd.stat().st_size > 0
    capsys.readouterr()
    assert main(["smooth", str(rec), "--out", str(tmp_path / "x.mcap"), "--export", "fbx"]) != 0
    assert "--export" in capsys.readouterr().err and not (tmp_path / "x.mcap").exists()


def test_import_never_writes_over_one_of_its_inputs(tmp_path, capsys):
    folder = tmp_path / "example"
    shutil.copytree(EXAMPLE, folder)
    before = (folder / "trajectory.tum").read_bytes()
    assert main(["import", str(folder / "rig.yaml"), "--out", str(folder / "trajectory.tum")]) != 0
    assert "is the input file" in capsys.readouterr().err
    assert (folder / "trajectory.tum").read_bytes() == before


def test_openpose_opencv_and_aria_files_of_the_same_device_import_alike(imported):
    other = import_recording(EXAMPLE / "rig_openpose.yaml")
    for c0, c in zip(imported.rig.cameras, other.rig.cameras):
        np.testing.assert_allclose(c.T_head_cam, c0.T_head_cam, atol=1e-9)
        np.testing.assert_allclose(c.K, c0.K, atol=1e-4)
    n = make_example.OPENPOSE_FRAMES
    for name, kp in other.keypoints.items():
        kp0 = imported.keypoints[name]
        assert len(kp.stamps_ns) == n and np.abs(kp.stamps_ns - kp0.stamps_ns[:n]).max() <= 500
        m = kp0.visible[:n]
        np.testing.assert_array_equal(kp.visible[:, COCO_KEYPOINTS], m[:, COCO_KEYPOINTS])
        np.testing.assert_allclose(kp.pixels[m], kp0.pixels[:n][m])
    np.testing.assert_allclose(other.headset.p_world_head, imported.headset.p_world_head[:n], atol=1e-5)


# ---------------------------------------------------------------- keypoint files


def _coco(tmp_path, entries, name="det.json") -> Path:
    path = tmp_path / name
    path.write_text(json.dumps(entries))
    return path


def _person(scale: float, score: float) -> list[float]:
    return [v for i in range(len(COCO17)) for v in (100 + scale * i, 200 + i, score)]


def test_coco_keeps_the_highest_scoring_person_and_maps_the_limbs(tmp_path):
    det = read_coco17(_coco(tmp_path, [
        {"image_id": 7, "keypoints": _person(1, 0.3)},
        {"image_id": 7, "keypoints": _person(2, 0.9)},
        {"image_id": 9, "keypoints": _person(3, 0.8)},
    ]))
    assert det.num_frames == 2
    wrist = sk.KEYPOINTS.index("l_wrist")
    np.testing.assert_allclose(det.pixels[0, wrist], [100 + 2 * COCO17.index("left_wrist"), 200 + 9])
    assert det.confidence[0, wrist] == 0.9 and det.confidence[1, wrist] == 0.8
    assert np.all(det.confidence[:, sk.KEYPOINTS.index("neck")] == 0)


def test_coco_dataset_files_read_visibility_flags_and_keep_images_without_people(tmp_path):
    flags = _person(1, 2)
    flags[3 * COCO17.index("left_knee") + 2] = 1
    flags[3 * COCO17.index("left_ankle") + 2] = 0
    det = read_coco17(_coco(tmp_path, {"images": [{"id": 1}, {"id": 2}],
                                       "annotations": [{"image_id": 1, "keypoints": flags}]}))
    assert det.num_frames == 2 and not np.any(det.confidence[1] > 0)
    c = det.confidence[0]
    assert c[sk.KEYPOINTS.index("l_hip")] == 1.0 and c[sk.KEYPOINTS.index("l_knee")] == 0.5
    assert c[sk.KEYPOINTS.index("l_ankle")] == 0 and np.isnan(det.pixels[0, sk.KEYPOINTS.index("l_ankle")]).all()


@pytest.mark.parametrize("entries, message", [
    ([{"image_id": 1, "keypoints": [1, 2, 3]}], "expected 51 numbers"),
    ([{"keypoints": _person(1, 0.5)}], "needs 'image_id'"),
    ({"people": []}, "COCO results list"),
    ([{"image_id": 1, "keypoints": _person(1, 0.5), "keypoint_scores": [2] * 17}], "keypoint_scores"),
])
def test_malformed_coco_files_are_refused(tmp_path, entries, message):
    with pytest.raises(ImportFileError, match=message):
        read_coco17(_coco(tmp_path, entries))


def test_openpose_directories_need_numbered_frames(tmp_path):
    with pytest.raises(ImportFileError, match="no \\*_keypoints.json"):
        read_openpose25(tmp_path)
    (tmp_path / "a_000000000001_keypoints.json").write_text(json.dumps({"people": [{"pose_keypoints_2d": [1, 2]}]}))
    with pytest.raises(ImportFileError, match="expected 75 numbers"):
        read_openpose25(tmp_path)


# ---------------------------------------------------------------- calibration files


def test_kalibr_models_egograph_cannot_project_are_refused(tmp_path):
    text = (EXAMPLE / "camchain.yaml").read_text().replace("distortion_model: equidistant", "distortion_model: radtan", 1)
    (tmp_path / "c.yaml").write_text(text)
    with pytest.raises(ImportFileError, match="radtan is not supported"):
        read_kalibr_camchain(tmp_path / "c.yaml")


def test_kalibr_poses_must_be_rigid(tmp_path):
    text = (EXAMPLE / "camchain.yaml").read_text().replace("T_cam_imu: [[", "T_cam_imu: [[2.0, ", 1)
    (tmp_path / "c.yaml").write_text(text)
    with pytest.raises(ImportFileError, match="cam0: T_cam_imu"):
        read_kalibr_camchain(tmp_path / "c.yaml")


def test_opencv_fisheye_yaml_needs_its_distortion(tmp_path):
    text = (EXAMPLE / "left_opencv.yaml").read_text()
    intr = read_opencv_fisheye(EXAMPLE / "left_opencv.yaml")
    assert (intr.width, intr.height) == (640, 480) and intr.K[0, 0] == pytest.approx(229.0)
    (tmp_path / "c.yaml").write_text(text.split("D:")[0])
    with pytest.raises(ImportFileError, match="needs K .* and D"):
        read_opencv_fisheye(tmp_path / "c.yaml")


# ---------------------------------------------------------------- trajectories


def test_tum_lines_have_eight_numbers(tmp_path):
    (tmp_path / "t.txt").write_text("# t x y z qx qy qz qw\n0.0 1 2 3 0 0 0\n")
    with pytest.raises(ImportFileError, match="8 numbers per line"):
        read_tum(tmp_path / "t.txt")
    (tmp_path / "t.txt").write_text("0.0 1 2 3 0 0 0 1\n0.0 1 2 3 0 0 0 1\n")
    with pytest.raises(ImportFileError, match="line|row 2"):
        read_tum(tmp_path / "t.txt")
    (tmp_path / "t.txt").write_text("0.0 1 2 3 0 0 0 1\n0.1 1 2 3 0 0 0 1.5\n")
    with pytest.raises(ImportFileError, match="norm 1.5"):
        read_tum(tmp_path / "t.txt")


def test_aria_needs_its_columns_and_gives_its_gravity(tmp_path):
    traj = read_aria_trajectory(EXAMPLE / "closed_loop_trajectory.csv")
    np.testing.assert_allclose(traj.gravity_world, [0, -9.81, 0], atol=1e-6)
    text = (EXAMPLE / "closed_loop_trajectory.csv").read_text().replace("gravity_z_world", "gravity_w_world")
    (tmp_path / "a.csv").write_text(text)
    with pytest.raises(ImportFileError, match="gravity_z_world"):
        read_aria_trajectory(tmp_path / "a.csv")


# ---------------------------------------------------------------- IMU files


def _imu(tmp_path, header: str, rows: list[str]) -> Path:
    path = tmp_path / "imu.csv"
    path.write_text("\n".join([header, *rows]) + "\n")
    return path


ROW = "{t},1,0,0,0,0,0,9.81,0.1,0,0"


def test_imu_rows_with_nan_are_dropped_and_logged(tmp_path, caplog):
    rows = [ROW.format(t=0.0), "0.01,nan,0,0,0,0,0,9.81,0,0,0", ROW.format(t=0.02)]
    with caplog.at_level(logging.WARNING):
        s = read_imu_csv(_imu(tmp_path, "t_s,qw,qx,qy,qz,ax,ay,az,gx,gy,gz", rows), "x")
    assert s.stamps_ns.tolist() == [0, 20_000_000] and "1 of 3 sample rows" in caplog.text


@pytest.mark.parametrize("header, rows, message", [
    ("t_s,qw,qx,qy,qz,ax,ay,az,gx,gy", [ROW.format(t=0)[:-2]], "no column for \\['gz'\\]"),
    ("t_s,qw,qx,qy,qz,freeacc_x,freeacc_y,freeacc_z,gx,gy,gz", [ROW.format(t=0)], "free acceleration"),
    ("t,qw,qx,qy,qz,ax,ay,az,gx,gy,gz", [ROW.format(t=0)], "unit is unknown"),
    ("t_s,qw,qx,qy,qz,ax,ay,az,gx,gy,gz", [ROW.format(t=1), ROW.format(t=0.5)], "row 2: time 0.5 is not after"),
    ("t_s,qw,qx,qy,qz,ax,ay,az,gx,gy,gz", ["0,2,0,0,0,0,0,9.81,0,0,0"], "norm 2"),
    ("t_s,qw,qx,qy,qz,ax,ay,az,gx,gy,gz", ["0,1,0,0,0,0,0,9.81,0,0"], "line 2: 10 fields, expected 11"),
])
def test_malformed_imu_files_are_refused(tmp_path, header, rows, message):
    with pytest.raises(ImportFileError, match=message):
        read_imu_csv(_imu(tmp_path, header, rows), "x")


def test_a_headerless_imu_file_needs_its_column_order(tmp_path):
    path = tmp_path / "imu.csv"
    path.write_text(ROW.format(t=5) + "\n")
    with pytest.raises(ImportFileError, match="no header line"):
        read_imu_csv(path, "x")
    s = read_imu_csv(path, "x", columns=("t", "qw", "qx", "qy", "qz", "ax", "ay", "az", "gx", "gy", "gz"), time_unit="ms")
    assert s.stamps_ns.tolist() == [5_000_000]


# ---------------------------------------------------------------- rig files


def _rig(tmp_path, edit) -> Path:
    folder = tmp_path / "example"
    if not folder.exists():
        shutil.copytree(EXAMPLE, folder)
    text = edit((EXAMPLE / "rig.yaml").read_text())
    (folder / "rig.yaml").write_text(text)
    return folder / "rig.yaml"


def test_unknown_rig_keys_are_refused_with_a_hint(tmp_path):
    rig = _rig(tmp_path, lambda t: t.replace("floor: {head_height_m", "floor: {head_heigth_m"))
    with pytest.raises(ImportFileError, match="head_heigth_m \\(did you mean 'head_height_m'\\?\\)"):
        import_recording(rig)


def test_the_floor_must_be_given_once(tmp_path):
    rig = _rig(tmp_path, lambda t: t.replace("floor: {head_height_m: ", "floor: {z_m: 0, head_height_m: "))
    with pytest.raises(ImportFileError, match="exactly one of z_m"):
        import_recording(rig)


def test_boxes_in_the_rig_file_become_the_scene(tmp_path):
    box = "\nboxes:\n  - {center: [0.55, 0.0, 0.1], half_extents: [0.25, 0.5, 0.1]}\n"
    rec = import_recording(_rig(tmp_path, lambda t: t + box))
    (b,) = rec.scene.boxes
    np.testing.assert_allclose(b.center, [0.55, 0.0, 0.1])
    np.testing.assert_allclose(b.half_extents, [0.25, 0.5, 0.1])
    assert rec.scene.support_offsets(np.array([0.5, 0.0, 0.25])) == pytest.approx(0.2)
    for bad, message in (
        ("\nboxes: {center: [0, 0, 0]}\n", "expected a list of boxes"),
        ("\nboxes:\n  - {center: [0, 0, 0.1], half_extents: [0.2, 0.2, 0]}\n", r"boxes\[0\].half_extents: must be positive"),
        ("\nboxes:\n  - {centre: [0, 0, 0.1], half_extents: [0.2, 0.2, 0.1]}\n", "centre \\(did you mean 'center'\\?\\)"),
    ):
        with pytest.raises(ImportFileError, match=message):
            import_recording(_rig(tmp_path, lambda t, bad=bad: t + bad))


def test_a_stream_on_another_clock_is_refused_with_the_offset_it_needs(tmp_path):
    rig = _rig(tmp_path, lambda t: t.replace("clock_offset_s: 0.00}", "clock_offset_s: 100.00}", 1))
    with pytest.raises(ImportFileError, match="IMU l_wrist: .* do not overlap .* clock_offset_s 0.000000 would"):
        import_recording(rig)


def test_a_missing_file_is_named_with_its_key(tmp_path):
    rig = _rig(tmp_path, lambda t: t.replace("file: trajectory.tum", "file: nowhere.tum"))
    with pytest.raises(ImportFileError, match="headset.file: no such file .*nowhere.tum"):
        import_recording(rig)


def test_clock_offsets_move_a_stream_onto_the_cameras_clock(tmp_path, imported):
    rig = _rig(tmp_path, lambda t: t.replace("clock_offset_s: 0.00}", "clock_offset_s: 0.02}", 1))
    shifted = import_recording(rig)
    def from_first_frame(rec):
        return rec.imus["l_wrist"].stamps_ns - rec.keypoints["left"].stamps_ns[0]

    assert np.all(from_first_frame(shifted) - from_first_frame(imported) == -20_000_000)
    assert min(shifted.imus["l_wrist"].stamps_ns[0], shifted.keypoints["left"].stamps_ns[0]) == 0  # MCAP: unsigned


# ---------------------------------------------------------------- Xsens MVNX


def _mvnx(path: Path, n: int = 12, rate_hz: float = 60.0, omega=(0.0, 0.0, 2.0)) -> dict:
    """A small MVNX file: every mapped segment, one sensor on the pelvis
    turning at a constant rate ``omega`` [rad/s] (sensor frame)."""
    from egograph.io.importers.mvnx import KEYPOINT_SEGMENT, SEGMENT_MAP

    segments = sorted(set(SEGMENT_MAP.values()) | set(KEYPOINT_SEGMENT.values()))
    rng = np.random.default_rng(3)
    t = np.arange(n) / rate_hz
    R_sensor = lie.rot_x(0.3) @ lie.so3_exp(t[:, None] * np.asarray(omega))
    free = rng.normal(size=(n, 3))
    p = rng.normal(size=(n, len(segments), 3))
    q = lie.matrix_to_quat(lie.so3_exp(rng.normal(size=(n, len(segments), 3)) * 0.3))
    def nums(a) -> str:
        return " ".join(f"{v:.17g}" for v in np.ravel(a))

    frames = [f'<frame time="0" type="tpose"><orientation>{" ".join(["1 0 0 0"] * len(segments))}</orientation></frame>']
    for k in range(n):
        frames.append(
            f'<frame time="{t[k] * 1e3:.6f}" index="{k}" type="normal">'
            f'<orientation>{nums(q[k])}</orientation><position>{nums(p[k])}</position>'
            f'<sensorFreeAcceleration>{nums(free[k])}</sensorFreeAcceleration>'
            f'<sensorOrientation>{nums(lie.matrix_to_quat(R_sensor[k]))}</sensorOrientation></frame>'
        )
    path.write_text(
        '<?xml version="1.0"?><mvnx version="4" xmlns="http://www.xsens.com/mvn/mvnx">'
        f'<subject frameRate="{rate_hz}"><segments>{"".join(f"<segment label={s!r}/>" for s in segments)}</segments>'
        '<sensors><sensor label="Pelvis"/></sensors>'
        f'<frames>{"".join(frames)}</frames></subject></mvnx>'
    )
    return {"segments": segments, "p": p, "q": q, "R_sensor": R_sensor, "free": free, "t": t}


def test_mvnx_segments_become_the_truth_and_its_sensors_imu_streams(tmp_path):
    from egograph.io.importers.mvnx import GRAVITY, mvnx_imu, mvnx_truth

    suit = _mvnx(tmp_path / "suit.mvnx")
    truth = mvnx_truth(tmp_path / "suit.mvnx")
    assert truth.stamps_ns[1] - truth.stamps_ns[0] == round(1e9 / 60)
    np.testing.assert_allclose(truth.keypoints[:, sk.KEYPOINTS.index("l_knee")],
                               suit["p"][:, suit["segments"].index("LeftLowerLeg")])
    np.testing.assert_allclose(truth.q_world_segment[:, truth.segment_names.index("r_forearm")],
                               suit["q"][:, suit["segments"].index("RightForeArm")], atol=1e-12)
    imu = mvnx_imu(tmp_path / "suit.mvnx", "Pelvis", "pelvis")
    np.testing.assert_allclose(imu.angular_velocity, np.tile([0.0, 0.0, 2.0], (12, 1)), atol=1e-6)
    expected = np.einsum("nji,nj->ni", suit["R_sensor"], suit["free"] + [0, 0, GRAVITY])
    np.testing.assert_allclose(imu.specific_force, expected, atol=1e-9)


def test_a_rig_of_an_mvnx_suit_imports_with_its_truth(tmp_path):
    from egograph.io.mcap import read_recording, write_recording

    _mvnx(tmp_path / "suit.mvnx")
    (tmp_path / "rig.yaml").write_text(
        "imus:\n  pelvis: {file: suit.mvnx, mvnx_sensor: Pelvis, segment: pelvis, along: 0.5}\n"
        "truth: {format: mvnx, file: suit.mvnx}\n"
    )
    rec = import_recording(tmp_path / "rig.yaml")
    assert rec.imus["pelvis"].stamps_ns[0] == 0 and rec.truth.stamps_ns[0] == 0
    write_recording(tmp_path / "rec.mcap", rec)
    back = read_recording(tmp_path / "rec.mcap")
    np.testing.assert_allclose(back.truth.keypoints, rec.truth.keypoints)
    (tmp_path / "rig.yaml").write_text("imus:\n  pelvis: {file: suit.mvnx, mvnx_sensor: LeftHand, segment: pelvis, along: 0.5}\n")
    with pytest.raises(ImportFileError, match="no sensor 'LeftHand'; it has \\['Pelvis'\\]"):
        import_recording(tmp_path / "rig.yaml")


def test_malformed_mvnx_files_are_refused(tmp_path):
    from egograph.io.importers.mvnx import read_mvnx

    (tmp_path / "a.mvnx").write_text("<mvnx><subject>")
    with pytest.raises(ImportFileError, match="not valid XML"):
        read_mvnx(tmp_path / "a.mvnx")
    _mvnx(tmp_path / "b.mvnx")
    text = (tmp_path / "b.mvnx").read_text().replace("<sensorOrientation>", "<sensorOrientation>2 ", 1)
    (tmp_path / "b.mvnx").write_text(text)
    with pytest.raises(ImportFileError, match="sensorOrientation: .* numbers, expected 4"):
        read_mvnx(tmp_path / "b.mvnx")


def test_values_no_device_reports_are_refused_naming_their_file(tmp_path):
    rig = _rig(tmp_path, lambda t: t)
    csv = rig.parent / "r_ankle.csv"
    lines = csv.read_text().splitlines()
    fields = lines[5].split(",")
    fields[5] = "1e30"
    lines[5] = ",".join(fields)
    csv.write_text("\n".join(lines) + "\n")
    with pytest.raises(ImportFileError, match="IMU r_ankle .*r_ankle.csv.* no device reports .*specific_force"):
        import_recording(rig)


def test_a_tracking_dropout_leaves_its_frames_without_a_headset_pose(tmp_path, imported):
    rig = _rig(tmp_path, lambda t: t)
    tum = rig.parent / "trajectory.tum"
    lines = tum.read_text().splitlines()
    tum.write_text("\n".join(lines[:30] + lines[40:]) + "\n")  # a comment line, then poses 29-38 (0.33 s) lost
    rec = import_recording(rig)
    assert len(rec.headset.stamps_ns) == len(imported.headset.stamps_ns) - 10  # the frames of the gap
    np.testing.assert_allclose(rec.headset.p_world_head[:29], imported.headset.p_world_head[:29])


def test_the_example_suit_file_gives_the_imus_and_the_reference(sim):
    rec = import_recording(EXAMPLE / "rig_mvnx.yaml")
    n = make_example.MVNX_FRAMES
    np.testing.assert_allclose(rec.truth.keypoints, sim.truth.keypoints[:n], atol=1e-6)
    k = rec.truth.segment_names.index("l_shank")
    np.testing.assert_allclose(rec.truth.q_world_segment[:, k],
                               sim.truth.q_world_segment[:n, sim.truth.segment_names.index("l_shank")], atol=2e-6)
    for name, s in rec.imus.items():
        s0 = sim.imus[name]
        nearest = np.argmin(np.abs(s0.stamps_ns[None, :] - sim.truth.stamps_ns[:n, None]), axis=1)
        np.testing.assert_allclose(s.q_world_sensor, s0.q_world_sensor[nearest], atol=2e-6)
        np.testing.assert_allclose(s.specific_force, s0.specific_force[nearest], atol=1e-4)  # 6 decimals x g
    assert rec.truth.stamps_ns[0] == rec.keypoints["left"].stamps_ns[0]  # on the cameras' clock
