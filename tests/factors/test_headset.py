import numpy as np
import pytest

from egograph import keys, lie
from egograph.body.model import BodyModel
from egograph.factors.core import BodyBatch
from egograph.factors.headset import (
    HeadsetConfig,
    head_frame,
    linearize_headset,
    linearize_headset_clock_prior,
    make_headset_clock_prior_factor,
    make_headset_factor,
)

from jacobian_check import assert_factor_jacobians, random_values


def jacobian_cases(rng):
    body = BodyModel.template()
    values = random_values(rng, [3], body)
    T_meas = lie.make_pose(lie.so3_exp(rng.normal(size=3)), rng.normal(size=3))
    clocked = random_values(rng, [3], body)
    clocked.insert(keys.headset_clock_offset(), np.array([0.013]))
    rates = np.concatenate([rng.normal(size=3) * 3.0, rng.normal(size=3)])
    return [
        ("headset", make_headset_factor(3, T_meas, body, HeadsetConfig()), values),
        ("headset:clock", make_headset_factor(3, T_meas, body, HeadsetConfig(), rates), clocked),
        ("headset_clock_prior", make_headset_clock_prior_factor(HeadsetConfig()), clocked),
    ]


def test_headset_jacobians():
    for _, factor, values in jacobian_cases(np.random.default_rng(0)):
        assert_factor_jacobians(factor, values)


def test_zero_residual_at_truth():
    body = BodyModel.template()
    rng = np.random.default_rng(1)
    T = lie.make_pose(lie.so3_exp(rng.normal(size=(5, 3))), rng.normal(size=(5, 3)))
    R = lie.so3_exp(rng.normal(size=(5, 23, 3)) * 0.3)
    batch = BodyBatch(body, T, R)
    cfg = HeadsetConfig()
    hf = head_frame(batch, cfg.p_headseg_head_m, cfg.head_frame)
    T_head = lie.make_pose(hf.R_world_head, hf.p_world_head)
    lin = linearize_headset(batch, np.arange(5), T_head, cfg)
    np.testing.assert_allclose(lin.residual, 0, atol=1e-12)


def test_head_frame_matches_the_simulator():
    from egograph.io.retarget import retarget
    from egograph.sim.head import head_poses
    from egograph.sim.profile import load_profile
    from egograph.sim.simulate import load_motion

    rt = retarget(load_motion("procedural:8"))
    batch = BodyBatch(rt.body, rt.T_world_pelvis, rt.R_local)
    hf = head_frame(batch)
    T_sim = head_poses(rt.p_world_joint, rt.R_world_seg, load_profile(None).head_frame)
    np.testing.assert_allclose(hf.R_world_head, T_sim[:, :3, :3], atol=1e-9)
    np.testing.assert_allclose(hf.p_world_head, T_sim[:, :3, 3], atol=1e-9)


def test_a_batch_computes_its_head_frame_once_and_keeps_it_read_only():
    """The headset and every camera's keypoints read one head frame per
    batch (BodyBatch.memo); another offset or mode is another entry."""
    rng = np.random.default_rng(2)
    T = lie.make_pose(lie.so3_exp(rng.normal(size=(3, 3))), rng.normal(size=(3, 3)))
    batch = BodyBatch(BodyModel.template(), T, lie.so3_exp(rng.normal(size=(3, 23, 3)) * 0.3))
    first = head_frame(batch)
    assert head_frame(batch) is first
    assert head_frame(batch, mode="segment") is not first
    assert head_frame(batch, p_headseg_head_m=(0.1, 0.0, 0.05)) is not first
    fresh = head_frame(BodyBatch(batch.body, T, batch.R_local))
    np.testing.assert_array_equal(first.J_pos, fresh.J_pos)
    with pytest.raises(ValueError, match="read-only"):
        first.J_rot[0, 0, 0] = 1.0
    p0 = batch.points(np.array([3, 7]), np.zeros((2, 3)))
    assert batch.points([3, 7], np.zeros((2, 3))) is p0 and not p0[1].flags.writeable


def _random_batch(rng, n):
    T = lie.make_pose(lie.so3_exp(rng.normal(size=(n, 3))), rng.normal(size=(n, 3)))
    return BodyBatch(BodyModel.template(), T, lie.so3_exp(rng.normal(size=(n, 23, 3)) * 0.3))


def test_the_headset_clock_jacobian_matches_central_differences():
    rng = np.random.default_rng(3)
    batch = _random_batch(rng, 4)
    T_meas = lie.make_pose(lie.so3_exp(rng.normal(size=(4, 3))), rng.normal(size=(4, 3)))
    rates = np.concatenate([rng.normal(size=(4, 3)) * 3.0, rng.normal(size=(4, 3))], axis=1)
    cfg, delta, eps = HeadsetConfig(), 0.012, 1e-6
    lin = linearize_headset(batch, np.arange(4), T_meas, cfg, rates, delta)
    plus = linearize_headset(batch, np.arange(4), T_meas, cfg, rates, delta + eps).residual
    minus = linearize_headset(batch, np.arange(4), T_meas, cfg, rates, delta - eps).residual
    np.testing.assert_allclose(lin.jacobians["headset_clock"][:, :, 0], (plus - minus) / (2 * eps), atol=1e-5)
    assert "headset_clock" not in linearize_headset(batch, np.arange(4), T_meas, cfg).jacobians


def test_a_late_headset_is_carried_to_the_cameras_instant_at_its_offset():
    """A head turning and moving at constant rates, tracked 20 ms late (the
    pose stamped t is the one of t - 20 ms): the factor is zero at the true
    pose with the offset 0.02 s, and not with the clocks taken as one."""
    rng = np.random.default_rng(4)
    batch = _random_batch(rng, 3)
    cfg = HeadsetConfig()
    hf = head_frame(batch, cfg.p_headseg_head_m, cfg.head_frame)
    omega, v, delta = np.array([0.5, -1.0, 2.0]), np.array([1.2, 0.3, -0.1]), 0.02
    R_late = hf.R_world_head @ lie.so3_exp(-omega * delta)
    T_late = lie.make_pose(R_late, hf.p_world_head - v * delta)
    rates = np.tile(np.concatenate([omega, v]), (3, 1))
    at_offset = linearize_headset(batch, np.arange(3), T_late, cfg, rates, delta)
    np.testing.assert_allclose(at_offset.raw, 0.0, atol=1e-12)
    as_one = linearize_headset(batch, np.arange(3), T_late, cfg, rates, 0.0)
    assert np.all(np.abs(as_one.raw[:, 3:]) > 0.9 * np.abs(v * delta))


def test_the_headset_clock_prior_pulls_toward_zero():
    lin = linearize_headset_clock_prior(0.01, HeadsetConfig(sigma_clock_offset_s=0.05))
    assert lin.residual.shape == (1, 1) and lin.residual[0, 0] == pytest.approx(0.2)
    assert lin.jacobians["headset_clock"][0, 0, 0] == pytest.approx(20.0)
    with pytest.raises(ValueError, match="sigmas"):
        HeadsetConfig(sigma_clock_offset_s=0.0)
