"""Terminal ingredients of Assumption ``as:stability`` for a linear prior.

Setting: nominal model ``x+ = A x + B u``, stage cost
``c_s(x, u) = x^T Q x + u^T R u``, terminal cost ``c_f(x) = x^T Q_f x`` with
``Q_f > 0``, terminal set ``X_f = {x : c_f(x) <= alpha}`` and terminal control
``u' = K x`` (gain of ``u = K x``: note the sign), required to lie in
``U' = {|u_i| <= u_prime_i}`` on ``X_f``.

Assumption ``as:stability`` then holds when

1. (decrease) ``D = (A+BK)^T Q_f (A+BK) - Q_f + Q + K^T R K <= 0``, which
   gives ``c_f(Ax + Bu') - c_f(x) <= -c_s(x, u')`` for *every* x, and
2. (inputs) ``|K_i x| <= u_prime_i`` for all x in ``X_f``, i.e.
   ``alpha * K_i Q_f^{-1} K_i^T <= u_prime_i^2`` for every row ``K_i``.

Two designs are offered, :func:`dare_terminal` (LQR cost-to-go, slightly
inflated) and :func:`lmi_terminal` (largest-volume ellipsoid, an SDP).  Both
re-check (1), ``Q_f > 0`` and (2) in exact rational arithmetic
(:mod:`certificates.exact`) on the float matrices they return, and say so in
``exact`` / ``alpha_exact``; they never report a proof they do not have.

On the volume of the two sets.  The LMI maximises ``log det S`` over
``{(S, Y) : decrease holds for Q_f = S^{-1}, K = Y S^{-1}; inputs hold on
{x^T S^{-1} x <= 1}}``: it normalises ``alpha = 1`` and so ties the *size*
of its set to the *scale* of the terminal cost.  Every feasible ``Q_f``
satisfies ``Q_f >= P`` (P the DARE solution: ``x^T Q_f x`` bounds the
infinite-horizon cost of ``u = K x``), hence ``S <= P^{-1}``:

* if ``alpha_P = terminal_alpha(K_lqr, P) >= 1`` the optimum is ``S = P^{-1}``
  and its own set ``{x^T P x <= 1}`` is *smaller* than the DARE set
  ``{x^T P x <= alpha_P}`` (so "LMI volume >= DARE volume" is false for the
  set at ``alpha = 1``);
* if ``alpha_P < 1`` the DARE set equals ``{x^T (P/alpha_P) x <= 1}``, a
  feasible point of the LMI, so the LMI set is at least as large.

This module reports for the LMI, as for the DARE, the largest level ``alpha``
of the returned ``Q_f`` that respects the inputs (:func:`terminal_alpha`,
about 1 when the input constraint is active, ``alpha_P`` in the first case).
With that alpha the LMI set is never smaller than the DARE set, up to solver
tolerance and back-off, by the two cases above.  ``details["log_det_S"]``
keeps the LMI's own objective.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg as sla

from certificates.jsonable import jsonable as _jsonable
from certificates.exact import (
    ExactCheck,
    exact_nsd,
    exact_psd,
    rational_matmul,
    rational_symmetric_part,
    to_rational,
)

__all__ = [
    "TerminalIngredients",
    "TerminalDesignError",
    "dare_terminal",
    "lmi_terminal",
    "assess_terminal",
    "terminal_alpha",
    "alpha_inclusion_exact",
    "decrease_matrix",
    "check_decrease",
    "terminal_set_log_volume",
    "assumption1_verdict",
    "psd_sqrt",
]

#: float margin below which a not-proven decrease is "inconclusive", not "refuted"
VERDICT_TOLERANCE = 1e-9

#: relative back-off factors tried, in order, when the exact check fails
_BACKOFF_STEPS = (1e-9, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3)

#: relative shrink factors tried for alpha (the first is the default rounding)
_ALPHA_SHRINKS = (1e-9, 1e-8, 1e-7)


class TerminalDesignError(RuntimeError):
    """The terminal ingredients could not be computed (solver failure, ...)."""


# ---------------------------------------------------------------------------
# result type
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class TerminalIngredients:
    """Terminal ingredients and what is proven about them.

    method           "dare" or "lmi"
    K                (m, d) gain of the terminal control u' = K x
    Q_f              (d, d) terminal cost matrix (exactly symmetric)
    alpha            level of X_f = {x^T Q_f x <= alpha}; +inf if K = 0
    decrease_margin  largest eigenvalue of the decrease matrix D (computed
                     from the exact rational D), <= 0 when the decrease holds
    exact            D <= 0 and Q_f > 0 proven in exact rational arithmetic
    alpha_exact      |K_i x| <= u_prime_i on X_f proven exactly
    details          method specifics; ``details["timings"]`` (solve times) is
                     left out of :meth:`to_dict` so that certificates stay
                     deterministic
    """

    method: str
    K: np.ndarray
    Q_f: np.ndarray
    alpha: float
    decrease_margin: float
    exact: bool
    alpha_exact: bool
    details: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("K", "Q_f"):
            a = np.array(getattr(self, name), dtype=float, copy=True)
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    def to_dict(self) -> dict:
        """JSON-ready dict (lists, floats; alpha = +inf becomes None)."""
        details = {k: v for k, v in self.details.items() if k != "timings"}
        return {
            "method": self.method,
            "K": _jsonable(self.K),
            "Q_f": _jsonable(self.Q_f),
            "alpha": _jsonable(self.alpha),
            "decrease_margin": _jsonable(self.decrease_margin),
            "exact": bool(self.exact),
            "alpha_exact": bool(self.alpha_exact),
            "details": _jsonable(details),
        }


# ---------------------------------------------------------------------------
# input handling
# ---------------------------------------------------------------------------


def _sym(M: np.ndarray) -> np.ndarray:
    """(M + M^T)/2 in floats; exactly symmetric (float + is commutative)."""
    return (M + M.T) / 2.0


def psd_sqrt(M: np.ndarray) -> np.ndarray:
    """Symmetric square root of a symmetric PSD matrix (eigh, eigenvalues
    clipped at 0, so a PSD-singular matrix is fine)."""
    w, V = np.linalg.eigh(_sym(np.asarray(M, dtype=float)))
    w = np.clip(w, 0.0, None)
    return _sym((V * np.sqrt(w)) @ V.T)


def _as_u_prime(u_prime: Any, m: int) -> np.ndarray:
    u = np.asarray(u_prime, dtype=float).reshape(-1)
    if u.size == 1:
        u = np.full(m, float(u[0]))
    if u.size != m:
        raise ValueError(f"u_prime has {u.size} entries, expected 1 or {m}")
    if not np.all(np.isfinite(u)) or np.any(u <= 0):
        raise ValueError(f"u_prime must be finite and > 0, got {u.tolist()}")
    return u


def _validate(A, B, Q, R, u_prime):
    A = np.atleast_2d(np.asarray(A, dtype=float))
    B = np.asarray(B, dtype=float)
    d = A.shape[0]
    if A.ndim != 2 or A.shape != (d, d):
        raise ValueError(f"A must be square, got shape {A.shape}")
    if B.ndim == 1:
        B = B.reshape(d, -1)
    if B.ndim != 2 or B.shape[0] != d:
        raise ValueError(f"B must have {d} rows, got shape {B.shape}")
    m = B.shape[1]
    Q = np.atleast_2d(np.asarray(Q, dtype=float))
    R = np.atleast_2d(np.asarray(R, dtype=float))
    if Q.shape != (d, d):
        raise ValueError(f"Q must be {d}x{d}, got shape {Q.shape}")
    if R.shape != (m, m):
        raise ValueError(f"R must be {m}x{m}, got shape {R.shape}")
    for name, M in (("A", A), ("B", B), ("Q", Q), ("R", R)):
        if not np.all(np.isfinite(M)):
            raise ValueError(f"{name} has non-finite entries")
    Qs, Rs = _sym(Q), _sym(R)
    wq = np.linalg.eigvalsh(Qs)
    if wq.min() < -1e-12 * max(1.0, abs(wq).max()):
        raise ValueError(f"Q must be positive semidefinite (min eigenvalue {wq.min():.3g})")
    wr = np.linalg.eigvalsh(Rs)
    if wr.min() <= 0:
        raise ValueError(f"R must be positive definite (min eigenvalue {wr.min():.3g})")
    return A, B, Q, R, Qs, Rs, _as_u_prime(u_prime, m)


# ---------------------------------------------------------------------------
# decrease condition
# ---------------------------------------------------------------------------


def decrease_matrix(A, B, Q, R, K, Q_f) -> np.ndarray:
    """Exact rational ``(A+BK)^T Q_f (A+BK) - Q_f + Q + K^T R K``.

    Every float input is taken at its exact binary value; ``Q``, ``R`` and
    ``Q_f`` enter through their exact symmetric parts (the matrices of the
    quadratic forms), so the result is exactly symmetric.
    """
    Ar, Br, Kr = to_rational(A), to_rational(B), to_rational(np.atleast_2d(K))
    Qr = rational_symmetric_part(np.atleast_2d(Q))
    Rr = rational_symmetric_part(np.atleast_2d(R))
    Qfr = rational_symmetric_part(Q_f)
    Acl = Ar + rational_matmul(Br, Kr)
    D = (
        rational_matmul(rational_matmul(Acl.T, Qfr), Acl)
        - Qfr
        + Qr
        + rational_matmul(rational_matmul(Kr.T, Rr), Kr)
    )
    return rational_symmetric_part(D)  # no-op up to exactness; guards symmetry


def check_decrease(A, B, Q, R, K, Q_f) -> tuple[ExactCheck, ExactCheck, float]:
    """Exact checks of the decrease ``D <= 0`` and of ``Q_f > 0``.

    Returns ``(decrease_check, qf_pd_check, lambda_max(D))`` where the
    eigenvalue is computed in floats from the rational D.
    """
    D = decrease_matrix(A, B, Q, R, K, Q_f)
    dec = exact_nsd(D)
    qf = exact_psd(rational_symmetric_part(Q_f), strict=True)
    lam_max = -dec.margin
    return dec, qf, float(lam_max)


def _back_off(A, B, Q, R, K, Q_f0) -> tuple[np.ndarray, ExactCheck, ExactCheck, float, dict]:
    """Adjust Q_f (keeping K) until the exact checks pass.

    Tried in order: Q_f0 as is; ``(1+eps) Q_f0`` for growing eps (turns the
    decrease matrix into ``D0 - eps (Q + K^T R K) + O(eps D0)``, strictly
    negative when ``Q + K^T R K > 0``); ``Q_f0 + eps |Q_f0| X`` with X the
    solution of ``Acl^T X Acl - X = -I`` (turns it into ``D0 - eps |Q_f0| I``:
    works for PSD-singular Q and for a singular Q_f0 as well).
    Returns the first candidate that passes, else the last one tried.
    """
    tried: list[dict] = []

    def attempt(Qf, form, eps):
        Qf = _sym(np.asarray(Qf, dtype=float))
        dec, qf, lam = check_decrease(A, B, Q, R, K, Qf)
        tried.append({"form": form, "eps": eps, "decrease_holds": dec.holds,
                      "Q_f_pd": qf.holds, "lambda_max": lam})
        return Qf, dec, qf, lam

    Qf, dec, qf, lam = attempt(Q_f0, "as solved", 0.0)
    if dec.holds and qf.holds:
        return Qf, dec, qf, lam, {"tried": tried, "chosen": tried[-1]}
    for eps in _BACKOFF_STEPS:
        Qf, dec, qf, lam = attempt((1.0 + eps) * Q_f0, "(1+eps) Q_f", eps)
        if dec.holds and qf.holds:
            return Qf, dec, qf, lam, {"tried": tried, "chosen": tried[-1]}
    Acl = A + B @ np.atleast_2d(K)
    rho = float(max(abs(np.linalg.eigvals(Acl)))) if Acl.size else 0.0
    if rho < 1.0:
        X = _sym(sla.solve_discrete_lyapunov(Acl.T, np.eye(A.shape[0])))
        scale = float(np.linalg.norm(Q_f0, 2)) / float(np.linalg.norm(X, 2))
        for eps in _BACKOFF_STEPS:
            Qf, dec, qf, lam = attempt(Q_f0 + (eps * scale) * X, "Q_f + eps |Q_f|/|X| X", eps)
            if dec.holds and qf.holds:
                return Qf, dec, qf, lam, {"tried": tried, "chosen": tried[-1]}
    return Qf, dec, qf, lam, {"tried": tried, "chosen": None, "closed_loop_spectral_radius": rho}


# ---------------------------------------------------------------------------
# terminal level alpha
# ---------------------------------------------------------------------------


def _row_gains(K: np.ndarray, Q_f: np.ndarray) -> np.ndarray:
    """K_i Q_f^{-1} K_i^T for every row (float, via Cholesky)."""
    try:
        c = sla.cho_factor(_sym(Q_f), lower=True)
    except np.linalg.LinAlgError as exc:
        raise ValueError("Q_f must be positive definite") from exc
    V = sla.cho_solve(c, K.T)  # Q_f^{-1} K^T, shape (d, m)
    return np.einsum("ij,ji->i", K, V)


def terminal_alpha(K, Q_f, u_prime, shrink: float = 1e-9) -> float:
    """Largest alpha with ``|K_i x| <= u_prime_i`` on ``{x^T Q_f x <= alpha}``.

    ``alpha = min_i u_prime_i^2 / (K_i Q_f^{-1} K_i^T)`` over the nonzero rows
    ``K_i`` (``max_{x^T Q_f x <= alpha} K_i x = sqrt(alpha K_i Q_f^{-1}
    K_i^T)``), multiplied by ``(1 - shrink)`` so that the inclusion survives
    rounding.  A zero row imposes no limit; if every row is zero the result is
    ``math.inf``.  ``Q_f`` must be positive definite.  The inclusion is
    proven (or not) by :func:`alpha_inclusion_exact`.
    """
    K = np.atleast_2d(np.asarray(K, dtype=float))
    Q_f = np.asarray(Q_f, dtype=float)
    m, d = K.shape
    if Q_f.shape != (d, d):
        raise ValueError(f"Q_f must be {d}x{d}, got shape {Q_f.shape}")
    u = _as_u_prime(u_prime, m)
    if not 0.0 <= shrink < 1.0:
        raise ValueError("shrink must lie in [0, 1)")
    g = _row_gains(K, Q_f)
    best = math.inf
    for i in range(m):
        if not np.any(K[i]) or g[i] <= 0.0:
            continue  # zero row: no limit (g > 0 for every nonzero row of PD Q_f)
        best = min(best, float(u[i] ** 2 / g[i]))
    return best if math.isinf(best) else best * (1.0 - shrink)


def alpha_inclusion_exact(K, Q_f, u_prime, alpha) -> bool:
    """Prove exactly that ``|K_i x| <= u_prime_i`` on ``{x^T Q_f x <= alpha}``.

    With ``Q_f > 0`` (checked exactly), ``u_i^2 - alpha K_i Q_f^{-1} K_i^T >= 0``
    iff ``[[u_i^2/alpha, K_i], [K_i^T, Q_f]] >= 0`` (Schur complement of the
    ``Q_f`` block), a PSD test without any inverse: each nonzero row gets
    one exact test.  ``alpha = inf`` holds iff every row of K is exactly 0.
    """
    K = np.atleast_2d(np.asarray(K, dtype=float))
    m, d = K.shape
    u = _as_u_prime(u_prime, m)
    alpha = float(alpha)
    if math.isnan(alpha) or alpha <= 0.0:
        return False
    Qfr = rational_symmetric_part(np.asarray(Q_f, dtype=float))
    if not exact_psd(Qfr, strict=True).holds:
        return False
    Kr = to_rational(K)
    if math.isinf(alpha):
        return not np.any(K)
    ar = to_rational(alpha)[()]
    for i in range(m):
        if not np.any(K[i]):
            continue
        ui = to_rational(u[i])[()]
        M = np.empty((d + 1, d + 1), dtype=object)
        M[0, 0] = ui * ui / ar
        M[0, 1:] = Kr[i]
        M[1:, 0] = Kr[i]
        M[1:, 1:] = Qfr
        if not exact_psd(M).holds:
            return False
    return True


def _certified_alpha(K, Q_f, u_prime) -> tuple[float, bool, dict]:
    alpha = math.nan
    for shrink in _ALPHA_SHRINKS:
        alpha = terminal_alpha(K, Q_f, u_prime, shrink=shrink)
        if alpha_inclusion_exact(K, Q_f, u_prime, alpha):
            return alpha, True, {"alpha_shrink": shrink}
    return terminal_alpha(K, Q_f, u_prime), False, {"alpha_shrink": None}


def terminal_set_log_volume(Q_f, alpha) -> float:
    """log of vol{x^T Q_f x <= alpha} / vol(unit ball) = d/2 log alpha - 1/2 log det Q_f."""
    Q_f = np.asarray(Q_f, dtype=float)
    if math.isinf(alpha):
        return math.inf
    sign, logdet = np.linalg.slogdet(Q_f)
    if sign <= 0:
        return math.inf
    return 0.5 * Q_f.shape[0] * math.log(alpha) - 0.5 * logdet


def _assemble(method, A, B, Q, R, K, Q_f0, u, details, back_off=True) -> TerminalIngredients:
    if back_off:
        Q_f, dec, qf, lam, back = _back_off(A, B, Q, R, K, Q_f0)
    else:
        Q_f = _sym(np.asarray(Q_f0, dtype=float))
        dec, qf, lam = check_decrease(A, B, Q, R, K, Q_f)
        back = None
    exact = bool(dec.holds and qf.holds)
    if qf.holds:
        alpha, alpha_exact, ad = _certified_alpha(K, Q_f, u)
    else:  # no ellipsoid to speak of
        alpha, alpha_exact, ad = math.nan, False, {"alpha_shrink": None}
    details = dict(details)
    if back is not None:
        details["backoff"] = back
    details.update(ad)
    details["Q_f_min_pivot"] = qf.min_pivot
    details["decrease_min_pivot"] = dec.min_pivot
    details["u_prime"] = u.tolist()
    details["log_volume"] = (
        terminal_set_log_volume(Q_f, alpha) if qf.holds and not math.isnan(alpha) else None
    )
    return TerminalIngredients(
        method=method, K=K, Q_f=Q_f, alpha=alpha, decrease_margin=lam,
        exact=exact, alpha_exact=alpha_exact, details=details,
    )


# ---------------------------------------------------------------------------
# the two designs
# ---------------------------------------------------------------------------


def dare_terminal(A, B, Q, R, u_prime, inflation: float = 1e-6) -> TerminalIngredients:
    """LQR terminal ingredients from the discrete algebraic Riccati equation.

    ``P = solve_discrete_are(A, B, Q, R)``, ``K = -(R + B^T P B)^{-1} B^T P A``
    (gain of ``u = K x``; python-control's ``dlqr`` returns ``-K``).

    With ``Q_f = P`` the decrease matrix is exactly zero, which an exact check
    cannot confirm from rounded floats.  So ``Q_f = (1 + inflation) P``: by the
    Riccati identity ``Acl^T P Acl - P = -(Q + K^T R K)``, its decrease matrix
    is ``(1+inflation)(Acl^T P Acl - P) + Q + K^T R K = -inflation (Q + K^T R K)``,
    negative definite (for ``Q > 0``) up to rounding of order ``eps |P|``.
    That it really is ``<= 0`` is then proven by :func:`exact_nsd` on the
    rational decrease matrix formed from the float ``Q_f`` and ``K`` that are
    returned.  If this fails (tiny ``inflation``, singular ``Q + K^T R K``,
    singular ``P``), ``Q_f`` is backed off further (see ``details["backoff"]``).
    ``alpha`` is :func:`terminal_alpha`, proven by :func:`alpha_inclusion_exact`.
    """
    A, B, Q, R, Qs, Rs, u = _validate(A, B, Q, R, u_prime)
    if not (inflation >= 0.0 and math.isfinite(inflation)):
        raise ValueError("inflation must be finite and >= 0")
    try:
        P = sla.solve_discrete_are(A, B, Qs, Rs)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise TerminalDesignError(
            f"DARE has no stabilising solution ((A, B) stabilisable and (A, Q) detectable?): {exc}"
        ) from exc
    P = _sym(P)
    K = -np.linalg.solve(Rs + B.T @ P @ B, B.T @ P @ A)
    Q_f0 = _sym((1.0 + inflation) * P)
    details = {"inflation": float(inflation),
               "closed_loop_spectral_radius": float(max(abs(np.linalg.eigvals(A + B @ K))))}
    return _assemble("dare", A, B, Q, R, K, Q_f0, u, details)


def lmi_terminal(A, B, Q, R, u_prime, solver: str = "CLARABEL") -> TerminalIngredients:
    """Largest-volume ellipsoidal terminal set by an SDP (cvxpy, Clarabel).

    Variables ``S = Q_f^{-1}`` (symmetric, > 0 through the log det domain) and
    ``Y = K S``; maximise ``log det S`` (the volume of
    ``X_f = {x^T S^{-1} x <= 1}``, i.e. alpha = 1) subject to

    * ``[[S, (AS+BY)^T, S Q^{1/2}, Y^T R^{1/2}], [AS+BY, S, 0, 0],
      [Q^{1/2} S, 0, I, 0], [R^{1/2} Y, 0, 0, I]] >= 0``: by Schur complements
      and the congruence with ``S^{-1}``, exactly the decrease condition
      ``Q_f - Acl^T Q_f Acl - Q - K^T R K >= 0``;
    * ``[[u_i^2, Y_i], [Y_i^T, S]] >= 0`` for each row: ``K_i S K_i^T <= u_i^2``,
      the input bound on ``X_f``.

    ``Q^{1/2}`` is the symmetric root with clipped eigenvalues (PSD-singular
    ``Q`` is fine).  Recovered ``Q_f = inv(S)``, ``K = Y inv(S)``.  A solver's
    answer is only approximately feasible, so ``Q_f`` is backed off (scaled
    up, or bumped by a Lyapunov term) until the exact decrease check passes,
    and alpha is recomputed by :func:`terminal_alpha` for the final ``Q_f``
    (about 1, a little above or below).  If no back-off passes, ``exact`` is
    False and ``decrease_margin`` gives the float margin.
    """
    import cvxpy as cp
    from controller.cvx import solve

    A, B, Q, R, Qs, Rs, u = _validate(A, B, Q, R, u_prime)
    d, m = B.shape
    Qh, Rh = psd_sqrt(Qs), psd_sqrt(Rs)
    S = cp.Variable((d, d), symmetric=True)
    Y = cp.Variable((m, d))
    ASBY = A @ S + B @ Y
    Zdd, Zdm, Zmd = np.zeros((d, d)), np.zeros((d, m)), np.zeros((m, d))
    M = cp.bmat([
        [S, ASBY.T, S @ Qh, Y.T @ Rh],
        [ASBY, S, Zdd, Zdm],
        [Qh @ S, Zdd, np.eye(d), Zdm],
        [Rh @ Y, Zmd, Zmd, np.eye(m)],
    ])
    cons = [(M + M.T) / 2 >> 0]  # M is symmetric by construction
    for i in range(m):
        Yi = Y[i:i + 1, :]
        Ni = cp.bmat([[np.array([[u[i] ** 2]]), Yi], [Yi.T, S]])
        cons.append((Ni + Ni.T) / 2 >> 0)
    prob = cp.Problem(cp.Maximize(cp.log_det(S)), cons)
    t0 = time.perf_counter()
    try:
        solve(prob, solver)
    except cp.error.SolverError as exc:
        raise TerminalDesignError(f"terminal LMI: solver {solver} failed: {exc}") from exc
    solve_s = time.perf_counter() - t0
    status = prob.status
    if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or S.value is None:
        hint = " (unbounded: a stable mode unseen by Q and by the inputs?)" \
            if status in (cp.UNBOUNDED, cp.UNBOUNDED_INACCURATE) else ""
        raise TerminalDesignError(f"terminal LMI: solver status {status}{hint}")
    S_val = _sym(np.asarray(S.value, dtype=float))
    Y_val = np.asarray(Y.value, dtype=float).reshape(m, d)
    if np.linalg.eigvalsh(S_val).min() <= 0:
        raise TerminalDesignError("terminal LMI: solver returned S that is not positive definite")
    Q_f0 = _sym(np.linalg.inv(S_val))
    K = np.linalg.solve(S_val, Y_val.T).T  # Y S^{-1}, S symmetric
    details = {
        "solver": solver,
        "status": status,
        "log_det_S": float(prob.value),
        "closed_loop_spectral_radius": float(max(abs(np.linalg.eigvals(A + B @ K)))),
        "timings": {"solve_s": solve_s},
    }
    return _assemble("lmi", A, B, Q, R, K, Q_f0, u, details)


def assess_terminal(A, B, Q, R, K, Q_f, u_prime, method: str = "given") -> TerminalIngredients:
    """Judge given ingredients ``(K, Q_f)`` as they are (no back-off).

    ``Q_f`` is used through its symmetric part; alpha is
    :func:`terminal_alpha` (NaN if ``Q_f`` is not proven positive definite).
    """
    A, B, Q, R, Qs, Rs, u = _validate(A, B, Q, R, u_prime)
    d, m = B.shape
    K = np.atleast_2d(np.asarray(K, dtype=float))
    Q_f = np.asarray(Q_f, dtype=float)
    if K.shape != (m, d):
        raise ValueError(f"K must be {m}x{d}, got shape {K.shape}")
    if Q_f.shape != (d, d) or not np.all(np.isfinite(Q_f)) or not np.all(np.isfinite(K)):
        raise ValueError(f"Q_f must be a finite {d}x{d} matrix and K finite")
    return _assemble(method, A, B, Q, R, K, Q_f, u, {}, back_off=False)


# ---------------------------------------------------------------------------
# verdict
# ---------------------------------------------------------------------------


def assumption1_verdict(ti: TerminalIngredients) -> dict:
    """Verdict on Assumption ``as:stability`` for these ingredients.

    certified     decrease ``D <= 0`` and ``Q_f > 0`` proven exactly *and* the
                  input inclusion on X_f proven exactly (both are part of the
                  assumption: u' = K x must lie in U' on X_f)
    refuted       not proven and the float margin is clearly violated,
                  ``lambda_max(D) > 1e-9``: these ingredients fail (it says
                  nothing about other choices of Q_f, K)
    inconclusive  otherwise (within 1e-9 of zero but not proven, or the
                  decrease proven but the inclusion not)

    lhs = lambda_max(D), rhs = 0.0, margin = rhs - lhs.
    """
    lhs = float(ti.decrease_margin)
    if ti.exact and ti.alpha_exact and ti.alpha > 0:
        verdict = "certified"
    elif not ti.exact and lhs > VERDICT_TOLERANCE:
        verdict = "refuted"
    else:
        verdict = "inconclusive"
    return {
        "verdict": verdict,
        "lhs": lhs,
        "rhs": 0.0,
        "margin": 0.0 - lhs,
        "exact": bool(ti.exact),
        "alpha_exact": bool(ti.alpha_exact),
        "method": ti.method,
    }
