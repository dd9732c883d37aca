"""Contact inference (:mod:`egograph.solvers.contact_inference`): soft
weights from sole heights and speeds, a foot IMU's stillness, and the
weights of an estimate."""

import numpy as np
import pytest

from egograph.body import geometry
from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.factors.contacts import ContactConfig, foot_contact_weights
from egograph.factors.core import BodyBatch
from egograph.recording import Scene
from egograph.solvers.contact_inference import foot_of_imu_segment, foot_stillness, infer_contacts, infer_contacts_from_batch

DT = 1.0 / 30.0
FLOOR = Scene()


def _rest(body, n=1, dz=0.0, dx=0.0):
    """n rest-pose configurations standing on z = 0, shifted by dz up and dx forward [m]."""
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 0, 3] = dx
    T[:, 2, 3] = geometry.rest_pose_root_height(body) + dz
    return T, np.tile(np.eye(3), (n, sk.NUM_BONES, 1, 1))


def test_infer_contacts():
    cfg = ContactConfig()
    zero = np.zeros((3, 2, 4))
    heights = zero.copy()
    heights[1, 0] = 0.10  # frame 1: left foot 10 cm up
    heights[2, 0, 0] = 0.10  # frame 2: left heel up (rolling onto the toes)
    speeds = zero.copy()
    speeds[2, 1] = 1.0  # frame 2: right foot sliding at 1 m/s
    w = infer_contacts(heights, speeds, cfg)
    assert w.shape == (3, 2, 4) and np.all((w >= 0) & (w <= 1))
    assert np.all(w[0] > 0.98) and np.all(w[1, 1] > 0.98)
    assert np.all(w[1, 0] < 1e-3) and np.all(w[2, 1] < 1e-3)
    assert w[2, 0, 0] < 1e-3 and np.all(w[2, 0, 1:] > 0.98)  # only the heel is off the floor
    np.testing.assert_allclose(foot_contact_weights(w)[2], [w[2, 0, 1:].max(), w[2, 1].max()])


def test_a_foot_imus_stillness_takes_the_place_of_the_estimates_speed():
    cfg = ContactConfig(still_acceleration_mps2=3.0, still_acceleration_width_mps2=0.5)
    accel = np.array([[0.3, np.nan], [8.0, 3.0]])  # [m/s^2]; NaN: no IMU measured that foot
    still = foot_stillness(accel, cfg)
    assert still[0, 0] > 0.99 and still[0, 1] == 1.0 and still[1, 0] < 1e-4
    assert still[1, 1] == pytest.approx(0.5)
    heights = np.zeros((2, 2, 4))
    speeds = np.zeros((2, 2, 4))
    speeds[0] = 1.0  # frame 0: both feet sliding in the estimate
    w = infer_contacts(heights, speeds, cfg, accel)
    estimate_only = infer_contacts(heights, speeds, cfg)
    assert np.all(w[0, 0] > 0.98) and np.all(w[1, 0] < 1e-3)  # the IMU decides where it measured
    np.testing.assert_allclose(w[0, 1], estimate_only[0, 1])  # no IMU: the estimate's speed
    np.testing.assert_allclose(w[1, 1], 0.5, atol=0.01)
    heights[:] = 0.10  # a still foot in the air is not in contact
    assert np.all(infer_contacts(heights, speeds, cfg, accel) < 1e-3)
    # off by default (offline): the accelerations change nothing
    np.testing.assert_array_equal(infer_contacts(heights, speeds, ContactConfig(), accel), infer_contacts(heights, speeds, ContactConfig()))
    assert [foot_of_imu_segment(s) for s in ("l_shank", "r_foot", "l_thigh", "r_forearm")] == [0, 1, None, None]
    with pytest.raises(ValueError, match="still_acceleration"):
        ContactConfig(still_acceleration_mps2=0.0)


def test_infer_contacts_from_the_estimate():
    body = BodyModel.template()
    cfg = ContactConfig()
    stamps = (np.arange(3) * DT * 1e9).astype(np.int64)
    for dz, speed, expect in ((0.0, 0.0, 1.0), (0.10, 0.0, 0.0), (0.0, 1.0, 0.0)):
        T, R = _rest(body, 3, dz=dz)
        T[:, 0, 3] = speed * np.arange(3) * DT
        w = infer_contacts_from_batch(BodyBatch(body, T, R), stamps, FLOOR, cfg)
        np.testing.assert_allclose(w, expect, atol=0.02)
    # rising straight up is not sliding: only the height decides
    T, R = _rest(body, 3)
    T[:, 2, 3] += 0.1 * np.arange(3) * DT  # 0.1 m/s up, still within the height threshold
    w = infer_contacts_from_batch(BodyBatch(body, T, R), stamps, FLOOR, cfg)
    assert np.all(w[:2] > 0.9)
