"""BVH motion files: reader for any channel order and units, and writer.

Reading converts to egograph's world frame (:mod:`egograph.motion`): metres,
z up, x forward, floor at z = 0 (the lowest foot point over the first second
of the clip). A BVH file is y-up by convention with the character facing +z;
``up="y"`` maps BVH (x, y, z) to world (y, z, x) so that BVH +z becomes
world +x (forward) and BVH +y becomes world +z (up).

Rotation channels compose in the order they are listed
(``Zrotation Xrotation Yrotation`` -> ``R = Rz @ Rx @ Ry``), in degrees.
A joint with position channels takes them as its local translation in place
of its OFFSET (the convention of the files in ``../shared/data``).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from egograph import lie
from egograph.io.atomic import atomic_output
from egograph.motion import Motion

log = logging.getLogger(__name__)

UNIT_SCALE = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254}

# BVH axes -> world axes, by the BVH file's up axis.
AXES_TO_WORLD = {
    "y": np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
    "z": np.eye(3),
}

FLOOR_WINDOW_S = 1.0
"""The floor is the lowest foot point over this first span of the clip [s]."""


class BvhError(ValueError):
    """A BVH file is malformed; the message names the file and the line."""


@dataclass
class _Joint:
    name: str
    parent: int
    offset: np.ndarray
    channels: list[str]
    end_offset: np.ndarray | None = None


def _tokens(text: str):
    for lineno, line in enumerate(text.splitlines(), start=1):
        for tok in line.split():
            yield lineno, tok


class _Parser:
    def __init__(self, text: str, source: str):
        self.toks = list(_tokens(text))
        self.pos = 0
        self.source = source
        self.joints: list[_Joint] = []

    def error(self, msg: str) -> BvhError:
        line = self.toks[min(self.pos, len(self.toks) - 1)][0] if self.toks else 0
        return BvhError(f"{self.source}:{line}: {msg}")

    def next(self) -> str:
        if self.pos >= len(self.toks):
            raise self.error("unexpected end of file")
        tok = self.toks[self.pos][1]
        self.pos += 1
        return tok

    def expect(self, word: str) -> None:
        tok = self.next()
        if tok.upper() != word.upper():
            raise self.error(f"expected {word!r}, found {tok!r}")

    def number(self) -> float:
        tok = self.next()
        try:
            value = float(tok)
        except ValueError:
            raise self.error(f"expected a number, found {tok!r}") from None
        if not np.isfinite(value):
            raise self.error(f"non-finite number {tok!r}")
        return value

    def vector3(self) -> np.ndarray:
        return np.array([self.number(), self.number(), self.number()])

    def joint(self, parent: int) -> None:
        name = self.next()
        self.expect("{")
        self.expect("OFFSET")
        offset = self.vector3()
        self.expect("CHANNELS")
        count_tok = self.next()
        if not count_tok.isdigit():
            raise self.error(f"expected a channel count, found {count_tok!r}")
        channels = [self.next() for _ in range(int(count_tok))]
        for ch in channels:
            if ch.lower() not in _CHANNEL_AXES:
                raise self.error(f"joint {name!r}: unknown channel {ch!r}")
        index = len(self.joints)
        self.joints.append(_Joint(name, parent, offset, [c.lower() for c in channels]))
        while True:
            tok = self.next()
            if tok == "}":
                return
            if tok.upper() == "JOINT":
                self.joint(index)
            elif tok.upper() == "END":
                self.expect("Site")
                self.expect("{")
                self.expect("OFFSET")
                self.joints[index].end_offset = self.vector3()
                self.expect("}")
            else:
                raise self.error(f"unexpected {tok!r} in joint {name!r}")

    def parse(self) -> tuple[list[_Joint], float, np.ndarray]:
        self.expect("HIERARCHY")
        self.expect("ROOT")
        self.joint(-1)
        self.expect("MOTION")
        self.expect("Frames:")
        frames_tok = self.next()
        if not frames_tok.isdigit():
            raise self.error(f"expected a frame count, found {frames_tok!r}")
        n_frames = int(frames_tok)
        self.expect("Frame")
        self.expect("Time:")
        frame_time = self.number()
        if frame_time <= 0:
            raise self.error(f"frame time must be positive, got {frame_time}")
        n_channels = sum(len(j.channels) for j in self.joints)
        rest = [t for _, t in self.toks[self.pos:]]
        if len(rest) != n_frames * n_channels:
            raise BvhError(
                f"{self.source}: MOTION holds {len(rest)} values, expected {n_frames} frames x "
                f"{n_channels} channels = {n_frames * n_channels} (truncated or corrupt file?)"
            )
        try:
            values = np.array(rest, dtype=float).reshape(n_frames, n_channels)
        except ValueError:
            raise BvhError(f"{self.source}: MOTION contains a non-numeric value") from None
        if not np.all(np.isfinite(values)):
            bad = np.argwhere(~np.isfinite(values))[0]
            raise BvhError(f"{self.source}: frame {bad[0]} channel {bad[1]} is not finite")
        if n_frames == 0:
            raise BvhError(f"{self.source}: no frames")
        return self.joints, frame_time, values


_CHANNEL_AXES = {
    "xposition": 0, "yposition": 1, "zposition": 2,
    "xrotation": 0, "yrotation": 1, "zrotation": 2,
}
_AXIS_ROT = (lie.rot_x, lie.rot_y, lie.rot_z)


def _local_transforms(joints: list[_Joint], values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T, J, 3, 3) local rotations and (T, J, 3) local translations, BVH units."""
    n = values.shape[0]
    R = np.tile(np.eye(3), (n, len(joints), 1, 1))
    t = np.tile(np.stack([j.offset for j in joints]), (n, 1, 1))
    col = 0
    for ji, joint in enumerate(joints):
        positions = {}
        for ch in joint.channels:
            axis = _CHANNEL_AXES[ch]
            v = values[:, col]
            col += 1
            if ch.endswith("rotation"):
                R[:, ji] = R[:, ji] @ _AXIS_ROT[axis](np.deg2rad(v))
            else:
                positions[axis] = v
        if positions:
            if len(positions) != 3:
                raise BvhError(f"joint {joint.name!r} has {len(positions)} position channels, need 0 or 3")
            t[:, ji] = np.stack([positions[0], positions[1], positions[2]], axis=-1)
    return R, t


