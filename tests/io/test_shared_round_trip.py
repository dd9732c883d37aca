"""Every shared mocap clip (and the Xsens BVH) through retargeting, MCAP and back (< 1 mm)."""

import numpy as np
import pytest

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.io.bvh import read_bvh
from egograph.io.mcap import read_recording, write_recording
from egograph.io.retarget import retarget
from egograph.recording import Estimate, Recording, Truth
from egograph.sim.profile import load_profile, rig_from_profile

from conftest import XSENS_BVH, shared_clips


def _clips():
    return shared_clips() + ([XSENS_BVH] if XSENS_BVH.exists() else [])


@pytest.mark.parametrize("path", _clips(), ids=lambda p: p.stem)
def test_retargeted_clip_round_trips_through_mcap(path, tmp_path):
    rt = retarget(read_bvh(path))
    q = BodyModel.to_q(rt.T_world_pelvis, rt.R_local)
    rec = Recording(
        rig=rig_from_profile(load_profile(None)),
        headset=None,
        keypoints={},
        imus={},
        truth=Truth(
            stamps_ns=rt.stamps_ns,
            keypoints=rt.keypoints,
            segment_names=sk.SEGMENTS,
            q_world_segment=lie.matrix_to_quat(rt.R_world_seg),
            bone_lengths=rt.body.bone_lengths,
        ),
        estimate=Estimate("retarget", rt.stamps_ns, q, rt.keypoints, rt.body.bone_lengths),
    )
    out = tmp_path / "clip.mcap"
    write_recording(out, rec)
    back = read_recording(out)
    assert np.max(np.linalg.norm(back.truth.keypoints - rt.keypoints, axis=-1)) < 1e-3
    # the configuration read back, on the skeleton-exact body, gives the keypoints
    kin = rt.body.forward_kinematics(*BodyModel.from_q(back.estimate.q))
    assert np.max(np.linalg.norm(kin.keypoints() - rt.keypoints, axis=-1)) < 1e-3
    R_back = lie.quat_to_matrix(back.truth.q_world_segment)
    assert np.max(lie.rotation_angle(np.swapaxes(R_back, -1, -2) @ rt.R_world_seg)) < 1e-6
    np.testing.assert_allclose(back.estimate.bone_lengths, rt.body.bone_lengths)
