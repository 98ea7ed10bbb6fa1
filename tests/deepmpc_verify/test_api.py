"""The Python API (``import deepmpc_verify``): the same certificate as the CLI, one proof per certify.

Everything runs on the small example with few Monte Carlo runs and one
in-process worker, so the whole file stays well under a minute.
"""

from __future__ import annotations

import json
from pathlib import Path

import control
import numpy as np
import pytest
import yaml

import certificates.constants
import deepmpc_verify
from certificates.certificate import Proof
from deepmpc_verify import ConfigError, pipeline
from deepmpc_verify.cli import main

PATH = Path(deepmpc_verify.__file__).parent / "examples" / "wing-rock-small.yaml"

def _raw() -> dict:
    return yaml.safe_load(PATH.read_text())


def _ss(A, B, dt):
    d, m = np.shape(B)
    return control.ss(A, B, np.eye(d), np.zeros((d, m)), dt)


def _twin(raw: dict) -> dict:
    """The YAML config with its ``A``, ``B`` and ``dt`` given as a ``control.StateSpace`` plant."""
    s = raw["system"]
    plant = _ss(np.array(s["A"], float), np.array(s["B"], float), s["dt"])
    return {**raw, "system": {"plant": plant, "states": s["states"], "inputs": s["inputs"]}}


def _count_value_constants(monkeypatch) -> list:
    """Replace ``certificates.constants.value_constants`` by a wrapper that records each call."""
    calls = []
    original = certificates.constants.value_constants

    def counted(*args, **kwargs):
        calls.append(1)
        return original(*args, **kwargs)

    monkeypatch.setattr(certificates.constants, "value_constants", counted)
    return calls


def _forbid_proof(monkeypatch) -> None:
    def no_proof(*args, **kwargs):
        raise AssertionError("value_constants was called: the saved proof was not reused")

    monkeypatch.setattr(certificates.constants, "value_constants", no_proof)


def _proof_files(out: Path) -> list[Path]:
    runs = out / ".runs"
    return sorted(runs.glob("*.proof.json")) if runs.exists() else []


# --------------------------------------------------------------------------- a. API and CLI


def test_api_and_cli_write_the_same_certificate(tmp_path):
    out_cli, out_api = tmp_path / "cli", tmp_path / "api"
    code = main(["certify", str(PATH), "--runs", "2", "--workers", "1", "--quiet", "--out", str(out_cli)])
    cert = deepmpc_verify.certify(PATH, runs=2, out=out_api, workers=1)

    cli_bytes = (out_cli / "certificate.json").read_bytes()
    api_bytes = (out_api / "certificate.json").read_bytes()
    assert cli_bytes == api_bytes, "certify from the API and from the CLI wrote different certificate.json"
    assert cert.to_json().encode() == api_bytes, "Certificate.to_json() differs from the certificate.json written"
    assert code == cert.exit_code

    data = json.loads(api_bytes)
    assert cert.verdicts["proposition1"] == data["conditions"]["proposition1"]["verdict"] == data["verdicts"]["proposition1"]
    c2 = cert.constants["c2"].sound
    assert isinstance(c2, float)
    assert c2 == data["constants"]["c2"]["sound"]
    assert cert.out == out_api
    for out in (out_cli, out_api):
        assert json.loads((out / "run.json").read_text())["timings"]["proof_passes"] == 1, out.name
        assert _proof_files(out) == []


# --------------------------------------------------------------------------- b. a control.StateSpace plant


def test_statespace_plant_gives_the_same_certificate_as_its_yaml_twin():
    twin = _twin(_raw())
    assert deepmpc_verify.load_config(twin) == deepmpc_verify.load_config(PATH)
    from_plant = deepmpc_verify.certify(twin, runs=1, workers=1).to_json()
    from_yaml = deepmpc_verify.certify(PATH, runs=1, workers=1).to_json()
    assert from_plant == from_yaml


def test_continuous_time_plant_is_refused():
    raw = _raw()
    s = raw["system"]
    plant = _ss(np.array(s["A"], float), np.array(s["B"], float), 0)
    assert plant.isctime()
    for system in ({"plant": plant, "states": s["states"], "inputs": s["inputs"]}, plant):
        with pytest.raises(ConfigError) as exc:
            deepmpc_verify.load_config({**raw, "system": system})
        assert "system.plant" in str(exc.value)
        assert "\n" not in str(exc.value)