def _global_transforms(parents: list[int], R_local: np.ndarray, t_local: np.ndarray):
    R = np.empty_like(R_local)
    p = np.empty_like(t_local)
    for j, par in enumerate(parents):
        if par < 0:
            R[:, j] = R_local[:, j]
            p[:, j] = t_local[:, j]
        else:
            R[:, j] = R[:, par] @ R_local[:, j]
            p[:, j] = p[:, par] + np.einsum("nij,nj->ni", R[:, par], t_local[:, j])
    return R, p


def _detect_units(height_raw: float) -> str:
    """Units of a skeleton whose standing extent along up is ``height_raw``."""
    if height_raw > 300.0:
        return "mm"
    if height_raw > 3.0:
        return "cm"
    return "m"


def read_bvh(
    path: str | os.PathLike,
    *,
    units: str = "auto",
    up: str = "y",
    family: str | None = None,
    floor: bool = True,
) -> Motion:
    """Read a BVH file into a :class:`Motion` in the world frame.

    Args:
        path: the file.
        units: "auto" (from the skeleton's extent in the first frame), "m",
            "cm", "mm" or "inch".
        up: the file's up axis, "y" (BVH convention) or "z".
        family: skeleton family key; detected from the joint names if None.
        floor: shift vertically so the lowest foot point over the first
            second is at z = 0.
    """
    from egograph.io.skeletons import detect_family, family_by_name

    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except UnicodeDecodeError as exc:
        raise BvhError(f"{path}: not a text BVH file ({exc})") from None
    joints, frame_time, values = _Parser(text, str(path)).parse()
    names = tuple(j.name for j in joints)
    if len(set(names)) != len(names):
        raise BvhError(f"{path}: duplicate joint names")
    parents = [j.parent for j in joints]
    R_local, t_local = _local_transforms(joints, values)
    R_g, p_g = _global_transforms(parents, R_local, t_local)

    if up not in AXES_TO_WORLD:
        raise ValueError(f"up must be one of {sorted(AXES_TO_WORLD)}, got {up!r}")
    A = AXES_TO_WORLD[up]
    up_axis = {"y": 1, "z": 2}[up]
    if units == "auto":
        extent = np.ptp(p_g[0, :, up_axis])
        units = _detect_units(float(extent))
        log.debug("%s: skeleton extent %.3g along %s -> units %s", path.name, extent, up, units)
    if units not in UNIT_SCALE:
        raise ValueError(f"units must be 'auto' or one of {sorted(UNIT_SCALE)}, got {units!r}")
    scale = UNIT_SCALE[units]

    p_world = np.einsum("ij,tkj->tki", A, p_g) * scale
    R_world = A @ R_g
    offsets = np.stack([j.offset for j in joints]) * scale
    end_offsets = np.stack([j.end_offset if j.end_offset is not None else np.zeros(3) for j in joints]) * scale

    fam = family_by_name(family) if family else detect_family(names)
    if floor:
        n_first = max(1, int(round(FLOOR_WINDOW_S / frame_time)))
        feet = [names.index(n) for n in fam.foot_joints if n in names] or list(range(len(names)))
        ends = np.einsum("tkij,kj->tki", R_world[:n_first, feet], end_offsets[feet])
        pts = np.concatenate([p_world[:n_first, feet], p_world[:n_first, feet] + ends], axis=1)
        p_world[..., 2] -= pts[..., 2].min()
    return Motion(
        name=path.stem,
        family=fam.name,
        joint_names=names,
        parents=tuple(parents),
        offsets=offsets,
        end_offsets=end_offsets,
        frame_time_s=float(frame_time),
        p_world_joint=p_world,
        R_world_joint=R_world,
    )


