"""What the sensors cannot tell apart: a forearm turned about its own axis
with its wrist IMU's mounting turned back.

The cameras see the elbow and the wrist, both on the forearm's long axis, and
the IMU (also on the axis) measures ``R_world_forearm R_forearm_imu``: turning
the forearm by ``theta`` about its axis in every frame (the hand turned back
at the wrist) and the mounting by ``-theta`` leaves every measurement's
residual as it was. Only the priors (the forearm's pronation, the mounting's
spread and its twist held at nominal, the elbow's limit) decide that turn,
which is why the smoother holds a wrist IMU's twist at the nominal
placement (``CalibrationPriorConfig.sigma_twist_rad``) and the benchmark
splits the mounting error into swing and twist
(:func:`egograph.eval.metrics.mounting_twist_swing_deg`).
"""

import dataclasses

import numpy as np
import pytest

from egograph import lie
from egograph.body import skeleton as sk
from egograph.factors.core import CalibrationState
from egograph.sim.profile import load_profile
from egograph.sim.simulate import load_motion, simulate
from egograph.solvers.graph import FactorsConfig, body_batch, contact_beliefs, linearize_all, problem_template_lengths
from egograph.solvers.initialise import initialise
from egograph.solvers.state import State
from egograph.solvers.problem import build_problem

MEASUREMENTS = ("headset", "keypoints", "imu_orientation", "imu_acceleration", "contact", "floor_clearance", "smoothness")
PRIORS_THAT_DECIDE = ("posture", "calibration_prior", "mounting_twist")


def _family_costs(problem, state, config):
    template = problem_template_lengths(problem, config)
    lins = linearize_all(problem, state, contact_beliefs(problem, state, config), template, config)
    out: dict[str, float] = {}
    for lin in lins:
        out[lin.family] = out.get(lin.family, 0.0) + float(np.sum(lin.cost))
    return out


def _turn_forearm_and_mounting(problem, state, imu: str, theta: float) -> State:
    """The forearm carrying ``imu`` turned by ``theta`` [rad] about its long
    axis in every frame, its hand turned back, the mounting turned back."""
    placement = next(p for p in problem.rig.imus if p.name == imu)
    elbow = sk.SEGMENT_INDEX[placement.segment]  # the joint that turns the forearm
    wrist = sk.PRIMARY_CHILD[elbow]
    axis = body_batch(state).body.long_axes([elbow])[0]
    turn = lie.so3_exp(theta * axis)
    R_local = state.R_local.copy()
    R_local[:, elbow - 1] = R_local[:, elbow - 1] @ turn
    R_local[:, wrist - 1] = turn.T @ R_local[:, wrist - 1]
    i = [p.name for p in problem.rig.imus].index(imu)
    R_mount = state.calib.R_seg_imu.copy()
    R_mount[i] = turn.T @ R_mount[i]
    return dataclasses.replace(state, R_local=R_local, calib=CalibrationState(R_mount, state.calib.heading.copy()))


@pytest.fixture(scope="module")
def problem_and_state():
    rec = simulate(load_motion("procedural:8"), load_profile(None), seed=0)
    problem = build_problem(dataclasses.replace(rec, truth=None))
    config = FactorsConfig()
    return problem, initialise(problem, config.headset, config.init, config.calibration_prior), config


@pytest.mark.parametrize("imu", ["l_wrist", "r_wrist"])
def test_forearm_twist_and_mounting_twist_are_one_unknown_to_the_sensors(problem_and_state, imu):
    problem, state, config = problem_and_state
    assert config.imu_acceleration is not None  # the accelerometers are among the measurements
    before = _family_costs(problem, state, config)
    turned = _turn_forearm_and_mounting(problem, state, imu, np.radians(20.0))
    after = _family_costs(problem, turned, config)
    assert set(MEASUREMENTS) <= set(before)
    for family in MEASUREMENTS:
        assert after[family] == pytest.approx(before[family], rel=1e-9, abs=1e-9), family
    for family in PRIORS_THAT_DECIDE:
        assert abs(after[family] - before[family]) > 1e-3 * max(before[family], 1.0), family
    # the forearm turned alone (mounting kept): its IMU sees it
    forearm_only = _family_costs(problem, dataclasses.replace(turned, calib=state.calib), config)
    assert forearm_only["imu_orientation"] > 1.05 * before["imu_orientation"]
