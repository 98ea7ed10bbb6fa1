"""The design report: ``report.md`` and a self-contained ``report.html``.

Everything is rendered from the files in the results folder
(``certificate.json``, ``simulation.json``, ``run.json``,
``trajectories.npz``), so ``deepmpc-verify report DIR`` redraws it without
recomputing anything. Those files are checked first (:func:`load_results`):
one that is damaged, or lacks what the report reads, is a
:class:`~deepmpc_verify.config.ConfigError` naming the file, and nothing
in the folder is changed.
"""

from __future__ import annotations

import base64
import html
import os
import tempfile
from pathlib import Path

import numpy as np

from .config import ConfigError
from .output import read_json, write_text
from .simulation import figures_from_saved, load_arrays

VERDICT_COLORS = {"certified": "#1a7f37", "inconclusive": "#9a6700", "refuted": "#cf222e"}


def _fmt(v, digits: int = 4) -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, float):
        if v == 0:
            return "0"
        if abs(v) >= 1e5 or abs(v) < 1e-3:
            return f"{v:.{digits - 1}e}"
        return f"{v:.{digits}g}"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x, digits) for x in v) + "]"
    return str(v)


_NUM = (int, float, type(None))
_ANY = object

#: A statistical bound (``simulation.claims.<name>.statistical``, ``simulation.verdict_statistics.<name>``).
STAT_SPEC = {"runs": int, "violating_runs": (int, type(None)), "confidence": _NUM,
             "violation_probability_upper": _NUM, "statement": str}

#: What the report reads of each file. A key ending in ``?`` is optional, ``"*"`` stands for every key of a
#: mapping, ``[spec]`` for a list of ``spec``; a leaf is a type or a tuple of types.
CERT_SPEC = {
    "name": str, "controller": str, "config_sha256": str,
    "verdicts": {"*": _ANY},
    "conditions": {"*": {"verdict": str, "condition?": str, "sound?": dict, "empirical?": dict,
                         "decided_by?": [str], "sub_conditions?": {"*": {"verdict": str}}}},
    "constants": {"*": {"sound": _ANY, "empirical": _ANY, "paper": _ANY, "role": str, "method": str}},
    "sets": {"tightening": {"method": str, "feasible": bool}, "governor_uses": str, "X_r?": dict, "Z?": dict,
             "X_f?": dict, "X_c?": dict, "X_c_bar?": dict},
    "simulation?": {"claims?": {"*": {"certified": bool, "checked": int, "violated": int, "min_slack": _ANY,
                                      "statement": str, "premises?": [{"premise": str, "holds": bool}],
                                      "step_premises?": list, "statistical?": STAT_SPEC}},
                    "verdict_statistics?": {"*": STAT_SPEC},
                    "observed?": dict},
    "require?": {"spec": str, "conditions": [str], "satisfied": bool, "unmet": [str], "notes?": [str]},
    "tripwire?": {"breaches?": {"*": {"role": str, "sound": _NUM, "empirical": _NUM}}, "not_certifiable?": list},
    "assumptions?": [{"name": str, "statement": str, "used_by": [str]}],
    "notes?": [str],
}
SIM_SPEC = {
    "controllers": {"*": {"runs": int, "rms_state": _NUM, "rms_state_std": _NUM, "max_state_violation": _NUM,
                          "max_input_violation": _NUM, "max_abs_u_a": _NUM, "retrainings_applied": int}},
    "meta": {"dt": _NUM, "states": [str], "inputs": [str], "x_min": [_NUM], "x_max": [_NUM], "u_max": [_NUM],
             "switch_instants": [int], "ua_max": {"*": [_NUM]}, "governor_horizon?": int},
    "comparison?": {"*": _NUM},  # null when a run's rms is not finite (a diverged run)
    "design?": {"*": {"notes?": [str]}},
}
RUN_SPEC = {"choices?": [str]}


def _kind(value) -> str:
    if isinstance(value, bool):
        return "a boolean"
    return {dict: "an object", list: "an array", str: "a string", int: "a number", float: "a number",
            type(None): "null"}.get(type(value), type(value).__name__)


