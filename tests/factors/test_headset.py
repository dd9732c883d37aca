import numpy as np
import pytest

from egograph import lie
from egograph.body.model import BodyModel
from egograph.factors.core import BodyBatch
from egograph.factors.headset import HeadsetConfig, head_frame, linearize_headset, make_headset_factor

from jacobian_check import assert_factor_jacobians, random_values


def jacobian_cases(rng):
    body = BodyModel.template()
    values = random_values(rng, [3], body)
    T_meas = lie.make_pose(lie.so3_exp(rng.normal(size=3)), rng.normal(size=3))
    return [("headset", make_headset_factor(3, T_meas, body, HeadsetConfig()), values)]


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
