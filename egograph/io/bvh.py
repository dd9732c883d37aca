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

Reading refuses (:class:`BvhError`) what would crash deep inside or ruin an
estimate silently: nesting deeper than :data:`MAX_DEPTH`, more than
:data:`MAX_JOINTS` joints, a header whose counts would need more than
:data:`MAX_READ_BYTES`, non-finite or absurd numbers (:data:`MAX_ABS_VALUE`,
named by frame and channel), and a body whose height in the units is not
human (:data:`HEIGHT_RANGE_M`). ``units="auto"`` takes the one unit in which
the height is 0.9-2.2 m (:data:`AUTO_HEIGHT_RANGE_M`), and refuses when
there is none.
"""

from __future__ import annotations

import gzip
import itertools
import logging
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from egograph import lie
from egograph.io.atomic import atomic_output
from egograph.motion import Motion

log = logging.getLogger(__name__)

UNIT_SCALE = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254, "cmu-asf": 0.0254 / 0.45}
"""Metres per file unit. ``cmu-asf``: the CMU mocap database's ASF/AMC length
unit (its ``:units length 0.45``: 0.45 units per inch), kept by the BVH
conversions that did not rescale (bvh11's ``131_01.bvh``: 24 units, 1.37 m,
from the toes to the head's end)."""

AUTO_UNITS = ("m", "cm", "mm", "inch")
"""The units ``units="auto"`` chooses among (``cmu-asf`` lies within a factor
0.45 of inch, so a height cannot tell them apart: it is given explicitly)."""

# BVH axes -> world axes, by the BVH file's up axis.
AXES_TO_WORLD = {
    "y": np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
    "z": np.eye(3),
}

FLOOR_WINDOW_S = 1.0
"""The floor is the lowest foot point over this first span of the clip [s]."""

MAX_DEPTH = 256
"""Deepest joint nesting read: real skeletons, fingers included, are < 100 deep;
deeper files are refused rather than parsed (the parser recurses per level)."""

MAX_JOINTS = 10_000
"""Most joints read (a full face-and-finger rig has a few hundred)."""

MAX_ABS_VALUE = 1e7
"""Largest magnitude of any number in a file (offsets, channels, frame time):
10 km in mm, or 28,000 turns in degrees. Real files stay far below; larger
values are corrupt (an overflowed 1e30) and would lose precision or overflow
when summed down the joint chains."""

MAX_READ_BYTES = 4 * 2**30
"""Most memory [bytes] a read may take, estimated from the frame, channel and
joint counts of the header (:func:`_read_bytes`), checked before the motion is read."""

FRAME_TIME_RANGE_S = (1e-5, 10.0)
"""Accepted frame times [s]: 100 kHz to one frame per 10 s."""

HEIGHT_RANGE_M = (0.5, 2.5)
"""Accepted body heights [m] in any units: a child to the tallest adult. The
height is the skeleton's extent along up in the first frame, End Sites
included (:func:`_height`); outside this band the units (or up) are wrong."""

AUTO_HEIGHT_RANGE_M = (0.9, 2.2)
"""``units="auto"`` picks the unit giving a height [m] in this band. It is
narrower than :data:`HEIGHT_RANGE_M` so that at most one unit fits (its ratio
2.44 is below 2.54, the closest ratio of two units, inch to cm): 90-220 raw
is cm, 35-87 is inch, 900-2200 is mm, 0.9-2.2 is m; anything else is refused."""


class BvhError(ValueError):
    """A BVH file is malformed or implausible; the message names the file (and the line)."""


@dataclass
class _Joint:
    name: str
    parent: int
    offset: np.ndarray
    channels: list[str]
    end_offset: np.ndarray | None = None


def _read_bytes(n_frames: int, n_joints: int, n_channels: int) -> int:
    """Memory [bytes] reading a clip takes: the channel values and, per joint
    and frame, a rotation and a position held three times (local, global,
    world), 36 float64 in all."""
    return 8 * n_frames * (n_channels + 36 * n_joints)


class _Parser:
    """Reads the header token by token and the MOTION values line by line
    into an array allocated from the header's counts, so that memory is
    bounded by the header (checked) and not by the file's length."""

    def __init__(self, lines: Iterable[str], source: str):
        self.lines = enumerate(lines, start=1)
        self.line = 0
        self.pending: list[str] = []  # tokens left on the current line, last first
        self.source = source
        self.joints: list[_Joint] = []

    def error(self, msg: str) -> BvhError:
        return BvhError(f"{self.source}:{self.line}: {msg}")

    def next(self) -> str:
        while not self.pending:
            try:
                self.line, text = next(self.lines)
            except StopIteration:
                raise self.error("unexpected end of file") from None
            self.pending = text.split()[::-1]
        return self.pending.pop()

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
        if abs(value) > MAX_ABS_VALUE:
            raise self.error(f"number {tok} is beyond the +-{MAX_ABS_VALUE:g} of any real file (corrupt value?)")
        return value

    def vector3(self) -> np.ndarray:
        return np.array([self.number(), self.number(), self.number()])

    def joint(self, parent: int, depth: int) -> None:
        name = self.next()
        if depth > MAX_DEPTH:
            raise self.error(f"joint {name!r} is nested {depth} deep, deeper than the {MAX_DEPTH} a skeleton may be")
        if len(self.joints) >= MAX_JOINTS:
            raise self.error(f"more than {MAX_JOINTS} joints: not a body skeleton")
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
        positions = sorted(c.lower() for c in channels if c.lower().endswith("position"))
        if positions and positions != ["xposition", "yposition", "zposition"]:
            raise self.error(f"joint {name!r} has position channels {positions}, need none or X, Y and Z once each")
        index = len(self.joints)
        self.joints.append(_Joint(name, parent, offset, [c.lower() for c in channels]))
        while True:
            tok = self.next()
            if tok == "}":
                return
            if tok.upper() == "JOINT":
                self.joint(index, depth + 1)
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
        self.joint(-1, 1)
        self.expect("MOTION")
        self.expect("Frames:")
        frames_tok = self.next()
        if not frames_tok.isdigit():
            raise self.error(f"expected a frame count, found {frames_tok!r}")
        if len(frames_tok) > 15:  # beyond any memory (and beyond a float's formatting)
            raise self.error(f"frame count {frames_tok[:20]}... is absurd (corrupt file?)")
        n_frames = int(frames_tok)
        if n_frames == 0:
            raise self.error("no frames")
        self.expect("Frame")
        self.expect("Time:")
        frame_time = self.number()
        lo, hi = FRAME_TIME_RANGE_S
        if not lo <= frame_time <= hi:
            raise self.error(f"frame time {frame_time:g} s is outside {lo:g}-{hi:g} s")
        channels = [f"{j.name} {c.capitalize()}" for j in self.joints for c in j.channels]
        need = _read_bytes(n_frames, len(self.joints), len(channels))
        if need > MAX_READ_BYTES:
            raise self.error(
                f"{n_frames} frames x {len(self.joints)} joints would need {need / 2**30:.3g} GiB to read, "
                f"more than the {MAX_READ_BYTES / 2**30:g} GiB allowed (corrupt frame count?)"
            )
        return self.joints, frame_time, self.motion(n_frames, channels)

    def motion(self, n_frames: int, channels: list[str]) -> np.ndarray:
        """(n_frames, len(channels)) channel values, each finite and within +-MAX_ABS_VALUE."""
        n_channels = len(channels)
        total = n_frames * n_channels
        flat = np.empty(total)
        filled = 0
        rows = itertools.chain([(self.line, self.pending[::-1])], ((i, t.split()) for i, t in self.lines))
        for line, toks in rows:
            if not toks:
                continue
            if filled + len(toks) > total:
                raise BvhError(
                    f"{self.source}:{line}: MOTION holds more than the {n_frames} frames x {n_channels} channels "
                    f"= {total} values of its header (corrupt file?)"
                )
            try:
                chunk = np.array(toks, dtype=float)
            except ValueError:
                raise BvhError(f"{self.source}:{line}: MOTION contains a non-numeric value") from None
            bad = ~(np.abs(chunk) <= MAX_ABS_VALUE)  # nan too
            if bad.any():
                k = int(np.argmax(bad))
                frame, ch = divmod(filled + k, n_channels)
                why = "is not finite" if not np.isfinite(chunk[k]) else f"is beyond the +-{MAX_ABS_VALUE:g} of any real file"
                raise BvhError(f"{self.source}:{line}: frame {frame} channel {ch} ({channels[ch]}) = {toks[k]} {why}")
            flat[filled:filled + len(chunk)] = chunk
            filled += len(chunk)
        if filled != total:
            raise BvhError(
                f"{self.source}: MOTION holds {filled} values, expected {n_frames} frames x "
                f"{n_channels} channels = {total} (truncated or corrupt file?)"
            )
        return flat.reshape(n_frames, n_channels)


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


def _height(R_g: np.ndarray, p_g: np.ndarray, end_offsets: np.ndarray, up_axis: int) -> float:
    """The body's height [file units]: its extent along up in the first frame,
    End Sites (the top of the head) included."""
    tips = p_g[0] + np.einsum("kij,kj->ki", R_g[0], end_offsets)
    return float(np.ptp(np.concatenate([p_g[0, :, up_axis], tips[:, up_axis]])))


def _units(height_raw: float, units: str, source: str, up: str) -> str:
    """The units of a body ``height_raw`` tall [file units]: ``units`` if the
    height is plausible in them (:data:`HEIGHT_RANGE_M`; a warning when
    "auto" would take another), for "auto" the one
    unit giving a height in :data:`AUTO_HEIGHT_RANGE_M`; else a BvhError
    that gives the height in the units that would fit."""
    height_m = {u: height_raw * s for u, s in UNIT_SCALE.items()}
    lo, hi = HEIGHT_RANGE_M
    likely = [u for u in AUTO_UNITS if AUTO_HEIGHT_RANGE_M[0] <= height_m[u] <= AUTO_HEIGHT_RANGE_M[1]]  # one at most
    if units == "auto":
        if likely:
            return likely[0]
        what = f"cannot tell the units of a body height of {height_raw:.4g} in file units"
    elif lo <= height_m[units] <= hi:
        if likely and likely != [units]:
            log.warning("%s: body height %.2f m as %s; as %s it would be %.2f m", source, height_m[units], units,
                        likely[0], height_m[likely[0]])
        return units
    else:
        what = f"body height {height_raw:.4g} in file units = {height_m[units]:.3g} m as {units}, outside {lo:g}-{hi:g} m"
    others = likely or [u for u, h in height_m.items() if lo <= h <= hi]
    if others:
        heights = ", ".join(f"as {u} it would be {height_m[u]:.2f} m" for u in others)
        advice = f"{heights}: pass --units {others[0]}" if len(others) == 1 else f"{heights}: pass --units with the right one"
    else:
        advice = f"no unit gives {lo:g}-{hi:g} m: is the file corrupt, or its up axis not {up} (--up)?"
    raise BvhError(f"{source}: {what}; {advice}")


def read_bvh(
    path: str | os.PathLike,
    *,
    units: str = "auto",
    up: str = "y",
    family: str | None = None,
    floor: bool = True,
) -> Motion:
    """Read a BVH file into a :class:`Motion` in the world frame.

    The body's height (its extent along up in the first frame, End Sites
    included) must be plausible in the units (:data:`HEIGHT_RANGE_M`), so
    that wrong units or a corrupt file are refused rather than read as a
    giant or a doll.

    Args:
        path: the file.
        units: "auto" (the one unit in which the height is 0.9-2.2 m,
            :data:`AUTO_HEIGHT_RANGE_M`), "m", "cm", "mm", "inch" or "cmu-asf".
        up: the file's up axis, "y" (BVH convention) or "z".
        family: skeleton family key; detected from the joint names if None.
        floor: shift vertically so the lowest foot point over the first
            second is at z = 0.

    Raises:
        BvhError: a malformed file, one beyond the reader's bounds
            (:data:`MAX_DEPTH`, :data:`MAX_JOINTS`, :data:`MAX_ABS_VALUE`,
            :data:`MAX_READ_BYTES`), or an implausible body height.
    """
    from egograph.io.skeletons import detect_family, family_by_name

    if up not in AXES_TO_WORLD:
        raise ValueError(f"up must be one of {sorted(AXES_TO_WORLD)}, got {up!r}")
    if units != "auto" and units not in UNIT_SCALE:
        raise ValueError(f"units must be 'auto' or one of {sorted(UNIT_SCALE)}, got {units!r}")
    path = Path(path)
    try:
        opener = gzip.open if path.suffix.lower() == ".gz" else open  # the training clips ship gzipped
        with opener(path, "rt", encoding="utf-8", errors="strict") as f:
            joints, frame_time, values = _Parser(f, str(path)).parse()
    except UnicodeDecodeError as exc:
        raise BvhError(f"{path}: not a text BVH file ({exc})") from None
    except (gzip.BadGzipFile, EOFError) as exc:
        raise BvhError(f"{path}: not a complete gzip file ({exc})") from None
    names = tuple(j.name for j in joints)
    if len(set(names)) != len(names):
        raise BvhError(f"{path}: duplicate joint names")
    parents = [j.parent for j in joints]
    R_local, t_local = _local_transforms(joints, values)
    R_g, p_g = _global_transforms(parents, R_local, t_local)
    end_offsets = np.stack([j.end_offset if j.end_offset is not None else np.zeros(3) for j in joints])

    up_axis = {"y": 1, "z": 2}[up]
    height = _height(R_g, p_g, end_offsets, up_axis)
    units = _units(height, units, str(path), up)
    log.debug("%s: body height %.4g %s along %s", path.name, height, units, up)
    scale = UNIT_SCALE[units]
    A = AXES_TO_WORLD[up]

    p_world = np.einsum("ij,tkj->tki", A, p_g) * scale
    R_world = A @ R_g
    offsets = np.stack([j.offset for j in joints]) * scale
    end_offsets = end_offsets * scale

    fam = family_by_name(family) if family else detect_family(names, parents, offsets, end_offsets)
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
    euler = np.rad2deg(lie.euler_zxy(R_local))  # (T, J, 3)
    cols = [p_bvh[:, roots[0]]] + [euler[:, j] for j in order]
    data = np.concatenate(cols, axis=1)
    lines.append("MOTION")
    lines.append(f"Frames: {motion.num_frames}")
    lines.append(f"Frame Time: {motion.frame_time_s:.9f}")
    body = "\n".join(" ".join(f"{v:.6f}" for v in row) for row in data)
    with atomic_output(path, "w") as f:
        f.write("\n".join(lines) + "\n" + body + "\n")
    log.info("wrote %s (%d frames, %d joints)", path, motion.num_frames, len(parents))
