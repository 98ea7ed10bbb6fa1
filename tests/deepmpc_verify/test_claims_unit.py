"""Unit tests of the claim bookkeeping (issue 16): exact counts, slacks and worst cases on hand-made data.

``Claim`` is fed slack arrays with known values; Lemma 3 and Proposition 1
are checked by ``_lemma_claims`` on a hand-made trajectory (with a stand-in
plan whose MPC and prior are trivial, so every slack is a hand value), and
end to end by ``check_claims`` on a real run of ``wing-rock-small`` with one
value of ``V`` replaced.
"""

from __future__ import annotations

import copy
from types import SimpleNamespace

import numpy as np
import pytest

from deepmpc_verify import claims as claims_mod
from deepmpc_verify.claims import CLAIM_RTOL, Claim, _tol, check_claims, defects
from tests.conftest import EXAMPLES


def _claim(holds: bool = True) -> Claim:
    return Claim("c", "lhs <= rhs", [("premise", holds)])


# --------------------------------------------------------------------------- Claim


def test_one_violation_at_a_certified_step_is_a_defect_with_its_exact_worst_case():
    c = _claim()
    c.add("deep", 3, [10, 11, 12, 13], [0.3, -1e-6, 0.5, 0.2], _tol(1.0))
    assert c.checked == 4 and c.certified_steps == 4
    assert c.violated == 1 and c.certified_violated == 1
    assert c.defect and defects({"c": c}) == ["c"]
    assert c.min_slack == -1e-6
    assert c.worst == {"controller": "deep", "run": 3, "t": 11, "certified_step": True}
    assert c.per_controller["deep"] == {"checked": 4, "certified_steps": 4, "violated": 1,
                                        "certified_violated": 1, "min_slack": -1e-6}
    assert c.violating_runs == {"deep": {3}} and c.uncertified_runs == {}
    assert not c.needs_statistics


def test_a_slack_within_the_tolerance_is_not_a_violation():
    c = _claim()
    c.add("deep", 0, [0, 1, 2], [0.7, -5e-8, 0.1], _tol(1.0))
    assert c.violated == 0 and c.certified_violated == 0 and not c.defect
    assert c.min_slack == -5e-8 and c.worst["t"] == 1
    assert c.violating_runs == {}
    # The bound itself: a slack of exactly -tol is within the tolerance (the test is slack < -tol).
    tol = float(_tol(1.0))
    c.add("deep", 1, [0, 1], [-tol, 0.5], tol)
    assert c.violated == 0 and c.min_slack == -tol
    c.add("deep", 2, [0], [np.nextafter(-tol, -1.0)], tol)
    assert c.violated == 1


def test_a_tie_keeps_the_first_worst_case():
    """Equal minimal slacks in two runs: the worst case is the first one seen (a deterministic report)."""
    c = _claim()
    c.add("deep", 0, [0, 1], [0.5, 0.25], _tol(1.0))
    c.add("deep", 1, [3, 4], [0.25, 0.75], _tol(1.0))
    assert c.worst == {"controller": "deep", "run": 0, "t": 1, "certified_step": True}
    c.add("tube", 0, [2], [0.25], _tol(1.0))
    assert c.worst["controller"] == "deep" and c.per_controller["tube"]["min_slack"] == 0.25


def test_run_count_is_the_simulated_runs_and_zero_for_a_controller_never_seen():
    c = _claim()
    assert c.run_count("deep") == 0 and c.violating_run_count("deep") == 0
    c.note_runs("deep", 5)
    c.add("deep", 7, [0], [1.0], _tol(1.0))  # more runs seen than noted: the larger count
    assert c.run_count("deep") == 5
    c.add("tube", 0, [0], [1.0], _tol(1.0))
    assert c.run_count("tube") == 1


def test_the_minimum_slack_and_worst_case_are_the_smallest_over_runs_and_controllers():
    c = _claim()
    c.add("deep", 0, [0, 1, 2], [0.4, 0.9, 0.25], _tol(1.0))
    assert c.min_slack == 0.25 and c.worst == {"controller": "deep", "run": 0, "t": 2, "certified_step": True}
    c.add("deep", 1, [5, 6, 7], [3.0, 0.125, 2.0], _tol(1.0))
    assert c.min_slack == 0.125 and c.worst == {"controller": "deep", "run": 1, "t": 6, "certified_step": True}
    c.add("tube", 0, [0, 1], [0.5, 0.2], _tol(1.0), certified_at=False)  # larger: the worst case stays
    assert c.min_slack == 0.125 and c.worst["run"] == 1 and c.worst["controller"] == "deep"
    c.add("tube", 1, [0, 1, 2], [0.05, 8.0, 0.06], _tol(1.0), certified_at=False)
    assert c.min_slack == 0.05 and c.worst == {"controller": "tube", "run": 1, "t": 0, "certified_step": False}
    assert c.per_controller["deep"]["min_slack"] == 0.125 and c.per_controller["tube"]["min_slack"] == 0.05
    assert c.checked == 11 and c.certified_steps == 6 and c.violated == 0
    assert c.per_controller["tube"]["certified_steps"] == 0


def test_a_violation_at_a_step_whose_premises_fail_is_counted_but_is_not_a_defect():
    c = _claim()
    c.add("deep", 2, [0, 1, 2, 3], [0.1, -0.3, 0.2, -0.05], _tol(1.0), certified_at=[True, False, True, False])
    assert c.checked == 4 and c.certified_steps == 2
    assert c.violated == 2 and c.certified_violated == 0 and not c.defect
    assert c.min_slack == -0.3 and c.worst == {"controller": "deep", "run": 2, "t": 1, "certified_step": False}
    assert c.uncertified_runs == {"deep": {2}} and c.violating_runs == {"deep": {2}}
    assert c.needs_statistics
    # The same slacks on a certified step: a defect.
    c.add("deep", 4, [0], [-0.01], _tol(1.0), certified_at=[True])
    assert c.certified_violated == 1 and c.defect and c.certified_steps == 3


def test_a_failed_certificate_premise_certifies_no_step():
    c = _claim(holds=False)
    c.add("deep", 0, [0, 1, 2], [0.1, -1.0, 0.3], _tol(1.0), certified_at=True)
    assert not c.certified and c.basis == "premise"
    assert c.checked == 3 and c.certified_steps == 0 and c.violated == 1 and not c.defect
    assert c.worst["certified_step"] is False and c.needs_statistics


def test_steps_after_a_divergence_are_not_checked():
    c = _claim()
    c.add("deep", 0, [0, 1, 2, 3], [0.5, 0.25, np.nan, -np.inf], _tol(1.0))
    assert c.checked == 2 and c.violated == 0 and c.min_slack == 0.25
    c.add("deep", 1, [0, 1], [np.nan, np.nan], _tol(1.0))
    assert c.checked == 2 and c.seen_runs == {"deep": {0, 1}} and c.run_count("deep") == 2


def test_the_tolerance_is_1e_7_relative_to_max_1_scale():
    assert CLAIM_RTOL == 1e-7
    np.testing.assert_allclose(_tol([0.5, 1.0, -3.0, 200.0]), [1e-7, 1e-7, 3e-7, 2e-5], rtol=1e-15, atol=0)
    # 1e-4 beyond the inequality at scale 1 is a violation (it would pass a tolerance of 1e-2).
    c = _claim()
    c.add("deep", 0, [0, 1], [1.0, -1e-4], _tol(1.0))
    assert c.violated == 1 and c.defect
    # Relative: at scale 200, -1.5e-5 is within, -2.5e-5 beyond.
    c = _claim()
    c.add("deep", 0, [0, 1], [-1.5e-5, -2.5e-5], _tol([200.0, 200.0]))
    assert c.violated == 1 and c.worst["t"] == 1


