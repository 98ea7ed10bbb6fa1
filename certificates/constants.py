"""Constants of the stability analysis, each with a sound and an empirical side.

Lemma ``lem:value_mpc`` (``c1``, ``c2``), Lemma ``lem:stability`` (``c3``,
``gamma``), Proposition ``prop:main_tube`` (``c``, ``c_bar``) and Theorem
``th:asymptotic`` (``c3_hat``, ``delta_g_hat``, ``m``, ``beta``), for a linear
prior in the regulation phase (reference at 0: DESIGN section 4, the
analysis of Proposition 1 applies from the time the reference has reached 0).

The region of the analysis is the invariant tube ``X_c(0) = {V_m <= c}``.
Its outer bound ``E(c) = {x^T P_ell x <= c}`` (``V_m >= x^T P_ell x``, with
``P_ell <= P_ric`` proven by :func:`~certificates.value_function.riccati_lower_bound`)
carries every sound statement:

- ``c``: a proven level with ``E(c)`` inside ``X`` (exact Schur test per
  face) and inside the region ``{x^T Q_f x <= alpha}`` where the terminal
  feedback is admissible (``alpha P_ell - c Q_f >= 0`` exactly) (Lemma
  ``lem:value_mpc``, i);
- ``c2``: on ``X_c(0)`` the feedback ``u = K x`` is admissible, hence
  ``V_m(x) <= x^T P_K x``: ``c2 = lambda_max(P_K)`` of the exact ``P_K``,
  bounded above exactly (a feasible-input bound); the paper's printed
  formula and its corrected ``L_bar^(2i)`` version are reported beside it
  (floats, not proofs);
- ``c3``: ``max |grad_x V(x, u)|`` over ``x in E(c) (+) W'`` and the input
  box, bounded by the dual of a Shor SDP relaxation whose certificate is
  checked in exact rational arithmetic on the exact gradient map;
- ``gamma``, ``c_bar``: exact arithmetic on the sound floats, rounded up.

A sound side is a float only if its proof went through; otherwise it is
None and ``details["not_proven"]`` says why.  ``matrices["P_ric"]`` is the
proven ``P_ell`` (the outer ellipsoid the level ``c`` is about), the plain
float recursion is ``matrices["P_ric_float"]``.

Empirical sides are witnesses inside the same region: states on the
boundary and inside of ``X_c(0)`` (found by bisection on ``V_m``), vertices
of the input box with greedy ascent, and the exact minimum of ``V_m`` over
the faces of ``X`` (a QP per face).  Each reports where it is attained:
``details["witness"]`` of ``c1``, ``c2`` (the state ``x``), ``c3`` and
``c3_hat`` (``x``, ``w`` and the input vertex ``u``), and
``details["argmin_on_faces"]`` of ``c``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np

from controller.governor import Reference
from controller.tracking_mpc import TrackingMPC

from .exact import exact_psd, rational_symmetric_part
from .rounding import float_up, sqrt_up
from .value_function import (
    exact_feedback_value,
    exact_gradient_map,
    exact_reference_input_value,
    generalized_max,
    riccati_lower_bound,
    riccati_value,
)
from .verified import (
    Dyadic,
    ProofFailed,
    dyadic_psd_rounded,
    generalized_max_upper,
    lambda_max_upper_dyadic,
    lambda_min_lower,
    level_in_box,
    level_in_ellipsoid,
)


@dataclass
class Constant:
    """One constant: ``sound`` (proven for its role), ``empirical`` (a witness), ``paper``.

    ``role`` is ``"upper"`` when a valid constant may be larger (Lipschitz
    constants, ``c2``, ``c3``, ``gamma``, ``beta``, ``sigma``) and
    ``"lower"`` when it may be smaller (``c1``, ``c``, ``m``): the best
    possible value lies between ``empirical`` and ``sound``.
    """

    sound: float | None
    empirical: float | None
    paper: float | None
    method: str
    role: str = "upper"
    details: dict = field(default_factory=dict)

    def side(self, which: str) -> float | None:
        return self.sound if which == "sound" else self.empirical

    def gap(self) -> float | None:
        """How much a better proof could still win (>= 1), or None."""
        if self.sound is None or self.empirical is None:
            return None
        s, e = float(self.sound), float(self.empirical)
        if self.role == "upper":
            return s / e if e > 0 else (1.0 if s == e else math.inf)
        return e / s if s > 0 else (1.0 if s == e else math.inf)

    def to_dict(self) -> dict:
        out = {"sound": self.sound, "empirical": self.empirical, "paper": self.paper,
               "method": self.method, "role": self.role, "gap": self.gap()}
        if self.details:
            out["details"] = self.details
        return out


# --------------------------------------------------------------------------- c3 by SDP


def _input_box(u_max: np.ndarray, ua_max: np.ndarray, u_prime: np.ndarray, N: int) -> np.ndarray:
    """Half-widths of the fixed inputs ``v``: ``|v_0 + u^a| <= u_max`` and later ``v_i in U'``.

    ``|v_0| <= u_max + u^a_max``: the float sum is rounded up.
    """
    first = np.array([float_up(Fraction(float(a)) + Fraction(float(c)))
                      for a, c in zip(np.ravel(u_max), np.ravel(ua_max))])
    return np.concatenate([first] + [np.asarray(u_prime, float)] * (N - 1))


def _w_matrix(W, d: int) -> tuple[np.ndarray, np.ndarray, str]:
    """``w = E v`` with ``v`` in a box of half-widths ``r`` (matched) or a ball (``r`` scalar)."""
    from .tightening import Ball, MatchedBox

    if isinstance(W, MatchedBox):
        return np.asarray(W.B, float), np.asarray(W.radius, float), "box"
    if isinstance(W, Ball):
        return np.eye(d), np.array([float(W.radius)]), "ball"
    raise TypeError(f"unsupported disturbance set {type(W).__name__}")


def _exact_L(G, H, E) -> Dyadic:
    """``L = [G, G E, H]`` exactly (``G, H`` Dyadic or floats at their binary value, ``E`` floats)."""
    Gd, Hd, Ed = Dyadic.of(G), Dyadic.of(H), Dyadic.of(np.asarray(E, float))
    return Dyadic.hstack([Gd, Gd @ Ed, Hd])


def shor_certificate_holds(L, d: int, P_ell, a0: float, diag2) -> bool:
    """Exact proof of ``blkdiag(a0 P_ell, diag(diag2)) - L^T L >= 0`` (``L`` of shape ``(k, d + len(diag2))``).

    With ``L = [L1, L2]`` (``L1`` the first ``d`` columns), ``D2 = diag(diag2) >
    0`` and floats ``t_j >= 1/D2_j`` (rounded up):
    ``[[a0 P_ell, L1^T], [L1, I - L2 diag(t) L2^T]] >= 0`` implies the same with
    ``diag(t)`` replaced by ``D2^{-1}`` (it only grows), which is the Schur
    complement of ``D2`` in ``[[D, L^T], [L, I]]``; that matrix is then PSD, and
    so is its Schur complement ``D - L^T L``.  The test is one exact ``LDL^T``
    of size ``k + d`` (``k = d`` here) instead of ``d + nv + N m``.
    """
    Ld = Dyadic.of(L)
    k = Ld.shape[0]
    diag2 = [float(v) for v in diag2]
    if any(not (v > 0 and math.isfinite(v)) for v in diag2) or not (a0 >= 0 and math.isfinite(a0)):
        return False
    t = Dyadic.of(np.array([float_up(1 / Fraction(v)) for v in diag2], dtype=object).reshape(1, -1))
    L1, L2 = Ld[:, :d], Ld[:, d:]
    S = Dyadic.eye(k) - (L2 * t) @ L2.T
    D1 = Dyadic.of(np.asarray(P_ell, float)) * Dyadic.of(float(a0))
    M = Dyadic.block([[D1, L1.T], [L1, S]])
    return dyadic_psd_rounded(M)


def _norm_up(v: Dyadic) -> Fraction:
    """An exact rational ``>= |v|_2`` (a float, from the exact sum of squares)."""
    s = sum(int(x) * int(x) for x in v.m.reshape(-1))
    return Fraction(sqrt_up(Fraction(s) * Fraction(2) ** (2 * v.e)))


def gradient_norm_bound_sdp(G, H, P_ell, level, E, r, w_kind, b) -> tuple[float | None, dict]:
    """Sound bound of ``max |G (y + E v) + H u|`` over ``y^T P y <= level``, ``v``, ``|u_j| <= b_j``.

    ``G, H``: exact matrices (:class:`~certificates.verified.Dyadic`, e.g. from
    :func:`~certificates.value_function.exact_gradient_map`) or floats, taken at
    their exact binary value; ``P_ell``, ``level``, ``E``, ``r``, ``b``: floats,
    exact.  ``v`` ranges over the box ``|v_j| <= r_j`` (``w_kind = "box"``) or
    the ball ``|v| <= r[0]`` (``"ball"``).

    The dual of the Shor relaxation: multipliers with
    ``D = blkdiag(l0 P, diag(lv) or lw I, diag(mu)) >= L^T L``,
    ``L = [G, G E, H]``, give ``|L z|^2 <= z^T D z <= l0 level + r^2 . lv + b^2 . mu``
    on the set.  The float SDP solution is repaired (a diagonal shift sized by
    its float violation, then growing inflations) until ``D - L^T L >= 0`` is
    proven exactly (:func:`shor_certificate_holds`) for the exact ``L``; the
    bound is ``sqrt`` of the exact value of the objective, rounded up.  If no
    inflation is proven, the triangle inequality (each norm proven, see
    :func:`gradient_norm_bound_triangle`) is the sound side, or None.
    """
    import cvxpy as cp
    from controller.cvx import solve

    Ld = _exact_L(G, H, E)
    Lf = Ld.to_float()
    Pf = np.asarray(P_ell, float)
    d = Pf.shape[0]
    E = np.asarray(E, float)
    nv = E.shape[1]
    nu = Lf.shape[1] - d - nv
    r = np.asarray(r, float).reshape(-1)
    b = np.asarray(b, float).reshape(-1)
    l0 = cp.Variable(nonneg=True)
    lv = cp.Variable(nv if w_kind == "box" else 1, nonneg=True)
    mu = cp.Variable(nu, nonneg=True)
    Dv = cp.diag(lv) if w_kind == "box" else lv[0] * np.eye(nv)
    D = cp.bmat([
        [l0 * Pf, np.zeros((d, nv)), np.zeros((d, nu))],
        [np.zeros((nv, d)), Dv, np.zeros((nv, nu))],
        [np.zeros((nu, d)), np.zeros((nu, nv)), cp.diag(mu)],
    ])
    n = d + nv + nu
    k = Lf.shape[0]
    big = cp.bmat([[D, Lf.T], [Lf, np.eye(k)]])
    rv = r**2 if w_kind == "box" else np.array([r[0] ** 2])
    obj = l0 * float(level) + rv @ lv + (b**2) @ mu
    prob = cp.Problem(cp.Minimize(obj), [0.5 * (big + big.T) >> 0])
    try:
        solve(prob, cp.CLARABEL)
    except cp.error.SolverError:
        pass
    solved = l0.value is not None and lv.value is not None and mu.value is not None
    vals = [max(float(l0.value), 0.0), np.maximum(np.asarray(lv.value, float), 0.0), np.maximum(np.asarray(mu.value, float), 0.0)] if solved else None
    scale = max(1.0, float(np.abs(Lf).max()) ** 2)
    lq, rq, bq = Fraction(float(level)), [Fraction(float(v)) for v in r], [Fraction(float(v)) for v in b]

    def candidates():
        """Repaired multipliers, cheapest first: the SDP's solution violates D >= L^T L by up to its tolerance."""
        if not solved:
            return
        a0s, avs, ams = vals
        # 1. A targeted shift: sigma on the diagonal (sigma / lambda_min(P) on the l0 P block), sigma from
        #    the float margin of the solution, grown until the exact test passes.
        diag2 = np.concatenate([avs if w_kind == "box" else np.full(nv, avs[0]), ams])
        Dm = np.zeros((n, n))
        Dm[:d, :d] = a0s * Pf
        Dm[d:, d:] = np.diag(diag2)
        try:
            viol = max(0.0, -float(np.linalg.eigvalsh(Dm - Lf.T @ Lf).min()))
            p_min = float(np.linalg.eigvalsh(Pf).min())
        except np.linalg.LinAlgError:
            viol, p_min = math.nan, math.nan
        if math.isfinite(viol) and p_min > 0:
            for k in range(8):
                sigma = viol * (1.0 + 0.25 * 2**k) + scale * 10.0 ** (k - 13)
                yield f"shift {sigma:.3g}", a0s + sigma / p_min, avs + sigma, ams + sigma
        # 2. Relative and absolute inflation of every multiplier.
        for infl in (1e-9, 1e-7, 1e-5, 1e-3, 1e-2):
            yield f"inflation {infl:g}", a0s * (1 + infl) + infl * scale, avs * (1 + infl) + infl * scale, ams * (1 + infl) + infl * scale

    for how, a0, av, am in candidates():
        a0 = float(a0)
        diag2 = np.concatenate([av if w_kind == "box" else np.full(nv, av[0]), am])
        if shor_certificate_holds(Ld, d, Pf, a0, diag2):
            # The objective at the proven multipliers, exactly; its square root rounded up.
            if w_kind == "box":
                wv = sum((Fraction(float(a)) * rj * rj for a, rj in zip(av, rq)), Fraction(0))
            else:
                wv = Fraction(float(av[0])) * rq[0] * rq[0]
            bound2 = Fraction(a0) * lq + wv + sum((Fraction(float(a)) * bj * bj for a, bj in zip(am, bq)), Fraction(0))
            return sqrt_up(bound2), {
                "sdp_value": float(prob.value), "repair": how, "exact": True, "size": n,
                "check": "exact LDL^T of the Schur-reduced certificate on the exact L = [G, G E, H]",
            }
    tri, tri_info = gradient_norm_bound_triangle(Ld, d, Pf, level, E, r, w_kind, b)
    return tri, {"sdp_value": float(prob.value) if solved and prob.value is not None else None, "exact": False,
                 "fallback": "triangle inequality" + ("" if solved else f" (the SDP failed: {prob.status})"), **tri_info}


