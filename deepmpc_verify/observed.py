"""What the runs show beside what is certified: ultimate bounds, empirical beta, witnesses."""

from __future__ import annotations

import numpy as np

from .build import Plan


def region_points(plan: Plan, name: str, arr: dict[str, np.ndarray], level: float) -> tuple[np.ndarray, np.ndarray]:
    """``(run, t)`` indices with ``t >= N_g`` (reference at 0) and ``V_m(x_t) <= level``."""
    Ng = plan.references[name].horizon
    V = arr["V"]
    T = V.shape[1]
    runs, ts = np.nonzero(V[:, Ng:T] <= level)
    return runs, ts + Ng


def empirical_beta(plan: Plan, name: str, arr: dict[str, np.ndarray], level: float) -> dict:
    """Smallest ``beta`` consistent with the data: min over ``W*`` of max ``|h_t - W*^T phi_t| / |x_t|^2``.

    Over the simulated points in ``X_level(0)`` (``t >= N_g``); the true
    ``beta`` of Assumption 3 (small reconstruction error) must be at least
    this for every fixed ``W*`` (an LP for one input, an SOCP otherwise).

    Solved in an orthonormal basis of the range of the ``phi_t`` and with
    each constraint ``|h_t - W*^T phi_t| <= beta |x_t|^2`` divided by
    ``|x_t|`` (:func:`_fit_beta`): a noise-free loop converges to the origin
    along one direction, so ``|x_t|^2`` falls under the solvers' smallest
    matrix entry and the ``phi_t`` are nearly collinear; the plain LP in
    ``W*`` was then reported infeasible or numerically failed.

    Returns a dict with ``value`` (None when there is no value) and
    ``method``: what was computed, or, with ``value`` None, what failed and
    why (no simulated point in the region, every such point at the origin,
    or the solver's status with the range of ``|x_t|^2`` and the value a
    feasible point, ``W* = 0``, gives). ``method`` is what
    ``constants.beta.method`` states after ``empirical:``.
    """
    runs, ts = region_points(plan, name, arr, level)
    Ng = plan.references[name].horizon
    T = arr["V"].shape[1]
    where = f"X_c_hat(0) = {{V_m <= {level:.6g}}} at t >= N_g = {Ng}"
    if ts.size == 0:
        why = (f"the runs have {T} states each, none after N_g" if T <= Ng else
               f"no state of the {arr['V'].shape[0]} simulated runs of {name} lies in {where}")
        return _no_beta(f"none: nothing to fit, {why}")
    x = arr["x"][runs, ts]
    h = arr["h"][runs, ts]
    phi = arr["phi"][runs, ts]
    r2 = np.sum(x**2, axis=1)
    keep = r2 > 0
    if not np.any(keep):
        return _no_beta(f"none: all {ts.size} simulated states of {name} in {where} are the origin, where "
                        "|h - W*^T phi| / |x|^2 is undefined")
    x, h, phi, r2 = x[keep], h[keep], phi[keep], r2[keep]
    fit = _fit_beta(h, phi, r2)
    if fit["value"] is None:
        # W* = 0 is always feasible: the problem has a solution; saying so points at the solver, not the data.
        ratio0 = float(np.max(np.linalg.norm(h, axis=1) / r2))
        return _no_beta(
            f"none: the {fit['problem']} min beta s.t. |h_t - W*^T phi_t| <= beta |x_t|^2 over {r2.size} simulated "
            f"points of {where} failed: {fit['failure']}. It is feasible (W* = 0 gives beta = {ratio0:.6g}), so "
            f"this is a numerical failure of the solver; |x_t|^2 ranges over [{r2.min():.3g}, {r2.max():.3g}] "
            f"and |h_t| over [{np.abs(h).min():.3g}, {np.abs(h).max():.3g}]",
            points=int(r2.size), smallest_state_norm=float(np.sqrt(r2.min())))
    W_val, beta_val = fit["W"], fit["value"]
    W_ls, *_ = np.linalg.lstsq(phi, h, rcond=None)
    eps_ls = h - phi @ W_ls
    return {
        "value": beta_val,
        "method": f"min over W* of max |h - W*^T phi| / |x|^2 over {r2.size} simulated points of X_c_hat(0), t >= N_g "
                  f"({fit['problem']} in an orthonormal basis of the range of phi, {fit['solver']})",
        "points": int(r2.size),
        "W_star": [[float(v) for v in row] for row in W_val],
        "max_ratio_at_W_star": float(np.max(np.linalg.norm(fit["residual"], axis=1) / r2)),
        "least_squares_max_ratio": float(np.max(np.linalg.norm(eps_ls, axis=1) / r2)),
        "smallest_state_norm": float(np.sqrt(r2.min())),
    }


