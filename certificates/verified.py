"""Float candidates proven by exact checks: eigenvalue and norm bounds, ellipsoid inclusions.

Each function computes a floating-point candidate (numpy), moves it a little
to the safe side, and proves it by an exact rational ``LDL^T``
(:func:`certificates.exact.exact_psd`) on the matrices as given (floats at
their exact binary value, or Fractions).  If the proof fails, the candidate
is moved further (a few times, by growing relative steps); if it still
fails, ``ProofFailed`` is raised, so a caller never receives an unproven
number as sound.

* :func:`lambda_max_upper`: ``u`` with ``u I - M >= 0`` (so ``lambda_max(M) <= u``);
* :func:`lambda_min_lower`: ``l`` with ``M - l I >= 0``;
* :func:`norm2_upper`: ``s >= |M|_2`` (``s^2 I - M^T M >= 0``, ``M^T M`` exact);
* :func:`level_in_slab`: a level ``c`` with ``{x^T P x <= c}`` inside
  ``{|a^T x| <= b}`` (Schur complement ``[[b^2/c, a^T], [a, P]] >= 0``);
* :func:`level_in_box`: the same for a box containing 0 (one slab per face);
* :func:`level_in_ellipsoid`: ``c`` with ``{x^T P x <= c}`` inside
  ``{x^T S x <= alpha}`` (``alpha P - c S >= 0``).
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import Any

import numpy as np

from .exact import exact_psd, rational_matmul, to_float, to_rational
from .rounding import float_down, float_up, sqrt_up

__all__ = [
    "ProofFailed",
    "lambda_max_upper",
    "lambda_min_lower",
    "norm2_upper",
    "level_in_slab",
    "level_in_box",
    "level_in_ellipsoid",
]

#: Relative moves of a candidate tried in turn before giving up.
_STEPS = (0.0, 1e-15, 1e-12, 1e-10, 1e-8, 1e-6, 1e-4)


class ProofFailed(ArithmeticError):
    """No candidate near the floating-point value could be proven exactly."""


def _sym_rational(M: Any) -> np.ndarray:
    R = to_rational(M)
    if R.ndim != 2 or R.shape[0] != R.shape[1]:
        raise ValueError(f"expected a square matrix, got shape {R.shape}")
    if any(R[i, j] != R[j, i] for i in range(R.shape[0]) for j in range(i)):
        raise ValueError("matrix is not exactly symmetric")
    return R


def _float_eigs(R: np.ndarray) -> np.ndarray:
    F = to_float(R)
    return np.linalg.eigvalsh(0.5 * (F + F.T))


def _shifted(R: np.ndarray, t: float, sign: int) -> np.ndarray:
    """``t I - R`` (sign +1) or ``R - t I`` (sign -1), exactly."""
    n = R.shape[0]
    tq = Fraction(t)
    out = (-R if sign > 0 else R.copy()).astype(object)
    for i in range(n):
        out[i, i] = out[i, i] + (tq if sign > 0 else -tq)
    return out


def lambda_max_upper(M: Any) -> float:
    """A float ``u`` with ``u I - M >= 0`` proven exactly (``M`` exactly symmetric)."""
    R = _sym_rational(M)
    if R.shape[0] == 0:
        return -math.inf
    lam = float(_float_eigs(R).max())
    scale = max(abs(lam), float(np.max(np.abs(to_float(R)))), 1e-300)
    for step in _STEPS:
        u = float_up(Fraction(lam) + Fraction(step * scale))
        if exact_psd(_shifted(R, u, +1)).holds:
            return u
    raise ProofFailed(f"lambda_max <= {lam:.17g} (+ margin) not proven")


def lambda_min_lower(M: Any) -> float:
    """A float ``l`` with ``M - l I >= 0`` proven exactly."""
    R = _sym_rational(M)
    if R.shape[0] == 0:
        return math.inf
    lam = float(_float_eigs(R).min())
    scale = max(abs(lam), float(np.max(np.abs(to_float(R)))), 1e-300)
    for step in _STEPS:
        low = float_down(Fraction(lam) - Fraction(step * scale))
        if exact_psd(_shifted(R, low, -1)).holds:
            return low
    raise ProofFailed(f"lambda_min >= {lam:.17g} (- margin) not proven")


def norm2_upper(M: Any) -> float:
    """A float ``s >= |M|_2`` (spectral norm), proven by ``s^2 I - M^T M >= 0`` exactly."""
    R = to_rational(np.atleast_2d(np.asarray(M, dtype=object if np.asarray(M).dtype == object else float)))
    if R.size == 0:
        return 0.0
    G = rational_matmul(R.T, R)
    lam = lambda_max_upper(G)
    return sqrt_up(max(Fraction(lam), Fraction(0)))


def _schur_holds(P: np.ndarray, a: np.ndarray, b2_over_c: Fraction) -> bool:
    d = P.shape[0]
    M = np.empty((d + 1, d + 1), dtype=object)
    M[0, 0] = b2_over_c
    M[0, 1:] = a
    M[1:, 0] = a
    M[1:, 1:] = P
    return exact_psd(M).holds


def level_in_slab(P: Any, a: Any, b: float) -> float:
    """The largest float ``c`` with ``{x^T P x <= c} ⊂ {|a^T x| <= b}``: ``b^2 / (a^T P^-1 a)`` rounded down.

    ``P`` must be positive definite (checked exactly); ``max_{x^T P x <= c} a^T x =
    sqrt(c a^T P^{-1} a)``.  The level is computed exactly (Fractions) and
    rounded down, so a level beyond the float range gives the largest float
    and one below it gives 0.  The result is then checked by the exact test
    ``[[b^2/c, a^T], [a, P]] >= 0`` (Schur complement of the ``P`` block).
    ``a = 0`` gives ``inf``; ``b <= 0`` gives 0.
    """
    Pr = _sym_rational(P)
    if not exact_psd(Pr, strict=True).holds:
        raise ValueError("P must be positive definite")
    ar = to_rational(np.asarray(a, dtype=float).reshape(-1))
    if not any(ar):
        return math.inf
    bq = Fraction(float(b))
    if bq <= 0:
        return 0.0
    c = float_down(bq * bq / _inverse_form(Pr, ar))
    if c == 0.0 or _schur_holds(Pr, ar, bq * bq / Fraction(c)):  # c = 0: {x = 0} is in the slab
        return c
    raise ProofFailed(f"ellipsoid level {c:.17g} inside the slab not proven")


def level_in_box(P: Any, lo: Any, hi: Any) -> float:
    """A proven level ``c`` with ``{x^T P x <= c}`` inside the box ``[lo, hi]`` (``lo < 0 < hi``), else 0."""
    lo = np.asarray(lo, dtype=float).reshape(-1)
    hi = np.asarray(hi, dtype=float).reshape(-1)
    if not (np.all(lo < 0) and np.all(hi > 0)):
        return 0.0
    d = lo.size
    best = math.inf
    for j in range(d):
        e = np.zeros(d)
        e[j] = 1.0
        best = min(best, level_in_slab(P, e, min(-lo[j], hi[j])))
    return best


def level_in_ellipsoid(P: Any, S: Any, alpha: float) -> float:
    """A proven float ``c`` with ``{x^T P x <= c}`` inside ``{x^T S x <= alpha}`` (``alpha P - c S >= 0``).

    The candidate is ``alpha / lambda_max(P^{-1/2} S P^{-1/2})`` in floats,
    moved down until ``alpha P - c S >= 0`` is proven exactly; a level below
    the float range gives 0.  ``alpha = inf`` gives ``inf``; ``alpha <= 0``
    gives 0; ``S <= 0`` (proven exactly) gives ``inf``.
    """
    if math.isinf(alpha) and alpha > 0:
        return math.inf
    if not alpha > 0:
        return 0.0
    Pr, Sr = _sym_rational(P), _sym_rational(S)
    Pf, Sf = to_float(Pr), to_float(Sr)
    L = np.linalg.cholesky(Pf)
    Li = np.linalg.inv(L)
    lam = float(np.linalg.eigvalsh(Li @ Sf @ Li.T).max())
    if lam <= 0:
        if exact_psd(-Sr).holds:
            return math.inf  # S <= 0 exactly: {x^T S x <= alpha} is the whole space
        # S > 0 somewhere below the float resolution (e.g. 1e-400, or underflow in Li S Li^T):
        # lambda_max(P^-1 S) <= lambda_max(S) / lambda_min(P), both proven.
        lp = lambda_min_lower(Pr)
        if not lp > 0:
            raise ProofFailed("P is not proven positive definite")
        lam = lambda_max_upper(Sr) / lp  # may underflow to 0: the candidate is then the largest float
    aq = Fraction(float(alpha))
    big = float(np.finfo(float).max)
    c0 = min(float(alpha) / lam, big) if lam > 0 else big
    for step in _STEPS:
        c = float_down(Fraction(c0) * (1 - Fraction(step)))
        if exact_psd(Pr * aq - Sr * Fraction(c)).holds:  # c = 0 holds: {x = 0} is in the set
            return c
    raise ProofFailed(f"ellipsoid level {c0:.17g} inside the terminal set not proven")


# ===========================================================================
# Exact dyadic matrices (appended): products and sums of float matrices
# without rounding and without the gcd of every Fraction operation.
# ===========================================================================
#
# Every finite float is a dyadic rational ``p 2^e``; sums and products of
# dyadic rationals are dyadic.  A :class:`Dyadic` keeps a whole matrix as an
# integer matrix ``m`` (numpy object array of Python ints) and one exponent
# ``e``: value ``m 2^e``.  Matrix products are integer matrix products, so the
# exact value of e.g. ``A^T P A`` or ``A_K^100`` costs about as much as the
# sizes of the integers, never a normalisation per operation.  Since
# ``2^e > 0``, ``m 2^e`` is PSD iff ``m`` is: :func:`dyadic_psd` runs the exact
# ``LDL^T`` on the integers.

def _dyadic_parts(x: Any) -> tuple[int, int]:
    """``x = p 2^e`` exactly, for a finite float, an int or a Fraction with a power-of-two denominator."""
    if isinstance(x, (bool, np.bool_)):
        raise TypeError("booleans are not numbers here")
    if isinstance(x, (int, np.integer)):
        return int(x), 0
    if isinstance(x, (float, np.floating)):
        xf = float(x)
        if not math.isfinite(xf):
            raise ValueError(f"non-finite value {x!r} has no exact value")
        p, q = xf.as_integer_ratio()
        return p, -(q.bit_length() - 1)
    if isinstance(x, Fraction):
        q = x.denominator
        if q & (q - 1):
            raise ValueError(f"{x} is not a dyadic rational (denominator {q})")
        return x.numerator, -(q.bit_length() - 1)
    p, q = getattr(x, "p", None), getattr(x, "q", None)  # sympy Rational
    if isinstance(p, int) and isinstance(q, int) and q > 0:
        return _dyadic_parts(Fraction(p, q))
    raise TypeError(f"cannot take {type(x).__name__} as an exact dyadic number")


def _trailing_zeros(v: int) -> int:
    return (v & -v).bit_length() - 1


class Dyadic:
    """An exact array of dyadic rationals ``m * 2**e`` (``m``: object array of Python ints).

    Build with :meth:`of` (floats at their exact binary value, ints, dyadic
    Fractions, or another Dyadic); combine with ``+``, ``-``, ``@``, ``*``
    (elementwise, broadcasting), ``.T``, indexing, :meth:`hstack`,
    :meth:`vstack`, :meth:`block`, :meth:`power`; read out with
    :meth:`to_fractions`, :meth:`to_float` (correctly rounded),
    :meth:`float_bounds` (outward).  Every operation is exact.
    """

    __slots__ = ("m", "e")

    def __init__(self, m: np.ndarray, e: int) -> None:
        self.m = np.asarray(m, dtype=object)
        self.e = int(e)

    # -- construction
    @classmethod
    def of(cls, M: Any) -> "Dyadic":
        if isinstance(M, Dyadic):
            return M
        arr = np.asarray(M, dtype=object) if not isinstance(M, np.ndarray) or M.dtype == object else M
        parts = [_dyadic_parts(v) for v in arr.reshape(-1)]
        nz = [e for p, e in parts if p]
        e0 = min(nz) if nz else 0
        m = np.empty(len(parts), dtype=object)
        for i, (p, e) in enumerate(parts):
            m[i] = (p << (e - e0)) if p else 0
        return cls(m.reshape(np.shape(arr)), e0).normalised()

    @classmethod
    def eye(cls, n: int) -> "Dyadic":
        m = _ints(np.zeros((n, n), dtype=object))
        for i in range(n):
            m[i, i] = 1
        return cls(m, 0)

    @classmethod
    def zeros(cls, shape) -> "Dyadic":
        return cls(_ints(np.zeros(shape, dtype=object)), 0)

    # -- structure
    @property
    def shape(self) -> tuple[int, ...]:
        return self.m.shape

    @property
    def T(self) -> "Dyadic":
        return Dyadic(self.m.T, self.e)

    def __getitem__(self, idx) -> "Dyadic":
        return Dyadic(self.m[idx], self.e)

    def normalised(self) -> "Dyadic":
        """The same value with the common power of two taken out of ``m``."""
        tz = None
        for v in self.m.reshape(-1):
            if v:
                t = _trailing_zeros(int(v))
                tz = t if tz is None else min(tz, t)
                if tz == 0:
                    return self
        if tz is None:
            return Dyadic(self.m, 0)
        return Dyadic(_shift(self.m, -tz), self.e + tz)

    # -- arithmetic
    @staticmethod
    def _aligned(a: "Dyadic", b: "Dyadic") -> tuple[np.ndarray, np.ndarray, int]:
        e = min(a.e, b.e)
        return _shift(a.m, a.e - e), _shift(b.m, b.e - e), e

    def __add__(self, o) -> "Dyadic":
        o = Dyadic.of(o)
        am, bm, e = Dyadic._aligned(self, o)
        return Dyadic(am + bm, e)

    __radd__ = __add__

    def __neg__(self) -> "Dyadic":
        return Dyadic(-self.m, self.e)

    def __sub__(self, o) -> "Dyadic":
        return self + (-Dyadic.of(o))

    def __rsub__(self, o) -> "Dyadic":
        return Dyadic.of(o) - self

    def __mul__(self, o) -> "Dyadic":
        o = Dyadic.of(o)
        return Dyadic(self.m * o.m, self.e + o.e)

    __rmul__ = __mul__

    def __matmul__(self, o) -> "Dyadic":
        o = Dyadic.of(o)
        return Dyadic(self.m @ o.m, self.e + o.e).normalised()

    def __rmatmul__(self, o) -> "Dyadic":
        return Dyadic.of(o) @ self

    def half(self) -> "Dyadic":
        """``self / 2``, exactly."""
        return Dyadic(self.m, self.e - 1)

    def sym(self) -> "Dyadic":
        """``(M + M^T) / 2``: the matrix of the quadratic form ``x^T M x``."""
        return (self + self.T).half()

    def power(self, n: int) -> "Dyadic":
        """``M^n`` by repeated squaring (``n >= 0``)."""
        if n < 0:
            raise ValueError("negative power")
        result = Dyadic.eye(self.shape[0])
        base = self
        while n:
            if n & 1:
                result = result @ base
            n >>= 1
            if n:
                base = base @ base
        return result

    @staticmethod
    def hstack(parts) -> "Dyadic":
        parts = [Dyadic.of(p) for p in parts]
        e = min(p.e for p in parts)
        return Dyadic(np.hstack([_shift(p.m, p.e - e) for p in parts]), e)

    @staticmethod
    def vstack(parts) -> "Dyadic":
        parts = [Dyadic.of(p) for p in parts]
        e = min(p.e for p in parts)
        return Dyadic(np.vstack([_shift(p.m, p.e - e) for p in parts]), e)

    @staticmethod
    def block(rows) -> "Dyadic":
        return Dyadic.vstack([Dyadic.hstack(r) for r in rows])

    # -- read-out
    def to_fractions(self) -> np.ndarray:
        out = np.empty(self.shape, dtype=object)
        for idx in np.ndindex(self.shape):
            v = int(self.m[idx])
            out[idx] = Fraction(v << self.e) if self.e >= 0 else Fraction(v, 1 << -self.e)
        return out

    def to_float(self) -> np.ndarray:
        """Nearest floats (correctly rounded)."""
        out = np.empty(self.shape, dtype=float)
        for idx, q in zip(np.ndindex(self.shape), self.to_fractions().reshape(-1)):
            out[idx] = _nearest_float(q)
        return out

    def float_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Floats ``lo <= self <= hi`` entrywise (each the nearest float on its side)."""
        lo = np.empty(self.shape, dtype=float)
        hi = np.empty(self.shape, dtype=float)
        for idx, q in zip(np.ndindex(self.shape), self.to_fractions().reshape(-1)):
            lo[idx], hi[idx] = float_down(q), float_up(q)
        return lo, hi

    def __repr__(self) -> str:
        return f"Dyadic(shape={self.shape}, e={self.e}, bits={self.max_bits()})"

    def max_bits(self) -> int:
        return max((int(v).bit_length() for v in self.m.reshape(-1)), default=0)


