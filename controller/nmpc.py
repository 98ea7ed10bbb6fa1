"""Nonlinear tracking MPC (``e:MPC``) and reference governor (``e:reference_governor``).

The same problems as :class:`controller.tracking_mpc.TrackingMPC` and
:func:`controller.governor.solve_governor`, with the nonlinear nominal
dynamics ``x_{i+1} = f_bar(x_i, u_i) = f(x_i) + g(x_i) u_i`` (``e:nominal``)
of a :class:`controller.system.NonlinearPrior` instead of ``A x + B u``.

Tracking MPC. At time ``t`` from ``x_t`` with adaptive input ``u^a_t``::

    V_m(x_t) = min  sum_{i<N} |x_i - x^r_{t+i}|_Q^2 + |u_i - u^r_{t+i}|_R^2
                    + |x_N - x^r_{t+N}|_{Q_f}^2
               s.t. x_0 = x_t,  x_{i+1} = f_bar(x_i, u_i),
                    |u_0 + u^a_t|_inf <= u_max,  |u_i|_inf <= u'  (i >= 1),

no state constraints; the reference window is zero after the governor
horizon, and the terminal cost is taken about ``x^r_{t+N}`` (DESIGN section
4), as in :class:`TrackingMPC`.

The NLP is built once, by multiple shooting: the states are decision
variables and the dynamics equality constraints, which keeps the problem
well conditioned for an unstable or strongly nonlinear ``f_bar`` (single
shooting composes ``f_bar`` ``N`` times). The decision variable of the first
input is the applied input ``v_0 = u_0 + u^a`` (the variable of
:meth:`TrackingMPC.solve_applied`): its bounds ``|v_0| <= u_max`` are then
constant and ``u^a`` is a parameter entering the first dynamics constraint
``x_1 = f_bar(x_0, v_0 - u^a)`` and the first stage cost. The parameters are
``(x_t, u^a, x^r_{t..t+N}, u^r_{t..t+N-1})``; each solve passes new values,
warm-started from the previous solution shifted by one step (primal and
dual). The initial state enters through the equality constraint
``x_0 - x_t = 0`` rather than through fixed bounds, so that its multiplier
``lambda_0`` is available: the Lagrangian is ``J + lambda^T g`` (CasADi's
sign convention), hence ``dV_m/dx_t = -lambda_0`` (envelope theorem).
"""

from __future__ import annotations

import math

import numpy as np

from .governor import GovernorInfeasible, Reference, solve_governor
from .qp import QPSolverError
from .tracking_mpc import MPCSolution

_IPOPT_BASE = {
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "ipopt.tol": 1e-10,
    "ipopt.acceptable_tol": 1e-8,
    "ipopt.acceptable_iter": 10,
    "ipopt.constr_viol_tol": 1e-10,
    "ipopt.max_iter": 200,
    "print_time": False,
    "verbose_init": False,
    "calc_lam_p": False,
    "error_on_fail": False,
}

# Dual warm start: start from the shifted primal-dual pair with a small
# barrier parameter, so that ipopt does not first push the (already nearly
# optimal) iterate far into the interior.
_IPOPT_WARM = {
    "ipopt.warm_start_init_point": "yes",
    "ipopt.warm_start_bound_push": 1e-6,
    "ipopt.warm_start_bound_frac": 1e-6,
    "ipopt.warm_start_slack_bound_push": 1e-6,
    "ipopt.warm_start_slack_bound_frac": 1e-6,
    "ipopt.warm_start_mult_bound_push": 1e-6,
    "ipopt.mu_init": 1e-4,
}

_SQP_BASE = {
    "qpsol": "qrqp",
    "qpsol_options": {"print_iter": False, "print_header": False, "print_info": False, "error_on_fail": False},
    "hessian_approximation": "exact",
    "convexify_strategy": "eigen-clip",
    "max_iter": 200,
    "tol_pr": 1e-9,  # 1e-10 ends in Search_Direction_Becomes_Too_Small at the optimum
    "tol_du": 1e-9,
    "print_header": False,
    "print_iteration": False,
    "print_status": False,
    "print_time": False,
    "error_on_fail": False,
}


