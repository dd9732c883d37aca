"""BVH reading (channel orders, units, axes), writing and round trips."""

import numpy as np
import pytest

from egograph import lie
from egograph.io.bvh import BvhError, read_bvh, write_bvh
from egograph.io.retarget import motion_from_body, retarget

from conftest import XSENS_BVH, require, shared_clips

TWO_BONE = """HIERARCHY
ROOT Hips
{{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition {root_rot}
  JOINT UpperLeg_L
  {{
    OFFSET 10 -5 0
    CHANNELS 3 {rot}
    JOINT LowerLeg_L
    {{
      OFFSET 0 -40 0
      CHANNELS 3 {rot}
      End Site
      {{
        OFFSET 0 -40 0
      }}
    }}
  }}
}}
MOTION
Frames: 2
Frame Time: 0.0333333
{rows}
"""


def make_bvh(tmp_path, root_rot="Zrotation Xrotation Yrotation", rot="Zrotation Xrotation Yrotation", rows=None, name="x.bvh"):
    rows = rows or "0 100 0 0 0 0 0 0 0 0 0 0\n1 100 2 90 0 0 0 30 0 0 0 0"
    path = tmp_path / name
    path.write_text(TWO_BONE.format(root_rot=root_rot, rot=rot, rows=rows))
    return path


def test_reads_hierarchy_units_and_axes(tmp_path):
    m = read_bvh(make_bvh(tmp_path), family="egograph", floor=False)
    assert m.joint_names == ("Hips", "UpperLeg_L", "LowerLeg_L")
    assert m.parents == (-1, 0, 1)
    assert m.num_frames == 2 and abs(m.frame_time_s - 0.0333333) < 1e-12
    # extent 80 (< 300, > 3) -> centimetres; BVH y up -> world z up, BVH z -> world x
    np.testing.assert_allclose(m.p_world_joint[0, 0], [0, 0, 1.0])
    np.testing.assert_allclose(m.p_world_joint[0, 1], [0, 0.10, 0.95])
    np.testing.assert_allclose(m.p_world_joint[0, 2], [0, 0.10, 0.55])
    np.testing.assert_allclose(m.end_offsets[2], [0, -0.40, 0])


def test_channel_order_is_respected(tmp_path):
    # the same values in a different channel order give a different rotation
    zxy = read_bvh(make_bvh(tmp_path, rows="0 0 0 30 40 50 0 0 0 0 0 0\n0 0 0 30 40 50 0 0 0 0 0 0"), family="egograph", floor=False, units="cm")
    yxz = read_bvh(make_bvh(tmp_path, root_rot="Yrotation Xrotation Zrotation", rows="0 0 0 30 40 50 0 0 0 0 0 0\n0 0 0 30 40 50 0 0 0 0 0 0", name="y.bvh"), family="egograph", floor=False, units="cm")
    a, b, c = np.deg2rad([30, 40, 50])
    A = np.array([[0.0, 0, 1], [1, 0, 0], [0, 1, 0]])
    np.testing.assert_allclose(zxy.R_world_joint[0, 0], A @ lie.rot_z(a) @ lie.rot_x(b) @ lie.rot_y(c), atol=1e-12)
    np.testing.assert_allclose(yxz.R_world_joint[0, 0], A @ lie.rot_y(a) @ lie.rot_x(b) @ lie.rot_z(c), atol=1e-12)


def test_explicit_units_and_floor(tmp_path):
    m = read_bvh(make_bvh(tmp_path), family="egograph", units="mm", floor=True)
    # floor: lowest foot point (here all joints + end sites) of the first second at z = 0
    ends = m.p_world_joint[:, 2] + np.einsum("tij,j->ti", m.R_world_joint[:, 2], m.end_offsets[2])
    assert min(m.p_world_joint[..., 2].min(), ends[:, 2].min()) == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(np.linalg.norm(m.p_world_joint[0, 2] - m.p_world_joint[0, 1]), 0.040)


@pytest.mark.parametrize(
    "text, match",
    [
        ("", "expected 'HIERARCHY'|end of file"),
        ("HIERARCHY\nROOT Hips\n{\n OFFSET 0 0\n", "expected a number|end of file"),
        ("HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 1 Wrotation\n}\n", "unknown channel"),
    ],
)
def test_malformed_hierarchy(tmp_path, text, match):
    path = tmp_path / "bad.bvh"
    path.write_text(text)
    with pytest.raises(BvhError, match=match):
        read_bvh(path, family="egograph")


def test_truncated_and_corrupt_motion(tmp_path):
    good = make_bvh(tmp_path).read_text()
    cut = tmp_path / "cut.bvh"
    cut.write_text(good[: good.rindex(" 0 0 0 0")])
    with pytest.raises(BvhError, match="truncated"):
        read_bvh(cut, family="egograph")
    bad = tmp_path / "nan.bvh"
    bad.write_text(good.replace("90 0 0", "nan 0 0"))
    with pytest.raises(BvhError, match="not finite"):
        read_bvh(bad, family="egograph")
    words = tmp_path / "words.bvh"
    words.write_text(good.replace("90 0 0", "ninety 0 0"))
    with pytest.raises(BvhError, match="non-numeric"):
        read_bvh(words, family="egograph")
    binary = tmp_path / "binary.bvh"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(BvhError, match="not a text BVH"):
        read_bvh(binary, family="egograph")