def gradient_norm_bound_triangle(L, d: int, P_ell, level, E, r, w_kind, b) -> tuple[float | None, dict]:
    """``|G y| + |G E v| + |H u|`` bounded part by part, each proven; None if a part is not proven.

    ``|G y| <= sqrt(t level)`` with ``t P_ell - G^T G >= 0`` proven exactly
    (:func:`~certificates.verified.generalized_max_upper`); ``|G E v| <= sum_j
    r_j |G E_j|`` (box) or ``r |G|_2`` (ball, ``|G|_2^2 <= lambda_max(G^T G)``
    proven); ``|H u| <= sum_j b_j |H_j|``; every norm from the exact sum of
    squares, rounded up, and the sum exact, rounded up.
    """
    Ld = Dyadic.of(L)
    E = np.asarray(E, float)
    nv = E.shape[1]
    G, GE, H = Ld[:, :d], Ld[:, d:d + nv], Ld[:, d + nv:]
    GtG = G.T @ G
    try:
        t = generalized_max_upper(GtG, np.asarray(P_ell, float))
    except (ProofFailed, ValueError) as exc:
        return None, {"triangle": f"not proven: {exc}"}
    y_part = Fraction(sqrt_up(Fraction(t) * Fraction(float(level))))
    r = np.asarray(r, float).reshape(-1)
    if w_kind == "box":
        w_part = sum((Fraction(float(rj)) * _norm_up(GE[:, j]) for j, rj in enumerate(r)), Fraction(0))
    else:
        w_part = Fraction(float(r[0])) * Fraction(sqrt_up(max(Fraction(lambda_max_upper_dyadic(GtG)), Fraction(0))))
    b = np.asarray(b, float).reshape(-1)
    u_part = sum((Fraction(float(bj)) * _norm_up(H[:, j]) for j, bj in enumerate(b)), Fraction(0))
    return float_up(y_part + w_part + u_part), {"triangle": "proven part by part"}


