"""Fixtures of the viewer tests: one short simulated recording (procedural,
8 s, 240 frames), the truth as an estimate on the template body, and the
.rrd the viewer writes of it; every family on, the learned prior's too
(:data:`FACTORS`)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.io.retarget import fit_configuration
from egograph.recording import Estimate
from egograph.sim.profile import load_profile
from egograph.sim.simulate import load_motion, simulate
from egograph.prior.predict import with_learned_prior
from egograph.solvers.graph import FactorsConfig
from egograph.solvers.problem import build_problem

FACTORS = FactorsConfig().with_learned_prior()


def truth_estimate(rec) -> Estimate:
    """The truth as an estimate: the template body with the true bone lengths
    fitted to the true keypoints and segment rotations, the true calibration."""
    t = rec.truth
    body = BodyModel.template().with_bone_lengths(t.bone_lengths)
    fit = fit_configuration(
        body, t.keypoints, joints=sk.KEYPOINT_JOINTS, R_target=lie.quat_to_matrix(t.q_world_segment), rotation_weight_m=0.1
    )
    n = len(t.stamps_ns)
    return Estimate(
        "truth",
        t.stamps_ns,
        BodyModel.to_q(fit.T_world_pelvis, fit.R_local),
        body.forward_kinematics(fit.T_world_pelvis, fit.R_local).keypoints(),
        t.bone_lengths.copy(),
        imu_mountings=dict(t.imu_mountings),
        imu_heading_offsets={k: np.full(n, v[0]) for k, v in t.imu_heading_offsets.items()},
    )


@pytest.fixture(scope="session")
def recording():
    return simulate(load_motion("procedural:8"), load_profile(None), seed=0)


@pytest.fixture(scope="session")
def problem(recording):
    return with_learned_prior(build_problem(dataclasses.replace(recording, truth=None, estimate=None)), FACTORS.learned_prior)


@pytest.fixture(scope="session")
def estimate(recording):
    return truth_estimate(recording)


@pytest.fixture(scope="session")
def rrd(recording, estimate, tmp_path_factory):
    from egograph.viz import ViewerConfig, write_rrd

    path = tmp_path_factory.mktemp("viz") / "truth.rrd"
    write_rrd(path, recording, estimate, ViewerConfig(factors=FACTORS))
    return path


@pytest.fixture(scope="session")
def entities(rrd):
    from viz.rrd_reader import read_rrd

    return read_rrd(rrd)
