"""The transient proof (``certificates/transient.py``) against the real controller and independent computation.

- The real tracking MPC (DAQP on the controller's float data) is driven with disturbances at the vertices of the
  proof's box (``u^a = s ua_max``, ``h = s h_sup``, ``s = +-1``: random signs, bang-bang against the state,
  square waves): every state lies in the proven ``xbar_t (+) F_t`` (on the proof's own supports and on 16 more
  directions computed here in floats), and the applied input is the proof's affine law.
- The support table is checked against exact rational sums, the nominal against an exact recursion.
- Starts from which the state can leave ``X`` are not proven, with the step, the kind of check and the excess.

Two designs: the shipped ``wing-rock-direct`` and a linearised inverted pendulum (an unstable ``A``) with a
state-dependent ``h``, which no other test of this file's kind uses.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
import yaml

import deepmpc_verify as dv
from certificates.tightening import exact_closed_loop
from certificates.transient import prove_transient
from certificates.verified import Dyadic
from deepmpc_verify.build import make_mpc, reference_for
from deepmpc_verify.safety import run_transients
from tests.conftest import EXAMPLES


def _pendulum_config(x0=(0.4, 0.0)) -> dict:
    cfg = yaml.safe_load((EXAMPLES / "pendulum.yaml").read_text())
    cfg["name"] = "linearised pendulum"
    cfg["system"] = {"dt": 0.05, "states": ["theta", "omega"], "inputs": ["torque"],
                     "A": [[1, 0.05], [0.4905, 0.975]], "B": [[0], [0.05]]}
    cfg["uncertainty"] = {"bound": "auto", "model": {"kind": "expression", "h": ["0.5*sin(theta) - 0.3*tanh(5*omega)"],
                                                     "noise_bound": 0.05}}
    cfg["adaptive"]["W_bar"] = [0.5]
    cfg["simulation"]["x0"] = list(x0)
    cfg["simulation"]["controllers"] = ["deep"]
    return cfg


def _designed(source):
    plan = dv.design(source)
    proved = dv.prove(plan)
    return plan, proved, run_transients(plan, proved.data, None)


@pytest.fixture(scope="module")
def wing_rock():
    return _designed(EXAMPLES / "wing-rock-direct.yaml")


@pytest.fixture(scope="module")
def pendulum():
    return _designed(_pendulum_config())


DESIGNS = ["wing_rock", "pendulum"]


def _signs(kind: str, rng, T: int, n: int) -> np.ndarray:
    """``n`` sign sequences of length ``T`` (``against``: filled in the loop from the state)."""
    if kind == "random":
        return rng.choice([-1.0, 1.0], size=(n, T))
    if kind == "square":
        periods = rng.integers(1, 41, size=n)
        phase = rng.integers(0, 80, size=n)
        t = np.arange(T)
        return np.where(((t[None, :] + phase[:, None]) // periods[:, None]) % 2 == 0, 1.0, -1.0)
    if kind == "constant":
        return np.repeat(rng.choice([-1.0, 1.0], size=(n, 1)), T, axis=1)
    return np.zeros((n, T))  # "against": sign chosen per step


def _drive(plan, tr, signs: np.ndarray, kind: str):
    """Run the real MPC from the run's start with the vertex disturbances; return states, inputs and gaps."""
    law, p = tr.law, tr.runs[0].proof
    mpc = make_mpc(plan, tr.controller, 0)
    A, B, m = plan.dz.A, plan.dz.B, plan.dz.m
    T = p.entry_step
    K0 = law.L[:m]
    n = signs.shape[0]
    X = np.empty((n, T + 1, A.shape[0]))
    law_gap = np.zeros((n, T))
    for k in range(n):
        x = np.array(tr.runs[0].x0, float)
        X[k, 0] = x
        for t in range(T):
            # "against": the disturbance pushes the state further out, along the angle and its rate.
            s = signs[k, t] if kind != "against" else (1.0 if x[0] + 0.3 * x[1] > 0 else -1.0)
            ua = s * law.ua_max
            u = mpc.solve_applied(t, x, ua)[:m]
            # The applied input is the affine law of the proof plus u^a, within eps_t.
            law_gap[k, t] = np.max(np.abs(u - ua - (K0 @ x + p.offsets[t]))) - p.eps_steps[t]
            x = A @ x + B @ (u + s * law.h_sup)
            X[k, t + 1] = x
    return X, law_gap


