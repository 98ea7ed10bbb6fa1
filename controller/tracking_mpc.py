"""Online tracking MPC (``e:MPC``) as a condensed, warm-started box QP.

At time ``t`` the MPC minimises the cost ``e:cost_function``::

    V_m(x_t, u) = c_f(x_{t+N|t} - x^r_{t+N})
                  + sum_{i<N} |x_{t+i|t} - x^r_{t+i}|_Q^2 + |u_{t+i|t} - u^r_{t+i}|_R^2

over the input sequence, subject to the nominal dynamics
(``e:constraint_dynamics``), the first input with the adaptive input added
(``e:constraint_first_control``: ``|u_{t|t} + u^a_t|_inf <= u_max``), later
inputs in ``U'`` (``e:constraint_remaining_control``) and no state
constraints. The paper takes the terminal cost about 0 because its governor
horizon equals ``N`` (``x^r_{t+N} = 0``); with a longer governor horizon the
terminal cost is taken about the reference (DESIGN section 4), which is the
same thing once the reference has reached 0.

Eliminating the states, ``x_{t+i|t} = A^i x_t + sum_j A^{i-1-j} B u_j``, turns
this into ``min 0.5 z^T H z + f^T z, lb <= z <= ub`` with a constant ``H``;
each step only computes ``f = F_x x_t + f_ref(t)`` and the first input's
bounds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .governor import Reference
from .qp import FallbackBoxQP


@dataclass
class MPCSolution:
    """Solution of ``e:MPC`` at one state.

    Attributes
    ----------
    u : (N, m) optimal inputs ``u_{t+i|t}``; ``u[0]`` is ``u^m_t``.
    value : ``V_m(x_t)``.
    grad : (d,) gradient of ``V_m`` in ``x_t`` (envelope theorem: the
        constraints do not depend on ``x_t``, so it is the partial gradient
        of the cost at the optimal inputs).
    lam : (N m,) multipliers of the input bounds.
    predicted : (N + 1, d) predicted states ``x_{t+i|t}``.
    solver : the backend that produced it.
    """

    u: np.ndarray
    value: float
    grad: np.ndarray
    lam: np.ndarray
    predicted: np.ndarray
    iterations: int
    solver: str


def condense(A: np.ndarray, B: np.ndarray, N: int) -> tuple[np.ndarray, np.ndarray]:
    """Prediction matrices: ``X = Phi x + Gamma U``.

    Returns ``Phi`` of shape ``(N d, d)`` stacking ``A^1 .. A^N`` and
    ``Gamma`` of shape ``(N d, N m)`` with block ``(i, j) = A^{i-j} B`` for
    ``j <= i`` (rows are ``x_1 .. x_N``, columns ``u_0 .. u_{N-1}``).
    """
    d, m = B.shape
    powers = [np.eye(d)]
    for _ in range(N):
        powers.append(A @ powers[-1])
    Phi = np.vstack(powers[1:])
    Gamma = np.zeros((N * d, N * m))
    for i in range(N):
        for j in range(i + 1):
            Gamma[i * d : (i + 1) * d, j * m : (j + 1) * m] = powers[i - j] @ B
    return Phi, Gamma


class TrackingMPC:
    """The tracking MPC ``e:MPC`` for a linear prior; set up once, solved per step.

    Parameters
    ----------
    A, B : (d, d), (d, m) nominal model.
    Q, R : (d, d), (m, m) stage weights.
    Q_f : (d, d) terminal weight.
    horizon : ``N``.
    u_max : (m,) half-widths of ``U``.
    u_prime : (m,) half-widths of ``U'`` (``u_max - u^a_max``; ``= u_max``
        for tube MPC, which has no adaptive input).
    reference : the governor's trajectory.
    solver : primary QP backend; ``fallback`` the second one.
    condensed : optional ``{"H", "Fx", "GQ2", "Rbar2"}``: the QP's data (``H``, ``F_x``,
        ``2 Gamma^T Qbar``, ``2 Rbar``) to use instead of computing them here in floats.
        The certificate passes the exact data rounded to nearest
        (:func:`certificates.condensed.condensed_qp`), so that the law it bounds is
        the law this controller computes, on every machine.
    """

    def __init__(
        self,
        A: np.ndarray,
        B: np.ndarray,
        Q: np.ndarray,
        R: np.ndarray,
        Q_f: np.ndarray,
        horizon: int,
        u_max: np.ndarray,
        u_prime: np.ndarray,
        reference: Reference,
        solver: str = "daqp",
        fallback: str | None = "osqp",
        condensed: dict | None = None,
    ) -> None:
        A = np.asarray(A, float)
        B = np.asarray(B, float)
        d, m = B.shape
        N = int(horizon)
        self.A, self.B, self.N, self.d, self.m = A, B, N, d, m
        self.Q = np.asarray(Q, float)
        self.R = np.asarray(R, float)
        self.Q_f = np.asarray(Q_f, float)
        self.u_max = np.broadcast_to(np.asarray(u_max, float), (m,)).copy()
        self.u_prime = np.broadcast_to(np.asarray(u_prime, float), (m,)).copy()
        if np.any(self.u_prime <= 0):
            raise ValueError(f"U' is empty: u_prime = {self.u_prime.tolist()}")
        self.reference = reference
        self._solver_args = (solver, fallback)

        Phi, Gamma = condense(A, B, N)
        Qbar = np.kron(np.eye(N), self.Q)
        Qbar[(N - 1) * d :, (N - 1) * d :] = self.Q_f
        Rbar = np.kron(np.eye(N), self.R)
        self.Phi, self.Gamma, self._Qbar, self._Rbar = Phi, Gamma, Qbar, Rbar
        GQ = Gamma.T @ Qbar
        self._PhiQ2 = 2.0 * Phi.T @ Qbar
        if condensed is None:
            self.H = 2.0 * (GQ @ Gamma + Rbar)
            self.H = 0.5 * (self.H + self.H.T)
            self._Fx = 2.0 * GQ @ Phi
            self._GQ2 = 2.0 * GQ
            self._Rbar2 = 2.0 * Rbar
        else:
            self.H, self._Fx, self._GQ2, self._Rbar2 = (
                np.array(condensed[k], dtype=float) for k in ("H", "Fx", "GQ2", "Rbar2"))
            shapes = {"H": (N * m, N * m), "Fx": (N * m, d), "GQ2": (N * m, N * d), "Rbar2": (N * m, N * m)}
            for k, M in zip(shapes, (self.H, self._Fx, self._GQ2, self._Rbar2)):
                if M.shape != shapes[k]:
                    raise ValueError(f"condensed[{k!r}] has shape {M.shape}, expected {shapes[k]}")

        # f_ref(t) for every t at which the reference is still moving; after
        # N_g + 1 steps it is identically zero.
        Ng = reference.horizon
        self._fref = np.zeros((Ng + 1, N * m))
        self._Xr = np.zeros((Ng + 1, N * d))
        self._Ur = np.zeros((Ng + 1, N * m))
        for t in range(Ng + 1):
            Xr = reference.states(t + 1, N).reshape(-1)
            Ur = reference.inputs(t, N).reshape(-1)
            self._Xr[t], self._Ur[t] = Xr, Ur
            self._fref[t] = -self._GQ2 @ Xr - self._Rbar2 @ Ur

        self._lb = np.tile(-self.u_prime, N)
        self._ub = np.tile(self.u_prime, N)
        self._f = np.empty(N * m)
        self._last_row = self._fref.shape[0] - 1
        # The loop's path solves for v = u + (u^a, 0, ..., 0): the first input's
        # bounds |v_0| <= u_max are then constant and u^a enters only the
        # linear term, f_v = F_x x + f_ref(t) - H[:, :m] u^a (see solve_applied).
        self._Fxa = np.ascontiguousarray(np.hstack([self._Fx, -self.H[:, :m]]))
        self._xa = np.zeros(d + m)
        self._xa_views()
        #: The rows of f_ref(t) as a list of views: the loop indexes a list, not the array.
        self._fref_rows = list(self._fref)
        self._lb_v, self._ub_v = self._lb.copy(), self._ub.copy()
        self._lb_v[:m], self._ub_v[:m] = -self.u_max, self.u_max
        self.qp = FallbackBoxQP(solver, fallback)
        self.qp.setup(self.H, N * m)
        self.qp_v = FallbackBoxQP(solver, fallback)
        self.qp_v.setup(self.H, N * m)

    def clone(self) -> "TrackingMPC":
        """A second MPC with the same data and its own solver workspace."""
        other = object.__new__(TrackingMPC)
        other.__dict__.update(self.__dict__)
        other._lb = self._lb.copy()
        other._ub = self._ub.copy()
        other._f = self._f.copy()
        other._xa = self._xa.copy()
        other._xa_views()
        other.qp_v = FallbackBoxQP(*self._solver_args)
        other.qp_v.setup(self.H, self.N * self.m)
        other.qp = FallbackBoxQP(*self._solver_args)
        other.qp.setup(self.H, self.N * self.m)
        return other

    def _xa_views(self) -> None:
        """The views of ``[x; u^a]`` the loop writes into (each MPC, each clone, its own ``_xa``)."""
        self._xa_x, self._xa_u = self._xa[: self.d], self._xa[self.d :]

    def _ref(self, t: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        k = min(t, self._fref.shape[0] - 1)
        x0r = self.reference.states(t, 1)[0]
        return self._fref[k], self._Xr[k], self._Ur[k], x0r

    def bounds(self, u_a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Input bounds: the first with ``u^a`` (``e:constraint_first_control``)."""
        lb, ub = self._lb.copy(), self._ub.copy()
        lb[: self.m] = -self.u_max - u_a
        ub[: self.m] = self.u_max - u_a
        return lb, ub

    def solve(self, t: int, x: np.ndarray, u_a: np.ndarray) -> MPCSolution:
        """Solve ``e:MPC`` at time ``t`` from state ``x`` with adaptive input ``u_a``."""
        x = np.asarray(x, float)
        fref, Xr, Ur, x0r = self._ref(t)
        f = self._Fx @ x + fref
        m = self.m
        self._lb[:m] = -self.u_max - u_a
        self._ub[:m] = self.u_max - u_a
        res = self.qp.solve(f, self._lb, self._ub)
        z = res.z
        e = self.Phi @ x + self.Gamma @ z - Xr
        du = z - Ur
        dx0 = x - x0r
        value = float(dx0 @ self.Q @ dx0 + e @ self._Qbar @ e + du @ self._Rbar @ du)
        grad = 2.0 * self.Q @ dx0 + self._PhiQ2 @ e
        predicted = np.vstack([x, (e + Xr).reshape(self.N, self.d)])
        return MPCSolution(
            u=z.reshape(self.N, m),
            value=value,
            grad=grad,
            lam=res.lam,
            predicted=predicted,
            iterations=res.iterations,
            solver=res.solver,
        )

    def values_at(self, ts: np.ndarray, xs: np.ndarray, uas: np.ndarray) -> np.ndarray:
        """``V_m`` at many steps, in order: ``[solve(t, x, u_a).value for t, x, u_a in zip(ts, xs, uas)]``.

        The same QPs are solved in the same order on this MPC's workspace (so the warm starts are the same),
        and every float operation of :meth:`solve` is done in the same way, stacked: each product is the
        same BLAS call per row (``numpy.matmul`` over a stack calls the kernel of the 1-D product on each
        row), each sum and difference the same elementwise operation. The values are bitwise those of
        :meth:`solve` (tested), without its per-step Python work (the predictions, the gradient, the
        result object).

        Parameters
        ----------
        ts : (n,) times; xs : (n, d) states; uas : (n, m) adaptive inputs.

        Returns
        -------
        values : (n,) ``V_m(x_k)`` at time ``t_k`` with ``u^a_k``.
        """
        ts = np.asarray(ts, dtype=np.int64).reshape(-1)
        n, m, d = ts.size, self.m, self.d
        xs = np.ascontiguousarray(np.asarray(xs, float).reshape(n, d))
        uas = np.asarray(uas, float).reshape(n, m)
        if n == 0:
            return np.zeros(0)
        rows = np.minimum(ts, self._fref.shape[0] - 1)
        col = xs[:, :, None]
        F = np.matmul(self._Fx, col)[:, :, 0] + self._fref[rows]
        LB = np.repeat(self._lb[None, :], n, axis=0)
        UB = np.repeat(self._ub[None, :], n, axis=0)
        LB[:, :m] = -self.u_max - uas
        UB[:, :m] = self.u_max - uas
        Z = self.qp.minimisers(F, LB, UB)
        # The reference rows of _ref(t): x^r_t (zero after the reference ends), the preview from _Xr, _Ur.
        Xr, Ur = self._Xr[rows], self._Ur[rows]
        ref_x = self.reference.x
        X0r = np.zeros((n, d))
        inside = ts < ref_x.shape[0]
        X0r[inside] = ref_x[ts[inside]]
        E = np.matmul(self.Phi, col)[:, :, 0] + np.matmul(self.Gamma, Z[:, :, None])[:, :, 0] - Xr
        dU = Z - Ur
        dX0 = xs - X0r

        def quad(v, M):  # (v @ M) @ v per row: a gemv, then a dot
            return np.matmul(np.matmul(v[:, None, :], M), v[:, :, None])[:, 0, 0]

        return quad(dX0, self.Q) + quad(E, self._Qbar) + quad(dU, self._Rbar)

    def solve_applied(self, t: int, x: np.ndarray, u_a: np.ndarray) -> np.ndarray:
        """``e:MPC`` for the loop: returns ``v = (u^m_t + u^a_t, u_{t+1|t}, ...)``, stacked ``(N m,)``.

        The same problem as :meth:`solve` in the variable
        ``v = u + (u^a, 0, ..., 0)``: the first input constraint
        ``|u_{t|t} + u^a_t| <= u_max`` becomes the constant bound
        ``|v_0| <= u_max`` and the cost's linear term gains ``-H[:, :m] u^a``.
        ``v[:m]`` is the applied input ``u_t``; ``v[:m] - u^a`` is ``u^m_t``.
        The value, gradient and predictions are computed afterwards, for a
        whole run at once, by :meth:`evaluate`.
        """
        self._xa_x[...] = x
        self._xa_u[...] = u_a
        f = self._f
        self._Fxa.dot(self._xa, f)  # the product np.dot(Fxa, xa, out=f) computes, without its dispatch
        f += self._fref_rows[t if t < self._last_row else self._last_row]
        lb, ub = self._lb_v, self._ub_v
        z = self.qp_v.solve_z(f, lb, ub, fixed_bounds=True)  # _lb_v, _ub_v never change
        # The solver meets the input bounds to its tolerance only (DAQP: about 1e-7 seen): the inputs are
        # projected onto their box, so that the applied and the later inputs lie in U and U' exactly. In place
        # (the solver returns a new array), as min(max(z, lb), ub): what np.clip computes, without its wrapper.
        np.maximum(z, lb, out=z)
        return np.minimum(z, ub, out=z)

    def solve_inputs(self, t: int, x: np.ndarray, u_a: np.ndarray) -> np.ndarray:
        """The optimal input sequence ``(u_{t|t}, ..., u_{t+N-1|t})``, stacked ``(N m,)``."""
        z = self.solve_applied(t, x, u_a).copy()
        z[: self.m] -= u_a
        return z

    def evaluate(self, ts: np.ndarray, xs: np.ndarray, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``V_m(x_t, u_t)`` and the predictions ``x_{t+i|t}`` for many steps at once.

        Parameters
        ----------
        ts : (n,) times; xs : (n, d) states; Z : (n, N m) input sequences.

        Returns
        -------
        values : (n,); predicted : (n, N + 1, d).
        """
        ts = np.asarray(ts)
        rows = np.minimum(ts, self._last_row)
        Xr, Ur = self._Xr[rows], self._Ur[rows]
        # x^r_t (zero once the reference has ended), the same rows as reference.states(t, 1).
        ref_x = self.reference.x
        X0r = np.zeros((ts.size, self.d))
        inside = ts < ref_x.shape[0]
        X0r[inside] = ref_x[ts[inside]]
        E = xs @ self.Phi.T + Z @ self.Gamma.T - Xr
        dU = Z - Ur
        dx0 = xs - X0r
        values = (np.einsum("ni,ij,nj->n", dx0, self.Q, dx0) + np.einsum("ni,ij,nj->n", E, self._Qbar, E)
                  + np.einsum("ni,ij,nj->n", dU, self._Rbar, dU))
        predicted = np.concatenate([xs[:, None, :], (E + Xr).reshape(-1, self.N, self.d)], axis=1)
        return values, predicted

    def cost(self, t: int, x: np.ndarray, u: np.ndarray) -> float:
        """``V_m(x, u)`` of ``e:cost_function`` for a given input sequence ``u`` (N, m)."""
        _, Xr, Ur, x0r = self._ref(t)
        z = np.asarray(u, float).reshape(-1)
        e = self.Phi @ x + self.Gamma @ z - Xr
        du = z - Ur
        dx0 = x - x0r
        return float(dx0 @ self.Q @ dx0 + e @ self._Qbar @ e + du @ self._Rbar @ du)

    @property
    def fallbacks(self) -> int:
        return self.qp.fallbacks + self.qp_v.fallbacks
