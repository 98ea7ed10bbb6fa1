"""Design ingredients for a nonlinear control-affine prior ``x+ = f(x) + g(x) u``.

Terminal ingredients (Assumption ``as:stability``) come from the
linearisation ``(A, B)`` at the origin: ``K`` and ``P`` solve the DARE with
the stage weight ``Q + eps I``, so the linear decrease matrix ``D = A_K^T P
A_K - P + Q + K^T R K`` is about ``-eps I``; ``A_K = A + B K`` is taken
EXACTLY (rationals from the float ``A``, ``B``, ``K``).  For the nonlinear
closed loop ``F(x) = f(x) + g(x) K x = A_K x + r(x)``::

    c_f(F(x)) - c_f(x) + c_s(x, K x) = x^T D x + 2 x^T A_K^T P r(x) + r(x)^T P r(x)
                                     <= |x|^2 (-eps' + 2 |P A_K| rho + |P| rho^2),

where ``D + eps' I <= 0`` (proven exactly) and ``|r(x)| <= rho |x|``.  The
latter needs ``r(0) = f(0) = 0`` EXACTLY (checked symbolically: each
``f_i`` with the states replaced by 0 is the number 0; otherwise nothing is
proven) and ``f``, ``g`` continuous on the box (so that ``r(x) = int_0^1
(J_F(t x) - A_K) x dt`` holds with the formal Jacobian almost everywhere on
the segment): then ``rho = sup |J_F - A_K|_2`` over a box containing
``X_f`` and the segment from 0 to ``x``.  Each step is proven:

* the box ``|x_i| <= h_i`` contains ``X_f = {x^T P x <= alpha}``: ``h_i =
  sqrt(alpha) h1_i`` rounded up, ``h1_i^2 >= (P^-1)_ii`` proven by the
  exact Schur test ``[[h1_i^2, e_i^T], [e_i, P]] >= 0``
  (:func:`certificates.matrix_bounds.ellipsoid_halfwidths_upper`);
* ``J_F = J_f + sum_j J_{g_j} (K x)_j + g K`` is enclosed on a grid of
  cells of that box by interval arithmetic: the symbolic pieces ``J_f``,
  ``J_{g_j}``, ``g`` (Floats made exact before differentiation) by
  ``interval_matrix``, their combination with ``K`` and ``x`` by
  outward-rounded interval products and sums, and the exact ``A_K``
  (enclosed by the floats just below and above each rational entry) is
  subtracted outward;
* ``rho`` is the max over cells of the proven
  :func:`certificates.matrix_bounds.interval_norm_upper`;
* ``|P A_K|_2`` and ``|P|_2`` are proven upper bounds
  (:func:`certificates.verified.norm2_upper` of the exact ``P A_K``,
  :func:`certificates.verified.lambda_max_upper`), and the final
  inequality ``-eps' + 2 |P A_K| rho + |P| rho^2 <= 0`` is decided in exact
  rational arithmetic.

``alpha`` is the largest level found by bisection for which this chain
goes through, and at most the level where ``K x`` stays in ``U'``
(``terminal_alpha``, inclusion proven exactly by
``alpha_inclusion_exact``).  ``Q_f = P > 0`` is proven exactly as well.

The tube is a Lipschitz-based margin: with ``u = v + K e`` (``v`` the
governor's input) the error ``e = x - x^r`` obeys
``e+ = Phi(x^r + e) - Phi(x^r) + w``, ``Phi(xi) = f(xi) + g(xi) (v + K (xi - x^r))``,
whose Jacobian ``M(xi, u) = J_f(xi) + sum_j J_{g_j}(xi) u_j + g(xi) K`` (``u``
the input on the segment, in ``U'``) is bounded in the norm ``|e|_S = |S
e|_2`` of a float upper-triangular ``S`` (the float Cholesky factor of
``P``, ``S^T S ~ P``) over ``X x U'`` by ``lam >= sup |S M S^-1|_2``: ``S^-1``
is the EXACT inverse of ``S`` (rationals, enclosed by floats), ``S M S^-1``
is enclosed by outward-rounded interval products on cells of ``X``, and its
norm by the proven ``interval_norm_upper``.  ``w_S >= sup_{x in X, |v_i| <=
radius_i} |S g(x) v|_2`` (the maximum over ``v`` is at a vertex of the box;
``g`` enclosed on the cells, products outward, norms rounded up).  If ``lam
< 1``, the set ``Z = {e : |S e|_2 <= r}``, ``r >= w_S / (1 - lam)`` (exact
quotient rounded up), is robust positively invariant for the error while
the states stay in ``X`` (which ``X_r = X (-) Z`` ensures) and the inputs
in ``U'`` (``U_r = U' (-) K Z``): ``|S e+| <= lam |S e| + w_S <= lam r +
w_S <= r``.  :meth:`EllipsoidTube.support_upper` gives proven upper bounds
of its support function.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np
import scipy.linalg as sla

from .exact import exact_nsd, exact_psd, rational_matmul, rational_symmetric_part, to_rational
from .interval_arithmetic import grid_cells
from .matrix_bounds import (
    ellipsoid_halfwidths_upper,
    enclose_rational,
    exact_triangular_inverse,
    interval_add,
    interval_matmul,
    interval_mul,
    interval_norm_estimate,
    interval_norm_upper,
    interval_vector_norm_upper,
)
from .polytope import HPolytope
from .rounding import float_down, float_up, sqrt_down, sqrt_up
from .terminal import TerminalIngredients, alpha_inclusion_exact, decrease_matrix, terminal_alpha
from .verified import ProofFailed, lambda_max_upper, norm2_upper

# --------------------------------------------------------------------------- symbolic pieces


@dataclass
class _Pieces:
    """The prior's sympy pieces, Floats made exact: ``f``, ``g``, ``J_f``, ``J_{g_j}`` and their flat list."""

    syms: tuple
    f: list
    g: list
    d: int
    m: int
    flat: list  # J_f (d*d, row major), J_g (m*d*d: [j][i][k] = d g_ij / d x_k), g (d*m, row major)


