"""Safety from ``t = 0``: the transient of every run, the condition it makes, and the one sentence of guarantee.

The direct route (``conditions.direct_invariance``) proves that a state inside
its set ``S`` at some ``t >= N_g`` stays in ``S`` (inside ``X``) for every
admissible disturbance. What happens before that entry is proven per run by
:func:`certificates.transient.prove_transient`: along the governor's plan
from the run's start, the reachable set ``xbar_t (+) F_t`` stays in ``X``, no
constraint of the MPC's QP is active on it, and it lies inside ``S`` at a
step ``T >= N_g``. A run is covered from ``t = 0`` when its transient is
proven and the route is certified; ``conditions.transient`` is certified
when every run of the certified controller is.

Runs that share a start share a reference and hence a proof: it is made once.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from certificates.conditions import CERTIFIED, INCONCLUSIVE, REFUTED
from certificates.transient import METHOD, PREMISES, TransientLaw, TransientProof, prove_transient

from .build import Plan

__all__ = ["CONDITION", "RunTransient", "Transients", "governor_uses", "guarantee", "leaving_X", "run_transients"]

CONDITION = ("for every run of the certified controller, from t = 0: x_t in X and no constraint of the MPC's QP "
             "active on the reachable set xbar_t (+) F_t of the error dynamics for t < T, and xbar_T (+) F_T inside "
             "the direct route's S at some T >= N_g (from there the direct route keeps x_t in S, inside X)")

#: The route the transient hands over to.
ROUTE = "direct_invariance"


@dataclass
class RunTransient:
    """One run: its start, the sets its governor used, and its transient (or why there is none)."""

    run: int
    x0: np.ndarray
    governor_uses: str
    proof: TransientProof | None
    reason: str | None = None

    @property
    def proven(self) -> bool:
        return self.proof is not None and self.proof.proven and self.reason is None

    def failure_text(self) -> str:
        """Where the proof of this run fails, in one clause (run, step, constraint or face, by how much)."""
        if self.reason is not None:
            return f"run {self.run}: {self.reason}"
        f = (self.proof.failure if self.proof is not None else None) or {}
        if not f:
            return f"run {self.run}: {self.proof.reason if self.proof else 'not proven'}"
        what = {"state": "the reachable set can leave X", "input": "a constraint of the MPC's QP can be active",
                "entry": "no proven entry into S"}[f["kind"]]
        return (f"run {self.run}, step {f['step']}: {what}: {f['row']} exceeded by {f['excess']:.3g} "
                f"(bound {f['bound']:.6g})")

    def to_dict(self) -> dict:
        out = {"run": self.run, "x0": [float(v) for v in self.x0], "governor_uses": self.governor_uses,
               "proven": self.proven, "reason": self.reason}
        if self.proof is not None:
            out.update(self.proof.to_dict())
        if not self.proven:
            out["failure_text"] = self.failure_text()
        return out


@dataclass
class Transients:
    """The transients of the certified controller's runs (``certificate.json``'s ``transient``)."""

    controller: str
    runs: list[RunTransient]
    #: Why no run can be proven at all (no certified route, a nonlinear prior, ...), or None.
    reason: str | None = None
    #: The runs of the simulation (None: the design's start only, no simulation).
    simulated: bool = True
    proofs: int = 0
    #: The shared law of the proofs (None without one).
    law: TransientLaw | None = field(default=None, repr=False)
    _by_run: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self._by_run = {r.run: r for r in self.runs}

    def proven(self, run: int) -> bool:
        r = self._by_run.get(run)
        return self.reason is None and r is not None and r.proven

    def get(self, run: int) -> RunTransient | None:
        return self._by_run.get(run)

    @property
    def unproven(self) -> list[RunTransient]:
        return [r for r in self.runs if not r.proven]

    def condition(self, route_verdict: str, observed_outside: list[dict]) -> dict:
        """``conditions.transient``: certified when every run is proven and the route after it is certified.

        ``observed_outside`` (:func:`leaving_X`) are the runs whose simulated state left X: a counterexample
        to "x_t in X for all t" in the tool's own closed loop, which refutes the condition.
        """
        base = {"condition": CONDITION, "lhs": 0.0, "rhs": None, "margin": None, "route": ROUTE,
                "premises": list(PREMISES), "method": METHOD, "argument": "docs/DIRECT_ROUTE.md (The transient)",
                "runs": len(self.runs), "proven_runs": sum(r.proven for r in self.runs) if self.reason is None else 0}
        slacks = [r.proof.min_slack for r in self.runs if r.proven]
        if slacks and self.reason is None:
            base["margin"] = min(min(v for v in s.values() if v is not None) for s in slacks)
            base["rhs"] = base["margin"]
        if observed_outside:
            o = observed_outside[0]
            more = f"; {len(observed_outside) - 1} more runs leave X" if len(observed_outside) > 1 else ""
            proof = self.get(o["run"])
            why = (f"; its transient is not proven ({proof.failure_text()})" if proof is not None and not proof.proven
                   and self.reason is None else "")
            return {**base, "verdict": REFUTED, "observed_outside_X": observed_outside,
                    "unproven_runs": [r.run for r in self.unproven],
                    "reason": f"the simulated state leaves X: run {o['run']}, step {o['step']}, {o['face']} by "
                              f"{o['amount']:.3g}{more}{why}"}
        if self.reason is not None:
            return {**base, "verdict": INCONCLUSIVE, "reason": self.reason}
        if route_verdict != CERTIFIED:
            return {**base, "verdict": INCONCLUSIVE,
                    "reason": f"the direct invariance route the transient hands over to is {route_verdict}"}
        bad = self.unproven
        if bad:
            first = bad[0]
            return {**base, "verdict": INCONCLUSIVE, "first_unproven": first.to_dict(),
                    "unproven_runs": [r.run for r in bad],
                    "reason": f"{len(bad)} of {len(self.runs)} runs not proven; first: {first.failure_text()}"}
        return {**base, "verdict": CERTIFIED, "reason": None}

    def tube(self) -> dict | None:
        """The proven reachable boxes ``xbar_t +- h_{F_t}(e_i)`` of the first run with a proof (for the figures),
        up to its entry step, or up to where its proof fails."""
        r = next((r for r in self.runs if r.proof is not None and len(r.proof.supports_X)), None)
        if r is None or self.reason is not None:
            return None
        p = r.proof
        n = len(p.supports_X)
        return {"run": r.run, "proven": r.proven, "steps": n - 1,
                "nominal": np.round(p.nominal[:n], 12).tolist(), "half_widths": np.round(p.supports_X, 12).tolist(),
                "meaning": "x_t in the box nominal[t] +- half_widths[t] for every admissible disturbance (proven "
                           "while the proof holds; half-widths rounded to 12 decimals for the figure)"}

    def to_dict(self) -> dict:
        entries = [r.proof.entry_step for r in self.runs if r.proven]
        return {
            "controller": self.controller, "route": ROUTE, "method": METHOD, "premises": list(PREMISES),
            "simulated": self.simulated, "reason": self.reason, "proofs_made": self.proofs,
            "runs": [r.to_dict() for r in self.runs],
            "proven_runs": [r.run for r in self.runs if r.proven and self.reason is None],
            "unproven_runs": [r.run for r in self.runs if not (r.proven and self.reason is None)],
            "governor_fallback_runs": [r.run for r in self.runs if r.governor_uses != "X_r, U_r"],
            "entry_steps": [min(entries), max(entries)] if entries else None,
            "tube": self.tube(),
        }


def _law(plan: Plan, data: dict) -> TransientLaw | str:
    """The shared part of the proofs for the certified controller (cached on the plan), or why there is none."""
    name = data["controller"]
    S = (data["sets"].get("direct") or {}).get("S")
    route = data["conditions"].get("direct_invariance", {})
    proven_S = route.get("verdict") == CERTIFIED and bool(S) and bool(S.get("proven"))
    F, g = (np.asarray(S["A"], float), np.asarray(S["b"], float)) if proven_S else (np.zeros((0, plan.dz.d)), np.zeros(0))
    key = (name, F.tobytes(), g.tobytes())
    cache = plan.__dict__.setdefault("_transient_laws", {})
    if key not in cache:  # the prior says first whether it can prove a transient at all (a nonlinear one cannot)
        dz, ing = plan.dz, plan.ingredients[name]
        cache[key] = dz.prior.transient_law(dz.Q, dz.R, dz.N, dz.u_max, ing, plan.h_bound.sound, dz.x_min, dz.x_max,
                                            F, g, dz.states, dz.inputs)
    if isinstance(cache[key], str) or proven_S:
        return cache[key]
    verdict = route.get("verdict") or "not in the certificate"
    return (f"it hands over to the direct invariance route's set S, and that route is {verdict}"
            + ("" if verdict in ("refuted", "inconclusive") else " (no proven S)"))


def _uses(sets) -> str:
    return "X_r, U_r" if sets.tightened else "X, U'"


def run_transients(plan: Plan, data: dict, runs: int | None, arrays: dict | None = None) -> Transients:
    """The transient of each of ``runs`` runs of the certified controller (``runs=None``: the design's start).

    ``arrays`` (the simulated trajectories) are checked against what was proven: a run whose simulated start
    or reference differs (bitwise) from the proof's is not covered by it.
    """
    name = data["controller"]
    indices = list(range(runs)) if runs else [0]
    law = _law(plan, data)
    reason = law if isinstance(law, str) else None
    cache = plan.__dict__.setdefault("_transient_proofs", {})
    out, made = [], 0
    arr = (arrays or {}).get(name)
    # Runs that share a start share a reference (the objects the plan hands out): their proof's key, the
    # reference it was made for and the runs' check against the simulation are computed once per pair.
    keys: dict[tuple[int, int], tuple] = {}
    expected: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    same = _same_as_proven(arr, name, plan, indices) if (arr is not None and reason is None) else {}
    for run in indices:
        x0, ref, sets = plan.initial_state(run), plan.reference(name, run), plan.sets(name, run)
        proof, why = None, None
        if reason is None:
            pair = (id(x0), id(ref))
            if pair not in keys:
                keys[pair] = (name, id(law), np.asarray(x0, float).tobytes(), ref.x.tobytes(), ref.u.tobytes())
            key = keys[pair]
            if key not in cache:
                cache[key] = prove_transient(law, ref, x0)
                made += 1
            proof = cache[key]
            if arr is not None:
                why = same[run] if run in same else _mismatch(arr, run, x0, ref, expected)
        out.append(RunTransient(run=run, x0=np.asarray(x0, float), governor_uses=_uses(sets), proof=proof, reason=why))
    return Transients(controller=name, runs=out, reason=reason, simulated=runs is not None, proofs=made,
                      law=None if reason is not None else law)


def leaving_X(arr: dict | None, x_min: np.ndarray, x_max: np.ndarray, names: list[str], tol: float) -> list[dict]:
    """The runs whose simulated state leaves X by more than ``tol``: ``{"run", "step", "face", "amount"}`` of the
    first such step of each (an exact comparison of the recorded states; ``tol`` keeps float artefacts of the
    simulation out)."""
    if arr is None:
        return []
    out = []
    X = arr["x"]
    with np.errstate(invalid="ignore"):
        # Over all runs at once: the largest excess of each state (NaN only where every entry is NaN).
        worst = np.fmax.reduce(np.fmax(X - x_max, x_min - X), axis=2) if X.size else np.zeros(X.shape[:2])
        leaving = np.flatnonzero(np.any(worst > tol, axis=1))
    for run in leaving:
        x = X[run]
        with np.errstate(invalid="ignore"):
            over, under = x - x_max, x_min - x
        excess = np.fmax(over, under)
        bad = np.nonzero(np.nanmax(excess, axis=1) > tol)[0]
        if bad.size:
            t = int(bad[0])
            i = int(np.nanargmax(excess[t]))
            face = f"{names[i]} > {x_max[i]:.6g}" if over[t, i] >= under[t, i] else f"{names[i]} < {x_min[i]:.6g}"
            out.append({"run": int(run), "step": t, "face": face, "amount": float(excess[t, i]),
                        "state": [float(v) for v in x[t]]})
    return out


def _mismatch(arr: dict, run: int, x0: np.ndarray, ref, expected: dict | None = None) -> str | None:
    """Why the simulated run is not the one proven (its start or its reference differ), or None.

    ``expected`` caches the reference's first ``T`` states and inputs by the reference object (exact copies).
    """
    if run >= arr["x"].shape[0]:
        return "not simulated"
    T = arr["u"].shape[1]
    if not np.array_equal(arr["x"][run, 0], x0):
        return "the simulated start differs from the start the proof was made for"
    cache = {} if expected is None else expected
    if id(ref) not in cache:
        cache[id(ref)] = (ref, ref.states(0, T), ref.inputs(0, T))
    _, xr, ur = cache[id(ref)]
    if not (np.array_equal(arr["x_ref"][run], xr) and np.array_equal(arr["u_ref"][run], ur)):
        return "the simulated run tracked another reference than the one the proof was made for"
    return None


def _same_as_proven(arr: dict, name: str, plan: Plan, indices: list[int]) -> dict[int, None]:
    """The runs that start at the design's ``x0`` and track its reference exactly, found for all runs at once
    (the same exact comparisons as :func:`_mismatch`): ``{run: None}``; the other runs are left to it."""
    x0, ref = plan.dz.x0, plan.references.get(name)
    if ref is None:
        return {}
    R, T = arr["x"].shape[0], arr["u"].shape[1]
    runs = np.array([r for r in indices if r < R and plan.initial_state(r) is x0 and plan.reference(name, r) is ref],
                    dtype=np.int64)
    if runs.size == 0:
        return {}
    xr, ur = ref.states(0, T), ref.inputs(0, T)
    ok = (np.all(arr["x"][runs, 0] == np.asarray(x0, float), axis=1)
          & np.all(arr["x_ref"][runs] == xr, axis=(1, 2)) & np.all(arr["u_ref"][runs] == ur, axis=(1, 2)))
    return {int(r): None for r in runs[ok]}


def governor_uses(plan: Plan, data: dict, transients: Transients) -> tuple[str, list[str]]:
    """``sets.governor_uses`` (what the certified controller's governor used, over all runs) and the same per run."""
    ing = plan.ingredients[data["controller"]]
    per_run = [r.governor_uses for r in transients.runs]
    if not ing.tightening_feasible:
        return ("X, U' (mpc.tightening: none)" if ing.tightening == "none" else "X, U' (the tube does not fit)"), per_run
    fell = [r.run for r in transients.runs if r.governor_uses != "X_r, U_r"]
    if not fell:
        return "X_r, U_r", per_run
    why = "X_r, U_r infeasible from the start"
    if len(fell) == len(per_run):
        return f"X, U' ({why}{' of every run' if len(per_run) > 1 else ''}; the tube fits)", per_run
    shown = ", ".join(map(str, fell[:10])) + (", ..." if len(fell) > 10 else "")
    return f"X, U' in runs {shown} ({why}s of those runs); X_r, U_r in the other runs", per_run


# --------------------------------------------------------------------------- the sentence


def _vec(v) -> str:
    return "[" + ", ".join(f"{float(x):.4g}" for x in v) + "]"


def guarantee(data: dict, transients: Transients | None) -> dict:
    """``certificate.json``'s ``guarantee``: the one sentence of what is proven about safety, and its parts as data.

    It says from which initial states, for which disturbances, which properties hold at which times, and by
    which route; or, when safety is not proven for every run, what is missing.
    """
    hb = data["bounds"]["h_bound"]
    h_sup = hb.get("sound")
    ua = data.get("controllers", {}).get(data["controller"], {}).get("ua_max") or []
    how = "stated in the config, assumed" if hb.get("assumed") else "proven over X, noise included"
    disturbances = {"h_sup": h_sup, "h_bound": "assumed" if hb.get("assumed") else "proven", "ua_max": ua,
                    "text": f"every disturbance with |h_i(x)| <= {_vec(h_sup)} on X ({how}) and every adaptive "
                            f"input the projection allows (|u^a_i| <= {_vec(ua)})"}
    req = data.get("require") or {}
    defects = [u for u in req.get("unmet", []) if u.split(":")[0] in ("no defect", "no tripwire breach",
                                                                        "no diverged run")]
    tr = data["conditions"].get("transient", {})
    parts = {"holds": False, "disturbances": disturbances, "route": None, "properties": [], "times": None,
             "initial_states": None, "premises": list(PREMISES)}
    if transients is not None and transients.runs:
        starts = np.unique(np.array([r.x0 for r in transients.runs]), axis=0)
        runs = len(transients.runs)
        where = (f"the {runs} simulated start{'s' if runs > 1 else ''}" if transients.simulated
                 else "the design's start x0")
        if len(starts) == 1:
            where += f" ({'all at ' if runs > 1 else ''}x0 = {_vec(starts[0])})"
        else:
            where += f" ({len(starts)} distinct states, listed in transient.runs)"
        parts["initial_states"] = {"runs": runs, "distinct": int(len(starts)), "text": where,
                                   "simulated": transients.simulated}
    if tr.get("verdict") == CERTIFIED and not defects:
        entries = [r.proof.entry_step for r in transients.runs]
        T = f"T = {entries[0]}" + (" for every run" if len(transients.runs) > 1 else "") if len(set(entries)) == 1 \
            else f"T between {min(entries)} and {max(entries)}"
        parts.update(
            holds=True, route="the transient proof, then the direct invariance route",
            properties=["x_t in X for all t >= 0", "u_t in U for all t >= 0",
                        "x_t in S for all t >= T, converging to the ultimate bound Z"],
            times={"transient": "0 <= t < T", "entry_steps": [min(entries), max(entries)], "after": "t >= T"})
        text = (f"From {parts['initial_states']['text']}, for {disturbances['text']}, the state stays in X and the "
                f"input in U at every t >= 0: proven for 0 <= t < T by the transient proof along the governor's plan "
                f"({T}) and for t >= T by the direct invariance route (x_t in S, converging to Z).")
    elif tr.get("verdict") == CERTIFIED:
        text = ("No guarantee: the proofs hold, but the simulation found a defect, which voids them "
                f"({'; '.join(defects)}).")
    elif tr:
        text = f"No guarantee that the state stays in X for all t >= 0: {tr.get('reason')}."
    else:
        text = "No guarantee that the state stays in X for all t >= 0: the transient was not judged."
    parts["text"] = text
    return parts
