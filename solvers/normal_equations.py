"""The Gauss-Newton system of linearised factors, assembled straight into its
block-banded form.

::

    unknowns:  frames 0 .. T-1 (75 each)  |  statics: bone lengths (23), IMU i calibration (5 each), headset clock (1)

        G = | band (frames, block bandwidth 2)   border |      g = | g_frames |
            | border^T                           corner |          | g_static |

``G = J^T J`` and ``g = -J^T r`` over the whitened residuals ``r`` of the
:class:`~egograph.factors.core.Linearization` s: ``band[t, k]`` is the block
(frame t, frame t + k), k = 0, 1, 2 (factors span at most three consecutive
frames), ``border[t]`` the block (frame t, statics), ``corner`` (statics,
statics). Each family's Jacobian comes as tiles over groups of its rows
(:class:`~egograph.factors.core.Tiles`), and the products ``J_a^T J_b`` are
those of the tiles of each group, accumulated by compiled kernels: the work
is that of the Jacobians' non-zero blocks (a smoothness prior's 3 x 3 blocks
per joint, a keypoint's chain), not of dense 75-column rows.

Static layout (:class:`Layout`): the 23 bone lengths first, then each IMU's
[mounting rotation (3), heading (1), clock offset (1)]
(:data:`~egograph.factors.core.CALIBRATION_DIM`), then the headset's clock
offset (1).
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from numba import njit

from egograph import keys
from egograph.body import skeleton as sk
from egograph.body.model import NV
from egograph.factors.core import CALIBRATION_DIM, Linearization

BANDWIDTH = 2
"""Largest frame distance within one item: smoothness spans three consecutive frames."""


@dataclass(frozen=True)
class Layout:
    """Where each unknown sits: T frames of 75, then the static unknowns."""

    num_frames: int
    num_imus: int

    @property
    def num_static(self) -> int:
        return sk.NUM_BONES + CALIBRATION_DIM * self.num_imus + 1

    def imu_offset(self, imu: np.ndarray | int) -> np.ndarray | int:
        """Index of IMU ``imu``'s first calibration unknown among the statics."""
        return sk.NUM_BONES + CALIBRATION_DIM * imu

    def clock_columns(self) -> np.ndarray:
        """(I + 1,) indices of the clock offsets among the statics: each IMU's, then the headset's."""
        return np.append(self.imu_offset(np.arange(self.num_imus)) + CALIBRATION_DIM - 1, self.headset_clock_column)

    @property
    def headset_clock_column(self) -> int:
        """Index of the headset's clock offset among the statics (the last)."""
        return sk.NUM_BONES + CALIBRATION_DIM * self.num_imus

    @property
    def length_columns(self) -> slice:
        return slice(0, sk.NUM_BONES)


@dataclass(frozen=True)
class BandedSystem:
    """``G dx = g`` (module docstring).

    Attributes:
        band: (T, 3, 75, 75); border: (T, 75, S); corner: (S, S).
        g_frames: (T, 75); g_static: (S,).
        cost: 0.5 ||r||^2 at the linearisation point.
    """

    band: np.ndarray
    border: np.ndarray
    corner: np.ndarray
    g_frames: np.ndarray
    g_static: np.ndarray
    cost: float

    @property
    def diagonal(self) -> tuple[np.ndarray, np.ndarray]:
        """The diagonal of ``G``: (T, 75) frames, (S,) statics."""
        return np.einsum("tii->ti", self.band[:, 0]), np.diag(self.corner).copy()

    def active_static(self) -> np.ndarray:
        """(S,) the static unknowns some factor touches (the others are held)."""
        return np.diag(self.corner) > 0