def _pieces(prior) -> _Pieces:
    import sympy as sp

    from .nonlinear import exact_numbers

    f, g, syms = prior.sympy()
    f = [exact_numbers(e) for e in f]
    g = [[exact_numbers(e) for e in row] for row in g]
    d, m = len(syms), len(g[0])
    Jf = [sp.diff(f[i], syms[k]) for i in range(d) for k in range(d)]
    Jg = [sp.diff(g[i][j], syms[k]) for j in range(m) for i in range(d) for k in range(d)]
    G = [g[i][j] for i in range(d) for j in range(m)]
    return _Pieces(tuple(syms), f, g, d, m, Jf + Jg + G)


def _enclose_pieces(pc: _Pieces, clo: np.ndarray, chi: np.ndarray):
    """Enclosures on cells: ``(Jf_lo, Jf_hi)`` ``(n, d, d)``, ``(Jg_lo, Jg_hi)`` ``(n, m, d, d)``, ``(G_lo, G_hi)`` ``(n, d, m)``."""
    from .symbolic_interval import interval_matrix

    n, d, m = clo.shape[0], pc.d, pc.m
    lo, hi = interval_matrix([pc.flat], pc.syms, clo, chi)
    lo, hi = lo[:, 0, :], hi[:, 0, :]
    a, b = d * d, d * d + m * d * d
    return ((lo[:, :a].reshape(n, d, d), hi[:, :a].reshape(n, d, d)),
            (lo[:, a:b].reshape(n, m, d, d), hi[:, a:b].reshape(n, m, d, d)),
            (lo[:, b:].reshape(n, d, m), hi[:, b:].reshape(n, d, m)))


