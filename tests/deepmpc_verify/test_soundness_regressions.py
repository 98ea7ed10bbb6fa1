"""Regression tests of issue 10: each demonstrated unsound result, end to end, certifies nothing it should not.

Numbers are checked against independent computations: dense numpy sampling
of ``h``, exact rational arithmetic (``fractions``) of the finite-time bound
of Proposition 1, and counts of trajectory steps recomputed here from the
saved arrays.
"""

from __future__ import annotations

import copy
import json
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
import yaml

from deepmpc_verify.build import make_plan
from deepmpc_verify.pipeline import prove
from deepmpc_verify.claims import check_claims
from deepmpc_verify.cli import main
from deepmpc_verify.config import load_config, load_config_text
from deepmpc_verify.observed import ultimate_bounds
from deepmpc_verify.simulation import load_arrays
from tests.conftest import EXAMPLES


def _config(tmp_path: Path, example: str, edit=None, steps: int = 110, controllers=("deep",)) -> Path:
    cfg = yaml.safe_load((EXAMPLES / f"{example}.yaml").read_text())
    cfg["simulation"]["steps"] = steps
    cfg["simulation"]["controllers"] = list(controllers)
    if edit:
        edit(cfg)
    path = tmp_path / f"{example}.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def _certify(path: Path, out: Path) -> int:
    return main(["certify", str(path), "--out", str(out), "--runs", "1", "--workers", "1", "--quiet"])


# --------------------------------------------------------------------------- item 3: a stated bound is an assumption


def test_a_stated_bound_that_samples_beat_certifies_nothing_that_rests_on_it(tmp_path, capsys):
    def edit(cfg):
        cfg["uncertainty"]["bound"] = 0.0001

    out = tmp_path / "out"
    code = _certify(_config(tmp_path, "wing-rock-small", edit), out)
    cert = json.loads((out / "certificate.json").read_text())
    hb = cert["bounds"]["h_bound"]
    assert hb["assumed"] and hb["sound"] == [0.0001] and hb["beaten_by_samples"] == [0]
    # The witness is a real sample: recompute |h| there independently.
    from controller.uncertainty import WingRockPaper
    from deepmpc_verify.expressions import evaluate_number

    m = yaml.safe_load((tmp_path / "wing-rock-small.yaml").read_text())["uncertainty"]["model"]
    model = WingRockPaper(V0=np.array(m["V0"]), amplitude=m["amplitude"], noise_bound=m["noise_bound"],
                          saturation=evaluate_number(m["saturation"]))
    wit = cert["tripwire"]["breaches"]["h_bound[0]"]["witness"]
    basis = model.basis(np.array(wit["x"]))
    assert abs(model.amplitude) * abs(float(model.V0 @ basis)) + model.noise_bound == pytest.approx(wit["value"])
    assert wit["value"] > 10 * 0.0001
    assert cert["conditions"]["proposition1"]["verdict"] != "certified"
    assert cert["assumptions"][0]["name"] == "uncertainty.bound" and cert["assumptions"][0]["contradicted_by_samples"]
    claim = cert["simulation"]["claims"]["disturbance_bound"]
    assert not claim["certified"] and claim["certified_steps"] == 0
    assert code == 1
    err = capsys.readouterr().err
    assert err.startswith("DEFECT:") and "h_bound" in err
    md = (out / "report.md").read_text()
    assert md.index("## DEFECTS") < md.index("## Verdicts") and "Assumptions (stated in the config, not proven)" in md


def test_a_stated_bound_that_holds_is_used_as_an_assumption(tmp_path):
    text = (EXAMPLES / "wing-rock-small.yaml").read_text().replace("bound: auto ", "bound: 0.002")
    cfg = load_config_text(text)
    cert = prove(make_plan(cfg)).data
    assert cert["bounds"]["h_bound"]["assumed"] and not cert["tripwire"]["breaches"]
    assert cert["conditions"]["proposition1"]["verdict"] == "certified"
    assert cert["conditions"]["proposition1"]["assumes"] == ["uncertainty.bound"]
    assert "ASSUMED" in cert["constants"]["w_prime_max"]["method"]


