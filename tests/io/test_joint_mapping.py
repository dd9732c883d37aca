"""Automatic joint maps (egograph.io.joint_mapping) on CMU (bvh11 131_01), Mixamo
and SMPL-named skeletons written here, user joint maps, and the CLI's
``retarget --joint-map`` / ``--show-map``."""

from __future__ import annotations

import math

import numpy as np
import pytest

from egograph.body import skeleton as sk
from egograph.cli import main
from egograph.io.bvh import read_bvh
from egograph.io.joint_mapping import (
    SourceSkeleton,
    UnmappableSkeleton,
    auto_joint_map,
    bvh_skeleton,
    load_joint_map,
    mapped_family,
    split_side,
    strip_namespaces,
)
from egograph.io.retarget import retarget
from egograph.io.skeletons import detect_family, family_by_name
from egograph.sim.profile import load_profile
from egograph.sim.simulate import load_motion, simulate

J = sk.JOINT_INDEX

# ---------------------------------------------------------------- BVH builder


def joint(name, offset, *children, end=None):
    """A BVH joint: name, OFFSET, child joints, optional End Site offset."""
    return name, tuple(offset), children, end


def sided(template: str, side: str, offset, *children, end=None):
    """``joint`` with "{}" in the name filled by the side's token and x mirrored on the right."""
    tokens = {"l": ("Left", "L", "l", "left"), "r": ("Right", "R", "r", "right")}[side]
    x, y, z = offset
    return joint(template.format(*tokens), (x if side == "l" else -x, y, z), *children, end=end)


def write_bvh_file(path, root, frames: int, frame_time: float, pose, root_channels, channels):
    """Write a BVH of the tree ``root``; ``pose(name, t)`` gives each joint's
    channel values at time t [s] as {channel: value} (missing channels 0)."""
    lines, names = ["HIERARCHY"], []
    chans: dict[str, tuple[str, ...]] = {}

    def emit(node, depth, is_root=False):
        name, offset, children, end = node
        ind = "  " * depth
        lines.append(f"{ind}{'ROOT' if is_root else 'JOINT'} {name}")
        lines.append(f"{ind}{{")
        lines.append(f"{ind}  OFFSET {offset[0]:.5f} {offset[1]:.5f} {offset[2]:.5f}")
        chans[name] = root_channels if is_root else channels
        lines.append(f"{ind}  CHANNELS {len(chans[name])} {' '.join(chans[name])}")
        names.append(name)
        for child in children:
            emit(child, depth + 1)
        if end is not None:
            lines.append(f"{ind}  End Site")
            lines.append(f"{ind}  {{")
            lines.append(f"{ind}    OFFSET {end[0]:.5f} {end[1]:.5f} {end[2]:.5f}")
            lines.append(f"{ind}  }}")
        lines.append(f"{ind}}}")

    emit(root, 0, is_root=True)
    lines += ["MOTION", f"Frames: {frames}", f"Frame Time: {frame_time:.7f}"]
    for f in range(frames):
        values = []
        for name in names:
            given = pose(name, f * frame_time)
            values += [given.get(c, 0.0) for c in chans[name]]
        lines.append(" ".join(f"{v:.4f}" for v in values))
    path.write_text("\n".join(lines) + "\n")
    return path


def gait(name: str, t: float, *, hip_height: float, speed: float, word, arm_down: float = 0.0) -> dict:
    """A plausible slow walk: the root moving forward (BVH +z), legs and arms
    swinging in opposition, a little spine motion. ``word(name)`` -> (side,
    role) picks the swing; ``arm_down`` [deg] lowers T-pose arms."""
    phase = 2 * math.pi * 1.0 * t
    side, role = word(name)
    sign = 1.0 if side == "l" else -1.0
    if role == "root":
        return {"Xposition": 0.0, "Yposition": hip_height + 0.01 * hip_height * math.cos(2 * phase),
                "Zposition": speed * t, "Yrotation": 3 * math.sin(phase)}
    if role == "hip":
        return {"Xrotation": -20 * sign * math.sin(phase)}
    if role == "knee":
        return {"Xrotation": 25 * (1 + sign * math.sin(phase + 1.0))}
    if role == "ankle":
        return {"Xrotation": -8 * sign * math.sin(phase)}
    if role == "spine":
        return {"Yrotation": -2 * math.sin(phase), "Xrotation": 2.0}
    if role == "shoulder":
        return {"Xrotation": 15 * sign * math.sin(phase), "Zrotation": -sign * arm_down}
    if role == "elbow":
        return {"Xrotation": -20 - 5 * math.sin(phase)}
    return {}


