import numpy as np
import pytest

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.limits import HINGE_LIMITS, HingeLimit, hinge_angles, limit_violation
from egograph.body.model import BodyModel

rng = np.random.default_rng(3)
LIMITS = {sk.JOINTS[lim.joint]: lim for lim in HINGE_LIMITS}


def _perpendicular(axis, n):
    v = rng.normal(size=(n, 3))
    v -= (v @ axis)[:, None] * axis
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_hinge_limits_table():
    assert set(LIMITS) == {"l_elbow", "r_elbow", "l_knee", "r_knee"}
    for lim in HINGE_LIMITS:
        assert np.linalg.norm(lim.axis) == pytest.approx(1.0)
        assert np.deg2rad(-10) < lim.flexion_min_rad < 0 < np.deg2rad(140) < lim.flexion_max_rad < np.pi
        assert 0 < lim.off_axis_max_rad < np.deg2rad(30)
    with pytest.raises(ValueError):
        HingeLimit(18, np.array([0, 2.0, 0]), 0.0, 1.0, 0.1)


@pytest.mark.parametrize("axis", [LIMITS["l_elbow"].axis, LIMITS["r_knee"].axis, np.array([0.6, 0.0, 0.8])])
def test_pure_flexion_and_pure_swing(axis):
    angles = np.linspace(-np.pi + 1e-6, np.pi, 41)
    flex, off = hinge_angles(lie.so3_exp(angles[:, None] * axis), axis)
    np.testing.assert_allclose(flex, angles, atol=1e-9)
    np.testing.assert_allclose(off, 0.0, atol=1e-9)
    u = _perpendicular(axis, len(angles))
    flex, off = hinge_angles(lie.so3_exp(angles[:, None] * u), axis)
    np.testing.assert_allclose(flex, 0.0, atol=1e-9)
    np.testing.assert_allclose(off, np.abs(angles), atol=1e-9)


def test_half_turn_twist_is_plus_pi():
    axis = np.array([0.0, 1.0, 0.0])
    flex, off = hinge_angles(lie.so3_exp(-np.pi * axis), axis)
    assert flex == pytest.approx(np.pi) and off == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("swing_first", [True, False])
def test_swing_twist_round_trip(swing_first):
    axis = np.array([0.0, -1.0, 0.0])
    n = 500
    twist = rng.uniform(-np.pi + 1e-3, np.pi, n)
    swing = rng.uniform(0, np.pi - 1e-3, n)
    R_t = lie.so3_exp(twist[:, None] * axis)
    R_s = lie.so3_exp(swing[:, None] * _perpendicular(axis, n))
    R = R_s @ R_t if swing_first else R_t @ R_s
    flex, off = hinge_angles(R.reshape(25, 20, 3, 3), axis)
    assert flex.shape == off.shape == (25, 20)
    np.testing.assert_allclose(flex.ravel(), twist, atol=1e-9)
    np.testing.assert_allclose(off.ravel(), swing, atol=1e-9)


def test_violation_zero_inside_and_linear_outside():
    lim = LIMITS["l_knee"]
    lo, hi, off_max = lim.flexion_min_rad, lim.flexion_max_rad, lim.off_axis_max_rad
    u = _perpendicular(lim.axis, 1)[0]

    def R(flex, off):
        return lie.so3_exp(off * u) @ lie.so3_exp(flex * lim.axis)

    inside = np.stack([R(f, o) for f in np.linspace(lo + 1e-6, hi - 1e-6, 7) for o in (0.0, off_max * 0.5, off_max - 1e-6)])
    np.testing.assert_array_equal(limit_violation(inside, lim), 0.0)
    for delta in (0.01, 0.1, 0.3):
        np.testing.assert_allclose(limit_violation(R(hi + delta, 0.0), lim), [delta, 0.0], atol=1e-9)
        np.testing.assert_allclose(limit_violation(R(lo - delta, 0.0), lim), [delta, 0.0], atol=1e-9)
        np.testing.assert_allclose(limit_violation(R(0.5, off_max + delta), lim), [0.0, delta], atol=1e-9)
        np.testing.assert_allclose(limit_violation(R(hi + delta, off_max + delta), lim), [delta, delta], atol=1e-9)
    assert limit_violation(np.broadcast_to(np.eye(3), (4, 2, 3, 3)), lim).shape == (4, 2, 2)


@pytest.mark.parametrize(
    "joint, end, forward_sign",
    [("l_elbow", "l_wrist", 1), ("r_elbow", "r_wrist", 1), ("l_knee", "l_ankle", -1), ("r_knee", "r_ankle", -1)],
)
def test_positive_flexion_direction_on_the_body(joint, end, forward_sign):
    """Elbow flexion swings the wrist forward and up, knee flexion the ankle backward (and up)."""
    body = BodyModel.template()
    lim = LIMITS[joint]
    n = 2
    R_local = np.broadcast_to(np.eye(3), (n, sk.NUM_BONES, 3, 3)).copy()
    R_local[1, lim.joint - 1] = lie.so3_exp(np.deg2rad(60) * lim.axis)
    kin = body.forward_kinematics(np.broadcast_to(np.eye(4), (n, 4, 4)), R_local)
    move = kin.p_world_joint[1, sk.JOINT_INDEX[end]] - kin.p_world_joint[0, sk.JOINT_INDEX[end]]
    assert forward_sign * move[0] > 0.1
    assert move[2] > 0.05
    assert abs(move[1]) < 1e-12
    flex, off = hinge_angles(R_local[1, lim.joint - 1], lim.axis)
    assert flex == pytest.approx(np.deg2rad(60)) and off == pytest.approx(0.0, abs=1e-12)