# --------------------------------------------------------------------------- the tripwire, by a deliberately broken bound


def test_a_deliberately_broken_sound_side_is_a_defect(tmp_path, monkeypatch, capsys):
    import certificates.constants as constants

    original = constants.value_constants

    def broken(*args, **kwargs):
        vc = original(*args, **kwargs)
        c3 = vc.constants["c3"]
        c3.sound = 0.5 * c3.empirical  # a "sound" Lipschitz constant below a witness
        return vc

    monkeypatch.setattr(constants, "value_constants", broken)
    out = tmp_path / "out"
    code = _certify(_config(tmp_path, "wing-rock-small"), out)
    cert = json.loads((out / "certificate.json").read_text())
    assert "c3" in cert["tripwire"]["breaches"]
    assert {"c3", "c_bar", "c3_hat"} <= set(cert["tripwire"]["not_certifiable"])
    # Proposition 1 is certified for this design (test_certify); with c3 broken it must not be.
    p1 = cert["conditions"]["proposition1"]
    assert p1["verdict"] == "inconclusive" and "c3" in p1["defect"]
    claims = cert["simulation"]["claims"]
    assert not claims["proposition1_i"]["certified"] and claims["proposition1_i"]["certified_steps"] == 0
    assert code == 1
    assert capsys.readouterr().err.startswith("DEFECT:")
    md = (out / "report.md").read_text()
    assert md.index("## DEFECTS") < md.index("## Verdicts") and "c3: the sound upper bound" in md


# --------------------------------------------------------------------------- item 4: exact equilibrium


