"""Every claim of the analysis, checked along every simulated trajectory.

A claim is an inequality the analysis promises at certain steps. It carries
its **premises**, of two kinds:

- *certificate premises*: verdicts and sound constants it rests on
  (``proposition1`` certified, ``c3`` not breached by the tripwire, ...), the
  same for every step; and
- *step premises*: facts of the trajectory at that step (``t >= N_g``,
  ``x_t in X``, ``V_m(x_s) <= c`` at some ``N_g <= s <= t``, the controller
  is the certified one), checked from the simulated data.

A step is checked *as certified* only where every premise holds: all the
certificate premises, and the step premises at that step. A violation at a
certified step is a **defect** (a bug or a broken assumption) and makes
``certify`` exit 1. Every other step where the claim applies is checked
too, as an uncertified claim: its violations say how far the theory is from
the run.

Each claim records ``checked`` (steps where it applies), ``certified_steps``
(of those, the steps checked as certified), ``violated``,
``certified_violated``, ``min_slack`` (smallest ``rhs - lhs``; negative
when violated) and where the worst case happened.

It also records, per controller, which **runs** violate it (at any step)
and which runs have a step it is checked at but not as certified. The runs
are independent, so where the claim is not proven for every step
(:attr:`Claim.needs_statistics`) the count of violating runs gives an exact
Clopper-Pearson bound on the probability that a run drawn the same way
violates it (:mod:`deepmpc_verify.statistics`): a statement about the
sampled initial states and noise, not a proof.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .build import Plan, make_mpc
from .statistics import run_bound

CERTIFIED = "certified"

#: Relative tolerance of a claim's inequality (solver and float rounding along the loop).
CLAIM_RTOL = 1e-7


@dataclass
class Claim:
    name: str
    statement: str
    #: Certificate premises: ``(text, holds)``.
    premises: list[tuple[str, bool]]
    #: Step premises, described (checked per step from the trajectory).
    step_premises: list[str] = field(default_factory=list)
    checked: int = 0
    certified_steps: int = 0
    violated: int = 0
    certified_violated: int = 0
    min_slack: float | None = None
    worst: dict | None = None
    per_controller: dict = field(default_factory=dict)
    #: Per controller: how many runs were simulated (:meth:`note_runs`; at least the runs seen by :meth:`add`).
    runs: dict[str, int] = field(default_factory=dict)
    #: Per controller: the runs :meth:`add` saw, those with a violated step, those with a step not checked as certified.
    seen_runs: dict[str, set[int]] = field(default_factory=dict)
    violating_runs: dict[str, set[int]] = field(default_factory=dict)
    uncertified_runs: dict[str, set[int]] = field(default_factory=dict)

    @property
    def certified(self) -> bool:
        """Every certificate premise holds (the step premises are checked per step)."""
        return all(ok for _, ok in self.premises)

    @property
    def basis(self) -> str:
        return "; ".join(text for text, _ in self.premises) or "none"

    def add(self, controller: str, run: int, steps, slack, tol, certified_at=True) -> None:
        """Record the slacks of one run: ``certified_at`` (bool or per-step mask) says where the step premises hold."""
        slack = np.asarray(slack, float).reshape(1, -1)
        self.add_runs(controller, np.asarray(steps).reshape(-1), slack, np.asarray(tol, float).reshape(1, -1)
                      if np.ndim(tol) else tol, np.asarray(certified_at, bool).reshape(1, -1)
                      if np.ndim(certified_at) else certified_at, runs=[run])

    def add_runs(self, controller: str, steps, slack, tol, certified_at=True, applies=None, runs=None) -> None:
        """Record the slacks of several runs at once, exactly as :meth:`add` of each run in turn would.

        Parameters
        ----------
        steps : (S,) the step of each column (what :attr:`worst` names).
        slack : (R, S) one row per run.
        tol, certified_at : broadcast to ``slack``'s shape (per run, per step or both).
        applies : (R, S) bool, optional: where the claim applies at all (the other entries are not steps
            of the run's check, as if :meth:`add` had been given only the columns where it holds).
        runs : (R,) the run of each row (default ``0 .. R-1``), in increasing order as :meth:`add` would see
            them (the first of equal worst cases is kept).
        """
        slack = np.asarray(slack, float)
        if slack.ndim != 2:
            raise ValueError(f"slack must be (runs, steps), got shape {slack.shape}")
        R = slack.shape[0]
        runs = np.arange(R) if runs is None else np.asarray(runs).reshape(-1)
        steps = np.asarray(steps).reshape(-1)
        self.seen_runs.setdefault(controller, set()).update(int(r) for r in runs)
        if slack.size == 0:
            return
        keep = np.isfinite(slack)  # steps after a divergence are not checked
        if applies is not None:
            keep &= np.asarray(applies, bool)
        counts = keep.sum(axis=1)
        has = counts > 0
        if not has.any():
            return
        tol = np.broadcast_to(np.asarray(tol, float), slack.shape)
        cert = np.broadcast_to(np.asarray(certified_at, bool), slack.shape) & self.certified
        with np.errstate(invalid="ignore"):
            bad = (slack < -tol) & keep
        cert_kept = cert & keep
        bad_cert = bad & cert_kept
        violating = bad.any(axis=1)
        uncertified = (keep & ~cert).any(axis=1)
        for r in runs[has & violating]:
            self.violating_runs.setdefault(controller, set()).add(int(r))
        for r in runs[has & uncertified]:
            self.uncertified_runs.setdefault(controller, set()).add(int(r))
        n_checked, n_cert = int(counts.sum()), int(cert_kept.sum())
        n_bad, n_bad_cert = int(bad.sum()), int(bad_cert.sum())
        self.checked += n_checked
        self.certified_steps += n_cert
        self.violated += n_bad
        self.certified_violated += n_bad_cert
        # The worst case: the first run (in order) with the smallest slack, and its first step with it.
        masked = np.where(keep, slack, np.inf)
        k_run = masked.argmin(axis=1)
        lows = masked[np.arange(R), k_run]
        rows = np.flatnonzero(has)
        j = int(rows[np.argmin(lows[rows])])
        k = int(k_run[j])
        low = float(slack[j, k])
        pc = self.per_controller.setdefault(
            controller, {"checked": 0, "certified_steps": 0, "violated": 0, "certified_violated": 0, "min_slack": None})
        pc["checked"] += n_checked
        pc["certified_steps"] += n_cert
        pc["violated"] += n_bad
        pc["certified_violated"] += n_bad_cert
        if pc["min_slack"] is None or low < pc["min_slack"]:
            pc["min_slack"] = low
        if self.min_slack is None or low < self.min_slack:
            self.min_slack = low
            self.worst = {"controller": controller, "run": int(runs[j]), "t": int(steps[k]),
                          "certified_step": bool(cert[j, k])}

    def note_runs(self, controller: str, runs: int) -> None:
        """How many runs of ``controller`` were simulated (runs where the claim never applies count too)."""
        self.runs[controller] = int(runs)

    def run_count(self, controller: str) -> int:
        """The runs of ``controller``: those simulated (:meth:`note_runs`), at least those :meth:`add` saw."""
        return max(self.runs.get(controller, 0), len(self.seen_runs.get(controller, ())))

    def violating_run_count(self, controller: str) -> int:
        """How many runs of ``controller`` violate the claim at some checked step."""
        return len(self.violating_runs.get(controller, ()))

    @property
    def needs_statistics(self) -> bool:
        """Not proven for every step it is checked at: a premise fails, or some step is not checked as certified.

        Where every checked step is certified, a violation is a defect, not
        an event with a probability; elsewhere the claim is only observed,
        and the runs bound how often it fails.
        """
        return not self.certified or self.certified_steps < self.checked

    def statistical(self, controller: str, confidence: float) -> dict:
        """The Clopper-Pearson bound over the runs of ``controller`` (:func:`~deepmpc_verify.statistics.run_bound`).

        A claim never checked on a run of ``controller`` gets no bound
        (``violating_runs`` and ``violation_probability_upper`` None, the
        statement says why).
        """
        runs = self.run_count(controller)
        applied = controller in self.per_controller
        out = run_bound(self.violating_run_count(controller) if applied else None, runs, confidence, controller)
        out["runs_not_all_certified"] = len(self.uncertified_runs.get(controller, ())) if applied else None
        return out

    @property
    def defect(self) -> bool:
        return self.certified_violated > 0

    def to_dict(self, confidence: float | None = None, controller: str | None = None) -> dict:
        """The claim as ``certificate.json`` holds it.

        With ``confidence`` and ``controller`` (the certified one), a claim
        that :attr:`needs_statistics` gets ``statistical`` (over the runs of
        ``controller``) and each controller's entry of ``per_controller`` its own.
        """
        per = {name: {**pc, "runs": self.run_count(name), "violating_runs": self.violating_run_count(name)}
               for name, pc in self.per_controller.items()}
        out = self._fields(per)
        if confidence is not None and controller is not None and self.needs_statistics:
            out["statistical"] = self.statistical(controller, confidence)
            for name, pc in per.items():
                pc["statistical"] = self.statistical(name, confidence)
        return out

    def _fields(self, per_controller: dict) -> dict:
        return {
            "statement": self.statement, "basis": self.basis, "certified": self.certified,
            "premises": [{"premise": text, "holds": bool(ok)} for text, ok in self.premises],
            "step_premises": list(self.step_premises),
            "checked": self.checked, "certified_steps": self.certified_steps,
            "violated": self.violated, "certified_violated": self.certified_violated,
            "min_slack": self.min_slack, "worst": self.worst, "defect": self.defect,
            "tolerance": f"{CLAIM_RTOL:g} relative (max(1, |scale|))",
            "per_controller": per_controller,
        }


def disturbance_norms(dz, x: np.ndarray, ua: np.ndarray, h: np.ndarray) -> np.ndarray:
    """``|g(x_t) (u^a_t + h_t)|_2`` per step (``x`` may have one row more than ``ua``)."""
    return dz.prior.matched_norms(x, ua + h)


def _tol(scale) -> np.ndarray:
    return CLAIM_RTOL * np.maximum(1.0, np.abs(np.asarray(scale, float)))


def _usable(cert: dict, *names: str) -> tuple[str, bool]:
    """The premise "these sound constants exist and no tripwire breach touches them"."""
    consts = cert["constants"]
    bad = set(cert.get("tripwire", {}).get("not_certifiable", []))
    ok = all(consts.get(n, {}).get("sound") is not None and n not in bad for n in names)
    return f"sound {', '.join(names)} (not breached)", ok


def _verdict(cert: dict, name: str, label: str | None = None) -> tuple[str, bool]:
    return f"{label or name} certified", cert["conditions"].get(name, {}).get("verdict") == CERTIFIED


def _h_bound_premise(cert: dict) -> tuple[str, bool]:
    hb = cert["bounds"]["h_bound"]
    bad = "h_bound" in set(cert.get("tripwire", {}).get("not_certifiable", []))
    text = ("sup |h| over X as stated in the config (ASSUMED, not proven), not beaten by samples" if hb.get("assumed")
            else "sup |h| over X proven (interval arithmetic), not beaten by samples")
    return text, not bad


def check_claims(plan: Plan, cert: dict, arrays: dict[str, dict[str, np.ndarray]], transients=None,
                 entries: dict | None = None) -> dict[str, Claim]:
    """All claims over all runs of all controllers in ``arrays`` (stacked trajectories).

    ``transients`` (:class:`deepmpc_verify.safety.Transients`) are the proven transients of the certified
    controller's runs: ``x_in_X`` is then certified at every step of a proven run, and the transient's own
    claims are checked along it. ``entries`` are the runs' entries into ``S`` (:func:`direct_entries`; computed
    here when not given).
    """
    dz = plan.dz
    certified_name = cert["controller"]
    consts = cert["constants"]
    c_lvl = consts["c"]["sound"]
    gamma, c3 = consts["gamma"]["sound"], consts["c3"]["sound"]
    c1, c2, cbar = consts["c1"]["sound"], consts["c2"]["sound"], consts["c_bar"]["sound"]
    a1 = _verdict(cert, "assumption1", "Assumption 1 (terminal ingredients)")
    p1 = _verdict(cert, "proposition1", "Proposition 1 (its condition w' < c1 c/(c2 c3))")
    construction = ("construction of the controller", True)
    in_X = "x_t in X (observed), where sup |h| and the bounds of g hold"
    reg = "t >= N_g (the reference has reached 0) and the controller is the certified one"
    p1_route = p1[1] and c_lvl is not None
    direct_route = cert["conditions"].get("direct_invariance", {}).get("verdict") == CERTIFIED
    if entries is None and direct_route:
        entries = direct_entries(plan, cert, arrays)
    entries = entries if direct_route else None
    claims = {
        "x_in_X": Claim("x_in_X", "x_t in X",
                        [("a route keeps x_t in X: Proposition 1 certified with X_c(0) inside X (E(c) inside X, "
                          "proven exactly), or the direct invariance route certified", p1_route or direct_route)],
                        ["the certified controller, and one of: the run's transient proven (every t >= 0, then the "
                         "direct route); x_s in S at some N_g <= s <= t, decided conservatively (the direct route); "
                         "V_m(x_s) <= c at some N_g <= s <= t (Proposition 1: then x_t stays in X_c(0), inside X)"]),
        "u_in_U": Claim("u_in_U", "u_t in U", [("construction of the controller (first-input constraint)", True)]),
        "ua_bound": Claim("ua_bound", "|u^a_t,i| <= W_bar_i sigma (<= u^a_max)",
                          [("construction of the controller (projection, bounded last activation)", True)]),
        "disturbance_bound": Claim("disturbance_bound", "|g(x_t)(u^a_t + h(x_t))| <= w'_max",
                                   [_h_bound_premise(cert), ("construction (projection, bounded features)", True)], [in_X]),
        "K_column_norms": Claim("K_column_norms", "|K_t^(i)| <= W_bar_i", [("construction of the controller (projection e:projection)", True)]),
        "reference_in_X_r": Claim("reference_in_X_r", "x^r_t in X_r (t >= 1), the governor's state set", [("construction of the governor (its constraints)", True)]),
        "reference_in_U_r": Claim("reference_in_U_r", "u^r_t in U_r, the governor's input set", [("construction of the governor (its constraints)", True)]),
        "first_input": Claim("first_input", "|u_{t|t} + u^a_t|_inf <= u_max (the first-input constraint of e:MPC)", [construction]),
        "later_inputs": Claim("later_inputs", "u_{t+i|t} in U' for i >= 1 (the later-input constraint of e:MPC)", [construction]),
        "lemma_value_i": Claim("lemma_value_i", "c_f(x_{t+N|t} - x^r_{t+N}) <= alpha whenever V_m(x_t) <= c (Lemma 2 (i))",
                               [("c <= alpha, proven exactly", c_lvl is not None)],
                               ["c <= alpha of this controller's own terminal set"]),
        "lemma_stability_i": Claim("lemma_stability_i", "V_hat(x_{t+1|t}) - V_m(x_t) <= -c_s(x_t, u*_t) on X_c(0), t >= N_g (Lemma 3 (i))",
                                   [a1], [reg]),
        "lemma_stability_iv": Claim("lemma_stability_iv", "V_m(x_{t+1}) <= gamma V_m(x_t) + c3 |g u_tilde_t| on X_c(0), t >= N_g (Lemma 3 (iv))",
                                    [a1, _usable(cert, "gamma", "c3")], [reg, in_X]),
        "proposition1_i": Claim("proposition1_i", "V_m(x_{t+1}) - V_m(x_t) <= (c1/c2)(c_bar - V_m(x_t)) on X_c(0), t >= N_g: decrease outside X_c_bar (Proposition 1 (i))",
                                [a1, _usable(cert, "c1", "c2", "c3", "c_bar"), _h_bound_premise(cert)], [reg, in_X]),
        "proposition1_ii": Claim("proposition1_ii", "V_m(x_t) <= c_bar implies V_m(x_{t+1}) <= c_bar, t >= N_g (Proposition 1 (ii))",
                                 [p1, _usable(cert, "c_bar")], [reg, in_X]),
    }
    for name, arr in arrays.items():
        _controller_claims(plan, name, arr, claims, name == certified_name, c_lvl, p1_route, direct_route,
                           entries, transients, (gamma, c3, c1, c2, cbar))
    _direct_claims(plan, cert, arrays, claims, entries)
    if transients is not None and direct_route:
        _transient_claims(plan, cert, arrays, claims, transients)
    return claims


#: Runs per chunk of the largest temporaries of :func:`_controller_claims`.
_CHUNK = 64


def _controller_claims(plan: Plan, name: str, arr: dict[str, np.ndarray], claims: dict[str, Claim], is_cert: bool,
                       c_lvl, p1_route: bool, direct_route: bool, entries: dict | None, transients,
                       constants: tuple) -> None:
    """The per-step claims of every run of one controller, all runs at once (one row per run).

    Elementwise operations and minima are taken over the stacked runs (the same floats as run by run); the
    sums (the disturbance norms, the terminal cost) are computed run by run, as they always were, so that
    every slack is bitwise the one of a run-by-run check.
    """
    dz = plan.dz
    ing = plan.ingredients[name]
    alpha = float(ing.terminal.alpha)
    Q_f = ing.terminal.Q_f
    R = arr["x"].shape[0]
    for claim in claims.values():
        claim.note_runs(name, R)
    if R == 0:
        return
    x, u, ua, um, h = arr["x"], arr["u"], arr["u_a"], arr["u_m"], arr["h"]
    V, seq, term = arr["V"], arr["mpc_inputs"], arr["terminal"]
    N, T = dz.N, u.shape[1]
    runs = np.arange(R)
    ts, tsx = np.arange(T), np.arange(T + 1)
    refs = [plan.reference(name, run) for run in runs]
    sets = [plan.sets(name, run) for run in runs]
    Ng = np.array([ref.horizon for ref in refs], dtype=np.int64)
    slack_x = np.minimum(x - dz.x_min, dz.x_max - x).min(axis=2)
    inside_X = slack_x >= 0  # an observed step premise: exact comparison, no tolerance
    # x_in_X: every step of a run whose transient is proven (then the direct route), or from an entry
    # into S (the direct route) or into X_c(0) (Proposition 1: invariance) at some s >= N_g.
    start = np.full(R, T + 1, dtype=np.int64)
    if is_cert and p1_route:
        hit = (ts[None, :] >= Ng[:, None]) & (V <= c_lvl)
        first = hit.argmax(axis=1)
        start = np.where(hit.any(axis=1), np.minimum(start, first), start)
    if is_cert and entries is not None:
        for run, te in enumerate(entries["first_entry"][:R]):
            if te is not None:
                start[run] = min(start[run], te)
    if is_cert and direct_route and transients is not None:
        for run in runs:
            if transients.proven(int(run)):
                start[run] = 0
    entered = tsx[None, :] >= start[:, None]
    claims["x_in_X"].add_runs(name, tsx, slack_x, _tol(dz.x_max.max()), entered)
    claims["u_in_U"].add_runs(name, ts, (dz.u_max - np.abs(u)).min(axis=2), _tol(dz.u_max.max()))
    claims["first_input"].add_runs(name, ts, (dz.u_max - np.abs(um + ua)).min(axis=2), _tol(dz.u_max.max()))
    if N > 1:
        later = np.empty((R, T))
        for a in range(0, R, _CHUNK):  # (runs, T, N - 1, m) temporaries a chunk of runs at a time
            later[a:a + _CHUNK] = (ing.u_prime - np.abs(seq[a:a + _CHUNK, :, 1:, :])).min(axis=(2, 3))
        claims["later_inputs"].add_runs(name, ts, later, _tol(ing.u_prime.max()))
    if name != "tube":
        claims["ua_bound"].add_runs(name, ts, (ing.bounds.ua_max_i - np.abs(ua)).min(axis=2), _tol(1.0))
        claims["K_column_norms"].add_runs(name, ts, (dz.W_bar - arr["K_norms"]).min(axis=2), _tol(dz.W_bar.max()))
    wnorm = np.stack([disturbance_norms(dz, x[run], ua[run], h[run]) for run in runs])
    claims["disturbance_bound"].add_runs(name, ts, ing.bounds.w_prime_max_refined - wnorm, _tol(1.0),
                                         inside_X[:, :T])
    # The reference claims depend on the run only through its reference and sets: one row per pair.
    rows_x, rows_u, rows_cf = {}, {}, {}
    ref_x = np.zeros((R, T))
    ref_u = np.zeros((R, T))
    for run, (ref, gov) in enumerate(zip(refs, sets)):
        key = (id(ref), id(gov))
        if key not in rows_x:
            ng = ref.horizon
            rx, ru = np.zeros(T), np.zeros(T)
            k = np.arange(1, min(ng, T))
            if k.size:
                xr = ref.x[k]
                rx[k] = np.minimum(xr - gov.lo, gov.hi - xr).min(axis=1)
            kr = np.arange(0, min(ng, T))
            if kr.size:
                ru[kr] = (gov.u_r - np.abs(ref.u[kr])).min(axis=1)
            rows_x[key], rows_u[key] = rx, ru
        ref_x[run], ref_u[run] = rows_x[key], rows_u[key]
    called_x, called_u = np.minimum(Ng, T) > 1, np.minimum(Ng, T) > 0
    if called_x.any():
        applies = (ts[None, :] >= 1) & (ts[None, :] < np.minimum(Ng, T)[:, None])
        claims["reference_in_X_r"].add_runs(name, ts, ref_x[called_x], 1e-6, applies=applies[called_x],
                                            runs=runs[called_x])
    if called_u.any():
        applies = ts[None, :] < np.minimum(Ng, T)[:, None]
        claims["reference_in_U_r"].add_runs(name, ts, ref_u[called_u], 1e-6, applies=applies[called_u],
                                            runs=runs[called_u])
    # Lemma 2 (i): at every step with V_m <= c (terminal cost about the reference).
    if c_lvl is not None:
        cf = np.empty((R, T))
        for run, ref in enumerate(refs):
            if id(ref) not in rows_cf:
                rows_cf[id(ref)] = ref.states(0, T + N + 1)[N:N + T]
            e_N = term[run] - rows_cf[id(ref)]
            cf[run] = np.einsum("ti,ij,tj->t", e_N, Q_f, e_N)
        claims["lemma_value_i"].add_runs(name, ts, alpha - cf, _tol(alpha), c_lvl <= alpha, applies=V <= c_lvl)
    if is_cert:
        # Each run's lemma slacks (its own MPC solves), recorded for all runs at once: a row per run where
        # add would have been called, the slack, tolerance and premise at its steps.
        gamma, c3, c1, c2, cbar = constants
        rows: dict[str, list] = {claim: [] for claim in LEMMA_CLAIMS}
        for run in runs:
            got = _lemma_rows(plan, name, int(run), arr, c_lvl, gamma, c3, c1, c2, cbar, int(Ng[run]),
                              inside_X[run], wnorm[run])
            for claim, row in got.items():
                rows[claim].append((int(run), *row))
        for claim, got in rows.items():
            if not got:
                continue
            n = len(got)
            slack, tol = np.zeros((n, T)), np.zeros((n, T))
            cert, applies = np.zeros((n, T), bool), np.zeros((n, T), bool)
            for i, (_, steps, sl, tl, ce) in enumerate(got):
                slack[i, steps], tol[i, steps], cert[i, steps], applies[i, steps] = sl, tl, ce, True
            claims[claim].add_runs(name, ts, slack, tol, cert, applies=applies, runs=[g[0] for g in got])


#: Relative tolerance of the direct route's linear-law claim (the QP solver's accuracy on an unconstrained solve).
LAW_TOL = 1e-6


def direct_entries(plan: Plan, cert: dict, arrays: dict[str, dict[str, np.ndarray]]) -> dict | None:
    """First entry ``t_e`` into the direct route's ``S`` of each run of the certified controller (None: never).

    ``t_e`` is the first ``t >= N_g`` with ``x_t`` surely in ``S``: every row's float product plus a bound
    of its rounding error below the row's bound (:func:`surely_inside`). None when the certificate has no
    ``S`` or the certified controller was not simulated.
    """
    direct, name = cert["sets"].get("direct"), cert["controller"]
    if not direct or not (direct.get("S") or {}).get("proven") or name not in arrays:
        return None
    F, g = np.asarray(direct["S"]["A"], float), np.asarray(direct["S"]["b"], float)
    x = arrays[name]["x"]
    first: list[int | None] = []
    for run in range(x.shape[0]):
        T = x.shape[1] - 1  # the last state has no input: entry at t < T
        Ng = plan.reference(name, run).horizon
        inside = surely_inside(F, g, x[run, :T]) & (np.arange(T) >= Ng)
        hit = np.nonzero(inside)[0]
        first.append(int(hit[0]) if hit.size else None)
    return {"controller": name, "first_entry": first, "runs": len(first),
            "entered_runs": sum(t is not None for t in first),
            "rule": "t_e = the first t >= N_g with x_t in S, decided conservatively (F x_t plus a bound of its "
                    "rounding error at most g)"}


def surely_inside(F: np.ndarray, g: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Which rows of ``X`` (n, d) lie in ``{x : F x <= g}`` for certain: ``fl(F x) + gamma_d |F| |x| <= g``
    with the bound rounded up (rows with NaN are not inside)."""
    from certificates.condensed import gamma, nonneg_matvec_up

    X = np.atleast_2d(np.asarray(X, float))
    with np.errstate(invalid="ignore", over="ignore"):
        y = X @ F.T
        err = nonneg_matvec_up(np.abs(F), np.abs(X).T).T * gamma(F.shape[1])
        ok = np.nextafter(y + np.nextafter(err, np.inf), np.inf) <= g
    return np.all(ok, axis=1) & np.all(np.isfinite(X), axis=1)


