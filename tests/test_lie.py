import gtsam
import numpy as np
import pinocchio as pin
import pytest

from egograph import lie

rng = np.random.default_rng(0)


def random_rotations(n):
    return lie.so3_exp(rng.normal(size=(n, 3)) * 1.5)


def test_quaternion_order_matches_gtsam_and_pinocchio():
    R = random_rotations(20)
    q_wxyz = lie.matrix_to_quat(R)
    q_xyzw = lie.quat_wxyz_to_xyzw(q_wxyz)
    for Ri, qw, qx in zip(R, q_wxyz, q_xyzw):
        g = gtsam.Rot3(Ri).toQuaternion()
        assert np.allclose(np.sign(g.w() or 1) * np.array([g.w(), g.x(), g.y(), g.z()]), np.sign(qw[0] or 1) * qw, atol=1e-12)
        Rp = pin.Quaternion(qx[3], qx[0], qx[1], qx[2]).toRotationMatrix()  # pin takes (w, x, y, z) args
        assert np.allclose(Rp, Ri, atol=1e-12)
        qp = pin.Quaternion(Ri).coeffs()  # Eigen coeffs are (x, y, z, w)
        assert np.allclose(np.abs(np.dot(qp, qx)), 1.0, atol=1e-12)
    np.testing.assert_allclose(lie.quat_xyzw_to_wxyz(q_xyzw), q_wxyz)


def test_twist_order_matches_gtsam_and_pinocchio_exponentials():
    xi_gtsam = rng.normal(size=(10, 6))
    xi_pin = lie.twist_gtsam_to_pinocchio(xi_gtsam)
    for a, b in zip(xi_gtsam, xi_pin):
        Tg = gtsam.Pose3.Expmap(a).matrix()
        Tp = pin.exp6(pin.Motion(b)).homogeneous
        np.testing.assert_allclose(Tg, Tp, atol=1e-10)
    np.testing.assert_allclose(lie.twist_pinocchio_to_gtsam(xi_pin), xi_gtsam)


def test_so3_exp_log_round_trip_and_against_gtsam():
    w = rng.normal(size=(50, 3))
    w = w / np.linalg.norm(w, axis=-1, keepdims=True) * rng.uniform(0, 3.1, size=(50, 1))
    R = lie.so3_exp(w)
    for wi, Ri in zip(w, R):
        np.testing.assert_allclose(gtsam.Rot3.Expmap(wi).matrix(), Ri, atol=1e-12)
    np.testing.assert_allclose(lie.so3_log(R), w, atol=1e-9)
    np.testing.assert_allclose(lie.so3_exp(np.zeros(3)), np.eye(3))
    np.testing.assert_allclose(lie.so3_log(np.eye(3)), np.zeros(3), atol=1e-15)


def test_axis_rotations_against_gtsam():
    rng = np.random.default_rng(3)
    angles = rng.uniform(-7.0, 7.0, (4, 5))
    for build, gtsam_axis in ((lie.rot_x, gtsam.Rot3.Rx), (lie.rot_y, gtsam.Rot3.Ry), (lie.rot_z, gtsam.Rot3.Rz)):
        R = build(angles)
        assert R.shape == (4, 5, 3, 3) and build(0.4).shape == (3, 3)
        for a, Ra in zip(angles.ravel(), R.reshape(-1, 3, 3)):
            np.testing.assert_allclose(Ra, gtsam_axis(a).matrix(), atol=1e-14)


