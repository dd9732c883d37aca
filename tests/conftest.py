"""Shared test fixtures: locating ../shared/data beside the repository, and a real recording's linearisation."""

from __future__ import annotations

import os

# One BLAS thread: the solvers run many small batched products, which
# OpenBLAS's threads slow down 20x as soon as another process holds a core.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from pathlib import Path  # noqa: E402

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
MOCAP_DIR = SHARED / "data" / "mocap" / "bandai-namco"
GAITTOOLBOX_DIR = SHARED / "data" / "imu" / "gaittoolbox-s02-walk"
XSENS_BVH = GAITTOOLBOX_DIR / "xsens" / "S02-Trial-Walk-1.bvh"
PROFILE = SHARED / "bench" / "profiles" / "egovip.yaml"


def shared_clips() -> list[Path]:
    """Every shared Bandai-Namco BVH clip (empty when ../shared is absent)."""
    return sorted(MOCAP_DIR.glob("*.bvh")) if MOCAP_DIR.is_dir() else []


def require(path: Path) -> Path:
    """Skip the calling test with a clear reason when ``path`` is missing."""
    if not path.exists():
        pytest.skip(f"shared data not found at {path} (expected ../shared beside the repository)")
    return path


def pytest_addoption(parser) -> None:
    group = parser.getgroup("fuzz", "the fuzz suite (tests/test_fuzz.py)")
    group.addoption("--fuzz-cases", type=int, default=60, help="mutated recordings through the readers (default 60)")
    group.addoption("--fuzz-seed", type=int, default=0, help="the fuzz suite's seed (default 0)")
    group.addoption("--fuzz-long", action="store_true", help="the long run: 600 reader cases, 12 through the estimators")


@pytest.fixture(scope="session")
def real_lins():
    """Every family's linearisation of a real recording (12 frames of a simulated procedural clip) and its layout."""
    import dataclasses

    from egograph.sim.procedural import procedural_motion
    from egograph.sim.profile import load_profile
    from egograph.sim.simulate import simulate
    from egograph.solvers.graph import FactorsConfig, contact_beliefs, linearize_all, problem_template_lengths
    from egograph.solvers.initialise import initialise
    from egograph.solvers.normal_equations import Layout
    from egograph.solvers.problem import build_problem

    rec = simulate(procedural_motion(duration_s=8.0), load_profile(None), seed=3)
    problem = build_problem(dataclasses.replace(rec, truth=None)).window(100, 112)
    config = FactorsConfig()
    state = initialise(problem, config.headset, config.init, config.calibration_prior)
    lins = linearize_all(problem, state, contact_beliefs(problem, state, config), problem_template_lengths(problem, config), config)
    return lins, Layout(problem.num_frames, len(problem.rig.imus))
