"""The design report: ``report.md`` and a self-contained ``report.html``.

Everything is rendered from the files in the results folder
(``certificate.json``, ``simulation.json``, ``run.json``,
``trajectories.npz`` and, when ``deepmpc-verify frontier`` wrote one
there, ``frontier.json``), so ``deepmpc-verify report DIR`` redraws it without
recomputing the proofs. Those files are checked first (:func:`load_results`):
one that is damaged, or lacks what the report reads, is a
:class:`~deepmpc_verify.config.ConfigError` naming the file, and nothing
in the folder is changed. Every file is read once through
:func:`~deepmpc_verify.output.read_guarded` (``trajectories.npz`` too, as
bytes: :func:`read_arrays`), so a FIFO, a device or an oversized file is
refused at once, never waited on or read whole.

A results folder is one generation. ``report DIR`` (:func:`rerender`) draws
only files of one job (:func:`check_generation`): with ``manifest.json``,
each data file must be the one it recorded (by SHA-256, compared with the
bytes the report read); without one (a job that did not finish, or an
older version), the files must be tied together by their config_sha256,
the recorded statistics of the runs and the choices, and the report then
says it was not verified by a manifest. Anything else is refused: exit 2,
one line naming the files. :func:`render` (what ``certify`` calls before it
writes the manifest) does not check.

What the report says is recomputed from the verdicts (:func:`assess`), never
taken from a stored summary: the headline and the exit code it implies,
"Required for exit 0", what is unmet, whether the guarantee holds. A stored
flag that disagrees (``require.satisfied``, ``all_certified``,
``guarantee.holds``, ...) is listed under DEFECTS and makes the requirement
unmet; the certificate's sentence of guarantee is printed only when the
recomputation says it holds, else a "No guarantee ..." line says why.

The text is written for a control engineer who reads it in two minutes
(:func:`report_blocks`). The first page answers, in this order: the verdict
``certify``'s exit code implies, as a coloured banner (green certified, red
when a refuted item or a defect blocks it, amber when only inconclusive
verdicts do: :func:`banner_state`); the sentence of guarantee; why not and
what would raise it, from the numbers (with ``frontier.json`` only the knobs
its sensitivity study measured to raise a frontier, with their factors;
without it only the knobs whose direction is certain); the frontier and its
figure; the controllers' tracking error with its confidence intervals
(:mod:`deepmpc_verify.ablation`). Then the one table of verdicts, each verdict
stated there once, its two sides named. Everything else is an appendix of
collapsible sections (``<details>``; in report.md below ``# Appendix``), each
fact once. Every number says its side (sound: proven; empirical: attained by
a witness or a simulation). The only links are inside the page: the soundness
ledger's entries that the constants cite are copied into the last appendix
(:func:`ledger_entries`), so the report works wherever it is moved or sent.
Every text the report renders passes through :func:`paper_names`, which
replaces the paper's cross-reference labels (``prop:main_tube``) by the names
its reader knows ("Proposition 1 (invariant and attractive tubes)").
"""

from __future__ import annotations

import base64
import functools
import hashlib
import html
import json
import math
import os
import re
import tempfile
from pathlib import Path

import numpy as np

from .config import ConfigError
from .output import DATA_FILES, MANIFEST, MAX_JSON_BYTES, figures_wanted, manifest_problems, read_guarded, read_json, write_text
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
_DICT_OR_NULL = (dict, type(None))

#: A statistical bound (``simulation.claims.<name>.statistical``, ``simulation.verdict_statistics.<name>``).
STAT_SPEC = {"runs": int, "violating_runs": (int, type(None)), "confidence": _NUM,
             "violation_probability_upper": _NUM, "statement": str}

#: What the report reads of each file. A key ending in ``?`` is optional, ``"*"`` stands for every key of a
#: mapping, ``[spec]`` for a list of ``spec``, ``(None, spec)`` for null or ``spec``; a leaf is a type or a tuple
#: of types.
CERT_SPEC = {
    "name": str, "controller": str, "config_sha256": str,
    "verdicts": {"*": _ANY},
    "conditions": {"*": {"verdict": str, "condition?": str, "sound?": dict, "empirical?": dict,
                         "decided_by?": [str], "sub_conditions?": {"*": {"verdict": str}}}},
    "constants": {"*": {"sound": _ANY, "empirical": _ANY, "paper": _ANY, "role": str, "method": str}},
    "sets": {"tightening": {"method": str, "feasible": bool}, "governor_uses": str, "X_r?": _DICT_OR_NULL,
             "Z?": _DICT_OR_NULL, "X_f?": (None, {"Q_f": ([[_NUM]], None), "alpha": _NUM}), "X_c?": _DICT_OR_NULL,
             "X_c_bar?": _DICT_OR_NULL, "direct?": _DICT_OR_NULL},
    "simulation?": {"claims?": {"*": {"certified": bool, "checked": int, "violated": int, "min_slack": _ANY,
                                      "statement": str, "premises?": [{"premise": str, "holds": bool}],
                                      "step_premises?": list, "statistical?": STAT_SPEC}},
                    "verdict_statistics?": {"*": STAT_SPEC},
                    "observed?": dict},
    "require?": {"spec": str, "conditions": [str], "satisfied": bool, "unmet": [str], "notes?": [str],
                 "status?": {"*": str}},
    "tripwire?": {"breaches?": {"*": {"role": str, "sound": _NUM, "empirical": _NUM}}, "not_certifiable?": list},
    "assumptions?": [{"name": str, "statement": str, "used_by": [str]}],
    "notes?": [str],
    "guarantee?": {"text": str, "holds": bool},
    "transient?": {"runs": [{"run": int, "proven": bool}], "proven_runs": [int], "unproven_runs": [int]},
}
SIM_SPEC = {
    "controllers": {"*": {"runs": int, "rms_state": _NUM, "rms_state_std": _NUM, "max_state_violation": _NUM,
                          "max_input_violation": _NUM, "max_abs_u_a": _NUM, "retrainings_applied": int}},
    "meta": {"dt": _NUM, "states": [str], "inputs": [str], "x_min": [_NUM], "x_max": [_NUM], "u_max": [_NUM],
             "switch_instants": [int], "ua_max": {"*": [_NUM]}, "governor_horizon?": int},
    "comparison?": {"*": _NUM},  # null when a run's rms is not finite (a diverged run)
    "design?": {"*": {"notes?": [str]}},
    "ablation?": {"available": bool},  # deepmpc_verify.ablation; absent in older results
}
#: ``training_events``: per learning controller, per run, the retrainings' event dicts (absent in older runs).
RUN_SPEC = {"choices?": [str], "training_events?": {"*": [(list, type(None))]}}
#: What the report reads of ``frontier.json`` (``deepmpc-verify frontier``), when the folder has one.
FRONTIER_SPEC = {
    "config_sha256?": str, "headline?": str,
    "scale": {"meaning?": str,
              "conditions": {"*": {"largest_certified": _NUM, "bracket": [_NUM], "verdict_at_1?": (str, type(None)),
                                   "margin_at_1?": _NUM, "status?": str, "skipped?": str,
                                   "non_monotone?": list}}},
    "sensitivity?": (dict, type(None)),
}


def _kind(value) -> str:
    if isinstance(value, bool):
        return "a boolean"
    return {dict: "an object", list: "an array", str: "a string", int: "a number", float: "a number",
            type(None): "null"}.get(type(value), type(value).__name__)


def structure_problem(value, spec, where: str = "") -> str | None:
    """What in ``value`` does not fit ``spec`` (see :data:`CERT_SPEC`), or None."""
    at = where or "the top level"
    if isinstance(spec, tuple) and None in spec:  # (None, spec): null, or what spec says
        return None if value is None else structure_problem(value, next(t for t in spec if t is not None), where)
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


def _json_object(path: Path, data: bytes) -> dict:
    """The JSON object ``data`` read from ``path`` (:func:`~deepmpc_verify.output.json_object`)."""
    from .output import json_object

    return json_object(path, data)


def _read(path: Path, spec, digests: dict | None = None) -> dict:
    """A saved JSON file checked against ``spec``, read once through :func:`read_guarded` (a FIFO, a device or a
    file above :data:`MAX_JSON_BYTES` is refused, never waited on); its SHA-256 goes to ``digests``."""
    data = read_guarded(path, MAX_JSON_BYTES)
    if digests is not None:
        digests[Path(path).name] = hashlib.sha256(data).hexdigest()
    obj = _json_object(path, data)
    problem = structure_problem(obj, spec)
    if problem:
        raise ConfigError(f"{path}: wrong structure: {problem}")
    return obj


def read_arrays(path: Path, digests: dict | None = None) -> dict[str, dict[str, np.ndarray]]:
    """``trajectories.npz`` as ``{controller: {field: array}}``, read once through :func:`read_guarded`
    (:func:`deepmpc_verify.simulation.load_arrays`); its SHA-256 goes to ``digests``."""
    return load_arrays(path, digests)


def _check_meta(path: Path, sim: dict) -> None:
    meta = sim["meta"]
    d, m = len(meta["states"]), len(meta["inputs"])
    if d < 1 or m < 1:
        raise ConfigError(f"{path}: wrong structure: meta: no states or no inputs")
    for key, n, of in (("x_min", d, "states"), ("x_max", d, "states"), ("u_max", m, "inputs")):
        if len(meta[key]) != n:
            raise ConfigError(f"{path}: wrong structure: meta.{key}: {len(meta[key])} values for {n} {of}")
        if not all(_finite(v) for v in meta[key]):
            raise ConfigError(f"{path}: wrong structure: meta.{key}: not every value is a finite number (the "
                              "constraints are)")
    if any(a > b for a, b in zip(meta["x_min"], meta["x_max"])) or any(u < 0 for u in meta["u_max"]):
        raise ConfigError(f"{path}: wrong structure: meta: x_min above x_max, or u_max negative (X and U are empty)")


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


def _check_cert(path: Path, cert: dict) -> None:
    """What the structure check cannot say: a ``require.spec`` that :func:`deepmpc_verify.requirements.parse` takes."""
    from .requirements import parse

    req = cert.get("require")
    if req is not None:
        try:
            parse(req["spec"])
        except ConfigError as exc:
            raise ConfigError(f"{path}: wrong structure: require.spec: {exc}") from None


#: The largest frontier.png the report embeds.
MAX_PNG_BYTES = 64 * 2**20
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _read_png(path: Path) -> bytes:
    """``frontier.png`` (written by ``deepmpc-verify frontier`` beside its frontier.json), read once through
    :func:`read_guarded`, for the report to embed."""
    data = read_guarded(path, MAX_PNG_BYTES)
    if not data.startswith(_PNG_SIGNATURE):
        raise ConfigError(f"{path}: not a PNG image")
    return data


def load_results(directory: Path) -> dict:
    """The saved results of ``directory``: ``{"dir", "cert", "sim", "run", "frontier", "frontier_png", "arrays",
    "sha256"}`` (None for a missing file; ``frontier_png``: the bytes of frontier.png when frontier.json is there
    too; ``sha256``: the digest of the bytes read of each data file).

    Every file is read once, through :func:`~deepmpc_verify.output.read_guarded`: a FIFO, a device, a folder
    or a file above the size limit is refused, never waited on or read whole.

    Raises
    ------
    ConfigError
        A file is damaged or does not hold what the report reads (its name and what is wrong).
    """
    d = Path(directory)
    out: dict = {"dir": d, "sha256": {}}
    for key, name, spec in (("cert", "certificate.json", CERT_SPEC), ("sim", "simulation.json", SIM_SPEC),
                            ("run", "run.json", RUN_SPEC), ("frontier", "frontier.json", FRONTIER_SPEC)):
        p = d / name
        out[key] = _read(p, spec, out["sha256"]) if (p.exists() or p.is_symlink()) else None
    if out["cert"] is not None:
        _check_cert(d / "certificate.json", out["cert"])
    if out["sim"] is not None:
        _check_meta(d / "simulation.json", out["sim"])
    png = d / "frontier.png"
    out["frontier_png"] = _read_png(png) if out["frontier"] is not None and (png.exists() or png.is_symlink()) else None
    npz = d / "trajectories.npz"
    out["arrays"] = read_arrays(npz, out["sha256"]) if (npz.exists() or npz.is_symlink()) else None
    if out["arrays"] is not None and out["sim"] is not None:
        _check_arrays(npz, out["arrays"], out["sim"], out["cert"])
    return out


# --------------------------------------------------------------------------- one generation

#: What the report says of a folder without a manifest that passed :func:`check_generation`.
LEGACY_NOTE = ("**Not verified by a manifest**: this folder has no manifest.json (written by a job that did not "
               "finish, or by an older version). Its files were tied together instead: config.yaml, certificate.json "
               "and simulation.json by their config_sha256, trajectories.npz by the per-run RMS and constraint "
               "violations simulation.json recorded of it, run.json by the choices certificate.json recorded.")


def _close(a, b) -> bool:
    """Two recorded numbers the same (both not finite, or within 1e-9 relative)."""
    fa = _float_or_none(a)
    fb = _float_or_none(b)
    if fa is None or fb is None or not (math.isfinite(fa) and math.isfinite(fb)):
        return (fa is None or not math.isfinite(fa)) and (fb is None or not math.isfinite(fb))
    return abs(fa - fb) <= 1e-9 * max(1.0, abs(fa), abs(fb))


def _float_or_none(v) -> float | None:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    try:
        return float(v)
    except OverflowError:
        return None


def _arrays_problems(arrays: dict, sim: dict) -> list[str]:
    """Whether ``trajectories.npz`` is the one ``simulation.json`` summarised: its runs, the RMS |x| of each run
    and the largest constraint violations, recomputed from the arrays."""
    from .simulation import input_violation, state_violation

    meta, out = sim["meta"], []
    x_min, x_max = np.asarray(meta["x_min"], float), np.asarray(meta["x_max"], float)
    u_max = np.asarray(meta["u_max"], float)
    for name, arr in arrays.items():
        rec = sim["controllers"][name]
        x, u = np.asarray(arr["x"], float), np.asarray(arr["u"], float)
        if x.shape[0] != rec["runs"]:
            out.append(f"trajectories.npz has {x.shape[0]} runs of {name}, simulation.json {rec['runs']}")
            continue
        with np.errstate(all="ignore"):
            rms = [float(np.sqrt(np.mean(np.sum(x[r] ** 2, axis=1)))) if np.all(np.isfinite(x[r])) else math.inf
                   for r in range(x.shape[0])]
            per_run = rec.get("rms_state_per_run")
            same = (len(per_run) == len(rms) and all(_close(a, b) for a, b in zip(per_run, rms))
                    if isinstance(per_run, list) else _close(rec["rms_state"], float(np.mean(rms))))
            finite = [r for r in range(x.shape[0]) if np.all(np.isfinite(x[r]))]
            if finite:
                same = same and _close(rec["max_state_violation"], max(state_violation(x[r], x_min, x_max) for r in finite))
                same = same and _close(rec["max_input_violation"], max(input_violation(u[r], u_max) for r in finite))
        if not same:
            out.append(f"trajectories.npz's runs of {name} are not those simulation.json summarised")
    return out


