"""The Gauss-Newton system of linearised factors, as GTSAM ``HessianFactor`` s.

::

    items of every family (frames f, statics s: bone lengths, IMU calibrations)
        frame rows   ──> one factor per set of frames     G_ff, g_f, f
        f x s blocks ──> one factor per (frame, static)   G_fs (zero diagonal blocks)
        s x s blocks ──> one factor per static unknown    G_ss, g_s (and per pair of them)

The system is ``G dx = g`` with ``G = J^T J`` and ``g = -J^T r`` over the
whitened residuals ``r`` of :class:`~egograph.factors.core.Linearization`;
``graph.error(dx)`` is the linearised cost ``0.5 ||J dx + r||^2``. Items of
any family that touch the same frames are summed into one factor, so the
graph has a few factors per frame and GTSAM eliminates it by Cholesky.

The gradient per key comes with the system, so that the solver predicts a
damped step's decrease without evaluating the graph
(:func:`predicted_decrease`). Measured (walk clip, 195 frames, CPU per
assembly at the initial estimate, min of 7, alternating): 206-285 ms when
the frame x static blocks of every item were summed per pair of unknowns
by sorting, 134-176 ms with them added straight into one dense array per
static unknown (:func:`_add_static_factors`); the same system (the solved
step equal to 5e-13). Earlier (same clip): 1391 factors against 2362 when
two- and three-frame items kept their own frame blocks (209-213 against
229-234 ms), and the items as ``JacobianFactor`` s of their own rows were
no faster. Tried and not kept: multiplying a family's rows by the few
columns each touches (the smoothness prior's per-joint blocks; scattering
those products into the frames' blocks cost more than the dense product),
and one dense Hessian per set of three frames instead of its six blocks
(memory-bound).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import gtsam
import numpy as np

from egograph import keys
from egograph.body.model import NV
from egograph.factors.core import Linearization

MAX_FRAME_ROLES = 3


class NormalEquations(NamedTuple):
    """The Gauss-Newton system ``G dx = g`` of some linearisations.

    Attributes:
        graph: its factors; ``graph.error(dx)`` = ``0.5 ||J dx + r||^2``.
        diagonal: key -> the diagonal of its ``G`` block (for Marquardt damping).
        gradient: key -> its block of ``g = -J^T r``.
    """

    graph: gtsam.GaussianFactorGraph
    diagonal: dict[int, np.ndarray]
    gradient: dict[int, np.ndarray]


@dataclass(frozen=True)
class _Part:
    """The active items of one linearisation, by unknown.

    frames (N, k) frame ids of its k frame roles; frame_J k arrays (N, r,
    75); statics: per static role, its keys (N,) and Jacobian (N, r, d);
    b (N, r) = -residual.
    """

    frames: np.ndarray
    frame_J: list[np.ndarray]
    statics: list[tuple[np.ndarray, np.ndarray]]
    b: np.ndarray


def _part(lin: Linearization) -> _Part | None:
    """``lin`` without its inactive items (no Jacobian: an inactive hinge); None if none is active."""
    active = np.zeros(lin.residual.shape[0], dtype=bool)
    for J in lin.jacobians.values():
        active |= np.any(J != 0, axis=(1, 2))
    n = int(active.sum())
    if n == 0:
        return None
    sel = slice(None) if n == len(active) else active  # a view when every item is active
    frame_roles = sorted(r for r in lin.jacobians if r.startswith("frame"))
    if len(frame_roles) > MAX_FRAME_ROLES:
        raise ValueError(f"{lin.family}: at most {MAX_FRAME_ROLES} frame roles, got {frame_roles}")
    statics = []
    for role, J in lin.jacobians.items():
        if role == "lengths":
            ids = np.full(n, keys.lengths(), dtype=np.uint64)
        elif role == "calibration":
            ids = np.array([keys.imu_calibration(i) for i in np.asarray(lin.imu)[sel]], dtype=np.uint64)
        else:
            continue
        statics.append((ids, J[sel]))
    frames = np.zeros((n, len(frame_roles)), dtype=np.int64)
    for a, role in enumerate(frame_roles):
        frames[:, a] = lin.frames[sel, int(role[-1])]
    return _Part(frames, [lin.jacobians[r][sel] for r in frame_roles], statics, -lin.residual[sel])


def assemble(lins: list[Linearization]) -> NormalEquations:
    """The Gauss-Newton system of all linearisations (module docstring).

    Items with no Jacobian (inactive hinges) are skipped.
    """
    parts = [p for p in (_part(lin) for lin in lins) if p is not None]
    graph = gtsam.GaussianFactorGraph()
    diagonal, gradient = _KeySums(), _KeySums()
    for k in range(1, MAX_FRAME_ROLES + 1):
        group = [p for p in parts if p.frames.shape[1] == k]
        if group:
            _add_frame_factors(graph, group, diagonal, gradient)
    _add_static_factors(graph, parts, diagonal, gradient)
    return NormalEquations(graph, diagonal.sums(), gradient.sums())


def predicted_decrease(system: NormalEquations, delta: gtsam.VectorValues, damping: dict[int, np.ndarray]) -> float:
    """``0.5 ||r||^2 - 0.5 ||J dx + r||^2`` for ``dx`` = ``delta``, the
    solution of ``(G + diag(damping)) dx = g`` (key -> the damping added to
    each diagonal): ``g^T dx - dx^T G dx / 2 = (g^T dx + dx^T D dx) / 2``."""
    total = 0.0
    for key, g in system.gradient.items():
        if delta.exists(key):
            dx = delta.at(key)
            total += float(g @ dx + dx @ (damping.get(key, 0.0) * dx))
    return 0.5 * total


def marquardt_damping(system: NormalEquations, lam: float) -> dict[int, np.ndarray]:
    """key -> ``lam * diag(G)`` (floored at ``lam * 1e-6``: a direction no factor moves)."""
    return {key: lam * np.maximum(d, 1e-6) for key, d in system.diagonal.items()}


def damped(system: NormalEquations, damping: dict[int, np.ndarray]) -> gtsam.GaussianFactorGraph:
    """``system``'s graph with ``damping`` (key -> added diagonal) as unary factors."""
    out = gtsam.GaussianFactorGraph()
    out.push_back(system.graph)
    for key, d in damping.items():
        out.add(gtsam.JacobianFactor(key, np.diag(np.sqrt(d)), np.zeros(len(d)), _unit(len(d))))
    return out


