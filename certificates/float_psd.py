"""Positive definiteness of an interval matrix, proven in floating point: a float Cholesky factor and its residual.

:func:`prove_psd` decides, for float matrices ``lo <= hi`` (exactly
symmetric), whether **every** symmetric ``M`` with ``lo <= M <= hi``
entrywise is positive definite, and proves it when it says so.  The cost is
one float Cholesky factorisation and ``n^3 / 3`` elementwise operations, so
matrices of order several hundred take a fraction of a second where an exact
rational ``LDL^T`` (:mod:`certificates.exact`) takes minutes.

What the proof rests on
-----------------------
Only the facts (R1)-(R3) of :mod:`certificates.matrix_bounds`: numpy's
elementwise ``+ - * /`` and ``sqrt`` on float64 arrays are single IEEE 754
operations rounded to nearest, ``nextafter`` moves a result past its exact
value, and a recursive sum of ``N`` terms of which some are rounded products
is within ``gamma_N = N u / (1 - N u)`` times the sum of the absolute terms
(plus ``N 2^-1074`` for underflow); and :func:`math.fsum` is correctly
rounded.  LAPACK's Cholesky factor only proposes ``R``: any ``R`` would do.

The argument
------------
1. *Scaling.*  ``D = diag(2^{e_i})`` with ``2^{e_i} ~ mid_ii^{-1/2}`` (powers
   of two, so ``D lo D`` and ``D hi D`` are exact unless an entry leaves the
   normal range, where it is moved one ulp outward): ``M > 0`` iff ``D M D >
   0``, and the scaled matrix has a diagonal near 1, where the bound below is
   sharpest (van der Sluis).  From here ``lo, hi`` are the scaled ends.
2. *Midpoint and radius.*  ``A = 0.5 lo + 0.5 hi`` (exactly symmetric) and
   ``rad >= max(hi - A, A - lo)`` rounded up, so ``|M - A|_2 <= | |M - A| |_2
   <= |rad|_2 <= r`` for every ``M`` of the interval, ``r`` the smaller of
   the Frobenius norm of ``rad`` and its largest row sum (``rad`` is
   symmetric, so ``|rad|_2 <= |rad|_inf``), each rounded up (squares rounded
   up, :func:`math.fsum`, ``sqrt`` rounded up).
3. *Residual.*  For a float ``delta > 0`` and the float upper-triangular
   Cholesky factor ``R`` of ``fl(A - (r + delta) I)``, the exact residual
   ``E = A - (r + delta) I - R^T R`` is evaluated as the recursive sum
   ``s_ij = A_ij - [i=j] r - [i=j] delta - sum_k R_ki R_kj`` (``N = n + 3``
   terms, one rounding per operation), so by (R3)
   ``|E_ij| <= |s_ij| + gamma_N (|A_ij| + [i=j](r + delta) + (|R|^T |R|)_ij)
   + N 2^-1074``, and ``(|R|^T |R|)_ij <= c_i c_j`` with ``c_j >= |R e_j|_2``
   (Cauchy-Schwarz).  This bound ``Ebar`` is evaluated with every operation
   rounded up.
4. *Conclusion.*  For a unit ``x``: ``x^T A x = r + delta + |R x|^2 + x^T E
   x >= r + delta - |Ebar|_F``, so ``|Ebar|_F < delta`` gives ``A - r I >
   0`` and then ``M >= A - r I > 0`` for every ``M`` of the interval.
   ``delta`` is chosen twice the a-priori size of ``|Ebar|_F``
   (``gamma_N`` times the Frobenius norm of ``|A| + (r + delta) I + c c^T``),
   so the test passes whenever ``lambda_min(A) > r + 4 delta`` or so: about
   ``10 n u`` relative to the scaled diagonal at ``n = 264``.

A matrix with a non-positive midpoint diagonal entry, a non-finite entry,
or whose float Cholesky factorisation breaks down is not proven (the answer
is then "not proven", never "indefinite").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .matrix_bounds import U, down, gamma, up

__all__ = ["PSDProof", "prove_psd"]

_ETA = 2.0**-1074


@dataclass(frozen=True)
class PSDProof:
    """Outcome of :func:`prove_psd`.

    holds    every symmetric matrix of the interval is positive definite (proven)
    margin   a float ``m`` with ``D M D >= m I`` for every such ``M`` (``D`` the scaling of step 1), when ``holds``
    reason   why it was not proven (empty when ``holds``)
    """

    holds: bool
    margin: float
    reason: str

    def __bool__(self) -> bool:
        return bool(self.holds)


def _fro_upper(M: np.ndarray) -> float:
    """A float ``>= |M|_F`` (every square rounded up, the sum by ``fsum`` and rounded up, ``sqrt`` rounded up)."""
    a = np.abs(np.asarray(M, dtype=float)).ravel()
    if a.size == 0:
        return 0.0
    if not np.all(np.isfinite(a)):
        return math.inf
    with np.errstate(over="ignore"):
        sq = up(a * a)
    total = float(up(math.fsum(sq.tolist())))
    return float(up(math.sqrt(total))) if math.isfinite(total) else math.inf


def _row_sum_upper(M: np.ndarray) -> float:
    """A float ``>= max_i sum_j |M_ij|`` (``>= |M|_2`` for a symmetric ``M``): each row by ``fsum``, rounded up."""
    a = np.abs(np.asarray(M, dtype=float))
    if a.size == 0:
        return 0.0
    if not np.all(np.isfinite(a)):
        return math.inf
    return max(float(up(math.fsum(row))) for row in a.tolist())


def _scale_exponents(diag: np.ndarray) -> np.ndarray:
    """``e_i`` with ``2^{e_i} ~ diag_i^{-1/2}`` (``diag > 0`` finite)."""
    _, ex = np.frexp(diag)  # diag = m 2^ex, m in [0.5, 1)
    return (-(ex // 2)).astype(np.int64)


def _scaled(M: np.ndarray, ex: np.ndarray, direction: int) -> np.ndarray:
    """``D M D`` with ``D = diag(2^ex)``, moved one ulp ``direction``-ward where the power of two was not exact."""
    k = ex[:, None] + ex[None, :]
    with np.errstate(all="ignore"):
        out = np.ldexp(M, k)
        exact = np.ldexp(out, -k) == M
    if not np.all(exact):
        nudged = up(out) if direction > 0 else down(out)
        out = np.where(exact, out, nudged)
    return out


def prove_psd(lo, hi=None) -> PSDProof:
    """Prove that every symmetric ``M`` with ``lo <= M <= hi`` is positive definite (module docstring).

    ``lo`` and ``hi`` are float matrices of one shape ``(n, n)``, each exactly
    symmetric, with ``lo <= hi``; ``hi`` defaults to ``lo`` (a point matrix).
    """
    lo = np.asarray(lo, dtype=float)
    hi = lo if hi is None else np.asarray(hi, dtype=float)
    if lo.ndim != 2 or lo.shape[0] != lo.shape[1] or hi.shape != lo.shape:
        raise ValueError(f"need two square matrices of one shape, got {lo.shape} and {hi.shape}")
    n = lo.shape[0]
    if n == 0:
        return PSDProof(True, math.inf, "")
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        return PSDProof(False, math.nan, "a non-finite entry")
    if not (np.array_equal(lo, lo.T) and np.array_equal(hi, hi.T)):
        raise ValueError("the ends of the interval must be exactly symmetric")
    if np.any(lo > hi):
        raise ValueError("lo > hi somewhere")
    mid_diag = 0.5 * np.diag(lo) + 0.5 * np.diag(hi)
    if np.any(mid_diag <= 0):
        return PSDProof(False, math.nan, "a diagonal entry of the midpoint is not positive")
    ex = _scale_exponents(mid_diag)
    lo_s, hi_s = _scaled(lo, ex, -1), _scaled(hi, ex, +1)
    with np.errstate(over="ignore", invalid="ignore"):
        A = 0.5 * lo_s + 0.5 * hi_s
        rad = up(np.maximum(hi_s - A, A - lo_s))
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(rad))):
        return PSDProof(False, math.nan, "an entry overflows after scaling")
    r = min(_fro_upper(rad), _row_sum_upper(rad))
    N = n + 3
    g = gamma(N)
    absA = np.abs(A)
    fro_A = _fro_upper(absA)
    tr = float(np.sum(np.maximum(np.diag(A), 0.0)))
    # A-priori size of |Ebar|_F: gamma_N (|A|_F + sqrt(n) (r + delta) + sum_j |R e_j|^2), sum_j |R e_j|^2 ~ tr A.
    est = g * (fro_A + math.sqrt(n) * r + tr) + N * n * _ETA
    delta = float(up(4.0 * est + 2.0 * math.sqrt(n) * g * r))
    shift = float(up(r + delta))
    C = A.copy()
    idx = np.arange(n)
    C[idx, idx] -= shift
    try:
        L = np.linalg.cholesky(C)
    except np.linalg.LinAlgError:
        return PSDProof(False, math.nan, f"the float Cholesky factorisation of the matrix minus {shift:.3g} I broke down")
    R = np.ascontiguousarray(L.T)  # upper triangular, R^T R ~ C
    if not np.all(np.isfinite(R)):
        return PSDProof(False, math.nan, "the float Cholesky factor is not finite")
    # The residual s = A - r I - delta I - sum_k R_k^T R_k as a recursive sum, one rounding per operation.  Row k
    # of R is zero left of column k, so its product only touches s[k:, k:] (the other products are exact zeros).
    with np.errstate(all="ignore"):
        s = A.copy()
        s[idx, idx] -= r
        s[idx, idx] -= delta
        for k in range(n):
            Rk = R[k, k:]
            s[k:, k:] -= Rk[:, None] * Rk[None, :]
        # Column norms of R, rounded up: c_j >= |R e_j|_2.
        colsq = np.zeros(n)
        for k in range(n):
            Rk = R[k, k:]
            colsq[k:] = up(colsq[k:] + up(Rk * Rk))
        c = up(np.sqrt(colsq))
        # Ebar_ij = |s_ij| + gamma_N (|A_ij| + [i=j](r + delta) + c_i c_j) + N eta, every operation rounded up.
        b = up(absA + up(c[:, None] * c[None, :]))
        b[idx, idx] = up(b[idx, idx] + shift)
        Ebar = up(np.abs(s) + up(up(g * b) + N * _ETA))
    e = _fro_upper(Ebar)
    if not e < delta:
        return PSDProof(False, math.nan, f"the residual bound {e:.3g} is not below the margin {delta:.3g}")
    return PSDProof(True, float(down(delta - e)), "")
