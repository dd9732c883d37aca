"""BVH reading (channel orders, units, axes), writing and round trips."""

import numpy as np
import pytest

from egograph import lie
from egograph.io.bvh import AUTO_HEIGHT_RANGE_M, AUTO_UNITS, MAX_DEPTH, MAX_JOINTS, UNIT_SCALE, BvhError, read_bvh, write_bvh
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
    m = read_bvh(make_bvh(tmp_path), family="egograph", floor=False, units="cm")
    assert m.joint_names == ("Hips", "UpperLeg_L", "LowerLeg_L")
    assert m.parents == (-1, 0, 1)
    assert m.num_frames == 2 and abs(m.frame_time_s - 0.0333333) < 1e-12
    # centimetres; BVH y up -> world z up, BVH z -> world x
    np.testing.assert_allclose(m.p_world_joint[0, 0], [0, 0, 1.0])
    np.testing.assert_allclose(m.p_world_joint[0, 1], [0, 0.10, 0.95])
    np.testing.assert_allclose(m.p_world_joint[0, 2], [0, 0.10, 0.55])
    np.testing.assert_allclose(m.end_offsets[2], [0, -0.40, 0])


def test_channel_order_is_respected(tmp_path):
    # the same values in a different channel order give a different rotation (frame 1;
    # frame 0 stands upright for the height check)
    rows = "0 0 0 0 0 0 0 0 0 0 0 0\n0 0 0 30 40 50 0 0 0 0 0 0"
    zxy = read_bvh(make_bvh(tmp_path, rows=rows), family="egograph", floor=False, units="cm")
    yxz = read_bvh(make_bvh(tmp_path, root_rot="Yrotation Xrotation Zrotation", rows=rows, name="y.bvh"), family="egograph", floor=False, units="cm")
    a, b, c = np.deg2rad([30, 40, 50])
    A = np.array([[0.0, 0, 1], [1, 0, 0], [0, 1, 0]])
    np.testing.assert_allclose(zxy.R_world_joint[1, 0], A @ lie.rot_z(a) @ lie.rot_x(b) @ lie.rot_y(c), atol=1e-12)
    np.testing.assert_allclose(yxz.R_world_joint[1, 0], A @ lie.rot_y(a) @ lie.rot_x(b) @ lie.rot_z(c), atol=1e-12)


def test_explicit_units_and_floor(tmp_path):
    # 85 units tall: "auto" takes inches (2.16 m), explicit cm overrides it (0.85 m)
    m = read_bvh(make_bvh(tmp_path), family="egograph", units="cm", floor=True)
    # floor: lowest foot point (here all joints + end sites) of the first second at z = 0
    ends = m.p_world_joint[:, 2] + np.einsum("tij,j->ti", m.R_world_joint[:, 2], m.end_offsets[2])
    assert min(m.p_world_joint[..., 2].min(), ends[:, 2].min()) == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(np.linalg.norm(m.p_world_joint[0, 2] - m.p_world_joint[0, 1]), 0.40)


