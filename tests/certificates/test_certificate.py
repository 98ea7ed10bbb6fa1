"""The certificate of the paper's design and of other linear designs."""

from __future__ import annotations

import math

import pytest

from deepmpc_verify.build import make_plan
from deepmpc_verify.pipeline import prove
from deepmpc_verify.config import load_config, load_config_text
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
    # Proposition 1: a verdict with both sides.
    p = c["conditions"]["proposition1"]
    assert p["verdict"] in ("certified", "inconclusive", "refuted")
    assert p["sound"]["lhs"] > 0 and p["sound"]["rhs"] > 0 and p["empirical"]["rhs"] > 0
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
    from tests.conftest import EXAMPLES
    from deepmpc_verify.output import dumps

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
