"""Offline reference governor (``e:reference_governor``).

Solves, once, on the nominal model::

    min  sum_{i<N} |x_i^r|_Q^2 + |u_i^r|_R^2
    s.t. x_0^r = x_0,  x_N^r = 0,  x_{i+1}^r = f_bar(x_i^r, u_i^r),
         x_i^r in X_r,  u_i^r in U_r   (i = 0..N-1)

and extends the result by zeros (``e:reference_signal``). The state
constraint is imposed for ``i >= 1``: ``x_0^r = x_0`` is given (and lies in
``X``, which is all the tube argument needs at ``t = 0``, where the error
is zero), so constraining it only turns a start outside ``X_r`` into an
infeasible problem. ``X_r`` is an
H-polytope ``{x : F x <= g}`` (a box after tightening a box ``X``), ``U_r``
a box ``|u_i| <= u_r_max_i``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class GovernorInfeasible(RuntimeError):
    """No reference reaches 0 within the horizon under the tightened sets."""


@dataclass(frozen=True)
class Reference:
    """The reference trajectory ``(x^r_t, u^r_t)``, zero after ``N_g``.

    Attributes
    ----------
    x : (N_g + 1, d), ``x[N_g] = 0``.
    u : (N_g, m).
    cost : the governor's optimal cost.
    """

    x: np.ndarray
    u: np.ndarray
    cost: float

    @property
    def horizon(self) -> int:
        return self.u.shape[0]

    def states(self, start: int, count: int) -> np.ndarray:
        """``x^r_{start .. start+count-1}``, shape ``(count, d)``."""
        out = np.zeros((count, self.x.shape[1]))
        stop = min(start + count, self.x.shape[0])
        if start < stop:
            out[: stop - start] = self.x[start:stop]
        return out

    def inputs(self, start: int, count: int) -> np.ndarray:
        """``u^r_{start .. start+count-1}``, shape ``(count, m)``."""
        out = np.zeros((count, self.u.shape[1]))
        stop = min(start + count, self.u.shape[0])
        if start < stop:
            out[: stop - start] = self.u[start:stop]
        return out

    @classmethod
    def zero(cls, d: int, m: int) -> "Reference":
        """The trivial reference (regulation to 0 from the start)."""
        return cls(x=np.zeros((1, d)), u=np.zeros((0, m)), cost=0.0)


def solve_governor(
    A: np.ndarray,
    B: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    x0: np.ndarray,
    horizon: int,
    F: np.ndarray,
    g: np.ndarray,
    u_r_max: np.ndarray,
) -> Reference:
    """Solve ``e:reference_governor`` for a linear prior (cvxpy, Clarabel).

    Parameters
    ----------
    A, B : (d, d), (d, m) nominal model.
    Q, R : (d, d), (m, m) governor weights.
    x0 : (d,) initial state.
    horizon : ``N_g``.
    F, g : ``X_r = {x : F x <= g}``.
    u_r_max : (m,) half-widths of ``U_r``.

    Raises
    ------
    GovernorInfeasible
        With the solver status, when ``x_N = 0`` cannot be reached.
    """
    import cvxpy as cp
    from .cvx import solve

    d, m = B.shape
    N = int(horizon)
    F = np.atleast_2d(np.asarray(F, dtype=float))
    prob, x, u, (p_x0, p_g, p_u) = _governor_problem(A, B, Q, R, N, F)
    p_x0.value = np.asarray(x0, dtype=float).reshape(d)
    p_g.value = np.repeat(np.asarray(g, dtype=float).reshape(-1, 1), N - 1, axis=1)
    p_u.value = np.repeat(np.asarray(u_r_max, dtype=float).reshape(1, m), N, axis=0)
    try:
        solve(prob, cp.CLARABEL)
    except cp.error.SolverError as exc:  # pragma: no cover - solver crash
        raise GovernorInfeasible(f"governor solver failed: {exc}") from exc
    if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or x.value is None:
        raise GovernorInfeasible(
            f"reference governor infeasible from x0 = {np.round(x0, 6).tolist()} "
            f"with horizon {N} (solver status: {prob.status})"
        )
    xs = np.array(x.value)
    us = np.array(u.value)
    # The solver meets x_N = 0 and the bounds only to its tolerance; clip so
    # that the reference the MPC tracks satisfies them exactly.
    xs[N] = 0.0
    us = np.clip(us, -np.asarray(u_r_max), np.asarray(u_r_max))
    return Reference(x=xs, u=us, cost=float(prob.value))


#: Compiled governor problems by (A, B, Q, R, N, F): a new start, X_r bound or U_r bound only sets parameters,
#: so cvxpy canonicalises each problem once per process (a run's governor from a sampled start reuses it).
_PROBLEMS: dict = {}
_MAX_PROBLEMS = 32


def _psd_sqrt(M: np.ndarray) -> np.ndarray:
    """``S`` with ``S S = (M + M^T) / 2`` (symmetric; negative float eigenvalues of a PSD weight clipped to 0)."""
    w, V = np.linalg.eigh(0.5 * (M + M.T))
    return (V * np.sqrt(np.clip(w, 0.0, None))) @ V.T


def _governor_problem(A, B, Q, R, N: int, F: np.ndarray):
    """The governor QP with ``x_0``, the bounds ``g`` of ``X_r`` and of ``U_r`` as parameters (DPP), cached."""
    import cvxpy as cp

    A, B, Q, R = (np.asarray(M, dtype=float) for M in (A, B, Q, R))
    key = (A.shape, B.shape, F.shape, N, A.tobytes(), B.tobytes(), Q.tobytes(), R.tobytes(), F.tobytes())
    hit = _PROBLEMS.get(key)
    if hit is not None:
        return hit
    d, m = B.shape
    x = cp.Variable((N + 1, d))
    u = cp.Variable((N, m))
    p_x0 = cp.Parameter(d)
    p_g = cp.Parameter((F.shape[0], N - 1))
    p_u = cp.Parameter((N, m), nonneg=True)
    # sum_{i<N} x_i^T Q x_i + u_i^T R u_i = |x_{0..N-1} S_Q|_F^2 + |u S_R|_F^2 (S the symmetric square roots)
    cost = cp.sum_squares(x[:-1] @ _psd_sqrt(Q)) + cp.sum_squares(u @ _psd_sqrt(R))
    cons = [
        x[0] == p_x0,
        x[N] == 0,
        x[1:].T == A @ x[:-1].T + B @ u.T,
        F @ x[1:-1].T <= p_g,
        cp.abs(u) <= p_u,
    ]
    entry = (cp.Problem(cp.Minimize(cost), cons), x, u, (p_x0, p_g, p_u))
    if len(_PROBLEMS) >= _MAX_PROBLEMS:
        _PROBLEMS.pop(next(iter(_PROBLEMS)))
    _PROBLEMS[key] = entry
    return entry