def _no_beta(method: str, **details) -> dict:
    return {"value": None, "method": method, **details}


def _fit_beta(h: np.ndarray, phi: np.ndarray, r2: np.ndarray) -> dict:
    """``{value, W, residual, problem, solver}``, or ``{value: None, problem, failure}`` naming each solver's status.

    Solved in an orthonormal basis of the range of ``phi``: with ``phi = U S V^T`` (thin SVD, ``S > 0``),
    ``phi W`` ranges over ``U w`` exactly, so min over ``W`` equals min over ``w``, and ``U`` is perfectly
    conditioned where ``phi`` is not (a noise-free loop converges along one direction, so that the singular
    values of ``phi`` span twelve decades and the LP in ``W`` stalls). ``W = V S^-1 w``; ``residual`` is
    ``h - U w``, computed without forming that ``W``.
    """
    m = h.shape[1]
    U, S, Vt = np.linalg.svd(phi, full_matrices=False)
    keep = S > 0
    U, S, Vt = U[:, keep], S[keep], Vt[keep]
    p = U.shape[1]
    s = np.sqrt(r2)[:, None]

    def result(w: np.ndarray, value: float, problem: str, solver: str) -> dict:
        return {"value": value, "W": Vt.T @ (w / S[:, None]), "residual": h - U @ w, "problem": problem,
                "solver": solver}

    if m == 1:
        # An LP in (w, beta): +-(U_t w - h_t) / |x_t| <= beta |x_t|. Each row is divided by |x_t|: near the
        # origin |x_t|^2 falls below HiGHS's smallest matrix entry (1e-9; it drops such entries and then
        # calls a feasible LP infeasible) while |x_t| stays above it.
        from scipy.optimize import linprog

        Us, hs = U / s, h[:, 0] / s[:, 0]
        c = np.zeros(p + 1)
        c[-1] = 1.0
        failures = []
        for method in ("highs", "highs-ipm"):
            res = _beta_lp(linprog, Us, s, hs, c, [(None, None)] * p + [(0, None)], method)
            if res.status == 0 and res.x is not None and np.all(np.isfinite(res.x)):
                return result(res.x[:p, None], float(res.x[-1]), "LP", f"HiGHS {method}")
            failures.append(f"HiGHS {method} reported {_linprog_status(res.status)} ({res.message})")
        return {"value": None, "problem": "LP", "failure": "; ".join(failures)}
    import cvxpy as cp

    from controller.cvx import solve

    w = cp.Variable((p, m))
    beta = cp.Variable(nonneg=True)
    prob = cp.Problem(cp.Minimize(beta), [cp.norm(h / s - (U / s) @ w, 2, axis=1) <= beta * s[:, 0]])
    failures = []
    for solver in (cp.CLARABEL, cp.SCS):
        try:
            solve(prob, solver)
        except cp.error.SolverError as exc:
            failures.append(f"{solver} failed ({str(exc).splitlines()[0] if str(exc) else 'SolverError'})")
            continue
        if beta.value is not None and prob.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            return result(np.asarray(w.value), float(beta.value), "SOCP", solver)
        failures.append(f"{solver} ended with status {prob.status}")
    return {"value": None, "problem": "SOCP", "failure": "; ".join(failures)}


