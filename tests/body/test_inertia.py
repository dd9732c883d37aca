import numpy as np
import pinocchio as pin
import pytest

from egograph.body import skeleton as sk
from egograph.body.geometry import rest_pose_root_height, segment_axes
from egograph.body.inertia import DE_LEVA_MALE, principal_frames, segment_inertias
from egograph.body.model import BodyModel

SEG = sk.SEGMENT_INDEX


def test_de_leva_table_sums_to_100_percent():
    total = sum(r.mass_percent * (1 if r.axial else 2) for r in DE_LEVA_MALE.values())
    assert total == pytest.approx(100.0, abs=1e-9)


@pytest.mark.parametrize("height, mass", [(1.75, 75.0), (1.55, 48.3), (1.95, 112.7)])
def test_masses_positive_and_sum_to_total(height, mass):
    m, _, _ = segment_inertias(sk.template_offsets(height), mass)
    assert m.shape == (24,)
    assert np.all(m > 0)
    assert m.sum() == pytest.approx(mass, rel=1e-15)


def test_mass_shares_follow_de_leva():
    m, _, _ = segment_inertias(sk.template_offsets(), 100.0)  # kg == % of body mass

    def total(*names):
        return sum(m[SEG[n]] for n in names)

    assert total("pelvis") == pytest.approx(11.17)
    assert total("lower_spine", "mid_spine") == pytest.approx(16.33)
    assert total("upper_chest", "l_clavicle", "r_clavicle") == pytest.approx(15.96)
    assert total("neck", "head") == pytest.approx(6.94)
    assert total("l_hand", "l_fingers") == pytest.approx(0.61)
    assert total("r_foot", "r_toes") == pytest.approx(1.37)
    assert total("l_thigh") == pytest.approx(14.16)
    assert total("r_shank") == pytest.approx(4.33)
    # shared by length
    L = np.linalg.norm(segment_axes(sk.template_offsets()), axis=-1)
    assert m[SEG["lower_spine"]] / m[SEG["mid_spine"]] == pytest.approx(L[SEG["lower_spine"]] / L[SEG["mid_spine"]])
    for l_name, r_name in [("l_thigh", "r_thigh"), ("l_clavicle", "r_clavicle"), ("l_toes", "r_toes")]:
        assert m[SEG[l_name]] == pytest.approx(m[SEG[r_name]])


def test_inertia_tensors_are_physical():
    _, _, inertia = segment_inertias(sk.template_offsets(), 75.0)
    np.testing.assert_allclose(inertia, np.swapaxes(inertia, -1, -2), atol=1e-15)
    ev = np.linalg.eigvalsh(inertia)  # ascending
    assert np.all(ev > 0)
    assert np.all(ev[:, 0] + ev[:, 1] >= ev[:, 2] * (1 - 1e-12))  # triangle inequality


def test_com_lies_on_long_axis():
    offsets = sk.template_offsets(1.68)
    _, com, _ = segment_inertias(offsets, 70.0)
    axes = segment_axes(offsets)
    along = np.sum(com * axes, axis=-1) / np.sum(axes * axes, axis=-1)
    np.testing.assert_allclose(np.cross(com, axes), 0.0, atol=1e-12)
    assert np.all((along > 0) & (along < 1))
    assert along[SEG["l_thigh"]] == pytest.approx(0.4095)
    assert along[SEG["pelvis"]] == pytest.approx(1 - 0.6115)  # de Leva measures the trunk from the top


def test_principal_radii_match_de_leva_for_a_limb():
    offsets = sk.template_offsets()
    m, _, inertia = segment_inertias(offsets, 75.0)
    s = SEG["l_thigh"]
    L = np.linalg.norm(offsets[sk.PRIMARY_CHILD[s]])
    R = principal_frames(segment_axes(offsets)[s])
    I_principal = R.T @ inertia[s] @ R
    r = np.array(DE_LEVA_MALE["thigh"].radii_percent) / 100 * L
    np.testing.assert_allclose(I_principal, np.diag(m[s] * r**2), atol=1e-12)
    np.testing.assert_allclose(R[:, 2], [0, 0, -1], atol=1e-12)  # long axis down the thigh


def test_principal_frames_are_rotations_even_along_y():
    axes = np.array([[0, 0, 1.0], [0, 0, -0.4], [0.1, 0.9, 0.05], [1.0, 0, -0.3], [0, -1.0, 0]])
    R = principal_frames(axes)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0)
    np.testing.assert_allclose(R[..., 2], axes / np.linalg.norm(axes, axis=-1, keepdims=True), atol=1e-12)


def test_inertia_scales_with_mass_and_length_squared():
    m1, c1, I1 = segment_inertias(sk.template_offsets(1.75), 75.0)
    m2, c2, I2 = segment_inertias(sk.template_offsets(1.75 * 1.1), 75.0 * 1.2)
    np.testing.assert_allclose(m2, 1.2 * m1)
    np.testing.assert_allclose(c2, 1.1 * c1, atol=1e-15)
    np.testing.assert_allclose(I2, 1.2 * 1.1**2 * I1, atol=1e-15)


def _rest_com_height_ratio(body: BodyModel) -> float:
    m, com, _ = segment_inertias(body.offsets, body.total_mass)
    p = body.rest_joint_positions() + com
    return float((m @ p[:, 2] / m.sum() + sk.TEMPLATE_PELVIS_HEIGHT) / body.height)


def test_whole_body_com_height_is_plausible():
    body = BodyModel.template()
    assert rest_pose_root_height(body) == pytest.approx(sk.TEMPLATE_PELVIS_HEIGHT)
    assert 0.54 < _rest_com_height_ratio(body) < 0.59


def test_pinocchio_model_mass_and_com():
    body = BodyModel.template()
    model = body.pin_model
    data = model.createData()
    assert pin.computeTotalMass(model) == pytest.approx(body.total_mass, rel=1e-12)
    q = pin.neutral(model)
    q[2] = sk.TEMPLATE_PELVIS_HEIGHT
    com = pin.centerOfMass(model, data, q)
    assert 0.54 < com[2] / body.height < 0.59
    assert abs(com[0]) < 0.03 and abs(com[1]) < 1e-12
    assert com[2] / body.height == pytest.approx(_rest_com_height_ratio(body), abs=1e-12)
