import gtsam
import numpy as np
import pytest

from egograph import keys, lie
from egograph.body import geometry
from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.factors.contacts import (
    CONTACT_DIM,
    NUM_SOLE_POINTS,
    ContactConfig,
    linearize_contact,
    linearize_floor_clearance,
    make_contact_factor,
    make_floor_clearance_factor,
    sole_heights,
    sole_points_local,
    soft_lowest,
)
from egograph.factors.core import BodyBatch, insert_frame
from egograph.recording import Box, Scene

from jacobian_check import assert_factor_jacobians, random_values

DT = 1.0 / 30.0
FLOOR = Scene()
TILTED = Scene(ground_normal=np.array([0.05, -0.03, 1.0]), ground_offset=0.01)


def _rest(body, n=1, dz=0.0, dx=0.0):
    """n rest-pose configurations standing on the factors' floor (the default
    margin above z = 0), shifted by dz up and dx forward [m]."""
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 0, 3] = dx
    T[:, 2, 3] = geometry.rest_pose_root_height(body) + ContactConfig().floor_margin_m + dz
    return T, np.tile(np.eye(3), (n, sk.NUM_BONES, 1, 1))


def _values(configs, lengths):
    values = gtsam.Values()
    for t, (T, R) in configs.items():
        insert_frame(values, t, T, R)
    values.insert(keys.lengths(), lengths)
    return values


def _sole_heights(body, lengths, T, R, scene):
    """(8,) sole heights [m] of one configuration, as the factor sees them."""
    segments, p_seg = sole_points_local(body)
    p = BodyBatch(body.with_bone_lengths(lengths), T[None], R[None]).kin.points(segments, p_seg)[0]
    n = scene.ground_normal / np.linalg.norm(scene.ground_normal)
    return sole_heights(p, n, scene.ground_offset / np.linalg.norm(scene.ground_normal))


def _clearance_case(rng, body, scene, dz, lift_left):
    """A perturbed rest pose with every sole point at least 5 mm off the floor (away from the hinge's kink)."""
    lengths = body.bone_lengths * rng.uniform(0.97, 1.03, sk.NUM_BONES)
    T, R = _rest(body, dz=dz)
    T, R = T[0], R[0] @ lie.so3_exp(rng.normal(size=(sk.NUM_BONES, 3)) * 0.01)
    if lift_left:  # hip flexed, knee bent: the left foot well above the floor
        R[sk.JOINT_INDEX["l_hip"] - 1] = lie.rot_y(-0.6) @ R[sk.JOINT_INDEX["l_hip"] - 1]
        R[sk.JOINT_INDEX["l_knee"] - 1] = lie.rot_y(0.9) @ R[sk.JOINT_INDEX["l_knee"] - 1]
    h = _sole_heights(body, lengths, T, R, scene)
    assert np.all(np.abs(h) > 0.005), h
    return _values({6: (T, R)}, lengths), h


def jacobian_cases(rng):
    body = BodyModel.template()
    cfg = ContactConfig()
    cases = []
    values, h = _clearance_case(rng, body, TILTED, -0.05, False)
    assert np.all(h < 0)
    cases.append(("floor_clearance_all_below", make_floor_clearance_factor(6, body, TILTED, cfg), values))
    values, h = _clearance_case(rng, body, FLOOR, -0.03, True)
    assert np.any(h < 0) and np.any(h > 0)
    cases.append(("floor_clearance_one_foot_up", make_floor_clearance_factor(6, body, FLOOR, cfg), values))
    values = random_values(rng, [2, 3], body)
    cases.append(("contact_random", make_contact_factor(2, 3, DT, np.array([0.7, 0.2]), body, TILTED, cfg), values))
    # near the floor with a Huber kernel: some terms quadratic, some linear
    lengths = body.bone_lengths * rng.uniform(0.97, 1.03, sk.NUM_BONES)
    T, R = _rest(body, 2)
    R = R @ lie.so3_exp(rng.normal(size=(2, sk.NUM_BONES, 3)) * 0.02)
    T[1, :3, 3] += rng.normal(size=3) * 0.01
    values = _values({2: (T[0], R[0]), 3: (T[1], R[1])}, lengths)
    huber = ContactConfig(kernel="huber")
    cases.append(("contact_huber", make_contact_factor(2, 3, DT, np.array([1.0, 0.5]), body, FLOOR, huber), values))
    return cases