def _ints(m: np.ndarray) -> np.ndarray:
    out = np.empty(m.shape, dtype=object)
    for idx in np.ndindex(m.shape):
        out[idx] = int(m[idx])
    return out


def _shift(m: np.ndarray, k: int) -> np.ndarray:
    """``m * 2^k`` for ``k >= 0``; for ``k < 0`` an exact right shift (the caller knows it is exact)."""
    if k == 0:
        return m
    out = np.empty(m.shape, dtype=object)
    flat_in, flat_out = m.reshape(-1), out.reshape(-1)
    if k > 0:
        for i, v in enumerate(flat_in):
            flat_out[i] = int(v) << k
    else:
        for i, v in enumerate(flat_in):
            flat_out[i] = int(v) >> -k
    return out


def _nearest_float(q: Fraction) -> float:
    try:
        return float(q)
    except OverflowError:
        return math.inf if q > 0 else -math.inf


def dyadic_psd(M: "Dyadic", strict: bool = False):
    """``M >= 0`` (``> 0``) decided exactly: :func:`exact_psd` of the integer matrix of ``M`` (same sign pattern)."""
    M = Dyadic.of(M)
    return exact_psd(M.m, strict=strict)


__all__ += ["Dyadic", "dyadic_psd", "generalized_max_upper", "inverse_form_upper"]


