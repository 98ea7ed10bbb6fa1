"""Every sound side of the nonlinear-prior certificate against independent computations (issue #10).

Independent means: not the interval code under test.  The references are
mpmath at 50 digits (hand-written models, ``mpmath.diff`` Jacobians, SVDs and
eigenvalues of the float matrices taken at their exact binary values),
dense sampling (complex-step Jacobians in numpy) that a sound upper bound
must dominate, and difference quotients.  The priors are the two shipped
nonlinear examples and three the code has not seen (a Duffing oscillator, a
3-state system, a state-dependent g with two inputs); plus the atan2 prior
that is discontinuous on its branch cut and a prior whose origin is off the
equilibrium by 1e-10, neither of which may be proven.
"""

from __future__ import annotations

import itertools
import math
from fractions import Fraction
from pathlib import Path

import mpmath
import numpy as np
import pytest
import sympy as sp

from certificates.matrix_bounds import (
    ellipsoid_halfwidths_upper,
    exact_triangular_inverse,
    frobenius_upper,
    interval_matmul,
    interval_norm_upper,
    spectral_norm_upper,
    verify_norm_candidate,
)
from certificates.nonlinear import lipschitz_constants
from certificates.nonlinear_constants import _propagate_boxes
from certificates.nonlinear_design import EllipsoidTube, lipschitz_tube, nonlinear_terminal
from tests.conftest import mp_matrix

mp = mpmath.mp
mp.dps = 50
EXAMPLES = Path(__file__).resolve().parents[2] / "deepmpc_verify" / "examples"
B = float  # constants of the models are the doubles the config denotes


def mpf(v) -> mpmath.mpf:
    return mpmath.mpf(float(v))  # exact: a double is a binary fraction


def mp_norm2(M) -> mpmath.mpf:
    M = M if isinstance(M, mpmath.matrix) else mp_matrix(M)
    return max(mpmath.svd_r(M, compute_uv=False))


def mp_lambda_max(M) -> mpmath.mpf:
    return max(mpmath.eigsy(mp_matrix(M), eigvals_only=True))


def mp_lambda_min(M) -> mpmath.mpf:
    return min(mpmath.eigsy(mp_matrix(M), eigvals_only=True))


# --------------------------------------------------------------------------- models (hand-written)

# Each model: f(x, M) and g(x, M) for M = numpy (also complex, for complex-step derivatives) or mpmath.


def _pendulum_f(x, M):
    dt = B(0.05)
    return [x[0] + dt * x[1], x[1] + dt * (B(9.81) * M.sin(x[0]) - B(0.5) * x[1])]


def _pendulum_g(x, M):
    return [[0 * x[0]], [0 * x[0] + B(0.05)]]


def _wingrock_f(x, M):
    return [x[0] + B(0.05) * x[1], x[1] + 0 * x[0]]


def _wingrock_g(x, M):
    return [[0 * x[0]], [B(0.05) * (1 - B(0.8) * x[0] ** 2)]]


def _duffing_f(x, M):
    return [x[0] + B(0.05) * x[1], x[1] + B(0.05) * (-x[0] - B(0.3) * x[1] - x[0] ** 3)]


def _duffing_g(x, M):
    return [[0 * x[0]], [0 * x[0] + B(0.05)]]


def _three_f(x, M):
    return [x[0] + B(0.1) * x[1], x[1] + B(0.1) * x[2],
            x[2] + B(0.1) * (-M.sin(x[0]) - x[1] + B(0.5) * M.tanh(x[2]) * x[0])]


def _three_g(x, M):
    return [[0 * x[0]], [0 * x[0]], [B(0.1) * (1 + B(0.2) * M.cos(x[0]))]]


def _two_f(x, M):
    return [x[0] + B(0.1) * x[1], x[1] - B(0.1) * M.sin(x[0])]


def _two_g(x, M):
    return [[B(0.1) * (1 + B(0.3) * M.sin(x[1])), B(0.02) * x[0]], [B(0.05) * x[1] ** 2, B(0.1) * M.cos(x[0])]]