@pytest.mark.parametrize("case", range(4))
def test_contact_jacobians(case):
    name, factor, values = jacobian_cases(np.random.default_rng(0))[case]
    assert_factor_jacobians(factor, values)


def test_sole_points_local():
    body = BodyModel.template()
    segments, p_seg = sole_points_local(body)
    assert segments.shape == (NUM_SOLE_POINTS,) and p_seg.shape == (NUM_SOLE_POINTS, 3)
    assert list(segments) == [sk.SEGMENT_INDEX["l_foot"]] * 4 + [sk.SEGMENT_INDEX["r_foot"]] * 4
    T, R = _rest(body)
    np.testing.assert_allclose(_sole_heights(body, body.bone_lengths, T[0], R[0], FLOOR), ContactConfig().floor_margin_m, atol=1e-12)


def test_standing_still_costs_nothing():
    body = BodyModel.template()
    T, R = _rest(body, 2)
    b = BodyBatch(body, T, R)
    cfg = ContactConfig()
    clear = linearize_floor_clearance(b, np.array([0, 1]), FLOOR, cfg)
    np.testing.assert_allclose(clear.residual, 0, atol=1e-12)
    contact = linearize_contact(b, np.array([[0, 1]]), np.array([[0, 1]]), np.array([DT]), np.ones((1, 2)), FLOOR, cfg)
    assert contact.residual.shape == (1, CONTACT_DIM)
    np.testing.assert_allclose(contact.residual, 0, atol=1e-12)
    # the nonlinear factors agree
    values = _values({0: (T[0], R[0]), 1: (T[1], R[1])}, body.bone_lengths)
    np.testing.assert_allclose(make_floor_clearance_factor(1, body, FLOOR, cfg).whitenedError(values), 0, atol=1e-12)
    np.testing.assert_allclose(make_contact_factor(0, 1, DT, np.ones(2), body, FLOOR, cfg).whitenedError(values), 0, atol=1e-12)


def test_soles_on_the_floor_are_below_the_margin():
    """The factors' floor is the margin above the scene's: soles exactly on
    the scene's floor penetrate it by the margin (so that the estimate's soles
    stay above the scene's floor, not a rounding error under it)."""
    body = BodyModel.template()
    cfg = ContactConfig()
    assert cfg.floor_margin_m > 0
    T, R = _rest(body, 2, dz=-cfg.floor_margin_m)
    b = BodyBatch(body, T, R)
    clear = linearize_floor_clearance(b, np.array([0, 1]), FLOOR, cfg)
    np.testing.assert_allclose(clear.raw, cfg.floor_margin_m, atol=1e-12)
    contact = linearize_contact(b, np.array([[0, 1]]), np.array([[0, 1]]), np.array([DT]), np.ones((1, 2)), FLOOR, cfg)
    np.testing.assert_allclose(contact.raw[0, -2:], -cfg.floor_margin_m, atol=1e-12)


def test_clearance_positive_below_zero_above():
    body = BodyModel.template()
    cfg = ContactConfig()
    T, R = _rest(body, 2)
    T[0, 2, 3] -= 0.02  # both feet 2 cm below the floor
    T[1, 2, 3] += 0.02  # both feet 2 cm above
    lin = linearize_floor_clearance(BodyBatch(body, T, R), np.array([0, 1]), FLOOR, cfg)
    np.testing.assert_allclose(lin.raw[0], 0.02, atol=1e-12)
    np.testing.assert_allclose(lin.residual[0], 0.02 / cfg.sigma_clearance_m, atol=1e-9)
    # pushing the root up (world z = root v_z at the rest pose) reduces the penetration
    np.testing.assert_allclose(lin.jacobians["frame0"][0, :, 5], -1 / cfg.sigma_clearance_m, atol=1e-12)
    assert np.all(lin.residual[1] == 0) and np.all(lin.jacobians["frame0"][1] == 0) and np.all(lin.jacobians["lengths"][1] == 0)