def _max_over_box_greedy(g: np.ndarray, H: np.ndarray, b: np.ndarray, sweeps: int = 4) -> tuple[float, np.ndarray]:
    """A vertex ``u`` of the box ``|u| <= b`` with large ``|g + H u|`` (coordinate flips), and that norm: a witness."""
    u = np.sign(H.T @ g)
    u[u == 0] = 1.0
    u = u * b
    v = g + H @ u
    best = float(v @ v)
    for _ in range(sweeps):
        improved = False
        for j in range(b.size):
            cand = v - 2.0 * H[:, j] * u[j]
            val = float(cand @ cand)
            if val > best:
                best, v = val, cand
                u[j] = -u[j]
                improved = True
        if not improved:
            break
    return math.sqrt(best), u


def _w_points(E: np.ndarray, r: np.ndarray, w_kind: str, rng: np.random.Generator) -> np.ndarray:
    """Points of ``W'`` for the empirical ``c3``: every vertex ``E v`` of a box (``v_j = +-r_j``), or 16 points of a
    ball's sphere of radius ``r[0]``; without a finite radius only ``w = 0``, a point of every ``W'``."""
    if w_kind == "box":
        corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * r.size)).reshape(r.size, -1).T * r
        return corners @ E.T
    return _directions(E.shape[0], 16, rng) * (r[0] if np.isfinite(r[0]) else 0.0)


