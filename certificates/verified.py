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
    """The largest proven float ``c`` (near ``b^2 / (a^T P^-1 a)``) with ``{x^T P x <= c} ⊂ {|a^T x| <= b}``.

    ``P`` must be positive definite (checked exactly); ``max_{x^T P x <= c} a^T x =
    sqrt(c a^T P^{-1} a)``, and ``c a^T P^{-1} a <= b^2`` iff ``[[b^2/c, a^T], [a,
    P]] >= 0`` (Schur complement of the ``P`` block): an exact test with no
    inverse.  ``a = 0`` gives ``inf``; ``b <= 0`` gives 0.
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
    Pf = to_float(Pr)
    af = to_float(ar)
    q = float(af @ np.linalg.solve(Pf, af))
    c0 = float(bq * bq) / q
    for step in _STEPS:
        c = float_down(Fraction(c0) * (1 - Fraction(step)))
        if c > 0 and _schur_holds(Pr, ar, bq * bq / Fraction(c)):
            return c
    raise ProofFailed(f"ellipsoid level {c0:.17g} inside the slab not proven")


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
    moved down until ``alpha P - c S >= 0`` is proven exactly.  ``alpha =
    inf`` gives ``inf``; ``alpha <= 0`` gives 0.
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
        return math.inf
    aq = Fraction(float(alpha))
    c0 = float(alpha) / lam
    for step in _STEPS:
        c = float_down(Fraction(c0) * (1 - Fraction(step)))
        if c > 0 and exact_psd(Pr * aq - Sr * Fraction(c)).holds:
            return c
    raise ProofFailed(f"ellipsoid level {c0:.17g} inside the terminal set not proven")
