"""Joint-name maps from real mocap skeletons onto egograph's SMPL-24 body.

One table per skeleton family, the only place such names live. Each maps an
egograph joint (see :data:`egograph.body.skeleton.JOINTS`) to the source
joint at the same anatomical place. egograph joints a family lacks are
placed by retargeting (:mod:`egograph.io.retarget`): between mapped
neighbours along the body's long axes, or rigidly on their parent segment.

A skeleton no table covers is mapped automatically from its joint names and
tree (:mod:`egograph.io.joint_mapping`), or by a user's joint map; such
families are made at run time and registered here (:func:`register_family`)
under a name derived from their map, so that :func:`family_by_name` finds
them from a :class:`~egograph.motion.Motion`'s ``family`` like the tables.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from egograph.body import skeleton as sk


@dataclass(frozen=True)
class SkeletonFamily:
    """A mocap skeleton convention.

    Attributes:
        name: family key ("bandai", "xsens", "cmu", "egograph").
        joint_map: egograph joint -> source joint name.
        foot_joints: source joints whose positions (and End Sites) define the
            floor height.
        canonical_frames: the source's joint frames already are egograph's
            segment frames (egograph's own skeleton): retargeting keeps them.
        segment_axes: egograph segment -> where egograph's segment axes x, y, z
            lie in the source joint's local axes, e.g. "+z+y-x" (segment x =
            local +z, ...): the rig's own axis convention, the same for every
            clip. Segments not listed get their frame from the clip's first
            frame (see :mod:`egograph.io.retarget`).
        origin: how the map was made, for people (``egograph retarget --show-map``).
    """

    name: str
    joint_map: dict[str, str]
    foot_joints: tuple[str, ...]
    canonical_frames: bool = False
    segment_axes: dict[str, str] = field(default_factory=dict)
    origin: str = "the hand-written table in egograph/io/skeletons.py"

    def axes_matrix(self, segment: str) -> np.ndarray | None:
        """(3, 3) ``R_srcjoint_segment`` from :attr:`segment_axes`, or None."""
        spec = self.segment_axes.get(segment)
        if spec is None:
            return None
        if len(spec) != 6:
            raise ValueError(f"{self.name}: bad axis spec {spec!r} for {segment}")
        M = np.zeros((3, 3))
        for col in range(3):
            sign, axis = spec[2 * col], spec[2 * col + 1]
            M["xyz".index(axis), col] = 1.0 if sign == "+" else -1.0
        if abs(np.linalg.det(M) - 1.0) > 1e-9:
            raise ValueError(f"{self.name}: axis spec {spec!r} for {segment} is not a rotation")
        return M

    def required_joints(self) -> set[str]:
        return set(self.joint_map.values())

    def matches(self, joint_names: tuple[str, ...] | list[str]) -> bool:
        return self.required_joints() <= set(joint_names)


def _sided(template: dict[str, str], left: str, right: str) -> dict[str, str]:
    """Expand ``{"hip": "UpperLeg{}"}`` into l_/r_ entries with side tokens."""
    out: dict[str, str] = {}
    for joint, src in template.items():
        out["l_" + joint] = src.format(left)
        out["r_" + joint] = src.format(right)
    return out


BANDAI = SkeletonFamily(
    name="bandai",
    # Bandai-Namco-Research-Motiondataset: Shoulder_* is the clavicle joint,
    # UpperArm_* the glenohumeral joint. No third spine joint, no hand end.
    joint_map={
        "pelvis": "Hips", "spine1": "Spine", "spine2": "Chest", "neck": "Neck", "head": "Head",
        **_sided({
            "hip": "UpperLeg{}", "knee": "LowerLeg{}", "ankle": "Foot{}", "foot": "Toes{}",
            "collar": "Shoulder{}", "shoulder": "UpperArm{}", "elbow": "LowerArm{}", "wrist": "Hand{}",
        }, "_L", "_R"),
    },
    foot_joints=("Foot_L", "Foot_R", "Toes_L", "Toes_R"),
    # The rig's joint axes: x along the bone (towards the child on the left
    # and the centre, away from it on the right), y medio-lateral. Read off
    # all 21 shared clips: each segment's first-frame frame lies within a
    # median 4-30 deg of these (the spread is the actors' starting twist).
    segment_axes={
        "pelvis": "+z-y+x", "lower_spine": "+y+z+x", "mid_spine": "+y+z+x", "neck": "+y+z+x", "head": "+y+z+x",
        "l_thigh": "+z+y-x", "l_shank": "+z+y-x", "l_foot": "+x+y+z", "l_toes": "+x+y+z",
        "r_thigh": "-z+y+x", "r_shank": "-z+y+x", "r_foot": "-x+y-z", "r_toes": "-x+y-z",
        "l_clavicle": "+z+x+y", "l_upper_arm": "+z+y-x", "l_forearm": "+z+y-x", "l_hand": "+z+y-x",
        "r_clavicle": "-z+x-y", "r_upper_arm": "-z+y+x", "r_forearm": "-z+y+x", "r_hand": "-z+y+x",
    },
)

XSENS = SkeletonFamily(
    name="xsens",
    # Xsens MVN BVH: four chest joints (Chest..Chest4); Chest3 is folded into
    # spine2's segment. Prop1/Prop2 are ignored.
    joint_map={
        "pelvis": "Hips", "spine1": "Chest", "spine2": "Chest2", "spine3": "Chest4",
        "neck": "Neck", "head": "Head",
        **_sided({
            "hip": "{}Hip", "knee": "{}Knee", "ankle": "{}Ankle", "foot": "{}Toe",
            "collar": "{}Collar", "shoulder": "{}Shoulder", "elbow": "{}Elbow", "wrist": "{}Wrist",
        }, "Left", "Right"),
    },
    foot_joints=("LeftAnkle", "RightAnkle", "LeftToe", "RightToe"),
)

CMU = SkeletonFamily(
    name="cmu",
    # CMU Graphics Lab mocap (31-joint BVH conversions).
    joint_map={
        "pelvis": "Hips", "spine1": "LowerBack", "spine2": "Spine", "spine3": "Spine1",
        "neck": "Neck", "head": "Head",
        **_sided({
            "hip": "{}UpLeg", "knee": "{}Leg", "ankle": "{}Foot", "foot": "{}ToeBase",
            "collar": "{}Shoulder", "shoulder": "{}Arm", "elbow": "{}ForeArm", "wrist": "{}Hand",
            "hand": "{}FingerBase",
        }, "Left", "Right"),
    },
    foot_joints=("LeftFoot", "RightFoot", "LeftToeBase", "RightToeBase"),
)

EGOGRAPH = SkeletonFamily(
    name="egograph",
    joint_map={name: name for name in sk.JOINTS},
    foot_joints=("l_ankle", "r_ankle", "l_foot", "r_foot"),
    canonical_frames=True,
)

FAMILIES: dict[str, SkeletonFamily] = {f.name: f for f in (BANDAI, XSENS, CMU, EGOGRAPH)}

_REGISTERED: dict[str, SkeletonFamily] = {}
"""Families made at run time (automatic or user joint maps), by name."""


def register_family(family: SkeletonFamily) -> SkeletonFamily:
    """Make ``family`` known to :func:`family_by_name` (for this process).

    Registering the same family again is a no-op; a different family under a
    taken name (a table's, or another run-time map's) is refused, because
    motions name their family and must keep meaning the same one.
    """
    taken = FAMILIES.get(family.name) or _REGISTERED.get(family.name)
    if taken is not None and taken != family:
        raise ValueError(f"skeleton family name {family.name!r} is taken by another joint map")
    _REGISTERED[family.name] = family
    return family


def family_by_name(name: str) -> SkeletonFamily:
    """The table or registered run-time family called ``name``."""
    family = FAMILIES.get(name) or _REGISTERED.get(name)
    if family is None:
        hint = "; automatic and user joint maps live only in the process that read the skeleton" if _REGISTERED else ""
        raise KeyError(f"unknown skeleton family {name!r}; known: {sorted(FAMILIES) + sorted(_REGISTERED)}{hint}")
    return family


def known_family(joint_names: tuple[str, ...] | list[str]) -> SkeletonFamily | None:
    """The first table family whose mapped joints are all in ``joint_names``, or None."""
    return next((family for family in FAMILIES.values() if family.matches(joint_names)), None)


def detect_family(
    joint_names: tuple[str, ...] | list[str],
    parents: tuple[int, ...] | list[int] | None = None,
    offsets: np.ndarray | None = None,
    end_offsets: np.ndarray | None = None,
) -> SkeletonFamily:
    """The family of a skeleton: a table family whose mapped joints are all
    present (tables keep priority: they also carry rig axis conventions),
    else, given the tree (``parents``, rest ``offsets`` (J, 3) in any one
    unit, optional End Site ``end_offsets``), the automatic map of
    :func:`egograph.io.joint_mapping.auto_family`, registered.

    Raises:
        ValueError: no table fits and the automatic map lacks egograph joints
            (the message names them and lists every source joint), or no
            table fits and no tree was given.
    """
    family = known_family(joint_names)
    if family is not None:
        return family
    if parents is None or offsets is None:
        raise ValueError(
            f"skeleton with joints {list(joint_names)[:8]}... matches no known family "
            f"({sorted(FAMILIES)}), and mapping it automatically needs its tree (parents and offsets)"
        )
    from egograph.io.joint_mapping import SourceSkeleton, auto_family

    skeleton = SourceSkeleton(tuple(joint_names), tuple(parents), np.asarray(offsets, dtype=float),
                              None if end_offsets is None else np.asarray(end_offsets, dtype=float))
    return auto_family(skeleton)