def _empirical_gradient_norm(G: np.ndarray, H: np.ndarray, b: np.ndarray, ys, wpts) -> tuple[float, dict | None]:
    """``max |G (y + w) + H u|`` over the states ``y``, the points ``w`` and greedy input vertices ``u``, with the
    witness ``{"x": y, "w": w, "u": u}`` that attains it (None if every norm is 0)."""
    best, witness = 0.0, None
    for y in ys:
        for w in wpts:
            val, u = _max_over_box_greedy(G @ (y + w), H, b)
            if val > best:
                best, witness = val, {"x": [float(v) for v in y], "w": [float(v) for v in w],
                                      "u": [float(v) for v in u]}
    return best, witness


def _ratio_witness(values: np.ndarray, pts: np.ndarray, pick) -> tuple[float | None, dict]:
    """``pick`` (``np.argmin`` or ``np.argmax``) of ``values / |x|^2`` over the sample points away from 0, and the
    state ``x`` where it is attained; None without such a point (a level of 0)."""
    nrm2 = np.sum(pts**2, axis=1)
    ok = np.flatnonzero(nrm2 > 1e-16)
    if not ok.size:
        return None, {"x": None, "reason": "no sample away from the origin (the level is 0)"}
    i = ok[pick(values[ok] / nrm2[ok])]
    return float(values[i] / nrm2[i]), {"x": [float(v) for v in pts[i]]}