def _legacy_problems(d: Path, res: dict) -> list[str]:
    """Why the files of a folder without a manifest cannot be shown to be one job's (empty: they can)."""
    from .config import config_sha256, load_config

    cert, sim, run, arrays = res["cert"], res["sim"], res["run"], res["arrays"]
    sha, out = cert["config_sha256"], []
    try:
        cfg_sha = config_sha256(load_config(d / "config.yaml"))
        if cfg_sha != sha:
            out.append("config.yaml is another config than certificate.json's (config_sha256 differs)")
    except ConfigError as exc:
        out.append(f"config.yaml cannot be tied to certificate.json ({exc})")
    judged = isinstance(cert.get("simulation"), dict) and bool(cert["simulation"])
    if sim is None:
        if judged or arrays is not None or run is not None:
            out.append("simulation.json is missing")
    else:
        if sim.get("config_sha256") != sha:
            out.append("simulation.json is of another config than certificate.json (config_sha256 differs)")
        runs, ctrl = (cert.get("simulation") or {}).get("runs"), cert["controller"]
        if ctrl in sim["controllers"] and isinstance(runs, int) and sim["controllers"][ctrl]["runs"] != runs:
            out.append(f"simulation.json has {sim['controllers'][ctrl]['runs']} runs of {ctrl}, certificate.json "
                       f"judged {runs}")
        if arrays is None:
            out.append("trajectories.npz is missing")
        else:
            out += _arrays_problems(arrays, sim)
        if run is None:
            out.append("run.json is missing")
    if run is not None:
        if "choices" in cert and run.get("choices") != cert["choices"]:
            out.append("run.json's choices are not certificate.json's")
        for name, per_run in (run.get("training_events") or {}).items():
            rec = (sim or {}).get("controllers", {}).get(name)
            if rec is None or len(per_run) != rec["runs"]:
                out.append(f"run.json's training events of {name} are not of simulation.json's runs")
    return out


def check_generation(directory: Path, res: dict) -> str | None:
    """That the files :func:`load_results` read are one job's: None when ``manifest.json`` says so, else
    :data:`LEGACY_NOTE` for a folder without a manifest whose files can be tied together.

    The rule, for ``deepmpc-verify report DIR``:

    - with ``manifest.json``: every data file (``config.yaml``, ``certificate.json``, ``simulation.json``,
      ``trajectories.npz``, ``run.json``) must be the one the manifest recorded, by SHA-256, and every one it
      recorded present (:func:`~deepmpc_verify.output.manifest_problems`); the bytes the report read are
      compared with the manifest too (a file swapped while the report reads it). ``frontier.json`` and the
      report files are not in it (the report checks frontier.json's own config_sha256);
    - without one (a job that did not finish, or an older version): accepted only when every file can be
      tied to the same job: ``config.yaml`` loads and its config_sha256 equals ``certificate.json``'s and
      ``simulation.json``'s; ``simulation.json`` has the runs certificate.json judged; ``trajectories.npz``
      reproduces the per-run RMS ``|x|`` and the largest state and input violations ``simulation.json``
      recorded; ``run.json`` holds ``certificate.json``'s choices and training events of those runs; and
      no file of a simulated job is missing. The report then says it was not verified by a manifest;
    - a manifest that cannot be read, or any other problem: refused.

    Raises
    ------
    ConfigError
        One line naming the files that do not belong together (``report DIR`` exits 2).
    """
    d = Path(directory)
    man = d / MANIFEST
    problems = manifest_problems(d)
    if problems and not (man.exists() or man.is_symlink()):
        legacy = _legacy_problems(d, res)
        if not legacy:
            return LEGACY_NOTE
        problems = [f"no {MANIFEST} (the job that wrote this folder did not finish, or predates it), and its files "
                    f"are not one job's: " + "; ".join(legacy)]
    if not problems:
        recorded = (read_json(man).get("files") or {})
        changed = [n for n, digest in res["sha256"].items()
                   if n in DATA_FILES and (recorded.get(n) or {}).get("sha256") != digest]
        problems = [f"{n} changed while the report read it" for n in changed]
    if problems:
        text = "; ".join(problems).replace("\n", " ")
        raise ConfigError(f"{d}: the files are not the results of one job: {text}; run certify again")
    return None


def make_report_figures(res: dict, into: Path | None = None) -> dict[str, Path]:
    """The report's figures, drawn into ``into`` (default the results folder); none with ``DEEPMPC_FIGURES=0``."""
    from . import figures

    if not figures_wanted():
        return {}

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
    frontier = res.get("frontier")
    if cert and frontier and res.get("frontier_png") is None and _frontier_conditions(cert, frontier) is not None:
        p = _draw_frontier(frontier, d / "fig_frontier.png")
        if p is not None:
            figs["fig_frontier"] = p
    events = (res.get("run") or {}).get("training_events")
    if events:
        dt = (sim or {}).get("meta", {}).get("dt")
        p = figures.training_figure(events, d / "fig_training.png", dt)
        if p is not None:
            figs["fig_training"] = p
    return figs


def _draw_frontier(frontier: dict, path: Path) -> Path | None:
    """frontier.json's figure (:func:`deepmpc_verify.frontier_figure.plot_frontier`) when the folder has no frontier.png;
    None when frontier.json lacks the evaluations it is drawn from (the report then states its numbers only)."""
    from .frontier_figure import plot_frontier

    evaluations = frontier.get("evaluations")
    if not isinstance(evaluations, list) or not evaluations:
        return None
    try:
        return plot_frontier(frontier, path)
    except (KeyError, TypeError, ValueError, AttributeError, IndexError):
        return None


# --------------------------------------------------------------------------- the paper's names

#: The paper's cross-reference labels (``\\label{...}`` of its source) and the names its reader knows.
PAPER_NAMES = {
    "as:stability": "Assumption 1 (terminal ingredients)",
    "as:bounds_uncertainty": "Assumption 2 (bounded uncertainty)",
    "as:notation_small_gain": "Assumption 3 (small reconstruction error)",
    "as: bounds_hg": "the bound on the matched uncertainty g h (setup, item c)",
    "def:small_disturbance": "Definition 1 (small in the mean-square sense)",
    "lem:adaptation": "Lemma 1 (the adaptive law)",
    "lem:bound_Va": "Lemma 1 (i)",
    "lem:drift_Va": "Lemma 1 (ii)",
    "lem:small_tildeu": "Lemma 1 (iii)",
    "lem:value_mpc": "Lemma 2 (the value function)",
    "e:satisfaction_terminal_set": "Lemma 2 (i)",
    "e:iss_Lyapunov1": "Lemma 2 (ii)",
    "lem:stability": "Lemma 3 (tube MPC)",
    "e:bound_on_predicted_next": "Lemma 3 (i)",
    "e:inclusion_next_state": "Lemma 3 (ii)",
    "e:actual_predicted": "Lemma 3 (iii)",
    "e:ISS": "Lemma 3 (iv)",
    "prop:main_tube": "Proposition 1 (invariant and attractive tubes)",
    "prop:invariant_tube": "Proposition 1 (i)",
    "th:asymptotic": "Theorem 1",
    "e:system": "the system x+ = f(x) + g(x) (u + h(x))",
    "e:constraints": "the constraints x in X, u in U",
    "e:total_conrol": "the split u = u^a + u^m",
    "e:nominal": "the nominal model f_bar(x, u) = f(x) + g(x) u",
    "e:actual_agent": "the dynamics with the apparent disturbance g (u^a + h)",
    "e:reference_signal": "the reference trajectory",
    "e:reference_governor": "the reference governor",
    "e:terminal_set": "the terminal set X_f",
    "e:cost_function": "the MPC cost",
    "e:constraint_initial": "the initial-state constraint",
    "e:constraint_first_control": "the first-input constraint",
    "e:constraint_dynamics": "the prediction-model constraint",
    "e:constraint_remaining_control": "the later-input constraint",
    "e:MPC": "the tracking MPC (eq. MPC)",
    "e:intermediate_problem": "the intermediate problem V_hat",
    "e:convention": "the convention on V_hat",
    "e:tube": "the tubes X_c",
    "e:Lipscitz_continuity_value_function": "the Lipschitz continuity of V_m",
    "e:NN_structure": "the ideal network h = W*^T phi* + eps*",
    "e:NN_structure_general": "the decomposition h = W*^T phi_j + eps_j",
    "e:adaptive_control": "the adaptive input u^a = -K^T phi",
    "e:update_law": "the adaptive update law",
    "e:projection": "the projection of the adaptive law",
    "e:effect_projection": "the property of the projection",
    "e:overall_disturbance_bound": "the disturbance bound w'_max",
    "eq:disc-sys": "the wing-rock model",
    "fig:experiment2": "the paper's simulation figure",
    "fig:block_dia": "the paper's block diagram",
    "s:setup": "the section Problem setup",
    "s:MPC": "the section Deep MPC",
    "s:experiment": "the section Numerical experiment",
    "s:epilogue": "the Conclusion",
    "s:adaptive": "the appendix Deep Neural Network",
    "s:outer layer training": "the appendix on learning W* (outer layer)",
    "s:inner layer training": "the appendix on training phi (inner layers)",
}
#: Phrasings of the certificate whose label the generic rule would double ("the projection the projection ...").
_PHRASES = {
    "the projection e:projection of the adaptive law": "the projection of the adaptive law",
    "projection e:projection": "the projection of the adaptive law",
}
#: A word before a label that its name already says ("Assumption as:stability"): dropped.
_NAMED_BY = ("Assumption", "Lemma", "Proposition", "Theorem", "Definition", "Section", "appendix")
_LABEL = re.compile(
    r"(?:\b(?P<word>" + "|".join(_NAMED_BY) + r")\s+)?`{0,2}(?<![\w:])(?P<label>"
    + "|".join(re.escape(k) for k in sorted(PAPER_NAMES, key=len, reverse=True))
    + r")(?![\w-])`{0,2}(?:,\s*(?P<item>iv|v|i{1,3})\b)?")
#: Any other label of the paper's kinds: named by its kind and words.
_OTHER_LABEL = re.compile(r"(?<![\w:])(?P<kind>as|lem|prop|th|thm|e|eq|def|fig):(?P<rest>[A-Za-z_][\w-]*)")
_KINDS = {"as": "assumption", "lem": "lemma", "prop": "proposition", "th": "theorem", "thm": "theorem",
          "e": "equation", "eq": "equation", "def": "definition", "fig": "figure"}


def _named(m: re.Match) -> str:
    name = PAPER_NAMES[m["label"]]
    word, item = m["word"], m["item"]
    if item:  # "Lemma lem:stability, iv" -> "Lemma 3 (iv)": the number, then the item
        name = re.sub(r" \(.*\)$", "", name) + f" ({item})"
    if word and word.lower() not in name.lower():
        name = f"{word} {name}"
    return name


def paper_names(text: str) -> str:
    """``text`` with the paper's cross-reference labels replaced by the names its reader knows.

    ``"Assumption as:notation_small_gain"`` becomes "Assumption 3 (small
    reconstruction error)", ``"Lemma lem:stability, iv"`` "Lemma 3 (iv)",
    ``"of e:MPC"`` "of the tracking MPC (eq. MPC)" (:data:`PAPER_NAMES`); a
    label not in the table is named by its kind ("the paper's equation
    'foo bar'"). Applied to every text the report renders, never to the
    certificate itself.
    """
    for phrase, name in _PHRASES.items():
        text = text.replace(phrase, name)
    text = _LABEL.sub(_named, text)
    return _OTHER_LABEL.sub(lambda m: f"the paper's {_KINDS[m['kind']]} '{m['rest'].replace('_', ' ')}'", text)


#: The conditions of the certificate, as the paper's reader knows them.
CONDITION_NAMES = {
    "assumption1": "Assumption 1 (terminal ingredients)",
    "assumption2": "Assumption 2 (bounded uncertainty)",
    "assumption3": "Assumption 3 (small reconstruction error)",
    "proposition1": "Proposition 1 (invariant and attractive tubes)",
    "theorem1": "Theorem 1",
    "theorem1_strengthened": "Theorem 1 strengthened (Young's inequality, docs/THEOREM1_STRENGTHENED.md)",
    "direct_invariance": "the direct invariance route (docs/DIRECT_ROUTE.md)",
    "tightening": "the tube (tightening)",
    "proposition1_condition": "Proposition 1's condition",
    "gamma_squared": "Theorem 1's gamma^2 < 1/2",
    "gamma_below_1": "gamma < 1",
    "beta": "the bound on beta",
}
#: How the headline calls the routes to safety.
ROUTES = {"direct_invariance": "by the direct route", "proposition1": "by Proposition 1",
          "tightening": "for the tube (tightening)"}
#: The left-hand sides of conditions, as the paper writes them.
_LHS_NAMES = {"delta_g u^a_max + w_max": "w'_max = delta_g u^a_max + w_max"}
#: What moves each condition, when there is no frontier.json to say by how much.
_KNOBS = {
    "proposition1": "a smaller w'_max (adaptive.W_bar, which sets u^a_max = W_bar sigma, or a smaller uncertainty) "
                    "or a larger c1 c/(c2 c3) (mpc.Q, mpc.R, the terminal set)",
    "proposition1_condition": "see proposition1",
    "tightening": "a smaller disturbance (adaptive.W_bar, the uncertainty) or wider constraints (constraints.x_min, "
                  "x_max, u_max)",
    "direct_invariance": "a smaller disturbance (adaptive.W_bar, the uncertainty) or a larger constraints.u_max "
                         "(a wider region where the MPC law is linear)",
    "assumption3": "an uncertainty with no noise at x = 0 and |h(x)| <= beta |x|^2 near 0",
    "gamma_squared": "c1/c2 > 1 - 1/sqrt(2) = 0.293 (gamma = 1 - c1/c2)",
    "gamma_below_1": "c1/c2 > 0",
    "beta": "a proven beta (nothing proves Assumption 3 here)",
    "transient": "starts farther from the faces of X, or not heading toward them (simulation.x0, "
                 "monte_carlo.initial_state), a smaller disturbance, or a longer mpc.governor.horizon (a plan that "
                 "asks less of U' at the start)",
}


# --------------------------------------------------------------------------- numbers and small phrases


def _percent(s: float) -> str:
    """``100 s`` in percent, rounded down to 3 significant digits (never more than is certified)."""
    v = 100.0 * s
    if not v > 0 or not math.isfinite(v):
        return f"{v:g} %"
    e = math.floor(math.log10(v)) - 2
    return f"{math.floor(v / 10.0 ** e + 1e-9) * 10.0 ** e:.{max(0, -e)}f} %"


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _title(name: str) -> str:
    return CONDITION_NAMES.get(name, name)


def _head(c: dict) -> dict:
    """The part of a conjunction whose numbers stand for it (its ``headline``), or the condition itself."""
    return c.get("sub_conditions", {}).get(c.get("headline"), c)


