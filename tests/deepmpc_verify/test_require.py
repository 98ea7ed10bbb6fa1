"""Exit codes a CI can use: ``certify --require safety|all|NAME,...`` and ``--confidence``.

The requirement is judged on hand-made certificates first (every branch of
``safety``, ``all``, a list of names, the defect checks), then end to end on
the small example, which is safety-certified but not all-certified.
"""

from __future__ import annotations

import copy
import json
import subprocess
import sys

import pytest
import yaml

import deepmpc_verify
from deepmpc_verify import ConfigError, pipeline
from deepmpc_verify.cli import main
from deepmpc_verify.requirements import CONDITIONS, PAPER_CONDITIONS, evaluate, parse
from tests.conftest import EXAMPLES

C, I, R = "certified", "inconclusive", "refuted"


def _cert(method: str = "rpi", **verdicts: str) -> dict:
    """A certificate with the given verdicts (default: every condition certified, no defect)."""
    names = {n: C for n in ("assumption1", "assumption2", "assumption3", "proposition1", "theorem1", "tightening",
                            "transient")}
    names.update(verdicts)
    conditions = {n: {"verdict": v} for n, v in names.items() if v is not None}
    return {
        "controller": "deep",
        "conditions": conditions,
        "verdicts": {n: c["verdict"] for n, c in conditions.items()},
        "all_certified": all(conditions.get(n, {}).get("verdict") == C for n in PAPER_CONDITIONS),
        "sets": {"tightening": {"method": method, "feasible": True}},
        "tripwire": {"breaches": {}},
        "simulation": {"defects": [], "diverged_runs": {}},
    }


def _old_exit_code(cert: dict) -> int:
    """``Certificate.exit_code`` before ``--require``: all certified, no defect, no divergence, no breach."""
    sim = cert.get("simulation", {})
    ok = cert["all_certified"] and not sim.get("defects") and not sim.get("diverged_runs") \
        and not cert.get("tripwire", {}).get("breaches")
    return 0 if ok else 1


# --------------------------------------------------------------------------- the spec


def test_specs_are_checked_and_canonical():
    assert parse(None) == "safety"
    assert parse(" proposition1 , assumption1,proposition1") == "proposition1,assumption1"
    assert parse("safety,theorem1") == "safety,theorem1"
    for name in CONDITIONS:
        assert parse(name) == name


@pytest.mark.parametrize("spec", ["", ",", "safety,", "proposition2", "all,Theorem1", "theorem 1"])
def test_a_bad_spec_is_one_line_listing_the_valid_names(spec):
    with pytest.raises(ConfigError) as exc:
        parse(spec)
    msg = str(exc.value)
    assert msg.startswith("--require: ") and "\n" not in msg
    assert "valid: safety, all, assumption1, assumption2, assumption3, proposition1, theorem1" in msg
    assert "direct_invariance" in msg and "tightening" in msg and "theorem1_strengthened" in msg


# --------------------------------------------------------------------------- safety


def test_safety_needs_the_assumptions_the_tube_and_an_invariance_route():
    req = evaluate(_cert(assumption3=R, theorem1=R), "safety")
    assert req["satisfied"] and req["unmet"] == []
    assert req["conditions"] == ["assumption1", "assumption2", "tightening", "proposition1 or direct_invariance",
                                 "transient"]
    for name in ("assumption1", "assumption2", "tightening", "transient"):
        req = evaluate(_cert(**{name: I}), "safety")
        assert not req["satisfied"] and req["unmet"] == [f"{name}: inconclusive"]


def test_safety_needs_the_transient_of_every_run_and_eventual_does_not():
    """``safety`` asks for the proof from t = 0 (``transient``), naming the first unproven run and step;
    ``eventual`` is the same without it (a route from an observed entry on), and never the default."""
    why = "1 of 20 runs not proven; first: run 3, step 1: a constraint of the MPC's QP can be active"
    cert = _cert(transient=I)
    cert["conditions"]["transient"]["reason"] = why
    req = evaluate(cert, "safety")
    assert req["unmet"] == [f"transient: inconclusive ({why})"]
    assert evaluate(cert, "eventual")["satisfied"]
    assert "transient" not in evaluate(cert, "eventual")["conditions"]
    assert evaluate(_cert(transient=None), "safety")["unmet"] == ["transient: not in the certificate"]
    assert evaluate(_cert(transient=R), "eventual")["satisfied"] and parse(None) == "safety"
    assert evaluate(_cert(transient=I, proposition1=R), "eventual")["unmet"] == [
        "proposition1 or direct_invariance: proposition1 refuted, direct_invariance not in the certificate"]