def _transient_claims(plan: Plan, cert: dict, arrays: dict, claims: dict[str, Claim], transients) -> None:
    """The transient's claims along each proven run, up to its entry step ``T`` (docs/DIRECT_ROUTE.md).

    ``transient_tube``: ``|x_t,i - xbar_t,i| <= h_{F_t}(e_i)``, the proven reachable set on each state;
    ``transient_law``: ``u^m_t = K_0 x_t + k_t`` within ``eps_t``: the MPC applied the affine law of the proof
    (no constraint of its QP active; a violation means the solver premise failed).
    """
    name = transients.controller
    if name not in arrays or transients.law is None:
        return
    premises = [("the run's transient proven (conditions.transient, per run)", True), _h_bound_premise(cert),
                ("construction (projection, bounded features)", True)]
    upto = "t <= T, the run's proven entry into S, for the certified controller"
    made = {
        "transient_tube": Claim("transient_tube", "|x_t,i - xbar_t,i| <= h_{F_t}(e_i): x_t in the proven reachable "
                                "set of the transient", premises, [upto]),
        "transient_law": Claim("transient_law", f"u^m_t = K_0 x_t + k_t within eps_t (+ {LAW_TOL:g} relative): the "
                               "MPC applied the affine law of the transient proof", premises, [upto]),
    }
    claims.update(made)
    K0 = transients.law.L[:transients.law.m]
    x_all, um_all = arrays[name]["x"], arrays[name]["u_m"]
    for claim in made.values():
        claim.note_runs(name, x_all.shape[0])
    # One row per proven run (in run order), computed run by run; recorded at once.
    R, S = x_all.shape[0], x_all.shape[1]
    tube, tube_tol, tube_runs, tube_len = [], [], [], []
    law, law_runs, law_len = [], [], []
    for r in transients.runs:
        if not r.proven or r.run >= R:
            continue
        p, x, um = r.proof, x_all[r.run], um_all[r.run]
        T = min(p.entry_step, x.shape[0] - 1)
        ts = np.arange(T + 1)
        dev = np.abs(x[ts] - p.nominal[ts])
        row = np.zeros(S)
        row[ts] = (p.supports_X[ts] - dev).min(axis=1)
        tube.append(row)
        tube_tol.append(_tol(np.abs(p.nominal).max()))
        tube_runs.append(r.run)
        tube_len.append(T + 1)
        tu = np.arange(min(p.entry_step, um.shape[0]))
        if tu.size:
            gap = np.abs(um[tu] - (x[tu] @ K0.T + p.offsets[tu])).max(axis=1)
            allowed = p.eps_steps[tu] + LAW_TOL * np.maximum(1.0, np.abs(um[tu]).max(axis=1))
            row = np.zeros(um.shape[0])
            row[tu] = allowed - gap
            law.append(row)
            law_runs.append(r.run)
            law_len.append(tu.size)
    if tube:
        applies = np.arange(S)[None, :] < np.array(tube_len)[:, None]
        made["transient_tube"].add_runs(name, np.arange(S), np.array(tube), np.array(tube_tol)[:, None],
                                        applies=applies, runs=tube_runs)
    if law:
        cols = um_all.shape[1]
        applies = np.arange(cols)[None, :] < np.array(law_len)[:, None]
        made["transient_law"].add_runs(name, np.arange(cols), np.array(law), 0.0, applies=applies, runs=law_runs)