def assemble(lins: list[Linearization], layout: Layout, reuse: BandedSystem | None = None) -> BandedSystem:
    """The Gauss-Newton system of all linearisations (module docstring).

    ``reuse``: an earlier system of the same layout whose arrays this one
    overwrites (it is invalid afterwards): an LM's successive systems then
    skip the first touch of fresh memory (the band is 40 MB at 300 frames;
    its page faults were a fifth of an assembly)."""
    T, S = layout.num_frames, layout.num_static
    shapes = ((T, BANDWIDTH + 1, NV, NV), (T, NV, S), (S, S), (T, NV), (S,))
    if reuse is not None and tuple(a.shape for a in _arrays(reuse)) == shapes:
        band, border, corner, g_frames, g_static = _arrays(reuse)
        for a in (band, border, corner, g_frames, g_static):
            a.fill(0.0)
    else:
        band, border, corner, g_frames, g_static = (np.zeros(shape) for shape in shapes)
    cost = 0.0
    for lin in lins:
        cost += 0.5 * float(np.sum(lin.residual**2))
        if not lin.tiles or lin.residual.shape[0] == 0:
            continue
        b = -lin.residual
        roles = []  # (kind, index per item (N,), cols (G, c), values (N, G, r, c))
        for role, tiles in lin.tiles.items():
            values = np.ascontiguousarray(tiles.values)
            if role.startswith("frame"):
                roles.append(("frame", np.ascontiguousarray(lin.frames[:, int(role[-1])], dtype=np.int64), tiles.cols, values))
            elif role == "lengths":
                roles.append(("static", np.zeros(len(b), dtype=np.int64), tiles.cols, values))
            elif role == "headset_clock":
                roles.append(("static", np.full(len(b), layout.headset_clock_column, dtype=np.int64), tiles.cols, values))
            else:  # calibration
                roles.append(("static", np.asarray(layout.imu_offset(np.asarray(lin.imu)), dtype=np.int64), tiles.cols, values))
        _check_band(lin, roles)
        for a, (kind_a, idx_a, cols_a, Va) in enumerate(roles):
            target = g_frames if kind_a == "frame" else g_static[None]
            _gradient(target, idx_a if kind_a == "frame" else np.zeros_like(idx_a), idx_a if kind_a == "static" else np.zeros_like(idx_a),
                      lin.groups, cols_a, Va, b)
            for kind_b, idx_b, cols_b, Vb in roles[a:]:
                same = Vb is Va
                if kind_a == "frame" and kind_b == "frame":
                    if same:
                        _frame_self(band, idx_a, cols_a, Va)
                    else:
                        _frame_frame(band, idx_a, idx_b, cols_a, cols_b, Va, Vb)
                elif kind_a == "static" and kind_b == "static":
                    _static_static(corner, idx_a, idx_b, cols_a, cols_b, Va, Vb, same)
                elif kind_a == "frame":
                    _frame_static(border, idx_a, idx_b, cols_a, cols_b, Va, Vb)
                else:
                    _frame_static(border, idx_b, idx_a, cols_b, cols_a, Vb, Va)
    return BandedSystem(band, border, corner, g_frames, g_static, cost)


def _arrays(system: BandedSystem) -> tuple[np.ndarray, ...]:
    return system.band, system.border, system.corner, system.g_frames, system.g_static


def _check_band(lin: Linearization, roles: list) -> None:
    frames = [idx for kind, idx, _, _ in roles if kind == "frame"]
    if len(frames) > 1:
        spread = np.max(frames, axis=0) - np.min(frames, axis=0)
        if spread.max(initial=0) > BANDWIDTH:
            raise ValueError(f"{lin.family}: an item spans frames {int(spread.max())} apart, more than {BANDWIDTH}")


