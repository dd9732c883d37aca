import dataclasses

import gtsam
import numpy as np
import pytest

from egograph import camera as cam
from egograph import keys, lie
from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.factors.core import BodyBatch, insert_frame, read_frame
from egograph.factors.keypoints import (
    HEAD,
    NUM_KEYPOINTS,
    KeypointConfig,
    head_frame,
    linearize_keypoints,
    make_keypoint_factor,
)
from egograph.io.retarget import retarget
from egograph.sim.head import head_poses
from egograph.sim.profile import HeadFrameProfile, load_profile, rig_from_profile
from egograph.sim.simulate import load_motion, simulate

from jacobian_check import assert_factor_jacobians, random_values

RIG = rig_from_profile(load_profile(None))
CONFIG = KeypointConfig()


def _T_world_head(batch: BodyBatch, config: KeypointConfig) -> np.ndarray:
    """Head poses built independently of the factor: the simulator's own
    head frame for "profile", the rigid head-segment offset for "segment"."""
    kin = batch.kin
    forward, left, up = config.p_headseg_head_m
    assert left == 0.0
    if config.head_frame == "profile":
        return head_poses(kin.p_world_joint, kin.R_world_seg, HeadFrameProfile(forward, up))
    R = kin.R_world_seg[:, HEAD]
    return lie.make_pose(R, kin.p_world_joint[:, HEAD] + R @ np.array(config.p_headseg_head_m))


def _true_view(batch: BodyBatch, camera, config: KeypointConfig):
    """True pixels (OpenCV), ranges and in-front flags of the keypoints, (N, 15, ...)."""
    T_wc = _T_world_head(batch, config) @ camera.T_head_cam
    R, t = T_wc[:, :3, :3], T_wc[:, :3, 3]
    p_cam = np.einsum("nji,nkj->nki", R, batch.kin.keypoints() - t[:, None])
    uv, front = cam.project_opencv(camera.K, camera.D, p_cam)
    return uv, np.linalg.norm(p_cam, axis=-1), front


def _measurements(rng, batch, camera, config, sigma_px=3.0, depth_rel=0.05, unreported=3):
    """Noisy detections of the keypoints in front of the camera, ``unreported``
    more of them (random) not reported, as a KeypointStream would hold them."""
    uv, rng_m, front = _true_view(batch, camera, config)
    n = batch.num_frames
    pixels = uv + rng.normal(0.0, sigma_px, uv.shape)
    depth = rng_m * (1.0 + depth_rel * rng.normal(size=rng_m.shape))
    confidence = rng.uniform(0.6, 1.0, (n, NUM_KEYPOINTS))
    visible = front.copy()
    for i in range(n):
        visible[i, rng.choice(NUM_KEYPOINTS, unreported, replace=False)] = False
    pixels[~visible] = np.nan
    depth[~visible] = np.nan
    confidence[~visible] = 0.0
    return pixels, depth, confidence, visible


def _random_batch(rng, n, body=None, spread=0.4):
    body = body or BodyModel.template()
    T = lie.make_pose(lie.so3_exp(rng.normal(size=(n, 3)) * 0.3), rng.normal(size=(n, 3)) * 0.2 + [0, 0, 0.95])
    R = lie.so3_exp(rng.normal(size=(n, sk.NUM_BONES, 3)) * spread)
    return BodyBatch(body, T, R)


def jacobian_cases(rng):
    body = BodyModel.template()
    cases = []
    variants = [
        ("keypoints/left/profile/cauchy", "left", CONFIG),
        ("keypoints/right/segment/huber", "right", KeypointConfig(kernel="huber", head_frame="segment")),
        ("keypoints/left/profile/least-squares/no-depth", "left", KeypointConfig(kernel=None, use_depth=False)),
    ]
    for name, cam_name, config in variants:
        t = int(rng.integers(0, 1000))
        values = random_values(rng, [t], body)
        camera = RIG.camera(cam_name)
        # the factor sees the bone lengths in values: measure on that body
        batch = read_frame(values, t, body.with_bone_lengths(np.asarray(values.atVector(keys.lengths()))))
        pixels, depth, confidence, visible = _measurements(rng, batch, camera, config)
        k = int(np.flatnonzero(visible[0])[0])
        pixels[0, k] += [200.0, 0.0]  # one outlier: the kernel's far region is checked too
        factor = make_keypoint_factor(t, pixels[0], depth[0], confidence[0], visible[0], camera, body, config)
        cases.append((name, factor, values))
    return cases


