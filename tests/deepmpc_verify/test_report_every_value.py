"""Every absent, empty, infinite or degenerate set and number renders (class 9).

Not the shipped examples: one real results folder (a short certify of wing-rock-small, whose
certificate has every set the phase plane draws: X_r, Z, X_f, X_c, X_c_bar, the direct route's
S and Z, the transient's boxes), then variants of what the report reads, each written to the
folder's files and rendered:

- every set entry at once (``sets.*``, ``sets.direct.*``, ``transient.tube``) as null, ``{}``,
  its numbers NaN, infinite, null or zero (a point, a zero-radius ellipsoid, a zero matrix),
  flat (a segment, a singular ellipsoid matrix), empty (infeasible inequalities, a negative
  level), with the constants and the simulation's numbers the same way (NaN, infinite, null, zero,
  negative): :func:`reporting.render`
  writes the report (the real figures);
- every leaf of :data:`reporting.CERT_SPEC` and :data:`reporting.SIM_SPEC` at each value its type
  can take (null, NaN, infinite, zero, negative, empty): the report renders, or the loader refuses
  it with a ``ConfigError`` naming the file where the spec forbids it; never another exception;
- a one-state design; the nonlinear design whose Lipschitz tube is not contractive (radius
  infinite), end to end through the real CLI: certify exits 1 (not 3) with its report, and
  ``report DIR`` redraws the same report.

The slow test does each set entry alone, each leaf of it, with the phase plane and value figures.
"""

from __future__ import annotations

import copy
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

import deepmpc_verify as dv
from deepmpc_verify import figures, reporting
from deepmpc_verify.cli import main
from deepmpc_verify.config import ConfigError
from tests.conftest import EXAMPLES

#: The report's own figures are drawn here (the other tests run with DEEPMPC_FIGURES=0: tests/conftest.py).
DRAWS_FIGURES = True

NAN, INF = float("nan"), float("inf")
BIN = Path(sys.executable).with_name("deepmpc-verify")
CLI = [str(BIN)] if BIN.exists() else [sys.executable, "-m", "deepmpc_verify.cli"]


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("every-value")
    cfg = yaml.safe_load((EXAMPLES / "wing-rock-small.yaml").read_text())
    cfg["simulation"].update(steps=100, controllers=["deep"])
    out = tmp / "base"
    dv.certify(cfg, runs=1, workers=1, out=out)
    return out


@pytest.fixture(scope="module")
def base(folder) -> dict:
    res = reporting.load_results(folder)
    sets = res["cert"]["sets"]
    # The shipped certificate has what the phase plane draws, so every variant below changes something drawn.
    assert {"X_r", "Z", "X_f", "X_c", "X_c_bar", "direct"} <= set(sets) and {"S", "Z"} <= set(sets["direct"])
    assert res["cert"]["transient"]["tube"]
    return res


def _write(d: Path, name: str, data: dict) -> None:
    (d / name).write_text(json.dumps(data))  # NaN and Infinity as JSON's extensions, as a hand edit would


def _numbers(v, f):
    """``v`` with every number (not a boolean) replaced by ``f(x)``."""
    if isinstance(v, dict):
        return {k: _numbers(x, f) for k, x in v.items()}
    if isinstance(v, list):
        return [_numbers(x, f) for x in v]
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return f(v)
    return v


def _flat_polytope(e: dict) -> dict:
    """A polytope flattened to the segment ``|x_1| <= w``, ``x_2 = ... = 0`` (b the segment's support)."""
    A = np.asarray(e["A"], float)
    w = 0.5 * float(np.max(np.abs(e["b"]))) if e.get("b") else 0.1
    out = {**e, "b": (np.abs(A[:, 0]) * w).tolist()}
    if "vertices" in e:
        out["vertices"] = [[-w, 0.0], [w, 0.0]]
    return out


def _singular(m) -> list:
    """A PSD matrix made singular: its last row and column zeroed (an ellipsoid unbounded along the last state)."""
    M = np.array(m, float)
    M[-1, :] = 0.0
    M[:, -1] = 0.0
    return M.tolist()


def _flat(key: str, e):
    if not isinstance(e, dict):
        return e
    if key in ("X_r", "Z", "S", "Z_direct"):
        return _flat_polytope(e)
    out = dict(e)
    for m in ("Q_f", "outer_ellipsoid"):
        if m in out:
            out[m] = _singular(out[m])
    if "boundary" in out:
        out["boundary"] = [[p[0], 0.0] for p in out["boundary"]]
    if "half_widths" in out:
        out["half_widths"] = [[h[0]] + [0.0] * (len(h) - 1) for h in out["half_widths"]]
    return out