def _constant_reason(cert: dict, name: str, side: str) -> str:
    """Why ``name`` has no ``side`` value: the sound part of its method when it says "none; ..."."""
    method = paper_names(str(cert["constants"].get(name, {}).get("method", "")))
    m = re.match(r"sound: none; ([^.(]*)", method)
    return f"no {side} {name} exists" + (f" ({m.group(1).strip()})" if (m and side == "sound") else "")


def _bound_reason(parent: dict | None, side: str) -> str:
    """Why a bound (the right-hand side of ``beta < ...``) does not exist, from its sibling conditions."""
    parts = (parent or {}).get("sub_conditions", {})
    for key, limit, text in (("gamma_squared", 0.5, "gamma^2 = {v} >= 1/2, no beta > 0 satisfies it"),
                             ("gamma_below_1", 1.0, "gamma = {v} >= 1, no beta > 0 satisfies it")):
        v = (parts.get(key, {}).get(side) or {}).get("lhs")
        if _finite(v) and v >= limit:
            return "-inf (" + text.format(v=_fmt(v)) + ")"
    return "not computable from the constants on this side"


def _side_cell(c: dict, side: str, cert: dict, parent: dict | None = None, name: str = "") -> str:
    """One evaluation of a condition (``"0.04306 < 1.278e-04: fails"``), a missing side explained."""
    head = _head(c)
    ev = head.get(side)
    if not isinstance(ev, dict):
        if side == "sound":
            return _proof_cell(name, c, cert)
        if "beta" in str(c.get("condition", "")) and _finite(c.get("lhs")):
            return f"smallest beta consistent with the simulated data: {_fmt(c['lhs'])}"
        return "— (proof only)"
    lhs, rhs = ev.get("lhs"), ev.get("rhs")
    holds = {True: "holds", False: "fails"}.get(ev.get("holds"), "undecided") if isinstance(ev.get("holds"), (bool, type(None))) \
        else "undecided"
    if _finite(lhs) and _finite(rhs):
        return f"{_fmt(lhs)} < {_fmt(rhs)}: {holds}"
    uses = head.get("uses") or []
    right = _fmt(rhs) if _finite(rhs) else _bound_reason(parent or c, side)
    if _finite(lhs):
        return f"{_fmt(lhs)} < {right}: {holds}"
    left = _constant_reason(cert, uses[0], side) if uses else "no left side"
    return f"{left}; the bound is {right}"


def _proof_cell(name: str, c: dict, cert: dict) -> str:
    """The proven sides of a condition without a sound/empirical pair (assumptions, tube, direct route)."""
    lhs, rhs, margin = c.get("lhs"), c.get("rhs"), c.get("margin")
    if name in _ROOM and _finite(margin):
        return f"relative slack {_fmt(margin)} (certified when > 0)"
    if "beta" in str(c.get("condition", "")) and not _finite(rhs):
        return _constant_reason(cert, "beta", "sound") if "beta" in cert["constants"] else "no sound beta exists"
    if _finite(lhs) or _finite(rhs):
        return f"{_fmt(lhs)} vs {_fmt(rhs)}"
    return "— (no numbers: see the reason)"


# --------------------------------------------------------------------------- verdicts

VERDICT_HEADER = ["condition", "verdict", "requires (lhs < rhs)", "sound side (proven constants)",
                  "empirical side (witnessed constants)", "decided by / why"]
VERDICTS_TITLE = "Verdicts"
#: Under the verdicts table: what its sides are, and which side decides each verdict.
VERDICTS_KEY = ("**sound**: every constant at its proven bound; **empirical**: at the value a witness attains (samples, "
                "simulated states); the best possible constants lie between. Each verdict is decided by one side: "
                "**certified** when the sound side holds, **refuted** when even the empirical side fails (no valid "
                "constants satisfy it), **inconclusive** when only the sound side fails (a tighter proof could "
                "decide it).")
#: Longer statements are shortened in the verdicts table (in full in the appendix).
STATEMENT_CHARS = 110
CONDITIONS_TITLE = "Conditions as the certificate states them"
_SHORT_STATEMENTS = {
    "direct_invariance": "Z ⊂ S ⊂ C = O' ∩ X, S robust positively invariant: O' is where the MPC law is linear",
    "transient": "from t = 0 each run's reachable set stays in X with no QP constraint active, until it enters S",
}


def _short_statement(name: str, statement: str) -> str:
    """``statement`` as the verdicts table prints it: whole when short, else its head (in full in the appendix)."""
    if len(statement) <= STATEMENT_CHARS:
        return statement
    if name in _SHORT_STATEMENTS:
        return _SHORT_STATEMENTS[name] + " (in full in the appendix)"
    head = re.sub(r"\s*\([^()]*\)$", "", statement)
    if len(head) <= STATEMENT_CHARS:
        return head + " (in full in the appendix)"
    return head[:STATEMENT_CHARS].rsplit(" ", 1)[0] + " … (in full in the appendix)"


def _statement_rows(cert: dict) -> list[list[str]]:
    """The statements the verdicts table shortened, in full."""
    rows = []
    for name, c in cert["conditions"].items():
        for n, part in [(name, c)] + list(c.get("sub_conditions", {}).items()):
            text = str(part.get("condition", ""))
            if len(text) > STATEMENT_CHARS and [n, text] not in rows:
                rows.append([n, text])
    return rows


def _shared(sub: str, part: dict, conds: dict, parent: str) -> str | None:
    """The condition of the table a part of a conjunction repeats (same statement, same verdict), or None."""
    top = sub.removesuffix("_condition")
    c = conds.get(top)
    if top == parent or c is None:
        return None
    return top if (c.get("verdict"), c.get("condition")) == (part.get("verdict"), part.get("condition")) else None


def _shared_phrase(names: list[str]) -> str:
    """``["proposition1", "assumption1", ...]`` as "Proposition 1's condition and Assumptions 1-3"."""
    nums = sorted(int(n[len("assumption"):]) for n in names if re.fullmatch(r"assumption\d+", n))
    words = [f"{_title(n).split(' (')[0]}'s condition" for n in names if not re.fullmatch(r"assumption\d+", n)]
    if len(nums) > 2 and nums == list(range(nums[0], nums[-1] + 1)):
        words.append(f"Assumptions {nums[0]}-{nums[-1]}")
    elif len(nums) > 1:
        words.append("Assumptions " + ", ".join(map(str, nums[:-1])) + f" and {nums[-1]}")
    elif nums:
        words.append(f"Assumption {nums[0]}")
    return " and ".join(words)


def _reason_cell(name: str, c: dict, direct_section: bool, said: str = "") -> str:
    """Why the verdict: the failing parts of a conjunction, the deciding constants, the certificate's reason (or
    where the report says it: the guarantee above, the direct route's appendix)."""
    if c["verdict"] == "certified" and not c.get("reason"):
        return c.get("note", "")
    out = []
    subs = c.get("sub_conditions", {})
    if subs and c["verdict"] != "certified":
        out.append("decided by its parts " + ", ".join(k for k, p in subs.items() if p["verdict"] == c["verdict"]))
    if c.get("decided_by"):
        out.append("decided by the sound/empirical gap of " + ", ".join(c["decided_by"]))
    if c.get("reason"):
        if name == "direct_invariance" and direct_section:
            out.append(f"why: the appendix {DIRECT_TITLE}")
        elif said and str(c["reason"]) in said:
            out.append("why: the sentence of guarantee above")
        else:
            out.append(str(c["reason"]))
    return "; ".join(out)


def _condition_row(name: str, c: dict, cert: dict, statement: str, parent: dict | None = None,
                   direct_section: bool = False, said: str = "") -> list[str]:
    label = name if parent is not None else f"{name}: {_title(name)}" if name in CONDITION_NAMES else name
    return [("— " if parent is not None else "") + label, c["verdict"], statement,
            _side_cell(c, "sound", cert, parent, name), _side_cell(c, "empirical", cert, parent, name),
            _reason_cell(name, c, direct_section, said)]


def _verdict_rows(cert: dict, direct_section: bool = False) -> list[list[str]]:
    """One row per condition; a conjunction's parts as sub-rows, except those the table has already."""
    conds = cert["conditions"]
    said = (cert.get("guarantee") or {}).get("text", "") if isinstance(cert.get("guarantee"), dict) else ""
    order = list(conds)
    rows = []
    for at, (name, c) in enumerate(conds.items()):
        subs = c.get("sub_conditions", {})
        shared = {sub: _shared(sub, part, conds, name) for sub, part in subs.items()}
        own = [sub for sub, top in shared.items() if top is None]
        statement = _short_statement(name, str(c.get("condition", "")))
        tops = [top for top in shared.values() if top is not None]
        if subs:
            where = "above" if all(order.index(t) < at for t in tops) else "their own rows"
            statement += (f" — parts: {', '.join(own)} (below)" if own else " — parts:") + (
                f"{' and' if own else ''} {_shared_phrase(tops)} ({where})" if tops else "")
        rows.append(_condition_row(name, c, cert, statement, direct_section=direct_section, said=said))
        rows += [_condition_row(sub, subs[sub], cert, _short_statement(sub, str(subs[sub].get("condition", ""))),
                                parent=c) for sub in own]
    return rows


# --------------------------------------------------------------------------- the verdicts, recomputed

CERTIFIED = "certified"
#: The unmet item that says a stored summary of certificate.json disagrees with its verdicts.
CONSISTENT = "consistent certificate"


def _combined(parts: dict) -> str:
    """A conjunction's verdict from its parts (:func:`certificates.conditions.combine`)."""
    verdicts = [p.get("verdict") for p in parts.values() if isinstance(p, dict)]
    if verdicts and all(v == CERTIFIED for v in verdicts):
        return CERTIFIED
    return "refuted" if "refuted" in verdicts else "inconclusive"


def _condition_doubt(name: str, c: dict, cert: dict, verdicts: dict) -> str | None:
    """Why a condition stored as certified is not certified by its own data, or None."""
    if c["verdict"] != CERTIFIED:
        return None
    subs = c.get("sub_conditions")
    if subs:
        parts = _combined(subs)
        if parts != CERTIFIED:
            return f"its parts give {parts}"
    elif isinstance(c.get("sound"), dict) and "holds" in c["sound"] and c["sound"]["holds"] is not True:
        return "its sound side does not hold"
    if c.get("defect"):
        return "it uses a constant the tripwire breached"
    if name == "transient":
        tr = cert.get("transient") or {}
        runs = [r for r in tr.get("runs") or [] if isinstance(r, dict)]
        unproven = [r.get("run") for r in runs if r.get("proven") is not True] + list(tr.get("unproven_runs") or [])
        if unproven:
            return f"transient.runs has unproven runs ({_fmt(sorted(set(map(str, unproven))))})"
        if c.get("observed_outside_X"):
            return "a simulated run leaves X"
        route = c.get("route") if isinstance(c.get("route"), str) else "direct_invariance"
        if verdicts.get(route) != CERTIFIED:
            return f"the route it hands over to, {route}, is {verdicts.get(route, 'not in the certificate')}"
    return None


def _recomputed_defects(cert: dict) -> set[str]:
    """The certified claims violated in simulation, from each claim's counts (or its own flag)."""
    claims = (cert.get("simulation") or {}).get("claims") or {}
    out = set()
    for n, c in claims.items():
        bad = c.get("certified_violated")
        if c.get("defect") is True or (isinstance(bad, (int, float)) and not isinstance(bad, bool) and bad > 0):
            out.add(n)
    return out


def _recomputed_breaches(cert: dict) -> dict[str, dict]:
    """The constants whose sound side a witness beats (:func:`certificates.tripwire.breach`), from the constants."""
    from certificates.tripwire import breach

    out = {}
    for name, k in cert["constants"].items():
        s, e = _float_or_none(k.get("sound")), _float_or_none(k.get("empirical"))
        if k.get("role") in ("upper", "lower") and s is not None and e is not None:
            excess = breach(s, e, k["role"])
            if excess is not None:
                out[name] = {"role": k["role"], "sound": s, "empirical": e, "excess": excess}
    return out


def _recomputed_diverged(cert: dict, sim: dict | None, arrays: dict | None) -> dict[str, list]:
    """Per controller, the diverged runs: those certificate.json or simulation.json name, and every run whose
    saved state is not finite."""
    out: dict[str, set] = {}
    for name, runs in ((cert.get("simulation") or {}).get("diverged_runs") or {}).items():
        out.setdefault(name, set()).update(runs if isinstance(runs, list) else [runs])
    for name, c in ((sim or {}).get("controllers") or {}).items():
        if isinstance(c.get("diverged_runs"), list) and c["diverged_runs"]:
            out.setdefault(name, set()).update(c["diverged_runs"])
    for name, arr in (arrays or {}).items():
        x = np.asarray(arr.get("x", np.zeros((0, 1, 1))), dtype=float)
        bad = [int(r) for r in np.flatnonzero(~np.all(np.isfinite(x.reshape(x.shape[0], -1)), axis=1))] if x.ndim >= 2 else []
        if bad:
            out.setdefault(name, set()).update(bad)
    return {n: sorted(r, key=str) for n, r in out.items() if r}


def _said(v) -> str:
    """A stored value in a DEFECTS line (short)."""
    text = json.dumps(v, default=str)
    return text if len(text) <= 160 else text[:157] + "..."