# ---------------------------------------------------------------- skeletons

CMU_NAMES = (
    "Hips", "LHipJoint", "LeftHip", "LeftKnee", "LeftAnkle", "LeftToe",
    "RHipJoint", "RightHip", "RightKnee", "RightAnkle", "RightToe",
    "lowerback", "Chest", "Chest2", "lowerneck", "Neck", "Head",
    "LeftCollar", "LeftShoulder", "LeftElbow", "LeftWrist", "lhand", "LFingers", "LThumb",
    "RightCollar", "RightShoulder", "RightElbow", "RightWrist", "rhand", "RFingers", "RThumb",
)


def cmu_tree():
    """The tree and joint names of bvh11's 131_01.bvh (CMU via ASF), offsets in
    inches for a 1.68 m person; zero offsets where 131_01 has them."""
    def leg(s):
        return sided("{1}HipJoint", s, (0, 0, 0),
                     sided("{0}Hip", s, (3.4, -2.6, 0.6),
                           sided("{0}Knee", s, (0, -17.0, 0),
                                 sided("{0}Ankle", s, (0, -16.5, 0),
                                       sided("{0}Toe", s, (0, -2.4, 5.0), end=(0, 0, 2.4))))))

    def arm(s):
        return sided("{0}Collar", s, (0, 0, 0),
                     sided("{0}Shoulder", s, (6.8, 3.3, 0),
                           sided("{0}Elbow", s, (0, -11.0, 0),
                                 sided("{0}Wrist", s, (0, -9.5, 0),
                                       sided("{2}hand", s, (0, 0, 0), sided("{1}Fingers", s, (0, -1.5, 0), end=(0, -1.2, 0))),
                                       sided("{1}Thumb", s, (0, 0, 0), end=(0, -1.2, 1.2))))))

    spine = joint("lowerback", (0, 0, 0),
                  joint("Chest", (0, 4.5, 0.1),
                        joint("Chest2", (0, 4.5, 0),
                              joint("lowerneck", (0, 0, 0), joint("Neck", (0, 3.6, 0.2), joint("Head", (0, 3.6, 0.1), end=(0, 7.0, 0)))),
                              arm("l"), arm("r"))))
    return joint("Hips", (0, 0, 0), leg("l"), leg("r"), spine)


def cmu_word(name):
    side = "l" if name.startswith(("Left", "L", "l")) and name not in ("lowerback", "lowerneck") else (
        "r" if name.startswith(("Right", "R", "r")) else None)
    role = {"Hips": "root", "lowerback": "spine", "Chest": "spine", "Chest2": "spine", "lowerneck": "spine",
            "Neck": "spine"}.get(name)
    for key, r in (("Hip", "hip"), ("Knee", "knee"), ("Ankle", "ankle"), ("Shoulder", "shoulder"), ("Elbow", "elbow")):
        if name.endswith(key) and "HipJoint" not in name:
            role = r
    return side, role


def write_cmu(path, frames=120):
    """131_01's tree, 120 frames/s (CMU's rate), channels as in 131_01."""
    pose = lambda name, t: gait(name, t, hip_height=36.0, speed=39.0, word=cmu_word)  # noqa: E731
    return write_bvh_file(path, cmu_tree(), frames, 1 / 120, pose,
                          ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation"),
                          ("Zrotation", "Yrotation", "Xrotation"))


