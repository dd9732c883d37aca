"""The stream's Gauss-Newton system of one frame's factors, as one GTSAM ``HessianFactor``.

::

    linearisations of the newest frame's items (window frames t-2, t-1, t; lengths; IMU calibrations)
        --> one dense stacked Jacobian J (rows: every item's residual; columns: the keys touched)
        --> (column transforms, e.g. to the stream's anchored coordinates)
        --> G = J^T J, g = -J^T r, f = r^T r  --> one HessianFactor over the keys

The newest frame's items touch at most three frames, the bone lengths and the
IMU calibrations: a few hundred rows by at most ``3 * 75 + 23 + 4 I``
columns, so dense rows are cheaper than the offline smoother's tile
bookkeeping (:mod:`egograph.solvers.normal_equations`, measured slower here:
``docs/decisions.md`` "The stream's iterations"); each block of ``G`` is the
product of the rows that touch both of its keys. Each role's Jacobian
(tiles or dense) is written straight into ``J`` (tiles by a compiled
scatter). ``graph.error(dx)`` of the factor is the linearised cost
``0.5 ||J dx + r||^2``.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from numba import njit

from egograph import keys
from egograph.factors.core import ROLE_DIMS, Linearization


@dataclass
class StackedSystem:
    """The linearisations' whitened rows over the keys they touch.

    Attributes:
        keys: the keys some role of some item touches, in column order:
            frames (as ``frame_keys`` lists them), the bone lengths, the IMU
            calibrations (by IMU).
        columns: key -> its columns of ``J`` (a slice).
        J: (m, n) Jacobian of every item's residual; b: (m,) = -residual.
    """

    keys: list[int]
    columns: dict[int, slice]
    J: np.ndarray
    b: np.ndarray

    def block(self, key: int) -> np.ndarray:
        """(m, d) view of ``key``'s columns of ``J`` (a column transform assigned to it writes through)."""
        return self.J[:, self.columns[key]]

    def hessian_factor(self) -> gtsam.HessianFactor | None:
        """One factor ``0.5 ||J dx - b||^2`` over every touched key: ``G =
        J^T J``, ``g = J^T b``, ``f = b^T b``; None when no role touches a key.

        A key whose columns are all zero (e.g. an IMU calibration while its
        segment is unseen) stays in the factor: the smoother's Bayes tree
        then keeps the static keys in every frame's clique, where their
        joint marginal is cheap (measured, walk clip: dropping them made
        every ``covariance_every``-th update 3x slower)."""
        if not self.keys:
            return None
        # each block of G from the rows that touch both keys (most rows touch
        # one or two of them: measured 1.15 ms per update for the dense J^T J)
        touches = np.stack([np.any(self.block(k) != 0, axis=1) for k in self.keys], axis=1)  # (m, keys)
        f = float(self.b @ self.b)
        graph = gtsam.GaussianFactorGraph()
        for a, ka in enumerate(self.keys):
            rows = np.flatnonzero(touches[:, a])
            Ja = self.J[rows, self.columns[ka]]
            graph.push_back(gtsam.HessianFactor(ka, Ja.T @ Ja, Ja.T @ self.b[rows], f if a == 0 else 0.0))
            for c in range(a + 1, len(self.keys)):
                kc, both = self.keys[c], np.flatnonzero(touches[:, a] & touches[:, c])
                if not len(both):
                    continue
                block = self.J[both, self.columns[ka]].T @ self.J[both, self.columns[kc]]
                if np.any(block):
                    da, dc = block.shape
                    graph.push_back(gtsam.HessianFactor(
                        ka, kc, np.zeros((da, da)), block, np.zeros(da), np.zeros((dc, dc)), np.zeros(dc), 0.0
                    ))  # fmt: skip
        return gtsam.HessianFactor(graph)