def assess(cert: dict, sim: dict | None = None, arrays: dict | None = None) -> dict:
    """What the report says, recomputed from the verdicts and the data of the results, never from a stored summary.

    The condition verdicts are the data (a conjunction's own verdict must follow from its parts, a leaf's from
    its sound side, ``transient`` from its runs and its route; a stored ``certified`` that does not is taken
    as not certified); the defects from the claims' counts, the tripwire breaches from the constants
    (:func:`certificates.tripwire.breach`), the diverged runs from both files and the saved states. The
    requirement ``require.spec`` is then judged again (:func:`deepmpc_verify.requirements.evaluate`), and so
    is whether the guarantee holds (the transient certified, no defect, the requirement met). Every stored
    summary that disagrees (``require.satisfied``, ``unmet``, ``conditions``, ``status``, ``all_certified``,
    ``verdicts``, ``guarantee.holds``, ``simulation.defects``, ``tripwire.breaches``) is listed in
    ``inconsistent``; any disagreement makes the requirement unmet (item :data:`CONSISTENT`), since the tool
    never writes one.

    Returns
    -------
    dict
        ``{"verdicts": {name: verdict}, "conditions": {name: condition, the verdict recomputed},
        "require": the recomputed requirement (None without ``require``), "safety": the same for ``safety``,
        "holds": bool, "guarantee": the sentence to print, "inconsistent": [lines], "exit_code": 0 | 1 | None}``.
    """
    from .requirements import PAPER_CONDITIONS, evaluate

    inconsistent: list[str] = []
    stored = {n: c["verdict"] for n, c in cert["conditions"].items()}
    verdicts = dict(stored)
    conditions = {}
    for _ in range(2):  # the transient's route may itself be downgraded first
        for name, c in cert["conditions"].items():
            why = _condition_doubt(name, {**c, "verdict": stored[name]}, cert, verdicts)
            verdicts[name] = "inconclusive" if why else stored[name]
    for name, c in cert["conditions"].items():
        why = _condition_doubt(name, c, cert, verdicts)
        if why:
            inconsistent.append(f"conditions.{name} says certified, but {why}: taken as not certified")
            reason = f"certificate.json says certified, but {why}"
            c = {**c, "verdict": verdicts[name], "reason": f"{c['reason']}; {reason}" if c.get("reason") else reason}
        conditions[name] = c
    sim_part = cert.get("simulation") if isinstance(cert.get("simulation"), dict) else {}
    defects = _recomputed_defects(cert)
    stored_defects = set(map(str, sim_part.get("defects") or []))
    if stored_defects != defects and "defects" in sim_part:
        inconsistent.append(f"simulation.defects says {_said(sorted(stored_defects))}, but the claims' counts give "
                            f"{_said(sorted(defects))}")
    breaches = _recomputed_breaches(cert)
    stored_breaches = (cert.get("tripwire") or {}).get("breaches") or {}
    missed = sorted(set(breaches) - set(stored_breaches))
    if missed:
        inconsistent.append(f"tripwire.breaches misses {', '.join(missed)}: its sound side is beaten by its "
                            "empirical value")
    claims = {n: ({**c, "defect": True} if n in defects else c) for n, c in (sim_part.get("claims") or {}).items()}
    sets = cert["sets"]
    z = sets.get("Z") if isinstance(sets.get("Z"), dict) else {}
    eff = {"conditions": {n: {**c, "verdict": verdicts[n]} for n, c in conditions.items()},
           "sets": {"tightening": sets["tightening"],
                    "Z": {"rpi_verification": z["rpi_verification"]} if isinstance(z.get("rpi_verification"), dict) else {}},
           "simulation": {"defects": sorted(defects | stored_defects),
                          "diverged_runs": _recomputed_diverged(cert, sim, arrays)},
           "tripwire": {"breaches": {**stored_breaches, **breaches}}}
    req = cert.get("require")
    spec = req["spec"] if req else None
    recomputed = evaluate(eff, spec) if req else None
    safety = evaluate(eff, "safety")
    if req:
        for key in ("satisfied", "unmet", "conditions", "status"):
            if key in req and req[key] != recomputed[key]:
                inconsistent.append(f"require.{key} says {_said(req[key])}, but the verdicts give {_said(recomputed[key])}")
    if "all_certified" in cert:
        every = all(verdicts.get(n) == CERTIFIED for n in PAPER_CONDITIONS)
        if cert["all_certified"] != every:
            inconsistent.append(f"all_certified says {_said(cert['all_certified'])}, but the verdicts give {_said(every)}")
    for name, v in (cert.get("verdicts") or {}).items():
        if v != stored.get(name, v if name not in stored else None):
            inconsistent.append(f"verdicts.{name} says {_said(v)}, but conditions.{name} is {_said(stored.get(name))}")
    checks = [u for u in safety["unmet"] if u.split(": ", 1)[0] in ("no defect", "no tripwire breach", "no diverged run")]
    transient = verdicts.get("transient")
    holds = transient == CERTIFIED and not checks
    g = cert.get("guarantee") if isinstance(cert.get("guarantee"), dict) else None
    said_holds = transient == CERTIFIED and not (checks if req else [])  # safety.guarantee's rule
    if g is not None and "holds" in g and g["holds"] is not said_holds:
        inconsistent.append(f"guarantee.holds says {_said(g['holds'])}, but the verdicts give {_said(said_holds)}")
    met = None
    if recomputed is not None:
        if inconsistent:
            recomputed = {**recomputed, "satisfied": False,
                          "unmet": recomputed["unmet"] + [f"{CONSISTENT}: {len(inconsistent)} stored "
                                                          f"{'summary disagrees' if len(inconsistent) == 1 else 'summaries disagree'} "
                                                          "with its verdicts"]}
        met = recomputed["satisfied"]
    # The sentence of guarantee: certificate.json's only when everything it rests on is recomputed true.
    if holds and safety["satisfied"] and met is not False and not inconsistent and g is not None \
            and g.get("holds") is True and isinstance(g.get("text"), str):
        sentence = g["text"]
    elif transient == CERTIFIED and checks:
        sentence = ("No guarantee: the proofs hold, but the simulation found a defect, which voids them "
                    f"({'; '.join(checks)}).")
    elif transient is not None and transient != CERTIFIED:
        why = conditions["transient"].get("reason") or f"the transient is {transient}"
        sentence = f"No guarantee that the state stays in X for all t >= 0: {why}."
    elif transient is None:
        sentence = "No guarantee that the state stays in X for all t >= 0: the transient was not judged."
    elif not safety["satisfied"]:
        sentence = ("No guarantee that the state stays in X for all t >= 0: the safety requirement is not met ("
                    + "; ".join(safety["unmet"]) + ").")
    else:
        unmet = (recomputed or {}).get("unmet") or [f"{CONSISTENT}: see DEFECTS"]
        sentence = f"No guarantee stated: --require {spec or 'safety'} is not met ({'; '.join(unmet)})."
    return {"verdicts": verdicts, "conditions": eff["conditions"], "require": recomputed, "safety": safety,
            "holds": holds and not inconsistent, "guarantee": sentence, "inconsistent": inconsistent,
            "claims": claims, "exit_code": None if met is None else (0 if met else 1)}


def _assessed(cert: dict, sim: dict | None, arrays: dict | None) -> dict:
    """``cert`` as the report shows it: its verdicts, requirement, claims' defects and guarantee recomputed by
    :func:`assess`, and the disagreements for the DEFECTS block (``_inconsistent``)."""
    a = assess(cert, sim, arrays)
    out = {**cert, "conditions": a["conditions"], "verdicts": dict(a["verdicts"]), "_inconsistent": a["inconsistent"]}
    if a["require"] is not None:
        out["require"] = a["require"]
    if isinstance(cert.get("simulation"), dict):
        out["simulation"] = {**cert["simulation"], "claims": a["claims"]}
    if cert.get("guarantee") is not None or "transient" in cert["conditions"]:
        out["guarantee"] = {**(cert.get("guarantee") if isinstance(cert.get("guarantee"), dict) else {}),
                            "text": a["guarantee"], "holds": a["holds"]}
    return out


# --------------------------------------------------------------------------- the banner, why not, what would raise it

#: What each route's relative margin measures the room of.
_ROOM = {"tightening": ("the tube (tightening)", "Z (and K Z) must fit in X (and U')"),
         "direct_invariance": ("the direct route",
                               "its ultimate bound Z must fit in the region where the MPC law is linear")}
#: The banner's states and colours: green certified, red when a refuted item or a defect blocks the requirement,
#: amber when only inconclusive verdicts block it (a tighter proof could still certify it), grey not judged.
BANNER_COLORS = {"certified": "#1a7f37", "refuted": "#cf222e", "inconclusive": "#9a6700", "not-judged": "#57606a"}
#: Items of ``--require`` that are checks of the data, not conditions.
_CHECKS = ("no defect", "no tripwire breach", "no diverged run", CONSISTENT)


def banner_state(cert: dict) -> str:
    """The banner's state (a key of :data:`BANNER_COLORS`) from the recomputed requirement.

    ``certified``: ``--require`` met. ``refuted``: an unmet item is a check (a defect, a tripwire breach, a
    diverged run, a certificate that contradicts itself) or a condition refuted in every alternative (``a or
    b``: both). ``inconclusive``: every unmet item has an alternative that is only inconclusive. ``not-judged``:
    no requirement (no simulation).
    """
    req = cert.get("require")
    if req is None:
        return "not-judged"
    if req["satisfied"]:
        return "certified"
    conds = cert["conditions"]
    for label in {u.split(": ", 1)[0] for u in req.get("unmet", [])}:
        if label in _CHECKS:
            return "refuted"
        verdicts = [conds.get(n, {}).get("verdict", "refuted") for n in label.split(" or ")]
        if all(v == "refuted" for v in verdicts):
            return "refuted"
    return "inconclusive"


def _headline(cert: dict) -> str:
    """The banner's text: does the design meet ``--require`` (the exit code it implies), and if not, which of its
    items are unmet (their verdicts are in the verdicts table, their numbers under Why not)."""
    req = cert.get("require")
    if req is None:
        return "**NOT JUDGED**: no simulation, no requirement evaluated."
    if req["satisfied"]:
        conds = cert["conditions"]
        by = [next((n for n in label.split(" or ") if conds.get(n, {}).get("verdict") == "certified"), label)
              for label in req["conditions"]]
        which = f" ({', '.join(by)})" if by else ""
        return f"**CERTIFIED ({req['spec']})**: every required condition is certified{which} and there is no defect (exit 0)."
    unmet = list(dict.fromkeys(u.split(": ", 1)[0] for u in req["unmet"]))
    amber = (" Only inconclusive verdicts block it: no required item is refuted." if banner_state(cert) == "inconclusive"
             else "")
    return f"**NOT CERTIFIED ({req['spec']})**: not met: " + "; ".join(unmet) + f" (exit 1).{amber}"


def _unmet_conditions(cert: dict) -> list[str]:
    """The conditions of the unmet items of ``--require`` (both of ``a or b``), in the requirement's order."""
    req = cert.get("require") or {}
    status = req.get("status") or {}
    unmet_labels = {u.split(": ", 1)[0] for u in req.get("unmet", [])}
    names = []
    for label in req.get("conditions", []):
        if status.get(label, "certified" if label not in unmet_labels else None) != "certified":
            names += label.split(" or ")
    return list(dict.fromkeys(names))


def _ratio_word(lhs: float, rhs: float) -> str:
    if lhs > 0 and rhs > 0:
        return f"{lhs / rhs:.3g}x too large" if lhs >= rhs else f"{rhs / lhs:.3g}x below"
    return f"short by {_fmt(lhs - rhs)}" if lhs >= rhs else f"room {_fmt(rhs - lhs)}"


def _inequality_reason(c: dict) -> str | None:
    """``"w'_max = delta_g u^a_max + w_max must be below c1 c / (c2 c3): 337x too large on the sound side, 334x too
    large on the empirical side"``: both sides, each named (their numbers are in the verdicts table)."""
    texts = str(c.get("condition", "")).split(" < ", 1)
    if len(texts) != 2:
        return None
    sides = []
    for side in ("sound", "empirical"):
        ev = c.get(side) or {}
        lhs, rhs = ev.get("lhs"), ev.get("rhs")
        if _finite(lhs) and _finite(rhs):
            sides.append(f"{_ratio_word(lhs, rhs)} on the {side} side")
    if not sides:
        return None
    if not sides[0].endswith("sound side"):
        sides.insert(0, "no sound side")
    return f"{_LHS_NAMES.get(texts[0], texts[0])} must be below {texts[1]}: " + ", ".join(sides)


def _part_reason(name: str, part: dict, parent: dict, cert: dict) -> str:
    return _inequality_reason(part) or f"{name}: {_side_cell(part, 'sound', cert, parent)} (sound)"


def _condition_reason(name: str, cert: dict) -> str:
    """One clause: which number decides ``name`` and by how much, each number with its side."""
    c = cert["conditions"].get(name)
    title = _ROOM.get(name, (_title(name).split(" (")[0],))[0]
    if c is None:
        t = cert["sets"]["tightening"]
        return f"{title}: {t.get('reason') or 'not proven'}" if name == "tightening" else f"{name} is not in the certificate"
    if c.get("defect"):
        return f"{title}: {c.get('reason', 'a defect')}"
    margin = c.get("margin")
    if name in _ROOM and _finite(margin) and margin < 0:
        return f"{title}: {_ROOM[name][1]}; it needs {1 - margin:.3g}x its room (sound side: the proven sets)"
    subs = c.get("sub_conditions", {})
    if subs:
        conds = cert["conditions"]
        own = [k for k, p in subs.items() if p["verdict"] != "certified" and _shared(k, p, conds, name) is None]
        shared = [t for k, p in subs.items() if p["verdict"] != "certified" and (t := _shared(k, p, conds, name))]
        text = "; ".join(_part_reason(k, subs[k], c, cert) for k in own)
        also = f"{'; and ' if text else ''}{_shared_phrase(shared)} (their own rows)" if shared else ""
        return f"{title}: {text}{also}"
    reason = _inequality_reason(c) or c.get("reason") or f"margin {_fmt(margin)}"
    return reason if reason.startswith(title) else f"{title}: {reason}"


def _defect_reasons(cert: dict) -> list[str]:
    req = cert.get("require") or {}
    return [f"{u.split(': ', 1)[1]} (see DEFECTS)" for u in req.get("unmet", []) if u.split(": ", 1)[0] in _CHECKS
            and ": " in u]


def _frontier_conditions(cert: dict, frontier: dict | None) -> dict | None:
    """``frontier.json``'s conditions when it is of this certificate's config, else None."""
    if not frontier:
        return None
    sha = frontier.get("config_sha256")
    if sha is not None and sha != cert["config_sha256"]:
        return None
    return frontier["scale"]["conditions"]


def _frontier_shares(conditions: dict, names: list[str]) -> str:
    """"up to 47.2 % of this disturbance by the direct route, up to 0.899 % by Proposition 1" (routes first)."""
    names = sorted(names, key=lambda n: list(ROUTES).index(n) if n in ROUTES else len(ROUTES))
    shares = [_frontier_share(n, conditions[n]) for n in names]
    if shares:
        shares[0] = re.sub(r"( %| tried)", r"\1 of this disturbance", shares[0], count=1)
    return ", ".join(shares)


def _frontier_share(name: str, entry: dict) -> str:
    route = ROUTES.get(name, f"for {name}")
    if entry.get("skipped"):
        return f"not {route} ({entry['skipped']})"
    if entry.get("largest_certified") is None:
        return f"at no scale tried {route}"
    bracket = entry.get("bracket") or [None, None]
    least = "at least " if len(bracket) > 1 and bracket[1] is None else ""
    return f"{least}up to {_percent(entry['largest_certified'])} {route}"


#: What certainly moves each condition the right way, when there is no frontier.json to measure it: only knobs
#: whose direction is known (a smaller disturbance set, more input authority); mpc.Q, mpc.R, mpc.horizon, the
#: constraints on x (which also bound sup |h| over X) and, for Proposition 1, adaptive.W_bar move them both ways.
_KNOBS = {
    "proposition1": "a smaller uncertainty h (it lowers w'_max and cannot raise c3); adaptive.W_bar, mpc.Q, mpc.R "
                    "and mpc.horizon move c, c2, c3 too, either way",
    "tightening": "a smaller uncertainty h or adaptive.W_bar (a smaller tube Z), a larger constraints.u_max (more "
                  "of U' left)",
    "direct_invariance": "a smaller uncertainty h or adaptive.W_bar (a smaller Z), a larger constraints.u_max (a "
                         "wider region where the MPC law is linear)",
    "assumption3": "an uncertainty with no noise at x = 0 and |h(x)| <= beta |x|^2 near 0",
    "gamma_squared": "c1/c2 > 1 - 1/sqrt(2) = 0.293 (gamma = 1 - c1/c2)",
    "gamma_below_1": "c1/c2 > 0",
    "beta": "a proven beta (nothing proves Assumption 3 here)",
}
#: The unmet conditions whose advice is that of another (the parts of a conjunction that repeat it).
_SAME_KNOBS = {"proposition1_condition": "proposition1"}


