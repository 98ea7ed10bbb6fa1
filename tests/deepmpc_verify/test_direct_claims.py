"""The direct route's claims along trajectories: real runs pass, one step off by a little is a defect."""

from __future__ import annotations

import copy

import numpy as np
import pytest

import deepmpc_verify as dv
from deepmpc_verify.claims import LAW_TOL, check_claims, direct_entries
from tests.conftest import EXAMPLES

NAMES = ("direct_in_S", "direct_ultimate_bound", "direct_linear_law")


@pytest.fixture(scope="module")
def run():
    plan = dv.design(EXAMPLES / "wing-rock-small.yaml", controllers=["deep"])
    proved = dv.prove(plan)
    sim = dv.simulate(plan, runs=2, workers=1)
    assert proved.data["conditions"]["direct_invariance"]["verdict"] == "certified"
    return plan, proved.data, sim.arrays


def _claims(plan, cert, arrays):
    return check_claims(plan, cert, arrays)


def test_real_runs_enter_S_and_keep_every_claim(run):
    plan, cert, arrays = run
    entries = direct_entries(plan, cert, arrays)
    Ng = plan.reference("deep", 0).horizon
    assert entries["entered_runs"] == 2 and all(t >= Ng for t in entries["first_entry"])
    claims = _claims(plan, cert, arrays)
    T = arrays["deep"]["x"].shape[1]
    for name in NAMES:
        c = claims[name]
        assert c.certified and c.checked > 0 and c.certified_steps == c.checked and c.violated == 0, name
    # x_t in S is checked from t_e to the last state, in both runs.
    assert claims["direct_in_S"].checked == sum(T - t for t in entries["first_entry"])


def _worst_row(F, g, x):
    slack = g - F @ x
    i = int(np.argmin(slack))
    return i, float(slack[i])


def test_one_state_just_outside_S_is_a_defect_with_its_exact_slack(run):
    plan, cert, arrays = run
    te = direct_entries(plan, cert, arrays)["first_entry"][0]
    S = cert["sets"]["direct"]["S"]
    F, g = np.asarray(S["A"]), np.asarray(S["b"])
    bad = copy.deepcopy(arrays)
    t = te + 40
    i, slack = _worst_row(F, g, bad["deep"]["x"][0, t])
    # Push x_t out of S across its closest face, 1e-6 beyond it (rows are unit vectors).
    bad["deep"]["x"][0, t] += (slack + 1e-6) * F[i] / np.linalg.norm(F[i]) ** 2
    c = _claims(plan, cert, bad)["direct_in_S"]
    assert c.violated == 1 and c.certified_violated == 1 and c.defect
    assert c.min_slack == pytest.approx(-1e-6, rel=1e-6, abs=1e-12)
    assert c.worst == {"controller": "deep", "run": 0, "t": t, "certified_step": True}


def test_leaving_the_ultimate_bound_is_a_defect(run):
    plan, cert, arrays = run
    direct = cert["sets"]["direct"]
    te = direct_entries(plan, cert, arrays)["first_entry"][1]
    A0 = np.asarray(direct["A_0"])
    FZ, gZ = np.asarray(direct["Z"]["A"]), np.asarray(direct["Z"]["b"])
    bad = copy.deepcopy(arrays)
    k = 120
    x = bad["deep"]["x"][1]
    free = np.linalg.matrix_power(A0, k) @ x[te]
    i, slack = _worst_row(FZ, gZ, x[te + k] - free)
    x[te + k] += (slack + 1e-4) * FZ[i] / np.linalg.norm(FZ[i]) ** 2
    c = _claims(plan, cert, bad)["direct_ultimate_bound"]
    assert c.violated >= 1 and c.defect and c.worst["t"] == te + k and c.worst["run"] == 1
    assert c.min_slack == pytest.approx(-1e-4, rel=1e-5)


def test_an_input_off_the_linear_law_is_a_defect(run):
    plan, cert, arrays = run
    te = direct_entries(plan, cert, arrays)["first_entry"][0]
    bad = copy.deepcopy(arrays)
    bad["deep"]["u_m"][0, te + 5] += 10 * LAW_TOL
    c = _claims(plan, cert, bad)["direct_linear_law"]
    assert c.violated == 1 and c.defect and c.worst["t"] == te + 5
    good = _claims(plan, cert, arrays)["direct_linear_law"]
    assert good.min_slack > 0


def test_no_claims_are_certified_when_the_route_is_not(run):
    plan, cert, arrays = run
    cert = copy.deepcopy(cert)
    cert["conditions"]["direct_invariance"]["verdict"] = "refuted"
    claims = _claims(plan, cert, arrays)
    for name in NAMES:
        assert not claims[name].certified and claims[name].certified_steps == 0
    # Without a proven S nothing is claimed at all.
    cert["sets"]["direct"]["S"]["proven"] = False
    assert direct_entries(plan, cert, arrays) is None and not set(NAMES) & set(_claims(plan, cert, arrays))


@pytest.mark.parametrize("d", [3])
def test_a_plant_the_route_was_not_built_on(wing_rock_path, d):
    """A 3-state, 2-input chain with a state-dependent h: certified route, runs enter S and never leave Z's bound."""
    import yaml

    from tests.deepmpc_verify.test_experiment import multi_input_config

    cfg = yaml.safe_load(multi_input_config(wing_rock_path, d))
    # A smaller uncertainty (the same shape) so that the route fits; a few runs from sampled initial states.
    cfg["uncertainty"]["model"]["h"] = ["0.03 + 0.02*sin(3*x1)", f"-0.025*cos(2*x{d})"]
    cfg["uncertainty"]["model"]["noise_bound"] = 0.005
    cfg["adaptive"]["W_bar"] = [0.02, 0.02]
    cfg["simulation"]["controllers"] = ["deep"]
    cert = dv.certify(cfg, runs=3, workers=1)
    data = cert.data
    assert data["conditions"]["direct_invariance"]["verdict"] == "certified"
    entries = data["simulation"]["direct_invariance"]
    assert entries["entered_runs"] == 3
    for name in NAMES:
        c = data["simulation"]["claims"][name]
        assert c["certified_steps"] > 0 and c["violated"] == 0, name