NEW_PRIORS = {
    "duffing": dict(states=["p", "v"], f=["p + 0.05*v", "v + 0.05*(-p - 0.3*v - p**3)"], g=[["0"], ["0.05"]],
                    lo=[-1.5, -2.0], hi=[1.5, 2.0], fn=_duffing_f, gn=_duffing_g, Q=[10.0, 1.0], R=[0.5], u=[3.0]),
    "three_states": dict(states=["a", "b", "c"], f=["a + 0.1*b", "b + 0.1*c", "c + 0.1*(-sin(a) - b + 0.5*tanh(c)*a)"],
                         g=[["0"], ["0"], ["0.1*(1 + 0.2*cos(a))"]], lo=[-1.0] * 3, hi=[1.0] * 3,
                         fn=_three_f, gn=_three_g, Q=[1.0, 1.0, 1.0], R=[1.0], u=[2.0]),
    "two_inputs": dict(states=["x", "y"], f=["x + 0.1*y", "y - 0.1*sin(x)"],
                       g=[["0.1*(1 + 0.3*sin(y))", "0.02*x"], ["0.05*y**2", "0.1*cos(x)"]],
                       lo=[-1.0, -1.5], hi=[1.0, 1.5], fn=_two_f, gn=_two_g, Q=[1.0, 1.0], R=[1.0, 1.0], u=[1.0, 1.0]),
}
SHIPPED = {"pendulum": (_pendulum_f, _pendulum_g), "wing-rock-nonlinear-g": (_wingrock_f, _wingrock_g)}


def make_prior(states, f, g):
    from controller.system import NonlinearPrior
    from deepmpc_verify.expressions import StateFunction, parse

    def sf(text):
        return StateFunction(parse(text, states), tuple(states), text)

    return NonlinearPrior([sf(t) for t in f], [[sf(t) for t in row] for row in g], states)


def _np(fn, X):
    """Vectorised numpy evaluation of a model function at points ``(n, d)`` (real or complex)."""
    out = fn([X[:, k] for k in range(X.shape[1])], np)
    return out


def np_jac(fn, X):
    """Complex-step Jacobian ``(n, d_out, d)`` of a model function (analytic models: accurate to an ulp)."""
    n, d = X.shape
    h = 1e-30
    cols = []
    for k in range(d):
        Z = X.astype(complex)
        Z[:, k] += 1j * h
        v = _np(fn, Z)
        flat = [np.broadcast_to(e, (n,)) for e in (v if not isinstance(v[0], list) else [e for row in v for e in row])]
        cols.append(np.stack([np.imag(e) / h for e in flat], axis=1))
    return np.stack(cols, axis=2)


def mp_eval(fn, x):
    return fn([mpf(v) for v in x], mpmath)


def mp_jac(fn, x, d_out_shape=None):
    """``mpmath.diff`` Jacobian at a float point, as an mpmath matrix (rows: flattened outputs)."""
    x = [mpf(v) for v in x]
    d = len(x)

    def flat(vals):
        return vals if not isinstance(vals[0], list) else [e for row in vals for e in row]

    n_out = len(flat(fn(x, mpmath)))
    J = mpmath.matrix(n_out, d)
    for k in range(d):
        for i in range(n_out):
            def comp(t, i=i, k=k):
                y = list(x)
                y[k] = y[k] + t
                return flat(fn(y, mpmath))[i]
            J[i, k] = mpmath.diff(comp, 0)
    return J


def samples(lo, hi, n, rng):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    d = lo.size
    k = max(2, int(round(n ** (1 / d))))
    grid = np.stack(np.meshgrid(*[np.linspace(a, b, k) for a, b in zip(lo, hi)], indexing="ij"), -1).reshape(-1, d)
    return np.vstack([grid, lo + (hi - lo) * rng.random((n, d)), [0.5 * (lo + hi)]])


# --------------------------------------------------------------------------- matrix bounds


def _adversarial_matrices(rng):
    mats = [rng.standard_normal(s) for s in [(2, 2), (3, 3), (4, 2), (2, 5), (6, 6), (3, 7)] for _ in range(4)]
    for k in (1, 4, 1000):  # nearly repeated largest singular values
        U, _ = np.linalg.qr(rng.standard_normal((3, 3)))
        V, _ = np.linalg.qr(rng.standard_normal((3, 3)))
        mats.append(U @ np.diag([1.0, 1.0 - k * 2.0**-52, 0.5]) @ V.T)
    mats += [np.eye(3), np.ones((2, 2)), np.array([[3.0, 4.0]]), np.array([[0.0, 2.0], [0.0, 0.0]]),
             np.outer(rng.standard_normal(4), rng.standard_normal(3)),  # rank one
             np.array([[1.0 / (i + j + 1) for j in range(6)] for i in range(6)]),  # Hilbert
             np.array([[1.0, 1e-8], [0.0, 1e-8]]), np.array([[1e-3, 1.0], [1e-300, 1e-3]])]
    for scale in (1e-150, 1e150, 1e-160, 2.0**-1000):
        mats.append(scale * rng.standard_normal((3, 3)))
    return mats


