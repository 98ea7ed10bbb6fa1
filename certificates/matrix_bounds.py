"""Proven matrix bounds in floating point, vectorised over stacks of matrices.

A sound constant that rests on a matrix norm must not rest on LAPACK's
accuracy.  The bounds here use floating point only through facts of IEEE 754
binary64 arithmetic with rounding to nearest, which numpy's elementwise
``+ - * /`` and ``sqrt`` on ``float64`` arrays obey (one correctly rounded
operation each; no extended precision, no contraction into FMA across
separate ufunc calls):

(R1) ``fl(a o b) = (a o b)(1 + e)`` with ``|e| <= u = 2^-53`` for ``o`` in
     ``+ - * /`` and ``sqrt``, unless a product or quotient underflows, when
     ``fl(a o b) = a o b + n`` with ``|n| <= 2^-1075`` (sums and differences
     of floats are exact when they underflow);
(R2) hence ``np.nextafter(fl(x), inf) >= x`` and ``np.nextafter(fl(x), -inf)
     <= x`` for the exact result ``x`` of one operation (rounding to
     nearest moves by at most half an ulp; one step of ``nextafter`` moves
     by a whole ulp on that side, also at a power of two, where the ulp
     below is half the ulp above, and in the subnormal range);
(R3) the dot-product bound (Higham, *Accuracy and Stability of Numerical
     Algorithms*, 2nd ed., Lemma 3.1 and (3.4)-(3.5)): for ``s``, the
     recursive sum of the ``N`` rounded products ``fl(x_k y_k)``,
     ``|s - x^T y| <= gamma_N |x|^T |y| + N 2^-1074`` with ``gamma_N = N u /
     (1 - N u)``; the last term covers underflowing products (each ``<=
     2^-1075``, multiplied by at most ``prod (1 + e_k) < 2`` in the sums).

Nothing else is trusted: float SVDs and Cholesky factors only propose
candidates, which are then proven.

The verified 2-norm
-------------------
:func:`verify_norm_candidate` proves ``|M|_2 <= t`` for a float ``t``.  With
``G = M^T M`` (the smaller Gram matrix; ``|M|_2 = |M^T|_2``) and ``T <= t^2``
a float, the claim is ``A = T I - G >= 0`` (then ``lambda_max(G) <= T <= t^2``).
Pick a float ``delta > 0`` and let ``R`` be ANY float upper-triangular
matrix (we take the float Cholesky factor of ``fl(T I - G) - delta I``).  The
exact residual

    E = A - delta I - R^T R,    E_ij = T [i=j] - delta [i=j] - sum_k M_ki M_kj - sum_k R_ki R_kj,

is evaluated in floats as one dot product of length ``N = 2 + p + n``
(``p`` rows, ``n`` columns of ``M``); by (R3) its exact value satisfies
``|E_ij| <= |fl(E_ij)| + gamma_N (T [i=j] + delta [i=j] + (|M|^T |M|)_ij +
(|R|^T |R|)_ij) + N 2^-1074 =: Ebar_ij``, and ``Ebar`` is evaluated with
every operation rounded up (R2).  Then, for every unit ``x``,

    x^T A x = |R x|^2 + delta + x^T E x >= delta - |E|_2 >= delta - |Ebar|_F,

(``|x^T E x| <= |E|_2 <= | |E| |_2 <= |Ebar|_F``), so ``|Ebar|_F <= delta``
(``|Ebar|_F`` rounded up) proves ``A >= 0``.  The candidate ``t = s (1 +
rho)`` from a float SVD value ``s`` leaves ``lambda_min(A) ~ 2 rho s^2``;
``delta = rho T`` sits in the middle, so the proof succeeds once ``rho`` is
a small multiple of ``n N u`` (first try ``16 n N u``, about ``1e-14`` for
``2 x 2``).  A matrix whose true norm exceeds ``t`` can never pass: ``A``
then has a negative eigenvalue, and the inequality above would bound it
below by ``delta - |Ebar|_F >= 0``.

Interval matrices
-----------------
:func:`interval_norm_upper` bounds ``sup |M|_2`` over ``lo <= M <= hi`` by
the smaller of ``|mid|_2 + |rad|_2`` (``mid`` any float, ``rad >= max(hi -
mid, mid - lo)`` rounded up; ``|M - mid|_2 <= |rad|_2`` because ``|(M - mid)
x| <= rad |x|`` entrywise) and ``| max(|lo|, |hi|) |_2`` (``|M x| <= max(|lo|,
|hi|) |x|`` entrywise), each norm by :func:`spectral_norm_upper`, the sum
rounded up.  :func:`interval_matmul` and :func:`interval_add` enclose
products and sums of interval matrices with every end rounded outward.
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import Any

import numpy as np

from .exact import to_rational
from .rounding import float_down, float_up, sqrt_up

__all__ = [
    "U",
    "gamma",
    "up",
    "down",
    "frobenius_upper",
    "verify_norm_candidate",
    "spectral_norm_upper",
    "midrad",
    "interval_norm_upper",
    "interval_norm_estimate",
    "interval_add",
    "interval_mul",
    "interval_matmul",
    "interval_vector_norm_upper",
    "enclose_rational",
    "exact_triangular_inverse",
    "ellipsoid_halfwidths_upper",
]

#: Unit roundoff of binary64 with rounding to nearest.
U = 2.0**-53
#: Smallest positive subnormal.
_ETA = 2.0**-1074


def up(x):
    """``nextafter(x, +inf)``: an upper bound of the exact result of the one operation that gave ``x`` (R2)."""
    return np.nextafter(x, np.inf)


def down(x):
    """``nextafter(x, -inf)``: a lower bound of the exact result of the one operation that gave ``x``."""
    return np.nextafter(x, -np.inf)


def gamma(n: int) -> float:
    """A float ``>= gamma_n = n u / (1 - n u)`` (``n u < 1``)."""
    q = Fraction(int(n), 2**53)
    if q >= 1:
        return math.inf
    return float_up(q / (1 - q))


# --------------------------------------------------------------------------- Frobenius


def _sum_squares_up(A: np.ndarray) -> np.ndarray:
    """``>= sum`` of the squares over the last two axes of ``A >= 0`` (every operation rounded up)."""
    flat = A.reshape(A.shape[:-2] + (-1,))
    s = np.zeros(flat.shape[:-1])
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(flat.shape[-1]):
            a = flat[..., k]
            s = up(s + up(a * a))
    return s


def frobenius_upper(M) -> np.ndarray:
    """A float ``>= |M|_F`` for each matrix of a stack ``(..., r, c)``; non-finite entries give ``inf``."""
    M = np.asarray(M, dtype=float)
    A = np.abs(M)
    A = np.where(np.isnan(A), np.inf, A)
    s = _sum_squares_up(A)
    with np.errstate(invalid="ignore"):
        return up(np.sqrt(s))


# --------------------------------------------------------------------------- verified 2-norm


def _cholesky_upper(C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Float upper Cholesky factors of a stack ``(k, n, n)`` and a mask of the stacks where it ran through.

    Only a candidate: the proof of :func:`verify_norm_candidate` holds for any ``R``.
    """
    n = C.shape[1]
    R = np.zeros_like(C)
    ok = np.all(np.isfinite(C), axis=(1, 2))
    with np.errstate(all="ignore"):
        for j in range(n):
            piv = C[:, j, j] - np.einsum("ki,ki->k", R[:, :j, j], R[:, :j, j])
            good = piv > 0
            ok &= good
            rjj = np.sqrt(np.where(good, piv, 1.0))
            R[:, j, j] = rjj
            if j + 1 < n:
                row = C[:, j, j + 1:] - np.einsum("ki,kil->kl", R[:, :j, j], R[:, :j, j + 1:])
                R[:, j, j + 1:] = row / rjj[:, None]
    ok &= np.all(np.isfinite(R), axis=(1, 2))
    return R, ok