def mixamo_tree(prefix="mixamorig:"):
    """A Mixamo rig in cm (T-pose rest, fingers included), names with ``prefix``."""
    def m(name, offset, *children, end=None):
        return joint(prefix + name, offset, *children, end=end)

    def finger(s, finger_name, base, lengths):
        node = None
        for k in range(len(lengths), 0, -1):
            off = base if k == 1 else (lengths[k - 2] * (1 if s == "l" else -1), 0, 0)
            kids = () if node is None else (node,)
            side = "Left" if s == "l" else "Right"
            node = m(f"{side}Hand{finger_name}{k}", off, *kids, end=None if node else (lengths[-1] * (1 if s == "l" else -1), 0, 0))
        return node

    def leg(s):
        side = "Left" if s == "l" else "Right"
        x = 9.0 if s == "l" else -9.0
        return m(f"{side}UpLeg", (x, -6, 0), m(f"{side}Leg", (0, -42, 0), m(f"{side}Foot", (0, -41, 0),
                 m(f"{side}ToeBase", (0, -6, 12), m(f"{side}Toe_End", (0, 0, 6), end=(0, 0, 2))))))

    def arm(s):
        side, x = ("Left", 1.0) if s == "l" else ("Right", -1.0)
        fingers = (finger(s, "Thumb", (2.5 * x, -1, 3), (3.0, 3.0, 2.5)),
                   finger(s, "Index", (9.0 * x, 0, 2.5), (3.8, 2.5, 2.2)),
                   finger(s, "Middle", (9.5 * x, 0, 0.5), (4.2, 3.0, 2.5)))
        return m(f"{side}Shoulder", (6 * x, 10, 0), m(f"{side}Arm", (12 * x, 0, 0), m(f"{side}ForeArm", (27 * x, 0, 0),
                 m(f"{side}Hand", (25 * x, 0, 0), *fingers))))

    spine = m("Spine", (0, 10, 0), m("Spine1", (0, 12, 0), m("Spine2", (0, 13.5, 0),
              m("Neck", (0, 15, 1), m("Head", (0, 10, 1), m("HeadTop_End", (0, 18, 0), end=(0, 2, 0)))), arm("l"), arm("r"))))
    return m("Hips", (0, 0, 0), spine, leg("l"), leg("r"))


def mixamo_word(name):
    name = name.split(":")[-1]
    side = "l" if name.startswith("Left") else ("r" if name.startswith("Right") else None)
    base = name.removeprefix("Left").removeprefix("Right")
    role = {"Hips": "root", "UpLeg": "hip", "Leg": "knee", "Foot": "ankle", "Spine1": "spine", "Arm": "shoulder",
            "ForeArm": "elbow"}.get(base)
    return side, role


def write_mixamo(path, frames=30, prefix="mixamorig:"):
    pose = lambda name, t: gait(name, t, hip_height=95.0, speed=100.0, word=mixamo_word, arm_down=75.0)  # noqa: E731
    return write_bvh_file(path, mixamo_tree(prefix), frames, 1 / 30, pose,
                          ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"),
                          ("Zrotation", "Xrotation", "Yrotation"))


SMPL_NAMES = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "left_ankle", "right_ankle",
    "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar", "head", "left_shoulder",
    "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hand", "right_hand",
)


def smpl_tree(names=SMPL_NAMES):
    """egograph's template (the SMPL-24 tree) in metres, BVH axes (x left, y up, z forward)."""
    off = sk.template_offsets()[:, [1, 2, 0]]  # world (fwd, left, up) -> BVH (left, up, fwd)
    ends = {J["head"]: (0, 0.2, 0), J["l_foot"]: (0, 0, 0.05), J["r_foot"]: (0, 0, 0.05),
            J["l_hand"]: (0, -0.03, 0), J["r_hand"]: (0, -0.03, 0)}

    def build(j):
        kids = tuple(build(c) for c in range(sk.NUM_JOINTS) if sk.PARENTS[c] == j)
        return joint(names[j], off[j], *kids, end=ends.get(j))

    return build(0)


def smpl_word(name):
    side = "l" if name.startswith("left") else ("r" if name.startswith("right") else None)
    base = name.removeprefix("left_").removeprefix("right_")
    role = {"pelvis": "root", "hip": "hip", "knee": "knee", "ankle": "ankle", "spine2": "spine",
            "shoulder": "shoulder", "elbow": "elbow"}.get(base)
    return side, role


def write_smpl(path, frames=30):
    pose = lambda name, t: gait(name, t, hip_height=0.94, speed=1.0, word=smpl_word)  # noqa: E731
    return write_bvh_file(path, smpl_tree(), frames, 1 / 30, pose,
                          ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"),
                          ("Zrotation", "Xrotation", "Yrotation"))


