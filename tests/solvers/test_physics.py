"""The physics stage (solvers/physics.py): its symbolic kinematics against
numpy's, and its windows on a short smoothed recording: the dynamics hold,
the forces are in their cones, the soles stay above the floor, the body
weight is carried, and a body with no support is reported, not accepted."""

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.model import NV, BodyModel
from egograph.body.symbolic import SymbolicBody, frame_function
from egograph.factors.contacts import sole_points_local
from egograph.sim.profile import load_profile
from egograph.sim.simulate import load_motion, simulate
from egograph.solvers.batch import BatchConfig, smooth
from egograph.solvers.physics import (
    PhysicsConfig,
    apply_physics,
    centre_of_mass,
    corrected_configuration,
    inverse_dynamics,
    pyramid_edges,
    window_problem,
    windows,
)

CONFIG = PhysicsConfig(window=10, advance=5, progress=False)


def test_symbolic_kinematics_match_numpy():
    rng = np.random.default_rng(0)
    body = BodyModel.template(1.7)
    segs, p_sole = sole_points_local(body)
    F = frame_function(body, segs, p_sole)
    T = lie.make_pose(lie.so3_exp(rng.normal(size=(1, 3))), rng.normal(size=(1, 3)))
    R_local = lie.so3_exp(0.3 * rng.normal(size=(1, sk.NUM_BONES, 3)))
    delta = 0.2 * rng.normal(size=(1, NV))
    joints, rots, coms, points = (np.asarray(o).ravel() for o in F(delta[0], T[0, :3, :3].reshape(-1), T[0, :3, 3], R_local[0].reshape(-1)))
    T2, R2 = corrected_configuration(T, R_local, delta)
    kin = body.forward_kinematics(T2, R2)
    np.testing.assert_allclose(joints.reshape(-1, 3), kin.p_world_joint[0], atol=1e-12)
    np.testing.assert_allclose(rots.reshape(-1, 3, 3), kin.R_world_seg[0], atol=1e-12)
    np.testing.assert_allclose(points.reshape(-1, 3), kin.points(segs, p_sole)[0], atol=1e-12)
    mass = body.pin_model.inertias
    m = np.array([mass[i].mass for i in range(1, body.pin_model.njoints)])
    np.testing.assert_allclose(coms.reshape(-1, 3).T @ m / m.sum(), centre_of_mass(body, kin)[0], atol=1e-12)
    # against Pinocchio's centre of mass
    q = BodyModel.to_q(T2, R2)[0]
    np.testing.assert_allclose(pin.centerOfMass(body.pin_model, body.pin_data, q), centre_of_mass(body, kin)[0], atol=1e-12)
    # the Cayley map is a rotation
    assert np.allclose(R2[0] @ np.swapaxes(R2[0], -1, -2), np.eye(3), atol=1e-12)


def test_a_symbolic_body_gives_each_body_its_own_kinematics():
    """One function on the template's sparsity, any body's constants as its
    parameters: the same numbers as the function with that body's built in."""
    rng = np.random.default_rng(1)
    template = BodyModel.template()
    segs, p_sole = sole_points_local(template)
    symbolic = SymbolicBody(template, p_sole)
    F = frame_function(template, segs, p_sole, symbolic)
    body = template.with_bone_lengths(template.bone_lengths * rng.uniform(0.9, 1.1, sk.NUM_BONES))
    _, p_body = sole_points_local(body)
    T = lie.make_pose(lie.so3_exp(rng.normal(size=(1, 3))), rng.normal(size=(1, 3)))
    R_local = lie.so3_exp(0.3 * rng.normal(size=(1, sk.NUM_BONES, 3)))
    args = (0.2 * rng.normal(size=NV), T[0, :3, :3].reshape(-1), T[0, :3, 3], R_local[0].reshape(-1))
    expected = frame_function(body, segs, p_body)(*args)
    for a, b in zip(F(*args, symbolic.values(body, p_body)), expected):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # a constant where the template has a structural zero does not fit
    offsets = body.offsets.copy()
    offsets[sk.JOINT_INDEX["l_knee"], 0] = 0.01
    with pytest.raises(ValueError, match="offsets do not fit"):
        symbolic.values(BodyModel(offsets), p_body)


def test_the_window_nlp_is_built_once_for_every_body(smoothed):
    rec, est = smoothed
    template = BodyModel.template()
    other = template.with_bone_lengths(est.bone_lengths)
    normal = np.array([0.0, 0.0, 1.0])
    assert window_problem(template, 10, normal, CONFIG) is window_problem(other, 10, normal, CONFIG)


