"""The first guess of the IMU calibrations and of the twists the keypoints do not see (solvers.initialise)."""

from types import SimpleNamespace

import numpy as np

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.factors.core import CalibrationState
from egograph.factors.imu_orientation import CalibrationPriorConfig
from egograph.body.limits import HINGE_LIMITS, hinge_angles
from egograph.factors.posture import hinge_plane_angles
from egograph.solvers.initialise import HEADING_GRID, initial_calibration, turn_to_hinge_planes, twist_segments_to_imus
from egograph.solvers.problem import ImuData

SHANK = sk.SEGMENT_INDEX["l_shank"]


def _problem(R_world_seg: np.ndarray, R_seg_imu: np.ndarray, heading: float):
    """One ankle IMU whose reports follow the model exactly: Rz(h) R_world_seg R_seg_imu."""
    frames = np.arange(len(R_world_seg))
    R_meas = lie.rot_z(heading) @ R_world_seg[:, SHANK] @ R_seg_imu
    imu = ImuData(0, "l_ankle", SHANK, frames, R_meas)
    return SimpleNamespace(rig=SimpleNamespace(imus=(SimpleNamespace(name="l_ankle"),)), imus=(imu,))


def _segments(R_shank: np.ndarray) -> np.ndarray:
    R = np.tile(np.eye(3), (len(R_shank), sk.NUM_JOINTS, 1, 1))
    R[:, SHANK] = R_shank
    return R


def test_a_segment_turning_about_the_vertical_takes_the_prior_split():
    """A vertical shank turning about itself cannot tell a heading offset from
    a mounting twist (Rz(h) R = R Rz(h)): the guess splits the turn by the
    prior's spreads instead of picking an arbitrary point of the valley."""
    yaw = np.linspace(0.0, 1.5, 60)
    R_world_seg = _segments(lie.rot_z(yaw))
    h_true, twist_true = np.deg2rad(15.0), np.deg2rad(10.0)
    calib = initial_calibration(_problem(R_world_seg, lie.rot_z(twist_true), h_true), R_world_seg)
    prior = CalibrationPriorConfig()
    total = h_true + twist_true
    expected_h = total * prior.sigma_heading_rad**2 / (prior.sigma_heading_rad**2 + prior.sigma_mounting_rad**2)
    step = HEADING_GRID[1] - HEADING_GRID[0]
    assert abs(calib.heading[0] - expected_h) <= step
    # whatever the split, the guess explains the measurements
    R_pred = lie.rot_z(calib.heading[0]) @ R_world_seg[:, SHANK] @ calib.R_seg_imu[0]
    R_meas = lie.rot_z(h_true) @ R_world_seg[:, SHANK] @ lie.rot_z(twist_true)
    assert np.degrees(lie.rotation_angle(np.swapaxes(R_meas, -1, -2) @ R_pred)).max() < 0.5


def test_an_excited_segment_gives_its_heading_even_far_from_zero():
    """A shank that swings forward and sideways separates heading and mounting:
    the data outweigh the prior, a 40 deg heading and 15 deg mounting are found
    to within a step of the heading grid (the prior leans a first guess
    towards zero by up to a step; the smoother refines it)."""
    t = np.linspace(0.0, 4.0, 120)
    R_shank = lie.rot_z(0.4 * np.sin(t)) @ lie.so3_exp(np.stack([0.3 * np.sin(2.1 * t), 0.6 * np.sin(1.3 * t), 0 * t], axis=1))
    R_world_seg = _segments(R_shank)
    R_seg_imu = lie.so3_exp(np.deg2rad(15.0) * np.array([0.6, 0.0, 0.8]))
    calib = initial_calibration(_problem(R_world_seg, R_seg_imu, np.deg2rad(40.0)), R_world_seg)
    step = HEADING_GRID[1] - HEADING_GRID[0]
    assert abs(calib.heading[0] - np.deg2rad(40.0)) <= step + 1e-12
    assert np.degrees(lie.rotation_angle(calib.R_seg_imu[0].T @ R_seg_imu)) < 3.0


def test_segments_take_the_imus_twist_and_keep_their_direction():
    """The IK cannot see a forearm turn about itself: a first guess 90 deg off
    in twist is turned to the IMU's twist (through an identity mounting), its
    direction and the wrist stay where the keypoints put them."""
    body = BodyModel.template()
    forearm = sk.SEGMENT_INDEX["l_forearm"]
    axis = body.bone_directions[sk.PRIMARY_CHILD[forearm] - 1]
    rng = np.random.default_rng(3)
    n = 40
    R_local = lie.so3_exp(rng.normal(scale=0.3, size=(n, sk.NUM_BONES, 3)))
    T = np.tile(np.eye(4), (n, 1, 1))
    kin = body.forward_kinematics(T, R_local)
    heading = np.deg2rad(12.0)
    R_true_seg = kin.R_world_seg[:, forearm] @ lie.so3_exp(np.deg2rad(90.0) * axis)  # the IK is 90 deg off in twist
    R_meas = lie.rot_z(heading) @ R_true_seg  # identity mounting
    imu = ImuData(0, "l_wrist", forearm, np.arange(n), R_meas)
    problem = SimpleNamespace(rig=SimpleNamespace(imus=(SimpleNamespace(name="l_wrist"),)), imus=(imu,))
    calib = CalibrationState(np.eye(3)[None], np.array([heading]))
    fixed = body.forward_kinematics(T, twist_segments_to_imus(problem, body, R_local, kin.R_world_seg, calib))
    err = lie.rotation_angle(np.swapaxes(fixed.R_world_seg[:, forearm], -1, -2) @ R_true_seg)
    assert np.degrees(err).max() < 1e-6
    wrist = sk.JOINT_INDEX["l_wrist"]
    np.testing.assert_allclose(fixed.p_world_joint[:, wrist], kin.p_world_joint[:, wrist], atol=1e-12)
    turned = {forearm}
    for j in range(1, sk.NUM_JOINTS):  # parents come before their children
        if sk.PARENTS[j] in turned:
            turned.add(j)
    others = [j for j in range(sk.NUM_JOINTS) if j not in turned]
    np.testing.assert_allclose(fixed.R_world_seg[:, others], kin.R_world_seg[:, others], atol=1e-12)