#: Relative moves (of the candidate's own size) tried by the appended functions, finer than _STEPS.
_FINE_STEPS = (0.0, 1e-15, 1e-14, 1e-13, 1e-12, 1e-11, 1e-10, 1e-9, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2)


def generalized_max_upper(Pa: Any, Pb: Any) -> float:
    """A float ``u`` with ``u Pb - Pa >= 0`` proven exactly, so ``x^T Pa x <= u x^T Pb x`` for all ``x``.

    ``Pb`` must be positive definite (checked exactly); ``Pa`` symmetric.  Either
    may be a :class:`Dyadic`, a Fraction array or floats (exact binary value).
    The candidate is the float ``lambda_max(Pb^{-1/2} Pa Pb^{-1/2})``, moved up
    by growing relative steps until the exact test holds
    (:class:`ProofFailed` otherwise).
    """
    Da, Db = Dyadic.of(Pa), Dyadic.of(Pb)
    if not dyadic_psd(Db, strict=True).holds:
        raise ValueError("Pb must be positive definite")
    Fa, Fb = Da.to_float(), Db.to_float()
    Fa, Fb = 0.5 * (Fa + Fa.T), 0.5 * (Fb + Fb.T)
    Li = np.linalg.inv(np.linalg.cholesky(Fb))
    lam = float(np.linalg.eigvalsh(Li @ Fa @ Li.T).max())
    size = abs(lam) if lam != 0 else max(float(np.max(np.abs(Fa))) / max(float(np.min(np.linalg.eigvalsh(Fb))), 1e-300), 1e-300)
    def proven(u: float) -> bool:
        return dyadic_psd_rounded(Db * Dyadic.of(u) - Da)

    for step in _FINE_STEPS:
        u = float_up(Fraction(lam) + Fraction(step) * Fraction(size))
        if proven(u):
            break
    else:
        raise ProofFailed(f"x^T Pa x <= {lam:.17g} x^T Pb x (+ margin) not proven")
    # Tighten (ill-conditioned Pb makes the float candidate coarse): the exact Rayleigh quotient
    # of the float eigenvector is a lower bound of the exact maximum; bisect between it and u.
    try:
        import scipy.linalg as sla

        _, vecs = sla.eigh(Fa, Fb)
        x = Dyadic.of(vecs[:, -1].reshape(-1, 1))
        num, den = (x.T @ Da @ x).to_fractions()[0, 0], (x.T @ Db @ x).to_fractions()[0, 0]
        lo = num / den
    except (np.linalg.LinAlgError, ValueError, ZeroDivisionError):
        return u
    hi = Fraction(u)
    for _ in range(40):
        if hi - lo <= Fraction(1, 10**14) * abs(hi):
            break
        mid = float_up((lo + hi) / 2)
        if not (lo < Fraction(mid) < hi):
            break
        if proven(mid):
            hi = Fraction(mid)
        else:
            lo = Fraction(mid)
    return float(hi)