def test_default_statespace_labels_become_x1_x2_u1():
    raw = _raw()
    s = raw["system"]
    plant = _ss(np.array(s["A"], float), np.array(s["B"], float), s["dt"])
    assert plant.state_labels == ["x[0]", "x[1]"]
    for system in ({"plant": plant}, plant):
        cfg = deepmpc_verify.load_config({**raw, "system": system})
        assert cfg.system.states == ["x1", "x2"]
        assert cfg.system.inputs == ["u1"]
        assert cfg.system.dt == s["dt"]
        np.testing.assert_array_equal(np.array(cfg.system.A, float), np.array(s["A"], float))


@pytest.mark.parametrize("where", ["name", "seed", "simulation.x0", "mpc.Q"])
def test_a_value_that_is_not_plain_data_is_one_line_config_error(where):
    raw = _raw()
    section, _, key = where.rpartition(".")
    (raw[section] if section else raw)[key] = object()
    with pytest.raises(ConfigError) as exc:
        deepmpc_verify.load_config(raw)
    assert "\n" not in str(exc.value)


def test_numpy_values_in_a_mapping_are_plain_numbers_and_strings():
    raw = _raw()
    raw["system"]["states"] = list(np.array(raw["system"]["states"]))  # numpy strings
    raw["constraints"]["x_max"] = np.array(deepmpc_verify.load_config(_raw()).constraints.x_max)
    raw["seed"] = np.int64(raw["seed"])
    assert deepmpc_verify.load_config(raw) == deepmpc_verify.load_config(PATH)


# --------------------------------------------------------------------------- c. one proof per certify


def test_certify_proves_once(monkeypatch):
    calls = _count_value_constants(monkeypatch)
    cert = deepmpc_verify.certify(PATH, runs=1, workers=1)
    assert len(calls) == 1, f"certify computed the value-function constants {len(calls)} times"
    assert cert.timings["proof_passes"] == 1


# --------------------------------------------------------------------------- d. a saved proof


def test_a_saved_proof_is_judged_to_the_same_certificate():
    plan = deepmpc_verify.design(PATH)
    proved = deepmpc_verify.prove(plan)
    sim = deepmpc_verify.simulate(plan, 1, workers=1)

    saved = json.dumps(proved.proof.to_dict())
    reloaded = Proof.from_dict(json.loads(saved))
    assert json.dumps(reloaded.to_dict(), sort_keys=True) == json.dumps(proved.proof.to_dict(), sort_keys=True)

    before = json.dumps(proved.proof.to_dict(), sort_keys=True)
    judged = deepmpc_verify.judge(plan, proved, sim)
    assert json.dumps(proved.proof.to_dict(), sort_keys=True) == before, "judge modified the proof it was given"
    from_saved = deepmpc_verify.judge(plan, deepmpc_verify.Certificate(data=proved.data, proof=reloaded), sim)
    assert from_saved.to_json() == judged.to_json()
    assert "simulation" in judged.data
    assert judged.proof is proved.proof


# --------------------------------------------------------------------------- e. resume


def test_resume_reuses_the_saved_proof(tmp_path, monkeypatch):
    fresh_out, out = tmp_path / "fresh", tmp_path / "resumed"
    fresh = deepmpc_verify.certify(PATH, runs=1, out=fresh_out, workers=1)

    plan = deepmpc_verify.design(PATH)
    cfg = plan.cfg
    names = list(cfg.simulation.controllers)
    proved, resumed = pipeline._prove_or_resume(plan, pipeline.run_cache(out, cfg, names))
    assert not resumed
    assert len(_proof_files(out)) == 1, "the proof was not saved in out/.runs"

    _forbid_proof(monkeypatch)
    cert = deepmpc_verify.certify(PATH, runs=1, out=out, workers=1)
    assert json.loads((out / "run.json").read_text())["timings"]["proof_passes"] == 0
    assert (out / "certificate.json").read_bytes() == (fresh_out / "certificate.json").read_bytes()
    assert cert.to_json() == fresh.to_json()
    assert _proof_files(out) == [], "the saved proof is left in out/.runs after the job completed"