def _jacobian_enclosure(pc: _Pieces, clo, chi, K, c_lo, c_hi):
    """Enclosure of ``J_f + sum_j J_{g_j} c_j + g K`` on the cells, with ``c_j`` in ``[c_lo, c_hi]`` (``(n, m)``).

    Also returns the enclosure of ``g``.
    """
    (flo, fhi), (jlo, jhi), (glo, ghi) = _enclose_pieces(pc, clo, chi)
    lo, hi = flo, fhi
    for j in range(pc.m):
        plo, phi = interval_mul(jlo[:, j], jhi[:, j], c_lo[:, j, None, None], c_hi[:, j, None, None])
        lo, hi = interval_add(lo, hi, plo, phi)
    K = np.asarray(K, float)
    gk_lo, gk_hi = interval_matmul(glo, ghi, K, K)
    lo, hi = interval_add(lo, hi, gk_lo, gk_hi)
    return (lo, hi), (glo, ghi)


def _continuity(pc: _Pieces, lo, hi) -> list[str]:
    from .nonlinear import continuity_problems

    return continuity_problems(list(pc.f) + [e for row in pc.g for e in row], pc.syms, lo, hi)


def _equilibrium_problems(pc: _Pieces) -> list[str]:
    """Entries of ``f(0)`` that are not exactly 0 (symbolic substitution, Floats exact)."""
    import sympy as sp

    zero = {s: sp.Integer(0) for s in pc.syms}
    bad = []
    for i, e in enumerate(pc.f):
        v = e.subs(zero)
        if v == 0:
            continue
        try:
            if sp.simplify(v) == 0:
                continue
        except Exception:  # noqa: BLE001 (simplify can fail on odd expressions: then not proven)
            pass
        bad.append(f"f_{i}(0) = {v}")
    return bad


# --------------------------------------------------------------------------- terminal


@dataclass
class NonlinearTerminalProof:
    eps: float
    rho: float
    rho_max: float
    alpha_inputs: float
    alpha: float
    proven: bool
    cells: int
    norm_PAK: float = math.nan
    norm_P: float = math.nan
    reason: str | None = None
    box_halfwidths: list | None = None

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("eps", "rho", "rho_max", "alpha_inputs", "alpha", "proven", "cells",
                                              "norm_PAK", "norm_P", "reason", "box_halfwidths")}