@pytest.mark.parametrize("where", ["f"])
def test_an_inexact_equilibrium_is_refused(tmp_path, capsys, where):
    text = (EXAMPLES / "wing-rock-nonlinear-g.yaml").read_text()
    cfg = yaml.safe_load(text)
    cfg["system"]["f"][0] = cfg["system"]["f"][0] + " + 1e-10"
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(cfg))
    out = tmp_path / "out"
    assert main(["certify", str(path), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "system.f[0]" in err and "equilibrium" in err
    assert not out.exists()


# --------------------------------------------------------------------------- items 6 and 7: claims and ultimate bounds


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("small")
    path = _config(tmp, "wing-rock-small", steps=160, controllers=("tube", "deep"))
    out = tmp / "out"
    _certify(path, out)
    cfg = load_config(path)
    return make_plan(cfg), json.loads((out / "certificate.json").read_text()), load_arrays(out / "trajectories.npz")


def test_x_in_X_is_certified_only_from_the_first_step_inside_X_c_after_N_g(small_run):
    plan, cert, arrays = small_run
    assert cert["conditions"]["proposition1"]["verdict"] == "certified"
    claims = check_claims(plan, cert, arrays)
    c = cert["constants"]["c"]["sound"]
    expected = 0
    for run in range(arrays["deep"]["x"].shape[0]):
        Ng = plan.reference("deep", run).horizon
        V = arrays["deep"]["V"][run]
        hits = [t for t in range(Ng, V.size) if V[t] <= c]
        expected += (V.size + 1 - hits[0]) if hits else 0
    x_in_X = claims["x_in_X"]
    assert x_in_X.certified_steps == expected > 0
    assert x_in_X.checked == sum(a["x"].shape[0] * a["x"].shape[1] for a in arrays.values())
    # The tube controller is not the certified one: none of its steps is certified.
    assert x_in_X.per_controller["tube"]["certified_steps"] == 0
    premises = {p for p, _ in x_in_X.premises}
    assert any("Proposition 1" in p for p in premises)


def test_a_violation_before_N_g_is_not_a_defect_but_after_entry_it_is(small_run):
    plan, cert, arrays = small_run
    Ng = plan.reference("deep", 0).horizon
    bad = copy.deepcopy(arrays)
    bad["deep"]["x"][0, 5, 0] = plan.dz.x_max[0] + 0.1  # before N_g: outside X, not certified there
    claims = check_claims(plan, cert, bad)
    assert claims["x_in_X"].violated == 1 and not claims["x_in_X"].defect
    # The disturbance claim at that step has its step premise (x_t in X) false: not certified there either.
    assert claims["disturbance_bound"].certified_steps == claims["disturbance_bound"].checked - 1
    bad["deep"]["x"][0, Ng + 40, 0] = plan.dz.x_max[0] + 1e-6  # after entry: a defect, by 1e-6 (tolerance 1e-7)
    claims = check_claims(plan, cert, bad)
    assert claims["x_in_X"].defect and claims["x_in_X"].certified_violated == 1
    assert claims["x_in_X"].min_slack == pytest.approx(-0.1)


def test_ultimate_bounds_are_the_finite_time_bound_when_proven_and_absent_otherwise(small_run):
    plan, cert, arrays = small_run
    ub = ultimate_bounds(plan, "deep", arrays["deep"], cert)
    k = cert["constants"]
    Ng = plan.references["deep"].horizon
    t0 = ub["from_step"]
    exact = Fraction(k["c_bar"]["sound"]) + Fraction(k["gamma"]["sound"]) ** (t0 - Ng) * max(
        Fraction(k["c"]["sound"]) - Fraction(k["c_bar"]["sound"]), Fraction(0))
    assert Fraction(ub["certified_V"]) >= exact and ub["certified_V"] == pytest.approx(float(exact), rel=1e-15)
    assert ub["certified_V"] > k["c_bar"]["sound"]  # at a finite t the proven bound is above c_bar
    assert ub["observed_V"] <= ub["certified_V"]
    assert ub["certified_state_norm"] ** 2 * k["c1"]["sound"] >= ub["certified_V"]
    refuted = copy.deepcopy(cert)
    refuted["conditions"]["proposition1"]["verdict"] = "refuted"
    ub = ultimate_bounds(plan, "deep", arrays["deep"], refuted)
    assert ub["certified_V"] is None and ub["certified_state_norm"] is None and "refuted" in ub["not_proven"]


# --------------------------------------------------------------------------- items 1 and 5: expressions


def test_a_folded_exponent_on_a_negative_base_is_bounded_soundly_end_to_end():
    """h = 0.004 (roll_angle - 1)^(1+2): sup |h| over X was 0.0005 (the noise only), Proposition 1 certified."""
    cfg = yaml.safe_load((EXAMPLES / "wing-rock-small.yaml").read_text())
    cfg["uncertainty"] = {"bound": "auto", "model": {"kind": "expression", "h": ["0.004*(roll_angle - 1)**(1+2)"],
                                                     "noise_bound": 0.0005}}
    config = load_config_text(yaml.safe_dump(cfg))
    cert = prove(make_plan(config)).data
    x = np.linspace(-np.pi / 6, np.pi / 6, 20001)
    dense = float(np.max(np.abs(0.004 * (x - 1.0) ** 3))) + 0.0005
    hb = cert["bounds"]["h_bound"]
    assert hb["sound"][0] >= dense and hb["sound"][0] <= 1.01 * dense
    assert dense == pytest.approx(0.004 * (1 + np.pi / 6) ** 3 + 0.0005)
    assert cert["conditions"]["proposition1"]["verdict"] != "certified"
    assert not cert["tripwire"]["breaches"]


def test_a_discontinuous_prior_is_refused(tmp_path, capsys):
    cfg = yaml.safe_load((EXAMPLES / "wing-rock-nonlinear-g.yaml").read_text())
    cfg["system"]["f"][1] = "roll_rate + 0.01*(atan2(roll_rate, -1 - roll_angle**2) - pi)"
    path = tmp_path / "atan2.yaml"
    path.write_text(yaml.safe_dump(cfg))
    assert main(["certify", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "system.f[1]" in err and "branch cut" in err