def _knob_name(key: str, change: str) -> str:
    """``("adaptive.W_bar", "W_bar x 0.9")`` as ``"adaptive.W_bar × 0.9"`` (the config key, then the change)."""
    rest = change.split(" ", 1)[1] if " " in change else change
    return f"{key} {rest.replace('x ', '× ', 1) if rest.startswith('x ') else rest}"


def _raising_knobs(name: str, frontier: dict) -> list[tuple[float, str]]:
    """The knobs of ``frontier.json``'s sensitivity study that raise the frontier of ``name`` (factor > 1), the
    largest first."""
    knobs = ((frontier.get("sensitivity") or {}).get("knobs") or {})
    out = []
    for key, entry in knobs.items():
        part = entry.get(name) if isinstance(entry, dict) else None
        ratio = part.get("ratio") if isinstance(part, dict) else None
        if _finite(ratio) and ratio > 1:
            out.append((float(ratio), _knob_name(key, str(entry.get("change", key)))))
    return sorted(out, key=lambda r: -r[0])


def _knob_items(names: list[str], cert: dict, frontier: dict | None) -> list[str]:
    """What would raise each unmet condition: measured by ``frontier.json`` (only the knobs that raise its frontier,
    with their factors), else the knobs whose direction is certain."""
    fr = _frontier_conditions(cert, frontier)
    sens = (frontier or {}).get("sensitivity") if fr is not None else None
    items = []
    names = list(dict.fromkeys(_SAME_KNOBS.get(n, n) for n in names))
    for n in names:
        title = _ROOM.get(n, (_title(n).split(" (")[0],))[0]
        if fr and n in fr and not fr[n].get("skipped"):
            entry = fr[n]
            if entry.get("largest_certified") is None:
                low = (entry.get("bracket") or [None, None])[-1]
                items.append(f"{title}: not certified at any scale tried"
                             + (f" (down to {_percent(low)} of this disturbance)" if _finite(low) else ""))
                continue
            share = _frontier_share(n, entry).replace(f" {ROUTES.get(n, f'for {n}')}", "")
            text = f"{title}: certified {share} of this disturbance"
            if isinstance(sens, dict) and sens.get("knobs"):
                ups = _raising_knobs(n, frontier)
                text += ("; " + ", ".join(f"{k} raises it ×{r:.4g}" for r, k in ups)) if ups else \
                        "; no knob of the sensitivity study raises it"
            items.append(text)
        elif n in _KNOBS and (n not in _ROOM or _finite(cert["conditions"].get(n, {}).get("margin"))):
            items.append(f"{title}: {_KNOBS[n]}")
    return _merged(items)


def _merged(items: list[str]) -> list[str]:
    """``"A: text"`` and ``"B: text"`` as one ``"A and B: text"``."""
    by: dict[str, list[str]] = {}
    for item in items:
        title, _, text = item.partition(": ")
        by.setdefault(text, []).append(title)
    return [f"{' and '.join(titles)}: {text}" for text, titles in by.items()]


def _knob_lead(cert: dict, frontier: dict | None, names: list[str]) -> str:
    """The line above the knobs: where the numbers come from."""
    fr = _frontier_conditions(cert, frontier)
    if fr is not None and any(n in fr for n in names):
        sens = (frontier or {}).get("sensitivity")
        if isinstance(sens, dict) and sens.get("knobs"):
            tol = sens.get("rel_tol")
            within = f", each factor within about {100 * tol:g} %" if _finite(tol) else ""
            return (f"**What would raise it** (frontier.json: the largest certified share of the disturbance, and the "
                    f"one-knob changes that raise it{within}):")
        return ("**What would raise it** (frontier.json, without its sensitivity study: `deepmpc-verify frontier "
                "CONFIG` measures the knobs):")
    return ("**What would raise it** (the knobs whose direction is certain; `deepmpc-verify frontier CONFIG` measures "
            "by how much, and the others):")


def _why_blocks(cert: dict, frontier: dict | None) -> list[tuple]:
    """When not certified: which numbers decide each unmet item, and what would raise it."""
    req = cert.get("require")
    if not req or req["satisfied"]:
        return []
    names = _unmet_conditions(cert)
    said = (cert.get("guarantee") or {}).get("text", "")
    reasons = []
    for n in names:
        c = cert["conditions"].get(n) or {}
        if n == "transient" and c.get("reason") and str(c["reason"]) in said:
            continue  # the sentence of guarantee above says it
        reasons.append(_condition_reason(n, cert))
    reasons += _defect_reasons(cert)
    out: list[tuple] = [("p", "**Why not**:"), ("ul", reasons)] if reasons else []
    knobs = _knob_items(names, cert, frontier)
    if knobs:
        out += [("p", _knob_lead(cert, frontier, names)), ("ul", knobs)]
    return out


def _controller_line(cert: dict) -> str:
    others = [n for n in cert.get("controllers", {}) if n != cert["controller"]]
    also = f"; {', '.join(others)} {'is' if len(others) == 1 else 'are'} simulated for comparison" if others else ""
    return (f"Certificate for controller: **{cert['controller']}** (every verdict below is about this controller's "
            f"design{also}). Config sha256 `{cert['config_sha256'][:16]}…`.")


# --------------------------------------------------------------------------- what is proven, what is observed

def _observed_item(cert: dict) -> str | None:
    """The claims that are only observed (not certified): how often they held, and their statistical bound."""
    sim = cert.get("simulation", {})
    claims = {n: c for n, c in sim.get("claims", {}).items() if not c["certified"]}
    if not claims:
        return None
    runs, ctrl = sim.get("runs"), cert["controller"]

    def held(n, c):
        return (f"{n} held at all {c['checked']} steps checked" if not c["violated"]
                else f"{n} violated at {c['violated']} of {c['checked']} steps")

    listed = ", ".join(held(n, c) for n, c in sorted(claims.items()))
    bounds = {n: _stat_bound(c["statistical"]) for n, c in sorted(claims.items()) if c.get("statistical")}
    if len(set(bounds.values())) == 1 and len(bounds) > 1:
        stat = f"for each, P(a run of {ctrl} violates it) at most {next(iter(bounds.values()))}"
    else:
        stat = "; ".join(f"{n}: P(a run of {ctrl} violates it) at most {b}" for n, b in bounds.items())
    where = f"{runs} simulated runs per controller" if runs else "the simulation"
    return (f"**Only observed** (empirical: {where}, not a proof): {listed}"
            + (f"; {stat} (statistical, not a proof: the appendix {STAT_TITLE})" if bounds else "") + ".")


def _stat_bound(st: dict) -> str:
    from .statistics import format_percent, format_up

    upper = st["violation_probability_upper"]
    if upper is None:
        return "— (not checked on these runs)"
    return f"{format_up(upper)} at {format_percent(st['confidence'])} confidence"


# --------------------------------------------------------------------------- the frontier

FRONTIER_TITLE = "Frontier (largest certified disturbance scale, frontier.json)"
FRONTIER_HEADER = ["condition", "largest certified s", "bracket [certified, not certified]", "verdict at s = 1",
                   "margin at s = 1", "status"]


def _frontier_lines(cert: dict, frontier: dict) -> list[str]:
    out = []
    if _frontier_conditions(cert, frontier) is None:
        out.append(f"computed for another config (config_sha256 `{frontier.get('config_sha256', '')[:16]}…`, this "
                   f"certificate `{cert['config_sha256'][:16]}…`): not used above")
    meaning = frontier["scale"].get("meaning")
    if meaning:
        out.append(f"s: {meaning}; every verdict at a scale is that of certify's proof at that scale (sound sides "
                   "decide certified)")
    return out


def _frontier_rows(frontier: dict) -> list[list[str]]:
    rows = []
    for name, e in frontier["scale"]["conditions"].items():
        status = e.get("skipped") or e.get("status") or ""
        if e.get("non_monotone"):
            status += f"; verdict not monotone in s at {_fmt(e['non_monotone'])} (the frontier is conservative)"
        rows.append([name, _fmt(e["largest_certified"]), _fmt(e["bracket"]), _fmt(e.get("verdict_at_1")),
                     _fmt(e.get("margin_at_1")), status])
    return rows


def _sensitivity_table(frontier: dict) -> tuple[list[str], list[list[str]]] | None:
    """Every knob of the sensitivity study against every condition: the factor on its frontier."""
    sens = frontier.get("sensitivity")
    knobs = sens.get("knobs") if isinstance(sens, dict) else None
    if not isinstance(knobs, dict) or not knobs:
        return None
    names = [n for n, e in frontier["scale"]["conditions"].items() if not e.get("skipped")]
    header = ["knob", "change"] + [f"{n}: frontier ×" for n in names]
    rows = []
    for key, entry in knobs.items():
        if not isinstance(entry, dict):
            continue
        cells = []
        for n in names:
            part = entry.get(n)
            ratio = part.get("ratio") if isinstance(part, dict) else None
            cells.append(_fmt(ratio) if _finite(ratio) else "—")
        rows.append([key, str(entry.get("skipped") or entry.get("change", "")), *cells])
    return header, rows


def _frontier_appendix(cert: dict, frontier: dict) -> list[tuple]:
    blocks: list[tuple] = [("ul", _frontier_lines(cert, frontier)), ("table", FRONTIER_HEADER, _frontier_rows(frontier), {})]
    table = _sensitivity_table(frontier)
    if table:
        tol = (frontier.get("sensitivity") or {}).get("rel_tol")
        blocks += [("p", "The sensitivity study: each knob changed alone, every frontier searched again; the factor "
                         "is the new largest certified s over the old one"
                         + (f" (within about {100 * tol:g} %)" if _finite(tol) else "") + "."),
                   ("table", table[0], table[1], {})]
    return blocks


# --------------------------------------------------------------------------- legend

LEGEND_TITLE = "Legend"
LEGEND = [
    ("**sound**, **empirical** and the verdicts **certified**, **refuted**, **inconclusive**: under the verdicts "
     "table."),
    ("**gap**: the ratio of a constant's two sides, its conservatism (1: tight)."),
    ("**margin**: right side minus left side of a condition, on the side that decided its verdict (positive: holds); "
     "for the tube and the direct route the relative slack (room - need) / room of the tightest face (-3 means four "
     "times the room is needed)."),
    ("**—**: not available; the cell or the reason column says why (no sound value exists, a bound that does not "
     "exist, a condition decided by a proof alone)."),
    ("**defect**: a certified claim violated in simulation, or a sound side beaten by its own witness (tripwire): a "
     "bug or a false stated assumption; any defect makes certify exit 1."),
    ("**tolerance**: the slack a claim's inequality is checked with (solver and float rounding); a negative min slack "
     "within it is not a violation."),
    ("**claim**: an inequality checked at every simulated step; certified where all its premises are proven, only "
     "observed elsewhere. **statistical bound**: an upper bound on the probability that a run violates a claim, over "
     "the sampled initial states and noise (not proven, not a worst case)."),
]


# --------------------------------------------------------------------------- constants, claims, statistics


#: The soundness ledger: every sound quantity, its proof, premises and the test that guards it.
LEDGER = Path(__file__).resolve().parents[1] / "docs" / "SOUNDNESS.md"


LEDGER_TITLE = "Soundness ledger (the entries this report cites, from docs/SOUNDNESS.md)"
#: An anchor of the ledger (``<a id="c3-hat"></a>``).
_LEDGER_ANCHOR = re.compile(r'<a id="([\w-]+)"></a>')


def ledger_anchor(name: str) -> str:
    """The ledger's anchor of the constant ``name`` (``c3_hat`` -> ``c3-hat``)."""
    return name.lower().replace("_", "-")


def ledger_link(name: str) -> str | None:
    """The report's in-page link to its copy of the ledger's entry of ``name`` (``#ledger-c3-hat``), or None when
    the ledger (docs/SOUNDNESS.md) is not installed or has no such entry. The entries are embedded in the report
    (:func:`ledger_entries`), so the link works wherever the report is moved or sent."""
    anchor = ledger_anchor(name)
    return f"#ledger-{anchor}" if anchor in _ledger_index() else None


def _ledger_index() -> dict[str, str]:
    """Anchor -> the ledger's paragraph that holds it ({} without the ledger)."""
    try:
        st = LEDGER.stat()
    except OSError:
        return {}
    return _ledger_paragraphs(str(LEDGER), st.st_mtime_ns, st.st_size)


@functools.lru_cache(maxsize=4)
def _ledger_paragraphs(path: str, mtime_ns: int, size: int) -> dict[str, str]:
    try:
        text = read_guarded(Path(path), MAX_JSON_BYTES).decode("utf-8", "replace")
    except ConfigError:
        return {}
    out: dict[str, str] = {}
    for para in re.split(r"\n[ \t]*\n", text):
        for anchor in _LEDGER_ANCHOR.findall(para):
            out.setdefault(anchor, para)
    return out


def ledger_entries(names) -> list[tuple[list[str], str]]:
    """The ledger's paragraphs that ``names`` cite, each once, in the order cited: ``(anchors, text)`` with the
    anchors of the cited names that lead to it and its text (markdown, the anchor tags removed)."""
    index = _ledger_index()
    paragraphs: dict[str, list[str]] = {}
    for n in names:
        anchor = ledger_anchor(n)
        if anchor in index and anchor not in paragraphs.get(index[anchor], []):
            paragraphs.setdefault(index[anchor], []).append(anchor)
    return [(anchors, " ".join(_LEDGER_ANCHOR.sub("", para).split())) for para, anchors in paragraphs.items()]


CONSTANTS_INTRO = ("The best possible value of each constant lies between its empirical side (attained by a witness) "
                   "and its sound side (proven: an upper bound where `role` is upper, a lower bound where it is "
                   "lower); `gap` is their ratio. `proof` links to the entry of the soundness ledger, in the last "
                   "appendix.")
CONSTANT_HEADER = ["constant", "sound (proven bound)", "empirical (witness)", "paper", "gap (1: tight)",
                   "role of the sound side", "method", "proof"]


def _constant_rows(cert: dict) -> list[list[str]]:
    rows = []
    bad = set(cert.get("tripwire", {}).get("not_certifiable", []))
    for name, k in cert["constants"].items():
        sound = _fmt(k["sound"]) + (" (BREACHED)" if name in bad else "")
        if k["sound"] is None:
            sound = "—: " + _constant_reason(cert, name, "sound")
        rows.append([name, sound, _fmt(k["empirical"]), _fmt(k["paper"]), _fmt(k.get("gap")), k["role"], k["method"],
                     ledger_link(name)])
    return rows


CLAIM_HEADER = ["claim", "certified (why not)", "checked", "checked as certified", "violated", "min slack (empirical)",
                "tolerance", "status", "statement", "premises"]


def _claim_certified(c: dict) -> str:
    if c["certified"]:
        return "yes"
    failing = [p["premise"] for p in c.get("premises", []) if not p["holds"]]
    return "no: premise not proven: " + "; ".join(failing) if failing else "no: a premise is not proven"