def _exact_inverse_form(P: Dyadic, a: Dyadic) -> Fraction:
    """``a^T P^{-1} a`` exactly (Gaussian elimination in Fractions; ``P`` nonsingular)."""
    return _inverse_form(P.to_fractions(), a.to_fractions())


def _inverse_form(P: np.ndarray, a: np.ndarray) -> Fraction:
    """``a^T P^{-1} a`` exactly, for Fraction arrays (``P`` nonsingular, ``a`` any shape of ``n`` entries)."""
    n = P.shape[0]
    a = list(np.asarray(a, dtype=object).reshape(-1))
    M = [list(row) + [v] for row, v in zip(P, a)]
    for k in range(n):
        piv = next(i for i in range(k, n) if M[i][k] != 0)
        M[k], M[piv] = M[piv], M[k]
        for i in range(k + 1, n):
            f = M[i][k] / M[k][k]
            if f:
                M[i] = [x - f * y for x, y in zip(M[i], M[k])]
    y = [Fraction(0)] * n
    for k in range(n - 1, -1, -1):
        y[k] = (M[k][n] - sum((M[k][j] * y[j] for j in range(k + 1, n)), Fraction(0))) / M[k][k]
    return sum((v * w for v, w in zip(a, y)), Fraction(0))


def inverse_form_upper(P: Any, a: Any) -> float:
    """A float ``t >= a^T P^{-1} a`` proven by the exact Schur test ``[[t, a^T], [a, P]] >= 0``.

    ``P`` positive definite (checked exactly), ``a`` a vector; both exact
    (floats at their binary value, Fractions or :class:`Dyadic`).  The
    candidate is the float value, moved up by at most ``1e-13`` relative;
    when that is not proven (ill-conditioned ``P``), the exact value of
    ``a^T P^{-1} a`` (Fractions) rounded up.
    """
    DP = Dyadic.of(P)
    Da = Dyadic.of(a)
    Da = Dyadic(Da.m.reshape(-1), Da.e)
    if not dyadic_psd(DP, strict=True).holds:
        raise ValueError("P must be positive definite")
    if not any(Da.m):
        return 0.0
    Pf, af = DP.to_float(), Da.to_float()
    Ps = 0.5 * (Pf + Pf.T)
    y = np.linalg.solve(Ps, af)
    # Two steps of iterative refinement on the exact residual a - P y (the float solve alone is off by
    # about cond(P) eps, which LAPACK builds differ in): the candidate is then tight even for cond 1e11.
    DPs = DP.sym()
    for _ in range(2):
        if not np.all(np.isfinite(y)):
            break
        y = y + np.linalg.solve(Ps, (Da - DPs @ Dyadic.of(y)).to_float())
    q = max(float(af @ y), 0.0) if np.all(np.isfinite(y)) else 0.0
    col = Dyadic(Da.m.reshape(-1, 1), Da.e)

    def schur(t: float) -> bool:
        return bool(dyadic_psd(Dyadic.block([[Dyadic.of(np.array([[t]])), col.T], [col, DP]])).holds)

    for step in _FINE_STEPS[:4]:
        t = float_up(Fraction(q) * (1 + Fraction(step)))
        if t > 0 and schur(t):
            return t
    # The float candidate is off (ill-conditioned P): the exact value, rounded up, then the same test.
    t = float_up(_exact_inverse_form(DP, Da))
    if schur(t):
        return t
    raise ProofFailed(f"a^T P^-1 a <= {q:.17g} (+ margin) not proven")


