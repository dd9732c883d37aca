"""Exports (SMPL npz, C3D, TRC, MOT): round trips, SMPL's conventions by
forward kinematics, invalid markers, irregular stamps and atomic output."""

import dataclasses
import logging

import numpy as np
import pytest

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.io import exports as ex
from egograph.io.atomic import OutputError
from egograph.io.retarget import retarget
from egograph.recording import Estimate
from egograph.sim.procedural import procedural_motion

FRAMES = 90
PERIOD_NS = 33_333_333  # 30 Hz


@pytest.fixture(scope="module")
def estimate() -> Estimate:
    """An estimate as the smoother reports one: a retargeted procedural walk
    on the template body with the walk's bone lengths, keypoints by its FK."""
    rt = retarget(procedural_motion(duration_s=8.0, fps=30.0, seed=4))
    T, R = rt.T_world_pelvis[:FRAMES], rt.R_local[:FRAMES]
    body = BodyModel.template().with_bone_lengths(rt.body.bone_lengths)
    kin = body.forward_kinematics(T, R)
    rng = np.random.default_rng(0)
    return Estimate(
        method="test",
        stamps_ns=np.arange(FRAMES, dtype=np.int64) * PERIOD_NS + 5_000_000_000,
        q=BodyModel.to_q(T, R),
        keypoints=kin.keypoints(),
        bone_lengths=body.bone_lengths,
        keypoint_sigma=rng.uniform(0.005, 0.05, (FRAMES, len(sk.KEYPOINTS))),
    )


def _angle_error(R_a: np.ndarray, R_b: np.ndarray) -> float:
    return float(np.max(lie.rotation_angle(np.swapaxes(R_a, -1, -2) @ R_b)))


# ---------------------------------------------------------------- table


def test_formats_paths_and_parsing(tmp_path):
    assert ex.EXPORT_FORMATS == ("smpl", "c3d", "trc", "mot")
    paths = ex.export_paths(tmp_path / "run.est", ex.EXPORT_FORMATS)
    assert [p.name for p in paths.values()] == ["run.est.smpl.npz", "run.est.c3d", "run.est.trc", "run.est.mot"]
    assert ex.parse_export_formats(" SMPL,c3d,smpl ") == ("smpl", "c3d")
    with pytest.raises(ValueError, match="unknown export format.*'fbx'.*smpl, c3d, trc, mot"):
        ex.parse_export_formats("smpl,fbx")
    with pytest.raises(ValueError, match="choose from"):
        ex.parse_export_formats(",")


def test_write_exports_writes_every_format(estimate, tmp_path):
    written = ex.write_exports(estimate, tmp_path / "est", ex.EXPORT_FORMATS)
    assert written == list(ex.export_paths(tmp_path / "est", ex.EXPORT_FORMATS).values())
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in written)  # no temporaries


# ---------------------------------------------------------------- SMPL


def test_smpl_round_trip(estimate, tmp_path):
    path = tmp_path / "est.smpl.npz"
    ex.write_smpl(path, estimate)
    with np.load(path, allow_pickle=False) as data:
        assert data["poses"].shape == (FRAMES, 72) and data["trans"].shape == (FRAMES, 3)
        assert float(data["mocap_framerate"]) == pytest.approx(1e9 / PERIOD_NS, rel=1e-9)
        assert float(data["mocap_frame_rate"]) == float(data["mocap_framerate"])
        assert str(data["gender"]) == "neutral"
        np.testing.assert_array_equal(data["betas"], np.zeros(10))
    smpl = ex.read_smpl(path)
    T, R = ex.body_pose_from_smpl(smpl.poses, smpl.trans)
    T0, R0 = BodyModel.from_q(estimate.q)
    assert _angle_error(R, R0) < 1e-6
    assert _angle_error(T[:, :3, :3], T0[:, :3, :3]) < 1e-6
    np.testing.assert_allclose(T[:, :3, 3], T0[:, :3, 3], atol=1e-9)


def test_smpl_joint_order_is_smpls():
    assert ex.SMPL_JOINTS[:4] == ("pelvis", "left_hip", "right_hip", "spine1")
    assert ex.SMPL_JOINTS[-2:] == ("left_hand", "right_hand")
    for i, name in enumerate(ex.SMPL_JOINTS):
        assert sk.JOINTS[ex.SMPL_TO_EGOGRAPH[i]] == name.replace("left_", "l_").replace("right_", "r_")
    # the change of basis assumes SMPL's tree: the same parents, joint for joint
    assert [ex.SMPL_TO_EGOGRAPH[p] if p >= 0 else -1 for p in ex.SMPL_PARENTS] == \
        [sk.PARENTS[j] for j in ex.SMPL_TO_EGOGRAPH]