def test_statistics_count_violating_runs_over_all_simulated_runs():
    c = _claim()
    c.note_runs("deep", 10)
    c.add("deep", 0, [0, 1], [0.1, -0.2], _tol(1.0), certified_at=False)
    c.add("deep", 1, [0, 1], [0.1, 0.2], _tol(1.0), certified_at=False)
    c.add("deep", 2, [0], [-3.0], _tol(1.0), certified_at=False)
    assert c.run_count("deep") == 10 and c.violating_run_count("deep") == 2
    s = c.statistical("deep", 0.99)
    assert s["runs"] == 10 and s["violating_runs"] == 2 and s["runs_not_all_certified"] == 3
    assert 0.2 < s["violation_probability_upper"] < 1
    d = c.to_dict(0.99, "deep")
    assert d["checked"] == 5 and d["violated"] == 2 and d["certified_violated"] == 0 and not d["defect"]
    assert d["min_slack"] == -3.0 and d["worst"] == {"controller": "deep", "run": 2, "t": 0, "certified_step": False}
    assert d["per_controller"]["deep"]["runs"] == 10 and d["per_controller"]["deep"]["violating_runs"] == 2
    assert d["statistical"]["violating_runs"] == 2
    assert d["premises"] == [{"premise": "premise", "holds": True}]
    # A controller the claim never applied to gets no bound.
    assert c.statistical("tube", 0.99)["violating_runs"] is None


def test_a_claim_proven_at_every_step_gets_no_statistics():
    c = _claim()
    c.add("deep", 0, [0, 1], [0.1, 0.2], _tol(1.0))
    assert "statistical" not in c.to_dict(0.99, "deep")


# --------------------------------------------------------------------------- _lemma_claims on a hand-made run


class _Prior:
    """``g = 1`` (one state, one input): ``|g(x) v| = |v|``."""

    @staticmethod
    def matched_norms(x, v):
        return np.linalg.norm(v, axis=-1)


class _MPC:
    def __init__(self, values):
        self.values = values

    def solve(self, t, x0, ua):
        return SimpleNamespace(value=self.values[t])


# Constants of the hand-made certificate.
C_LVL, CBAR, GAMMA, C3, C1, C2 = 10.0, 1.0, 0.5, 2.0, 1.0, 2.0
NG = 1


def _lemma_run(V, h, inside_X=None, V_hat=None, monkeypatch=None):
    """``_lemma_claims`` on one run: ``x = 0``, ``u^m = u^a = 0`` (stage cost 0), ``|g u_tilde_t| = |h_t|``."""
    V = np.asarray(V, float)
    T = V.size
    h = np.asarray(h, float).reshape(T, 1)
    arr = {"x": np.zeros((1, T + 1, 1)), "u_a": np.zeros((1, T, 1)), "u_m": np.zeros((1, T, 1)),
           "h": h[None], "V": V[None], "predicted_next": np.zeros((1, T, 1))}
    plan = SimpleNamespace(dz=SimpleNamespace(Q=np.eye(1), R=np.eye(1), prior=_Prior()))
    values = {k: 0.0 for k in range(T + 1)} if V_hat is None else V_hat
    monkeypatch.setattr(claims_mod, "make_mpc", lambda plan, name, run: _MPC(values))
    made = {n: Claim(n, n, [("premise", True)]) for n in
            ("lemma_stability_i", "lemma_stability_iv", "proposition1_i", "proposition1_ii")}
    inside = np.ones(T + 1, bool) if inside_X is None else np.asarray(inside_X, bool)
    claims_mod._lemma_claims(plan, "deep", made, 0, arr, C_LVL, GAMMA, C3, C1, C2, CBAR, NG, inside)
    return made


# V_0 = 5 (before N_g), then V_1 = 0.8 <= c_bar but V_2 = 1.5 > c_bar: Proposition 1 (ii) fails at t = 1.
V_JUMP = [5.0, 0.8, 1.5, 0.5, 0.4]
H_JUMP = [0.0, 0.1, 0.2, 0.05, 0.0]


def test_proposition1_ii_a_jump_above_c_bar_from_inside_is_a_defect(monkeypatch):
    p = _lemma_run(V_JUMP, H_JUMP, monkeypatch=monkeypatch)["proposition1_ii"]
    # Checked at t in [N_g, T-1) with V_t <= c_bar: t = 1 (slack 1 - 1.5) and t = 3 (slack 1 - 0.4).
    assert p.checked == 2 and p.certified_steps == 2
    assert p.violated == 1 and p.certified_violated == 1 and p.defect
    assert p.min_slack == pytest.approx(-0.5, abs=1e-15)
    assert p.worst == {"controller": "deep", "run": 0, "t": 1, "certified_step": True}


def test_proposition1_ii_staying_below_c_bar_holds(monkeypatch):
    p = _lemma_run([5.0, 0.8, 0.9, 0.5, 0.7], H_JUMP, monkeypatch=monkeypatch)["proposition1_ii"]
    assert p.checked == 3 and p.violated == 0
    assert p.min_slack == pytest.approx(0.1, abs=1e-15) and p.worst["t"] == 1


def test_proposition1_ii_outside_X_is_checked_but_not_certified(monkeypatch):
    inside = [True, False, True, True, True, True]
    p = _lemma_run(V_JUMP, H_JUMP, inside_X=inside, monkeypatch=monkeypatch)["proposition1_ii"]
    assert p.checked == 2 and p.certified_steps == 1
    assert p.violated == 1 and p.certified_violated == 0 and not p.defect


def test_lemma3_iv_checks_the_next_value_against_gamma_V_plus_c3_g_u_tilde(monkeypatch):
    iv = _lemma_run(V_JUMP, H_JUMP, monkeypatch=monkeypatch)["lemma_stability_iv"]
    # t = 1, 2, 3 (V_t <= c): rhs = 0.5 V_t + 2 |h_t| = 0.6, 1.15, 0.35 against V_{t+1} = 1.5, 0.5, 0.4.
    assert iv.checked == 3 and iv.certified_steps == 3
    assert iv.violated == 2 and iv.certified_violated == 2 and iv.defect
    assert iv.min_slack == pytest.approx(-0.9, abs=1e-15)
    assert iv.worst == {"controller": "deep", "run": 0, "t": 1, "certified_step": True}
    assert iv.per_controller["deep"]["violated"] == 2


def test_lemma3_iv_holds_on_a_decrease_faster_than_gamma(monkeypatch):
    # rhs = 0.5 V_t + 2 |h_t| = 1.02, 0.22, 0.105 against V_{t+1} = 0.4, 0.2, 0.1: every step holds,
    # although V_t itself is above rhs at t = 1 (the claim is about V_{t+1}).
    c = _lemma_run([9.0, 2.0, 0.4, 0.2, 0.1], [0.0, 0.01, 0.01, 0.0025, 0.0], monkeypatch=monkeypatch)
    iv = c["lemma_stability_iv"]
    assert iv.checked == 3 and iv.violated == 0 and not iv.defect
    assert iv.min_slack == pytest.approx(0.005, abs=1e-15) and iv.worst["t"] == 3
    # A hair above rhs (2e-7 at scale 1) is a violation.
    c = _lemma_run([9.0, 2.0, 0.4, 0.2, 0.105 + 2e-7], [0.0, 0.01, 0.01, 0.0025, 0.0], monkeypatch=monkeypatch)
    assert c["lemma_stability_iv"].violated == 1 and c["lemma_stability_iv"].worst["t"] == 3


def test_proposition1_i_is_the_decrease_towards_c_bar(monkeypatch):
    p = _lemma_run(V_JUMP, H_JUMP, monkeypatch=monkeypatch)["proposition1_i"]
    # rhs = (c1/c2)(c_bar - V_t) = 0.1, -0.25, 0.25; V_{t+1} - V_t = 0.7, -1.0, -0.1.
    assert p.checked == 3 and p.violated == 1 and p.certified_violated == 1
    assert p.min_slack == pytest.approx(-0.6, abs=1e-15) and p.worst["t"] == 1
    # Large values decreasing fast enough hold: rhs = -1.5, -0.5, 0 against V_{t+1} - V_t = -2, -1, -0.1.
    p = _lemma_run([5.0, 4.0, 2.0, 1.0, 0.9], H_JUMP, monkeypatch=monkeypatch)["proposition1_i"]
    assert p.violated == 0 and p.min_slack == pytest.approx(0.1, abs=1e-15) and p.worst["t"] == 3


