import dataclasses
from pathlib import Path

import numpy as np

from egograph.motion import resample_motion
import pytest

from egograph import camera as cam
from egograph import lie
from egograph.body import geometry
from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.io.retarget import motion_from_body
from egograph.recording import OCCLUDED, OUTSIDE, VISIBLE
from egograph.sim import imus
from egograph.sim.profile import load_profile
from egograph.sim.simulate import load_motion, simulate
from egograph.sim.visibility_report import format_table, visibility_shares

SHARED = Path(__file__).resolve().parents[2].parent / "shared"
MOCAP = SHARED / "data" / "mocap" / "bandai-namco"
J = sk.JOINT_INDEX
FPS = 30.0


def shared_clips():
    clips = sorted(MOCAP.glob("*.bvh")) if MOCAP.is_dir() else []
    if not clips:
        pytest.skip(f"shared mocap clips not found in {MOCAP}")
    return clips


def _pose(**rotations):
    R = np.tile(np.eye(3), (sk.NUM_BONES, 1, 1))
    for joint, Rj in rotations.items():
        R[J[joint] - 1] = Rj
    return R


def _motion(R_root, p_root, R_local, name="built"):
    """An egograph-family Motion on the template body."""
    body = BodyModel.template()
    p_root = np.asarray(p_root, dtype=float) + [0, 0, geometry.rest_pose_root_height(body)]
    return motion_from_body(body, lie.make_pose(R_root, p_root), R_local, 1 / FPS, name)


POSES = {
    # upper arm 40 deg back, turned in, elbow bent: the hand behind the back
    "behind_back": _pose(l_shoulder=lie.rot_y(np.radians(40)) @ lie.rot_z(np.radians(-90)),
                         l_elbow=lie.rot_y(np.radians(-90))),
    "above_head": _pose(l_shoulder=lie.rot_y(np.radians(-170))),
    "before_chest": _pose(l_shoulder=lie.rot_y(np.radians(-30)) @ lie.rot_z(np.radians(-60)),
                          l_elbow=lie.rot_y(np.radians(-100))),
}
HOLD = 10  # frames per pose


@pytest.fixture(scope="module")
def profile():
    return load_profile()


@pytest.fixture(scope="module")
def quiet(profile):
    return profile.without_noise()


@pytest.fixture(scope="module")
def posed(quiet):
    R_local = np.concatenate([np.repeat(p[None], HOLD, axis=0) for p in POSES.values()])
    n = len(R_local)
    motion = _motion(np.tile(np.eye(3), (n, 1, 1)), np.zeros((n, 3)), R_local, "poses")
    return motion, simulate(motion, quiet, 0)


@pytest.fixture(scope="module")
def walk(profile):
    """A procedural walk with the default (noisy) profile."""
    return simulate(load_motion("procedural"), profile, 3)


def _kp(profile, name):
    return profile.keypoints.index(name)


@pytest.mark.parametrize(
    "pose, expected",
    [("behind_back", OCCLUDED), ("above_head", OUTSIDE), ("before_chest", VISIBLE)],
)
def test_visibility_of_built_poses(posed, quiet, pose, expected):
    _, rec = posed
    frames = slice(list(POSES).index(pose) * HOLD, (list(POSES).index(pose) + 1) * HOLD)
    for camera, vis in rec.truth.visibility.items():
        wrist = vis[frames, _kp(quiet, "l_wrist")]
        assert np.all(wrist == expected), (camera, wrist)
    if expected == OUTSIDE:  # the raised elbow too
        assert np.all(rec.truth.visibility["left"][frames, _kp(quiet, "l_elbow")] == OUTSIDE)
    # torso keypoints inside the image are labelled visible although inside the torso capsule
    for name in ("pelvis", "l_hip", "r_hip"):
        assert np.all(rec.truth.visibility["left"][frames, _kp(quiet, name)] == VISIBLE)