def stack(lins: list[Linearization], frame_keys: list[int], num_imus: int) -> StackedSystem:
    """Every item of ``lins`` as rows of one dense Jacobian (module docstring).

    ``frame_keys``: the key of each frame index the linearisations use
    (``lin.frames`` index into it); ``num_imus``: the number of IMUs (a
    ``calibration`` role's ``lin.imu`` indexes ``imu_calibration(0..num_imus-1)``).
    An item's frame roles must be distinct frames (each role's Jacobian is
    written, not added, into its frame's columns).
    """
    touched = _touched(lins, num_imus)
    blocks = [(frame_keys[f], ROLE_DIMS["frame0"]) for f in sorted(touched["frames"])]
    blocks += [(keys.lengths(), ROLE_DIMS["lengths"])] if touched["lengths"] else []
    blocks += [(keys.imu_calibration(i), ROLE_DIMS["calibration"]) for i in sorted(touched["imus"])]
    key_list, dims = [k for k, _ in blocks], [d for _, d in blocks]
    bounds = np.cumsum([0] + dims)
    offsets = dict(zip(key_list, bounds[:-1].tolist()))
    frame_offset = np.full(len(frame_keys), -1, dtype=np.int64)
    for f in touched["frames"]:
        frame_offset[f] = offsets[frame_keys[f]]
    imu_offset = np.array([offsets.get(keys.imu_calibration(i), -1) for i in range(num_imus)], dtype=np.int64)
    n = int(bounds[-1])
    m = sum(lin.residual.size for lin in lins)
    J = np.zeros((m, n))
    b = np.zeros(m)
    row0 = 0
    for lin in lins:
        items, rows = lin.residual.shape
        b[row0:row0 + items * rows] = -lin.residual.reshape(-1)
        for role in lin.roles:
            if role.startswith("frame"):
                start = frame_offset[lin.frames[:, int(role[-1])]]
            elif role == "lengths":
                start = np.full(items, offsets[keys.lengths()])
            elif role == "calibration":
                start = imu_offset[np.asarray(lin.imu)]
            else:  # the headset's clock offset is estimated offline only (no key in the stream's graph)
                raise ValueError(f"{lin.family}: role {role!r} has no key in a stacked system")
            if lin.given_tiles is not None:
                t = lin.given_tiles[role]
                _scatter_tiles(J, row0, rows, np.ascontiguousarray(start, dtype=np.int64), lin.groups, t.cols, np.ascontiguousarray(t.values))
            else:
                Jr = lin.given_jacobians[role]  # (N, rows, d)
                for i in range(items):
                    J[row0 + i * rows:row0 + (i + 1) * rows, start[i]:start[i] + Jr.shape[2]] = Jr[i]
        row0 += items * rows
    columns = {k: slice(int(a), int(a) + d) for k, a, d in zip(key_list, bounds[:-1], dims)}
    return StackedSystem(key_list, columns, J, b)


@njit(cache=True)
def _scatter_tiles(J, row0, rows, start, groups, cols, values):
    """``J[row0 + n rows + groups[g, k], start[n] + cols[g, i]] = values[n, g, k, i]``
    (padding -1 skipped): one role's tiles written into the stacked rows."""
    for n in range(values.shape[0]):
        for g in range(groups.shape[0]):
            for k in range(groups.shape[1]):
                row = groups[g, k]
                if row < 0:
                    continue
                for i in range(cols.shape[1]):
                    c = cols[g, i]
                    if c >= 0:
                        J[row0 + n * rows + row, start[n] + c] = values[n, g, k, i]


def _touched(lins: list[Linearization], num_imus: int) -> dict:
    """The frame indices, whether the lengths, and the IMUs some role of
    ``lins`` touches; raises on an item whose frame roles repeat a frame or
    an IMU index outside the rig."""
    frames: set[int] = set()
    imus: set[int] = set()
    lengths = False
    for lin in lins:
        frame_roles = [int(r[-1]) for r in lin.roles if r.startswith("frame")]
        used = lin.frames[:, frame_roles].tolist()
        if len(frame_roles) > 1 and any(len(set(item)) < len(item) for item in used):
            raise ValueError(f"{lin.family}: an item's frame roles repeat a frame")
        frames.update(f for item in used for f in item)
        lengths |= "lengths" in lin.roles
        if "calibration" in lin.roles:
            ids = set(np.asarray(lin.imu).reshape(-1).tolist())
            if ids and not 0 <= min(ids) <= max(ids) < num_imus:
                raise ValueError(f"{lin.family}: IMU index outside 0..{num_imus - 1}")
            imus.update(ids)
    return {"frames": frames, "lengths": lengths, "imus": imus}