def test_lemma3_i_uses_the_predicted_value_and_the_stage_cost(monkeypatch):
    # x = u = 0: stage cost 0, slack V_t - V_hat(x_{t+1|t}) = 0.8 - 0.7, 1.5 - 1.8, 0.5 - 0.1.
    V_hat = {1: 0.0, 2: 0.7, 3: 1.8, 4: 0.1, 5: 0.0}
    i = _lemma_run(V_JUMP, H_JUMP, V_hat=V_hat, monkeypatch=monkeypatch)["lemma_stability_i"]
    assert i.checked == 3 and i.violated == 1
    assert i.min_slack == pytest.approx(-0.3, abs=1e-15) and i.worst["t"] == 2


def test_lemma3_i_solves_at_the_predicted_state_with_the_next_adaptive_input_and_charges_the_stage_cost(monkeypatch):
    """V_hat(x_{t+1|t}) is the MPC solved at time t + 1 from the predicted state with u^a_{t+1}, and the
    slack is -c_s(x_t, u^m_t) - (V_hat - V_t) with c_s = x^T Q x + u^T R u (Q = 2, R = 3 here)."""
    T = 5
    V = np.array([5.0, 4.0, 3.0, 2.0, 1.0])
    x = np.array([[0.0], [0.1], [0.2], [-0.3], [0.4], [0.0]])
    um = np.array([[0.0], [0.5], [-0.25], [0.125], [0.0]])
    ua = np.array([[0.0], [0.01], [0.02], [0.03], [0.04]])
    pred = np.array([[0.0], [1.5], [2.5], [3.5], [0.0]])
    calls = []

    class Recording:
        def solve(self, t, x0, u_a):
            calls.append((t, float(x0[0]), float(u_a[0])))
            return SimpleNamespace(value=0.5 * t)

    arr = {"x": x[None], "u_a": ua[None], "u_m": um[None], "h": np.zeros((1, T, 1)), "V": V[None],
           "predicted_next": pred[None]}
    plan = SimpleNamespace(dz=SimpleNamespace(Q=2 * np.eye(1), R=3 * np.eye(1), prior=_Prior()))
    monkeypatch.setattr(claims_mod, "make_mpc", lambda plan, name, run: Recording())
    made = {n: Claim(n, n, [("premise", True)]) for n in
            ("lemma_stability_i", "lemma_stability_iv", "proposition1_i", "proposition1_ii")}
    claims_mod._lemma_claims(plan, "deep", made, 0, arr, C_LVL, GAMMA, C3, C1, C2, CBAR, NG, np.ones(T + 1, bool))
    assert calls == [(2, 1.5, 0.02), (3, 2.5, 0.03), (4, 3.5, 0.04)]  # t = 1, 2, 3
    t = np.array([1, 2, 3])
    cs = 2 * x[t, 0] ** 2 + 3 * um[t, 0] ** 2
    slack = -cs - (0.5 * (t + 1) - V[t])
    c = made["lemma_stability_i"]
    assert c.checked == 3 and c.min_slack == pytest.approx(slack.min(), rel=1e-12)
    assert c.worst["t"] == int(t[np.argmin(slack)])


def test_lemma3_iv_needs_both_gamma_and_c3(monkeypatch):
    """Without a sound gamma or c3 there is no right side: Lemma 3 (iv) is not checked (and nothing fails)."""
    T = 5
    arr = {"x": np.zeros((1, T + 1, 1)), "u_a": np.zeros((1, T, 1)), "u_m": np.zeros((1, T, 1)),
           "h": np.zeros((1, T, 1)), "V": np.array(V_JUMP)[None], "predicted_next": np.zeros((1, T, 1))}
    plan = SimpleNamespace(dz=SimpleNamespace(Q=np.eye(1), R=np.eye(1), prior=_Prior()))
    monkeypatch.setattr(claims_mod, "make_mpc", lambda plan, name, run: _MPC({k: 0.0 for k in range(T + 1)}))
    for gamma, c3 in ((None, C3), (GAMMA, None)):
        made = {n: Claim(n, n, [("premise", True)]) for n in
                ("lemma_stability_i", "lemma_stability_iv", "proposition1_i", "proposition1_ii")}
        claims_mod._lemma_claims(plan, "deep", made, 0, arr, C_LVL, gamma, c3, C1, C2, CBAR, NG, np.ones(T + 1, bool))
        assert made["lemma_stability_iv"].checked == 0 and made["lemma_stability_i"].checked == 3


def test_one_step_in_X_c_is_checked(monkeypatch):
    c = _lemma_run([20.0, 20.0, 0.5, 20.0], [0.0] * 4, monkeypatch=monkeypatch)  # t in [1, 3): V_t <= c at t = 2
    assert c["lemma_stability_iv"].checked == 1 and c["proposition1_ii"].checked == 1


def test_proposition1_tolerances_scale_with_the_larger_of_V_and_c_bar(monkeypatch):
    """Proposition 1 (i) at V_t = 5 (> c_bar = 1): tolerance 5e-7, so 4e-7 past the bound holds and 6e-7 does
    not; Proposition 1 (ii) includes V_t = c_bar exactly."""
    # rhs = (c1/c2)(c_bar - V_t) = -2 at V_t = 5: V_{t+1} = 3 is on the bound.
    for by, flagged in ((4e-7, False), (6e-7, True)):
        p = _lemma_run([0.0, 5.0, 3.0 + by, 0.0], [0.0] * 4, monkeypatch=monkeypatch)["proposition1_i"]
        assert (p.violated == 1) is flagged, by
    p = _lemma_run([0.0, CBAR, 0.5, 0.25, 0.0], [0.0] * 5, monkeypatch=monkeypatch)["proposition1_ii"]
    assert p.checked == 3


def test_only_steps_from_N_g_with_V_at_most_c_are_checked(monkeypatch):
    c = _lemma_run([0.1, 11.0, 0.5, 20.0, 0.3, 0.2], [0.0] * 6, monkeypatch=monkeypatch)
    # t in [1, 5): V_t <= 10 at t = 2, 4.
    assert c["lemma_stability_iv"].checked == 2 and c["proposition1_i"].checked == 2
    # Proposition 1 (ii) at t = 2, 4 (V_t <= c_bar): 0.5 -> 20 violates.
    assert c["proposition1_ii"].checked == 2 and c["proposition1_ii"].violated == 1
    assert c["proposition1_ii"].min_slack == pytest.approx(-19.0) and c["proposition1_ii"].worst["t"] == 2
    # V_t = c exactly is in X_c(0): checked.
    c = _lemma_run([0.1, 11.0, C_LVL, 0.5, 0.3], [0.0] * 5, monkeypatch=monkeypatch)  # t = 2, 3 of [1, 4)
    assert c["lemma_stability_iv"].checked == 2 and c["proposition1_i"].checked == 2


# --------------------------------------------------------------------------- check_claims end to end


@pytest.fixture(scope="module")
def real_run():
    import deepmpc_verify as dv

    plan = dv.design(EXAMPLES / "wing-rock-small.yaml", controllers=["deep"])
    cert = dv.prove(plan).data
    arrays = dv.simulate(plan, runs=1, workers=1).arrays
    return plan, cert, arrays


def _late_step(plan, cert, arrays):
    """A step ``t >= N_g`` of the run where ``V_t <= c_bar`` and ``x_t, x_{t+1}`` are in ``X``."""
    V = arrays["deep"]["V"][0]
    Ng = plan.reference("deep", 0).horizon
    cbar = cert["constants"]["c_bar"]["sound"]
    t = Ng + 40
    assert V[t] <= cbar and V.size > t + 2
    return t


def test_check_claims_counts_the_simulated_runs_and_stops_at_a_divergence(real_run):
    """One simulated run: every claim counts one run. A run that diverges (NaN from step t on) is checked up
    to its last finite step."""
    plan, cert, arrays = real_run
    claims = check_claims(plan, cert, arrays)
    for name, c in claims.items():
        if "deep" in c.per_controller:
            assert c.run_count("deep") == 1, name
    T = arrays["deep"]["u"].shape[1]
    bad = copy.deepcopy(arrays)
    bad["deep"]["x"][0, 100:] = np.nan
    c = check_claims(plan, cert, bad)["x_in_X"]
    assert c.checked == 100 and c.violated == 0 and claims["x_in_X"].checked == T + 1