def nonlinear_terminal(prior, Q, R, u_prime, eps_fraction: float = 1.0, cells_per_dim: int | None = None) -> TerminalIngredients:
    """Terminal ``K``, ``Q_f = P`` and a proven ``alpha`` for the nonlinear prior (see the module docstring)."""
    A, B = prior.linearize()
    d, m = B.shape
    Q = np.asarray(Q, float)
    R = np.asarray(R, float)
    lam_min = float(np.linalg.eigvalsh(Q).min())
    eps = eps_fraction * (lam_min if lam_min > 0 else float(np.linalg.eigvalsh(Q).max()))
    P = sla.solve_discrete_are(A, B, Q + eps * np.eye(d), R)
    P = 0.5 * (P + P.T)
    K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    # The linear margin, proven exactly: D + eps' I <= 0, and P > 0.
    D = decrease_matrix(A, B, Q, R, K, P)
    eps_p = 0.99 * eps
    lin_ok = bool(exact_nsd(D + to_rational(eps_p * np.eye(d))).holds)
    P_pd = bool(exact_psd(rational_symmetric_part(P), strict=True).holds)
    alpha_u = terminal_alpha(K, P, u_prime)
    AKq = to_rational(A) + rational_matmul(B, K)  # exact A + B K
    ak_lo, ak_hi = enclose_rational(AKq)
    pc = _pieces(prior)
    per_dim = cells_per_dim or (16 if d <= 2 else max(2, int(round(4096 ** (1 / d)))))
    reasons: list[str] = []
    if not lin_ok:
        reasons.append("the linear margin D + eps' I <= 0 is not proven exactly")
    if not P_pd:
        reasons.append("P > 0 is not proven exactly")
    eq_bad = _equilibrium_problems(pc)
    if eq_bad:
        reasons.append("the origin is not exactly an equilibrium of the prior (" + "; ".join(eq_bad)
                       + "): r(0) = f(0) != 0, the remainder bound |r(x)| <= rho |x| fails at x = 0")
    nPA = nP = math.nan
    rho_max = math.nan
    h1 = None
    if not reasons:
        try:
            nPA = norm2_upper(rational_matmul(P, AKq))
            nP = lambda_max_upper(rational_symmetric_part(P))
            h1 = ellipsoid_halfwidths_upper(P, 1.0)
        except (ProofFailed, ArithmeticError, ValueError) as exc:
            reasons.append(f"a norm or box bound was not proven ({exc})")
    if not reasons and not math.isfinite(alpha_u):
        reasons.append("no input limit on X_f (K = 0): alpha is unbounded, not bisected")
    if not reasons:
        box = _box(h1, alpha_u)
        problems = _continuity(pc, -box, box)
        if problems:
            reasons.append("f or g is not proven continuous on the box around X_f (" + "; ".join(problems[:3]) + ")")
    eps_q, nPA_q, nP_q = Fraction(eps_p), Fraction(nPA) if not reasons else 0, Fraction(nP) if not reasons else 1
    if not reasons:
        rho_max = float_down((-nPA_q + Fraction(sqrt_down(nPA_q**2 + nP_q * eps_q))) / nP_q)

    def decrease_ok(rho: float) -> bool:
        if not math.isfinite(rho):
            return False
        r = Fraction(rho)
        return -eps_q + 2 * nPA_q * r + nP_q * r * r <= 0

    def rho_of(alpha: float, proven_norms: bool = True) -> float:
        """``rho`` on the box of ``X_f(alpha)``: proven, or (``proven_norms=False``) its float estimate for steering."""
        half = _box(h1, alpha)
        clo, chi = grid_cells(-half, half, per_dim)
        try:
            kx_lo, kx_hi = interval_matmul(K, K, clo[:, :, None], chi[:, :, None])  # (n, m, 1): K x on the cells
            (lo, hi), _ = _jacobian_enclosure(pc, clo, chi, K, kx_lo[:, :, 0], kx_hi[:, :, 0])
        except ValueError:
            return math.inf
        lo, hi = interval_add(lo, hi, -ak_hi, -ak_lo)  # J_F - A_K, outward
        bound = interval_norm_upper if proven_norms else interval_norm_estimate
        return float(np.max(bound(lo, hi)))

    alpha, rho, proven = alpha_u, math.inf, False
    if not reasons:
        rho = rho_of(alpha_u)
        if decrease_ok(rho):
            proven = True
        else:
            # Bisection steered by the float estimate of rho (with a relative safety of 1e-12); the level it
            # ends on, and only that, is then proven (rigorous rho, exact decision), stepping down if needed.
            lo_a, hi_a, found = alpha_u * 1e-10, alpha_u, False
            for _ in range(40):
                mid = math.sqrt(lo_a * hi_a)
                r = rho_of(mid, proven_norms=False)
                if math.isfinite(r) and decrease_ok(r * (1 + 1e-12)):
                    lo_a, found = mid, True
                else:
                    hi_a = mid
            base = lo_a if found else alpha_u * 1e-10
            for shrink in (0.0, 1e-10, 1e-8, 1e-6, 1e-4, 1e-2, 0.5, 0.9):
                cand = base * (1 - shrink)
                r = rho_of(cand)
                if decrease_ok(r):
                    alpha, rho, proven = cand, r, True
                    break
            if not proven:
                reasons.append("the nonlinear remainder is not proven small enough on the levels tried (down to "
                               f"{cand:.3g})")
    alpha_exact = bool(proven and alpha_inclusion_exact(K, P, u_prime, alpha))
    reason = "; ".join(reasons) or None
    box_h = [float(v) for v in _box(h1, alpha)] if (proven and h1 is not None) else None
    proof = NonlinearTerminalProof(eps_p, rho, rho_max, alpha_u, alpha, proven, per_dim**d, nPA, nP, reason, box_h)
    Df = np.array(D, dtype=float) if getattr(D, "dtype", None) == object else np.asarray(D, float)
    return TerminalIngredients(
        method="linearised dare",
        K=K,
        Q_f=P,
        alpha=alpha,
        decrease_margin=float(np.linalg.eigvalsh(Df).max()),
        exact=bool(proven),
        alpha_exact=alpha_exact,
        details={
            "proof": "linear decrease margin D + eps' I <= 0 and P > 0 checked in exact arithmetic; f(0) = 0 checked "
                     "symbolically; nonlinear remainder |r(x)| <= rho |x| by interval arithmetic on the Jacobian of "
                     "f(x) + g(x) K x minus the exact A + B K over a box proven to contain X_f (exact Schur test); "
                     "proven upper bounds of |P A_K|_2 and |P|_2; -eps' + 2 |P A_K| rho + |P| rho^2 <= 0 decided "
                     "exactly",
            "nonlinear_decrease": proof.to_dict(),
            "linear_margin_exact": lin_ok,
            "equilibrium_exact": not eq_bad,
            "stage_weight_margin": eps,
            **({"not_proven": reason} if reason else {}),
        },
    )


