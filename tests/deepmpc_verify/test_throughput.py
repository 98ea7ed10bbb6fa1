"""Monte Carlo throughput: the per-plan MPC cache changes no result; run.json records the run wall time."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
import yaml

from controller.closed_loop import Trajectory
from controller.qp import FallbackBoxQP
from deepmpc_verify import build
from deepmpc_verify.build import make_mpc, make_plan
from deepmpc_verify.config import load_config_text
from deepmpc_verify.montecarlo import InProcess, RunCache, Task, _PLANS, run_monte_carlo, run_task
from deepmpc_verify.simulation import run_simulation
from tests.conftest import EXAMPLES

ARRAYS = ("x", "u", "u_a", "u_m", "h", "h_det", "x_ref", "u_ref", "V", "K_norms", "predicted_next", "terminal",
          "mpc_inputs", "phi")


def _text(steps=60, **mc):
    cfg = yaml.safe_load((EXAMPLES / "wing-rock.yaml").read_text())
    cfg["simulation"]["steps"] = steps
    cfg.setdefault("monte_carlo", {}).update(mc)
    return yaml.safe_dump(cfg)


def _runs(text, cached, monkeypatch):
    monkeypatch.setattr(build, "MPC_CACHE", cached)
    _PLANS.clear()
    try:
        return {(c, r): run_task(text, ("tube", "shallow", "deep"), Task(c, r))
                for c in ("tube", "shallow", "deep") for r in range(3)}
    finally:
        _PLANS.clear()


@pytest.mark.parametrize("mc", [{}, {"initial_state": "X_r"}], ids=["x0", "X_r"])
def test_mpc_cache_changes_no_result(mc, monkeypatch):
    text = _text(**mc)
    with_cache, without = _runs(text, True, monkeypatch), _runs(text, False, monkeypatch)
    for key, tr in with_cache.items():
        for f in ARRAYS:
            assert np.array_equal(getattr(tr, f), getattr(without[key], f), equal_nan=True), (key, f)
        assert tr.qp_fallbacks == without[key].qp_fallbacks
        assert [{**e, "seconds": 0} for e in tr.events] == [{**e, "seconds": 0} for e in without[key].events]


def test_cached_mpc_is_a_fresh_clone_and_the_plan_pickles_without_it():
    plan = make_plan(load_config_text(_text()), ["tube", "deep"])
    a, b = make_mpc(plan, "tube", 0), make_mpc(plan, "tube", 1)
    assert a is not b and a.qp_v is not b.qp_v and a.H is b.H  # shared data, own workspaces
    assert "tube" in plan._mpcs
    z1 = a.solve_applied(0, plan.dz.x0, np.zeros(plan.dz.m)).copy()
    fresh = build.MPC_CACHE
    try:
        build.MPC_CACHE = False
        c = make_mpc(plan, "tube", 0)
    finally:
        build.MPC_CACHE = fresh
    assert np.array_equal(z1, c.solve_applied(0, plan.dz.x0, np.zeros(plan.dz.m)))
    again = pickle.loads(pickle.dumps(plan))
    assert again._mpcs == {} and "tube" in plan._mpcs


def test_osqp_workspace_is_built_at_the_first_solve():
    H = np.array([[2.0, 0.5], [0.5, 1.0]])
    qp = FallbackBoxQP("osqp", "daqp")
    qp.setup(H, 2)
    assert qp.primary._solver is None
    z = qp.solve(np.array([1.0, -1.0]), -np.ones(2), np.ones(2)).z
    ref = FallbackBoxQP("daqp", None)
    ref.setup(H, 2)
    assert np.allclose(z, ref.solve(np.array([1.0, -1.0]), -np.ones(2), np.ones(2)).z, atol=1e-7)


def test_run_json_records_run_wall_time_and_ratio(tmp_path):
    text = _text(steps=50)
    cfg = load_config_text(text)
    plan = make_plan(cfg, ["tube", "shallow"])
    res = run_simulation(cfg, text, plan, ["tube", "shallow"], 2, InProcess())
    for name in ("tube", "shallow"):
        entry = res.run_info["timings"]["controllers"][name]
        assert entry["run_s"]["runs"] == 2
        assert entry["run_s"]["p99"] >= entry["run_s"]["median"] > 0
        steps_s = 50 * entry["step_us"]["median"] * 1e-6
        assert entry["run_over_steps"] == pytest.approx(entry["run_s"]["median"] / steps_s)
        assert all(tr.run_s > 0 for tr in res.trajectories[name])
    # The wall time survives the run cache; a run saved without one loads with None.
    cache = RunCache(tmp_path / "cache", "k" * 16)
    tr = res.trajectories["tube"][0]
    cache.put(Task("tube", 0), tr)
    assert cache.get(Task("tube", 0)).run_s == tr.run_s
    old = Trajectory(**{f: getattr(tr, f) for f in (*ARRAYS, "step_us")})
    assert old.run_s is None


def test_benchmark_section_e_times_the_waits_and_f_the_test_command(tmp_path, monkeypatch, capsys):
    """Sections (e) and (f) with their measurements replaced: each target's row has its value over the target
    in brackets, and one miss (certify's 75 s against 60 s) is exit 1 naming it."""
    from benchmarks import run as bench

    calls = []
    monkeypatch.setattr(bench, "certify_wall", lambda runs, workers, repeat, tmp: calls.append((runs, workers)) or {
        "median_s": 75.0, "runs": runs, "workers": workers, "repeat": repeat})
    monkeypatch.setattr(bench, "frontier_study", lambda runs: {
        "wall_s": {"median": 15.0, "runs": [15.0] * runs},
        "brackets": {"proposition1": {"width": 8e-4}, "direct_invariance": {"width": None}}})
    monkeypatch.setattr(bench, "lipschitz_cases", lambda quick, out: [
        {"network": "[8,128,128]", "pattern": "relu", "median_s": 2.0, "ratio": 1.0006, "verified": True}])
    monkeypatch.setattr(bench, "time_test_command", lambda: {"wall_s": 240.0, "cpu_s": 400.0, "returncode": 0})
    assert bench.main(["--skip", "a,b,c,d", "--out", str(tmp_path)]) == 1
    out, err = capsys.readouterr()
    assert calls == [(1000, 2)]
    rows = {ln.split("  ")[0]: ln.split() for ln in out.splitlines()}
    assert rows["certify --runs 1000, paper config, 2 workers (s)"][-7:] == ["75", "s", "(1.25)", "<=", "60", "s",
                                                                           "MISSED"]
    assert "15.0 s (0.75)" in out and "0.08 % (0.80)" in out and "2.00 s (0.20)" in out and "240 s (0.80)" in out
    assert out.count("MET") == 5 and err == "targets missed (1): certify --runs 1000, paper config, 2 workers (s)\n"
    assert bench.readme_test_command().startswith(".venv/bin/pytest ")


def test_forkserver_starts_in_the_background():
    from deepmpc_verify.montecarlo import start_forkserver

    assert start_forkserver() in (True, False)


def test_workers_run_one_blas_thread_and_the_parent_keeps_its_environment():
    import os

    from deepmpc_verify.montecarlo import WORKER_THREAD_VARS, LocalProcesses

    before = {k: os.environ.get(k) for k in WORKER_THREAD_VARS}
    with LocalProcesses(2) as pool:
        seen = {k: pool._pool.submit(os.getenv, k).result() for k in WORKER_THREAD_VARS}
    assert seen == {k: before[k] or "1" for k in WORKER_THREAD_VARS}
    assert {k: os.environ.get(k) for k in WORKER_THREAD_VARS} == before


def test_benchmark_montecarlo_reports_the_floor_and_exits_one_on_a_miss(tmp_path, monkeypatch, capsys):
    """benchmarks/montecarlo.py: the floor is runs x steps x median step per controller over the workers, and a
    stage over 45 s per 1000 runs (wall or CPU / workers) is a miss (exit 1); the stage itself is stubbed."""
    from types import SimpleNamespace

    from benchmarks import montecarlo as bench

    def run(step_us, events=()):
        return SimpleNamespace(step_us=np.full(400, step_us), episodes=1, run_s=0.1, diagnostics_s=0.01,
                               events=[{"seconds": 0.02} for _ in events])

    sim = SimpleNamespace(trajectories={"tube": [run(10.0) for _ in range(10)],
                                        "deep": [run(30.0, range(7)) for _ in range(10)]})
    fs = bench.floor_and_shares(sim, 2)
    assert fs["floor_cpu_s"] == pytest.approx(10 * 400 * (10.0 + 30.0) * 1e-6)
    assert fs["floor_wall_s"] == pytest.approx(fs["floor_cpu_s"] / 2)
    assert fs["training_share"] == pytest.approx(10 * 7 * 0.02 / (20 * 0.11))
    for wall, cpu, code in ((3.0, 6.0, 0), (3.0, 20.0, 1), (6.0, 6.0, 1)):  # 100 runs: 45 s per 1000 is 4.5 s
        monkeypatch.setattr(bench, "stage_time", lambda runs, workers: (wall, sim, {"main_s": 1.0, "pool_s": cpu - 1.0}))
        assert bench.main(["--quick", "--no-profile", "--out", str(tmp_path)]) == code
        out = capsys.readouterr().out
        assert "physical floor" in out and ("MISSED" in out) == bool(code)
    saved = json.loads((tmp_path / "montecarlo.json").read_text())
    assert saved["runs"] == 100 and saved["targets"]["all_met"] is False
