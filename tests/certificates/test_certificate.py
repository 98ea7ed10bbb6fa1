"""The certificate of the paper's design and of other linear designs."""

from __future__ import annotations

import math

import pytest

from deepmpc_verify.build import make_plan
from deepmpc_verify.config import load_config, load_config_text
from deepmpc_verify.pipeline import prove
from tests.deepmpc_verify.test_experiment import multi_input_config


@pytest.fixture(scope="module")
def paper_certificate():
    from tests.conftest import EXAMPLES

    cfg = load_config(EXAMPLES / "wing-rock.yaml")
    cert = prove(make_plan(cfg)).data
    return cert


def test_required_keys(paper_certificate):
    c = paper_certificate
    assert c["schema"] == "deepmpc-verify/certificate/v1" and len(c["config_sha256"]) == 64
    for k in ("method", "K", "Q_f", "alpha"):
        assert k in c["terminal"]
    assert c["terminal"]["assumption1"]["verdict"] == "certified" and c["terminal"]["assumption1"]["exact"]
    for k in ("sigma", "ua_max", "w_max", "w_prime_max", "u_prime_max", "refined"):
        assert k in c["bounds"]
    for k in ("L_f", "L_g", "delta_g", "c1", "c2", "c3", "gamma", "c", "c_bar", "beta"):
        assert set(c["constants"][k]) >= {"sound", "empirical", "paper", "method"}
    for k in ("assumption1", "assumption2", "assumption3", "proposition1", "theorem1"):
        assert set(c["conditions"][k]) >= {"verdict", "lhs", "rhs", "margin"}
    assert {"A", "b"} <= set(c["sets"]["X_r"]) and {"A", "b"} <= set(c["sets"]["Z"]) and "u_max" in c["sets"]["U_r"]


def test_paper_numbers(paper_certificate):
    c = paper_certificate
    # The paper's own bounds: sigma = 2, u^a_max = 0.5, U' = pi/4 - 0.5.
    assert c["bounds"]["sigma"] == 2.0 and c["bounds"]["ua_max"] == pytest.approx(0.5)
    assert c["bounds"]["u_prime_max"][0] == pytest.approx(math.pi / 4 - 0.5)
    # Theorem 1 is refuted by gamma^2 >= 1/2 even with the empirical constants.
    g = c["conditions"]["theorem1"]["sub_conditions"]["gamma_squared"]
    assert g["verdict"] == "refuted" and g["empirical"]["lhs"] >= 0.5
    assert c["conditions"]["theorem1"]["verdict"] == "refuted"
    # Proposition 1: refuted, w'_max far above c1 c / (c2 c3) on both sides (0.043 against 1.3e-4).
    p = c["conditions"]["proposition1"]
    assert p["verdict"] == "refuted"
    assert p["empirical"]["lhs"] > 100 * p["empirical"]["rhs"] > 0
    assert p["sound"]["lhs"] >= p["empirical"]["lhs"] and 0 < p["sound"]["rhs"] <= p["empirical"]["rhs"]
    # No robust tube: with the numbers why.
    t = c["sets"]["tightening"]
    assert t["feasible"] is False and "wider than X" in t["reason"] and "U' leaves" in t["reason"]


def test_sound_sides_bracket_empirical_sides(paper_certificate):
    for name, k in paper_certificate["constants"].items():
        s, e = k["sound"], k["empirical"]
        if s is None or e is None:
            continue
        if k["role"] == "upper":
            assert s >= e * (1 - 1e-12), name
        else:
            assert s <= e * (1 + 1e-12), name


def test_c2_paper_formula_and_correction(paper_certificate):
    c2 = paper_certificate["constants"]["c2"]
    L = paper_certificate["constants"]["L_f"]["sound"]
    # The corrected L_bar^(2i) formula is larger than the printed one whenever L_bar > 1.
    assert L > 1 and c2["details"]["corrected_formula"] > c2["paper"]
    assert c2["sound"] <= c2["details"]["global_reference_input"] <= c2["details"]["corrected_formula"]


def test_certificate_is_deterministic(paper_certificate):
    from deepmpc_verify.output import dumps
    from tests.conftest import EXAMPLES

    cfg = load_config(EXAMPLES / "wing-rock.yaml")
    again = prove(make_plan(cfg)).data
    assert dumps(again) == dumps(paper_certificate)