def _options(kind: str, warm: bool, linear: bool) -> tuple[str, dict]:
    """``(plugin, options)`` for nlpsol: ``ipopt`` (warm or cold) or ``sqpmethod``."""
    if kind == "ipopt":
        opts = dict(_IPOPT_BASE)
        if warm:
            opts.update(_IPOPT_WARM)
        if linear:
            # Linear dynamics, quadratic cost: constant Jacobian and Hessian.
            opts.update({"ipopt.hessian_constant": "yes", "ipopt.jac_c_constant": "yes", "ipopt.jac_d_constant": "yes"})
        return "ipopt", opts
    if kind == "sqpmethod":
        return "sqpmethod", {k: (dict(v) if isinstance(v, dict) else v) for k, v in _SQP_BASE.items()}
    raise ValueError(f"unknown NLP solver {kind!r} (use 'ipopt' or 'sqpmethod')")


def _status(solver) -> tuple[bool, str, int]:
    stats = solver.stats()
    status = str(stats.get("return_status", stats.get("return_status_str", "unknown")))
    iters = int(stats.get("iter_count", -1))
    return bool(stats.get("success", False)), status, iters


class NonlinearTrackingMPC:
    """The tracking MPC ``e:MPC`` for a nonlinear prior; built once, solved per step.

    Parameters
    ----------
    prior : a :class:`controller.system.NonlinearPrior` (uses ``F_bar``,
        ``d``, ``m``).
    Q, R : (d, d), (m, m) stage weights; Q_f : (d, d) terminal weight.
    horizon : ``N``.
    u_max : (m,) half-widths of ``U``; u_prime : (m,) half-widths of ``U'``.
    reference : the governor's trajectory.
    solver : ``"ipopt"`` (primal-dual warm-started interior point).
    fallback : used when the primary fails: ``"sqpmethod"`` (CasADi's SQP
        with qpOASES, exact convexified Hessian), ``"ipopt"`` (ipopt
        restarted cold, without the warm start), or None.

    The interface is that of :class:`TrackingMPC`: :meth:`solve`,
    :meth:`solve_applied`, :meth:`solve_inputs`, :meth:`evaluate`,
    :meth:`cost`, :meth:`clone`, :attr:`fallbacks`.
    """

    def __init__(
        self,
        prior,
        Q: np.ndarray,
        R: np.ndarray,
        Q_f: np.ndarray,
        horizon: int,
        u_max: np.ndarray,
        u_prime: np.ndarray,
        reference: Reference,
        solver: str = "ipopt",
        fallback: str | None = "sqpmethod",
    ) -> None:
        import casadi as ca

        d, m = int(prior.d), int(prior.m)
        N = int(horizon)
        if N < 1:
            raise ValueError(f"horizon must be >= 1, got {N}")
        self.prior = prior
        self.N, self.d, self.m = N, d, m
        self.Q = np.asarray(Q, float)
        self.R = np.asarray(R, float)
        self.Q_f = np.asarray(Q_f, float)
        self.u_max = np.broadcast_to(np.asarray(u_max, float), (m,)).copy()
        self.u_prime = np.broadcast_to(np.asarray(u_prime, float), (m,)).copy()
        if np.any(self.u_prime <= 0):
            raise ValueError(f"U' is empty: u_prime = {self.u_prime.tolist()}")
        if np.any(self.u_max <= 0):
            raise ValueError(f"U is empty: u_max = {self.u_max.tolist()}")
        if solver != "ipopt":
            raise ValueError(f"primary NLP solver must be 'ipopt', got {solver!r}")
        if fallback not in (None, "ipopt", "sqpmethod"):
            raise ValueError(f"unknown fallback {fallback!r} (use 'sqpmethod', 'ipopt' or None)")
        self.reference = reference
        self.solver_name, self.fallback_name = solver, fallback
        self._fallbacks = 0

        # Reference windows (x^r_{t..t+N}, u^r_{t..t+N-1}); constant (zero)
        # from the governor horizon on.
        Ng = reference.horizon
        self._Xr = np.stack([reference.states(t, N + 1) for t in range(Ng + 1)])
        self._Ur = np.stack([reference.inputs(t, N) for t in range(Ng + 1)])
        self._last_row = Ng

        # --- the NLP, by multiple shooting -----------------------------------
        F = prior.F_bar
        X = ca.SX.sym("X", d, N + 1)
        V = ca.SX.sym("V", m, N)  # V[:, 0] = u_0 + u^a, V[:, i] = u_i (i >= 1)
        px = ca.SX.sym("px", d)
        pa = ca.SX.sym("pa", m)
        pXr = ca.SX.sym("pXr", d, N + 1)
        pUr = ca.SX.sym("pUr", m, N)
        Qs = ca.DM(0.5 * (self.Q + self.Q.T))
        Rs = ca.DM(0.5 * (self.R + self.R.T))
        Qfs = ca.DM(0.5 * (self.Q_f + self.Q_f.T))
        J = 0
        cons = [X[:, 0] - px]
        for i in range(N):
            u_i = V[:, i] - pa if i == 0 else V[:, i]
            ex, eu = X[:, i] - pXr[:, i], u_i - pUr[:, i]
            J += ca.bilin(Qs, ex, ex) + ca.bilin(Rs, eu, eu)
            cons.append(X[:, i + 1] - F(X[:, i], u_i))
        eN = X[:, N] - pXr[:, N]
        J += ca.bilin(Qfs, eN, eN)
        # Interleaved decision vector w = (x_0, v_0, x_1, v_1, ..., x_N): banded KKT.
        w = ca.vertcat(*[ca.vertcat(X[:, i], V[:, i]) for i in range(N)], X[:, N])
        p = ca.vertcat(px, pa, ca.vec(pXr), ca.vec(pUr))
        gexpr = ca.vertcat(*cons)
        self._nlp = {"x": w, "p": p, "f": J, "g": gexpr}
        xl, ul = ca.SX.sym("xl", d), ca.SX.sym("ul", m)
        self._linear = bool(ca.is_linear(F(xl, ul), ca.vertcat(xl, ul)))

        # Index maps into w (interleaved layout).
        blk = d + m
        self._nw = N * blk + d
        self._ix = np.array([[i * blk + k for k in range(d)] for i in range(N + 1)])  # (N+1, d)
        self._iv = np.array([[i * blk + d + k for k in range(m)] for i in range(N)])  # (N, m)
        lbw = np.full(self._nw, -np.inf)
        ubw = np.full(self._nw, np.inf)
        lbw[self._iv[0]], ubw[self._iv[0]] = -self.u_max, self.u_max
        for i in range(1, N):
            lbw[self._iv[i]], ubw[self._iv[i]] = -self.u_prime, self.u_prime
        self._lbw, self._ubw = lbw, ubw
        self._ng = (N + 1) * d
        self._zg = np.zeros(self._ng)
        self._np = d + m + (N + 1) * d + N * m
        self._p = np.zeros(self._np)

        # Rollout x_{0..N} of F_bar for a given input sequence (for evaluate/cost).
        x0s = ca.SX.sym("x0", d)
        Us = ca.SX.sym("U", m, N)
        xs = [x0s]
        for i in range(N):
            xs.append(F(xs[-1], Us[:, i]))
        self._rollout = ca.Function("rollout", [x0s, Us], [ca.horzcat(*xs)])
        self._rollout_maps: dict[int, object] = {}

        self._build_solvers()
        self._reset_warm()

    # ----------------------------------------------------------------- set-up
    def _build_solvers(self) -> None:
        import casadi as ca

        plugin, opts = _options("ipopt", warm=True, linear=self._linear)
        self._primary = ca.nlpsol("nmpc_ipopt", plugin, self._nlp, opts)
        # Without a previous solution to start from (first solve, a jump in
        # t): the same ipopt with its default, cold initialisation.
        plugin, opts = _options("ipopt", warm=False, linear=self._linear)
        self._primary_cold = ca.nlpsol("nmpc_ipopt_cold", plugin, self._nlp, opts)
        self._secondary = None
        if self.fallback_name is not None:
            plugin, opts = _options(self.fallback_name, warm=False, linear=self._linear)
            self._secondary = ca.nlpsol(f"nmpc_{self.fallback_name}", plugin, self._nlp, opts)

    def _reset_warm(self) -> None:
        self._t_prev: int | None = None
        self._w_prev: np.ndarray | None = None
        self._lam_g_prev: np.ndarray | None = None
        self._lam_x_prev: np.ndarray | None = None
        self._ua_prev: np.ndarray | None = None

    def clone(self) -> "NonlinearTrackingMPC":
        """A second MPC with the same data, its own solver instances and warm start."""
        other = object.__new__(NonlinearTrackingMPC)
        other.__dict__.update(self.__dict__)
        other._p = self._p.copy()
        other._rollout_maps = {}
        other._fallbacks = 0
        other._build_solvers()
        other._reset_warm()
        return other

    def __getstate__(self):
        """Pickle the problem data only; the solvers are rebuilt (cold) on unpickling."""
        return {
            "args": (self.prior, self.Q, self.R, self.Q_f, self.N, self.u_max, self.u_prime, self.reference),
            "kwargs": {"solver": self.solver_name, "fallback": self.fallback_name},
            "fallbacks": self._fallbacks,
        }

    def __setstate__(self, state):
        self.__init__(*state["args"], **state["kwargs"])
        self._fallbacks = state["fallbacks"]

    # ------------------------------------------------------------- reference
    def _row(self, t: int) -> int:
        return int(t) if t < self._last_row else self._last_row

    def _params(self, t: int, x: np.ndarray, u_a: np.ndarray) -> np.ndarray:
        d, m, N = self.d, self.m, self.N
        k = self._row(t)
        p = self._p
        p[:d] = x
        p[d : d + m] = u_a
        o = d + m
        # casadi's vec() is column-major: (d, N+1) -> x^r_0, x^r_1, ... stacked.
        p[o : o + (N + 1) * d] = self._Xr[k].reshape(-1)
        o += (N + 1) * d
        p[o:] = self._Ur[k].reshape(-1)
        return p

    # ------------------------------------------------------------ warm start
    def _cold_guess(self, t: int, x: np.ndarray, u_a: np.ndarray) -> np.ndarray:
        """Reference inputs (clipped to the bounds) and the states they produce."""
        k = self._row(t)
        U = np.clip(self._Ur[k], -self.u_prime, self.u_prime)
        Xs = self._rollout_np(x, U)
        if not np.all(np.isfinite(Xs)) or np.max(np.abs(Xs)) > 1e6:
            Xs = np.where(np.isfinite(self._Xr[k]), self._Xr[k], 0.0)
            Xs[0] = x
        w = np.empty(self._nw)
        w[self._ix] = Xs
        Vg = U.copy()
        Vg[0] = np.clip(U[0] + u_a, -self.u_max, self.u_max)
        w[self._iv] = Vg
        return w

    def _warm_guess(self, t: int, x: np.ndarray, u_a: np.ndarray):
        """``(w0, lam_g0, lam_x0)`` from the previous solution, or None."""
        if self._w_prev is None:
            return None
        N, m = self.N, self.m
        Xp = self._w_prev[self._ix]
        Up = self._w_prev[self._iv].copy()
        Up[0] -= self._ua_prev
        lg = self._lam_g_prev.reshape(N + 1, self.d)
        lx = self._lam_x_prev
        if t == self._t_prev + 1:
            u_tail = np.clip(Up[-1], -self.u_prime, self.u_prime)
            x_tail = self.prior.f_bar(Xp[-1], u_tail)
            Xs = np.vstack([Xp[1:], x_tail[None, :]])
            U = np.vstack([Up[1:], u_tail[None, :]])
            lam_g = np.vstack([lg[1:], lg[-1:]]).reshape(-1)
            lv = lx[self._iv]
            lam_v = np.vstack([lv[1:], np.zeros((1, m))])
        elif t == self._t_prev:
            Xs, U = Xp.copy(), Up
            lam_g = self._lam_g_prev.copy()
            lam_v = lx[self._iv].copy()
        else:
            return None
        if not (np.all(np.isfinite(Xs)) and np.all(np.isfinite(U))):
            return None
        Xs[0] = x
        U[1:] = np.clip(U[1:], -self.u_prime, self.u_prime)
        U[0] = np.clip(U[0] + u_a, -self.u_max, self.u_max)  # -> v_0
        w = np.empty(self._nw)
        w[self._ix] = Xs
        w[self._iv] = U
        lam_x = np.zeros(self._nw)
        lam_x[self._iv] = lam_v
        return w, lam_g, lam_x

    # ----------------------------------------------------------------- solve
    def _run(self, t: int, x: np.ndarray, u_a: np.ndarray):
        """Solve the NLP; returns ``(w, lam_x, lam_g, value, iterations, solver)``."""
        x = np.asarray(x, float).reshape(self.d)
        u_a = np.asarray(u_a, float).reshape(self.m)
        p = self._params(t, x, u_a)
        guess = self._warm_guess(t, x, u_a)
        if guess is None:
            w0, lg0, lx0 = self._cold_guess(t, x, u_a), self._zg, np.zeros(self._nw)
            primary = self._primary_cold
        else:
            (w0, lg0, lx0), primary = guess, self._primary
        args = dict(x0=w0, p=p, lbx=self._lbw, ubx=self._ubw, lbg=self._zg, ubg=self._zg, lam_x0=lx0, lam_g0=lg0)
        res, ok, status, iters = self._call(primary, args)
        name = self.solver_name
        if not ok:
            if self._secondary is None:
                self._reset_warm()
                raise QPSolverError(f"NMPC: {name} failed at t = {t} (status {status}); no fallback")
            self._fallbacks += 1
            cold = dict(args, x0=self._cold_guess(t, x, u_a), lam_x0=np.zeros(self._nw), lam_g0=self._zg)
            res2, ok2, status2, iters2 = self._call(self._secondary, cold)
            if not ok2:
                self._reset_warm()
                raise QPSolverError(
                    f"NMPC: {name} failed at t = {t} (status {status}) and the fallback "
                    f"{self.fallback_name} failed too (status {status2})"
                )
            res, iters, name = res2, iters2, self.fallback_name
        w = np.asarray(res["x"]).reshape(-1)
        lam_x = np.asarray(res["lam_x"]).reshape(-1)
        lam_g = np.asarray(res["lam_g"]).reshape(-1)
        self._t_prev, self._w_prev, self._ua_prev = int(t), w, u_a.copy()
        self._lam_g_prev, self._lam_x_prev = lam_g, lam_x
        return w, lam_x, lam_g, float(res["f"]), iters, name

    @staticmethod
    def _call(solver, args):
        try:
            res = solver(**args)
        except Exception as exc:  # a CasADi evaluation error (NaN, ...) counts as a failure
            return None, False, f"exception: {exc}", -1
        ok, status, iters = _status(solver)
        if ok:
            w = np.asarray(res["x"])
            ok = bool(np.all(np.isfinite(w)) and math.isfinite(float(res["f"])))
            if not ok:
                status = f"{status} (non-finite solution)"
        return res, ok, status, iters

    def solve(self, t: int, x: np.ndarray, u_a: np.ndarray) -> MPCSolution:
        """Solve ``e:MPC`` at time ``t`` from state ``x`` with adaptive input ``u_a``."""
        w, lam_x, lam_g, value, iters, name = self._run(t, x, u_a)
        u = w[self._iv].copy()
        u[0] -= np.asarray(u_a, float).reshape(self.m)
        return MPCSolution(
            u=u,
            value=value,
            grad=-lam_g[: self.d].copy(),
            lam=lam_x[self._iv].reshape(-1).copy(),
            predicted=w[self._ix].copy(),
            iterations=iters,
            solver=name,
        )

    def solve_applied(self, t: int, x: np.ndarray, u_a: np.ndarray) -> np.ndarray:
        """``e:MPC`` for the loop: ``v = (u^m_t + u^a_t, u_{t+1|t}, ...)``, stacked ``(N m,)``.

        ``v`` is the NLP's own decision variable (see the module docstring);
        ``v[:m]`` is the applied input ``u_t``, ``v[:m] - u^a`` is ``u^m_t``.
        """
        w = self._run(t, x, u_a)[0]
        # The solver meets the bounds to its tolerance only: the inputs are projected onto their box.
        return np.clip(w, self._lbw, self._ubw)[self._iv].reshape(-1)

    def solve_inputs(self, t: int, x: np.ndarray, u_a: np.ndarray) -> np.ndarray:
        """The optimal input sequence ``(u_{t|t}, ..., u_{t+N-1|t})``, stacked ``(N m,)``."""
        z = self.solve_applied(t, x, u_a).copy()
        z[: self.m] -= u_a
        return z

    # -------------------------------------------------------------- evaluate
    def _rollout_np(self, x: np.ndarray, U: np.ndarray) -> np.ndarray:
        """States ``x_0 .. x_N`` (N+1, d) of ``F_bar`` from ``x`` under ``U`` (N, m)."""
        return np.asarray(self._rollout(x, np.asarray(U, float).T)).T

    def _rollout_map(self, n: int):
        fn = self._rollout_maps.get(n)
        if fn is None:
            if len(self._rollout_maps) > 8:
                self._rollout_maps.clear()
            fn = self._rollout_maps[n] = self._rollout.map(n, "serial")
        return fn

    def evaluate(self, ts: np.ndarray, xs: np.ndarray, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``V_m(x_t, u_t)`` and the predictions ``x_{t+i|t}`` for many steps at once.

        Parameters
        ----------
        ts : (n,) times; xs : (n, d) states; Z : (n, N m) input sequences
            ``(u_{t|t}, ..., u_{t+N-1|t})`` (not the shifted ``v``).

        Returns
        -------
        values : (n,); predicted : (n, N + 1, d).
        """
        ts = np.asarray(ts, dtype=int).reshape(-1)
        n, N, d, m = ts.size, self.N, self.d, self.m
        if n == 0:
            return np.zeros(0), np.zeros((0, N + 1, d))
        xs = np.asarray(xs, float).reshape(n, d)
        Z = np.asarray(Z, float).reshape(n, N, m)
        U_all = Z.transpose(2, 0, 1).reshape(m, n * N)
        X_all = np.asarray(self._rollout_map(n)(xs.T, U_all))
        predicted = X_all.reshape(d, n, N + 1).transpose(1, 2, 0)
        rows = np.minimum(ts, self._last_row)
        E = predicted - self._Xr[rows]
        dU = Z - self._Ur[rows]
        values = (
            np.einsum("nki,ij,nkj->n", E[:, :N], self.Q, E[:, :N])
            + np.einsum("ni,ij,nj->n", E[:, N], self.Q_f, E[:, N])
            + np.einsum("nki,ij,nkj->n", dU, self.R, dU)
        )
        return values, predicted

    def cost(self, t: int, x: np.ndarray, u: np.ndarray) -> float:
        """``V_m(x, u)`` of ``e:cost_function`` for a given input sequence ``u`` (N, m)."""
        u = np.asarray(u, float).reshape(self.N, self.m)
        values, _ = self.evaluate(np.array([t]), np.asarray(x, float)[None, :], u.reshape(1, -1))
        return float(values[0])

    @property
    def fallbacks(self) -> int:
        """Solves in which the primary solver failed and the fallback was used."""
        return self._fallbacks


def solve_nonlinear_governor(
    prior,
    Q: np.ndarray,
    R: np.ndarray,
    x0: np.ndarray,
    horizon: int,
    F: np.ndarray,
    g: np.ndarray,
    u_r_max: np.ndarray,
) -> Reference:
    """Solve ``e:reference_governor`` for a nonlinear prior (CasADi, ipopt).

    ``min sum_{i<N} |x_i|_Q^2 + |u_i|_R^2`` s.t. ``x_0 = x0``, ``x_N = 0``,
    ``x_{i+1} = f_bar(x_i, u_i)``, ``F x_i <= g`` for ``i = 1 .. N-1`` (the
    convention of :func:`controller.governor.solve_governor`) and
    ``|u_i| <= u_r_max``; multiple shooting.

    Initial guesses, in order: the solution of the linearised governor
    (``solve_governor`` on ``prior.linearize()``), then a straight line from
    ``x0`` to 0 with zero inputs. The first that ipopt solves is returned; a
    local optimum, as always for a nonconvex problem.

    Raises
    ------
    GovernorInfeasible
        With ipopt's status, when no guess leads to a solution.
    """
    import casadi as ca

    d, m = int(prior.d), int(prior.m)
    N = int(horizon)
    if N < 1:
        raise ValueError(f"horizon must be >= 1, got {N}")
    x0 = np.asarray(x0, float).reshape(d)
    F = np.atleast_2d(np.asarray(F, float))
    g = np.asarray(g, float).reshape(-1)
    u_r_max = np.broadcast_to(np.asarray(u_r_max, float), (m,)).copy()

    X = ca.SX.sym("X", d, N + 1)
    U = ca.SX.sym("U", m, N)
    Qs = ca.DM(0.5 * (np.asarray(Q, float) + np.asarray(Q, float).T))
    Rs = ca.DM(0.5 * (np.asarray(R, float) + np.asarray(R, float).T))
    J = 0
    eq = [X[:, 0] - ca.DM(x0)]
    ineq = []
    for i in range(N):
        J += ca.bilin(Qs, X[:, i], X[:, i]) + ca.bilin(Rs, U[:, i], U[:, i])
        eq.append(X[:, i + 1] - prior.F_bar(X[:, i], U[:, i]))
        if i >= 1:
            ineq.append(ca.mtimes(ca.DM(F), X[:, i]) - ca.DM(g))
    eq.append(X[:, N])
    gexpr = ca.vertcat(*eq, *ineq)
    n_eq = (N + 2) * d
    n_in = (N - 1) * F.shape[0]
    lbg = np.concatenate([np.zeros(n_eq), np.full(n_in, -np.inf)])
    ubg = np.zeros(n_eq + n_in)
    w = ca.vertcat(ca.vec(X), ca.vec(U))  # column-major: x_0, ..., x_N, u_0, ..., u_{N-1}
    nx = (N + 1) * d
    lbw = np.concatenate([np.full(nx, -np.inf), np.tile(-u_r_max, N)])
    ubw = np.concatenate([np.full(nx, np.inf), np.tile(u_r_max, N)])
    _, opts = _options("ipopt", warm=False, linear=False)
    solver = ca.nlpsol("governor", "ipopt", {"x": w, "f": J, "g": gexpr}, opts)

    guesses: list[tuple[str, np.ndarray, np.ndarray]] = []
    try:
        A, B = prior.linearize()
        lin = solve_governor(A, B, np.asarray(Q, float), np.asarray(R, float), x0, N, F, g, u_r_max)
        guesses.append(("linearised governor", lin.x, lin.u))
    except Exception:  # infeasible or failed linearised problem: only the straight line
        pass
    s = np.linspace(1.0, 0.0, N + 1)[:, None]
    guesses.append(("straight line", s * x0[None, :], np.zeros((N, m))))

    statuses = []
    for label, Xg, Ug in guesses:
        wg = np.concatenate([Xg.reshape(-1), Ug.reshape(-1)])
        try:
            res = solver(x0=wg, lbx=lbw, ubx=ubw, lbg=lbg, ubg=ubg)
        except Exception as exc:  # pragma: no cover - evaluation error
            statuses.append(f"{label}: exception {exc}")
            continue
        ok, status, _ = _status(solver)
        wsol = np.asarray(res["x"]).reshape(-1)
        if ok and np.all(np.isfinite(wsol)):
            xs = wsol[:nx].reshape(N + 1, d).copy()
            us = wsol[nx:].reshape(N, m).copy()
            # ipopt meets x_0 = x0, x_N = 0 and the bounds to its tolerance: make them exact.
            xs[0] = x0
            xs[N] = 0.0
            us = np.clip(us, -u_r_max, u_r_max)
            return Reference(x=xs, u=us, cost=float(res["f"]))
        statuses.append(f"{label}: {status}")
    raise GovernorInfeasible(
        f"nonlinear reference governor failed from x0 = {np.round(x0, 6).tolist()} with horizon {N} "
        f"(ipopt status: {'; '.join(statuses)})"
    )
