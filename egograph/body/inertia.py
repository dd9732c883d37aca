"""Segment masses, centres of mass and inertia tensors from de Leva (1996).

::

    offsets (24, 3) --segment_axes--> long axis of each segment
                    --SEGMENT_SOURCES--> de Leva row, share of its mass
                    --> mass (24,) [kg], com (24, 3) [m], inertia (24, 3, 3) [kg m^2]

Source: P. de Leva, "Adjustments to Zatsiorsky-Seluyanov's segment inertia
parameters", J. Biomech. 29(9):1223-1230, 1996, Table 4, male. Lengths are
those of the egograph segments (:func:`egograph.body.geometry.segment_axes`),
not de Leva's landmark distances.

Radius-of-gyration columns. de Leva's "sagittal" and "transverse" radii are
read as the radii about the sagittal (antero-posterior) and the transverse
(medio-lateral) axis. The other reading (about the normals of those planes)
contradicts the body's shape: it would make the upper trunk, wider than it
is deep, turn more easily in the frontal plane than in the sagittal one, and
the head, deeper than it is wide, the reverse.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from egograph.body import skeleton as sk
from egograph.body.geometry import segment_axes

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DeLevaSegment:
    """One row of de Leva (1996) Table 4 (male).

    Attributes:
        mass_percent: segment mass, % of body mass (each side, for a limb).
        com_percent: centre of mass, % of the segment length from de Leva's
            origin: the cranial end for the head and trunk (``axial``), the
            proximal joint for a limb.
        radii_percent: radii of gyration about the sagittal
            (antero-posterior), transverse (medio-lateral) and longitudinal
            axes, % of the segment length.
        axial: head or trunk: one per body, origin at the top. An egograph
            axial segment's axis points up (joint to primary child), so its
            COM lies at (100 - com_percent) % of the axis.
    """

    mass_percent: float
    com_percent: float
    radii_percent: tuple[float, float, float]
    axial: bool


DE_LEVA_MALE: dict[str, DeLevaSegment] = {
    #                            mass %  COM %   r_sag  r_trans r_long  axial
    "head_neck":   DeLevaSegment(6.94,  50.02, (30.3, 31.5, 26.1), True),   # VERT-CERV
    "upper_trunk": DeLevaSegment(15.96, 50.66, (50.5, 32.0, 46.5), True),   # CERV-XYPH
    "mid_trunk":   DeLevaSegment(16.33, 45.02, (48.2, 38.3, 46.8), True),   # XYPH-OMPH
    "lower_trunk": DeLevaSegment(11.17, 61.15, (61.5, 55.1, 58.7), True),   # OMPH-MIDH
    "upper_arm":   DeLevaSegment(2.71,  57.72, (28.5, 26.9, 15.8), False),  # SJC-EJC
    "forearm":     DeLevaSegment(1.62,  45.74, (27.6, 26.5, 12.1), False),  # EJC-WJC
    "hand":        DeLevaSegment(0.61,  79.00, (62.8, 51.3, 40.1), False),  # WJC-MET3
    "thigh":       DeLevaSegment(14.16, 40.95, (32.9, 32.9, 14.9), False),  # HJC-KJC
    "shank":       DeLevaSegment(4.33,  44.59, (25.5, 24.9, 10.3), False),  # KJC-LMAL
    "foot":        DeLevaSegment(1.37,  44.15, (25.7, 24.5, 12.4), False),  # HEEL-TTIP
}
"""de Leva (1996) Table 4, male; the masses sum to 100 % (limbs counted twice)."""

SLENDER_ROD = DeLevaSegment(0.0, 50.0, (30.0, 30.0, 15.0), False)
"""Shape (not mass) of the small segments de Leva lacks: a uniform rod's
transverse radius is 1/sqrt(12) = 28.9 % of its length, rounded up for the
soft tissue around it; half that about its axis."""


@dataclass(frozen=True)
class SegmentSource:
    """Where an egograph segment's mass properties come from.

    Attributes:
        source: key of :data:`DE_LEVA_MALE` whose mass it takes a share of
            (the same side's row for a limb).
        fraction: fixed share of that row's mass, or None: the segments with
            None split what the fixed shares leave, in proportion to their
            lengths, and use the radii of the row at their summed length.
        shape: None to take COM and radii from ``source``, else
            ``"slender_rod"`` (:data:`SLENDER_ROD`).
    """

    source: str
    fraction: float | None = None
    shape: str | None = None


SEGMENT_SOURCES: dict[str, SegmentSource] = {
    "pelvis":      SegmentSource("lower_trunk"),
    "lower_spine": SegmentSource("mid_trunk"),          # mid trunk split by length
    "mid_spine":   SegmentSource("mid_trunk"),
    "upper_chest": SegmentSource("upper_trunk"),        # upper trunk less the clavicles
    "l_clavicle":  SegmentSource("upper_trunk", 0.03, "slender_rod"),
    "r_clavicle":  SegmentSource("upper_trunk", 0.03, "slender_rod"),
    "neck":        SegmentSource("head_neck"),          # head+neck split by length
    "head":        SegmentSource("head_neck"),
    "l_upper_arm": SegmentSource("upper_arm"),
    "r_upper_arm": SegmentSource("upper_arm"),
    "l_forearm":   SegmentSource("forearm"),
    "r_forearm":   SegmentSource("forearm"),
    "l_hand":      SegmentSource("hand"),               # hand less the fingers
    "r_hand":      SegmentSource("hand"),
    "l_fingers":   SegmentSource("hand", 0.02, "slender_rod"),
    "r_fingers":   SegmentSource("hand", 0.02, "slender_rod"),
    "l_thigh":     SegmentSource("thigh"),
    "r_thigh":     SegmentSource("thigh"),
    "l_shank":     SegmentSource("shank"),
    "r_shank":     SegmentSource("shank"),
    "l_foot":      SegmentSource("foot"),               # foot less the toes
    "r_foot":      SegmentSource("foot"),
    "l_toes":      SegmentSource("foot", 0.02, "slender_rod"),
    "r_toes":      SegmentSource("foot", 0.02, "slender_rod"),
}
"""The one mapping from de Leva's segments onto the 24 egograph segments.

Each clavicle takes 3 % of the upper trunk (0.48 % of body mass: the bony
shoulder girdle and a little muscle); fingers and toes take a token 2 % of
the hand and foot, whose de Leva COM and radii already include them.
"""


def _check_tables() -> None:
    total = sum(r.mass_percent * (1 if r.axial else 2) for r in DE_LEVA_MALE.values())
    if abs(total - 100.0) > 1e-9:
        raise AssertionError(f"de Leva masses sum to {total} %, not 100 %")
    if set(SEGMENT_SOURCES) != set(sk.SEGMENTS):
        raise AssertionError("SEGMENT_SOURCES must cover exactly the 24 segments")


_check_tables()

_SHAPES = {"slender_rod": SLENDER_ROD}


def _group(segment: str, src: SegmentSource) -> tuple[str, str]:
    """Key of the de Leva segment instance ``segment`` takes its mass from."""
    side = "" if DE_LEVA_MALE[src.source].axial else segment[:2]
    return (src.source, side)


def principal_frames(axes: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations whose columns are the antero-posterior,
    medio-lateral and longitudinal axes of segments with long ``axes`` (..., 3).

    Medio-lateral: y made orthogonal to the long axis (x instead when the
    long axis is within 26 deg of y, e.g. the clavicles); antero-posterior:
    medio-lateral x longitudinal.
    """
    axes = np.asarray(axes, dtype=float)
    e_long = axes / np.linalg.norm(axes, axis=-1, keepdims=True)
    near_y = np.abs(e_long[..., 1]) > 0.9
    ref = np.where(near_y[..., None], np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    e_ml = ref - np.sum(ref * e_long, axis=-1, keepdims=True) * e_long
    e_ml /= np.linalg.norm(e_ml, axis=-1, keepdims=True)
    e_ap = np.cross(e_ml, e_long)
    return np.stack([e_ap, e_ml, e_long], axis=-1)


def segment_inertias(offsets: np.ndarray, total_mass: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mass properties of the 24 segments of a body.

    Args:
        offsets: (24, 3) rest offsets [m] (see :mod:`egograph.body.skeleton`).
        total_mass: body mass [kg].

    Returns:
        mass: (24,) [kg], summing to ``total_mass``.
        com: (24, 3) centre of mass [m] in each segment's frame, on its long axis.
        inertia: (24, 3, 3) inertia tensor [kg m^2] about the COM, in the
            segment's frame.
    """
    if not total_mass > 0:
        raise ValueError(f"total_mass must be positive, got {total_mass}")
    axes = segment_axes(offsets)
    lengths = np.linalg.norm(axes, axis=-1)
    if np.any(lengths <= 0):
        raise ValueError("every segment needs a positive length")

    sources = [SEGMENT_SOURCES[name] for name in sk.SEGMENTS]
    groups = [_group(name, src) for name, src in zip(sk.SEGMENTS, sources)]
    shared = np.array([src.fraction is None for src in sources])
    fixed = np.array([src.fraction or 0.0 for src in sources])
    mass_fraction = np.empty(sk.NUM_JOINTS)  # of body mass [1]
    ref_length = lengths.copy()  # length the radii percentages refer to [m]
    for g in set(groups):
        members = np.array([gi == g for gi in groups])
        split = members & shared
        rest = 1.0 - fixed[members].sum()
        row_mass = DE_LEVA_MALE[g[0]].mass_percent / 100.0
        mass_fraction[members & ~shared] = row_mass * fixed[members & ~shared]
        mass_fraction[split] = row_mass * rest * lengths[split] / lengths[split].sum()
        ref_length[split] = lengths[split].sum()

    mass = total_mass * mass_fraction
    mass[np.argmax(mass)] += total_mass - mass.sum()  # exact total despite rounding

    shapes = [_SHAPES[src.shape] if src.shape else DE_LEVA_MALE[src.source] for src in sources]
    com_along = np.array([(100.0 - r.com_percent if r.axial else r.com_percent) / 100.0 for r in shapes])
    com = com_along[:, None] * axes
    radii = np.array([r.radii_percent for r in shapes]) / 100.0 * ref_length[:, None]  # (24, 3) [m]
    R = principal_frames(axes)
    inertia = np.einsum("sij,sj,skj->sik", R, mass[:, None] * radii**2, R)
    log.debug("segment masses [kg]: %s", dict(zip(sk.SEGMENTS, np.round(mass, 3))))
    return mass, com, inertia