def test_direct_invariance_can_stand_in_for_proposition1():
    req = evaluate(_cert(proposition1=R), "safety")
    assert not req["satisfied"]
    assert req["unmet"] == ["proposition1 or direct_invariance: proposition1 refuted, direct_invariance not in the certificate"]
    assert evaluate(_cert(proposition1=R, direct_invariance=C), "safety")["satisfied"]
    assert not evaluate(_cert(proposition1=R, direct_invariance=I), "safety")["satisfied"]


def test_the_tightening_is_required_only_when_a_tube_is_derived():
    req = evaluate(_cert(method="none", tightening=I), "safety")
    assert req["satisfied"] and "tightening" not in req["conditions"]
    assert req["notes"] == ["tightening not required: mpc.tightening is none (no tube is derived)"]
    assert not evaluate(_cert(method="lipschitz", tightening=I), "safety")["satisfied"]


def test_without_a_tightening_condition_the_sets_decide():
    cert = _cert(tightening=None)
    assert evaluate(cert, "safety")["satisfied"]
    cert["sets"]["tightening"]["proven"] = False
    assert evaluate(cert, "safety")["unmet"] == ["tightening: not proven"]
    cert = _cert(tightening=None)
    cert["sets"]["tightening"]["feasible"] = False
    assert not evaluate(cert, "safety")["satisfied"]


@pytest.mark.parametrize("spec", ["safety", "all", "assumption1"])
def test_every_requirement_asks_for_no_defect(spec):
    cases = {
        "no defect": lambda c: c["simulation"].update(defects=["x_in_X"]),
        "no tripwire breach": lambda c: c["tripwire"].update(breaches={"c3": {}}),
        "no diverged run": lambda c: c["simulation"].update(diverged_runs={"tube": [0]}),
    }
    for check, spoil in cases.items():
        cert = _cert()
        spoil(cert)
        req = evaluate(cert, spec)
        assert not req["satisfied"] and len(req["unmet"]) == 1 and req["unmet"][0].startswith(check + ": ")


# --------------------------------------------------------------------------- all and names


def test_all_is_the_former_exit_code():
    spoilers = [{}, {"assumption3": R}, {"theorem1": I}, {"proposition1": R}, {"tightening": I},
                {"theorem1_strengthened": R}, {"direct_invariance": I}]
    for verdicts in spoilers:
        for extra in (None, "defect", "breach", "diverged"):
            cert = _cert(**verdicts)
            if extra == "defect":
                cert["simulation"]["defects"] = ["ua_bound"]
            elif extra == "breach":
                cert["tripwire"]["breaches"] = {"c2": {}}
            elif extra == "diverged":
                cert["simulation"]["diverged_runs"] = {"deep": [1]}
            req = evaluate(cert, "all")
            assert req["conditions"] == list(PAPER_CONDITIONS)
            assert (0 if req["satisfied"] else 1) == _old_exit_code(cert), (verdicts, extra)


def test_a_list_of_names_requires_exactly_those():
    cert = _cert(assumption3=R, theorem1=R, tightening=I)
    assert evaluate(cert, "proposition1,assumption1")["satisfied"]
    req = evaluate(cert, "proposition1,theorem1,direct_invariance")
    assert req["unmet"] == ["theorem1: refuted", "direct_invariance: not in the certificate"]
    assert evaluate(cert, "safety,theorem1")["unmet"] == ["tightening: inconclusive", "theorem1: refuted"]


def test_exit_code_honours_the_recorded_requirement():
    data = _cert(assumption3=R)
    assert pipeline.Certificate(data=copy.deepcopy(data)).exit_code == 0  # no "require": safety
    for spec, code in (("safety", 0), ("all", 1), ("assumption3", 1), ("assumption1,proposition1", 0)):
        cert = pipeline.Certificate(data={**data, "require": evaluate(data, spec)})
        assert cert.exit_code == code and cert.requirement["spec"] == spec


def test_exit_code_is_recomputed_from_the_verdicts_not_read_from_a_stored_flag():
    """A certificate read back with ``require.satisfied`` flipped (or ``unmet`` emptied) keeps its real exit code."""
    data = _cert(proposition1=R)
    forged = {**data, "require": {**evaluate(data, "safety"), "satisfied": True, "unmet": []}}
    cert = pipeline.Certificate(data=forged)
    assert cert.exit_code == 1 and not cert.requirement["satisfied"] and cert.requirement["unmet"]
    honest = pipeline.Certificate(data={**_cert(), "require": {**evaluate(_cert(), "all"), "satisfied": False}})
    assert honest.exit_code == 0 and honest.requirement["spec"] == "all"


