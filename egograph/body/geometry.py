"""Collision geometry of the body: segment axes, capsules, feet, ray tests.

::

    segment frame j (world-aligned at rest)
        origin = joint j ----- long axis ----> distal end (primary child joint,
        |                                      or a documented end length)
        capsule: p0 --------- p1, radius r     (cylinder + hemispherical caps)

    left foot, side view (x right, z up)      left foot, top view (x up, y left)
              ankle o                                           o toe
                    | '.                       lateral ball o---+---o medial ball
                    |   'o ball joint                           |
        heel o------+----o------o toe  (sole)             ankle +
                        ball                                    o heel

All points and vectors are in a segment's own frame [m] unless a name says
world. Lengths that the skeleton does not carry (head top, fingers, toes,
the foot below the ankle) are template values scaled by :func:`body_scale`.

The vectorised tests (:func:`ray_hits_capsules`,
:func:`point_capsule_signed_distance`) take world points for many frames at
once; :func:`world_capsules` places a body's capsules for a
:class:`~egograph.body.model.Kinematics`.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from egograph import lie
from egograph.body import skeleton as sk

if TYPE_CHECKING:
    from egograph.body.model import BodyModel, Kinematics

log = logging.getLogger(__name__)

# ------------------------------------------------------------------ shape constants
# Template values [m] at skeleton.TEMPLATE_HEIGHT, scaled by body_scale().

TEMPLATE_FINGER_LENGTH = 0.09
"""Knuckles (``*_hand`` joint) to fingertip, along the wrist-to-knuckles direction."""

TEMPLATE_TOE_LENGTH = 0.06
"""Ball of the foot (``*_foot`` joint) to toe tip, horizontal (toes lie flat at rest)."""

TEMPLATE_HEEL_BEHIND_ANKLE = 0.06
"""Heel contact point behind the ankle joint, horizontal. With the 0.13 m
ankle-to-ball run and :data:`TEMPLATE_TOE_LENGTH` it gives a 0.25 m foot
(about 0.14 of stature) with the ankle at a quarter of the foot length."""

TEMPLATE_ANKLE_ABOVE_SOLE = 0.08
"""Ankle joint above the sole, as :attr:`BodyModel.height` assumes."""

TEMPLATE_BALL_ABOVE_SOLE = 0.02
"""Least height of the ball (metatarsophalangeal) joint above the sole."""

TEMPLATE_BALL_HALF_WIDTH = 0.045
"""Half the foot width at the ball (medial and lateral ball points)."""

SOLE_POINT_NAMES: tuple[str, ...] = ("heel", "ball_medial", "ball_lateral", "toe")
"""Order of :attr:`FootGeometry.sole_points`."""

_END_LENGTHS: dict[str, float] = {
    "head": sk.HEAD_TOP_ABOVE_HEAD_JOINT,
    "l_fingers": TEMPLATE_FINGER_LENGTH,
    "r_fingers": TEMPLATE_FINGER_LENGTH,
    "l_toes": TEMPLATE_TOE_LENGTH,
    "r_toes": TEMPLATE_TOE_LENGTH,
}
"""Template length [m] of each end segment (no primary child). Each continues
its incoming bone's direction; the toes only its horizontal part."""

_FLAT_END_SEGMENTS = frozenset({"l_toes", "r_toes"})

_TEMPLATE_BONE_LENGTH_SUM = float(sk.lengths_of(sk.template_offsets()).sum())


def body_scale(offsets: np.ndarray) -> float:
    """Size of a body relative to the template [1]: its summed bone lengths
    over the template's (exactly ``height / TEMPLATE_HEIGHT`` for
    ``template_offsets(height)``)."""
    return float(sk.lengths_of(offsets).sum() / _TEMPLATE_BONE_LENGTH_SUM)


def segment_axes(offsets: np.ndarray) -> np.ndarray:
    """(24, 3) long axis [m] of every segment, in its own frame.

    The vector from the segment origin (joint j) to its distal end: the
    primary child's rest offset, or for an end segment (head, fingers, toes)
    its template length (:data:`_END_LENGTHS`, scaled by :func:`body_scale`)
    along the direction of its incoming bone (toes: that direction's
    horizontal part, since the toes lie flat on the floor at rest).
    """
    offsets = np.asarray(offsets, dtype=float)
    axes = np.zeros((sk.NUM_JOINTS, 3))
    for s, child in sk.PRIMARY_CHILD.items():
        axes[s] = offsets[child]
    scale = body_scale(offsets)
    for name, length in _END_LENGTHS.items():
        s = sk.SEGMENT_INDEX[name]
        direction = offsets[s].copy()
        if name in _FLAT_END_SEGMENTS:
            direction[2] = 0.0
        norm = np.linalg.norm(direction)
        if norm < 1e-9:
            raise ValueError(f"cannot orient end segment {name!r}: incoming bone {offsets[s]} has no usable direction")
        axes[s] = direction / norm * length * scale
    return axes