def _box(h1, alpha: float) -> np.ndarray:
    """Half-widths ``>= sqrt(alpha) h1`` (rounded up): the box contains ``{x^T P x <= alpha}``."""
    s = Fraction(sqrt_up(Fraction(alpha)))
    return np.array([float_up(s * Fraction(float(v))) for v in h1])


# --------------------------------------------------------------------------- tube


@dataclass
class EllipsoidTube:
    """``Z = {e : |S e|_2 <= r}``: the Lipschitz-based tube of a nonlinear prior.

    ``S`` (upper triangular, float) defines the set; ``P`` is the float
    ``S^T S`` (rounded, for display and sampling: ``Z`` is ``{e^T P e <=
    r^2}`` up to that rounding).  A tube built without ``S`` is exactly
    ``{e : e^T P e <= r^2}``.  ``w_P`` is the proven ``sup |S w|_2`` over the
    disturbances, ``lam`` the proven contraction bound.
    """

    P: np.ndarray
    r: float
    lam: float
    w_P: float
    method: str = "lipschitz_ellipsoid"
    details: dict = field(default_factory=dict)
    S: np.ndarray | None = None
    _exact_cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    @property
    def dim(self) -> int:
        return self.P.shape[0]

    def _inverse_gram(self):
        """Exact rational ``G^-1`` of the exact shape matrix ``G`` (``S^T S``, or ``P`` without ``S``)."""
        if "Ginv" not in self._exact_cache:
            if self.S is not None:
                Si = exact_triangular_inverse(self.S)
                self._exact_cache["Ginv"] = rational_matmul(Si, Si.T)  # (S^T S)^-1 = S^-1 S^-T
            else:
                self._exact_cache["Ginv"] = _exact_inverse(rational_symmetric_part(self.P))
        return self._exact_cache["Ginv"]

    def support_upper(self, a):
        """A proven upper bound of ``h_Z(a) = sup_{e in Z} a^T e = r sqrt(a^T G^-1 a)`` (``G = S^T S``).

        ``a`` of shape ``(k, d)`` gives ``(k,)``, of shape ``(d,)`` a float.
        ``a^T G^-1 a`` is computed exactly (rationals), its square root and
        the product with ``r`` rounded up.  ``a = 0`` gives 0; ``r = inf``
        gives ``inf`` for every other ``a``.
        """
        a = np.asarray(a, float)
        single = a.ndim == 1
        A = np.atleast_2d(a)
        if A.shape[1] != self.dim:
            raise ValueError(f"directions need {self.dim} entries, got shape {a.shape}")
        Gi = self._inverse_gram()
        out = np.empty(A.shape[0])
        for k, row in enumerate(A):
            if not np.all(np.isfinite(row)):
                raise ValueError("directions must be finite")
            aq = to_rational(row)
            q = sum((aq[i] * Gi[i, j] * aq[j] for i in range(self.dim) for j in range(self.dim)), Fraction(0))
            if q == 0:
                out[k] = 0.0
            elif not math.isfinite(self.r):
                out[k] = math.inf
            else:
                out[k] = float_up(Fraction(self.r) * Fraction(sqrt_up(q)))
        return float(out[0]) if single else out

    def support(self, a):
        """The support function as used by the tightening: the proven upper bound :meth:`support_upper`."""
        return self.support_upper(a)

    def outer_polytope(self, n_directions: int | None = None) -> HPolytope:
        d = self.dim
        if d == 2:
            th = np.linspace(0, 2 * np.pi, n_directions or 64, endpoint=False)
            dirs = np.column_stack([np.cos(th), np.sin(th)])
        else:
            dirs = np.vstack([np.eye(d), -np.eye(d)])
        return HPolytope(dirs, self.support_upper(dirs))

    def vertices_2d(self, n_directions: int = 256) -> np.ndarray:
        th = np.linspace(0, 2 * np.pi, n_directions, endpoint=False)
        circle = np.vstack([np.cos(th), np.sin(th)])
        if self.S is not None:
            return (self.r * np.linalg.solve(self.S, circle)).T
        L = np.linalg.cholesky(np.linalg.inv(self.P))
        return (self.r * L @ circle).T

    def to_dict(self) -> dict:
        eye = np.eye(self.dim)
        out = {"method": self.method, "radius": self.r, "contraction": self.lam, "w_P": self.w_P,
               "half_widths": [float(v) for v in self.support_upper(eye)], **self.details}
        if self.S is not None:
            out["S"] = np.asarray(self.S, float).tolist()
            out["set"] = "Z = {e : |S e|_2 <= radius} (S upper triangular, S^T S ~ P)"
        return out

    def verification(self) -> dict:
        return {"method": self.method, "condition_holds": bool(self.lam < 1), "contraction": self.lam,
                "note": "RPI by the contraction argument of certificates.nonlinear_design: lam >= sup |S M S^-1|_2 "
                        "(M the error map's Jacobian over X x U', S^-1 exact, interval products outward, proven "
                        "norms), w_P >= sup |S w|_2, radius >= w_P / (1 - lam) rounded up"}