def structure_problem(value, spec, where: str = "") -> str | None:
    """What in ``value`` does not fit ``spec`` (see :data:`CERT_SPEC`), or None."""
    at = where or "the top level"
    if isinstance(spec, dict):
        if not isinstance(value, dict):
            return f"{at}: expected an object, got {_kind(value)}"
        for key, sub in spec.items():
            if key == "*":
                for k, v in value.items():
                    problem = structure_problem(v, sub, f"{where}.{k}" if where else str(k))
                    if problem:
                        return problem
                continue
            optional = key.endswith("?")
            name = key.rstrip("?")
            if name not in value:
                if optional:
                    continue
                return f"{at}: missing key {name!r}"
            problem = structure_problem(value[name], sub, f"{where}.{name}" if where else name)
            if problem:
                return problem
        return None
    if isinstance(spec, list):
        if not isinstance(value, list):
            return f"{at}: expected an array, got {_kind(value)}"
        for i, v in enumerate(value):
            problem = structure_problem(v, spec[0], f"{where}[{i}]")
            if problem:
                return problem
        return None
    types = spec if isinstance(spec, tuple) else (spec,)
    if _ANY in types:
        return None
    if isinstance(value, bool) and bool not in types:
        return f"{at}: expected {'a number' if int in types or float in types else types[0].__name__}, got a boolean"
    if not isinstance(value, types):
        want = "a number" if (int in types or float in types) else " or ".join(
            "null" if t is type(None) else ("a " + {str: "string", bool: "boolean", dict: "object", list: "array"}.get(t, t.__name__))
            for t in types)
        return f"{at}: expected {want}, got {_kind(value)}"
    return None


def _read(path: Path, spec) -> dict:
    data = read_json(path)
    problem = structure_problem(data, spec)
    if problem:
        raise ConfigError(f"{path}: wrong structure: {problem}")
    return data


def _check_meta(path: Path, sim: dict) -> None:
    meta = sim["meta"]
    d, m = len(meta["states"]), len(meta["inputs"])
    if d < 1 or m < 1:
        raise ConfigError(f"{path}: wrong structure: meta: no states or no inputs")
    for key, n, of in (("x_min", d, "states"), ("x_max", d, "states"), ("u_max", m, "inputs")):
        if len(meta[key]) != n:
            raise ConfigError(f"{path}: wrong structure: meta.{key}: {len(meta[key])} values for {n} {of}")


def _check_arrays(path: Path, arrays: dict, sim: dict, cert: dict | None) -> None:
    """The arrays the report draws, with the shapes ``simulation.json`` says."""
    meta = sim["meta"]
    d, m = len(meta["states"]), len(meta["inputs"])
    for name, arr in arrays.items():
        if name not in sim["controllers"] or name not in meta["ua_max"]:
            raise ConfigError(f"{path}: controller {name!r} is not in simulation.json")
        if len(meta["ua_max"][name]) != m:
            raise ConfigError(f"{path.parent / 'simulation.json'}: wrong structure: meta.ua_max.{name}: "
                              f"{len(meta['ua_max'][name])} values for {m} inputs")
        for field in ("x", "u", "u_a", "h_det") + (("V",) if cert is not None else ()):
            if field not in arr:
                raise ConfigError(f"{path}: no array {name}/{field}")
        x = arr["x"]
        if x.ndim != 3 or x.shape[0] < 1 or x.shape[1] < 2 or x.shape[2] != d:
            raise ConfigError(f"{path}: {name}/x has shape {x.shape}, expected (runs, steps + 1, {d})")
        runs, steps = x.shape[0], x.shape[1] - 1
        want = {"u": (runs, steps, m), "u_a": (runs, steps, m), "h_det": (runs, steps, m), "V": (runs, steps)}
        for field, shape in want.items():
            if field in arr and arr[field].shape != shape:
                raise ConfigError(f"{path}: {name}/{field} has shape {arr[field].shape}, expected {shape}")