def rest_height(motion) -> float:
    """The source skeleton's standing height [m]: the up extent of its rest pose
    (offsets only, BVH y up), End Sites included."""
    p = np.zeros((len(motion.parents), 3))
    for j, par in enumerate(motion.parents):
        p[j] = motion.offsets[j] + (p[par] if par >= 0 else 0.0)
    tips = p + motion.end_offsets
    up = np.concatenate([p[:, 1], tips[:, 1]])
    return float(up.max() - up.min())


@pytest.fixture(scope="module")
def clips(tmp_path_factory):
    folder = tmp_path_factory.mktemp("bvh")
    return {
        "cmu": write_cmu(folder / "131_01.bvh"),
        "mixamo": write_mixamo(folder / "mixamo_walk.bvh"),
        "smpl": write_smpl(folder / "smpl_walk.bvh"),
    }


# ---------------------------------------------------------------- names


@pytest.mark.parametrize("name, side, word", [
    ("LeftUpLeg", "l", "upleg"), ("RightForeArm", "r", "forearm"), ("left_hip", "l", "hip"),
    ("right_wrist", "r", "wrist"), ("L_Hip", "l", "hip"), ("R_Shoulder", "r", "shoulder"),
    ("UpperLeg_L", "l", "upperleg"), ("thigh.R", "r", "thigh"), ("HipLeft", "l", "hip"),
    ("LHipJoint", "l", "hip"), ("lhand", "l", "hand"), ("RThumb", "r", "thumb"), ("ThighL", "l", "thigh"),
    ("lowerback", None, "lowerback"), ("lowerneck", None, "lowerneck"), ("Root", None, "root"),
    ("LeftToe_End", "l", "toeend"), ("Spine1", None, "spine"), ("Hips", None, "hips"),
])
def test_side_and_body_word(name, side, word):
    assert split_side(name) == (side, word)


def test_namespaces_and_shared_prefixes_are_dropped():
    assert strip_namespaces(["mixamorig1:Hips", "mixamorig1:LeftUpLeg"], [-1, 0]) == ["Hips", "LeftUpLeg"]
    names = ["Character1_Reference", "Character1_Hips", "Character1_LeftUpLeg", "Character1_Spine"]
    assert strip_namespaces(names, [-1, 0, 1, 1]) == ["Reference", "Hips", "LeftUpLeg", "Spine"]
    assert strip_namespaces(["pelvis", "left_hip", "left_knee"], [-1, 0, 1]) == ["pelvis", "left_hip", "left_knee"]


# ---------------------------------------------------------------- automatic maps


def test_cmu_131_01_maps_by_names_and_topology(clips):
    family = family_by_name(read_bvh(clips["cmu"]).family)
    assert family.name.startswith("auto-")
    m = family.joint_map
    # LHipJoint sits on the Hips (zero offset): the hip is LeftHip, the first long bone
    assert (m["pelvis"], m["l_hip"], m["l_knee"], m["l_ankle"], m["l_foot"]) == ("Hips", "LeftHip", "LeftKnee", "LeftAnkle", "LeftToe")
    assert (m["r_hip"], m["r_foot"]) == ("RightHip", "RightToe")
    # spine: the arms branch at Chest2/lowerneck (one place; lowerneck's rotation moves the neck)
    assert (m["spine1"], m["spine3"], m["neck"], m["head"]) == ("Chest", "lowerneck", "Neck", "Head")
    assert "spine2" not in m
    # arms: LeftCollar sits on Chest2 (zero offset), so LeftShoulder is the glenohumeral joint
    assert (m["l_shoulder"], m["l_elbow"], m["l_wrist"], m["l_hand"]) == ("LeftShoulder", "LeftElbow", "lhand", "LFingers")
    assert "l_collar" not in m and m["r_wrist"] == "rhand"
    assert family.foot_joints == ("LeftAnkle", "RightAnkle", "LeftToe", "RightToe")


def test_mixamo_maps_with_its_namespace(clips):
    m = family_by_name(read_bvh(clips["mixamo"]).family).joint_map
    expected = {
        "pelvis": "Hips", "spine1": "Spine", "spine2": "Spine1", "spine3": "Spine2", "neck": "Neck", "head": "Head",
        "l_hip": "LeftUpLeg", "l_knee": "LeftLeg", "l_ankle": "LeftFoot", "l_foot": "LeftToeBase",
        "l_collar": "LeftShoulder", "l_shoulder": "LeftArm", "l_elbow": "LeftForeArm", "l_wrist": "LeftHand",
        "l_hand": "LeftHandMiddle1", "r_shoulder": "RightArm", "r_hand": "RightHandMiddle1",
    }
    assert {j: m[j] for j in expected} == {j: "mixamorig:" + s for j, s in expected.items()}


