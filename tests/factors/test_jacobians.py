"""One parametrised Jacobian test over every factor family (the Pink
``test_jacobians.py`` pattern): each family's analytic Jacobians, through its
GTSAM CustomFactor, against central differences on the GTSAM manifolds."""

import importlib
import pkgutil
from pathlib import Path

import numpy as np
import pytest

import egograph.factors
from egograph.solvers.graph import FAMILIES
from jacobian_check import assert_factor_jacobians

FAMILY_TESTS = (
    "bone_lengths", "contacts", "headset", "imu_acceleration", "imu_orientation", "joint_limits", "keypoints", "learned_prior",
    "posture", "smoothness",
)


def _named_cases() -> list[tuple[str, str, object, object]]:
    """(module, case name, factor, values) of every factor module's cases."""
    out = []
    for name in FAMILY_TESTS:
        module = importlib.import_module(f"test_{name}")
        out += [(name, case, factor, values) for case, factor, values in module.jacobian_cases(np.random.default_rng(7))]
    return out


def _cases():
    return [pytest.param(factor, values, id=f"{module}:{case}") for module, case, factor, values in _named_cases()]


def test_every_family_has_jacobian_cases():
    """Every factor module has a test module, and every family of the
    registry a case (named after it)."""
    modules = {m.name for m in pkgutil.iter_modules([str(Path(egograph.factors.__file__).parent)]) if m.name != "core"}
    assert modules == set(FAMILY_TESTS)
    cases = [case for _, case, _, _ in _named_cases()]
    missing = [f.name for f in FAMILIES if not any(case.startswith(f.name) for case in cases)]
    assert not missing, f"families without a Jacobian case: {missing}"


@pytest.mark.parametrize("factor, values", _cases())
def test_family_jacobians(factor, values):
    assert_factor_jacobians(factor, values)