def load_results(directory: Path) -> dict:
    """The saved results of ``directory``: ``{"dir", "cert", "sim", "run", "arrays"}`` (None for a missing file).

    Raises
    ------
    ConfigError
        A file is damaged or does not hold what the report reads (its name and what is wrong).
    """
    d = Path(directory)
    out = {"dir": d}
    for key, name, spec in (("cert", "certificate.json", CERT_SPEC), ("sim", "simulation.json", SIM_SPEC),
                            ("run", "run.json", RUN_SPEC)):
        p = d / name
        out[key] = _read(p, spec) if (p.exists() or p.is_symlink()) else None
    if out["sim"] is not None:
        _check_meta(d / "simulation.json", out["sim"])
    npz = d / "trajectories.npz"
    out["arrays"] = load_arrays(npz) if (npz.exists() or npz.is_symlink()) else None
    if out["arrays"] is not None and out["sim"] is not None:
        _check_arrays(npz, out["arrays"], out["sim"], out["cert"])
    return out


def make_report_figures(res: dict, into: Path | None = None) -> dict[str, Path]:
    """The report's figures, drawn into ``into`` (default the results folder)."""
    from . import figures

    d: Path = res["dir"] if into is None else Path(into)
    figs: dict[str, Path] = {}
    sim, cert, arrays = res["sim"], res["cert"], res["arrays"]
    if sim and arrays:
        for p in figures_from_saved(arrays, sim, d):
            figs[p.stem] = p
        names = list(arrays)
        if cert:
            figs["fig_phase"] = figures.phase_figure(arrays, names, cert, sim["meta"], d / "fig_phase.png")
            ctrl = cert["controller"]
            if ctrl in arrays:
                figs["fig_value"] = figures.value_figure(arrays[ctrl], ctrl, cert, sim["meta"], d / "fig_value.png")
    return figs


# --------------------------------------------------------------------------- content


def _verdict_rows(cert: dict) -> list[list[str]]:
    rows = []
    for name, c in cert["conditions"].items():
        rows.append(_condition_row(name, c))
        for sub, s in c.get("sub_conditions", {}).items():
            rows.append(_condition_row(f"— {sub}", s))
    return rows


def _condition_row(name: str, c: dict) -> list[str]:
    snd, emp = c.get("sound", {}), c.get("empirical", {})
    return [
        name, c["verdict"], c.get("condition", ""),
        f"{_fmt(snd.get('lhs'))} < {_fmt(snd.get('rhs'))}" if snd else f"{_fmt(c.get('lhs'))} vs {_fmt(c.get('rhs'))}",
        f"{_fmt(emp.get('lhs'))} < {_fmt(emp.get('rhs'))}" if emp else "—",
        _fmt(c.get("margin")),
        ", ".join(c.get("decided_by", [])) or (c.get("reason") or ""),
    ]


#: The soundness ledger: every sound quantity, its proof, premises and the test that guards it.
LEDGER = Path(__file__).resolve().parents[1] / "docs" / "SOUNDNESS.md"


def ledger_link(name: str) -> str:
    """Where the ledger explains ``name`` (an absolute file URI when the ledger is installed)."""
    anchor = name.lower().replace("_", "-")
    base = LEDGER.as_uri() if LEDGER.exists() else "docs/SOUNDNESS.md"
    return f"{base}#{anchor}"


def _constant_rows(cert: dict) -> list[list[str]]:
    rows = []
    bad = set(cert.get("tripwire", {}).get("not_certifiable", []))
    for name, k in cert["constants"].items():
        sound = _fmt(k["sound"]) + (" (BREACHED)" if name in bad else "")
        rows.append([name, sound, _fmt(k["empirical"]), _fmt(k["paper"]), _fmt(k.get("gap")), k["role"], k["method"],
                     ledger_link(name)])
    return rows


CONSTANT_HEADER = ["constant", "sound", "empirical", "paper", "gap", "role", "method", "proof"]
CLAIM_HEADER = ["claim", "premises proven", "checked", "checked as certified", "violated", "min slack", "status",
                "statement", "premises"]