def test_smpl_names_map_onto_their_egograph_joints(clips):
    m = family_by_name(read_bvh(clips["smpl"]).family).joint_map
    assert m == dict(zip(sk.JOINTS, SMPL_NAMES))
    # the SMPL release's own spelling too
    official = ("Pelvis", "L_Hip", "R_Hip", "Spine1", "L_Knee", "R_Knee", "Spine2", "L_Ankle", "R_Ankle", "Spine3",
                "L_Foot", "R_Foot", "Neck", "L_Collar", "R_Collar", "Head", "L_Shoulder", "R_Shoulder",
                "L_Elbow", "R_Elbow", "L_Wrist", "R_Wrist", "L_Hand", "R_Hand")
    skeleton = SourceSkeleton(official, sk.PARENTS, sk.template_offsets())
    assert auto_joint_map(skeleton) == dict(zip(sk.JOINTS, official))


def source_skeleton(root) -> SourceSkeleton:
    """The :class:`SourceSkeleton` of a tree built with :func:`joint`."""
    names, parents, offsets, ends = [], [], [], []

    def walk(node, parent):
        name, offset, children, end = node
        names.append(name)
        parents.append(parent)
        offsets.append(offset)
        ends.append(end or (0, 0, 0))
        index = len(names) - 1
        for child in children:
            walk(child, index)

    walk(root, -1)
    return SourceSkeleton(tuple(names), tuple(parents), np.array(offsets, float), np.array(ends, float))


def limb_tree(names: dict[str, str], s: str):
    """Leg and arm of side ``s`` (cm) from role -> name templates ("{}" = the side token)."""
    def n(role):
        return names[role].format(names["side_" + s])

    extra_leg = tuple(joint(n(x), (0, -20, 0)) for x in ("thigh_twist",) if x in names)
    extra_arm = tuple(joint(n(x), (0, -14, 0)) for x in ("arm_twist",) if x in names)
    x = 1.0 if s == "l" else -1.0
    leg = joint(n("hip"), (9 * x, -6, 0), joint(n("knee"), (0, -42, 0), joint(n("ankle"), (0, -41, 0),
                joint(n("foot"), (0, -6, 12), end=(0, 0, 6)))), *extra_leg)
    hand = joint(n("wrist"), (0, -25, 0), *((joint(n("hand"), (0, -9, 0), end=(0, -8, 0)),) if "hand" in names else ()),
                 end=None if "hand" in names else (0, -18, 0))
    arm = joint(n("collar"), (4 * x, 10, 0), joint(n("shoulder"), (14 * x, 0, 0), joint(n("elbow"), (0, -28, 0), hand),
                *extra_arm))
    return leg, arm


CONVENTIONS = {
    # Xsens MVN: vertebrae names, shoulders on T8
    "xsens-mvn": (
        dict(side_l="Left", side_r="Right", hip="{}UpperLeg", knee="{}LowerLeg", ankle="{}Foot", foot="{}Toe",
             collar="{}Shoulder", shoulder="{}UpperArm", elbow="{}ForeArm", wrist="{}Hand"),
        ("Pelvis", "L5", "L3", "T12", "T8", "Neck", "Head"), None,
        dict(pelvis="Pelvis", spine1="L5", spine2="L3", spine3="T8", neck="Neck", head="Head", l_hip="LeftUpperLeg",
             l_foot="LeftToe", l_collar="LeftShoulder", l_shoulder="LeftUpperArm", l_wrist="LeftHand"),
    ),
    # Rokoko Studio: four spine joints, Thigh/Shin
    "rokoko": (
        dict(side_l="Left", side_r="Right", hip="{}Thigh", knee="{}Shin", ankle="{}Foot", foot="{}Toe",
             collar="{}Shoulder", shoulder="{}Arm", elbow="{}ForeArm", wrist="{}Hand", hand="{}HandMiddle1"),
        ("Hips", "Spine1", "Spine2", "Spine3", "Spine4", "Neck", "Head"), None,
        dict(pelvis="Hips", spine1="Spine1", spine2="Spine2", spine3="Spine4", l_hip="LeftThigh", l_knee="LeftShin",
             l_shoulder="LeftArm", l_hand="LeftHandMiddle1"),
    ),
    # Unreal mannequin: a root on the floor, twist joints beside the limb chain, IK helpers
    "unreal": (
        dict(side_l="l", side_r="r", hip="thigh_{}", knee="calf_{}", ankle="foot_{}", foot="ball_{}",
             collar="clavicle_{}", shoulder="upperarm_{}", elbow="lowerarm_{}", wrist="hand_{}", hand="middle_01_{}",
             thigh_twist="thigh_twist_01_{}", arm_twist="upperarm_twist_01_{}"),
        ("pelvis", "spine_01", "spine_02", "spine_03", "neck_01", "head"), "root",
        dict(pelvis="pelvis", spine3="spine_03", neck="neck_01", l_hip="thigh_l", l_knee="calf_l", l_foot="ball_l",
             l_collar="clavicle_l", l_shoulder="upperarm_l", l_elbow="lowerarm_l", l_wrist="hand_l", l_hand="middle_01_l"),
    ),
}