def _prove_gram(M: np.ndarray, T: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Mask of the stacks ``(k, p, n)`` where ``T I - M^T M >= 0`` is proven (module docstring)."""
    _, p, n = M.shape
    eye = np.eye(n)
    with np.errstate(all="ignore"):
        G = np.matmul(np.swapaxes(M, 1, 2), M)  # any float approximation: only for the candidate R
        C = T[:, None, None] * eye - G - delta[:, None, None] * eye
        R, ok = _cholesky_upper(C)
        # The residual E = T I - delta I - M^T M - R^T R: recursive sums, one rounding per product and per sum.
        s = T[:, None, None] * eye
        s = s - delta[:, None, None] * eye
        for q in range(p):
            s = s - M[:, q, :, None] * M[:, q, None, :]
        for q in range(n):
            s = s - R[:, q, :, None] * R[:, q, None, :]
        # Bound of the rounding error, every operation rounded up.
        absM, absR = np.abs(M), np.abs(R)
        b = up(T + delta)[:, None, None] * eye
        for q in range(p):
            b = up(b + up(absM[:, q, :, None] * absM[:, q, None, :]))
        for q in range(n):
            b = up(b + up(absR[:, q, :, None] * absR[:, q, None, :]))
        N = 2 + p + n
        b = up(up(gamma(N) * b) + N * _ETA)
        Ebar = up(np.abs(s) + b)
        Ebar = np.where(np.isnan(Ebar), np.inf, Ebar)
        e = up(np.sqrt(_sum_squares_up(Ebar)))
        return ok & np.isfinite(e) & (e <= delta) & (delta > 0) & np.isfinite(T)


def _oriented(M: np.ndarray) -> np.ndarray:
    """The stack with at least as many rows as columns (``|M|_2 = |M^T|_2``)."""
    return M if M.shape[-2] >= M.shape[-1] else np.swapaxes(M, -1, -2)


def verify_norm_candidate(M, t) -> np.ndarray:
    """Proven ``|M|_2 <= t`` per matrix of a stack ``(..., r, c)`` (``t`` of shape ``(...)``): a bool array.

    True only where the proof of the module docstring goes through (a
    too-small ``t`` is always rejected; a ``t`` within a relative ``1e-14``
    or so above the true norm may be rejected as well).  Non-finite entries
    or candidates give False.
    """
    M = np.asarray(M, dtype=float)
    if M.ndim < 2:
        raise ValueError("M needs shape (..., r, c)")
    batch = M.shape[:-2]
    t = np.broadcast_to(np.asarray(t, dtype=float), batch).reshape(-1)
    Mo = _oriented(M).reshape((-1,) + _oriented(M).shape[-2:])
    k, p, n = Mo.shape
    if p == 0 or n == 0:
        return (t >= 0).reshape(batch)
    finite = np.all(np.isfinite(Mo), axis=(1, 2)) & np.isfinite(t) & (t >= 0)
    with np.errstate(all="ignore"):
        T = down(t * t)  # T <= t^2
        if n == 1:  # a vector: |M|_2 = |M|_F
            return (finite & (frobenius_upper(Mo) <= t)).reshape(batch)
        # delta: half of the room t^2 - |M|_2^2 if t came from a float estimate; here from t alone.
        s_est = np.linalg.norm(np.where(finite[:, None, None], Mo, 0.0), ord=2, axis=(1, 2))
        room = T - s_est * s_est
        delta = np.where(room > 0, 0.5 * room, 0.0)
    out = np.zeros(k, dtype=bool)
    idx = np.nonzero(finite & (delta > 0))[0]
    if idx.size:
        out[idx] = _prove_gram(Mo[idx], T[idx], delta[idx])
    # The zero matrix: |M|_2 = 0 <= t exactly.
    out |= finite & np.all(Mo == 0, axis=(1, 2))
    return out.reshape(batch)


#: Relative margins of the candidates ``t = s (1 + rho)`` tried in turn, as multiples of ``n N u``.
_RHO_FACTORS = (16.0, 16.0 * 64, 16.0 * 64**2, 16.0 * 64**3, 16.0 * 64**4)


def spectral_norm_upper(M) -> np.ndarray:
    """A proven float ``>= |M|_2`` for each matrix of a stack ``(..., r, c)``.

    A float SVD gives ``s``; the candidates ``s (1 + rho)`` are proven by
    :func:`verify_norm_candidate` for growing ``rho`` (from ``16 n N u``);
    where no candidate is proven (or the matrix is not finite) the result
    is the Frobenius bound :func:`frobenius_upper`, which is always proven
    (``inf`` for non-finite entries).  The result never exceeds the
    Frobenius bound.
    """
    M = np.asarray(M, dtype=float)
    if M.ndim < 2:
        raise ValueError("M needs shape (..., r, c)")
    batch = M.shape[:-2]
    Mo = _oriented(M)
    Mo = Mo.reshape((-1,) + Mo.shape[-2:])
    _, p, n = Mo.shape
    if p == 0 or n == 0:
        return np.zeros(batch)
    frob = frobenius_upper(Mo)
    if n == 1:
        return frob.reshape(batch)
    out = frob.copy()
    finite = np.all(np.isfinite(Mo), axis=(1, 2))
    zero = finite & np.all(Mo == 0, axis=(1, 2))
    out[zero] = 0.0
    todo = np.nonzero(finite & ~zero)[0]
    if todo.size:
        with np.errstate(all="ignore"):
            s = np.linalg.norm(Mo[todo], ord=2, axis=(1, 2))
        base = n * (2 + p + n) * U
        for factor in _RHO_FACTORS:
            if not todo.size:
                break
            rho = factor * base
            with np.errstate(all="ignore"):
                t = up(s * (1.0 + rho))
                T = down(t * t)
                delta = down(rho * T)  # lambda_min(T I - G) ~ 2 rho T: delta in the middle
            good = np.isfinite(t) & (delta > 0)
            ok = np.zeros(todo.size, dtype=bool)
            if np.any(good):
                ok[good] = _prove_gram(Mo[todo[good]], T[good], delta[good])
            out[todo[ok]] = np.minimum(t[ok], frob[todo[ok]])
            todo, s = todo[~ok], s[~ok]
    return out.reshape(batch)


# --------------------------------------------------------------------------- interval matrices


def midrad(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """``(mid, rad)`` with ``[lo, hi]`` inside ``mid +- rad`` entrywise (``rad`` rounded up)."""
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    with np.errstate(all="ignore"):
        mid = 0.5 * lo + 0.5 * hi
        rad = up(np.maximum(hi - mid, mid - lo))
    return mid, rad


def _interval_stack(lo, hi, check: bool):
    """``(lo, hi, finite, mid, rad)`` of a stack of interval matrices, non-finite ones zeroed; None if empty."""
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    if check:
        if lo.shape != hi.shape or lo.ndim < 2:
            raise ValueError("lo and hi need the same shape (..., r, c)")
        if np.any(lo > hi):
            raise ValueError("lo > hi somewhere")
    if lo.shape[-1] == 0 or lo.shape[-2] == 0:
        return None
    finite = np.all(np.isfinite(lo) & np.isfinite(hi), axis=(-2, -1))
    lo = np.where(finite[..., None, None], lo, 0.0)
    hi = np.where(finite[..., None, None], hi, 0.0)
    mid, rad = midrad(lo, hi)
    return lo, hi, finite, mid, rad


def interval_norm_upper(lo, hi) -> np.ndarray:
    """A proven float ``>= sup |M|_2`` over ``lo <= M <= hi`` for each matrix of a stack ``(..., r, c)``.

    The smaller of the midpoint-radius and the entrywise-absolute bounds
    (module docstring); a non-finite end gives ``inf``.
    """
    prep = _interval_stack(lo, hi, check=True)
    if prep is None:
        return np.zeros(np.shape(lo)[:-2])
    lo, hi, finite, mid, rad = prep
    with np.errstate(over="ignore"):
        mr = up(spectral_norm_upper(mid) + spectral_norm_upper(rad))
    ab = spectral_norm_upper(np.maximum(np.abs(lo), np.abs(hi)))
    return np.where(finite, np.minimum(mr, ab), np.inf)


def interval_norm_estimate(lo, hi) -> np.ndarray:
    """The float value of the bound of :func:`interval_norm_upper` (float SVDs): NOT proven, for steering only.

    Within a relative ``1e-13`` or so of the proven bound; a search may use
    it to decide where to look, as long as what it reports is then proven.
    """
    prep = _interval_stack(lo, hi, check=False)
    if prep is None:
        return np.zeros(np.shape(lo)[:-2])
    lo, hi, finite, mid, rad = prep
    norm = np.linalg.norm
    mr = norm(mid, ord=2, axis=(-2, -1)) + norm(rad, ord=2, axis=(-2, -1))
    ab = norm(np.maximum(np.abs(lo), np.abs(hi)), ord=2, axis=(-2, -1))
    return np.where(finite, np.minimum(mr, ab), np.inf)


def _clean(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.where(np.isnan(lo), -np.inf, lo), np.where(np.isnan(hi), np.inf, hi)


def interval_add(alo, ahi, blo, bhi) -> tuple[np.ndarray, np.ndarray]:
    """Enclosure of ``[a] + [b]`` (broadcasting), ends rounded outward."""
    with np.errstate(all="ignore"):
        return _clean(down(np.asarray(alo, float) + blo), up(np.asarray(ahi, float) + bhi))


def interval_mul(alo, ahi, blo, bhi) -> tuple[np.ndarray, np.ndarray]:
    """Enclosure of ``[a] [b]`` entrywise (broadcasting), ends rounded outward (``0 * inf = 0``)."""
    with np.errstate(all="ignore"):
        c = np.stack(np.broadcast_arrays(alo * blo, alo * bhi, ahi * blo, ahi * bhi))
    c = np.where(np.isnan(c), 0.0, c)  # 0 * inf: the factor 0 is exact
    return down(c.min(axis=0)), up(c.max(axis=0))


def interval_matmul(alo, ahi, blo, bhi) -> tuple[np.ndarray, np.ndarray]:
    """Enclosure of ``[A] [B]`` for stacks ``(..., r, q)`` and ``(..., q, c)`` (broadcast), ends rounded outward.

    Each entry is ``sum_k [A]_ik [B]_kj``: every product and every partial
    sum rounded outward by one ulp (R2).  Point matrices are intervals with
    equal ends.
    """
    alo, ahi = np.asarray(alo, float), np.asarray(ahi, float)
    blo, bhi = np.asarray(blo, float), np.asarray(bhi, float)
    q = alo.shape[-1]
    if blo.shape[-2] != q:
        raise ValueError(f"shapes {alo.shape} and {blo.shape} do not compose")
    shape = np.broadcast_shapes(alo.shape[:-1] + (1,), blo.shape[:-2] + (1, blo.shape[-1]))
    slo = np.zeros(shape)
    shi = np.zeros(shape)
    for k in range(q):
        plo, phi = interval_mul(alo[..., :, k, None], ahi[..., :, k, None], blo[..., None, k, :], bhi[..., None, k, :])
        slo, shi = interval_add(slo, shi, plo, phi)
    return slo, shi


def interval_vector_norm_upper(lo, hi) -> np.ndarray:
    """A float ``>= sup |v|_2`` over ``lo <= v <= hi`` (last axis the vector), rounded up."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    a = np.maximum(np.abs(lo), np.abs(hi))
    return frobenius_upper(a[..., None])


def enclose_rational(R: Any) -> tuple[np.ndarray, np.ndarray]:
    """Float ends ``(lo, hi)`` enclosing an array of exact rationals (or floats, then ``lo = hi``)."""
    Rq = to_rational(R)
    lo = np.empty(Rq.shape)
    hi = np.empty(Rq.shape)
    for idx in np.ndindex(Rq.shape):
        lo[idx] = float_down(Rq[idx])
        hi[idx] = float_up(Rq[idx])
    return lo, hi


def exact_triangular_inverse(S: Any) -> np.ndarray:
    """Exact rational inverse (object array of Fractions) of an upper-triangular matrix with nonzero diagonal."""
    Sq = to_rational(S)
    n = Sq.shape[0]
    if Sq.shape != (n, n):
        raise ValueError("S must be square")
    if any(Sq[i, j] != 0 for i in range(n) for j in range(i)):
        raise ValueError("S must be upper triangular")
    if any(Sq[i, i] == 0 for i in range(n)):
        raise ValueError("S is singular")
    X = np.empty((n, n), dtype=object)
    for j in range(n):  # solve S x = e_j by back substitution
        for i in range(n - 1, -1, -1):
            acc = Fraction(1 if i == j else 0)
            for k in range(i + 1, n):
                acc -= Sq[i, k] * X[k, j]
            X[i, j] = acc / Sq[i, i]
    return X


def ellipsoid_halfwidths_upper(P: Any, level: float = 1.0) -> np.ndarray:
    """Floats ``h_i >= sqrt(level (P^-1)_ii)``: the box ``|x_i| <= h_i`` contains ``{x^T P x <= level}``.

    ``P`` exactly symmetric, positive definite.  For ``level = 1`` each
    ``h_i`` (a float candidate from ``sqrt((P^-1)_ii)``, moved up) is proven
    by the exact Schur test ``[[h_i^2, e_i^T], [e_i, P]] >= 0``, which holds
    iff ``e_i^T P^-1 e_i <= h_i^2``.  For another level the result is
    ``sqrt(level) h_i``, both factors and the product rounded up
    (``max_{x^T P x <= level} x_i = sqrt(level e_i^T P^-1 e_i)``).
    ``level <= 0`` gives zeros.
    """
    from .exact import exact_psd, rational_symmetric_part

    Pq = rational_symmetric_part(P)
    d = Pq.shape[0]
    level = float(level)
    if not level > 0:
        return np.zeros(d)
    if math.isinf(level):
        return np.full(d, math.inf)
    Pf = np.asarray(P, dtype=float)
    diag = np.diag(np.linalg.inv(Pf))
    h1 = np.empty(d)
    for i in range(d):
        h = float(np.sqrt(max(float(diag[i]), 0.0)))
        for rel in (1e-15, 1e-12, 1e-9, 1e-6, 1e-3, 1.0):
            cand = float_up(Fraction(h) * (1 + Fraction(rel)))
            if cand <= 0:
                continue
            Mx = np.empty((d + 1, d + 1), dtype=object)
            Mx[0, 0] = Fraction(cand) ** 2
            Mx[0, 1:] = [Fraction(int(k == i)) for k in range(d)]
            Mx[1:, 0] = Mx[0, 1:]
            Mx[1:, 1:] = Pq
            if exact_psd(Mx).holds:
                h1[i] = cand
                break
        else:
            raise ArithmeticError(f"half-width {i} of the ellipsoid not proven (is P positive definite?)")
    s = sqrt_up(Fraction(level))
    return np.array([float_up(Fraction(s) * Fraction(v)) for v in h1])
