"""Block-banded Cholesky of the damped Gauss-Newton system, with a dense static border.

::

             frames 0 .. T-1 (n = 75 each)          statics (S)
           ┌ A00 A01 A02                      ┐ ┌ B0 ┐
           │ A01' A11 A12 A13                 │ │ B1 │
    H + D =│ A02' A12' A22 A23 A24            │ │ B2 │   (A_tk = band[t, k-t], k - t <= 2;
           │           ...  ...  ...          │ │ .. │    B_t = border[t]; C = corner)
           └                       A_T-1,T-1  ┘ │    │
             B0'  B1'  B2'   ...     B'_T-1       C

Eliminating the frames in time order keeps the fill inside the band and
the border, so ``H + D = U' U`` with ``U`` upper block-triangular and the
same pattern: per frame ``t`` one block row ("panel")
``[U_tt | U_t,t+1 | U_t,t+2 | U_ts]`` (n x (3n + S)), and the Cholesky
factor ``U_ss`` of the static Schur complement. Step ``t`` (``A`` already
holding the updates of the earlier steps)::

    U_tt = chol(A_tt)                       U_tt' U_tt = A_tt, upper
    U_tj = U_tt'^-1 A_tj                    j in N(t) = {t+1, t+2, s}
    A_jk -= U_tj' U_tk                      j, k in N(t)

then ``U_ss = chol(A_ss)``. Why: GTSAM's multifrontal elimination of the
same system takes 110-123 ms (T = 195, S = 39) where this takes a few
dozen milliseconds; every step is a handful of BLAS/LAPACK calls made
from one compiled loop (numba calling scipy's OpenBLAS directly), so no
Python runs per frame. Measured figures: ``docs/decisions.md``.

Selected inversion (Takahashi's recursion) gives the blocks of
``Sigma = (H + D)^-1`` on the same pattern in O(T): from ``U Sigma = U'^-1``
(block lower triangular, diagonal blocks ``U_tt'^-1``) and
``V_t = U_tt^-1 U_t,N(t)``::

    Sigma_ss = U_ss^-1 U_ss'^-1
    Sigma_t,N = -V_t Sigma_N,N                    N = N(t), from t = T-1 down to 0
    Sigma_tt  = U_tt^-1 U_tt'^-1 + V_t Sigma_N,N V_t'

``Sigma_N(t),N(t)`` needs only blocks of frames t+1, t+2 and the statics,
which the two later steps produced.

Inactive static unknowns (``active_static``) are removed from the system:
their rows and columns are ignored, their step is 0 and their covariance
block is 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import llvmlite.binding as llvm
import numpy as np
from numba import njit, types
from numba.core import cgutils
from numba.extending import get_cython_function_address, intrinsic, overload

__all__ = ["BandedCholesky", "NotPositiveDefinite", "factorize", "DEFAULT_PIVOT_RTOL"]

DEFAULT_PIVOT_RTOL = 1e-12
"""A pivot ``u_ii^2 <= rtol * (H + D)_ii`` counts as not positive definite:
at most ~12 of float64's 16 digits cancelled, the rest is round-off
(Marquardt damping ``lambda diag(H)`` keeps the ratio above ``lambda``)."""

_FRAME_NEIGHBOURS = 2
"""Frames ``t + 1 .. t + 2`` share factors with frame ``t`` (block bandwidth)."""


class NotPositiveDefinite(np.linalg.LinAlgError):
    """A Cholesky pivot of ``H + D`` is not (numerically) positive definite.

    Attributes:
        frame: the frame whose 75x75 pivot failed, or None for the static corner.
        index: the unknown within that block (for the corner: among all S
            statics, not only the active ones).
    """

    def __init__(self, frame: int | None, index: int):
        where = "the static corner" if frame is None else f"frame {frame}"
        super().__init__(f"pivot {index} of {where} is not positive definite; increase the damping")
        self.frame = frame
        self.index = index


# --------------------------------------------------------------------------
# BLAS / LAPACK from compiled code
# --------------------------------------------------------------------------
#
# scipy's cython_blas / cython_lapack export C entry points (LP64 ints, all
# arguments by pointer). Each is registered with LLVM under a fixed symbol
# name and declared as an external function, so that numba's on-disk cache
# refers to the name, not to this process's address. Matrices are C-ordered:
# a row-major (r x c) block with row stride ld is, to Fortran, its transpose
# (c x r) with leading dimension ld.

_VOID_P = types.voidptr
_N, _T, _L, _R = ord("N"), ord("T"), ord("L"), ord("R")
"""BLAS option characters."""
_ROUTINES = {
    # name: (module, number of pointer arguments)
    "gemm": ("blas", 13),
    "syrk": ("blas", 10),
    "trsm": ("blas", 11),
    "gemv": ("blas", 11),
    "trsv": ("blas", 8),
    "potrf": ("lapack", 5),
    "potri": ("lapack", 5),
}


def _bind(prefix: str, name: str) -> types.ExternalFunction:
    module, nargs = _ROUTINES[name]
    symbol = f"egograph_banded_{prefix}{name}"
    llvm.add_symbol(symbol, get_cython_function_address(f"scipy.linalg.cython_{module}", prefix + name))
    return types.ExternalFunction(symbol, types.void(*([_VOID_P] * nargs)))


_EXTERNAL = {(dtype, name): _bind(prefix, name) for dtype, prefix in ((types.float64, "d"), (types.float32, "s")) for name in _ROUTINES}


@intrinsic
def _ptr(typingctx, array, offset):
    """``&array.flat[offset]`` as ``void*`` (``array`` C-contiguous)."""
    if not isinstance(array, types.Array) or not isinstance(offset, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        return builder.bitcast(builder.gep(ary.data, [args[1]]), cgutils.voidptr_t)

    return types.voidptr(array, offset), codegen


def _by_reference(target):
    """An intrinsic ``f(value, like)``: a pointer to a stack copy of ``value``
    as ``target`` (a numba type, or None for ``like``'s element type)."""

    def typer(typingctx, value, like):
        as_type = like.dtype if target is None else target

        def codegen(context, builder, signature, args):
            v = context.cast(builder, args[0], signature.args[0], as_type)
            slot = cgutils.alloca_once_value(builder, v)
            return builder.bitcast(slot, cgutils.voidptr_t)

        return types.voidptr(value, like), codegen

    return intrinsic(typer)


_int = _by_reference(types.int32)
"""``_int(v, 0)``: ``int*`` to a copy of ``v``."""
_char = _by_reference(types.uint8)
"""``_char(code, 0)``: ``char*`` to a copy of ``code``."""
_real = _by_reference(None)
"""``_real(v, a)``: a pointer to ``v`` as ``a``'s element type."""


def _gemm(ta, tb, m, n, k, alpha, a, ia, lda, b, ib, ldb, beta, c, ic, ldc):
    """Fortran ``C = alpha op(A) op(B) + beta C`` at flat offsets ``ia, ib, ic``."""
    raise NotImplementedError("compiled only")


def _syrk(uplo, trans, n, k, alpha, a, ia, lda, beta, c, ic, ldc):
    """Fortran ``C = alpha A A' + beta C`` (one triangle of C)."""
    raise NotImplementedError("compiled only")


def _trsm(side, uplo, transa, m, n, a, ia, lda, b, ib, ldb):
    """Fortran ``B = B op(A)^-1`` (side R) or ``op(A)^-1 B`` (side L), A triangular, non-unit."""
    raise NotImplementedError("compiled only")


def _gemv(trans, m, n, alpha, a, ia, lda, x, ix, beta, y, iy):
    """Fortran ``y = alpha op(A) x + beta y`` (unit strides)."""
    raise NotImplementedError("compiled only")


def _trsv(uplo, trans, n, a, ia, lda, x, ix):
    """Fortran ``x = op(A)^-1 x``, A triangular, non-unit (unit stride)."""
    raise NotImplementedError("compiled only")


def _potrf(n, a, ia, lda, info):
    """Fortran lower Cholesky in place; returns LAPACK's info (0: success), also in ``info[0]`` (int32)."""
    raise NotImplementedError("compiled only")


def _potri(n, a, ia, lda, info):
    """Fortran lower triangle of ``(L L')^-1`` from ``L`` in place; returns info (as :func:`_potrf`)."""
    raise NotImplementedError("compiled only")


@overload(_gemm)
def _gemm_impl(ta, tb, m, n, k, alpha, a, ia, lda, b, ib, ldb, beta, c, ic, ldc):
    fn = _EXTERNAL[a.dtype, "gemm"]

    def impl(ta, tb, m, n, k, alpha, a, ia, lda, b, ib, ldb, beta, c, ic, ldc):
        fn(_char(ta, 0), _char(tb, 0), _int(m, 0), _int(n, 0), _int(k, 0), _real(alpha, a), _ptr(a, ia), _int(lda, 0),
           _ptr(b, ib), _int(ldb, 0), _real(beta, a), _ptr(c, ic), _int(ldc, 0))  # fmt: skip

    return impl


@overload(_syrk)
def _syrk_impl(uplo, trans, n, k, alpha, a, ia, lda, beta, c, ic, ldc):
    fn = _EXTERNAL[a.dtype, "syrk"]

    def impl(uplo, trans, n, k, alpha, a, ia, lda, beta, c, ic, ldc):
        fn(_char(uplo, 0), _char(trans, 0), _int(n, 0), _int(k, 0), _real(alpha, a), _ptr(a, ia), _int(lda, 0),
           _real(beta, a), _ptr(c, ic), _int(ldc, 0))  # fmt: skip

    return impl


@overload(_trsm)
def _trsm_impl(side, uplo, transa, m, n, a, ia, lda, b, ib, ldb):
    fn = _EXTERNAL[a.dtype, "trsm"]

    def impl(side, uplo, transa, m, n, a, ia, lda, b, ib, ldb):
        fn(_char(side, 0), _char(uplo, 0), _char(transa, 0), _char(_N, 0), _int(m, 0), _int(n, 0), _real(1.0, a),
           _ptr(a, ia), _int(lda, 0), _ptr(b, ib), _int(ldb, 0))  # fmt: skip

    return impl


@overload(_gemv)
def _gemv_impl(trans, m, n, alpha, a, ia, lda, x, ix, beta, y, iy):
    fn = _EXTERNAL[a.dtype, "gemv"]

    def impl(trans, m, n, alpha, a, ia, lda, x, ix, beta, y, iy):
        fn(_char(trans, 0), _int(m, 0), _int(n, 0), _real(alpha, a), _ptr(a, ia), _int(lda, 0), _ptr(x, ix),
           _int(1, 0), _real(beta, a), _ptr(y, iy), _int(1, 0))  # fmt: skip

    return impl


@overload(_trsv)
def _trsv_impl(uplo, trans, n, a, ia, lda, x, ix):
    fn = _EXTERNAL[a.dtype, "trsv"]

    def impl(uplo, trans, n, a, ia, lda, x, ix):
        fn(_char(uplo, 0), _char(trans, 0), _char(_N, 0), _int(n, 0), _ptr(a, ia), _int(lda, 0), _ptr(x, ix), _int(1, 0))

    return impl


def _lapack_lower(name):
    def typer(n, a, ia, lda, info):
        fn = _EXTERNAL[a.dtype, name]

        def impl(n, a, ia, lda, info):
            fn(_char(_L, 0), _int(n, 0), _ptr(a, ia), _int(lda, 0), _ptr(info, 0))
            return info[0]

        return impl

    return typer


overload(_potrf)(_lapack_lower("potrf"))
overload(_potri)(_lapack_lower("potri"))



# --------------------------------------------------------------------------
# compiled kernels (C-ordered arrays; "Fortran" comments say what BLAS sees;
# BLAS gets flat views, so that each routine is compiled once per dtype)
# --------------------------------------------------------------------------


@njit(cache=True)
def _load_panel(j, band, border, d_frames, active, panel):
    """``panel[j] = [A_jj + D_j | A_j,j+1 | A_j,j+2 | B_j[:, active]]`` (zeros past T)."""
    T, n = band.shape[0], band.shape[2]
    for i in range(n):
        for k in range(3):
            for m in range(n):
                panel[j, i, k * n + m] = band[j, k, i, m] if j + k < T else 0.0
        panel[j, i, i] += d_frames[j, i]
        for a in range(active.shape[0]):
            panel[j, i, 3 * n + a] = border[j, i, active[a]]


@njit(cache=True)
def _factorize_kernel(band, border, corner, d_frames, d_static, active, rtol, panel, cfac, iwork):
    """Fill ``panel`` (T, n, 3n + Sa) and ``cfac`` (Sa, Sa) with the upper factor.

    ``iwork``: (1,) int32. Returns (-1, 0) on success, else (t, i): pivot i
    of frame t failed (t = T: the static corner, i among the active statics).
    """
    T, n = band.shape[0], band.shape[2]
    Sa = active.shape[0]
    W = 3 * n + Sa
    pf, cf = panel.reshape(-1), cfac.reshape(-1)
    for a in range(Sa):
        for b in range(Sa):
            cfac[a, b] = corner[active[a], active[b]]
        cfac[a, a] += d_static[active[a]]
    for j in range(min(T, 2)):
        _load_panel(j, band, border, d_frames, active, panel)
    for t in range(T):
        if t + 2 < T:
            _load_panel(t + 2, band, border, d_frames, active, panel)
        # Fortran view of panel t: (W x n), ld W; rows [0, n) the pivot (lower)
        p = t * n * W
        if _potrf(n, pf, p, W, iwork) != 0:
            return t, iwork[0] - 1
        for i in range(n):
            u = panel[t, i, i]
            if not u * u > rtol * (band[t, 0, i, i] + d_frames[t, i]):
                return t, i
            for m in range(i):
                panel[t, i, m] = 0.0
        # U_t,N = U_tt'^-1 A_t,N  (Fortran: rows [n, W) times L^-T)
        _trsm(_R, _L, _T, W - n, n, pf, p, W, pf, p + n, W)
        if t + 1 < T:
            # A_t+1,t+1 -= U_t,t+1' U_t,t+1 (lower), A_t+1,t+2 -= U_t,t+1' U_t,t+2, A_t+1,s -= U_t,t+1' U_ts
            q = (t + 1) * n * W
            _syrk(_L, _N, n, n, -1.0, pf, p + n, W, 1.0, pf, q, W)
            if t + 2 < T:
                _gemm(_N, _T, n, n, n, -1.0, pf, p + 2 * n, W, pf, p + n, W, 1.0, pf, q + n, W)
            if Sa > 0:
                _gemm(_N, _T, Sa, n, n, -1.0, pf, p + 3 * n, W, pf, p + n, W, 1.0, pf, q + 3 * n, W)
        if t + 2 < T:
            # A_t+2,t+2 -= U_t,t+2' U_t,t+2 (lower), A_t+2,s -= U_t,t+2' U_ts
            q = (t + 2) * n * W
            _syrk(_L, _N, n, n, -1.0, pf, p + 2 * n, W, 1.0, pf, q, W)
            if Sa > 0:
                _gemm(_N, _T, Sa, n, n, -1.0, pf, p + 3 * n, W, pf, p + 2 * n, W, 1.0, pf, q + 3 * n, W)
        if Sa > 0:
            # A_ss -= U_ts' U_ts
            _syrk(_L, _N, Sa, n, -1.0, pf, p + 3 * n, W, 1.0, cf, 0, Sa)
    if Sa > 0:
        if _potrf(Sa, cf, 0, Sa, iwork) != 0:
            return T, iwork[0] - 1
        for a in range(Sa):
            u = cfac[a, a]
            if not u * u > rtol * (corner[active[a], active[a]] + d_static[active[a]]):
                return T, a
            for b in range(a):
                cfac[a, b] = 0.0
    return -1, 0


@njit(cache=True)
def _solve_kernel(panel, cfac, x, xs):
    """Overwrite ``x`` (T, n) and ``xs`` (Sa,), holding the gradient, with the solution."""
    T, n, W = panel.shape
    Sa = xs.shape[0]
    pf, cf, xf = panel.reshape(-1), cfac.reshape(-1), x.reshape(-1)
    # U' y = g in time order: y_t = U_tt'^-1 (g_t - sum_j U_jt' y_j), then y_s
    for t in range(T):
        p = t * n * W
        _trsv(_L, _N, n, pf, p, W, xf, t * n)
        nf = min(_FRAME_NEIGHBOURS, T - 1 - t)
        if nf > 0:
            _gemv(_N, nf * n, n, -1.0, pf, p + n, W, xf, t * n, 1.0, xf, (t + 1) * n)
        if Sa > 0:
            _gemv(_N, Sa, n, -1.0, pf, p + 3 * n, W, xf, t * n, 1.0, xs, 0)
    if Sa > 0:
        _trsv(_L, _N, Sa, cf, 0, Sa, xs, 0)
        _trsv(_L, _T, Sa, cf, 0, Sa, xs, 0)
    # U x = y backwards: x_t = U_tt^-1 (y_t - U_t,N x_N)
    for t in range(T - 1, -1, -1):
        p = t * n * W
        nf = min(_FRAME_NEIGHBOURS, T - 1 - t)
        if nf > 0:
            _gemv(_T, nf * n, n, -1.0, pf, p + n, W, xf, (t + 1) * n, 1.0, xf, t * n)
        if Sa > 0:
            _gemv(_T, Sa, n, -1.0, pf, p + 3 * n, W, xs, 0, 1.0, xf, t * n)
        _trsv(_L, _T, n, pf, p, W, xf, t * n)


@njit(cache=True)
def _covariance_kernel(panel, cfac, cov, cov_ss, F, V, Y, iwork):
    """Fill ``cov`` (T, n, n) with ``Sigma_tt`` and ``cov_ss`` (Sa, Sa) with ``Sigma_ss``.

    Work: ``F`` (M, M) zeros, ``V`` and ``Y`` (n, M), M = 2n + Sa; ``iwork``
    (1,) int32. ``F`` holds ``Sigma`` over N(t) = {t+1, t+2, s} as one
    dense symmetric matrix, frame j in slot j % 2 (frame t then takes the
    slot of t+2), statics last.
    """
    T, n, W = panel.shape
    Sa = cfac.shape[0]
    M = 2 * n + Sa
    pf, covf, cssf = panel.reshape(-1), cov.reshape(-1), cov_ss.reshape(-1)
    Ff, Vf, Yf = F.reshape(-1), V.reshape(-1), Y.reshape(-1)
    if Sa > 0:
        for a in range(Sa):
            for b in range(Sa):
                cov_ss[a, b] = cfac[a, b]
        _potri(Sa, cssf, 0, Sa, iwork)
        for a in range(Sa):
            for b in range(a + 1):
                cov_ss[a, b] = cov_ss[b, a]
                F[2 * n + a, 2 * n + b] = cov_ss[b, a]
                F[2 * n + b, 2 * n + a] = cov_ss[b, a]
    for t in range(T - 1, -1, -1):
        p = t * n * W
        s1, s2 = ((t + 1) % 2) * n, (t % 2) * n  # slots of t+1 and of t+2 (= of t)
        for i in range(n):
            for j in range(n):
                V[i, s1 + j] = panel[t, i, n + j]
                V[i, s2 + j] = panel[t, i, 2 * n + j]
            for a in range(Sa):
                V[i, 2 * n + a] = panel[t, i, 3 * n + a]
        # V = U_tt^-1 U_t,N  (Fortran: V' = U_t,N' L^-1)
        _trsm(_R, _L, _N, M, n, pf, p, W, Vf, 0, M)
        # Y = V F = -Sigma_t,N  (Fortran: Y' = F V')
        _gemm(_N, _N, M, n, M, 1.0, Ff, 0, M, Vf, 0, M, 0.0, Yf, 0, M)
        # Sigma_tt = U_tt^-1 U_tt'^-1 + Y V'  (Fortran: += V' Y)
        c = t * n * n
        for i in range(n):
            for j in range(i, n):
                cov[t, i, j] = panel[t, i, j]
        _potri(n, covf, c, n, iwork)
        for i in range(n):
            for j in range(i):
                cov[t, i, j] = cov[t, j, i]
        _gemm(_T, _N, n, n, M, 1.0, Vf, 0, M, Yf, 0, M, 1.0, covf, c, n)
        for i in range(n):
            for j in range(i + 1):
                z = 0.5 * (cov[t, i, j] + cov[t, j, i])
                cov[t, i, j] = z
                cov[t, j, i] = z
                F[s2 + i, s2 + j] = z
                F[s2 + j, s2 + i] = z
        # the rest of F over N(t-1) = {t, t+1, s}: Sigma_t,t+1 and Sigma_ts
        for i in range(n):
            for j in range(n):
                F[s2 + i, s1 + j] = -Y[i, s1 + j]
                F[s1 + j, s2 + i] = -Y[i, s1 + j]
            for a in range(Sa):
                F[s2 + i, 2 * n + a] = -Y[i, 2 * n + a]
                F[2 * n + a, s2 + i] = -Y[i, 2 * n + a]


# --------------------------------------------------------------------------
# the public API
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class BandedCholesky:
    """``H + D = U' U`` of the frame-banded, static-bordered system.

    Attributes:
        panel: (T, n, 3n + Sa) block rows ``[U_tt | U_t,t+1 | U_t,t+2 | U_ts]``
            of ``U`` (``U_tt`` upper triangular; blocks past the last frame
            0), over the active statics only.
        static_factor: (Sa, Sa) upper Cholesky factor ``U_ss`` of the statics'
            Schur complement.
        active: (Sa,) indices of the active statics among all S.
        num_static: S, held (inactive) statics included.
    """

    panel: np.ndarray
    static_factor: np.ndarray
    active: np.ndarray
    num_static: int

    @property
    def num_frames(self) -> int:
        return self.panel.shape[0]

    @property
    def block_size(self) -> int:
        return self.panel.shape[1]

    def solve(self, g_frames: np.ndarray, g_static: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``x = (H + D)^-1 g``: two sweeps over the factor (forward, backward).

        Args:
            g_frames: (T, n) the frames' part of ``g``.
            g_static: (S,) the statics' part (entries of held statics ignored).

        Returns:
            x_frames (T, n) and x_static (S,), float64; held statics 0.
        """
        T, n, S = self.num_frames, self.block_size, self.num_static
        g_frames, g_static = np.asarray(g_frames), np.asarray(g_static)
        if g_frames.shape != (T, n) or g_static.shape != (S,):
            raise ValueError(f"gradient of shapes {g_frames.shape}, {g_static.shape}; expected {(T, n)}, {(S,)}")
        dtype = self.panel.dtype
        x = np.array(g_frames, dtype=dtype, order="C")
        xs = np.ascontiguousarray(g_static[self.active], dtype=dtype)
        _solve_kernel(self.panel, self.static_factor, x, xs)
        x_static = np.zeros(S)
        x_static[self.active] = xs
        return x.astype(np.float64, copy=False), x_static

    def frame_covariances(self) -> np.ndarray:
        """(T, n, n) the diagonal frame blocks ``Sigma_tt`` of ``(H + D)^-1``, float64.

        Selected inversion backwards in time (module docstring): O(T), about
        twice the factorisation's arithmetic.
        """
        T, n = self.num_frames, self.block_size
        Sa = self.active.shape[0]
        M = 2 * n + Sa
        dtype = self.panel.dtype
        cov = np.empty((T, n, n), dtype=dtype)
        cov_ss = np.empty((Sa, Sa), dtype=dtype)
        work = np.zeros((M, M), dtype=dtype), np.empty((n, M), dtype=dtype), np.empty((n, M), dtype=dtype)
        _covariance_kernel(self.panel, self.static_factor, cov, cov_ss, *work, np.zeros(1, dtype=np.int32))
        return cov.astype(np.float64, copy=False)

    def static_covariance(self) -> np.ndarray:
        """(S, S) the static block ``Sigma_ss = U_ss^-1 U_ss'^-1`` of ``(H + D)^-1``
        (rows and columns of held statics 0); O(S^3), independent of T."""
        out = np.zeros((self.num_static, self.num_static))
        if self.active.shape[0] > 0:
            inv = np.linalg.inv(np.triu(self.static_factor).astype(np.float64))
            out[np.ix_(self.active, self.active)] = inv @ inv.T
        return out


def factorize(
    band: np.ndarray,
    border: np.ndarray,
    corner: np.ndarray,
    d_frames: np.ndarray,
    d_static: np.ndarray,
    active_static: np.ndarray | None = None,
    *,
    pivot_rtol: float = DEFAULT_PIVOT_RTOL,
    dtype: type = np.float64,
    reuse: BandedCholesky | None = None,
) -> BandedCholesky:
    """Block Cholesky ``H + diag(d) = U' U``, frames in time order, statics last.

    Args:
        band: (T, 3, n, n) ``band[t, k] = H[frame t, frame t+k]`` (``k = 0``
            the full symmetric diagonal block; ``t + k >= T`` ignored).
        border: (T, n, S) ``H[frame t, statics]``.
        corner: (S, S) ``H[statics, statics]``, symmetric.
        d_frames: (T, n) and d_static: (S,) the damping added to the diagonal.
        active_static: (S,) bool, or None for all: the others are held
            (removed from the system).
        pivot_rtol: a pivot ``u_ii^2 <= pivot_rtol * (H + D)_ii`` raises
            (:data:`DEFAULT_PIVOT_RTOL`).
        dtype: float64, or float32 for a factor of half the size (each block
            converted as it is loaded).
        reuse: an earlier factor of the same shape whose arrays this one
            overwrites (it is invalid afterwards): saves the first touch of
            fresh memory (about 30 MB at T = 195).

    Raises:
        NotPositiveDefinite: a pivot is not positive definite (increase the
            damping and factorise again).
    """
    band = np.ascontiguousarray(band, dtype=np.float64)
    if band.ndim != 4 or band.shape[1] != 3 or band.shape[2] != band.shape[3] or band.shape[0] < 1:
        raise ValueError(f"band of shape {band.shape}; expected (T >= 1, 3, n, n)")
    T, _, n, _ = band.shape
    S = np.shape(corner)[0]
    border = np.ascontiguousarray(np.reshape(border, (T, n, S)), dtype=np.float64)
    corner = np.ascontiguousarray(np.reshape(corner, (S, S)), dtype=np.float64)
    d_frames = np.ascontiguousarray(np.reshape(d_frames, (T, n)), dtype=np.float64)
    d_static = np.ascontiguousarray(np.reshape(d_static, (S,)), dtype=np.float64)
    if active_static is None:
        active = np.arange(S, dtype=np.int64)
    else:
        active_static = np.asarray(active_static, dtype=bool)
        if active_static.shape != (S,):
            raise ValueError(f"active_static of shape {active_static.shape}; expected {(S,)}")
        active = np.flatnonzero(active_static).astype(np.int64)
    Sa = active.shape[0]
    shape, dtype = (T, n, 3 * n + Sa), np.dtype(dtype)
    if reuse is not None and reuse.panel.shape == shape and reuse.panel.dtype == dtype:
        panel = reuse.panel
    else:
        panel = np.empty(shape, dtype=dtype)
    cfac = np.empty((Sa, Sa), dtype=dtype)
    frame, index = _factorize_kernel(
        band, border, corner, d_frames, d_static, active, float(pivot_rtol), panel, cfac, np.zeros(1, dtype=np.int32)
    )
    if frame == T:
        raise NotPositiveDefinite(None, int(active[index]))
    if frame >= 0:
        raise NotPositiveDefinite(int(frame), int(index))
    return BandedCholesky(panel, cfac, active, S)
