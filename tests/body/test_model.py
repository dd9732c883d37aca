"""Body model kinematics against Pinocchio, and Jacobians against numerical ones."""

import numpy as np
import pinocchio as pin
import pytest

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.model import NQ, NV, BodyModel

rng = np.random.default_rng(1)


def random_configuration(n, spread=0.6):
    R_root = lie.so3_exp(rng.normal(size=(n, 3)))
    T = lie.make_pose(R_root, rng.normal(size=(n, 3)))
    R_local = lie.so3_exp(rng.normal(size=(n, sk.NUM_BONES, 3)) * spread)
    return T, R_local


@pytest.fixture(scope="module")
def body():
    return BodyModel.template(1.8, 80.0)


def test_topology_and_template():
    assert len(sk.JOINTS) == len(sk.PARENTS) == len(sk.SEGMENTS) == 24
    assert all(p < j for j, p in enumerate(sk.PARENTS) if j > 0)
    assert len(sk.KEYPOINTS) == 15
    for s in sk.IMU_SEGMENTS:
        assert s in sk.SEGMENT_INDEX
    b = BodyModel.template()
    assert abs(b.height - sk.TEMPLATE_HEIGHT) < 0.03
    # scaling by height scales every bone
    np.testing.assert_allclose(BodyModel.template(1.5).bone_lengths, b.bone_lengths * 1.5 / sk.TEMPLATE_HEIGHT)
    # left-right symmetry of the template
    for left, right in sk.LEFT_RIGHT_PAIRS:
        np.testing.assert_allclose(b.offsets[left] * [1, -1, 1], b.offsets[right])


def test_bone_length_parameterisation(body):
    lengths = body.bone_lengths * rng.uniform(0.9, 1.1, size=sk.NUM_BONES)
    b2 = body.with_bone_lengths(lengths)
    np.testing.assert_allclose(b2.bone_lengths, lengths)
    np.testing.assert_allclose(b2.bone_directions, body.bone_directions, atol=1e-12)
    with pytest.raises(ValueError):
        body.with_bone_lengths(-lengths)
    with pytest.raises(ValueError):
        BodyModel(np.zeros((24, 3)))


def test_pinocchio_model_frames(body):
    model = body.pin_model
    assert model.nq == NQ and model.nv == NV
    for kp in sk.KEYPOINTS:
        assert model.existFrame("kp_" + kp)
    for seg in sk.SEGMENTS:
        assert model.existFrame("seg_" + seg)


def test_forward_kinematics_matches_pinocchio(body):
    T, R_local = random_configuration(8)
    kin = body.forward_kinematics(T, R_local)
    q = body.to_q(T, R_local)
    T2, R2 = body.from_q(q)
    np.testing.assert_allclose(T2, T, atol=1e-12)
    np.testing.assert_allclose(R2, R_local, atol=1e-12)
    model, data = body.pin_model, body.pin_data
    for n in range(len(q)):
        pin.framesForwardKinematics(model, data, q[n])
        for kp_i, kp in enumerate(sk.KEYPOINTS):
            M = data.oMf[model.getFrameId("kp_" + kp)]
            np.testing.assert_allclose(kin.keypoints()[n, kp_i], M.translation, atol=1e-12)
        for s, seg in enumerate(sk.SEGMENTS):
            M = data.oMf[model.getFrameId("seg_" + seg)]
            np.testing.assert_allclose(kin.R_world_seg[n, s], M.rotation, atol=1e-12)


def test_keypoint_jacobians_match_pinocchio(body):
    T, R_local = random_configuration(4)
    kin = body.forward_kinematics(T, R_local)
    J = body.keypoint_jacobians(kin)
    q = body.to_q(T, R_local)
    model, data = body.pin_model, body.pin_data
    for n in range(len(q)):
        pin.computeJointJacobians(model, data, q[n])
        pin.updateFramePlacements(model, data)
        for kp_i, kp in enumerate(sk.KEYPOINTS):
            Jp = pin.getFrameJacobian(model, data, model.getFrameId("kp_" + kp), pin.LOCAL_WORLD_ALIGNED)[:3]
            # Pinocchio's free-flyer columns are [v, omega]; ours [omega, v]
            Jp = np.concatenate([Jp[:, 3:6], Jp[:, 0:3], Jp[:, 6:]], axis=1)
            np.testing.assert_allclose(J[n, kp_i], Jp, atol=1e-10)


def _retract(T, R_local, dx):
    dT = np.eye(4)
    dT[:3, :3] = lie.so3_exp(dx[0:3])
    dT[:3, 3] = dx[3:6]
    return T @ dT, R_local @ lie.so3_exp(dx[6:].reshape(sk.NUM_BONES, 3))


def numerical_jacobian(f, T, R_local, eps=1e-6):
    base = f(T, R_local)
    J = np.zeros(base.shape + (NV,))
    for c in range(NV):
        dx = np.zeros(NV)
        dx[c] = eps
        plus = f(*_retract(T, R_local, dx))
        dx[c] = -eps
        minus = f(*_retract(T, R_local, dx))
        J[..., c] = (plus - minus) / (2 * eps)
    return J


def test_point_rotation_and_length_jacobians_numerically(body):
    T, R_local = random_configuration(1)
    segs = np.array([sk.SEGMENT_INDEX[s] for s in sk.IMU_SEGMENTS] + [0, 15])
    local = rng.normal(size=(len(segs), 3)) * 0.1
    kin = body.forward_kinematics(T, R_local)

    def points(T1, R1):
        return body.forward_kinematics(T1[None], R1[None]).points(segs, local)[0]

    np.testing.assert_allclose(body.point_jacobians(kin, segs, local)[0], numerical_jacobian(points, T[0], R_local[0]), atol=1e-6)

    R0 = kin.R_world_seg[0, segs]

    def rotations(T1, R1):
        R = body.forward_kinematics(T1[None], R1[None]).R_world_seg[0, segs]
        return lie.so3_log(np.swapaxes(R0, -1, -2) @ R)

    np.testing.assert_allclose(body.rotation_jacobians(kin, segs)[0], numerical_jacobian(rotations, T[0], R_local[0]), atol=1e-6)

    eps = 1e-6
    JL = body.length_jacobians(kin, segs, local)[0]
    for b in range(sk.NUM_BONES):
        L = body.bone_lengths.copy()
        L[b] += eps
        p_plus = body.with_bone_lengths(L).forward_kinematics(T, R_local).points(segs, local)[0]
        L[b] -= 2 * eps
        p_minus = body.with_bone_lengths(L).forward_kinematics(T, R_local).points(segs, local)[0]
        np.testing.assert_allclose(JL[:, :, b], (p_plus - p_minus) / (2 * eps), atol=1e-6)


def test_kinematics_vectorised_over_frames(body):
    T, R_local = random_configuration(50)
    kin = body.forward_kinematics(T, R_local)
    single = body.forward_kinematics(T[7:8], R_local[7:8])
    np.testing.assert_allclose(kin.p_world_joint[7], single.p_world_joint[0])
    J = body.keypoint_jacobians(kin)
    assert J.shape == (50, 15, 3, NV)
    np.testing.assert_allclose(J[7], body.keypoint_jacobians(single)[0])
    with pytest.raises(ValueError):
        body.forward_kinematics(T, R_local[:10])
