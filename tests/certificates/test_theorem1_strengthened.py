"""Theorem 1 with Young's inequality at its best eps: the algebra (sympy) and the certificate's numbers."""

from __future__ import annotations

import math

import mpmath
import pytest
import sympy as sp

from certificates.certificate import _theorem1_strengthened
from certificates.conditions import CERTIFIED, REFUTED
from certificates.constants import Constant

g, eps, a, b = sp.symbols("gamma epsilon a b", positive=True)
c1, c3, dg, sigma, m, theta, beta, x4 = sp.symbols("c1 c3hat deltaghat sigma m theta beta x4", positive=True)


def test_young_inequality_is_a_square():
    """(1 + eps) a^2 + (1 + 1/eps) b^2 - (a + b)^2 = (sqrt(eps) a - b / sqrt(eps))^2 >= 0."""
    diff = (1 + eps) * a**2 + (1 + 1 / eps) * b**2 - (a + b) ** 2
    assert sp.simplify(diff - (sp.sqrt(eps) * a - b / sp.sqrt(eps)) ** 2) == 0
    # eps = 1 is the paper's (a + b)^2 <= 2 a^2 + 2 b^2.
    assert sp.simplify(diff.subs(eps, 1) - (2 * a**2 + 2 * b**2 - (a + b) ** 2)) == 0


def test_best_eps_and_the_bound_it_gives():
    """beta^2 < c1^2 m^2 (1-theta) f(eps) / (sigma c3 dg)^2 with f = (1 - (1+eps) gamma^2) / (1 + 1/eps)."""
    f = (1 - (1 + eps) * g**2) / (1 + 1 / eps)
    crit = sp.solve(sp.diff(f, eps), eps)
    assert any(sp.simplify(r - (1 / g - 1)) == 0 for r in crit)
    best = sp.simplify(f.subs(eps, 1 / g - 1))
    assert sp.simplify(best - (1 - g) ** 2) == 0
    # A maximum: the second derivative is negative there (gamma in (0, 1)).
    second = sp.simplify(sp.diff(f, eps, 2).subs(eps, 1 / g - 1))
    for gv in (sp.Rational(1, 10), sp.Rational(1, 2), sp.Rational(98, 100)):
        assert second.subs(g, gv) < 0
    # The paper's (eps = 1): f = (1 - 2 gamma^2) / 2; equal at gamma = 1/2, never larger.
    paper = f.subs(eps, 1)
    assert sp.simplify(paper - (1 - 2 * g**2) / 2) == 0
    assert sp.simplify(best.subs(g, sp.Rational(1, 2)) - paper.subs(g, sp.Rational(1, 2))) == 0
    assert sp.simplify(best - paper - (2 * g - 1) ** 2 / 2) == 0


def test_the_lyapunov_decrease_closes():
    """With a0 = (1 + 1/eps)(c3 dg sigma)^2/(1 - theta) the u~ terms cancel and eta > 0 is the beta bound."""
    a0 = (1 + 1 / eps) * (c3 * dg * sigma) ** 2 / (1 - theta)
    u2 = sp.symbols("u2", positive=True)  # |u~|^2
    cancel = (1 + 1 / eps) * c3**2 * dg**2 * u2 - a0 * (1 - theta) / sigma**2 * u2
    assert sp.simplify(cancel) == 0
    eta = (1 - (1 + eps) * g**2) * c1**2 - a0 * (beta / m) ** 2
    eta_best = sp.simplify(eta.subs(eps, 1 / g - 1))
    bound = c1 * m * sp.sqrt(1 - theta) * (1 - g) / (sigma * c3 * dg)
    # eta = 0 exactly at beta = bound, and eta decreases in beta.
    assert sp.simplify(eta_best.subs(beta, bound)) == 0
    assert sp.simplify(sp.diff(eta_best, beta) + 2 * a0.subs(eps, 1 / g - 1) * beta / m**2) == 0
    # At gamma = 1/2 the bound is the paper's c1 m/(sqrt 2 sigma c3 dg) sqrt((1 - 2 gamma^2)(1 - theta)).
    paper = c1 * m / (sp.sqrt(2) * sigma * c3 * dg) * sp.sqrt((1 - 2 * g**2) * (1 - theta))
    assert sp.simplify((bound - paper).subs(g, sp.Rational(1, 2))) == 0


def _consts(gamma: float, beta_emp: float | None = None) -> dict[str, Constant]:
    vals = {"c1": 1.3, "m": 1.0, "sigma": 2.0, "c3_hat": 4.5, "delta_g_hat": 0.05, "theta": 0.5}
    out = {k: Constant(v, v, None, "test") for k, v in vals.items()}
    out["gamma"] = Constant(gamma, gamma * 0.999, None, "test")
    out["beta"] = Constant(None, beta_emp, None, "test")
    return out


def _paper_parts(verdict=CERTIFIED) -> dict:
    part = {"verdict": verdict, "lhs": 0.0, "rhs": 1.0, "margin": 1.0}
    return {k: dict(part) for k in ("proposition1_condition", "assumption1", "assumption2", "assumption3")}


@pytest.mark.parametrize("gamma", [0.3, 0.5, 0.8, 0.98])
def test_rhs_matches_an_independent_evaluation(gamma):
    out = _theorem1_strengthened(_consts(gamma), set(), _paper_parts())
    beta = out["sub_conditions"]["beta"]
    mpmath.mp.dps = 40
    expect = (mpmath.mpf(1.3) * 1 * mpmath.sqrt(1 - mpmath.mpf(0.5)) * (1 - mpmath.mpf(gamma))
              / (mpmath.mpf(2.0) * mpmath.mpf(4.5) * mpmath.mpf(0.05)))
    # The sound side is a lower end of the rhs: below the exact value, by rounding only.
    assert beta["sound"]["rhs"] <= float(expect) and beta["sound"]["rhs"] == pytest.approx(float(expect), rel=1e-14)
    assert out["sub_conditions"]["gamma_below_1"]["verdict"] == CERTIFIED


def test_gamma_at_or_above_one_refutes_and_a_small_beta_is_judged():
    out = _theorem1_strengthened(_consts(1.02), set(), _paper_parts())
    assert out["sub_conditions"]["gamma_below_1"]["verdict"] == REFUTED and out["verdict"] == REFUTED
    assert out["sub_conditions"]["beta"]["sound"]["rhs"] == -math.inf
    # gamma = 0.9 with the paper's parts certified: the paper's gamma^2 < 1/2 fails; here only beta decides
    # (no sound beta exists, so at best inconclusive, and an empirical beta above the bound refutes).
    ok = _theorem1_strengthened(_consts(0.9, beta_emp=1e-6), set(), _paper_parts())
    assert ok["sub_conditions"]["beta"]["empirical"]["holds"] is True and ok["verdict"] != REFUTED
    big = _theorem1_strengthened(_consts(0.9, beta_emp=10.0), set(), _paper_parts())
    assert big["sub_conditions"]["beta"]["verdict"] == REFUTED and big["verdict"] == REFUTED