@lru_cache(maxsize=256)
def _unit(dim: int) -> gtsam.noiseModel.Unit:
    return gtsam.noiseModel.Unit.Create(dim)


# --------------------------------------------------------------------------
# frame blocks
# --------------------------------------------------------------------------


def _add_frame_factors(graph: gtsam.GaussianFactorGraph, parts: list[_Part], diagonal: "_KeySums", gradient: "_KeySums") -> None:
    """One factor per set of frames of ``parts`` (all with the same number k
    of frame roles): their rows stacked into one zero-padded Jacobian per
    set of frames, then ``G = J^T J`` by blocks in batched products."""
    k = parts[0].frames.shape[1]
    uniq, inverse = _unique_rows(np.concatenate([p.frames for p in parts]))
    U = len(uniq)
    rows = np.zeros(U, dtype=np.int64)
    offsets = []
    start = 0
    for p in parts:
        inv = inverse[start:start + len(p.b)]
        start += len(p.b)
        r = p.b.shape[1]
        # items of one set of frames in one part each get their own rows
        order = np.argsort(inv, kind="stable")
        rank = np.empty(len(inv), dtype=np.int64)
        rank[order] = np.arange(len(inv)) - np.searchsorted(inv[order], inv[order])
        offsets.append((inv, rows[inv] + rank * r))
        np.add.at(rows, inv, r)
    R = int(rows.max())
    Jpad = [np.zeros((U, R, NV)) for _ in range(k)]
    bpad = np.zeros((U, R))
    for p, (inv, offset) in zip(parts, offsets):
        rr = offset[:, None] + np.arange(p.b.shape[1])
        for a in range(k):
            Jpad[a][inv[:, None], rr] = p.frame_J[a]
        bpad[inv[:, None], rr] = p.b
    Jt = [np.swapaxes(J, 1, 2) for J in Jpad]
    G = {(a, c): Jt[a] @ Jpad[c] for a in range(k) for c in range(a, k)}
    g = [(Jt[a] @ bpad[..., None])[..., 0] for a in range(k)]
    f = np.sum(bpad**2, axis=1)
    frame_keys = [[keys.config(t) for t in uniq[:, a].tolist()] for a in range(k)]
    for a in range(k):
        diagonal.add(frame_keys[a], np.einsum("uii->ui", G[(a, a)]))
        gradient.add(frame_keys[a], g[a])
    for u in range(U):
        key = [frame_keys[a][u] for a in range(k)]
        if k == 1:
            factor = gtsam.HessianFactor(key[0], G[(0, 0)][u], g[0][u], f[u])
        elif k == 2:
            factor = gtsam.HessianFactor(key[0], key[1], G[(0, 0)][u], G[(0, 1)][u], g[0][u], G[(1, 1)][u], g[1][u], f[u])
        else:
            factor = gtsam.HessianFactor(
                key[0], key[1], key[2],
                G[(0, 0)][u], G[(0, 1)][u], G[(0, 2)][u], g[0][u],
                G[(1, 1)][u], G[(1, 2)][u], g[1][u], G[(2, 2)][u], g[2][u], f[u],
            )
        graph.push_back(factor)