def _zonotope_supports(A0: np.ndarray, B: np.ndarray, radius: np.ndarray, dirs: np.ndarray, T: int) -> np.ndarray:
    """``h_{F_t}(c)`` for ``t = 0 .. T`` in floats (an independent computation): (T + 1, len(dirs))."""
    out = np.zeros((T + 1, len(dirs)))
    rows = dirs.copy()
    for t in range(T):
        out[t + 1] = out[t] + np.abs(rows @ B) @ radius
        rows = rows @ A0
    return out


@pytest.mark.parametrize("design", DESIGNS)
@pytest.mark.parametrize("sequences", [pytest.param(1000, id="1e3"),
                                       pytest.param(10_000, id="1e4", marks=pytest.mark.slow)])
def test_vertex_disturbances_stay_in_the_proven_reachable_sets(design, sequences, request):
    """10^3 (10^4 in the slow selection) disturbance sequences through the vertices of the proof's box: every
    state of the real closed loop lies in xbar_t (+) F_t (the proof's per-state supports, and 16 directions
    computed here), and the MPC applied the proof's affine law (no constraint of its QP active)."""
    plan, _, tr = request.getfixturevalue(design)
    r = tr.runs[0]
    assert r.proven, r.failure_text()
    p = r.proof
    rng = np.random.default_rng(25)
    kinds = ("random", "square", "constant", "against")
    per = max(1, sequences // len(kinds))
    angles = np.linspace(0, np.pi, 16, endpoint=False)
    dirs = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    A0 = plan.dz.A + plan.dz.B @ tr.law.L[:plan.dz.m]
    h_dirs = _zonotope_supports(A0, plan.dz.B, p.radius, dirs, p.entry_step)
    for kind in kinds:
        X, law_gap = _drive(plan, tr, _signs(kind, rng, p.entry_step, per), kind)
        dev = np.abs(X - p.nominal[None])
        assert np.all(dev <= p.supports_X[None]), (kind, float(np.max(dev - p.supports_X[None])))
        proj = np.abs((X - p.nominal[None]) @ dirs.T)
        assert np.all(proj <= h_dirs[None] * (1 + 1e-12) + 1e-15), kind
        assert np.all(law_gap <= 1e-12), (kind, float(law_gap.max()))
        # The bang-bang patterns reach the edge of the set: the check is not vacuous.
        assert float(np.max(dev[:, 1:] / np.maximum(p.supports_X[None, 1:], 1e-300))) > 0.5


@pytest.mark.parametrize("design", DESIGNS)
def test_the_support_table_bounds_the_exact_sums_tightly(design, request):
    """``law.supports(t)`` against ``sum_{j<t} |(c A_0^j B)_i|`` in exact rationals (the exact A_0 = A + B K_0)."""
    plan, _, tr = request.getfixturevalue(design)
    law = tr.law
    A0 = Dyadic.of(exact_closed_loop(law.A, law.B, law.L[:law.m])).to_fractions()
    Bq = Dyadic.of(law.B).to_fractions()
    rows = law.rows
    picks = [0, 1, 2, law.d + 3, len(rows) - 1]
    for k in picks:
        c = [Fraction(float(v)) for v in rows[k]]
        total = [Fraction(0)] * law.m
        for t in range(1, 61):
            for i in range(law.m):
                total[i] += abs(sum(c[j] * Bq[j, i] for j in range(law.d)))
            c = [sum(c[j] * A0[j, q] for j in range(law.d)) for q in range(law.d)]
            table = law.supports(t)[k]
            for i in range(law.m):
                assert Fraction(float(table[i])) >= total[i], (k, t, i)
                assert float(table[i]) <= float(total[i]) * (1 + 1e-12) + 1e-300, (k, t, i)


def test_the_nominal_is_the_exact_disturbance_free_loop(wing_rock):
    """``xbar_{t+1} = A_0 xbar_t + B k_t`` in exact rationals from the proof's offsets: the proof's centre is it."""
    plan, _, tr = wing_rock
    p, law = tr.runs[0].proof, tr.law
    A0 = Dyadic.of(exact_closed_loop(law.A, law.B, law.L[:law.m])).to_fractions()
    Bq = Dyadic.of(law.B).to_fractions()
    x = [Fraction(float(v)) for v in tr.runs[0].x0]
    for t in range(p.entry_step):
        k = [Fraction(float(v)) for v in p.offsets[t]]
        x = [sum(A0[i, j] * x[j] for j in range(law.d)) + sum(Bq[i, j] * k[j] for j in range(law.m))
             for i in range(law.d)]
        assert np.allclose(p.nominal[t + 1], [float(v) for v in x], rtol=1e-13, atol=1e-15)


def test_the_proof_covers_the_law_the_controller_computes(wing_rock):
    """The parts of eps_t: eps_L (the float law), eps_l (the offsets) and delta (the controller's float data)
    are proven and small; a start whose reference preview is zero at once has no offset error."""
    _, _, tr = wing_rock
    p = tr.runs[0].proof
    assert 0 < p.eps["eps_L"] < 1e-12 and 0 < p.eps["delta_max"] < 1e-9 and 0 < p.eps["eps_offset_max"] < 1e-9
    assert np.all(p.eps_steps > p.eps["eps_L"])
    assert np.all(p.radius > tr.law.ua_max + tr.law.h_sup)


def test_a_start_near_a_face_moving_outward_is_named_not_proven(wing_rock):
    """From [0.5192, 0.0585] (inside X, next to the roll-angle face, heading out) the governor plans at the input
    limit: the first input's constraint can be active at step 1, and the proof says so with the excess."""
    plan, _, tr = wing_rock
    x0 = np.array([0.5192, 0.0585])
    ing = plan.ingredients["deep"]
    ref, used, _ = reference_for(plan.dz, ing, x0)
    assert not used.tightened  # X_r is infeasible from there: the governor falls back to X, U'
    p = prove_transient(tr.law, ref, x0)
    assert p.verdict == "inconclusive" and p.entry_step is None
    f = p.failure
    assert f["kind"] == "input" and f["step"] == 1 and "first input" in f["row"]
    assert f["excess"] > 0.02 and f["lhs"] > f["bound"]


@pytest.mark.parametrize("x0, kind, step", [((0.78, 0.1), "input", 0), ((0.785, 0.0), "input", 0)])
def test_pendulum_starts_at_the_input_limit_are_not_proven(pendulum, x0, kind, step):
    """On the unstable pendulum, starts near theta = pi/4 need the whole of U' at once: the unconstrained first
    input reaches its bound (within the law's error), so the proof fails at step 0 on the first input."""
    plan, _, tr = pendulum
    x0 = np.array(x0)
    ref, _, _ = reference_for(plan.dz, plan.ingredients["deep"], x0)
    p = prove_transient(tr.law, ref, x0)
    assert p.verdict == "inconclusive"
    assert p.failure["kind"] == kind and p.failure["step"] == step and p.failure["excess"] > 0


def test_a_start_outside_X_fails_at_step_0_on_its_face(pendulum):
    plan, _, tr = pendulum
    ref, _, _ = reference_for(plan.dz, plan.ingredients["deep"], np.array([0.3, 0.0]))
    x0 = np.array([0.3, 3.0 + 1e-9])  # omega above x_max: the reference of another start, the check is on x0
    p = prove_transient(tr.law, ref, x0)
    assert p.failure["kind"] == "state" and p.failure["step"] == 0 and "omega <= 3" in p.failure["row"]
    assert 0 < p.failure["excess"] < 1e-8


def test_no_entry_within_the_allowed_steps_is_named(wing_rock):
    plan, _, tr = wing_rock
    r = tr.runs[0]
    ref = plan.reference("deep", 0)
    p = prove_transient(tr.law, ref, r.x0, max_extra_steps=0)
    assert p.entry_step == r.proof.entry_step == ref.horizon  # the shipped design enters S at N_g ...
    law = tr.law
    shrunk = type(law)(**{**{k: getattr(law, k) for k in law.__dataclass_fields__ if not k.startswith("_")},
                          "S_g": law.S_g * 0.05})
    p = prove_transient(shrunk, ref, r.x0, max_extra_steps=3)  # ... not into a set 20 times smaller
    assert p.verdict == "inconclusive" and p.failure["kind"] == "entry" and p.failure["step"] == ref.horizon + 3