def _claim_rows(cert: dict) -> list[list[str]]:
    claims = cert.get("simulation", {}).get("claims", {})
    rows = []
    order = sorted(claims, key=lambda n: (not claims[n].get("defect"), not claims[n]["certified"], n))
    for name in order:
        c = claims[name]
        status = "DEFECT" if c.get("defect") else ("ok" if c["violated"] == 0 else "violated where not certified")
        premises = "; ".join([p["premise"] + ("" if p["holds"] else " (NOT proven)") for p in c.get("premises", [])]
                             + [f"per step: {p}" for p in c.get("step_premises", [])])
        rows.append([name, "yes" if c["certified"] else "no", str(c["checked"]), str(c.get("certified_steps", "—")),
                     str(c["violated"]), _fmt(c["min_slack"]), status, c["statement"], premises])
    return rows


REQUIRE_TITLE = "Required for exit 0"
DIRECT_TITLE = "Direct invariance route (the closed loop where the MPC is linear)"
STAT_TITLE = "Statistical bounds (not proven)"
STAT_HEADER = ["claim", "controller", "runs", "violating runs", "confidence", "P(a run violates it) at most"]


def _require_lines(cert: dict) -> list[str]:
    """What ``certify`` exit 0 requires (``--require``), whether it is met and what is missing (plain text)."""
    req = cert.get("require")
    if req is None:
        return []
    head = (f"`--require {req['spec']}`: " + (", ".join(req["conditions"]) or "no condition")
            + " certified, and no defect (no certified claim violated, no tripwire breach, no diverged run).")
    outcome = "**met**: certify exits 0." if req["satisfied"] else "**not met** (exit 1): " + "; ".join(req["unmet"]) + "."
    return [head, outcome] + list(req.get("notes", []))


def _stat_rows(cert: dict) -> list[list[str]]:
    """The bounds of the claims that are not proven (over the certified controller's runs), then of the verdicts."""
    sim = cert.get("simulation", {})
    claims = sim.get("claims", {})
    ctrl = cert["controller"]
    rows = []
    for name in sorted(n for n, c in claims.items() if c.get("statistical")):
        rows.append(_stat_row(name, ctrl, claims[name]["statistical"]))
    for name, st in sim.get("verdict_statistics", {}).items():
        rows.append(_stat_row(f"{name} ({', '.join(st.get('claims', []))})", ctrl, st))
    return rows


def _stat_row(label: str, ctrl: str, st: dict) -> list[str]:
    from .statistics import format_percent, format_up

    upper = st["violation_probability_upper"]
    bound = "not checked on these runs" if upper is None else format_up(upper)
    return [label, ctrl, str(st["runs"]), _fmt(st["violating_runs"]), format_percent(st["confidence"]), bound]


def _stat_intro(cert: dict) -> str:
    return (f"Exact one-sided Clopper-Pearson bounds over the independent Monte Carlo runs of {cert['controller']}, "
            "for the claims the certificate does not prove at every step they are checked at: statements about the "
            "sampled distribution of initial states and noise, not worst cases. Per controller: "
            "`simulation.claims.<name>.per_controller.<controller>.statistical` in certificate.json.")


def _sim_rows(sim: dict) -> list[list[str]]:
    rows = []
    for name, c in sim["controllers"].items():
        faults = []
        if c.get("diverged_runs"):
            faults.append(f"diverged in runs {c['diverged_runs']}")
        if c.get("trainer_died_runs"):
            faults.append(f"trainer died in runs {c['trainer_died_runs']} (last weights kept)")
        if c.get("qp_fallbacks"):
            faults.append(f"{c['qp_fallbacks']} QP solves by the fallback solver")
        rms = "—" if c["rms_state"] is None else f"{c['rms_state']:.4g} ± {_fmt(c['rms_state_std'], 2)}"
        rows.append([name, str(c["runs"]), rms, _fmt(c["max_state_violation"]),
                     _fmt(c["max_input_violation"]), _fmt(c["max_abs_u_a"]), str(c["retrainings_applied"]), "; ".join(faults) or "none"])
    return rows