# ------------------------------------------------------------------ capsules

DEFAULT_CAPSULE_RADII: dict[str, float] = {
    "torso": 0.15,
    "upper_arm": 0.05,
    "forearm": 0.04,
    "thigh": 0.08,
    "shank": 0.06,
    "head": 0.10,
    "hand": 0.04,
}
"""Capsule radius [m] per radius group: the egovip profile's
``detections.capsule_radius`` defaults, plus ``hand``."""

CAPSULE_SEGMENTS: dict[str, tuple[str, bool, bool]] = {
    # segment:       (radius group, cap ends at the origin, cap ends at the distal end)
    "pelvis":        ("torso", False, False),
    "lower_spine":   ("torso", False, False),
    "mid_spine":     ("torso", False, False),
    "upper_chest":   ("torso", False, True),   # top cap at the neck joint, not over the head
    "head":          ("head", True, True),     # skull base to vertex
    "l_upper_arm":   ("upper_arm", False, False),
    "r_upper_arm":   ("upper_arm", False, False),
    "l_forearm":     ("forearm", False, False),
    "r_forearm":     ("forearm", False, False),
    "l_hand":        ("hand", False, False),
    "r_hand":        ("hand", False, False),
    "l_thigh":       ("thigh", False, False),
    "r_thigh":       ("thigh", False, False),
    "l_shank":       ("shank", False, False),
    "r_shank":       ("shank", False, False),
}
"""The segments that carry a capsule along their long axis
(:func:`segment_axes`), in capsule order. By default the axis endpoints sit
at the joints and the caps overlap the neighbours; where a flag is set the
endpoint is pulled in by the radius so the cap ends at that joint/end."""


@dataclass(frozen=True, eq=False)
class Capsule:
    """A capsule fixed on a segment: points within ``radius`` [m] of the
    segment from ``p0`` to ``p1`` ((3,) [m], in the segment's frame)."""

    segment: int
    p0: np.ndarray
    p1: np.ndarray
    radius: float

    def __post_init__(self) -> None:
        for name in ("p0", "p1"):
            v = np.array(getattr(self, name), dtype=float)
            if v.shape != (3,):
                raise ValueError(f"Capsule.{name} must have shape (3,), got {v.shape}")
            v.setflags(write=False)
            object.__setattr__(self, name, v)
        if not self.radius > 0:
            raise ValueError(f"Capsule.radius must be positive, got {self.radius}")


def body_capsules(body: BodyModel, radii: Mapping[str, float] | None = None) -> tuple[Capsule, ...]:
    """Collision capsules of ``body``, one per segment of :data:`CAPSULE_SEGMENTS`.

    Args:
        body: the body (its rest offsets set the capsule lengths).
        radii: radius [m] per group, overriding :data:`DEFAULT_CAPSULE_RADII`
            (a profile's ``detections.capsule_radius`` can be passed as is).
    """
    r = dict(DEFAULT_CAPSULE_RADII)
    if radii is not None:
        unknown = set(radii) - set(DEFAULT_CAPSULE_RADII)
        if unknown:
            known = sorted(DEFAULT_CAPSULE_RADII)
            raise ValueError(f"unknown capsule radius groups {sorted(unknown)}; known: {known}")
        r.update({k: float(v) for k, v in radii.items()})
    axes = segment_axes(body.offsets)
    capsules = []
    for name, (group, inset_origin, inset_end) in CAPSULE_SEGMENTS.items():
        s = sk.SEGMENT_INDEX[name]
        length = float(np.linalg.norm(axes[s]))
        unit = axes[s] / length
        inset = min(r[group], length / max(inset_origin + inset_end, 1))
        p0 = unit * (inset if inset_origin else 0.0)
        p1 = unit * (length - inset if inset_end else length)
        capsules.append(Capsule(s, p0, p1, r[group]))
    return tuple(capsules)


