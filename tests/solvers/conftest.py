"""Fixtures of the solver tests."""

from __future__ import annotations

import dataclasses

import pytest

from egograph.solvers.normal_equations import Layout


@pytest.fixture(scope="session")
def real_lins():
    """Every family's linearisation of a real recording (12 frames of a simulated procedural clip) and its layout."""
    from egograph.sim.procedural import procedural_motion
    from egograph.sim.profile import load_profile
    from egograph.sim.simulate import simulate
    from egograph.solvers.batch import BatchConfig, contact_beliefs, linearize_all, problem_template_lengths
    from egograph.solvers.initialise import initialise
    from egograph.solvers.problem import build_problem

    rec = simulate(procedural_motion(duration_s=8.0), load_profile(None), seed=3)
    problem = build_problem(dataclasses.replace(rec, truth=None)).window(100, 112)
    config = BatchConfig(progress=False)
    state = initialise(problem, config.headset, config.init, config.calibration_prior)
    lins = linearize_all(problem, state, contact_beliefs(problem, state, config), problem_template_lengths(problem, config), config)
    return lins, Layout(problem.num_frames, len(problem.rig.imus))