def _empty(key: str, e):
    """Infeasible inequalities (b < 0 on every face), a negative level: the empty set."""
    if not isinstance(e, dict):
        return e
    out = dict(e)
    if "b" in out:
        out["b"] = [-1.0] * len(out["b"])
        out.pop("vertices", None)
    for lv in ("alpha", "level"):
        if lv in out:
            out[lv] = -1.0
    return out


#: How every set entry is changed at once: the set itself, and the same for the constants' and the simulation's numbers.
SET_VARIANTS = {
    "null": (lambda k, e: None, lambda v: None),
    # X_f's keys are required once it is an object (the spec): its empty form is an empty matrix and no level.
    "empty object": (lambda k, e: {"Q_f": [], "alpha": None} if k == "X_f" else {}, lambda v: None),
    "nan": (lambda k, e: _numbers(e, lambda v: NAN), lambda v: NAN),
    "inf": (lambda k, e: _numbers(e, lambda v: INF), lambda v: INF),
    "numbers null": (lambda k, e: _numbers(e, lambda v: None), lambda v: None),
    "zero (a point, zero radius, zero matrices)": (lambda k, e: _numbers(e, lambda v: 0), lambda v: 0),
    "flat (a segment, singular matrices)": (_flat, lambda v: v),
    "empty sets (infeasible, negative levels)": (_empty, lambda v: -1.0),
}
#: The optional set entries (``tightening`` and ``governor_uses`` are required by the spec).
SET_KEYS = ("X_r", "Z", "X_f", "X_c", "X_c_bar")


def _vary_sets(cert: dict, fn) -> dict:
    cert = copy.deepcopy(cert)
    sets = cert["sets"]
    for key in SET_KEYS:
        sets[key] = fn(key, sets[key])
    sets["direct"] = {k: fn("Z_direct" if k == "Z" else k, v) for k, v in sets["direct"].items()}
    cert["transient"]["tube"] = fn("tube", cert["transient"]["tube"])
    return cert


def _vary_numbers(cert: dict, sim: dict, f) -> tuple[dict, dict]:
    """The constants' sides and the simulation's numbers that may be null (SIM_SPEC's ``_NUM``) by ``f``."""
    cert, sim = copy.deepcopy(cert), copy.deepcopy(sim)
    for k in cert["constants"].values():
        for side in ("sound", "empirical", "paper", "gap"):
            if side in k:
                k[side] = f(k[side])
    for c in sim["controllers"].values():
        for key in ("rms_state", "rms_state_std", "rms_tracking", "rms_tracking_std", "max_state_violation",
                    "max_input_violation", "max_abs_u_a"):
            if key in c:
                c[key] = f(c[key])
    sim["comparison"] = {k: f(v) for k, v in (sim.get("comparison") or {"deep_vs_tube_rms_reduction": 0.5}).items()}
    sim["meta"]["dt"] = f(sim["meta"]["dt"])
    sim["meta"]["ua_max"] = {n: [f(v) for v in vals] for n, vals in sim["meta"]["ua_max"].items()}
    return cert, sim


@pytest.mark.parametrize("variant", list(SET_VARIANTS))
def test_every_set_and_number_in_every_degenerate_form_renders(folder, base, tmp_path, variant):
    set_fn, number_fn = SET_VARIANTS[variant]
    d = tmp_path / "res"
    shutil.copytree(folder, d)
    cert = _vary_sets(base["cert"], set_fn)
    cert, sim = _vary_numbers(cert, base["sim"], number_fn)
    _write(d, "certificate.json", cert)
    _write(d, "simulation.json", sim)
    md, html = reporting.render(d)
    text = md.read_text()
    assert text.startswith("# Design report") and "## Sets" in text and "</html>" in html.read_text()
    assert (d / "fig_phase.png").stat().st_size > 0 and (d / "fig_value.png").stat().st_size > 0


def test_a_set_that_cannot_be_drawn_is_named_in_the_legend_with_why(base):
    """Z without a finite support (the non-contractive tube), a singular X_f, a flat X_r, an empty S."""
    cert = copy.deepcopy(base["cert"])
    sets = cert["sets"]
    sets["Z"] = _numbers(sets["Z"], lambda v: None)
    sets["X_f"] = {**sets["X_f"], "Q_f": _singular(sets["X_f"]["Q_f"])}
    sets["X_r"] = _flat_polytope(sets["X_r"])
    sets["direct"]["S"] = _empty("S", sets["direct"]["S"])
    found, notes = figures._phase_sets(cert, base["sim"]["meta"], 0, 1)
    keys = {s.key: s for s in found}
    assert "Z" not in keys and "X_f" not in keys and "S_direct" not in keys
    assert keys["X_r"].label.endswith("(flat: a segment)")
    text = " ".join(notes)
    assert "Z: not drawn (" in text and "X_f: not drawn (its matrix is not positive definite" in text
    assert "S: not drawn (empty)" in text