def _claim_status(c: dict) -> str:
    if c.get("defect"):
        return "DEFECT"
    if c["violated"]:
        return "violated where not certified"
    slack = c["min_slack"]
    if _finite(slack) and slack < 0:
        return f"ok: within tolerance (min slack {_fmt(slack)} >= -tolerance)"
    return "ok" if c["checked"] else "not checked"


def _short_tolerance(tol: str | None) -> str:
    """``"1e-07 relative (max(1, |scale|))"`` as ``"1e-07 relative"`` (:func:`_claims_intro` spells it out)."""
    return tol.split(" (", 1)[0] if tol else "— (not recorded)"


def _claims_intro(cert: dict) -> str:
    """The tolerances of the claims, spelled out once."""
    tols = sorted({c["tolerance"] for c in cert.get("simulation", {}).get("claims", {}).values() if c.get("tolerance")})
    spelled = "; ".join(f"`{_short_tolerance(t)}` is {t}" for t in tols)
    return ("Each claim is an inequality checked at every simulated step of every controller, with the tolerance of "
            "its row (solver and float rounding): a slack above -tolerance is not a violation"
            + (f" ({spelled}, with scale the claim's bound, e.g. u_max)" if spelled else "") + ".")


def _claim_rows(cert: dict) -> list[list[str]]:
    claims = cert.get("simulation", {}).get("claims", {})
    rows = []
    order = sorted(claims, key=lambda n: (not claims[n].get("defect"), not claims[n]["certified"], n))
    for name in order:
        c = claims[name]
        premises = "; ".join([p["premise"] + ("" if p["holds"] else " (NOT proven)") for p in c.get("premises", [])]
                             + [f"per step: {p}" for p in c.get("step_premises", [])])
        rows.append([name, _claim_certified(c), str(c["checked"]), str(c.get("certified_steps", "—")),
                     str(c["violated"]), _fmt(c["min_slack"]), _short_tolerance(c.get("tolerance")),
                     _claim_status(c), c["statement"], premises])
    return rows


REQUIRE_TITLE = "Required for exit 0"
TRANSIENT_TITLE = "Transient (each run from t = 0 to its proven entry into S)"
TRANSIENT_HEADER = ["run", "x0", "governor sets", "proven", "entry step T",
                    "least slack of the proof (sound: X, QP rows, S)", "where the proof fails"]
#: Runs listed in the transient's table (the unproven ones first); the certificate has them all.
TRANSIENT_ROWS = 12


def _transient_blocks(cert: dict) -> list[tuple]:
    """The transient: what it proves, then one row per run (unproven runs first), with where a proof fails."""
    c, tr = cert["conditions"].get("transient"), cert.get("transient")
    if c is None or tr is None:
        return []
    lines = [f"verdict **{c['verdict']}**" + (f": {c['reason']}" if c.get("reason") else ""),
             "what it proves, per run: along the governor's plan the MPC's unconstrained law is affine in the state; "
             "the reachable set xbar_t (+) F_t of the state under every admissible disturbance stays in X, no "
             "constraint of the MPC's QP is active on it (so the affine law is the MPC), and it lies inside S at "
             "the entry step T, from where the direct route keeps the state in S",
             f"method: {tr['method']}; argument and premises: docs/DIRECT_ROUTE.md (The transient)"]
    if tr.get("governor_fallback_runs"):
        n = len(tr["governor_fallback_runs"])
        lines.append(f"the governor could not plan inside X_r, U_r from the start of {n} of {len(tr['runs'])} runs "
                     "and used X, U' (a proven transient does not need X_r)")
    runs = sorted(tr["runs"], key=lambda r: (r["proven"], r["run"]))
    rows = []
    for r in runs[:TRANSIENT_ROWS]:
        sl = r.get("min_slack") or {}
        slack = ", ".join("—" if sl.get(k) is None else _fmt(sl[k]) for k in ("state", "input", "entry"))
        rows.append([str(r["run"]), _fmt(r.get("x0")), str(r.get("governor_uses", "—")),
                     "yes" if r["proven"] else "**no**", "—" if r.get("entry_step") is None else str(r["entry_step"]),
                     slack, "" if r["proven"] else r.get("failure_text", "")])
    blocks: list[tuple] = [("ul", lines), ("table", TRANSIENT_HEADER, rows, {})]
    if len(runs) > TRANSIENT_ROWS:
        blocks.append(("p", f"{len(runs) - TRANSIENT_ROWS} more runs in certificate.json (transient.runs)."))
    return blocks
DIRECT_TITLE = "Direct invariance route (the closed loop where the MPC is linear)"
STAT_TITLE = "Statistical bounds (not proven)"
STAT_HEADER = ["claim", "controller", "runs", "violating runs", "confidence",
               "P(a run violates it) at most (statistical, not proven)"]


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
    bound = "— (not checked on these runs)" if upper is None else format_up(upper)
    return [label, ctrl, str(st["runs"]), _fmt(st["violating_runs"]), format_percent(st["confidence"]), bound]


def _stat_intro(cert: dict) -> str:
    return (f"Not proofs: exact one-sided Clopper-Pearson upper bounds, over the independent Monte Carlo runs of "
            f"{cert['controller']}, on the probability that a run violates a claim the certificate does not prove at "
            "every step it is checked at. They are statements about the sampled distribution of initial states and "
            "noise, not worst cases. Per controller: "
            "`simulation.claims.<name>.per_controller.<controller>.statistical` in certificate.json.")


def _observed_rows(cert: dict) -> list[list[str]]:
    ob = cert.get("simulation", {}).get("observed", {})
    ub = ob.get("ultimate_bounds")
    rows = []
    if ub:
        why = ub.get("not_proven")
        proven_V = _fmt(ub["certified_V"]) if ub["certified_V"] is not None else f"not proven ({why})"
        proven_x = _fmt(ub["certified_state_norm"]) if ub["certified_state_norm"] is not None else "not proven"
        rows.append([f"max V_m(x_t), t >= {ub['from_step']}", _fmt(ub["observed_V"]), proven_V, _fmt(ub["conservatism_V"])])
        rows.append([f"max |x_t|, t >= {ub['from_step']}", _fmt(ub["observed_state_norm"]), proven_x, _fmt(ub["conservatism_state_norm"])])
        w_cert = ub["certified_w_prime"]
        rows.append(["|g (u^a + h)|", _fmt(ub["observed_w_prime"]),
                     f"{_fmt(w_cert)} ({ub.get('w_prime_basis', 'proven')})" if w_cert is not None else f"not proven ({ub.get('w_prime_basis')})",
                     _fmt(w_cert / ub["observed_w_prime"] if (w_cert is not None and ub["observed_w_prime"]) else None)])
    beta = ob.get("beta")
    if beta:
        sound = cert["constants"].get("beta", {}).get("sound")
        proven = _fmt(sound) if sound is not None else "—: " + _constant_reason(cert, "beta", "sound")
        rows.append(["beta (smallest consistent with the data)", _fmt(beta["value"]), proven,
                     _fmt(sound / beta["value"]) if (sound is not None and beta["value"]) else "—"])
    return rows


def _rms(c: dict, key: str) -> str:
    if key not in c:
        return "— (not recorded)"
    return "— (not finite)" if c[key] is None else f"{c[key]:.4g} ± {_fmt(c.get(key + '_std'), 2)}"


def _tracking(sim: dict) -> bool:
    return any("rms_tracking" in c for c in sim["controllers"].values())


def _sim_header(sim: dict, tracking: bool = True) -> list[str]:
    head = ["controller", "runs", "RMS |x| (empirical)"] + (["RMS |x - x^r| (empirical)"] if tracking and _tracking(sim) else [])
    return head + ["max outside X", "max excess |u|", "max |u^a|", "retrainings", "faults"]


def _sim_rows(sim: dict, tracking: bool = True) -> list[list[str]]:
    rows = []
    for name, c in sim["controllers"].items():
        faults = []
        if c.get("diverged_runs"):
            faults.append(f"diverged in runs {c['diverged_runs']}")
        if c.get("trainer_died_runs"):
            faults.append(f"trainer died in runs {c['trainer_died_runs']} (last weights kept)")
        if c.get("qp_fallbacks"):
            faults.append(f"{c['qp_fallbacks']} QP solves by the fallback solver")
        rms = [_rms(c, "rms_state")] + ([_rms(c, "rms_tracking")] if tracking and _tracking(sim) else [])
        rows.append([name, str(c["runs"]), *rms, _fmt(c["max_state_violation"]),
                     _fmt(c["max_input_violation"]), _fmt(c["max_abs_u_a"]), str(c["retrainings_applied"]),
                     "; ".join(faults) or "none"])
    return rows


#: What the closed-loop table's numbers are.
SIM_INTRO = ("Every number here is empirical (the simulated runs): RMS over the steps of each run, mean ± standard "
             "deviation over the runs; the largest violations of X and U over every run. RMS |x| is mostly the "
             "transient the reference governor plans (x^r starts at x_0), the same for every controller")
SIM_INTRO_TRACKING = "; RMS |x - x^r| is the error of tracking that reference"


def _sim_intro(sim: dict, tracking: bool) -> str:
    comp = sim.get("comparison") or {}
    parts = []
    for key, v in comp.items():
        m = re.fullmatch(r"(\w+)_vs_(\w+)_rms_reduction", key)
        what = f"{m[1].replace('_', ' ')} against {m[2]}" if m else key.replace("_", " ")
        parts.append(f"{what} {100 * v:.1f} % lower" if _finite(v) else f"{what} not finite (a diverged run)")
    return (SIM_INTRO + (SIM_INTRO_TRACKING if tracking and _tracking(sim) else " (the tracking error is compared on "
                         "the first page)") + "." + (f" RMS |x|: {'; '.join(parts)}." if parts else ""))


#: Where the tightening's reason is printed (once); elsewhere a reference to it.
TIGHTENING_REF = "why: the tightening row of Verdicts"


def _tightening_reason(cert: dict) -> str | None:
    """The tightening's reason when the verdicts table prints it (then nothing else does)."""
    c = cert["conditions"].get("tightening")
    return c.get("reason") if c else None


def _sets_items(cert: dict) -> list[str]:
    t = cert["sets"]["tightening"]
    why = ""
    if t.get("reason"):
        why = f" ({TIGHTENING_REF})" if t["reason"] == _tightening_reason(cert) else f": {t['reason']}"
    return [f"tightening ({t['method']}, {t.get('disturbance_set')}): **{'feasible' if t['feasible'] else 'infeasible'}**"
            + why, f"the governor uses {cert['sets']['governor_uses']}"]


def _words(text: str) -> list[str]:
    return re.sub(r"[^\w\s]", " ", text.lower()).split()


def _restates(a: str, b: str) -> bool:
    """Whether note ``b`` says what note ``a`` says (most of their words, in order: e.g. the terminal cost as the
    run's choice and as the certificate's note)."""
    import difflib

    wa, wb = _words(a), _words(b)
    return min(len(wa), len(wb)) >= 8 and difflib.SequenceMatcher(None, wa, wb, autojunk=False).ratio() >= 0.7


def _choices(cert: dict, sim: dict | None, run: dict | None) -> list[str]:
    """The choices of the run and the notes of the certificate and of each controller's design, each once: a note
    that several controllers share is one line naming them, a note that restates another is left out."""
    out = list((run or {}).get("choices", []))
    out += cert.get("notes", [])
    if sim:
        for dsg in sim.get("design", {}).values():
            for note in dsg.get("notes", []):
                out.append(note)
    reason = _tightening_reason(cert)
    if reason:
        out = [note.replace(reason, TIGHTENING_REF) for note in out]
    names = set(cert.get("controllers") or {}) | set((sim or {}).get("controllers") or {})
    shared: dict[str, list[str]] = {}
    lines: list[str | tuple] = []
    for note in dict.fromkeys(out):
        who, _, text = note.partition(": ")
        if who in names and text:
            if text not in shared:
                lines.append(("shared", text))
            shared.setdefault(text, []).append(who)
        else:
            lines.append(note)
    merged = [f"{', '.join(shared[ln[1]])}: {ln[1]}" if isinstance(ln, tuple) else ln for ln in lines]
    kept: list[str] = []
    for note in merged:
        if not any(_restates(k, note) for k in kept):
            kept.append(note)
    return kept


def _defect_items(cert: dict) -> list[str]:
    """Stored summaries of certificate.json that its verdicts contradict, tripwire breaches (sound sides beaten
    by witnesses), then certified claims violated in simulation."""
    out = [f"certificate.json contradicts itself: {line} (the report follows the verdicts)"
           for line in cert.get("_inconsistent", [])]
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
                       f"{_fmt(c['min_slack'])} at {_fmt(c.get('worst'))}")
    return out


def _assumption_items(cert: dict) -> list[str]:
    out = []
    for a in cert.get("assumptions", []):
        note = " CONTRADICTED by the tool's own samples (see DEFECTS)" if a.get("contradicted_by_samples") else ""
        out.append(f"{a['name']}: {a['statement']}; used by {', '.join(a['used_by'])}.{note}")
    return out


def _direct_lines(cert: dict, sim: dict | None) -> list[str]:
    """The direct invariance route: verdict, margin, S and Z per state, when each run entered S."""
    d = cert["conditions"].get("direct_invariance")
    if d is None:
        return []
    out = [f"verdict **{d['verdict']}**" + (f", margin {_fmt(d['margin'])} (relative slack of Z in the region where "
                                             "the MPC law is linear)" if d.get("margin") is not None else "")
           + (f": {d['reason']}" if d.get("reason") else ""), "argument and premises: docs/DIRECT_ROUTE.md"]
    sets = cert["sets"].get("direct")
    if isinstance(sets, dict) and isinstance(sets.get("S"), dict) and isinstance(sets.get("Z"), dict):
        S, Z = sets["S"], sets["Z"]
        width = max((len(v) for v in (S.get("support_plus_e_upper"), S.get("support_minus_e_upper"),
                                      Z.get("h_Z_plus_e_upper"), Z.get("h_Z_minus_e_upper")) if isinstance(v, list)),
                    default=0)
        names = (sim or {}).get("meta", {}).get("states") or [f"x{i + 1}" for i in range(width)]
        for i, n in enumerate(names):
            out.append(f"{n}: S within [-{_fmt(_at(S, 'support_minus_e_upper', i))}, "
                       f"{_fmt(_at(S, 'support_plus_e_upper', i))}], ultimate bound Z within "
                       f"[-{_fmt(_at(Z, 'h_Z_minus_e_upper', i))}, {_fmt(_at(Z, 'h_Z_plus_e_upper', i))}]")
    entry = cert.get("simulation", {}).get("direct_invariance")
    if entry:
        times = [t for t in entry.get("first_entry") or [] if _finite(t)]
        out.append(f"{entry['entered_runs']} of {entry['runs']} runs of {entry['controller']} entered S"
                   + (f" (first at t = {min(times)}, last at t = {max(times)})" if times else ""))
    return out


def _at(entry: dict, key: str, i: int):
    """``entry[key][i]``, or None when the certificate does not hold it (null, empty, too short)."""
    v = entry.get(key)
    return v[i] if isinstance(v, list) and i < len(v) else None


# --------------------------------------------------------------------------- the document