def test_x_in_X_is_certified_from_the_first_step_from_N_g_with_V_at_most_c(real_run):
    """The step premise of x_in_X: V_m(x_s) <= c at some N_g <= s <= t. With V above c everywhere except
    V_(N_g) = c exactly (and a small V before N_g, which does not count), the certified steps are t >= N_g; a
    controller other than the certified one has none."""
    plan, cert, arrays = real_run
    assert check_claims(plan, cert, arrays)["x_in_X"].certified
    cert = copy.deepcopy(cert)  # Proposition 1 alone: the direct route (certified here too) would also start at N_g
    cert["conditions"]["direct_invariance"]["verdict"] = "inconclusive"
    c_lvl = cert["constants"]["c"]["sound"]
    Ng = plan.reference("deep", 0).horizon
    T = arrays["deep"]["u"].shape[1]
    bad = copy.deepcopy(arrays)
    V = bad["deep"]["V"][0]
    V[:] = 2 * c_lvl
    V[Ng] = c_lvl
    V[Ng - 5] = 0.0
    c = check_claims(plan, cert, bad)["x_in_X"]
    assert c.checked == T + 1 and c.certified_steps == T + 1 - Ng
    V[Ng] = np.nextafter(c_lvl, np.inf)  # one double above c: never in X_c(0) after N_g
    V[Ng + 7] = c_lvl
    assert check_claims(plan, cert, bad)["x_in_X"].certified_steps == T + 1 - (Ng + 7)
    other = copy.deepcopy(cert)
    other["controller"] = "tube"
    assert check_claims(plan, other, arrays)["x_in_X"].certified_steps == 0


def test_x_in_X_is_certified_from_t0_on_a_run_whose_transient_is_proven(real_run):
    """With the run's transient proven every step is certified (then the direct route); without it, the direct
    route certifies from the first step t >= N_g with x_t surely in S; with neither route, none."""
    from deepmpc_verify.safety import run_transients

    plan, cert, arrays = real_run
    T = arrays["deep"]["u"].shape[1]
    Ng = plan.reference("deep", 0).horizon
    tr = run_transients(plan, cert, 1, arrays)
    assert tr.proven(0)
    assert check_claims(plan, cert, arrays, tr)["x_in_X"].certified_steps == T + 1
    entry = check_claims(plan, cert, arrays)["x_in_X"].certified_steps
    assert Ng <= T + 1 - entry < T + 1
    none = copy.deepcopy(cert)
    for name in ("direct_invariance", "proposition1"):
        none["conditions"][name]["verdict"] = "inconclusive"
    c = check_claims(plan, none, arrays, tr)["x_in_X"]
    assert not c.certified and c.certified_steps == 0


def test_the_real_run_keeps_every_lemma_claim(real_run):
    plan, cert, arrays = real_run
    claims = check_claims(plan, cert, arrays)
    for name in ("lemma_stability_i", "lemma_stability_iv", "proposition1_i", "proposition1_ii"):
        c = claims[name]
        assert c.certified and c.checked > 0 and c.certified_steps == c.checked and c.violated == 0, name


def test_check_claims_flags_a_jump_above_c_bar_after_N_g(real_run):
    plan, cert, arrays = real_run
    t = _late_step(plan, cert, arrays)
    cbar = cert["constants"]["c_bar"]["sound"]
    bad = copy.deepcopy(arrays)
    bad["deep"]["V"][0, t + 1] = cbar + 0.5
    c = check_claims(plan, cert, bad)["proposition1_ii"]
    assert c.certified and c.violated == 1 and c.certified_violated == 1 and c.defect
    assert c.min_slack == pytest.approx(-0.5, rel=1e-12)
    assert c.worst == {"controller": "deep", "run": 0, "t": t, "certified_step": True}
    # Without the certified Proposition 1 the same step is only an uncertified violation.
    weak = copy.deepcopy(cert)
    weak["conditions"]["proposition1"]["verdict"] = "refuted"
    c = check_claims(plan, weak, bad)["proposition1_ii"]
    assert not c.certified and c.violated == 1 and c.certified_steps == 0 and not c.defect


def test_check_claims_flags_lemma3_iv_above_its_bound(real_run):
    plan, cert, arrays = real_run
    t = _late_step(plan, cert, arrays)
    k = cert["constants"]
    gamma, c3 = k["gamma"]["sound"], k["c3"]["sound"]
    a = arrays["deep"]
    B = np.asarray(plan.dz.prior.B, float)
    g_ut = float(np.linalg.norm(B @ (a["u_a"][0, t] + a["h"][0, t])))
    rhs = gamma * a["V"][0, t] + c3 * g_ut
    bad = copy.deepcopy(arrays)
    bad["deep"]["V"][0, t + 1] = rhs + 1e-3
    c = check_claims(plan, cert, bad)["lemma_stability_iv"]
    assert c.certified and c.certified_violated >= 1 and c.defect
    assert c.worst == {"controller": "deep", "run": 0, "t": t, "certified_step": True}
    assert c.min_slack == pytest.approx(-1e-3, rel=1e-9)
    ok = check_claims(plan, cert, arrays)["lemma_stability_iv"]
    assert ok.violated == 0 and ok.checked == c.checked
    # A tripwire breach of c3 takes the premise away: no defect.
    tripped = copy.deepcopy(cert)
    tripped.setdefault("tripwire", {})["not_certifiable"] = ["c3"]
    c = check_claims(plan, tripped, bad)["lemma_stability_iv"]
    assert not c.certified and not c.defect and c.violated >= 1


# --------------------------------------------------------------------------- every per-step claim, violated by a known amount

def _inject(plan, arrays, claim: str, t: int, by: float):
    """A copy of the arrays where ``claim`` is beaten by exactly ``by`` at step ``t`` (run 0 of deep)."""
    from deepmpc_verify.claims import disturbance_norms

    bad = copy.deepcopy(arrays)
    a = bad["deep"]
    dz, ing = plan.dz, plan.ingredients["deep"]
    if claim == "x_in_X":
        a["x"][0, t, 1] = dz.x_max[1] + by
    elif claim == "u_in_U":
        a["u"][0, t, 0] = -(dz.u_max[0] + by)
    elif claim == "first_input":
        a["u_m"][0, t, 0] = dz.u_max[0] + by - a["u_a"][0, t, 0]
    elif claim == "later_inputs":
        a["mpc_inputs"][0, t, 1, 0] = -(ing.u_prime[0] + by)  # u^m_{t+1|t}, the first of the later inputs
    elif claim == "ua_bound":
        a["u_a"][0, t, 0] = ing.bounds.ua_max_i[0] + by
        a["u"][0, t, 0] = a["u_m"][0, t, 0] + a["u_a"][0, t, 0]
    elif claim == "K_column_norms":
        a["K_norms"][0, t, 0] = dz.W_bar[0] + by
    elif claim == "disturbance_bound":
        # |g (u^a + h)| = w'_max + by, with the state unchanged (inside X).
        w = ing.bounds.w_prime_max_refined
        g = disturbance_norms(dz, a["x"][0, t : t + 2], np.ones((1, 1)), np.zeros((1, 1)))[0]
        a["h"][0, t, 0] = (w + by) / g - a["u_a"][0, t, 0]
    return bad


PER_STEP = ["x_in_X", "u_in_U", "first_input", "later_inputs", "ua_bound", "K_column_norms", "disturbance_bound"]


@pytest.mark.parametrize("claim", PER_STEP)
def test_each_per_step_claim_flags_an_injected_violation_with_its_exact_slack(real_run, claim):
    """The slack of each claim is its bound minus the observed value: a violation by 1e-3 is found at its step
    with slack -1e-3 (a wrong sign, min/max or bound in the slack would not give that), 1e-5 and 1.5e-7 too
    (past the tolerance of 1e-7 relative to max(1, bound), not past twice it), and the unmodified run has none."""
    plan, cert, arrays = real_run
    base = check_claims(plan, cert, arrays)[claim]
    assert base.violated == 0 and base.checked > 0
    t = _late_step(plan, cert, arrays)
    for by in (1e-3, 1e-5, 1.5e-7):
        c = check_claims(plan, cert, _inject(plan, arrays, claim, t, by))[claim]
        assert c.violated == 1, (claim, by)
        assert c.min_slack == pytest.approx(-by, rel=1e-6, abs=1e-12), (claim, by)
        assert c.worst["run"] == 0 and c.worst["t"] == t and c.worst["controller"] == "deep"