def marquardt_damping(system: BandedSystem, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """``lam * diag(G)`` (floored at ``lam * 1e-6``: a direction no factor moves) for frames and statics."""
    d_frames, d_static = system.diagonal
    return lam * np.maximum(d_frames, 1e-6), lam * np.maximum(d_static, 1e-6)


def predicted_decrease(
    system: BandedSystem, dx_frames: np.ndarray, dx_static: np.ndarray, damping: tuple[np.ndarray, np.ndarray]
) -> float:
    """``0.5 ||r||^2 - 0.5 ||J dx + r||^2`` for ``dx``, the solution of
    ``(G + diag(damping)) dx = g``: ``(g^T dx + dx^T D dx) / 2``."""
    d_frames, d_static = damping
    total = float(np.sum(system.g_frames * dx_frames) + np.sum(d_frames * dx_frames**2))
    total += float(system.g_static @ dx_static + np.sum(d_static * dx_static**2))
    return 0.5 * total


# --------------------------------------------------------------------------
# compiled kernels: the tiles' products, added into the system
# --------------------------------------------------------------------------


@njit(cache=True)
def _tile_product(Va, Vb, n, g, out):
    """out[i, j] = sum_k Va[n, g, k, i] Vb[n, g, k, j]."""
    r, ca = Va.shape[2], Va.shape[3]
    cb = Vb.shape[3]
    out[:, :] = 0.0
    for k in range(r):
        for i in range(ca):
            a = Va[n, g, k, i]
            for j in range(cb):
                out[i, j] += a * Vb[n, g, k, j]


@njit(cache=True)
def _frame_self(band, t, cols, V):
    """``J^T J`` of one frame role into the band's diagonal blocks."""
    N, G, c = V.shape[0], V.shape[1], V.shape[3]
    block = np.empty((c, c))
    for n in range(N):
        B = band[t[n], 0]
        for g in range(G):
            _tile_product(V, V, n, g, block)
            for i in range(c):
                ci = cols[g, i]
                if ci >= 0:
                    for j in range(c):
                        cj = cols[g, j]
                        if cj >= 0:
                            B[ci, cj] += block[i, j]


@njit(cache=True)
def _frame_frame(band, ta, tb, cols_a, cols_b, Va, Vb):
    """``J_a^T J_b`` of two frame roles into the band (with its transpose)."""
    N, G = Va.shape[0], Va.shape[1]
    ca, cb = Va.shape[3], Vb.shape[3]
    block = np.empty((ca, cb))
    for n in range(N):
        t0, t1 = ta[n], tb[n]
        for g in range(G):
            _tile_product(Va, Vb, n, g, block)
            if t0 < t1:
                B = band[t0, t1 - t0]
                for i in range(ca):
                    ci = cols_a[g, i]
                    if ci >= 0:
                        for j in range(cb):
                            cj = cols_b[g, j]
                            if cj >= 0:
                                B[ci, cj] += block[i, j]
            else:  # the transpose, in the upper block of (t1, t0); both when t0 == t1
                B = band[t1, t0 - t1]
                for i in range(ca):
                    ci = cols_a[g, i]
                    if ci >= 0:
                        for j in range(cb):
                            cj = cols_b[g, j]
                            if cj >= 0:
                                B[cj, ci] += block[i, j]
                if t0 == t1:
                    for i in range(ca):
                        ci = cols_a[g, i]
                        if ci >= 0:
                            for j in range(cb):
                                cj = cols_b[g, j]
                                if cj >= 0:
                                    B[ci, cj] += block[i, j]


@njit(cache=True)
def _frame_static(border, t, off, cols_f, cols_s, Vf, Vs):
    """``J_frame^T J_static`` into the border."""
    N, G = Vf.shape[0], Vf.shape[1]
    cf, cs = Vf.shape[3], Vs.shape[3]
    block = np.empty((cf, cs))
    for n in range(N):
        B = border[t[n]]
        o = off[n]
        for g in range(G):
            _tile_product(Vf, Vs, n, g, block)
            for i in range(cf):
                ci = cols_f[g, i]
                if ci >= 0:
                    for j in range(cs):
                        cj = cols_s[g, j]
                        if cj >= 0:
                            B[ci, o + cj] += block[i, j]


@njit(cache=True)
def _static_static(corner, off_a, off_b, cols_a, cols_b, Va, Vb, same):
    """``J_a^T J_b`` of two static roles (the same one when ``same``) into the corner."""
    N, G = Va.shape[0], Va.shape[1]
    ca, cb = Va.shape[3], Vb.shape[3]
    block = np.empty((ca, cb))
    for n in range(N):
        for g in range(G):
            _tile_product(Va, Vb, n, g, block)
            for i in range(ca):
                ci = cols_a[g, i]
                if ci < 0:
                    continue
                for j in range(cb):
                    cj = cols_b[g, j]
                    if cj < 0:
                        continue
                    ri, rj = off_a[n] + ci, off_b[n] + cj
                    corner[ri, rj] += block[i, j]
                    if not same:
                        corner[rj, ri] += block[i, j]


@njit(cache=True)
def _gradient(target, rows, off, groups, cols, V, b):
    """``target[rows[n], off[n] + cols] += V^T b`` over each item's groups (``g = -J^T r``)."""
    N, G, r, c = V.shape
    for n in range(N):
        for g in range(G):
            for k in range(r):
                row = groups[g, k]
                if row < 0:
                    continue
                bk = b[n, row]
                if bk == 0.0:
                    continue
                for i in range(c):
                    ci = cols[g, i]
                    if ci >= 0:
                        target[rows[n], off[n] + ci] += V[n, g, k, i] * bk


# --------------------------------------------------------------------------
# GTSAM's elimination of the same system (the reference solver)
# --------------------------------------------------------------------------


def static_keys(layout: Layout) -> list[tuple[int, slice]]:
    """(GTSAM key, columns among the statics) of each static unknown: the
    bone lengths, then each IMU's calibration, then the headset's clock."""
    out = [(keys.lengths(), layout.length_columns)]
    for i in range(layout.num_imus):
        o = layout.imu_offset(i)
        out.append((keys.imu_calibration(i), slice(o, o + CALIBRATION_DIM)))
    c = layout.headset_clock_column
    out.append((keys.headset_clock_offset(), slice(c, c + 1)))
    return out


def to_gtsam(
    system: BandedSystem, layout: Layout, damping: tuple[np.ndarray, np.ndarray], active_static: np.ndarray
) -> tuple[gtsam.GaussianFactorGraph, gtsam.Ordering]:
    """The damped system as GTSAM Hessian factors (one per frame and its two
    successors, per frame and static unknown, per static unknown and pair of
    them; the damping as unary factors), and the time-ordered elimination
    ordering (frames, then the statics): ``graph.optimize(ordering)`` solves it."""
    T = layout.num_frames
    graph = gtsam.GaussianFactorGraph()
    zero = np.zeros((NV, NV))
    for t in range(T):
        k = [keys.config(t + i) for i in range(min(BANDWIDTH + 1, T - t))]
        g0, z = system.g_frames[t], np.zeros(NV)
        if len(k) == 1:
            graph.push_back(gtsam.HessianFactor(k[0], system.band[t, 0], g0, 0.0))
        elif len(k) == 2:
            graph.push_back(gtsam.HessianFactor(k[0], k[1], system.band[t, 0], system.band[t, 1], g0, zero, z, 0.0))
        else:
            b = system.band[t]
            graph.push_back(gtsam.HessianFactor(k[0], k[1], k[2], b[0], b[1], b[2], g0, zero, zero, z, zero, z, 0.0))
    # a static key with some columns held keeps them at 0: no coupling, unit diagonal, no gradient, no damping
    held = ~np.asarray(active_static, dtype=bool)
    border = np.where(held[None, None, :], 0.0, system.border)
    corner = np.where(held[:, None] | held[None, :], 0.0, system.corner) + np.diag(held.astype(float))
    g_static = np.where(held, 0.0, system.g_static)
    statics = [(key, cols) for key, cols in static_keys(layout) if np.any(active_static[cols])]
    for key, cols in statics:
        d = cols.stop - cols.start
        for t in range(T):
            C = border[t][:, cols]
            if np.any(C != 0):
                graph.push_back(gtsam.HessianFactor(keys.config(t), key, zero, C, np.zeros(NV), np.zeros((d, d)), np.zeros(d), 0.0))
    for a, (key_a, cols_a) in enumerate(statics):
        graph.push_back(gtsam.HessianFactor(key_a, corner[cols_a, cols_a], g_static[cols_a], 0.0))
        for key_c, cols_c in statics[a + 1:]:
            block = corner[cols_a, cols_c]
            if np.any(block != 0):
                da, dc = block.shape
                graph.push_back(gtsam.HessianFactor(key_a, key_c, np.zeros((da, da)), block, np.zeros(da), np.zeros((dc, dc)), np.zeros(dc), 0.0))
    d_frames, d_static = damping
    d_static = np.where(held, 0.0, d_static)
    unary = [(keys.config(t), d_frames[t]) for t in range(T)] + [(key, d_static[cols]) for key, cols in statics]
    for key, d in unary:
        graph.add(gtsam.JacobianFactor(key, np.diag(np.sqrt(d)), np.zeros(len(d)), gtsam.noiseModel.Unit.Create(len(d))))
    ordering = gtsam.Ordering()
    for key in [keys.config(t) for t in range(T)] + [key for key, _ in statics]:
        ordering.push_back(key)
    return graph, ordering


def solve_gtsam(
    system: BandedSystem, layout: Layout, damping: tuple[np.ndarray, np.ndarray], active_static: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``(G + D) dx = g`` by GTSAM's multifrontal Cholesky: (T, 75) frames, (S,) statics (0 where inactive)."""
    graph, ordering = to_gtsam(system, layout, damping, active_static)
    delta = graph.optimize(ordering)
    dx_frames = np.stack([delta.at(keys.config(t)) for t in range(layout.num_frames)]) if layout.num_frames else np.zeros((0, NV))
    dx_static = np.zeros(layout.num_static)
    for key, cols in static_keys(layout):
        if delta.exists(key):
            dx_static[cols] = delta.at(key)
    return dx_frames, dx_static