def test_a_one_state_design_renders_its_sets_as_intervals_in_every_form(base, tmp_path):
    """One state: X_r, Z, S as 1-D polytopes, X_f and the tubes as 1 x 1 ellipsoids, then degenerate."""
    arrays = {n: {k: (v[:, :, :1] if k in ("x", "x_ref") else v) for k, v in a.items()} for n, a in base["arrays"].items()}
    meta = {**base["sim"]["meta"], "x_min": base["sim"]["meta"]["x_min"][:1], "x_max": base["sim"]["meta"]["x_max"][:1],
            "states": base["sim"]["meta"]["states"][:1]}
    one = {"A": [[1.0], [-1.0]], "b": [0.2, 0.2]}
    for variant, fn in (("as designed", lambda e: e), ("nan", lambda e: _numbers(e, lambda v: NAN)),
                        ("null", lambda e: None), ("zero", lambda e: _numbers(e, lambda v: 0)),
                        ("empty", lambda e: _empty("S", e)), ("unbounded", lambda e: {"A": [[1.0]], "b": [0.1]})):
        cert = copy.deepcopy(base["cert"])
        s = cert["sets"]
        s.update(X_r=fn(one), Z=fn({"A": [[1.0], [-1.0]], "b": [0.01, 0.01]}), direct={"S": fn(one), "Z": fn(one)},
                 X_f=fn({"Q_f": [[2.0]], "alpha": 0.5}), X_c=fn({"level": 0.5, "outer_ellipsoid": [[2.0]]}),
                 X_c_bar=fn({"level": 30.0, "outer_ellipsoid": [[0.0]]}))
        cert["transient"]["tube"] = None
        figures.phase_figure(arrays, list(arrays), cert, meta, tmp_path / f"p-{variant}.png")
        assert (tmp_path / f"p-{variant}.png").stat().st_size > 0, variant


# --------------------------------------------------------------------------- every leaf of the specs


def _spec_paths(spec, value, path=()):
    """``(path, leaf spec)`` for every leaf of ``spec`` present in ``value`` (``*``: the first key; a list: its
    first element), and the objects and lists themselves (``(path, dict | list)``)."""
    if isinstance(spec, tuple) and None in spec:
        spec = next(t for t in spec if t is not None)
    if isinstance(spec, dict):
        if path:
            yield path, dict
        if not isinstance(value, dict):
            return
        for key, sub in spec.items():
            if key == "*":
                for k in list(value)[:1]:
                    yield from _spec_paths(sub, value[k], path + (k,))
                continue
            name = key.rstrip("?")
            if name in value:
                yield from _spec_paths(sub, value[name], path + (name,))
    elif isinstance(spec, list):
        yield path, list
        if isinstance(value, list) and value:
            yield from _spec_paths(spec[0], value[0], path + (0,))
    else:
        yield path, spec


def _leaf_variants(spec) -> list:
    """The values a leaf of that spec can take, and null."""
    types = spec if isinstance(spec, tuple) else (spec,)
    out = [None]
    if dict in types or spec is dict:
        out.append({})
    if list in types or spec is list:
        out.append([])
    if int in types or float in types:
        out += [NAN, INF, -INF, 0, -1.0, 1e308]
    if str in types:
        out.append("")
    return out


def _set(root, path, value):
    for p in path[:-1]:
        root = root[p]
    root[path[-1]] = value


@pytest.mark.parametrize("name,key", [("certificate.json", "cert"), ("simulation.json", "sim")])
def test_every_leaf_of_the_spec_renders_or_is_refused_naming_its_file(folder, base, tmp_path, name, key):
    """Each leaf the report reads, alone at each value: the report's text renders (the figures of these
    values are drawn by the grouped test above), or load_results refuses it naming the file. Nothing else."""
    spec = reporting.CERT_SPEC if key == "cert" else reporting.SIM_SPEC
    d = tmp_path / "res"
    shutil.copytree(folder, d)
    checked = refused = 0
    for path, leaf in _spec_paths(spec, base[key]):
        for value in _leaf_variants(leaf):
            data = copy.deepcopy(base[key])
            _set(data, path, value)
            _write(d, name, data)
            try:
                res = reporting.load_results(d)
            except ConfigError as exc:
                assert name in str(exc), (path, value, exc)
                refused += 1
                continue
            md, html = reporting.markdown(res, {}), reporting.html_report(res, {})
            assert md.startswith("# Design report") and html.endswith("</html>"), (path, value)
            checked += 1
    assert checked > 50 and refused > 10