def _direct_claims(plan: Plan, cert: dict, arrays: dict[str, dict[str, np.ndarray]], claims: dict[str, Claim],
                   entries: dict | None = None) -> None:
    """The direct route's claims from ``t_e`` on (docs/DIRECT_ROUTE.md): ``x_t in S``, the ultimate bound, the law.

    From the first entry ``t_e`` into ``S`` the closed loop is ``x+ = A_0 x + w`` with ``w`` in the matched box
    ``W_d``, so ``x_{t_e+k} = A_0^k x_{t_e} + sum_{i<k} A_0^i w`` lies in ``A_0^k x_{t_e} (+) Z``: the distance
    to ``Z`` is at most ``|A_0^k x_{t_e}|``, which contracts to 0. The MPC's first input is ``K_0 x_t``.
    """
    entries = entries if entries is not None else direct_entries(plan, cert, arrays)
    if entries is None:
        return
    name, direct = entries["controller"], cert["sets"]["direct"]
    premises = [_verdict(cert, "direct_invariance", "the direct invariance route"), _h_bound_premise(cert),
                ("construction (projection, bounded features)", True)]
    after = "t >= t_e: the first t >= N_g with x_t in S (observed), for the certified controller"
    made = {
        "direct_in_S": Claim("direct_in_S", "x_t in S for t >= t_e (the direct route's robust invariant set)",
                             premises, [after]),
        "direct_ultimate_bound": Claim(
            "direct_ultimate_bound", "x_{t_e+k} - A_0^k x_{t_e} in Z (the direct route's ultimate bound): "
            "dist(x_t, Z) <= |A_0^k x_{t_e}|, contracting to 0", premises, [after]),
        "direct_linear_law": Claim(
            "direct_linear_law", f"u^m_t = K_0 x_t for t >= t_e (no input constraint of e:MPC active), to {LAW_TOL:g} "
            "relative", premises, [after]),
    }
    claims.update(made)
    F, g = np.asarray(direct["S"]["A"], float), np.asarray(direct["S"]["b"], float)
    FZ, gZ = np.asarray(direct["Z"]["A"], float), np.asarray(direct["Z"]["b"], float)
    A0, K0 = np.asarray(direct["A_0"], float), np.asarray(direct["K_0"], float)
    x_all, um_all = arrays[name]["x"], arrays[name]["u_m"]
    for claim in made.values():
        claim.note_runs(name, x_all.shape[0])
    entered = [(run, te) for run, te in enumerate(entries["first_entry"]) if te is not None]
    if not entered:
        return
    S, T = x_all.shape[1], um_all.shape[1]
    # The free responses A_0^k x_{t_e}, k = 0 .. S - 1 - t_e, of every entered run at once: each step is the
    # product A_0 v of every run's last state (numpy.matmul over the stack: the same gemv per run as A_0 @ v).
    starts = np.array([x_all[run, te] for run, te in entered])
    lengths = np.array([S - te for _, te in entered])
    free_all = np.empty((int(lengths.max()), len(entered), starts.shape[1]))
    free_all[0] = starts
    for k in range(1, free_all.shape[0]):
        free_all[k] = np.matmul(A0, free_all[k - 1][:, :, None])[:, :, 0]
    in_S, bound, linear = np.zeros((len(entered), S)), np.zeros((len(entered), S)), np.zeros((len(entered), T))
    for i, (run, te) in enumerate(entered):
        x, um = x_all[run], um_all[run]
        ts = np.arange(te, x.shape[0])
        in_S[i, ts] = (g - x[ts] @ F.T).min(axis=1)
        free = free_all[:ts.size, i]
        bound[i, ts] = (gZ - (x[ts] - free) @ FZ.T).min(axis=1)
        tu = ts[ts < um.shape[0]]
        gap = np.abs(um[tu] - x[tu] @ K0.T).max(axis=1)
        linear[i, tu] = LAW_TOL * np.maximum(1.0, np.abs(um[tu]).max(axis=1)) - gap
    runs = [run for run, _ in entered]
    te = np.array([te for _, te in entered])[:, None]
    after = np.arange(S)[None, :] >= te
    made["direct_in_S"].add_runs(name, np.arange(S), in_S, _tol(g.max()), applies=after, runs=runs)
    made["direct_ultimate_bound"].add_runs(name, np.arange(S), bound, _tol(gZ.max()), applies=after, runs=runs)
    made["direct_linear_law"].add_runs(name, np.arange(T), linear, 0.0, applies=np.arange(T)[None, :] >= te,
                                       runs=runs)