#: The figures of the appendix, in the report's order.
FIGURES = (("fig_states", "The paper's figure"), ("fig_phase", "Phase plane"), ("fig_value", "Value function"),
           ("fig_inputs", "Inputs and adaptive inputs"), ("fig_learned", "Learned uncertainty"))
#: Where the appendix starts: everything below it is in collapsible sections (``<details>`` in HTML).
APPENDIX_TITLE = "Appendix"
FRONTIER_FIGURE = "Frontier: the margin of each condition against the disturbance scale s"


def _section(title: str, *blocks) -> list[tuple]:
    return [("h2", title), *blocks]


def _appendix(title: str, *blocks) -> list[tuple]:
    """One collapsible section of the appendix (nothing when it has no blocks)."""
    return [("appendix", title, [b for b in blocks if b])] if any(blocks) else []


def _as_appendix(section: list[tuple]) -> list[tuple]:
    """A section made by :func:`_section` (``("h2", title), blocks...``) as one section of the appendix."""
    if not section or section[0][0] != "h2":
        return [("appendix", "", list(section))] if section else []
    return _appendix(section[0][1], *section[1:])


def _frontier_top(cert: dict, frontier: dict | None, figure: tuple | None) -> list[tuple]:
    """How far from the edge: frontier.json's largest certified share of the disturbance, per route (unless the
    knobs above said it), and its figure."""
    if frontier is None:
        return []
    fr = _frontier_conditions(cert, frontier)
    if fr is None:
        return [("p", "**Frontier**: the frontier.json in this folder is of another config (its config_sha256 "
                      "differs): not used.")]
    said = {n for n in _unmet_conditions(cert) if n in fr} if not (cert.get("require") or {}).get("satisfied") else set()
    rest = [n for n in fr if n not in said]
    shares = f": certified {_frontier_shares(fr, rest)}" if rest else ""
    lead = "for the other conditions" if said and rest else ""
    out = [("p", f"**Frontier** (frontier.json; s = 1 is this design's disturbance{', ' + lead if lead else ''})"
                 f"{shares}{'.' if shares else ': the margin of each condition against s.'}")]
    return out + ([figure] if figure else [])


def _ablation_of(sim: dict | None, arrays: dict | None) -> dict | None:
    """``simulation.json``'s ablation when available; for older results (without one) the same measures from the
    saved trajectories (:func:`deepmpc_verify.ablation.ablation`), when they hold the reference x^r."""
    ab = (sim or {}).get("ablation")
    if isinstance(ab, dict):
        return ab if ab.get("available") else None
    if not sim or not arrays or any("x_ref" not in a for a in arrays.values()):
        return None
    from .ablation import ablation

    try:
        runs = {n: [{"x": a["x"][r], "x_ref": a["x_ref"][r]} for r in range(a["x"].shape[0])] for n, a in arrays.items()}
        steps = min(int(a["x_ref"].shape[1]) for a in arrays.values())
        return ablation(runs, list(sim["meta"].get("switch_instants") or []), steps)
    except (IndexError, ValueError, TypeError, AttributeError):
        return None


#: The order of the controllers in the comparison: the baseline first.
_CONTROLLER_ORDER = ("tube", "shallow", "deep_frozen", "deep")


def _pct_of(d: dict) -> str:
    rel = d.get("relative")
    return f"{100 * rel:+.1f} %" if _finite(rel) else "—"


def _comparison_table(ab: dict, metric: str, label: str) -> tuple[list[str], list[list[str]]]:
    """Per controller the mean of ``metric`` over the runs, then the paired differences, with their intervals."""
    from .figures import LABELS

    level = ab.get("level")
    pct = f"{100 * level:g} %" if _finite(level) else "the"
    ctrls = ab.get("controllers") or {}
    order = sorted(ctrls, key=lambda n: _CONTROLLER_ORDER.index(n) if n in _CONTROLLER_ORDER else len(_CONTROLLER_ORDER))
    header = ["controller, or paired difference (run by run)", f"{label} (empirical, mean over {_fmt(ab.get('runs'))} runs)",
              f"{pct} CI", "difference relative to the second"]
    rows = [[LABELS.get(n, n), _fmt((ctrls[n].get(metric) or {}).get("mean")), _ci_cell(ctrls[n].get(metric)), ""]
            for n in order if ctrls[n].get(metric)]
    for d in ab.get("differences") or []:
        if d.get("metric") == metric:
            rows.append([f"{LABELS.get(d['a'], d['a'])} − {LABELS.get(d['b'], d['b'])}", _fmt(d.get("mean")),
                         _ci_cell(d), _pct_of(d)])
    return header, rows


#: How the reading names the controllers.
_CONTROLLER_PHRASES = {"deep_frozen": "deep MPC with frozen features"}


def _comparison_reading(ab: dict, controller: str) -> str | None:
    """One sentence: whether the certified controller tracks better or worse than each other one, where the paired
    interval excludes 0 (the numbers are in the table above it)."""
    from .figures import LABELS

    diffs = [d for d in ab.get("differences") or [] if d.get("metric") == "rms_tracking" and d.get("a") == controller]
    if not diffs:
        return None
    name = lambda n: _CONTROLLER_PHRASES.get(n, LABELS.get(n, n))  # noqa: E731
    better = [name(d["b"]) for d in diffs if d.get("excludes_zero") and _finite(d.get("mean")) and d["mean"] < 0]
    worse = [name(d["b"]) for d in diffs if d.get("excludes_zero") and _finite(d.get("mean")) and d["mean"] > 0]
    none = [name(d["b"]) for d in diffs if name(d["b"]) not in better + worse]
    level = ab.get("level")
    pct = f"{100 * level:g} %" if _finite(level) else "the"
    parts = ([f"better than {_and(better)}"] if better else []) + ([f"worse than {_and(worse)}"] if worse else [])
    text = f"{name(controller)[0].upper()}{name(controller)[1:]} tracks the reference " + " and ".join(parts) \
        + f" (each paired {pct} CI excludes 0)" if parts else ""
    if none:
        text += ("; " if text else "") + f"no difference from {_and(none)} is shown (the {pct} CI contains 0)"
    return text[0].upper() + text[1:] + "."


def _and(names: list[str]) -> str:
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def _comparison_blocks(ab: dict | None, cert: dict) -> list[tuple]:
    """Does the network help: the tracking error of every controller and the paired differences, on the first page."""
    if not ab or len(ab.get("controllers") or {}) < 2:
        return []
    header, rows = _comparison_table(ab, "rms_tracking", "RMS tracking error |x - x^r|")
    reading = _comparison_reading(ab, cert["controller"])
    count = (ab.get("episodes") or {}).get("count")
    over = f"the last of its {count} episodes (every episode: the appendix)" if count else "each run"
    return ([("p", f"**Does the network help?** RMS over {over} of the error of tracking the governor's reference, "
                   "|x_t - x^r_t| (RMS |x| is mostly the governor's planned transient, the same for every controller)."),
             ("table", header, rows, {})] + ([("p", reading)] if reading else []))


ABLATION_TITLE = "Ablation: does the learned network help?"


def _ablation_intro(ab: dict) -> str:
    from .figures import LABELS

    level = ab.get("level")
    pct = f"{100 * level:g} %" if isinstance(level, (int, float)) else "the"
    ctrls = ab.get("controllers") or {}
    others = [("deep MPC with frozen features (its hidden layers never retrained: the random initial features kept)"
               if n == "deep_frozen" else LABELS.get(n, n)) for n in ctrls if n != "deep"]
    against = " and ".join([", ".join(others[:-1]), others[-1]]) if len(others) > 1 else "".join(others)
    out = f"Deep MPC against {against or 'nothing else'}, over {_fmt(ab.get('runs'))} runs"
    if ab.get("paired"):
        out += ", paired by run (run r of every controller sees the same noise"
        out += (", and deep MPC with frozen features starts from run r's initial network of deep MPC)"
                if "deep_frozen" in ctrls else ")")
    out += f"; {pct} confidence intervals of the mean over the runs."
    metrics = {k: v for k, v in (ab.get("metrics") or {}).items() if v}
    if metrics:
        out += " " + "; ".join(f"`{k}`: {v}" for k, v in metrics.items()) + "."
    if ab.get("switches"):
        out += (f" Switches of the uncertainty at t = {', '.join(_fmt(t) for t in ab['switches'])}"
                + (f", window {_fmt(ab['window'])} steps." if ab.get("window") is not None else "."))
    retrained = [n for n, c in ctrls.items() if c.get("retraining")]
    kept = [n for n, c in ctrls.items() if c.get("retraining") is False]
    if retrained or kept:
        out += f" Hidden layers retrained: {', '.join(retrained) or 'none'}; never retrained: {', '.join(kept) or 'none'}."
    return out + " The RMS tracking error over the whole run is compared on the first page; here the rest."


def _ci_cell(m: dict | None) -> str:
    ci = (m or {}).get("ci")
    return "—" if not ci else f"[{_fmt(ci[0])}, {_fmt(ci[1])}]"


def _runs_table(ab: dict) -> tuple[list[str], list[list[str]]]:
    """Per controller: the runs used, the diverged runs, whether its hidden layers are retrained."""
    from .figures import LABELS

    header = ["controller", "runs used", "diverged runs (left out)", "hidden layers retrained"]
    rows = [[LABELS.get(n, n), _fmt(c.get("runs_used")), ", ".join(map(str, c.get("diverged_runs") or [])) or "none",
             "—" if n == "tube" else _fmt(c.get("retraining"))]
            for n, c in (ab.get("controllers") or {}).items()]
    return header, rows


def _episode_blocks(ab: dict) -> list[tuple]:
    from .figures import LABELS

    ep = ab.get("episodes") or {}
    per = ep.get("rms_tracking") or {}
    if not per:
        return []
    count = ep.get("count") or max(len(v) for v in per.values())
    header = ["controller"] + [f"episode {k + 1} (empirical)" for k in range(count)]
    rows = [[LABELS.get(n, n)] + [_fmt(v[k]) if k < len(v) else "—" for k in range(count)] for n, v in per.items()]
    return [("p", f"RMS tracking error |x - x^r| per episode ({count} episodes per run), mean over the runs: does "
                  "a controller keep what it learned from one episode to the next?"),
            ("table", header, rows, {})]


def _ablation_blocks(sim: dict | None, ab: dict | None) -> list[tuple]:
    """The ablation's detail (what the first page does not show): the tracking after the switches, the runs used,
    the episodes; or why it is not available."""
    stored = (sim or {}).get("ablation")
    if isinstance(stored, dict) and not stored.get("available"):
        return _appendix(ABLATION_TITLE, ("p", f"Not available: {stored.get('reason') or 'no reason recorded'}."))
    if not ab:
        return []
    blocks: list[tuple] = [("p", _ablation_intro(ab))]
    if any((c or {}).get("switch_tracking") for c in (ab.get("controllers") or {}).values()):
        header, rows = _comparison_table(ab, "switch_tracking", "RMS tracking error after the switches")
        blocks.append(("table", header, rows, {}))
    header, rows = _runs_table(ab)
    blocks.append(("table", header, rows, {}))
    return _appendix(ABLATION_TITLE, *blocks, *_episode_blocks(ab))


TRAINING_TITLE = "Training of the hidden layers"
#: What the training section's numbers are.
TRAINING_INTRO = (
    "At each retraining the hidden layers are trained on the buffer's samples D_k (part of them held out) with the "
    "output layer frozen to -K, as in the paper. `loss before` / `loss after`: the training loss before and after; "
    "`floor`: the leave-one-out loss of a flexible smooth fit of the labels as a function of x (kernel ridge), what a "
    "function of the state could learn at all; `reachable floor`: the same with its predictions clipped to the range "
    "the frozen output layer can produce. `gap closed` = (before - after) / (before - floor), `reachable gap closed` "
    "= (before - after) / (before - reachable floor), `most that can be closed` = (before - reachable floor) / "
    "(before - floor); a retraining whose denominator is <= 0 (nothing left to learn) is left out of that median "
    "and counted. Medians over every retraining with the values recorded, whatever its status. Every number here is "
    "empirical (the simulated runs' retrainings).")


def _gap_cell(f: dict) -> str:
    if f["median"] is None:
        return "— (not recorded)" if not f["left_out"] else f"— ({f['left_out']} left out: gap <= 0)"
    left = f"; {f['left_out']} left out: gap <= 0" if f["left_out"] else ""
    return f"{100 * f['median']:.1f} % ({f['events']} retrainings{left})"


def _training_rows(c: dict) -> list[list[str]]:
    tr, ho = c["training"], c["held_out"]
    status = ", ".join(f"{k} {v}" for k, v in sorted(c["status"].items(), key=lambda kv: (kv[0] != "applied", kv[0])))
    rows = [["retrainings", f"{c['retrainings']} over {c['runs']} runs ({status or 'none'})", ""],
            ["median samples", _fmt(c["n_train"]), _fmt(c["n_held"])]]
    for key, label in (("loss_before", "median loss before retraining"), ("loss_after", "median loss after retraining"),
                       ("loss_floor", "median floor (smooth function of x)"),
                       ("loss_floor_reachable", "median reachable floor (output layer frozen)")):
        rows.append([label, _fmt(tr[key]), _fmt(ho[key])])
    for key, label in (("gap_closed", "median gap closed"), ("reachable_gap_closed", "median reachable gap closed"),
                       ("reachable_share", "median most that can be closed")):
        rows.append([label, _gap_cell(tr[key]), _gap_cell(ho[key])])
    rows += [["median epochs", _fmt(c["epochs"]), ""], ["median seconds per retraining", _fmt(c["seconds"]), ""]]
    return rows


def _training_blocks(run: dict | None, figs: dict[str, Path]) -> list[tuple]:
    """Per learning controller: what the retrainings of the hidden layers learned, against the two floors."""
    from .figures import LABELS, training_summary

    events = (run or {}).get("training_events")
    if not events:
        return []
    summary = training_summary(events)["controllers"]
    blocks: list[tuple] = [("p", TRAINING_INTRO)]
    idle = [LABELS.get(n, n) for n, c in summary.items() if not c["retrainings"]]
    for name, c in summary.items():
        if not c["retrainings"]:
            continue
        blocks += [("p", f"**{LABELS.get(name, name)}**: {c['reading']}."),
                   ("table", ["quantity", "training samples", "held-out samples"],
                    _training_rows(c), {})]
    if idle:
        blocks.append(("p", f"No retraining recorded for {', '.join(idle)}."))
    if "fig_training" in figs:
        blocks.append(("img", TRAINING_TITLE, figs["fig_training"]))
    return _section(TRAINING_TITLE, *blocks)


def _verdict_blocks(cert: dict) -> list[tuple]:
    """The one table of verdicts, what its sides are, and what is only observed."""
    direct = "direct_invariance" in cert["conditions"]
    out = _section(VERDICTS_TITLE, ("p", _controller_line(cert)),
                   ("table", VERDICT_HEADER, _verdict_rows(cert, direct), {"verdict_col": 1}), ("p", VERDICTS_KEY))
    observed = _observed_item(cert)
    return out + ([("p", observed)] if observed else [])


