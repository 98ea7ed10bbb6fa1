"""Value-function constants for a nonlinear prior (regulation phase, reference at 0).

The region is the invariant tube ``X_c(0) = {V_m <= c}``. Sound sides, each
proven (exact rationals, exact ``LDL^T`` checks of float candidates, or
outward-rounded intervals) and rounded the safe way at the end:

- ``c1 = lambda_min(Q)`` (``V_m >= c_s >= lambda_min(Q) |x|^2``): a float
  lower bound proven by ``Q - c1 I >= 0`` exactly
  (:func:`certificates.verified.lambda_min_lower`);
- ``c``: a level with ``E_Q(c) = {x^T Q x <= c}`` (which contains
  ``X_c(0)``, ``V_m >= x^T Q x``) inside ``X`` and inside ``X_f = {x^T P x
  <= alpha}`` (so ``c <= alpha``), each inclusion proven exactly
  (:func:`~certificates.verified.level_in_box`: one Schur test per face;
  :func:`~certificates.verified.level_in_ellipsoid`: ``alpha Q - c P >= 0``);
- ``c2 = lambda_max(P)`` (proven upper bound): on ``X_f`` the terminal
  feedback is admissible and, by the decrease of Assumption 1 (proven),
  its cost is at most ``x^T P x``, so ``V_m(x) <= lambda_max(P) |x|^2`` on
  ``X_c(0)``; without Assumption 1 the corrected formula, evaluated exactly
  from sound constants and rounded up;
- ``c3``: for fixed inputs in the input box, ``grad_x V = sum_i 2 (dx_i/dx)^T Q x_i
  + 2 (dx_N/dx)^T P x_N`` with ``|dx_i/dx| <= Lambda^i``, ``Lambda = L_f +
  L_g |u|`` (sound sides over the hull of the boxes ``B_i`` reached by
  interval propagation of a box containing ``E_Q(c) + W'`` through the
  prior; no finite ``c3`` if either is not proven), ``|x_i| <= max_{B_i}
  |x|``; the sum evaluated exactly and rounded up;
- ``gamma = 1 - c1/c2`` and ``c_bar = c2 c3 (delta_g u^a_max + w_max)/c1``
  evaluated exactly from the sound floats and rounded up
  (:func:`certificates.rounding.float_up`).

Empirical sides are witnesses in the same region, from the NMPC.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np

from controller.governor import Reference

from .constants import Constant, _ratio_witness, c_bar_of, c_bar_upper, gamma_of, gamma_upper
from .exact import rational_symmetric_part
from .matrix_bounds import ellipsoid_halfwidths_upper
from .rounding import float_up, vector_norm_up
from .verified import ProofFailed, lambda_max_upper, lambda_min_lower, level_in_box, level_in_ellipsoid


def _regulator(prior, Q, R, Q_f, N, u_max, u_prime):
    from controller.nmpc import NonlinearTrackingMPC

    return NonlinearTrackingMPC(prior, Q, R, Q_f, N, u_max, u_prime, Reference.zero(prior.d, prior.m))


def _value_gradient_function(prior, Q, Q_f, N):
    """CasADi function ``(x, U) -> grad_x V(x, U)`` for fixed inputs (zero reference)."""
    import casadi as ca

    d, m = prior.d, prior.m
    x = ca.SX.sym("x", d)
    U = ca.SX.sym("U", N * m)
    xi, V = x, 0
    for i in range(N):
        ui = U[i * m:(i + 1) * m]
        V += ca.mtimes([xi.T, Q, xi])
        xi = prior.F_bar(xi, ui)
    V += ca.mtimes([xi.T, Q_f, xi])
    return ca.Function("gradV", [x, U], [ca.gradient(V, x)])


def _propagate_boxes(prior, lo, hi, u_box, N, splits: int = 4):
    """Interval boxes containing ``x_i`` for ``x_0`` in ``[lo, hi]`` and inputs in ``|u| <= u_box``.

    Each box is the hull of the outward-rounded enclosures of ``f(x) + g(x) u``
    over a grid of cells of the previous box, so it contains every reachable
    ``x_i`` (the cells cover the box exactly).
    """
    from .interval_arithmetic import Interval, grid_cells
    from .symbolic_interval import interval_eval

    f, g, syms = prior.sympy()
    d, m = len(syms), len(g[0])
    boxes = [(np.asarray(lo, float), np.asarray(hi, float))]
    for _ in range(N):
        blo, bhi = boxes[-1]
        # Subdivide the current box a little against the wrapping effect.
        clo, chi = grid_cells(blo, bhi, splits)
        env = {s: Interval(clo[:, i], chi[:, i]) for i, s in enumerate(syms)}
        nlo, nhi = np.full(d, np.inf), np.full(d, -np.inf)
        for i in range(d):
            tot = interval_eval(f[i], env)
            for j in range(m):
                gij = interval_eval(g[i][j], env)
                tot = tot + gij * Interval(np.full(len(clo), -u_box[j]), np.full(len(clo), u_box[j]))
            nlo[i], nhi[i] = float(np.min(tot.lo)), float(np.max(tot.hi))
        if not (np.all(np.isfinite(nlo)) and np.all(np.isfinite(nhi))):
            return boxes, False
        boxes.append((nlo, nhi))  # the interval evaluation is outward rounded already: no inflation
    return boxes, True


def nonlinear_value_constants(prior, Q, R, N, u_max, ingredients, x_min, x_max, w_prime, lipschitz: dict,
                              n_dirs: int = 32, seed: int = 0):
    """``(constants, samples, timings)``: c, c1, c2, gamma, c3, c_bar, c3_hat for a nonlinear prior."""
    import time

    from .nonlinear import lipschitz_constants

    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    d, m = prior.d, prior.m
    term = ingredients.terminal
    P, alpha = np.asarray(term.Q_f, float), float(term.alpha)
    u_prime = np.asarray(ingredients.u_prime, float)
    ua_max = np.asarray(ingredients.bounds.ua_max_i, float)
    consts: dict[str, Constant] = {}
    reg = _regulator(prior, Q, R, P, N, u_max, u_prime)
    zero_ua = np.zeros(m)

    # ---- c1 and c, proven.
    Qs = rational_symmetric_part(np.asarray(Q, float))
    try:
        c1 = lambda_min_lower(Qs)
    except ProofFailed:
        c1 = 0.0
    lam_Q = lambda_max_upper(Qs)  # a ProofFailed here (an exact LDL^T refusing every candidate) is a bug: let it raise
    lamP = lambda_max_upper(rational_symmetric_part(P))
    # X_c(0) lies in E_Q(c) = {x^T Q x <= c} (V_m >= c_s >= x^T Q x); Q > 0 here (else the ball of c1 is void).
    inside = bool(np.all(np.asarray(x_min) < 0) and np.all(np.asarray(x_max) > 0))
    c_note = None
    if c1 > 0 and inside:
        try:
            c_X = level_in_box(Qs, x_min, x_max)
            c_f = level_in_ellipsoid(Qs, rational_symmetric_part(P), alpha)
        except ProofFailed as exc:
            c_X = c_f = 0.0
            c_note = f"level inclusion not proven ({exc}): c = 0"
    else:
        c_X = c_f = 0.0
    c_sound = min(c_X, c_f)
    # Empirical: V_m on sampled points of the boundary of X (witnesses that X_c(0) touches it).
    bpts = []
    for j in range(d):
        for lim in (x_min[j], x_max[j]):
            pts = rng.uniform(x_min, x_max, size=(6, d))
            pts[:, j] = lim
            bpts.append(pts)
    bpts = np.vstack(bpts)
    v_faces = min(reg.solve(0, x, zero_ua).value for x in bpts)
    consts["c"] = Constant(
        sound=c_sound, empirical=min(alpha, v_faces), paper=None, role="lower",
        method="sound: a level c with E_Q(c) = {x^T Q x <= c} (which contains X_c(0), V_m >= x^T Q x) proven inside X "
               "(exact Schur test per face) and inside X_f (alpha Q - c P >= 0 exactly, so c <= alpha); "
               "empirical: min(alpha, min of V_m over sampled points of the faces of X)",
        details={"alpha": alpha, "c_X": c_X, "c_X_f": c_f, "faces_sampled": int(len(bpts)),
                 **({"note": c_note} if c_note else {})},
    )

    # ---- samples of X_c(0): bisection on rays.
    dirs = rng.standard_normal((n_dirs, d))
    if d == 2:
        th = np.linspace(0, 2 * np.pi, n_dirs, endpoint=False)
        dirs = np.column_stack([np.cos(th), np.sin(th)])
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    boundary = []
    for a in dirs:
        lo, hi = 0.0, (math.sqrt(c_sound / float(a @ Q @ a)) if c_sound > 0 else 0.0)
        if reg.solve(0, a * hi, zero_ua).value <= c_sound:
            lo = hi
        else:
            for _ in range(12):
                mid = 0.5 * (lo + hi)
                if reg.solve(0, a * mid, zero_ua).value <= c_sound:
                    lo = mid
                else:
                    hi = mid
        boundary.append(a * lo)
    boundary = np.array(boundary)
    pts = np.vstack([boundary, 0.5 * boundary, 0.15 * boundary])
    sols = [reg.solve(0, x, zero_ua) for x in pts]
    V = np.array([s.value for s in sols])
    cs = np.array([x @ Q @ x + s.u[0] @ R @ s.u[0] for x, s in zip(pts, sols)])
    c1_e, c1_witness = _ratio_witness(cs, pts, np.argmin)
    c2_e, c2_witness = _ratio_witness(V, pts, np.argmax)
    consts["c1"] = Constant(sound=c1, empirical=c1_e, paper=float(np.linalg.eigvalsh(Q).min()),
                            role="lower", method="sound: lambda_min(Q), a float lower bound with Q - c1 I >= 0 proven "
                                                 "exactly; empirical: min over X_c(0) samples of c_s(x, u*)/|x|^2 "
                                                 "(attained at details.witness.x)",
                            details={"witness": c1_witness})

    # ---- c2.
    L_f, L_g = lipschitz["L_f"]["sound"], lipschitz["L_g"]["sound"]
    u_r = vector_norm_up(np.ravel(ingredients.U_r))  # >= |u_r_max|_2
    Lbar_q = None if (L_f is None or L_g is None or not math.isfinite(L_f) or not math.isfinite(L_g)) \
        else Fraction(L_f) + Fraction(L_g) * Fraction(u_r)
    Lbar = float_up(Lbar_q) if Lbar_q is not None else None
    lamQ_f = float(np.linalg.eigvalsh(Q).max())
    c2_paper = None if Lbar is None else Lbar**N * float(np.linalg.eigvalsh(P).max()) + sum(Lbar**i * lamQ_f for i in range(N))
    c2_corr = None if Lbar_q is None else float_up(
        Lbar_q ** (2 * N) * Fraction(lamP) + sum((Lbar_q ** (2 * i) * Fraction(lam_Q) for i in range(N)), Fraction(0)))
    a1_ok = bool(term.exact and term.alpha_exact)
    consts["c2"] = Constant(
        sound=lamP if a1_ok else None, empirical=c2_e, paper=c2_paper,
        method=("sound: lambda_max(P), a float upper bound with c2 I - P >= 0 proven exactly: on X_c(0), inside X_f, "
                "the terminal feedback is admissible and costs at most x^T P x (Assumption 1, proven); "
                if a1_ok else
                "sound: none: Assumption 1 is not proven, and the corrected formula L_bar^(2N) lambda_max(P) + sum "
                "L_bar^(2i) lambda_max(Q) (in details) bounds the cost of the zero input only while its trajectory "
                "stays in X, where L_f holds, which nothing proves for a nonlinear prior; ")
               + "empirical: max over X_c(0) samples of V_m/|x|^2; paper: L_bar^N lambda_max(Q_f) + sum L_bar^i lambda_max(Q)",
        details={"corrected_formula": c2_corr, "L_bar": Lbar, "u_r_max": u_r, "witness": c2_witness},
    )

    consts["gamma"] = Constant(sound=gamma_upper(c1, consts["c2"].sound),
                               empirical=gamma_of(consts["c1"].empirical, consts["c2"].empirical),
                               paper=gamma_of(consts["c1"].paper, c2_paper),
                               method="gamma = 1 - c1/c2 (Lemma lem:stability, iv); sound: exact from the sound c1, c2, "
                                      "rounded up")

    # ---- c3: interval propagation of the reachable boxes, Lipschitz constants over their hull.
    t3 = time.perf_counter()
    w_max = Fraction(float(w_prime[0]))  # |w| <= w'_max, so |w_i| <= w'_max in every coordinate
    h_c = ellipsoid_halfwidths_upper(Qs, c_sound) if (c1 > 0 and c_sound > 0) else np.zeros(d)  # box of E_Q(c)
    b_half = np.array([float_up(Fraction(float(h)) + w_max) for h in h_c])  # box of E_Q(c) + W', rounded up
    u_max_a = np.broadcast_to(np.asarray(u_max, float), (m,))
    u_first = np.array([float_up(Fraction(float(a)) + Fraction(float(b))) for a, b in zip(u_max_a, ua_max)])
    u_box = np.maximum(u_first, u_prime)
    boxes, finite = _propagate_boxes(prior, -b_half, b_half, u_box, N)
    c3_s, info = None, {"reachable_boxes_finite": finite}
    if finite:
        hull_lo = np.min([b[0] for b in boxes], axis=0)
        hull_hi = np.max([b[1] for b in boxes], axis=0)
        f_sym, g_sym, syms = prior.sympy()
        lip_hull, _ = lipschitz_constants(f_sym, g_sym, syms, hull_lo, hull_hi)
        Lf_h, Lg_h = lip_hull["L_f"]["sound"], lip_hull["L_g"]["sound"]
        info.update({"hull": [hull_lo.tolist(), hull_hi.tolist()], "L_f_hull": Lf_h, "L_g_hull": Lg_h})
        if Lf_h is not None and Lg_h is not None and math.isfinite(Lf_h) and math.isfinite(Lg_h):
            Lam = Fraction(Lf_h) + Fraction(Lg_h) * Fraction(vector_norm_up(np.ravel(u_box)))  # sound sides only
            xmax = [Fraction(vector_norm_up(np.ravel(np.maximum(np.abs(lo_), np.abs(hi_))))) for lo_, hi_ in boxes]
            total = sum((2 * Fraction(lam_Q) * Lam**i * xmax[i] for i in range(N)), Fraction(0)) \
                + 2 * Fraction(lamP) * Lam**N * xmax[N]
            c3_s = float_up(total)
            info.update({"Lambda": float_up(Lam), "x_bound_last": float_up(xmax[N])})
        else:
            info["reason"] = "L_f or L_g over the hull has no finite sound side: no finite c3"
    gradV = _value_gradient_function(prior, Q, P, N)
    emp = 0.0
    wdirs = np.vstack([np.eye(d), -np.eye(d)]) * float(w_prime[1])
    box = np.concatenate([u_first] + [u_prime] * (N - 1))
    for y in boundary:
        for w in wdirs:
            for _ in range(4):
                U = rng.choice([-1.0, 1.0], size=box.size) * box
                emp = max(emp, float(np.linalg.norm(np.asarray(gradV(y + w, U)).reshape(-1))))
    consts["c3"] = Constant(
        sound=c3_s, empirical=emp, paper=None,
        method="Lipschitz constant in x of V_m(x, u) for fixed inputs on X_c(0) + W': sound: sum 2 |Q_i| Lambda^i max|x_i| "
               "over interval-propagated reachable boxes (sound L_f, L_g over their hull, exact sum rounded up); "
               "empirical: |grad_x V| at boundary points plus W' vertices, random input vertices",
        details=info,
    )
    timings = {"c3_s": time.perf_counter() - t3}

    consts["c_bar"] = Constant(sound=c_bar_upper(c1, consts["c2"].sound, consts["c3"].sound, w_prime[0]),
                               empirical=c_bar_of(consts["c1"].empirical, consts["c2"].empirical, emp, w_prime[1]),
                               paper=c_bar_of(consts["c1"].paper, c2_paper, consts["c3"].sound, w_prime[2]),
                               method="c_bar = c2 c3 (delta_g u^a_max + w_max) / c1 (Proposition prop:main_tube); "
                                      "sound: exact from the sound c1, c2, c3, w'_max, rounded up")
    consts["c3_hat"] = Constant(sound=consts["c3"].sound, empirical=emp, paper=None,
                                method="c3 on X_c_hat(0) + W': taken equal to c3 (X_c_hat(0) lies in X_c(0))",
                                details={"c_hat_sound": c_sound})
    timings["total_s"] = time.perf_counter() - t0
    return consts, {"X_c": boundary}, timings
