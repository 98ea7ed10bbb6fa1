"""Faults and determinism: interrupted and resumed runs, killed workers, solver fallback, byte-identical results."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from tests.conftest import EXAMPLES


def _config(tmp_path: Path, steps: int = 90, runs: int = 4) -> Path:
    cfg = yaml.safe_load((EXAMPLES / "wing-rock.yaml").read_text())
    cfg["simulation"].update(steps=steps, controllers=["tube", "deep"])  # the two ends; the others add only time
    cfg["monte_carlo"]["runs"] = runs
    path = tmp_path / "cfg.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def _certify(cfg: Path, out: Path, *extra: str, **kw):
    return subprocess.Popen([sys.executable, "-m", "deepmpc_verify.cli", "certify", str(cfg), "--out", str(out), "--quiet", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


@pytest.fixture(scope="module")
def baseline(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("baseline")
    cfg = _config(tmp)
    out = tmp / "out"
    proc = _certify(cfg, out, "--workers", "1")
    proc.communicate(timeout=600)
    assert proc.returncode == 1
    return cfg, out


def test_same_config_gives_byte_identical_results_with_1_and_2_workers(baseline, tmp_path):
    cfg, out1 = baseline
    out2 = tmp_path / "out2"
    proc = _certify(cfg, out2, "--workers", "2")
    proc.communicate(timeout=600)
    for name in ("certificate.json", "simulation.json"):
        assert (out1 / name).read_bytes() == (out2 / name).read_bytes(), name


@pytest.mark.slow  # CI runs the same fault with two workers: test_faults.test_ctrl_c_with_two_workers_...
def test_interrupted_certify_resumes_and_gives_the_same_certificate(baseline, tmp_path):
    cfg, out1 = baseline
    out = tmp_path / "out"
    proc = _certify(cfg, out, "--workers", "1")
    runs = out / ".runs"
    deadline = time.time() + 300
    while time.time() < deadline and not (runs.exists() and len(list(runs.glob("*.json"))) >= 3):
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "rerun the same command to resume" in err and "Traceback" not in err
    saved = len(list(runs.glob("*.json")))
    assert saved >= 3
    assert not (out / "certificate.json").exists()
    proc = _certify(cfg, out, "--workers", "1")
    proc.communicate(timeout=600)
    assert proc.returncode == 1
    assert (out / "certificate.json").read_bytes() == (out1 / "certificate.json").read_bytes()
    assert (out / "simulation.json").read_bytes() == (out1 / "simulation.json").read_bytes()
    assert not runs.exists()  # cleared once the job completed


def test_a_killed_worker_is_replaced_and_the_result_is_the_same(baseline, tmp_path):
    psutil = pytest.importorskip("psutil")
    cfg, out1 = baseline
    out = tmp_path / "out"
    proc = _certify(cfg, out, "--workers", "2")
    parent = psutil.Process(proc.pid)
    killed = False
    deadline = time.time() + 300
    while time.time() < deadline and not killed and proc.poll() is None:
        runs = out / ".runs"
        if runs.exists() and list(runs.glob("*.json")):
            # A worker of the pool: a grandchild, a child of the forkserver. (Its command line is the
            # forkserver's too, so it cannot be told apart by name.)
            workers = [p for p in parent.children(recursive=True) if p.ppid() != parent.pid]
            if workers:
                workers[-1].kill()
                killed = True
        time.sleep(0.02)
    _, err = proc.communicate(timeout=600)
    assert killed
    assert proc.returncode == 1, err
    assert (out / "certificate.json").read_bytes() == (out1 / "certificate.json").read_bytes()


def test_qp_solver_failure_falls_back_and_is_counted(monkeypatch):
    """Force DAQP to fail: every step falls back to OSQP, the inputs agree, run.json counts it."""
    from controller import qp
    from deepmpc_verify.build import make_plan
    from deepmpc_verify.config import load_config_text
    from deepmpc_verify.montecarlo import InProcess, run_monte_carlo
    from deepmpc_verify.simulation import run_simulation

    cfg = yaml.safe_load((EXAMPLES / "wing-rock.yaml").read_text())
    cfg["simulation"]["steps"] = 40
    text = yaml.safe_dump(cfg)
    ref = run_monte_carlo(text, ["deep"], 1, InProcess())["deep"][0]

    def broken(self, f, lb, ub):
        raise qp.QPSolverError("forced failure")

    monkeypatch.setattr(qp.DaqpBoxQP, "solve", broken)
    config = load_config_text(text)
    sim = run_simulation(config, text, make_plan(config, ["deep"]), ["deep"], 1, InProcess())
    tr = sim.trajectories["deep"][0]
    assert tr.qp_fallbacks == 40
    assert sim.run_info["qp_fallbacks"]["deep"] == 40
    assert np.max(np.abs(tr.u - ref.u)) < 1e-6


def test_killed_background_trainer_keeps_weights_and_the_run_completes():
    """Kill the trainer process during a training: the loop keeps its weights, records it, finishes."""
    import threading

    from controller.closed_loop import simulate
    from deepmpc_verify.build import make_controller, make_plan, make_uncertainty
    from deepmpc_verify.config import load_config_text

    cfg = yaml.safe_load((EXAMPLES / "wing-rock.yaml").read_text())
    cfg["simulation"]["steps"] = 160
    cfg["network"].update(trainer="background", epochs=200000, batch_size=None, retrain_every=50)
    config = load_config_text(yaml.safe_dump(cfg))
    plan = make_plan(config, ["deep"])
    ctrl = make_controller(plan, "deep", 0)
    trainer = ctrl.learning.trainer
    w0 = [W.copy() for W, _ in ctrl.learning.network.weights]

    def killer():
        while not trainer.busy:
            time.sleep(0.005)
        time.sleep(0.3)
        trainer.process.kill()

    threading.Thread(target=killer, daemon=True).start()
    tr = simulate(plan.prior.model, make_uncertainty(config, plan.dz), ctrl, plan.dz.x0, 160, np.random.default_rng(0), pace_s=0.01)
    assert tr.diverged_at is None and np.all(np.isfinite(tr.x))
    statuses = [e["status"] for e in tr.events]
    assert "trainer_died" in statuses and "applied" not in statuses
    assert all(np.array_equal(W, W0) for (W, _), W0 in zip(ctrl.learning.network.weights, w0))


@pytest.mark.parametrize("change,fragment", [
    ({"adaptive": {"theta": 0.5, "W_bar": [0.5]}}, "U' is empty for shallow: u_max[0] - W_bar_0 sigma = -0.2146 <= 0"),
    ({"mpc.governor": {"horizon": 20}}, "reference governor infeasible from x0 = [0.10472, 0.261799] with horizon 20"),
])
def test_valid_designs_that_fail_exit_1_with_the_reason(tmp_path, capsys, change, fragment):
    from deepmpc_verify.cli import main

    cfg = yaml.safe_load((EXAMPLES / "wing-rock.yaml").read_text())
    for key, value in change.items():
        node = cfg
        *head, last = key.split(".")
        for k in head:
            node = node[k]
        node[last] = value
    path = tmp_path / "cfg.yaml"
    path.write_text(yaml.safe_dump(cfg))
    code = main(["certify", str(path), "--out", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 1
    assert err.startswith("failed: ") and fragment in err and len(err.strip().splitlines()) == 1


def test_a_diverging_closed_loop_is_reported_not_a_crash(tmp_path, capsys):
    """An open-loop unstable plant whose disturbance nearly uses up the input: the run diverges, certify says so, exit 1."""
    from deepmpc_verify.cli import main

    cfg = yaml.safe_load((EXAMPLES / "wing-rock.yaml").read_text())
    cfg["system"].update(A=[[1.1, 0.0], [0.0, 1.05]], B=[[1.0], [1.0]], states=["a", "b"])
    cfg["constraints"].update(x_min=[-1, -1], x_max=[1, 1], u_max=0.3)
    cfg["uncertainty"] = {"bound": "auto", "model": {"kind": "expression", "h": ["0.29"], "noise_bound": 0.0}}
    cfg["simulation"].update(x0=[0.05, 0.0], steps=400, controllers=["tube"])
    cfg["mpc"]["governor"] = {"horizon": 40}
    cfg["mpc"]["tightening"] = "none"
    cfg["monte_carlo"]["runs"] = 1
    path = tmp_path / "cfg.yaml"
    path.write_text(yaml.safe_dump(cfg))
    code = main(["certify", str(path), "--out", str(tmp_path / "out"), "--quiet"])
    out, err = capsys.readouterr()
    assert code == 1, err
    # The result on stdout, a one-line summary on stderr (seen even when stdout goes to a file).
    assert out.startswith("DIVERGED: the closed loop left every bound in tube runs [0]")
    assert err.startswith("DIVERGED: tube runs [0]") and len(err.strip().splitlines()) == 1
    assert "Traceback" not in err and "Warning" not in err
    sim = json.loads((tmp_path / "out" / "simulation.json").read_text())
    assert sim["controllers"]["tube"]["diverged_runs"] == [0]
    assert (tmp_path / "out" / "report.html").exists()