def test_egograph_rest_pose_is_smpls_t_pose_with_the_arms_lowered():
    # egograph's rest hangs the arms: in SMPL that is the T-pose with the
    # shoulders turned 90 degrees about SMPL's forward axis (z), all else zero.
    T = lie.make_pose(np.eye(3), np.array([0.0, 0.0, 1.0]))[None]
    poses, trans = ex.smpl_pose_from_body(T, np.tile(np.eye(3), (1, sk.NUM_BONES, 1, 1)))
    expected = np.zeros((sk.NUM_JOINTS, 3))
    expected[ex.SMPL_JOINTS.index("left_shoulder")] = [0.0, 0.0, -np.pi / 2]
    expected[ex.SMPL_JOINTS.index("right_shoulder")] = [0.0, 0.0, np.pi / 2]
    np.testing.assert_allclose(poses[0, 1:], expected[1:], atol=1e-12)
    # the root turns SMPL's canonical y (up) to the world's z and its z (forward) to x
    R_root = lie.so3_exp(poses[0, 0])
    np.testing.assert_allclose(R_root @ [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(R_root @ [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(trans[0] + ex.SMPL_PELVIS_REST_M, [0.0, 0.0, 1.0], atol=1e-15)


def _smpl_t_pose_joints(bone_lengths: np.ndarray) -> np.ndarray:
    """(24, 3) rest joints [m] of an SMPL-topology skeleton in SMPL's canonical
    axes (x left, y up, z forward): each bone along its SMPL T-pose direction
    (arms straight out sideways, the rest as egograph's template stands), with
    the estimate's lengths, pelvis at SMPL's J_0."""
    template = sk.template_offsets()
    directions = template[:, [1, 2, 0]] / np.maximum(np.linalg.norm(template, axis=-1, keepdims=True), 1e-12)
    for side, sign in (("l", 1.0), ("r", -1.0)):
        for joint in ("elbow", "wrist", "hand"):
            j = sk.JOINT_INDEX[f"{side}_{joint}"]
            assert np.allclose(template[j, :2], 0.0) and template[j, 2] < 0  # template arms hang straight
            directions[j] = [sign, 0.0, 0.0]
    J = np.zeros((sk.NUM_JOINTS, 3))
    J[0] = ex.SMPL_PELVIS_REST_M
    for j in range(1, sk.NUM_JOINTS):
        J[j] = J[ex.SMPL_PARENTS[j]] + bone_lengths[j - 1] * directions[j]
    return J


def _smpl_forward_kinematics(poses: np.ndarray, trans: np.ndarray, J: np.ndarray) -> np.ndarray:
    """(N, 24, 3) joint positions the way SMPL poses its skeleton (smplx's
    batch_rigid_transform): G_j = G_par [Exp(pose_j) | J_j - J_par], pelvis
    at J_0 + trans."""
    R = lie.so3_exp(poses)
    G = np.empty(R.shape)
    p = np.empty(poses.shape)
    G[:, 0], p[:, 0] = R[:, 0], J[0] + trans
    for j in range(1, len(ex.SMPL_JOINTS)):
        par = ex.SMPL_PARENTS[j]
        G[:, j] = G[:, par] @ R[:, j]
        p[:, j] = p[:, par] + G[:, par] @ (J[j] - J[par])
    return p


def test_smpl_poses_reproduce_the_joints_on_an_smpl_t_pose_skeleton(estimate, tmp_path):
    path = tmp_path / "est.smpl.npz"
    ex.write_smpl(path, estimate)
    smpl = ex.read_smpl(path)
    p_smpl = _smpl_forward_kinematics(smpl.poses, smpl.trans, _smpl_t_pose_joints(estimate.bone_lengths))
    body = BodyModel.template().with_bone_lengths(estimate.bone_lengths)
    kin = body.forward_kinematics(*BodyModel.from_q(estimate.q))
    np.testing.assert_allclose(p_smpl[:, ex.SMPL_TO_EGOGRAPH], kin.p_world_joint, atol=1e-9)
    np.testing.assert_allclose(p_smpl[:, sk.KEYPOINT_JOINTS], estimate.keypoints, atol=1e-9)


# ---------------------------------------------------------------- markers


def test_c3d_round_trip_with_ezc3d(estimate, tmp_path):
    import ezc3d

    path = tmp_path / "est.c3d"
    ex.write_c3d(path, estimate)
    raw = ezc3d.c3d(str(path))
    assert raw["parameters"]["POINT"]["UNITS"]["value"] == ["mm"]
    markers = ex.read_c3d(path)
    assert markers.names == sk.KEYPOINTS
    assert markers.rate_hz == pytest.approx(30.0, rel=1e-6)
    # float32 millimetres: 0.1 um at 2 m
    np.testing.assert_allclose(markers.p_world_marker, estimate.keypoints, atol=2e-7)
    # the residual: the keypoint sigma in whole millimetres (one byte of C3D)
    np.testing.assert_allclose(markers.residual_m, np.rint(estimate.keypoint_sigma * 1e3) * 1e-3, atol=1e-12)


def test_trc_round_trip_and_header(estimate, tmp_path):
    path = tmp_path / "est.trc"
    ex.write_trc(path, estimate)
    lines = path.read_text().splitlines()
    assert lines[0].split("\t")[:3] == ["PathFileType", "4", "(X/Y/Z)"]
    assert lines[1].split("\t") == ["DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units", "OrigDataRate",
                                    "OrigDataStartFrame", "OrigNumFrames"]
    header = dict(zip(lines[1].split("\t"), lines[2].split("\t")))
    assert (header["NumFrames"], header["NumMarkers"], header["Units"]) == (str(FRAMES), "15", "mm")
    assert lines[3].split("\t")[:3] == ["Frame#", "Time", "head"]
    assert lines[4].split("\t")[2:5] == ["X1", "Y1", "Z1"]
    markers = ex.read_trc(path)
    assert markers.names == sk.KEYPOINTS and markers.rate_hz == pytest.approx(30.0, rel=1e-6)
    np.testing.assert_allclose(markers.p_world_marker, estimate.keypoints, atol=1e-8)  # 1e-5 mm printed
    # OpenSim's ground is y up: the pelvis's height is the file's Y
    first = lines[6].split("\t")
    pelvis = sk.KEYPOINTS.index("pelvis")
    assert float(first[2 + 3 * pelvis + 1]) == pytest.approx(estimate.keypoints[0, pelvis, 2] * 1e3, abs=1e-4)


def _with_gap_and_nan(estimate: Estimate) -> Estimate:
    """Frame 10 dropped (a camera gap), keypoints NaN at frame 3 (l_wrist) and inf at frame 20 (head)."""
    keep = np.arange(FRAMES) != 10
    p = np.array(estimate.keypoints)
    p[3, sk.KEYPOINTS.index("l_wrist")] = np.nan
    p[20, sk.KEYPOINTS.index("head")] = [np.inf, 0.0, 0.0]
    return dataclasses.replace(
        estimate, stamps_ns=estimate.stamps_ns[keep], q=estimate.q[keep], keypoints=p[keep],
        keypoint_sigma=estimate.keypoint_sigma[keep],
    )


def test_nan_keypoints_and_dropped_frames_are_invalid_markers(estimate, tmp_path, caplog):
    est = _with_gap_and_nan(estimate)
    ex.write_c3d(tmp_path / "g.c3d", est)
    ex.write_trc(tmp_path / "g.trc", est)
    wrist, head = sk.KEYPOINTS.index("l_wrist"), sk.KEYPOINTS.index("head")
    for markers in (ex.read_c3d(tmp_path / "g.c3d"), ex.read_trc(tmp_path / "g.trc")):
        p = markers.p_world_marker
        assert p.shape == (FRAMES, 15, 3)  # the dropped frame keeps its slot on the time axis
        invalid = np.isnan(p).any(axis=-1)
        expected = np.zeros((FRAMES, 15), dtype=bool)
        expected[10] = True
        expected[3, wrist] = expected[20, head] = True
        np.testing.assert_array_equal(invalid, expected)
        assert np.all(np.isnan(p[invalid]))
        np.testing.assert_allclose(p[~expected], estimate.keypoints[~expected], atol=2e-7)
    residual = ex.read_c3d(tmp_path / "g.c3d").residual_m
    assert residual[10].tolist() == [-1.0] * 15 and residual[3, wrist] == -1.0
    with caplog.at_level(logging.WARNING, logger="egograph.io.exports"):
        ex.write_smpl(tmp_path / "g.smpl.npz", est)
    assert "1 frames are missing" in caplog.text
    assert ex.read_smpl(tmp_path / "g.smpl.npz").poses.shape == (FRAMES - 1, 24, 3)


# ---------------------------------------------------------------- MOT


def test_mot_round_trip(estimate, tmp_path):
    path = tmp_path / "est.mot"
    ex.write_mot(path, estimate)
    lines = path.read_text().splitlines()
    end = lines.index("endheader")
    assert {"nRows=90", f"nColumns={len(ex.mot_columns())}", "inDegrees=yes"} <= set(lines[:end])
    table = ex.read_mot(path)
    assert table.columns == ex.mot_columns() and table.in_degrees
    assert table.columns[:7] == ("time", "pelvis_tx", "pelvis_ty", "pelvis_tz", "pelvis_rz", "pelvis_rx", "pelvis_ry")
    np.testing.assert_allclose(table.column("time"), np.arange(FRAMES) * PERIOD_NS * 1e-9, atol=1e-12)
    T, R = ex.body_pose_from_mot(table)
    T0, R0 = BodyModel.from_q(estimate.q)
    assert _angle_error(R, R0) < 1e-6 and _angle_error(T[:, :3, :3], T0[:, :3, :3]) < 1e-6
    np.testing.assert_allclose(T[:, :3, 3], T0[:, :3, 3], atol=1e-9)
    # OpenSim axes: pelvis_ty is the height; no column jumps by a full turn
    np.testing.assert_allclose(table.column("pelvis_ty"), T0[:, 2, 3], atol=1e-9)
    assert np.max(np.abs(np.diff(table.values[:, 4:], axis=0))) < 90.0


def test_mot_knee_flexion_is_negative_rz(tmp_path):
    # OpenSim's gait models: knee flexion (the foot going back) is negative about the lateral axis z
    R_local = np.tile(np.eye(3), (2, sk.NUM_BONES, 1, 1))
    R_local[:, sk.JOINT_INDEX["l_knee"] - 1] = lie.rot_y(0.5)  # egograph: about y (left)
    assert (lie.rot_y(0.5) @ [0.0, 0.0, -1.0])[0] < 0  # the shank swings back: flexion
    est = Estimate(method="t", stamps_ns=np.array([0, PERIOD_NS], dtype=np.int64),
                   q=BodyModel.to_q(np.tile(np.eye(4), (2, 1, 1)), R_local),
                   keypoints=np.zeros((2, 15, 3)), bone_lengths=np.ones(sk.NUM_BONES))
    ex.write_mot(tmp_path / "k.mot", est)
    table = ex.read_mot(tmp_path / "k.mot")
    assert table.column("l_knee_rz")[0] == pytest.approx(-np.rad2deg(0.5))
    assert table.column("l_knee_rx")[0] == pytest.approx(0.0, abs=1e-9)
    assert table.column("l_knee_ry")[0] == pytest.approx(0.0, abs=1e-9)


# ---------------------------------------------------------------- bad input, time, atomicity


def test_non_finite_configuration_is_refused_for_angles_only(estimate, tmp_path):
    q = np.array(estimate.q)
    q[7, 20] = np.nan
    est = dataclasses.replace(estimate, q=q)
    for write, name in ((ex.write_smpl, "x.smpl.npz"), (ex.write_mot, "x.mot")):
        with pytest.raises(ValueError, match="not finite at frame 7"):
            write(tmp_path / name, est)
    ex.write_c3d(tmp_path / "x.c3d", est)  # markers come from the keypoints
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.c3d"]


def test_frame_grid_fits_jittered_stamps_and_refuses_collisions(caplog):
    rng = np.random.default_rng(1)
    stamps = np.arange(1000, dtype=np.int64) * PERIOD_NS + rng.integers(-300_000, 300_000, 1000)
    grid = ex.frame_grid(stamps)
    assert grid.rate_hz == pytest.approx(30.0, rel=1e-4)
    np.testing.assert_array_equal(grid.slots, np.arange(1000))
    assert grid.jitter_s < 0.6e-3 and "off a fixed" not in caplog.text
    with caplog.at_level(logging.WARNING, logger="egograph.io.exports"):
        shaky = stamps.copy()
        shaky[500] += PERIOD_NS // 4
        ex.frame_grid(shaky)
    assert "off a fixed" in caplog.text
    with pytest.raises(ValueError, match="too irregular"):
        ex.frame_grid(np.array([0, 33, 40, 66, 100, 133]) * 1_000_000)
    with pytest.raises(ValueError, match="at least 2 frames"):
        ex.frame_grid(np.array([0], dtype=np.int64))


def test_a_directory_in_the_way_is_refused_before_anything_is_written(estimate, tmp_path):
    (tmp_path / "est.trc").mkdir()
    with pytest.raises(OutputError, match="est.trc exists and is a directory"):
        ex.write_exports(estimate, tmp_path / "est", ex.EXPORT_FORMATS)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["est.trc"]
    with pytest.raises(OutputError, match="is a directory"):
        ex.write_trc(tmp_path / "est.trc", estimate)


def test_an_existing_file_is_replaced_whole_or_not_at_all(estimate, tmp_path):
    for name in ("est.smpl.npz", "est.c3d", "est.trc", "est.mot"):
        (tmp_path / name).write_text("old")
    ex.write_exports(estimate, tmp_path / "est", ex.EXPORT_FORMATS)
    assert ex.read_trc(tmp_path / "est.trc").p_world_marker.shape == (FRAMES, 15, 3)
    assert ex.read_smpl(tmp_path / "est.smpl.npz").poses.shape == (FRAMES, 24, 3)
    assert len(list(tmp_path.iterdir())) == 4  # no temporaries left
    # a write that fails (bad input found while writing) leaves the old file as it was
    before = (tmp_path / "est.mot").read_bytes()
    bad = dataclasses.replace(estimate, q=np.full_like(estimate.q, np.nan))
    with pytest.raises(ValueError):
        ex.write_exports(bad, tmp_path / "est", ["mot"])
    assert (tmp_path / "est.mot").read_bytes() == before
    assert len(list(tmp_path.iterdir())) == 4


def test_opensim_reads_trc_and_mot(estimate, tmp_path):
    osim = pytest.importorskip("opensim", reason="opensim is not installed here (pip install opensim)")
    osim.Logger.removeFileSink()  # no opensim.log in the working directory
    ex.write_trc(tmp_path / "est.trc", estimate)
    ex.write_mot(tmp_path / "est.mot", estimate)
    markers = osim.TimeSeriesTableVec3(str(tmp_path / "est.trc"))
    assert markers.getNumRows() == FRAMES and tuple(markers.getColumnLabels()) == sk.KEYPOINTS
    assert markers.getTableMetaDataAsString("Units") == "mm"
    row = markers.getRowAtIndex(5)
    mine = ex.read_trc(tmp_path / "est.trc").p_world_marker[5]
    theirs = np.array([[row[k].get(i) for i in range(3)] for k in range(len(sk.KEYPOINTS))]) * 1e-3
    np.testing.assert_allclose(np.einsum("ji,kj->ki", ex.R_OSIM_EGO, theirs), mine, atol=1e-9)
    motion = osim.TimeSeriesTable(str(tmp_path / "est.mot"))
    assert motion.getNumRows() == FRAMES
    assert ("time",) + tuple(motion.getColumnLabels()) == ex.mot_columns()
    assert motion.getTableMetaDataAsString("inDegrees") == "yes"
    table = ex.read_mot(tmp_path / "est.mot")
    row = motion.getRowAtIndex(5)
    np.testing.assert_allclose([row[i] for i in range(row.size())], table.values[5, 1:], rtol=1e-12)
    storage = osim.Storage(str(tmp_path / "est.mot"))
    assert storage.getSize() == FRAMES and storage.isInDegrees()
    # invalid markers and a dropped frame read as NaN
    ex.write_trc(tmp_path / "gap.trc", _with_gap_and_nan(estimate))
    gap = osim.TimeSeriesTableVec3(str(tmp_path / "gap.trc"))
    assert gap.getNumRows() == FRAMES
    nan = np.array([[np.isnan(gap.getRowAtIndex(f)[k].get(0)) for k in range(15)] for f in range(FRAMES)])
    np.testing.assert_array_equal(nan, np.isnan(ex.read_trc(tmp_path / "gap.trc").p_world_marker).any(axis=-1))
    assert nan[10].all() and nan.sum() == 17