#: The claims of :func:`_lemma_rows`, in the order it gives them.
LEMMA_CLAIMS = ("lemma_stability_i", "lemma_stability_iv", "proposition1_i", "proposition1_ii")


def _lemma_claims(plan, name, claims, run, arr, c_lvl, gamma, c3, c1, c2, cbar, Ng, inside_X) -> None:
    """Lemma 3 (i), (iv) and Proposition 1 (i), (ii) of the certified controller, t >= N_g, on X_c(0)."""
    for claim, (steps, slack, tol, cert) in _lemma_rows(plan, name, run, arr, c_lvl, gamma, c3, c1, c2, cbar, Ng,
                                                         inside_X).items():
        claims[claim].add(name, run, steps, slack, tol, cert)


def _lemma_rows(plan, name, run, arr, c_lvl, gamma, c3, c1, c2, cbar, Ng, inside_X, g_ut_all=None) -> dict:
    """The slacks :func:`_lemma_claims` records for one run: ``{claim: (steps, slack, tol, certified_at)}``
    (only the claims it checks on this run). ``g_ut_all``: the run's ``|g u_tilde_t|`` if already computed."""
    dz = plan.dz
    x, ua, um, h, V = arr["x"][run], arr["u_a"][run], arr["u_m"][run], arr["h"][run], arr["V"][run]
    pred = arr["predicted_next"][run]
    T = um.shape[0]
    out: dict = {}
    if c_lvl is None:
        return out
    t = np.arange(Ng, T - 1)
    t = t[V[t] <= c_lvl]
    if t.size == 0:
        return out
    # Stage cost of the optimal first move (reference 0 for t >= N_g).
    cs = np.einsum("ti,ij,tj->t", x[t], dz.Q, x[t]) + np.einsum("ti,ij,tj->t", um[t], dz.R, um[t])
    V_hat = predicted_values(make_mpc(plan, name, run), t + 1, pred[t], ua[t + 1])
    out["lemma_stability_i"] = (t, -cs - (V_hat - V[t]), _tol(V[t]), True)
    g_ut = (disturbance_norms(dz, x, ua, h) if g_ut_all is None else g_ut_all)[t]
    if gamma is not None and c3 is not None:
        rhs_iv = gamma * V[t] + c3 * g_ut
        out["lemma_stability_iv"] = (t, rhs_iv - V[t + 1], _tol(rhs_iv), inside_X[t])
    if None not in (cbar, c1, c2):
        rhs_p = (c1 / c2) * (cbar - V[t])
        out["proposition1_i"] = (t, rhs_p - (V[t + 1] - V[t]), _tol(np.maximum(V[t], cbar)), inside_X[t])
        t2 = np.arange(Ng, T - 1)
        t2 = t2[V[t2] <= cbar]
        out["proposition1_ii"] = (t2, cbar - V[t2 + 1], _tol(cbar), inside_X[t2])
    return out