def _exact_inverse(Gq: np.ndarray) -> np.ndarray:
    """Exact inverse of a nonsingular rational matrix (Gauss-Jordan on Fractions)."""
    n = Gq.shape[0]
    Mx = [[Fraction(Gq[i, j]) for j in range(n)] + [Fraction(int(i == j)) for j in range(n)] for i in range(n)]
    for c in range(n):
        piv = next((r for r in range(c, n) if Mx[r][c] != 0), None)
        if piv is None:
            raise ValueError("singular matrix")
        Mx[c], Mx[piv] = Mx[piv], Mx[c]
        pv = Mx[c][c]
        Mx[c] = [v / pv for v in Mx[c]]
        for r in range(n):
            if r != c and Mx[r][c] != 0:
                fac = Mx[r][c]
                Mx[r] = [a - fac * b for a, b in zip(Mx[r], Mx[c])]
    out = np.empty((n, n), dtype=object)
    for i in range(n):
        for j in range(n):
            out[i, j] = Mx[i][n + j]
    return out


def _box_corners(radius: np.ndarray) -> np.ndarray:
    m = radius.size
    if m > 12:
        raise ValueError(f"refusing to enumerate 2^{m} corners (m <= 12)")
    return np.array(list(itertools.product((-1.0, 1.0), repeat=m))).reshape(-1, m) * radius