@pytest.mark.parametrize("convention", CONVENTIONS)
def test_other_conventions_map_by_names_and_topology(convention):
    names, spine_names, floor_root, expected = CONVENTIONS[convention]
    (l_leg, l_arm), (r_leg, r_arm) = limb_tree(names, "l"), limb_tree(names, "r")
    node = joint(spine_names[-1], (0, 10, 0), end=(0, 18, 0))
    node = joint(spine_names[-2], (0, 14, 0), node)
    node = joint(spine_names[-3], (0, 10, 0), node, l_arm, r_arm)
    for name in reversed(spine_names[1:-3]):
        node = joint(name, (0, 10, 0), node)
    pelvis = joint(spine_names[0], (0, 0, 0), node, l_leg, r_leg)
    if floor_root:
        ik = joint("ik_foot_root", (0, 0, 0), joint("ik_foot_l", (10, 5, 0)), joint("ik_foot_r", (-10, 5, 0)))
        pelvis = joint(floor_root, (0, 0, 0), joint(*pelvis[:1], (0, 95, 0), *pelvis[2]), ik)
    m = auto_joint_map(source_skeleton(pelvis))
    assert {j: m.get(j) for j in expected} == expected
    assert set(m) >= set(sk.KEYPOINTS) | {"l_foot", "r_foot"}
    assert len(set(m.values())) == len(m)  # one source joint per egograph joint


def test_table_families_keep_priority():
    bandai = ["Hips", "Spine", "Chest", "Neck", "Head"] + [
        f"{part}_{s}" for s in "LR" for part in
        ("UpperLeg", "LowerLeg", "Foot", "Toes", "Shoulder", "UpperArm", "LowerArm", "Hand")]
    assert detect_family(bandai).name == "bandai"
    assert detect_family(list(sk.JOINTS), sk.PARENTS, sk.template_offsets()).name == "egograph"


@pytest.mark.parametrize("kind", ["cmu", "mixamo", "smpl"])
def test_auto_mapped_clips_retarget_plausibly(clips, kind):
    motion = read_bvh(clips[kind])
    rt = retarget(motion)
    family = family_by_name(motion.family)
    assert rt.family == motion.family
    for arr in (rt.p_world_joint, rt.R_world_seg, rt.R_local, rt.T_world_pelvis):
        assert np.isfinite(arr).all()
    # mapped joints are the source's own joints
    for joint, src in family.joint_map.items():
        np.testing.assert_allclose(rt.p_world_joint[:, J[joint]], motion.p_world_joint[:, motion.index(src)])
    # an adult of the source's size: thigh and shank 30-55 cm, height within 10 % of the source's
    thigh, shank = rt.body.bone_lengths[[J["l_knee"] - 1, J["l_ankle"] - 1]]
    assert 0.3 < thigh < 0.55 and 0.3 < shank < 0.55, (thigh, shank)
    assert 1.5 < rt.body.height < 1.9, rt.body.height
    assert rt.body.height == pytest.approx(rest_height(motion), rel=0.05)
    # the body faces its walking direction (world +x) and stands upright
    assert rt.R_world_seg[0, J["pelvis"], 0, 0] > 0.9 and rt.R_world_seg[0, J["head"], 2, 2] > 0.9


