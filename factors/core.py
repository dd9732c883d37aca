"""What every factor family shares: the body state, linearisations, robust
whitening, and the wrapper that turns a family into a GTSAM ``CustomFactor``.

A family is written once, as a function vectorised over N *items* (one item
= one factor, e.g. one camera frame), that returns a :class:`Linearization`:
whitened residuals and their Jacobians with respect to named *roles*:

* ``frame0``, ``frame1``, ``frame2``: the 75-tangent of the body
  configuration of the item's frames (:mod:`egograph.body.model` layout:
  root [omega, v], then the 23 joint rotations, all right perturbations),
* ``lengths``: the 23 bone lengths [m],
* ``calibration``: one IMU's [mounting rotation (3, right perturbation of
  ``R_seg_imu``), heading (1, [rad]), clock offset (1, [s])]
  (:data:`CALIBRATION_DIM`),
* ``headset_clock``: the headset's clock offset (1, [s]) against the cameras.

Each Jacobian comes as :class:`Tiles` over row groups of the residual (the
columns each group touches), which the solvers add straight into the
block-banded normal equations (:mod:`egograph.solvers.normal_equations`;
one numpy call per family for the whole recording, the families listed in
:mod:`egograph.solvers.graph`); :func:`custom_factor` wraps the same
function as a nonlinear ``gtsam.CustomFactor`` over the keys of
:mod:`egograph.keys`, for the Jacobian tests. Both therefore share one
residual and one Jacobian.

Residuals come out whitened: each family divides by sigmas in physical
units and applies its robust kernel per measurement (:func:`robust_whiten`),
so the GTSAM noise model is the unit one. Per-measurement robustness inside
a per-frame factor is why the kernel is applied here rather than with
``noiseModel.Robust`` (which would down-weight the whole frame).
"""

from __future__ import annotations

from collections.abc import Callable
import dataclasses
from dataclasses import dataclass, field, fields
from functools import cached_property

import gtsam
import numpy as np
from numba import njit

from egograph import keys, lie
from egograph.body import skeleton as sk
from egograph.body.model import NV, BodyModel, Kinematics

FRAME_ROLES = ("frame0", "frame1", "frame2")
CALIBRATION_DIM = 5
"""One IMU's calibration tangent: mounting rotation (3), heading (1) [rad],
clock offset (1) [s]."""
CALIBRATION_MOUNTING = np.arange(3)
"""The mounting rotation's columns in that tangent."""
CALIBRATION_HEADING = 3
"""The heading's column in that tangent."""
ROLE_DIMS = {
    "frame0": NV, "frame1": NV, "frame2": NV, "lengths": sk.NUM_BONES, "calibration": CALIBRATION_DIM, "headset_clock": 1,
}
KERNELS = ("huber", "cauchy")


