"""The direct invariance route: the closed loop where the MPC law is linear (DESIGN 4).

In the regulation phase (``t >= N_g``, reference 0) the tracking MPC
``e:MPC`` of a linear prior is the box QP ``min 0.5 z^T H z + (F_x x)^T z``
over ``z = (u_0, ..., u_{N-1})`` with ``|u_0 + u^a|_inf <= u_max`` and
``|u_j| <= u'`` (``j >= 1``), and no state constraints.  Its unconstrained
minimiser is ``z*(x) = L x`` (``L = -H^{-1} F_x``, shape ``(N m, d)``); where
``L x`` satisfies the bounds for every admissible ``u^a`` it *is* the MPC's
solution (strict convexity), so the closed loop there is exactly

    x+ = A_0 x + B (u^a + h(x)),    A_0 = A + B K_0,  K_0 = the first m rows of L.

This module proves, for the float ``K_0`` and the exact law it approximates:

1. ``eps_L`` (:func:`law_error_bound`): every row of ``(L* - L) x`` is at
   most ``eps_L`` on ``X``, from the exact gradient residual
   ``G = H L + F_x`` (a costate recursion in exact dyadic arithmetic),
   ``|G|_F`` and ``lambda_min(H) >= 2 lambda_min(R)``;
2. ``C = O' ∩ X`` (:func:`linear_region`), ``O'`` the rows of ``L`` with
   bounds tightened by ``eps_L``: there the exact law is unconstrained-
   feasible and the closed loop is ``x+ = A_0 x + w`` with ``A_0`` exact
   (from the float ``K_0``) and ``w`` in the matched box
   ``W_d = {B v : |v_i| <= ua_max_i + h_sup_i + eps_L}``;
3. ``Z`` (:func:`~certificates.tightening.minimal_rpi_outer`), a proven RPI
   outer approximation of the minimal RPI set, and ``Z ⊂ C`` by proven
   support values;
4. ``S = {F x <= g}``, the maximal RPI set in ``C`` of a slightly inflated
   disturbance (:func:`maximal_rpi`), proven RPI for ``W_d``, inside ``C``
   and containing ``Z`` by LP duality with exact residuals
   (:func:`proven_max`).

A certified route says: from any ``x_{t_e}`` in ``S`` (``t_e >= N_g``) the
state stays in ``S`` (so in ``X``, and the MPC law stays linear) and
converges to ``Z``.  ``refuted`` means only that this route cannot prove it
(the minimal RPI set already leaves the linear region, or ``A_0`` is not
Schur stable), not that the controller is unsafe.  The argument:
``docs/DIRECT_ROUTE.md``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np
from scipy.linalg import cho_factor, cho_solve
from scipy.optimize import linprog

from controller.tracking_mpc import condense

from .condensed import condensed_qp, data_error
from .conditions import CERTIFIED, INCONCLUSIVE, REFUTED
from .exact import exact_psd, exact_schur_stable, minimal_rpi_support_exceeds
from .polytope import HPolytope
from .rounding import float_down, float_up, sqrt_up
from .tightening import MatchedBox, RPISet, exact_closed_loop, minimal_rpi_outer
from .verified import (
    Dyadic,
    ProofFailed,
    lambda_min_lower,
    norm2_upper,
    rounding_radius,
)

__all__ = [
    "CONDITION",
    "PREMISES",
    "DirectRoute",
    "LawBound",
    "LinearRegion",
    "MaximalRPI",
    "direct_invariance",
    "gradient_residual",
    "law_error_bound",
    "linear_region",
    "maximal_rpi",
    "nonlinear_not_covered",
    "prove_S",
    "proven_max",
    "unconstrained_law",
]

CONDITION = (
    "Z ⊂ S ⊂ C = O' ∩ X with S robust positively invariant for x+ = A_0 x + w, w in W_d: "
    "O' = {x : |(L x)_{0,i}| <= u_max_i - ua_max_i - eps_L, |(L x)_{j,i}| <= u'_i - eps_L (j >= 1)} "
    "is where the exact MPC law is unconstrained (linear), A_0 = A + B K_0 exactly, "
    "W_d = {B v : |v_i| <= ua_max_i + h_sup_i + eps_L}, Z a proven RPI outer approximation of the minimal RPI set; "
    "eps_L bounds the distance of the controller's applied law (its float data) to the float K_0"
)

PREMISES = [
    "t >= N_g: the reference has reached 0 (regulation phase of e:MPC)",
    "linear prior x+ = A x + B u with the true plant x+ = A x + B (u + h(x)) (constant g = B)",
    "|u^a_i| <= ua_max_i = W_bar_i sigma at every step (the projection e:projection of the adaptive law)",
    "|h_i(x)| <= h_sup_i for x in X (the bound used: proven, or stated as an assumption)",
    ("the QP of e:MPC is solved exactly (its exact minimiser for the float data; "
     "the simulated check catches solver inexactness)"),
    "x_t in S at some t_e >= N_g (observed, or proven by the transient proof: certificates/transient.py)",
]

CLAIMS = [
    "x_t in S for every t >= t_e (so x_t in X)",
    "u^m_t = K_0* x_t, the MPC's input constraints inactive, for every t >= t_e",
    "dist(x_t, Z) -> 0: x_{t_e+k} in A_0^k S (+) Z",
]

#: HiGHS tolerances for every LP (its smallest allowed values): the proofs need slack above the LP error.
_LP_OPTIONS = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}
#: Relative inflation of the disturbance radius and relative shrink per level of the maximal RPI iteration.
_W_INFLATION = 1e-6
_SHRINK = 1e-8
#: Cap of the exact refutation (:func:`~certificates.exact.minimal_rpi_support_exceeds`): the work summed
#: over the rows tried (bit length of the row times d (d + m) per term; about 0.2 ns a unit, so ~0.3 s),
#: and the terms per row, as a multiple of the terms the float series needs to converge.
_REFUTE_WORK = 1.5e9
_REFUTE_TERMS_FACTOR = 2
#: The rows tried exactly: float sum above the exact bound less this (relative; the floats only choose the rows).
_REFUTE_TRY_REL = 1e-9


# --------------------------------------------------------------------------
# Result
# --------------------------------------------------------------------------


@dataclass
class DirectRoute:
    """Verdict of the direct invariance route.

    Attributes
    ----------
    verdict : ``"certified"``, ``"inconclusive"`` or ``"refuted"``.
    margin : ``min_rows (b_i - h_Z_upper(c_i)) / b_i`` over the rows ``c_i x <= b_i``
        of ``C = O' ∩ X``: positive iff ``Z ⊂ C`` with room (None when ``Z``
        does not exist, e.g. ``A_0`` unstable).
    reason : why the route is not certified (None when it is).
    K_0 : (m, d) float first-step gain of the unconstrained MPC law.
    A_0 : (d, d) float ``A + B K_0`` (the proofs use its exact value).
    S : the proven RPI set ``{F x <= g}`` (rows normalised, X's rows first), or None.
    Z : the minimal-RPI outer approximation, or None.
    details : everything else, JSON-ready.
    """

    verdict: str
    margin: float | None
    reason: str | None
    K_0: np.ndarray | None
    A_0: np.ndarray | None
    S: HPolytope | None
    Z: RPISet | None
    details: dict = field(default_factory=dict)

    def contains_S(self, X: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """Which rows of ``X`` (shape (n, d)) lie in ``S`` (``F x <= g + tol``); all False without ``S``."""
        pts = np.atleast_2d(np.asarray(X, dtype=float))
        if self.S is None:
            return np.zeros(len(pts), dtype=bool)
        return np.asarray(self.S.contains(pts, tol), dtype=bool).reshape(-1)

    def to_dict(self, timings: bool = True) -> dict:
        """JSON-ready summary; ``timings=False`` leaves out the wall-clock times (for deterministic files)."""
        details = dict(self.details)
        if not timings:
            details.pop("timings_s", None)
        return {
            "verdict": self.verdict,
            "margin": None if self.margin is None else float(self.margin),
            "reason": self.reason,
            "K_0": _list(self.K_0),
            "A_0": _list(self.A_0),
            "S": details.pop("S", None),
            "Z": details.pop("Z", None),
            "condition": CONDITION,
            "premises": list(PREMISES),
            "claims": list(CLAIMS),
            "details": details,
        }


def nonlinear_not_covered(reason: str) -> DirectRoute:
    """The route for a prior it does not cover (e.g. a nonlinear prior): inconclusive, nothing computed."""
    return DirectRoute(verdict=INCONCLUSIVE, margin=None, reason=reason, K_0=None, A_0=None, S=None, Z=None,
                       details={})


def _finite(v: float) -> float | None:
    """``v``, or None when it is not finite (JSON has no infinities)."""
    return float(v) if math.isfinite(v) else None


def _list(M) -> list | None:
    return None if M is None else np.asarray(M, dtype=float).tolist()


# --------------------------------------------------------------------------
# The unconstrained law and its proven error
# --------------------------------------------------------------------------


def _condensed(A, B, Q, R, Q_f, N: int) -> tuple[np.ndarray, np.ndarray]:
    """``H = 2 (Gamma^T Qbar Gamma + Rbar)`` and ``F_x = 2 Gamma^T Qbar Phi`` (as in ``TrackingMPC``)."""
    d = A.shape[0]
    Phi, Gamma = condense(A, B, N)
    Qbar = np.kron(np.eye(N), _sym(Q))
    Qbar[(N - 1) * d:, (N - 1) * d:] = _sym(Q_f)
    GQ = Gamma.T @ Qbar
    H = 2.0 * (GQ @ Gamma + np.kron(np.eye(N), _sym(R)))
    return 0.5 * (H + H.T), 2.0 * GQ @ Phi


def _sym(M: np.ndarray) -> np.ndarray:
    return 0.5 * (M + M.T)


def unconstrained_law(A, B, Q, R, Q_f, N: int) -> np.ndarray:
    """``L = -H^{-1} F_x`` of the condensed QP of ``e:MPC`` (reference 0), shape ``(N m, d)``.

    Rows ``j m .. (j+1) m - 1`` give ``u_j = L_j x``; ``K_0 = L[:m]``.  Solved
    by a Cholesky factorisation of ``H`` and one step of iterative refinement
    on the exact residual of :func:`gradient_residual`.

    Raises
    ------
    numpy.linalg.LinAlgError
        If ``H`` is not numerically positive definite.
    """
    A, B = np.asarray(A, float), np.asarray(B, float)
    H, Fx = _condensed(A, B, np.asarray(Q, float), np.asarray(R, float), np.asarray(Q_f, float), int(N))
    factor = cho_factor(H)
    L = -cho_solve(factor, Fx)
    G = _blocks_to_float(gradient_residual(A, B, Q, R, Q_f, L))
    return L - cho_solve(factor, G)


def gradient_residual(A, B, Q, R, Q_f, L: np.ndarray) -> list[Dyadic]:
    """The exact residual ``G = H L + F_x`` (blocks ``G_j``, each (m, d)) for a float law ``L``.

    ``G x`` is the gradient of the cost ``sum_{i<N} |x_i|_Q^2 + |u_i|_R^2 +
    |x_N|_{Q_f}^2`` at ``u = L x``.  Costate recursion (no ``H`` is formed):
    ``X_0 = I``, ``X_i = A X_{i-1} + B L_{i-1}``; ``Lam_N = Q_f X_N``,
    ``Lam_i = Q X_i + A^T Lam_{i+1}``; ``G_j = 2 R L_j + 2 B^T Lam_{j+1}``.
    Every float is taken at its binary value and every operation is exact
    (:class:`~certificates.verified.Dyadic`); the quadratic forms are those of
    the symmetric parts of ``Q``, ``R``, ``Q_f``.
    """
    A, B, L = np.asarray(A, float), np.asarray(B, float), np.asarray(L, float)
    d, m = B.shape
    N = L.shape[0] // m
    Ad, Bd = Dyadic.of(A), Dyadic.of(B)
    Qd, Rd, Qfd = (Dyadic.of(np.asarray(M, float)).sym() for M in (Q, R, Q_f))
    Ls = [Dyadic.of(L[j * m:(j + 1) * m]) for j in range(N)]
    X = [Dyadic.eye(d)]
    for j in range(N):
        X.append(Ad @ X[-1] + Bd @ Ls[j])
    lam = Qfd @ X[N]  # Lam_N
    G: list[Dyadic] = [Dyadic.zeros((m, d))] * N
    for j in range(N - 1, -1, -1):
        G[j] = ((Rd @ Ls[j]) + (Bd.T @ lam)) * 2
        if j > 0:
            lam = Qd @ X[j] + Ad.T @ lam  # Lam_j
    return G


def _blocks_to_float(G: list[Dyadic]) -> np.ndarray:
    return np.vstack([g.to_float() for g in G])


def _frobenius_sq(G: list[Dyadic]) -> Fraction:
    total = Fraction(0)
    for g in G:
        s = sum((int(v) * int(v) for v in g.m.reshape(-1)), 0)
        total += Fraction(s) * Fraction(2) ** (2 * g.e)
    return total


@dataclass(frozen=True)
class LawBound:
    """Proven error of a float law: ``|(L* - L) x|_2 <= eps_L`` for every ``x`` in ``X``.

    Attributes
    ----------
    eps_L : float or None (None: not proven, see ``reason``).
    G_frobenius_upper : proven ``>= |H L + F_x|_F``.
    lambda_min_R_lower : proven ``<= lambda_min(R)``.
    lambda_min_H_lower : ``2 lambda_min_R_lower`` (valid when ``Q``, ``Q_f`` are PSD, proven exactly).
    r_X : proven ``>= max_{x in X} |x|_2``.
    reason : why ``eps_L`` is not proven.
    """

    eps_L: float | None
    G_frobenius_upper: float
    lambda_min_R_lower: float | None
    lambda_min_H_lower: float | None
    r_X: float
    reason: str | None = None

    def to_dict(self) -> dict:
        return {"eps_L": self.eps_L, "G_frobenius_upper": self.G_frobenius_upper,
                "lambda_min_R_lower": self.lambda_min_R_lower, "lambda_min_H_lower": self.lambda_min_H_lower,
                "r_X": self.r_X, "reason": self.reason}


def law_error_bound(A, B, Q, R, Q_f, L: np.ndarray, x_min, x_max) -> LawBound:
    """Prove ``|(L* - L) x|_2 <= eps_L`` on the box ``X`` for the exact law ``L* = -H^{-1} F_x``.

    ``H (L x - L* x) = (H L + F_x) x = G x``, so ``|(L - L*) x| <= |G|_F |x| /
    lambda_min(H)``; ``H = 2 (Gamma^T Qbar Gamma + Rbar) >= 2 Rbar`` when ``Q``
    and ``Q_f`` are PSD (checked exactly), and ``lambda_min(Rbar) =
    lambda_min(R)`` (a float candidate proven by an exact ``LDL^T``).  The
    quotient is exact and rounded up.  Every row of ``(L* - L) x`` (every
    input of every stage) is then at most ``eps_L`` in absolute value.
    """
    G = gradient_residual(A, B, Q, R, Q_f, L)
    g_up = sqrt_up(_frobenius_sq(G))
    lo, hi = np.asarray(x_min, float), np.asarray(x_max, float)
    r_X = sqrt_up(sum((max(abs(Fraction(a)), abs(Fraction(b))) ** 2 for a, b in zip(lo, hi)), Fraction(0)))
    sym = {n: Dyadic.of(np.asarray(M, float)).sym().to_fractions() for n, M in (("Q", Q), ("Q_f", Q_f), ("R", R))}
    for name in ("Q", "Q_f"):
        if not exact_psd(sym[name]).holds:
            return LawBound(None, g_up, None, None, r_X, f"{name} is not PSD (exact LDL^T): lambda_min(H) >= "
                                                          "2 lambda_min(R) is not proven")
    try:
        lam_R = lambda_min_lower(sym["R"])
    except ProofFailed as exc:
        return LawBound(None, g_up, None, None, r_X, f"lambda_min(R) not proven: {exc}")
    if not lam_R > 0:
        return LawBound(None, g_up, lam_R, None, r_X, f"R is not proven positive definite (lambda_min >= {lam_R:g})")
    lam_H = 2 * Fraction(lam_R)
    eps = float_up(Fraction(g_up) * Fraction(r_X) / lam_H)
    return LawBound(eps, g_up, lam_R, float_down(lam_H), r_X)


# --------------------------------------------------------------------------
# The region where the law is linear
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class LinearRegion:
    """``C = O' ∩ X`` as rows ``F x <= b``: X's ``2 d`` rows first, then the rows of ``O'`` that X does not imply.

    Attributes
    ----------
    F : (p, d) rows (X's exactly, then signed rows of ``L``).
    b : (p,) bounds of ``C`` (``O'`` bounds: the exact ``bound - eps_L`` rounded down).
    b0 : (p,) bounds without ``eps_L`` (``O ∩ X``, rounded up): used only to refute.
    labels : one name per row.
    n_law_rows : ``2 N m`` (all signed rows of ``L``).
    """

    F: np.ndarray
    b: np.ndarray
    b0: np.ndarray
    labels: list[str]
    n_law_rows: int


def _box_support_exact(c, lo, hi) -> Fraction:
    """``max_{lo <= x <= hi} c . x`` exactly (c: floats or Fractions)."""
    return sum((max(Fraction(ci) * Fraction(float(h)), Fraction(ci) * Fraction(float(lw)))
                for ci, lw, h in zip(c, lo, hi)), Fraction(0))


def linear_region(L: np.ndarray, m: int, u_max, u_prime, ua_max, eps_L: float, x_min, x_max) -> LinearRegion:
    """The rows of ``C = O' ∩ X`` (see :class:`LinearRegion`).

    ``O'``: ``|(L x)_{0,i}| <= u_max_i - ua_max_i - eps_L`` and
    ``|(L x)_{j,i}| <= u'_i - eps_L`` (``j >= 1``).  A row ``c x <= b`` with
    ``max_X c x <= b`` (exact) is dropped: X implies it, and when ``0`` is
    inside X its relative slack for any set inside X is at least that of X's
    own rows, so neither ``Z ⊂ C`` nor the margin changes.
    """
    d = L.shape[1]
    lo, hi = np.asarray(x_min, float), np.asarray(x_max, float)
    eye = np.eye(d)
    F = [eye[i] for i in range(d)] + [-eye[i] for i in range(d)]
    b = list(hi) + list(-lo)
    b0 = list(hi) + list(-lo)
    labels = [f"x[{i}] <= x_max" for i in range(d)] + [f"-x[{i}] <= -x_min" for i in range(d)]
    for r, row in enumerate(L):
        j, i = divmod(r, m)
        exact = Fraction(float(u_max[i])) - Fraction(float(ua_max[i])) if j == 0 else Fraction(float(u_prime[i]))
        bound = float_down(exact - Fraction(eps_L))
        for sign in (1.0, -1.0):
            c = sign * row
            if _box_support_exact(c, lo, hi) <= Fraction(bound):
                continue
            F.append(c)
            b.append(bound)
            b0.append(float_up(exact))
            labels.append(f"{'+' if sign > 0 else '-'}u_{j}[{i}] (row {r} of L)")
    return LinearRegion(F=np.array(F, float), b=np.array(b, float), b0=np.array(b0, float), labels=labels,
                        n_law_rows=2 * L.shape[0])


# --------------------------------------------------------------------------
# LPs and their proofs
# --------------------------------------------------------------------------


def _lp_max(F: np.ndarray, g: np.ndarray, c: np.ndarray):
    """``max c.x s.t. F x <= g`` by HiGHS (the scipy result, or None on failure)."""
    res = linprog(-np.asarray(c, float), A_ub=F, b_ub=g, bounds=[(None, None)] * F.shape[1], method="highs",
                  options=_LP_OPTIONS)
    return res if res.status == 0 else None


def proven_max(F: np.ndarray, g: np.ndarray, c, x_min, x_max) -> tuple[Fraction | None, float]:
    """A proven upper bound of ``max {c . x : F x <= g}`` for a set inside the box ``X``.

    LP duality with a float certificate: the HiGHS duals ``y`` (negatives
    clipped to 0; refined by least squares on their support when that stays
    nonnegative), the residual ``r = c - F^T y`` in exact rationals, and, for
    every ``x`` of the set (which must lie in X: the caller includes X's
    rows), ``c . x = y . (F x) + r . x <= y . g + max_{x in X} r . x``, all
    exact.  Any ``y >= 0`` gives a valid bound; the LP only makes it tight.

    Parameters
    ----------
    F, g : (p, d), (p,) floats (taken at their binary values).
    c : (d,) floats or exact Fractions.
    x_min, x_max : the box X the set lies in.

    Returns
    -------
    bound : the exact bound (Fraction), or None if the LP failed.
    value : the LP's float optimum (nan on failure).
    """
    c_exact = [Fraction(v) for v in c]
    c_float = np.array([float(v) for v in c_exact])
    res = _lp_max(F, g, c_float)
    if res is None:
        return None, math.nan
    y = np.maximum(-np.asarray(res.ineqlin.marginals, float), 0.0)
    act = np.flatnonzero(y > 0)
    if act.size:
        y_ref = np.linalg.lstsq(F[act].T, c_float, rcond=None)[0]
        if np.all(y_ref >= 0):
            y[act] = y_ref
    bound = Fraction(0)
    r = list(c_exact)
    for k in np.flatnonzero(y > 0):
        yk = Fraction(float(y[k]))
        bound += yk * Fraction(float(g[k]))
        for t in range(len(r)):
            r[t] -= yk * Fraction(float(F[k, t]))
    return bound + _box_support_exact(r, x_min, x_max), float(-res.fun)


# --------------------------------------------------------------------------
# The maximal RPI set
# --------------------------------------------------------------------------


class _Polygon:
    """A convex polygon (d = 2) clipped by half-planes: fast float redundancy tests for :func:`maximal_rpi`."""

    def __init__(self, lo: np.ndarray, hi: np.ndarray) -> None:
        self.V = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]], float)

    def implies(self, v: np.ndarray, g: float) -> bool:
        return bool(self.V.size == 0 or np.max(self.V @ v) <= g)

    def add(self, v: np.ndarray, g: float) -> None:
        V = self.V
        if V.size == 0:
            return
        s = V @ v - g
        out = []
        n = len(V)
        for k in range(n):
            p, q, sp, sq = V[k], V[(k + 1) % n], s[k], s[(k + 1) % n]
            if sp <= 0:
                out.append(p)
            if (sp < 0 < sq) or (sq < 0 < sp):
                out.append(p + sp / (sp - sq) * (q - p))
        self.V = np.array(out, float).reshape(-1, 2)

    @property
    def empty(self) -> bool:
        return self.V.size == 0


class _LPSet:
    """An H-polytope grown row by row; redundancy by a stale bounding box first, then an LP."""

    def __init__(self, lo: np.ndarray, hi: np.ndarray) -> None:
        d = lo.size
        self.F = [row for row in np.vstack([np.eye(d), -np.eye(d)])]
        self.g = list(np.concatenate([hi, -lo]))
        self.lo, self.hi = lo.copy(), hi.copy()
        self.empty = False
        self._lps_since_box = 0

    def implies(self, v: np.ndarray, g: float) -> bool:
        if float(np.sum(np.maximum(v * self.hi, v * self.lo))) <= g:
            return True
        self._maybe_refresh_box()
        res = _lp_max(np.array(self.F), np.array(self.g), v)
        self._lps_since_box += 1
        if res is None:
            self.empty = True
            return True
        return bool(-res.fun <= g)

    def _maybe_refresh_box(self) -> None:
        d = self.lo.size
        if self._lps_since_box < 4 * d:
            return
        self._lps_since_box = 0
        F, g = np.array(self.F), np.array(self.g)
        for i in range(d):
            e = np.eye(d)[i]
            up, dn = _lp_max(F, g, e), _lp_max(F, g, -e)
            if up is None or dn is None:
                self.empty = True
                return
            # The box only has to contain the set: a stale (larger) box stays valid as the set shrinks.
            self.hi[i] = min(self.hi[i], -up.fun + 1e-9 * (1 + abs(up.fun)))
            self.lo[i] = max(self.lo[i], dn.fun - 1e-9 * (1 + abs(dn.fun)))

    def add(self, v: np.ndarray, g: float) -> None:
        self.F.append(np.asarray(v, float))
        self.g.append(float(g))


@dataclass(frozen=True)
class MaximalRPI:
    """Result of :func:`maximal_rpi`: rows ``F x <= g`` (X's first), levels run, convergence, emptiness."""

    F: np.ndarray
    g: np.ndarray
    iterations: int
    converged: bool
    empty: bool
    rows_added: int


def maximal_rpi(A_0: np.ndarray, W: MatchedBox, F: np.ndarray, c: np.ndarray, n_box: int,
                max_iterations: int = 200, shrink: float = _SHRINK) -> MaximalRPI:
    """The maximal RPI set of ``x+ = A_0 x + w``, ``w in W``, inside ``{F x <= c}`` (floats; not a proof).

    Kolmanovsky and Gilbert's recursion: level ``k`` adds the rows
    ``F_i A_0^k x <= c_i - sum_{j<k} (h_W(A_0^{jT} F_i^T) + shrink c_i)``
    (the extra ``shrink c_i`` per level, and ``shrink c_i`` on the level-0
    rows except X's, leave the proofs of :func:`direct_invariance` a positive
    slack); a level whose rows are all implied by the set so far ends it.
    The first ``n_box`` rows of ``F`` are X's (kept exactly).  Redundant rows
    are dropped as they come and once more at the end.

    Returns
    -------
    MaximalRPI
        ``F``, ``g`` normalised rows (X's first, unchanged), the number of
        levels, whether it converged within ``max_iterations``.
    """
    A_0 = np.asarray(A_0, float)
    d = A_0.shape[0]
    lo, hi = -c[n_box // 2:n_box], c[:n_box // 2]
    oracle = _Polygon(lo, hi) if d == 2 else _LPSet(lo, hi)
    tau = shrink * np.abs(c)
    rows_F, rows_g = [F[i] for i in range(n_box)], [c[i] for i in range(n_box)]
    families = list(range(n_box))
    for i in range(n_box, len(F)):
        # A row implied by the others has implied successors (h_W is sublinear): no family of its own.
        g0 = c[i] - tau[i]
        if not oracle.implies(F[i], g0):
            oracle.add(F[i], g0)
            rows_F.append(F[i])
            rows_g.append(g0)
            families.append(i)
    v, g, tau = F[families].astype(float), c[families].astype(float), tau[families]
    converged, k, added = False, 0, len(rows_F) - n_box
    for k in range(1, max_iterations + 1):
        g = g - np.asarray(W.support(v), float) - tau
        v = v @ A_0
        new = [i for i in range(len(v)) if not oracle.implies(v[i], g[i])]
        if oracle.empty:
            break
        if not new:
            converged = True
            break
        for i in new:
            oracle.add(v[i], g[i])
            rows_F.append(v[i].copy())
            rows_g.append(g[i])
            added += 1
        if oracle.empty:
            break
    Fs, gs = _normalise(np.array(rows_F), np.array(rows_g), n_box)
    empty = bool(oracle.empty)
    if converged and not empty:
        Fs, gs = _prune(Fs, gs, n_box)
    return MaximalRPI(F=Fs, g=gs, iterations=k, converged=converged, empty=empty, rows_added=added)


def _normalise(F: np.ndarray, g: np.ndarray, n_box: int) -> tuple[np.ndarray, np.ndarray]:
    norms = np.linalg.norm(F, axis=1)
    norms[:n_box] = 1.0
    keep = norms > 0
    return F[keep] / norms[keep, None], g[keep] / norms[keep]


def _prune(F: np.ndarray, g: np.ndarray, n_box: int) -> tuple[np.ndarray, np.ndarray]:
    """Drop rows (after X's) that the others imply (float LPs; the proofs are made on the result)."""
    keep = np.ones(len(F), dtype=bool)
    for i in range(len(F) - 1, n_box - 1, -1):
        keep[i] = False
        res = _lp_max(F[keep], g[keep], F[i])
        if res is None or -res.fun > g[i]:
            keep[i] = True
    return F[keep], g[keep]


# --------------------------------------------------------------------------
# Helpers of the route
# --------------------------------------------------------------------------


def _hw_exact(F: np.ndarray, W: MatchedBox) -> list[Fraction]:
    """``h_W(F_i) = sum_j r_j |F_i . B_j|`` exactly for the float rows of ``F``."""
    M = (Dyadic.of(F) @ Dyadic.of(W.B)).to_fractions()
    r = [Fraction(float(v)) for v in W.radius]
    return [sum((rj * abs(M[i, j]) for j, rj in enumerate(r)), Fraction(0)) for i in range(M.shape[0])]


def _fs_support_float(A_0: np.ndarray, W: MatchedBox, F: np.ndarray, max_terms: int = 20000) -> tuple[np.ndarray, int]:
    """``sum_{i<s} h_W(A_0^{iT} F_k)`` in floats, to convergence (an estimate: the exact side is
    :func:`~certificates.exact.minimal_rpi_support_exceeds`); ``s`` is the number of terms summed."""
    total = np.zeros(len(F))
    rows = F.astype(float).copy()
    for s in range(1, max_terms + 1):
        term = np.asarray(W.support(rows), float)
        total += term
        # s > d: a row with c A_0^i B = 0 for every i < d has it for every i (Cayley-Hamilton), not before.
        if s > A_0.shape[0] and np.all(term <= 1e-17 * np.maximum(total, 1e-300)):
            return total, s
        rows = rows @ A_0
        if not np.all(np.isfinite(rows)):
            return total, s
    return total, max_terms


def _contraction(A0_exact: Dyadic, A0: np.ndarray, k_max: int = 200) -> dict:
    """Schur stability decided exactly; spectral radius and ``|A_0^k|_2`` in floats (empirical); one proven
    ``|A_0^k|_2`` bound."""
    rho = float(np.max(np.abs(np.linalg.eigvals(A0))))
    stable = exact_schur_stable(A0_exact)
    norms, P = [], np.eye(A0.shape[0])
    for _ in range(k_max):
        P = P @ A0
        norms.append(float(np.linalg.norm(P, 2)))
        if norms[-1] < 1e-3 or not math.isfinite(norms[-1]):
            break
    out = {"spectral_radius": rho, "schur_stable": stable,
           "schur_stable_method": "Schur-Cohn recursion on the exact characteristic polynomial of the exact A_0",
           "norm2_powers_empirical": norms, "norm2_power_upper": None}
    k = next((i + 1 for i, n in enumerate(norms) if n < 0.5), None)
    if k is not None:
        try:
            Fk, r = rounding_radius(A0_exact.power(k))
            out["norm2_power_upper"] = {"k": k, "bound": float_up(Fraction(norm2_upper(Fk)) + Fraction(r)),
                                        "method": "exact A_0^k; s^2 I - F^T F >= 0 exactly, plus the rounding radius"}
        except (ProofFailed, ValueError, OverflowError):
            pass
    return out


def _supports_of_S(F: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> dict:
    d = F.shape[1]
    out = {"support_plus_e": [], "support_minus_e": [], "support_plus_e_upper": [], "support_minus_e_upper": []}
    for i in range(d):
        for sign, key in ((1.0, "plus"), (-1.0, "minus")):
            e = np.zeros(d)
            e[i] = sign
            bound, value = proven_max(F, g, e, lo, hi)
            out[f"support_{key}_e"].append(value)
            out[f"support_{key}_e_upper"].append(None if bound is None else float_up(bound))
    return out


def _vertices(P: HPolytope) -> list | None:
    try:
        return P.vertices().tolist()
    except (ValueError, RuntimeError):
        return None


def _z_dict(Z: RPISet) -> dict:
    out = dict(Z.to_dict())
    outer = Z.outer_polytope()
    out["A"], out["b"] = outer.A.tolist(), outer.b.tolist()
    out["outer_polytope"] = "supporting half-planes of Z with float support values (for plots)"
    if Z.dim == 2:
        out["vertices"] = Z.vertices_2d().tolist()
    return out


def _check_inputs(A, B, Q, R, Q_f, N, u_max, u_prime, ua_max, h_sup, x_min, x_max):
    A, B = np.atleast_2d(np.asarray(A, float)), np.atleast_2d(np.asarray(B, float))
    d, m = B.shape
    if A.shape != (d, d):
        raise ValueError(f"A has shape {A.shape}, B has shape {B.shape}")
    mats = [np.atleast_2d(np.asarray(M, float)) for M in (Q, R, Q_f)]
    for name, M, n in zip(("Q", "R", "Q_f"), mats, (d, m, d)):
        if M.shape != (n, n):
            raise ValueError(f"{name} must be ({n}, {n}), got {M.shape}")
    vecs = [np.broadcast_to(np.asarray(v, float).reshape(-1), (n,)).copy()
            for v, n in ((u_max, m), (u_prime, m), (ua_max, m), (h_sup, m), (x_min, d), (x_max, d))]
    for name, v in zip(("u_max", "u_prime", "ua_max", "h_sup", "x_min", "x_max"), vecs):
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{name} must be finite")
    if np.any(vecs[2] < 0) or np.any(vecs[3] < 0):
        raise ValueError("ua_max and h_sup must be nonnegative")
    if np.any(vecs[4] >= vecs[5]):
        raise ValueError("need x_min < x_max")
    if int(N) < 1:
        raise ValueError("N must be >= 1")
    return (A, B, *mats, int(N), *vecs)


# --------------------------------------------------------------------------
# The route
# --------------------------------------------------------------------------


def direct_invariance(A, B, Q, R, Q_f, N, u_max, u_prime, ua_max, h_sup, x_min, x_max, *,
                      rpi_eps: float = 1e-3, max_iterations: int = 200) -> DirectRoute:
    """The direct invariance route for the regulation phase of ``e:MPC`` (linear prior).

    Parameters
    ----------
    A, B : (d, d), (d, m) linear prior.
    Q, R, Q_f : (d, d), (m, m), (d, d) weights of ``e:cost_function``.
    N : horizon of the tracking MPC.
    u_max : (m,) half-widths of ``U``; u_prime : (m,) of ``U'`` (later inputs).
    ua_max : (m,) ``|u^a_i| <= ua_max_i`` (``W_bar_i sigma``); h_sup : (m,) ``|h_i| <= h_sup_i`` on X.
    x_min, x_max : (d,) the box X.
    rpi_eps : accuracy of ``Z`` relative to X's smallest half-width.
    max_iterations : levels of the maximal RPI recursion before giving up.

    Returns
    -------
    DirectRoute
        ``certified`` when every proof passes; ``refuted`` when ``A_0`` is not
        Schur stable or a partial sum of the minimal RPI set for
        ``ua_max + h_sup`` (no ``eps_L``) already leaves ``O ∩ X``, both
        decided exactly (:func:`_contraction`, :func:`_refutation`); else
        ``inconclusive`` with the reason.
    """
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    A, B, Q, R, Q_f, N, u_max, u_prime, ua_max, h_sup, x_min, x_max = _check_inputs(
        A, B, Q, R, Q_f, N, u_max, u_prime, ua_max, h_sup, x_min, x_max)
    d, m = B.shape
    details: dict = {"d": d, "m": m, "N": N}

    def done(verdict, reason, margin=None, K_0=None, A_0=None, S=None, Z=None) -> DirectRoute:
        timings["total"] = time.perf_counter() - t_start
        details["timings_s"] = timings
        return DirectRoute(verdict=verdict, margin=margin, reason=reason, K_0=K_0, A_0=A_0, S=S, Z=Z,
                           details=details)

    # 1. The unconstrained law and its proven error.
    t = time.perf_counter()
    try:
        L = unconstrained_law(A, B, Q, R, Q_f, N)
    except np.linalg.LinAlgError as exc:
        return done(INCONCLUSIVE, f"the condensed Hessian H is not numerically positive definite ({exc})")
    bound = law_error_bound(A, B, Q, R, Q_f, L, x_min, x_max)
    timings["law"] = time.perf_counter() - t
    K_0 = L[:m].copy()
    A0_exact = Dyadic.of(exact_closed_loop(A, B, K_0))
    A_0 = A0_exact.to_float()
    details["law"] = {"L_rows": int(L.shape[0]), **bound.to_dict()}
    if bound.eps_L is None:
        return done(INCONCLUSIVE, f"the error of the float law is not proven: {bound.reason}", K_0=K_0, A_0=A_0)
    # The controller solves the QP with its own float data (the exact data's enclosures, pinned): delta bounds the
    # distance of that minimiser to the exact one, on X, for every admissible u^a (reference 0).
    box = np.concatenate([u_max, np.tile(u_prime, N - 1)])
    x_abs = np.maximum(np.abs(x_min), np.abs(x_max))
    delta = data_error(condensed_qp(A, B, Q, R, Q_f, N), x_abs, ua_max, box, bound.lambda_min_H_lower)
    details["law"].update(delta=_finite(delta), delta_meaning="|v_c - v*|_2 <= delta: the controller's float-data "
                          "minimiser against the exact one (certificates.condensed.data_error)")
    if not math.isfinite(delta):
        return done(INCONCLUSIVE, "the controller's float data are not proven close enough to the exact QP "
                                  "(|H_f - H| >= lambda_min(H))", K_0=K_0, A_0=A_0)
    eps_L = float_up(Fraction(bound.eps_L) + Fraction(delta))  # every error of the applied law, per input

    # 2. The region C = O' ∩ X and the disturbance sets.
    region = linear_region(L, m, u_max, u_prime, ua_max, eps_L, x_min, x_max)
    radius = np.array([float_up(Fraction(a) + Fraction(h) + Fraction(eps_L)) for a, h in zip(ua_max, h_sup)])
    W_d = MatchedBox(B, radius)
    W_0 = MatchedBox(B, ua_max + h_sup)
    details["region"] = {"rows_of_L_signed": region.n_law_rows, "rows_kept": int(len(region.F) - 2 * d),
                         "A": region.F.tolist(), "b": region.b.tolist(), "labels": region.labels,
                         "first_input_bound": [float(u - a) for u, a in zip(u_max, ua_max)],
                         "later_input_bound": u_prime.tolist()}
    details["disturbance"] = {"W_d_radius": radius.tolist(), "ua_max": ua_max.tolist(), "h_sup": h_sup.tolist(),
                              "eps_L": eps_L, "eps_L_parts": {"float_law": bound.eps_L, "float_data": delta},
                              "set": "MatchedBox {B v : |v_i| <= ua_max_i + h_sup_i + eps_L}, eps_L the error of the "
                                     "float law plus that of the controller's float data"}

    # 3. Stability and the refutation, both decided exactly (the float spectral radius and margins: empirical).
    details["contraction"] = _contraction(A0_exact, A_0)
    if not details["contraction"]["schur_stable"]:
        return done(REFUTED, f"A_0 = A + B K_0 is not Schur stable (proven exactly: "
                             f"{details['contraction']['schur_stable_method']}; spectral radius "
                             f"{details['contraction']['spectral_radius']:.10g} in floats): no bounded RPI set exists",
                    K_0=K_0, A_0=A_0)
    t = time.perf_counter()
    details["refutation"], refutation, undecided = _refutation(
        A0_exact, W_0, [Fraction(a) + Fraction(h) for a, h in zip(ua_max, h_sup)], region,
        _exact_row_bounds(region, u_max, u_prime, ua_max))
    timings["refutation"] = time.perf_counter() - t

    # 4. Z and Z ⊂ C, with the margin (also when refuted: the margin is what a bisection follows).
    t = time.perf_counter()
    eps_abs = float(rpi_eps) * float(np.min(0.5 * (x_max - x_min)))
    Z, hz, why = _outer_rpi(A0_exact, W_d, region.F, eps_abs)
    timings["Z"] = time.perf_counter() - t
    if hz is None:
        return done(REFUTED if refutation else INCONCLUSIVE, refutation or _and(why, undecided), None, K_0, A_0, Z=Z)
    rel = (region.b - hz) / np.maximum(np.abs(region.b), 1e-300)
    margin, worst = float(np.min(rel)), int(np.argmin(rel))
    details["Z"] = _z_dict(Z)
    z_in_c = bool(np.all(hz <= region.b))
    details["Z_in_C"] = {"holds": z_in_c, "worst_row": region.labels[worst], "h_Z_upper": float(hz[worst]),
                         "bound": float(region.b[worst])}
    if refutation:
        return done(REFUTED, refutation, margin, K_0, A_0, Z=Z)
    if not z_in_c:
        return done(INCONCLUSIVE, _and(f"Z is not proven inside C = O' ∩ X: along {region.labels[worst]} h_Z <= "
                                       f"{hz[worst]:.6g} > {region.b[worst]:.6g}", undecided), margin, K_0, A_0, Z=Z)

    # 5. S: the maximal RPI set of a slightly inflated disturbance, then its proofs.
    S, why = _invariant_set(A0_exact, W_d, Z, region, x_min, x_max, max_iterations, details, timings)
    if why:
        return done(INCONCLUSIVE, why, margin, K_0, A_0, Z=Z)
    return done(CERTIFIED, None, margin, K_0, A_0, S=S, Z=Z)


def _refutation(A0_exact: Dyadic, W_0: MatchedBox, radius_exact: list[Fraction], region: LinearRegion,
                bounds_exact: list[Fraction]) -> tuple[dict, str | None, str | None]:
    """Does the minimal RPI set of ``x+ = A_0 x + w``, ``w in {B v : |v_i| <= ua_max_i + h_sup_i}``, leave ``O ∩ X``?

    Empirical side (``margin_empirical``): the float partial sums of
    :func:`_fs_support_float` with the float ``A_0`` and ``W_0``.  The
    refutation is decided exactly: for the rows whose float sum exceeds the
    exact bound, or falls short of it by less than ``_REFUTE_TRY_REL``
    relative (largest relative excess first),
    :func:`~certificates.exact.minimal_rpi_support_exceeds` sums
    ``h_W((A_0^i)^T c)`` with the exact ``A_0``, the exact radii
    ``ua_max_i + h_sup_i`` and the exact row ``c`` until the sum is above the
    exact bound (``bounds_exact``), within ``_REFUTE_WORK`` (shared by the
    rows) and ``_REFUTE_TERMS_FACTOR`` times the terms the float series needs.

    Returns
    -------
    details : JSON-ready (``exact``: the exact check, None when no row is tried).
    refutation : the reason of a proven refutation, or None.
    undecided : why a refutation the floats suggest (a float sum above the bound) is not proven, or None.
    """
    bounds_float = np.array([float(b) for b in bounds_exact])
    h_fs, s_terms = _fs_support_float(A0_exact.to_float(), W_0, region.F)
    scale = np.maximum(np.abs(region.b0), 1e-300)
    rel0 = (region.b0 - h_fs) / scale
    out = {"F_s_terms": s_terms, "margin_empirical": float(np.min(rel0)),
           "worst_row": region.labels[int(np.argmin(rel0))],
           "meaning": "relative slack in O ∩ X of sum_{i<s} A_0^i W (radius ua_max + h_sup, floats): no RPI "
                      "set of the route can have more",
           "exact": None}
    excess = (h_fs - bounds_float) / np.maximum(np.abs(bounds_float), 1e-300)
    rows = [int(k) for k in np.argsort(-excess, kind="stable") if excess[k] > -_REFUTE_TRY_REL]
    if not rows:
        return out, None, None
    budget, tried, seen = _REFUTE_WORK, [], set()
    for k in rows:
        key = (tuple(region.F[k]), bounds_exact[k])
        if (tuple(-region.F[k]), bounds_exact[k]) in seen:
            continue  # W_0 is symmetric: h(-c) = h(c), the same sums
        seen.add(key)
        res = minimal_rpi_support_exceeds(A0_exact, region.F[k], bounds_exact[k], radius=radius_exact, B=W_0.B,
                                          max_terms=_REFUTE_TERMS_FACTOR * s_terms, max_work=budget)
        budget -= res.work
        entry = {"row": region.labels[k], "exceeds": res.exceeds, "terms": res.terms,
                 "lower_bound": float_down(res.lower), "bound": float(bounds_exact[k]),
                 "bound_exact": f"{bounds_exact[k].numerator}/{bounds_exact[k].denominator}",
                 "float_sum": float(h_fs[k]), "stopped": res.stopped}
        tried.append(entry)
        if res.exceeds or budget <= 0:
            break
    out["exact"] = {"method": "exact partial sum sum_{i<s} h_W((A_0^i)^T c), exact A_0, exact radii ua_max + h_sup, "
                              "compared exactly with the exact bound of the row (every term >= 0: a lower bound of the "
                              "support of the minimal RPI set)",
                    "work_cap": _REFUTE_WORK, "rows_tried": tried}
    last = tried[-1]
    lo, hi = _distinct(last["lower_bound"], last["bound"])
    if last["exceeds"]:
        return out, (f"the minimal RPI set of x+ = A_0 x + w (w in {{B v : |v_i| <= ua_max_i + h_sup_i}}) leaves "
                     f"the region where the MPC law is linear: along {last['row']} its support is >= "
                     f"{lo} > {hi} (exact sum of its first {last['terms']} terms), and every RPI set "
                     f"contains it"), None
    first = tried[0]
    if not first["float_sum"] > first["bound"]:
        return out, None, None  # tried within _REFUTE_TRY_REL below the bound: nothing was suggested
    lo, hi = _distinct(first["lower_bound"], first["bound"])
    return out, None, (f"not refuted: along {first['row']} the float partial sums of the minimal RPI set exceed the "
                       f"bound ({first['float_sum']:.10g} > {first['bound']:.10g}), but the exact sum of "
                       f"{first['terms']} terms is {lo} <= {hi} (stopped at {first['stopped']})")


def _distinct(a: float, b: float) -> tuple[str, str]:
    """``a`` and ``b`` with the fewest digits (6 to 17) that tell them apart."""
    for p in range(6, 18):
        sa, sb = f"{a:.{p}g}", f"{b:.{p}g}"
        if sa != sb:
            return sa, sb
    return f"{a:.17g}", f"{b:.17g}"


def _and(reason: str | None, undecided: str | None) -> str | None:
    """``reason``, with the undecided refutation after it."""
    return "; ".join(r for r in (reason, undecided) if r) or None


def _exact_row_bounds(region: LinearRegion, u_max, u_prime, ua_max) -> list[Fraction]:
    """The exact bounds of ``O ∩ X`` row by row, without the rounding up of ``region.b0``.

    X's rows (the first ``2 d``): their float bounds, exact.  A row of ``O``:
    ``b0`` is one of the exact numbers ``u_max_i - ua_max_i``, ``u'_i``
    rounded up; the largest of them that rounds up to ``b0`` is taken (it is
    at least the row's own; ``b0`` itself when none does), so a refutation
    against it is sound.
    """
    d = region.F.shape[1]
    cands = [Fraction(float(u)) - Fraction(float(a)) for u, a in zip(u_max, ua_max)]
    cands += [Fraction(float(u)) for u in u_prime]
    out = []
    for k, b in enumerate(region.b0):
        bq = Fraction(float(b))
        if k >= 2 * d:
            bq = max((c for c in cands if float_up(c) == float(b)), default=bq)
        out.append(bq)
    return out


def _invariant_set(A0_exact: Dyadic, W_d: MatchedBox, Z: RPISet, region: LinearRegion, x_min: np.ndarray,
                   x_max: np.ndarray, max_iterations: int, details: dict,
                   timings: dict) -> tuple[HPolytope | None, str | None]:
    """S by :func:`maximal_rpi` for ``W_d`` inflated by ``_W_INFLATION``, then :func:`prove_S` (fills ``details``)."""
    t = time.perf_counter()
    d = A0_exact.shape[0]
    W_inf = MatchedBox(W_d.B, W_d.radius * (1.0 + _W_INFLATION))
    mrpi = maximal_rpi(A0_exact.to_float(), W_inf, region.F, region.b, 2 * d, max_iterations)
    timings["maximal_rpi"] = time.perf_counter() - t
    details["maximal_rpi"] = {"iterations": mrpi.iterations, "converged": mrpi.converged, "rows": len(mrpi.F),
                              "rows_added": mrpi.rows_added, "disturbance_inflation": _W_INFLATION,
                              "shrink_per_level": _SHRINK}
    if mrpi.empty:
        return None, "the maximal RPI set computed in C is empty"
    if not mrpi.converged:
        return None, f"maximal RPI iteration did not converge in {max_iterations} steps"
    S = HPolytope(mrpi.F, mrpi.g)
    t = time.perf_counter()
    details["proofs"], why = prove_S(S, A0_exact, W_d, Z, region, x_min, x_max)
    timings["proofs"] = time.perf_counter() - t
    details["S"] = {"A": S.A.tolist(), "b": S.b.tolist(), "proven": why is None,
                    **_supports_of_S(S.A, S.b, x_min, x_max)}
    if d == 2:
        details["S"]["vertices"] = _vertices(S)
    return (None if why else S), why


def _outer_rpi(A0_exact: Dyadic, W_d: MatchedBox, F: np.ndarray,
               eps_abs: float) -> tuple[RPISet | None, np.ndarray | None, str | None]:
    """``Z`` and its proven support values on the rows of ``F`` (or the reason they are missing)."""
    try:
        Z = minimal_rpi_outer(A0_exact.to_fractions(), W_d, eps=eps_abs, s_max=20000)
    except ValueError as exc:
        return None, None, f"no outer approximation of the minimal RPI set: {exc}"
    try:
        return Z, np.asarray(Z.support_upper(F), float), None
    except (ProofFailed, TypeError, ValueError, ArithmeticError) as exc:
        return Z, None, f"the support of Z is not proven: {exc}"


def prove_S(S: HPolytope, A0_exact: Dyadic, W_d: MatchedBox, Z: RPISet, region: LinearRegion,
             x_min: np.ndarray, x_max: np.ndarray) -> tuple[dict, str | None]:
    """Prove ``S = {F x <= g}`` (X's rows first): RPI for ``x+ = A_0 x + w``, ``w in W_d``, ``S ⊂ C``, ``Z ⊂ S``.

    (i) ``max_{x in S} F_i A_0 x + h_{W_d}(F_i) <= g_i`` for every row;
    (ii) ``max_{x in S} c x <= b`` for every row of ``C`` after X's (X's rows
    are rows of S); (iii) ``h_Z(F_i) <= g_i`` with ``Z.support_upper``.  Each
    maximum by :func:`proven_max` (exact rows ``F_i A_0`` with the exact
    ``A_0``, exact ``h_W``), each comparison exact.

    Returns
    -------
    proofs : per part, whether it holds and its smallest slack.
    failure : the failures joined, or None when all three hold.
    """
    F, g = S.A, S.b
    d = S.dim
    box = np.vstack([np.eye(d), -np.eye(d)]), np.concatenate([x_max, -np.asarray(x_min, float)])
    if len(F) < 2 * d or not (np.array_equal(F[:2 * d], box[0]) and np.array_equal(g[:2 * d], box[1])):
        raise ValueError("S must start with X's rows [I; -I] x <= [x_max; -x_min] (the LP bounds use S ⊂ X)")
    rows_next = (Dyadic.of(F) @ A0_exact).to_fractions()
    hw = _hw_exact(F, W_d)
    out: dict = {}
    failures: list[str] = []

    slack_i = math.inf
    for i in range(len(F)):
        ub, _ = proven_max(F, g, rows_next[i], x_min, x_max)
        if ub is None:
            failures.append(f"invariance LP of row {i} of S failed")
            slack_i = -math.inf
            break
        s = Fraction(float(g[i])) - ub - hw[i]
        slack_i = min(slack_i, float(s))
        if s < 0:
            failures.append(f"S is not proven invariant: row {i} exceeds its bound by {float(-s):.3g}")
            break
    out["invariance"] = {"holds": not failures, "min_slack": _finite(slack_i), "rows": len(F)}

    slack_ii, n_fail = math.inf, len(failures)
    for k in range(2 * S.dim, len(region.F)):
        ub, _ = proven_max(F, g, region.F[k], x_min, x_max)
        s = -math.inf if ub is None else float(Fraction(float(region.b[k])) - ub)
        slack_ii = min(slack_ii, s)
        if ub is None or ub > Fraction(float(region.b[k])):
            failures.append(f"S is not proven inside C along {region.labels[k]}")
            break
    out["S_in_C"] = {"holds": len(failures) == n_fail, "min_slack": _finite(slack_ii),
                     "note": "X's rows are rows of S (exactly)"}

    try:
        hz = np.asarray(Z.support_upper(F), float)
        ok = bool(np.all(hz <= g))
        out["Z_in_S"] = {"holds": ok, "min_slack": float(np.min(g - hz))}
        if not ok:
            failures.append(f"Z is not proven inside S (slack {float(np.min(g - hz)):.3g})")
    except (ProofFailed, TypeError, ValueError, ArithmeticError) as exc:
        out["Z_in_S"] = {"holds": False, "min_slack": None}
        failures.append(f"the support of Z on S's rows is not proven: {exc}")
    return out, ("; ".join(failures) or None)