@pytest.mark.parametrize("kind", ["cmu", "mixamo"])
def test_auto_mapped_clips_simulate(clips, kind):
    motion = load_motion(str(clips[kind]))
    rec = simulate(motion, load_profile(None), seed=0)
    n = len(rec.truth.stamps_ns)
    assert n == pytest.approx(motion.duration_s * 30, abs=2)  # resampled to the camera rate
    assert np.isfinite(rec.truth.keypoints).all() and rec.truth.keypoints.shape == (n, 15, 3)
    assert rec.meta["family"] == motion.family and all(len(s.stamps_ns) for s in rec.imus.values())
    assert rec.truth.contacts.any()  # the walking feet touch the floor


def test_unmappable_skeleton_names_the_missing_joints_and_lists_the_source(tmp_path):
    tree = joint("Root", (0, 0, 0),
                 joint("Becken", (0, 0, 0), joint("Kopf", (0, 60, 0), end=(0, 20, 0))),
                 sided("{0}UpLeg", "l", (9, -6, 0), sided("{0}Leg", "l", (0, -42, 0), sided("{0}Foot", "l", (0, -41, 0), end=(0, -5, 10)))),
                 sided("{0}UpLeg", "r", (9, -6, 0), sided("{0}Leg", "r", (0, -42, 0), sided("{0}Foot", "r", (0, -41, 0), end=(0, -5, 10)))))
    path = write_bvh_file(tmp_path / "odd.bvh", tree, 3, 1 / 30, lambda n, t: {"Yposition": 95.0} if n == "Root" else {},
                          ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"),
                          ("Zrotation", "Xrotation", "Yrotation"))
    with pytest.raises(UnmappableSkeleton) as info:
        read_bvh(path)
    msg = str(info.value)
    assert "matches no known family" in msg
    missing = msg.split("egograph joint(s) ")[1].split(";")[0]
    assert missing.split(", ") == ["neck", "head", "l_foot", "r_foot", "l_shoulder", "r_shoulder",
                                   "l_elbow", "r_elbow", "l_wrist", "r_wrist"]
    assert "the source joints are: Root, Becken, Kopf, LeftUpLeg, LeftLeg, LeftFoot, RightUpLeg, RightLeg, RightFoot." in msg
    assert "--joint-map" in msg


# ---------------------------------------------------------------- user joint maps and the CLI


def _german_neck(tmp_path):
    """Mixamo with the neck and head named in German: no head word, so the automatic map lacks both."""
    path = write_mixamo(tmp_path / "kopf.bvh", frames=10, prefix="")
    path.write_text(path.read_text().replace("JOINT Neck", "JOINT Hals").replace("JOINT Head\n", "JOINT Kopf\n"))
    return path


def test_joint_map_completes_an_automatic_map(tmp_path):
    path = _german_neck(tmp_path)
    with pytest.raises(UnmappableSkeleton, match="no source joint for egograph joint[(]s[)] neck, head;"):
        read_bvh(path)
    yaml_path = tmp_path / "map.yaml"
    yaml_path.write_text("neck: Hals\nhead: Kopf\nl_hand: null\n")
    family = mapped_family(bvh_skeleton(path), load_joint_map(yaml_path), source=str(yaml_path))
    assert family.joint_map["neck"] == "Hals" and family.joint_map["head"] == "Kopf"
    assert "l_hand" not in family.joint_map and family.joint_map["r_hand"] == "RightHandMiddle1"
    assert family.joint_map["l_shoulder"] == "LeftArm"  # the rest is automatic
    rt = retarget(read_bvh(path, family=family.name))
    assert np.isfinite(rt.p_world_joint).all()