# --------------------------------------------------------------------------- formulas of the constants


def gamma_of(c1: float | None, c2: float | None) -> float | None:
    """``gamma = 1 - c1/c2`` in floats (an empirical or a paper side); None without ``c1`` or a positive ``c2``."""
    return None if (c1 is None or c2 is None or not c2 > 0) else 1.0 - c1 / c2


def gamma_upper(c1: float | None, c2: float | None) -> float | None:
    """Sound ``gamma``: ``1 - c1/c2`` exactly from a sound lower ``c1`` and upper ``c2``, rounded up; None unless
    both are finite and ``c2 > 0``."""
    if c1 is None or c2 is None or not (c2 > 0 and math.isfinite(c2) and math.isfinite(c1)):
        return None
    return float_up(1 - Fraction(c1) / Fraction(c2))


def c_bar_of(c1, c2, c3, w) -> float | None:
    """``c_bar = c2 c3 w / c1`` in floats (Proposition ``prop:main_tube``); None without every factor or ``c1 > 0``."""
    if None in (c1, c2, c3, w) or not c1 > 0:
        return None
    return c2 * c3 * w / c1


def c_bar_upper(c1, c2, c3, w) -> float | None:
    """Sound ``c_bar``: exact from the sound floats (``c1`` lower, the others upper), rounded up; None unless every
    factor is finite and ``c1 > 0``."""
    if None in (c1, c2, c3, w) or not c1 > 0 or not all(math.isfinite(float(v)) for v in (c1, c2, c3, w)):
        return None
    return float_up(Fraction(c2) * Fraction(c3) * Fraction(float(w)) / Fraction(c1))


# --------------------------------------------------------------------------- level set sampling


class _Regulator:
    """``V_m`` at zero reference for a fixed ``u^a`` (the regulation phase)."""

    def __init__(self, A, B, Q, R, Q_f, N, u_max, u_prime) -> None:
        self.mpc = TrackingMPC(A, B, Q, R, Q_f, N, u_max, u_prime, Reference.zero(A.shape[0], B.shape[1]))
        self.m = B.shape[1]
        self.Q, self.R = Q, R
        self.solves = 0

    def solve(self, x, ua=None):
        self.solves += 1
        return self.mpc.solve(0, np.asarray(x, float), np.zeros(self.m) if ua is None else ua)

    def value(self, x, ua=None) -> float:
        return self.solve(x, ua).value


def _directions(d: int, n: int, rng: np.random.Generator) -> np.ndarray:
    if d == 2:
        th = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
        return np.column_stack([np.cos(th), np.sin(th)])
    a = rng.standard_normal((n, d))
    a = np.vstack([a, np.eye(d), -np.eye(d)])
    return a / np.linalg.norm(a, axis=1, keepdims=True)


def level_set_points(reg: _Regulator, P_ric: np.ndarray, level: float, n_dirs: int, rng, iters: int = 24):
    """Points on the boundary of ``X_level(0) = {V_m <= level}`` and inside it, by bisection on rays."""
    d = P_ric.shape[0]
    dirs = _directions(d, n_dirs, rng)
    boundary = []
    for a in dirs:
        y = a * math.sqrt(level / float(a @ P_ric @ a))  # on E(level), which contains the level set
        lo, hi = 0.0, 1.0
        if reg.value(y) <= level:
            lo = 1.0
        else:
            for _ in range(iters):
                mid = 0.5 * (lo + hi)
                if reg.value(mid * y) <= level:
                    lo = mid
                else:
                    hi = mid
        boundary.append(lo * y)
    boundary = np.array(boundary)
    inner = np.vstack([boundary * s for s in (0.05, 0.25, 0.5, 0.75)])
    return boundary, inner


def _min_value_on_faces(A, B, Q, R, Q_f, N, x_min, x_max, first_box, u_prime) -> tuple[float, np.ndarray]:
    """``min V(x, u)`` over the boundary of ``X`` (a QP per face): the level where ``X_c(0)`` touches it."""
    import cvxpy as cp
    from controller.cvx import solve

    d, m = B.shape
    best, arg = math.inf, None
    for j in range(d):
        for side, val in (("max", x_max[j]), ("min", x_min[j])):
            x = cp.Variable((N + 1, d))
            u = cp.Variable((N, m))
            cost = cp.quad_form(x[N], Q_f) + sum(cp.quad_form(x[i], Q) + cp.quad_form(u[i], R) for i in range(N))
            cons = [x[1:].T == A @ x[:-1].T + B @ u.T, x[0, j] == val, x[0] >= x_min, x[0] <= x_max,
                    cp.abs(u[0]) <= first_box]
            if N > 1:
                cons.append(cp.abs(u[1:]) <= np.tile(u_prime, (N - 1, 1)))
            prob = cp.Problem(cp.Minimize(cost), cons)
            try:
                solve(prob, cp.CLARABEL)
            except cp.error.SolverError:
                continue  # no witness from this face
            if prob.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) and prob.value is not None and prob.value < best:
                best, arg = float(prob.value), np.array(x.value[0])
    return best, arg