def test_verified_norm_rejects_candidates_just_below_the_true_norm():
    """A candidate below |M|_2 (mpmath, 50 digits) is never proven; one 1e-12 above usually is."""
    rng = np.random.default_rng(11)
    accepted_above = 0
    mats = _adversarial_matrices(rng)
    for M in mats:
        true = mp_norm2(M)
        t0 = float(true)
        below = [t0 if mpf(t0) < true else math.nextafter(t0, 0.0)]
        for _ in range(3):
            below.append(math.nextafter(below[-1], 0.0))
        below += [float(true * (1 - mpmath.mpf(r))) for r in ("1e-15", "1e-13", "1e-10", "1e-6")]
        for t in below:
            assert mpf(t) < true
            assert not bool(verify_norm_candidate(M, t)), (M, t, true)
        s = float(spectral_norm_upper(M))
        assert mpf(s) >= true, (M, s, true)
        if 1e-140 < t0 < 1e140:
            assert s <= t0 * (1 + 1e-12)
            accepted_above += bool(verify_norm_candidate(M, float(true * (1 + mpmath.mpf("1e-12")))))
    assert accepted_above >= 0.9 * sum(1e-140 < float(mp_norm2(M)) < 1e140 for M in mats)
    # stacks: the same answers, vectorised
    stack = rng.standard_normal((500, 3, 3))
    s = spectral_norm_upper(stack)
    t_bad = np.nextafter(np.linalg.norm(stack, 2, axis=(1, 2)) * (1 - 1e-14), 0)
    assert not np.any(verify_norm_candidate(stack, t_bad))
    for i in range(0, 500, 50):
        assert mpf(s[i]) >= mp_norm2(stack[i])


def test_frobenius_and_vector_bounds_dominate_mpmath():
    rng = np.random.default_rng(12)
    for M in _adversarial_matrices(rng):
        fro = mpmath.sqrt(sum(mpf(v) ** 2 for v in np.ravel(M)))
        assert mpf(frobenius_upper(M)) >= fro
    assert frobenius_upper(np.array([[np.inf, 0.0]])) == np.inf
    assert frobenius_upper(np.array([[np.nan, 0.0]])) == np.inf


def test_interval_norm_and_products_enclose_exact_values():
    rng = np.random.default_rng(13)
    mid = rng.standard_normal((40, 3, 2))
    rad = rng.uniform(0, 0.2, mid.shape)
    lo, hi = mid - rad, mid + rad
    nb = interval_norm_upper(lo, hi)
    for c in range(0, 40, 4):
        for _ in range(5):
            V = np.where(rng.random((3, 2)) < 0.5, lo[c], hi[c])  # a vertex
            assert mpf(nb[c]) >= mp_norm2(V)
    # products: exact rational products of members lie in the enclosure
    A_lo, A_hi = lo[:, :, :], hi[:, :, :]
    Bm = rng.standard_normal((2, 4)) / 3
    P_lo, P_hi = interval_matmul(A_lo, A_hi, Bm, Bm)
    for c in range(0, 40, 8):
        Am = lo[c] + rng.random((3, 2)) * (hi[c] - lo[c])
        exact = [[sum(Fraction(Am[i, k]) * Fraction(Bm[k, j]) for k in range(2)) for j in range(4)] for i in range(3)]
        for i, j in itertools.product(range(3), range(4)):
            assert Fraction(P_lo[c, i, j]) <= exact[i][j] <= Fraction(P_hi[c, i, j])


def test_exact_inverse_and_ellipsoid_box():
    rng = np.random.default_rng(14)
    G = rng.standard_normal((3, 3))
    P = G @ G.T + 0.1 * np.eye(3)
    P = 0.5 * (P + P.T)
    S = np.linalg.cholesky(P).T
    Si = exact_triangular_inverse(S)
    Sq = np.array([[Fraction(v) for v in row] for row in S], dtype=object)
    assert np.all(Sq.dot(Si) == np.eye(3, dtype=int))
    for level in (1.0, 0.37, 12.5):
        h = ellipsoid_halfwidths_upper(P, level)
        Pinv = mp_matrix(P) ** -1
        for i in range(3):
            true = mpmath.sqrt(mpf(level) * Pinv[i, i])
            assert true <= mpf(h[i]) <= true * (1 + mpmath.mpf("1e-9"))


# --------------------------------------------------------------------------- Lipschitz constants


def _prior_cases():
    from deepmpc_verify.config import Design, load_config

    cases = {}
    for name, (fn, gn) in SHIPPED.items():
        dz = Design(load_config(EXAMPLES / f"{name}.yaml"))
        cases[name] = (dz.prior.model, np.asarray(dz.x_min, float), np.asarray(dz.x_max, float), fn, gn)
    for name, c in NEW_PRIORS.items():
        cases[name] = (make_prior(c["states"], c["f"], c["g"]), np.asarray(c["lo"]), np.asarray(c["hi"]), c["fn"], c["gn"])
    return cases


CASES = _prior_cases()