@pytest.mark.parametrize("text, match", [
    ("kopf: Kopf\n", r"'kopf' is not an egograph joint; egograph joints: pelvis, l_hip, r_hip, spine1"),
    ("l_sholder: LeftArm\n", r"'l_sholder' is not an egograph joint \(did you mean 'l_shoulder'\?\)"),
    ("head: Kopff\nneck: Hals\n", r"head: 'Kopff' is not a joint of kopf \(did you mean 'Kopf'\?\); its joints: Hips, Spine, Spine1"),
    ("head: Kopf\nneck: Kopf\n", r"source joint 'Kopf' is given to neck and head"),
    ("head: Kopf\n", r"laid over the automatic map there is still no source joint for egograph joint\(s\) neck;"),
    ("head: [Kopf]\n", r"head: expected a source joint name or null"),
    ("- head\n", r"a joint map is a YAML mapping"),
])
def test_bad_joint_maps_are_refused_clearly(tmp_path, text, match):
    path = _german_neck(tmp_path)
    yaml_path = tmp_path / "map.yaml"
    yaml_path.write_text(text)
    with pytest.raises(ValueError, match=match):
        mapped_family(bvh_skeleton(path), load_joint_map(yaml_path), source=str(yaml_path))


def test_cli_retarget_with_joint_map(tmp_path, capsys):
    path = _german_neck(tmp_path)
    yaml_path = tmp_path / "map.yaml"
    yaml_path.write_text("neck: Hals\nhead: Kopf\n")
    out = tmp_path / "out.bvh"
    assert main(["retarget", str(path), "--out", str(out), "--joint-map", str(yaml_path)]) == 0
    printed = capsys.readouterr().out
    assert "kopf (joint-map-" in printed and "max keypoint error" in printed
    back = read_bvh(out, floor=False)
    assert back.family == "egograph" and back.num_frames == 10
    # without the map the same file is refused, naming what is missing
    assert main(["retarget", str(path), "--out", str(tmp_path / "no.bvh")]) == 2
    err = capsys.readouterr().err
    assert "no source joint for egograph joint(s) neck, head" in err and "Hals" in err
    # a map naming a joint the file lacks is refused, listing the file's joints
    yaml_path.write_text("neck: Hals\nhead: Kopff\n")
    assert main(["retarget", str(path), "--out", str(out), "--joint-map", str(yaml_path)]) == 2
    assert "'Kopff' is not a joint of kopf" in capsys.readouterr().err


def test_cli_show_map_prints_the_chosen_map(clips, capsys):
    assert main(["retarget", str(clips["cmu"]), "--show-map"]) == 0
    printed = capsys.readouterr().out
    lines = printed.splitlines()
    assert lines[0].startswith("joint map: family auto-") and "names and the tree's topology" in lines[0]
    rows = {line.split()[0]: line.split(None, 1)[1] for line in lines[2:-1]}
    assert list(rows) == list(sk.JOINTS)
    assert rows["l_hip"] == "LeftHip" and rows["l_wrist"] == "lhand" and rows["spine2"].startswith("-  (none")
    assert lines[-1] == "source joints not used: LHipJoint, RHipJoint, lowerback, Chest2, LeftCollar, LeftWrist, LThumb, RightCollar, RightWrist, RThumb"
    assert not any("max keypoint error" in line for line in lines)  # --show-map alone writes nothing


def test_cli_retarget_needs_out_or_show_map(clips, capsys):
    assert main(["retarget", str(clips["cmu"])]) == 2
    assert "--out" in capsys.readouterr().err


def test_cmu_files_in_asf_units_read_with_cmu_asf(clips, tmp_path):
    """bvh11's original 131_01.bvh keeps CMU's ASF unit (0.45 per inch): the
    same clip in that unit reads alike with --units cmu-asf, and "auto"
    refuses it, naming cmu-asf."""
    lines, motion = [], False
    for line in clips["cmu"].read_text().splitlines():
        fields = line.split()
        if fields[:1] == ["OFFSET"]:
            line = "OFFSET " + " ".join(f"{0.45 * float(v):.6f}" for v in fields[1:])
        elif motion and fields and fields[0] not in ("Frames:", "Frame"):
            line = " ".join([f"{0.45 * float(v):.6f}" for v in fields[:3]] + fields[3:])
        motion = motion or line.startswith("MOTION")
        lines.append(line)
    asf = tmp_path / "131_01_asf.bvh"
    asf.write_text("\n".join(lines) + "\n")
    inch = read_bvh(clips["cmu"])
    back = read_bvh(asf, units="cmu-asf")
    np.testing.assert_allclose(back.p_world_joint, inch.p_world_joint, atol=1e-5)
    with pytest.raises(ValueError, match="cmu-asf"):
        read_bvh(asf)