@pytest.mark.parametrize("d", [3, 4])
def test_two_input_designs_get_a_certificate(wing_rock_path, d):
    cfg = load_config_text(multi_input_config(wing_rock_path, d))
    cert = prove(make_plan(cfg)).data
    assert len(cert["terminal"]["K"]) == 2
    for name in ("c1", "c2", "c3", "gamma", "c"):
        k = cert["constants"][name]
        assert k["sound"] is not None and k["empirical"] is not None and k["gap"] >= 1 - 1e-12
    assert cert["conditions"]["assumption1"]["verdict"] == "certified"


def test_strengthened_theorem1_beside_the_paper(paper_certificate):
    cond = paper_certificate["conditions"]
    paper, strong = cond["theorem1"]["sub_conditions"], cond["theorem1_strengthened"]["sub_conditions"]
    assert paper["gamma_squared"]["verdict"] == "refuted"  # gamma = 0.98: gamma^2 >= 1/2
    assert strong["gamma_below_1"]["verdict"] == "certified"
    gamma = paper_certificate["constants"]["gamma"]["sound"]
    k = paper_certificate["constants"]
    expect = (k["c1"]["sound"] * k["m"]["sound"] * math.sqrt(1 - k["theta"]["sound"]) * (1 - gamma)
              / (k["sigma"]["sound"] * k["c3_hat"]["sound"] * k["delta_g_hat"]["sound"]))
    assert strong["beta"]["sound"]["rhs"] == pytest.approx(expect, rel=1e-12) and expect > 0
    assert paper["beta"]["sound"]["rhs"] == -math.inf
    # The paper's verdicts are untouched and all_certified is about them only.
    assert set(paper_certificate["verdicts"]) >= {"assumption1", "assumption2", "assumption3", "proposition1", "theorem1",
                                                  "theorem1_strengthened", "tightening"}


def test_tightening_condition(paper_certificate):
    t = paper_certificate["conditions"]["tightening"]
    # The paper's tube is wider than X by far more than the accuracy of Z: no tube exists.
    x = paper_certificate["sets"]["tightening"]["x"]
    width = [hi - lo for lo, hi in zip(paper_certificate["sets"]["X"]["lo"], paper_certificate["sets"]["X"]["hi"])]
    assert t["verdict"] == "refuted" and t["margin"] == pytest.approx(min(min(m / w for m, w in zip(x["margins"], width)),
                                                                         min(t["relative_margins"])))
    assert t["margin"] < 0


def test_tightening_condition_certified_when_the_tube_fits():
    from tests.conftest import EXAMPLES

    cert = prove(make_plan(load_config(EXAMPLES / "wing-rock-small.yaml"))).data
    t, sets = cert["conditions"]["tightening"], cert["sets"]
    assert sets["tightening"]["feasible"] and t["verdict"] == "certified"
    # margin: the smallest relative width left, recomputed from X_r and U_r.
    lo, hi = sets["tightening"]["x"]["lo"], sets["tightening"]["x"]["hi"]
    rel_x = [(h - lw) / (xh - xl) for lw, h, xl, xh in zip(lo, hi, sets["X"]["lo"], sets["X"]["hi"])]
    u = sets["tightening"]["u"]
    rel_u = [min(uh, -ul) / up for ul, uh, up in zip(u["lo"], u["hi"], sets["U_prime"]["u_max"])]
    assert t["margin"] == pytest.approx(min(rel_x + rel_u), rel=1e-9) and 0 < t["margin"] < 1


def test_direct_route_in_the_certificate(paper_certificate):
    from tests.conftest import EXAMPLES

    d = paper_certificate["conditions"]["direct_invariance"]
    # The paper's numbers: the minimal RPI set needs far more of the first input than U' leaves.
    assert d["verdict"] == "refuted" and d["margin"] < -1 and "every RPI set contains it" in d["reason"]
    small = prove(make_plan(load_config(EXAMPLES / "wing-rock-small.yaml"))).data
    d, S = small["conditions"]["direct_invariance"], small["sets"]["direct"]
    assert d["verdict"] == "certified" and 0 < d["margin"] < 1 and d["premises"]
    # Z inside S inside X, per state (proven supports).
    lo, hi = small["sets"]["X"]["lo"], small["sets"]["X"]["hi"]
    for i in range(2):
        assert S["Z"]["h_Z_plus_e_upper"][i] <= S["S"]["support_plus_e_upper"][i] <= hi[i]
        assert S["Z"]["h_Z_minus_e_upper"][i] <= S["S"]["support_minus_e_upper"][i] <= -lo[i]
    nonlinear = prove(make_plan(load_config(EXAMPLES / "pendulum.yaml"))).data["conditions"]["direct_invariance"]
    assert nonlinear["verdict"] == "inconclusive" and "linear prior" in nonlinear["reason"]