def test_later_inputs_leave_out_the_first_input_of_the_sequence(real_run):
    """The first input u^m_{t|t} is bounded by first_input (|u^m + u^a| <= u_max), not by U': an excess of it
    over U' alone is no later_inputs violation; the last input of the sequence is one."""
    plan, cert, arrays = real_run
    t = _late_step(plan, cert, arrays)
    u_prime = plan.ingredients["deep"].u_prime[0]
    bad = copy.deepcopy(arrays)
    bad["deep"]["mpc_inputs"][0, t, 0, 0] = u_prime + 1e-3
    assert check_claims(plan, cert, bad)["later_inputs"].violated == 0
    bad = copy.deepcopy(arrays)
    bad["deep"]["mpc_inputs"][0, t, -1, 0] = u_prime + 1e-3
    c = check_claims(plan, cert, bad)["later_inputs"]
    assert c.violated == 1 and c.min_slack == pytest.approx(-1e-3, rel=1e-9)


def test_a_state_on_the_boundary_of_X_is_inside_for_the_disturbance_bound(real_run):
    """The disturbance bound's step premise x_t in X is an exact comparison that includes the boundary: a
    violation at a state exactly on it is certified, one a double outside is not."""
    plan, cert, arrays = real_run
    t = _late_step(plan, cert, arrays)
    base = check_claims(plan, cert, arrays)["disturbance_bound"]
    assert base.certified
    for x1, certified_step in ((plan.dz.x_max[1], True), (np.nextafter(plan.dz.x_max[1], np.inf), False)):
        bad = _inject(plan, arrays, "disturbance_bound", t, 1e-3)
        bad["deep"]["x"][0, t, 1] = x1
        c = check_claims(plan, cert, bad)["disturbance_bound"]
        assert c.violated == 1 and c.worst["t"] == t
        assert c.worst["certified_step"] is certified_step and c.certified_violated == int(certified_step)


def test_x_in_X_is_checked_at_the_final_state_too(real_run):
    """x has T + 1 rows: the state after the last input is a state of the run."""
    plan, cert, arrays = real_run
    bad = copy.deepcopy(arrays)
    T = bad["deep"]["u"].shape[1]
    bad["deep"]["x"][0, T, 0] = plan.dz.x_min[0] - 1e-4
    c = check_claims(plan, cert, bad)["x_in_X"]
    assert c.violated == 1 and c.worst["t"] == T and c.min_slack == pytest.approx(-1e-4, rel=1e-9)


def test_the_state_tolerance_is_relative_to_the_largest_state_bound(real_run):
    """x_max = (pi/6, pi/3): the tolerance is 1e-7 pi/3 = 1.047e-7, so 1.03e-7 outside X is within it and 1.06e-7
    is not (with the smallest bound, pi/6 < 1, it would be 1e-7)."""
    plan, cert, arrays = real_run
    t = _late_step(plan, cert, arrays)
    assert plan.dz.x_max.max() == pytest.approx(np.pi / 3) and plan.dz.x_max.min() < 1
    for by, flagged in ((1.03e-7, False), (1.06e-7, True)):
        c = check_claims(plan, cert, _inject(plan, arrays, "x_in_X", t, by))["x_in_X"]
        assert (c.violated == 1) is flagged, by


@pytest.mark.parametrize("which", ["x", "u"])
def test_the_reference_claims_flag_a_reference_outside_its_sets_from_its_first_step(real_run, monkeypatch, which):
    """reference_in_X_r covers x^r_1 .. x^r_(N_g - 1), reference_in_U_r u^r_0 .. u^r_(N_g - 1): a reference that
    leaves X_r at x^r_3 (or U_r at u^r_2) by 1e-3 is one violation at that step with slack -1e-3."""
    import dataclasses

    plan, cert, arrays = real_run
    ref = plan.reference("deep", 0)
    gov = plan.sets("deep", 0)
    x, u = ref.x.copy(), ref.u.copy()
    if which == "x":
        x[3, 0] = gov.hi[0] + 1e-3
        x[0, 0] = gov.hi[0] + 1.0  # the claim is for t >= 1: the governor does not constrain x^r_0
    else:
        u[2, 0] = -(gov.u_r[0] + 1e-3)
    bad = dataclasses.replace(ref, x=x, u=u)
    monkeypatch.setattr(plan, "reference", lambda name, run: bad)
    c = check_claims(plan, cert, arrays)["reference_in_X_r" if which == "x" else "reference_in_U_r"]
    assert c.violated == 1 and c.worst["t"] == (3 if which == "x" else 2)
    assert c.min_slack == pytest.approx(-1e-3, rel=1e-9)
    assert c.checked == (ref.horizon - 1 if which == "x" else ref.horizon)
    if which == "u":  # u^r_0 is an input of the plan: checked
        u[2, 0] = 0.0
        u[0, 0] = gov.u_r[0] + 1e-3
        bad = dataclasses.replace(ref, x=x, u=u)
        c = check_claims(plan, cert, arrays)["reference_in_U_r"]
        assert c.violated == 1 and c.worst["t"] == 0


@pytest.mark.parametrize("which", ["x", "u"])
def test_the_reference_claims_have_a_tolerance_of_1e_6(real_run, monkeypatch, which):
    """The governor's QP meets its constraints to about 1e-8: 0.9e-6 outside its set is within the claims'
    absolute tolerance of 1e-6, 1.1e-6 is not."""
    import dataclasses

    plan, cert, arrays = real_run
    ref, gov = plan.reference("deep", 0), plan.sets("deep", 0)
    for by, flagged in ((1.1e-6, True), (0.9e-6, False)):
        x, u = ref.x.copy(), ref.u.copy()
        if which == "x":
            x[2, 1] = gov.lo[1] - by
        else:
            u[4, 0] = gov.u_r[0] + by
        bad = dataclasses.replace(ref, x=x, u=u)
        monkeypatch.setattr(plan, "reference", lambda name, run: bad)
        c = check_claims(plan, cert, arrays)["reference_in_X_r" if which == "x" else "reference_in_U_r"]
        assert (c.violated == 1) is flagged, by