def _dg_bilinear(T, n_dirs=48):
    """Lower bound of sup_{|v|=1} |dg(x)[v]|_2 for T (n, d, m, d): v on a grid of directions (d <= 3)."""
    n, d, m, _ = T.shape
    if d == 2:
        th = np.linspace(0, np.pi, n_dirs, endpoint=False)
        V = np.column_stack([np.cos(th), np.sin(th)])
    else:
        V = np.random.default_rng(0).standard_normal((n_dirs * 4, d))
        V = np.vstack([np.eye(d), V / np.linalg.norm(V, axis=1, keepdims=True)])
    best = np.zeros(n)
    for v in V:
        best = np.maximum(best, np.linalg.norm(np.einsum("nijk,k->nij", T, v), 2, axis=(1, 2)))
    return best


@pytest.mark.parametrize("name", list(CASES))
def test_lipschitz_sound_sides_dominate_mpmath_sampling_and_difference_quotients(name):
    prior, lo, hi, fn, gn = CASES[name]
    f, g, syms = prior.sympy()
    c, _ = lipschitz_constants(f, g, syms, lo, hi)
    d, m = prior.d, prior.m
    rng = np.random.default_rng(21)
    X = samples(lo, hi, 3000 if d == 2 else 6000, rng)
    Lf, Lg, dg = c["L_f"]["sound"], c["L_g"]["sound"], c["delta_g"]["sound"]
    assert Lf is not None and Lg is not None and dg is not None
    # L_f: dense complex-step sampling, then mpmath at the worst points, then mpmath difference quotients.
    Jf = np_jac(fn, X)
    nf = np.linalg.norm(Jf, 2, axis=(1, 2))
    assert Lf >= nf.max() * (1 - 1e-13)
    for i in np.argsort(-nf)[:5]:
        assert mpf(Lf) >= mp_norm2(mp_jac(fn, X[i]))
    P = X[rng.integers(0, len(X), 300)]
    for k in range(300):
        x = P[k]
        y = np.clip(x + 10.0 ** rng.uniform(-6, 0) * rng.standard_normal(d), lo, hi)
        if np.all(x == y):
            continue
        fx, fy = mp_eval(fn, x), mp_eval(fn, y)
        num = mpmath.sqrt(sum((a - b) ** 2 for a, b in zip(fx, fy)))
        den = mpmath.sqrt(sum((mpf(a) - mpf(b)) ** 2 for a, b in zip(x, y)))
        assert num <= mpf(Lf) * den
    assert c["L_f"]["empirical"] <= Lf
    if name in SHIPPED:
        assert Lf <= c["L_f"]["empirical"] * 1.005  # the tightness the design promises
    else:
        assert Lf <= nf.max() * 1.01
    # L_g: sup |dg(x)[v]|_2 over sampled x and directions v; mpmath difference quotients |g(x) - g(y)|_2 / |x - y|.
    Tg = np_jac(gn, X).reshape(len(X), d, m, d)
    lg = _dg_bilinear(Tg)
    assert Lg >= lg.max() * (1 - 1e-13)
    for k in range(200):
        x = P[k]
        y = np.clip(x + 10.0 ** rng.uniform(-6, 0) * rng.standard_normal(d), lo, hi)
        if np.all(x == y):
            continue
        gx, gy = mp_eval(gn, x), mp_eval(gn, y)
        D = mpmath.matrix([[gx[i][j] - gy[i][j] for j in range(m)] for i in range(d)])
        den = mpmath.sqrt(sum((mpf(a) - mpf(b)) ** 2 for a, b in zip(x, y)))
        assert mp_norm2(D) <= mpf(Lg) * den
    if name not in ("pendulum", "duffing"):
        assert Lg <= max(lg.max(), 1e-300) * 1.01 and c["L_g"]["empirical"] <= Lg
    else:
        assert Lg == 0.0
    # delta_g: dense sampling, mpmath at the worst points.
    G = np.array([[np.broadcast_to(e, (len(X),)) for e in row] for row in _np(gn, X)]).transpose(2, 0, 1)
    ng = np.linalg.norm(G, 2, axis=(1, 2))
    assert dg >= ng.max() * (1 - 1e-13)
    for i in np.argsort(-ng)[:5]:
        gx = mp_eval(gn, X[i])
        assert mpf(dg) >= mp_norm2(mpmath.matrix(gx))
    assert dg <= ng.max() * 1.01


