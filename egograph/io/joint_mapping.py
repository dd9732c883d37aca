"""Joint maps for skeletons no hand-written family covers: automatic, or the user's.

:func:`auto_family` maps a source skeleton onto egograph's SMPL-24 body
(:data:`egograph.body.skeleton.JOINTS`) from its joint names and its tree, so
that CMU conversions, Mixamo, SMPL-named, Rokoko and other exports load
without a table of their own. The rules, in order:

1. **Names.** A namespace (``mixamorig:``, ``mixamorig1:``) and a prefix that
   every joint but the root shares (``Character1_``, ``Bip01_``) are dropped.
   The side comes from a prefix or suffix: Left/Right, left_/right_, L_/R_,
   l_/r_, _L/_R, .L/.R, or a bare L/R glued to a known body word (CMU's
   ``LHipJoint``, ``lhand``; ``lowerback`` stays central). What is left is
   lowercased without digits, separators and a ``joint`` affix: the body
   word (``LeftToe_End`` -> left, ``toeend``).
2. **Limbs.** A limb is the subtree under a sided joint whose parent has no
   side; it is a leg or an arm by the majority of its body words.
3. **Places.** A chain of joints is cut into places: joints a zero-length
   bone apart (shorter than :data:`COLOCATED_FRACTION` of the skeleton;
   CMU's LHipJoint, lowerback, lowerneck, LeftCollar, lhand) are one place,
   represented by the deepest of them, whose rotation moves the next bone.
   Why: egograph's body needs bones of positive length.
4. **Spine.** The pelvis is the joint the legs branch from, the head the
   shallowest joint called head, the spine the path between them. spine3 is
   the place the arms branch from (the chest), the neck the next place up
   (or the chest itself when only neck words name it), spine1 and spine2
   the first places between the pelvis and the chest.
5. **Limb chains.** A limb's chain starts at the joint it hangs from and
   follows the child with the longest way below (the middle finger of a
   hand). A leg's hip is its first place with a long bone (at least
   :data:`LONG_BONE_FRACTION` of the chain's longest), which skips CMU's
   short pelvis offset; the remaining roles (knee, ankle, foot; collar,
   shoulder, elbow, wrist, hand) go to places in chain order by synonyms
   (:data:`SYNONYMS`), maximising the matches with keypoint joints counting
   double, so that "Shoulder" is the collar only when an "Arm" follows it;
   a place with no known word may take a role by its depth on the chain.

Named tables keep priority (:func:`egograph.io.skeletons.detect_family`).
A map lacking a joint of :data:`REQUIRED_JOINTS` is refused with the
egograph joints that found no match and every source joint, so that the
user can write a joint map (:func:`load_joint_map`, :func:`mapped_family`):
a YAML mapping ``egograph_joint: source_joint`` laid over the automatic (or
table) map, ``null`` leaving a joint to retargeting. Frames of auto-mapped
segments come from the clip's first frame (no ``segment_axes``), as
:mod:`egograph.io.retarget` explains.
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from egograph.body import skeleton as sk
from egograph.io.skeletons import FAMILIES, SkeletonFamily, known_family, register_family
from egograph.motion import Motion

log = logging.getLogger(__name__)

COLOCATED_FRACTION = 0.01
"""Bones shorter than this fraction of the skeleton's longest root-to-joint
path are zero-length: their two joints are one place (1 cm on a 1 m reach;
real bones, finger bones included, are longer, CMU's pure rotation joints are 0)."""

LONG_BONE_FRACTION = 0.5
"""A leg's hip is its first place whose bone is at least this fraction of the
leg's longest: the femur passes, a pelvis offset (CMU's LHipJoint -> LeftHip,
a quarter of the femur) does not."""

REQUIRED_JOINTS: tuple[str, ...] = (
    "pelvis", "neck", "head",
    "l_hip", "r_hip", "l_knee", "r_knee", "l_ankle", "r_ankle", "l_foot", "r_foot",
    "l_shoulder", "r_shoulder", "l_elbow", "r_elbow", "l_wrist", "r_wrist",
)
"""egograph joints a map must give: the 15 keypoints and the toe bases
(retargeting's heading and the simulator's foot contacts). Spine, collar and
hand joints may be missing: retargeting places them."""

SYNONYMS: dict[str, frozenset[str]] = {
    "hip": frozenset({"hip", "upleg", "upperleg", "uleg", "thigh", "femur"}),
    "knee": frozenset({"knee", "leg", "lowerleg", "lowleg", "loleg", "shin", "calf", "tibia", "shank", "crus"}),
    "ankle": frozenset({"ankle", "foot", "heel", "tarsus"}),
    "foot": frozenset({"toe", "toes", "toebase", "ball", "foot", "forefoot", "metatarsal"}),
    "collar": frozenset({"collar", "clavicle", "clav", "collarbone", "scapula", "shoulder"}),
    "shoulder": frozenset({"shoulder", "arm", "uparm", "upperarm", "humerus"}),
    "elbow": frozenset({"elbow", "forearm", "lowerarm", "lowarm", "loarm", "radius", "ulna"}),
    "wrist": frozenset({"wrist", "hand"}),
    "hand": frozenset({"hand", "fingers", "finger", "fingerbase", "handmiddle", "handindex", "middle", "index",
                       "palm", "knuckle", "handend"}),
}
"""Body words of each limb role (egograph joint without its side), after name normalisation."""

HEAD_WORDS = frozenset({"head", "skull"})
NECK_WORDS = frozenset({"neck", "lowerneck", "upperneck", "neckbase"})
SPINE_WORDS = frozenset({"spine", "back", "lowerback", "upperback", "chest", "upperchest", "torso", "abdomen",
                         "thorax", "ribs", "ribcage", "waist", "hips", "pelvis", "spinebase", "spinemid",
                         "spineshoulder"})
FINGER_WORDS = frozenset({"thumb", "handthumb", "ring", "handring", "pinky", "handpinky", "little"})
OTHER_WORDS = frozenset({"eye", "ear", "jaw"})

LEG_ROLES = ("hip", "knee", "ankle", "foot")
ARM_ROLES = ("collar", "shoulder", "elbow", "wrist", "hand")
LEG_WORDS = frozenset().union(*(SYNONYMS[r] for r in LEG_ROLES))
ARM_WORDS = frozenset().union(*(SYNONYMS[r] for r in ARM_ROLES), FINGER_WORDS)
KNOWN_WORDS = LEG_WORDS | ARM_WORDS | HEAD_WORDS | NECK_WORDS | SPINE_WORDS | OTHER_WORDS

_SCORE_NAMED = {True: 200, False: 100}
_SCORE_BY_DEPTH = {True: 2, False: 1}
"""Weights of a role given to a place (by required role): a place named for
the role outweighs any number of places taken by depth only."""


class UnmappableSkeleton(ValueError):
    """A skeleton's map lacks egograph joints; the message names them and lists the source joints."""


@dataclass(frozen=True)
class SourceSkeleton:
    """A source skeleton's tree, all that mapping reads.

    Attributes:
        names: (J,) joint names as in the source.
        parents: (J,) parent index, -1 for the root.
        offsets: (J, 3) rest offset of each joint from its parent, any one unit.
        end_offsets: (J, 3) End Site offsets in that unit, or None.
        name: the clip, for messages ("" when unknown).
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    end_offsets: np.ndarray | None = None
    name: str = ""

    def label(self) -> str:
        """How messages name it: the clip, else its first joints."""
        return self.name or f"the skeleton of {', '.join(self.names[:3])}, ..."

    @classmethod
    def of_motion(cls, motion: Motion) -> SourceSkeleton:
        return cls(motion.joint_names, motion.parents, motion.offsets, motion.end_offsets, motion.name)


# --------------------------------------------------------------------------
# names
# --------------------------------------------------------------------------

_SIDE_PREFIX = re.compile(r"^(left|right)(?=.)", re.IGNORECASE)
_SIDE_SUFFIX = re.compile(r"(?<=.)(left|right)$", re.IGNORECASE)
_LETTER_PREFIX = re.compile(r"^([lr])[_.\-]", re.IGNORECASE)
_LETTER_SUFFIX = re.compile(r"[_.\-]([lr])$", re.IGNORECASE)
_GLUED_PREFIX = re.compile(r"^([LRlr])(?=[A-Za-z])")
_GLUED_SUFFIX = re.compile(r"(?<=[a-z])([LR])$")
_SIDE_TOKENS = frozenset({"left", "right", "l", "r"})
_JOINT_AFFIX = re.compile(r"^(?:joint|jnt)(?=.)|(?<=.)(?:joint|jnt)$")


def body_word(name: str) -> str:
    """``name`` lowercased without digits, separators or a leading/trailing "joint"."""
    return _JOINT_AFFIX.sub("", re.sub(r"[^a-z]", "", name.lower()))


def split_side(name: str) -> tuple[str | None, str]:
    """(side "l"/"r"/None, body word) of a joint name without its namespace.

    Spelled-out sides and sides set off by a separator are read anywhere at
    the ends; a bare L/R glued to the name only when the rest is a known body
    word, so that "lhand" is left but "lowerback" central.
    """
    for pattern in (_SIDE_PREFIX, _LETTER_PREFIX):
        m = pattern.match(name)
        if m and body_word(name[m.end():]):
            return m.group(1)[0].lower(), body_word(name[m.end():])
    for pattern in (_LETTER_SUFFIX, _SIDE_SUFFIX):
        m = pattern.search(name)
        if m and body_word(name[:m.start()]):
            return m.group(1)[0].lower(), body_word(name[:m.start()])
    m = _GLUED_PREFIX.match(name)
    if m and body_word(name[1:]) in KNOWN_WORDS:
        return m.group(1).lower(), body_word(name[1:])
    m = _GLUED_SUFFIX.search(name)
    if m and body_word(name[:-1]) in KNOWN_WORDS:
        return m.group(1).lower(), body_word(name[:-1])
    return None, body_word(name)


def strip_namespaces(names: tuple[str, ...] | list[str], parents: tuple[int, ...] | list[int]) -> list[str]:
    """Names without a namespace (up to the last ":") and without a prefix
    ending in "_" that every joint but the root shares ("Character1_"), unless
    that prefix is a side ("left_" on a one-leg skeleton)."""
    bare = [n.rsplit(":", 1)[-1] for n in names]
    rest = [n for n, p in zip(bare, parents) if p >= 0]
    if len(rest) < 2:
        return bare
    common = os.path.commonprefix(rest)
    prefix = common[: common.rfind("_") + 1]
    if not prefix or body_word(prefix) in _SIDE_TOKENS or any(len(n) == len(prefix) for n in rest):
        return bare
    return [n[len(prefix):] if n.startswith(prefix) else n for n in bare]


# --------------------------------------------------------------------------
# the tree
# --------------------------------------------------------------------------


class _Tree:
    """Children, bone lengths, the longest way below each joint, and the
    zero-length tolerance of a :class:`SourceSkeleton`."""

    def __init__(self, skeleton: SourceSkeleton):
        self.parents = skeleton.parents
        n = len(skeleton.names)
        self.children: list[list[int]] = [[] for _ in range(n)]
        roots = []
        for j, p in enumerate(skeleton.parents):
            (self.children[p] if p >= 0 else roots).append(j)
        if len(roots) != 1:
            raise ValueError(f"{skeleton.label()}: a skeleton needs exactly one root joint, it has {len(roots)}")
        self.root = roots[0]
        self.bone = np.linalg.norm(np.asarray(skeleton.offsets, dtype=float), axis=-1)
        ends = skeleton.end_offsets
        end = np.zeros(n) if ends is None else np.linalg.norm(np.asarray(ends, dtype=float), axis=-1)
        self.order = self._parents_first()
        reach_from_root = np.zeros(n)
        for j in self.order[1:]:
            reach_from_root[j] = reach_from_root[self.parents[j]] + self.bone[j]
        self.tolerance = COLOCATED_FRACTION * float(reach_from_root.max(initial=0.0))
        self.below = end.copy()  # longest way from each joint down to a tip
        for j in reversed(self.order):
            for c in self.children[j]:
                self.below[j] = max(self.below[j], self.bone[c] + self.below[c])

    def _parents_first(self) -> list[int]:
        order, stack = [], [self.root]
        while stack:
            j = stack.pop()
            order.append(j)
            stack.extend(reversed(self.children[j]))
        return order

    def ancestors(self, j: int) -> list[int]:
        """``j``, its parent, ..., the root."""
        out = [j]
        while self.parents[out[-1]] >= 0:
            out.append(self.parents[out[-1]])
        return out

    def common_ancestor(self, a: int, b: int) -> int:
        up = set(self.ancestors(a))
        return next(j for j in self.ancestors(b) if j in up)

    def path_down(self, top: int, bottom: int) -> list[int]:
        """``top`` ... ``bottom`` (``top`` an ancestor of ``bottom``)."""
        up = self.ancestors(bottom)
        return up[: up.index(top) + 1][::-1]

    def longest_chain(self, top: int) -> list[int]:
        """``top`` and, at each joint, the child with the longest way below."""
        chain = [top]
        while self.children[chain[-1]]:
            chain.append(max(self.children[chain[-1]], key=lambda c: self.bone[c] + self.below[c]))
        return chain

    def places(self, chain: list[int]) -> list[list[int]]:
        """``chain`` cut where a bone is longer than the zero-length tolerance."""
        out = [[chain[0]]]
        for j in chain[1:]:
            if self.bone[j] <= self.tolerance:
                out[-1].append(j)
            else:
                out.append([j])
        return out


@dataclass(frozen=True)
class _Limb:
    top: int
    side: str
    kind: str
    votes: int


def _limbs(tree: _Tree, sides: list[str | None], words: list[str]) -> dict[tuple[str, str], _Limb]:
    """The best leg and arm of each side, by (side, kind)."""
    best: dict[tuple[str, str], _Limb] = {}
    for j in tree.order:
        p = tree.parents[j]
        if sides[j] is None or p < 0 or sides[p] is not None:
            continue
        sub = _subtree(tree, j)
        legs = sum(words[k] in LEG_WORDS for k in sub)
        arms = sum(words[k] in ARM_WORDS for k in sub)
        if legs == arms:
            continue
        limb = _Limb(j, sides[j], "leg" if legs > arms else "arm", max(legs, arms))
        key = (limb.side, limb.kind)
        if key not in best or limb.votes > best[key].votes:
            best[key] = limb
    return best


def _subtree(tree: _Tree, top: int) -> list[int]:
    out, stack = [], [top]
    while stack:
        j = stack.pop()
        out.append(j)
        stack.extend(tree.children[j])
    return out


# --------------------------------------------------------------------------
# assigning roles to places
# --------------------------------------------------------------------------


def _place_words(place: list[int], words: list[str]) -> set[str]:
    return {words[j] for j in place}


def _role_score(role: str, required: bool, place_words: set[str]) -> int:
    if place_words & SYNONYMS[role]:
        return _SCORE_NAMED[required]
    if not place_words & KNOWN_WORDS:
        return _SCORE_BY_DEPTH[required]
    return 0


def assign_in_chain_order(roles: list[tuple[str, bool]], place_words: list[set[str]]) -> dict[str, int]:
    """Role -> place index: roles (name, required) in chain order onto places
    in chain order, each place once, maximising the summed scores (a place
    named for the role, else one with no known word by depth); ties go to
    the earlier places. Dynamic programming over (role, place)."""
    R, M = len(roles), len(place_words)
    best = np.zeros((R + 1, M + 1), dtype=np.int64)
    for i in range(R - 1, -1, -1):
        for k in range(M - 1, -1, -1):
            s = _role_score(*roles[i], place_words[k])
            take = s + best[i + 1, k + 1] if s > 0 else -1
            best[i, k] = max(take, best[i, k + 1], best[i + 1, k])
    out: dict[str, int] = {}
    i = k = 0
    while i < R and k < M:
        s = _role_score(*roles[i], place_words[k])
        if s > 0 and s + best[i + 1, k + 1] == best[i, k]:
            out[roles[i][0]] = k
            i, k = i + 1, k + 1
        elif best[i, k + 1] == best[i, k]:
            k += 1
        else:
            i += 1
    return out


def _first_long_bone(tree: _Tree, places: list[list[int]]) -> int | None:
    """Index of the first place after the attachment whose bone (to the next
    place) is long (:data:`LONG_BONE_FRACTION` of the chain's longest)."""
    bones = [tree.bone[places[k + 1][0]] if k + 1 < len(places) else 0.0 for k in range(len(places))]
    longest = max(bones[1:], default=0.0)
    if longest <= 0:
        return None
    return next(k for k in range(1, len(places)) if bones[k] >= LONG_BONE_FRACTION * longest)


# --------------------------------------------------------------------------
# the automatic map
# --------------------------------------------------------------------------


def auto_joint_map(skeleton: SourceSkeleton | Motion) -> dict[str, str]:
    """egograph joint -> source joint by names and topology (module
    docstring); joints it finds no place for are left out."""
    if isinstance(skeleton, Motion):
        skeleton = SourceSkeleton.of_motion(skeleton)
    tree = _Tree(skeleton)
    sides, words = zip(*(split_side(n) for n in strip_namespaces(skeleton.names, skeleton.parents)))
    sides, words = list(sides), list(words)
    limbs = _limbs(tree, sides, words)
    legs = [limbs[(s, "leg")] for s in "lr" if (s, "leg") in limbs]
    arms = [limbs[(s, "arm")] for s in "lr" if (s, "arm") in limbs]
    pelvis, head = _pelvis_and_head(tree, sides, words, legs)
    out = {"pelvis": pelvis}
    out.update(_spine_map(tree, words, pelvis, head, arms))
    for leg in legs:
        out.update(_leg_map(tree, words, leg))
    for arm in arms:
        out.update(_arm_map(tree, words, arm))
    return {joint: skeleton.names[out[joint]] for joint in sk.JOINTS if joint in out}


def _pelvis_and_head(tree: _Tree, sides: list[str | None], words: list[str], legs: list[_Limb]) -> tuple[int, int | None]:
    """The pelvis (the joint the legs branch from, and an ancestor of the
    head) and the head (the shallowest central joint called head, or None)."""
    pelvis = tree.root
    if legs:
        pelvis = tree.parents[legs[0].top]
        for leg in legs[1:]:
            pelvis = tree.common_ancestor(pelvis, tree.parents[leg.top])
    heads = [j for j in tree.order if words[j] in HEAD_WORDS and sides[j] is None]
    head = min(heads, key=lambda j: len(tree.ancestors(j))) if heads else None
    if head is not None:
        pelvis = tree.common_ancestor(pelvis, head)
    return pelvis, head


def _spine_map(tree: _Tree, words: list[str], pelvis: int, head: int | None, arms: list[_Limb]) -> dict[str, int]:
    """pelvis .. head: spine1-3 (chest = where the arms branch), neck, head."""
    attaches = [tree.parents[a.top] for a in arms]
    if head is not None:
        end = head
    elif attaches:
        end = max(attaches, key=lambda j: len(tree.ancestors(j)))
        if pelvis not in tree.ancestors(end):
            return {}
    else:
        return {}
    path = tree.path_down(pelvis, end)
    places = tree.places(path)
    place_of = {j: k for k, place in enumerate(places) for j in place}
    head_k = len(places) - 1 if head is not None else None
    chest = None
    for a in attaches:
        on_path = next((j for j in tree.ancestors(a) if j in place_of), None)
        if on_path is not None and place_of[on_path] > 0:
            chest = max(chest or 0, place_of[on_path])
    if chest is not None and head_k is not None and chest >= head_k:
        chest = None
    neck = None
    if chest is not None:
        chest_words = _place_words(places[chest], words)
        if chest_words & NECK_WORDS and not chest_words & SPINE_WORDS:
            neck, chest = chest, (chest - 1 if chest > 1 else None)
        elif head_k is not None and chest + 1 < head_k:
            neck = chest + 1
    elif head_k is not None:
        neck = next((k for k in range(head_k - 1, 0, -1) if _place_words(places[k], words) & NECK_WORDS), None)
    out: dict[str, int] = {}
    below = next(k for k in (chest, neck, head_k, len(places)) if k is not None)
    between = list(range(1, below))  # spine places above the pelvis, below the chest
    for joint, k in zip(("spine1", "spine2"), between):
        out[joint] = places[k][-1]
    if chest is not None:
        out["spine3"] = places[chest][-1]
    elif len(between) >= 3:
        out["spine3"] = places[between[-1]][-1]
    if neck is not None:
        out["neck"] = places[neck][-1]
    if head is not None:
        out["head"] = head
    return out


def _leg_map(tree: _Tree, words: list[str], leg: _Limb) -> dict[str, int]:
    """hip (first long bone), then knee, ankle, foot in chain order."""
    places = tree.places([tree.parents[leg.top]] + tree.longest_chain(leg.top))
    hip = _first_long_bone(tree, places)
    start = 1 if hip is None else hip + 1
    roles = [(r, f"{leg.side}_{r}" in REQUIRED_JOINTS) for r in LEG_ROLES[1:]]
    if hip is None:
        roles = [("hip", True)] + roles
    chosen = assign_in_chain_order(roles, [_place_words(p, words) for p in places[start:]])
    out = {f"{leg.side}_{r}": places[start + k][-1] for r, k in chosen.items()}
    if hip is not None:
        out[f"{leg.side}_hip"] = places[hip][-1]
    return out


def _arm_map(tree: _Tree, words: list[str], arm: _Limb) -> dict[str, int]:
    """collar, shoulder, elbow, wrist, hand in chain order after the attachment."""
    places = tree.places([tree.parents[arm.top]] + tree.longest_chain(arm.top))
    roles = [(r, f"{arm.side}_{r}" in REQUIRED_JOINTS) for r in ARM_ROLES]
    chosen = assign_in_chain_order(roles, [_place_words(p, words) for p in places[1:]])
    return {f"{arm.side}_{r}": places[1 + k][-1] for r, k in chosen.items()}


def _missing_message(skeleton: SourceSkeleton, joint_map: dict[str, str], after: str) -> str | None:
    missing = [j for j in REQUIRED_JOINTS if j not in joint_map]
    if not missing:
        return None
    return (
        f"{skeleton.label()}: {after} no source joint for egograph joint(s) {', '.join(missing)}; "
        f"the source joints are: {', '.join(skeleton.names)}. Give them with --joint-map map.yaml "
        f"(a YAML mapping 'egograph_joint: source_joint')"
    )


def _family_from_map(joint_map: dict[str, str], kind: str, origin: str, base: SkeletonFamily | None = None) -> SkeletonFamily:
    """A registered family for ``joint_map``, named ``kind-<digest of the map>``;
    from ``base`` it keeps the axis conventions of segments still on its joints."""
    digest = hashlib.sha1(repr(sorted(joint_map.items())).encode("utf-8")).hexdigest()[:8]
    feet = tuple(joint_map[j] for j in ("l_ankle", "r_ankle", "l_foot", "r_foot") if j in joint_map)
    axes = {}
    canonical = False
    if base is not None:
        axes = {seg: spec for seg, spec in base.segment_axes.items()
                if base.joint_map.get(sk.JOINTS[sk.SEGMENT_INDEX[seg]]) == joint_map.get(sk.JOINTS[sk.SEGMENT_INDEX[seg]])}
        canonical = base.canonical_frames and base.joint_map == joint_map
    return register_family(SkeletonFamily(
        name=f"{kind}-{digest}", joint_map=dict(joint_map), foot_joints=feet,
        canonical_frames=canonical, segment_axes=axes, origin=origin,
    ))


def auto_family(skeleton: SourceSkeleton | Motion) -> SkeletonFamily:
    """The automatic family of ``skeleton`` (module docstring), registered so
    that :func:`egograph.io.skeletons.family_by_name` finds it.

    Raises:
        UnmappableSkeleton: an egograph joint of :data:`REQUIRED_JOINTS`
            found no source joint; the message names those joints and lists
            every source joint.
    """
    if isinstance(skeleton, Motion):
        skeleton = SourceSkeleton.of_motion(skeleton)
    joint_map = auto_joint_map(skeleton)
    problem = _missing_message(
        skeleton, joint_map, f"the skeleton matches no known family ({', '.join(sorted(FAMILIES))}) and by "
                             "names and topology there is"
    )
    if problem:
        raise UnmappableSkeleton(problem)
    family = _family_from_map(joint_map, "auto", "automatic, by joint names and the tree's topology")
    log.info("%s: no known skeleton family; mapped automatically as %s", skeleton.label(), family.name)
    log.debug("%s: joint map %s", family.name, joint_map)
    return family


# --------------------------------------------------------------------------
# user joint maps
# --------------------------------------------------------------------------


def load_joint_map(path: str | os.PathLike) -> dict[str, str | None]:
    """A joint-map YAML file: egograph joint -> source joint name, or null
    (leave the joint to retargeting). Unknown egograph joints are refused
    with the valid ones (and the closest as a hint): a misspelt key would
    otherwise be a map the user believes in and egograph ignores."""
    from egograph.yaml_config import closest_hint, load_yaml

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"joint map {path} not found")
    tree = load_yaml(path, ValueError)
    if not isinstance(tree, dict) or not tree:
        raise ValueError(f"{path}: a joint map is a YAML mapping 'egograph_joint: source_joint', got {type(tree).__name__}")
    out: dict[str, str | None] = {}
    for joint, source in tree.items():
        if joint not in sk.JOINT_INDEX:
            raise ValueError(
                f"{path}: {joint!r} is not an egograph joint{closest_hint(joint, set(sk.JOINTS))}; "
                f"egograph joints: {', '.join(sk.JOINTS)}"
            )
        if source is not None and (not isinstance(source, str) or not source):
            raise ValueError(f"{path}: {joint}: expected a source joint name or null, got {source!r}")
        out[joint] = source
    return out


def mapped_family(skeleton: SourceSkeleton | Motion, overrides: dict[str, str | None], source: str = "--joint-map") -> SkeletonFamily:
    """The family of ``skeleton`` with the user's ``overrides`` (from
    :func:`load_joint_map`) laid over its table map, or over its automatic
    map where no table fits; registered.

    Raises:
        ValueError: a source joint the skeleton does not have (the message
            lists its joints), one source joint given to two egograph joints
            (a zero-length bone), or required joints still missing.
    """
    from egograph.yaml_config import closest_hint

    if isinstance(skeleton, Motion):
        skeleton = SourceSkeleton.of_motion(skeleton)
    names = set(skeleton.names)
    for joint, src in overrides.items():
        if src is not None and src not in names:
            raise ValueError(
                f"{source}: {joint}: {src!r} is not a joint of {skeleton.label()}{closest_hint(src, names)}; "
                f"its joints: {', '.join(skeleton.names)}"
            )
    base = known_family(skeleton.names)
    joint_map = dict(base.joint_map if base is not None else auto_joint_map(skeleton))
    for joint, src in overrides.items():
        if src is None:
            joint_map.pop(joint, None)
        else:
            joint_map[joint] = src
    joint_map = {j: joint_map[j] for j in sk.JOINTS if j in joint_map}
    users: dict[str, list[str]] = {}
    for joint, src in joint_map.items():
        users.setdefault(src, []).append(joint)
    shared = {src: js for src, js in users.items() if len(js) > 1}
    if shared:
        src, js = next(iter(shared.items()))
        raise ValueError(f"{source}: source joint {src!r} is given to {' and '.join(js)}; each egograph joint needs "
                         "its own (two at one place would make a zero-length bone)")
    problem = _missing_message(skeleton, joint_map, f"with {source} laid over the {'table ' + base.name if base else 'automatic'} map there is still")
    if problem:
        raise UnmappableSkeleton(problem)
    given = ", ".join(j for j in sk.JOINTS if j in overrides)
    origin = f"{given} from {source}, the rest from the {'table ' + base.name if base else 'automatic map (names and topology)'}"
    return _family_from_map(joint_map, "joint-map", origin, base)


def bvh_skeleton(path: str | os.PathLike) -> SourceSkeleton:
    """The tree of a BVH file from its HIERARCHY alone (file units), read by
    :mod:`egograph.io.bvh`'s parser: a joint map must be checked against the
    skeleton before the motion is read with it."""
    from egograph.io.bvh import BvhError, _Parser

    path = Path(path)
    try:
        with open(path, encoding="utf-8", errors="strict") as f:
            parser = _Parser(f, str(path))
            parser.expect("HIERARCHY")
            parser.expect("ROOT")
            parser.joint(-1, 1)
    except UnicodeDecodeError as exc:
        raise BvhError(f"{path}: not a text BVH file ({exc})") from None
    joints = parser.joints
    end = np.stack([j.end_offset if j.end_offset is not None else np.zeros(3) for j in joints])
    return SourceSkeleton(tuple(j.name for j in joints), tuple(j.parent for j in joints),
                          np.stack([j.offset for j in joints]), end, path.stem)


def format_joint_map(family: SkeletonFamily, source_names: tuple[str, ...] | list[str]) -> str:
    """The table ``--show-map`` prints: family and origin, one line per
    egograph joint with its source joint (or how retargeting places it), and
    the source joints left unused."""
    width = len("egograph joint") + 2
    lines = [f"joint map: family {family.name} ({family.origin})", f"  {'egograph joint':<{width}}source joint"]
    for joint in sk.JOINTS:
        src = family.joint_map.get(joint)
        lines.append(f"  {joint:<{width}}{src if src is not None else '-  (none: placed by retargeting)'}")
    used = set(family.joint_map.values())
    unused = [n for n in source_names if n not in used]
    lines.append(f"source joints not used: {', '.join(unused) if unused else 'none'}")
    return "\n".join(lines)