def test_lemma2_i_flags_a_terminal_state_outside_X_f_at_a_step_with_V_at_most_c(real_run):
    """Lemma 2 (i): where V_m(x_t) <= c, c_f(x_{t+N|t} - x^r_{t+N}) <= alpha. A terminal prediction with
    c_f = alpha + 1e-4 there is one violation with slack -1e-4; the same at a step with V_m(x_t) > c is not checked."""
    plan, cert, arrays = real_run
    c = cert["constants"]["c"]["sound"]
    ing = plan.ingredients["deep"]
    alpha, Q_f, N = float(ing.terminal.alpha), ing.terminal.Q_f, plan.dz.N
    V = arrays["deep"]["V"][0]
    T = V.size
    ref = plan.reference("deep", 0)
    xr_N = ref.states(0, T + N + 1)[N:N + T]
    base = check_claims(plan, cert, arrays)["lemma_value_i"]
    assert base.checked > 0 and base.violated == 0
    inside = np.flatnonzero(V <= c)
    t = int(inside[len(inside) // 2])
    v = np.array([1.0, -0.5])
    s = np.sqrt((alpha + 1e-4) / (v @ Q_f @ v))
    bad = copy.deepcopy(arrays)
    bad["deep"]["terminal"][0, t] = xr_N[t] + s * v
    got = check_claims(plan, cert, bad)["lemma_value_i"]
    assert got.violated == 1 and got.worst["t"] == t
    assert got.min_slack == pytest.approx(-1e-4, rel=1e-6)
    outside = np.flatnonzero(V > c)
    if outside.size:
        t2 = int(outside[0])
        bad2 = copy.deepcopy(arrays)
        bad2["deep"]["terminal"][0, t2] = xr_N[t2] + s * v
        assert check_claims(plan, cert, bad2)["lemma_value_i"].violated == 0


def test_lemma2_i_uses_the_error_to_the_reference_and_includes_V_equal_c_and_c_equal_alpha(real_run):
    """Where x^r_{t+N} != 0 the error term - x^r matters (not term + x^r); a step with V_m(x_t) = c exactly is
    checked; and c = alpha (the tube reaching the terminal set) still certifies the step."""
    plan, cert, arrays = real_run
    c = cert["constants"]["c"]["sound"]
    ing = plan.ingredients["deep"]
    alpha, Q_f, N = float(ing.terminal.alpha), ing.terminal.Q_f, plan.dz.N
    T = arrays["deep"]["V"].shape[1]
    xr_N = plan.reference("deep", 0).states(0, T + N + 1)[N:N + T]
    t = int(np.flatnonzero(np.linalg.norm(xr_N, axis=1) > 1e-3)[0])
    v = np.array([1.0, -0.5])
    s = np.sqrt((alpha + 1e-4) / (v @ Q_f @ v))
    bad = copy.deepcopy(arrays)
    bad["deep"]["V"][0, t] = c  # V_m(x_t) = c: inside the tube's level
    bad["deep"]["terminal"][0, t] = xr_N[t] + s * v
    got = check_claims(plan, cert, bad)["lemma_value_i"]
    assert got.violated == 1 and got.worst["t"] == t and got.min_slack == pytest.approx(-1e-4, rel=1e-6)
    assert got.certified_violated == 1
    at_alpha = copy.deepcopy(cert)
    at_alpha["constants"]["c"]["sound"] = alpha
    bad["deep"]["V"][0, t] = alpha
    got = check_claims(plan, at_alpha, bad)["lemma_value_i"]
    assert got.violated >= 1 and got.certified_violated >= 1 and got.worst["t"] == t


def test_direct_entries_is_the_first_step_from_N_g_with_the_state_in_S_before_the_last_state():
    """t_e = the first t >= N_g with x_t surely in S, for t < T (the last state has no input): checked on a box S
    and hand-made runs against the entries read off by hand."""
    from types import SimpleNamespace

    from deepmpc_verify.claims import direct_entries

    plan = SimpleNamespace(reference=lambda name, run: SimpleNamespace(horizon=3))
    box = {"A": [[1, 0], [-1, 0], [0, 1], [0, -1]], "b": [1, 1, 1, 1], "proven": True}
    cert = {"controller": "deep", "sets": {"direct": {"S": box}}}
    T = 8
    x = np.full((4, T + 1, 2), 5.0)  # outside S everywhere ...
    x[0, [1, 5, 6, 8]] = 0.5         # ... inside before N_g (1), then at 5 and 6, and at the last state
    x[1, T] = 0.0                    # only the last state: no entry
    x[2, 7] = [1.0 - 2**-49, -1.0 + 2**-49]  # just inside at t = T - 1, by more than the rounding bound
    x[2, 6] = [1.0, -1.0]            # on the boundary at t = 6: not surely inside (decided conservatively)
    x[3, 4] = [1.0 + 2**-52, 0.0]    # one ulp outside at t = 4: no entry
    got = direct_entries(plan, cert, {"deep": {"x": x}})
    assert got["first_entry"] == [5, None, 7, None]
    assert got["runs"] == 4 and got["entered_runs"] == 2 and got["controller"] == "deep"
    assert direct_entries(plan, {"controller": "deep", "sets": {"direct": {"S": dict(box, proven=False)}}},
                          {"deep": {"x": x}}) is None
    assert direct_entries(plan, cert, {"shallow": {"x": x}}) is None


# --------------------------------------------------------------------------- two inputs of different bounds

@pytest.fixture(scope="module")
def two_input_run():
    """A 3-state, 2-input chain (tests/deepmpc_verify/test_experiment.py) with bounds that differ per input,
    u_max = (1.5, 6) and W_bar = (0.2, 1.2): each claim's tolerance is 1e-7 max(1, largest bound), and a
    slack is the minimum over both inputs."""
    import yaml

    import deepmpc_verify as dv
    from tests.deepmpc_verify.test_experiment import multi_input_config

    cfg = yaml.safe_load(multi_input_config(EXAMPLES / "wing-rock.yaml", 3))
    cfg["constraints"]["u_max"] = [1.5, 6.0]
    cfg["adaptive"]["W_bar"] = [0.2, 1.2]
    cfg["simulation"].update(steps=120, controllers=["deep"])
    plan = dv.design(cfg)
    cert = dv.prove(plan).data
    arrays = dv.simulate(plan, runs=1, workers=1).arrays
    return plan, cert, arrays


def _two_input_bound(plan, claim):
    """The per-input bound of ``claim`` and the scale of its tolerance."""
    dz, ing = plan.dz, plan.ingredients["deep"]
    bound = {"u_in_U": dz.u_max, "first_input": dz.u_max, "later_inputs": ing.u_prime,
             "ua_bound": ing.bounds.ua_max_i, "K_column_norms": dz.W_bar}[claim]
    scale = 1.0 if claim == "ua_bound" else max(1.0, bound.max())  # ua_bound: a tolerance of 1e-7
    return bound, scale


@pytest.mark.parametrize("claim", ["u_in_U", "first_input", "later_inputs", "ua_bound", "K_column_norms"])
@pytest.mark.parametrize("i", [0, 1])
def test_per_input_claims_take_the_worst_input_and_the_largest_bound_as_scale(two_input_run, claim, i):
    plan, cert, arrays = two_input_run
    bound, scale = _two_input_bound(plan, claim)
    assert bound[1] > 1.15 * max(1.0, bound[0])  # so that the scale of the largest bound is seen
    assert check_claims(plan, cert, arrays)[claim].violated == 0
    t = 50
    for by, flagged in ((1e-3, True), (1.1e-7 * scale, True), (0.9e-7 * scale, False)):
        bad = copy.deepcopy(arrays)
        a = bad["deep"]
        if claim == "u_in_U":
            a["u"][0, t, i] = bound[i] + by
        elif claim == "first_input":
            a["u_m"][0, t, i] = -(bound[i] + by) - a["u_a"][0, t, i]
        elif claim == "later_inputs":
            a["mpc_inputs"][0, t, 2, i] = bound[i] + by
        elif claim == "ua_bound":
            a["u_a"][0, t, i] = -(bound[i] + by)
        else:
            a["K_norms"][0, t, i] = bound[i] + by
        c = check_claims(plan, cert, bad)[claim]
        assert (c.violated == 1) is flagged, (claim, i, by)
        if flagged:
            assert c.worst["t"] == t and c.min_slack == pytest.approx(-by, rel=1e-6)


@pytest.mark.parametrize("i", [0, 1])
def test_the_reference_input_claim_takes_the_worst_input(two_input_run, monkeypatch, i):
    import dataclasses

    plan, cert, arrays = two_input_run
    ref, gov = plan.reference("deep", 0), plan.sets("deep", 0)
    u = ref.u.copy()
    u[3, i] = gov.u_r[i] + 1e-3
    bad = dataclasses.replace(ref, u=u)
    monkeypatch.setattr(plan, "reference", lambda name, run: bad)
    c = check_claims(plan, cert, arrays)["reference_in_U_r"]
    assert c.violated == 1 and c.worst["t"] == 3 and c.min_slack == pytest.approx(-1e-3, rel=1e-9)


# --------------------------------------------------------------------------- the direct route's claims, hand-made

def _direct_case_general():
    """Two runs of a 2-state, 2-input plant with asymmetric S = {-1 <= x_1 <= 3, -0.4 <= x_2 <= 0.5} and
    Z = {-1 <= z_1 <= 2, -0.05 <= z_2 <= 0.1}, entering S at different states (t_e = 2 and 3)."""
    A0 = np.diag([0.5, 0.25])
    K0 = np.array([[-1.0, -2.0], [4.0, 10.0]])
    T = 6
    x = np.zeros((2, T + 1, 2))
    x[:, :2] = 9.0
    x[1, 2] = 9.0
    z = [np.array([[0.0, 0.0], [0.4, 0.09], [-0.9, -0.04], [0.0, 0.0], [1.99, 0.0]]),
         np.array([[0.0, 0.0], [-0.6, 0.09], [1.9, -0.04], [0.5, 0.0]])]
    frees = []
    for run, (te, x_te) in enumerate([(2, [2.5, 0.45]), (3, [-0.5, -0.3])]):
        free = [np.array(x_te)]
        for _ in range(T - te):
            free.append(A0 @ free[-1])
        frees.append(np.array(free))
        x[run, te:] = frees[-1] + z[run]
    um = np.einsum("rti,ji->rtj", x[:, :T], K0)
    rows = [[1, 0], [-1, 0], [0, 1], [0, -1]]
    cert = {"controller": "deep", "conditions": {"direct_invariance": {"verdict": "certified"}},
            "bounds": {"h_bound": {"assumed": False}},
            "sets": {"direct": {"S": {"A": rows, "b": [3.0, 1.0, 0.5, 0.4], "proven": True},
                                "Z": {"A": rows, "b": [2.0, 1.0, 0.1, 0.05], "proven": True},
                                "A_0": A0.tolist(), "K_0": K0.tolist()}}}
    plan = SimpleNamespace(reference=lambda name, run: SimpleNamespace(horizon=2))
    return plan, cert, {"deep": {"x": x, "u_m": um}}, frees


def test_the_direct_claims_on_asymmetric_sets_two_runs_and_two_inputs():
    """Each slack against its hand value: the sets are not symmetric (so g - F x is not g + F x in disguise),
    the runs enter at different states (each run's free response starts at its own x_(t_e)), and the
    linear law's gap and scale are the largest over both inputs."""
    plan, cert, arrays, frees = _direct_case_general()
    made = _direct(plan, cert, arrays)
    for c in made.values():
        assert c.violated == 0 and c.run_count("deep") == 2, c.name
    x = arrays["deep"]["x"]
    S_slack = min(np.min([3 - x[r, te:, 0], x[r, te:, 0] + 1, 0.5 - x[r, te:, 1], x[r, te:, 1] + 0.4])
                  for r, te in ((0, 2), (1, 3)))
    assert made["direct_in_S"].min_slack == pytest.approx(S_slack, rel=1e-12)
    assert made["direct_in_S"].checked == 5 + 4
    # z = x - free: the smallest margin is 0.01 (z = 1.99 -> 2, z = 0.09 -> 0.1, z = -0.04 -> -0.05).
    assert made["direct_ultimate_bound"].min_slack == pytest.approx(0.01, rel=1e-9)
    # Past the lower side of S in x_2 by 1e-3 at t = 4 of run 1; past Z's lower side in z_2 at t = 5 of run 0.
    bad = copy.deepcopy(arrays)
    bad["deep"]["x"][1, 4, 1] = -0.4 - 1e-3
    c = _direct(plan, cert, bad)["direct_in_S"]
    assert c.violated == 1 and c.worst == {"controller": "deep", "run": 1, "t": 4, "certified_step": True}
    assert c.min_slack == pytest.approx(-1e-3, rel=1e-6)
    bad = copy.deepcopy(arrays)
    bad["deep"]["x"][0, 5, 1] = frees[0][3, 1] - 0.05 - 1e-3
    c = _direct(plan, cert, bad)["direct_ultimate_bound"]
    assert c.violated == 1 and c.worst["run"] == 0 and c.worst["t"] == 5
    assert c.min_slack == pytest.approx(-1e-3, rel=1e-6)
    # The law: a gap of 1.1e-6 max(1, max_i |u^m_i|) in either input is flagged, 0.9e-6 of it is not.
    um = arrays["deep"]["u_m"]
    t = 3
    scale = max(1.0, np.abs(um[0, t]).max())
    assert np.abs(um[0, t]).max() > 1.2 * max(1.0, np.abs(um[0, t]).min())
    for i in (0, 1):
        for frac, flagged in ((1.1, True), (0.9, False)):
            bad = copy.deepcopy(arrays)
            bad["deep"]["u_m"][0, t, i] += frac * 1e-6 * scale
            c = _direct(plan, cert, bad)["direct_linear_law"]
            assert (c.violated == 1) is flagged, (i, frac)


def _direct_case():
    """A 2-state, 1-input run entering the box S = {|x_1| <= 3, |x_2| <= 1/2} at t_e = 2 = N_g, with
    x_t = A_0^(t - 2) x_2 + z_t for z_t in Z = {|z_1| <= 2, |z_2| <= 1/10} and u^m_t = K_0 x_t exactly."""
    A0 = np.diag([0.5, 0.25])
    K0 = np.array([[-1.0, -2.0]])
    T = 8
    x = np.zeros((1, T + 1, 2))
    x[0, :2] = [9.0, 9.0]  # outside S before N_g
    free = [np.array([2.0, 0.2])]
    for _ in range(T - 2):
        free.append(A0 @ free[-1])
    z = np.array([[0.0, 0.0], [0.5, 0.05], [-1.0, 0.02], [1.5, -0.05], [0.3, 0.0], [-0.2, 0.01], [0.1, 0.0]])
    x[0, 2:] = np.array(free) + z
    um = x[0, :T] @ K0.T
    box = lambda a, b: {"A": [[1, 0], [-1, 0], [0, 1], [0, -1]], "b": [a, a, b, b], "proven": True}
    cert = {"controller": "deep", "conditions": {"direct_invariance": {"verdict": "certified"}},
            "bounds": {"h_bound": {"assumed": False}},
            "sets": {"direct": {"S": box(3.0, 0.5), "Z": box(2.0, 0.1), "A_0": A0.tolist(), "K_0": K0.tolist()}}}
    plan = SimpleNamespace(reference=lambda name, run: SimpleNamespace(horizon=2))
    return plan, cert, {"deep": {"x": x, "u_m": um[None]}}, np.array(free)


def _direct(plan, cert, arrays):
    made: dict = {}
    claims_mod._direct_claims(plan, cert, arrays, made)
    return made


def test_the_direct_claims_hold_on_a_run_that_keeps_them():
    plan, cert, arrays, _ = _direct_case()
    made = _direct(plan, cert, arrays)
    assert set(made) == {"direct_in_S", "direct_ultimate_bound", "direct_linear_law"}
    for c in made.values():
        assert c.certified and c.violated == 0 and c.checked > 0, c.name
    assert made["direct_in_S"].checked == 7  # t = 2 .. 8, the final state included
    assert made["direct_linear_law"].checked == 6  # t = 2 .. 7 (inputs)
    # The slack is the smallest margin over the rows of S and the steps.
    x = arrays["deep"]["x"][0, 2:]
    assert made["direct_in_S"].min_slack == pytest.approx(np.min([3 - np.abs(x[:, 0]), 0.5 - np.abs(x[:, 1])]))


def test_direct_in_S_flags_a_state_outside_S_with_its_slack_and_tolerance_on_the_largest_bound():
    """Tolerance 1e-7 max(1, 3) = 3e-7: 2.5e-7 outside S (in its small side, |x_2| <= 1/2) is within it,
    3.5e-7 and 1e-3 are not."""
    plan, cert, arrays, _ = _direct_case()
    for by, flagged in ((1e-3, True), (3.5e-7, True), (2.5e-7, False)):
        bad = copy.deepcopy(arrays)
        bad["deep"]["x"][0, 5, 1] = -(0.5 + by)
        c = _direct(plan, cert, bad)["direct_in_S"]
        assert (c.violated == 1) is flagged, by
        if flagged:
            assert c.worst["t"] == 5 and c.min_slack == pytest.approx(-by, rel=1e-6)


def test_direct_ultimate_bound_is_the_distance_of_x_minus_the_free_response_to_Z():
    """x_t - A_0^(t - t_e) x_(t_e) leaves Z by ``by`` in its small side (|z_2| <= 1/10): slack -by, tolerance
    1e-7 max(1, 2) = 2e-7; the free response starts at x_(t_e) (z = 0 there)."""
    plan, cert, arrays, free = _direct_case()
    c = _direct(plan, cert, arrays)["direct_ultimate_bound"]
    z = arrays["deep"]["x"][0, 2:] - free
    assert c.min_slack == pytest.approx(np.min([2 - np.abs(z[:, 0]), 0.1 - np.abs(z[:, 1])]), rel=1e-12)
    assert c.min_slack == pytest.approx(0.05, rel=1e-9)  # z = (1.5, -0.05) at t = 5
    for by, flagged in ((1e-3, True), (2.3e-7, True), (1.7e-7, False)):
        bad = copy.deepcopy(arrays)
        bad["deep"]["x"][0, 6, 1] = free[4, 1] + 0.1 + by
        c = _direct(plan, cert, bad)["direct_ultimate_bound"]
        assert (c.violated == 1) is flagged, by
        if flagged:
            assert c.worst["t"] == 6 and c.min_slack == pytest.approx(-by, rel=1e-6)
    # A state far from A_0^k x_(t_e) + Z but inside S: only the ultimate bound is violated.
    bad = copy.deepcopy(arrays)
    bad["deep"]["x"][0, 8] = [-2.9, 0.0]  # free[6] + z with z_1 = -2.9 - 0.03125 - ... < -2
    made = _direct(plan, cert, bad)
    assert made["direct_in_S"].violated == 0
    u = made["direct_ultimate_bound"]
    assert u.violated == 1 and u.worst["t"] == 8
    assert u.min_slack == pytest.approx(2 - abs(-2.9 - free[6, 0]), rel=1e-12)


def test_direct_linear_law_tolerance_is_1e_6_relative_to_max_1_u():
    """u^m_t = K_0 x_t to 1e-6 max(1, |u^m_t|): at t = 3 |u^m| is about 1.6, at t = 7 about 0.12."""
    plan, cert, arrays, _ = _direct_case()
    um = arrays["deep"]["u_m"][0]
    for t in (3, 7):
        scale = max(1.0, abs(um[t, 0]))
        assert bool(scale > 1.5) is (t == 3)
        for frac, flagged in ((1.1, True), (0.9, False)):
            bad = copy.deepcopy(arrays)
            bad["deep"]["u_m"][0, t, 0] = um[t, 0] + frac * 1e-6 * scale
            c = _direct(plan, cert, bad)["direct_linear_law"]
            assert (c.violated == 1) is flagged, (t, frac)
        if flagged:
            assert c.worst["t"] == t


@pytest.mark.parametrize("N", [1, 2])
def test_later_inputs_exist_from_a_horizon_of_two(N):
    """With N = 1 the MPC has no later input (nothing to check, no error); with N = 2 every step has one."""
    import yaml

    import deepmpc_verify as dv

    cfg = yaml.safe_load((EXAMPLES / "wing-rock-small.yaml").read_text())
    cfg["mpc"]["horizon"] = N
    cfg["simulation"].update(steps=60, controllers=["tube"])
    plan = dv.design(cfg)
    cert = dv.prove(plan).data
    arrays = dv.simulate(plan, runs=1, workers=1).arrays
    assert arrays["tube"]["mpc_inputs"].shape == (1, 60, N, 1)
    c = check_claims(plan, cert, arrays)["later_inputs"]
    assert c.checked == (0 if N == 1 else 60) and c.violated == 0
    if N == 2:
        bad = copy.deepcopy(arrays)
        bad["tube"]["mpc_inputs"][0, 7, 1, 0] = plan.ingredients["tube"].u_prime[0] + 1e-3
        c = check_claims(plan, cert, bad)["later_inputs"]
        assert c.violated == 1 and c.worst["t"] == 7


def test_verdict_statistics_without_its_claims_counts_no_run():
    """Proposition 1 not certified and none of its claims given: a bound over 0 runs, no probability."""
    from deepmpc_verify.claims import verdict_statistics

    cert = {"controller": "deep", "conditions": {"proposition1": {"verdict": "refuted"}}}
    out = verdict_statistics(cert, {}, 0.95)["proposition1"]
    assert out["runs"] == 0 and out["violating_runs"] is None and out["violation_probability_upper"] is None
    assert out["claims"] == ["x_in_X", "proposition1_i", "proposition1_ii"]
    cert["conditions"]["proposition1"]["verdict"] = "certified"
    assert verdict_statistics(cert, {}, 0.95) == {}


# --------------------------------------------------------------------------- add_runs: all runs at once


@pytest.mark.parametrize("seed", range(6))
def test_add_runs_records_exactly_what_add_of_each_run_in_turn_records(seed):
    """Random slacks with ties, NaN and infinite steps, per-step tolerances and premises, a mask of the steps
    where the claim applies and a subset of runs: every count, set, minimum and worst case is the same."""
    rng = np.random.default_rng(seed)
    R, S = 7, 12
    slack = rng.choice([-1e-3, -5e-8, 0.0, 0.25, 0.5, 1.0], (R, S)) * rng.choice([1.0, 2.0], (R, S))
    slack[rng.random((R, S)) < 0.1] = np.nan
    slack[rng.random((R, S)) < 0.05] = -np.inf
    tol = _tol(rng.choice([0.5, 3.0], (R, S)))
    cert = rng.random((R, S)) < 0.7
    applies = rng.random((R, S)) < 0.8
    applies[2] = False  # a run where the claim never applies
    runs = np.array([0, 2, 3, 5, 8, 9, 11])
    steps = np.arange(10, 10 + S)
    for holds in (True, False):
        one, many = _claim(holds), _claim(holds)
        one.add("tube", 0, [0, 1], [0.5, 0.4], _tol(1.0))  # an earlier controller's record
        many.add("tube", 0, [0, 1], [0.5, 0.4], _tol(1.0))
        for i, run in enumerate(runs):
            k = applies[i]
            one.add("deep", run, steps[k], slack[i, k], tol[i, k], cert[i, k])
        many.add_runs("deep", steps, slack, tol, cert, applies=applies, runs=runs)
        for attr in ("checked", "certified_steps", "violated", "certified_violated", "min_slack", "worst",
                     "per_controller", "seen_runs", "violating_runs", "uncertified_runs"):
            assert getattr(many, attr) == getattr(one, attr), (attr, holds)
        assert many.to_dict(0.99, "deep") == one.to_dict(0.99, "deep")


def test_add_runs_with_nothing_checked_only_sees_the_runs():
    c = _claim()
    c.add_runs("deep", np.arange(3), np.full((2, 3), np.nan), _tol(1.0), runs=[4, 6])
    assert c.seen_runs == {"deep": {4, 6}} and c.checked == 0 and c.per_controller == {} and c.min_slack is None
    c.add_runs("deep", np.arange(0), np.zeros((2, 0)), _tol(1.0))
    assert c.seen_runs == {"deep": {0, 1, 4, 6}}


def test_check_claims_over_several_runs_counts_each_run_as_alone(real_run):
    """Three runs stacked (the real one, one with a jump above c_bar, one diverged): every claim's counts are the
    sums of each run judged alone, its minimum the smallest, and its worst case names the run it came from."""
    plan, cert, arrays = real_run
    t = _late_step(plan, cert, arrays)
    a = arrays["deep"]
    jump, gone = copy.deepcopy(a), copy.deepcopy(a)
    jump["V"][0, t + 1] = cert["constants"]["c_bar"]["sound"] + 0.5
    jump["x"][0, t, 1] = plan.dz.x_max[1] + 1e-3
    for f in ("x",):
        gone[f][0, 120:] = np.nan
    alone = [check_claims(plan, cert, {"deep": r}) for r in (a, jump, gone)]
    stacked = {"deep": {f: np.concatenate([a[f], jump[f], gone[f]]) for f in a}}
    together = check_claims(plan, cert, stacked)
    for name, c in together.items():
        parts = [claims[name] for claims in alone]
        for attr in ("checked", "certified_steps", "violated", "certified_violated"):
            assert getattr(c, attr) == sum(getattr(p, attr) for p in parts), (name, attr)
        lows = [p.min_slack for p in parts if p.min_slack is not None]
        assert c.min_slack == (min(lows) if lows else None), name
        if c.worst is not None:
            k = next(i for i, p in enumerate(parts) if p.min_slack == c.min_slack)
            assert c.worst == {**parts[k].worst, "run": k}, name
        assert c.violating_run_count("deep") == sum(p.violating_run_count("deep") for p in parts), name