def world_capsules(capsules: tuple[Capsule, ...], kin: Kinematics) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World endpoints of ``capsules`` in every frame of ``kin``.

    Returns:
        a, b: (N, C, 3) world endpoints [m]; radii: (C,) [m].
    """
    segments = np.array([c.segment for c in capsules])
    a = kin.points(segments, np.stack([c.p0 for c in capsules]))
    b = kin.points(segments, np.stack([c.p1 for c in capsules]))
    return a, b, np.array([c.radius for c in capsules])


def adjacent_exclusion(capsules: tuple[Capsule, ...], joints: np.ndarray) -> np.ndarray:
    """(P, C) bool: capsule c lies on one of the two segments adjacent to
    joint ``joints[p]`` (the one starting there and its parent), which the
    egovip profile never counts as occluding a keypoint at that joint."""
    joints = np.asarray(joints)
    segments = np.array([c.segment for c in capsules])
    parents = np.array(sk.PARENTS)[joints]
    return (segments[None, :] == joints[:, None]) | (segments[None, :] == parents[:, None])


# ------------------------------------------------------------------ feet


@dataclass(frozen=True, eq=False)
class FootGeometry:
    """Contact geometry of one foot, in the foot segment's frame [m].

    Attributes:
        segment: the foot segment (``l_foot`` or ``r_foot``).
        sole_points: (4, 3) heel, medial ball, lateral ball and toe tip
            (:data:`SOLE_POINT_NAMES`), all on the sole plane.
        box_center, box_half_extents: (3,) axis-aligned box in the foot frame
            spanning the sole points up to the ankle joint's height.
    """

    segment: int
    sole_points: np.ndarray
    box_center: np.ndarray
    box_half_extents: np.ndarray

    def __post_init__(self) -> None:
        for name in ("sole_points", "box_center", "box_half_extents"):
            v = np.array(getattr(self, name), dtype=float)
            v.setflags(write=False)
            object.__setattr__(self, name, v)


def foot_geometry(body: BodyModel) -> tuple[FootGeometry, FootGeometry]:
    """(left, right) foot geometry of ``body``, derived from its ankle-to-ball offset.

    Assumptions (template values scaled by :func:`body_scale`):

    * the sole is a plane parallel to the foot frame's xy plane (the floor at
      rest), :data:`TEMPLATE_ANKLE_ABOVE_SOLE` below the ankle, or lower when
      needed to keep the ball joint :data:`TEMPLATE_BALL_ABOVE_SOLE` above it;
    * "forward" is the horizontal part of the ankle-to-ball bone;
    * the heel point lies :data:`TEMPLATE_HEEL_BEHIND_ANKLE` behind the ankle;
    * the medial and lateral ball points lie under the ball joint,
      :data:`TEMPLATE_BALL_HALF_WIDTH` to either side (the oblique
      metatarsal line is ignored);
    * the toe tip lies under the end of the toes segment
      (:func:`segment_axes`), rigid with the foot.
    """
    offsets = np.ascontiguousarray(body.offsets, dtype=float)
    return _foot_geometry(offsets.tobytes(), offsets.shape)


@lru_cache(maxsize=64)
def _foot_geometry(offsets_bytes: bytes, shape: tuple[int, ...]) -> tuple[FootGeometry, FootGeometry]:
    """:func:`foot_geometry` of the body offsets given as bytes: the solvers
    ask for the same body's feet on every linearisation (the stream's
    update: twice per relinearisation), and its arrays are read-only."""
    offsets = np.frombuffer(offsets_bytes).reshape(shape)
    scale = body_scale(offsets)
    axes = segment_axes(offsets)
    up = np.array([0.0, 0.0, 1.0])
    feet = []
    for side, outward in (("l", 1.0), ("r", -1.0)):
        foot = sk.SEGMENT_INDEX[f"{side}_foot"]
        ball = offsets[sk.JOINT_INDEX[f"{side}_foot"]]
        toes = axes[sk.SEGMENT_INDEX[f"{side}_toes"]]
        forward = toes / np.linalg.norm(toes)
        lateral = outward * lie.cross(up, forward)
        depth = max(TEMPLATE_ANKLE_ABOVE_SOLE * scale, -ball[2] + TEMPLATE_BALL_ABOVE_SOLE * scale)
        ball_sole = np.array([ball[0], ball[1], -depth])
        half_width = TEMPLATE_BALL_HALF_WIDTH * scale
        sole = np.stack([
            -TEMPLATE_HEEL_BEHIND_ANKLE * scale * forward - depth * up,
            ball_sole - half_width * lateral,
            ball_sole + half_width * lateral,
            ball_sole + toes,
        ])
        corners = np.concatenate([sole, sole * np.array([1.0, 1.0, 0.0])])
        lo, hi = corners.min(axis=0), corners.max(axis=0)
        feet.append(FootGeometry(foot, sole, (lo + hi) / 2.0, (hi - lo) / 2.0))
    return feet[0], feet[1]


def rest_pose_root_height(body: BodyModel) -> float:
    """Pelvis height [m] at which the rest pose's lowest sole point touches z = 0."""
    p = body.rest_joint_positions()
    lowest = min(float((p[f.segment, 2] + f.sole_points[:, 2]).min()) for f in foot_geometry(body))
    return -lowest