@pytest.mark.parametrize(
    "text, match",
    [
        ("", "expected 'HIERARCHY'|end of file"),
        ("HIERARCHY\nROOT Hips\n{\n OFFSET 0 0\n", "expected a number|end of file"),
        ("HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 1 Wrotation\n}\n", "unknown channel"),
        ("HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Xposition Yposition\n}\n", "position channels"),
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


def chain_bvh(path, depth, bone=0.5):
    """A chain ``depth`` joints deep hanging straight down, ``bone`` file units a bone."""
    lines = ["HIERARCHY"]
    for d in range(depth):
        lines += [f"{'JOINT' if d else 'ROOT'} J{d}", "{", f"OFFSET 0 {-bone if d else 0} 0",
                  "CHANNELS 3 Zrotation Xrotation Yrotation"]
    lines += ["}"] * depth + ["MOTION", "Frames: 2", "Frame Time: 0.0333333"] + [" ".join(["0"] * 3 * depth)] * 2
    path.write_text("\n".join(lines) + "\n")
    return path


def human_bvh(tmp_path, units, up="y", name="human.bvh"):
    """egograph's template body standing still for 30 frames, written in ``units``."""
    from egograph.body.model import BodyModel

    T = np.tile(np.eye(4), (30, 1, 1))
    T[:, 2, 3] = 1.0
    R = np.tile(np.eye(3), (30, 23, 1, 1))
    path = tmp_path / name
    write_bvh(path, motion_from_body(BodyModel.template(), T, R, 1 / 30, "human"), units=units, up=up)
    return path


def test_hierarchy_depth_is_bounded(tmp_path):
    m = read_bvh(chain_bvh(tmp_path / "deep.bvh", MAX_DEPTH), family="egograph")
    assert len(m.joint_names) == MAX_DEPTH
    # 5000 deep used to raise RecursionError
    with pytest.raises(BvhError, match=r"deeper\.bvh:\d+: joint 'J256' is nested 257 deep, deeper than the 256"):
        read_bvh(chain_bvh(tmp_path / "deeper.bvh", 5000), family="egograph")


def test_joint_count_is_bounded(tmp_path):
    joints = "\n".join(f"JOINT J{i}\n{{\nOFFSET 0 0 0\nCHANNELS 0\n}}" for i in range(MAX_JOINTS))
    path = tmp_path / "many.bvh"
    path.write_text(f"HIERARCHY\nROOT Hips\n{{\nOFFSET 0 0 0\nCHANNELS 0\n{joints}\n}}\nMOTION\nFrames: 1\nFrame Time: 0.01\n\n")
    with pytest.raises(BvhError, match=rf"many\.bvh:\d+: more than {MAX_JOINTS} joints"):
        read_bvh(path, family="egograph")


def test_absurd_frame_count_is_refused_with_the_memory_it_needs(tmp_path):
    path = tmp_path / "huge.bvh"
    path.write_text(make_bvh(tmp_path).read_text().replace("Frames: 2", "Frames: 10000000000"))
    with pytest.raises(BvhError, match=r"huge\.bvh:\d+: 10000000000 frames x 3 joints would need 8\.94e\+03 GiB to read"):
        read_bvh(path, family="egograph")
    path.write_text(make_bvh(tmp_path).read_text().replace("Frames: 2", "Frames: " + "9" * 400))
    with pytest.raises(BvhError, match=r"huge\.bvh:\d+: frame count 9{20}\.\.\. is absurd"):
        read_bvh(path, family="egograph")


@pytest.mark.parametrize(
    "old, new, match",
    [
        ("90 0 0", "1e30 0 0", r"frame 1 channel 3 \(Hips Zrotation\) = 1e30 is beyond the \+-1e\+07"),
        ("90 0 0", "nan 0 0", r"frame 1 channel 3 \(Hips Zrotation\) = nan is not finite"),
        ("1 100 2", "1 1e400 2", r"frame 1 channel 1 \(Hips Yposition\) = 1e400 is not finite"),
        ("0 30 0 0 0 0", "0 30 0 0 0 1e30", r"frame 1 channel 11 \(LowerLeg_L Yrotation\) = 1e30 is beyond"),
        ("OFFSET 10 -5 0", "OFFSET 1e30 -5 0", r"number 1e30 is beyond the \+-1e\+07"),
        ("Frame Time: 0.0333333", "Frame Time: 1e-300", r"frame time 1e-300 s is outside"),
    ],
)
def test_absurd_values_are_refused_by_frame_and_channel(tmp_path, old, new, match):
    good = make_bvh(tmp_path).read_text()
    assert good.count(old) == 1
    path = tmp_path / "bad.bvh"
    path.write_text(good.replace(old, new))
    with pytest.raises(BvhError, match=rf"bad\.bvh:\d+: {match}"):
        read_bvh(path, family="egograph", units="cm")


@pytest.mark.parametrize("units", AUTO_UNITS)
def test_auto_units_find_each_unit(tmp_path, units):
    # inches used to be read as cm (a 0.6 m body)
    reference = read_bvh(human_bvh(tmp_path, "m", name="ref.bvh"), units="m")
    m = read_bvh(human_bvh(tmp_path, units))
    np.testing.assert_allclose(m.p_world_joint, reference.p_world_joint, atol=1e-5)


def test_auto_units_are_never_ambiguous():
    lo, hi = AUTO_HEIGHT_RANGE_M
    raw = np.geomspace(1e-3, 1e7, 100_001)
    fits = sum((lo <= raw * UNIT_SCALE[u]) & (raw * UNIT_SCALE[u] <= hi) for u in AUTO_UNITS)
    assert fits.max() == 1


def test_auto_units_take_inches_over_a_doll(tmp_path, caplog):
    # 61 units tall: a 1.55 m body in inches, not a 0.61 m one in cm (as it used to be read)
    path = chain_bvh(tmp_path / "body.bvh", 2, 61)
    m = read_bvh(path, family="egograph")
    assert np.ptp(m.p_world_joint[0, :, 2]) == pytest.approx(61 * 0.0254)
    # explicit cm is obeyed (0.61 m is a plausible child) but warned about
    m = read_bvh(path, family="egograph", units="cm")
    assert np.ptp(m.p_world_joint[0, :, 2]) == pytest.approx(0.61)
    assert "body height 0.61 m as cm; as inch it would be 1.55 m" in caplog.text


@pytest.mark.parametrize(
    "bone, units, match",
    [
        # millimetres read as metres used to make a 1540 m body
        (1540, "m", r"body height 1540 in file units = 1\.54e\+03 m as m, outside 0\.5-2\.5 m; "
                    r"as mm it would be 1\.54 m: pass --units mm"),
        (88, "auto", r"cannot tell the units of a body height of 88 in file units; as cm it would be 0\.88 m, "
                     r"as inch it would be 2\.24 m: pass --units with the right one"),
        (30, "auto", r"cannot tell .* height of 30 .*; as inch it would be 0\.76 m, as cmu-asf it would be 1\.69 m: pass --units with the right one"),
        (300, "cm", r"body height 300 in file units = 3 m as cm, outside 0\.5-2\.5 m; no unit gives 0\.5-2\.5 m: is the file corrupt, or its up axis not y"),
        (1e6, "auto", r"cannot tell .* height of 1e\+06 .*; no unit gives"),
    ],
)
def test_implausible_body_height_is_refused(tmp_path, bone, units, match):
    with pytest.raises(BvhError, match=rf"body\.bvh: {match}"):
        read_bvh(chain_bvh(tmp_path / "body.bvh", 2, bone), family="egograph", units=units)


def test_unknown_skeleton_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="matches no known family"):
        read_bvh(make_bvh(tmp_path))


def test_write_read_round_trip_is_exact(tmp_path):
    m = read_bvh(make_bvh(tmp_path), family="egograph", floor=False, units="cm")
    out = tmp_path / "out.bvh"
    write_bvh(out, m)
    back = read_bvh(out, family="egograph", floor=False, units="cm")
    np.testing.assert_allclose(back.p_world_joint, m.p_world_joint, atol=1e-7)
    np.testing.assert_allclose(back.R_world_joint, m.R_world_joint, atol=1e-7)
    assert not list(tmp_path.glob(".out.bvh.*"))  # no temp file left behind


def test_writer_handles_gimbal_lock(tmp_path):
    m = read_bvh(make_bvh(tmp_path, rows="0 100 0 0 90 0 0 90 0 0 0 0\n0 100 0 0 -90 0 0 0 0 0 0 0"), family="egograph", floor=False, units="cm")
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