def _slide(body, speed, weights, cfg=ContactConfig()):
    T, R = _rest(body, 2)
    T[1, 0, 3] += speed * DT
    b = BodyBatch(body, T, R)
    return linearize_contact(b, np.array([[0, 1]]), np.array([[0, 1]]), np.array([DT]), np.array([weights]), FLOOR, cfg)


def test_sliding_foot_velocity_residual_proportional_to_speed():
    body = BodyModel.template()
    cfg = ContactConfig()
    slow, fast = _slide(body, 0.1, [1.0, 0.0]), _slide(body, 0.3, [1.0, 0.0])
    v = fast.residual[0, :24].reshape(2, 4, 3)
    np.testing.assert_allclose(v[0, :, 0], 0.3 / cfg.sigma_velocity_mps, rtol=1e-9)  # left foot: forward speed
    np.testing.assert_allclose(v[0, :, 1:], 0, atol=1e-9)
    np.testing.assert_allclose(v[1], 0, atol=1e-12)  # right foot: weight 0
    np.testing.assert_allclose(fast.residual, 3 * slow.residual, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(fast.raw[0, 12:24:3], 0.3, rtol=1e-9)  # raw keeps the unweighted right foot
    np.testing.assert_allclose(fast.residual[0, 24:], 0, atol=1e-12)  # still on the floor
    half = _slide(body, 0.3, [0.25, 0.0])
    np.testing.assert_allclose(half.residual, 0.5 * fast.residual, atol=1e-12)  # sqrt(w) scaling


def test_weight_zero_kills_the_contact_residual():
    body = BodyModel.template()
    T, R = _rest(body, 2, dz=0.1)
    T[1, 0, 3] += 0.05
    b = BodyBatch(body, T, R)
    lin = linearize_contact(b, np.array([[0, 1]]), np.array([[0, 1]]), np.array([DT]), np.zeros((1, 2)), FLOOR, ContactConfig())
    assert np.all(lin.residual == 0)
    for J in lin.jacobians.values():
        assert np.all(J == 0)
    assert np.all(lin.raw[0, 0:24:3] > 1.0) and np.all(lin.raw[0, 24:] > 0.09)  # sliding and 10 cm up
    with pytest.raises(ValueError):
        make_contact_factor(0, 1, DT, np.array([1.5, 0.0]), body, FLOOR, ContactConfig())


def test_vectorised_contacts_match_the_factors():
    rng = np.random.default_rng(4)
    body = BodyModel.template()
    cfg = ContactConfig()
    frames = [0, 1, 3, 4]
    values = random_values(rng, frames, body)
    lengths = values.atVector(keys.lengths())
    b = body.with_bone_lengths(lengths)
    T = np.stack([values.atPose3(keys.root(t)).matrix() for t in frames])
    R = np.stack([[values.atRot3(keys.joint(t, j)).matrix() for j in range(1, sk.NUM_JOINTS)] for t in frames])
    batch = BodyBatch(b, T, R)
    pairs = np.array([[0, 1], [1, 3], [3, 4]])
    idx = np.array([[0, 1], [1, 2], [2, 3]])
    dt = np.array([DT, 2 * DT, DT])
    w = rng.uniform(size=(3, 2))
    sole = sole_points_local(body)
    lin = linearize_contact(batch, idx, pairs, dt, w, FLOOR, cfg, sole)
    for i, (t0, t1) in enumerate(pairs):
        np.testing.assert_allclose(lin.residual[i], make_contact_factor(t0, t1, dt[i], w[i], body, FLOOR, cfg).whitenedError(values), rtol=1e-12, atol=1e-12)
    clear = linearize_floor_clearance(batch, np.array(frames), FLOOR, cfg, sole)
    for i, t in enumerate(frames):
        np.testing.assert_allclose(clear.residual[i], make_floor_clearance_factor(t, body, FLOOR, cfg).whitenedError(values), atol=1e-12)


def test_soft_lowest():
    h = np.array([[0.02, 0.02, 0.02, 0.02], [0.0, 0.08, 0.09, 0.10]])
    hc, grad = soft_lowest(h, 0.005)
    np.testing.assert_allclose(hc, [0.02, 0.0], atol=1e-6)
    np.testing.assert_allclose(grad[0], 0.25)
    eps = 1e-7
    for k in range(4):
        d = np.zeros(4)
        d[k] = eps
        num = (soft_lowest(h + d, 0.005)[0] - soft_lowest(h - d, 0.005)[0]) / (2 * eps)
        np.testing.assert_allclose(grad[:, k], num, atol=1e-7)


def test_a_rolling_foot_pins_only_its_points_on_the_floor():
    body = BodyModel.template()
    cfg = ContactConfig()
    T, R = _rest(body, 2)
    batch = BodyBatch(body, T, R)
    w = np.ones((1, 2, 4))
    w[0, 0, 0] = 0.0  # left heel free
    lin = linearize_contact(batch, np.array([[0, 1]]), np.array([[0, 1]]), np.array([DT]), w, FLOOR, cfg)
    rows = np.abs(lin.jacobians["frame1"][0]).sum(axis=1)
    assert np.all(rows[0:3] == 0) and np.all(rows[3:24] > 0)  # the left heel's velocity rows are off
    same = linearize_contact(batch, np.array([[0, 1]]), np.array([[0, 1]]), np.array([DT]), np.ones((1, 2)), FLOOR, cfg)
    full = linearize_contact(batch, np.array([[0, 1]]), np.array([[0, 1]]), np.array([DT]), np.ones((1, 2, 4)), FLOOR, cfg)
    np.testing.assert_array_equal(same.jacobians["frame1"], full.jacobians["frame1"])  # (N, 2): one weight per foot




# a box 0.2 m high whose front face is 0.3 m ahead of the rest pose's ankles
BOX_SCENE = Scene(boxes=(Box(center=np.array([0.55, 0.0, 0.1]), half_extents=np.array([0.25, 0.5, 0.1])),))


def _on_box(body, dz):
    """The rest pose standing on the box's top (the factors' margin above
    it), shifted by dz up [m]."""
    return _rest(body, dz=0.2 + dz, dx=0.45)


def test_a_foot_over_a_box_stands_on_its_top():
    body = BodyModel.template()
    cfg = ContactConfig()
    for dz, depth in ((0.0, 0.0), (-0.02, 0.02)):  # on the top; sunk 2 cm into it
        T, R = _on_box(body, dz)
        lin = linearize_floor_clearance(BodyBatch(body, T, R), np.array([0]), BOX_SCENE, cfg)
        np.testing.assert_allclose(lin.raw, depth, atol=1e-12)
    # the same pose over the floor (behind the box): no box under the feet
    T, R = _rest(body, dz=0.2)
    lin = linearize_floor_clearance(BodyBatch(body, T, R), np.array([0]), BOX_SCENE, cfg)
    np.testing.assert_allclose(lin.raw, 0.0)
    # standing still on the top: the contact's velocity and height rows cost nothing
    T, R = _on_box(body, 0.0)
    T, R = np.concatenate([T, T]), np.concatenate([R, R])
    lin = linearize_contact(BodyBatch(body, T, R), np.array([[0, 1]]), np.array([[0, 1]]), np.array([DT]), np.ones((1, 2, 4)), BOX_SCENE, cfg)
    np.testing.assert_allclose(lin.raw, 0.0, atol=1e-12)


def test_a_foot_reaching_over_a_box_edge_stays_on_the_floor():
    """The toes over the box's footprint and just below its top, the foot's
    centre not over it: the whole foot is on the floor (one surface per
    foot), so the toes are not pulled up onto the top, as they would be
    point by point."""
    body = BodyModel.template()
    T, R = _rest(body, dz=0.17, dx=0.18)  # toes at x = 0.37, heels at 0.12; the box from 0.3
    segments, p_seg = sole_points_local(body)
    p = BodyBatch(body, T, R).kin.points(segments, p_seg)[0]
    assert BOX_SCENE.support_offsets(p)[3] == pytest.approx(0.2)  # the left toe alone would be on the box
    lin = linearize_floor_clearance(BodyBatch(body, T, R), np.array([0]), BOX_SCENE, ContactConfig())
    np.testing.assert_allclose(lin.raw, 0.0)
    assert np.all(lin.residual == 0.0)