def test_atan2_prior_has_no_finite_sound_lipschitz_bound():
    """f_2 = x_2 + 0.01 (atan2(x_2, -1 - x_1^2) - pi): continuous-looking Jacobian, a jump of 0.02 pi across x_2 = 0."""
    states = ["x1", "x2"]
    f = ["x1 + 0.05*x2", "x2 + 0.01*(atan2(x2, -1 - x1**2) - pi)"]
    prior = make_prior(states, f, [["0"], ["0.05"]])
    fs, gs, syms = prior.sympy()
    c, _ = lipschitz_constants(fs, gs, syms, [-1.0, -1.0], [1.0, 1.0])
    assert c["L_f"]["sound"] is None
    assert "continuous" in c["L_f"]["method"]
    assert c["L_f"]["gap"] is None
    assert c["L_g"]["sound"] == 0.0 and c["delta_g"]["sound"] is not None  # g is fine
    # the jump: a difference quotient across the cut, in mpmath, dwarfs any smooth bound
    def f2(x1, x2):
        return x2 + mpf(0.01) * (mpmath.atan2(x2, -1 - x1**2) - mpmath.pi)
    h = mpmath.mpf("1e-9")
    q = abs(f2(mpf(0.3), h) - f2(mpf(0.3), -h)) / (2 * h)
    assert q > 1e7
    # nothing downstream is proven for it either
    term = nonlinear_terminal(prior, np.eye(2), np.eye(1), np.array([1.0]))
    assert not term.exact and not term.alpha_exact
    assert "continuous" in term.details["not_proven"]
    Z = lipschitz_tube(prior, term.Q_f, term.K, [-1.0, -1.0], [1.0, 1.0], np.array([1.0]), np.array([0.1]))
    assert not Z.lam < 1 and Z.r == math.inf


def test_domain_edge_gives_no_finite_bound():
    """sqrt at the edge of its domain: the slope is unbounded; the sound side must not be finite."""
    x, y = sp.symbols("x y", real=True)
    c, _ = lipschitz_constants([x + sp.sqrt(x + 1), y], [[0], [sp.Rational(1, 10)]], [x, y], [-1.0, -1.0], [1.0, 1.0])
    assert c["L_f"]["sound"] is None or c["L_f"]["sound"] == math.inf


# --------------------------------------------------------------------------- terminal ingredients


def _terminal_checks(prior, fn, gn, term, Q, R, u_prime, rng, n_dirs=24):
    """The decrease and the input constraint on X_f, the proof's norms and rho, all in mpmath."""
    d, m = prior.d, prior.m
    P, K, alpha = term.Q_f, term.K, term.alpha
    proof = term.details["nonlinear_decrease"]
    Pm, Km, Qm, Rm = mp_matrix(P), mp_matrix(K), mp_matrix(Q), mp_matrix(R)
    A, Bm = prior.linearize()
    AK = mp_matrix(A) + mp_matrix(Bm) * Km
    # proven norms dominate the mpmath values, and the final inequality holds
    assert mpf(proof["norm_PAK"]) >= mp_norm2(Pm * AK)
    assert mpf(proof["norm_P"]) >= mp_lambda_max(P)
    rho = mpf(proof["rho"])
    assert -mpf(proof["eps"]) + 2 * mpf(proof["norm_PAK"]) * rho + mpf(proof["norm_P"]) * rho**2 <= 0
    # the proof's box contains X_f: max_{X_f} |x_i| = sqrt(alpha (P^-1)_ii)
    h = np.asarray(proof["box_halfwidths"], float)
    Pinv = Pm**-1
    for i in range(d):
        assert mpmath.sqrt(mpf(alpha) * Pinv[i, i]) <= mpf(h[i])

    def Fn(y, M):
        gy, fy = gn(y, M), fn(y, M)
        uy = [sum(float(K[j, k]) * y[k] for k in range(d)) for j in range(m)]
        return [fy[i] + sum(gy[i][j] * uy[j] for j in range(m)) for i in range(d)]

    # rho >= sup over the box of |J_F - A_K|_2: dense complex-step sampling, mpmath at the worst points
    Xb = samples(-h, h, 2500, rng)
    AKf = np.array(A + Bm @ K, dtype=float)
    dev = np.linalg.norm(np_jac(Fn, Xb) - AKf, 2, axis=(1, 2))
    assert float(rho) >= dev.max() * (1 - 1e-12)
    assert float(rho) <= dev.max() * 1.1  # and the bound is not loose (so that the dominance test has teeth)
    for i in np.argsort(-dev)[:3]:
        assert mp_norm2(mp_jac(Fn, Xb[i]) - AK) <= rho
    # points of X_f: boundary and inside
    L = mpmath.cholesky(Pm)
    Lt_inv = L.T ** -1
    if d == 2:
        Z = [np.array([math.cos(t), math.sin(t)]) for t in np.linspace(0, 2 * math.pi, n_dirs, endpoint=False)]
    else:
        Z = [z / np.linalg.norm(z) for z in rng.standard_normal((n_dirs * 2, d))]
    pts = []
    for z in Z:
        x = Lt_inv * mpmath.matrix([mpf(v) for v in z]) * mpmath.sqrt(mpf(alpha))
        for s in ("1", "0.5", "0.01"):
            pts.append(x * mpmath.mpf(s))
    for x in pts:
        xs = [x[i] for i in range(d)]
        u = Km * x
        assert all(abs(u[j]) <= mpf(u_prime[j]) for j in range(m))
        gx = gn(xs, mpmath)
        fx = fn(xs, mpmath)
        F = mpmath.matrix([fx[i] + sum(gx[i][j] * u[j] for j in range(m)) for i in range(d)])
        dec = (F.T * Pm * F)[0] - (x.T * Pm * x)[0] + (x.T * Qm * x)[0] + (u.T * Rm * u)[0]
        assert dec <= 0, (x, dec)