#: Up to this many points the beta LP is solved whole; above, by constraint generation (:func:`_beta_lp`).
LP_WHOLE_POINTS = 20_000
#: The points a generated LP starts with, and at most the points each round adds.
LP_ROUND_POINTS = 2_000
#: A point outside the generated LP counts as met when its ratio ``|h_t - W*^T phi_t| / |x_t|^2`` is at most
#: ``beta (1 + LP_RELATIVE_TOL)`` (relative: an absolute tolerance on the rows, which are divided by ``|x_t|``,
#: would allow a large ratio at a tiny ``|x_t|``).
LP_RELATIVE_TOL = 1e-9


def _beta_lp(linprog, Us: np.ndarray, s: np.ndarray, hs: np.ndarray, c: np.ndarray, bounds: list, method: str):
    """The LP of :func:`_fit_beta` (rows ``+-(Us_t w - hs_t) <= beta s_t``), solved by ``linprog``.

    With more than :data:`LP_WHOLE_POINTS` points (a thousand runs have some 300,000), by constraint
    generation: the LP has ``p + 1`` variables, so its optimum is fixed by a few points. It starts from the
    points that bind at ``W* = 0`` (the largest ``|h_t| / |x_t|^2``) and an even spread of the others,
    solves, and adds the most violated points (at most :data:`LP_ROUND_POINTS` a round) until every other
    point's ratio is within :data:`LP_RELATIVE_TOL` of the LP's ``beta``. The last LP's optimum then meets
    every row of the whole LP (its own rows to the solver's tolerance, as the whole LP's solution does, the
    others to that relative tolerance), and its value is at most the whole LP's (it has fewer rows): it is
    the whole LP's optimum, to those tolerances, in a small fraction of the time. The result is
    ``linprog``'s of the last round (or of the first round that did not solve).
    """
    n = Us.shape[0]
    sc = s[:, 0]

    def solve(idx):
        A_ub = np.vstack([np.hstack([Us[idx], -s[idx]]), np.hstack([-Us[idx], -s[idx]])])
        b_ub = np.concatenate([hs[idx], -hs[idx]])
        return linprog(c, A_ub=A_ub, b_ub=b_ub, bounds=bounds, method=method)

    if n <= LP_WHOLE_POINTS:
        return solve(slice(None))
    active = np.zeros(n, bool)
    active[_largest(np.abs(hs) / sc, LP_ROUND_POINTS)] = True
    active[np.linspace(0, n - 1, LP_ROUND_POINTS).astype(np.int64)] = True
    while True:
        res = solve(np.flatnonzero(active))
        if not (res.status == 0 and res.x is not None and np.all(np.isfinite(res.x))):
            return res
        beta = res.x[-1]
        excess = np.abs(Us @ res.x[:-1] - hs) - beta * sc  # = |x_t| (ratio_t - beta)
        excess[active] = -np.inf
        out = np.flatnonzero(excess > LP_RELATIVE_TOL * beta * sc)
        if out.size == 0:
            return res
        active[out[_largest(excess[out], LP_ROUND_POINTS)]] = True


def _largest(v: np.ndarray, k: int) -> np.ndarray:
    """Indices of the ``k`` largest entries of ``v`` (all of them when ``v`` has at most ``k``)."""
    if v.size <= k:
        return np.arange(v.size)
    return np.argpartition(v, v.size - k)[v.size - k:]


def _linprog_status(status: int) -> str:
    return {1: "the iteration limit", 2: "the problem infeasible", 3: "the problem unbounded",
            4: "numerical difficulties"}.get(status, f"status {status}")


def witnesses(plan: Plan, name: str, arr: dict[str, np.ndarray], level: float) -> dict:
    """Simulated witnesses of ``c1`` and ``c2`` on ``X_c(0)`` (t >= N_g)."""
    dz = plan.dz
    runs, ts = region_points(plan, name, arr, level)
    out = {}
    if ts.size:
        x = arr["x"][runs, ts]
        um = arr["u_m"][runs, ts]
        V = arr["V"][runs, ts]
        r2 = np.sum(x**2, axis=1)
        keep = r2 > 1e-14
        if np.any(keep):
            cs = np.einsum("ti,ij,tj->t", x, dz.Q, x) + np.einsum("ti,ij,tj->t", um, dz.R, um)
            out["c1"] = (float(np.min(cs[keep] / r2[keep])), f"{int(keep.sum())} simulated states in X_c(0)")
            out["c2"] = (float(np.max(V[keep] / r2[keep])), f"{int(keep.sum())} simulated states in X_c(0)")
    return out


