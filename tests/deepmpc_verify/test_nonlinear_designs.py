"""Nonlinear priors end to end: config, Lipschitz constants on the shipped examples, terminal set, tube, certify."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from deepmpc_verify.build import make_plan
from deepmpc_verify.cli import main
from deepmpc_verify.config import ConfigError, Design, load_config, load_config_text
from tests.conftest import EXAMPLES

NONLINEAR = ["pendulum", "wing-rock-nonlinear-g"]


def _dense_sup(fun, x_min, x_max, n=400):
    """sup of a matrix norm on a dense grid (independent of the interval code)."""
    a = np.linspace(x_min[0], x_max[0], n)
    b = np.linspace(x_min[1], x_max[1], n)
    return max(fun(np.array([p, q])) for p in a[::4] for q in b[::4])


@pytest.mark.parametrize("name", NONLINEAR)
def test_sound_lipschitz_constants_bracket_dense_sampling_within_1_percent(name):
    import casadi as ca

    dz = Design(load_config(EXAMPLES / f"{name}.yaml"))
    lip = dz.prior.lipschitz_bounds(dz.x_min, dz.x_max)
    model = dz.prior.model
    x = model._x_sym
    Jf = ca.Function("Jf", [x], [ca.jacobian(model._f_sx, x)])
    dense_Lf = _dense_sup(lambda p: np.linalg.norm(np.asarray(Jf(p)), 2), dz.x_min, dz.x_max)
    assert lip["L_f"]["sound"] >= dense_Lf * (1 - 1e-12)
    assert lip["L_f"]["sound"] <= 1.01 * dense_Lf
    dense_dg = _dense_sup(lambda p: np.linalg.norm(model.g(p), 2), dz.x_min, dz.x_max)
    assert dense_dg * (1 - 1e-12) <= lip["delta_g"]["sound"] <= 1.01 * dense_dg
    Jg = ca.Function("Jg", [x], [ca.jacobian(model._g_sx[:, 0], x)])
    dense_Lg = _dense_sup(lambda p: np.linalg.norm(np.asarray(Jg(p)), 2), dz.x_min, dz.x_max)
    assert lip["L_g"]["sound"] >= dense_Lg * (1 - 1e-12)
    assert lip["L_g"]["sound"] <= 1.01 * dense_Lg + 1e-12


@pytest.mark.parametrize("name", NONLINEAR)
def test_terminal_decrease_holds_for_the_nonlinear_prior_on_samples_of_X_f(name):
    cfg = load_config(EXAMPLES / f"{name}.yaml")
    plan = make_plan(cfg, ["deep"])
    dz, term = plan.dz, plan.ingredients["deep"].terminal
    assert term.exact and term.alpha_exact
    P, K, alpha = term.Q_f, term.K, term.alpha
    L = np.linalg.cholesky(np.linalg.inv(P) * alpha)
    rng = np.random.default_rng(0)
    for _ in range(3000):
        z = rng.standard_normal(2)
        x = L @ (z / np.linalg.norm(z) * rng.uniform() ** 0.5)
        u = K @ x
        x_next = dz.prior.model.f_bar(x, u)
        phi = x_next @ P @ x_next - x @ P @ x + x @ dz.Q @ x + u @ dz.R @ u
        assert phi <= 1e-12
        assert np.all(np.abs(u) <= plan.ingredients["deep"].u_prime + 1e-12)


def test_lipschitz_tube_is_invariant_for_sampled_errors():
    """A nonlinear design where the tube fits: e+ stays in Z for sampled x^r, v, e, w (the RPI claim)."""
    cfg = yaml.safe_load((EXAMPLES / "pendulum.yaml").read_text())
    cfg["uncertainty"]["model"].update(h=["0.02*sin(theta)"], noise_bound=0.005)
    cfg["adaptive"]["W_bar"] = [0.02]
    config = load_config_text(yaml.safe_dump(cfg))
    plan = make_plan(config, ["deep"])
    ing, prior = plan.ingredients["deep"], plan.dz.prior.model
    assert ing.tightening_feasible, ing.tightening_reason
    Z, K = ing.Z, ing.terminal.K
    rng = np.random.default_rng(1)
    L = np.linalg.cholesky(np.linalg.inv(Z.P)) * Z.r
    radius = ing.bounds.ua_max_i + ing.bounds.h_bound
    for _ in range(2000):
        xr = rng.uniform(ing.X_r_lo, ing.X_r_hi)
        v = rng.uniform(-ing.U_r, ing.U_r)
        z = rng.standard_normal(2)
        e = L @ (z / np.linalg.norm(z) * rng.uniform() ** 0.5)
        w = prior.g(xr + e) @ (rng.choice([-1.0, 1.0], size=radius.size) * radius)
        e_next = prior.f_bar(xr + e, v + K @ e) + w - prior.f_bar(xr, v)
        assert e_next @ Z.P @ e_next <= Z.r**2 * (1 + 1e-9)


def test_continuous_time_models_are_discretised_by_euler():
    cfg = yaml.safe_load((EXAMPLES / "wing-rock.yaml").read_text())
    cfg["system"].update(time="continuous", A=[[0, 1], [0, 0]], B=[[0], [1]])
    dz = Design(load_config_text(yaml.safe_dump(cfg)))
    assert np.allclose(dz.A, [[1, 0.05], [0, 1]]) and np.allclose(dz.B, [[0], [0.05]])
    cfg["system"].update(time="discrete", A=None, B=None, f=["roll_angle + 0.05*roll_rate + 0.1"], g=[["0"], ["0.05"]])
    del cfg["system"]["A"], cfg["system"]["B"]
    with pytest.raises(ConfigError, match="system.f: needs 2 expressions"):
        load_config_text(yaml.safe_dump(cfg))
    cfg["system"]["f"] = ["roll_angle + 0.05*roll_rate + 0.1", "roll_rate"]
    with pytest.raises(ConfigError, match="the origin must be an equilibrium"):
        load_config_text(yaml.safe_dump(cfg))
    cfg["system"]["f"] = ["roll_angle + 0.05*roll_rate", "__import__('os')"]
    with pytest.raises(ConfigError, match=r"system.f\[1\]: function '__import__' is not allowed"):
        load_config_text(yaml.safe_dump(cfg))
    cfg["system"]["f"] = ["roll_angle + 0.05*roll_rate", "roll_rate"]
    cfg["system"]["g"] = [["0"], ["0.05*roll_angle"]]
    with pytest.raises(ConfigError, match=r"rank g\(x\) < 1"):
        load_config_text(yaml.safe_dump(cfg))


#: Each of the two end-to-end studies takes one example in the default selection, the other under -m slow.
END_TO_END = [pytest.param("pendulum", marks=pytest.mark.slow), "wing-rock-nonlinear-g"]
BEATS_TUBE = ["pendulum", pytest.param("wing-rock-nonlinear-g", marks=pytest.mark.slow)]


@pytest.mark.parametrize("name", END_TO_END)
def test_certify_runs_end_to_end_on_nonlinear_designs(tmp_path, name):
    cfg = yaml.safe_load((EXAMPLES / f"{name}.yaml").read_text())
    cfg["simulation"]["steps"] = 110 if name == "pendulum" else 130
    cfg["monte_carlo"]["runs"] = 1
    path = tmp_path / "cfg.yaml"
    path.write_text(yaml.safe_dump(cfg))
    out = tmp_path / "out"
    assert main(["certify", str(path), "--out", str(out), "--workers", "1", "--quiet"]) == 1
    cert = json.loads((out / "certificate.json").read_text())
    assert cert["conditions"]["assumption1"]["verdict"] == "certified"
    for k in ("L_f", "L_g", "delta_g", "c1", "c2", "c3", "c"):
        c = cert["constants"][k]
        assert c["sound"] is not None and c["empirical"] is not None
        assert (c["sound"] >= c["empirical"] * (1 - 1e-9)) if c["role"] == "upper" else (c["sound"] <= c["empirical"] * (1 + 1e-9))
    assert cert["simulation"]["defects"] == []
    assert all(c["checked"] > 0 for c in cert["simulation"]["claims"].values())
    assert (out / "report.html").exists()


@pytest.mark.parametrize("name", BEATS_TUBE)
def test_deep_mpc_beats_tube_mpc_on_nonlinear_examples(name):
    from deepmpc_verify.montecarlo import InProcess, run_monte_carlo

    text = (EXAMPLES / f"{name}.yaml").read_text()
    trajs = run_monte_carlo(text, ["tube", "deep"], 3, InProcess())
    rms = {n: np.mean([t.rms_state() for t in ts]) for n, ts in trajs.items()}
    assert rms["deep"] < rms["tube"]


def test_disturbance_claims_use_the_state_dependent_g():
    from deepmpc_verify.claims import disturbance_norms

    dz = Design(load_config(EXAMPLES / "wing-rock-nonlinear-g.yaml"))
    rng = np.random.default_rng(0)
    x = rng.uniform(dz.x_min, dz.x_max, size=(21, 2))
    ua, h = rng.normal(size=(20, 1)), rng.normal(size=(20, 1))
    expected = [abs(0.05 * (1 - 0.8 * x[t, 0] ** 2) * (ua[t, 0] + h[t, 0])) for t in range(20)]
    assert np.allclose(disturbance_norms(dz, x, ua, h), expected, rtol=1e-12)
