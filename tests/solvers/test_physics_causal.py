"""The causal per-frame physics stage (solvers/physics_causal.py): a body
standing still is carried by its soles, the dynamics rows hold as Pinocchio's
RNEA computes them, a body with no support is reported, each frame depends
only on the frames before it, and bad input is refused."""

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.factors.contacts import sole_points_local
from egograph.recording import Box, Estimate, Scene
from egograph.sim.profile import load_profile
from egograph.sim.simulate import load_motion, simulate
from egograph.solvers.physics import physics_summary
from egograph.solvers.physics_causal import (
    CausalPhysics,
    CausalPhysicsConfig,
    StreamPhysics,
    apply_causal_physics,
    detected_keypoint_sigma,
)

from viz.conftest import truth_estimate

CONFIG = CausalPhysicsConfig(progress=False)
FRAME_NS = 33_333_333


def standing(n: int, lift_m: float = 0.0) -> Estimate:
    """The template body standing still in its rest pose, its lowest sole
    point on the floor (raised by ``lift_m``), n frames at 30 Hz."""
    body = BodyModel.template(1.75)
    T = np.repeat(lie.make_pose(lie.so3_exp(np.array([[0.0, 0.0, 0.7]])), np.zeros((1, 3))), n, axis=0)
    R_local = np.repeat(np.eye(3)[None, None], n, axis=0).repeat(sk.NUM_BONES, axis=1)
    segs, p_sole = sole_points_local(body)
    T[:, 2, 3] += lift_m - body.forward_kinematics(T, R_local).points(segs, p_sole)[0, :, 2].min()
    kin = body.forward_kinematics(T, R_local)
    return Estimate(method="test", stamps_ns=np.arange(n, dtype=np.int64) * FRAME_NS, q=BodyModel.to_q(T, R_local),
                    keypoints=kin.keypoints(), bone_lengths=body.bone_lengths.copy())  # fmt: skip


def test_a_body_standing_still_is_carried_by_its_soles():
    est = standing(30)
    res = apply_causal_physics(est, Scene(), CONFIG)
    fn = res.forces[..., 2]
    weight = res.body_weight_n
    # after a few frames to settle, the soles carry the weight, with no hand of god
    assert np.mean(fn[10:].sum(axis=1)) / weight == pytest.approx(1.0, abs=0.05)
    assert np.nanmax(np.abs(res.root_residual[10:, :3])) < 0.02
    assert np.max(np.linalg.norm(res.estimate.keypoints - est.keypoints, axis=-1)) < 0.01
    # every force inside its cone, only where allowed, and no sole below the floor
    ft = np.linalg.norm(res.forces[..., :2], axis=-1)
    assert np.all(fn >= -1e-6 * weight) and np.all(ft <= 0.8 * fn + 1e-6 * weight)
    assert np.all(fn[~res.contact_allowed] < 1e-6 * weight)
    assert np.min(res.points[..., 2]) > -1e-6
    assert res.estimate.method == "egograph-fixedlag-physics" and res.restarts == 0
    summary = physics_summary(dataclasses.replace(res, root_residual=res.root_residual[10:], forces=res.forces[10:]))
    assert summary["friction_violation_pct"] == 0.0 and summary["friction_ratio_max"] <= 1.0 + 1e-6
    assert summary["root_residual_moment_rms_pct_bwh"] < 2.0 and summary["vertical_force_mean_bw"] == pytest.approx(1.0, abs=0.05)
    assert np.isnan(res.root_residual[0]).all() and np.all(np.isfinite(res.root_residual[1:]))


def test_a_body_standing_on_a_box_is_carried_by_its_top():
    box = Box(center=np.array([0.0, 0.0, 0.1]), half_extents=np.array([0.5, 0.5, 0.1]))
    res = apply_causal_physics(standing(30, lift_m=0.2), Scene(boxes=(box,)), CONFIG)
    assert res.contact_allowed[10:].all()
    assert np.mean(res.forces[10:, :, 2].sum(axis=1)) / res.body_weight_n == pytest.approx(1.0, abs=0.05)
    assert np.nanmax(np.abs(res.root_residual[10:, :3])) < 0.02
    assert np.min(res.points[..., 2]) > 0.2 - 1e-6


def test_the_dynamics_rows_hold_as_rnea_computes_them():
    """The residual the stage reports is the root rows of Pinocchio's RNEA
    at the state and the step's acceleration, with its contact forces
    applied at the sole points (another path than the QP's rows)."""
    est = standing(8)
    stage = CausalPhysics(est.bone_lengths, Scene(), CONFIG)
    for i in range(4):
        stage.step(int(est.stamps_ns[i]), est.q[i])
    q0, v0 = stage.q.copy(), stage.v.copy()
    nudged = est.q[4].copy()
    nudged[2] += 0.01  # ask for an upward acceleration
    frame = stage.step(int(est.stamps_ns[4]), nudged)
    a = (stage.v - v0) / (FRAME_NS * 1e-9)
    model, data = stage.model, stage.data
    pin.forwardKinematics(model, data, q0)
    fext = [pin.Force.Zero() for _ in range(model.njoints)]
    for jid, point, force in zip(stage.sole_ids, frame.points, frame.forces):
        M = data.oMi[jid]
        f_local = M.rotation.T @ force
        fext[jid] += pin.Force(f_local, np.cross(M.rotation.T @ (point - M.translation), f_local))
    root = pin.rnea(model, data, q0, v0, a, fext)[:6] / stage.weight
    assert np.allclose(root, frame.residual, atol=1e-9), (root, frame.residual)
    assert frame.forces[:, 2].sum() > stage.weight  # the soles push it up