# -- exact matrices with long entries: round once, bound the rounding exactly
#
# A Dyadic of many-thousand-bit entries (``A_K^100``, ``P_K``) makes the exact
# ``LDL^T`` slow (the Fractions of the elimination grow further).  Writing it
# as ``M = F + Delta`` with ``F`` the nearest floats and ``Delta`` exact,
# ``|Delta|_2 <= |Delta|_F <= r`` with ``r = sqrt_up(sum Delta_ij^2)`` gives
# ``F - r I <= M <= F + r I``: float-sized exact checks with an exact margin.

__all__ += ["rounding_radius", "dyadic_psd_rounded", "lambda_max_upper_dyadic", "lambda_min_lower_dyadic"]


def rounding_radius(M: Any) -> tuple[np.ndarray, float]:
    """``(F, r)``: ``F`` the nearest floats to ``M`` (exactly symmetric if ``M`` is), ``r >= |M - F|_2``.

    An entry beyond the float range makes ``F`` hold ``±inf`` and ``r = inf``.
    """
    D = Dyadic.of(M)
    F = D.to_float()
    if not np.all(np.isfinite(F)):
        return F, math.inf
    Delta = D - Dyadic.of(F)
    s = sum(int(v) * int(v) for v in Delta.m.reshape(-1))
    r2 = Fraction(s) * (Fraction(2) ** (2 * Delta.e))
    return F, sqrt_up(r2)