# ------------------------------------------------------------------ vectorised tests

_EPS = 1e-18  # squared length [m^2] below which a segment counts as a point


def _dot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.einsum("...i,...i->...", x, y)


def point_capsule_signed_distance(
    points: np.ndarray, a: np.ndarray, b: np.ndarray, radius: np.ndarray | float
) -> np.ndarray:
    """Signed distance [m] from ``points`` to capsules, negative inside.

    Args:
        points: (..., 3) [m]; a, b: (..., 3) capsule axis endpoints [m] in the
            same frame (``a == b`` is a sphere); radius: [m], broadcast
            against ``(...)``. All leading shapes broadcast.
    """
    points, a, b = (np.asarray(x, dtype=float) for x in (points, a, b))
    d = b - a
    dd = _dot(d, d)
    t = np.clip(_dot(points - a, d) / np.where(dd > _EPS, dd, 1.0), 0.0, 1.0)
    t = np.where(dd > _EPS, t, 0.0)
    closest = a + t[..., None] * d
    return np.linalg.norm(points - closest, axis=-1) - np.asarray(radius, dtype=float)


def _segment_segment_sq_distance(p: np.ndarray, q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Squared distance [m^2] between segments p-q and a-b, (..., 3) broadcast.

    Closest points of two segments (Ericson, Real-Time Collision Detection,
    5.1.9), branch-free: the unconstrained line-line solution clamped to the
    first segment, then the second parameter clamped and the first
    recomputed; parallel and point-like segments handled.
    """
    d1 = q - p
    d2 = b - a
    r = p - a
    A = _dot(d1, d1)
    E = _dot(d2, d2)
    F = _dot(d2, r)
    C = _dot(d1, r)
    B = _dot(d1, d2)
    p_point = A <= _EPS
    a_point = E <= _EPS
    A_safe = np.where(p_point, 1.0, A)
    E_safe = np.where(a_point, 1.0, E)
    denom = A * E - B * B
    parallel = denom <= 1e-12 * A * E
    s = np.where(parallel, 0.0, np.clip((B * F - C * E) / np.where(parallel, 1.0, denom), 0.0, 1.0))
    t = (B * s + F) / E_safe
    s_at_t0 = np.clip(-C / A_safe, 0.0, 1.0)
    s_at_t1 = np.clip((B - C) / A_safe, 0.0, 1.0)
    s = np.where(t < 0.0, s_at_t0, np.where(t > 1.0, s_at_t1, s))
    t = np.clip(t, 0.0, 1.0)
    # point-like segments: the closest point of the other segment to the point
    t = np.where(p_point, np.clip(F / E_safe, 0.0, 1.0), t)
    s = np.where(p_point, 0.0, s)
    s = np.where(a_point, np.where(p_point, 0.0, s_at_t0), s)
    t = np.where(a_point, 0.0, t)
    diff = r + s[..., None] * d1 - t[..., None] * d2
    return _dot(diff, diff)


def ray_hits_capsules(
    origins: np.ndarray,
    targets: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    radii: np.ndarray,
    exclude: np.ndarray | None = None,
) -> np.ndarray:
    """(..., P) bool: the open segment from the origin to each target passes
    through the interior of a capsule that is not excluded for that target.

    Exact: the segment hits a capsule iff its distance to the capsule's axis
    segment is below the radius, so a tangent (grazing) ray does not hit, and
    a target inside a capsule is hit by it unless excluded. An origin inside
    a capsule hits it for every target (exclude the capsule it sits in), and
    so does a zero-length ray (target == origin) inside one.

    Args:
        origins: (..., 3) ray origins [m] (e.g. a camera centre per frame).
        targets: (..., P, 3) ray ends [m] (e.g. keypoints).
        a, b: (..., C, 3) capsule axis endpoints [m], same frame.
        radii: (C,) capsule radii [m].
        exclude: (P, C) bool, true where capsule c never occludes target p
            (see :func:`adjacent_exclusion`); default none excluded.
    """
    origins, targets, a, b = (np.asarray(x, dtype=float) for x in (origins, targets, a, b))
    radii = np.asarray(radii, dtype=float)
    d2 = _segment_segment_sq_distance(
        origins[..., None, None, :], targets[..., :, None, :], a[..., None, :, :], b[..., None, :, :]
    )
    hit = d2 < radii**2
    if exclude is not None:
        hit &= ~np.asarray(exclude, dtype=bool)
    return hit.any(axis=-1)
