"""certificates.verified: every proven bound against an independent high-precision computation.

References: Python ``fractions.Fraction`` (exact) for the dyadic matrix
arithmetic, ``mpmath`` at 50 digits for eigenvalues, inverse forms and
ellipsoid levels (computed from the exact binary values of the inputs).
"""

from __future__ import annotations

from fractions import Fraction

import mpmath as mp
import numpy as np
import pytest

from certificates.exact import exact_psd
from certificates.verified import (
    Dyadic,
    ProofFailed,
    dyadic_psd,
    dyadic_psd_rounded,
    generalized_max_upper,
    inverse_form_upper,
    lambda_max_upper_dyadic,
    lambda_min_lower_dyadic,
    level_in_box,
    level_in_ellipsoid,
    rounding_radius,
)

from tests.conftest import mp_matrix as _mp  # noqa: E402

mp.mp.dps = 50


def _mp_eigs(M) -> list:
    E, _ = mp.eigsy(_mp(M))
    return sorted(E[i] for i in range(E.rows))


def _spd(rng, d, cond=10.0) -> np.ndarray:
    Qm, _ = np.linalg.qr(rng.standard_normal((d, d)))
    P = Qm @ np.diag(np.geomspace(1.0, cond, d)) @ Qm.T
    return 0.5 * (P + P.T)


def _frac(M) -> np.ndarray:
    M = np.asarray(M, float)
    out = np.empty(M.shape, dtype=object)
    for idx in np.ndindex(M.shape):
        out[idx] = Fraction(float(M[idx]))
    return out


def _frac_matmul(A, B) -> np.ndarray:
    n, k = A.shape
    p = B.shape[1]
    out = np.empty((n, p), dtype=object)
    for i in range(n):
        for j in range(p):
            out[i, j] = sum((A[i, t] * B[t, j] for t in range(k)), Fraction(0))
    return out


# ---------------------------------------------------------------------------- Dyadic


def test_dyadic_arithmetic_equals_fraction_arithmetic():
    rng = np.random.default_rng(0)
    A = rng.standard_normal((3, 3)) * np.array([1e-8, 1.0, 1e5])
    B = rng.standard_normal((3, 2))
    Aq, Bq = _frac(A), _frac(B)
    Ad, Bd = Dyadic.of(A), Dyadic.of(B)
    assert np.array_equal((Ad @ Bd).to_fractions(), _frac_matmul(Aq, Bq))
    assert np.array_equal((Ad + Ad.T).to_fractions(), Aq + Aq.T)
    assert np.array_equal((Ad - 0.5).to_fractions(), Aq - Fraction(1, 2))
    assert np.array_equal(Ad.sym().to_fractions(), (Aq + Aq.T) / 2)
    P5 = Aq
    for _ in range(4):
        P5 = _frac_matmul(P5, Aq)
    assert np.array_equal(Ad.power(5).to_fractions(), P5)
    assert np.array_equal(Dyadic.hstack([Ad, Bd]).to_fractions(), np.hstack([Aq, Bq]))
    assert np.array_equal(Dyadic.block([[Ad, Bd], [Bd.T, Dyadic.zeros((2, 2))]]).to_fractions()[3:, :3], Bq.T)
    # read-out: correctly rounded and outward
    F = Ad.power(7).to_float()
    lo, hi = Ad.power(7).float_bounds()
    for idx, q in zip(np.ndindex(F.shape), Ad.power(7).to_fractions().reshape(-1)):
        assert F[idx] == float(q)
        assert Fraction(lo[idx]) <= q <= Fraction(hi[idx])


def test_dyadic_rejects_non_dyadic_and_non_finite():
    with pytest.raises(ValueError):
        Dyadic.of(np.array([Fraction(1, 3)], dtype=object))
    with pytest.raises(ValueError):
        Dyadic.of(np.array([np.inf]))
    assert np.array_equal(Dyadic.of(np.array([Fraction(3, 8)], dtype=object)).to_fractions(), [Fraction(3, 8)])


def test_dyadic_psd_rounded_agrees_with_the_exact_test():
    rng = np.random.default_rng(1)
    A = Dyadic.of(0.3 * rng.standard_normal((3, 3)))
    Ak = A.power(40)  # long entries
    G = (Ak.T @ Ak).sym()  # PSD, possibly nearly singular
    for M in (G + Dyadic.eye(3) * 1e-30, G, G - Dyadic.eye(3) * 1e-300, -G):
        assert dyadic_psd_rounded(M) == exact_psd(M.to_fractions()).holds
    # a rank-one PSD matrix minus a tiny multiple of I: the rounding test cannot decide, the exact one does
    v = Dyadic.of(rng.standard_normal((3, 1))) @ Dyadic.of(np.array([[1.0 + 2.0**-52]]))
    R1 = v @ v.T
    tiny = Dyadic.eye(3) * Dyadic.of(2.0**-600)
    assert dyadic_psd_rounded(R1) and not dyadic_psd_rounded(R1 - tiny)
    assert dyadic_psd(R1 + tiny, strict=True).holds and not dyadic_psd(R1, strict=True).holds