def predicted_values(mpc, ts: np.ndarray, xs: np.ndarray, uas: np.ndarray) -> np.ndarray:
    """``V_m`` of ``mpc`` solved at each ``(t, x, u^a)`` in turn: ``mpc.solve(t, x, u^a).value``.

    A linear prior's :class:`~controller.tracking_mpc.TrackingMPC` does the same solves, in the same order,
    in one call (``values_at``: bitwise the same values); another MPC (the nonlinear prior's) is solved step
    by step.
    """
    values_at = getattr(mpc, "values_at", None)
    if values_at is not None:
        return values_at(ts, xs, uas)
    return np.array([mpc.solve(int(k), x, a).value for k, x, a in zip(ts, xs, uas)])


def defects(claims: dict[str, Claim]) -> list[str]:
    return [n for n, c in claims.items() if c.defect]


#: Verdicts with a natural per-run event: the run violates one of these claims (its conclusions along the run).
VERDICT_EVENTS = {
    "proposition1": ("x_in_X", "proposition1_i", "proposition1_ii"),
}


def verdict_statistics(cert: dict, claims: dict[str, Claim], confidence: float) -> dict[str, dict]:
    """For each verdict of :data:`VERDICT_EVENTS` that is not certified: the bound over the certified controller's runs.

    The event is "the run violates one of the verdict's claims at a step
    where it is checked"; the bound is a statement about the sampled runs,
    not the proof the verdict lacks.
    """
    ctrl = cert["controller"]
    out = {}
    for verdict, names in VERDICT_EVENTS.items():
        if cert["conditions"].get(verdict, {}).get("verdict") == CERTIFIED:
            continue
        used = [claims[n] for n in names if n in claims]
        applied = [c for c in used if ctrl in c.per_controller]
        runs = max((c.run_count(ctrl) for c in used), default=0)
        bad = set().union(*(c.violating_runs.get(ctrl, set()) for c in applied)) if applied else None
        entry = run_bound(None if bad is None else len(bad), runs, confidence, ctrl,
                          what=f"violates one of the claims {', '.join(names)} (the conclusions of {verdict})")
        out[verdict] = {**entry, "claims": list(names)}
    return out