def _choices(cert: dict, sim: dict | None, run: dict | None) -> list[str]:
    out = list((run or {}).get("choices", []))
    out += cert.get("notes", [])
    if sim:
        for name, dsg in sim.get("design", {}).items():
            for note in dsg.get("notes", []):
                out.append(note)
    return list(dict.fromkeys(out))


def _observed_rows(cert: dict) -> list[list[str]]:
    ob = cert.get("simulation", {}).get("observed", {})
    ub = ob.get("ultimate_bounds")
    rows = []
    if ub:
        why = ub.get("not_proven")
        proven_V = _fmt(ub["certified_V"]) if ub["certified_V"] is not None else f"not proven ({why})"
        proven_x = _fmt(ub["certified_state_norm"]) if ub["certified_state_norm"] is not None else "not proven"
        rows.append(["max V_m(x_t), t >= %d" % ub["from_step"], _fmt(ub["observed_V"]), proven_V, _fmt(ub["conservatism_V"])])
        rows.append(["max |x_t|, t >= %d" % ub["from_step"], _fmt(ub["observed_state_norm"]), proven_x, _fmt(ub["conservatism_state_norm"])])
        w_cert = ub["certified_w_prime"]
        rows.append(["|g (u^a + h)|", _fmt(ub["observed_w_prime"]),
                     f"{_fmt(w_cert)} ({ub.get('w_prime_basis', 'proven')})" if w_cert is not None else f"not proven ({ub.get('w_prime_basis')})",
                     _fmt(w_cert / ub["observed_w_prime"] if (w_cert is not None and ub["observed_w_prime"]) else None)])
    beta = ob.get("beta")
    if beta:
        rows.append(["beta (smallest consistent with the data)", _fmt(beta["value"]), "—", "—"])
    return rows


def markdown(res: dict, figs: dict[str, Path]) -> str:
    cert, sim, run = res["cert"], res["sim"], res["run"]
    lines = [f"# Design report: {cert['name']}", ""]
    lines += _summary_lines(cert, sim)
    items = _defect_items(cert)
    if items:
        lines += ["", "## DEFECTS", ""] + [f"- {i}" for i in items]
    assumed = _assumption_items(cert)
    if assumed:
        lines += ["", "## Assumptions (stated in the config, not proven)", ""] + [f"- {a}" for a in assumed]
    req = _require_lines(cert)
    if req:
        lines += ["", f"## {REQUIRE_TITLE}", ""] + [f"- {line}" for line in req]
    direct = _direct_lines(cert, sim)
    if direct:
        lines += ["", f"## {DIRECT_TITLE}", ""] + [f"- {line}" for line in direct]
    lines += ["", "## Verdicts", "", _md_table(["condition", "verdict", "statement", "sound sides", "empirical sides", "margin", "decided by / reason"], _verdict_rows(cert))]
    lines += ["", "## Constants", "", "The best possible value of each constant lies between its empirical and its sound side; `gap` is their ratio.", "",
              _md_table(CONSTANT_HEADER, [r[:-1] + [f"[ledger]({r[-1]})"] for r in _constant_rows(cert)])]
    t = cert["sets"]["tightening"]
    lines += ["", "## Sets", "", f"- tightening ({t['method']}, {t.get('disturbance_set')}): **{'feasible' if t['feasible'] else 'infeasible'}**"
              + (f": {t['reason']}" if t.get("reason") else ""), f"- the governor uses {cert['sets']['governor_uses']}"]
    if cert.get("simulation", {}).get("claims"):
        lines += ["", "## Claims along the trajectories", "",
                  _md_table(CLAIM_HEADER, _claim_rows(cert))]
    stats = _stat_rows(cert)
    if stats:
        lines += ["", f"## {STAT_TITLE}", "", _stat_intro(cert), "", _md_table(STAT_HEADER, stats)]
    ob = _observed_rows(cert)
    if ob:
        lines += ["", "## Observed against certified", "", _md_table(["quantity", "observed", "proven", "conservatism"], ob)]
    if sim:
        lines += ["", "## Closed loop", "", _md_table(["controller", "runs", "RMS |x|", "max outside X", "max excess |u|", "max |u^a|", "retrainings", "faults"], _sim_rows(sim))]
    for key, title in (("fig_states", "The paper's figure"), ("fig_phase", "Phase plane"), ("fig_value", "Value function"),
                       ("fig_inputs", "Inputs and adaptive inputs"), ("fig_learned", "Learned uncertainty")):
        if key in figs:
            lines += ["", f"## {title}", "", f"![{title}]({figs[key].name})"]
    choices = _choices(cert, sim, run)
    if choices:
        lines += ["", "## Choices made where the paper is silent", ""] + [f"- {c}" for c in choices]
    return "\n".join(lines) + "\n"


