"""Design ingredients for a nonlinear control-affine prior ``x+ = f(x) + g(x) u``.

Terminal ingredients (Assumption ``as:stability``) come from the
linearisation ``(A, B)`` at the origin (``f(0) = 0``): ``K`` and ``P`` solve
the DARE with the stage weight ``Q + eps I``, so the linear decrease matrix
``D = A_K^T P A_K - P + Q + K^T R K`` equals ``-eps I``. For the nonlinear
closed loop ``F(x) = f(x) + g(x) K x = A_K x + r(x)``::

    c_f(F(x)) - c_f(x) + c_s(x, K x) = x^T D x + 2 x^T A_K^T P r(x) + r(x)^T P r(x)
                                     <= |x|^2 (-eps + 2 |P A_K| rho + |P| rho^2),

where ``|r(x)| <= rho |x|`` with ``rho = sup |J_F(xi) - A_K|_2`` over a box
containing ``X_f`` (mean value theorem along the segment from 0 to ``x``,
which the box contains). ``rho`` is bounded by interval arithmetic on the
symbolic Jacobian over cells of the box; ``alpha`` is the largest level
(found by bisection) for which the bracket is proven non-positive, and at
most the level where ``K x`` stays in ``U'``. The linear margin ``-eps`` is
re-checked in exact rational arithmetic.

The tube is a Lipschitz-based margin: with ``u = v + K e`` (``v`` the
governor's input) the error ``e = x - x^r`` obeys
``e+ = Phi(x^r + e) - Phi(x^r) + w``, ``Phi(xi) = f(xi) + g(xi) (v + K (xi - x^r))``,
whose Jacobian ``J_f(xi) + sum_j J_{g_j}(xi) u_j + g(xi) K`` (``u`` the input,
in ``U'``) is bounded in the ``P``-norm over ``X x U'`` by ``lam``. If
``lam < 1``, the ellipsoid ``Z = {e^T P e <= r^2}``, ``r = w_P / (1 - lam)``,
``w_P = sup_{w in W'} |w|_P``, is robust positively invariant for the error
while the states stay in ``X`` (which ``X_r = X (-) Z`` ensures) and the
inputs in ``U'`` (``U_r = U' (-) K Z``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla

from .exact import exact_nsd, to_rational
from .interval_arithmetic import grid_cells
from .polytope import HPolytope
from .terminal import TerminalIngredients, alpha_inclusion_exact, decrease_matrix, terminal_alpha


def _interval_matrix(exprs, env):
    """Interval evaluation of a nested list of sympy expressions: (lo, hi) arrays (n_cells, rows, cols)."""
    from .symbolic_interval import interval_eval

    n = max(np.asarray(iv.lo).size for iv in env.values())
    rows, cols = len(exprs), len(exprs[0])
    lo = np.empty((n, rows, cols))
    hi = np.empty((n, rows, cols))
    for i, row in enumerate(exprs):
        for j, e in enumerate(row):
            iv = interval_eval(e, env)
            lo[:, i, j] = np.broadcast_to(np.asarray(iv.lo, float), (n,))
            hi[:, i, j] = np.broadcast_to(np.asarray(iv.hi, float), (n,))
    return lo, hi


def _norm_bound(lo, hi, S=None, S_inv=None) -> float:
    """Sound bound of ``max |S M S^-1|_2`` over the interval matrices ``[lo, hi]`` (midpoint-radius)."""
    mid, rad = 0.5 * (lo + hi), 0.5 * (hi - lo)
    if S is not None:
        mid = S @ mid @ S_inv
        rad = np.abs(S) @ rad @ np.abs(S_inv)
    norms = np.linalg.norm(mid, ord=2, axis=(-2, -1)) + np.sqrt(np.sum(rad**2, axis=(-2, -1)))
    return float(np.max(norms)) * (1 + 1e-12) + 1e-300


def _interval_env(symbols, clo, chi, extra=None):
    from .interval_arithmetic import Interval

    env = {s: Interval(clo[:, i], chi[:, i]) for i, s in enumerate(symbols)}
    env.update(extra or {})
    return env


@dataclass
class NonlinearTerminalProof:
    eps: float
    rho: float
    rho_max: float
    alpha_inputs: float
    alpha: float
    proven: bool
    cells: int

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("eps", "rho", "rho_max", "alpha_inputs", "alpha", "proven", "cells")}


def nonlinear_terminal(prior, Q, R, u_prime, eps_fraction: float = 1.0, cells_per_dim: int | None = None) -> TerminalIngredients:
    """Terminal ``K``, ``Q_f = P`` and a proven ``alpha`` for the nonlinear prior (see the module docstring)."""
    import sympy as sp

    A, B = prior.linearize()
    d, m = B.shape
    Q = np.asarray(Q, float)
    R = np.asarray(R, float)
    lam_min = float(np.linalg.eigvalsh(Q).min())
    eps = eps_fraction * (lam_min if lam_min > 0 else float(np.linalg.eigvalsh(Q).max()))
    P = sla.solve_discrete_are(A, B, Q + eps * np.eye(d), R)
    P = 0.5 * (P + P.T)
    K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    AK = A + B @ K
    # The linear margin, proven exactly: D + eps' I <= 0.
    D = decrease_matrix(A, B, Q, R, K, P)
    eps_p = 0.99 * eps
    lin_ok = exact_nsd(D + to_rational(eps_p * np.eye(d))).holds
    alpha_u = terminal_alpha(K, P, u_prime)
    # Symbolic closed loop F(x) = f(x) + g(x) K x and its Jacobian.
    f, g, syms = prior.sympy()
    Kx = [sum(sp.Float(float(K[j, k])) * syms[k] for k in range(d)) for j in range(m)]
    F = [f[i] + sum(g[i][j] * Kx[j] for j in range(m)) for i in range(d)]
    J = sp.Matrix(F).jacobian(sp.Matrix(syms))
    Jl = [[J[i, k] for k in range(d)] for i in range(d)]
    nPA = float(np.linalg.norm(P @ AK, 2)) * (1 + 1e-12)
    nP = float(np.linalg.norm(P, 2)) * (1 + 1e-12)
    rho_max = (-nPA + math.sqrt(nPA**2 + nP * eps_p)) / nP
    Pinv = np.linalg.inv(P)
    per_dim = cells_per_dim or (16 if d <= 2 else max(2, int(round(4096 ** (1 / d)))))

    def rho_of(alpha: float) -> float:
        half = np.sqrt(alpha * np.diag(Pinv))
        clo, chi = grid_cells(-half, half, per_dim)
        lo, hi = _interval_matrix(Jl, _interval_env(syms, clo, chi))
        return _norm_bound(lo - AK, hi - AK)

    alpha, rho, proven = alpha_u, math.inf, False
    if math.isfinite(alpha_u) and lin_ok:
        rho = rho_of(alpha_u)
        if rho <= rho_max:
            proven = True
        else:
            lo_a, hi_a = alpha_u * 1e-10, alpha_u
            for _ in range(40):
                mid = math.sqrt(lo_a * hi_a)
                r = rho_of(mid)
                if r <= rho_max:
                    lo_a, rho, proven = mid, r, True
                else:
                    hi_a = mid
            alpha = lo_a if proven else alpha_u
    alpha_exact = bool(proven and alpha_inclusion_exact(K, P, u_prime, alpha))
    proof = NonlinearTerminalProof(eps_p, rho, rho_max, alpha_u, alpha, proven and lin_ok, per_dim**d)
    return TerminalIngredients(
        method="linearised dare",
        K=K,
        Q_f=P,
        alpha=alpha,
        decrease_margin=float(np.linalg.eigvalsh(np.asarray(D, float) if D.dtype != object else np.array(D, dtype=float)).max()),
        exact=bool(proven and lin_ok),
        alpha_exact=alpha_exact,
        details={
            "proof": "linear decrease margin checked in exact arithmetic; nonlinear remainder bounded by interval "
                     "arithmetic on the Jacobian of f(x) + g(x) K x over a box containing X_f",
            "nonlinear_decrease": proof.to_dict(),
            "linear_margin_exact": bool(lin_ok),
            "stage_weight_margin": eps,
        },
    )


@dataclass
class EllipsoidTube:
    """``Z = {e : e^T P e <= r^2}``: the Lipschitz-based tube of a nonlinear prior."""

    P: np.ndarray
    r: float
    lam: float
    w_P: float
    method: str = "lipschitz_ellipsoid"
    details: dict = field(default_factory=dict)

    @property
    def dim(self) -> int:
        return self.P.shape[0]

    def support(self, a: np.ndarray):
        a = np.asarray(a, float)
        Pinv = np.linalg.inv(self.P)
        if a.ndim == 1:
            return self.r * math.sqrt(float(a @ Pinv @ a))
        return self.r * np.sqrt(np.einsum("ki,ij,kj->k", a, Pinv, a))

    def outer_polytope(self, n_directions: int | None = None) -> HPolytope:
        d = self.dim
        if d == 2:
            th = np.linspace(0, 2 * np.pi, n_directions or 64, endpoint=False)
            dirs = np.column_stack([np.cos(th), np.sin(th)])
        else:
            dirs = np.vstack([np.eye(d), -np.eye(d)])
        return HPolytope(dirs, self.support(dirs))

    def vertices_2d(self, n_directions: int = 256) -> np.ndarray:
        th = np.linspace(0, 2 * np.pi, n_directions, endpoint=False)
        L = np.linalg.cholesky(np.linalg.inv(self.P))
        return (self.r * L @ np.vstack([np.cos(th), np.sin(th)])).T

    def to_dict(self) -> dict:
        eye = np.eye(self.dim)
        return {"method": self.method, "radius": self.r, "contraction": self.lam, "w_P": self.w_P,
                "half_widths": [float(v) for v in self.support(eye)], **self.details}

    def verification(self) -> dict:
        return {"method": self.method, "condition_holds": bool(self.lam < 1), "contraction": self.lam,
                "note": "RPI by the contraction argument of certificates.nonlinear_design (interval bound of the "
                        "error map's Jacobian in the P-norm over X x U')"}


def lipschitz_tube(prior, P, K, x_min, x_max, u_prime, w_P, cells_per_dim: int | None = None) -> EllipsoidTube:
    """The tube ``Z`` of the module docstring, or one with ``lam >= 1`` (infeasible) if no contraction is proven."""
    import sympy as sp

    from .interval_arithmetic import Interval

    f, g, syms = prior.sympy()
    d, m = len(syms), len(g[0])
    v = sp.symbols(f"v0:{m}", real=True)
    Phi = [f[i] + sum(g[i][j] * v[j] for j in range(m)) for i in range(d)]
    J = sp.Matrix(Phi).jacobian(sp.Matrix(syms))
    gK = sp.Matrix(g) * sp.Matrix(K.tolist())
    M = J + gK
    Ml = [[M[i, k] for k in range(d)] for i in range(d)]
    per_dim = cells_per_dim or (32 if d <= 2 else max(2, int(round(8192 ** (1 / d)))))
    clo, chi = grid_cells(x_min, x_max, per_dim)
    extra = {v[j]: Interval(np.full(len(clo), -float(u_prime[j])), np.full(len(clo), float(u_prime[j]))) for j in range(m)}
    lo, hi = _interval_matrix(Ml, _interval_env(syms, clo, chi, extra))
    S = sla.sqrtm(P).real
    lam = _norm_bound(lo, hi, S, np.linalg.inv(S))
    r = w_P / (1 - lam) if lam < 1 else math.inf
    return EllipsoidTube(P=np.asarray(P, float), r=float(r), lam=float(lam), w_P=float(w_P),
                         details={"cells": int(len(clo))})


def nonlinear_ingredients(name, prior, Q, R, x_min, x_max, bounds, tightening="rpi", state_names=None, input_names=None):
    """The :class:`~certificates.design.Ingredients` of one controller on a nonlinear prior."""
    from .design import DesignError, Ingredients, tube_sets
    from .tightening import MatchedBox

    u_prime = np.asarray(bounds.u_prime, float)
    if np.any(u_prime <= 0):
        i = int(np.argmin(u_prime))
        raise DesignError(
            f"U' is empty for {name}: u_max[{i}] - W_bar_{i} sigma = {u_prime[i]:.4g} <= 0; lower adaptive.W_bar or raise constraints.u_max"
        )
    term = nonlinear_terminal(prior, Q, R, u_prime)
    notes = ["terminal ingredients from the linearisation at the origin; alpha proven for the nonlinear prior by "
             "interval arithmetic (see terminal.details)"]
    radius = bounds.ua_max_i + bounds.h_bound
    P = term.Q_f
    W = None
    if isinstance(tightening, dict) or tightening == "none":
        from .design import build_ingredients as _linear  # margins and none are the same as for a linear prior

        lin = _linear(name, *prior.linearize(), Q, R, x_min, x_max, bounds, terminal="dare", tightening=tightening)
        lin.terminal = term
        lin.notes = notes + lin.notes
        return lin
    if prior.constant_g:
        W = MatchedBox(prior.g(np.zeros(prior.d)), radius)
        w_P = W.max_norm_after(np.eye(prior.d), P)
    else:
        w_P = float(np.linalg.norm(sla.sqrtm(P).real, 2)) * bounds.delta_g * float(np.linalg.norm(radius))
    Z = lipschitz_tube(prior, P, term.K, x_min, x_max, u_prime, w_P)
    no_tube = (f"the error map is not proven contractive in the P-norm over X x U' (contraction bound "
               f"{Z.lam:.4g} >= 1): no Lipschitz tube") if Z.lam >= 1 else None
    x_t, u_t, feasible, reason, (lo, hi, U_r) = tube_sets(name, None if no_tube else Z, x_min, x_max, u_prime, term.K,
                                                          notes, state_names, input_names, reason=no_tube)
    return Ingredients(
        name=name, bounds=bounds, u_prime=u_prime, terminal=term, W=W, Z=Z, x_tight=x_t, u_tight=u_t,
        X_r_lo=np.asarray(lo, float), X_r_hi=np.asarray(hi, float), U_r=np.asarray(U_r, float),
        tightening="lipschitz", tightening_feasible=feasible, tightening_reason=reason, notes=notes,
    )