def test_keypoint_jacobians():
    for name, factor, values in jacobian_cases(np.random.default_rng(0)):
        # whitened residuals are O(1..50) and their Jacobian entries up to
        # ~500 per rad or m (229 px/rad over 3 px sigmas): atol 1e-6 is
        # relative 1e-9 of the scale, rtol 1e-5 covers the large entries
        assert_factor_jacobians(factor, values, atol=1e-6)


@pytest.mark.parametrize("mode", ["profile", "segment"])
def test_tiles_hold_exactly_the_columns_a_keypoint_moves(mode):
    """Each keypoint's tile columns (its joint's strict ancestors and the
    head frame's, from the skeleton) are all used by its rows in some
    frame: none is always zero (that none is missing, the numerical
    Jacobian cases of ``jacobian_cases`` check)."""
    rng = np.random.default_rng(5)
    batch = _random_batch(rng, 12)
    config = KeypointConfig(head_frame=mode)
    camera = RIG.camera("left")
    uv, rng_m, front = _true_view(batch, camera, config)
    lin = linearize_keypoints(batch, np.arange(12), uv + 1.0, rng_m, np.full(front.shape, 0.8), front, camera, config)
    J = lin.jacobians["frame0"].reshape(12, NUM_KEYPOINTS, 3, -1)
    cols = lin.tiles["frame0"].cols
    for g in range(NUM_KEYPOINTS):
        rows_used = front[:, g]
        assert rows_used.any()
        nonzero = set(np.flatnonzero(np.any(J[rows_used, g] != 0.0, axis=(0, 1))).tolist())
        assert nonzero == set(c for c in cols[g].tolist() if c >= 0), sk.KEYPOINTS[g]


def test_head_frame_is_the_simulators():
    batch = _random_batch(np.random.default_rng(2), 20)
    hf = head_frame(batch, CONFIG.p_headseg_head_m, "profile")
    T = _T_world_head(batch, CONFIG)
    np.testing.assert_allclose(hf.R_world_head, T[:, :3, :3], atol=1e-12)
    np.testing.assert_allclose(hf.p_world_head, T[:, :3, 3], atol=1e-12)


@pytest.mark.parametrize("mode", ["profile", "segment"])
def test_zero_residual_at_truth(mode):
    rng = np.random.default_rng(1)
    batch = _random_batch(rng, 10)
    config = KeypointConfig(head_frame=mode)
    for camera in RIG.cameras:
        uv, rng_m, front = _true_view(batch, camera, config)
        conf = np.full(front.shape, 0.8)
        lin = linearize_keypoints(batch, np.arange(10), uv, rng_m, conf, front, camera, config)
        assert front.sum() > 50
        np.testing.assert_array_equal(lin.meta["used"], front)
        np.testing.assert_allclose(lin.residual, 0.0, atol=1e-9)
        np.testing.assert_allclose(lin.raw[front], 0.0, atol=1e-9)
        np.testing.assert_allclose(lin.meta["weights"][front], 1.0)


