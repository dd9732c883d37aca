"""The step-up motion (egograph/sim/step_up.py): the feet stand on the floor
and on the box and never in it, a planted foot does not move, and the
simulator puts the box in the recording's scene and its contacts in the truth."""

import numpy as np
import pytest

from egograph.body.model import BodyModel
from egograph.factors.contacts import sole_points_local
from egograph.recording import Scene
from egograph.sim.profile import load_profile
from egograph.sim.simulate import foot_contacts, load_motion, simulate
from egograph.sim.step_up import STEP_UP_BOX, step_up_motion

TOP = float(STEP_UP_BOX.center[2] + STEP_UP_BOX.half_extents[2])


@pytest.fixture(scope="module")
def motion():
    return step_up_motion()


def soles(motion) -> np.ndarray:
    """(T, 2, 4, 3) the body's sole points [m]."""
    segs, p = sole_points_local(BodyModel(motion.offsets))
    P, R = motion.p_world_joint, motion.R_world_joint
    return (P[:, segs] + np.einsum("tsij,sj->tsi", R[:, segs], p)).reshape(-1, 2, 4, 3)


def frame(motion, t_s: float) -> int:
    return int(round(t_s / motion.frame_time_s))


def test_the_feet_stand_on_the_floor_then_the_box_then_the_floor(motion):
    assert motion.boxes == (STEP_UP_BOX,) and motion.num_frames == 270
    p = soles(motion)
    for t_s, surface in ((0.5, 0.0), (4.3, TOP), (8.5, 0.0)):
        np.testing.assert_allclose(p[frame(motion, t_s), ..., 2], surface, atol=1e-6)
    assert Scene(boxes=motion.boxes).sole_support_heights(p).min() > -1e-6
    # no sole point and no joint more than a millimetre inside the box
    c, e = STEP_UP_BOX.center, STEP_UP_BOX.half_extents - 1e-3
    for q in (p.reshape(-1, 3), motion.p_world_joint.reshape(-1, 3)):
        assert not np.any(np.all(np.abs(q - c) < e, axis=-1))


def test_a_planted_foot_does_not_move(motion):
    p = soles(motion)
    h = Scene(boxes=motion.boxes).sole_support_heights(p).max(axis=-1)  # (T, 2): a foot's highest point
    planted = (h[1:] < 1e-6) & (h[:-1] < 1e-6)
    assert planted.mean() > 0.6
    step = np.linalg.norm(np.diff(p, axis=0), axis=-1).max(axis=-1)  # (T-1, 2)
    assert np.max(step[planted]) < 1e-6


def test_the_recording_has_the_box_and_contacts_on_it(motion):
    rec = simulate(load_motion("step-up"), load_profile(None), seed=0)
    assert rec.scene.boxes == (STEP_UP_BOX,)
    on_box = frame(motion, 4.3)
    assert rec.truth.contacts[on_box].all()
    assert not foot_contacts(motion, Scene())[on_box].any()  # without the box the feet hover 0.2 m up
    with pytest.raises(ValueError, match="units and up"):
        load_motion("step-up", units="cm")