def test_noiseless_detections_follow_visibility(posed, quiet):
    _, rec = posed
    for camera, stream in rec.keypoints.items():
        vis = rec.truth.visibility[camera]
        np.testing.assert_array_equal(stream.visible, vis == VISIBLE)
        assert np.isnan(stream.pixels[vis != VISIBLE]).all() and np.all(stream.confidence[vis != VISIBLE] == 0)
        assert not rec.truth.outliers[camera].any()
        # pixels are the exact projection, depth the exact range
        view, seen = _truth_view(rec, camera), stream.visible
        np.testing.assert_allclose(stream.pixels[seen], view["uv"][seen], atol=1e-9)
        np.testing.assert_allclose(stream.depth[seen], view["range"][seen], atol=1e-12)


def test_head_frame(posed, quiet):
    motion, rec = posed
    R = lie.quat_to_matrix(rec.truth.q_world_head)
    np.testing.assert_allclose(R.transpose(0, 2, 1) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    up = motion.p_world_joint[:, J["head"]] - motion.p_world_joint[:, J["neck"]]
    up /= np.linalg.norm(up, axis=-1, keepdims=True)
    np.testing.assert_allclose(R[..., 2], up, atol=1e-12)
    assert np.all(R[:, 0, 0] > 0.99)  # the template faces +x
    expected = motion.p_world_joint[:, J["head"]] + 0.09 * R[..., 0] + 0.07 * R[..., 2]
    np.testing.assert_allclose(rec.truth.p_world_head, expected, atol=1e-12)
    np.testing.assert_allclose(rec.headset.p_world_head, rec.truth.p_world_head, atol=1e-12)


def test_imu_at_rest(quiet):
    """Standing still in the pose with the hand behind the back."""
    n = 20
    motion = _motion(np.tile(np.eye(3), (n, 1, 1)), np.zeros((n, 3)), np.repeat(POSES["behind_back"][None], n, 0))
    rec = simulate(motion, quiet, 0)
    truth = rec.truth
    assert truth.contacts.all()
    for name, stream in rec.imus.items():
        placement = next(p for p in rec.rig.imus if p.name == name)
        R_world_seg = lie.quat_to_matrix(truth.q_world_segment[0, sk.SEGMENT_INDEX[placement.segment]])
        R_true = R_world_seg @ lie.quat_to_matrix(truth.imu_mountings[name])
        rest = slice(None)
        f = stream.specific_force[rest]
        np.testing.assert_allclose(np.linalg.norm(f, axis=-1), 9.81, atol=1e-6)
        np.testing.assert_allclose(f, np.broadcast_to(R_true.T @ [0, 0, 9.81], f.shape), atol=1e-6)
        np.testing.assert_allclose(stream.angular_velocity[rest], 0, atol=1e-9)
        heading = truth.imu_heading_offsets[name]
        assert heading.shape == stream.stamps_ns.shape
        np.testing.assert_allclose(heading, heading[0])  # no drift when noiseless
        assert np.radians(0) <= abs(heading[0]) <= np.radians(30)
        reported = lie.quat_to_matrix(stream.q_world_sensor[rest])
        np.testing.assert_allclose(reported, np.broadcast_to(lie.rot_z(heading[0]) @ R_true, reported.shape), atol=1e-9)
        angle = np.degrees(lie.rotation_angle(lie.quat_to_matrix(truth.imu_mountings[name])))
        assert 5 - 1e-9 <= angle <= 20 + 1e-9


def test_imu_under_constant_rotation_and_acceleration(quiet):
    """The standing body spins about world z and accelerates along x."""
    omega, accel = 0.7, 0.8  # rad/s, m/s^2
    t = np.arange(60) / FPS
    motion = _motion(lie.rot_z(omega * t), np.outer(0.5 * accel * t**2, [1, 0, 0]),
                     np.tile(np.eye(3), (len(t), sk.NUM_BONES, 1, 1)), "spin")
    rec = simulate(motion, quiet, 1)
    R_world_seg0 = lie.quat_to_matrix(rec.truth.q_world_segment[0])
    for name, stream in rec.imus.items():
        placement = next(p for p in rec.rig.imus if p.name == name)
        s = sk.SEGMENT_INDEX[placement.segment]
        R_seg_imu = lie.quat_to_matrix(rec.truth.imu_mountings[name])
        # gyro: the world rate (0, 0, omega) seen in the sensor frame, which only spins about z
        expected = (R_world_seg0[s] @ R_seg_imu).T @ [0, 0, omega]
        np.testing.assert_allclose(stream.angular_velocity, np.broadcast_to(expected, (len(stream.stamps_ns), 3)),
                                   atol=1e-6)
        # accelerometer: centripetal + linear acceleration of the sensor point, ends included
        ts = stream.stamps_ns * 1e-9
        p0 = imus.imu_point(motion.p_world_joint[:1], placement)[0] - motion.p_world_joint[0, 0]
        r_xy = lie.rot_z(omega * ts) @ (p0 * [1, 1, 0])
        a_world = -omega**2 * r_xy + [accel, 0, 0]
        R_true = lie.rot_z(omega * ts) @ R_world_seg0[s] @ R_seg_imu
        f = np.einsum("mji,mj->mi", R_true, a_world + [0, 0, 9.81])
        np.testing.assert_allclose(stream.specific_force, f, atol=0.02)


def test_truth_and_streams(walk, profile):
    truth, n = walk.truth, len(walk.truth.stamps_ns)
    assert truth.keypoints.shape == (n, 15, 3)
    assert truth.q_world_segment.shape == (n, 24, 4) and truth.segment_names == sk.SEGMENTS
    np.testing.assert_allclose(np.linalg.norm(truth.q_world_segment, axis=-1), 1.0)
    assert truth.bone_lengths.shape == (23,)
    assert truth.contacts.shape == (n, 2) and truth.contacts.dtype == bool
    assert set(truth.visibility) == {"left", "right"} and truth.visibility["left"].dtype == np.int8
    assert walk.rig.camera("left").K.shape == (3, 3)
    assert walk.scene.ground_offset == 0.0
    for stream in walk.imus.values():
        np.testing.assert_array_equal(np.diff(stream.stamps_ns), 16666667)
        assert stream.stamps_ns[-1] <= truth.stamps_ns[-1] < stream.stamps_ns[-1] + 16666667
    np.testing.assert_array_equal(walk.keypoints["left"].stamps_ns, truth.stamps_ns)
    # walking: each foot is in contact for part of the time, one foot most of the time
    assert 0.2 < truth.contacts[:, 0].mean() < 0.9 and 0.2 < truth.contacts[:, 1].mean() < 0.9
    assert truth.contacts.any(axis=1).mean() > 0.7


def test_noise_statistics(walk, profile):
    det = profile.detections
    pix_err, depth_rel, vis_total, outliers, invisible_front, false_vis = [], [], 0, 0, 0, 0
    for camera, stream in walk.keypoints.items():
        truth_cam = _truth_view(walk, camera)
        vis = walk.truth.visibility[camera] == VISIBLE
        out = walk.truth.outliers[camera]
        good = vis & ~out
        pix_err.append((stream.pixels - truth_cam["uv"])[good])
        far = good & (truth_cam["range"] * det.depth_sigma_rel > det.depth_sigma_min)
        depth_rel.append((stream.depth / truth_cam["range"] - 1)[far])
        vis_total += vis.sum()
        outliers += (vis & out).sum()
        front = ~vis & truth_cam["in_front"]
        invisible_front += front.sum()
        false_vis += (front & stream.visible).sum()
        assert np.all(stream.confidence[good] >= 0.6)
        assert np.all((stream.confidence[front & stream.visible] >= 0.1) & (stream.confidence[front & stream.visible] <= 0.5))
    pix_err = np.concatenate(pix_err)
    assert np.std(pix_err) == pytest.approx(3.0, rel=0.05)
    assert np.abs(np.mean(pix_err, axis=0)).max() < 0.1
    assert np.std(np.concatenate(depth_rel)) == pytest.approx(0.05, rel=0.1)
    assert outliers / vis_total == pytest.approx(0.05, abs=0.01)
    assert false_vis / invisible_front == pytest.approx(0.02, abs=0.01)
    # headset: white noise of 5 mm per axis, drift negligible over 10 s
    err = walk.headset.p_world_head - walk.truth.p_world_head
    assert np.std(err) == pytest.approx(0.005, rel=0.15)
    # IMU specific force noise: difference to the noiseless simulation
    quiet = simulate(load_motion("procedural"), dataclasses.replace(
        profile, imus=dataclasses.replace(profile.imus, acc_sigma=0.0, gyro_sigma=0.0)), 3)
    for name, stream in walk.imus.items():
        df = stream.specific_force - quiet.imus[name].specific_force
        assert np.std(df) == pytest.approx(0.1, rel=0.15)


def _truth_view(rec, camera):
    """True projection, in-front flag and range of the truth keypoints, by the numpy model."""
    c = rec.rig.camera(camera)
    T = lie.make_pose(lie.quat_to_matrix(rec.truth.q_world_head), rec.truth.p_world_head) @ c.T_head_cam
    p_cam = np.einsum("tji,tkj->tki", T[:, :3, :3], rec.truth.keypoints - T[:, None, :3, 3])
    uv, front = cam.project(c.K, c.D, p_cam)
    return {"uv": uv, "in_front": front, "range": np.linalg.norm(p_cam, axis=-1)}


def _flat(rec):
    arrays = [rec.headset.p_world_head, rec.headset.q_world_head]
    for s in rec.keypoints.values():
        arrays += [s.pixels, s.depth, s.confidence]
    for s in rec.imus.values():
        arrays += [s.q_world_sensor, s.specific_force, s.angular_velocity]
    arrays += list(rec.truth.imu_mountings.values())
    return arrays


def test_determinism_per_seed(walk, profile):
    motion = load_motion("procedural")
    again = simulate(motion, profile, 3)
    for a, b in zip(_flat(walk), _flat(again), strict=True):
        np.testing.assert_array_equal(a, b)
    other = simulate(motion, profile, 4)
    for a, b in zip(_flat(walk), _flat(other), strict=True):
        assert not np.array_equal(a, b, equal_nan=True)
    # adding the four extra IMUs leaves every other stream unchanged
    eight = simulate(motion, load_profile(variant="egovip8"), 3)
    assert len(eight.imus) == 8
    for name, stream in walk.imus.items():
        np.testing.assert_array_equal(stream.specific_force, eight.imus[name].specific_force)
    np.testing.assert_array_equal(walk.keypoints["left"].pixels, eight.keypoints["left"].pixels)


def test_motion_at_another_rate_is_resampled_to_the_camera_rate(profile):
    base = load_motion("procedural:8")
    fast = resample_motion(base, 90.0)
    assert fast.num_frames == 3 * (base.num_frames - 1) + 1
    np.testing.assert_allclose(fast.p_world_joint[::3], base.p_world_joint, atol=1e-12)
    np.testing.assert_allclose(fast.R_world_joint[::3], base.R_world_joint, atol=1e-9)
    rec = simulate(fast, profile, 0)
    assert len(rec.headset.stamps_ns) == base.num_frames
    np.testing.assert_allclose(rec.truth.keypoints, simulate(base, profile, 0).truth.keypoints, atol=1e-9)


def test_bad_inputs(profile):
    base = load_motion("procedural")

    def cut(n, **changes):
        fields = dict(p_world_joint=base.p_world_joint[:n], R_world_joint=base.R_world_joint[:n])
        return dataclasses.replace(base, **{**fields, **changes})

    with pytest.raises(ValueError, match="too short for the IMU splines"):
        simulate(cut(4), profile, 0)
    with pytest.raises(ValueError, match="unknown skeleton family"):
        simulate(cut(20, family="robot"), profile, 0)
    with pytest.raises(ValueError, match="seed"):
        simulate(cut(20), profile, -1)
    with pytest.raises(ValueError, match="neither a .bvh"):
        load_motion("walk.txt")
    with pytest.raises(FileNotFoundError):
        load_motion("missing.bvh")


@pytest.fixture(scope="module")
def shared_shares(profile):
    return visibility_shares((load_motion(str(c)) for c in shared_clips()), profile)


def test_visibility_pattern_over_shared_clips(shared_shares):
    """The dissertation's qualitative pattern: the arms leave the field of
    view, the legs hide behind the body."""
    s = shared_shares
    share = {k: s.pooled[i] for i, k in enumerate(s.keypoints)}
    arms = [share[f"{side}_{j}"] for side in "lr" for j in ("elbow", "wrist")]
    legs = [share[f"{side}_{j}"] for side in "lr" for j in ("knee", "ankle")]
    assert min(a[OUTSIDE] for a in arms) > 0.02 > max(leg[OUTSIDE] for leg in legs)
    assert min(leg[OCCLUDED] for leg in legs) > 0.5
    assert min(leg[OCCLUDED] for leg in legs) > max(a[OCCLUDED] for a in arms)
    assert max(leg[VISIBLE] for leg in legs) < min(a[VISIBLE] for a in arms)
    for name in ("pelvis", "l_hip", "r_hip"):
        assert share[name][VISIBLE] > 0.99
    assert share["head"][OUTSIDE] > 0.99
    np.testing.assert_allclose(s.pooled.sum(axis=1), 1.0)
    table = format_table(s, "egovip")
    assert table.count("\n") == 3 + len(s.keypoints)


# ------------------------------------------------------------------ a real detector's imperfections


def _synthetic_view(frames=20000, keypoints=2, visibility=VISIBLE):
    from egograph.sim.cameras import CameraView

    shape = (frames, keypoints)
    uv = np.broadcast_to(np.array([320.0, 240.0]), shape + (2,)).copy()
    return CameraView(uv, np.ones(shape, bool), np.ones(shape), np.full(shape, visibility, np.int8))


def _detect(profile, view, **changes):
    from egograph.sim.cameras import detect

    model = dataclasses.replace(profile.detections, outlier_rate=0.0, false_visible_rate=0.0, **changes)
    return detect(np.random.default_rng(0), view, profile.cameras[0], model, 1.0 / FPS)


def test_student_t_detection_noise_keeps_its_sigma_with_heavy_tails(profile):
    view = _synthetic_view()
    sigma = profile.detections.pixel_sigma
    for dof, heavy in ((None, False), (5.0, True)):
        e = (_detect(profile, view, pixel_noise_dof=dof).pixels - view.uv).ravel()
        assert np.std(e) == pytest.approx(sigma, rel=0.04)
        kurtosis = np.mean(e**4) / np.mean(e**2) ** 2  # Gaussian 3, Student-t(5) 9
        assert (kurtosis > 5) == heavy, kurtosis


def test_correlated_detection_noise_is_ar1_with_its_time_constant(profile):
    view = _synthetic_view()
    for tau, expected in ((0.0, 0.0), (0.15, np.exp(-1.0 / FPS / 0.15))):
        d = _detect(profile, view, noise_correlation_s=tau)
        for e in (d.pixels - view.uv, d.depth - view.range_m):
            e = e.reshape(len(e), -1)
            lag1 = np.mean(e[1:] * e[:-1]) / np.mean(e * e)
            assert lag1 == pytest.approx(expected, abs=0.02)
        assert np.std(d.pixels - view.uv) == pytest.approx(profile.detections.pixel_sigma, rel=0.08)


def test_confidence_overlap_gives_false_detections_true_confidences(profile):
    from egograph.sim.cameras import detect

    view = _synthetic_view(visibility=OCCLUDED)
    lo, hi = profile.detections.confidence_visible
    for overlap in (0.0, 0.1):
        model = dataclasses.replace(profile.detections, outlier_rate=0.0, false_visible_rate=1.0, confidence_overlap=overlap)
        d = detect(np.random.default_rng(0), view, profile.cameras[0], model, 1.0 / FPS)
        assert d.visible.all()
        true_like = d.confidence >= lo
        assert np.mean(true_like) == pytest.approx(overlap, abs=0.01)
        assert np.all(d.confidence[true_like] <= hi)


def test_dropped_camera_frames_are_missing_from_their_stream_only(quiet):
    motion = load_motion("procedural")
    dropping = dataclasses.replace(quiet, detections=dataclasses.replace(quiet.detections, frame_drop_rate=0.1))
    full, rec = simulate(motion, quiet, 0), simulate(motion, dropping, 0)
    n = motion.num_frames
    kept = {}
    for name, stream in rec.keypoints.items():
        kept[name] = np.isin(full.keypoints[name].stamps_ns, stream.stamps_ns)
        assert 0.05 * n < n - kept[name].sum() < 0.15 * n
        np.testing.assert_array_equal(stream.pixels, full.keypoints[name].pixels[kept[name]])
    assert not np.array_equal(kept["left"], kept["right"])  # independent per camera
    np.testing.assert_array_equal(rec.headset.stamps_ns, full.headset.stamps_ns)
    assert rec.truth.visibility["left"].shape == full.truth.visibility["left"].shape


def test_keypoint_bias_is_constant_in_its_segment_frame(posed, quiet):
    motion, _ = posed
    size = 0.02
    biased = dataclasses.replace(quiet, detections=dataclasses.replace(quiet.detections, keypoint_bias_m=size))
    rec = simulate(motion, biased, 0)
    R_seg = lie.quat_to_matrix(rec.truth.q_world_segment)
    joints = [J[k] for k in quiet.keypoints]
    checked = 0
    for camera, stream in rec.keypoints.items():
        c = rec.rig.camera(camera)
        T = lie.make_pose(lie.quat_to_matrix(rec.truth.q_world_head), rec.truth.p_world_head) @ c.T_head_cam
        ray = cam.unproject(c.K, c.D, stream.pixels)
        p_cam = ray / np.linalg.norm(ray, axis=-1, keepdims=True) * stream.depth[..., None]
        p_world = np.einsum("tij,tkj->tki", T[:, :3, :3], p_cam) + T[:, None, :3, 3]
        offset_seg = np.einsum("tkji,tkj->tki", R_seg[:, joints], p_world - rec.truth.keypoints)
        for k in range(len(joints)):
            seen = stream.visible[:, k]
            if seen.sum() < 2:
                continue
            np.testing.assert_allclose(np.linalg.norm(offset_seg[seen, k], axis=-1), size, atol=1e-6)
            np.testing.assert_allclose(offset_seg[seen, k], np.broadcast_to(offset_seg[seen, k][0], (seen.sum(), 3)), atol=1e-6)
            checked += 1
    assert checked >= 10
    # the truth's keypoints and visibility stay the mocap joints'
    np.testing.assert_array_equal(rec.truth.visibility["left"], simulate(motion, quiet, 0).truth.visibility["left"])


# ------------------------------------------------------------------ the headset's, IMUs', clocks' and rig's imperfections


def _tracked(noise, n=36000):
    """A still head reported by the headset with ``noise`` (20 min at 30 Hz)."""
    from egograph.sim.head import headset_measurements

    T = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
    return headset_measurements(np.random.default_rng(1), T, 1.0 / FPS, noise)


def test_headset_orientation_drift_is_a_world_random_walk_mostly_about_gravity():
    from egograph.sim.profile import HeadsetProfile

    kept, p, q = _tracked(HeadsetProfile(0.0, 0.0, 0.0, 0.0, drift_rot_deg_per_min=1.0))
    assert len(kept) == 36000 and np.all(p == 0)
    drift = lie.so3_log(lie.quat_to_matrix(q))
    np.testing.assert_allclose(drift[0], 0, atol=1e-12)
    steps = np.std(np.diff(drift, axis=0), axis=0)
    per_step = np.radians(1.0) * np.sqrt(1.0 / FPS / 60.0)
    np.testing.assert_allclose(steps, per_step * np.array([0.2, 0.2, 1.0]), rtol=0.05)


def test_headset_dropouts_come_in_bursts_of_the_stated_mean_length():
    from egograph.sim.profile import HeadsetProfile

    n = 300000
    for burst_s, mean_frames in ((0.0, 1.0 / 0.99), (0.5, 0.5 * FPS)):
        kept, _, _ = _tracked(HeadsetProfile(0.0, 0.0, 0.0, 0.01, dropout_burst_s=burst_s), n)
        lost = np.ones(n, bool)
        lost[kept] = False
        assert np.mean(lost) == pytest.approx(0.01, rel=0.3)
        starts = np.flatnonzero(lost[1:] & ~lost[:-1])
        assert np.sum(lost) / len(starts) == pytest.approx(mean_frames, rel=0.25)


def test_headset_relocalisations_are_lasting_horizontal_jumps_of_the_stated_step():
    from egograph.sim.profile import HeadsetProfile

    _, p, _ = _tracked(HeadsetProfile(0.0, 0.0, 0.0, 0.0, relocalisation_rate_per_min=0.5, relocalisation_step=0.02))
    jumps = np.diff(p, axis=0)
    moved = np.linalg.norm(jumps, axis=-1) > 0
    assert 3 <= moved.sum() <= 25  # 10 expected in 20 minutes
    np.testing.assert_allclose(np.linalg.norm(jumps[moved], axis=-1), 0.02)
    assert np.all(jumps[:, 2] == 0)


def _imus(motion, profile, **imu_changes):
    changed = dataclasses.replace(profile, imus=dataclasses.replace(profile.imus, **imu_changes))
    return simulate(motion, profile, 0).imus, simulate(motion, changed, 0).imus


def test_imu_biases_add_to_the_gyroscope_and_accelerometer_only(quiet):
    motion = load_motion("procedural")
    plain, biased = _imus(motion, quiet, gyro_bias_sigma=0.005, acc_bias_sigma=0.1)
    for name in plain:
        b_g = biased[name].angular_velocity - plain[name].angular_velocity
        b_a = biased[name].specific_force - plain[name].specific_force
        np.testing.assert_allclose(b_g, np.broadcast_to(b_g[0], b_g.shape), atol=1e-12)  # constant without a walk
        np.testing.assert_allclose(b_a, np.broadcast_to(b_a[0], b_a.shape), atol=1e-12)
        assert 0 < np.abs(b_g[0]).max() < 0.03 and 0 < np.abs(b_a[0]).max() < 0.6
        np.testing.assert_array_equal(biased[name].q_world_sensor, plain[name].q_world_sensor)
    _, walking = _imus(motion, quiet, gyro_bias_walk=0.0005)
    w = walking["l_wrist"].angular_velocity - plain["l_wrist"].angular_velocity
    per_sample = 0.0005 * np.sqrt(1.0 / quiet.imu_rate_hz)
    assert np.std(np.diff(w, axis=0)) == pytest.approx(per_sample, rel=0.1)


def test_a_slipping_strap_turns_the_true_mounting_slowly(quiet):
    motion = load_motion("procedural")
    plain, slipping = _imus(motion, quiet, strap_slip_deg_per_min=30.0)
    for name in plain:
        R0, R1 = (lie.quat_to_matrix(s[name].q_world_sensor) for s in (plain, slipping))
        slip = lie.so3_log(np.swapaxes(R0, 1, 2) @ R1)  # R0^T R1 = Exp(slip(t)), sensor frame
        np.testing.assert_allclose(slip[0], 0, atol=1e-9)
        per_axis = np.radians(30.0) * np.sqrt(1.0 / quiet.imu_rate_hz / 60.0 / 3.0)
        assert np.std(np.diff(slip, axis=0)) == pytest.approx(per_axis, rel=0.1)


def test_a_strap_off_the_bone_axis_moves_only_the_accelerometer(quiet):
    motion = load_motion("procedural")
    plain, off = _imus(motion, quiet, off_axis_m=0.02)
    for name in plain:
        np.testing.assert_array_equal(off[name].q_world_sensor, plain[name].q_world_sensor)
        np.testing.assert_array_equal(off[name].angular_velocity, plain[name].angular_velocity)
        assert np.abs(off[name].specific_force - plain[name].specific_force).max() > 0.01


def test_clock_offsets_shift_what_each_stamp_measured(quiet):
    from egograph.sim.profile import ClockProfile

    motion = load_motion("procedural")
    plain = simulate(motion, quiet, 0)
    two_imu_samples, one_frame = 2.0 / quiet.imu_rate_hz, 1.0 / quiet.camera_rate_hz
    clocks = ClockProfile(imu_offset_s=(two_imu_samples, two_imu_samples), headset_offset_s=one_frame)
    late = simulate(motion, dataclasses.replace(quiet, clocks=clocks), 0)
    for name, s in late.imus.items():
        np.testing.assert_array_equal(s.stamps_ns, plain.imus[name].stamps_ns)
        np.testing.assert_allclose(s.q_world_sensor[2:], plain.imus[name].q_world_sensor[:-2], atol=1e-6)
    np.testing.assert_array_equal(late.headset.stamps_ns, plain.headset.stamps_ns)
    np.testing.assert_allclose(late.headset.p_world_head[1:], plain.headset.p_world_head[:-1], atol=1e-6)
    drifting = simulate(motion, dataclasses.replace(quiet, clocks=ClockProfile(drift_ppm=1000.0)), 0)
    gap = np.abs(drifting.imus["l_ankle"].specific_force - plain.imus["l_ankle"].specific_force).max(axis=-1)
    assert gap[:60].max() < gap[-120:].max()  # the clock error grows with time


def test_the_true_cameras_differ_from_the_nominal_rig_the_estimator_gets(quiet):
    from egograph.sim.cameras import true_camera
    from egograph.sim.profile import CalibrationErrorProfile, rig_from_profile
    from egograph.sim.simulate import stream_rng

    motion = load_motion("procedural")
    error = CalibrationErrorProfile(0.003, 1.0, 0.01, 2.0)
    rec = simulate(motion, dataclasses.replace(quiet, calibration_error=error), 0)
    nominal = rig_from_profile(quiet)
    for c, n in zip(rec.rig.cameras, nominal.cameras):
        np.testing.assert_array_equal(c.K, n.K)
        np.testing.assert_array_equal(c.T_head_cam, n.T_head_cam)
    for name, stream in rec.keypoints.items():
        seen = stream.visible
        nominal_view = _truth_view(rec, name)
        off = np.linalg.norm(stream.pixels[seen] - nominal_view["uv"][seen], axis=-1)
        assert np.median(off) > 0.5  # pixels the nominal rig does not explain
        true = true_camera(stream_rng(0, f"rig/{name}"), rec.rig.camera(name), error)
        T = lie.make_pose(lie.quat_to_matrix(rec.truth.q_world_head), rec.truth.p_world_head) @ true.T_head_cam
        p_cam = np.einsum("tji,tkj->tki", T[:, :3, :3], rec.truth.keypoints - T[:, None, :3, 3])
        uv, _ = cam.project(true.K, true.D, p_cam)
        np.testing.assert_allclose(stream.pixels[seen], uv[seen], atol=1e-6)
