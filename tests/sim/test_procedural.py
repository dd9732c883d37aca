"""Tests of the procedural motion generator (no shared data needed)."""

from __future__ import annotations

import numpy as np
import pytest

from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.sim.procedural import MAX_DURATION_S, MIN_DURATION_S, _Schedule, _Style, procedural_motion, sole_points

J = sk.JOINT_INDEX
ON_FLOOR_M = 0.01


@pytest.fixture(scope="module")
def motion():
    return procedural_motion()


@pytest.fixture(scope="module")
def sched():
    return _Schedule.make(10.0, _Style.sample(None, 1.75))


def frames(motion, t0: float, t1: float) -> np.ndarray:
    t = np.arange(motion.num_frames) * motion.frame_time_s
    return np.flatnonzero((t >= t0) & (t < t1))


def test_shape_and_duration(motion):
    assert motion.family == "egograph"
    assert motion.joint_names == sk.JOINTS and motion.parents == sk.PARENTS
    assert motion.num_frames == 300 and motion.fps == pytest.approx(30.0)
    assert motion.duration_s == pytest.approx(10.0)
    assert motion.p_world_joint.shape == (300, 24, 3)
    assert motion.R_world_joint.shape == (300, 24, 3, 3)
    np.testing.assert_allclose(motion.offsets, BodyModel.template(1.75).offsets)
    np.testing.assert_array_equal(motion.end_offsets, np.zeros((24, 3)))
    m = procedural_motion(duration_s=12.0, fps=50.0, height=1.6)
    assert m.num_frames == 600 and m.duration_s == pytest.approx(12.0)
    np.testing.assert_allclose(m.offsets, BodyModel.template(1.6).offsets)


def test_rotations_orthonormal(motion):
    R = motion.R_world_joint
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)


def test_consistent_with_forward_kinematics(motion):
    """Bones keep their rest offsets in the parent's segment frame."""
    p, R = motion.p_world_joint, motion.R_world_joint
    for j in range(1, sk.NUM_JOINTS):
        par = sk.PARENTS[j]
        local = np.einsum("tji,tj->ti", R[:, par], p[:, j] - p[:, par])
        np.testing.assert_allclose(local, np.broadcast_to(motion.offsets[j], local.shape), atol=1e-9)


@pytest.mark.parametrize("seed", [None, 0, 1, 7])
def test_continuous(seed):
    m = procedural_motion(seed=seed)
    p = m.p_world_joint
    speed = np.linalg.norm(np.diff(p, axis=0), axis=-1) * m.fps
    assert speed.max() < 5.0
    accel = np.linalg.norm(np.diff(p, 2, axis=0), axis=-1) * m.fps**2
    assert accel.max() < 60.0  # [m/s^2], no jumps
    # jitter: the third difference is small against the motion itself
    jerk = np.linalg.norm(np.diff(p, 3, axis=0), axis=-1)
    assert np.median(jerk) < 3e-3 and jerk.max() < 0.05
    R = m.R_world_joint
    step = np.arccos(np.clip((np.einsum("tjab,tjab->tj", R[1:], R[:-1]) - 1) / 2, -1, 1))
    assert step.max() < np.radians(25)  # per frame at 30 fps


def test_deterministic_and_seeded():
    a, b = procedural_motion(), procedural_motion()
    np.testing.assert_array_equal(a.p_world_joint, b.p_world_joint)
    s1, s1b, s2 = procedural_motion(seed=1), procedural_motion(seed=1), procedural_motion(seed=2)
    np.testing.assert_array_equal(s1.p_world_joint, s1b.p_world_joint)
    d = np.abs(s1.p_world_joint - s2.p_world_joint).max()
    assert 0.01 < d  # varies
    assert np.abs(s1.p_world_joint[:, :, 2] - a.p_world_joint[:, :, 2]).max() < 0.5  # a little


def test_feet_on_floor(motion):
    z = sole_points(motion)[..., 2]  # (T, 2, 2)
    assert z.min() > -ON_FLOOR_M
    lowest = z.min(axis=(1, 2))
    assert np.all(lowest < ON_FLOOR_M)  # always standing on something
    on_floor = z.min(axis=2) < ON_FLOOR_M  # (T, 2) per foot
    assert on_floor.all(axis=1).mean() > 0.3  # both feet down: standing, double support
    assert on_floor[:, 0].mean() < 0.9 and on_floor[:, 1].mean() < 0.95  # and steps


def test_stance_foot_does_not_slide(motion, sched):
    k = frames(motion, 0.0, sched.stop)
    soles = sole_points(motion).reshape(motion.num_frames, 4, 3)
    lowest = soles[..., 2].argmin(axis=1)
    d = soles[k[1:]] - soles[k[:-1]]
    slide = np.linalg.norm(d[np.arange(len(k) - 1), lowest[k[:-1]], :2], axis=-1) * motion.fps
    assert slide.mean() < 0.15
    # the whole foot lower than the other: its ankle moves slowly on average
    foot_z = sole_points(motion)[..., 2].min(axis=2)
    lower = foot_z[k].argmin(axis=1)
    ankles = motion.p_world_joint[:, [J["l_ankle"], J["r_ankle"]], :2]
    v = np.linalg.norm(np.diff(ankles[k], axis=0), axis=-1)[np.arange(len(k) - 1), lower[:-1]] * motion.fps
    assert v.mean() < 0.3


