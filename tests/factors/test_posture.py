import numpy as np

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.factors.core import BodyBatch
import pytest

from egograph.factors.posture import PostureConfig, linearize_posture, make_posture_factor

from jacobian_check import assert_factor_jacobians, random_values


def jacobian_cases(rng):
    body = BodyModel.template()
    return [("posture", make_posture_factor(2, body, PostureConfig()), random_values(rng, [2], body, spread=0.5))]


def test_posture_jacobians():
    for _, factor, values in jacobian_cases(np.random.default_rng(0)):
        assert_factor_jacobians(factor, values)


def test_twist_is_measured_about_the_limb_axis():
    body = BodyModel.template()
    cfg = PostureConfig()
    R = np.tile(np.eye(3), (1, sk.NUM_BONES, 1, 1))
    elbow = sk.JOINT_INDEX["l_elbow"]
    axis = body.long_axes([elbow])[0]
    T = np.eye(4)[None]
    # a pure flexion of the elbow is no twist; a turn about the forearm is
    R[0, elbow - 1] = lie.so3_exp(np.array([0.0, -1.0, 0.0]))
    lin = linearize_posture(BodyBatch(body, T, R), np.array([0]), cfg)
    assert np.allclose(lin.raw, 0.0, atol=1e-12)
    R[0, elbow - 1] = lie.so3_exp(0.3 * axis)
    lin = linearize_posture(BodyBatch(body, T, R), np.array([0]), cfg)
    k = list(cfg.twist_sigma_rad).index("l_elbow")
    np.testing.assert_allclose(lin.raw[0, k], 0.3, atol=1e-12)


def test_hinge_plane_ignores_flexion_and_pronation_but_not_a_sideways_bend():
    """The elbow's angle out of its hinge plane: zero for flexion about the
    hinge axis followed by any turn of the forearm about itself, the bend's
    angle for a sideways (about x) bend."""
    body = BodyModel.template()
    cfg = PostureConfig()
    elbow = sk.JOINT_INDEX["r_elbow"]
    forearm_axis = body.long_axes([elbow])[0]
    k = len(cfg.twist_sigma_rad) + list(cfg.hinge_plane_sigma_rad).index("r_elbow")
    T = np.eye(4)[None]

    def side(R_elbow):
        R = np.tile(np.eye(3), (1, sk.NUM_BONES, 1, 1))
        R[0, elbow - 1] = R_elbow
        lin = linearize_posture(BodyBatch(body, T, R), np.array([0]), cfg)
        assert lin.residual.shape == (1, cfg.dim)
        return lin.raw[0, k]

    for flexion in (0.0, 0.4, 1.2, 2.3):
        for pronation in (-1.0, 0.0, 0.7):
            R = lie.so3_exp(np.array([0.0, -flexion, 0.0])) @ lie.so3_exp(pronation * forearm_axis)
            assert abs(side(R)) < 1e-12
    assert side(lie.so3_exp(np.array([0.25, 0.0, 0.0]))) == pytest.approx(-0.25, abs=1e-12)


def test_posture_config_rejects_a_hinge_prior_on_a_ball_joint():
    with pytest.raises(ValueError, match="not hinges"):
        PostureConfig(hinge_plane_sigma_rad={"l_shoulder": 0.1})
