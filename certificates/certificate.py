"""The certificate of a design: ingredients, bounds, sets, constants, verdicts.

Two steps (DESIGN section 6). :func:`prove` computes every sound side of
``certificate.json`` for the learning controller (``deep`` by default):
bounds, sets, the prior's Jacobian bounds, the value-function constants,
the network bounds. That is the expensive part and it runs once per
design; its :class:`Proof` is plain data that can be saved and reloaded.
:func:`judge` takes a proof and the evidence of a simulation (witnesses
for empirical sides, an empirical ``beta``), runs the tripwire and decides
the verdicts; it is cheap and does not prove anything. The other
controllers' ingredients are summarised beside the certified one. The
result is deterministic for a given config (timings are kept apart).
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np

from .bounds import UncertaintyBound
from .conditions import CERTIFIED, INCONCLUSIVE, REFUTED, Condition, combine
from .conditions import judge as judge_condition
from .constants import Constant
from .design import Ingredients
from .exact import exact_schur_stable, minimal_rpi_support_exceeds
from .jsonable import jsonable
from .memo import cached
from .priors import Prior
from .rounding import Bracket, float_down
from .terminal import assumption1_verdict
from .tightening import Ball, MatchedBox, RPISet, verify_rpi
from .tripwire import RTOL as TRIPWIRE_RTOL
from .tripwire import bound_breaches, breaches

SCHEMA = "deepmpc-verify/certificate/v1"

#: The paper's conditions: ``all_certified`` (and ``--require all``) is about these; the toolkit's additions
#: (``theorem1_strengthened``, ``direct_invariance``, ``tightening``) are judged beside them.
PAPER_CONDITIONS = ("assumption1", "assumption2", "assumption3", "proposition1", "theorem1")

#: Cap of the exact refutation of the tube (:func:`_tube_refutation`): the work summed over the faces tried
#: (bit length of the row times d (d + m) per term, about 0.2 ns a unit), and the terms per face as a multiple
#: of the terms the float series needs to converge.
_TUBE_REFUTE_WORK = 1.5e9
_TUBE_REFUTE_TERMS_FACTOR = 2


@dataclass
class CertificateInputs:
    """What the certificate is computed from: the prior, the design data, the ingredients."""

    name: str
    config_sha256: str
    controller: str
    #: The prior (a :class:`certificates.priors.Prior`): every question that depends on its kind goes to it.
    prior: Prior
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
    notes: list[str] = field(default_factory=list)


@dataclass
class Proof:
    """Every sound side of one certificate, computed once (the ``prove`` stage's artefact).

    Evidence from simulation moves only empirical sides; :func:`judge` then
    decides the verdicts again from these stored constants without redoing
    any proof. A proof is plain data: :meth:`to_dict` and :meth:`from_dict`
    round-trip it losslessly (non-finite floats included), so a saved proof
    is judged to the same certificate as a fresh one.
    """

    header: dict
    terminal: dict
    bounds: dict
    sets: dict
    constants: dict[str, Constant]
    assumption1: dict
    h_bound: UncertaintyBound
    W_bar: list
    ua_max: list
    assumption3_evidence: dict | None
    network: dict
    controllers: dict
    notes: list
    timings: dict
    #: The direct invariance route (:meth:`certificates.direct.DirectRoute.to_dict`).
    direct: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        out = {k: getattr(self, k) for k in self.__dataclass_fields__}
        out["constants"] = {k: _constant_state(c) for k, c in self.constants.items()}
        hb = self.h_bound
        out["h_bound"] = {"sound": hb.sound, "empirical": hb.empirical, "method": hb.method, "assumed": hb.assumed,
                          "witness": list(hb.witness)}
        return jsonable(out, keep_nonfinite=True)

    @classmethod
    def from_dict(cls, data: dict) -> Proof:
        data = dict(data)
        data["constants"] = {k: Constant(**c) for k, c in data["constants"].items()}
        hb = data["h_bound"]
        data["h_bound"] = UncertaintyBound(sound=np.asarray(hb["sound"], float), empirical=np.asarray(hb["empirical"], float),
                                           method=hb["method"], assumed=bool(hb["assumed"]), witness=tuple(hb["witness"]))
        return cls(**data)


def _constant_state(c: Constant) -> dict:
    return {"sound": c.sound, "empirical": c.empirical, "paper": c.paper, "method": c.method, "role": c.role,
            "details": c.details}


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


def _network_key(network) -> tuple | None:
    """The exact inputs of :func:`_network_constants` besides X: the weights (arrays), activations and label."""
    if network is None:
        return None
    weights, acts, label = network
    return ([tuple(np.asarray(a) for a in layer) for layer in weights], tuple(acts), label)


def prove(inp: CertificateInputs) -> Proof:
    """Every sound side of the certificate of ``inp.controller`` (the expensive part, run once).

    Bounds, sets and their exact re-checks, the Jacobian bounds of the
    prior, the value-function constants (SDPs, exact checks), the network's
    IBP and Lipschitz bounds; each constant with its empirical side from the
    tool's own sampling (simulated witnesses are added by :func:`judge`).
    """
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    ing = inp.ingredients[inp.controller]
    b = ing.bounds
    prior = inp.prior

    # ---- bounds.
    hb = inp.h_bound
    w_emp = prior.disturbance_witness(inp.x_min, inp.x_max, b.ua_max_i + hb.empirical)
    bounds = b.to_dict()
    bounds["h_bound"] = hb.to_dict()
    bounds["refined"]["w_prime_max_empirical"] = w_emp

    # ---- constants.
    consts: dict[str, Constant] = dict(prior.lipschitz_constants(inp.x_min, inp.x_max))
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
    vc = prior.value_constants(inp.Q, inp.R, inp.N, inp.u_max, ing, inp.x_min, inp.x_max, w3)
    timings["value_constants_s"] = time.perf_counter() - t1
    timings.update({f"value_{k}": v for k, v in vc.timings.items()})
    consts.update(vc.constants)
    t1 = time.perf_counter()
    # The network's bounds depend on its weights and X only (not on the scale of the uncertainty, W_bar, R, N):
    # memoized by the frontier (certificates.memo: keyed by the exact inputs, the same numbers as recomputed).
    net_consts, net_info = cached("network_constants", (_network_key(inp.network), inp.x_min, inp.x_max),
                                  lambda: _network_constants(inp.network, inp.x_min, inp.x_max))
    timings["network_s"] = time.perf_counter() - t1
    consts.update(net_consts)
    if "m" not in consts:
        consts["m"] = Constant(1.0, None, None, "|phi_j| >= 1 for every network (first entry 1)", role="lower")
    if "sigma_initial_network" in consts:
        consts["sigma"].empirical = consts["sigma_initial_network"].empirical

    # ---- sets.
    sets = _sets(inp, ing)
    sets["X"] = {"lo": _lst(inp.x_min), "hi": _lst(inp.x_max)}
    sets["X_f"] = {"Q_f": _lst(ing.terminal.Q_f), "alpha": float(ing.terminal.alpha)}
    for key, level in (("X_c", consts["c"].sound), ("X_c_bar", consts["c_bar"].sound)):
        entry = {"level": level, "outer_ellipsoid": _lst(vc.matrices["P_ric"])}
        if key in vc.samples and prior.d == 2:
            entry["boundary"] = _lst(np.round(vc.samples[key], 12))
        sets[key] = entry
    a1 = assumption1_verdict(ing.terminal)
    t1 = time.perf_counter()
    direct = prior.direct_route(inp.Q, inp.R, inp.N, inp.u_max, ing, hb.sound, inp.x_min, inp.x_max).to_dict(timings=False)
    timings["direct_s"] = time.perf_counter() - t1
    timings["total_s"] = time.perf_counter() - t0
    return Proof(
        header={"schema": SCHEMA, "name": inp.name, "config_sha256": inp.config_sha256, "controller": inp.controller},
        terminal=ing.terminal.to_dict(),
        bounds=bounds,
        sets=sets,
        constants=consts,
        assumption1=a1,
        h_bound=hb,
        W_bar=_lst(inp.W_bar),
        ua_max=_lst(b.ua_max_i),
        assumption3_evidence=inp.assumption3_evidence,
        network=net_info,
        controllers={name: _controller_summary(i) for name, i in inp.ingredients.items()},
        notes=list(dict.fromkeys(inp.notes + ing.notes)),
        timings=timings,
        direct=direct,
    )


def judge(proof: Proof, beta_empirical: dict | None = None, empirical_updates: dict | None = None) -> dict:
    """The certificate: the proof's constants with simulated evidence on their empirical sides, judged.

    ``beta_empirical`` is the empirical ``beta`` from simulated data
    (``{"value", "method", ...}``) or None; ``empirical_updates`` maps a
    constant to ``(value, description)`` of a simulated witness, applied
    where it is tighter. Nothing here proves anything: the sound sides are
    the proof's, the tripwire and the verdicts are decided again. ``proof``
    is not modified.
    """
    consts = copy.deepcopy(proof.constants)
    hb = proof.h_bound
    for name, (value, what) in (empirical_updates or {}).items():
        k = consts.get(name)
        if k is None or value is None:
            continue
        tighter = k.empirical is None or (value > k.empirical if k.role == "upper" else value < k.empirical)
        k.details = {**k.details, "simulated_witness": {"value": value, "from": what, "used": bool(tighter)}}
        if tighter:
            k.empirical = value
            k.method += f"; empirical side tightened by {what}"
    beta = beta_empirical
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
    a1 = copy.deepcopy(proof.assumption1)
    conditions["assumption1"] = {**a1, "condition": "c_f(f_bar(x, Kx)) - c_f(x) <= -c_s(x, Kx) on X_f, K x in U'"}
    conditions["assumption2"] = _assumption2(consts, hb, np.asarray(proof.W_bar, float), np.asarray(proof.ua_max, float),
                                             breached)
    conditions["assumption3"] = _assumption3(proof.assumption3_evidence, consts["beta"])
    prop = Condition(
        "proposition1", "delta_g u^a_max + w_max < c1 c / (c2 c3)",
        lhs=lambda v: v["w_prime_max"],
        rhs=lambda v: v["c1"] * v["c"] / (v["c2"] * v["c3"]),
        uses=("w_prime_max", "c1", "c", "c2", "c3"),
    )
    p1 = judge_condition(prop, consts, breached)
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
        "gamma_squared": judge_condition(gamma_c, consts, breached),
        "beta": judge_condition(beta_c, consts, breached),
        "assumption1": conditions["assumption1"],
        "assumption2": conditions["assumption2"],
        "assumption3": conditions["assumption3"],
    }
    conditions["theorem1"] = combine(
        "theorem1", "w'_max < c1 c/(c2 c3), gamma^2 < 1/2, beta < ..., with assumptions 1-3", parts)
    conditions["theorem1_strengthened"] = _theorem1_strengthened(consts, breached, parts)
    if hb.assumed:
        for key in ("proposition1", "theorem1", "theorem1_strengthened"):
            conditions[key]["assumes"] = ["uncertainty.bound"]

    # ---- sets.
    sets = copy.deepcopy(proof.sets)
    if "h_bound" in breached:
        sets["tightening"]["proven"] = False
        sets["tightening"]["not_proven_because"] = "the bound on h it is built from is beaten by samples (tripwire)"
    conditions["direct_invariance"] = _direct_condition(proof.direct, breached, hb.assumed)
    if proof.direct.get("S") is not None:
        sets["direct"] = {k: copy.deepcopy(proof.direct[k]) for k in ("S", "Z", "K_0", "A_0")}
    conditions["tightening"] = _tightening_condition(sets, np.asarray(proof.sets["X"]["hi"], float)
                                                     - np.asarray(proof.sets["X"]["lo"], float),
                                                     np.asarray(proof.sets["U_prime"]["u_max"], float))
    verdicts = {k: v["verdict"] for k, v in conditions.items()}
    return {
        **copy.deepcopy(proof.header),
        "terminal": {**copy.deepcopy(proof.terminal), "assumption1": {
            "verdict": a1["verdict"], "exact": a1["exact"], "alpha_exact": a1["alpha_exact"], "margin": a1["margin"]}},
        "bounds": copy.deepcopy(proof.bounds),
        "sets": sets,
        "constants": {k: c.to_dict() for k, c in consts.items()},
        "conditions": conditions,
        "verdicts": verdicts,
        "all_certified": all(verdicts[k] == CERTIFIED for k in PAPER_CONDITIONS),
        "assumptions": assumptions,
        "tripwire": {
            "rule": "upper bounds: sound >= empirical; lower bounds: sound <= empirical; stated bounds hold on samples",
            "relative_tolerance": TRIPWIRE_RTOL,
            "breaches": trip,
            "not_certifiable": sorted(breached),
        },
        "network": copy.deepcopy(proof.network),
        "controllers": copy.deepcopy(proof.controllers),
        "notes": list(proof.notes),
    }


def _direct_condition(direct: dict, breached: set[str], assumed: bool) -> dict:
    """``direct_invariance``: the route's own verdict, not certified when the bound on ``h`` it uses is breached."""
    keep = ("verdict", "condition", "margin", "reason", "premises", "claims", "details")
    out = {k: copy.deepcopy(direct.get(k)) for k in keep}
    out.update(lhs=0.0, rhs=direct.get("margin"), argument="docs/DIRECT_ROUTE.md")
    if "h_bound" in breached and out["verdict"] == CERTIFIED:
        out.update(verdict=INCONCLUSIVE, defect=["h_bound"],
                   reason="the bound on h the route rests on is beaten by samples (tripwire)")
    if assumed:
        out["assumes"] = ["uncertainty.bound"]
    return out


def _tightening_condition(sets: dict, x_width: np.ndarray, u_prime: np.ndarray) -> dict:
    """The tube of the governor: ``X_r = X (-) Z`` and ``U_r = U' (-) K Z`` nonempty, ``Z`` proven RPI.

    ``margin`` is the smallest relative room the tube leaves: the width of
    ``X_r`` over that of ``X`` per state, and each face of ``U_r`` over
    ``u'`` per input (rounded down; negative when the tube does not fit).
    Certified when the tightening is built from the proven RPI set and fits;
    refuted when even the minimal RPI set cannot fit, as decided exactly in
    the prove stage (``sets.tightening.refutation``, :func:`_tube_refutation`;
    only for ``rpi``: a Lipschitz tube is not minimal); inconclusive otherwise.
    """
    t = sets["tightening"]
    base = {"condition": "X (-) Z and U' (-) K Z nonempty, Z robust positively invariant (proven)",
            "lhs": 0.0, "rhs": None, "margin": None}
    if t["method"] not in ("rpi", "lipschitz"):
        return {**base, "verdict": INCONCLUSIVE,
                "reason": f"tightening: {t['method']} (no tube is derived, so there is nothing to certify)"}
    x, u, Z = t.get("x"), t.get("u"), sets.get("Z")
    if x is None or u is None or Z is None:
        return {**base, "verdict": INCONCLUSIVE, "reason": t.get("reason") or "no tube"}
    rel_x = np.asarray(x["margins"], float) / x_width
    rel_u = np.asarray(u["margins"], float) / np.repeat(u_prime, 2)
    rel = np.concatenate([rel_x, rel_u])
    margin = float(np.nextafter(rel.min(), -np.inf))
    proven = bool(x["proven"] and u["proven"] and Z["rpi_verification"]["condition_holds"] and t.get("proven", True))
    out = {**base, "rhs": margin, "margin": margin, "faces": x["face_names"] + u["face_names"],
           "relative_margins": rel.tolist()}
    if proven and t["feasible"]:
        return {**out, "verdict": CERTIFIED}
    refutation = t.get("refutation") if t["method"] == "rpi" else None
    if refutation is not None:
        out["refutation"] = copy.deepcopy(refutation)
        if refutation.get("refuted"):
            return {**out, "verdict": REFUTED, "reason": t.get("reason")}
    return {**out, "verdict": INCONCLUSIVE, "reason": t.get("not_proven_because") or t.get("reason")}


def _tube_refutation(Z, K, x_min, x_max, u_prime, state_names=None, input_names=None) -> dict:
    """Does even the minimal RPI set of the tube's error dynamics leave no room? Decided exactly (plain JSON data).

    ``Z`` is RPI for ``e+ = A_K e + w``, ``w in W`` (``A_K = A + B K`` exact,
    ``W`` a :class:`~certificates.tightening.MatchedBox` or a
    :class:`~certificates.tightening.Ball`); every RPI set of it contains the
    minimal one ``F_inf = sum_{i >= 0} A_K^i W`` when ``A_K`` is Schur stable
    (decided exactly, :func:`~certificates.exact.exact_schur_stable`), and
    ``F_inf`` contains every partial sum ``F_s``.  So no
    tube fits when ``X (-) F_s`` is empty, ``h_{F_s}(e_i) + h_{F_s}(-e_i) >
    x_max_i - x_min_i`` for a state, or ``U' (-) K F_s`` is,
    ``h_{F_s}(K_i^T) + h_{F_s}(-K_i^T) > 2 u'_i`` for an input.  ``W`` is
    symmetric, so ``F_s`` is and both sides are twice ``h_{F_s}(c)``: the
    test is ``h_{F_s}(c) > half-width``, decided by
    :func:`~certificates.exact.minimal_rpi_support_exceeds` (exact ``A_K``,
    the float ``K`` rows and radii at their binary values; for a ball the
    square roots bounded below).  The faces whose float partial sums (to
    convergence, an estimate) exceed the half-width or fall short of it by
    less than a relative 1e-9 are tried, largest relative excess first;
    ``_TUBE_REFUTE_WORK`` caps the work over the faces.

    Returns
    -------
    dict
        ``refuted``; ``face``, ``direction``, ``lower_bound`` (a proven lower
        bound of ``h_{F_s}(c) + h_{F_s}(-c)``, rounded down), ``width`` (the
        width it exceeds), ``terms`` (``s``) of the refuting face (or of the
        face tried first when not refuted, None when no float sum exceeds);
        ``method``; ``reason``; ``faces_tried``.
    """
    W = Z.W
    if not isinstance(W, (MatchedBox, Ball)):
        return {"refuted": False, "face": None, "direction": None, "lower_bound": None, "width": None, "terms": None,
                "method": None, "reason": f"no exact support for a disturbance set of type {type(W).__name__}",
                "faces_tried": []}
    A_exact = Z.A_K_exact
    d = A_exact.shape[0]
    if not exact_schur_stable(A_exact):
        return {"refuted": False, "face": None, "direction": None, "lower_bound": None, "width": None, "terms": None,
                "method": None, "faces_tried": [],
                "reason": "A_K is not Schur stable (decided exactly): the minimal RPI argument does not apply"}
    K = np.atleast_2d(np.asarray(K, float))
    lo, hi, up = (np.asarray(v, float).reshape(-1) for v in (x_min, x_max, u_prime))
    snames = list(state_names) if state_names is not None else [f"x[{i}]" for i in range(d)]
    inames = list(input_names) if input_names is not None else [f"u[{i}]" for i in range(len(up))]
    rows = np.vstack([np.eye(d), K])
    widths = [Fraction(float(h)) - Fraction(float(lw)) for lw, h in zip(lo, hi)] + [2 * Fraction(float(u)) for u in up]
    faces = [f"{n}: X (-) F_s empty" for n in snames] + [f"{n}: U' (-) K F_s empty" for n in inames]
    directions = [f"e_{i}" for i in range(d)] + [f"K_{i}^T" for i in range(len(up))]
    # Float partial sums to convergence (an estimate, to choose and order the faces).
    A_f = A_exact.to_float()
    total, r, n_terms = np.zeros(len(rows)), rows.copy(), 0
    for n_terms in range(1, 20001):
        term = np.asarray(W.support(r), float).reshape(-1)
        total += term
        r = r @ A_f
        if (n_terms > d and np.all(term <= 1e-17 * np.maximum(total, 1e-300))) or not np.all(np.isfinite(r)):
            break
    half = np.array([float(w / 2) for w in widths])
    excess = (total - half) / np.maximum(np.abs(half), 1e-300)
    order = [int(k) for k in np.argsort(-excess, kind="stable") if excess[k] > -1e-9]  # the floats only choose
    roots = "; square roots bounded below" if isinstance(W, Ball) else ""
    method = ("exact partial sums sum_{i<s} h_W((A_K^i)^T c) with the exact A_K = A + B K and W "
              f"({type(W).__name__}, radii at their binary values{roots}), doubled (W symmetric) and compared "
              "exactly with the width: every RPI set contains F_s")
    out = {"refuted": False, "face": None, "direction": None, "lower_bound": None, "width": None, "terms": None,
           "method": method, "reason": "no float partial sum of the minimal RPI set comes within 1e-9 of a half-width",
           "faces_tried": []}
    budget = _TUBE_REFUTE_WORK
    B, radius = (W.B, W.radius) if isinstance(W, MatchedBox) else (None, W.radius)
    for k in order:
        res = minimal_rpi_support_exceeds(A_exact, rows[k], widths[k] / 2, radius=radius, B=B,
                                          max_terms=_TUBE_REFUTE_TERMS_FACTOR * n_terms, max_work=budget)
        budget -= res.work
        entry = {"face": faces[k], "direction": directions[k], "refuted": res.exceeds,
                 "lower_bound": float_down(2 * res.lower), "width": float(widths[k]), "terms": res.terms,
                 "float_estimate": float(2 * total[k]), "stopped": res.stopped}
        out["faces_tried"].append(entry)
        if res.exceeds or budget <= 0:
            break
    if out["faces_tried"]:
        pick = out["faces_tried"][-1] if out["faces_tried"][-1]["refuted"] else out["faces_tried"][0]
        out.update({key: pick[key] for key in ("refuted", "face", "direction", "lower_bound", "width", "terms")})
        out["reason"] = (f"along {pick['direction']} the exact partial sum of {pick['terms']} terms gives "
                         f"h(c) + h(-c) >= {pick['lower_bound']:.10g} > {pick['width']:.10g}: no RPI set of the "
                         "error dynamics fits, so no tube does" if pick["refuted"] else
                         f"not refuted: along {pick['direction']} the float partial sums come to "
                         f"{pick['float_estimate']:.10g} against the width {pick['width']:.10g}, but the exact sum "
                         f"of {pick['terms']} terms gives only {pick['lower_bound']:.10g} (stopped at "
                         f"{pick['stopped']})")
    return out


def _theorem1_strengthened(consts: dict[str, Constant], breached: set[str], paper_parts: dict) -> dict:
    """Theorem 1 with Young's inequality at its best ``eps`` (docs/THEOREM1_STRENGTHENED.md).

    The paper squares ``V_m(x+) <= gamma V_m(x) + c3_hat |g u~|`` with
    ``(a + b)^2 <= 2 a^2 + 2 b^2``; ``(a + b)^2 <= (1 + eps) a^2 + (1 + 1/eps) b^2``
    with ``eps = 1/gamma - 1`` turns ``gamma^2 < 1/2`` into ``gamma < 1`` and the
    bound on ``beta`` into ``c1 m sqrt(1 - theta) (1 - gamma) / (sigma c3_hat delta_g_hat)``,
    equal to the paper's at ``gamma = 1/2`` and never smaller. The other parts
    (Proposition 1's condition, Assumptions 1-3) are the paper's.
    """
    gamma_c = Condition("gamma_below_1", "gamma < 1", lhs=lambda v: v["gamma"], rhs=lambda v: 1, uses=("gamma",))

    def beta_rhs(v):
        one_minus = 1 - v["gamma"]
        if one_minus.hi <= 0:
            return -math.inf  # gamma >= 1: no beta > 0 satisfies it
        one_minus = Bracket(max(one_minus.lo, 0), one_minus.hi)
        return v["c1"] * v["m"] * (1 - v["theta"]).sqrt() * one_minus / (v["sigma"] * v["c3_hat"] * v["delta_g_hat"])

    beta_c = Condition(
        "beta", "beta < c1 m sqrt(1 - theta) (1 - gamma) / (sigma c3_hat delta_g_hat)",
        lhs=lambda v: v["beta"], rhs=beta_rhs,
        uses=("beta", "c1", "m", "sigma", "c3_hat", "delta_g_hat", "gamma", "theta"),
    )
    parts = {
        "proposition1_condition": paper_parts["proposition1_condition"],
        "gamma_below_1": judge_condition(gamma_c, consts, breached),
        "beta": judge_condition(beta_c, consts, breached),
        **{k: paper_parts[k] for k in ("assumption1", "assumption2", "assumption3")},
    }
    out = combine("theorem1_strengthened",
                  "w'_max < c1 c/(c2 c3), gamma < 1, beta < c1 m sqrt(1-theta)(1-gamma)/(sigma c3_hat delta_g_hat), "
                  "with assumptions 1-3 (Young's inequality with eps = 1/gamma - 1)", parts)
    out["derivation"] = "docs/THEOREM1_STRENGTHENED.md"
    return out


def build_certificate(inp: CertificateInputs, beta_empirical: dict | None = None,
                      empirical_updates: dict | None = None) -> tuple[dict, dict]:
    """``(certificate, timings)``: :func:`prove`, then :func:`judge` with the given evidence."""
    proof = prove(inp)
    return judge(proof, beta_empirical, empirical_updates), proof.timings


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


def _assumption2(consts: dict[str, Constant], hb: UncertaintyBound, W_bar: np.ndarray, ua_max_i: np.ndarray,
                 breached=frozenset()) -> dict:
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
        "reach": {"sup_h_sound": [float(v) for v in hb.sound], "W_bar_i_sigma": [float(v) for v in ua_max_i],
                  "adaptive_input_can_cancel_h": bool(np.all(hb.sound <= ua_max_i))},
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
    if ing.tightening == "rpi" and isinstance(ing.Z, RPISet) and not ing.tightening_feasible:
        out["tightening"]["refutation"] = _tube_refutation(ing.Z, ing.terminal.K, inp.x_min, inp.x_max, ing.u_prime,
                                                           inp.state_names, inp.input_names)
    if ing.Z is not None:
        Z = ing.Z
        ver = _Verified(Z.verification()) if hasattr(Z, "verification") else verify_rpi(Z, Z.A_K_exact, ing.W)
        poly = Z.outer_polytope()
        out["Z"] = {**_polytope_dict(poly), **Z.to_dict(), "rpi_verification": ver.to_dict()}
        if Z.dim == 2 and all(np.isfinite(v) for v in out["Z"].get("half_widths", [0.0])):
            out["Z"]["vertices"] = _lst(Z.vertices_2d())  # (a tube of infinite size has none: nothing to draw)
    if inp.prior.d == 2:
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