# --------------------------------------------------------------------------- all constants


@dataclass
class ValueConstants:
    constants: dict[str, Constant]
    matrices: dict[str, np.ndarray]
    samples: dict[str, np.ndarray]
    timings: dict[str, float]


def value_constants(
    A: np.ndarray,
    B: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    N: int,
    u_max: np.ndarray,
    ingredients,
    x_min: np.ndarray,
    x_max: np.ndarray,
    w_prime: tuple[float, float, float],
    n_dirs: int | None = None,
    seed: int = 0,
) -> ValueConstants:
    """``c1, c2, c3, gamma, c, c_bar, c3_hat`` for one controller's ingredients.

    ``w_prime`` is ``(sound, empirical, paper)`` of ``delta_g u^a_max + w_max``.
    """
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    rng = np.random.default_rng(seed)
    d, m = B.shape
    term = ingredients.terminal
    K, Q_f, alpha = np.asarray(term.K, float), np.asarray(term.Q_f, float), float(term.alpha)
    u_prime = np.asarray(ingredients.u_prime, float)
    ua_max = np.asarray(ingredients.bounds.ua_max_i, float)
    n_dirs = n_dirs or (256 if d == 2 else 96 * d)

    t0 = time.perf_counter()
    P_ric = riccati_value(A, B, Q, R, Q_f, N)  # float, for sampling and comparison only
    # E(c) = {x^T P_ell x <= c} contains X_c(0): V_m(x) >= x^T P_ell x, proven (riccati_lower_bound).
    try:
        lower = riccati_lower_bound(A, B, Q, R, Q_f, N)
        P_ell, P_ell_info = lower.P, lower.to_dict()
        P_ell_info["relative_gap_to_float_riccati"] = float(np.max(np.abs(P_ric - P_ell)) / max(np.max(np.abs(P_ric)), 1e-300))
    except ProofFailed as exc:
        P_ell, P_ell_info = None, {"proven": False, "reason": str(exc)}
    P_K_exact = exact_feedback_value(A, B, Q, R, Q_f, K, N)
    M_exact = exact_reference_input_value(A, Q, Q_f, N)
    P_K, M = P_K_exact.to_float(), M_exact.to_float()
    timings["proofs_value_s"] = time.perf_counter() - t0
    P_samp = P_ell if P_ell is not None else P_ric
    reg = _Regulator(A, B, Q, R, Q_f, N, u_max, u_prime)
    consts: dict[str, Constant] = {}

    # ---- c: the invariant level, proven (exact Schur tests for the faces of X, exact alpha P - c Q_f >= 0).
    t0 = time.perf_counter()
    rad2 = np.diag(np.linalg.inv(P_samp))
    faces = [lim**2 / rad2[j] if (x_min[j] < 0 < x_max[j]) else 0.0 for j in range(d) for lim in (x_max[j], x_min[j])]
    c_X_float = min(faces)
    c_K_float = alpha / generalized_max(Q_f, P_samp)
    c_details = {"alpha": alpha, "c_X_float": float(c_X_float), "c_K_float": float(c_K_float), "P_ell": P_ell_info}
    c_sound = None
    if P_ell is not None:
        try:
            c_X = level_in_box(P_ell, x_min, x_max)
            c_K = level_in_ellipsoid(P_ell, rational_symmetric_part(Q_f), alpha)
            c_sound = float(min(c_X, c_K))
            c_details.update({"c_X": float(c_X), "c_K": float(c_K)})
        except (ProofFailed, ValueError) as exc:
            c_details["not_proven"] = str(exc)
    else:
        c_details["not_proven"] = "no proven quadratic lower bound of V_m: " + P_ell_info["reason"]
    timings["c_proof_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    first_box = u_max + ua_max
    c_face, x_face = _min_value_on_faces(A, B, Q, R, Q_f, N, x_min, x_max, first_box, u_prime)
    timings["c_faces_s"] = time.perf_counter() - t0
    c_emp = min(alpha, c_face)
    c_details.update({"min_V_on_faces": c_face,
                      "argmin_on_faces": None if x_face is None else [float(v) for v in x_face]})
    consts["c"] = Constant(
        sound=c_sound, empirical=c_emp, paper=None, role="lower",
        method=(
            "sound: a level c with E(c) = {x^T P_ell x <= c} inside X (exact Schur test per face) and inside "
            "{x^T Q_f x <= alpha} (alpha P_ell - c Q_f >= 0 exactly), where V_m >= x^T P_ell x is proven by an "
            "exactly checked Riccati recursion (P_ell <= P_ric); empirical: min(alpha, min of V_m over the faces "
            "of X by QP)"
        ),
        details=c_details,
    )

    # ---- samples of X_c(0) (at the proven level, or at the float one when no level is proven).
    t0 = time.perf_counter()
    level = c_sound if c_sound is not None else float(min(c_X_float, c_K_float))
    boundary, inner = level_set_points(reg, P_samp, level, n_dirs, rng)
    pts = np.vstack([boundary, inner])
    sols = [reg.solve(x) for x in pts]
    timings["level_set_s"] = time.perf_counter() - t0
    V = np.array([s.value for s in sols])
    stage = np.array([x @ Q @ x + s.u[0] @ R @ s.u[0] for x, s in zip(pts, sols)])
    c1_e, c1_witness = _ratio_witness(stage, pts, np.argmin)
    c2_e, c2_witness = _ratio_witness(V, pts, np.argmax)

    # ---- c1 = lambda_min(Q), proven: Q - c1 I >= 0 exactly.
    c1_float = float(np.linalg.eigvalsh(0.5 * (Q + Q.T)).min())
    Q_sym = rational_symmetric_part(Q)
    c1_details: dict = {"witness": c1_witness}
    try:
        c1_s = lambda_min_lower(Q_sym)
        if c1_s < 0:
            c1_s = 0.0 if exact_psd(Q_sym).holds else None
            if c1_s is None:
                c1_details["not_proven"] = "Q is not positive semidefinite"
    except ProofFailed as exc:
        c1_s, c1_details["not_proven"] = None, str(exc)
    consts["c1"] = Constant(
        sound=c1_s, empirical=c1_e, paper=c1_float, role="lower",
        method="sound: lambda_min(Q), Q - c1 I >= 0 checked exactly; empirical: min over X_c(0) samples of c_s(x, u*)/|x|^2 "
               "(attained at details.witness.x)",
        details=c1_details,
    )

    # ---- c2 = lambda_max(P_K) of the exact P_K, rounded up.
    L_f = float(np.linalg.norm(A, 2))
    lam_Qf = float(np.linalg.eigvalsh(Q_f).max())
    lam_Q = float(np.linalg.eigvalsh(Q).max())
    c2_paper = L_f**N * lam_Qf + sum(L_f**i * lam_Q for i in range(N))
    c2_corrected = L_f ** (2 * N) * lam_Qf + sum(L_f ** (2 * i) * lam_Q for i in range(N))
    c2_zero = lambda_max_upper_dyadic(M_exact)
    # The feedback bound needs u = K x admissible on X_c(0): Assumption 1 (decrease and inclusion) proven.
    a1_ok = bool(term.exact and term.alpha_exact)
    c2_s = min(lambda_max_upper_dyadic(P_K_exact), c2_zero) if a1_ok else c2_zero
    consts["c2"] = Constant(
        sound=c2_s, empirical=c2_e, paper=c2_paper,
        method=(
            ("sound: the smaller of lambda_max(P_K), the cost of the admissible terminal feedback u = K x on X_c(0) "
             "(Assumption 1 proven), and lambda_max of the zero-input cost (always feasible), both exact in rationals "
             "(A_K = A + B K exact), the eigenvalue bounds proven exactly; " if a1_ok else
             "sound: lambda_max of the exact zero-input cost (always feasible: V_m(x) <= x^T M x for every x), proven "
             "exactly; the feedback bound lambda_max(P_K) is not used: Assumption 1 is not proven; ")
            +
            "empirical: max over X_c(0) samples of V_m(x)/|x|^2; paper: L_bar^N lambda_max(Q_f) + sum L_bar^i lambda_max(Q)"
        ),
        details={"corrected_formula": c2_corrected, "global_reference_input": c2_zero, "witness": c2_witness,
                 "L_bar": L_f,
                 "note": "the paper's formula uses L_bar^i where its proof bounds squared distances by L_bar^(2i); "
                         "corrected_formula (floating point, not a proven bound) is the paper's argument with "
                         "L_bar^(2i); global_reference_input (lambda_max of the exact zero-input cost, proven upper "
                         "bound) holds for every x"},
    )

    # ---- gamma = 1 - c1/c2: exact from the sound floats, rounded up.
    consts["gamma"] = Constant(
        sound=gamma_upper(c1_s, c2_s),
        empirical=gamma_of(consts["c1"].empirical, consts["c2"].empirical),
        paper=gamma_of(c1_float, c2_paper),
        method="gamma = 1 - c1/c2 (Lemma lem:stability, iv); sound side exact from the sound c1, c2, rounded up",
    )

    # ---- c3 on X_c(0) + W' (sound by SDP with an exact certificate for the exact G, H; empirical by sampling).
    t0 = time.perf_counter()
    G_exact, H_exact = exact_gradient_map(A, B, Q, Q_f, N)
    G, H = G_exact.to_float(), H_exact.to_float()
    timings["gradient_map_s"] = time.perf_counter() - t0
    if ingredients.W is not None:
        E, r, w_kind = _w_matrix(ingredients.W, d)
    else:
        E, r, w_kind = np.eye(d), np.array([w_prime[0] if w_prime[0] is not None else math.inf]), "ball"
    b = _input_box(u_max, ua_max, u_prime, N)

    def c3_pair(level_s: float | None, pts_e: np.ndarray):
        if level_s is None or P_ell is None:
            sound, info = None, {"not_proven": "no proven level c (or no proven outer ellipsoid of X_c(0))"}
        elif not np.all(np.isfinite(r)):
            sound, info = None, {"not_proven": "no sound bound of the disturbance"}
        else:
            sound, info = gradient_norm_bound_sdp(G_exact, H_exact, P_ell, level_s, E, r, w_kind, b)
        emp, witness = _empirical_gradient_norm(G, H, b, pts_e, _w_points(E, r, w_kind, rng))
        return sound, emp, {**info, "witness": witness}

    t0 = time.perf_counter()
    c3_s, c3_e, c3_info = c3_pair(c_sound, boundary)
    timings["c3_s"] = time.perf_counter() - t0
    consts["c3"] = Constant(
        sound=c3_s, empirical=c3_e, paper=None,
        method=(
            "Lipschitz constant in x of V_m(x, u) for fixed inputs (proof of lem:stability, iii) on X_c(0) + W': "
            "sound: dual of a Shor SDP over E(c) + W' and the input box, certificate checked exactly on the exact "
            "gradient map, bound rounded up; empirical: max |grad_x V| at boundary points of X_c(0) plus vertices "
            "of W', greedy input vertices"
        ),
        details=c3_info,
    )

    # ---- c_bar and the attractive level c_hat.
    consts["c_bar"] = Constant(
        sound=c_bar_upper(c1_s, c2_s, c3_s, w_prime[0]),
        empirical=c_bar_of(consts["c1"].empirical, consts["c2"].empirical, c3_e, w_prime[1]),
        paper=c_bar_of(c1_float, c2_paper, c3_s, w_prime[2]),
        method="c_bar = c2 c3 (delta_g u^a_max + w_max) / c1 (Proposition prop:main_tube), sound side exact from "
               "the sound constants, rounded up; paper side with the paper's c2",
    )
    cbar_s = consts["c_bar"].sound
    # c_hat = min(c, c_bar): the sound c3_hat is taken on the level min(c_sound, c_bar_sound) >= min(c, c_bar_true).
    chat_s = None if c_sound is None else min(c_sound, cbar_s if cbar_s is not None else math.inf)
    chat_e = min(consts["c"].empirical, consts["c_bar"].empirical or math.inf)
    t0 = time.perf_counter()
    if chat_s is not None and chat_s < c_sound * (1 - 1e-6):
        b_hat, _ = level_set_points(reg, P_samp, chat_s, max(32, n_dirs // 4), rng)
        c3h_s, c3h_e, c3h_info = c3_pair(chat_s, b_hat)
    else:
        c3h_s, c3h_e, c3h_info = c3_s, c3_e, {"same_as": "c3 (c_hat = c)", "witness": c3_info["witness"]}
    timings["c3_hat_s"] = time.perf_counter() - t0
    samples = {"X_c": boundary}
    if d == 2 and cbar_s is not None and math.isfinite(cbar_s):
        samples["X_c_bar"], _ = level_set_points(reg, P_samp, cbar_s, 96, rng)
    consts["c3_hat"] = Constant(
        sound=c3h_s, empirical=c3h_e, paper=None,
        method="c3 on X_c_hat(0) + W' with c_hat = min(c, c_bar) (before Theorem th:asymptotic)",
        details={"c_hat_sound": chat_s, "c_hat_empirical": chat_e, **c3h_info},
    )
    timings["total_s"] = time.perf_counter() - t_start
    timings["mpc_solves"] = reg.solves
    return ValueConstants(
        constants=consts,
        # "P_ric" is the outer ellipsoid {x^T P x <= c} of X_c(0) that the sound level c is proven for
        # (the proven lower bound P_ell <= P_ric); the plain float recursion is "P_ric_float".
        matrices={"P_ric": P_samp, "P_ell": P_ell, "P_ric_float": P_ric, "P_K": P_K, "M": M, "G": G},
        samples=samples,
        timings=timings,
    )
