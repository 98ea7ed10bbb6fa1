"""Exact rational checks of matrix inequalities.

A floating-point solver (DARE, SDP) returns matrices that satisfy a matrix
inequality only up to rounding.  Before a certificate may say "proven", the
inequality is re-checked here in exact rational arithmetic on the very float
matrices that are reported: every float is converted to the rational number it
represents exactly (its binary value), the matrix expression is formed with
exact rational operations, and positive semidefiniteness is decided by a
symmetric Gaussian elimination (LDL^T) with exact pivots.

Choice of number type: :class:`fractions.Fraction` (standard library).  It is
exact, needs no dependency, and is roughly an order of magnitude faster than
``sympy.Rational`` for the small matrices met here (no sympy expression
machinery, no caching, plain Python integers underneath).  ``sympy.Rational``
entries are accepted as input and converted losslessly.

Public API
----------
``to_rational(M)``            float/int/rational array -> object array of Fraction
``to_float(M)``               rational array -> float ndarray (rounded)
``exact_psd(M, strict=False)`` -> :class:`ExactCheck`, decides ``M >= 0`` (``> 0``)
``exact_nsd(M, strict=False)`` -> :class:`ExactCheck` of ``-M``
``rational_matmul``, ``rational_symmetric_part``: exact helpers used by the
certificate modules.
``exact_schur_stable(A)``     -> bool, all eigenvalues strictly inside the unit disk
``minimal_rpi_support_exceeds(A, c, bound, ...)`` -> :class:`PartialSupport`,
                              an exact partial sum of the support of the minimal
                              RPI set compared with a bound (the refutations)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np

__all__ = [
    "ExactCheck",
    "to_rational",
    "to_float",
    "exact_psd",
    "exact_nsd",
    "rational_matmul",
    "rational_symmetric_part",
    "exact_schur_stable",
    "PartialSupport",
    "minimal_rpi_support_exceeds",
]


@dataclass(frozen=True)
class ExactCheck:
    """Outcome of an exact semidefiniteness test.

    holds      the inequality holds for the rational matrix that was tested.
    exact      the verdict ``holds`` was decided in exact rational arithmetic
               (always True for :func:`exact_psd`; kept so that callers can
               carry a floating-only verdict in the same type).
    min_pivot  smallest pivot met by the elimination, as a float, up to the
               point where it stopped (the offending pivot when ``holds`` is
               False; 0.0 for a zero pivot; +inf for an empty matrix).
    margin     smallest eigenvalue of the tested matrix in floating point
               (numpy ``eigvalsh``), for the report only: it is *not* what the
               verdict rests on.  NaN if the matrix cannot be rounded to floats.
    """

    holds: bool
    exact: bool
    min_pivot: float
    margin: float

    def __bool__(self) -> bool:
        return bool(self.holds)


# ---------------------------------------------------------------------------
# conversion
# ---------------------------------------------------------------------------


def _to_fraction(x: Any) -> Fraction:
    """One number -> Fraction, exactly (no decimal rounding)."""
    if isinstance(x, Fraction):
        return x
    if isinstance(x, (bool, np.bool_)):
        raise TypeError("booleans are not numbers here")
    if isinstance(x, (int, np.integer)):
        return Fraction(int(x))
    if isinstance(x, (float, np.floating)):
        if not math.isfinite(float(x)):
            raise ValueError(f"cannot convert non-finite value {x!r} to a rational")
        # as_integer_ratio is exact for float, float32 and longdouble alike
        p, q = x.as_integer_ratio()
        return Fraction(int(p), int(q))
    # sympy Rational / Integer (duck-typed, sympy is not imported here)
    p = getattr(x, "p", None)
    q = getattr(x, "q", None)
    if isinstance(p, int) and isinstance(q, int) and q != 0:
        return Fraction(p, q)
    if isinstance(x, str):
        return Fraction(x)
    raise TypeError(f"cannot convert {type(x).__name__} to an exact rational")


def to_rational(M: Any) -> np.ndarray:
    """Array of numbers -> numpy object array (same shape) of exact Fractions.

    A float becomes the rational number equal to its binary value, e.g.
    ``0.1 -> 3602879701896397/36028797018963968``, never ``1/10``: the check
    is then about the matrix the float computation actually produced.
    Non-finite entries raise ValueError.
    """
    arr = np.asarray(M)
    if arr.dtype != object:
        if arr.dtype == np.bool_ or not np.issubdtype(arr.dtype, np.number):
            raise TypeError(f"cannot convert array of dtype {arr.dtype} to rationals")
        if np.issubdtype(arr.dtype, np.complexfloating):
            raise TypeError("complex matrices are not supported")
    out = np.empty(arr.shape, dtype=object)
    for idx in np.ndindex(arr.shape):
        out[idx] = _to_fraction(arr[idx])
    return out


def to_float(M: Any) -> np.ndarray:
    """Rational (or any numeric) array -> float64 ndarray (correctly rounded)."""
    arr = np.asarray(M)
    if arr.dtype != object:
        return arr.astype(float)
    out = np.empty(arr.shape, dtype=float)
    for idx in np.ndindex(arr.shape):
        out[idx] = float(arr[idx])
    return out


def _as_rows(M: Any) -> list[list[Fraction]]:
    R = to_rational(M)
    if R.ndim != 2:
        raise ValueError(f"expected a matrix, got an array of shape {R.shape}")
    return [list(row) for row in R]


# ---------------------------------------------------------------------------
# exact helpers
# ---------------------------------------------------------------------------


def rational_matmul(A: Any, B: Any) -> np.ndarray:
    """Exact product of two matrices (any numeric/rational entries)."""
    Ar = _as_rows(A)
    Br = _as_rows(B)
    n = len(Ar)
    k = len(Ar[0]) if n else np.asarray(A).shape[1]
    if len(Br) != k:
        raise ValueError(f"shapes {np.shape(A)} and {np.shape(B)} do not compose")
    p = len(Br[0]) if Br else np.asarray(B).shape[1]
    Bc = [[Br[t][j] for t in range(k)] for j in range(p)]  # columns of B
    out = np.empty((n, p), dtype=object)
    zero = Fraction(0)
    for i in range(n):
        ai = Ar[i]
        for j in range(p):
            bj = Bc[j]
            s = zero
            for t in range(k):
                a = ai[t]
                if a:
                    b = bj[t]
                    if b:
                        s += a * b
            out[i, j] = s
    return out


def rational_symmetric_part(M: Any) -> np.ndarray:
    """Exact (M + M^T)/2: the matrix of the quadratic form x^T M x."""
    R = to_rational(M)
    if R.ndim != 2 or R.shape[0] != R.shape[1]:
        raise ValueError(f"expected a square matrix, got shape {R.shape}")
    return (R + R.T) / 2


# ---------------------------------------------------------------------------
# the exact test
# ---------------------------------------------------------------------------


def _safe_float(x: Fraction) -> float:
    """float(x), with +-inf instead of OverflowError for huge values."""
    try:
        return float(x)
    except OverflowError:
        return math.inf if x > 0 else -math.inf


def _float_min_eig(rows: list[list[Fraction]]) -> float:
    n = len(rows)
    if n == 0:
        return math.inf
    try:
        F = np.array([[float(v) for v in row] for row in rows], dtype=float)
    except OverflowError:
        return math.nan
    if not np.all(np.isfinite(F)):
        return math.nan
    return float(np.linalg.eigvalsh(F).min())


def exact_psd(M: Any, strict: bool = False) -> ExactCheck:
    """Decide ``M >= 0`` (``strict=False``) or ``M > 0`` (``strict=True``) exactly.

    ``M`` is a square, exactly symmetric matrix of floats, integers or
    rationals (floats are taken at their exact binary value).  A matrix that
    is not exactly symmetric raises ValueError: pass
    :func:`rational_symmetric_part` of it if the quadratic form is meant.

    Method: symmetric Gaussian elimination (the D of an LDL^T) in exact
    arithmetic, pivoting on the diagonal in order.  For each pivot d:

    * d < 0: not PSD (a principal submatrix of a congruent matrix is
      indefinite);
    * d = 0: for PD this already fails; for PSD the whole remaining row and
      column of the pivot must be zero (a PSD matrix with a zero diagonal
      entry has that row and column zero; otherwise the 2x2 principal minor
      ``[[0, b], [b, c]]`` is indefinite), and the elimination skips it;
    * d > 0: form the Schur complement, which is PSD (PD) iff the matrix is.

    Only the upper triangle is updated, so the cost is about n^3/6 rational
    multiply-adds: a 20x20 matrix of full-precision floats takes well under
    a second.
    """
    rows = _as_rows(M)
    n = len(rows)
    if any(len(r) != n for r in rows):
        raise ValueError(f"expected a square matrix, got shape {np.shape(M)}")
    for i in range(n):
        ri = rows[i]
        for j in range(i + 1, n):
            if ri[j] != rows[j][i]:
                raise ValueError(
                    f"matrix is not exactly symmetric (entry {i},{j}); "
                    "test its rational_symmetric_part instead"
                )
    margin = _float_min_eig(rows)

    S = [r[:] for r in rows]  # only S[i][j], j >= i, is kept up to date
    holds = True
    min_pivot = math.inf
    for k in range(n):
        Sk = S[k]
        d = Sk[k]
        if d < 0 or (d == 0 and strict):
            holds = False
            min_pivot = min(min_pivot, _safe_float(d))
            break
        if d == 0:
            min_pivot = min(min_pivot, 0.0)
            if any(Sk[j] != 0 for j in range(k + 1, n)):
                holds = False
                break
            continue
        min_pivot = min(min_pivot, _safe_float(d))
        for i in range(k + 1, n):
            ski = Sk[i]
            if ski == 0:
                continue
            lik = ski / d
            Si = S[i]
            for j in range(i, n):
                skj = Sk[j]
                if skj:
                    Si[j] -= lik * skj
    return ExactCheck(holds=holds, exact=True, min_pivot=min_pivot, margin=margin)


def exact_nsd(M: Any, strict: bool = False) -> ExactCheck:
    """Decide ``M <= 0`` (``M < 0`` if strict) exactly: ``exact_psd(-M)``.

    The returned check is that of ``-M``: ``margin`` is
    ``lambda_min(-M) = -lambda_max(M)`` (>= 0 when it holds in floats) and
    ``min_pivot`` is a pivot of ``-M``.
    """
    return exact_psd(-to_rational(M), strict=strict)


# ---------------------------------------------------------------------------
# Schur stability, decided exactly
# ---------------------------------------------------------------------------


def _integer_matrix(M: Any) -> tuple[list[list[int]], int]:
    """``(N, D)`` with ``M = N / D`` exactly: ``N`` integers, ``D > 0`` the lcm of the denominators.

    ``M``: floats (binary values), ints, Fractions, or an exact dyadic matrix
    (anything with ``to_fractions()``, e.g. :class:`certificates.verified.Dyadic`).
    """
    if hasattr(M, "to_fractions"):
        M = M.to_fractions()
    rows = _as_rows(M)
    D = 1
    for row in rows:
        for v in row:
            D = D * v.denominator // math.gcd(D, v.denominator)
    return [[int(v * D) for v in row] for row in rows], D


def _charpoly_integer(N: list[list[int]]) -> list[int]:
    """Coefficients ``c_0, ..., c_n`` (``c_n = 1``) of ``det(z I - N)`` for an integer matrix (Faddeev-LeVerrier).

    ``N_0 = 0``; ``N_k = N N_{k-1} + c_{n-k+1} I``; ``c_{n-k} = -tr(N N_k) / k``.  The
    coefficients of an integer matrix are integers, so each division is exact
    (checked).  ``n`` products of ``n x n`` integer matrices.
    """
    n = len(N)
    c = [0] * (n + 1)
    c[n] = 1
    cols = [[N[t][j] for t in range(n)] for j in range(n)]
    Nk = [[0] * n for _ in range(n)]
    for k in range(1, n + 1):
        # N_k = N N_{k-1} + c_{n-k+1} I
        Nk_cols = [[Nk[t][j] for t in range(n)] for j in range(n)]
        Nk = [[sum(a * b for a, b in zip(N[i], Nk_cols[j]) if a and b) for j in range(n)] for i in range(n)]
        for i in range(n):
            Nk[i][i] += c[n - k + 1]
        tr = sum(sum(a * b for a, b in zip(Nk[i], cols[i]) if a and b) for i in range(n))  # tr(N_k N) = tr(N N_k)
        q, r = divmod(-tr, k)
        if r:
            raise ArithmeticError("Faddeev-LeVerrier: inexact division (not an integer matrix?)")
        c[n - k] = q
    return c


def exact_schur_stable(A: Any) -> bool:
    """Whether every eigenvalue of the exact matrix ``A`` lies strictly inside the unit disk, decided exactly.

    ``A``: a square matrix of floats (taken at their binary values), ints,
    Fractions, or an exact dyadic matrix (``to_fractions()``, e.g. a
    :class:`certificates.verified.Dyadic` from ``exact_closed_loop``).  An
    empty matrix is stable.

    Method: the Schur-Cohn recursion on the exact characteristic polynomial.
    ``A = N / D`` with ``N`` an integer matrix; ``det(z I - A)`` is, up to the
    factor ``D^-n``, ``p(z) = sum_k c_k D^k z^k`` with ``c_k`` the integer
    coefficients of ``det(z I - N)`` (Faddeev-LeVerrier with exact divisions).
    For a real ``p`` of degree ``n >= 1`` with ``p*(z) = z^n p(1/z)``:

    * if ``|p_0| >= |p_n|``, the product of the roots has modulus ``>= 1``: not stable;
    * else ``q(z) = (p_n p(z) - p_0 p*(z)) / z`` has degree ``n - 1`` (leading
      coefficient ``p_n^2 - p_0^2 > 0``), and ``p`` is stable iff ``q`` is:
      on ``|z| = 1``, ``|p*(z)| = |p(z)|``, so ``|p_0 p*| < |p_n p|`` where
      ``p`` has no zero, and Rouche gives ``p`` one zero more in the disk than
      ``q``; a zero ``z_0`` of ``p`` on the circle is a zero of ``p*``, hence
      of ``q``, and then neither is stable.

    Each ``q`` is divided by the gcd of its coefficients (a positive factor
    does not move the roots), which keeps the integers polynomial in size
    (about 11,000 bits for ``d = 10`` and 108-bit dyadic entries).

    Why not the discrete Lyapunov equation ``A^T P A - P = -I`` (stable iff
    it has a positive definite solution)? It is as exact, but it is a
    ``d(d+1)/2`` linear system: ``O(d^6)`` operations on long rationals,
    then an exact ``LDL^T``.  The characteristic polynomial costs ``d``
    integer matrix products (``O(d^4)``) and the recursion ``O(d^2)``: a few
    milliseconds for ``d = 10``.  The tests compare both, and mpmath
    eigenvalues at 50 digits (``tests/certificates/test_refutations_exact.py``).
    """
    N, D = _integer_matrix(A)
    n = len(N)
    if any(len(r) != n for r in N):
        raise ValueError(f"expected a square matrix, got shape {np.shape(A)}")
    if n == 0:
        return True
    c = _charpoly_integer(N)
    p = [ck * D ** k for k, ck in enumerate(c)]  # p(z) = D^n det(z I - A)
    while len(p) > 1:
        a0, an = p[0], p[-1]
        if abs(a0) >= abs(an):
            return False
        m = len(p) - 1
        q = [an * p[k + 1] - a0 * p[m - 1 - k] for k in range(m)]
        g = 0
        for v in q:
            g = math.gcd(g, v)
        p = [v // g for v in q] if g > 1 else q
    return True


# ---------------------------------------------------------------------------
# Lower bounds of the support of the minimal RPI set, decided exactly
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class PartialSupport:
    """Outcome of :func:`minimal_rpi_support_exceeds`.

    exceeds  proven: ``sum_{i<terms} h_W((A^i)^T c) > bound`` (exact comparison).
    lower    a Fraction ``<=`` that partial sum (the exact sum, or for a ball
             a proven lower bound of it, cut to about 128 significant bits,
             rounded down): for the report; the comparison used the full value.
    terms    the number of terms ``s`` summed.
    stopped  why the sum stopped without exceeding (None when it exceeds).
    work     the work spent (bit length of the row times ``d (d + m)``, summed).
    """

    exceeds: bool
    lower: Fraction
    terms: int
    stopped: str | None
    work: int


def _lcm_denominator(values) -> int:
    D = 1
    for v in values:
        D = D * v.denominator // math.gcd(D, v.denominator)
    return D


def _small_lower(num: int, den: int, bits: int = 128) -> Fraction:
    """A Fraction ``<= num / den`` (``num >= 0``, ``den > 0``) with about ``bits`` significant bits."""
    k = max(0, min(num.bit_length(), den.bit_length()) - bits)
    if k == 0:
        return Fraction(num, den)
    return Fraction(num >> k, (den >> k) + 1)


def _norm_lower(row: list[int], bits: int = 64) -> int:
    """An integer ``<= sqrt(sum row_k^2)``: the entries cut to their top ``bits`` bits, then ``isqrt``."""
    top = max((abs(v).bit_length() for v in row), default=0)
    t = max(0, top - bits)
    return math.isqrt(sum((abs(v) >> t) ** 2 for v in row)) << t


def minimal_rpi_support_exceeds(A: Any, c: Any, bound: Any, *, radius: Any, B: Any = None, max_terms: int,
                                max_work: int | float = math.inf) -> PartialSupport:
    """Decide exactly whether a partial sum ``sum_{i<s} h_W((A^i)^T c)``, ``s <= max_terms``, exceeds ``bound``.

    Every term is ``>= 0``, so each partial sum is a proven lower bound of
    ``h_{F_inf}(c)``, the support of the minimal RPI set
    ``F_inf = sum_{i >= 0} A^i W`` of ``x+ = A x + w``, ``w in W``, which every
    closed RPI set of a Schur stable ``A`` contains.  ``W`` is the matched box
    ``{B v : |v_j| <= radius_j}`` (``B`` given) or the ball
    ``{|w|_2 <= radius}`` (``B`` None).

    Exact: ``A``, ``c``, ``B``, the radii and ``bound`` are taken as exact
    rationals (floats at their binary values, Fractions, a dyadic matrix with
    ``to_fractions()``); the rows ``c A^i`` are kept as integers over
    ``D_c D^i`` (``D`` the common denominator of ``A``), so no rounding
    happens.  For the box ``h_W(r) = sum_j radius_j |r B_j|`` is exact; for
    the ball ``radius |r|_2`` is bounded below by an integer square root of
    the row cut to its top 64 bits (the row carries 64 extra bits from the
    start: a relative loss below ``2^-60`` per term).  The
    sum is compared with ``bound`` after every term, exactly.

    The entries of ``c A^i`` grow by the bit length of ``D`` at each term:
    ``max_work`` caps the sum of (bit length of the row) times ``d (d + m)``
    over the terms (about 0.2 ns of CPython integer arithmetic per unit).

    Returns
    -------
    PartialSupport
        ``exceeds`` True with the first ``s`` whose partial sum is above
        ``bound``; otherwise ``stopped`` says which cap ended the sum
        (``max_terms`` or ``max_work``).
    """
    MA, D = _integer_matrix(A)
    n = len(MA)
    if hasattr(c, "to_fractions"):
        c = c.to_fractions()
    cq = [_to_fraction(v) for v in np.asarray(c, dtype=object).reshape(-1)]
    if len(cq) != n or any(len(r) != n for r in MA):
        raise ValueError(f"A must be square and c must have {n} entries")
    ball = B is None
    Dc = _lcm_denominator(cq) << (64 if ball else 0)  # a ball: 64 more bits for the integer square roots
    row = [int(v * Dc) for v in cq]  # c A^i = row / (Dc D^i)
    if ball:
        rq = [_to_fraction(radius)]
        MB, DB, m = None, 1, 1
    else:
        MB, DB = _integer_matrix(B if hasattr(B, "to_fractions") else np.atleast_2d(np.asarray(B, dtype=object)))
        m = len(MB[0]) if MB else 0
        if len(MB) != n:
            raise ValueError(f"B must have {n} rows")
        rq = [_to_fraction(v) for v in np.asarray(radius, dtype=object).reshape(-1)]
        if len(rq) != m:
            raise ValueError(f"radius has {len(rq)} entries, B has {m} columns")
    if any(r < 0 for r in rq):
        raise ValueError("radius must be nonnegative")
    Q = _lcm_denominator(rq)
    R = [int(r * Q) for r in rq]
    bq = _to_fraction(bound)
    bn, bd = bq.numerator, bq.denominator
    shift = D.bit_length() - 1 if D & (D - 1) == 0 else None  # D = 2^shift: multiply by shifts
    base = bn * Q * Dc * DB  # the sum exceeds iff bd sum_j R_j acc_j > base D^(s-1)
    if 0 > bq:
        return PartialSupport(True, Fraction(0), 0, None, 0)
    acc = [0] * m
    den_pow = 1  # D^(s-1)
    work = 0
    colsB = None if ball else [[MB[k][j] for k in range(n)] for j in range(m)]
    colsA = [[MA[k][j] for k in range(n)] for j in range(n)]
    s = 0
    stopped = "max_terms"
    while s < max_terms:
        # term s: the row c A^s (integers over Dc D^s)
        if ball:
            terms = [_norm_lower(row)]
        else:
            terms = [abs(sum(a * b for a, b in zip(row, col) if a and b)) for col in colsB]
        if s == 0:
            acc = terms
        elif shift is not None:
            acc = [(a << shift) + t for a, t in zip(acc, terms)]
            den_pow <<= shift
        else:
            acc = [a * D + t for a, t in zip(acc, terms)]
            den_pow *= D
        s += 1
        total = sum(r * a for r, a in zip(R, acc))
        if bd * total > base * den_pow:
            return PartialSupport(True, _small_lower(total, Q * Dc * DB * den_pow), s, None, work)
        bits = max((abs(v).bit_length() for v in row), default=0)
        work += bits * n * (n + m)
        if work > max_work:
            stopped = "max_work"
            break
        if s < max_terms:
            row = [sum(a * b for a, b in zip(row, col) if a and b) for col in colsA]
    total = sum(r * a for r, a in zip(R, acc))
    return PartialSupport(False, _small_lower(total, Q * Dc * DB * den_pow), s, stopped, work)