def lipschitz_tube(prior, P, K, x_min, x_max, u_prime, radius, cells_per_dim: int | None = None) -> EllipsoidTube:
    """The tube ``Z`` of the module docstring, or one with ``lam = inf`` or ``>= 1`` (no tube) if no contraction is proven.

    ``radius`` (``(m,)``): the disturbance is ``w = g(x) v`` with ``|v_i| <=
    radius_i`` (upper bounds of ``u^a_max_i + sup|h_i|``) and ``x`` in ``X``.
    """
    x_min, x_max = np.asarray(x_min, float), np.asarray(x_max, float)
    u_prime = np.asarray(u_prime, float).reshape(-1)
    radius = np.asarray(radius, float).reshape(-1)
    K = np.atleast_2d(np.asarray(K, float))
    pc = _pieces(prior)
    d, m = pc.d, pc.m
    S = np.linalg.cholesky(np.asarray(P, float)).T  # upper triangular, S^T S ~ P
    per_dim = cells_per_dim or (32 if d <= 2 else max(2, int(round(8192 ** (1 / d)))))
    clo, chi = grid_cells(x_min, x_max, per_dim)
    details: dict = {"cells": int(len(clo))}
    P_S = S.T @ S
    problems = _continuity(pc, x_min, x_max)
    if problems:
        details["not_proven"] = "f or g is not proven continuous on X (" + "; ".join(problems[:3]) + "): no contraction bound"
        return EllipsoidTube(P=P_S, r=math.inf, lam=math.inf, w_P=math.inf, details=details, S=S)
    n = len(clo)
    c_lo = np.broadcast_to(-u_prime, (n, m))
    c_hi = np.broadcast_to(u_prime, (n, m))
    try:
        (mlo, mhi), (glo, ghi) = _jacobian_enclosure(pc, clo, chi, K, c_lo, c_hi)
    except ValueError as exc:
        details["not_proven"] = f"the interval enclosure of the error map's Jacobian failed ({exc})"
        return EllipsoidTube(P=P_S, r=math.inf, lam=math.inf, w_P=math.inf, details=details, S=S)
    si_lo, si_hi = enclose_rational(exact_triangular_inverse(S))
    smlo, smhi = interval_matmul(S, S, mlo, mhi)
    tlo, thi = interval_matmul(smlo, smhi, si_lo, si_hi)
    lam = float(np.max(interval_norm_upper(tlo, thi)))
    # w_S >= sup over cells and vertices v of |S g(x) v|_2.
    sglo, sghi = interval_matmul(S, S, glo, ghi)  # (n, d, m)
    w_S = 0.0
    for v in _box_corners(radius):
        ylo, yhi = interval_matmul(sglo, sghi, v[:, None], v[:, None])  # (n, d, 1)
        w_S = max(w_S, float(np.max(interval_vector_norm_upper(ylo[..., 0], yhi[..., 0]))))
    if lam < 1 and math.isfinite(w_S):
        r = float_up(Fraction(w_S) / (1 - Fraction(lam)))
    else:
        r = math.inf
    return EllipsoidTube(P=P_S, r=r, lam=lam, w_P=w_S, details=details, S=S)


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
    ua, hb = np.broadcast_arrays(np.asarray(bounds.ua_max_i, float), np.asarray(bounds.h_bound, float))
    radius = np.array([float_up(Fraction(float(a)) + Fraction(float(b))) for a, b in zip(ua.ravel(), hb.ravel())])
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
    Z = lipschitz_tube(prior, P, term.K, x_min, x_max, u_prime, radius)
    no_tube = None
    if not Z.lam < 1:
        no_tube = (f"the error map is not proven contractive in the P-norm over X x U' (contraction bound "
                   f"{Z.lam:.4g} >= 1): no Lipschitz tube")
        if "not_proven" in Z.details:
            no_tube += f" ({Z.details['not_proven']})"
    elif not math.isfinite(Z.r):
        no_tube = "the tube radius is not finite (the disturbance bound w_P is not finite): no Lipschitz tube"
    x_t, u_t, feasible, reason, (lo, hi, U_r) = tube_sets(name, None if no_tube else Z, x_min, x_max, u_prime, term.K,
                                                          notes, state_names, input_names, reason=no_tube)
    return Ingredients(
        name=name, bounds=bounds, u_prime=u_prime, terminal=term, W=W, Z=Z, x_tight=x_t, u_tight=u_t,
        X_r_lo=np.asarray(lo, float), X_r_hi=np.asarray(hi, float), U_r=np.asarray(U_r, float),
        tightening="lipschitz", tightening_feasible=feasible, tightening_reason=reason, notes=notes,
    )