# --------------------------------------------------------------------------- f. prove alone


def test_prove_without_simulation():
    proved = deepmpc_verify.prove(deepmpc_verify.design(PATH))
    assert set(proved.verdicts) >= {"assumption1", "assumption2", "assumption3", "proposition1", "theorem1"}
    assert set(proved.verdicts.values()) <= {"certified", "inconclusive", "refuted"}
    assert "simulation" not in proved.data
    assert proved.simulation is None and proved.claims == {}
    assert isinstance(proved.proof, Proof)


def test_a_proof_alone_gets_a_report_and_a_read_back_certificate_cannot_be_rejudged(tmp_path):
    plan = deepmpc_verify.design(PATH)
    proved = deepmpc_verify.prove(plan)
    out = deepmpc_verify.report(proved, tmp_path / "p")
    assert (out / "certificate.json").read_text() == proved.to_json()
    assert "## Verdicts" in (out / "report.md").read_text() and (out / "report.html").exists()
    back = deepmpc_verify.Certificate.load(out)
    assert back.verdicts == proved.verdicts and back.constants["c"].sound == proved.constants["c"].sound
    with pytest.raises(ValueError, match="needs the proof"):
        deepmpc_verify.judge(plan, back)


def test_saved_runs_and_proofs_are_keyed_by_the_code(tmp_path, monkeypatch):
    cfg = deepmpc_verify.load_config(PATH)
    key = pipeline.run_cache(tmp_path, cfg, ["deep"]).key
    assert pipeline.run_cache(tmp_path, cfg, ["deep"]).key == key
    monkeypatch.setattr(pipeline, "_FINGERPRINT", "other code")
    assert pipeline.run_cache(tmp_path, cfg, ["deep"]).key != key


# --------------------------------------------------------------------------- the stages stay the package's names


def test_stage_functions_are_not_shadowed_by_submodules():
    """Calling a stage imports its helper modules lazily; none may rebind ``deepmpc_verify.<stage>``.

    (A submodule ``deepmpc_verify/simulate.py`` made ``dv.simulate`` a module after its first call.)
    """
    import importlib
    import pkgutil

    for info in pkgutil.iter_modules(deepmpc_verify.__path__):
        importlib.import_module(f"deepmpc_verify.{info.name}")
    for name in ("load_config", "design", "prove", "simulate", "judge", "report", "certify"):
        assert callable(getattr(deepmpc_verify, name)), f"deepmpc_verify.{name} is {getattr(deepmpc_verify, name)!r}"
    for name in ("design", "prove", "simulate", "judge", "report", "certify"):
        assert getattr(deepmpc_verify, name) is getattr(pipeline, name), name


@pytest.mark.parametrize("runs", [0, -1, True, 2.0, 10**6, 30_000])
def test_runs_past_the_limits_or_the_work_budget_are_refused_before_any_work(runs, tmp_path, monkeypatch):
    """30000 runs of the small example: steps x runs x controllers = 400 x 30000 x 3 > 1e7 closed-loop steps."""
    monkeypatch.setattr(pipeline, "make_plan", lambda *a, **k: pytest.fail("the design ran"))
    with pytest.raises(ConfigError) as exc:
        deepmpc_verify.certify(PATH, runs=runs, out=tmp_path / "o")
    assert "runs" in str(exc.value) and "\n" not in str(exc.value)
    assert not (tmp_path / "o").exists()


def test_runs_within_the_budget_pass_the_check():
    pipeline.check_runs(deepmpc_verify.load_config(PATH), 2000)  # 2.4e6 closed-loop steps, 2.8e7 SGD steps: within 1e7 and 3e7


def test_a_saved_proof_keeps_non_finite_numbers():
    """inf and nan survive the round trip (null would read back as 'not proven')."""
    import copy
    import math

    proof = copy.deepcopy(deepmpc_verify.prove(deepmpc_verify.design(PATH)).proof)
    proof.constants["c3"].sound = math.inf
    proof.constants["c3"].details = {"where": [math.nan, -math.inf]}
    back = Proof.from_dict(json.loads(json.dumps(proof.to_dict())))
    assert back.constants["c3"].sound == math.inf
    where = back.constants["c3"].details["where"]
    assert math.isnan(where[0]) and where[1] == -math.inf