def test_pyramid_edges_lie_on_the_friction_cone():
    G = pyramid_edges(np.array([0.0, 0.0, 1.0]), 0.8, 4)
    np.testing.assert_allclose(G[:, 2], 1.0)
    np.testing.assert_allclose(np.linalg.norm(G[:, :2], axis=1), 0.8)


def test_windows_commit_every_frame_once():
    config = PhysicsConfig(window=10, advance=5)
    plan = windows(37, config)
    committed = 0
    for start, length, end in plan:
        assert start <= committed - 2 or start == 0  # two held frames of the window are committed already
        assert end <= start + length and end > committed
        committed = end
    assert committed == 37
    assert windows(8, config) == [(0, 8, 8)]


def _smoothed(motion: str):
    """A recording of ``motion`` and its quick kinematic estimate (10 iterations)."""
    rec = simulate(load_motion(motion), load_profile(None), seed=0)
    device = dataclasses.replace(rec, truth=None, estimate=None)
    est, _ = smooth(device, BatchConfig(progress=False, max_iterations=10, acceleration_start_iteration=5,
                                        acceleration_lengths_held_iterations=2))  # fmt: skip
    return rec, est


@pytest.fixture(scope="module")
def smoothed():
    return _smoothed("procedural:8")


def test_physics_makes_the_estimate_dynamically_consistent(smoothed):
    rec, est = smoothed
    n = 24
    est = dataclasses.replace(est, stamps_ns=est.stamps_ns[:n], q=est.q[:n], keypoints=est.keypoints[:n],
                              keypoint_sigma=est.keypoint_sigma[:n])  # fmt: skip
    res = apply_physics(est, rec.scene, CONFIG)
    assert all(w.status == "Solve_Succeeded" for w in res.windows), res.windows
    interior = res.root_residual[1:-1]
    assert np.all(np.isfinite(interior))
    assert np.max(np.abs(interior)) < 1e-2, np.max(np.abs(interior))  # of body weight
    # every force in its cone, pushing, only where allowed
    fn = res.forces[..., 2]
    ft = np.linalg.norm(res.forces[..., :2], axis=-1)
    assert np.all(fn >= -1e-6 * res.body_weight_n)
    assert np.all(ft <= 0.8 * fn + 1e-6 * res.body_weight_n)
    assert np.all(fn[~res.contact_allowed] < 1e-6 * res.body_weight_n)
    # the soles stay above the floor; the body weight is carried on average
    assert np.min(res.points[..., 2]) > -1e-6
    assert 0.7 < np.mean(fn.sum(axis=1)) / res.body_weight_n < 1.3
    # it stays with the measurements
    shift = np.linalg.norm(res.estimate.keypoints - est.keypoints, axis=-1)
    assert np.mean(shift) < 0.03, np.mean(shift)
    assert res.torques.shape == (n, 3 * sk.NUM_BONES) and np.all(np.isfinite(res.torques))
    assert res.estimate.method == "egograph-physics"


def test_the_twists_prior_holds_the_limbs_twists(smoothed):
    """With ``sigma_twist_rad`` the stage turns the joints less about their
    child segments' long axes (the twists no keypoint sees)."""
    from egograph.body.geometry import segment_axes

    rec, est = smoothed
    n = 24
    est = dataclasses.replace(est, stamps_ns=est.stamps_ns[:n], q=est.q[:n], keypoints=est.keypoints[:n],
                              keypoint_sigma=est.keypoint_sigma[:n])  # fmt: skip
    _, R_ref = BodyModel.from_q(est.q)
    axes = segment_axes(BodyModel.template().offsets)[1:]
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)

    def twist(config):
        _, R = BodyModel.from_q(apply_physics(est, rec.scene, config).estimate.q)
        return np.mean(np.abs(np.einsum("tji,ji->tj", lie.so3_log(np.swapaxes(R_ref, -1, -2) @ R), axes)))

    assert twist(dataclasses.replace(CONFIG, sigma_twist_rad=0.01)) < 0.5 * twist(CONFIG)


def test_a_body_without_support_is_reported(smoothed):
    """The same motion lifted 0.5 m off the floor: no sole point may push, so
    the residual root wrench (the slack) carries the body weight and says so."""
    rec, est = smoothed
    n = 12
    q = est.q[:n].copy()
    q[:, 2] += 0.5
    floating = dataclasses.replace(est, stamps_ns=est.stamps_ns[:n], q=q, keypoints=est.keypoints[:n] + [0, 0, 0.5],
                                   keypoint_sigma=est.keypoint_sigma[:n])  # fmt: skip
    res = apply_physics(floating, rec.scene, CONFIG)
    assert not res.contact_allowed.any()
    assert np.allclose(res.forces, 0.0, atol=1e-6 * res.body_weight_n)
    # the vertical residual is about a body weight unless the body falls
    vertical = np.nanmean(np.abs(res.root_residual[:, 2]))
    fall = np.mean(res.estimate.keypoints[-1, :, 2] - floating.keypoints[-1, :, 2])
    assert vertical > 0.3 or fall < -0.02, (vertical, fall)