def test_bent_hinges_are_turned_into_their_planes_and_nothing_moves():
    """An IK guess whose elbows and knees bend sideways (the upper arm or
    thigh turned about itself): after the turn every clearly bent hinge lies
    in its plane, straight ones are left alone, and no joint moves nor does
    any segment below a hinge turn."""
    body = BodyModel.template()
    rng = np.random.default_rng(5)
    n = 60
    R_local = lie.so3_exp(rng.normal(scale=0.8, size=(n, sk.NUM_BONES, 3)))
    hinges = [lim.joint for lim in HINGE_LIMITS]
    straight = np.arange(n) < 5
    R_local[np.ix_(straight, [j - 1 for j in hinges])] = lie.so3_exp(0.01 * rng.normal(size=(5, len(hinges), 3)))
    T = np.tile(np.eye(4), (n, 1, 1))
    kin = body.forward_kinematics(T, R_local)
    turned = turn_to_hinge_planes(body, R_local)
    after = body.forward_kinematics(T, turned)

    np.testing.assert_allclose(after.p_world_joint, kin.p_world_joint, atol=1e-12)
    below = [j for j in range(sk.NUM_JOINTS) if j not in {sk.PARENTS[h] for h in hinges}]
    np.testing.assert_allclose(after.R_world_seg[:, below], kin.R_world_seg[:, below], atol=1e-12)

    axes = np.array([lim.axis for lim in HINGE_LIMITS])
    side_before = hinge_plane_angles(R_local[:, [j - 1 for j in hinges]], axes, body.long_axes(hinges))[0]
    side = hinge_plane_angles(turned[:, [j - 1 for j in hinges]], axes, body.long_axes(hinges))[0]
    d = np.einsum("nhij,hj->nhi", turned[:, [j - 1 for j in hinges]], body.long_axes(hinges))
    bent = np.linalg.norm(np.cross(d, -np.eye(3)[2]), axis=-1) > np.sin(np.deg2rad(20.0))
    assert bent.sum() > 100 and np.degrees(np.abs(side_before[bent])).max() > 30.0
    assert np.degrees(np.abs(side[bent])).max() < 1e-6
    np.testing.assert_allclose(turned[straight], R_local[straight], atol=1e-12)

    # the plane only keeps a backward bend; flex_clear_bends turns it forward
    flexed = turn_to_hinge_planes(body, R_local, flex_clear_bends=True)
    np.testing.assert_allclose(body.forward_kinematics(T, flexed).p_world_joint, kin.p_world_joint, atol=1e-12)
    flexion = np.stack([hinge_angles(turned[:, lim.joint - 1], lim.axis)[0] for lim in HINGE_LIMITS], axis=1)
    flexion_after = np.stack([hinge_angles(flexed[:, lim.joint - 1], lim.axis)[0] for lim in HINGE_LIMITS], axis=1)
    assert (flexion[bent] < np.deg2rad(-20.0)).sum() > 20
    assert np.all(flexion_after[bent] > np.deg2rad(19.0))
    np.testing.assert_allclose(flexed[straight], R_local[straight], atol=1e-12)


def test_legs_are_scaled_until_the_body_stands_on_the_floor():
    """A standing body whose template legs end 8 cm above the floor (a wearer
    with longer legs than the template's) gets its thighs and shanks
    stretched until the soles touch it, and nothing else changes; 3 cm above
    the floor (within reach of the contacts), 3 cm in it, or without the
    rule, the legs stay as they are."""
    from egograph.body.geometry import rest_pose_root_height
    from egograph.factors.contacts import sole_heights, sole_points_local
    from egograph.recording import Scene
    from egograph.solvers.initialise import LEG_BONES, InitConfig, legs_to_the_floor

    body, scene = BodyModel.template(1.7), Scene()
    R_local = np.tile(np.eye(3), (20, sk.NUM_BONES, 1, 1))
    legs_bones = list(LEG_BONES)
    for lift in (0.08, 0.03, -0.03):
        T = np.tile(np.eye(4), (20, 1, 1))
        T[:, 2, 3] = rest_pose_root_height(body) + lift + np.linspace(0.0, 0.04, 20)  # most frames higher still
        lengths = legs_to_the_floor(body, T, R_local, scene, InitConfig())
        np.testing.assert_array_equal(legs_to_the_floor(body, T, R_local, scene, InitConfig(support_percentile=None)), body.bone_lengths)
        if lift < InitConfig().support_gate_m:
            np.testing.assert_array_equal(lengths, body.bone_lengths)
            continue
        others = np.setdiff1d(np.arange(sk.NUM_BONES), legs_bones)
        np.testing.assert_array_equal(lengths[others], body.bone_lengths[others])
        assert np.all(lengths[legs_bones] > body.bone_lengths[legs_bones])
        legs = body.with_bone_lengths(lengths)
        segments, p_seg = sole_points_local(legs)
        lowest = sole_heights(legs.forward_kinematics(T, R_local).points(segments, p_seg), *scene.floor_plane()).min(axis=-1)
        assert abs(np.percentile(lowest, 10)) < 2e-3, np.percentile(lowest, 10)