@pytest.mark.parametrize("name", list(NEW_PRIORS))
def test_terminal_proof_holds_in_mpmath_on_unseen_priors(name):
    c = NEW_PRIORS[name]
    prior = CASES[name][0]
    Q, R, u = np.diag(c["Q"]), np.diag(c["R"]), np.asarray(c["u"])
    term = nonlinear_terminal(prior, Q, R, u)
    assert term.exact and term.alpha_exact, term.details
    assert term.alpha > 0
    _terminal_checks(prior, c["fn"], c["gn"], term, Q, R, u, np.random.default_rng(31))


def test_off_equilibrium_prior_is_not_proven():
    """f_1 = x1 + 0.05 x2 + 1e-10: the decrease fails at x = 0, so nothing may be proven."""
    prior = make_prior(["x1", "x2"], ["x1 + 0.05*x2 + 1e-10", "x2 - 0.05*sin(x1)"], [["0"], ["0.05"]])
    term = nonlinear_terminal(prior, np.eye(2), np.eye(1), np.array([1.0]))
    assert term.exact is False and term.alpha_exact is False
    assert term.details["equilibrium_exact"] is False
    assert "equilibrium" in term.details["not_proven"]
    # and rightly: at x = 0 the decrease is c_f(f(0)) > 0 (mpmath)
    f0 = mpmath.matrix([mpf(1e-10), 0])
    assert (f0.T * mp_matrix(term.Q_f) * f0)[0] > 0
    # the exact equilibrium is proven with the same numbers
    ok = make_prior(["x1", "x2"], ["x1 + 0.05*x2", "x2 - 0.05*sin(x1)"], [["0"], ["0.05"]])
    assert nonlinear_terminal(ok, np.eye(2), np.eye(1), np.array([1.0])).exact


# --------------------------------------------------------------------------- shipped examples end to end


@pytest.fixture(scope="module")
def shipped():
    from deepmpc_verify.build import make_plan
    from deepmpc_verify.pipeline import prove
    from deepmpc_verify.config import load_config

    out = {}
    for name in SHIPPED:
        cfg = load_config(EXAMPLES / f"{name}.yaml")
        plan = make_plan(cfg, ["deep"])
        cert = prove(plan).data
        out[name] = (plan, cert)
    return out


@pytest.mark.parametrize("name", list(SHIPPED))
def test_shipped_terminal_in_mpmath(shipped, name):
    plan, _ = shipped[name]
    fn, gn = SHIPPED[name]
    ing, dz = plan.ingredients["deep"], plan.dz
    assert ing.terminal.exact and ing.terminal.alpha_exact
    _terminal_checks(dz.prior.model, fn, gn, ing.terminal, dz.Q, dz.R, ing.u_prime, np.random.default_rng(41), n_dirs=32)