def ultimate_bounds(plan: Plan, name: str, arr: dict[str, np.ndarray], cert: dict) -> dict:
    """Observed bounds of ``V_m(x_t)`` and ``|x_t|`` late in the runs, beside what is proven about them.

    Proposition 1, when certified, proves a finite-time statement: for a run
    with ``V_m(x_{N_g}) <= c``, ``V_m(x_t) - c_bar <= gamma^(t - N_g) (c -
    c_bar)`` for ``t >= N_g``; so over the window ``t >= t_0`` the proven bound
    is ``c_bar + gamma^(t_0 - N_g) max(0, c - c_bar)`` (and ``|x_t|^2 <=
    V_m(x_t) / c1``). It is computed from the sound constants in exact
    arithmetic and rounded up. When Proposition 1 is not certified nothing is
    proven about the window: ``certified_V`` is None and ``not_proven`` says why.
    The observed values are over the runs where the premise ``V_m(x_{N_g}) <= c``
    holds (all runs when nothing is proven).
    """
    from fractions import Fraction

    from certificates.rounding import float_up, frac, sqrt_up

    from .claims import disturbance_norms

    Ng = plan.references[name].horizon
    T = arr["V"].shape[1]
    start = max(Ng, T // 2)
    if start >= T:
        start = T // 2
    c = cert["constants"]
    verdict = cert["conditions"]["proposition1"]["verdict"]
    vals = {k: c[k]["sound"] for k in ("c", "c_bar", "gamma", "c1")}
    proven = verdict == "certified" and None not in vals.values() and vals["c1"] > 0 and start >= Ng
    runs = np.arange(arr["V"].shape[0])
    cert_V = x_bound = None
    not_proven = None
    if proven:
        runs = runs[arr["V"][:, Ng] <= vals["c"]] if Ng < T else runs[:0]
        excess = max(frac(vals["c"]) - frac(vals["c_bar"]), Fraction(0))
        bound = frac(vals["c_bar"]) + frac(vals["gamma"]) ** (start - Ng) * excess
        cert_V = float_up(bound)
        x_bound = sqrt_up(Fraction(cert_V) / frac(vals["c1"]))
    else:
        not_proven = (f"Proposition 1 is {verdict}: nothing bounds V_m(x_t) late in the run"
                      if verdict != "certified" else "a constant of Proposition 1 has no sound side")
    V_win = arr["V"][runs, start:] if runs.size else np.zeros((0, 0))
    V_ult = float(np.max(V_win)) if V_win.size else None
    x_win = arr["x"][runs, start:] if runs.size else np.zeros((0, 0, arr["x"].shape[2]))
    x_ult = float(np.max(np.linalg.norm(x_win, axis=2))) if x_win.size else None
    gw = disturbance_norms(plan.dz, arr["x"], arr["u_a"], arr["h"])
    h_ok = "h_bound" not in set(cert.get("tripwire", {}).get("not_certifiable", []))
    return {
        "from_step": int(start),
        "runs_with_premise": int(runs.size),
        "premise": "V_m(x_{N_g}) <= c (then Proposition 1 bounds the run)" if proven else None,
        "proven_statement": ("V_m(x_t) <= c_bar + gamma^(t - N_g) (c - c_bar) for t >= N_g" if proven else None),
        "not_proven": not_proven,
        "observed_V": V_ult,
        "certified_V": cert_V,
        "conservatism_V": (cert_V / V_ult) if (cert_V is not None and V_ult) else None,
        "observed_state_norm": x_ult,
        "certified_state_norm": x_bound,
        "conservatism_state_norm": (x_bound / x_ult) if (x_bound and x_ult) else None,
        "observed_w_prime": float(np.nanmax(gw)),
        "certified_w_prime": c["w_prime_max"]["sound"] if h_ok else None,
        "w_prime_basis": ("assumed uncertainty.bound" if cert["bounds"]["h_bound"].get("assumed") else "proven")
        if h_ok else "not proven: the bound on h is beaten by samples",
        "proposition1": verdict,
    }