@dataclass(frozen=True)
class BodyBatch:
    """N body configurations of one body (shared bone lengths).

    Attributes:
        body: the body model with the current bone lengths.
        T_world_pelvis: (N, 4, 4) root poses.
        R_local: (N, 23, 3, 3) joint rotations.
    """

    body: BodyModel
    T_world_pelvis: np.ndarray
    R_local: np.ndarray

    @cached_property
    def kin(self) -> Kinematics:
        return self.body.forward_kinematics(self.T_world_pelvis, self.R_local)

    @property
    def num_frames(self) -> int:
        return int(self.T_world_pelvis.shape[0])

    @staticmethod
    def concatenate(batches: "list[BodyBatch]") -> "BodyBatch":
        """The frames of ``batches`` (one body) in order, as one batch."""
        return BodyBatch(
            batches[0].body,
            np.concatenate([b.T_world_pelvis for b in batches]),
            np.concatenate([b.R_local for b in batches]),
        )

    def take(self, frames: np.ndarray) -> "BodyBatch":
        """The configurations of ``frames`` (indices into this batch), with
        their share of the forward kinematics where it is already computed
        (every family takes its frames from one batch)."""
        frames = np.asarray(frames)
        out = BodyBatch(self.body, self.T_world_pelvis[frames], self.R_local[frames])
        if "kin" in self.__dict__:
            out.__dict__["kin"] = Kinematics(self.kin.R_world_seg[frames], self.kin.p_world_joint[frames])
        return out

    def points(self, segments: np.ndarray, p_seg_point: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World points (N, P, 3) [m] fixed on segments, with their Jacobians
        w.r.t. the configuration (N, P, 3, 75) and the bone lengths (N, P, 3, 23)
        (:meth:`memo`: once per batch and set of points)."""
        segments, p_seg_point = np.asarray(segments, dtype=np.int64), np.asarray(p_seg_point, dtype=float)

        def compute():
            return (
                self.kin.points(segments, p_seg_point),
                self.body.point_jacobians(self.kin, segments, p_seg_point),
                self.body.length_jacobians(self.kin, segments, p_seg_point),
            )

        return self.memo(("points", segments.tobytes(), p_seg_point.tobytes()), compute)

    def memo(self, key: tuple, compute: Callable):
        """``compute()`` once per batch and ``key``, so that the families
        linearised on the same frames share their kinematic terms (the
        keypoints of every camera and the headset one head frame, the floor
        and the contacts one set of sole points). The result's arrays are
        made read-only: a caller that changed them in place would change
        them for the next family."""
        store = self.__dict__.setdefault("_memo", {})
        if key not in store:
            value = compute()
            parts = value if isinstance(value, tuple) else [getattr(value, f.name) for f in fields(value)]
            for part in parts:
                part.flags.writeable = False
            store[key] = value
        return store[key]


@dataclass(frozen=True)
class CalibrationState:
    """Current rig calibration: ``R_seg_imu`` (I, 3, 3), heading [rad] (I,)
    and clock offset [s] (I,) of each IMU: IMU ``i``'s stamps are true
    (camera) time plus ``clock_offset_s[i]``; None means 0 for every IMU;
    ``headset_clock_offset_s`` [s]: the headset's stamps minus true time."""

    R_seg_imu: np.ndarray
    heading: np.ndarray
    clock_offset_s: np.ndarray | None = None
    headset_clock_offset_s: float = 0.0

    def __post_init__(self) -> None:
        if self.clock_offset_s is None:
            object.__setattr__(self, "clock_offset_s", np.zeros(np.shape(self.heading)))

    def retract(self, delta: np.ndarray, headset_clock_delta_s: float = 0.0) -> "CalibrationState":
        """The calibration moved by increments (I, :data:`CALIBRATION_DIM`):
        ``R_seg_imu Exp(d[0:3])``, ``heading + d[3]``, ``clock_offset_s + d[4]``,
        and the headset's clock offset by ``headset_clock_delta_s``."""
        d = np.asarray(delta, dtype=float).reshape(-1, CALIBRATION_DIM)
        R = self.R_seg_imu @ lie.so3_exp(d[:, :3]) if len(d) else np.array(self.R_seg_imu, dtype=float, copy=True)
        return CalibrationState(
            R, self.heading + d[:, 3], self.clock_offset_s + d[:, 4], self.headset_clock_offset_s + float(headset_clock_delta_s)
        )


@dataclass(frozen=True)
class Tiles:
    """One role's Jacobian as dense tiles over its linearisation's row groups.

    ``J[n, groups[g, k], cols[g, i]] = values[n, g, k, i]`` for every item
    ``n``, group ``g``, row ``k`` and column ``i`` of the group (``groups``
    and ``cols`` padded with -1, whose entries are zero); every entry of
    ``J`` outside the tiles is zero. A smoothness prior's per-joint 3 x 3
    blocks or a keypoint's chain of joints are tiles; the normal equations
    then cost the tiles' products, not those of dense (m, 75) rows.

    Attributes:
        cols: (G, c) int64 columns of the role's tangent (-1: padding).
        values: (N, G, r, c) the tiles.
    """

    cols: np.ndarray
    values: np.ndarray


@dataclass(frozen=True)
class Linearization:
    """Whitened residuals of N items of one family and their Jacobians.

    Attributes:
        family: family name (for reporting).
        frames: (N, F) frame index of each frame role of each item.
        residual: (N, m) whitened residual (robust kernel applied).
        groups: (G, r) int64 rows of ``residual`` in each group (-1: padding);
            the groups are disjoint (rows in none have no Jacobian).
        imu: (N,) IMU index of the ``calibration`` role, if any.
        raw: optional (N, ...) residual in physical units, for inspection.
        given_tiles / given_jacobians: the Jacobians as made, role ->
            :class:`Tiles` over ``groups`` or role -> dense (N, m, dim);
            exactly one of them is set.

    :meth:`tiled` and :meth:`dense` make one; :attr:`tiles` and
    :attr:`jacobians` give either form, converted on first use (the
    offline assembly reads the tiles, the stream the dense form, so neither
    pays for the other's).
    """

    family: str
    frames: np.ndarray
    residual: np.ndarray
    groups: np.ndarray
    imu: np.ndarray | None = None
    raw: np.ndarray | None = None
    meta: dict = field(default_factory=dict)
    given_tiles: dict[str, Tiles] | None = field(default=None, repr=False)
    given_jacobians: dict[str, np.ndarray] | None = field(default=None, repr=False)

    @classmethod
    def tiled(
        cls,
        family: str,
        frames: np.ndarray,
        residual: np.ndarray,
        tiles: dict[str, Tiles],
        groups: np.ndarray,
        *,
        imu: np.ndarray | None = None,
        raw: np.ndarray | None = None,
        meta: dict | None = None,
    ) -> "Linearization":
        """From Jacobians as tiles over ``groups``."""
        return cls(family, np.asarray(frames), np.asarray(residual, dtype=float), np.asarray(groups, np.int64), imu, raw,
                   {} if meta is None else meta, given_tiles=tiles)  # fmt: skip

    @classmethod
    def dense(
        cls,
        family: str,
        frames: np.ndarray,
        residual: np.ndarray,
        jacobians: dict[str, np.ndarray],
        *,
        groups: np.ndarray | None = None,
        imu: np.ndarray | None = None,
        raw: np.ndarray | None = None,
        meta: dict | None = None,
    ) -> "Linearization":
        """From dense Jacobians role -> (N, m, dim), to be tiled over
        ``groups`` (default: one group of every row): each group's tile keeps
        the columns that are non-zero in any of its rows and items, so the
        tiles are exact."""
        residual = np.asarray(residual, dtype=float)
        groups = np.arange(residual.shape[1], dtype=np.int64)[None] if groups is None else np.asarray(groups, np.int64)
        covered = np.zeros(residual.shape[1], dtype=bool)
        covered[groups[groups >= 0]] = True
        if not covered.all():  # rows in no group have no Jacobian
            jacobians = {role: J * covered[None, :, None] for role, J in jacobians.items()}
        return cls(family, np.asarray(frames), residual, groups, imu, raw, {} if meta is None else meta,
                   given_jacobians=dict(jacobians))  # fmt: skip

    @property
    def cost(self) -> np.ndarray:
        """(N,) cost of each item, 0.5 ||r||^2 (robust cost where a kernel is used)."""
        return 0.5 * np.sum(self.residual**2, axis=1)

    @property
    def roles(self) -> tuple[str, ...]:
        """The roles with a Jacobian."""
        return tuple(self.given_tiles if self.given_tiles is not None else self.given_jacobians)

    @cached_property
    def tiles(self) -> dict[str, Tiles]:
        """role -> its Jacobian as :class:`Tiles` over ``groups``."""
        if self.given_tiles is not None:
            return self.given_tiles
        return {role: tile_dense(J, self.groups) for role, J in self.given_jacobians.items()}

    @cached_property
    def jacobians(self) -> dict[str, np.ndarray]:
        """role -> (N, m, dim) the dense Jacobian of ``residual``."""
        if self.given_jacobians is not None:
            return self.given_jacobians
        n, m = self.residual.shape
        out = {}
        for role, t in self.given_tiles.items():
            J = np.zeros((n, m + 1, ROLE_DIMS[role] + 1))  # row / column -1 (padding) lands in the extra one
            rows = self.groups[:, :, None]
            J[:, rows, t.cols[:, None, :]] = t.values
            out[role] = J[:, :m, : ROLE_DIMS[role]]
        return out

    def with_jacobians(self, jacobians: dict[str, np.ndarray], residual: np.ndarray | None = None) -> "Linearization":
        """The same items with other dense Jacobians (and residual), over the same groups."""
        r = self.residual if residual is None else residual
        return Linearization.dense(
            self.family, self.frames, r, jacobians, groups=self.groups, imu=self.imu, raw=self.raw, meta=self.meta
        )

    def without(self, role: str) -> "Linearization":
        """The same items with ``role`` held (its Jacobian dropped)."""
        if self.given_tiles is not None:
            return dataclasses.replace(self, given_tiles={r: t for r, t in self.given_tiles.items() if r != role})
        return dataclasses.replace(self, given_jacobians={r: J for r, J in self.given_jacobians.items() if r != role})

    def with_items_zeroed(self, role: str, items: np.ndarray, columns: np.ndarray | None = None) -> "Linearization":
        """``role``'s Jacobian zeroed on ``items`` (N,) bool, in its tangent's
        ``columns`` (all when None): those items no longer inform them."""
        if self.given_tiles is not None:
            if columns is not None:
                raise ValueError(f"{self.family}: columns of a tiled role cannot be zeroed")
            t = self.given_tiles[role]
            values = t.values.copy()
            values[items] = 0.0
            return dataclasses.replace(self, given_tiles={**self.given_tiles, role: Tiles(t.cols, values)})
        J = self.given_jacobians[role].copy()
        if columns is None:
            J[items] = 0.0
        else:
            J[np.ix_(np.flatnonzero(items), np.arange(J.shape[1]), np.asarray(columns))] = 0.0
        return dataclasses.replace(self, given_jacobians={**self.given_jacobians, role: J})

    def __post_init__(self):
        if (self.given_tiles is None) == (self.given_jacobians is None):
            raise ValueError(f"{self.family}: give the Jacobians either as tiles or dense, exactly one")
        n, m = self.residual.shape
        if self.given_jacobians is not None:
            _check_roles(self.family, self.residual, self.given_jacobians)
            return
        G, r = self.groups.shape
        for role, t in self.given_tiles.items():
            if role not in ROLE_DIMS:
                raise ValueError(f"{self.family}: unknown role {role!r}")
            if t.cols.shape[0] != G or t.values.shape[:3] != (n, G, r) or t.values.shape[3] != t.cols.shape[1]:
                raise ValueError(
                    f"{self.family}: tiles of {role} have cols {t.cols.shape} and values {t.values.shape}, "
                    f"expected ({G}, c) and ({n}, {G}, {r}, c)"
                )


def _check_roles(family: str, residual: np.ndarray, jacobians: dict[str, np.ndarray]) -> None:
    n, m = residual.shape
    for role, J in jacobians.items():
        if role not in ROLE_DIMS:
            raise ValueError(f"{family}: unknown role {role!r}")
        if J.shape != (n, m, ROLE_DIMS[role]):
            raise ValueError(f"{family}: Jacobian {role} has shape {J.shape}, expected {(n, m, ROLE_DIMS[role])}")


def row_groups(m: int, size: int) -> np.ndarray:
    """(m // size, size) consecutive groups of ``size`` rows of an m-row residual."""
    return np.arange(m, dtype=np.int64).reshape(-1, size)


def tile_dense(J: np.ndarray, groups: np.ndarray) -> Tiles:
    """Dense (N, m, dim) rows as tiles over ``groups`` (G, r): per group, the
    columns non-zero in any of its rows and items (in order), -1 padded."""
    J = np.asarray(J, dtype=float)
    n, m, dim = J.shape
    groups = np.asarray(groups, dtype=np.int64)
    G, r = groups.shape
    cols = tile_columns(_used_columns(J, groups))
    if cols.shape[1] > TILE_DENSE_FRACTION * dim:
        cols = np.broadcast_to(np.arange(dim, dtype=np.int64), (G, dim))
        if G * r == m and np.array_equal(groups.reshape(-1), np.arange(m)):
            return Tiles(cols, J.reshape(n, G, r, dim))  # consecutive groups: a view
    values = np.empty((n, G, r, cols.shape[1]))
    _gather_tiles(J, groups, np.ascontiguousarray(cols), values)
    return Tiles(cols, values)


def tile_columns(used: np.ndarray) -> np.ndarray:
    """(G, c) int64 columns of tiles from (G, dim) bool ``used``: each
    group's used columns in order, -1 padded to the widest group's count."""
    width = max(int(used.sum(axis=1).max(initial=0)), 1)
    order = np.argsort(~used, axis=1, kind="stable")[:, :width]  # the used columns first, in order
    return np.where(np.take_along_axis(used, order, axis=1), order, -1).astype(np.int64)


def load_compiled_kernels() -> None:
    """Start numba in this process by calling one (cached) kernel: the
    first compiled call in a process loads numba's runtime, about 0.5 s
    here, which a stream would otherwise pay on its first frame
    (:class:`~egograph.solvers.fixed_lag.FixedLagEstimator` calls this when
    it is made). The other kernels' cached code then loads in milliseconds."""
    _used_columns(np.zeros((1, 1, 1)), np.full((1, 1), -1, dtype=np.int64))


@njit(cache=True)
def _used_columns(J, groups):
    """(G, dim) bool: the columns non-zero (or NaN) in any item's rows of each group."""
    N, dim = J.shape[0], J.shape[2]
    G, r = groups.shape
    used = np.zeros((G, dim), dtype=np.bool_)
    for g in range(G):
        for k in range(r):
            row = groups[g, k]
            if row < 0:
                continue
            for n in range(N):
                for d in range(dim):
                    if J[n, row, d] != 0.0:
                        used[g, d] = True
    return used


@njit(cache=True)
def _gather_tiles(J, groups, cols, out):
    """``out[n, g, k, i] = J[n, groups[g, k], cols[g, i]]`` (0 where either is -1)."""
    N = J.shape[0]
    G, r = groups.shape
    c = cols.shape[1]
    for n in range(N):
        for g in range(G):
            for k in range(r):
                row = groups[g, k]
                for i in range(c):
                    col = cols[g, i]
                    out[n, g, k, i] = J[n, row, col] if row >= 0 and col >= 0 else 0.0


TILE_DENSE_FRACTION = 0.6
"""A group whose rows use more than this share of the columns keeps them all
(gathering would cost more than the products it saves)."""


# --------------------------------------------------------------------------
# robust whitening
# --------------------------------------------------------------------------


def check_kernel(owner: str, kernel: str | None, threshold: float) -> None:
    """ValueError unless ``kernel`` is one of :data:`KERNELS` (or None) with a
    positive ``threshold``; ``owner`` names the config in the message."""
    if kernel is None:
        return
    if kernel not in KERNELS:
        raise ValueError(f"{owner}: unknown robust kernel {kernel!r}; use one of {KERNELS} or None")
    if not threshold > 0:
        raise ValueError(f"{owner}.kernel_threshold must be > 0, got {threshold}")


def robust_whiten(
    e: np.ndarray, jacobians: dict[str, np.ndarray], kernel: str | None, threshold: float
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Apply a robust kernel to each measurement of whitened residuals.

    Args:
        e: (N, P, d) whitened residual of P measurements per item.
        jacobians: role -> (N, P, d, n) Jacobians of ``e``.
        kernel: "huber", "cauchy" or None (least squares).
        threshold: kernel width in whitened units (sigmas).

    Returns ``(r, J)`` flattened to (N, P*d) and (N, P*d, n), where
    ``r = phi(s) e / s`` with ``phi = sqrt(2 rho(s))`` and ``s = ||e||``, so
    that ``0.5 ||r||^2`` is exactly the robust cost ``sum rho(s)`` and
    Gauss-Newton on ``r`` has the robust problem's stationary points. The
    Jacobian is exact: ``dr = [phi/s (I - u u^T) + phi' u u^T] de``.
    """
    n, P, d = e.shape
    r, out = robust_whiten_measurements(e, jacobians, kernel, threshold)
    return r, {role: J.reshape(n, P * d, -1) for role, J in out.items()}


def robust_whiten_measurements(
    e: np.ndarray, jacobians: dict[str, np.ndarray], kernel: str | None, threshold: float
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """:func:`robust_whiten` with each measurement's Jacobian kept apart,
    role -> (N, P, d, n) (for tiles of one measurement each, where ``n``
    may be a measurement's own few columns)."""
    n, P, d = e.shape
    if kernel is None:
        return e.reshape(n, P * d), dict(jacobians)
    r, M = robust_whitening(e, kernel, threshold)
    return r, {role: measurement_products(M, J) for role, J in jacobians.items()}


def robust_whitening(e: np.ndarray, kernel: str | None, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """The robust residual (N, P*d) of :func:`robust_whiten` and the (N, P,
    d, d) matrices ``M`` of each measurement's ``dr = M de`` (the identity
    for least squares), for families that chain ``M`` into their own
    Jacobians.

    Huber: ``rho = s^2 / 2`` for ``s <= k``, else ``k s - k^2 / 2``; Cauchy:
    ``rho = k^2 / 2 log(1 + (s / k)^2)``. ``M = phi/s I + (phi' - phi/s) u u^T``
    (``u = e / s``; the identity as ``s -> 0``)."""
    n, P, d = e.shape
    if kernel is None:
        return e.reshape(n, P * d), np.broadcast_to(np.eye(d), (n, P, d, d))
    if kernel not in KERNELS:
        raise ValueError(f"unknown robust kernel {kernel!r}; use one of {KERNELS} or None")
    r, M = np.empty((n * P, d)), np.empty((n * P, d, d))
    _robust_whitening(np.ascontiguousarray(e, dtype=float).reshape(-1, d), KERNELS.index(kernel), float(threshold), r, M)
    return r.reshape(n, P * d), M.reshape(n, P, d, d)


@njit(cache=True)
def _robust_whitening(e, kernel, k, r, M):
    """:func:`robust_whitening` measurement by measurement (``kernel``: index
    in :data:`KERNELS`); compiled because the stream whitens one frame's few
    measurements per call, where numpy's per-operation overhead was the cost."""
    d = e.shape[1]
    for n in range(e.shape[0]):
        s = 0.0
        for i in range(d):
            s += e[n, i] * e[n, i]
        s = np.sqrt(s)
        if kernel == 0:  # huber
            rho, drho = (0.5 * s * s, s) if s <= k else (k * s - 0.5 * k * k, k)
        else:  # cauchy
            q = (s / k) ** 2
            rho, drho = 0.5 * k * k * np.log1p(q), s / (1.0 + q)
        phi = np.sqrt(2.0 * rho)
        if s < 1e-9:  # phi(s)/s -> 1 as s -> 0
            for i in range(d):
                r[n, i] = e[n, i]
                for j in range(d):
                    M[n, i, j] = 1.0 if i == j else 0.0
            continue
        scale = phi / s
        coef = drho / (phi if phi > 0 else 1.0) - scale
        for i in range(d):
            r[n, i] = scale * e[n, i]
            for j in range(d):
                M[n, i, j] = (scale if i == j else 0.0) + coef * (e[n, i] / s) * (e[n, j] / s)


def measurement_products(M: np.ndarray, J: np.ndarray) -> np.ndarray:
    """``M @ J`` of (N, P, d, d) and (N, P, d, c) stacks: numpy's batched
    matmul of 3 x 3 matrices is loop overhead, a compiled loop is not."""
    out = np.empty(M.shape[:3] + J.shape[3:])
    _measurement_products(M, J, out)
    return out


@njit(cache=True)
def _measurement_products(M, J, out):
    N, P, d, c = J.shape
    for n in range(N):
        for p in range(P):
            for i in range(d):
                for k in range(c):
                    acc = 0.0
                    for j in range(d):
                        acc += M[n, p, i, j] * J[n, p, j, k]
                    out[n, p, i, k] = acc


# --------------------------------------------------------------------------
# nonlinear CustomFactor wrapper
# --------------------------------------------------------------------------

LinearizeOne = Callable[[dict[str, BodyBatch], np.ndarray | None, CalibrationState | None], Linearization]
"""A family bound to one measurement: (frame batches by role, lengths, calibration) -> Linearization."""


def frame_keys(t: int) -> list[int]:
    """The nonlinear keys of frame ``t``: root, then the 23 joints."""
    return [keys.root(t)] + [keys.joint(t, j) for j in range(1, sk.NUM_JOINTS)]


def read_frame(values: gtsam.Values, t: int, body: BodyModel) -> BodyBatch:
    """Frame ``t``'s configuration (N = 1) from nonlinear ``values``."""
    T = values.atPose3(keys.root(t)).matrix()[None]
    R = np.stack([values.atRot3(keys.joint(t, j)).matrix() for j in range(1, sk.NUM_JOINTS)])[None]
    return BodyBatch(body, T, R)


def custom_factor(
    linearize_one: LinearizeOne,
    body: BodyModel,
    frames: tuple[int, ...],
    dim: int,
    uses_lengths: bool = False,
    imu: int | None = None,
    uses_headset_clock: bool = False,
) -> gtsam.CustomFactor:
    """A ``gtsam.CustomFactor`` with a ``dim``-dimensional (whitened) error
    over the nonlinear keys of ``frames`` (and the bone lengths / IMU ``imu``
    calibration / the headset's clock offset when used), computing error and
    Jacobians with ``linearize_one``. Without ``uses_lengths`` the body's own
    lengths hold."""
    factor_keys: list[int] = []
    for t in frames:
        factor_keys += frame_keys(t)
    if uses_lengths:
        factor_keys.append(keys.lengths())
    if imu is not None:
        factor_keys += [keys.mounting(imu), keys.heading(imu), keys.clock_offset(imu)]
    if uses_headset_clock:
        factor_keys.append(keys.headset_clock_offset())

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list[np.ndarray] | None) -> np.ndarray:
        b = body
        lengths = None
        if uses_lengths:
            lengths = np.asarray(values.atVector(keys.lengths()), dtype=float)
            b = body.with_bone_lengths(lengths)
        batches = {FRAME_ROLES[f]: read_frame(values, t, b) for f, t in enumerate(frames)}
        calib = None
        headset_clock = float(values.atVector(keys.headset_clock_offset())[0]) if uses_headset_clock else 0.0
        if imu is not None:
            calib = CalibrationState(
                values.atRot3(keys.mounting(imu)).matrix()[None],
                np.asarray(values.atVector(keys.heading(imu)), dtype=float),
                np.asarray(values.atVector(keys.clock_offset(imu)), dtype=float),
                headset_clock,
            )
        elif uses_headset_clock:
            calib = CalibrationState(np.zeros((0, 3, 3)), np.zeros(0), None, headset_clock)
        lin = linearize_one(batches, lengths, calib)
        if H is not None:
            blocks: list[np.ndarray] = []
            for f in range(len(frames)):
                J = lin.jacobians.get(FRAME_ROLES[f], np.zeros((1, lin.residual.shape[1], NV)))[0]
                blocks += [J[:, 0:6]] + [J[:, 6 + 3 * i: 9 + 3 * i] for i in range(sk.NUM_BONES)]
            if uses_lengths:
                blocks.append(lin.jacobians["lengths"][0])
            if imu is not None:
                Jc = lin.jacobians["calibration"][0]
                blocks += [Jc[:, 0:3], Jc[:, 3:4], Jc[:, 4:5]]
            if uses_headset_clock:
                blocks.append(lin.jacobians["headset_clock"][0])
            for i, block in enumerate(blocks):
                H[i] = np.ascontiguousarray(block)
        return lin.residual[0]

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(dim), gtsam.KeyVector(factor_keys), error)


def insert_frame(values: gtsam.Values, t: int, T_world_pelvis: np.ndarray, R_local: np.ndarray) -> None:
    """Insert frame ``t``'s configuration into nonlinear ``values``."""
    values.insert(keys.root(t), gtsam.Pose3(T_world_pelvis))
    for j in range(1, sk.NUM_JOINTS):
        values.insert(keys.joint(t, j), gtsam.Rot3(R_local[j - 1]))


def retract_configuration(
    T_world_pelvis: np.ndarray, R_local: np.ndarray, dx: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Apply (N, 75) tangent increments: ``T <- T Exp([omega, v])`` (the
    SE(3) exponential, as GTSAM's Pose3 Expmap) and ``R_j <- R_j Exp(delta_j)``."""
    n = dx.shape[0]
    dT = lie.se3_exp(dx[:, 0:6])
    return T_world_pelvis @ dT, R_local @ lie.so3_exp(dx[:, 6:].reshape(n, sk.NUM_BONES, 3))