# --------------------------------------------------------------------------
# writing
# --------------------------------------------------------------------------

_WRITE_ORDER = "ZXY"


def _euler_zxy_deg(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 3) angles [deg] with R = Rz(a) Rx(b) Ry(c)."""
    # R = Rz Rx Ry: R[2,1] = sin(b); R[0,1] = -sin(a)cos(b); R[1,1] = cos(a)cos(b);
    # R[2,0] = -cos(b)sin(c); R[2,2] = cos(b)cos(c)
    b = np.arcsin(np.clip(R[..., 2, 1], -1.0, 1.0))
    a = np.arctan2(-R[..., 0, 1], R[..., 1, 1])
    c = np.arctan2(-R[..., 2, 0], R[..., 2, 2])
    gimbal = np.abs(R[..., 2, 1]) > 1 - 1e-9
    # at the singularity fold everything into a (c = 0)
    a = np.where(gimbal, np.arctan2(R[..., 1, 0], R[..., 0, 0]), a)
    c = np.where(gimbal, 0.0, c)
    return np.rad2deg(np.stack([a, b, c], axis=-1))


def write_bvh(path: str | os.PathLike, motion: Motion, *, units: str = "cm", up: str = "y") -> None:
    """Write ``motion`` as BVH (atomically): root with 6 channels, the other
    joints with ZXY rotations, in ``units`` with ``up`` as the file's up axis."""
    if units not in UNIT_SCALE:
        raise ValueError(f"units must be one of {sorted(UNIT_SCALE)}, got {units!r}")
    A = AXES_TO_WORLD[up]
    inv_scale = 1.0 / UNIT_SCALE[units]
    R_bvh = A.T @ motion.R_world_joint  # (T, J, 3, 3) global, file axes
    p_bvh = np.einsum("ji,tkj->tki", A, motion.p_world_joint) * inv_scale
    parents = motion.parents
    children: dict[int, list[int]] = {j: [] for j in range(len(parents))}
    roots = [j for j, p in enumerate(parents) if p < 0]
    if len(roots) != 1:
        raise ValueError(f"a BVH needs exactly one root joint, motion has {len(roots)}")
    for j, p in enumerate(parents):
        if p >= 0:
            children[p].append(j)

    lines = ["HIERARCHY"]
    order: list[int] = []

    def emit(j: int, depth: int) -> None:
        ind = "  " * depth
        kw = "ROOT" if parents[j] < 0 else "JOINT"
        lines.append(f"{ind}{kw} {motion.joint_names[j]}")
        lines.append(f"{ind}{{")
        off = motion.offsets[j] * inv_scale
        lines.append(f"{ind}  OFFSET {off[0]:.6f} {off[1]:.6f} {off[2]:.6f}")
        if parents[j] < 0:
            lines.append(f"{ind}  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation")
        else:
            lines.append(f"{ind}  CHANNELS 3 Zrotation Xrotation Yrotation")
        order.append(j)
        for c in children[j]:
            emit(c, depth + 1)
        if not children[j]:
            end = motion.end_offsets[j] * inv_scale
            lines.append(f"{ind}  End Site")
            lines.append(f"{ind}  {{")
            lines.append(f"{ind}    OFFSET {end[0]:.6f} {end[1]:.6f} {end[2]:.6f}")
            lines.append(f"{ind}  }}")
        lines.append(f"{ind}}}")

    emit(roots[0], 0)
    # local rotations in file axes
    R_local = np.empty_like(R_bvh)
    for j, p in enumerate(parents):
        R_local[:, j] = R_bvh[:, j] if p < 0 else np.swapaxes(R_bvh[:, p], -1, -2) @ R_bvh[:, j]
    euler = _euler_zxy_deg(R_local)  # (T, J, 3)
    cols = [p_bvh[:, roots[0]]] + [euler[:, j] for j in order]
    data = np.concatenate(cols, axis=1)
    lines.append("MOTION")
    lines.append(f"Frames: {motion.num_frames}")
    lines.append(f"Frame Time: {motion.frame_time_s:.9f}")
    body = "\n".join(" ".join(f"{v:.6f}" for v in row) for row in data)
    with atomic_output(path, "w") as f:
        f.write("\n".join(lines) + "\n" + body + "\n")
    log.info("wrote %s (%d frames, %d joints)", path, motion.num_frames, len(parents))