def _unique_rows(frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The distinct rows of (N, k) frame ids >= 0 and the index of each row
    among them (as ``np.unique(..., axis=0, return_inverse=True)``, which
    is several times slower on the few rows of a sliding window)."""
    code = np.zeros(len(frames), dtype=np.int64)
    for a in range(frames.shape[1]):
        code = code * (int(frames.max()) + 1) + frames[:, a]
    _, first, inverse = np.unique(code, return_index=True, return_inverse=True)
    return frames[first], inverse.reshape(-1)


def _add_rows(target: np.ndarray, rows: np.ndarray, values: np.ndarray) -> None:
    """``target[rows] += values``, repeated rows summed."""
    if len(rows) < 2 or np.all(np.diff(np.sort(rows))):
        target[rows] += values
    else:
        np.add.at(target, rows, values)


# --------------------------------------------------------------------------
# static blocks
# --------------------------------------------------------------------------


def _add_static_factors(graph: gtsam.GaussianFactorGraph, parts: list[_Part], diagonal: "_KeySums", gradient: "_KeySums") -> None:
    """The frame x static couplings (one two-key factor per frame and
    static unknown, zero diagonal blocks), and per static unknown its block
    of ``G`` and ``g`` (one-key factors; the static-only items' constant goes
    into the first), plus a two-key factor per coupled pair of static unknowns."""
    with_frames = [p for p in parts if p.statics and p.frames.shape[1]]
    universe = np.unique(np.concatenate([p.frames.reshape(-1) for p in with_frames])) if with_frames else np.zeros(0, np.int64)
    couplings: dict[int, np.ndarray] = {}  # static key -> (len(universe), 75, d)
    G: dict[tuple[int, int], np.ndarray] = {}
    g: dict[int, np.ndarray] = {}
    f = 0.0
    for p in parts:
        if not p.frames.shape[1]:
            f += float(np.sum(p.b**2))
        for n, (ids_a, Ja) in enumerate(p.statics):
            for key_a, sel in _by_key(ids_a):
                Jsel, bsel = Ja[sel], p.b[sel]
                rows_a = Jsel.reshape(-1, Jsel.shape[2])  # every row of every item
                G[(key_a, key_a)] = G.get((key_a, key_a), 0.0) + rows_a.T @ rows_a
                g[key_a] = g.get(key_a, 0.0) + rows_a.T @ bsel.reshape(-1)
                if key_a not in couplings and p.frames.shape[1]:
                    couplings[key_a] = np.zeros((len(universe), NV, Ja.shape[2]))
                for f_role, Jf in enumerate(p.frame_J):
                    rows = np.searchsorted(universe, p.frames[sel, f_role])
                    _add_rows(couplings[key_a], rows, np.swapaxes(Jf[sel], 1, 2) @ Jsel)
            for ids_c, Jc in p.statics[n + 1:]:
                pairs = np.stack([ids_a, ids_c], axis=1)
                for key_a, key_c in np.unique(pairs, axis=0).tolist():
                    sel = (ids_a == key_a) & (ids_c == key_c)
                    block = Ja[sel].reshape(-1, Ja.shape[2]).T @ Jc[sel].reshape(-1, Jc.shape[2])
                    pair, block = ((key_a, key_c), block) if key_a < key_c else ((key_c, key_a), block.T)
                    G[pair] = G.get(pair, 0.0) + block
    frame_keys = [keys.config(t) for t in universe.tolist()]
    zero_frame = (np.zeros((NV, NV)), np.zeros(NV))
    for key, C in couplings.items():
        d = C.shape[2]
        for u in np.flatnonzero(np.any(C != 0, axis=(1, 2))).tolist():
            graph.push_back(gtsam.HessianFactor(frame_keys[u], key, zero_frame[0], C[u], zero_frame[1], np.zeros((d, d)), np.zeros(d), 0.0))
    for (key_a, key_c), block in G.items():
        if key_a == key_c:
            graph.push_back(gtsam.HessianFactor(key_a, block, g[key_a], f))
            f = 0.0
            diagonal.add([key_a], np.diag(block)[None])
            gradient.add([key_a], g[key_a][None])
        elif np.any(block != 0):
            da, dc = block.shape
            graph.push_back(gtsam.HessianFactor(key_a, key_c, np.zeros((da, da)), block, np.zeros(da), np.zeros((dc, dc)), np.zeros(dc), 0.0))


def _by_key(ids: np.ndarray):
    """(key, selection) for each distinct key in ``ids`` (N,)."""
    first = ids[0]
    if np.all(ids == first):
        yield int(first), slice(None)
        return
    for key in np.unique(ids).tolist():
        yield int(key), ids == key


class _KeySums:
    """Vectors summed per key."""

    def __init__(self) -> None:
        self._entries: list[tuple[list[int], np.ndarray]] = []

    def add(self, keys_: list[int], values: np.ndarray) -> None:
        """Add row ``i`` of ``values`` (U, d) to key ``keys_[i]``."""
        self._entries.append((keys_, values))

    def sums(self) -> dict[int, np.ndarray]:
        out: dict[int, np.ndarray] = {}
        for keys_, values in self._entries:
            for key, v in zip(keys_, values):
                out[key] = out[key] + v if key in out else v.copy()
        return out