def test_unknown_skeleton_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="matches no known family"):
        read_bvh(make_bvh(tmp_path))


def test_write_read_round_trip_is_exact(tmp_path):
    m = read_bvh(make_bvh(tmp_path), family="egograph", floor=False)
    out = tmp_path / "out.bvh"
    write_bvh(out, m)
    back = read_bvh(out, family="egograph", floor=False, units="cm")
    np.testing.assert_allclose(back.p_world_joint, m.p_world_joint, atol=1e-7)
    np.testing.assert_allclose(back.R_world_joint, m.R_world_joint, atol=1e-7)
    assert not list(tmp_path.glob(".out.bvh.*"))  # no temp file left behind


def test_writer_handles_gimbal_lock(tmp_path):
    m = read_bvh(make_bvh(tmp_path, rows="0 100 0 0 90 0 0 90 0 0 0 0\n0 100 0 0 -90 0 0 0 0 0 0 0"), family="egograph", floor=False)
    out = tmp_path / "g.bvh"
    write_bvh(out, m)
    back = read_bvh(out, family="egograph", floor=False, units="cm")
    np.testing.assert_allclose(back.R_world_joint, m.R_world_joint, atol=1e-7)


def _assert_retarget_round_trip(path, tmp_path):
    motion = read_bvh(path)
    rt = retarget(motion)
    kin = rt.body.forward_kinematics(rt.T_world_pelvis, rt.R_local)
    # the skeleton-exact body reproduces the mocap joints (< 1 mm)
    assert np.max(np.linalg.norm(kin.p_world_joint - rt.p_world_joint, axis=-1)) < 1e-3
    # mapped joints are the mocap's own joints
    hips = motion.index({"bandai": "Hips", "xsens": "Hips"}[motion.family])
    np.testing.assert_allclose(rt.p_world_joint[:, 0], motion.p_world_joint[:, hips])
    # BVH round trip of the retargeted body
    out = tmp_path / (path.stem + "_egograph.bvh")
    write_bvh(out, motion_from_body(rt.body, rt.T_world_pelvis, rt.R_local, motion.frame_time_s))
    back = retarget(read_bvh(out, floor=False))
    assert back.family == "egograph"
    assert np.max(np.linalg.norm(back.keypoints - rt.keypoints, axis=-1)) < 1e-3
    np.testing.assert_allclose(back.body.bone_lengths, rt.body.bone_lengths, atol=1e-6)
    return rt


@pytest.mark.parametrize("path", shared_clips(), ids=lambda p: p.stem)
def test_every_shared_clip_loads_retargets_and_round_trips(path, tmp_path):
    rt = _assert_retarget_round_trip(path, tmp_path)
    assert rt.rigidity_m < 1e-3
    # plausible adult: thigh and shank 30-55 cm, floor at the feet
    lengths = dict(zip(("thigh", "shank"), rt.body.bone_lengths[[3, 6]]))
    assert all(0.3 < v < 0.55 for v in lengths.values()), lengths
    assert rt.p_world_joint[: 30, [7, 8, 10, 11], 2].min() > -0.01


def test_xsens_bvh_loads_retargets_and_round_trips(tmp_path):
    rt = _assert_retarget_round_trip(require(XSENS_BVH), tmp_path)
    assert rt.family == "xsens"
    assert rt.num_frames == 2503


def test_shared_clips_present_or_skipped():
    if not shared_clips():
        pytest.skip("../shared/data/mocap not present")
    assert len(shared_clips()) == 21


def test_family_axis_conventions_are_rotations():
    from egograph.io.skeletons import FAMILIES

    for family in FAMILIES.values():
        for segment in family.segment_axes:
            M = family.axes_matrix(segment)
            np.testing.assert_allclose(M @ M.T, np.eye(3))
            assert np.linalg.det(M) == pytest.approx(1.0)


@pytest.mark.parametrize("path", shared_clips(), ids=lambda p: p.stem)
def test_bandai_segment_frames_follow_the_body(path):
    """With the rig's axis convention the limb frames are anatomical in every
    clip: long axis along the bone, y medio-lateral (the twist zero is the same
    for all clips)."""
    from egograph.body import skeleton as sk

    rt = retarget(read_bvh(path))
    P, R = rt.p_world_joint, rt.R_world_seg
    for side in ("l", "r"):
        for seg, child in (("thigh", "knee"), ("shank", "ankle"), ("upper_arm", "elbow"), ("forearm", "wrist")):
            s = sk.SEGMENT_INDEX[f"{side}_{seg}"]
            bone = P[:, sk.JOINT_INDEX[f"{side}_{child}"]] - P[:, s]
            bone /= np.linalg.norm(bone, axis=-1, keepdims=True)
            # the segment's -z is its long axis (rest: limbs hanging down)
            assert np.min(np.sum(-R[:, s, :, 2] * bone, axis=-1)) > 0.99
    # the hips' medio-lateral axis points from the right hip to the left one
    left = P[:, sk.JOINT_INDEX["l_hip"]] - P[:, sk.JOINT_INDEX["r_hip"]]
    assert np.median(np.sum(R[:, 0, :, 1] * left, axis=-1) / np.linalg.norm(left, axis=-1)) > 0.9