def _defect_items(cert: dict) -> list[str]:
    """Tripwire breaches (sound sides beaten by witnesses), then certified claims violated in simulation."""
    out = []
    for name, b in cert.get("tripwire", {}).get("breaches", {}).items():
        rel = "below" if b["role"] == "upper" else "above"
        where = f" (witness at x = {_fmt(b['witness']['x'])})" if "witness" in b else ""
        out.append(f"{name}: the sound {b['role']} bound {_fmt(b['sound'], 6)} is {rel} the empirical value "
                   f"{_fmt(b['empirical'], 6)}{where}; nothing that uses it is certified")
    claims = cert.get("simulation", {}).get("claims", {})
    for n, c in claims.items():
        if c.get("defect"):
            bad = c.get("certified_violated", c["violated"])
            out.append(f"{n}: {c['statement']}: certified, but violated {bad} times in simulation, worst slack "
                       f"{_fmt(c['min_slack'])} at {c['worst']}")
    return out


def _assumption_items(cert: dict) -> list[str]:
    out = []
    for a in cert.get("assumptions", []):
        note = " CONTRADICTED by the tool's own samples (see DEFECTS)" if a.get("contradicted_by_samples") else ""
        out.append(f"{a['name']}: {a['statement']}; used by {', '.join(a['used_by'])}.{note}")
    return out


def _headline(cert: dict) -> str:
    """One line first: does the design meet ``--require`` (the exit code it implies), and if not, why."""
    req = cert.get("require")
    if req is None:
        return "**NOT JUDGED**: no simulation, no requirement evaluated."
    if req["satisfied"]:
        return f"**CERTIFIED ({req['spec']})**: every required condition is certified and there is no defect (exit 0)."
    return f"**NOT CERTIFIED ({req['spec']})**: " + "; ".join(req["unmet"]) + " (exit 1)."


def _direct_lines(cert: dict, sim: dict | None) -> list[str]:
    """The direct invariance route: verdict, margin, S and Z per state, when each run entered S."""
    d = cert["conditions"].get("direct_invariance")
    if d is None:
        return []
    out = [f"verdict **{d['verdict']}**" + (f", margin {_fmt(d['margin'])} (relative slack of Z in the region where "
                                             "the MPC law is linear)" if d.get("margin") is not None else "")
           + (f": {d['reason']}" if d.get("reason") else ""), "argument and premises: docs/DIRECT_ROUTE.md"]
    sets = cert["sets"].get("direct")
    if sets and sets.get("S") and sets.get("Z"):
        S, Z = sets["S"], sets["Z"]
        names = (sim or {}).get("meta", {}).get("states") or [f"x{i + 1}" for i in range(len(S["support_plus_e_upper"]))]
        for i, n in enumerate(names):
            out.append(f"{n}: S within [-{_fmt(S['support_minus_e_upper'][i])}, {_fmt(S['support_plus_e_upper'][i])}], "
                       f"ultimate bound Z within [-{_fmt(Z['h_Z_minus_e_upper'][i])}, {_fmt(Z['h_Z_plus_e_upper'][i])}]")
    entry = cert.get("simulation", {}).get("direct_invariance")
    if entry:
        times = [t for t in entry["first_entry"] if t is not None]
        out.append(f"{entry['entered_runs']} of {entry['runs']} runs of {entry['controller']} entered S"
                   + (f" (first at t = {min(times)}, last at t = {max(times)})" if times else ""))
    return out