# --------------------------------------------------------------------------- end to end


def _small(tmp_path, steps: int = 90):
    cfg = yaml.safe_load((EXAMPLES / "wing-rock-small.yaml").read_text())
    cfg["simulation"]["steps"] = steps
    path = tmp_path / "small.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    """The small example: safety-certified (assumptions 1, 2, the tube, Proposition 1), not all-certified."""
    tmp = tmp_path_factory.mktemp("require")
    out = tmp / "out"
    code = main(["certify", str(_small(tmp)), "--out", str(out), "--runs", "1", "--workers", "1", "--quiet"])
    return code, json.loads((out / "certificate.json").read_text()), tmp


def test_a_safety_certified_design_exits_0_by_default(small_run):
    code, cert, _ = small_run
    assert not cert["all_certified"] and cert["verdicts"]["theorem1"] != C
    req = cert["require"]
    assert req["spec"] == "safety" and req["satisfied"] and req["unmet"] == []
    assert code == 0


def test_the_same_design_under_require_all_or_a_failing_name_exits_1(small_run):
    _, cert, tmp = small_run
    plan = deepmpc_verify.design(_small(tmp))
    proved = deepmpc_verify.prove(plan)
    sim = deepmpc_verify.simulate(plan, runs=1, workers=1)
    for spec, code in (("all", 1), ("theorem1", 1), ("proposition1,assumption1", 0), ("safety", 0)):
        judged = deepmpc_verify.judge(plan, proved, sim, require=spec)
        assert judged.exit_code == code, spec
        assert judged.data["require"]["satisfied"] == (code == 0)
    assert json.loads(judged.to_json()) == cert  # the CLI's certificate: the same config, runs and default spec


def test_cli_require_all_exits_1_and_records_what_is_unmet(tmp_path, capsys):
    out = tmp_path / "out"
    code = main(["certify", str(_small(tmp_path, 70)), "--out", str(out), "--runs", "1", "--workers", "1",
                 "--require", "all", "--confidence", "0.9"])
    cert = json.loads((out / "certificate.json").read_text())
    assert code == 1
    assert cert["require"]["spec"] == "all" and not cert["require"]["satisfied"]
    assert any(u.startswith("theorem1: ") for u in cert["require"]["unmet"])
    assert cert["simulation"]["statistics"]["confidence"] == 0.9
    printed = capsys.readouterr().out  # the results go to stdout (issue 14)
    assert "required for exit 0 (all): NOT met: " in printed
    assert "## Required for exit 0" in (out / "report.md").read_text()


@pytest.mark.parametrize("args,fragment", [
    (["--require", "proposition2"], "--require: unknown 'proposition2'; valid: safety, all, assumption1"),
    (["--require", ""], "--require: empty name"),
    (["--confidence", "1"], "--confidence: must be between 0 and 1 (exclusive), got 1.0"),
    (["--confidence", "0"], "--confidence: must be between 0 and 1 (exclusive)"),
    (["--confidence", "1.5"], "--confidence: must be between 0 and 1"),
    (["--confidence", "-0.5"], "--confidence: must be between 0 and 1"),
    (["--confidence", "nan"], "--confidence: must be between 0 and 1"),
    (["--confidence", "abc"], "argument --confidence: invalid float value: 'abc'"),
])
def test_bad_require_or_confidence_exits_2_with_one_line_and_writes_nothing(tmp_path, args, fragment):
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "deepmpc_verify.cli", "certify", str(EXAMPLES / "wing-rock-small.yaml"),
                           "--out", str(out), "--runs", "1", *args], capture_output=True, text=True, timeout=120,
                          check=False)
    assert proc.returncode == 2
    assert fragment in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    assert not out.exists()


@pytest.mark.parametrize("kwargs", [{"confidence": 1.0}, {"confidence": 0}, {"confidence": "high"}, {"require": "nope"}])
def test_the_api_refuses_the_same_before_any_work(monkeypatch, kwargs):
    monkeypatch.setattr(pipeline, "design", lambda *a, **k: pytest.fail("design ran before the arguments were checked"))
    with pytest.raises(ConfigError) as exc:
        deepmpc_verify.certify(EXAMPLES / "wing-rock-small.yaml", runs=1, **kwargs)
    assert "\n" not in str(exc.value) and str(exc.value).startswith(("--confidence", "--require"))
