"""Tests for certificates.condensed (the tracking MPC's condensed QP pinned to proven enclosures), against
independent exact computation.

Independent references used here (none of them calls the module's enclosure code):

- the exact condensed matrices ``H = 2 (Gamma^T Qbar Gamma + Rbar)``, ``F_x = 2 Gamma^T Qbar Phi``,
  ``GQ2 = 2 Gamma^T Qbar`` and ``Rbar2 = 2 Rbar``, built in this file in ``fractions.Fraction`` from the binary
  values of the float inputs and the symmetric parts of the weights, by the textbook formulas (``Phi`` stacks
  ``A^1 .. A^N``, block ``(i, j)`` of ``Gamma`` is ``A^{i-j} B``); the module uses an outward-rounded costate
  recursion instead;
- exact minimisers ``v* = -H^{-1} f*`` and ``v_c = -H_f^{-1} f_c``: exact inverses by Gauss-Jordan elimination in
  Fractions, applied in integer arithmetic; ``f_c`` is formed from a real ``TrackingMPC``'s own arrays exactly as
  ``solve_applied`` forms it (``np.dot(Fxa, xa)``, then ``+= fref``);
- ``lambda_min(H) >= 2`` proven in this file (``R = I`` and an exact check that ``Q``, ``Q_f`` are PSD);
- the reference term evaluated in several orders (numpy's gemv and gemm, forward, backward, pairwise, a
  fused-multiply-add chain, correctly rounded) and compared exactly;
- adversarial vectors (huge, tiny, subnormal, underflowing products, terms lost in a sum) against exact sums;
- a fresh interpreter on another OpenBLAS kernel (``OPENBLAS_CORETYPE``) for BLAS independence.
"""

from __future__ import annotations

import functools
import hashlib
import itertools
import json
import math
import os
import subprocess
import sys
from fractions import Fraction
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import certificates.condensed as condensed_module
from certificates.condensed import (
    U_ROUND,
    condensed_qp,
    data_error,
    gamma,
    nonneg_matvec_up,
    norm2_up,
    reference_error,
)
from certificates.direct import law_error_bound, unconstrained_law
from certificates.priors import LinearPrior
from certificates.terminal import dare_terminal
from controller import system
from controller.governor import Reference
from controller.tracking_mpc import TrackingMPC
from tests.conftest import exact_solve, random_stabilisable, smallest_float_above

REPO = Path(__file__).resolve().parents[2]
ETA = 2.0 ** -1074  # the smallest positive subnormal

# --------------------------------------------------------------------------
# Exact helpers (Fractions of the floats' binary values)
# --------------------------------------------------------------------------


def _fr(M) -> np.ndarray:
    """An object array of the exact values of the floats of ``M``."""
    M = np.asarray(M, float)
    out = np.empty(M.shape, dtype=object)
    for idx, v in np.ndenumerate(M):
        out[idx] = Fraction(float(v))
    return out


def _sym(M) -> np.ndarray:
    S = _fr(np.atleast_2d(M))
    return (S + S.T) / 2


def _zeros(shape) -> np.ndarray:
    out = np.empty(shape, dtype=object)
    out.fill(Fraction(0))
    return out


def _exact_condensed(A, B, Q, R, Q_f, N, symmetrise=True) -> dict:
    """``H``, ``Fx``, ``GQ2``, ``Rbar2`` exactly, by the textbook formulas (``symmetrise=False`` uses the weights as
    given, to show that the difference matters)."""
    A, B = _fr(np.atleast_2d(A)), _fr(np.atleast_2d(B))
    d, m = B.shape
    part = _sym if symmetrise else (lambda M: _fr(np.atleast_2d(M)))
    Qs, Rs, Qfs = part(Q), part(R), part(Q_f)
    eye = _zeros((d, d))
    for i in range(d):
        eye[i, i] = Fraction(1)
    powers = [eye]
    for _ in range(N):
        powers.append(A.dot(powers[-1]))
    Phi = np.vstack(powers[1:])
    Gamma = _zeros((N * d, N * m))
    for i in range(N):
        for j in range(i + 1):
            Gamma[i * d:(i + 1) * d, j * m:(j + 1) * m] = powers[i - j].dot(B)
    Qbar, Rbar = _zeros((N * d, N * d)), _zeros((N * m, N * m))
    for i in range(N):
        Qbar[i * d:(i + 1) * d, i * d:(i + 1) * d] = Qfs if i == N - 1 else Qs
        Rbar[i * m:(i + 1) * m, i * m:(i + 1) * m] = Rs
    GQ = Gamma.T.dot(Qbar)
    return {"H": 2 * (GQ.dot(Gamma) + Rbar), "Fx": 2 * GQ.dot(Phi), "GQ2": 2 * GQ, "Rbar2": 2 * Rbar}


def _lcm_den(values) -> int:
    D = 1
    for v in values:
        D = D * v.denominator // math.gcd(D, v.denominator)
    return D