def _summary_lines(cert: dict, sim: dict | None) -> list[str]:
    v = cert["verdicts"]
    out = [_headline(cert), "",
           f"Controller certified: **{cert['controller']}**. Config sha256 `{cert['config_sha256'][:16]}…`.", ""]
    out.append("; ".join(f"{k}: **{val}**" for k, val in v.items()))
    if sim:
        comp = sim.get("comparison", {})
        if comp:
            out += ["", "; ".join(f"{k.replace('_', ' ')}: " + (f"{100 * val:.1f} %" if val is not None else "not finite")
                                  for k, val in comp.items())]
    return out


def _md_table(header: list[str], rows: list[list[str]]) -> str:
    esc = lambda s: str(s).replace("|", "\\|").replace("\n", " ")  # noqa: E731
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(esc(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def _html_table(header: list[str], rows: list[list[str]], verdict_col: int | None = None, link_col: int | None = None) -> str:
    out = ["<table><thead><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in header) + "</tr></thead><tbody>"]
    for r in rows:
        cells = []
        for i, c in enumerate(r):
            text = html.escape(str(c))
            if i == verdict_col and c in VERDICT_COLORS:
                text = f'<span class="badge" style="background:{VERDICT_COLORS[c]}">{text}</span>'
            if c == "DEFECT":
                text = f'<span class="badge" style="background:#cf222e">{text}</span>'
            if i == link_col:
                text = f'<a href="{html.escape(str(c), quote=True)}">ledger</a>'
            cells.append(f"<td>{text}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</tbody></table>")
    return "\n".join(out)


CSS = """
body{font-family:-apple-system,Segoe UI,Helvetica,Arial,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#1f2328;line-height:1.45}
h1{font-size:1.6em}h2{font-size:1.25em;margin-top:1.8em;border-bottom:1px solid #d0d7de;padding-bottom:.2em}
table{border-collapse:collapse;font-size:.82em;width:100%;margin:.5em 0}th,td{border:1px solid #d0d7de;padding:3px 6px;vertical-align:top;text-align:left}
th{background:#f6f8fa}.badge{color:#fff;border-radius:4px;padding:1px 6px;font-weight:600}
img{max-width:100%;border:1px solid #d0d7de;margin:.4em 0}.defect{background:#ffebe9;border:2px solid #cf222e;padding:.6em 1em}
code{background:#f6f8fa;padding:0 3px}
"""


def _inline_html(line: str) -> str:
    """A line of the markdown report in HTML: escaped, ``**bold**`` as ``<b>``, backticks as ``<code>``."""
    esc = html.escape(line)
    while esc.count("**") >= 2:
        esc = esc.replace("**", "<b>", 1).replace("**", "</b>", 1)
    while esc.count("`") >= 2:
        esc = esc.replace("`", "<code>", 1).replace("`", "</code>", 1)
    return esc


def html_report(res: dict, figs: dict[str, Path]) -> str:
    cert, sim, run = res["cert"], res["sim"], res["run"]
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>Design report: {html.escape(cert['name'])}</title>",
             f"<style>{CSS}</style></head><body>", f"<h1>Design report: {html.escape(cert['name'])}</h1>"]
    for line in _summary_lines(cert, sim):
        if line:
            parts.append(f"<p>{_inline_html(line)}</p>")
    claims = cert.get("simulation", {}).get("claims", {})
    items = _defect_items(cert)
    if items:
        parts.append("<div class='defect'><h2>DEFECTS</h2><ul>" + "".join(f"<li>{html.escape(i)}</li>" for i in items) + "</ul></div>")
    assumed = _assumption_items(cert)
    if assumed:
        parts.append("<h2>Assumptions (stated in the config, not proven)</h2><ul>"
                     + "".join(f"<li>{html.escape(a)}</li>" for a in assumed) + "</ul>")
    req = _require_lines(cert)
    if req:
        parts.append(f"<h2>{REQUIRE_TITLE}</h2><ul>" + "".join(f"<li>{_inline_html(line)}</li>" for line in req) + "</ul>")
    direct = _direct_lines(cert, sim)
    if direct:
        parts.append(f"<h2>{DIRECT_TITLE}</h2><ul>" + "".join(f"<li>{_inline_html(line)}</li>" for line in direct) + "</ul>")
    parts += ["<h2>Verdicts</h2>", _html_table(["condition", "verdict", "statement", "sound sides", "empirical sides", "margin", "decided by / reason"], _verdict_rows(cert), 1)]
    parts += ["<h2>Constants</h2><p>The best possible value of each constant lies between its empirical and its sound side; <code>gap</code> is their ratio.</p>",
              _html_table(CONSTANT_HEADER, _constant_rows(cert), link_col=7)]
    t = cert["sets"]["tightening"]
    parts.append(f"<h2>Sets</h2><p>Tightening ({html.escape(t['method'])}, {html.escape(str(t.get('disturbance_set')))}): "
                 f"<b>{'feasible' if t['feasible'] else 'infeasible'}</b>{': ' + html.escape(t['reason']) if t.get('reason') else ''}. "
                 f"The governor uses {html.escape(cert['sets']['governor_uses'])}.</p>")
    if claims:
        parts += ["<h2>Claims along the trajectories</h2>", _html_table(CLAIM_HEADER, _claim_rows(cert))]
    stats = _stat_rows(cert)
    if stats:
        parts += [f"<h2>{STAT_TITLE}</h2>", f"<p>{_inline_html(_stat_intro(cert))}</p>", _html_table(STAT_HEADER, stats)]
    ob = _observed_rows(cert)
    if ob:
        parts += ["<h2>Observed against certified</h2>", _html_table(["quantity", "observed", "proven", "conservatism"], ob)]
    if sim:
        parts += ["<h2>Closed loop</h2>", _html_table(["controller", "runs", "RMS |x|", "max outside X", "max excess |u|", "max |u^a|", "retrainings", "faults"], _sim_rows(sim))]
    for key, title in (("fig_states", "The paper's figure"), ("fig_phase", "Phase plane"), ("fig_value", "Value function"),
                       ("fig_inputs", "Inputs and adaptive inputs"), ("fig_learned", "Learned uncertainty")):
        if key in figs:
            data = base64.b64encode(figs[key].read_bytes()).decode()
            parts.append(f"<h2>{title}</h2><img alt='{title}' src='data:image/png;base64,{data}'>")
    choices = _choices(cert, sim, run)
    if choices:
        parts.append("<h2>Choices made where the paper is silent</h2><ul>" + "".join(f"<li>{html.escape(c)}</li>" for c in choices) + "</ul>")
    parts.append("</body></html>")
    return "\n".join(parts)


def render(directory: Path) -> tuple[Path, Path]:
    """Draw the figures and write ``report.md`` and ``report.html`` from the files of ``directory``.

    Everything is drawn in a temporary folder first, so a failure leaves the folder as it was.
    """
    d = Path(directory)
    res = load_results(d)
    if res["cert"] is None:
        raise ConfigError(f"{directory}: no certificate.json (run certify first)")
    with tempfile.TemporaryDirectory(prefix=".report-", dir=d) as tmp:
        figs = make_report_figures(res, Path(tmp))
        md_text, html_text = markdown(res, figs), html_report(res, figs)
        for p in figs.values():
            os.replace(p, d / p.name)
    md = write_text(d / "report.md", md_text)
    ht = write_text(d / "report.html", html_text)
    return md, ht


#: Errors of drawing the report from files that passed :func:`load_results` but do not fit together.
_RENDER_ERRORS = (KeyError, TypeError, ValueError, IndexError, AttributeError, ZeroDivisionError, OverflowError)


def rerender(directory: Path) -> None:
    """``deepmpc-verify report DIR``: :func:`render`, with a damaged folder a ``ConfigError`` naming its files."""
    try:
        render(directory)
    except ConfigError:
        raise
    except _RENDER_ERRORS as exc:
        names = ", ".join(n for n in ("certificate.json", "simulation.json", "trajectories.npz")
                          if (Path(directory) / n).exists())
        raise ConfigError(f"{directory}: the saved results ({names}) do not fit together or lack what the report "
                          f"draws ({type(exc).__name__}: {exc})") from exc
