import gtsam
import numpy as np
import pytest

from egograph import keys
from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.factors.bone_lengths import (
    SYMMETRY_BONES,
    BoneLengthConfig,
    linearize_bone_length_prior,
    linearize_bone_symmetry,
    make_bone_length_prior_factor,
    make_bone_symmetry_factor,
)

from jacobian_check import assert_factor_jacobians, random_values


def jacobian_cases(rng):
    template = BodyModel.template(1.68).bone_lengths
    values = random_values(rng, [], BodyModel.template())  # lengths within 5 % of the template
    cfg = BoneLengthConfig()
    return [
        ("bone_length_prior", make_bone_length_prior_factor(template, cfg), values),
        ("bone_symmetry", make_bone_symmetry_factor(cfg), values),
    ]


def test_bone_length_jacobians():
    for _, factor, values in jacobian_cases(np.random.default_rng(0)):
        assert list(factor.keys()) == [keys.lengths()]
        assert_factor_jacobians(factor, values)


def test_symmetry_pairs():
    assert len(SYMMETRY_BONES) == 9
    for left, right in SYMMETRY_BONES:
        assert sk.BONE_NAMES[left].replace("l_", "").replace("r_", "") == sk.BONE_NAMES[right].replace("l_", "").replace("r_", "")


def test_template_is_at_the_prior_and_symmetric():
    cfg = BoneLengthConfig()
    for height in (1.55, 1.75, 1.95):
        L = BodyModel.template(height).bone_lengths
        np.testing.assert_allclose(linearize_bone_length_prior(L, L, cfg).residual, 0, atol=1e-15)
        lin = linearize_bone_symmetry(L, cfg)
        assert lin.residual.shape == (1, 9) and lin.frames.shape == (1, 0)
        np.testing.assert_allclose(lin.residual, 0, atol=1e-12)


def test_prior_sigmas_and_asymmetry():
    cfg = BoneLengthConfig()
    template = BodyModel.template().bone_lengths
    sigma = 0.10 * template + 0.01
    lin = linearize_bone_length_prior(template + sigma, template, cfg)
    np.testing.assert_allclose(lin.residual, 1.0, atol=1e-12)
    np.testing.assert_allclose(lin.jacobians["lengths"][0], np.diag(1.0 / sigma))
    L = template.copy()
    l_knee, r_knee = sk.JOINT_INDEX["l_knee"] - 1, sk.JOINT_INDEX["r_knee"] - 1
    L[l_knee] += 0.01  # left thigh 1 cm longer: 2 sigma
    lin = linearize_bone_symmetry(L, cfg)
    row = int(np.nonzero(SYMMETRY_BONES[:, 0] == l_knee)[0][0])
    assert lin.residual[0, row] == pytest.approx(2.0)
    assert np.count_nonzero(np.abs(lin.residual) > 1e-12) == 1
    assert lin.jacobians["lengths"][0, row, l_knee] == pytest.approx(200.0)
    assert lin.jacobians["lengths"][0, row, r_knee] == pytest.approx(-200.0)


def test_factor_error_matches_linearization():
    rng = np.random.default_rng(2)
    template = BodyModel.template().bone_lengths
    L = template * rng.uniform(0.9, 1.1, sk.NUM_BONES)
    values = gtsam.Values()
    values.insert(keys.lengths(), L)
    cfg = BoneLengthConfig()
    np.testing.assert_allclose(make_bone_length_prior_factor(template, cfg).whitenedError(values),
                               linearize_bone_length_prior(L, template, cfg).residual[0])
    np.testing.assert_allclose(make_bone_symmetry_factor(cfg).whitenedError(values),
                               linearize_bone_symmetry(L, cfg).residual[0])


def test_rejects_bad_input():
    with pytest.raises(ValueError):
        linearize_bone_symmetry(np.ones(22), BoneLengthConfig())
    with pytest.raises(ValueError):
        BoneLengthConfig(sigma_symmetry_m=0.0)