def _tube_checks(prior, fn, gn, Z, K, lo, hi, u_prime, radius, rng):
    d, m = prior.d, prior.m
    S = np.asarray(Z.S, float)
    Sm = mp_matrix(S)
    Si = Sm**-1
    Km = mp_matrix(K)
    X = samples(lo, hi, 2500, rng)
    Jf = np_jac(fn, X)
    Tg = np_jac(gn, X).reshape(len(X), d, m, d)
    G = np.array([[np.broadcast_to(e, (len(X),)) for e in row] for row in _np(gn, X)]).transpose(2, 0, 1)
    U = [np.array(v) * u_prime for v in itertools.product((-1.0, 1.0), repeat=m)] + [np.zeros(m)]
    worst = []
    Sinv_f = np.linalg.inv(S)
    for u in U:
        Mx = Jf + np.einsum("nijk,j->nik", Tg, u) + G @ K
        nrm = np.linalg.norm(S @ Mx @ Sinv_f, 2, axis=(1, 2))
        assert Z.lam >= nrm.max() * (1 - 1e-13)
        worst += [(nrm[i], i, u) for i in np.argsort(-nrm)[:3]]
    assert Z.lam <= max(w[0] for w in worst) * 1.05  # not loose, so that the dominance test has teeth
    for _, i, u in sorted(worst, key=lambda t: -t[0])[:4]:
        Jfm = mp_jac(fn, X[i])
        Jgm = mp_jac(gn, X[i])  # rows (i, j) flattened: d*m x d
        gx = mpmath.matrix(mp_eval(gn, X[i]))
        Mm = Jfm + gx * Km
        for j in range(m):
            Mm += mpmath.matrix([[Jgm[r * m + j, k] for k in range(d)] for r in range(d)]) * mpf(u[j])
        assert mp_norm2(Sm * Mm * Si) <= mpf(Z.lam)
    # w: |S g(x) v| at the vertices of the v-box, worst sampled x in mpmath
    vs = [np.array(v) * radius for v in itertools.product((-1.0, 1.0), repeat=m)]
    wv = np.max([np.linalg.norm(np.einsum("ij,njk,k->ni", S, G, v), axis=1) for v in vs], axis=0)
    assert Z.w_P >= wv.max() * (1 - 1e-13)
    for i in np.argsort(-wv)[:3]:
        gx = mpmath.matrix(mp_eval(gn, X[i]))
        for v in vs:
            assert mp_norm2(Sm * gx * mpmath.matrix([mpf(t) for t in v])) <= mpf(Z.w_P)
    # r >= w / (1 - lam), and the support bound in mpmath
    assert mpf(Z.r) * (1 - mpf(Z.lam)) >= mpf(Z.w_P)
    dirs = np.vstack([np.eye(d), -np.eye(d), K, rng.standard_normal((5, d))])
    h = Z.support_upper(dirs)
    assert h.shape == (len(dirs),)
    assert isinstance(Z.support_upper(dirs[0]), float)
    for a, hv in zip(dirs, h):
        true = mpf(Z.r) * mpmath.norm(Si.T * mp_matrix(a).T)
        assert true <= mpf(hv) <= true * (1 + mpmath.mpf("1e-14"))


@pytest.mark.parametrize("name", list(SHIPPED))
def test_shipped_tube_in_mpmath(shipped, name):
    plan, _ = shipped[name]
    fn, gn = SHIPPED[name]
    ing, dz = plan.ingredients["deep"], plan.dz
    Z = ing.Z
    assert isinstance(Z, EllipsoidTube) and Z.lam < 1
    radius = np.array([float(mpf(a) + mpf(b)) for a, b in zip(ing.bounds.ua_max_i, ing.bounds.h_bound)])
    _tube_checks(dz.prior.model, fn, gn, Z, ing.terminal.K, dz.x_min, dz.x_max, ing.u_prime, radius * (1 - 1e-15),
                 np.random.default_rng(51))


@pytest.mark.parametrize("name", ["duffing", "two_inputs"])
def test_tube_in_mpmath_on_unseen_priors(name):
    c = NEW_PRIORS[name]
    prior = CASES[name][0]
    u = np.asarray(c["u"])
    term = nonlinear_terminal(prior, np.diag(c["Q"]), np.diag(c["R"]), u)
    lo, hi = np.asarray(c["lo"]) / 3, np.asarray(c["hi"]) / 3
    radius = np.full(prior.m, 0.05)
    Z = lipschitz_tube(prior, term.Q_f, term.K, lo, hi, u / 4, radius)
    assert Z.lam < 1, Z.lam
    _tube_checks(prior, c["fn"], c["gn"], Z, term.K, lo, hi, u / 4, radius, np.random.default_rng(52))


@pytest.mark.parametrize("name", list(SHIPPED))
def test_shipped_value_constants_in_mpmath(shipped, name):
    plan, cert = shipped[name]
    ing, dz = plan.ingredients["deep"], plan.dz
    C = cert["constants"]
    Q, P, alpha = np.asarray(dz.Q, float), np.asarray(ing.terminal.Q_f, float), float(ing.terminal.alpha)
    c1, c, c2, c3 = (C[k]["sound"] for k in ("c1", "c", "c2", "c3"))
    gamma, c_bar = C["gamma"]["sound"], C["c_bar"]["sound"]
    assert None not in (c1, c, c2, c3, gamma, c_bar)
    assert mpf(c1) <= mp_lambda_min(Q)
    # E_Q(c) inside X (max |x_i| over the ellipsoid = sqrt(c (Q^-1)_ii)) and inside X_f (c lambda_max(Q^-1 P) <= alpha)
    Qi = mp_matrix(Q) ** -1
    for i in range(dz.d):
        assert mpmath.sqrt(mpf(c) * Qi[i, i]) <= min(mpf(dz.x_max[i]), -mpf(dz.x_min[i]))
    Lq = mpmath.cholesky(mp_matrix(Q))
    Li = Lq**-1
    assert mpf(c) * max(mpmath.eigsy(Li * mp_matrix(P) * Li.T, eigvals_only=True)) <= mpf(alpha)
    assert mpf(c2) >= mp_lambda_max(P)  # Assumption 1 proven: c2 = lambda_max(P)
    assert c3 >= C["c3"]["empirical"]
    assert mpf(gamma) >= 1 - mpf(c1) / mpf(c2)
    assert mpf(gamma) <= 1 - mpf(c1) / mpf(c2) + mpmath.mpf(2.0**-52)
    w = mpf(C["w_prime_max"]["sound"])
    assert mpf(c_bar) >= mpf(c2) * mpf(c3) * w / mpf(c1)
    for k, v in C.items():
        if k in ("L_f", "L_g", "delta_g"):
            assert v["sound"] is not None and v["sound"] >= v["empirical"]