def test_walks_forward_and_turns(motion, sched):
    root = motion.p_world_joint[:, 0]
    k = frames(motion, 0.0, sched.curve)
    v = np.diff(root[k, :2], axis=0) * motion.fps
    assert 0.8 < v[:, 0].mean() < 1.6 and np.abs(v[:, 1]).mean() < 0.1  # along +x
    assert 0.02 < np.ptp(root[k, 2]) < 0.07  # vertical bob [m]
    heading = motion.R_world_joint[:, 0, :, 0]
    turned = np.degrees(np.arctan2(heading[-1, 1], heading[-1, 0]))
    assert 70 < turned < 110  # turned left
    still = frames(motion, sched.both_arms, motion.duration_s)
    assert np.ptp(root[still, :2], axis=0).max() < 0.1  # standing parts stay put


def test_gait_opposite_arm_swing(motion, sched):
    k = frames(motion, 0.0, sched.curve)
    R_pelvis = motion.R_world_joint[k, 0]

    def forward(joint):
        return np.einsum("tji,tj->ti", R_pelvis, motion.p_world_joint[k, J[joint]] - motion.p_world_joint[k, 0])[:, 0]

    l_leg, r_arm, l_arm = forward("l_ankle"), forward("r_wrist"), forward("l_wrist")
    assert np.corrcoef(l_leg, r_arm)[0, 1] > 0.7
    assert np.corrcoef(l_leg, l_arm)[0, 1] < -0.7
    R_thigh_shank = np.swapaxes(motion.R_world_joint[k, J["l_hip"]], -1, -2) @ motion.R_world_joint[k, J["l_knee"]]
    flex = np.degrees(np.arctan2(R_thigh_shank[:, 0, 2], R_thigh_shank[:, 2, 2]))  # about +y
    assert flex.min() > -1 and 45 < flex.max() < 75  # knee flexion in swing, never hyperextended
    head = motion.R_world_joint[:, J["head"]]
    assert np.abs(head[:, 2, 1]).max() < 0.05  # level (no roll)
    assert np.all(head[k, 2, 0] < 0)  # looking slightly down while walking


def test_arms_above_head(motion, sched):
    p = motion.p_world_joint
    both = frames(motion, sched.both_arms, sched.one_arm)
    above = np.minimum(p[both, J["l_wrist"], 2], p[both, J["r_wrist"], 2]) - p[both, J["head"], 2]
    assert above.max() > 0.2
    one = frames(motion, sched.one_arm, sched.knee_raise)
    assert (p[one, J["r_wrist"], 2] - p[one, J["head"], 2]).max() > 0.15
    assert (p[one, J["l_wrist"], 2] - p[one, J["head"], 2]).max() < -0.4
    start = frames(motion, 0, sched.both_arms)
    assert np.all(p[start, [J["l_wrist"]], 2] < p[start, J["head"], 2])


def test_knee_raise(motion, sched):
    p = motion.p_world_joint
    k = frames(motion, sched.knee_raise, motion.duration_s)
    assert (p[k, J["l_knee"], 2] - p[k, J["r_knee"], 2]).max() > 0.25
    soles = sole_points(motion)
    up = k[np.argmax(p[k, J["l_knee"], 2])]
    assert soles[up, 0, :, 2].min() > 0.2 and soles[up, 1, :, 2].max() < ON_FLOOR_M  # on the right foot
    assert np.ptp(soles[k, 1, :, :2], axis=0).max() < 0.01  # which stays put


def test_rejects_bad_arguments():
    with pytest.raises(ValueError, match="duration_s"):
        procedural_motion(duration_s=MIN_DURATION_S - 1)
    with pytest.raises(ValueError, match="fps"):
        procedural_motion(fps=0)
    with pytest.raises(ValueError, match="height"):
        procedural_motion(height=3.0)


@pytest.mark.parametrize("duration_s", [1e12, MAX_DURATION_S + 1])
def test_a_duration_beyond_the_maximum_is_refused_before_any_work(duration_s):
    """1e12 s would otherwise end in a MemoryError."""
    with pytest.raises(ValueError, match="duration_s must be at most 3600 s"):
        procedural_motion(duration_s=duration_s)


@pytest.mark.parametrize("duration_s", [float("nan"), float("inf"), float("-inf")])
def test_a_non_finite_duration_is_refused(duration_s):
    with pytest.raises(ValueError, match="duration_s must be a finite number of seconds"):
        procedural_motion(duration_s=duration_s)
    with pytest.raises(ValueError, match="fps must be positive and finite"):
        procedural_motion(fps=duration_s)


@pytest.mark.parametrize(
    "spec, message",
    [
        ("procedural:1e12", r"'procedural:1e12': duration_s must be at most 3600 s"),
        ("procedural:nan", r"'procedural:nan': duration_s must be a finite number"),
        ("procedural:inf", r"'procedural:inf': duration_s must be a finite number"),
        ("procedural:abc", r"'procedural:abc': expected 'procedural:<seconds>', got 'abc'"),
        ("procedural:", r"'procedural:': expected 'procedural:<seconds>', got ''"),
    ],
)
def test_a_bad_procedural_spec_is_refused_clearly(spec, message):
    from egograph.sim.simulate import load_motion

    with pytest.raises(ValueError, match=message):
        load_motion(spec)
