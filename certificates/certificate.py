"""The certificate of a design: ingredients, bounds, sets, constants, verdicts.

:func:`build_certificate` assembles ``certificate.json`` (DESIGN section 6)
for the learning controller (``deep`` by default) from its ingredients and
the data of the design; the other controllers' ingredients are summarised
beside it. The result is deterministic for a given config (timings are
returned separately).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .bounds import UncertaintyBound
from .conditions import CERTIFIED, INCONCLUSIVE, REFUTED, Condition, combine, judge
from .constants import Constant, value_constants
from .design import Ingredients
from .rounding import Bracket
from .terminal import assumption1_verdict
from .tightening import verify_rpi
from .tripwire import RTOL as TRIPWIRE_RTOL
from .tripwire import bound_breaches, breaches
from .verified import norm2_upper

SCHEMA = "deepmpc-verify/certificate/v1"


@dataclass
class CertificateInputs:
    """What the certificate is computed from (all plain arrays)."""

    name: str
    config_sha256: str
    controller: str
    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    N: int
    u_max: np.ndarray
    x_min: np.ndarray
    x_max: np.ndarray
    theta: float
    W_bar: np.ndarray
    ingredients: dict[str, Ingredients]
    h_bound: UncertaintyBound
    state_names: list[str]
    input_names: list[str]
    #: ``(weights, activations, description)`` of the initial network of the controller, or None.
    network: tuple | None = None
    #: Analytic evidence on Assumption 3 (e.g. noise makes eps_j(0) != 0): {"refuted": bool, "reason": str}.
    assumption3_evidence: dict | None = None
    #: Empirical beta from simulated data: {"value": float, "method": str, ...} or None.
    beta_empirical: dict | None = None
    #: Witnesses from simulated data: {constant: (value, description)}; applied where tighter.
    empirical_updates: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    #: A nonlinear prior (controller.system.NonlinearPrior) and its Lipschitz constants, or None (linear).
    prior: object | None = None
    lipschitz: dict | None = None


def _lst(a) -> list:
    return np.asarray(a, float).tolist()


def _polytope_dict(P) -> dict:
    return {"A": _lst(P.A), "b": _lst(P.b)}


def _network_constants(network, x_min, x_max) -> tuple[dict[str, Constant], dict]:
    """``sigma`` (refined for the given network), ``m`` and ``L_phi`` of the initial network."""
    out: dict[str, Constant] = {}
    info: dict = {}
    if network is None:
        return out, info
    weights, acts, label = network
    info["network"] = label
    try:
        from .interval import feature_norm_bounds

        fb = feature_norm_bounds(weights, acts, x_min, x_max)
        fbd = fb.to_dict()
        info["feature_norm_bounds"] = fbd
        out["sigma_initial_network"] = Constant(
            sound=fbd.get("sigma_sound"), empirical=fbd.get("sigma_empirical"), paper=fbd.get("sigma_trivial"),
            method=f"interval bound propagation over X ({fbd.get('n_cells')} cells) for {label}; valid for that network only",
        )
        out["m"] = Constant(
            sound=1.0, empirical=fbd.get("m_empirical"), paper=None, role="lower",
            method="sound: |phi_j| >= 1 for every network (first entry 1); empirical: smallest |phi| of "
                   f"{label} over X (IBP gives {fbd.get('m_sound')} for that network)",
        )
    except Exception as exc:  # noqa: BLE001 - report, do not fail the certificate
        info["feature_norm_bounds_error"] = f"{type(exc).__name__}: {exc}"
    try:
        from .lipschitz import network_lipschitz

        lip = network_lipschitz(weights, acts, x_min, x_max)
        info["lipschitz"] = {k: v for k, v in lip.items() if k not in ("solve_time_s",)}
        out["L_phi"] = Constant(
            sound=lip.get("sound"), empirical=lip.get("empirical"), paper=None,
            method=f"Lipschitz constant of phi for {label}: {lip.get('method')}",
        )
    except Exception as exc:  # noqa: BLE001
        info["lipschitz_error"] = f"{type(exc).__name__}: {exc}"
    return out, info


def build_certificate(inp: CertificateInputs) -> tuple[dict, dict]:
    """``(certificate, timings)`` for the controller ``inp.controller``."""
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    ing = inp.ingredients[inp.controller]
    b = ing.bounds
    d, m = inp.B.shape

    # ---- bounds.
    hb = inp.h_bound
    nonlinear = inp.prior is not None
    if nonlinear and not inp.prior.constant_g:
        w_emp = _sampled_g_norm(inp.prior, inp.x_min, inp.x_max, b.ua_max_i + hb.empirical)
    else:
        w_emp = _matched_norm(inp.B, b.ua_max_i + hb.empirical)
    bounds = b.to_dict()
    bounds["h_bound"] = hb.to_dict()
    bounds["refined"]["w_prime_max_empirical"] = w_emp

    # ---- constants.
    consts: dict[str, Constant] = {}
    if nonlinear:
        lip = inp.lipschitz
        for key in ("L_f", "L_g", "delta_g"):
            k = lip[key]
            consts[key] = Constant(k["sound"], k["empirical"], None, f"over X: {k['method']}")
        consts["delta_g_hat"] = Constant(lip["delta_g"]["sound"], lip["delta_g"]["empirical"], None,
                                         "|g(x)| on X_c_hat(0): bounded by delta_g over X")
    else:
        L_f, L_f_emp = norm2_upper(inp.A), _attained_norm(inp.A)
        delta_g, delta_g_emp = norm2_upper(inp.B), _attained_norm(inp.B)
        proof = "sound: a float candidate s proven by s^2 I - M^T M >= 0 in exact rational arithmetic; " \
                "empirical: |M v| at the computed top right singular vector v"
        consts["L_f"] = Constant(L_f, L_f_emp, L_f_emp, f"|A|_2 (linear prior f(x) = A x); {proof}")
        consts["L_g"] = Constant(0.0, 0.0, 0.0, "closed form: g(x) = B is constant")
        consts["delta_g"] = Constant(delta_g, delta_g_emp, delta_g_emp, f"|B|_2 (g(x) = B); {proof}")
        consts["delta_g_hat"] = Constant(delta_g, delta_g_emp, delta_g_emp, "|g(x)| on X_c_hat(0): |B|_2 (g constant)")
    consts["sigma"] = Constant(b.sigma, None, b.sigma, "sqrt(1 + n_L): a bounded last activation bounds |phi| for every retrained network")
    consts["w_prime_max"] = Constant(
        sound=b.w_prime_max_refined, empirical=w_emp, paper=b.w_prime_max,
        method="delta_g u^a_max + w_max; sound: max |B v| over |v_i| <= W_bar_i sigma + sup|h_i| (refined, exact "
               "at the corners, rounded up); empirical: the same with the sampled sup|h_i|"
               + ("; ASSUMED: sup|h_i| is the bound stated in the config (uncertainty.bound), not proven" if hb.assumed else ""),
        details={"assumes": ["uncertainty.bound"]} if hb.assumed else {},
    )
    consts["theta"] = Constant(inp.theta, inp.theta, inp.theta, "config (adaptive.theta)")
    t1 = time.perf_counter()
    w3 = (b.w_prime_max_refined, w_emp, b.w_prime_max)
    if nonlinear:
        from types import SimpleNamespace

        from .nonlinear_constants import nonlinear_value_constants

        nc, samples, ntime = nonlinear_value_constants(inp.prior, inp.Q, inp.R, inp.N, inp.u_max, ing, inp.x_min,
                                                       inp.x_max, w3, inp.lipschitz)
        # X_c(0) lies in {x : x^T Q x <= c}: the outer ellipsoid is Q.
        vc = SimpleNamespace(constants=nc, samples=samples, timings=ntime, matrices={"P_ric": np.asarray(inp.Q, float)})
    else:
        vc = value_constants(inp.A, inp.B, inp.Q, inp.R, inp.N, inp.u_max, ing, inp.x_min, inp.x_max, w3)
    timings["value_constants_s"] = time.perf_counter() - t1
    timings.update({f"value_{k}": v for k, v in vc.timings.items()})
    consts.update(vc.constants)
    t1 = time.perf_counter()
    net_consts, net_info = _network_constants(inp.network, inp.x_min, inp.x_max)
    timings["network_s"] = time.perf_counter() - t1
    consts.update(net_consts)
    if "m" not in consts:
        consts["m"] = Constant(1.0, None, None, "|phi_j| >= 1 for every network (first entry 1)", role="lower")
    if "sigma_initial_network" in consts:
        consts["sigma"].empirical = consts["sigma_initial_network"].empirical
    for name, (value, what) in inp.empirical_updates.items():
        k = consts.get(name)
        if k is None or value is None:
            continue
        tighter = k.empirical is None or (value > k.empirical if k.role == "upper" else value < k.empirical)
        k.details = {**k.details, "simulated_witness": {"value": value, "from": what, "used": bool(tighter)}}
        if tighter:
            k.empirical = value
            k.method += f"; empirical side tightened by {what}"
    beta = inp.beta_empirical
    consts["beta"] = Constant(
        sound=None,
        empirical=None if beta is None else beta.get("value"),
        paper=None,
        method=("sound: none; nothing proves Assumption as:notation_small_gain (eps_j depends on the unknown ideal "
                "weights W*). " + ("empirical: " + beta["method"] if beta else "empirical: needs simulated data")),
        details={} if beta is None else {k: v for k, v in beta.items() if k not in ("value", "method")},
    )

    # ---- the tripwire: no sound side may be beaten by its own witness.
    trip = breaches(consts)
    trip.update(bound_breaches("h_bound", hb.sound, hb.empirical, hb.witness))
    breached = _propagate(set(trip), DEPENDS)
    for name in breached & set(consts):
        consts[name].details = {**consts[name].details, "tripwire": trip.get(name, {"inherited_from": sorted(
            dep for dep in DEPENDS.get(name, ()) if dep in breached)})}
    assumptions = []
    if hb.assumed:
        assumptions.append({
            "name": "uncertainty.bound",
            "statement": f"|h_i(x)| <= {', '.join(f'{v:g}' for v in hb.sound)} on X (stated in the config, not proven)",
            "used_by": ["w_prime_max", "c3", "c3_hat", "c_bar", "proposition1", "theorem1", "the tube (sets.tightening)",
                        "the disturbance_bound claim"],
            "contradicted_by_samples": bool(hb.beaten),
        })

    # ---- conditions.
    conditions = {}
    a1 = assumption1_verdict(ing.terminal)
    conditions["assumption1"] = {**a1, "condition": "c_f(f_bar(x, Kx)) - c_f(x) <= -c_s(x, Kx) on X_f, K x in U'"}
    conditions["assumption2"] = _assumption2(consts, hb, inp.W_bar, b, breached)
    conditions["assumption3"] = _assumption3(inp.assumption3_evidence, consts["beta"])
    prop = Condition(
        "proposition1", "delta_g u^a_max + w_max < c1 c / (c2 c3)",
        lhs=lambda v: v["w_prime_max"],
        rhs=lambda v: v["c1"] * v["c"] / (v["c2"] * v["c3"]),
        uses=("w_prime_max", "c1", "c", "c2", "c3"),
    )
    p1 = judge(prop, consts, breached)
    if conditions["assumption1"]["verdict"] != CERTIFIED and p1["verdict"] == CERTIFIED:
        p1 = {**p1, "verdict": INCONCLUSIVE, "decided_by": ["assumption1"]}
    p1["requires"] = ["assumption1"]
    conditions["proposition1"] = p1
    gamma_c = Condition("gamma_squared", "gamma^2 < 1/2", lhs=lambda v: v["gamma"] ** 2, rhs=lambda v: 0.5, uses=("gamma",))

    def beta_rhs(v):
        g2 = 1 - 2 * v["gamma"] ** 2
        if g2.hi <= 0:
            return -math.inf  # sqrt of a negative number: no beta > 0 can satisfy it
        g2 = Bracket(max(g2.lo, 0), g2.hi)
        return v["c1"] * v["m"] / (Bracket.of(2).sqrt() * v["sigma"] * v["c3_hat"] * v["delta_g_hat"]) * (g2 * (1 - v["theta"])).sqrt()

    beta_c = Condition(
        "beta", "beta < c1 m / (sqrt(2) sigma c3_hat delta_g_hat) sqrt((1 - 2 gamma^2)(1 - theta))",
        lhs=lambda v: v["beta"],
        rhs=beta_rhs, uses=("beta", "c1", "m", "sigma", "c3_hat", "delta_g_hat", "gamma", "theta"),
    )
    parts = {
        "proposition1_condition": {k: v for k, v in p1.items() if k != "requires"},
        "gamma_squared": judge(gamma_c, consts, breached),
        "beta": judge(beta_c, consts, breached),
        "assumption1": conditions["assumption1"],
        "assumption2": conditions["assumption2"],
        "assumption3": conditions["assumption3"],
    }
    conditions["theorem1"] = combine(
        "theorem1", "w'_max < c1 c/(c2 c3), gamma^2 < 1/2, beta < ..., with assumptions 1-3", parts)
    if hb.assumed:
        for key in ("proposition1", "theorem1"):
            conditions[key]["assumes"] = ["uncertainty.bound"]

    # ---- sets.
    sets = _sets(inp, ing)
    if "h_bound" in breached:
        sets["tightening"]["proven"] = False
        sets["tightening"]["not_proven_because"] = "the bound on h it is built from is beaten by samples (tripwire)"
    sets["X"] = {"lo": _lst(inp.x_min), "hi": _lst(inp.x_max)}
    sets["X_f"] = {"Q_f": _lst(ing.terminal.Q_f), "alpha": float(ing.terminal.alpha)}
    for key, level in (("X_c", consts["c"].sound), ("X_c_bar", consts["c_bar"].sound)):
        entry = {"level": level, "outer_ellipsoid": _lst(vc.matrices["P_ric"])}
        if key in vc.samples and d == 2:
            entry["boundary"] = _lst(np.round(vc.samples[key], 12))
        sets[key] = entry
    timings["total_s"] = time.perf_counter() - t0
    verdicts = {k: v["verdict"] for k, v in conditions.items()}
    cert = {
        "schema": SCHEMA,
        "name": inp.name,
        "config_sha256": inp.config_sha256,
        "controller": inp.controller,
        "terminal": {**ing.terminal.to_dict(), "assumption1": {"verdict": a1["verdict"], "exact": a1["exact"],
                                                               "alpha_exact": a1["alpha_exact"], "margin": a1["margin"]}},
        "bounds": bounds,
        "sets": sets,
        "constants": {k: c.to_dict() for k, c in consts.items()},
        "conditions": conditions,
        "verdicts": verdicts,
        "all_certified": all(v == CERTIFIED for v in verdicts.values()),
        "assumptions": assumptions,
        "tripwire": {
            "rule": "upper bounds: sound >= empirical; lower bounds: sound <= empirical; stated bounds hold on samples",
            "relative_tolerance": TRIPWIRE_RTOL,
            "breaches": trip,
            "not_certifiable": sorted(breached),
        },
        "network": net_info,
        "controllers": {name: _controller_summary(i) for name, i in inp.ingredients.items()},
        "notes": list(dict.fromkeys(inp.notes + ing.notes)),
    }
    return cert, timings


#: What each sound side rests on: a breach of any of them makes it unusable too.
DEPENDS: dict[str, tuple[str, ...]] = {
    "w_prime_max": ("h_bound", "delta_g", "sigma"),
    "c3": ("h_bound", "w_prime_max", "c"),
    "c3_hat": ("c3", "c_bar", "c"),
    "c_bar": ("c1", "c2", "c3", "w_prime_max"),
    "gamma": ("c1", "c2"),
    "c2": ("c",),
    "delta_g_hat": ("delta_g",),
}


def _propagate(breached: set[str], depends: dict[str, tuple[str, ...]]) -> set[str]:
    """Close ``breached`` under ``depends`` (a constant resting on a breached one is breached)."""
    out = {b.split("[")[0] for b in breached}
    changed = True
    while changed:
        changed = False
        for name, deps in depends.items():
            if name not in out and any(dep in out for dep in deps):
                out.add(name)
                changed = True
    return out


def _attained_norm(M: np.ndarray) -> float:
    """``|M v|_2`` at the float top right singular vector ``v`` (a witness of ``|M|_2``)."""
    M = np.atleast_2d(np.asarray(M, float))
    if M.size == 0:
        return 0.0
    v = np.linalg.svd(M)[2][0]
    return float(np.linalg.norm(M @ v) / np.linalg.norm(v))


def _sampled_g_norm(prior, x_min, x_max, radius) -> float:
    """max |g(x) v| over a grid of X and the corners of the box |v_i| <= radius_i (a witness)."""
    import itertools

    d = prior.d
    n = max(2, int(round(2000 ** (1 / d))))
    grid = np.stack(np.meshgrid(*[np.linspace(a, b, n) for a, b in zip(x_min, x_max)], indexing="ij"), -1).reshape(-1, d)
    corners = np.array(list(itertools.product(*[(-r, r) for r in radius])))
    return float(max(np.max(np.linalg.norm(corners @ prior.g(x).T, axis=1)) for x in grid))


def _matched_norm(B: np.ndarray, radius: np.ndarray) -> float:
    from .bounds import _max_norm_box

    return _max_norm_box(np.asarray(B, float), np.asarray(radius, float))


def _assumption2(consts: dict[str, Constant], hb: UncertaintyBound, W_bar: np.ndarray, b, breached=frozenset()) -> dict:
    """Assumption ``as:bounds_uncertainty``: W* bounded, |phi_j| <= sigma, |eps_j| <= eps_bar.

    The ideal weights are not identifiable, but the assumption only asks
    that some exist: ``W* = 0`` satisfies ``|W*^(i)| <= W_bar_i`` with
    ``eps_j = h``, ``eps_bar = sup |h|``. It is certified whenever ``sigma``
    is proven (a bounded last activation) and ``sup |h|`` is bounded.
    """
    sigma = consts["sigma"].sound
    hs = float(np.linalg.norm(hb.sound))
    ok = sigma is not None and math.isfinite(sigma) and math.isfinite(hs)
    defect = sorted({"sigma", "h_bound"} & set(breached))
    out_defect = {"defect": defect, "reason": "the sound side of " + ", ".join(defect) + " is beaten by samples"} if defect else {}
    return {
        **out_defect,
        "verdict": CERTIFIED if (ok and not defect) else INCONCLUSIVE,
        "condition": "exist W* with |W*^(i)| <= W_bar_i, |phi_j| <= sigma, |eps_j| <= eps_bar",
        "lhs": 0.0,
        "rhs": float(np.min(W_bar)),
        "margin": float(np.min(W_bar)),
        "witness": {"W_star": 0.0, "eps_bar": hs, "sigma": sigma},
        "note": "witness W* = 0 (eps_j = h, eps_bar = |sup h|); the assumption carries weight only through "
                "eps_bar and, in Theorem 1, beta",
        "reach": {"sup_h_sound": [float(v) for v in hb.sound], "W_bar_i_sigma": [float(v) for v in b.ua_max_i],
                  "adaptive_input_can_cancel_h": bool(np.all(hb.sound <= b.ua_max_i))},
    }


def _assumption3(evidence: dict | None, beta: Constant) -> dict:
    base = {"condition": "exists beta > 0: |eps_j(x)| <= beta |x|^2 on X_c_hat(0) for all j",
            "lhs": beta.empirical, "rhs": None, "margin": None}
    if evidence and evidence.get("refuted"):
        return {**base, "verdict": REFUTED, "reason": evidence["reason"]}
    reason = (evidence or {}).get("reason") or "nothing proves a quadratic bound on the reconstruction error"
    return {**base, "verdict": INCONCLUSIVE, "reason": reason, "decided_by": ["beta"]}


def _sets(inp: CertificateInputs, ing: Ingredients) -> dict:
    out = {
        "tightening": {
            "method": ing.tightening,
            "feasible": bool(ing.tightening_feasible),
            "reason": ing.tightening_reason,
            "disturbance_set": type(ing.W).__name__ if ing.W is not None else None,
        },
        "X_r": _polytope_dict(_box_polytope(ing.X_r_lo, ing.X_r_hi)),
        "U_r": {"u_max": _lst(ing.U_r)},
        "U_prime": {"u_max": _lst(ing.u_prime)},
        "governor_uses": "X_r, U_r" if ing.tightening_feasible else "X, U' (the tube does not fit)",
    }
    if ing.x_tight is not None:
        out["tightening"]["x"] = ing.x_tight.to_dict()
        out["tightening"]["u"] = ing.u_tight.to_dict()
    if ing.Z is not None:
        Z = ing.Z
        ver = _Verified(Z.verification()) if hasattr(Z, "verification") else verify_rpi(Z, Z.A_K_exact, ing.W)
        poly = Z.outer_polytope()
        out["Z"] = {**_polytope_dict(poly), **Z.to_dict(), "rpi_verification": ver.to_dict()}
        if Z.dim == 2:
            out["Z"]["vertices"] = _lst(Z.vertices_2d())
    if inp.A.shape[0] == 2:
        lo, hi = ing.X_r_lo, ing.X_r_hi
        out["X_r"]["vertices"] = [[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]]
    return out


class _Verified:
    def __init__(self, d: dict) -> None:
        self._d = d

    def to_dict(self) -> dict:
        return self._d


def _box_polytope(lo, hi):
    from .polytope import HPolytope

    return HPolytope.from_box(np.asarray(lo, float), np.asarray(hi, float))


def _controller_summary(ing: Ingredients) -> dict:
    return {
        "u_prime": _lst(ing.u_prime),
        "ua_max": _lst(ing.bounds.ua_max_i),
        "w_prime_max": ing.bounds.w_prime_max_refined,
        "terminal_alpha": float(ing.terminal.alpha),
        "tightening_feasible": bool(ing.tightening_feasible),
        "tightening_reason": ing.tightening_reason,
        "X_r": {"lo": _lst(ing.X_r_lo), "hi": _lst(ing.X_r_hi)},
        "U_r": _lst(ing.U_r),
    }
