"""The paper's experiment and other linear plants: deep MPC against tube MPC, constraints kept."""

from __future__ import annotations


import numpy as np
import pytest
import yaml

from deepmpc_verify.config import Design, load_config_text
from deepmpc_verify.montecarlo import InProcess, run_monte_carlo
from deepmpc_verify.simulation import input_violation, state_violation


def _run(text: str, controllers, runs: int):
    cfg = load_config_text(text)
    trajs = run_monte_carlo(text, list(controllers), runs, InProcess())
    return cfg, trajs


def _check_constraints(cfg, trajs):
    dz = Design(cfg)
    for name, ts in trajs.items():
        for tr in ts:
            assert state_violation(tr.x, dz.x_min, dz.x_max) == 0.0, name
            assert input_violation(tr.u, dz.u_max) <= 1e-9, name


def _rms(trajs, name):
    return float(np.mean([tr.rms_state() for tr in trajs[name]]))


def test_paper_experiment_ten_seeds(wing_rock_path):
    """The paper's headline experiment (in CI: about 10 s)."""
    cfg, trajs = _run(wing_rock_path.read_text(), ["tube", "shallow", "deep"], 10)
    _check_constraints(cfg, trajs)
    tube, shallow, deep = (_rms(trajs, n) for n in ("tube", "shallow", "deep"))
    assert deep <= 0.8 * tube
    # Shallow is reported wherever it lands; it must at least have run and learned.
    assert all(any(e["status"] == "applied" for e in tr.events) for tr in trajs["shallow"])


def multi_input_config(wing_rock_path, d: int) -> str:
    """A d-state, 2-input chain of integrators with a state-dependent matched uncertainty."""
    cfg = yaml.safe_load(wing_rock_path.read_text())
    dt = 0.1
    A = np.eye(d) + dt * np.eye(d, k=1)
    A[-1, -1] = 0.98
    B = np.zeros((d, 2))
    B[d - 2, 0] = dt
    B[d - 1, 1] = dt
    names = [f"x{i + 1}" for i in range(d)]
    cfg.update(name=f"chain {d}x2")
    cfg["system"] = {"dt": dt, "states": names, "inputs": ["u1", "u2"], "A": A.tolist(), "B": B.tolist()}
    cfg["constraints"] = {"x_min": [-2.0] * d, "x_max": [2.0] * d, "u_max": [1.5, 1.5]}
    cfg["uncertainty"] = {"bound": "auto", "model": {"kind": "expression", "noise_bound": 0.02,
                                                       "h": ["0.3 + 0.2*sin(3*x1)", f"-0.25*cos(2*x{d})"]}}
    cfg["mpc"] = {"horizon": 15, "Q": [1.0] * d, "R": [1.0, 1.0], "terminal": "dare", "governor": {"horizon": 60},
                  "tightening": "rpi", "disturbance_set": "matched"}
    cfg["adaptive"] = {"theta": 0.5, "W_bar": [0.2, 0.2]}
    cfg["network"].update(layers=[d, 6, 4], activations=["relu", "tanh"], shallow_layers=[d, 3])
    cfg["simulation"] = {"x0": [0.5] + [0.0] * (d - 1), "steps": 150, "controllers": ["tube", "shallow", "deep"]}
    return yaml.safe_dump(cfg)


@pytest.mark.parametrize("d", [3, 4])
def test_other_linear_plants_with_two_inputs(wing_rock_path, d):
    text = multi_input_config(wing_rock_path, d)
    cfg, trajs = _run(text, ["tube", "deep"], 2)
    _check_constraints(cfg, trajs)
    assert _rms(trajs, "deep") <= 0.8 * _rms(trajs, "tube")
