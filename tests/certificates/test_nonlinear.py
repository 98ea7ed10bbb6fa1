"""Interval Jacobians and Lipschitz constants of nonlinear priors (certificates.nonlinear).

Every sound bound is compared with an independent computation: hand-written
numpy formulas evaluated on dense grids or at random points (difference
quotients), or closed forms (the 2-norm of a constant matrix).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp

from certificates.interval_arithmetic import Interval
from certificates.nonlinear import (
    grid_cells,
    interval_eval,
    jacobian_interval,
    lipschitz_constants,
    norm_bound,
)

x, y = sp.symbols("x y")
th, om = sp.symbols("theta omega")

DT = 0.05
G0_L = 9.81
FRICTION = 0.5
PENDULUM_F = [th + DT * om, om + DT * (-G0_L * sp.sin(th) - FRICTION * om)]
BOX_LO = np.array([-np.pi, -8.0])
BOX_HI = np.array([np.pi, 8.0])


def _dense(lo, hi, n=400):
    axes = [np.linspace(a, b, n) for a, b in zip(lo, hi)]
    T, W = np.meshgrid(*axes, indexing="ij")
    return T.ravel(), W.ravel()


def _pendulum_jacobians(theta):
    n = theta.size
    J = np.empty((n, 2, 2))
    J[:, 0, 0] = 1.0
    J[:, 0, 1] = DT
    J[:, 1, 0] = -DT * G0_L * np.cos(theta)
    J[:, 1, 1] = 1.0 - DT * FRICTION
    return J


# --------------------------------------------------------------------------- interval_eval

EXPRESSIONS = [
    (sp.sin(x) * sp.cos(y), lambda a, b: np.sin(a) * np.cos(b)),
    (sp.exp(x) - x**3 + y**2, lambda a, b: np.exp(a) - a**3 + b**2),
    (x**2 - 2 * x * y + y**4 / 3, lambda a, b: a**2 - 2 * a * b + b**4 / 3),
    (sp.tanh(x * y) + sp.sinh(x) / sp.cosh(y), lambda a, b: np.tanh(a * b) + np.sinh(a) / np.cosh(b)),
    (sp.sqrt(x**2 + 1) * sp.atan(y), lambda a, b: np.sqrt(a**2 + 1) * np.arctan(b)),
    (sp.log(1 + x**2) / (2 + sp.cos(y)), lambda a, b: np.log(1 + a**2) / (2 + np.cos(b))),
    (sp.Abs(x - y) + sp.sign(x) * y, lambda a, b: np.abs(a - b) + np.sign(a) * b),
    (
        sp.Min(x, y**2) + sp.Max(sp.sin(x), y, sp.Rational(1, 2)),
        lambda a, b: np.minimum(a, b**2) + np.maximum(np.maximum(np.sin(a), b), 0.5),
    ),
    (sp.tan(x / 3) + sp.pi * sp.E * y, lambda a, b: np.tan(a / 3) + np.pi * np.e * b),
    (
        (x**2 + y**2 + sp.Rational(1, 10)) ** sp.Rational(-3, 2),
        lambda a, b: (a**2 + b**2 + 0.1) ** -1.5,
    ),
    ((x**2 + 1) ** y, lambda a, b: (a**2 + 1) ** b),
    (2**x * (y**2 + 1) ** sp.Float(0.3), lambda a, b: 2.0**a * (b**2 + 1) ** 0.3),
    ((1 + x**2) ** sp.pi + (1 + y**2) ** sp.Rational(1, 3), lambda a, b: (1 + a**2) ** np.pi + np.cbrt(1 + b**2)),
    (
        sp.Heaviside(x) * y + sp.asin(sp.tanh(y)) + sp.acos(sp.sin(x) / 2),
        lambda a, b: np.heaviside(a, 0.5) * b + np.arcsin(np.tanh(b)) + np.arccos(np.sin(a) / 2),
    ),
    (1 / (x - y) + x**-2, lambda a, b: 1 / (a - b) + a**-2.0),
    (sp.atan2(y, x) + sp.atan2(x, 2 + y**2), lambda a, b: np.arctan2(b, a) + np.arctan2(a, 2 + b**2)),
    ((x - 1) ** 3 * sp.Float(3.0) + x ** sp.Float(3.0), lambda a, b: 3 * (a - 1) ** 3 + a**3),
]


def _random_boxes(rng, n):
    c = rng.uniform(-2.0, 2.0, size=(n, 2))
    w = np.exp(rng.uniform(np.log(1e-9), np.log(1.5), size=(n, 2)))
    w[: n // 10] = 0.0  # some point boxes
    return c - w / 2, c + w / 2


@pytest.mark.parametrize("k", range(len(EXPRESSIONS)))
def test_interval_eval_contains_dense_samples(k):
    """Values at dense samples of each box (corners included) stay in its enclosure."""
    expr, fn = EXPRESSIONS[k]
    rng = np.random.default_rng(100 + k)
    lo, hi = _random_boxes(rng, 60)
    iv = interval_eval(expr, {x: Interval(lo[:, 0], hi[:, 0]), y: Interval(lo[:, 1], hi[:, 1])})
    assert np.shape(iv.lo) == (60,)
    s = rng.random((60, 400, 2))
    s[:, :4] = np.array([[0, 0], [0, 1], [1, 0], [1, 1]])  # corners
    pts = np.clip(lo[:, None, :] + s * (hi - lo)[:, None, :], lo[:, None, :], hi[:, None, :])
    with np.errstate(all="ignore"):
        vals = fn(pts[..., 0], pts[..., 1])
    ok = np.isfinite(vals)
    assert np.all(~ok | (vals >= iv.lo[:, None])), expr
    assert np.all(~ok | (vals <= iv.hi[:, None])), expr


def test_interval_eval_is_tight_on_points():
    """On point boxes away from singularities the enclosure is a few ulps wide."""
    rng = np.random.default_rng(7)
    a = rng.uniform(0.3, 1.7, size=50)
    b = rng.uniform(0.3, 1.7, size=50)
    for expr, fn in EXPRESSIONS[:6] + EXPRESSIONS[9:13]:
        iv = interval_eval(expr, {x: Interval(a, a), y: Interval(b, b)})
        v = fn(a, b)
        assert np.all(iv.lo <= v) and np.all(v <= iv.hi)
        assert np.all(iv.hi - iv.lo <= 1e-12 * np.maximum(1.0, np.abs(v))), expr


def test_interval_eval_constants_and_errors():
    one_third = interval_eval(sp.Rational(1, 3), {})
    assert one_third.lo < 1 / 3 < one_third.hi or one_third.lo <= 1 / 3 <= one_third.hi
    assert float(one_third.lo) < float(one_third.hi)  # 1/3 is not a double: widened
    half = interval_eval(sp.Rational(1, 2), {})
    assert float(half.lo) == float(half.hi) == 0.5  # exact
    p = interval_eval(sp.pi, {})
    assert p.lo < math.pi < p.hi
    with pytest.raises(ValueError, match="gamma"):
        interval_eval(sp.gamma(x), {x: Interval(1.0, 2.0)})
    with pytest.raises(ValueError, match="log"):
        interval_eval(sp.log(x), {x: Interval(-2.0, -1.0)})
    with pytest.raises(ValueError, match="power"):
        interval_eval(sp.sqrt(x), {x: Interval(-2.0, -1.0)})
    with pytest.raises(ValueError, match="symbol"):
        interval_eval(x + y, {x: Interval(0.0, 1.0)})
    with pytest.raises(ValueError, match="DiracDelta"):
        jacobian_interval([sp.sign(x)], [x], [-1.0], [1.0], 4)
    with pytest.raises(ValueError, match="assumptions"):
        jacobian_interval([sp.Symbol("z", positive=True)], [sp.Symbol("z", positive=True)], [-1.0], [1.0], 2)


# --------------------------------------------------------------------------- Jacobians and norms


def test_jacobian_interval_contains_pointwise_jacobians():
    counts = (5, 7)
    J_lo, J_hi = jacobian_interval(PENDULUM_F, [th, om], BOX_LO, BOX_HI, counts)
    assert J_lo.shape == J_hi.shape == (35, 2, 2)
    clo, chi = grid_cells(BOX_LO, BOX_HI, counts)
    rng = np.random.default_rng(3)
    for c in range(35):
        pts = np.clip(clo[c] + rng.random((200, 2)) * (chi[c] - clo[c]), clo[c], chi[c])
        pts = np.vstack([pts, clo[c], chi[c]])
        J = _pendulum_jacobians(pts[:, 0])
        assert np.all(J >= J_lo[c]) and np.all(J <= J_hi[c])
    # cells cover the box: C order, shared faces, exact ends
    assert np.all(clo.min(axis=0) == BOX_LO) and np.all(chi.max(axis=0) == BOX_HI)
    assert clo[1, 1] == chi[0, 1] and clo[7, 0] == chi[0, 0]


def test_norm_bound_sound_and_tight():
    rng = np.random.default_rng(4)
    mid = rng.standard_normal((200, 3, 4))
    rad = rng.uniform(0, 0.3, size=(200, 3, 4))
    lo, hi = mid - rad, mid + rad
    nb = norm_bound(lo, hi)
    for _ in range(30):
        M = lo + rng.random(lo.shape) * (hi - lo)
        assert np.all(np.linalg.norm(M, 2, axis=(1, 2)) <= nb)
    V = np.where(rng.random(lo.shape) < 0.5, lo, hi)  # vertices
    assert np.all(np.linalg.norm(V, 2, axis=(1, 2)) <= nb)
    # point matrices: the 2-norm itself, rounded up
    p = norm_bound(mid, mid)
    exact = np.linalg.norm(mid, 2, axis=(1, 2))
    assert np.all(p >= exact) and np.all(p <= exact * (1 + 1e-11))
    lo[0, 0, 0] = -np.inf
    assert norm_bound(lo, hi)[0] == np.inf


# --------------------------------------------------------------------------- constants


def test_pendulum_constant_input():
    """Pendulum with friction, forward Euler, g = [0, dt]: L_f vs 400 x 400 dense grid."""
    c, t = lipschitz_constants(PENDULUM_F, [[0], [DT]], [th, om], BOX_LO, BOX_HI)
    T, _ = _dense(BOX_LO, BOX_HI)
    dense = float(np.max(np.linalg.norm(_pendulum_jacobians(T), 2, axis=(1, 2))))
    Lf = c["L_f"]
    assert Lf["sound"] >= dense
    assert Lf["sound"] <= 1.01 * dense
    assert Lf["empirical"] <= Lf["sound"]
    assert Lf["empirical"] >= dense * (1 - 1e-6)  # ascent reaches the grid's best
    assert Lf["gap"] < 0.01
    assert c["L_g"]["sound"] == 0.0 and c["L_g"]["empirical"] == 0.0
    assert DT <= c["delta_g"]["sound"] <= DT * (1 + 1e-11)
    assert c["delta_g"]["empirical"] == DT
    assert set(t) == {"L_f", "L_g", "delta_g", "total"}
    assert t["total"] < 5.0
    for v in c.values():
        assert {"sound", "empirical", "gap", "method", "cells"} <= set(v)


def test_pendulum_state_dependent_input():
    """g = [0, dt (1 + cos(theta) / 2)]: delta_g and L_g vs dense grids and difference quotients."""
    gexpr = [[0], [DT * (1 + sp.cos(th) / 2)]]
    c, _ = lipschitz_constants(PENDULUM_F, gexpr, [th, om], BOX_LO, BOX_HI)
    T, W = _dense(BOX_LO, BOX_HI)
    dense_delta = float(np.max(np.abs(DT * (1 + 0.5 * np.cos(T)))))
    assert dense_delta <= c["delta_g"]["sound"] <= 1.01 * dense_delta
    assert c["delta_g"]["empirical"] <= c["delta_g"]["sound"]
    # L_g witness: |dg/dx|_2 = dt/2 |sin theta| on the grid, and difference quotients
    dense_lg = float(np.max(0.5 * DT * np.abs(np.sin(T))))
    Lg = c["L_g"]
    assert Lg["sound"] >= dense_lg and Lg["sound"] <= 1.01 * dense_lg
    assert Lg["empirical"] <= Lg["sound"]
    rng = np.random.default_rng(5)
    P = BOX_LO + rng.random((20000, 2)) * (BOX_HI - BOX_LO)
    Q = np.clip(P + 1e-3 * rng.standard_normal(P.shape), BOX_LO, BOX_HI)
    gq = lambda Z: DT * (1 + 0.5 * np.cos(Z[:, 0]))  # noqa: E731
    ratio = np.abs(gq(P) - gq(Q)) / np.linalg.norm(P - Q, axis=1)
    assert np.max(ratio) <= Lg["sound"]
    # L_f is unchanged by g
    assert c["L_f"]["gap"] < 0.01


def test_two_inputs_lipschitz_g_sound():
    """m = 2: |(g(x) - g(y)) u| <= L_g |x - y| |u| at random x, y, u; L_g* = 0.05 here."""
    gexpr = [[DT * sp.sin(om), sp.Float(0.1)], [DT * (1 + sp.cos(th) / 2), DT * th * om / 10]]
    c, _ = lipschitz_constants(PENDULUM_F, gexpr, [th, om], BOX_LO, BOX_HI)
    Lg = c["L_g"]

    def G(Z):
        t, w = Z[:, 0], Z[:, 1]
        out = np.empty((Z.shape[0], 2, 2))
        out[:, 0, 0] = DT * np.sin(w)
        out[:, 0, 1] = 0.1
        out[:, 1, 0] = DT * (1 + 0.5 * np.cos(t))
        out[:, 1, 1] = DT * t * w / 10
        return out

    rng = np.random.default_rng(6)
    P = BOX_LO + rng.random((20000, 2)) * (BOX_HI - BOX_LO)
    Q = np.clip(P + 10.0 ** rng.uniform(-4, 0, size=(20000, 1)) * rng.standard_normal(P.shape), BOX_LO, BOX_HI)
    dist = np.linalg.norm(P - Q, axis=1)
    keep = dist > 0
    ratio = np.linalg.norm(G(P[keep]) - G(Q[keep]), 2, axis=(1, 2)) / dist[keep]
    assert np.max(ratio) <= Lg["sound"]
    assert Lg["empirical"] <= Lg["sound"]
    assert Lg["empirical"] >= np.max(ratio) * (1 - 1e-3)
    # The witness bound: dg/dtheta at omega = 0 gives 0.05 = L_g*; sound stays within 1%.
    assert Lg["sound"] <= 0.05 * 1.01
    dense_delta = float(np.max(np.linalg.norm(G(np.stack(_dense(BOX_LO, BOX_HI, 200), axis=1)), 2, axis=(1, 2))))
    assert dense_delta <= c["delta_g"]["sound"] <= 1.01 * dense_delta


def test_diagonal_input_map_is_tight():
    """g = diag(a(x), b(x)): L_g* = max(sup |grad a|, sup |grad b|) = 0.1 (bound (c))."""
    gexpr = [[sp.Float(0.1) * sp.sin(x), 0], [0, sp.Float(0.1) * sp.cos(y)]]
    c, _ = lipschitz_constants([x, y], gexpr, [x, y], [-1.0, -2.0], [1.0, 2.0])
    assert 0.1 <= c["L_g"]["sound"] <= 0.1 * 1.01
    assert c["L_g"]["empirical"] <= c["L_g"]["sound"]
    assert c["L_f"]["sound"] >= 1.0 and c["L_f"]["sound"] <= 1.0 + 1e-9


def test_linear_prior_exact():
    rng = np.random.default_rng(8)
    A = rng.standard_normal((3, 3))
    B = rng.standard_normal((3, 2))
    s = sp.symbols("s0:3")
    f = [sum(sp.Float(A[i, j]) * s[j] for j in range(3)) for i in range(3)]
    g = [[sp.Float(B[i, j]) for j in range(2)] for i in range(3)]
    c, _ = lipschitz_constants(f, g, s, -np.ones(3), np.ones(3))
    nA, nB = np.linalg.norm(A, 2), np.linalg.norm(B, 2)
    assert nA <= c["L_f"]["sound"] <= nA * (1 + 1e-9)
    assert abs(c["L_f"]["empirical"] - nA) <= 1e-12 * nA
    assert c["L_g"]["sound"] == 0.0
    assert nB <= c["delta_g"]["sound"] <= nB * (1 + 1e-9)


def test_small_budget_and_fixed_grid_stay_sound():
    f = [x + 0.1 * y, y + 0.1 * (1.0 * (1 - x**2) * y - x)]
    X, Y = _dense([-2, -3], [2, 3])
    J = np.empty((X.size, 2, 2))
    J[:, 0, 0], J[:, 0, 1] = 1.0, 0.1
    J[:, 1, 0] = 0.1 * (-2 * X * Y - 1)
    J[:, 1, 1] = 1 + 0.1 * (1 - X**2)
    dense = float(np.max(np.linalg.norm(J, 2, axis=(1, 2))))
    for kw in ({"budget": 4}, {"cells_per_dim": 3, "budget": 9}, {"cells_per_dim": (2, 5)}, {}):
        c, _ = lipschitz_constants(f, [[0], [0.1]], [x, y], [-2, -3], [2, 3], **kw)
        assert c["L_f"]["sound"] >= dense, kw
        assert c["L_f"]["empirical"] <= c["L_f"]["sound"]
    assert c["L_f"]["sound"] <= 1.01 * dense  # defaults: within 1%


def test_deterministic():
    g = [[0], [DT * (1 + sp.cos(th) / 2)]]
    a, _ = lipschitz_constants(PENDULUM_F, g, [th, om], BOX_LO, BOX_HI, seed=3)
    b, _ = lipschitz_constants(PENDULUM_F, g, [th, om], BOX_LO, BOX_HI, seed=3)
    assert a == b