# --------------------------------------------------------------------------- the nonlinear design without a tube


def test_a_nonlinear_design_whose_tube_is_not_contractive_reports_end_to_end(tmp_path, capsys):
    """wing-rock-nonlinear-g with a roll-rate nonlinearity: the Lipschitz tube's contraction bound is >= 1, so
    its radius is infinite (null in certificate.json). certify exits 1 with its report (it crashed with exit 3
    in the phase plane), and report DIR redraws it."""
    cfg = yaml.safe_load((EXAMPLES / "wing-rock-nonlinear-g.yaml").read_text())
    cfg["system"]["f"] = ["roll_angle + 0.05*roll_rate", "roll_rate + 0.05*roll_angle**2"]
    cfg["simulation"].update(steps=40, controllers=["deep"])
    path = tmp_path / "no-tube.yaml"
    path.write_text(yaml.safe_dump(cfg))
    out = tmp_path / "out"
    p = subprocess.run([*CLI, "certify", str(path), "--out", str(out), "--runs", "1", "--workers", "1", "--quiet"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 1, p.stderr
    assert "internal error" not in p.stderr
    cert = json.loads((out / "certificate.json").read_text())
    z = cert["sets"]["Z"]
    assert z["radius"] is None and z["contraction"] >= 1 and all(v is None for v in z["b"])
    assert "not proven contractive" in cert["sets"]["tightening"]["reason"]
    md = (out / "report.md").read_text()
    assert md.splitlines()[2].startswith("**NOT CERTIFIED (safety)**") and (out / "fig_phase.png").exists()
    (out / "report.md").unlink()
    capsys.readouterr()
    assert main(["report", str(out)]) == 0 and capsys.readouterr().err == ""
    assert (out / "report.md").read_text() == md


# --------------------------------------------------------------------------- slow: each entry alone


def _phase_and_value(res: dict, tmp: Path) -> None:
    cert, sim, arrays = res["cert"], res["sim"], res["arrays"]
    figures.phase_figure(arrays, list(arrays), cert, sim["meta"], tmp / "p.png")
    figures.value_figure(arrays[cert["controller"]], cert["controller"], cert, sim["meta"], tmp / "v.png")


def _leaves(v, path=()):
    if isinstance(v, dict):
        if path:
            yield path, v
        for k, x in v.items():
            yield from _leaves(x, path + (k,))
    else:
        yield path, v


def _values(v) -> list:
    if isinstance(v, dict):
        return [None, {}]
    if isinstance(v, list):
        flat = np.asarray(v, dtype=object).ravel() if v else []
        if len(flat) and all(isinstance(x, (int, float)) and not isinstance(x, bool) or x is None for x in flat):
            return [None, [], _numbers(v, lambda x: NAN), _numbers(v, lambda x: INF), _numbers(v, lambda x: 0),
                    _numbers(v, lambda x: None)]
        return [None, []]
    if isinstance(v, bool):
        return [None]
    if isinstance(v, (int, float)) or v is None:
        return [None, NAN, INF, -INF, 0, -1.0]
    return [None, ""]


@pytest.mark.slow
@pytest.mark.parametrize("root", ["sets", "transient.tube", "constants.c", "constants.c_bar"])
def test_each_set_and_constant_entry_alone_at_every_value_draws(folder, base, tmp_path, root):
    """Each leaf under ``root``, alone, at each value: loaded from the file, the text and the phase plane and value
    figures drawn (or a ConfigError naming certificate.json). Minutes."""
    d = tmp_path / "res"
    shutil.copytree(folder, d)
    start = tuple(root.split("."))
    node = base["cert"]
    for p in start:
        node = node[p]
    for path, value in list(_leaves(node, start)):
        for variant in _values(value):
            cert = copy.deepcopy(base["cert"])
            _set(cert, path, variant)
            _write(d, "certificate.json", cert)
            try:
                res = reporting.load_results(d)
            except ConfigError as exc:
                assert "certificate.json" in str(exc), (path, variant, exc)
                continue
            reporting.markdown(res, {})
            _phase_and_value(res, tmp_path)
