import numpy as np
import pytest

from egograph import keys, lie
from egograph.body import skeleton as sk
from egograph.body.limits import HINGE_LIMITS, hinge_angles, limit_violation
from egograph.body.model import BodyModel, joint_columns
from egograph.factors.core import BodyBatch, insert_frame
from egograph.factors.joint_limits import (
    JointLimitConfig,
    hinge_angle_jacobians,
    joint_limit_residual,
    linearize_joint_limits,
    make_joint_limit_factor,
)

from jacobian_check import assert_factor_jacobians, random_values

LIMITS = {sk.JOINTS[lim.joint]: lim for lim in HINGE_LIMITS}


def _perpendicular(axis, rng):
    v = rng.normal(size=3)
    v -= (v @ axis) * axis
    return v / np.linalg.norm(v)


def _hinge_rotation(limit, flexion_deg, off_axis_deg, rng):
    """R = R_swing R_twist with the given swing-twist angles (away from kinks when chosen so)."""
    R_twist = lie.so3_exp(np.deg2rad(flexion_deg) * limit.axis)
    R_swing = lie.so3_exp(np.deg2rad(off_axis_deg) * _perpendicular(limit.axis, rng))
    return R_swing @ R_twist


def _values_with_joints(rng, t, angles_deg):
    """Random frame ``t`` whose limited joints have the given (flexion, off_axis) [deg]."""
    body = BodyModel.template()
    values = random_values(rng, [t], body)
    T = values.atPose3(keys.root(t)).matrix()
    R = np.stack([values.atRot3(keys.joint(t, j)).matrix() for j in range(1, sk.NUM_JOINTS)])
    for name, (flex, off) in angles_deg.items():
        R[LIMITS[name].joint - 1] = _hinge_rotation(LIMITS[name], flex, off, rng)
    out = random_values(rng, [], body)
    insert_frame(out, t, T, R)
    return out


def jacobian_cases(rng):
    body = BodyModel.template()
    cfg = JointLimitConfig()
    outside = {"l_elbow": (-20.0, 40.0), "r_elbow": (165.0, 10.0), "l_knee": (60.0, 30.0), "r_knee": (-15.0, 5.0)}
    inside = {"l_elbow": (90.0, 10.0), "r_elbow": (5.0, 3.0), "l_knee": (30.0, 5.0), "r_knee": (140.0, 12.0)}
    return [
        ("joint_limits_outside", make_joint_limit_factor(2, body, cfg), _values_with_joints(rng, 2, outside)),
        ("joint_limits_inside", make_joint_limit_factor(2, body, cfg), _values_with_joints(rng, 2, inside)),
    ]


def test_joint_limit_jacobians():
    for _, factor, values in jacobian_cases(np.random.default_rng(0)):
        assert_factor_jacobians(factor, values)


def test_outside_case_violates_every_row_it_should():
    name, factor, values = jacobian_cases(np.random.default_rng(0))[0]
    r = factor.whitenedError(values).reshape(4, 2)
    sigma = np.deg2rad(2.0)
    # l_elbow -20 (min -5), off 40 (max 25); r_elbow 165 (max 150); l_knee off 30 (max 15); r_knee -15 (min -5)
    np.testing.assert_allclose(r * sigma, np.deg2rad([[15, 15], [15, 0], [0, 15], [10, 0]]), atol=1e-9)


def test_hinge_angle_jacobians_match_limits_decomposition():
    rng = np.random.default_rng(1)
    R = lie.so3_exp(rng.normal(size=(100, 3)))
    for lim in HINGE_LIMITS:
        d_flex, d_off = hinge_angle_jacobians(R, lim.axis)
        eps = 1e-6
        for c in range(3):
            d = np.zeros(3)
            d[c] = eps
            fp, op = hinge_angles(R @ lie.so3_exp(d), lim.axis)
            fm, om = hinge_angles(R @ lie.so3_exp(-d), lim.axis)
            np.testing.assert_allclose((fp - fm) / (2 * eps), d_flex[:, c], atol=1e-6)
            np.testing.assert_allclose((op - om) / (2 * eps), d_off[:, c], atol=1e-6)
    # pure twist -> n, pure swing -> u
    lim = LIMITS["l_knee"]
    d_flex, d_off = hinge_angle_jacobians(lie.so3_exp(0.7 * lim.axis), lim.axis)
    np.testing.assert_allclose(d_flex, lim.axis, atol=1e-12)
    np.testing.assert_allclose(d_off, 0.0, atol=1e-12)


