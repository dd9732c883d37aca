"""One parametrised Jacobian test over every factor family (the Pink
``test_jacobians.py`` pattern): each family's analytic Jacobians, through its
GTSAM CustomFactor, against central differences on the GTSAM manifolds."""

import importlib
import pkgutil
from pathlib import Path

import numpy as np
import pytest

import egograph.factors
from jacobian_check import assert_factor_jacobians

FAMILY_TESTS = ("bone_lengths", "contacts", "headset", "imu_acceleration", "imu_orientation", "joint_limits", "keypoints", "posture", "smoothness")


def _cases():
    out = []
    for name in FAMILY_TESTS:
        module = importlib.import_module(f"test_{name}")
        for case_name, factor, values in module.jacobian_cases(np.random.default_rng(7)):
            out.append(pytest.param(factor, values, id=f"{name}:{case_name}"))
    return out


def test_every_family_has_jacobian_cases():
    families = {m.name for m in pkgutil.iter_modules([str(Path(egograph.factors.__file__).parent)]) if m.name != "core"}
    assert families == set(FAMILY_TESTS)


@pytest.mark.parametrize("factor, values", _cases())
def test_family_jacobians(factor, values):
    assert_factor_jacobians(factor, values)