def _appendix_blocks(cert: dict, sim: dict | None, run: dict | None, frontier: dict | None, ab: dict | None,
                     figs: dict[str, Path], tracked_above: bool, figures_off: bool = False) -> list[tuple]:
    """Everything else, one collapsible section each (``figures_off``: a note that no figures were drawn)."""
    out: list[tuple] = []
    req = _require_lines(cert)
    out += _appendix(REQUIRE_TITLE, ("ul", req) if req else None)
    assumed = _assumption_items(cert)
    out += _appendix("Assumptions (stated in the config, not proven)", ("ul", assumed) if assumed else None)
    direct = _direct_lines(cert, sim)
    out += _appendix(DIRECT_TITLE, ("ul", direct) if direct else None)
    out += _appendix(TRANSIENT_TITLE, *_transient_blocks(cert))
    if frontier:
        out += _appendix(FRONTIER_TITLE, *_frontier_appendix(cert, frontier))
    statements = _statement_rows(cert)
    out += _appendix(CONDITIONS_TITLE, ("table", ["condition", "statement"], statements, {}) if statements else None)
    out += _appendix("Constants", ("p", CONSTANTS_INTRO), ("table", CONSTANT_HEADER, _constant_rows(cert), {"link_col": 7}))
    out += _appendix("Sets", ("ul", _sets_items(cert)))
    if cert.get("simulation", {}).get("claims"):
        out += _appendix("Claims along the trajectories", ("p", _claims_intro(cert)),
                         ("table", CLAIM_HEADER, _claim_rows(cert), {}))
    stats = _stat_rows(cert)
    if stats:
        out += _appendix(STAT_TITLE, ("p", _stat_intro(cert)), ("table", STAT_HEADER, stats, {}))
    ob = _observed_rows(cert)
    if ob:
        out += _appendix("Observed against certified",
                         ("table", ["quantity", "observed (empirical)", "proven (sound)", "conservatism (proven / observed)"],
                          ob, {}))
    if sim:
        tracking = not tracked_above
        out += _appendix("Closed loop", ("p", _sim_intro(sim, tracking)),
                         ("table", _sim_header(sim, tracking), _sim_rows(sim, tracking), {}))
    out += _ablation_blocks(sim, ab)
    out += _as_appendix(_training_blocks(run, figs))
    for key, title in FIGURES:
        if key in figs:
            out += _appendix(title, ("img", title, figs[key]))
    if figures_off:
        out += _appendix("Figures", ("p", FIGURES_OFF))
    out += _appendix(LEGEND_TITLE, ("ul", LEGEND))
    choices = _choices(cert, sim, run)
    out += _appendix("Choices made where the paper is silent", ("ul", choices) if choices else None)
    entries = ledger_entries(cert["constants"])
    if entries:
        out += _appendix(LEDGER_TITLE, ("p", LEDGER_INTRO), *(("ledger", anchors, text) for anchors, text in entries))
    return [("part", APPENDIX_TITLE)] + out if out else []


FIGURES_OFF = ("No figures were drawn: DEEPMPC_FIGURES=0 was set when this report was written. Unset it and run "
               "`deepmpc-verify report` on this folder to draw them from the saved files.")


LEDGER_INTRO = ("How each sound side is proven, its premises and the tests that guard it: the entries of the "
                "project's soundness ledger (docs/SOUNDNESS.md) that the constants cite, copied here.")


def _frontier_figure(res: dict, figs: dict[str, Path]) -> tuple | None:
    """The frontier's figure: frontier.png of the folder (as read), else the one the report drew from frontier.json."""
    if res.get("frontier_png") is not None:
        return ("img", FRONTIER_FIGURE, Path("frontier.png"), res["frontier_png"])
    if "fig_frontier" in figs:
        return ("img", FRONTIER_FIGURE, figs["fig_frontier"])
    return None


def report_blocks(res: dict, figs: dict[str, Path]) -> list[tuple]:
    """The report as blocks, rendered by :func:`markdown` and :func:`html_report`.

    First the page a reviewer reads: the title (``h1``), the verdict as a banner (``("banner", state, text)``,
    :func:`banner_state`), the sentence of guarantee, the defects, why not and what would raise it, the frontier
    and its figure, the comparison of the controllers' tracking error; then the one table of verdicts; then
    ``("part", "Appendix")`` and the rest, each section ``("appendix", title, blocks)`` (collapsible in HTML).
    Other blocks: ``("h1"|"h2"|"p", text)``, ``("ul", items)``, ``("table", header, rows, opts)``,
    ``("defects", items)``, ``("img", title, path[, png bytes])``, ``("ledger", anchors, text)``.
    """
    sim, run, frontier = res["sim"], res["run"], res.get("frontier")
    cert = {**_assessed(res["cert"], sim, res.get("arrays")), "_provenance": res.get("provenance")}
    ab = _ablation_of(sim, res.get("arrays"))
    out: list[tuple] = [("h1", f"Design report: {cert['name']}"), ("banner", banner_state(cert), _headline(cert))]
    if cert.get("_provenance"):
        out.append(("p", cert["_provenance"]))
    if cert.get("guarantee"):
        out.append(("p", f"**Guarantee**: {cert['guarantee']['text']}"))
    items = _defect_items(cert)
    if items:
        out.append(("defects", items))
    out += _why_blocks(cert, frontier)
    out += _frontier_top(cert, frontier, _frontier_figure(res, figs) if _frontier_conditions(cert, frontier) else None)
    comparison = _comparison_blocks(ab, cert)
    out += comparison + _verdict_blocks(cert)
    return out + _appendix_blocks(cert, sim, run, frontier, ab, figs, tracked_above=bool(comparison),
                                  figures_off=bool(res.get("figures_off")))


def _md_cell(s) -> str:
    return paper_names(str(s)).replace("|", "\\|").replace("\n", " ")


def _md_table(header: list[str], rows: list[list[str]], link_col: int | None = None) -> str:
    out = ["| " + " | ".join(_md_cell(h) for h in header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join((f"[ledger]({c})" if c else "—") if i == link_col else _md_cell(c) for i, c in enumerate(r))
            + " |" for r in rows]
    return "\n".join(out)


def _anchors(anchors: list[str]) -> str:
    return "".join(f'<a id="ledger-{html.escape(a, quote=True)}"></a>' for a in anchors)


def _md_block(b: tuple) -> str:
    kind = b[0]
    if kind == "h1":
        return f"# {paper_names(b[1])}"
    if kind == "part":
        return f"# {paper_names(b[1])}"
    if kind == "h2":
        return f"## {paper_names(b[1])}"
    if kind in ("p", "banner"):
        return paper_names(b[-1])
    if kind == "ul":
        return "\n".join(f"- {paper_names(i)}" for i in b[1])
    if kind == "defects":
        return "## DEFECTS\n\n" + "\n".join(f"- {paper_names(i)}" for i in b[1])
    if kind == "img":
        return f"![{b[1]}]({b[2].name})"
    if kind == "appendix":
        return "\n\n".join([f"## {paper_names(b[1])}"] + [_md_block(x) for x in b[2]])
    if kind == "ledger":
        return f"{_anchors(b[1])}{paper_names(b[2])}"
    return _md_table(b[1], b[2], b[3].get("link_col"))


def markdown(res: dict, figs: dict[str, Path]) -> str:
    """``report.md``: the blocks of :func:`report_blocks`, every text through :func:`paper_names`; the appendix
    starts at the heading ``# Appendix``."""
    return "\n\n".join(_md_block(b) for b in report_blocks(res, figs)) + "\n"


#: A number in a text: kept on one line in HTML (``1.000e-06`` never wraps after its ``-``).
_NUMBER = re.compile(r"(?<![\w.#&])(?:-?\d+(?:\.\d+)?(?:e[-+]?\d+)?(?:x(?!\w)| ?%)?|-inf)(?!\w|\.\d)")


def _numbers(escaped: str) -> str:
    return _NUMBER.sub(lambda m: f'<span class="num">{m.group(0)}</span>', escaped)


def _h(text) -> str:
    """Plain text as HTML: the paper's names, escaped, numbers unbreakable."""
    return _numbers(html.escape(paper_names(str(text))))


def _inline_html(line: str) -> str:
    """A line of the markdown report in HTML: escaped, ``**bold**`` as ``<b>``, backticks as ``<code>``."""
    esc = html.escape(paper_names(line))
    while esc.count("**") >= 2:
        esc = esc.replace("**", "<b>", 1).replace("**", "</b>", 1)
    while esc.count("`") >= 2:
        esc = esc.replace("`", "<code>", 1).replace("`", "</code>", 1)
    return _numbers(esc)


def _html_table(header: list[str], rows: list[list[str]], verdict_col: int | None = None, link_col: int | None = None) -> str:
    out = ["<table><thead><tr>" + "".join(f"<th>{_h(h)}</th>" for h in header) + "</tr></thead><tbody>"]
    for r in rows:
        cells = []
        for i, c in enumerate(r):
            text = _h(c)
            if i == verdict_col and c in VERDICT_COLORS:
                text = f'<span class="badge" style="background:{VERDICT_COLORS[c]}">{text}</span>'
            if c == "DEFECT":
                text = f'<span class="badge" style="background:#cf222e">{text}</span>'
            if i == link_col:
                text = f'<a href="{html.escape(str(c), quote=True)}">ledger</a>' if c else "—"
            cells.append(f"<td>{text}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</tbody></table>")
    return "\n".join(out)


CSS = """
body{font-family:-apple-system,Segoe UI,Helvetica,Arial,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#1f2328;line-height:1.45}
h1{font-size:1.6em}h2{font-size:1.25em;margin-top:1.8em;border-bottom:1px solid #d0d7de;padding-bottom:.2em}
.banner{color:#fff;border-radius:6px;padding:.7em 1em;margin:.6em 0 1em;font-size:1.1em}
.banner-certified{background:#1a7f37}.banner-refuted{background:#cf222e}.banner-inconclusive{background:#9a6700}
.banner-not-judged{background:#57606a}
table{border-collapse:collapse;font-size:.82em;width:100%;margin:.5em 0}th,td{border:1px solid #d0d7de;padding:3px 6px;vertical-align:top;text-align:left;overflow-wrap:anywhere}
th{background:#f6f8fa}.badge{color:#fff;border-radius:4px;padding:1px 6px;font-weight:600;white-space:nowrap}
img{max-width:100%;height:auto;border:1px solid #d0d7de;margin:.4em 0}.defect{background:#ffebe9;border:2px solid #cf222e;padding:.6em 1em}
code{background:#f6f8fa;padding:0 3px;overflow-wrap:anywhere}.num{white-space:nowrap}
h1.appendix{font-size:1.3em;margin-top:2.5em;border-top:3px solid #d0d7de;padding-top:.6em}
details{border-bottom:1px solid #d0d7de;padding:.1em 0}details>summary{cursor:pointer;list-style-position:outside}
details>summary h2{display:inline;border:0;font-size:1.1em;margin:0}details[open]>summary{margin-bottom:.5em}
.ledger{margin:.6em 0;padding:.4em .8em;background:#f6f8fa;border-left:3px solid #d0d7de}.ledger:target{border-left-color:#0969da}
"""


def _slug(title: str) -> str:
    return "appendix-" + (re.sub(r"[^a-z0-9]+", "-", title.lower()).strip("-") or "section")


def _html_block(b: tuple) -> str:
    kind = b[0]
    if kind in ("h1", "h2"):
        return f"<{kind}>{_h(b[1])}</{kind}>"
    if kind == "part":
        return f"<h1 class='appendix' id='appendix'>{_h(b[1])}</h1>"
    if kind == "banner":
        return f"<div class='banner banner-{b[1]}' role='status'>{_inline_html(b[2])}</div>"
    if kind == "p":
        return f"<p>{_inline_html(b[1])}</p>"
    if kind == "ul":
        return "<ul>" + "".join(f"<li>{_inline_html(i)}</li>" for i in b[1]) + "</ul>"
    if kind == "defects":
        return "<div class='defect'><h2>DEFECTS</h2><ul>" + "".join(f"<li>{_h(i)}</li>" for i in b[1]) + "</ul></div>"
    if kind == "img":
        data = base64.b64encode(b[3] if len(b) > 3 else b[2].read_bytes()).decode()
        return f"<img alt='{html.escape(b[1], quote=True)}' src='data:image/png;base64,{data}'>"
    if kind == "appendix":
        inner = "\n".join(_html_block(x) for x in b[2])
        return f"<details id='{_slug(b[1])}'><summary><h2>{_h(b[1])}</h2></summary>\n{inner}\n</details>"
    if kind == "ledger":
        return f"<div class='ledger'>{_anchors(b[1])}{_inline_html(b[2])}</div>"
    return _html_table(b[1], b[2], b[3].get("verdict_col"), b[3].get("link_col"))


def html_report(res: dict, figs: dict[str, Path]) -> str:
    """``report.html``, self-contained (figures inline, links only inside the page): the same blocks as
    :func:`markdown`, the appendix in collapsible ``<details>`` sections."""
    title = html.escape(f"Design report: {res['cert']['name']}")
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
             "<meta name='viewport' content='width=device-width, initial-scale=1'>"
             f"<title>{title}</title><style>{CSS}</style></head><body>"]
    parts += [_html_block(b) for b in report_blocks(res, figs)]
    parts.append("</body></html>")
    return "\n".join(parts)


def render(directory: Path, *, res: dict | None = None, provenance: str | None = None) -> tuple[Path, Path]:
    """Draw the figures and write ``report.md`` and ``report.html`` from the files of ``directory``.

    Everything is drawn in a temporary folder first, so a failure leaves the folder as it was. No manifest
    check: ``certify`` calls it after writing its files and before it writes ``manifest.json``;
    ``report DIR`` goes through :func:`rerender`, which checks. ``res`` (:func:`load_results` of
    ``directory``) spares a second read; ``provenance`` is a line the report prints under its headline.
    """
    d = Path(directory)
    res = load_results(d) if res is None else res
    if res["cert"] is None:
        raise ConfigError(f"{directory}: no certificate.json (run certify first)")
    res = {**res, "provenance": provenance, "figures_off": not figures_wanted()}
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
    """``deepmpc-verify report DIR``: the files read (:func:`load_results`), checked to be one job's
    (:func:`check_generation`: a mixed folder, or one without a manifest whose files cannot be tied together,
    is refused), then :func:`render`. Every refusal is a ``ConfigError`` naming its files (exit 2). The
    manifest is not touched: it records the data files, not the report."""
    d = Path(directory)
    try:
        res = load_results(d)
        if res["cert"] is None:
            raise ConfigError(f"{directory}: no certificate.json (run certify first)")
        note = check_generation(d, res)
        render(d, res=res, provenance=note)
    except ConfigError:
        raise
    except _RENDER_ERRORS as exc:
        names = ", ".join(n for n in ("certificate.json", "simulation.json", "trajectories.npz")
                          if (Path(directory) / n).exists())
        raise ConfigError(f"{directory}: the saved results ({names}) do not fit together or lack what the report "
                          f"draws ({type(exc).__name__}: {exc})") from exc
