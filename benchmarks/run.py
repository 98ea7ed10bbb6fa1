"""Benchmarks: one command, a table, a JSON file and a plot.

    .venv/bin/python -m benchmarks.run [--quick] [--out benchmarks/results]

Every target is a ratio against a baseline measured in the same run (the
machines are shared and noisy), or a wall time quoted as a median:

(a) one closed-loop step (tracking QP, network, adaptive update, buffer
    bookkeeping) of tube, shallow and deep MPC, median and p99, against a
    bare warm-started DAQP solve of the same QP (target: deep within 4x),
    cvxpy with Parameters, and cvxpy rebuilt every step (target: >= 300x);
(b) the certificate alone, and ``certify`` with 20 runs on the paper's
    config (targets: under 10 s and under 30 s on 2 cores); the reference
    governor from new starts, compiled once with Parameters, against the
    same QP rebuilt per call (target: >= 10x, the same cost to 1e-6);
(c) Monte Carlo throughput with 1 and 2 workers (target: >= 1.7x), the
    pool's start-up, and one run's wall time against its steps per
    controller, ``run_s / (steps x median step_us)`` (target: <= 5x);
(d) growth of the step latency and the certificate time with the horizon
    N in {10, 20, 40, 80} and the state dimension d in {2, 3, 4, 6, 8}
    (``--quick``: N in {10, 20, 30, 40}, d in {2, 3, 4, 6}), with the growth
    exponents fitted by least squares on log-log axes over all those sizes
    (at least four each) and a plot;
(e) where users wait, on the paper's config with 2 workers: ``certify
    --runs 1000`` (target: at most 60 s; ``--quick``: 200 runs against
    12 s), the ``frontier`` study with its sensitivity (target: at most
    20 s, median of 3 studies; ``--quick``: one), and the proven Lipschitz
    bound of the 256-neuron networks of ``benchmarks.lipschitz`` (targets:
    at most 10 s each, within 1.01 of the float LipSDP optimum);
(f) the README's test command, timed as written (target: at most 5
    minutes; skipped with ``--quick``), with the CPU time of its processes
    over 2 beside it (what an idle machine would take).

Each target's row gives its value and, in brackets, the value over the
target (a ratio at most 1 is met).

The table has a header (measure, value, target, status); a line without a
target is a measurement shown for context. The command exits 1 when any
target is missed (and says which), 0 when all are met.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "deepmpc_verify" / "examples" / "wing-rock.yaml"


def _median(xs) -> float:
    return float(np.median(np.asarray(xs, float)))


# --------------------------------------------------------------------------- (a) steps


def step_latencies(text: str, steps: int) -> dict:
    from deepmpc_verify.montecarlo import Task, install_plan, run_task
    from deepmpc_verify.build import make_plan
    from deepmpc_verify.config import load_config_text

    ctrls = ("tube", "shallow", "deep")
    install_plan(text, ctrls, make_plan(load_config_text(text), ctrls))
    out = {}
    trajs = {}
    for name in ctrls:
        us = []
        for run in range(3):
            tr = run_task(text, ctrls, Task(name, run))
            us.append(tr.step_us[: steps])
            trajs[name] = tr
        us = np.concatenate(us)
        out[name] = {"median_us": _median(us), "p99_us": float(np.percentile(us, 99)), "mean_us": float(np.mean(us))}
    return out, trajs


def qp_baselines(text: str, traj, n: int) -> dict:
    """The same tracking QP at the states of a deep run: bare DAQP, cvxpy Parameter, cvxpy rebuilt."""
    import cvxpy as cp
    import daqp

    from deepmpc_verify.build import make_mpc, make_plan
    from deepmpc_verify.config import load_config_text

    plan = make_plan(load_config_text(text), ("deep",))
    mpc = make_mpc(plan, "deep")
    T = traj.u.shape[0]
    idx = np.linspace(0, T - 1, n).astype(int)
    xs, uas = traj.x[idx], traj.u_a[idx]
    A, B, Q, R, Qf, N = mpc.A, mpc.B, mpc.Q, mpc.R, mpc.Q_f, mpc.N
    d, m = B.shape
    u_max, u_prime = mpc.u_max, mpc.u_prime

    # Bare DAQP on the condensed QP: only the solver call is timed (update of f and
    # of the first input's bounds, solve); the vectors are prepared beforehand.
    model = daqp.Model()
    lb0, ub0 = np.tile(-u_prime, N), np.tile(u_prime, N)
    model.setup(mpc.H, mpc._Fx @ xs[0], np.zeros((0, N * m)), ub0, lb0)
    model.solve()
    prepared = []
    for x, ua, t in zip(xs, uas, idx):
        lb, ub = lb0.copy(), ub0.copy()
        lb[:m] = -u_max - ua
        ub[:m] = u_max - ua
        prepared.append((mpc._Fx @ x + mpc._fref[min(t, mpc._last_row)], lb, ub))
    bare, z_bare = [], []
    for f, lb, ub in prepared:
        t0 = time.perf_counter()
        model.update(f=f, bupper=ub, blower=lb)
        z, _, flag, _ = model.solve()
        bare.append(time.perf_counter() - t0)
        z_bare.append(z.copy())

    def cost_and_constraints(x, u, x0, ua, xr, ur):
        # |x - x^r|_Q^2 written as x^T Q x - 2 (Q x^r)^T x (+ const): DPP in the parameters.
        cost = cp.quad_form(x[N], Qf) - 2 * (Qf @ xr[N]) @ x[N]
        for i in range(N):
            cost += cp.quad_form(x[i], Q) - 2 * (Q @ xr[i]) @ x[i] + cp.quad_form(u[i], R) - 2 * (R @ ur[i]) @ u[i]
        cons = [x[0] == x0, cp.abs(u[0] + ua) <= u_max, x[1:].T == A @ x[:-1].T + B @ u.T,
                cp.abs(u[1:]) <= np.tile(u_prime, (N - 1, 1))]
        return cost, cons

    rebuild, z_rebuild = [], []
    for x, ua, t in list(zip(xs, uas, idx))[: max(5, n // 10)]:
        t0 = time.perf_counter()
        xv, uv = cp.Variable((N + 1, d)), cp.Variable((N, m))
        cost, cons = cost_and_constraints(xv, uv, x, ua, mpc.reference.states(int(t), N + 1), mpc.reference.inputs(int(t), N))
        cp.Problem(cp.Minimize(cost), cons).solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
        rebuild.append(time.perf_counter() - t0)
        z_rebuild.append(np.asarray(uv.value).reshape(-1))

    px0, pua = cp.Parameter(d), cp.Parameter(m)
    pxr, pur = cp.Parameter((N + 1, d)), cp.Parameter((N, m))
    xv, uv = cp.Variable((N + 1, d)), cp.Variable((N, m))
    cost, cons = cost_and_constraints(xv, uv, px0, pua, pxr, pur)
    prob = cp.Problem(cp.Minimize(cost), cons)
    param = []
    for k, (x, ua, t) in enumerate(zip(xs, uas, idx)):
        t0 = time.perf_counter()
        px0.value, pua.value = x, ua
        pxr.value, pur.value = mpc.reference.states(int(t), N + 1), mpc.reference.inputs(int(t), N)
        prob.solve(solver=cp.CLARABEL)
        if k > 0:  # the first call compiles the problem
            param.append(time.perf_counter() - t0)
    agree = max(float(np.max(np.abs(a - b))) for a, b in zip(z_bare, z_rebuild))
    return {
        "bare_daqp_us": {"median": 1e6 * _median(bare), "p99": 1e6 * float(np.percentile(bare, 99))},
        "cvxpy_parameter_us": {"median": 1e6 * _median(param)},
        "cvxpy_rebuild_us": {"median": 1e6 * _median(rebuild)},
        "max_input_difference_daqp_vs_cvxpy": agree,
        "samples": {"bare": len(bare), "parameter": len(param), "rebuild": len(rebuild)},
    }


# --------------------------------------------------------------------------- (b) certify


def certificate_time(text: str, repeat: int) -> dict:
    from deepmpc_verify.build import make_plan
    from deepmpc_verify.pipeline import prove
    from deepmpc_verify.config import load_config_text

    cfg = load_config_text(text)
    times, plan_times = [], []
    for _ in range(repeat):
        t0 = time.perf_counter()
        plan = make_plan(cfg)
        t1 = time.perf_counter()
        prove(plan)
        times.append(time.perf_counter() - t0)
        plan_times.append(t1 - t0)
    return {"median_s": _median(times), "plan_median_s": _median(plan_times), "repeat": repeat}


def _governor_rebuilt(A, B, Q, R, x0, N, F, g, u_r) -> float:
    """The governor QP built anew on every call (the formulation before the compiled, parameterised one)."""
    import cvxpy as cp

    d, m = B.shape
    x, u = cp.Variable((N + 1, d)), cp.Variable((N, m))
    cost = cp.sum([cp.quad_form(x[i], Q) + cp.quad_form(u[i], R) for i in range(N)])
    cons = [x[0] == x0, x[N] == 0, x[1:].T == A @ x[:-1].T + B @ u.T,
            F @ x[1:-1].T <= np.repeat(g[:, None], N - 1, axis=1), cp.abs(u) <= np.repeat(u_r[None, :], N, axis=0)]
    prob = cp.Problem(cp.Minimize(cost), cons)
    prob.solve(solver=cp.CLARABEL)
    return float(prob.value)


def governor_time(text: str, n: int) -> dict:
    """The reference governor from ``n`` starts (a run's sampled start): the compiled, parameterised problem
    (the first call compiles it) against the same QP rebuilt per call; the costs must agree."""
    import controller.governor as G
    from deepmpc_verify.build import make_plan
    from deepmpc_verify.config import load_config_text

    plan = make_plan(load_config_text(text))
    dz, used = plan.dz, next(iter(plan.governor_sets.values()))  # the sets the governor used from x0
    F = np.vstack([np.eye(dz.d), -np.eye(dz.d)])
    g, u_r = np.concatenate([used.hi, -np.asarray(used.lo)]), np.asarray(used.u_r, float)
    A, B = dz.prior.A, dz.prior.B
    starts = [dz.x0 * (1.0 - 0.5 * k / n) for k in range(n)]
    G._PROBLEMS.clear()
    fast, slow, diff = [], [], 0.0
    for x0 in starts:
        t0 = time.perf_counter()
        ref = G.solve_governor(A, B, dz.Q_gov, dz.R_gov, x0, dz.N_gov, F, g, u_r)
        t1 = time.perf_counter()
        cost = _governor_rebuilt(A, B, dz.Q_gov, dz.R_gov, x0, dz.N_gov, F, np.asarray(g, float), np.asarray(u_r, float))
        slow.append(time.perf_counter() - t1)
        fast.append(t1 - t0)
        diff = max(diff, abs(ref.cost - cost) / max(1.0, abs(cost)))
    return {"compiled_first_s": fast[0], "compiled_median_s": _median(fast[1:]), "rebuilt_median_s": _median(slow),
            "max_relative_cost_difference": diff, "starts": n, "horizon": int(dz.N_gov)}


def certify_wall(runs: int, workers: int, repeat: int, tmp: Path) -> dict:
    times = []
    for k in range(repeat):
        out = tmp / f"certify_{k}"
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "deepmpc_verify.cli", "certify", str(PAPER), "--out", str(out),
                               "--runs", str(runs), "--workers", str(workers), "--quiet"], capture_output=True, text=True)
        times.append(time.perf_counter() - t0)
        if proc.returncode not in (0, 1):
            raise RuntimeError(proc.stderr)
    return {"median_s": _median(times), "runs": runs, "workers": workers, "repeat": repeat}


# --------------------------------------------------------------------------- (c) throughput


def throughput(text: str, runs: int) -> dict:
    from deepmpc_verify.build import make_plan
    from deepmpc_verify.config import load_config_text
    from deepmpc_verify.montecarlo import InProcess, LocalProcesses, install_plan, run_monte_carlo

    ctrls = ["tube", "shallow", "deep"]
    install_plan(text, tuple(ctrls), make_plan(load_config_text(text), ctrls))
    out = {}
    run_monte_carlo(text, ctrls, 1, InProcess())  # warm: imports and torch's first call
    t0 = time.perf_counter()
    trajs = run_monte_carlo(text, ctrls, runs, InProcess())
    out["1_worker_s"] = time.perf_counter() - t0
    # One run's wall time (set-up, steps, training) against its steps at the median step time.
    out["run_over_steps"] = {}
    for name, ts in trajs.items():
        run_s = _median([tr.run_s for tr in ts])
        steps_s = ts[0].step_us.size * _median(np.concatenate([tr.step_us for tr in ts])) * 1e-6
        out["run_over_steps"][name] = {"run_s_median": run_s, "steps_s": steps_s, "ratio": run_s / steps_s}
    # The pool's start-up alone: a cold forkserver (its imports), two workers forked, each given a 0.3 s sleep.
    with LocalProcesses(2) as pool:
        t0 = time.perf_counter()
        for f in [pool._pool.submit(time.sleep, 0.3) for _ in range(2)]:
            f.result()
        out["pool_startup_s"] = time.perf_counter() - t0 - 0.3
    with LocalProcesses(2) as pool:
        t0 = time.perf_counter()
        run_monte_carlo(text, ctrls, 2, pool)  # start-up: the forkserver and the workers' imports
        out["2_workers_startup_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        run_monte_carlo(text, ctrls, runs, pool)
        out["2_workers_s"] = time.perf_counter() - t0
    out["runs"] = runs
    out["tasks_per_s_1"] = runs * len(ctrls) / out["1_worker_s"]
    out["tasks_per_s_2"] = runs * len(ctrls) / out["2_workers_s"]
    out["speedup"] = out["1_worker_s"] / out["2_workers_s"]
    out["speedup_with_startup"] = out["1_worker_s"] / (out["2_workers_s"] + out["2_workers_startup_s"])
    return out


# --------------------------------------------------------------------------- (d) growth


def growth_config(d: int, N: int, seed: int = 0) -> str:
    """A random stabilisable d-state plant (one input per two states) in the DESIGN format."""
    from tests.conftest import random_stabilisable

    rng = np.random.default_rng(seed + 100 * d)
    m = max(1, d // 4)
    A, B = random_stabilisable(rng, d, m)
    # Keep the open loop mild so that short governor horizons stay feasible.
    A = A / max(1.0, max(abs(np.linalg.eigvals(A)))) * 0.98
    cfg = yaml.safe_load(PAPER.read_text())
    names = [f"x{i + 1}" for i in range(d)]
    cfg["name"] = f"growth d={d} N={N}"
    cfg["system"] = {"dt": 0.1, "states": names, "inputs": [f"u{i + 1}" for i in range(m)], "A": A.tolist(), "B": B.tolist()}
    cfg["constraints"] = {"x_min": [-3.0] * d, "x_max": [3.0] * d, "u_max": [1.0] * m}
    cfg["uncertainty"] = {"bound": "auto", "model": {"kind": "expression", "noise_bound": 0.01,
                                                       "h": [f"0.1*sin(x{i + 1})" for i in range(m)]}}
    cfg["mpc"] = {"horizon": N, "Q": [1.0] * d, "R": [1.0] * m, "terminal": "dare", "governor": {"horizon": max(N, 60)},
                  "tightening": "rpi", "disturbance_set": "matched"}
    cfg["adaptive"] = {"theta": 0.5, "W_bar": [0.05] * m}
    cfg["network"].update(layers=[d, 5, 5, 3], shallow_layers=[d, 3])
    cfg["simulation"] = {"x0": [0.3] + [0.0] * (d - 1), "steps": 150, "controllers": ["tube", "deep"]}
    return yaml.safe_dump(cfg)


#: Sizes of the growth study: every fit uses at least four (a line through two points says nothing of its fit).
GROWTH_N, GROWTH_D = (10, 20, 40, 80), (2, 3, 4, 6, 8)
QUICK_GROWTH_N, QUICK_GROWTH_D = (10, 20, 30, 40), (2, 3, 4, 6)
MIN_FIT_POINTS = 4


def fit_exponent(xs, ys) -> dict:
    """The exponent ``k`` of ``y ~ x^k`` by least squares on log-log axes, with its residual and the sizes used."""
    if len(xs) < MIN_FIT_POINTS:
        raise ValueError(f"a growth fit needs at least {MIN_FIT_POINTS} sizes, got {len(xs)}")
    lx, ly = np.log(np.asarray(xs, float)), np.log(np.asarray(ys, float))
    (k, _), res, *_ = np.polyfit(lx, ly, 1, full=True)
    ss = float(np.sum((ly - ly.mean()) ** 2))
    r2 = 1.0 - float(res[0]) / ss if (len(res) and ss > 0) else 1.0
    return {"exponent": float(k), "r_squared": r2, "sizes": [float(x) for x in xs]}


def growth(Ns, ds) -> dict:
    from deepmpc_verify.build import make_plan
    from deepmpc_verify.pipeline import prove
    from deepmpc_verify.config import load_config_text
    from deepmpc_verify.montecarlo import Task, install_plan, run_task

    rows = []
    cases = [(2, N) for N in Ns] + [(d, 20) for d in ds if d != 2]
    if 20 not in Ns:  # the d study is at N = 20, d = 2 included
        cases.append((2, 20))
    for d, N in cases:
        text = growth_config(d, N) if d != 2 else PAPER.read_text().replace("horizon: 20", f"horizon: {N}")
        if d == 2:
            text = text.replace("governor: {horizon: 80}", f"governor: {{horizon: {max(80, N)}}}")
        cfg = load_config_text(text)
        t0 = time.perf_counter()
        plan = make_plan(cfg, ["tube", "deep"])
        prove(plan)
        cert_s = time.perf_counter() - t0
        install_plan(text, ("tube", "deep"), plan)
        deep = np.concatenate([run_task(text, ("tube", "deep"), Task("deep", r)).step_us for r in range(3)])
        tube = np.concatenate([run_task(text, ("tube", "deep"), Task("tube", r)).step_us for r in range(3)])
        rows.append({"d": d, "N": N, "deep_step_median_us": _median(deep), "tube_step_median_us": _median(tube),
                     "certificate_s": cert_s})
    byN = [r for r in rows if r["d"] == 2]
    byd = [r for r in rows if r["N"] == 20]
    fits = {
        "step_vs_N": fit_exponent([r["N"] for r in byN], [r["deep_step_median_us"] for r in byN]),
        "certificate_vs_N": fit_exponent([r["N"] for r in byN], [r["certificate_s"] for r in byN]),
        "step_vs_d": fit_exponent([r["d"] for r in byd], [r["deep_step_median_us"] for r in byd]),
        "certificate_vs_d": fit_exponent([r["d"] for r in byd], [r["certificate_s"] for r in byd]),
    }
    return {"rows": rows, "exponents": {k: f["exponent"] for k, f in fits.items()}, "fits": fits}


def growth_plot(g: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    byN = [r for r in g["rows"] if r["d"] == 2]
    byd = [r for r in g["rows"] if r["N"] == 20]
    e = g["exponents"]
    for ax, rows, key, label in ((axes[0], byN, "N", "horizon N (d = 2)"), (axes[1], byd, "d", "state dimension d (N = 20)")):
        xs = [r[key] for r in rows]
        ax.loglog(xs, [r["deep_step_median_us"] for r in rows], "o-", label=f"deep step (us), exponent {e['step_vs_' + key]:.2f}")
        ax.loglog(xs, [r["tube_step_median_us"] for r in rows], "s--", label="tube step (us)")
        ax.loglog(xs, [1e3 * r["certificate_s"] for r in rows], "^-", label=f"certificate (ms), exponent {e['certificate_vs_' + key]:.2f}")
        ax.set_xlabel(label)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Growth: median step latency and certificate time")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------- (e) where users wait, (f) tests

STEP_TARGET = 4.0
FRONTIER_TARGET_S, FRONTIER_WIDTH = 20.0, 1e-3
LIPSCHITZ_TARGET_S, LIPSCHITZ_TARGET_RATIO, LIPSCHITZ_NEURONS = 10.0, 1.01, 256
TEST_TARGET_S = 300.0


def _of(value: float, target: float, unit: str, spec: str) -> str:
    """``value unit (value / target)``: a target's value with its ratio to the target."""
    return f"{value:{spec}} {unit} ({value / target:.2f})"


def frontier_study(runs: int) -> dict:
    """``benchmarks.frontier``'s summary of ``runs`` studies of the paper's config with 2 workers."""
    from benchmarks.frontier import study

    return study(runs=runs, workers=2)


def lipschitz_cases(quick: bool, out: Path) -> list[dict]:
    """The rows of ``benchmarks.lipschitz`` for its networks of ``LIPSCHITZ_NEURONS`` hidden neurons, run as a
    child process (each measurement in an interpreter of its own), with the network named."""
    path = out / "lipschitz.json"
    path.unlink(missing_ok=True)
    # The reference optima (an SCS solve of minutes each) are kept in out/ and reused: they depend on the network only.
    cmd = [sys.executable, "-m", "benchmarks.lipschitz", "--only", str(LIPSCHITZ_NEURONS), "--json", str(path),
           "--cache", str(out / "lipschitz-reference.json")]
    subprocess.run(cmd + (["--quick"] if quick else []), cwd=ROOT, check=False, stdout=subprocess.DEVNULL)
    rows = json.loads(path.read_text()) if path.exists() else []
    if not rows:
        raise RuntimeError(f"benchmarks.lipschitz wrote no rows to {path}")
    return [{"network": "[" + ",".join(map(str, r["sizes"])) + "]", "pattern": r["pattern"],
             "median_s": r["median_s"], "ratio": r["ratio"], "verified": bool(r["tool"].get("verified")),
             "status": r["status"]} for r in rows]


def readme_test_command() -> str:
    """The README's test command: the ``.venv/bin/pytest ...`` part of its second command."""
    for line in (ROOT / "README.md").read_text().splitlines():
        if ".venv/bin/pytest" in line and line.lstrip().startswith("python3 -m venv"):
            return line[line.index(".venv/bin/pytest"):].strip()
    raise RuntimeError("README.md has no line with the test command (python3 -m venv ... && .venv/bin/pytest ...)")


def time_test_command() -> dict:
    """The wall time of the README's test command run as written (in a shell, from the checkout), the CPU time of
    its processes and the machine's load before and after."""
    import resource
    import shlex

    cmd = readme_test_command()
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    proc = subprocess.run(shlex.split(cmd) + ["-q", "-p", "no:cacheprovider"], cwd=ROOT, check=False,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"command": cmd, "wall_s": wall, "cpu_s": cpu, "returncode": proc.returncode,
            "load": [load0, os.getloadavg()[0]], "summary": proc.stdout.strip().splitlines()[-1:]}


# --------------------------------------------------------------------------- main


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller samples (a quick look, not for the record)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--skip", default="", help="comma-separated sections to skip: a,b,c,d,e,f")
    args = ap.parse_args(argv)
    skip = set(filter(None, args.skip.split(",")))
    args.out.mkdir(parents=True, exist_ok=True)
    text = PAPER.read_text()
    res: dict = {"machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "date": time.strftime("%Y-%m-%d")}}
    lines = [table_header()]
    missed: list[str] = []

    def row(what, value, target, ok):
        lines.append(table_row(what, value, target, ok))
        if not ok:
            missed.append(what)

    if "a" not in skip:
        # Controller steps and the bare solver alternate, three times: the ratio of each
        # pair is taken in the same minute of machine load, and the median ratio reported.
        reps, ratios = [], []
        for _ in range(1 if args.quick else 3):
            steps, trajs = step_latencies(text, 400)
            base = qp_baselines(text, trajs["deep"], 60 if args.quick else 300)
            reps.append({"controllers": steps, "baselines": base})
            ratios.append(steps["deep"]["median_us"] / base["bare_daqp_us"]["median"])
        k = int(np.argsort(ratios)[len(ratios) // 2])
        steps, base = reps[k]["controllers"], reps[k]["baselines"]
        res["steps"] = {"repetitions": reps, "median_repetition": k, "deep_over_bare_ratios": ratios}
        bare = base["bare_daqp_us"]["median"]
        for name in ("tube", "shallow", "deep"):
            st = steps[name]
            lines.append(table_row(f"{name} step median / p99 (us)", f"{st['median_us']:.2f} / {st['p99_us']:.0f}"))
        lines.append(table_row("bare DAQP / cvxpy Parameter / cvxpy rebuild (us, median)",
                               f"{bare:.2f} / {base['cvxpy_parameter_us']['median']:.0f} / "
                               f"{base['cvxpy_rebuild_us']['median']:.0f}"))
        r = ratios[k]
        row("deep step / bare DAQP solve (median of repetitions)", f"{r:.2f}x", f"<= {STEP_TARGET:g}x", r <= STEP_TARGET)
        r2 = base["cvxpy_rebuild_us"]["median"] / steps["deep"]["median_us"]
        row("cvxpy rebuilt per step / deep step", f"{r2:.0f}x", ">= 300x", r2 >= 300)
        row("fast path vs cvxpy formulation (max |du|)", f"{base['max_input_difference_daqp_vs_cvxpy']:.1e}", "<= 1e-6", base["max_input_difference_daqp_vs_cvxpy"] <= 1e-6)
    if "b" not in skip:
        ct = certificate_time(text, 1 if args.quick else 3)
        cw = certify_wall(20, 2, 1, args.out)
        gv = governor_time(text, 4 if args.quick else 10)
        res["certify"] = {"certificate": ct, "certify_20_runs": cw, "governor": gv}
        row("certificate of the paper's config (median s)", f"{ct['median_s']:.2f} s", "< 10 s", ct["median_s"] < 10)
        row("certify, paper config, 20 runs, 2 workers (s)", f"{cw['median_s']:.1f} s", "< 30 s", cw["median_s"] < 30)
        lines.append(table_row("  the design alone (governors, sets; median s)", f"{ct['plan_median_s']:.2f} s"))
        r3 = gv["rebuilt_median_s"] / gv["compiled_median_s"]
        lines.append(table_row(f"  governor, N_g = {gv['horizon']}: first call (compiles) / later call (ms)",
                               f"{1e3 * gv['compiled_first_s']:.0f} / {1e3 * gv['compiled_median_s']:.1f} ms"))
        row("governor rebuilt per call / compiled and parameterised", f"{r3:.0f}x", ">= 10x", r3 >= 10)
        row("governor: compiled vs rebuilt (max relative cost difference)", f"{gv['max_relative_cost_difference']:.1e}",
            "<= 1e-6", gv["max_relative_cost_difference"] <= 1e-6)
    if "c" not in skip:
        tp = throughput(text, 6 if args.quick else 16)
        res["throughput"] = tp
        row("Monte Carlo throughput, 2 workers / 1 worker", f"{tp['speedup']:.2f}x", ">= 1.7x", tp["speedup"] >= 1.7)
        lines.append(table_row(f"  (with the pool start-up of {tp['2_workers_startup_s']:.1f} s included)",
                               f"{tp['speedup_with_startup']:.2f}x"))
        lines.append(table_row("  pool start-up alone: forkserver and 2 workers (s)", f"{tp['pool_startup_s']:.2f} s"))
        for name, r in tp["run_over_steps"].items():
            row(f"{name}: one run / (steps x median step), 1 worker", f"{r['ratio']:.1f}x "
                f"({1e3 * r['run_s_median']:.0f} ms)", "<= 5x", r["ratio"] <= 5)
    if "e" not in skip:
        runs, limit = (200, 12.0) if args.quick else (1000, 60.0)
        cl = certify_wall(runs, 2, 1, args.out)
        res["certify_many_runs"] = cl
        row(f"certify --runs {runs}, paper config, 2 workers (s)", _of(cl["median_s"], limit, "s", ".0f"),
            f"<= {limit:g} s", cl["median_s"] <= limit)
        fs = frontier_study(1 if args.quick else 3)
        res["frontier"] = fs
        wall = fs["wall_s"]["median"]
        row(f"frontier with sensitivity, paper config, 2 workers (median of {len(fs['wall_s']['runs'])}, s)",
            _of(wall, FRONTIER_TARGET_S, "s", ".1f"), f"<= {FRONTIER_TARGET_S:g} s", wall <= FRONTIER_TARGET_S)
        widths = [b["width"] for b in fs["brackets"].values() if b["width"] is not None]
        if widths:
            row("  frontier: widest bracket hi / lo - 1 (%)", _of(100 * max(widths), 100 * FRONTIER_WIDTH, "%", ".3g"),
                f"<= {100 * FRONTIER_WIDTH:g} %", max(widths) <= FRONTIER_WIDTH * (1 + 1e-9))
        lip = lipschitz_cases(args.quick, args.out)
        res["lipschitz"] = lip
        for case in lip:
            name = f"Lipschitz bound {case['network']} {case['pattern']}"
            t, ratio = case["median_s"], case["ratio"]
            row(f"{name}: proven, median s", _of(t, LIPSCHITZ_TARGET_S, "s", ".2f")
                + ("" if case["verified"] else ", not verified"),
                f"<= {LIPSCHITZ_TARGET_S:g} s", bool(t <= LIPSCHITZ_TARGET_S and case["verified"]))
            row(f"{name}: bound / float optimum", f"{ratio:.5f}", f"<= {LIPSCHITZ_TARGET_RATIO}",
                bool(ratio <= LIPSCHITZ_TARGET_RATIO))
    if "f" not in skip and not args.quick:
        tc = time_test_command()
        res["test_command"] = tc
        row("the README's test command (s)", _of(tc["wall_s"], TEST_TARGET_S, "s", ".0f")
            + ("" if tc["returncode"] == 0 else f", exit {tc['returncode']}"),
            f"<= {TEST_TARGET_S:g} s", tc["wall_s"] <= TEST_TARGET_S and tc["returncode"] == 0)
        lines.append(table_row("  its processes' CPU time / 2 (an idle machine's wall time, s)",
                               f"{tc['cpu_s'] / 2:.0f} s"))
    if "d" not in skip:
        g = growth(QUICK_GROWTH_N if args.quick else GROWTH_N, QUICK_GROWTH_D if args.quick else GROWTH_D)
        res["growth"] = g
        growth_plot(g, args.out / "growth.png")
        for r in sorted(g["rows"], key=lambda r: (r["d"], r["N"])):
            lines.append(table_row(f"  growth d = {r['d']}, N = {r['N']}: deep / tube step (us), certificate (s)",
                                   f"{r['deep_step_median_us']:.1f} / {r['tube_step_median_us']:.1f}, "
                                   f"{r['certificate_s']:.2f}"))
        for key, f in g["fits"].items():
            what, var = key.split("_vs_")
            sizes = ", ".join(f"{v:g}" for v in f["sizes"])
            lines.append(table_row(f"  fitted: {what} ~ {var}^k over {var} in {{{sizes}}}",
                                   f"k = {f['exponent']:.2f} (R^2 {f['r_squared']:.2f})"))
    res["targets"] = {"missed": missed, "all_met": not missed}
    (args.out / "results.json").write_text(json.dumps(res, indent=2) + "\n")
    print("\n".join(lines))
    print(f"\nwritten: {args.out / 'results.json'}" + (f", {args.out / 'growth.png'}" if "d" not in skip else ""))
    if missed:
        print(f"targets missed ({len(missed)}): " + "; ".join(missed), file=sys.stderr)
        return 1
    return 0


#: Column widths of the table: measure, value, target, status.
WIDTHS = (66, 24, 10)


def table_header() -> str:
    """The table's header and a rule under it."""
    w0, w1, w2 = WIDTHS
    head = f"{'measure':<{w0}} {'value':>{w1}}   {'target':<{w2}} status"
    return head + "\n" + "-" * len(head)


def table_row(what: str, value: str, target: str = "", ok: bool | None = None) -> str:
    """One line: a target's row (status MET or MISSED), or a measurement without a target (no status)."""
    w0, w1, w2 = WIDTHS
    status = "" if ok is None else ("MET" if ok else "MISSED")
    return f"{what:<{w0}} {value:>{w1}}   {target:<{w2}} {status}".rstrip()


if __name__ == "__main__":
    sys.exit(main())