def test_so3_log_agrees_with_gtsam_at_every_angle():
    axes = rng.normal(size=(400, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    angles = np.concatenate([rng.uniform(0, np.pi, 300), [0.0, 1e-12, 1e-7, 1e-4], np.pi - np.logspace(-10, -1, 96)])
    R = lie.so3_exp(axes * angles[:, None])
    got = lie.so3_log(R)
    want = np.stack([gtsam.Rot3.Logmap(gtsam.Rot3(Ri)) for Ri in R])
    # near a half turn +u and -u are the same rotation: compare the rotations there
    np.testing.assert_allclose(lie.so3_exp(got), R, atol=1e-9)
    far = angles < np.pi - 1e-3
    np.testing.assert_allclose(got[far], want[far], atol=1e-9)
    np.testing.assert_allclose(lie.so3_log(R[7]), got[7])  # one matrix as a batch of one
    assert got.shape == (400, 3) and lie.so3_log(R.reshape(20, 20, 3, 3)).shape == (20, 20, 3)


def test_matrix_quaternion_round_trip_near_pi():
    R = lie.so3_exp(np.array([[np.pi, 0, 0], [0, np.pi - 1e-9, 0], [1e-12, 0, 0]]))
    np.testing.assert_allclose(lie.quat_to_matrix(lie.matrix_to_quat(R)), R, atol=1e-9)


def test_check_unit_quaternions():
    q = np.array([[1.0, 0, 0, 0], [0, 1, 0, 0]])
    np.testing.assert_allclose(lie.check_unit_quaternions(q, "x"), q)
    with pytest.raises(lie.QuaternionError, match=r"imu.*index \(1,\).*norm 1\.5"):
        lie.check_unit_quaternions(np.array([[1.0, 0, 0, 0], [1.5, 0, 0, 0]]), "imu")
    with pytest.raises(lie.QuaternionError, match="not finite"):
        lie.check_unit_quaternions(np.array([[np.nan, 0, 0, 1.0]]), "imu")
    with pytest.raises(lie.QuaternionError, match="4 components"):
        lie.check_unit_quaternions(np.zeros((2, 3)), "imu")


def test_minimal_rotation_and_projection():
    a = rng.normal(size=(30, 3))
    b = rng.normal(size=(30, 3))
    b[0] = -a[0]
    b[1] = a[1]
    R = lie.minimal_rotation(a, b)
    an = a / np.linalg.norm(a, axis=-1, keepdims=True)
    bn = b / np.linalg.norm(b, axis=-1, keepdims=True)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", R, an), bn, atol=1e-12)
    angle = lie.rotation_angle(R)
    np.testing.assert_allclose(angle, np.arccos(np.clip(np.sum(an * bn, -1), -1, 1)), atol=1e-7)
    M = R + 1e-3 * rng.normal(size=R.shape)
    P = lie.project_to_rotation(M)
    np.testing.assert_allclose(P @ np.swapaxes(P, -1, -2), np.tile(np.eye(3), (30, 1, 1)), atol=1e-12)
    assert np.all(np.linalg.det(P) > 0)


def test_pose_inverse():
    T = lie.make_pose(random_rotations(5), rng.normal(size=(5, 3)))
    np.testing.assert_allclose(T @ lie.invert_pose(T), np.tile(np.eye(4), (5, 1, 1)), atol=1e-12)


def test_se3_exp_matches_gtsam():
    xi = rng.normal(size=(20, 6))
    xi[0] = 0.0
    xi[1, :3] = 1e-10
    T = lie.se3_exp(xi)
    for x, Ti in zip(xi, T):
        np.testing.assert_allclose(Ti, gtsam.Pose3.Expmap(x).matrix(), atol=1e-10)


def test_so3_right_jacobians_against_finite_differences_and_each_other():
    rng = np.random.default_rng(3)
    for omega in [rng.normal(size=3), np.array([1e-8, 0.0, 0.0]), np.array([0.0, 2.5, 0.5])]:
        Jr = lie.so3_right_jacobian(omega)
        eps = 1e-6
        numeric = np.zeros((3, 3))
        for k in range(3):
            d = np.zeros(3)
            d[k] = eps
            plus = lie.so3_log(lie.so3_exp(omega).T @ lie.so3_exp(omega + d))
            minus = lie.so3_log(lie.so3_exp(omega).T @ lie.so3_exp(omega - d))
            numeric[:, k] = (plus - minus) / (2 * eps)
        np.testing.assert_allclose(Jr, numeric, atol=1e-7)
        np.testing.assert_allclose(Jr @ lie.so3_right_jacobian_inverse(omega), np.eye(3), atol=1e-9)


def test_euler_zxy_inverts_from_euler_zxy_and_survives_gimbal_lock():
    rng = np.random.default_rng(0)
    angles = rng.uniform(-np.pi, np.pi, (200, 3))
    angles[:, 1] = rng.uniform(-np.pi / 2 + 1e-3, np.pi / 2 - 1e-3, 200)
    np.testing.assert_allclose(lie.euler_zxy(lie.from_euler_zxy(angles)), angles, atol=1e-9)
    locked = lie.from_euler_zxy(np.array([0.3, np.pi / 2, 0.2]))
    np.testing.assert_allclose(lie.from_euler_zxy(lie.euler_zxy(locked)), locked, atol=1e-9)


def test_compiled_rotations_keep_any_shape_and_propagate_nan():
    """The compiled kernels behind so3_exp / so3_log / matrix_to_quat / the
    right Jacobians take any leading shape and strided input, and a NaN in
    gives NaN out (never a plausible rotation); cross broadcasts as np.cross."""
    rng = np.random.default_rng(7)
    w = 0.5 * rng.normal(size=(2, 5, 3))  # angles below pi: the log gives w back
    R = lie.so3_exp(w)
    assert R.shape == (2, 5, 3, 3) and lie.so3_log(R).shape == (2, 5, 3) and lie.matrix_to_quat(R).shape == (2, 5, 4)
    assert lie.so3_right_jacobian(w).shape == lie.so3_right_jacobian_inverse(w).shape == (2, 5, 3, 3)
    np.testing.assert_allclose(lie.so3_log(R), w, atol=1e-12)
    strided = rng.normal(size=(4, 6))[:, ::2]
    np.testing.assert_array_equal(lie.so3_exp(strided), lie.so3_exp(np.ascontiguousarray(strided)))
    assert lie.so3_exp(np.array([2.0, 1.0, 0.5])).shape == (3, 3) and lie.so3_log(np.eye(3)).shape == (3,)
    bad = np.array([np.nan, 0.0, 0.0])
    assert np.all(np.isnan(lie.so3_exp(bad))) and np.all(np.isnan(lie.so3_right_jacobian_inverse(bad)))
    assert np.all(np.isnan(lie.so3_log(np.full((3, 3), np.nan)))) and np.all(np.isnan(lie.matrix_to_quat(np.full((3, 3), np.nan))))
    a, b = rng.normal(size=(5, 3)), rng.normal(size=(2, 1, 3))
    np.testing.assert_allclose(lie.cross(a, b), np.cross(a, b), atol=1e-15)
