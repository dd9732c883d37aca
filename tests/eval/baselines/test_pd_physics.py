"""The ``pd-physics`` baseline (PhysEgo's control loop): it tracks a clean
reference, pushes feet out of the floor, reduces jitter, keeps a standing
body standing, and its contact step is consistent with Pinocchio's dynamics.

References are made from the procedural motion on the template body (exact
configurations, no solver in the loop); the recording they run in needs only
its scene (the floor), so it carries no truth at all. Bounds are regression
bounds with margin; speed is measured by ``egograph bench``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.geometry import foot_geometry, rest_pose_root_height
from egograph.body.model import NV, BodyModel
from egograph.eval import metrics
from egograph.eval.baselines import pd_physics as pd
from egograph.recording import Estimate, Recording, Rig, Scene
from egograph.sim.procedural import procedural_motion
from egograph.sim.profile import load_profile
from egograph.sim.simulate import load_motion, simulate

BODY = BodyModel.template()
PERIOD_NS = 33_333_333  # 30 Hz
SCENE = Scene()
REC = Recording(rig=Rig((), (), sk.KEYPOINTS), headset=None, keypoints={}, imus={}, scene=SCENE)
"""A recording with nothing but the floor: pd-physics with a given reference reads nothing else."""


# ------------------------------------------------------------------ helpers


def reference(T: np.ndarray, R_local: np.ndarray, **fields) -> Estimate:
    """An Estimate of the configurations on BODY at 30 Hz."""
    stamps = fields.pop("stamps_ns", np.arange(len(T), dtype=np.int64) * PERIOD_NS)
    kin = BODY.forward_kinematics(T, R_local)
    return Estimate("reference", stamps, BodyModel.to_q(T, R_local), kin.keypoints(), BODY.bone_lengths.copy(), **fields)


def depths_m(est: Estimate) -> np.ndarray:
    """(N,) deepest sole point below the floor per frame [m] (the metric's definition)."""
    kin = BODY.forward_kinematics(*BodyModel.from_q(est.q))
    heights = metrics.plane_heights(metrics.sole_points(BODY, kin), SCENE.ground_normal, SCENE.ground_offset)
    return metrics.penetration_depths(heights.reshape(len(est.q), -1))


def raised(T: np.ndarray, dz: float) -> np.ndarray:
    T = T.copy()
    T[:, 2, 3] += dz
    return T


def keypoint_error_m(a: Estimate, b: Estimate) -> np.ndarray:
    return np.linalg.norm(a.keypoints - b.keypoints, axis=-1)


@pytest.fixture(scope="module")
def walk():
    """(T_world_pelvis, R_local) of 8 s of procedural motion (walk, turn, halt, arms, knee raise)."""
    motion = procedural_motion(duration_s=8.0)
    R = motion.R_world_joint
    T = lie.make_pose(R[:, 0], motion.p_world_joint[:, 0])
    R_local = np.swapaxes(R[:, list(sk.PARENTS[1:])], -1, -2) @ R[:, 1:]
    return T, R_local


def standing(n: int) -> tuple[np.ndarray, np.ndarray]:
    """n frames of the rest pose, soles on the floor."""
    T = lie.make_pose(np.broadcast_to(np.eye(3), (n, 3, 3)), np.tile([0.0, 0.0, rest_pose_root_height(BODY)], (n, 1)))
    return T, np.broadcast_to(np.eye(3), (n, sk.NUM_BONES, 3, 3)).copy()


# ------------------------------------------------------------------ eq. 6.2


def test_smoothing_is_recursive_slerp():
    """A rotation stepping by 0.6 rad (and the root by 10 cm) is approached
    as ``1 - (1 - alpha)^t``; a gap of two periods counts as two steps."""
    n, alpha, step = 6, 0.5, 0.6
    axis = np.array([1.0, 2.0, 2.0]) / 3.0
    R = np.broadcast_to(np.eye(3), (n, 2, 3, 3)).copy()
    R[1:, 1] = lie.so3_exp(step * axis)
    p = np.zeros((n, 3))
    p[1:, 0] = 0.1
    stamps = np.array([0, 1, 2, 4, 5, 6], dtype=np.int64) * PERIOD_NS  # frame 3 comes after a gap
    R_s, p_s = pd.smooth_reference(R, p, stamps, alpha)
    steps = np.array([0, 1, 2, 4, 5, 6])
    reached = 1.0 - (1.0 - alpha) ** steps
    np.testing.assert_allclose(lie.so3_log(R_s[:, 1]), reached[:, None] * step * axis, atol=1e-9)
    np.testing.assert_allclose(R_s[:, 0], R[:, 0], atol=1e-12)  # a constant rotation stays
    np.testing.assert_allclose(p_s[:, 0], 0.1 * reached, atol=1e-12)
    R_1, p_1 = pd.smooth_reference(R, p, stamps, 1.0)
    np.testing.assert_allclose(R_1, R, atol=1e-12)
    np.testing.assert_allclose(p_1, p, atol=1e-12)


# ------------------------------------------------------------------ behaviour


def test_tracks_a_reference_that_does_not_penetrate(walk):
    """Off the floor the simulation is the smoothed reference: without
    smoothing it reproduces the reference to millimetres (the PD with
    feed-forward plus exact inverse dynamics), with the default smoothing it
    lags by about a frame (a few cm at walking speed)."""
    T, R_local = walk
    clean = reference(T, R_local)
    ref = reference(raised(T, max(depths_m(clean).max(), 0.0) + 0.01), R_local)
    assert depths_m(ref).max() < -0.005
    exact = pd.run(REC, pd.PdPhysicsConfig(smoothing_alpha=1.0), reference=ref)
    err = keypoint_error_m(exact, ref)
    assert err.mean() < 0.003 and err.max() < 0.01, f"error {1000 * err.mean():.2f} mm mean, {1000 * err.max():.2f} mm max"
    smoothed = pd.run(REC, reference=ref)
    err = keypoint_error_m(smoothed, ref)
    p95 = np.percentile(err, 95)
    assert err.mean() < 0.025 and p95 < 0.08, f"error {100 * err.mean():.2f} cm mean, {100 * p95:.2f} cm 95th percentile"
    assert depths_m(smoothed).max() < 0.0


def test_feet_pushed_into_the_floor_come_out(walk):
    """A reference sunk 5 cm into the floor: the ground lifts the body, the
    posture is kept, and the penetration drops to millimetres."""
    T, R_local = walk
    ref = reference(raised(T, -0.05), R_local)
    out = pd.run(REC, reference=ref)
    agp_in, ngp_in = metrics.ground_penetration(depths_m(ref))
    agp_out, ngp_out = metrics.ground_penetration(depths_m(out))
    assert agp_in > 50.0 and ngp_in[10] == 0.0
    assert agp_out < 0.2 * agp_in, f"AGP {agp_in:.1f} mm -> {agp_out:.1f} mm"
    assert ngp_out[10] > 80.0, f"frames within 10 mm of the floor: {ngp_out[10]:.1f} %"
    _, R_in = BodyModel.from_q(ref.q)
    T_out, R_out = BodyModel.from_q(out.q)
    posture_deg = np.degrees(lie.rotation_angle(np.swapaxes(R_in, -1, -2) @ R_out))
    assert posture_deg.mean() < 2.0, f"joint rotations differ from the reference by {posture_deg.mean():.2f} deg"
    lift = T_out[30:, 2, 3] - T[30:, 2, 3] + 0.05  # after the first second
    assert 0.03 < np.median(lift) < 0.08, f"pelvis lifted by {100 * np.median(lift):.1f} cm (median)"


def test_jitter_of_a_noisy_reference_is_reduced(walk):
    """White noise on every rotation (2 deg) and the root (1 cm): the
    smoothed, simulated motion jitters far less (eq. 6.4) and is about as
    accurate (the smoothing's lag costs what the averaging gains), at the
    chapter's alpha 0.5 (the default 0.75, chosen on the benchmark's
    tuning clips, smooths less: measured 45.6 -> 14.9 mm, 3.71 -> 3.94 cm)."""
    T, R_local = walk
    rng = np.random.default_rng(0)
    n = len(T)
    T_noisy = lie.make_pose(T[:, :3, :3] @ lie.so3_exp(rng.normal(scale=np.radians(2.0), size=(n, 3))),
                            T[:, :3, 3] + rng.normal(scale=0.01, size=(n, 3)))
    R_noisy = R_local @ lie.so3_exp(rng.normal(scale=np.radians(2.0), size=(n, sk.NUM_BONES, 3)))
    truth, noisy = reference(T, R_local), reference(T_noisy, R_noisy)
    out = pd.run(REC, pd.PdPhysicsConfig(smoothing_alpha=0.5), reference=noisy)
    j_in, j_out, j_truth = (metrics.jitter_mm(e.keypoints) for e in (noisy, out, truth))
    assert j_out < 0.3 * j_in, f"jitter {j_in:.1f} mm -> {j_out:.1f} mm (truth {j_truth:.1f} mm)"
    e_in, e_out = keypoint_error_m(noisy, truth).mean(), keypoint_error_m(out, truth).mean()
    assert e_out < 1.05 * e_in, f"MPJPE {100 * e_in:.2f} cm -> {100 * e_out:.2f} cm"


def test_standing_reference_stays_standing():
    """3 s of standing still with the soles 1 cm in the floor: the body
    rises onto the floor and stays upright and still (no fall, no blow-up)."""
    T, R_local = standing(90)
    ref = reference(raised(T, -0.01), R_local)
    out = pd.run(REC, reference=ref)
    T_out, R_out = BodyModel.from_q(out.q)
    assert np.all(np.isfinite(out.q))
    height = T_out[:, 2, 3] - T[:, 2, 3]
    assert np.all(np.abs(height) < 0.02), f"pelvis height off the standing height by {100 * np.abs(height).max():.2f} cm"
    tilt_deg = np.degrees(lie.rotation_angle(T_out[:, :3, :3]))
    assert tilt_deg.max() < 2.0, f"pelvis turned by up to {tilt_deg.max():.2f} deg"
    drift = np.linalg.norm(T_out[:, :2, 3], axis=-1)
    assert drift.max() < 0.01, f"pelvis drifted {100 * drift.max():.2f} cm"
    speed = np.linalg.norm(np.diff(out.keypoints[-15:], axis=0), axis=-1).max()
    assert speed < 1e-3, f"still moving by {1000 * speed:.2f} mm/frame at the end"
    depth = depths_m(out)
    assert depth[0] == pytest.approx(0.01, abs=1e-6) and depth[-30:].max() < 0.004, f"final depth {1000 * depth[-1]:.1f} mm"


def test_compliant_ankles_flatten_the_feet():
    """Standing with both feet pitched 15 deg toe-down into the floor (the
    ankles at their standing height): stiff joints lift and tilt the body
    onto the toes; compliant ankles let the feet settle flat instead."""
    T, R_local = standing(60)
    for side in ("l_ankle", "r_ankle"):
        R_local[:, sk.JOINT_INDEX[side] - 1] = lie.rot_y(np.radians(15.0))
    ref = reference(T, R_local)
    assert depths_m(ref).min() > 0.03
    stiff = pd.run(REC, reference=ref)
    soft = pd.run(REC, pd.PdPhysicsConfig(compliant_joints=("l_ankle", "r_ankle")), reference=ref)
    rise = {name: BodyModel.from_q(e.q)[0][-10:, 2, 3].mean() - T[0, 2, 3] for name, e in (("stiff", stiff), ("soft", soft))}
    assert rise["stiff"] > 0.02 and abs(rise["soft"]) < 0.005, f"pelvis rise [m]: {rise}"
    assert depths_m(soft)[-10:].max() < 0.003 and depths_m(stiff)[-10:].max() < 0.01
    foot = sk.SEGMENT_INDEX["l_foot"]
    kin = BODY.forward_kinematics(*BodyModel.from_q(soft.q))
    pitch_deg = np.degrees(np.arcsin(-kin.R_world_seg[-1, foot, 2, 0]))
    assert abs(pitch_deg) < 3.0, f"left foot pitched {pitch_deg:.1f} deg at the end (reference 15 deg)"


# ------------------------------------------------------------------ the contact step


def test_penalty_solve_on_a_point_mass():
    """A 2 kg point mass: pressed in and sliding fast it gets Coulomb
    friction against the slip; moving out fast enough it is let go; at rest
    in the floor it gets the static spring force and no friction."""
    k, c, c_t, mu, h = 1.0e4, 200.0, 200.0, 0.5, 0.01
    n = np.array([0.0, 0.0, 1.0])
    W = np.eye(3) / 2.0
    f = pd.solve_penalty(W, np.array([[2.0, 0.0, -0.1]]), np.array([0.01]), n, k, c, c_t, mu, h)[0]
    v_end = np.array([2.0, 0.0, -0.1]) + h * W @ f
    assert f[2] == pytest.approx(k * (0.01 - h * v_end[2]) - c * v_end[2], rel=1e-9)
    assert f[0] == pytest.approx(-mu * f[2], rel=1e-9) and f[1] == pytest.approx(0.0, abs=1e-9)
    leaving = pd.solve_penalty(W, np.array([[0.0, 0.0, 5.0]]), np.array([0.01]), n, k, c, c_t, mu, h)
    np.testing.assert_array_equal(leaving, 0.0)
    f = pd.solve_penalty(W, np.zeros((1, 3)), np.array([0.01]), n, k, c, c_t, mu, h)[0]
    v_end = h * W @ f
    np.testing.assert_allclose(f, [0.0, 0.0, k * (0.01 - h * v_end[2]) - c * v_end[2]], rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("compliant", [(), ("l_ankle", "r_ankle")])
def test_contact_step_is_consistent_with_the_dynamics(compliant):
    """One control step of a body standing 1 cm in the floor, checked
    against independent computations:

    * the spatial forces on the ankles are the sole-point forces: their
      generalised force (RNEA with and without them) equals ``J^T f`` with
      the point Jacobians by finite differences of egograph's own forward
      kinematics (frames and conventions);
    * the stiff joints keep their PD accelerations, and the root residual
      (and the compliant joints' torques) are the contact-free ones;
    * the normal force obeys the penalty law at the end of the step,
      ``f_n = k (d - h v_n+) - c v_n+``, with the velocity the step
      produced; friction is ``f_t = -c_t v_t+`` below its Coulomb cap and
      on it where the point slides.
    """
    config = pd.PdPhysicsConfig(compliant_joints=compliant)
    T, R_local = standing(2)
    T = raised(T, -0.01)
    T[:, :3, :3] = lie.rot_y(0.02)  # a little tilt: heels and toes at different depths
    R = np.concatenate([T[:, None, :3, :3], R_local], axis=1)
    ref = pd._Reference.make(R, T[:, :3, 3], np.array([0, PERIOD_NS]))
    tg = pd._sample(ref, np.array([0]), np.array([0.0]))
    sim = pd._Simulator(BODY, SCENE, config)
    model = BODY.pin_model
    q0 = tg.q[0].copy()
    v0 = np.zeros(NV)
    v0[0:3] = [0.05, 0.0, -0.1]  # moving forward and down
    h = 1.0 / (config.sim_rate_hz * config.control_iterations)
    q1, v1 = sim.step(q0, v0, tg, 0, h)
    a_des, tau, contact = sim.last
    assert contact is not None and len(contact.feet) == 8

    data = model.createData()
    free = pin.rnea(model, data, q0, v0, a_des).copy()
    a = (v1 - v0) / h
    free_cols = np.zeros(NV, dtype=bool)
    free_cols[0:6] = True
    for name in compliant:
        free_cols[6 + 3 * (sk.JOINT_INDEX[name] - 1) :][:3] = True
    np.testing.assert_allclose(a[~free_cols], a_des[~free_cols], atol=1e-8)
    assert np.abs(a[free_cols] - a_des[free_cols]).max() > 1.0  # the ground does move them
    np.testing.assert_allclose(tau[free_cols], free[free_cols], rtol=1e-9, atol=1e-8)

    feet = foot_geometry(BODY)

    def sole_world(q):
        kin = BODY.forward_kinematics(*BodyModel.from_q(q[None]))
        pairs = zip(contact.feet, contact.points)
        return np.stack([kin.points([feet[f].segment], feet[f].sole_points[[p]])[0, 0] for f, p in pairs])

    eps = 1e-7
    p0 = sole_world(q0)
    J = np.stack([(sole_world(pin.integrate(model, q0, eps * e)) - p0) / eps for e in np.eye(NV)], axis=-1)  # (P, 3, NV)
    np.testing.assert_allclose(contact.depth, -p0[:, 2], atol=1e-9)
    # generalised contact force: RNEA without minus RNEA with the wrenches, at the same acceleration
    fext = pin.StdVec_Force()
    for _ in range(model.njoints):
        fext.append(pin.Force.Zero())
    for foot, w in contact.wrenches:
        fext[sim.foot_joints[foot]] = pin.Force(w)
    with_f = pin.rnea(model, data, q0, v0, a, fext).copy()
    without = pin.rnea(model, data, q0, v0, a).copy()
    J_T_f = np.einsum("pin,pi->n", J, contact.forces)
    np.testing.assert_allclose(without - with_f, J_T_f, atol=1e-4 * np.abs(contact.forces).max())
    # penalty law at the end of the step (friction below its Coulomb cap here)
    v_end = J @ v1  # (P, 3) point velocities after the step
    f_n, f_t = contact.forces[:, 2], contact.forces[:, :2]
    k, c, c_t = config.contact_stiffness_n_per_m, config.contact_damping_n_s_per_m, config.friction_damping_n_s_per_m
    law_n = k * (contact.depth - h * v_end[:, 2]) - c * v_end[:, 2]
    np.testing.assert_allclose(f_n, law_n, rtol=1e-4, atol=1e-4 * f_n.max())
    assert np.all(f_n > 0)
    cap = config.friction_coefficient * f_n
    t_norm = np.linalg.norm(f_t, axis=1)
    stick = t_norm < cap * (1.0 - 1e-6)
    assert stick.sum() >= 4 and np.all(t_norm <= cap * (1.0 + 1e-6))
    np.testing.assert_allclose(f_t[stick], -c_t * v_end[stick, :2], rtol=1e-4, atol=1e-4 * f_n.max())
    assert np.all(np.sum(f_t[~stick] * v_end[~stick, :2], axis=1) <= 0.0)  # sliding friction opposes the slip


# ------------------------------------------------------------------ interface


def test_output_is_an_estimate_of_the_reference_frames(walk):
    T, R_local = walk
    n = 40
    mountings = {"l_wrist": np.array([1.0, 0.0, 0.0, 0.0]), "r_ankle": np.tile([0.0, 1.0, 0.0, 0.0], (n, 1))}
    headings = {"l_wrist": np.linspace(0.0, 0.1, n)}
    ref = reference(T[:n], R_local[:n], imu_mountings=mountings, imu_heading_offsets=headings)
    out = pd.run(REC, reference=ref)
    assert out.method == "pd-physics"
    np.testing.assert_array_equal(out.stamps_ns, ref.stamps_ns)
    np.testing.assert_array_equal(out.bone_lengths, ref.bone_lengths)
    assert out.q.shape == (n, 99)
    np.testing.assert_allclose(np.linalg.norm(out.q[:, 3:7], axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(out.keypoints, BODY.forward_kinematics(*BodyModel.from_q(out.q)).keypoints(), atol=1e-12)
    assert set(out.imu_mountings) == set(mountings) and set(out.imu_heading_offsets) == set(headings)
    for name in mountings:
        np.testing.assert_array_equal(out.imu_mountings[name], mountings[name])
    np.testing.assert_array_equal(out.imu_heading_offsets["l_wrist"], headings["l_wrist"])
    np.testing.assert_allclose(out.q[0], ref.q[0], atol=1e-12)  # starts at the reference


def test_irregular_stamps_land_on_simulation_frames(walk):
    """A dropped camera frame (a 2-period interval) is simulated as 4
    frames at 60 Hz; the output stays at the reference's stamps."""
    T, R_local = walk
    keep = np.r_[0:20, 21:40]
    stamps = np.arange(40, dtype=np.int64)[keep] * PERIOD_NS
    ref = reference(raised(T, 0.05)[keep], R_local[keep], stamps_ns=stamps)
    np.testing.assert_array_equal(pd._simulation_frames(stamps, 60.0)[18:21], [2, 4, 2])
    out = pd.run(REC, pd.PdPhysicsConfig(smoothing_alpha=1.0), reference=ref)
    np.testing.assert_array_equal(out.stamps_ns, stamps)
    assert keypoint_error_m(out, ref).max() < 0.01


def test_bad_input_is_refused(walk):
    T, R_local = walk
    ref = reference(T[:10], R_local[:10])
    q = ref.q.copy()
    q[4, 20] = np.nan
    with pytest.raises(ValueError, match=r"not finite.*frame 4"):
        pd.run(REC, reference=dataclasses.replace(ref, q=q))
    empty = dataclasses.replace(ref, stamps_ns=ref.stamps_ns[:0], q=ref.q[:0], keypoints=ref.keypoints[:0])
    with pytest.raises(ValueError, match="no frames"):
        pd.run(REC, reference=empty)
    one = dataclasses.replace(ref, stamps_ns=ref.stamps_ns[:1], q=ref.q[:1], keypoints=ref.keypoints[:1])
    with pytest.raises(ValueError, match="at least 2"):
        pd.run(REC, reference=one)
    with pytest.raises(ValueError, match="increase strictly"):
        pd.run(REC, reference=dataclasses.replace(ref, stamps_ns=ref.stamps_ns[::-1].copy()))
    with pytest.raises(ValueError, match="bone_lengths"):
        pd.run(REC, reference=dataclasses.replace(ref, bone_lengths=np.full(23, np.nan)))
    with pytest.raises(ValueError, match="smoothing_alpha"):
        pd.PdPhysicsConfig(smoothing_alpha=0.0)
    with pytest.raises(ValueError, match="control_iterations"):
        pd.PdPhysicsConfig(control_iterations=0)


# ------------------------------------------------------------------ on the kmeans-calib baseline (table 6.2)


@pytest.fixture(scope="module")
def simulated():
    """A simulated recording without its truth, the truth, the kmeans-calib
    baseline's estimate (EgoVIP's) and pd-physics with its default reference."""
    from egograph.eval.baselines import kmeans_calib

    rec = simulate(load_motion("procedural:8"), load_profile(None), seed=0)
    blind = dataclasses.replace(rec, truth=None, estimate=None)
    return blind, rec.truth, kmeans_calib.run(blind), pd.run(blind)


def test_default_reference_is_the_kmeans_calib_baseline_or_without_imus_filtered(simulated):
    from egograph.eval.baselines import filtered

    rec, _, ref, out = simulated
    np.testing.assert_array_equal(out.stamps_ns, ref.stamps_ns)
    np.testing.assert_array_equal(out.bone_lengths, ref.bone_lengths)
    np.testing.assert_array_equal(out.q, pd.run(rec, reference=ref).q)
    no_imus = dataclasses.replace(rec, imus={})
    np.testing.assert_array_equal(pd.run(no_imus).q, pd.run(no_imus, reference=filtered.run(no_imus)).q)


def test_makes_the_kmeans_calib_baseline_physical(simulated):
    """The point of the baseline (table 6.2): less jitter and less ground
    penetration than its input."""
    rec, truth, ref, out = simulated
    before, after = (metrics.evaluate(truth, e, scene=rec.scene) for e in (ref, out))
    summary = {k: (round(before[k], 2), round(after[k], 2)) for k in ("jitter_mm", "agp_mm", "ngp_0mm_pct", "mpjpe_cm")}
    assert after["jitter_mm"] < 0.6 * before["jitter_mm"], summary
    assert after["agp_mm"] < 0.5 * before["agp_mm"], summary
    assert after["ngp_0mm_pct"] > before["ngp_0mm_pct"] + 10.0, summary
    assert after["mpjpe_cm"] < before["mpjpe_cm"] + 3.0, summary  # the price: lag and a body lifted out of the floor


def test_registered_as_a_baseline():
    from egograph.eval.baselines import BASELINES

    assert BASELINES["pd-physics"] is pd.run


def test_flipping_reference_rotations_are_reported(walk, caplog):
    """Per-frame IK can flip a bone's twist between frames with the keypoints
    unchanged; slerp smoothing then swings through poses the reference never
    had, which the baseline reports."""
    T, R_local = walk
    R_local = R_local[:20].copy()
    R_local[10, sk.JOINT_INDEX["l_elbow"] - 1] = R_local[10, sk.JOINT_INDEX["l_elbow"] - 1] @ lie.rot_z(np.pi * 0.9)
    with caplog.at_level("WARNING", logger="egograph.eval.baselines.pd_physics"):
        pd.run(REC, reference=reference(raised(T[:20], 0.05), R_local))
    assert "jump by more than 90 deg between frames 2 times" in caplog.text and "l_elbow 2" in caplog.text
    caplog.clear()
    with caplog.at_level("WARNING", logger="egograph.eval.baselines.pd_physics"):
        pd.run(REC, reference=reference(raised(T[:20], 0.05), R_local * 0 + np.eye(3)))
    assert "jump" not in caplog.text