def _batch(rng, n, angles_deg):
    T = lie.make_pose(lie.so3_exp(rng.normal(size=(n, 3))), rng.normal(size=(n, 3)))
    R = lie.so3_exp(rng.normal(size=(n, 23, 3)) * 0.3)
    for name, (flex, off) in angles_deg.items():
        for i in range(n):
            R[i, LIMITS[name].joint - 1] = _hinge_rotation(LIMITS[name], flex, off, rng)
    return BodyBatch(BodyModel.template(), T, R)


def test_zero_inside_the_limits():
    rng = np.random.default_rng(2)
    batch = _batch(rng, 5, {"l_elbow": (0.0, 0.0), "r_elbow": (149.0, 24.0), "l_knee": (-4.0, 14.0), "r_knee": (75.0, 0.0)})
    lin = linearize_joint_limits(batch, np.arange(10, 15), JointLimitConfig())
    assert lin.residual.shape == (5, 8) and lin.jacobians["frame0"].shape == (5, 8, 75)
    np.testing.assert_array_equal(lin.residual, 0.0)
    np.testing.assert_array_equal(lin.jacobians["frame0"], 0.0)
    np.testing.assert_array_equal(lin.frames[:, 0], np.arange(10, 15))


def test_elbow_hyperextension_detected():
    rng = np.random.default_rng(3)
    lim = LIMITS["r_elbow"]
    # the elbow flexes about -y: a rotation about +y straightens it past the rest pose
    batch = _batch(rng, 3, {"l_elbow": (20.0, 0.0), "l_knee": (20.0, 0.0), "r_knee": (20.0, 0.0)})
    R = batch.R_local.copy()
    R[:, lim.joint - 1] = lie.rot_y(np.deg2rad(20.0))
    lin = linearize_joint_limits(BodyBatch(batch.body, batch.T_world_pelvis, R), np.arange(3), JointLimitConfig())
    row = 2 * 1  # r_elbow flexion row
    np.testing.assert_allclose(lin.raw[:, row], np.deg2rad(15.0), atol=1e-12)
    np.testing.assert_allclose(lin.residual[:, row], 7.5, atol=1e-9)
    assert np.all(lin.residual[:, [0, 1, 3, 4, 5, 6, 7]] == 0)
    # below the minimum the row is -(flexion - min): d r / d delta = -n / sigma (n = -y), so decreasing r flexes
    J = lin.jacobians["frame0"][:, row, joint_columns(lim.joint)] * np.deg2rad(2.0)
    np.testing.assert_allclose(J, np.tile(-lim.axis, (3, 1)), atol=1e-12)
    # and the residual grows linearly further out
    R[:, lim.joint - 1] = lie.rot_y(np.deg2rad(30.0))
    np.testing.assert_allclose(joint_limit_residual(R)[:, row], np.deg2rad(25.0), atol=1e-12)


def test_residual_is_limit_violation():
    rng = np.random.default_rng(4)
    R = lie.so3_exp(rng.normal(size=(7, 23, 3)))
    raw = joint_limit_residual(R)
    for k, lim in enumerate(HINGE_LIMITS):
        np.testing.assert_array_equal(raw[:, 2 * k: 2 * k + 2], limit_violation(R[:, lim.joint - 1], lim))
    with pytest.raises(ValueError):
        JointLimitConfig(sigma_rad=0.0)