@pytest.mark.parametrize("kernel", ["cauchy", "huber"])
def test_outlier_is_down_weighted(kernel):
    rng = np.random.default_rng(3)
    batch = _random_batch(rng, 4)
    camera = RIG.camera("left")
    config = KeypointConfig(kernel=kernel)
    pixels, depth, confidence, visible = _measurements(rng, batch, camera, config, sigma_px=0.5, depth_rel=0.005)
    out = np.zeros_like(visible)
    for i in range(4):
        k = int(np.flatnonzero(visible[i])[0])
        pixels[i, k] += 200.0 * np.array([0.6, 0.8])
        out[i, k] = True
    w = linearize_keypoints(batch, np.arange(4), pixels, depth, confidence, visible, camera, config).meta["weights"]
    assert np.all(w[out] < 0.1)
    assert np.all(w[visible & ~out] > 0.9)
    assert np.all(np.isnan(w[~visible]))


def test_unreported_keypoints_contribute_nothing():
    rng = np.random.default_rng(4)
    batch = _random_batch(rng, 6)
    camera = RIG.camera("right")
    pixels, depth, confidence, visible = _measurements(rng, batch, camera, CONFIG, unreported=4)
    # other ways of not reporting: a NaN pixel with visible set, zero confidence
    visible[:, 0] = True
    pixels[:, 0] = np.nan
    depth[:, 0] = np.nan
    visible[:, 1], confidence[:, 1] = True, 0.0
    pixels[:, 1], depth[:, 1] = 100.0, 1.0
    lin = linearize_keypoints(batch, np.arange(6), pixels, depth, confidence, visible, camera, CONFIG)
    unused = ~lin.meta["used"]
    assert unused[:, :2].all() and unused.sum() >= 6 * 4
    rows = np.repeat(unused, 3, axis=1)
    assert np.all(lin.residual[rows] == 0.0)
    for J in lin.jacobians.values():
        assert np.all(J[rows] == 0.0)
    assert np.all(np.isnan(lin.raw[unused]))
    # changing what a keypoint that is not visible or has no confidence says changes nothing
    pixels2, depth2 = pixels.copy(), depth.copy()
    silent = ~visible | (confidence == 0)
    pixels2[silent] = 5.0
    depth2[silent] = 9.0
    lin2 = linearize_keypoints(batch, np.arange(6), pixels2, depth2, confidence, visible, camera, CONFIG)
    np.testing.assert_array_equal(lin2.residual, lin.residual)
    # below min_confidence
    strict = dataclasses.replace(CONFIG, min_confidence=0.9)
    lin3 = linearize_keypoints(batch, np.arange(6), pixels, depth, confidence, visible, camera, strict)
    np.testing.assert_array_equal(lin3.meta["used"], lin.meta["used"] & (confidence >= 0.9))


def test_points_behind_the_camera_are_not_used():
    rng = np.random.default_rng(5)
    batch = _random_batch(rng, 3, spread=0.1)
    camera = RIG.camera("left")
    pixels, depth, confidence, visible = _measurements(rng, batch, camera, CONFIG, unreported=0)
    # the same camera turned to look up and backwards: every keypoint is behind it
    flipped = dataclasses.replace(camera, T_head_cam=camera.T_head_cam @ lie.make_pose(lie.rot_x(np.pi), np.zeros(3)))
    lin = linearize_keypoints(batch, np.arange(3), pixels, depth, confidence, visible, flipped, CONFIG)
    assert visible.sum() > 20 and not lin.meta["used"].any()
    assert np.all(lin.residual == 0.0) and all(np.all(J == 0.0) for J in lin.jacobians.values())


def test_cost_is_the_sum_of_cauchy_losses():
    rng = np.random.default_rng(6)
    batch = _random_batch(rng, 8)
    camera = RIG.camera("left")
    pixels, depth, confidence, visible = _measurements(rng, batch, camera, CONFIG)
    pixels[:, 3] += 80.0  # some outliers
    lin = linearize_keypoints(batch, np.arange(8), pixels, depth, confidence, visible, camera, CONFIG)
    used = lin.meta["used"]
    sigma_d = np.maximum(CONFIG.depth_sigma_rel * depth, CONFIG.depth_sigma_min_m)
    sig = np.stack([np.full_like(sigma_d, CONFIG.sigma_px)] * 2 + [sigma_d], axis=-1)
    s = np.sqrt(confidence) * np.linalg.norm(lin.raw / sig, axis=-1)
    k = CONFIG.kernel_threshold
    rho = np.where(used, 0.5 * k**2 * np.log1p((np.where(used, s, 0.0) / k) ** 2), 0.0)
    np.testing.assert_allclose(lin.cost, rho.sum(axis=1), rtol=1e-12)
    np.testing.assert_allclose(lin.meta["weights"][used], 1.0 / (1.0 + (s[used] / k) ** 2), rtol=1e-12)


