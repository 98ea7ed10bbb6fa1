"""Safety from t = 0: exit 0 under ``--require safety`` only when every run's transient is proven.

End to end on small runs: the shipped ``wing-rock-direct`` (proven for every run, although its governor cannot
plan inside X_r from x0), a start next to a face of X heading out (exit 1, the run and the step named, in
``certificate.json``, ``simulation.json`` and the report), the same with ``mpc.tightening: none``, sampled starts,
a nonlinear prior (not proven, and said so), and a simulated run that is not the one proven.
"""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
import yaml

import deepmpc_verify as dv
from deepmpc_verify.cli import main
from deepmpc_verify.safety import run_transients
from tests.conftest import EXAMPLES


def _direct(**changes) -> dict:
    cfg = yaml.safe_load((EXAMPLES / "wing-rock-direct.yaml").read_text())
    cfg["simulation"].update(steps=100, controllers=["deep"])
    cfg["monte_carlo"]["runs"] = 2
    for path, value in changes.items():
        section, key = path.split(".")
        cfg[section][key] = value
    return cfg


def _write(tmp_path, cfg, name="cfg.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(cfg))
    return path


@pytest.fixture(scope="module")
def shipped():
    return dv.certify(_direct(), workers=1)


def test_wing_rock_direct_is_proven_safe_from_t0_for_every_run(shipped):
    data = shipped.data
    assert shipped.exit_code == 0 and data["require"]["satisfied"]
    assert "transient" in data["require"]["conditions"]
    tr = data["conditions"]["transient"]
    assert tr["verdict"] == "certified" and tr["proven_runs"] == 2 and tr["margin"] > 0
    runs = data["transient"]["runs"]
    assert [r["proven"] for r in runs] == [True, True] and {r["entry_step"] for r in runs} == {80}
    # The governor could not plan inside X_r from x0 and used X, U': named per run, and the proof does not need X_r.
    assert data["sets"]["governor_uses_per_run"] == ["X, U'", "X, U'"]
    assert data["sets"]["governor_uses"].startswith("X, U'") and data["transient"]["governor_fallback_runs"] == [0, 1]
    # x_in_X is certified at every step of every run: the transient, then the direct route.
    claim = data["simulation"]["claims"]["x_in_X"]
    assert claim["certified"] and claim["certified_steps"] == claim["checked"] == 2 * 101 and "statistical" not in claim
    for name in ("transient_tube", "transient_law"):
        c = data["simulation"]["claims"][name]
        assert c["certified"] and c["checked"] > 0 and c["violated"] == 0 and c["certified_steps"] == c["checked"]


def test_the_guarantee_says_from_where_for_what_when_and_by_which_route(shipped):
    g = shipped.data["guarantee"]
    assert g["holds"] and g["initial_states"]["runs"] == 2 and g["initial_states"]["distinct"] == 1
    text = g["text"]
    for part in ("From the 2 simulated starts", "x0 = [0.1047, 0.2618]", "|h_i(x)| <= [", "|u^a_i| <= [0.2]",
                 "stays in X", "input in U at every t >= 0", "T = 80 for every run", "direct invariance route"):
        assert part in text, part
    assert g["properties"][:2] == ["x_t in X for all t >= 0", "u_t in U for all t >= 0"]
    h_sup = shipped.data["bounds"]["h_bound"]["sound"]
    assert g["disturbances"]["h_sup"] == h_sup and g["disturbances"]["h_bound"] == "proven"


@pytest.fixture(scope="module")
def near_face(tmp_path_factory):
    """The outside check's start: inside X next to the roll-angle face, rate pointing out."""
    tmp = tmp_path_factory.mktemp("near")
    out = tmp / "out"
    cfg = _direct(**{"simulation.x0": [0.5192, 0.0585]})
    code = main(["certify", str(_write(tmp, cfg)), "--out", str(out), "--workers", "1", "--quiet"])
    return code, out, tmp, cfg


def test_a_start_that_leaves_X_exits_1_naming_the_run_and_the_step(near_face, capsys):
    code, out, _, _ = near_face
    assert code == 1
    cert = json.loads((out / "certificate.json").read_text())
    tr = cert["conditions"]["transient"]
    # The simulation leaves X: refuted, with the first run and step that leave it, and where the proof fails.
    assert tr["verdict"] == "refuted"
    assert tr["observed_outside_X"][0]["run"] == 0 and tr["observed_outside_X"][0]["amount"] > 0
    assert "run 0, step 1: a constraint of the MPC's QP can be active" in tr["reason"]
    unmet = cert["require"]["unmet"]
    assert any(u.startswith("transient: refuted (the simulated state leaves X: run 0, step ") for u in unmet)
    assert cert["transient"]["unproven_runs"] == [0, 1] and not cert["guarantee"]["holds"]
    assert cert["guarantee"]["text"].startswith("No guarantee that the state stays in X for all t >= 0")
    sim = json.loads((out / "simulation.json").read_text())
    assert sim["transient"]["unproven_runs"] == [0, 1] and "step 1" in sim["transient"]["unproven"][0]["why"]
    report = (out / "report.md").read_text()
    assert "**NOT CERTIFIED (safety)**" in report and "**Guarantee**: No guarantee" in report
    assert "| 0 | [0.5192, 0.0585] | X, U' | **no** |" in report


def test_eventual_says_less_and_is_not_the_default(near_face):
    """``--require eventual``: the route from an observed entry on, nothing before it; the same design exits 0."""
    code, out, tmp, _ = near_face
    eventual = tmp / "eventual"
    assert main(["certify", str(tmp / "cfg.yaml"), "--out", str(eventual), "--workers", "1", "--quiet",
                 "--require", "eventual"]) == 0
    req = json.loads((eventual / "certificate.json").read_text())["require"]
    assert req["spec"] == "eventual" and "transient" not in req["conditions"] and req["satisfied"]
    assert code == 1


def test_without_a_tube_the_same_start_exits_1(tmp_path):
    cfg = _direct(**{"simulation.x0": [0.5192, 0.0585], "mpc.tightening": "none"})
    cert = dv.certify(cfg, workers=1, runs=1)
    assert cert.exit_code == 1
    assert cert.data["conditions"]["transient"]["verdict"] in ("refuted", "inconclusive")
    assert "tightening not required" in " ".join(cert.data["require"]["notes"])


def test_sampled_starts_are_each_proven_or_named():
    """Starts drawn from X_r: one proof per distinct start, every run listed with its verdict."""
    cfg = _direct(**{"monte_carlo.initial_state": "X_r", "monte_carlo.runs": 4})
    cfg["simulation"]["steps"] = 90
    plan = dv.design(cfg)
    proved = dv.prove(plan)
    tr = run_transients(plan, proved.data, 4)
    # One proof per distinct start (run 0's, at x0, was made by prove and is reused).
    assert [r.run for r in tr.runs] == [0, 1, 2, 3] and tr.proofs == len({r.x0.tobytes() for r in tr.runs}) - 1
    assert all(r.proof is not None for r in tr.runs)
    for r in tr.runs:
        assert r.proven or r.failure_text().startswith(f"run {r.run}, step ")
    cond = tr.condition("certified", [])
    assert (cond["verdict"] == "certified") == all(r.proven for r in tr.runs)


def test_a_nonlinear_prior_is_not_proven_and_says_why():
    plan = dv.design(EXAMPLES / "pendulum.yaml", controllers=["deep"])
    cert = dv.prove(plan)
    tr = cert.data["conditions"]["transient"]
    assert tr["verdict"] == "inconclusive" and "linear prior only" in tr["reason"]
    assert not cert.data["guarantee"]["holds"] and cert.exit_code == 1


def test_a_simulated_run_that_is_not_the_proven_one_is_not_covered(shipped):
    """A run whose recorded reference (or start) differs from the proof's, bitwise, is not covered by it."""
    plan, sim = shipped.plan, shipped.simulation
    arrays = copy.deepcopy(sim.arrays)
    arrays["deep"]["x_ref"][1, 5, 0] = np.nextafter(arrays["deep"]["x_ref"][1, 5, 0], np.inf)
    tr = run_transients(plan, shipped.data, 2, arrays)
    assert tr.proven(0) and not tr.proven(1)
    assert "another reference" in tr.get(1).failure_text()
    arrays["deep"]["x"][0, 0, 1] += 1e-12
    tr = run_transients(plan, shipped.data, 2, arrays)
    assert not tr.proven(0) and "start differs" in tr.get(0).failure_text()