def test_a_body_without_support_is_reported():
    """The standing body 0.5 m above the floor: no sole may push, so it falls
    or the residual carries it, and either shows."""
    est = standing(20, lift_m=0.5)
    res = apply_causal_physics(est, Scene(), CONFIG)
    assert not res.contact_allowed.any() and np.allclose(res.forces, 0.0)
    fall = np.mean(res.estimate.keypoints[-1, :, 2] - est.keypoints[-1, :, 2])
    assert physics_summary(res)["root_residual_rms_pct_bw"] > 30.0 or fall < -0.05, fall


@pytest.fixture(scope="module")
def walk():
    """A simulated walk and its truth as a kinematic estimate, its keypoints
    jittered by 1 cm as a stream's are."""
    rec = simulate(load_motion("procedural:8"), load_profile(None), seed=1)
    est = truth_estimate(rec)
    keypoints = est.keypoints + np.random.default_rng(0).normal(0.0, 0.01, est.keypoints.shape)
    return rec, dataclasses.replace(est, keypoints=keypoints)


def test_each_frame_depends_only_on_the_frames_before(walk):
    rec, est = walk
    n = len(est.stamps_ns)
    full = apply_causal_physics(est, rec.scene, CONFIG, keypoints=rec.keypoints)
    changed = dataclasses.replace(est, keypoints=est.keypoints.copy(), q=est.q.copy())
    changed.keypoints[n // 2:] += [0.0, 0.0, 0.05]
    changed.q[n // 2:, 2] += 0.05
    part = apply_causal_physics(changed, rec.scene, CONFIG, keypoints=rec.keypoints)
    assert np.array_equal(full.estimate.q[:n // 2], part.estimate.q[:n // 2])
    assert not np.array_equal(full.estimate.q[n // 2:], part.estimate.q[n // 2:])
    # on a walk it stays with the estimate and keeps its feet above the floor
    # (to first order in the step: the QP's floor rows are linear in it)
    err = np.linalg.norm(full.estimate.keypoints - est.keypoints, axis=-1)
    assert np.mean(err) < 0.05, np.mean(err)
    assert np.min(full.points[..., 2]) > -1e-3


def test_the_stream_follower_steps_each_newest_frame(walk):
    """StreamPhysics on the stream's outputs gives what the estimate replay
    gives when the bone lengths stay put."""
    from egograph.solvers.fixed_lag import FrameEstimate, StreamOutput

    rec, est = walk
    follower = StreamPhysics(rec.scene, rec.keypoints, CONFIG)
    T, R_local = BodyModel.from_q(est.q)
    for i, stamp in enumerate(est.stamps_ns):
        newest = FrameEstimate(i, int(stamp), T[i], R_local[i], est.keypoints[i], est.bone_lengths, np.zeros((0, 3, 3)),
                               np.zeros(0), np.zeros(0))  # fmt: skip
        follower(StreamOutput(newest, [], 0.0))
    streamed = follower.result(est)
    replayed = apply_causal_physics(est, rec.scene, CONFIG, keypoints=rec.keypoints)
    assert np.allclose(streamed.estimate.keypoints, replayed.estimate.keypoints, atol=1e-6)


def test_detections_stand_in_for_the_keypoint_sigmas(walk):
    rec, est = walk
    sigma = detected_keypoint_sigma(rec.keypoints, est.stamps_ns, CONFIG)
    seen = np.zeros(sigma.shape, dtype=bool)
    for k in rec.keypoints.values():
        seen |= k.visible & (k.confidence > 0)
    seen[:, sk.KEYPOINTS.index("head")] = True
    assert np.array_equal(sigma == CONFIG.sigma_seen_m, seen)
    assert set(np.unique(sigma)) <= {CONFIG.sigma_seen_m, CONFIG.sigma_unseen_m}


def test_a_gap_restarts_the_state():
    est = standing(12)
    stamps = est.stamps_ns.copy()
    stamps[6:] += 10 * FRAME_NS  # a third of a second without frames
    res = apply_causal_physics(dataclasses.replace(est, stamps_ns=stamps), Scene(), CONFIG)
    assert np.isnan(res.root_residual[[0, 6]]).all() and np.isfinite(res.root_residual[[1, 5, 7]]).all()


def test_bad_input_is_refused():
    est = standing(6)
    with pytest.raises(ValueError, match="at least 2 frames"):
        apply_causal_physics(dataclasses.replace(est, stamps_ns=est.stamps_ns[:1], q=est.q[:1], keypoints=est.keypoints[:1]),
                             Scene(), CONFIG)  # fmt: skip
    with pytest.raises(ValueError, match="increase"):
        apply_causal_physics(dataclasses.replace(est, stamps_ns=est.stamps_ns[::-1].copy()), Scene(), CONFIG)
    q = est.q.copy()
    q[3, 10] = np.nan
    with pytest.raises(ValueError, match="not finite"):
        apply_causal_physics(dataclasses.replace(est, q=q), Scene(), CONFIG)
    for bad in ({"friction": 0.0}, {"sigma_residual_bw": -1.0}, {"kp": np.nan}, {"solver": "nope"}, {"max_deviation_m": 0.0}):
        with pytest.raises(ValueError):
            CausalPhysicsConfig(**bad)