def test_vectorised_equals_single_calls():
    rng = np.random.default_rng(7)
    n = 200
    body = BodyModel.template().with_bone_lengths(BodyModel.template().bone_lengths * rng.uniform(0.95, 1.05, 23))
    batch = _random_batch(rng, n, body)
    camera = RIG.camera("right")
    meas = _measurements(rng, batch, camera, CONFIG)
    frames = np.arange(100, 100 + n)
    lin = linearize_keypoints(batch, frames, *meas, camera, CONFIG)
    for i in range(n):
        one = linearize_keypoints(batch.take([i]), frames[i:i + 1], *(m[i:i + 1] for m in meas), camera, CONFIG)
        np.testing.assert_allclose(one.residual[0], lin.residual[i], rtol=1e-12, atol=1e-12)
        for role, J in lin.jacobians.items():
            np.testing.assert_allclose(one.jacobians[role][0], J[i], rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(one.frames[0], lin.frames[i])


def test_custom_factor_matches_linearisation():
    rng = np.random.default_rng(8)
    body = BodyModel.template()
    batch = _random_batch(rng, 3, body)
    camera = RIG.camera("left")
    meas = _measurements(rng, batch, camera, CONFIG)
    lin = linearize_keypoints(batch, np.arange(3), *meas, camera, CONFIG)
    values = gtsam.Values()
    for t in range(3):
        insert_frame(values, t, batch.T_world_pelvis[t], batch.R_local[t])
    values.insert(keys.lengths(), body.bone_lengths)
    for t in range(3):
        f = make_keypoint_factor(t, *(m[t] for m in meas), camera, body, CONFIG)
        np.testing.assert_allclose(f.whitenedError(values), lin.residual[t], atol=1e-12)


def test_config_is_checked():
    with pytest.raises(ValueError, match="kernel"):
        KeypointConfig(kernel="tukey")
    with pytest.raises(ValueError, match="head frame"):
        KeypointConfig(head_frame="helmet")


def test_simulator_end_to_end():
    """Noise-free simulation: the truth configuration reproduces every visible
    detection, which pins the head frame, camera and range conventions."""
    motion = load_motion("procedural:8")
    rec = simulate(motion, load_profile(None).without_noise(), 0)
    ret = retarget(motion)
    batch = BodyBatch(ret.body, ret.T_world_pelvis, ret.R_local)
    frames = np.arange(batch.num_frames)
    for camera in rec.rig.cameras:
        s = rec.keypoints[camera.name]
        lin = linearize_keypoints(batch, frames, s.pixels, s.depth, s.confidence, s.visible, camera, CONFIG)
        vis = s.visible
        assert vis.sum() > 1000
        np.testing.assert_array_equal(lin.meta["used"], vis)
        assert np.max(np.abs(lin.raw[vis][:, :2])) < 1e-6  # [px]
        assert np.max(np.abs(lin.raw[vis][:, 2])) < 1e-9  # [m]
        # the rigid head-segment convention (headset.py's) does not reproduce
        # the simulator: its up axis follows the neck, not the head segment
        rigid = linearize_keypoints(
            batch, frames, s.pixels, s.depth, s.confidence, s.visible, camera, KeypointConfig(head_frame="segment")
        )
        assert np.nanmax(np.abs(rigid.raw[..., :2])) > 10.0