def _shift_diag(D: Dyadic, t: float) -> Dyadic:
    """``D + t I`` exactly."""
    return D + Dyadic.eye(D.shape[0]) * Dyadic.of(t)


def dyadic_psd_rounded(M: Any, strict: bool = False) -> bool:
    """``M >= 0`` (``> 0``) proven: first ``F - r I >= 0`` (float-sized, exact), else the full exact test."""
    D = Dyadic.of(M)
    if D.shape[0] == 0:
        return True
    if D.max_bits() > 160:
        F, r = rounding_radius(D)
        if math.isfinite(r):
            if dyadic_psd(_shift_diag(Dyadic.of(F), -r), strict=strict).holds:
                return True
    return bool(dyadic_psd(D, strict=strict).holds)


def lambda_max_upper_dyadic(M: Any) -> float:
    """A float ``u >= lambda_max(M)`` for an exactly symmetric exact matrix ``M`` (any entry length).

    ``u = lambda_max_upper(F) + r`` (rounded up), ``F, r`` from :func:`rounding_radius`;
    ``ValueError`` for an entry beyond the float range.
    """
    F, r = rounding_radius(M)
    return float_up(Fraction(lambda_max_upper(F)) + Fraction(r))


def lambda_min_lower_dyadic(M: Any) -> float:
    """A float ``l <= lambda_min(M)`` (``lambda_min_lower(F) - r``, rounded down)."""
    F, r = rounding_radius(M)
    return float_down(Fraction(lambda_min_lower(F)) - Fraction(r))