def test_bad_input_is_refused(smoothed):
    rec, est = smoothed
    with pytest.raises(ValueError, match="at least 3 frames"):
        apply_physics(dataclasses.replace(est, stamps_ns=est.stamps_ns[:2], q=est.q[:2], keypoints=est.keypoints[:2]),
                      rec.scene, CONFIG)  # fmt: skip
    with pytest.raises(ValueError, match="increase"):
        apply_physics(dataclasses.replace(est, stamps_ns=est.stamps_ns[::-1].copy()), rec.scene, CONFIG)
    q = est.q.copy()
    q[3, 10] = np.nan
    with pytest.raises(ValueError, match="finite"):
        apply_physics(dataclasses.replace(est, q=q), rec.scene, CONFIG)
    with pytest.raises(ValueError, match="advance"):
        PhysicsConfig(window=10, advance=9)


def test_inverse_dynamics_of_a_body_balanced_on_its_soles_has_no_root_wrench():
    """A body standing still, its weight on the 8 sole points with no moment
    about its centre of mass: the root rows of RNEA with the contact forces
    vanish (the forces reach Pinocchio in the right frames), and without them
    the root carries the whole weight."""
    body = BodyModel.template(1.75)
    n = 5
    T = np.repeat(lie.make_pose(lie.so3_exp(np.array([[0.0, 0.0, 0.7]])), np.zeros((1, 3))), n, axis=0)
    R_local = np.repeat(np.eye(3)[None, None], n, axis=0).repeat(sk.NUM_BONES, axis=1)
    segs, p_sole = sole_points_local(body)
    T[:, 2, 3] -= body.forward_kinematics(T, R_local).points(segs, p_sole)[0, :, 2].min()
    kin = body.forward_kinematics(T, R_local)
    points = kin.points(segs, p_sole)
    weight = body.total_mass * 9.81
    com = centre_of_mass(body, kin)[0]
    A = np.vstack([np.ones(8), points[0, :, 0] - com[0], points[0, :, 1] - com[1]])
    forces = np.zeros((n, 8, 3))
    forces[..., 2] = np.linalg.lstsq(A, [weight, 0, 0], rcond=None)[0]
    q = BodyModel.to_q(T, R_local)
    stamps = np.arange(n, dtype=np.int64) * 33_333_333
    tau = inverse_dynamics(body, q, stamps, forces, points, segs)
    assert np.max(np.abs(tau[:, :6])) < 1e-6 * weight
    tau_free = inverse_dynamics(body, q, stamps, np.zeros_like(forces), points, segs)
    assert tau_free[2, 2] == pytest.approx(weight, rel=1e-9)  # the root's vertical force, in its own frame


@pytest.fixture(scope="module")
def on_the_box():
    """The step-up motion's kinematic estimate while both feet stand on the box (3.8-4.6 s)."""
    rec, est = _smoothed("step-up")
    frames = slice(114, 138)
    est = dataclasses.replace(est, stamps_ns=est.stamps_ns[frames], q=est.q[frames], keypoints=est.keypoints[frames],
                              keypoint_sigma=est.keypoint_sigma[frames])  # fmt: skip
    return rec, est


def test_a_box_supports_the_body(on_the_box):
    rec, est = on_the_box
    (box,) = rec.scene.boxes
    top = box.center[2] + box.half_extents[2]
    res = apply_physics(est, rec.scene, CONFIG)
    assert all(w.status == "Solve_Succeeded" for w in res.windows), res.windows
    # the feet push on the box's top, carry the body, and do not sink into it
    assert res.contact_allowed.reshape(-1, 2, 4).any(axis=-1).all()  # each foot may push in every frame
    fn = res.forces[..., 2]
    assert 0.8 < np.mean(fn.sum(axis=1)) / res.body_weight_n < 1.2
    assert np.min(res.points[..., 2]) > top - 1e-6
    assert np.nanmax(np.abs(res.root_residual[1:-1])) < 1e-2
    # on the floor alone nothing could push: the feet are a box's height above it
    floor_only = dataclasses.replace(rec.scene, boxes=())
    assert np.all(floor_only.sole_support_heights(res.points.reshape(-1, 2, 4, 3)) > top - 0.05)