class _SymPrior:
    def __init__(self, f, g, syms):
        self._f, self._g, self._s = f, g, syms

    def sympy(self):
        return self._f, self._g, self._s


def test_reachable_boxes_contain_trajectories_at_their_ends():
    """The identity-like prior makes the enclosure tight at a positive lower end: no inward inflation."""
    x, y = sp.symbols("x y", real=True)
    prior = _SymPrior([x, y / 2], [[sp.Integer(0)], [sp.Integer(1)]], [x, y])
    lo, hi = np.array([0.1, 0.3]), np.array([0.2, 0.4])
    boxes, finite = _propagate_boxes(prior, lo, hi, np.array([0.0]), 3)
    assert finite
    for k, (blo, bhi) in enumerate(boxes):
        # the corner trajectories x_k = (lo_1, lo_2 / 2^k) and (hi_1, hi_2 / 2^k), exactly
        assert blo[0] <= 0.1 and bhi[0] >= 0.2
        assert Fraction(blo[1]) <= Fraction(0.3) / 2**k and Fraction(bhi[1]) >= Fraction(0.4) / 2**k
    # a nonlinear prior with inputs: random trajectories in mpmath stay in the boxes
    prior = CASES["duffing"][0]
    lo, hi = np.array([0.2, -0.3]), np.array([0.5, 0.1])
    u_box = np.array([0.7])
    boxes, finite = _propagate_boxes(prior, lo, hi, u_box, 4)
    rng = np.random.default_rng(61)
    starts = [np.array(cn) for cn in itertools.product(*zip(lo, hi))] + list(lo + (hi - lo) * rng.random((20, 2)))
    for x0 in starts:
        for _ in range(3):
            xs = [mpf(v) for v in x0]
            for k in range(1, 5):
                u = mpf(rng.choice([-1.0, 1.0, rng.uniform(-1, 1)]) * 0.7)
                fx, gx = _duffing_f(xs, mpmath), _duffing_g(xs, mpmath)
                xs = [fx[i] + gx[i][0] * u for i in range(2)]
                blo, bhi = boxes[k]
                assert all(mpf(blo[i]) <= xs[i] <= mpf(bhi[i]) for i in range(2))


def test_exact_numbers_make_derivatives_exact():
    """sympy rounds Float products (d/dx 0.1 x^3 = 0.3 x^2 with 0.3 = fl(3 * 0.1)); exact rationals do not."""
    from certificates.nonlinear import exact_numbers

    x = sp.Symbol("x", real=True)
    e = sp.Float(0.1) * x**3
    d_exact = sp.diff(exact_numbers(e), x)
    assert d_exact == 3 * sp.Rational(*(0.1).as_integer_ratio()) * x**2
    assert sp.Rational(sp.diff(e, x).coeff(x, 2)) != 3 * sp.Rational(*(0.1).as_integer_ratio())  # what sympy does


def test_ellipsoid_tube_without_S_is_the_P_ellipsoid():
    """A tube given by P alone: support_upper(a) bounds r sqrt(a^T P^-1 a) (mpmath) tightly, both shapes."""
    rng = np.random.default_rng(71)
    G = rng.standard_normal((3, 3))
    P = G @ G.T + 0.2 * np.eye(3)
    P = 0.5 * (P + P.T)
    Z = EllipsoidTube(P=P, r=0.37, lam=0.5, w_P=0.1)
    A = rng.standard_normal((6, 3))
    h = Z.support_upper(A)
    Pinv = mp_matrix(P) ** -1
    for a, hv in zip(A, h):
        am = mp_matrix(a).T
        true = mpf(0.37) * mpmath.sqrt((am.T * Pinv * am)[0])
        assert true <= mpf(hv) <= true * (1 + mpmath.mpf("1e-14"))
    assert Z.support_upper(A[0]) == h[0]
    assert Z.support_upper(np.zeros(3)) == 0.0
    assert np.all(Z.support(A) == h)