def _as_ints(values) -> tuple[np.ndarray, int]:
    """Exact rationals as integers over one common denominator."""
    values = list(values)
    D = _lcm_den(values)
    return np.array([v.numerator * (D // v.denominator) for v in values], dtype=object), D


def _exact_inverse(H) -> tuple[np.ndarray, int]:
    """``H^{-1} = K / D`` exactly (Gauss-Jordan elimination in Fractions), ``K`` an integer object array."""
    n = H.shape[0]
    inv = exact_solve([list(H[i]) for i in range(n)], [[int(i == j) for j in range(n)] for i in range(n)])
    D = _lcm_den(x for row in inv for x in row)
    K = np.array([[x.numerator * (D // x.denominator) for x in row] for row in inv], dtype=object)
    return K, D


def _solve(inverse, rhs) -> list[Fraction]:
    """``H^{-1} rhs`` exactly from :func:`_exact_inverse`."""
    K, D = inverse
    ints, E = _as_ints(rhs)
    return [Fraction(int(v), D * E) for v in K.dot(ints)]


def _dist_sq(a, b) -> Fraction:
    return sum(((x - y) ** 2 for x, y in zip(a, b)), Fraction(0))


def _norm(a, b) -> float:
    return math.sqrt(float(_dist_sq(a, b)))


def _exact_pd(M) -> bool:
    """``M`` (exact, symmetric) positive definite: every pivot of an exact elimination is positive."""
    M = [list(r) for r in M]
    n = len(M)
    for c in range(n):
        if not M[c][c] > 0:
            return False
        for r in range(c + 1, n):
            f = M[r][c] / M[c][c]
            M[r] = [x - f * y for x, y in zip(M[r], M[c])]
    return True


# --------------------------------------------------------------------------
# Plants
# --------------------------------------------------------------------------

PAPER_A = np.array([[1.0, 0.05], [0.0, 1.0]])
PAPER_B = np.array([[0.0], [0.05]])
PAPER_X = np.array([np.pi / 6, np.pi / 3])  # X = [-pi/6, pi/6] x [-pi/3, pi/3]
ILL_A = np.array([[1.5, 0.1], [0.0, 0.9]])
ILL_B = np.array([[0.0], [1.0]])
ILL_X = np.array([1.0, 1.0])
U_MAX, UA_MAX = np.pi / 4, 0.1
U_PRIME = U_MAX - UA_MAX


def _random_plant(seed: int, d: int, m: int, N: int, qf_kind: str):
    """A seeded plant with non-diagonal weights; ``qf_kind``: ``sym`` (exactly symmetric floats), ``ulp`` (``Q_f``
    and ``R`` one float step from symmetric) or ``skew`` (``Q_f`` and ``R`` with a large antisymmetric part)."""
    rng = np.random.default_rng(seed)
    A, B = random_stabilisable(rng, d, m)

    def spd(k):
        M = rng.standard_normal((k, k))
        S = M @ M.T + 0.5 * np.eye(k)
        return np.triu(S) + np.triu(S, 1).T  # exactly symmetric floats

    Q, R, Q_f = spd(d), spd(m), spd(d)
    if qf_kind == "ulp":
        Q_f[0, 1] = np.nextafter(Q_f[1, 0], np.inf)
        if m > 1:
            R[1, 0] = np.nextafter(R[0, 1], -np.inf)
    elif qf_kind == "skew":
        K = rng.standard_normal((d, d))
        Q_f = Q_f + (K - K.T)
        if m > 1:
            R = R + np.array([[0.0, 0.7], [-0.7, 0.0]])
    assert qf_kind == "sym" or not np.array_equal(Q_f, Q_f.T)
    return A, B, Q, R, Q_f, N


@functools.lru_cache(maxsize=None)
def _plant(name: str) -> SimpleNamespace:
    """The plant's data, the module's condensed QP and the exact matrices (computed once per module)."""
    if name in ("paper", "ill"):
        A, B = (PAPER_A, PAPER_B) if name == "paper" else (ILL_A, ILL_B)
        Q, R = np.eye(2), np.eye(1)
        Q_f = dare_terminal(A, B, Q, R, [U_PRIME]).Q_f
        N = 20
    else:
        A, B, Q, R, Q_f, N = {
            "rand0": lambda: _random_plant(101, 4, 2, 8, "sym"),
            "rand1": lambda: _random_plant(202, 3, 2, 6, "ulp"),
            "rand2": lambda: _random_plant(303, 3, 2, 7, "skew"),
        }[name]()
    return SimpleNamespace(name=name, A=A, B=B, Q=Q, R=R, Q_f=Q_f, N=N, d=B.shape[0], m=B.shape[1],
                           cqp=condensed_qp(A, B, Q, R, Q_f, N), exact=_exact_condensed(A, B, Q, R, Q_f, N))


@functools.lru_cache(maxsize=None)
def _inverses(name: str):
    p = _plant(name)
    return _exact_inverse(p.exact["H"]), _exact_inverse(_fr(p.cqp.H_f))


PLANTS = ["paper", "ill", "rand0", "rand1", "rand2"]
PAIRS = [("H", "H_f", "dH"), ("Fx", "Fx_f", "dFx"), ("GQ2", "GQ2_f", "dGQ2"), ("Rbar2", "Rbar2_f", "dRbar2")]


# --------------------------------------------------------------------------
# Claim 1: the floats and their entrywise error bounds
# --------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["paper", "ill", "rand0"])
def test_the_exact_reference_agrees_with_a_float_condensation(name):
    """The oracle itself: the exact matrices of this file against TrackingMPC's own float condensation."""
    p = _plant(name)
    ref = Reference.zero(p.d, p.m)
    mpc = TrackingMPC(p.A, p.B, p.Q, p.R, p.Q_f, p.N, [U_MAX] * p.m, [U_PRIME] * p.m, ref)
    for key, M in (("H", mpc.H), ("Fx", mpc._Fx), ("GQ2", mpc._GQ2), ("Rbar2", mpc._Rbar2)):
        E = p.exact[key].astype(float)
        assert np.max(np.abs(E - M)) <= 1e-12 * np.max(np.abs(E)), key


@pytest.mark.parametrize("name", PLANTS)
def test_exact_condensed_matrices_lie_within_the_entrywise_error_bounds(name):
    p = _plant(name)
    for key, fkey, dkey in PAIRS:
        E, Fl, dM = p.exact[key], _fr(getattr(p.cqp, fkey)), _fr(getattr(p.cqp, dkey))
        assert E.shape == Fl.shape == dM.shape, key
        bad = [idx for idx in np.ndindex(E.shape) if abs(E[idx] - Fl[idx]) > dM[idx]]
        assert not bad, f"{key}: |exact - float| > bound at {bad[:5]}"


@pytest.mark.parametrize("name", PLANTS)
def test_dH_F_bounds_the_frobenius_norm_of_the_error_of_H(name):
    p = _plant(name)
    diff = p.exact["H"] - _fr(p.cqp.H_f)
    fro_sq = sum((x * x for x in diff.ravel()), Fraction(0))
    assert Fraction(p.cqp.dH_F) ** 2 >= fro_sq
    # and it is the Frobenius norm of the entrywise bounds, not more than a few float steps above it
    dH_fro = math.sqrt(float(sum((Fraction(float(x)) ** 2 for x in p.cqp.dH.ravel()), Fraction(0))))
    assert p.cqp.dH_F <= dH_fro * (1 + 1e-12)


@pytest.mark.parametrize("name", PLANTS)
def test_dH_is_at_most_1e_12_of_the_largest_entry_of_H(name):
    """Not vacuous (seen: max dH / max|H| from 5e-15 (paper) to 4e-13 (rand0); 3e-14 on the ill-conditioned
    plant, whose largest entry is about 1e8)."""
    p = _plant(name)
    scale = float(np.max(np.abs(p.exact["H"].astype(float))))
    assert np.all(np.isfinite(p.cqp.dH)) and np.all(p.cqp.dH >= 0)
    assert float(np.max(p.cqp.dH)) <= 1e-12 * scale
    assert p.cqp.dH_F <= 1e-12 * scale * p.N * p.m


@pytest.mark.parametrize("name", PLANTS)
def test_every_bound_is_a_few_hundred_roundoffs_of_the_absolute_value_condensation(name):
    """Interval arithmetic propagates ``|A|``, not ``A``: the natural scale of every bound is the condensation of
    ``|A|, |B|, |Q|, |R|, |Q_f|`` (seen: at most 2.6e-14 of it, about 230 u).  Against the matrix itself the bound
    can be larger where ``|A|`` grows faster than ``A`` (seen: dFx / max|F_x| = 1.1e-12 on rand0, whose
    rho(|A|) = 1.53 against rho(A) = 0.92), and is still below 1e-11 on every plant here."""
    p = _plant(name)
    scale = _exact_condensed(np.abs(p.A), np.abs(p.B), np.abs(p.Q), np.abs(p.R), np.abs(p.Q_f), p.N)
    for key, fkey, dkey in PAIRS:
        bound = getattr(p.cqp, dkey)
        assert np.all(np.isfinite(bound)) and np.all(bound >= 0), key
        assert float(np.max(bound)) <= 1e-13 * float(np.max(scale[key].astype(float))), key
        assert float(np.max(bound)) <= 1e-11 * float(np.max(np.abs(p.exact[key].astype(float)))), key


@pytest.mark.parametrize("name", PLANTS)
def test_H_f_is_exactly_symmetric(name):
    H = _plant(name).cqp.H_f
    assert np.array_equal(H, H.T)


@pytest.mark.parametrize("name", ["rand1", "rand2"])
def test_the_symmetric_parts_of_non_symmetric_weights_are_the_ones_enclosed(name):
    """With ``Q_f`` and ``R`` not symmetric in floats, the floats enclose the data of the symmetric parts.  On the
    skew plant the data formed from the weights as given lie far outside the bounds (the test can tell); one float
    step of asymmetry (rand1) is below the bounds' resolution either way."""
    p = _plant(name)
    assert not np.array_equal(p.Q_f, p.Q_f.T)
    raw = _exact_condensed(p.A, p.B, p.Q, p.R, p.Q_f, p.N, symmetrise=False)
    outside = {}
    for key, fkey, dkey in PAIRS:
        E, Fl, dM = p.exact[key], _fr(getattr(p.cqp, fkey)), _fr(getattr(p.cqp, dkey))
        assert all(abs(E[i] - Fl[i]) <= dM[i] for i in np.ndindex(E.shape)), key
        outside[key] = any(abs(raw[key][i] - Fl[i]) > dM[i] for i in np.ndindex(E.shape))
    if name == "rand2":
        assert all(outside.values()), outside


def test_floats_are_identical_when_computed_twice(monkeypatch):
    """Determinism: two computations past the cache give the same bytes."""
    p = _plant("ill")
    runs = []
    for _ in range(2):
        monkeypatch.setattr(condensed_module, "_CACHE", {})
        cqp = condensed_qp(p.A.copy(), p.B.copy(), p.Q.copy(), p.R.copy(), p.Q_f.copy(), p.N)
        runs.append(cqp)
    a, b = runs
    assert a is not b
    for key in ("H_f", "Fx_f", "GQ2_f", "Rbar2_f", "dH", "dFx", "dGQ2", "dRbar2"):
        assert getattr(a, key).tobytes() == getattr(b, key).tobytes(), key
    assert a.dH_F == b.dH_F


_BLAS_SCRIPT = r"""
import hashlib, json, sys
import numpy as np
from certificates.condensed import condensed_qp
A = np.array([[1.5, 0.1], [0.0, 0.9]]); B = np.array([[0.0], [1.0]])
Q, R = np.eye(2), np.eye(1)
Q_f = np.array(json.loads(sys.argv[1]))
c = condensed_qp(A, B, Q, R, Q_f, 20)
rng = np.random.default_rng(0)
X, Y = rng.standard_normal((64, 300)), rng.standard_normal((300, 64))
h = lambda M: hashlib.sha256(np.ascontiguousarray(M).tobytes()).hexdigest()
print(json.dumps({"cqp": [h(getattr(c, k)) for k in ("H_f", "Fx_f", "GQ2_f", "Rbar2_f", "dH", "dFx", "dGQ2",
                                                     "dRbar2")] + [repr(c.dH_F)],
                  "control": [h(X @ Y), h(X @ Y[:, 0])]}))
"""


def _blas_run(coretype: str | None) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_CORETYPE"}
    if coretype:
        env["OPENBLAS_CORETYPE"] = coretype
    Q_f = _plant("ill").Q_f
    out = subprocess.run([sys.executable, "-c", _BLAS_SCRIPT, json.dumps(Q_f.tolist())], cwd=REPO, env=env,
                         capture_output=True, text=True, timeout=120, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_floats_do_not_depend_on_the_blas_kernel():
    """The same bytes in this process and in fresh interpreters on two OpenBLAS kernels (Prescott: SSE3, no FMA;
    the default), which do give different bytes for a plain matrix product (the control)."""
    base, old = _blas_run(None), _blas_run("Prescott")
    if base["control"] == old["control"]:
        pytest.skip("the two OpenBLAS kernels give the same matrix products here: no BLAS variation to test against")
    assert base["cqp"] == old["cqp"]
    c = _plant("ill").cqp
    h = lambda M: hashlib.sha256(np.ascontiguousarray(M).tobytes()).hexdigest()  # noqa: E731
    here = [h(getattr(c, k)) for k in ("H_f", "Fx_f", "GQ2_f", "Rbar2_f", "dH", "dFx", "dGQ2", "dRbar2")]
    assert base["cqp"] == here + [repr(c.dH_F)]


@pytest.mark.parametrize("name", ["paper", "ill", "rand0"])
def test_tracking_mpc_built_from_the_condensed_floats_holds_exactly_them(name):
    p = _plant(name)
    ref = Reference.zero(p.d, p.m)
    direct = TrackingMPC(p.A, p.B, p.Q, p.R, p.Q_f, p.N, [U_MAX] * p.m, [U_PRIME] * p.m, ref,
                         condensed=p.cqp.floats())
    via_prior = LinearPrior(system.LinearPrior(p.A, p.B)).tracking_mpc(p.Q, p.R, p.Q_f, p.N, [U_MAX] * p.m,
                                                                       [U_PRIME] * p.m, ref)
    for mpc in (direct, via_prior):
        for attr, fkey in (("H", "H_f"), ("_Fx", "Fx_f"), ("_GQ2", "GQ2_f"), ("_Rbar2", "Rbar2_f")):
            got, want = getattr(mpc, attr), getattr(p.cqp, fkey)
            assert got.shape == want.shape and got.tobytes() == np.ascontiguousarray(want).tobytes(), attr
        assert mpc._Fxa.tobytes() == np.ascontiguousarray(p.cqp.Fxa_f).tobytes()


# --------------------------------------------------------------------------
# Claim 2: data_error bounds |v_c - v*|_2
# --------------------------------------------------------------------------


def _lam_H_two(p) -> float:
    """``lambda_min(H) >= 2``: ``H - 2 I = 2 Gamma^T Qbar Gamma`` with ``R = I``, PSD when ``Q``, ``Q_f`` are
    (their symmetric parts are checked positive definite exactly)."""
    assert np.array_equal(p.R, np.eye(1))
    assert _exact_pd(_sym(p.Q)) and _exact_pd(_sym(p.Q_f))
    return 2.0


def _mpc_with_preview(p, X, u_ref, rng, Ng=25):
    """A TrackingMPC on the module's floats with a random reference in ``X`` x ``[-u_ref, u_ref]`` (its last rows:
    the zero preview)."""
    xr = rng.uniform(-1, 1, (Ng + 1, p.d)) * X
    xr[-1] = 0.0
    ur = rng.uniform(-u_ref, u_ref, (Ng, p.m))
    return TrackingMPC(p.A, p.B, p.Q, p.R, p.Q_f, p.N, [U_MAX], [U_PRIME], Reference(x=xr, u=ur, cost=0.0),
                       condensed=p.cqp.floats())


def _exact_data_map(p):
    """``W`` with ``f* = W [x; u^a; Xr; Ur]`` exactly, as integers over one denominator."""
    E = p.exact
    W = np.hstack([E["Fx"], -E["H"][:, :p.m], -E["GQ2"], -E["Rbar2"]])
    D = _lcm_den(W.ravel())
    return np.array([[w.numerator * (D // w.denominator) for w in row] for row in W], dtype=object), D


def _v_star_and_v_c(p, mpc, x, ua, t, W):
    """``v*`` (exact data) and ``v_c`` (the controller's float data, its ``f_c`` formed as solve_applied does)."""
    inv_exact, inv_float = _inverses(p.name)
    Xr, Ur = mpc._Xr[t], mpc._Ur[t]
    z, Dz = _as_ints(_fr(np.concatenate([x, ua, Xr, Ur])))
    Wi, Dw = W
    f_star = [Fraction(int(v), Dw * Dz) for v in Wi.dot(z)]
    xa = np.concatenate([x, ua])
    f_c = np.empty(p.N * p.m)
    np.dot(mpc._Fxa, xa, out=f_c)
    f_c += mpc._fref[t]
    v_star = [-v for v in _solve(inv_exact, f_star)]
    v_c = [-v for v in _solve(inv_float, _fr(f_c))]
    return v_star, v_c


def _claim2_samples(p, X, u_ref, box, n, seed):
    """Random states of X, ``u^a`` within ua_max and times of a random reference (zero preview included), plus
    the vertices of X x U^a at the zero and at the first preview; only samples with ``v*`` in the box are kept.
    Returns ``(kept, observed, bounds, column_bounds)``."""
    rng = np.random.default_rng(seed)
    mpc = _mpc_with_preview(p, X, u_ref, rng)
    W = _exact_data_map(p)
    lam = _lam_H_two(p)
    Ng = mpc._Xr.shape[0] - 1
    cases = [(rng.uniform(-1, 1, p.d) * X, rng.uniform(-UA_MAX, UA_MAX, p.m), int(rng.integers(0, Ng + 1)))
             for _ in range(n)]
    cases += [(np.array(s[:p.d]) * X, np.array(s[p.d:]) * UA_MAX, t)
              for s in itertools.product((-1.0, 1.0), repeat=p.d + p.m) for t in (Ng, 0)]
    kept, observed, bounds, ts = [], [], [], []
    for x, ua, t in cases:
        v_star, v_c = _v_star_and_v_c(p, mpc, x, ua, t, W)
        if any(abs(v) > Fraction(float(b)) for v, b in zip(v_star, box)):
            continue
        ferr = reference_error(p.cqp, mpc._Xr[t], mpc._Ur[t])
        bound = data_error(p.cqp, X, [UA_MAX], box, lam, ferr, np.abs(mpc._fref[t]))
        assert Fraction(bound) ** 2 >= _dist_sq(v_c, v_star), (x, ua, t)
        kept.append((x, ua, t))
        observed.append(_norm(v_c, v_star))
        bounds.append(bound)
        ts.append(t)
    # the column form (one column per step, as certificates.transient calls it) bounds the same samples
    ts = np.array(ts)
    Xr, Ur = mpc._Xr[ts].T, mpc._Ur[ts].T
    col = data_error(p.cqp, X, [UA_MAX], box, lam, reference_error(p.cqp, Xr, Ur), np.abs(mpc._fref[ts].T))
    return kept, np.array(observed), np.array(bounds), np.asarray(col)


def test_data_error_bounds_the_float_data_minimiser_on_the_paper_plant():
    """The controller's own QP box; states in half of X and references in it with ``|u^r| <= 0.3 u'``, so that
    ``v*`` mostly lies in the box.  Measured: bound / observed >= 65 (the tightest sample), median about 130."""
    p = _plant("paper")
    box = np.array([U_MAX] + [U_PRIME] * (p.N - 1))
    kept, observed, bounds, col = _claim2_samples(p, 0.5 * PAPER_X, 0.3 * U_PRIME, box, 100, seed=11)
    assert len(kept) >= 50
    assert np.all(col >= observed) and np.all(np.isfinite(col))
    ratio = bounds / observed
    assert np.all(ratio >= 1) and np.min(ratio) <= 1e4, (np.min(ratio), np.median(ratio))


def test_data_error_bounds_the_float_data_minimiser_on_the_ill_conditioned_plant():
    """cond(H) about 8e7.  Measured: bound / observed >= 1.9e3 (the tightest sample), median about 6e3: the bound
    is dominated by ``dH_F |box| / lam_H``, and dH_F is 37 times the true ``|H_f - H|_2``, ``|H_f - H|_2 / 2`` is
    19 times the true ``|H^{-1} (H_f - H)|_2``, ``|box|_2`` about 2.7 times the largest ``|v*|_2``."""
    p = _plant("ill")
    assert np.linalg.cond(p.exact["H"].astype(float)) > 1e7
    box = np.full(p.N * p.m, 12.0)  # large enough for v* of most states of X = [-1, 1]^2 and their previews
    kept, observed, bounds, col = _claim2_samples(p, ILL_X, U_PRIME, box, 100, seed=12)
    assert len(kept) >= 100
    assert np.all(col >= observed) and np.all(np.isfinite(col))
    ratio = bounds / observed
    assert np.all(ratio >= 1) and np.min(ratio) <= 1e4, (np.min(ratio), np.median(ratio))


def test_float_data_law_differs_from_the_exact_law_by_more_than_eps_L_on_the_ill_conditioned_plant():
    """Why data_error is needed: eps_L of law_error_bound bounds the float law ``L`` of unconstrained_law against
    ``L*`` (and holds), but the controller's own minimiser ``v_c`` (from its float data ``H_f``, ``F_x``) is
    further from ``v* = L* x`` than eps_L at the vertices of X (measured: about 4.8 eps_L at (1, 1)); data_error
    still bounds it."""
    p = _plant("ill")
    L = unconstrained_law(p.A, p.B, p.Q, p.R, p.Q_f, p.N)
    law = law_error_bound(p.A, p.B, p.Q, p.R, p.Q_f, L, -ILL_X, ILL_X)
    assert law.eps_L is not None
    mpc = TrackingMPC(p.A, p.B, p.Q, p.R, p.Q_f, p.N, [U_MAX], [U_PRIME], Reference.zero(p.d, p.m),
                      condensed=p.cqp.floats())
    W = _exact_data_map(p)
    box = np.full(p.N * p.m, 12.0)
    bound = data_error(p.cqp, ILL_X, [0.0], box, _lam_H_two(p))
    worst = 0.0
    for s in itertools.product((-1.0, 1.0), repeat=p.d):
        x = np.array(s) * ILL_X
        v_star, v_c = _v_star_and_v_c(p, mpc, x, np.zeros(p.m), 0, W)
        assert max(abs(v) for v in v_star) <= 12
        law_x = [sum((Fraction(float(L[i, j])) * Fraction(float(x[j])) for j in range(p.d)), Fraction(0))
                 for i in range(p.N * p.m)]
        assert _dist_sq(law_x, v_star) <= Fraction(law.eps_L) ** 2  # eps_L's own claim holds
        assert _dist_sq(v_c, v_star) <= Fraction(bound) ** 2
        worst = max(worst, _norm(v_c, v_star))
    assert worst > 2 * law.eps_L, (worst, law.eps_L)


# --------------------------------------------------------------------------
# Claim 3: reference_error, for any evaluation order
# --------------------------------------------------------------------------


def _dot_forward(row, x):
    s = 0.0
    for a, b in zip(row, x):
        s += a * b
    return s


def _dot_backward(row, x):
    return _dot_forward(row[::-1], x[::-1])


def _dot_pairwise(row, x):
    terms = [a * b for a, b in zip(row, x)]
    while len(terms) > 1:
        terms = [terms[i] + terms[i + 1] if i + 1 < len(terms) else terms[i] for i in range(0, len(terms), 2)]
    return terms[0] if terms else 0.0


def _dot_fma(row, x):
    """Each step ``fl(s + a b)`` with the product exact (a fused multiply-add)."""
    s = 0.0
    for a, b in zip(row, x):
        s = float(Fraction(s) + Fraction(float(a)) * Fraction(float(b)))
    return s


def _dot_exact_rounded(row, x):
    return float(sum((Fraction(float(a)) * Fraction(float(b)) for a, b in zip(row, x)), Fraction(0)))


_ORDERS = {"forward": _dot_forward, "backward": _dot_backward, "pairwise": _dot_pairwise, "fma": _dot_fma,
           "rounded once": _dot_exact_rounded}


def _fref_evaluations(G, Rb, xr, ur) -> dict[str, np.ndarray]:
    """``fl(fl(-G xr) - fl(Rb ur))`` in several orders of the two products."""
    out = {"numpy gemv": -G @ xr - Rb @ ur,
           "numpy gemm": (-G @ xr[:, None] - Rb @ ur[:, None])[:, 0]}
    for name, dot in _ORDERS.items():
        out[name] = np.array([dot(list(-G[i]), list(xr)) - dot(list(Rb[i]), list(ur)) for i in range(len(G))])
    return out


def _preview_case(kind: str, p, rng):
    Nd, Nm = p.N * p.d, p.N * p.m
    sign = lambda k: rng.choice([-1.0, 1.0], k)  # noqa: E731
    if kind == "moderate":
        return rng.uniform(-1, 1, Nd), rng.uniform(-1, 1, Nm)
    if kind == "huge":
        return sign(Nd) * 10.0 ** rng.uniform(280, 290, Nd), sign(Nm) * 10.0 ** rng.uniform(280, 290, Nm)
    if kind == "tiny":
        return sign(Nd) * 10.0 ** rng.uniform(-300, -290, Nd), sign(Nm) * 10.0 ** rng.uniform(-300, -290, Nm)
    if kind == "subnormal":  # products underflow, partly to zero
        return sign(Nd) * rng.integers(1, 2 ** 20, Nd) * ETA, sign(Nm) * rng.integers(1, 2 ** 20, Nm) * ETA
    if kind == "mixed":
        mags = np.array([1e250, 1.0, 1e-250, 3 * ETA, 1e-20, 1e20])
        return sign(Nd) * rng.choice(mags, Nd), sign(Nm) * rng.choice(mags, Nm)
    if kind == "cancelling":  # Rbar2 Ur chosen to cancel -GQ2 Xr: fref* is tiny, the rounding errors are not
        xr = rng.uniform(-1, 1, Nd) * 1e8
        ur = -(p.cqp.GQ2_f @ xr) / np.diag(p.cqp.Rbar2_f)
        return xr, ur
    if kind == "zero":
        return np.zeros(Nd), np.zeros(Nm)
    raise ValueError(kind)


PREVIEW_KINDS = ["moderate", "huge", "tiny", "subnormal", "mixed", "cancelling", "zero"]


@pytest.mark.parametrize("name", ["paper", "ill"])
@pytest.mark.parametrize("kind", PREVIEW_KINDS)
def test_reference_error_bounds_every_evaluation_order(name, kind):
    p = _plant(name)
    rng = np.random.default_rng(7 + PREVIEW_KINDS.index(kind) + (100 if name == "ill" else 0))
    xr, ur = _preview_case(kind, p, rng)
    G, Rb = p.cqp.GQ2_f, p.cqp.Rbar2_f
    exact = -p.exact["GQ2"].dot(_fr(xr)) - p.exact["Rbar2"].dot(_fr(ur))
    bound = reference_error(p.cqp, xr, ur)
    col = reference_error(p.cqp, xr[:, None], ur[:, None])[:, 0]
    assert bound.shape == (p.N * p.m,) and np.array_equal(bound, col)
    with np.errstate(under="ignore"):
        evaluations = _fref_evaluations(G, Rb, xr, ur)
    for order, fref in evaluations.items():
        assert np.all(np.isfinite(fref)), order
        bad = [i for i in range(len(fref)) if abs(Fraction(float(fref[i])) - exact[i]) > Fraction(float(bound[i]))]
        assert not bad, f"{order}: |fref - fref*| > bound at rows {bad[:5]}"
    if kind == "zero":
        assert np.all(bound <= 1e-300)


def test_reference_error_is_not_vacuous_on_moderate_previews():
    """Relative to ``|GQ2| |Xr| + |Rbar2| |Ur|`` the bound is at most ``4 N (d + m) u`` (the products' gamma plus
    the data's own error, about 100 u here)."""
    p = _plant("paper")
    xr, ur = _preview_case("moderate", p, np.random.default_rng(5))
    scale = np.abs(p.cqp.GQ2_f) @ np.abs(xr) + np.abs(p.cqp.Rbar2_f) @ np.abs(ur)
    bound = reference_error(p.cqp, xr, ur)
    assert np.all(bound <= 4 * p.N * (p.d + p.m) * U_ROUND * scale + 1e-15 * scale)


# --------------------------------------------------------------------------
# Claim 4: nonneg_matvec_up, norm2_up, gamma
# --------------------------------------------------------------------------


def _matvec_case(kind: str, rng):
    if kind == "lost tiny terms":  # 1 + u + u + ... rounds back to 1 in a forward sum
        n = 3000
        M = np.full((3, n), U_ROUND)
        M[:, 0] = 1.0
        M[1] = M[1][::-1]
        return M, np.ones(n)
    if kind == "underflowing products":
        return np.full((4, 50), 1e-200), np.full(50, 1e-200)
    if kind == "half-subnormal products":  # each product is eta / 2: rounds to 0 (ties to even)
        return np.full((2, 64), 2.0 ** -540), np.full(64, 2.0 ** -535)
    if kind == "subnormal":
        return rng.integers(0, 2 ** 30, (5, 40)) * ETA, rng.uniform(0, 3, 40)
    if kind == "huge":
        return 10.0 ** rng.uniform(295, 300, (5, 40)), rng.uniform(0, 1, 40)
    if kind == "wide range":
        return 10.0 ** rng.uniform(-300, 300, (6, 30)), 10.0 ** rng.uniform(-300, 0, 30)
    if kind == "columns":  # v (n, p): the matrix-matrix path
        return 10.0 ** rng.uniform(-5, 5, (7, 33)), 10.0 ** rng.uniform(-5, 5, (33, 4))
    if kind == "zeros":
        return np.zeros((3, 5)), np.zeros(5)
    if kind == "empty":
        return np.zeros((3, 0)), np.zeros(0)
    raise ValueError(kind)


MATVEC_KINDS = ["lost tiny terms", "underflowing products", "half-subnormal products", "subnormal", "huge",
                "wide range", "columns", "zeros", "empty"]


@pytest.mark.parametrize("kind", MATVEC_KINDS)
def test_nonneg_matvec_up_is_at_least_the_exact_product(kind):
    M, v = _matvec_case(kind, np.random.default_rng(MATVEC_KINDS.index(kind)))
    with np.errstate(under="ignore"):
        up = np.asarray(nonneg_matvec_up(M, v))
    V = v if v.ndim == 2 else v[:, None]
    exact = _fr(M).dot(_fr(V)) if M.shape[1] else _zeros((M.shape[0], V.shape[1]))
    up2 = up if up.ndim == 2 else up[:, None]
    assert up2.shape == exact.shape
    for idx in np.ndindex(exact.shape):
        u = float(up2[idx])
        assert u == math.inf or Fraction(u) >= exact[idx], (idx, u, float(exact[idx]))
        if exact[idx] > 0 and math.isfinite(u) and exact[idx] > Fraction(2.0 ** -1000):
            # not vacuous: within (1 + 2 n u) of the exact product
            assert Fraction(u) <= exact[idx] * (1 + Fraction(2 * M.shape[1] + 4, 2 ** 53)), idx


def _norm_case(kind: str, rng):
    if kind == "moderate":
        return rng.standard_normal(50)
    if kind == "tiny squares":  # squares in the subnormal range
        return rng.uniform(-1, 1, 40) * 1e-160
    if kind == "subnormal":
        return rng.integers(-2 ** 10, 2 ** 10, 40) * ETA
    if kind == "huge":
        return rng.uniform(-1, 1, 40) * 1e150
    if kind == "overflowing squares":  # the norm is a float, its square is not: the bound may only be inf
        return np.array([1e200, -3e199])
    if kind == "mixed":
        return np.array([1e150, -1e-150, 3 * ETA, 1.0, -1e100, 0.0])
    if kind == "lost small terms":
        return np.concatenate([[1.0], np.full(4000, 2.0 ** -27)])
    if kind == "zeros":
        return np.zeros(7)
    raise ValueError(kind)


NORM_KINDS = ["moderate", "tiny squares", "subnormal", "huge", "overflowing squares", "mixed", "lost small terms",
              "zeros"]


def _check_norm_bound(bound: float, v) -> None:
    exact_sq = sum((Fraction(float(x)) ** 2 for x in v), Fraction(0))
    assert bound >= 0
    if math.isfinite(bound):
        assert Fraction(bound) ** 2 >= exact_sq, (bound, math.sqrt(float(exact_sq)))


@pytest.mark.parametrize("kind", NORM_KINDS)
def test_norm2_up_is_at_least_the_exact_norm(kind):
    v = _norm_case(kind, np.random.default_rng(NORM_KINDS.index(kind)))
    with np.errstate(under="ignore", over="ignore"):
        bound = norm2_up(v)
    assert isinstance(bound, float)
    _check_norm_bound(bound, v)
    if kind in ("moderate", "huge", "mixed", "lost small terms"):  # not vacuous where no square under/overflows
        exact_sq = sum((Fraction(float(x)) ** 2 for x in v), Fraction(0))
        assert Fraction(bound) ** 2 <= exact_sq * (1 + Fraction(8 * (len(v) + 2), 2 ** 53))


def test_norm2_up_over_an_axis_bounds_each_column_and_row():
    rng = np.random.default_rng(3)
    V = rng.standard_normal((6, 5)) * 10.0 ** rng.uniform(-160, 150, (6, 5))
    V[0, 0] = 7 * ETA
    with np.errstate(under="ignore", over="ignore"):
        by_col, by_row, flat = norm2_up(V, axis=0), norm2_up(V, axis=1), norm2_up(V)
    assert by_col.shape == (5,) and by_row.shape == (6,)
    for j in range(5):
        _check_norm_bound(float(by_col[j]), V[:, j])
    for i in range(6):
        _check_norm_bound(float(by_row[i]), V[i])
    _check_norm_bound(flat, V.ravel())


@pytest.mark.parametrize("n", [0, 1, 2, 3, 22, 60, 10 ** 6, 2 ** 40 + 1, 2 ** 52, 2 ** 53 - 1])
def test_gamma_is_the_smallest_float_above_n_u_over_1_minus_n_u(n):
    q = Fraction(n, 2 ** 53)
    exact = q / (1 - q)
    g = gamma(n)
    assert Fraction(g) >= exact
    assert g == 0.0 if n == 0 else smallest_float_above(g, exact)


@pytest.mark.parametrize("n", [2 ** 53, 2 ** 60])
def test_gamma_is_infinite_once_n_u_reaches_1(n):
    assert gamma(n) == math.inf