def test_rounding_radius_bounds_the_rounding():
    rng = np.random.default_rng(2)
    M = Dyadic.of(0.9 * rng.standard_normal((4, 4))).power(30)
    F, r = rounding_radius(M)
    D = M.to_fractions() - _frac(F)
    frob2 = sum((v * v for v in D.reshape(-1)), Fraction(0))
    assert Fraction(r) ** 2 >= frob2
    assert r <= 1e-15 * np.abs(F).max() * 4


# ---------------------------------------------------------------------------- eigenvalue bounds


@pytest.mark.parametrize("d,seed,cond", [(2, 0, 10.0), (3, 1, 1e6), (4, 2, 1e10)])
def test_eigenvalue_bounds_of_exact_matrices_against_mpmath(d, seed, cond):
    rng = np.random.default_rng(seed)
    A = Dyadic.of(rng.standard_normal((d, d)) / (1.2 * np.sqrt(d)))
    M = (A.power(25).T @ Dyadic.of(_spd(rng, d, cond)) @ A.power(25)).sym() + Dyadic.of(_spd(rng, d, cond))
    eig = _mp_eigs(M)
    up, lo = lambda_max_upper_dyadic(M), lambda_min_lower_dyadic(M)
    assert mp.mpf(up) >= eig[-1] and mp.mpf(lo) <= eig[0]
    assert (mp.mpf(up) - eig[-1]) / eig[-1] < 1e-13
    assert abs(mp.mpf(lo) - eig[0]) <= 1e-13 * eig[-1]


@pytest.mark.parametrize("d,seed,cond", [(2, 3, 1.0), (3, 4, 1e4), (4, 5, 1e9)])
def test_generalized_max_upper_against_mpmath(d, seed, cond):
    rng = np.random.default_rng(seed)
    Pa, Pb = _spd(rng, d, 50.0), _spd(rng, d, cond)
    u = generalized_max_upper(Pa, Pb)
    E, _ = mp.eig(mp.inverse(_mp(Pb)) * _mp(Pa))
    lam = max(mp.re(E[i]) for i in range(d))
    assert mp.mpf(u) >= lam and (mp.mpf(u) - lam) / lam < 1e-12
    with pytest.raises(ValueError):
        generalized_max_upper(Pa, -Pb)


@pytest.mark.parametrize("d,seed,cond", [(2, 6, 1.0), (3, 7, 1e5), (4, 8, 1e11)])
def test_inverse_form_upper_against_mpmath(d, seed, cond):
    rng = np.random.default_rng(seed)
    P = _spd(rng, d, cond)
    for a in (rng.standard_normal(d), np.eye(d)[0], rng.standard_normal(d) * 1e-7):
        t = inverse_form_upper(P, a)
        ref = (_mp(a.reshape(1, -1)) * mp.inverse(_mp(P)) * _mp(a.reshape(-1, 1)))[0, 0]
        assert mp.mpf(t) >= ref and (mp.mpf(t) - ref) / ref < 1e-11
    assert inverse_form_upper(P, np.zeros(d)) == 0.0
    with pytest.raises(ValueError):
        inverse_form_upper(-P, np.ones(d))


# ---------------------------------------------------------------------------- ellipsoid levels


@pytest.mark.parametrize("d,seed,cond", [(2, 9, 3.0), (3, 10, 1e3), (4, 11, 1e8)])
def test_levels_in_box_and_ellipsoid_against_mpmath(d, seed, cond):
    """c with {x^T P x <= c} in X: c <= min_j min(lo_j^2, hi_j^2) / (P^-1)_jj (mpmath), and close.

    Close: within 1e-12 for a well-conditioned P; for cond(P) = 1e8 the float
    candidate of level_in_slab is off by ~cond * 1e-16 and its coarse steps
    (1e-12, 1e-10, ...) give up to 1e-10 (within 1e-8 here).
    """
    rng = np.random.default_rng(seed)
    P = _spd(rng, d, cond)
    lo, hi = -rng.uniform(0.2, 2.0, d), rng.uniform(0.2, 2.0, d)
    c = level_in_box(P, lo, hi)
    Pi = mp.inverse(_mp(P))
    ref = min(min(mp.mpf(lo[j]) ** 2, mp.mpf(hi[j]) ** 2) / Pi[j, j] for j in range(d))
    tol = 1e-12 if cond < 1e4 else 1e-8
    assert mp.mpf(c) <= ref and (ref - mp.mpf(c)) / ref < tol
    S, alpha = _spd(rng, d, 20.0), 0.37
    c2 = level_in_ellipsoid(P, S, alpha)
    E, _ = mp.eig(Pi * _mp(S))
    ref2 = mp.mpf(alpha) / max(mp.re(E[i]) for i in range(d))
    assert mp.mpf(c2) <= ref2 and (ref2 - mp.mpf(c2)) / ref2 < tol


def test_proof_failed_is_an_arithmetic_error():
    assert issubclass(ProofFailed, ArithmeticError)
